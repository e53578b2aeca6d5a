"""Hard cases stay numerically stable.

Every relaxation here must satisfy :func:`check_stable`:

* no NaN or inf in the final state, its energy, residual or step;
* Newton: the recorded energies never increase -- they are accumulated from
  ``Model.energy_change`` (computed without cancellation) of accepted steps,
  each of which passed an Armijo test, so they are monotone up to
  ``ROUNDOFF`` x |E0| -- and the recomputed final energy agrees with the last
  recorded one and is <= the initial energy (same bound);
* every solver: final energy <= initial energy (same bound);
* the reported residual ``max_force`` is the true max |F| of the final state;
* either ``converged`` with max|F| <= force_tol (said in the message), or
  ``converged=False`` with a message saying why.

Run rows must have finite energies and residuals, and their metrics are
either all finite or the row says they are undefined (closure_class
'undefined' and a message) -- a coarse mesh may have no cut-edge point in the
tip band.  Mesh building may refuse hopeless cuts (1 and 359 deg on a coarse
mesh) with a :class:`umbrella.model.mesh.MeshError` whose message says why.

Sizes are chosen so the module runs in well under a minute on 2 cores.
"""

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from umbrella.model.geometry import profiles
from umbrella.model.mesh import MeshError, apply_cut, build_base_mesh
from umbrella.study.run import RunSpec, build_model, positions, strain_field, widest_radius
from umbrella.solve.solvers import max_force, relax
from umbrella.model.strain import StrainField, rest_lengths
from umbrella.study.tables import RUN_COLUMNS

# Documented round-off bound (relative to |E0|) for "energy never increases".
ROUNDOFF = 1e-12
FORCE_TOL = 1e-6
METRICS = dict(tip_z=[0.02, 0.2], tip_z_wide=[0.02, 0.5], proper_band=[-0.1, 0.1], widest_dz=0.03)
NEWTON = dict(solver="newton", force_tol=FORCE_TOL, max_iter=500)
PROPS = settings(max_examples=4, deadline=None, derandomize=True, print_blob=True,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])


# ----------------------------------------------------------------------------- meshes

@pytest.fixture(scope="module")
def prof():
    return profiles(None)


@pytest.fixture(scope="module")
def base100(prof):
    return build_base_mesh(prof, 100, 7, 0)


@pytest.fixture(scope="module")
def base150(prof):
    return build_base_mesh(prof, 150, 20251213, 0)


@pytest.fixture(scope="module")
def base200(prof):
    return build_base_mesh(prof, 200, 7, 0)


@pytest.fixture(scope="module")
def cut100(base100):
    return {c: apply_cut(base100, c, 60.0) for c in ("linear", "spiral")}


@pytest.fixture(scope="module")
def lin150(base150):
    return apply_cut(base150, "linear", 60.0)


# ----------------------------------------------------------------------------- checks

def check_stable(res, model, x0, force_tol=FORCE_TOL):
    """The stability contract of one solver result (see module docstring)."""
    E0 = model.energy(x0)
    tol = ROUNDOFF * abs(E0) + 1e-300
    assert np.isfinite(E0)
    assert res.x.shape == x0.shape and np.all(np.isfinite(res.x)), "non-finite final state"
    for k in ("energy", "max_force", "mean_step", "wall_s", "cpu_s"):
        assert np.isfinite(getattr(res, k)), f"{k} = {getattr(res, k)}"
    assert res.energy <= E0 + tol, f"final energy {res.energy!r} > initial {E0!r}"
    assert res.energy == pytest.approx(model.energy(res.x), rel=1e-12, abs=1e-300)
    assert res.max_force == pytest.approx(max_force(model.gradient(res.x)), rel=1e-9, abs=1e-300)
    if res.solver == "newton":
        hist = np.asarray(res.history["energy"], float)
        assert np.all(np.isfinite(hist))
        assert hist[0] == E0
        rises = np.diff(hist)
        assert np.all(rises <= tol), f"energy rose by {rises.max():.3e} (bound {tol:.3e})"
        # the accumulated energy agrees with the recomputed one
        assert abs(hist[-1] - res.energy) <= 1e-8 * abs(E0) + 1e-12
    assert isinstance(res.message, str) and len(res.message) > 10
    if res.success:
        assert res.max_force <= force_tol if res.solver == "newton" else True
        if res.solver == "newton":
            assert "max|F|" in res.message and "force_tol" in res.message
    else:
        assert re.search(r"cap|stalled|limit|underflow|not finite|rose", res.message), res.message


