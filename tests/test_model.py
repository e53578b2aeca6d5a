"""The umbrella model checked against exact results: printed profile values,
similarity solutions, finite differences, symmetries and an independent
solver."""

import numpy as np
import pandas as pd
import pytest

from umbrella.study import fit, metrics
from umbrella.model.energy import Model, Springs
from umbrella.model.geometry import clytia_profile, fit_profile
from umbrella.study.run import RunSpec, build_model, positions, widest_radius
from umbrella.solve.solvers import options_of, relax, relax_newton, relax_overdamped
from umbrella.model.strain import PowerLaw, StrainField, rest_lengths

BASELINE = {"effects": []}
METRICS = {"tip_z": [0.02, 0.2], "proper_band": [-0.1, 0.1], "widest_dz": 0.03}


# --------------------------------------------------------------- geometry
def test_profiles_pin_printed_values():
    out, inn = clytia_profile("outer"), clytia_profile("inner")
    assert out.r(0.0) == pytest.approx(195.81, abs=0.005)
    assert inn.r(0.0) == pytest.approx(187.68, abs=0.01)
    # the polynomial and the linear apex piece meet at the printed heights
    assert float(out.poly(158.3)) == pytest.approx(float(out.r(158.3)), abs=1e-3)
    assert float(inn.poly(125.4)) == pytest.approx(float(inn.r(125.4)), abs=1e-3)
    assert out.r(161.7) == 0.0 and inn.r(127.8) == 0.0
    assert out.z_apex == 161.7 and inn.z_apex == 127.8
    assert out.r(150.0) > inn.r(120.0) > 0


def test_area_matches_closed_form_for_a_cone():
    # a cone r = a (h - z): lateral area pi a h * sqrt(1 + a^2) * h
    a, h = 2.0, 10.0
    from numpy.polynomial import Polynomial

    prof = fit_profile(a * (h - np.linspace(0, h, 50)), np.linspace(0, h, 50), degree=1)
    assert prof.area == pytest.approx(np.pi * a * h * np.hypot(1.0, a) * h, rel=1e-6)
    assert isinstance(prof.poly, Polynomial)


def test_outline_fit_recovers_the_clytia_polynomial():
    # points on the exact degree-6 outline are fitted back exactly
    out = clytia_profile("outer")
    z = np.linspace(0, 158.3, 80)
    prof = fit_profile(out.poly(z), z, degree=6)
    zz = np.linspace(0, 158.29, 500)  # below the join, where the polynomial applies
    assert np.max(np.abs(prof.r(zz) - out.r(zz))) < 1e-8


# ----------------------------------------------------------------- strain
def test_power_law_endpoints_and_axis():
    law = PowerLaw(0.8, 0.95, 2.0)
    assert law(0.0, 200.0) == pytest.approx(0.8)
    assert law(200.0, 200.0) == pytest.approx(0.95)
    assert law(100.0, 200.0) == pytest.approx(0.8 + 0.15 * 0.25)
    f = StrainField.radial(0.8, 0.95, 0.0)  # p = 0: 0**0 = 1 -> lambdaR everywhere
    xyz = np.array([[0.0, 0.0, 5.0], [1.0, 2.0, 3.0]])
    v = f.apply(xyz, np.ones((2, 3)), 200.0)
    assert np.all(np.isfinite(v))
    with pytest.raises(ValueError, match="lambda0"):
        PowerLaw(-1.0, 1.0, 1.0)


