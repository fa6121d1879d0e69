"""Worker processes for ``Fitter.fit_many`` and the experiments: :func:`map_in_workers` (results in
input order, whatever the number of workers) on a :class:`WorkerPool` that a caller may hold;
Ctrl-C and errors terminate the workers at once, a dead worker is one CandidefitError
(docs/research/robustness.md)."""

from __future__ import annotations

import functools
import os
import weakref
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from candidefit.errors import CandidefitError, whole_number
from candidefit.util.signals import quiet_forks
from candidefit.util.words import counted

__all__ = ["WorkerPool", "check_jobs", "capped_jobs", "map_in_workers", "usable_cpus",
           "chunk_size_for"]


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


#: This worker process's ``[state, start barrier]`` (set by :func:`_init_worker`).
_worker_state: list = []


def _init_worker(box: list, barrier: Any, warning_filters: list, controller: Any) -> None:
    """Worker set-up: SIGINT ignored, SIGTERM's default action, the caller's warning filters, one BLAS
    thread (through ``controller``, the caller's threadpoolctl controller, when given), then the
    state (the one item of ``box``, which the caller empties once every worker has started) and
    the barrier of :func:`_once_per_worker`."""
    import signal
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the caller's raising handler: terminate() ends it
    warnings.filters[:] = warning_filters  # type: ignore[index]  # typeshed: a Sequence; it is a list
    if controller is not None:
        controller.limit(limits=1)  # in force for the worker's life (nothing restores it)
    else:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    _worker_state[:] = [box[0], barrier]


def _once_per_worker(fn: Callable | None, timeout: float) -> tuple[int, Any]:
    """One of the tasks of :meth:`WorkerPool.each`: wait until every worker holds one (so each
    runs exactly one), then ``(process id, fn(state))`` (None without ``fn``)."""
    state, barrier = _worker_state
    barrier.wait(timeout)
    return os.getpid(), None if fn is None else fn(state)


def worker_cpu_seconds(state: Any) -> float:
    """The CPU time of the worker process that runs it (for :meth:`WorkerPool.each`)."""
    import time

    return time.process_time()


def _run_chunk(chunk: tuple[int, Callable, Sequence]) -> tuple[int, list]:
    """``(start, [fn(state, t) for t in tasks])`` of a chunk ``(start, fn, tasks)``, with this worker's state."""
    start, fn, tasks = chunk
    state = _worker_state[0]
    return start, [fn(state, t) for t in tasks]


def check_jobs(jobs: Any) -> int:
    """``jobs`` (a whole number >= 1, a NumPy integer too, not a bool) as an int; InputError
    (``param='jobs'``) otherwise.

    >>> import numpy as np
    >>> check_jobs(np.int64(3))
    3
    """
    return whole_number(jobs, "jobs")


def capped_jobs(jobs: Any, name: str = "jobs", warn: Callable[[str], None] | None = None) -> int:
    """:func:`check_jobs`'s ``jobs``, at most the :func:`usable_cpus` (more workers than CPUs only
    add start-up and switching); when capped, one line ``NAME N is more than ...`` to ``warn``
    (default: a UserWarning at the caller's caller)."""
    jobs, n = check_jobs(jobs), usable_cpus()
    if jobs > n:
        import warnings

        message = f"{name} {jobs} is more than the {counted(n, 'usable CPU')}; using {n}"
        if warn is None:
            warnings.warn(message, UserWarning, stacklevel=3)
        else:
            warn(message)
    return min(jobs, n)


