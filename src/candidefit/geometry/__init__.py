"""Geometry: rotations, the cameras (projection and its Jacobians) and their estimation from
3D-2D correspondences, and similarity alignment. Knows nothing of faces.

Modules: :mod:`~candidefit.geometry.rotations` (axis-angle, Euler head pose),
:mod:`~candidefit.geometry.cameras` (weak perspective, pinhole, projective; the
:class:`~candidefit.geometry.cameras.Camera` protocol), :mod:`~candidefit.geometry.estimation`
(DLT, weak perspective, pinhole pose), :mod:`~candidefit.geometry.head_pose` (the head pose of a fit,
with standard errors), :mod:`~candidefit.geometry.alignment`.
"""

from candidefit.geometry.cameras import CAMERAS, Camera, PinholeCamera, ProjectiveCamera, WeakPerspectiveCamera
from candidefit.geometry.estimation import estimate_projective_dlt, estimate_weak_perspective
from candidefit.geometry.rotations import (
                                         R_FRONTAL,
                                         axis_angle_from_euler,
                                         axis_angle_from_matrix,
                                         euler_from_rotation,
                                         rotation_matrix,
)

__all__ = [
    "R_FRONTAL", "rotation_matrix", "axis_angle_from_matrix", "euler_from_rotation", "axis_angle_from_euler",
    "Camera", "WeakPerspectiveCamera", "PinholeCamera", "ProjectiveCamera", "CAMERAS",
    "estimate_projective_dlt", "estimate_weak_perspective",
]
