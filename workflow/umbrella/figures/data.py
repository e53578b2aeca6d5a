"""The data a panel reads: which runs (from the config), their files, and loading them.

Pure functions of the config pick the run keys a panel draws (:func:`grid_keys`,
:func:`sweep_keys`, :func:`series_keys`, ...) and name their files
(:func:`mesh_stem`, :func:`mesh_files`, :func:`positions_files`); they run at
DAG time and import neither pandas nor matplotlib.  The rest loads and
selects: run rows (:func:`select_runs`, :func:`rows_for`, :func:`sweep_summary`,
:func:`grid_table`), final positions (:func:`umbrella.study.meshio.read_positions`), meshes and the
2D views of a state (:func:`align`, :func:`project`, :func:`cut_edge_lines`).
:class:`PanelData` hands one panel's files to its draw function, loading each
on first use.  Nothing here draws.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from umbrella.study import paths
from umbrella.study.config import fmt, runs_of_sweep, sweep_cuts
from umbrella.study.tables import RUN_KEY, UNRESOLVED, usable

MESH_PARTS = paths.MESH_PARTS

# ============================================================================ selection (DAG time)


def sweep_of(cfg, role):
    """(name, sweep dict) the config's ``figures[role]`` names, or (None, None)."""
    name = cfg["figures"].get(role)
    return (name, cfg["sweeps"][name]) if name else (None, None)


def main_p(sw):
    """The p of the single-p panels: 1 (the paper's) if swept, else the first."""
    ps = [fmt(p) for p in sw["p"]]
    return "1" if "1" in ps else ps[0]


def _first(sw):
    cut = sweep_cuts(sw)[0]
    return cut, ("0" if cut == "none" else fmt(sw["angle"][0]))


def run_key(sw, lambda0, lambdaR, p, mesh=0, cut=None, angle=None):
    c0, a0 = _first(sw)
    return dict(scene=sw["scene"], cut=cut or c0, angle=fmt(angle) if angle is not None else a0,
                mesh=str(mesh), lambda0=fmt(lambda0), lambdaR=fmt(lambdaR), p=fmt(p))


def grid_keys(sw, p=None, mesh="0"):
    """Run keys of the (lambda0, lambdaR) grid: first cut and angle, one mesh, one p."""
    cut, angle = _first(sw)
    p = fmt(p) if p is not None else main_p(sw)
    return [r for r in runs_of_sweep(sw) if r["cut"] == cut and r["angle"] == angle
            and r["mesh"] == str(mesh) and r["p"] == p]


def sweep_keys(sw, p=None):
    """All run keys of the sweep's first cut and angle (every mesh), optionally one p."""
    cut, angle = _first(sw)
    return [r for r in runs_of_sweep(sw) if r["cut"] == cut and r["angle"] == angle
            and (p is None or r["p"] == fmt(p))]


def series_keys(sw, mesh="0"):
    """Cut-angle series: one run per (cut, angle) at the sweep's first (p, lambda0, lambdaR)."""
    out = []
    for cut in sweep_cuts(sw):
        for a in sorted(sw["angle"]):
            out.append(dict(scene=sw["scene"], cut=cut, angle="0" if cut == "none" else fmt(a),
                            mesh=str(mesh), lambda0=fmt(sw["lambda0"][0]),
                            lambdaR=fmt(sw["lambdaR"][0]), p=fmt(sw["p"][0])))
    return out


def mesh_stem(key):
    """``results/meshes/<cut>_<angle>/mesh<i>``: the prefix :func:`umbrella.study.meshio.load_mesh`
    reads, of the mesh a run key ``key`` relaxes."""
    return paths.mesh_prefix(key)


def mesh_files(keys):
    """Points, springs and triangles files of the meshes of ``keys`` (each mesh once)."""
    stems = list(dict.fromkeys(mesh_stem(k) for k in keys))
    return [f"{stem}.{part}.parquet" for stem in stems for part in MESH_PARTS]


def positions_files(keys):
    """Final-positions file of each run key."""
    return [paths.run_file(k, "positions") for k in keys]


# ============================================================================ run rows

KEY_COLS = list(RUN_KEY)
_FLOATS = ["angle", "lambda0", "lambdaR", "p"]