def chunk_size_for(n_tasks: int, jobs: int, per_worker: int = 8, largest: int = 256) -> int:
    """The default chunk size of :func:`map_in_workers`: about ``per_worker`` chunks per worker, at
    most ``largest`` tasks, at least 1.

    >>> chunk_size_for(1000, 4), chunk_size_for(3, 4)
    (32, 1)
    """
    return max(1, min(largest, -(-int(n_tasks) // max(1, int(jobs) * per_worker))))


def _run_first(fn: Callable, task: Any, state: Any) -> None:
    fn(state, task)


def map_in_workers(fn: Callable, tasks: Sequence, jobs: int, state: Any = None, chunk_size: int | None = None,
                   progress: Callable[[int, int], None] | None = None, what: str = "an evaluation",
                   warm_up: bool = False) -> list:
    """``[fn(state, t) for t in tasks]`` by ``jobs`` worker processes (in this process when ``jobs`` is
    1 or there is one task), each given ``state`` once and running chunks of ``chunk_size`` tasks;
    in input order. ``fn`` must be a module-level function; ``progress(done, total)`` after each
    chunk; ``what`` names the pool in the error of a dead worker (CandidefitError); ``warm_up``:
    each worker (or this process) first runs the first task once, its result dropped (the first
    fits load the kernels: the timed ones come after)."""
    tasks = list(tasks)
    total = len(tasks)
    first = functools.partial(_run_first, fn, tasks[0]) if warm_up and tasks else None
    if jobs <= 1 or total <= 1:
        from threadpoolctl import threadpool_limits

        out = []
        with threadpool_limits(1):
            if first is not None:
                first(state)
            for t in tasks:
                out.append(fn(state, t))
                if progress is not None:
                    progress(len(out), total)
        return out
    with WorkerPool(min(int(jobs), total), state, warm_up=first, what=what) as pool:
        return pool.map(fn, tasks, chunk_size, progress)


class WorkerPool:
    """``jobs`` worker processes (one BLAS thread each) holding ``state`` (given once; each runs
    ``warm_up(state)`` at its start), running :meth:`map` calls until :meth:`close`; a context
    manager. Ctrl-C or an error during a map terminates the workers and closes the pool; a dead
    worker is one CandidefitError. ``start_timeout``: seconds a started worker waits for the others."""

    def __init__(self, jobs: int, state: Any = None, warm_up: Callable | None = None, what: str = "a worker",
                 start_timeout: float = 300.0):
        import multiprocessing
        import warnings

        jobs = check_jobs(jobs)
        self.what = what
        controller = None
        if multiprocessing.get_start_method() == "fork":  # inherited, not pickled
            from threadpoolctl import ThreadpoolController

            controller = ThreadpoolController()
        box = [state]  # emptied once every worker has it: the pool keeps no reference to the state
        barrier = multiprocessing.get_context().Barrier(jobs)
        self.jobs = jobs
        self._timeout = float(start_timeout)
        self._ex: ProcessPoolExecutor | None = ProcessPoolExecutor(
            max_workers=jobs, initializer=_init_worker,
            initargs=(box, barrier, list(warnings.filters), controller))
        self._finalizer = weakref.finalize(self, _shutdown_in_owner, self._ex, os.getpid())
        try:
            with quiet_forks():  # the workers are forked in here (at the first submit)
                started = self._submit_each(warm_up)
            #: The workers' process ids.
            self.pids = tuple(sorted(pid for pid, _ in self._results_of_each(started)))
        finally:
            box.clear()

    def each(self, fn: Callable) -> list:
        """``fn(state)`` run once in every worker, in the order of :attr:`pids`."""
        by_pid = dict(self._results_of_each(self._submit_each(fn)))
        return [by_pid[pid] for pid in self.pids]

    def _submit_each(self, fn: Callable | None) -> list:
        ex = self._open()
        try:
            return [ex.submit(_once_per_worker, fn, self._timeout) for _ in range(self.jobs)]
        except BaseException as exc:
            self._fail(exc)
            raise

    def _results_of_each(self, futures: list) -> list:
        import threading

        try:
            return [fut.result() for fut in futures]
        except threading.BrokenBarrierError:
            self._terminate()
            raise CandidefitError(f"{self.what} workers did not all answer within {self._timeout:g} s") from None
        except BaseException as exc:
            self._fail(exc)
            raise

    def _open(self) -> ProcessPoolExecutor:
        """The executor, or CandidefitError when the pool is closed."""
        if self._ex is None:
            raise CandidefitError(f"{self.what} pool is closed (closed, or a worker died or was interrupted); "
                                  "start new workers")
        return self._ex

    def _fail(self, exc: BaseException) -> None:
        """After ``exc`` (Ctrl-C, a dead worker, an error of a task): the workers terminated at
        once; a dead worker (``BrokenProcessPool``) raised as one CandidefitError."""
        self._terminate()
        if isinstance(exc, BrokenProcessPool):  # killed: out of memory, a signal
            raise CandidefitError(f"{self.what} worker process died ({exc}); nothing was written; "
                                  "try fewer jobs") from None

    @property
    def running(self) -> bool:
        """Whether the workers are there (not closed, not terminated after an error)."""
        return self._ex is not None

    def map(self, fn: Callable, tasks: Sequence, chunk_size: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> list:
        """``[fn(state, t) for t in tasks]`` by the workers in chunks of ``chunk_size`` (default
        :func:`chunk_size_for`), in input order; ``progress(done, total)`` after each chunk."""
        from contextlib import closing

        tasks = list(tasks)
        parts: dict[int, list] = {}
        done = 0
        with closing(self.map_chunks(fn, tasks, chunk_size)) as chunks:  # Ctrl-C in progress: workers go too
            for start, part in chunks:
                parts[start] = part
                done += len(part)
                if progress is not None:
                    progress(done, len(tasks))
        return [r for start in sorted(parts) for r in parts[start]]

    def map_chunks(self, fn: Callable, tasks: Sequence, chunk_size: int | None = None) -> Generator:
        """Yield ``(start, results)`` per chunk of ``tasks`` as the workers finish them; close the
        generator when stopping early (the workers are then terminated)."""
        ex = self._open()
        tasks = list(tasks)
        size = chunk_size_for(len(tasks), self.jobs) if chunk_size is None else max(1, int(chunk_size))
        try:
            futures = [ex.submit(_run_chunk, (i, fn, tasks[i:i + size])) for i in range(0, len(tasks), size)]
            for fut in as_completed(futures):
                yield fut.result()
        except BaseException as exc:  # Ctrl-C, a dead worker, an error of fn, closed early: the workers go
            self._fail(exc)
            raise

    def close(self) -> None:
        """Stop the workers and wait for them to exit (idle: between maps nothing is queued)."""
        ex, self._ex = self._ex, None
        if ex is not None:
            self._finalizer.detach()
            ex.shutdown(wait=True, cancel_futures=True)

    def _terminate(self) -> None:
        ex, self._ex = self._ex, None
        if ex is not None:
            self._finalizer.detach()
            _terminate_workers(ex)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _shutdown_in_owner(ex: ProcessPoolExecutor, owner_pid: int) -> None:
    """A garbage-collected pool's finalizer: let the workers exit (without waiting here, which a
    collection in any thread could not always do); in a forked copy of the owner, nothing."""
    if os.getpid() == owner_pid:
        ex.shutdown(wait=False, cancel_futures=True)


def _terminate_workers(ex: ProcessPoolExecutor) -> None:
    """Kill the running workers and cancel what is queued (``terminate_workers`` from Python
    3.14; before it, through the executor's table of worker processes)."""
    import threading

    # The executor's manager thread closes its wake-up pipe as it ends; at interpreter exit
    # concurrent.futures writes to that pipe unlocked (CPython 3.11), and a close in between is
    # an "Exception ignored ... Bad file descriptor" traceback after Ctrl-C: wait for it below
    # (taken now: shutdown() forgets it).
    manager = getattr(ex, "_executor_manager_thread", None)
    results = getattr(ex, "_result_queue", None)  # taken now too: shutdown() forgets it
    terminate = getattr(ex, "terminate_workers", None)
    if terminate is not None:
        terminate()
    else:
        procs = list((getattr(ex, "_processes", None) or {}).values())
        for proc in procs:
            proc.terminate()
        ex.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.join(timeout=2)
    # A worker killed while writing its result leaves a partial message that the manager thread
    # then waits on for ever (and, at exit, the interpreter with it): the parent never writes to the
    # result pipe, so closing its end gives that read an EOF once the workers are gone.
    writer = getattr(results, "_writer", None)
    if writer is not None and not writer.closed:
        writer.close()
    if manager is not None and manager is not threading.current_thread():
        manager.join(timeout=5)
