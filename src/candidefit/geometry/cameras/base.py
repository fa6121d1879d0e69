"""The :class:`Camera` protocol and the helpers the three cameras share (conventions:
:mod:`candidefit.geometry.cameras`)."""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property
from typing import Any, ClassVar, Protocol, Self, TypeVar, runtime_checkable

import numpy as np

from candidefit.errors import InputError
from candidefit.geometry.rotations import (
    euler_from_rotation,
    normalized_rotvec,
    rotation_matrix,
    rotation_matrix_jacobian,
)


@runtime_checkable
class Camera(Protocol):
    """What every camera offers: projection, parameters, Jacobians, bounds, (de)serialisation and
    estimation from correspondences.

    Class attributes: ``kind`` (``"weak"``, ``"pinhole"``, ``"projective"``, the key of
    :data:`~candidefit.geometry.cameras.CAMERAS`), ``model_name`` (the ``"model"`` entry of
    :meth:`to_dict`), ``min_points`` (the correspondences :meth:`estimate` needs) and
    ``needs_3d_points`` (whether :meth:`estimate` needs points off one plane: the DLT does) and
    ``uses_focal_length`` (whether a given ``focal_length`` is the camera's: the pinhole's).
    A camera may add keyword-only parameters with defaults to :meth:`estimate` (the pinhole
    camera's intrinsics).
    """

    kind: ClassVar[str]
    model_name: ClassVar[str]
    min_points: ClassVar[int]
    needs_3d_points: ClassVar[bool]
    uses_focal_length: ClassVar[bool]

    @property
    def matrix(self) -> np.ndarray: ...  # (3, 4)
    @property
    def params(self) -> np.ndarray: ...
    @property
    def n_params(self) -> int: ...
    def with_params(self, p: Any) -> Self: ...  # the optimisers' parameters, kept as given
    def normalized(self) -> Self: ...  # the same camera, a rotation vector with |rvec| <= π
    def project(self, X: Any) -> np.ndarray: ...  # (..., N, 3) -> (..., N, 2) pixels
    def jacobian_params(self, X: Any) -> np.ndarray: ...  # (..., N, 2, n_params)
    def jacobian_points(self, X: Any) -> np.ndarray: ...  # (..., N, 2, 3)
    def linearize(self, X: Any) -> tuple: ...  # (x, jacobian_points, jacobian_params)
    def bounds(self) -> tuple[np.ndarray, np.ndarray]: ...  # (lower, upper) per parameter
    def stepped(self, delta: Any) -> Self: ...  # params + delta within bounds; InputError if invalid
    def step_basis(self, centre: np.ndarray, radius: float) -> np.ndarray | None: ...  # steps' basis, or None
    def to_dict(self) -> dict: ...

    @classmethod
    def from_dict(cls, d: dict) -> Self: ...  # inverse of to_dict
    @classmethod
    def estimate(cls, X: Any, x: Any, *, weights: Any = None) -> Self: ...  # from correspondences


def _points(X: Any) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim not in (2, 3) or X.shape[-1] != 3:
        raise InputError(f"3D points must have shape (N, 3) or (B, N, 3), got {X.shape}")
    return X


_FLOAT64 = np.dtype(np.float64)
_T = TypeVar("_T")


def _plain_points(X: Any) -> bool:
    """Whether X is what the compiled kernels take: a C-contiguous (N, 3) float64 ndarray."""
    return type(X) is np.ndarray and X.dtype is _FLOAT64 and X.shape[1:] == (3,) and X.strides == (24, 8)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _frozen_array(value: Any, shape: tuple, name: str) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} contains NaN or infinite values")
    return _readonly(a)


def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _set(obj: _T, **fields) -> _T:
    """``obj`` (a frozen dataclass) with ``fields`` set."""
    for name, value in fields.items():
        object.__setattr__(obj, name, value)
    return obj


def _rotation_vector(value: Any) -> np.ndarray:
    """A camera's ``rvec``: shape (3,), finite, normalised to ``|rvec| <= π``, read-only."""
    return _readonly(normalized_rotvec(_frozen_array(value, (3,), "rvec")))


def _focal_range(value: Any) -> tuple[float, float] | None:
    """``focal_range`` as a pair of floats ``0 < lo < hi`` (or None)."""
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"focal_range must be a pair (lo, hi) of numbers, got {value!r}",
                         param="focal_range") from None
    if not (0 < lo < hi and math.isfinite(hi)):
        raise InputError(f"focal_range must satisfy 0 < lo < hi < inf, got {value!r}", param="focal_range")
    return lo, hi


def _focal_in_range(f: float, focal_range: tuple[float, float] | None) -> float:
    """An estimated focal length ``f`` clipped to ``focal_range`` (unchanged without one)."""
    return f if focal_range is None else min(max(f, focal_range[0]), focal_range[1])


