"""CI check of a finished tiny end-to-end run (config/test.yaml) in DIR.

    python tests/check_outputs.py DIR [SNAKEMAKE_ARG ...]

(SNAKEMAKE_ARGs: the run's execution settings for the dry runs, e.g. the SLURM
check's ``--config relax_batch=40``: a run's outputs are up to date for the rules
that made them.)

- the tables exist with exactly the documented columns (umbrella.study.tables);
- converged rows have no NaN in their metric columns;
- rerunning does nothing; adding one lambda value to a sweep plans only
  the new relaxations and the jobs downstream of them.
"""

import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
from umbrella.study.tables import FIT_COLUMNS, RUN_COLUMNS, summary_columns

ALWAYS_DEFINED = ["max_force", "energy", "height_ratio", "radius_rim_ratio", "radius_widest_ratio"]
CUT_METRICS = ["alpha_initial", "alpha_final", "alpha_ratio", "d3d_ratio", "d2d_ratio"]


def planned(outdir, configfile, extra=()):
    out = subprocess.run(["snakemake", "-n", "--quiet", "rules", "--configfile", str(configfile),
                          "--directory", str(outdir), *extra], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"dry run failed:\n{out.stdout}\n{out.stderr}")
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", out.stdout, flags=re.M))
    return {k: int(v) for k, v in counts.items() if k != "total"}


def main(outdir, *extra):
    outdir = Path(outdir)
    tables = outdir / "results" / "tables"
    runs = pd.read_parquet(tables / "runs.parquet")
    assert list(runs.columns) == list(RUN_COLUMNS), f"runs columns {list(runs.columns)}"
    assert len(runs) > 0
    summ = pd.read_parquet(tables / "summary.parquet")
    assert list(summ.columns) == summary_columns(), f"summary columns {list(summ.columns)}"
    fitt = pd.read_parquet(tables / "closure_fit.parquet")
    assert list(fitt.columns) == list(FIT_COLUMNS), f"fit columns {list(fitt.columns)}"
    ok = runs[runs["converged"]]
    assert len(ok) == len(runs), f"not converged: {runs.loc[~runs['converged'], 'message'].tolist()}"
    assert not ok[ALWAYS_DEFINED].isna().any().any(), "NaN in a converged row"
    cut = ok[(ok["cut"] != "none") & (ok["closure_class"] != "undefined")]
    assert not cut[CUT_METRICS].isna().any().any(), "NaN closure metric in a converged cut run"
    assert (ok["closure_class"] != "undefined").all(), "metrics undefined in the test study"
    assert np.all(ok["max_force"] <= 1e-6 * 1.0000001)
    figs = sorted((outdir / "results" / "figures").rglob("*.png"))
    assert figs, "no figures"
    for f in figs:
        assert f.stat().st_size > 1000, f"empty figure {f}"

    cfgfile = ROOT / "config" / "test.yaml"
    again = planned(outdir, cfgfile, extra)
    assert not again, f"rerun after a finished run plans {again}"
    cfg = yaml.safe_load(cfgfile.read_text())
    sweep = cfg["sweeps"]["extensile_linear30"]
    sweep["lambda0"] = sweep["lambda0"] + [1.3]
    with tempfile.TemporaryDirectory() as tmp:
        more = Path(tmp) / "one-more-lambda0.yaml"
        more.write_text(yaml.safe_dump(cfg))
        plan = planned(outdir, more, extra)
    new = len(sweep["lambdaR"]) * len(sweep["p"]) * len(sweep["angle"])
    if any(a.startswith("relax_batch=") and a != "relax_batch=0" for a in extra):
        # batches (docs/cluster.md): the re-formed batches run again, relaxing only the new runs
        assert "relax" not in plan and any(k.startswith("relax_batch_") for k in plan), plan
    else:
        assert plan.get("relax") == new, f"adding one lambda0 plans {plan}"
    assert "base_mesh" not in plan and "cut_mesh" not in plan, plan
    print(f"outputs ok: {len(runs)} runs, {len(summ)} summary rows, {len(fitt)} fits, {len(figs)} figures; "
          f"rerun plans nothing; one more lambda0 plans {plan}")


if __name__ == "__main__":
    main(*sys.argv[1:])
