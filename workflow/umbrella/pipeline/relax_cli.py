"""The relaxation job as a command, run by the run's warm worker when it has one.

    python -m umbrella.pipeline.relax_cli PARAMS_JSON results/runs/<RUN>.row.parquet [FRAMES_FILE]

does exactly what the ``script:`` job did (:func:`umbrella.pipeline.jobs.relax_job`):
the row file names the run, and its mesh, positions file and log are the
templates of :mod:`umbrella.study.paths`, as in the rule.  PARAMS_JSON holds the
scene, relax and metrics settings and the config hash.

Why a command and a worker: a fresh Python that imports numpy, scipy.sparse
and pyarrow costs >= 0.5 s CPU here before any work (pandas another 0.4 s),
which was 60 % of the shipped study's job time.  So the command first asks the
run's *warm worker* -- a process of the same interpreter that has imported
everything once -- to ``fork()`` a child that runs the job, and exits with the
child's exit status.  The command itself imports only the standard library
(~30 ms).

The worker belongs to one Snakemake invocation (:class:`Worker`):

* Started by the Snakefile's ``onstart`` hook (Snakemake calls it in its main
  process only, when jobs are to run: not in a dry run, not in the Snakemake
  processes of cluster or group jobs, which get ``--no-hooks``) and only for
  local execution without conda/containers; stopped by ``onsuccess`` /
  ``onerror`` (and when Snakemake's process ends any other way: the worker has
  ``PR_SET_PDEATHSIG``).  So it runs the run's interpreter and code, umask,
  limits and mount namespace.  Its stderr goes to Snakemake's log (start-up
  errors included); nothing of it is written anywhere else.
* Its socket is the only file: ``s`` in a fresh directory made by ``mkdtemp``
  (mode 0700, its owner and mode checked) in ``$XDG_RUNTIME_DIR`` when that is
  private to the user, else in the system temporary directory; the directory
  is removed with the worker.  The worker binds it by a relative name (from
  inside the directory) and the command connects through
  ``/proc/self/fd/N/s`` when the path is long, so the 107-byte limit of
  AF_UNIX paths never applies.
* Jobs find it through :data:`ENV` (socket path, the worker's pid, its
  interpreter, source directory, BLAS thread settings and SLURM job), which
  ``onstart`` puts into Snakemake's environment.  A command whose interpreter,
  code, thread settings or SLURM job differ runs in-process.
* Before it sends anything, the command checks the listening process with
  ``SO_PEERCRED``: same uid, and the pid of the worker this run started;
  anything else gets nothing (the job runs in-process, with a warning).  The
  worker in turn serves only connections of its own uid.
* The command hands over its stdin/stdout/stderr and working directory as file
  descriptors (the child ``fchdir``s: no path is looked up in the worker's
  file system), its environment, umask, resource limits, nice value and CPU
  affinity; the forked child takes them all, so it is the process a fresh
  command would have been.
* The child dies with the worker (``PR_SET_PDEATHSIG`` SIGKILL, set right after
  ``fork``, then ``getppid`` checked).  It writes its outputs under staged
  names beside the final ones (``.<name>.<tag>.tmp``); only the command, once
  the child exited 0, renames them into place (row last).  So a job that
  Snakemake reports failed -- the command killed or cancelled, the worker
  killed, OOM -- never leaves a row, however the race goes: the worker SIGKILLs
  the child of a command that went away and removes its staged files.
* Before forking a job, the worker reads the job's mesh and builds its Hessian
  pattern and Cholesky analysis, once per mesh (:mod:`umbrella.solve.structure_cache`,
  keyed by the mesh files' identity and the arrays' content); the child inherits
  them, which saves a 2,000-point job ~0.1 s of its ~0.7 s.
* A job that starts while the worker still imports (~2 s) waits for it, so every
  relaxation of a run is forked alike; if the worker has ended (killed, failed to
  start), the job runs in-process.  In-process always with ``UMBRELLA_WARM=0``, and
  whenever :data:`ENV` is unset (tests, jobs of a SLURM group job).

The job's CPU time and peak RSS are written to its log and to its benchmark TSV, which the
command writes itself (:func:`umbrella.pipeline.jobs.write_job_benchmark`): a forked child is
not a descendant of the command, so Snakemake's ``benchmark:`` would measure the command only.
"""