def _image_centre(image_size: Any) -> tuple[float, float]:
    """Centre ``((w-1)/2, (h-1)/2)`` of a ``(width, height)`` image (pixel-centre coordinates)."""
    try:
        width, height = image_size
    except (TypeError, ValueError):
        raise InputError(f"image_size must be a pair (width, height), got {image_size!r}",
                         param="image_size") from None
    w, h = _positive(width, "width"), _positive(height, "height")
    return (w - 1) / 2, (h - 1) / 2


def _rotation_jacobian_points(R_jac: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``d(R X)/d rvec`` for points X (..., N, 3) -> (..., N, 3, 3) (last axis: rvec)."""
    return np.einsum("abi,...nb->...nai", R_jac, X)


def _pose_entries(R: np.ndarray, rvec: np.ndarray) -> dict:
    yaw, pitch, roll = euler_from_rotation(R)
    return {"rotation": R.tolist(), "rvec": normalized_rotvec(rvec).tolist(), "yaw": yaw, "pitch": pitch,
            "roll": roll}


class _CameraBase:
    """The default :meth:`linearize` (a camera with a cheaper joint pass overrides it) and the
    checks of parameter vectors and steps the cameras share."""

    @property
    def n_params(self) -> int:
        raise NotImplementedError

    def linearize(self: Camera, X: Any) -> tuple:
        """Projections, ``d x / d X`` and ``d x / d params`` at once: (x, J_points, J_params)."""
        return self.project(X), self.jacobian_points(X), self.jacobian_params(X)

    def step_basis(self, centre: np.ndarray, radius: float) -> np.ndarray | None:
        """The basis ``L`` of parameter steps ``δ = L·δ'`` in which damped Gauss–Newton on image points
        of centroid ``centre`` (2,) and RMS radius ``radius`` does not depend on their translation and
        scale; None: the parameters themselves are such a basis."""
        return None

    def _delta(self, delta: Any, what: str = "step delta", param: str | None = "delta") -> np.ndarray:
        """``delta`` as a float vector of :attr:`n_params` entries, else InputError."""
        d, n = np.asarray(delta, dtype=float), self.n_params
        if d.shape != (n,):
            raise InputError(f"{type(self).__name__} {what} must have shape ({n},), got {d.shape}", param=param)
        return d

    def _params(self, p: Any) -> np.ndarray:
        """``p`` as finite parameters of this camera (:attr:`params`), else InputError."""
        p = self._delta(p, "parameters", None)
        if not np.all(np.isfinite(p)):
            raise InputError(f"{type(self).__name__} parameters contain NaN or infinite values")
        return p

    def _unchecked(self, **fields) -> Self:
        """A camera of this class with ``fields`` as given, without ``__post_init__`` (the caller
        guarantees valid, read-only values)."""
        return _set(object.__new__(type(self)), **fields)


class _Rotated(_CameraBase):
    """The rotation ``R`` of a camera with an axis-angle ``rvec``, and its Jacobian, cached."""

    rvec: np.ndarray  # rvec and t: declared by the dataclasses that use this mixin
    t: np.ndarray

    @cached_property
    def R(self) -> np.ndarray:
        """Rotation matrix (3, 3), model to camera, read-only."""
        return _readonly(rotation_matrix(self.rvec))

    @cached_property
    def _R_jac(self) -> np.ndarray:
        return _readonly(rotation_matrix_jacobian(self.rvec))

    def _stepped_pose(self, d: np.ndarray, t_steps: slice, **positive: float) -> Self:
        """This camera with ``rvec + d[:3]``, ``t + d[t_steps]`` and the one field of ``positive``;
        InputError (``param="delta"``) if that field is not positive or a parameter not finite."""
        rvec, t = _readonly(self.rvec + d[:3]), _readonly(self.t + d[t_steps])
        [(name, v)] = positive.items()
        if not (v > 0 and math.isfinite(v) and np.isfinite(rvec).all() and np.isfinite(t).all()):
            raise InputError(f"the {type(self).__name__} step delta leaves the valid parameters: the "
                             f"{name.replace('_', ' ')} must stay positive and every parameter finite", param="delta")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        return self._unchecked(**fields | positive | {"rvec": rvec, "t": t})

    def _in_chart(self, rvec: np.ndarray) -> Self:
        """This camera holding ``rvec`` exactly as given (not normalised): ``with_params`` serves
        optimisers, whose Jacobian is taken at their own parameters."""
        return _set(self, rvec=_frozen_array(rvec, (3,), "rvec"))

    def normalized(self) -> Self:
        """This camera with ``|rvec| <= π`` (one from :meth:`with_params` or ``stepped`` may exceed it);
        itself when it has that already."""
        if float(np.sqrt(np.sum(self.rvec * self.rvec))) <= math.pi:
            return self
        return dataclasses.replace(self)  # type: ignore[type-var]  # __post_init__ normalises
