"""Similarity alignment of point sets (Umeyama 1991)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["similarity_align"]


def similarity_align(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X`` (n, 3) mapped onto the corresponding ``Y`` (n, 3) by the least-squares similarity
    ``s·R·x + t`` (Umeyama 1991, Eqs. 40-42; rotations only, no reflection).

    >>> X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> np.allclose(similarity_align(X, 2.0 * X + 1.0), 2.0 * X + 1.0)
    True
    """
    Xc, my = X - X.mean(axis=0), Y.mean(axis=0)
    XR = Rotation.align_vectors(Y - my, Xc)[0].apply(Xc)  # the rotation minimising Σ|y − R x|² (Kabsch)
    var_x = float(np.sum(Xc * Xc))
    s = float(np.sum((Y - my) * XR) / var_x) if var_x > 0 else 1.0
    return s * XR + my