from __future__ import annotations

import json
import gc
import os
import socket
import struct
import sys

#: the environment variable naming the run's worker (JSON, set by :meth:`Worker.start`)
ENV = "UMBRELLA_WORKER"
THREAD_VARS = ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
SOCKET_NAME = "s"
START_WAIT_S = 60.0  # how long a job waits for the run's worker to finish importing
MAX_REQUEST = 16 << 20  # bytes: a job's argv and environment
PR_SET_PDEATHSIG = 1
USAGE = "usage: python -m umbrella.pipeline.relax_cli PARAMS_JSON RUN_ROW_FILE [FRAMES_FILE]"


def job_spec(argv):
    """The :class:`umbrella.pipeline.jobspec.RelaxJob` of a command line ``PARAMS_JSON ROW [FRAMES]``.

    The row file names the run (:func:`umbrella.study.paths.parse_run_file`); its
    mesh, positions file and log follow from the same templates the rule uses.
    """
    from umbrella.pipeline.jobspec import RelaxJob

    if len(argv) not in (2, 3):
        raise SystemExit(f"{USAGE}\ngot {len(argv)} arguments: {argv}")
    try:
        return RelaxJob.from_row(argv[1], argv[0], frames=argv[2] if len(argv) == 3 else None)
    except ValueError as err:
        raise SystemExit(str(err)) from None


def staged(path, tag):
    """Where a forked job writes the output ``path`` (renamed into place by the command)."""
    from umbrella.pipeline.jobspec import staged_name

    return staged_name(path, tag)


def _outputs(argv):
    """The job's output paths (final names; :func:`staged` gives each one's staged name), the
    row last (it says the run is done)."""
    return list(job_spec(argv).outputs().values())


def run_forked(argv, tag, cache):
    """The warm worker's forked child: run the job with its outputs at their :func:`staged`
    names (the command renames them) and the worker's ``cache``
    (:class:`umbrella.solve.structure_cache.StructureCache`)."""
    return _run(job_spec(argv).staged(tag), "forked by the warm worker", cache)


def _run(job, how, cache=None):
    """Relax ``job`` (a :class:`umbrella.pipeline.jobspec.RelaxJob`) here, with its own log."""
    import resource
    import time

    t0 = time.process_time()
    from umbrella.pipeline.jobs import open_log

    kept0 = cache.stats() if cache is not None else None
    with open_log(job.log) as log:
        log(f"job process {os.getpid()} ({how})")
        from umbrella.pipeline.jobs import relax_job

        relax_job(job, log, cache)
        if cache is not None:
            kept = cache.stats()
            log(f"mesh structure: {kept['hits'] - kept0['hits']} parts kept by the "
                f"{'warm worker' if how.startswith('forked') else 'batch process'}, "
                f"{kept['builds'] - kept0['builds']} built here")
        ru = resource.getrusage(resource.RUSAGE_SELF)
        log(f"job process: {time.process_time() - t0:.3f} s CPU in the job, "
            f"{ru.ru_utime + ru.ru_stime:.3f} s CPU in the process, max RSS {ru.ru_maxrss / 1024:.0f} MB")
    return 0


# ----------------------------------------------------------------------------- a batch of runs

BATCH_USAGE = "usage: python -m umbrella.pipeline.relax_cli --batch BATCH_LOG PARAMS_BY_SCENE_JSON ROW [ROW ...]"


