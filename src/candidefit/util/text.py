"""Reading user text files for the parsers: UTF-8 text, line numbers, cells and numbers, each
error an :class:`~candidefit.errors.InputError` naming the file and the line."""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

from candidefit.errors import InputError
from candidefit.util.files import LANDMARK_MAX_BYTES, read_regular_file

_LINE_END = re.compile(r"\r\n|\r|\n")


# --- Landmark files -------------------------------------------------------------------------------

_CONTROL = re.compile(r"[\x00-\x08\x0e-\x1f]")


def _read_text(path: Path, what: str) -> str:
    """File text (UTF-8, BOM stripped); InputError for a missing, unreadable, special (FIFO,
    device, directory), oversized (:data:`~candidefit.util.files.LANDMARK_MAX_BYTES`), empty or
    binary file."""
    data = read_regular_file(path, LANDMARK_MAX_BYTES, what)
    if not data.strip():
        raise InputError(f"empty {what} file", path, 1)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputError(f"binary file, not a {what} text file", path, data.count(b"\n", 0, nul) + 1)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte 0x{data[exc.start]:02X}): save the {what} file as UTF-8", path,
                         data.count(b"\n", 0, exc.start) + 1) from None
    bad = _CONTROL.search(text)
    if bad:
        line = len(_LINE_END.findall(text, 0, bad.start())) + 1
        raise InputError(f"binary file (control characters), not a {what} text file", path, line)
    return text


def _show(text: str) -> str:
    """``repr`` of a piece of a file for a message, cut to about 40 characters."""
    text = str(text)
    return repr(text) if len(text) <= 40 else repr(text[:40]) + "..."


def _number(tok: str, path, lineno, what="coordinate") -> float:
    try:
        x = float(tok)
    except ValueError:
        raise InputError(f"{what} {_show(tok)} is not a number", path, lineno) from None
    if not math.isfinite(x):
        raise InputError(f"{what} {_show(tok)} is not finite", path, lineno)
    return x


def _int_cell(tok: str, what: str, path, lineno) -> int:
    try:
        return int(tok)
    except ValueError:
        raise InputError(f"{what} {_show(tok)} is not an integer", path, lineno) from None


def _lines(text: str):
    """(1-based line number, stripped line) of every line; handles LF, CRLF and CR."""
    return [(i, ln.strip()) for i, ln in enumerate(_LINE_END.split(text), 1)]


def _csv_rows(text: str, path):
    """(line number, cells) of each non-blank, non-comment CSV line."""
    for ln, s in _lines(text):
        if not s or s.startswith("#"):
            continue
        try:
            cells = next(csv.reader(io.StringIO(s)))
        except csv.Error as exc:
            raise InputError(f"malformed CSV line: {exc}", path, ln) from None
        yield ln, cells


def _is_number(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False
