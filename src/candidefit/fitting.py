"""Estimation of the CANDIDE-3 pose, shape and action parameters from 2D feature points.

The problem (Eq. 10 of Grasshof et al.)::

    min  Σ_i ‖v′_i − f′_i‖²  +  λ_t · g(T̂)          over the camera, s and a

with ``v̂ = v̄ + S·s + A·a`` (Eq. 1), ``v′`` the camera projection of the feature-point model
points and ``g`` the topology-preserving prior (Eq. 9, :mod:`candidefit.prior`; another prior
term can be chosen with ``FitOptions.prior``, and ``FitOptions.lambda_floor`` relaxes ``λ_t``
while the fit stays fold-free).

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
import numbers
import time
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from . import cameras as cams
from . import checks
from .errors import InputError
from .landmarks import LandmarkScheme, check_scheme_vertices, get_scheme
from .model import CandideModel, load_model
from .prior import PRIORS, PriorTerm, TopologyPrior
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
    "projected_outline",
    "silhouette_points",
]

#: The six action unit vectors of the usual practice (Ahlberg & Forchheimer 2003).
A6_UNITS = ("AUV0", "AUV11", "AUV2", "AUV3", "AUV14", "AUV5")
#: Treatments of the sliding jaw-line (contour) landmarks.
CONTOUR_MODES = ("fixed", "exclude", "dynamic")
CAMERAS = ("projective", "pinhole", "weak", "linear")
LAMBDA_T_DEFAULT = 10.0
#: Largest prior weight accepted: beyond, the prior term swamps the landmark term by more than
#: float64 can resolve (the paper used 0.1 to 100).
LAMBDA_T_MAX = 1e6
#: Caps of ``max_iterations`` and ``sweeps`` (the defaults are 100 and 1).
MAX_ITERATIONS_MAX = 100_000
SWEEPS_MAX = 100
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
#: Initial Levenberg–Marquardt damping (relative to the diagonal of JᵀJ); divided by 10 after
#: every accepted step, multiplied by 10 after every rejected one.
_MU0 = 1e-2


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
    if not isinstance(name, str):
        raise InputError(f"method must be a method name, got {name!r}", param="method")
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
        Weight of the prior (the paper found 10 best of 0.1, 1, 10, 100), in [0, 1e6]. Only
        used by methods with a prior.
    lambda_c : float
        Correlation threshold of the subsets, in (0, 1].
    correlation : {'restricted', 'full'}
        Correlate the rows of the feature-point vertices only (default), or the full columns.
    contour : {'fixed', 'exclude', 'dynamic'}
        How the jaw-line landmarks correspond: fixed vertices (the paper), left out, or matched
        to the nearest point of the projected model outline at every iteration.
    focal_length : float, optional
        Pinhole focal length in pixels; estimated when None, and then kept within
        :data:`candidefit.checks.FOCAL_RANGE` × max(width, height) (a bound reached is a
        ``camera_degenerate`` warning).
    principal_point : (float, float), optional
        Pinhole principal point; default the image centre.
    max_iterations : int
        Cap on the outer (camera ↔ subsets) iterations (1 to 100 000).
    tol : float
        Stop when the cost decreases by less than ``tol`` times its value in one outer
        iteration (and, with the prior on, no triangle is folded).
    sweeps : int
        Passes over the subsets per linearisation (default 1; more passes move towards the
        joint solution and were measured to raise the 3D error).
    prior : str
        Which topology prior ``g`` the methods with a prior add (a key of
        :data:`candidefit.prior.PRIORS`): ``normals`` is the paper's Eq. 9,
        ``area-normals`` Eq. 9 weighted by the neutral triangle areas, ``turn-hinge`` a
        penalty only on normals turned past ``prior_angle``, ``normals-hinge`` Eq. 9 plus that
        penalty weighted by ``prior_hinge_weight`` (see docs/estimator.md).
    prior_angle : float, optional
        The free turn ``θ₀`` (degrees, in (0, 90]) of the hinge priors (None: the prior's
        default).
    prior_hinge_weight : float, optional
        ``β`` of ``normals-hinge`` (None: its default).
    lambda_floor : float, optional
        λ_t continuation: once the fit has converged with no folded triangle, divide the prior
        weight by ``LAMBDA_RELAX_FACTOR`` and go on, down to ``lambda_floor`` (same units as
        ``lambda_t``); the last converged fold-free state is returned, and
        ``FitResult.lambda_t_effective`` is the weight it was fitted with. None: the fixed
        weight ``lambda_t`` (the paper).
    scale_invariant : bool
        Make the fit independent of the image resolution: ``λ_t`` is the weight for a face
        whose feature points have an RMS radius of ``REFERENCE_RADIUS_PX`` (50 px, about the
        paper's MUCT faces); for a face of radius ρ the weight used is ``λ_t·(ρ/50)²``
        (:func:`effective_lambda`). With False, ``λ_t`` weighs pixels² directly, as in Eq. 10.
    camera_in_blocks : bool
        Refine the camera together with every subset (default). With False the camera is only
        re-estimated in its own step (the DLT for the projective camera), as in the paper; the
        joint refinement converges in far fewer outer iterations (see docs/estimator.md).
    """

    method: str = "DLT-S-lambda"
    camera: str | None = None
    lambda_t: float = LAMBDA_T_DEFAULT
    lambda_c: float = LAMBDA_C_DEFAULT
    correlation: str = "restricted"
    contour: str = "dynamic"
    focal_length: float | None = None
    principal_point: tuple[float, float] | None = None
    max_iterations: int = 100
    tol: float = 3e-2
    camera_in_blocks: bool = True
    sweeps: int = 1
    scale_invariant: bool = True
    prior: str = "normals"
    prior_angle: float | None = None
    prior_hinge_weight: float | None = None
    lambda_floor: float | None = None

    def validated(self) -> "FitOptions":
        """The options with the method's canonical name; :class:`InputError` naming the first
        bad option (``param`` = its name)."""
        m = get_method(self.method)
        if self.camera is not None and self.camera not in ("projective", "pinhole", "weak"):
            raise InputError(f"camera must be projective, pinhole or weak, got {self.camera!r}", param="camera")
        lam = _real_option(self.lambda_t, "lambda_t")
        if not (0.0 <= lam <= LAMBDA_T_MAX):
            raise InputError(f"lambda_t must be a number in [0, {LAMBDA_T_MAX:g}], got {self.lambda_t!r}",
                             param="lambda_t")
        lc = _real_option(self.lambda_c, "lambda_c")
        if not (0.0 < lc <= 1.0):
            raise InputError(f"lambda_c must be in (0, 1], got {self.lambda_c!r}", param="lambda_c")
        if self.correlation not in ("restricted", "full"):
            raise InputError(f"correlation must be 'restricted' or 'full', got {self.correlation!r}",
                             param="correlation")
        if self.contour not in CONTOUR_MODES:
            raise InputError(f"contour must be one of {', '.join(CONTOUR_MODES)}, got {self.contour!r}",
                             param="contour")
        focal = self.focal_length
        if focal is not None:
            focal = _real_option(focal, "focal_length")
            if not focal > 0:
                raise InputError(f"focal_length must be a positive number of pixels, got {self.focal_length!r}",
                                 param="focal_length")
        pp = self.principal_point
        if pp is not None:
            try:
                pp = tuple(_real_option(v, "principal_point") for v in pp)
            except TypeError:
                pp = ()
            if len(pp) != 2:
                raise InputError(f"principal_point must be two numbers (x, y) in pixels, got {self.principal_point!r}",
                                 param="principal_point")
        for name, hi in (("max_iterations", MAX_ITERATIONS_MAX), ("sweeps", SWEEPS_MAX)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not (1 <= v <= hi):
                raise InputError(f"{name} must be a whole number in [1, {hi}], got {v!r}", param=name)
        tol = _real_option(self.tol, "tol")
        if not (0.0 <= tol < 1.0):
            raise InputError(f"tol must be a number in [0, 1), got {self.tol!r}", param="tol")
        if self.prior not in PRIORS:
            raise InputError(f"prior must be one of {', '.join(PRIORS)}, got {self.prior!r}", param="prior")
        angle = self.prior_angle
        if angle is not None:
            angle = _real_option(angle, "prior_angle")
            if not (0.0 < angle <= 90.0):
                raise InputError(f"prior_angle must be in (0, 90] degrees, got {self.prior_angle!r}",
                                 param="prior_angle")
        hinge, floor = self.prior_hinge_weight, self.lambda_floor
        if hinge is not None:
            hinge = _real_option(hinge, "prior_hinge_weight")
            if not hinge >= 0:
                raise InputError(f"prior_hinge_weight must be a finite number >= 0, got {self.prior_hinge_weight!r}",
                                 param="prior_hinge_weight")
        if floor is not None:
            floor = _real_option(floor, "lambda_floor")
            if not (0.0 <= floor <= LAMBDA_T_MAX):
                raise InputError(f"lambda_floor must be a number in [0, {LAMBDA_T_MAX:g}], got {self.lambda_floor!r}",
                                 param="lambda_floor")
        for name in ("camera_in_blocks", "scale_invariant"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name} must be True or False, got {getattr(self, name)!r}", param=name)
        return replace(self, method=m.name, lambda_t=lam, lambda_c=lc, focal_length=focal, principal_point=pp,
                       max_iterations=int(self.max_iterations), sweeps=int(self.sweeps), tol=tol,
                       camera_in_blocks=bool(self.camera_in_blocks), scale_invariant=bool(self.scale_invariant),
                       prior_angle=angle, prior_hinge_weight=hinge, lambda_floor=floor)


def _real_option(value, name: str) -> float:
    """``value`` as a finite float (a real number, not a bool or string), else InputError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a real number, got {value!r}", param=name)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be a finite number, got {value!r}", param=name)
    return v


def _options(options: FitOptions | None, kwargs: dict) -> FitOptions:
    """``options`` (default :class:`FitOptions`) with the keyword overrides, validated; an
    unknown keyword is an InputError naming it."""
    if options is not None and not isinstance(options, FitOptions):
        raise InputError(f"options must be a FitOptions, got {type(options).__name__}", param="options")
    known = {f.name for f in fields(FitOptions)}
    for k in kwargs:
        if k not in known:
            raise InputError(f"unknown option {k!r}; the options are {', '.join(sorted(known))}", param=k)
    if "method" in kwargs and not isinstance(kwargs["method"], (str, Method)):
        raise InputError(f"method must be a method name, got {kwargs['method']!r}", param="method")
    return replace(options or FitOptions(), **kwargs).validated()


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
    block_local: tuple[np.ndarray, ...] = ()
    free_triangles: np.ndarray | None = None
    contour_candidates: tuple | None = None
    free_basis: np.ndarray | None = None
    spans_3d: bool = True
    free_de12_t: np.ndarray | None = None

    @property
    def n_shape(self) -> int:
        return self.model.n_shape_units

    @property
    def non_estimable_animation(self) -> tuple[int, ...]:
        """Animation units not estimated (not estimable, or not among the method's units)."""
        est = set(self.animation_split.estimable)
        return tuple(i for i in range(self.model.n_animation_units) if i not in est)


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


def prepare(model: CandideModel, scheme: LandmarkScheme, options: FitOptions,
            fix_shape: bool = False) -> FitSetup:
    """Precompute the :class:`FitSetup` (cached per model, scheme and subset options).

    With ``fix_shape`` the shape parameters are not estimated (held at given values). A scheme
    pairing a feature point with a vertex the model lacks (or no triangle uses) is refused here,
    where scheme and model meet (:func:`candidefit.landmarks.check_scheme_vertices`).

    Raises
    ------
    InputError
        Naming the model file (the scheme needs a vertex the model does not have).
    """
    method = get_method(options.method)
    key = (id(model), scheme.name, tuple(np.asarray(scheme.point_indices).tolist()),
           tuple(np.asarray(scheme.vertex_indices).tolist()), tuple(np.asarray(scheme.contour).tolist()),
           method.name, options.lambda_c, options.correlation, options.contour, fix_shape)
    hit = _SETUP_CACHE.get(key)
    if hit is not None and hit.model is model:
        return hit
    check_scheme_vertices(scheme, model)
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
    est_s = np.array(sh.estimable, dtype=np.int64)
    est_a = np.array(an.estimable, dtype=np.int64) + ks
    if fix_shape:
        est_s = est_s[:0]
    if method.joint:
        # Ahlberg: everything jointly, then the action parameters with the shape fixed
        blocks = [np.concatenate([est_s, est_a]), est_a]
        sh = replace(sh, subsets=(sh.estimable,) if sh.estimable else ())
        an = replace(an, subsets=(an.estimable,) if an.estimable else ())
    elif method.subsets:
        blocks = ([] if fix_shape else [np.array(U) for U in sh.subsets]) + [np.array(U) + ks for U in an.subsets]
    else:
        blocks = [np.concatenate([est_s, est_a])]
        sh = replace(sh, subsets=(sh.estimable,) if sh.estimable else ())
        an = replace(an, subsets=(an.estimable,) if an.estimable else ())
    blocks = tuple(b.astype(np.int64) for b in blocks if b.size)
    free = np.unique(np.concatenate(blocks)) if blocks else np.zeros(0, dtype=np.int64)
    basis_mat = np.hstack([model.S, model.A])
    basis = basis_mat.reshape(model.n_vertices, 3, -1)
    prior = TopologyPrior.from_basis(model.vertices, model.triangles, basis_mat)
    moved = np.any(prior.de1[free] != 0, axis=(0, 2)) | np.any(prior.de2[free] != 0, axis=(0, 2))
    tri_free = np.flatnonzero(moved)
    outline = _outline_edges(model)
    setup = FitSetup(model, scheme, method, basis, prior, sh, an, blocks, free, pi, vi,
                     contour, options.contour, outline,
                     block_local=tuple(np.searchsorted(free, U) for U in blocks),
                     contour_candidates=_contour_candidates(model, basis, outline, vi, contour),
                     free_basis=np.ascontiguousarray(basis[:, :, free]),
                     spans_3d=_spans_3d(model.vertices[vi]),
                     free_triangles=tri_free,
                     free_de12_t=np.ascontiguousarray(np.concatenate(
                         [prior.de1[free][:, tri_free], prior.de2[free][:, tri_free]], axis=2).transpose(1, 2, 0)))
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

    def copy(self) -> "_Corr":
        return _Corr(self.i0.copy(), self.i1.copy(), self.t.copy())

    def points_and_basis(self, setup: FitSetup, p: np.ndarray):
        """Model points X (n, 3) at parameters p and their basis B_I (n, 3, K): X = X̄ + B_I·p."""
        w0 = (1.0 - self.t)[:, None, None]
        w1 = self.t[:, None, None]
        B = w0 * setup.basis[self.i0] + w1 * setup.basis[self.i1]
        Xbar = w0[:, :, 0] * setup.model.vertices[self.i0] + w1[:, :, 0] * setup.model.vertices[self.i1]
        return Xbar + B @ p, B


def _point_to_segments(q: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Nearest point of each segment (a_j, b_j) to each query q_i: distances² (Q, E) and t (Q, E)."""
    ab = b - a  # (E, 2)
    denom = np.maximum(ab[:, 0] ** 2 + ab[:, 1] ** 2, 1e-12)
    dx = q[:, 0:1] - a[None, :, 0]  # (Q, E)
    dy = q[:, 1:2] - a[None, :, 1]
    t = np.clip((dx * ab[:, 0] + dy * ab[:, 1]) / denom, 0.0, 1.0)
    ex = dx - t * ab[:, 0]
    ey = dy - t * ab[:, 1]
    return ex * ex + ey * ey, t


def _contour_candidates(model: CandideModel, basis: np.ndarray, outline_edges: np.ndarray, vertex_indices: np.ndarray,
                        contour: np.ndarray):
    """Static part of the dynamic contour: the outline vertices, the edges in their numbering,
    and which edges each contour point may slide on (those on its side of the face; the chin
    point, near x = 0, may use all)."""
    ov, local = np.unique(outline_edges, return_inverse=True)
    idx = np.flatnonzero(contour)
    side_v = model.vertices[vertex_indices[idx], 0]
    edge_x = model.vertices[outline_edges].mean(axis=1)[:, 0]
    allowed = (np.sign(side_v)[:, None] * edge_x[None, :] >= -0.05) | (np.abs(side_v)[:, None] < 0.05)
    return idx, ov, local.reshape(-1, 2), allowed, model.vertices[ov], np.ascontiguousarray(basis[ov])


def projected_outline(setup: FitSetup, camera, p: np.ndarray):
    """The model outline (the jaw-line candidate edges of :func:`_outline_edges`) projected
    by ``camera`` at parameters ``p``.

    Returns
    -------
    idx : ndarray
        Positions (in the setup's pairs) of the contour points.
    ov : ndarray
        The outline's vertices; ``E`` numbers them.
    E : ndarray (E, 2)
        The outline edges, as indices into ``ov``.
    allowed : ndarray of bool (len(idx), E)
        Which edges each contour point may lie on (its side of the face).
    x2 : ndarray (len(ov), 2)
        The projected outline vertices, pixels.
    """
    idx, ov, E, allowed, v_bar_o, basis_o = setup.contour_candidates
    return idx, ov, E, allowed, camera.project(v_bar_o + basis_o @ p)


def _update_contour(corr: _Corr, setup: FitSetup, camera, p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Dynamic contour: match each jaw-line point to the nearest point of the projected outline
    (point-to-segment over the outline edges on its side of the face), as eos does.

    Returns the indices of the correspondences that were updated."""
    if setup.contour_candidates[0].size == 0:
        return setup.contour_candidates[0]
    idx, ov, E, allowed, x2 = projected_outline(setup, camera, p)
    d2, t = _point_to_segments(f[idx], x2[E[:, 0]], x2[E[:, 1]])
    d2 = np.where(allowed, d2, np.inf)
    best = np.argmin(d2, axis=1)
    i0, i1, tb = ov[E[best, 0]], ov[E[best, 1]], t[np.arange(idx.size), best]
    moved = (i0 != corr.i0[idx]) | (i1 != corr.i1[idx]) | (np.abs(tb - corr.t[idx]) > 1e-9)
    idx = idx[moved]
    corr.i0[idx], corr.i1[idx], corr.t[idx] = i0[moved], i1[moved], tb[moved]
    return idx


def silhouette_points(setup: FitSetup, camera, p: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Where the jaw-line points lie on the projected outline of the face (its silhouette).

    For each contour point, the ray from the projected face ``centre`` through the projection
    of the point's own vertex is followed outwards; the point is the farthest crossing of that
    ray with the projected outline (:func:`projected_outline`, the edges the point may lie on),
    i.e. where the ray leaves the face. Without a crossing it stays at its vertex.

    Parameters
    ----------
    setup : FitSetup
    camera
        Projects model points (N, 3) to pixels.
    p : ndarray (K,)
        The parameters ``[s; a]`` of the face.
    centre : ndarray (2,)
        The face centre in the image, pixels.

    Returns
    -------
    ndarray (len(idx), 2)
        The silhouette points of the setup's contour points (in the order of
        ``projected_outline(...)[0]``), pixels.
    """
    idx, ov, E, allowed, x2 = projected_outline(setup, camera, p)
    if idx.size == 0:
        return np.zeros((0, 2))
    v = setup.model.vertices[setup.vertex_indices[idx]] + setup.basis[setup.vertex_indices[idx]] @ p
    q = camera.project(v)  # the contour vertices themselves
    d = q - centre  # ray directions (L, 2)
    a, b = x2[E[:, 0]], x2[E[:, 1]]
    ab = b - a  # (E, 2)
    # centre + s·d = a + u·ab: solve for (s, u) per ray and edge (Cramer's rule)
    det = d[:, None, 0] * (-ab[None, :, 1]) - d[:, None, 1] * (-ab[None, :, 0])  # (L, E)
    rx, ry = a[None, :, 0] - centre[0], a[None, :, 1] - centre[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (rx * (-ab[None, :, 1]) - ry * (-ab[None, :, 0])) / det
        u = (d[:, None, 0] * ry - d[:, None, 1] * rx) / det
    hit = allowed & np.isfinite(s) & (np.abs(det) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (s > 0.0)
    s = np.where(hit, s, -np.inf)
    best = np.argmax(s, axis=1)
    s_best = s[np.arange(idx.size), best]
    far = np.isfinite(s_best) & (s_best > 1.0)
    out = q.copy()
    out[far] = centre + s_best[far, None] * d[far]
    return out


# ------------------------------------------------------------------------------------------
# Least squares (Eq. 10), block by block
# ------------------------------------------------------------------------------------------

class _Solver:
    """Minimises Eq. 10: Gauss–Newton outer iterations, each sweeping the blocks in turn.

    At every outer iteration the landmark residuals and the prior (Eq. 9) are linearised once
    in all free parameters (analytic Jacobians: ``∂x/∂X · B`` for the landmarks, the
    closed-form normal derivatives for the prior), and the normal equations ``H = JᵀJ``,
    ``g = Jᵀr`` are formed. The blocks (the subsets ``U_k``, each together with the camera
    parameters when ``with_camera``) are then solved one after another, each with the others
    held at their latest values (block Gauss–Seidel: ``g`` is updated after every block).
    The resulting step is accepted only if the true, non-linear cost decreases; otherwise the
    damping ``μ`` grows tenfold and the sweep is repeated (Levenberg–Marquardt).
    """

    def __init__(self, setup: FitSetup, f: np.ndarray, lambda_t: float, corr: _Corr, camera, p,
                 prior: PriorTerm | None = None):
        self.setup = setup
        self.term = prior if prior is not None else setup.prior.term("normals")
        self.f = f
        self.lam = float(lambda_t) if setup.method.prior else 0.0
        self.corr = corr
        self.camera = camera
        self.p = np.array(p, dtype=float)
        self.mu = _MU0
        self.sweeps = 1
        self.last_cost = float("nan")
        self.focal_range = None
        self._cols: dict = {}
        self.refresh()

    # state -----------------------------------------------------------------------------------
    def refresh(self) -> None:
        """Recompute the model points, their basis and the edges from ``p`` and the correspondences."""
        self.X, B = self.corr.points_and_basis(self.setup, self.p)
        self.B_free = np.ascontiguousarray(B[:, :, self.setup.free])
        self.p_fixed = self.p.copy()
        self.p_fixed[self.setup.free] = 0.0
        self.has_fixed = bool(np.any(self.p_fixed))
        self.e1, self.e2 = self.setup.prior.edges(self.p)

    def refresh_rows(self, rows: np.ndarray) -> None:
        """Recompute the model points and basis of the correspondences ``rows`` (after the
        dynamic contour moved them); the parameters and edges are unchanged."""
        i0, i1, t = self.corr.i0[rows], self.corr.i1[rows], self.corr.t[rows, None]
        fb = self.setup.free_basis  # (N, 3, F)
        self.B_free[rows] = (1.0 - t[:, :, None]) * fb[i0] + t[:, :, None] * fb[i1]
        v = self.setup.model.vertices
        vh = v[i0] * (1.0 - t) + v[i1] * t
        p_free = self.p[self.setup.free]
        self.X[rows] = vh + self.B_free[rows] @ p_free + self.fixed_offset(i0, i1, t)

    def fixed_offset(self, i0, i1, t) -> np.ndarray:
        """Displacement of correspondence points by the parameters that are not estimated
        (held at their start values, e.g. a fixed shape)."""
        if not self.has_fixed:
            return 0.0
        pf = self.p_fixed
        b = self.setup.basis
        return ((1.0 - t)[:, :, None] * b[i0] + t[:, :, None] * b[i1]) @ pf

    def _bounded(self, params: np.ndarray) -> np.ndarray:
        """Camera parameters with an estimated pinhole focal length kept in ``focal_range``
        (:func:`candidefit.checks.focal_bounds`): a face that looks orthographic would let it
        run away towards infinity."""
        if self.focal_range is not None and params.size == 7:
            params[6] = min(max(params[6], self.focal_range[0]), self.focal_range[1])
        return params

    def n_flipped(self) -> int:
        """``e_flip`` of the current state: triangles with ``(e1 × e2)·n̄ < 0``."""
        return self.term.n_flipped(self.e1, self.e2)

    def landmark_cost(self, camera=None, X=None) -> float:
        d = (camera or self.camera).project(self.X if X is None else X) - self.f
        return float(np.einsum("ij,ij->", d, d))

    def prior_value(self, e1=None, e2=None) -> float:
        """The prior ``g`` (the chosen :class:`~candidefit.prior.PriorTerm`) over all triangles."""
        return self.term.value(self.e1 if e1 is None else e1, self.e2 if e2 is None else e2)

    def cost(self) -> float:
        """Eq. 10 at the current state."""
        c = self.landmark_cost()
        return c + self.lam * self.prior_value() if self.lam else c

    # linearisation ---------------------------------------------------------------------------
    def _normal_equations(self, with_camera: bool, cost: float | None = None):
        setup = self.setup
        cam = self.camera
        x, Jx, Jc = cam.linearize(self.X)
        r = (x - self.f).ravel()
        Jp = (Jx @ self.B_free).reshape(r.size, -1)
        J = np.hstack([Jc.reshape(r.size, -1), Jp]) if with_camera else Jp
        H = J.T @ J
        g = J.T @ r
        known = cost
        cost = float(r @ r)
        if self.lam and setup.free_triangles.size:
            # the prior's residuals and analytic Jacobian over the triangles the free
            # parameters move (candidefit.prior.PriorTerm.linearise)
            rp, Jpr = self.term.linearise(self.e1, self.e2, setup.free_triangles, setup.free_de12_t)
            nc = J.shape[1] - Jp.shape[1]
            H[nc:, nc:] += self.lam * (Jpr.T @ Jpr)
            g[nc:] += self.lam * (rp @ Jpr)
        if known is not None:
            cost = known
        elif self.lam:
            cost += self.lam * self.prior_value()  # over all triangles, moved or not
        return H, g, cost

    # iterations ------------------------------------------------------------------------------
    def iterate(self, blocks: tuple[np.ndarray, ...], with_camera: bool, cost: float | None = None) -> bool:
        """One outer iteration: linearise, sweep the blocks (columns of the free vector),
        accept the step if it lowers Eq. 10. ``cost``: Eq. 10 at the current state, if the caller
        knows it. Returns False if no decrease could be found."""
        H, g, cost = self._normal_equations(with_camera, cost)
        cam = self.camera
        nc = cam.n_params if with_camera else 0
        key = (nc,) + tuple(id(b) for b in blocks)  # the block arrays live in the cached setup
        cols = self._cols.get(key)
        if cols is None:
            cols = self._cols[key] = [np.concatenate([np.arange(nc), nc + b]) if nc else b for b in blocks]
        diag = np.diag(H)
        floor = 1e-10 * max(float(diag.max(initial=0.0)), 1e-12)
        damps = [diag[c] for c in cols]
        free = self.setup.free
        for _try in range(8):
            delta = np.zeros(H.shape[0])
            gc = g.copy()
            for c, damp in [cd for _ in range(self.sweeps) for cd in zip(cols, damps)]:
                Hb = H[c[:, None], c]
                Hb.flat[::c.size + 1] += self.mu * damp + floor
                # the damped normal equations are symmetric positive definite: Cholesky (LAPACK
                # dposv directly: the NumPy wrapper's overhead dominates at this size)
                _, db, info = _dposv(Hb, gc[c])
                if info != 0:
                    db = np.linalg.lstsq(Hb, gc[c], rcond=None)[0]
                db = -db
                delta[c] += db
                gc += H[:, c] @ db
            dp = delta[nc:]
            if not nc:
                cam_new = cam
            elif isinstance(cam, cams.ProjectiveCamera):
                cam_new = cams.ProjectiveCamera._trusted(cam.P.ravel() + delta[:nc])
            else:
                try:
                    cam_new = cam.with_params(self._bounded(cam.params + delta[:nc]))
                except InputError:
                    self.mu *= 10.0
                    continue
            X_new = self.X + self.B_free @ dp
            c_new = self.landmark_cost(cam_new, X_new)
            if self.lam:
                tri = self.setup.free_triangles
                de = self.setup.free_de12_t @ dp  # (T_f, 6): changes of e1 and e2
                e1n, e2n = self.e1.copy(), self.e2.copy()
                e1n[tri] += de[:, :3]
                e2n[tri] += de[:, 3:]
                c_new += self.lam * self.prior_value(e1n, e2n)
            if np.isfinite(c_new) and c_new <= cost:
                self.last_cost = c_new
                self.camera, self.X = cam_new, X_new
                self.p[free] += dp
                if self.lam:
                    self.e1, self.e2 = e1n, e2n
                else:
                    self.e1, self.e2 = self.setup.prior.edges(self.p)
                self.mu = max(self.mu * 0.1, 1e-9)
                return True
            self.mu *= 10.0
        return False

    # the camera step -----------------------------------------------------------------------
    def camera_step(self, kind: str) -> None:
        """Re-estimate the camera from the current ``v̂_I``: the normalised DLT for the
        projective camera (kept only if it lowers the landmark error), LM steps otherwise."""
        if kind == "projective":
            try:
                new = cams.ProjectiveCamera._trusted(cams.estimate_projective_dlt(self.X, self.f, validate=False))
            except InputError:
                return
            if self.landmark_cost(new) <= self.landmark_cost():
                self.camera = new
            return
        cam = self.camera
        mu = 1e-3
        for _ in range(5):
            x, _Jx, Jc = cam.linearize(self.X)
            r = (x - self.f).ravel()
            J = Jc.reshape(r.size, -1)
            H, g = J.T @ J, J.T @ r
            step = -np.linalg.solve(H + np.diag(mu * np.diag(H) + 1e-12), g)
            try:
                new = cam.with_params(self._bounded(cam.params + step))
            except InputError:
                break
            if self.landmark_cost(new) < float(r @ r):
                cam, mu = new, mu * 0.1
            else:
                mu *= 10.0
        self.camera = cam


# ------------------------------------------------------------------------------------------
# Camera initialisation
# ------------------------------------------------------------------------------------------

def _spans_3d(points: np.ndarray) -> bool:
    """Whether points (n, 3) span 3D: smallest singular value of the centred set above 1e-6
    of the largest."""
    if len(points) < 4:
        return False
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(sv[2] > 1e-6 * sv[0])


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
    d = result.projected_landmarks - result.landmarks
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
        Default: :func:`candidefit.model.load_model`.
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
        :data:`candidefit.checks.WARNING_CODES` (points outside the image, a large reprojection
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
    return FitResult(
        method=method.name if options.camera in (None, method.camera) else f"{method.name}[{kind}]",
        camera=camera,
        shape=p[:ks].copy(),
        animation=p[ks:].copy(),
        shape_names=model.shape_unit_names,
        animation_names=model.animation_unit_names,
        estimated_shape=tuple(int(i) for i in setup.free if i < ks),
        estimated_animation=tuple(int(i) - ks for i in setup.free if i >= ks),
        non_estimable_shape=setup.shape_split.non_estimable,
        non_estimable_animation=setup.non_estimable_animation,
        shape_subsets=setup.shape_split.subsets,
        animation_subsets=setup.animation_split.subsets,
        landmarks=f,
        projected_landmarks=proj,
        landmark_indices=setup.point_indices.copy(),
        e_flip=flips,
        e_flipw=flips_w,
        mse_px2=mse,
        reprojection_rmse_px=math.sqrt(mse) if mse >= 0 else math.nan,
        prior=g_value,
        cost_history=tuple(history),
        iterations=iterations,
        converged=converged,
        time_s=time.perf_counter() - t_start,
        lambda_t=options.lambda_t if method.prior else 0.0,
        lambda_t_effective=lambda_used,
        lambda_c=options.lambda_c,
        v_hat=model.vertices + (setup.basis @ p),
        triangles=model.triangles,
        contour=options.contour,
        fit_warnings=tuple(warns),
        model_points=X,
        image_size=image_size,
        focal_length=options.focal_length,
    )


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


def _restore(solver: "_Solver", corr: _Corr, state) -> None:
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
