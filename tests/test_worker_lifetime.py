"""When the run's warm worker exists (issue 31): only while a Snakemake run executes
relaxations (``onstart`` .. ``onsuccess``/``onerror``), never for a dry run or with
``UMBRELLA_WARM=0``; its start-up errors reach the run's log; stopping it removes its
directory."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from worker_common import ROOT, env_without_worker, snakemake_cmd, study, write_config

from umbrella.pipeline.relax_cli import THREAD_VARS, Worker



def _env(tmpdir, **extra):
    return env_without_worker(TMPDIR=str(tmpdir), **extra)


def _workers(tmpdir):
    return sorted(p.name for p in Path(tmpdir).iterdir() if p.name.startswith("umbrella-"))


@pytest.fixture
def cfg(tmp_path):
    return write_config(tmp_path / "tiny.yaml", study())


def test_dry_run_and_warm_off_start_no_worker(tmp_path, cfg):
    """``snakemake -n`` (Snakemake calls no onstart hook in a dry run) leaves no trace of a
    worker in TMPDIR; a real run with ``UMBRELLA_WARM=0`` runs its relaxation in-process."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    work = tmp_path / "work"
    base = snakemake_cmd(work, cfg)
    p = subprocess.run([*base, "-n"], cwd=ROOT, env=_env(tmpdir), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "relax" in p.stdout and _workers(tmpdir) == []
    p = subprocess.run(base, cwd=ROOT, env=_env(tmpdir, UMBRELLA_WARM="0"), capture_output=True, text=True,
                       timeout=400)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    logs = list((work / "results" / "logs" / "runs").rglob("*.log"))
    assert len(logs) == 1 and "(in-process)" in logs[0].read_text()
    assert _workers(tmpdir) == []


def test_start_up_error_is_reported_and_stop_cleans_up(tmp_path):
    """A worker that cannot start (here: its numpy import fails) says why through ``warn``
    (Snakemake's logger in a run, so the run's log has it) and that relaxations run
    in-process; a worker that did start is gone with its directory after ``stop``."""
    broken = tmp_path / "broken"
    (broken / "numpy").mkdir(parents=True)
    (broken / "numpy" / "__init__.py").write_text("raise ImportError('numpy is broken here')\n")
    said = []
    env = _env(tmp_path, PYTHONPATH=str(broken), **{v: "1" for v in THREAD_VARS})
    w = Worker(env=env, warn=said.append)
    w.start()
    assert not w.wait_ready(60)
    w._errors.join(30)
    text = "\n".join(said)
    assert "ImportError: numpy is broken here" in text and "run in-process" in text, text
    w.stop()
    assert _workers(tmp_path) == []

    w = Worker(env=_env(tmp_path, **{v: "1" for v in THREAD_VARS}))
    w.start()
    assert w.wait_ready(120)
    pid, d = w.proc.pid, w.dir
    assert Path(d, "s").is_socket() and _workers(tmp_path) == [Path(d).name]
    w.stop()
    assert not Path(d).exists() and _workers(tmp_path) == []
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
