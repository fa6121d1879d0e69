"""Estimation of the CANDIDE-3 pose, shape and action parameters from 2D feature points.

The problem (Eq. 10 of Grasshof et al.)::

    min  Σ_i ‖v′_i − f′_i‖²  +  λ_t · g(T̂)          over the camera, s and a

with ``v̂ = v̄ + S·s + A·a`` (Eq. 1), ``v′`` the camera projection of the feature-point model
points and ``g`` the topology-preserving prior (Eq. 9, :mod:`candidefit.fit.prior`; another prior
term can be chosen with ``FitOptions.prior``, and ``FitOptions.lambda_floor`` relaxes ``λ_t``
while the fit stays fold-free).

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
  practice); ``A``/``A-WP`` all estimable ones.

Every least-squares step is a damped Gauss–Newton (Levenberg–Marquardt) step with analytic
Jacobians: the camera's Jacobian with respect to the 3D points (:mod:`candidefit.geometry`)
times the unit displacements, and the prior's closed-form normal derivatives.
"""

from __future__ import annotations

import math
import time

import numpy as np

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit import checks
from candidefit.fit.contour import _Corr, _update_contour
from candidefit.fit.options import FitOptions, _options
from candidefit.fit.result import FitDiagnostics, FitMesh, FitParameters, FitResult
from candidefit.fit.schemes import LandmarkScheme, get_scheme
from candidefit.fit.setup import FitSetup, prepare
from candidefit.fit.solver import _Solver
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import load_model

__all__ = [
    "fit_landmarks",
    "landmark_cost",
]

#: Landmark coordinates must lie within ±COORDINATE_MAX_PX pixels (no image is that large;
#: beyond, the camera estimates lose the digits they need).
COORDINATE_MAX_PX = 1e6
#: The feature points' RMS radius must be at least this many pixels, and at least
#: ``MIN_RELATIVE_SPREAD`` of their largest coordinate magnitude (measured: below, the
#: projective fit's error grows by more than a third).
MIN_RADIUS_PX = 1e-3
MIN_RELATIVE_SPREAD = 1e-6
#: RMS radius (pixels) of the feature points of the reference face that ``λ_t`` refers to
#: (a face of MUCT size, as in the paper); see :func:`effective_lambda`.
REFERENCE_RADIUS_PX = 50.0
#: Outer iterations a fit with the prior may go on past the tolerance while triangles are
#: folded (and the cost still falls); measured: 10-24 iterations unfold the last folds.
UNFOLD_PATIENCE = 20
#: λ_t continuation: the factor the prior weight is divided by each time a fit has converged
#: fold-free (until FitOptions.lambda_floor).
LAMBDA_RELAX_FACTOR = 3.0


def _check_not_coplanar(setup: FitSetup) -> None:
    """The DLT needs model points that span 3D (checked once per setup, :func:`_spans_3d`)."""
    if not setup.spans_3d:
        raise InputError(f"the model vertices of the {setup.point_indices.size} feature points lie on one "
                         "plane; the projective camera (DLT) cannot be estimated", param="scheme")


def _initial_camera(kind: str, X, f, options: FitOptions, image_size):
    if kind == "projective":
        # shapes, finiteness and degeneracy were checked by fit_landmarks and _check_not_coplanar
        return cams.ProjectiveCamera(cams.estimate_projective_dlt(X, f, validate=False))
    if kind == "weak":
        return cams.estimate_weak_perspective(X, f)
    if kind == "pinhole":
        pp = options.principal_point
        if pp is None and image_size is not None:
            pp = ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)
        # (fit_landmarks has checked that there is a principal point or an image size)
        bounds = None if options.focal_length is not None else checks.focal_bounds(image_size, f)
        return cams.estimate_pinhole(X, f, focal_length=options.focal_length, principal_point=pp,
                                     focal_range=bounds)
    raise ValueError(kind)


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------

