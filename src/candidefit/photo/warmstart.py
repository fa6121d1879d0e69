"""Fitting a video's frames one after another (docs/tracking.md): the warm start
(:func:`warm_start_point`), its guard (:class:`WarmStartGuard`), the re-detection policy
(:class:`RedetectionPolicy`), one tracked frame (:func:`fit_tracked_frame`) and the one focal
length of a pinhole track (:func:`held_focal`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from candidefit.errors import InputError, whole_number
from candidefit.fit.checks import focal_bounds, rms_radius
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import FitOptions
from candidefit.fit.person import BAD_VIEW_CODES
from candidefit.fit.result import FitParameters, FitResult
from candidefit.model.candide import CandideModel
from candidefit.photo.detect import landmarks_box
from candidefit.photo.pipeline import FaceFit, FaceSearch, FrameStart, ImageFit, _float_box, fit_image

__all__ = ["ExponentialSmoother", "WarmStart", "WarmStartGuard", "RedetectionPolicy", "DETECT_EVERY_DEFAULT",
           "lost_gap", "LOST_SCANS", "warm_start_point", "camera_scale", "fit_tracked_frame", "WARM_START_LEAK",
           "WARM_ITERATIONS", "warm_options", "FOCAL_FRAMES", "FOCAL_LOOKAHEAD", "needs_focal", "plausible_focal",
           "held_focal"]


class ExponentialSmoother:
    """Causal exponential smoothing ``y_t = α·x_t + (1 − α)·y_{t−1}``, α in (0, 1] (1: none);
    an entry NaN so far starts at its first value; ``reset()`` after a frame without a face.

    >>> s = ExponentialSmoother(0.5)
    >>> s(np.array([2.0, np.nan])), s(np.array([0.0, 4.0]))
    (array([ 2., nan]), array([1., 4.]))
    """

    def __init__(self, alpha: float):
        if not (0.0 < alpha <= 1.0):
            raise InputError(f"smooth must be in (0, 1], got {alpha}", param="smooth")
        self.alpha = float(alpha)
        self.state: np.ndarray | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.state is None:
            self.state = x.copy()
        else:
            self.state = np.where(np.isnan(self.state), x, self.alpha * x + (1.0 - self.alpha) * self.state)
        return self.state.copy()

    def reset(self) -> None:
        self.state = None


#: ``track --detect-every``: frames from one face detection to the next while the face is
#: tracked (measured on a 1280×1024 clip, docs/tracking.md "Detecting every N frames").
DETECT_EVERY_DEFAULT = 30


#: Fraction ``κ`` of the anchor's action parameters dropped from a warm start (``a₀ = (1 − κ)·a``,
#: :func:`warm_start_point`; 0.3: docs/research/unit_semantics.md "Blinks").
WARM_START_LEAK = 0.3


#: Outer iterations of every warm-started fit, with no ``tol`` stop (why: docs/tracking.md; why 5:
#: docs/research/unit_semantics.md "Blinks").
WARM_ITERATIONS = 5


def warm_options(options: FitOptions) -> FitOptions:
    """The options of a warm-started fit: :data:`WARM_ITERATIONS` outer iterations (at most
    ``options.max_iterations``), stopping early only when the cost no longer falls."""
    return replace(options, tol=0.0, max_iterations=min(options.max_iterations, WARM_ITERATIONS))


def _ran_its_iterations(fit: ImageFit) -> ImageFit:
    """A warm fit that ran its :data:`WARM_ITERATIONS` as planned: converged, no ``not_converged`` warning."""
    if not fit.faces or fit.faces[0].result.diagnostics.converged or not fit.faces[0].result.finite:
        return fit
    r = fit.faces[0].result
    r = replace(r, diagnostics=replace(r.diagnostics, converged=True),
                warnings=tuple(w for w in r.warnings if w.code != "not_converged"))
    return replace(fit, faces=(replace(fit.faces[0], result=r), *fit.faces[1:]))


@dataclass(frozen=True)
class WarmStart:
    """The ``initial`` of a warm-started fit: shape and action parameters, no camera (estimated
    afresh by the DLT)."""

    parameters: FitParameters
    camera: None = None


def warm_start_point(previous: FitResult, leak: float = WARM_START_LEAK) -> WarmStart:
    """The warm start of the next frame: actions ``a₀ = (1 − κ)·a_prev`` (``κ`` = ``leak`` in [0, 1]),
    neutral shape, no camera (re-estimated every frame; why: docs/tracking.md).
    """
    if not 0.0 <= leak <= 1.0:
        raise InputError(f"warm-start leak must be in [0, 1], got {leak}")
    p = previous.parameters
    return WarmStart(replace(p, s=np.zeros_like(np.asarray(p.s, dtype=float)),
                             a=(1.0 - float(leak)) * np.asarray(p.a, dtype=float)))


def _relative_error(face: FaceFit) -> float | None:
    """The fit's reprojection error over the landmarks' RMS radius ``ρ`` (None: not finite or ``ρ`` 0)."""
    r = face.result
    rho, rmse = rms_radius(r.mesh.landmarks), r.diagnostics.reprojection_rmse_px
    return rmse / rho if rho > 0 and math.isfinite(rmse) else None


#: A frame's relative error is unusual above ``ERROR_FACTOR`` × the median of the last
#: :data:`HISTORY` accepted frames' + ``ERROR_SLACK``; a warm fit's camera scale must lie within
#: ``SCALE_FACTOR`` of theirs (docs/tracking.md).
ERROR_FACTOR, ERROR_SLACK, SCALE_FACTOR, HISTORY = 2.0, 0.01, 1.5, 10


def _unusual(value: float, history: deque) -> bool:
    """``value`` above ``ERROR_FACTOR`` × the median of ``history`` + ``ERROR_SLACK`` (never with no history)."""
    return bool(history) and value > ERROR_FACTOR * float(np.median(history)) + ERROR_SLACK


def camera_scale(result: FitResult) -> float | None:
    """Pixels per model unit at the face, ``f / t_z`` of the pose camera (None without one, or behind it)."""
    cam = None if result.pose is None else result.pose.camera
    if cam is None or not (math.isfinite(cam.t[2]) and cam.t[2] > 0):
        return None
    return float(cam.focal_length / cam.t[2])


class WarmStartGuard:
    """Accepts a warm-started fit only if it is finite and in front of the camera, its error
    ``rmse / ρ`` not unusual (:data:`ERROR_FACTOR`), its camera scale within :data:`SCALE_FACTOR`
    of the accepted frames', and its mesh inside the face box widened by its size on every side
    (docs/tracking.md). ``anchor``: the last cold fit, whose actions the warm start starts from.
    """

    def __init__(self) -> None:
        self._errors: deque[float] = deque(maxlen=HISTORY)
        self._scales: deque[float] = deque(maxlen=HISTORY)
        self.anchor: FitResult | None = None

    def reset(self) -> None:
        """Forget the accepted frames and the anchor (a new shot, or a frame without a face)."""
        self._errors.clear()
        self._scales.clear()
        self.anchor = None

    def record(self, face: FaceFit) -> None:
        """Remember an accepted frame's relative error and camera scale."""
        err, scale = _relative_error(face), camera_scale(face.result)
        if err is not None:
            self._errors.append(err)
        if scale is not None:
            self._scales.append(scale)

    def rejection(self, face: FaceFit) -> str | None:
        """Why the warm-started ``face`` is not accepted (``'not finite'``, ``'fit error'``, ``'camera
        scale'``, ``'mesh outside the face box'``), or None."""
        r = face.result
        verts = r.camera.project(r.mesh.v_hat)
        scale = camera_scale(r)
        if not (np.all(np.isfinite(verts)) and math.isfinite(r.diagnostics.reprojection_rmse_px)) or scale is None:
            return "not finite"
        rho = rms_radius(r.mesh.landmarks)
        if _unusual(r.diagnostics.reprojection_rmse_px / max(rho, 1e-12), self._errors):
            return "fit error"
        if self._scales:
            ratio = scale / float(np.median(self._scales))
            if not (1.0 / SCALE_FACTOR <= ratio <= SCALE_FACTOR):
                return "camera scale"
        lo, hi = np.array(face.box[:2]), np.array(face.box[2:])
        margin = hi - lo  # the box widened by its size on every side
        if np.any(verts < lo - margin) or np.any(verts > hi + margin):
            return "mesh outside the face box"
        return None


