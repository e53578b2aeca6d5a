"""One relaxation: mesh + scene + strain parameters -> solver result + table row.

This is what a relaxation job does, as a plain function so tests and
benchmarks call exactly the code the pipeline runs.  The model is assembled
only from the scene's active terms: springs always; a contact term only for
``contact``; pinned points only for ``pin`` (see :mod:`umbrella.model.effects`).
"""

from __future__ import annotations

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


def spring_term(mesh, field, R, stiffness=None):
    """Springs of the mesh with rest lengths from the pre-strain field."""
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
    return Springs.create(i, j, L, k, len(x0))


def build_model(mesh, scene, field, R):
    """Model with exactly the scene's active terms."""
    terms = [spring_term(mesh, field, R, scene.get("stiffness"))]
    effects = scene.get("effects", [])
    pinned = None
    if "contact" in effects or "pin" in effects:
        from umbrella.model import effects as fx  # imported only when a scene asks for it

        if "contact" in effects:
            terms.append(fx.contact_term(mesh, terms[0], **scene.get("contact", {})))
        if "pin" in effects:
            pinned = fx.pin_mask(mesh, R, **scene.get("pin", {}))
    return Model(terms=terms, n=len(mesh["points"]), pinned=pinned)


def prime_structure(mesh, scene):
    """Build what every run of ``mesh`` in ``scene`` computes from the mesh alone -- the
    Hessian pattern of its terms and the Cholesky analysis of its free-DOF matrix, with
    the analysis' assembly map -- so that :mod:`umbrella.solve.structure_cache` holds them
    (the warm worker calls this before it forks a job; a no-op while the cache is off).

    The strain only sets rest lengths, not the pattern, so any strain will do; a
    run whose pattern turns out different (contact pairs that moved) builds its own.
    """
    from umbrella.solve import structure_cache
    from umbrella.solve.cholesky import analysis_for, node_graph
    from umbrella.solve.linalg import free_index, shifted_free

    if not structure_cache.enabled() or len(mesh["points"]) > structure_cache.MAX_POINTS:
        return

    def build():
        model = build_model(mesh, scene, strain_field(scene, 1.0, 1.0, 1.0), widest_radius(mesh))
        x0 = positions(mesh)
        A = shifted_free(model.hessian(x0), 1.0, free_index(len(x0), model.pinned))
        return analysis_for(node_graph(A)).covers(A)

    # once per (mesh, scene): the scene's effects, pins and contact settings shape the pattern
    structure_cache.get_or_build(
        lambda: ("primed", mesh_hash(mesh), json.dumps(scene, sort_keys=True, default=str)), build)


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


def relax_run(mesh, scene, key, relax_cfg, metrics_cfg, log=None, callback=None):
    """Relax one (mesh, scene, lambda0, lambdaR, p) point.

    Returns ``(row, result)``: ``row`` holds every column of
    :data:`umbrella.study.tables.RUN_COLUMNS` except provenance and identity keys
    that the caller adds; ``result`` is the :class:`RelaxResult`.
    A run whose solver did not converge still gets its metrics (of the last
    state) but ``converged=False`` and the solver's message.
    """
    R = widest_radius(mesh)
    field = strain_field(scene, key["lambda0"], key["lambdaR"], key["p"])
    model = build_model(mesh, scene, field, R)
    x0 = positions(mesh)
    E0 = model.energy(x0)
    opts = dict(relax_cfg)
    solver = opts.pop("solver", "newton")
    if "trajectory" in scene.get("effects", []):
        from umbrella.model.effects import trajectory_options  # imported only when a scene asks for it

        opts = trajectory_options(opts, solver, scene.get("trajectory", {}))
    cpu0 = time.process_time()
    res = relax(model, x0, solver=solver, log=log, callback=callback, **opts)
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
    row.update(gap_of(mesh, scene, model, res.x, R)[1])  # all NaN uncut
    row.update(solver=solver, converged=bool(res.success), message=res.message + note,
               iterations=int(res.nit), max_force=float(res.max_force), energy=float(res.energy),
               energy_initial=float(E0), wall_s=float(res.wall_s),
               n_points=int(len(x0)), n_springs=int(len(mesh["springs"])), version=__version__)
    row["mesh_hash"] = mesh_hash(mesh)
    settle_row(row)
    return row, res
