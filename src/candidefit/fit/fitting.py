"""Fit CANDIDE-3 to 2D feature points (Eq. 10 of Grasshof et al.): :func:`fit_landmarks`, one
:class:`~candidefit.fit.fitter.Fitter` fit; the methods are in :mod:`candidefit.fit.procedures`
(docs/estimator.md describes each).
"""

from __future__ import annotations

from candidefit.fit.fitter import Fitter, InitialPoint, effective_lambda
from candidefit.fit.options import FitOptions
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import LandmarkScheme
from candidefit.model.candide import CandideModel

__all__ = ["Fitter", "effective_lambda", "fit_landmarks"]


def fit_landmarks(landmarks, scheme: str | LandmarkScheme = "ibug68", model: CandideModel | None = None,
                  options: FitOptions | None = None, image_size: tuple[int, int] | None = None,
                  initial: InitialPoint | None = None, fixed_shape=None, **kwargs) -> FitResult:
    """Fit CANDIDE-3 to 2D feature points (Eq. 10): ``Fitter(model, scheme, options, **kwargs).fit(...)``
    with the precomputation cached (:func:`~candidefit.fit.fitter.shared_precomputation`).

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
        With ``param`` naming the bad argument or option.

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
