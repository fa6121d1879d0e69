"""Worker processes of the experiments (:mod:`candidefit.evaluation.protocol`,
:mod:`candidefit.evaluation.prior_study`).

:func:`run_in_workers` runs a function over a list of tasks in a process pool and yields the
results as they finish, with the interrupt handling both experiments need: Ctrl-C (SIGINT)
reaches the whole process group, so the workers ignore it and the caller alone handles it; it is
held back while the workers are forked; on Ctrl-C or any error the queued tasks are cancelled and
the running workers terminated at once; a worker that dies is one :class:`CandidefitError`.

:func:`map_in_workers` is the map both ``Fitter.fit_many`` and ``candidefit evaluate`` run on:
each worker holds one ``state`` object (a Fitter, the evaluation's Fitters), given once when it
starts (inherited through ``fork``, not pickled per task), the tasks go in chunks and the results
come back in input order, so the output does not depend on the number of workers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any

from candidefit.errors import CandidefitError

__all__ = ["map_in_workers", "run_in_workers", "usable_cpus", "chunk_size_for"]


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _init_worker(initializer: Callable | None, initargs: tuple, warning_filters: list, controller: Any) -> None:
    """Worker set-up: SIGINT ignored (the caller alone handles Ctrl-C and terminates the
    workers), the caller's warning filters, one BLAS thread, then ``initializer(*initargs)``.

    ``controller``: the caller's threadpoolctl controller (a forked worker inherits it: setting
    the limit through it costs about 1 ms, making a new one in the worker about 9 ms), or None."""
    import signal
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warnings.filters[:] = warning_filters  # type: ignore[index]  # typeshed: a Sequence; it is a list
    if controller is not None:
        controller.limit(limits=1)  # in force for the worker's life (nothing restores it)
    else:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    if initializer is not None:
        initializer(*initargs)


#: The state of this worker process for :func:`map_in_workers` (set by its initializer).
_worker_state: list = []


def _set_worker_state(state: Any) -> None:
    _worker_state[:] = [state]


def _run_chunk(chunk: tuple[int, Callable, Sequence]) -> tuple[int, list]:
    """``(start, [fn(state, t) for t in tasks])`` of a chunk ``(start, fn, tasks)``, with this worker's state."""
    start, fn, tasks = chunk
    state = _worker_state[0]
    return start, [fn(state, t) for t in tasks]


