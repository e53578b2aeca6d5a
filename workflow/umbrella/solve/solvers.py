"""Relaxation to mechanical equilibrium: the paper's flow and a fast solver.

Both solvers take a :class:`umbrella.model.energy.Model` (anything with
``energy``, ``gradient``, ``hessian``, ``energy_change``; ``hessian`` returns
a matrix of its own on every call, which the Newton solver shifts in place)
and return a :class:`RelaxResult`, modelled on ``scipy.optimize.OptimizeResult``.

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
    Cholesky of :mod:`umbrella.solve.cholesky` (its completion proves the matrix
    positive definite; an indefinite true Hessian is replaced by the
    PSD-projected spring blocks), or solved by PCG preconditioned with an
    earlier factorisation while that still converges (inexact Newton), or,
    in the first well-conditioned flow steps, by Jacobi PCG.

Structure (docs/solver.md): :func:`relax_newton` is a loop over a
:class:`NewtonState` with three named steps -- :func:`_direction` (which
linear solve gives the step), :func:`_line_search` (Armijo backtracking)
and :func:`_update_step_size` (grow or shrink h) -- plus the optional
flow-error check :func:`_path_error`; the linear algebra lives in
:mod:`umbrella.solve.linalg`.

Both results record wall and CPU seconds (``wall_s``, ``cpu_s``, also per
history entry); ``wall_limit`` / ``cpu_limit`` stop a run on either clock.
Phases can be timed through the ``timer`` argument of :func:`relax_newton`
(see :mod:`umbrella.solve.linalg`).

No NaN or inf leaves a solver: a non-finite trial step is rejected, a
non-finite state ends the run with ``success=False`` and the last finite
state.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field

import numpy as np

from umbrella.solve.compiled import heap_kept
from umbrella.solve.linalg import (
    NO_TIMER, ShiftedFactoriser, cg_solver, diagonal_scale, free_index, gershgorin, point_dofs, shifted_free, spd_splu,
    wall_corrected, without_couplings,
)
from umbrella.solve.options import NEWTON, OVERDAMPED, settings, takes

SOLVERS = ("newton", "overdamped")


@dataclass
class RelaxResult:
    """Outcome of a relaxation (cf. ``scipy.optimize.OptimizeResult``).

    Attributes: ``x`` final positions (n,3); ``success``; ``message``;
    ``nit`` iterations (explicit steps for overdamped); ``energy``;
    ``max_force`` max_i |F_i|; ``mean_step`` mean point displacement of the
    last step; ``wall_s`` wall and ``cpu_s`` process CPU seconds of the
    run; ``solver``; ``history`` dict of lists (iteration, wall_s, cpu_s,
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
    cpu_s: float = float("nan")


class Clock:
    """Wall and CPU seconds since construction, and the run's time limits on each."""

    def __init__(self, wall_limit=None, cpu_limit=None):
        self.wall_limit, self.cpu_limit = wall_limit, cpu_limit
        self.w0, self.c0 = time.perf_counter(), time.process_time()

    def wall(self):
        return time.perf_counter() - self.w0

    def cpu(self):
        return time.process_time() - self.c0

    def stamp(self):
        """History entries of the elapsed times."""
        return dict(wall_s=self.wall(), cpu_s=self.cpu())

    def over(self):
        """"wall" or "cpu" when that limit is passed, else None."""
        if self.wall_limit is not None and self.wall() > self.wall_limit:
            return "wall"
        if self.cpu_limit is not None and self.cpu() > self.cpu_limit:
            return "cpu"
        return None

    def result(self, **kw):
        """A :class:`RelaxResult` with this clock's elapsed times."""
        return RelaxResult(wall_s=self.wall(), cpu_s=self.cpu(), **kw)


def max_force(g):
    """max_i |F_i| over points (F = -g)."""
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", g, g)))) if len(g) else 0.0


def stop_message(status, step, max_steps, met, unmet, note=""):
    """``(success, message)`` of an explicit iteration from how its loop ended.

    ``status`` is "ok" (criterion met), "wall"/"cpu" (time limit, see
    :meth:`Clock.over`), None (step cap) or a reason string;
    ``met``/``unmet`` describe the criterion.
    """
    if status == "ok":
        return True, f"{met} after {step} steps{note}"
    if status in ("wall", "cpu"):
        what = "wall-time" if status == "wall" else "CPU-time"
        return False, f"{what} limit hit after {step} steps ({unmet}){note}"
    if status is None:
        return False, f"step cap {max_steps} hit ({unmet}){note}"
    return False, status + note


def _record(hist, **kw):
    for k, v in kw.items():
        hist.setdefault(k, []).append(v)


@takes(OVERDAMPED)
def relax_overdamped(model, x0, *, log=None, callback=None, **options):
    """The paper's overdamped explicit flow ``x += dt F`` until mean step < tol.

    Parameters
    ----------
    dt, tol : the paper's time step (0.01) and mean-displacement tolerance (1e-6).
    max_steps : step cap; hitting it gives ``success=False``.
    check_every : energy is compared every this many steps; a rise rolls back
        and halves dt (reported in ``message``).  A model whose ``step_limit``
        is not None (barrier contact) shortens each step to its collision-free
        fraction.
    log : callable(str) for progress lines every ``log_every`` steps.
    record_every : store (iteration, wall_s, cpu_s, energy, max_force,
        mean_step) this often; ``callback(step, x)`` is also called then
        (trajectory frames).
    wall_limit, cpu_limit : optional seconds of wall / CPU time after which
        the run stops (``success=False``).
    The options and their defaults: :data:`umbrella.solve.options.OVERDAMPED`.
    """
    o = settings(OVERDAMPED, options, "overdamped")
    dt, tol, max_steps, check_every = o["dt"], o["tol"], o["max_steps"], o["check_every"]
    log_every, record_every = o["log_every"], o["record_every"]
    clock = Clock(o["wall_limit"], o["cpu_limit"])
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
    limit = getattr(model, "step_limit", None)  # None unless a term caps steps (contact CCD)
    while step < max_steps:
        g = model.gradient(x)
        dx = -dt * g
        if limit is not None:
            dx = min(1.0, limit(x, dx)) * dx   # stop short of a collision
        x = x + dx
        step += 1
        mean_step = float(np.mean(np.linalg.norm(dx, axis=1)))
        if record_every and step % record_every == 0:
            _record(hist, iteration=step, **clock.stamp(), energy=model.energy(x),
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
        status = clock.over()
        if status is not None:
            break
    g = model.gradient(x)
    E = model.energy(x)
    notes = f"; dt reduced to {dt_notes[-1]:g} after energy rose ({len(dt_notes)}x)" if dt_notes else ""
    ok, msg = stop_message(status, step, max_steps, f"mean step {mean_step:.3e} < tol {tol:g}",
                           f"mean step {mean_step:.3e} >= tol {tol:g}", notes)
    return clock.result(x=x, success=ok, message=msg, nit=step, energy=E, max_force=max_force(g),
                        mean_step=mean_step, solver="overdamped", history=hist)


# ----------------------------------------------------------------------------- newton

@dataclass(frozen=True)
class NewtonSettings:
    """The options of :func:`relax_newton` as the iteration reads them (their defaults:
    :data:`umbrella.solve.options.NEWTON`), ``path_tol`` in length units."""

    force_tol: float
    max_iter: int
    h0: float
    grow: float
    shrink: float
    h_max: float
    rigid_shift: float
    max_rel_step: float | None
    path_tol: float | None
    cg_cond: float
    reuse_factor: bool
    reuse_maxiter: int
    contact_secant: bool
    exact_contact_below: float
    wall_steps: int
    wall_preconditioner: bool
    factor_without_pairs: bool


@dataclass
class NewtonState:
    """Where the iteration is: the iterate, its energy and gradient, the step h, and what the
    linear algebra learnt so far (whether the last factor is stale, whether the true Hessian was
    indefinite), with the counts the result message reports."""

    x: np.ndarray
    E: float
    g: np.ndarray
    h: float
    g0: float  # |g| at the start: scale of the inexact-Newton forcing term
    it: int = 0
    last_step: float = 0.0  # mean point displacement of the last accepted step
    gersh: float | None = None  # last Gershgorin bound on lambda_max(H)
    stale: bool = True  # no factorisation to reuse (yet, or it stopped preconditioning)
    sticky_projected: bool = False  # the true Hessian was found indefinite
    indefinite_at: float = np.inf  # max|F| when the true Hessian was last found indefinite
    curvature: str | None = None  # a barrier contact's pair curvature this step (None: its default)
    capped: bool = False  # the last step was capped by the CCD
    n_lu: int = 0
    n_cg: int = 0
    n_reuse: int = 0
    n_projected: int = 0
    n_wall: int = 0
    split_ok: bool = True  # _factor_without_pairs may be tried (it has not failed)
    n_split: int = 0  # directions from a factor without the pairs across the cut
    rejects: int = 0


def _median_spring_length(model, x):
    """Median length at ``x`` of the springs of the model's first term that has lengths."""
    term = next(t for t in model.terms if hasattr(t, "lengths"))
    return float(np.median(term.lengths(x)))


def _forcing_term(s, o):
    """Relative residual an iterative solve must reach (inexact Newton).

    ``min(0.1, sqrt(|g|/|g0|))``, tighter as the force falls, but no tighter
    than the linear model needs to bring max|F| below force_tol
    (|F_new| ~ |residual|).
    """
    gnorm = float(np.linalg.norm(s.g))
    return max(min(0.1, float(np.sqrt(gnorm / s.g0))), min(0.1, 0.5 * o.force_tol / (gnorm or 1.0)))


def _hessian(model, x, projected, curvature):
    """``model.hessian(x, projected)``, with a barrier contact's pair ``curvature`` when one is
    asked for ('exact' only for the true Hessian: the projected one keeps the clamped blocks)."""
    if curvature == "exact" and projected:
        curvature = None
    if curvature is None:
        return model.hessian(x, projected=projected)
    return model.hessian(x, projected=projected, curvature=curvature)


def _direction(model, s, o, fmax, factorise, free, timer, wall_dofs=None, wall_faces=None):
    """Step 1: the direction ``d`` solving ``(H + I/h) d = -g`` on the free DOFs.

    Returns ``(d, solve, how, reused)``: ``d`` (n,3) or None (no usable
    direction), the ``solve`` that produced it (the flow-error check reuses
    it), a note for the log, and whether PCG with an earlier factor gave it.
    Tried in order: Jacobi PCG while ``H + I/h`` is well conditioned; PCG
    preconditioned by the last factorisation; a factorisation of the true
    Hessian; of the PSD-projected one if that is indefinite (or straight
    away while the true one is known to be).  ``wall_dofs`` (free-DOF
    indices of a barrier contact's wall, or None): the earlier factor is
    corrected by an exact solve of the wall's block (:func:`umbrella.solve.linalg.wall_corrected`);
    with ``wall_faces`` (each of those DOFs' face) too, a new factorisation is first tried without
    the pairs across the cut (:func:`_factor_without_pairs`), of the projected Hessian too when
    the true one is (or is taken to be) indefinite.
    """
    n = len(s.x)
    # the true Hessian is not needed when this step goes straight to the
    # projected one (it was indefinite, no earlier factor to reuse, no
    # Jacobi PCG): assemble only the projected Hessian then
    can_cg = bool(o.cg_cond) and (s.gersh is None or 1.0 + 0.5 * s.h * s.gersh <= o.cg_cond)
    can_reuse = o.reuse_factor and not s.stale and factorise.last is not None
    go_projected = s.sticky_projected and (s.h < 1e4 or fmax > 0.1 * s.indefinite_at)
    only_projected = go_projected and not can_cg and not can_reuse
    with timer.phase("assembly"):
        H = _hessian(model, s.x, only_projected, s.curvature)
    shift = max(1.0 / s.h, o.rigid_shift * diagonal_scale(H))
    # Early flow steps (small h): H + I/h is well conditioned (Gershgorin
    # bound on cond <= cg_cond), so Jacobi-preconditioned CG solves it to
    # the forcing term in a few matrix products and no factorisation is
    # needed.  (The bound is recomputed only while it could still pass:
    # below half the last bound it cannot.)
    if can_cg:
        s.gersh = gershgorin(H)
    A = shifted_free(H, shift, free, overwrite=True)  # H is this step's own: shifted in place
    rtol = _forcing_term(s, o)
    d = solve = None
    how = ""
    if can_cg and 1.0 + s.h * s.gersh <= o.cg_cond:
        st: dict = {}
        # (to 1e-7 when following the flow under error control: its
        # local error estimates need accurate solves)
        solve = cg_solver(A, free, n, rtol=rtol if o.path_tol is None else 1e-7, stats=st, timer=timer)
        d = solve(-s.g)
        s.n_cg += d is not None
        if d is not None:
            how = f"Jacobi PCG, {st['it']} iterations"
    reused = False
    if d is None and can_reuse:
        st = {}
        precond = factorise.last
        if wall_dofs is not None and model.wall_active(s.x):
            with timer.phase("wall"):
                precond = wall_corrected(A, precond, wall_dofs)
        solve = cg_solver(A, free, n, precond=precond, maxiter=o.reuse_maxiter, rtol=rtol,
                          truncate=True, stats=st, timer=timer)
        d = solve(-s.g)
        reused = d is not None
        s.n_reuse += reused
        # negative curvature still gives a usable (Steihaug) direction;
        # running into the cap, or a preconditioner that stopped being
        # positive definite, means the factor no longer preconditions
        s.stale = not (st["met"] or (st["curvature"] and not st["precond"]))
        how = f"PCG with an earlier factor, {st['it']} iterations" + ("" if st["met"] else " (truncated)")
    if d is not None:
        return d, solve, how, reused
    # a barrier contact in reach: first a factor without the pairs across the cut (the true
    # Hessian's, or the projected one's when that is all this step assembled)
    split = wall_faces is not None and s.split_ok and model.wall_active(s.x)
    split_indefinite = False
    if split and (only_projected or not go_projected):
        d, solve, note = _factor_without_pairs(A, s, o, factorise, free, n, wall_dofs, wall_faces, rtol, timer)
        if d is not None:
            s.n_projected += only_projected
            return d, solve, (how + ", " if how else "") + ("projected, " if only_projected else "") + note, reused
        split_indefinite = note == "indefinite"
        if split_indefinite and not only_projected and s.curvature != "exact":
            # S + B0 indefinite, B0 (each face's own pair blocks, clamped or secant) positive
            # semi-definite: the springs' part S is indefinite, and S + B is taken to be too,
            # unproven (factorising it to find out cost a factorisation and a re-analysis
            # at every such step); the projected step below is a descent direction either way
            go_projected, s.sticky_projected, s.indefinite_at = True, True, fmax
            how = "true Hessian indefinite (without the pairs)"
    if not go_projected:
        solve, pd = factorise(A, free, n)
        if split_indefinite and pd:
            s.split_ok = False   # the factor without the pairs is indefinite, the true one is not
        s.n_lu += 1
        s.sticky_projected = not pd
        if not pd:
            s.indefinite_at = fmax
        s.stale = False
        how = "factorised" if pd else "true Hessian indefinite"
        if pd:
            return (solve(-s.g) if solve is not None else None), solve, how, reused
    # the true Hessian + shift is indefinite (now, or last time and we are
    # still in the flow phase or the force has not fallen tenfold since):
    # the PSD-projected spring blocks (always a descent direction), as in
    # projected Newton
    if only_projected:
        P = A
    else:
        H = A = None  # the true Hessian is done with: its memory goes to the projected one
        with timer.phase("assembly"):
            Hp = _hessian(model, s.x, True, s.curvature)
        P = shifted_free(Hp, shift, free, overwrite=True)
        if split and s.split_ok:
            d, solve, note = _factor_without_pairs(P, s, o, factorise, free, n, wall_dofs, wall_faces, rtol, timer)
            if d is not None:
                s.n_projected += 1
                return d, solve, (how + ", " if how else "") + "projected, " + note, reused
    solve, _ = factorise(P, free, n)
    s.n_projected += 1
    s.n_lu += 1
    s.stale = False
    how = (how + ", " if how else "") + "projected Hessian factorised"
    return (solve(-s.g) if solve is not None else None), solve, how, reused


WITHOUT_PAIRS_MAXITER = 20  # PCG cap of _factor_without_pairs (fresh factors: 1-7 iterations, seen up to 12)


def _factor_without_pairs(A, s, o, factorise, free, n, wall_dofs, wall_faces, rtol, timer):
    """Step 1 with a barrier contact in reach: factorise ``A`` without its entries across the cut
    (:func:`umbrella.solve.linalg.without_couplings`: the springs' pattern, so no new symbolic
    analysis, and no fill from the pairs) and solve ``A`` itself by PCG preconditioned by that
    factor with the wall's block solved exactly (:func:`umbrella.solve.linalg.wall_corrected`,
    where the pairs are).  Returns ``(d, solve, how)``; ``(None, None, 'indefinite')`` when the
    factor is not positive definite, ``(None, None, None)`` when PCG does not converge in
    :data:`WITHOUT_PAIRS_MAXITER` (the caller then factorises ``A``).  Later steps reuse the
    factor as they reuse any other.  Once PCG fails or needs more than ``reuse_maxiter``
    iterations (the pairs' coupling has outgrown what the wall's block corrects: seen at the 15
    deg cut, 8,000 points, 12 iterations and then a failure), or the factor is indefinite where
    ``A`` is not (the exact pair curvature's own blocks can be: seen at 300 points), the rest of
    the solve factorises ``A`` itself.  An indefinite factor where ``A`` is indefinite too (a
    compressed spring, far from the wall) says nothing against it."""
    _, pd = factorise(without_couplings(A, wall_dofs, wall_faces), free, n)
    s.n_lu += 1
    s.stale = False
    if not pd:  # the caller's factorisation of A tells why (_direction)
        return None, None, "indefinite"
    with timer.phase("wall"):
        precond = wall_corrected(A, factorise.last, wall_dofs)
    st: dict = {}
    solve = cg_solver(A, free, n, precond=precond, maxiter=WITHOUT_PAIRS_MAXITER, rtol=rtol,
                      truncate=True, stats=st, timer=timer)
    d = solve(-s.g)
    s.split_ok = st["it"] <= o.reuse_maxiter
    if d is None or not (st["met"] or (st["curvature"] and not st["precond"])):
        s.split_ok = False
        return None, None, None
    s.n_split += 1
    return d, solve, f"factorised without the pairs across the cut, PCG {st['it']} iterations"


def _line_search(model, s, d, timer, t_max=1.0):
    """Step 2: ``(t, x + t d, dE)`` for the first ``t`` in 1, 1/2, ... (30 tries) meeting
    Armijo's condition ``dE <= 1e-4 t g.d``, or None (not a descent direction, or no ``t``
    passed).  ``dE`` comes from ``model.energy_change`` (no cancellation).  ``t_max`` < 1
    (a contact's collision-free fraction of the step) starts the tries there instead."""
    slope = float(np.dot(s.g.ravel(), d.ravel()))
    if not slope < 0:
        return None
    t = t_max
    for _ in range(30):
        xt = s.x + t * d
        with timer.phase("line_search"):
            dE = model.energy_change(s.x, xt)
        if np.isfinite(dE) and dE <= 1e-4 * t * slope:
            return t, xt, dE
        t *= 0.5
    return None


def _path_error(solve, g, g_new):
    """Local error of a full backward-Euler flow step, ``0.5 max_i |(I + hH)^-1 (g - g_new)|_i``:
    filtered through the step's own solve (Shampine) so decayed stiff modes do not count."""
    corr = solve(g - g_new)
    return 0.5 * max_force(corr) if corr is not None else np.inf


def _update_step_size(s, o, accepted, full, eta, err):
    """Step 3: the next h after a step that was ``accepted`` (``full``: with t = 1), or
    rejected -- too long (``eta``: its relative spring change, None when the flow error
    ``err`` was too large) or without an acceptable point (``eta`` = 0)."""
    if accepted:
        if full:
            if o.path_tol is not None:
                s.h = min(s.h * min(o.grow, max(1.0, 0.9 * np.sqrt(o.path_tol / max(err, 1e-300)))), o.h_max)
            else:
                s.h = min(s.h * o.grow, o.h_max)
        return
    s.rejects += 1
    if eta is None:
        # the step would leave the flow's path (path_tol)
        s.h *= max(0.2, 0.9 * np.sqrt(o.path_tol / err))
    elif eta:
        # it would move some spring by more than max_rel_step of its length
        s.h *= max(o.shrink, 0.5 * o.max_rel_step / eta)
    else:
        s.h *= o.shrink


def _free_dofs_of(points, free):
    """Indices among the free DOFs (``free``: boolean over 3n, or None) of ``points``' DOFs
    (None when there are none)."""
    dof = point_dofs(points)
    if free is not None:
        dof = (np.cumsum(free) - 1)[dof[free[dof]]]
    return dof if len(dof) else None


WALL_FORCE_RATIO = 3.0  # _wall_steps run while the largest force on a wall point exceeds this x the rest's


def _wall_steps(model, s, o, wall, limit, free, timer, callback):
    """Step 4 (a barrier contact only): Newton steps of the wall's points alone, after an accepted step.

    A pair the CCD stopped at its floor (~1e-4 spring lengths) sits ~30x closer than its
    equilibrium gap, and every whole Newton step from inside a log barrier only doubles such
    a gap (``d <- 2d - d^2/d*``): ~5 whole steps went into backing pairs out.  Here the wall's
    points (``wall``) take up to ``o.wall_steps`` Newton steps of their own subproblem -- the
    total energy with every other point held -- while the largest force on a wall point
    exceeds :data:`WALL_FORCE_RATIO` x the largest elsewhere (the wall is then what keeps
    the force up).  A nonlinear elimination of the barrier's stiff unknowns (Lanzkron, Rose &
    Wilkes; Cai & Keyes): each step solves the wall block of the projected Hessian (a few
    hundred points: a small sparse factorisation), starts its line search at the CCD's
    collision-free fraction and is accepted by the same Armijo test on the whole energy, so
    energy decrease and the no-crossing guarantee hold for every state; ``callback`` gets
    each.  Returns the number of steps taken."""
    if wall is None or not len(wall) or not model.wall_active(s.x):
        return 0
    rest = np.ones(len(s.x), bool)
    rest[wall] = False
    dof = point_dofs(wall)
    keep = slice(None) if free is None else free[dof]   # the wall's free DOFs, in its block
    dof = dof[keep]
    taken = 0
    for _ in range(o.wall_steps):
        f = np.linalg.norm(s.g, axis=1)
        fw = float(f[wall].max())
        if (fw <= o.force_tol or fw <= WALL_FORCE_RATIO * float(f[rest].max(initial=0.0))
                or (taken and not model.wall_active(s.x))):
            break
        with timer.phase("wall"):
            B = model.hessian_on(s.x, wall, projected=True)[keep][:, keep]
            lu = spd_splu(shifted_free(B, o.rigid_shift * (float(np.abs(B.diagonal()).mean()) or 1.0)).tocsc())
            if lu is None:
                break
            d = np.zeros(s.x.size)
            d[dof] = lu.solve(-s.g.ravel()[dof])
            d = d.reshape(s.x.shape)
        if not np.all(np.isfinite(d)):
            break
        with timer.phase("line_search"):
            t_max = min(1.0, limit(s.x, d))
        trial = _line_search(model, s, d, timer, t_max) if t_max > 0 else None
        if trial is None:
            break
        _t, xt, dE = trial
        with timer.phase("gradient"):
            g = model.gradient(xt)
        s.x, s.E, s.g = xt, s.E + dE, g
        taken += 1
        if callback is not None:
            callback(s.it, s.x)
    s.n_wall += taken
    return taken


def _newton_message(s, msg):
    msg += f"; {s.n_lu} factorisations, {s.n_cg} CG solves"
    if s.n_reuse:
        msg += f", {s.n_reuse} solves preconditioned by an earlier factorisation"
    if s.n_split:
        msg += f", {s.n_split} by a factorisation without the pairs across the cut"
    if s.n_projected:
        msg += f"; {s.n_projected} projected-Hessian steps"
    if s.n_wall:
        msg += f"; {s.n_wall} wall steps"
    if s.rejects:
        msg += f"; {s.rejects} rejected steps"
    return msg


def _reserved_graph(model, free):
    """The point graph a re-analysis reserves (:class:`umbrella.solve.linalg.ShiftedFactoriser`):
    every pair of points a term's Hessian may couple later (a barrier contact's
    ``pair_graph``), on the free points; None when no term has one."""
    graphs = [t.pair_graph for t in getattr(model, "terms", ()) if hasattr(t, "pair_graph")]
    if not graphs:
        return None

    def reserve():
        G = graphs[0]()
        for g in graphs[1:]:
            G = G + g()
        if free is not None:
            pts = free[::3]
            G = G[pts][:, pts]
        return G.tocsr()

    return reserve


@takes(NEWTON)
def relax_newton(model, x0, *, log=None, callback=None, timer=NO_TIMER, cache=None, **options):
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
    ``path_rtol`` (the config's ``relax.path_rtol``: a fraction of the
    median spring length at ``x0``; off by default) turns the iteration into
    an error-controlled backward-Euler integration of the gradient flow: a
    full step is accepted only if its local error estimate
    ``0.5 |(I + hH)^-1 (F_new - F_old) h|`` (max over points) is below
    ``path_tol = path_rtol x median spring length``, and h adapts to it --
    the strict way to follow the flow into its basin under extreme strains,
    at the price of more iterations.
    ``linear_solver``: 'cholesky' (sparse multifrontal Cholesky, default) or
    'superlu' (see :class:`umbrella.solve.linalg.ShiftedFactoriser`).
    Iterative solves stop at the relative residual (forcing term)
    ``min(0.1, sqrt(|g|/|g0|))``, an inexact Newton step whose accuracy
    rises as the force falls, but never tighter than ``0.5 force_tol / |g|``:
    the residual is the linearised next force, so that is all the last step
    needs.  The early, well-conditioned flow steps use Jacobi PCG to it
    (to 1e-7 with ``path_rtol``).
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
    ``log(str)`` gets a line per iteration, ``callback(it, x)`` every
    accepted state, ``timer`` the phases (:mod:`umbrella.solve.linalg`); ``cache`` keeps the
    Cholesky analyses across runs (:class:`umbrella.solve.structure_cache.StructureCache`).
    A model whose ``step_limit`` is not None (a barrier contact,
    :mod:`umbrella.model.contact`) caps every step: the line search starts at
    the collision-free fraction ``min(1, step_limit(x, d))`` of the step
    (a step accepted at that fraction counts as a full one: h grows; shrinking
    h after a capped step cost iterations, docs/benchmarks.md); without it the
    iteration runs exactly the operations it runs without contact.  Its
    ``wall_points`` then get Newton steps of their own after an accepted step
    (:func:`_wall_steps`, ``wall_steps``), and PCG with an earlier factor an exact
    solve of their block (``wall_preconditioner``), both only while a pair is
    within reach (``model.wall_active``): faces that never meet relax exactly as
    without contact.
    Stops with ``success=True`` when max|F| <= force_tol.
    The options and their defaults: :data:`umbrella.solve.options.NEWTON`.
    """
    opt = settings(NEWTON, options, "newton")
    path_rtol, linear_solver = opt["path_rtol"], opt["linear_solver"]
    clock = Clock()
    if path_rtol is not None and not path_rtol > 0:
        raise ValueError(f"newton: path_rtol must be > 0 or None, got {path_rtol!r}")
    x = np.array(x0, dtype=float)
    path_tol = None if path_rtol is None else float(path_rtol) * _median_spring_length(model, x)
    o = NewtonSettings(**{f: opt[f] for f in NewtonSettings.__dataclass_fields__ if f != "path_tol"},
                       path_tol=path_tol)
    # large problems: freed memory stays in the process (compiled.heap_kept)
    with heap_kept(x.size):
        free = free_index(len(x), getattr(model, "pinned", None))
        factorise = ShiftedFactoriser(linear_solver, timer, reserve=_reserved_graph(model, free), cache=cache)
        with timer.phase("energy"):
            E = model.energy(x)
        if not np.isfinite(E):
            raise ValueError("newton: initial energy is not finite")
        with timer.phase("gradient"):
            g = model.gradient(x)
        s = NewtonState(x=x, E=E, g=g, h=o.h0, g0=float(np.linalg.norm(g)) or 1.0)
        limit = getattr(model, "step_limit", None)  # None unless a term caps steps (contact CCD)
        wall = getattr(model, "wall_points", None) if limit is not None else None
        wall_dofs = _free_dofs_of(wall, free) if wall is not None and o.wall_preconditioner else None
        wall_faces = None
        if wall_dofs is not None and o.factor_without_pairs:
            faces = np.repeat(model.wall_faces, 3)
            wall_faces = faces if free is None else faces[free[point_dofs(wall)]]
        if not o.wall_steps:
            wall = None
        hist: dict = {}
        while True:
            fmax = max_force(s.g)
            _record(hist, iteration=s.it, **clock.stamp(), energy=s.E, max_force=fmax, h=s.h)
            if log is not None:
                log(f"newton it {s.it}: energy {s.E:.10e}, max|F| {fmax:.3e}, h {s.h:.3g}")
            if fmax <= o.force_tol:
                ok, msg = True, f"max|F| {fmax:.3e} <= force_tol {o.force_tol:g} after {s.it} iterations"
                break
            if s.it >= o.max_iter:
                ok, msg = False, f"iteration cap {o.max_iter} hit with max|F| {fmax:.3e} > force_tol {o.force_tol:g}"
                break
            # a barrier contact's pair curvature: exact near the end (Newton's quadratic
            # convergence), the secant after a step the CCD capped, else its default
            s.curvature = None
            if limit is not None:
                if fmax <= o.exact_contact_below:
                    s.curvature = "exact"
                elif s.capped and o.contact_secant:
                    s.curvature = "secant"
            d, solve, how, reused = _direction(model, s, o, fmax, factorise, free, timer, wall_dofs, wall_faces)
            eta, err = 0.0, 0.0
            if d is not None and o.max_rel_step is not None and hasattr(model, "max_relative_step"):
                eta = model.max_relative_step(s.x, d)
                if not eta > o.max_rel_step:
                    eta = 0.0  # short enough
            t_max = 1.0
            if limit is not None and d is not None and not eta:
                with timer.phase("line_search"):
                    t_max = min(1.0, limit(s.x, d))   # continuous collision detection
            trial = _line_search(model, s, d, timer, t_max) if d is not None and not eta and t_max > 0 else None
            s.capped = t_max < 1.0
            if log is not None:
                log(f"  step {s.it + 1}: {how}" + (f"; collision-free fraction {t_max:.3g}" if s.capped else "")
                    + (f"; line search t {trial[0]:.3g}" if trial is not None and trial[0] < t_max else "")
                    + (f"; {s.curvature} contact curvature" if s.curvature else ""))
            s.it += 1
            full = trial is not None and trial[0] == t_max   # the first try (t_max < 1: capped by CCD)
            if trial is not None:
                t, xt, dE = trial
                with timer.phase("gradient"):
                    g_new = model.gradient(xt)
                if path_tol is not None and full:
                    err = _path_error(solve, s.g, g_new)
                    if err > path_tol:
                        trial, full, eta = None, False, None
            if trial is not None:
                s.last_step = float(np.mean(np.linalg.norm(t * d, axis=1)))
                s.x, s.E, s.g = xt, s.E + dE, g_new
            _update_step_size(s, o, trial is not None, full, eta, err)
            if trial is not None and callback is not None:
                callback(s.it, s.x)
            if trial is not None and wall is not None:
                n_wall = _wall_steps(model, s, o, wall, limit, free, timer, callback)
                if log is not None and n_wall:
                    log(f"  {n_wall} wall step{'s' if n_wall > 1 else ''}: max|F| {max_force(s.g):.3e}")
            if reused and not full:
                s.stale = True
            if s.h < 1e-14:
                ok, msg = False, (f"stalled: no acceptable step (round-off level) at "
                                  f"max|F| {max_force(s.g):.3e} > force_tol {o.force_tol:g}")
                break
        with timer.phase("energy"):
            E = model.energy(s.x)
        return clock.result(x=s.x, success=ok, message=_newton_message(s, msg), nit=s.it, energy=E,
                            max_force=max_force(s.g), mean_step=s.last_step, solver="newton", history=hist)


def options_of(solver):
    """The keyword options :func:`relax` passes to ``solver`` ('newton' or 'overdamped')."""
    fn = {"newton": relax_newton, "overdamped": relax_overdamped}[solver]
    return [p for p in inspect.signature(fn).parameters if p not in ("model", "x0")]


def relax(model, x0, solver="newton", **options):
    """Dispatch to :func:`relax_newton` or :func:`relax_overdamped` by name.

    Options of the other solver are ignored (a config's ``relax`` section
    holds both solvers' settings, with defaults); a name that neither
    solver takes raises ValueError naming it.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; accepted: {', '.join(SOLVERS)}")
    known = {name: set(options_of(name)) for name in SOLVERS}
    unknown = sorted(set(options) - set().union(*known.values()))
    if unknown:
        raise ValueError(f"relax: unknown solver option(s) {', '.join(map(repr, unknown))}; "
                         f"{solver} takes: {', '.join(sorted(known[solver]))}")
    fn = relax_newton if solver == "newton" else relax_overdamped
    return fn(model, x0, **{k: v for k, v in options.items() if k in known[solver]})
