"""Worker processes end with the command that started them, however it ends, and a stop signal
ends a command quietly.

Real processes, no mocks: ``fjrtune synth`` and ``fjrtune serve`` each run in a session of their
own (``start_new_session``), so that every process they start (the multi-start's workers; for the
server, which runs threads, also the forkserver and multiprocessing's resource tracker) is found by
its session id in /proc, an orphan re-parented to pid 1 included. Each test waits until the workers
exist, sends the signal and polls until no process of the session is left. Ctrl-C is sent to the
whole process group, as a terminal does; the other signals to the command alone, as ``kill`` does.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from fjrtune.app.cli import bundled_path
from fjrtune.solver.multistart import _workers

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the processes from /proc (Linux)")

STOPPED_WITHIN_S = 10.0  # for the command to exit after the signal, and again for its session to empty
STARTED_WITHIN_S = 60.0  # for the workers to be at work (the server's first design on a loaded 2-core machine)
# CPU time synth's workers have spent when they count as at work on the search (a forked worker
# starts at 0, and its start takes a few ms; synth --order 4 gives them seconds)
BUSY_CPU_S = 0.2
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
CAMERA = {  # what viser's client sends first; the server sets the tab up on it (as in test_hostile_web)
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, 0.0, 1.0], "fov": 1.0,
    "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


def stat(pid: int | str) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (which may hold spaces), from the
    state on; None for a process that has ended."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def session(sid: int) -> dict[int, int]:
    """The live processes of session ``sid``: pid -> parent pid (zombies have ended: left out)."""
    found = {}
    for entry in os.listdir("/proc"):
        fields = stat(entry) if entry.isdigit() else None
        if fields is not None and int(fields[3]) == sid and fields[0] not in ("Z", "X"):
            found[int(entry)] = int(fields[1])
    return found


def cpu_s(pid: int) -> float:
    """CPU time the process has spent (user + system), 0 once it has ended."""
    fields = stat(pid)
    return 0.0 if fields is None else TICK_S * (int(fields[11]) + int(fields[12]))


def wait_for_workers(proc: subprocess.Popen, workers, busy_cpu_s: float = 0.0) -> None:
    """Wait until ``workers()`` (the session's worker pids) are the multi-start's full count and
    have spent ``busy_cpu_s`` in all, or the command has ended (:func:`stop` says so)."""

    def ready() -> bool:
        pids = workers()
        return (len(pids) >= _workers() and sum(map(cpu_s, pids)) >= busy_cpu_s) or proc.poll() is not None

    wait_until(ready, STARTED_WITHIN_S, lambda: f"{_workers()} workers, {busy_cpu_s:g} s CPU in all; have "
                                                f"{[(p, cpu_s(p)) for p in workers()]}")


def wait_until(predicate, timeout: float, what):
    """Poll ``predicate()`` until it is truthy; its value. ``what`` (or ``what()``) says what was
    waited for when it times out."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what() if callable(what) else what}")
        time.sleep(0.05)


def start(args: list[str], tmp_path: Path) -> subprocess.Popen:
    """``fjrtune *args`` in a session of its own, stdout and stderr to files (an orphan holding a
    pipe would keep a reader waiting)."""
    out, err = (open(tmp_path / name, "wb") for name in ("stdout", "stderr"))
    with out, err:
        return subprocess.Popen([sys.executable, "-m", "fjrtune.app.cli", *args], stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, start_new_session=True)


def stop(proc: subprocess.Popen, signum: int) -> None:
    """Send ``signum`` while the command runs, then wait until it and every process of its session
    have ended."""
    assert proc.poll() is None, f"the command ended (status {proc.returncode}) before the signal: give it more work"
    if signum == signal.SIGINT:
        os.killpg(proc.pid, signum)  # Ctrl-C: the terminal signals the foreground process group
    else:
        os.kill(proc.pid, signum)
    proc.wait(timeout=STOPPED_WITHIN_S)
    wait_until(lambda: not session(proc.pid), STOPPED_WITHIN_S, f"the processes of session {proc.pid} to end: {session(proc.pid)}")


def check_quiet(proc: subprocess.Popen, signum: int, tmp_path: Path) -> None:
    """A stop signal other than SIGKILL: a clean stop, status 128 + the signal, one line on stderr."""
    err = (tmp_path / "stderr").read_text()
    if signum == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
        return
    assert "Traceback" not in err and len(err.splitlines()) <= 1, err
    assert proc.returncode == 128 + signum, (proc.returncode, err)


@pytest.fixture
def cleanup():
    """Kill whatever is left of the sessions started, should a test fail."""
    started: list[subprocess.Popen] = []
    yield started.append
    for proc in started:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the session's group: the command and its workers
        except ProcessLookupError:
            pass
        if proc.poll() is None:
            proc.kill()
        proc.wait()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGKILL], ids=lambda s: s.name)
def test_synth_leaves_no_process(signum, tmp_path, cleanup):
    # the bundled sample at order 4: the multi-start runs for seconds (5 s on a loaded 2-core
    # machine); synth runs one thread, so its workers are forked from it
    proc = start(["synth", "--order", "4"], tmp_path)
    cleanup(proc)
    wait_for_workers(proc, lambda: [p for p, ppid in session(proc.pid).items() if ppid == proc.pid], BUSY_CPU_S)
    stop(proc, signum)
    check_quiet(proc, signum, tmp_path)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_tab(port: int, proc: subprocess.Popen):
    """Connect as viser's client does once the server listens: the tab's first design starts the
    pool. Returns the connection; a thread reads what the server sends until it closes."""

    def connected():
        if proc.poll() is not None:
            raise AssertionError(f"fjrtune serve ended with status {proc.returncode}")
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=5)
        except OSError:
            return None

    ws = wait_until(connected, STARTED_WITHIN_S, f"fjrtune serve to listen on port {port}")
    ws.send(msgspec.msgpack.encode(CAMERA))

    def drain():
        try:
            for _ in ws:
                pass
        except ConnectionClosed:
            pass

    threading.Thread(target=drain, daemon=True).start()
    return ws


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_serve_leaves_no_process(signum, tmp_path, cleanup):
    # joint 3's bundled FRF given with --frf is designed as measured: the tab's first design starts
    # at once (the bundled data is designed with the other joints closed, after 10-40 s of defaults)
    port = free_port()
    proc = start(["serve", "--no-robot", "--port", str(port), "--frf", str(bundled_path("frf/joint3.csv"))], tmp_path)
    cleanup(proc)
    ws = open_tab(port, proc)
    try:
        # the server runs threads, so the pool forks its workers from a forkserver: the session
        # then holds the server, the resource tracker, the forkserver and the forkserver's children.
        # The pool up is the state that matters (the tab's first design may give them little work:
        # it can be superseded by the next request, which starts from the last design); a signal
        # just after a worker's fork is the harder case for a quiet stop (its initializer has not
        # yet set its handlers).
        def workers() -> list[int]:
            return [p for p, ppid in session(proc.pid).items() if p != proc.pid and ppid != proc.pid]

        wait_for_workers(proc, workers)
        stop(proc, signum)
    finally:
        ws.close()
    check_quiet(proc, signum, tmp_path)