def check_row(row, res, cut, known_nan=()):
    for k in ("energy", "energy_initial", "max_force", "wall_s"):
        assert np.isfinite(row[k]), f"row {k} = {row[k]}"
    assert row["energy"] <= row["energy_initial"] * (1 + ROUNDOFF) + 1e-300
    assert row["converged"] == res.success and row["message"].startswith(res.message)
    floats = [k for k, v in RUN_COLUMNS.items() if v[0] == "float64" and k in row
              and k not in ("angle", "lambda0", "lambdaR", "p")]
    bad = [k for k in floats if not np.isfinite(row[k])]
    if row["closure_class"] == "undefined":
        assert "metrics undefined" in row["message"]
    elif cut == "none":
        assert set(bad) - set(known_nan) <= {"alpha_initial", "alpha_final", "alpha_ratio", "d3d_ratio",
                                             "d2d_ratio", "alpha_ratio_wide_tips", "rim_gap", "rim_gap_ratio"}
    else:
        bad = [k for k in bad if k not in known_nan]
        assert not bad, f"non-finite metrics {bad} with closure_class {row['closure_class']}"


def run_case(mesh, lambda0, lambdaR, p, scene=None, relax_cfg=None, x_start=None, known_nan=()):
    """RunSpec.run (what a job runs) plus the model it used, checked."""
    scene = scene or {}
    relax_cfg = dict(NEWTON if relax_cfg is None else relax_cfg)
    key = dict(cut=mesh["meta"]["cut"], angle=mesh["meta"]["alpha0_deg"], lambda0=lambda0,
               lambdaR=lambdaR, p=p)
    model = build_model(mesh, scene, strain_field(scene, lambda0, lambdaR, p), widest_radius(mesh))
    if x_start is None:
        row, res = RunSpec(key, scene, relax_cfg, METRICS).run(mesh)
        x0 = positions(mesh)
    else:
        opts = dict(relax_cfg)
        res = relax(model, x_start, solver=opts.pop("solver"), **opts)
        row, x0 = None, x_start
    check_stable(res, model, x0, relax_cfg.get("force_tol", FORCE_TOL))
    if row is not None:
        # the contact columns are NaN by definition (RUN_COLUMNS) for a scene without contact
        no_contact = () if "contact" in scene.get("effects", []) else ("contact_fraction", "contact_force")
        if no_contact:
            assert all(np.isnan(row[k]) for k in no_contact), {k: row[k] for k in no_contact}
        check_row(row, res, key["cut"], (*known_nan, *no_contact))
    return row, res, model


# ----------------------------------------------------------------------------- extreme strains

LAMBDAS = (0.3, 0.5, 2.0, 3.0)
# rim_stretch / c1_measured may be NaN on a thin strip (see the xfail test below)
RIM_NAN = ("rim_stretch", "c1_measured")


@pytest.mark.parametrize("lambda0", LAMBDAS)
@pytest.mark.parametrize("lambdaR", LAMBDAS)
def test_extreme_strains(cut100, lambda0, lambdaR):
    row, res, _ = run_case(cut100["linear"], lambda0, lambdaR, 1.0)
    assert res.success, res.message


