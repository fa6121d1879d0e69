"""OpenFace 2.0's per-frame CSV (FeatureExtraction) written from fitted faces: its names, order and
units for the columns CANDIDE-3 can fill (docs/formats.md, "OpenFace CSV"; how the AU columns are
made: docs/research/openface.md).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from candidefit.fit.checks import MAX_RMSE_RATIO, rms_radius
from candidefit.geometry.rotations import R_FRONTAL, rotation_from_euler
from candidefit.model.candide import CandideModel

if TYPE_CHECKING:
    from candidefit.photo.pipeline import FaceFit

__all__ = ["OPENFACE_AUS_R", "OPENFACE_AUS_C", "openface_header", "openface_columns", "openface_row", "openface_csv",
           "openface_euler", "openface_confidence", "au_measures", "au_intensities", "video_neutral",
           "with_video_neutral", "mm_per_unit", "AU_MEASURES",
           "BIOCULAR_WIDTH_MM"]

#: The AUs whose intensity (``AUxx_r``, 0-5) OpenFace 2.0 writes, in its order.
OPENFACE_AUS_R = (1, 2, 4, 5, 6, 7, 9, 10, 12, 14, 15, 17, 20, 23, 25, 26, 45)
#: The AUs whose presence (``AUxx_c``, 0/1) OpenFace 2.0 writes, in its order.
OPENFACE_AUS_C = (1, 2, 4, 5, 6, 7, 9, 10, 12, 14, 15, 17, 20, 23, 25, 26, 28, 45)
#: The mean adult's distance of the outer eye corners (ex-ex, biocular width, mm; Farkas 1994),
#: the size the millimetres of ``pose_T*`` assume for CANDIDE-3's mean face (its vertices 20, 53).
BIOCULAR_WIDTH_MM = 90.0
#: An AU's presence (``AUxx_c``): its intensity at least this (FACS "A", trace).
PRESENT_FROM = 1.0
#: A video's zero of each AU (:func:`video_neutral`): this percentile of its measure over the
#: frames, i.e. each AU is taken to be absent on at least a quarter of them (as OpenFace 2.0 shifts
#: each dynamic AU at a percentile of its own; the median read a clip that smiles and talks most
#: of the time as neutral: docs/research/openface.md).
NEUTRAL_PERCENTILE = 25.0

#: How each AU's intensity is measured on the fitted mesh (docs/research/openface.md): the mean
#: displacement by the expression (``A·a``, model units, model axes: x the face's left, y up)
#: along ``axis`` of the ``plus`` vertices minus that of the ``minus`` vertices, times ``sign``;
#: intensity 0 at ``neutral`` (the median over the 5,000 MUCT faces) and 5 at ``neutral + full``,
#: ``full`` the measure of the unit named for the AU at 1 (an id) or, for the AUs only FAP units
#: move, its 99th minus 50th percentile over MUCT (``docs/scripts/openface_scale.py``).
AU_MEASURES: dict[int, tuple[tuple[int, ...], tuple[int, ...], int, float, float, str | float]] = {
    1: ((17, 50), (), 1, 1.0, 0.0301, 0.0453),  # inner brow raised (FAP 31/32)
    2: ((15, 48), (), 1, 1.0, 0.0006, "AUV5"),  # outer brow raised
    4: ((16, 17, 18, 49, 50, 51), (), 1, -1.0, -0.0115, "AUV3"),  # brow lowered
    5: ((21, 54), (), 1, 1.0, 0.0047, "AUV10"),  # upper lid raised
    7: ((22, 55), (), 1, 1.0, 0.0021, "AUV7"),  # lower lid raised
    9: ((25, 26, 58, 59), (), 1, 1.0, 0.0102, "AUV8"),  # nose wings raised
    10: ((7,), (), 1, 1.0, 0.0261, "AUV0"),  # upper lip raised
    12: ((31, 64), (), 1, 1.0, 0.0129, 0.0350),  # lip corners raised (FAP 12/13, 59/60)
    15: ((31, 64), (), 1, -1.0, -0.0129, "AUV14"),  # lip corners lowered
    17: ((9,), (), 1, 1.0, -0.0351, 0.0515),  # chin raised (FAP 18)
    20: ((31,), (64,), 0, 1.0, -0.0352, "AUV2"),  # mouth widened
    23: ((7,), (8,), 1, -1.0, -0.0614, "AUV9"),  # lips pressed together (outer lip heights closer)
    25: ((87,), (40,), 1, 1.0, 0.0492, "AUV11"),  # lips parted (inner lips apart), 5 at the jaw drop's gap
    26: ((9, 10), (), 1, -1.0, 0.0201, "AUV11"),  # jaw lowered
    45: ((21, 54), (22, 55), 1, -1.0, -0.0026, "AUV6"),  # lid gap closed
}


def openface_header() -> list[str]:
    """Every column of OpenFace 2.0 FeatureExtraction's CSV, in its order (714 columns).

    >>> h = openface_header()
    >>> len(h), h[:5], h[-1]
    (714, ['frame', 'face_id', 'timestamp', 'confidence', 'success'], 'AU45_c')
    """
    eye = [f"eye_lmk_{c}_{i}" for c in "xyXYZ" for i in range(56)]
    gaze = [f"gaze_{e}_{c}" for e in (0, 1) for c in "xyz"] + ["gaze_angle_x", "gaze_angle_y"]
    pose = [f"pose_T{c}" for c in "xyz"] + [f"pose_R{c}" for c in "xyz"]
    pdm = ["p_scale", "p_rx", "p_ry", "p_rz", "p_tx", "p_ty"] + [f"p_{i}" for i in range(34)]
    return (["frame", "face_id", "timestamp", "confidence", "success"] + gaze + eye + pose
            + [f"{c}_{i}" for c in "xyXYZ" for i in range(68)] + pdm
            + [f"AU{a:02d}_r" for a in OPENFACE_AUS_R] + [f"AU{a:02d}_c" for a in OPENFACE_AUS_C])


def openface_columns(scheme: str) -> list[str]:
    """The columns written for faces of landmark ``scheme``: OpenFace 2.0's that CANDIDE-3 fills,
    in its order (the landmarks ``x_0`` … ``y_67`` only for ``ibug68``, OpenFace's own 68 points).

    >>> cols = openface_columns("mediapipe478")
    >>> cols[:11] + cols[-2:]
    ['frame', 'face_id', 'timestamp', 'confidence', 'success', 'pose_Tx', 'pose_Ty', 'pose_Tz', \
'pose_Rx', 'pose_Ry', 'pose_Rz', 'AU26_c', 'AU45_c']
    """
    aus = set(AU_MEASURES)
    keep = {"frame", "face_id", "timestamp", "confidence", "success", "pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx",
            "pose_Ry", "pose_Rz"} | {f"AU{a:02d}_{k}" for a in aus for k in "rc"}
    if scheme == "ibug68":
        keep |= {f"{c}_{i}" for c in "xy" for i in range(68)}
    return [c for c in openface_header() if c in keep]


def mm_per_unit(model: CandideModel) -> float:
    """Millimetres per model unit: :data:`BIOCULAR_WIDTH_MM` over the mean face's outer eye corners."""
    return BIOCULAR_WIDTH_MM / float(np.linalg.norm(model.vertices[20] - model.vertices[53]))


@functools.lru_cache(maxsize=4)
def _au_weights(model: CandideModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(W, neutral, full)``: each AU's measure ``W @ a`` (rows in :data:`AU_MEASURES` order), its
    value at 0 and its rise to 5."""
    n = model.n_vertices
    D = np.asarray(model.A, dtype=float).T.reshape(-1, n, 3)  # (K, N, 3): each unit's displacements
    rows, neutral, full = [], [], []
    for plus, minus, axis, sign, at0, at5 in AU_MEASURES.values():
        w = D[:, list(plus), axis].mean(axis=1) - (D[:, list(minus), axis].mean(axis=1) if minus else 0.0)
        rows.append(sign * w)
        neutral.append(at0)
        full.append(rows[-1][model.animation_unit_index(at5)] if isinstance(at5, str) else at5)
    return np.array(rows), np.array(neutral), np.array(full, dtype=float)


def au_measures(model: CandideModel, a: np.ndarray) -> np.ndarray:
    """The measures ``m`` of the AUs of :data:`AU_MEASURES` (in its order; model units) of actions
    ``a`` (K,), or of each row of ``a`` (F, K)."""
    return np.asarray(a, dtype=float) @ _au_weights(model)[0].T


def au_intensities(model: CandideModel, a: np.ndarray, neutral: np.ndarray | None = None) -> dict[int, float]:
    """OpenFace-scale intensities (0-5) of the AUs of :data:`AU_MEASURES` for actions ``a``
    (``5·(m − neutral)/full``, clipped; ``neutral`` default: the MUCT median of each measure).

    >>> from candidefit.model.lookup import load_model
    >>> m = load_model()
    >>> a = np.zeros(m.n_animation_units); a[m.animation_unit_index("AUV6")] = 0.5  # eyes half closed
    >>> r = au_intensities(m, a)
    >>> round(r[45], 2), r[26]  # 2.5 for the unit, 0.16 as MUCT's median lids are more open
    (2.66, 0.0)
    """
    _, muct, full = _au_weights(model)
    zero = muct if neutral is None else np.asarray(neutral, dtype=float)
    r = np.clip(5.0 * (au_measures(model, a) - zero) / full, 0.0, 5.0)
    return {au: float(v) for au, v in zip(AU_MEASURES, r, strict=True)}


def video_neutral(model: CandideModel, actions: Sequence[np.ndarray | None]) -> np.ndarray | None:
    """Each AU's zero in a video: the :data:`NEUTRAL_PERCENTILE` of its measure over the frames with
    a face (``actions`` per frame, None: no face), the person's own neutral, as OpenFace 2.0's
    offline correction of its dynamic models shifts each AU by the person's own level; None
    without a face.

    >>> from candidefit.model.lookup import load_model
    >>> m = load_model()
    >>> closed = np.zeros(m.n_animation_units); closed[m.animation_unit_index("AUV6")] = 0.5
    >>> zero = video_neutral(m, [np.zeros(m.n_animation_units)] * 3 + [closed, None])
    >>> round(au_intensities(m, closed, zero)[45], 2), au_intensities(m, np.zeros(m.n_animation_units), zero)[45]
    (2.5, 0.0)
    """
    found = [a for a in actions if a is not None]
    return np.percentile(au_measures(model, np.array(found)), NEUTRAL_PERCENTILE, axis=0) if found else None


def _set_aus(out: dict[str, Any], model: CandideModel, a: np.ndarray, neutral: np.ndarray | None) -> None:
    """The ``AUxx_r`` and ``AUxx_c`` columns of ``out`` for actions ``a`` (:func:`au_intensities`)."""
    for au, v in au_intensities(model, a, neutral).items():
        out[f"AU{au:02d}_r"] = v
        out[f"AU{au:02d}_c"] = int(v >= PRESENT_FROM)


def with_video_neutral(model: CandideModel, rows: Sequence[dict], actions: Sequence[np.ndarray | None]) -> list[dict]:
    """The OpenFace ``rows`` of a video's frames (:func:`openface_row`) with the AU columns of the
    frames' ``actions`` (None: no face) measured from the video's own neutral (:func:`video_neutral`)."""
    neutral = video_neutral(model, actions)
    out = [dict(r) for r in rows]
    for row, a in zip(out, actions, strict=True):
        if a is not None and row.get("success"):
            _set_aus(row, model, a, neutral)
    return out


def openface_euler(R: np.ndarray) -> tuple[float, float, float]:
    """``(pose_Rx, pose_Ry, pose_Rz)`` (radians) with ``R = R_x R_y R_z`` (OpenFace's convention).

    >>> openface_euler(np.eye(3))
    (0.0, 0.0, 0.0)
    """
    R = np.asarray(R, dtype=float)
    ry = math.asin(max(-1.0, min(1.0, float(R[0, 2]))))
    return float(math.atan2(-R[1, 2], R[2, 2])) + 0.0, ry + 0.0, float(math.atan2(-R[0, 1], R[0, 0])) + 0.0


def openface_confidence(face: FaceFit) -> float:
    """A 0-1 confidence: the fit's quality ``1 − rmse / (MAX_RMSE_RATIO · ρ)`` (0 at the limit of
    ``large_reprojection_error``, ``ρ`` the landmarks' RMS radius) times the detector's term: with
    dlib the logistic ``1 / (1 + e^−m)`` of its margin ``m``, with MediaPipe the full-range
    detector's score; 1 where there is no score (landmarks tracked in a box)."""
    r = face.result
    rho = rms_radius(r.mesh.landmarks)
    fit = 1.0 - r.diagnostics.reprojection_rmse_px / (MAX_RMSE_RATIO * rho) if rho > 0 else 0.0
    score = face.confidence
    det = 1.0
    if score is not None and math.isfinite(score):
        det = 1.0 / (1.0 + math.exp(-float(score))) if face.scheme.name == "ibug68" else float(score)
    value = fit * det
    return float(min(1.0, max(0.0, value))) if math.isfinite(value) else 0.0


def openface_row(model: CandideModel, columns: Sequence[str], frame: int, time_s: float, face: FaceFit | None,
                 face_id: int = 0, animation: np.ndarray | None = None) -> dict[str, Any]:
    """One OpenFace row (keyed by ``columns``, :func:`openface_columns`; numbers, written by
    :func:`openface_csv`): ``frame`` 1-based; a frame
    without a face, or a fit without a head pose, as OpenFace writes a failed frame (``success`` 0,
    every value 0); ``animation`` overrides the result's actions (smoothed)."""
    out: dict[str, Any] = dict.fromkeys(columns, 0)
    out.update(frame=int(frame) + 1, face_id=int(face_id), timestamp=round(float(time_s), 6))
    pose = None if face is None else face.result.pose
    if face is None or pose is None:
        out["confidence"] = 0.0
        return out
    R = rotation_from_euler(pose.yaw, pose.pitch, pose.roll) @ R_FRONTAL
    rx, ry, rz = openface_euler(R)
    tx, ty, tz = (float(v) * mm_per_unit(model) for v in pose.translation)
    out.update(confidence=openface_confidence(face), success=1, pose_Tx=tx, pose_Ty=ty, pose_Tz=tz, pose_Rx=rx,
               pose_Ry=ry, pose_Rz=rz)
    if "x_0" in out and face.scheme.name == "ibug68":
        for i, (x, y) in enumerate(np.asarray(face.landmarks, dtype=float)[:68]):
            out[f"x_{i}"], out[f"y_{i}"] = float(x), float(y)
    _set_aus(out, model, face.result.parameters.a if animation is None else animation, None)
    return out


def _decimals(column: str) -> int | None:
    """OpenFace's fixed decimals of a column (RecorderCSV), None for its integers."""
    if column in ("frame", "face_id", "success"):
        return None
    if column.startswith(("pose_T", "x_", "y_")) or column.endswith("_c"):
        return 1
    if column in ("confidence",) or column.endswith("_r"):
        return 2
    return 3  # timestamp, pose_R*


def openface_csv(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """The CSV text as OpenFace 2.0 writes it: ``", "`` between fields, its fixed decimals per column.

    >>> print(openface_csv([{"frame": 1, "face_id": 0, "timestamp": 0.0, "confidence": 0.876, "success": 1,
    ...                      "pose_Rx": 0.12345, "AU45_r": 1.5, "AU45_c": 1}],
    ...                    ["frame", "face_id", "timestamp", "confidence", "success", "pose_Rx", "AU45_r", "AU45_c"]))
    frame, face_id, timestamp, confidence, success, pose_Rx, AU45_r, AU45_c
    1, 0, 0.000, 0.88, 1, 0.123, 1.50, 1.0
    <BLANKLINE>
    """
    digits = [_decimals(c) for c in columns]
    lines = [", ".join(columns)]
    for row in rows:
        lines.append(", ".join(str(int(row[c])) if d is None else f"{float(row[c]):.{d}f}"
                               for c, d in zip(columns, digits, strict=True)))
    return "\n".join(lines) + "\n"

