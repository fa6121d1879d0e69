"""Rotations: axis-angle (Rodrigues) and its analytic Jacobian, head-pose Euler angles
(conventions: :mod:`candidefit.geometry.cameras`)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError

__all__ = [
    "R_FRONTAL",
    "skew",
    "rotation_matrix",
    "normalized_rotvec",
    "rotation_matrix_jacobian",
    "axis_angle_from_matrix",
    "rotation_angle",
    "euler_from_rotation",
    "yaw_pitch_roll",
    "rotation_from_euler",
    "axis_angle_from_euler",
]

#: Rotation of a frontal, upright face: model (x left-of-face, y up, z to viewer) to OpenCV camera.
R_FRONTAL = np.diag([1.0, -1.0, -1.0])
R_FRONTAL.setflags(write=False)

_SMALL_ANGLE = 1e-3  # below this |rvec| the Rodrigues coefficients use their Taylor series
_GIMBAL_DEG = 89.0  # above this |pitch| euler_from_rotation takes SciPy's conversion


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]_x`` (..., 3, 3) (``[v]_x u = v × u``) of vectors ``v`` (..., 3).

    >>> skew([1.0, 2.0, 3.0]) @ np.array([0.0, 0.0, 1.0])
    array([ 2., -1.,  0.])
    """
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


_GENERATORS = skew(np.eye(3))  # _GENERATORS[i] = [e_i]_x
_GENERATORS.setflags(write=False)


def _as_rvec(rvec: Any, name: str = "rvec") -> np.ndarray:
    r = np.asarray(rvec, dtype=float)
    if r.ndim == 0 or r.shape[-1] != 3:
        raise InputError(f"{name} must have shape (3,) or (B, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise InputError(f"{name} contains NaN or infinite values")
    return r


def rotation_matrix(rvec: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) in radians (Rodrigues:
    ``R = I + sin θ [k]_x + (1 - cos θ) [k]_x²``, ``θ = |rvec|``, ``k = rvec/θ``).

    >>> np.round(rotation_matrix([0.0, 0.0, np.pi / 2]), 12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    r = _as_rvec(rvec)
    flat = np.array(r.reshape(-1, 3))  # writeable copy: scipy rejects read-only buffers
    R = Rotation.from_rotvec(flat).as_matrix()
    return R.reshape(r.shape[:-1] + (3, 3))


def normalized_rotvec(rvec: Any) -> np.ndarray:
    """The axis-angle vector of the same rotation with angle ``|r| <= π`` (one already within π is
    returned as given, the same array). Compare rotations by :func:`rotation_angle`, not by their
    vectors: near ``|r| = π`` one rotation has two opposite vectors."""
    r = _as_rvec(rvec)
    th = np.sqrt(np.sum(r * r, axis=-1, keepdims=True))
    if np.all(th <= np.pi):
        return r
    turns = np.round(th / (2 * np.pi))
    return r * (1.0 - 2 * np.pi * turns / np.where(th > 0, th, 1.0))


def rotation_angle(R1: Any, R2: Any) -> np.ndarray | float:
    """Geodesic angle (radians, in [0, π]) between rotations ``R1`` and ``R2`` (..., 3, 3,
    broadcast): the angle of ``R1ᵀ R2``."""
    R1, R2 = _check_rotation(R1, "R1"), _check_rotation(R2, "R2")
    D = np.swapaxes(R1, -1, -2) @ R2
    ang = Rotation.from_matrix(np.array(D.reshape(-1, 3, 3))).magnitude().reshape(D.shape[:-2])
    return float(ang) if ang.ndim == 0 else ang


def _check_rotation(R: Any, name: str = "R") -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise InputError(f"{name} must have shape (3, 3) or (..., 3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{name} contains NaN or infinite values")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(initial=0.0)
    if err > 1e-6 or np.any(np.linalg.det(R) <= 0):
        raise InputError(f"{name} is not a rotation matrix (orthonormality error {err:.2g} "
                         "or determinant not +1)")
    return R


def axis_angle_from_matrix(R: Any) -> np.ndarray:
    """Axis-angle vectors (angle in [0, π]) of rotation matrices (inverse of :func:`rotation_matrix`).

    Raises
    ------
    InputError
        If ``R`` is not a rotation matrix (orthonormal to 1e-6, determinant +1).
    """
    R = _check_rotation(R)
    out = Rotation.from_matrix(np.array(R.reshape(-1, 3, 3))).as_rotvec()
    return out.reshape(R.shape[:-2] + (3,))


def rotation_matrix_jacobian(rvec: Any) -> np.ndarray:
    """``J[..., a, b, i] = dR[a, b] / d rvec[i]`` of the Rodrigues matrix (Gallego & Yezzi 2015,
    Eq. 9: with ``K = [r]_x``, ``dR/dr_i = C r_i K + A [e_i]_x + D r_i K² + B ([e_i]_x K + K [e_i]_x)``,
    ``A = sin θ/θ``, ``B = (1 - cos θ)/θ²``, ``C = A'/θ``, ``D = B'/θ``), exact at ``rvec = 0``
    (Taylor series for ``θ < 1e-3``)."""
    r = _as_rvec(rvec)
    th2 = np.sum(r * r, axis=-1)
    th = np.sqrt(th2)
    small = th < _SMALL_ANGLE
    ts = np.where(small, 1.0, th)  # safe divisor
    s, c = np.sin(ts), np.cos(ts)
    A = np.where(small, 1 - th2 / 6 + th2**2 / 120, s / ts)
    B = np.where(small, 0.5 - th2 / 24 + th2**2 / 720, (1 - c) / ts**2)
    C = np.where(small, -1 / 3 + th2 / 30 - th2**2 / 840, (ts * c - s) / ts**3)
    D = np.where(small, -1 / 12 + th2 / 180 - th2**2 / 6720, (ts * s - 2 * (1 - c)) / ts**4)
    K = skew(r)  # (..., 3, 3)
    K2 = K @ K
    E = np.broadcast_to(_GENERATORS, r.shape[:-1] + (3, 3, 3))  # E[..., i, :, :] = [e_i]_x
    Kb = K[..., None, :, :]  # (..., 1, 3, 3)
    K2b = K2[..., None, :, :]
    ri = r[..., :, None, None]  # (..., 3, 1, 1)

    def e(v):  # one coefficient per rotation -> (..., 1, 1, 1)
        return v[..., None, None, None]

    J = e(C) * ri * Kb + e(A) * E + e(D) * ri * K2b + e(B) * (E @ Kb + Kb @ E)
    return np.moveaxis(J, -3, -1)  # (..., i, a, b) -> (..., a, b, i)


def rotation_from_euler(yaw: Any, pitch: Any, roll: Any) -> np.ndarray:
    """Camera rotation of a head pose (degrees, broadcast): ``R = R_FRONTAL @ R_y(yaw) @ R_x(pitch)
    @ R_z(roll)`` (positive yaw: the face turns to its own left; pitch: looks down; roll:
    counter-clockwise in the image).

    >>> np.allclose(rotation_from_euler(0, 0, 0), R_FRONTAL)
    True
    >>> [round(v, 9) for v in euler_from_rotation(rotation_from_euler(30, -10, 5))]
    [30.0, -10.0, 5.0]
    """
    y, p, r = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (yaw, pitch, roll)))
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise InputError("yaw/pitch/roll contain NaN or infinite values")
    ang = np.stack([y, p, r], axis=-1).reshape(-1, 3)
    Rh = Rotation.from_euler("YXZ", ang, degrees=True).as_matrix()
    return (R_FRONTAL @ Rh).reshape(y.shape + (3, 3))


