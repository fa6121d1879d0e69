"""Estimable parameters and the correlation subsets ``U_k`` (Section 3 of Grasshof et al.).

Only parameters that move a feature-point vertex can be estimated; of those, parameters whose
columns of ``A_I`` correlate with ``|C_A(i, j)| ≥ λ_c`` go into different subsets: a colouring of
the "too correlated" graph (networkx's greedy colouring, the strategy with the fewest colours
of a fixed list, so the split is deterministic).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from candidefit.errors import InputError

__all__ = [
    "LAMBDA_C_DEFAULT",
    "check_lambda_c",
    "SubsetSplit",
    "restrict_rows",
    "estimable_columns",
    "correlation_matrix",
    "correlation_subsets",
    "split_parameters",
    "confounded_shape_units",
]

#: Default correlation threshold λ_c (see docs/evaluation.md for the sweep that chose it).
LAMBDA_C_DEFAULT = 0.3



def check_lambda_c(lambda_c) -> float:
    """``λ_c`` as a float in (0, 1] (the one check of the threshold); InputError ``param='lambda_c'``."""
    if isinstance(lambda_c, (bool, np.bool_)) or not isinstance(lambda_c, numbers.Real):
        raise InputError(f"lambda_c must be a real number, got {lambda_c!r}", param="lambda_c")
    v = float(lambda_c)
    if not 0.0 < v <= 1.0:
        raise InputError(f"lambda_c must be in (0, 1], got {lambda_c!r}", param="lambda_c")
    return v


_STRATEGIES = ("largest_first", "DSATUR", "smallest_last", "independent_set",
               "connected_sequential_bfs")
#: Colourings kept by :func:`_colour_classes` (each a few hundred bytes).
COLOURING_CACHE_SIZE = 512


def restrict_rows(M: np.ndarray, vertex_indices) -> np.ndarray:
    """``M_I``: the rows of a (3N x K) unit matrix that belong to the vertices ``I``."""
    idx = np.asarray(vertex_indices, dtype=np.int64)
    rows = (3 * idx[:, None] + np.arange(3)[None, :]).ravel()
    return M[rows]


def estimable_columns(M_I: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Indices of the columns of ``M_I`` with at least one entry of magnitude ``> tol``."""
    return np.flatnonzero(np.any(np.abs(M_I) > tol, axis=0))


def correlation_matrix(M: np.ndarray) -> np.ndarray:
    """Pearson correlation ``C`` of the columns of ``M`` (K x K).

    A column with zero variance (a constant, non-zero column) has no defined correlation; it is
    treated as correlated with every other column (``|C| = 1``), so it ends up in a subset alone.
    """
    M = np.asarray(M, dtype=float)
    Z = M - M.mean(axis=0, keepdims=True)
    norm = np.linalg.norm(Z, axis=0)
    ok = norm > 1e-12 * max(1.0, float(np.abs(M).max(initial=0.0)))
    Zn = np.divide(Z, norm, out=np.zeros_like(Z), where=ok)
    C = Zn.T @ Zn
    bad = ~ok
    C[bad, :] = 1.0
    C[:, bad] = 1.0
    np.fill_diagonal(C, 1.0)
    return np.clip(C, -1.0, 1.0)


def correlation_subsets(C: np.ndarray, lambda_c: float) -> list[list[int]]:
    """Split ``range(K)`` into subsets ``U_k`` with ``|C(i, j)| < λ_c`` inside each (``C`` the
    K × K correlation): disjoint, each sorted, ordered by their smallest element.

    >>> import numpy as np
    >>> C = np.array([[1, 0.9, 0.1], [0.9, 1, 0.2], [0.1, 0.2, 1]])
    >>> correlation_subsets(C, 0.5)  # units 0 and 1 correlate too much to share a subset
    [[0, 2], [1]]
    >>> correlation_subsets(C, 0.95)
    [[0, 1, 2]]
    """
    lambda_c = check_lambda_c(lambda_c)
    C = np.asarray(C)
    k = C.shape[0]
    if k == 0:
        return []
    iu, ju = np.nonzero(np.triu(np.abs(C) >= lambda_c, 1))
    return [list(U) for U in _colour_classes(k, tuple(zip(iu.tolist(), ju.tolist(), strict=True)))]


