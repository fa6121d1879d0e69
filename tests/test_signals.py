"""SIGINT/SIGTERM end every wait (``candidefit.util.signals``): a call blocked in C code (the
watchdog of ``signals_raise``), a held-back block that waits (a second signal), a commit
waiting for its folder's lock (the wait comes before the signals are held back).

Each case runs in a child process, is signalled once it is seen waiting (from /proc or the
pipe's fill, not after a fixed sleep), and must end within generous bounds."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import termios
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

linux = pytest.mark.skipif(not (Path("/proc/self/wchan").exists() and Path("/proc/locks").exists()
                                and hasattr(fcntl, "F_GETPIPE_SZ")),
                           reason="needs /proc/PID/wchan, /proc/locks and F_GETPIPE_SZ (Linux)")


@contextmanager
def _child(code: str, *args, **popen) -> Iterator[subprocess.Popen]:
    """``python -c CODE ARGS...``, killed on leaving if it still runs."""
    proc = subprocess.Popen([sys.executable, "-c", code, *map(str, args)], **popen)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def _wait_until(proc: subprocess.Popen, ready: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + 120
    while not ready():
        assert proc.poll() is None and time.monotonic() < deadline, f"the child did not start {what}"
        time.sleep(0.02)


def _pipe_full(fd: int) -> bool:
    """Whether the pipe read by ``fd`` holds all it can (its writer is then blocked)."""
    held = int.from_bytes(fcntl.ioctl(fd, termios.FIONREAD, b"\0" * 4), sys.byteorder)
    return held >= fcntl.fcntl(fd, fcntl.F_GETPIPE_SZ)


def _waits_on_a_fifo(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/wchan").read_text() in ("wait_for_partner", "fifo_open")
    except OSError:
        return False


def _waits_for_a_flock(pid: int) -> bool:
    """Whether ``pid`` is blocked on a flock (a ``->`` waiter line of /proc/locks)."""
    rows = [line.split() for line in Path("/proc/locks").read_text().splitlines()]
    return any(len(r) > 5 and r[1] == "->" and r[5] == str(pid) for r in rows)


_STUCK_WRITE = """
import sys
from candidefit.cli.common import print_json
from candidefit.util.signals import Interrupted, signals_raise

with signals_raise():
    try:
        print_json({"x": "y" * 300000})
    except Interrupted as exc:
        sys.exit(128 + exc.signum)
"""


@linux
@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_second_signal_ends_a_write_no_reader_reads(name):
    """print_json's write (signals held back: the object whole or not at all) into a pipe that
    nobody reads: the first signal is held back (the run goes on waiting), the second ends it
    (128 + signal) instead of leaving it stuck for good."""
    signum = getattr(signal, name)
    with _child(_STUCK_WRITE, stdout=subprocess.PIPE) as proc:
        _wait_until(proc, lambda: _pipe_full(proc.stdout.fileno()), "writing")
        proc.send_signal(signum)
        time.sleep(0.5)
        assert proc.poll() is None  # held back: the write goes on
        proc.send_signal(signum)
        assert proc.wait(30) == 128 + signum


_BLOCKED_IN_C = """
import sys
import cv2
from candidefit.util.signals import signals_raise

with signals_raise(on_stuck=lambda signum: print(f"stuck {signum}", file=sys.stderr, flush=True)):
    cv2.VideoCapture(sys.argv[1])  # a FIFO: the open waits for a writer, in C code
"""


@linux
@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_call_blocked_in_c_code(tmp_path, name):
    """OpenCV opening a FIFO blocks in C code, where no Python handler runs (the call restarts its
    open): signals_raise's watchdog ends the process (on_stuck, then 128 + signal) soon after
    the signal, instead of never."""
    pytest.importorskip("cv2")
    signum = getattr(signal, name)
    os.mkfifo(tmp_path / "pipe.mp4")
    with _child(_BLOCKED_IN_C, tmp_path / "pipe.mp4", stderr=subprocess.PIPE, text=True) as proc:
        _wait_until(proc, lambda: _waits_on_a_fifo(proc.pid), "opening the FIFO")
        proc.send_signal(signum)
        assert proc.wait(30) == 128 + signum
        assert proc.stderr.read() == f"stuck {signum}\n"


_TRACK_BLOCKED = """
import sys
import candidefit.photo.live as live
from candidefit.cli.app import main

live.check_source = lambda source: None  # let OpenCV open the FIFO (track refuses it at once)
sys.exit(main(["track", "--source", sys.argv[1], "-o", sys.argv[2]]))
"""


@linux
def test_a_command_blocked_in_c_code_ends_on_sigterm_with_one_line(tmp_path):
    """``track`` blocked in OpenCV's open (its C stderr silenced meanwhile): SIGTERM ends it with
    status 143 and its one line on stderr."""
    pytest.importorskip("cv2")
    os.mkfifo(tmp_path / "pipe.mp4")
    with _child(_TRACK_BLOCKED, tmp_path / "pipe.mp4", tmp_path / "out", stderr=subprocess.PIPE, text=True) as proc:
        _wait_until(proc, lambda: _waits_on_a_fifo(proc.pid), "opening the FIFO")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 143
        assert proc.stderr.read().splitlines()[-1] == ("candidefit: interrupted (SIGTERM) while blocked in a library "
                                                       "call: ended at once; the outputs written before are complete")


_COMMIT = """
import sys
from candidefit.io.fileset import FileSet
from candidefit.util.signals import Interrupted, signals_raise

