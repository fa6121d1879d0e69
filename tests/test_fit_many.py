"""``Fitter.fit_many`` with workers the Fitter holds (``start_workers``): the same results as
``fit`` bit for bit for any number of workers, the workers reused across calls, and none left
after ``close``, a context's exit, garbage collection, a dead worker or Ctrl-C."""

from __future__ import annotations

import gc
import json
import multiprocessing
import os
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from candidefit.errors import CandidefitError, InputError
from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
from candidefit.fit.fitter import Fitter
from candidefit.util.workers import WorkerPool, worker_cpu_seconds

pytestmark = pytest.mark.skipif(multiprocessing.get_start_method() != "fork",
                                reason="the tests count the forked worker processes")


@pytest.fixture(scope="module")
def faces(model):
    """The bench's first 12 synthetic faces (iBUG-68, 640 x 480)."""
    scheme, faces = benchmark_faces(model, 12, seed=0)
    return scheme, faces


def _json(r) -> str:
    d = r.to_dict()
    assert d.pop("time_s") > 0
    return json.dumps(d)


def _children() -> set[int]:
    """The process ids of this process's live children (the finished ones are reaped)."""
    return {p.pid for p in multiprocessing.active_children()}


def _wait_for_no_children(seconds: float = 5.0) -> None:
    deadline = time.monotonic() + seconds
    while _children() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _children() == set()


def test_held_workers_give_the_results_of_fit_and_are_reused(model, faces):
    scheme, lms = faces
    assert _children() == set()
    fitter = Fitter(model, scheme, method="DLT-S-lambda")
    batch = [(lms[i % 12] + 2.0 * i, IMAGE_SIZE if i % 4 else None) for i in range(40)]
    singles = [_json(fitter.fit(f, size)) for f, size in batch]
    for jobs in (1, 2):
        with fitter.start_workers(jobs) as pool:
            assert pool.running and pool.jobs == jobs and len(set(pool.pids)) == jobs
            assert _children() == set(pool.pids)
            cpu0 = pool.each(worker_cpu_seconds)
            for call_jobs in (None, jobs, None):  # the held workers, three calls
                assert [_json(r) for r in fitter.fit_many(batch, jobs=call_jobs)] == singles
            assert _children() == set(pool.pids)  # no other process was started
            cpu1 = pool.each(worker_cpu_seconds)
            assert len(cpu1) == jobs and all(b > a for a, b in zip(cpu0, cpu1, strict=True))
            # another number of jobs: this process (1) or workers for this call (2), the held ones kept
            other = 2 if jobs == 1 else 1
            assert [_json(r) for r in fitter.fit_many(batch[:9], jobs=other)] == singles[:9]
            assert _children() == set(pool.pids) and pool.running
            assert fitter.fit_many([], jobs=None) == []
        assert not pool.running
        _wait_for_no_children(0.5)  # close waits for the workers' exit
    # the pool gone, jobs=None is this process again
    assert [_json(r) for r in fitter.fit_many(batch[:5])] == singles[:5] and _children() == set()