@pytest.mark.parametrize("p", [0.1, 10.0])
@pytest.mark.parametrize("lambda0,lambdaR", [(0.3, 3.0), (3.0, 0.3), (0.5, 2.0)])
@pytest.mark.parametrize("cut", ["linear", "spiral"])
def test_extreme_powers(cut100, cut, lambda0, lambdaR, p):
    row, res, _ = run_case(cut100[cut], lambda0, lambdaR, p)
    assert res.success, res.message


# ----------------------------------------------------------------------------- extreme cuts

CLEAR_MESH_ERROR = re.compile(r"(linear|spiral) cut of alpha0 = \d+(\.\d+)? deg (leaves|splits) .*"
                              r"(outer|inner) surface")


@pytest.mark.parametrize("alpha0", [1.0, 330.0, 359.0])
@pytest.mark.parametrize("cut", ["linear", "spiral"])
def test_extreme_cut_angles(base200, cut, alpha0):
    try:
        mesh = apply_cut(base200, cut, alpha0)
    except MeshError as err:
        assert alpha0 in (1.0, 359.0), f"{alpha0} deg refused: {err}"
        assert CLEAR_MESH_ERROR.search(str(err)), str(err)
        if alpha0 == 1.0:
            assert "narrower than the point spacing" in str(err)
        return
    row, res, _ = run_case(mesh, 0.825, 0.975, 1.0, known_nan=RIM_NAN)
    assert res.success, res.message
    if alpha0 == 330.0:   # 30 deg of material left at 200 points: about the angle bound
        assert row["closure_class"] in (("under", "proper", "over") if row["cut_resolved"]
                                        else ("unresolved", "undefined"))


@pytest.mark.parametrize("cut,alpha0", [("linear", 340.0), ("spiral", 345.0)])
def test_thin_strip(base200, cut, alpha0):
    """A cut that leaves a thin strip of a few dozen points still relaxes stably."""
    mesh = apply_cut(base200, cut, alpha0)
    assert len(mesh["points"]) < 40
    for l0, lR in ((0.3, 0.3), (0.825, 0.975), (3.0, 0.5)):
        run_case(mesh, l0, lR, 1.0, known_nan=RIM_NAN)


def test_thin_strip_rim_metrics_finite_or_flagged(base200):
    """200 points/surface, seed 7, linear cut of 330 deg -> the outer rim band
    (z <= z_min + 2 widest_dz z_max) holds one point: the rim stretch comes
    from the other surface (or the row is flagged undefined), never NaN."""
    mesh = apply_cut(base200, "linear", 330.0)
    run_case(mesh, 0.825, 0.975, 1.0)


def test_cut_that_splits_a_surface_is_refused_clearly(base100):
    with pytest.raises(MeshError, match=CLEAR_MESH_ERROR):
        apply_cut(base100, "spiral", 340.0)


# ----------------------------------------------------------------------------- mesh sizes

@pytest.mark.parametrize("method,seed", [("ball_pivoting", 1), ("delaunay", 2)])
def test_smallest_allowed_mesh(prof, method, seed):
    """points_per_surface = 100 (the schema minimum) builds a disc and relaxes stably."""
    from umbrella.study import config as C

    n = C.schema()["properties"]["mesh"]["properties"]["points_per_surface"]["minimum"]
    assert n == 100
    mesh = apply_cut(build_base_mesh(prof, n, seed, 0, method=method), "linear", 60.0)
    run_case(mesh, 0.825, 0.975, 1.0)
    run_case(mesh, 0.3, 3.0, 10.0)


def test_tiny_uncut_mesh(base100):
    mesh = apply_cut(base100, "none", 0.0)
    row, res, _ = run_case(mesh, 0.5, 2.0, 1.0)
    assert row["closure_class"] == "uncut" and res.success


def test_larger_mesh(prof):
    """~3000 points (1500 per surface), the paper's 30 deg cut."""
    mesh = apply_cut(build_base_mesh(prof, 1500, 20251213, 0), "linear", 30.0)
    assert len(mesh["points"]) > 2500
    row, res, _ = run_case(mesh, 0.825, 0.975, 1.0)
    assert res.success and row["closure_class"] in ("under", "proper", "over")


