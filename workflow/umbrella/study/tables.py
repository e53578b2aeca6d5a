"""The table contract: column names, dtypes, units and meanings, defined once.

``RUN_COLUMNS`` is the schema of ``results/tables/runs.parquet`` (one row per
relaxation) and of each per-run row file; ``SUMMARY_KEYS`` and
``SUMMARY_STATS`` define ``results/tables/summary.parquet`` (mean, std, n
over mesh replicates per parameter point); ``FIT_COLUMNS`` define
``results/tables/closure_fit.parquet``.  README's column tables are generated
from these dicts (``markdown_table``) and a test checks they agree.
"""

from __future__ import annotations

import numpy as np

# name: (dtype, unit, description)
RUN_COLUMNS = {
    "scene": ("string", "", "scene name (config `scenes`)"),
    "cut": ("string", "", "cut type: linear | spiral | none"),
    "angle": ("float64", "deg", "theoretical cut opening angle alpha0"),
    "mesh": ("int64", "", "mesh replicate index"),
    "lambda0": ("float64", "", "lambda_rr at the apex (r = 0)"),
    "lambdaR": ("float64", "", "lambda_rr at the widest radius R"),
    "p": ("float64", "", "power of r/R in lambda_rr"),
    "solver": ("string", "", "relaxation solver"),
    "converged": ("bool", "", "solver met its stopping criterion"),
    "message": ("string", "", "solver's account of how it stopped"),
    "iterations": ("int64", "", "Newton iterations or overdamped steps"),
    "max_force": ("float64", "force", "max over points of |F| at the final state (equilibrium residual)"),
    "energy": ("float64", "energy", "final elastic energy sum k/2 (l - L)^2"),
    "energy_initial": ("float64", "energy", "elastic energy of the pre-strained initial state"),
    "wall_s": ("float64", "s", "solver wall time"),
    "n_points": ("int64", "", "points in the cut mesh"),
    "n_springs": ("int64", "", "springs in the cut mesh"),
    "alpha_initial": ("float64", "deg", "cut angle before relaxation, mean of the two surfaces"),
    "alpha_final": ("float64", "deg", "cut angle after relaxation, mean of the two surfaces (negative: over-closed)"),
    "alpha_ratio": ("float64", "", "mean over surfaces of alpha_final/alpha_initial"),
    "alpha_ratio_outer": ("float64", "", "alpha_final/alpha_initial on the exumbrella"),
    "alpha_ratio_inner": ("float64", "", "alpha_final/alpha_initial on the subumbrella"),
    "alpha_initial_outer": ("float64", "deg", "initial cut angle, exumbrella"),
    "alpha_initial_inner": ("float64", "deg", "initial cut angle, subumbrella"),
    "alpha_final_outer": ("float64", "deg", "final cut angle, exumbrella"),
    "alpha_final_inner": ("float64", "deg", "final cut angle, subumbrella"),
    "d3d_ratio": ("float64", "", "signed 3D tip distance, final/initial, mean of surfaces"),
    "d2d_ratio": ("float64", "", "signed xy-projected tip distance, final/initial, mean of surfaces"),
    "height_ratio": ("float64", "", "height z_max - z_min, final/initial, mean of surfaces"),
    "height_ratio_outer": ("float64", "", "height ratio, exumbrella"),
    "height_ratio_inner": ("float64", "", "height ratio, subumbrella"),
    "radius_rim_ratio": ("float64", "", "mean radius of the rim band, final/initial, mean of surfaces"),
    "radius_rim_ratio_outer": ("float64", "", "rim radius ratio, exumbrella"),
    "radius_rim_ratio_inner": ("float64", "", "rim radius ratio, subumbrella"),
    "radius_widest_ratio": ("float64", "", "mean radius of the widest band, final/initial, mean of surfaces"),
    "radius_widest_ratio_outer": ("float64", "", "widest radius ratio, exumbrella"),
    "radius_widest_ratio_inner": ("float64", "", "widest radius ratio, subumbrella"),
    "closure_class": ("string", "", "under | proper | over (alpha_ratio vs metrics.proper_band); uncut; "
                      "undefined (no metrics); unconverged (solver did not converge: no class); "
                      "unresolved (cut_resolved false: no class)"),
    "cut_resolved": ("bool", "", "the mesh resolves the cut: alpha0, the material left 360 - alpha0 and "
                     "|alpha_initial - alpha0| within the angle bound 4 h/r_tip deg (h median surface "
                     "spring length, r_tip mean tip radius); true when uncut"),
    "rim_radius_initial": ("float64", "length", "rim radius R before relaxation"),
    "rim_radius_final": ("float64", "length", "rim radius rho after relaxation (c2's meaning)"),
    "rim_stretch": ("float64", "", "circumferential stretch k of the rim material"),
    "c1_measured": ("float64", "length", "k R - rho measured from the run (c1's meaning)"),
    "c2_measured": ("float64", "length", "rho measured from the run (c2's meaning)"),
    "alpha_ratio_wide_tips": ("float64", "", "alpha ratio with the tip interval metrics.tip_z_wide (Supp. S2b)"),
    "rim_gap": ("float64", "length", "signed opening between the cut faces at the rim, final (mean of the "
                "faces' outermost points, then of the surfaces; negative: passed through); NaN uncut"),
    "rim_gap_ratio": ("float64", "", "rim_gap final/initial"),
    "contact_fraction": ("float64", "", "fraction of the cut length (both faces, both surfaces) in "
                         "contact at the final state; NaN without the contact effect"),
    "contact_force": ("float64", "force", "load carried across the wound: half the sum over points of "
                      "|contact force| at the final state; NaN without the contact effect"),
    "config_hash": ("string", "", "hash of every config value the run depends on"),
    "mesh_hash": ("string", "", "content hash of the cut mesh the run read (meshio.content_hash)"),
    "code_hash": ("string", "", "content hash of the package source that computed the row "
                  "(umbrella.study.provenance.code_hash)"),
    "version": ("string", "", "umbrella package version"),
}

