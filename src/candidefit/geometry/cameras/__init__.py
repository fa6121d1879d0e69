"""Camera models: weak perspective, pinhole and general projective (one module each), sharing the
:class:`Camera` protocol (projection, parameters, Jacobians, bounds, (de)serialisation, estimation
from correspondences); registered by ``kind`` in :data:`CAMERAS`. A new camera is a module here
implementing :class:`Camera`, added to :data:`CAMERAS` (its fitting side, the camera step and the
degeneracy checks, goes to :mod:`candidefit.fit.camera_step`). The estimators follow Hartley &
Zisserman, *Multiple View Geometry* (2nd ed., "H&Z").

Conventions
-----------
* **Model coordinates** (CANDIDE-3): x to the face's left (the viewer's right), y up, z toward the viewer.
* **Camera coordinates** are OpenCV's: x right, y down, z forward; a point is in front when its z > 0.
* **Image pixels**: x right, y down, 0-based, pixel centres at integer coordinates; the centre of a
  ``w`` x ``h`` image is ``((w-1)/2, (h-1)/2)``.
* **Rotation**: ``X_cam = R @ X + t``, ``R`` from an axis-angle ``rvec`` (radians). A frontal face has
  ``R = R_FRONTAL = diag(1, -1, -1)``. Constructed cameras hold ``|rvec| <= π``; the optimisers'
  iterates (``with_params``, ``stepped``) keep their vector and ``normalized()`` normalises it; compare
  rotations by :func:`~candidefit.geometry.rotations.rotation_angle`.
* **Yaw/pitch/roll** (degrees): ``R = R_FRONTAL @ R_y(yaw) @ R_x(pitch) @ R_z(roll)`` about the model
  axes: positive yaw moves the nose to the viewer's right, positive pitch looks down, positive roll
  turns the face counter-clockwise in the image (:mod:`candidefit.geometry.rotations`).

Projections take ``X`` (N, 3) or (B, N, 3) and return (N, 2) or (B, N, 2); Jacobians have shape
(..., N, 2, n_params) and (..., N, 2, 3).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.geometry.cameras.base import Camera
from candidefit.geometry.cameras.pinhole import PinholeCamera
from candidefit.geometry.cameras.projective import (
    ProjectiveCamera,
    decompose_projective,
    has_full_rank,
)
from candidefit.geometry.cameras.weak import WeakPerspectiveCamera

__all__ = ["Camera", "WeakPerspectiveCamera", "PinholeCamera", "ProjectiveCamera", "CAMERAS", "camera_class",
           "camera_from_dict", "decompose_projective", "has_full_rank", "reprojection_rmse"]

#: The camera classes by their :attr:`Camera.kind`.
CAMERAS: dict[str, type[Camera]] = {cls.kind: cls for cls in (WeakPerspectiveCamera, PinholeCamera, ProjectiveCamera)}


def camera_class(kind: Any) -> type[Camera]:
    """The camera class of a kind (``"weak"``, ``"pinhole"`` or ``"projective"``).

    Raises
    ------
    InputError
        For an unknown kind (``param="camera"``).

    >>> camera_class("pinhole").__name__
    'PinholeCamera'
    """
    try:
        return CAMERAS[kind]
    except (KeyError, TypeError):
        raise InputError(f"camera must be one of {', '.join(CAMERAS)}, got {kind!r}", param="camera") from None


def camera_from_dict(d: Any) -> Camera:
    """Rebuild a camera from its ``to_dict()`` (``"model"``: ``weak_perspective``, ``pinhole`` or ``projective``).

    Raises
    ------
    InputError
        On a missing key, unknown model or bad value.

    >>> cam = WeakPerspectiveCamera([0.0, 0.0, 0.0], 2.0, [1.0, 1.0])
    >>> camera_from_dict(cam.to_dict()).scale
    2.0
    """
    if not isinstance(d, dict):
        raise InputError(f"camera description must be a mapping, got {type(d).__name__}")
    model: Any = d.get("model")
    by_model = {cls.model_name: cls for cls in CAMERAS.values()}
    try:
        cls = by_model[model]
    except (KeyError, TypeError):
        *others, last = by_model
        raise InputError(f"unknown camera model {model!r} (expected {', '.join(others)} or {last})") from None
    try:
        return cls.from_dict(d)
    except InputError:
        raise
    except KeyError as e:
        raise InputError(f"camera description ({model}) lacks the key {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        raise InputError(f"bad camera description ({model}): {e}") from None


def reprojection_rmse(camera: Camera, X: Any, x: Any) -> float:
    """Root-mean-square pixel distance between ``camera.project(X)`` (N, 3) and ``x`` (N, 2)."""
    d = camera.project(X) - np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))
