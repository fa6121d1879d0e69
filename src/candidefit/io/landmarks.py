"""Landmark files: :func:`read_landmarks` (``.pts``, ``.csv``, ``.json``) and :func:`write_pts`;
every malformed file raises :class:`~candidefit.errors.InputError` naming the file and the
line (the formats are in docs/landmarks.md)."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from candidefit.errors import InputError, whole_number
from candidefit.util.atomic import write_file
from candidefit.util.files import check_regular_file
from candidefit.util.jsonable import parse_json
from candidefit.util.text import _csv_rows, _int_cell, _is_number, _lines, _number, _read_text, _show

__all__ = ["read_landmarks", "write_pts", "format_pts", "inter_ocular_distance"]

def _read_pts(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    """The points of a ``.pts`` file, and per point the line a count mismatch names (``n_points:``)."""
    lines = _lines(text)
    last = max(ln for ln, s in lines if s)  # the file is not blank (checked by _read_text)
    i, declared, decl_line = _pts_header(lines, path, last)
    rows, close, i = _pts_points(lines, i + 1, declared, decl_line, path)
    if close is None:
        raise InputError("missing '}' closing the point list", path, last)
    if len(rows) != declared:
        raise InputError(f"n_points: {declared} (line {decl_line}) but {len(rows)} points listed", path, close)
    for ln, s in lines[i:]:
        if s and not s.startswith("#"):
            raise InputError(f"data after the closing '}}': {_show(s)}", path, ln)
    return np.array(rows, dtype=np.float64).reshape(-1, 2), [decl_line] * len(rows)


def _pts_header(lines: list, path: Path, last: int) -> tuple[int, int, int]:
    """The ``.pts`` header (``version:``, ``n_points:`` in any order, comments allowed): the index
    of the ``{`` line, the points declared and the line declaring them."""
    i, declared, decl_line = 0, None, 0
    while i < len(lines):
        ln, s = lines[i]
        if not s or s.startswith("#") or s.startswith("//"):
            i += 1
            continue
        if s == "{":
            break
        key, sep, val = s.partition(":")
        key = key.strip().lower()
        if not sep and all(_is_number(t) for t in s.split()):
            raise InputError(f"missing '{{' before the first point {_show(s)}", path, ln)
        if not sep or key not in ("version", "n_points"):
            raise InputError(f"expected 'version:', 'n_points:' or '{{' in the .pts header, found {_show(s)}", path, ln)
        if key == "n_points":
            try:
                declared = int(val.strip())
            except ValueError:
                raise InputError(f"n_points {_show(val.strip())} is not an integer", path, ln) from None
            if declared <= 0:
                raise InputError(f"n_points must be positive, found {declared}", path, ln)
            decl_line = ln
        i += 1
    if i == len(lines):
        raise InputError("missing '{' opening the point list", path, last)
    if declared is None:
        raise InputError("missing 'n_points:' line before '{'", path, lines[i][0])
    return i, declared, decl_line


def _pts_points(lines: list, i: int, declared: int, decl_line: int,
                path: Path) -> tuple[list[tuple[float, float]], int | None, int]:
    """The ``x y`` lines from ``lines[i]`` on: the points, the line of ``}`` (None: missing) and
    the index after it."""
    rows: list[tuple[float, float]] = []
    while i < len(lines):
        ln, s = lines[i]
        i += 1
        if not s:
            continue
        if s == "}":
            return rows, ln, i
        parts = s.split()
        if len(parts) != 2:
            if "{" in s:
                raise InputError("unexpected '{' inside the point list", path, ln)
            raise InputError(f"expected 'x y' (2 numbers), found {len(parts)} fields: {_show(s)}", path, ln)
        if len(rows) == declared:
            raise InputError(f"more points than n_points: {declared} (line {decl_line}), or missing '}}'", path, ln)
        rows.append(_point(parts[0], parts[1], path, ln))
    return rows, None, i


def _point(x: str, y: str, path: Path, line: int) -> tuple[float, float]:
    """The point ``x y`` of a line; ``nan nan`` is a missing point (NaN: left out of the fit)."""
    if x.lower() == y.lower() == "nan":
        return math.nan, math.nan
    return _number(x, path, line), _number(y, path, line)


def _read_csv(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    rows = list(_csv_rows(text, path))
    if not rows:
        raise InputError("empty landmark file (only comments)", path, 1)
    xcol, ycol, icol, ncols = 0, 1, None, None
    first_ln, first = rows[0]
    first = [c.strip() for c in first]
    if not any(_is_number(c) for c in first):  # a header line (a row with a number in it is data)
        pairs = _wide_columns(first, path, first_ln)
        if pairs is not None:
            return _read_wide(rows[1:], pairs, first, path, first_ln)
        sep = _other_separator(first)
        if sep:
            raise InputError(f"landmark CSV rows must be comma-separated, found numbers separated by {sep!r}: "
                             f"{_show(first[0])}", path, first_ln)
        xcol, ycol, icol = _header_columns([c.lower() for c in first], path, first_ln)
        ncols = len(first)
        rows = rows[1:]
        if not rows:
            raise InputError("landmark CSV has a header but no points", path, first_ln)
    pts, lns, idx = [], [], []
    for ln, cells in rows:
        cells = [c.strip() for c in cells]
        if ncols is None:
            if len(cells) not in (2, 3):
                raise InputError(f"expected 'x,y' or 'index,x,y', found {len(cells)} columns", path, ln)
            ncols = len(cells)
            icol, xcol, ycol = (0, 1, 2) if ncols == 3 else (None, 0, 1)
        if len(cells) != ncols:
            raise InputError(f"expected {ncols} columns like the first line, found {len(cells)}", path, ln)
        pts.append(_point(cells[xcol], cells[ycol], path, ln))
        lns.append(ln)
        if icol is not None:
            idx.append(_int_cell(cells[icol], "point index", path, ln))
    return _in_index_order(pts, lns, idx, path)


def _wide_columns(names: list[str], path: Path, line: int) -> list[tuple[int, int]] | None:
    """The (x, y) columns of each point in OpenFace's wide layout, a header with ``x_0 … x_{n−1}``
    and ``y_0 … y_{n−1}`` (lower case: its ``X_0`` is a 3D point), or None without such columns."""
    where = {c: k for k, c in enumerate(names)}
    xs, ys = ({int(c[2:]) for c in names if re.fullmatch(rf"{a}_\d+", c)} for a in "xy")
    if not xs and not ys:
        return None
    if xs != ys or xs != set(range(len(xs))):
        odd = sorted(xs ^ ys) or sorted(xs - set(range(len(xs))))
        raise InputError(f"landmark CSV header: the x_K and y_K columns (OpenFace's layout) must pair up from "
                         f"x_0, y_0 without a gap, but point {odd[0]} breaks it", path, line)
    return [(where[f"x_{k}"], where[f"y_{k}"]) for k in range(len(xs))]


def _read_wide(rows: list, pairs: list[tuple[int, int]], header: list[str], path: Path,
               line: int) -> tuple[np.ndarray, list[int]]:
    """The points of the one data row of a wide (OpenFace) landmark CSV (``pairs``: each point's
    x and y column); InputError for no row or several, or a row OpenFace marks ``success`` 0."""
    if not rows:
        raise InputError("landmark CSV has a header but no points", path, line)
    if len(rows) > 1:
        raise InputError(f"{len(rows)} rows of x_0 … y_{len(pairs) - 1}: a landmark file holds one face "
                         "(keep one row)", path, rows[1][0])
    ln, cells = rows[0]
    cells = [c.strip() for c in cells]
    if len(cells) != len(header):
        raise InputError(f"expected {len(header)} columns like the header, found {len(cells)}", path, ln)
    if "success" in header and cells[header.index("success")] == "0":
        raise InputError("success is 0: OpenFace found no face in this row (its points are zeros)", path, ln)
    pts = [_point(cells[x], cells[y], path, ln) for x, y in pairs]
    return np.array(pts, dtype=np.float64).reshape(-1, 2), [ln] * len(pts)


def _other_separator(cells: list[str]) -> str | None:
    """The separator other than a comma (``;``, ``|``, a tab or space) that splits a one-cell CSV
    row into numbers, or None."""
    for sep in ((";", "|", "\t", " ") if len(cells) == 1 else ()):
        parts = [p for p in cells[0].split(sep) if p.strip()]
        if len(parts) > 1 and all(_is_number(p) for p in parts):
            return sep
    return None


#: The names a landmark CSV header may give its point index column.
_INDEX_NAMES = ("index", "point", "i", "id")


def _header_columns(names: list[str], path: Path, line: int) -> tuple[int, int, int | None]:
    """The x, y and index (None: none) columns of a landmark CSV header: ``x,y``, ``index,x,y``
    (the index also named point, i or id; an ignored ``z``), or 2 or 3 columns of other names
    taken by position; InputError for a column it cannot place (an unknown index would reorder
    the points)."""
    if "x" not in names or "y" not in names:
        if len(names) not in (2, 3):
            raise InputError(f"landmark CSV header must be 'x,y' or 'index,x,y', found {_show(','.join(names))}",
                             path, line)
        return (1, 2, 0) if len(names) == 3 else (0, 1, None)
    xcol, ycol = names.index("x"), names.index("y")
    rest = [k for k, n in enumerate(names) if k not in (xcol, ycol) and n not in ("z", "")]
    known = [k for k in rest if names[k] in _INDEX_NAMES]
    if rest == [0] or (len(rest) == 1 and known):
        return xcol, ycol, rest[0]
    if rest:
        raise InputError(f"landmark CSV header: column {_show(names[rest[-1]])} is not x, y, z or the point index "
                         f"({', '.join(_INDEX_NAMES)}; or an index column first)", path, line)
    return xcol, ycol, None


def _in_index_order(pts: list, lns: list[int], idx: list[int], path: Path) -> tuple[np.ndarray, list[int]]:
    """The points (n, 2) and their lines ``lns`` in the order of their indices ``idx`` (none: as read);
    InputError for an index listed twice, or missing (named, on the line of the first index out of range)."""
    if not idx:
        return np.array(pts, dtype=np.float64).reshape(-1, 2), lns
    where: dict[int, int] = {}
    for k, (j, ln) in enumerate(zip(idx, lns, strict=True)):
        if j in where:
            raise InputError(f"point index {j} listed twice (first on line {lns[where[j]]})", path, ln)
        where[j] = k
    n = len(idx)
    missing = [j for j in range(n) if j not in where]
    if missing:  # as many indices as points, none twice: one is out of range for each one missing
        k = next(k for k, j in enumerate(idx) if not 0 <= j < n)
        shown = ", ".join(map(str, missing[:5])) + (", ..." if len(missing) > 5 else "")
        one_based = " (1-based indices? number them from 0)" if sorted(idx) == list(range(1, n + 1)) else ""
        raise InputError(f"point {'index' if len(missing) == 1 else 'indices'} {shown} missing: {n} points have "
                         f"the indices 0..{n - 1} (0-based), but this line has {idx[k]}{one_based}", path, lns[k])
    order = [where[j] for j in range(n)]
    return np.array(pts, dtype=np.float64)[order], [lns[k] for k in order]


def _skip_ws(text: str, i: int) -> int:
    while i < len(text) and text[i] in " \t\r\n":
        i += 1
    return i


def _json_children(text: str, start: int, dec: json.JSONDecoder):
    """Start offsets of the members (array) or {key: value offset} (object) at ``text[start]``."""
    i = _skip_ws(text, start + 1)
    opener = text[start]
    members: list[int] = []
    keyed: dict[str, int] = {}
    closer = "]" if opener == "[" else "}"
    while i < len(text) and text[i] != closer:
        if opener == "{":
            key, i = dec.raw_decode(text, i)
            i = _skip_ws(text, _skip_ws(text, i) + 1)  # past ':'
            keyed[key] = i
        else:
            members.append(i)
        _, i = dec.raw_decode(text, i)
        i = _skip_ws(text, i)
        if i < len(text) and text[i] == ",":
            i = _skip_ws(text, i + 1)
    return keyed if opener == "{" else members


def _read_json(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    dec = json.JSONDecoder()
    obj = parse_json(text, path, "a landmark file (a list of [x, y] pairs)")
    line_of = lambda off: text.count("\n", 0, off) + text.count("\r", 0, off) - text.count("\r\n", 0, off) + 1  # noqa: E731
    start = _skip_ws(text, 0)
    if isinstance(obj, dict):
        key = next((k for k in ("all_landmarks", "landmarks", "points") if k in obj), None)  # a face's: all
        if key is None:
            raise InputError("JSON object has no 'landmarks' or 'points' list"
                             + (" (a candidefit fit: give one face's 'all_landmarks')" if "faces" in obj else ""),
                             path, line_of(start))
        start = _json_children(text, start, dec)[key]
        obj = obj[key]
    if not isinstance(obj, list):
        raise InputError("landmarks must be a JSON list of [x, y] pairs", path, line_of(start))
    if not obj:
        raise InputError("empty landmark list", path, line_of(start))
    offsets = _json_children(text, start, dec)
    pts, lns, idx = [], [], []
    for k, (item, off) in enumerate(zip(obj, offsets, strict=True)):
        ln = line_of(off)
        is_object = isinstance(item, dict) and "x" in item and "y" in item
        idx.append(_object_index(item, k, path, ln) if is_object else None)
        if is_object:
            item = [item["x"], item["y"]]
        pts.append(_json_point(item, k, path, ln))
        lns.append(ln)
    given = [j for j in idx if j is not None]
    if given and len(given) != len(pts):
        k = idx.index(None)
        raise InputError(f"landmark {k} has no point index, other landmarks have one", path, lns[k])
    return _in_index_order(pts, lns, given, path)


def _json_point(item, k: int, path: Path, ln: int) -> list[float]:
    """Landmark ``k`` of a JSON list, ``[x, y]`` (``[x, y, z]``: z ignored, as in a CSV);
    ``[null, null]`` or ``[NaN, NaN]`` is a missing point (NaN)."""
    if isinstance(item, list) and len(item) == 3:
        item = item[:2]
    if not isinstance(item, list) or len(item) != 2:
        raise InputError(f"landmark {k} must be [x, y] (or [x, y, z]), found {json.dumps(item)[:40]}", path, ln)
    if all(c is None or (isinstance(c, float) and math.isnan(c)) for c in item):
        return [math.nan, math.nan]
    row = []
    for c in item:
        if isinstance(c, bool) or not isinstance(c, (int, float)):
            raise InputError(f"landmark {k}: coordinate {json.dumps(c)[:20]} is not a number", path, ln)
        try:
            x = float(c)
        except OverflowError:  # an integer beyond the float range
            x = math.inf
        if not math.isfinite(x):
            raise InputError(f"landmark {k}: coordinate {str(c)[:20]} is not finite", path, ln)
        row.append(x)
    return row


def _object_index(item: dict, k: int, path: Path, line: int) -> int | None:
    """The point index of a JSON landmark object (``index``, ``point``, ``i`` or ``id``; None:
    none); InputError for another key than x, y, z and the index (it could reorder the points)."""
    extra = [key for key in item if key not in ("x", "y", "z")]
    if not extra:
        return None
    if len(extra) > 1 or extra[0] not in _INDEX_NAMES:
        bad = next((key for key in extra if key not in _INDEX_NAMES), extra[-1])
        raise InputError(f"landmark {k}: key {bad!r} is not x, y, z or the point index ({', '.join(_INDEX_NAMES)})",
                         path, line)
    j = item[extra[0]]
    if isinstance(j, bool) or not isinstance(j, int):
        raise InputError(f"landmark {k}: point index {json.dumps(j)[:20]} is not a whole number", path, line)
    return j


def read_landmarks(path, n_points: int | None = None) -> np.ndarray:
    r"""Read 2D landmarks (n, 2) in file (or index) order from a ``.pts`` (iBUG), ``.csv``
    (``x,y`` or ``index,x,y``; or one row of OpenFace's ``x_0 … x_67, y_0 … y_67``) or ``.json``
    file (a list of ``[x, y]``, or an object with an ``all_landmarks`` (a candidefit face's),
    ``landmarks`` or ``points`` list); formats in docs/landmarks.md and docs/formats.md.

    ``n_points``: if given, the file must hold exactly this many points. Raises InputError
    naming the file and line for anything malformed.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "two.csv"
    >>> _ = p.write_text("x,y\n1,2\n3,4\n")
    >>> read_landmarks(p).tolist()
    [[1.0, 2.0], [3.0, 4.0]]
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"path must be a file path, got {path!r}", param="path")
    if n_points is not None:
        whole_number(n_points, "n_points")
    path = check_regular_file(Path(path), None, "landmark")  # a folder or a missing file before its suffix
    ext = path.suffix.lower()
    readers = {".pts": _read_pts, ".csv": _read_csv, ".json": _read_json}
    if ext not in readers:
        raise InputError(f"unknown landmark file type {ext or '(no extension)'!r}: use .pts, .csv or .json", path)
    pts, lns = readers[ext](_read_text(path, "landmark"), path)
    if n_points is not None and pts.shape[0] != n_points:
        raise InputError(f"expected {n_points} landmarks, the file has {pts.shape[0]}", path,
                         lns[n_points] if pts.shape[0] > n_points else max(lns))
    return pts


def format_pts(landmarks) -> str:
    """The text of a ``.pts`` file for ``landmarks`` (n, 2); full float precision.

    >>> print(format_pts([[1.5, 2.0], [3.0, 4.25]]), end="")
    version: 1
    n_points: 2
    {
    1.5 2.0
    3.0 4.25
    }
    """
    lm = _check_points(landmarks)
    body = "\n".join(f"{repr(float(x))} {repr(float(y))}" for x, y in lm)
    return f"version: 1\nn_points: {lm.shape[0]}\n{{\n{body}\n}}\n"


def write_pts(path, landmarks) -> Path:
    """Write ``landmarks`` (n, 2) as an iBUG ``.pts`` file atomically (:func:`read_landmarks`
    gives them back exactly; a missing point, NaN, as ``nan nan``); returns ``path``."""
    return write_file(path, format_pts(landmarks))


def _check_points(landmarks) -> np.ndarray:
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 2 or lm.shape[0] == 0:
        raise InputError(f"landmarks must have shape (n, 2), got {lm.shape}")
    if not np.all(np.isfinite(lm) | np.isnan(lm).all(axis=1, keepdims=True)):
        raise InputError("landmarks contain infinity, or a point with one NaN coordinate (NaN NaN: missing)")
    return lm


def inter_ocular_distance(landmarks68) -> np.ndarray | float:
    """Distance between the outer eye corners (iBUG points 36 and 45), the 300-W error's
    normaliser; ``landmarks68`` (68, D) or (B, 68, D) gives a float or (B,).

    >>> lm = np.zeros((68, 2)); lm[45] = (3.0, 4.0)
    >>> inter_ocular_distance(lm)
    5.0
    """
    lm = np.asarray(landmarks68, dtype=np.float64)
    if lm.ndim < 2 or lm.shape[-2] != 68:
        raise InputError(f"inter-ocular distance needs 68 iBUG landmarks, got an array of shape {lm.shape}")
    d = np.linalg.norm(lm[..., 45, :] - lm[..., 36, :], axis=-1)
    return float(d) if d.ndim == 0 else d
