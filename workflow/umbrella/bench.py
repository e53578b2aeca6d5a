"""What accuracy costs in time: the benchmark studies as plain functions.

Four studies (README "What accuracy costs"); each function returns pandas
DataFrames and never writes files (the ``workflow/scripts/bench_*.py``
adapters do that):

1. :func:`accuracy_study` -- solver time against error for the paper's
   overdamped flow (dt 0.01, its mean-step stopping rule), the default
   implicit-flow/Newton solver across force tolerances (and plain Newton
   without the flow-following step control), and three classic
   alternatives (:mod:`umbrella.baselines`: L-BFGS, FIRE, explicit Euler at
   the largest stable dt), on one parameter point.  Reference = the default
   solver at its tightest tolerance.
2. :func:`solve_benchmark` -- one default solve of one mesh with its time
   split into phases, peak memory and metrics; gathered over resolutions and
   replicates by :func:`resolution_table` (discretisation error against the
   finest level, recommended default) and over sizes by
   :func:`scaling_table` (fitted exponents).
3. :func:`overhead_study` -- process start and imports of a relaxation job,
   and which heavy modules it loads.
4. :func:`study_cost` -- projection of the shipped study's wall time.

Timing conventions.  The machines these run on are shared, so wall time
depends on what else runs.  Solver times are therefore measured as the
process's CPU time (``time.process_time``; every benchmark job runs on one
thread -- Snakemake sets the BLAS thread variables to the rule's
``threads: 1``), which contention hardly changes, and the wall time of
whole solves is reported next to it.  Inside a solver the CPU clock is used
by pointing the ``time`` name of :mod:`umbrella.solvers` and
:mod:`umbrella.baselines` at a clock object for the duration of
:func:`cpu_clock` -- from the outside, the solvers are not edited.  Time
spent in tracing callbacks (metrics of intermediate states) is measured and
subtracted, so traced times are the solver's own.  Repeated solves report
min and median.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from . import baselines as _baselines
from . import solvers as _solvers
from .baselines import relax_euler, relax_fire, relax_lbfgs
from .metrics import compute as compute_metrics
from .run import build_model, positions, strain_field, widest_radius
from .solvers import max_force, relax_newton, relax_overdamped

TRACE_METRICS = ("alpha_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio")
CLOCK = time.process_time
NEWTON_KEYS = ("max_iter", "h0", "grow", "shrink", "max_rel_step", "cg_cond", "linear_solver")


class _CPUTime:
    """Stands in for the ``time`` module inside the solvers: ``perf_counter`` is CPU time."""

    perf_counter = staticmethod(time.process_time)
    process_time = staticmethod(time.process_time)
    time = staticmethod(time.time)


@contextlib.contextmanager
def cpu_clock():
    """Make the solvers' own timers (history 'time', ``wall_s``) report CPU seconds."""
    old = _solvers.time, _baselines.time
    _solvers.time = _baselines.time = _CPUTime
    try:
        yield
    finally:
        _solvers.time, _baselines.time = old


def timed(fn, *a, **k):
    """``(result, cpu_s, wall_s)`` of one call, solver clocks on CPU time."""
    with cpu_clock():
        w0, c0 = time.perf_counter(), CLOCK()
        r = fn(*a, **k)
        return r, CLOCK() - c0, time.perf_counter() - w0


def _num(v):
    return f"{v:.4g}" if isinstance(v, (int, float)) else str(v)


def newton_options(relax_cfg, model, x0, plain=False):
    """Keyword arguments of the pipeline's default solver, as :func:`umbrella.run.relax_run` builds them.

    ``relax.path_rtol`` (fraction of the median spring length) becomes
    ``path_tol``; ``plain=True`` leaves it out (growing-step Newton).
    """
    cfg = dict(relax_cfg or {})
    opts = {k: cfg[k] for k in NEWTON_KEYS if k in cfg}
    rtol = cfg.get("path_rtol")
    if rtol and not plain:
        opts["path_tol"] = float(rtol) * float(np.median(model.terms[0].lengths(x0)))
    return opts


# ----------------------------------------------------------------------------- helpers

def make_mesh(points_per_surface, replicate, cut, angle, mesh_cfg=None, geometry_cfg=None):
    """Base mesh of replicate ``replicate`` cut by ``cut``/``angle`` (what the pipeline builds)."""
    from .geometry import profiles
    from .mesh import apply_cut, build_base_mesh

    mcfg = dict(seed=20251213, triangulation="ball_pivoting", spiral_pitch_deg=45.0,
                spiral_core=0.1, cross_neighbours=3)
    mcfg.update(mesh_cfg or {})
    t0 = time.perf_counter()
    base = build_base_mesh(profiles(geometry_cfg), int(points_per_surface), mcfg["seed"],
                           int(replicate), method=mcfg["triangulation"])
    t1 = time.perf_counter()
    mesh = apply_cut(base, cut, float(angle), pitch_deg=mcfg["spiral_pitch_deg"],
                     core=mcfg["spiral_core"], cross_neighbours=mcfg["cross_neighbours"])
    mesh["meta"].update(base_mesh_s=t1 - t0, cut_mesh_s=time.perf_counter() - t1)
    return mesh


def problem_model(mesh, problem, scene=None):
    """``(model, x0, R)`` of a parameter point ``problem`` (lambda0, lambdaR, p)."""
    scene = scene or {}
    R = widest_radius(mesh)
    field = strain_field(scene, problem["lambda0"], problem["lambdaR"], problem["p"])
    return build_model(mesh, scene, field, R), positions(mesh), R


def metrics_of(mesh, x, metrics_cfg=None):
    """The run-table metrics of state ``x`` (as :func:`umbrella.run.relax_run` computes them)."""
    mc = metrics_cfg or {}
    meta = mesh["meta"]
    return compute_metrics(mesh["points"], x, cut=meta["cut"], alpha0_deg=float(meta["alpha0_deg"]),
                           pitch_deg=float(meta.get("pitch_deg", 45.0)), core=float(meta.get("core", 0.1)),
                           R=widest_radius(mesh), tip_z=tuple(mc.get("tip_z", (0.02, 0.2))),
                           widest_dz=mc.get("widest_dz", 0.03),
                           proper_band=tuple(mc.get("proper_band", (-0.1, 0.1))))


class Tracer:
    """Records metrics of intermediate states; its own time is excluded.

    :meth:`start` is called just before the solver; every :meth:`add`
    stores the solver's net CPU time so far (CPU time minus all time spent
    in the tracer and in other excluded work added to :attr:`overhead`).
    """

    def __init__(self, model, mesh, x_ref, metrics_cfg=None, ref_metrics=None):
        self.model, self.mesh, self.x_ref = model, mesh, x_ref
        self.metrics_cfg = metrics_cfg
        self.ref = ref_metrics
        self.start()

    def start(self):
        self.rows, self.overhead = [], 0.0
        self.t_start = CLOCK()

    def net(self):
        return CLOCK() - self.t_start - self.overhead

    def state_row(self, x, g=None):
        g = self.model.gradient(x) if g is None else g
        m = metrics_of(self.mesh, x, self.metrics_cfg)
        row = {k: m[k] for k in TRACE_METRICS}
        row["max_force"] = max_force(g)
        row["mean_force"] = float(np.mean(np.linalg.norm(g, axis=1)))
        row["energy"] = self.model.energy(x)
        if self.x_ref is not None:
            row["energy_gap"] = self.model.energy_change(self.x_ref, x)
        if self.ref is not None:
            row["alpha_err"] = abs(row["alpha_ratio"] - self.ref["alpha_ratio"])
            row["height_err"] = abs(row["height_ratio"] - self.ref["height_ratio"])
        return row

    def add(self, it, x, **extra):
        t = self.net()
        t_in = CLOCK()
        row = dict(iteration=int(it), cpu_s=t, **extra)
        row.update(self.state_row(x))
        self.rows.append(row)
        self.overhead += CLOCK() - t_in
        return row

    def callback(self, it, x):
        self.add(it, x)

    def frame(self):
        return pd.DataFrame(self.rows)


