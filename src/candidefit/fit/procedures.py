"""The procedures of the methods (``Method.procedure``): each takes the prepared problem and
returns one :class:`FitState`.

- ``alternating`` (Grasshof et al., DLT-S-λ and its relatives, WP-S): the camera and the
  correlation subsets ``U_k`` (:mod:`candidefit.fit.subsets`) are estimated in turn, each
  subset with the others held fixed, minimising Eq. 10 until the cost decreases by less than
  ``tol`` (relative), with patience while the prior unfolds triangles and the optional λ_t
  continuation (``FitOptions.lambda_floor``).
- ``joint`` (Ahlberg & Forchheimer 2003, A-WP/A6-WP, Eq. 8): camera and parameters in one
  damped Gauss–Newton problem, then again with the shape fixed.
- ``linear`` (Ahlberg 2001, A/A6, Eq. 5): linearised small rotation, orthographic, one linear
  least-squares solve of everything, then one with the shape fixed; the reported camera is the
  best weak-perspective camera of the fitted model points.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from candidefit import geometry as cams
from candidefit.fit import camera_step
from candidefit.fit.contour import _Corr, _update_contour
from candidefit.fit.kernels import block_gauss_seidel
from candidefit.fit.options import LAMBDA_RELAX_DEFAULT, CameraKind, FitOptions, Procedure
from candidefit.fit.prior import PriorTerm
from candidefit.fit.setup import FitSetup, block_columns
from candidefit.fit.solver import _Solver
from candidefit.geometry.gauss_newton import StoppingRule, refine_camera

__all__ = [
    "FitState",
    "Problem",
    "PROCEDURES",
    "UNFOLD_PATIENCE",
    "LAMBDA_RELAX_FACTOR",
    "initial_camera",
]

#: Outer iterations a fit with the prior may go on past the tolerance while triangles are
#: folded (and the cost still falls); measured: 10-24 iterations unfold the last folds.
UNFOLD_PATIENCE = 20
#: λ_t continuation: the default factor the prior weight is divided by each time a fit has
#: converged fold-free (until FitOptions.lambda_floor); a fit uses FitOptions.lambda_relax.
LAMBDA_RELAX_FACTOR = LAMBDA_RELAX_DEFAULT
#: Relative tolerance of the joint procedure's stages (at most ``FitOptions.tol``).
JOINT_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Problem:
    """One fit, validated and prepared: what a procedure needs.

    Attributes
    ----------
    setup : FitSetup
    f : ndarray (n, 2)
        The feature points with model vertices, pixels.
    options : FitOptions
    kind : {'projective', 'pinhole', 'weak'}
        The camera of the fit.
    image_size : (int, int) or None
    p0 : ndarray (K,)
        The start parameters ``[s; a]`` (zeros, a fixed shape, or a warm start's).
    camera0 : camera or None
        A warm start's camera of the same kind (else estimated from ``v̂_I(p0)``).
    lambda_t : float
        The prior weight used (:func:`candidefit.fit.fitting.effective_lambda`), 0 without prior.
    term : PriorTerm
        The prior ``g`` (``FitOptions.prior``).
    lambda_s : float
        The shape ridge's weight used (``FitOptions.lambda_s`` scaled like ``lambda_t``), 0
        without prior or ridge.
    """

    setup: FitSetup
    f: np.ndarray
    options: FitOptions
    kind: CameraKind
    image_size: tuple[int, int] | None
    p0: np.ndarray
    camera0: Any
    lambda_t: float
    term: PriorTerm
    lambda_s: float = 0.0


@dataclass
class FitState:
    """What a procedure found.

    Attributes
    ----------
    camera
        The fitted camera.
    p : ndarray (K,)
        The parameters ``[s; a]``.
    model_points : ndarray (n, 3)
        The model points of the feature points (``v̂`` at the correspondences).
    correspondences : _Corr
        The feature points' model points as mesh positions (vertex pairs and weights).
    history : list of float
        The cost after every iteration, the start first.
    iterations : int
    converged : bool
    lambda_used : float
        The prior weight the state was fitted with (after the λ_t continuation).
    """

    camera: Any
    p: np.ndarray
    model_points: np.ndarray
    correspondences: _Corr
    history: list[float]
    iterations: int
    converged: bool
    lambda_used: float


def initial_camera(kind: CameraKind, X: np.ndarray, f: np.ndarray, options: FitOptions, image_size):
    """The start camera of kind ``kind`` for model points X (n, 3) and image points f (n, 2)
    (:func:`candidefit.fit.camera_step.initial_camera`)."""
    return camera_step.initial_camera(kind, X, f, options.focal_length, options.principal_point, image_size)


def _start(pb: Problem, rematch: bool = False) -> tuple[_Solver, _Corr, bool]:
    """The solver at the start: correspondences at the scheme's vertices (the dynamic contour
    matched to the start camera), the start camera; with ``rematch`` the solver re-matches the
    dynamic contour after its steps (:meth:`_Solver.rematch_contour`)."""
    setup, f = pb.setup, pb.f
    corr = _Corr(setup.vertex_indices.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
    p = pb.p0.copy()
    camera = pb.camera0
    if camera is None:
        camera = initial_camera(pb.kind, corr.points_and_basis(setup, p)[0], f, pb.options, pb.image_size)
    dynamic = setup.contour_mode == "dynamic" and bool(setup.contour.any())
    if dynamic:
        _update_contour(corr, setup, camera, p, f)
    solver = _Solver(setup, f, pb.lambda_t, corr, camera, p, pb.term, sweeps=pb.options.sweeps,
                     lambda_s=pb.lambda_s, contour=rematch and dynamic)
    return solver, corr, dynamic


def _state(solver: _Solver, corr: _Corr, camera, p, history, it, converged, lam) -> FitState:
    X = corr.points_and_basis(solver.setup, p)[0]
    return FitState(camera, p, X, corr, history, it, converged, lam)


def joint(pb: Problem) -> FitState:
    """Ahlberg & Forchheimer (Eq. 8): camera and every parameter jointly (damped Gauss–Newton),
    then again with the shape fixed; each stage until the cost decreases by less than
    ``min(tol, JOINT_TOL)`` (relative) or ``max_iterations`` iterations."""
    setup, options = pb.setup, pb.options
    solver, corr, _ = _start(pb)
    history = [solver.cost()]
    tol = min(options.tol, JOINT_TOL)
    it = 0
    for b in range(len(setup.blocks)):
        for _ in range(options.max_iterations):
            it += 1
            ok = solver.iterate(with_camera=True, block=b)
            prev, cost = history[-1], solver.cost()
            history.append(cost)
            if not ok or prev - cost <= tol * max(prev, 1e-300):
                break
    return _state(solver, corr, solver.camera, solver.p, history, it, True, solver.lam)


def alternating(pb: Problem) -> FitState:
    """Grasshof et al.: camera and subset steps in turn, minimising Eq. 10.

    With ``camera_in_blocks`` the camera is refined (geometric error, Gauss–Newton) inside every
    subset step, starting from the DLT; else it is re-estimated in its own step (the paper's
    alternation). Converged when the cost decreases by less than ``tol`` (relative) -- unless,
    with the prior on, triangles are still folded: then up to :data:`UNFOLD_PATIENCE` more
    iterations while the cost still falls and the folds do not grow. With ``lambda_floor`` the
    prior weight is divided by ``lambda_relax`` (default :data:`LAMBDA_RELAX_FACTOR`) after
    every fold-free convergence (the last fold-free state is returned)."""
    setup, options = pb.setup, pb.options
    solver, corr, dynamic = _start(pb, rematch=True)
    history = [solver.cost()]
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
    converged = False
    it = 0
    for it in range(1, options.max_iterations + 1):
        if separate_camera_step and not (it == 1 and pb.camera0 is not None):
            solver.camera_step()
        known = None if separate_camera_step else history[-1]  # Eq. 10 at the current state
        ok = solver.iterate(with_camera=options.camera_in_blocks, cost=known)
        cost = solver.last_cost if ok else history[-1]
        if dynamic and solver.rematch_contour():
            cost = solver.cost()
        prev = history[-1]
        history.append(cost)
        if cost < best[0]:
            best = (cost, solver.camera, solver.p.copy(), corr.copy())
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
        _, camera, p, saved = best
        solver.restore(camera, p, saved)
        solver.relax_prior(max(solver.lam / options.lambda_relax, floor))
        lam_used = solver.lam
        history.append(solver.cost())
        best = (history[-1], solver.camera, solver.p.copy(), corr.copy())
        patience, folds_at_tol, converged = UNFOLD_PATIENCE, None, False
    _, camera, p, corr = best
    return _state(solver, corr, camera, p, history, it, converged, lam_used)


def linear(pb: Problem) -> FitState:
    """Ahlberg's Eq. 5: ``ṽ = Q̃·v̄ + D·v̄ + S·s + A·a + u`` in normalised image coordinates,
    orthographic (z dropped); one linear least-squares solve of everything, then one with the
    shape fixed. The history holds the linear model's landmark cost after each solve; the
    camera is the best weak-perspective camera of the fitted model points (closed form, then
    refined on the reprojection error), so that its projections are the reported ones."""
    setup, f = pb.setup, pb.f
    vi = setup.vertex_indices
    ks = setup.n_shape
    corr = _Corr(vi.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
    t = setup.edge_t[:, None]
    V = (1.0 - t) * setup.model.vertices[vi] + t * setup.model.vertices[setup.edge_vertices]  # (n, 3)
    B = (1.0 - t[:, :, None]) * setup.basis[vi] + t[:, :, None] * setup.basis[setup.edge_vertices]  # (n, 3, K)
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
    p = pb.p0.copy()
    history = []
    for U in (setup.free, setup.free[setup.free >= ks]):
        rhs = fn - V[:, :2] - (B[:, :2, :] @ p)  # fixed part moved right (only matters in stage 2)
        rhs = rhs + B[:, :2, U] @ p[U]
        M = np.concatenate([G, B[:, :2, U]], axis=2).reshape(-1, 7 + len(U))
        sol = np.linalg.lstsq(M, rhs.ravel(), rcond=None)[0]
        gl, p[U] = sol[:7], sol[7:]
        pred = V[:, :2] + G @ gl + B[:, :2, :] @ p
        history.append(float(np.sum(((pred - Vc) / scale * g + fc - f) ** 2)))
    X = corr.points_and_basis(setup, p)[0]
    # the linear model's own camera (rotation exp(ω), scale, translation) starts the refinement
    omega = gl[:3]
    s_img = (1.0 + 0.5 * (gl[3] + gl[4])) / scale
    R = cams.R_FRONTAL @ cams.rotation_matrix(omega)
    t2 = fc - s_img * (R @ np.r_[Vc - gl[5:7], 0.0])[:2]
    start = cams.WeakPerspectiveCamera(cams.axis_angle_from_matrix(R), s_img, t2)
    camera = best_weak_perspective(X, f, start)
    return FitState(camera, p, X, corr, history, len(history), True, 0.0)


#: The stopping rule of :func:`best_weak_perspective`: up to 50 linearisations, each with up to 8
#: tenfold dampings, until the landmark error decreases by less than 1e-6 (relative; measured on
#: 20 bench faces: within 1e-8 (relative) of the minimum scipy least_squares finds, in 4 steps
#: on average).
WEAK_REFINE = StoppingRule(max_steps=50, max_tries=8, rtol=1e-6, mu0=1e-3, mu_min=1e-9)


def best_weak_perspective(X: np.ndarray, f: np.ndarray, start=None):
    """The weak-perspective camera minimising ``Σ‖P_wp(X_i) − f_i‖²`` (the landmark term of
    Eq. 10 for fixed model points): ``start`` or the closed-form estimate (H&Z Algorithm 7.2),
    refined by damped Gauss–Newton steps (:func:`candidefit.geometry.gauss_newton.refine_camera`,
    rule :data:`WEAK_REFINE`, the fit's compiled Cholesky as the linear solve).

    Parameters
    ----------
    X : ndarray (n, 3)
        Model points.
    f : ndarray (n, 2)
        Their image points, pixels.
    start : WeakPerspectiveCamera, optional
        The camera to refine (default: :func:`candidefit.geometry.estimate_weak_perspective`).

    Returns
    -------
    WeakPerspectiveCamera
    """
    cam = start if start is not None else cams.estimate_weak_perspective(X, f)
    flat, ptr = block_columns([np.arange(0)], cam.n_params)

    def solve(H: np.ndarray, g: np.ndarray, mu: float) -> np.ndarray:
        return block_gauss_seidel(H, g, flat, ptr, mu, 1)

    return refine_camera(cam, X, f, WEAK_REFINE, solve=solve)


#: The procedure of each ``Method.procedure``.
PROCEDURES: dict[Procedure, Callable[[Problem], FitState]] = {
    "alternating": alternating,
    "joint": joint,
    "linear": linear,
}
