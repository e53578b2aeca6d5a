"""Rules that neither CI's tiny study nor the other tests' studies run, run end to end on one tiny
study of their own, STUDY (the rule coverage of tests/test_documented.py counts it through
STUDIES), ~45 s:

* the studies of the `benchmarks` target at 200-800 points per surface with CPU caps of a few
  seconds (every bench_* rule but bench_study_wall, which times the shipped study itself, and
  the summary that needs it): accuracy, resolution, scaling, per-job overhead, study cost.
  Checked: every table and figure written; Newton meets each force_tol it is given; L-BFGS
  and FIRE, independent minimisers, reach the same alpha ratio as Newton's reference;
* the resolution study (refine_base, refine_runs, refine_table) at 200 and 400 points, one
  study point, both cut-face modes, and `refinement_compare` (docs/refinement.md) drawing
  the study's Fig. 3d beside a "jagged" runs table (here its own).  Checked: one converged
  run file per (resolution, mode), the tables, the Fig. 3d PNG; and the refinement's jagged
  run at 200 points is the study's own run of that point through rule relax, to 1e-9.
"""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
POINT = {"cut": "linear", "angle": 60, "lambda0": 0.8, "lambdaR": 0.95, "p": 1.0}

STUDY = {
    "mesh": {"points_per_surface": 200},
    "sweeps": {"tiny": {"cut": "linear", "angle": [60], "p": [1.0], "lambda0": [0.8, 0.85], "lambdaR": [0.95]}},
    "figures": {"contractile": "tiny", **{k: None for k in ("extensile", "spiral", "linear15", "linear45", "angles")},
                "example": [0.8, 0.95, 1.0], "marked": [[0.85, 0.95], [0.8, 0.95], [0.8, 0.95]]},
    "refinement": {"resolutions": [200, 400], "meshes": 1, "meshes_at_max": 1, "modes": ["jagged", "exact"],
                   "points": {"example": POINT}, "compare_with": "results/tables/runs.parquet"},
    "benchmarks": {
        "accuracy": {"points_per_surface": 200, "repeats": 1, "newton_tols": [1.0e-4, 1.0e-6], "plain_newton": True,
                     "overdamped": {"tols": [1.0e-4], "cpu_s": 3.0, "record_every": 500},
                     "baselines": {"lbfgs": {"cpu_s": 3.0, "repeats": 1, "maxcor": 5},
                                   "fire": {"cpu_s": 3.0, "repeats": 1}, "euler": {"cpu_s": 3.0, "safety": 1.5}}},
        "resolution": {"points_per_surface": [200, 400], "meshes": 1},
        "scaling": {"points_per_surface": [200, 400, 800], "fit_from": 200},
        # repeats below 300 points per surface, repeats_large from there on: both branches
        "solve": {"repeats": 1, "repeat_below": 300, "repeats_large": 1, "cpu_cap_s": 60.0},
        "cost": {"tsv_dir": "results/benchmarks/jobs"},
        "overhead": {"repeats": 1, "points_per_surface": 200, "dry_run_jobs": 40, "dry_run_repeats": 1},
    },
}
BENCH_TABLES = ["accuracy", "accuracy_speedups", "accuracy_same_error", "resolution", "scaling", "scaling_fit",
                "overhead", "overhead_imports", "study_cost"]
BENCH_FIGURES = ["accuracy", "resolution", "scaling"]
STUDY_TARGETS = ["results/benchmarks/refinement.md", "refinement_compare",
                 *(f"results/benchmarks/{t}.parquet" for t in BENCH_TABLES),
                 *(f"results/benchmarks/{f}.png" for f in BENCH_FIGURES)]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    cfg = tmp / "study.yaml"
    cfg.write_text(yaml.safe_dump(STUDY))
    work = tmp / "work"
    cmd = [SNAKEMAKE, *STUDY_TARGETS, "--cores", "2", "--directory", str(work), "--configfile", str(cfg)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    return work / "results"


def test_benchmark_studies_end_to_end(study):
    bench = study / "benchmarks"
    for t in BENCH_TABLES:
        assert len(pd.read_parquet(bench / f"{t}.parquet")) > 0, t
    for f in BENCH_FIGURES:
        assert (bench / f"{f}.png").stat().st_size > 1000, f
    acc = pd.read_parquet(bench / "accuracy.parquet")
    newton = acc[acc["solver"] == "newton"]
    assert len(newton) == 2 * acc["problem"].nunique() and newton["reached"].all()
    assert (newton["max_force"] <= newton["tol"]).all()
    others = acc[acc["solver"].isin(["lbfgs", "fire"]) & acc["reached"]]
    assert len(others) >= acc["problem"].nunique()
    assert (others["alpha_err"] < 1e-4).all(), others[["problem", "solver", "alpha_err"]]
    assert sorted(pd.read_parquet(bench / "scaling.parquet")["points_per_surface"]) == [200, 400, 800]


def test_refinement_rules_end_to_end(study):
    res = study
    table = pd.read_parquet(res / "benchmarks" / "refinement.parquet")
    assert len(table) > 0
    for name in ("refinement.md", "refinement.png"):
        assert (res / "benchmarks" / name).stat().st_size > 100, name
    runs = sorted((res / "refinement" / "runs").rglob("*.parquet"))
    assert [r.relative_to(res / "refinement" / "runs").as_posix() for r in runs] == [
        f"n{n}/{m}/mesh0.parquet" for n in (200, 400) for m in ("exact", "jagged")]
    for r in runs:
        rows = pd.read_parquet(r)
        assert len(rows) == 1 and rows["converged"].all(), (r, rows.get("message"))
    assert (res / "figures" / "compare" / "fig3d_jagged_vs_exact.png").stat().st_size > 1000
    # the same point, mesh replicate and resolution through rule relax: the same relaxation
    ref = pd.read_parquet(res / "refinement" / "runs" / "n200" / "jagged" / "mesh0.parquet").iloc[0]
    study = pd.read_parquet(res / "tables" / "runs.parquet").set_index("lambda0").loc[POINT["lambda0"]]
    assert ref["n_points"] == study["n_points"]
    assert abs(ref["alpha_ratio"] - study["alpha_ratio"]) <= 1e-9 * abs(study["alpha_ratio"])
