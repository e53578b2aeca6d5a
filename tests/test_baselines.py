"""The benchmark baselines (L-BFGS, FIRE, explicit Euler at the largest stable dt)
reach the equilibrium relax_newton finds, and never return NaN."""
import numpy as np
import pytest

from umbrella.solve import baselines as B
from umbrella.model.energy import Model, Springs
from umbrella.solve.solvers import RelaxResult, relax_newton


@pytest.fixture(scope="module")
def tiny():
    """A tiny cut umbrella (100 points per surface) at the paper's example point."""
    from umbrella.study import run as R
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh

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


# L-BFGS-B tests its line search on energy values, so it stalls where the energy's
# round-off hides a decrease: on this tiny problem that is near max|F| 1e-7, where the
# CPU's BLAS kernels decide the side (it passed 1e-7 on earlier machines and stopped at
# 1.36e-7 on an AMD EPYC, with scipy's "relative reduction of f <= factr*epsmch" and a
# result saying not converged).
# So it is asked for the pipeline's default force_tol; FIRE (force-driven) for 1e-7.
@pytest.mark.parametrize("solver, force_tol", [("lbfgs", 1e-6), ("fire", 1e-7)])
def test_baseline_reaches_newton_equilibrium(tiny, solver, force_tol):
    _, model, x0, ref = tiny
    res = B.relax_baseline(model, x0, solver, force_tol=force_tol, wall_limit=60)
    assert res.success, res.message
    assert res.solver == solver
    assert res.max_force <= force_tol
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
    assert seen == res.history["iteration"] and seen[0] == 100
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


# ----------------------------------------------------------------------------- benchmark helpers

def test_stopwatch_catches_the_papers_stopping_states_exactly(tiny):
    """One overdamped run at the smallest tol gives the states the paper's rule stops in
    for every larger tol (what the accuracy study relies on)."""
    from umbrella.bench import accuracy as BA
    from umbrella.solve.solvers import relax_overdamped

    _, model, x0, _ = tiny
    tols = [3e-3, 1e-3]
    tr = BA.Tracer(model, None, None)
    sw = BA.StopWatchModel(model, 0.01, tols, tr)
    relax_overdamped(sw, x0, dt=0.01, tol=tols[-1], max_steps=50_000)
    for tol in tols:
        alone = relax_overdamped(model, x0, dt=0.01, tol=tol, max_steps=50_000)
        assert alone.success
        assert sw.hits[tol]["step"] == alone.nit
        np.testing.assert_allclose(sw.hits[tol]["x"], alone.x, rtol=0, atol=1e-12)


def test_phase_timer_sees_what_the_solver_counts(tiny):
    """The solver's ``timer`` hook: the timed run is bit-identical to the untimed one; it sees
    exactly the factorisations the message counts (fixed spring pattern: no re-analysis), one
    symbolic analysis, two energies (initial, final) and one gradient per accepted step plus
    the initial one; at least one PCG call per CG solve; phases sum to at most the CPU time."""
    import re

    from umbrella.bench.timing import PhaseTimer, timed

    _, model, x0, _ = tiny
    pt = PhaseTimer()
    r, cpu, wall = timed(relax_newton, model, x0, force_tol=1e-6, timer=pt)
    plain = relax_newton(model, x0, force_tol=1e-6)
    assert np.array_equal(r.x, plain.x) and r.message == plain.message
    m = re.search(r"(\d+) factorisations, (\d+) CG solves(?:, (\d+) solves preconditioned)?", r.message)
    rejects = re.search(r"(\d+) rejected steps", r.message)
    assert pt.n["factorisation"] == int(m[1]) and pt.n["analysis"] == 1
    assert pt.n["cg"] >= int(m[2]) + int(m[3] or 0)
    assert pt.n["energy"] == 2
    assert pt.n["gradient"] == 1 + r.nit - (int(rejects[1]) if rejects else 0)
    assert pt.fill and min(pt.fill) > 0 and len(pt.fill) == pt.n["factorisation"]
    assert r.success and cpu > 0 and wall > 0 and pt.t["factorisation"] > 0
    assert sum(pt.t.values()) <= cpu * 1.05 + 1e-3


