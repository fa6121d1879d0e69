"""``candidefit evaluate``: the evaluation of issue #4 as a command (registered in cli.py with
``app.command("evaluate")(evaluate)``).

Prints the per-variant table (or, with ``--json``, one JSON object on stdout), shows a progress
bar on stderr, and with ``-o DIR`` (checked before the run: a file or an unwritable folder is
one error line, exit 2) writes the Markdown report, plots, results.json and
records.csv. On real data the table is printed per group of faces (``annotated``: the ``.pts``
beside an image; ``dlib``: every detected face); warning lines (unreadable images skipped, the
``dlib`` group skipped without dlib/OpenCV) go to stderr as ``candidefit: warning: ...``.
With ``--data muct`` the MUCT faces are fitted (``--muct FILE``, ``--subset``, ``--faces``);
the printed tables are the paper's 104-face protocol beside the paper, every face, every camera,
the consistency measures and the issue's targets; a skipped row is one warning line. Bad options
raise :class:`~candidefit.errors.InputError` (one line, exit 2); ``--jobs`` above the usable CPUs
is capped to them with one warning line; Ctrl-C stops the workers and exits with 130, SIGTERM
with 143 (one line each; the workers are terminated, none is left running).
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import replace
from pathlib import Path

import typer

from candidefit.cli.common import (
    ProgressBar,
    capped_to_cpus,
    interruptible,
    note_cold_kernels,
    output_kept_only_if_written,
    print_json,
    stderr_line,
    warning_line,
)
from candidefit.errors import InputError

__all__ = ["evaluate"]


def _parse_variants(text: str | None):
    from candidefit.evaluation.protocol import VARIANTS

    if text is None:
        return VARIANTS
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names:
        raise InputError("--variants: give at least one variant")
    return names


def _command_line() -> str | None:
    """The command as the reports quote it (``candidefit evaluate ARGS``; None when not run as it)."""
    if len(sys.argv) > 1 and sys.argv[1] == "evaluate":
        return "candidefit evaluate " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    return None


def _prior_study(model, output, json_out: bool, jobs: int, seed: int) -> None:
    """``evaluate --prior-study``: run :func:`candidefit.evaluation.prior_study.run_prior_study`, print its
    table (or the JSON object), write its files with ``-o``."""
    from candidefit.evaluation.prior_study import (
        run_prior_study,
        study_table,
        write_prior_study,
    )

    note_cold_kernels()
    with _run_bar("prior study") as progress:
        study = run_prior_study(model, jobs=jobs, seed=seed, progress=progress)
    if output is not None:
        written = write_prior_study(study, output, _command_line())
        if not json_out:
            _wrote(written, output)
    if json_out:
        _print_json(study)
        return
    typer.echo(study_table(study), nl=False)


def _run_bar(label: str) -> ProgressBar:
    """The progress bar of a run on stderr (plain lines in a log file), drawn from its start."""
    bar = ProgressBar(label, eta=True, transient=True)
    bar(0, None)
    return bar


def _print_json(obj) -> None:
    """``obj`` (a summary with NumPy values, dataclasses ...) as the one JSON object on stdout."""
    from candidefit.util.jsonable import to_jsonable

    print_json(to_jsonable(obj))


def _wrote(written: list, output: Path) -> None:
    """``wrote N files to DIR`` on stderr, one line whatever the folder's name (no rich markup)."""
    from candidefit.util.paths import shown_path

    stderr_line(shown_path(f"wrote {len(written)} files to {output}"))


def _check_output(output: Path) -> None:
    """Refuse an ``-o`` that cannot take the report (a file, an unwritable folder) or a missing
    matplotlib, before anything runs.

    Raises
    ------
    InputError
        Naming the folder or the missing package.
    """
    from importlib.util import find_spec

    from candidefit.photo.outputs import check_output_dir

    if find_spec("matplotlib") is None:  # first: a refused -o leaves no folder behind
        raise InputError("-o writes plots, which need matplotlib: pip install 'candidefit[plot]'")
    check_output_dir(output)


