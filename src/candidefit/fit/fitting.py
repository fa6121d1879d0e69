"""Fit CANDIDE-3 to 2D feature points: Eq. 10 of Grasshof et al.,

    min  Σ_i ‖v′_i − f′_i‖²  +  λ_t · g(T̂)          over the camera, s and a

with ``v̂ = v̄ + S·s + A·a`` (Eq. 1), ``v′`` the projected feature-point model points and ``g``
the topology prior (Eq. 9, :mod:`candidefit.fit.prior`). The methods (:data:`METHODS
<candidefit.fit.options.METHODS>`): DLT-S-λ (proposed), DLT-S, DLT-λ, DLT, WP-S and Ahlberg's
A, A6, A-WP, A6-WP; their procedures are in :mod:`candidefit.fit.procedures`,
:class:`~candidefit.fit.fitter.Fitter` runs them (docs/estimator.md describes each).
"""

from __future__ import annotations

import numpy as np

from candidefit.fit.fitter import (
    COORDINATE_MAX_PX,
    MIN_RADIUS_PX,
    MIN_RELATIVE_SPREAD,
    REFERENCE_RADIUS_PX,
    Fitter,
    InitialPoint,
    effective_lambda,
)
from candidefit.fit.options import FitOptions
from candidefit.fit.procedures import LAMBDA_RELAX_FACTOR, UNFOLD_PATIENCE
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import LandmarkScheme
from candidefit.model.candide import CandideModel

__all__ = [
    "COORDINATE_MAX_PX",
    "MIN_RADIUS_PX",
    "MIN_RELATIVE_SPREAD",
    "REFERENCE_RADIUS_PX",
    "UNFOLD_PATIENCE",
    "LAMBDA_RELAX_FACTOR",
    "Fitter",
    "effective_lambda",
    "fit_landmarks",
    "landmark_cost",
]


def landmark_cost(result: FitResult) -> float:
    """``Σ‖v′_I − f‖²`` of a result (the data term of Eq. 10), pixels²."""
    d = result.mesh.projected_landmarks - result.mesh.landmarks
    return float(np.sum(d * d))


def fit_landmarks(landmarks, scheme: str | LandmarkScheme = "ibug68", model: CandideModel | None = None,
                  options: FitOptions | None = None, image_size: tuple[int, int] | None = None,
                  initial: InitialPoint | None = None, fixed_shape=None, **kwargs) -> FitResult:
    """Fit CANDIDE-3 to 2D feature points (Eq. 10 with the chosen method): one
    ``Fitter(model, scheme, options, **kwargs).fit(...)``, its precomputation taken from a bounded
    cache (:func:`~candidefit.fit.fitter.shared_precomputation`), so a loop costs little more.

    Parameters
    ----------
    landmarks : array_like (M, 2)
        Feature points in pixels, in the scheme's order (M = ``scheme.n_points``; NaN: missing).
    scheme : str or LandmarkScheme
        ``ibug68``, ``ibug49``, ``muct68``, ``mediapipe468``, ``mediapipe478``, ``all``, a CSV path.
    model : CandideModel, optional
        Default: :func:`candidefit.model.lookup.load_model`.
    options : FitOptions, optional
        Keyword arguments override its fields (e.g. ``method="A6-WP"``, ``lambda_t=1``).
    image_size : (width, height), optional
        The pinhole camera's default principal point is its centre.
    initial : FitResult, optional
        Warm start: its parameters, and its camera if of the same kind.
    fixed_shape : array_like (14,), optional
        Hold the shape parameters; estimate pose and actions only.

    Returns
    -------
    FitResult
        Problems are in ``result.warnings`` (:data:`candidefit.fit.checks.WARNING_CODES`).

    Raises
    ------
    InputError
        With ``param`` naming the bad argument or option (landmarks not real, of the wrong shape,
        infinite, beyond ±1e6 px, too close together or on one line, too few for the camera ...).

    Examples
    --------
    >>> import numpy as np
    >>> from candidefit.fit.schemes import get_scheme
    >>> from candidefit.model.lookup import load_model
    >>> model = load_model()
    >>> scheme = get_scheme("ibug68", model)
    >>> f = np.full((68, 2), np.nan)  # the mean face seen from the front, NaN where no vertex
    >>> f[scheme.point_indices] = 320 + 150 * scheme.pair_points(model.vertices)[:, :2] * [1, -1]
    >>> r = fit_landmarks(f, scheme, model, image_size=(640, 480))
    >>> r.method, r.diagnostics.e_flip, r.diagnostics.mse_px2 < 1e-6
    ('DLT-S-lambda', 0, True)
    """
    return Fitter(model, scheme, options, **kwargs).fit(landmarks, image_size=image_size, initial=initial,
                                                        fixed_shape=fixed_shape)