def test_a_bad_face_is_its_error_and_the_workers_stay(model, faces):
    scheme, lms = faces
    with Fitter(model, scheme) as fitter:
        pool = fitter.start_workers(2)
        bad = [(f, IMAGE_SIZE) for f in lms] * 3
        bad[20] = (lms[0][:10], None)
        bad[31] = (lms[0][:11], None)
        with pytest.raises(InputError) as exc:  # the first in input order, by its index
            fitter.fit_many(bad)
        assert str(exc.value) == ("input 20: 10 landmarks given, but the scheme 'ibug68' has 68 points (and 1 more "
                                  "failed input)") and exc.value.param == "landmarks"
        assert pool.running and _children() == set(pool.pids)
        assert len(fitter.fit_many(bad[:20])) == 20
        with pytest.raises(InputError, match="jobs must be"):
            fitter.fit_many(bad, jobs=0)
        with pytest.raises(InputError, match=r"^batch must hold one landmark array per face, got one \(68, 2\) "
                                             r"array: pass \[landmarks\] for one face$") as exc:
            fitter.fit_many(lms[0])
        assert exc.value.param == "batch"
        with pytest.raises(InputError, match=r"got one face's 68 points: pass \[landmarks\] for one face$"):
            fitter.fit_many(lms[0].tolist())
        with pytest.raises(InputError, match=r"got one \(landmarks, image_size\) pair: pass \[\(landmarks, "
                                             r"image_size\)\] for one face$"):
            fitter.fit_many((lms[0], IMAGE_SIZE))
        with pytest.raises(InputError, match=r"^input 0: landmarks must be a numeric array"):  # a ragged face
            fitter.fit_many(([[1.0, 2.0], [3.0]], IMAGE_SIZE))
        with pytest.raises(InputError, match="jobs must be"):
            fitter.start_workers(True)
        first = pool.pids
        again = fitter.start_workers(2)  # a new pool replaces (closes) the held one
        assert not pool.running and again.running and set(again.pids).isdisjoint(first)
    assert not again.running  # the Fitter's context closed it
    _wait_for_no_children(0.5)


def test_a_garbage_collected_fitter_leaves_no_worker(model, faces):
    scheme, lms = faces
    fitter = Fitter(model, scheme)
    pids = fitter.start_workers(2).pids
    assert len(fitter.fit_many(lms)) == 12 and _children() == set(pids)
    del fitter
    gc.collect()
    _wait_for_no_children()


def test_a_dead_worker_is_one_error_and_closes_the_pool(model, faces):
    scheme, lms = faces
    fitter = Fitter(model, scheme)
    one = [_json(r) for r in fitter.fit_many(lms[:4], jobs=1)]
    pool = fitter.start_workers(2)
    os.kill(pool.pids[0], signal.SIGKILL)
    time.sleep(0.2)
    with pytest.raises(CandidefitError, match="a fit_many worker process died"):
        fitter.fit_many(lms * 5)
    assert not pool.running
    _wait_for_no_children()
    with pytest.raises(CandidefitError, match="pool is closed"):
        pool.map(_square, [1, 2])
    # later calls run without the dead pool (here: in this process)
    assert [_json(r) for r in fitter.fit_many(lms[:4])] == one and _children() == set()


def _square(state, t):
    return state, t * t


def _die_at(state, t):
    if t == 5:
        os._exit(9)
    return t


def test_worker_pool_map_order_and_a_worker_dying_mid_map():
    with WorkerPool(2, state=3, what="a test") as pool:
        assert pool.map(_square, range(17), chunk_size=3) == [(3, t * t) for t in range(17)]
        assert pool.each(_square_state) == [9, 9]
        with pytest.raises(CandidefitError, match="a test worker process died"):
            pool.map(_die_at, range(12), chunk_size=2)
        assert not pool.running
    _wait_for_no_children()


def _square_state(state):
    return state * state


@pytest.mark.slow
def test_ctrl_c_during_fit_many_terminates_the_held_workers(model, faces):
    """SIGINT to this process while the held workers fit: KeyboardInterrupt at once, the
    workers terminated (they ignore SIGINT themselves: the caller alone handles it)."""
    scheme, lms = faces
    fitter = Fitter(model, scheme)
    pool = fitter.start_workers(2)
    batch = lms * 500  # 6,000 faces: seconds of fitting
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    try:
        t0 = time.monotonic()
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            fitter.fit_many(batch)
        assert time.monotonic() - t0 < 3
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, before)
    assert not pool.running
    _wait_for_no_children()
    r = fitter.fit_many(lms[:2])  # usable again (this process)
    assert len(r) == 2 and all(np.isfinite(x.diagnostics.mse_px2) for x in r)


