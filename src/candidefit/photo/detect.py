"""Face and 68-point landmark detection in photos by dlib (:class:`DlibDetector`; the
``detect`` extra), and the choice of the faces to fit (:func:`select_faces`). How the
upsampling and the detection scale are chosen: docs/research/detectors.md.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from candidefit.errors import InputError
from candidefit.photo.imaging import _cv2, as_bgr

__all__ = ["dlib_settings", "Detection", "LandmarkDetector", "BoxLandmarker", "DlibDetector",
           "select_faces", "MIN_SCORE_DEFAULT", "SCORE_MARGIN", "select_by_overlap", "box_iou", "landmarks_box",
           "INSTALL_HINT", "AUTO_SMALL_IMAGE_SIDE", "SizedDetector", "PYRAMID_STEP", "AUTO_MIN_FACE_FRACTION",
           "SIZED_FACE_PX", "pyramid_levels"]

INSTALL_HINT = "pip install 'candidefit[detect]'"

#: In "auto" upsampling, images whose longer side is at most this many pixels get an
#: extra scan at a higher upsampling when the normal scans find no face.
AUTO_SMALL_IMAGE_SIDE = 1280

#: The scale step of dlib's detection pyramid (``pyramid_down<6>``: each level is 5/6 of the
#: previous one); a downscaled scan skips whole levels, so its scale is a power of this.
PYRAMID_STEP = 5.0 / 6.0

#: Smallest face box (px) the HOG detector finds at the default upsampling.
HOG_MIN_FACE_PX = 40.0

#: ``detect_scale="auto"`` keeps every face of at least this fraction of the longer side findable
#: (measured: docs/research/detectors.md).
AUTO_MIN_FACE_FRACTION = 1.0 / 24.0

#: :meth:`DlibDetector.detect_sized` keeps the face given at least this many pixels wide in the scan.
SIZED_FACE_PX = 100.0

#: Boxes of different scans overlapping more than this (IoU) are one face (the higher score kept).
NMS_IOU = 0.3

#: Detections scoring below this are not faces (``--min-score``; measured: docs/research/detectors.md).
MIN_SCORE_DEFAULT = 0.05

#: The default pick is the largest detection scoring within this of the best score.
SCORE_MARGIN = 1.0

#: The CNN scans no image whose shorter side, upsampled, is below this (its smallest face is ~40 px;
#: below ~10 px dlib's CNN breaks its heap: docs/research/detectors.md).
CNN_MIN_SIDE_PX = 32

_PREDICTOR_FILE = "shape_predictor_68_face_landmarks.dat"
_CNN_FILE = "mmod_human_face_detector.dat"


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected face: the box ``(x0, y0, x1, y1)`` and the landmarks ``(x, y)`` in pixels, in
    the order of ``scheme``, and the detector's score (dlib HOG: the SVM margin, > 0 detected at
    the default threshold; CNN: the MMOD score).
    """

    box: tuple[float, float, float, float]
    landmarks: np.ndarray = field(repr=False)
    scheme: str = "ibug68"
    confidence: float = 0.0

    def __post_init__(self):
        box = tuple(float(v) for v in np.asarray(self.box, dtype=float).reshape(-1))
        if len(box) != 4 or not np.all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
            raise InputError(f"a detection box must be finite (x0, y0, x1, y1) with x0<=x1, y0<=y1, got {self.box!r}")
        lm = np.array(self.landmarks, dtype=float)  # a private copy
        if lm.ndim != 2 or lm.shape[1] != 2:
            raise InputError(f"detection landmarks must have shape (N, 2), got {lm.shape}")
        if self.scheme == "ibug68" and lm.shape[0] != 68:
            raise InputError(f"'ibug68' landmarks must have 68 points, got {lm.shape[0]}")
        lm.setflags(write=False)
        object.__setattr__(self, "box", box)
        object.__setattr__(self, "landmarks", lm)
        object.__setattr__(self, "confidence", float(self.confidence))

    @property
    def area(self) -> float:
        """Box area in square pixels."""
        return (self.box[2] - self.box[0]) * (self.box[3] - self.box[1])


