"""Sanity checks of a fit: the warnings a :class:`~candidefit.fit.result.FitResult` may carry.

A fit that ran is not necessarily a face (random points, landmarks in the wrong order, a camera
that degenerated): each problem becomes one :class:`FitWarning`, ``"code: message"`` with a code
of :data:`WARNING_CODES` (:func:`fit_checks` when the fit ends, :func:`plausibility_checks`,
:func:`pose_checks` on its head pose). The thresholds were measured on the default evaluation
(docs/estimator.md, "Sanity checks").
"""

from __future__ import annotations

import math
import warnings
from contextlib import contextmanager
from typing import TYPE_CHECKING

import numpy as np

from candidefit.util.words import counted

if TYPE_CHECKING:
    from candidefit.fit.procedures import FitState

__all__ = ["WARNING_CODES", "FitWarning", "OUTSIDE_MARGIN", "MAX_RMSE_RATIO", "MIN_FACE_RADIUS_PX", "FOCAL_RANGE",
           "MAX_YAW_DEG", "SHAPE_UNIT_MAX", "ACTION_UNIT_MAX", "OUTLIER_Z", "OUTLIER_RADIUS_RATIO",
           "MAX_POSE_ANISOTROPY", "EDGE_MARGIN_PX", "rms_radius", "centred_points", "numeric_warnings", "fit_checks",
           "image_checks", "pose_checks",
           "plausibility_checks", "fold_checks", "unit_checks", "outlier_checks", "focal_bounds", "finite_values",
           "FOV_RANGE_DEG", "focal_checks"]

#: Every warning code, with what it means. A result's ``warnings`` hold only these codes.
WARNING_CODES: dict[str, str] = {
    "not_converged": "the fit stopped after max_iterations outer iterations without meeting the tolerance",
    "non_finite": "a value of the result (camera, parameters, projected points, error) is NaN or "
                  "infinite; converged is False and finite is False",
    "numerical_warning": "NumPy/SciPy reported an overflow, a division by zero or an invalid value "
                         "during the fit or the head-pose estimate (their messages are given)",
    "landmarks_outside_image": "feature points lie outside the image by more than 10% of its larger side",
    "face_at_edge": "feature points off the face outline touch the image border: the frame clips the face, "
                    "so the head pose may be wrong",
    "large_reprojection_error": "the RMS reprojection error exceeds 25% of the feature points' RMS "
                                "radius: the model does not explain the points (not a face, or a bad "
                                "detection)",
    "camera_degenerate": "the fitted camera is implausible: feature points at or behind it, or a "
                         "pinhole focal length outside [0.1, 30]·max(width, height), or stopped at that bound",
    "negative_scale": "the linear solve of Eq. 5 (methods A, A6) gave a negative scale, a mirrored face: "
                      "its camera was turned 180° in the image plane (the same projection) and refined",
    "no_head_pose": "no head pose could be estimated (the reason is given); pose is None",
    "face_turned_away": "the head pose's |yaw| exceeds 90°: the face looks away from the camera "
                        "(mirrored or misordered landmarks?)",
    "mesh_folded": "triangles of the fitted mesh turned by more than 90° (e_flip > 0): the mesh folds "
                   "(the count is given)",
    "extreme_units": "shape or action parameters beyond their plausible range (|s| > 4, |a| > 2; the "
                     "units are named)",
    "outlier_landmark": "a feature point lies far from where the mean face puts it, relative to the "
                        "others (robust z-score; the landmark is named): a misplaced point?",
    "small_face": "the feature points' RMS radius is below 7 px (an iBUG inter-ocular distance of "
                  "about 10 px): a pixel of landmark error turns the pose and units far",
    "implausible_focal_length": "the given focal length is a horizontal field of view outside [1°, 170°] "
                                "for the image (FOV_RANGE_DEG): not in pixels? (a camera other than pinhole "
                                "does not use it)",
    "pose_unreliable": "no rigid turn of the fitted face explains the feature points: they need a 2D "
                       "stretch of more than 20% in one direction (the pose's anisotropy > 1.2); the head "
                       "pose may be off by more than 10°",
}

