"""The run's warm worker killed mid-job, through real Snakemake (issue 31): SIGKILL (as the
OOM killer does) and SIGTERM of the worker while it runs a relaxation.  No process of the
run survives, the job fails, its row never lands (not later either), and the next run's
runs.parquet equals a clean run's."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest
from worker_common import ROOT, env_without_worker, runs_table, snakemake_cmd, study, write_config

from umbrella.study import paths

# the same run, relaxed by an overdamped flow that takes hours: killed mid-job for sure
ONE_RUN = study()
SLOW = study(relax={"solver": "overdamped", "dt": 1.0e-7, "tol": 1.0e-30, "max_steps": 1000000000,
                    "force_tol": 1.0e-12, "log_every": 1000000000})
KEY = dict(scene="baseline", cut="linear", angle="60", mesh="0", lambda0="0.8", lambdaR="0.95", p="1")


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cfg")
    return write_config(d / "one.yaml", ONE_RUN), write_config(d / "slow.yaml", SLOW)


@pytest.fixture(scope="module")
def clean_table(tmp_path_factory, configs):
    work = tmp_path_factory.mktemp("clean") / "work"
    p = subprocess.run(snakemake_cmd(work, configs[0]), cwd=ROOT, env=env_without_worker(), capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    return runs_table(work)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"


def _in(work):
    """Pids of processes whose working directory is in ``work``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cwd = os.readlink(d / "cwd")
            except OSError:
                continue
            if cwd == str(work) or cwd.startswith(str(work) + "/"):
                out.append(int(d.name))
    return out


@pytest.mark.parametrize("victim, sig", [("worker", signal.SIGKILL), ("worker", signal.SIGTERM),
                                         ("snakemake", signal.SIGKILL)],
                         ids=["worker SIGKILL", "worker SIGTERM", "snakemake SIGKILL"])
def test_worker_killed_mid_job(victim, sig, tmp_path, configs, clean_table):
    """Killing the worker (or Snakemake itself, which takes its worker along) mid-job: the
    forked job and the worker are gone within seconds, nothing runs on in the run's
    directory, no row lands, TMPDIR holds nothing of the run, and the next run (after
    ``--unlock`` where Snakemake was killed) gives a clean run's table."""
    work = tmp_path / "work"
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = env_without_worker(TMPDIR=str(tmpdir))
    log = work / paths.run_log_file(KEY)
    row = work / paths.run_file(KEY, "row")
    smk = subprocess.Popen(snakemake_cmd(work, configs[1]), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while not (log.is_file() and "job process" in log.read_text()):
            assert time.monotonic() - t0 < 300 and smk.poll() is None, "the relaxation did not start"
            time.sleep(0.05)
        m = re.search(r"job process (\d+) \((forked by the warm worker|in-process)\)", log.read_text())
        assert m and m.group(2) == "forked by the warm worker", log.read_text()
        child = int(m.group(1))
        worker = int(re.search(r"^PPid:\s+(\d+)", Path(f"/proc/{child}/status").read_text(), re.M).group(1))
        assert "umbrella.pipeline.relax_cli" in Path(f"/proc/{worker}/cmdline").read_text()
        time.sleep(0.5)  # well inside the solve
        os.kill(worker if victim == "worker" else smk.pid, sig)
        out, _ = smk.communicate(timeout=120)
    finally:
        if smk.poll() is None:
            smk.kill()
            smk.wait()
    assert smk.returncode != 0, out[-3000:]
    t0 = time.monotonic()
    try:
        while _alive(child) or _alive(worker):
            assert time.monotonic() - t0 < 10, f"child {child} or worker {worker} survived the {sig.name}"
            time.sleep(0.05)
    finally:  # a failing test leaves no runaway solve behind
        for pid in (child, worker):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    while _in(work):  # (the job's command, when Snakemake itself was killed, ends on the worker's EOF)
        assert time.monotonic() - t0 < 20, f"processes {_in(work)} of the run still run in its directory"
        time.sleep(0.05)
    time.sleep(1.0)  # a row that would land late
    assert not row.exists(), "the failed job left a row"
    assert not list(row.parent.glob(f".{row.name}*")), "the failed job left a staged row"
    assert not list(tmpdir.glob("umbrella-*")), "the run left its worker's directory in TMPDIR"
    again = snakemake_cmd(work, configs[0])
    if victim == "snakemake":
        assert subprocess.run([*again, "--unlock"], cwd=ROOT, env=env, capture_output=True).returncode == 0
    p = subprocess.run(again, cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    pd.testing.assert_frame_equal(runs_table(work), clean_table, check_exact=True)