def batch_jobs(params, rows):
    """The :class:`umbrella.pipeline.jobspec.RelaxJob` of each row file of a batch; ``params``: JSON of
    ``{scene: {scene, relax, metrics, config_hash, frames}}`` (``frames``: the scene's runs
    also write their relaxation path, as rule ``relax_trajectory``'s do)."""
    from umbrella.study import paths
    from umbrella.pipeline.jobspec import RelaxJob

    try:
        by_scene = json.loads(params)
    except ValueError as err:
        raise SystemExit(f"{BATCH_USAGE}\nPARAMS_BY_SCENE_JSON is not JSON: {err}") from None
    out = []
    for row in rows:
        try:
            key, kind = paths.parse_run_file(row)
            par = by_scene[key["scene"]]
            root = row[: row.index(paths.run_file(key, "row"))]
            frames = root + paths.run_file(key, "frames") if par.get("frames") else None
            out.append(RelaxJob.from_row(row, par, frames=frames))
        except (ValueError, KeyError, TypeError) as err:
            raise SystemExit(f"batch member {row}: {type(err).__name__}: {err}") from None
    return out


def _leftovers(jobs):
    """Staged outputs of earlier batches of ``jobs``' runs (``staged(p, "b…")``)."""
    import glob

    for job in jobs:
        for p in job.outputs().values():
            head, name = os.path.split(p)
            yield from glob.glob(os.path.join(glob.escape(head), f".{glob.escape(name)}.b*.tmp"))


def run_batch(argv):
    """Relax a batch of runs one after another in this one process (the rules
    ``relax_batch_*``, config ``relax_batch``): each member exactly as a per-run job would
    (:func:`umbrella.pipeline.jobs.relax_job`, its own log), its outputs staged under one tag.

    A member whose outputs exist and whose row is current (:func:`umbrella.pipeline.jobs.row_is_current`:
    this config, code and mesh) is kept, not recomputed; the rules flag the outputs ``update`` so
    Snakemake leaves them in place.  Only when every member succeeded are the staged outputs
    renamed into place (rows last): a batch that fails -- a member raises, the process is killed --
    writes no row.  The batch log has one line per member with its own wall time, and the sum."""
    import time

    t_batch = time.perf_counter()
    if len(argv) < 3:
        raise SystemExit(f"{BATCH_USAGE}\ngot {len(argv)} arguments")
    batch_log, params, rows = argv[0], argv[1], argv[2:]
    jobs = batch_jobs(params, rows)
    import resource

    from umbrella.pipeline.jobs import open_log, row_is_current, usage_of, write_job_benchmark
    from umbrella.solve.structure_cache import StructureCache

    _preload()  # what every member imports, once and before the members' clocks start
    cache = StructureCache()  # one process, many runs: each mesh read and analysed once
    tag = f"b{os.getpid()}-{os.urandom(6).hex()}"
    _discard(_leftovers(jobs))  # what a killed batch of these runs staged and never renamed
    n, done, work, job = len(jobs), [], 0.0, None
    with open_log(batch_log) as blog:
        blog(f"batch process {os.getpid()}: {n} runs")
        try:
            for i, job in enumerate(jobs, 1):
                t0 = time.perf_counter()
                if row_is_current(job):  # (Snakemake touches it with the batch's other outputs)
                    blog(f"member {i}/{n} {job.row}: kept (its outputs exist; row of this config, "
                         "code and mesh)")
                    continue
                os.makedirs(os.path.dirname(job.log) or ".", exist_ok=True)
                ru0 = resource.getrusage(resource.RUSAGE_SELF)
                _run(job.staged(tag), f"in-process, batch member {i}/{n}", cache)
                wall = time.perf_counter() - t0
                # the member's share of the batch process: its CPU and I/O; the peak RSS so far
                use, before = usage_of(resource.getrusage(resource.RUSAGE_SELF)), usage_of(ru0)
                use.update({k: use[k] - before[k] for k in ("cpu_s", "io_in_mb", "io_out_mb")})
                done.append((job, wall, use))
                work += wall
                blog(f"member {i}/{n} {job.row}: relaxed in {wall:.3f} s")
        except BaseException as err:
            _discard(staged(p, tag) for j in jobs for p in j.outputs().values())
            msg = (f"batch member {job.row} failed: {type(err).__name__}: {err} (its log: {job.log}); "
                   f"no row of this batch's {n} runs was written")
            blog(msg)
            print(f"umbrella.pipeline.relax_cli: {msg}", file=sys.stderr, flush=True)
            return 1
        for job, _, _ in done:  # the commit, rows last
            for p in job.outputs().values():
                os.replace(staged(p, tag), p)
        for job, wall, use in done:
            write_job_benchmark(job.benchmark, wall, use)
        total = time.perf_counter() - t_batch
        msg = (f"batch: {len(done)} of {n} runs relaxed, {n - len(done)} kept; the relaxations' own wall "
               f"time {work:.3f} s of {total:.3f} s in this process")
        blog(msg)
        # also in the job's own output (a SLURM job's log: tests/cluster/check_cluster.py reads it)
        print(f"umbrella.pipeline.relax_cli {msg}", file=sys.stderr, flush=True)
    return 0


