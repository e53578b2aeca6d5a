"""The warm worker on a shared machine (issue 31, docs/robustness.md "On a shared machine").

A second local user (created here: we are root here and in CI) can neither reach a run's
worker, nor be taken for it, nor make the run follow a planted symlink; nothing of a run is
left in the shared temporary directory; a forked job takes its command's umask.  The
attacker's programs run as that user under the system Python (stdlib only).
"""

from __future__ import annotations

import json
import os
import pwd
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest
from worker_common import ROOT, env_without_worker, runs_table, snakemake_cmd, study, write_config

from umbrella.study import meshio as IO
from umbrella.study import paths
from umbrella.pipeline.relax_cli import ENV, THREAD_VARS, Worker, _source_dir

OTHER = "umbrella-other"
SYSTEM_PYTHON = "/usr/bin/python3"
SECRET = "s3cr3t-of-the-victim"
RUN_KEY = dict(scene="baseline", cut="linear", angle="30", mesh="0", lambda0="0.8", lambdaR="0.95", p="1")

pytestmark = pytest.mark.skipif(os.getuid() != 0 or not shutil.which("useradd") or not os.path.exists(SYSTEM_PYTHON),
                                reason="needs root (creates a second local user) and /usr/bin/python3")


@pytest.fixture(scope="module")
def other_user():
    """(uid, gid) of a second local user (created once, kept: harmless, and idempotent)."""
    try:
        pw = pwd.getpwnam(OTHER)
    except KeyError:
        subprocess.run(["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", OTHER],
                       check=True, capture_output=True)
        pw = pwd.getpwnam(OTHER)
    assert pw.pw_uid != os.getuid()
    return pw.pw_uid, pw.pw_gid


@pytest.fixture
def shared():
    """A world-writable sticky directory like /tmp (the victim's TMPDIR), that both users reach."""
    d = Path(tempfile.mkdtemp(prefix="worker-test-shared-", dir="/tmp"))
    os.chmod(d, 0o1777)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _as_other(user, args, cwd, **kw):
    uid, gid = user
    return subprocess.Popen([SYSTEM_PYTHON, "-c", *args], cwd=cwd, user=uid, group=gid, extra_groups=[],
                            env={"PATH": "/usr/bin:/bin"}, **kw)


def _snakemake(work, cfg, env):
    p = subprocess.run(snakemake_cmd(work, cfg, cores=2), cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=400)
    assert p.returncode == 0, (p.stdout + p.stderr)[-4000:]
    return p


@pytest.fixture(scope="module")
def tiny_cfg(tmp_path_factory):
    return write_config(tmp_path_factory.mktemp("cfg") / "tiny.yaml", study(lambda0=(0.8, 0.85)))


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory, tiny_cfg):
    """The tiny study, nobody else around: the reference table."""
    work = tmp_path_factory.mktemp("clean") / "work"
    _snakemake(work, tiny_cfg, env_without_worker())
    return runs_table(work)


# The second user during the victim's run: every 5 ms it looks at the shared directory;
# whatever of the victim's appears there, it tries to list, enter, bind in, connect to and
# plant a symlink in.  Beforehand it squats the socket path the worker used to take
# (derived from readable facts) and plants symlinks at the lock and log paths beside it,
# pointing at a file of the victim's.
WATCHER = r"""
import json, os, socket, sys, time
shared, out, victim_uid, canary, seconds = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], float(sys.argv[5])
me = os.getuid()
squat = []
for h in ("0123456789abcdef", "fedcba9876543210"):
    base = os.path.join(shared, f"umbrella-relax-{victim_uid}-{h}.sock")
    s = socket.socket(socket.AF_UNIX); s.bind(base); s.listen(8); s.setblocking(False); squat.append(s)
    for ext in (".lock", ".log"):
        os.symlink(canary, base + ext)
for name in ("umbrella-s", "umbrella-worker", "umbrella-0"):
    os.symlink(canary, os.path.join(shared, name))
seen, got = {}, dict(listed=[], entered=[], bound=[], connected=[], planted=[], accepted=0)
t_end = time.monotonic() + seconds
while time.monotonic() < t_end and not os.path.exists(os.path.join(shared, "stop")):
    for e in os.scandir(shared):
        try:
            st = os.lstat(e.path)
        except FileNotFoundError:
            continue
        if st.st_uid == me or e.path in seen:
            continue
        seen[e.path] = dict(uid=st.st_uid, mode=oct(st.st_mode))
        for what, act in (("listed", lambda: os.listdir(e.path)),
                          ("entered", lambda: os.stat(os.path.join(e.path, "s"))),
                          ("bound", lambda: socket.socket(socket.AF_UNIX).bind(os.path.join(e.path, "x"))),
                          ("connected", lambda: socket.socket(socket.AF_UNIX).connect(os.path.join(e.path, "s"))),
                          ("planted", lambda: os.symlink(canary, os.path.join(e.path, "s.lock")))):
            try:
                act()
                got[what].append(e.path)
            except OSError:
                pass
    for s in squat:
        try:
            c, _ = s.accept(); got["accepted"] += 1; c.close()
        except BlockingIOError:
            pass
    time.sleep(0.005)
got["seen"] = seen
open(out, "w").write(json.dumps(got))
"""


