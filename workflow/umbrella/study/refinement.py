"""Resolution study: does closure converge under mesh refinement? (docs/refinement.md)

For each study point (a phase-diagram point: cut, angle, lambda0, lambdaR, p),
each cut-face mode (``jagged`` = the paper's construction, ``exact`` =
conforming cut faces, :func:`umbrella.model.mesh.apply_exact_cut`), each resolution
(points per surface) and each replicate, one relaxation gives the alpha
ratio, the height ratio and the rim radius ratio.  :func:`summarise` reduces
them to mean +- std per (point, mode, resolution) with the successive
differences of the means between consecutive resolutions;
:func:`converged_from` says from which resolution on every successive
difference stays within a tolerance.  Plain functions: the Snakemake rules
(workflow/rules/refinement.smk) are thin adapters.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from umbrella.model.geometry import profiles as _profiles

QUANTITIES = {  # column -> label
    "alpha_ratio": r"$\alpha_\mathrm{final}/\alpha_\mathrm{initial}$",
    "height_ratio": r"$h_\mathrm{final}/h_\mathrm{initial}$",
    "radius_rim_ratio": r"$r_\mathrm{rim,final}/r_\mathrm{rim,initial}$",
}
ROW_COLUMNS = ["point", "cut_faces", "points_per_surface", "mesh", "cut", "angle", "lambda0",
               "lambdaR", "p", "alpha_initial", "alpha_final", *QUANTITIES, "converged",
               "n_points", "wall_s"]
TOL = 0.02  # convergence tolerance on the alpha ratio per doubling (issue 18)


def study(cfg) -> dict:
    """The study's settings from the validated config's ``refinement`` section:
    ``points`` {name: dict(cut, angle, lambda0, lambdaR, p)}, ``resolutions``
    (sorted points per surface), ``meshes`` {resolution: replicates} and
    ``modes``."""
    r = cfg["refinement"]
    res = sorted(int(n) for n in r["resolutions"])
    top = max(res)
    meshes = {n: int(r["meshes_at_max"] if n == top else r["meshes"]) for n in res}
    return dict(points=r["points"], resolutions=res, meshes=meshes, modes=list(r["modes"]),
                tol=float(r["tol"]))


def jobs(cfg):
    """(points_per_surface, replicate) pairs of the study."""
    st = study(cfg)
    return [(n, i) for n in st["resolutions"] for i in range(st["meshes"][n])]


def run_replicate(base: dict, cfg, mode: str, log=None) -> pd.DataFrame:
    """Every study point on one base mesh in one cut-face mode: one row each.

    The base mesh (:func:`umbrella.model.mesh.build_base_mesh`) is cut once per
    distinct (cut, angle) and relaxed at each point with the config's
    ``relax`` and ``metrics`` settings, exactly as a relaxation job does.
    """
    from umbrella.model.mesh import apply_cut
    from umbrella.study.run import RunSpec

    mcfg = cfg["mesh"]
    profs = _profiles(cfg["geometry"])
    st = study(cfg)
    meshes, rows = {}, []
    for name, pt in st["points"].items():
        ck = (pt["cut"], float(pt["angle"]))
        if ck not in meshes:
            meshes[ck] = apply_cut(base, ck[0], ck[1], pitch_deg=mcfg["spiral_pitch_deg"],
                                   core=mcfg["spiral_core"],
                                   cross_neighbours=mcfg["cross_neighbours"], cut_faces=mode,
                                   profiles=profs)
        key = dict(lambda0=float(pt["lambda0"]), lambdaR=float(pt["lambdaR"]), p=float(pt["p"]),
                   cut=ck[0], angle=ck[1], mesh=int(base["meta"]["index"]))
        row, _ = RunSpec(key, {}, cfg["relax"], cfg["metrics"]).run(meshes[ck])  # the key's columns too
        row.update(point=name, cut_faces=mode, points_per_surface=int(base["meta"]["points_per_surface"]))
        if log:
            log(f"{name} {mode} n={row['points_per_surface']} mesh {row['mesh']}: alpha ratio "
                f"{row['alpha_ratio']:.4f} (alpha_initial {row['alpha_initial']:.3f}), "
                f"converged {row['converged']}, {row['wall_s']:.1f} s")
        rows.append({c: row[c] for c in ROW_COLUMNS})
    return pd.DataFrame(rows, columns=ROW_COLUMNS)


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean, std (ddof 1; NaN for one replicate) and count per (point, cut_faces,
    points_per_surface) of each quantity and of alpha_initial, plus ``d_<q>``:
    the change of the mean from the previous (coarser) resolution (NaN at the
    coarsest).  Rows whose solver did not converge are left out and counted in
    ``not_converged``."""
    ok = rows[rows["converged"].astype(bool)]
    keys = ["point", "cut_faces", "points_per_surface"]
    qs = ["alpha_initial", *QUANTITIES]
    g = ok.groupby(keys, sort=True)
    out = g[qs].agg(["mean", "std", "count"])
    out.columns = [f"{q}_{s}" for q, s in out.columns]
    out = out.reset_index()
    nc = rows.groupby(keys)["converged"].apply(lambda c: int((~c.astype(bool)).sum()))
    out = out.merge(nc.rename("not_converged").reset_index(), on=keys, how="right")
    out = out.sort_values(keys).reset_index(drop=True)
    for q in QUANTITIES:
        out[f"d_{q}"] = out.groupby(["point", "cut_faces"])[f"{q}_mean"].diff()
    return out


