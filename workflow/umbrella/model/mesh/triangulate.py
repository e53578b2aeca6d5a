"""One surface's triangulation (Open3D's ball pivoting, as in the paper, or a planar
Delaunay) and its repair into a disc (:func:`repair_disc`).  Open3D is imported only
inside :func:`triangulate`."""

from __future__ import annotations

import numpy as np

from umbrella.model.geometry import Profile, surface_normals
from umbrella.model.mesh.sampling import plane_coords
from umbrella.model.mesh.topology import (
    MeshError, assert_disc, boundary_loops, check_disc, corner_fans, edge_table, vertex_labels
)
METHODS = ("ball_pivoting", "delaunay")
BPA_RADII = (1.0, 1.5, 2.0, 3.0)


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
    uk, inv, cnt, de = edge_table(tri, n_points)
    bad_t = np.zeros(len(tri), dtype=bool)
    bad_t[np.arange(len(inv))[cnt[inv] > 2] // 3] = True
    n_edge_bad = int(bad_t.sum())
    tri = tri[~bad_t]
    uk, inv, cnt, de = edge_table(tri, n_points)
    bad_t = np.zeros(len(tri), dtype=bool)
    fans, _ = corner_fans(tri, inv, cnt, de)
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
    uk, _, _, _ = edge_table(tri, n_points)
    labels = vertex_labels(uk // n_points, uk % n_points, n_points)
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


def min_angles(p):
    """Minimum interior angle (degrees) of triangles p: (m, 3, dim)."""
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    ln = np.linalg.norm(e, axis=2)
    cosang = np.stack([-np.einsum("ij,ij->i", e[:, j - 1], e[:, j])
                       / (ln[:, j - 1] * ln[:, j]) for j in range(3)], axis=1)
    return np.degrees(np.arccos(np.clip(cosang.max(axis=1), -1, 1)))


def fill_rim_notches(tri, xyz, P2, n_points, max_mouth, min_angle_deg, protect=None):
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
    uk, _, _, _ = edge_table(tri, n_points)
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
            ang = min_angles(xyz[np.column_stack([a[cand], c[cand], b[cand]])])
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
    uk, inv, cnt, de = edge_table(tri, n_points)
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


def peel_hull_slivers(tri, xyz, n_points, min_angle_deg, max_edge, protect=None):
    """Remove boundary triangles with one boundary edge and an interior opposite
    vertex whose 3-D minimum angle is below ``min_angle_deg`` or whose boundary
    edge is longer than ``max_edge`` (Delaunay hull slivers and long chords
    along the rim), repeatedly.  Keeps every point referenced.  With
    ``protect`` (bool per point), a triangle whose boundary edge joins two
    protected points (a segment of an exact cut face) is never removed."""
    removed = 0
    for _ in range(1000):
        uk, inv, cnt, de = edge_table(tri, n_points)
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
        bad_sel = (min_angles(xyz[tri[cand]]) < min_angle_deg) | (blen > max_edge)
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
        tri, rep["peeled_rim_triangles"] = peel_hull_slivers(tri, xyz, n, min_angle_deg,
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
    tri, rep["rim_notches_filled"] = fill_rim_notches(tri, xyz, P2, n, max_mouth * h,
                                                       min_angle_deg)
    final = assert_disc(tri, n, xyz[:, 2], allow_unreferenced=True, where=where)
    rim = boundary_loops(tri, n)[0]
    if _winding_about_origin(rim, P2) != 1:
        raise MeshError(f"{where}: the boundary loop does not wind once around the apex")
    rep["unreferenced"] = final["unreferenced"]
    rep["rim_loop"] = final["loops_z"][0]
    return tri, rep
