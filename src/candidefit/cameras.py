"""Camera models: weak perspective, pinhole and general projective, with estimation helpers.

The three cameras share one interface (:class:`Camera`): ``project``, ``matrix`` (3 x 4),
``params`` / ``with_params`` / ``n_params``, analytic ``jacobian_params`` and
``jacobian_points``, and JSON-able ``pose_dict`` / ``to_dict`` (inverse: :func:`camera_from_dict`).
The estimators follow Hartley & Zisserman, *Multiple View Geometry* (2nd ed., "H&Z") and the
``fitting`` namespace of the eos library.

Conventions
-----------
* **Model coordinates** (CANDIDE-3): x to the face's left (the viewer's right), y up, z out of
  the face toward the viewer.
* **Camera coordinates** are OpenCV's: x right, y down, z forward (away from the camera, into
  the scene). A point is in front of the camera when its camera z is positive.
* **Image pixels**: x right, y down, 0-based, pixel *centres* at integer coordinates (as in the
  iBUG ``.pts`` files). The centre of a ``w`` x ``h`` image is therefore ``((w-1)/2, (h-1)/2)``,
  which :meth:`PinholeCamera.for_image` uses as default principal point.
* **Rotation**: ``R`` maps model to camera coordinates, ``X_cam = R @ X + t``. Rotations are
  parametrised by an axis-angle vector ``rvec`` (radians, Rodrigues). A frontal face (looking
  straight into the camera, upright) has ``R = R_FRONTAL = diag(1, -1, -1)`` (180 degrees about x).
* **Head pose** yaw/pitch/roll in degrees is relative to the frontal pose:
  ``R = R_FRONTAL @ R_head`` with ``R_head = R_y(yaw) @ R_x(pitch) @ R_z(roll)``, where
  ``R_x, R_y, R_z`` are the usual right-handed rotations about the *model* axes. Hence

  - positive **yaw** turns the face toward its own left: the nose tip ``(0, 0, 1)`` moves to
    model +x, i.e. to the viewer's right (larger pixel x);
  - positive **pitch** tilts the face down (looking down, chin toward the chest): the nose tip
    moves to model -y, i.e. down in the image (larger pixel y);
  - positive **roll** rotates the face counter-clockwise as seen in the image: the point
    ``(1, 0, 0)`` (face's left, viewer's right) moves up (smaller pixel y).

  The decomposition is unique for ``|pitch| < 90``; at ``|pitch| = 90`` (gimbal lock) roll is
  set to 0.

Shapes: every projection function takes ``X`` of shape (N, 3) or (B, N, 3) and returns (N, 2) or
(B, N, 2); Jacobians have shape (..., N, 2, n_params) and (..., N, 2, 3).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.spatial.transform import Rotation

from .errors import FitError, InputError

__all__ = [
    "R_FRONTAL",
    "Camera",
    "WeakPerspectiveCamera",
    "PinholeCamera",
    "ProjectiveCamera",
    "rotation_matrix",
    "rotation_matrix_jacobian",
    "axis_angle_from_matrix",
    "euler_from_rotation",
    "rotation_from_euler",
    "euler_from_axis_angle",
    "axis_angle_from_euler",
    "estimate_projective_dlt",
    "decompose_projective",
    "projective_to_pinhole",
    "estimate_weak_perspective",
    "estimate_pinhole",
    "reprojection_rmse",
    "camera_from_dict",
]

#: Rotation of a frontal, upright face: model (x left-of-face, y up, z to viewer) to OpenCV camera.
R_FRONTAL = np.diag([1.0, -1.0, -1.0])
R_FRONTAL.setflags(write=False)

_SMALL_ANGLE = 1e-3  # below this |rvec| the Rodrigues coefficients use their Taylor series
_COPLANAR_TOL = 1e-6  # relative smallest/largest singular value of centred points
_NULLSPACE_TOL = 1e-10  # relative second-smallest singular value of the DLT matrix


# --------------------------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]_x`` of vectors ``v`` (..., 3) -> (..., 3, 3)."""
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


_GENERATORS = _skew(np.eye(3))  # _GENERATORS[i] = [e_i]_x
_GENERATORS.setflags(write=False)


