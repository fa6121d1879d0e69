"""``candidefit evaluate DATA``: the evaluation of the paper's fitting variants, one subcommand per
data set, each printing its tables (or one JSON object) and with ``-o DIR`` writing its report; the old
spellings (``evaluate --data DATA``, ``--prior-study``) are refused with one line naming the new one."""

from __future__ import annotations

import shlex
import sys
from contextlib import contextmanager
from dataclasses import replace
from itertools import pairwise
from pathlib import Path

import typer

from candidefit.cli.common import (
    HelpCommand,
    JsonOpt,
    ModelOpt,
    ProgressBar,
    console,
    env_shared,
    interruptible,
    note_cold_kernels,
    old_spelling_group,
    output_kept_only_if_written,
    print_json,
    refuse_old_spelling,
    stderr_line,
    table,
    warning_line,
)
from candidefit.cli.options import LambdaCOpt, SeedOpt
from candidefit.errors import InputError

__all__ = ["evaluate"]

def _old_spelling(args: list[str], commands: set[str]) -> tuple[str, str] | None:
    """The old spelling of a data set (``evaluate --data DATA``, ``evaluate --prior-study``, options
    without a data set) and its new one (None: a new spelling).

    >>> _old_spelling(["--data", "muct", "--json"], {"muct", "prior", "synthetic"})
    ('evaluate --data muct', 'evaluate muct')
    >>> _old_spelling(["muct", "--json"], {"muct"}) is None  # so is a mistyped one ("muc")
    True
    """
    if not args or not args[0].startswith("-") or args[0] == "--help":
        return None
    if "--prior-study" in args:
        return "evaluate --prior-study", "evaluate prior"
    data = [a.removeprefix("--data=") for a in args if a.startswith("--data=")]
    data += [value for a, value in pairwise(args) if a == "--data"]
    if not data:
        return "evaluate OPTIONS", "evaluate synthetic OPTIONS"
    names = sorted(commands - {"prior"})
    return f"evaluate --data {data[0]}", f"evaluate {data[0] if data[0] in names else '|'.join(names)}"


evaluate = typer.Typer(help="Evaluate every fitting variant of the paper on a data set.", no_args_is_help=True,
                       cls=old_spelling_group(_old_spelling))

# the options the data sets share, declared once
OutputOpt = typer.Option(None, "-o", "--output", help="Write report.md, plots and data here.")
JobsOpt = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes (at most the usable CPUs).")
VariantsOpt = typer.Option(None, "--variants", help="Comma-separated variants (default all nine).")
LambdaOpt = typer.Option(10.0, "--lambda", help="Prior weight λ_t of the variants with a prior.")
NoSweepsOpt = typer.Option(False, "--no-sweeps", help="Skip the λ_t, λ_c and noise sweeps.")


def _data_set(name: str):
    """Decorator of a data set's subcommand: registered, interruptible, its ``-o`` kept only if written."""
    def decorate(command):
        return evaluate.command(name, cls=HelpCommand)(
            interruptible("the evaluation was not finished")(output_kept_only_if_written(command)))

    return decorate


@contextmanager
def _default_named(param: str, source: str | None):
    """An InputError about ``param`` names ``source`` (where its default came from) instead of its flag."""
    try:
        yield
    except InputError as exc:
        if source is None or exc.param != param:
            raise
        raise exc.named(source) from None


def _default_source(flag: str) -> str:
    """How an error names a data default: ``CANDIDEFIT_SHARED`` when set, else the flag's default."""
    import os

    from candidefit.util.paths import SHARED_ENV_VAR, in_source_checkout

    if os.environ.get(SHARED_ENV_VAR):
        return SHARED_ENV_VAR
    return f"the default of {flag}" + ("" if in_source_checkout() else " (an installed copy has no ../shared: set "
                                       f"{SHARED_ENV_VAR} to the data folder)")


def _prepare(output: Path | None, model: Path | None, jobs: int = 1, plots: bool = True,
             manifest: tuple[str, str] = ("results.json", "report.md")):
    """Before the run: refuse an ``-o`` that cannot take the report, load the model, cap ``--jobs``."""
    from importlib.util import find_spec

    from candidefit.evaluation.report import check_run_folder
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import check_output_dir
    from candidefit.util.workers import capped_jobs

    if output is not None:
        if plots and find_spec("matplotlib") is None:  # first: a refused -o leaves no folder behind
            raise InputError("-o writes plots, which need matplotlib: pip install 'candidefit[plot]'")
        check_output_dir(output)
        check_run_folder(output, *manifest)  # refused before the work, not after it
    return load_model(model), capped_jobs(jobs, "--jobs", warning_line)