# closure_class of a row whose solver did not converge: its last state is no
# equilibrium, so it is not classed (and summaries use converged rows only)
UNCONVERGED = "unconverged"
# closure_class of a row whose mesh does not resolve its cut (cut_resolved false): its
# alpha ratio measures the discretisation, so summaries, fits and phase diagrams leave it out
UNRESOLVED = "unresolved"


def usable(runs):
    """Mask of the rows whose metrics count: converged and the cut resolved (pandas)."""
    ok = runs["converged"].astype(bool)
    if "closure_class" in runs:
        ok = ok & (runs["closure_class"] != UNRESOLVED)
    return ok


def settle_row(row: dict) -> dict:
    """The contract's rule for a finished row: an unconverged run gets no closure class."""
    if not row.get("converged"):
        row["closure_class"] = UNCONVERGED
    return row


def row_key(row: dict) -> tuple:
    """A row's :data:`RUN_KEY` as the strings of its path (umbrella.study.config.run_stem)."""
    from umbrella.study.config import fmt

    def num(v):
        return str(v) if v is None else fmt(v)

    return (str(row["scene"]), str(row["cut"]), "0" if row["cut"] == "none" else num(row["angle"]),
            str(row["mesh"]), num(row["lambda0"]), num(row["lambdaR"]), num(row["p"]))


def check_row(row: dict, where="row"):
    """Raise ValueError naming ``where`` when a row breaks the contract's rules."""
    if row.get("converged") is False and row.get("closure_class") != UNCONVERGED:
        raise ValueError(f"{where}: converged is false but closure_class is "
                         f"{row.get('closure_class')!r}; accepted: {UNCONVERGED!r} (rerun the relaxation)")


# Columns whose values legitimately differ between identical reruns.
TIMING_COLUMNS = ("wall_s",)

# one relaxation of a study: the columns that name it in runs.parquet
RUN_KEY = ("scene", "cut", "angle", "mesh", "lambda0", "lambdaR", "p")
SUMMARY_KEYS = ("scene", "cut", "angle", "lambda0", "lambdaR", "p", "solver")
SUMMARY_STATS = ("alpha_ratio", "alpha_ratio_outer", "alpha_ratio_inner", "d3d_ratio",
                 "d2d_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio",
                 "alpha_final", "alpha_initial", "alpha_ratio_wide_tips",
                 "rim_radius_final", "rim_stretch", "c1_measured", "c2_measured",
                 "rim_gap_ratio", "contact_fraction", "contact_force")

