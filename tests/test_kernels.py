"""The compiled kernels (candidefit.fit.kernels, candidefit.geometry.kernels) against their plain
formulas: dense NumPy references, finite differences of the residuals, brute-force loops and the
SVD solution of the DLT."""

from __future__ import annotations

import functools
import signal

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit import kernels as K
from candidefit.fit.contour import _Corr
from candidefit.fit.fitter import Fitter
from candidefit.fit.prior import PRIORS, unit_normals_from_edges
from candidefit.fit.setup import block_columns
from candidefit.geometry import kernels as GK
from candidefit.geometry.cameras import ProjectiveCamera
from candidefit.geometry.estimation import estimate_projective_dlt
from candidefit.model.lookup import load_model


@pytest.fixture(scope="module")
def fitter(model):
    return Fitter(model, "ibug68")


def _dense_de12(setup):
    """``[∂e1/∂p; ∂e2/∂p]`` of the moved triangles per free parameter, dense: (T_f, 6, F)."""
    pr, tri, free = setup.prior, setup.free_triangles, setup.free
    return np.concatenate([pr.de1[free][:, tri], pr.de2[free][:, tri]], axis=2).transpose(1, 2, 0)


def _dense_prior_jacobian(term, e1, e2, tri, de12_t):
    """The prior residuals of the triangles ``tri`` and their Jacobian, dense (the plain formula):
    ``∂n/∂p = (I − nnᵀ)/‖c‖ · (−[e2]ₓ ∂e1/∂p + [e1]ₓ ∂e2/∂p)``, then the term's residual family
    ``w (n − n̄)`` and ``w_h max(0, cos θ₀ − n·n̄)``."""
    w, w_h, cos0 = term.weights
    e1, e2, nb = e1[tri], e2[tri], term.n_bar[tri]
    n, nrm = unit_normals_from_edges(e1, e2)
    Pn = (np.eye(3)[None] - n[:, :, None] * n[:, None, :]) / nrm[:, None, None]

    def skew(v):
        S = np.zeros(v.shape[:-1] + (3, 3))
        S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
        return S - np.swapaxes(S, -1, -2)

    Km = np.concatenate([-skew(e2), skew(e1)], axis=2)  # (T, 3, 6)
    dn = Pn @ Km @ de12_t  # (T, 3, F)
    wk = w[tri]
    r_n, J_n = ((n - nb) * wk[:, None]).ravel(), (dn * wk[:, None, None]).reshape(-1, de12_t.shape[2])
    h = cos0 - np.einsum("ij,ij->i", n, nb)
    active = (h > 0) & (w_h != 0)
    r_h = np.where(active, w_h * h, 0.0)
    J_h = np.where(active[:, None], -w_h * np.einsum("ij,ijk->ik", nb, dn), 0.0)
    return np.concatenate([r_n, r_h]), np.vstack([J_n, J_h])


def _row_columns(B):
    """Each row's nonzero columns of B (n, 3, F) as the kernels take them: ``rcols[i, :rn[i]]``."""
    nz = np.any(B != 0.0, axis=1)
    rcols = np.zeros(nz.shape, dtype=np.int64)
    for i, row in enumerate(nz):
        rcols[i, :row.sum()] = np.flatnonzero(row)
    return rcols, nz.sum(axis=1).astype(np.int64)


def _points(B, X=None):
    """The kernels' Points (a plain tuple, as the package passes them) of the basis B (n, 3, F)
    (X: zeros unless given)."""
    return tuple(K.Points(np.zeros((B.shape[0], 3)) if X is None else X, B, *_row_columns(B)))


def _prior_arrays(setup, term):
    pc = setup.prior_columns
    return tuple(K.PriorArrays(pc.tri, pc.ptr, pc.cols, pc.de, term.n_bar, *term.weights))


def solver_basis(setup):
    """The kernels' VertexBasis of the setup's free parameters."""
    return tuple(K.VertexBasis(setup.model.vertices, setup.free_basis, *setup.free_basis_columns))