def test_resolution_and_scaling_tables(tmp_path):
    from umbrella.bench import solve as bench_solve
    from umbrella.figures import registry as FIG

    rows = [dict(points_per_surface=n, replicate=i, n_points=2 * n, alpha_ratio=a + 0.001 * i,
                 height_ratio=1.0, radius_rim_ratio=0.9, radius_widest_ratio=0.9, cpu_s=1e-4 * n,
                 wall_s=1e-4 * n, iterations=10, converged=True, factorisations=10, factorisation_s=5e-5 * n,
                 assembly_s=1e-5 * n, cg_s=0.0, line_search_s=1e-6 * n, peak_rss_mb=0.1 * n, factor_nnz=50 * n)
            for n, a in ((500, 0.3), (1000, 0.05), (2000, 0.012), (4000, 0.01)) for i in range(3)]
    tab, rec = bench_solve.resolution_table(rows, alpha_tol=0.01)
    assert rec == 2000 and tab.loc[tab["recommended"], "points_per_surface"].tolist() == [2000]
    assert bench_solve.resolution_table(rows, alpha_tol=1e-4)[1] is None   # not converged: no recommendation
    scal = [dict(r, chol_factor_s=1e-6 * r["n_points"] ** 1.5, superlu_factor_s=4e-6 * r["n_points"] ** 1.5,
                 chol_solve_s=1e-6 * r["n_points"], superlu_solve_s=1e-6 * r["n_points"], triangular_solve_s=0.0,
                 other_s=0.0, rss_before_mb=1.0) for r in rows if r["replicate"] == 0]
    df, fits = bench_solve.scaling_table(scal, fit_from=500)
    f = fits.set_index("quantity")
    assert f.loc["cpu_s", "exponent"] == pytest.approx(1.0)
    assert f.loc["chol_factor_s", "exponent"] == pytest.approx(1.5)
    assert f.loc["superlu_factor_s", "prefactor"] == pytest.approx(4 * f.loc["chol_factor_s", "prefactor"])
    FIG.draw("benchmarks/scaling", {"figure": tmp_path / "scaling.png"}, df, fits, target=(4000, 1.0))
    assert (tmp_path / "scaling.png").stat().st_size > 0


def test_accuracy_study_runs_with_the_configured_relax_options(small_linear30):
    """The benchmark's study 1 end to end on a small mesh, with the relax section as the schema fills it."""
    import copy

    from umbrella.bench import report as bench
    from umbrella.bench.accuracy import accuracy_study
    from umbrella.study.config import load

    mesh = small_linear30
    cfg = copy.deepcopy(bench.DEFAULTS["accuracy"])
    cfg.update(repeats=1, newton_tols=[1e-3, 1e-6])
    cfg["overdamped"].update(tols=[1e-4, 1e-5], max_steps=4000, cpu_s=2.0, record_every=500)
    for b in cfg["baselines"].values():
        b.update(cpu_s=2.0, repeats=1)
    relax_cfg = load(None, {"sweeps": {"s": {"cut": "linear", "angle": [30], "p": [1.0], "lambda0": [0.825],
                                             "lambdaR": [0.975]}}})["relax"]
    assert relax_cfg["linear_solver"] == "cholesky"
    summary, trace = accuracy_study(mesh, bench.DEFAULTS["problems"]["example"], cfg, relax_cfg,
                                    log=lambda m: None)
    newton = summary[summary["solver"] == "newton"]
    assert newton["reached"].all() and len(trace)
    # every solver is measured against the same reference: the tightest Newton solve
    assert newton["alpha_err"].min() == pytest.approx(0.0, abs=1e-12)


def test_machine_speed_reports_flops_and_bandwidth_of_the_timed_kernels(monkeypatch):
    """``machine_speed``: 2 n^3 flops over the best dgemm time, 2 x bytes over the best copy
    time and the best time per small numpy call, checked with a clock that returns known
    intervals."""
    from umbrella.bench import timing as bench_timing

    # new 1-MB array filled in 0.001 s; dgemm 0.5 then 0.25 s; copy 0.25 s both times; 2000 calls
    # in 0.004 then 0.002 s
    ticks = iter([-1.0, -0.999, 0.0, 0.5, 0.75, 0.754, 10.0, 10.25, 10.5, 10.502])
    monkeypatch.setattr(bench_timing.time, "perf_counter", lambda: next(ticks))
    out = bench_timing.machine_speed(n=100, mb=1, repeats=2)
    assert out["dgemm_gflops"] == pytest.approx(2 * 100 ** 3 / 0.25 / 1e9)
    assert out["copy_gbs"] == pytest.approx(2 * 2 ** 20 / 0.25 / 1e9)
    assert out["call_us"] == pytest.approx(1.0)
    assert out["fresh_s_per_gb"] == pytest.approx(0.001 / (2 ** 20 / 1e9))