#: How far (fraction of the image's larger side) a feature point may lie outside the image.
OUTSIDE_MARGIN = 0.10
#: A feature point off the face outline (not a contour point) closer than this to the image border, in
#: pixels, marks a face the frame clips (measured: docs/research/figures.md, "Sanity checks").
EDGE_MARGIN_PX = 1.0
#: Largest RMS reprojection error, as a fraction of the feature points' RMS radius (the thresholds'
#: measurements: docs/research/figures.md, "Sanity checks" and "Plausibility warnings").
MAX_RMSE_RATIO = 0.25
#: Smallest RMS radius (pixels) of the feature points of a face the fit can say much about: an
#: iBUG inter-ocular distance of about 10 px.
MIN_FACE_RADIUS_PX = 7.0
#: Plausible pinhole focal lengths, in units of the image's larger side (fields of view of
#: about 2° to 160°); the pinhole fit keeps the estimated focal length inside.
FOCAL_RANGE = (0.1, 30.0)
#: Plausible horizontal fields of view of a given focal length, degrees: 1° is a 2,000 mm lens on a
#: 35 mm camera, 170° a fisheye lens, which no pinhole describes; ``f = (W/2)/tan(FOV/2)`` gives
#: 0.044 to 57 image widths W (:func:`focal_checks`).
FOV_RANGE_DEG = (1.0, 170.0)
#: Largest plausible |yaw| of the head pose, degrees.
MAX_YAW_DEG = 90.0
#: Plausible ranges of the units, ``|s_j| <= SHAPE_UNIT_MAX`` and ``|a_j| <= ACTION_UNIT_MAX``.
SHAPE_UNIT_MAX = 4.0
ACTION_UNIT_MAX = 2.0
#: A feature point is an outlier when its residual under the best affine camera of the mean face
#: has a robust z-score (median, 1.4826·MAD of all residuals) above OUTLIER_Z and exceeds
#: OUTLIER_RADIUS_RATIO of the feature points' RMS radius.
OUTLIER_Z = 10.0
OUTLIER_RADIUS_RATIO = 0.5
#: Fewest feature points for the outlier check (the MAD of fewer says little).
OUTLIER_MIN_POINTS = 10
#: Largest anisotropy ``σ₁/σ₂`` of the head pose's affine camera
#: (:mod:`candidefit.geometry.head_pose`) of a reliable pose (docs/estimator.md, "Head pose").
MAX_POSE_ANISOTROPY = 1.2


class FitWarning(str):
    """One warning of a fit: the string ``"code: message"`` (``code`` a key of :data:`WARNING_CODES`).

    >>> w = FitWarning("mesh_folded", "2 triangles folded")
    >>> w, w.code, w.message
    ('mesh_folded: 2 triangles folded', 'mesh_folded', '2 triangles folded')
    """

    def __new__(cls, code: str, message: str):
        if code not in WARNING_CODES:
            raise ValueError(f"unknown warning code {code!r}")
        return super().__new__(cls, f"{code}: {message}")

    def __getnewargs__(self):  # pickling: rebuild from (code, message)
        return (self.code, self.message)

    @property
    def code(self) -> str:
        """The stable short code (a key of :data:`WARNING_CODES`)."""
        return str.split(self, ": ", 1)[0]

    @property
    def message(self) -> str:
        """The explanation, without the code."""
        return str.split(self, ": ", 1)[1]


def rms_radius(points: np.ndarray, centred: np.ndarray | None = None) -> float:
    """RMS distance of points (M, 2) from their centroid, ``sqrt(mean ‖f − f̄‖²)`` (scaled
    first, so that tiny or huge coordinates neither underflow nor overflow); ``centred``:
    ``points − f̄`` (:func:`centred_points`), when the caller has it already."""
    n = len(points)
    d = centred if centred is not None else centred_points(points)
    m = float(np.abs(d).max(initial=0.0))
    if not m > 0:
        return 0.0 if m == 0 else math.nan
    d = d / m
    return m * float(math.sqrt(float(np.add.reduce(np.add.reduce(d * d, axis=1))) / n))


def centred_points(points: np.ndarray) -> np.ndarray:
    """``points − mean(points, axis=0)`` (the mean by ``np.add.reduce``: NumPy's digits, without
    ``np.mean``'s overhead)."""
    n = len(points)
    return points - (np.add.reduce(points, axis=0) / n if n else points.mean(axis=0))


