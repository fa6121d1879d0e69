"""Correspondences of the jaw-line (contour) landmarks: fixed vertices, or points on the
projected model outline (the dynamic contour, as in eos).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from candidefit.fit.kernels import interpolate_rows, match_contour, outline_points
from candidefit.model.candide import CandideModel

if TYPE_CHECKING:
    from candidefit.fit.setup import FitSetup

__all__ = [
    "projected_outline",
    "silhouette_points",
]

#: What :func:`_contour_candidates` precomputes once per setup (:attr:`FitSetup.contour_candidates`):
#: ``(idx, ov, E, allowed, v_bar_o, basis_o)``, see :func:`projected_outline`.
ContourCandidates = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass
class _Corr:
    i0: np.ndarray
    i1: np.ndarray
    t: np.ndarray

    def copy(self) -> _Corr:
        return _Corr(self.i0.copy(), self.i1.copy(), self.t.copy())

    def points_and_basis(self, setup: FitSetup, p: np.ndarray):
        """Model points X (n, 3) at parameters p and their basis B_I (n, 3, K): X = X̄ + B_I·p
        (:func:`candidefit.fit.kernels.interpolate_rows`)."""
        n, K = self.i0.size, setup.basis.shape[2]
        X, B = np.empty((n, 3)), np.empty((n, 3, K))
        interpolate_rows(np.arange(n), self.i0, self.i1, self.t,
                         (setup.model.vertices, setup.basis, *setup.basis_columns),  # a VertexBasis
                         np.ascontiguousarray(p, dtype=float),
                         (X, B, np.empty((n, K), dtype=np.int64), np.empty(n, dtype=np.int64)))  # Points
        return X, B


def _contour_candidates(model: CandideModel, basis: np.ndarray, outline_edges: np.ndarray, vertex_indices: np.ndarray,
                        contour: np.ndarray) -> ContourCandidates:
    """Static part of the dynamic contour: the outline vertices, the edges in their numbering,
    and which edges each contour point may slide on (those on its side of the face; the chin
    point, near x = 0, may use all)."""
    ov, local = np.unique(outline_edges, return_inverse=True)
    idx = np.flatnonzero(contour)
    side_v = model.vertices[vertex_indices[idx], 0]
    edge_x = model.vertices[outline_edges].mean(axis=1)[:, 0]
    allowed = (np.sign(side_v)[:, None] * edge_x[None, :] >= -0.05) | (np.abs(side_v)[:, None] < 0.05)
    return idx, ov, local.reshape(-1, 2), allowed, model.vertices[ov], np.ascontiguousarray(basis[ov])


def projected_outline(setup: FitSetup, camera, p: np.ndarray):
    """``(idx, ov, E, allowed, x2)``: the contour points' positions among the pairs, the outline's
    vertices and edges (:func:`candidefit.model.outline.jaw_outline_edges`), the edges each contour
    point may lie on, and the outline vertices projected by ``camera`` at ``p`` (pixels).
    """
    idx, ov, E, allowed, v_bar_o, basis_o = setup.contour_candidates
    x2 = camera.project(outline_points((v_bar_o, basis_o, *setup.outline_columns),  # a VertexBasis
                                       np.ascontiguousarray(p, dtype=float)))
    return idx, ov, E, allowed, x2


def _update_contour(corr: _Corr, setup: FitSetup, camera, p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Dynamic contour: match each jaw-line point to the nearest point of the projected outline
    (point-to-segment over the outline edges on its side of the face, as eos does; the compiled
    :func:`candidefit.fit.kernels.match_contour`).

    Returns the indices of the correspondences that were updated (the setup has contour points)."""
    idx, ov, E, allowed, x2 = projected_outline(setup, camera, p)
    return match_contour((np.ascontiguousarray(f[idx]), E, allowed, ov, idx), x2, (corr.i0, corr.i1, corr.t))


def silhouette_points(setup: FitSetup, camera, p: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Where the contour points lie on the projected outline (the silhouette): along the ray from
    the face ``centre`` (pixels) through each point's projected vertex, the farthest crossing with
    the edges it may lie on (none: at its vertex); in the order of ``projected_outline(...)[0]``.
    """
    idx, ov, E, allowed, x2 = projected_outline(setup, camera, p)
    if idx.size == 0:
        return np.zeros((0, 2))
    v = setup.model.deform(p[:setup.n_shape], p[setup.n_shape:])[setup.vertex_indices[idx]]  # Eq. 1
    q = camera.project(v)  # the contour vertices themselves
    d = q - centre  # ray directions (L, 2)
    a, b = x2[E[:, 0]], x2[E[:, 1]]
    ab = b - a  # (E, 2)
    # centre + s·d = a + u·ab: solve for (s, u) per ray and edge (Cramer's rule)
    det = d[:, None, 0] * (-ab[None, :, 1]) - d[:, None, 1] * (-ab[None, :, 0])  # (L, E)
    rx, ry = a[None, :, 0] - centre[0], a[None, :, 1] - centre[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (rx * (-ab[None, :, 1]) - ry * (-ab[None, :, 0])) / det
        u = (d[:, None, 0] * ry - d[:, None, 1] * rx) / det
    hit = allowed & np.isfinite(s) & (np.abs(det) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (s > 0.0)
    s = np.where(hit, s, -np.inf)
    best = np.argmax(s, axis=1)
    s_best = s[np.arange(idx.size), best]
    far = np.isfinite(s_best) & (s_best > 1.0)
    out = q.copy()
    out[far] = centre + s_best[far, None] * d[far]
    return out