def _as_rvec(rvec: Any, name: str = "rvec") -> np.ndarray:
    r = np.asarray(rvec, dtype=float)
    if r.ndim == 0 or r.shape[-1] != 3:
        raise InputError(f"{name} must have shape (3,) or (B, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise InputError(f"{name} contains NaN or infinite values")
    return r


def rotation_matrix(rvec: Any) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (Rodrigues' formula).

    Implements ``R = I + sin(θ) [k]_x + (1 - cos θ) [k]_x²`` with ``θ = |rvec|``, ``k = rvec/θ``.

    Parameters
    ----------
    rvec : array_like, shape (3,) or (..., 3)
        Axis-angle vector(s) in radians.

    Returns
    -------
    ndarray, shape (3, 3) or (..., 3, 3)
    """
    r = _as_rvec(rvec)
    flat = np.array(r.reshape(-1, 3))  # writeable copy: scipy rejects read-only buffers
    R = Rotation.from_rotvec(flat).as_matrix()
    return R.reshape(r.shape[:-1] + (3, 3))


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
    """Axis-angle vector of a rotation matrix (inverse of :func:`rotation_matrix`).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (..., 3, 3)
        Proper rotation matrices (orthonormal to 1e-6, determinant +1).

    Returns
    -------
    ndarray, shape (3,) or (..., 3)
        Axis-angle vectors with angle in [0, π].

    Raises
    ------
    InputError
        If ``R`` is not a rotation matrix.
    """
    R = _check_rotation(R)
    out = Rotation.from_matrix(np.array(R.reshape(-1, 3, 3))).as_rotvec()
    return out.reshape(R.shape[:-2] + (3,))


def rotation_matrix_jacobian(rvec: Any) -> np.ndarray:
    """Analytic derivative of the Rodrigues rotation matrix with respect to ``rvec``.

    With ``K = [r]_x``, ``R = I + A(θ) K + B(θ) K²``, ``A = sin θ/θ``, ``B = (1 - cos θ)/θ²``,
    ``dR/dr_i = C r_i K + A [e_i]_x + D r_i K² + B ([e_i]_x K + K [e_i]_x)`` where
    ``C = A'/θ`` and ``D = B'/θ``. This equals Gallego & Yezzi (2015), Eq. (9), but stays exact
    at ``rvec = 0`` (Taylor series of ``A, B, C, D`` for ``θ < 1e-3``), where it gives
    ``dR/dr_i = [e_i]_x``.

    Parameters
    ----------
    rvec : array_like, shape (3,) or (..., 3)

    Returns
    -------
    ndarray, shape (3, 3, 3) or (..., 3, 3, 3)
        ``J[..., a, b, i] = dR[a, b] / d rvec[i]``.
    """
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
    K = _skew(r)  # (..., 3, 3)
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
    """Camera rotation of a head pose: ``R = R_FRONTAL @ R_y(yaw) @ R_x(pitch) @ R_z(roll)``.

    Parameters
    ----------
    yaw, pitch, roll : float or array_like (broadcast together)
        Degrees; signs as in the module docstring (positive yaw: face turns to its own left,
        positive pitch: face looks down, positive roll: counter-clockwise in the image).

    Returns
    -------
    ndarray, shape (3, 3) or (..., 3, 3)
    """
    y, p, r = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (yaw, pitch, roll)))
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise InputError("yaw/pitch/roll contain NaN or infinite values")
    ang = np.stack([y, p, r], axis=-1).reshape(-1, 3)
    Rh = Rotation.from_euler("YXZ", ang, degrees=True).as_matrix()
    return (R_FRONTAL @ Rh).reshape(y.shape + (3, 3))


def euler_from_rotation(R: Any) -> tuple:
    """Head pose ``(yaw, pitch, roll)`` in degrees of a camera rotation (inverse of
    :func:`rotation_from_euler`).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (..., 3, 3)
        Rotation from model to camera coordinates.

    Returns
    -------
    yaw, pitch, roll : float (or ndarray for batches)
        yaw and roll in (-180, 180], pitch in [-90, 90].
    """
    R = _check_rotation(R)
    Rh = R_FRONTAL @ R  # R_FRONTAL is its own inverse
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: roll set to 0, documented
        ang = Rotation.from_matrix(np.array(Rh.reshape(-1, 3, 3))).as_euler("YXZ", degrees=True)
    ang = ang.reshape(R.shape[:-2] + (3,))
    if ang.ndim == 1:
        return float(ang[0]), float(ang[1]), float(ang[2])
    return ang[..., 0], ang[..., 1], ang[..., 2]


def euler_from_axis_angle(rvec: Any) -> tuple:
    """Head pose ``(yaw, pitch, roll)`` in degrees of a camera rotation given as axis-angle."""
    return euler_from_rotation(rotation_matrix(rvec))


def axis_angle_from_euler(yaw: Any, pitch: Any, roll: Any) -> np.ndarray:
    """Axis-angle vector (radians) of the camera rotation of a head pose (degrees)."""
    return axis_angle_from_matrix(rotation_from_euler(yaw, pitch, roll))


# --------------------------------------------------------------------------------------------
# cameras
# --------------------------------------------------------------------------------------------


def _points(X: Any) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim not in (2, 3) or X.shape[-1] != 3:
        raise InputError(f"3D points must have shape (N, 3) or (B, N, 3), got {X.shape}")
    return X


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _frozen_array(value: Any, shape: tuple, name: str) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} contains NaN or infinite values")
    a.setflags(write=False)
    return a


def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _check_params(p: Any, n: int, cls: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape != (n,):
        raise InputError(f"{cls} parameters must have shape ({n},), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{cls} parameters contain NaN or infinite values")
    return p


def _rotation_jacobian_points(R_jac: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``d(R X)/d rvec`` for points X (..., N, 3) -> (..., N, 3, 3) (last axis: rvec)."""
    return np.einsum("abi,...nb->...nai", R_jac, X)


def _pose_entries(R: np.ndarray, rvec: np.ndarray) -> dict:
    yaw, pitch, roll = euler_from_rotation(R)
    return {
        "rotation": R.tolist(),
        "rvec": rvec.tolist(),
        "yaw": yaw,
        "pitch": pitch,
        "roll": roll,
    }


@runtime_checkable
class Camera(Protocol):
    """Interface shared by :class:`WeakPerspectiveCamera`, :class:`PinholeCamera` and
    :class:`ProjectiveCamera`."""

    @property
    def matrix(self) -> np.ndarray: ...  # (3, 4)
    @property
    def params(self) -> np.ndarray: ...
    @property
    def n_params(self) -> int: ...
    def with_params(self, p: Any) -> "Camera": ...
    def project(self, X: Any) -> np.ndarray: ...
    def jacobian_params(self, X: Any) -> np.ndarray: ...
    def jacobian_points(self, X: Any) -> np.ndarray: ...
    def linearize(self, X: Any) -> tuple: ...  # (x, jacobian_points, jacobian_params)
    def pose_dict(self) -> dict: ...
    def to_dict(self) -> dict: ...


class _Rotated:
    """The rotation ``R`` of a camera with an axis-angle ``rvec``, and its Jacobian, cached."""

    @cached_property
    def R(self) -> np.ndarray:
        """Rotation matrix (3, 3), read-only."""
        return _readonly(rotation_matrix(self.rvec))

    @cached_property
    def _R_jac(self) -> np.ndarray:
        return _readonly(rotation_matrix_jacobian(self.rvec))


@dataclass(frozen=True, eq=False)
class WeakPerspectiveCamera(_Rotated):
    """Scaled orthographic camera: ``x = scale * (R X)[:2] + t``.

    Parameters ``[rvec (3), scale, tx, ty]``. Since camera coordinates are OpenCV's (y down),
    ``x`` is directly in pixels.

    Attributes
    ----------
    rvec : ndarray, shape (3,)
        Axis-angle rotation, model to camera (radians).
    scale : float
        Pixels per model unit (> 0).
    t : ndarray, shape (2,)
        Image translation in pixels.
    """

    rvec: np.ndarray
    scale: float
    t: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "rvec", _frozen_array(self.rvec, (3,), "rvec"))
        object.__setattr__(self, "scale", _positive(self.scale, "scale"))
        object.__setattr__(self, "t", _frozen_array(self.t, (2,), "t"))

    @property
    def matrix(self) -> np.ndarray:
        """Affine camera matrix ``[[s R_1, tx], [s R_2, ty], [0, 0, 0, 1]]`` (H&Z Eq. 6.22)."""
        P = np.zeros((3, 4))
        P[:2, :3] = self.scale * self.R[:2]
        P[:2, 3] = self.t
        P[2, 3] = 1.0
        return P

    @property
    def n_params(self) -> int:
        return 6

    @property
    def params(self) -> np.ndarray:
        """``[rvec (3), scale, tx, ty]``."""
        return np.concatenate([self.rvec, [self.scale], self.t])

    def with_params(self, p: Any) -> "WeakPerspectiveCamera":
        """A camera with parameters ``p`` (as :attr:`params`)."""
        p = _check_params(p, 6, "WeakPerspectiveCamera")
        return WeakPerspectiveCamera(p[:3], p[3], p[4:6])

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2): ``x = s (R X)_{xy} + t``."""
        X = _points(X)
        return self.scale * (X @ self.R[:2].T) + self.t

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d params``, shape (..., N, 2, 6)."""
        X = _points(X)
        R = self.R
        J = np.zeros(X.shape[:-1] + (2, 6))
        J[..., :3] = self.scale * _rotation_jacobian_points(self._R_jac, X)[..., :2, :]
        J[..., 3] = X @ R[:2].T
        J[..., 0, 4] = 1.0
        J[..., 1, 5] = 1.0
        return J

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        X = _points(X)
        return np.broadcast_to(self.scale * self.R[:2], X.shape[:-1] + (2, 3)).copy()

    def linearize(self, X: Any):
        """Projections, ``d x / d X`` and ``d x / d params`` at once: (x, J_points, J_params)."""
        return self.project(X), self.jacobian_points(X), self.jacobian_params(X)

    def pose_dict(self) -> dict:
        """JSON-able pose: matrix, rotation, rvec (rad), yaw/pitch/roll (deg), translation, scale."""
        d = {"model": "weak_perspective", "matrix": self.matrix.tolist()}
        d.update(_pose_entries(self.R, self.rvec))
        d.update({"translation": self.t.tolist(), "scale": self.scale})
        return d

    def to_dict(self) -> dict:
        """JSON-able description; :func:`camera_from_dict` inverts it."""
        return self.pose_dict()


