"""The topology prior ``g(T̂) = Σ_k ‖n(T̂_k) − n(T̄_k)‖²`` (Eq. 9) and its relatives (:data:`PRIORS`:
``normals``, ``normals-hinge``, ``area-normals``, ``turn-hinge``), and the folding measures ``e_flip``
(triangles turned by more than 90°) and ``e_flipw`` (their area).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from candidefit.fit.kernels import TriangleColumns, edges_at, fold_measures, prior_value, triangle_columns

__all__ = [
    "triangle_normals",
    "triangle_areas",
    "topology_prior",
    "TopologyPrior",
    "e_flip",
    "e_flipw",
    "PriorTerm",
    "PRIORS",
    "unit_normals_from_edges",
]


def _edges(vertices: np.ndarray, triangles: np.ndarray):
    v0 = vertices[..., triangles[:, 0], :]
    return vertices[..., triangles[:, 1], :] - v0, vertices[..., triangles[:, 2], :] - v0


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals ``(e1 × e2)/‖e1 × e2‖`` of every triangle, (T, 3) or (B, T, 3) (degenerate: zero)."""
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
    """Eq. 9 with the edge displacements of every triangle per parameter of a basis ``B`` (3N × K)
    precomputed: ``n_bar``, ``e1_bar``/``e2_bar`` (neutral), ``de1``/``de2`` (K, T, 3),
    ``area_bar`` and their sparsity ``columns`` (:class:`~candidefit.fit.kernels.TriangleColumns`).
    """

    triangles: np.ndarray
    n_bar: np.ndarray
    e1_bar: np.ndarray
    e2_bar: np.ndarray
    de1: np.ndarray
    de2: np.ndarray
    area_bar: np.ndarray
    columns: TriangleColumns = field(init=False, repr=False)

    @classmethod
    def from_basis(cls, v_bar: np.ndarray, triangles: np.ndarray, basis: np.ndarray) -> TopologyPrior:
        """Build from the neutral vertices (N, 3), triangles and parameter basis (3N, K)."""
        n = v_bar.shape[0]
        D = basis.T.reshape(-1, n, 3)  # (K, N, 3)
        e1, e2 = _edges(v_bar, triangles)
        de1, de2 = _edges(D, triangles)
        return cls(triangles, triangle_normals(v_bar, triangles), e1, e2, de1, de2,
                   triangle_areas(v_bar, triangles))

    def __post_init__(self):
        K, T = self.de1.shape[:2]
        object.__setattr__(self, "columns", triangle_columns(self.de1, self.de2, np.arange(K), np.arange(T)))

    def term(self, name: str, **params) -> PriorTerm:
        """The prior term ``name`` (a key of :data:`PRIORS`) of this neutral mesh; ``params`` that
        the term takes (e.g. ``angle_deg`` of ``turn-hinge``) and are not None go to it, the others
        are ignored."""
        weights = PRIORS[name]
        takes = inspect.signature(weights).parameters
        kw = {k: v for k, v in params.items() if k in takes and k not in ("n_bar", "area_bar") and v is not None}
        return PriorTerm(name, self.n_bar, weights(self.n_bar, self.area_bar, **kw))

    def edges(self, p: np.ndarray):
        """Edges of the deformed triangles for parameters ``p`` (K,) (the compiled
        :func:`candidefit.fit.kernels.edges_at`, over :attr:`columns`)."""
        c = self.columns
        return edges_at(self.e1_bar, self.e2_bar, c.tri, c.ptr, c.cols, c.de, np.ascontiguousarray(p, dtype=float))

    def measures(self, p: np.ndarray) -> tuple[float, int, float]:
        """``(g, e_flip, e_flipw)`` at parameters ``p`` in one pass (Eq. 9 and the fold counts, the
        compiled :func:`candidefit.fit.kernels.fold_measures`)."""
        return fold_measures(*self.edges(p), self.n_bar)


def unit_normals_from_edges(e1: np.ndarray, e2: np.ndarray):
    """``n = c/‖c‖`` with ``c = e1 × e2``; returns ``(n (T, 3), ‖c‖ (T,))``."""
    c = np.cross(e1, e2)
    nrm = np.maximum(np.sqrt(np.einsum("ij,ij->i", c, c)), 1e-300)
    return c / nrm[:, None], nrm


