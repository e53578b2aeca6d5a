"""Nothing is lost: atomic outputs, interrupt-and-resume, determinism.

* Every output is written atomically (temporary name in the same directory,
  then ``os.replace``): an exception during a write leaves no file under the
  final name (and an older file there untouched).
* The real pipeline (``snakemake --directory TMP --configfile CFG`` from the
  repository root) on a tiny study: interrupted mid-sweep with SIGINT to its
  process group, then rerun, it gives a runs.parquet identical (timing
  columns aside) to an uninterrupted run, and keeps the runs finished before
  the interrupt; the same study from scratch with ``--cores 1`` and
  ``--cores 2`` gives identical tables.

The tiny study: 200 points per surface, one 60 deg linear cut, four runs,
figures off -- about ten jobs.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from umbrella.pipeline import jobs
from umbrella.study import meshio as IO
from umbrella.study.tables import RUN_COLUMNS, TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))

TINY = {
    "mesh": {"points_per_surface": 200},
    "sweeps": {"tiny": {"cut": "linear", "angle": [60], "p": [1.0, 2.0],
                        "lambda0": [0.8, 0.85], "lambdaR": [0.95]}},
    "figures": {k: None for k in ("contractile", "extensile", "spiral", "linear15", "linear45",
                                  "angles")},
}
N_RUNS = 4


# ----------------------------------------------------------------------------- atomic writes

class Boom(RuntimeError):
    pass


def _failing_write_table(real):
    def write_table(table, where, *a, **kw):
        real(table, where, *a, **kw)          # the bytes are written ...
        raise Boom("disk full")               # ... then the write fails
    return write_table


def _leftovers(d):
    return sorted(p.name for p in Path(d).iterdir())


@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_atomic_write_leaves_nothing_on_error(tmp_path, monkeypatch, exc):
    real = pq.write_table

    def fail(table, where, *a, **kw):
        real(table, where, *a, **kw)
        raise exc("interrupted")

    monkeypatch.setattr(IO.pq, "write_table", fail)
    with pytest.raises(exc):
        IO.atomic_write_parquet(pd.DataFrame({"a": [1, 2]}), tmp_path / "out.parquet")
    assert _leftovers(tmp_path) == []          # neither the final name nor a temporary


def test_atomic_write_keeps_old_file_on_error(tmp_path, monkeypatch):
    out = tmp_path / "out.parquet"
    IO.atomic_write_parquet(pd.DataFrame({"a": [1]}), out)
    monkeypatch.setattr(IO.pq, "write_table", _failing_write_table(pq.write_table))
    with pytest.raises(Boom):
        IO.atomic_write_parquet(pd.DataFrame({"a": [2, 3]}), out)
    assert list(pd.read_parquet(out)["a"]) == [1]
    assert _leftovers(tmp_path) == ["out.parquet"]


def test_atomic_write_unserialisable_meta(tmp_path):
    with pytest.raises(TypeError, match="not JSON-serialisable"):
        IO.atomic_write_parquet(pd.DataFrame({"a": [1]}), tmp_path / "o.parquet", {"k": object()})
    assert _leftovers(tmp_path) == []


def test_save_mesh_failure_leaves_no_loadable_mesh(tmp_path, monkeypatch, small_linear30):
    """The points file (which carries meta) is written last: a failure before it
    leaves no mesh that load_mesh would accept."""
    real = pq.write_table
    calls = []

    def fail_on_points(table, where, *a, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise Boom("killed")
        real(table, where, *a, **kw)

    monkeypatch.setattr(IO.pq, "write_table", fail_on_points)
    with pytest.raises(Boom):
        IO.save_mesh(small_linear30, tmp_path / "mesh0")
    assert not (tmp_path / "mesh0.points.parquet").exists()
    assert not any(n.endswith(".tmp") for n in _leftovers(tmp_path))
    with pytest.raises(ValueError, match="points.parquet: file not found"):
        IO.load_mesh(tmp_path / "mesh0")


class _NS:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_relax_job_failure_writes_no_outputs(tmp_path, monkeypatch, small_linear30):
    import umbrella.study.run as R

    IO.save_mesh(small_linear30, tmp_path / "mesh0")

    def boom(*a, **kw):
        raise Boom("solver crashed")

    monkeypatch.setattr(R.RunSpec, "run", boom)
    out = _NS(row=str(tmp_path / "r.row.parquet"), positions=str(tmp_path / "r.positions.parquet"))
    smk = _NS(input=_NS(points=str(tmp_path / "mesh0.points.parquet")), output=out,
              wildcards=_NS(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.8",
                            lambdaR="0.9", p="1"),
              params=_NS(scene={}, relax={"solver": "newton"}, metrics={}, config_hash="x"))
    with pytest.raises(Boom):
        with jobs.open_log(tmp_path / "job.log") as log:
            jobs.relax_job(smk, log)
    assert not Path(out.row).exists() and not Path(out.positions).exists()
    assert "ERROR: Boom: solver crashed" in (tmp_path / "job.log").read_text()


def test_gather_rows_failure_writes_no_table(tmp_path, monkeypatch):
    from umbrella.study.tables import row_table

    rows = []
    for i in range(2):
        p = tmp_path / f"{i}.row.parquet"
        IO.atomic_write_parquet(row_table({"scene": "baseline", "mesh": i}), p)
        rows.append(p)
    monkeypatch.setattr(IO.pq, "write_table", _failing_write_table(pq.write_table))
    with pytest.raises(Boom):
        jobs.gather_rows(rows, tmp_path / "runs.parquet")
    assert not (tmp_path / "runs.parquet").exists()
    assert not any(n.endswith(".tmp") for n in _leftovers(tmp_path))


def _code(path):
    return "\n".join(line.split("#", 1)[0] for line in path.read_text().splitlines())


WRITE = re.compile(r"\.to_parquet\(|write_table\(|\.to_csv\(|np\.save|write_text\(|"
                   r"write_bytes\(|open\([^)]*['\"][wa]b?['\"]|\.savefig\(|\.save\(|\.write_ply|"
                   r"write_triangle_mesh")
PKG = ROOT / "workflow" / "umbrella"


def _figure_or_bench_writer(p):
    """The figure and benchmark layers (and the benchmark summary script) write their own files."""
    return p.is_relative_to(PKG / "figures") or p.is_relative_to(PKG / "bench") or p.name == "bench_summary.py"


def _writer_files():
    return sorted((ROOT / "workflow" / "umbrella").rglob("*.py")) + \
        sorted((ROOT / "workflow" / "scripts").glob("*.py"))


# direct writes that are right where they are
ALLOWED_WRITES = {("jobs.py", 'open(path, "w")'),     # job logs are streamed on purpose
                  ("overhead.py", "cfgfile.write_text("),   # a config in a TemporaryDirectory
                  ("overhead.py", "floor_snakefile.write_text(")}   # a Snakefile in one


def _allowed(p, line):
    return any(p.name == f and s in line for f, s in ALLOWED_WRITES)


def test_only_atomic_writers():
    """Outside meshio's atomic helper (and job logs) nothing in the package or scripts
    writes a file directly.  (Figures: see test_figure_save_is_atomic.)"""
    hits = []
    for p in _writer_files():
        if p.name in ("atomic.py", "meshio.py") or _figure_or_bench_writer(p):
            continue
        for i, line in enumerate(_code(p).splitlines(), 1):
            m = WRITE.search(line)
            if m and not _allowed(p, line):
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "non-atomic writes:\n" + "\n".join(hits)


def test_figure_and_benchmark_writers_are_atomic():
    """Same rule for the figure and benchmark modules: a direct write must go to a
    temporary name (then os.replace)."""
    hits = []
    for p in _writer_files():
        if not _figure_or_bench_writer(p):
            continue
        for i, line in enumerate(_code(p).splitlines(), 1):
            if WRITE.search(line) and "tmp" not in line and not _allowed(p, line):
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "non-atomic writes:\n" + "\n".join(hits)


def test_figure_save_is_atomic(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure
    import matplotlib.pyplot as plt

    from umbrella import figures as plots

    real = matplotlib.figure.Figure.savefig

    def fail_pdf(self, fname, *a, **kw):
        real(self, fname, *a, **kw)
        if str(getattr(fname, "name", fname)).endswith(".pdf") or kw.get("format") == "pdf":
            raise Boom("killed while writing the PDF")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", fail_pdf)
    fig = plt.figure()
    with pytest.raises(Boom):
        plots.save(fig, tmp_path / "f.png", tmp_path / "f.pdf")
    plt.close("all")
    assert not (tmp_path / "f.pdf").exists()


# ----------------------------------------------------------------------------- relaxation command

RUN_KEY = dict(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.8", lambdaR="0.95", p="1")


def test_run_paths_round_trip():
    """A run file names its run: parse_run_file inverts run_file, for every kind and under any
    root, and the rule templates give the same paths as the functions of a key."""
    from umbrella.study import paths

    keys = [RUN_KEY, dict(RUN_KEY, scene="pinned_apex", cut="spiral", angle="240", mesh="2",
                          lambda0="1.175", lambdaR="0.925", p="0.5")]
    for key in keys:
        for kind in ("row", "positions", "frames"):
            f = paths.run_file(key, kind)
            assert f == paths.run_output(kind).format(**key)
            assert paths.parse_run_file(f) == (key, kind)
            assert paths.parse_run_file("/tmp/x/" + f) == (key, kind)
        assert paths.mesh_prefix_of(paths.mesh_files(key)["points"]) == paths.mesh_prefix(key)
    for bad in ("results/runs/baseline/linear_30/l0_0.8_lR_0.95_p_1.row.parquet", "x.row.parquet"):
        with pytest.raises(ValueError, match="not a run file"):
            paths.parse_run_file(bad)


def test_fixed_signature_is_the_functions_own():
    """What Snakemake asks of a params function (inspect.signature) is answered from the
    stored signature, which is the function's own."""
    import inspect

    from umbrella.pipeline.rulefuncs import fixed_signature

    def g(wildcards, input, attempt=1):
        return attempt

    assert fixed_signature(g).__signature__ == inspect.signature(g, follow_wrapped=False)
    assert list(inspect.signature(g).parameters) == ["wildcards", "input", "attempt"]


