"""Run a batch on Dask (:func:`run`): plan the units, skip those on disk, send the rest to a
cluster (a scheduler's, or a local one started and always shut down here) and write each
partition as it comes back (the workers return its bytes)."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from candidefit.batch import dataset
from candidefit.batch.inputs import check_unchanged, record_inputs, unit_files
from candidefit.batch.plan import folder_inputs, keep_file_chunks, keep_whole_videos, plan_units
from candidefit.batch.scheduler import check_scheduler, scheduler_error
from candidefit.batch.units import FailedInput, MuctChunk, error_message
from candidefit.batch.work import PLUGIN_NAME, BatchConfig, WorkerState, partition_warnings, run_unit
from candidefit.errors import InputError, whole_number
from candidefit.fit.options import _real_option, merge_options
from candidefit.util.atomic import write_file
from candidefit.util.files import repeated_inputs
from candidefit.util.paths import output_folder, shown_path
from candidefit.util.signals import quiet_forks, signal_of
from candidefit.util.words import counted
from candidefit.util.workers import usable_cpus

__all__ = ["BatchHooks", "BatchSummary", "run", "BatchPlugin", "SCHEDULER_TIMEOUT_S"]

#: Seconds to wait for a scheduler given by address before giving up.
SCHEDULER_TIMEOUT_S = 10.0
#: Dask settings of the local cluster :func:`run` starts: no worker profiler, a 1 s tick, workers
#: forked by the fork server of :func:`start_fork_server` (docs/batch.md, "Where the time goes"); a
#: given scheduler keeps its own.
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                        "distributed.worker.multiprocessing-method": "forkserver"}
#: The modules the fork server imports once for every worker it forks.
FORK_SERVER_PRELOAD = ["candidefit.batch.forkserver_main", "distributed", "pyarrow.parquet", "candidefit.batch.work",
                       "candidefit.fit.fitter", "candidefit.fit.schemes"]


try:  # the plugin must be a WorkerPlugin for Client.register_plugin (Dask is an optional extra)
    from distributed.diagnostics.plugin import WorkerPlugin as _PluginBase
except ImportError:  # pragma: no cover - without the 'batch' extra run() refuses before any use
    _PluginBase = object  # type: ignore[assignment,misc]


class BatchPlugin(_PluginBase):
    """The Dask worker plugin that gives each worker its :class:`WorkerState` of ``model``."""

    name = PLUGIN_NAME

    def __init__(self, model):
        self.model = model
        self.state: WorkerState | None = None

    def setup(self, worker) -> None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)  # the fits' matrices are small: one BLAS thread per worker process
        self.state = WorkerState(self.model)

    def teardown(self, worker) -> None:
        self.state = None


@dataclass
class BatchSummary:
    """What the dataset holds (``units``, ``faces``, ``failures``, the first :data:`MAX_LISTED`
    ``failed`` lines) and what this run did (``seconds`` with the cluster's start-up)."""

    output: str
    units: int = 0
    units_run: int = 0
    faces: int = 0
    failures: int = 0
    failed: list[str] = field(default_factory=list)
    faces_run: int = 0
    seconds: float = 0.0
    faces_per_s: float = 0.0
    workers: int = 0
    scheduler: str = ""
    dashboard: str | None = None
    memory_per_worker_mb: list[float] = field(default_factory=list)
    complete: bool = True
    interrupted_by: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


MAX_LISTED = 20


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


@contextmanager
def _cluster(scheduler: str | None, workers: int | None) -> Iterator[SimpleNamespace]:
    """A Dask client of ``scheduler``, or of a local cluster of ``workers`` processes that it closes."""
    from distributed import Client

    c = SimpleNamespace(client=None, cluster=None, dashboard=None)
    try:
        if scheduler:
            try:
                c.client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise scheduler_error(scheduler, "cannot reach it", exc) from None
        else:
            import dask
            from distributed import LocalCluster

            start_fork_server()
            with quiet_forks(), dask.config.set(LOCAL_CLUSTER_CONFIG):  # a Ctrl-C held back till it has started
                c.cluster = LocalCluster(n_workers=workers or usable_cpus(), threads_per_worker=1, processes=True,
                                         host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                         silence_logs=logging.ERROR, worker_dashboard_address=None)
            c.client = Client(c.cluster)
        if _have("bokeh"):
            with suppress(Exception):  # a scheduler without a dashboard
                c.dashboard = c.client.dashboard_link
        yield c
    finally:
        levels = _silence_logs()  # the shutdown's connection errors are no news (a SIGTERM's traceback)
        try:
            if c.client is not None and c.cluster is not None:
                _on_workers(c.client, _silence_logs)  # our own workers only, never a user's cluster's
            for part in (c.client, c.cluster):
                if part is not None:
                    with suppress(Exception):  # closing what may already be gone
                        part.close()
        finally:
            for lg, level in levels:
                lg.setLevel(level)


def start_fork_server() -> None:
    """Start multiprocessing's fork server for the local cluster's workers, once per process: a new
    interpreter importing :data:`FORK_SERVER_PRELOAD` once, from which each worker is forked (single
    threaded: no lock of the client's threads is copied into a worker, as a fork of the client
    would). Started with SIGINT ignored (from the main thread), which it and its workers keep: a Ctrl-C
    is the client's to handle, without a worker's traceback; the workers do not run the client's main
    script again (:mod:`candidefit.batch.forkserver_main`)."""
    import multiprocessing
    import signal
    import threading
    from multiprocessing import forkserver, spawn

    from candidefit.batch.forkserver_main import CLIENT_MAIN_VAR

    multiprocessing.get_context("forkserver").set_forkserver_preload(FORK_SERVER_PRELOAD)
    main = spawn.get_preparation_data("candidefit").get("init_main_from_path")  # a script's (None: -m, a REPL)
    in_main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None  # (inherited through exec)
    try:
        with _environ(CLIENT_MAIN_VAR, main):  # read by forkserver_main in the fork server
            forkserver.ensure_running()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, before)