def yaw_pitch_roll(R: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (degrees, (..., 3)) of rotations ``R`` (..., 3, 3), vectorised: the closed form
    of ``R_FRONTAL·R = R_y R_x R_z``, exact away from gimbal lock (|pitch| < 90°; no check of ``R``)."""
    Rh = R * np.array([1.0, -1.0, -1.0])[:, None]  # R_FRONTAL @ R
    yaw = np.arctan2(Rh[..., 0, 2], Rh[..., 2, 2])
    pitch = np.arcsin(np.clip(-Rh[..., 1, 2], -1.0, 1.0))
    roll = np.arctan2(Rh[..., 1, 0], Rh[..., 1, 1])
    return np.degrees(np.stack([yaw, pitch, roll], axis=-1)) + 0.0  # no -0.0


def euler_from_rotation(R: Any, validate: bool = True) -> tuple:
    """Head pose ``(yaw, pitch, roll)`` in degrees (floats, or arrays for a batch) of model-to-camera
    rotations (inverse of :func:`rotation_from_euler`): yaw and roll in (-180, 180], pitch in
    [-90, 90] (at ±90, gimbal lock, roll is 0). ``validate=False``: ``R`` is known to be rotations."""
    R = _check_rotation(R) if validate else R
    ang = yaw_pitch_roll(R)
    locked = np.abs(ang[..., 1]) > _GIMBAL_DEG  # the closed form loses roll there: SciPy's conversion
    if np.any(locked):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # gimbal lock: roll set to 0, documented
            ang[locked] = Rotation.from_matrix(np.array(R_FRONTAL @ R[locked])).as_euler("YXZ", degrees=True)
    if ang.ndim == 1:
        return float(ang[0]), float(ang[1]), float(ang[2])
    return ang[..., 0], ang[..., 1], ang[..., 2]


def axis_angle_from_euler(yaw: Any, pitch: Any, roll: Any) -> np.ndarray:
    """Axis-angle vector (radians) of the camera rotation of a head pose (degrees)."""
    return axis_angle_from_matrix(rotation_from_euler(yaw, pitch, roll))