@contextmanager
def numeric_warnings(out: list):
    """Catch the RuntimeWarnings (overflow, invalid value, division by zero) NumPy and SciPy
    emit inside the block, so that none reaches the terminal; their distinct messages are
    appended to ``out``. Warnings of other categories are passed on unchanged."""
    with warnings.catch_warnings(record=True) as caught, \
            np.errstate(over="warn", invalid="warn", divide="warn", under="ignore"):
        warnings.simplefilter("always")
        yield
    for w in caught:
        if issubclass(w.category, RuntimeWarning):
            msg = str(w.message)
            if msg not in out:
                out.append(msg)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def focal_bounds(image_size, landmarks: np.ndarray) -> tuple[float, float]:
    """The focal-length range (pixels) of :data:`FOCAL_RANGE` for an image of ``image_size``
    (width, height), or, without an image, for a frame four times the landmarks' extent."""
    ref = float(max(image_size)) if image_size is not None else 4.0 * float(np.ptp(landmarks, axis=0).max())
    return FOCAL_RANGE[0] * ref, FOCAL_RANGE[1] * ref


def focal_checks(focal_length: float | None, camera, image_size, landmarks: np.ndarray) -> list[FitWarning]:
    """``implausible_focal_length`` for a given ``focal_length`` (pixels; None: estimated) whose horizontal
    field of view ``2·atan(W / 2f)`` is outside :data:`FOV_RANGE_DEG`, ``W`` the width of ``image_size``
    (without one: four times the landmarks' width, as :func:`focal_bounds`); ``camera``: the fitted one
    (said when it does not use the focal length: ``uses_focal_length`` False, or None).

    >>> [w.code for w in focal_checks(1e12, None, (640, 480), np.zeros((2, 2)))]
    ['implausible_focal_length']
    >>> focal_checks(800.0, None, (640, 480), np.zeros((2, 2)))
    []
    """
    if focal_length is None:
        return []
    width = float(image_size[0]) if image_size is not None else 4.0 * float(np.ptp(landmarks[:, 0]))
    lo, hi = (width / (2.0 * math.tan(math.radians(d) / 2.0)) for d in FOV_RANGE_DEG[::-1])
    if not width > 0 or lo <= focal_length <= hi:
        return []
    fov = math.degrees(2.0 * math.atan(width / (2.0 * focal_length)))
    unused = "" if camera is not None and camera.uses_focal_length else (
        f"; the {getattr(camera, 'kind', 'fitted')} camera does not use it (camera='pinhole' does)")
    return [FitWarning("implausible_focal_length", f"the focal length {focal_length:.4g} px is a horizontal field of "
                       f"view of {fov:.4g}° for the {width:.0f} px wide image (plausible: {FOV_RANGE_DEG[0]:g}° to "
                       f"{FOV_RANGE_DEG[1]:g}°, {lo:.3g} to {hi:.3g} px): not in pixels? give focal_length in "
                       f"pixels, or none to estimate it{unused}")]


def finite_values(camera, *arrays) -> bool:
    """Whether ``camera``'s matrix and every array are finite (a camera that cannot form its matrix is not)."""
    try:
        P = np.asarray(camera.matrix, dtype=float)
    except Exception:  # noqa: BLE001 - a camera that cannot even form its matrix is not finite
        return False
    return bool(np.isfinite(P).all() and all(np.isfinite(np.asarray(a, dtype=float)).all() for a in arrays))


