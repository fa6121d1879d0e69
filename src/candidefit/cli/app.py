"""The ``candidefit`` command line (Typer): the app, the model commands and :func:`main`, which
turns every user error (an InputError, a usage error) into one line ``candidefit: error: ...``
and exit status 2, no traceback."""

from __future__ import annotations

import itertools
import os
import re
import signal
import sys
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from itertools import takewhile
from pathlib import Path
from typing import Any

import typer

from candidefit.cli.batch import batch
from candidefit.cli.bench import bench
from candidefit.cli.common import (
    SCHEMES,
    HelpCommand,
    HelpGroup,
    JsonOpt,
    ModelOpt,
    ModelPathOpt,
    cli_message,
    error_line,
    json_printed,
    refuse_old_spelling,
    stderr_line,
    stdout_line,
    warning_line,
)
from candidefit.cli.common import print_json as _print_json
from candidefit.cli.evaluate import evaluate
from candidefit.cli.options import LambdaCOpt, check_scheme
from candidefit.cli.photo import demo, fit, track
from candidefit.cli.view import view
from candidefit.errors import CandidefitError, InputError

app = typer.Typer(name="candidefit",
                  help="Fit the CANDIDE-3 face model (pose, 14 shape and 65 action parameters) to faces.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, cls=HelpGroup)
model_app = typer.Typer(help="Manage the CANDIDE-3 model file.", no_args_is_help=True, cls=HelpGroup)
app.add_typer(model_app, name="model")


def _print_version(value: bool) -> None:
    """``--version``: print ``candidefit VERSION`` and exit."""
    if value:
        from candidefit._version import __version__

        typer.echo(f"candidefit {__version__}")
        raise typer.Exit()


@app.callback()
def _options(version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                          help="Print the version and exit.")) -> None:
    """Fit the CANDIDE-3 face model (pose, 14 shape and 65 action parameters) to faces."""


@app.command(cls=HelpCommand)
def info(model: Path | None = ModelOpt, json_out: bool = JsonOpt):
    """Print a summary of the CANDIDE-3 model: sizes, unit names, where it was found."""
    from candidefit.model.lookup import load_model

    m = load_model(model)
    summary = m.summary()
    if json_out:
        _print_json(summary)
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console()
    con.print(f"[bold]CANDIDE-3 model[/bold] {summary['model_path']}")
    t = Table(show_header=False, box=None)
    for k in ("vertices", "used_vertices", "triangles", "shape_units", "animation_units"):
        t.add_row(k.replace("_", " "), str(summary[k]))
    con.print(t)
    con.print("[bold]shape units:[/bold] " + "; ".join(summary["shape_unit_names"]))
    con.print("[bold]animation units:[/bold] " + "; ".join(  # names, with their FAP unit
        escape(n) + (escape(f" [{u}]") if u else "") for n, u in zip(summary["animation_unit_names"],
                                                                    summary["animation_unit_fap_units"], strict=True)))