def select_runs(runs, keys):
    """Rows of ``runs`` (any convergence) matching the run keys, in key order."""
    import pandas as pd

    if not keys:
        return runs.iloc[0:0].copy()
    k = pd.DataFrame(keys)[KEY_COLS].copy()
    k["_order"] = np.arange(len(k))
    for c in _FLOATS:
        k[c] = k[c].astype(float).round(9)
    k["mesh"] = k["mesh"].astype(int)
    r = runs.copy()
    for c in _FLOATS:
        r[c] = r[c].astype(float).round(9)
    r["mesh"] = r["mesh"].astype(int)
    for c in ("scene", "cut"):
        r[c] = r[c].astype(str)
        k[c] = k[c].astype(str)
    m = r.merge(k, on=KEY_COLS, how="inner").sort_values("_order")
    return m.drop(columns="_order").reset_index(drop=True)


def rows_for(runs, keys):
    """Exactly one row per run key, in key order; a key without a row in ``runs``
    gets a row of NaN metrics with ``converged = False`` (drawn as missing)."""
    import pandas as pd

    got = select_runs(runs, keys)
    idx = {tuple(round(float(r[c]), 9) if c in _FLOATS else str(r[c]) for c in KEY_COLS): i
           for i, r in got.iterrows()}
    out = []
    for k in keys:
        t = tuple(round(float(k[c]), 9) if c in _FLOATS else str(k[c]) for c in KEY_COLS)
        if t in idx:
            out.append(got.loc[idx[t]].to_dict())
        else:
            out.append({**{c: (float(k[c]) if c in _FLOATS else k[c]) for c in KEY_COLS},
                        "alpha_ratio": np.nan, "converged": False, "closure_class": "missing"})
    return pd.DataFrame(out)


def sweep_summary(runs, keys):
    """Mean/std/n over meshes of the sweep's own runs (``tables.summarise``)."""
    from umbrella.study.tables import summarise

    return summarise(select_runs(runs, keys))


def valid(df, col):
    """Values of ``col`` with non-converged rows, and rows whose cut the mesh does not
    resolve (closure_class unresolved), set to NaN."""
    v = df[col].astype(float).to_numpy().copy()
    if "converged" in df:
        v[~usable(df).to_numpy()] = np.nan
    return v


def missing_reason(row):
    """Why a run row has no value in a figure: 'cut unresolved', 'not converged' or 'no value'."""
    if row is None:
        return "no value"
    if row.get("closure_class") == UNRESOLVED:
        return "cut unresolved"
    return "not converged" if row.get("converged") is not None and not bool(row.get("converged")) else "no value"


def n_unresolved(df):
    """Rows of a runs table whose closure_class is unresolved."""
    return int((df["closure_class"] == UNRESOLVED).sum()) if "closure_class" in df else 0


def grid_table(df, value):
    """Pivot ``value`` to a (lambda0 x lambdaR) array: rows lambda0 ascending, cols lambdaR."""
    l0 = np.sort(df["lambda0"].astype(float).unique())
    lR = np.sort(df["lambdaR"].astype(float).unique())
    Z = np.full((len(l0), len(lR)), np.nan)
    vals = valid(df, value) if value in df else np.full(len(df), np.nan)
    for (a, b), v in zip(df[["lambda0", "lambdaR"]].astype(float).to_numpy(), vals):
        Z[np.searchsorted(l0, a), np.searchsorted(lR, b)] = v
    return l0, lR, Z


# ============================================================================ meshes and states


def align(xyz, ref):
    """Final positions in the initial frame (the metrics' rigid alignment)."""
    from umbrella.study.metrics import rigid_frame

    return rigid_frame(xyz, ref)


def mesh_xyz(mesh):
    pts = mesh["points"]
    return pts[["x", "y", "z"]].to_numpy(float)


def project(xyz, view):
    """2D coordinates of a view: top = (x, y); side = (y, z) seen from +x (into the cut)."""
    xyz = np.asarray(xyz, float)
    if view == "top":
        return xyz[:, :2]
    if view == "side":
        return xyz[:, 1:3]
    if view == "profile":
        return xyz[:, [0, 2]]
    raise ValueError(f"unknown view {view!r}; accepted: top, side, profile")


def springs_of(mesh, kinds):
    sp = mesh["springs"]
    sel = sp["kind"].isin(kinds).to_numpy()
    return sp["i"].to_numpy(int)[sel], sp["j"].to_numpy(int)[sel], sel


