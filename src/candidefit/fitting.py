"""Estimation of the CANDIDE-3 pose, shape and action parameters from 2D feature points.

The problem (Eq. 10 of Grasshof et al.)::

    min  Σ_i ‖v′_i − f′_i‖²  +  λ_t · g(T̂)          over the camera, s and a

with ``v̂ = v̄ + S·s + A·a`` (Eq. 1), ``v′`` the camera projection of the feature-point model
points and ``g`` the topology-preserving prior (Eq. 9, :mod:`candidefit.prior`).

Procedures (``METHODS``):

- ``DLT-S-lambda`` (the proposed one): a 3×4 projective camera from the normalised DLT on the
  current ``v̂_I``, then each correlation subset ``U_k`` (:mod:`candidefit.subsets`) in turn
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
Jacobians: the camera's Jacobian with respect to the 3D points (:mod:`candidefit.cameras`)
times the unit displacements, and the prior's closed-form normal derivatives.
"""

from __future__ import annotations

import math
import time
import warnings as _warnings
from dataclasses import dataclass, replace

import numpy as np

from . import cameras as cams
from .errors import FitError, InputError
from .landmarks import LandmarkScheme, get_scheme
from .model import CandideModel, load_model
from .prior import TopologyPrior, e_flip, e_flipw
from .result import FitResult
from .subsets import LAMBDA_C_DEFAULT, SubsetSplit, split_parameters

__all__ = [
    "Method",
    "METHODS",
    "A6_UNITS",
    "CONTOUR_MODES",
    "FitOptions",
    "FitSetup",
    "prepare",
    "fit_landmarks",
    "landmark_cost",
]

#: The six action unit vectors of the usual practice (Ahlberg & Forchheimer 2003).
A6_UNITS = ("AUV0", "AUV11", "AUV2", "AUV3", "AUV14", "AUV5")
#: Treatments of the sliding jaw-line (contour) landmarks.
CONTOUR_MODES = ("fixed", "exclude", "dynamic")
CAMERAS = ("projective", "pinhole", "weak", "linear")
LAMBDA_T_DEFAULT = 10.0


@dataclass(frozen=True)
class Method:
    """A fitting procedure.

    Attributes
    ----------
    name : str
    camera : {'projective', 'pinhole', 'weak', 'linear'}
        ``linear`` is Ahlberg's Eq. 5 (linearised rotation, orthographic).
    subsets : bool
        Estimate the correlation subsets ``U_k`` in turn (else all parameters in one block).
    prior : bool
        Add the topology-preserving prior ``λ_t·g`` (Eq. 9).
    action_units : {'estimable', 'a6'}
        Which action parameters may be estimated.
    joint : bool
        Ahlberg's scheme: camera and parameters in one joint solve, then again with the shape
        fixed (instead of alternating camera and parameter steps).
    """

    name: str
    camera: str
    subsets: bool
    prior: bool
    action_units: str = "estimable"
    joint: bool = False


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("A", "linear", False, False, "estimable", True),
    Method("A6", "linear", False, False, "a6", True),
    Method("A-WP", "weak", False, False, "estimable", True),
    Method("A6-WP", "weak", False, False, "a6", True),
    Method("WP-S", "weak", True, False),
    Method("DLT", "projective", False, False),
    Method("DLT-S", "projective", True, False),
    Method("DLT-lambda", "projective", False, True),
    Method("DLT-S-lambda", "projective", True, True),
)}
_ALIASES = {"dlt-s-λ": "DLT-S-lambda", "dlt-λ": "DLT-lambda"}


