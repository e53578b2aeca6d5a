"""The relaxation job as a command, run by a warm worker when one is up.

    python -m umbrella.relax_cli PARAMS_JSON results/runs/<RUN>.row.parquet [FRAMES_FILE]

does exactly what the ``script:`` job did (:func:`umbrella.jobs.relax_job`):
the row file names the run, and its mesh, positions file and log are the
templates of :mod:`umbrella.paths`, as in the rule.  PARAMS_JSON holds the
scene, relax and metrics settings and the config hash.
Why a command and a worker: a fresh Python that imports numpy, scipy.sparse
and pyarrow costs >= 0.5 s CPU here before any work (pandas another 0.4 s),
which was 60 % of the shipped study's job time.  So the command first asks a
*warm worker* -- a process of the same interpreter that has imported
everything once -- to ``fork()`` a child that runs the job with the
command's working directory, environment and stdin/stdout/stderr (passed
over a Unix socket), and exits with the child's exit status.  The command
itself imports only the standard library (~30 ms).

* No worker yet (the first job of a run): the command starts one in the
  background and runs its own job in-process, as before.  Several starting
  at once is harmless: a worker holds an ``flock`` for its socket, the
  others exit.
* One worker per (interpreter, umbrella source directory, newest mtime of
  its ``.py`` files, BLAS thread settings): editing the code starts a new
  worker for new jobs; the old one leaves after ``IDLE_S`` seconds idle.
* The command dies (Snakemake cancels the job, Ctrl-C): the worker sees the
  socket close and SIGKILLs the child; outputs are written atomically, so
  nothing half-written is left.
* Before forking a job, the worker reads the job's mesh and builds its Hessian
  pattern and Cholesky analysis, once per mesh (:mod:`umbrella.structure_cache`,
  keyed by the mesh files' identity and the arrays' content); the child inherits
  them, which saves a 2,000-point job ~0.1 s of its ~0.7 s.
* In-process always when ``UMBRELLA_WARM=0`` or inside a SLURM job (the
  allocation ends when its job does, so a worker there would die under the
  next job).

The job's CPU time and peak RSS are written to its log (a forked child is
not a descendant of the command, so the ``benchmark:`` TSV's cpu_time and
max_rss are the command's own; its wall time ``s`` is the job's).
"""

from __future__ import annotations

import json
import os
import socket
import struct
import sys

IDLE_S = 30.0
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
USAGE = "usage: python -m umbrella.relax_cli PARAMS_JSON RUN_ROW_FILE [FRAMES_FILE]"


class _NS:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def job_spec(argv):
    """The ``snakemake``-like object :func:`umbrella.jobs.relax_job` reads, from the command line.

    The row file names the run (:func:`umbrella.paths.parse_run_file`); its
    mesh, positions file and log follow from the same templates the rule uses.
    """
    from . import paths

    if len(argv) not in (2, 3):
        raise SystemExit(f"{USAGE}\ngot {len(argv)} arguments: {argv}")
    params, row = argv[:2]
    try:
        par = json.loads(params)
        scene, relax, metrics, config_hash = (par[k] for k in ("scene", "relax", "metrics", "config_hash"))
    except (ValueError, KeyError, TypeError) as err:
        raise SystemExit(f"PARAMS_JSON must be a JSON object with scene, relax, metrics, config_hash: "
                         f"{err}") from None
    try:
        key, kind = paths.parse_run_file(row)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    if kind != "row":
        raise SystemExit(f"ROW must be a run's .row.parquet file, got {row}")
    root = row[: row.index(paths.run_file(key, "row"))]  # "" for the usual relative paths
    out = dict(row=row, positions=root + paths.run_file(key, "positions"))
    if len(argv) == 3:
        out["frames"] = argv[2]
    return _NS(input=_NS(points=root + paths.mesh_files(key)["points"]), output=_NS(**out),
               log=[root + paths.run_log_file(key)], wildcards=_NS(**key),
               params=_NS(scene=scene, relax=relax, metrics=metrics, config_hash=config_hash))


