"""The fitting side of the cameras: the start camera of a fit, the camera checks of a fitted
face and the head pose of a result.

What a camera kind does here is looked up by its class in the small tables below (a new camera
adds a row to each): :data:`_START` (its options for ``estimate``), :data:`_DEGENERACY` (why it
is implausible for a face) and :data:`_OWN_POSE` (whether it is its own head pose: only a
calibrated pinhole camera is).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from candidefit.errors import CandidefitError
from candidefit.fit.checks import FitWarning, focal_bounds, numeric_warnings, pose_checks
from candidefit.geometry.cameras import Camera, PinholeCamera, ProjectiveCamera, WeakPerspectiveCamera, camera_class
from candidefit.geometry.cameras.base import _points
from candidefit.geometry.head_pose import frame_angles
from candidefit.geometry.head_pose import head_pose as scaled_orthographic_pose
from candidefit.model.frame import FRONTAL_TILT_DEG, R_HEAD

if TYPE_CHECKING:
    from candidefit.fit.result import FitResult

__all__ = ["FitPose", "initial_camera", "degeneracy", "with_head_pose", "head_pose", "head_angles", "FRONTAL_TILT_DEG",
           "R_HEAD", "SE_INFLATION", "SE_FLOOR_DEG", "SE_DEPTH_SD"]


def _row(table: dict[type, Any], camera: Any) -> Any:
    """The entry of ``table`` for the class of ``camera`` (or its nearest base class)."""
    cls = camera if isinstance(camera, type) else type(camera)
    return next(table[c] for c in cls.__mro__ if c in table)


# --- the start camera ------------------------------------------------------------------------

_START: dict[type, Callable[..., dict]] = {
    WeakPerspectiveCamera: lambda **_: {},
    PinholeCamera: lambda image_size, focal_length, principal_point, f: dict(
        image_size=image_size, focal_length=focal_length, principal_point=principal_point,
        focal_range=focal_bounds(image_size, f)),
    ProjectiveCamera: lambda **_: {"validate": False},  # the Fitter checked the points
}


def initial_camera(kind: str, X: np.ndarray, f: np.ndarray, focal_length: float | None = None,
                   principal_point: Any = None, image_size: Any = None) -> Camera:
    """The start camera of ``kind`` for model points X (n, 3) seen at f (n, 2): its ``estimate``
    with the options it takes (a pinhole camera's focal length kept within
    :func:`candidefit.fit.checks.focal_bounds`)."""
    cls = camera_class(kind)
    options = _row(_START, cls)(image_size=image_size, focal_length=focal_length,
                                principal_point=principal_point, f=f)
    return cls.estimate(X, f, **options)


# --- degeneracy ------------------------------------------------------------------------------

def _pinhole_degeneracy(cam: PinholeCamera, X: np.ndarray) -> list[str]:
    out = []
    n_behind = int(np.count_nonzero(cam.depth(X) <= 0))
    if n_behind:
        out.append(f"{n_behind} of {len(X)} fitted model points are at or behind the camera")
    if cam.estimate_focal and cam.focal_range is not None:
        (lo, hi), fl = cam.focal_range, cam.focal_length
        if not (lo * (1 + 1e-6) < fl < hi * (1 - 1e-6)):
            out.append(f"the estimated focal length {fl:.4g} px reached the plausible range's bound "
                       f"[{lo:.4g}, {hi:.4g}] px: the feature points do not determine it (give focal_length)")
    return out


def _projective_degeneracy(cam: ProjectiveCamera, X: np.ndarray) -> list[str]:
    """The principal plane ``P[2] · [X; 1] = 0`` cuts through the points (P and -P are one
    camera, so only a sign change across them counts)."""
    depth = X @ cam.P[2, :3] + cam.P[2, 3]
    n_neg = int(np.count_nonzero(depth <= 0))
    if 0 < n_neg < len(X) or not (depth != 0).all():
        return [f"the camera's principal plane cuts through the face: {min(n_neg, len(X) - n_neg)} of "
                f"{len(X)} fitted model points lie on its other side (their projections pass through infinity)"]
    return []


_DEGENERACY: dict[type, Callable[[Any, np.ndarray], list[str]]] = {
    WeakPerspectiveCamera: lambda cam, X: [],  # a positive scale never is
    PinholeCamera: _pinhole_degeneracy,
    ProjectiveCamera: _projective_degeneracy,
}


def degeneracy(camera: Camera, X: Any) -> list[str]:
    """Why ``camera`` is implausible for the fitted model points X (N, 3), one message per
    problem (the ``camera_degenerate`` warnings): points at or behind a pinhole camera, its
    estimated focal length at a bound of its ``focal_range``, a projective camera's principal
    plane through the face.

    >>> cam = PinholeCamera([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 500.0, [0.0, 0.0])
    >>> degeneracy(cam, [[0.0, 0.0, 0.0], [0.1, 0.0, 2.0]])
    ['1 of 2 fitted model points are at or behind the camera']
    """
    return _row(_DEGENERACY, camera)(camera, _points(X))


# --- the head pose ---------------------------------------------------------------------------

# The calibration of the head angles' standard errors, one value per angle (yaw, pitch, roll):
# SE² = (SE_INFLATION·σ_NE)² + (SE_DEPTH_SD·∂θ/∂k)² + SE_FLOOR_DEG² (head_pose's se_factor, depth_sd,
# se_floor_deg). Set on AFLW2000-3D, both landmark sets, checked on each half of its faces
# (docs/research/head_pose.md, "The angles' own constants"; docs/scripts/pose_se_frontier.py).
#: Factor on the normal-equation standard errors σ_NE. Roll: ×2.5, its residuals are model error,
#: partly absorbed by the fitted shape and correlated between points. Pitch: the plain σ_NE plus
#: a floor. Yaw: small, since near frontal σ_NE over-states its error (a left-right symmetric
#: model error turns no yaw) and the yaw's error follows the depth term instead.
SE_INFLATION = (0.1, 1.0, 2.5)
#: The relative SD of a face's depth for its width that the yaw's error follows (Spearman 0.54
#: with |error|): 0.375, more than the 0.15 the Surrey Face Model's faces spread by
#: (``tests/test_head_pose.py``); pitch and roll errors do not follow the depth term.
SE_DEPTH_SD = (0.375, 0.0, 0.0)
#: Added in quadrature, degrees: the ground truth's own uncertainty (±1–3° on AFLW2000-3D) and that
#: of the frontal direction; small for the yaw, whose depth term is zero only at frontal.
SE_FLOOR_DEG = (0.5, 3.5, 2.0)


def head_angles(R: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (degrees) of the head frame of the model-to-camera rotation ``R``.

    >>> head_angles(np.diag([1.0, -1.0, -1.0])).round(2) + 0.0  # the model frame seen frontally
    array([0. , 4.1, 0. ])
    """
    return frame_angles(R, R_HEAD)


_OWN_POSE: dict[type, bool] = {WeakPerspectiveCamera: False, PinholeCamera: True, ProjectiveCamera: False}


@dataclass(frozen=True, eq=False)
class FitPose:
    """The head pose of a fit: a calibrated pinhole ``camera`` (model to camera, OpenCV axes),
    the head frame's ``yaw``, ``pitch``, ``roll`` (degrees, :data:`R_HEAD`),
    their ``standard_errors`` (degrees; None for a pinhole fit's own camera) and the
    ``anisotropy`` of the scaled-orthographic pose (:mod:`candidefit.geometry.head_pose`)."""

    camera: PinholeCamera
    yaw: float
    pitch: float
    roll: float
    standard_errors: tuple[float, float, float] | None = None
    anisotropy: float | None = None

    @classmethod
    def of(cls, camera: PinholeCamera, standard_errors: Any = None, anisotropy: float | None = None,
           angles: Any = None) -> FitPose:
        """The pose of ``camera``, its ``angles`` in the head frame (None: computed from ``camera.R``)."""
        yaw, pitch, roll = (float(v) for v in (head_angles(camera.R) if angles is None else angles))
        se = None if standard_errors is None else tuple(float(v) for v in standard_errors)
        return cls(camera, yaw, pitch, roll, se, None if anisotropy is None else float(anisotropy))  # type: ignore[arg-type]

    @property
    def translation(self) -> np.ndarray:
        """``t`` of ``X_cam = R X + t`` (model units)."""
        return self.camera.t

    def to_camera(self, v: Any) -> np.ndarray:
        """Points (N, 3) of the model in camera coordinates, ``R·v + t`` (OpenCV: x right, y down, z forward)."""
        return np.asarray(v, dtype=float) @ self.camera.R.T + self.camera.t

    def to_dict(self) -> dict:
        """The JSON form (a result's ``pose``): the camera's entries, the head angles,
        ``frontal_tilt_deg``, ``standard_errors`` (by angle, or None) and ``anisotropy``."""
        d = {k: v for k, v in self.camera.to_dict().items() if k not in ("estimate_focal", "focal_range")}
        d.update(yaw=self.yaw, pitch=self.pitch, roll=self.roll, frontal_tilt_deg=FRONTAL_TILT_DEG)
        se = self.standard_errors
        d["standard_errors"] = None if se is None else dict(zip(("yaw", "pitch", "roll"), se, strict=True))
        d["anisotropy"] = self.anisotropy
        return d

    @classmethod
    def from_dict(cls, d: dict) -> FitPose:
        """The pose of a :meth:`to_dict` output (None in JSON is NaN; the angles as written, else
        from the camera)."""
        se = d.get("standard_errors")
        se = None if se is None else [math.nan if se[k] is None else se[k] for k in ("yaw", "pitch", "roll")]
        angles = [d.get(k) for k in ("yaw", "pitch", "roll")]
        return cls.of(PinholeCamera.from_dict(d), se, d.get("anisotropy"),
                      None if None in angles else angles)


def _estimated_pose(result: FitResult, numeric: list) -> tuple[FitPose | None, str | None]:
    """The pose camera itself, or the scaled-orthographic pose of ``mesh.rigid_points`` (their
    finite rows; else the fitted model points) seen at the feature points, or why there is none."""
    X, x = result.mesh.rigid_points, result.mesh.landmarks
    if X is None:
        X = result.mesh.model_points
        if X is None:
            return None, "the result has no fitted model points"
    if _row(_OWN_POSE, result.camera):
        return FitPose.of(result.camera), None  # type: ignore[arg-type]  # a pinhole camera
    if not result.finite:
        return None, "the fit is not finite"
    keep = np.all(np.isfinite(X), axis=1)
    X, x = X[keep], x[keep]
    if result.image_size is not None:  # the given focal length or max(width, height) (about 53°), the image centre
        w, h = result.image_size
        f, pp = result.focal_length or float(max(w, h)), ((w - 1) / 2.0, (h - 1) / 2.0)
    else:  # without an image: a face filling about a quarter of the frame, centred
        cx, cy = x.mean(axis=0)
        f, pp = result.focal_length or 4.0 * float(np.ptp(x, axis=0).max()), (float(cx), float(cy))
    try:
        with numeric_warnings(numeric):
            pose = scaled_orthographic_pose(X, x, f, pp, frame=R_HEAD, se_factor=SE_INFLATION,
                                            se_floor_deg=SE_FLOOR_DEG, depth_sd=SE_DEPTH_SD)
    except (CandidefitError, np.linalg.LinAlgError) as exc:  # degenerate: no pose; the fit stands
        depth = float(np.ptp(X[:, 2])) if len(X) else 0.0
        return None, (f"no scaled-orthographic pose fits the {len(X)} rigid model points (depth extent "
                      f"{depth:.3g} model units; the neutral face's feature points span about 0.5): {exc}")
    if not (np.all(np.isfinite(pose.standard_errors)) and np.all(np.isfinite(pose.camera.t))):
        return None, f"the scaled-orthographic pose of the {len(X)} rigid model points is not finite"
    return FitPose.of(pose.camera, pose.standard_errors, pose.anisotropy, pose.angles), None


def head_pose(result: FitResult) -> tuple[FitPose | None, tuple[FitWarning, ...]]:
    """The head pose of ``result`` and its warnings (``no_head_pose`` saying why there is none,
    ``face_turned_away``, ``pose_unreliable``, the estimate's ``numerical_warning``).

    A calibrated pinhole camera is its own pose. Otherwise the scaled-orthographic pose of the
    fitted face without expression at the non-contour feature points
    (:func:`candidefit.geometry.head_pose.head_pose`), lifted to a pinhole camera with the given
    focal length, else ``max(width, height)``, the principal point at the image centre (why not the
    projective camera's RQ decomposition: docs/estimator.md, "Cameras and head pose").
    """
    numeric: list[str] = []
    pose, error = _estimated_pose(result, numeric)
    return pose, tuple(pose_checks(pose, error, numeric))


def with_head_pose(result: FitResult) -> FitResult:
    """``result`` with its head pose (:func:`head_pose`) in ``pose`` and its warnings appended to
    ``warnings``: what :class:`~candidefit.fit.fitter.Fitter` does where it makes a result."""
    pose, warns = head_pose(result)
    return replace(result, pose=pose, warnings=tuple(result.warnings) + warns)