@runtime_checkable
class LandmarkDetector(Protocol):
    """Anything that finds faces and their landmarks in an image."""

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Detect faces in an ``HxWx3`` ``uint8`` BGR image; return them largest first."""
        ...


@runtime_checkable
class BoxLandmarker(Protocol):
    """A detector that can also place the landmarks of a face whose box is known, without
    scanning the image (the tracker's frames between detections, ``track --detect-every``)."""

    def landmarks_in(self, image: np.ndarray, box: Sequence[float]) -> Detection:
        """The face's landmarks inside ``box`` ``(x0, y0, x1, y1)`` of an ``HxWx3`` BGR image."""
        ...


# --------------------------------------------------------------------------- box helpers


def landmarks_box(landmarks: np.ndarray) -> np.ndarray:
    """Axis-aligned bounding box ``(x0, y0, x1, y1)`` of the finite points of ``landmarks`` (N, 2)."""
    pts = np.asarray(landmarks, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"landmarks must have shape (N, 2), got {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise InputError("landmarks have no finite point")
    return np.concatenate([pts.min(axis=0), pts.max(axis=0)])


def box_iou(boxes_a: ArrayLike, boxes_b: ArrayLike) -> np.ndarray:
    """Intersection over union (N, M) of every box of ``boxes_a`` (N, 4) with every box of ``boxes_b``
    (M, 4); 0 where a union is empty.

    >>> box_iou([[0, 0, 2, 2]], [[1, 0, 3, 2], [5, 5, 6, 6]]).round(3).tolist()
    [[0.333, 0.0]]
    """
    a = np.asarray(boxes_a, dtype=float).reshape(-1, 4)[:, None, :]
    b = np.asarray(boxes_b, dtype=float).reshape(-1, 4)[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def select_faces(detections: Sequence[Detection], min_score: float = MIN_SCORE_DEFAULT,
                 all_faces: bool = False, near: Sequence[float] | None = None) -> list[Detection]:
    """The faces to fit: detections scoring below ``min_score`` are dropped (a NaN score counts as
    ``min_score``); the pick is the largest box among those scoring at least ``best −``
    :data:`SCORE_MARGIN`; ``all_faces``: every kept detection, the pick first, then largest first.
    ``near``: the box of a tracked face; the pick is then the kept detection overlapping it most if
    their IoU is above :data:`NMS_IOU` (the same face).
    """
    if not math.isfinite(min_score):
        raise InputError(f"min_score must be a finite number, got {min_score}", param="min_score")
    score = {id(d): d.confidence if math.isfinite(d.confidence) else min_score for d in detections}  # NaN: no score
    kept = sorted((d for d in detections if score[id(d)] >= min_score), key=lambda d: -d.area)
    if not kept:
        return []
    best = max(score[id(d)] for d in kept)
    pick = next(d for d in kept if score[id(d)] >= best - SCORE_MARGIN)  # the largest such
    if near is not None:  # the box's two corners are the "landmarks" whose box it is
        pick = select_by_overlap(kept, np.reshape(np.asarray(near, dtype=float), (2, 2)), NMS_IOU) or pick
    return [pick] + [d for d in kept if d is not pick] if all_faces else [pick]


def select_by_overlap(
    detections: Sequence[Detection], reference_landmarks: np.ndarray, min_iou: float = 0.0
) -> Detection | None:
    """The detection whose box best overlaps (IoU above ``min_iou``) the bounding box of
    ``reference_landmarks`` (NaN rows ignored), or None.
    """
    if not detections:
        return None
    ref = landmarks_box(reference_landmarks)
    iou = box_iou(np.array([d.box for d in detections]), ref)[:, 0]
    best = int(np.argmax(iou))
    return detections[best] if iou[best] > min_iou else None


def _nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of the boxes kept by greedy non-maximum suppression, highest score first."""
    order = np.argsort(-scores, kind="stable")
    iou = box_iou(boxes, boxes)
    keep: list[int] = []
    suppressed = np.zeros(len(boxes), dtype=bool)
    for i in order:  # a handful of faces: the loop is over detections, not points
        if suppressed[i]:
            continue
        keep.append(int(i))
        suppressed |= iou[i] > iou_threshold
    return np.array(keep, dtype=int)


# --------------------------------------------------------------------------- dlib backend


def _model_file(name: str) -> Path:
    """Path of a model file of ``face-recognition-models`` (found without its helpers: they import
    ``pkg_resources``, which setuptools >= 81 no longer ships)."""
    try:
        spec = importlib.util.find_spec("face_recognition_models")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        raise InputError(f"landmark detection needs the package face-recognition-models: {INSTALL_HINT}")
    for folder in spec.submodule_search_locations:
        path = Path(folder) / "models" / name
        if path.is_file():
            return path
    raise InputError(f"model file {name} is missing from face-recognition-models; reinstall it: {INSTALL_HINT}")


def _import_dlib():
    try:
        import dlib  # noqa: PLC0415
    except ImportError as exc:
        raise InputError(f"landmark detection needs dlib ({exc}): {INSTALL_HINT}") from None
    return dlib


def _import_cv2():
    return _cv2("landmark detection", INSTALL_HINT)


@lru_cache(maxsize=4)
def _load_model(kind: str, path: str):
    """A dlib model object read from ``path`` once per process (the 68-point one takes ~0.7 s)."""
    return getattr(_import_dlib(), kind)(path)


def _to_rgb(image: np.ndarray) -> np.ndarray:
    """Contiguous RGB uint8 copy of a BGR, BGRA or grey image (:func:`~candidefit.photo.imaging.as_bgr`)."""
    cv2 = _import_cv2()
    return cv2.cvtColor(as_bgr(image, "an image"), cv2.COLOR_BGR2RGB)


@runtime_checkable
class SizedDetector(Protocol):
    """A detector that scans faster for a face whose size is known (the tracker's re-detection:
    the previous frame's face box)."""

    def detect_sized(self, image: np.ndarray, face_size: float) -> list[Detection]:
        """:meth:`LandmarkDetector.detect` for a face about ``face_size`` px wide (larger faces
        are found too)."""
        ...


def pyramid_levels(image_side: int, face_size: float | None = None) -> int:
    """The levels ``m`` of dlib's pyramid a scan skips (scale ``PYRAMID_STEP**m``): the most that keep
    every face of :data:`AUTO_MIN_FACE_FRACTION` of the image's longer side findable (the HOG
    detector finds faces of ``HOG_MIN_FACE_PX``), or with ``face_size`` that face at least
    :data:`SIZED_FACE_PX` wide; never negative.

    >>> pyramid_levels(640), pyramid_levels(2000)
    (0, 4)
    """
    ratio = float(face_size) / SIZED_FACE_PX if face_size is not None else \
        AUTO_MIN_FACE_FRACTION * float(image_side) / HOG_MIN_FACE_PX
    if not (math.isfinite(ratio) and ratio > 1.0):
        return 0
    return int(math.floor(math.log(ratio) / -math.log(PYRAMID_STEP) + 1e-9))


def dlib_settings(upsample: int | Sequence[int] | None = None,
                  detect_scale: str | float = "auto") -> tuple[tuple[int, ...] | None, str | float]:
    """The checked ``upsample`` levels (None: auto) and ``detect_scale`` of :class:`DlibDetector`,
    without dlib; InputError naming the ``param`` otherwise."""
    levels: tuple[Any, ...] | None = None
    if upsample is not None:
        # whatever a caller passed is checked below, so the items are Any until then; not a
        # scalar means a sequence (np.isscalar narrows only its True branch)
        levels = (upsample,) if np.isscalar(upsample) else tuple(cast(Sequence[int], upsample))
        if not levels or any(not float(u).is_integer() or not 0 <= int(u) <= 4 for u in levels):
            raise InputError(f"upsample must be an integer from 0 to 4 (or a list of them), got {upsample!r}",
                             param="upsample")
        levels = tuple(int(u) for u in levels)
    if detect_scale == "auto":
        return levels, detect_scale
    try:
        scale = float(detect_scale)
    except (TypeError, ValueError):
        scale = math.nan
    if isinstance(detect_scale, bool) or not 0.0 < scale <= 1.0:
        raise InputError(f"detect_scale must be 'auto' or a number in (0, 1], got {detect_scale!r}",
                         param="detect_scale")
    return levels, scale


class DlibDetector:
    """Faces by dlib's HOG (or, ``cnn``, MMOD CNN: more rotated faces, ~20x slower) detector, 68 iBUG
    landmarks by its shape predictor.

    ``upsample``: how many times the image is doubled before the scan (a sequence: one scan per
    level, merged; None: auto, docs/research/detectors.md); ``detect_scale``: the scale the face scan sees,
    ``'auto'`` or a number in (0, 1] rounded to a power of :data:`PYRAMID_STEP`. Loading the models
    takes about a second: build one detector and reuse it. ``last_timing``: the seconds the last
    call spent finding faces (``detection``) and placing their ``landmarks``.
    """

    name = "dlib"  # as make_detector calls it

    def __init__(self, upsample: int | Sequence[int] | None = None, cnn: bool = False,
                 detect_scale: str | float = "auto"):
        self.upsample, self.detect_scale = dlib_settings(upsample, detect_scale)
        self.cnn = bool(cnn)
        self._dlib = _import_dlib()
        self._predictor_path = _model_file(_PREDICTOR_FILE)
        self._cnn_path = _model_file(_CNN_FILE) if self.cnn else None

    def __repr__(self) -> str:
        return f"DlibDetector(upsample={self.upsample!r}, cnn={self.cnn}, detect_scale={self.detect_scale!r})"

    @cached_property
    def _predictor(self):
        return _load_model("shape_predictor", str(self._predictor_path))

    @cached_property
    def _face_detector(self):
        if self.cnn:
            return _load_model("cnn_face_detection_model_v1", str(self._cnn_path))
        return self._dlib.get_frontal_face_detector()

    def _scan(self, rgb: np.ndarray, level: int) -> tuple[np.ndarray, np.ndarray]:
        """Face boxes (K, 4) as (left, top, right, bottom) and scores (K,) of one scan."""
        if self.cnn:
            # dlib's CNN corrupts the heap on a scan smaller than its filters (it raises on some
            # sizes, writes out of bounds on others): such an image holds no face it could find
            found = [] if min(rgb.shape[:2]) * 2**level < CNN_MIN_SIDE_PX else self._face_detector(rgb, level)
            rects = [d.rect for d in found]
            scores = np.array([d.confidence for d in found], dtype=float)
            keep = scores > 0.0
        else:
            rects, scores, _ = self._face_detector.run(rgb, level, 0.0)
            scores = np.asarray(scores, dtype=float)
            keep = np.ones(len(rects), dtype=bool)
        boxes = np.array([[r.left(), r.top(), r.right(), r.bottom()] for r in rects], dtype=float).reshape(-1, 4)
        return boxes[keep], scores[keep]

    def _levels(self, shape: tuple[int, ...]) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Upsampling levels always scanned, and the fallback levels scanned only if nothing was found."""
        if self.upsample is not None:
            return self.upsample, ()
        small = max(shape[:2]) <= (640 if self.cnn else AUTO_SMALL_IMAGE_SIDE)
        base = (0,) if self.cnn else (0, 1)
        fallback = ((1,) if self.cnn else (2,)) if small else ()
        return base, fallback

    def _skipped_levels(self, shape: tuple[int, ...], face_size: float | None) -> int:
        """Pyramid levels the scan of an image of ``shape`` skips (the ``detect_scale`` rule)."""
        if self.detect_scale != "auto":
            return max(0, round(math.log(float(self.detect_scale)) / math.log(PYRAMID_STEP)))
        if self.cnn or self.upsample is not None:
            return 0
        return pyramid_levels(max(shape[:2]), face_size)

    def _scans(self, rgb: np.ndarray, levels: Sequence[int], skipped: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Scans at upsampling ``levels`` that skip the ``skipped`` largest levels of each pyramid, the
        boxes mapped back to ``rgb``'s pixels as dlib maps its own (docs/research/detectors.md)."""
        dlib = self._dlib
        down6, down2, rect = dlib.pyramid_down(6), dlib.pyramid_down(2), dlib.rectangle
        scans = []
        for lv in levels:
            img = rgb
            for _ in range(lv):  # pyramid_up, as dlib's detector upsamples
                up = down2.rect_up(rect(0, 0, img.shape[1] - 1, img.shape[0] - 1))
                img = dlib.resize_image(np.ascontiguousarray(img), up.bottom() + 1, up.right() + 1)
            for _ in range(skipped):
                img = down6(np.ascontiguousarray(img))
            boxes, scores = self._scan(np.ascontiguousarray(img), 0)
            mapped = []
            for b in boxes:
                r = down6.rect_up(rect(*(int(v) for v in b)), skipped)
                for _ in range(lv):
                    r = down2.rect_down(r)
                mapped.append((r.left(), r.top(), r.right(), r.bottom()))
            scans.append((np.array(mapped, dtype=float).reshape(-1, 4), scores))
        return scans

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Detect faces and their 68 landmarks in an ``HxWx3`` BGR image (grey, BGRA too), largest first."""
        return self._detect(image, None)

    def detect_sized(self, image: np.ndarray, face_size: float) -> list[Detection]:
        """:meth:`detect` for a face about ``face_size`` px wide: the scan goes as far down the pyramid as
        keeps it :data:`SIZED_FACE_PX` px wide (none found: the full-scale scan)."""
        if not (isinstance(face_size, (int, float, np.number)) and math.isfinite(face_size) and face_size > 0):
            raise InputError(f"face_size must be a positive number of pixels, got {face_size!r}", param="face_size")
        return self._detect(image, float(face_size))

    def _detect(self, image: np.ndarray, face_size: float | None) -> list[Detection]:
        t0 = time.perf_counter()
        rgb = _to_rgb(image)
        base, fallback = self._levels(rgb.shape)
        skipped = self._skipped_levels(rgb.shape, face_size)
        scans = self._scans(rgb, base, skipped) if skipped else []
        if not any(len(s) for _, s in scans):  # full scale (also when the downscaled scan found nothing)
            scans = [self._scan(rgb, lv) for lv in base]
            if fallback and not any(len(s) for _, s in scans):
                scans += [self._scan(rgb, lv) for lv in fallback]
        boxes = np.concatenate([b for b, _ in scans])
        scores = np.concatenate([s for _, s in scans])
        t1 = time.perf_counter()
        self.last_timing = {"detection": t1 - t0, "landmarks": 0.0}
        if len(boxes) == 0:
            return []
        if len(scans) > 1:
            keep = _nms(boxes, scores, NMS_IOU)
            boxes, scores = boxes[keep], scores[keep]
        dets = sorted((Detection(tuple(box), self._landmarks(rgb, box), "ibug68", float(score))
                       for box, score in zip(boxes, scores, strict=True)), key=lambda d: -d.area)
        self.last_timing = {"detection": t1 - t0, "landmarks": time.perf_counter() - t1}
        return dets

    def landmarks_in(self, image: np.ndarray, box: Sequence[float]) -> Detection:
        """The 68 landmarks of the face in ``box`` ``(x0, y0, x1, y1)`` by the shape predictor alone (no
        scan; ``confidence`` NaN): whether there is a face is the caller's to check."""
        t0 = time.perf_counter()
        b = np.asarray(box, dtype=float).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
            raise InputError(f"box must be finite (x0, y0, x1, y1) with x0 < x1 and y0 < y1, got {box!r}",
                             param="box")
        det = Detection(tuple(b), self._landmarks(_to_rgb(image), b), "ibug68", float("nan"))
        self.last_timing = {"detection": 0.0, "landmarks": time.perf_counter() - t0}
        return det

    def _landmarks(self, rgb: np.ndarray, box: Sequence[float] | np.ndarray) -> np.ndarray:
        """The shape predictor's 68 points (N, 2) of the face in ``box``."""
        shape = self._predictor(rgb, self._dlib.rectangle(*(round(float(v)) for v in box)))
        return np.array([(p.x, p.y) for p in shape.parts()], dtype=float)