class StopWatchModel:
    """Wraps a model for :func:`relax_overdamped` to catch the paper's stopping states.

    ``relax_overdamped`` stops after the first step whose mean point
    displacement ``dt mean_i |g_i|`` is below ``tol``.  This wrapper sees
    every gradient the solver asks for and, for each tolerance in ``tols``
    (descending), stores the state that step produces, its step number and
    the tracer's net time: one run at the smallest tolerance gives the exact
    stopping states of all of them.  Its own work is added to the tracer's
    overhead.
    """

    def __init__(self, model, dt, tols, tracer):
        self.model, self.dt, self.tracer = model, dt, tracer
        self.pending = sorted((float(t) for t in tols), reverse=True)
        self.hits = {}
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self.model, name)

    def gradient(self, x):
        g = self.model.gradient(x)
        t_in = CLOCK()
        self.calls += 1
        if self.pending:
            ms = self.dt * float(np.mean(np.linalg.norm(g, axis=1)))
            while self.pending and ms < self.pending[0]:
                tol = self.pending.pop(0)
                self.hits[tol] = dict(step=self.calls, x=x - self.dt * g,
                                      cpu_s=CLOCK() - self.tracer.t_start - self.tracer.overhead)
        self.tracer.overhead += CLOCK() - t_in
        return g


def _tail_fit(steps, values, frac=0.5, min_points=4):
    """Slope and intercept of log(values) against steps over the last ``frac`` of the points."""
    steps = np.asarray(steps, float)
    values = np.asarray(values, float)
    ok = np.isfinite(values) & (values > 0) & np.isfinite(steps)
    steps, values = steps[ok], values[ok]
    if len(steps) < min_points:
        return None
    sel = steps >= steps[-1] * (1 - frac)
    if sel.sum() < min_points:
        sel = np.arange(len(steps)) >= len(steps) - min_points
    b, a = np.polyfit(steps[sel], np.log(values[sel]), 1)
    return (b, a) if b < 0 else None


def _project(steps, values, target, sec_per_step, frac=0.5):
    """Projected (steps, seconds) until ``values`` (decaying exponentially) reach ``target``.

    The fit is to the last ``frac`` of the trajectory; relaxation slows down
    as ever softer modes dominate, so the projection is optimistic for the
    slow solver (a lower bound on its time, as far as the tail is
    exponential).
    """
    steps = np.asarray(steps, float)
    fit = _tail_fit(steps, values, frac)
    if fit is None:
        return math.nan, math.nan
    b, a = fit
    s = max((math.log(target) - a) / b, float(steps[-1]))
    return s, s * sec_per_step


def first_below(df, col, thr, time_col="cpu_s"):
    """Time (and row) of the first trace row with ``col <= thr``; NaN if none."""
    hit = df[df[col] <= thr]
    if hit.empty:
        return math.nan, None
    r = hit.iloc[0]
    return float(r[time_col]), r


# ----------------------------------------------------------------------------- study 1

def _newton_sweep(model, x0, mesh, tr, opts, tols, repeats, label, metrics_cfg, log, name):
    """Trace one Newton variant to the tightest tolerance; summary rows for every tolerance."""
    ref_tol = tols[-1]
    states = [(0, np.array(x0, dtype=float))]
    first, _, _ = timed(relax_newton, model, x0, force_tol=ref_tol,
                        callback=lambda it, x: states.append((it, x.copy())), **opts)
    runs = [timed(relax_newton, model, x0, force_tol=ref_tol, **opts) for _ in range(repeats)]
    for r, _, _ in runs:
        if not np.array_equal(np.asarray(r.history["energy"]), np.asarray(first.history["energy"])):
            log(f"[{name}] WARNING: {label} iterates differ between runs")
    L = min(len(r.history["time"]) for r, _, _ in runs)
    times = np.array([np.asarray(r.history["time"])[:L] for r, _, _ in runs])
    hist = pd.DataFrame({k: np.asarray(v)[:L] for k, v in first.history.items()})
    hist["cpu_min"], hist["cpu_median"] = times.min(axis=0), np.median(times, axis=0)
    trace = pd.DataFrame([dict(iteration=it, **tr.state_row(x)) for it, x in states])
    tmap = dict(zip(hist["iteration"], hist["cpu_min"]))
    trace["cpu_s"] = [tmap.get(i, math.nan) for i in trace["iteration"]]
    trace["solver"], trace["setting"] = label, f"force_tol {ref_tol:g}"
    cpu = [c for _, c, _ in runs]
    wall = [w for _, _, w in runs]
    log(f"[{name}] {label}: {first.message}; {min(cpu):.3f} s CPU (min of {repeats}; median "
        f"{np.median(cpu):.3f} s), wall {min(wall):.3f}-{max(wall):.3f} s")
    rows = []
    for tol in tols:
        below = np.flatnonzero(hist["max_force"].to_numpy() <= tol)
        if len(below) == 0:
            rows.append(dict(solver=label, setting=f"force_tol {tol:g}", tol=tol, reached=False))
            continue
        k = int(below[0])
        it = int(hist["iteration"].iloc[k])
        st = trace[trace["iteration"] <= it].iloc[-1]
        rows.append(dict(solver=label, setting=f"force_tol {tol:g}", tol=tol, reached=True,
                         iterations=it, cpu_s=float(hist["cpu_min"].iloc[k]),
                         cpu_median_s=float(hist["cpu_median"].iloc[k]),
                         wall_s=min(wall) * float(hist["cpu_min"].iloc[k]) / max(min(cpu), 1e-12),
                         **{c: float(st[c]) for c in ("max_force", "energy", "energy_gap", "alpha_ratio",
                                                      "alpha_err", "height_ratio", "height_err")}))
    return first, trace, rows, dict(cpu_min=min(cpu), cpu_median=float(np.median(cpu)), wall_min=min(wall),
                                    message=first.message)