def bisector_side(mesh):
    """+1 / -1 per point: left / right of the cut's bisector (initial positions)."""
    from umbrella.model.cuts import side_of_bisector

    meta = mesh.get("meta", {})
    cut = meta.get("cut", "linear")
    x0 = mesh_xyz(mesh)
    R = float(meta.get("R", np.hypot(x0[:, 0], x0[:, 1]).max()))
    return side_of_bisector(x0, cut if cut in ("linear", "spiral") else "linear",
                            float(meta.get("pitch_deg", 45.0)), float(meta.get("core", 0.1)), R)


def cut_edge_lines(mesh, surfaces=("outer", "inner")):
    """The cut lines: (i, j, side) of boundary edges of each surface's triangulation
    with both ends on the cut edge (springs between cut-edge points without
    triangles).  ``side`` (+1 left, -1 right of the bisector) is that of ``i``."""
    ce = mesh["points"]["cut_edge"].to_numpy(bool)
    tri = mesh.get("triangles")
    if tri is not None and len(tri):
        t = tri.loc[tri["surface"].isin(surfaces), ["a", "b", "c"]].to_numpy(int)
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        uniq, cnt = np.unique(e, axis=0, return_counts=True)
        b = uniq[cnt == 1]
        i, j = b[:, 0], b[:, 1]
    else:
        i, j, _ = springs_of(mesh, surfaces)
    keep = ce[i] & ce[j]
    i, j = i[keep], j[keep]
    return i, j, bisector_side(mesh)[i]


def spring_strains(mesh, x_final, rest):
    """(applied L/l0 - 1, residual l/L - 1) per spring, from rest lengths ``rest``."""
    x0 = mesh_xyz(mesh)
    sp = mesh["springs"]
    i, j = sp["i"].to_numpy(int), sp["j"].to_numpy(int)
    l0 = np.linalg.norm(x0[i] - x0[j], axis=1)
    l1 = np.linalg.norm(np.asarray(x_final)[i] - np.asarray(x_final)[j], axis=1)
    rest = np.asarray(rest, float)
    return rest / l0 - 1.0, l1 / rest - 1.0


def closure_points(rows):
    """(beta [rad], closure 1 - alpha ratio, mask of the rows shown: converged, the cut
    resolved) of the rows."""
    ok = usable(rows).to_numpy() & np.isfinite(rows["alpha_ratio"].to_numpy(float))
    beta = 2 * np.pi - np.radians(rows["alpha_initial"].to_numpy(float))
    return beta[ok], 1.0 - rows["alpha_ratio"].to_numpy(float)[ok], ok


# ============================================================================ one panel's files


class PanelData:
    """One panel's input files (``inputs``: the rule's named inputs) and params,
    loaded on first use: what a panel's draw function in :mod:`.panels` reads."""

    def __init__(self, inputs, params, log=print):
        self.inputs, self.params, self.log = inputs, params, log
        self._meshes = {}

    @cached_property
    def runs(self):
        """runs.parquet, or None if the panel does not read it."""
        import pandas as pd

        return pd.read_parquet(self.inputs["runs"]) if "runs" in self.inputs else None

    @cached_property
    def fit(self):
        """closure_fit.parquet rows of the panel's scene."""
        import pandas as pd

        fit = pd.read_parquet(self.inputs["fit"])
        return fit[fit["scene"] == self.params["scene_name"]] if "scene" in fit else fit

    def mesh(self, key):
        """The mesh of run key ``key`` (each file read once)."""
        from umbrella.study.meshio import load_mesh

        stem = mesh_stem(key)
        if stem not in self._meshes:
            self._meshes[stem] = load_mesh(stem)
        return self._meshes[stem]

    @property
    def meshes(self):
        """The meshes of ``params['mesh_keys']``."""
        return [self.mesh(k) for k in self.params["mesh_keys"]]

    @cached_property
    def states(self):
        """[(key, mesh, final positions)] of ``params['state_keys']`` (``inputs['positions']``)."""
        from umbrella.study.meshio import read_positions

        out = []
        for k, path in zip(self.params["state_keys"], self.inputs.get("positions", [])):
            m = self.mesh(k)
            out.append((k, m, read_positions(path, len(m["points"]))))
        return out
