"""The ``batch`` command: every face of a collection fitted on Dask into a resumable Parquet
dataset (:func:`candidefit.batch.run`). A failed input is a row with its ``error``, listed in the
summary. Exit status: 0 every row fitted, 1 some failed, 2 nothing fitted or a user error, 130/143
interrupted (the partitions written stay; the same command resumes)."""

from __future__ import annotations

from pathlib import Path

import typer

from candidefit.cli.common import (
    JsonOpt,
    ModelOpt,
    ProgressBar,
    cli_message,
    error_line,
    interruptible,
    stderr_line,
    stdout_line,
    warning_line,
)
from candidefit.cli.common import print_json as _print_json
from candidefit.cli.options import (
    AllFacesOpt,
    Detection,
    Fitting,
    ImageSizeOpt,
    MaxPixelsOpt,
    ProgressOpt,
    SchemeOpt,
    check_image_size,
    check_scheme,
    ignored,
    max_pixels_limit,
    shared_options,
)
from candidefit.errors import CandidefitError, InputError
from candidefit.util.words import counted

__all__ = ["batch"]


def _rate(faces_per_s: float) -> str:
    """``12.3 faces/s``, or ``21.9 s/face`` below one face a second."""
    if 0 < faces_per_s < 1:
        return f"{1 / faces_per_s:.1f} s/face"
    return f"{faces_per_s:.1f} faces/s"


@interruptible("the partitions written are kept; run the same command to resume")
@shared_options(detection=("detector_name", "upsample", "cnn", "min_score"))
def batch(
    inputs: list[Path] = typer.Argument(..., help="Photos, folders, videos, landmark files and MUCT-style tables.",
                                        show_default=False),
    output: Path = typer.Option(..., "-o", "--output", help="Folder of the Parquet dataset.", show_default=False),
    scheduler: str | None = typer.Option(None, "--scheduler", help="A Dask scheduler's address (default: a local "
                                         "cluster)."),
    workers: int | None = typer.Option(None, "--workers", min=1, help="Local workers (default and at most: the "
                                       "usable CPUs)."),
    every: int = typer.Option(1, "--every", min=1, help="Fit every K-th video frame."),
    image_size: tuple[int, int] | None = ImageSizeOpt,
    scheme: str = SchemeOpt,
    chunk_size: int = typer.Option(250, "--chunk-size", min=1, help="MUCT table rows per work unit."),
    video_chunk: int = typer.Option(3000, "--video-chunk", min=1, help="Video frames per work unit."),
    group: str | None = typer.Option(None, "--group", help="subject: fit a MUCT table's faces of each subject "
                                     "with one shared shape (fit --same-person); rows name it in 'person'."),
    overlays: bool = typer.Option(False, "--overlays", help="Also write each photo's outputs under OUT/_overlays/."),
    resume: bool = typer.Option(False, "--resume", help="Keep the partitions on disk, fit the rest (the default)."),
    restart: bool = typer.Option(False, "--restart", help="Remove the dataset and start again."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="Also refit the units that hold a failure."),
    progress: bool = ProgressOpt,
    all_faces: bool = AllFacesOpt,
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # --detector, --upsample, --cnn, --min-score
    max_pixels: int | None = MaxPixelsOpt,
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
):
    """Fit every face of a collection on Dask into a resumable Parquet dataset (one row per face)."""
    from candidefit.batch import BatchConfig, BatchHooks, DetectorSpec, run
    from candidefit.batch.runner import stop_fork_server
    from candidefit.model.lookup import load_model
    from candidefit.util.workers import capped_jobs

    if resume and restart:
        raise InputError("--resume and --restart contradict each other (keep the partitions on disk, or remove "
                         "them): give one")
    if workers is not None and not scheduler:
        workers = capped_jobs(workers, "--workers", warning_line)
    options = fitting.options()
    detection.check()
    max_px = max_pixels_limit(max_pixels)
    check_image_size(image_size)
    m = load_model(model)
    check_scheme(scheme, m)
    if scheme != SchemeOpt.default and not any(p.suffix.lower() in (".pts", ".json") or p.is_dir() for p in inputs):
        ignored(["--scheme"], "it is the scheme of landmark files (.pts, .json), and no input is one or a folder")
    with ProgressBar("batch", "items", eta=True, enabled=progress and not json_out) as bar:
        detector = DetectorSpec(detection.detector_name, upsample=detection.upsample, cnn=detection.cnn)
        config = BatchConfig(options=options, detector=detector, all_faces=all_faces, min_score=detection.min_score,
                             every=every, image_size=image_size, scheme=scheme, chunk_size=chunk_size,
                             video_chunk=video_chunk, max_pixels=max_px, group=group, overlays=overlays)
        partial = (lambda s: _print_json(_cli_words(s))) if json_out else _interrupted_line  # --json: one object
        try:
            summary = run([str(p) for p in inputs], output, config, scheduler=scheduler, workers=workers,
                          resume=not restart, retry_failed=retry_failed, model=m,
                          hooks=BatchHooks(bar, stderr_line, warning_line, partial))
        finally:
            stop_fork_server()  # waited for: its workers' CPU is the command's (/usr/bin/time)
    _report(summary, json_out)


def _cli_words(s) -> dict:
    """The summary ``s`` as a dict, its ``failed`` lines in the command line's words (the rows keep the
    library's: :func:`cli_message` names a flag where they name an argument)."""
    return {**s.to_dict(), "failed": [cli_message(CandidefitError(line)) for line in s.failed]}


def _interrupted_line(s) -> None:
    """What an interrupted run kept (before ``candidefit: interrupted``)."""
    stderr_line(f"batch: interrupted; {counted(s.faces, 'face')} in {s.output} so far (this run: "
                f"{s.units_run} of {counted(s.units, 'unit')}); the same command resumes")


def _report(s, json_out: bool) -> None:
    """The failures of a run (one line each), then its summary; exit 1 when some failed, 2 when all."""
    summary = _cli_words(s)
    for line in summary["failed"]:
        error_line(line)
    if s.failures > len(s.failed):
        error_line(f"... and {counted(s.failures - len(s.failed), 'more failure')} (the rows with 'error')")
    if json_out:
        _print_json(summary)
    else:
        done = (f"nothing to do: {counted(s.units, 'unit')} already done" if s.units_run == 0 and s.complete else
                f"{counted(s.units_run, 'unit')}, {counted(s.faces_run, 'face')} in {s.seconds:.1f} s = "
                f"{_rate(s.faces_per_s)} on {counted(s.workers, 'worker')}")
        stdout_line(f"batch: {counted(s.faces, 'face')}, {counted(s.failures, 'failure')} in {s.output} "
                    f"({counted(s.units, 'unit')}); this run: {done}")
    if s.failures:
        raise typer.Exit(1 if s.faces else 2)
