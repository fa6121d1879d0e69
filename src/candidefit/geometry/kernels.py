"""Compiled kernels (numba) of the projective camera: projection, its Jacobians and the
normalised DLT's system (its SVD is NumPy's, LAPACK's own compiled routine).

These are the only implementation of :meth:`ProjectiveCamera.project
<candidefit.geometry.cameras.ProjectiveCamera.project>`, :meth:`~candidefit.geometry.cameras.ProjectiveCamera.linearize`
and :func:`candidefit.geometry.estimation.estimate_projective_dlt`; the methods there check the
input and call them. Every kernel is compiled at its first call and cached on disk
(``cache=True``: next to this file, or in numba's per-user cache directory when the package
directory is not writable; ``NUMBA_CACHE_DIR`` overrides both), so a new process loads it
instead of compiling. tests/test_kernels.py checks each against its plain formula.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

__all__ = ["project_points", "linearize_points", "dlt_system", "interruptible"]


def _interruption_in(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt in ``exc``'s chain of causes and contexts (numba may wrap it more than
    once: a SystemError whose context is a SystemError caused by the interruption), or None."""
    seen: set[int] = set()
    link: BaseException | None = exc
    while link is not None and id(link) not in seen:
        if isinstance(link, KeyboardInterrupt):
            return link
        seen.add(id(link))
        link = link.__cause__ if link.__cause__ is not None else link.__context__
    return None


def interruptible(kernel):
    """``kernel`` (a compiled function) behind a call that lets an interruption through as itself.

    A SIGINT/SIGTERM whose Python handler raises (:func:`candidefit.util.signals.signals_raise`)
    while numba converts a kernel's arguments or results reaches the caller as a ``SystemError``
    ("returned a result with an exception set") caused by the :class:`KeyboardInterrupt`; this
    re-raises the interruption instead, so that the commands report it as one.

    Parameters
    ----------
    kernel : numba dispatcher

    Returns
    -------
    callable
        With the kernel's arguments and results; ``.kernel`` is the dispatcher.
    """
    @functools.wraps(kernel.py_func)
    def call(*args):
        try:
            return kernel(*args)
        except SystemError as exc:
            interruption = _interruption_in(exc)
            if interruption is not None:
                raise interruption from None
            raise

    call.kernel = kernel
    return call


@njit(cache=True, nogil=True, error_model="numpy")
def project_points(P, X):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``x = (P[:2]·[X; 1]) / (P[2]·[X; 1])`` (H&Z Eq. 6.11) for points X (N, 3); returns (N, 2)."""
    n = X.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        X0, X1, X2 = X[i, 0], X[i, 1], X[i, 2]
        q0 = P[0, 0] * X0 + P[0, 1] * X1 + P[0, 2] * X2 + P[0, 3]
        q1 = P[1, 0] * X0 + P[1, 1] * X1 + P[1, 2] * X2 + P[1, 3]
        w = P[2, 0] * X0 + P[2, 1] * X1 + P[2, 2] * X2 + P[2, 3]
        out[i, 0] = q0 / w
        out[i, 1] = q1 / w
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def linearize_points(P, X):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Projections (Eq. 6.11) and both Jacobians in one pass: ``∂x/∂X = (M[:2] − x M[2]) / w``
    (``M = P[:, :3]``) and ``∂x/∂vec(P)`` (row-major: ``[X̃/w, 0, −x X̃/w]`` and
    ``[0, X̃/w, −y X̃/w]``, ``X̃ = [X; 1]``).

    Parameters
    ----------
    P : ndarray (3, 4)
    X : ndarray (N, 3)

    Returns
    -------
    x : ndarray (N, 2)
    J_points : ndarray (N, 2, 3)
    J_params : ndarray (N, 2, 12)
    """
    n = X.shape[0]
    x = np.empty((n, 2))
    Jx = np.empty((n, 2, 3))
    Jp = np.zeros((n, 2, 12))
    Xh = np.empty(4)
    for i in range(n):
        Xh[0], Xh[1], Xh[2], Xh[3] = X[i, 0], X[i, 1], X[i, 2], 1.0
        q0 = P[0, 0] * Xh[0] + P[0, 1] * Xh[1] + P[0, 2] * Xh[2] + P[0, 3]
        q1 = P[1, 0] * Xh[0] + P[1, 1] * Xh[1] + P[1, 2] * Xh[2] + P[1, 3]
        w = P[2, 0] * Xh[0] + P[2, 1] * Xh[1] + P[2, 2] * Xh[2] + P[2, 3]
        u = q0 / w
        v = q1 / w
        x[i, 0] = u
        x[i, 1] = v
        winv = 1.0 / w
        for b in range(3):
            Jx[i, 0, b] = (P[0, b] - u * P[2, b]) * winv
            Jx[i, 1, b] = (P[1, b] - v * P[2, b]) * winv
        for b in range(4):
            xw = Xh[b] * winv
            Jp[i, 0, b] = xw
            Jp[i, 1, 4 + b] = xw
            Jp[i, 0, 8 + b] = -u * xw
            Jp[i, 1, 8 + b] = -v * xw
    return x, Jx, Jp