def _real_array(value, name: str) -> np.ndarray:
    """``value`` as a float array: real numbers only (floats, or integers of at least 16 bits);
    bools, complex numbers, strings, None/objects and 8-bit integers (whose values have likely
    wrapped around) are an InputError naming ``name``."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nesting
        raise InputError(f"{name} must be a numeric array: {exc}", param=name) from None
    kind = a.dtype.kind
    if kind == "f" or (kind in "iu" and a.dtype.itemsize >= 2):
        return a.astype(float)
    what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects",
            "i": "8-bit integers (their values may have wrapped around; use int16 or wider, or floats)",
            "u": "8-bit integers (their values may have wrapped around; use int16 or wider, or floats)",
            }.get(kind, f"values of type {a.dtype}")
    raise InputError(f"{name} must be real numbers (floats or integers of 16 bits or more), got {what}", param=name)


def _check_landmarks(landmarks, scheme: LandmarkScheme) -> np.ndarray:
    """The landmarks as an (M, 2) float array; InputError (``param='landmarks'``) for a wrong
    type, shape or count, infinite values, or coordinates beyond ±COORDINATE_MAX_PX. NaN
    marks a missing point (allowed where the scheme has no model vertex)."""
    f_all = _real_array(landmarks, "landmarks")
    if f_all.ndim != 2 or f_all.shape[1] != 2:
        raise InputError(f"landmarks must be an (M, 2) array, got shape {f_all.shape}", param="landmarks")
    if f_all.shape[0] != scheme.n_points:
        raise InputError(f"{f_all.shape[0]} landmarks given, but the scheme {scheme.name!r} has "
                         f"{scheme.n_points} points", param="landmarks")
    if np.any(np.isinf(f_all)):
        bad = np.flatnonzero(np.any(np.isinf(f_all), axis=1))
        raise InputError(f"landmark coordinates must be finite; point(s) {bad.tolist()} are infinite",
                         param="landmarks")
    big = np.abs(np.nan_to_num(f_all)) > COORDINATE_MAX_PX
    if big.any():
        bad = np.flatnonzero(big.any(axis=1))
        raise InputError(f"landmark coordinates must lie within ±{COORDINATE_MAX_PX:g} px; point(s) "
                         f"{bad.tolist()[:10]} reach {np.abs(np.nan_to_num(f_all)).max():.3g} px", param="landmarks")
    return f_all


def _check_spread(f: np.ndarray, indices: np.ndarray) -> None:
    """InputError (``param='landmarks'``) when the used feature points f (n, 2) are too close
    together for their coordinates' precision, or (nearly) on one line; names the check and,
    when one point alone spoils the spread, that point (``indices``: their scheme indices)."""
    rho = checks.rms_radius(f)
    need = max(MIN_RADIUS_PX, MIN_RELATIVE_SPREAD * float(np.abs(f).max()))
    if not rho >= need:
        raise InputError(f"the feature points span only {rho:.3g} px (RMS radius about their centroid); "
                         f"at least {need:.3g} px is needed for coordinates up to {np.abs(f).max():.3g} px "
                         "(check 'spread': are they in pixels?)", param="landmarks")
    sv = np.linalg.svd((f - f.mean(axis=0)) / rho, compute_uv=False)
    if sv[1] <= 1e-6 * sv[0]:
        # one far-off point makes the rest look like a line: name it
        d = np.linalg.norm(f - np.median(f, axis=0), axis=1)
        k = int(np.argmax(d))
        rest = np.delete(f, k, axis=0)
        sv_rest = np.linalg.svd(rest - rest.mean(axis=0), compute_uv=False)
        if sv_rest[1] > 1e-6 * sv_rest[0]:
            raise InputError(f"landmark {int(indices[k])} at ({f[k, 0]:.4g}, {f[k, 1]:.4g}) lies {d[k]:.3g} px "
                             f"from the others, whose spread is {sv_rest[0] / math.sqrt(len(rest)):.3g} px; "
                             "the points are degenerate (check 'collinear': the second singular value of the "
                             f"centred points is {sv[1] / sv[0]:.1e} of the first)", param="landmarks")
        raise InputError("the feature points lie on one line (check 'collinear': the second singular value of "
                         f"the centred points is {sv[1] / sv[0]:.1e} of the first, limit 1e-6); no camera can "
                         "be estimated", param="landmarks")


def _check_image_size(image_size) -> tuple[int, int] | None:
    """``image_size`` as two positive whole numbers (width, height), or InputError."""
    if image_size is None:
        return None
    try:
        bools = any(isinstance(v, (bool, np.bool_)) for v in image_size)
    except TypeError:  # not a sequence
        bools = True
    a = _real_array(image_size, "image_size")
    if bools or a.shape != (2,) or not np.all(np.isfinite(a)) or np.any(a != np.round(a)) or np.any(a < 1) \
            or np.any(a > COORDINATE_MAX_PX):
        raise InputError(f"image_size must be two whole numbers (width, height) in [1, {COORDINATE_MAX_PX:g}] "
                         f"pixels, got {image_size!r}", param="image_size")
    return int(a[0]), int(a[1])


def _check_initial(initial, model: CandideModel) -> None:
    """A warm start must be a finite FitResult of this model's parameter count (or any object
    with ``shape``, ``animation`` and ``camera``, the camera None or a finite camera)."""
    if initial is None:
        return
    if not all(hasattr(initial, a) for a in ("shape", "animation", "camera")):
        raise InputError(f"initial must be a FitResult (a previous fit), got {type(initial).__name__}",
                         param="initial")
    shape, anim = _real_array(initial.shape, "initial"), _real_array(initial.animation, "initial")
    if shape.shape != (model.n_shape_units,) or anim.shape != (model.n_animation_units,):
        raise InputError(f"initial has {shape.size} shape and {anim.size} animation parameters; the model has "
                         f"{model.n_shape_units} and {model.n_animation_units}", param="initial")
    matrix = getattr(initial.camera, "matrix", None)  # a camera of another kind is not used
    cam_ok = matrix is None or bool(np.all(np.isfinite(np.asarray(matrix, dtype=float))))
    if not (np.all(np.isfinite(shape)) and np.all(np.isfinite(anim)) and cam_ok
            and getattr(initial, "finite", True)):
        raise InputError("initial contains NaN or infinite values (a failed fit cannot be a warm start)",
                         param="initial")


def effective_lambda(f: np.ndarray, lambda_t: float, scale_invariant: bool = True) -> float:
    """The prior weight used for feature points ``f`` (M, 2): ``λ_t·(ρ/ρ_ref)²``.

    Dividing Eq. 10 by ``(ρ/ρ_ref)²`` expresses the landmark term in pixels of the reference
    face (RMS radius ``ρ_ref`` = :data:`REFERENCE_RADIUS_PX`), so the same ``λ_t`` means the
    same trade-off for a face 40 px or 400 px wide; the minimiser is that of
    ``Σ‖v′ − f‖² + λ_t·(ρ/ρ_ref)²·g``.
    """
    if not scale_invariant:
        return float(lambda_t)
    rho2 = float(np.mean(np.sum((f - f.mean(axis=0)) ** 2, axis=1)))
    return float(lambda_t) * rho2 / REFERENCE_RADIUS_PX ** 2


def landmark_cost(result: FitResult) -> float:
    """``Σ‖v′_I − f‖²`` of a result (the data term of Eq. 10), pixels²."""
    d = result.mesh.projected_landmarks - result.mesh.landmarks
    return float(np.sum(d * d))


def fit_landmarks(landmarks, scheme: str | LandmarkScheme = "ibug68", model: CandideModel | None = None,
                  options: FitOptions | None = None, image_size: tuple[int, int] | None = None,
                  initial: FitResult | None = None, fixed_shape=None, **kwargs) -> FitResult:
    """Fit CANDIDE-3 to 2D feature points, minimising Eq. 10 with the chosen method.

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
    t_start = time.perf_counter()
    if model is None:
        model = load_model()
    elif not isinstance(model, CandideModel):
        raise InputError(f"model must be a CandideModel, got {type(model).__name__}", param="model")
    if not isinstance(scheme, LandmarkScheme):
        scheme = get_scheme(scheme, model)
    options = _options(options, kwargs)
    image_size = _check_image_size(image_size)
    f_all = _check_landmarks(landmarks, scheme)
    _check_initial(initial, model)
    if fixed_shape is not None:
        fixed_shape = _real_array(fixed_shape, "fixed_shape")
        if fixed_shape.shape != (model.n_shape_units,) or not np.all(np.isfinite(fixed_shape)):
            raise InputError(f"fixed_shape must be {model.n_shape_units} finite numbers", param="fixed_shape")
    setup = prepare(model, scheme, options, fix_shape=fixed_shape is not None)
    method = setup.method
    kind = options.camera or method.camera
    if method.camera == "linear" and options.camera not in (None, "weak"):
        raise InputError(f"method {method.name} has its own (linear orthographic) camera; "
                         "camera does not apply", param="camera")
    f = f_all[setup.point_indices]
    if not np.all(np.isfinite(f)):
        bad = setup.point_indices[~np.all(np.isfinite(f), axis=1)]
        raise InputError(f"landmark coordinates must be finite; point(s) {bad.tolist()} are NaN or inf",
                         param="landmarks")
    n_needed = 6 if kind == "projective" else 4
    if f.shape[0] < n_needed:
        raise InputError(f"{f.shape[0]} feature points with model vertices; the {kind} camera needs "
                         f"at least {n_needed}", param="landmarks")
    _check_spread(f, setup.point_indices)
    if kind == "projective":
        _check_not_coplanar(setup)
    if kind == "pinhole" and options.principal_point is None and image_size is None:
        raise InputError("the pinhole camera needs image_size or principal_point", param="image_size")

    # the face size for the scale-invariant prior weight: every given (finite) feature point
    given = f_all[np.all(np.isfinite(f_all), axis=1)]
    lambda_eff = effective_lambda(given, options.lambda_t, options.scale_invariant) if method.prior else 0.0
    numeric: list[str] = []
    with checks.numeric_warnings(numeric):
        camera, p, history, iterations, converged, proj, X, lambda_used = _solve(
            setup, f, options, kind, image_size, initial, fixed_shape, lambda_eff)
        d = proj - f
        mse = float(np.mean(np.sum(d * d, axis=1)))
        g_value, flips, flips_w = setup.prior.measures(p) if np.all(np.isfinite(p)) else (math.nan, 0, math.nan)
    warns, converged = checks.fit_checks(camera, X, f, proj, mse, p, image_size, converged, iterations, numeric)
    ks = setup.n_shape
    parameters = FitParameters.for_model(
        model, p[:ks].copy(), p[ks:].copy(),
        estimated_shape=tuple(int(i) for i in setup.free if i < ks),
        estimated_animation=tuple(int(i) - ks for i in setup.free if i >= ks),
        non_estimable_shape=setup.shape_split.non_estimable,
        non_estimable_animation=setup.non_estimable_animation,
        shape_subsets=setup.shape_split.subsets,
        animation_subsets=setup.animation_split.subsets)
    diagnostics = FitDiagnostics(
        mse_px2=mse, reprojection_rmse_px=math.sqrt(mse) if mse >= 0 else math.nan,
        e_flip=flips, e_flipw=flips_w, prior=g_value, cost_history=tuple(history),
        iterations=iterations, converged=converged, time_s=time.perf_counter() - t_start,
        lambda_t=options.lambda_t if method.prior else 0.0, lambda_t_effective=lambda_used,
        lambda_c=options.lambda_c, contour=options.contour, fit_warnings=tuple(warns))
    mesh = FitMesh(v_hat=model.vertices + (setup.basis @ p), triangles=model.triangles, model_points=X,
                   landmarks=f, projected_landmarks=proj, landmark_indices=setup.point_indices.copy())
    return FitResult(
        method=method.name if options.camera in (None, method.camera) else f"{method.name}[{kind}]",
        camera=camera, parameters=parameters, diagnostics=diagnostics, mesh=mesh,
        image_size=image_size, focal_length=options.focal_length)