#: The redetection policy's box content: ``PATCH`` pixels square, correlating at least ``MIN_SIMILARITY``
#: with the previous frame's; the box is held still while it would move by at most ``HOLD`` widths.
PATCH, MIN_SIMILARITY, HOLD = 24, 0.5, 0.02


def _patch(image: np.ndarray, box: Sequence[float], size: int = PATCH) -> np.ndarray | None:
    """The grey content of ``box`` resized to ``size``×``size``, zero mean and unit norm (None
    if the box is empty or flat)."""
    import cv2

    h, w = image.shape[:2]
    x0, y0, x1, y1 = (round(float(v)) for v in box)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    crop = image[y0:y1, x0:x1]
    grey = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if crop.ndim == 3 else crop
    p = cv2.resize(grey, (size, size), interpolation=cv2.INTER_AREA).astype(float).ravel()
    p -= p.mean()
    norm = float(np.linalg.norm(p))
    return p / norm if norm > 1e-9 else None


#: While no face is found: the first ``LOST_SCANS`` frames are scanned, then the gaps between
#: scans double from 2 up to :func:`lost_gap` frames (docs/tracking.md "Frames without a face").
LOST_SCANS, LOST_GAP_MAX, LOST_GAP_S = 4, 8, 0.25


def lost_gap(every: int, fps: float | None) -> int:
    """The widest gap (frames) between scans while no face is found: :data:`LOST_GAP_MAX`, at most
    :data:`LOST_GAP_S` seconds at ``fps`` (None or not positive: unknown) and at most ``every``.

    >>> lost_gap(30, 30.0), lost_gap(30, 10.0), lost_gap(1, 30.0), lost_gap(30, None)
    (8, 2, 1, 8)
    """
    cap = LOST_GAP_MAX
    if fps is not None and math.isfinite(fps) and fps > 0:
        cap = min(cap, max(1, round(LOST_GAP_S * fps)))
    return max(1, min(cap, every))