FIT_COLUMNS = {
    "scene": ("string", "", "scene of the cut-angle series"),
    "cut": ("string", "", "cut type of the series"),
    "n": ("int64", "", "runs in the fit"),
    "ratio": ("float64", "", "fitted c1/c2 (the identifiable combination)"),
    "ratio_se": ("float64", "", "standard error of c1/c2"),
    "c1": ("float64", "length", "paper-procedure c1 (curve_fit, bounds 0..100, start 50)"),
    "c2": ("float64", "length", "paper-procedure c2 (bounds 100..200, start 150)"),
    "c1_measured": ("float64", "length", "mean over runs of k R - rho"),
    "c2_measured": ("float64", "length", "mean over runs of rho"),
    "ratio_measured": ("float64", "", "c1_measured/c2_measured"),
    "rmse": ("float64", "", "root-mean-square residual of the fitted law"),
}

# the gap profile of one run (results/runs/<RUN>.gap.parquet, umbrella.study.metrics.gap_profile):
# one row per cut-face point
GAP_COLUMNS = {
    "surface": ("string", "", "outer (exumbrella) | inner (subumbrella)"),
    "side": ("string", "", "left | right face of the cut (umbrella.model.cuts.side_of_bisector > 0: left)"),
    "id": ("int64", "", "point id in the cut mesh"),
    "r": ("float64", "length", "initial projected radius of the point"),
    "s": ("float64", "length", "initial distance from the surface's apex (position along the cut)"),
    "length": ("float64", "length", "cut length the point stands for (half its face segments)"),
    "opening_initial": ("float64", "length", "signed distance to the opposite face's material point at "
                        "the same s, initial state (exact wedge: 2 r sin(alpha0/2))"),
    "opening": ("float64", "length", "the same, final state (negative: the faces passed each other)"),
    "distance": ("float64", "length", "distance to the opposite wall from the contact engine; NaN "
                 "without contact"),
    "in_contact": ("bool", "", "the contact engine counts the point as touching; null without contact"),
    "force": ("float64", "force", "|contact force| on the point; NaN without contact"),
}


def frame_table(df, columns):
    """A pyarrow Table of a DataFrame with exactly ``columns`` (in order, contract dtypes)."""
    import pyarrow as pa

    missing = [k for k in columns if k not in df]
    if missing:
        raise KeyError(f"table lacks contract columns {missing}")
    arrays = [pa.array([None if v is None else v for v in df[k].tolist()], type=_arrow_type(dt))
              for k, (dt, _, _) in columns.items()]
    return pa.Table.from_arrays(arrays, schema=arrow_schema(columns))


def summary_columns():
    """Column names of summary.parquet: keys, then mean/std per stat, then n."""
    cols = list(SUMMARY_KEYS)
    for s in SUMMARY_STATS:
        cols += [f"{s}_mean", f"{s}_std"]
    return cols + ["n", "n_converged", "n_unresolved"]


def _arrow_type(dtype):
    import pyarrow as pa

    return {"string": pa.string(), "float64": pa.float64(), "int64": pa.int64(),
            "bool": pa.bool_()}[dtype]


def arrow_schema(columns=RUN_COLUMNS):
    """pyarrow schema for a column dict."""
    import pyarrow as pa

    return pa.schema([(k, _arrow_type(v[0])) for k, v in columns.items()])


def row_table(row: dict, columns=RUN_COLUMNS):
    """A one-row pyarrow Table with exactly ``columns`` (missing -> null, extra -> error)."""
    import pyarrow as pa

    extra = set(row) - set(columns)
    if extra:
        raise KeyError(f"row has columns not in the contract: {sorted(extra)}")
    arrays = []
    for k, (dt, _, _) in columns.items():
        v = row.get(k)
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            v = v.item()
        arrays.append(pa.array([v], type=_arrow_type(dt)))
    return pa.Table.from_arrays(arrays, schema=arrow_schema(columns))


def markdown_table(columns=RUN_COLUMNS):
    """README rendering of a column dict."""
    lines = ["| column | dtype | unit | meaning |", "|---|---|---|---|"]
    for k, (dt, unit, desc) in columns.items():
        lines.append(f"| `{k}` | {dt} | {unit} | {desc} |")
    return "\n".join(lines)


