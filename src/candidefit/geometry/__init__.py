"""Geometry: rotations, the cameras (projection and its Jacobians) and their estimation from
3D-2D correspondences, and similarity alignment. Knows nothing of faces.

Modules: :mod:`~candidefit.geometry.rotations` (axis-angle, Euler head pose),
:mod:`~candidefit.geometry.cameras` (weak perspective, pinhole, projective; the
:class:`~candidefit.geometry.cameras.Camera` protocol), :mod:`~candidefit.geometry.estimation`
(DLT, weak perspective, pinhole pose), :mod:`~candidefit.geometry.head_pose` (the head pose of a fit,
with standard errors), :mod:`~candidefit.geometry.alignment`.
"""

from candidefit.geometry.alignment import similarity_align
from candidefit.geometry.cameras import (
                                         CAMERAS,
                                         Camera,
                                         PinholeCamera,
                                         ProjectiveCamera,
                                         WeakPerspectiveCamera,
                                         camera_class,
                                         camera_from_dict,
                                         decompose_projective,
                                         reprojection_rmse,
)
from candidefit.geometry.estimation import (
                                         estimate_pinhole,
                                         estimate_projective_dlt,
                                         estimate_weak_perspective,
)
from candidefit.geometry.rotations import (
                                         R_FRONTAL,
                                         axis_angle_from_euler,
                                         axis_angle_from_matrix,
                                         euler_from_rotation,
                                         rotation_from_euler,
                                         rotation_matrix,
                                         rotation_matrix_jacobian,
                                         skew,
)

__all__ = [
    "R_FRONTAL", "skew", "rotation_matrix", "rotation_matrix_jacobian", "axis_angle_from_matrix", "euler_from_rotation",
    "rotation_from_euler", "axis_angle_from_euler",
    "Camera", "WeakPerspectiveCamera", "PinholeCamera", "ProjectiveCamera", "CAMERAS", "camera_class",
    "camera_from_dict",
    "decompose_projective", "reprojection_rmse",
    "estimate_projective_dlt", "estimate_weak_perspective", "estimate_pinhole",
    "similarity_align",
]
