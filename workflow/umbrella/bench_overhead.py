"""Studies 3 and 4: per-job overhead of a relaxation job, and the projected cost of the study.

:func:`overhead_study` -- process start and imports of a relaxation job, and
which heavy modules it loads; :func:`study_cost` -- projection of the
shipped study's wall time (from :func:`read_job_tsvs` of a pipeline run
where there is one).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


HEAVY = ("open3d", "matplotlib", "seaborn")
RELAX_IMPORTS = "import umbrella.jobs, umbrella.run, umbrella.meshio, umbrella.tables, pandas"

_JOB_CHILD = r"""
import json, sys, time, types
t0 = time.perf_counter()
from umbrella.jobs import open_log, relax_job
t_import = time.perf_counter() - t0
import umbrella.solvers as S
S.time = types.SimpleNamespace(perf_counter=time.process_time, process_time=time.process_time)  # the row's wall_s: solve CPU time
wc = types.SimpleNamespace(scene="baseline", cut="linear", angle="30", mesh="0",
                           lambda0="0.825", lambdaR="0.975", p="1")
smk = types.SimpleNamespace(
    wildcards=wc, input=types.SimpleNamespace(points={points!r}),
    output=types.SimpleNamespace(row={out!r} + "/row.parquet", positions={out!r} + "/positions.parquet"),
    params=types.SimpleNamespace(scene={{}}, relax={relax!r}, metrics={metrics!r}, config_hash="bench"),
    log=[{out!r} + "/job.log"])
with open_log(smk.log[0]) as log:
    relax_job(smk, log)
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r})
print(json.dumps(dict(import_s=t_import, total_s=time.perf_counter() - t0, heavy=heavy,
                      n_modules=len(sys.modules))))
