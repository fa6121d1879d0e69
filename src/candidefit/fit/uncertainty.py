"""Standard errors of the fitted units from the Gauss–Newton covariance of Eq. 10 at the solution:
``√(a_j·v_j + b_j²)``, ``v_j = σ̂²·(H⁻¹)_jj`` of the joint normal equations of the camera and every
estimated unit, ``(a_j, b_j)`` calibrated per unit (:data:`SE_CALIBRATION`, ``(1, 0)`` where none
is; docs/research/uncertainty.md). A unit whose standard error exceeds its typical range
(:func:`typical_ranges`) is not determined by these landmarks for this face.
"""

from __future__ import annotations

import functools
import json
import math
from importlib.resources import files
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy.linalg import lapack

from candidefit.fit.kernels import normal_equations
from candidefit.model.candide import CandideModel

if TYPE_CHECKING:
    from candidefit.fit.procedures import FitState, Problem

__all__ = ["SE_CALIBRATION", "NormalMatrices", "calibration", "normal_matrices", "standard_errors", "raw_variances",
           "typical_ranges", "undetermined"]

#: The calibration ``(a_j, b_j)`` per unit short id, by ``scheme/method``, read once from the package
#: data file ``se_calibration.json`` (written by ``docs/scripts/se_coverage.py --calibrate``).
SE_CALIBRATION: dict[str, dict[str, tuple[float, float]]] = {
    key: {unit: (float(a), float(b)) for unit, (a, b) in units.items()}
    for key, units in json.loads(files(__package__).joinpath("se_calibration.json").read_text("utf-8")).items()}