# ----------------------------------------------------------------------------- what a worker must match

def _source_dir():
    """The umbrella package's directory (this module is in its pipeline/)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _threads(env):
    return {v: env.get(v) for v in THREAD_VARS}


def worker_address(env=None):
    """``(socket path, worker pid)`` of the run's worker that may run this command's job, or
    None: no worker, or one of another interpreter, code, BLAS thread settings or SLURM job."""
    env = os.environ if env is None else env
    raw = env.get(ENV)
    if not raw or env.get("UMBRELLA_WARM", "1") == "0":
        return None
    try:
        w = json.loads(raw)
        sock, pid = str(w["sock"]), int(w["pid"])
        mine = dict(python=sys.executable, src=_source_dir(), threads=_threads(env), slurm=env.get("SLURM_JOB_ID"))
        differ = [k for k, v in mine.items() if w[k] != v]
    except (ValueError, KeyError, TypeError):
        print(f"umbrella.pipeline.relax_cli: ignoring a malformed {ENV}: {raw!r}", file=sys.stderr)
        return None
    if differ:
        print(f"umbrella.pipeline.relax_cli: the run's worker has another {', '.join(differ)} than this job: "
              "the job runs in-process", file=sys.stderr)
        return None
    return sock, pid


def peer(sock):
    """``(pid, uid, gid)`` of the process at the other end of a connected Unix socket."""
    fmt = "3i"
    return struct.unpack(fmt, sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize(fmt)))


def _connect(sock, path):
    """Connect to ``path``, through ``/proc/self/fd`` when it is longer than AF_UNIX allows."""
    if len(os.fsencode(path)) < 100:
        sock.connect(path)
        return
    head, name = os.path.split(path)
    fd = os.open(head or ".", os.O_PATH | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        sock.connect(f"/proc/self/fd/{fd}/{name}")
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- client

def _send(sock, payload, fds):
    data = json.dumps(payload).encode()
    msg = struct.pack("!Q", len(data)) + data
    socket.send_fds(sock, [msg[:65536]], fds)
    if len(msg) > 65536:
        sock.sendall(msg[65536:])


def _process_state():
    """What a fresh process of this command would run with, beyond its environment."""
    import resource

    umask = os.umask(0o22)
    os.umask(umask)
    limits = {}
    for name in dir(resource):
        if name.startswith("RLIMIT_"):
            try:
                limits[name] = resource.getrlimit(getattr(resource, name))
            except (ValueError, OSError):
                pass
    return dict(umask=umask, rlimits=limits, nice=os.getpriority(os.PRIO_PROCESS, 0),
                affinity=sorted(os.sched_getaffinity(0)))


def _discard(names):
    for name in names:
        try:
            os.unlink(name)
        except FileNotFoundError:
            pass


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # someone's: the peer check decides
    return True


def _connect_when_up(path, worker_pid):
    """A socket connected to ``path``; while the worker is still importing (nothing listens
    yet, its process lives) wait up to :data:`START_WAIT_S`; None when nothing will listen."""
    import time

    deadline = time.monotonic() + START_WAIT_S
    while True:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        try:
            _connect(s, path)
            return s
        except (FileNotFoundError, ConnectionRefusedError):
            s.close()
            if time.monotonic() > deadline or not _alive(worker_pid):
                return None  # it ended (killed, failed to start): in-process
            time.sleep(0.05)
        except OSError:
            s.close()
            return None


def via_worker(argv, address):
    """Exit status of the job run by the worker at ``address`` (:func:`worker_address`), or
    None when the job must run in-process (the worker ended, or the process listening is not
    the run's worker: then nothing was sent)."""
    path, worker_pid = address
    s = _connect_when_up(path, worker_pid)
    if s is None:
        return None
    with s:
        pid, uid, _gid = peer(s)
        if uid != os.getuid() or pid != worker_pid:
            print(f"umbrella.pipeline.relax_cli: {path} is served by pid {pid} (uid {uid}), not this run's worker "
                  f"(pid {worker_pid}, uid {os.getuid()}): nothing sent, the job runs in-process",
                  file=sys.stderr)
            return None
        tag = f"w{os.getpid()}-{os.urandom(6).hex()}"
        cwd = os.open(".", os.O_PATH | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            _send(s, dict(argv=list(argv), env=dict(os.environ), tag=tag, **_process_state()), [0, 1, 2, cwd])
        finally:
            os.close(cwd)
        reply = b""
        while chunk := s.recv(4096):
            reply += chunk
    try:
        reply = json.loads(reply)
        code = int(reply["code"])
    except (ValueError, KeyError, TypeError):
        print("umbrella.pipeline.relax_cli: the warm worker ended without the job's exit status "
              "(worker stopped or killed): the job failed", file=sys.stderr)
        code = 1
    try:
        job = job_spec(argv)
    except SystemExit:
        return code or 1  # a malformed command line: the child said so
    outputs = list(job.outputs().values())
    if code != 0:
        _discard(staged(p, tag) for p in outputs)
        return code
    for p in outputs:  # the commit: only this process, which Snakemake waits for, renames
        try:
            os.replace(staged(p, tag), p)
        except OSError as err:
            print(f"umbrella.pipeline.relax_cli: the job exited 0 but its output {p} is missing: {err}", file=sys.stderr)
            _discard(staged(q, tag) for q in outputs)
            return 1
    _write_benchmark(job, reply.get("usage"))
    return 0


def _write_benchmark(job, usage):
    """The job's benchmark TSV (:func:`umbrella.pipeline.jobs.write_job_benchmark`): this command's
    wall time and ``usage`` of the process that relaxed.  Without a usage (a worker that did
    not report its child's) no TSV is written rather than one of the wrong process."""
    from umbrella.pipeline.jobs import process_age_s, write_job_benchmark

    if job.benchmark is not None and usage is not None:
        write_job_benchmark(job.benchmark, process_age_s(), usage)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--serve"] and len(argv) == 3:
        return serve(argv[1], int(argv[2]))
    if argv[:1] == ["--batch"]:
        return run_batch(argv[1:])
    address = worker_address()
    if address is not None:
        code = via_worker(argv, address)
        if code is not None:
            return code
    import resource

    from umbrella.pipeline.jobs import usage_of

    job = job_spec(argv)
    code = _run(job, "in-process")
    if code == 0:
        _write_benchmark(job, usage_of(resource.getrusage(resource.RUSAGE_SELF)))
    return code


# ----------------------------------------------------------------------------- the run's side

def _pdeathsig(sig):
    """``prctl(PR_SET_PDEATHSIG, sig)``: ``sig`` comes when the parent (thread) ends."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")


def private_dir(path):
    """``path`` if it is a real directory of this user that nobody else may enter, else
    ValueError saying why."""
    import stat

    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{path} is not a directory (a symlink?)")
    if st.st_uid != os.getuid():
        raise ValueError(f"{path} belongs to uid {st.st_uid}, not {os.getuid()}")
    if st.st_mode & 0o077:
        raise ValueError(f"{path} has mode {stat.S_IMODE(st.st_mode):o}: others may enter it")
    return path


def _socket_base(env):
    """Where the worker's private directory is made: ``$XDG_RUNTIME_DIR`` when it is the
    user's own and private, else ``$TMPDIR`` or the system temporary directory (``mkdtemp``
    makes a fresh 0700 directory there, never reusing a name)."""
    import tempfile

    xdg = env.get("XDG_RUNTIME_DIR")
    if xdg:
        try:
            return private_dir(xdg)
        except (OSError, ValueError):
            pass
    tmp = env.get("TMPDIR")
    return tmp if tmp and os.path.isdir(tmp) else tempfile.gettempdir()


class Worker:
    """The warm worker of one run: :meth:`start` it, put :meth:`start`'s variables into
    the jobs' environment, :meth:`stop` it.  ``env``: the worker's environment (default
    this process's); ``warn``: where its stderr lines and problems go (Snakemake's logger)."""

    def __init__(self, env=None, warn=None):
        self.env = dict(os.environ if env is None else env)
        for v in THREAD_VARS:  # what Snakemake gives a threads: 1 job; fixed before numpy loads
            self.env[v] = "1"
        self.warn = warn or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.proc = self.dir = None
        self._stopping = self.listening = False

    def start(self):
        """Start the worker (it imports in the background; jobs run in-process until it
        listens).  Returns ``{ENV: ...}`` for the jobs' environment."""
        import atexit
        import subprocess
        import tempfile
        import threading

        self.dir = private_dir(tempfile.mkdtemp(prefix="umbrella-", dir=_socket_base(self.env)))
        self.ready = threading.Event()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "umbrella.pipeline.relax_cli", "--serve", self.dir, str(os.getpid())],
            env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            close_fds=True, start_new_session=True)
        threading.Thread(target=self._watch, daemon=True, name="umbrella-worker-stdout").start()
        self._errors = threading.Thread(target=self._forward, daemon=True, name="umbrella-worker-stderr")
        self._errors.start()
        atexit.register(self.stop)
        return {ENV: json.dumps(dict(sock=os.path.join(self.dir, SOCKET_NAME), pid=self.proc.pid,
                                     python=sys.executable, src=_source_dir(), threads=_threads(self.env),
                                     slurm=self.env.get("SLURM_JOB_ID")))}

    def _watch(self):
        for line in self.proc.stdout:
            if line.strip() == b"ready":
                self.listening = True
                self.ready.set()
        self.ready.set()  # it ended: nothing to wait for

    def _forward(self):
        for line in self.proc.stderr:
            self.warn(f"umbrella relax worker (pid {self.proc.pid}): {line.decode(errors='replace').rstrip()}")
        code = self.proc.wait()
        if not self._stopping:
            self.warn(f"umbrella relax worker (pid {self.proc.pid}) ended with status {code}; "
                      "the next relaxations run in-process")

    def wait_ready(self, timeout=120):
        """True once the worker listens (False: it ended or ``timeout`` s passed)."""
        self.ready.wait(timeout)
        return self.listening

    def stop(self, timeout=10):
        """SIGTERM the worker (its children with it), wait, remove its directory."""
        import shutil
        import subprocess

        if self.proc is None:
            return
        self._stopping = True
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._errors.join(timeout)
        try:
            shutil.rmtree(private_dir(self.dir))
        except (OSError, ValueError):
            pass
        self.proc = None