def test_rest_lengths_radial_tangential_isotropic():
    R = 100.0
    f = StrainField.radial(0.8, 0.9, 1.0, lambda_thetatheta=1.2, lambda_zz=1.5)
    # radial spring from r = 50 to 50.001: l_rr averaged
    xyz = np.array([[50.0, 0, 0], [50.001, 0, 0], [0, 50, 0], [1e-3, 50, 0], [10, 10, 0], [10, 10, 2]])
    L = rest_lengths(xyz, np.array([0, 2, 4]), np.array([1, 3, 5]), f, R)
    lam = 0.8 + 0.1 * 50.0005 / R
    assert L[0] == pytest.approx(0.001 * lam, rel=1e-9)
    assert L[1] == pytest.approx(1e-3 * 1.2, rel=1e-6)   # tangential at r = 50
    assert L[2] == pytest.approx(2 * 1.5, rel=1e-12)      # axial
    iso = StrainField.isotropic(0.7)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20, 3)) * 50
    pts[0] = 0.0  # a point on the axis
    i, j = np.arange(10), np.arange(10, 20)
    assert np.allclose(rest_lengths(pts, i, j, iso, R), 0.7 * np.linalg.norm(pts[i] - pts[j], axis=1))


# ----------------------------------------------------------------- energy
def _random_network(seed=0, n=30, m=90):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    i = rng.integers(0, n, m)
    j = (i + 1 + rng.integers(0, n - 1, m)) % n
    L = np.linalg.norm(x[i] - x[j], axis=1) * rng.uniform(0.5, 1.5, m)
    return x, Model([Springs.create(i, j, L, rng.uniform(0.5, 2, m), n)], n)


def test_gradient_and_hessian_match_finite_differences():
    x, m = _random_network()
    rng = np.random.default_rng(1)
    v = rng.normal(size=x.shape)
    eps = 1e-6
    fd = (m.energy(x + eps * v) - m.energy(x - eps * v)) / (2 * eps)
    assert fd == pytest.approx(np.sum(m.gradient(x) * v), rel=1e-7)
    fdh = (m.gradient(x + eps * v) - m.gradient(x - eps * v)).ravel() / (2 * eps)
    assert np.allclose(m.hessian(x) @ v.ravel(), fdh, rtol=1e-6, atol=1e-7)
    Hp = m.hessian(x, projected=True).toarray()
    assert np.linalg.eigvalsh(Hp).min() > -1e-10
    assert np.allclose(m.hessian(x).toarray(), m.hessian(x).toarray().T)


def test_energy_change_is_exact_below_energy_roundoff():
    x, m = _random_network(2)
    v = np.random.default_rng(3).normal(size=x.shape)
    for t in (1e-1, 1e-4):
        assert m.energy_change(x, x + t * v) == pytest.approx(m.energy(x + t * v) - m.energy(x), rel=1e-6)
    # far below eps * E the direct difference is noise; the exact change is
    # the first-order term g.dx
    t = 1e-11
    assert m.energy_change(x, x + t * v) == pytest.approx(t * np.sum(m.gradient(x) * v), rel=1e-4)


def test_zero_length_spring_gives_no_nan():
    x = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0]])
    s = Springs.create([0, 1], [1, 2], [0.5, 0.0], 1.0, 3)
    m = Model([s], 3)
    assert np.isfinite(m.energy(x))
    assert np.all(np.isfinite(m.gradient(x)))
    assert np.all(np.isfinite(m.hessian(x).toarray()))


# ---------------------------------------------------------------- solvers
def _mesh_model(mesh, field):
    R = widest_radius(mesh)
    return build_model(mesh, BASELINE, field, R), positions(mesh)


def _ratios(mesh, x1, tip_z=(0.02, 0.2)):
    return metrics.compute(mesh["points"], x1, "linear", 30.0, R=widest_radius(mesh), tip_z=tip_z)


