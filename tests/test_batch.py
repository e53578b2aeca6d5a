"""Batches of relaxations in one process (config ``relax_batch``; rules ``relax_batch_<i>``,
:func:`umbrella.pipeline.relax_cli.run_batch`), through real ``snakemake``:

* a tiny study batched gives the per-run study's runs table in every column but timing and
  bit-identical final positions, with the same config hashes and provenance stamps;
* a rerun batch (one member's row deleted) relaxes that member only and keeps the others;
* a batch whose last member raises leaves no row of any member and fails naming the run;
* the shipped study's dry run plans ceil(runs / N) batch jobs and no per-run relaxation, each
  with the sum of its members' runtimes and the largest memory;
* a bad ``relax_batch`` is refused before any job, naming the key.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from umbrella.study import paths
from umbrella.pipeline.rulefuncs import JOB_RESOURCES, batch_resources
from umbrella.study.tables import RUN_COLUMNS, RUN_KEY, TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = [sys.executable, "-m", "snakemake"]
RUNS_TABLE = "results/tables/runs.parquet"
TINY = {
    "mesh": {"points_per_surface": 200},
    "sweeps": {"tiny": {"cut": "linear", "angle": [60], "p": [1.0, 2.0],
                        "lambda0": [0.8, 0.85], "lambdaR": [0.95]}},
    "figures": {k: None for k in ("contractile", "extensile", "spiral", "linear15", "linear45",
                                  "angles")},
}
N_RUNS = 4
BATCH = 3  # two batches: 3 runs and 1


def _snakemake(workdir, cfgfile, *extra, check=True):
    p = subprocess.run([*SNAKEMAKE, RUNS_TABLE, "--cores", "1", "--directory", str(workdir),
                        "--configfile", str(cfgfile), *extra], cwd=ROOT, capture_output=True,
                       text=True, timeout=400)
    if check:
        assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    return p


def _table(workdir):
    df = pd.read_parquet(Path(workdir) / RUNS_TABLE)
    assert list(df.columns) == list(RUN_COLUMNS)
    return df.drop(columns=list(TIMING_COLUMNS)).sort_values(list(RUN_KEY)).reset_index(drop=True)


def _files(workdir, pattern):
    root = Path(workdir)
    return {p.relative_to(root): p for p in (root / "results").rglob(pattern)}


@pytest.fixture(scope="module")
def cfgfile(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    p.write_text(yaml.safe_dump(TINY))
    return p


@pytest.fixture(scope="module")
def per_run(tmp_path_factory, cfgfile):
    work = tmp_path_factory.mktemp("per_run") / "work"
    _snakemake(work, cfgfile)
    return work


@pytest.fixture(scope="module")
def batched(tmp_path_factory, cfgfile):
    work = tmp_path_factory.mktemp("batched") / "work"
    p = _snakemake(work, cfgfile, "--config", f"relax_batch={BATCH}")
    return work, p.stdout + p.stderr


def test_batched_study_equals_per_run_study(per_run, batched):
    work, out = batched
    # the batch rules ran, no per-run relaxation
    assert sorted(set(re.findall(r"^(?:local)?rule (relax\w*):", out, re.M))) == ["relax_batch_0", "relax_batch_1"]
    a, b = _table(per_run), _table(work)
    assert len(a) == N_RUNS and a["converged"].all()
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    # an execution setting: the same provenance stamps (config and code hash)
    assert set(_files(per_run, "provenance/*.json")) == set(_files(work, "provenance/*.json"))
    pos_a, pos_b = _files(per_run, "*.positions.parquet"), _files(work, "*.positions.parquet")
    assert set(pos_a) == set(pos_b) and len(pos_a) == N_RUNS
    for rel, p in pos_a.items():
        np.testing.assert_array_equal(pd.read_parquet(p).to_numpy(), pd.read_parquet(pos_b[rel]).to_numpy())
    # every member has its own log, and the batch log times each member
    logs = sorted((work / "results/logs/batches").glob("relax_batch_*.log"))
    text = "".join(p.read_text() for p in logs)
    assert len(re.findall(r"member \d/\d \S+: relaxed in [0-9.]+ s", text)) == N_RUNS
    assert "batch: 3 of 3 runs relaxed, 0 kept" in text and "batch: 1 of 1 runs relaxed, 0 kept" in text
    for rel in pos_b:
        key = paths.parse_run_file(str(rel))[0]
        assert "batch member" in (work / paths.run_log_file(key)).read_text()
    assert not [p for p in work.rglob("*.tmp")]
    # each member's benchmark TSV is its share of the batch process: the CPU time and peak RSS
    # the member's own log has (time.process_time around the member, the process's ru_maxrss),
    # not the batch's (Snakemake's sampling of the batch misses short batches: 0.0 s)
    for rel in pos_b:
        key = paths.parse_run_file(str(rel))[0]
        tsv = pd.read_csv(work / paths.run_benchmark_file(key), sep="\t")
        cpu, rss = re.search(r"job process: ([\d.]+) s CPU in the job, [\d.]+ s CPU in the process, "
                             r"max RSS (\d+) MB", (work / paths.run_log_file(key)).read_text()).groups()
        assert abs(tsv["cpu_time"][0] - float(cpu)) <= 0.02 and abs(tsv["max_rss"][0] - float(rss)) <= 2.0
        assert float(cpu) > 0 and tsv["s"][0] >= tsv["cpu_time"][0] - 0.02


def test_rerun_batch_relaxes_only_the_lost_member(batched, cfgfile):
    work, _ = batched
    rows = sorted(_files(work, "*.row.parquet").items())
    lost = next(p for rel, p in rows if "l0_0.8_lR_0.95_p_2" in str(rel))  # batch 0: 2nd of 3
    kept = {rel: p.read_bytes() for rel, p in rows if p != lost}
    before = _table(work)
    lost.unlink()
    lost.with_name(lost.name.replace(".row.", ".positions.")).unlink()
    (work / RUNS_TABLE).unlink()
    p = _snakemake(work, cfgfile, "--config", f"relax_batch={BATCH}")
    assert re.findall(r"^(?:local)?rule (relax\w*):", p.stdout + p.stderr, re.M) == ["relax_batch_0"]
    log = (work / "results/logs/batches/relax_batch_0.log").read_text()
    assert "batch: 1 of 3 runs relaxed, 2 kept" in log, log
    assert lost.is_file()
    for rel, data in kept.items():  # the others' rows were not written again
        assert (work / rel).read_bytes() == data
    pd.testing.assert_frame_equal(_table(work), before, check_exact=True)
    # and the next run has nothing to do
    p = _snakemake(work, cfgfile, "--config", f"relax_batch={BATCH}", "-n")
    assert "Nothing to be done" in p.stdout + p.stderr, (p.stdout + p.stderr)[-2000:]


def test_failing_member_fails_the_batch_and_leaves_no_row(tmp_path, cfgfile):
    work = tmp_path / "work"
    # the last member of the one batch cannot open its log (a directory in its place): the three
    # before it have relaxed and staged their outputs when it raises
    last = dict(scene="baseline", cut="linear", angle="60", mesh="0", lambda0="0.85", lambdaR="0.95", p="2")
    (work / paths.run_log_file(last)).mkdir(parents=True)
    p = _snakemake(work, cfgfile, "--config", f"relax_batch={N_RUNS}", "--printshellcmds", check=False)
    out = p.stdout + p.stderr
    assert p.returncode != 0
    assert f"batch member {paths.run_file(last, 'row')} failed" in out, out[-3000:]
    assert not _files(work, "*.row.parquet") and not _files(work, "*.positions.parquet")
    assert not [q for q in work.rglob("*.tmp")]
    # the three relaxed before it (their logs say so), yet wrote nothing
    log = (work / "results/logs/batches/relax_batch_0.log").read_text()
    assert len(re.findall(r": relaxed in ", log)) == N_RUNS - 1, log
    # the batch itself wrote nothing (not only Snakemake's clean-up of a failed job): its
    # command again, outside Snakemake
    cmd = re.search(r"(\S+ -m umbrella\.pipeline\.relax_cli --batch .*)$", out, re.M).group(1)
    q = subprocess.run(cmd, shell=True, cwd=work, capture_output=True, text=True, timeout=300)
    assert q.returncode == 1 and f"batch member {paths.run_file(last, 'row')} failed" in q.stderr, q.stderr
    assert not _files(work, "*.row.parquet") and not _files(work, "*.positions.parquet")
    assert not [f for f in work.rglob("*.tmp")]


def _dry_run(*extra):
    p = subprocess.run([*SNAKEMAKE, "-n", *extra], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    return p.stdout


def _counts(out):
    return {name: int(n) for name, n in re.findall(r"^(\w+)\s+(\d+)$", out, re.M)}


def test_shipped_study_dry_run_plans_batches(tmp_path):
    per_run = _counts(_dry_run("--directory", str(tmp_path / "a")))
    n = per_run.get("relax", 0) + per_run.get("relax_trajectory", 0)
    assert n > 400  # the paper's study
    out = _dry_run("--directory", str(tmp_path / "b"), "--config", "relax_batch=40")
    counts = _counts(out)
    batches = {k: v for k, v in counts.items() if k.startswith("relax_batch_")}
    assert len(batches) == math.ceil(n / 40) and set(batches.values()) == {1}
    assert "relax" not in counts and "relax_trajectory" not in counts
    # each batch: memory the largest member's, runtime their sum (members counted from its outputs)
    for rule, outputs, res in re.findall(r"^rule (relax_batch_\d+):\n(?:    .*\n)*?    output: (.*)\n"
                                         r"(?:    .*\n)*?    resources: (.*)$", out, re.M):
        rows = [f for f in outputs.split(", ") if f.endswith(".row.parquet (update)")]
        frames = [f for f in outputs.split(", ") if f.endswith(".frames.parquet (update)")]
        vals = dict(kv.split("=", 1) for kv in res.split(", "))
        want_runtime = (len(rows) - len(frames)) * JOB_RESOURCES["relax"]["runtime"] + \
            len(frames) * JOB_RESOURCES["relax_trajectory"]["runtime"]
        assert int(vals["runtime"]) == want_runtime, rule
        assert int(vals["mem_mb"]) == max(JOB_RESOURCES[r]["mem_mb"] for r in JOB_RESOURCES), rule


def test_batch_resources_grow_with_the_attempt():
    res = batch_resources(["relax", "relax", "relax_trajectory"])
    for attempt in (1, 2, 3):
        assert res["runtime"](None, attempt) == attempt * (2 * JOB_RESOURCES["relax"]["runtime"]
                                                           + JOB_RESOURCES["relax_trajectory"]["runtime"])
        assert res["mem_mb"](None, attempt) == attempt * max(v["mem_mb"] for v in JOB_RESOURCES.values())


@pytest.mark.parametrize("value", ["-1", "many"])
def test_bad_batch_size_is_refused_naming_the_key(tmp_path, value):
    p = subprocess.run([*SNAKEMAKE, "-n", "--directory", str(tmp_path), "--config", f"relax_batch={value}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    out = p.stdout + p.stderr
    assert "invalid config" in out and "relax_batch" in out, out[-2000:]  # the schema, before any job
    assert not (tmp_path / "results").exists()
