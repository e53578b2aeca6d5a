"""Exact (conforming) cut faces (``mesh.cut_faces: exact``): each surface re-triangulated
with points sampled on the two face curves of the wedge, so that the faces are the cut's
own curves rather than the jagged edge of removed triangles (:func:`apply_exact_cut`)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from umbrella.model.cuts import in_cut
from umbrella.model.geometry import Profile, surface_normals, SURFACES
from umbrella.model.mesh.base import canonical_triangles
from umbrella.model.mesh.sampling import plane_coords
from umbrella.model.mesh.springs import cross_pairs, finish_mesh, unique_edges
from umbrella.model.mesh.topology import MeshError, assert_disc, edge_table
from umbrella.model.mesh.triangulate import fill_rim_notches, min_angles, peel_hull_slivers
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
    curve ``theta_c(r) - alpha0/2`` (:func:`umbrella.model.cuts.cut_centreline`),
    i.e. exactly the boundary of :func:`umbrella.model.cuts.in_cut`'s wedge.
    Returns ``(len(s), 3)`` points with r = prof.r(z) exactly.
    """
    from umbrella.model.cuts import cut_centreline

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

    from umbrella.model.cuts import angular_offset, in_cut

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
    uk, _, _, _ = edge_table(tri, n)
    have = set(uk.tolist())
    for chain in (np.r_[nk, left], np.r_[nk, right]):
        lo, hi = np.minimum(chain[:-1], chain[1:]), np.maximum(chain[:-1], chain[1:])
        missing = np.flatnonzero(~np.isin(lo * n + hi, list(have)))
        if len(missing):
            arc = float(np.linalg.norm(P2[chain[missing[0]]]))
            raise MeshError(f"{where}: {len(missing)} cut-face segments are not Delaunay "
                            f"edges (first at arc {arc:.2f}); "
                            + _narrow_wedge(prof, arc, h, cut, alpha0_deg, pitch_deg, core, R))
    tri, peeled = peel_hull_slivers(tri, pts, n, min_angle_deg, max_mouth * h, protect=is_face)
    tri, notches = fill_rim_notches(tri, pts, P2, n, max_mouth * h, min_angle_deg,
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
    out = dict(min_angle_deg=float(min_angles(p).min()) if len(p) else float("nan"),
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
    from umbrella.model.cuts import in_cut, side_of_bisector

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
        tri = canonical_triangles(tri)
        bid = np.full(len(pts), -1, dtype=np.int64)
        bid[:len(kept)] = base_id[on][kept]
        frames.append(pd.DataFrame({"base_id": bid, "x": pts[:, 0], "y": pts[:, 1],
                                    "z": pts[:, 2], "surface": s, "cut_edge": face}))
        tn = tri + offset
        tri_frames.append(pd.DataFrame({"a": tn[:, 0], "b": tn[:, 1], "c": tn[:, 2],
                                        "surface": s}))
        e = unique_edges(tn)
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
    cross = cross_pairs(pos, points["surface"].to_numpy(dtype=object), cross_neighbours)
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
    return finish_mesh(points, spring_frames, tri_frames, meta)
