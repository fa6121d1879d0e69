"""The CANDIDE-3 model: reading and writing ``.wfm`` files, and deformation.

The model is ``v̂ = v̄ + S·s + A·a`` (Eq. 1 of Grasshof et al.), with ``v̄`` the neutral vertices
(N x 3), ``S`` the shape units (3N x 14) and ``A`` the animation units (3N x 65). Rows of ``S``
and ``A`` are interleaved by vertex: row ``3*i + d`` is coordinate ``d`` (x, y, z) of vertex ``i``.

The ``.wfm`` reader is strict about structure and lenient about form: it accepts CRLF or LF line
ends, UTF-8 or Latin-1 text, and extra comment or blank lines between items. A vertex listed more
than once inside one unit has its displacements added up, as a program applying the entries one
after another would do. Anything else that is wrong raises :class:`~candidefit.errors.InputError`
naming the file and the line. The file must end with ``# END OF FILE`` so that a file cut
short after a complete unit is still recognised as truncated.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = [
    "CandideModel",
    "read_wfm",
    "parse_wfm",
    "write_wfm",
    "format_wfm",
    "deform",
    "find_model",
    "load_model",
    "install_model",
    "user_model_path",
    "MODEL_ENV_VAR",
]

MODEL_ENV_VAR = "CANDIDEFIT_MODEL"
MODEL_FILENAME = "candide3.wfm"

_SECTIONS = {
    "VERTEX LIST": "vertices",
    "FACE LIST": "faces",
    "ANIMATION UNITS LIST": "animation_units",
    "SHAPE UNITS LIST": "shape_units",
    "ANIMATION PARAMETERS": "animation_parameters",
    "SHAPE PARAMETERS": "shape_parameters",
    "TEXTURE": "texture",
    "GLOBAL MOTION": "global_motion",
    "END OF FILE": "end",
}
_REQUIRED = ("vertices", "faces", "animation_units", "shape_units", "end")
# MPEG-4 facial animation parameter units (FAPU), optionally with the trailing 0 of the standard
_FAP_UNIT_RE = re.compile(r"^(?:IRISD|ES|ENS|MNS|MW|AU)0?$")
# plain ASCII decimal numbers only: no '1_000', no non-ASCII digits, no hex
_FLOAT_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_INT_RE = re.compile(r"[+-]?\d+", re.ASCII)
_NONFINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}


def _unit_id(name: str) -> str:
    """Short identifier of a unit: ``AUV0``, ``FAP3``; the whole name for shape units."""
    m = re.match(r"^(AUV)\s*(\d+)\b", name) or re.match(r"^(FAP)\s*(\d+)\b", name)
    return f"{m.group(1)}{m.group(2)}" if m else name


@dataclass(frozen=True, eq=False)
class CandideModel:
    """A CANDIDE-3 model.

    Attributes
    ----------
    vertices : ndarray, shape (N, 3)
        Neutral vertices ``v̄`` (model units, x to the face's left, y up, z toward the viewer).
    triangles : ndarray of int, shape (T, 3)
        Vertex indices of each triangle.
    shape_units : ndarray, shape (3N, K_s)
        Shape matrix ``S``, rows interleaved by vertex.
    animation_units : ndarray, shape (3N, K_a)
        Animation matrix ``A``, rows interleaved by vertex.
    shape_unit_names, animation_unit_names : tuple of str
        Unit names in file order (inner white space collapsed).
    animation_unit_fap_units : tuple of (str or None)
        The MPEG-4 FAP unit (e.g. ``MNS``) named in a unit's second comment line, if any.
    animation_parameters, shape_parameters : ndarray
        Default parameter values from the file's parameter sections (zeros where not listed).
    global_motion : ndarray, shape (3, 3)
        The file's global motion block (rotation, scale, translation rows).
    texture : tuple of str
        Raw lines of the texture section, kept for writing the file back.
    path : Path or None
        Where the model was read from.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    shape_units: np.ndarray
    animation_units: np.ndarray
    shape_unit_names: tuple[str, ...]
    animation_unit_names: tuple[str, ...]
    animation_unit_fap_units: tuple[str | None, ...]
    shape_unit_fap_units: tuple[str | None, ...] = ()
    animation_parameters: np.ndarray | None = None
    shape_parameters: np.ndarray | None = None
    global_motion: np.ndarray = field(default_factory=lambda: np.array([[0.0] * 3, [1.0] * 3, [0.0] * 3]))
    texture: tuple[str, ...] = ()
    path: Path | None = None

    def __post_init__(self):
        for name in ("vertices", "shape_units", "animation_units", "global_motion"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        tri = np.array(self.triangles, dtype=np.int64).reshape(-1, 3)
        tri.setflags(write=False)
        object.__setattr__(self, "triangles", tri)
        if not self.shape_unit_fap_units:
            object.__setattr__(self, "shape_unit_fap_units", (None,) * len(self.shape_unit_names))
        for name, k in (("animation_parameters", self.n_animation_units), ("shape_parameters", self.n_shape_units)):
            val = getattr(self, name)
            val = np.zeros(k) if val is None else np.array(val, dtype=np.float64)
            val.setflags(write=False)
            object.__setattr__(self, name, val)

    # --- sizes and names -------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_triangles(self) -> int:
        return self.triangles.shape[0]

    @property
    def n_shape_units(self) -> int:
        return self.shape_units.shape[1]

    @property
    def n_animation_units(self) -> int:
        return self.animation_units.shape[1]

    @property
    def v_bar(self) -> np.ndarray:
        """Neutral vertices ``v̄`` (N x 3); the paper's name for :attr:`vertices`."""
        return self.vertices

    @property
    def S(self) -> np.ndarray:  # noqa: N802 - the paper's name
        """Shape matrix ``S`` (3N x K_s)."""
        return self.shape_units

    @property
    def A(self) -> np.ndarray:  # noqa: N802 - the paper's name
        """Animation matrix ``A`` (3N x K_a)."""
        return self.animation_units

    @property
    def used_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices that at least one triangle uses (104 of 113)."""
        return np.unique(self.triangles)

    @property
    def animation_unit_ids(self) -> tuple[str, ...]:
        """Short ids of the animation units (``AUV0`` … ``AUV10``, ``FAP3`` … ``FAP64``)."""
        return tuple(_unit_id(n) for n in self.animation_unit_names)

    @property
    def shape_unit_ids(self) -> tuple[str, ...]:
        return tuple(_unit_id(n) for n in self.shape_unit_names)

    def animation_unit_index(self, name: str) -> int:
        """Index of an animation unit given its name or short id (``AUV11``, ``FAP 3``)."""
        return _lookup(name, self.animation_unit_names, self.animation_unit_ids, "animation unit", self.path)

    def shape_unit_index(self, name: str) -> int:
        """Index of a shape unit given its name (case and white space ignored)."""
        return _lookup(name, self.shape_unit_names, self.shape_unit_ids, "shape unit", self.path)

    # --- deformation -----------------------------------------------------------------------
    def deform(self, s=None, a=None) -> np.ndarray:
        """Deformed vertices ``v̂ = v̄ + S·s + A·a`` (Eq. 1); see :func:`deform`."""
        return deform(self, s, a)

    def summary(self) -> dict:
        """Plain-data summary (the ``candidefit info --json`` object)."""
        return {
            "model_path": None if self.path is None else str(self.path),
            "vertices": self.n_vertices,
            "used_vertices": int(self.used_vertices.size),
            "triangles": self.n_triangles,
            "shape_units": self.n_shape_units,
            "animation_units": self.n_animation_units,
            "shape_unit_names": list(self.shape_unit_names),
            "animation_unit_names": list(self.animation_unit_names),
            "animation_unit_ids": list(self.animation_unit_ids),
            "animation_unit_fap_units": list(self.animation_unit_fap_units),
        }

    def equals(self, other: "CandideModel", atol: float = 0.0) -> bool:
        """True if both models have the same geometry, units, names and parameters."""
        if not isinstance(other, CandideModel):
            return False
        arrays = ("vertices", "triangles", "shape_units", "animation_units", "animation_parameters",
                  "shape_parameters", "global_motion")
        for name in arrays:
            x, y = getattr(self, name), getattr(other, name)
            if x.shape != y.shape or not np.allclose(x, y, rtol=0.0, atol=atol):
                return False
        return (self.shape_unit_names == other.shape_unit_names
                and self.animation_unit_names == other.animation_unit_names
                and self.animation_unit_fap_units == other.animation_unit_fap_units)

    __eq__ = equals
    __hash__ = object.__hash__


def _norm(name: str) -> str:
    return re.sub(r"[\s,]+", " ", name).strip().lower()


def _lookup(name, names, ids, what, path=None) -> int:
    key = _norm(name)
    for seq in (ids, names):
        for i, n in enumerate(seq):
            if _norm(n) == key or _norm(n).replace(" ", "") == key.replace(" ", ""):
                return i
    raise InputError(f"unknown {what} {name!r} (the model has {len(names)} {what}s"
                     + (f": {', '.join(ids[:6])}{', ...' if len(ids) > 6 else ''})" if ids else ")"), path)


def deform(model: CandideModel, s=None, a=None) -> np.ndarray:
    """Deformed vertices ``v̂ = v̄ + S·s + A·a`` (Eq. 1 of Grasshof et al.).

    Parameters
    ----------
    model : CandideModel
    s : array_like, shape (K_s,) or (B, K_s), optional
        Shape parameters; zeros if omitted.
    a : array_like, shape (K_a,) or (B, K_a), optional
        Animation (action) parameters; zeros if omitted.

    Returns
    -------
    ndarray, shape (N, 3), or (B, N, 3) if either parameter is a batch
        The deformed vertices. A batch is computed with one matrix product, no Python loop.
    """
    n = model.n_vertices
    parts = []
    for x, M, k, what in ((s, model.shape_units, model.n_shape_units, "s"),
                          (a, model.animation_units, model.n_animation_units, "a")):
        if x is None:
            continue
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != k or x.ndim > 2:
            raise ValueError(f"{what} must have shape ({k},) or (B, {k}), got {x.shape}")
        parts.append(x @ M.T)  # (3N,) or (B, 3N)
    if not parts:
        return model.vertices.copy()
    offset = parts[0] if len(parts) == 1 else parts[0] + parts[1]
    return model.vertices + offset.reshape(offset.shape[:-1] + (n, 3))


# ------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------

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
                    raise self.error(f"truncated section: expected {what}, found section header {raw!r}", self.i)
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
        raise lines.error(f"expected {n} numbers for {what}, found {len(parts)}: {raw!r}", lineno)
    out = []
    for p in parts:
        if p.lower() in _NONFINITE:
            raise lines.error(f"non-finite number in {what}: {p!r}", lineno)
        if not _FLOAT_RE.fullmatch(p):
            raise lines.error(f"not a number in {what}: {p!r}", lineno)
        v = float(p)
        if not math.isfinite(v):
            raise lines.error(f"number out of range in {what}: {p!r}", lineno)
        out.append(v)
    return out


def _int(lines: _Lines, lineno: int, tok: str, what: str) -> int:
    if not _INT_RE.fullmatch(tok):
        raise lines.error(f"expected an integer for {what}, found {tok!r}", lineno)
    try:
        return int(tok)
    except ValueError:  # more digits than Python converts
        raise lines.error(f"integer too large for {what}: {tok[:20]!r}...", lineno) from None


def _count(lines: _Lines, what: str) -> tuple[int, list]:
    lineno, raw, comments = lines.next_data(f"the number of {what}")
    parts = raw.split()
    if len(parts) != 1:
        raise lines.error(f"expected the number of {what}, found {raw!r}", lineno)
    n = _int(lines, lineno, parts[0], f"the number of {what}")
    if n < 0:
        raise lines.error(f"negative number of {what}: {n}", lineno)
    return n, comments


def _unit_name(comments: list[tuple[int, str]]) -> tuple[str, str | None]:
    """Name and FAP unit of a unit from the comment lines before its vertex count.

    The name is the last non-empty comment before the count, or before a trailing FAP-unit
    line (``# MNS``); earlier comments (separators, notes between units) are ignored.
    """
    texts = [c for _, c in comments if c]
    fap = None
    if len(texts) >= 2 and _FAP_UNIT_RE.match(texts[-1]):
        fap = texts.pop()
    name = texts[-1] if texts else ""
    return re.sub(r"\s+", " ", name).strip(), fap


def _read_units(lines: _Lines, n_vertices: int, what: str):
    n_units, _ = _count(lines, what)
    names, fap_units, columns = [], [], []
    for u in range(n_units):
        lineno, raw, comments = lines.next_data(f"{what} {u + 1} of {n_units}")
        if not any(c for _, c in comments):
            raise lines.error(f"{what} {u + 1} of {n_units} has no name comment line "
                              f"(the previous unit's vertex count too small?): {raw!r}", lineno)
        name, fap = _unit_name(comments)
        parts = raw.split()
        if len(parts) != 1:
            raise lines.error(f"expected the number of vertices of unit {name!r}, found {raw!r}", lineno)
        k = _int(lines, lineno, parts[0], f"the number of vertices of unit {name!r}")
        if k < 0:
            raise lines.error(f"negative vertex count in unit {name!r}", lineno)
        col = np.zeros(3 * n_vertices)
        for e in range(k):
            ln, r, _c = lines.next_data(f"vertex displacement {e + 1} of {k} of unit {name!r}")
            parts = r.split()
            if len(parts) != 4:
                raise lines.error(f"expected 'vertex dx dy dz' (entry {e + 1} of {k} of unit {name!r}; "
                                  f"its vertex count too large?), found {r!r}", ln)
            v = _int(lines, ln, parts[0], f"the vertex index in unit {name!r}")
            if not 0 <= v < n_vertices:
                raise lines.error(f"vertex index {v} out of range 0..{n_vertices - 1} in unit {name!r}", ln)
            d = _floats(lines, ln, " ".join(parts[1:]), 3, f"unit {name!r}")
            with np.errstate(over="ignore"):
                col[3 * v: 3 * v + 3] += d
            if not np.all(np.isfinite(col[3 * v: 3 * v + 3])):
                raise lines.error(f"displacements of vertex {v} in unit {name!r} add up to infinity", ln)
        names.append(name)
        fap_units.append(fap)
        columns.append(col)
    M = np.stack(columns, axis=1) if columns else np.zeros((3 * n_vertices, 0))
    return M, tuple(names), tuple(fap_units)


def _read_parameters(lines: _Lines, n_units: int, what: str) -> np.ndarray:
    n, _ = _count(lines, what)
    values = np.zeros(n_units)
    for _ in range(n):
        ln, r, _c = lines.next_data(f"an entry of {what}")
        parts = r.split()
        if len(parts) != 2:
            raise lines.error(f"expected 'unit value' in {what}, found {r!r}", ln)
        u = _int(lines, ln, parts[0], f"the unit index in {what}")
        if not 0 <= u < n_units:
            raise lines.error(f"unit index {u} out of range 0..{n_units - 1} in {what}", ln)
        values[u] = _floats(lines, ln, parts[1], 1, what)[0]
    return values


def parse_wfm(text: str | bytes, path: str | Path | None = None) -> CandideModel:
    """Parse the text of a CANDIDE ``.wfm`` file.

    Parameters
    ----------
    text : str or bytes
        File contents; bytes are decoded as UTF-8, falling back to Latin-1.
    path : str or Path, optional
        Used in error messages and stored in the model.

    Returns
    -------
    CandideModel

    Raises
    ------
    InputError
        If the file is empty, binary, truncated, or has a malformed or inconsistent item.
    """
    where = "<string>" if path is None else path
    text = _decode(text, where)
    lines = _Lines(text, where)
    found: dict[str, object] = {}
    fap_units = ()
    shape_fap = ()
    n_v = None
    while lines.i < len(lines.lines):
        raw = lines.lines[lines.i].strip()
        lines.i += 1
        if not raw:
            continue
        if not raw.startswith("#"):
            raise lines.error(f"unexpected data line outside any section (an item count too small?): {raw!r}", lines.i)
        sec = _section_name(raw)
        if sec is None:
            continue
        if sec in found:
            raise lines.error(f"section {raw!r} appears twice", lines.i)
        if sec != "end" and sec != "vertices" and n_v is None:
            raise lines.error(f"section {raw!r} before the vertex list", lines.i)
        if sec == "vertices":
            n, _ = _count(lines, "vertices")
            rows = []
            for j in range(n):
                ln, r, _c = lines.next_data(f"vertex {j + 1} of {n}")
                rows.append(_floats(lines, ln, r, 3, f"vertex {j}"))
            found[sec] = np.array(rows, dtype=np.float64).reshape(-1, 3)
            n_v = n
        elif sec == "faces":
            n, _ = _count(lines, "triangles")
            rows = []
            for j in range(n):
                ln, r, _c = lines.next_data(f"triangle {j + 1} of {n}")
                parts = r.split()
                if len(parts) != 3:
                    raise lines.error(f"expected 3 vertex indices for triangle {j}, found {r!r}", ln)
                idx = [_int(lines, ln, p, f"a vertex index of triangle {j}") for p in parts]
                for v in idx:
                    if not 0 <= v < n_v:
                        raise lines.error(f"triangle {j} names vertex {v}, which does not exist (0..{n_v - 1})", ln)
                rows.append(idx)
            found[sec] = np.array(rows, dtype=np.int64).reshape(-1, 3)
        elif sec == "animation_units":
            found[sec], names, fap_units = _read_units(lines, n_v, "animation units")
            found["animation_unit_names"] = names
        elif sec == "shape_units":
            found[sec], names, shape_fap = _read_units(lines, n_v, "shape units")
            found["shape_unit_names"] = names
        elif sec in ("animation_parameters", "shape_parameters"):
            units = "animation_units" if sec == "animation_parameters" else "shape_units"
            if units not in found:
                raise lines.error(f"section {raw!r} before the {units.replace('_', ' ')} list", lines.i)
            found[sec] = _read_parameters(lines, found[units].shape[1], sec.replace("_", " "))
        elif sec == "texture":
            n, _ = _count(lines, "texture items")
            tex = []
            for j in range(n):
                _ln, r, _c = lines.next_data(f"texture item {j + 1} of {n}")
                tex.append(r)
            found[sec] = tuple(tex)
        elif sec == "global_motion":
            rows = []
            for name in ("rotation", "scale", "translation"):
                ln, r, _c = lines.next_data(f"the global motion {name}")
                rows.append(_floats(lines, ln, r, 3, f"global motion {name}"))
            found[sec] = np.array(rows)
        elif sec == "end":
            found[sec] = True
            break
    missing = [s for s in _REQUIRED if s not in found]
    if missing:
        names = {v: k for k, v in _SECTIONS.items()}
        raise lines.error("truncated or incomplete file: missing section(s) "
                          + ", ".join(f"'# {names[m]}" + ("'" if m == "end" else ":'") for m in missing)
                          + ("" if missing != ["end"] else " (the file ends early)"), len(lines.lines))
    # anything but comments after END OF FILE is an error too
    while lines.i < len(lines.lines):
        raw = lines.lines[lines.i].strip()
        lines.i += 1
        if raw and not raw.startswith("#"):
            raise lines.error(f"data after '# END OF FILE': {raw!r}", lines.i)
    kwargs = {}
    if "global_motion" in found:
        kwargs["global_motion"] = found["global_motion"]
    return CandideModel(
        vertices=found["vertices"],
        triangles=found["faces"],
        shape_units=found["shape_units"],
        animation_units=found["animation_units"],
        shape_unit_names=found["shape_unit_names"],
        animation_unit_names=found["animation_unit_names"],
        animation_unit_fap_units=fap_units,
        shape_unit_fap_units=shape_fap,
        animation_parameters=found.get("animation_parameters"),
        shape_parameters=found.get("shape_parameters"),
        texture=found.get("texture", ()),
        path=None if path is None else Path(path),
        **kwargs,
    )


def read_wfm(path: str | Path) -> CandideModel:
    """Read a CANDIDE ``.wfm`` model file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    CandideModel

    Raises
    ------
    InputError
        If the file cannot be read or is malformed (the message names the file and line).
    """
    path = Path(path)
    return parse_wfm(_read_bytes(path), path)


def _read_bytes(path: Path) -> bytes:
    """Contents of ``path``: a regular file of at most
    :data:`~candidefit.safe_io.MODEL_MAX_BYTES` (16 MiB); a missing, unreadable or special file
    (directory, FIFO, device) is an InputError, raised without blocking."""
    from .safe_io import MODEL_MAX_BYTES, read_regular_file

    return read_regular_file(path, MODEL_MAX_BYTES, "model")


# ------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------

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

    Raises
    ------
    ValueError
        If a unit name or texture item could not be read back as written (empty name, line break).
    """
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
    out += _format_units(model.shape_units, model.shape_unit_names, model.shape_unit_fap_units,
                         "SHAPE UNITS LIST")
    for header, vals in (("ANIMATION PARAMETERS", model.animation_parameters),
                         ("SHAPE PARAMETERS", model.shape_parameters)):
        nz = np.flatnonzero(vals)
        out += [f"# {header}:", str(nz.size)] + [f"{i} {_fmt(vals[i])}" for i in nz] + [""]
    out += ["# TEXTURE:", str(len(model.texture))] + list(model.texture) + [""]
    out += ["# GLOBAL MOTION:"] + [" ".join(_fmt(x) for x in row) for row in model.global_motion]
    out += ["", "# END OF FILE", ""]
    return "\n".join(out)


def write_wfm(model: CandideModel, path: str | Path) -> Path:
    """Write ``model`` as a ``.wfm`` file, atomically (temporary file, then rename).

    Reading the file back gives a model equal to ``model`` (:meth:`CandideModel.equals`).
    """
    from .io_utils import atomic_write_text

    path = Path(path)
    atomic_write_text(path, format_wfm(model))
    return path


# ------------------------------------------------------------------------------------------
# Where the model comes from
# ------------------------------------------------------------------------------------------

def user_model_path() -> Path:
    """The per-user model location (``platformdirs.user_data_dir('candidefit')/candide3.wfm``)."""
    import platformdirs

    return Path(platformdirs.user_data_dir("candidefit", appauthor=False)) / MODEL_FILENAME


def _repo_shared_path() -> Path:
    from .paths import shared_dir

    return shared_dir() / "candide3" / MODEL_FILENAME


def model_search_path(path: str | Path | None = None) -> list[tuple[str, Path]]:
    """The places searched for the model, in order, as (how, path) pairs."""
    places = []
    if path is not None:
        places.append(("explicit path", Path(path)))
    env = os.environ.get(MODEL_ENV_VAR)
    if env:
        places.append((f"${MODEL_ENV_VAR}", Path(env)))
    places.append(("per-user data directory", user_model_path()))
    places.append(("../shared beside the repository", _repo_shared_path()))
    return places


def find_model(path: str | Path | None = None) -> Path:
    """Locate the CANDIDE-3 model file.

    Looks, in order, at: the explicit ``path``; the environment variable ``CANDIDEFIT_MODEL``;
    the per-user data directory (:func:`user_model_path`); ``../shared/candide3/candide3.wfm``
    relative to the repository root. An explicit path or environment variable that names a
    missing file is an error (it is not silently skipped).

    Raises
    ------
    InputError
        If no model is found; the message lists every place looked at and how to provide one.
    """
    places = model_search_path(path)
    for how, p in places:
        if p.is_file():
            return p
        if how in ("explicit path", f"${MODEL_ENV_VAR}"):
            if p.exists():  # a directory or special file: let read_wfm say what it is
                return p
            raise InputError(f"model file not found ({how})", p)
    looked = "; ".join(f"{how}: {p}" for how, p in places)
    raise InputError(
        "no CANDIDE-3 model found. Looked at " + looked + ". Provide one with --model PATH, "
        f"set {MODEL_ENV_VAR}=PATH, or run 'candidefit model install PATH'.",
    )


_CACHE: dict[tuple[str, int, int], CandideModel] = {}


def load_model(path: str | Path | None = None) -> CandideModel:
    """Find (:func:`find_model`) and read (:func:`read_wfm`) the model; cached per file version."""
    p = find_model(path).resolve()
    st = p.stat()
    key = (str(p), st.st_mtime_ns, st.st_size)
    if key not in _CACHE:
        _CACHE[key] = read_wfm(p)
    return _CACHE[key]


def install_model(source: str | Path, dest: str | Path | None = None) -> Path:
    """Validate ``source`` as a CANDIDE-3 model and copy it to the per-user data directory.

    Parameters
    ----------
    source : str or Path
        The ``.wfm`` file; it is parsed first, and nothing is written if it is invalid.
    dest : str or Path, optional
        Where to copy it (default :func:`user_model_path`); written atomically.

    Returns
    -------
    Path
        Where the model was installed.
    """
    from .io_utils import atomic_write_bytes

    source = Path(source)
    data = _read_bytes(source)
    parse_wfm(data, source)  # validates; raises InputError naming the file and line
    dest = Path(dest) if dest is not None else user_model_path()
    try:
        atomic_write_bytes(dest, data)
    except OSError as exc:
        raise InputError(f"cannot write model: {exc.strerror or exc}", dest) from None
    return dest
