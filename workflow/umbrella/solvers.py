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
    Linear algebra: each system is factorised by the sparse multifrontal
    Cholesky of :mod:`umbrella.cholesky` (its completion proves the matrix
    positive definite; an indefinite true Hessian is replaced by the
    PSD-projected spring blocks), or solved by PCG preconditioned with an
    earlier factorisation while that still converges (inexact Newton), or,
    in the first well-conditioned flow steps, by Jacobi PCG.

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


def stop_message(status, step, max_steps, met, unmet, note=""):
    """``(success, message)`` of an explicit iteration from how its loop ended.

    ``status`` is "ok" (criterion met), "wall" (wall-time limit), None (step
    cap) or a reason string; ``met``/``unmet`` describe the criterion.
    """
    if status == "ok":
        return True, f"{met} after {step} steps{note}"
    if status == "wall":
        return False, f"wall-time limit hit after {step} steps ({unmet}){note}"
    if status is None:
        return False, f"step cap {max_steps} hit ({unmet}){note}"
    return False, status + note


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
    ok, msg = stop_message(status, step, max_steps, f"mean step {mean_step:.3e} < tol {tol:g}",
                           f"mean step {mean_step:.3e} >= tol {tol:g}", notes)
    return RelaxResult(x=x, success=ok, message=msg, nit=step, energy=E, max_force=max_force(g),
                       mean_step=mean_step, wall_s=time.perf_counter() - t0, solver="overdamped",
                       history=hist)


def _free_index(n, pinned):
    if pinned is None or not np.any(pinned):
        return None
    return np.repeat(~np.asarray(pinned, bool), 3)


def _on_free_dofs(solve_free, free, n):
    """Lift a solver of free-DOF vectors to (n,3) arrays (pinned DOFs stay 0)."""

    def solve(rhs):
        r = np.asarray(rhs, float).ravel()
        out = solve_free(r if free is None else r[free])
        if out is None:
            return None
        if free is None:
            return out.reshape(n, 3)
        d = np.zeros(3 * n)
        d[free] = out
        return d.reshape(n, 3)

    return solve


def shifted_free(H, shift, free=None):
    """``H + shift I`` restricted to the free DOFs (``free``: boolean over 3n, or None), as CSR.

    The shift goes in place on a copy when every diagonal entry is stored
    (the Hessian patterns store them), else through a sparse sum.  Every
    linear solve of a step (Jacobi PCG, PCG with an earlier factor, a
    factorisation) works on this one matrix.
    """
    H = sp.csr_matrix(H)
    N = H.shape[0]
    slots = _diagonal_slots(H)
    if slots is not None:
        # new values on the same (shared, read-only) index arrays
        A = sp.csr_matrix((H.data.copy(), H.indices, H.indptr), shape=H.shape)
        A.data[slots] += shift
    else:
        A = (H + shift * sp.identity(N, format="csr")).tocsr()
    return A if free is None else A[free][:, free].tocsr()


_SLOTS: list = [None, None, None]  # key and index arrays of the last pattern seen, its diagonal slots


def _memory_key(*arrays):
    return tuple((a.__array_interface__["data"][0], a.shape, a.strides, a.dtype.str) for a in arrays)


def _diagonal_slots(H):
    """Positions of the diagonal entries in ``H.data`` (CSR), or None if one is not stored.

    Cached for the last pattern, keyed by the memory of its index arrays:
    the Hessian patterns share them between assemblies, and the cache holds
    them, so that memory cannot be reused for another pattern meanwhile.
    """
    key = _memory_key(H.indices, H.indptr)
    if _SLOTS[0] == key:
        return _SLOTS[2]
    N = H.shape[0]
    rows = np.repeat(np.arange(N, dtype=H.indices.dtype), np.diff(H.indptr))
    on_diag = np.flatnonzero(H.indices == rows)
    slots = on_diag if len(on_diag) == N and H.has_canonical_format else None
    _SLOTS[:] = [key, (H.indices, H.indptr), slots]
    return slots


def hessian_diagonal(H):
    """Diagonal of CSR ``H`` (through the cached diagonal slots when they exist)."""
    H = sp.csr_matrix(H)
    slots = _diagonal_slots(H)
    return H.data[slots] if slots is not None else H.diagonal()


