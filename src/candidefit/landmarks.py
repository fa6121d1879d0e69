"""Landmark schemes (feature point <-> CANDIDE-3 vertex) and landmark file readers.

A :class:`LandmarkScheme` is the set ``I`` of Grasshof et al.: the pairs (feature point ``i``,
CANDIDE-3 vertex ``v_i``) whose 2D positions ``f_i`` the fit matches with the projected vertices.
Built-in schemes are :func:`ibug68` (the 68-point iBUG / 300-W markup), :func:`ibug49` (its 49
inner points, the MUCT/300-W subset used in the paper), :func:`muct68` (the first 68 points of the
MUCT markup, the paper's data set) and :func:`all_vertices` (every used vertex is a feature point,
for synthetic data). :meth:`LandmarkScheme.restricted` drops the pairs of unavailable points (a
per-face sub-scheme). :func:`get_scheme` also reads a scheme from a CSV file.

Landmark files are read by :func:`read_landmarks` (``.pts``, ``.csv``, ``.json``) and written by
:func:`write_pts`; every malformed file raises :class:`~candidefit.errors.InputError` naming the
file and the line. See ``docs/landmarks.md`` for the correspondence table and why each pair is
what it is.

Model coordinates: x to the face's left (viewer's right), y up, z toward the viewer. iBUG "right"
means the subject's right, so the subject's right eye (points 36-41) has negative model x.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .io_utils import atomic_path
from .safe_io import LANDMARK_MAX_BYTES, read_regular_file

__all__ = [
    "LandmarkScheme",
    "ibug68",
    "ibug49",
    "muct68",
    "all_vertices",
    "get_scheme",
    "read_scheme_csv",
    "SCHEME_NAMES",
    "IBUG68_NAMES",
    "IBUG49_FROM_IBUG68",
    "MUCT68_NAMES",
    "read_landmarks",
    "write_pts",
    "format_pts",
    "inter_ocular_distance",
    "check_scheme_vertices",
]


_LINE_END = re.compile(r"\r\n|\r|\n")

# ------------------------------------------------------------------------------------------
# Schemes
# ------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class LandmarkScheme:
    """Which feature points of a landmark file correspond to which CANDIDE-3 vertices.

    Attributes
    ----------
    name : str
        Short name (``'ibug68'``, ``'ibug49'``, ``'all'`` or a CSV file's stem).
    n_points : int
        Number of points in the scheme's landmark files (e.g. 68).
    point_indices : ndarray of int, shape (P,)
        The feature points (0-based, ``< n_points``) that have a CANDIDE-3 vertex; unique.
    vertex_indices : ndarray of int, shape (P,)
        The CANDIDE-3 vertex of each of those points.
    contour : ndarray of bool, shape (P,)
        True for points on the face outline (iBUG jaw points 0-16), which slide along the
        silhouette with head pose and so match their vertex only approximately.
    point_names : tuple of str, optional
        A name for every one of the ``n_points`` points.
    """

    name: str
    n_points: int
    point_indices: np.ndarray
    vertex_indices: np.ndarray
    contour: np.ndarray | None = None
    point_names: tuple[str, ...] | None = None

    def __post_init__(self):
        p = np.array(self.point_indices, dtype=np.int64).reshape(-1)
        v = np.array(self.vertex_indices, dtype=np.int64).reshape(-1)
        c = (np.zeros(p.shape, dtype=bool) if self.contour is None
             else np.array(self.contour, dtype=bool).reshape(-1))
        if not (p.shape == v.shape == c.shape):
            raise ValueError(f"scheme {self.name!r}: point_indices, vertex_indices and contour "
                             f"differ in length ({p.size}, {v.size}, {c.size})")
        n = int(self.n_points)
        if n <= 0:
            raise ValueError(f"scheme {self.name!r}: n_points must be positive, got {n}")
        if p.size and (p.min() < 0 or p.max() >= n):
            raise ValueError(f"scheme {self.name!r}: point index out of range 0..{n - 1}")
        if np.unique(p).size != p.size:
            raise ValueError(f"scheme {self.name!r}: a feature point is listed twice")
        if v.size and v.min() < 0:
            raise ValueError(f"scheme {self.name!r}: negative vertex index")
        names = self.point_names
        if names is not None:
            names = tuple(str(x) for x in names)
            if len(names) != n:
                raise ValueError(f"scheme {self.name!r}: {len(names)} point names for {n} points")
        for arr in (p, v, c):
            arr.setflags(write=False)
        object.__setattr__(self, "n_points", n)
        object.__setattr__(self, "point_indices", p)
        object.__setattr__(self, "vertex_indices", v)
        object.__setattr__(self, "contour", c)
        object.__setattr__(self, "point_names", names)

    def __len__(self) -> int:
        return int(self.point_indices.size)

    @property
    def n_pairs(self) -> int:
        """Number of (point, vertex) pairs, ``|I|``."""
        return len(self)

    def select(self, landmarks):
        """The feature points of the scheme's pairs and their vertices.

        Parameters
        ----------
        landmarks : array_like, shape (n_points, D) or (B, n_points, D)
            All points of one landmark file (or a batch of them).

        Returns
        -------
        f : ndarray, shape (P, D) or (B, P, D)
            ``landmarks`` at :attr:`point_indices`, in pair order.
        vertex_indices : ndarray of int, shape (P,)
            The CANDIDE-3 vertex of each row of ``f``.

        Raises
        ------
        InputError
            If ``landmarks`` does not hold ``n_points`` points.
        """
        lm = np.asarray(landmarks, dtype=np.float64)
        if lm.ndim < 2 or lm.shape[-2] != self.n_points:
            raise InputError(f"scheme {self.name!r} expects {self.n_points} landmarks, "
                             f"got an array of shape {lm.shape}")
        return lm[..., self.point_indices, :], self.vertex_indices.copy()

    def without_contour(self) -> "LandmarkScheme":
        """The same scheme without the face-outline (contour) pairs."""
        keep = ~self.contour
        return LandmarkScheme(f"{self.name}-nocontour", self.n_points, self.point_indices[keep],
                              self.vertex_indices[keep], self.contour[keep], self.point_names)

    def restricted(self, available) -> "LandmarkScheme":
        """The same scheme without the pairs whose feature point is unavailable.

        A per-face sub-scheme: a MUCT point at ``0,0`` (occluded, out of view) has no position,
        so its pair leaves the set ``I`` for that face (and the estimable parameters and the
        subsets ``U_k`` are those of the remaining pairs).

        Parameters
        ----------
        available : array_like of bool, shape (n_points,)
            True for the points the face has.

        Returns
        -------
        LandmarkScheme
            ``self`` when every paired point is available; else the same name, ``n_points``
            and point names, with the unavailable points' pairs removed.
        """
        ok = np.asarray(available, dtype=bool).reshape(-1)
        if ok.size != self.n_points:
            raise InputError(f"scheme {self.name!r}: availability mask of {ok.size} points for "
                             f"{self.n_points}")
        keep = ok[self.point_indices]
        if keep.all():
            return self
        return LandmarkScheme(self.name, self.n_points, self.point_indices[keep], self.vertex_indices[keep],
                              self.contour[keep], self.point_names)

    def vertex_of(self, point: int) -> int | None:
        """The vertex paired with feature point ``point``, or None if it has none."""
        hit = np.flatnonzero(self.point_indices == point)
        return int(self.vertex_indices[hit[0]]) if hit.size else None

    def to_dict(self) -> dict:
        """Plain-data (JSON-serialisable) form; :meth:`from_dict` inverts it."""
        pairs = []
        for p, v, c in zip(self.point_indices.tolist(), self.vertex_indices.tolist(), self.contour.tolist()):
            item = {"point": p, "vertex": v, "contour": bool(c)}
            if self.point_names is not None:
                item["name"] = self.point_names[p]
            pairs.append(item)
        return {
            "name": self.name,
            "n_points": self.n_points,
            "n_pairs": len(self),
            "pairs": pairs,
            "point_names": None if self.point_names is None else list(self.point_names),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "LandmarkScheme":
        """Inverse of :meth:`to_dict`."""
        pairs = d["pairs"]
        return cls(d["name"], d["n_points"], [q["point"] for q in pairs], [q["vertex"] for q in pairs],
                   [bool(q.get("contour", False)) for q in pairs],
                   None if d.get("point_names") is None else tuple(d["point_names"]))

    def equals(self, other: "LandmarkScheme") -> bool:
        """True if both schemes have the same name, size, pairs, contour flags and names."""
        return (isinstance(other, LandmarkScheme) and self.name == other.name
                and self.n_points == other.n_points and self.point_names == other.point_names
                and np.array_equal(self.point_indices, other.point_indices)
                and np.array_equal(self.vertex_indices, other.vertex_indices)
                and np.array_equal(self.contour, other.contour))

    __eq__ = equals
    __hash__ = object.__hash__


def _ibug68_names() -> tuple[str, ...]:
    n = [f"jaw {i} (" + ("right ear" if i == 0 else "chin" if i == 8 else "left ear" if i == 16
                         else "subject's right" if i < 8 else "subject's left") + ")" for i in range(17)]
    n += [f"right brow {k}" for k in ("outer", "outer-mid", "middle", "inner-mid", "inner")]
    n += [f"left brow {k}" for k in ("inner", "inner-mid", "middle", "outer-mid", "outer")]
    n += ["nose bridge top", "nose bridge upper", "nose bridge lower", "nose tip"]
    n += ["nostril right outer", "nostril right", "subnasale", "nostril left", "nostril left outer"]
    n += ["right eye outer corner", "right eye upper lid outer", "right eye upper lid inner",
          "right eye inner corner", "right eye lower lid inner", "right eye lower lid outer"]
    n += ["left eye inner corner", "left eye upper lid inner", "left eye upper lid outer",
          "left eye outer corner", "left eye lower lid outer", "left eye lower lid inner"]
    n += ["outer lip right corner", "outer upper lip right", "cupid's bow right peak",
          "outer upper lip middle", "cupid's bow left peak", "outer upper lip left",
          "outer lip left corner", "outer lower lip left", "outer lower lip left-middle",
          "outer lower lip middle", "outer lower lip right-middle", "outer lower lip right"]
    n += ["inner lip right corner", "inner upper lip right", "inner upper lip middle",
          "inner upper lip left", "inner lip left corner", "inner lower lip left",
          "inner lower lip middle", "inner lower lip right"]
    return tuple(n)


#: Names of the 68 iBUG points (0-based; "right" = the subject's right).
IBUG68_NAMES: tuple[str, ...] = _ibug68_names()

#: iBUG-68 index of each of the 49 inner points: 17-59 and 61-63, 65-67 (jaw and inner
#: mouth corners 60, 64 left out).
IBUG49_FROM_IBUG68: tuple[int, ...] = tuple(list(range(17, 60)) + [61, 62, 63, 65, 66, 67])

# The verified iBUG-68 <-> CANDIDE-3 table: (iBUG point, vertex). Started from the 46 pairs of
# ../shared/landmarks/ibug68_to_candide3.csv and checked against the mesh, the model's animation
# units, the annotated photos and the Surrey Face Model's iBUG mapping (docs/landmarks.md gives
# the reason for each change): 31, 35, 38, 40, 43, 47 corrected; 50, 52, 61, 63, 65, 67 added;
# 32, 34 dropped (no vertex between the nostril end and the subnasale).
_IBUG68_PAIRS: tuple[tuple[int, int], ...] = (
    # jaw / face outline (contour points; approximate, they slide with head pose)
    (0, 62), (2, 61), (4, 63), (7, 65), (8, 10), (9, 32), (12, 30), (14, 28), (16, 29),
    # brows (17-21 subject's right = negative model x; 22-26 left)
    (17, 48), (19, 49), (21, 50), (22, 17), (24, 16), (26, 15),
    # nose bridge and tip
    (28, 94), (30, 5),
    # nostrils: ends of the nostrils and subnasale
    (31, 112), (33, 6), (35, 111),
    # right eye (lid margins = the vertices the eyelid units move)
    (36, 53), (37, 98), (38, 106), (39, 56), (40, 108), (41, 100),
    # left eye
    (42, 23), (43, 105), (44, 97), (45, 20), (46, 99), (47, 107),
    # outer lip
    (48, 64), (49, 80), (50, 66), (51, 7), (52, 33), (53, 79), (54, 31), (55, 85), (57, 8), (59, 86),
    # inner lip
    (60, 89), (61, 82), (62, 87), (63, 81), (64, 88), (65, 83), (66, 40), (67, 84),
)
_JAW = range(17)


def ibug68() -> LandmarkScheme:
    """The 68-point iBUG / 300-W scheme (0-based indices) paired with CANDIDE-3 vertices.

    Returns
    -------
    LandmarkScheme
        50 pairs, 9 of them jaw-line (contour) points.
    """
    p, v = np.array(_IBUG68_PAIRS, dtype=np.int64).T
    return LandmarkScheme("ibug68", 68, p, v, np.isin(p, _JAW), IBUG68_NAMES)


def ibug49() -> LandmarkScheme:
    """The 49 inner iBUG points (no jaw line, no inner mouth corners 60 and 64).

    Point ``j`` of a 49-point file is iBUG point ``IBUG49_FROM_IBUG68[j]``.

    Returns
    -------
    LandmarkScheme
        39 pairs, none of them contour points.
    """
    full = ibug68()
    to49 = {b: j for j, b in enumerate(IBUG49_FROM_IBUG68)}
    keep = np.array([int(p) in to49 for p in full.point_indices])
    p49 = np.array([to49[int(p)] for p in full.point_indices[keep]], dtype=np.int64)
    names = tuple(IBUG68_NAMES[b] for b in IBUG49_FROM_IBUG68)
    return LandmarkScheme("ibug49", 49, p49, full.vertex_indices[keep], np.zeros(p49.size, bool), names)


def _muct68_names() -> tuple[str, ...]:
    side = lambda i: "viewer's left" if i < 7 else "chin" if i == 7 else "viewer's right"  # noqa: E731
    n = [f"outline {i} ({side(i)}" + (", temple)" if i in (0, 14) else ", mouth line)" if i in (3, 11)
                                       else ")") for i in range(15)]
    for brow in ("right", "left"):
        n += [f"{brow} brow {k}" for k in ("outer", "outer top", "inner top", "inner", "inner lower",
                                           "outer lower")]
    for eye in ("left", "right"):
        n += [f"{eye} eye {k}" for k in ("outer corner", "top", "inner corner", "bottom", "pupil")]
    n += ["nose left top", "nose left middle", "nose left ala top", "nose left ala bottom", "nose base",
          "nose right ala bottom", "nose right ala top", "nose right middle", "nose right top",
          "left nostril", "right nostril"]
    n += ["outer lip left corner", "outer upper lip left", "upper lip left peak", "upper lip top",
          "upper lip right peak", "outer upper lip right", "outer lip right corner",
          "outer lower lip right", "lower lip right", "lower lip bottom", "lower lip left",
          "outer lower lip left"]
    n += ["inner lower lip left", "inner lower lip middle", "inner lower lip right",
          "inner upper lip right", "inner upper lip middle", "inner upper lip left", "between the lips",
          "nose tip"]
    return tuple(n)


#: Names of the first 68 MUCT points (0-based; "left"/"right" as seen by the viewer, MUCT's
#: convention, so "left eye" is the subject's right eye, at negative model x).
MUCT68_NAMES: tuple[str, ...] = _muct68_names()

# The MUCT-68 <-> CANDIDE-3 table: (MUCT point, vertex), viewer's left = subject's right =
# negative model x. Checked on the mean frontal MUCT shape and the mesh's front view, against
# what the units move, and by fits to the 500 frontal MUCT faces (docs/landmarks.md, "The
# muct68 table"). Pupils (31, 36), the brows' inner top/lower points (17, 19, 23, 25), the
# nose's side and alar-top points (37-39, 43-45), the lower lip's outer side points (55, 59),
# the point between the lips (66) and the odd outline points (1, 3, 5, 9, 11, 13) have no vertex.
_MUCT68_PAIRS: tuple[tuple[int, int], ...] = (
    # face outline (contour points; they slide along the silhouette)
    (0, 62), (2, 61), (4, 63), (6, 65), (7, 10), (8, 32), (10, 30), (12, 28), (14, 29),
    # brows: viewer's right (15-20) = subject's left = +x; outer end, top, inner end, lower edge
    (15, 15), (16, 16), (18, 17), (20, 18),
    (21, 48), (22, 49), (24, 50), (26, 51),
    # eyes: corners and lid margins (the vertices the eyelid units move)
    (27, 53), (28, 54), (29, 56), (30, 55),
    (32, 20), (33, 21), (34, 23), (35, 22),
    # nose: alae, nostrils, subnasale, tip
    (40, 59), (41, 6), (42, 26), (46, 76), (47, 75), (67, 5),
    # outer lip
    (48, 64), (49, 80), (50, 66), (51, 7), (52, 33), (53, 79), (54, 31), (56, 85), (57, 8), (58, 86),
    # inner lip
    (60, 84), (61, 40), (62, 83), (63, 81), (64, 87), (65, 82),
)
_MUCT_OUTLINE = range(15)


def muct68() -> LandmarkScheme:
    """The first 68 points of the MUCT markup (0-based) paired with CANDIDE-3 vertices.

    Returns
    -------
    LandmarkScheme
        47 pairs, 9 of them face-outline (contour) points.
    """
    p, v = np.array(_MUCT68_PAIRS, dtype=np.int64).T
    return LandmarkScheme("muct68", 68, p, v, np.isin(p, _MUCT_OUTLINE), MUCT68_NAMES)


def all_vertices(model) -> LandmarkScheme:
    """Every used vertex of ``model`` is a feature point: point ``i`` <-> ``used_vertices[i]``.

    Parameters
    ----------
    model : CandideModel

    Returns
    -------
    LandmarkScheme
        ``n_points`` = number of used vertices (104 for CANDIDE-3), no contour points.

    Raises
    ------
    InputError
        Naming the model file, if it has no triangles (no used vertex).
    """
    used = np.asarray(model.used_vertices, dtype=np.int64)
    if not used.size:
        raise InputError("the model has no triangles, so no used vertex to be a feature point",
                         getattr(model, "path", None))
    return LandmarkScheme("all", int(used.size), np.arange(used.size), used, np.zeros(used.size, bool),
                          tuple(f"vertex {int(u)}" for u in used))


SCHEME_NAMES = ("ibug68", "ibug49", "muct68", "all")

_POINT_COLS = ("point", "ibug68_index_0based")
_VERTEX_COLS = ("vertex", "candide3_vertex")
_TRUE = {"1", "true", "yes", "y", "t"}
_FALSE = {"0", "false", "no", "n", "f", ""}


def read_scheme_csv(path, model=None, n_points: int | None = None) -> LandmarkScheme:
    """Read a scheme from a CSV file with header ``point,vertex[,contour]``.

    The header of ``../shared/landmarks/ibug68_to_candide3.csv``
    (``ibug68_index_0based,candide3_vertex``) is accepted too. Lines starting with ``#`` and
    blank lines are skipped. ``contour`` is 0/1 (or true/false, yes/no).

    Parameters
    ----------
    path : str or Path
    model : CandideModel, optional
        Vertices are checked against it (in range and used by a triangle); the default model
        is loaded if omitted.
    n_points : int, optional
        Points per landmark file; default ``max(point) + 1``, or 68 if the header is the
        ``ibug68_...`` one.

    Returns
    -------
    LandmarkScheme
        Named after the file's stem.

    Raises
    ------
    InputError
        Naming the file and line: unreadable or empty file, bad header, wrong column count,
        non-integer, negative point, vertex out of range or unused, duplicate point.
    """
    path = Path(path)
    text, _ = _read_text(path, "scheme")
    if model is None:
        from .model import load_model

        model = load_model()
    n_vertices = model.n_vertices
    used = set(np.asarray(model.used_vertices).tolist())
    header = None
    points, vertices, contour, seen = [], [], [], {}
    for lineno, row in _csv_rows(text, path):
        cells = [c.strip() for c in row]
        if header is None:
            header = [c.lower() for c in cells]
            pc = next((header.index(c) for c in _POINT_COLS if c in header), None)
            vc = next((header.index(c) for c in _VERTEX_COLS if c in header), None)
            cc = header.index("contour") if "contour" in header else None
            if pc is None or vc is None:
                raise InputError("scheme CSV header must name the columns 'point,vertex' "
                                 f"(optionally ',contour'), found {_show(','.join(cells))}", path, lineno)
            continue
        if len(cells) != len(header):
            raise InputError(f"expected {len(header)} columns ({','.join(header)}), found {len(cells)}",
                             path, lineno)
        p = _int_cell(cells[pc], "point", path, lineno)
        v = _int_cell(cells[vc], "vertex", path, lineno)
        if p < 0:
            raise InputError(f"negative point index {p}", path, lineno)
        if not 0 <= v < n_vertices:
            raise InputError(f"vertex {v} out of range 0..{n_vertices - 1}", path, lineno)
        if v not in used:
            raise InputError(f"vertex {v} is used by no triangle of the model (a duplicate position); "
                             "pair the point with the vertex the mesh uses", path, lineno)
        if p in seen:
            raise InputError(f"point {p} listed twice (first on line {seen[p]})", path, lineno)
        seen[p] = lineno
        c = False
        if cc is not None:
            val = cells[cc].lower()
            if val not in _TRUE | _FALSE:
                raise InputError(f"contour must be 0 or 1 (true/false), found {_show(cells[cc])}", path, lineno)
            c = val in _TRUE
        points.append(p)
        vertices.append(v)
        contour.append(c)
    if header is None:
        raise InputError("empty scheme file", path)
    if not points:
        raise InputError("scheme file has a header but no pairs", path)
    if n_points is None:
        n_points = 68 if header[pc] == "ibug68_index_0based" and max(points) < 68 else max(points) + 1
    elif max(points) >= n_points:
        raise InputError(f"point {max(points)} out of range for {n_points} points", path, seen[max(points)])
    names = IBUG68_NAMES if n_points == 68 and header[pc] == "ibug68_index_0based" else None
    return LandmarkScheme(path.stem, n_points, points, vertices, contour, names)


def get_scheme(name_or_path, model=None) -> LandmarkScheme:
    """A landmark scheme by name (``'ibug68'``, ``'ibug49'``, ``'muct68'``, ``'all'``) or CSV file path.

    Parameters
    ----------
    name_or_path : str, Path or LandmarkScheme
        A built-in name (case-insensitive; ``'ibug'``/``'68'`` and ``'49'`` also accepted) or
        a scheme CSV file (:func:`read_scheme_csv`). A scheme is returned unchanged.
    model : CandideModel, optional
        Needed by ``'all'`` and to check a CSV's vertices; the default model is loaded if omitted.

    Raises
    ------
    InputError
        Unknown name (and no such file), or a malformed CSV file (naming the file and line).
    """
    scheme = _scheme_by_name(name_or_path, model)
    if model is not None:
        check_scheme_vertices(scheme, model)
    return scheme


def check_scheme_vertices(scheme: LandmarkScheme, model) -> None:
    """Refuse a model that lacks a vertex the scheme pairs a feature point with, or whose
    triangles do not use it.

    A model file can be a valid ``.wfm`` and still not be CANDIDE-3 (fewer vertices than the
    scheme's table names, or no mesh around them); fitting it would index past its vertices
    or find no triangle for the prior and the jaw-line contour.

    Parameters
    ----------
    scheme : LandmarkScheme
    model : CandideModel

    Raises
    ------
    InputError
        Naming the model file: how many vertices it has, and which vertex the scheme needs.
    """
    vi = np.asarray(scheme.vertex_indices)
    where = getattr(model, "path", None)
    if vi.size and int(vi.max()) >= model.n_vertices:
        k = int(np.argmax(vi))
        raise InputError(f"the model has {model.n_vertices} vertices, but landmark scheme {scheme.name!r} "
                         f"pairs point {int(scheme.point_indices[k])} with vertex {int(vi[k])} "
                         "(not a CANDIDE-3 model?)", where)
    unused = np.flatnonzero(~np.isin(vi, np.asarray(model.used_vertices)))
    if unused.size:
        k = int(unused[0])
        raise InputError(f"landmark scheme {scheme.name!r} pairs point {int(scheme.point_indices[k])} with "
                         f"vertex {int(vi[k])}, which no triangle of the model uses "
                         f"({model.n_triangles} triangles; not a CANDIDE-3 model?)", where)


def _scheme_by_name(name_or_path, model) -> LandmarkScheme:
    if isinstance(name_or_path, LandmarkScheme):
        return name_or_path
    key = str(name_or_path).strip().lower()
    if key in ("ibug68", "ibug", "68", "ibug-68", "ibug_68", "300w"):
        return ibug68()
    if key in ("ibug49", "49", "ibug-49", "ibug_49"):
        return ibug49()
    if key in ("muct68", "muct", "muct-68", "muct_68"):
        return muct68()
    if key in ("all", "all_vertices", "vertices"):
        if model is None:
            from .model import load_model

            model = load_model()
        return all_vertices(model)
    path = Path(name_or_path)
    try:
        exists = path.exists()
    except (OSError, ValueError):  # ValueError: a NUL byte in the name
        exists = False
    if path.suffix.lower() == ".csv" or exists:
        return read_scheme_csv(path, model)  # a missing or special file: InputError naming it
    raise InputError(f"unknown landmark scheme {str(name_or_path)!r}: use one of "
                     f"{', '.join(SCHEME_NAMES)} or a CSV file with header 'point,vertex[,contour]'")


# ------------------------------------------------------------------------------------------
# Landmark files
# ------------------------------------------------------------------------------------------

_CONTROL = re.compile(r"[\x00-\x08\x0e-\x1f]")


def _read_text(path: Path, what: str) -> tuple[str, bytes]:
    """File text (UTF-8, BOM stripped); InputError for a missing, unreadable, special (FIFO,
    device, directory), oversized (:data:`~candidefit.safe_io.LANDMARK_MAX_BYTES`), empty or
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
        raise InputError(f"not a UTF-8 text {what} file (binary?)", path,
                         data.count(b"\n", 0, exc.start) + 1) from None
    bad = _CONTROL.search(text)
    if bad:
        line = len(_LINE_END.findall(text, 0, bad.start())) + 1
        raise InputError(f"binary file (control characters), not a {what} text file", path, line)
    return text, data


def _show(text: str, limit: int = 40) -> str:
    """``repr`` of a piece of a file for a message, cut to about ``limit`` characters."""
    text = str(text)
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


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


def _read_pts(text: str, path: Path) -> np.ndarray:
    lines = _lines(text)
    last = max(ln for ln, s in lines if s)  # the file is not blank (checked by _read_text)
    i, declared, decl_line = 0, None, None
    # header: "version: 1", "n_points: 68" (any order, blank lines and '#'/'//' comments allowed)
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
    i += 1
    rows, close = [], None
    while i < len(lines):
        ln, s = lines[i]
        i += 1
        if not s:
            continue
        if s == "}":
            close = ln
            break
        parts = s.split()
        if len(parts) != 2:
            if "{" in s:
                raise InputError("unexpected '{' inside the point list", path, ln)
            raise InputError(f"expected 'x y' (2 numbers), found {len(parts)} fields: {_show(s)}", path, ln)
        if len(rows) == declared:
            raise InputError(f"more points than n_points: {declared} (line {decl_line}), or missing '}}'",
                             path, ln)
        rows.append((_number(parts[0], path, ln), _number(parts[1], path, ln)))
    if close is None:
        raise InputError("missing '}' closing the point list", path, last)
    if len(rows) != declared:
        raise InputError(f"n_points: {declared} (line {decl_line}) but {len(rows)} points listed", path, close)
    for ln, s in lines[i:]:
        if s and not s.startswith("#"):
            raise InputError(f"data after the closing '}}': {_show(s)}", path, ln)
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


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


def _read_csv(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    rows = list(_csv_rows(text, path))
    if not rows:
        raise InputError("empty landmark file (only comments)", path, 1)
    xcol, ycol, icol, ncols = 0, 1, None, None
    first_ln, first = rows[0]
    first = [c.strip() for c in first]
    if not all(_is_number(c) for c in first):  # a header line
        names = [c.lower() for c in first]
        if "x" in names and "y" in names:
            xcol, ycol = names.index("x"), names.index("y")
            icol = next((names.index(k) for k in ("index", "point", "i", "id") if k in names), None)
        elif len(names) in (2, 3):
            icol = 0 if len(names) == 3 else None
            xcol, ycol = (1, 2) if icol == 0 else (0, 1)
        else:
            raise InputError(f"landmark CSV header must be 'x,y' or 'index,x,y', found {_show(','.join(first))}",
                             path, first_ln)
        ncols = len(names)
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
        pts.append((_number(cells[xcol], path, ln), _number(cells[ycol], path, ln)))
        lns.append(ln)
        if icol is not None:
            idx.append(_int_cell(cells[icol], "point index", path, ln))
    out = np.array(pts, dtype=np.float64).reshape(-1, 2)
    if icol is not None:
        where: dict[int, int] = {}
        for k, (j, ln) in enumerate(zip(idx, lns)):
            if not 0 <= j < len(idx):
                raise InputError(f"point index {j} out of range 0..{len(idx) - 1} (indices are 0-based)", path, ln)
            if j in where:
                raise InputError(f"point index {j} listed twice (first on line {lns[where[j]]})", path, ln)
            where[j] = k
        order = np.array([where[j] for j in range(len(idx))])
        out = out[order]
        lns = [lns[k] for k in order]
    return out, lns


def _skip_ws(text: str, i: int) -> int:
    while i < len(text) and text[i] in " \t\r\n":
        i += 1
    return i


def _json_children(text: str, start: int, dec: json.JSONDecoder):
    """Start offsets of the members (array) or {key: value offset} (object) at ``text[start]``."""
    i = _skip_ws(text, start + 1)
    opener = text[start]
    items: list | dict = [] if opener == "[" else {}
    closer = "]" if opener == "[" else "}"
    while i < len(text) and text[i] != closer:
        if opener == "{":
            key, i = dec.raw_decode(text, i)
            i = _skip_ws(text, _skip_ws(text, i) + 1)  # past ':'
            items[key] = i
        else:
            items.append(i)
        _, i = dec.raw_decode(text, i)
        i = _skip_ws(text, i)
        if i < len(text) and text[i] == ",":
            i = _skip_ws(text, i + 1)
    return items


def _read_json(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    try:
        return _parse_json_points(text, path)
    except RecursionError:  # e.g. '[' * 100000: deeper than Python's parser goes
        raise InputError("JSON nested too deeply for a landmark file (a list of [x, y] pairs)", path) from None


def _parse_json_points(text: str, path: Path) -> tuple[np.ndarray, list[int]]:
    dec = json.JSONDecoder()
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON: {exc.msg}", path, exc.lineno) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise InputError(f"invalid JSON: {str(exc).split(':')[0]}", path) from None
    line_of = lambda off: text.count("\n", 0, off) + text.count("\r", 0, off) - text.count("\r\n", 0, off) + 1  # noqa: E731
    start = _skip_ws(text, 0)
    if isinstance(obj, dict):
        key = next((k for k in ("landmarks", "points") if k in obj), None)
        if key is None:
            raise InputError("JSON object has no 'landmarks' or 'points' list", path, line_of(start))
        start = _json_children(text, start, dec)[key]
        obj = obj[key]
    if not isinstance(obj, list):
        raise InputError("landmarks must be a JSON list of [x, y] pairs", path, line_of(start))
    if not obj:
        raise InputError("empty landmark list", path, line_of(start))
    offsets = _json_children(text, start, dec)
    pts, lns = [], []
    for k, (item, off) in enumerate(zip(obj, offsets)):
        ln = line_of(off)
        if isinstance(item, dict) and "x" in item and "y" in item:
            item = [item["x"], item["y"]]
        if not isinstance(item, list) or len(item) != 2:
            raise InputError(f"landmark {k} must be [x, y], found {json.dumps(item)[:40]}", path, ln)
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
        pts.append(row)
        lns.append(ln)
    return np.array(pts, dtype=np.float64).reshape(-1, 2), lns


_READERS = (".pts", ".csv", ".json")


def read_landmarks(path, n_points: int | None = None) -> np.ndarray:
    """Read 2D landmarks from a ``.pts``, ``.csv`` or ``.json`` file.

    Formats
    -------
    ``.pts``
        ``version: 1``, ``n_points: N``, ``{``, N lines ``x y``, ``}`` (iBUG / 300-W; any
        white space, CRLF or LF line ends).
    ``.csv``
        One point per line, ``x,y`` or ``index,x,y`` (0-based index, any order), optional
        header line (e.g. ``x,y`` or ``index,x,y``); ``#`` comment and blank lines skipped.
    ``.json``
        A list of ``[x, y]``, or an object with a ``"landmarks"`` or ``"points"`` list.

    Parameters
    ----------
    path : str or Path
    n_points : int, optional
        If given, the file must hold exactly this many points.

    Returns
    -------
    ndarray, shape (n, 2), float64
        Pixel coordinates, in file (or index) order.

    Raises
    ------
    InputError
        Naming the file and line, for: unknown extension, unreadable/empty/binary file, missing
        brace, n_points mismatch, wrong column count, non-number, NaN or infinity, invalid JSON,
        or a point count different from ``n_points``.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in _READERS:
        raise InputError(f"unknown landmark file type {ext or '(no extension)'!r}: use .pts, .csv or .json", path)
    text, _ = _read_text(path, "landmark")
    if ext == ".pts":
        pts = _read_pts(text, path)
        if n_points is not None and pts.shape[0] != n_points:
            ln = next((i for i, s in _lines(text) if s.lower().startswith("n_points")), None)
            raise InputError(f"expected {n_points} landmarks, the file has {pts.shape[0]}", path, ln)
        return pts
    pts, lns = _read_csv(text, path) if ext == ".csv" else _read_json(text, path)
    if n_points is not None and pts.shape[0] != n_points:
        raise InputError(f"expected {n_points} landmarks, the file has {pts.shape[0]}", path,
                         lns[n_points] if pts.shape[0] > n_points else max(lns))
    return pts


def format_pts(landmarks) -> str:
    """The text of a ``.pts`` file for ``landmarks`` (n, 2); full float precision."""
    lm = _check_points(landmarks)
    body = "\n".join(f"{repr(float(x))} {repr(float(y))}" for x, y in lm)
    return f"version: 1\nn_points: {lm.shape[0]}\n{{\n{body}\n}}\n"


def write_pts(path, landmarks) -> Path:
    """Write ``landmarks`` (n, 2) as an iBUG ``.pts`` file, atomically.

    :func:`read_landmarks` of the written file gives back ``landmarks`` exactly.

    Parameters
    ----------
    path : str or Path
    landmarks : array_like, shape (n, 2)

    Returns
    -------
    Path
    """
    text = format_pts(landmarks)
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write landmark file: {exc.strerror or exc}", path) from None
    return path


def _check_points(landmarks) -> np.ndarray:
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 2 or lm.shape[0] == 0:
        raise InputError(f"landmarks must have shape (n, 2), got {lm.shape}")
    if not np.all(np.isfinite(lm)):
        raise InputError("landmarks contain NaN or infinity")
    return lm


def inter_ocular_distance(landmarks68) -> np.ndarray | float:
    """Inter-ocular distance: between the outer eye corners, iBUG points 36 and 45.

    This is the normalisation of the 300-W error measure (mean point-to-point error divided by
    the outer-corner distance).

    Parameters
    ----------
    landmarks68 : array_like, shape (68, D) or (B, 68, D)

    Returns
    -------
    float or ndarray, shape (B,)
    """
    lm = np.asarray(landmarks68, dtype=np.float64)
    if lm.ndim < 2 or lm.shape[-2] != 68:
        raise InputError(f"inter-ocular distance needs 68 iBUG landmarks, got an array of shape {lm.shape}")
    d = np.linalg.norm(lm[..., 45, :] - lm[..., 36, :], axis=-1)
    return float(d) if d.ndim == 0 else d