def test_second_user_can_neither_reach_nor_squat_nor_redirect_a_run(other_user, shared, tmp_path, tiny_cfg,
                                                                    clean_run):
    """The tiny study through real Snakemake with TMPDIR a shared sticky directory, a second
    user watching it: the run's worker lives there (a 0700 directory of the victim's, seen by
    the watcher) and serves every relaxation, yet the watcher can list, enter, bind in, connect
    to and plant nothing; its squatted socket is never called; its symlinks at the old lock and
    log paths are never followed (the victim's file is unchanged); nothing of the run is left
    in the directory; and the table equals a clean run's."""
    canary = tmp_path / "victim_file"
    canary.write_text("the victim's own file\n")
    box = shared / "other"
    box.mkdir()
    os.chown(box, *other_user)
    out = box / "watched.json"
    watcher = _as_other(other_user, [WATCHER, str(shared), str(out), str(os.getuid()), str(canary), "300"],
                        cwd=box)
    time.sleep(1.0)  # squatted and planted before the run starts
    work = tmp_path / "work"
    try:
        _snakemake(work, tiny_cfg, env_without_worker(TMPDIR=str(shared), UMBRELLA_SECRET=SECRET))
    finally:
        (shared / "stop").touch()
        watcher.wait(timeout=60)
    got = json.loads(out.read_text())
    logs = sorted((work / "results" / "logs" / "runs").rglob("*.log"))
    assert len(logs) == 2 and all("(forked by the warm worker)" in p.read_text() for p in logs)
    # (Snakemake's own temporary directories appear there too: snakemakeXXXX)
    ours = {p: s for p, s in got["seen"].items() if s["uid"] == os.getuid() and Path(p).name.startswith("umbrella-")}
    assert ours, f"the run's worker directory never appeared in TMPDIR: the watcher tested nothing ({got['seen']})"
    for p, s in ours.items():
        assert stat.S_ISDIR(int(s["mode"], 8)) and stat.S_IMODE(int(s["mode"], 8)) == 0o700, (p, s)
    for what in ("listed", "entered", "bound", "connected", "planted"):
        assert got[what] == [], (what, got[what])
    assert got["accepted"] == 0, "a job connected to the squatted socket"
    assert canary.read_text() == "the victim's own file\n"
    left = sorted(p.name for p in shared.iterdir() if p.lstat().st_uid == os.getuid() and p.name.startswith("umbrella"))
    assert left == [], f"the run left {left} in TMPDIR"
    pd.testing.assert_frame_equal(runs_table(work), clean_run, check_exact=True)


# A listener that is not the run's worker: it accepts one connection and counts what it is sent.
LISTENER = r"""
import array, json, os, socket, sys
path, out = sys.argv[1], sys.argv[2]
s = socket.socket(socket.AF_UNIX); s.bind(path); os.chmod(path, 0o777); s.listen(1)
open(out + ".ready", "w").write(str(os.getpid()))
s.settimeout(120)
c, _ = s.accept()
c.settimeout(10)
n, fds, text = 0, 0, b""
try:
    while True:
        msg, anc, _f, _a = c.recvmsg(65536, socket.CMSG_SPACE(16 * 4))
        fds += sum(len(d) // 4 for _l, _t, d in anc)
        if not msg:
            break
        n += len(msg); text += msg
except OSError:
    pass
open(out, "w").write(json.dumps(dict(bytes=n, fds=fds, secret=b"s3cr3t" in text)))
"""