@pytest.fixture(scope="module")
def mesh200():
    """A coarse mesh (200 points per surface) on which the paper's explicit
    flow converges in ~1e5 steps; its tip band is widened to [0.02, 0.5]
    z_max so each side has cut-edge points."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh

    return apply_cut(build_base_mesh(profiles(None), 200, 7, 0), "linear", 30.0)


@pytest.mark.parametrize("solver", ["newton", "overdamped"])
def test_isotropic_strain_gives_the_similar_shape(mesh200, solver):
    lam = 0.9
    model, x0 = _mesh_model(mesh200, StrainField.isotropic(lam))
    if solver == "newton":
        res = relax_newton(model, x0, force_tol=1e-10)
    else:  # dt just below the stability limit 2/lambda_max(H) ~ 0.16
        res = relax_overdamped(model, x0, dt=0.15, tol=1e-9, max_steps=300_000)
    assert res.success, res.message
    assert res.energy < 1e-9
    row = _ratios(mesh200, res.x, tip_z=(0.02, 0.5))
    assert row["alpha_ratio"] == pytest.approx(1.0, abs=1e-6)
    for k in ("height_ratio", "radius_rim_ratio", "radius_widest_ratio", "d3d_ratio", "d2d_ratio"):
        assert row[k] == pytest.approx(lam, abs=1e-6), k


def _default_relax(**over):
    from umbrella.study.config import validate

    cfg = validate({"sweeps": {"s": {"cut": "linear", "angle": [30], "p": [1.0], "lambda0": [0.9],
                                     "lambdaR": [0.9]}}})
    return {**cfg["relax"], **over}


def test_flow_following_newton_and_overdamped_reach_the_same_equilibrium(mesh200):
    """On this coarse mesh the energy has a lower minimum (E = 64.3) than the
    one the flow reaches (E = 101.0): Newton with path control (relax.path_rtol)
    must land where the paper's flow does; plain Newton does not."""
    key = dict(lambda0=0.825, lambdaR=0.975, p=1.0)
    wide = {**METRICS, "tip_z": [0.02, 0.5]}
    row_a, a = RunSpec(key, BASELINE, _default_relax(force_tol=1e-9, path_rtol=0.1), wide).run(mesh200)
    row_b, b = RunSpec(key, BASELINE, _default_relax(solver="overdamped", dt=0.15, tol=1e-8,
                                                                 max_steps=300_000), wide).run(mesh200)
    assert a.success and b.success, (a.message, b.message)
    assert row_a["alpha_ratio"] == pytest.approx(row_b["alpha_ratio"], abs=1e-3)
    assert a.energy == pytest.approx(b.energy, rel=1e-6)
    assert a.max_force < 1e-9
    plain = relax_newton(*_mesh_model(mesh200, StrainField.radial(0.825, 0.975, 1.0)), force_tol=1e-9)
    assert plain.energy < 0.9 * b.energy  # why the default follows the flow


def test_newton_follows_the_flow_into_its_basin_under_extreme_strain():
    """lambda0 = 2, lambdaR = 1.2: the energy has several minima.  Overdamped
    flow (large stable dt) + Newton polish defines the flow's minimum; the
    error-controlled flow mode (path_rtol) lands in it, plain Newton jumps to
    a lower one (measured: 1351.50 vs 901.85 on this mesh)."""
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh

    mesh = apply_cut(build_base_mesh(profiles(None), 250, 7, 0), "linear", 30.0)
    model, x0 = _mesh_model(mesh, StrainField.radial(2.0, 1.2, 1.0))
    flow = relax_overdamped(model, x0, dt=0.15, tol=1e-7, max_steps=20_000)
    ref = relax_newton(model, flow.x, force_tol=1e-9)
    # a local error bound of 1 length unit
    follow = relax_newton(model, x0, force_tol=1e-9, path_rtol=1.0 / np.median(model.terms[0].lengths(x0)))
    assert ref.success and follow.success, (ref.message, follow.message)
    assert follow.energy == pytest.approx(ref.energy, rel=1e-9)
    assert np.all(np.diff(follow.history["energy"]) <= 0)


def test_newton_energy_never_increases(small_linear30):
    model, x0 = _mesh_model(small_linear30, StrainField.radial(0.6, 0.9, 1.0))
    res = relax_newton(model, x0, force_tol=1e-8)
    assert res.success, res.message
    E = np.array(res.history["energy"])
    assert np.all(np.diff(E) <= 0.0)
    assert np.all(np.isfinite(res.x))


