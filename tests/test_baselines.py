"""The benchmark baselines (L-BFGS, FIRE, explicit Euler at the largest stable dt)
reach the equilibrium relax_newton finds, and never return NaN."""
import numpy as np
import pytest

from umbrella import baselines as B
from umbrella.energy import Model, Springs
from umbrella.solvers import RelaxResult, relax_newton


@pytest.fixture(scope="module")
def tiny():
    """A tiny cut umbrella (100 points per surface) at the paper's example point."""
    from umbrella import run as R
    from umbrella.geometry import profiles
    from umbrella.mesh import apply_cut, build_base_mesh

    mesh = apply_cut(build_base_mesh(profiles(None), 100, 7, 0), "linear", 30.0)
    model = R.build_model(mesh, {}, R.strain_field({}, 0.825, 0.975, 1.0), R.widest_radius(mesh))
    x0 = R.positions(mesh)
    ref = relax_newton(model, x0, force_tol=1e-10)
    assert ref.success
    return mesh, model, x0, ref


def _lengths(model, x):
    return model.terms[0].lengths(x)


def _same_equilibrium(model, res, ref, e_tol=1e-7, l_tol=1e-4):
    assert isinstance(res, RelaxResult)
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.energy) and np.isfinite(res.max_force)
    assert abs(res.energy - ref.energy) <= e_tol * max(1.0, abs(ref.energy))
    # rigid-motion invariant comparison of the states
    assert np.max(np.abs(_lengths(model, res.x) - _lengths(model, ref.x))) <= l_tol


@pytest.mark.parametrize("solver", ["lbfgs", "fire"])
def test_baseline_reaches_newton_equilibrium(tiny, solver):
    _, model, x0, ref = tiny
    res = B.relax_baseline(model, x0, solver, force_tol=1e-7, wall_limit=60)
    assert res.success, res.message
    assert res.solver == solver
    assert res.max_force <= 1e-7
    _same_equilibrium(model, res, ref)


def test_euler_uses_largest_stable_dt_and_reaches_equilibrium(tiny):
    _, model, x0, ref = tiny
    lam = B.lambda_max(model, x0)
    # the estimate is the top of the spectrum: a random Rayleigh quotient is below it
    v = np.random.default_rng(1).standard_normal(3 * len(x0))
    H = model.hessian(x0)
    assert v @ (H @ v) / (v @ v) <= lam * (1 + 1e-6)
    # explicit Euler converges slowly along soft modes: start near the equilibrium
    xs = ref.x + 1e-3 * np.random.default_rng(2).standard_normal(ref.x.shape)
    res = B.relax_euler(model, xs, force_tol=1e-7, max_steps=200_000, wall_limit=60)
    assert res.success, res.message
    assert "halved" not in res.message  # 1.9 / lambda_max is stable here
    assert res.history["dt_initial"][0] == pytest.approx(1.9 / B.lambda_max(model, xs), rel=1e-3)
    _same_equilibrium(model, res, ref)


def test_euler_from_the_cut_state_decreases_energy(tiny):
    _, model, x0, _ = tiny
    res = B.relax_euler(model, x0, force_tol=1e-7, max_steps=3000, record_every=500)
    assert not res.success and "step cap" in res.message
    E = np.asarray(res.history["energy"])
    assert np.all(np.diff(E) < 0) and E[-1] < model.energy(x0)


def test_callbacks_and_history(tiny):
    _, model, x0, _ = tiny
    seen = []
    res = B.relax_fire(model, x0, force_tol=1e-6, record_every=100, callback=lambda it, x: seen.append(it))
    assert res.success
    assert seen == res.history["step"] and seen[0] == 100
    seen = []
    res = B.relax_lbfgs(model, x0, force_tol=1e-6, record_every=50, callback=lambda it, x: seen.append(it))
    assert res.success and seen == res.history["iteration"]


def _spring_chain():
    """Three points, two stiff springs (lambda_max ~ 200): easy to make unstable."""
    x = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0.3, 0]])
    sp = Springs.create([0, 1], [1, 2], [0.5, 0.5], [100.0, 100.0], 3)
    return Model(terms=[sp], n=3), x


def test_no_nan_when_dt_is_far_too_large():
    model, x = _spring_chain()
    res = B.relax_euler(model, x, dt=10.0, force_tol=1e-8, check_every=1, max_steps=20_000)
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.energy)
    assert res.success and "halved" in res.message
    res = B.relax_fire(model, x, force_tol=1e-8, dt_start=5.0, dt_max=50.0, max_steps=20_000)
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.energy) and np.isfinite(res.max_force)
    assert res.success, res.message
    res = B.relax_lbfgs(model, x, force_tol=1e-8)
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.energy)
    assert res.success, res.message


def test_unknown_baseline_is_refused(tiny):
    _, model, x0, _ = tiny
    with pytest.raises(ValueError, match="accepted: lbfgs, fire, euler"):
        B.relax_baseline(model, x0, "gd")