def summarise(runs):
    """summary.parquet from runs (pandas): mean, std (ddof=1), n per parameter point.

    Only converged rows whose cut the mesh resolves (:func:`usable`) enter the
    statistics; ``n``, ``n_converged`` and ``n_unresolved`` say how many rows there were.
    """
    import pandas as pd

    keys = list(SUMMARY_KEYS)
    ok = runs[usable(runs)]
    g = ok.groupby(keys, dropna=False)
    stats = g[list(SUMMARY_STATS)].agg(["mean", "std"])
    stats.columns = [f"{a}_{b}" for a, b in stats.columns]
    unresolved = (runs["closure_class"] == UNRESOLVED) if "closure_class" in runs else False
    counts = runs.assign(_unresolved=unresolved).groupby(keys, dropna=False).agg(
        n=("converged", "size"), n_converged=("converged", "sum"), n_unresolved=("_unresolved", "sum"))
    out = counts.join(stats, how="left").reset_index()
    for c in ("n", "n_converged", "n_unresolved"):
        out[c] = out[c].astype("int64")
    return out[summary_columns()].sort_values(keys).reset_index(drop=True) if len(out) else \
        pd.DataFrame(columns=summary_columns())


def compare_minima(a, b, energy_rtol=1e-6):
    """Which minimum two runs tables found for the same runs (e.g. the default solver vs
    the error-controlled flow, ``relax.path_rtol``).

    ``a``, ``b``: runs tables (pandas) of the same study; rows are matched on
    :data:`RUN_KEY` (a run missing from either is an error).  Returns one row
    per run with both energies, ``energy_rel`` = (E_a - E_b) / |E_b|,
    ``same_minimum`` (|energy_rel| <= ``energy_rtol``: on a non-convex
    energy, two different minima differ far more than a converged solve's
    1e-12), the alpha ratios and their difference, both closure classes and
    ``class_changed``, and whether both runs converged.
    """
    keys = list(RUN_KEY)
    cols = keys + ["energy", "alpha_ratio", "closure_class", "converged"]
    for name, t in (("a", a), ("b", b)):
        missing = [c for c in cols if c not in t.columns]
        if missing:
            raise ValueError(f"runs table {name}: missing columns {missing}")
        if t.duplicated(keys).any():
            raise ValueError(f"runs table {name}: duplicate runs for the key {keys}")
    m = a[cols].merge(b[cols], on=keys, how="outer", suffixes=("_a", "_b"), indicator=True)
    unmatched = m[m["_merge"] != "both"]
    if len(unmatched):
        raise ValueError(f"{len(unmatched)} runs are in only one of the tables, e.g. "
                         f"{unmatched.iloc[0][keys].to_dict()}")
    m = m.drop(columns="_merge")
    m["energy_rel"] = (m["energy_a"] - m["energy_b"]) / m["energy_b"].abs()
    m["same_minimum"] = m["energy_rel"].abs() <= energy_rtol
    m["alpha_diff"] = m["alpha_ratio_a"] - m["alpha_ratio_b"]
    m["class_changed"] = m["closure_class_a"] != m["closure_class_b"]
    m["both_converged"] = m["converged_a"].astype(bool) & m["converged_b"].astype(bool)
    out = m.sort_values(keys).reset_index(drop=True)
    out.attrs["energy_rtol"] = energy_rtol
    return out


def minima_report(m):
    """Text summary of :func:`compare_minima`'s table (a = default, b = reference)."""
    same = int(m["same_minimum"].sum())
    lines = [f"{same} of {len(m)} runs in the same minimum (|dE|/E <= {m.attrs['energy_rtol']:g}); "
             f"{int((~m['same_minimum'] & (m['energy_rel'] < 0)).sum())} lower, "
             f"{int((~m['same_minimum'] & (m['energy_rel'] > 0)).sum())} higher; "
             f"closure class changed in {int(m['class_changed'].sum())}; "
             f"both converged in {int(m['both_converged'].sum())}"]
    diff = m[~m["same_minimum"]]
    for _, r in diff.iterrows():
        lines.append("  " + ", ".join(f"{k} {r[k]}" for k in RUN_KEY)
                     + f": E {r['energy_a']:.6g} vs {r['energy_b']:.6g}, alpha ratio {r['alpha_ratio_a']:.4f} "
                       f"vs {r['alpha_ratio_b']:.4f} ({r['closure_class_a']} vs {r['closure_class_b']})")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m umbrella.study.tables RUNS_A RUNS_B
    import sys

    import pandas as pd

    if len(sys.argv) != 3:
        sys.exit("usage: python -m umbrella.study.tables RUNS_A.parquet RUNS_B.parquet")
    print(minima_report(compare_minima(pd.read_parquet(sys.argv[1]), pd.read_parquet(sys.argv[2]))))
