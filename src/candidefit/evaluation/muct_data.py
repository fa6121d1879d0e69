"""The MUCT landmark data set (Milborrow, Morkel, Nicolls 2010), the paper's data: :func:`read_muct`
(``0,0`` points NaN, malformed rows skipped and counted), face names ``iSSSLC-GX`` (:class:`MuctName`),
mirroring and the evaluation's subsets (:func:`select_faces`, :func:`paper_protocol_faces`)."""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from candidefit.errors import InputError
from candidefit.evaluation.datafile import SkippedRow, good_rows, number, point_outside
from candidefit.fit.schemes import LandmarkScheme, muct68

__all__ = ["MUCT_IMAGE_SIZE", "MUCT68_MIRROR", "MUCT_CAMERAS", "MUCT_SUBSETS", "PAPER_PROTOCOL_FACES",
           "MIRROR_TOLERANCE_PX", "MuctName", "MuctFace", "MuctData", "parse_muct_name", "default_muct_path",
           "read_muct", "mirror_landmarks", "mirror_face", "select_faces", "paper_protocol_faces"]

#: (width, height) of every MUCT image, pixels.
MUCT_IMAGE_SIZE: tuple[int, int] = (480, 640)
#: The cameras: ``a`` frontal at eye level, ``b``-``e`` the other view points.
MUCT_CAMERAS = ("a", "b", "c", "d", "e")
#: The face subsets of ``candidefit evaluate muct --subset``.
MUCT_SUBSETS = ("all", "frontal")
#: Number of frontal faces in the paper's experiment.
PAPER_PROTOCOL_FACES = 104

#: Mirror partner of each of the 68 MUCT points: the point that point ``k`` becomes when the image is
#: flipped left-right (midline points map to themselves; tests/test_muct.py checks it on the ``ir`` rows).
MUCT68_MIRROR: tuple[int, ...] = (tuple(range(14, -1, -1)) + tuple(range(21, 27)) + tuple(range(15, 21))
                                  + tuple(range(32, 37)) + tuple(range(27, 32)) + tuple(range(45, 36, -1)) + (47, 46)
                                  + tuple(range(54, 47, -1)) + tuple(range(59, 54, -1))
                                  + (62, 61, 60, 65, 64, 63, 66, 67))

_NAME = re.compile(r"^(ir|i)(\d{3})([q-z])([a-e])-([mf])([ng0-9])$")
_N_POINTS = 68
_COLUMNS = tuple(f"{c}{k:02d}" for k in range(_N_POINTS) for c in "xy")


@dataclass(frozen=True)
class MuctName:
    """The parts of a MUCT face name ``iSSSLC-GX`` (``mark``: ``X`` as written, ``n``, ``g`` or a digit)."""

    mirrored: bool
    subject: int
    session: str
    camera: str
    gender: str
    mark: str

    @property
    def glasses(self) -> bool | None:
        return None if self.mark.isdigit() else self.mark == "g"

    @property
    def view(self) -> tuple[int, str, str, str]:
        """(subject, session, mark, camera): shared by a face and its mirrored copy."""
        return (self.subject, self.session, self.mark, self.camera)


def parse_muct_name(name: str) -> MuctName | None:
    """The parts of ``name``, or None if it does not follow ``iSSSLC-GX``.

    >>> n = parse_muct_name("ir012sc-mg")
    >>> n.mirrored, n.subject, n.session, n.camera, n.glasses
    (True, 12, 's', 'c', True)
    """
    m = _NAME.match(name)
    if m is None:
        return None
    return MuctName(m[1] == "ir", int(m[2]), m[3], m[4], m[5], m[6])