def _solve(setup: FitSetup, f: np.ndarray, options: FitOptions, kind: str, image_size, initial, fixed_shape,
           lambda_eff: float):
    """Run the method from its start (zeros, a fixed shape, or the warm start ``initial``).

    Returns
    -------
    camera, p, history, iterations, converged, proj (M, 2), X (M, 3), lambda_used
        The fitted camera and parameters, the cost history, the projected feature points,
        their model points, and the prior weight the result was fitted with.
    """
    method = setup.method
    K = setup.basis.shape[2]
    p0 = np.zeros(K)
    if method.camera == "linear":
        if fixed_shape is not None:
            p0[:setup.n_shape] = fixed_shape
        # proj: the linear model's own 2D prediction
        camera, p, history, iterations, converged, proj, lambda_used = _fit_linear(setup, f, options, p0)
        X = (setup.model.vertices + (setup.basis @ p))[setup.vertex_indices]
        return camera, p, history, iterations, converged, proj, X, lambda_used
    init_cam = None
    if initial is not None:
        p0[:setup.n_shape] = initial.shape
        p0[setup.n_shape:] = initial.animation
        keep = np.zeros(K, dtype=bool)
        keep[setup.free] = True
        p0[~keep] = 0.0
        kinds = {"projective": cams.ProjectiveCamera, "weak": cams.WeakPerspectiveCamera,
                 "pinhole": cams.PinholeCamera}
        if isinstance(initial.camera, kinds[kind]):
            init_cam = initial.camera
    if fixed_shape is not None:
        p0[:setup.n_shape] = fixed_shape
    camera, p, history, iterations, converged, corr, lambda_used = _fit_camera(
        setup, f, options, kind, image_size, p0, init_cam, lambda_eff)
    X = _Corr.points_and_basis(corr, setup, p)[0]
    return camera, p, history, iterations, converged, camera.project(X), X, lambda_used


