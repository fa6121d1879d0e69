"""The procedures of the methods (``Method.procedure``), each from a :class:`Problem` to a :class:`FitState`:
``alternating`` (Grasshof et al., Eq. 10), ``joint`` (Ahlberg & Forchheimer 2003, Eq. 8) and ``linear``
(Ahlberg 2001, Eq. 5).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from candidefit import geometry as cams
from candidefit.fit.camera_step import initial_camera
from candidefit.fit.checks import FitWarning
from candidefit.fit.contour import _Corr, _update_contour
from candidefit.fit.kernels import block_gauss_seidel
from candidefit.fit.options import CameraKind, FitOptions, Procedure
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
]

#: Outer iterations a fit with the prior may go on past the tolerance while triangles are
#: folded (and the cost still falls); measured: 10-24 iterations unfold the last folds.
UNFOLD_PATIENCE = 20
#: λ_t continuation: the factor the prior weight is divided by each time a fit has converged
#: fold-free (until Experiment.lambda_floor).
LAMBDA_RELAX_FACTOR = 3.0
#: Relative tolerance of the joint procedure's stages (at most ``FitOptions.tol``).
JOINT_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Problem:
    """One fit, validated and prepared: the feature points ``f`` with model vertices, the camera
    ``kind``, the start parameters ``p0`` and a warm start's ``camera0`` (None: estimated), the prior
    weight used ``lambda_t`` (0 without prior) and term, the research settings' effective
    ``lambda_s`` and ``lambda_floor`` (:class:`~candidefit.fit.options.Experiment`) and the feature
    points' RMS radius ``rho`` (for the checks).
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
    lambda_floor: float | None = None
    rho: float = math.nan
    #: the action preference's effective ``λ_a`` and the parameters ``[s, a]`` it penalises (a mask)
    lambda_a: float = 0.0
    preferred_against: np.ndarray | None = None

    def ridge_weights(self) -> np.ndarray | None:
        """``ρ_j`` of the ridge ``Σ_j ρ_j·p_j²`` per free parameter of the setup: the shape ridge's
        ``λ_s·d_j²`` plus the action preference's ``λ_a·d_j²`` (None: neither)."""
        free = self.setup.free
        w = np.where(free < self.setup.n_shape, self.lambda_s, 0.0)
        if self.lambda_a and self.preferred_against is not None:
            w = np.where(self.preferred_against[free], self.lambda_a, w)  # action units only
        return w * self.setup.ridge_scale if w.any() else None


@dataclass
class FitState:
    """What a procedure found: the camera, the parameters ``p``, the feature points'
    ``model_points`` and ``correspondences``, the cost ``history`` (the start first), the iteration
    count, convergence, the prior weight ``lambda_used`` (after a λ_t continuation) and the
    ``warnings``; then what ``Fitter._solve`` measured of it, what its FitResult is made of (the
    ``normal`` equations of the standard errors only when asked for; a fit_many worker sends it back).
    """

    camera: Any
    p: np.ndarray
    model_points: np.ndarray
    correspondences: _Corr
    history: list[float]
    iterations: int
    converged: bool
    lambda_used: float
    warnings: tuple = ()  # of FitWarning
    projected: Any = None  # (n, 2), once measured
    mse: float = math.nan
    prior: float = math.nan
    e_flip: int = 0
    e_flipw: float = math.nan
    image_size: tuple[int, int] | None = None
    time_s: float = math.nan
    standard_errors: np.ndarray | None = None
    normal: Any = None