class RedetectionPolicy:
    """When :func:`~candidefit.photo.tracking.track_video` runs the face detector: no face in the
    previous frame (backing off while none is found, :meth:`scan_due`), ``every`` frames since the
    last detection, the box leaving the frame, its grey content correlating below
    :data:`MIN_SIMILARITY` with the previous frame's, or a tracked fit that is suspect
    (:meth:`lost`). Otherwise the landmarks are placed in the previous landmarks' box, held still
    while it would move by at most :data:`HOLD` widths (docs/tracking.md). ``fps``: the video's
    frame rate (None: unknown), for :func:`lost_gap`.
    """

    def __init__(self, every: int = DETECT_EVERY_DEFAULT, fps: float | None = None):
        self.every = whole_number(every, "detect_every")
        self.fps = fps
        self.max_gap = lost_gap(self.every, fps)
        self._misses, self._next_scan = 0, 0  # scans in a row that found no face; the next frame scanned
        self.reset()

    def scan_due(self, index: int) -> bool:
        """Whether frame ``index`` is looked at: always while a face is tracked; while none is
        found, the first :data:`LOST_SCANS` frames, then gaps of 2, 4, ... up to ``max_gap``."""
        return self.box is not None or index >= self._next_scan

    def _missed(self, index: int) -> None:
        """Frame ``index`` was scanned and no face found: schedule the next scan."""
        self._misses += 1
        gap = 1 if self._misses < LOST_SCANS else 2 ** (self._misses - LOST_SCANS + 1)
        self._next_scan = index + min(gap, self.max_gap)

    def reset(self) -> None:
        """Forget the face (the next frame is detected)."""
        self._last_detection: int | None = None
        #: the face's box in the last frame with a face (None after a frame without a face)
        self.box: tuple[float, float, float, float] | None = None
        self._relation: np.ndarray | None = None
        self._reference: np.ndarray | None = None
        self._motion = np.zeros(4)  # the box's last move between frames with a face (px)
        self._errors: deque[float] = deque(maxlen=HISTORY)

    def tracking_box(self, index: int, image: np.ndarray) -> tuple[tuple[float, float, float, float] | None,
                                                                    str | None]:
        """The box to place frame ``index``'s landmarks in (None: detect it), and why the face is lost
        (``'box leaving the frame'``, ``'box content changed'``; None when tracked or detection is due)."""
        if self.box is None or self._last_detection is None or index - self._last_detection >= self.every:
            return None, None
        h, w = image.shape[:2]
        ahead = _float_box(np.asarray(self.box) + self._motion)  # moving on as it last moved
        for box in dict.fromkeys((self.box, ahead)):  # still first; the same box once
            x0, y0, x1, y1 = box
            if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
                return None, "box leaving the frame"
            now = _patch(image, box)
            if now is not None and self._reference is not None and float(now @ self._reference) >= MIN_SIMILARITY:
                return box, None
        return None, "box content changed"

    def lost(self, face: FaceFit | None, rejected: str | None) -> str | None:
        """Why a tracked frame's fit is not trusted (``'no face'``, ``'warm start rejected'``, ``'fit
        error'``, ``'not finite'``), or None; ``rejected`` is the guard's reason."""
        if face is None:
            return "no face"
        if rejected is not None:
            return "warm start rejected"
        err = _relative_error(face)
        if err is None:
            return "not finite"
        if _unusual(err, self._errors):
            return "fit error"
        return None

    def record(self, index: int, image: np.ndarray, face: FaceFit | None, detected: bool) -> None:
        """Remember frame ``index``'s face (None: none); ``detected`` frames set the box-to-landmarks relation."""
        if face is None:
            if detected:
                self._missed(index)
            self.reset()
            return
        self._misses, self._next_scan = 0, 0
        before = self.box
        if detected or self._relation is None:
            lb = landmarks_box(face.landmarks)
            size = np.maximum(lb[2:] - lb[:2], 1e-9)
            self._last_detection = index
            self._relation = (np.asarray(face.box, dtype=float) - np.tile(lb[:2], 2)) / np.tile(size, 2)
            self.box = _float_box(face.box)
        else:
            box = np.asarray(self.face_box(face.landmarks))
            if self.box is None or np.abs(box - self.box).max() > HOLD * (self.box[2] - self.box[0]):
                self.box = _float_box(box)
        self._motion = np.zeros(4) if before is None else np.asarray(self.box) - np.asarray(before)
        self._reference = _patch(image, self.box)
        err = _relative_error(face)
        if err is not None:
            self._errors.append(err)

    @property
    def face_size(self) -> float | None:
        """Width (px) of the face's box in the last frame with a face (what its re-detection scans
        for); None after a frame without a face."""
        return None if self.box is None else float(self.box[2] - self.box[0])

    def face_box(self, landmarks: np.ndarray) -> tuple[float, float, float, float]:
        """The box of a tracked face: its landmarks' box mapped as the last detection's box sat around its landmarks."""
        lb = landmarks_box(landmarks)
        if self._relation is None:
            return _float_box(lb)
        size = np.maximum(lb[2:] - lb[:2], 1e-9)
        return _float_box(np.tile(lb[:2], 2) + self._relation * np.tile(size, 2))