def _fit_camera(setup: FitSetup, f, options: FitOptions, kind: str, image_size,
                p0: np.ndarray, initial_camera=None, lambda_eff: float = 0.0):
    """Alternating (camera ↔ subsets) or joint (Ahlberg) fit with a real camera."""
    method = setup.method
    n = setup.point_indices.size
    corr = _Corr(setup.vertex_indices.copy(), setup.vertex_indices.copy(), np.zeros(n))
    p = p0.copy()
    X = corr.points_and_basis(setup, p)[0]
    camera = initial_camera if initial_camera is not None else _initial_camera(kind, X, f, options, image_size)
    dynamic = setup.contour_mode == "dynamic" and bool(setup.contour.any())
    if dynamic:
        _update_contour(corr, setup, camera, p, f)
    term = setup.prior.term(options.prior, angle_deg=options.prior_angle,
                            hinge_weight=options.prior_hinge_weight)
    solver = _Solver(setup, f, lambda_eff, corr, camera, p, term)
    solver.sweeps = options.sweeps
    if kind == "pinhole" and options.focal_length is None:
        solver.focal_range = checks.focal_bounds(image_size, f)
    history = [solver.cost()]
    converged = False
    it = 0
    if method.joint:
        # Ahlberg: camera and every parameter jointly, then again with the shape fixed
        tol = min(options.tol, 1e-6)
        for b in range(len(setup.blocks)):
            for _ in range(options.max_iterations):
                it += 1
                ok = solver.iterate((setup.block_local[b],), with_camera=True)
                prev, cost = history[-1], solver.cost()
                history.append(cost)
                if not ok or prev - cost <= tol * max(prev, 1e-300):
                    break
        return solver.camera, solver.p, history, it, True, corr, solver.lam
    # with camera_in_blocks the camera is refined (geometric error, Gauss–Newton) inside every
    # subset step, starting from the DLT; the separate camera step is the paper's alternation
    separate_camera_step = not options.camera_in_blocks
    # the best state seen: with the dynamic contour the correspondences move between
    # iterations, so the cost (point to nearest outline point) is not monotone by construction
    best = (history[0], solver.camera, solver.p.copy(), corr.copy())
    patience, folds_at_tol = UNFOLD_PATIENCE, None
    # λ_t continuation (FitOptions.lambda_floor): the lowest weight, scaled like λ_t itself
    floor = None
    if options.lambda_floor is not None and solver.lam > 0:
        floor = solver.lam * min(options.lambda_floor / options.lambda_t, 1.0)
    fold_free, lam_used = None, solver.lam
    for it in range(1, options.max_iterations + 1):
        if separate_camera_step and not (it == 1 and initial_camera is not None):
            solver.camera_step(kind)
        known = None if separate_camera_step else history[-1]  # Eq. 10 at the current state
        ok = solver.iterate(setup.block_local, with_camera=options.camera_in_blocks, cost=known)
        cost = solver.last_cost if ok else history[-1]
        if dynamic:
            moved = _update_contour(corr, setup, solver.camera, solver.p, f)
            if moved.size:
                solver.refresh_rows(moved)
                cost = solver.cost()
        prev = history[-1]
        history.append(cost)
        if cost < best[0]:
            best = (cost, solver.camera, solver.p.copy(), corr.copy())
        # converged: the cost stopped decreasing (relative tol) -- unless, with the prior on,
        # triangles are still folded: then up to UNFOLD_PATIENCE more iterations while the
        # cost still falls and the folds do not grow, giving the prior time to unfold them
        # (not after a relaxation of λ: a fold there ends the continuation)
        level_done = not ok
        decrease = prev - cost
        if ok and decrease <= options.tol * max(prev, 1e-300):
            n_folded = solver.n_flipped() if solver.lam else 0
            if folds_at_tol is None:
                folds_at_tol = n_folded
            if (decrease <= 0.0 or n_folded == 0 or n_folded > folds_at_tol or patience == 0
                    or fold_free is not None):
                level_done = True
            patience -= 1
        if not level_done:
            continue
        converged = True
        if floor is None:
            break
        # λ_t continuation: relax the weight while the converged fit is fold-free
        folded = solver.term.n_flipped(*setup.prior.edges(best[2])) > 0
        if folded and fold_free is not None:
            best, lam_used = fold_free
            break
        if folded or solver.lam <= floor * (1.0 + 1e-12):
            break
        fold_free = (best, solver.lam)
        _restore(solver, corr, best)
        solver.lam = max(solver.lam / LAMBDA_RELAX_FACTOR, floor)
        lam_used = solver.lam
        history.append(solver.cost())
        best = (history[-1], solver.camera, solver.p.copy(), corr.copy())
        patience, folds_at_tol, converged = UNFOLD_PATIENCE, None, False
    cost, camera, p, corr = best
    return camera, p, history, it, converged, corr, lam_used


