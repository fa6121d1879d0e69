"""``candidefit bench``: the time of every fitting method on seeded synthetic faces, and ``bench
video FILE``: the frames per second of ``track`` per stage. The old spelling ``bench --video
FILE`` is refused with one line naming the new one."""

from __future__ import annotations

from pathlib import Path

import typer

from candidefit.cli.common import (
    HelpCommand,
    JsonOpt,
    ModelOpt,
    console,
    interruptible,
    old_spelling_group,
    print_json,
    table,
    warning_line,
)
from candidefit.cli.options import Detection, MaxFramesOpt, SeedOpt, shared_options
from candidefit.errors import InputError
from candidefit.util.words import counted

__all__ = ["bench"]


def _old_spelling(args: list[str], commands: set[str]) -> tuple[str, str] | None:
    """``bench --video FILE`` and its new spelling (None: a new spelling).

    >>> _old_spelling(["--json", "--video", "clip.mp4"], {"video"})
    ('bench --video FILE', 'bench video FILE')
    """
    if "--video" in args and args[0] not in commands:
        return "bench --video FILE", "bench video FILE"
    return None


bench = typer.Typer(cls=old_spelling_group(_old_spelling), invoke_without_command=True)


@bench.callback()
@interruptible("the benchmark was not finished (no figures reported)")
def _methods(
    ctx: typer.Context,
    faces: int = typer.Option(50, "--faces", min=1, help="Number of seeded synthetic 68-point faces."),
    seed: int = SeedOpt,
    method: list[str] | None = typer.Option(None, "--method", help="Only these methods (repeatable)."),
    repeat: int = typer.Option(3, "--repeat", min=1, help="Fits per face; the face's time is their median."),
    eos_bench: bool = typer.Option(False, "--eos", help="Also time eos against candidefit on the annotated photos."),
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
):
    """Time every fitting method: CPU and wall time per fit on seeded synthetic faces.

    Median and p90 per method (one thread), fit_many's faces/s with 1 and 2 workers, eos with and without its contour.

    'candidefit bench video FILE': the frames per second of track."""
    if ctx.invoked_subcommand is not None:
        given = [p.opts[0] for p in ctx.command.params
                 if ctx.get_parameter_source(p.name) is not ctx.get_parameter_source("help")]
        if given:
            raise InputError(f"{', '.join(given)}: an option of 'bench' itself, not of "
                             f"'bench {ctx.invoked_subcommand}'")
        return
    from candidefit.evaluation.bench import run_benchmark, run_eos_benchmark
    from candidefit.fit.options import get_method
    from candidefit.model.lookup import load_model
    from candidefit.util.paths import shared_dir

    methods = [get_method(m_).name for m_ in method] if method else None
    eos_dir = shared_dir() / "eos-sfm"
    if eos_bench:  # refused before any timing without eos-py or the Surrey Face Model files
        try:
            import eos  # noqa: F401
        except ImportError:
            raise InputError("--eos needs eos-py, which is not installed: pip install 'candidefit[eos]'") from None
        if not (eos_dir / "sfm_shape_3448.bin").is_file():
            raise InputError("--eos: no Surrey Face Model here (sfm_shape_3448.bin)", eos_dir)
    m = load_model(model)
    out = run_benchmark(m, faces, seed, methods, repeat, eos_dir=eos_dir)
    if eos_bench:
        out["eos"] = run_eos_benchmark(m, eos_dir, shared_dir() / "images")
    if json_out:
        print_json(out)
        return
    if out["eos_ms_median"] is None:
        warning_line("eos-py is not installed (or its model files are missing): no eos times")
    _print_bench(out)


