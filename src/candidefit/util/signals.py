"""Signals: :func:`signals_raise` turns SIGTERM into an exception like SIGINT's, so every context
manager cleans up; :func:`signals_deferred` holds SIGINT/SIGTERM back during a commit."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

__all__ = ["Interrupted", "signal_of", "signals_raise", "signals_deferred", "quiet_forks"]

# --------------------------------------------------------------------------- signals


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which (exit status ``128 + signum``)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(signum).name)


def signal_of(exc: BaseException) -> signal.Signals:
    """The signal a KeyboardInterrupt stands for: an :class:`Interrupted`'s, else SIGINT.

    >>> signal_of(KeyboardInterrupt()).name, signal_of(Interrupted(signal.SIGTERM)).name
    ('SIGINT', 'SIGTERM')
    """
    return signal.Signals(getattr(exc, "signum", signal.SIGINT))


class _RaisingHandler:
    """The SIGINT/SIGTERM handler of :func:`signals_raise`: raises :class:`Interrupted`, or inside
    :func:`signals_deferred` records the signal to raise on leaving it."""

    def __init__(self) -> None:
        self.depth = 0
        self.pending: int | None = None
        self.calls = 0  # signals handled (the watchdog's count of those that reached Python)

    def __call__(self, signum, frame):  # noqa: ARG002 - signal handler API
        self.calls += 1
        if self.depth and self.pending is None:
            self.pending = int(signum)
            return  # the interrupted system call restarts (PEP 475): a held-back block goes on
        self.pending = None  # a second signal while one is held back: the block is stuck (a reader that
        raise Interrupted(signum)  # does not read, a lock never released): it is cut, as a kill would


_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: The byte that wakes the watchdog to send a signal again (no signal's number).
_RESEND = b"\xff"


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


#: Seconds a SIGINT/SIGTERM may wait for its Python handler before the main thread is taken to
#: be blocked in C code that never returns to Python (OpenCV opening a FIFO or a dead stream):
#: the process then ends at once (:class:`_Watchdog`).
STUCK_AFTER_S = 5.0


class _Watchdog:
    """A thread that ends the process (status ``128 + signum``, after ``on_stuck(signum)``) when a
    SIGINT/SIGTERM has not reached its Python handler for :data:`STUCK_AFTER_S` (the main thread
    blocked in C; docs/research/robustness.md)."""

    def __init__(self, handler: _RaisingHandler, on_stuck: Callable[[int], None] | None, r: int, w: int):
        self._handler, self._on_stuck, self._r, self._w = handler, on_stuck, r, w
        self._closed = False
        self._resend: int | None = None  # a signal Python could only print (catch_unraisable)
        try:  # stderr as it is now: the C call may have pointed fd 2 elsewhere (OpenCV's chatter silenced)
            self._stderr: int | None = os.dup(2)
        except OSError:
            self._stderr = None
        threading.Thread(target=self._run, name="candidefit-signals", daemon=True).start()

    @classmethod
    def start(cls, handler: _RaisingHandler, on_stuck: Callable[[int], None] | None) -> _Watchdog | None:
        """The watchdog on a new wake-up fd; None when another one is set (an asyncio loop's),
        which is left as it was."""
        r, w = os.pipe()
        os.set_blocking(w, False)
        old = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        if old != -1:
            signal.set_wakeup_fd(old)
            os.close(r)
            os.close(w)
            return None
        return cls(handler, on_stuck, r, w)

    def _run(self) -> None:
        arrived = 0
        while True:
            data = os.read(self._r, 64)
            if not data or 0 in data:  # closed: the block of signals_raise ended
                for fd in (self._r, self._stderr):
                    if fd is not None:
                        os.close(fd)
                return
            arrived += sum(b in _SIGNALS for b in data)
            deadline = time.monotonic() + STUCK_AFTER_S
            while self._handler.calls < arrived and not self._closed:
                if time.monotonic() > deadline:
                    signum = next(b for b in reversed(data) if b in _SIGNALS)
                    if self._on_stuck is not None:
                        if self._stderr is not None:
                            os.dup2(self._stderr, 2)
                        self._on_stuck(signum)
                    os._exit(128 + signum)
                time.sleep(0.05)
            if self._resend is not None and not self._closed:
                time.sleep(0.02)  # the finalizer or callback is done by then (else it comes back here)
                signum, self._resend = self._resend, None
                signal.pthread_kill(threading.main_thread().ident or 0, signum)

    def catch_unraisable(self, previous: Callable) -> Callable:
        """A ``sys.unraisablehook`` that takes an :class:`Interrupted` Python could only print (raised
        in a ``__del__`` or a weakref callback, and lost) and sends its signal again in a moment."""
        def hook(unraisable) -> None:
            exc = unraisable.exc_value
            if not isinstance(exc, Interrupted) or self._closed:
                return previous(unraisable)
            self._resend = exc.signum
            with suppress(OSError):
                os.write(self._w, _RESEND)
            return None

        return hook

    def close(self) -> None:
        self._closed = True  # nothing to watch any more (a signal now reaches the handler, or the restored one)
        signal.set_wakeup_fd(-1)
        os.write(self._w, b"\0")  # the thread's stop mark (forked children hold the pipe open too)
        os.close(self._w)


@contextmanager
def signals_raise(on_stuck: Callable[[int], None] | None = None) -> Iterator[None]:
    """While inside (main thread only), SIGINT and SIGTERM raise :class:`Interrupted` (a
    KeyboardInterrupt), so that cleanup runs; a signal that cannot reach Python ends the process
    after :data:`STUCK_AFTER_S` (``on_stuck(signum)`` first)."""
    if not _in_main_thread():
        yield
        return
    current = signal.getsignal(signal.SIGINT)
    outermost = not isinstance(current, _RaisingHandler)
    handler = current if isinstance(current, _RaisingHandler) else _RaisingHandler()
    old: dict = {}
    watchdog = None
    unraisable = sys.unraisablehook
    try:
        old = {s: signal.signal(s, handler) for s in _SIGNALS}
        # a signal while the watchdog starts (inside Thread.start's locks) is raised once it is up:
        # raised in there it broke threading's lock ("release unlocked lock")
        with signals_deferred():
            watchdog = _Watchdog.start(handler, on_stuck) if outermost else None
            if watchdog is not None:
                sys.unraisablehook = watchdog.catch_unraisable(unraisable)
        yield
    finally:  # a signal from here on still raises Interrupted, in this finally (callers catch it outside)
        if watchdog is not None:
            watchdog.close()
            sys.unraisablehook = unraisable
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while inside (a commit is never cut in the middle); inside
    :func:`signals_raise` the signal is raised as :class:`Interrupted` on leaving, a second one at
    once (a blocked block stays interruptible); elsewhere they are blocked and delivered on leaving."""
    if not _in_main_thread():
        yield
        return
    handler = signal.getsignal(signal.SIGINT)
    if not isinstance(handler, _RaisingHandler):
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        return
    handler.depth += 1
    try:
        yield
    finally:
        handler.depth -= 1
        if handler.depth == 0 and handler.pending is not None:
            signum, handler.pending = handler.pending, None
            raise Interrupted(signum)


#: How many :func:`quiet_forks` blocks this process is inside.
_quiet = 0


def _after_fork_in_child() -> None:
    global _quiet
    if _quiet:
        _quiet = 0
        signal.set_wakeup_fd(-1)  # the parent's watchdog pipe: no byte of the child's in it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


os.register_at_fork(after_in_child=_after_fork_in_child)


@contextmanager
def quiet_forks() -> Iterator[None]:
    """Processes forked while inside (a :class:`~candidefit.util.workers.WorkerPool`'s workers) ignore
    SIGINT and take SIGTERM's default action, with no wake-up fd: a Ctrl-C or a SIGTERM to the process
    group is the parent's to handle, without a worker's traceback. The parent's own
    SIGINT/SIGTERM are held back meanwhile (a signal inside the fork handlers would leave the logging
    lock taken) and delivered on leaving: raised inside :func:`signals_raise`, else given to the
    handler in place (main thread only)."""
    global _quiet
    _quiet += 1
    try:
        with _held_back():
            yield
    finally:
        _quiet -= 1


@contextmanager
def _held_back() -> Iterator[None]:
    """SIGINT and SIGTERM held back in the block and the first delivered on leaving (main thread)."""
    if not _in_main_thread():
        yield
        return
    if isinstance(signal.getsignal(signal.SIGINT), _RaisingHandler):
        with signals_deferred():
            yield
        return
    received: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: received.append(signum)) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if received:  # delivered now, as the handler in place before would have
            handler = previous[signal.Signals(received[0])]
            if callable(handler):  # called, not re-raised: one signal, one call
                handler(received[0], None)
            else:
                signal.raise_signal(received[0])
