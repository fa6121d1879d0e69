"""Compiled kernels (numba) of the solver's inner loop (Eq. 10): the normal equations of the landmarks
and of the prior (per-triangle sparse, :class:`TriangleColumns`), the block Gauss–Seidel step, the trial
state, the prior's value and the dynamic contour's match. Cached on disk (``cache=True``); notes:
docs/research/code_notes.md; tests/test_kernels.py checks each against its plain formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, objmode

from candidefit.geometry.kernels import cholesky_factor, cholesky_solve, interruptible

__all__ = [
    "TriangleColumns",
    "PriorArrays",
    "Points",
    "VertexBasis",
    "SolverState",
    "Contour",
    "triangle_columns",
    "normal_equations",
    "block_gauss_seidel",
    "stepped_state",
    "prior_value",
    "fold_measures",
    "shape_ridge_normal_equations",
    "edges_at",
    "vertex_columns",
    "interpolate_rows",
    "outline_points",
    "match_contour",
    "trial_step",
    "linearized_step",
    "rematch_contour",
    "cache_is_cold",
]


@dataclass(frozen=True, eq=False)
class TriangleColumns:
    """The per-triangle sparsity of the prior's edge derivatives: triangle ``q`` (``tri[q]``)
    is moved by the free parameters ``cols[ptr[q]:ptr[q + 1]]`` (positions in ``free``, increasing)
    with the edge changes ``de`` (nnz, 6) ``[∂e1/∂p_j, ∂e2/∂p_j]``.
    """

    tri: np.ndarray
    ptr: np.ndarray
    cols: np.ndarray
    de: np.ndarray


# The kernels' grouped arguments. Callers pass them as plain tuples in these fields' order (the
# kernels unpack them by position): numba types a named tuple argument in Python at every call
# (about 0.5 µs each, 15% of a fit's time in all), a plain tuple by its compiled fast path.

class PriorArrays(NamedTuple):
    """A prior term as the kernels take it: its triangles' sparsity (:class:`TriangleColumns`)
    and the term (:attr:`PriorTerm.weights <candidefit.fit.prior.PriorTerm.weights>`)."""

    tri: np.ndarray
    ptr: np.ndarray
    cols: np.ndarray
    de: np.ndarray
    n_bar: np.ndarray  # (T, 3)
    w: np.ndarray  # (T,)
    w_h: float
    cos0: float


class Points(NamedTuple):
    """The model points as the kernels take them (:func:`interpolate_rows` writes them)."""

    X: np.ndarray  # (n, 3)
    B: np.ndarray  # (n, 3, F): their basis in the free parameters
    rcols: np.ndarray  # of int (n, F): each point's nonzero columns of B, increasing: rcols[i, :rn[i]]
    rn: np.ndarray  # of int (n,)


class SolverState(NamedTuple):
    """The state a step starts from (:func:`trial_step`, :func:`linearized_step`)."""

    pts: tuple  # Points
    e1: np.ndarray  # (T, 3): the deformed triangles' edges
    e2: np.ndarray
    prior: tuple  # PriorArrays
    p: np.ndarray  # (K,): the parameters
    free: np.ndarray  # of int (F,): the estimated ones (the columns of B)
    outline: tuple  # VertexBasis of the outline vertices (O = 0: none)


class Contour(NamedTuple):
    """The dynamic contour as :func:`match_contour` takes it."""

    q: np.ndarray  # (L, 2): the contour feature points
    E: np.ndarray  # of int (E, 2): outline edges (indices into the projected outline and ov)
    allowed: np.ndarray  # of bool (L, E): the edges each point may lie on
    ov: np.ndarray  # of int (O,): the outline vertices' model indices
    idx: np.ndarray  # of int (L,): the contour points' positions among the correspondences


class VertexBasis(NamedTuple):
    """Vertices and their basis as the kernels take them."""

    V: np.ndarray  # (N, 3): the neutral vertices v̄
    basis: np.ndarray  # (N, 3, K)
    ptr: np.ndarray  # of int: vertex i's nonzero columns are cols[ptr[i]:ptr[i + 1]] (vertex_columns)
    cols: np.ndarray  # of int


def triangle_columns(de1: np.ndarray, de2: np.ndarray, free: np.ndarray, tri: np.ndarray) -> TriangleColumns:
    """The :class:`TriangleColumns` of the triangles ``tri`` for the parameters ``free``, from the
    edge changes ``de1, de2`` (K, T, 3) per unit of each parameter.
    """
    d = np.concatenate([de1[free][:, tri], de2[free][:, tri]], axis=2)  # (F, T_f, 6)
    ptr, j = vertex_columns(d.transpose(1, 2, 0))  # each triangle's columns, as a vertex's of a basis
    q = np.repeat(np.arange(len(tri)), np.diff(ptr))
    return TriangleColumns(np.ascontiguousarray(tri, dtype=np.int64), ptr, j.astype(np.int64),
                           np.ascontiguousarray(d[j, q]))


# ------------------------------------------------------------------------------------------
# The prior (Eq. 9 and its relatives)
# ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, error_model="numpy")
def _unit_normal(e1, e2, k, n):  # pragma: no cover - compiled
    """``n = c/‖c‖``, ``c = e1_k × e2_k`` (written into n); returns ``‖c‖`` (at least 1e-300)."""
    c0 = e1[k, 1] * e2[k, 2] - e1[k, 2] * e2[k, 1]
    c1 = e1[k, 2] * e2[k, 0] - e1[k, 0] * e2[k, 2]
    c2 = e1[k, 0] * e2[k, 1] - e1[k, 1] * e2[k, 0]
    nrm = max(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 1e-300)
    n[0], n[1], n[2] = c0 / nrm, c1 / nrm, c2 / nrm
    return nrm


@njit(cache=True, nogil=True, error_model="numpy")
def _prior_value(e1, e2, n_bar, w, w_h, cos0):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The prior ``g = Σ_k ‖w_k (n̂_k − n̄_k)‖² + (w_h max(0, cos θ₀ − n̂_k·n̄_k))²`` of the edges
    ``e1, e2`` (T, 3) (Eq. 9: ``w = 1, w_h = 0``).
    """
    n = np.empty(3)
    total = 0.0
    for k in range(e1.shape[0]):
        _unit_normal(e1, e2, k, n)
        for a in range(3):
            r = w[k] * (n[a] - n_bar[k, a])
            total += r * r
        if w_h != 0.0:
            h = cos0 - (n[0] * n_bar[k, 0] + n[1] * n_bar[k, 1] + n[2] * n_bar[k, 2])
            if h > 0.0:
                total += (w_h * h) * (w_h * h)
    return total


