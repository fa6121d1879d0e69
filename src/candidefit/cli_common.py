"""Pieces shared by the command modules (:mod:`candidefit.cli`, :mod:`candidefit.cli_photo`,
:mod:`candidefit.cli_evaluate`): the common options and the one-JSON-object printer."""

from __future__ import annotations

import json
import sys

import typer

__all__ = ["ModelOpt", "JsonOpt", "print_json", "FLAG_NAMES", "cli_message"]

ModelOpt = typer.Option(None, "--model", help="CANDIDE-3 .wfm file (default: see 'candidefit info').")
JsonOpt = typer.Option(False, "--json", help="Print exactly one JSON object on stdout.")


#: Command-line flag of each library argument an :class:`~candidefit.errors.InputError` may name
#: (its ``param``); :func:`cli_message` rewrites the message with the flag.
FLAG_NAMES = {"lambda_t": "--lambda", "lambda_c": "--lambda-c", "camera": "--camera",
              "focal_length": "--focal-length", "contour": "--contour", "method": "--method",
              "image_size": "--image-size", "prior": "--prior"}


def cli_message(exc) -> str:
    """The one-line message of a candidefit error, with library argument names as flags."""
    name = FLAG_NAMES.get(getattr(exc, "param", None))
    return str(exc.with_param_name(name) if name else exc)


def print_json(obj) -> None:
    """Write ``obj`` as exactly one JSON object on stdout (NaN and inf are refused)."""
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    sys.stdout.flush()
