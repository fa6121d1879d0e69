"""Photos end to end: detect faces (or take given landmarks), fit CANDIDE-3 to each
(:func:`fit_image`); writing is :mod:`candidefit.photo.outputs`, videos
:mod:`candidefit.photo.tracking`."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import FitOptions, merge_options
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import LandmarkScheme, count_hint, get_scheme
from candidefit.io.landmarks import read_landmarks
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.photo.detect import MIN_SCORE_DEFAULT, SizedDetector, landmarks_box, select_faces
from candidefit.photo.imaging import as_bgr, read_image
from candidefit.util.files import DEFAULT_MAX_PIXELS
from candidefit.util.jsonable import to_jsonable
from candidefit.util.paths import stored_path

if TYPE_CHECKING:
    from candidefit.photo.warmstart import WarmStart

__all__ = ["FaceFit", "FaceSearch", "FrameStart", "ImageFit", "fit_image"]


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class FaceFit:
    """One fitted face of an image: the result, all landmarks of ``scheme`` (pixels; a
    :class:`LandmarkScheme`, or a scheme name or CSV path read by :func:`get_scheme`), the face
    box ``(x0, y0, x1, y1)``, the detector's score (None for given landmarks), the seconds per
    stage (None where not run separately) and the ``source``: ``'detector'``, ``'landmarks'``
    (given) or ``'tracker'`` (placed in the previous video frame's box)."""

    result: FitResult
    landmarks: np.ndarray = field(repr=False)
    scheme: LandmarkScheme
    box: tuple[float, float, float, float]
    confidence: float | None
    timing: dict
    source: str = "detector"

    def __post_init__(self):
        object.__setattr__(self, "scheme", get_scheme(self.scheme))  # the scheme itself, not its name: a
        # custom CSV scheme is fitted again (tracking's cold refit, one person's views) by what it is

    def to_dict(self) -> dict[str, Any]:
        """``FitResult.to_dict()`` plus ``box``, ``confidence``, ``scheme``, ``source``,
        ``all_landmarks`` and ``timing``."""
        d = self.result.to_dict()
        d.update(to_jsonable({
            "box": list(self.box),
            "confidence": self.confidence,
            "scheme": self.scheme.name,
            "source": self.source,
            "all_landmarks": self.landmarks,
            "timing": self.timing,
        }))
        return d


#: A photo whose shorter side is below this holds no face a detector finds (the smallest dlib finds,
#: upsampled twice, is about 20 px; MediaPipe's likewise).
SMALLEST_FACE_PX = 20


@dataclass(frozen=True, eq=False)
class ImageFit:
    """The faces fitted in one image: the image file (None for an array), the BGR image (None
    when only a size was given), ``(width, height)``, the faces (the pick first, then largest
    first), how many the detector found (None: landmarks given), the seconds per stage and the
    warnings of reading the image."""

    source: str | None
    image: np.ndarray | None = field(repr=False)
    image_size: tuple[int, int]
    faces: tuple[FaceFit, ...]
    n_detected: int | None
    timing: dict
    warnings: tuple[str, ...] = ()

    def no_face_reason(self) -> str:
        """Why no face was found, as it follows "no face found": the faces below ``min_score``, a
        photo too small for any face (:data:`SMALLEST_FACE_PX`), or "" (nothing to say).

        >>> ImageFit(None, None, (12, 9), (), 0, {}).no_face_reason()
        ' (the photo is 12x9 px: too small for the smallest face a detector finds, 20 px)'
        """
        if self.n_detected:
            return f" scoring at least min_score ({self.n_detected} below it: try a lower min_score)"
        w, h = self.image_size
        if min(w, h) < SMALLEST_FACE_PX:
            return (f" (the photo is {w}x{h} px: too small for the smallest face a detector finds, "
                    f"{SMALLEST_FACE_PX} px)")
        return ""

    def to_dict(self) -> dict[str, Any]:
        """The per-image JSON object: ``image``, ``image_size``, ``n_detected``, ``faces``, ``timing``
        (and the ``warnings`` of reading the image, if any)."""
        return to_jsonable({
            "image": self.source,
            "image_size": list(self.image_size),
            "n_detected": self.n_detected,
            "faces": [f.to_dict() for f in self.faces],
            "timing": self.timing,
            **({"warnings": list(self.warnings)} if self.warnings else {}),
        })


# --------------------------------------------------------------------------- fitting photos


def _float_box(box) -> tuple[float, float, float, float]:
    """A box ``(x0, y0, x1, y1)`` as four floats."""
    x0, y0, x1, y1 = box
    return float(x0), float(y0), float(x1), float(y1)


def _image_and_size(image, image_size, have_landmarks: bool, max_pixels: int | None
                    ) -> tuple[np.ndarray | None, str | None, tuple[int, int], tuple[str, ...]]:
    """:func:`fit_image`'s picture (or None), its stored path, its size and the warnings of reading it."""
    if isinstance(image, (str, Path)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            img = read_image(image, max_pixels)
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return img, stored_path(image), (int(img.shape[1]), int(img.shape[0])), tuple(str(w.message) for w in caught)
    if image is not None:
        img = as_bgr(image, "an image")
        return img, None, (int(img.shape[1]), int(img.shape[0])), ()
    if image_size is None or not have_landmarks:
        raise InputError("without an image, give landmarks and image_size (width, height)", param="image_size")
    size = (int(image_size[0]), int(image_size[1]))
    if size[0] <= 0 or size[1] <= 0:
        raise InputError(f"image_size must be positive, got {size[0]} x {size[1]}", param="image_size")
    return None, None, size, ()


def _given_landmarks(landmarks, scheme: str | LandmarkScheme,
                     model: CandideModel) -> tuple[np.ndarray, LandmarkScheme, float]:
    """The given landmarks of one face (a file or an array), their scheme, and the seconds taken."""
    t = time.perf_counter()
    lm = read_landmarks(landmarks) if isinstance(landmarks, (str, Path)) else np.asarray(landmarks, dtype=float)
    sch = scheme if isinstance(scheme, LandmarkScheme) else get_scheme(scheme, model)
    if lm.ndim != 2 or lm.shape[1] != 2 or lm.shape[0] != sch.n_points:
        where = str(landmarks) if isinstance(landmarks, (str, Path)) else None
        hint = count_hint(lm.shape[0], sch) if lm.ndim == 2 else ""
        raise InputError(f"{lm.shape[0] if lm.ndim == 2 else lm.shape} landmarks given, the scheme "
                         f"{sch.name!r} has {sch.n_points} points{hint}", where)
    return lm, sch, time.perf_counter() - t


def checked_detector(detector):
    """``detector`` if None or an object with a ``detect(image)`` method; else InputError (a name
    such as ``'dlib'`` is not a detector: build it once with ``make_detector``)."""
    if detector is None or callable(getattr(detector, "detect", None)):
        return detector
    call = f"make_detector({detector!r})" if isinstance(detector, str) else "make_detector('dlib')"
    raise InputError(f"detector must be a detector object such as {call} of candidefit.photo.detectors (a "
                     f"detect(image) method), got {detector!r}", param="detector")


def _detected_faces(img, detector, model: CandideModel, timing: dict, search: FaceSearch,
                    start: FrameStart) -> tuple[list, int]:
    """The faces the detector finds and :func:`candidefit.photo.detect.select_faces` keeps, as
    :func:`fit_image` lists them, and how many it found; sets the stage seconds in ``timing``."""
    if detector is None:
        raise InputError("no detector and no landmarks: pass detector= (candidefit.photo.detectors.make_detector()) "
                         "or landmarks=", param="detector")
    t = time.perf_counter()
    sized = start.face_size is not None and isinstance(detector, SizedDetector)
    dets = list(detector.detect_sized(img, start.face_size) if sized else detector.detect(img))
    timing["detection"] = time.perf_counter() - t
    chosen = select_faces(dets, MIN_SCORE_DEFAULT if search.min_score is None else search.min_score,
                          search.all_faces, near=start.near)
    det_timing = getattr(detector, "last_timing", None) or {}
    if det_timing.get("landmarks") is not None:  # the backend timed its two stages
        timing["detection"], timing["landmarks"] = det_timing["detection"], det_timing["landmarks"]
    found = [(np.asarray(d.landmarks, dtype=float), get_scheme(d.scheme, model), d.box, d.confidence, "detector",
              {"detection": det_timing.get("detection", timing["detection"]), "landmarks": det_timing.get("landmarks")})
             for d in chosen]
    return found, len(dets)


@dataclass(frozen=True)
class FaceSearch:
    """Which faces :func:`fit_image` fits: every face scoring at least ``min_score`` (default
    :data:`~candidefit.photo.detect.MIN_SCORE_DEFAULT`) with ``all_faces``, else the pick of
    :func:`candidefit.photo.detect.select_faces`; an image file of more than ``max_pixels`` pixels
    is refused before it is decoded (0 or None: no limit).

    >>> FaceSearch(all_faces=True).min_score is None
    True
    """

    all_faces: bool = False
    min_score: float | None = None
    max_pixels: int | None = DEFAULT_MAX_PIXELS


@dataclass(frozen=True)
class FrameStart:
    """What a fit of one of many images (a video's frames) takes from the others: the warm start
    of the first face, the shape held fixed, the expected face width in pixels (a
    :class:`~candidefit.photo.detect.SizedDetector` scans for it faster), the model's
    :class:`Fitters` (set up once) and the box of the face tracked so far (``near`` of
    :func:`~candidefit.photo.detect.select_faces`)."""

    initial: FitResult | WarmStart | None = None
    fixed_shape: np.ndarray | None = None
    face_size: float | None = None
    fitters: Fitters | None = None
    near: tuple[float, float, float, float] | None = None


def fit_image(
    image,
    detector=None,
    *,
    landmarks=None,
    scheme: str | LandmarkScheme = "ibug68",
    model: CandideModel | None = None,
    options: FitOptions | None = None,
    image_size: tuple[int, int] | None = None,
    search: FaceSearch | None = None,
    start: FrameStart | None = None,
    **fit_kwargs,
) -> ImageFit:
    """Detect the faces of an image (or take given landmarks) and fit CANDIDE-3 to each.

    ``image``: a file or an ``HxWx3`` uint8 BGR array, None only with ``landmarks`` and
    ``image_size`` ``(width, height)``; ``detector`` is needed unless ``landmarks`` (one face in
    ``scheme`` order: a file or an array) are given; ``fit_kwargs`` (``method=``, ...) override
    ``options``. ``faces`` is empty when no face was found. InputError for an unreadable image, bad
    landmarks or options, a detector that is not one, or neither detector nor landmarks.
    """
    t0 = time.perf_counter()
    checked_detector(detector)
    model = given_model(model)
    opts = merge_options(options, fit_kwargs)
    search = search if search is not None else FaceSearch()
    start = start if start is not None else FrameStart()
    fitters = start.fitters if start.fitters is not None and start.fitters.model is model else Fitters(model)
    timing: dict[str, float | None] = {"read": 0.0, "detection": None, "landmarks": None, "fit": 0.0}
    img, source, size, warned = _image_and_size(image, image_size, landmarks is not None, search.max_pixels)
    timing["read"] = time.perf_counter() - t0
    n_detected: int | None = None  # None: no detection ran
    if landmarks is not None:
        lm, sch, timing["landmarks"] = _given_landmarks(landmarks, scheme, model)
        found = [(lm, sch, landmarks_box(lm), None, "landmarks",
                  {"detection": None, "landmarks": timing["landmarks"]})]
    else:
        found, n_detected = _detected_faces(img, detector, model, timing, search, start)
    faces, fit_total = [], 0.0
    for k, (lm, sch, box, conf, src, t_stage) in enumerate(found):  # one iteration per face
        t = time.perf_counter()
        res = fitters.fit_landmarks(lm, scheme=sch, options=opts, image_size=size,
                                    initial=start.initial if k == 0 else None, fixed_shape=start.fixed_shape)
        t_fit = time.perf_counter() - t
        fit_total += t_fit
        faces.append(FaceFit(res, lm, sch, _float_box(box), conf, {**t_stage, "fit": t_fit}, src))
    timing["fit"], timing["total"] = fit_total, time.perf_counter() - t0
    return ImageFit(source, img, size, tuple(faces), n_detected, timing, warned)
