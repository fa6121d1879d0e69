"""Run ``candidefit.cli.app.main`` in a forked child process, for tests that kill it or that must
survive a crash (a SIGSEGV kills only the child).

The child starts from the test process's state (modules imported, and whatever the test
patched, e.g. a prebuilt face detector), so a run costs its work and no start-up. Its file
descriptors 1 and 2 go to files, so C-level output (``libpng error: ...``) is seen too.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import candidefit.cli.app  # noqa: F401 - imported once here, not in every child

__all__ = ["Child", "start_cli", "run_cli", "TIMEOUT_EXIT"]

TIMEOUT_EXIT = -999


@dataclass
class Child:
    pid: int
    out: Path
    err: Path
    started: float
    status: int | None = None
    #: CPU seconds (user + system) the child used, once it has been waited for.
    cpu_s: float | None = None

    def wait(self, timeout: float = 120.0) -> int:
        """Exit status (negative: killed by that signal); SIGKILLed after ``timeout`` s
        (status :data:`TIMEOUT_EXIT`). Sets :attr:`cpu_s`."""
        deadline = time.monotonic() + timeout
        while self.status is None:
            pid, st, usage = os.wait4(self.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(st)
                self.cpu_s = usage.ru_utime + usage.ru_stime
                break
            if time.monotonic() > deadline:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
                self.status = TIMEOUT_EXIT
                break
            time.sleep(0.005)
        return self.status

    def cpu_seconds(self) -> float | None:
        """CPU seconds the running child has used so far (from /proc, in clock ticks), or None
        once it has exited."""
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return None
        if fields[0] == "Z":
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def wait_for_cpu(self, seconds: float, timeout: float = 120.0) -> None:
        """Return once the child has used ``seconds`` of CPU time, or has exited (or after
        ``timeout`` s): a moment of its run that a loaded machine does not move, unlike a sleep."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            used = self.cpu_seconds()
            if used is None or used >= seconds:
                return
            time.sleep(0.002)

    def send(self, sig: int) -> None:
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            pass

    @property
    def stdout(self) -> str:
        return self.out.read_bytes().decode("utf-8", "replace")

    @property
    def stderr(self) -> str:
        return self.err.read_bytes().decode("utf-8", "replace")

    @property
    def error_lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.startswith("candidefit: error:")]


_counter = [0]


def start_cli(args, logdir: Path, cwd: Path | None = None) -> Child:
    """Fork and run ``candidefit ARGS`` in the child; returns at once."""
    _counter[0] += 1
    out = Path(logdir) / f"run{_counter[0]}.out"
    err = Path(logdir) / f"run{_counter[0]}.err"
    argv = [os.fsdecode(a) if isinstance(a, bytes) else str(a) for a in args]
    sys.stdout.flush()
    sys.stderr.flush()
    signals = {signal.SIGINT, signal.SIGTERM}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, signals)  # held until the child is ready
    pid = os.fork()
    if pid:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    if pid == 0:  # the child: never returns
        code = 97
        try:
            fo = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            fe = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fo, 1)
            os.dup2(fe, 2)
            sys.stdout = open(1, "w", encoding="utf-8", closefd=False)
            sys.stderr = open(2, "w", encoding="utf-8", errors="backslashreplace", closefd=False)
            signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a fresh interpreter
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            if cwd is not None:
                os.chdir(cwd)
            from candidefit.cli.app import main

            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            code = main(argv)
        except KeyboardInterrupt:  # in the few bytecodes before main() was entered
            print("candidefit: interrupted (SIGINT) [test harness: before candidefit.cli.app.main]", file=sys.stderr)
            code = 130
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - report anything, then exit
            traceback.print_exc()
            code = 98
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    return Child(pid, out, err, time.monotonic())


def run_cli(args, logdir: Path, timeout: float = 120.0, cwd: Path | None = None) -> Child:
    """Run ``candidefit ARGS`` in a forked child to its end (or ``timeout``)."""
    child = start_cli(args, logdir, cwd)
    child.wait(timeout)
    return child