def test_contractile_closes_and_extensile_opens(small_linear30):
    rows = {}
    for name, (l0, lR) in {"contractile": (0.85, 0.95), "extensile": (1.15, 1.05)}.items():
        key = dict(lambda0=l0, lambdaR=lR, p=1.0)
        row, res = RunSpec(key, BASELINE, {"solver": "newton", "force_tol": 1e-8}, METRICS).run(small_linear30)
        assert res.success and row["converged"]
        rows[name] = row
    assert rows["contractile"]["alpha_ratio"] < 1.0
    assert rows["extensile"]["alpha_ratio"] > 1.0
    # Poisson effect: radial contraction shrinks the rim, extension widens it
    assert rows["contractile"]["radius_rim_ratio"] < 1.0 < rows["extensile"]["radius_rim_ratio"]


# ---------------------------------------------------------------- metrics
def test_signed_angle_cases():
    a0 = np.radians(30)
    left, right = [np.cos(a0 / 2), np.sin(a0 / 2)], [np.cos(a0 / 2), -np.sin(a0 / 2)]
    assert metrics.signed_angle(left, right, a0) == pytest.approx(a0)
    assert metrics.signed_angle(right, left, a0) == pytest.approx(-a0)  # crossed: over-closed
    big = np.radians(300)
    l2, r2 = [np.cos(big / 2), np.sin(big / 2)], [np.cos(big / 2), -np.sin(big / 2)]
    assert metrics.signed_angle(l2, r2, big) == pytest.approx(big)


def test_metrics_invariant_under_rigid_motion_and_relabelling(small_linear30):
    mesh = small_linear30
    model, x0 = _mesh_model(mesh, StrainField.radial(0.85, 0.95, 2.0))
    x1 = relax_newton(model, x0, force_tol=1e-8).x
    ref = _ratios(mesh, x1)
    rng = np.random.default_rng(5)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    moved = _ratios(mesh, x1 @ Q.T + rng.normal(size=3) * 100)
    perm = rng.permutation(len(x0))
    pts = mesh["points"].iloc[perm].reset_index(drop=True)
    relabelled = metrics.compute(pts, x1[perm], "linear", 30.0, R=widest_radius(mesh))
    for k, v in ref.items():
        if isinstance(v, float):
            assert moved[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k
            assert relabelled[k] == pytest.approx(v, rel=1e-10, abs=1e-10), k


def test_rigid_frame_recovers_similarity():
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(50, 3))
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    x1 = 0.8 * x0 @ Q.T + np.array([3.0, -2.0, 7.0])
    assert np.allclose(metrics.rigid_frame(x1, x0), 0.8 * x0, atol=1e-12)


def test_closure_class_band():
    assert metrics.closure_class(0.5) == "under"
    assert metrics.closure_class(0.05) == "proper"
    assert metrics.closure_class(-0.3) == "over"
    assert metrics.closure_class(float("nan")) == "undefined"


# -------------------------------------------------------------------- fit
def test_closure_fit_recovers_the_ratio_and_shows_non_identifiability():
    beta = np.radians(360 - np.array([30, 60, 90, 120, 150, 180, 210]))
    y = fit.closure_law(beta, 18.191, 181.809)
    r, se, rmse = fit.fit_ratio(beta, y)
    assert r == pytest.approx(18.191 / 181.809, rel=1e-12)
    assert rmse < 1e-12
    c1, c2 = fit.fit_paper(beta, y)
    assert c1 / c2 == pytest.approx(r, rel=1e-6)
    # any pair with the same ratio fits equally well
    assert np.allclose(fit.closure_law(beta, 2 * c1, 2 * c2), y)
    runs = pd.DataFrame(dict(scene="baseline", cut="linear", angle=[30.0, 90.0, 180.0], mesh=0,
                             lambda0=0.875, lambdaR=0.95, p=2.0, converged=True,
                             alpha_initial=[30.0, 90.0, 180.0],
                             alpha_ratio=1 - fit.closure_law(np.radians([330, 270, 180]), 10.0, 150.0),
                             c1_measured=10.0, c2_measured=150.0))
    keys = [dict(scene="baseline", cut="linear", angle=a, mesh="0", lambda0="0.875", lambdaR="0.95", p="2")
            for a in ("30", "90", "180")]
    tab = fit.fit_table(runs, keys)
    assert len(tab) == 1 and tab.loc[0, "ratio"] == pytest.approx(10 / 150, rel=1e-9)
    assert tab.loc[0, "ratio_measured"] == pytest.approx(10 / 150)


