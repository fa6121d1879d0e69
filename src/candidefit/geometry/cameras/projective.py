"""The general projective camera and its RQ decomposition."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np
import scipy.linalg

from candidefit.errors import InputError
from candidefit.geometry.cameras.base import (
    _CameraBase,
    _frozen_array,
    _plain_points,
    _points,
    _pose_entries,
    _readonly,
)
from candidefit.geometry.kernels import linearize_points, project_points
from candidefit.geometry.rotations import axis_angle_from_matrix

#: :func:`has_full_rank` decides from the minors alone when ``‖C‖ / ‖P‖_F³`` exceeds this (far above
#: the minors' rounding error, ~1e-15, and above ``matrix_rank``'s tolerance 4ε on σ₃/σ₁).
_MINOR_RANK_TOL = 1e-8
_I4 = np.eye(4)  # the identity of step_basis's Kronecker product


def has_full_rank(P: np.ndarray) -> bool:
    """Whether a finite 3 x 4 camera matrix has rank 3, as ``np.linalg.matrix_rank(P) == 3``
    decides it, from its four 3 x 3 minors (the camera centre, H&Z §6.2.4) where they suffice:
    by Cauchy–Binet ``σ₃/σ₁ ≥ ‖C‖ / ‖P‖_F³``; below :data:`_MINOR_RANK_TOL` the SVD decides.

    >>> has_full_rank(np.eye(3, 4)), has_full_rank(np.zeros((3, 4)))
    (True, False)
    """
    (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = P.tolist()
    # 2 x 2 minors of the last two rows, then the four 3 x 3 minors by expansion along the first row
    m01, m02, m03 = b0 * c1 - b1 * c0, b0 * c2 - b2 * c0, b0 * c3 - b3 * c0
    m12, m13, m23 = b1 * c2 - b2 * c1, b1 * c3 - b3 * c1, b2 * c3 - b3 * c2
    d0 = a1 * m23 - a2 * m13 + a3 * m12  # columns 1, 2, 3
    d1 = a0 * m23 - a2 * m03 + a3 * m02  # columns 0, 2, 3
    d2 = a0 * m13 - a1 * m03 + a3 * m01  # columns 0, 1, 3
    d3 = a0 * m12 - a1 * m02 + a2 * m01  # columns 0, 1, 2
    f2 = (a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3 + b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3
          + c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3)
    if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3) > _MINOR_RANK_TOL * f2 * math.sqrt(f2):
        return True
    return bool(np.linalg.matrix_rank(P) >= 3)


@dataclass(frozen=True, eq=False)
class ProjectiveCamera(_CameraBase):
    """General projective camera ``x ~ P [X; 1]`` (H&Z Eq. 6.11), P (3, 4) of rank 3; parameters: P row-major.

    >>> cam = ProjectiveCamera([[2.0, 0, 0, 1], [0, 2.0, 0, 1], [0, 0, 0, 1]])
    >>> cam.project([[1.0, 2.0, 5.0]]).tolist()
    [[3.0, 5.0]]
    """

    kind: ClassVar[str] = "projective"
    model_name: ClassVar[str] = "projective"
    min_points: ClassVar[int] = 6
    needs_3d_points: ClassVar[bool] = True
    uses_focal_length: ClassVar[bool] = False

    P: np.ndarray

    def __post_init__(self):
        P = _frozen_array(self.P, (3, 4), "P")
        if not has_full_rank(P):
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

    def with_params(self, p: Any) -> ProjectiveCamera:
        return ProjectiveCamera(self._params(p).reshape(3, 4))

    def normalized(self) -> Self:
        """This camera (no rotation vector to normalise)."""
        return self

    @classmethod
    def estimate(cls, X: Any, x: Any, *, weights: Any = None, validate: bool = True) -> Self:
        """The normalised DLT (H&Z Algorithm 7.1):
        :func:`~candidefit.geometry.estimation.estimate_projective_dlt`; ``validate=False`` skips
        the checks of the points (an iterative caller that checked them once)."""
        from candidefit.geometry.estimation import estimate_projective_dlt

        return cls(estimate_projective_dlt(X, x, weights, validate=validate))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of each parameter: none (P is defined up to scale)."""
        return np.full(12, -np.inf), np.full(12, np.inf)

    def stepped(self, delta: Any) -> Self:
        """The camera ``P + delta`` (row-major): neither the rank nor finiteness is checked (a
        non-finite step gives a non-finite cost, which the solver rejects)."""
        d = self._delta(delta)
        return self._unchecked(P=_readonly(self.P + d.reshape(3, 4)))

    def step_basis(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """``kron(T⁻¹, I₄)``: steps of ``T·P`` for ``T`` the similarity that moves the image points of
        centroid ``centre`` and RMS radius ``radius`` to zero mean and unit RMS radius (H&Z §4.4.4's
        normalisation), so that the camera's columns do not grow with the points' distance from the
        image origin.

        >>> ProjectiveCamera(np.eye(3, 4)).step_basis(np.array([10.0, 5.0]), 1.0)[:4, 8:].diagonal().tolist()
        [10.0, 10.0, 10.0, 10.0]
        """
        s = radius or 1.0
        T = np.array([[s, 0.0, centre[0]], [0.0, s, centre[1]], [0.0, 0.0, 1.0]])
        return (T[:, None, :, None] * _I4[None, :, None, :]).reshape(12, 12)  # kron(T, I₄); np.kron: 4× slower

    def project(self, X: Any) -> np.ndarray:
        """Project points (..., N, 3) to pixels (..., N, 2) (the compiled
        :func:`candidefit.geometry.kernels.project_points`)."""
        if _plain_points(X):  # the solver's case: no conversion or reshaping
            return project_points(self.P, X)
        X = _points(X)
        x = project_points(self.P, np.ascontiguousarray(X.reshape(-1, 3)))
        return x.reshape(X.shape[:-1] + (2,))

    def jacobian_params(self, X: Any) -> np.ndarray:
        """``d x / d vec(P)`` (row-major), shape (..., N, 2, 12)."""
        return self.linearize(X)[2]

    def jacobian_points(self, X: Any) -> np.ndarray:
        """``d x / d X``, shape (..., N, 2, 3)."""
        return self.linearize(X)[1]

    def linearize(self, X: Any) -> tuple:
        """``(x, J_points, J_params)`` in one homogeneous pass
        (:func:`candidefit.geometry.kernels.linearize_points`)."""
        if _plain_points(X):  # the solver's case: no conversion or reshaping
            return linearize_points(self.P, X)
        X = _points(X)
        lead = X.shape[:-1]
        x, Jx, Jp = linearize_points(self.P, np.ascontiguousarray(X.reshape(-1, 3)))
        return x.reshape(lead + (2,)), Jx.reshape(lead + (2, 3)), Jp.reshape(lead + (2, 12))

    def to_dict(self) -> dict:
        """JSON-able: the matrix and, for a finite camera, its decomposition
        (:func:`decompose_projective`): rotation, rvec, yaw/pitch/roll, translation, ``intrinsics``
        K, focal length (mean of fx, fy), principal point; ``None`` for an affine camera."""
        d: dict[str, Any] = {"model": self.model_name, "matrix": self.P.tolist()}
        try:
            K, R, t = decompose_projective(self.P)
        except InputError:
            return d | dict.fromkeys(("rotation", "rvec", "yaw", "pitch", "roll", "translation",
                                      "intrinsics", "focal_length", "principal_point"))
        return d | _pose_entries(R, axis_angle_from_matrix(R)) | {
            "translation": t.tolist(), "intrinsics": K.tolist(), "focal_length": float((K[0, 0] + K[1, 1]) / 2),
            "principal_point": K[:2, 2].tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Self:
        """The camera of a :meth:`to_dict` output (key ``matrix``)."""
        return cls(d["matrix"])


def decompose_projective(P: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a finite camera ``P ~ K [R | t]`` (H&Z §6.2.4) by RQ decomposition.

    ``P`` is negated if ``det P[:, :3] < 0``; ``K`` gets a positive diagonal and ``K[2, 2] = 1``
    (may have skew), so ``det R = +1`` and points with ``P[2] @ [X; 1] > 0`` are in front;
    ``X_cam = R X + t``.

    Raises
    ------
    InputError
        ``P`` is not a finite 3 x 4 array, or its left 3 x 3 block is singular (an affine camera).

    >>> K, R, t = decompose_projective([[800.0, 0, 320, 0], [0, 800.0, 240, 0], [0, 0, 1, 5]])
    >>> float(K[0, 0]), float(R.trace()), t.tolist()
    (800.0, 3.0, [-2.0, -1.5, 5.0])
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
        P, M = -P, -M
    K, R = scipy.linalg.rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    lam = K[2, 2]
    K = K / lam
    return K, R, np.linalg.solve(K, P[:, 3] / lam)
