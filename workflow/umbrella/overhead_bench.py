"""What a relaxation job costs outside its solve, and what a large sweep's dry run costs.

A benchmark, not a test (speed goals live here).  Two measurements:

* :func:`command_overhead` -- the pipeline's relaxation command
  (``python -m umbrella.relax_cli``, what rule ``relax`` runs) on one small
  mesh, ``repeats`` times in each mode: ``in-process`` (``UMBRELLA_WARM=0``:
  a fresh interpreter imports everything, as every job did before) and
  ``warm`` (the job is forked by a warm worker that imported once).  Per
  call: the command's wall time, the solver's wall time (the row's
  ``wall_s``), their difference (the wall time outside the solver), the
  command's own CPU time, the job's CPU time (command + forked child, whose
  CPU time its log's last line gives: it is not the command's descendant),
  the solver's CPU time (the log's ``solver CPU`` line), the CPU time
  outside the solver and the 1-minute load.
* :func:`dry_run_cost` -- ``snakemake -n`` of a study with ``n_jobs``
  relaxations (one linear-30 sweep, figures off): wall, CPU and peak RSS.

    python -m umbrella.overhead_bench --points results/meshes/linear_30/mesh0.points.parquet \\
        --repeats 7 --dry-run-jobs 4000 --out results/benchmarks/overhead_command.parquet
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import paths

RUN_KEY = dict(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.825", lambdaR="0.975", p="1")
FIGURES_OFF = ("contractile", "extensile", "spiral", "linear15", "linear45", "angles")


def _children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _solver_cpu(log_text):
    m = re.search(r"solver CPU ([0-9.]+) s", log_text)
    return float(m.group(1)) if m else float("nan")


def _job_cpu(log_text):
    m = re.search(r"job process: [0-9.]+ s CPU in the job, ([0-9.]+) s CPU in the process", log_text)
    return float(m.group(1)) if m else float("nan")


def command_overhead(points, workdir, relax_cfg=None, metrics_cfg=None, repeats=5, idle_wait_s=120):
    """Table (one row per call) of the relaxation command's cost in each mode; see the module doc."""
    import pandas as pd

    from .relax_cli import worker_key

    workdir = Path(workdir)
    prefix = paths.mesh_prefix_of(str(points))
    dest = workdir / paths.mesh_prefix(RUN_KEY)
    dest.parent.mkdir(parents=True, exist_ok=True)
    for part in paths.MESH_PARTS:
        shutil.copyfile(f"{prefix}.{part}.parquet", f"{dest}.{part}.parquet")
    (workdir / paths.run_log_file(RUN_KEY)).parent.mkdir(parents=True, exist_ok=True)
    params = dict(scene={}, relax=dict(relax_cfg or {"solver": "newton", "force_tol": 1e-6}),
                  metrics=dict(metrics_cfg or {}), config_hash="bench")
    cmd = [sys.executable, "-m", "umbrella.relax_cli", json.dumps(params), paths.run_file(RUN_KEY, "row")]
    base_env = dict(os.environ, UMBRELLA_WARM_DIR=str(workdir), OMP_NUM_THREADS="1",
                    OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    base_env.pop("SLURM_JOB_ID", None)
    rows = []
    worker = None
    try:
        for mode in ("in-process", "warm"):
            env = dict(base_env, UMBRELLA_WARM="0" if mode == "in-process" else "1")
            if mode == "warm":
                subprocess.run(cmd, cwd=workdir, env=env, check=True, capture_output=True)  # starts it
                worker = worker_key(env)
                t0 = time.monotonic()
                while not os.path.exists(worker) and time.monotonic() - t0 < idle_wait_s:
                    time.sleep(0.1)
            for i in range(int(repeats)):
                c0, w0 = _children_cpu(), time.perf_counter()
                subprocess.run(cmd, cwd=workdir, env=env, check=True, capture_output=True)
                wall, cpu = time.perf_counter() - w0, _children_cpu() - c0
                row = pd.read_parquet(workdir / paths.run_file(RUN_KEY, "row"))
                log = (workdir / paths.run_log_file(RUN_KEY)).read_text()
                solve = float(row["wall_s"].iloc[0])
                forked = "(forked by the warm worker)" in log
                job_cpu = (cpu + _job_cpu(log)) if forked else cpu
                rows.append(dict(mode=mode, call=i, forked=forked, wall_s=wall, solve_wall_s=solve,
                                 outside_solver_wall_s=wall - solve, command_cpu_s=cpu, cpu_s=job_cpu,
                                 solver_cpu_s=_solver_cpu(log),
                                 outside_solver_cpu_s=job_cpu - _solver_cpu(log),
                                 n_points=int(row["n_points"].iloc[0]), load_1min=os.getloadavg()[0]))
    finally:
        if worker is not None:
            _stop_worker(worker)
    return pd.DataFrame(rows)


def _stop_worker(sock):
    import signal

    try:
        pid = int(Path(sock + ".lock").read_text().strip())
        os.kill(pid, signal.SIGTERM)
    except (OSError, ValueError):
        pass


def big_sweep_config(n_jobs):
    """A study config of about ``n_jobs`` relaxations (one linear-30 sweep, 4 p, figures off)."""
    import numpy as np

    meshes, n_p = 2, 4
    per = max(1, round(n_jobs / (meshes * n_p)))
    n_l0 = max(1, int(np.sqrt(per)))
    n_lr = max(1, round(per / n_l0))
    sweep = dict(cut="linear", angle=[30], meshes=meshes, p=[1.0, 2.0, 3.0, 0.5],
                 lambda0=[round(float(x), 6) for x in np.linspace(0.8, 0.9, n_l0)],
                 lambdaR=[round(float(x), 6) for x in np.linspace(0.925, 1.0, n_lr)])
    return dict(sweeps=dict(big=sweep), figures={k: None for k in FIGURES_OFF}), meshes * n_p * n_l0 * n_lr


def dry_run_cost(n_jobs, snakefile, repeats=1):
    """``snakemake -n`` of a ``n_jobs``-relaxation study (nothing built): wall, CPU, peak RSS."""
    import pandas as pd
    import yaml

    cfg, n = big_sweep_config(n_jobs)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cfgfile = Path(tmp) / "big.yaml"
        cfgfile.write_text(yaml.safe_dump(cfg))
        cmd = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "-n", "--quiet", "rules", "--nolock",
               "--directory", str(Path(tmp) / "work"), "--configfile", str(cfgfile)]
        for i in range(int(repeats)):
            c0, w0 = _children_cpu(), time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            wall, cpu = time.perf_counter() - w0, _children_cpu() - c0
            if p.returncode:
                raise RuntimeError(f"dry run failed: {(p.stdout + p.stderr)[-2000:]}")
            m = re.search(r"^relax\s+(\d+)", p.stdout, re.M)
            rows.append(dict(relax_jobs=int(m.group(1)) if m else n, call=i, wall_s=wall, cpu_s=cpu,
                             max_rss_mb=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
                             load_1min=os.getloadavg()[0], command=" ".join(cmd[1:])))
    return pd.DataFrame(rows)