@dataclass(frozen=True, eq=False)
class PinholeCamera(_Rotated):
    """Pinhole camera: ``x = f (R X + t)_{xy} / (R X + t)_z + c`` (square pixels, no skew).

    Parameters are ``[rvec (3), t (3)]``, plus ``focal_length`` as 7th entry when
    ``estimate_focal`` is true (the principal point is never a parameter).

    Attributes
    ----------
    rvec : ndarray, shape (3,)
        Axis-angle rotation, model to camera (radians).
    t : ndarray, shape (3,)
        Translation in camera coordinates (model units); the camera centre in model
        coordinates is ``-R.T @ t``.
    focal_length : float
        In pixels (> 0).
    principal_point : ndarray, shape (2,)
        In pixels.
    estimate_focal : bool
        Whether :attr:`params` includes the focal length.

    Notes
    -----
    Points at or behind the camera (camera z <= 0) are projected by the formula anyway;
    use :meth:`depth` to check.
    """

    rvec: np.ndarray
    t: np.ndarray
    focal_length: float
    principal_point: np.ndarray
    estimate_focal: bool = False

    def __post_init__(self):
        object.__setattr__(self, "rvec", _frozen_array(self.rvec, (3,), "rvec"))
        object.__setattr__(self, "t", _frozen_array(self.t, (3,), "t"))
        object.__setattr__(self, "focal_length", _positive(self.focal_length, "focal_length"))
        object.__setattr__(self, "principal_point",
                           _frozen_array(self.principal_point, (2,), "principal_point"))
        object.__setattr__(self, "estimate_focal", bool(self.estimate_focal))

    @classmethod
    def for_image(cls, rvec: Any, t: Any, focal_length: float, width: int, height: int,
                  estimate_focal: bool = False) -> "PinholeCamera":
        """Camera for a ``width`` x ``height`` image with the principal point at its centre,
        ``((width - 1) / 2, (height - 1) / 2)`` (0-based pixel-centre coordinates)."""
        w, h = _positive(width, "width"), _positive(height, "height")
        return cls(rvec, t, focal_length, [(w - 1) / 2, (h - 1) / 2], estimate_focal)

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3)."""
        f, (cx, cy) = self.focal_length, self.principal_point
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    @property
    def matrix(self) -> np.ndarray:
        """Camera matrix ``K [R | t]`` (H&Z Eq. 6.8)."""
        return self.K @ np.column_stack([self.R, self.t])

    @property
    def camera_center(self) -> np.ndarray:
        """Camera centre in model coordinates, ``-R.T t``."""
        return -self.R.T @ self.t

    @property
    def n_params(self) -> int:
        return 7 if self.estimate_focal else 6

    @property
    def params(self) -> np.ndarray:
        """``[rvec (3), t (3)]`` (+ ``[focal_length]`` when ``estimate_focal``)."""
        p = [self.rvec, self.t] + ([[self.focal_length]] if self.estimate_focal else [])
        return np.concatenate(p)

    def with_params(self, p: Any) -> "PinholeCamera":
        """A camera with parameters ``p`` (as :attr:`params`); other fields kept."""
        p = _check_params(p, self.n_params, "PinholeCamera")
        f = p[6] if self.estimate_focal else self.focal_length
        return PinholeCamera(p[:3], p[3:6], f, self.principal_point, self.estimate_focal)

    def depth(self, X: Any) -> np.ndarray:
        """Camera z of the points (..., N); positive means in front of the camera."""
        X = _points(X)
        return X @ self.R[2] + self.t[2]

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2)."""
        X = _points(X)
        Xc = X @ self.R.T + self.t
        return self.focal_length * Xc[..., :2] / Xc[..., 2:3] + self.principal_point

    def _dproj(self, Xc: np.ndarray) -> np.ndarray:
        """``d x / d X_cam`` (..., N, 2, 3)."""
        z = Xc[..., 2]
        g = self.focal_length / z
        D = np.zeros(Xc.shape[:-1] + (2, 3))
        D[..., 0, 0] = g
        D[..., 1, 1] = g
        D[..., 0, 2] = -g * Xc[..., 0] / z
        D[..., 1, 2] = -g * Xc[..., 1] / z
        return D

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d params``, shape (..., N, 2, 6 or 7)."""
        X = _points(X)
        Xc = X @ self.R.T + self.t
        D = self._dproj(Xc)
        J = np.zeros(X.shape[:-1] + (2, self.n_params))
        J[..., :3] = D @ _rotation_jacobian_points(self._R_jac, X)
        J[..., 3:6] = D
        if self.estimate_focal:
            J[..., 6] = Xc[..., :2] / Xc[..., 2:3]
        return J

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        X = _points(X)
        R = self.R
        return self._dproj(X @ R.T + self.t) @ R

    def linearize(self, X: Any):
        """Projections, ``d x / d X`` and ``d x / d params`` at once: (x, J_points, J_params)."""
        return self.project(X), self.jacobian_points(X), self.jacobian_params(X)

    def pose_dict(self) -> dict:
        """JSON-able pose: matrix, rotation, rvec (rad), yaw/pitch/roll (deg), translation,
        camera centre, focal length and principal point (pixels)."""
        d = {"model": "pinhole", "matrix": self.matrix.tolist()}
        d.update(_pose_entries(self.R, self.rvec))
        d.update({
            "translation": self.t.tolist(),
            "camera_center": self.camera_center.tolist(),
            "focal_length": self.focal_length,
            "principal_point": self.principal_point.tolist(),
        })
        return d

    def to_dict(self) -> dict:
        """JSON-able description; :func:`camera_from_dict` inverts it."""
        d = self.pose_dict()
        d["estimate_focal"] = self.estimate_focal
        return d


@dataclass(frozen=True, eq=False)
class ProjectiveCamera:
    """General projective camera ``x ~ P [X; 1]`` (H&Z Eq. 6.11); parameters: P row-major.

    Attributes
    ----------
    P : ndarray, shape (3, 4)
    """

    P: np.ndarray

    def __post_init__(self):
        P = _frozen_array(self.P, (3, 4), "P")
        if np.linalg.matrix_rank(P) < 3:
            raise InputError("camera matrix P must have rank 3")
        object.__setattr__(self, "P", P)

    @property
    def matrix(self) -> np.ndarray:
        return self.P.copy()

    @property
    def n_params(self) -> int:
        return 12

    @property
    def params(self) -> np.ndarray:
        """The 12 entries of P, row-major."""
        return self.P.ravel().copy()

    def with_params(self, p: Any) -> "ProjectiveCamera":
        return ProjectiveCamera(_check_params(p, 12, "ProjectiveCamera").reshape(3, 4))

    @classmethod
    def _trusted(cls, P: np.ndarray) -> "ProjectiveCamera":
        """Construct without validation, for solvers updating an already valid camera by a
        small finite step (the caller checks the outcome's cost)."""
        obj = object.__new__(cls)
        P = np.array(P, dtype=float).reshape(3, 4)
        P.setflags(write=False)
        object.__setattr__(obj, "P", P)
        return obj

    def _homogeneous(self, X: np.ndarray):
        Xh = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)
        q = Xh @ self.P.T  # (..., N, 3)
        return Xh, q[..., :2] / q[..., 2:3], q[..., 2]

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2)."""
        return self._homogeneous(_points(X))[1]

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d vec(P)`` (row-major), shape (..., N, 2, 12)."""
        Xh, x, w = self._homogeneous(_points(X))
        Xw = Xh / w[..., None]
        J = np.zeros(Xh.shape[:-1] + (2, 12))
        J[..., 0, 0:4] = Xw
        J[..., 1, 4:8] = Xw
        J[..., 8:12] = -x[..., :, None] * Xw[..., None, :]
        return J

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        Xh, x, w = self._homogeneous(_points(X))
        M = self.P[:, :3]
        return (M[:2] - x[..., :, None] * M[2]) / w[..., None, None]

    def linearize(self, X: Any):
        """Projections and both Jacobians at once (one homogeneous pass).

        Returns
        -------
        x : ndarray (..., N, 2)
        J_points : ndarray (..., N, 2, 3)
        J_params : ndarray (..., N, 2, 12)
        """
        Xh, x, w = self._homogeneous(_points(X))
        M = self.P[:, :3]
        winv = 1.0 / w[..., None]
        Jx = (M[:2] - x[..., :, None] * M[2]) * winv[..., None]
        Xw = Xh * winv
        Jp = np.zeros(Xh.shape[:-1] + (2, 12))
        Jp[..., 0, 0:4] = Xw
        Jp[..., 1, 4:8] = Xw
        Jp[..., 8:12] = -x[..., :, None] * Xw[..., None, :]
        return x, Jx, Jp

    def pose_dict(self) -> dict:
        """JSON-able: the matrix and, for a finite camera (left 3x3 block invertible), its
        decomposition (see :func:`decompose_projective`): rotation, rvec, yaw/pitch/roll,
        translation, intrinsics ``K``, focal length (mean of fx, fy) and principal point.
        For an affine camera these entries are ``None``."""
        d: dict[str, Any] = {"model": "projective", "matrix": self.P.tolist()}
        try:
            K, R, t = decompose_projective(self.P)
        except InputError:
            d.update(dict.fromkeys(("rotation", "rvec", "yaw", "pitch", "roll", "translation",
                                    "intrinsics", "focal_length", "principal_point")))
            return d
        d.update(_pose_entries(R, axis_angle_from_matrix(R)))
        d.update({
            "translation": t.tolist(),
            "intrinsics": K.tolist(),
            "focal_length": float((K[0, 0] + K[1, 1]) / 2),
            "principal_point": K[:2, 2].tolist(),
        })
        return d

    def to_dict(self) -> dict:
        """JSON-able description; :func:`camera_from_dict` inverts it."""
        return self.pose_dict()