@njit(cache=True, nogil=True, error_model="numpy")
def _fold_measures(e1, e2, n_bar):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Eq. 9 and the fold counts in one pass: ``g``, ``e_flip`` (``n̂_k·n̄_k < 0``) and ``e_flipw``
    (their deformed areas)."""
    n = np.empty(3)
    g = 0.0
    flips = 0
    area = 0.0
    for k in range(e1.shape[0]):
        nrm = _unit_normal(e1, e2, k, n)
        d0, d1, d2 = n[0] - n_bar[k, 0], n[1] - n_bar[k, 1], n[2] - n_bar[k, 2]
        g += d0 * d0 + d1 * d1 + d2 * d2
        if n[0] * n_bar[k, 0] + n[1] * n_bar[k, 1] + n[2] * n_bar[k, 2] < 0.0:
            flips += 1
            area += nrm
    return g, flips, 0.5 * area


@njit(cache=True, nogil=True, error_model="numpy")
def _prior_normal_equations(H, g, off, lam, e1, e2, prior):  # pragma: no cover
    """Adds ``λ·JᵀJ`` and ``λ·Jᵀr`` of the prior residuals (upper triangle of H) at offset ``off``.

    ``∂n̂/∂p_j = (I − n̂n̂ᵀ)/‖c‖ · (∂e1/∂p_j × e2 + e1 × ∂e2/∂p_j)`` per triangle and parameter
    (a triangle's rows of J kept by component, ``J0, J1, J2``, contiguous over its parameters)."""
    tri, ptr, cols, de, n_bar, w, w_h, cos0 = prior
    n = np.empty(3)
    m_max = np.max(ptr[1:] - ptr[:-1]) if tri.size else 0
    J0 = np.empty(m_max)
    J1 = np.empty(m_max)
    J2 = np.empty(m_max)
    Jh = np.empty(m_max)
    cc = np.empty(m_max, dtype=np.int64)  # the triangle's columns of H
    for q in range(tri.size):
        k = tri[q]
        nrm = _unit_normal(e1, e2, k, n)
        n0, n1, n2 = n[0], n[1], n[2]
        nb0, nb1, nb2 = n_bar[k, 0], n_bar[k, 1], n_bar[k, 2]
        wk = w[k]
        d0, d1, d2 = wk * (n0 - nb0), wk * (n1 - nb1), wk * (n2 - nb2)
        h = cos0 - (n0 * nb0 + n1 * nb1 + n2 * nb2)
        active = w_h != 0.0 and h > 0.0
        p0 = ptr[q]
        m = ptr[q + 1] - p0
        a1x, a1y, a1z = e1[k, 0], e1[k, 1], e1[k, 2]
        a2x, a2y, a2z = e2[k, 0], e2[k, 1], e2[k, 2]
        for a in range(m):
            cc[a] = off + cols[p0 + a]
            b1x, b1y, b1z = de[p0 + a, 0], de[p0 + a, 1], de[p0 + a, 2]
            b2x, b2y, b2z = de[p0 + a, 3], de[p0 + a, 4], de[p0 + a, 5]
            # dc = de1 × e2 + e1 × de2
            dc0 = (b1y * a2z - b1z * a2y) + (a1y * b2z - a1z * b2y)
            dc1 = (b1z * a2x - b1x * a2z) + (a1z * b2x - a1x * b2z)
            dc2 = (b1x * a2y - b1y * a2x) + (a1x * b2y - a1y * b2x)
            ndc = n0 * dc0 + n1 * dc1 + n2 * dc2
            dn0, dn1, dn2 = (dc0 - n0 * ndc) / nrm, (dc1 - n1 * ndc) / nrm, (dc2 - n2 * ndc) / nrm
            J0[a], J1[a], J2[a] = wk * dn0, wk * dn1, wk * dn2
            Jh[a] = -w_h * (nb0 * dn0 + nb1 * dn1 + nb2 * dn2) if active else 0.0
        rh = w_h * h if active else 0.0  # inactive: the hinge's row is zero and adds exactly nothing
        for a in range(m):
            ca = cc[a]
            g[ca] += lam * (J0[a] * d0 + J1[a] * d1 + J2[a] * d2 + Jh[a] * rh)
            Ha = H[ca]
            for b in range(a, m):
                Ha[cc[b]] += lam * (J0[a] * J0[b] + J1[a] * J1[b] + J2[a] * J2[b] + Jh[a] * Jh[b])


# ------------------------------------------------------------------------------------------
# The normal equations of Eq. 10
# ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, error_model="numpy")
def _normal_equations(lin, pts, f, nc, lam, e1, e2, prior):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The Gauss–Newton normal equations of Eq. 10 at the current state: ``H = JᵀJ``, ``g = Jᵀr``
    of the landmark residuals ``r = x − f`` (``J = [∂x/∂c, ∂x/∂X·B]``, the first ``nc`` camera
    columns; 0: the camera is held) plus ``λ·JᵀJ``, ``λ·Jᵀr`` of the prior residuals
    (:class:`PriorArrays` ``prior`` at the edges ``e1, e2``; skipped when ``λ = 0``).

    ``lin`` is the camera's ``linearize`` at the model points ``(x (n, 2), ∂x/∂X (n, 2, 3),
    ∂x/∂c (n, 2, C))``, ``pts`` the :class:`Points` (X unused). Returns ``H (N, N), g (N,)`` and
    the landmarks' ``‖r‖²``.
    """
    x, Jx, Jc = lin
    _, B, rcols, rn = pts
    n = x.shape[0]
    F = B.shape[2]
    N = nc + F
    H = np.zeros((N, N))
    g = np.zeros(N)
    u = np.empty(N)  # the point's two rows of J: its camera columns, then its parameter columns
    v = np.empty(N)
    hc = np.empty(max(F, 1), dtype=np.int64)  # the point's parameter columns of H
    cost = 0.0
    for i in range(n):
        m = rn[i]  # the free parameters that move this point: rcols[i, :m]
        # both rows at once: every entry gets the x row's product, then the y row's (the order
        # of the row-by-row sum)
        r0, r1 = x[i, 0] - f[i, 0], x[i, 1] - f[i, 1]
        cost += r0 * r0
        cost += r1 * r1
        for k in range(nc):
            u[k], v[k] = Jc[i, 0, k], Jc[i, 1, k]
        for k in range(m):
            j = rcols[i, k]
            hc[k] = nc + j
            u[nc + k] = Jx[i, 0, 0] * B[i, 0, j] + Jx[i, 0, 1] * B[i, 1, j] + Jx[i, 0, 2] * B[i, 2, j]
            v[nc + k] = Jx[i, 1, 0] * B[i, 0, j] + Jx[i, 1, 1] * B[i, 1, j] + Jx[i, 1, 2] * B[i, 2, j]
        for k1 in range(nc):  # the camera's rows: the camera block, then its parameter columns
            u1, v1 = u[k1], v[k1]
            gk = g[k1] + u1 * r0
            g[k1] = gk + v1 * r1
            Hk = H[k1]
            for k2 in range(k1, nc):
                h = Hk[k2] + u1 * u[k2]
                Hk[k2] = h + v1 * v[k2]
            for k2 in range(m):
                c2 = hc[k2]
                h = Hk[c2] + u1 * u[nc + k2]
                Hk[c2] = h + v1 * v[nc + k2]
        for k1 in range(m):
            c1 = hc[k1]
            u1, v1 = u[nc + k1], v[nc + k1]
            gk = g[c1] + u1 * r0
            g[c1] = gk + v1 * r1
            Hc = H[c1]
            for k2 in range(k1, m):
                c2 = hc[k2]
                h = Hc[c2] + u1 * u[nc + k2]
                Hc[c2] = h + v1 * v[nc + k2]
    if lam != 0.0 and prior[0].size > 0:
        _prior_normal_equations(H, g, nc, lam, e1, e2, prior)
    for a in range(N):
        for b in range(a + 1, N):
            H[b, a] = H[a, b]
    return H, g, cost


# ------------------------------------------------------------------------------------------
# One damped, block Gauss–Seidel step
# ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, error_model="numpy")
def _damping_floor(H):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``ε = 1e-10·max(max diag H, 1e-12)`` (NaN if the diagonal has a NaN before a larger value)."""
    dmax = 0.0
    for i in range(H.shape[0]):
        if H[i, i] > dmax or H[i, i] != H[i, i]:
            dmax = H[i, i]
            if dmax != dmax:
                break
    return 1e-10 * (dmax if (dmax > 1e-12 or dmax != dmax) else 1e-12)


