"""The damped Gauss–Newton (Levenberg–Marquardt) solver of Eq. 10, block by block, around the
package's one LM step :func:`~candidefit.geometry.gauss_newton.damped_step` (why the camera refinement
and the pinhole start keep loops of their own: docs/research/code_notes.md).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.checks import rms_radius
from candidefit.fit.contour import _Corr, projected_outline
from candidefit.fit.kernels import (
    Contour,
    VertexBasis,
    interpolate_rows,
    linearized_step,
    rematch_contour,
    trial_step,
)
from candidefit.fit.prior import PriorTerm
from candidefit.geometry.gauss_newton import damped_step

if TYPE_CHECKING:
    from candidefit.fit.setup import FitSetup


#: Initial Levenberg–Marquardt damping (relative to the diagonal of JᵀJ); divided by 10 after
#: every accepted step, multiplied by 10 after every rejected one.
_MU0 = 1e-2
#: Smallest damping kept after accepted steps.
_MU_MIN = 1e-9
#: Damped solves tried per linearisation before giving up.
_MAX_TRIES = 8


class _Solver:
    """Minimises Eq. 10 (plus the ridge ``Σ_j ρ_j·p_j²``, ``ridge`` = ρ per free parameter, e.g. the
    shape ridge ``λ_s·d_j²``; methods with a prior only): each outer
    iteration linearises landmarks and prior, forms ``H = JᵀJ``, ``g = Jᵀr`` and solves the blocks (the
    subsets ``U_k``, each with the camera) in turn (block Gauss–Seidel), keeping a step only if the cost
    falls (else ``μ`` ×10).
    """

    def __init__(self, setup: FitSetup, f: np.ndarray, lambda_t: float, corr: _Corr, camera, p,
                 prior: PriorTerm, *, ridge: np.ndarray | None = None, contour: bool = False,
                 rho: float | None = None):
        self.setup = setup
        self.term = prior
        self.f = np.ascontiguousarray(f, dtype=float)
        self.lam = float(lambda_t) if setup.method.prior else 0.0
        self.corr = corr
        self.camera = camera
        #: the camera steps' basis in the feature points' frame (Camera.step_basis; None: its parameters);
        #: ``rho``: their RMS radius, when the caller has it
        self._basis = camera.step_basis(self.f.mean(axis=0), rms_radius(self.f) if rho is None else rho)
        self.p = np.array(p, dtype=float)
        self.mu = _MU0
        self.last_cost = float("nan")
        self._prior_args = self.term.arrays(setup.prior_columns)  # the prior as the kernels take it
        #: the ridge's weights ρ_j per free parameter (empty: no ridge)
        self.ridge = np.ascontiguousarray(ridge if ridge is not None and setup.method.prior else [], dtype=float)
        idx, ov, E, allowed, v_bar_o, basis_o = setup.contour_candidates
        #: the dynamic contour (:meth:`rematch_contour`) as the kernels take it, or None
        self.contour = (tuple(Contour(np.ascontiguousarray(self.f[idx]), E, allowed, ov, idx))
                        if contour and idx.size else None)
        #: the outline the trial steps compute (none without the dynamic contour)
        self._outline = tuple(VertexBasis(v_bar_o, basis_o, *setup.outline_columns) if self.contour is not None else
                              VertexBasis(np.zeros((0, 3)), np.zeros((0, 3, setup.basis.shape[2])),
                                          np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)))
        self._x2: np.ndarray | None = None  # the outline projected by the last accepted step
        self.refresh()

    # state -----------------------------------------------------------------------------------
    def refresh(self) -> None:
        """Recompute the model points, their basis and the edges from ``p`` and the correspondences."""
        setup, corr, n = self.setup, self.corr, self.corr.i0.size
        held = self.p.copy()
        held[setup.free] = 0.0  # the parameters not estimated (e.g. a fixed shape) move the vertices
        V = setup.model.vertices + setup.basis @ held if held.any() else setup.model.vertices
        #: the free parameters' basis of those vertices as the kernels take it
        self._free_basis = tuple(VertexBasis(V, setup.free_basis, *setup.free_basis_columns))
        self.X = np.empty((n, 3))
        self.B_free = np.empty((n, 3, setup.free.size))
        #: each model point's nonzero columns of B_free: rcols[i, :rn[i]] (interpolate_rows)
        self.rcols = np.empty((n, setup.free.size), dtype=np.int64)
        self.rn = np.empty(n, dtype=np.int64)
        interpolate_rows(np.arange(n), corr.i0, corr.i1, corr.t, self._free_basis, self.p[setup.free], self.points())
        self.e1, self.e2 = setup.prior.edges(self.p)
        self.g_value = self.term.value(self.e1, self.e2) if self.lam else 0.0
        self.r_value = self.ridge_value(self.p[setup.free])

    def points(self) -> tuple:
        """The model points, their basis and its columns as the kernels take them
        (:class:`~candidefit.fit.kernels.Points`' fields; the arrays themselves: a kernel writing
        them writes the solver's)."""
        return self.X, self.B_free, self.rcols, self.rn

    def ridge_value(self, p_free: np.ndarray) -> float:
        """The ridge ``Σ_j ρ_j·p_j²`` at the free parameters ``p_free`` (0 without ridge)."""
        return float(self.ridge @ (p_free * p_free)) if self.ridge.size else 0.0

    def restore(self, camera, p: np.ndarray, corr: _Corr) -> None:
        """Put the solver back at a saved state: camera, parameters and correspondences (copied
        into the solver's own)."""
        self.corr.i0[:], self.corr.i1[:], self.corr.t[:] = corr.i0, corr.i1, corr.t
        self.camera, self.p = camera, np.array(p, dtype=float)
        self._x2 = None
        self.refresh()

    def relax_prior(self, lambda_t: float) -> None:
        """Go on with the prior weight ``lambda_t`` (the λ_t continuation)."""
        self.lam = float(lambda_t)
        self.g_value = self.term.value(self.e1, self.e2)

    def n_flipped(self) -> int:
        """``e_flip`` of the current state: triangles turned by more than 90°."""
        return self.term.n_flipped(self.e1, self.e2)

    def landmark_cost(self, camera=None, X=None) -> float:
        """The landmark term of Eq. 10, ``Σ‖P(X_i) − f_i‖²`` (by default the current camera and points)."""
        d = (camera or self.camera).project(self.X if X is None else X) - self.f
        return float(np.vdot(d, d))

    def cost(self) -> float:
        """Eq. 10 at the current state (with the ridge, if any)."""
        c = self.landmark_cost() + self.r_value
        return c + self.lam * self.g_value if self.lam else c

    # iterations ------------------------------------------------------------------------------
    def iterate(self, cost: float | None = None, block: int | None = None) -> bool:
        """One outer iteration: linearise and take one damped Gauss–Newton step over the blocks (all,
        or only ``block``), accepted if it lowers Eq. 10 (``cost``: its value now, if known); one
        compiled call per step tried (:func:`~candidefit.fit.kernels.linearized_step`,
        :func:`~candidefit.fit.kernels.trial_step`). False if no decrease was found.
        """
        cam = self.camera
        nc = cam.n_params
        setup, lam, p = self.setup, self.lam, self.p
        blocks = setup.columns(nc, block)
        at = (self.points(), self.e1, self.e2, self._prior_args, p, setup.free, self._outline)  # a SolverState
        x, J_points, J_params = cam.linearize(self.X)
        L = self._basis
        if L is not None:
            J_params = (J_params.reshape(-1, L.shape[0]) @ L).reshape(J_params.shape)  # one product
        H, g, c, *first = linearized_step((x, J_points, J_params), self.f, lam, self.ridge, self.mu,
                                          blocks, nc, at)
        p_free = p[setup.free] if self.ridge.size else None
        if cost is None:
            cost = c + lam * self.g_value if lam else c  # the prior over all triangles
        self._x2 = None
        latest = [first]  # the trial state the compiled step computed with its δ

        def solve(mu: float) -> np.ndarray:
            if not latest[0]:
                latest[0] = trial_step(H, g, mu, blocks, nc, at, bool(lam))
            return latest[0][0]

        def trial(delta: np.ndarray):
            _, X_new, e1n, e2n, g_new, o_new = latest[0]
            latest[0] = []  # a rejected step: the next solve computes its own
            try:
                cam_new = cam.stepped(delta[:nc] if L is None else L @ delta[:nc])
            except InputError:
                return None
            dp = delta[nc:]
            r_new = self.ridge_value(p_free + dp) if p_free is not None else 0.0
            c_new = self.landmark_cost(cam_new, X_new) + r_new
            if lam:
                c_new += lam * g_new
            if not (math.isfinite(c_new) and c_new <= cost):
                return None
            return c_new, cam_new, X_new, dp, e1n, e2n, g_new, r_new, o_new

        state, self.mu = damped_step(solve, trial, self.mu, _MAX_TRIES, _MU_MIN)
        if state is None:
            return False
        self.last_cost, self.camera, self.X, dp, self.e1, self.e2, self.g_value, self.r_value, o_new = state
        self.p[setup.free] += dp
        if self.contour is not None:
            self._x2 = self.camera.project(o_new)
        return True

    def rematch_contour(self) -> bool:
        """The dynamic contour at the current state: each jaw-line point matched to the nearest
        point of the projected outline, and the model points and basis of the correspondences
        that moved recomputed (one compiled call, :func:`candidefit.fit.kernels.rematch_contour`;
        the outline projected by the last accepted step, else now). Returns whether any moved."""
        setup, corr = self.setup, self.corr
        if self.contour is None:
            return False
        x2 = self._x2 if self._x2 is not None else projected_outline(setup, self.camera, self.p)[4]
        moved = rematch_contour(self.contour, x2, (corr.i0, corr.i1, corr.t), self._free_basis,
                                self.p[setup.free], self.points())
        self._x2 = None
        return bool(moved.size)