def _run(label: str, run, write, output: Path | None, json_out: bool, summary, show) -> None:
    """``run(bar)`` under a progress bar, ``write(result, output, command)`` with ``-o``, then ``show(result)``
    or with ``--json`` ``summary(result)``."""
    from candidefit.util.jsonable import to_jsonable
    from candidefit.util.paths import shown_path

    note_cold_kernels()
    bar = ProgressBar(label, eta=True, transient=True)
    bar(0, None)  # drawn from the start
    with bar:
        result = run(bar)
    if output is not None:  # the command as the report quotes it (None when not run as candidefit evaluate)
        command = ("candidefit evaluate " + " ".join(shlex.quote(a) for a in sys.argv[2:])
                   if len(sys.argv) > 1 and sys.argv[1] == "evaluate" else None)
        written = write(result, output, command)
        if not json_out:
            stderr_line(shown_path(f"wrote {len(written)} files to {output}"))
    if json_out:
        print_json(to_jsonable(summary(result)))
    else:
        show(result)


def _variants(text: str | None):
    from candidefit.evaluation.protocol import VARIANTS

    if text is None:
        return VARIANTS
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names:
        raise InputError("--variants: give at least one variant")
    return names


def _evaluation(output: Path | None, json_out: bool, model: Path | None, **config) -> None:
    """Run :func:`candidefit.evaluation.protocol.run_evaluation` of ``config`` (checked first)."""
    from candidefit.evaluation.protocol import EvaluationConfig, run_evaluation
    from candidefit.evaluation.report import write_report

    checked = EvaluationConfig(**{**config, "variants": _variants(config.get("variants"))}).validated()
    m, jobs = _prepare(output, model, checked.jobs)
    checked = replace(checked, jobs=jobs)
    _run(f"evaluate {checked.data}", lambda bar: run_evaluation(checked, m, bar, warn=warning_line), write_report,
         output, json_out, lambda r: r.summary, lambda r: _print_summary(r.summary))


@_data_set("synthetic")
def synthetic(
    trials: int = typer.Option(200, "--trials", min=1, help="Number of synthetic faces."),
    seed: int = SeedOpt,
    noise_px: float = typer.Option(1.0, "--noise", help="Pixel noise σ (px)."),
    landmarks: str = typer.Option("ibug68", "--landmarks", help="Landmark scheme: ibug68 or all."),
    jaw: str = typer.Option("silhouette", "--jaw", help="Jaw-line points: silhouette (dynamic contour) or vertices "
                            "(fixed)."),
    lambda_t: float = LambdaOpt, lambda_c: float = LambdaCOpt, variants: str | None = VariantsOpt,
    no_sweeps: bool = NoSweepsOpt, jobs: int = JobsOpt, output: Path | None = OutputOpt,
    json_out: bool = JsonOpt, model: Path | None = ModelOpt,
):
    """Synthetic faces of known ground truth (the default protocol, with the sweeps)."""
    from candidefit.evaluation.synthetic import SyntheticConfig

    _evaluation(output, json_out, model, data="synthetic", trials=trials, seed=seed, noise_px=noise_px,
                landmarks=landmarks, synthetic=SyntheticConfig(jaw=jaw), lambda_t=lambda_t, lambda_c=lambda_c,
                variants=variants, sweeps=not no_sweeps, jobs=jobs)


@_data_set("real")
def real(images: Path | None = typer.Option(None, "--images", help="Folder of photos, .pts annotations beside them "
                                            "where there are (default $CANDIDEFIT_SHARED/images, else "
                                            "../shared/images)."),
         no_detect: bool = typer.Option(False, "--no-detect", help="Annotated faces only (no dlib group)."),
         detector: str = typer.Option("dlib", "--detector", help="mediapipe: instead of the evaluation, compare "
                                      "dlib's and MediaPipe's faces on the photos (times, landmark error / IOD)."),
         lambda_t: float = LambdaOpt, lambda_c: float = LambdaCOpt, variants: str | None = VariantsOpt,
         no_sweeps: bool = NoSweepsOpt, jobs: int = JobsOpt, output: Path | None = OutputOpt,
         json_out: bool = JsonOpt, model: Path | None = ModelOpt):
    """Photos: their .pts annotations and the faces dlib detects."""
    env = env_shared("images") if images is None else None  # neither: the library's ../shared/images
    source = None if images is not None else "CANDIDEFIT_SHARED" if env else "the default of --images"
    images = images if images is not None else env
    with _default_named("images", source):
        if detector == "dlib":
            _evaluation(output, json_out, model, data="real", images=images, detect=not no_detect,
                        lambda_t=lambda_t, lambda_c=lambda_c, variants=variants, sweeps=not no_sweeps, jobs=jobs)
            return
        from candidefit.evaluation.protocol import EvaluationConfig

        config = EvaluationConfig(data="real", images=images, lambda_t=lambda_t, lambda_c=lambda_c,
                                  variants=_variants(variants), jobs=jobs).validated()
        _compare_detectors(Path(config.images or "."), _prepare(output, model, jobs)[0], detector, json_out)


