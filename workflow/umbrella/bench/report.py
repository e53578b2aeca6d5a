"""What accuracy costs in time: the benchmarks' settings, gathering and report.

The studies live in their own modules, as plain functions returning pandas
DataFrames that never write files (the ``workflow/scripts/bench_*.py``
adapters do that):

1. :mod:`umbrella.bench.accuracy` -- solver time against error of every
   solver on one parameter point;
2. :mod:`umbrella.bench.solve` -- one timed default solve per mesh, over
   resolutions and replicates (study 2) and sizes (study 3);
3. :mod:`umbrella.bench.overhead` -- per-job overhead of a relaxation job,
   and (4) the projected wall time of the shipped study.

Shared pieces: :mod:`umbrella.bench.problems` (meshes, models, solver
options as the pipeline builds them), :mod:`umbrella.bench.timing` (CPU
clock, phase timer, machine speed).  The settings (:data:`DEFAULTS`,
:func:`bench_config`) live in :mod:`umbrella.bench.settings`, which the
Snakefile reads without this module's numpy, pandas and scipy imports; they
are re-exported here.  This module holds :func:`gather` (one study's job
outputs -> its tables and figure) and the report (:func:`summary_markdown`).
The figures are entries of the figure registry (:mod:`umbrella.figures.registry`;
their drawing: :mod:`umbrella.figures.benchmarks`), drawn through its ``draw``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from umbrella.bench.accuracy import same_error_speedup, speedups
from umbrella.bench.overhead import read_job_tsvs, study_cost
from umbrella.bench.timing import md_table
from umbrella.bench.solve import resolution_table, scaling_table
from umbrella.bench.settings import DEFAULTS, angle_str, bench_config  # noqa: F401 (re-exported)
from umbrella.figures import registry as FIG
from umbrella.study.meshio import atomic_write_parquet


# ----------------------------------------------------------------------------- gathering

def _read(paths):
    return pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)


def gather(study, inp, out, params, log=print):
    """Combine one study's job outputs into its tables and figure (called by bench_gather.py)."""
    if study == "accuracy":
        summary, trace = _read(inp.summaries), _read(inp.traces)
        sp, same = speedups(summary), same_error_speedup(trace)
        atomic_write_parquet(summary, out.summary)
        atomic_write_parquet(trace, out.trace)
        atomic_write_parquet(sp, out.speedups)
        atomic_write_parquet(same, out.same_error)
        FIG.draw("benchmarks/accuracy", out, summary, trace, alpha_tol=params.alpha_tol, force_tol=params.force_tol)
        log("\n" + md_table(sp))
    elif study == "resolution":
        runs = _read(inp.rows)
        tab, rec = resolution_table(runs, alpha_tol=params.alpha_tol)
        extra = _read(inp.extra) if len(inp.extra) else None
        atomic_write_parquet(runs, out.runs)
        atomic_write_parquet(tab, out.table)
        FIG.draw("benchmarks/resolution", out, tab, runs, rec, extra=extra)
        log(f"recommended points_per_surface: {rec} (alpha_tol {params.alpha_tol:g}; None: not converged "
            "over the levels studied)\n" + md_table(tab))
    elif study == "scaling":
        rows = _read(inp.rows)
        rows = rows[rows["replicate"] == 0]
        df, fits = scaling_table(rows, fit_from=params.fit_from)
        atomic_write_parquet(df, out.table)
        atomic_write_parquet(fits, out.fits)
        FIG.draw("benchmarks/scaling", out, df, fits, target=params.target)
        log("\n" + md_table(df) + "\n\n" + md_table(fits))
    elif study == "cost":
        from umbrella.study.meshio import read_parquet_checked

        ov = pd.read_parquet(inp.overhead)
        acc = pd.read_parquet(inp.accuracy)
        _, meta = read_parquet_checked(inp.mesh)
        by = ov.set_index("what")
        col = "cpu_min_s"
        bare = float(by.loc["python -c pass", col])
        # what rule relax runs: the command, forked by the warm worker (CPU outside the solver)
        per_job = float(by.loc["relaxation command (warm)", col])
        o3d = float(by.loc["import open3d", col]) - bare if "import open3d" in by.index else 0.0
        newton = acc[(acc["solver"] == "newton") & np.isclose(acc["tol"], params.force_tol)]
        solve_s = float(newton["cpu_s"].mean())
        tsv = read_job_tsvs(params.tsv_dir) if Path(params.tsv_dir).is_dir() else None
        dag = "snakemake -n (shipped study DAG)"
        dag_s = float(by.loc[dag, "cpu_min_s"]) if dag in by.index else 0.0
        cost = study_cost(params.n_runs, params.n_meshes, params.n_base, per_job, solve_s,
                          float(meta.get("base_mesh_s", math.nan)) + max(o3d, 0.0),
                          float(meta.get("cut_mesh_s", math.nan)), cores=params.cores, tsv=tsv, dag_s=dag_s,
                          jobs=list(params.jobs))
        cost["dag_s"] = dag_s
        cost["per_job_overhead_s"] = per_job
        cost["solve_model_s"] = solve_s
        atomic_write_parquet(cost, out.table)
        log(f"per-job overhead {per_job:.2f} s, Newton solve {solve_s:.2f} s\n" + md_table(cost))
    else:
        raise ValueError(f"unknown study {study!r}")