def _restore(solver: _Solver, corr: _Corr, state) -> None:
    """Put the solver back at a saved ``(cost, camera, p, correspondences)`` state."""
    _, camera, p, saved = state
    corr.i0[:], corr.i1[:], corr.t[:] = saved.i0, saved.i1, saved.t
    solver.camera, solver.p = camera, p.copy()
    solver.refresh()


def _fit_linear(setup: FitSetup, f, options: FitOptions, p0: np.ndarray):
    """Ahlberg's Eq. 5: ``ṽ = Q̃·v̄ + D·v̄ + S·s + A·a + u`` in normalised image coordinates,
    orthographic (z dropped); one linear least-squares solve of everything, then one with the
    shape fixed. Returns the 2D prediction in pixels in place of the correspondences."""
    model = setup.model
    vi = setup.vertex_indices
    ks = setup.n_shape
    V = model.vertices[vi]  # (n, 3)
    B = setup.basis[vi]  # (n, 3, K)
    # normalise the image points to the model's frame: y up, centred, same RMS spread
    g = np.array([1.0, -1.0])
    fc = f.mean(axis=0)
    Vc = V[:, :2].mean(axis=0)
    scale = math.sqrt(np.mean(np.sum((V[:, :2] - Vc) ** 2, axis=1)) / np.mean(np.sum((f - fc) ** 2, axis=1)))
    fn = (f - fc) * g * scale + Vc
    # global columns: rotation ω (ω × v̄ for x, y), scale D = diag(dx, dy), translation u
    zeros = np.zeros(len(vi))
    rot = np.stack([np.stack([zeros, V[:, 2], -V[:, 1]], 1), np.stack([-V[:, 2], zeros, V[:, 0]], 1)], 1)
    scl = np.stack([np.stack([V[:, 0], zeros], 1), np.stack([zeros, V[:, 1]], 1)], 1)
    trn = np.broadcast_to(np.eye(2), (len(vi), 2, 2))
    G = np.concatenate([rot, scl, trn], axis=2)  # (n, 2, 7)
    p = p0.copy()
    gl = np.zeros(7)
    history = []
    for U in (setup.free, setup.free[setup.free >= ks]):
        rhs = fn - V[:, :2] - (B[:, :2, :] @ p)  # fixed part moved right (only matters in stage 2)
        rhs = rhs + B[:, :2, U] @ p[U]
        M = np.concatenate([G, B[:, :2, U]], axis=2).reshape(-1, 7 + len(U))
        sol = np.linalg.lstsq(M, rhs.ravel(), rcond=None)[0]
        gl, p[U] = sol[:7], sol[7:]
        pred = V[:, :2] + G @ gl + B[:, :2, :] @ p
        history.append(float(np.sum(((pred - Vc) / scale * g + fc - f) ** 2)))
    pred_px = (pred - Vc) / scale * g + fc
    # the camera this corresponds to: rotation exp(ω), scale, translation
    omega = gl[:3]
    s_img = (1.0 + 0.5 * (gl[3] + gl[4])) / scale
    R = cams.R_FRONTAL @ cams.rotation_matrix(omega)
    t2 = fc - s_img * (R @ np.r_[Vc - gl[5:7], 0.0])[:2]
    cam = cams.WeakPerspectiveCamera(cams.axis_angle_from_matrix(R), s_img, t2)
    return cam, p, history, 2, True, pred_px, 0.0