def converged_from(table: pd.DataFrame, tol: float = TOL, quantity: str = "alpha_ratio"):
    """{(point, cut_faces): smallest resolution n such that every successive
    difference of ``quantity`` between n and any finer studied resolution is
    within ``tol`` (None if the last one is not)}."""
    out = {}
    for (pt, mode), sub in table.groupby(["point", "cut_faces"]):
        sub = sub.sort_values("points_per_surface")
        n = sub["points_per_surface"].to_numpy()
        d = np.abs(sub[f"d_{quantity}"].to_numpy(float))   # d[k]: step from n[k-1] to n[k]
        good = [k for k in range(len(n)) if np.all(d[k + 1:] <= tol)]
        out[(pt, mode)] = int(n[good[0]]) if len(n) > 1 and d[-1] <= tol else None
    return out


def markdown(table: pd.DataFrame, tol: float = TOL) -> str:
    """The study table as Markdown: per point and mode, mean +- std (n replicates)
    of each quantity per resolution and the successive difference of the alpha ratio."""
    lines = []
    conv = converged_from(table, tol)
    for (pt, mode), sub in table.groupby(["point", "cut_faces"], sort=False):
        c = conv[(pt, mode)]
        lines += [f"### {pt}, {mode} (alpha ratio within {tol} per doubling from: "
                  f"{c if c else 'not reached'})", "",
                  "| points/surface | meshes | alpha_initial (deg) | alpha ratio | d alpha ratio "
                  "| height ratio | rim radius ratio |", "|---|---|---|---|---|---|---|"]
        for _, r in sub.sort_values("points_per_surface").iterrows():
            def ms(q, f="{:.4f}"):
                m, s = r[f"{q}_mean"], r[f"{q}_std"]
                return f.format(m) + ("" if not np.isfinite(s) else " ± " + f.format(s))
            d = r["d_alpha_ratio"]
            lines.append(f"| {int(r['points_per_surface'])} | {int(r['alpha_ratio_count'])} | "
                         f"{ms('alpha_initial', '{:.3f}')} | {ms('alpha_ratio')} | "
                         f"{'' if not np.isfinite(d) else f'{d:+.4f}'} | {ms('height_ratio')} | "
                         f"{ms('radius_rim_ratio')} |")
        lines.append("")
    return "\n".join(lines)


def study_label(runs, mode: str) -> str:
    """'<n> points/surface, <mode> cut faces' of a jagged study's runs table: n from its
    cut runs' n_points (both surfaces, less the wedge), rounded to 100.  (An exact mesh
    has other counts: label it from its config.)"""
    cut = runs[runs["cut"] != "none"]
    n = np.median(cut["n_points"] / (2.0 * (1.0 - cut["angle"].astype(float) / 360.0)))
    return f"{int(round(float(n), -2))} points/surface, {mode} cut faces"


def point_means(runs, lambda0, lambdaR, p, cols=("alpha_ratio", "height_ratio", "radius_rim_ratio",
                                                  "radius_widest_ratio", "c1_measured",
                                                  "c2_measured"), scene="baseline") -> pd.DataFrame:
    """Mean over converged meshes of ``cols`` per (cut, angle) of the ``scene`` runs at
    one (lambda0, lambdaR, p), with the number of meshes ``n``."""
    r = runs[(runs["scene"] == scene) & runs["converged"].astype(bool)
             & np.isclose(runs["lambda0"].astype(float), lambda0)
             & np.isclose(runs["lambdaR"].astype(float), lambdaR)
             & np.isclose(runs["p"].astype(float), p)]
    g = r.groupby(["cut", "angle"])
    return g[list(cols)].mean().join(g.size().rename("n")).reset_index()


def zero_crossings(runs, cut="linear", angle=30.0, quantity="alpha_ratio", level=0.0,
                   scene="baseline") -> pd.DataFrame:
    """Where the proper band lies: per (p, lambdaR), the lambda0 at which the mean
    ``quantity`` over meshes crosses ``level`` (0: the proper point; with contact, where
    alpha >= 0, the band's upper edge: where the wound closes) by linear interpolation
    between grid points (NaN if it does not cross on the lambda0 grid), for the ``scene``
    runs of one cut."""
    r = runs[(runs["scene"] == scene) & (runs["cut"] == cut)
             & np.isclose(runs["angle"].astype(float), angle) & runs["converged"].astype(bool)]
    m = r.groupby(["p", "lambdaR", "lambda0"])[quantity].mean().reset_index()
    rows = []
    for (p, lR), sub in m.groupby(["p", "lambdaR"]):
        sub = sub.sort_values("lambda0")
        x, y = sub["lambda0"].to_numpy(float), sub[quantity].to_numpy(float) - level
        k = np.flatnonzero(np.sign(y[:-1]) * np.sign(y[1:]) <= 0)
        z = float(x[k[0]] - y[k[0]] * (x[k[0] + 1] - x[k[0]]) / (y[k[0] + 1] - y[k[0]])) if len(k) else np.nan
        rows.append(dict(p=float(p), lambdaR=float(lR), lambda0_proper=z))
    return pd.DataFrame(rows)