def test_study_wall_is_the_floor_arithmetic_of_its_rows_and_tsvs(tmp_path):
    """study_wall: floor = sum of the rows' solver wall / cores, other jobs = their TSV
    wall / cores, ratio = (wall - other) / floor -- checked on hand-made files."""
    import pandas as pd

    from umbrella.bench.overhead import study_wall, study_wall_markdown

    res = tmp_path / "results"
    for k, w in enumerate((1.0, 2.0, 3.0)):
        row = res / "runs" / "baseline" / "linear_30" / f"mesh{k}" / "l0_1_lR_1_p_1.row.parquet"
        row.parent.mkdir(parents=True)
        pd.DataFrame(dict(wall_s=[w], converged=[k != 2])).to_parquet(row)
    tsvs = {"runs/baseline/linear_30/mesh0/l0_1_lR_1_p_1": 1.25, "runs/baseline/linear_30/mesh1/l0_1_lR_1_p_1": 2.5,
            "runs/baseline/linear_30/mesh2/l0_1_lR_1_p_1": 5.25, "meshes/base/mesh0": 4.0, "meshes/linear_30/mesh0": 1.0,
            "figures/fig2a": 0.5, "tables/runs": 0.5}
    for job, s in tsvs.items():
        p = res / "benchmarks" / "jobs" / f"{job}.tsv"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(f"s\th:m:s\tcpu_time\n{s}\t0:00:01\t0.1\n")
    out = study_wall(tmp_path, wall_s=10.0, cores=2).iloc[0]
    assert out["n_runs"] == 3 and out["n_converged"] == 2
    assert out["solver_wall_sum_s"] == 6.0 and out["solve_floor_s"] == 3.0
    assert out["other_jobs"] == 4 and out["other_jobs_s"] == 3.0
    assert out["relax_job_wall_sum_s"] == 9.0
    assert out["outside_solver_wall_median_s"] == 0.5  # 0.25, 0.5, 2.25
    assert out["bound_s"] == 1.5 * 3.0 + 3.0
    assert out["ratio"] == (10.0 - 3.0) / 3.0 and not out["target_met"]
    assert study_wall(tmp_path, wall_s=7.5, cores=2).iloc[0]["target_met"]
    # what rule bench_study_wall logs: one line per quantity
    md = study_wall_markdown(study_wall(tmp_path, wall_s=10.0, cores=2).assign(command="snakemake"))
    assert "| quantity | value |" in md and "| ratio | 2.33 |" in md and "| n_runs | 3 |" in md
    assert "snakemake" not in md


def test_issue17_target_lines_compare_the_measured_numbers_with_the_targets():
    import pandas as pd

    from umbrella.bench.report import _issue17_targets

    ov = pd.DataFrame(dict(what=["python -c pass", "snakemake -n (4048 relaxations)",
                                 "snakemake -n (4048 trivial jobs, no workflow code)"], wall_min_s=[0.1, 9.2, 8.0],
                           wall_median_s=[0.1, 9.5, 8.25], repeats=[5, 3, 3]))
    wall = pd.Series(dict(outside_solver_wall_median_s=0.31, outside_solver_wall_p90_s=0.5, n_runs=418,
                          wall_s=300.0, solve_floor_s=150.0, cores=2, other_jobs_s=60.0, ratio=1.6))
    targets = dict(job_overhead_s=0.3, dry_run_s=10.0, study_floor_ratio=1.5)
    job, dry, study = _issue17_targets(ov, wall, targets)
    assert job.endswith("NOT MET") and "0.31 s" in job
    assert dry.startswith("- snakemake -n (4048 relaxations)") and dry.endswith("-> MET")
    assert "4048 trivial jobs 8.25 s" in dry and "(median of 3 calls, min 9.2 s)" in dry
    assert study.endswith("NOT MET") and "ratio 1.60" in study
    # the median decides, not the fastest call
    slow = ov.assign(wall_median_s=[0.1, 10.4, 8.25])
    assert _issue17_targets(slow, wall, targets)[1].endswith("NOT MET")
    wall["ratio"] = 1.5
    assert _issue17_targets(ov.iloc[:1], wall, targets)[2].endswith("-> MET")
    assert _issue17_targets(ov.iloc[:1], wall, targets)[1].endswith("NOT MET")  # no dry run measured


def test_dry_run_floor_plans_exactly_the_jobs_it_names():
    """The Snakemake-only reference dry runs (trivial and relax-shaped) plan n jobs of their rule."""
    from umbrella.bench.overhead import dry_run_floor

    out = dry_run_floor(6, repeats=2)
    assert list(out["shape"]) == ["trivial", "relax-shaped"] * 2  # the shapes take turns
    assert list(out["planned"]) == [6] * 4
    assert (out["wall_s"] > 0).all()