# ----------------------------------------------------------------------------- worker

def _recv_request(conn):
    msg, fds, _flags, _addr = socket.recv_fds(conn, 65536, 4)
    try:
        if len(msg) < 8 or len(fds) != 4:
            raise ConnectionError("short request")
        (n,) = struct.unpack("!Q", msg[:8])
        if n > MAX_REQUEST:
            raise ConnectionError(f"request of {n} bytes")
        data = msg[8:]
        while len(data) < n:
            chunk = conn.recv(n - len(data))
            if not chunk:
                raise ConnectionError("request cut short")
            data += chunk
        return json.loads(data), fds
    except BaseException:
        for fd in fds:
            os.close(fd)
        raise


def _take_process_state(req):
    """In the child: the command's umask, limits, nice value and CPU affinity (what cannot be
    taken -- a limit above the worker's hard limit, a lower nice value -- stays the tighter
    worker's)."""
    import resource

    inf = resource.RLIM_INFINITY

    def lower(a, b):
        return b if a == inf else a if b == inf else min(a, b)

    os.umask(int(req["umask"]))
    for name, (soft, hard) in req["rlimits"].items():
        which = getattr(resource, name, None)
        if which is None:
            continue
        try:
            resource.setrlimit(which, (soft, hard))
        except (ValueError, OSError):
            try:  # a hard limit we may not raise: keep ours, the soft one as low as asked
                cur_hard = resource.getrlimit(which)[1]
                resource.setrlimit(which, (lower(soft, cur_hard), cur_hard))
            except (ValueError, OSError):
                pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, int(req["nice"]))
    except OSError:
        pass
    try:
        os.sched_setaffinity(0, req["affinity"])
    except OSError:
        pass