class PriorTerm:
    """A topology prior ``g(T̂) = ‖r(T̂)‖²`` (:data:`PRIORS` ``name``) as least-squares residuals of the
    deformed triangles (edges ``e1, e2`` (T, 3)), per triangle ``w_k·(n̂_k − n̄_k)`` and
    ``w_h·max(0, cos θ₀ − n̂_k·n̄_k)`` with :attr:`weights` ``(w, w_h, cos θ₀)``, from which the
    compiled kernels take value, Jacobian and normal equations; :meth:`residuals` is the plain formula.
    """

    def __init__(self, name: str, n_bar: np.ndarray, weights: tuple[np.ndarray, float, float]):
        self.name = name
        self.n_bar = np.ascontiguousarray(n_bar, dtype=float)
        self.weights = weights

    def residuals(self, e1: np.ndarray, e2: np.ndarray, tri: np.ndarray | None = None) -> np.ndarray:
        """Residuals ``r`` of the triangles ``tri`` (default all) with edges ``e1[tri], e2[tri]``: the
        normal terms (3 a triangle, unless every ``w_k`` is 0), then the hinge terms (unless ``w_h`` is 0)."""
        w, w_h, cos0 = self.weights
        nb = self.n_bar
        if tri is not None:
            e1, e2, nb, w = e1[tri], e2[tri], nb[tri], w[tri]
        n = unit_normals_from_edges(e1, e2)[0]
        parts = [((n - nb) * w[:, None]).ravel()] if np.any(self.weights[0]) else []
        if w_h:
            parts.append(w_h * np.maximum(cos0 - np.einsum("ij,ij->i", n, nb), 0.0))
        return np.concatenate(parts)

    def arrays(self, c: TriangleColumns) -> tuple:
        """The term on the triangles ``c`` as the kernels take it (:class:`~candidefit.fit.kernels.PriorArrays`)."""
        return (c.tri, c.ptr, c.cols, c.de, self.n_bar, *self.weights)

    def value(self, e1: np.ndarray, e2: np.ndarray) -> float:
        """``g = ‖r‖²`` over all triangles (the compiled :func:`candidefit.fit.kernels.prior_value`)."""
        w, w_h, cos0 = self.weights
        return float(prior_value(np.ascontiguousarray(e1, dtype=float), np.ascontiguousarray(e2, dtype=float),
                                 self.n_bar, w, w_h, cos0))

    def n_flipped(self, e1: np.ndarray, e2: np.ndarray) -> int:
        """``e_flip``: triangles turned by more than 90° (the compiled
        :func:`candidefit.fit.kernels.fold_measures`)."""
        return fold_measures(np.ascontiguousarray(e1, dtype=float), np.ascontiguousarray(e2, dtype=float),
                             self.n_bar)[1]


def _normals(n_bar, area_bar):
    """The paper's prior (Eq. 9): ``g = Σ_k ‖n̂_k − n̄_k‖²``."""
    return np.ones(len(n_bar)), 0.0, 0.0


def _area_normals(n_bar, area_bar):
    """Eq. 9 weighted by the neutral areas, ``Σ_k (Ā_k/mean Ā)·‖n̂_k − n̄_k‖²``: small triangles
    (eyelids, lips) turn more freely."""
    return np.sqrt(area_bar / max(float(area_bar.mean()), 1e-300)), 0.0, 0.0


def _turn_hinge(n_bar, area_bar, angle_deg: float = 60.0):
    """Folding alone: ``g = Σ_k max(0, cos θ₀ − n̂_k·n̄_k)²`` (``θ₀ = angle_deg``)."""
    return np.zeros(len(n_bar)), 1.0, math.cos(math.radians(float(angle_deg)))


def _normals_hinge(n_bar, area_bar, angle_deg: float = 85.0, hinge_weight: float = 100.0):
    """Eq. 9 plus ``β·Σ_k max(0, cos θ₀ − n̂_k·n̄_k)²`` (``θ₀ = angle_deg``, ``β = hinge_weight``)."""
    return np.ones(len(n_bar)), math.sqrt(float(hinge_weight)), math.cos(math.radians(float(angle_deg)))


#: The prior terms by name (``FitOptions.prior``): each maps the neutral normals and areas (and its
#: keyword parameters) to the term's :attr:`PriorTerm.weights`.
PRIORS: dict[str, Callable[..., tuple[np.ndarray, float, float]]] = {
    "normals": _normals, "area-normals": _area_normals, "turn-hinge": _turn_hinge, "normals-hinge": _normals_hinge}

