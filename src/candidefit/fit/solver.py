"""The damped Gauss-Newton (Levenberg-Marquardt) solver of Eq. 10, block by block.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from candidefit.errors import InputError
from candidefit.fit.contour import _Corr
from candidefit.fit.prior import PriorTerm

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
# One damped Gauss–Newton (Levenberg–Marquardt) step
# ------------------------------------------------------------------------------------------

def damped_gauss_newton(H: np.ndarray, g: np.ndarray, cols: list[np.ndarray], mu: float, trial,
                        sweeps: int = 1, max_tries: int = _MAX_TRIES):
    """One Levenberg–Marquardt step of a linearised least-squares problem, block by block.

    The step ``δ`` solves the damped normal equations ``(H_b + μ·diag H_b + ε) δ_b = −g_b`` of
    each block of columns ``b`` in turn (block Gauss–Seidel: ``g`` is updated after every block,
    ``sweeps`` passes); ``trial(δ)`` evaluates the true cost and returns the new state, or None
    when the step does not lower it: then ``μ`` grows tenfold and the step is solved again (up
    to ``max_tries`` times); after an accepted step ``μ`` shrinks tenfold.

    Parameters
    ----------
    H : ndarray (n, n)
        ``JᵀJ``.
    g : ndarray (n,)
        ``Jᵀr``.
    cols : list of ndarray of int
        The blocks (columns of ``H``), solved in this order.
    mu : float
        The damping ``μ`` to start with.
    trial : callable
        ``trial(δ) -> state or None``.
    sweeps : int
    max_tries : int

    Returns
    -------
    state : object or None
        ``trial``'s state of the accepted step, None if none lowered the cost.
    mu : float
        The damping after the step.
    """
    diag = np.diag(H)
    floor = 1e-10 * max(float(diag.max(initial=0.0)), 1e-12)
    damps = [diag[c] for c in cols]
    for _try in range(max_tries):
        delta = np.zeros(H.shape[0])
        gc = g.copy()
        for _ in range(sweeps):
            for c, damp in zip(cols, damps, strict=True):
                Hb = H[c[:, None], c]
                Hb.flat[::c.size + 1] += mu * damp + floor
                # the damped normal equations are symmetric positive definite: Cholesky (LAPACK
                # dposv directly: the NumPy wrapper's overhead dominates at this size)
                _, db, info = _dposv(Hb, gc[c])
                if info != 0:
                    db = np.linalg.lstsq(Hb, gc[c], rcond=None)[0]
                db = -db
                delta[c] += db
                gc += H[:, c] @ db
        state = trial(delta)
        if state is not None:
            return state, max(mu * 0.1, _MU_MIN)
        mu *= 10.0
    return None, mu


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
                 prior: PriorTerm | None = None, *, sweeps: int = 1):
        self.setup = setup
        self.term = prior if prior is not None else setup.prior.term("normals")
        self.f = f
        self.lam = float(lambda_t) if setup.method.prior else 0.0
        self.corr = corr
        self.camera = camera
        self.p = np.array(p, dtype=float)
        self.mu = _MU0
        self.sweeps = int(sweeps)
        self.last_cost = float("nan")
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

    def restore(self, camera, p: np.ndarray, corr: _Corr) -> None:
        """Put the solver back at a saved state: camera, parameters and correspondences (copied
        into the solver's own)."""
        self.corr.i0[:], self.corr.i1[:], self.corr.t[:] = corr.i0, corr.i1, corr.t
        self.camera, self.p = camera, np.array(p, dtype=float)
        self.refresh()

    def relax_prior(self, lambda_t: float) -> None:
        """Go on with the prior weight ``lambda_t`` (the λ_t continuation)."""
        self.lam = float(lambda_t)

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
            # parameters move (candidefit.fit.prior.PriorTerm.linearise)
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
        """One outer iteration: linearise, one damped Gauss–Newton step over the blocks (columns
        of the free vector, :func:`damped_gauss_newton`), accepted if it lowers Eq. 10. ``cost``:
        Eq. 10 at the current state, if the caller knows it. Returns False if no decrease could
        be found."""
        H, g, cost = self._normal_equations(with_camera, cost)
        cam = self.camera
        nc = cam.n_params if with_camera else 0
        cols = [np.concatenate([np.arange(nc), nc + b]) if nc else b for b in blocks]
        setup = self.setup

        def trial(delta: np.ndarray):
            dp = delta[nc:]
            try:
                cam_new = cam.stepped(delta[:nc]) if nc else cam
            except InputError:
                return None
            X_new = self.X + self.B_free @ dp
            c_new = self.landmark_cost(cam_new, X_new)
            e1n = e2n = None
            if self.lam:
                tri = setup.free_triangles
                de = setup.free_de12_t @ dp  # (T_f, 6): changes of e1 and e2
                e1n, e2n = self.e1.copy(), self.e2.copy()
                e1n[tri] += de[:, :3]
                e2n[tri] += de[:, 3:]
                c_new += self.lam * self.prior_value(e1n, e2n)
            if not (np.isfinite(c_new) and c_new <= cost):
                return None
            return c_new, cam_new, X_new, dp, e1n, e2n

        state, self.mu = damped_gauss_newton(H, g, cols, self.mu, trial, self.sweeps)
        if state is None:
            return False
        self.last_cost, self.camera, self.X, dp, e1n, e2n = state
        self.p[setup.free] += dp
        if self.lam:
            self.e1, self.e2 = e1n, e2n
        else:
            self.e1, self.e2 = setup.prior.edges(self.p)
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