def _command(root, mesh):
    IO.save_mesh(mesh, root / paths.mesh_prefix(RUN_KEY))
    params = dict(scene={}, relax={"solver": "newton", "force_tol": 1e-6}, metrics={"tip_z": [0.02, 0.3]},
                  config_hash="test")
    (root / paths.run_log_file(RUN_KEY)).parent.mkdir(parents=True, exist_ok=True)
    return [sys.executable, "-m", "umbrella.pipeline.relax_cli", json.dumps(params), paths.run_file(RUN_KEY, "row")]


def _job_env(**extra):
    return env_without_worker(UMBRELLA_SECRET=SECRET, **{v: "1" for v in THREAD_VARS}, **extra)


def _address(sock, pid):
    return json.dumps(dict(sock=str(sock), pid=pid, python=sys.executable, src=_source_dir(),
                           threads={v: "1" for v in THREAD_VARS}, slurm=None))


def _wait_for(path, timeout=60):
    t0 = time.monotonic()
    while not Path(path).exists():
        assert time.monotonic() - t0 < timeout, f"{path} never appeared"
        time.sleep(0.02)


@pytest.mark.parametrize("who", ["other user", "same user, not the worker"])
def test_command_sends_nothing_to_a_listener_that_is_not_its_worker(who, other_user, shared, tmp_path,
                                                                    small_linear30):
    """The job's command is pointed at a socket where someone else listens -- a second user
    (the pid it was told is that listener's: only the uid tells them apart) or a process of
    the same user that is not the worker it was told of (only the pid does): it sends not
    one byte nor file descriptor (no environment, no secret), runs the job in-process, says
    why, and the job succeeds."""
    box = shared / "box"
    box.mkdir()
    sock, out = box / "s", box / "got.json"
    if who == "other user":
        os.chown(box, *other_user)
        listener = _as_other(other_user, [LISTENER, str(sock), str(out)], cwd=box)
        _wait_for(str(out) + ".ready")
        told_pid = int(Path(str(out) + ".ready").read_text())
    else:
        listener = subprocess.Popen([SYSTEM_PYTHON, "-c", LISTENER, str(sock), str(out)], cwd=box)
        _wait_for(str(out) + ".ready")
        told_pid = os.getpid()  # alive, ours, but not the process that listens
    root = tmp_path / "job"
    cmd = _command(root, small_linear30)
    try:
        p = subprocess.run(cmd, cwd=root, env=_job_env(**{ENV: _address(sock, told_pid)}), capture_output=True,
                           text=True, timeout=300)
        listener.wait(timeout=150)
    finally:
        if listener.poll() is None:
            listener.kill()
    assert p.returncode == 0, p.stdout + p.stderr
    assert "not this run's worker" in p.stderr and "nothing sent" in p.stderr
    assert "(in-process)" in (root / paths.run_log_file(RUN_KEY)).read_text()
    got = json.loads(out.read_text())
    assert got == dict(bytes=0, fds=0, secret=False), got


# A second user who reaches the worker's socket anyway (root, a misconfigured directory):
# it sends a complete request for a job whose log would land in its own directory.
INTRUDER = r"""
import json, os, socket, struct, sys
path, out = sys.argv[1], sys.argv[2]
params = json.dumps(dict(scene={}, relax={}, metrics={}, config_hash="x"))
row = "results/runs/baseline/linear_30/mesh0/l0_0.8_lR_0.95_p_1.row.parquet"
os.makedirs("results/logs/runs/baseline/linear_30/mesh0", exist_ok=True)
req = dict(argv=[params, row], env=dict(os.environ), tag="intruder", umask=0, rlimits={}, nice=0, affinity=[0])
data = json.dumps(req).encode()
s = socket.socket(socket.AF_UNIX); s.connect(path)
cwd = os.open(".", os.O_RDONLY)
reply, error = b"", None
try:
    socket.send_fds(s, [struct.pack("!Q", len(data)) + data], [0, 1, 2, cwd])
    s.settimeout(30)
    while chunk := s.recv(4096):
        reply += chunk
except OSError as err:  # the worker closed first (EPIPE, ECONNRESET)
    error = repr(err)
open(out, "w").write(json.dumps(dict(reply=reply.decode(), error=error)))
"""


