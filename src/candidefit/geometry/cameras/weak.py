"""The weak-perspective (scaled orthographic) camera."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np

from candidefit.geometry.cameras.base import (
    _frozen_array,
    _points,
    _pose_entries,
    _positive,
    _Rotated,
    _rotation_jacobian_points,
    _rotation_vector,
    _set,
)


@dataclass(frozen=True, eq=False)
class WeakPerspectiveCamera(_Rotated):
    """Scaled orthographic camera ``x = scale · (R X)[:2] + t``; parameters ``[rvec (3), scale, tx, ty]``.

    ``rvec`` is the axis-angle rotation, model to camera (radians); ``scale`` pixels per model
    unit (> 0); ``t`` the image translation (pixels).

    >>> cam = WeakPerspectiveCamera([0.0, 0.0, 0.0], 100.0, [320.0, 240.0])
    >>> cam.project([[0.5, -0.5, 2.0]]).tolist()
    [[370.0, 190.0]]
    """

    kind: ClassVar[str] = "weak"
    model_name: ClassVar[str] = "weak_perspective"
    min_points: ClassVar[int] = 4
    needs_3d_points: ClassVar[bool] = False
    uses_focal_length: ClassVar[bool] = False

    rvec: np.ndarray
    scale: float
    t: np.ndarray

    def __post_init__(self):
        _set(self, rvec=_rotation_vector(self.rvec), scale=_positive(self.scale, "scale"),
             t=_frozen_array(self.t, (2,), "t"))

    @property
    def matrix(self) -> np.ndarray:
        """Affine camera matrix ``[[s R_1, tx], [s R_2, ty], [0, 0, 0, 1]]`` (H&Z Eq. 6.22)."""
        return np.vstack([np.column_stack([self.scale * self.R[:2], self.t]), [0.0, 0.0, 0.0, 1.0]])

    @property
    def n_params(self) -> int:
        return 6

    @property
    def params(self) -> np.ndarray:
        """``[rvec (3), scale, tx, ty]``."""
        return np.concatenate([self.rvec, [self.scale], self.t])

    def with_params(self, p: Any) -> WeakPerspectiveCamera:
        """A camera with parameters ``p`` (as :attr:`params`), ``rvec`` kept as given."""
        p = self._params(p)
        return WeakPerspectiveCamera(p[:3], p[3], p[4:6])._in_chart(p[:3])

    @classmethod
    def estimate(cls, X: Any, x: Any, *, weights: Any = None) -> WeakPerspectiveCamera:
        """Closed-form camera from correspondences (H&Z Algorithm 7.2):
        :func:`~candidefit.geometry.estimation.estimate_weak_perspective`."""
        from candidefit.geometry.estimation import estimate_weak_perspective

        return estimate_weak_perspective(X, x, weights)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of each parameter: the scale must exceed 0 (open bound)."""
        lower = np.full(6, -np.inf)
        lower[3] = 0.0
        return lower, np.full(6, np.inf)

    def stepped(self, delta: Any) -> Self:
        """The camera with parameters ``params + delta`` (the solver's update); InputError
        (``param="delta"``) if the scale would not stay positive or a parameter finite."""
        d = self._delta(delta)
        return self._stepped_pose(d, slice(4, 6), scale=self.scale + float(d[3]))

    def step_basis(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """``diag(1, 1, 1, r, r, r)``: steps of the scale and translation in units of the image points'
        RMS radius ``r`` (their Jacobian columns then grow with the points' size as the rotation's do).

        >>> WeakPerspectiveCamera([0.0, 0.0, 0.0], 1.0, [0.0, 0.0]).step_basis(np.zeros(2), 5.0).diagonal().tolist()
        [1.0, 1.0, 1.0, 5.0, 5.0, 5.0]
        """
        return np.diag([1.0, 1.0, 1.0] + [radius or 1.0] * 3)

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2): ``x = s (R X)_{xy} + t``."""
        return self.scale * (_points(X) @ self.R[:2].T) + self.t

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d params``, shape (..., N, 2, 6)."""
        X = _points(X)
        J = np.zeros(X.shape[:-1] + (2, 6))
        J[..., :3] = self.scale * _rotation_jacobian_points(self._R_jac, X)[..., :2, :]
        J[..., 3] = X @ self.R[:2].T
        J[..., 0, 4] = 1.0
        J[..., 1, 5] = 1.0
        return J

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        X = _points(X)
        return np.broadcast_to(self.scale * self.R[:2], X.shape[:-1] + (2, 3)).copy()

    def to_dict(self) -> dict:
        """JSON-able: matrix, rotation, rvec (rad), yaw/pitch/roll (deg), translation, scale."""
        return {"model": self.model_name, "matrix": self.matrix.tolist(), **_pose_entries(self.R, self.rvec),
                "translation": self.t.tolist(), "scale": self.scale}

    @classmethod
    def from_dict(cls, d: dict) -> Self:
        """The camera of a :meth:`to_dict` output (keys ``rvec``, ``scale``, ``translation``)."""
        return cls(d["rvec"], d["scale"], d["translation"])