def write_study(rows: pd.DataFrame, table_path, markdown_path, tol=TOL):
    """The study's tables from its rows: :func:`summarise` as parquet and its Markdown
    (:func:`markdown`), each written atomically.  Returns the table (its figure:
    :func:`umbrella.figures.refinement.figure`)."""
    from umbrella.study.meshio import atomic_write_parquet, atomic_write_str

    table = summarise(rows)
    atomic_write_parquet(table, table_path)
    atomic_write_str(markdown(table, tol), markdown_path)
    return table


def scene_claims(runs, cfg, scene, level=None):
    """The numbers of the claims table (docs/refinement.md) for one scene of a study's runs
    table, its sweeps named by the config's ``figures`` (contractile, linear15, linear45,
    angles) with their scene replaced by ``scene``: the example point's alpha ratio and
    class, the 15 and 45 deg cuts at the example strain, how many contractile cells start
    closure (alpha ratio < 1), the class counts per p, the lambda0 per (p, lambdaR) where
    the mean alpha ratio crosses ``level`` (:func:`zero_crossings`; default 0, the proper
    point; with contact, where alpha >= 0, the band's upper edge: where the wound closes), the
    closure-law fit per cut (:func:`umbrella.study.fit.fit_table`), the height-ratio range and the
    largest rim - widest radius difference over the contractile cells, and the gap columns at
    the example."""
    from umbrella.study.config import runs_of_sweep
    from umbrella.study.fit import fit_table

    band = cfg["metrics"]["proper_band"]
    l0, lR, p = cfg["figures"]["example"]
    sw = {**cfg["sweeps"][cfg["figures"]["contractile"]], "scene": scene}
    ex = point_means(runs, l0, lR, p, cols=("alpha_ratio", "rim_gap_ratio", "contact_fraction",
                                           "contact_force", "height_ratio"), scene=scene)
    ex = {(r["cut"], float(r["angle"])): r for _, r in ex.iterrows()}
    out = dict(scene=scene)
    for a in (15.0, 30.0, 45.0):
        r = ex.get(("linear", a))
        if r is not None:
            out[f"example_{a:g}"] = {k: float(r[k]) for k in ("alpha_ratio", "rim_gap_ratio", "contact_fraction",
                                                              "contact_force")}
            out[f"example_{a:g}"]["class"] = closure_class_of(float(r["alpha_ratio"]), band)
    cut, angle = sw["cut"] if isinstance(sw["cut"], str) else sw["cut"][0], float(sw["angle"][0])
    c = runs[(runs["scene"] == scene) & (runs["cut"] == cut) & np.isclose(runs["angle"].astype(float), angle)
             & runs["converged"].astype(bool)]
    cells = c.groupby(["p", "lambda0", "lambdaR"])[["alpha_ratio", "height_ratio", "radius_rim_ratio",
                                                     "radius_widest_ratio"]].mean().reset_index()
    out["cells"] = len(cells)
    out["closing_cells"] = int((cells["alpha_ratio"] < 1).sum())
    cells["class"] = [closure_class_of(a, band) for a in cells["alpha_ratio"]]
    out["classes"] = {float(pp): g["class"].value_counts().to_dict() for pp, g in cells.groupby("p")}
    out["height_ratio"] = (float(cells["height_ratio"].min()), float(cells["height_ratio"].max()))
    out["rim_minus_widest"] = float((cells["radius_rim_ratio"] - cells["radius_widest_ratio"]).abs().max())
    lev = 0.0 if level is None else float(level)
    z = zero_crossings(runs, cut, angle, level=lev, scene=scene)
    out["crossing_level"] = lev
    out["crossing"] = {(float(r["p"]), float(r["lambdaR"])): float(r["lambda0_proper"]) for _, r in z.iterrows()}
    akeys = [{**k, "scene": scene} for k in runs_of_sweep(cfg["sweeps"][cfg["figures"]["angles"]])]
    fit = fit_table(runs, akeys)
    out["fit"] = {r["cut"]: dict(c1=float(r["c1"]), c2=float(r["c2"]), rmse=float(r["rmse"]), n=int(r["n"]))
                  for _, r in fit.iterrows()}
    return out


def closure_class_of(alpha_ratio, band):
    from umbrella.study.metrics import closure_class

    return closure_class(alpha_ratio, tuple(band))