@bench.command("video", cls=HelpCommand)
@interruptible("the benchmark was not finished (no figures reported)")
@shared_options(detection=("detector_name", "detect_scale"))
def bench_video(
    video: Path = typer.Argument(..., help="The video to track.", show_default=False),
    detection: Detection = Detection(detector_name="mediapipe"),  # --detector, --detect-scale
    max_frames: int | None = MaxFramesOpt,
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
):
    """Frames per second of 'track --no-video' per stage on a video."""
    from candidefit.evaluation.bench import run_video_benchmark
    from candidefit.model.lookup import load_model

    out = run_video_benchmark(load_model(model), video, detection.detector_name, max_frames,
                              detect_scale=detection.detect_scale)
    if json_out:
        print_json(out)
        return
    n = out["frames"]
    size = "x".join(str(v) for v in out["frame_size"] or ())
    scale = "" if out["detect_scale"] == "auto" else f" --detect-scale {out['detect_scale']:g}"
    rows = [[stage, f"{1000 * sec / max(n, 1):.2f}", "-" if (fps := out["frames_per_second"][stage]) is None
             else f"{fps:.1f}"] for stage, sec in out["seconds"].items()]
    console().print(table(f"track --detector {out['detector']}{scale} --no-video: {video} ({n} frames {size}, face "
                          f"in {out['frames_with_face']})", ["stage", "ms/frame", "frames/s"], rows))
    cpu = out["cpu_frames_per_second"]
    typer.echo(f"end to end: {out['frames_per_second']['total']:.1f} frames/s wall, "
               + ("-" if cpu is None else f"{cpu:.1f}") + " frames/s CPU time of this process")


def _print_bench(out: dict) -> None:
    """The text form of ``bench``'s figures (:func:`candidefit.evaluation.bench.run_benchmark`): its
    table, then fit_many's rates, the head pose's time, eos's."""
    load = out.get("load_average")
    notes, methods = [], list(out["methods"].items())
    if out.get("proposed_fixed_contour"):
        methods.append(("DLT-S-lambda fixed", out["proposed_fixed_contour"]))
        notes.append("DLT-S-lambda fixed: contour='fixed'")
    keys = ("cpu_ms_median", "cpu_ms_p90", "wall_ms_median", "wall_ms_p90", "mse_px2_mean", "e_flip_mean")
    rows = [[name, *(f"{d[k]:.2f}" for k in keys)] for name, d in methods]
    if out["eos_ms_median"] is not None:  # eos's rows, with and without its contour
        for label, key in (("eos", "eos"), ("eos no contour", "eos_no_contour")):
            rows.append([label, *(f"{out[f'{key}{part}']:.2f}" for part in
                                  ("_ms_median", "_ms_p90", "_wall_ms_median", "_wall_ms_p90")), "", ""])
        notes.append("eos: fit_shape_and_pose with its default contour")
        ratios = [f"{label} {out[key]:.1f}x" for label, key in (("eos / DLT-S-lambda", "eos_ratio"),
                  ("eos no contour / DLT-S-lambda fixed", "eos_no_contour_ratio")) if out[key]]
        if ratios:
            notes.append("CPU medians: " + ", ".join(ratios))
    console().print(table(f"time per fit (ms), {out['faces']} synthetic iBUG-68 faces, 1 thread, CPU and wall"
                          + (f" (load {load[0]:.1f})" if load else ""),
                          ["method", "CPU med", "CPU p90", "wall med", "wall p90", "mse px²", "e_flip"], rows,
                          caption="; ".join(notes) or None))
    if out["fit_many_faces_per_s"]:
        rates = ", ".join(
            f"{v:.0f} faces/s with {counted(int(k), 'worker')} (start-up {out['fit_many_startup_s'][k]:.2f} s, "
            f"{out['fit_many_cpu_ms_per_face'][k]:.2f} ms CPU a face)" for k, v in out["fit_many_faces_per_s"].items())
        typer.echo(f"fit_many (DLT-S-lambda, wall time of {out['fit_many_faces']} faces, the bench faces repeated, "
                   f"workers started and warmed up before): {rates}")
    if out.get("pose_ms_median") is not None:
        typer.echo(f"head pose (CPU median): {out['pose_ms_median']:.3f} ms "
                   f"of DLT-S-lambda's {out['fit_and_pose_ms_median']:.2f} ms a fit")
    if out["eos_ms_median"] is not None:
        typer.echo(f"eos fit_shape_and_pose on the same {out['eos_faces']} faces (CPU median): "
                   f"{out['eos_ms_median']:.2f} ms with its default contour, "
                   f"{out['eos_no_contour_ms_median']:.2f} ms without it")
    if out.get("eos"):
        e = out["eos"]
        typer.echo(f"on the {e['faces']} annotated photos (68 points, CPU median): eos fit_shape_and_pose "
                   f"{e['eos_ms_median']:.2f} ms, candidefit DLT-S-lambda {e['candidefit_ms_median']:.2f} ms")


