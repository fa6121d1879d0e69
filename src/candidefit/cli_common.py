"""Pieces shared by the command modules (:mod:`candidefit.cli`, :mod:`candidefit.cli_photo`,
:mod:`candidefit.cli_evaluate`): the common options and the one-JSON-object printer."""

from __future__ import annotations

import json
import sys

import typer

__all__ = ["ModelOpt", "JsonOpt", "print_json"]

ModelOpt = typer.Option(None, "--model", help="CANDIDE-3 .wfm file (default: see 'candidefit info').")
JsonOpt = typer.Option(False, "--json", help="Print exactly one JSON object on stdout.")


def print_json(obj) -> None:
    """Write ``obj`` as exactly one JSON object on stdout (NaN and inf are refused)."""
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    sys.stdout.flush()