def summarise(calls):
    """Median per mode of the command table (what the targets speak of)."""
    cols = ["wall_s", "solve_wall_s", "outside_solver_wall_s", "cpu_s", "solver_cpu_s", "outside_solver_cpu_s",
            "command_cpu_s", "load_1min"]
    return calls.groupby("mode", sort=False)[cols].median().reset_index()


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", required=True, help="a cut mesh's .points.parquet (its springs/triangles beside it)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dry-run-jobs", type=int, default=0, help="also time a dry run of this many relaxations")
    ap.add_argument("--snakefile", default=str(Path(__file__).resolve().parents[2] / "Snakefile"))
    ap.add_argument("--out", help="Parquet file for the per-call table (the dry run beside it)")
    a = ap.parse_args(argv)
    from .meshio import atomic_write_parquet

    with tempfile.TemporaryDirectory() as tmp:
        calls = command_overhead(a.points, tmp, repeats=a.repeats)
    print(summarise(calls).to_string(index=False))
    if a.out:
        atomic_write_parquet(calls, a.out)
    if a.dry_run_jobs:
        dry = dry_run_cost(a.dry_run_jobs, a.snakefile)
        print(dry.drop(columns=["command"]).to_string(index=False))
        if a.out:
            atomic_write_parquet(dry, str(a.out).replace(".parquet", "") + "_dry_run.parquet")
    return 0


if __name__ == "__main__":
    sys.exit(main())
