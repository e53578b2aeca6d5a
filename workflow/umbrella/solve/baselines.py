"""Classic alternative relaxation solvers, for the "what accuracy costs" benchmarks.

These are the solvers a user might reach for instead of
:func:`umbrella.solve.solvers.relax_newton`; the benchmarks (:mod:`umbrella.bench.report`)
race them against it on the same model.  Each takes a
:class:`umbrella.model.energy.Model` and returns a
:class:`umbrella.solve.solvers.RelaxResult` with the same fields, the same
convergence criterion (``max_i |F_i| <= force_tol``), ``wall_limit`` /
``cpu_limit`` (seconds of either clock, :class:`umbrella.solve.solvers.Clock`) and a
``callback(iteration, x)`` called every ``record_every`` iterations, so all
of them can be traced the same way.

``lbfgs``
    ``scipy.optimize.minimize(method="L-BFGS-B")`` on ``energy`` and
    ``gradient``, stopped by our force criterion from its callback (its own
    ``gtol``/``ftol`` are switched off).  No bounds.
``fire``
    FIRE (Bitzek et al., PRL 97, 170201, 2006) as in JAX-MD's
    ``minimize.fire_descent``: velocity Verlet with unit masses and its
    standard parameters (dt_start 0.1, dt_max 0.4, n_min 5, f_inc 1.1,
    f_dec 0.5, alpha_start 0.1, f_alpha 0.99).
``euler``
    Explicit Euler on the gradient flow (the paper's scheme) at the largest
    stable time step, ``dt = safety / lambda_max(H(x0))`` with
    ``safety = 1.9`` (stable below 2) and ``lambda_max`` from
    ``scipy.sparse.linalg.eigsh``; stopped by the force criterion.  The
    energy is checked every ``check_every`` steps and a rise rolls back and
    halves dt, as in :func:`umbrella.solve.solvers.relax_overdamped`.

No NaN leaves these solvers: a non-finite state is rolled back (``fire``,
``euler``) or ends the run with the last finite iterate (``lbfgs``).
"""

from __future__ import annotations

import numpy as np

from umbrella.solve.solvers import Clock, _record, max_force, stop_message

BASELINES = ("lbfgs", "fire", "euler")

# JAX-MD minimize.fire_descent defaults
FIRE_DEFAULTS = dict(dt_start=0.1, dt_max=0.4, n_min=5, f_inc=1.1, f_dec=0.5,
                     alpha_start=0.1, f_alpha=0.99)


def lambda_max(model, x, tol=1e-3):
    """Largest eigenvalue of the Hessian at ``x`` (``eigsh``, which='LA')."""
    import scipy.sparse.linalg as spla

    H = model.hessian(x)
    if model.free is not None:
        free = np.repeat(model.free, 3)
        H = H[free][:, free]
    v0 = np.random.default_rng(0).standard_normal(H.shape[0])
    val = spla.eigsh(H, k=1, which="LA", tol=tol, v0=v0, return_eigenvectors=False)
    return float(val[0])


def _finish(x, g, E, ok, msg, nit, mean_step, clock, solver, hist):
    return clock.result(x=x, success=ok, message=msg, nit=nit, energy=float(E), max_force=max_force(g),
                        mean_step=float(mean_step), solver=solver, history=hist)