@dataclass(frozen=True, eq=False)
class MuctFace:
    """One MUCT face: ``name``, ``info`` (:class:`MuctName`), its ``line`` in the file, MUCT's
    ``tag`` bit flags and its ``landmarks`` (68, 2) in pixels, NaN where unavailable."""

    name: str
    info: MuctName
    line: int
    tag: int
    landmarks: np.ndarray

    @property
    def available(self) -> np.ndarray:
        """Bool (68,): True where the point is given."""
        return np.all(np.isfinite(self.landmarks), axis=1)

    @property
    def image_size(self) -> tuple[int, int]:
        return MUCT_IMAGE_SIZE

    def scheme(self, scheme: LandmarkScheme) -> LandmarkScheme:
        """``scheme`` without the pairs of this face's unavailable points."""
        return scheme.restricted(self.available)


@dataclass(frozen=True, eq=False)
class MuctData:
    """The faces read from a MUCT file and the rows skipped."""

    path: Path
    faces: tuple[MuctFace, ...]
    skipped: tuple[SkippedRow, ...] = field(default=())


def default_muct_path() -> Path:
    """``../shared/muct/muct68.csv`` beside the repository checkout."""
    from candidefit.util.paths import shared_dir

    return shared_dir() / "muct" / "muct68.csv"


def _row_landmarks(cells: Sequence[str], col: dict[str, int]) -> np.ndarray:
    """The (68, 2) points of a row (NaN at ``0,0``); ValueError with the reason."""
    try:
        values = np.array([cells[col[c]] for c in _COLUMNS], dtype=float)  # all at once; a bad cell named below
    except ValueError:
        values = np.full(len(_COLUMNS), np.nan)
    if not np.all(np.isfinite(values)):
        values = np.array([number(cells, col, c) for c in _COLUMNS])
    pts = values.reshape(_N_POINTS, 2)
    pts[np.all(pts == 0.0, axis=1)] = np.nan
    why = point_outside(pts, MUCT_IMAGE_SIZE)
    if why:
        raise ValueError(why)
    return pts


def _row_face(cells: list[str], col: dict[str, int], line: int, scheme: LandmarkScheme, min_pairs: int) -> MuctFace:
    """The face of a data row; ValueError with the reason when it gives none."""
    name = cells[col["name"]].strip()
    info = parse_muct_name(name)
    if info is None:
        raise ValueError("the name does not follow the MUCT naming iSSSLC-GX (e.g. i000qa-fn)")
    pts = _row_landmarks(cells, col)
    tok = cells[col["tag"]].strip() if "tag" in col else ""
    try:
        tag = int(tok) if tok else 0
    except ValueError:
        raise ValueError(f"tag {tok!r} is not an integer") from None
    paired = np.asarray(scheme.point_indices)
    n_avail = int(np.all(np.isfinite(pts[paired]), axis=1).sum())
    if n_avail < min_pairs:
        raise ValueError(f"only {n_avail} of the {paired.size} points of scheme {scheme.name!r} are "
                         f"available, at least {min_pairs} are needed")
    pts.setflags(write=False)
    return MuctFace(name, info, line, tag, pts)


def read_muct(path=None, scheme: LandmarkScheme | None = None, min_pairs: int = 6,
              warn: Callable[[str], None] | None = None) -> MuctData:
    """Read a MUCT landmark CSV file (``name,tag,x00,y00,…,x67,y67``): a row that gives no face (fewer
    than ``min_pairs`` points of ``scheme``'s pairs among them) skipped with one line to ``warn``;
    InputError naming the file (and line) for an unreadable file, a bad header or no face."""
    path = Path(path) if path is not None else default_muct_path()
    scheme = scheme if scheme is not None else muct68()
    warn = warn if warn is not None else (lambda msg: warnings.warn(msg, stacklevel=3))
    skipped: list[SkippedRow] = []
    by_name, _ = good_rows(path, ("name",) + _COLUMNS, "MUCT landmark", "name",
                           lambda cells, col, line: _row_face(cells, col, line, scheme, min_pairs), skipped, warn,
                           "MUCT header", " (expected name,tag,x00,y00,…,x67,y67)")
    faces = list(by_name.values())
    if not faces:
        first = f": {len(skipped)} rows skipped, the first (line {skipped[0].line}" if skipped else ""
        first += f", {skipped[0].name}): {skipped[0].reason}" if skipped else ""
        raise InputError("no usable face in the MUCT landmark file" + first, path)
    _check_mirrors(faces, path, warn)
    return MuctData(path, tuple(faces), tuple(skipped))