@app.command(cls=HelpCommand)
def subsets(
    scheme: str = typer.Option("ibug68", "--scheme", help=f"Landmark scheme: {SCHEMES} or a CSV file."),
    landmarks: str | None = typer.Option(None, "--landmarks", hidden=True),  # the old name of --scheme: refused
    lambda_c: float = LambdaCOpt,
    full: bool = typer.Option(False, "--full-columns", help="Correlate the full columns of A and S (not only the "
                              "landmarks' rows)."),
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
):
    """Estimable parameters, correlation-based subsets U_k and the units the fit ties, for a landmark scheme."""
    from candidefit.fit.subsets import check_lambda_c, split_parameters
    from candidefit.model.lookup import load_model

    if landmarks is not None:
        refuse_old_spelling("subsets --landmarks SCHEME", "subsets --scheme SCHEME")
    lc = check_lambda_c(lambda_c)
    m = load_model(model)
    chosen = check_scheme(scheme, m)
    a = split_parameters(m.A, chosen.vertex_indices, m.animation_unit_names, lc, not full, M_I=chosen.pair_rows(m.A))
    s = split_parameters(m.S, chosen.vertex_indices, m.shape_unit_names, lc, not full, M_I=chosen.pair_rows(m.S))
    out: dict[str, Any] = {"landmarks": chosen.name, "feature_points": int(len(chosen.vertex_indices)), "lambda_c": lc,
                           "correlation": "full" if full else "restricted",
                           "estimable_animation_units": len(a.estimable), "estimable_shape_units": len(s.estimable),
                           "non_estimable_animation_units": [m.animation_unit_names[i] for i in a.non_estimable],
                           "non_estimable_shape_units": [m.shape_unit_names[i] for i in s.non_estimable],
                           # the names beside the counts above (kept as counts for existing readers)
                           "estimable_animation_unit_names": [m.animation_unit_names[i] for i in a.estimable],
                           "estimable_shape_unit_names": [m.shape_unit_names[i] for i in s.estimable],
                           "animation_subsets": a.subset_names(), "shape_subsets": s.subset_names(),
                           "confounded_shape_units": _confounded(m, chosen), "tied_animation_units": _tied(m, chosen)}
    if json_out:
        _print_json(out)
        return
    typer.echo(f"scheme {chosen.name}: {out['feature_points']} feature points with vertices; "
               f"lambda_c = {lc} ({out['correlation']} correlation)")
    typer.echo(f"estimable: {out['estimable_animation_units']} of {m.n_animation_units} animation units, "
               f"{out['estimable_shape_units']} of {m.n_shape_units} shape units")
    if out["non_estimable_animation_units"]:
        typer.echo("not estimable (animation): " + "; ".join(out["non_estimable_animation_units"]))
    if out["non_estimable_shape_units"]:
        typer.echo("not estimable (shape): " + "; ".join(out["non_estimable_shape_units"]))
    for label, subs in (("shape", out["shape_subsets"]), ("animation", out["animation_subsets"])):
        for k, U in enumerate(subs):
            typer.echo(f"{label} U_{k} ({len(U)}): " + "; ".join(U))
    if out["tied_animation_units"]:
        typer.echo("tied by the fit (held at 0, reported by the named unit): " + "; ".join(
            f"{n} <- {', '.join(js)}" for n, js in out["tied_animation_units"].items()))
    for name, c in out["confounded_shape_units"].items():
        why = "the same deformation on every vertex" if c["everywhere"] else "the same on these rows only"
        typer.echo(f"confounded: shape unit {name} = a combination of {'; '.join(c['animation_units'])} ({why})")


def _tied(m, scheme) -> dict[str, list[str]]:
    """The animation units the fit ties into a named unit: named id → the tied ids."""
    from candidefit.fit.ties import unit_ties

    ids = m.animation_unit_ids
    return {ids[n]: [ids[j] for j in sorted(js)] for n, js in sorted(unit_ties(m, scheme).groups().items())}


def _confounded(m, scheme) -> dict[str, dict]:
    """The shape units that are combinations of animation units on the scheme's rows (and on all)."""
    from candidefit.fit.subsets import confounded_shape_units

    everywhere = confounded_shape_units(m.S, m.A)
    return {m.shape_unit_names[j]: {"animation_units": [m.animation_unit_names[i] for i in ii],
                                    "everywhere": j in everywhere}
            for j, ii in confounded_shape_units(scheme.pair_rows(m.S), scheme.pair_rows(m.A)).items()}


for command in (fit, track, demo):
    app.command(cls=HelpCommand)(command)
app.add_typer(evaluate, name="evaluate")
app.add_typer(bench, name="bench")
app.command(cls=HelpCommand)(view)
app.command(cls=HelpCommand)(batch)