def _refit_cold(fit: ImageFit, model: CandideModel, options: FitOptions,
                fixed_shape: np.ndarray | None, fitters: Fitters) -> ImageFit:
    """The image's first face fitted again from the neutral model (same landmarks, no detection)."""
    face = fit.faces[0]
    t = time.perf_counter()
    res = fitters.fit_landmarks(face.landmarks, scheme=face.scheme, options=options,
                                image_size=fit.image_size, fixed_shape=fixed_shape)
    t_fit = time.perf_counter() - t
    cold = replace(face, result=res, timing={**face.timing, "fit": face.timing["fit"] + t_fit})
    return replace(fit, faces=(cold, *fit.faces[1:]),
                   timing={**fit.timing, "fit": fit.timing["fit"] + t_fit})


def _fit_in_box(frame, detector, box: Sequence[float], model: CandideModel, options: FitOptions,
                start: FrameStart) -> ImageFit:
    """Fit the face whose box is known: landmarks by ``detector.landmarks_in``, no detection."""
    t0 = time.perf_counter()
    det = detector.landmarks_in(frame, box)
    t_lm = (getattr(detector, "last_timing", None) or {}).get("landmarks", time.perf_counter() - t0)
    fit = fit_image(frame, None, landmarks=det.landmarks, scheme=det.scheme, model=model, options=options,
                    start=start)
    face = replace(fit.faces[0], box=_float_box(det.box), confidence=None, source="tracker",
                   timing={**fit.faces[0].timing, "detection": None, "landmarks": t_lm})
    return replace(fit, faces=(face,), timing={**fit.timing, "detection": None, "landmarks": t_lm,
                                               "total": fit.timing["total"] + t_lm})


