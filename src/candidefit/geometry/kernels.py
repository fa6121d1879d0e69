"""Compiled kernels (numba) of the projective camera: projection, its Jacobians, the normalised
DLT's system and null vector, the scaled-orthographic head pose, and the package's one Cholesky
factorisation (their callers check
the input; cached on disk, ``cache=True``; tests/test_kernels.py checks each against its plain formula).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

__all__ = ["project_points", "linearize_points", "dlt_system", "dlt_null_vector", "dlt_denormalised",
           "orthographic_pose", "cholesky_factor", "cholesky_solve", "interruptible"]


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
    """``kernel`` (a numba dispatcher, kept as ``.kernel``) behind a call that lets an interruption
    through as itself: a SIGINT/SIGTERM whose handler raises while numba converts arguments or
    results reaches the caller as a ``SystemError`` caused by the :class:`KeyboardInterrupt`;
    this re-raises the interruption instead."""
    @functools.wraps(kernel.py_func)
    def call(*args):
        try:
            return kernel(*args)
        except SystemError as exc:
            interruption = _interruption_in(exc)
            if interruption is not None:
                raise interruption from None
            raise

    call.kernel = kernel  # type: ignore[attr-defined]
    return call


@interruptible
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


@interruptible
@njit(cache=True, nogil=True, error_model="numpy")
def linearize_points(P, X):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Projections x (N, 2) (Eq. 6.11) and both Jacobians in one pass: ``∂x/∂X = (M[:2] − x M[2]) / w``
    (N, 2, 3; ``M = P[:, :3]``) and ``∂x/∂vec(P)`` (N, 2, 12; row-major: ``[X̃/w, 0, −x X̃/w]``
    and ``[0, X̃/w, −y X̃/w]``, ``X̃ = [X; 1]``)."""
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
    the mean distance to sqrt(dim) (the sums in NumPy's order: ``w @ Y``, x² + z² first)."""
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


@interruptible
@njit(cache=True, nogil=True, error_model="numpy")
def dlt_system(X, x, w, weighted):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``(A, U, T)``: the homogeneous system ``A p = 0`` (2N, 12) of the normalised DLT (H&Z
    Algorithm 7.1) of X (N, 3) and x (N, 2), both normalised isotropically (U (4, 4), T (3, 3)),
    two rows per point (``[X̃ᵀ, 0, −u X̃ᵀ]``, ``[0, X̃ᵀ, −v X̃ᵀ]``), weighted by ``√w`` when ``weighted``."""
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


@njit(cache=True, nogil=True, error_model="numpy")
def cholesky_factor(H, c, mu, shift, L):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Cholesky ``A = LLᵀ`` of the damped, shifted block ``A = H[c, c] + diag(μ·H_cc + shift)``
    (read from H) into the lower triangle of ``L`` (at least (m, m), m = c.size); False when A is
    not positive definite. The package's one Cholesky (the fit's block Gauss–Seidel step and the
    DLT's inverse iteration; after editing it, clear ``__pycache__/*.nbi``: docs/research/code_notes.md).
    """
    m = c.size
    for j in range(m):
        cj = c[j]
        s = H[cj, cj]
        s += mu * H[cj, cj] + shift
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        i = j + 1
        while i + 3 < m:  # four rows at a time: four independent sums, each in its own order
            s0, s1, s2, s3 = H[c[i], cj], H[c[i + 1], cj], H[c[i + 2], cj], H[c[i + 3], cj]
            for k in range(j):
                ljk = L[j, k]
                s0 -= L[i, k] * ljk
                s1 -= L[i + 1, k] * ljk
                s2 -= L[i + 2, k] * ljk
                s3 -= L[i + 3, k] * ljk
            L[i, j], L[i + 1, j], L[i + 2, j], L[i + 3, j] = s0 / ljj, s1 / ljj, s2 / ljj, s3 / ljj
            i += 4
        for r in range(i, m):
            s = H[c[r], cj]
            for k in range(j):
                s -= L[r, k] * L[j, k]
            L[r, j] = s / ljj
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def cholesky_solve(L, m, b, x):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``x = (L Lᵀ)⁻¹ b`` with the first m rows of :func:`cholesky_factor`'s ``L`` (forward,
    then back substitution; ``x`` may be ``b``)."""
    for i in range(m):  # L y = b
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):  # Lᵀ x = y
        s = x[i]
        for k in range(i + 1, m):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


#: Inverse iterations :func:`dlt_null_vector` makes at most before it gives up.
_MAX_INVERSE_ITERATIONS = 100


@njit(cache=True, nogil=True, error_model="numpy")
def _normal_matrix(A):  # pragma: no cover - compiled (tests/test_dlt.py)
    """``M = AᵀA`` (symmetric, skipping A's zeros) and its trace."""
    n, m = A.shape
    M = np.zeros((m, m))
    for i in range(n):
        for a in range(m):
            ra = A[i, a]
            if ra != 0.0:
                for b in range(a, m):
                    M[a, b] += ra * A[i, b]
    tr = 0.0
    for a in range(m):
        tr += M[a, a]
        for b in range(a):
            M[a, b] = M[b, a]
    return M, tr


@njit(cache=True, nogil=True, error_model="numpy")
def _inverse_iteration(L, p):  # pragma: no cover - compiled (tests/test_dlt.py)
    """Inverse iteration with the Cholesky factor ``L`` from the unit vector ``p`` (in place);
    whether it settled at rounding level (two more iterations after the change did)."""
    m = len(p)
    y = np.empty(m)
    settled = -1
    for _ in range(_MAX_INVERSE_ITERATIONS):
        y[:] = p
        cholesky_solve(L, m, y, y)
        norm = math.sqrt(np.dot(y, y))
        change = 0.0
        for a in range(m):
            y[a] /= norm
            change = max(change, abs(y[a] - p[a]))
        p[:] = y
        if settled < 0 and change <= 1e-14:
            settled = 0
        if settled >= 0:
            settled += 1
            if settled > 2:
                return True
    return False


@interruptible
@njit(cache=True, nogil=True, error_model="numpy")
def dlt_null_vector(A, gap):  # pragma: no cover - compiled (tests/test_dlt.py)
    """The unit vector ``p`` minimising ``‖A p‖`` (A (R, 12) of :func:`dlt_system`; the DLT's
    solution, H&Z Algorithm 7.1) by inverse iteration on ``M = AᵀA``, and whether it is certified:
    M's second-smallest eigenvalue is at least ``gap·tr(M)`` (Courant–Fischer: ``M + tr(M)·p pᵀ −
    gap·tr(M)·I`` has a Cholesky factor), so ``p`` is within about ``ε/gap`` of the SVD's. Without
    the certificate the caller uses the SVD.
    """
    M, tr = _normal_matrix(A)
    m = M.shape[0]
    p = np.full(m, 1.0 / math.sqrt(m))
    if not (tr > 0.0 and math.isfinite(tr)):
        return p, False
    # M + δ·I, δ far above M's rounding and far below gap·tr(M): the same eigenvectors
    every = np.arange(m)
    L = np.empty((m, m))
    if not cholesky_factor(M, every, 0.0, 1e-12 * tr, L) or not _inverse_iteration(L, p):
        return p, False
    D = M.copy()
    for a in range(m):
        for b in range(m):
            D[a, b] += tr * p[a] * p[b]
    return p, cholesky_factor(D, every, 0.0, -gap * tr, L)


@interruptible
@njit(cache=True, nogil=True, error_model="numpy")
def dlt_denormalised(p, U, T, X):  # pragma: no cover - compiled (tests/test_dlt.py)
    """The camera (3, 4) of the normalised DLT's solution ``p`` (12,) (H&Z Algorithm 7.1, last step):
    ``P = T⁻¹ P̃ U`` (U, T of :func:`dlt_system`), scaled so that ``‖P[2, :3]‖ = 1`` (or ``‖P‖ = 1``
    for an affine-like P) with ``det P[:, :3] > 0`` (else the mean depth of the points X positive)."""
    B = np.empty((3, 4))
    for r in range(3):
        for c in range(4):
            s = 0.0
            for k in range(4):
                s += p[4 * r + k] * U[k, c]
            B[r, c] = s
    P = np.empty((3, 4))
    for c in range(4):  # back substitution with the upper-triangular T
        P[2, c] = B[2, c]
        P[1, c] = (B[1, c] - T[1, 2] * P[2, c]) / T[1, 1]
        P[0, c] = (B[0, c] - T[0, 1] * P[1, c] - T[0, 2] * P[2, c]) / T[0, 0]
    n3 = math.sqrt(P[2, 0] * P[2, 0] + P[2, 1] * P[2, 1] + P[2, 2] * P[2, 2])
    nP = math.sqrt(np.sum(P * P))
    P /= n3 if n3 > 1e-12 * nP else nP
    det = (P[0, 0] * (P[1, 1] * P[2, 2] - P[1, 2] * P[2, 1]) - P[0, 1] * (P[1, 0] * P[2, 2] - P[1, 2] * P[2, 0])
           + P[0, 2] * (P[1, 0] * P[2, 1] - P[1, 1] * P[2, 0]))
    if abs(det) > 1e-12:
        sign = 1.0 if det > 0 else -1.0
    else:  # affine-like: make the points' homogeneous coordinate positive
        depth = 0.0
        for i in range(X.shape[0]):
            depth += X[i, 0] * P[2, 0] + X[i, 1] * P[2, 1] + X[i, 2] * P[2, 2] + P[2, 3]
        sign = -1.0 if depth < 0 else 1.0
    return P * sign


@njit(cache=True, nogil=True, error_model="numpy")
def _centred_moments(X, x):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The means of X (N, 3) and x (N, 2) and the centred moments ``XᵀX``, ``Xᵀx``, ``xᵀx`` (in loops:
    each matrix-product signature numba compiles costs seconds)."""
    n = X.shape[0]
    Xm = np.zeros(3)
    xm = np.zeros(2)
    for i in range(n):
        for r in range(3):
            Xm[r] += X[i, r] / n
        for r in range(2):
            xm[r] += x[i, r] / n
    XX = np.zeros((3, 3))
    Xx = np.zeros((3, 2))
    xx = np.zeros((2, 2))
    for i in range(n):
        for r in range(3):
            a = X[i, r] - Xm[r]
            for c in range(3):
                XX[r, c] += a * (X[i, c] - Xm[c])
            for c in range(2):
                Xx[r, c] += a * (x[i, c] - xm[c])
        for r in range(2):
            for c in range(2):
                xx[r, c] += (x[i, r] - xm[r]) * (x[i, c] - xm[c])
    return Xm, xm, XX, Xx, xx


@njit(cache=True, nogil=True, error_model="numpy")
def _rounded_rotations(M, depth_scales, Rs, sv):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Fill ``Rs`` (K, 3, 3) and ``sv`` (K, 2): the rotation whose rows 1-2 are ``U Vᵀ`` of the SVD of
    the affine camera M (2, 3) with its depth column over each of ``depth_scales``, row 3 their cross."""
    Mk = np.zeros((2, 3))
    for k in range(depth_scales.shape[0]):
        for r in range(2):
            Mk[r, 0], Mk[r, 1], Mk[r, 2] = M[r, 0], M[r, 1], M[r, 2] / depth_scales[k]
        U, sk, Vt = np.linalg.svd(Mk, full_matrices=False)
        for r in range(2):
            for c in range(3):
                Rs[k, r, c] = U[r, 0] * Vt[0, c] + U[r, 1] * Vt[1, c]
        Rs[k, 2, 0] = Rs[k, 0, 1] * Rs[k, 1, 2] - Rs[k, 0, 2] * Rs[k, 1, 1]
        Rs[k, 2, 1] = Rs[k, 0, 2] * Rs[k, 1, 0] - Rs[k, 0, 0] * Rs[k, 1, 2]
        Rs[k, 2, 2] = Rs[k, 0, 0] * Rs[k, 1, 1] - Rs[k, 0, 1] * Rs[k, 1, 0]
        sv[k, 0], sv[k, 1] = sk[0], sk[1]


@njit(cache=True, nogil=True, error_model="numpy")
def _pose_normal_matrix(X, x, R, s, t):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``JᵀJ`` (6, 6) of the residuals ``s R[:2] exp([δ]ₓ) R X + t − x`` in ``[δ, s, t]`` at ``δ = 0``
    and their sum of squares."""
    JtJ = np.zeros((6, 6))
    jx = np.zeros(6)
    jy = np.zeros(6)
    Y = np.zeros(3)
    rss = 0.0
    for i in range(X.shape[0]):
        for r in range(3):
            Y[r] = R[r, 0] * X[i, 0] + R[r, 1] * X[i, 1] + R[r, 2] * X[i, 2]
        rx = s * Y[0] + t[0] - x[i, 0]
        ry = s * Y[1] + t[1] - x[i, 1]
        rss += rx * rx + ry * ry
        jx[0], jx[1], jx[2], jx[3], jx[4], jx[5] = 0.0, s * Y[2], -s * Y[1], Y[0], 1.0, 0.0  # −s [Y]ₓ row x
        jy[0], jy[1], jy[2], jy[3], jy[4], jy[5] = -s * Y[2], 0.0, s * Y[0], Y[1], 0.0, 1.0  # −s [Y]ₓ row y
        for a in range(6):
            for b in range(6):
                JtJ[a, b] += jx[a] * jx[b] + jy[a] * jy[b]
    return JtJ, rss


@interruptible
@njit(cache=True, nogil=True, error_model="numpy")
def orthographic_pose(X, x, depth_scales, tol):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The scaled-orthographic pose of points X (N, 3) seen at x (N, 2) (docs/estimator.md, "Head
    pose"): the singular values of the centred X (3,) and x (2,) (if the smallest is below ``tol``
    times the largest, only they: the rest is NaN); the least-squares affine camera
    ``x − x̄ ≈ M (X − X̄)`` (H&Z Alg. 7.2, normal equations) with its depth column divided by each
    of ``depth_scales`` (K,), rounded to rotations ``Rs`` (K, 3, 3; rows 1-2 ``U Vᵀ``, row 3
    their cross product) with singular values ``sv`` (K, 2); at ``Rs[0]``, ``s = mean(sv[0])``:
    ``t = x̄ − s R[:2] X̄`` and the covariance ``σ² (JᵀJ)⁻¹`` (6, 6) of ``[δ, s, t]`` in the
    residuals ``s R[:2] exp([δ]ₓ) R X + t − x`` at ``δ = 0`` (``σ²`` their variance, 2N − 6 degrees
    of freedom)."""
    Xm, xm, XX, Xx, xx = _centred_moments(X, x)
    sX = np.sqrt(np.maximum(np.linalg.eigvalsh(XX)[::-1], 0.0))
    sx = np.sqrt(np.maximum(np.linalg.eigvalsh(xx)[::-1], 0.0))
    k_n = depth_scales.shape[0]
    Rs = np.full((k_n, 3, 3), np.nan)
    sv = np.full((k_n, 2), np.nan)
    if not (sX[2] > tol * sX[0] and sx[1] > tol * sx[0]):  # degenerate: the caller says which
        return sX, sx, Rs, sv, np.full(2, np.nan), np.nan, np.full((6, 6), np.nan)
    XXi = np.linalg.inv(XX)  # not solve: numba compiles its solve for 10 s, inv for 2
    M = np.zeros((2, 3))
    for r in range(2):
        for c in range(3):
            M[r, c] = XXi[c, 0] * Xx[0, r] + XXi[c, 1] * Xx[1, r] + XXi[c, 2] * Xx[2, r]
    _rounded_rotations(M, depth_scales, Rs, sv)
    s = 0.5 * (sv[0, 0] + sv[0, 1])
    t = np.empty(2)
    for r in range(2):
        t[r] = xm[r] - s * (Rs[0, r, 0] * Xm[0] + Rs[0, r, 1] * Xm[1] + Rs[0, r, 2] * Xm[2])
    JtJ, rss = _pose_normal_matrix(X, x, Rs[0], s, t)
    return sX, sx, Rs, sv, t, s, (rss / max(2 * X.shape[0] - 6, 1)) * np.linalg.inv(JtJ)
