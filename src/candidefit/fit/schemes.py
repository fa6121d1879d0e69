"""Landmark schemes (the set ``I`` of Grasshof et al.): which feature point corresponds to which
CANDIDE-3 vertex. Built in: :func:`ibug68`, :func:`ibug49`, :func:`muct68`, :func:`mediapipe468`,
:func:`mediapipe478`, :func:`all_vertices`; :func:`get_scheme` also reads CSV files. docs/landmarks.md
gives each table and why each pair is what it is (model x to the face's left, y up, z to the viewer).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from candidefit.errors import InputError
from candidefit.model.candide import CandideModel, fingerprint_of

__all__ = [
    "LandmarkScheme",
    "ibug68",
    "ibug49",
    "muct68",
    "mediapipe468",
    "mediapipe478",
    "shared_vertex_points",
    "all_vertices",
    "get_scheme",
    "count_hint",
    "SCHEME_NAMES",
    "IBUG68_NAMES",
    "IBUG49_FROM_IBUG68",
    "MUCT68_NAMES",
    "check_scheme_vertices",
]


@dataclass(frozen=True, eq=False, init=False)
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
    edge_vertices : ndarray of int, shape (P,)
        For a pair on a mesh segment, the second vertex ``v_b``; the pair's own vertex otherwise.
    edge_t : ndarray of float, shape (P,)
        Where on the segment the point is: its model point is
        ``(1 − t)·v[vertex_indices] + t·v[edge_vertices]`` (0 for a pair at its vertex).
    """

    name: str
    n_points: int
    point_indices: np.ndarray
    vertex_indices: np.ndarray
    contour: np.ndarray
    point_names: tuple[str, ...] | None
    edge_vertices: np.ndarray
    edge_t: np.ndarray

    def __init__(self, name: str, n_points: int, point_indices: ArrayLike, vertex_indices: ArrayLike,
                 contour: ArrayLike | None = None, point_names: Iterable[str] | None = None,
                 edge_vertices: ArrayLike | None = None, edge_t: ArrayLike | None = None) -> None:
        """Check and store the pairs (as read-only arrays); the arguments are the attributes
        (``contour`` default: none; ``edge_vertices`` and ``edge_t`` both or neither, default: every
        pair at its vertex, a contour pair always at its vertex).

        Raises
        ------
        ValueError
            Naming the scheme, for inconsistent lengths or indices, names or edge weights.
        """
        p = np.array(point_indices, dtype=np.int64).reshape(-1)
        v = np.array(vertex_indices, dtype=np.int64).reshape(-1)
        c = (np.zeros(p.shape, dtype=bool) if contour is None
             else np.array(contour, dtype=bool).reshape(-1))
        if not (p.shape == v.shape == c.shape):
            raise ValueError(f"scheme {name!r}: point_indices, vertex_indices and contour "
                             f"differ in length ({p.size}, {v.size}, {c.size})")
        n = int(n_points)
        if n <= 0:
            raise ValueError(f"scheme {name!r}: n_points must be positive, got {n}")
        if p.size and (p.min() < 0 or p.max() >= n):
            raise ValueError(f"scheme {name!r}: point index out of range 0..{n - 1}")
        if np.unique(p).size != p.size:
            raise ValueError(f"scheme {name!r}: a feature point is listed twice")
        if v.size and v.min() < 0:
            raise ValueError(f"scheme {name!r}: negative vertex index")
        names = None
        if point_names is not None:
            names = tuple(str(x) for x in point_names)
            if len(names) != n:
                raise ValueError(f"scheme {name!r}: {len(names)} point names for {n} points")
        if (edge_vertices is None) != (edge_t is None):
            raise ValueError(f"scheme {name!r}: give edge_vertices and edge_t together")
        v2 = v.copy() if edge_vertices is None else np.array(edge_vertices, dtype=np.int64).reshape(-1)
        t = np.zeros(p.shape) if edge_t is None else np.array(edge_t, dtype=np.float64).reshape(-1)
        if not (v2.shape == t.shape == p.shape):
            raise ValueError(f"scheme {name!r}: edge_vertices and edge_t must have one entry per pair "
                             f"({p.size}), got {v2.size} and {t.size}")
        if v2.size and v2.min() < 0:
            raise ValueError(f"scheme {name!r}: negative edge vertex index")
        if not np.all((t >= 0.0) & (t <= 1.0)):
            raise ValueError(f"scheme {name!r}: edge_t must be in [0, 1]")
        if np.any(c & (t != 0.0)):
            raise ValueError(f"scheme {name!r}: a contour pair must sit at its vertex (edge_t 0)")
        t = np.where(v2 == v, 0.0, t)
        v2 = np.where(t == 0.0, v, v2)
        for arr in (p, v, c, v2, t):
            arr.setflags(write=False)
        for key, value in zip(("name", "n_points", "point_indices", "vertex_indices", "contour", "point_names",
                               "edge_vertices", "edge_t"), (name, n, p, v, c, names, v2, t), strict=True):
            object.__setattr__(self, key, value)

    @property
    def has_edge_pairs(self) -> bool:
        """Whether a pair's model point lies between two vertices (an :attr:`edge_t` above 0)."""
        return bool(np.any(self.edge_t != 0.0))

    def pair_points(self, vertices: np.ndarray) -> np.ndarray:
        """The model point of every pair, ``(1 − t)·v_a + t·v_b``, of ``vertices`` (N, D) or (B, N, D)
        (e.g. ``v̂`` or its projection); (P, D) or (B, P, D), in pair order.
        """
        v = np.asarray(vertices, dtype=np.float64)
        t = self.edge_t[:, None]
        return (1.0 - t) * v[..., self.vertex_indices, :] + t * v[..., self.edge_vertices, :]

    def pair_rows(self, M: np.ndarray) -> np.ndarray:
        """``M_I`` of the pairs: the rows of a (3N x K) unit matrix (``S`` or ``A``) that move each
        pair's model point, ``(1 − t)·M_a + t·M_b`` (3 rows per pair, x, y, z).
        """
        M3 = np.asarray(M, dtype=np.float64).reshape(-1, 3, np.shape(M)[1])  # (N, 3, K)
        t = self.edge_t[:, None, None]
        rows = (1.0 - t) * M3[self.vertex_indices] + t * M3[self.edge_vertices]
        return rows.reshape(-1, M3.shape[2])

    def __len__(self) -> int:
        return int(self.point_indices.size)

    @property
    def n_pairs(self) -> int:
        """Number of (point, vertex) pairs, ``|I|``."""
        return len(self)

    def without_contour(self) -> LandmarkScheme:
        """The same scheme without the face-outline (contour) pairs."""
        return self._pairs(~self.contour, f"{self.name}-nocontour")

    def restricted(self, available) -> LandmarkScheme:
        """The scheme without the pairs whose point is not ``available`` (bool, ``n_points``): a
        per-face sub-scheme (a MUCT point at ``0,0`` has no position); ``self`` when all are.
        """
        ok = np.asarray(available, dtype=bool).reshape(-1)
        if ok.size != self.n_points:
            raise InputError(f"scheme {self.name!r}: availability mask of {ok.size} points for "
                             f"{self.n_points}")
        keep = ok[self.point_indices]
        return self if keep.all() else self._pairs(keep, self.name)

    def _pairs(self, keep: np.ndarray, name: str) -> LandmarkScheme:
        """The scheme ``name`` of the pairs ``keep`` (bool, one per pair)."""
        return LandmarkScheme(name, self.n_points, self.point_indices[keep], self.vertex_indices[keep],
                              self.contour[keep], self.point_names, self.edge_vertices[keep], self.edge_t[keep])

    def vertex_of(self, point: int) -> int | None:
        """The vertex paired with feature point ``point``, or None if it has none."""
        hit = np.flatnonzero(self.point_indices == point)
        return int(self.vertex_indices[hit[0]]) if hit.size else None

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the name, size, pairs (with the edge pairs' second vertex and weight), contour
        flags and point names (64 hex digits): ``==`` and ``hash`` are defined by it.
        """
        arrays = [np.array([self.n_points]), self.point_indices, self.vertex_indices,
                  np.asarray(self.contour, dtype=bool)]
        if self.has_edge_pairs:  # (a scheme of vertex pairs keeps the fingerprint it always had)
            arrays += [self.edge_vertices, self.edge_t]
        return fingerprint_of(arrays, ((self.name,), self.point_names))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LandmarkScheme):
            return NotImplemented
        return self is other or self.fingerprint == other.fingerprint

    def __hash__(self) -> int:
        return int(self.fingerprint[:16], 16)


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

# The iBUG-68 <-> CANDIDE-3 table: (iBUG point, vertex); each pair's reason: docs/research/landmarks.md.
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
    """The 68-point iBUG / 300-W scheme: 50 pairs, 9 of them jaw-line (contour) points."""
    p, v = np.array(_IBUG68_PAIRS, dtype=np.int64).T
    return LandmarkScheme("ibug68", 68, p, v, np.isin(p, _JAW), IBUG68_NAMES)


def ibug49() -> LandmarkScheme:
    """The 49 inner iBUG points (point ``j`` is iBUG point ``IBUG49_FROM_IBUG68[j]``): 39 pairs, no contour."""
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

# The MUCT-68 <-> CANDIDE-3 table: (MUCT point, vertex), viewer's left = subject's right = negative
# model x; the points left out and each pair's reason: docs/research/landmarks.md.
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
# The MUCT points between two vertices: point -> (second vertex v_b, t), the model point being
# (1 − t)·v_a + t·v_b; t fitted on the even-numbered subjects, checked on the odd ones
# (docs/research/landmarks.md, "Points between two vertices").
_MUCT68_EDGES: dict[int, tuple[int, float]] = {
    27: (56, 0.20), 32: (23, 0.20),  # outer eye corners, towards the inner corner
    29: (53, 0.18), 34: (20, 0.18),  # inner eye corners, towards the outer corner
    46: (59, 0.35), 47: (26, 0.35),  # nostrils, towards the alar-cheek junctions
    49: (64, 0.15), 53: (31, 0.15),  # outer upper lip, towards the mouth corners
    56: (8, 0.27), 58: (8, 0.27),  # outer lower lip, towards its middle
}


def muct68() -> LandmarkScheme:
    """The first 68 MUCT points: 47 pairs, 9 contour points, 10 between two vertices (eye corners,
    nostrils, the lips' side points; :attr:`LandmarkScheme.edge_t`).
    """
    p, v = np.array(_MUCT68_PAIRS, dtype=np.int64).T
    return LandmarkScheme("muct68", 68, p, v, np.isin(p, _MUCT_OUTLINE), MUCT68_NAMES,
                          *_edge_pairs(p, v, _MUCT68_EDGES))


def _edge_pairs(p: np.ndarray, v: np.ndarray, edges: dict[int, tuple[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """``(edge_vertices, edge_t)`` of the pairs ``(p, v)``: ``edges[point]``, else the pair's own vertex and 0."""
    v2, t = zip(*(edges.get(int(q), (int(w), 0.0)) for q, w in zip(p, v, strict=True)), strict=True)
    return np.array(v2, dtype=np.int64), np.array(t, dtype=float)


# The MediaPipe Face Mesh <-> CANDIDE-3 table: (Face Mesh landmark, vertex), built by
# docs/scripts/mediapipe_table.py (docs/research/landmarks.md, "The mediapipe478 table"); the iris
# rim points 469 and 476 carry the eyeball vertices 74 and 72, one pair per eye.
_MEDIAPIPE_PAIRS: tuple[tuple[int, int], ...] = (
    (0, 7), (1, 5), (2, 6), (8, 3), (13, 87), (14, 40), (17, 8), (18, 9), (23, 57), (26, 110),
    (29, 96), (33, 53), (37, 66), (39, 80), (52, 51), (55, 50), (56, 104), (60, 76), (61, 64),
    (70, 48), (78, 89), (81, 82), (98, 59), (101, 60), (105, 49), (110, 102), (127, 62), (129, 58),
    (133, 56), (136, 63), (145, 55), (151, 2), (152, 10), (154, 108), (157, 106), (159, 54),
    (161, 98), (163, 100), (168, 78), (176, 65), (178, 84), (181, 86), (188, 93), (197, 94),
    (212, 91), (223, 52), (240, 112), (253, 24), (256, 109), (259, 95), (263, 20), (267, 33),
    (269, 79), (282, 18), (285, 17), (286, 103), (290, 75), (291, 31), (300, 15), (308, 88),
    (311, 81), (327, 26), (330, 27), (334, 16), (339, 101), (356, 29), (358, 25), (362, 23),
    (365, 30), (374, 22), (381, 107), (384, 105), (386, 21), (388, 97), (390, 99), (400, 32),
    (402, 83), (405, 85), (412, 92), (417, 77), (432, 90), (443, 19), (460, 111), (469, 74),
    (476, 72),
)
#: The Face Mesh points of the jaw outline (contour pairs).
_MEDIAPIPE_CONTOUR = (127, 136, 152, 176, 356, 365, 400)
_MEDIAPIPE_IRIS_FIRST = 468
#: The iris points between two eyeball vertices (Face Mesh point: (second vertex, t)): the nose-side
#: rim point at the iris centre's height, 0.27 of the way up the eyeball square's inner edge
#: (docs/research/landmarks.md, "The mediapipe478 table").
_MEDIAPIPE_EDGES: dict[int, tuple[int, float]] = {469: (73, 0.27), 476: (71, 0.27)}


def _mediapipe_names(n_points: int) -> tuple[str, ...]:
    iris = {0: "centre", 1: "ring 1", 2: "ring 2", 3: "ring 3", 4: "ring 4"}
    names = [f"face mesh {i}" for i in range(min(n_points, _MEDIAPIPE_IRIS_FIRST))]
    names += [f"{'right' if i < 473 else 'left'} iris {iris[(i - 468) % 5]}"
              for i in range(_MEDIAPIPE_IRIS_FIRST, n_points)]
    return tuple(names)


def _mediapipe(n_points: int) -> LandmarkScheme:
    p, v = np.array(_MEDIAPIPE_PAIRS, dtype=np.int64).T
    keep = p < n_points
    p, v = p[keep], v[keep]
    return LandmarkScheme(f"mediapipe{n_points}", n_points, p, v, np.isin(p, _MEDIAPIPE_CONTOUR),
                          _mediapipe_names(n_points), *_edge_pairs(p, v, _MEDIAPIPE_EDGES))


def mediapipe478() -> LandmarkScheme:
    """Face Mesh with irises (478 points): 85 pairs, 7 contour pairs, 2 iris pairs (an eyeball vertex each)."""
    return _mediapipe(478)


def mediapipe468() -> LandmarkScheme:
    """Face Mesh without irises (468 points): 83 pairs, 7 contour pairs, the eyeballs unobserved."""
    return _mediapipe(468)


def shared_vertex_points(a: LandmarkScheme, b: LandmarkScheme) -> tuple[np.ndarray, np.ndarray]:
    """``(points_a, points_b)``: the points of ``a`` and of ``b`` paired with the same vertex, in
    the order of ``a``'s pairs (e.g. the iBUG-equivalent Face Mesh points).
    """
    of_b = {int(v): int(p) for p, v in zip(b.point_indices, b.vertex_indices, strict=True)}
    hits = np.array([(int(p), of_b[int(v)]) for p, v in zip(a.point_indices, a.vertex_indices, strict=True)
                     if int(v) in of_b], dtype=np.int64).reshape(-1, 2)
    return hits[:, 0].copy(), hits[:, 1].copy()


def all_vertices(model) -> LandmarkScheme:
    """Every used vertex of ``model`` as a feature point (104 for CANDIDE-3, no contour points);
    InputError naming the model file if it has no triangles.
    """
    used = np.asarray(model.used_vertices, dtype=np.int64)
    if not used.size:
        raise InputError("the model has no triangles, so no used vertex to be a feature point",
                         getattr(model, "path", None))
    return LandmarkScheme("all", int(used.size), np.arange(used.size), used, np.zeros(used.size, bool),
                          tuple(f"vertex {int(u)}" for u in used))


SCHEME_NAMES = ("ibug68", "ibug49", "muct68", "mediapipe468", "mediapipe478", "all")
_BUILT_IN = {"ibug68": ibug68, "ibug49": ibug49, "muct68": muct68, "mediapipe468": mediapipe468,
             "mediapipe478": mediapipe478}
#: The names of the schemes (lower case), with their other spellings.
_ALIASES = {**{n: n for n in SCHEME_NAMES}, **dict.fromkeys(("ibug", "68", "ibug-68", "ibug_68", "300w"), "ibug68"),
            **dict.fromkeys(("49", "ibug-49", "ibug_49"), "ibug49"),
            **dict.fromkeys(("muct", "muct-68", "muct_68"), "muct68"),
            "mediapipe": "mediapipe478", "all_vertices": "all", "vertices": "all"}


def get_scheme(name_or_path, model=None) -> LandmarkScheme:
    """A landmark scheme by name (case-insensitive: ``ibug68``, ``ibug49``, ``muct68``,
    ``mediapipe468``, ``mediapipe478``, ``all``; ``ibug``/``68``/``49`` too) or CSV path; a scheme
    is returned unchanged. ``model`` (default: the default model) is needed by ``all`` and checks
    the vertices (:func:`check_scheme_vertices`).

    Raises
    ------
    InputError
        Unknown name (and no such file), or a malformed CSV file (naming the file and line).

    Examples
    --------
    >>> scheme = get_scheme("ibug68")
    >>> scheme.n_points, scheme.n_pairs, scheme.without_contour().n_pairs
    (68, 50, 41)
    """
    if model is not None and not isinstance(model, CandideModel):
        raise InputError(f"model must be a CandideModel, got {type(model).__name__}", param="model")
    scheme = _scheme_by_name(name_or_path, model)
    if model is not None:
        check_scheme_vertices(scheme, model)
    return scheme


def count_hint(n_points: int, scheme: LandmarkScheme) -> str:
    """The end of a "wrong number of landmarks" message: the built-in scheme of ``n_points``
    points other than ``scheme``, else nothing.

    >>> count_hint(478, ibug68())
    "; for 478 points give scheme='mediapipe478'"
    >>> count_hint(76, muct68())
    "; of MUCT's 76-point markup, muct68 takes the first 68"
    """
    if scheme.name == "muct68" and n_points == 76:
        return "; of MUCT's 76-point markup, muct68 takes the first 68"
    name = next((n for n, make in _BUILT_IN.items() if make().n_points == n_points), None)
    return f"; for {n_points} points give scheme='{name}'" if name not in (None, scheme.name) else ""


def check_scheme_vertices(scheme: LandmarkScheme, model) -> None:
    """InputError naming the model file when it lacks a vertex the scheme pairs a point with, or
    its triangles do not use it (a valid ``.wfm`` that is not CANDIDE-3).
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
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise InputError(f"scheme must be a scheme name, a CSV path or a LandmarkScheme, got {name_or_path!r}",
                         param="scheme")
    key = _ALIASES.get(str(name_or_path).strip().lower())
    if key in _BUILT_IN:
        return _BUILT_IN[key]()
    if key == "all":
        if model is None:
            from candidefit.model.lookup import load_model

            model = load_model()
        return all_vertices(model)
    path = Path(name_or_path)
    try:
        exists = path.exists()
    except (OSError, ValueError):  # ValueError: a NUL byte in the name
        exists = False
    if path.suffix.lower() == ".csv" or exists:
        from candidefit.fit.scheme_csv import read_scheme_csv

        try:
            return read_scheme_csv(path, model)  # a missing or special file: InputError naming it
        except InputError as exc:  # the file's problem, as the scheme argument's
            raise InputError(exc.message, exc.path, exc.line, exc.param or "scheme") from None
    raise InputError(f"scheme must be one of {', '.join(SCHEME_NAMES)} or a CSV file with header "
                     f"'point,vertex[,contour]', got {str(name_or_path)!r}", param="scheme")

