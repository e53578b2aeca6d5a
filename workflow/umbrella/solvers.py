"""Relaxation to mechanical equilibrium: the paper's flow and a fast solver.

Both solvers take a :class:`umbrella.energy.Model` (anything with
``energy``, ``gradient``, ``hessian``, ``energy_change``) and return a
:class:`RelaxResult`, modelled on ``scipy.optimize.OptimizeResult``.

``overdamped``
    The paper's scheme (TopoSPAM): explicit Euler on the gradient flow,
    ``x += dt * F``, stopped when the mean point displacement of a step drops
    below ``tol``.  Energy is checked every ``check_every`` steps; if it rose
    (dt above the stability limit ~2/lambda_max(H)) the state is rolled back
    and dt halved, and the result message says so.

``newton`` (default)
    Implicit (backward-Euler) gradient flow with a growing time step,
    which becomes Newton's method as the step grows:
    ``(H + I/h) d = -g``.  Small h follows the same gradient-flow path as
    ``overdamped`` (so it lands in the same basin when the energy is not
    convex); every accepted step grows h by ``grow``, so near the minimum the
    iteration is Newton with the true Hessian and converges quadratically.
    A step is accepted only if it lowers the energy (Armijo test on an
    energy difference computed without cancellation); otherwise h shrinks.
    The six rigid-body modes are handled by a floor on the shift, no pinning.
    Converged means ``max_i |F_i| <= force_tol``.

No NaN or inf leaves a solver: a non-finite trial step is rejected, a
non-finite state ends the run with ``success=False`` and the last finite
state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

SOLVERS = ("newton", "overdamped")


@dataclass
class RelaxResult:
    """Outcome of a relaxation (cf. ``scipy.optimize.OptimizeResult``).

    Attributes: ``x`` final positions (n,3); ``success``; ``message``;
    ``nit`` iterations (steps for overdamped); ``energy``; ``max_force``
    max_i |F_i|; ``mean_step`` mean point displacement of the last step;
    ``wall_s``; ``solver``; ``history`` dict of lists (iteration, time,
    energy, max_force, ...), sampled.
    """

    x: np.ndarray
    success: bool
    message: str
    nit: int
    energy: float
    max_force: float
    mean_step: float
    wall_s: float
    solver: str
    history: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return dict(solver=self.solver, converged=bool(self.success), message=self.message,
                    iterations=int(self.nit), energy=float(self.energy),
                    max_force=float(self.max_force), mean_step=float(self.mean_step),
                    wall_s=float(self.wall_s))


def max_force(g):
    """max_i |F_i| over points (F = -g)."""
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", g, g)))) if len(g) else 0.0


def _record(hist, **kw):
    for k, v in kw.items():
        hist.setdefault(k, []).append(v)


def relax_overdamped(model, x0, dt=0.01, tol=1e-6, max_steps=1_000_000, check_every=1000,
                     log=None, log_every=10_000, record_every=None, wall_limit=None,
                     callback=None):
    """The paper's overdamped explicit flow ``x += dt F`` until mean step < tol.

    Parameters
    ----------
    dt, tol : the paper's time step (0.01) and mean-displacement tolerance (1e-6).
    max_steps : step cap; hitting it gives ``success=False``.
    check_every : energy is compared every this many steps; a rise rolls back
        and halves dt (reported in ``message``).
    log : callable(str) for progress lines every ``log_every`` steps.
    record_every : store (step, time, energy, max_force, mean_step) this often;
        ``callback(step, x)`` is also called then (trajectory frames).
    wall_limit : optional seconds after which the run stops (``success=False``).
    """
    t0 = time.perf_counter()
    x = np.array(x0, dtype=float)
    hist: dict = {}
    E = model.energy(x)
    if not np.isfinite(E):
        raise ValueError("overdamped: initial energy is not finite")
    saved_x, saved_E, saved_step = x.copy(), E, 0
    dt_notes = []
    mean_step = np.inf
    step = 0
    status = None
    while step < max_steps:
        g = model.gradient(x)
        dx = -dt * g
        x = x + dx
        step += 1
        mean_step = float(np.mean(np.linalg.norm(dx, axis=1)))
        if record_every and step % record_every == 0:
            _record(hist, step=step, time=time.perf_counter() - t0, energy=model.energy(x),
                    max_force=max_force(g), mean_step=mean_step)
            if callback is not None:
                callback(step, x)
        if step % check_every == 0 or mean_step < tol or not np.isfinite(mean_step):
            E_new = model.energy(x)
            if not np.isfinite(E_new) or E_new > saved_E * (1 + 1e-12) + 1e-300:
                # unstable: roll back, halve dt
                x, E, step = saved_x.copy(), saved_E, saved_step
                dt *= 0.5
                dt_notes.append(dt)
                if dt < 1e-12:
                    status = "dt underflow after repeated energy rises"
                    break
                continue
            saved_x, saved_E, saved_step = x.copy(), E_new, step
            E = E_new
            if log is not None and step % log_every < check_every:
                log(f"overdamped step {step}: mean step {mean_step:.3e}, energy {E:.6e}, dt {dt:g}")
            if mean_step < tol:
                status = "ok"
                break
        if wall_limit is not None and time.perf_counter() - t0 > wall_limit:
            status = "wall"
            break
    g = model.gradient(x)
    E = model.energy(x)
    notes = f"; dt reduced to {dt_notes[-1]:g} after energy rose ({len(dt_notes)}x)" if dt_notes else ""
    if status == "ok":
        ok, msg = True, f"mean step {mean_step:.3e} < tol {tol:g} after {step} steps" + notes
    elif status == "wall":
        ok, msg = False, f"wall-time limit hit after {step} steps (mean step {mean_step:.3e} >= tol {tol:g})" + notes
    elif status is None:
        ok, msg = False, f"step cap {max_steps} hit (mean step {mean_step:.3e} >= tol {tol:g})" + notes
    else:
        ok, msg = False, status + notes
    return RelaxResult(x=x, success=ok, message=msg, nit=step, energy=E, max_force=max_force(g),
                       mean_step=mean_step, wall_s=time.perf_counter() - t0, solver="overdamped",
                       history=hist)


def _free_index(n, pinned):
    if pinned is None or not np.any(pinned):
        return None
    return np.repeat(~np.asarray(pinned, bool), 3)


def _solve_shifted(H, shift, rhs, free, n):
    """Solve ``(H + shift I) d = rhs`` on the free DOFs; report positive-definiteness.

    SuperLU in symmetric mode without pivoting computes ``P A P^T = L U`` with
    ``U``'s diagonal the pivots of ``L D L^T``, so all-positive pivots prove
    the shifted matrix positive definite (as a Cholesky factorisation would).
    Returns ``(d (n,3) or None, positive_definite)``.
    """
    A = (H + shift * sp.identity(H.shape[0], format="csr")).tocsc()
    if free is not None:
        A = A[free][:, free]
        rhs = rhs[free]
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
    except RuntimeError:  # exactly singular pivot
        return None, False
    pd = bool(np.all(lu.U.diagonal() > 0)) and np.array_equal(lu.perm_r, lu.perm_c)
    dfree = lu.solve(rhs)
    if not np.all(np.isfinite(dfree)):
        return None, pd
    if free is None:
        return dfree.reshape(n, 3), pd
    d = np.zeros(3 * n)
    d[free] = dfree
    return d.reshape(n, 3), pd


def relax_newton(model, x0, force_tol=1e-6, max_iter=500, h0=1.0, grow=4.0, shrink=0.25,
                 h_max=1e12, rigid_shift=1e-9, log=None, callback=None):
    """Implicit gradient flow with growing step, ending as Newton's method.

    Solves ``(H + I/h) d = -g`` (sparse LU) and accepts ``x + t d`` for the
    first ``t`` in 1, 1/2, ... that satisfies Armijo's condition with the
    energy difference computed by ``model.energy_change``.  An accepted full
    step multiplies ``h`` by ``grow``; a rejected direction (singular, not
    finite, not a descent direction, line search failed) divides it by
    ``1/shrink``.  ``rigid_shift`` (relative to the mean Hessian diagonal)
    bounds the shift from below so the rigid-body null space never makes the
    system singular.  Stops with ``success=True`` when max|F| <= force_tol.
    """
    t0 = time.perf_counter()
    x = np.array(x0, dtype=float)
    n = x.shape[0]
    free = _free_index(n, getattr(model, "pinned", None))
    hist: dict = {}
    E = model.energy(x)
    if not np.isfinite(E):
        raise ValueError("newton: initial energy is not finite")
    g = model.gradient(x)
    h = h0
    it = 0
    rejects = 0
    n_projected = 0
    last_step = 0.0
    msg, ok = None, False
    while True:
        fmax = max_force(g)
        _record(hist, iteration=it, time=time.perf_counter() - t0, energy=E, max_force=fmax, h=h)
        if log is not None:
            log(f"newton it {it}: energy {E:.10e}, max|F| {fmax:.3e}, h {h:.3g}")
        if fmax <= force_tol:
            ok, msg = True, f"max|F| {fmax:.3e} <= force_tol {force_tol:g} after {it} iterations"
            break
        if it >= max_iter:
            msg = f"iteration cap {max_iter} hit with max|F| {fmax:.3e} > force_tol {force_tol:g}"
            break
        H = model.hessian(x)
        diag_mean = float(np.mean(np.abs(H.diagonal()))) or 1.0
        shift = max(1.0 / h, rigid_shift * diag_mean)
        rhs = -g.ravel()
        accepted = False
        d, pd = _solve_shifted(H, shift, rhs, free, n)
        if not pd:
            # true Hessian + shift is indefinite: use the PSD-projected spring
            # blocks (always a descent direction), as in projected Newton
            d, pd = _solve_shifted(model.hessian(x, projected=True), shift, rhs, free, n)
            n_projected += 1
        if d is not None:
            slope = float(np.dot(g.ravel(), d.ravel()))
            if slope < 0:
                t = 1.0
                for _ in range(30):
                    xt = x + t * d
                    dE = model.energy_change(x, xt)
                    if np.isfinite(dE) and dE <= 1e-4 * t * slope:
                        accepted = True
                        break
                    t *= 0.5
        it += 1
        if accepted:
            last_step = float(np.mean(np.linalg.norm(t * d, axis=1)))
            x = xt
            E = E + dE
            g = model.gradient(x)
            if t == 1.0:
                h = min(h * grow, h_max)
            if callback is not None:
                callback(it, x)
        else:
            rejects += 1
            h *= shrink
            if h < 1e-14:
                fmax = max_force(g)
                msg = (f"stalled: no energy-decreasing step (round-off level) at "
                       f"max|F| {fmax:.3e} > force_tol {force_tol:g}")
                break
    E = model.energy(x)
    return RelaxResult(x=x, success=ok, message=msg, nit=it, energy=E, max_force=max_force(g),
                       mean_step=last_step, wall_s=time.perf_counter() - t0, solver="newton",
                       history=hist)


def relax(model, x0, solver="newton", **kw):
    """Dispatch to :func:`relax_newton` or :func:`relax_overdamped` by name."""
    if solver == "newton":
        keys = {"force_tol", "max_iter", "h0", "grow", "shrink", "log", "callback"}
        return relax_newton(model, x0, **{k: v for k, v in kw.items() if k in keys})
    if solver == "overdamped":
        keys = {"dt", "tol", "max_steps", "check_every", "log", "log_every", "record_every",
                "wall_limit", "callback"}
        return relax_overdamped(model, x0, **{k: v for k, v in kw.items() if k in keys})
    raise ValueError(f"unknown solver {solver!r}; accepted: {', '.join(SOLVERS)}")
