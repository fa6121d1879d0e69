"""Pieces shared by the command modules (:mod:`candidefit.cli.app`, :mod:`candidefit.cli.photo`,
:mod:`candidefit.cli.evaluate`): the common options, the one-JSON-object printer and the
one-line stderr messages."""

from __future__ import annotations

import json
import re
import sys

import typer

__all__ = ["ModelOpt", "JsonOpt", "print_json", "FLAG_NAMES", "cli_message", "error_line", "warning_line",
           "stderr_line"]

ModelOpt = typer.Option(None, "--model", help="CANDIDE-3 .wfm file (default: see 'candidefit info').")
JsonOpt = typer.Option(False, "--json", help="Print exactly one JSON object on stdout.")

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


#: Command-line flag of each library argument an :class:`~candidefit.errors.InputError` may name
#: (its ``param``); :func:`cli_message` rewrites the message with the flag.
FLAG_NAMES = {"lambda_t": "--lambda", "lambda_c": "--lambda-c", "camera": "--camera",
              "focal_length": "--focal-length", "contour": "--contour", "method": "--method",
              "image_size": "--image-size", "prior": "--prior",
              # the model file: find_model / load_model's 'path' (no other error names 'path')
              "path": "--model", "max_pixels": "--max-pixels",
              # fit and track (pipeline and detect)
              "smooth": "--smooth", "settle_frames": "--settle-frames", "min_score": "--min-score",
              "upsample": "--upsample",
              # evaluate (EvaluationConfig and the MUCT reader)
              "data": "--data", "trials": "--trials", "seed": "--seed", "noise_px": "--noise",
              "landmarks": "--landmarks", "jobs": "--jobs", "variants": "--variants",
              "images": "--images", "muct": "--muct", "subset": "--subset", "faces": "--faces"}


def cli_message(exc) -> str:
    """The one-line message of a candidefit error, with library argument names as flags."""
    name = FLAG_NAMES.get(getattr(exc, "param", None) or "")
    return str(exc.with_param_name(name) if name else exc)


def print_json(obj) -> None:
    """Write ``obj`` as exactly one JSON object on stdout (NaN and inf are refused)."""
    sys.stdout.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    sys.stdout.flush()


def stderr_line(text: str) -> None:
    """Write ``text`` as exactly one line on stderr.

    Line breaks and other control characters (from a file name, say) are written as escapes
    (``\\n``, ``\\x1b``), and characters the stream cannot encode (a non-UTF-8 file name's
    surrogates) as backslash escapes, so that the message is one line and never fails.
    """
    text = _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(text))
    stream = sys.stderr
    encoding = getattr(stream, "encoding", None) or "utf-8"
    try:
        text = text.encode(encoding, "backslashreplace").decode(encoding, "replace")
    except LookupError:
        text = text.encode("ascii", "backslashreplace").decode("ascii")
    stream.write(text + "\n")
    stream.flush()


def error_line(message: str) -> None:
    """``candidefit: error: MESSAGE`` as one line on stderr (:func:`stderr_line`)."""
    stderr_line(f"candidefit: error: {message}")


def warning_line(message: str) -> None:
    """``candidefit: warning: MESSAGE`` as one line on stderr (:func:`stderr_line`)."""
    stderr_line(f"candidefit: warning: {message}")