def test_lighter_gc_walks_the_parsed_workflow_no_more_and_still_frees_new_cycles():
    """``lighter_gc`` (end of the Snakefile): what exists then is frozen, full collections come
    ``full_every`` middle-generation collections apart, and a reference cycle made afterwards
    is still freed by an ordinary young collection."""
    import gc
    import weakref

    from umbrella.pipeline.rulefuncs import lighter_gc

    class Node:
        pass

    before = gc.get_threshold()
    try:
        kept = Node()
        lighter_gc(full_every=77)
        assert gc.get_freeze_count() > 0 and gc.get_threshold() == (before[0], before[1], 77)
        assert not any(o is kept for o in gc.get_objects()), "a frozen object is still walked"
        a, b = Node(), Node()
        a.other, b.other = b, a  # a cycle: only the collector frees it
        gone = weakref.ref(a)
        del a, b
        gc.collect(0)
        assert gone() is None, "a new reference cycle survived a young collection"
    finally:
        gc.unfreeze()
        gc.set_threshold(*before)


def _command_setup(root, mesh, relax=None):
    from umbrella.study import paths

    IO.save_mesh(mesh, root / paths.mesh_prefix(RUN_KEY))
    params = dict(scene={}, relax=relax or {"solver": "newton", "force_tol": 1e-6},
                  metrics={"tip_z": [0.02, 0.3]}, config_hash="test")
    (root / paths.run_log_file(RUN_KEY)).parent.mkdir(parents=True, exist_ok=True)
    return [sys.executable, "-m", "umbrella.pipeline.relax_cli", json_dumps(params), paths.run_file(RUN_KEY, "row")]