def test_compare_minima_matches_runs_and_tells_minima_apart():
    """Two runs tables of the same runs: matched on the run key whatever the row order;
    energies equal to 1e-9 are the same minimum, 1e-3 apart are not; a run in only one
    table, a missing column or a duplicate run is refused by name."""
    import pandas as pd

    from umbrella.study.tables import RUN_KEY, compare_minima, minima_report

    base = dict(scene="baseline", cut="linear", angle=30.0, lambda0=0.825, lambdaR=0.975, p=1.0)
    a = pd.DataFrame([dict(base, mesh=i, energy=e, alpha_ratio=r, closure_class=c, converged=True)
                      for i, (e, r, c) in enumerate([(10.0, 0.05, "proper"), (12.0, 0.3, "under")])])
    b = pd.DataFrame([dict(base, mesh=1, energy=12.0 * (1 - 1e-3), alpha_ratio=0.05, closure_class="proper",
                           converged=True),
                      dict(base, mesh=0, energy=10.0 * (1 + 1e-9), alpha_ratio=0.05, closure_class="proper",
                           converged=False)])
    m = compare_minima(a, b)
    assert list(m["mesh"]) == [0, 1]
    assert list(m["same_minimum"]) == [True, False]
    np.testing.assert_allclose(m["energy_rel"], [-1e-9 / (1 + 1e-9), 1e-3 / (1 - 1e-3)], rtol=1e-6)
    np.testing.assert_allclose(m["alpha_diff"], [0.0, 0.25])
    assert list(m["class_changed"]) == [False, True]
    assert list(m["both_converged"]) == [False, True]
    with pytest.raises(ValueError, match="1 runs are in only one"):
        compare_minima(a, b.iloc[:1])
    with pytest.raises(ValueError, match=r"runs table b: missing columns \['energy'\]"):
        compare_minima(a, b.drop(columns="energy"))
    with pytest.raises(ValueError, match="runs table a: duplicate runs"):
        compare_minima(pd.concat([a, a.iloc[:1]]), b)
    assert set(RUN_KEY) <= set(a.columns)
    report = minima_report(m)
    assert report.startswith("1 of 2 runs in the same minimum")
    assert "0 lower, 1 higher; closure class changed in 1; both converged in 1" in report
    assert "mesh 1, lambda0 0.825" in report and ": E 12 vs 11.988, alpha ratio 0.3000 vs 0.0500 (under vs proper)" in report


def test_relax_refuses_unknown_options_and_ignores_the_other_solvers(small_linear30):
    """A misspelt option is an error naming it; an option of the other solver (a config's
    relax section holds both solvers' settings) is ignored: the run is bit-identical."""
    model, x0 = _mesh_model(small_linear30, StrainField.radial(0.85, 0.95, 1.0))
    with pytest.raises(ValueError, match=r"unknown solver option\(s\) 'forse_tol'; newton takes: .*force_tol"):
        relax(model, x0, solver="newton", forse_tol=1e-6)
    with pytest.raises(ValueError, match=r"unknown solver option\(s\) 'path_tol'"):
        relax(model, x0, solver="overdamped", path_tol=0.1)
    a = relax(model, x0, solver="newton", force_tol=1e-6, dt=0.01, tol=1e-6, max_steps=10, log_every=5)
    b = relax_newton(model, x0, force_tol=1e-6)
    assert np.array_equal(a.x, b.x) and a.nit == b.nit


def test_every_relax_config_key_is_a_solver_option():
    """The schema's relax section and the solvers agree on names: each key but `solver` is an
    option of one of them (a key only one solver takes is ignored by the other, see relax)."""
    from umbrella.study import config as C

    keys = set(C.schema()["properties"]["relax"]["properties"]) - {"solver"}
    assert keys <= set(options_of("newton")) | set(options_of("overdamped")), keys
    assert "path_rtol" in options_of("newton")