def relax_lbfgs(model, x0, force_tol=1e-6, max_iter=200_000, maxcor=10, wall_limit=None,
                cpu_limit=None, record_every=1, callback=None, log=None, log_every=1000):
    """scipy's L-BFGS-B on the model until ``max|F| <= force_tol``.

    ``maxcor`` is the number of stored correction pairs (scipy's default 10).
    scipy's own stopping tests are disabled (``gtol = ftol = 0``) so the run
    ends on our criterion, the iteration cap, a time limit, or scipy's
    line-search failure (reported in ``message``: at round-off the energy
    cannot resolve a decrease).
    """
    from scipy.optimize import minimize

    clock = Clock(wall_limit, cpu_limit)
    x0 = np.array(x0, dtype=float)
    shape = x0.shape
    cache = {}
    hist: dict = {}
    state = dict(it=0, status=None)

    def fun(z):
        x = z.reshape(shape)
        E = model.energy(x)
        g = model.gradient(x)
        if not (np.isfinite(E) and np.all(np.isfinite(g))):
            return np.inf, np.zeros_like(z)
        cache["z"], cache["E"], cache["g"] = z.copy(), E, g
        return E, g.ravel()

    def cb(intermediate_result):
        z = intermediate_result.x
        state["it"] += 1
        it = state["it"]
        if "z" in cache and np.array_equal(z, cache["z"]):
            E, g = cache["E"], cache["g"]
        else:
            E, g = model.energy(z.reshape(shape)), model.gradient(z.reshape(shape))
            cache["z"], cache["E"], cache["g"] = z.copy(), E, g
        fmax = max_force(g)
        state["best"] = (z.copy(), E, g)
        if record_every and it % record_every == 0:
            _record(hist, iteration=it, **clock.stamp(), energy=E, max_force=fmax)
            if callback is not None:
                callback(it, z.reshape(shape))
        if log is not None and it % log_every == 0:
            log(f"lbfgs it {it}: energy {E:.10e}, max|F| {fmax:.3e}")
        if fmax <= force_tol:
            state["status"] = "ok"
            raise StopIteration
        state["status"] = clock.over()
        if state["status"] is not None:
            raise StopIteration

    E0, g0 = model.energy(x0), model.gradient(x0)
    if not np.isfinite(E0):
        raise ValueError("lbfgs: initial energy is not finite")
    state["best"] = (x0.ravel().copy(), E0, g0)
    if max_force(g0) <= force_tol:
        return _finish(x0, g0, E0, True, "initial state already converged", 0, 0.0, clock, "lbfgs", hist)
    res = minimize(fun, x0.ravel(), jac=True, method="L-BFGS-B", callback=cb,
                   options=dict(maxiter=int(max_iter), maxcor=int(maxcor), gtol=0.0, ftol=0.0,
                                maxfun=10 * int(max_iter), maxls=40))
    z = res.x if np.all(np.isfinite(res.x)) else state["best"][0]
    x = z.reshape(shape)
    E, g = model.energy(x), model.gradient(x)
    if not np.isfinite(E):
        z, E, g = state["best"]
        x = z.reshape(shape)
    fmax = max_force(g)
    it = state["it"]
    if state["status"] == "ok" or fmax <= force_tol:
        ok, msg = True, f"max|F| {fmax:.3e} <= force_tol {force_tol:g} after {it} iterations ({res.nfev} evaluations)"
    elif state["status"] in ("wall", "cpu"):
        what = "wall-time" if state["status"] == "wall" else "CPU-time"
        ok, msg = False, f"{what} limit hit after {it} iterations with max|F| {fmax:.3e} > force_tol {force_tol:g}"
    else:
        ok, msg = False, (f"scipy stopped ({res.message}) after {it} iterations with max|F| "
                          f"{fmax:.3e} > force_tol {force_tol:g}")
    dx = x - x0
    return _finish(x, g, E, ok, msg, it, float(np.mean(np.linalg.norm(dx, axis=1))) / max(it, 1),
                   clock, "lbfgs", hist)


def _should_stop(fmax, force_tol, step, max_steps, clock):
    """``(stop, status)`` at the head of an explicit loop: "ok" when max|F| <= force_tol,
    None at the step cap, "wall"/"cpu" past a time limit (see solvers.stop_message)."""
    if fmax <= force_tol:
        return True, "ok"
    if step >= max_steps:
        return True, None
    over = clock.over()
    return over is not None, over


def relax_fire(model, x0, force_tol=1e-6, max_steps=1_000_000, wall_limit=None, cpu_limit=None, record_every=100,
               callback=None, log=None, log_every=10_000, **params):
    """FIRE descent (JAX-MD's ``fire_descent``, unit masses) until ``max|F| <= force_tol``.

    ``params`` override :data:`FIRE_DEFAULTS`.  A step that produces a
    non-finite force or energy is undone and treated like an uphill step
    (velocity zeroed, dt multiplied by ``f_dec``).
    """
    p = {**FIRE_DEFAULTS, **params}
    clock = Clock(wall_limit, cpu_limit)
    x = np.array(x0, dtype=float)
    hist: dict = {}
    F = -model.gradient(x)
    if not np.all(np.isfinite(F)):
        raise ValueError("fire: initial force is not finite")
    V = np.zeros_like(x)
    dt, alpha, n_pos = p["dt_start"], p["alpha_start"], 0
    step, status, resets = 0, None, 0
    mean_step = np.inf
    while True:
        fmax = max_force(-F)
        stop, status = _should_stop(fmax, force_tol, step, max_steps, clock)
        if stop:
            break
        # velocity Verlet (mass 1); a step that overflows is undone
        with np.errstate(over="ignore", invalid="ignore"):
            dx = dt * V + 0.5 * dt * dt * F
            xn = x + dx
            Fn = -model.gradient(xn)
            Vn = V + 0.5 * dt * (F + Fn)
            f_norm = float(np.sqrt(np.sum(Fn * Fn)))
            v_norm = float(np.sqrt(np.sum(Vn * Vn)))
            fv = float(np.sum(Fn * Vn))
        step += 1
        if not (np.all(np.isfinite(xn)) and np.isfinite(f_norm) and np.isfinite(v_norm) and np.isfinite(fv)):
            V[:] = 0.0
            dt *= p["f_dec"]
            alpha, n_pos = p["alpha_start"], 0
            resets += 1
            continue
        x, F, V = xn, Fn, Vn
        mean_step = float(np.mean(np.linalg.norm(dx, axis=1)))
        # FIRE mixing and adaptation
        if f_norm > 0:
            V = V + alpha * (F * (v_norm / f_norm) - V)
        if fv >= 0:
            n_pos += 1
        else:
            n_pos = 0
        if fv > 0 and n_pos > p["n_min"]:
            dt = min(dt * p["f_inc"], p["dt_max"])
            alpha *= p["f_alpha"]
        if fv < 0:
            dt *= p["f_dec"]
            alpha = p["alpha_start"]
            V[:] = 0.0
            resets += 1
        if record_every and step % record_every == 0:
            _record(hist, iteration=step, **clock.stamp(), energy=model.energy(x),
                    max_force=max_force(-F), dt=dt)
            if callback is not None:
                callback(step, x)
        if log is not None and step % log_every == 0:
            log(f"fire step {step}: max|F| {max_force(-F):.3e}, dt {dt:.3g}, resets {resets}")
    E = model.energy(x)
    fmax = max_force(-F)
    ok, msg = stop_message(status, step, max_steps, f"max|F| {fmax:.3e} <= force_tol {force_tol:g}",
                           f"max|F| {fmax:.3e} > force_tol {force_tol:g}", f" ({resets} restarts)")
    return _finish(x, -F, E, ok, msg, step, mean_step, clock, "fire", hist)