@interruptible("the evaluation was not finished")
@output_kept_only_if_written
def evaluate(
    data: str = typer.Option("synthetic", "--data", help="synthetic (ground truth), real (photos: .pts "
                             "annotations and dlib-detected faces), muct (the paper's data set), aflw2000 "
                             "(head pose against AFLW2000-3D's ground truth, beside eos and solvePnP) or semantics "
                             "(the units against their landmark correlates on MUCT and the videos, and the blinks)."),
    aflw: Path | None = typer.Option(None, "--aflw", help="AFLW2000-3D folder (default ../shared/aflw2000); "
                                        "with --data aflw2000."),
    muct: Path | None = typer.Option(None, "--muct", help="MUCT landmark CSV (default "
                                        "../shared/muct/muct68.csv); with --data muct."),
    subset: str = typer.Option("all", "--subset", help="MUCT faces: all (5,000) or frontal (camera a, "
                               "not mirrored: 500)."),
    faces: int | None = typer.Option(None, "--faces", help="MUCT: only the first N faces of the subset "
                                        "(ordered by subject, session, camera, mirror); AFLW: the first N "
                                        "faces of the protocol (by index)."),
    images: Path | None = typer.Option(None, "--images", help="Folder of real images, .pts annotations "
                                          "beside them where there are (default ../shared/images)."),
    trials: int = typer.Option(200, "--trials", min=1, help="Number of synthetic faces."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the synthetic faces (>= 0)."),
    noise: float = typer.Option(1.0, "--noise", help="Synthetic pixel noise σ (px)."),
    landmarks: str = typer.Option(
        "ibug68", "--landmarks",
        help="Landmark scheme: ibug68 or all (--data muct: muct68; --data aflw2000: pt3d68, reannotated or "
             "both, the default).",
    ),
    lambda_t: float = typer.Option(10.0, "--lambda", help="Prior weight λ_t of the variants with a prior."),
    lambda_c: float = typer.Option(0.3, "--lambda-c", help="Correlation threshold λ_c, in (0, 1]."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes (at most the usable CPUs)."),
    output: Path | None = typer.Option(None, "-o", "--output", help="Write report.md, plots and data here."),
    json_out: bool = typer.Option(False, "--json", help="Print exactly one JSON object on stdout."),
    variants: str | None = typer.Option(None, "--variants", help="Comma-separated variants (default all nine)."),
    no_sweeps: bool = typer.Option(False, "--no-sweeps", help="Skip the λ_t, λ_c and noise sweeps."),
    no_detect: bool = typer.Option(False, "--no-detect", help="Real data: annotated faces only (no dlib group); "
                                   "AFLW: no photo path (the nine images through dlib and MediaPipe)."),
    detector: str = typer.Option(
        "dlib", "--detector",
        help="Real data: dlib (the variants on annotated and dlib-detected faces) or mediapipe (instead: every "
             "photo through both detectors: landmark error at the iBUG-equivalent points, fit error, e_flip, time).",
    ),
    jaw: str = typer.Option("silhouette", "--jaw", help="Synthetic jaw-line points: silhouette (on the projected "
                            "outline, fitted with the dynamic contour) or vertices (fixed vertices, fixed contour)."),
    prior_study: bool = typer.Option(False, "--prior-study", help="Instead: the prior study (every prior over a "
                                     "λ_t sweep on MUCT and synthetic faces; Pareto plot and table with -o)."),
    model: Path | None = typer.Option(None, "--model", help="CANDIDE-3 .wfm file."),
):
    """Evaluate every fitting variant of the paper on synthetic or real faces."""
    from candidefit.evaluation.protocol import DATA_KINDS, EvaluationConfig
    from candidefit.evaluation.synthetic import SyntheticConfig
    from candidefit.model.lookup import load_model

    if data == "semantics":
        from candidefit.cli.semantics import evaluate_semantics

        evaluate_semantics(faces, output, json_out, model, _command_line())
        return
    if data not in DATA_KINDS + ("aflw2000",):
        raise InputError(f"data must be synthetic, real, muct, aflw2000 or semantics, got {data!r}", param="data")
    if data == "aflw2000" and not prior_study:
        _aflw(aflw, landmarks, faces, variants, jobs, output, json_out, model, photos=not no_detect)
        return
    config = EvaluationConfig(  # checked also for --prior-study (which uses --jobs and --seed): one check
        data=data, trials=trials, seed=seed, noise_px=noise, landmarks=landmarks, lambda_t=lambda_t,
        lambda_c=lambda_c, variants=_parse_variants(variants), jobs=jobs, images=images, sweeps=not no_sweeps,
        synthetic=SyntheticConfig(jaw=jaw), detect=not no_detect, muct=muct, subset=subset,
        faces=faces).validated()
    if output is not None:
        _check_output(output)  # before the run: a bad -o must not cost the whole evaluation
    m = load_model(model)
    if prior_study:
        _prior_study(m, output, json_out, capped_to_cpus(jobs, "--jobs"), seed)
    elif detector != "dlib" and config.data == "real":
        _compare_detectors(config.images, m, detector, json_out)
    elif detector != "dlib":
        raise InputError(f"--detector {detector} needs --data real")
    else:
        _evaluation(config, m, output, json_out)


def _evaluation(config, model, output: Path | None, json_out: bool) -> None:
    """The evaluation of :func:`candidefit.evaluation.protocol.run_evaluation`: its tables (or
    the JSON object), its report with ``-o``."""
    from candidefit.evaluation.protocol import run_evaluation
    from candidefit.evaluation.report import write_report

    config = replace(config, jobs=capped_to_cpus(config.jobs, "--jobs"))  # warns only once the run starts
    note_cold_kernels()
    with _run_bar(f"evaluate {config.data}") as progress:
        result = run_evaluation(config, model, progress, warn=warning_line)
    if output is not None:
        written = write_report(result, output, _command_line())
        if not json_out:
            _wrote(written, output)
    if json_out:
        _print_json(result.summary)
    else:
        _print_summary(result.summary)


def _print_summary(s: dict) -> None:
    """The tables of an evaluation's summary on stdout: MUCT's (:func:`_print_muct`), else one
    per group of faces with the comparison of DLT-S-lambda and A6-WP, then the fits failed and
    the time."""
    from rich.console import Console

    from candidefit.evaluation.report import main_table

    con = Console()
    if not con.is_terminal:
        con = Console(width=170)  # a pipe or file gets the whole table, unsquashed
    if s["data"] == "muct":
        _print_muct(con, s)
        return
    groups = s.get("groups") or {None: s}
    for g, block in groups.items():
        block = {**s, **block}
        headers, rows = main_table(block)
        title = (f"{s['data']} faces: {s['trials']}, landmarks {s['landmarks']}, seed {s['seed']}"
                 + (f", noise {s['noise_px']:g} px" if s["noise_px"] is not None else "")) if g is None \
            else f"real faces, group {g}: {len(block['faces'])}"
        con.print(_table(title, headers, rows))
        comp = block.get("comparison", {}).get("dlt_s_lambda_vs_a6_wp")
        if comp and comp["mse_reduction_pct"] is not None:
            con.print(("" if g is None else f"[{g}] ")
                      + f"DLT-S-lambda vs A6-WP: MSE {comp['mse_reduction_pct']:.1f}% lower, mean E_flip "
                      f"{(comp['e_flip_reduction_pct'] or 0):.1f}% lower, MSE lower on "
                      f"{comp['mse_lower_on_faces']}/{comp['faces_compared']} faces (paper: 90.5%, 94.7%)")
    if s["failed"]:
        con.print(f"[red]{s['failed']} of {s['fits']} fits failed[/red]")
    con.print(f"{s['fits']} fits in {s['wall_time_s']:.1f} s")


def _aflw_sets(landmarks: str) -> tuple[str, ...]:
    """``--landmarks`` of ``--data aflw2000``: pt3d68, reannotated or both (ibug68, the option's default: both)."""
    from candidefit.evaluation.aflw_data import AFLW_SETS

    return AFLW_SETS if landmarks in ("both", "ibug68") else (landmarks,)


def _aflw(folder, landmarks, faces, variants, jobs, output, json_out: bool, model, photos: bool) -> None:
    """``evaluate --data aflw2000``: :func:`candidefit.evaluation.aflw.run_aflw`, its tables (or the
    JSON object), its report with ``-o`` (``photos``: the nine images through dlib and MediaPipe too)."""
    from rich.console import Console

    from candidefit.evaluation.aflw import AflwConfig, run_aflw
    from candidefit.evaluation.aflw_report import aflw_tables, write_aflw_report
    from candidefit.model.lookup import load_model

    config = AflwConfig(aflw=folder, sets=_aflw_sets(landmarks), faces=faces, variants=_parse_variants(variants),
                        jobs=jobs, photos=photos).validated()
    if output is not None:
        _check_output(output)
    m = load_model(model)
    config = replace(config, jobs=capped_to_cpus(config.jobs, "--jobs"))
    note_cold_kernels()
    with _run_bar("evaluate aflw2000") as progress:
        summary, records = run_aflw(config, m, progress, warn=warning_line)
    if output is not None:
        written = write_aflw_report(summary, records, output, _command_line())
        if not json_out:
            _wrote(written, output)
    if json_out:
        _print_json(summary)
        return
    con = Console() if Console().is_terminal else Console(width=200)
    for title, (headers, rows) in aflw_tables(summary).items():
        con.print(_table(title, headers, rows))
    if summary["skipped"]:
        con.print(f"[yellow]{summary['skipped']} rows skipped[/yellow] (see the warnings)")
    con.print(f"{summary['faces']} faces × {len(summary['landmarks'])} landmark set(s) in "
              f"{summary['wall_time_s']:.1f} s with {summary['jobs']} job(s)")


def _table(title: str, headers: list, rows: list):
    """A rich table: the first column left-aligned, the numbers right-aligned."""
    from rich.table import Table

    t = Table(title=title)
    for i, h in enumerate(headers):
        t.add_column(h, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*r)
    return t


def _print_muct(con, s: dict) -> None:
    """The MUCT tables: paper protocol beside the paper, all faces, per camera, targets."""
    from candidefit.evaluation.report import muct_tables

    for title, (headers, rows) in muct_tables(s).items():
        con.print(_table(title, headers, rows))
    if s["skipped"]:
        con.print(f"[yellow]{s['skipped']} of {s['rows']} rows skipped[/yellow] (see the warnings)")
    if s["failed"]:
        con.print(f"[red]{s['failed']} of {s['fits']} fits failed[/red]")
    con.print(f"{s['fits']} fits of {s['faces']} faces in {s['wall_time_s']:.1f} s with {s['jobs']} job(s)")


def _compare_detectors(images: Path | None, model, detector: str, json_out: bool) -> None:
    """``evaluate --data real --detector mediapipe``: the photos through dlib and ``detector``
    (:func:`candidefit.evaluation.detectors.compare_detectors`), as a table or one JSON object."""
    from rich.console import Console

    from candidefit.evaluation.detectors import compare_detectors
    from candidefit.photo.detectors import detector_scheme
    from candidefit.util.paths import shared_dir

    detector_scheme(detector)  # an unknown name: one line
    folder = images if images is not None else shared_dir() / "images"
    out = compare_detectors(folder, model, tuple(dict.fromkeys(("dlib", detector))), warn=warning_line)
    if json_out:
        _print_json(out)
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
    Console(width=170).print(_table(f"{folder}: photos through {', '.join(out['detectors'])} (DLT-S-lambda)",
                                    headers, rows))
