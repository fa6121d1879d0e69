"""The head angles of a fit (CANDIDE-3's head frame, :mod:`candidefit.model.frame`) and the
calibration of their standard errors (:func:`candidefit.geometry.head_pose.head_pose`'s
``se_factor``, ``se_floor_deg``, ``depth_sd``; measured in docs/estimator.md, "Head pose").
"""

from __future__ import annotations

import numpy as np

from candidefit.geometry.head_pose import frame_angles
from candidefit.model.frame import FRONTAL_TILT_DEG, R_HEAD

__all__ = ["FRONTAL_TILT_DEG", "R_HEAD", "SE_INFLATION", "SE_FLOOR_DEG", "DEPTH_SD", "head_angles"]

#: Factor on the normal-equation standard errors of the head pose: its residuals are model error,
#: partly absorbed by the fitted shape and correlated between points (set once on AFLW2000-3D).
SE_INFLATION = 2.5
#: Added in quadrature to every head-pose standard error, degrees: the ground truth's own
#: uncertainty (±1–3° on AFLW2000-3D) and that of the frontal direction.
SE_FLOOR_DEG = 2.0
#: Relative standard deviation of a face's depth for its width: the spread of the depth-to-width
#: scale among the Surrey Face Model's faces (its PCA, each sample aligned to CANDIDE-3's mean
#: feature points with one scale per axis: z/x has SD 0.15; ``tests/test_head_pose.py``
#: recomputes it). The fitted shape units leave the depth free, and yaw and pitch scale with it.
DEPTH_SD = 0.15


def head_angles(R: np.ndarray) -> np.ndarray:
    """Yaw, pitch, roll (degrees) of the head frame of the model-to-camera rotation ``R``.

    >>> head_angles(np.diag([1.0, -1.0, -1.0])).round(2) + 0.0  # the model frame seen frontally
    array([0. , 4.1, 0. ])
    """
    return frame_angles(R, R_HEAD)