def image_checks(f: np.ndarray, image_size: tuple[int, int], contour: np.ndarray | None = None) -> list[FitWarning]:
    """``landmarks_outside_image`` for feature points ``f`` (M, 2) more than :data:`OUTSIDE_MARGIN`
    outside the ``(width, height)`` image, else ``face_at_edge`` for points off the outline (``contour``
    (M,) True on it; None: no point is) within :data:`EDGE_MARGIN_PX` of its border or beyond.

    >>> [w.code for w in image_checks(np.array([[10.0, 10.0], [639.0, 20.0]]), (640, 360))]
    ['face_at_edge']
    """
    w, h = image_size
    m = OUTSIDE_MARGIN * max(w, h)
    outside = (f[:, 0] < -m) | (f[:, 0] > w - 1 + m) | (f[:, 1] < -m) | (f[:, 1] > h - 1 + m)
    if outside.any():
        return [FitWarning("landmarks_outside_image", f"{int(outside.sum())} of {len(f)} feature points "
                           f"lie more than {m:.0f} px outside the {w} x {h} image")]
    inner = f if contour is None else f[~np.asarray(contour, dtype=bool)]
    border = np.minimum(np.minimum(inner[:, 0], w - 1 - inner[:, 0]), np.minimum(inner[:, 1], h - 1 - inner[:, 1]))
    n = int((border < EDGE_MARGIN_PX).sum())
    if not n:
        return []
    return [FitWarning("face_at_edge", f"{n} feature point{'s touch' if n > 1 else ' touches'} the border of "
                       f"the {w} x {h} image off the face outline: the frame clips the face, so the head pose "
                       "may be wrong")]


def fit_checks(state: FitState, f: np.ndarray, proj: np.ndarray, mse: float, image_size, numeric: list,
               rho: float | None = None, contour: np.ndarray | None = None,
               focal_length: float | None = None) -> tuple[list[FitWarning], bool]:
    """The checks made when a fit ends: ``state`` (its camera, model points X (M, 3), parameters,
    convergence) fitted to the feature points ``f`` (M, 2) with projections ``proj`` and mean
    squared error ``mse`` (pixels²); ``numeric`` the RuntimeWarnings caught during the fit
    (:func:`numeric_warnings`); ``rho`` ``rms_radius(f)`` when the caller has it; ``contour``: which
    points are on the face outline (:func:`image_checks`); ``focal_length``: the one given
    (:func:`focal_checks`). Returns the warnings and whether the fit converged (False when a value
    is not finite).
    """
    from candidefit.fit.camera_step import degeneracy

    camera, X = state.camera, state.model_points
    out: list[FitWarning] = list(state.warnings)
    if numeric:
        out.append(FitWarning("numerical_warning", "; ".join(numeric)))
    out += focal_checks(focal_length, camera, image_size, f)  # also why a fit may not be finite
    if not (math.isfinite(mse) and finite_values(camera, X, proj, state.p)):
        out.append(FitWarning("non_finite", "the fitted camera, parameters or projected points contain "
                              "NaN or infinite values; the result is not usable"))
        return out, False
    if not state.converged:
        out.append(FitWarning("not_converged", f"stopped after {state.iterations} iterations without meeting "
                              "the tolerance"))
    if image_size is not None:
        out += image_checks(f, image_size, contour)
    rho = rms_radius(f) if rho is None else rho
    if rho < MIN_FACE_RADIUS_PX:
        out.append(FitWarning("small_face", f"the feature points' RMS radius is {rho:.3g} px (below "
                              f"{MIN_FACE_RADIUS_PX:g} px, an inter-ocular distance of about 10 px): a pixel of "
                              "landmark error turns the pose and units far; landmarks in other units than pixels?"))
    rmse = math.sqrt(mse)
    if rmse > MAX_RMSE_RATIO * rho:
        out.append(FitWarning("large_reprojection_error", f"RMS reprojection error {rmse:.3g} px is "
                              f"{rmse / rho:.0%} of the feature points' RMS radius {rho:.3g} px "
                              f"(limit {MAX_RMSE_RATIO:.0%}): the model does not explain these points"))
    out += [FitWarning("camera_degenerate", m) for m in degeneracy(camera, X)]
    return out, state.converged


def fold_checks(e_flip: int, prior: bool = True) -> list[FitWarning]:
    """``mesh_folded`` when ``e_flip`` triangles of the fitted mesh turned by more than 90°;
    ``prior``: whether the method has the fold prior (without it, folds are its known failing)."""
    if e_flip <= 0:
        return []
    why = "a misplaced or duplicated landmark?" if prior else "the method has no fold prior (DLT-S-lambda has)"
    return [FitWarning("mesh_folded", f"{counted(e_flip, 'triangle')} of the fitted mesh "
                       f"turned by more than 90° (folded): {why}")]