def json_dumps(d):
    import json

    return json.dumps(d)


def _worker_env(tmp_path, warm):
    # one BLAS thread, as Snakemake sets for a threads: 1 job (threaded BLAS rounds differently)
    from umbrella.pipeline.relax_cli import ENV, THREAD_VARS

    env = dict(os.environ, UMBRELLA_WARM="1" if warm else "0", **{v: "1" for v in THREAD_VARS})
    env.pop("SLURM_JOB_ID", None)
    env.pop(ENV, None)
    return env


_WORKERS = []


def _stop_worker(env):
    while _WORKERS:
        _WORKERS.pop().stop()


def _start_worker(env, root, mesh):
    """A warm worker (as the Snakefile's onstart starts one), listening, its address in ``env``:
    ``(root, the job's command)``."""
    from umbrella.pipeline.relax_cli import Worker

    cmd = _command_setup(root, mesh)
    worker = Worker(env=env)
    _WORKERS.append(worker)
    env.update(worker.start())
    assert worker.wait_ready(120), "the warm worker did not start"
    return root, cmd


def _job_outputs(root):
    from umbrella.study import paths

    row = pd.read_parquet(root / paths.run_file(RUN_KEY, "row")).drop(columns=list(TIMING_COLUMNS))
    pos = pd.read_parquet(root / paths.run_file(RUN_KEY, "positions"))
    log = (root / paths.run_log_file(RUN_KEY)).read_text()
    return row, pos, log


