"""The data sets' CSV files (MUCT, AFLW2000-3D): the header checked, each row with its line, a row
that gives no face skipped with one warning line (:class:`SkippedRow`)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from candidefit.errors import InputError, whole_number
from candidefit.util.files import LANDMARK_MAX_BYTES, read_regular_file

__all__ = ["SkippedRow", "skip_row", "check_faces", "fewer_faces", "good_rows", "number", "point_outside"]


@dataclass(frozen=True)
class SkippedRow:
    """A row of the file that gives no face, and why."""

    path: str
    line: int
    name: str | None
    reason: str

    def __str__(self) -> str:
        who = f" ({self.name})" if self.name else ""
        return f"{self.path}:{self.line}: skipping row{who}: {self.reason}"


def skip_row(skipped: list[SkippedRow], warn: Callable[[str], None], path, line: int, name: str | None,
             reason: str) -> None:
    """Count the row in ``skipped`` and send its line to ``warn``."""
    row = SkippedRow(str(path), line, name, reason)
    skipped.append(row)
    warn(str(row))


def check_faces(faces: int | None) -> None:
    """InputError unless ``faces`` is None or a whole number >= 1 (``[:-5]`` would drop the last five)."""
    if faces is not None:
        whole_number(faces, "faces")


def fewer_faces(asked: int | None, n: int, where: str, warn: Callable[[str], None]) -> int | None:
    """The face count to record of a run that asked for ``asked`` faces (None: all) of ``where``, which
    has ``n``: ``n``, with one ``warn`` line, when that is fewer; else ``asked``.

    >>> fewer_faces(600, 500, "muct.csv", print)
    faces: only 500 in muct.csv (600 asked); all 500 are evaluated
    500
    """
    if asked is None or n >= asked:
        return asked
    warn(f"faces: only {n} in {where} ({asked} asked); all {n} are evaluated")
    return n


def good_rows(path: Path, required: Sequence[str], what: str, key: str, parse: Callable, skipped: list[SkippedRow],
              warn: Callable[[str], None], header: str = "the header", hint: str = "") -> tuple[dict, int]:
    """``{name: parse(cells, col, line)}`` of the good rows of a CSV file by their ``key`` column, and the
    number of non-blank rows; a bad row (``parse`` raises ValueError with the reason) or a repeated name is
    skipped (:func:`skip_row`); InputError naming the file for a bad file or a missing ``required`` column."""
    data = read_regular_file(path, LANDMARK_MAX_BYTES, what)  # no FIFO, device, huge file
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"not a UTF-8 text {what} file (binary?)", path, data.count(b"\n", 0, exc.start) + 1) from None
    rows = csv.reader(io.StringIO(text))
    try:
        names = [c.strip().lower() for c in next(rows)]
    except (StopIteration, csv.Error):
        raise InputError(f"empty {what} file", path, 1) from None
    col = {c: i for i, c in enumerate(names)}
    missing = [c for c in required if c not in col]
    if missing:
        raise InputError(f"{header} lacks the column(s) {', '.join(missing[:4])}{' …' if len(missing) > 4 else ''}"
                         f"{hint}", path, 1)
    out: dict = {}
    first: dict[str | None, int] = {}
    n = 0
    for line, cells, error in _lines(rows, len(names)):
        n += 1
        name = cells[col[key]].strip() if cells is not None and col[key] < len(cells) else None
        try:
            if cells is None or error is not None:
                raise ValueError(error)
            if name in first:
                raise ValueError(f"the {key} was already given on line {first[name]}")
            out[name] = parse(cells, col, line)
            first[name] = line
        except ValueError as exc:
            skip_row(skipped, warn, path, line, name, str(exc))
    return out, n


def _lines(rows, width: int) -> Iterator[tuple[int, list[str] | None, str | None]]:
    while True:
        try:
            cells = next(rows)
        except StopIteration:
            return
        except csv.Error as exc:
            yield rows.line_num, None, f"malformed CSV: {exc}"
            continue
        if cells and any(c.strip() for c in cells):
            yield rows.line_num, cells, None if len(cells) == width else f"{len(cells)} columns, the header has {width}"


def number(cells: Sequence[str], col: dict[str, int], name: str) -> float:
    """The finite number in column ``name``; ValueError naming the column and the cell."""
    tok = cells[col[name]].strip()
    try:
        x = float(tok)
    except ValueError:
        raise ValueError(f"{name} {tok!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} {tok!r} is not finite")
    return x


def point_outside(points: np.ndarray, size: tuple[int, int], margin: float = 0.0,
                  one_based: bool = False) -> str | None:
    """Why a row's (N, 2) ``points`` (0-based pixel centres, NaN: missing) give no face: the first
    point outside the ``w x h`` image (widened on every side by ``margin`` times its width and
    height), shown as the file gives it (``one_based``: the file's coordinates are 1-based), None
    when every point lies inside.

    >>> point_outside(np.array([[10.0, 20.0], [4999.0, 5.0]]), (450, 450), one_based=True)
    'point 1 (5000, 6) lies outside the 450 x 450 image'
    """
    w, h = size
    extent = np.array([w, h], dtype=float)
    pts = np.asarray(points, dtype=float)
    bad = np.flatnonzero(np.any((pts < -0.5 - margin * extent) | (pts > (1.0 + margin) * extent - 0.5), axis=1))
    if bad.size:
        k = int(bad[0])
        x, y = pts[k] + float(one_based)
        return f"point {k} ({x:g}, {y:g}) lies outside the {w} x {h} image"
    return None
