"""Simulation mesh: point sampling, triangulation with defect repair, cuts, springs.

Pipeline (Methods, "Point sampling and mesh generation"):

1. :func:`sample_surface` -- points i.i.d. uniform by area on each surface of
   revolution (independent, reproducible streams per replicate from
   :func:`replicate_seeds`).
2. :func:`triangulate` -- each surface separately, by Open3D's ball pivoting
   (as in the paper) or by a Delaunay triangulation of a planar
   parametrisation.  Ball pivoting leaves holes and non-manifold spots, so
   every triangulation is checked (:func:`check_disc`) and repaired: each
   surface must be one connected, manifold, consistently oriented disc whose
   single boundary loop is the rim (:func:`repair_disc`).
3. :func:`build_base_mesh` -- both surfaces, uncut.
4. :func:`apply_cut` -- removes the points of the cut-away wedge
   (:mod:`umbrella.cuts`) *after* triangulation, with their triangles, and
   builds the springs: triangle edges on each surface plus cross springs from
   every point to its nearest points on the other surface.

Open3D is imported only inside :func:`triangulate`, so importing this module
(e.g. to read meshes in a relaxation job) never loads it.

Planar parametrisation
----------------------
Each surface is a topological disc with the apex at its centre.  The map
``P(x) = s(z) (cos theta, sin theta)``, with ``s`` the meridian arc length
from the apex (:meth:`Profile.arc_from_apex`), sends it smoothly and
one-to-one onto the disc ``|P| <= s(0)`` (geodesic polar coordinates about
the apex).  Counter-clockwise triangles in that plane have outward normals
(``surface_normals`` direction) on the surface.  Hole filling and the
Delaunay method work in this plane.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .cuts import in_cut
from .geometry import SURFACES, Profile, surface_normals

METHODS = ("ball_pivoting", "delaunay")
BPA_RADII = (1.0, 1.5, 2.0, 3.0)
RIM_Z_MAX = 6.0  # default bound on the rim's highest vertex, in mean spacings


class MeshError(ValueError):
    """A mesh that is not (or cannot be made) what the simulation needs."""


# ----------------------------------------------------------------------------- sampling

def replicate_seeds(seed: int, index: int):
    """Two independent generators ``(outer, inner)`` for replicate ``index``.

    From ``np.random.SeedSequence([seed, index]).spawn(2)``: each replicate's
    streams are reproducible and independent of every other replicate's.
    """
    ss = np.random.SeedSequence([int(seed), int(index)])
    a, b = ss.spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def sample_surface(prof: Profile, n: int, rng: np.random.Generator):
    """``(n, 3)`` points i.i.d. uniform by area on the surface of revolution.

    z by inverse transform of the exact area CDF in z
    (``prof.z_of_area_fraction``), theta uniform on [0, 2 pi), r = r(z).
    """
    if n < 4:
        raise ValueError(f"need at least 4 points per surface, got {n}")
    u = rng.random(n)
    th = rng.random(n) * (2.0 * np.pi)
    z = prof.z_of_area_fraction(u)
    r = prof.r(z)
    return np.column_stack([r * np.cos(th), r * np.sin(th), z])


def plane_coords(prof: Profile, xyz):
    """Planar parametrisation ``s(z) (cos theta, sin theta)`` of points on ``prof``."""
    xyz = np.asarray(xyz, dtype=float)
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    s = prof.arc_from_apex(xyz[:, 2])
    safe = np.where(r > 0, r, 1.0)
    c = np.where(r > 0, xyz[:, 0] / safe, 0.0)
    d = np.where(r > 0, xyz[:, 1] / safe, 0.0)
    return np.column_stack([s * c, s * d])


# ----------------------------------------------------------------------------- topology

def _directed_edges(tri):
    return np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1).reshape(-1, 2)


def _edge_table(tri, n_points):
    """Undirected edges: unique keys, per-occurrence inverse, counts, directed edges."""
    de = _directed_edges(tri)
    lo, hi = np.minimum(de[:, 0], de[:, 1]), np.maximum(de[:, 0], de[:, 1])
    key = lo * np.int64(n_points) + hi
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return uk, inv, cnt, de


def _vertex_labels(edges_lo, edges_hi, n_points):
    g = sparse.coo_matrix((np.ones(len(edges_lo)), (edges_lo, edges_hi)),
                          shape=(n_points, n_points))
    return connected_components(g, directed=False)[1]


def _corner_fans(tri, inv, cnt, de):
    """Fan label of each corner (3 t + k): corners of a vertex joined across interior edges.

    Returns (labels, misoriented) where misoriented counts interior edges whose
    two triangles traverse them in the same direction.
    """
    nocc = len(inv)
    order = np.argsort(inv, kind="stable")
    sinv = inv[order]
    starts = np.flatnonzero(np.r_[True, sinv[1:] != sinv[:-1]])
    two = starts[cnt[sinv[starts]] == 2]
    o1, o2 = order[two], order[two + 1]
    a1, b1 = de[o1, 0], de[o1, 1]
    same_dir = de[o2, 0] == a1
    t1, k1 = o1 // 3, o1 % 3
    t2, k2 = o2 // 3, o2 % 3
    # corner of a1 / b1 in triangle t1 and in t2
    ca1, cb1 = 3 * t1 + k1, 3 * t1 + (k1 + 1) % 3
    ca2 = np.where(same_dir, 3 * t2 + k2, 3 * t2 + (k2 + 1) % 3)
    cb2 = np.where(same_dir, 3 * t2 + (k2 + 1) % 3, 3 * t2 + k2)
    rows = np.r_[ca1, cb1]
    cols = np.r_[ca2, cb2]
    g = sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nocc, nocc))
    labels = connected_components(g, directed=False)[1]
    return labels, int(same_dir.sum())


def boundary_loops(tri, n_points):
    """Ordered boundary loops (lists of vertex ids, in triangle edge direction:
    counter-clockwise around the rim, clockwise around holes, seen from outside).

    Requires a vertex-manifold mesh (one outgoing boundary edge per vertex);
    otherwise raises :class:`MeshError`.
    """
    uk, inv, cnt, de = _edge_table(tri, n_points)
    bd = de[cnt[inv] == 1]
    if len(bd) == 0:
        return []
    nxt = {}
    for a, b in bd:
        if a in nxt:
            raise MeshError(f"boundary vertex {a} has two outgoing boundary edges")
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                raise MeshError(f"open boundary chain at vertex {v}")
            v = nxt[v]
        if v != start:
            raise MeshError(f"boundary chain from {start} does not close")
        loops.append(loop)
    return loops


def check_disc(triangles, n_points: int, z=None) -> dict:
    """Topology of a triangle mesh; a clean disc has the values noted below.

    Parameters
    ----------
    triangles : (m, 3) int array of point indices in ``[0, n_points)``.
    n_points : number of points the indices refer to.
    z : optional (n_points,) heights, to locate the boundary loops.

    Returns
    -------
    dict with ``components`` (1; over referenced vertices, connected through
    edges), ``boundary_loops`` (1), ``euler`` (V - E + F over referenced
    vertices, 1), ``non_manifold_edges`` (edges in > 2 triangles, 0),
    ``non_manifold_vertices`` (vertices whose triangles form > 1 fan, 0),
    ``misoriented_edges`` (interior edges traversed twice in the same
    direction, 0), ``degenerate`` (triangles with a repeated vertex, 0),
    ``unreferenced`` (points in no triangle), ``boundary_vertices`` and
    ``is_disc``.  With ``z``: ``loops_z``, a list of (n_vertices, z_mean,
    z_min, z_max) per boundary loop sorted by z_mean, so ``loops_z[0]`` is the
    lowest loop (the rim of a clean surface).
    """
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    n_points = int(n_points)
    if len(tri) and (tri.min() < 0 or tri.max() >= n_points):
        raise ValueError("triangle indices out of range [0, n_points)")
    ref = np.unique(tri)
    degenerate = int(np.sum((tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2])
                            | (tri[:, 0] == tri[:, 2])))
    out = dict(n_triangles=len(tri), degenerate=degenerate, unreferenced=n_points - len(ref))
    if len(tri) == 0:
        out.update(components=0, boundary_loops=0, euler=0, non_manifold_edges=0,
                   non_manifold_vertices=0, misoriented_edges=0, boundary_vertices=0,
                   is_disc=False)
        if z is not None:
            out["loops_z"] = []
        return out
    uk, inv, cnt, de = _edge_table(tri, n_points)
    lo, hi = uk // n_points, uk % n_points
    labels = _vertex_labels(lo, hi, n_points)
    components = len(np.unique(labels[ref]))
    bmask = cnt == 1
    bverts = np.unique(np.r_[lo[bmask], hi[bmask]])
    if len(bverts):
        blab = _vertex_labels(lo[bmask], hi[bmask], n_points)
        loops = len(np.unique(blab[bverts]))
    else:
        blab, loops = None, 0
    fans, misoriented = _corner_fans(tri, inv, cnt, de)
    vf = np.unique(np.column_stack([tri.reshape(-1), fans]), axis=0)
    nfans = np.bincount(vf[:, 0], minlength=n_points)
    out.update(
        components=int(components),
        boundary_loops=int(loops),
        euler=int(len(ref) - len(uk) + len(tri)),
        non_manifold_edges=int(np.sum(cnt > 2)),
        non_manifold_vertices=int(np.sum(nfans > 1)),
        misoriented_edges=misoriented,
        boundary_vertices=int(len(bverts)),
    )
    out["is_disc"] = bool(out["components"] == 1 and out["boundary_loops"] == 1
                          and out["euler"] == 1 and out["non_manifold_edges"] == 0
                          and out["non_manifold_vertices"] == 0
                          and out["misoriented_edges"] == 0 and degenerate == 0)
    if z is not None:
        z = np.asarray(z, dtype=float)
        lz = []
        if blab is not None:
            for lab in np.unique(blab[bverts]):
                vz = z[bverts[blab[bverts] == lab]]
                lz.append((int(len(vz)), float(vz.mean()), float(vz.min()), float(vz.max())))
        out["loops_z"] = sorted(lz, key=lambda t: t[1])
    return out


def assert_disc(triangles, n_points: int, z=None, rim_z_max: float | None = None,
                allow_unreferenced: bool = False, where: str = "mesh") -> dict:
    """:func:`check_disc`, raising :class:`MeshError` unless the mesh is a clean disc.

    With ``z`` and ``rim_z_max`` the single boundary loop (the rim) must also
    lie entirely at ``z <= rim_z_max``.  Returns the check's dict.
    """
    c = check_disc(triangles, n_points, z)
    problems = []
    if c["components"] != 1:
        problems.append(f"{c['components']} connected components (want 1)")
    if c["boundary_loops"] != 1:
        extra = ""
        if z is not None and c["loops_z"]:
            extra = "; loops (n_vertices, z_mean, z_min, z_max): " + ", ".join(
                f"({n}, {m:.1f}, {a:.1f}, {b:.1f})" for n, m, a, b in c["loops_z"])
        problems.append(f"{c['boundary_loops']} boundary loops (want 1, the rim){extra}")
    if c["euler"] != 1:
        problems.append(f"Euler characteristic {c['euler']} (want 1)")
    for k in ("non_manifold_edges", "non_manifold_vertices", "misoriented_edges", "degenerate"):
        if c[k]:
            problems.append(f"{c[k]} {k.replace('_', ' ')}")
    if c["unreferenced"] and not allow_unreferenced:
        problems.append(f"{c['unreferenced']} unreferenced points")
    if (z is not None and rim_z_max is not None and c["boundary_loops"] == 1
            and c["loops_z"][0][3] > rim_z_max):
        problems.append(f"the boundary loop reaches z = {c['loops_z'][0][3]:.2f} "
                        f"> {rim_z_max:.2f}: it is not the rim")
    if problems:
        raise MeshError(f"{where} is not a disc: " + "; ".join(problems))
    return c


# ----------------------------------------------------------------------------- repair

def _orient_outward(tri, xyz, prof):
    """Flip triangles whose normal points against the outward surface normal."""
    p = xyz[tri]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ref = surface_normals(prof, p.mean(axis=1))
    flip = np.einsum("ij,ij->i", nrm, ref) < 0
    tri = tri.copy()
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri


def _dedupe(tri):
    """Drop degenerate triangles and duplicates (same vertex set)."""
    ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[ok]
    _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)
    return tri[np.sort(first)]


def _remove_non_manifold(tri, n_points):
    """Remove triangles on non-manifold edges and all but the largest fan at
    non-manifold vertices.  Returns (tri, n_removed)."""
    uk, inv, cnt, de = _edge_table(tri, n_points)
    bad_t = np.zeros(len(tri), dtype=bool)
    bad_t[np.arange(len(inv))[cnt[inv] > 2] // 3] = True
    n_edge_bad = int(bad_t.sum())
    tri = tri[~bad_t]
    uk, inv, cnt, de = _edge_table(tri, n_points)
    bad_t = np.zeros(len(tri), dtype=bool)
    fans, _ = _corner_fans(tri, inv, cnt, de)
    verts = tri.reshape(-1)
    vf = np.unique(np.column_stack([verts, fans]), axis=0)
    nfans = np.bincount(vf[:, 0], minlength=n_points)
    nm = np.flatnonzero(nfans > 1)
    if len(nm):
        fan_size = np.bincount(fans)
        for v in nm:
            corners = np.flatnonzero(verts == v)
            f = fans[corners]
            keep = f[np.argmax(fan_size[f])]
            bad_t[corners[f != keep] // 3] = True
    return tri[~bad_t], n_edge_bad + int(bad_t.sum())


def _largest_component(tri, n_points):
    """Keep the triangles of the largest vertex-connected component."""
    uk, _, _, _ = _edge_table(tri, n_points)
    labels = _vertex_labels(uk // n_points, uk % n_points, n_points)
    tl = labels[tri[:, 0]]
    sizes = np.bincount(tl)
    main = np.argmax(sizes)
    return tri[tl == main], int(np.sum(tl != main))


def _ear_clip(poly, P2):
    """Triangulate a simple counter-clockwise polygon (vertex ids ``poly``) in the
    plane ``P2`` by ear clipping, always cutting the ear of largest minimum angle."""
    idx = list(poly)
    tris = []
    while len(idx) > 3:
        m = len(idx)
        pts = P2[idx]
        best, bestq = None, -1.0
        for i in range(m):
            a, b, c = pts[i - 1], pts[i], pts[(i + 1) % m]
            cr = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
            if cr <= 0:
                continue
            others = np.delete(pts, [(i - 1) % m, i, (i + 1) % m], axis=0)
            if len(others):
                # barycentric test (points on the ear's boundary count as inside)
                v0, v1, v2 = c - a, b - a, others - a
                d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
                d20, d21 = v2 @ v0, v2 @ v1
                den = d00 * d11 - d01 * d01
                u = (d11 * d20 - d01 * d21) / den
                w = (d00 * d21 - d01 * d20) / den
                if np.any((u >= -1e-12) & (w >= -1e-12) & (u + w <= 1 + 1e-12)):
                    continue
            e = np.array([b - a, c - b, a - c])
            ln = np.linalg.norm(e, axis=1)
            cosang = [-(e[k - 1] @ e[k]) / (ln[k - 1] * ln[k]) for k in range(3)]
            q = float(np.arccos(np.clip(max(cosang), -1, 1)))
            if q > bestq:
                best, bestq = i, q
        if best is None:
            raise MeshError(f"cannot fill a hole of {len(poly)} vertices: its outline "
                            "is not a simple polygon in the parametric plane")
        tris.append((idx[best - 1], idx[best], idx[(best + 1) % m]))
        del idx[best]
    tris.append(tuple(idx))
    return tris


def _signed_area2(poly, P2):
    q = P2[poly]
    return float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))


def _rim_index(loops, P2):
    """The rim is the loop of largest signed plane area in triangle-edge direction
    (counter-clockwise around the whole disc); holes run clockwise (negative)."""
    return int(np.argmax([_signed_area2(lp, P2) for lp in loops]))


def _fill_holes(tri, P2, n_points):
    """Fill every boundary loop except the rim by ear clipping in the plane.

    Returns (tri, n_holes_filled, hole sizes)."""
    try:
        loops = boundary_loops(tri, n_points)
    except MeshError:            # not vertex-manifold yet: the next round cleans up first
        return tri, 0, []
    if len(loops) <= 1:
        return tri, 0, []
    rim = _rim_index(loops, P2)
    new, sizes = [], []
    for k, lp in enumerate(loops):
        if k == rim:
            continue
        poly = lp[::-1]                      # holes run clockwise in triangle direction
        if _signed_area2(poly, P2) <= 0:
            raise MeshError(f"boundary loop of {len(lp)} vertices at plane radius "
                            f"{np.linalg.norm(P2[lp], axis=1).mean():.1f} runs the wrong "
                            "way for a hole (folded mesh)")
        new.extend(_ear_clip(poly, P2))
        sizes.append(len(lp))
    return np.vstack([tri, np.asarray(new, dtype=np.int64).reshape(-1, 3)]), len(sizes), sizes


def _min_angles(p):
    """Minimum interior angle (degrees) of triangles p: (m, 3, dim)."""
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    ln = np.linalg.norm(e, axis=2)
    cosang = np.stack([-np.einsum("ij,ij->i", e[:, j - 1], e[:, j])
                       / (ln[:, j - 1] * ln[:, j]) for j in range(3)], axis=1)
    return np.degrees(np.arccos(np.clip(cosang.max(axis=1), -1, 1)))


def _fill_rim_notches(tri, xyz, P2, n_points, max_mouth, min_angle_deg, protect=None):
    """Close notches of the rim: for consecutive rim vertices a -> b -> c where the
    rim turns inwards at b, add the triangle (a, c, b) if its new edge a-c is at most
    ``max_mouth`` long (3-D), its minimum angle is at least ``min_angle_deg``, a-c is
    not an edge yet and no rim vertex lies inside it; shortest mouths first.
    With ``protect`` (bool per point), notches at protected b (points of an
    exact cut face, e.g. its apex corner) are left open.
    Returns (tri, n_added)."""
    try:
        loops = boundary_loops(tri, n_points)
    except MeshError:
        return tri, 0
    if not loops:
        return tri, 0
    loop = list(loops[_rim_index(loops, P2)])
    uk, _, _, _ = _edge_table(tri, n_points)
    edges = set(uk.tolist())
    added = []
    while len(loop) > 3:
        L = np.asarray(loop)
        a, b, c = np.roll(L, 1), L, np.roll(L, -1)
        pa, pb, pc = P2[a], P2[b], P2[c]
        turn = ((pc[:, 0] - pa[:, 0]) * (pb[:, 1] - pa[:, 1])
                - (pc[:, 1] - pa[:, 1]) * (pb[:, 0] - pa[:, 0]))
        mouth = np.linalg.norm(xyz[c] - xyz[a], axis=1)
        cand = np.flatnonzero((turn > 0) & (mouth <= max_mouth))
        if protect is not None:
            cand = cand[~protect[b[cand]]]
        if len(cand):
            ang = _min_angles(xyz[np.column_stack([a[cand], c[cand], b[cand]])])
            cand = cand[ang >= min_angle_deg]
        done = False
        for i in cand[np.argsort(mouth[cand], kind="stable")]:
            ia, ic = int(a[i]), int(c[i])
            if min(ia, ic) * n_points + max(ia, ic) in edges:
                continue
            others = np.delete(L, [(i - 1) % len(L), i, (i + 1) % len(L)])
            if len(others):
                q0, q1, q2 = P2[ia], P2[ic], P2[int(b[i])]
                v0, v1, v2 = q1 - q0, q2 - q0, P2[others] - q0
                den = v0[0] * v1[1] - v0[1] * v1[0]
                u = (v2[:, 0] * v1[1] - v2[:, 1] * v1[0]) / den
                w = (v0[0] * v2[:, 1] - v0[1] * v2[:, 0]) / den
                if np.any((u >= 0) & (w >= 0) & (u + w <= 1)):
                    continue
            added.append((ia, ic, int(b[i])))
            edges.add(min(ia, ic) * n_points + max(ia, ic))
            del loop[i]
            done = True
            break
        if not done:
            break
    if not added:
        return tri, 0
    return np.vstack([tri, np.asarray(added, dtype=np.int64)]), len(added)


def _folded(tri, n_points):
    """Mask of the triangles on interior edges traversed twice the same way (after
    outward orientation: folded / overlapping triangles)."""
    uk, inv, cnt, de = _edge_table(tri, n_points)
    occ = np.arange(len(inv))
    interior = cnt[inv] == 2
    order = np.lexsort((occ, inv))
    # pairs of occurrences of interior edges
    si = inv[order]
    first = order[np.r_[True, si[1:] != si[:-1]]]
    firsts = first[interior[first]]
    pos = np.searchsorted(si, inv[firsts])
    second = order[pos + 1]
    same = de[firsts, 0] == de[second, 0]
    bad = np.zeros(len(tri), dtype=bool)
    bad[firsts[same] // 3] = True
    bad[second[same] // 3] = True
    return bad


def _remove_misoriented(tri, n_points):
    """Remove the triangles on folded edges (:func:`_folded`)."""
    bad = _folded(tri, n_points)
    return tri[~bad], int(bad.sum())


MAX_FOLD_RINGS = 4


def _remove_fold_neighbourhood(tri, n_points, rings):
    """Remove the triangles on misoriented (folded) interior edges and every triangle
    within ``rings`` vertex rings of them; returns (tri, n_removed).  The points inside
    the removed patch end in no triangle (the caller drops them and reports it)."""
    bad = _folded(tri, n_points)
    for _ in range(rings):
        touched = np.zeros(n_points, dtype=bool)
        touched[tri[bad].ravel()] = True
        bad |= touched[tri].any(axis=1)
    return tri[~bad], int(bad.sum())


def _peel_hull_slivers(tri, xyz, n_points, min_angle_deg, max_edge, protect=None):
    """Remove boundary triangles with one boundary edge and an interior opposite
    vertex whose 3-D minimum angle is below ``min_angle_deg`` or whose boundary
    edge is longer than ``max_edge`` (Delaunay hull slivers and long chords
    along the rim), repeatedly.  Keeps every point referenced.  With
    ``protect`` (bool per point), a triangle whose boundary edge joins two
    protected points (a segment of an exact cut face) is never removed."""
    removed = 0
    for _ in range(1000):
        uk, inv, cnt, de = _edge_table(tri, n_points)
        bcount = (cnt[inv] == 1).reshape(-1, 3)
        nb = bcount.sum(axis=1)
        bverts = np.zeros(n_points, dtype=bool)
        bverts[de[cnt[inv] == 1].ravel()] = True
        cand = np.flatnonzero(nb == 1)
        k = np.argmax(bcount[cand], axis=1)               # boundary edge k: (k, k+1)
        opp = tri[cand, (k + 2) % 3]
        sel = ~bverts[opp]
        cand, k = cand[sel], k[sel]
        if len(cand) == 0:
            break
        blen = np.linalg.norm(xyz[tri[cand, k]] - xyz[tri[cand, (k + 1) % 3]], axis=1)
        bad_sel = (_min_angles(xyz[tri[cand]]) < min_angle_deg) | (blen > max_edge)
        if protect is not None:
            bad_sel &= ~(protect[tri[cand, k]] & protect[tri[cand, (k + 1) % 3]])
        bad, kb = cand[bad_sel], k[bad_sel]
        if len(bad) == 0:
            break
        # one per shared opposite vertex per pass keeps the boundary a simple loop
        _, first = np.unique(tri[bad, (kb + 2) % 3], return_index=True)
        bad = bad[first]
        keep = np.ones(len(tri), dtype=bool)
        keep[bad] = False
        tri = tri[keep]
        removed += len(bad)
    return tri, removed


def _winding_about_origin(poly, P2):
    ang = np.arctan2(P2[poly, 1], P2[poly, 0])
    d = np.diff(np.r_[ang, ang[0]])
    d = np.pi - np.mod(np.pi - d, 2.0 * np.pi)
    return int(np.round(d.sum() / (2.0 * np.pi)))


def triangulate(points, prof: Profile, method: str = "ball_pivoting",
                radii=BPA_RADII, repair: bool = True, min_angle_deg: float = 10.0,
                max_mouth: float = 3.0, max_rounds: int = 8, return_report: bool = False):
    """Triangulate the points of ONE surface into a clean, outward-oriented disc.

    Parameters
    ----------
    points : (n, 3) array on the surface ``prof``.
    method : 'ball_pivoting' (Open3D ``create_from_point_cloud_ball_pivoting``
        with normals from :func:`surface_normals` and ball radii
        ``radii * h``, ``h = sqrt(area / n)`` the mean spacing) or 'delaunay'
        (Delaunay triangulation of :func:`plane_coords`, whose convex hull
        spans the ragged rim: rim triangles whose boundary edge is longer than
        ``max_mouth * h`` or whose minimum angle is below ``min_angle_deg``
        are peeled off, repeatedly).
    repair : fix defects (see below); with False the raw mesh is returned
        unchecked.
    min_angle_deg, max_mouth : quality limits of the rim peeling (Delaunay) and
        of the rim-notch filling (both methods).
    return_report : also return a dict with the raw mesh's :func:`check_disc`
        and what the repair did.

    Repair, in rounds until :func:`check_disc` passes (at most ``max_rounds``):
    drop degenerate / duplicate triangles; orient every triangle outward
    (normal along :func:`surface_normals`); remove triangles on folded
    (misoriented) edges, on non-manifold edges, and all but the largest fan
    at non-manifold vertices, until the mesh is manifold; keep the largest
    connected component; fill every boundary loop except the rim (the loop
    running counter-clockwise around the whole disc in the parametric plane)
    by ear clipping in the plane.  Finally, notches of the ragged rim are
    closed by triangles (a, c, b) over consecutive rim vertices a, b, c whose
    new edge a-c is at most ``max_mouth * h`` long.  Points left in no
    triangle are reported (the caller drops them).  Raises
    :class:`MeshError` if the result is not a disc whose boundary winds once
    around the apex.

    Returns
    -------
    (m, 3) int64 triangles (indices into ``points``), or (triangles, report).
    """
    xyz = np.ascontiguousarray(points, dtype=float)
    n = len(xyz)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    h = float(np.sqrt(prof.area / n))
    report = dict(method=method, n_points=n, spacing=h)
    if method == "ball_pivoting":
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pc.normals = o3d.utility.Vector3dVector(surface_normals(prof, xyz))
        m = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
            pc, o3d.utility.DoubleVector([float(f) * h for f in radii]))
        tri = np.asarray(m.triangles, dtype=np.int64).reshape(-1, 3)
    else:
        from scipy.spatial import Delaunay

        tri = np.asarray(Delaunay(plane_coords(prof, xyz)).simplices, dtype=np.int64)
    report["raw"] = check_disc(tri, n, xyz[:, 2])
    if not repair:
        return (tri, report) if return_report else tri
    tri, rep = repair_disc(tri, xyz, prof, peel=(method == "delaunay"),
                           min_angle_deg=min_angle_deg, max_mouth=max_mouth,
                           max_rounds=max_rounds, where=f"{method} triangulation of {n} points")
    report.update(rep)
    return (tri, report) if return_report else tri


def _repair_round(tri, n, P2, xyz, prof, rep, stop_if_empty=False):
    """One repair round after faulty triangles were removed: non-manifold edges (up to 20
    passes), fragments (the largest component stays), holes filled in the plane, outward
    orientation; counts added to ``rep``.  ``stop_if_empty``: return at once if nothing is
    left after the non-manifold passes."""
    for _ in range(20):
        tri, k = _remove_non_manifold(tri, n)
        rep["removed_non_manifold"] += k
        if k == 0:
            break
    if stop_if_empty and len(tri) == 0:
        return tri
    tri, k = _largest_component(tri, n)
    rep["removed_fragments"] += k
    tri, k, sizes = _fill_holes(tri, P2, n)
    rep["holes_filled"] += k
    rep["hole_sizes"] += sizes
    return _orient_outward(_dedupe(tri), xyz, prof)


def repair_disc(triangles, points, prof: Profile, peel: bool = False,
                min_angle_deg: float = 10.0, max_mouth: float = 3.0, max_rounds: int = 8,
                where: str = "triangulation"):
    """Repair a triangulation of points on ``prof`` into a clean outward disc.

    The steps are listed in :func:`triangulate`; ``peel`` enables the rim
    peeling used for Delaunay triangulations.  Returns ``(triangles, report)``
    with counts of what was removed / filled, ``unreferenced`` (points left
    in no triangle) and ``rim_loop`` = (n_vertices, z_mean, z_min, z_max).
    Raises :class:`MeshError` if the result is not a disc whose single
    boundary loop winds once around the apex.
    """
    xyz = np.ascontiguousarray(points, dtype=float)
    n = len(xyz)
    h = float(np.sqrt(prof.area / n))
    P2 = plane_coords(prof, xyz)
    tri = _orient_outward(_dedupe(np.asarray(triangles, dtype=np.int64).reshape(-1, 3)),
                          xyz, prof)
    rep = dict(peeled_rim_triangles=0, removed_folded=0, removed_non_manifold=0,
               removed_fragments=0, holes_filled=0, hole_sizes=[], rim_notches_filled=0)
    if peel:
        tri, rep["peeled_rim_triangles"] = _peel_hull_slivers(tri, xyz, n, min_angle_deg,
                                                              max_mouth * h)
    for _ in range(max_rounds):
        if len(tri) == 0 or check_disc(tri, n)["is_disc"]:
            break
        tri, k = _remove_misoriented(tri, n)
        rep["removed_folded"] += k
        tri = _repair_round(tri, n, P2, xyz, prof, rep, stop_if_empty=True)
        if len(tri) == 0:
            break
    # a fold the rounds cannot fix: its hole, refilled by ear clipping in the plane, folds
    # the same way again (seeds 29 and 61 at 4,000 points per surface).  Remove the fold with
    # a growing neighbourhood (the vertices it touches, then theirs) and fill the larger hole.
    # Reached only by meshes that failed here before, so the others stay bit-identical.
    for rings in range(1, MAX_FOLD_RINGS + 1):
        if len(tri) == 0 or check_disc(tri, n)["is_disc"]:
            break
        tri, k = _remove_fold_neighbourhood(tri, n, rings)
        rep["removed_folded"] += k
        rep["fold_rings"] = rings
        tri = _repair_round(tri, n, P2, xyz, prof, rep)
    assert_disc(tri, n, allow_unreferenced=True, where=where)
    tri, rep["rim_notches_filled"] = _fill_rim_notches(tri, xyz, P2, n, max_mouth * h,
                                                       min_angle_deg)
    final = assert_disc(tri, n, xyz[:, 2], allow_unreferenced=True, where=where)
    rim = boundary_loops(tri, n)[0]
    if _winding_about_origin(rim, P2) != 1:
        raise MeshError(f"{where}: the boundary loop does not wind once around the apex")
    rep["unreferenced"] = final["unreferenced"]
    rep["rim_loop"] = final["loops_z"][0]
    return tri, rep


# ----------------------------------------------------------------------------- meshes

def _canonical_triangles(tri):
    """Rotate each triangle to start at its smallest index (orientation kept), sort rows."""
    tri = np.asarray(tri, dtype=np.int64).reshape(-1, 3)
    k = np.argmin(tri, axis=1)
    rows = np.arange(len(tri))[:, None]
    tri = tri[rows, (k[:, None] + np.arange(3)) % 3]
    return tri[np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0]))]


def build_base_mesh(profiles: dict, points_per_surface: int, seed: int, index: int,
                    method: str = "ball_pivoting", rim_z_max: float | None = None,
                    **triangulate_kw) -> dict:
    """Uncut two-surface mesh of replicate ``index``.

    Samples ``points_per_surface`` points on each of ``profiles['outer']`` and
    ``profiles['inner']`` (streams from :func:`replicate_seeds`), triangulates
    each (:func:`triangulate`), drops points left in no triangle and checks
    each surface is a disc whose boundary is the rim (all rim vertices at
    ``z <= rim_z_max``, default ``RIM_Z_MAX`` = 6 mean spacings).

    Returns
    -------
    dict with DataFrames ``points`` (base_id int64 0..n-1, x, y, z float64,
    surface str; outer first) and ``triangles`` (a, b, c int64 base_ids,
    outward-oriented, canonically sorted; surface), and ``meta`` (seed,
    index, points_per_surface, method, R = widest sampled radius, and per
    surface the dropped point counts and repair summary).  Deterministic in
    (seed, index).
    """
    rngs = dict(zip(SURFACES, replicate_seeds(seed, index)))
    pts_frames, tri_frames = [], []
    meta = dict(seed=int(seed), index=int(index), points_per_surface=int(points_per_surface),
                method=method)
    offset = 0
    for surf in SURFACES:
        prof = profiles[surf]
        xyz = sample_surface(prof, points_per_surface, rngs[surf])
        tri, rep = triangulate(xyz, prof, method=method, return_report=True, **triangulate_kw)
        used = np.unique(tri)
        remap = np.full(len(xyz), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        xyz, tri = xyz[used], remap[tri]
        tol = RIM_Z_MAX * rep["spacing"] if rim_z_max is None else rim_z_max
        assert_disc(tri, len(xyz), xyz[:, 2], rim_z_max=tol,
                    where=f"{surf} surface (seed {seed}, index {index})")
        tri = _canonical_triangles(tri) + offset
        pts_frames.append(pd.DataFrame({
            "base_id": np.arange(offset, offset + len(xyz), dtype=np.int64),
            "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "surface": surf}))
        tri_frames.append(pd.DataFrame({"a": tri[:, 0], "b": tri[:, 1], "c": tri[:, 2],
                                        "surface": surf}))
        offset += len(xyz)
        raw = rep["raw"]
        meta.update({
            f"dropped_unreferenced_{surf}": int(rep["unreferenced"]),
            f"raw_boundary_loops_{surf}": int(raw["boundary_loops"]),
            f"raw_non_manifold_vertices_{surf}": int(raw["non_manifold_vertices"]),
            f"raw_non_manifold_edges_{surf}": int(raw["non_manifold_edges"]),
            f"holes_filled_{surf}": int(rep["holes_filled"]),
            f"rim_notches_filled_{surf}": int(rep["rim_notches_filled"]),
            f"rim_z_max_{surf}": float(rep["rim_loop"][3]),
        })
    points = pd.concat(pts_frames, ignore_index=True)
    meta["R"] = float(np.hypot(points["x"], points["y"]).max())
    return dict(points=points, triangles=pd.concat(tri_frames, ignore_index=True), meta=meta)


def _unique_edges(tri):
    e = np.sort(_directed_edges(tri), axis=1)
    return np.unique(e, axis=0)


def apply_cut(base: dict, cut: str, alpha0_deg: float, pitch_deg: float = 45.0,
              core: float = 0.1, cross_neighbours: int = 3,
              min_main_fraction: float = 0.5, cut_faces: str = "jagged",
              profiles: dict | None = None) -> dict:
    """Cut a base mesh and build its springs.

    ``cut_faces='exact'`` (with ``profiles``) hands a linear or spiral cut to
    :func:`apply_exact_cut`; the default ``'jagged'`` is the paper's
    construction described here (``cut='none'`` is the same in both modes).

    Points in the cut-away wedge (:func:`umbrella.cuts.in_cut` with R = the
    widest radius of all base points) are removed together with every
    triangle touching them -- after triangulation, as in the paper.  Each
    surface must then remain one connected piece: smaller pieces the cut
    separates (and points left in no triangle) are dropped and counted; if
    the largest piece holds less than ``min_main_fraction`` of the surface's
    remaining points, or a surface keeps < 3 points or no cut edge,
    :class:`MeshError` is raised.

    Returns
    -------
    dict with DataFrames

    ``points``
        id (int64, 0..n-1), base_id, x, y, z, surface, cut_edge (bool: the
        kept point shared a base triangle with a point that was removed, by
        the cut or as part of a dropped fragment).
    ``springs``
        i < j (int64 ids), kind in {'outer', 'inner', 'cross'}: unique kept
        triangle edges of each surface, plus cross springs from every point to
        its ``cross_neighbours`` nearest points of the other surface
        (unordered pairs, each once).
    ``triangles``
        a, b, c (ids, outward orientation kept), surface.

    and ``meta`` (the base meta plus cut, alpha0_deg, pitch_deg, core, R,
    cross_neighbours and per-surface removal counts).
    """
    if cut_faces not in CUT_FACES:
        raise ValueError(f"cut_faces must be one of {CUT_FACES}, got {cut_faces!r}")
    if cut_faces == "exact" and cut != "none":
        if profiles is None:
            raise ValueError("cut_faces='exact' needs the surface profiles")
        return apply_exact_cut(base, profiles, cut, alpha0_deg, pitch_deg, core,
                               cross_neighbours)
    P, T = base["points"], base["triangles"]
    meta = dict(base.get("meta", {}))
    xyz = P[["x", "y", "z"]].to_numpy(dtype=float)
    base_id = P["base_id"].to_numpy(dtype=np.int64)
    surf = P["surface"].to_numpy(dtype=object)
    nb = len(P)
    if not np.array_equal(base_id, np.arange(nb)):
        raise MeshError("base points must have base_id 0..n-1 in order")
    R = float(np.hypot(xyz[:, 0], xyz[:, 1]).max())
    cutmask = in_cut(xyz, cut, alpha0_deg, pitch_deg, core, R)
    tri_all = T[["a", "b", "c"]].to_numpy(dtype=np.int64)
    tsurf = T["surface"].to_numpy(dtype=object)
    keep = ~cutmask
    meta.update(cut=cut, alpha0_deg=float(alpha0_deg), pitch_deg=float(pitch_deg),
                core=float(core), R=R, cross_neighbours=int(cross_neighbours))
    for s in SURFACES:
        on = surf == s
        ts = tri_all[tsurf == s]
        kt = ts[keep[ts].all(axis=1)]
        meta[f"removed_by_cut_{s}"] = int(np.sum(cutmask & on))
        remaining = int(np.sum(keep & on))
        if remaining < 3 or len(kt) == 0:
            raise MeshError(f"{cut} cut of alpha0 = {alpha0_deg} deg leaves {remaining} "
                            f"points and {len(kt)} triangles on the {s} surface")
        # connected pieces of the kept triangles
        uk, _, _, _ = _edge_table(kt, nb)
        lab = _vertex_labels(uk // nb, uk % nb, nb)
        in_tri = np.zeros(nb, dtype=bool)
        in_tri[kt.ravel()] = True
        sizes = np.bincount(lab[in_tri])
        main = np.argmax(sizes)
        if sizes[main] < min_main_fraction * remaining:
            raise MeshError(f"{cut} cut of alpha0 = {alpha0_deg} deg splits the {s} surface: "
                            f"largest piece has {sizes[main]} of {remaining} points")
        drop = on & keep & ~(in_tri & (lab == main))
        meta[f"dropped_fragment_points_{s}"] = int(drop.sum())
        meta[f"dropped_fragments_{s}"] = int(len(np.unique(lab[drop & in_tri]))
                                             + np.sum(drop & ~in_tri))
        keep &= ~drop
    # cut edge: kept point sharing a base triangle with a removed point
    tri_keep = keep[tri_all]
    mixed = tri_keep.any(axis=1) & ~tri_keep.all(axis=1)
    cut_edge = np.zeros(nb, dtype=bool)
    cut_edge[tri_all[mixed].ravel()] = True
    cut_edge &= keep
    if cut != "none":
        for s in SURFACES:
            if not np.any(cut_edge & (surf == s)):
                raise MeshError(f"{cut} cut of alpha0 = {alpha0_deg} deg leaves no cut edge "
                                f"on the {s} surface (it removes "
                                f"{meta[f'removed_by_cut_{s}']} of its points: the wedge is "
                                "narrower than the point spacing)")
    new_id = np.full(nb, -1, dtype=np.int64)
    kept_idx = np.flatnonzero(keep)
    new_id[kept_idx] = np.arange(len(kept_idx))
    points = pd.DataFrame({
        "id": np.arange(len(kept_idx), dtype=np.int64),
        "base_id": base_id[kept_idx], "x": xyz[kept_idx, 0], "y": xyz[kept_idx, 1],
        "z": xyz[kept_idx, 2], "surface": P["surface"].to_numpy()[kept_idx],
        "cut_edge": cut_edge[kept_idx]})
    tri_frames, spring_frames = [], []
    for s in SURFACES:
        ts = tri_all[(tsurf == s) & tri_keep.all(axis=1)]
        tn = new_id[ts]
        tri_frames.append(pd.DataFrame({"a": tn[:, 0], "b": tn[:, 1], "c": tn[:, 2],
                                        "surface": s}))
        e = _unique_edges(tn)
        spring_frames.append(pd.DataFrame({"i": e[:, 0], "j": e[:, 1], "kind": s}))
    cross = _cross_pairs(xyz[kept_idx], surf[kept_idx], cross_neighbours)
    spring_frames.append(pd.DataFrame({"i": cross[:, 0], "j": cross[:, 1], "kind": "cross"}))
    return _finish_mesh(points, spring_frames, tri_frames, meta)


def _cross_pairs(pos, surf, cross_neighbours):
    """Cross springs: unordered pairs (i < j, each once) from every point to its
    ``cross_neighbours`` nearest points of the other surface (ids = row numbers)."""
    ids = {s: np.flatnonzero(surf == s) for s in SURFACES}
    pairs = []
    for a, b in (("outer", "inner"), ("inner", "outer")):
        k = min(int(cross_neighbours), len(ids[b]))
        if k < 1:
            continue
        _, nn = cKDTree(pos[ids[b]]).query(pos[ids[a]], k=k)
        nn = np.asarray(nn).reshape(len(ids[a]), k)
        pairs.append(np.column_stack([np.repeat(ids[a], k), ids[b][nn].ravel()]))
    return np.unique(np.sort(np.vstack(pairs), axis=1), axis=0)


def _finish_mesh(points, spring_frames, tri_frames, meta):
    """Assemble the cut-mesh dict from its parts (int64 ids, per-surface counts)."""
    springs = pd.concat(spring_frames, ignore_index=True)
    springs["i"] = springs["i"].astype(np.int64)
    springs["j"] = springs["j"].astype(np.int64)
    triangles = pd.concat(tri_frames, ignore_index=True)
    for c in ("a", "b", "c"):
        triangles[c] = triangles[c].astype(np.int64)
    for s in SURFACES:
        tn = triangles.loc[triangles["surface"] == s, ["a", "b", "c"]].to_numpy()
        meta[f"non_manifold_vertices_after_cut_{s}"] = int(
            check_disc(tn, len(points))["non_manifold_vertices"])
    meta["n_points"] = int(len(points))
    meta["n_springs"] = int(len(springs))
    return dict(points=points, springs=springs, triangles=triangles, meta=meta)


# ----------------------------------------------------------------------------- exact cut faces

CUT_FACES = ("jagged", "exact")
EDGE_SPACING = 0.6      # arc spacing of the samples on an exact cut face, in mean spacings h
EDGE_CLEARANCE = 0.4    # random samples closer than this (x h) to a cut face are dropped
EXACT_MIN_ANGLE_DEG = 0.1   # floor on the 3-D angles of the triangles at an exact cut face (checked)


def surface_spacing(prof: Profile, n: int) -> float:
    """Mean point spacing ``h = sqrt(area / n)`` of ``n`` points on ``prof``."""
    return float(np.sqrt(prof.area / int(n)))


def _z_of_arc(prof: Profile, s):
    """Height at meridian arc length ``s`` from the apex (inverse of ``arc_from_apex``)."""
    z, _, _, arc = prof.table
    return np.interp(s, arc[::-1], z[::-1])


def face_points(prof: Profile, s, cut: str, alpha0_deg: float, side: int,
                pitch_deg: float = 45.0, core: float = 0.1, R: float = 1.0):
    """Points at meridian arc lengths ``s`` on one face of the cut, on the surface.

    The face ``side`` = +1 (left, counter-clockwise of the bisector) is the
    curve ``theta = theta_c(r) + alpha0/2`` of the surface, ``side`` = -1 the
    curve ``theta_c(r) - alpha0/2`` (:func:`umbrella.cuts.cut_centreline`),
    i.e. exactly the boundary of :func:`umbrella.cuts.in_cut`'s wedge.
    Returns ``(len(s), 3)`` points with r = prof.r(z) exactly.
    """
    from .cuts import cut_centreline

    z = _z_of_arc(prof, np.asarray(s, dtype=float))
    r = prof.r(z)
    th = cut_centreline(r, cut, pitch_deg, core, R) + side * np.deg2rad(alpha0_deg) / 2.0
    return np.column_stack([r * np.cos(th), r * np.sin(th), z])


def sample_face(prof: Profile, cut: str, alpha0_deg: float, side: int, spacing: float,
                pitch_deg: float = 45.0, core: float = 0.1, R: float = 1.0, fine: float = 0.02):
    """Samples of one cut face from the apex (excluded) to the rim (included).

    The face curve (:func:`face_points`) is tabulated every ``fine * spacing``
    of meridian arc; its 3-D arc length L is split into ``ceil(L / spacing)``
    equal parts, so consecutive samples are at most ``spacing`` apart along the
    curve and the last one is the face's corner on the rim (z = 0).

    Returns ``(samples (k, 3), fine_curve (m, 3))``; the fine curve (apex
    included) is what distances to the face are measured against.
    """
    S = float(prof.table[3][0])
    sf = np.linspace(0.0, S, int(np.ceil(S / (fine * spacing))) + 1)
    cf = face_points(prof, sf, cut, alpha0_deg, side, pitch_deg, core, R)
    Lf = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(cf, axis=0), axis=1))]
    m = max(1, int(np.ceil(Lf[-1] / spacing)))
    sk = np.interp(Lf[-1] * np.arange(1, m + 1) / m, Lf, sf)
    sk[-1] = S
    return face_points(prof, sk, cut, alpha0_deg, side, pitch_deg, core, R), cf


def _narrow_wedge(prof, arc, h, cut, alpha0_deg, pitch_deg, core, R):
    """Why exact faces do not fit at arc ``arc`` from the apex: the narrower of the two
    wedges there -- the cut (alpha0) or the material left (360 - alpha0) -- measured
    across its faces.  A spiral's faces are logarithmic spirals offset in azimuth, so
    outside its radial core they lie r * angle * sin(pitch) apart, not r * angle: at
    pitch 5 deg a 30 deg cut is 11x thinner across than its angle says."""
    r = float(prof.r(_z_of_arc(prof, arc)))
    flat = cut == "spiral" and r > core * R and pitch_deg < 90.0
    s = float(np.sin(np.deg2rad(pitch_deg))) if flat else 1.0
    cut_w, left_w = (r * np.deg2rad(a) * s for a in (alpha0_deg, 360.0 - alpha0_deg))
    what, angle, w = (("the cut", alpha0_deg, cut_w) if cut_w <= left_w
                      else ("the material left", 360.0 - alpha0_deg, left_w))
    across = f"r {r:.3g} x {angle:g} deg" + (f" x sin(pitch {pitch_deg:g} deg)" if flat else "")
    fix = ("raise mesh.spiral_pitch_deg or mesh.points_per_surface" if flat and s < 1 / 3
           else "raise mesh.points_per_surface, or cut " + ("wider" if what == "the cut" else "narrower"))
    return (f"{what} is {w:.3g} wide across its faces there ({across}), against a point spacing of "
            f"{h:.3g}: too thin for exact faces at this spacing ({fix})")


def _exact_surface(prof, xyz, h, cut, alpha0_deg, pitch_deg, core, R, min_angle_deg,
                   max_mouth, where):
    """One surface of an exact cut: (points, is_face, kept_index, triangles, report).

    ``xyz`` are the surface's random samples; kept are those outside the wedge
    and at least ``EDGE_CLEARANCE * h`` from both faces (``kept_index`` into
    ``xyz``).  The points are the kept samples, then the apex, then the left and
    the right face samples.  Triangles: the plane Delaunay triangulation
    (:func:`plane_coords`) restricted to the kept side of the wedge, rim
    slivers peeled and rim notches closed as for the jagged meshes, the cut
    faces untouched.
    """
    from scipy.spatial import Delaunay

    from .cuts import angular_offset, in_cut

    faces, fine = zip(*(sample_face(prof, cut, alpha0_deg, side, EDGE_SPACING * h,
                                    pitch_deg, core, R) for side in (1, -1)))
    near = cKDTree(np.vstack(fine)).query(xyz, k=1)[0] < EDGE_CLEARANCE * h
    kept = np.flatnonzero(~near & ~in_cut(xyz, cut, alpha0_deg, pitch_deg, core, R))
    apex = np.array([[0.0, 0.0, float(prof.z_apex)]])
    pts = np.vstack([xyz[kept], apex, faces[0], faces[1]])
    n, nk = len(pts), len(kept)
    is_face = np.zeros(n, dtype=bool)
    is_face[nk:] = True
    left = np.arange(nk + 1, nk + 1 + len(faces[0]))
    right = np.arange(left[-1] + 1, n)
    P2 = plane_coords(prof, pts)
    dt = Delaunay(P2)
    if len(getattr(dt, "coplanar", [])):
        raise MeshError(f"{where}: Delaunay left {len(dt.coplanar)} points out")
    tri = np.asarray(dt.simplices, dtype=np.int64)
    # ccw in the plane = outward on the surface (module docstring)
    a, b, c = P2[tri[:, 0]], P2[tri[:, 1]], P2[tri[:, 2]]
    cw = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    # drop the triangles of the wedge: plane centroid inside it.  Classified in the
    # plane, where the triangulation lives (a 3-D centroid lies inside the surface,
    # at a smaller radius, which moves a spiral's theta_c)
    cen = P2[tri].mean(axis=1)
    s_c = np.hypot(cen[:, 0], cen[:, 1])
    r_c = prof.r(_z_of_arc(prof, s_c))
    on_surf = np.column_stack([r_c * cen[:, 0] / s_c, r_c * cen[:, 1] / s_c, np.zeros(len(cen))])
    off = np.abs(angular_offset(on_surf, cut, pitch_deg, core, R))
    tri = tri[off >= np.deg2rad(alpha0_deg) / 2.0]
    # every face segment (apex -> first sample -> ... -> rim corner) must be an edge
    uk, _, _, _ = _edge_table(tri, n)
    have = set(uk.tolist())
    for chain in (np.r_[nk, left], np.r_[nk, right]):
        lo, hi = np.minimum(chain[:-1], chain[1:]), np.maximum(chain[:-1], chain[1:])
        missing = np.flatnonzero(~np.isin(lo * n + hi, list(have)))
        if len(missing):
            arc = float(np.linalg.norm(P2[chain[missing[0]]]))
            raise MeshError(f"{where}: {len(missing)} cut-face segments are not Delaunay "
                            f"edges (first at arc {arc:.2f}); "
                            + _narrow_wedge(prof, arc, h, cut, alpha0_deg, pitch_deg, core, R))
    tri, peeled = _peel_hull_slivers(tri, pts, n, min_angle_deg, max_mouth * h, protect=is_face)
    tri, notches = _fill_rim_notches(tri, pts, P2, n, max_mouth * h, min_angle_deg,
                                     protect=is_face)
    used = np.zeros(n, dtype=bool)
    used[tri.ravel()] = True
    if not used[is_face].all():
        raise MeshError(f"{where}: {int((~used[is_face]).sum())} cut-face points in no triangle")
    rep = dict(peeled=int(peeled), notches=int(notches), dropped_near_face=int(near.sum()),
               face_points=int(is_face.sum()))
    # points in no triangle (random samples cut off by the rim peeling) are dropped
    keep = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    rep["unreferenced"] = int(n - len(keep))
    return pts[keep], is_face[keep], kept[keep[keep < nk]], remap[tri], rep


def triangle_quality(xyz, tri, prof: Profile | None = None) -> dict:
    """Quality of triangles ``tri`` over points ``xyz``: minimum 3-D angle (deg),
    minimum area, and with ``prof`` the number whose normal points inward."""
    p = np.asarray(xyz, float)[np.asarray(tri, dtype=np.int64)]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = dict(min_angle_deg=float(_min_angles(p).min()) if len(p) else float("nan"),
               min_area=float(0.5 * np.linalg.norm(nrm, axis=1).min()) if len(p) else 0.0)
    if prof is not None:
        ref = surface_normals(prof, p.mean(axis=1))
        out["inverted"] = int(np.sum(np.einsum("ij,ij->i", nrm, ref) <= 0))
    return out


def apply_exact_cut(base: dict, profiles: dict, cut: str, alpha0_deg: float,
                    pitch_deg: float = 45.0, core: float = 0.1, cross_neighbours: int = 3,
                    min_angle_deg: float = 10.0, max_mouth: float = 3.0) -> dict:
    """Cut a base mesh with *exact* (conforming) cut faces and build its springs.

    Per surface (mean spacing h = sqrt(area / points_per_surface)): the base
    mesh's random samples inside the wedge or within ``EDGE_CLEARANCE * h`` of
    a cut face are dropped; every other sample is kept with its base_id and
    exact position (so replicate i has the same samples away from the cut
    under every cut); the two face curves ``theta = theta_c(r) +- alpha0/2``
    are sampled at arc spacing <= ``EDGE_SPACING * h`` from the apex to the
    rim (:func:`sample_face`) and the apex point (r = 0) is added; the points
    are triangulated by Delaunay in the plane parametrisation and the wedge's
    triangles deleted, which is the constrained Delaunay triangulation of the
    kept side (checked: every face segment is an edge, else
    :class:`MeshError`).  The base triangles are not used.

    Guarantees (each checked, :class:`MeshError` otherwise): each surface is a
    disc (:func:`assert_disc`) whose boundary is the rim plus the two faces;
    every triangle is outward-oriented with positive area, and those touching a
    face have 3-D angles >= ``EXACT_MIN_ANGLE_DEG`` (away from the faces the
    smallest angles are set by near-coincident random samples, the same in
    both modes: ~0.1 deg at 4000 points); no triangle and no cross spring crosses the
    wedge (a cross spring whose midpoint lies inside the wedge is dropped);
    ``cut_edge`` is True exactly for the face samples and the apex, which lie
    on the cut surface to rounding.

    Returns the dict of :func:`apply_cut` (new points have base_id -1).
    """
    from .cuts import in_cut, side_of_bisector

    if cut not in ("linear", "spiral"):
        raise ValueError(f"exact cut faces need a linear or spiral cut, got {cut!r}")
    if not 0.0 < alpha0_deg < 360.0:
        raise ValueError(f"alpha0_deg must be in (0, 360), got {alpha0_deg}")
    P = base["points"]
    meta = dict(base.get("meta", {}))
    xyz = P[["x", "y", "z"]].to_numpy(dtype=float)
    base_id = P["base_id"].to_numpy(dtype=np.int64)
    surf = P["surface"].to_numpy(dtype=object)
    R = float(np.hypot(xyz[:, 0], xyz[:, 1]).max())
    npts = int(meta.get("points_per_surface", 0)) or None
    meta.update(cut=cut, alpha0_deg=float(alpha0_deg), pitch_deg=float(pitch_deg),
                core=float(core), R=R, cross_neighbours=int(cross_neighbours),
                cut_faces="exact", edge_spacing=EDGE_SPACING, edge_clearance=EDGE_CLEARANCE)
    frames, tri_frames, spring_frames, offset = [], [], [], 0
    for s in SURFACES:
        on = np.flatnonzero(surf == s)
        prof = profiles[s]
        h = surface_spacing(prof, npts or len(on))
        where = f"exact {cut} cut of {alpha0_deg} deg, {s} surface"
        pts, face, kept, tri, rep = _exact_surface(prof, xyz[on], h, cut, alpha0_deg, pitch_deg,
                                                   core, R, min_angle_deg, max_mouth, where)
        assert_disc(tri, len(pts), where=where)
        q = triangle_quality(pts, tri, prof)
        qf = triangle_quality(pts, tri[face[tri].any(axis=1)])
        if q["inverted"] or not q["min_area"] > 0 or not qf["min_angle_deg"] >= EXACT_MIN_ANGLE_DEG:
            raise MeshError(f"{where}: {q['inverted']} inward triangles, minimum area "
                            f"{q['min_area']:.3g}, minimum angle at the faces "
                            f"{qf['min_angle_deg']:.3g} deg (floor {EXACT_MIN_ANGLE_DEG})")
        tri = _canonical_triangles(tri)
        bid = np.full(len(pts), -1, dtype=np.int64)
        bid[:len(kept)] = base_id[on][kept]
        frames.append(pd.DataFrame({"base_id": bid, "x": pts[:, 0], "y": pts[:, 1],
                                    "z": pts[:, 2], "surface": s, "cut_edge": face}))
        tn = tri + offset
        tri_frames.append(pd.DataFrame({"a": tn[:, 0], "b": tn[:, 1], "c": tn[:, 2],
                                        "surface": s}))
        e = _unique_edges(tn)
        spring_frames.append(pd.DataFrame({"i": e[:, 0], "j": e[:, 1], "kind": s}))
        offset += len(pts)
        meta.update({f"spacing_{s}": h, f"min_angle_deg_{s}": q["min_angle_deg"],
                     f"min_angle_deg_at_face_{s}": qf["min_angle_deg"],
                     f"removed_by_cut_{s}": int(len(on) - len(kept)),
                     f"dropped_near_face_{s}": rep["dropped_near_face"],
                     f"face_points_{s}": rep["face_points"],
                     f"rim_peeled_{s}": rep["peeled"], f"rim_notches_filled_{s}": rep["notches"],
                     f"dropped_unreferenced_after_cut_{s}": rep["unreferenced"]})
    points = pd.concat(frames, ignore_index=True)
    points.insert(0, "id", np.arange(len(points), dtype=np.int64))
    pos = points[["x", "y", "z"]].to_numpy()
    cross = _cross_pairs(pos, points["surface"].to_numpy(dtype=object), cross_neighbours)
    # a pair bridges the wedge if its ends are on opposite sides of the bisector and
    # its segment (sampled at 31 interior points) enters the wedge by more than rounding
    side = side_of_bisector(pos, cut, pitch_deg, core, R)
    enters = np.zeros(len(cross), dtype=bool)
    for t in np.linspace(0.0, 1.0, 33)[1:-1]:
        seg = (1.0 - t) * pos[cross[:, 0]] + t * pos[cross[:, 1]]
        enters |= in_cut(seg, cut, alpha0_deg - 1e-7, pitch_deg, core, R)
    bridging = enters & (side[cross[:, 0]] != side[cross[:, 1]])
    meta["cross_dropped_bridging"] = int(bridging.sum())
    cross = cross[~bridging]
    spring_frames.append(pd.DataFrame({"i": cross[:, 0], "j": cross[:, 1], "kind": "cross"}))
    return _finish_mesh(points, spring_frames, tri_frames, meta)
