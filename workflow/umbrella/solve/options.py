"""The solvers' options, declared once.

Each solver's options are one tuple of :class:`Option` (:data:`NEWTON`, :data:`OVERDAMPED`).
From it come

* the solver's keyword defaults and its signature (:func:`takes`, :func:`settings`:
  ``inspect.signature(relax_newton)`` shows them, and a name no option has is a TypeError);
* the config schema's ``relax`` section (:func:`schema_properties`, which
  :func:`umbrella.study.config.schema` adds to workflow/schemas/config.schema.yaml): the
  options a config may set are those with ``config=True``, their type, range, default and
  description exactly as here;
* the options table of docs/solver.md (:func:`markdown`, checked by tests/test_docs.py).

This module imports only the standard library.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass


@dataclass(frozen=True)
class Option:
    """One solver option: its name, default, JSON-schema type and range, and what it does."""

    name: str
    default: object
    type: str                # "number", "integer", "boolean" or "string" (with ``enum``)
    doc: str
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    exclusive_maximum: float | None = None
    enum: tuple = ()
    nullable: bool = False   # None allowed (and then "off")
    config: bool = False     # a key of the config's ``relax`` section

    def schema(self, solver: str) -> dict:
        """This option as a JSON-schema property of the config's ``relax`` section."""
        out: dict = {"description": f"{solver} only: {self.doc}"}
        if self.enum:
            out["enum"] = list(self.enum)
        else:
            out["type"] = [self.type, "null"] if self.nullable else self.type
        for key, value in (("minimum", self.minimum), ("exclusiveMinimum", self.exclusive_minimum),
                           ("maximum", self.maximum), ("exclusiveMaximum", self.exclusive_maximum)):
            if value is not None:
                out[key] = value
        out["default"] = self.default
        return out


NEWTON = (
    Option("force_tol", 1e-6, "number", "stop when max|F| <= force_tol (converged); forces in units "
           "of spring stiffness x mean spring length", exclusive_minimum=0, config=True),
    Option("max_iter", 500, "integer", "iteration cap; a run that hits it is reported not converged",
           minimum=1, config=True),
    Option("path_rtol", None, "number",
           "local error bound of each implicit flow step, as a fraction of the median spring length, "
           "so the solver follows the overdamped flow into the flow's minimum (2-5x more iterations); "
           "null = growing-step implicit flow/Newton, which lands in the flow's minimum in most runs "
           "and in another minimum of the non-convex energy in the rest (docs/benchmarks.md "
           "*Which minimum*)", exclusive_minimum=0, nullable=True, config=True),
    Option("linear_solver", "cholesky", "string",
           "how each implicit step's linear system is solved: cholesky (multifrontal sparse Cholesky, "
           "proves positive definiteness; default) or superlu (scipy's sparse LU, the slower reference)",
           enum=("cholesky", "superlu"), config=True),
    Option("h0", 1.0, "number", "first implicit step h of (H + I/h) d = -g", exclusive_minimum=0),
    Option("grow", 8.0, "number", "an accepted full step multiplies h by this", exclusive_minimum=1),
    Option("shrink", 0.25, "number", "a rejected direction multiplies h by this", exclusive_minimum=0,
           exclusive_maximum=1),
    Option("h_max", 1e12, "number", "largest h (then the step is Newton's)", exclusive_minimum=0),
    Option("rigid_shift", 1e-9, "number", "lower bound of the shift 1/h relative to the mean Hessian "
           "diagonal, so the rigid-body null space never makes the system singular", minimum=0),
    Option("max_rel_step", None, "number", "bound on the relative change of any spring vector in one "
           "step (a longer step is retried with a smaller h); null = off", exclusive_minimum=0,
           nullable=True),
    Option("cg_cond", 1e3, "number", "a shifted system whose Gershgorin condition bound is below this "
           "is solved by Jacobi-preconditioned CG instead of a factorisation; 0 = always factorise",
           minimum=0),
    Option("reuse_factor", True, "boolean", "before factorising a new matrix, try PCG preconditioned "
           "by the last factorisation"),
    Option("reuse_maxiter", 8, "integer", "PCG iterations a reused factorisation may take before the "
           "next step refactorises", minimum=1),
    Option("contact_secant", True, "boolean", "with a step-capping contact (barrier + CCD): after a "
           "step the CCD capped, each contact pair's curvature is the secant of the barrier's force "
           "over the next halving of its gap, not its tangent (BarrierContact.hessian), so the step "
           "aims closing pairs at the wall instead of through it; false = the tangent"),
    Option("exact_contact_below", 1e-2, "number", "with a step-capping contact: once max|F| is below "
           "this, the barrier's exact Hessian instead of its pair blocks clamped positive "
           "semi-definite (those converge only linearly, ~x0.7 per step; an indefinite sum falls "
           "back to the projected Hessian); 0 = never", minimum=0),
    Option("wall_steps", 3, "integer", "with a step-capping contact: after each accepted step, up to "
           "this many Newton steps of the wall's points alone (the rest held; each CCD-capped and "
           "Armijo-accepted on the whole energy) while the largest force on a wall point exceeds 3x "
           "the largest elsewhere, so the barrier's gaps settle in steps that cost a small system "
           "instead of whole steps that each only double a pressed gap; 0 = never", minimum=0),
    Option("wall_preconditioner", True, "boolean", "with a step-capping contact: PCG with an earlier "
           "factor also solves the wall's block of the new matrix exactly (linalg.wall_corrected), "
           "so contact pairs that appeared since the factorisation do not make it stale"),
    Option("factor_without_pairs", True, "boolean", "with a step-capping contact, while a pair is "
           "within reach: a new factorisation leaves out the Hessian's entries across the cut (the "
           "contact pairs; linalg.without_couplings: the springs' pattern, so no new symbolic "
           "analysis and a smaller factor) and PCG preconditioned by it, the wall's block solved "
           "exactly, solves the true matrix; once that PCG fails or needs more than reuse_maxiter "
           "iterations, the rest of the solve factorises the true matrix"),
)

