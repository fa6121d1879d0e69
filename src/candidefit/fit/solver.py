"""The damped Gauss-Newton (Levenberg-Marquardt) solver of Eq. 10, block by block.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit.contour import _Corr
from candidefit.fit.prior import PriorTerm

if TYPE_CHECKING:
    from candidefit.fit.setup import FitSetup


#: Initial Levenberg–Marquardt damping (relative to the diagonal of JᵀJ); divided by 10 after
#: every accepted step, multiplied by 10 after every rejected one.
_MU0 = 1e-2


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
        (:func:`candidefit.fit.checks.focal_bounds`): a face that looks orthographic would let it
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