def diagonal_scale(H):
    """Mean |diagonal| of ``H`` (1 if it is 0): the scale of the rigid-body shift floor."""
    return float(np.mean(np.abs(hessian_diagonal(H)))) or 1.0


def _finite_or_none(solve):
    """``solve`` returning None instead of a result with a NaN or inf."""

    def checked(r):
        out = solve(r)
        return out if np.all(np.isfinite(out)) else None

    return checked


def splu_symmetric(A):
    """SuperLU of ``A`` (CSC) in symmetric mode without pivoting, minimum-degree ordering on A + A^T.

    ``P A P^T = L U`` with ``U``'s diagonal the pivots of ``L D L^T``.
    Raises RuntimeError on an exactly singular pivot.
    """
    return spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))


LINEAR_SOLVERS = ("cholesky", "superlu")


class ShiftedFactoriser:
    """Factorises ``H + shift I`` on the free DOFs (:func:`shifted_free`) and says whether it is
    positive definite.

    ``method='cholesky'`` (default): the multifrontal sparse Cholesky of
    :mod:`umbrella.cholesky`; its symbolic analysis is done on the first
    call and kept for every later matrix with a pattern inside it (the
    Hessian's pattern is fixed by the springs and contact pairs), so each
    Newton step pays only the numeric factorisation.  A completed
    factorisation proves positive definiteness; a failed one stops at the
    first non-positive front.
    ``method='superlu'``: scipy's SuperLU in symmetric mode without pivoting
    (``P A P^T = L U``, ``U``'s diagonal the pivots of ``L D L^T``: all
    positive proves positive definiteness), the solver used before the
    Cholesky; kept for comparison in the benchmarks.
    Calling it on the shifted free-DOF matrix returns ``(solve,
    positive_definite)`` with ``solve(rhs (n,3)) -> (n,3)`` or ``None``.
    """

    def __init__(self, method="cholesky"):
        if method not in LINEAR_SOLVERS:
            raise ValueError(f"unknown linear_solver {method!r}; accepted: {', '.join(LINEAR_SOLVERS)}")
        self.method = method
        self.analysis = None
        self.n_analyses = 0
        self.last = None  # free-DOF preconditioner of the last positive definite factorisation (Cholesky: single precision)

    def __call__(self, A, free, n):
        if self.method == "superlu":
            solve, pd, raw = _superlu_shifted(A.tocsc(), free, n)
            if pd:
                self.last = raw
            return solve, pd
        from .cholesky import CholeskyAnalysis, node_graph

        try:
            if self.analysis is None:
                raise ValueError("no analysis yet")
            F = self.analysis.factor(A)
        except ValueError:  # first call, or a pattern outside the analysed one
            self.analysis = CholeskyAnalysis(node_graph(A))
            self.n_analyses += 1
            F = self.analysis.factor(A)
        if F is None:
            return None, False

        self.last = _finite_or_none(lambda r: F.solve(r, single=True))
        return _on_free_dofs(_finite_or_none(F.solve), free, n), True


def _superlu_shifted(A, free, n):
    try:
        lu = splu_symmetric(A)
    except RuntimeError:  # exactly singular pivot
        return None, False, None
    pd = bool(np.all(lu.U.diagonal() > 0)) and np.array_equal(lu.perm_r, lu.perm_c)
    raw = _finite_or_none(lu.solve)
    return _on_free_dofs(raw, free, n), pd, raw


def _gershgorin(H):
    """Upper bound on the largest eigenvalue of symmetric ``H`` (max abs row sum)."""
    return float(np.max(np.asarray(abs(H).sum(axis=1)).ravel())) if H.shape[0] else 0.0