def _fmt_s(v):
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.3g} s" if v < 100 else f"{v:.0f} s"


def summary_markdown(inp, targets):
    """The benchmark summary: the studies' key tables and the targets, as Markdown."""
    acc = pd.read_parquet(inp.accuracy)
    sp = pd.read_parquet(inp.speedups)
    same = pd.read_parquet(inp.same_error)
    res = pd.read_parquet(inp.resolution)
    sc = pd.read_parquet(inp.scaling)
    fits = pd.read_parquet(inp.scaling_fit)
    ov = pd.read_parquet(inp.overhead)
    imp = pd.read_parquet(inp.imports)
    cost = pd.read_parquet(inp.cost)
    wall = pd.read_parquet(inp.study_wall).iloc[0]
    L = ["# Benchmark summary (what accuracy costs)", "",
         "Times are CPU seconds of one thread (robust on a shared machine); wall times beside them. "
         "Default-solver times are the min of repeated solves; traced runs exclude the tracing.", ""]
    L += ["## 1. Tolerance vs time vs error", ""]
    cols = ["problem", "solver", "setting", "reached", "iterations", "cpu_s", "wall_s", "projected_cpu_s",
            "alpha_ratio", "alpha_err", "energy_gap", "max_force"]
    L += [md_table(acc[[c for c in cols if c in acc.columns]]), ""]
    L += ["CPU time to |alpha ratio - reference| < alpha_tol and to max|F| < force_tol; speed-up = "
          "solver time / default solver time (`*_bound`: the whole capped run / default, a lower "
          "bound; `*_projected`: exponential-tail projection):", ""]
    L += [md_table(sp), ""]
    L += ["At the best error each other solver reached (measured, no projection):", "", md_table(same), ""]
    L += ["## 2. Mesh resolution", ""]
    rc = ["points_per_surface", "n_points", "meshes", "metrics_defined", "alpha_ratio_mean", "alpha_ratio_std",
          "alpha_ratio_disc_err", "height_ratio_mean", "height_ratio_std", "radius_rim_ratio_mean",
          "radius_widest_ratio_mean", "cpu_s_mean", "wall_s_mean", "iterations_mean", "recommended"]
    L += [md_table(res[[c for c in rc if c in res.columns]], floatfmt="{:.4g}"), ""]
    if "recommended" in res and res["recommended"].any():
        L += [f"Smallest resolution within tolerance of the finest: "
              f"{int(res.loc[res['recommended'], 'points_per_surface'].iloc[0])} points per surface.", ""]
    else:
        L += ["No resolution below the finest is within tolerance of it: the alpha ratio is not "
              "converged in resolution over the levels studied.", ""]
    L += ["## 3. Scaling", ""]
    scc = ["points_per_surface", "n_points", "converged", "iterations", "factorisations", "cg_solves", "cpu_s", "wall_s",
           "factorisation_s", "assembly_s", "cg_s", "line_search_s", "triangular_solve_s", "gradient_s",
           "other_s", "peak_rss_mb", "rss_before_mb", "factor_nnz", "dgemm_gflops", "copy_gbs", "call_us", "fresh_s_per_gb",
           "blas_threads"]
    L += [md_table(sc[[c for c in scc if c in sc.columns]]), "", md_table(fits), ""]
    L += ["## 4. Whole-study cost", "", md_table(ov.drop(columns=["command"], errors="ignore")), "",
          md_table(imp.head(10)), "", md_table(cost), ""]
    L += ["## 5. The shipped study, measured", "",
          f"`{wall['command']}` from empty (rule bench_study_wall; "
          f"1-minute load {wall['load_1min_before']:.2f} before, {wall['load_1min_after']:.2f} after):", "",
          md_table(pd.DataFrame([wall.drop(labels=["command"])])), ""]
    # targets
    L += ["## Targets", ""]
    prob0 = sp["problem"].iloc[0]
    ex = sp[sp["problem"] == prob0]

    def val(df, solver, col):
        d = df[df["solver"] == solver]
        return float(d[col].iloc[0]) if len(d) else math.nan

    od_meas, od_bound, od_proj = (val(ex, "overdamped", "speedup_alpha"), val(ex, "overdamped", "speedup_alpha_bound"),
                                  val(ex, "overdamped", "speedup_alpha_projected"))
    same_ex = same[(same["problem"] == prob0) & (same["solver"] == "overdamped")]
    same_sp = float(same_ex["speedup"].iloc[0]) if len(same_ex) else math.nan
    default_n = int(acc["n_points"].iloc[0])
    nt = acc[(acc["problem"] == prob0) & (acc["solver"] == "newton") & np.isclose(acc["tol"], 1e-6)]
    t_default = float(nt["cpu_s"].iloc[0]) if len(nt) else math.nan
    w_default = float(nt["wall_s"].iloc[0]) if len(nt) else math.nan
    big = sc.iloc[-1]
    total = cost[cost["kind"] == "total"]
    t_study = float(total["wall_s"].iloc[0]) if len(total) else math.nan
    measured = od_meas if np.isfinite(od_meas) else od_bound
    best = np.nanmax([measured, same_sp]) if np.isfinite([measured, same_sp]).any() else math.nan
    L += [f"- default solver >= {targets['speedup_vs_overdamped']:g}x faster than overdamped to the same alpha "
          f"accuracy ({prob0}): "
          + (f"measured {od_meas:.0f}x" if np.isfinite(od_meas) else
             f"overdamped never reached it within its cap (>= {od_bound:.0f}x)")
          + f"; {same_sp:.0f}x at the best error overdamped reached; projected {od_proj:.0f}x -> "
          + ("MET" if best >= targets["speedup_vs_overdamped"] else
             ("MET by projection only" if od_proj >= targets["speedup_vs_overdamped"] else "NOT MET")),
          f"- default mesh ({default_n} points) solve <= {targets['default_solve_s']:g} s on one core: "
          f"{_fmt_s(t_default)} CPU ({_fmt_s(w_default)} wall) -> "
          f"{'MET' if t_default <= targets['default_solve_s'] else 'NOT MET'}",
          f"- {int(big['points_per_surface'])} points per surface ({int(big['n_points'])} points) <= "
          f"{targets['solve_50k_s']:g} s: {_fmt_s(float(big['cpu_s']))} CPU ({_fmt_s(float(big['wall_s']))} wall)"
          + (f", min of {int(big['repeats'])} runs (first {_fmt_s(float(big['cpu_first_s']))}, median "
             f"{_fmt_s(float(big['cpu_median_s']))})" if int(big.get("repeats", 1)) > 1 else "")
          + (" -- stopped by the CPU cap, not converged" if bool(big.get("cpu_capped", False)) else "")
          + f", {int(big['iterations'])} iterations, {int(big['factorisations'])} factorisations, "
          f"peak RSS {big['peak_rss_mb']:.0f} MB"
          + (f"; machine at the time: dgemm {big['dgemm_gflops']:.0f} GF/s, copy {big['copy_gbs']:.1f} GB/s, "
             f"{big['call_us']:.2f} µs per small numpy call"
             + (f", new memory {big['fresh_s_per_gb']:.2f} s/GB" if "fresh_s_per_gb" in big else "")
             if "dgemm_gflops" in big and np.isfinite(big["dgemm_gflops"]) else "")
          + " -> "
          f"{'MET' if big['cpu_s'] <= targets['solve_50k_s'] and big['converged'] else 'NOT MET'}",
          f"- whole study <= {targets['study_s']:g} s: projected {_fmt_s(t_study)} on {int(cost['cores'].iloc[0])} "
          f"idle cores from CPU times ({total['source'].iloc[0] if len(total) else ''}; "
          f"{'; '.join(cost.loc[cost['kind'] != 'total', 'source'].astype(str))}); "
          f"as observed (wall, shared machine): {_fmt_s(float(total['observed_wall_s'].iloc[0]) if len(total) else math.nan)}"
          f" -> {'MET' if t_study <= targets['study_s'] else 'NOT MET'}"
          f"; measured: {_fmt_s(float(wall['wall_s']))} wall (section 5) -> "
          f"{'MET' if wall['wall_s'] <= targets['study_s'] else 'NOT MET'}"]
    L += _issue17_targets(ov, wall, targets) + [""]
    return "\n".join(L)