def run_job(argv, warm=False):
    """Run the job in this process; its log ends with the process's CPU time and peak RSS."""
    import resource
    import time

    t0 = time.process_time()
    smk = job_spec(argv)
    from . import structure_cache
    from .jobs import open_log

    kept0 = structure_cache.stats()
    with open_log(smk.log[0]) as log:
        log(f"job process {os.getpid()} ({'forked by the warm worker' if warm else 'in-process'})")
        from .jobs import relax_job

        relax_job(smk, log)
        if structure_cache.enabled():
            kept = structure_cache.stats()
            log(f"mesh structure: {kept['hits'] - kept0['hits']} parts kept by the warm worker, "
                f"{kept['builds'] - kept0['builds']} built here")
        ru = resource.getrusage(resource.RUSAGE_SELF)
        log(f"job process: {time.process_time() - t0:.3f} s CPU in the job, "
            f"{ru.ru_utime + ru.ru_stime:.3f} s CPU in the process, max RSS {ru.ru_maxrss / 1024:.0f} MB")
    return 0


# ----------------------------------------------------------------------------- worker identity

def _source_dir():
    return os.path.dirname(os.path.abspath(__file__))


def worker_key(env=None):
    """Socket path of the worker that may run jobs for this interpreter, code and thread settings."""
    import hashlib

    env = os.environ if env is None else env
    src = _source_dir()
    stamp = max((e.stat().st_mtime_ns for e in os.scandir(src) if e.name.endswith(".py")), default=0)
    ident = json.dumps([sys.executable, src, stamp, [env.get(v) for v in THREAD_VARS],
                        env.get("PYTHONPATH")])
    digest = hashlib.sha1(ident.encode()).hexdigest()[:16]
    base = env.get("UMBRELLA_WARM_DIR") or "/tmp"
    return os.path.join(base, f"umbrella-relax-{os.getuid()}-{digest}.sock")


def warm_enabled(env=None):
    env = os.environ if env is None else env
    return env.get("UMBRELLA_WARM", "1") != "0" and "SLURM_JOB_ID" not in env


# ----------------------------------------------------------------------------- client

def _send(sock, payload, fds):
    data = json.dumps(payload).encode()
    msg = struct.pack("!Q", len(data)) + data
    socket.send_fds(sock, [msg[:65536]], fds)
    if len(msg) > 65536:
        sock.sendall(msg[65536:])


def _spawn_worker(path):
    import subprocess

    err = open(path + ".log", "ab")
    subprocess.Popen([sys.executable, "-m", "umbrella.relax_cli", "--serve", path],
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                     start_new_session=True, close_fds=True, cwd="/")
    err.close()


def via_worker(argv, path=None):
    """Exit status of the job run by the warm worker, or None when there is none (one is started)."""
    path = path or worker_key()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(path)
    except OSError:
        s.close()
        _spawn_worker(path)
        return None
    with s:
        _send(s, dict(argv=list(argv), cwd=os.getcwd(), env=dict(os.environ)), [0, 1, 2])
        reply = b""
        while chunk := s.recv(4096):
            reply += chunk
    try:
        return int(json.loads(reply)["code"])
    except (ValueError, KeyError, TypeError):
        print("umbrella.relax_cli: the warm worker ended without an exit status", file=sys.stderr)
        return 1


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--serve"] and len(argv) == 2:
        return serve(argv[1])
    if warm_enabled():
        code = via_worker(argv)
        if code is not None:
            return code
    return run_job(argv)


# ----------------------------------------------------------------------------- worker

def _recv_request(conn):
    msg, fds, _flags, _addr = socket.recv_fds(conn, 65536, 3)
    if len(msg) < 8:
        raise ConnectionError("short request")
    (n,) = struct.unpack("!Q", msg[:8])
    data = msg[8:]
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("request cut short")
        data += chunk
    return json.loads(data), fds