@_data_set("muct")
def muct(
    muct: Path | None = typer.Option(None, "--muct", help="MUCT landmark CSV (default muct/muct68.csv "
                                      "in $CANDIDEFIT_SHARED, else ../shared)."),
    subset: str = typer.Option("all", "--subset", help="all (5,000 faces) or frontal (camera a, not mirrored: 500)."),
    faces: int | None = typer.Option(None, "--faces", help="Only the first N faces of the subset (by subject, "
                                     "session, camera, mirror)."),
    lambda_t: float = LambdaOpt, lambda_c: float = LambdaCOpt, variants: str | None = VariantsOpt,
    jobs: int = JobsOpt, output: Path | None = OutputOpt, json_out: bool = JsonOpt, model: Path | None = ModelOpt,
):
    """The paper's data set: MUCT's 5,000 annotated faces (its 104-face protocol beside the paper)."""
    with _default_named("muct", None if muct is not None else _default_source("--muct")):
        _evaluation(output, json_out, model, data="muct", muct=muct, subset=subset, faces=faces, lambda_t=lambda_t,
                    lambda_c=lambda_c, variants=variants, jobs=jobs)


@_data_set("aflw2000")
def aflw2000(
    aflw: Path | None = typer.Option(None, "--aflw", help="AFLW2000-3D folder (default aflw2000 in "
                                      "$CANDIDEFIT_SHARED, else ../shared)."),
    landmarks: str = typer.Option("both", "--landmarks", help="Landmark set: pt3d68, reannotated or both."),
    faces: int | None = typer.Option(None, "--faces", help="Only the first N faces of the protocol (by index) and "
                                     "of the photo path's images (by name)."),
    no_detect: bool = typer.Option(False, "--no-detect", help="No photo path (the nine images through dlib and "
                                   "MediaPipe)."),
    variants: str | None = VariantsOpt, jobs: int = JobsOpt, output: Path | None = OutputOpt,
    json_out: bool = JsonOpt, model: Path | None = ModelOpt,
):
    """Head pose against AFLW2000-3D's ground truth, beside eos and solvePnP."""
    from candidefit.evaluation.aflw import AflwConfig, run_aflw
    from candidefit.evaluation.aflw_data import AFLW_SETS
    from candidefit.evaluation.aflw_report import write_aflw_report

    if landmarks == "ibug68":
        refuse_old_spelling("evaluate aflw2000 --landmarks ibug68", "evaluate aflw2000 --landmarks both")
    sets = AFLW_SETS if landmarks == "both" else (landmarks,)
    with _default_named("aflw", None if aflw is not None else _default_source("--aflw")):
        config = AflwConfig(aflw=aflw, sets=sets, faces=faces, variants=_variants(variants), jobs=jobs,
                            photos=not no_detect).validated()
    m, jobs = _prepare(output, model, config.jobs)
    config = replace(config, jobs=jobs)
    _run("evaluate aflw2000", lambda bar: run_aflw(config, m, bar, warn=warning_line),
         lambda r, out, cmd: write_aflw_report(r[0], r[1], out, cmd), output, json_out, lambda r: r[0],
         lambda r: _print_aflw(r[0]))


@_data_set("prior")
def prior(seed: int = SeedOpt, jobs: int = JobsOpt, output: Path | None = OutputOpt, json_out: bool = JsonOpt,
          model: Path | None = ModelOpt):
    """The prior study: every prior over a λ_t sweep on MUCT and synthetic faces (Pareto plot with -o)."""
    from candidefit.evaluation.prior_study import run_prior_study, study_table, write_prior_study

    m, jobs = _prepare(output, model, jobs, manifest=("prior_study.json", "prior_study.md"))  # --jobs: capped_jobs
    _run("prior study", lambda bar: run_prior_study(m, jobs=jobs, seed=seed, progress=bar), write_prior_study,
         output, json_out, lambda s: s, lambda s: typer.echo(study_table(s), nl=False))