def _pcg(A, b, precond, rtol=1e-7, maxiter=200, truncate=False, stats=None):
    """Preconditioned conjugate gradients for SPD ``A``; ``precond(r) ~ A^-1 r``.

    Returns None on negative curvature (A not positive definite along a
    search direction), a failed preconditioner, or when ``maxiter`` is
    reached, so the caller falls back to a fresh factorisation.  With
    ``truncate=True`` negative curvature or ``maxiter`` return the last
    iterate instead (Steihaug: every CG iterate from 0 is a descent direction
    for ``b = -g``); negative curvature at the first direction returns that
    direction, ``M^-1 b``.  ``stats`` (a dict) receives the
    iteration count ``it``, whether the tolerance was met (``met``) and
    whether negative curvature stopped it (``curvature``).
    """
    stats = {} if stats is None else stats
    stats.update(it=0, met=False, curvature=False)
    x = np.zeros_like(b)
    r = b.copy()
    z = precond(r)
    if z is None:
        return None
    p = z.copy()
    rz = float(r @ z)
    bnorm = float(np.linalg.norm(b)) or 1.0
    for k in range(maxiter):
        Ap = A @ p
        pAp = float(p @ Ap)
        if not pAp > 0 or not rz > 0:
            stats["curvature"] = True
            if truncate and not k and rz > 0:
                # negative curvature along the first direction: the
                # preconditioned steepest-descent direction M^-1 b
                # (truncated Newton, Nocedal & Wright Alg. 7.1)
                return p.copy()
            return x if truncate and k else None
        a = rz / pAp
        x += a * p
        r_old = r.copy()
        r -= a * Ap
        stats["it"] = k + 1
        if np.linalg.norm(r) <= rtol * bnorm:
            stats["met"] = True
            return x
        if k == maxiter - 1:
            break  # no next direction needed: skip its preconditioner solve
        z = precond(r)
        if z is None:
            return None
        rz_new = float(r @ z)
        # Polak-Ribiere beta ("flexible" PCG): equal to Fletcher-Reeves'
        # rz_new / rz for a fixed preconditioner, and robust when it varies
        # slightly from call to call -- as a single-precision one does
        beta = float((r - r_old) @ z) / rz
        p = z + beta * p
        rz = rz_new
    return x if truncate else None


def _cg_solver(A, free, n, precond=None, maxiter=200, **pcg_kw):
    """A ``solve`` like :class:`ShiftedFactoriser`'s, by PCG (:func:`_pcg`; ``pcg_kw`` passed on).

    ``A`` is the shifted free-DOF matrix (:func:`shifted_free`); ``precond``
    acts on free-DOF vectors (default Jacobi).  Used for the
    well-conditioned early flow steps, and with an earlier step's Cholesky
    factor as preconditioner for the next systems (``reuse_factor``).
    """
    if precond is None:
        dinv = 1.0 / A.diagonal()
        precond = lambda r: dinv * r  # noqa: E731

    return _on_free_dofs(lambda r: _pcg(A, r, precond, maxiter=maxiter, **pcg_kw), free, n)


