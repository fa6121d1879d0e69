"""CANDIDE-3's head frame: the direction its head pose angles call frontal.

:data:`R_HEAD` is the model frame turned by :data:`FRONTAL_TILT_DEG` about x: the plane of the outer
eye corners and mouth corners (iBUG 36, 45, 48, 54) leans back 10.3° in CANDIDE-3 and 6.2° in the
Surrey Face Model's mean (``tests/test_head_pose.py`` recomputes both). ``R_camera @ R_HEAD`` is
the head's rotation; a rotation rebuilt from head angles is ``rotation_from_euler(yaw, pitch, roll)
@ R_HEAD.T``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FRONTAL_TILT_DEG", "R_HEAD"]

#: CANDIDE-3's eye–mouth plane tilt (10.3°) minus the Surrey Face Model mean's (6.2°), degrees.
FRONTAL_TILT_DEG = 4.1
_t = math.radians(FRONTAL_TILT_DEG)
#: Head frame in model coordinates: ``R_model_to_camera @ R_HEAD`` is the head's rotation.
R_HEAD = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(_t), -math.sin(_t)], [0.0, math.sin(_t), math.cos(_t)]])
R_HEAD.setflags(write=False)