def _child(req, fds, close):
    """In the forked child: become the command's process and run its job."""
    import signal
    import traceback

    code = 1
    try:
        for fd in close:
            os.close(fd)
        for i, fd in enumerate(fds[:3]):
            os.dup2(fd, i)
            os.close(fd)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        sys.argv = [__file__, *req["argv"]]
        from . import structure_cache

        structure_cache.freeze()  # the worker's copy is found; this one job adds nothing to it
        code = run_job(req["argv"], warm=True)
    except SystemExit as err:
        if not isinstance(err.code, int):
            print(err.code, file=sys.stderr)
        code = err.code if isinstance(err.code, int) else 1
    except BaseException:  # noqa: BLE001 - the command gets a failure status and the traceback
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _preload():
    """What the worker imports once: everything a relaxation job loads (static imports:
    no module name comes from outside)."""
    import numpy  # noqa: F401
    import pandas  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.sparse  # noqa: F401
    import scipy.sparse.csgraph  # noqa: F401
    import scipy.sparse.linalg  # noqa: F401
    import scipy.spatial  # noqa: F401

    from . import cholesky, effects, jobs, meshio, metrics, run, solvers, structure_cache, tables  # noqa: F401


def _prime(req):
    """Before a job is forked: read its mesh and build what its runs compute from the mesh
    alone, once per mesh (:func:`umbrella.run.prime_structure`); the forked job inherits them.
    Any problem is left to the job, which reports it in its own log."""
    try:
        smk = job_spec(req["argv"])
    except SystemExit:  # a malformed command line: the job says so
        return
    try:
        from .jobs import mesh_prefix
        from .meshio import load_mesh_kept
        from .run import prime_structure

        prime_structure(load_mesh_kept(os.path.join(req["cwd"], mesh_prefix(smk.input.points))),
                        smk.params.scene)
    except Exception as err:  # noqa: BLE001 - the job meets the same error and reports it
        # (the worker's stderr is SOCK.log: a priming bug shows there, not as a slower job only)
        print(f"umbrella.relax_cli worker: priming {req['argv'][1:2]} failed: {type(err).__name__}: {err}",
              file=sys.stderr, flush=True)


def _stop(*_):
    raise SystemExit(0)


def serve(path):
    """The warm worker: import once, fork a child per job, leave after IDLE_S idle seconds."""
    import contextlib
    import fcntl
    import selectors
    import signal

    if path != worker_key():
        return 0  # this interpreter would not run the code the command asked for
    lock = open(path + ".lock", "a+")  # not "w": that would blank the holder's pid
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return 0  # another worker has this socket
    lock.truncate(0)
    lock.write(f"{os.getpid()}\n")  # who serves this socket (tests stop it by this pid)
    lock.flush()
    for v in THREAD_VARS:  # before numpy loads: the BLAS thread pool is sized once
        os.environ.setdefault(v, "1")
    _preload()
    from . import structure_cache

    structure_cache.enable()  # meshes, Hessian patterns, Cholesky analyses: once per mesh
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    os.chmod(path, 0o600)  # only this user's commands may hand it jobs
    listener.listen(64)
    signal.signal(signal.SIGTERM, _stop)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, ("accept", None))
    jobs = {}  # pid -> (conn, pidfd)

    def forget(f):
        with contextlib.suppress(KeyError, ValueError):
            sel.unregister(f)

    try:
        while True:
            events = sel.select(timeout=IDLE_S)
            if not events and not jobs:
                break
            for key, _ in events:
                what, pid = key.data
                if what == "accept":
                    conn, _ = listener.accept()
                    try:
                        req, fds = _recv_request(conn)
                    except (OSError, ValueError, ConnectionError):
                        conn.close()
                        continue
                    _prime(req)
                    pid = os.fork()
                    if pid == 0:
                        _child(req, fds, [listener.fileno(), conn.fileno(), lock.fileno(),
                                          *(c.fileno() for c, _ in jobs.values()),
                                          *(p for _, p in jobs.values())])
                    for fd in fds:
                        os.close(fd)
                    pidfd = os.pidfd_open(pid)
                    jobs[pid] = (conn, pidfd)
                    sel.register(pidfd, selectors.EVENT_READ, ("exit", pid))
                    sel.register(conn, selectors.EVENT_READ, ("hangup", pid))
                elif what == "exit":
                    conn, pidfd = jobs.pop(pid)
                    _, status, _ = os.wait4(pid, 0)
                    forget(pidfd)
                    forget(conn)
                    os.close(pidfd)
                    with contextlib.suppress(OSError):
                        conn.sendall(json.dumps(dict(code=os.waitstatus_to_exitcode(status))).encode())
                    conn.close()
                elif what == "hangup" and pid in jobs:
                    # the command went away (job cancelled): its child must not run on
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                    forget(jobs[pid][0])
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        listener.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