def accuracy_study(mesh, problem, cfg, relax_cfg=None, metrics_cfg=None, log=print, name="problem"):
    """Solver time against error of every solver on one parameter point.

    ``cfg`` is ``config['benchmarks']['accuracy']``, ``relax_cfg`` the
    study's ``relax`` section (the default solver's options).
    Returns ``(summary, trace)``:

    ``trace``
        one row per recorded state: solver, setting, iteration (steps for
        explicit schemes), cpu_s (the solver's own CPU time so far), energy,
        energy_gap (E - E_ref, without cancellation), max_force, mean_force,
        the ratios and their errors against the reference.
    ``summary``
        one row per (solver, setting): the state the solver stops in (for
        the overdamped flow at each of the paper's tolerances, exactly, or
        ``reached=False`` with a projection from an exponential fit of the
        trajectory's tail), its CPU and wall time, errors, and for each
        solver the time to ``|alpha - ref| < alpha_tol`` and to
        ``max|F| < force_tol``.
    """
    model, x0, _ = problem_model(mesh, problem)
    n = len(x0)
    alpha_tol = float(cfg.get("alpha_tol", 1e-4))
    ftol = float(cfg.get("force_tol", 1e-6))
    newton_tols = sorted((float(t) for t in cfg["newton_tols"]), reverse=True)
    repeats = max(int(cfg.get("repeats", 3)), 1)
    rows, traces = [], []
    opts = newton_options(relax_cfg, model, x0)
    log(f"[{name}] {n} points, {len(mesh['springs'])} springs; reference: default solver "
        f"({', '.join(f'{k}={_num(v)}' for k, v in opts.items()) or 'no options'}) to max|F| <= {newton_tols[-1]:g}")

    # reference: the default solver at its tightest tolerance (its iterates
    # stored, metrics computed afterwards; untraced repeats give the times)
    ref0, _, _ = timed(relax_newton, model, x0, force_tol=newton_tols[-1], **opts)
    if not ref0.success:
        log(f"[{name}] WARNING: reference did not converge: {ref0.message}")
    x_ref = ref0.x
    ref_m = metrics_of(mesh, x_ref, metrics_cfg)
    tr = Tracer(model, mesh, x_ref, metrics_cfg, ref_m)
    ref, trace, r, info = _newton_sweep(model, x0, mesh, tr, opts, newton_tols, repeats, "newton",
                                        metrics_cfg, log, name)
    traces.append(trace)
    rows += r
    log(f"[{name}] reference alpha ratio {ref_m['alpha_ratio']:.6f}, energy {ref.energy:.10g}")
    # the other Newton variant: plain growing steps if the default follows the
    # flow (relax.path_rtol set), else path control at `path_rtol`
    variant = None
    if "path_tol" in opts and cfg.get("plain_newton", True):
        variant = ("newton_plain", newton_options(relax_cfg, model, x0, plain=True))
    elif "path_tol" not in opts and cfg.get("path_rtol"):
        variant = ("newton_path", newton_options({**dict(relax_cfg or {}), "path_rtol": cfg["path_rtol"]},
                                                 model, x0))
    if variant is not None:
        _, trace, r, _ = _newton_sweep(model, x0, mesh, tr, variant[1], newton_tols, repeats, variant[0],
                                       metrics_cfg, log, name)
        traces.append(trace)
        rows += r

    # the paper's overdamped flow: one run at the smallest tol catches all stopping states
    od = cfg["overdamped"]
    dt = float(od.get("dt", 0.01))
    od_tols = sorted((float(t) for t in od["tols"]), reverse=True)
    every = int(od.get("record_every", 2000))
    log(f"[{name}] overdamped dt {dt:g} to mean step < {od_tols[-1]:g} "
        f"(caps: {od['max_steps']} steps, {od['cpu_s']} s CPU), tracing every {every} steps")
    tr.start()
    sw = StopWatchModel(model, dt, od_tols, tr)
    tr.add(0, x0)

    def od_cb(step, x):
        row = tr.add(step, x)
        if step % (every * 25) == 0:
            log(f"[{name}]   overdamped step {step}: {row['cpu_s']:.1f} s, alpha ratio "
                f"{row['alpha_ratio']:.5f} (ref {ref_m['alpha_ratio']:.5f}), max|F| {row['max_force']:.2e}")

    # wall_limit counts the solver's clock (CPU time here), tracing included
    od_res, _, od_wall = timed(relax_overdamped, sw, x0, dt=dt, tol=od_tols[-1], max_steps=int(od["max_steps"]),
                               record_every=every, wall_limit=float(od["cpu_s"]), callback=od_cb)
    od_net = tr.net()
    od_trace = tr.frame()
    fin = dict(iteration=od_res.nit, cpu_s=od_net, **tr.state_row(od_res.x))
    od_trace = pd.concat([od_trace, pd.DataFrame([fin])], ignore_index=True)
    od_trace["mean_step"] = dt * od_trace["mean_force"]
    od_trace["solver"], od_trace["setting"] = "overdamped", f"dt {dt:g}"
    traces.append(od_trace)
    sec_per_step = od_net / max(od_res.nit, 1)
    log(f"[{name}] overdamped: {od_res.message}; {od_net:.1f} s CPU net, {1e3 * sec_per_step:.3f} ms/step")
    for tol in od_tols:
        hit = sw.hits.get(tol)
        if hit is not None:
            rows.append(dict(solver="overdamped", setting=f"tol {tol:g}", tol=tol, reached=True,
                             iterations=hit["step"], cpu_s=hit["cpu_s"], **tr.state_row(hit["x"])))
        else:
            s, t = _project(od_trace["iteration"].iloc[1:], od_trace["mean_step"].iloc[1:], tol, sec_per_step)
            rows.append(dict(solver="overdamped", setting=f"tol {tol:g}", tol=tol, reached=False,
                             iterations=od_res.nit, cpu_s=od_net, projected_steps=s, projected_cpu_s=t,
                             message=od_res.message, **tr.state_row(od_res.x)))

    # classic alternatives
    bl = cfg.get("baselines", {})
    funcs = dict(lbfgs=relax_lbfgs, fire=relax_fire, euler=relax_euler)
    for solver in ("lbfgs", "fire", "euler"):
        if solver not in bl:
            continue
        b = dict(bl[solver])
        cap = float(b.pop("cpu_s", 60))
        every_b = int(b.pop("record_every", 100))
        brep = int(b.pop("repeats", 1))
        btol = float(b.pop("force_tol", ftol))
        log(f"[{name}] {solver} to max|F| <= {btol:g} (cap {cap} s CPU), tracing every {every_b}")
        tr.start()
        tr.add(0, x0)
        r, _, w = timed(funcs[solver], model, x0, force_tol=btol, wall_limit=cap, record_every=every_b,
                        callback=tr.callback, **b)
        net = tr.net()
        t = tr.frame()
        fin = dict(iteration=r.nit, cpu_s=net, **tr.state_row(r.x))
        t = pd.concat([t, pd.DataFrame([fin])], ignore_index=True)
        t["solver"], t["setting"] = solver, f"force_tol {btol:g}"
        traces.append(t)
        cpus, walls = [net], []
        for _ in range(brep - 1 if r.success else 0):
            _, c, w2 = timed(funcs[solver], model, x0, force_tol=btol, wall_limit=cap, record_every=0, **b)
            cpus.append(c)
            walls.append(w2)
        log(f"[{name}] {solver}: {r.message}; {min(cpus):.2f} s CPU net")
        row = dict(solver=solver, setting=f"force_tol {btol:g}", tol=btol, reached=bool(r.success),
                   iterations=r.nit, cpu_s=min(cpus), cpu_median_s=float(np.median(cpus)),
                   wall_s=min(walls) if walls else math.nan, message=r.message, **tr.state_row(r.x))
        if not r.success:
            spi = net / max(r.nit, 1)
            s, tp = _project(t["iteration"].iloc[1:], t["max_force"].iloc[1:], btol, spi)
            row.update(projected_steps=s, projected_cpu_s=tp)
        rows.append(row)

    trace = pd.concat(traces, ignore_index=True)
    summary = pd.DataFrame(rows)
    # time to accuracy, per solver (from the traces; projected where not reached)
    tta = []
    for solver, t in trace.groupby("solver", sort=False):
        t = t.sort_values("cpu_s")
        ta, _ = first_below(t, "alpha_err", alpha_tol)
        tf, _ = first_below(t, "max_force", ftol)
        last = t.iloc[-1]
        spi = float(last["cpu_s"]) / max(float(last["iteration"]), 1)
        pa = pf = math.nan
        if not np.isfinite(ta):
            pa = _project(t["iteration"].iloc[1:], t["alpha_err"].iloc[1:], alpha_tol, spi)[1]
        if not np.isfinite(tf):
            pf = _project(t["iteration"].iloc[1:], t["max_force"].iloc[1:], ftol, spi)[1]
        tta.append(dict(solver=solver, time_to_alpha_s=ta, projected_time_to_alpha_s=pa,
                        time_to_force_s=tf, projected_time_to_force_s=pf,
                        final_cpu_s=float(last["cpu_s"]), final_iterations=int(last["iteration"]),
                        final_alpha_err=float(last["alpha_err"]), final_max_force=float(last["max_force"]),
                        best_alpha_err=float(t["alpha_err"].min())))
    tta = pd.DataFrame(tta)
    summary = summary.merge(tta, on="solver", how="left")
    for df in (summary, trace):
        df.insert(0, "problem", name)
        for k in ("cut", "angle", "p", "lambda0", "lambdaR"):
            df[k] = problem[k]
        df["n_points"] = n
        df["ref_alpha_ratio"] = ref_m["alpha_ratio"]
        df["ref_height_ratio"] = ref_m["height_ratio"]
        df["ref_energy"] = ref.energy
    return summary, trace