#: Largest difference (pixels) between an ``ir`` row and the mirror of its ``i`` row before
#: :func:`read_muct` warns (the shared file's rows agree to its 0.1 px rounding).
MIRROR_TOLERANCE_PX = 1.0


def _check_mirrors(faces: Sequence[MuctFace], path, warn) -> None:
    """One warning line per ``ir`` face that is not the mirror of its ``i`` face (both kept:
    the mirror consistency measure would then compare two different annotations)."""
    by = {f.name: f for f in faces}
    for g in faces:
        if not g.info.mirrored:
            continue
        f = by.get("i" + g.name[2:])
        if f is None:
            continue
        m = mirror_face(f).landmarks
        same_gaps = np.array_equal(np.isnan(m), np.isnan(g.landmarks))
        err = float(np.nanmax(np.abs(m - g.landmarks))) if same_gaps else float("inf")
        if err > MIRROR_TOLERANCE_PX:
            what = "different points unavailable" if not same_gaps else f"up to {err:.1f} px apart"
            warn(f"{path}:{g.line}: {g.name} is not the mirror of {f.name} (line {f.line}): {what}")


def mirror_landmarks(landmarks, width: int = MUCT_IMAGE_SIZE[0]) -> np.ndarray:
    """The points of the left-right mirrored image (``width`` pixels wide) in the same point
    order: point ``k`` is ``x' = width − 1 − x`` of point ``MUCT68_MIRROR[k]`` (NaN stays NaN)."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape[-2:] != (_N_POINTS, 2):
        raise InputError(f"mirror_landmarks needs 68 MUCT points, got an array of shape {lm.shape}")
    out = lm[..., list(MUCT68_MIRROR), :].copy()
    out[..., 0] = (width - 1) - out[..., 0]
    return out


def mirror_face(face: MuctFace) -> MuctFace:
    """The face of the mirrored image: ``i…`` becomes ``ir…`` (and back), the points
    :func:`mirror_landmarks`; what the file's ``ir`` row of ``face`` is."""
    i = face.info
    name = ("i" + face.name[2:]) if i.mirrored else ("ir" + face.name[1:])
    lm = mirror_landmarks(face.landmarks)
    lm.setflags(write=False)
    return MuctFace(name, replace(i, mirrored=not i.mirrored), face.line, face.tag, lm)


def select_faces(faces: Iterable[MuctFace], subset: str = "all", n: int | None = None) -> list[MuctFace]:
    """The faces of ``subset`` (``all``, or ``frontal``: camera ``a``, not mirrored) ordered by
    subject, session, camera, original before mirror; the first ``n`` if given."""
    if subset not in MUCT_SUBSETS:
        raise InputError(f"subset must be one of {', '.join(MUCT_SUBSETS)}, got {subset!r}", param="subset")
    out = [f for f in faces if subset == "all" or (f.info.camera == "a" and not f.info.mirrored)]
    out.sort(key=lambda f: (*f.info.view, f.info.mirrored))
    return out if n is None else out[:n]


def paper_protocol_faces(faces: Iterable[MuctFace], n: int = PAPER_PROTOCOL_FACES) -> list[MuctFace]:
    """The paper's protocol: the first ``n`` subjects' camera-``a``, not mirrored face with all 68
    points, of their first session (deterministic, one per person; the paper does not say which)."""
    first: dict[int, MuctFace] = {}
    for f in faces:
        i = f.info
        if i.camera != "a" or i.mirrored or not f.available.all():
            continue
        cur = first.get(i.subject)
        if cur is None or (i.session, i.mark) < (cur.info.session, cur.info.mark):
            first[i.subject] = f
    return [first[s] for s in sorted(first)[:n]]