def _child(req, fds, close, worker_pid, cache):
    """In the forked child: become the command's process and run its job."""
    import signal
    import traceback

    code = 1
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the worker's handler (exit 0)
        _pdeathsig(signal.SIGKILL)  # never outlive the worker ...
        if os.getppid() != worker_pid:  # ... which may have died before the line above
            os._exit(1)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for fd in close:
            os.close(fd)
        for i, fd in enumerate(fds[:3]):
            os.dup2(fd, i)
            os.close(fd)
        os.fchdir(fds[3])  # the command's directory itself, not a path looked up here
        os.close(fds[3])
        _take_process_state(req)
        os.environ.clear()
        os.environ.update(req["env"])
        sys.argv = [__file__, *req["argv"]]
        cache.freeze()  # the worker's copy is found; this one job adds nothing to it
        code = run_forked(req["argv"], req["tag"], cache)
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
    import ctypes  # noqa: F401
    import resource  # noqa: F401

    import numpy  # noqa: F401
    import pandas  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.sparse  # noqa: F401
    import scipy.sparse.csgraph  # noqa: F401
    import scipy.sparse.linalg  # noqa: F401
    import scipy.spatial  # noqa: F401

    from umbrella.solve import cholesky, solvers, structure_cache  # noqa: F401
    from umbrella.model import effects
    from umbrella.pipeline import jobs
    from umbrella.study import meshio, metrics, run, tables