@functools.lru_cache(maxsize=64)
def calibration(scheme: str, method: str, ids: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(a, b)`` per unit (short ids ``ids``) of :data:`SE_CALIBRATION` for the scheme and method
    (``(1, 0)`` where none is).

    >>> a, b = calibration("no-such-scheme", "DLT-S-lambda", ("AUV0",))
    >>> a.tolist(), b.tolist()
    ([1.0], [0.0])
    """
    table = SE_CALIBRATION.get(f"{scheme}/{method}", {})
    ab = np.array([table.get(i, (1.0, 0.0)) for i in ids], dtype=float).reshape(len(ids), 2)
    ab.setflags(write=False)
    return ab[:, 0], ab[:, 1]


class NormalMatrices(NamedTuple):
    """Eq. 10's normal equations at a fit's final state, the camera's ``nc`` columns first: ``JᵀJ``
    of the landmark residuals ``r`` (Jacobian ``J``) and the prior's ``λ_t·J_gᵀJ_g``."""

    data: np.ndarray
    prior: np.ndarray
    J: np.ndarray
    r: np.ndarray
    nc: int


def normal_matrices(pb: Problem, state: FitState) -> NormalMatrices | None:
    """The :class:`NormalMatrices` of the procedure's final state (None when no unit is
    estimated or the parameters are not finite)."""
    setup, free = pb.setup, pb.setup.free
    if free.size == 0 or not np.isfinite(state.p).all():
        return None
    X, B = state.correspondences.points_and_basis(setup, state.p)
    x, Jx, Jc = state.camera.linearize(X)
    nc, n = Jc.shape[2], len(X)
    J = np.concatenate([Jc, np.matmul(Jx, B[:, :, free])], axis=2).reshape(2 * n, -1)
    return NormalMatrices(J.T @ J, _prior_hessian(pb, state, nc), J, (x - pb.f).ravel(), nc)


def standard_errors(pb: Problem, normal: NormalMatrices | None, ids: tuple[str, ...]) -> np.ndarray:
    """The calibrated standard error of every parameter ``[s, a]`` (short ids ``ids``) from a fit's
    :func:`normal_matrices` (NaN for the units not estimated, or normal equations singular or not finite)."""
    v = raw_variances(pb, normal)
    a, b = calibration(pb.setup.scheme.name, pb.setup.method.name, ids)
    return np.sqrt(a * v + b * b)


def raw_variances(pb: Problem, normal: NormalMatrices | None) -> np.ndarray:
    """``σ̂²·(H⁻¹)_jj`` of every parameter ``[s, a]`` (NaN as in :func:`standard_errors`)."""
    setup, free = pb.setup, pb.setup.free
    var = np.full(setup.basis.shape[2], math.nan)
    if normal is None:
        return var
    J, r, nc = normal.J, normal.r, normal.nc
    H = normal.data + normal.prior
    ridge = pb.ridge_weights()
    if ridge is not None:
        H[nc:, nc:] += np.diag(ridge)
    parts = _inverse_parts(H, J)
    if parts is None:
        return var
    diag, trace = parts
    dof = len(r) - trace
    if not (dof > 0.5 and np.isfinite(diag).all()):
        return var
    var[free] = np.maximum(diag[nc:], 0.0) * (float(r @ r) / dof)
    return var


def _inverse_parts(H: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, float] | None:
    """``diag(H⁻¹)`` and ``tr(H⁻¹·JᵀJ)`` of a symmetric positive semi-definite ``H`` by a
    Jacobi-scaled Cholesky ``RᵀR``, floored at ``1e-12`` of the unit diagonal; None if not finite."""
    d = np.sqrt(np.diag(H))
    if not (np.isfinite(H).all() and (d > 0).all()):
        return None
    Hn = H / np.outer(d, d)
    Hn.flat[::len(d) + 1] += 1e-12
    R, info = lapack.dpotrf(Hn, lower=0, clean=1, overwrite_a=1)
    if info != 0:
        return None
    R_inv, info = lapack.dtrtri(R, lower=0, overwrite_c=1)
    if info != 0:
        return None
    K = (J / d) @ R_inv
    return np.einsum("ij,ij->i", R_inv, R_inv) / (d * d), float(np.einsum("ij,ij->", K, K))


def _prior_hessian(pb: Problem, state: FitState, nc: int) -> np.ndarray:
    """``λ·J_gᵀJ_g`` of the prior's residuals at the state (the solver's kernel with no landmark
    rows), zeros without a prior."""
    N = nc + pb.setup.free.size
    lam = state.lambda_used if pb.setup.method.prior else 0.0
    if not lam:
        return np.zeros((N, N))
    e1, e2 = pb.setup.prior.edges(state.p)
    none = np.zeros((0, 2)), np.zeros((0, 2, 3)), np.zeros((0, 2, nc))
    pts = np.zeros((0, 3)), np.zeros((0, 3, N - nc)), np.zeros((0, N - nc), dtype=np.int64), np.zeros(0, np.int64)
    return normal_equations(none, pts, np.zeros((0, 2)), nc, lam, e1, e2, pb.term.arrays(pb.setup.prior_columns))[0]


def typical_ranges(model: CandideModel) -> np.ndarray:
    """The typical range of every unit ``[s, a]``: the value that moves the unit's vertices by at
    most 0.1 model units (the synthetic faces' amplitude, ~5% of the head's height; 1 without motion).

    >>> from candidefit.model.lookup import load_model
    >>> m = load_model()
    >>> r = typical_ranges(m)
    >>> r.shape == (m.n_shape_units + m.n_animation_units,), bool((r > 0).all())
    (True, True)
    """
    d = np.concatenate([_max_displacement(model.S), _max_displacement(model.A)])
    return np.where(d > 0, 0.1 / np.where(d > 0, d, 1.0), 1.0)


def _max_displacement(units: np.ndarray) -> np.ndarray:
    """The largest vertex displacement of each unit at value 1 (``units`` (3N, K) or (N, 3, K))."""
    u = np.asarray(units, dtype=float)
    u = u.reshape(-1, 3, u.shape[-1])
    return np.sqrt((u * u).sum(axis=1)).max(axis=0) if u.size else np.zeros(u.shape[-1])


def undetermined(se: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """The indices of the units whose standard error exceeds their typical range (NaN: not estimated,
    not listed).

    >>> undetermined(np.array([0.1, 2.0, np.nan]), np.array([1.0, 1.0, 1.0])).tolist()
    [1]
    """
    return np.flatnonzero(np.asarray(se, dtype=float) > np.asarray(ranges, dtype=float))