def fit_tracked_frame(frame, detector, model: CandideModel, options: FitOptions, previous: FitResult | None,
                      guard: WarmStartGuard, start: FrameStart | None = None, *, min_score: float | None = None,
                      box: Sequence[float] | None = None) -> tuple[ImageFit, bool, str | None]:
    """Detect and fit one video frame: ``(fit, warm, rejected)``, warm-started from ``previous`` (None:
    cold; the guard's ``anchor`` when it has one) unless ``guard`` rejects it (then fitted cold,
    ``rejected`` its reason; a cold fit becomes the anchor).

    ``start``: the fixed shape, the expected face size and the Fitters; ``box``: track instead of
    detecting, the landmarks placed in this box by ``detector.landmarks_in`` (``source`` ``'tracker'``).
    """
    start = start if start is not None else FrameStart()
    fitters = start.fitters if start.fitters is not None and start.fitters.model is model else Fitters(model)
    if previous is not None and guard.anchor is not None:
        previous = guard.anchor
    start = replace(start, initial=warm_start_point(previous) if previous is not None else None, fitters=fitters)
    opts = warm_options(options) if start.initial is not None else options
    if box is None:
        fit = fit_image(frame, detector, model=model, options=opts, search=FaceSearch(min_score=min_score),
                        start=start)
    else:
        fit = _fit_in_box(frame, detector, box, model, opts, start)
    if not fit.faces or start.initial is None:
        if fit.faces:
            guard.anchor = fit.faces[0].result
        return fit, False, None
    fit = _ran_its_iterations(fit)
    reason = guard.rejection(fit.faces[0])
    if reason is None:
        return fit, True, None
    cold = _refit_cold(fit, model, options, start.fixed_shape, fitters)
    guard.anchor = cold.faces[0].result
    return cold, False, reason


#: A pinhole track without ``focal_length``: frames are read ahead and fitted (cold, each with its
#: own shape) until ``FOCAL_FRAMES`` fits are plausible (:func:`plausible_focal`) or
#: ``FOCAL_LOOKAHEAD`` frames were read, and the median of their focal lengths is held for every
#: frame (docs/tracking.md "One focal length").
FOCAL_FRAMES, FOCAL_LOOKAHEAD = 5, 30


def needs_focal(options: FitOptions) -> bool:
    """Whether a track with ``options`` estimates the focal length itself: a pinhole camera without ``focal_length``."""
    return options.camera_kind == "pinhole" and options.focal_length is None


def plausible_focal(face: FaceFit) -> bool:
    """Whether a cold fit's focal length counts: none of its warnings ``camera_degenerate`` (e.g. at
    a bound), ``large_reprojection_error`` or ``non_finite``."""
    return not any(w.code in BAD_VIEW_CODES for w in face.result.warnings)


def held_focal(faces: Sequence[tuple[int, FaceFit]],
               image_size: tuple[int, int]) -> tuple[float, list[int], str | None]:
    """The focal length (px) a pinhole track holds, from its first frames' cold fits ``faces``
    (frame index, face): the median of the estimates of the :func:`plausible_focal` fits (all of
    them when none is), the frames it came from, and a warning when the value lies at a bound of
    the plausible range (:func:`~candidefit.fit.checks.focal_bounds` of ``image_size``) or every
    fit was implausible. InputError when no face has a finite focal length.

    >>> held_focal([], (640, 360))
    Traceback (most recent call last):
    ...
    candidefit.errors.InputError: held_focal needs at least one fitted face
    """
    focal = [(k, float(getattr(f.result.camera, "focal_length", math.nan))) for k, f in faces]
    focal = [(k, v) for k, v in focal if math.isfinite(v) and v > 0]
    if not focal:
        raise InputError("held_focal needs at least one fitted face")
    good = {k for k, f in faces if plausible_focal(f)}
    used = [(k, v) for k, v in focal if k in good] or focal
    value = float(np.median([v for _, v in used]))
    lo, hi = focal_bounds(image_size, np.zeros((1, 2)))
    frames = [k for k, _ in used]
    where = f"frame{'s' * (len(frames) > 1)} {', '.join(map(str, frames))}"
    if not lo * (1 + 1e-6) < value < hi * (1 - 1e-6):
        why = f"lies at a bound of the plausible range [{lo:.4g}, {hi:.4g}] px"
    elif not good:
        why = "comes from fits that are all implausible (camera_degenerate or a large error)"
    else:
        return value, frames, None
    return value, frames, (f"the focal length held for the whole track, {value:.5g} px (the median of {where}), "
                           f"{why}: the feature points do not determine it; give focal_length")