def camera_from_dict(d: Any) -> WeakPerspectiveCamera | PinholeCamera | ProjectiveCamera:
    """Rebuild a camera from its :meth:`to_dict` output.

    Parameters
    ----------
    d : dict
        With ``"model"`` one of ``weak_perspective``, ``pinhole``, ``projective``.

    Returns
    -------
    Camera

    Raises
    ------
    InputError
        On a missing key, unknown model or bad value.
    """
    if not isinstance(d, dict):
        raise InputError(f"camera description must be a mapping, got {type(d).__name__}")
    model = d.get("model")
    try:
        if model == "weak_perspective":
            return WeakPerspectiveCamera(d["rvec"], d["scale"], d["translation"])
        if model == "pinhole":
            return PinholeCamera(d["rvec"], d["translation"], d["focal_length"],
                                 d["principal_point"], bool(d.get("estimate_focal", False)))
        if model == "projective":
            return ProjectiveCamera(d["matrix"])
    except KeyError as e:
        raise InputError(f"camera description ({model}) lacks the key {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(f"bad camera description ({model}): {e}") from None
    raise InputError(f"unknown camera model {model!r} (expected weak_perspective, pinhole "
                     "or projective)")


# --------------------------------------------------------------------------------------------
# estimation
# --------------------------------------------------------------------------------------------


def _correspondences(X: Any, x: Any, weights: Any, min_points: int, what: str):
    X = np.asarray(X, dtype=float)
    x = np.asarray(x, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"{what}: 3D points must have shape (N, 3), got {X.shape}")
    if x.ndim != 2 or x.shape[1] != 2:
        raise InputError(f"{what}: image points must have shape (N, 2), got {x.shape}")
    if len(X) != len(x):
        raise InputError(f"{what}: {len(X)} 3D points but {len(x)} image points")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(x))):
        raise InputError(f"{what}: points contain NaN or infinite values")
    if weights is None:
        w = np.ones(len(X))
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (len(X),):
            raise InputError(f"{what}: weights must have shape ({len(X)},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"{what}: weights must be finite and non-negative")
    n_used = int(np.count_nonzero(w > 0))
    if n_used < min_points:
        raise InputError(f"{what} needs at least {min_points} point correspondences "
                         f"(with positive weight), got {n_used}")
    return X, x, w


def _check_spread(X: np.ndarray, w: np.ndarray, what: str, dims: int) -> None:
    """Raise InputError when the (weighted) points are all equal, collinear or (3D) coplanar."""
    used = w > 0
    Y = X[used] - np.average(X[used], axis=0, weights=w[used])
    s = np.linalg.svd(Y * np.sqrt(w[used])[:, None], compute_uv=False)
    kind = "3D points" if dims == 3 else "image points"
    if s[0] <= 1e-12 * max(1.0, np.abs(X[used]).max()):
        raise InputError(f"{what}: all {kind} coincide")
    if s[1] < _COPLANAR_TOL * s[0]:
        raise InputError(f"{what}: the {kind} are collinear (degenerate configuration)")
    if dims == 3 and s[2] < _COPLANAR_TOL * s[0]:
        raise InputError(f"{what}: the 3D points are coplanar (degenerate configuration)")


def _normaliser(Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Isotropic similarity (H&Z §4.4.4) moving the weighted centroid to 0 and the mean
    distance to sqrt(dim)."""
    d = Y.shape[1]
    wsum = w.sum()
    c = (w @ Y) / wsum
    mean_dist = (w @ np.sqrt(np.einsum("ij,ij->i", Y - c, Y - c))) / wsum
    s = math.sqrt(d) / mean_dist
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


def estimate_projective_dlt(X: Any, x: Any, weights: Any = None, validate: bool = True) -> np.ndarray:
    """Camera matrix from 3D-2D correspondences by the normalised DLT (H&Z Algorithm 7.1).

    Both point sets are normalised isotropically (centroid at 0, mean distance sqrt(3) resp.
    sqrt(2)), the homogeneous system ``A p = 0`` (two rows per point) is solved by SVD and the
    normalisation is undone. The result is scaled so that ``|P[2, :3]| = 1`` and
    ``det P[:, :3] > 0``; then ``P[2] @ [X; 1]`` is the depth of ``X`` (positive in front).

    Parameters
    ----------
    X : array_like, shape (N, 3)
        3D points, N >= 6, not all on one plane.
    x : array_like, shape (N, 2)
        Their pixel positions.
    weights : array_like, shape (N,), optional
        Non-negative weights multiplying each point's squared algebraic residual (0 drops it).
    validate : bool
        Check shapes, finiteness and degeneracy first (default). An iterative caller that has
        validated the same point configuration once may pass False to skip the checks.

    Returns
    -------
    ndarray, shape (3, 4)

    Raises
    ------
    InputError
        Fewer than 6 points, NaN/inf, mismatched shapes, 3D points collinear or coplanar,
        image points collinear, or a solution that is not unique (second-smallest singular
        value of the DLT matrix below 1e-10 relative).
    """
    what = "projective DLT"
    if validate:
        X, x, w = _correspondences(X, x, weights, 6, what)
        _check_spread(X, w, what, 3)
        _check_spread(x, w, what, 2)
        used = w > 0
        X, x, w = X[used], x[used], w[used]
    else:
        X, x = np.asarray(X, dtype=float), np.asarray(x, dtype=float)
        w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=float)
    U = _normaliser(X, w)
    T = _normaliser(x, w)
    n = len(X)
    A = np.zeros((2 * n, 12))
    Xh = A[:n, 0:4]  # rows u: [Xh, 0, -u Xh]; rows v: [0, Xh, -v Xh]
    Xh[:, :3] = X * U[0, 0] + U[:3, 3]
    Xh[:, 3] = 1.0
    A[n:, 4:8] = Xh
    xn = x * T[0, 0] + T[:2, 2]
    A[:n, 8:12] = -xn[:, :1] * Xh
    A[n:, 8:12] = -xn[:, 1:] * Xh
    if weights is not None:
        sw = np.sqrt(w)
        A *= np.concatenate([sw, sw])[:, None]
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s[-2] < _NULLSPACE_TOL * s[0]:
        raise InputError(f"{what}: the correspondences do not determine a unique camera "
                         "(degenerate configuration)")
    Pn = Vt[-1].reshape(3, 4)
    P = np.linalg.solve(T, Pn @ U)
    n3 = np.linalg.norm(P[2, :3])
    P = P / (n3 if n3 > 1e-12 * np.linalg.norm(P) else np.linalg.norm(P))
    det = np.linalg.det(P[:, :3])
    if abs(det) > 1e-12:
        sign = np.sign(det)
    else:  # affine-like: make the points' homogeneous coordinate positive
        sign = np.sign(np.mean(np.column_stack([X, np.ones(len(X))]) @ P[2])) or 1.0
    return P * sign


def decompose_projective(P: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a finite camera ``P ~ K [R | t]`` (H&Z §6.2.4) by RQ decomposition.

    ``P`` is first negated if ``det P[:, :3] < 0``; then ``K`` is made to have a positive
    diagonal (flipping signs of rows of ``R``) and ``K[2, 2] = 1``, which makes ``det R = +1``.
    With that sign, points with ``P[2] @ [X; 1] > 0`` are in front of the camera.

    Parameters
    ----------
    P : array_like, shape (3, 4)

    Returns
    -------
    K : ndarray (3, 3)
        Upper triangular, positive diagonal, ``K[2, 2] = 1`` (may have skew ``K[0, 1]``).
    R : ndarray (3, 3)
        Rotation, model to camera.
    t : ndarray (3,)
        Translation, ``X_cam = R X + t``.

    Raises
    ------
    InputError
        If ``P`` is not 3 x 4 finite, or its left 3 x 3 block is singular (an affine camera
        or a degenerate matrix).
    """
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise InputError(f"camera matrix must be a finite 3x4 array, got shape {P.shape}")
    M = P[:, :3]
    det = np.linalg.det(M)
    scale = np.linalg.norm(M)
    if scale == 0 or abs(det) <= 1e-12 * scale**3:
        raise InputError("camera matrix is not a finite camera (left 3x3 block singular); "
                         "cannot decompose into K, R, t")
    if det < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R
    lam = K[2, 2]
    K = K / lam
    t = np.linalg.solve(K, P[:, 3] / lam)
    return K, R, t


def projective_to_pinhole(P: Any, estimate_focal: bool = False) -> PinholeCamera:
    """Nearest :class:`PinholeCamera` of a finite projective camera.

    Decomposes ``P`` (:func:`decompose_projective`) and keeps ``R``, ``t``, the principal point
    ``K[:2, 2]`` and the focal length ``(fx + fy) / 2``; the skew ``K[0, 1]`` and the aspect
    ratio ``fy / fx`` are discarded, so the result reproduces ``P`` exactly only if ``K`` has
    no skew and square pixels.

    Parameters
    ----------
    P : array_like, shape (3, 4)
    estimate_focal : bool
        Passed on to the camera.

    Returns
    -------
    PinholeCamera
    """
    K, R, t = decompose_projective(P)
    f = (K[0, 0] + K[1, 1]) / 2
    return PinholeCamera(axis_angle_from_matrix(R), t, f, K[:2, 2], estimate_focal)


def _nearest_rotation_rows(A: np.ndarray) -> tuple[np.ndarray, float]:
    """Nearest ``s [r1; r2]`` (orthonormal rows) to a 2x3 matrix ``A`` in the Frobenius norm."""
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    R2 = U @ Vt
    R = np.vstack([R2, np.cross(R2[0], R2[1])])
    return R, float(sv.mean())


def estimate_weak_perspective(X: Any, x: Any, weights: Any = None,
                              refine: bool = False) -> WeakPerspectiveCamera:
    """Closed-form weak-perspective camera, e.g. as an initialisation.

    Solves the (weighted) affine least squares ``x ≈ A X + b`` (H&Z Algorithm 7.2, Gold
    Standard for affine cameras, with centred points), then replaces ``A`` by the nearest
    scaled rotation ``s R[:2]`` (SVD ``A = U Σ V^T`` -> ``R[:2] = U V^T``, ``s = mean(Σ)``,
    ``R[2] = R[0] x R[1]``) and sets ``t = x̄ - s R[:2] X̄``.

    Parameters
    ----------
    X : array_like, shape (N, 3)
        3D points, N >= 4, not coplanar.
    x : array_like, shape (N, 2)
    weights : array_like, shape (N,), optional
        Non-negative weights of the squared residuals.
    refine : bool
        If true, polish the closed-form result by nonlinear least squares of the reprojection
        error (analytic Jacobian).

    Returns
    -------
    WeakPerspectiveCamera

    Raises
    ------
    InputError
        Too few points, NaN/inf, coplanar 3D points or collinear image points.
    """
    what = "weak-perspective estimate"
    X, x, w = _correspondences(X, x, weights, 4, what)
    _check_spread(X, w, what, 3)
    _check_spread(x, w, what, 2)
    Xm = np.average(X, axis=0, weights=w)
    xm = np.average(x, axis=0, weights=w)
    sw = np.sqrt(w)[:, None]
    At, *_ = np.linalg.lstsq((X - Xm) * sw, (x - xm) * sw, rcond=None)
    R, s = _nearest_rotation_rows(At.T)
    cam = WeakPerspectiveCamera(axis_angle_from_matrix(R), s, xm - s * R[:2] @ Xm)
    if refine:
        cam, _ = _refine(cam, X, x, w)
    return cam


def _refine(cam, X, x, w, loss: str = "linear", f_scale: float = 1.0, focal_range=None):
    """Minimise the weighted reprojection error over ``cam.params`` (analytic Jacobian); an
    estimated focal length stays inside ``focal_range`` (lo, hi) when given."""
    sw = np.sqrt(w)[:, None, None]

    def fun(p):
        return ((cam.with_params(p).project(X) - x) * sw[..., 0]).ravel()

    def jac(p):
        return (cam.with_params(p).jacobian_params(X) * sw).reshape(-1, cam.n_params)

    # keep the scale / focal length positive during the iterations (bounded trust region)
    p0 = cam.params
    lower = np.full(cam.n_params, -np.inf)
    upper = np.full(cam.n_params, np.inf)
    if isinstance(cam, WeakPerspectiveCamera):
        lower[3] = 1e-6 * p0[3]
    elif isinstance(cam, PinholeCamera) and cam.estimate_focal:
        lower[6] = 1e-6 * p0[6]
        if focal_range is not None:
            lower[6], upper[6] = focal_range
            p0 = p0.copy()
            p0[6] = min(max(p0[6], focal_range[0] * (1 + 1e-9)), focal_range[1] * (1 - 1e-9))
    res = scipy.optimize.least_squares(fun, p0, jac=jac, bounds=(lower, upper), method="trf",
                                       loss=loss, f_scale=f_scale, x_scale="jac", ftol=1e-14,
                                       xtol=1e-14, gtol=1e-14, max_nfev=200)
    try:
        return cam.with_params(res.x), float(res.cost)
    except InputError:  # e.g. a negative scale or focal length: keep the start
        return cam, math.inf


def estimate_pinhole(X: Any, x: Any, focal_length: float | None, principal_point: Any, *,
                     weights: Any = None, initial: PinholeCamera | None = None,
                     loss: str = "linear", f_scale: float = 1.0,
                     focal_range: tuple[float, float] | None = None) -> PinholeCamera:
    """Pinhole pose (and optionally focal length) minimising the reprojection error.

    Minimises ``sum_i w_i |project(X_i) - x_i|²`` (or a robust ``loss`` of it) over
    ``[rvec, t]`` (+ ``f`` when ``focal_length`` is None) with
    :func:`scipy.optimize.least_squares` and the analytic Jacobian. Starts are (a) the
    normalised DLT decomposed into ``R`` and camera centre (:func:`estimate_projective_dlt`),
    (b) the closed-form weak-perspective camera lifted to depth ``f / s``, and (c) ``initial``
    if given; the solution with the lowest cost that has all points in front wins.

    Parameters
    ----------
    X : array_like, shape (N, 3)
        3D points (N >= 4; N >= 6 when the focal length is estimated).
    x : array_like, shape (N, 2)
        Pixel positions.
    focal_length : float or None
        Known focal length in pixels, or None to estimate it.
    principal_point : array_like, shape (2,)
        Known principal point in pixels (e.g. ``((w-1)/2, (h-1)/2)``).
    weights : array_like, shape (N,), optional
        Non-negative weights of the squared residuals.
    initial : PinholeCamera, optional
        An extra starting point.
    loss, f_scale
        Passed to :func:`scipy.optimize.least_squares` (e.g. ``"huber"``, pixels).
    focal_range : (float, float), optional
        Bounds (pixels) of an estimated focal length: a nearly orthographic view leaves it
        undetermined and it would run towards infinity.

    Returns
    -------
    PinholeCamera
        With ``estimate_focal`` set when the focal length was estimated.

    Raises
    ------
    InputError
        Bad points or options (see :func:`estimate_projective_dlt`).
    FitError
        If no start converges to a pose with all points in front of the camera.
    """
    what = "pinhole pose estimate"
    estimate_focal = focal_length is None
    X, x, w = _correspondences(X, x, weights, 6 if estimate_focal else 4, what)
    if principal_point is None:
        raise InputError(f"{what}: principal_point is required (e.g. the image centre)")
    c = _frozen_array(principal_point, (2,), "principal_point")
    f0 = None if estimate_focal else _positive(focal_length, "focal_length")

    starts: list[PinholeCamera] = []
    dlt_error: InputError | None = None
    try:
        K, R, t = decompose_projective(estimate_projective_dlt(X, x, w))
        if f0 is None:
            f_dlt = (K[0, 0] + K[1, 1]) / 2
            f_start = f_dlt if f_dlt > 0 else None
        else:
            f_start = f0
        if f_start is not None:
            C = -R.T @ t
            starts.append(PinholeCamera(axis_angle_from_matrix(R), -R @ C, f_start, c,
                                        estimate_focal))
    except InputError as e:
        dlt_error = e
    if f0 is None and not starts and focal_range is not None:
        # no finite DLT camera (e.g. an exactly orthographic view): start the focal length
        # inside its range, from the weak-perspective pose
        f0_range = math.sqrt(focal_range[0] * focal_range[1])
    else:
        f0_range = None
    if f0 is not None or starts or f0_range is not None:
        f_start = f0 if f0 is not None else (starts[0].focal_length if starts else f0_range)
        weak = estimate_weak_perspective(X, x, w)
        tz = f_start / weak.scale
        t_xy = (weak.t - c) / weak.scale
        starts.append(PinholeCamera(weak.rvec, [t_xy[0], t_xy[1], tz], f_start, c,
                                    estimate_focal))
    if initial is not None:
        starts.append(PinholeCamera(initial.rvec, initial.t, initial.focal_length, c,
                                    estimate_focal))
    if not starts:
        raise dlt_error or InputError(f"{what}: no usable starting point")

    best, best_cost = None, math.inf
    for start in starts:
        cam, cost = _refine(start, X, x, w, loss, f_scale, focal_range if estimate_focal else None)
        if cost < best_cost and np.all(cam.depth(X) > 0):
            best, best_cost = cam, cost
    if best is None:
        raise FitError(f"{what}: no pose with all points in front of the camera was found")
    return best


def reprojection_rmse(camera: Camera, X: Any, x: Any) -> float:
    """Root-mean-square pixel distance between ``camera.project(X)`` and ``x``.

    Parameters
    ----------
    camera : Camera
    X : array_like, shape (N, 3)
    x : array_like, shape (N, 2)

    Returns
    -------
    float
    """
    d = camera.project(X) - np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))
