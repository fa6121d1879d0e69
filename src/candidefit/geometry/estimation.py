"""Camera estimation from 3D-2D correspondences: the normalised DLT (H&Z Algorithm 7.1),
the closed-form weak-perspective camera (H&Z Algorithm 7.2) and the pinhole pose by
nonlinear least squares.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from candidefit.errors import FitError, InputError
from candidefit.geometry.cameras import PinholeCamera, WeakPerspectiveCamera, decompose_projective
from candidefit.geometry.cameras.base import _focal_in_range, _focal_range, _frozen_array, _positive
from candidefit.geometry.cameras.pinhole import projection_jacobian
from candidefit.geometry.kernels import dlt_denormalised, dlt_null_vector, dlt_system
from candidefit.geometry.rotations import axis_angle_from_matrix, skew

__all__ = [
    "estimate_projective_dlt",
    "estimate_weak_perspective",
    "estimate_pinhole",
]

_COPLANAR_TOL = 1e-6  # relative smallest/largest singular value of centred points
_NULLSPACE_TOL = 1e-10  # relative second-smallest singular value of the DLT matrix
#: The relative gap (second-smallest eigenvalue of AᵀA over its trace) above which the DLT takes
#: the inverse iteration's null vector (within about ε/gap ≈ 1e-12 of the SVD's, and no
#: degeneracy possible) instead of an SVD (:func:`candidefit.geometry.kernels.dlt_null_vector`).
_DLT_GAP = 1e-4


def _correspondences(X: Any, x: Any, weights: Any, min_points: int, what: str):
    X = np.asarray(X, dtype=float)
    x = np.asarray(x, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"{what}: 3D points must have shape (N, 3), got {X.shape}")
    if x.ndim != 2 or x.shape[1] != 2:
        raise InputError(f"{what}: image points must have shape (N, 2), got {x.shape}")
    if len(X) != len(x):
        raise InputError(f"{what}: {len(X)} 3D points but {len(x)} image points")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(x))):
        raise InputError(f"{what}: points contain NaN or infinite values")
    if weights is None:
        w = np.ones(len(X))
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (len(X),):
            raise InputError(f"{what}: weights must have shape ({len(X)},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"{what}: weights must be finite and non-negative")
    n_used = int(np.count_nonzero(w > 0))
    if n_used < min_points:
        raise InputError(f"{what} needs at least {min_points} point correspondences "
                         f"(with positive weight), got {n_used}")
    return X, x, w


def _check_spread(X: np.ndarray, x: np.ndarray, w: np.ndarray | None, what: str) -> None:
    """Raise InputError when the (weighted; ``w`` None: unweighted) 3D points ``X`` are all equal,
    collinear or coplanar, or the image points ``x`` all equal or collinear."""
    used = slice(None) if w is None else w > 0
    for Y, kind in ((X[used], "3D points"), (x[used], "image points")):
        if w is None:
            C = Y - Y.mean(axis=0)
        else:
            C = (Y - np.average(Y, axis=0, weights=w[used])) * np.sqrt(w[used])[:, None]
        check_spread_values(np.linalg.svd(C, compute_uv=False), float(np.abs(Y).max()), kind, what)


def check_spread_values(s: np.ndarray, magnitude: float, kind: str, what: str) -> None:
    """Raise InputError when the singular values ``s`` (descending) of centred points of largest
    coordinate ``magnitude`` say they coincide, are collinear or (3D) coplanar (:func:`_check_spread`)."""
    if s[0] <= 1e-12 * max(1.0, magnitude):
        raise InputError(f"{what}: all {kind} coincide")
    if s[1] < _COPLANAR_TOL * s[0]:
        raise InputError(f"{what}: the {kind} are collinear (degenerate configuration)")
    if len(s) == 3 and s[2] < _COPLANAR_TOL * s[0]:
        raise InputError(f"{what}: the 3D points are coplanar (degenerate configuration)")


def estimate_projective_dlt(X: Any, x: Any, weights: Any = None, validate: bool = True) -> np.ndarray:
    """Camera matrix (3, 4) from 3D-2D correspondences by the normalised DLT (H&Z Algorithm 7.1).

    Both point sets are normalised isotropically, the unit null vector of ``A p = 0`` is found by
    inverse iteration on ``AᵀA`` where the eigenvalue gap is certified
    (:func:`candidefit.geometry.kernels.dlt_null_vector`), else by SVD, and the normalisation is
    undone; ``|P[2, :3]| = 1`` and ``det P[:, :3] > 0``, so ``P[2] @ [X; 1]`` is the depth of ``X``.
    ``weights`` multiply each point's squared algebraic residual (0 drops it); ``validate=False``
    skips the checks (an iterative caller that checked the configuration once).

    Raises
    ------
    InputError
        Fewer than 6 points, NaN/inf, mismatched shapes, 3D points collinear or coplanar, image
        points collinear, or no unique solution (second-smallest singular value below 1e-10 relative).
    """
    what = "projective DLT"
    if validate:
        X, x, w = _correspondences(X, x, weights, 6, what)
        _check_spread(X, x, w, what)
        used = w > 0
        X, x, w = X[used], x[used], w[used]
    else:
        X, x = np.asarray(X, dtype=float), np.asarray(x, dtype=float)
        w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=float)
    X = np.ascontiguousarray(X)
    A, U, T = dlt_system(X, np.ascontiguousarray(x), np.ascontiguousarray(w), weights is not None)
    p, certified = dlt_null_vector(A, _DLT_GAP)
    if not certified:  # a small eigenvalue gap (or none): the SVD decides and solves
        _, s, Vt = np.linalg.svd(A, full_matrices=False)
        if s[-2] < _NULLSPACE_TOL * s[0]:
            raise InputError(f"{what}: the correspondences do not determine a unique camera "
                             "(degenerate configuration)")
        p = Vt[-1]
    return dlt_denormalised(p, U, T, X)


def _rotations_of_rows(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotations (..., 3, 3) whose first two rows are the orthonormal rows nearest to 2 × 3
    matrices ``M`` (..., 2, 3) (``U Vᵀ`` of their SVDs, the third row the cross product), and
    ``M``'s singular values (..., 2); one stacked SVD."""
    U, sv, Vt = np.linalg.svd(M, full_matrices=False)
    R2 = U @ Vt
    return np.concatenate([R2, np.cross(R2[..., 0, :], R2[..., 1, :])[..., None, :]], axis=-2), sv