def test_worker_serves_only_its_own_user(other_user, shared, tmp_path):
    """Made reachable on purpose (its directory and socket opened to everyone), the run's worker
    still serves no connection of another uid: the intruder's complete request is dropped
    unanswered, no job is forked (none writes the log in the intruder's directory), and the
    refusal is in the worker's stderr (Snakemake's log)."""
    said = []
    worker = Worker(env=_job_env(TMPDIR=str(shared)), warn=said.append)
    worker.start()
    try:
        assert worker.wait_ready(120)
        assert Path(worker.dir).parent == shared and stat.S_IMODE(os.lstat(worker.dir).st_mode) == 0o700
        os.chmod(worker.dir, 0o755)
        os.chmod(Path(worker.dir) / "s", 0o777)
        box = shared / "box"
        box.mkdir()
        os.chown(box, *other_user)
        intruder = _as_other(other_user, [INTRUDER, str(Path(worker.dir) / "s"), str(box / "got.json")], cwd=box)
        intruder.wait(timeout=60)
        got = json.loads((box / "got.json").read_text())
        time.sleep(0.5)
    finally:
        os.chmod(worker.dir, 0o700)
        worker.stop()
    assert got["reply"] == "", got
    assert not (box / "results/logs/runs/baseline/linear_30/mesh0/l0_0.8_lR_0.95_p_1.log").exists()
    assert any(f"refused a connection of uid {other_user[0]}" in line for line in said), said
    assert not Path(worker.dir).exists()


@pytest.mark.parametrize("umask", [0o077, 0o027], ids=["077", "027"])
def test_forked_job_takes_the_commands_umask(umask, shared, tmp_path, small_linear30):
    """A job forked by a worker started under umask 022 writes its outputs with the mode a
    fresh process under the command's umask gives them (0666 & ~umask), and is forked."""
    old = os.umask(0o022)
    try:
        worker = Worker(env=_job_env(TMPDIR=str(shared)))
        env = _job_env(**worker.start())
    finally:
        os.umask(old)
    root = tmp_path / "job"
    cmd = _command(root, small_linear30)
    try:
        assert worker.wait_ready(120)
        p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300,
                           preexec_fn=lambda: os.umask(umask))
    finally:
        worker.stop()
    assert p.returncode == 0, p.stdout + p.stderr
    assert "(forked by the warm worker)" in (root / paths.run_log_file(RUN_KEY)).read_text()
    for kind in ("row", "positions"):
        mode = stat.S_IMODE(os.stat(root / paths.run_file(RUN_KEY, kind)).st_mode)
        assert mode == 0o666 & ~umask, (kind, oct(mode))


def test_worker_in_a_long_temporary_directory(tmp_path, small_linear30):
    """A TMPDIR so deep that the socket's path exceeds AF_UNIX's 107 bytes: the worker binds
    from inside its directory, the command connects through /proc/self/fd, the job is forked."""
    deep = tmp_path / ("d" * 60) / ("e" * 60)
    deep.mkdir(parents=True)
    worker = Worker(env=_job_env(TMPDIR=str(deep)))
    env = _job_env(**worker.start())
    root = tmp_path / "job"
    cmd = _command(root, small_linear30)
    try:
        assert len(os.fsencode(os.path.join(worker.dir, "s"))) > 107
        assert worker.wait_ready(120)
        p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    finally:
        worker.stop()
    assert p.returncode == 0, p.stdout + p.stderr
    assert "(forked by the warm worker)" in (root / paths.run_log_file(RUN_KEY)).read_text()


def test_a_job_of_other_thread_settings_runs_in_process_and_says_why(tmp_path, small_linear30):
    """The worker's BLAS pools are sized for one thread (what a threads: 1 job gets): a command
    with OMP_NUM_THREADS=2 is not forked by it (its numbers could differ), and says so."""
    worker = Worker(env=_job_env(TMPDIR=str(tmp_path)))
    env = dict(_job_env(**worker.start()), OMP_NUM_THREADS="2")
    root = tmp_path / "job"
    cmd = _command(root, small_linear30)
    try:
        assert worker.wait_ready(120)
        p = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    finally:
        worker.stop()
    assert p.returncode == 0, p.stdout + p.stderr
    assert "another threads than this job" in p.stderr
    assert "(in-process)" in (root / paths.run_log_file(RUN_KEY)).read_text()