@njit(cache=True, error_model="numpy")
def _block_gauss_seidel(H, g, cols, ptr, mu):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The damped step ``δ`` of one Levenberg–Marquardt iteration, block by block (block ``b`` is
    ``cols[ptr[b]:ptr[b + 1]]``): ``(H_bb + μ·diag H_bb + ε) δ_b = −g_b`` (Cholesky; least squares
    when not positive definite), then ``g ← g + H[:, b] δ_b`` in the columns later blocks read;
    ``ε`` = :func:`_damping_floor`.
    """
    N = H.shape[0]
    nb = ptr.size - 1
    floor = _damping_floor(H)
    delta = np.zeros(N)
    gc = g.copy()
    m_max = 0
    last = np.full(N, -1, dtype=np.int64)  # the last block that reads each column
    for b in range(nb):
        m_max = max(m_max, ptr[b + 1] - ptr[b])
        for k in range(ptr[b], ptr[b + 1]):
            last[cols[k]] = b
    Hb = np.empty((m_max, m_max))
    Lt = np.empty((m_max, m_max))
    rhs = np.empty(m_max)
    db = np.empty(m_max)
    upd = np.empty(N, dtype=np.int64)
    for b in range(nb):
        c = cols[ptr[b]:ptr[b + 1]]
        m = c.size
        for i in range(m):
            rhs[i] = gc[c[i]]
        if cholesky_factor(H, c, mu, floor, Lt):
            cholesky_solve(Lt, m, rhs, db)
        else:
            A = Hb[:m, :m]  # not positive definite (rare): NumPy's least squares
            for i in range(m):
                for j in range(m):
                    A[i, j] = H[c[i], c[j]]
                A[i, i] += mu * H[c[i], c[i]] + floor
            with objmode(sol="float64[:]"):
                sol = np.linalg.lstsq(A, rhs[:m], rcond=None)[0]
            db[:m] = sol
        n_upd = 0
        for i in range(N):  # the columns of g read after this block
            if last[i] > b:
                upd[n_upd] = i
                n_upd += 1
        for j in range(m):
            d = -db[j]
            delta[c[j]] += d
            Hj = H[c[j]]  # (H is symmetric: its row, contiguous, is the column)
            for t in range(n_upd):
                i = upd[t]
                gc[i] += Hj[i] * d
    return delta


@njit(cache=True, nogil=True, error_model="numpy")
def _shape_ridge_normal_equations(H, g, nc, p, ridge):  # pragma: no cover - compiled (tests)
    """Add the ridge ``Σ_j ρ_j·p_j²`` (``ρ = ridge``) of the free parameters ``p`` to the normal
    equations in place (``H_jj += ρ_j``, ``g_j += ρ_j·p_j`` after the ``nc`` camera columns); returns its value."""
    v = 0.0
    for j in range(p.shape[0]):
        r = ridge[j]
        if r != 0.0:
            H[nc + j, nc + j] += r
            g[nc + j] += r * p[j]
            v += r * p[j] * p[j]
    return v


@njit(cache=True, nogil=True, error_model="numpy")
def _edges_at(e1_bar, e2_bar, tri, ptr, cols, de, p):  # pragma: no cover - compiled (tests/test_kernels.py)
    """The deformed edges ``e = ē + Σ_j ∂e/∂p_j · p_j`` of the triangles ``tri`` (the
    :class:`TriangleColumns` fields; ``cols`` index ``p``), the others as given.
    """
    e1 = e1_bar.copy()
    e2 = e2_bar.copy()
    s = np.empty(6)
    for q in range(tri.size):
        k = tri[q]
        s[:] = 0.0
        for a in range(ptr[q], ptr[q + 1]):
            d = p[cols[a]]
            if d != 0.0:
                for b in range(6):
                    s[b] += de[a, b] * d
        for b in range(3):
            e1[k, b] += s[b]
            e2[k, b] += s[3 + b]
    return e1, e2


# ------------------------------------------------------------------------------------------
# The trial state of a step
# ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, error_model="numpy")
def _stepped_state(pts, dp, e1, e2, prior, with_prior):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``(X_new, e1_new, e2_new, g)`` after the parameter step ``dp``: ``X + B·dp`` over each
    point's nonzero columns, the edges (:func:`edges_at`) and the prior there (0 unless
    ``with_prior``); a non-finite step gives non-finite points.
    """
    X, B, rcols, rn = pts
    tri, ptr, cols, de, n_bar, w, w_h, cos0 = prior
    n = X.shape[0]
    finite = np.isfinite(dp).all()
    X_new = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            s = 0.0
            for k in range(rn[i]):
                j = rcols[i, k]
                s += B[i, a, j] * dp[j]
            X_new[i, a] = X[i, a] + s if finite else math.nan
    e1n, e2n = _edges_at(e1, e2, tri, ptr, cols, de, dp)
    value = _prior_value(e1n, e2n, n_bar, w, w_h, cos0) if with_prior else 0.0
    return X_new, e1n, e2n, value