@model_app.command("install", cls=HelpCommand)
def model_install(
    file: Path | None = typer.Argument(None, exists=True, dir_okay=False, readable=True, show_default=False,
                                       metavar="FILE", help="The .wfm file to validate and install."),
    model: Path | None = typer.Option(None, "--model", exists=True, dir_okay=False, readable=True,
                                      help="The same as FILE (as every command, install takes --model)."),
    force: bool = typer.Option(False, "--force", help="Replace another model installed there."),
):
    """Validate a CANDIDE-3 .wfm file and copy it to the per-user data directory.

    \b
    candidefit model install FILE
    candidefit model install --model FILE"""
    from candidefit.model.lookup import install_model

    if file is not None and model is not None and file != model:
        raise InputError("give the .wfm file once: FILE or --model FILE, not two files")
    file = file if file is not None else model
    if file is None:
        raise InputError("give the .wfm file to install: candidefit model install FILE (or --model FILE)")
    _check_replaced(file, force)
    dest = install_model(file)
    stdout_line(f"installed {file} -> {dest}")


def _check_replaced(file: Path, force: bool) -> None:
    """Refuse, without ``--force``, to overwrite an installed model of another fingerprint (a damaged
    one, which no fit can read, is replaced)."""
    from candidefit.model.lookup import load_model, user_model_path

    dest = user_model_path()
    if force or not dest.is_file() or dest.read_bytes() == file.read_bytes():
        return
    new = load_model(file).fingerprint  # an invalid FILE: its own error first
    try:
        old = load_model(dest).fingerprint
    except InputError as exc:
        warning_line(f"replacing a damaged model: {exc}")
        return
    if old != new:
        raise InputError(f"{dest} holds another model (fingerprint {old}, {file}: {new}); give --force to replace it")


@model_app.command("path", cls=HelpCommand)
def model_path(model: Path | None = ModelPathOpt):
    """Print where the model is found (and every place searched)."""
    from candidefit.model.lookup import find_model, model_search_path

    for how, p in model_search_path(model):
        real = p.resolve() if p.is_file() else None  # a path through a link: where it leads, as 'using' names it
        shown = "" if real is None else f"  (exists{'' if real == p.absolute() else f': {real}'})"
        stdout_line(f"{how}: {p}{shown}")
    stdout_line(f"using: {find_model(model).resolve()}")  # the file read: the path 'info' and the results show


def _one_blas_thread() -> None:
    """One BLAS thread (OpenBLAS's threads: 3x slower on 2 cores for these small matrices)."""
    with suppress(Exception):  # a speed setting, never a reason to fail
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); return its exit status: 0
    success, 1 some inputs failed, 2 a user error or nothing done, 130 interrupted. Library
    warnings are not shown (unless ``-W`` or ``PYTHONWARNINGS`` ask for them)."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # no FFmpeg chatter beside our errors
    with warnings.catch_warnings(), _sigint_noted() as interrupted:
        if not sys.warnoptions:
            warnings.simplefilter("ignore")
        try:
            _one_blas_thread()  # inside: a Ctrl-C while threadpoolctl reads /proc/self/maps is one line too
            return _run(argv, interrupted)
        except KeyboardInterrupt:  # outside Typer's own handling (which gives status 130)
            return _interrupted()
        except BrokenPipeError:  # `candidefit ... | head`: the reader went away; stay quiet
            with suppress(OSError, ValueError):  # stdout to the null device: the final flush cannot fail
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 1


@contextmanager
def _sigint_noted() -> Iterator[Callable[[], bool]]:
    """Ctrl-C raises KeyboardInterrupt and is noted (yields ``interrupted() -> bool``)."""
    noted: list[int] = []

    def on_sigint(signum, frame):
        noted.append(signum)
        raise KeyboardInterrupt

    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield lambda: False  # SIGINT ignored (started in the background) or handled by the caller
        return
    try:
        previous = signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread: Python handles signals there only
        yield lambda: False
        return
    try:
        yield lambda: bool(noted)
    finally:
        signal.signal(signal.SIGINT, previous)