@contextmanager
def _environ(name: str, value: str | None) -> Iterator[None]:
    """``os.environ[name]`` set to ``value`` (None: left as it is) inside the block."""
    old = os.environ.get(name)
    if value is not None:
        os.environ[name] = value
    try:
        yield
    finally:
        if value is not None:
            if old is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = old


def stop_fork_server() -> None:
    """Stop the fork server of :func:`start_fork_server` and wait for it (its CPU, and its workers',
    then counts as this process's children's, as ``/usr/bin/time`` reports); the next local cluster
    starts it again. multiprocessing has no public stop: ``_stop`` closes the server's alive pipe
    and waits for it (CPython 3.4+)."""
    from multiprocessing import forkserver

    with suppress(OSError, AttributeError):
        forkserver._forkserver._stop()  # type: ignore[attr-defined]


#: The loggers silenced while a cluster shuts down (and their children).
_SHUTDOWN_LOGGERS = ("distributed", "tornado", "asyncio")


def _silence_logs() -> list[tuple[logging.Logger, int]]:
    """Silence the loggers of :data:`_SHUTDOWN_LOGGERS` in this process; their levels before."""
    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in _SHUTDOWN_LOGGERS]
    loggers = [logging.getLogger(n) for n in dict.fromkeys([*_SHUTDOWN_LOGGERS, *names])]
    levels = [(lg, lg.level) for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    return levels


def _on_workers(client, function, seconds: float = 5.0) -> None:
    """``client.run(function)`` on every worker, waiting at most ``seconds`` (errors ignored)."""
    import threading

    def call() -> None:
        with suppress(Exception):  # a worker gone meanwhile: nothing to silence there
            client.run(function, on_error="ignore")

    t = threading.Thread(target=call, daemon=True)
    t.start()
    t.join(seconds)


def _count(out: Path, keys: Iterable[str]) -> tuple[int, int, list[str]]:
    """Faces, error rows and the first error lines of the partitions ``keys``."""
    import pyarrow.parquet as pq

    faces = failures = 0
    listed: list[str] = []
    for key in keys:
        t = pq.read_table(out / key, columns=["source", "item", "face", "error"]).to_pylist()
        for r in t:
            if r["error"] is not None:
                failures += 1
                if len(listed) < MAX_LISTED:
                    listed.append(_failure_line(r["source"], r["item"], r["error"]))
            elif r["face"] is not None and r["face"] >= 0:
                faces += 1
    return faces, failures, listed


def _failure_line(source: str, item: str | None, error: str) -> str:
    """``SOURCE [ITEM]: error`` (the error as it is when it names its file already)."""
    where = item if item is not None else source
    if error.startswith(f"{where}:") or error.startswith(f"{source}:"):
        return error
    return f"{source} [{item}]: {error}" if item not in (None, source) else f"{source}: {error}"


def _check_fingerprint(out: Path, previous: dict | None, fingerprint: str, settings: dict) -> None:
    if previous is None or previous.get("fingerprint") == fingerprint:
        return
    old, new = _flat(previous.get("settings", {})), _flat(settings)
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    shown = ", ".join(f"{k} {_said(old, k)} there, {_said(new, k)} now" for k in diff[:3]) or "fingerprint"
    raise InputError(f"holds a batch made with other settings ({shown}); use another output folder, the same "
                     "settings, or start again with resume=False", str(out), param="out")


def _said(settings: dict, key: str) -> str:
    """A setting's value as the fingerprint line says it: ``'A6-WP'``, ``5.0``, ``not set`` (None)."""
    return "not set" if settings.get(key) is None else repr(settings[key])


def _flat(d: dict, prefix: str = "") -> dict:
    """``{"options": {"method": m}}`` as ``{"options.method": m}``."""
    out: dict = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@dataclass(frozen=True)
class BatchHooks:
    """Where :func:`run` reports: ``progress(done, total)`` of the items (faces, photos, frames);
    ``report(line)`` the cluster; ``warn(line)`` each problem (default :func:`warnings.warn`);
    ``interrupted(summary)`` the partial summary, before the interruption is raised again.

    >>> BatchHooks().progress is None
    True
    """

    progress: Callable[[int, int], None] | None = None
    report: Callable[[str], None] | None = None
    warn: Callable[[str], None] | None = None
    interrupted: Callable[[BatchSummary], None] | None = None


def run(inputs: Sequence | str | os.PathLike, out, config: BatchConfig | None = None, *,
        scheduler: str | None = None, workers: int | None = None, resume: bool = True, retry_failed: bool = False,
        model=None, hooks: BatchHooks | None = None, **fit_kwargs) -> BatchSummary:
    """Fit every face of ``inputs`` on a Dask cluster into the Parquet dataset ``out`` (docs/batch.md).

    ``inputs``: photos, folders, videos, landmark files, MUCT-style tables; ``config``: the settings
    that shape the rows (``fit_kwargs`` override its options); ``scheduler``: a Dask scheduler's
    address, default a local cluster of ``workers`` processes; ``resume`` False removes the dataset
    first; ``retry_failed`` refits the units with an error row. InputError for a bad option or
    ``hooks`` (not a :class:`BatchHooks`), a folder of other settings (``param='out'``), an
    unreachable scheduler (``param='scheduler'``), or the batch extra missing."""
    import warnings

    from candidefit.model.lookup import given_model

    t0 = time.perf_counter()
    if not (_have("distributed") and _have("pyarrow") and _have("pandas")):
        raise InputError("the batch needs dask.distributed, pyarrow and pandas: pip install 'candidefit[batch]'")
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    config = _checked(config if config is not None else BatchConfig(), workers, out, fit_kwargs)
    if hooks is not None and not isinstance(hooks, BatchHooks):
        raise InputError(f"hooks must be a BatchHooks, e.g. BatchHooks(progress=print), got {type(hooks).__name__}",
                         param="hooks")
    hooks = hooks if hooks is not None else BatchHooks()
    warn = hooks.warn or (lambda msg: warnings.warn(msg, stacklevel=3))
    units, notes = _planned(inputs, config)  # nothing to fit: one error, before any folder or cluster
    if scheduler:
        check_scheduler(scheduler, SCHEDULER_TIMEOUT_S)  # before any folder is made
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError("is not a folder", str(out), param="out")
    if shown_path(out) != os.fspath(out):  # Arrow takes paths as UTF-8 text only
        raise InputError("the folder's name is not UTF-8, which Parquet (Arrow) cannot open; choose another",
                         str(out), param="out")
    job = _Job(config, given_model(model), out, scheduler, workers,
               hooks.progress or (lambda _done, _total: None), hooks.report or (lambda _msg: None), warn)
    summary = BatchSummary(output=str(out))
    try:
        with output_folder(out), dataset.locked(out):  # one run at a time; a refused run leaves nothing behind
            folders = folder_inputs(inputs)  # DIR DIR/sub: DIR's record holds sub's files
            _run_dataset(job, units, notes, folders, (resume, retry_failed), summary)
    except KeyboardInterrupt as exc:
        with suppress(OSError):  # the workers have ended: their unfinished files go
            dataset.remove_stale(out)
        if hooks.interrupted is not None:
            hooks.interrupted(_interrupted(summary, job, exc, t0))
        raise
    return _timed(summary, t0)


def _timed(summary: BatchSummary, t0: float) -> BatchSummary:
    """``summary`` with its ``seconds`` since ``t0`` and its ``faces_per_s``."""
    summary.seconds = time.perf_counter() - t0
    summary.faces_per_s = summary.faces_run / summary.seconds if summary.seconds > 0 else 0.0
    return summary


def _interrupted(summary: BatchSummary, job: _Job, exc: KeyboardInterrupt, t0: float) -> BatchSummary:
    """The partial summary of a run interrupted by ``exc``: what the dataset holds."""
    summary.complete = False
    summary.interrupted_by = signal_of(exc).name
    with suppress(Exception):  # a dataset not yet made or unreadable: the counts stay 0
        summary.faces, summary.failures, summary.failed = _count(job.out, sorted(dataset.done_keys(job.out)))
        summary.faces_run = _count(job.out, job.written)[0]
        summary.units_run = len(job.written)  # the units this run wrote, not the ones it planned
    return _timed(summary, t0)


def _checked(config: BatchConfig, workers: int | None, out, fit_kwargs: dict) -> BatchConfig:
    """``config`` checked and normalised, its options merged with ``fit_kwargs`` and ``out`` set."""
    for name, value in (("workers", workers), ("every", config.every), ("chunk_size", config.chunk_size),
                        ("video_chunk", config.video_chunk)):
        if value is not None:
            whole_number(value, name)
    if config.min_score is not None:
        _real_option(config.min_score, "min_score")
    if isinstance(config.max_pixels, bool) or not isinstance(config.max_pixels, int) or config.max_pixels < 0:
        raise InputError(f"max_pixels must be a whole number >= 0 (0: no limit), got {config.max_pixels!r}",
                         param="max_pixels")
    if config.group not in (None, "subject"):
        raise InputError(f"group must be 'subject', got {config.group!r}", param="group")
    size = config.image_size
    return replace(config, options=merge_options(config.options, fit_kwargs), detector=config.detector.validated(),
                   all_faces=bool(config.all_faces), image_size=None if size is None else (int(size[0]), int(size[1])),
                   overlays=bool(config.overlays), out=str(out))


@dataclass(frozen=True)
class _Job:
    """What a run's steps share."""

    config: BatchConfig
    model: Any
    out: Path
    scheduler: str | None
    workers: int | None
    progress: Callable[[int, int], None]
    report: Callable[[str], None]
    warn: Callable[[str], None]
    written: list[str] = field(default_factory=list)  # the partitions written by this run


def _run_dataset(job: _Job, units, notes: _Notes, folders: list[str], flags: tuple[bool, bool],
                 summary: BatchSummary) -> None:
    """The run on the locked dataset: check it, plan against what it holds, say the plan's ``notes``
    (once nothing was refused), fit what is missing; ``flags``: ``(resume, retry_failed)``."""
    out, (resume, retry_failed) = job.out, flags
    dataset.check_folder(out)  # nothing read through a link, written or removed (remove_dataset) below
    previous = dataset.load_manifest(out)
    dataset.check_owned(out, previous)
    fingerprint, settings = job.config.fingerprint(), job.config.fingerprint_fields()
    if not resume:
        dataset.remove_dataset(out, previous)
        previous = None
    _check_fingerprint(out, previous, fingerprint, settings)
    records = record_inputs(units, previous.get("inputs") if previous is not None else None, folders)
    if previous is not None:
        units = keep_file_chunks(keep_whole_videos(units, previous.get("units", [])), previous.get("units", []))
        retried = _retried(units, previous["units"], out)
        check_unchanged(previous.get("inputs"), records, retried, retry_failed)  # no stale rows beside new ones
    dataset.remove_stale(out)
    todo, lost = _todo(job, units, retry_failed)  # (may refuse an overlay set: before the manifest is written)
    manifest = dataset.write_manifest(out, fingerprint, settings, units, previous, records)
    notes.say(job.warn, todo)
    for line in lost:
        job.warn(line)
    _say_done_without_overlays(job, [u for u in units if u not in todo])
    total = sum(u.n_items for u in units)
    done = total - sum(u.n_items for u in todo)
    summary.units, summary.units_run = len(manifest["units"]), len(todo)
    if todo:
        _run_units(job, todo, summary, done, total)
    else:
        job.progress(done, total)
    keys = [e["key"] for e in manifest["units"]]
    summary.faces, summary.failures, summary.failed = _count(out, [k for k in keys if (out / k).is_file()])
    summary.faces_run = _count(out, [u.key for u in todo])[0]


def _todo(job: _Job, units, retry_failed: bool) -> tuple[list, list[str]]:
    """The units to fit: those not on disk, with ``retry_failed`` those holding an error row, with
    ``overlays`` those whose overlay files are gone (:func:`~candidefit.batch.dataset.missing_overlays`;
    one line each, naming the first)."""
    on_disk = dataset.done_keys(job.out)
    todo, lost = [], []
    for u in units:
        gone = (dataset.missing_overlays(job.out, u) if u.key in on_disk and job.config.overlays and u.draws_overlays
                else [])
        if gone:
            more = f" (and {counted(len(gone) - 1, 'more file')})" if len(gone) > 1 else ""
            lost.append(f"{job.out / gone[0]}: written by an earlier run, missing now{more}; its unit is fitted "
                        "again")
        if u.key not in on_disk or gone or (retry_failed and _count(job.out, [u.key])[1]):
            todo.append(u)
    return todo, lost


def _say_done_without_overlays(job: _Job, done: list) -> None:
    """With ``overlays``, one warning for the units already done that have no overlay folder (fitted
    without ``--overlays``: a resume draws none for them)."""
    without = {u.input for u in done if u.draws_overlays and not (job.out / dataset.OVERLAYS / u.input).is_dir()}
    if job.config.overlays and without:
        have = "input already done has" if len(without) == 1 else "inputs already done have"
        job.warn(f"{len(without)} {have} no overlays (fitted without overlays; "
                 f"e.g. {sorted(without)[0]}): only the units fitted now get them; resume=False draws every one")


def _retried(units, previous_units: list[dict], out: Path) -> Callable[[str], bool]:
    """Whether ``retry_failed`` refits every unit that reads an input file (no stale row left)."""
    def by_input(keys: Iterable[str]) -> dict[str, set[str]]:
        out: dict[str, set[str]] = {}
        for k in keys:
            out.setdefault(k.split("/")[0], set()).add(k)
        return out

    before, now = by_input([e["key"] for e in previous_units]), by_input([u.key for u in units])
    on_disk = dataset.done_keys(out)

    def retried(path: str) -> bool:
        readers = [u for u in units if path in unit_files(u)]
        return bool(readers) and all(now[f] == before.get(f) and (u.key not in on_disk or _count(out, [u.key])[1] > 0)
                                     for u in readers for f in [u.key.split("/")[0]])

    return retried


@dataclass
class _Notes:
    """The plan's warnings, said once the run refused nothing: ``lines``, and ``overlays`` (file:
    lines) of the units it fits only (a unit on disk writes no overlay)."""

    lines: list[str] = field(default_factory=list)
    overlays: dict[str, list[str]] = field(default_factory=dict)

    def overlay(self, file: str, line: str) -> None:
        self.overlays.setdefault(file, []).append(line)

    def say(self, warn: Callable[[str], None], todo: Iterable) -> None:
        for line in self.lines:
            warn(line)
        for line in dict.fromkeys(n for u in todo for f in unit_files(u) for n in self.overlays.get(f, ())):
            warn(line)


def _planned(inputs, config) -> tuple[list, _Notes]:
    """The units of ``inputs`` and the plan's warnings; InputError when none has anything to fit."""
    notes = _Notes()
    units = plan_units(inputs, config, notes.lines.append, notes.overlay)
    if not any(u.fits for u in units):
        problems = [e for u in units for e in u.planned_errors] + notes.lines
        raise InputError(problems[0] if len(problems) == 1 else
                         f"nothing to fit ({len(problems)} problems): " + "; ".join(problems))
    if config.group is not None and not any(isinstance(u, MuctChunk) for u in units):
        raise InputError("group 'subject' groups a MUCT table's faces, and no input is a MUCT table with a usable "
                         "face", param="group")
    notes.lines[:0] = repeated_inputs(inputs)
    return units, notes


def _run_units(job: _Job, todo, summary: BatchSummary, done: int, total: int) -> None:
    """Send ``todo`` to the cluster and write each partition as it comes back."""
    from distributed import as_completed

    with _cluster(job.scheduler, job.workers) as c:
        client = c.client
        info = client.scheduler_info()
        summary.workers = len(info.get("workers", {}))
        summary.scheduler = str(info.get("address", job.scheduler or ""))
        summary.dashboard = c.dashboard
        job.report(f"cluster: {summary.scheduler}, {counted(summary.workers, 'worker')}")
        job.report(f"dashboard: {summary.dashboard or 'not available (pip install bokeh)'}")
        client.register_plugin(BatchPlugin(job.model), name=PLUGIN_NAME)
        job.progress(done, total)
        futures = {client.submit(run_unit, u, job.config, key=f"candidefit-{u.key}-{os.getpid()}", pure=False): u
                   for u in todo}
        for fut in as_completed(list(futures)):
            unit = futures[fut]
            try:
                data = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker lost or a task that failed: one error row
                failed = FailedInput(unit.input, unit.source, unit.chunk, message=error_message(exc))
                data = run_unit(failed, BatchConfig(), job.model)
            write_file(job.out / unit.key, data)  # atomically: a partition on disk is a unit done
            job.written.append(unit.key)
            for note in partition_warnings(data):  # a worker's warnings, reported here (one line each)
                job.warn(note)
            done += unit.n_items
            job.progress(done, total)
        with suppress(Exception):  # a measurement, never a reason to fail
            import psutil

            rss = client.run(lambda: psutil.Process().memory_info().rss)
            summary.memory_per_worker_mb = [round(v / 1e6, 1) for v in rss.values()]
