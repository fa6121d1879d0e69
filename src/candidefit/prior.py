"""The topology-preserving prior and the mesh-folding measures.

``g(T̂) = Σ_k ‖n(T̂_k) − n(T̄_k)‖²`` (Eq. 9 of Grasshof et al.): the summed squared difference
between the unit normals of the deformed triangles ``T̂_k`` (of ``v̂ = v̄ + S·s + A·a``, before
the global transform) and those of the neutral model ``T̄_k``. Because ``v̂`` is linear in the
parameters, every triangle edge is too, and the normals' derivatives are closed-form.

``e_flip`` counts the triangles whose normal turned by more than 90° from the neutral model
(``n̂_k · n̄_k < 0``); ``e_flipw`` sums the areas of those triangles (deformed, model units²).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "triangle_normals",
    "triangle_areas",
    "topology_prior",
    "TopologyPrior",
    "e_flip",
    "e_flipw",
]


def _edges(vertices: np.ndarray, triangles: np.ndarray):
    v0 = vertices[..., triangles[:, 0], :]
    return vertices[..., triangles[:, 1], :] - v0, vertices[..., triangles[:, 2], :] - v0


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals ``n(T_k) = (e1 × e2)/‖e1 × e2‖`` of every triangle.

    Parameters
    ----------
    vertices : ndarray, shape (N, 3) or (B, N, 3)
    triangles : ndarray of int, shape (T, 3)

    Returns
    -------
    ndarray, shape (T, 3) or (B, T, 3)
        Unit normals (a degenerate triangle gets the zero vector).
    """
    e1, e2 = _edges(np.asarray(vertices, dtype=float), triangles)
    c = np.cross(e1, e2)
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    return np.divide(c, norm, out=np.zeros_like(c), where=norm > 0)


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangle areas ``½‖e1 × e2‖``, shape (T,) or (B, T)."""
    e1, e2 = _edges(np.asarray(vertices, dtype=float), triangles)
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=-1)


def topology_prior(v_hat: np.ndarray, v_bar: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The prior ``g(T̂) = Σ_k ‖n(T̂_k) − n(T̄_k)‖²`` (Eq. 9); a float, or shape (B,) for a batch."""
    d = triangle_normals(v_hat, triangles) - triangle_normals(v_bar, triangles)
    return np.sum(d * d, axis=(-1, -2))


def _flipped(v_hat, v_bar, triangles):
    dots = np.sum(triangle_normals(v_hat, triangles) * triangle_normals(v_bar, triangles), axis=-1)
    return dots < 0.0


def e_flip(v_hat: np.ndarray, v_bar: np.ndarray, triangles: np.ndarray) -> int | np.ndarray:
    """``E_flip``: number of triangles whose normal turned by more than 90° (``n̂·n̄ < 0``)."""
    out = np.sum(_flipped(v_hat, v_bar, triangles), axis=-1)
    return int(out) if np.ndim(out) == 0 else out


def e_flipw(v_hat: np.ndarray, v_bar: np.ndarray, triangles: np.ndarray) -> float | np.ndarray:
    """``E_flipw``: summed area (deformed, model units²) of the flipped triangles."""
    out = np.sum(_flipped(v_hat, v_bar, triangles) * triangle_areas(v_hat, triangles), axis=-1)
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True, eq=False)
class TopologyPrior:
    """Eq. 9 as least-squares residuals ``r = n(T̂) − n(T̄)`` (3T values) with their Jacobian.

    Precomputes, for a parameter basis ``B`` (3N x K, e.g. ``[S | A]``), the edge displacements
    of every triangle per parameter, so that residuals and the Jacobian with respect to any
    subset of the parameters cost O(|U|·T) NumPy work.

    Attributes
    ----------
    triangles : ndarray (T, 3)
    n_bar : ndarray (T, 3)
        Neutral unit normals ``n(T̄_k)``.
    e1_bar, e2_bar : ndarray (T, 3)
        Neutral triangle edges.
    de1, de2 : ndarray (K, T, 3)
        Change of the edges per unit of each parameter.
    """

    triangles: np.ndarray
    n_bar: np.ndarray
    e1_bar: np.ndarray
    e2_bar: np.ndarray
    de1: np.ndarray
    de2: np.ndarray

    @classmethod
    def from_basis(cls, v_bar: np.ndarray, triangles: np.ndarray, basis: np.ndarray) -> "TopologyPrior":
        """Build from the neutral vertices (N, 3), triangles and parameter basis (3N, K)."""
        n = v_bar.shape[0]
        D = basis.T.reshape(-1, n, 3)  # (K, N, 3)
        e1, e2 = _edges(v_bar, triangles)
        de1, de2 = _edges(D, triangles)
        return cls(triangles, triangle_normals(v_bar, triangles), e1, e2, de1, de2)

    def edges(self, p: np.ndarray):
        """Edges of the deformed triangles for parameters ``p`` (K,)."""
        e1 = self.e1_bar + np.tensordot(p, self.de1, axes=1)
        e2 = self.e2_bar + np.tensordot(p, self.de2, axes=1)
        return e1, e2

    def residuals(self, p: np.ndarray) -> np.ndarray:
        """``n(T̂_k) − n(T̄_k)`` for all k, flattened (3T,)."""
        e1, e2 = self.edges(p)
        c = np.cross(e1, e2)
        nrm = np.linalg.norm(c, axis=1, keepdims=True)
        return (c / np.maximum(nrm, 1e-12) - self.n_bar).ravel()

    def measures(self, p: np.ndarray) -> tuple[float, int, float]:
        """``(g, e_flip, e_flipw)`` at parameters ``p`` in one pass (Eq. 9 and the fold counts)."""
        e1, e2 = self.edges(p)
        c = np.cross(e1, e2)
        nrm = np.linalg.norm(c, axis=1)
        n = c / np.maximum(nrm, 1e-300)[:, None]
        d = n - self.n_bar
        flipped = np.einsum("ij,ij->i", n, self.n_bar) < 0.0
        return float(np.sum(d * d)), int(flipped.sum()), float(0.5 * nrm[flipped].sum())

    def value(self, p: np.ndarray) -> float:
        """``g`` at parameters ``p`` (Eq. 9)."""
        r = self.residuals(p)
        return float(r @ r)

    def residuals_and_jacobian(self, p: np.ndarray, subset=None):
        """Residuals (3T,) and their Jacobian (3T, |U|) with respect to ``p[subset]``.

        ``∂n/∂p_j = (I − n nᵀ)(∂e1/∂p_j × e2 + e1 × ∂e2/∂p_j)/‖e1 × e2‖``.
        """
        e1, e2 = self.edges(p)
        c = np.cross(e1, e2)
        nrm = np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
        nvec = c / nrm
        de1 = self.de1 if subset is None else self.de1[subset]
        de2 = self.de2 if subset is None else self.de2[subset]
        dc = np.cross(de1, e2[None]) + np.cross(e1[None], de2)  # (m, T, 3)
        dn = (dc - nvec[None] * np.sum(dc * nvec[None], axis=2, keepdims=True)) / nrm[None]
        J = dn.reshape(dn.shape[0], -1).T  # (3T, m)
        return (nvec - self.n_bar).ravel(), J