def relax_newton(model, x0, force_tol=1e-6, max_iter=500, h0=1.0, grow=8.0, shrink=0.25,
                 h_max=1e12, rigid_shift=1e-9, max_rel_step=None, path_tol=None, cg_cond=1e3,
                 linear_solver="cholesky", reuse_factor=True, reuse_maxiter=8, log=None, callback=None):
    """Implicit gradient flow with growing step, ending as Newton's method.

    Solves ``(H + I/h) d = -g`` (sparse Cholesky) and accepts ``x + t d`` for the
    first ``t`` in 1, 1/2, ... that satisfies Armijo's condition with the
    energy difference computed by ``model.energy_change``.  An accepted full
    step multiplies ``h`` by ``grow``; a rejected direction (singular, not
    finite, not a descent direction, line search failed) divides it by
    ``1/shrink``.  ``rigid_shift`` (relative to the mean Hessian diagonal)
    bounds the shift from below so the rigid-body null space never makes the
    system singular.  ``max_rel_step`` bounds the relative change of any
    spring vector in one step (``|D d|_s / l_s``; off by default): a longer
    step is retried with a smaller h.  Measured: on meshes of >= 400 points
    per surface the unbounded iteration lands in the flow's minimum even
    under strong strain (lambda0 = 0.5); on a pathologically coarse mesh
    (120 points per surface, isotropic 0.9) the flow stops in a local
    minimum (E = 25) that only ``max_rel_step = 0.1`` reproduces -- the
    unbounded iteration finds the global one (E = 0).
    ``path_tol`` (length units; off by default) turns the iteration into an
    error-controlled backward-Euler integration of the gradient flow: a
    full step is accepted only if its local error estimate
    ``0.5 |(I + hH)^-1 (F_new - F_old) h|`` (max over points) is below
    ``path_tol``, and h adapts to it -- the strict way to follow the flow
    into its basin under extreme strains, at the price of more iterations.
    ``linear_solver``: 'cholesky' (sparse multifrontal Cholesky, default) or
    'superlu' (see :class:`ShiftedFactoriser`).
    Iterative solves stop at the relative residual (forcing term)
    ``min(0.1, sqrt(|g|/|g0|))``, an inexact Newton step whose accuracy
    rises as the force falls, but never tighter than ``0.5 force_tol / |g|``:
    the residual is the linearised next force, so that is all the last step
    needs.  The early, well-conditioned flow steps use Jacobi PCG to it
    (to 1e-7 with ``path_tol``).
    ``reuse_factor``: before factorising a new matrix, try PCG on it with
    the last factorisation as preconditioner (at most ``reuse_maxiter``
    iterations; a single-precision copy of the Cholesky factor, since the
    solves are bound by reading it; stays a descent direction when the
    matrix is indefinite (Steihaug truncation at negative
    curvature)).  A PCG solve that runs into the cap, or a step that is
    rejected or shortened by the line search, means the factor is stale:
    the next step refactorises.  Once the true Hessian has been found
    indefinite, later steps factorise the projected one directly until the
    force has fallen tenfold (then the true one is tried again, for Newton's
    quadratic convergence near the minimum).
    Stops with ``success=True`` when max|F| <= force_tol.
    """
    t0 = time.perf_counter()
    factorise = ShiftedFactoriser(linear_solver)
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
    n_cg = n_lu = 0
    sticky_projected = False
    gersh = None
    indefinite_at = np.inf  # max|F| when the true Hessian was last found indefinite
    n_reuse = 0
    stale = True  # no factorisation to reuse yet
    g0 = float(np.linalg.norm(g)) or 1.0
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
        # the true Hessian is not needed when this step goes straight to the
        # projected one (it was indefinite, no earlier factor to reuse, no
        # Jacobi PCG): assemble only the projected Hessian then
        can_cg = bool(cg_cond) and (gersh is None or 1.0 + 0.5 * h * gersh <= cg_cond)
        can_reuse = reuse_factor and not stale and factorise.last is not None
        go_projected = sticky_projected and (h < 1e4 or fmax > 0.1 * indefinite_at)
        only_projected = go_projected and not can_cg and not can_reuse
        H = model.hessian(x, projected=only_projected)
        shift = max(1.0 / h, rigid_shift * diagonal_scale(H))
        A = shifted_free(H, shift, free)
        accepted = False
        d = None
        # inexact-Newton forcing term: relative residual of an iterative
        # solve, tighter as the force falls, but no tighter than the linear
        # model needs to bring max|F| below force_tol (|F_new| ~ |residual|)
        gnorm = float(np.linalg.norm(g))
        rtol = max(min(0.1, float(np.sqrt(gnorm / g0))), min(0.1, 0.5 * force_tol / (gnorm or 1.0)))
        # Early flow steps (small h): H + I/h is well conditioned (Gershgorin
        # bound on cond <= cg_cond), so Jacobi-preconditioned CG solves it to
        # the forcing term in a few matrix products and no factorisation is
        # needed.  (The bound is recomputed only while it could still pass:
        # below half the last bound it cannot.)
        if can_cg and 1.0 + h * (gersh := _gershgorin(H)) <= cg_cond:
            st: dict = {}
            # (to 1e-7 when following the flow under error control: its
            # local error estimates need accurate solves)
            solve = _cg_solver(A, free, n, rtol=rtol if path_tol is None else 1e-7, stats=st)
            d = solve(-g)
            n_cg += d is not None
        reused = False
        how = f"Jacobi PCG, {st['it']} iterations" if d is not None else ""
        if d is None and can_reuse:
            st = {}
            solve = _cg_solver(A, free, n, precond=factorise.last, maxiter=reuse_maxiter, rtol=rtol,
                               truncate=True, stats=st)
            d = solve(-g)
            reused = d is not None
            n_reuse += reused
            # negative curvature still gives a usable (Steihaug) direction;
            # running into the cap means the factor no longer preconditions
            stale = not (st["met"] or st["curvature"])
            how = f"PCG with an earlier factor, {st['it']} iterations" + ("" if st["met"] else " (truncated)")
        if d is None and go_projected:
            # the true Hessian was indefinite last time and we are still in
            # the flow phase, or the force has not fallen tenfold since: go
            # straight to the projected blocks
            pd = False
        elif d is None:
            solve, pd = factorise(A, free, n)
            n_lu += 1
            sticky_projected = not pd
            if not pd:
                indefinite_at = fmax
            stale = False
            how = "factorised" if pd else "true Hessian indefinite"
        else:
            pd = True
        if not pd:
            # true Hessian + shift is indefinite: use the PSD-projected spring
            # blocks (always a descent direction), as in projected Newton
            P = A if only_projected else shifted_free(model.hessian(x, projected=True), shift, free)
            solve, pd = factorise(P, free, n)
            n_projected += 1
            n_lu += 1
            stale = False
            how = (how + ", " if how else "") + "projected Hessian factorised"
            d = solve(-g) if solve is not None else None
        elif d is None:
            d = solve(-g) if solve is not None else None
        if log is not None:
            log(f"  step {it + 1}: {how}")
        too_far, eta, err = False, 0.0, 0.0
        if d is not None and max_rel_step is not None and hasattr(model, "max_relative_step"):
            eta = model.max_relative_step(x, d)
            too_far = eta > max_rel_step
        if d is not None and not too_far:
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
        g_new = model.gradient(xt) if accepted else None
        if accepted and path_tol is not None and t == 1.0:
            # local error of the backward-Euler flow step, filtered through
            # (I + hH)^-1 (Shampine) so decayed stiff modes do not count
            corr = solve(g - g_new)
            err = 0.5 * max_force(corr) if corr is not None else np.inf
            if err > path_tol:
                accepted = False
                too_far = True
                eta = None
        if accepted:
            last_step = float(np.mean(np.linalg.norm(t * d, axis=1)))
            x = xt
            E = E + dE
            g = g_new
            if t == 1.0:
                if path_tol is not None:
                    h = min(h * min(grow, max(1.0, 0.9 * np.sqrt(path_tol / max(err, 1e-300)))), h_max)
                else:
                    h = min(h * grow, h_max)
            if callback is not None:
                callback(it, x)
        elif too_far:
            # the step would leave the flow's path (path_tol) or move some
            # spring by more than max_rel_step of its length: shorter step
            rejects += 1
            if eta is None:
                h *= max(0.2, 0.9 * np.sqrt(path_tol / err))
            else:
                h *= max(shrink, 0.5 * max_rel_step / eta)
        else:
            rejects += 1
            h *= shrink
        if reused and not (accepted and t == 1.0):
            stale = True
        if h < 1e-14:
            fmax = max_force(g)
            msg = (f"stalled: no acceptable step (round-off level) at "
                   f"max|F| {fmax:.3e} > force_tol {force_tol:g}")
            break
    msg += f"; {n_lu} factorisations, {n_cg} CG solves"
    if n_reuse:
        msg += f", {n_reuse} solves preconditioned by an earlier factorisation"
    if n_projected:
        msg += f"; {n_projected} projected-Hessian steps"
    if rejects:
        msg += f"; {rejects} rejected steps"
    E = model.energy(x)
    return RelaxResult(x=x, success=ok, message=msg, nit=it, energy=E, max_force=max_force(g),
                       mean_step=last_step, wall_s=time.perf_counter() - t0, solver="newton",
                       history=hist)


def relax(model, x0, solver="newton", **kw):
    """Dispatch to :func:`relax_newton` or :func:`relax_overdamped` by name."""
    if solver == "newton":
        keys = {"force_tol", "max_iter", "h0", "grow", "shrink", "max_rel_step", "path_tol", "cg_cond",
                "linear_solver", "reuse_factor", "reuse_maxiter", "log", "callback"}
        return relax_newton(model, x0, **{k: v for k, v in kw.items() if k in keys})
    if solver == "overdamped":
        keys = {"dt", "tol", "max_steps", "check_every", "log", "log_every", "record_every",
                "wall_limit", "callback"}
        return relax_overdamped(model, x0, **{k: v for k, v in kw.items() if k in keys})
    raise ValueError(f"unknown solver {solver!r}; accepted: {', '.join(SOLVERS)}")