def affine_camera(X: np.ndarray, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weighted least-squares affine camera ``x ≈ M (X − X̄) + x̄`` (H&Z Alg. 7.2) of checked
    points: ``M`` (2, 3), ``X̄``, ``x̄`` (the head pose's, unweighted: its kernel ``orthographic_pose``)."""
    Xm, xm = np.average(X, axis=0, weights=w), np.average(x, axis=0, weights=w)
    sw = np.sqrt(w)[:, None]
    At, *_ = np.linalg.lstsq((X - Xm) * sw, (x - xm) * sw, rcond=None)
    return At.T, Xm, xm


def weak_perspective_affine(X: np.ndarray, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """``(R, scale, t)`` of the closed-form weak-perspective camera of
    :func:`estimate_weak_perspective` for checked points with weights ``w``."""
    M, Xm, xm = affine_camera(X, x, w)
    R, sv = _rotations_of_rows(M)
    s = float(sv.mean())
    return R, s, xm - s * R[:2] @ Xm


def estimate_weak_perspective(X: Any, x: Any, weights: Any = None) -> WeakPerspectiveCamera:
    """Closed-form weak-perspective camera: the (weighted) affine least squares ``x ≈ A X + b``
    (H&Z Algorithm 7.2), ``A`` replaced by the nearest scaled rotation ``s R[:2]`` (``R[:2] = U Vᵀ``,
    ``s = mean(Σ)``), ``t = x̄ - s R[:2] X̄``.

    Raises
    ------
    InputError
        Fewer than 4 points, NaN/inf, coplanar 3D points or collinear image points.

    >>> X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    >>> cam = estimate_weak_perspective(X, 100.0 * X[:, :2] + [320.0, 240.0])
    >>> round(cam.scale, 9), cam.t.round(9).tolist()
    (100.0, [320.0, 240.0])
    """
    what = "weak-perspective estimate"
    X, x, w = _correspondences(X, x, weights, 4, what)
    _check_spread(X, x, w, what)
    R, s, t = weak_perspective_affine(X, x, w)
    return WeakPerspectiveCamera(axis_angle_from_matrix(R), s, t)


def _refine(cam, X, x, w, loss: str = "linear", f_scale: float = 1.0):
    """Minimise the weighted reprojection error over ``cam.params`` (analytic Jacobian) within
    ``cam.bounds()`` (e.g. an estimated focal length inside the camera's ``focal_range``)."""
    sw = np.sqrt(w)[:, None, None]

    def fun(p):
        return ((cam.with_params(p).project(X) - x) * sw[..., 0]).ravel()

    def jac(p):
        return (cam.with_params(p).jacobian_params(X) * sw).reshape(-1, cam.n_params)

    # bounded trust region: an open bound at 0 (scale, focal length > 0) becomes 1e-6 of the
    # start, and the start is moved strictly inside finite bounds
    p0 = cam.params
    lower, upper = cam.bounds()
    lower = np.where(lower == 0, 1e-6 * p0, lower)
    margin = [1e-9 * np.abs(np.where(np.isfinite(b), b, 0.0)) for b in (lower, upper)]
    p0 = np.minimum(np.maximum(p0, lower + margin[0]), upper - margin[1])
    res = scipy.optimize.least_squares(fun, p0, jac=jac, bounds=(lower, upper), method="trf",
                                       loss=loss, f_scale=f_scale, x_scale="jac", ftol=1e-14,
                                       xtol=1e-14, gtol=1e-14, max_nfev=200)
    try:
        return cam.with_params(res.x).normalized(), float(res.cost)
    except InputError:  # e.g. a negative scale or focal length: keep the start
        return cam, math.inf


_LM_MAX_STEPS = 100  # Levenberg-Marquardt steps of one pinhole refinement
_LM_FTOL = 1e-15  # relative decrease of the cost by an accepted step that ends a refinement
_LM_PTOL = 1e-14  # relative decrease predicted by the Gauss-Newton model that ends it (rounding level)


def _increment_rotation(d: np.ndarray) -> np.ndarray:
    """Rodrigues' formula ``exp([d]_x) = I + sin θ/θ [d]_x + (1 - cos θ)/θ² [d]_x²`` of a rotation
    increment ``d`` (3,) (Taylor coefficients for θ < 1e-4)."""
    th2 = float(d @ d)
    if th2 < 1e-8:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    K = skew(d)
    return np.eye(3) + a * K + b * (K @ K)


class _PinholePose:
    """The state ``(R, t, f)`` of :func:`_refine_pinhole`: weighted residuals of
    ``x = f (R X + t)_{xy} / (R X + t)_z + c`` and their Jacobian with respect to a rotation
    increment ``exp([δ]_x) R``, ``t`` and (when estimated) ``f``."""

    def __init__(self, R: np.ndarray, t: np.ndarray, f: float, X: np.ndarray, x: np.ndarray,
                 sw: np.ndarray, c: np.ndarray):
        self.R, self.t, self.f = R, t, f
        self.Y = X @ R.T  # rotated points
        self.Xc = self.Y + t
        z = self.Xc[:, 2]
        self.ok = bool(np.all(np.isfinite(self.Xc))) and bool(np.all(z != 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.q = self.Xc[:, :2] / z[:, None]  # normalised image coordinates
            self.r = ((f * self.q + c - x) * sw).ravel()
        self.cost = 0.5 * float(self.r @ self.r) if self.ok else math.inf
        if not math.isfinite(self.cost):
            self.ok, self.cost = False, math.inf

    def jacobian(self, sw: np.ndarray, estimate_focal: bool) -> np.ndarray:
        """``d r / d [δ, t(, f)]``, shape (2N, 6 or 7): ``d Xc / d δ = −[Y]_x``."""
        D = projection_jacobian(self.f, self.Xc) * sw[:, :, None]  # d x / d Xc (N, 2, 3)
        cols = [D @ -skew(self.Y), D] + ([(self.q * sw)[:, :, None]] if estimate_focal else [])
        return np.concatenate(cols, axis=2).reshape(2 * len(self.Y), -1)


def _refine_pinhole(state: _PinholePose, X: np.ndarray, x: np.ndarray, sw: np.ndarray, c: np.ndarray,
                    estimate_focal: bool, focal_range: tuple[float, float] | None
                    ) -> PinholeCamera | None:
    """Minimise ``1/2 sum_i w_i |project(X_i) - x_i|²`` over the pose (and an estimated focal length
    within ``focal_range``) by Levenberg-Marquardt, the rotation updated as ``exp([δ]_x) R``, until the
    predicted decrease is below :data:`_LM_PTOL` or an accepted step's below :data:`_LM_FTOL` of the
    cost. Returns the camera, None without a finite start or convergence in :data:`_LM_MAX_STEPS` steps.
    """
    if not state.ok:
        return None
    s, mu = state, 1e-3
    J = s.jacobian(sw, estimate_focal)
    for _step in range(_LM_MAX_STEPS):
        H, g = J.T @ J, J.T @ s.r
        # a focal length at a bound of its range that the gradient pushes outwards stays there
        free = 6 if estimate_focal and _focal_in_range(s.f - g[6], focal_range) == s.f else len(g)
        d = np.zeros(len(g))
        try:
            d[:free] = -np.linalg.solve(H[:free, :free] + np.diag(mu * np.diag(H)[:free] + 1e-300), g[:free])
        except np.linalg.LinAlgError:
            break
        pred = -float(g @ d) - 0.5 * float(d @ H @ d)  # the model's decrease by the free step
        f = _focal_in_range(s.f + float(d[6]), focal_range) if estimate_focal else s.f  # clipped to the range
        new = (_PinholePose(_increment_rotation(d[:3]) @ s.R, s.t + d[3:6], f, X, x, sw, c)
               if f > 0 and np.all(np.isfinite(d)) else None)
        tiny = pred <= _LM_PTOL * s.cost
        if tiny and new is not None and new.ok and new.cost <= s.cost * (1 + 4 * _LM_PTOL):
            s = new  # the last Gauss-Newton step, within rounding of the cost: a Newton polish
            break
        if new is not None and new.ok and new.cost < s.cost:
            done = tiny or s.cost - new.cost <= _LM_FTOL * s.cost
            s, mu = new, max(mu * 0.1, 1e-12)
            if done:
                break
            J = s.jacobian(sw, estimate_focal)
        elif tiny or mu > 1e16:
            break
        else:
            mu *= 10.0
    else:  # no convergence in _LM_MAX_STEPS steps (e.g. running away to an orthographic limit)
        return None
    return PinholeCamera(axis_angle_from_matrix(s.R), s.t, s.f, c, estimate_focal, focal_range)


def _pinhole_starts(X: np.ndarray, x: np.ndarray, w: np.ndarray, f0: float | None, c: np.ndarray,
                    focal_range: tuple[float, float] | None) -> tuple[list, InputError | None]:
    """The starts ``(R, t, f)`` of :func:`estimate_pinhole`: the DLT decomposed (when its focal
    length is positive) and the weak-perspective camera lifted to depth ``f / s`` (``f`` the known
    focal length, the DLT's, or the middle of ``focal_range``); and the DLT's error, if any."""
    starts: list[tuple[np.ndarray, np.ndarray, float]] = []
    dlt_error: InputError | None = None
    try:
        K, R, t = decompose_projective(estimate_projective_dlt(X, x, w))
        f_dlt = (K[0, 0] + K[1, 1]) / 2 if f0 is None else f0
        if f_dlt > 0:
            starts.append((R, t, f_dlt))
    except InputError as e:
        dlt_error = e
    f_weak = f0 if f0 is not None else starts[0][2] if starts else None
    if f_weak is None and focal_range is not None:  # e.g. an exactly orthographic view
        f_weak = math.sqrt(focal_range[0] * focal_range[1])
    if f_weak is not None:
        if dlt_error is not None:  # else the DLT checked the points' spread already
            _check_spread(X, x, w, "weak-perspective estimate")
        R_weak, s_weak, t_weak = weak_perspective_affine(X, x, w)
        t_xy = (t_weak - c) / s_weak
        starts.append((R_weak, np.array([t_xy[0], t_xy[1], f_weak / s_weak]), f_weak))
    return starts, dlt_error


def estimate_pinhole(X: Any, x: Any, focal_length: float | None, principal_point: Any, *,
                     weights: Any = None, initial: PinholeCamera | None = None,
                     loss: str = "linear", f_scale: float = 1.0,
                     focal_range: tuple[float, float] | None = None) -> PinholeCamera:
    """Pinhole pose (and the focal length when ``focal_length`` is None, within ``focal_range``)
    minimising ``sum_i w_i |project(X_i) - x_i|²`` (or a robust ``loss`` of
    :func:`scipy.optimize.least_squares`, ``f_scale`` in pixels).

    Starts: the normalised DLT, the weak-perspective camera and ``initial`` (how they are refined:
    docs/research/code_notes.md).

    Raises
    ------
    InputError
        Bad points or options (see :func:`estimate_projective_dlt`); a given ``focal_length``
        with which no start converges to a pose with all points in front (``param``).
    FitError
        If no start converges to a pose with all points in front of the camera.

    >>> X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1.0]])
    >>> cam = PinholeCamera([0.1, 0.2, 0.0], [0.0, 0.0, 8.0], 500.0, [320.0, 240.0])
    >>> est = estimate_pinhole(X, cam.project(X), 500.0, [320.0, 240.0])
    >>> np.allclose(est.t, cam.t)
    True
    """
    what = "pinhole pose estimate"
    estimate_focal = focal_length is None
    focal_range = _focal_range(focal_range) if estimate_focal else None  # a known focal length has none
    X, x, w = _correspondences(X, x, weights, 6 if estimate_focal else 4, what)
    if principal_point is None:
        raise InputError(f"{what}: principal_point is required (e.g. the image centre)")
    c = _frozen_array(principal_point, (2,), "principal_point")
    f0 = None if estimate_focal else _positive(focal_length, "focal_length")
    starts, dlt_error = _pinhole_starts(X, x, w, f0, c, focal_range)
    if initial is not None:
        starts.append((initial.R, np.asarray(initial.t, dtype=float), initial.focal_length))
    if not starts:
        raise dlt_error or InputError(f"{what}: no usable starting point")
    if loss == "linear":  # the starts by their cost; the first whose refinement has all points in front wins
        sw = np.sqrt(w)[:, None]
        states = [_PinholePose(R0, t0, _focal_in_range(f, focal_range), X, x, sw, c) for R0, t0, f in starts]
        for i in np.argsort([s0.cost for s0 in states], kind="stable"):
            cam = _refine_pinhole(states[i], X, x, sw, c, estimate_focal, focal_range)
            if cam is not None and np.all(cam.depth(X) > 0):
                return cam
    best, best_cost = None, math.inf  # a degenerate configuration, or a robust loss: every start refined
    for R0, t0, f in starts:
        start = PinholeCamera(axis_angle_from_matrix(R0), t0, f, c, estimate_focal, focal_range)
        cam, cost = _refine(start, X, x, w, loss, f_scale)
        if cost < best_cost and np.all(cam.depth(X) > 0):
            best, best_cost = cam, cost
    if best is None and f0 is not None:  # the caller's focal length admits no such pose
        raise InputError(f"focal_length {f0:g} px: no pinhole pose with all points in front of the camera was "
                         "found (without it, the focal length is estimated)", param="focal_length")
    if best is None:
        raise FitError(f"{what}: no pose with all points in front of the camera was found")
    return best