def speedups(summary):
    """Per problem: each solver's CPU time to accuracy, and the default's speed-up over it.

    ``time_to_*_s`` are measured (NaN if not reached within the caps);
    ``speedup_*_bound`` is a measured lower bound when a solver never
    reached the accuracy (its whole capped run against the default's time),
    ``speedup_*_projected`` uses the exponential-tail projections.
    """
    out = []
    for prob, s in summary.groupby("problem", sort=False):
        t = s.drop_duplicates("solver").set_index("solver")
        if "newton" not in t.index:
            continue
        na, nf = t.loc["newton", "time_to_alpha_s"], t.loc["newton", "time_to_force_s"]
        for solver, r in t.iterrows():
            ta, tf = r["time_to_alpha_s"], r["time_to_force_s"]
            out.append(dict(problem=prob, solver=solver, time_to_alpha_s=ta,
                            projected_time_to_alpha_s=r["projected_time_to_alpha_s"],
                            time_to_force_s=tf, projected_time_to_force_s=r["projected_time_to_force_s"],
                            final_cpu_s=r["final_cpu_s"], final_iterations=r["final_iterations"],
                            best_alpha_err=r["best_alpha_err"],
                            speedup_alpha=ta / na if np.isfinite(ta) else math.nan,
                            speedup_alpha_bound=(r["final_cpu_s"] / na) if not np.isfinite(ta) else math.nan,
                            speedup_alpha_projected=r["projected_time_to_alpha_s"] / na,
                            speedup_force=tf / nf if np.isfinite(tf) else math.nan,
                            speedup_force_bound=(r["final_cpu_s"] / nf) if not np.isfinite(tf) else math.nan,
                            speedup_force_projected=r["projected_time_to_force_s"] / nf))
    return pd.DataFrame(out)


def same_error_speedup(trace):
    """The default's speed-up at the best error each other solver reached (measured, no projection).

    For each problem and solver: its CPU time to its own smallest
    ``|alpha - ref|`` divided by the default solver's time to that error.
    """
    out = []
    for prob, t in trace.groupby("problem", sort=False):
        nt = t[t["solver"] == "newton"].sort_values("cpu_s")
        for solver, s in t.groupby("solver", sort=False):
            if solver == "newton":
                continue
            s = s.sort_values("cpu_s")
            i = s["alpha_err"].idxmin()
            err, ts = float(s.loc[i, "alpha_err"]), float(s.loc[i, "cpu_s"])
            tn, _ = first_below(nt, "alpha_err", err)
            out.append(dict(problem=prob, solver=solver, alpha_err=err, solver_s=ts, newton_s=tn,
                            speedup=ts / tn if tn and np.isfinite(tn) else math.nan))
    return pd.DataFrame(out)


# ----------------------------------------------------------------------------- studies 2, 3

class PhaseTimer:
    """Times the phases of :func:`relax_newton` from the outside (CPU seconds).

    Wraps the model's ``hessian`` (assembly), ``energy_change`` (line
    search), ``gradient`` and ``energy`` as instance attributes, and for the
    duration of a ``with`` block the linear algebra: the Cholesky's symbolic
    analysis ('analysis', once per run) and numeric factorisation
    ('factorisation'; SuperLU's ``splu`` too when that solver is chosen),
    their ``solve`` outside CG ('triangular_solve') and
    :func:`umbrella.solvers._pcg` ('cg').  'other' is the rest
    (shifted-matrix build, Gershgorin bound, bookkeeping).
    """

    PHASES = ("assembly", "analysis", "factorisation", "triangular_solve", "cg", "line_search", "gradient",
              "energy")

    def __init__(self, model):
        self.model = model
        self.t = dict.fromkeys(self.PHASES, 0.0)
        self.n = dict.fromkeys(self.PHASES, 0)
        self.fill = []
        self.in_cg = False

    def _wrap(self, fn, phase):
        def wrapped(*a, **k):
            t0 = CLOCK()
            try:
                return fn(*a, **k)
            finally:
                self.t[phase] += CLOCK() - t0
                self.n[phase] += 1
        return wrapped

    def _wrap_factor(self, fn, nnz):
        """A factorisation wrapper whose result's ``solve`` counts as triangular solve outside CG."""
        timer = self

        class _Timed:
            def __init__(self, f):
                self._f = f

            def __getattr__(self, name):
                return getattr(self._f, name)

            def solve(self, *a, **k):
                if timer.in_cg:
                    return self._f.solve(*a, **k)
                t0 = CLOCK()
                try:
                    return self._f.solve(*a, **k)
                finally:
                    timer.t["triangular_solve"] += CLOCK() - t0
                    timer.n["triangular_solve"] += 1

        def wrapped(*a, **k):
            t0 = CLOCK()
            try:
                f = fn(*a, **k)
            finally:
                timer.t["factorisation"] += CLOCK() - t0
                timer.n["factorisation"] += 1
            if f is None:
                return None
            timer.fill.append(nnz(f))
            return _Timed(f)

        return wrapped

    def __enter__(self):
        import scipy.sparse.linalg as spla

        from . import cholesky

        self._spla, self._chol = spla, cholesky
        self._saved = (spla.splu, cholesky.CholeskyAnalysis.factor, cholesky.CholeskyAnalysis.__init__,
                       getattr(_solvers, "_pcg", None))
        timer = self
        spla.splu = self._wrap_factor(self._saved[0], lambda lu: int(lu.L.nnz + lu.U.nnz))
        factor = self._wrap_factor(self._saved[1], lambda f: f.nnz)
        cholesky.CholeskyAnalysis.factor = lambda an, A: factor(an, A)
        cholesky.CholeskyAnalysis.__init__ = self._wrap(self._saved[2], "analysis")

        def pcg(*a, **k):
            t0 = CLOCK()
            timer.in_cg = True
            try:
                return timer._saved[3](*a, **k)
            finally:
                timer.in_cg = False
                timer.t["cg"] += CLOCK() - t0
                timer.n["cg"] += 1

        if self._saved[3] is not None:
            _solvers._pcg = pcg
        m = self.model
        for attr, phase in (("hessian", "assembly"), ("energy_change", "line_search"),
                            ("gradient", "gradient"), ("energy", "energy")):
            setattr(m, attr, self._wrap(getattr(type(m), attr).__get__(m), phase))
        return self

    def __exit__(self, *exc):
        spla_splu, factor, init, pcg = self._saved
        self._spla.splu = spla_splu
        self._chol.CholeskyAnalysis.factor = factor
        self._chol.CholeskyAnalysis.__init__ = init
        if pcg is not None:
            _solvers._pcg = pcg
        for attr in ("hessian", "energy_change", "gradient", "energy"):
            self.model.__dict__.pop(attr, None)
        return False


def rss_mb():
    """Current resident set size (MB)."""
    try:
        import psutil

        return psutil.Process().memory_info().rss / 2**20
    except ImportError:  # pragma: no cover
        return math.nan


