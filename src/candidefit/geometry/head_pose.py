"""The pose of rigid 3D points seen by a scaled orthographic camera ``x ≈ s·R[:2]·X + t``
(:func:`head_pose`; closed form, no iteration: docs/estimator.md, "Head pose"), with standard
errors and the anisotropy ``σ₁/σ₂`` of the affine camera it rounds."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError
from candidefit.geometry.cameras import PinholeCamera
from candidefit.geometry.estimation import _check_spread, _rotations_of_rows, affine_camera
from candidefit.geometry.rotations import euler_from_rotation, skew, yaw_pitch_roll

__all__ = ["HeadPose", "frame_angles", "head_pose"]

_EULER_STEP = 1e-6  # radians, the central differences of the Euler angles
_DEPTH_STEP = 0.02  # relative, the central differences of the angles in the depth scale


class HeadPose(NamedTuple):
    """A pose: its pinhole camera (model to camera), the standard errors (degrees) of the yaw/pitch/roll
    of ``camera.R @ frame`` (:func:`frame_angles`) and the anisotropy ``σ₁/σ₂`` of the affine camera
    the pose rounds (1: a rigid turn explains the points)."""

    camera: PinholeCamera
    standard_errors: np.ndarray
    anisotropy: float


def frame_angles(R: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (degrees) of ``R @ frame``: a body frame given in model coordinates, seen
    through the model-to-camera rotation ``R`` (:func:`~candidefit.geometry.rotations.euler_from_rotation`).

    >>> frame_angles(np.diag([1.0, -1.0, -1.0]), np.eye(3)) + 0.0  # the camera's frontal view
    array([0., 0., 0.])
    """
    return np.array(euler_from_rotation(np.asarray(R, dtype=float) @ frame))


def _jacobian(R: np.ndarray, s: float, X: np.ndarray) -> np.ndarray:
    """``d r / d [δ, s, t]`` (2N, 6) of the residuals at ``exp([δ]_x) R``."""
    Y = X @ R.T
    n = len(X)
    J = np.zeros((n, 2, 6))
    J[:, :, :3] = -s * skew(Y)[:, :2, :]  # d (δ × Y)_{xy} / d δ = -[Y]_x rows x, y
    J[:, :, 3] = Y[:, :2]
    J[:, 0, 4] = 1.0
    J[:, 1, 5] = 1.0
    return J.reshape(2 * n, 6)


#: first-order rotation increments ``I + [±h e_i]_x`` (their second-order terms cancel in central differences)
_STEPS = np.eye(3) + skew(np.vstack([_EULER_STEP * np.eye(3), -_EULER_STEP * np.eye(3)]))
#: the affine camera of the points, and of the points with their depth scaled by ``1 ± h``
_DEPTH_SCALES = np.array([[[1.0, 1.0, 1.0]], [[1.0, 1.0, 1.0 + _DEPTH_STEP]], [[1.0, 1.0, 1.0 - _DEPTH_STEP]]])


def _angle_jacobians(Rs: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``d (yaw, pitch, roll) / d δ`` (3, 3) of ``exp([δ]_x) Rs[0] @ frame`` (degrees per radian) and
    ``d (yaw, pitch, roll) / d k`` (3,) of the depth scale ``k`` (``Rs[1:]``: the poses at ``k = 1 ± h``),
    by central differences (one vectorised Euler conversion)."""
    ang = yaw_pitch_roll(np.concatenate([_STEPS @ (Rs[0] @ frame), Rs[1:] @ frame]))  # (8, 3)
    diff = (np.concatenate([ang[:3] - ang[3:6], ang[6:7] - ang[7:8]]) + 180.0) % 360.0 - 180.0  # (4, 3)
    return diff[:3].T / (2 * _EULER_STEP), diff[3] / (2 * _DEPTH_STEP)


def _standard_errors(Rs, s, t, X, x, frame, se_factor, se_floor_deg, depth_sd) -> np.ndarray:
    """The standard errors of the angles of ``Rs[0] @ frame`` (:func:`head_pose`)."""
    r = (s * X @ Rs[0][:2].T + t - x).ravel()
    J = _jacobian(Rs[0], s, X)
    cov = (r @ r / max(len(r) - 6, 1)) * np.linalg.inv(J.T @ J)
    A, dk = _angle_jacobians(Rs, frame)
    var = se_factor**2 * np.maximum(np.diag(A @ cov[:3, :3] @ A.T), 0.0) + se_floor_deg**2 + (depth_sd * dk) ** 2
    return np.sqrt(var)


def head_pose(X: np.ndarray, x: np.ndarray, focal_length: float, principal_point, *,
              frame: np.ndarray | None = None, se_factor: float = 1.0, se_floor_deg: float = 0.0,
              depth_sd: float = 0.0) -> HeadPose:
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
    se_factor, se_floor_deg, depth_sd : float
        The standard errors are ``sqrt((se_factor · σ_NE)² + (depth_sd · ∂θ/∂k)² + se_floor_deg²)``:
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
    >>> frame_angles(pose.camera.R, np.eye(3)).round(6) + 0.0, round(float(pose.camera.t[2]), 6)
    (array([0., 0., 0.]), 5.0)
    """
    X = np.asarray(X, dtype=float)
    x = np.asarray(x, dtype=float)
    what = "head pose"
    if len(X) < 4:
        raise InputError(f"{what}: {len(X)} rigid model points, at least 4 are needed")
    _check_spread(X, x, None, what)
    M, Xm, xm = affine_camera(X, x)
    Rs, sv = _rotations_of_rows(M / _DEPTH_SCALES)
    R, s = Rs[0], float(sv[0].mean())
    aniso = float(sv[0, 0] / sv[0, 1]) if sv[0, 1] > 0 else math.inf
    t = xm - s * R[:2] @ Xm
    frame = np.eye(3) if frame is None else np.asarray(frame, dtype=float)
    se = _standard_errors(Rs, s, t, X, x, frame, se_factor, se_floor_deg, depth_sd)
    c = np.asarray(principal_point, dtype=float)
    rvec = Rotation.from_matrix(R).as_rotvec()  # R is orthonormal by construction
    camera = PinholeCamera(rvec, np.array([*(t - c) / s, focal_length / s]),
                           float(focal_length), c)
    return HeadPose(camera, se, aniso)