def _prime(req, cwd, cache):
    """Before a job is forked: read its mesh and build what its runs compute from the mesh
    alone, once per mesh (:func:`umbrella.study.run.prime_structure`); the forked job inherits them.
    Any problem is left to the job, which reports it in its own log."""
    try:
        job = job_spec(req["argv"])
    except SystemExit:  # a malformed command line: the job says so
        return
    try:
        from umbrella.pipeline.jobs import mesh_prefix
        from umbrella.study.meshio import load_mesh_kept
        from umbrella.study.run import prime_structure

        os.fchdir(cwd)  # the command's directory, as the job will see it
        prime_structure(load_mesh_kept(mesh_prefix(job.points), cache), job.scene, cache)
    except Exception as err:  # noqa: BLE001 - the job meets the same error and reports it
        # (the worker's stderr is Snakemake's log: a priming bug shows there, not as a slower job only)
        print(f"umbrella.pipeline.relax_cli worker: priming {req['argv'][1:2]} failed: {type(err).__name__}: {err}",
              file=sys.stderr, flush=True)
    finally:
        os.chdir("/")


def _stop(*_):
    raise SystemExit(0)


def serve(directory, parent_pid):
    """The warm worker: import once, fork a child per job, until SIGTERM or its run ends."""
    import contextlib
    import signal

    _pdeathsig(signal.SIGTERM)  # the run's Snakemake ends: so does this worker
    if os.getppid() != parent_pid:
        return 1
    signal.signal(signal.SIGTERM, _stop)
    try:
        private_dir(directory)
        os.chdir(directory)  # bind by a short relative name, whatever the directory's length
    except (OSError, ValueError) as err:
        print(f"not serving: {err}", file=sys.stderr, flush=True)
        return 2
    try:
        return _serve(directory, parent_pid)
    finally:  # however it ends (SIGTERM while importing too): nothing of it is left behind
        with contextlib.suppress(FileNotFoundError):
            os.unlink(os.path.join(directory, SOCKET_NAME))
        with contextlib.suppress(OSError):  # (also when Snakemake was killed and cannot)
            os.rmdir(directory)


