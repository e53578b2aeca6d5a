"""One relaxation: mesh + scene + strain parameters -> solver result + table row.

This is what a relaxation job does, as a plain function so tests and
benchmarks call exactly the code the pipeline runs.  The model is assembled
only from the scene's active terms: springs always; a contact term only for
``contact``; pinned points only for ``pin`` (see :mod:`umbrella.model.effects`).
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from umbrella import __version__
from umbrella.model.energy import Model, Springs
from umbrella.study.meshio import mesh_hash
from umbrella.study.metrics import compute as compute_metrics
from umbrella.study.metrics import mesh_spacing
from umbrella.solve.solvers import relax
from umbrella.model.strain import StrainField, rest_lengths
from umbrella.study.tables import RUN_COLUMNS, settle_row

KINDS = ("outer", "inner", "cross")


def widest_radius(mesh) -> float:
    """R of the strain law: the mesh's stored widest radius (uncut surfaces)."""
    R = mesh["meta"].get("R")
    if R is None:
        pts = mesh["points"]
        R = float(np.hypot(pts["x"], pts["y"]).max())
    return float(R)


def positions(mesh):
    pts = mesh["points"]
    return np.stack([np.asarray(pts[c], dtype=float) for c in ("x", "y", "z")], axis=1)


def strain_field(scene, lambda0, lambdaR, p):
    """The scene's pre-strain with the swept radial component."""
    return StrainField.radial(float(lambda0), float(lambdaR), float(p),
                              scene.get("lambda_thetatheta", 1.0), scene.get("lambda_zz", 1.0))


def spring_term(mesh, field, R, stiffness=None, cache=None):
    """Springs of the mesh with rest lengths from the pre-strain field (their Hessian
    pattern kept in ``cache``, a :class:`umbrella.solve.structure_cache.StructureCache`)."""
    x0 = positions(mesh)
    sp = mesh["springs"]
    i = np.asarray(sp["i"], dtype=np.int64)
    j = np.asarray(sp["j"], dtype=np.int64)
    kind = np.asarray(sp["kind"])
    stiffness = stiffness or {}
    unknown = set(np.unique(kind)) - set(KINDS)
    if unknown:
        raise ValueError(f"springs table has unknown kinds {sorted(unknown)}; accepted: {KINDS}")
    k = np.ones(len(i))
    for name in KINDS:
        k[kind == name] = float(stiffness.get(name, 1.0))
    L = rest_lengths(x0, i, j, field, R)
    return Springs.create(i, j, L, k, len(x0), cache=cache)


def build_model(mesh, scene, field, R, cache=None):
    """Model with exactly the scene's active terms (``cache``: :func:`spring_term`)."""
    terms = [spring_term(mesh, field, R, scene.get("stiffness"), cache)]
    effects = scene.get("effects", [])
    pinned = None
    if "contact" in effects or "pin" in effects:
        from umbrella.model import effects as fx  # imported only when a scene asks for it

        if "contact" in effects:
            terms.append(fx.contact_term(mesh, terms[0], **scene.get("contact", {})))
        if "pin" in effects:
            pinned = fx.pin_mask(mesh, R, **scene.get("pin", {}))
    return Model(terms=terms, n=len(mesh["points"]), pinned=pinned)


def prime_structure(mesh, scene, cache):
    """Build what every run of ``mesh`` in ``scene`` computes from the mesh alone -- the
    Hessian pattern of its terms and the Cholesky analysis of its free-DOF matrix, with
    the analysis' assembly map -- into ``cache`` (a
    :class:`umbrella.solve.structure_cache.StructureCache`; the warm worker calls this
    before it forks a job; a no-op without a cache).

    The strain only sets rest lengths, not the pattern, so any strain will do; a
    run whose pattern turns out different (contact pairs that moved) builds its own.
    """
    from umbrella.solve import structure_cache
    from umbrella.solve.cholesky import analysis_for, node_graph
    from umbrella.solve.linalg import free_index, shifted_free

    if cache is None or len(mesh["points"]) > structure_cache.MAX_POINTS:
        return

    def build():
        model = RunSpec(dict(lambda0=1.0, lambdaR=1.0, p=1.0), scene).model(mesh, cache)
        x0 = positions(mesh)
        A = shifted_free(model.hessian(x0), 1.0, free_index(len(x0), model.pinned))
        return analysis_for(node_graph(A), cache=cache).covers(A)

    # once per (mesh, scene): the scene's effects, pins and contact settings shape the pattern
    cache.get_or_build(lambda: ("primed", mesh_hash(mesh), json.dumps(scene, sort_keys=True, default=str)), build)


def contact_of(model):
    """The model's contact term (the first term that is not the springs), or None."""
    return next((t for t in model.terms if not isinstance(t, Springs)), None)


def gap_of(mesh, scene, model, x, R):
    """``(profile, columns)``: the gap profile of state ``x`` (:func:`umbrella.study.metrics.gap_profile`,
    with the contact engine's state when the scene has ``contact``) and its row columns
    (:func:`umbrella.study.metrics.gap_metrics`)."""
    from umbrella.study.metrics import contact_state, gap_metrics, gap_profile

    term = contact_of(model) if "contact" in scene.get("effects", []) else None
    state = contact_state(term, x) if term is not None else None
    profile = gap_profile(mesh, x, state, R)
    return profile, gap_metrics(profile, state)


