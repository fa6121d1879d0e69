"""The standard errors' coverage on synthetic faces (issue 22): how often the true unit lies within
±1.96 standard errors of the fit, per unit, and the per-unit calibration ``(a_j, b_j)`` of
:mod:`candidefit.fit.uncertainty` fitted to it (docs/research/uncertainty.md)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator, face_seeds
from candidefit.fit.fitter import Fitters
from candidefit.fit.uncertainty import calibration
from candidefit.model.candide import CandideModel

__all__ = ["UnitErrors", "unit_errors", "coverage", "calibrate", "Z95"]

#: The two-sided 95% normal quantile.
Z95 = 1.96


@dataclass(frozen=True, eq=False)
class UnitErrors:
    """The fits of synthetic faces at one noise level: ``error`` (F, K) fit − truth, ``se`` and the
    uncalibrated ``raw`` variance (:func:`candidefit.fit.uncertainty.raw_variances`) per unit
    ``[s, a]``, ``determined`` (F, K) not in ``parameters.undetermined``; ``ids`` the short ids."""

    noise_px: float
    ids: tuple[str, ...]
    error: np.ndarray
    se: np.ndarray
    raw: np.ndarray
    determined: np.ndarray


def unit_errors(model: CandideModel, scheme: str, n: int, seed: int, noise_px: float,
                method: str = "DLT-S-lambda") -> UnitErrors:
    """Fit ``n`` synthetic faces (seed ``seed``, :class:`~candidefit.evaluation.synthetic.SyntheticConfig`
    defaults) at ``noise_px`` pixels of landmark noise and collect the errors and standard errors."""
    fitters = Fitters(model)
    gen = SyntheticGenerator(model, fitters.get(scheme).scheme, SyntheticConfig(noise_px=noise_px))
    ids = model.shape_unit_ids + model.animation_unit_ids
    a, b = calibration(scheme, method, ids)
    rows = []
    for face in gen.faces(face_seeds(seed, n)):
        p = fitters.get(scheme, method=method, contour=face.contour).fit(face.landmarks,
                                                                        image_size=face.image_size).parameters
        se = np.asarray(p.se, dtype=float)
        with np.errstate(invalid="ignore"):  # NaN: a unit not estimated
            raw = (se * se - b * b) / a
        rows.append((np.r_[p.s, p.a] - np.r_[face.shape, face.animation], se, raw,
                     [i not in p.undetermined for i in ids]))
    error, se, raw, det = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    return UnitErrors(float(noise_px), ids, error, se, raw, det.astype(bool))


def coverage(u: UnitErrors, min_determined: float = 0.5) -> dict[str, float]:
    """Per unit short id: the share of the faces where it is determined whose truth lies within
    ±1.96 SE, for the units estimated on every face and determined on at least ``min_determined``
    of them.

    >>> e = np.array([[0.5], [3.0]]); s = np.ones((2, 1))
    >>> coverage(UnitErrors(1.0, ("AUV0",), e, s, s, np.ones((2, 1), bool)))
    {'AUV0': 0.5}
    """
    inside = np.abs(u.error) < Z95 * u.se
    out = {}
    for j, uid in enumerate(u.ids):
        d = u.determined[:, j]
        if np.isfinite(u.se[:, j]).all() and d.mean() >= min_determined:
            out[uid] = float(inside[d, j].mean())
    return out


def calibrate(studies: Sequence[UnitErrors], target: float = 0.95) -> dict[str, tuple[float, float]]:
    """The ``(a_j, b_j)`` per unit for which ``√(a·v + b²)`` covers the truth at ``target`` at each
    noise level of ``studies`` on the faces where it is determined (least squares over a grid:
    ``a`` 1e-5–40 in steps of 10%, ``b`` 0 or 1e-4–1)."""
    a_grid = 1e-5 * 1.1 ** np.arange(160)
    b_grid = np.r_[0.0, np.logspace(-4, 0, 81)]
    out = {}
    for j, uid in enumerate(studies[0].ids):
        if not all(np.isfinite(s.raw[:, j]).all() for s in studies):
            continue
        loss = np.zeros((a_grid.size, b_grid.size))
        for s in studies:
            d = s.determined[:, j] if s.determined[:, j].any() else slice(None)
            v, e = s.raw[d, j], np.abs(s.error[d, j])
            se = np.sqrt(a_grid[:, None, None] * v + b_grid[None, :, None] ** 2)
            loss += ((e < Z95 * se).mean(axis=2) - target) ** 2
        loss += 1e-6 * np.abs(np.log(a_grid))[:, None]  # ties: the raw scale, the smallest floor
        ia, ib = np.unravel_index(int(np.argmin(loss)), loss.shape)
        out[uid] = (round(float(a_grid[ia]), 4), float(f"{b_grid[ib]:.4g}"))
    return out