@_data_set("semantics")
def semantics(faces: int | None = typer.Option(None, "--faces", help="Only the first N MUCT faces."),
              output: Path | None = OutputOpt, json_out: bool = JsonOpt, model: Path | None = ModelOpt):
    """The units against their landmark correlates on MUCT and the videos, and the blinks."""
    from candidefit.evaluation.semantics import check_faces, run_semantics, semantics_table, write_semantics

    check_faces(faces)
    m = _prepare(output, model, plots=False)[0]
    _run("evaluate semantics", lambda bar: run_semantics(m, faces, warn=warning_line, progress=bar), write_semantics,
         output, json_out, lambda s: s, lambda s: typer.echo(semantics_table(s), nl=False))


def _print_aflw(summary: dict) -> None:
    """The AFLW tables on stdout."""
    from candidefit.evaluation.aflw_report import aflw_tables, photo_table, photo_title
    from candidefit.util.words import counted

    con = console()
    for title, (headers, rows) in aflw_tables(summary).items():
        con.print(table(title, headers, rows))
    photos = summary.get("photos")
    if photos and photos["rows"]:
        con.print(table(photo_title(photos), *photo_table(photos)))
    if summary["skipped"]:
        con.print(f"[yellow]{summary['skipped']} rows skipped[/yellow] (see the warnings)")
    con.print(f"{counted(summary['faces'], 'face')} × {counted(len(summary['landmarks']), 'landmark set')} in "
              f"{summary['wall_time_s']:.1f} s with {counted(summary['jobs'], 'job')}")


def _print_summary(s: dict) -> None:
    """The tables of an evaluation's summary, the fits failed and the time."""
    from candidefit.evaluation.report import main_table, muct_tables
    from candidefit.util.words import counted

    con = console()
    if s["data"] == "muct":
        for title, (headers, rows) in muct_tables(s).items():
            con.print(table(title, headers, rows))
        if s["skipped"]:
            con.print(f"[yellow]{s['skipped']} of {s['rows']} rows skipped[/yellow] (see the warnings)")
    for g, block in ({} if s["data"] == "muct" else s.get("groups") or {None: s}).items():
        block = {**s, **block}
        title = (f"{s['data']} faces: {s['trials']}, landmarks {s['landmarks']}, seed {s['seed']}"
                 + (f", noise {s['noise_px']:g} px" if s["noise_px"] is not None else "")) if g is None \
            else f"real faces, group {g}: {len(block['faces'])}"
        con.print(table(title, *main_table(block)))
        comp = block.get("comparison", {}).get("dlt_s_lambda_vs_a6_wp")
        if comp and comp["mse_reduction_pct"] is not None:
            con.print(("" if g is None else f"[{g}] ")
                      + f"DLT-S-lambda vs A6-WP: MSE {comp['mse_reduction_pct']:.1f}% lower, mean E_flip "
                      f"{(comp['e_flip_reduction_pct'] or 0):.1f}% lower, MSE lower on "
                      f"{comp['mse_lower_on_faces']}/{comp['faces_compared']} faces (paper: 90.5%, 94.7%)")
    if s["failed"]:
        con.print(f"[red]{s['failed']} of {s['fits']} fits failed[/red]")
    faces = f" of {counted(s['faces'], 'face')}" if s["data"] == "muct" else ""
    jobs = f" with {counted(s['jobs'], 'job')}" if s["data"] == "muct" else ""
    con.print(f"{s['fits']} fits{faces} in {s['wall_time_s']:.1f} s{jobs}")


def _compare_detectors(images: Path, model, detector: str, json_out: bool) -> None:
    """``evaluate real --detector mediapipe``: the photos through dlib and ``detector``."""
    from candidefit.evaluation.detectors import compare_detectors
    from candidefit.photo.detectors import detector_scheme
    from candidefit.util.jsonable import to_jsonable

    detector_scheme(detector)  # an unknown name: one line
    out = compare_detectors(images, model, tuple(dict.fromkeys(("dlib", detector))), warn=warning_line)
    if json_out:
        print_json(to_jsonable(out))
        return

    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    def error(e):
        return "-" if e is None else f"{e['median']:.3f} ({e['points']})"

    rows = [[r["image"], r["detector"], str(r["faces"]), num(r["detection_s"], ".3f"), num(r["landmarks_s"], ".3f"),
             num(r["fit_s"], ".3f"), error(r["landmark_error"]), num(r["rmse_px"], ".2f"), num(r["e_flip"], "d")]
            for r in out["rows"]]
    headers = ["image", "detector", "faces", "detection s", "landmarks s", "fit s", "landmark error / IOD (points)",
               "rmse px", "e_flip"]
    console().print(table(f"{images}: photos through {', '.join(out['detectors'])} (DLT-S-lambda)", headers, rows))