OVERDAMPED = (
    Option("dt", 0.01, "number", "time step of the explicit flow x += dt F (the paper's 0.01)",
           exclusive_minimum=0, config=True),
    Option("tol", 1e-6, "number", "stop when the mean point displacement of a step is below this "
           "(the paper's criterion)", exclusive_minimum=0, config=True),
    Option("max_steps", 2_000_000, "integer", "step cap; a run that hits it is reported not converged",
           minimum=1, config=True),
    Option("log_every", 10_000, "integer", "a progress line every this many steps", minimum=1,
           config=True),
    Option("check_every", 1000, "integer", "the energy is compared every this many steps; a rise rolls "
           "back and halves dt", minimum=1),
    Option("record_every", None, "integer", "store (iteration, wall_s, cpu_s, energy, max_force, "
           "mean_step) this often, and call callback(step, x) then; null = never", minimum=1,
           nullable=True),
    Option("wall_limit", None, "number", "seconds of wall time after which the run stops, not converged; "
           "null = none", exclusive_minimum=0, nullable=True),
    Option("cpu_limit", None, "number", "seconds of CPU time after which the run stops, not converged; "
           "null = none", exclusive_minimum=0, nullable=True),
)

SPECS = {"newton": NEWTON, "overdamped": OVERDAMPED}


def default(solver: str, name: str):
    """The default of one option (``default("newton", "force_tol")``)."""
    return next(o.default for o in SPECS[solver] if o.name == name)


def settings(spec, options: dict, solver: str) -> dict:
    """Every option of ``spec``: the given ``options`` over the defaults; a name no option
    has raises TypeError naming it (as a keyword Python does not know would)."""
    names = {o.name for o in spec}
    unknown = sorted(set(options) - names)
    if unknown:
        raise TypeError(f"{solver}: unknown option(s) {', '.join(map(repr, unknown))}; "
                        f"it takes: {', '.join(o.name for o in spec)}")
    return {o.name: options.get(o.name, o.default) for o in spec}


def takes(spec):
    """Decorator: the solver's signature shows ``spec``'s options as keyword-only parameters
    with their defaults, after its own parameters (``def f(model, x0, *, log=None, **options)``)."""
    def wrap(fn):
        sig = inspect.signature(fn)
        own = [p for p in sig.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
        extra = [inspect.Parameter(o.name, inspect.Parameter.KEYWORD_ONLY, default=o.default) for o in spec]
        fn.__signature__ = sig.replace(parameters=own + extra)
        return fn
    return wrap


def schema_properties() -> dict:
    """The config schema's ``relax`` properties from the options with ``config=True``
    (Newton's first, then the overdamped flow's), in declaration order."""
    return {o.name: o.schema(solver) for solver, spec in SPECS.items() for o in spec if o.config}


def _fmt(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return f"{value:g}" if isinstance(value, float) else str(value)


def markdown() -> str:
    """The options table of docs/solver.md: solver, option, default, config key or not, what it does."""
    lines = ["| solver | option | default | in config `relax:` | what it does |", "|---|---|---|---|---|"]
    for solver, spec in SPECS.items():
        for o in spec:
            lines.append(f"| {solver} | `{o.name}` | {_fmt(o.default)} | {'yes' if o.config else ''} | "
                         f"{o.doc} |")
    return "\n".join(lines)
