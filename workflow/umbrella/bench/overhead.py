"""Study 4: what a job costs outside its solve, a large sweep's dry run, the projected study cost.

* :func:`command_overhead` -- the pipeline's relaxation command
  (``python -m umbrella.pipeline.relax_cli``, what rule ``relax`` runs) on one small
  mesh, ``repeats`` times in each mode: ``in-process`` (``UMBRELLA_WARM=0``:
  a fresh interpreter imports everything) and ``warm`` (the job is forked by
  a warm worker that imported once).  Per call: the command's wall time, the
  solver's wall time (the row's ``wall_s``), their difference (wall time
  outside the solver), the command's own CPU time, the job's CPU time
  (command + forked child, whose CPU time its log's last line gives: it is
  not the command's descendant), the solver's CPU time (the log's ``solver
  CPU`` line), the CPU time outside the solver and the 1-minute load.
* :func:`overhead_study` -- fresh interpreters importing what jobs import
  (bare Python, numpy + scipy.sparse, open3d for base meshes, the relaxation
  job's imports and which heavy modules they load), the command above, and
  the dry runs of the shipped study and of a ``dry_run_jobs``-relaxation
  sweep (:func:`dry_run_cost`).
* :func:`study_cost` -- projection of the shipped study's wall time (from
  :func:`read_job_tsvs` of a pipeline run where there is one).
* :func:`study_wall` / :func:`timed_study` -- the *measured* wall time of a
  whole study against its solve floor (issue 17's target): Σ solver wall
  time of its runs / cores, plus the other jobs' own time (meshes, tables,
  figures: their ``benchmark:`` TSVs) / cores.

Outside Snakemake::

    python -m umbrella.bench.overhead study --cores 2 [--configfile F.yaml] --out study_wall.parquet

    python -m umbrella.bench.overhead --points results/meshes/linear_30/mesh0.points.parquet \\
        --repeats 7 --dry-run-jobs 4000 --out results/benchmarks/overhead_command.parquet
"""

from __future__ import annotations

import math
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

import numpy as np
import pandas as pd

from umbrella.study import paths
from umbrella.solve.options import default

FORCE_TOL = default("newton", "force_tol")

HEAVY = ("open3d", "matplotlib", "seaborn")
RELAX_IMPORTS = "import umbrella.pipeline.relax_cli, umbrella.pipeline.jobs, umbrella.study.run, umbrella.study.meshio, umbrella.study.tables"


def _children_cpu():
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