def get_method(name: str | Method) -> Method:
    """Look a method up by name (case-insensitive; ``λ`` may stand for ``lambda``)."""
    if isinstance(name, Method):
        return name
    key = _ALIASES.get(name.lower(), name)
    for n, m in METHODS.items():
        if n.lower() == key.lower():
            return m
    raise InputError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`fit_landmarks`.

    Attributes
    ----------
    method : str
        A key of :data:`METHODS` (default ``DLT-S-lambda``).
    camera : str, optional
        Override the method's camera: ``projective``, ``pinhole`` (calibrated; its pose is the
        head pose) or ``weak``.
    lambda_t : float
        Weight of the prior (the paper found 10 best of 0.1, 1, 10, 100). Only used by methods
        with a prior.
    lambda_c : float
        Correlation threshold of the subsets, in (0, 1].
    correlation : {'restricted', 'full'}
        Correlate the rows of the feature-point vertices only (default), or the full columns.
    contour : {'fixed', 'exclude', 'dynamic'}
        How the jaw-line landmarks correspond: fixed vertices (the paper), left out, or matched
        to the nearest point of the projected model outline at every iteration.
    focal_length : float, optional
        Pinhole focal length in pixels; estimated when None.
    principal_point : (float, float), optional
        Pinhole principal point; default the image centre.
    max_iterations : int
        Cap on the outer (camera ↔ subsets) iterations.
    tol : float
        Stop when the cost decreases by less than ``tol`` times its value.
    inner_iterations : int
        Gauss–Newton steps per subset and outer iteration.
    """

    method: str = "DLT-S-lambda"
    camera: str | None = None
    lambda_t: float = LAMBDA_T_DEFAULT
    lambda_c: float = LAMBDA_C_DEFAULT
    correlation: str = "restricted"
    contour: str = "fixed"
    focal_length: float | None = None
    principal_point: tuple[float, float] | None = None
    max_iterations: int = 100
    tol: float = 1e-7
    inner_iterations: int = 1
    camera_in_blocks: bool = False

    def validated(self) -> "FitOptions":
        m = get_method(self.method)
        if self.camera is not None and self.camera not in ("projective", "pinhole", "weak"):
            raise InputError(f"--camera must be projective, pinhole or weak, got {self.camera!r}")
        if not (math.isfinite(self.lambda_t) and self.lambda_t >= 0):
            raise InputError(f"--lambda must be a finite number >= 0, got {self.lambda_t}")
        if not (0.0 < self.lambda_c <= 1.0):
            raise InputError(f"--lambda-c must be in (0, 1], got {self.lambda_c}")
        if self.correlation not in ("restricted", "full"):
            raise InputError(f"correlation must be 'restricted' or 'full', got {self.correlation!r}")
        if self.contour not in CONTOUR_MODES:
            raise InputError(f"--contour must be one of {', '.join(CONTOUR_MODES)}, got {self.contour!r}")
        if self.focal_length is not None and not (math.isfinite(self.focal_length) and self.focal_length > 0):
            raise InputError(f"--focal-length must be a positive number, got {self.focal_length}")
        if self.max_iterations < 1 or self.inner_iterations < 1:
            raise InputError("iteration counts must be at least 1")
        return replace(self, method=m.name)


# ------------------------------------------------------------------------------------------
# Precomputation for a (model, scheme, method) combination
# ------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FitSetup:
    """What a fit needs that depends only on the model, the scheme and the method.

    Attributes
    ----------
    model, scheme, method
    basis : ndarray (N, 3, K)
        ``[S | A]`` reshaped per vertex; parameter vector ``p = [s; a]`` (K = 14 + 65).
    prior : TopologyPrior
    shape_split, animation_split : SubsetSplit
    blocks : tuple of ndarray
        Parameter indices (into ``p``) estimated together, in order.
    free : ndarray
        All estimated parameter indices.
    point_indices, vertex_indices, contour : ndarray
        The scheme's pairs after the contour treatment.
    """

    model: CandideModel
    scheme: LandmarkScheme
    method: Method
    basis: np.ndarray
    prior: TopologyPrior
    shape_split: SubsetSplit
    animation_split: SubsetSplit
    blocks: tuple[np.ndarray, ...]
    free: np.ndarray
    point_indices: np.ndarray
    vertex_indices: np.ndarray
    contour: np.ndarray
    contour_mode: str
    outline_edges: np.ndarray

    @property
    def n_shape(self) -> int:
        return self.model.n_shape_units


_SETUP_CACHE: dict = {}


def _outline_edges(model: CandideModel) -> np.ndarray:
    """Edges on which a jaw-line landmark may slide: the mesh boundary below the eyes and every
    interior edge of the cheeks and jaw (silhouette candidates), as vertex pairs (E, 2)."""
    T = model.triangles
    E = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    u, inv, counts = np.unique(E, axis=0, return_inverse=True, return_counts=True)
    v = model.vertices
    low = (v[u[:, 0], 1] < 0.35) & (v[u[:, 1], 1] < 0.35)
    # exclude the mouth opening and the lips: keep edges away from the mouth's x-range or
    # on the outer boundary
    mid = np.abs(v[u, 0]).max(axis=1) > 0.3
    outer = (counts == 1) & ~((np.abs(v[u[:, 0], 1] + 0.461) < 1e-6) & (np.abs(v[u[:, 1], 1] + 0.461) < 1e-6))
    keep = low & (outer | mid)
    return u[keep]


def prepare(model: CandideModel, scheme: LandmarkScheme, options: FitOptions) -> FitSetup:
    """Precompute the :class:`FitSetup` (cached per model, scheme and subset options)."""
    method = get_method(options.method)
    key = (id(model), scheme.name, tuple(np.asarray(scheme.point_indices).tolist()),
           tuple(np.asarray(scheme.vertex_indices).tolist()), tuple(np.asarray(scheme.contour).tolist()),
           method.name, options.lambda_c, options.correlation, options.contour)
    hit = _SETUP_CACHE.get(key)
    if hit is not None and hit.model is model:
        return hit
    pi = np.asarray(scheme.point_indices)
    vi = np.asarray(scheme.vertex_indices)
    contour = np.asarray(scheme.contour, dtype=bool)
    if options.contour == "exclude":
        pi, vi, contour = pi[~contour], vi[~contour], contour[~contour]
    restricted = options.correlation == "restricted"
    allowed_a = None
    if method.action_units == "a6":
        allowed_a = [model.animation_unit_index(u) for u in A6_UNITS]
    # subsets from the fixed correspondence (contour points included at their nominal vertices)
    sh = split_parameters(model.S, vi, model.shape_unit_names, options.lambda_c, restricted)
    an = split_parameters(model.A, vi, model.animation_unit_names, options.lambda_c, restricted,
                          allowed=allowed_a)
    ks = model.n_shape_units
    if method.subsets:
        blocks = [np.array(U) for U in sh.subsets] + [np.array(U) + ks for U in an.subsets]
    else:
        blocks = [np.concatenate([np.array(sh.estimable, dtype=int), np.array(an.estimable, dtype=int) + ks])]
        sh = replace(sh, subsets=(sh.estimable,) if sh.estimable else ())
        an = replace(an, subsets=(an.estimable,) if an.estimable else ())
    blocks = tuple(b.astype(np.int64) for b in blocks if b.size)
    free = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
    basis_mat = np.hstack([model.S, model.A])
    basis = basis_mat.reshape(model.n_vertices, 3, -1)
    prior = TopologyPrior.from_basis(model.vertices, model.triangles, basis_mat)
    setup = FitSetup(model, scheme, method, basis, prior, sh, an, blocks, np.sort(free), pi, vi,
                     contour, options.contour, _outline_edges(model))
    if len(_SETUP_CACHE) > 64:
        _SETUP_CACHE.clear()
    _SETUP_CACHE[key] = setup
    return setup


# ------------------------------------------------------------------------------------------
# Correspondences: model points X_k = (1 − t_k)·v[i0_k] + t_k·v[i1_k]
# ------------------------------------------------------------------------------------------

@dataclass
class _Corr:
    i0: np.ndarray
    i1: np.ndarray
    t: np.ndarray

    def points_and_basis(self, setup: FitSetup, p: np.ndarray):
        """Model points X (n, 3) at parameters p and their basis B_I (n, 3, K): X = X̄ + B_I·p."""
        w0 = (1.0 - self.t)[:, None, None]
        w1 = self.t[:, None, None]
        B = w0 * setup.basis[self.i0] + w1 * setup.basis[self.i1]
        Xbar = w0[:, :, 0] * setup.model.vertices[self.i0] + w1[:, :, 0] * setup.model.vertices[self.i1]
        return Xbar + B @ p, B


def _point_to_segments(q: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Nearest point of each segment (a_j, b_j) to each query q_i: distances² (Q, E) and t (Q, E)."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    t = np.clip(np.einsum("qed,ed->qe", q[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.sum((near - q[:, None, :]) ** 2, axis=2), t


def _update_contour(corr: _Corr, setup: FitSetup, camera, v_hat: np.ndarray, f: np.ndarray) -> None:
    """Dynamic contour: match each jaw-line point to the nearest point of the projected outline
    (point-to-segment over the outline edges on its side of the face), as eos does."""
    idx = np.flatnonzero(setup.contour)
    if idx.size == 0:
        return
    E = setup.outline_edges
    x2 = camera.project(v_hat)
    a, b = x2[E[:, 0]], x2[E[:, 1]]
    d2, t = _point_to_segments(f[idx], a, b)
    side_v = setup.model.vertices[setup.vertex_indices[idx], 0]
    edge_x = setup.model.vertices[E].mean(axis=1)[:, 0]
    same_side = (np.sign(side_v)[:, None] * edge_x[None, :] >= -0.05) | (np.abs(side_v)[:, None] < 0.05)
    d2 = np.where(same_side, d2, np.inf)
    best = np.argmin(d2, axis=1)
    corr.i0[idx] = E[best, 0]
    corr.i1[idx] = E[best, 1]
    corr.t[idx] = t[np.arange(idx.size), best]


# ------------------------------------------------------------------------------------------
# Least squares
# ------------------------------------------------------------------------------------------

def _lm(fun, x0: np.ndarray, max_iter: int, mu0: float = 1e-3, tol: float = 1e-12):
    """Levenberg–Marquardt on ``fun(x) -> (r, J)``; returns (x, cost).

    Solves ``(JᵀJ + μ·diag(JᵀJ) + μ·ε·I) δ = −Jᵀr``; a step is taken only if it lowers ``‖r‖²``
    (else μ grows tenfold), so the cost never increases.
    """
    x = x0.copy()
    r, J = fun(x)
    cost = float(r @ r)
    mu = mu0
    n = x.size
    for _ in range(max_iter):
        g = J.T @ r
        H = J.T @ J
        d = np.diag(H).copy()
        scale = max(float(d.max(initial=0.0)), 1e-12)
        accepted = False
        for _try in range(8):
            A = H + mu * np.diag(d + 1e-9 * scale)
            try:
                step = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                step = -np.linalg.lstsq(A, g, rcond=None)[0]
            x_new = x + step
            r_new, J_new = fun(x_new)
            c_new = float(r_new @ r_new)
            if np.isfinite(c_new) and c_new <= cost:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        x, r, J, cost = x_new, r_new, J_new, c_new
        mu = max(mu / 10.0, 1e-9)
        if rel < tol or cost == 0.0:
            break
        if n == 0:
            break
    return x, cost


class _Problem:
    """Eq. 10 for one set of feature points: residuals and Jacobians for the solvers."""

    def __init__(self, setup: FitSetup, f: np.ndarray, lambda_t: float, corr: _Corr):
        self.setup = setup
        self.f = f
        self.sq_lambda = math.sqrt(lambda_t) if setup.method.prior else 0.0
        self.corr = corr
        self.refresh(np.zeros(setup.basis.shape[2]))

    def refresh(self, p):
        self.X, self.B = self.corr.points_and_basis(self.setup, p)

    def landmark_residuals(self, camera, X):
        return (camera.project(X) - self.f).ravel()

    def cost(self, camera, p) -> float:
        X = self.X_at(p)
        r = self.landmark_residuals(camera, X)
        c = float(r @ r)
        if self.sq_lambda:
            c += self.sq_lambda ** 2 * self.setup.prior.value(p)
        return c

    def X_at(self, p):
        w0 = (1.0 - self.corr.t)[:, None]
        Xbar = w0 * self.setup.model.vertices[self.corr.i0] + (1 - w0) * self.setup.model.vertices[self.corr.i1]
        return Xbar + self.B @ p

    def block_fun(self, camera, p, U):
        """Residuals and Jacobian of Eq. 10 with respect to ``p[U]``, the rest held fixed."""
        B_U = self.B[:, :, U]
        p_work = p.copy()

        def fun(x):
            p_work[U] = x
            X = self.X_at(p_work)
            r = self.landmark_residuals(camera, X)
            Jx = camera.jacobian_points(X)  # (n, 2, 3)
            J = np.einsum("nij,njk->nik", Jx, B_U).reshape(-1, len(U))
            if self.sq_lambda:
                rp, Jp = self.setup.prior.residuals_and_jacobian(p_work, U)
                r = np.concatenate([r, self.sq_lambda * rp])
                J = np.vstack([J, self.sq_lambda * Jp])
            return r, J

        return fun

    def joint_fun(self, camera, p, U):
        """Residuals and Jacobian with respect to the camera parameters and ``p[U]`` jointly."""
        B_U = self.B[:, :, U]
        nc = camera.n_params
        p_work = p.copy()

        def fun(x):
            cam = camera.with_params(x[:nc])
            p_work[U] = x[nc:]
            X = self.X_at(p_work)
            r = self.landmark_residuals(cam, X)
            Jc = cam.jacobian_params(X).reshape(-1, nc)
            Jx = cam.jacobian_points(X)
            Jp = np.einsum("nij,njk->nik", Jx, B_U).reshape(-1, len(U))
            J = np.hstack([Jc, Jp])
            if self.sq_lambda:
                rp, Jpp = self.setup.prior.residuals_and_jacobian(p_work, U)
                r = np.concatenate([r, self.sq_lambda * rp])
                J = np.vstack([J, np.hstack([np.zeros((rp.size, nc)), self.sq_lambda * Jpp])])
            return r, J

        return fun

    def camera_fun(self, camera, X):
        def fun(x):
            cam = camera.with_params(x)
            return self.landmark_residuals(cam, X), cam.jacobian_params(X).reshape(-1, camera.n_params)

        return fun


# ------------------------------------------------------------------------------------------
# Camera steps
# ------------------------------------------------------------------------------------------

def _initial_camera(kind: str, X, f, options: FitOptions, image_size):
    if kind == "projective":
        return cams.ProjectiveCamera(cams.estimate_projective_dlt(X, f))
    if kind == "weak":
        return cams.estimate_weak_perspective(X, f)
    if kind == "pinhole":
        pp = options.principal_point
        if pp is None and image_size is not None:
            pp = ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)
        if pp is None:
            raise InputError("the pinhole camera needs the image size (--image or --image-size) "
                             "or a principal point")
        return cams.estimate_pinhole(X, f, focal_length=options.focal_length, principal_point=pp)
    raise ValueError(kind)


def _camera_step(kind: str, camera, problem: _Problem, X, f, options: FitOptions):
    """Re-estimate the camera for the current model points: DLT (then a few geometric
    Gauss–Newton steps) for the projective camera, LM from the current one for the others."""
    if kind == "projective":
        try:
            new = cams.ProjectiveCamera(cams.estimate_projective_dlt(X, f))
        except InputError:
            new = camera
        x, _ = _lm(problem.camera_fun(new, X), new.params, max_iter=3)
        new = new.with_params(x / np.linalg.norm(x[8:11]))
    else:
        x, _ = _lm(problem.camera_fun(camera, X), camera.params, max_iter=5)
        new = camera.with_params(x)
    r_old = problem.landmark_residuals(camera, X)
    r_new = problem.landmark_residuals(new, X)
    return new if r_new @ r_new <= r_old @ r_old else camera


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------

def _check_landmarks(landmarks, scheme: LandmarkScheme) -> np.ndarray:
    f_all = np.asarray(landmarks, dtype=float)
    if f_all.ndim != 2 or f_all.shape[1] != 2:
        raise InputError(f"landmarks must be an (M, 2) array, got shape {f_all.shape}")
    if f_all.shape[0] != scheme.n_points:
        raise InputError(f"{f_all.shape[0]} landmarks given, but the scheme {scheme.name!r} has "
                         f"{scheme.n_points} points")
    return f_all


def landmark_cost(result: FitResult) -> float:
    """``Σ‖v′_I − f‖²`` of a result (the data term of Eq. 10), pixels²."""
    d = result.projected_landmarks - result.landmarks
    return float(np.sum(d * d))


def fit_landmarks(landmarks, scheme: str | LandmarkScheme = "ibug68", model: CandideModel | None = None,
                  options: FitOptions | None = None, image_size: tuple[int, int] | None = None,
                  **kwargs) -> FitResult:
    """Fit CANDIDE-3 to 2D feature points, minimising Eq. 10 with the chosen method.

    Parameters
    ----------
    landmarks : array_like (M, 2)
        Feature points in pixels, in the order of the scheme (M = ``scheme.n_points``).
    scheme : str or LandmarkScheme
        ``ibug68``, ``ibug49``, ``all``, a CSV path, or a scheme object.
    model : CandideModel, optional
        Default: :func:`candidefit.model.load_model`.
    options : FitOptions, optional
        Method and parameters; keyword arguments override its fields
        (e.g. ``method="A6-WP"``, ``lambda_t=1``).
    image_size : (width, height), optional
        Needed for the pinhole camera's default principal point; validated if given.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        NaN/inf coordinates, a landmark count that does not match the scheme, too few points
        for the camera (DLT needs 6), degenerate point sets, a zero image size, bad options.
    """
    t_start = time.perf_counter()
    model = model if model is not None else load_model()
    if not isinstance(scheme, LandmarkScheme):
        scheme = get_scheme(scheme, model)
    options = replace(options or FitOptions(), **kwargs).validated()
    if image_size is not None:
        w, h = image_size
        if not (w > 0 and h > 0):
            raise InputError(f"image size must be positive, got {w} x {h}")
    f_all = _check_landmarks(landmarks, scheme)
    setup = prepare(model, scheme, options)
    method = setup.method
    kind = options.camera or method.camera
    if method.camera == "linear" and options.camera not in (None, "weak"):
        raise InputError(f"method {method.name} has its own (linear orthographic) camera; "
                         "--camera does not apply")
    f = f_all[setup.point_indices]
    if not np.all(np.isfinite(f)):
        bad = setup.point_indices[~np.all(np.isfinite(f), axis=1)]
        raise InputError(f"landmark coordinates must be finite; point(s) {bad.tolist()} are NaN or inf")
    n_needed = 6 if kind == "projective" else 4
    if f.shape[0] < n_needed:
        raise InputError(f"{f.shape[0]} feature points with model vertices; the {kind} camera needs "
                         f"at least {n_needed}")
    spread = np.ptp(f, axis=0)
    if np.any(spread <= 1e-9 * max(1.0, float(np.abs(f).max()))):
        raise InputError("all feature points lie on one line; no camera can be estimated")

    warns: list[str] = []
    if method.camera == "linear":
        res = _fit_linear(setup, f, options)
    else:
        res = _fit_camera(setup, f, options, kind, image_size, warns)
    camera, p, history, iterations, converged, corr = res
    K = p.size
    ks = setup.n_shape
    v_hat = model.vertices + (setup.basis @ p)
    if method.camera == "linear":
        proj = corr  # the linear model's own 2D prediction
        corr_t = None
    else:
        X = _Corr.points_and_basis(corr, setup, p)[0]
        proj = camera.project(X)
        corr_t = corr
    d = proj - f
    mse = float(np.mean(np.sum(d * d, axis=1)))
    pose_cam = None
    if isinstance(camera, cams.ProjectiveCamera):
        try:
            pose_cam = cams.projective_to_pinhole(camera.P)
        except Exception:  # noqa: BLE001 - a degenerate matrix has no pose, the fit stands
            warns.append("the projective camera has no valid pinhole decomposition")
    if not converged:
        warns.append(f"stopped after {iterations} iterations without meeting the tolerance")
    del corr_t
    return FitResult(
        method=method.name if options.camera in (None, method.camera) else f"{method.name}[{kind}]",
        camera=camera,
        pose_camera=pose_cam,
        shape=p[:ks].copy(),
        animation=p[ks:].copy(),
        shape_names=model.shape_unit_names,
        animation_names=model.animation_unit_names,
        estimated_shape=tuple(int(i) for i in setup.free if i < ks),
        estimated_animation=tuple(int(i) - ks for i in setup.free if i >= ks),
        non_estimable_shape=setup.shape_split.non_estimable,
        non_estimable_animation=tuple(i for i in range(model.n_animation_units)
                                      if i not in set(setup.animation_split.estimable)),
        shape_subsets=setup.shape_split.subsets,
        animation_subsets=setup.animation_split.subsets,
        landmarks=f,
        projected_landmarks=proj,
        landmark_indices=setup.point_indices.copy(),
        e_flip=e_flip(v_hat, model.vertices, model.triangles),
        e_flipw=e_flipw(v_hat, model.vertices, model.triangles),
        mse_px2=mse,
        reprojection_rmse_px=math.sqrt(mse),
        prior=setup.prior.value(p),
        cost_history=tuple(history),
        iterations=iterations,
        converged=converged,
        time_s=time.perf_counter() - t_start,
        lambda_t=options.lambda_t if method.prior else 0.0,
        lambda_c=options.lambda_c,
        v_hat=v_hat,
        triangles=model.triangles,
        contour=options.contour,
        warnings=tuple(warns),
    )


def _fit_camera(setup: FitSetup, f, options: FitOptions, kind: str, image_size, warns):
    """Alternating (camera ↔ subsets) or joint (Ahlberg) fit with a real camera."""
    method = setup.method
    K = setup.basis.shape[2]
    p = np.zeros(K)
    n = setup.point_indices.size
    corr = _Corr(setup.vertex_indices.copy(), setup.vertex_indices.copy(), np.zeros(n))
    problem = _Problem(setup, f, options.lambda_t, corr)
    X = problem.X_at(p)
    camera = _initial_camera(kind, X, f, options, image_size)
    dynamic = setup.contour_mode == "dynamic" and setup.contour.any()
    if dynamic:
        _update_contour(corr, setup, camera, setup.model.vertices, f)
        problem.refresh(p)
    history = [problem.cost(camera, p)]
    converged = False
    it = 0
    if method.joint:
        # Ahlberg: everything jointly, then again with the shape parameters fixed
        ks = setup.n_shape
        stages = [setup.free, setup.free[setup.free >= ks]]
        for U in stages:
            x0 = np.concatenate([camera.params, p[U]])
            x, _ = _lm(problem.joint_fun(camera, p, U), x0, max_iter=options.max_iterations, tol=options.tol)
            camera = camera.with_params(x[:camera.n_params])
            p[U] = x[camera.n_params:]
            history.append(problem.cost(camera, p))
            it += 1
        converged = True
        return camera, p, history, it, converged, corr
    for it in range(1, options.max_iterations + 1):
        camera = _camera_step(kind, camera, problem, problem.X_at(p), f, options)
        for U in setup.blocks:
            if options.camera_in_blocks:
                x0 = np.concatenate([camera.params, p[U]])
                x, _ = _lm(problem.joint_fun(camera, p, U), x0, max_iter=options.inner_iterations)
                camera = camera.with_params(x[:camera.n_params])
                p[U] = x[camera.n_params:]
            else:
                x, _ = _lm(problem.block_fun(camera, p, U), p[U], max_iter=options.inner_iterations)
                p[U] = x
        if dynamic:
            v_hat = setup.model.vertices + setup.basis @ p
            _update_contour(corr, setup, camera, v_hat, f)
            problem.refresh(p)
        cost = problem.cost(camera, p)
        prev = history[-1]
        history.append(cost)
        if prev - cost <= options.tol * max(prev, 1e-300):
            converged = True
            break
    return camera, p, history, it, converged, corr


def _fit_linear(setup: FitSetup, f, options: FitOptions):
    """Ahlberg's Eq. 5: ``ṽ = Q̃·v̄ + D·v̄ + S·s + A·a + u`` in normalised image coordinates,
    orthographic (z dropped); one linear least-squares solve of everything, then one with the
    shape fixed. Returns the 2D prediction in pixels in place of the correspondences."""
    model = setup.model
    vi = setup.vertex_indices
    K = setup.basis.shape[2]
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
    p = np.zeros(K)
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
    return cam, p, history, 2, True, pred_px