def _state(fitter, seed, scale=0.3):
    setup = fitter.setup()
    rng = np.random.default_rng(seed)
    p = np.zeros(setup.basis.shape[2])
    p[setup.free] = rng.normal(0, scale, setup.free.size)
    return setup, p


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_prior_normal_equations_match_the_dense_reference_and_finite_differences(model, name):
    """The sparse prior block of H and g (per-triangle parameters) equals λ·JᵀJ and λ·Jᵀr of the
    dense Jacobian to 1e-10, and that Jacobian equals central differences of the term's own
    residuals (PriorTerm.residuals, the plain formula) to 1e-5."""
    fitter = Fitter(model, "ibug68", prior=name)
    term = fitter.setup().prior.term(name, angle_deg=30.0)  # some triangles turn past 30°: the hinge acts
    setup, p = _state(fitter, 2)
    tri = setup.free_triangles
    e1, e2 = setup.prior.edges(p)
    r, J = _dense_prior_jacobian(term, e1, e2, tri, _dense_de12(setup))
    # the residual family is the term's residuals (up to their order and zero rows)
    r_term = term.residuals(e1, e2, tri)
    assert float(r @ r) == pytest.approx(float(r_term @ r_term), rel=1e-12)
    assert np.count_nonzero(r_term) > 0
    h = 1e-6
    J_fd = np.empty((term.residuals(e1, e2, tri).size, setup.free.size))
    for k, i in enumerate(setup.free):
        e = np.zeros_like(p)
        e[i] = h
        rp, rm = term.residuals(*setup.prior.edges(p + e), tri), term.residuals(*setup.prior.edges(p - e), tri)
        J_fd[:, k] = (rp - rm) / (2 * h)
    assert np.abs(J_fd.T @ J_fd - J.T @ J).max() < 1e-5 * max(1.0, np.abs(J.T @ J).max())
    assert np.abs(J_fd.T @ r_term - J.T @ r).max() < 1e-5 * max(1.0, np.abs(J.T @ r).max())
    # the compiled normal equations: the prior part is (with λ) − (without)
    n = setup.vertex_indices.size
    lin = np.zeros((n, 2)), np.zeros((n, 2, 3)), np.zeros((n, 2, 12))
    Bv = setup.free_basis[setup.vertex_indices]
    args = (_points(Bv), np.ones((n, 2)), 12)
    pa = _prior_arrays(setup, term)
    lam = 7.0
    H1, g1, c1 = K.normal_equations(lin, *args, lam, e1, e2, pa)
    H0, g0, c0 = K.normal_equations(lin, *args, 0.0, e1, e2, pa)
    assert c1 == c0 == 2.0 * n
    np.testing.assert_allclose(H1[12:, 12:] - H0[12:, 12:], lam * (J.T @ J), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(g1[12:] - g0[12:], lam * (J.T @ r), rtol=1e-10, atol=1e-10)
    assert np.array_equal(H1[:12], H0[:12]) and np.array_equal(H1, H1.T)
    # the value: the same residuals, squared and summed over all triangles
    r_all = term.residuals(e1, e2)
    assert term.value(e1, e2) == pytest.approx(float(r_all @ r_all), rel=1e-12)


def test_triangle_columns_hold_exactly_the_nonzero_edge_derivatives(fitter):
    """Each moved triangle lists the free parameters that change its edges (6-7 on average, the tied units held, at
    most 14 for CANDIDE-3 with iBUG-68), and the dense edge derivatives are recovered from them."""
    setup = fitter.setup()
    pc = setup.prior_columns
    dense = _dense_de12(setup)  # (T_f, 6, F)
    rebuilt = np.zeros_like(dense)
    for q in range(pc.tri.size):
        cols = pc.cols[pc.ptr[q]:pc.ptr[q + 1]]
        assert np.all(np.diff(cols) > 0)
        rebuilt[q][:, cols] = pc.de[pc.ptr[q]:pc.ptr[q + 1]].T
    assert np.array_equal(rebuilt, dense)
    counts = np.diff(pc.ptr)
    assert counts.max() == 14 and 6.0 < counts.mean() < 7.5 and counts.min() >= 1


def test_landmark_normal_equations_match_the_dense_product(fitter):
    """H = JᵀJ and g = Jᵀr of J = [∂x/∂c, ∂x/∂X·B] (dense NumPy), with and without the camera
    columns; the cost is ‖x − f‖²."""
    setup, p = _state(fitter, 3, 0.05)
    vi = setup.vertex_indices
    corr = _Corr(vi.copy(), vi.copy(), np.zeros(vi.size))
    X, _ = corr.points_and_basis(setup, p)
    B = np.ascontiguousarray(setup.free_basis[vi])
    cam = ProjectiveCamera(np.array([[800.0, 0, 320, 2400], [0, -800, 240, 2000], [0, 0, 1, 10]]))
    x, Jx, Jc = cam.linearize(X)
    f = x + np.random.default_rng(4).normal(0, 2.0, x.shape)
    r = (x - f).ravel()
    term = fitter.term
    e1, e2 = setup.prior.edges(p)
    for nc in (12, 0):
        Jp = (Jx @ B).reshape(r.size, -1)
        J = np.hstack([Jc.reshape(r.size, -1)[:, :nc], Jp])
        H, g, cost = K.normal_equations((x, Jx, Jc), _points(B), f, nc, 0.0, e1, e2, _prior_arrays(setup, term))
        np.testing.assert_allclose(H, J.T @ J, rtol=1e-11, atol=1e-9 * np.abs(J.T @ J).max())
        np.testing.assert_allclose(g, J.T @ r, rtol=1e-11, atol=1e-9 * np.abs(J.T @ r).max())
        assert cost == pytest.approx(float(r @ r), rel=1e-13)


def _dense_gauss_seidel(H, g, blocks, mu):
    diag = np.diag(H)
    floor = 1e-10 * max(float(diag.max(initial=0.0)), 1e-12)
    delta, gc = np.zeros(H.shape[0]), g.copy()
    for c in blocks:
        Hb = H[np.ix_(c, c)] + np.diag(mu * diag[c] + floor)
        db = -np.linalg.lstsq(Hb, gc[c], rcond=None)[0]
        delta[c] += db
        gc += H[:, c] @ db
    return delta


def test_block_gauss_seidel_matches_the_dense_loop():
    """The compiled blocks (its own Cholesky) against block Gauss–Seidel with NumPy's solver, on a
    positive definite system and on one whose blocks are singular (the least-squares fallback);
    with one block of everything and μ = 0 it is the Gauss–Newton solution itself."""
    rng = np.random.default_rng(5)
    J = rng.normal(size=(60, 20))
    H, g = J.T @ J, J.T @ rng.normal(size=60)
    blocks = [np.arange(0, 8), np.r_[0:3, 8:14], np.r_[0:3, 14:20]]
    cols, ptr = block_columns([b[b >= 3] - 3 for b in blocks], 3)
    assert [cols[ptr[k]:ptr[k + 1]].tolist() for k in range(3)] == [b.tolist() for b in blocks]
    got = K.block_gauss_seidel(H, g, cols, ptr, 1e-2)
    np.testing.assert_allclose(got, _dense_gauss_seidel(H, g, blocks, 1e-2), rtol=1e-9, atol=1e-12)
    one = np.arange(20)
    full = K.block_gauss_seidel(H, g, one, np.array([0, 20]), 0.0)
    np.testing.assert_allclose(full, _dense_gauss_seidel(H, g, [one], 0.0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(full, -np.linalg.solve(H, g), rtol=0, atol=1e-8 * np.abs(full).max())
    # a singular block (rank 4 of 8, no damping can help with a zero diagonal): least squares
    Js = np.hstack([J[:, :4], np.zeros((60, 4))])
    Hs, gs = Js.T @ Js, Js.T @ rng.normal(size=60)
    got = K.block_gauss_seidel(Hs, gs, np.arange(8), np.array([0, 8]), 0.0)
    np.testing.assert_allclose(got, _dense_gauss_seidel(Hs, gs, [np.arange(8)], 0.0), rtol=1e-9, atol=1e-12)
    assert np.all(got[4:] == 0.0)


def test_stepped_state_and_edges_match_the_linear_formulas(fitter):
    """X + B·dp, the edges at p + dp (dense tensordot of the edge derivatives) and the prior there."""
    setup, p = _state(fitter, 6, 0.1)
    rng = np.random.default_rng(7)
    vi = setup.vertex_indices
    corr = _Corr(vi.copy(), np.roll(vi, 1), rng.uniform(0, 1, vi.size))
    X, Bfull = corr.points_and_basis(setup, p)
    B = np.ascontiguousarray(Bfull[:, :, setup.free])
    dp = rng.normal(0, 0.05, setup.free.size)
    e1, e2 = setup.prior.edges(p)
    pr = setup.prior
    np.testing.assert_allclose(e1, pr.e1_bar + np.tensordot(p, pr.de1, axes=1), rtol=0, atol=1e-14)
    np.testing.assert_allclose(e2, pr.e2_bar + np.tensordot(p, pr.de2, axes=1), rtol=0, atol=1e-14)
    term = fitter.term
    Xn, e1n, e2n, g = K.stepped_state(_points(B, X), dp, e1, e2, _prior_arrays(setup, term), True)
    p2 = p.copy()
    p2[setup.free] += dp
    np.testing.assert_allclose(Xn, X + B @ dp, rtol=0, atol=1e-13)
    e1r, e2r = pr.e1_bar + np.tensordot(p2, pr.de1, axes=1), pr.e2_bar + np.tensordot(p2, pr.de2, axes=1)
    np.testing.assert_allclose(e1n, e1r, rtol=0, atol=1e-13)
    np.testing.assert_allclose(e2n, e2r, rtol=0, atol=1e-13)
    r = term.residuals(e1r, e2r)
    assert g == pytest.approx(float(r @ r), rel=1e-11) and g > 0
    # the model points of the interpolated correspondences: (1 − t)·v̂[i0] + t·v̂[i1]
    v_hat = setup.model.vertices + setup.basis @ p
    t = corr.t[:, None]
    np.testing.assert_allclose(X, (1 - t) * v_hat[corr.i0] + t * v_hat[corr.i1], rtol=0, atol=1e-14)


def _brute_force_contour(q, x2, E, allowed):
    best, t_best = [], []
    for k in range(len(q)):
        d_min, e_min, t_min = np.inf, 0, None
        for e, (i, j) in enumerate(E):
            a, b = x2[i], x2[j]
            t = float(np.clip(np.dot(q[k] - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1))
            d = float(np.sum((q[k] - a - t * (b - a)) ** 2))
            if t_min is None:
                t_min = t  # edge 0's, kept when no edge is allowed
            if allowed[k, e] and d < d_min:
                d_min, e_min, t_min = d, e, t
        best.append(e_min)
        t_best.append(t_min)
    return np.array(best), np.array(t_best)


def test_contour_match_is_the_nearest_point_on_the_allowed_segments():
    """Against a loop over points and segments; only the moved correspondences are reported."""
    rng = np.random.default_rng(8)
    x2 = rng.uniform(0, 100, (30, 2))
    E = np.array([[i, i + 1] for i in range(29)], dtype=np.int64)
    q = rng.uniform(0, 100, (9, 2))
    allowed = rng.uniform(size=(9, 29)) < 0.6
    allowed[0] = False  # no edge allowed: the first edge, as NumPy's argmin of all-inf
    ov = np.arange(100, 130, dtype=np.int64)
    idx = np.array([3, 5, 6, 7, 8, 9, 10, 11, 12], dtype=np.int64)
    i0, i1, t = np.zeros(13, dtype=np.int64), np.zeros(13, dtype=np.int64), np.zeros(13)
    moved = K.match_contour((q, E, allowed, ov, idx), x2, (i0, i1, t))
    best, tb = _brute_force_contour(q, x2, E, allowed)
    assert best[0] == 0
    np.testing.assert_array_equal(i0[idx], ov[E[best, 0]])
    np.testing.assert_array_equal(i1[idx], ov[E[best, 1]])
    np.testing.assert_allclose(t[idx], tb, rtol=0, atol=1e-15)
    assert moved.tolist() == idx.tolist()
    assert K.match_contour((q, E, allowed, ov, idx), x2, (i0, i1, t)).size == 0  # nothing moves again


def test_outline_points_are_the_deformed_vertices(model):
    rng = np.random.default_rng(9)
    basis = np.hstack([model.S, model.A]).reshape(model.n_vertices, 3, -1)
    p = rng.normal(0, 0.1, basis.shape[2])
    p[::3] = 0.0
    ptr, cols = K.vertex_columns(basis)
    assert all(np.array_equal(cols[ptr[i]:ptr[i + 1]], np.flatnonzero(np.any(basis[i] != 0, axis=0)))
               for i in range(model.n_vertices))
    np.testing.assert_allclose(K.outline_points((model.vertices, basis, ptr, cols), p),
                               model.vertices + basis @ p,
                               rtol=0, atol=1e-14)


def _solver_at(fitter, seed):
    """A DLT-S-λ solver (dynamic contour) at the start of face ``seed`` of the bench faces."""
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
    from candidefit.fit.procedures import _start

    _, faces = benchmark_faces(fitter.model, seed + 1, 0)
    problem = fitter._problem(faces[seed], IMAGE_SIZE, None, None)
    return _start(problem, rematch=True)[0]


def test_interpolated_rows_list_exactly_their_nonzero_basis_columns(fitter):
    """interpolate_rows' per-row columns are the nonzero columns of the row's basis (the dense
    scan), increasing; a correspondence between two vertices has the union of both vertices'."""
    setup = fitter.setup()
    rng = np.random.default_rng(11)
    vi = setup.vertex_indices
    corr = _Corr(vi.copy(), np.roll(vi, 3), rng.uniform(0, 1, vi.size))
    corr.t[:5] = 0.0  # at the first vertex: the second one's columns are zero, not listed
    n, F = vi.size, setup.free.size
    X, B = np.empty((n, 3)), np.empty((n, 3, F))
    rcols, rn = np.full((n, F), -1, dtype=np.int64), np.empty(n, dtype=np.int64)
    K.interpolate_rows(np.arange(n), corr.i0, corr.i1, corr.t, solver_basis(setup), np.zeros(F),
                       (X, B, rcols, rn))
    ref_cols, ref_n = _row_columns(B)
    assert np.array_equal(rn, ref_n) and rn.max() > 6
    for i in range(n):
        assert np.array_equal(rcols[i, :rn[i]], ref_cols[i, :rn[i]])
    basis = setup.free_basis
    assert np.array_equal(rcols[0, :rn[0]], np.flatnonzero(np.any(basis[corr.i0[0]] != 0, axis=0)))
    both = np.any(basis[corr.i0[10]] != 0, axis=0) | np.any(basis[corr.i1[10]] != 0, axis=0)
    assert np.array_equal(rcols[10, :rn[10]], np.flatnonzero(both))


def test_fused_step_is_its_parts(fitter):
    """linearized_step is normal_equations, block_gauss_seidel, stepped_state and the outline at
    p + δ (outline_points) in one call; trial_step the same at another μ."""
    solver = _solver_at(fitter, 2)
    setup = solver.setup
    lin = solver.camera.linearize(solver.X)
    blocks = setup.columns(12)
    pts, pa, lam = solver.points(), solver._prior_args, solver.lam
    assert lam > 0 and solver.contour is not None
    state = K.SolverState(pts, solver.e1, solver.e2, pa, solver.p, setup.free, solver._outline)
    H, g, cost, delta, Xn, e1n, e2n, gn, outline = K.linearized_step(lin, solver.f, lam, np.zeros(0), 1e-2,
                                                                     blocks, 12, tuple(state))
    H0, g0, c0 = K.normal_equations(lin, pts, solver.f, 12, lam, solver.e1, solver.e2, pa)
    close = functools.partial(np.testing.assert_allclose, rtol=1e-12, atol=1e-12)
    close(H, H0)
    close(g, g0)
    assert cost == pytest.approx(c0, rel=1e-12)
    for mu, got in ((1e-2, (delta, Xn, e1n, e2n, gn, outline)),
                    (1e-1, K.trial_step(H, g, 1e-1, blocks, 12, tuple(state), True))):
        d0 = K.block_gauss_seidel(H, g, *blocks, mu)
        X0, e10, e20, gv0 = K.stepped_state(pts, d0[12:], solver.e1, solver.e2, pa, True)
        p0 = solver.p.copy()
        p0[setup.free] += d0[12:]
        o0 = K.outline_points(solver._outline, p0)
        for a, b in zip(got[:4] + got[5:], (d0, X0, e10, e20, o0), strict=True):
            close(a, b)
        assert got[4] == pytest.approx(gv0, rel=1e-12)
        assert got[5].shape == (setup.contour_candidates[1].size, 3)
    # the step lowers the linearised cost: gᵀδ < 0
    assert float(g @ delta) < 0


def test_fused_step_adds_the_shape_ridge_before_the_step(model):
    """With Experiment.lambda_s, linearized_step's H, g and cost are normal_equations' plus
    shape_ridge_normal_equations', and its step is the block Gauss–Seidel step of those."""
    from candidefit.fit.options import Experiment

    solver = _solver_at(Fitter(model, "ibug68", experiment=Experiment(lambda_s=1e3)), 4)
    setup = solver.setup
    assert np.count_nonzero(solver.ridge) > 5
    lin = solver.camera.linearize(solver.X)
    bcols, bptr = setup.columns(12)
    pts, pa, lam = solver.points(), solver._prior_args, solver.lam
    p = solver.p.copy()
    p[setup.free] += 0.05  # the ridge pulls the shape back to zero
    state = (pts, solver.e1, solver.e2, pa, p, setup.free, solver._outline)
    H, g, cost, delta, *_ = K.linearized_step(lin, solver.f, lam, solver.ridge, 1e-2, (bcols, bptr), 12, state)
    H0, g0, c0 = K.normal_equations(lin, pts, solver.f, 12, lam, solver.e1, solver.e2, pa)
    v = K.shape_ridge_normal_equations(H0, g0, 12, p[setup.free], solver.ridge)
    assert v > 0 and cost == pytest.approx(c0 + v, rel=1e-12)
    np.testing.assert_allclose(H, H0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(delta, K.block_gauss_seidel(H0, g0, bcols, bptr, 1e-2), rtol=1e-12, atol=1e-12)


def test_stepped_state_of_a_non_finite_step_has_no_finite_point(fitter):
    """A step with NaN/inf gives NaN model points (the solver then rejects it), as the dense
    product X + B·dp does, even in columns that move no point."""
    solver = _solver_at(fitter, 1)
    dp = np.zeros(solver.setup.free.size)
    dp[-1] = np.inf
    Xn = K.stepped_state(solver.points(), dp, solver.e1, solver.e2, solver._prior_args, False)[0]
    assert np.all(np.isnan(Xn))


def test_contour_rematch_is_the_match_and_the_moved_rows(fitter):
    """rematch_contour: match_contour, then interpolate_rows of the moved correspondences only
    (the others keep their points, basis and columns)."""
    solver = _solver_at(fitter, 3)
    setup, corr = solver.setup, solver.corr
    _, _, _, _, v_bar_o, basis_o = setup.contour_candidates
    cam = solver.camera.stepped(np.r_[0.002 * solver.camera.P.ravel()[:4], np.zeros(8)])  # move the outline
    x2 = cam.project(K.outline_points((v_bar_o, basis_o, *setup.outline_columns), solver.p))
    ref = corr.copy()
    moved_ref = K.match_contour(solver.contour, x2, (ref.i0, ref.i1, ref.t))
    assert moved_ref.size > 0
    X_before, B_before = solver.X.copy(), solver.B_free.copy()
    moved = K.rematch_contour(solver.contour, x2, (corr.i0, corr.i1, corr.t), solver_basis(setup),
                              solver.p[setup.free], solver.points())
    assert np.array_equal(moved, moved_ref)
    assert np.array_equal(corr.i0, ref.i0) and np.array_equal(corr.i1, ref.i1) and np.array_equal(corr.t, ref.t)
    Xr, Br = ref.points_and_basis(setup, solver.p)
    np.testing.assert_allclose(solver.X, Xr, rtol=0, atol=1e-13)
    np.testing.assert_allclose(solver.B_free, Br[:, :, setup.free], rtol=1e-13, atol=1e-15)
    still = np.setdiff1d(np.arange(corr.i0.size), moved)
    assert np.array_equal(solver.X[still], X_before[still]) and np.array_equal(solver.B_free[still], B_before[still])
    ref_cols, ref_n = _row_columns(solver.B_free)
    assert np.array_equal(solver.rn, ref_n)


def test_fold_measures_are_the_plain_formulas(fitter):
    """g (Eq. 9), e_flip and e_flipw (unit normals, n̂·n̄ < 0, half the cross products' norms)
    against NumPy, with folded triangles; PriorTerm.n_flipped is e_flip, the count of c·n̄ < 0."""
    setup = fitter.setup()
    prior = setup.prior
    p = np.random.default_rng(12).normal(0, 1.5, setup.basis.shape[2])
    e1, e2 = prior.edges(p)
    c = np.cross(e1, e2)
    nrm = np.linalg.norm(c, axis=1)
    n = c / nrm[:, None]
    flipped = np.einsum("ij,ij->i", n, prior.n_bar) < 0
    g, flips, flips_w = K.fold_measures(e1, e2, prior.n_bar)
    assert flips == int(flipped.sum()) == int(np.sum(np.einsum("ij,ij->i", c, prior.n_bar) < 0)) > 5
    assert g == pytest.approx(float(np.sum((n - prior.n_bar) ** 2)), rel=1e-13)
    assert flips_w == pytest.approx(0.5 * float(nrm[flipped].sum()), rel=1e-13)
    assert prior.measures(p) == (g, flips, flips_w)
    assert fitter.term.n_flipped(e1, e2) == flips


def test_projection_kernels_are_the_homogeneous_formula():
    rng = np.random.default_rng(10)
    P = rng.normal(size=(3, 4))
    P[2, 3] = 20.0
    X = rng.normal(size=(15, 3))
    q = np.c_[X, np.ones(15)] @ P.T
    x = q[:, :2] / q[:, 2:]
    np.testing.assert_allclose(GK.project_points(P, X), x, rtol=1e-14)
    xl, Jx, Jp = GK.linearize_points(P, X)
    np.testing.assert_allclose(xl, x, rtol=1e-14)
    h = 1e-6
    for k in range(3):  # ∂x/∂X by central differences
        e = np.zeros(3)
        e[k] = h
        fd = (GK.project_points(P, X + e) - GK.project_points(P, X - e)) / (2 * h)
        np.testing.assert_allclose(Jx[:, :, k], fd, rtol=1e-6, atol=1e-8)
    for k in range(12):  # ∂x/∂vec(P)
        e = np.zeros(12)
        e[k] = h
        fd = (GK.project_points(P + e.reshape(3, 4), X) - GK.project_points(P - e.reshape(3, 4), X)) / (2 * h)
        np.testing.assert_allclose(Jp[:, :, k], fd, rtol=1e-6, atol=1e-8)


def test_orthographic_pose_is_the_affine_camera_rounded_and_its_jacobian():
    """The head pose's kernel against the plain formulas: the singular values of the centred
    points, the least-squares affine camera rounded by its SVD (depth column scaled), ``t`` and
    the covariance of the residuals' Jacobian by central differences in the rotation increment."""
    from candidefit.geometry.rotations import rotation_matrix

    rng = np.random.default_rng(3)
    X = rng.normal(size=(30, 3))
    x = X @ rng.normal(size=(3, 2)) + rng.normal(0, 0.05, (30, 2)) + [300.0, 200.0]
    scales = np.array([1.0, 1.02, 0.98])
    sX, sx, Rs, sv, t, s, cov = GK.orthographic_pose(X, x, scales, 1e-6)
    Xc, xc = X - X.mean(0), x - x.mean(0)
    np.testing.assert_allclose(sX, np.linalg.svd(Xc, compute_uv=False), rtol=1e-10)
    np.testing.assert_allclose(sx, np.linalg.svd(xc, compute_uv=False), rtol=1e-10)
    M = np.linalg.lstsq(Xc, xc, rcond=None)[0].T
    for k, scale in enumerate(scales):
        U, sk, Vt = np.linalg.svd(M / [1.0, 1.0, scale], full_matrices=False)
        np.testing.assert_allclose(Rs[k, :2], U @ Vt, atol=1e-10)
        np.testing.assert_allclose(Rs[k, 2], np.cross(*(U @ Vt)), atol=1e-10)
        np.testing.assert_allclose(sv[k], sk, rtol=1e-10)
    assert s == pytest.approx(sv[0].mean(), rel=1e-14)
    np.testing.assert_allclose(t, x.mean(0) - s * Rs[0, :2] @ X.mean(0), rtol=1e-12)

    def residuals(q):  # [δ, s, t] -> the 2N residuals of s R[:2] exp([δ]x) X + t - x
        return (q[3] * X @ (rotation_matrix(q[:3]) @ Rs[0]).T[:, :2] + q[4:] - x).ravel()

    q0 = np.r_[0.0, 0.0, 0.0, s, t]
    h = 1e-6
    J = np.stack([(residuals(q0 + h * e) - residuals(q0 - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    r = residuals(q0)
    expected = (r @ r / (len(r) - 6)) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(cov, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())
    planar = GK.orthographic_pose(X * [1.0, 1.0, 0.0], x, scales, 1e-6)  # degenerate: spread only
    assert planar[0][2] < 1e-6 * planar[0][0] and np.isnan(planar[5])


def test_dlt_is_the_svd_null_vector():
    """The compiled normalised DLT against the plain one: normalise, the right singular vector of
    the smallest singular value (NumPy's SVD), denormalise, |P[2, :3]| = 1, det > 0; and it
    recovers an exact camera."""
    rng = np.random.default_rng(11)
    P_true = np.array([[700.0, 10, 320, 100], [0, -690, 240, 50], [0.01, 0.02, 1, 12]])
    X = rng.normal(size=(40, 3))
    q = np.c_[X, np.ones(40)] @ P_true.T
    x = q[:, :2] / q[:, 2:] + rng.normal(0, 0.3, (40, 2))

    def normaliser(Y):
        c = Y.mean(axis=0)
        s = np.sqrt(Y.shape[1]) / np.mean(np.linalg.norm(Y - c, axis=1))
        T = np.eye(Y.shape[1] + 1)
        T[:-1, :-1] *= s
        T[:-1, -1] = -s * c
        return T

    U, T = normaliser(X), normaliser(x)
    Xn = (np.c_[X, np.ones(40)] @ U.T)
    xn = (np.c_[x, np.ones(40)] @ T.T)[:, :2]
    A = np.vstack([np.hstack([Xn, np.zeros((40, 4)), -xn[:, :1] * Xn]),
                   np.hstack([np.zeros((40, 4)), Xn, -xn[:, 1:] * Xn])])
    P = np.linalg.solve(T, np.linalg.svd(A)[2][-1].reshape(3, 4) @ U)
    P /= np.linalg.norm(P[2, :3]) * np.sign(np.linalg.det(P[:, :3]))
    got = estimate_projective_dlt(X, x)
    np.testing.assert_allclose(got, P, rtol=1e-10, atol=1e-10 * np.abs(P).max())
    exact = estimate_projective_dlt(X, q[:, :2] / q[:, 2:])
    want = P_true / (np.linalg.norm(P_true[2, :3]) * np.sign(np.linalg.det(P_true[:, :3])))
    np.testing.assert_allclose(exact, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    A, U2, T2 = GK.dlt_system(X, x, np.ones(40), False)
    np.testing.assert_allclose(U2, U, rtol=1e-13)
    np.testing.assert_allclose(T2, T, rtol=1e-13)
    A_ref = np.vstack([np.hstack([Xn, np.zeros((40, 4)), -xn[:, :1] * Xn]),
                       np.hstack([np.zeros((40, 4)), Xn, -xn[:, 1:] * Xn])])
    np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12)
    with pytest.raises(InputError, match="unique camera"):  # all 3D points on one line
        estimate_projective_dlt(np.arange(18.0).reshape(6, 3) ** 2 * 0 + np.arange(6.0)[:, None], x[:6], validate=False)


def test_an_interruption_inside_a_kernel_call_comes_through_as_itself():
    """A signal handler raising while numba converts a call's results surfaces as SystemError
    caused by the KeyboardInterrupt; the package's kernels re-raise the interruption itself, and
    any other SystemError as it is."""
    from candidefit.util.signals import Interrupted

    class Dispatcher:
        def __init__(self, cause):
            self.cause = cause

        def py_func(self, *args):  # what functools.wraps copies
            return None

        def __call__(self, *args):
            raise SystemError("returned a result with an exception set") from self.cause

    with pytest.raises(Interrupted):
        GK.interruptible(Dispatcher(Interrupted(2)))(1, 2)
    with pytest.raises(SystemError):
        GK.interruptible(Dispatcher(ValueError("x")))(1)
    assert K.stepped_state.kernel.py_func.__name__ == "_stepped_state"


def test_interruption_in_finds_the_interrupt_through_nested_wrapping():
    from candidefit.geometry.kernels import _interruption_in
    from candidefit.util.signals import Interrupted

    inner = Interrupted(signal.SIGINT)
    wrapped = SystemError("returned a result with an exception set")
    wrapped.__cause__ = inner
    outer = SystemError("returned a result with an exception set")
    outer.__context__ = wrapped
    assert _interruption_in(outer) is inner
    assert _interruption_in(SystemError("other")) is None


# a SIGINT landing in a garbage-collection callback (hypothesis installs one) is reported as unraisable
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_signal_during_fits_surfaces_only_as_the_interrupt():
    """SIGINT at random moments of fits (compiled kernels included) reaches the caller as
    Interrupted every time, never as numba's SystemError (before the fix: 17% of the runs)."""
    import random

    from candidefit.evaluation.bench import benchmark_faces
    from candidefit.fit.fitter import Fitter
    from candidefit.util.signals import Interrupted, signals_raise

    model = load_model()
    scheme, faces = benchmark_faces(model, 10)
    fitters = [Fitter(model, scheme, method=m) for m in ("DLT-S-lambda", "A6-WP")]
    for f in fitters:
        f.fit(faces[0], image_size=(640, 480))
    rng = random.Random(0)
    previous = signal.signal(signal.SIGALRM, lambda *a: signal.raise_signal(signal.SIGINT))
    caught = []
    try:
        for _ in range(60):
            try:
                with signals_raise():
                    signal.setitimer(signal.ITIMER_REAL, rng.uniform(0.0002, 0.004))
                    for face in faces:
                        for f in fitters:
                            f.fit(face, image_size=(640, 480))
            except KeyboardInterrupt as exc:
                caught.append(type(exc))
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert caught and set(caught) == {Interrupted}


def test_shape_ridge_normal_equations_match_the_dense_reference_and_finite_differences(model, fitter):
    """The shape ridge ``Σ_j ρ_j p_j²`` (Experiment.lambda_s): its compiled normal
    equations add exactly JᵀJ and Jᵀr of the residuals ``√ρ_j p_j`` (a diagonal Jacobian,
    zero in the action columns) to H and g, its value is ‖r‖², and ``2g`` is the central
    difference of that value; the weights are the squared largest displacements of the shape units."""
    from candidefit.evaluation.synthetic import max_displacement

    setup, p = _state(fitter, 5)
    free, ks = setup.free, model.n_shape_units
    d2 = max_displacement(model.S, model.n_vertices) ** 2
    w = np.where(free < ks, setup.ridge_scale, 0.0)  # the shape ridge's weights
    np.testing.assert_array_equal(w[free >= ks], 0.0)
    np.testing.assert_allclose(w[free < ks], d2[free[free < ks]], rtol=1e-14)
    assert np.count_nonzero(w) == np.count_nonzero(free < ks) == 13
    lam_s, nc = 700.0, 12
    ridge = lam_s * w
    rng = np.random.default_rng(1)
    pf = p[free] + np.where(w > 0, rng.normal(0, 0.2, free.size), 0.0)
    N = nc + free.size
    A = rng.normal(size=(N, N))
    H0, g0 = A @ A.T, rng.normal(size=N)
    H, g = H0.copy(), g0.copy()
    v = K.shape_ridge_normal_equations(H, g, nc, pf, ridge)
    r = np.sqrt(ridge) * pf
    J = np.diag(np.sqrt(ridge))
    np.testing.assert_allclose(H[nc:, nc:] - H0[nc:, nc:], J.T @ J, rtol=0, atol=1e-10)
    np.testing.assert_allclose(g[nc:] - g0[nc:], J.T @ r, rtol=0, atol=1e-12)
    assert np.array_equal(H[:nc], H0[:nc]) and np.array_equal(g[:nc], g0[:nc])
    assert v == pytest.approx(float(r @ r), rel=1e-12) and v > 0
    h = 1e-6
    fd = np.array([(float(ridge @ (pf + h * e) ** 2) - float(ridge @ (pf - h * e) ** 2))
                   / (2 * h) for e in np.eye(free.size)])
    np.testing.assert_allclose(fd, 2.0 * (g[nc:] - g0[nc:]), rtol=1e-6, atol=1e-6)


def test_the_one_cholesky_is_numpys_with_damping_shift_and_columns():
    """cholesky_factor (the block step's and the DLT's) is NumPy's Cholesky of
    ``H[c, c] + diag(μ·H_cc + shift)`` for blocks of every remainder of four, cholesky_solve its
    solution (in place too), and a matrix that is not positive definite is refused."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(40, 30))
    H = J.T @ J
    for m in (1, 2, 5, 7, 12):
        c = np.sort(rng.choice(30, m, replace=False)).astype(np.int64)
        A = H[np.ix_(c, c)] + np.diag(0.1 * np.diag(H)[c] + 1e-3)
        L = np.full((13, 13), np.nan)  # larger than the block; only its lower triangle is used
        assert GK.cholesky_factor(H, c, 0.1, 1e-3, L)
        np.testing.assert_allclose(np.tril(L[:m, :m]), np.linalg.cholesky(A), rtol=1e-12, atol=1e-12)
        b = rng.normal(size=m)
        x = np.empty(m)
        GK.cholesky_solve(L, m, b, x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
        GK.cholesky_solve(L, m, b, b)
        np.testing.assert_array_equal(b, x)
    every = np.arange(30, dtype=np.int64)
    lowest = np.linalg.eigvalsh(H)[0]
    assert GK.cholesky_factor(H, every, 0.0, -0.5 * lowest, np.empty((30, 30)))
    assert not GK.cholesky_factor(H, every, 0.0, -1.5 * lowest, np.empty((30, 30)))