RUN_KEY = dict(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.825", lambdaR="0.975", p="1")
FIGURES_OFF = ("contractile", "extensile", "spiral", "linear15", "linear45", "angles")



def _solver_cpu(log_text):
    m = re.search(r"solver CPU ([0-9.]+) s", log_text)
    return float(m.group(1)) if m else float("nan")


def _job_cpu(log_text):
    m = re.search(r"job process: [0-9.]+ s CPU in the job, ([0-9.]+) s CPU in the process", log_text)
    return float(m.group(1)) if m else float("nan")


def command_overhead(points, workdir, relax_cfg=None, metrics_cfg=None, repeats=5, idle_wait_s=120):
    """Table (one row per call) of the relaxation command's cost in each mode; see the module doc."""
    import pandas as pd

    from umbrella.pipeline.relax_cli import ENV, THREAD_VARS, Worker

    workdir = Path(workdir)
    prefix = paths.mesh_prefix_of(str(points))
    dest = workdir / paths.mesh_prefix(RUN_KEY)
    dest.parent.mkdir(parents=True, exist_ok=True)
    for part in paths.MESH_PARTS:
        shutil.copyfile(f"{prefix}.{part}.parquet", f"{dest}.{part}.parquet")
    (workdir / paths.run_log_file(RUN_KEY)).parent.mkdir(parents=True, exist_ok=True)
    params = dict(scene={}, relax=dict(relax_cfg or {"solver": "newton", "force_tol": FORCE_TOL}),
                  metrics=dict(metrics_cfg or {}), config_hash="bench")
    cmd = [sys.executable, "-m", "umbrella.pipeline.relax_cli", json.dumps(params), paths.run_file(RUN_KEY, "row")]
    base_env = dict(os.environ, **{v: "1" for v in THREAD_VARS})  # what a threads: 1 job gets
    base_env.pop("SLURM_JOB_ID", None)
    base_env.pop(ENV, None)
    rows = []
    worker = None
    try:
        for mode in ("in-process", "warm"):
            env = dict(base_env, UMBRELLA_WARM="0" if mode == "in-process" else "1")
            if mode == "warm":  # a worker as the Snakefile's onstart starts one
                worker = Worker(env=env)
                env.update(worker.start())
                worker.wait_ready(idle_wait_s)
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
            worker.stop()
    return pd.DataFrame(rows)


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


# Snakemake's own per-job cost, without any of this workflow's code: N jobs of one
# rule with no inputs and one output ("trivial"), and N jobs shaped like rule relax
# (3 mesh inputs from a producer rule, 2 outputs, log, benchmark, plain resources,
# a plain params string, a 2-field shell command; "relax-shaped")
_FLOOR_SNAKEFILES = {
    "trivial": """
rule all:
    input: expand("out/{{i}}.txt", i=range({n}))
rule one:
    output: "out/{{i}}.txt"
    shell: "touch {{output}}"
""",
    "relax-shaped": """
rule all:
    input: expand("runs/m{{m}}/r{{i}}.row", m=range(2), i=range({n} // 2))
rule mesh:
    output: p="meshes/m{{m}}.points", s="meshes/m{{m}}.springs", t="meshes/m{{m}}.tri"
    shell: "touch {{output}}"
rule relax:
    input: p="meshes/m{{m}}.points", s="meshes/m{{m}}.springs", t="meshes/m{{m}}.tri"
    output: row="runs/m{{m}}/r{{i}}.row", pos="runs/m{{m}}/r{{i}}.pos"
    log: "logs/m{{m}}/r{{i}}.log"
    benchmark: "bench/m{{m}}/r{{i}}.tsv"
    threads: 1
    resources: mem_mb=1000, runtime=2, disk_mb=1000, tmpdir="/tmp"
    params: job='{{"scene": {{}}}}'
    shell: "python -m x {{params.job:q}} {{output.row:q}}"
""",
}


def dry_run_floor(n_jobs, repeats=1):
    """``snakemake -n`` of ``n_jobs`` jobs that run none of this workflow's code (see
    ``_FLOOR_SNAKEFILES``): what Snakemake itself costs per job here.  One row per shape
    and call (the shapes take turns, ``repeats`` rounds)."""
    rows = []
    for shape, text in [kv for _ in range(int(repeats)) for kv in _FLOOR_SNAKEFILES.items()]:
        with tempfile.TemporaryDirectory() as tmp:
            floor_snakefile = Path(tmp) / "Snakefile"
            floor_snakefile.write_text(text.format(n=int(n_jobs)))
            cmd = [sys.executable, "-m", "snakemake", "-s", str(floor_snakefile), "-n", "--quiet", "rules", "--nolock",
                   "--cores", "1", "--directory", tmp]
            try:
                p, wall, cpu = _run_timed(cmd, capture=True)
            except subprocess.CalledProcessError as err:
                raise RuntimeError(f"floor dry run failed: {(err.stdout + err.stderr)[-2000:]}") from None
            m = re.search(r"^(?:one|relax)\s+(\d+)", p.stdout, re.M)  # the job stats line
            rows.append(dict(shape=shape, jobs=int(n_jobs), planned=int(m.group(1)) if m else -1, wall_s=wall,
                             cpu_s=cpu, load_1min=os.getloadavg()[0]))
    return pd.DataFrame(rows)


def summarise(calls):
    """Median per mode of the command table (what the targets speak of)."""
    cols = ["wall_s", "solve_wall_s", "outside_solver_wall_s", "cpu_s", "solver_cpu_s", "outside_solver_cpu_s",
            "command_cpu_s", "load_1min"]
    return calls.groupby("mode", sort=False)[cols].median().reset_index()


def _min_median(calls):
    """The overhead table's time columns of repeated calls (``wall_s``, ``cpu_s`` per row)."""
    return dict(wall_min_s=float(calls["wall_s"].min()), wall_median_s=float(calls["wall_s"].median()),
                cpu_min_s=float(calls["cpu_s"].min()), cpu_median_s=float(calls["cpu_s"].median()),
                repeats=len(calls))


def overhead_study(mesh_points, out_dir, relax_cfg=None, metrics_cfg=None, repeats=5,
                   snakefile=None, dry_run_jobs=0, dry_run_repeats=3):
    """Per-job cost outside the solve; returns ``(table, imports, calls)``.

    ``table`` has one row per measured command (wall and CPU time, min and
    median over ``repeats``): bare interpreter, numpy + scipy.sparse, open3d
    (base-mesh jobs only), the relaxation job's imports (with the heavy
    modules they load), the relaxation command in each mode (its
    ``cpu_min_s`` is the CPU time *outside the solver*; ``solve_s`` the
    solver's CPU time), and with ``snakefile`` the dry runs of the shipped
    study and of a ``dry_run_jobs``-relaxation sweep (min and median of
    ``dry_run_repeats`` calls, as for Snakemake alone on as many jobs: one call
    moves by ~10 % with the machine's state).  ``imports`` is the
    import time per top-level package of the relaxation job (``-X
    importtime``); ``calls`` the per-call table of :func:`command_overhead`.
    """
    env = dict(os.environ)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, stmt in (("python -c pass", "pass"),
                        ("import numpy, scipy.sparse", "import numpy, scipy.sparse, scipy.sparse.linalg"),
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
    calls = command_overhead(mesh_points, out_dir, relax_cfg, metrics_cfg, repeats=repeats)
    for mode, d in calls.groupby("mode", sort=False):
        rows.append(dict(what=f"relaxation command ({mode})", command="python -m umbrella.pipeline.relax_cli",
                         wall_min_s=float(d["outside_solver_wall_s"].min()),
                         wall_median_s=float(d["outside_solver_wall_s"].median()),
                         cpu_min_s=float(d["outside_solver_cpu_s"].min()),
                         cpu_median_s=float(d["outside_solver_cpu_s"].median()), repeats=len(d),
                         solve_s=float(d["solver_cpu_s"].median()), n_points=int(d["n_points"].iloc[0])))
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
        if dry_run_jobs:
            d = dry_run_cost(dry_run_jobs, snakefile, repeats=dry_run_repeats)
            rows.append(dict(what=f"snakemake -n ({int(d['relax_jobs'].iloc[0])} relaxations)",
                             command=d["command"].iloc[0], **_min_median(d)))
            floor = dry_run_floor(int(d["relax_jobs"].iloc[0]), repeats=dry_run_repeats)
            for shape, f in floor.groupby("shape", sort=False):
                rows.append(dict(what=f"snakemake -n ({int(f['jobs'].iloc[0])} {shape} jobs, no workflow code)",
                                 command="umbrella.bench.overhead.dry_run_floor", **_min_median(f)))
    imp = importtime(RELAX_IMPORTS, env)
    imports = pd.DataFrame(sorted(imp.items(), key=lambda kv: -kv[1]), columns=["package", "import_us"])
    imports["import_s"] = imports["import_us"] / 1e6
    return pd.DataFrame(rows), imports, calls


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
                # a relaxation's TSV is the relaxing process's (umbrella.pipeline.jobs.write_job_benchmark)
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


def study_wall(workdir, wall_s, cores=2, target_ratio=1.5):
    """One-row table: a finished study's measured wall time against its solve floor.

    ``workdir`` holds the study's ``results/`` (the run rows
    ``results/runs/**.row.parquet`` and the ``benchmark:`` TSVs under
    ``results/benchmarks/jobs``); ``wall_s``
    is the measured wall time of the ``snakemake`` command that made it.

    * ``solve_floor_s`` = Σ solver wall time of the runs (``wall_s`` column) / ``cores``;
    * ``other_jobs_s`` = Σ wall time of every other job with a TSV (base and
      cut meshes, gathers, tables, figures) / ``cores``;
    * ``bound_s`` = ``target_ratio`` x ``solve_floor_s`` + ``other_jobs_s`` (the target;
      ``benchmarks.targets.study_floor_ratio``, 1.5);
    * ``ratio`` = (``wall_s`` - ``other_jobs_s``) / ``solve_floor_s``: at most
      ``target_ratio`` when the target is met (1 would be solves back to back on every core);
    * ``outside_solver_wall_median_s`` (and p90): a relaxation job's wall time
      (its TSV) minus its solver's (its row), over the runs with both.
    """
    res = Path(workdir) / paths.RESULTS
    # every relaxation of the study, the trajectory scenes' included (not only runs.parquet's)
    rows = sorted((res / "runs").rglob("*.row.parquet"))
    if not rows:
        raise ValueError(f"no run rows under {res / 'runs'}")
    runs = pd.concat([pd.read_parquet(r, columns=["wall_s", "converged"]) for r in rows], ignore_index=True)
    runs["job"] = ["runs/" + str(r.relative_to(res / "runs"))[: -len(".row.parquet")] for r in rows]
    tsv = read_job_tsvs(res / "benchmarks" / "jobs")
    relax = tsv["job"].str.startswith("runs/") if len(tsv) else pd.Series(dtype=bool)
    other = tsv.loc[~relax] if len(tsv) else tsv
    solve_sum = float(runs["wall_s"].sum())
    floor = solve_sum / cores
    other_s = float(other["s"].sum()) / cores if len(other) else 0.0
    kinds = other["job"].str.split("/").str[0].value_counts().to_dict() if len(other) else {}
    # per relaxation job: its wall time (TSV) outside its solver (the row's wall_s)
    outside = (tsv.loc[relax, ["job", "s"]].merge(runs, on="job")
               if len(tsv) else pd.DataFrame(columns=["s", "wall_s"]))
    outside = (outside["s"] - outside["wall_s"]).to_numpy(float)
    return pd.DataFrame([dict(
        wall_s=float(wall_s), cores=int(cores), n_runs=len(runs), n_converged=int(runs["converged"].sum()),
        solver_wall_sum_s=solve_sum, solve_floor_s=floor,
        relax_job_wall_sum_s=float(tsv.loc[relax, "s"].sum()) if len(tsv) else math.nan,
        outside_solver_wall_median_s=float(np.median(outside)) if len(outside) else math.nan,
        outside_solver_wall_p90_s=float(np.percentile(outside, 90)) if len(outside) else math.nan,
        other_jobs=int(len(other)), other_jobs_by_kind=json.dumps(kinds, sort_keys=True),
        other_jobs_s=other_s, bound_s=target_ratio * floor + other_s,
        ratio=(float(wall_s) - other_s) / floor if floor > 0 else math.nan,
        target_met=bool(float(wall_s) <= target_ratio * floor + other_s))])


def study_wall_markdown(table):
    """:func:`study_wall`'s one-row table as a two-column Markdown table (quantity, value)."""
    from umbrella.bench.timing import md_table

    t = table.drop(columns="command", errors="ignore").T.reset_index()
    t.columns = ["quantity", "value"]
    return md_table(t)


def timed_study(snakefile, cores=2, configfile=None, workdir=None, extra=(), target_ratio=1.5):
    """Run ``snakemake --cores CORES`` from empty in ``workdir`` (a temporary directory by
    default), time it and return :func:`study_wall` of it with the 1-minute load before
    and after and the command."""
    import contextlib

    with contextlib.ExitStack() as stack:
        work = Path(workdir) if workdir else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        work.mkdir(parents=True, exist_ok=True)
        if any(work.iterdir()):
            raise ValueError(f"{work} is not empty: the study must start from empty")
        cmd = [sys.executable, "-m", "snakemake", "-s", str(snakefile), "--cores", str(int(cores)),
               "--directory", str(work), "--quiet", "rules"]
        if configfile:
            cmd += ["--configfile", str(Path(configfile).resolve())]
        cmd += list(extra)
        load0 = os.getloadavg()[0]
        w0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - w0
        if p.returncode:
            raise RuntimeError(f"study failed ({' '.join(cmd)}): {(p.stdout + p.stderr)[-3000:]}")
        # a config's `workdir` key (config/converged.yaml) puts results/ one level down
        found = sorted(work.glob(f"**/{paths.RESULTS}/tables/runs.parquet"))
        if not found:
            raise RuntimeError(f"study finished but wrote no {paths.RESULTS}/tables/runs.parquet under {work}")
        out = study_wall(found[0].parents[2], wall, cores, target_ratio)
        out["load_1min_before"], out["load_1min_after"] = load0, os.getloadavg()[0]
        out["command"] = " ".join(cmd)
        return out


def main(argv=None):
    import argparse

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["study"]:
        return _main_study(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", required=True, help="a cut mesh's .points.parquet (its springs/triangles beside it)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dry-run-jobs", type=int, default=0, help="also time a dry run of this many relaxations")
    ap.add_argument("--snakefile", default=str(Path(__file__).resolve().parents[3] / "Snakefile"))
    ap.add_argument("--out", help="Parquet file for the per-call table (the dry run beside it)")
    a = ap.parse_args(argv)
    from umbrella.study.meshio import atomic_write_parquet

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


def _main_study(argv):
    import argparse

    ap = argparse.ArgumentParser(prog="python -m umbrella.bench.overhead study",
                                 description="time a whole study from empty against its solve floor")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--configfile", help="the study's config (default: the shipped paper study)")
    ap.add_argument("--workdir", help="where to run it (default: a temporary directory)")
    ap.add_argument("--snakefile", default=str(Path(__file__).resolve().parents[3] / "Snakefile"))
    ap.add_argument("--out", help="Parquet file for the one-row table")
    a = ap.parse_args(argv)
    out = timed_study(a.snakefile, a.cores, a.configfile, a.workdir)
    print(out.drop(columns=["command"]).T.to_string(header=False))
    if a.out:
        from umbrella.study.meshio import atomic_write_parquet

        atomic_write_parquet(out, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
