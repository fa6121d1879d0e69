"""``candidefit evaluate semantics``: :func:`candidefit.evaluation.semantics.run_semantics` as a
command (its tables, or one JSON object with ``--json``; report.md and results.json with ``-o DIR``)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from candidefit.cli.common import note_cold_kernels, print_json, stderr_line, warning_line

__all__ = ["evaluate_semantics"]


def evaluate_semantics(faces: int | None, output: Path | None, json_out: bool, model_path: Path | None,
                       command: str | None) -> None:
    """Run the semantics evaluation (``faces``: the first N MUCT faces) and print or write it."""
    from candidefit.evaluation.semantics import run_semantics, semantics_table, write_semantics
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import check_output_dir
    from candidefit.util.jsonable import to_jsonable
    from candidefit.util.paths import shown_path

    if output is not None:
        check_output_dir(output)  # before the run: a bad -o must not cost the whole evaluation
    model = load_model(model_path)
    note_cold_kernels()
    summary = run_semantics(model, faces, warn=warning_line)
    if output is not None:
        written = write_semantics(summary, output, command)
        if not json_out:
            stderr_line(shown_path(f"wrote {len(written)} files to {output}"))
    if json_out:
        print_json(to_jsonable(summary))
    else:
        typer.echo(semantics_table(summary), nl=False)
        sys.stdout.flush()
