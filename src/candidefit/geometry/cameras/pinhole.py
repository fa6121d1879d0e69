"""The pinhole camera (square pixels, no skew)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np

from candidefit.errors import InputError
from candidefit.geometry.cameras.base import (
    _focal_in_range,
    _focal_range,
    _frozen_array,
    _image_centre,
    _points,
    _pose_entries,
    _positive,
    _Rotated,
    _rotation_jacobian_points,
    _rotation_vector,
    _set,
)


def projection_jacobian(focal_length: float, Xc: np.ndarray) -> np.ndarray:
    """``d x / d X_cam`` (..., N, 2, 3) of ``x = f·X_cam[:2] / X_cam[2] + c`` at camera points ``Xc``."""
    z = Xc[..., 2]
    g = focal_length / z
    D = np.zeros(Xc.shape[:-1] + (2, 3))
    D[..., 0, 0] = g
    D[..., 1, 1] = g
    D[..., 0, 2] = -g * Xc[..., 0] / z
    D[..., 1, 2] = -g * Xc[..., 1] / z
    return D


@dataclass(frozen=True, eq=False)
class PinholeCamera(_Rotated):
    """Pinhole camera ``x = f (R X + t)_{xy} / (R X + t)_z + c``; parameters ``[rvec (3), t (3)]``,
    plus the focal length as 7th when ``estimate_focal``.

    ``t`` is in camera coordinates (model units; the centre is ``-R.T @ t``), ``focal_length``
    and ``principal_point`` in pixels; ``focal_range`` bounds an estimated focal length
    (:meth:`bounds`, kept by :meth:`with_params` and :meth:`stepped`). Points at or behind the
    camera are projected by the formula anyway: :meth:`depth` tells.

    >>> cam = PinholeCamera([0.0, 0.0, 0.0], [0.0, 0.0, 10.0], 1000.0, [320.0, 240.0])
    >>> cam.project([[1.0, -0.5, 0.0]]).tolist()
    [[420.0, 190.0]]
    >>> PinholeCamera.from_dict(cam.to_dict()).focal_length
    1000.0
    """

    kind: ClassVar[str] = "pinhole"
    model_name: ClassVar[str] = "pinhole"
    min_points: ClassVar[int] = 4  # 6 when the focal length is estimated
    needs_3d_points: ClassVar[bool] = False
    uses_focal_length: ClassVar[bool] = True

    rvec: np.ndarray
    t: np.ndarray
    focal_length: float
    principal_point: np.ndarray
    estimate_focal: bool = False
    focal_range: tuple[float, float] | None = None

    def __post_init__(self):
        _set(self, rvec=_rotation_vector(self.rvec), t=_frozen_array(self.t, (3,), "t"),
             focal_length=_positive(self.focal_length, "focal_length"),
             principal_point=_frozen_array(self.principal_point, (2,), "principal_point"),
             estimate_focal=bool(self.estimate_focal), focal_range=_focal_range(self.focal_range))

    @classmethod
    def for_image(cls, rvec: Any, t: Any, focal_length: float, width: int, height: int,
                  estimate_focal: bool = False, focal_range: tuple[float, float] | None = None) -> PinholeCamera:
        """Camera for a ``width`` x ``height`` image, the principal point at its centre ``((w-1)/2, (h-1)/2)``."""
        return cls(rvec, t, focal_length, np.array(_image_centre((width, height))), estimate_focal, focal_range)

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
        return np.concatenate([self.rvec, self.t] + ([[self.focal_length]] if self.estimate_focal else []))

    def with_params(self, p: Any) -> PinholeCamera:
        """A camera with parameters ``p`` (as :attr:`params`), other fields kept, ``rvec`` as given."""
        p = self._params(p)
        f = p[6] if self.estimate_focal else self.focal_length
        return PinholeCamera(p[:3], p[3:6], f, self.principal_point, self.estimate_focal,
                             self.focal_range)._in_chart(p[:3])

    @classmethod
    def estimate(cls, X: Any, x: Any, *, weights: Any = None, image_size: Any = None,
                 focal_length: float | None = None, principal_point: Any = None,
                 focal_range: tuple[float, float] | None = None) -> PinholeCamera:
        """Pose (and focal length when ``focal_length`` is None, within ``focal_range``) minimising
        the reprojection error: :func:`~candidefit.geometry.estimation.estimate_pinhole`; the
        principal point defaults to the centre of ``image_size`` ``(width, height)``.

        Raises
        ------
        InputError
            Neither ``principal_point`` nor ``image_size`` (``param="image_size"``), too few
            points, bad values or a degenerate configuration.
        FitError
            If no pose with all points in front of the camera is found.
        """
        from candidefit.geometry.estimation import estimate_pinhole

        if principal_point is None:
            if image_size is None:
                raise InputError("the pinhole camera needs image_size (whose centre is the principal point) "
                                 "or principal_point", param="image_size")
            principal_point = _image_centre(image_size)
        return estimate_pinhole(X, x, focal_length, principal_point, weights=weights, focal_range=focal_range)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of each parameter: an estimated focal length lies in
        :attr:`focal_range` when set, else above 0 (open bound); the pose is free."""
        lower, upper = np.full(self.n_params, -np.inf), np.full(self.n_params, np.inf)
        if self.estimate_focal:
            lower[6], upper[6] = self.focal_range if self.focal_range is not None else (0.0, np.inf)
        return lower, upper

    def stepped(self, delta: Any) -> Self:
        """The camera with parameters ``params + delta`` (the solver's update), an estimated focal length
        clipped to :attr:`focal_range`; InputError (``param="delta"``) if it would not stay positive or
        a parameter finite."""
        d = self._delta(delta)
        f = _focal_in_range(self.focal_length + float(d[6]), self.focal_range) if self.estimate_focal \
            else self.focal_length
        return self._stepped_pose(d, slice(3, 6), focal_length=f)

    def depth(self, X: Any) -> np.ndarray:
        """Camera z of the points (..., N); positive means in front of the camera."""
        return _points(X) @ self.R[2] + self.t[2]

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2)."""
        Xc = _points(X) @ self.R.T + self.t
        return self.focal_length * Xc[..., :2] / Xc[..., 2:3] + self.principal_point

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d params``, shape (..., N, 2, 6 or 7)."""
        X = _points(X)
        Xc = X @ self.R.T + self.t
        D = projection_jacobian(self.focal_length, Xc)
        J = np.zeros(X.shape[:-1] + (2, self.n_params))
        J[..., :3] = D @ _rotation_jacobian_points(self._R_jac, X)
        J[..., 3:6] = D
        if self.estimate_focal:
            J[..., 6] = Xc[..., :2] / Xc[..., 2:3]
        return J

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        return projection_jacobian(self.focal_length, _points(X) @ self.R.T + self.t) @ self.R

    def to_dict(self) -> dict:
        """JSON-able: matrix, rotation, rvec (rad), yaw/pitch/roll (deg), translation, camera
        centre, focal length, principal point (pixels), ``estimate_focal``, ``focal_range``."""
        return {"model": self.model_name, "matrix": self.matrix.tolist(), **_pose_entries(self.R, self.rvec),
                "translation": self.t.tolist(), "camera_center": self.camera_center.tolist(),
                "focal_length": self.focal_length, "principal_point": self.principal_point.tolist(),
                "estimate_focal": self.estimate_focal,
                "focal_range": None if self.focal_range is None else list(self.focal_range)}

    @classmethod
    def from_dict(cls, d: dict) -> Self:
        """The camera of a :meth:`to_dict` output (``estimate_focal``, ``focal_range`` optional)."""
        return cls(d["rvec"], d["translation"], d["focal_length"], d["principal_point"],
                   bool(d.get("estimate_focal", False)), d.get("focal_range"))
