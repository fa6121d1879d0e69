"""The shape ridge's per-unit weights (FitOptions.shape_ridge, candidefit.fit.ridge)."""

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.fitter import Fitter
from candidefit.fit.ridge import OBSERVABILITY_FLOOR, shape_observability, unit_multipliers


@pytest.fixture(scope="module")
def faces(model):
    from candidefit.evaluation.synthetic import SyntheticConfig, generate_faces
    from candidefit.fit.schemes import get_scheme

    scheme = get_scheme("ibug68", model)
    return scheme, generate_faces(model, scheme, 2, seed=5, config=SyntheticConfig(jaw="vertices"))


def _d2(model):
    from candidefit.evaluation.synthetic import max_displacement

    return max_displacement(model.S, model.n_vertices) ** 2


def test_observability_is_one_minus_the_largest_squared_correlation_with_an_action_unit(model):
    """o_j = 1 − max_k corr(S_I[:, j], A_I[:, k])² with np.corrcoef over the estimable action
    units' rows of the feature-point vertices (the subsets' correlation); the multipliers are
    1/max(o_j, floor), geometric mean 1 over the estimated shape units."""
    setup = Fitter(model, "muct68").setup()
    ks = model.n_shape_units
    est_a = setup.free[setup.free >= ks] - ks
    S_I, A_I = setup.scheme.pair_rows(model.S), setup.scheme.pair_rows(model.A)[:, est_a]
    o = shape_observability(S_I, A_I)
    for j in range(ks):
        if not np.any(S_I[:, j]):
            assert np.isnan(o[j])  # "Cheeks z" moves no feature point of muct68
            continue
        r = max(np.corrcoef(S_I[:, j], A_I[:, k])[0, 1] ** 2 for k in range(A_I.shape[1]) if np.ptp(A_I[:, k]) > 0)
        assert o[j] == pytest.approx(1.0 - r, abs=1e-12)
    assert np.isnan(o).sum() == 1 and np.nanmin(o) < 1e-3 and np.nanmax(o) > 0.99
    m = unit_multipliers("observability", S_I, A_I)
    ok = np.isfinite(o)
    want = 1.0 / np.maximum(o[ok], OBSERVABILITY_FLOOR)
    np.testing.assert_allclose(m[ok], want / np.exp(np.mean(np.log(want))), rtol=1e-12)
    assert np.mean(np.log(m[ok])) == pytest.approx(0.0, abs=1e-12) and m[~ok] == 1.0
    # no action unit at all: every unit that moves a feature point is fully observable
    assert np.array_equal(shape_observability(S_I, A_I[:, :0])[ok], np.ones(ok.sum()))


@pytest.mark.parametrize("shape_ridge", ["uniform", "observability", "given"])
def test_setup_weights_are_the_multipliers_times_the_squared_displacements(model, shape_ridge):
    """FitSetup.shape_ridge_weights = m_j·d_j² on the free shape parameters, 0 on the action
    parameters; weights of all ones are the uniform ridge to the last bit."""
    ks = model.n_shape_units
    value = tuple(np.linspace(0.0, 2.6, ks)) if shape_ridge == "given" else shape_ridge
    setup = Fitter(model, "muct68", shape_ridge=value).setup()
    free = setup.free
    ks_free = free[free < ks]
    ests = np.flatnonzero(free >= ks)
    est_a = free[ests] - ks
    m = unit_multipliers(value, setup.scheme.pair_rows(model.S),
                         setup.scheme.pair_rows(model.A)[:, est_a])
    if shape_ridge == "given":
        assert np.array_equal(m, np.asarray(value))
    w = setup.shape_ridge_weights
    np.testing.assert_allclose(w[free < ks], m[ks_free] * _d2(model)[ks_free], rtol=1e-14)
    assert np.array_equal(w[ests], np.zeros(ests.size))
    if shape_ridge == "uniform":
        ones = Fitter(model, "muct68", shape_ridge=[1.0] * ks).setup().shape_ridge_weights
        assert np.array_equal(ones, w)


def test_solver_ridge_with_per_unit_weights_is_its_finite_difference_gradient(model):
    """The solver's ridge ρ_j = λ_s·m_j·d_j² (effective λ_s): its value is Σ ρ_j p_j², the compiled
    normal equations add ρ_j to H's diagonal (JᵀJ of the residuals √ρ_j·p_j) and a g whose double
    is the central difference of the solver's ridge value."""
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
    from candidefit.fit import kernels as K
    from candidefit.fit.procedures import _start

    ks = model.n_shape_units
    mult = np.arange(ks, dtype=float) % 4  # zeros on some units
    fitter = Fitter(model, "ibug68", lambda_s=800.0, shape_ridge=mult)
    _, fs = benchmark_faces(model, 3, 0)
    _, posed = fitter._problem(fs[2], IMAGE_SIZE, None, None)
    solver = _start(posed.problem, rematch=True)[0]
    setup = solver.setup
    rho, target = solver.ridge
    lam_s = posed.problem.lambda_s
    free = setup.free
    want = np.where(free < ks, lam_s * mult[np.minimum(free, ks - 1)] * _d2(model)[np.minimum(free, ks - 1)], 0.0)
    np.testing.assert_allclose(rho, want, rtol=1e-13)
    assert np.count_nonzero(rho) == np.count_nonzero(want) < np.count_nonzero(free < ks)
    rng = np.random.default_rng(3)
    pf = rng.normal(0, 0.1, free.size)
    N = 12 + free.size
    H, g = np.zeros((N, N)), np.zeros(N)
    v = K.shape_ridge_normal_equations(H, g, 12, pf, rho, target)
    assert v == pytest.approx(solver.ridge_value(pf), rel=1e-14) == pytest.approx(float(np.sum(rho * pf ** 2)))
    np.testing.assert_allclose(np.diag(H)[12:], rho, rtol=1e-14)
    h = 1e-6
    fd = np.array([(solver.ridge_value(pf + h * e) - solver.ridge_value(pf - h * e)) / (2 * h)
                   for e in np.eye(free.size)])
    np.testing.assert_allclose(fd, 2.0 * g[12:], rtol=1e-6, atol=1e-7)


