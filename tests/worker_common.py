"""What the warm-worker tests (test_worker_*.py) share: a tiny study of 200 points per surface
and one linear 60 deg cut, figures off; Snakemake's command; an environment with no worker."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pandas as pd
import yaml

from umbrella.pipeline.relax_cli import ENV
from umbrella.study.tables import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
FIGURES = ("contractile", "extensile", "spiral", "linear15", "linear45", "angles")


def study(lambda0=(0.8,), **sections):
    """A config of len(lambda0) relaxations of one small mesh (extra top-level ``sections``)."""
    return dict({"mesh": {"points_per_surface": 200},
                 "sweeps": {"tiny": {"cut": "linear", "angle": [60], "p": [1.0], "lambda0": list(lambda0),
                                     "lambdaR": [0.95]}},
                 "figures": {k: None for k in FIGURES}}, **sections)


def write_config(path, cfg):
    Path(path).write_text(yaml.safe_dump(cfg))
    return Path(path)


def snakemake_cmd(work, cfg, cores=1):
    return [SNAKEMAKE, "--cores", str(cores), "--configfile", str(cfg), "--directory", str(work)]


def env_without_worker(**extra):
    """This process's environment without a worker address, SLURM job or XDG_RUNTIME_DIR, plus ``extra``."""
    env = dict(os.environ)
    for v in (ENV, "UMBRELLA_WARM", "SLURM_JOB_ID", "XDG_RUNTIME_DIR"):
        env.pop(v, None)
    return dict(env, **extra)


def runs_table(work):
    """results/tables/runs.parquet without its timing columns."""
    return pd.read_parquet(Path(work) / "results" / "tables" / "runs.parquet").drop(columns=list(TIMING_COLUMNS))
