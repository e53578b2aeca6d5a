"""The benchmarks' problems: meshes, models and solver options as the pipeline builds them."""

from __future__ import annotations

import time

from umbrella.study import config as C
from umbrella.study.metrics import compute as compute_metrics
from umbrella.study.run import RunSpec, positions, widest_radius
from umbrella.solve.options import NEWTON

# relax options the benchmarks pass on to relax_newton (force_tol is the study's own; path_rtol
# is passed on unless plain Newton is asked for)
NEWTON_KEYS = tuple(o.name for o in NEWTON if o.name not in ("force_tol", "path_rtol"))


def newton_options(relax_cfg, plain=False):
    """Keyword arguments of the pipeline's default solver from a config's ``relax`` section.

    ``relax.path_rtol`` (error-controlled flow) is passed on when set;
    ``plain=True`` leaves it out (growing-step Newton).
    """
    cfg = dict(relax_cfg or {})
    opts = {k: cfg[k] for k in NEWTON_KEYS if k in cfg}
    if cfg.get("path_rtol") and not plain:
        opts["path_rtol"] = cfg["path_rtol"]
    return opts


def make_mesh(points_per_surface, replicate, cut, angle, mesh_cfg=None, geometry_cfg=None):
    """Base mesh of replicate ``replicate`` cut by ``cut``/``angle`` (what the pipeline builds)."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh

    root = C.schema()  # unset keys: the schema's defaults
    mcfg = C.fill_defaults(dict(mesh_cfg or {}), root["properties"]["mesh"], root)
    t0 = time.perf_counter()
    base = build_base_mesh(profiles(geometry_cfg), int(points_per_surface), mcfg["seed"],
                           int(replicate), method=mcfg["triangulation"])
    t1 = time.perf_counter()
    mesh = apply_cut(base, cut, float(angle), pitch_deg=mcfg["spiral_pitch_deg"],
                     core=mcfg["spiral_core"], cross_neighbours=mcfg["cross_neighbours"])
    mesh["meta"].update(base_mesh_s=t1 - t0, cut_mesh_s=time.perf_counter() - t1)
    return mesh


def problem_model(mesh, problem, scene=None):
    """``(model, x0, R)`` of a parameter point ``problem`` (lambda0, lambdaR, p): the model of
    its :class:`umbrella.study.run.RunSpec`, as a relaxation job builds it."""
    return RunSpec(problem, scene or {}).model(mesh), positions(mesh), widest_radius(mesh)


def metrics_of(mesh, x, metrics_cfg=None):
    """The run-table metrics of state ``x`` (as :meth:`umbrella.study.run.RunSpec.run` computes them)."""
    mc = metrics_cfg or {}
    meta = mesh["meta"]
    return compute_metrics(mesh["points"], x, cut=meta["cut"], alpha0_deg=float(meta["alpha0_deg"]),
                           pitch_deg=float(meta.get("pitch_deg", 45.0)), core=float(meta.get("core", 0.1)),
                           R=widest_radius(mesh), tip_z=tuple(mc.get("tip_z", (0.02, 0.2))),
                           widest_dz=mc.get("widest_dz", 0.03),
                           proper_band=tuple(mc.get("proper_band", (-0.1, 0.1))))