def peak_rss_mb():
    """Peak resident set size of this process so far (MB; Linux ru_maxrss is in kB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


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
    from .cholesky import CholeskyAnalysis, node_graph

    H = model.hessian(x)
    free = None if model.free is None else np.repeat(model.free, 3)
    A = _solvers.shifted_free(H, shift_rel * _solvers.diagonal_scale(H), free)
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
    lu = _solvers.splu_symmetric(A.tocsc())
    c1 = CLOCK()
    xs = lu.solve(b)
    c2 = CLOCK()
    out.update(superlu_factor_s=c1 - c0, superlu_solve_s=c2 - c1, superlu_nnz=int(lu.L.nnz + lu.U.nnz))
    bn = float(np.linalg.norm(b))
    out.update(chol_residual=float(np.linalg.norm(A @ xc - b)) / bn, superlu_residual=float(np.linalg.norm(A @ xs - b)) / bn,
               solvers_rel_diff=float(np.linalg.norm(xc - xs) / np.linalg.norm(xs)))
    return out


def machine_speed(n=1000, mb=200, repeats=3):
    """What this machine delivers right now, beside a timing that depends on it.

    ``dgemm_gflops``: one-thread ``n x n`` double matrix product (the
    factorisation's dense kernels are of this kind); ``copy_gbs``: a
    ``mb``-MB array copy, read + write (the triangular solves and the
    assembly are bound by memory); ``call_us``: one small in-place numpy
    update, the unit of the per-front loops (the solves of the many small
    fronts are bound by these calls).  Best of ``repeats``.  On a shared
    virtual machine all three move by 10-50 % within an hour, and the large
    solves with them: compare solve times only together with these.
    """
    from scipy.linalg.blas import dgemm

    a = np.asfortranarray(np.random.default_rng(0).random((n, n)))
    src = np.ones(mb * 2 ** 20 // 8)
    dst = np.empty_like(src)
    y, v, calls = np.zeros(64), np.ones(8), 2000
    t_mm, t_cp, t_call = [], [], []
    for _ in range(repeats):
        w0 = time.perf_counter()
        dgemm(1.0, a, a)
        w1 = time.perf_counter()
        np.copyto(dst, src)
        w2 = time.perf_counter()
        for _ in range(calls):
            y[8:16] -= v
        w3 = time.perf_counter()
        t_mm.append(w1 - w0)
        t_cp.append(w2 - w1)
        t_call.append(w3 - w2)
    return {"dgemm_gflops": 2.0 * n ** 3 / min(t_mm) / 1e9, "copy_gbs": 2.0 * src.nbytes / min(t_cp) / 1e9,
            "call_us": 1e6 * min(t_call) / calls}


def solve_benchmark(mesh, problem, relax_cfg=None, force_tol=1e-6, repeats=1, metrics_cfg=None, log=print,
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
    opts = newton_options(relax_cfg, model, x0)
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
    with PhaseTimer(model) as pt:
        w0 = time.perf_counter()
        try:
            res, cpu0, wall0 = timed(relax_newton, model, x0, force_tol=force_tol, log=progress,
                                     callback=keep, **opts)
        except _CPUCap as stop:
            cpu0, wall0 = CLOCK() - c_start, time.perf_counter() - w0
            g = model.gradient(last["x"])
            capped = (f"CPU cap {cpu_cap_s:g} s hit ({stop}); metrics of the state after "
                      f"iteration {last['it']}")
            res = _solvers.RelaxResult(x=last["x"], success=False, message=capped, nit=last["it"],
                                       energy=model.energy(last["x"]), max_force=max_force(g), mean_step=math.nan,
                                       wall_s=wall0, solver="newton")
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


# ----------------------------------------------------------------------------- study 4

HEAVY = ("open3d", "matplotlib", "seaborn")
RELAX_IMPORTS = "import umbrella.jobs, umbrella.run, umbrella.meshio, umbrella.tables, pandas"

_JOB_CHILD = r"""
import json, sys, time, types
t0 = time.perf_counter()
from umbrella.jobs import open_log, relax_job
t_import = time.perf_counter() - t0
import umbrella.solvers as S
S.time = types.SimpleNamespace(perf_counter=time.process_time)  # the row's wall_s: solve CPU time
wc = types.SimpleNamespace(scene="baseline", cut="linear", angle="30", mesh="0",
                           lambda0="0.825", lambdaR="0.975", p="1")
smk = types.SimpleNamespace(
    wildcards=wc, input=types.SimpleNamespace(points={points!r}),
    output=types.SimpleNamespace(row={out!r} + "/row.parquet", positions={out!r} + "/positions.parquet"),
    params=types.SimpleNamespace(scene={{}}, relax={relax!r}, metrics={metrics!r}, config_hash="bench"),
    log=[{out!r} + "/job.log"])
with open_log(smk.log[0]) as log:
    relax_job(smk, log)
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r})
print(json.dumps(dict(import_s=t_import, total_s=time.perf_counter() - t0, heavy=heavy,
                      n_modules=len(sys.modules))))
