"""The springs of a cut mesh: triangle edges on each surface and cross springs between them."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from umbrella.model.geometry import SURFACES
from umbrella.model.mesh.topology import check_disc, directed_edges


def unique_edges(tri):
    e = np.sort(directed_edges(tri), axis=1)
    return np.unique(e, axis=0)


def cross_pairs(pos, surf, cross_neighbours):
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


def finish_mesh(points, spring_frames, tri_frames, meta):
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