# ----------------------------------------------------------------------------- degenerate springs

def _neighbour_pair(mesh, kind="outer"):
    sp = mesh["springs"]
    s = sp[sp["kind"] == kind].iloc[len(sp) // 7]
    return int(s["i"]), int(s["j"])


def _moved(mesh, i, j, offset):
    """Copy of mesh with point j moved to point i (+ offset)."""
    m = dict(mesh)
    pts = mesh["points"].copy()
    for c, o in zip("xyz", offset):
        pts.loc[j, c] = pts.loc[i, c] + o
    m["points"] = pts
    return m


@pytest.mark.parametrize("offset", [0.0, 1e-13, 1e-9, 1e-5], ids=["coincident", "1e-13", "1e-9", "1e-5"])
def test_coincident_points(cut100, offset):
    """Two spring-connected points at (nearly) the same place in the input mesh: the
    spring between them has (nearly) zero rest and actual length."""
    mesh = cut100["linear"]
    i, j = _neighbour_pair(mesh)
    m = _moved(mesh, i, j, (offset, 0.0, offset))
    for l0, lR in ((0.825, 0.975), (2.0, 2.0)):
        run_case(m, l0, lR, 1.0)


@pytest.mark.parametrize("offset", [0.0, 1e-10])
def test_coincident_start_positive_rest(cut100, offset):
    """Rest lengths from the intact mesh, start with two neighbours on top of each other
    (spring of length ~0 wanting length L > 0: no direction for its force)."""
    mesh = cut100["linear"]
    i, j = _neighbour_pair(mesh)
    x = positions(mesh)
    x[j] = x[i] + offset
    run_case(mesh, 0.825, 0.975, 1.0, x_start=x)


@pytest.mark.parametrize("lam", [1e-3, 1e-6])
def test_near_zero_target_lengths(cut100, lam):
    """Every component of the pre-strain tiny: every spring wants (almost) zero length
    (the umbrella must shrink to a tiny copy; springs pass through ~0 length)."""
    scene = {"lambda_thetatheta": lam, "lambda_zz": lam}
    cfg = dict(NEWTON, max_iter=150)
    row, res, model = run_case(cut100["linear"], lam, lam, 1.0, scene=scene, relax_cfg=cfg)
    assert res.energy < 1e-3 * row["energy_initial"]


def test_zero_stretch_is_refused():
    with pytest.raises(ValueError, match="lambda0 must be a positive finite number"):
        StrainField.radial(0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="p must be >= 0"):
        StrainField.radial(0.8, 1.0, -1.0)


def test_radial_stretch_tiny(cut100):
    """lambda_rr -> 0 alone (lambda_tt = lambda_zz = 1): a strongly anisotropic target."""
    run_case(cut100["spiral"], 1e-4, 1e-4, 1.0)


@pytest.mark.parametrize("amplitude", [2.0, 10.0])
def test_inverted_start(cut100, amplitude):
    """Start from a scrambled state (points displaced by several spring lengths, so many
    springs are inverted and the surfaces pass through each other)."""
    mesh = cut100["linear"]
    x = positions(mesh)
    h = float(np.median(np.linalg.norm(x[mesh["springs"]["i"]] - x[mesh["springs"]["j"]], axis=1)))
    rng = np.random.default_rng(3)
    x = x + amplitude * h * rng.standard_normal(x.shape)
    run_case(mesh, 0.825, 0.975, 1.0, x_start=x)


def test_mirrored_start(cut100):
    """Start from the mirror image through the symmetry plane y = 0 of half the points:
    inverted triangles everywhere on that half."""
    mesh = cut100["spiral"]
    x = positions(mesh)
    half = x[:, 1] > 0
    x[half, 1] *= -1
    run_case(mesh, 0.825, 0.975, 1.0, x_start=x)


@pytest.mark.parametrize("alpha0,lambda0,lambdaR", [(60.0, 0.3, 1.0), (60.0, 0.3, 3.0),
                                                    (330.0, 0.3, 3.0), (330.0, 3.0, 0.3)])
def test_overclosure_and_strong_contraction(base150, alpha0, lambda0, lambdaR):
    """Strong contraction pulls the cut faces into / through each other."""
    mesh = apply_cut(base150, "linear", alpha0)
    row, res, _ = run_case(mesh, lambda0, lambdaR, 1.0)
    assert res.success, res.message


def test_overclosed_run_reports_negative_angle(lin150):
    """An over-closing point (the paper's 'over' class): the faces passed through each other;
    the row says so with a negative angle, and everything stays finite."""
    row, res, _ = run_case(lin150, 0.3, 1.0, 1.0)
    assert res.success and row["closure_class"] == "over"
    assert row["alpha_final"] < 0 and row["d3d_ratio"] < 0 and row["d2d_ratio"] < 0


# ----------------------------------------------------------------------------- solver limits

def test_newton_iteration_cap_is_reported(cut100):
    row, res, _ = run_case(cut100["linear"], 0.3, 3.0, 1.0, relax_cfg=dict(NEWTON, max_iter=2))
    assert not res.success and "iteration cap 2 hit" in res.message and not row["converged"]


@pytest.mark.parametrize("dt", [5.0, 50.0])
def test_overdamped_above_stability_limit(cut100, dt):
    """dt far above ~2/lambda_max: the energy rise is detected, the state rolled back and
    dt stepped down; the message says so; nothing blows up."""
    cfg = dict(solver="overdamped", dt=dt, tol=1e-6, max_steps=3000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow inside a rolled-back stretch
        row, res, _ = run_case(cut100["linear"], 0.825, 0.975, 1.0, relax_cfg=cfg)
    assert "dt reduced to" in res.message and "after energy rose" in res.message
    m = re.search(r"dt reduced to ([0-9.e+-]+)", res.message)
    assert float(m.group(1)) < 1.0
    assert res.energy < row["energy_initial"]


def test_overdamped_step_cap_is_reported(cut100):
    cfg = dict(solver="overdamped", dt=0.01, tol=1e-6, max_steps=200)
    row, res, _ = run_case(cut100["linear"], 0.825, 0.975, 1.0, relax_cfg=cfg)
    assert not res.success and "step cap 200 hit" in res.message


# ----------------------------------------------------------------------------- properties

def _rotation(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    a, b, c, d = q
    return np.array([[a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)],
                     [2*(b*c + a*d), a*a - b*b + c*c - d*d, 2*(c*d - a*b)],
                     [2*(b*d - a*c), 2*(c*d + a*b), a*a - b*b - c*c + d*d]])


quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)
translations = st.lists(st.floats(-500, 500), min_size=3, max_size=3)
STRAINS = [(0.825, 0.975, 1.0), (0.5, 2.0, 10.0)]


@pytest.fixture(scope="module")
def reference_equilibria(lin150):
    from umbrella.study.metrics import compute

    out = {}
    for l0, lR, p in STRAINS:
        model = build_model(lin150, {}, strain_field({}, l0, lR, p), widest_radius(lin150))
        res = relax(model, positions(lin150), solver="newton", force_tol=1e-10)
        assert res.success
        out[(l0, lR, p)] = (model, compute(lin150["points"], res.x, cut="linear", alpha0_deg=60.0,
                                           R=widest_radius(lin150)))
    return out


@PROPS
@given(q=quaternions, t=translations, k=st.integers(0, len(STRAINS) - 1))
def test_equilibrium_invariant_under_rigid_motion(lin150, reference_equilibria, q, t, k):
    """Relaxing a rigidly moved copy of the start state gives the same metrics (~1e-8)."""
    from umbrella.study.metrics import compute

    model, ref = reference_equilibria[STRAINS[k]]
    Q = _rotation(q)
    x = positions(lin150) @ Q.T + np.asarray(t)
    res = relax(model, x, solver="newton", force_tol=1e-10)
    check_stable(res, model, x, 1e-10)
    assert res.success
    got = compute(lin150["points"], res.x, cut="linear", alpha0_deg=60.0, R=widest_radius(lin150))
    assert got["closure_class"] == ref["closure_class"]
    for key, v in ref.items():
        if isinstance(v, float):
            assert got[key] == pytest.approx(v, rel=1e-8, abs=1e-8), key


@settings(max_examples=15, deadline=None, derandomize=True)
@given(q=st.floats(0, 2 * np.pi), dz=st.floats(-300, 300), l0=st.floats(0.3, 3.0),
       lR=st.floats(0.3, 3.0), p=st.floats(0.1, 10.0))
def test_rest_lengths_invariant_under_axial_motion(cut100, q, dz, l0, lR, p):
    """The pre-strain is cylindrical: rotating the mesh about the axis or shifting it along
    the axis leaves every target length unchanged."""
    mesh = cut100["spiral"]
    x = positions(mesh)
    i, j = mesh["springs"]["i"].to_numpy(), mesh["springs"]["j"].to_numpy()
    f = StrainField.radial(l0, lR, p)
    R = widest_radius(mesh)
    c, s = np.cos(q), np.sin(q)
    y = x @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T + [0, 0, dz]
    np.testing.assert_allclose(rest_lengths(y, i, j, f, R), rest_lengths(x, i, j, f, R),
                               rtol=1e-10, atol=1e-10)


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(solver=st.sampled_from(["newton", "overdamped"]), l0=st.floats(0.3, 3.0),
       lR=st.floats(0.3, 3.0), p=st.floats(0.1, 10.0), noise=st.floats(0.0, 3.0),
       seed=st.integers(0, 2**16), cut=st.sampled_from(["linear", "spiral"]),
       dt=st.floats(0.001, 10.0))
def test_solver_never_raises_energy(cut100, solver, l0, lR, p, noise, seed, cut, dt):
    """Whatever the strain, start state and (overdamped) time step, no solver returns a
    state with higher energy than its start."""
    mesh = cut100[cut]
    model = build_model(mesh, {}, strain_field({}, l0, lR, p), widest_radius(mesh))
    x = positions(mesh)
    x = x + noise * np.random.default_rng(seed).standard_normal(x.shape)
    if solver == "newton":
        res = relax(model, x, solver="newton", force_tol=FORCE_TOL, max_iter=200)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = relax(model, x, solver="overdamped", dt=dt, tol=1e-6, max_steps=1500)
    check_stable(res, model, x)


def test_default_solver_lands_in_the_flows_minimum_where_plain_newton_did_not():
    """Spiral 30 deg, p = 2, (0.875, 0.95), 2000 points/surface, replicate 0 (the cut-angle series):
    exact growing-step Newton ends in a higher minimum (measured E 9.569); the path-controlled
    flow and overdamped-then-Newton both end at E 8.233.  The default (inexact steps) must too."""
    from umbrella.bench import problems as BP
    from umbrella.solve.solvers import relax_newton

    mesh = BP.make_mesh(2000, 0, "spiral", 30.0)
    model, x0, _ = BP.problem_model(mesh, {"lambda0": 0.875, "lambdaR": 0.95, "p": 2.0})
    flow = relax_newton(model, x0, force_tol=1e-8, path_rtol=0.1, reuse_factor=False)
    default = relax_newton(model, x0, force_tol=1e-8)
    assert flow.success and default.success
    assert default.energy == pytest.approx(flow.energy, rel=1e-9)
    a_flow, a_def = (BP.metrics_of(mesh, r.x)["alpha_ratio"] for r in (flow, default))
    assert a_def == pytest.approx(a_flow, abs=1e-6)
