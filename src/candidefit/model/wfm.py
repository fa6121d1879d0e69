"""The CANDIDE-3 model: reading and writing ``.wfm`` files, and deformation.

The model is ``v̂ = v̄ + S·s + A·a`` (Eq. 1 of Grasshof et al.), with ``v̄`` the neutral vertices
(N x 3), ``S`` the shape units (3N x 14) and ``A`` the animation units (3N x 65). Rows of ``S``
and ``A`` are interleaved by vertex: row ``3*i + d`` is coordinate ``d`` (x, y, z) of vertex ``i``.

The ``.wfm`` reader is strict about structure and lenient about form: it accepts CRLF or LF line
ends, UTF-8 or Latin-1 text, and extra comment or blank lines between items. A vertex listed more
than once inside one unit has its displacements added up, as a program applying the entries one
after another would do. Anything else that is wrong raises :class:`~candidefit.errors.InputError`
naming the file and the line. The file must end with ``# END OF FILE`` so that a file cut
short after a complete unit is still recognised as truncated."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.model.candide import CandideModel
from candidefit.util.atomic import write_file
from candidefit.util.files import MODEL_MAX_BYTES, read_regular_file
from candidefit.util.text import _show

__all__ = ["read_wfm", "parse_wfm", "write_wfm", "format_wfm"]

_SECTIONS = {"VERTEX LIST": "vertices", "FACE LIST": "faces", "ANIMATION UNITS LIST": "animation_units",
             "SHAPE UNITS LIST": "shape_units", "ANIMATION PARAMETERS": "animation_parameters",
             "SHAPE PARAMETERS": "shape_parameters", "TEXTURE": "texture", "GLOBAL MOTION": "global_motion",
             "END OF FILE": "end"}
_REQUIRED = ("vertices", "faces", "animation_units", "shape_units", "end")
# MPEG-4 facial animation parameter units (FAPU), optionally with the trailing 0 of the standard
_FAP_UNIT_RE = re.compile(r"^(?:IRISD|ES|ENS|MNS|MW|AU)0?$")
# plain ASCII decimal numbers only: no '1_000', no non-ASCII digits, no hex
_FLOAT_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_INT_RE = re.compile(r"[+-]?\d+", re.ASCII)
_NONFINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}

_CONTROL_RE = re.compile(r"[\x00-\x08\x0e-\x1f\x7f]")


def _decode(data: bytes | str, path) -> str:
    """Text of a model file: UTF-8, else Latin-1; refuses empty and binary (NUL/control) data."""
    if isinstance(data, bytes):
        if b"\x00" in data:
            raise InputError("binary file (NUL bytes), not a CANDIDE .wfm text file", path)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            text = data.decode("latin-1")
    else:
        text = data
    if text.startswith("\ufeff"):
        text = text[1:]
    if not text.strip():
        raise InputError("empty model file", path)
    bad = _CONTROL_RE.search(text)
    if bad:
        line = text.count("\n", 0, bad.start()) + 1
        raise InputError("binary file (control characters), not a CANDIDE .wfm text file", path, line)
    return text


class _Lines:
    """Cursor over (line number, text) of a file, distinguishing comments and data."""

    def __init__(self, text: str, path):
        self.lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        if len(self.lines) > 1 and self.lines[-1] == "":
            self.lines.pop()  # the final line end does not start another line
        self.i = 0
        self.path = path

    def error(self, msg, lineno=None):
        return InputError(msg, self.path, lineno if lineno is not None else min(self.i + 1, len(self.lines)))

    def next_data(self, what: str):
        """Next non-blank, non-comment line; collects the comment lines skipped on the way."""
        comments = []
        while self.i < len(self.lines):
            raw = self.lines[self.i].strip()
            self.i += 1
            if not raw:
                continue
            if raw.startswith("#"):
                header = _section_name(raw)
                if header is not None:
                    raise self.error(f"truncated section: expected {what}, found section header {_show(raw)}", self.i)
                comments.append((self.i, raw[1:].strip()))
                continue
            return self.i, raw, comments
        raise self.error(f"unexpected end of file: expected {what}", len(self.lines))


def _section_name(raw: str) -> str | None:
    body = raw.lstrip("#").strip().rstrip(":").strip().upper()
    body = re.sub(r"\s+", " ", body)
    return _SECTIONS.get(body)


def _floats(lines: _Lines, lineno: int, raw: str, n: int, what: str) -> list[float]:
    parts = raw.split()
    if len(parts) != n:
        raise lines.error(f"expected {n} numbers for {what}, found {len(parts)}: {_show(raw)}", lineno)
    out = []
    for p in parts:
        if p.lower() in _NONFINITE:
            raise lines.error(f"non-finite number in {what}: {_show(p)}", lineno)
        if not _FLOAT_RE.fullmatch(p):
            raise lines.error(f"not a number in {what}: {_show(p)}", lineno)
        v = float(p)
        if not math.isfinite(v):
            raise lines.error(f"number out of range in {what}: {_show(p)}", lineno)
        out.append(v)
    return out


def _int(lines: _Lines, lineno: int, tok: str, what: str) -> int:
    if not _INT_RE.fullmatch(tok):
        raise lines.error(f"expected an integer for {what}, found {_show(tok)}", lineno)
    try:
        return int(tok)
    except ValueError:  # more digits than Python converts
        raise lines.error(f"integer too large for {what}: {_show(tok)}", lineno) from None


def _count(lines: _Lines, what: str, line: tuple[int, str] | None = None) -> int:
    """The count of ``what`` on the next data line (or on ``line``: its number and text)."""
    lineno, raw = line or lines.next_data(f"the number of {what}")[:2]
    parts = raw.split()
    if len(parts) != 1:
        raise lines.error(f"expected the number of {what}, found {_show(raw)}", lineno)
    n = _int(lines, lineno, parts[0], f"the number of {what}")
    if n < 0:
        raise lines.error(f"negative number of {what}: {n}", lineno)
    return n


def _unit_name(comments: list[tuple[int, str]]) -> tuple[str, str | None]:
    """Name and FAP unit of a unit from the comment lines before its vertex count.

    The name is the last non-empty comment before the count, or before a trailing FAP-unit
    line (``# MNS``); earlier comments (separators, notes between units) are ignored."""
    texts = [c for _, c in comments if c]
    fap = None
    if len(texts) >= 2 and _FAP_UNIT_RE.match(texts[-1]):
        fap = texts.pop()
    name = texts[-1] if texts else ""
    return re.sub(r"\s+", " ", name).strip(), fap


def _read_units(lines: _Lines, n_vertices: int, what: str):
    n_units = _count(lines, what)
    names, fap_units, columns = [], [], []
    for u in range(n_units):
        lineno, raw, comments = lines.next_data(f"{what} {u + 1} of {n_units}")
        if not any(c for _, c in comments):
            raise lines.error(f"{what} {u + 1} of {n_units} has no name comment line "
                              f"(the previous unit's vertex count too small?): {_show(raw)}", lineno)
        name, fap = _unit_name(comments)
        k = _count(lines, f"vertices of unit {_show(name)}", (lineno, raw))
        col = np.zeros(3 * n_vertices)
        for e in range(k):
            ln, r, _c = lines.next_data(f"vertex displacement {e + 1} of {k} of unit {_show(name)}")
            parts = r.split()
            if len(parts) != 4:
                raise lines.error(f"expected 'vertex dx dy dz' (entry {e + 1} of {k} of unit {_show(name)}; "
                                  f"its vertex count too large?), found {_show(r)}", ln)
            v = _int(lines, ln, parts[0], f"the vertex index in unit {_show(name)}")
            if not 0 <= v < n_vertices:
                raise lines.error(f"vertex index {v} out of range 0..{n_vertices - 1} in unit {_show(name)}", ln)
            d = _floats(lines, ln, " ".join(parts[1:]), 3, f"unit {_show(name)}")
            with np.errstate(over="ignore"):
                col[3 * v: 3 * v + 3] += d
            if not np.all(np.isfinite(col[3 * v: 3 * v + 3])):
                raise lines.error(f"displacements of vertex {v} in unit {_show(name)} add up to infinity", ln)
        names.append(name)
        fap_units.append(fap)
        columns.append(col)
    M = np.stack(columns, axis=1) if columns else np.zeros((3 * n_vertices, 0))
    return M, tuple(names), tuple(fap_units)


def _read_parameters(lines: _Lines, n_units: int, what: str) -> np.ndarray:
    values = np.zeros(n_units)
    for _j, ln, r in _items(lines, what, f"{what} entry"):
        parts = r.split()
        if len(parts) != 2:
            raise lines.error(f"expected 'unit value' in {what}, found {_show(r)}", ln)
        u = _int(lines, ln, parts[0], f"the unit index in {what}")
        if not 0 <= u < n_units:
            raise lines.error(f"unit index {u} out of range 0..{n_units - 1} in {what}", ln)
        values[u] = _floats(lines, ln, parts[1], 1, what)[0]
    return values


def _items(lines: _Lines, what: str, item: str):
    """``(index, line number, text)`` of each item of a counted list (``what``: the count's name)."""
    n = _count(lines, what)
    for j in range(n):
        ln, r, _c = lines.next_data(f"{item} {j + 1} of {n}")
        yield j, ln, r


def _read_vertices(lines: _Lines) -> np.ndarray:
    """The vertex list ``v̄`` (N x 3) after its ``# VERTEX LIST:`` header."""
    rows = [_floats(lines, ln, r, 3, f"vertex {j}") for j, ln, r in _items(lines, "vertices", "vertex")]
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def _read_triangles(lines: _Lines, n_v: int) -> np.ndarray:
    """The face list (T x 3 vertex indices, each below ``n_v``) after its header."""
    rows = []
    for j, ln, r in _items(lines, "triangles", "triangle"):
        parts = r.split()
        if len(parts) != 3:
            raise lines.error(f"expected 3 vertex indices for triangle {j}, found {_show(r)}", ln)
        idx = [_int(lines, ln, p, f"a vertex index of triangle {j}") for p in parts]
        for v in idx:
            if not 0 <= v < n_v:
                raise lines.error(f"triangle {j} names vertex {v}, which does not exist (0..{n_v - 1})", ln)
        rows.append(idx)
    return np.array(rows, dtype=np.int64).reshape(-1, 3)


def _read_global_motion(lines: _Lines) -> np.ndarray:
    """The global motion block: rotation, scale and translation rows (3 x 3)."""
    rows = []
    for name in ("rotation", "scale", "translation"):
        ln, r, _c = lines.next_data(f"the global motion {name}")
        rows.append(_floats(lines, ln, r, 3, f"global motion {name}"))
    return np.array(rows)


def _read_section(lines: _Lines, sec: str, raw: str, found: dict[str, Any]) -> None:
    """Read section ``sec`` (header line ``raw``) into ``found``."""
    if sec in found:
        raise lines.error(f"section {_show(raw)} appears twice", lines.i)
    if sec not in ("end", "vertices") and "vertices" not in found:
        raise lines.error(f"section {_show(raw)} before the vertex list", lines.i)
    if sec == "vertices":
        found[sec] = _read_vertices(lines)
    elif sec == "faces":
        found[sec] = _read_triangles(lines, found["vertices"].shape[0])
    elif sec in ("animation_units", "shape_units"):
        kind = sec[:-6]  # "animation", "shape"
        found[sec], found[f"{kind}_unit_names"], found[f"{kind}_unit_fap_units"] = _read_units(
            lines, found["vertices"].shape[0], sec.replace("_", " "))
    elif sec in ("animation_parameters", "shape_parameters"):
        units = sec.replace("parameters", "units")
        if units not in found:
            raise lines.error(f"section {_show(raw)} before the {units.replace('_', ' ')} list", lines.i)
        found[sec] = _read_parameters(lines, found[units].shape[1], sec.replace("_", " "))
    elif sec == "texture":  # its raw lines, kept for writing the file back
        found[sec] = tuple(r for _j, _ln, r in _items(lines, "texture items", "texture item"))
    elif sec == "global_motion":
        found[sec] = _read_global_motion(lines)
    else:
        found[sec] = True


def _check_complete(lines: _Lines, found: dict[str, Any]) -> None:
    """Refuse a file without a required section, or with data after ``# END OF FILE``."""
    missing = [s for s in _REQUIRED if s not in found]
    if missing:
        names = {v: k for k, v in _SECTIONS.items()}
        raise lines.error("truncated or incomplete file: missing section(s) "
                          + ", ".join(f"'# {names[m]}" + ("'" if m == "end" else ":'") for m in missing)
                          + ("" if missing != ["end"] else " (the file ends early)"), len(lines.lines))
    while lines.i < len(lines.lines):
        raw = lines.lines[lines.i].strip()
        lines.i += 1
        if raw and not raw.startswith("#"):
            raise lines.error(f"data after '# END OF FILE': {_show(raw)}", lines.i)


def parse_wfm(text: str | bytes, path: str | Path | None = None) -> CandideModel:
    """Parse the text of a CANDIDE ``.wfm`` file (bytes: UTF-8, else Latin-1; ``path`` is named
    by the errors and stored in the model).

    Raises InputError: the file is empty, binary, truncated, or has a malformed or inconsistent item."""
    where = "<string>" if path is None else path
    lines = _Lines(_decode(text, where), where)
    found: dict[str, Any] = {}
    while lines.i < len(lines.lines) and "end" not in found:
        raw = lines.lines[lines.i].strip()
        lines.i += 1
        if raw and not raw.startswith("#"):
            raise lines.error("unexpected data line outside any section (an item count too small?): "
                              f"{_show(raw)}", lines.i)
        sec = _section_name(raw) if raw else None
        if sec is not None:
            _read_section(lines, sec, raw, found)
    _check_complete(lines, found)
    optional = {k: found[k] for k in ("animation_parameters", "shape_parameters", "texture", "global_motion")
                if k in found}
    return CandideModel(
        vertices=found["vertices"], triangles=found["faces"], shape_units=found["shape_units"],
        animation_units=found["animation_units"], shape_unit_names=found["shape_unit_names"],
        animation_unit_names=found["animation_unit_names"], animation_unit_fap_units=found["animation_unit_fap_units"],
        shape_unit_fap_units=found["shape_unit_fap_units"], path=None if path is None else Path(path), **optional)


def read_wfm(path: str | Path) -> CandideModel:
    """Read a CANDIDE ``.wfm`` model file (a regular file of at most
    :data:`~candidefit.util.files.MODEL_MAX_BYTES`, read without blocking).

    Raises InputError: the file cannot be read or is malformed (the message names the file and line)."""
    path = Path(path)
    return parse_wfm(read_regular_file(path, MODEL_MAX_BYTES, "model"), path)

def _fmt(x: float) -> str:
    return repr(float(x)) if abs(x) >= 1e-6 or x == 0.0 else f"{x:.17g}"


def _format_units(M: np.ndarray, names, faps, header: str) -> list[str]:
    out = [f"# {header}:", str(M.shape[1]), ""]
    n = M.shape[0] // 3
    D = M.reshape(n, 3, -1)
    for k, name in enumerate(names):
        out.append(f"# {name}")
        if faps and faps[k]:
            out.append(f"# {faps[k]}")
        rows = np.flatnonzero(np.any(D[:, :, k] != 0, axis=1))
        out.append(str(rows.size))
        out += [f"{v} " + " ".join(_fmt(x) for x in D[v, :, k]) for v in rows]
        out.append("")
    return out


def format_wfm(model: CandideModel) -> str:
    """The text of a ``.wfm`` file for ``model`` (LF line ends, full float precision).

    Raises ValueError: a unit name or texture item could not be read back as written (empty name, line break)."""
    for text in (*model.shape_unit_names, *model.animation_unit_names, *model.texture):
        if "\n" in text or "\r" in text:
            raise ValueError(f"unit name or texture item with a line break: {text!r}")
    for name in (*model.shape_unit_names, *model.animation_unit_names):
        if not name.strip():
            raise ValueError("a unit with an empty name cannot be written (the reader needs a name line)")
    out = ["# CANDIDE-3 model written by candidefit", "", "# VERTEX LIST:", str(model.n_vertices)]
    out += [" ".join(_fmt(x) for x in v) for v in model.vertices]
    out += ["", "# FACE LIST:", str(model.n_triangles)]
    out += [" ".join(str(int(i)) for i in t) for t in model.triangles]
    out.append("")
    out += _format_units(model.animation_units, model.animation_unit_names,
                         model.animation_unit_fap_units, "ANIMATION UNITS LIST")
    out += _format_units(model.shape_units, model.shape_unit_names, model.shape_unit_fap_units, "SHAPE UNITS LIST")
    for header, vals in (("ANIMATION PARAMETERS", np.asarray(model.animation_parameters)),
                         ("SHAPE PARAMETERS", np.asarray(model.shape_parameters))):
        nz = np.flatnonzero(vals)
        out += [f"# {header}:", str(nz.size)] + [f"{i} {_fmt(vals[i])}" for i in nz] + [""]
    out += ["# TEXTURE:", str(len(model.texture))] + list(model.texture) + [""]
    out += ["# GLOBAL MOTION:"] + [" ".join(_fmt(x) for x in row) for row in model.global_motion]
    out += ["", "# END OF FILE", ""]
    return "\n".join(out)


def write_wfm(model: CandideModel, path: str | Path) -> Path:
    """Write ``model`` as a ``.wfm`` file, atomically (temporary file, then rename).

    Reading the file back gives a model equal to ``model`` (:meth:`CandideModel.equals`)."""
    return write_file(Path(path), format_wfm(model))  # a folder or a refused write: InputError naming path
