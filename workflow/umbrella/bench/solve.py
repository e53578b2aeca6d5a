"""Studies 2 and 3: one timed default solve per mesh, gathered over resolutions and sizes.

:func:`solve_benchmark` times one solve of one mesh with its time split into
phases (:class:`umbrella.bench.timing.PhaseTimer` through the solver's
``timer`` hook), peak memory and metrics; :func:`resolution_table` gathers
the rows over resolutions and replicates (discretisation error against the
finest level, recommended default), :func:`scaling_table` over sizes
(fitted exponents).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pandas as pd

from umbrella.bench.problems import metrics_of, newton_options, problem_model
from umbrella.bench.timing import CLOCK, PhaseTimer, machine_speed, peak_rss_mb, rss_mb, timed
from umbrella.solve.linalg import diagonal_scale, shifted_free, splu_symmetric
from umbrella.solve.solvers import RelaxResult, max_force, relax_newton
from umbrella.solve.options import default

FORCE_TOL = default("newton", "force_tol")


class _CPUCap(Exception):
    pass


def linear_solver_comparison(model, x, shift_rel=1e-9, seed=0):
    """One factorisation + solve of the Newton matrix ``H(x) + shift I`` by both linear solvers.

    ``shift`` is ``shift_rel`` x the mean |diagonal| (the solver's rigid-mode
    shift).  Returns CPU seconds of the Cholesky's symbolic analysis,
    numeric factorisation and solve, SuperLU's factorisation and solve, the
    stored entries of each factor, the relative residual of each solution
    (random right-hand side) and their relative difference -- an
    independent check that the two factorisations solve the same system.
    """
    from umbrella.solve.cholesky import CholeskyAnalysis, node_graph

    H = model.hessian(x)
    free = None if model.free is None else np.repeat(model.free, 3)
    A = shifted_free(H, shift_rel * diagonal_scale(H), free)
    b = np.random.default_rng(seed).normal(size=A.shape[0])
    out = {}
    c0 = CLOCK()
    an = CholeskyAnalysis(node_graph(A))
    c1 = CLOCK()
    F = an.factor(A)
    c2 = CLOCK()
    xc = F.solve(b) if F is not None else np.full_like(b, np.nan)
    c3 = CLOCK()
    out.update(chol_analysis_s=c1 - c0, chol_factor_s=c2 - c1, chol_solve_s=c3 - c2,
               chol_nnz=F.nnz if F is not None else 0, chol_flops=an.flops())
    c0 = CLOCK()
    lu = splu_symmetric(A.tocsc())
    c1 = CLOCK()
    xs = lu.solve(b)
    c2 = CLOCK()
    out.update(superlu_factor_s=c1 - c0, superlu_solve_s=c2 - c1, superlu_nnz=int(lu.L.nnz + lu.U.nnz))
    bn = float(np.linalg.norm(b))
    out.update(chol_residual=float(np.linalg.norm(A @ xc - b)) / bn, superlu_residual=float(np.linalg.norm(A @ xs - b)) / bn,
               solvers_rel_diff=float(np.linalg.norm(xc - xs) / np.linalg.norm(xs)))
    return out


def solve_benchmark(mesh, problem, relax_cfg=None, force_tol=FORCE_TOL, repeats=1, metrics_cfg=None, log=print,
                    cpu_cap_s=None, compare_linear_solvers=False):
    """One default solve of ``mesh`` at ``problem``: CPU and wall time, phases, memory, metrics.

    The first solve is timed by phase (:class:`PhaseTimer`) and logs every
    iteration; ``repeats - 1`` further solves give min and median.
    ``cpu_cap_s`` stops the first solve (from its per-iteration log hook)
    once it has used that much CPU time: the row then has
    ``converged=False``, the iterations and phase times so far and the
    metrics of the last accepted state.  Memory: RSS before the solve and
    the process's peak RSS after it (run it in a fresh process -- a
    Snakemake job -- for a meaningful peak).  ``compare_linear_solvers``
    adds :func:`linear_solver_comparison` at the final state.
    """
    model, x0, _ = problem_model(mesh, problem)
    opts = newton_options(relax_cfg)
    speed = dict(machine_speed(), blas_threads=os.environ.get("OPENBLAS_NUM_THREADS", "unset"))
    rss0 = rss_mb()
    last = {"x": np.array(x0, dtype=float), "it": 0}
    c_start = CLOCK()

    def progress(msg):
        log(msg)
        if cpu_cap_s is not None and CLOCK() - c_start > cpu_cap_s:
            raise _CPUCap(msg)

    def keep(it, x):
        last["x"], last["it"] = x.copy(), it

    capped = None
    pt = PhaseTimer()
    w0 = time.perf_counter()
    try:
        res, cpu0, wall0 = timed(relax_newton, model, x0, force_tol=force_tol, log=progress,
                                 callback=keep, timer=pt, **opts)
    except _CPUCap as stop:
        cpu0, wall0 = CLOCK() - c_start, time.perf_counter() - w0
        g = model.gradient(last["x"])
        capped = (f"CPU cap {cpu_cap_s:g} s hit ({stop}); metrics of the state after "
                  f"iteration {last['it']}")
        res = RelaxResult(x=last["x"], success=False, message=capped, nit=last["it"],
                          energy=model.energy(last["x"]), max_force=max_force(g), mean_step=math.nan,
                          wall_s=wall0, cpu_s=cpu0, solver="newton")
    peak = peak_rss_mb()
    cpus, walls = [cpu0], [wall0]
    for _ in range(0 if capped else max(int(repeats), 1) - 1):
        _, c, w = timed(relax_newton, model, x0, force_tol=force_tol, **opts)
        cpus.append(c)
        walls.append(w)
    try:
        m = metrics_of(mesh, res.x, metrics_cfg)
        note = ""
    except ValueError as err:  # a mesh too coarse to have tip points: metrics undefined
        m = {k: math.nan for k in ("alpha_ratio", "height_ratio", "radius_rim_ratio",
                                   "radius_widest_ratio", "d3d_ratio")}
        m["closure_class"] = "undefined"
        note = f"; metrics undefined: {err}"
    row = dict(n_points=len(x0), n_springs=len(mesh["springs"]), n_dof=3 * len(x0),
               points_per_surface=int(mesh["meta"].get("points_per_surface", -1)),
               replicate=int(mesh["meta"].get("index", -1)),
               converged=bool(res.success), message=res.message + note, iterations=res.nit,
               cpu_capped=capped is not None,
               factorisations=pt.n["factorisation"], cg_solves=pt.n["cg"], max_force=res.max_force,
               energy=res.energy, cpu_s=min(cpus), cpu_first_s=cpus[0], cpu_median_s=float(np.median(cpus)),
               wall_s=min(walls), wall_median_s=float(np.median(walls)),
               repeats=len(cpus), rss_before_mb=rss0, peak_rss_mb=peak,
               factor_nnz=max(pt.fill) if pt.fill else 0,
               base_mesh_s=float(mesh["meta"].get("base_mesh_s", math.nan)),
               cut_mesh_s=float(mesh["meta"].get("cut_mesh_s", math.nan)), **speed)
    for ph in PhaseTimer.PHASES:
        row[f"{ph}_s"] = pt.t[ph]
    row["other_s"] = cpus[0] - sum(pt.t.values())
    if compare_linear_solvers:
        row.update(linear_solver_comparison(model, res.x))
    for k in ("alpha_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio",
              "d3d_ratio", "closure_class"):
        row[k] = m[k]
    log(f"{row['n_points']} points: {res.message}; {row['cpu_s']:.3f} s CPU (min of {len(cpus)}), "
        f"wall {row['wall_s']:.3f} s, factorisation {pt.t['factorisation']:.3f} s in "
        f"{pt.n['factorisation']} calls, peak RSS {peak:.0f} MB; alpha ratio {m['alpha_ratio']:.5f}")
    return row


def resolution_table(rows, alpha_tol=0.01):
    """Per resolution: mean and std over replicates, error against the finest level.

    Returns ``(table, recommended points_per_surface or None)``: the
    smallest level below the finest whose mean alpha ratio is within
    ``alpha_tol`` of the finest level's, whose replicate spread is within
    ``alpha_tol`` too and whose metrics are defined on every mesh; None when
    no level qualifies (the alpha ratio is not converged in resolution over
    the levels studied).
    """
    df = pd.DataFrame(rows)
    cols = ["alpha_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio"]
    g = df.groupby("points_per_surface")
    tab = g[cols].agg(["mean", "std"])
    tab.columns = [f"{a}_{b}" for a, b in tab.columns]
    tab["meshes"] = g.size()
    tab["metrics_defined"] = g["alpha_ratio"].count()
    tab["n_points"] = g["n_points"].mean()
    tab["cpu_s_mean"] = g["cpu_s"].mean()
    tab["cpu_s_min"] = g["cpu_s"].min()
    tab["wall_s_mean"] = g["wall_s"].mean()
    tab["iterations_mean"] = g["iterations"].mean()
    tab["converged"] = g["converged"].all()
    finest = tab.index.max()
    for c in cols:
        tab[f"{c}_disc_err"] = (tab[f"{c}_mean"] - tab.loc[finest, f"{c}_mean"]).abs()
    tab = tab.reset_index()
    ok = (tab["alpha_ratio_disc_err"] <= alpha_tol) & (tab["alpha_ratio_std"].fillna(0) <= alpha_tol)
    ok &= (tab["points_per_surface"] < finest) & (tab["metrics_defined"] == tab["meshes"])
    rec = int(tab.loc[ok, "points_per_surface"].min()) if ok.any() else None
    tab["recommended"] = tab["points_per_surface"] == rec if rec is not None else False
    return tab, rec


def scaling_table(rows, fit_from=2000):
    """Scaling rows sorted by size, plus fitted exponents ``t ~ n_points^b``.

    Returns ``(table, fits)`` with fits for total wall time, factorisation,
    assembly, per-factorisation time, peak RSS and factor fill.
    """
    df = pd.DataFrame(rows).sort_values("n_points").reset_index(drop=True)
    df["per_factorisation_s"] = df["factorisation_s"] / df["factorisations"].clip(lower=1)
    sel = df["points_per_surface"] >= fit_from
    if "cpu_capped" in df:  # a solve stopped by its CPU cap has no total time to fit
        sel &= ~df["cpu_capped"].astype(bool)
    fits = []
    for col in ("cpu_s", "wall_s", "factorisation_s", "per_factorisation_s", "assembly_s", "cg_s",
                "line_search_s", "peak_rss_mb", "factor_nnz", "iterations", "chol_factor_s",
                "superlu_factor_s", "chol_nnz", "superlu_nnz"):
        if col not in df:
            continue
        y = df.loc[sel, col].to_numpy(float)
        x = df.loc[sel, "n_points"].to_numpy(float)
        ok = np.isfinite(y) & (y > 0)
        if ok.sum() >= 2:
            b, a = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
            fits.append(dict(quantity=col, exponent=float(b), prefactor=float(np.exp(a)),
                             n_min=int(x[ok].min()), n_max=int(x[ok].max()), points=int(ok.sum())))
    return df, pd.DataFrame(fits)


# ----------------------------------------------------------------------------- contact convergence

def contact_study(mesh, point, distances, stiffness, relax_cfg, metrics_cfg, log=None, timed=(), rounds=1):
    """Issue 28's contact convergence study at one (mesh, point): the baseline (no contact) and
    the barrier contact at every range in ``distances`` (mean spring lengths), timed.

    Rows: ``distance`` (NaN for the baseline), ``stiffness``, ``alpha_ratio``, ``converged``,
    ``iterations``, ``solver_cpu_s`` (process CPU seconds of the solve), ``min_gap`` (smallest
    face point--opposite wall distance at the end, in mean spring lengths; the baseline's may be
    0 where the faces crossed), ``contact_points`` (face points within the range), the message,
    ``timing_rounds``.  The baseline and the ranges in ``timed`` are solved ``rounds`` times,
    alternately, and ``solver_cpu_s`` is their fastest round (on a shared machine one round's
    times vary by +-30 %, more than the ratio the study reports needs); every round must give
    the same alpha ratio and iterations (the solves are deterministic), else ValueError.
    """
    from umbrella.model.contact import Walls, contact_state
    from umbrella.study.run import RunSpec, positions

    key = dict(cut=point["cut"], angle=float(point["angle"]),
               **{k: float(point[k]) for k in ("lambda0", "lambdaR", "p")})
    walls = Walls.of(mesh)
    # warm-up, untimed: the first solve of a process loads the compiled kernels (meshes of
    # >= 60,000 unknowns, umbrella.solve.compiled), which would otherwise be charged to the baseline
    relax_newton(RunSpec(key).model(mesh), positions(mesh), max_iter=4)
    def scene_of(dist):
        return {} if dist is None else {"effects": ["contact"], "contact": {
            "method": "barrier", "distance": float(dist), "stiffness": float(stiffness)}}

    rows = []
    for dist in [None, *distances]:
        scene = scene_of(dist)
        cpu0 = time.process_time()
        row, res = RunSpec(key, scene, relax_cfg, metrics_cfg).run(mesh)
        cpu = time.process_time() - cpu0
        # the contact term measures the gaps (the baseline's too, at a range that does not matter)
        term = RunSpec(key, scene or {"effects": ["contact"], "contact": {"distance": 0.25}}).model(mesh).terms[1]
        d = (contact_state(term, res.x)["distance"] if dist is not None else walls.distances(res.x))
        fin = np.isfinite(d)
        rows.append(dict(distance=float("nan") if dist is None else float(dist), stiffness=float(stiffness),
                         alpha_ratio=float(row["alpha_ratio"]), converged=bool(row["converged"]),
                         iterations=int(row["iterations"]), solver_cpu_s=float(res.cpu_s), job_cpu_s=cpu,
                         min_gap=float(d[fin].min() / term.ell) if fin.any() else float("nan"),
                         contact_points=int((d < term.dhat).sum()) if dist is not None else 0,
                         message=row["message"], timing_rounds=1))
        if log is not None:
            log(f"{'baseline' if dist is None else f'range {dist:g}'}: alpha ratio {row['alpha_ratio']:.4f}, "
                f"{row['iterations']} iterations, {res.cpu_s:.2f} s CPU, converged {row['converged']}")
    timed = set(map(float, timed))
    again = [i for i, dist in enumerate([None, *distances]) if dist is None or dist in timed]
    for _ in range(int(rounds) - 1):
        for i in again:
            r = rows[i]
            dist = None if np.isnan(r["distance"]) else r["distance"]
            row, res = RunSpec(key, scene_of(dist), relax_cfg, metrics_cfg).run(mesh)
            if row["alpha_ratio"] != r["alpha_ratio"] or row["iterations"] != r["iterations"]:
                raise ValueError(f"contact study: a repeated solve at range {dist} differs "
                                 f"(alpha ratio {row['alpha_ratio']!r} against {r['alpha_ratio']!r})")
            r["solver_cpu_s"] = min(r["solver_cpu_s"], float(res.cpu_s))
            r["timing_rounds"] += 1
    if log is not None and rounds > 1:
        names = ["baseline" if np.isnan(rows[i]["distance"]) else f"range {rows[i]['distance']:g}" for i in again]
        log(f"fastest of {rounds} rounds: " + ", ".join(f"{nm} {rows[i]['solver_cpu_s']:.2f} s"
                                                         for nm, i in zip(names, again)))
    return pd.DataFrame(rows)


def contact_limit_table(df):
    """Per (point, resolution): the limit of the alpha ratio as the range -> 0, by Richardson
    extrapolation of the two smallest ranges (the error is linear in the range: the faces stop
    between 0 and dhat apart), and every range's distance from it; per resolution the solver-time
    ratio contact / baseline."""
    out = []
    for (pt, n), g in df.groupby(["point", "points_per_surface"]):
        base = g[g["distance"].isna()].iloc[0]
        c = g[g["distance"].notna()].sort_values("distance")
        lim = 2.0 * c["alpha_ratio"].iloc[0] - c["alpha_ratio"].iloc[1] if len(c) >= 2 else float("nan")
        for _, r in c.iterrows():
            out.append(dict(point=pt, points_per_surface=int(n), distance=r["distance"],
                            alpha_ratio=r["alpha_ratio"], limit=lim, error=r["alpha_ratio"] - lim,
                            baseline_alpha_ratio=base["alpha_ratio"], time_ratio=r["solver_cpu_s"] / base["solver_cpu_s"],
                            converged=r["converged"], min_gap=r["min_gap"]))
    return pd.DataFrame(out)
