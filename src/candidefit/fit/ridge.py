"""The per-unit weights of the shape ridge (``FitOptions.shape_ridge``).

The shape ridge of ``FitOptions.lambda_s`` is ``λ_s·Σ_j m_j·(d_j·s_j)²`` (``d_j`` the largest
vertex displacement of shape unit ``j``). Its multipliers ``m_j`` are chosen by name
(:data:`SHAPE_RIDGES`) or given, one per shape unit:

- ``uniform`` (default): ``m_j = 1``, every unit in model units;
- ``observability``: ``m_j ∝ 1/o_j``, ``o_j = 1 − max_k C(j, k)²`` the part of the unit's
  column that the most correlated estimable action unit ``k`` does not explain (Pearson
  correlation ``C`` of the columns of ``[S_I | A_I]``, the rows of the feature-point vertices: the
  correlation the subsets ``U_k`` are split by, :mod:`candidefit.fit.subsets`), floored at
  :data:`OBSERVABILITY_FLOOR`; normalised to geometric mean 1 over the estimable units, so
  that ``λ_s`` keeps its scale.

:data:`MUCT_BETWEEN_SUBJECT_WEIGHTS` are given weights measured on MUCT: a Gaussian prior on
the shape with each unit's spread across people (docs/estimator.md, "Which prior").
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.subsets import correlation_matrix

__all__ = [
    "SHAPE_RIDGES",
    "MUCT_BETWEEN_SUBJECT_WEIGHTS",
    "OBSERVABILITY_FLOOR",
    "check_shape_ridge",
    "shape_observability",
    "unit_multipliers",
]

#: Smallest observability ``o_j`` of the ``observability`` weights (a unit the action units
#: explain fully gets at most ``1/0.05`` = 20 times the ridge of a unit they do not explain).
OBSERVABILITY_FLOOR = 0.05
#: Multipliers ``m_j ∝ 1/σ_b,j²`` of CANDIDE-3's 14 shape units (``shape_ridge=`` these):
#: ``σ_b,j²`` the between-subject variance (one-way ANOVA, as the identity ICC) of ``d_j·s_j`` in
#: the default fits (paper prior, ``λ_t = 10``) of the 2,500 MUCT faces of the even-numbered
#: subjects (``muct68``, all cameras, mirrored faces mirrored back); geometric mean 1 over the 13
#: units muct68 estimates, "Cheeks z" (not estimated) 1. ``λ_s·Σ_j m_j·(d_j·s_j)²`` is then
#: ``∝ λ_s·Σ_j s_j²/Var_b(s_j)``: a diagonal Gaussian prior on the shape with the spread of
#: MUCT's people. The small eye units ("Eyes, width", "Eyes, height") get the strongest ridge.
MUCT_BETWEEN_SUBJECT_WEIGHTS: tuple[float, ...] = (
    0.1564, 0.258, 0.2414, 22.98, 95.18, 0.6591, 1.0, 1.254, 0.2748, 0.6134, 0.2384, 0.4148, 7.746, 0.4399)


def shape_observability(S_I: np.ndarray, A_I: np.ndarray) -> np.ndarray:
    """``o_j = 1 − max_k C(j, k)²`` per shape unit: how much of its column of ``S_I`` the most
    correlated column of ``A_I`` leaves unexplained (1: no action unit moves the points alike).

    Parameters
    ----------
    S_I : ndarray (3P, K_s)
        The shape units' rows of the feature-point vertices
        (:meth:`candidefit.fit.schemes.LandmarkScheme.pair_rows`).
    A_I : ndarray (3P, K_a)
        The same rows of the estimated action units (``K_a`` may be 0).

    Returns
    -------
    ndarray (K_s,)
        In [0, 1]; NaN for a unit that moves no feature point.
    """
    S_I = np.asarray(S_I, dtype=float)
    A_I = np.asarray(A_I, dtype=float)
    ks = S_I.shape[1]
    moves = np.any(S_I != 0, axis=0)
    if A_I.shape[1] == 0:
        return np.where(moves, 1.0, np.nan)
    moving_a = np.any(A_I != 0, axis=0)
    C = np.nan_to_num(correlation_matrix(np.hstack([S_I, A_I[:, moving_a]])))
    o = 1.0 - np.max(np.abs(C[:ks, ks:]), axis=1, initial=0.0) ** 2
    return np.where(moves, np.clip(o, 0.0, 1.0), np.nan)


def _uniform(S_I: np.ndarray, A_I: np.ndarray) -> np.ndarray:
    """``m_j = 1``."""
    return np.ones(S_I.shape[1])


def _observability(S_I: np.ndarray, A_I: np.ndarray) -> np.ndarray:
    """``m_j ∝ 1/max(o_j, OBSERVABILITY_FLOOR)`` (:func:`shape_observability`), geometric mean 1
    over the units that move a feature point (1 for the others, which are not estimated)."""
    o = shape_observability(S_I, A_I)
    ok = np.isfinite(o)
    m = np.ones(o.size)
    if ok.any():
        inv = 1.0 / np.maximum(o[ok], OBSERVABILITY_FLOOR)
        m[ok] = inv / math.exp(float(np.mean(np.log(inv))))
    return m


#: The named multipliers ``m_j`` of the shape ridge: name → function of ``(S_I, A_I)``.
SHAPE_RIDGES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "uniform": _uniform,
    "observability": _observability,
}


def check_shape_ridge(value) -> str | tuple[float, ...]:
    """``FitOptions.shape_ridge`` validated: a name of :data:`SHAPE_RIDGES`, or finite numbers
    ``>= 0`` (one per shape unit; the count is checked against the model by
    :func:`unit_multipliers`) as a tuple of floats.

    Raises
    ------
    InputError
        ``param='shape_ridge'``.
    """
    if isinstance(value, str):
        if value not in SHAPE_RIDGES:
            raise InputError(f"shape_ridge must be one of {', '.join(SHAPE_RIDGES)} or one weight per shape "
                             f"unit, got {value!r}", param="shape_ridge")
        return value
    try:
        items = list(np.asarray(value, dtype=object).ravel()) if np.ndim(value) == 1 else None
    except (TypeError, ValueError):
        items = None
    if not items or any(isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) for v in items):
        raise InputError(f"shape_ridge must be one of {', '.join(SHAPE_RIDGES)} or a sequence of real numbers "
                         f"(one weight per shape unit), got {value!r}", param="shape_ridge")
    weights = tuple(float(v) for v in items)
    if not all(math.isfinite(w) and w >= 0.0 for w in weights):
        raise InputError(f"shape_ridge must be finite weights >= 0, got {value!r}", param="shape_ridge")
    return weights


def unit_multipliers(shape_ridge: str | tuple[float, ...], S_I: np.ndarray, A_I: np.ndarray) -> np.ndarray:
    """The multipliers ``m_j`` of the shape ridge (one per shape unit) of a validated
    ``FitOptions.shape_ridge`` (:func:`check_shape_ridge`).

    Parameters
    ----------
    shape_ridge : str or tuple of float
    S_I, A_I : ndarray
        As :func:`shape_observability`.

    Returns
    -------
    ndarray (K_s,)

    Raises
    ------
    InputError
        ``param='shape_ridge'``: given weights whose count is not the model's shape units.
    """
    rule = SHAPE_RIDGES.get(shape_ridge) if isinstance(shape_ridge, str) else None
    if rule is not None:
        return rule(S_I, A_I)
    m = np.asarray(shape_ridge, dtype=float)
    if m.shape != (S_I.shape[1],):
        raise InputError(f"shape_ridge must hold one weight per shape unit ({S_I.shape[1]}), got {m.size}",
                         param="shape_ridge")
    return m