def relax_euler(model, x0, force_tol=1e-6, dt=None, safety=1.9, max_steps=10_000_000,
                check_every=1000, wall_limit=None, cpu_limit=None, record_every=1000, callback=None, log=None,
                log_every=100_000):
    """Explicit Euler ``x += dt F`` at the largest stable dt until ``max|F| <= force_tol``.

    ``dt`` defaults to ``safety / lambda_max(H(x0))``; the value used is in
    ``history['dt']`` and in the message.
    """
    clock = Clock(wall_limit, cpu_limit)
    x = np.array(x0, dtype=float)
    hist: dict = {}
    lam = None
    if dt is None:
        lam = lambda_max(model, x)
        dt = safety / lam
    dt0 = dt
    E = model.energy(x)
    if not np.isfinite(E):
        raise ValueError("euler: initial energy is not finite")
    saved = (x.copy(), E, 0)
    g = model.gradient(x)
    step, status, halvings = 0, None, 0
    mean_step = np.inf
    while True:
        fmax = max_force(g)
        stop, status = _should_stop(fmax, force_tol, step, max_steps, clock)
        if stop:
            break
        with np.errstate(over="ignore", invalid="ignore"):
            dx = -dt * g
            x = x + dx
            step += 1
            g = model.gradient(x)
            bad = not np.all(np.isfinite(g))
            if not bad:
                mean_step = float(np.mean(np.linalg.norm(dx, axis=1)))
            E_new = model.energy(x) if bad or step % check_every == 0 else None
        if E_new is not None:
            if bad or not np.isfinite(E_new) or E_new > saved[1] * (1 + 1e-12) + 1e-300:
                x, E, step = saved[0].copy(), saved[1], saved[2]
                g = model.gradient(x)
                dt *= 0.5
                halvings += 1
                if dt < 1e-12:
                    status = "dt underflow"
                    break
                continue
            saved = (x.copy(), E_new, step)
            E = E_new
        if record_every and step % record_every == 0:
            _record(hist, iteration=step, **clock.stamp(), energy=model.energy(x),
                    max_force=max_force(g), mean_step=mean_step, dt=dt)
            if callback is not None:
                callback(step, x)
        if log is not None and step % log_every == 0:
            log(f"euler step {step}: max|F| {max_force(g):.3e}, mean step {mean_step:.3e}, dt {dt:.4g}")
    E = model.energy(x)
    fmax = max_force(g)
    lam_s = f", lambda_max {lam:.4g}" if lam is not None else ""
    note = f" (dt {dt0:.4g}{lam_s}" + (f", halved {halvings}x after energy rose)" if halvings else ")")
    ok, msg = stop_message(status, step, max_steps, f"max|F| {fmax:.3e} <= force_tol {force_tol:g}",
                           f"max|F| {fmax:.3e} > force_tol {force_tol:g}", note)
    hist["dt_initial"] = [dt0]
    return _finish(x, g, E, ok, msg, step, mean_step, clock, "euler", hist)


def relax_baseline(model, x0, solver, **kw):
    """Dispatch to a baseline by name (:data:`BASELINES`)."""
    fn = {"lbfgs": relax_lbfgs, "fire": relax_fire, "euler": relax_euler}.get(solver)
    if fn is None:
        raise ValueError(f"unknown baseline {solver!r}; accepted: {', '.join(BASELINES)}")
    return fn(model, x0, **kw)
