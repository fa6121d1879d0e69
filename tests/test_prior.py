"""The topology-preserving prior (Eq. 9), its derivative, and the fold counts."""

import numpy as np
import pytest

from candidefit.prior import (TopologyPrior, e_flip, e_flipw, topology_prior, triangle_areas,
                              triangle_normals)


@pytest.fixture(scope="module")
def prior(model):
    return TopologyPrior.from_basis(model.vertices, model.triangles, np.hstack([model.S, model.A]))


def test_normals_of_a_known_triangle():
    V = np.array([[0.0, 0, 0], [2.0, 0, 0], [0.0, 1, 0]])
    T = np.array([[0, 1, 2]])
    assert np.allclose(triangle_normals(V, T), [[0, 0, 1]])
    assert triangle_areas(V, T)[0] == pytest.approx(1.0)


def test_prior_zero_at_neutral_and_batch(model, prior):
    assert prior.value(np.zeros(79)) == pytest.approx(0.0, abs=1e-24)
    rng = np.random.default_rng(0)
    P = rng.normal(0, 0.05, (4, 79))
    V = model.vertices + (P @ np.hstack([model.S, model.A]).T).reshape(4, -1, 3)
    batch = topology_prior(V, model.vertices, model.triangles)
    assert batch.shape == (4,)
    for k in range(4):
        assert batch[k] == pytest.approx(prior.value(P[k]), rel=1e-12)


def test_prior_jacobian_matches_finite_differences(prior):
    rng = np.random.default_rng(1)
    p = rng.normal(0, 0.02, 79)
    subset = np.array([0, 3, 14, 15, 20, 40, 78])
    r, J = prior.residuals_and_jacobian(p, subset)
    assert np.allclose(r, prior.residuals(p))
    h = 1e-6
    J_fd = np.empty_like(J)
    for k, i in enumerate(subset):
        e = np.zeros(79)
        e[i] = h
        J_fd[:, k] = (prior.residuals(p + e) - prior.residuals(p - e)) / (2 * h)
    assert np.max(np.abs(J - J_fd)) < 1e-6 * max(1.0, np.max(np.abs(J)))


def test_solver_prior_jacobian_matches_finite_differences(model):
    """The fitter's own per-triangle form of ∂n/∂p (M1·∂e1 + M2·∂e2)."""
    from candidefit.fitting import FitOptions, _cross, _skew, prepare
    from candidefit.landmarks import get_scheme

    setup = prepare(model, get_scheme("ibug68", model), FitOptions())
    rng = np.random.default_rng(2)
    p = rng.normal(0, 0.02, 79)
    tri = setup.free_triangles
    e1, e2 = (e[tri] for e in setup.prior.edges(p))
    c = _cross(e1, e2)
    nrm = np.linalg.norm(c, axis=1)
    n = c / nrm[:, None]
    Pn = (np.eye(3)[None] - n[:, :, None] * n[:, None, :]) / nrm[:, None, None]
    de1_t, de2_t = setup.free_de12_t[:, :3], setup.free_de12_t[:, 3:]
    J = (-Pn @ _skew(e2) @ de1_t + Pn @ _skew(e1) @ de2_t).reshape(-1, setup.free.size)
    full = setup.prior.residuals_and_jacobian(p, setup.free)[1]
    rows = (3 * tri[:, None] + np.arange(3)).ravel()
    assert np.allclose(J, full[rows], atol=1e-12)


def test_e_flip_counts_exactly():
    V = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0], [1.0, 1, 0]])
    T = np.array([[0, 1, 2], [1, 3, 2]])
    assert e_flip(V, V, T) == 0
    W = V.copy()
    W[3] = [0.2, 0.2, 0.0]  # folds the second triangle over the first
    assert e_flip(W, V, T) == 1
    assert e_flipw(W, V, T) == pytest.approx(triangle_areas(W, T)[1])
    # a triangle turned by less than 90 degrees is not flipped
    U = V.copy()
    U[3, 2] = 5.0
    assert e_flip(U, V, T) == 0


def test_measures_agree_with_functions(model, prior):
    rng = np.random.default_rng(3)
    p = rng.normal(0, 0.3, 79)
    v = model.vertices + (np.hstack([model.S, model.A]) @ p).reshape(-1, 3)
    g, ef, efw = prior.measures(p)
    assert ef == e_flip(v, model.vertices, model.triangles) and ef > 0
    assert efw == pytest.approx(e_flipw(v, model.vertices, model.triangles))
    assert g == pytest.approx(topology_prior(v, model.vertices, model.triangles))
