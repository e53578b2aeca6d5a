"""Is a triangulation a disc?  Edge tables, boundary loops and the checks every
surface must pass (:func:`check_disc`, :func:`assert_disc`), and :class:`MeshError`."""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components


class MeshError(ValueError):
    """A mesh that is not (or cannot be made) what the simulation needs."""


def directed_edges(tri):
    return np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1).reshape(-1, 2)


def edge_table(tri, n_points):
    """Undirected edges: unique keys, per-occurrence inverse, counts, directed edges."""
    de = directed_edges(tri)
    lo, hi = np.minimum(de[:, 0], de[:, 1]), np.maximum(de[:, 0], de[:, 1])
    key = lo * np.int64(n_points) + hi
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return uk, inv, cnt, de


def vertex_labels(edges_lo, edges_hi, n_points):
    g = sparse.coo_matrix((np.ones(len(edges_lo)), (edges_lo, edges_hi)),
                          shape=(n_points, n_points))
    return connected_components(g, directed=False)[1]


def corner_fans(tri, inv, cnt, de):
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
    uk, inv, cnt, de = edge_table(tri, n_points)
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
    uk, inv, cnt, de = edge_table(tri, n_points)
    lo, hi = uk // n_points, uk % n_points
    labels = vertex_labels(lo, hi, n_points)
    components = len(np.unique(labels[ref]))
    bmask = cnt == 1
    bverts = np.unique(np.r_[lo[bmask], hi[bmask]])
    if len(bverts):
        blab = vertex_labels(lo[bmask], hi[bmask], n_points)
        loops = len(np.unique(blab[bverts]))
    else:
        blab, loops = None, 0
    fans, misoriented = corner_fans(tri, inv, cnt, de)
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