def _serve(directory, parent_pid):
    """:func:`serve`'s loop, in ``directory`` (checked private; the caller removes it)."""
    import contextlib
    import selectors
    import signal

    _preload()
    from umbrella.pipeline.jobs import usage_of
    from umbrella.solve.structure_cache import StructureCache

    cache = StructureCache()  # meshes, Hessian patterns, Cholesky analyses: once per mesh
    me = os.getpid()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    os.umask(0o077)
    listener.bind(SOCKET_NAME)
    listener.listen(64)
    os.chdir("/")
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, ("accept", None))
    jobs = {}  # pid -> dict(conn, pidfd, cwd, req, gone)
    print("ready", flush=True)

    def forget(f):
        with contextlib.suppress(KeyError, ValueError):
            sel.unregister(f)

    def finish(pid, job, status, ru):
        """The child ended: tell its command (exit code and the child's resource usage, which the
        command records as the job's benchmark), or, if that went away, remove what it staged."""
        forget(job["pidfd"])
        forget(job["conn"])
        os.close(job["pidfd"])
        delivered = False
        if not job["gone"]:
            try:
                job["conn"].sendall(json.dumps(dict(code=os.waitstatus_to_exitcode(status),
                                                    usage=usage_of(ru))).encode())
                delivered = True
            except OSError:
                pass
        if not delivered:
            with contextlib.suppress(SystemExit):
                for p in _outputs(job["req"]["argv"]):
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(staged(p, job["req"]["tag"]), dir_fd=job["cwd"])
        job["conn"].close()
        os.close(job["cwd"])

    try:
        while True:
            events = sel.select(timeout=5.0)
            if os.getppid() != parent_pid:
                break  # the run's Snakemake is gone (and PR_SET_PDEATHSIG missed it)
            for key, _ in events:
                what, pid = key.data
                if what == "accept":
                    conn, _ = listener.accept()
                    _pid, uid, _gid = peer(conn)
                    if uid != os.getuid():
                        print(f"refused a connection of uid {uid} (pid {_pid})", file=sys.stderr, flush=True)
                        conn.close()
                        continue
                    try:
                        conn.settimeout(30)
                        req, fds = _recv_request(conn)
                        conn.settimeout(None)
                    except (OSError, ValueError, ConnectionError) as err:
                        print(f"dropped a request: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
                        conn.close()
                        continue
                    _prime(req, fds[3], cache)
                    # what the worker holds now lives as long as it does: frozen, a collection
                    # in the forked job neither walks it nor writes to its pages (copy-on-write)
                    gc.freeze()
                    pid = os.fork()
                    if pid == 0:
                        _child(req, fds, [listener.fileno(), conn.fileno(), sel.fileno(),
                                          *(fd for j in jobs.values() for fd in (j["conn"].fileno(), j["pidfd"],
                                                                                  j["cwd"]))], me, cache)
                    for fd in fds[:3]:
                        os.close(fd)
                    pidfd = os.pidfd_open(pid)
                    jobs[pid] = dict(conn=conn, pidfd=pidfd, cwd=fds[3], req=req, gone=False)
                    sel.register(pidfd, selectors.EVENT_READ, ("exit", pid))
                    sel.register(conn, selectors.EVENT_READ, ("hangup", pid))
                elif what == "exit":
                    _, status, ru = os.wait4(pid, 0)
                    finish(pid, jobs.pop(pid), status, ru)
                elif what == "hangup" and pid in jobs:
                    # the command went away (job cancelled): its child must not run on
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                    jobs[pid]["gone"] = True
                    forget(jobs[pid]["conn"])
    finally:
        for pid, job in jobs.items():  # stopped: no job of this worker runs on
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        for pid, job in list(jobs.items()):
            # OSError: a SIGTERM that came inside finish() already closed some of its fds
            with contextlib.suppress(ChildProcessError, OSError):
                _, status, ru = os.wait4(pid, 0)
                job["gone"] = True
                finish(pid, job, status, ru)
        listener.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