def test_a_unit_weighted_alone_shrinks_more_and_the_cost_holds_the_weighted_ridge(model, faces):
    """A ridge on one unit only shrinks that unit more than the uniform ridge of the same λ_s
    leaves it, and leaves the others freer; the final cost is landmarks + λ_t·g + λ_s·Σ m_j (d_j s_j)²;
    explicit weights of one give the uniform fit bit for bit."""
    from candidefit.fit.fitting import effective_lambda, fit_landmarks

    scheme, fs = faces
    d2 = _d2(model)
    ks = model.n_shape_units
    j = model.shape_unit_names.index("Mouth width")
    only = np.zeros(ks)
    only[j] = ks
    for f in fs:
        kw = dict(image_size=f.image_size, contour="fixed", lambda_t=10.0, lambda_s=3e3)
        free = fit_landmarks(f.landmarks, scheme, model, **dict(kw, lambda_s=0.0))
        uni = fit_landmarks(f.landmarks, scheme, model, **kw)
        one = fit_landmarks(f.landmarks, scheme, model, shape_ridge=only, **kw)
        ones = fit_landmarks(f.landmarks, scheme, model, shape_ridge=(1,) * ks, **kw)
        assert np.array_equal(ones.parameters.s, uni.parameters.s)
        assert ones.diagnostics.mse_px2 == uni.diagnostics.mse_px2
        assert abs(one.parameters.s[j]) < abs(uni.parameters.s[j]) < abs(free.parameters.s[j])
        others = np.arange(ks) != j
        assert np.sum(d2[others] * one.parameters.s[others] ** 2) > np.sum(d2[others] * uni.parameters.s[others] ** 2)
        pts = f.landmarks[scheme.point_indices]
        h = np.array(one.diagnostics.cost_history)
        assert np.all(np.diff(h) <= 1e-9 * h[:-1])
        want = (one.diagnostics.mse_px2 * len(pts) + effective_lambda(pts, 10.0) * one.diagnostics.prior
                + effective_lambda(pts, 3e3) * float(np.sum(only * d2 * one.parameters.s ** 2)))
        assert h[-1] == pytest.approx(want, rel=1e-9) or min(h) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("value", ["ridge", "", True, 1.0, [], [[1.0] * 14], [1.0] * 13 + [-1.0],
                                   [1.0] * 13 + [float("nan")], [1.0] * 13 + [float("inf")], [True] * 14,
                                   ["1"] * 14, [1.0] * 13, [1.0] * 15])
def test_bad_shape_ridge_refused(model, faces, value):
    """A bad shape_ridge: one InputError naming it (the count of weights is checked against the
    model's 14 shape units where the fit is prepared)."""
    from candidefit.fit.fitting import fit_landmarks

    scheme, fs = faces
    with pytest.raises(InputError, match="shape_ridge") as e:
        fit_landmarks(fs[0].landmarks, scheme, model, image_size=fs[0].image_size, lambda_s=10.0, shape_ridge=value)
    assert e.value.param == "shape_ridge"


def test_muct_between_subject_weights_are_one_positive_weight_per_unit(model):
    """MUCT_BETWEEN_SUBJECT_WEIGHTS: one positive weight per CANDIDE-3 shape unit, geometric mean 1
    over the 13 units muct68 estimates (to their 4 digits), 1 for the unit it does not ("Cheeks z"),
    the two small eye units weighted most; a Fitter takes them as they are."""
    from candidefit.fit.ridge import MUCT_BETWEEN_SUBJECT_WEIGHTS as W

    names = model.shape_unit_names
    m = np.asarray(W)
    assert m.shape == (model.n_shape_units,) and np.all(m > 0)
    setup = Fitter(model, "muct68", shape_ridge=W).setup()
    est = setup.free[setup.free < model.n_shape_units]
    assert [names[j] for j in range(len(names)) if j not in est] == ["Cheeks z"] and m[names.index("Cheeks z")] == 1
    assert np.exp(np.mean(np.log(m[est]))) == pytest.approx(1.0, abs=2e-3)
    assert {names[j] for j in np.argsort(m)[-2:]} == {"Eyes, width", "Eyes, height"}
    np.testing.assert_allclose(setup.shape_ridge_weights[setup.free < model.n_shape_units], m[est] * _d2(model)[est],
                               rtol=1e-14)
