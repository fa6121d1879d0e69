"""The ``candidefit`` command line (Typer).

Every command reports user errors (:class:`~candidefit.errors.InputError`) as one line on
stderr, ``candidefit: error: FILE:LINE: message``, and exits with status 2; no traceback.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from .errors import CandidefitError, InputError

app = typer.Typer(
    name="candidefit",
    help="Fit the CANDIDE-3 face model (pose, 14 shape and 65 action parameters) to faces.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
model_app = typer.Typer(help="Manage the CANDIDE-3 model file.", no_args_is_help=True)
app.add_typer(model_app, name="model")

ModelOpt = typer.Option(None, "--model", help="CANDIDE-3 .wfm file (default: see 'candidefit info').")
JsonOpt = typer.Option(False, "--json", help="Print exactly one JSON object on stdout.")


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    sys.stdout.flush()


@app.command()
def info(model: Optional[Path] = ModelOpt, json_out: bool = JsonOpt):
    """Print a summary of the CANDIDE-3 model: sizes, unit names, where it was found."""
    from .model import load_model

    m = load_model(model)
    summary = m.summary()
    if json_out:
        _print_json(summary)
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]CANDIDE-3 model[/bold] {summary['model_path']}")
    t = Table(show_header=False, box=None)
    for k in ("vertices", "used_vertices", "triangles", "shape_units", "animation_units"):
        t.add_row(k.replace("_", " "), str(summary[k]))
    con.print(t)
    con.print("[bold]shape units:[/bold] " + "; ".join(summary["shape_unit_names"]))
    con.print("[bold]animation units:[/bold] " + "; ".join(
        f"{i}" + (f" [{u}]" if u else "") for i, u in zip(summary["animation_unit_ids"],
                                                          summary["animation_unit_fap_units"])))


@model_app.command("install")
def model_install(file: Path = typer.Argument(..., help="The .wfm file to validate and install.")):
    """Validate a CANDIDE-3 .wfm file and copy it to the per-user data directory."""
    from .model import install_model

    dest = install_model(file)
    typer.echo(f"installed {file} -> {dest}")


@model_app.command("path")
def model_path(model: Optional[Path] = ModelOpt):
    """Print where the model is found (and every place searched)."""
    from .model import find_model, model_search_path

    for how, p in model_search_path(model):
        typer.echo(f"{how}: {p}{'  (exists)' if p.is_file() else ''}")
    typer.echo(f"using: {find_model(model)}")


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the Typer app, turning candidefit errors into one line and exit 2."""
    try:
        app(args=argv, standalone_mode=False)
    except InputError as exc:
        typer.echo(f"candidefit: error: {exc}", err=True)
        return 2
    except CandidefitError as exc:
        typer.echo(f"candidefit: error: {exc}", err=True)
        return 1
    except typer.Exit as exc:  # noqa: PERF203
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("candidefit: aborted", err=True)
        return 130
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        if isinstance(exc, click.exceptions.Exit):
            return exc.exit_code
        raise
    return 0


def _entry() -> None:  # pragma: no cover
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
