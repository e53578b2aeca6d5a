"""Study 1, what accuracy costs: solver time against error on one parameter point.

:func:`accuracy_study` races the paper's overdamped flow (dt 0.01, its
mean-step stopping rule), the default implicit-flow/Newton solver across
force tolerances (and plain Newton without the flow-following step control)
and three classic alternatives (:mod:`umbrella.solve.baselines`: L-BFGS, FIRE,
explicit Euler at the largest stable dt).  Reference = the default solver at
its tightest tolerance.  Times are the solvers' own CPU seconds: time spent
tracing (metrics of intermediate states, :class:`Tracer`) is measured and
subtracted; repeated solves report min and median.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from umbrella.solve.baselines import relax_euler, relax_fire, relax_lbfgs
from umbrella.bench.problems import metrics_of, newton_options, problem_model
from umbrella.bench.timing import CLOCK, timed
from umbrella.solve.solvers import max_force, relax_newton, relax_overdamped
from umbrella.solve.options import default

FORCE_TOL = default("newton", "force_tol")

TRACE_METRICS = ("alpha_ratio", "height_ratio", "radius_rim_ratio", "radius_widest_ratio")


def _num(v):
    return f"{v:.4g}" if isinstance(v, (int, float)) else str(v)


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


def _newton_sweep(model, x0, tr, opts, tols, repeats, label, log, name):
    """Trace one Newton variant to the tightest tolerance; summary rows for every tolerance."""
    ref_tol = tols[-1]
    states = [(0, np.array(x0, dtype=float))]
    first, _, _ = timed(relax_newton, model, x0, force_tol=ref_tol,
                        callback=lambda it, x: states.append((it, x.copy())), **opts)
    runs = [timed(relax_newton, model, x0, force_tol=ref_tol, **opts) for _ in range(repeats)]
    for r, _, _ in runs:
        if not np.array_equal(np.asarray(r.history["energy"]), np.asarray(first.history["energy"])):
            log(f"[{name}] WARNING: {label} iterates differ between runs")
    L = min(len(r.history["cpu_s"]) for r, _, _ in runs)
    times = np.array([np.asarray(r.history["cpu_s"])[:L] for r, _, _ in runs])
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
    return first, trace, rows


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
    ftol = float(cfg.get("force_tol", FORCE_TOL))
    newton_tols = sorted((float(t) for t in cfg["newton_tols"]), reverse=True)
    repeats = max(int(cfg.get("repeats", 3)), 1)
    rows, traces = [], []
    opts = newton_options(relax_cfg)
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
    ref, trace, r = _newton_sweep(model, x0, tr, opts, newton_tols, repeats, "newton", log, name)
    traces.append(trace)
    rows += r
    log(f"[{name}] reference alpha ratio {ref_m['alpha_ratio']:.6f}, energy {ref.energy:.10g}")
    # the other Newton variant: plain growing steps if the default follows the
    # flow (relax.path_rtol set), else path control at `path_rtol`
    variant = None
    if "path_rtol" in opts and cfg.get("plain_newton", True):
        variant = ("newton_plain", newton_options(relax_cfg, plain=True))
    elif "path_rtol" not in opts and cfg.get("path_rtol"):
        variant = ("newton_path", newton_options({**dict(relax_cfg or {}), "path_rtol": cfg["path_rtol"]}))
    if variant is not None:
        _, trace, r = _newton_sweep(model, x0, tr, variant[1], newton_tols, repeats, variant[0], log, name)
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

    # cpu_limit counts the process's CPU time, tracing included
    od_res, _, _ = timed(relax_overdamped, sw, x0, dt=dt, tol=od_tols[-1], max_steps=int(od["max_steps"]),
                         record_every=every, cpu_limit=float(od["cpu_s"]), callback=od_cb)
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
        r, _, w = timed(funcs[solver], model, x0, force_tol=btol, cpu_limit=cap, record_every=every_b,
                        callback=tr.callback, **b)
        net = tr.net()
        t = tr.frame()
        fin = dict(iteration=r.nit, cpu_s=net, **tr.state_row(r.x))
        t = pd.concat([t, pd.DataFrame([fin])], ignore_index=True)
        t["solver"], t["setting"] = solver, f"force_tol {btol:g}"
        traces.append(t)
        cpus, walls = [net], []
        for _ in range(brep - 1 if r.success else 0):
            _, c, w2 = timed(funcs[solver], model, x0, force_tol=btol, cpu_limit=cap, record_every=0, **b)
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
