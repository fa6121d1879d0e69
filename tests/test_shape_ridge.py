"""The shape ridge ``λ_s·Σ_j (d_j·s_j)²`` (Experiment.lambda_s, the prior study's research setting)."""

import numpy as np
import pytest

from candidefit.fit.fitter import Fitter
from candidefit.fit.options import Experiment


def _d2(model):
    from candidefit.evaluation.synthetic import max_displacement

    return max_displacement(model.S, model.n_vertices) ** 2


def test_setup_weights_are_the_squared_displacements(model):
    """FitSetup.ridge_scale = d_j² of the free parameters (the shape ridge's weights on the shape units)."""
    ks = model.n_shape_units
    setup = Fitter(model, "muct68").setup()
    free = setup.free
    np.testing.assert_allclose(setup.ridge_scale[free < ks], _d2(model)[free[free < ks]], rtol=1e-14)
    assert setup.ridge_scale.shape == free.shape and (setup.ridge_scale > 0).all()  # (0 off the shape: below)


def test_solver_ridge_is_its_finite_difference_gradient(model):
    """The solver's ridge ρ_j = λ_s·d_j² (effective λ_s): its value is Σ ρ_j p_j², the compiled
    normal equations add ρ_j to H's diagonal (JᵀJ of the residuals √ρ_j·p_j) and a g whose double
    is the central difference of the solver's ridge value."""
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
    from candidefit.fit import kernels as K
    from candidefit.fit.procedures import _start

    ks = model.n_shape_units
    fitter = Fitter(model, "ibug68", experiment=Experiment(lambda_s=800.0))
    _, fs = benchmark_faces(model, 3, 0)
    problem = fitter._problem(fs[2], IMAGE_SIZE, None, None)
    solver = _start(problem, rematch=True)[0]
    rho = solver.ridge
    free = solver.setup.free
    want = np.where(free < ks, problem.lambda_s * _d2(model)[np.minimum(free, ks - 1)], 0.0)
    np.testing.assert_allclose(rho, want, rtol=1e-13)
    assert np.count_nonzero(rho) == np.count_nonzero(free < ks) > 0
    pf = np.random.default_rng(3).normal(0, 0.1, free.size)
    N = 12 + free.size
    H, g = np.zeros((N, N)), np.zeros(N)
    v = K.shape_ridge_normal_equations(H, g, 12, pf, rho)
    assert v == pytest.approx(solver.ridge_value(pf), rel=1e-14) == pytest.approx(float(np.sum(rho * pf ** 2)))
    np.testing.assert_allclose(np.diag(H)[12:], rho, rtol=1e-14)
    h = 1e-6
    fd = np.array([(solver.ridge_value(pf + h * e) - solver.ridge_value(pf - h * e)) / (2 * h)
                   for e in np.eye(free.size)])
    np.testing.assert_allclose(fd, 2.0 * g[12:], rtol=1e-6, atol=1e-7)
