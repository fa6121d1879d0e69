"""The pose of rigid 3D points seen by a scaled orthographic camera ``x ≈ s·R[:2]·X + t``
(:func:`head_pose`; closed form, no iteration: docs/estimator.md, "Head pose"), with standard
errors and the anisotropy ``σ₁/σ₂`` of the affine camera it rounds."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError
from candidefit.geometry.cameras import PinholeCamera
from candidefit.geometry.estimation import _COPLANAR_TOL, check_spread_values
from candidefit.geometry.kernels import orthographic_pose
from candidefit.geometry.rotations import _GIMBAL_DEG, euler_from_rotation, skew, yaw_pitch_roll

__all__ = ["HeadPose", "frame_angles", "head_pose"]

_EULER_STEP = 1e-6  # radians, the central differences of the Euler angles
_DEPTH_STEP = 0.02  # relative, the central differences of the angles in the depth scale


class HeadPose(NamedTuple):
    """A pose: its pinhole camera (model to camera), the yaw/pitch/roll of ``camera.R @ frame``
    (degrees, :func:`frame_angles`), their standard errors (degrees) and the anisotropy ``σ₁/σ₂``
    of the affine camera the pose rounds (1: a rigid turn explains the points)."""

    camera: PinholeCamera
    angles: tuple[float, float, float]
    standard_errors: np.ndarray
    anisotropy: float


def frame_angles(R: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (degrees) of ``R @ frame``: a body frame given in model coordinates, seen
    through the model-to-camera rotation ``R`` (:func:`~candidefit.geometry.rotations.euler_from_rotation`).

    >>> frame_angles(np.diag([1.0, -1.0, -1.0]), np.eye(3)) + 0.0  # the camera's frontal view
    array([0., 0., 0.])
    """
    return np.array(euler_from_rotation(np.asarray(R, dtype=float) @ frame))


#: first-order rotation increments ``I + [±h e_i]_x`` (their second-order terms cancel in central differences)
_STEPS = np.eye(3) + skew(np.vstack([_EULER_STEP * np.eye(3), -_EULER_STEP * np.eye(3)]))
#: the affine camera of the points, and of the points with their depth scaled by ``1 ± h``
_DEPTH_SCALES = np.array([1.0, 1.0 + _DEPTH_STEP, 1.0 - _DEPTH_STEP])


def _angles(Rs: np.ndarray, frame: np.ndarray) -> tuple[tuple, np.ndarray, np.ndarray]:
    """The yaw, pitch, roll of ``B = Rs[0] @ frame``, their derivatives ``d / d δ`` (3, 3) at
    ``exp([δ]_x) B`` (degrees per radian) and ``d / d k`` (3,) in the depth scale ``k`` (``Rs[1:]``:
    the poses at ``k = 1 ± h``), by central differences (one vectorised Euler conversion)."""
    B = Rs[0] @ frame
    ang = yaw_pitch_roll(np.concatenate([B[None], _STEPS @ B, Rs[1:] @ frame]))  # (9, 3)
    diff = (np.concatenate([ang[1:4] - ang[4:7], ang[7:8] - ang[8:9]]) + 180.0) % 360.0 - 180.0  # (4, 3)
    angles = euler_from_rotation(B, validate=False) if abs(ang[0, 1]) > _GIMBAL_DEG else tuple(ang[0].tolist())
    return angles, diff[:3].T / (2 * _EULER_STEP), diff[3] / (2 * _DEPTH_STEP)


def _standard_errors(A, dk, cov, se_factor: ArrayLike, se_floor_deg: ArrayLike, depth_sd: ArrayLike) -> np.ndarray:
    """The standard errors of the angles (:func:`head_pose`) of derivatives ``A``, ``dk``
    (:func:`_angles`) from the covariance ``cov`` (6, 6) of the rotation increment, scale and shift."""
    c, floor, depth = (np.asarray(v, dtype=float) for v in (se_factor, se_floor_deg, depth_sd))
    var = c**2 * np.maximum(np.diag(A @ cov[:3, :3] @ A.T), 0.0) + floor**2 + (depth * dk) ** 2
    return np.sqrt(var)