@lru_cache(maxsize=COLOURING_CACHE_SIZE)
def _colour_classes(k: int, edges: tuple[tuple[int, int], ...]) -> tuple[tuple[int, ...], ...]:
    """The colour classes of the graph on ``range(k)`` with ``edges``: the greedy colouring with the
    fewest colours (the first such of :data:`_STRATEGIES` on a tie), each class sorted, ordered by
    their smallest node. Cached by the graph itself (its immutable content), so that the Fitters
    of one scheme restricted to different missing points share the colourings their graphs share."""
    import networkx as nx

    G = nx.Graph()
    G.add_nodes_from(range(k))
    G.add_edges_from(edges)
    colourings: list[dict[int, int]] = [nx.greedy_color(G, strategy=s) for s in _STRATEGIES]
    best = min(colourings, key=lambda col: max(col.values()) + 1)
    groups: dict[int, list[int]] = {}
    for node, c in best.items():
        groups.setdefault(c, []).append(node)
    return tuple(sorted((tuple(sorted(g)) for g in groups.values()), key=lambda g: g[0]))


@dataclass(frozen=True)
class SubsetSplit:
    """The estimable units of one unit matrix and their subsets: ``names`` (all units),
    ``estimable`` and ``non_estimable`` indices and the ``subsets`` ``U_k``."""

    names: tuple[str, ...]
    estimable: tuple[int, ...]
    non_estimable: tuple[int, ...]
    subsets: tuple[tuple[int, ...], ...]

    def subset_names(self) -> list[list[str]]:
        return [[self.names[i] for i in U] for U in self.subsets]


def split_parameters(M: np.ndarray, vertex_indices, names, lambda_c: float = LAMBDA_C_DEFAULT,
                     restricted: bool = True, allowed=None, M_I: np.ndarray | None = None) -> SubsetSplit:
    """The estimable units of ``M`` (``S`` or ``A``, 3N × K) for the feature-point vertices ``I``
    and their subsets ``U_k`` at ``lambda_c``.

    ``restricted``: correlate the columns of ``M_I`` (default, the poster's choice) instead of the
    full columns (the paper's figure); ``allowed``: only these units may be estimated (e.g. A6);
    ``M_I``: the pairs' rows when points lie between two vertices
    (:meth:`~candidefit.fit.schemes.LandmarkScheme.pair_rows`).

    >>> from candidefit.fit.schemes import ibug68
    >>> from candidefit.model.lookup import load_model
    >>> m, s = load_model(), ibug68()
    >>> a = split_parameters(m.A, s.vertex_indices, m.animation_unit_names, 0.3, M_I=s.pair_rows(m.A))
    >>> len(a.estimable), len(a.subsets)  # 52 of the 65 action units, in 4 subsets
    (52, 4)
    """
    if M_I is None:
        M_I = restrict_rows(M, vertex_indices)
    est = estimable_columns(M_I)
    if allowed is not None:
        est = np.array([i for i in est if i in set(int(a) for a in allowed)], dtype=np.int64)
    local = correlation_subsets(correlation_matrix((M_I if restricted else M)[:, est]), lambda_c) if est.size else []
    subsets = tuple(tuple(int(est[i]) for i in U) for U in local)
    non = tuple(int(i) for i in range(M.shape[1]) if i not in set(est.tolist()))
    return SubsetSplit(tuple(names), tuple(int(i) for i in est), non, subsets)


def confounded_shape_units(S_I: np.ndarray, A_I: np.ndarray, rtol: float = 1e-9) -> dict[int, list[int]]:
    """Shape columns of ``S_I`` that are exact combinations of columns of ``A_I`` on these rows.

    A fit cannot tell such a shape unit from those animation units by these rows alone. Maps each
    shape column to the animation columns of a sparse combination (orthogonal matching pursuit).

    >>> A = np.eye(3); S = np.array([[0.1], [0.1], [0.0]])
    >>> confounded_shape_units(S, A)
    {0: [0, 1]}
    """
    out = {}
    for j in estimable_columns(S_I):
        s, chosen = S_I[:, j], list[int]()
        r = s
        while np.linalg.norm(r) > rtol * np.linalg.norm(s) and len(chosen) < A_I.shape[1]:
            chosen.append(int(np.argmax(np.abs(A_I.T @ r))))
            x = np.linalg.lstsq(A_I[:, chosen], s, rcond=None)[0]
            r = s - A_I[:, chosen] @ x
        if np.linalg.norm(r) <= rtol * np.linalg.norm(s):
            out[int(j)] = sorted(chosen)
    return out