def test_jobs_above_the_usable_cpus_are_capped_with_one_warning(model, faces, monkeypatch):
    import candidefit.util.workers as workers

    scheme, lms = faces
    fitter = Fitter(model, scheme)
    monkeypatch.setattr(workers, "usable_cpus", lambda: 1)
    monkeypatch.setattr(workers, "WorkerPool", None)  # one CPU: no worker is started
    with pytest.warns(UserWarning) as record:
        got = fitter.fit_many(lms[:3], jobs=24)
    assert [str(w.message) for w in record] == ["jobs 24 is more than the 1 usable CPU; using 1"]
    assert record[0].filename == __file__  # the caller's line
    assert [_json(r) for r in got] == [_json(fitter.fit(f)) for f in lms[:3]] and _children() == set()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(fitter.fit_many(lms[:2], jobs=1)) == 2  # within the CPUs: no warning


@pytest.mark.parametrize("bad", [0, -2, 1.5, 2.0, True, "2", None])
def test_jobs_is_checked_once_with_the_librarys_message(model, faces, bad):
    """One check of ``jobs`` (util.workers.check_jobs): WorkerPool, Fitter.start_workers,
    fit_many, EvaluationConfig and the prior study refuse the same values with the same message, naming
    ``jobs``, before any worker starts; a NumPy integer is a whole number."""
    from candidefit.evaluation.prior_study import run_prior_study
    from candidefit.evaluation.protocol import EvaluationConfig
    from candidefit.util.workers import check_jobs

    scheme, lms = faces
    message = f"jobs must be a whole number >= 1, got {bad!r}"
    calls = [lambda: check_jobs(bad), lambda: WorkerPool(bad)]
    fitter = Fitter(model, scheme)
    calls += [lambda: fitter.start_workers(bad)]
    if bad is not None:  # fit_many(jobs=None): the held workers or this process
        calls += [lambda: fitter.fit_many(lms[:2], jobs=bad)]
        calls += [lambda: EvaluationConfig(jobs=bad).validated()]
        calls += [lambda: run_prior_study(model, configs=[], jobs=bad)]  # before any face is read
    for call in calls:
        with pytest.raises(InputError) as exc:
            call()
        assert str(exc.value) == message and exc.value.param == "jobs"
    assert fitter._pool is None and _children() == set()
    assert check_jobs(np.int64(2)) == 2 and type(check_jobs(np.int64(2))) is int


def _fails(state, task):
    raise ValueError(f"task {task} fails")


def test_a_terminated_pool_leaves_no_executor_thread():
    """After an error (as after Ctrl-C) the workers are terminated and the executor's manager
    thread has ended: none is left for concurrent.futures' exit hook to race with (CPython
    3.11 wrote to its closed wake-up pipe: a 'Bad file descriptor' traceback after Ctrl-C)."""
    import threading

    def managers() -> set:
        return {t for t in threading.enumerate() if type(t).__name__ == "_ExecutorManagerThread"}

    before, children = managers(), _children()  # (another test's held workers may still run)
    pool = WorkerPool(1, what="a test")
    ours = managers() - before
    with pytest.raises(ValueError, match="task 0 fails"):
        pool.map(_fails, [0, 1])
    assert not pool.running
    assert len(ours) == 1 and not any(t.is_alive() for t in ours) and managers() <= before
    assert not set(pool.pids) & _children() and _children() <= children


def test_terminating_workers_ends_a_read_of_a_partial_result():
    """A worker killed while writing its result leaves a partial message in the result pipe; the
    executor's manager thread reading it must still end when the workers are terminated (it waited
    for ever before, and the interpreter with it at exit; Ctrl-C during fit_many took 5 s)."""
    import os
    import struct
    from concurrent.futures import ProcessPoolExecutor

    from candidefit.util.workers import _terminate_workers

    ex = ProcessPoolExecutor(1)
    assert ex.submit(int, "1").result() == 1  # started: the manager thread reads the result pipe
    manager = ex._executor_manager_thread
    os.write(ex._result_queue._writer.fileno(), struct.pack("!i", 1 << 20) + b"partial")  # 1 MiB announced
    t0 = time.monotonic()
    _terminate_workers(ex)
    assert not manager.is_alive() and time.monotonic() - t0 < 3