def _check_job_benchmark(root, log):
    """The run's benchmark TSV is Snakemake's format and measures the process that relaxed: its
    CPU time and peak RSS are the ones that process wrote in the job's log (in warm mode the
    forked child's, not the command's ~0.02 s and ~15 MB)."""
    from snakemake.benchmark import BenchmarkRecord

    from umbrella.study import paths

    tsv = pd.read_csv(root / paths.run_benchmark_file(RUN_KEY), sep="\t")
    assert list(tsv.columns) == BenchmarkRecord.get_header() and len(tsv) == 1
    cpu, rss = re.search(r"job process: [\d.]+ s CPU in the job, ([\d.]+) s CPU in the process, "
                         r"max RSS (\d+) MB", log).groups()
    assert float(cpu) - 0.01 <= tsv["cpu_time"][0] <= float(cpu) + 0.5
    assert abs(tsv["max_rss"][0] - float(rss)) <= 2.0
    assert tsv["s"][0] >= tsv["cpu_time"][0] - 0.02  # one thread: no more CPU than wall time


def test_relax_command_same_outputs_in_process_and_warm(tmp_path, small_linear30):
    """The command run in-process (UMBRELLA_WARM=0), warm but with no worker (in-process: the
    first jobs of a run, before the worker listens) and by the warm worker's forked child writes
    identical rows (timings aside) and bit-identical final positions; each log says which
    process ran it, and each benchmark TSV measures that process."""
    results = {}
    env = _worker_env(tmp_path, True)
    try:
        for mode, warm in (("cold", False), ("first", True), ("forked", True)):
            root = tmp_path / mode
            cmd = _command_setup(root, small_linear30)
            run_env = _worker_env(tmp_path, warm)
            if mode == "forked":
                _start_worker(env, root, small_linear30)
                run_env = env
            p = subprocess.run(cmd, cwd=root, env=run_env, capture_output=True,
                               text=True, timeout=300)
            assert p.returncode == 0, p.stdout + p.stderr
            results[mode] = _job_outputs(root)
            _check_job_benchmark(root, results[mode][2])
    finally:
        _stop_worker(env)
    assert "(in-process)" in results["cold"][2] and "(in-process)" in results["first"][2]
    assert "(forked by the warm worker)" in results["forked"][2]
    # the worker read the mesh and built its pattern and analysis before it forked the job
    assert "mesh structure: 3 parts kept by the warm worker, 0 built here" in results["forked"][2]
    for mode in ("first", "forked"):
        pd.testing.assert_frame_equal(results[mode][0], results["cold"][0], check_exact=True)
        np.testing.assert_array_equal(results[mode][1].to_numpy(), results["cold"][1].to_numpy())
    assert results["cold"][0]["converged"].all()


