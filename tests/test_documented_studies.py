"""Rules that neither CI's tiny study nor the other tests' studies run, run end to end on a tiny
study of their own (the rule coverage of tests/test_documented.py counts them through STUDIES).

REFINEMENT: the resolution study of the `benchmarks` target (refine_base, refine_runs,
refine_table) at 200 and 400 points per surface, one study point, both cut-face modes; and
`refinement_compare` (docs/refinement.md) drawing this study's Fig. 3d beside a "jagged"
runs table, here the study's own.  Checked against the study itself: one run file per (resolution,
mode), converged relaxations, the tables and a Fig. 3d PNG; and the refinement's jagged run
at 200 points is the study's own run of that point (rule relax) to 1e-9.
"""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
POINT = {"cut": "linear", "angle": 60, "lambda0": 0.8, "lambdaR": 0.95, "p": 1.0}

REFINEMENT = {
    "mesh": {"points_per_surface": 200},
    "sweeps": {"tiny": {"cut": "linear", "angle": [60], "p": [1.0], "lambda0": [0.8, 0.85], "lambdaR": [0.95]}},
    "figures": {"contractile": "tiny", **{k: None for k in ("extensile", "spiral", "linear15", "linear45", "angles")},
                "example": [0.8, 0.95, 1.0], "marked": [[0.85, 0.95], [0.8, 0.95], [0.8, 0.95]]},
    "refinement": {"resolutions": [200, 400], "meshes": 1, "meshes_at_max": 1, "modes": ["jagged", "exact"],
                   "points": {"example": POINT}, "compare_with": "results/tables/runs.parquet"},
}
REFINEMENT_TARGETS = ["results/benchmarks/refinement.md", "refinement_compare"]


def test_refinement_rules_end_to_end(tmp_path):
    cfg = tmp_path / "refinement.yaml"
    cfg.write_text(yaml.safe_dump(REFINEMENT))
    work = tmp_path / "work"
    cmd = [SNAKEMAKE, *REFINEMENT_TARGETS, "--cores", "2", "--directory", str(work), "--configfile", str(cfg)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    res = work / "results"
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
