"""The head angles of a fit and the calibration of their standard errors.

The head frame is CANDIDE-3's (:mod:`candidefit.model.frame`: its frontal direction turned by
4.1° about x). :data:`SE_INFLATION` and :data:`SE_FLOOR_DEG` calibrate the normal-equation
standard errors of :func:`candidefit.geometry.head_pose.head_pose`: the residuals of the pose are
model error more than landmark noise (the fitted shape absorbs part of it, and it is correlated
between neighbouring points), so the plain errors are too small; both constants were set once,
globally, on AFLW2000-3D (docs/estimator.md, "Head pose"). :data:`DEPTH_SD` adds what one view
cannot tell: how deep the face is for its width, taken from the spread of scanned faces.
"""

from __future__ import annotations

import numpy as np

from candidefit.geometry.head_pose import frame_angles
from candidefit.model.frame import FRONTAL_TILT_DEG, R_HEAD

__all__ = ["FRONTAL_TILT_DEG", "R_HEAD", "SE_INFLATION", "SE_FLOOR_DEG", "DEPTH_SD", "head_angles"]

#: Factor on the normal-equation standard errors of the head pose.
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
