"""The cut as the paper makes it (jagged faces): the wedge's points removed after
triangulation; exact faces are :mod:`umbrella.model.mesh.exact`'s."""

from __future__ import annotations

import numpy as np
import pandas as pd

from umbrella.model.cuts import in_cut
from umbrella.model.geometry import SURFACES
from umbrella.model.mesh.exact import CUT_FACES, apply_exact_cut
from umbrella.model.mesh.springs import cross_pairs, finish_mesh, unique_edges
from umbrella.model.mesh.topology import MeshError, edge_table, vertex_labels


def apply_cut(base: dict, cut: str, alpha0_deg: float, pitch_deg: float = 45.0,
              core: float = 0.1, cross_neighbours: int = 3,
              min_main_fraction: float = 0.5, cut_faces: str = "jagged",
              profiles: dict | None = None) -> dict:
    """Cut a base mesh and build its springs.

    ``cut_faces='exact'`` (with ``profiles``) hands a linear or spiral cut to
    :func:`apply_exact_cut`; the default ``'jagged'`` is the paper's
    construction described here (``cut='none'`` is the same in both modes).

    Points in the cut-away wedge (:func:`umbrella.model.cuts.in_cut` with R = the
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
        uk, _, _, _ = edge_table(kt, nb)
        lab = vertex_labels(uk // nb, uk % nb, nb)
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
        e = unique_edges(tn)
        spring_frames.append(pd.DataFrame({"i": e[:, 0], "j": e[:, 1], "kind": s}))
    cross = cross_pairs(xyz[kept_idx], surf[kept_idx], cross_neighbours)
    spring_frames.append(pd.DataFrame({"i": cross[:, 0], "j": cross[:, 1], "kind": "cross"}))
    return finish_mesh(points, spring_frames, tri_frames, meta)