def unit_checks(p: np.ndarray, model) -> list[FitWarning]:
    """``extreme_units`` naming every unit beyond its plausible range (:data:`SHAPE_UNIT_MAX`,
    :data:`ACTION_UNIT_MAX`); ``p = [s; a]`` of ``model`` (a CandideModel)."""
    ks = model.n_shape_units
    bad = np.flatnonzero(np.abs(p) > np.where(np.arange(len(p)) < ks, SHAPE_UNIT_MAX, ACTION_UNIT_MAX))
    if not bad.size:
        return []
    ids = tuple(model.shape_unit_ids) + tuple(model.animation_unit_ids)
    named = ", ".join(f"{ids[i]} = {p[i]:+.2f}" if abs(p[i]) < 1e6 else f"{ids[i]} = {p[i]:+.3g}" for i in bad)
    return [FitWarning("extreme_units", f"{named} (plausible: |shape| <= {SHAPE_UNIT_MAX:g}, |action| <= "
                       f"{ACTION_UNIT_MAX:g}): the fit bends the face to reach implausible points")]


def outlier_checks(f: np.ndarray, basis: np.ndarray, indices: np.ndarray, rho: float) -> list[FitWarning]:
    """``outlier_landmark`` naming each feature point far off the mean face: its residual under
    the best affine camera of the mean face (``f − f̄`` minus its projection on ``basis``, the
    setup's :attr:`~candidefit.fit.setup.FitSetup.mean_points_basis`) has a robust z-score above
    :data:`OUTLIER_Z` and exceeds :data:`OUTLIER_RADIUS_RATIO` of the RMS radius ``rho``.
    ``indices``: the landmark index of each row of ``f``. The fitted model's own residual would
    not show it: the fit bends the face to reach the point."""
    if len(f) < OUTLIER_MIN_POINTS:
        return []
    c = centred_points(f)
    d = np.linalg.norm(c - basis @ (basis.T @ c), axis=1)
    med = float(np.median(d))
    mad = max(1.4826 * float(np.median(np.abs(d - med))), 1e-12 * rho)  # > 0
    bad = np.flatnonzero((d - med > OUTLIER_Z * mad) & (d > OUTLIER_RADIUS_RATIO * rho))
    return [FitWarning("outlier_landmark", f"landmark {int(indices[k])} lies {d[k]:.0f} px from where the mean "
                       f"face puts it (robust z-score {(d[k] - med) / mad:.0f}, the others' median "
                       f"{med:.0f} px): a misplaced point?") for k in bad]


def plausibility_checks(setup, p: np.ndarray, e_flip: int, f: np.ndarray, rho: float) -> list[FitWarning]:
    """The checks that a fit of ``setup`` (a :class:`~candidefit.fit.setup.FitSetup`) to the
    feature points ``f`` is a plausible face: :func:`fold_checks`, :func:`unit_checks`,
    :func:`outlier_checks`."""
    return (fold_checks(e_flip, setup.method.prior) + unit_checks(p, setup.model)
            + outlier_checks(f, setup.mean_points_basis, setup.point_indices, rho))


def pose_checks(pose, reason: str | None, numeric: list) -> list[FitWarning]:
    """The checks of the head pose (a :class:`~candidefit.fit.camera_step.FitPose` or None, then
    ``reason`` says why): none found, turned away, not rigid."""
    out: list[FitWarning] = []
    if numeric:
        out.append(FitWarning("numerical_warning", "head pose: " + "; ".join(numeric)))
    if pose is None:
        out.append(FitWarning("no_head_pose", reason or "no head pose could be estimated"))
    elif abs(pose.yaw) > MAX_YAW_DEG:
        out.append(FitWarning("face_turned_away", f"the head pose's yaw is {pose.yaw:.0f}° (|yaw| > "
                              f"{MAX_YAW_DEG:.0f}°): the face looks away from the camera; mirrored or "
                              "misordered landmarks?"))
    elif (pose.anisotropy or 1.0) > MAX_POSE_ANISOTROPY:
        out.append(FitWarning("pose_unreliable", f"the feature points need a {pose.anisotropy - 1:.0%} "
                              f"stretch in one direction that no rigid turn of the fitted face explains "
                              f"(anisotropy {pose.anisotropy:.5g} > {MAX_POSE_ANISOTROPY:g}): the head pose "
                              "may be off by more than 10°"))
    return out