def _start(pb: Problem, rematch: bool = False) -> tuple[_Solver, _Corr, bool]:
    """The solver at the start: correspondences at the scheme's vertices (the dynamic contour
    matched to the start camera), the start camera; with ``rematch`` the solver re-matches the
    dynamic contour after its steps (:meth:`_Solver.rematch_contour`)."""
    setup, f = pb.setup, pb.f
    corr = _Corr(setup.vertex_indices.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
    p = pb.p0.copy()
    camera = pb.camera0
    if camera is None:
        camera = initial_camera(pb.kind, corr.points_and_basis(setup, p)[0], f, pb.options.focal_length,
                                pb.options.principal_point, pb.image_size)
    dynamic = setup.options.contour == "dynamic" and bool(setup.contour.any())
    if dynamic:
        _update_contour(corr, setup, camera, p, f)
    solver = _Solver(setup, f, pb.lambda_t, corr, camera, p, pb.term, ridge=pb.ridge_weights(),
                     contour=rematch and dynamic, rho=pb.rho if math.isfinite(pb.rho) else None)
    return solver, corr, dynamic


def joint(pb: Problem) -> FitState:
    """Ahlberg & Forchheimer (Eq. 8): camera and every parameter jointly (damped Gauss–Newton),
    then again with the shape fixed; each stage until the cost decreases by less than
    ``min(tol, JOINT_TOL)`` (relative) or ``max_iterations`` iterations (:func:`_level`)."""
    solver, corr, _ = _start(pb)
    history, it, n = [solver.cost()], 0, pb.options.max_iterations
    for b in range(len(pb.setup.blocks)):
        _, it, _ = _level(solver, corr, False, min(pb.options.tol, JOINT_TOL), history, range(it + 1, it + n + 1), 0, b)
    X = corr.points_and_basis(pb.setup, solver.p)[0]
    return FitState(solver.camera, solver.p, X, corr, history, it, True, solver.lam)


def alternating(pb: Problem) -> FitState:
    """Grasshof et al.: camera and subset steps in turn (the camera refined with every subset,
    starting from the DLT), minimising Eq. 10 (:func:`_level`); with ``pb.lambda_floor`` the
    λ_t continuation (:func:`_continuation`). The lowest-cost state seen is returned."""
    solver, corr, dynamic = _start(pb, rematch=True)
    history = [solver.cost()]
    its = range(1, pb.options.max_iterations + 1)
    best, it, converged = _level(solver, corr, dynamic, pb.options.tol, history, its, UNFOLD_PATIENCE)
    lam_used = solver.lam
    if converged and pb.lambda_floor is not None and solver.lam > 0:
        floor = solver.lam * min(pb.lambda_floor / pb.options.lambda_t, 1.0)  # scaled like λ_t
        best, it, converged, lam_used = _continuation(pb, solver, (corr, dynamic, history), best, it, floor)
    _, camera, p, corr = best
    return FitState(camera, p, corr.points_and_basis(pb.setup, p)[0], corr, history, it, converged, lam_used)


def _level(solver: _Solver, corr: _Corr, dynamic: bool, tol: float, history: list, its: range,
           patience: int, block: int | None = None) -> tuple[tuple, int, bool]:
    """Outer iterations ``its`` (over every block, or only ``block``) at one prior weight until the
    cost decreases by less than ``tol`` (relative; while triangles are folded, up to ``patience`` more
    as long as the cost falls and the folds do not grow). Returns the best ``(cost, camera, p,
    correspondences)``, the last iteration and whether the level converged."""
    best = (history[-1], solver.camera, solver.p.copy(), corr.copy())
    folds_at_tol, it = None, its.start - 1
    for it in its:
        prev = history[-1]
        ok = solver.iterate(cost=prev, block=block)
        cost = solver.last_cost if ok else prev
        if dynamic and solver.rematch_contour():
            cost = solver.cost()
        history.append(cost)
        if cost < best[0]:
            best = (cost, solver.camera, solver.p.copy(), corr.copy())
        if not ok:
            return best, it, True
        decrease = prev - cost
        if decrease <= tol * max(prev, 1e-300):
            n_folded = solver.n_flipped() if solver.lam else 0
            folds_at_tol = n_folded if folds_at_tol is None else folds_at_tol
            if decrease <= 0.0 or n_folded == 0 or n_folded > folds_at_tol or patience <= 0:
                return best, it, True
            patience -= 1
    return best, it, False


def _continuation(pb: Problem, solver: _Solver, run: tuple, best: tuple, it: int,
                  floor: float) -> tuple[tuple, int, bool, float]:
    """The λ_t continuation (``Experiment.lambda_floor``): while the converged fit is fold-free, divide
    the weight by :data:`LAMBDA_RELAX_FACTOR` (down to ``floor``) and go on; a fold ends it at the last
    fold-free state. ``run``: ``(correspondences, dynamic, history)``. Returns ``(best, it, converged, λ)``."""
    corr, dynamic, history = run
    its = range(it + 1, pb.options.max_iterations + 1)
    fold_free, lam_used, converged = None, solver.lam, True
    while converged:
        folded = solver.term.n_flipped(*pb.setup.prior.edges(best[2])) > 0
        if folded and fold_free is not None:
            (best, lam_used), converged = fold_free, True
            break
        if folded or solver.lam <= floor * (1.0 + 1e-12):
            break
        fold_free = (best, solver.lam)
        _, camera, p, saved = best
        solver.restore(camera, p, saved)
        solver.relax_prior(max(solver.lam / LAMBDA_RELAX_FACTOR, floor))
        lam_used = solver.lam
        history.append(solver.cost())
        best, it, converged = _level(solver, corr, dynamic, pb.options.tol, history, its, 0)
        its = range(it + 1, pb.options.max_iterations + 1)
    return best, it, converged, lam_used


def linear(pb: Problem) -> FitState:
    """Ahlberg's Eq. 5: ``ṽ = Q̃·v̄ + D·v̄ + S·s + A·a + u`` in normalised image coordinates, orthographic;
    one linear least-squares solve of everything, then one with the shape fixed (the history: the linear
    model's cost after each); the camera: the best weak-perspective one of the fitted model points (a
    negative scale of the solve, a mirrored face, is turned 180° in the image plane: ``negative_scale``)."""
    setup, f = pb.setup, pb.f
    vi = setup.vertex_indices
    ks = setup.n_shape
    corr = _Corr(vi.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
    V = setup.scheme.pair_points(setup.model.vertices)  # (n, 3)
    B = setup.scheme.pair_rows(setup.model.basis).reshape(len(vi), 3, -1)  # (n, 3, K)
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
    warns: tuple = ()
    if s_img < 0:  # -s·(R·X)[:2] = s·(Rz(180°)·R·X)[:2]: the same projection with a positive scale
        warns = (FitWarning("negative_scale", f"the linear solve gave the scale {s_img:.3g} (a mirrored face); "
                            "its camera was turned 180° in the image plane"),)
        R, s_img = np.diag([-1.0, -1.0, 1.0]) @ R, -s_img
    start = cams.WeakPerspectiveCamera(cams.axis_angle_from_matrix(R), s_img, t2) if s_img > 0 else None
    camera = best_weak_perspective(X, f, start)
    return FitState(camera, p, X, corr, history, len(history), True, 0.0, warns)


#: The stopping rule of :func:`best_weak_perspective`: up to 50 linearisations, each with up to 8
#: tenfold dampings, until the landmark error decreases by less than 1e-6 (relative; measured on
#: 20 bench faces: within 1e-8 (relative) of the minimum scipy least_squares finds, in 4 steps
#: on average).
WEAK_REFINE = StoppingRule(max_steps=50, max_tries=8, rtol=1e-6)


def best_weak_perspective(X: np.ndarray, f: np.ndarray, start=None):
    """The weak-perspective camera minimising ``Σ‖P_wp(X_i) − f_i‖²`` for fixed model points ``X``:
    ``start`` (default: the closed-form estimate, H&Z Alg. 7.2) refined by
    :func:`~candidefit.geometry.gauss_newton.refine_camera` (rule :data:`WEAK_REFINE`).
    """
    cam = start if start is not None else cams.estimate_weak_perspective(X, f)
    flat, ptr = block_columns([np.arange(0)], cam.n_params)  # the camera's columns, one block
    return refine_camera(cam, X, f, WEAK_REFINE, solve=lambda H, g, mu: block_gauss_seidel(H, g, flat, ptr, mu))


#: The procedure of each ``Method.procedure``.
PROCEDURES: dict[Procedure, Callable[[Problem], FitState]] = {
    "alternating": alternating,
    "joint": joint,
    "linear": linear,
}