def chunk_size_for(n_tasks: int, jobs: int, per_worker: int = 8, largest: int = 256) -> int:
    """The chunk size :func:`map_in_workers` uses by default: about ``per_worker`` chunks per
    worker (so a slow worker does not hold the others up at the end), at most ``largest`` tasks.

    Parameters
    ----------
    n_tasks, jobs : int
    per_worker, largest : int

    Returns
    -------
    int
        At least 1.
    """
    return max(1, min(largest, -(-int(n_tasks) // max(1, int(jobs) * per_worker))))


def map_in_workers(fn: Callable, tasks: Sequence, jobs: int, state: Any = None, chunk_size: int | None = None,
                   progress: Callable[[int, int], None] | None = None, what: str = "an evaluation") -> list:
    """``[fn(state, t) for t in tasks]``, computed by ``jobs`` worker processes (one BLAS thread
    each; in this process, with one BLAS thread, when ``jobs`` is 1 or there is one task).

    Every worker gets ``state`` once, at its start, and runs chunks of ``chunk_size``
    consecutive tasks; the results are put back in input order, so (for a deterministic ``fn``)
    the output is the same for any ``jobs``. Ctrl-C and errors behave as in :func:`run_in_workers`
    (the workers are terminated at once).

    Parameters
    ----------
    fn : callable(state, task)
        A module-level function (picklable).
    tasks : sequence
    jobs : int
        Worker processes (at most one per task is started).
    state : object, optional
        What each worker holds (e.g. a Fitter, with its precomputed setup).
    chunk_size : int, optional
        Tasks per chunk; default :func:`chunk_size_for`.
    progress : callable(done, total), optional
        Called in this process after each chunk (in the order they finish).
    what : str
        Names the pool in the error of a dead worker.

    Returns
    -------
    list
        ``fn(state, task)`` of every task, in the order of ``tasks``.

    Raises
    ------
    CandidefitError
        A worker process died.
    """
    from contextlib import closing

    tasks = list(tasks)
    total = len(tasks)
    if jobs <= 1 or total <= 1:
        from threadpoolctl import threadpool_limits

        out = []
        with threadpool_limits(1):
            for t in tasks:
                out.append(fn(state, t))
                if progress is not None:
                    progress(len(out), total)
        return out
    jobs = min(int(jobs), total)
    size = chunk_size_for(total, jobs) if chunk_size is None else max(1, int(chunk_size))
    chunks = [(i, fn, tasks[i:i + size]) for i in range(0, total, size)]
    parts: dict[int, list] = {}
    done = 0
    results = run_in_workers(_run_chunk, chunks, jobs, initializer=_set_worker_state, initargs=(state,), what=what)
    with closing(results):  # an exception here (Ctrl-C during progress) also terminates the workers at once
        for start, part in results:
            parts[start] = part
            done += len(part)
            if progress is not None:
                progress(done, total)
    return [r for start in sorted(parts) for r in parts[start]]


def run_in_workers(fn: Callable, tasks: Sequence, jobs: int, initializer: Callable | None = None,
                   initargs: tuple = (), what: str = "an evaluation") -> Generator:
    """Yield ``fn(task)`` of every task, computed by ``jobs`` worker processes, as they finish.

    If the caller stops early (Ctrl-C's ``KeyboardInterrupt``, an error; close the generator,
    e.g. with :func:`contextlib.closing`), the queued tasks are cancelled and the running workers
    terminated at once, instead of waiting for them.

    Parameters
    ----------
    fn : callable
        A module-level function (picklable) of one task.
    tasks : sequence
    jobs : int
        Worker processes.
    initializer : callable, optional
        Run once in each worker (after SIGINT, warning filters and BLAS threads are set).
    initargs : tuple
    what : str
        Names the pool in the error of a dead worker ("an evaluation worker process died").

    Yields
    ------
    object
        ``fn(task)``, in the order the tasks finish.

    Raises
    ------
    CandidefitError
        A worker process died (out of memory, a signal).
    """
    import multiprocessing
    import warnings

    controller = None
    if multiprocessing.get_start_method() == "fork":  # inherited, not pickled
        from threadpoolctl import ThreadpoolController

        controller = ThreadpoolController()
    ex = None
    try:
        with _sigint_deferred():  # the workers are forked in here
            ex = ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker,
                                     initargs=(initializer, tuple(initargs), list(warnings.filters), controller))
            futures = [ex.submit(fn, t) for t in tasks]
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except BrokenProcessPool as exc:  # a worker was killed (out of memory, a signal)
                raise CandidefitError(f"{what} worker process died ({exc}); nothing was written; "
                                      "try fewer jobs") from None
    except BaseException:
        if ex is not None:
            _terminate_workers(ex)
        raise
    ex.shutdown(wait=True)


@contextmanager
def _sigint_deferred():
    """Hold Ctrl-C (SIGINT) back while the block runs, then deliver it as it would have been.

    A ``KeyboardInterrupt`` raised while a worker process is forked lands in the interpreter's
    fork handlers (e.g. the one releasing the ``logging`` lock), where it is ignored and leaves
    the lock taken: the next fork then waits forever. Outside the main thread (where Python
    runs signal handlers) this does nothing.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:  # deliver it now, as the handler in place before would have
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous != signal.SIG_IGN:
                raise KeyboardInterrupt


def _terminate_workers(ex: ProcessPoolExecutor) -> None:
    """Kill the running workers and cancel what is queued (``terminate_workers`` from Python
    3.14; before it, through the executor's table of worker processes)."""
    terminate = getattr(ex, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    procs = list((getattr(ex, "_processes", None) or {}).values())
    for proc in procs:
        proc.terminate()
    ex.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(timeout=2)