# ------------------------------------------------------------------------------------------
# Correspondences and the dynamic contour
# ------------------------------------------------------------------------------------------

def vertex_columns(basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's nonzero basis columns, ``(ptr, cols)``: vertex ``i``'s are
    ``cols[ptr[i]:ptr[i + 1]]`` (increasing), the columns ``j`` with ``basis[i, :, j] ≠ 0``.
    """
    nz = np.any(basis != 0.0, axis=1)  # (N, K)
    ptr = np.zeros(nz.shape[0] + 1, dtype=np.int64)
    np.cumsum(nz.sum(axis=1), out=ptr[1:])
    return ptr, np.nonzero(nz)[1].astype(np.int64)


@njit(cache=True, nogil=True, error_model="numpy")
def _interpolate_rows(rows, i0, i1, t, vb, p, pts):  # pragma: no cover - compiled (tests)
    """Write the model points ``X_k = (1 − t_k)·v̂[i0_k] + t_k·v̂[i1_k]`` (``v̂ = v̄ + basis·p``, the
    :class:`VertexBasis` ``vb``) of the correspondences ``rows``, their basis rows and nonzero
    columns (``rcols[k, :rn[k]]``, increasing) into the :class:`Points` ``pts``.
    """
    V, basis, vptr, vcols = vb
    X, Bf, rcols, rn = pts
    for r in rows:
        a, b, tb = i0[r], i1[r], t[r]
        wa = 1.0 - tb
        Bf[r] = 0.0
        for v, w in ((a, wa), (b, tb)):
            for k in range(vptr[v], vptr[v + 1]):
                j = vcols[k]
                for c in range(3):
                    Bf[r, c, j] += w * basis[v, c, j]
        nz = 0
        for j in range(Bf.shape[2]):  # the nonzero columns, increasing (as the dense sum's order)
            if Bf[r, 0, j] != 0.0 or Bf[r, 1, j] != 0.0 or Bf[r, 2, j] != 0.0:
                rcols[r, nz] = j
                nz += 1
        rn[r] = nz
        for c in range(3):
            s = 0.0
            for k in range(nz):
                j = rcols[r, k]
                if p[j] != 0.0:
                    s += Bf[r, c, j] * p[j]
            X[r, c] = (V[a, c] * wa + V[b, c] * tb) + s


@njit(cache=True, nogil=True, error_model="numpy")
def _outline_points(vb, p):  # pragma: no cover - compiled (tests/test_kernels.py)
    """``v̄ + basis·p`` of the outline vertices (:class:`VertexBasis`: V (O, 3), basis (O, 3, K)),
    p (K,) -> (O, 3), over each vertex's nonzero columns."""
    V, basis, vptr, vcols = vb
    n_o = basis.shape[0]
    out = np.empty((n_o, 3))
    for i in range(n_o):
        for c in range(3):
            s = 0.0
            for k in range(vptr[i], vptr[i + 1]):
                j = vcols[k]
                if p[j] != 0.0:
                    s += basis[i, c, j] * p[j]
            out[i, c] = V[i, c] + s
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _match_contour(contour, x2, corr):  # pragma: no cover - compiled (tests/test_kernels.py)
    """Match each contour point to the nearest point of the projected outline edges it may lie
    on (point-to-segment, the first edge of least distance), updating the correspondences ``corr``
    ``(i0, i1, t)`` at the :class:`Contour`'s positions; returns the positions that moved.
    """
    q, E, allowed, ov, idx = contour
    i0, i1, t = corr
    L = q.shape[0]
    moved = np.empty(L, dtype=np.int64)
    n_moved = 0
    for k in range(L):
        best, best_d, best_t = 0, np.inf, 0.0
        for e in range(E.shape[0]):
            if not allowed[k, e]:
                continue
            ax, ay = x2[E[e, 0], 0], x2[E[e, 0], 1]
            abx, aby = x2[E[e, 1], 0] - ax, x2[E[e, 1], 1] - ay
            denom = max(abx * abx + aby * aby, 1e-12)
            dx, dy = q[k, 0] - ax, q[k, 1] - ay
            tt = min(max((dx * abx + dy * aby) / denom, 0.0), 1.0)
            ex, ey = dx - tt * abx, dy - tt * aby
            d2 = ex * ex + ey * ey
            if d2 < best_d:
                best, best_d, best_t = e, d2, tt
        if best_d == np.inf:  # no allowed edge is finite: the first edge (as NumPy's argmin)
            ax, ay = x2[E[0, 0], 0], x2[E[0, 0], 1]
            abx, aby = x2[E[0, 1], 0] - ax, x2[E[0, 1], 1] - ay
            denom = max(abx * abx + aby * aby, 1e-12)
            best_t = min(max(((q[k, 0] - ax) * abx + (q[k, 1] - ay) * aby) / denom, 0.0), 1.0)
        r = idx[k]
        a, b = ov[E[best, 0]], ov[E[best, 1]]
        if a != i0[r] or b != i1[r] or abs(best_t - t[r]) > 1e-9:
            i0[r], i1[r], t[r] = a, b, best_t
            moved[n_moved] = r
            n_moved += 1
    return moved[:n_moved]


# ------------------------------------------------------------------------------------------
# One outer iteration: the fused calls the solver makes (one compiled call per step tried)
# ------------------------------------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _trial_step(H, g, mu, blocks, nc, state, with_prior):  # pragma: no cover - compiled (tests)
    """The damped step at ``μ`` (:func:`block_gauss_seidel` of the ``blocks`` ``(cols, ptr)``,
    ``nc`` camera columns first) and the trial state there (:class:`SolverState` ``state``;
    :func:`stepped_state`): model points, edges, the prior (if ``with_prior``) and the outline
    vertices at ``p + δ`` (:func:`outline_points`; none when the outline has no vertex)."""
    pts, e1, e2, prior, p, free, outline = state
    delta = _block_gauss_seidel(H, g, blocks[0], blocks[1], mu)
    dp = delta[nc:]
    X_new, e1n, e2n, value = _stepped_state(pts, dp, e1, e2, prior, with_prior)
    if outline[0].shape[0] > 0:
        pn = p.copy()
        pn[free] = p[free] + dp
        outline_new = _outline_points(outline, pn)
    else:
        outline_new = np.empty((0, 3))
    return delta, X_new, e1n, e2n, value, outline_new


@njit(cache=True, error_model="numpy")
def _linearized_step(lin, f, lam, ridge, mu, blocks, nc, state):  # pragma: no cover - compiled (tests)
    """One outer iteration's compiled part (Eq. 10): the normal equations at ``state``
    (:func:`normal_equations`, plus the ridge of the weights ``ridge``, empty: none) and the first
    damped step with its trial state (:func:`trial_step`).

    ``lin``, ``f``, ``nc``, ``lam`` as :func:`normal_equations`; ``mu``, ``blocks``, ``state``
    as :func:`trial_step`. Returns ``H, g, cost`` (the ridge's value in ``cost``), then
    :func:`trial_step`'s ``delta, X_new, e1_new, e2_new, g_new, outline``.
    """
    pts, e1, e2, prior, p, free, _ = state
    H, g, cost = _normal_equations(lin, pts, f, nc, lam, e1, e2, prior)
    if ridge.size:
        cost += _shape_ridge_normal_equations(H, g, nc, p[free], ridge)
    delta, X_new, e1n, e2n, value, outline_new = _trial_step(H, g, mu, blocks, nc, state, lam != 0.0)
    return H, g, cost, delta, X_new, e1n, e2n, value, outline_new


@njit(cache=True, nogil=True, error_model="numpy")
def _rematch_contour(contour, x2, corr, vb, p, pts):  # pragma: no cover - compiled (tests)
    """The dynamic contour's re-match (:func:`match_contour`) and the model points and basis of
    the correspondences that moved (:func:`interpolate_rows` of ``vb`` and ``p``, written into
    ``pts``). Returns the positions whose correspondence moved."""
    moved = _match_contour(contour, x2, corr)
    if moved.size:
        _interpolate_rows(moved, corr[0], corr[1], corr[2], vb, p, pts)
    return moved


# the kernels as the package calls them: an interruption during a call comes through as itself
prior_value = interruptible(_prior_value)
fold_measures = interruptible(_fold_measures)
normal_equations = interruptible(_normal_equations)
block_gauss_seidel = interruptible(_block_gauss_seidel)
edges_at = interruptible(_edges_at)
stepped_state = interruptible(_stepped_state)
interpolate_rows = interruptible(_interpolate_rows)
outline_points = interruptible(_outline_points)
match_contour = interruptible(_match_contour)
shape_ridge_normal_equations = interruptible(_shape_ridge_normal_equations)
trial_step = interruptible(_trial_step)
linearized_step = interruptible(_linearized_step)
rematch_contour = interruptible(_rematch_contour)


def cache_is_cold() -> bool:
    """Whether numba's on-disk cache lacks most of these kernels (compiling them takes 11-16 s of
    CPU before the first fit), from the cache's index files (no compilation).
    """
    kernels = [f for f in globals().values() if hasattr(f, "_cache") and hasattr(f, "py_func")]
    if any(f.overloads for f in kernels):  # this process compiled or loaded them already
        return False
    try:
        cached = sum(bool(f._cache._cache_file._load_index()) for f in kernels)
    except (AttributeError, OSError):  # another numba's cache layout: say nothing
        return False
    return 2 * cached <= len(kernels)
