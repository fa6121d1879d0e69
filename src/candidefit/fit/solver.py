"""The damped Gauss-Newton (Levenberg-Marquardt) solver of Eq. 10, block by block (its step:
:func:`candidefit.geometry.gauss_newton.damped_step`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.contour import _Corr
from candidefit.fit.kernels import (
    block_gauss_seidel,
    interpolate_rows,
    normal_equations,
    shape_ridge_normal_equations,
    shape_ridge_value,
    stepped_state,
)
from candidefit.fit.prior import PriorTerm
from candidefit.fit.setup import block_columns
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


# ------------------------------------------------------------------------------------------
# Least squares (Eq. 10), block by block
# ------------------------------------------------------------------------------------------

class _Solver:
    """Minimises Eq. 10: Gauss–Newton outer iterations, each sweeping the blocks in turn.

    At every outer iteration the landmark residuals and the prior (Eq. 9) are linearised once
    in all free parameters (analytic Jacobians: ``∂x/∂X · B`` for the landmarks, the
    closed-form normal derivatives for the prior), and the normal equations ``H = JᵀJ``,
    ``g = Jᵀr`` are formed (the compiled :func:`candidefit.fit.kernels.normal_equations`).
    The blocks (the subsets ``U_k``, each together with the camera parameters when
    ``with_camera``) are then solved one after another, each with the others held at their
    latest values (block Gauss–Seidel: ``g`` is updated after every block). The resulting step
    is accepted only if the true, non-linear cost decreases; otherwise the damping ``μ`` grows
    tenfold and the sweep is repeated (Levenberg–Marquardt).

    With ``lambda_s > 0`` (and a method with a prior) Eq. 10 gets the shape ridge
    ``λ_s·Σ_j d_j²·s_j²`` (``FitOptions.lambda_s``; the compiled
    :func:`candidefit.fit.kernels.shape_ridge_normal_equations` adds it to ``H`` and ``g``).
    """

    def __init__(self, setup: FitSetup, f: np.ndarray, lambda_t: float, corr: _Corr, camera, p,
                 prior: PriorTerm | None = None, *, sweeps: int = 1, lambda_s: float = 0.0):
        self.setup = setup
        self.term = prior if prior is not None else setup.prior.term("normals")
        self.f = np.ascontiguousarray(f, dtype=float)
        self.lam = float(lambda_t) if setup.method.prior else 0.0
        self.corr = corr
        self.camera = camera
        self.p = np.array(p, dtype=float)
        self.mu = _MU0
        self.sweeps = int(sweeps)
        self.last_cost = float("nan")
        pc = setup.prior_columns
        w, w_h, cos0 = self.term.weights
        #: the prior's arguments of the kernels: the triangles' sparsity and the term
        self._prior_args = (pc.tri, pc.ptr, pc.cols, pc.de, self.term.n_bar, w, w_h, cos0)
        #: the shape ridge's weights ρ_j = λ_s·d_j² per free parameter and the values it pulls to
        #: (None: no ridge)
        self.ridge = None
        if lambda_s and setup.method.prior:
            self.ridge = (float(lambda_s) * setup.shape_ridge_weights, np.zeros(setup.free.size))
        self.refresh()

    # state -----------------------------------------------------------------------------------
    def refresh(self) -> None:
        """Recompute the model points, their basis and the edges from ``p`` and the correspondences."""
        n = self.corr.i0.size
        self.X = np.empty((n, 3))
        self.B_free = np.empty((n, 3, self.setup.free.size))
        self.p_fixed = self.p.copy()
        self.p_fixed[self.setup.free] = 0.0
        self.has_fixed = bool(np.any(self.p_fixed))
        self.refresh_rows(np.arange(n))
        self.e1, self.e2 = self.setup.prior.edges(self.p)
        self.g_value = self.term.value(self.e1, self.e2) if self.lam else 0.0
        self.r_value = self.ridge_value(self.p[self.setup.free])

    def ridge_value(self, p_free: np.ndarray) -> float:
        """The shape ridge ``Σ_j ρ_j·s_j²`` at the free parameters ``p_free`` (0 without ridge)."""
        return shape_ridge_value(p_free, *self.ridge) if self.ridge is not None else 0.0

    def restore(self, camera, p: np.ndarray, corr: _Corr) -> None:
        """Put the solver back at a saved state: camera, parameters and correspondences (copied
        into the solver's own)."""
        self.corr.i0[:], self.corr.i1[:], self.corr.t[:] = corr.i0, corr.i1, corr.t
        self.camera, self.p = camera, np.array(p, dtype=float)
        self.refresh()

    def relax_prior(self, lambda_t: float) -> None:
        """Go on with the prior weight ``lambda_t`` (the λ_t continuation)."""
        self.lam = float(lambda_t)
        self.g_value = self.term.value(self.e1, self.e2)

    def refresh_rows(self, rows: np.ndarray) -> None:
        """Recompute the model points and basis of the correspondences ``rows`` (after the
        dynamic contour moved them; :func:`candidefit.fit.kernels.interpolate_rows`); the
        parameters and edges are unchanged."""
        setup, corr = self.setup, self.corr
        interpolate_rows(rows, corr.i0, corr.i1, corr.t, setup.model.vertices, setup.free_basis,
                         *setup.free_basis_columns, self.p[setup.free], self.X, self.B_free)
        if self.has_fixed:
            self.X[rows] += self.fixed_offset(corr.i0[rows], corr.i1[rows], corr.t[rows, None])

    def fixed_offset(self, i0, i1, t) -> np.ndarray | float:
        """Displacement of correspondence points by the parameters that are not estimated
        (held at their start values, e.g. a fixed shape): an (n, 3) array, or 0.0 when every
        parameter is estimated or held at zero."""
        if not self.has_fixed:
            return 0.0
        pf = self.p_fixed
        b = self.setup.basis
        return ((1.0 - t)[:, :, None] * b[i0] + t[:, :, None] * b[i1]) @ pf

    def n_flipped(self) -> int:
        """``e_flip`` of the current state: triangles with ``(e1 × e2)·n̄ < 0``."""
        return self.term.n_flipped(self.e1, self.e2)

    def landmark_cost(self, camera=None, X=None) -> float:
        d = (camera or self.camera).project(self.X if X is None else X) - self.f
        return float(np.einsum("ij,ij->", d, d))

    def prior_value(self, e1=None, e2=None) -> float:
        """The prior ``g`` (the chosen :class:`~candidefit.fit.prior.PriorTerm`) over all triangles."""
        return self.term.value(self.e1 if e1 is None else e1, self.e2 if e2 is None else e2)

    def cost(self) -> float:
        """Eq. 10 at the current state (with the shape ridge, if any)."""
        c = self.landmark_cost() + self.r_value
        return c + self.lam * self.g_value if self.lam else c

    # linearisation ---------------------------------------------------------------------------
    def _normal_equations(self, with_camera: bool, cost: float | None = None):
        x, Jx, Jc = self.camera.linearize(self.X)
        nc = self.camera.n_params if with_camera else 0
        H, g, c = normal_equations(x, Jx, Jc, self.B_free, self.f, nc, self.lam, self.e1, self.e2,
                                   *self._prior_args)
        if self.ridge is not None:
            c += shape_ridge_normal_equations(H, g, nc, self.p[self.setup.free], *self.ridge)
        if cost is None:
            cost = c + self.lam * self.g_value if self.lam else c  # the prior over all triangles
        return H, g, cost

    # iterations ------------------------------------------------------------------------------
    def iterate(self, blocks: tuple[np.ndarray, ...], with_camera: bool, cost: float | None = None) -> bool:
        """One outer iteration: linearise, one damped Gauss–Newton step over the blocks (columns
        of the free vector, :func:`candidefit.geometry.gauss_newton.damped_step` with the
        compiled block Gauss–Seidel solve), accepted if it lowers Eq. 10. ``cost``:
        Eq. 10 at the current state, if the caller knows it. Returns False if no decrease could
        be found."""
        H, g, cost = self._normal_equations(with_camera, cost)
        cam = self.camera
        nc = cam.n_params if with_camera else 0
        setup = self.setup
        cols = setup.columns(nc) if blocks is setup.block_local else block_columns(blocks, nc)
        lam = self.lam
        p_free = self.p[setup.free]

        def trial(delta: np.ndarray):
            dp = delta[nc:]
            try:
                cam_new = cam.stepped(delta[:nc]) if nc else cam
            except InputError:
                return None
            X_new, e1n, e2n, g_new = stepped_state(self.X, self.B_free, dp, self.e1, self.e2, *self._prior_args,
                                                   bool(lam))
            r_new = self.ridge_value(p_free + dp)
            c_new = self.landmark_cost(cam_new, X_new) + r_new
            if lam:
                c_new += lam * g_new
            if not (np.isfinite(c_new) and c_new <= cost):
                return None
            return c_new, cam_new, X_new, dp, e1n, e2n, g_new, r_new

        flat, ptr = cols
        sweeps = self.sweeps

        def solve(mu: float) -> np.ndarray:
            return block_gauss_seidel(H, g, flat, ptr, mu, sweeps)

        state, self.mu, _ = damped_step(solve, trial, self.mu, _MAX_TRIES, _MU_MIN)
        if state is None:
            return False
        self.last_cost, self.camera, self.X, dp, self.e1, self.e2, self.g_value, self.r_value = state
        self.p[setup.free] += dp
        return True

    # the camera step -----------------------------------------------------------------------
    def camera_step(self) -> None:
        """Re-estimate the camera from the current ``v̂_I`` (the camera step of the paper's
        alternation, :meth:`Camera.reestimated <candidefit.geometry.cameras.Camera.reestimated>`:
        the normalised DLT for the projective camera, damped Gauss–Newton steps in the camera
        parameters otherwise), kept only if it does not raise the landmark error."""
        new = self.camera.reestimated(self.X, self.f)
        if new is not self.camera and self.landmark_cost(new) <= self.landmark_cost():
            self.camera = new
