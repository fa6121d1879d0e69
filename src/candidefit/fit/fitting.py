"""Estimation of the CANDIDE-3 pose, shape and action parameters from 2D feature points.

The problem (Eq. 10 of Grasshof et al.)::

    min  Σ_i ‖v′_i − f′_i‖²  +  λ_t · g(T̂)          over the camera, s and a

with ``v̂ = v̄ + S·s + A·a`` (Eq. 1), ``v′`` the camera projection of the feature-point model
points and ``g`` the topology-preserving prior (Eq. 9, :mod:`candidefit.fit.prior`; another prior
term can be chosen with ``FitOptions.prior``).

Procedures (``METHODS``):

- ``DLT-S-lambda`` (the proposed one): a 3×4 projective camera from the normalised DLT on the
  current ``v̂_I``, then each correlation subset ``U_k`` (:mod:`candidefit.fit.subsets`) in turn
  with the others held fixed, minimising Eq. 10; camera and subset steps alternate until the cost
  decreases by less than ``tol`` (relative) or ``max_iterations`` outer iterations have run.
  ``DLT-S`` is the same without the prior, ``DLT-lambda`` without subsets (all estimable
  parameters in one block), ``DLT`` without either; ``WP-S`` uses a weak-perspective camera.
- The reference methods of Ahlberg (2001) and Ahlberg & Forchheimer (2003): ``A`` (Eq. 5:
  linearised small rotation, orthographic, one linear least-squares solve) and ``A-WP``
  (Eq. 8: weak perspective, Levenberg–Marquardt over camera and parameters jointly); each first
  estimates everything jointly, then refines with the shape parameters fixed. ``A6``/``A6-WP``
  estimate only the six action unit vectors AUV0, AUV11, AUV2, AUV3, AUV14, AUV5 (the usual
  practice); ``A``/``A-WP`` all estimable ones. ``A``/``A6`` report the best weak-perspective
  camera of their fitted model points (and its projections).

Each method's ``procedure`` (alternating, joint, linear) is in :mod:`candidefit.fit.procedures`;
:class:`candidefit.fit.fitter.Fitter` runs the skeleton validate -> prepare -> procedure -> result.

Every least-squares step is a damped Gauss–Newton (Levenberg–Marquardt) step with analytic
Jacobians: the camera's Jacobian with respect to the 3D points (:mod:`candidefit.geometry`)
times the unit displacements, and the prior's closed-form normal derivatives.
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
    """Fit CANDIDE-3 to 2D feature points, minimising Eq. 10 with the chosen method: one
    ``Fitter(model, scheme, options, **kwargs).fit(...)`` (:class:`~candidefit.fit.fitter.Fitter`).

    Called in a loop it costs little more than ``Fitter.fit``: the Fitter's precomputation (the
    setup, subsets, prior, contour candidates) comes from a bounded cache of the 8 most recently
    used (:func:`candidefit.fit.fitter.shared_precomputation`), keyed by content (the model's and
    the scheme's ``fingerprint`` and the validated options), and holds only immutable data, so
    the results are those of a fresh Fitter. A Fitter of your own still saves the validation of
    the options and scheme per call, and runs ``fit_many`` in workers.

    Parameters
    ----------
    landmarks : array_like (M, 2)
        Feature points in pixels, in the order of the scheme (M = ``scheme.n_points``).
    scheme : str or LandmarkScheme
        ``ibug68``, ``ibug49``, ``all``, a CSV path, or a scheme object.
    model : CandideModel, optional
        Default: :func:`candidefit.model.lookup.load_model`.
    options : FitOptions, optional
        Method and parameters; keyword arguments override its fields
        (e.g. ``method="A6-WP"``, ``lambda_t=1``).
    image_size : (width, height), optional
        Needed for the pinhole camera's default principal point; validated if given.
    initial : FitResult, optional
        Warm start (e.g. the previous video frame): its parameters, and its camera when it is
        of the same kind, are the starting point.
    fixed_shape : array_like (14,), optional
        Hold the shape parameters at these values and estimate only pose and action
        parameters (e.g. a video's shape, once settled).

    Returns
    -------
    FitResult
        Checked for sanity: problems are in ``result.warnings`` with the codes of
        :data:`candidefit.fit.checks.WARNING_CODES` (points outside the image, a large reprojection
        error, a degenerate camera, no head pose, a face turned away, numerical trouble). A
        result with NaN or infinite values has ``converged`` False, ``finite`` False and a
        ``non_finite`` warning.

    Raises
    ------
    InputError
        With ``param`` naming the argument: landmarks that are not real numbers (bool,
        complex, strings, None, 8-bit integers), of the wrong shape or count, infinite, beyond
        ±1e6 px, spanning too little (RMS radius below 1e-3 px or 1e-6 of their magnitude), on
        one line, too few for the camera (DLT needs 6); a bad ``image_size``, ``initial``,
        ``fixed_shape``, ``model`` or option (``lambda_t`` ...), an unknown keyword option.
    """
    return Fitter(model, scheme, options, **kwargs).fit(landmarks, image_size=image_size, initial=initial,
                                                        fixed_shape=fixed_shape)