@njit(cache=True, nogil=True, error_model="numpy")
def _normaliser(Y, w):  # pragma: no cover - compiled
    """Isotropic similarity (H&Z §4.4.4) moving the weighted centroid of Y (N, 2 or 3) to 0 and
    the mean distance to sqrt(dim). The sums are taken in NumPy's order (``w @ Y`` a BLAS
    product, ``einsum`` adding the squares of x and z first), so the digits are those of the
    NumPy formula it replaced."""
    n, d = Y.shape
    wsum = np.sum(w)
    c = np.dot(w, Y) / wsum
    dist = np.empty(n)
    for i in range(n):
        if d == 3:
            a0, a1, a2 = Y[i, 0] - c[0], Y[i, 1] - c[1], Y[i, 2] - c[2]
            dist[i] = math.sqrt((a0 * a0 + a2 * a2) + a1 * a1)
        else:
            a0, a1 = Y[i, 0] - c[0], Y[i, 1] - c[1]
            dist[i] = math.sqrt(a0 * a0 + a1 * a1)
    s = math.sqrt(d) / (np.dot(w, dist) / wsum)
    T = np.eye(d + 1)
    for k in range(d):
        T[k, k] *= s
        T[k, d] = -s * c[k]
    return T


@njit(cache=True, nogil=True, error_model="numpy")
def dlt_system(X, x, w, weighted):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The homogeneous system ``A p = 0`` of the normalised DLT (H&Z Algorithm 7.1): both point
    sets normalised isotropically (U, T), two rows per point (``[X̃ᵀ, 0, −u X̃ᵀ]`` and
    ``[0, X̃ᵀ, −v X̃ᵀ]`` of the normalised points), each weighted by ``√w`` when ``weighted``.

    Parameters
    ----------
    X : ndarray (N, 3)
    x : ndarray (N, 2)
    w : ndarray (N,)
        Non-negative weights of the squared algebraic residuals.
    weighted : bool
        Whether to apply ``w`` to the rows (False: all ones, the rows as they are).

    Returns
    -------
    A : ndarray (2N, 12)
    U : ndarray (4, 4)
        The normalisation of X.
    T : ndarray (3, 3)
        The normalisation of x.
    """
    n = X.shape[0]
    U = _normaliser(X, w)
    T = _normaliser(x, w)
    A = np.zeros((2 * n, 12))
    for i in range(n):
        for k in range(3):
            A[i, k] = X[i, k] * U[0, 0] + U[k, 3]
        A[i, 3] = 1.0
        xn0 = x[i, 0] * T[0, 0] + T[0, 2]
        xn1 = x[i, 1] * T[0, 0] + T[1, 2]
        for k in range(4):
            A[n + i, 4 + k] = A[i, k]
            A[i, 8 + k] = -xn0 * A[i, k]
            A[n + i, 8 + k] = -xn1 * A[i, k]
    if weighted:
        for i in range(n):
            sw = math.sqrt(w[i])
            for k in range(12):
                A[i, k] *= sw
                A[n + i, k] *= sw
    return A, U, T


project_points = interruptible(project_points)
linearize_points = interruptible(linearize_points)
dlt_system = interruptible(dlt_system)
