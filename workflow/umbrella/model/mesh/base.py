"""The uncut base mesh: both surfaces sampled, triangulated, repaired and checked."""

from __future__ import annotations

import numpy as np
import pandas as pd

from umbrella.model.geometry import SURFACES
from umbrella.model.mesh.sampling import replicate_seeds, sample_surface
from umbrella.model.mesh.topology import assert_disc
from umbrella.model.mesh.triangulate import triangulate
RIM_Z_MAX = 6.0  # default bound on the rim's highest vertex, in mean spacings


def canonical_triangles(tri):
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
        tri = canonical_triangles(tri) + offset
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