with signals_raise():
    try:
        with FileSet(sys.argv[1], "x.json") as fs:
            fs.temp("x_a.bin").write_bytes(b"a")
            fs.commit({"outputs": {"files": fs.listing()}})
    except Interrupted as exc:
        sys.exit(128 + exc.signum)
"""


@linux
def test_sigterm_ends_a_commit_waiting_for_the_folder_lock(tmp_path):
    """A commit waits for the folder's flock (another process reads a snapshot); SIGTERM then
    ends it at once (exit 143, nothing committed, its temporary file removed): the wait is not
    inside the signals-deferred commit, where the signal would only be noted and flock restarted."""
    fd = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with _child(_COMMIT, tmp_path) as proc:
            _wait_until(proc, lambda: _waits_for_a_flock(proc.pid), "waiting for the lock")
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 143
    finally:
        os.close(fd)
    assert os.listdir(tmp_path) == []


def test_a_signal_while_the_watchdog_starts_is_raised_once_it_is_up(monkeypatch):
    """A SIGINT inside the watchdog's start (Thread.start's locks) is raised as Interrupted once the
    handlers and the watchdog are up, and both are undone: raised in there it broke threading's
    lock (a kill test's run ended 'RuntimeError: release unlocked lock', exit 98)."""
    import threading

    from candidefit.util import signals

    start = signals._Watchdog.start

    def start_with_a_signal(handler, on_stuck):
        os.kill(os.getpid(), signal.SIGINT)
        return start(handler, on_stuck)

    monkeypatch.setattr(signals._Watchdog, "start", staticmethod(start_with_a_signal))
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    wakeup = signal.set_wakeup_fd(-1)  # another's (an earlier test's asyncio loop) is kept: put back
    signal.set_wakeup_fd(wakeup)
    with pytest.raises(signals.Interrupted) as caught:
        with signals.signals_raise():
            pytest.fail("the block must not run")
    assert caught.value.signum == signal.SIGINT
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert signal.set_wakeup_fd(wakeup) == wakeup  # the watchdog's wake-up fd is unset again
    time.sleep(0.2)
    assert not [t for t in threading.enumerate() if t.name == "candidefit-signals"]


def test_quiet_forks_leave_the_signals_to_the_parent():
    """A process forked inside quiet_forks (batch's Dask workers) ignores SIGINT, takes SIGTERM's
    default action and has no wake-up fd (a SIGTERM to batch's process group printed the workers'
    tracebacks); the parent's Ctrl-C meanwhile is held back and raised on leaving (it was lost)."""
    from candidefit.util.signals import Interrupted, quiet_forks, signals_raise

    reached = False
    with pytest.raises(Interrupted):
        with signals_raise(), quiet_forks():
            pid = os.fork()
            if pid == 0:
                quiet = (signal.getsignal(signal.SIGINT) is signal.SIG_IGN
                         and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL and signal.set_wakeup_fd(-1) == -1)
                os._exit(0 if quiet else 1)
            os.kill(os.getpid(), signal.SIGINT)
            reached = True  # held back: the block goes on
    assert reached
    assert os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == 0


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_quiet_forks_hold_the_parents_signals_back(name):
    """Inside the block a SIGINT or SIGTERM only is noted (no KeyboardInterrupt inside fork
    handlers); it is delivered, by the handler in place before, when the block ends."""
    import signal

    from candidefit.util.signals import Interrupted, quiet_forks, signals_raise

    signum = getattr(signal, name)
    reached_end = False
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # even if started with SIGINT ignored
    try:
        with signals_raise():
            handler = signal.getsignal(signum)
            with pytest.raises(Interrupted) as exc, quiet_forks():
                signal.raise_signal(signum)
                reached_end = True
            assert signal.getsignal(signum) is handler  # restored
        assert reached_end and exc.value.signum == signum
        reached_end = False
        with pytest.raises(KeyboardInterrupt):  # outside signals_raise: Python's default SIGINT handler
            with quiet_forks():
                signal.raise_signal(signal.SIGINT)
                reached_end = True
        assert reached_end
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    finally:
        signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize("where", ["__del__", "weakref callback"])
def test_a_signal_inside_a_finalizer_is_raised_after_it(where):
    """A SIGTERM raised in a ``__del__`` or a weakref callback, where Python can only print it
    ("Exception ignored in ...") and the signal was lost, is sent again by the watchdog and raised
    after it (seen at the end of a fit, in llvmlite's finalizer, and in batch, in a WeakSet's
    callback)."""
    import gc
    import signal
    import weakref

    from candidefit.util.signals import Interrupted, signals_raise

    def work():
        signal.raise_signal(signal.SIGTERM)  # raised here, it ends the finalizer: Python can only print it

    class Finalized:
        def __del__(self):
            work()

    class Plain:
        pass

    outer = signal.set_wakeup_fd(-1)  # an earlier test's (asyncio's) wake-up fd would keep the watchdog off
    hook = sys.unraisablehook
    try:
        with pytest.raises(Interrupted) as exc, signals_raise():
            x = Finalized() if where == "__del__" else Plain()
            ref = weakref.ref(x, lambda _r: work()) if where != "__del__" else None
            del x
            gc.collect()
            time.sleep(5)  # the signal comes back within 0.1 s
        assert ref is None or ref() is None
    finally:
        signal.set_wakeup_fd(outer)
    assert exc.value.signum == signal.SIGTERM  # sent again and raised in the sleep: not lost, not printed
    assert sys.unraisablehook is hook  # put back
