"""Similarity alignment of point sets (Umeyama 1991)."""

from __future__ import annotations

import numpy as np

__all__ = ["similarity_align"]


def similarity_align(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``X`` (n, 3) mapped onto the corresponding ``Y`` (n, 3) by the least-squares similarity
    ``s·R·x + t`` (Umeyama 1991, Eqs. 40-42; rotations only, no reflection).

    >>> X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> np.allclose(similarity_align(X, 2.0 * X + 1.0), 2.0 * X + 1.0)
    True
    """
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    U, D, Vt = np.linalg.svd(Yc.T @ Xc / len(X))
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[-1] = -1.0
    R = (U * S) @ Vt
    var_x = np.mean(np.sum(Xc * Xc, axis=1))
    s = float(np.sum(D * S) / var_x) if var_x > 0 else 1.0
    return s * Xc @ R.T + my