#: a run's identity in its row, with the type each has there (the run path's seven wildcards)
KEY_TYPES = dict(scene=str, cut=str, angle=float, mesh=int, lambda0=float, lambdaR=float, p=float)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One relaxation as it is asked: the point, the scene and the settings.

    Every path to the solver goes through this object: a relaxation job (the rule's command,
    the warm worker, a batch member: :class:`umbrella.pipeline.jobspec.RelaxJob` adds the files
    and makes one with :meth:`of_wildcards`), the refinement study
    (:mod:`umbrella.study.refinement`) and the benchmarks (:mod:`umbrella.bench`).

    ``key``: ``lambda0``, ``lambdaR``, ``p`` (the strain law) and whichever of the run's identity
    (``scene``, ``cut``, ``angle``, ``mesh``) the row should carry; ``scene``: the scene's
    settings (``effects``, ``contact``, ...; ``{}`` is the paper's model); ``relax``: the
    config's ``relax`` section (``solver`` and both solvers' options); ``metrics``: its
    ``metrics`` section.
    """

    key: dict
    scene: dict = dataclasses.field(default_factory=dict)
    relax: dict = dataclasses.field(default_factory=dict)
    metrics: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of_wildcards(cls, wildcards, scene, relax, metrics):
        """The run a path's wildcards name (strings, a dict or Snakemake's object), typed."""
        get = wildcards.get if isinstance(wildcards, dict) else lambda k: getattr(wildcards, k)
        return cls({k: t(get(k)) for k, t in KEY_TYPES.items()}, scene, relax, metrics)

    def field(self):
        """The run's pre-strain (:func:`strain_field`)."""
        return strain_field(self.scene, self.key["lambda0"], self.key["lambdaR"], self.key["p"])

    def model(self, mesh, cache=None):
        """The run's model on ``mesh``: exactly the scene's terms (:func:`build_model`; ``cache``
        keeps its Hessian pattern, a :class:`umbrella.solve.structure_cache.StructureCache`)."""
        return build_model(mesh, self.scene, self.field(), widest_radius(mesh), cache)

    def solver_options(self):
        """``(solver, options)`` for :func:`umbrella.solve.solvers.relax`: the ``relax`` section with
        ``log_every`` kept for the overdamped solver only (the default 10,000) and a trajectory
        scene's recording settings (:func:`umbrella.model.effects.trajectory_options`)."""
        opts = dict(self.relax)
        solver = opts.pop("solver", "newton")
        every = opts.pop("log_every", 10000)
        if solver == "overdamped":
            opts["log_every"] = every
        if "trajectory" in self.scene.get("effects", []):
            from umbrella.model.effects import trajectory_options  # imported only when a scene asks for it

            opts = trajectory_options(opts, solver, self.scene.get("trajectory", {}))
        return solver, opts

    def run(self, mesh, log=None, callback=None, cache=None):
        """Relax the run on ``mesh`` (``log(str)``, ``callback(it, x)``: the solver's; ``cache``: where
        what the run computes from its mesh alone is kept, a
        :class:`umbrella.solve.structure_cache.StructureCache`, or None).

        Returns ``(row, result)``: ``row`` holds every column of
        :data:`umbrella.study.tables.RUN_COLUMNS` but the provenance hashes the caller adds
        (the key's identity columns included); ``result`` is the :class:`RelaxResult`.
        A run whose solver did not converge still gets its metrics (of the last
        state) but ``converged=False`` and the solver's message.
        """
        key, metrics_cfg = self.key, self.metrics
        R = widest_radius(mesh)
        model = self.model(mesh, cache)
        x0 = positions(mesh)
        E0 = model.energy(x0)
        solver, opts = self.solver_options()
        cpu0 = time.process_time()
        res = relax(model, x0, solver=solver, log=log, callback=callback, cache=cache, **opts)
        if log is not None:  # what the job costs outside its solve (umbrella.bench.overhead reads it)
            log(f"solver CPU {time.process_time() - cpu0:.3f} s")
        meta = mesh["meta"]
        cut = meta.get("cut", key.get("cut"))
        alpha0 = float(meta.get("alpha0_deg", key.get("angle", 0.0)))
        common = dict(cut=cut, alpha0_deg=alpha0, pitch_deg=float(meta.get("pitch_deg", 45.0)),
                      core=float(meta.get("core", 0.1)), R=R, widest_dz=metrics_cfg.get("widest_dz", 0.03),
                      proper_band=tuple(metrics_cfg.get("proper_band", (-0.1, 0.1))),
                      spacing=mesh_spacing(mesh))
        try:
            row = compute_metrics(mesh["points"], res.x, tip_z=tuple(metrics_cfg.get("tip_z", (0.02, 0.2))),
                                  **common)
            if cut != "none" and "tip_z_wide" in metrics_cfg:
                wide = compute_metrics(mesh["points"], res.x, tip_z=tuple(metrics_cfg["tip_z_wide"]), **common)
                row["alpha_ratio_wide_tips"] = wide["alpha_ratio"]
            else:
                row["alpha_ratio_wide_tips"] = float("nan")
            note = ""
        except ValueError as err:
            # e.g. a mesh too coarse to have cut-edge points in the tip band: the
            # row says so (closure_class 'undefined') instead of failing the sweep
            row = {k: float("nan") for k, v in RUN_COLUMNS.items() if v[0] == "float64" and k not in key}
            row["closure_class"] = "undefined"
            row["cut_resolved"] = cut == "none"
            note = f"; metrics undefined: {err}"
        row.update(gap_of(mesh, self.scene, model, res.x, R)[1])  # all NaN uncut
        row.update(solver=solver, converged=bool(res.success), message=res.message + note,
                   iterations=int(res.nit), max_force=float(res.max_force), energy=float(res.energy),
                   energy_initial=float(E0), wall_s=float(res.wall_s),
                   n_points=int(len(x0)), n_springs=int(len(mesh["springs"])), version=__version__)
        row["mesh_hash"] = mesh_hash(mesh)
        row.update(key)
        settle_row(row)
        return row, res