def head_pose(X: np.ndarray, x: np.ndarray, focal_length: float, principal_point, *,
              frame: np.ndarray | None = None, se_factor: ArrayLike = 1.0, se_floor_deg: ArrayLike = 0.0,
              depth_sd: ArrayLike = 0.0) -> HeadPose:
    """The scaled-orthographic pose of rigid points ``X`` (N, 3) seen at ``x`` (N, 2): the affine
    least-squares camera rounded to the nearest scaled rotation (H&Z Alg. 7.2), lifted to a
    calibrated pinhole camera at depth ``f / s``.

    Parameters
    ----------
    focal_length : float
        Pixels, to lift the pose to a pinhole camera at depth ``focal_length / s``.
    principal_point : (float, float)
    frame : ndarray (3, 3), optional
        The body frame whose angles' standard errors are given, in model coordinates (default: the model's).
    se_factor, se_floor_deg, depth_sd : float or (float, float, float)
        One value, or one per angle (yaw, pitch, roll). The standard errors are
        ``sqrt((se_factor · σ_NE)² + (depth_sd · ∂θ/∂k)² + se_floor_deg²)``:
        ``σ_NE`` from ``σ² (JᵀJ)⁻¹`` of the reprojection error (rotation increment, scale,
        translation; ``σ²`` the residual variance), ``∂θ/∂k`` the angles' change per relative
        change ``k`` of the points' depth (which one view cannot determine).

    Raises
    ------
    InputError
        Fewer than 4 points, coplanar 3D points or collinear image points.

    Examples
    --------
    A frontal view (image y down) at 100 px per model unit: no turn, depth ``f / s`` = 5.

    >>> X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    >>> pose = head_pose(X, 100 * X[:, :2] * [1, -1] + [320, 240], 500.0, (319.5, 239.5))
    >>> np.round(pose.angles, 6) + 0.0, round(float(pose.camera.t[2]), 6)
    (array([0., 0., 0.]), 5.0)
    >>> np.allclose(frame_angles(pose.camera.R, np.eye(3)), pose.angles)
    True
    """
    X = np.asarray(X, dtype=float)
    x = np.asarray(x, dtype=float)
    what = "head pose"
    if X.ndim != 2 or X.shape[1:] != (3,) or x.shape != (len(X), 2):
        raise InputError(f"{what}: points of shape (N, 3) and (N, 2) are needed, got {X.shape} and {x.shape}")
    if len(X) < 4:
        raise InputError(f"{what}: {len(X)} rigid model points, at least 4 are needed")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(x))):
        raise InputError(f"{what}: the points contain NaN or infinite values")
    sX, sx, Rs, sv, t, s, cov = orthographic_pose(np.ascontiguousarray(X), np.ascontiguousarray(x),
                                                  _DEPTH_SCALES, _COPLANAR_TOL)
    check_spread_values(sX, float(np.abs(X).max()), "3D points", what)
    check_spread_values(sx, float(np.abs(x).max()), "image points", what)
    R = Rs[0]
    aniso = float(sv[0, 0] / sv[0, 1]) if sv[0, 1] > 0 else math.inf
    frame = np.eye(3) if frame is None else np.asarray(frame, dtype=float)
    angles, A, dk = _angles(Rs, frame)
    se = _standard_errors(A, dk, cov, se_factor, se_floor_deg, depth_sd)
    c = np.asarray(principal_point, dtype=float)
    rvec = Rotation.from_matrix(R, assume_valid=True).as_rotvec()  # R is orthonormal by construction
    camera = PinholeCamera(rvec, np.array([*(t - c) / s, focal_length / s]),
                           float(focal_length), c)
    return HeadPose(camera, angles, se, aniso)