def _run(argv: list[str] | None, interrupted=lambda: False) -> int:
    """The Typer app, every error it raises one line and an exit status (``--json``: also ``{"error": ...}``)."""
    args, printed = list(sys.argv[1:] if argv is None else argv), json_printed()

    def failed(message: str, status: int) -> int:
        error_line(message)
        if json_printed() == printed and _wants_json(args):
            _print_json({"error": message})
        return status

    try:
        rc = app(args=argv, prog_name="candidefit", standalone_mode=False)
    except InputError as exc:
        return failed(cli_message(exc), 2)
    except CandidefitError as exc:
        return failed(str(exc), 1)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:  # Typer's answer to end-of-input at a prompt or Ctrl-C
        return _interrupted()
    except SystemExit as exc:  # Typer exits on its own after a broken pipe
        return exc.code if isinstance(exc.code, int) else 1
    except Exception as exc:
        if interrupted():  # Ctrl-C that surfaced as another exception
            return _interrupted()
        # a usage error of the parser (Typer's bundled Click or Click): both carry exit_code and format_message()
        if not (isinstance(getattr(exc, "exit_code", None), int) and callable(getattr(exc, "format_message", None))):
            raise  # a bug: its traceback is the useful report
        message = _usage_error(exc, args)
        return 2 if message is None else failed(message, 2)
    if rc == 130:  # Typer turns KeyboardInterrupt inside a command into exit status 130
        return _interrupted()
    return rc if isinstance(rc, int) else 0


def _usage_error(exc: Any, argv: list[str]) -> str | None:
    """The message of a usage error (None: a group without a command, its help printed)."""
    ctx = getattr(exc, "ctx", None)
    path = getattr(ctx, "command_path", None) or " ".join(_command(argv)[1])
    message = exc.format_message().strip()
    option = (getattr(exc, "option_name", None), *(getattr(getattr(exc, "param", None), "opts", None) or ()))
    if "--image-size" in option:  # not Typer's words on one number: what was given, and how
        k = argv.index("--image-size") + 1 if "--image-size" in argv else len(argv)
        given = " ".join(takewhile(lambda t: t[:1] != "-" or t[1:2].isdigit(), argv[k:k + 2]))
        return (f"--image-size takes two whole numbers: --image-size W H (width, height in pixels), got "
                f"{given or 'none'}")
    if any(cls.__name__ == "NoArgsIsHelpError" for cls in type(exc).__mro__):  # Click's 'no arguments: the help'
        if message:  # plain Click formats the help into the message; Typer's rich help is printed already
            sys.stdout.write(message + "\n")
            sys.stdout.flush()
        error_line(f"missing command (the commands are listed above; '{path} --help')")
        return None
    return f"{_plain_words(message.rstrip('.'), argv)} (see '{path} --help')"


#: The parser's wordings of a bad option value, in the project's ("--max-frames must be 1 or more, got 0").
_PARSER_WORDS = ((re.compile(r"^Invalid value for '(-[\w-]+)'(?: / '[^']+')?: (?:'([^']*)' is not|Input should be)"),
                  r"\1 must be"), (re.compile(r"greater than or equal to (\S+)"), r"\1 or more"),
                 (re.compile(r"less than or equal to (\S+)"), r"\1 or less"),
                 (re.compile(r"a valid integer, unable to parse string as an integer"), "a whole number"),
                 (re.compile(r"a valid number, unable to parse string as a number"), "a number"))


def _plain_words(message: str, argv: list[str]) -> str:
    """A usage error's text in the project's words (Typer's range and type errors), with the value given."""
    for pattern, words in _PARSER_WORDS:
        message = pattern.sub(words, message)
    option = message.split(" must be ", 1)[0]
    if option == message or not option.startswith("-"):
        return message
    given = [v for k, v in itertools.pairwise(argv) if k == option]
    given += [t.split("=", 1)[1] for t in argv if t.startswith(option + "=")]
    return f"{message}, got {given[-1]}" if given else message


def _command(argv: list[str]) -> tuple[Any, list[str]]:
    """The (sub)command that ``argv`` names and its path's names."""
    group, path = typer.main.get_command(app), ["candidefit"]
    for token in argv:
        sub = getattr(group, "commands", {}).get(token)
        if sub is None:
            break
        group = sub
        path.append(token)
    return group, path


def _wants_json(argv: list[str]) -> bool:
    """``argv`` gives ``--json`` (before any ``--``) to a command that takes it."""
    given = argv[:argv.index("--")] if "--" in argv else argv
    return "--json" in given and any("--json" in p.opts for p in _command(given)[0].params)


def _interrupted() -> int:
    stderr_line("candidefit: interrupted")
    return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
