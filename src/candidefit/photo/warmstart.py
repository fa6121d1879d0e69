"""Fitting the frames of a video one after another: the warm start from the previous frame's fit
(:func:`warm_start_point`), its guard (:class:`WarmStartGuard`), the re-detection policy
(:class:`RedetectionPolicy`) and the fit of one tracked frame (:func:`fit_tracked_frame`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import FitOptions
from candidefit.fit.result import FitParameters, FitResult
from candidefit.fit.schemes import get_scheme
from candidefit.model.candide import CandideModel
from candidefit.photo.pipeline import FaceFit, ImageFit, _float_box, _landmarks_box, fit_image

__all__ = [
    "ExponentialSmoother",
    "WarmStart",
    "WarmStartGuard",
    "RedetectionPolicy",
    "DETECT_EVERY_DEFAULT",
    "warm_start_point",
    "camera_scale",
    "fit_tracked_frame",
    "WARM_START_LEAK",
]


class ExponentialSmoother:
    """Causal exponential smoothing of a parameter vector, ``y_t = α·x_t + (1 − α)·y_{t−1}``.

    Parameters
    ----------
    alpha : float
        In (0, 1]; 1 is no smoothing. ``reset()`` after a frame without a face.
    """

    def __init__(self, alpha: float):
        if not (0.0 < alpha <= 1.0):
            raise InputError(f"smooth must be in (0, 1], got {alpha}", param="smooth")
        self.alpha = float(alpha)
        self.state: np.ndarray | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        self.state = x.copy() if self.state is None else self.alpha * x + (1.0 - self.alpha) * self.state
        return self.state.copy()

    def reset(self) -> None:
        self.state = None


#: ``track --detect-every``: frames from one face detection to the next while the face is
#: tracked (measured on a 1280×1024 clip, docs/tracking.md "Detecting every N frames").
DETECT_EVERY_DEFAULT = 30


#: Fraction ``κ`` of the previous frame's action parameters dropped from a warm start
#: (``a₀ = (1 − κ)·a_prev``); see :func:`warm_start_point`.
WARM_START_LEAK = 0.1


@dataclass(frozen=True)
class WarmStart:
    """The starting point of a warm-started fit (read by :func:`candidefit.fit.fitting.fit_landmarks`
    as its ``initial``): shape and action parameters, no camera (so the camera is estimated
    afresh by the DLT from the model at these parameters)."""

    parameters: FitParameters
    camera: None = None


def warm_start_point(previous: FitResult, leak: float = WARM_START_LEAK) -> WarmStart:
    """The warm start of the next frame: actions ``a₀ = (1 − κ)·a_prev``, neutral shape, no camera.

    Why not the previous camera and parameters as they are: the fit stops early (``tol``, see
    docs/estimator.md) in a flat valley where the projective camera's 11 degrees of freedom and
    the shape/action units trade off. Started from the previous result, every frame continues
    that descent by an iteration or two, and over a video the camera walks down the valley
    (pitch drift, focal length collapse, finally an exploded mesh). Re-estimating the camera by
    the DLT every frame anchors the pose; the leak ``κ`` bounds the drift of the parameters
    (a step δ per frame settles at ``|Δp| ≈ δ/κ`` instead of growing). The shape starts neutral:
    until the video's shape is fixed (:func:`~candidefit.photo.tracking.track_video`), each
    frame estimates its own, as a cold fit does, so that their median pools independent estimates; afterwards the fixed
    shape replaces it.

    Parameters
    ----------
    previous : FitResult
        The previous frame's fit.
    leak : float
        ``κ`` in [0, 1]; 0 keeps the parameters, 1 is a cold start.

    Returns
    -------
    WarmStart
    """
    if not 0.0 <= leak <= 1.0:
        raise InputError(f"warm-start leak must be in [0, 1], got {leak}")
    p = previous.parameters
    return WarmStart(replace(p, s=np.zeros_like(np.asarray(p.s, dtype=float)),
                             a=(1.0 - float(leak)) * np.asarray(p.a, dtype=float)))


def _feature_radius(points: np.ndarray) -> float:
    """RMS distance of the feature points from their centroid (pixels)."""
    return float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1))))


def camera_scale(result: FitResult) -> float | None:
    """Pixels per model unit at the face, ``f / t_z`` of the (pinhole) pose camera.

    None when the fit has no pose camera or the face is not in front of the camera.
    """
    cam = None if result.pose is None else result.pose.camera
    if cam is None or not (math.isfinite(cam.t[2]) and cam.t[2] > 0):
        return None
    return float(cam.focal_length / cam.t[2])


class WarmStartGuard:
    """Decides whether a warm-started fit is as good as a cold fit would be, by cheap tests.

    A warm start is accepted only if all of these hold (else the frame is refitted cold):

    1. everything is finite and the face is in front of the camera;
    2. the fit error relative to the face size, ``rmse / ρ`` (ρ the feature points' RMS radius),
       is at most ``error_factor`` times the median of the last ``history`` accepted frames
       (plus ``error_slack``);
    3. the camera scale (:func:`camera_scale`) is within a factor ``scale_factor`` of the
       median of the last accepted frames;
    4. every projected mesh vertex lies inside the face box widened by ``box_margin`` box
       sizes on each side.

    Parameters
    ----------
    error_factor, error_slack, scale_factor, box_margin : float
    history : int
        Accepted frames remembered (:meth:`record`); :meth:`reset` after a frame without a face.
    """

    def __init__(self, error_factor: float = 2.0, error_slack: float = 0.01, scale_factor: float = 1.5,
                 box_margin: float = 1.0, history: int = 10):
        self.error_factor, self.error_slack = float(error_factor), float(error_slack)
        self.scale_factor, self.box_margin, self.history = float(scale_factor), float(box_margin), int(history)
        self._errors: list[float] = []
        self._scales: list[float] = []

    def reset(self) -> None:
        """Forget the accepted frames (a new shot, or a frame without a face)."""
        self._errors.clear()
        self._scales.clear()

    def record(self, face: FaceFit) -> None:
        """Remember an accepted frame's relative error and camera scale."""
        r = face.result
        rho = _feature_radius(r.mesh.landmarks)
        scale = camera_scale(r)
        if rho > 0 and math.isfinite(r.diagnostics.reprojection_rmse_px):
            self._errors = (self._errors + [r.diagnostics.reprojection_rmse_px / rho])[-self.history:]
        if scale is not None:
            self._scales = (self._scales + [scale])[-self.history:]

    def rejection(self, face: FaceFit) -> str | None:
        """Why the warm-started ``face`` is not accepted, or None if it is.

        Returns
        -------
        str or None
            ``'not finite'``, ``'fit error'``, ``'camera scale'`` or ``'mesh outside the face box'``.
        """
        r = face.result
        verts = r.camera.project(r.mesh.v_hat)
        scale = camera_scale(r)
        if not (np.all(np.isfinite(verts)) and math.isfinite(r.diagnostics.reprojection_rmse_px)) or scale is None:
            return "not finite"
        rho = _feature_radius(r.mesh.landmarks)
        if self._errors and r.diagnostics.reprojection_rmse_px / max(rho, 1e-12) > \
                self.error_factor * float(np.median(self._errors)) + self.error_slack:
            return "fit error"
        if self._scales:
            ratio = scale / float(np.median(self._scales))
            if not (1.0 / self.scale_factor <= ratio <= self.scale_factor):
                return "camera scale"
        x0, y0, x1, y1 = face.box
        mx, my = self.box_margin * (x1 - x0), self.box_margin * (y1 - y0)
        if np.any(verts[:, 0] < x0 - mx) or np.any(verts[:, 0] > x1 + mx) or \
                np.any(verts[:, 1] < y0 - my) or np.any(verts[:, 1] > y1 + my):
            return "mesh outside the face box"
        return None


def _patch(image: np.ndarray, box: Sequence[float], size: int) -> np.ndarray | None:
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


class RedetectionPolicy:
    """When :func:`~candidefit.photo.tracking.track_video` runs the face detector, and where it
    looks for the face otherwise.

    A frame is detected (scanned for faces) when

    1. no face was found or tracked in the previous frame (also the first frame);
    2. ``every`` frames have passed since the last detection (``every = 1``: every frame);
    3. the box from the previous frame's landmarks leaves the frame;
    4. the content of that box changed: the normalised cross-correlation of its grey content
       (``patch`` × ``patch`` pixels) with the previous frame's is below ``min_similarity``
       (a face that jumped; the shape predictor would put a face into any box).

    Otherwise the box is the previous landmarks' bounding box mapped as the last detection's
    box sat around its landmarks (so the shape predictor sees a box like the detector's), and
    only the landmarks are placed in it (the face's box in the table is that of its own
    landmarks, :meth:`face_box`). A box that would move by at most ``hold`` box widths
    stays where it is (dlib's landmarks are whole pixels: a box moving by a pixel back and
    forth on a still face would make them, and the pose, jitter). A tracked frame whose fit is suspect (:meth:`lost`:
    relative fit error ``rmse / ρ`` above ``error_factor`` × the median of the last ``history``
    frames plus ``error_slack``, or the warm start rejected) is detected again at once.

    Parameters
    ----------
    every : int
        Frames from one detection to the next (>= 1).
    min_similarity, error_factor, error_slack, hold : float
    history, patch : int
    """

    def __init__(self, every: int = DETECT_EVERY_DEFAULT, min_similarity: float = 0.5, error_factor: float = 2.0,
                 error_slack: float = 0.01, history: int = 10, patch: int = 24, hold: float = 0.02):
        if isinstance(every, bool) or not float(every).is_integer() or int(every) < 1:
            raise InputError(f"detect_every must be an integer of at least 1, got {every!r}", param="detect_every")
        self.every, self.min_similarity = int(every), float(min_similarity)
        self.error_factor, self.error_slack = float(error_factor), float(error_slack)
        self.history, self.patch, self.hold = int(history), int(patch), float(hold)
        self.reset()

    def reset(self) -> None:
        """Forget the face (the next frame is detected)."""
        self._last_detection: int | None = None
        self._box: tuple[float, float, float, float] | None = None
        self._relation: np.ndarray | None = None
        self._reference: np.ndarray | None = None
        self._errors: list[float] = []

    def tracking_box(self, index: int, image: np.ndarray) -> tuple[tuple[float, float, float, float] | None,
                                                                    str | None]:
        """Where to place the landmarks of frame ``index``, or why to detect it.

        Parameters
        ----------
        index : int
            Frame index.
        image : ndarray
            The frame (``HxWx3`` BGR).

        Returns
        -------
        box : tuple of 4 float or None
            The face box to place the landmarks in; None: detect the frame.
        lost : str or None
            Why the face is taken to be lost (the frame is then detected ahead of the
            schedule): ``'box leaving the frame'`` or ``'box content changed'``; None when the
            frame is tracked or its detection is due (no face before, or ``every`` frames
            since the last detection).
        """
        if self._box is None or self._last_detection is None or index - self._last_detection >= self.every:
            return None, None
        h, w = image.shape[:2]
        x0, y0, x1, y1 = self._box
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None, "box leaving the frame"
        now = _patch(image, self._box, self.patch)
        if now is None or self._reference is None or float(now @ self._reference) < self.min_similarity:
            return None, "box content changed"
        return self._box, None

    def lost(self, face: FaceFit | None, rejected: str | None) -> str | None:
        """Why a tracked frame's fit is not trusted (it is then detected), or None.

        Parameters
        ----------
        face : FaceFit or None
            The tracked frame's face.
        rejected : str or None
            The :class:`WarmStartGuard`'s reason, when it rejected the warm start.

        Returns
        -------
        str or None
            ``'no face'``, ``'warm start rejected'``, ``'fit error'``, ``'not finite'`` or None.
        """
        if face is None:
            return "no face"
        if rejected is not None:
            return "warm start rejected"
        err = self._relative_error(face)
        if err is None:
            return "not finite"
        if self._errors and err > self.error_factor * float(np.median(self._errors)) + self.error_slack:
            return "fit error"
        return None

    def record(self, index: int, image: np.ndarray, face: FaceFit | None, detected: bool) -> None:
        """Remember frame ``index``'s face: its box for the next frame, the box's content, its error.

        Parameters
        ----------
        index : int
        image : ndarray
        face : FaceFit or None
            None: no face (the next frame is detected).
        detected : bool
            Whether the frame was detected (its box then sets the box-to-landmarks relation).
        """
        if face is None:
            self.reset()
            return
        if detected or self._relation is None:
            lb = np.asarray(_landmarks_box(face.landmarks), dtype=float)
            size = np.maximum(lb[2:] - lb[:2], 1e-9)
            self._last_detection = index
            self._relation = (np.asarray(face.box, dtype=float) - np.tile(lb[:2], 2)) / np.tile(size, 2)
            self._box = _float_box(face.box)
        else:
            box = np.asarray(self.face_box(face.landmarks))
            if self._box is None or np.abs(box - self._box).max() > self.hold * (self._box[2] - self._box[0]):
                self._box = _float_box(box)
        self._reference = _patch(image, self._box, self.patch)
        err = self._relative_error(face)
        if err is not None:
            self._errors = (self._errors + [err])[-self.history:]

    @property
    def face_size(self) -> float | None:
        """Width (px) of the face's box in the last frame with a face (the size its re-detection
        scans for, :meth:`candidefit.photo.detect.DlibDetector.detect_sized`); None after a frame
        without a face."""
        return None if self._box is None else float(self._box[2] - self._box[0])

    def face_box(self, landmarks: np.ndarray) -> tuple[float, float, float, float]:
        """The box of a tracked face: the landmarks' bounding box mapped as the last detection's
        box sat around its landmarks (the landmarks' own box before any detection).

        Parameters
        ----------
        landmarks : ndarray, shape (N, 2)

        Returns
        -------
        tuple of 4 float
            ``(x0, y0, x1, y1)``.
        """
        lb = np.asarray(_landmarks_box(landmarks), dtype=float)
        if self._relation is None:
            return _float_box(lb)
        size = np.maximum(lb[2:] - lb[:2], 1e-9)
        return _float_box(np.tile(lb[:2], 2) + self._relation * np.tile(size, 2))

    @staticmethod
    def _relative_error(face: FaceFit) -> float | None:
        r = face.result
        rho = _feature_radius(r.mesh.landmarks)
        if not (rho > 0 and math.isfinite(r.diagnostics.reprojection_rmse_px)):
            return None
        return r.diagnostics.reprojection_rmse_px / rho


def _refit_cold(fit: ImageFit, model: CandideModel, options: FitOptions,
                fixed_shape: np.ndarray | None, fitters: Fitters | None = None) -> ImageFit:
    """The image's first face fitted again from the neutral model (same landmarks, no detection)."""
    face = fit.faces[0]
    t = time.perf_counter()
    fitters = fitters if fitters is not None and fitters.model is model else Fitters(model)
    res = fitters.fit_landmarks(face.landmarks, scheme=get_scheme(face.scheme, model), options=options,
                                image_size=fit.image_size, fixed_shape=fixed_shape)
    t_fit = time.perf_counter() - t
    cold = replace(face, result=res, timing={**face.timing, "fit": face.timing["fit"] + t_fit})
    return replace(fit, faces=(cold, *fit.faces[1:]),
                   timing={**fit.timing, "fit": fit.timing["fit"] + t_fit})


def _fit_in_box(frame, detector, box: Sequence[float], model: CandideModel, options: FitOptions,
                start: WarmStart | None, fixed_shape: np.ndarray | None, fitters: Fitters) -> ImageFit:
    """Fit the face whose box is known: landmarks by ``detector.landmarks_in``, no detection."""
    t0 = time.perf_counter()
    det = detector.landmarks_in(frame, box)
    t_lm = time.perf_counter() - t0
    det_timing = getattr(detector, "last_timing", None) or {}
    t_lm = det_timing.get("landmarks", t_lm)
    fit = fit_image(frame, None, landmarks=det.landmarks, scheme=det.scheme, model=model, options=options,
                    initial=start, fixed_shape=fixed_shape, fitters=fitters)
    face = replace(fit.faces[0], box=_float_box(det.box), confidence=None, source="tracker",
                   timing={**fit.faces[0].timing, "detection": None, "landmarks": t_lm})
    return replace(fit, faces=(face,), timing={**fit.timing, "detection": None, "landmarks": t_lm,
                                               "total": fit.timing["total"] + t_lm})


def fit_tracked_frame(frame, detector, model: CandideModel, options: FitOptions,
                      previous: FitResult | None, guard: WarmStartGuard | None,
                      fixed_shape: np.ndarray | None = None,
                      leak: float = WARM_START_LEAK,
                      min_score: float | None = None,
                      fitters: Fitters | None = None,
                      box: Sequence[float] | None = None,
                      face_size: float | None = None) -> tuple[ImageFit, bool, str | None]:
    """Detect and fit one video frame, warm-started from ``previous`` when the guard accepts it.

    Parameters
    ----------
    frame : ndarray
        ``HxWx3`` BGR frame.
    detector, model, options
        As for :func:`fit_image`.
    previous : FitResult or None
        The previous frame's fit (None: fit cold).
    guard : WarmStartGuard or None
        Tests the warm-started fit (None: accept it untested).
    fixed_shape : ndarray (14,), optional
    leak : float
        See :func:`warm_start_point`.
    min_score, fitters : optional
        As for :func:`fit_image`.
    box : sequence of 4 float, optional
        Track instead of detecting: the face is in this box ``(x0, y0, x1, y1)`` and only its
        landmarks are placed, by ``detector.landmarks_in`` (a
        :class:`candidefit.photo.detect.BoxLandmarker`); the face's ``box`` is this box, its
        ``confidence`` None and its ``source`` ``'tracker'``.
    face_size : float, optional
        When detecting: the expected face width (:func:`fit_image`).

    Returns
    -------
    fit : ImageFit
    warm : bool
        Whether the first face's result is the warm-started fit.
    rejected : str or None
        The guard's reason when a warm start was rejected (the frame was then fitted cold).
    """
    start = warm_start_point(previous, leak) if previous is not None else None
    fitters = fitters if fitters is not None and fitters.model is model else Fitters(model)
    if box is None:
        fit = fit_image(frame, detector, model=model, options=options, initial=start, fixed_shape=fixed_shape,
                        min_score=min_score, fitters=fitters, face_size=face_size)
    else:
        fit = _fit_in_box(frame, detector, box, model, options, start, fixed_shape, fitters)
    if not fit.faces:
        return fit, False, None
    if start is None:
        return fit, False, None
    reason = guard.rejection(fit.faces[0]) if guard is not None else None
    if reason is None:
        return fit, True, None
    return _refit_cold(fit, model, options, fixed_shape, fitters), False, reason