def _issue17_targets(ov, wall, targets):
    """Target lines for what a job costs outside its solve, the large dry run and the study's ratio."""
    med = float(wall["outside_solver_wall_median_s"])
    dry = ov[ov["what"].str.match(r"snakemake -n \(\d+ relaxations\)")]
    dry_s = float(dry["wall_median_s"].iloc[0]) if len(dry) else math.nan
    dry_what = dry["what"].iloc[0] if len(dry) else "snakemake -n of a large sweep (not measured)"
    calls = (f" (median of {int(dry['repeats'].iloc[0])} calls, min {_fmt_s(float(dry['wall_min_s'].iloc[0]))})"
             if len(dry) and int(dry["repeats"].iloc[0]) > 1 else "")
    floor = ov[ov["what"].str.contains("no workflow code", regex=False)]
    floor_note = ("; Snakemake's own time for as many jobs without this workflow's code (median): "
                  + ", ".join(f"{w.split('(')[1].split(',')[0]} {_fmt_s(float(t))}"
                              for w, t in zip(floor["what"], floor["wall_median_s"]))) if len(floor) else ""
    return [
        f"- relaxation job, median wall outside its solver <= {targets['job_overhead_s']:g} s: "
        f"{_fmt_s(med)} (p90 {_fmt_s(float(wall['outside_solver_wall_p90_s']))}) over the "
        f"{int(wall['n_runs'])} runs of section 5 -> {'MET' if med <= targets['job_overhead_s'] else 'NOT MET'}",
        f"- {dry_what} <= {targets['dry_run_s']:g} s: {_fmt_s(dry_s)} wall{calls}{floor_note} -> "
        f"{'MET' if dry_s <= targets['dry_run_s'] else 'NOT MET'}",
        f"- shipped study <= {targets['study_floor_ratio']:g} x its solve floor + the other jobs' own time: "
        f"{_fmt_s(float(wall['wall_s']))} wall, floor {_fmt_s(float(wall['solve_floor_s']))} "
        f"(Σ solver wall / {int(wall['cores'])} cores), other jobs {_fmt_s(float(wall['other_jobs_s']))}, "
        f"ratio {float(wall['ratio']):.2f} -> {'MET' if wall['ratio'] <= targets['study_floor_ratio'] else 'NOT MET'}",
    ]