"""


def _children_cpu():
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run_timed(cmd, env=None, capture=False):
    """``(completed process, wall s, CPU s of the child)``."""
    w0, c0 = time.perf_counter(), _children_cpu()
    p = subprocess.run(cmd, check=True, env=env, capture_output=capture, text=True,
                       stdout=None if capture else subprocess.DEVNULL,
                       stderr=None if capture else subprocess.DEVNULL)
    return p, time.perf_counter() - w0, _children_cpu() - c0


def _time_cmd(cmd, env=None, repeats=5):
    walls, cpus = [], []
    for _ in range(repeats):
        _, w, c = _run_timed(cmd, env)
        walls.append(w)
        cpus.append(c)
    return walls, cpus


def importtime(stmt, env=None):
    """``python -X importtime -c stmt``: import time (us) per top-level package.

    The self time of every imported module summed by its top-level package
    (numpy, scipy, pandas, pyarrow, umbrella, ...; stdlib modules each on
    their own), plus ``"(total)"``.
    """
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", stmt], env=env, check=True,
                       capture_output=True, text=True)
    cum = {}
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        parts = line[len("import time:"):].split("|")
        if len(parts) != 3:
            continue
        top = parts[2].strip().split(".")[0]
        cum[top] = cum.get(top, 0) + int(parts[0])
    cum["(total)"] = sum(cum.values())
    return cum


def overhead_study(workflow_dir, mesh_points, out_dir, relax_cfg=None, metrics_cfg=None, repeats=5,
                   snakefile=None):
    """Per-job cost of a relaxation job outside the solve.

    Returns ``(table, imports)``: ``table`` has one row per measured command
    (wall and CPU time of fresh processes, min and median over
    ``repeats``): bare interpreter, numpy + scipy.sparse, the imports of
    Snakemake's script preamble, open3d (base-mesh jobs only), the
    relaxation job's imports (with the heavy modules they load), and a
    complete relaxation job (the pipeline's ``relax_job`` on the given
    small mesh, outside Snakemake) with its solve time and the heavy modules
    loaded by then (its ``solve_s`` is the solve's CPU time); with
    ``snakefile``, the dry run of the shipped study (DAG construction);
    ``imports`` the import time per top-level package of the relaxation job
    (``-X importtime``).
    """
    env = dict(os.environ, PYTHONPATH=str(workflow_dir))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, stmt in (("python -c pass", "pass"),
                        ("import numpy, scipy.sparse", "import numpy, scipy.sparse, scipy.sparse.linalg"),
                        ("snakemake script preamble", "import pickle; from snakemake import script"),
                        ("import open3d", "import open3d"),
                        ("relaxation job imports", RELAX_IMPORTS)):
        try:
            walls, cpus = _time_cmd([sys.executable, "-c", stmt], env, repeats)
        except subprocess.CalledProcessError:
            continue
        rows.append(dict(what=label, command=f"python -c {stmt!r}", wall_min_s=min(walls),
                         wall_median_s=float(np.median(walls)), cpu_min_s=min(cpus),
                         cpu_median_s=float(np.median(cpus)), repeats=len(walls)))
    check = (f"{RELAX_IMPORTS}; import sys; "
             f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})) or 'none')")
    p = subprocess.run([sys.executable, "-c", check], env=env, check=True, capture_output=True, text=True)
    for r in rows:
        if r["what"] == "relaxation job imports":
            r["heavy_modules"] = p.stdout.strip()
    child = _JOB_CHILD.format(workflow=str(workflow_dir), points=str(mesh_points), out=str(out_dir),
                              relax=dict(relax_cfg or {"solver": "newton", "force_tol": 1e-6}),
                              metrics=dict(metrics_cfg or {}), heavy=HEAVY)
    walls, cpus, info = [], [], None
    for _ in range(repeats):
        p, w, c = _run_timed([sys.executable, "-c", child], env, capture=True)
        walls.append(w)
        cpus.append(c)
        info = json.loads(p.stdout.strip().splitlines()[-1])
    row_df = pd.read_parquet(out_dir / "row.parquet")
    rows.append(dict(what="relaxation job (relax_job, small mesh)", command="umbrella.jobs.relax_job",
                     wall_min_s=min(walls), wall_median_s=float(np.median(walls)), cpu_min_s=min(cpus),
                     cpu_median_s=float(np.median(cpus)), repeats=len(walls),
                     heavy_modules=",".join(info["heavy"]) or "none",
                     solve_s=float(row_df["wall_s"].iloc[0]), n_points=int(row_df["n_points"].iloc[0]),
                     import_s=info["import_s"]))
    if snakefile is not None and Path(snakefile).is_file():
        # building the shipped study's DAG (every job missing): paid once per invocation
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "-n", "--quiet", "rules",
                   "--nolock", "--directory", tmp]
            try:
                _, w, c = _run_timed(cmd, env)
                rows.append(dict(what="snakemake -n (shipped study DAG)", command=" ".join(cmd[2:]),
                                 wall_min_s=w, wall_median_s=w, cpu_min_s=c, cpu_median_s=c, repeats=1))
            except subprocess.CalledProcessError:
                pass
    imp = importtime(RELAX_IMPORTS, env)
    imports = pd.DataFrame(sorted(imp.items(), key=lambda kv: -kv[1]), columns=["package", "import_us"])
    imports["import_s"] = imports["import_us"] / 1e6
    return pd.DataFrame(rows), imports


def read_job_tsvs(root):
    """All Snakemake ``benchmark:`` TSVs under ``root`` as one table (rule = first path part)."""
    root = Path(root)
    frames = []
    for p in sorted(root.rglob("*.tsv")):
        try:
            d = pd.read_csv(p, sep="\t")
        except Exception:  # noqa: BLE001 - a half-written file is skipped
            continue
        rel = p.relative_to(root)
        d["rule"] = rel.parts[0]
        d["job"] = str(rel.with_suffix(""))
        frames.append(d)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def study_cost(n_runs, n_meshes, n_base, per_job_overhead_s, solve_s, base_mesh_s, cut_mesh_s,
               cores=2, tsv=None, dag_s=None, jobs=None):
    """Projected wall time of the shipped study on ``cores`` otherwise idle cores.

    Model (CPU seconds, i.e. an idle machine): every job pays
    ``per_job_overhead_s`` (process start, imports, I/O) plus its work
    (``solve_s`` per relaxation, ``base_mesh_s``/``cut_mesh_s`` per mesh
    job); the jobs spread over ``cores``; ``dag_s`` (building the DAG) is
    paid once.  When ``tsv`` (the per-job ``benchmark:`` TSVs of a run of
    the pipeline) has jobs of a kind, their mean CPU time (``cpu_time``
    column) replaces the model for that kind, and their mean wall time
    (``s``) gives a second, as-observed projection.
    Returns a table: one row per job kind and a total.
    """
    rows = []
    cores = int(cores)
    if tsv is not None and len(tsv) and jobs is not None:
        tsv = tsv[tsv["job"].isin(set(jobs))]  # only the jobs of this study
    kinds = (("base_mesh", n_base, base_mesh_s), ("cut_mesh", n_meshes, cut_mesh_s),
             ("relax", n_runs, solve_s))
    for kind, count, work in kinds:
        cpu_m = wall_m = math.nan
        n_meas = 0
        if tsv is not None and len(tsv):
            job = tsv["job"]
            if kind == "base_mesh":
                sel = job.str.startswith("meshes/base/")
            elif kind == "cut_mesh":
                sel = job.str.startswith("meshes/") & ~job.str.startswith("meshes/base/")
            else:
                sel = job.str.startswith("runs/")
            if sel.any():
                n_meas = int(sel.sum())
                wall_m = float(tsv.loc[sel, "s"].mean())
                if "cpu_time" in tsv:
                    cpu_m = float(pd.to_numeric(tsv.loc[sel, "cpu_time"], errors="coerce").mean())
        model_s = per_job_overhead_s + work
        per = cpu_m if np.isfinite(cpu_m) else model_s
        rows.append(dict(kind=kind, jobs=int(count), per_job_model_cpu_s=model_s, tsv_jobs=n_meas,
                         per_job_tsv_cpu_s=cpu_m, per_job_tsv_wall_s=wall_m, per_job_used_s=per,
                         source=f"benchmark TSVs ({n_meas} of {count} jobs)" if np.isfinite(cpu_m) else "model",
                         cpu_s=per * count,
                         observed_wall_s=(wall_m * count / cores) if np.isfinite(wall_m) else math.nan))
    df = pd.DataFrame(rows)
    total_cpu = float(df["cpu_s"].sum())
    extra = float(dag_s or 0.0)
    obs = float(df["observed_wall_s"].sum()) if df["observed_wall_s"].notna().all() else math.nan
    df["wall_s"] = df["cpu_s"] / cores
    df = pd.concat([df, pd.DataFrame([dict(kind="total", jobs=int(df["jobs"].sum()), cpu_s=total_cpu,
                                           source=f"+ {extra:.1f} s DAG", wall_s=total_cpu / cores + extra,
                                           observed_wall_s=obs + extra if np.isfinite(obs) else math.nan)])],
                   ignore_index=True)
    df["cores"] = cores
    return df


# ----------------------------------------------------------------------------- text

def md_table(df, cols=None, floatfmt="{:.3g}"):
    """A small Markdown table (no tabulate dependency)."""
    cols = list(cols or df.columns)

    def f(v):
        if isinstance(v, (float, np.floating)):
            return "" if not np.isfinite(v) else floatfmt.format(v)
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(f(r[c]) for c in cols) + " |" for _, r in df.iterrows()]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- configuration

# The `benchmarks` target's settings: this is their one place; a `benchmarks:`
# section of the study config overrides them key by key (:func:`bench_config`).
# Times are CPU seconds of one thread; caps bound each slow solver's run.
DEFAULTS = {
    "problems": {                     # parameter points of study 1 (the first is the headline)
        "example": {"cut": "linear", "angle": 30.0, "p": 1.0, "lambda0": 0.825, "lambdaR": 0.975},  # Fig. 2b
        "extensile": {"cut": "linear", "angle": 30.0, "p": 1.0, "lambda0": 1.15, "lambdaR": 1.05},
        "large_cut": {"cut": "linear", "angle": 180.0, "p": 2.0, "lambda0": 0.875, "lambdaR": 0.95},
    },
    "accuracy": {                     # study 1, on the default mesh
        "points_per_surface": None,   # None: the study's mesh.points_per_surface
        "replicate": 0,
        "alpha_tol": 1.0e-4,          # "same accuracy": |alpha ratio - reference| below this
        "force_tol": 1.0e-6,
        "repeats": 3,                 # untraced repeats of each Newton variant (min and median)
        "plain_newton": True,         # variant when the default has path control
        "path_rtol": 0.1,             # variant when it has not (relax.path_rtol: null)
        "newton_tols": [1.0e-2, 1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8, 1.0e-9, 1.0e-10],
        "overdamped": {"dt": 0.01, "tols": [1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7], "max_steps": 2000000,
                       "cpu_s": 120.0, "record_every": 2000},
        "baselines": {
            "lbfgs": {"force_tol": 1.0e-6, "cpu_s": 60.0, "record_every": 25, "maxcor": 10, "repeats": 2},
            "fire": {"force_tol": 1.0e-6, "cpu_s": 60.0, "record_every": 50, "repeats": 2},
            "euler": {"force_tol": 1.0e-6, "cpu_s": 45.0, "record_every": 2000, "safety": 1.9},
        },
    },
    "resolution": {                   # study 2 at one problem
        "problem": "example",
        "points_per_surface": [250, 500, 1000, 2000, 4000, 8000, 16000],
        "meshes": 3,
        "alpha_tol": 0.01,            # recommended: smallest level within this of the finest
    },
    "scaling": {                      # study 3 (replicate 0); sizes not in `resolution` run first
        "problem": "example",
        "points_per_surface": [1000, 2000, 4000, 8000, 16000, 32000, 50000],
        "fit_from": 2000,
    },
    # a solve past the CPU cap is reported as such (converged False, cpu_capped True)
    # (sizes from repeat_below on are solved repeats_large times: a single run of a
    # minute-long, memory-bound solve is at the mercy of the shared machine's speed)
    "solve": {"force_tol": 1.0e-6, "repeats": 3, "repeat_below": 4000, "repeats_large": 2,
              "cpu_cap_s": 1500.0},
    "overhead": {"repeats": 5, "points_per_surface": 500},
    "cost": {"tsv_dir": "results/benchmarks/jobs", "cores": 2},   # per-job TSVs of a pipeline run, if any
    "targets": {"speedup_vs_overdamped": 100.0, "default_solve_s": 1.0, "solve_50k_s": 60.0,
                "study_s": 900.0},
}


def _merge(base, extra):
    out = dict(base)
    for k, v in (extra or {}).items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def bench_config(cfg):
    """``config['benchmarks']`` laid over :data:`DEFAULTS` (a study config may omit it)."""
    b = _merge(DEFAULTS, (cfg or {}).get("benchmarks", {}))
    if b["accuracy"]["points_per_surface"] is None:
        b["accuracy"]["points_per_surface"] = int((cfg or {}).get("mesh", {}).get("points_per_surface", 2000))
    for study in ("resolution", "scaling"):
        if b[study]["problem"] not in b["problems"]:
            raise ValueError(f"benchmarks.{study}.problem: unknown problem {b[study]['problem']!r}; "
                             f"accepted: {', '.join(b['problems'])}")
    return b


def angle_str(a):
    """Path spelling of a cut angle (as :func:`umbrella.config.fmt`)."""
    from .config import fmt

    return fmt(a)


# ----------------------------------------------------------------------------- figures

SOLVER_STYLE = {
    "newton": dict(color="C0", marker="o", label="implicit flow / Newton (default solver)"),
    "newton_plain": dict(color="C9", marker=".", label="plain growing-step Newton (path_rtol null)"),
    "newton_path": dict(color="C9", marker=".", label="implicit flow with path control (path_rtol 0.1)"),
    "overdamped": dict(color="C3", marker=None, label="overdamped, dt 0.01 (paper)"),
    "euler": dict(color="C1", marker=None, label="explicit Euler, largest stable dt"),
    "fire": dict(color="C2", marker=None, label="FIRE (JAX-MD parameters)"),
    "lbfgs": dict(color="C4", marker=None, label="L-BFGS (scipy)"),
}


def save_figure(fig, path, **kw):
    """``fig.savefig`` through :func:`umbrella.meshio.atomic_path` (temporary name, then rename)."""
    from .meshio import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kw)


def write_text_atomic(path, text):
    """Write ``text`` through :func:`umbrella.meshio.atomic_path`."""
    from .meshio import atomic_path

    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_accuracy(summary, trace, path, alpha_tol=1e-4, force_tol=1e-6, paper_tol=1e-6):
    """Wall time against |alpha ratio - ref|, energy gap and max|F| (log-log), per problem."""
    plt = _mpl()
    probs = list(dict.fromkeys(trace["problem"]))
    quantities = (("alpha_err", r"$|\alpha$ ratio $-$ reference$|$", alpha_tol),
                  ("energy_gap", r"energy gap $E - E_{ref}$", None),
                  ("max_force", r"max$_i |F_i|$", force_tol))
    fig, axes = plt.subplots(len(quantities), len(probs), figsize=(4.6 * len(probs), 9.5),
                             squeeze=False, sharex="col")
    floor = 1e-16
    for j, prob in enumerate(probs):
        t = trace[trace["problem"] == prob]
        s = summary[summary["problem"] == prob]
        for i, (col, lab, thr) in enumerate(quantities):
            ax = axes[i, j]
            for solver, st in SOLVER_STYLE.items():
                d = t[t["solver"] == solver].sort_values("cpu_s")
                if d.empty:
                    continue
                x = np.maximum(d["cpu_s"].to_numpy(float), 1e-3)
                y = np.maximum(np.abs(d[col].to_numpy(float)), floor)
                ax.plot(x, y, color=st["color"], marker=st["marker"], ms=3, lw=1.4,
                        label=st["label"] if (i == 0 and j == 0) else None)
            # the paper's stopping rule on the overdamped curve
            od = s[s["solver"] == "overdamped"]
            for _, r in od.iterrows():
                tol = r["tol"]
                big = np.isclose(tol, paper_tol)
                if r["reached"]:
                    ax.plot(max(r["cpu_s"], 1e-3), max(abs(r[col]), floor), marker="*" if big else "s",
                            color="C3", ms=13 if big else 5, mec="k", zorder=5)
                elif big and np.isfinite(r.get("projected_cpu_s", np.nan)):
                    ax.axvline(r["projected_cpu_s"], color="C3", ls=":", lw=1)
                    ax.annotate(f"paper's tol {tol:g}\n(projected)", (r["projected_cpu_s"], 0.5),
                                xycoords=("data", "axes fraction"), fontsize=7, color="C3",
                                rotation=90, ha="right", va="center")
            nd = s[(s["solver"] == "newton") & np.isclose(s["tol"], force_tol)]
            for _, r in nd.iterrows():
                ax.plot(max(r["cpu_s"], 1e-3), max(abs(r[col]), floor), marker="D", color="C0",
                        ms=8, mec="k", zorder=6)
            if thr is not None:
                ax.axhline(thr, color="0.5", ls="--", lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            if i == 0:
                r0 = t.iloc[0]
                ax.set_title(f"{prob}: {r0['cut']} {r0['angle']:g} deg, p {r0['p']:g}, "
                             f"$\\lambda_0$ {r0['lambda0']:g}, $\\lambda_R$ {r0['lambdaR']:g}", fontsize=9)
            if j == 0:
                ax.set_ylabel(lab)
            if i == len(quantities) - 1:
                ax.set_xlabel("solver CPU time (s, one core)")
    axes[0, 0].plot([], [], "*", color="C3", mec="k", ms=11, label="paper's stopping rule (tol 1e-6)")
    axes[0, 0].plot([], [], "s", color="C3", mec="k", ms=5, label="overdamped stops at tol 1e-4..1e-7")
    axes[0, 0].plot([], [], "D", color="C0", mec="k", ms=7, label="Newton at default force_tol 1e-6")
    fig.legend(loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, path, dpi=130)
    plt.close(fig)


def plot_resolution(tab, runs, path, rec=None, extra=None):
    """Alpha, height and radius ratios (mean +- std over meshes) and solve time vs resolution.

    ``extra``: single-mesh solves at further resolutions (the scaling-only
    sizes), drawn as open markers.
    """
    plt = _mpl()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    x = tab["points_per_surface"].to_numpy(float)
    ax = axes[0]
    ax.errorbar(x, tab["alpha_ratio_mean"], tab["alpha_ratio_std"], marker="o", capsize=3,
                label="mean +- std over meshes")
    ax.scatter(runs["points_per_surface"], runs["alpha_ratio"], s=8, color="0.5", zorder=3, label="single meshes")
    if extra is not None and len(extra):
        ax.scatter(extra["points_per_surface"], extra["alpha_ratio"], s=30, facecolors="none",
                   edgecolors="C0", zorder=3, label="single mesh (scaling sizes)")
        axes[2].plot(extra["points_per_surface"], extra["cpu_s"], "o", mfc="none", color="C0")
    ax.axhspan(-0.1, 0.1, color="0.9", zorder=0, label="proper closure band")
    ax.legend(fontsize=7)
    ax.set_ylabel(r"$\alpha$ ratio")
    ax = axes[1]
    for c, lab in (("height_ratio", "height"), ("radius_rim_ratio", "rim radius"),
                   ("radius_widest_ratio", "widest radius")):
        ax.errorbar(x, tab[f"{c}_mean"], tab[f"{c}_std"], marker="o", capsize=3, label=lab)
    ax.set_ylabel("ratio (final / initial)")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.plot(x, tab["cpu_s_mean"], marker="o", label="default solve (mean)")
    ax.set_yscale("log")
    ax.set_ylabel("solve CPU time (s, one core)")
    ax2 = ax.twinx()
    err = np.maximum(tab["alpha_ratio_disc_err"].to_numpy(float), 1e-6)
    ax2.plot(x[:-1], err[:-1], marker="s", color="C3", label=r"$|\Delta\alpha$ ratio$|$ vs finest")
    ax2.set_yscale("log")
    ax2.set_ylabel(r"discretisation error of $\alpha$ ratio", color="C3")
    for a in axes:
        a.set_xscale("log")
        a.set_xlabel("points per surface")
        if rec is not None:
            a.axvline(rec, color="0.6", ls="--", lw=0.8)
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
    plt.close(fig)


def _loglog_vs_points(ax, ylabel, legend_size, loc="best", ncol=1):
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("points (both surfaces)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=legend_size, loc=loc, ncol=ncol)


def plot_scaling(df, fits, path, target=None):
    """Newton time by phase, one factorisation by each linear solver, and peak memory vs points."""
    plt = _mpl()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4))
    x = df["n_points"].to_numpy(float)
    ax = axes[0]
    ax.plot(x, df["cpu_s"], "o-", color="k", label="total (CPU)")
    ax.plot(x, df["wall_s"], "x:", color="k", lw=0.8, label="total (wall)")
    for ph, c in (("factorisation_s", "C0"), ("analysis_s", "C6"), ("assembly_s", "C1"), ("cg_s", "C5"),
                  ("line_search_s", "C2"), ("triangular_solve_s", "C4"), ("other_s", "0.6")):
        if ph not in df:
            continue
        ax.plot(x, np.maximum(df[ph].to_numpy(float), 1e-4), ".--", color=c, label=ph[:-2].replace("_", " "))
    f = fits[fits["quantity"] == "cpu_s"]
    if len(f):
        b, a = float(f["exponent"].iloc[0]), float(f["prefactor"].iloc[0])
        xx = np.geomspace(x.min(), x.max(), 50)
        ax.plot(xx, a * xx ** b, color="k", lw=0.7, ls=":", label=f"fit: n$^{{{b:.2f}}}$")
    if target is not None:
        at = df[df["points_per_surface"] == target[0]]
        if len(at):
            ax.plot([float(at["n_points"].iloc[0])], [target[1]], marker="*", ms=12, color="C3", ls="none",
                    label=f"target: {target[0]} per surface in {target[1]:g} s")
    # eleven entries: two columns in two decades of headroom above the curves
    _loglog_vs_points(ax, "time (s, one core)", 7, loc="upper left", ncol=2)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi * 100)
    ax = axes[1]
    if "chol_factor_s" in df:
        for col, c, lab in (("chol_factor_s", "C0", "Cholesky (default): factorisation"),
                            ("chol_solve_s", "C0", "Cholesky: solve"),
                            ("superlu_factor_s", "C3", "SuperLU: factorisation"),
                            ("superlu_solve_s", "C3", "SuperLU: solve")):
            ax.plot(x, df[col], "o-" if "factor" in col else "x:", color=c, label=lab)
        ax.set_title("one Newton matrix at the equilibrium", fontsize=9)
    _loglog_vs_points(ax, "time (s, one core)", 7)
    ax = axes[2]
    ax.plot(x, df["peak_rss_mb"], "o-", label="peak RSS of the job")
    ax.plot(x, df["rss_before_mb"], ".--", label="RSS before the solve")
    _loglog_vs_points(ax, "memory (MB)", 8)
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
    plt.close(fig)


# ----------------------------------------------------------------------------- gathering

def _read(paths):
    return pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)


def gather(study, inp, out, params, log=print):
    """Combine one study's job outputs into its tables and figure (called by bench_gather.py)."""
    from .meshio import atomic_write_parquet

    if study == "accuracy":
        summary, trace = _read(inp.summaries), _read(inp.traces)
        sp, same = speedups(summary), same_error_speedup(trace)
        atomic_write_parquet(summary, out.summary)
        atomic_write_parquet(trace, out.trace)
        atomic_write_parquet(sp, out.speedups)
        atomic_write_parquet(same, out.same_error)
        plot_accuracy(summary, trace, out.figure, alpha_tol=params.alpha_tol, force_tol=params.force_tol)
        log("\n" + md_table(sp))
    elif study == "resolution":
        runs = _read(inp.rows)
        tab, rec = resolution_table(runs, alpha_tol=params.alpha_tol)
        extra = _read(inp.extra) if len(inp.extra) else None
        atomic_write_parquet(runs, out.runs)
        atomic_write_parquet(tab, out.table)
        plot_resolution(tab, runs, out.figure, rec, extra=extra)
        log(f"recommended points_per_surface: {rec} (alpha_tol {params.alpha_tol:g}; None: not converged "
            "over the levels studied)\n" + md_table(tab))
    elif study == "scaling":
        rows = _read(inp.rows)
        rows = rows[rows["replicate"] == 0]
        df, fits = scaling_table(rows, fit_from=params.fit_from)
        atomic_write_parquet(df, out.table)
        atomic_write_parquet(fits, out.fits)
        plot_scaling(df, fits, out.figure, target=params.target)
        log("\n" + md_table(df) + "\n\n" + md_table(fits))
    elif study == "cost":
        from .meshio import read_parquet_checked

        ov = pd.read_parquet(inp.overhead)
        acc = pd.read_parquet(inp.accuracy)
        _, meta = read_parquet_checked(inp.mesh)
        by = ov.set_index("what")
        job = by.loc["relaxation job (relax_job, small mesh)"]
        col = "cpu_min_s"
        bare = float(by.loc["python -c pass", col])
        smk = float(by.loc["snakemake script preamble", col]) - bare if "snakemake script preamble" in by.index else 0.0
        per_job = float(job[col]) - float(job["solve_s"]) + max(smk, 0.0)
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
           "other_s", "peak_rss_mb", "rss_before_mb", "factor_nnz", "dgemm_gflops", "copy_gbs", "call_us", "blas_threads"]
    L += [md_table(sc[[c for c in scc if c in sc.columns]]), "", md_table(fits), ""]
    L += ["## 4. Whole-study cost", "", md_table(ov.drop(columns=["command"], errors="ignore")), "",
          md_table(imp.head(10)), "", md_table(cost), ""]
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
             if "dgemm_gflops" in big and np.isfinite(big["dgemm_gflops"]) else "")
          + " -> "
          f"{'MET' if big['cpu_s'] <= targets['solve_50k_s'] and big['converged'] else 'NOT MET'}",
          f"- whole study <= {targets['study_s']:g} s: projected {_fmt_s(t_study)} on {int(cost['cores'].iloc[0])} "
          f"idle cores from CPU times ({total['source'].iloc[0] if len(total) else ''}; "
          f"{'; '.join(cost.loc[cost['kind'] != 'total', 'source'].astype(str))}); "
          f"as observed (wall, shared machine): {_fmt_s(float(total['observed_wall_s'].iloc[0]) if len(total) else math.nan)}"
          f" -> {'MET' if t_study <= targets['study_s'] else 'NOT MET'}", ""]
    return "\n".join(L)