def test_warm_worker_reads_a_rewritten_mesh_again(tmp_path, small_linear30):
    """The worker keeps a mesh by its files' identity: after the mesh is written again (other
    points, same path) the next job through the worker computes from the new mesh, exactly as
    a fresh in-process job on it does."""
    moved = dict(small_linear30, points=small_linear30["points"].assign(z=small_linear30["points"]["z"] * 1.05))
    env = _worker_env(tmp_path, True)
    try:
        root, cmd = _start_worker(env, tmp_path / "w", small_linear30)
        assert subprocess.run(cmd, cwd=root, env=env, capture_output=True, timeout=300).returncode == 0
        _command_setup(root, moved)  # same paths, new files
        p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        warm = _job_outputs(root)
    finally:
        _stop_worker(env)
    assert "(forked by the warm worker)" in warm[2]
    cold_root = tmp_path / "cold"
    p = subprocess.run(_command_setup(cold_root, moved), cwd=cold_root, env=_worker_env(tmp_path, False),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    cold = _job_outputs(cold_root)
    pd.testing.assert_frame_equal(warm[0], cold[0], check_exact=True)
    np.testing.assert_array_equal(warm[1].to_numpy(), cold[1].to_numpy())


def test_relax_command_failure_status_and_cancel(tmp_path, small_linear30):
    """Through the warm worker a failing job exits non-zero with its error in the log, and a
    cancelled command (SIGTERM, as Snakemake cancels a job) takes its forked child with it
    before it writes anything."""
    from umbrella.study import paths

    env = _worker_env(tmp_path, True)
    try:
        root, cmd = _start_worker(env, tmp_path / "w", small_linear30)
        bad = cmd[:-1] + [paths.run_file(dict(RUN_KEY, mesh="7"), "row")]  # no such mesh
        (root / paths.run_log_file(dict(RUN_KEY, mesh="7"))).parent.mkdir(parents=True, exist_ok=True)
        p = subprocess.run(bad, cwd=root, env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode != 0
        assert "forked by the warm worker" in (root / paths.run_log_file(dict(RUN_KEY, mesh="7"))).read_text()
        assert "ERROR" in (root / paths.run_log_file(dict(RUN_KEY, mesh="7"))).read_text()

        slow = _command_setup(tmp_path / "slow", small_linear30,
                              relax={"solver": "overdamped", "dt": 1e-6, "max_steps": 10 ** 9,
                                     "force_tol": 1e-12, "log_every": 10 ** 9})
        log = tmp_path / "slow" / paths.run_log_file(RUN_KEY)
        proc = subprocess.Popen(slow, cwd=tmp_path / "slow", env=env)
        t0 = time.monotonic()
        while not (log.is_file() and "job process" in log.read_text()):
            assert time.monotonic() - t0 < 120 and proc.poll() is None, "the slow job did not start"
            time.sleep(0.05)
        child = int(re.search(r"job process (\d+) \(forked", log.read_text()).group(1))
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        t0 = time.monotonic()
        while True:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            assert time.monotonic() - t0 < 30, "the forked job outlived its cancelled command"
            time.sleep(0.05)
        assert not (tmp_path / "slow" / paths.run_file(RUN_KEY, "row")).exists()
    finally:
        _stop_worker(env)


# ----------------------------------------------------------------------------- the pipeline

RUNS_TABLE = "results/tables/runs.parquet"


def _cmd(workdir, cfgfile, cores, *targets):
    # targets first: --configfile takes several values
    return [SNAKEMAKE, *targets, "--cores", str(cores), "--directory", str(workdir),
            "--configfile", str(cfgfile)]


def _run(workdir, cfgfile, cores, *targets):
    p = subprocess.run(_cmd(workdir, cfgfile, cores, *targets), cwd=ROOT, capture_output=True,
                       text=True, timeout=400)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    return p


def _table(workdir):
    df = pd.read_parquet(Path(workdir) / "results" / "tables" / "runs.parquet")
    assert list(df.columns) == list(RUN_COLUMNS)
    return df.drop(columns=list(TIMING_COLUMNS))


def _rows(workdir):
    return sorted((Path(workdir) / "results" / "runs").rglob("*.row.parquet"))


@pytest.fixture(scope="module")
def cfgfile(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    p.write_text(yaml.safe_dump(TINY))
    return p


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, cfgfile):
    """The tiny study from scratch, --cores 1, never interrupted."""
    had_results = (ROOT / "results").exists()
    work = tmp_path_factory.mktemp("a") / "work"
    _run(work, cfgfile, 1)
    if not had_results:
        assert not (ROOT / "results").exists(), "the run wrote into the repository"
    return work


def test_uninterrupted_tables(uninterrupted):
    df = _table(uninterrupted)
    assert len(df) == N_RUNS
    assert df["converged"].all(), df["message"].tolist()
    assert df["config_hash"].nunique() == 1
    # messages hold no timings (else they would need excluding from comparisons)
    assert not any(re.search(r"\d\s*s\b|seconds", m) for m in df["message"]), df["message"].tolist()
    for name in ("summary", "closure_fit"):
        assert (uninterrupted / "results" / "tables" / f"{name}.parquet").is_file()
    files = [p for p in uninterrupted.rglob("*") if p.is_file()]
    assert all(uninterrupted in p.parents for p in files)
    assert not [p for p in files if p.name.endswith(".tmp")]


def test_same_tables_with_two_cores(uninterrupted, cfgfile, tmp_path):
    work = tmp_path / "work"
    _run(work, cfgfile, 2)
    pd.testing.assert_frame_equal(_table(work), _table(uninterrupted), check_exact=True)
    for name in ("summary", "closure_fit"):
        a = pd.read_parquet(uninterrupted / "results" / "tables" / f"{name}.parquet")
        b = pd.read_parquet(work / "results" / "tables" / f"{name}.parquet")
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    # final states are bit-identical too
    for p in (uninterrupted / "results" / "runs").rglob("*.positions.parquet"):
        q = work / p.relative_to(uninterrupted)
        np.testing.assert_array_equal(pd.read_parquet(p).to_numpy(), pd.read_parquet(q).to_numpy())


def _interrupted_run(work, cfgfile):
    """Start the tiny sweep, SIGINT its process group once two run rows exist; ``(returncode, output)``."""
    # SIGINT back to its default in the child: a test run started in the
    # background by a non-interactive shell inherits SIGINT ignored, and
    # Snakemake would then never see the interrupt
    proc = subprocess.Popen(_cmd(work, cfgfile, 1, RUNS_TABLE), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    out = ""
    try:
        t0 = time.monotonic()
        while len(_rows(work)) < 2:            # the first run is certainly finished
            assert proc.poll() is None, "pipeline ended before it could be interrupted:\n" + \
                proc.stdout.read()[-3000:]
            assert time.monotonic() - t0 < 300, "no run rows after 300 s"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, out or ""


def test_interrupt_and_resume(uninterrupted, cfgfile, tmp_path):
    # the relaxations take ~1 s: on a busy machine the sweep can finish before
    # the interrupt lands; that is retried (a clean exit must then have the table)
    for attempt in range(3):
        work = tmp_path / f"work{attempt}"
        rc, out = _interrupted_run(work, cfgfile)
        if rc != 0:
            break
        assert (work / RUNS_TABLE).is_file(), "clean exit without the runs table:\n" + out[-3000:]
    else:
        pytest.fail("the sweep finished before the interrupt took effect, 3 times:\n" + out[-3000:])
    tables = work / "results" / "tables" / "runs.parquet"
    assert not tables.exists(), "interrupted too late: the sweep had finished"
    # whatever is there under a final name is complete
    done = {}
    for p in (work / "results").rglob("*.parquet"):
        pq.read_table(p)
        if p.name.endswith(".row.parquet"):
            done[p] = p.stat().st_mtime_ns
    assert 1 <= len(done) < N_RUNS, sorted(done)
    assert not [p for p in (work / "results").rglob("*.tmp")], "temporary files left behind"

    p = _run(work, cfgfile, 2, RUNS_TABLE)
    pd.testing.assert_frame_equal(_table(work), _table(uninterrupted), check_exact=True)
    # the runs finished before the interrupt were kept, not recomputed
    kept = [q for q, m in done.items() if q.stat().st_mtime_ns == m]
    assert kept, "every run was recomputed after the interrupt:\n" + (p.stdout + p.stderr)[-3000:]