"""


def _children_cpu():
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run_timed(cmd, env=None, capture=False):
    """``(completed process, wall s, CPU s of the child)``."""
    w0, c0 = time.perf_counter(), _children_cpu()
    p = subprocess.run(cmd, check=True, env=env, capture_output=capture, text=True,
                       stdout=None if capture else subprocess.DEVNULL,
                       stderr=None if capture else subprocess.DEVNULL)
    return p, time.perf_counter() - w0, _children_cpu() - c0


def _time_cmd(cmd, env=None, repeats=5):
    walls, cpus = [], []
    for _ in range(repeats):
        _, w, c = _run_timed(cmd, env)
        walls.append(w)
        cpus.append(c)
    return walls, cpus


def importtime(stmt, env=None):
    """``python -X importtime -c stmt``: import time (us) per top-level package.

    The self time of every imported module summed by its top-level package
    (numpy, scipy, pandas, pyarrow, umbrella, ...; stdlib modules each on
    their own), plus ``"(total)"``.
    """
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", stmt], env=env, check=True,
                       capture_output=True, text=True)
    cum = {}
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        parts = line[len("import time:"):].split("|")
        if len(parts) != 3:
            continue
        top = parts[2].strip().split(".")[0]
        cum[top] = cum.get(top, 0) + int(parts[0])
    cum["(total)"] = sum(cum.values())
    return cum


def overhead_study(workflow_dir, mesh_points, out_dir, relax_cfg=None, metrics_cfg=None, repeats=5,
                   snakefile=None):
    """Per-job cost of a relaxation job outside the solve.

    Returns ``(table, imports)``: ``table`` has one row per measured command
    (wall and CPU time of fresh processes, min and median over
    ``repeats``): bare interpreter, numpy + scipy.sparse, the imports of
    Snakemake's script preamble, open3d (base-mesh jobs only), the
    relaxation job's imports (with the heavy modules they load), and a
    complete relaxation job (the pipeline's ``relax_job`` on the given
    small mesh, outside Snakemake) with its solve time and the heavy modules
    loaded by then (its ``solve_s`` is the solve's CPU time); with
    ``snakefile``, the dry run of the shipped study (DAG construction);
    ``imports`` the import time per top-level package of the relaxation job
    (``-X importtime``).
    """
    env = dict(os.environ, PYTHONPATH=str(workflow_dir))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, stmt in (("python -c pass", "pass"),
                        ("import numpy, scipy.sparse", "import numpy, scipy.sparse, scipy.sparse.linalg"),
                        ("snakemake script preamble", "import pickle; from snakemake import script"),
                        ("import open3d", "import open3d"),
                        ("relaxation job imports", RELAX_IMPORTS)):
        try:
            walls, cpus = _time_cmd([sys.executable, "-c", stmt], env, repeats)
        except subprocess.CalledProcessError:
            continue
        rows.append(dict(what=label, command=f"python -c {stmt!r}", wall_min_s=min(walls),
                         wall_median_s=float(np.median(walls)), cpu_min_s=min(cpus),
                         cpu_median_s=float(np.median(cpus)), repeats=len(walls)))
    check = (f"{RELAX_IMPORTS}; import sys; "
             f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})) or 'none')")
    p = subprocess.run([sys.executable, "-c", check], env=env, check=True, capture_output=True, text=True)
    for r in rows:
        if r["what"] == "relaxation job imports":
            r["heavy_modules"] = p.stdout.strip()
    child = _JOB_CHILD.format(workflow=str(workflow_dir), points=str(mesh_points), out=str(out_dir),
                              relax=dict(relax_cfg or {"solver": "newton", "force_tol": 1e-6}),
                              metrics=dict(metrics_cfg or {}), heavy=HEAVY)
    walls, cpus, info = [], [], None
    for _ in range(repeats):
        p, w, c = _run_timed([sys.executable, "-c", child], env, capture=True)
        walls.append(w)
        cpus.append(c)
        info = json.loads(p.stdout.strip().splitlines()[-1])
    row_df = pd.read_parquet(out_dir / "row.parquet")
    rows.append(dict(what="relaxation job (relax_job, small mesh)", command="umbrella.jobs.relax_job",
                     wall_min_s=min(walls), wall_median_s=float(np.median(walls)), cpu_min_s=min(cpus),
                     cpu_median_s=float(np.median(cpus)), repeats=len(walls),
                     heavy_modules=",".join(info["heavy"]) or "none",
                     solve_s=float(row_df["wall_s"].iloc[0]), n_points=int(row_df["n_points"].iloc[0]),
                     import_s=info["import_s"]))
    if snakefile is not None and Path(snakefile).is_file():
        # building the shipped study's DAG (every job missing): paid once per invocation
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "-n", "--quiet", "rules",
                   "--nolock", "--directory", tmp]
            try:
                _, w, c = _run_timed(cmd, env)
                rows.append(dict(what="snakemake -n (shipped study DAG)", command=" ".join(cmd[2:]),
                                 wall_min_s=w, wall_median_s=w, cpu_min_s=c, cpu_median_s=c, repeats=1))
            except subprocess.CalledProcessError:
                pass
    imp = importtime(RELAX_IMPORTS, env)
    imports = pd.DataFrame(sorted(imp.items(), key=lambda kv: -kv[1]), columns=["package", "import_us"])
    imports["import_s"] = imports["import_us"] / 1e6
    return pd.DataFrame(rows), imports


def read_job_tsvs(root):
    """All Snakemake ``benchmark:`` TSVs under ``root`` as one table (rule = first path part)."""
    root = Path(root)
    frames = []
    for p in sorted(root.rglob("*.tsv")):
        try:
            d = pd.read_csv(p, sep="\t")
        except Exception:  # noqa: BLE001 - a half-written file is skipped
            continue
        rel = p.relative_to(root)
        d["rule"] = rel.parts[0]
        d["job"] = str(rel.with_suffix(""))
        frames.append(d)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def study_cost(n_runs, n_meshes, n_base, per_job_overhead_s, solve_s, base_mesh_s, cut_mesh_s,
               cores=2, tsv=None, dag_s=None, jobs=None):
    """Projected wall time of the shipped study on ``cores`` otherwise idle cores.

    Model (CPU seconds, i.e. an idle machine): every job pays
    ``per_job_overhead_s`` (process start, imports, I/O) plus its work
    (``solve_s`` per relaxation, ``base_mesh_s``/``cut_mesh_s`` per mesh
    job); the jobs spread over ``cores``; ``dag_s`` (building the DAG) is
    paid once.  When ``tsv`` (the per-job ``benchmark:`` TSVs of a run of
    the pipeline) has jobs of a kind, their mean CPU time (``cpu_time``
    column) replaces the model for that kind, and their mean wall time
    (``s``) gives a second, as-observed projection.
    Returns a table: one row per job kind and a total.
    """
    rows = []
    cores = int(cores)
    if tsv is not None and len(tsv) and jobs is not None:
        tsv = tsv[tsv["job"].isin(set(jobs))]  # only the jobs of this study
    kinds = (("base_mesh", n_base, base_mesh_s), ("cut_mesh", n_meshes, cut_mesh_s),
             ("relax", n_runs, solve_s))
    for kind, count, work in kinds:
        cpu_m = wall_m = math.nan
        n_meas = 0
        if tsv is not None and len(tsv):
            job = tsv["job"]
            if kind == "base_mesh":
                sel = job.str.startswith("meshes/base/")
            elif kind == "cut_mesh":
                sel = job.str.startswith("meshes/") & ~job.str.startswith("meshes/base/")
            else:
                sel = job.str.startswith("runs/")
            if sel.any():
                n_meas = int(sel.sum())
                wall_m = float(tsv.loc[sel, "s"].mean())
                if "cpu_time" in tsv:
                    cpu_m = float(pd.to_numeric(tsv.loc[sel, "cpu_time"], errors="coerce").mean())
        model_s = per_job_overhead_s + work
        per = cpu_m if np.isfinite(cpu_m) else model_s
        rows.append(dict(kind=kind, jobs=int(count), per_job_model_cpu_s=model_s, tsv_jobs=n_meas,
                         per_job_tsv_cpu_s=cpu_m, per_job_tsv_wall_s=wall_m, per_job_used_s=per,
                         source=f"benchmark TSVs ({n_meas} of {count} jobs)" if np.isfinite(cpu_m) else "model",
                         cpu_s=per * count,
                         observed_wall_s=(wall_m * count / cores) if np.isfinite(wall_m) else math.nan))
    df = pd.DataFrame(rows)
    total_cpu = float(df["cpu_s"].sum())
    extra = float(dag_s or 0.0)
    obs = float(df["observed_wall_s"].sum()) if df["observed_wall_s"].notna().all() else math.nan
    df["wall_s"] = df["cpu_s"] / cores
    df = pd.concat([df, pd.DataFrame([dict(kind="total", jobs=int(df["jobs"].sum()), cpu_s=total_cpu,
                                           source=f"+ {extra:.1f} s DAG", wall_s=total_cpu / cores + extra,
                                           observed_wall_s=obs + extra if np.isfinite(obs) else math.nan)])],
                   ignore_index=True)
    df["cores"] = cores
    return df
