"""The action preference ``λ_a·Σ_j (d_j·a_j)²`` (Experiment.lambda_a, issue 22's research setting:
docs/research/unit_semantics.md, "A preference prior (measured)")."""

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.fitter import Fitter, Fitters, effective_lambda
from candidefit.fit.options import Experiment


def _d2(model):
    from candidefit.evaluation.synthetic import max_displacement

    return max_displacement(model.basis, model.n_vertices) ** 2


def _problem(model, experiment, k=2):
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces

    fitter = Fitter(model, "ibug68", experiment=experiment)
    _, fs = benchmark_faces(model, 3, 0)
    return fitter, fs[k], fitter._problem(fs[k], IMAGE_SIZE, None, None)


def _lam(f, lam):
    """``λ`` as the fit weights it: scaled by the size of the face's given (finite) points."""
    return effective_lambda(f[np.isfinite(f).all(axis=1)], lam)


def _fap_weights(model, pb, lam):
    ks, free = model.n_shape_units, pb.setup.free
    is_fap = np.array([j >= ks and model.animation_unit_ids[j - ks].startswith("FAP") for j in free])
    return np.where(is_fap, lam * _d2(model)[free], 0.0), is_fap


def test_weights_are_lambda_times_squared_displacements_on_the_faps(model):
    """Problem.ridge_weights() = λ_a (effective: face size) · d_j² on the free FAP units, 0 on the
    shape and the AUVs, for the problem's setup (also the shape-free setup of the standard errors);
    with λ_s too the ridge is the sum of both ridges."""
    from dataclasses import replace

    fitter, f, pb = _problem(model, Experiment(lambda_a=100.0))
    want, is_fap = _fap_weights(model, pb, _lam(f, 100.0))
    np.testing.assert_allclose(pb.ridge_weights(), want, rtol=1e-13)
    assert np.count_nonzero(want) == np.count_nonzero(is_fap) > 20
    held = replace(pb, setup=fitter.setup(True))  # the tracking's held shape
    assert held.setup.free.size < pb.setup.free.size
    np.testing.assert_allclose(held.ridge_weights(), _fap_weights(model, held, _lam(f, 100.0))[0], rtol=1e-13)
    _, _, both = _problem(model, Experiment(lambda_a=100.0, lambda_s=50.0))
    shape = np.where(both.setup.free < model.n_shape_units, both.setup.ridge_scale, 0.0)
    np.testing.assert_allclose(both.ridge_weights(), want + both.lambda_s * shape, rtol=1e-13)
    _, _, pb0 = _problem(model, None)
    assert pb0.lambda_a == 0.0 and pb0.ridge_weights() is None


def test_chosen_units_only(model):
    """``lambda_a_units`` names the penalised units; an id the model lacks or a bare string is refused."""
    ks = model.n_shape_units
    _, _, pb = _problem(model, Experiment(lambda_a=10.0, lambda_a_units=("AUV7", "FAP3")))
    free = pb.setup.free
    named = [model.animation_unit_ids[j - ks] for j in free[pb.ridge_weights() > 0]]
    assert named == ["FAP3"]  # AUV7 is tied (held at 0, not free) on ibug68
    with pytest.raises(InputError, match="lambda_a_units: AUV99 not an action unit") as e:
        Fitter(model, "ibug68", experiment=Experiment(lambda_a=1.0, lambda_a_units=("AUV99",)))
    assert e.value.param == "lambda_a_units"
    with pytest.raises(InputError, match="lambda_a_units must be a tuple") as e:
        Experiment(lambda_a_units="FAP19").validated()  # type: ignore[arg-type]
    with pytest.raises(InputError, match="lambda_a must be a number") as e:
        Experiment(lambda_a=-1.0).validated()
    assert e.value.param == "lambda_a"


def test_penalty_value_and_gradient_are_the_formula(model):
    """At the fit's solution the solver's ridge value is λ_a·Σ_FAP (d_j·a_j)² (residuals √λ_a·d_j·a_j);
    the compiled normal equations add ρ_j = λ_a·d_j² to H's diagonal and a g whose double is the
    central finite difference of that value."""
    from candidefit.evaluation.bench import IMAGE_SIZE
    from candidefit.fit import kernels as K
    from candidefit.fit.procedures import _start

    ks = model.n_shape_units
    fitter, f, pb = _problem(model, Experiment(lambda_a=300.0))
    solver = _start(pb, rematch=True)[0]
    rho = solver.ridge
    free = solver.setup.free
    a = fitter.fit(f, IMAGE_SIZE).parameters.a
    fap = np.array([u.startswith("FAP") for u in model.animation_unit_ids])
    pf = np.r_[np.zeros(ks), a][free]
    d = np.sqrt(_d2(model))[ks:]
    want = _lam(f, 300.0) * float(np.sum((d * a)[fap] ** 2))
    assert want > 0 and solver.ridge_value(pf) == pytest.approx(want, rel=1e-12)
    N = 12 + free.size
    H, g = np.zeros((N, N)), np.zeros(N)
    v = K.shape_ridge_normal_equations(H, g, 12, pf, rho)
    assert v == pytest.approx(want, rel=1e-12)
    np.testing.assert_allclose(np.diag(H)[12:], rho, rtol=1e-14)
    h = 1e-6
    fd = np.array([(solver.ridge_value(pf + h * e) - solver.ridge_value(pf - h * e)) / (2 * h)
                   for e in np.eye(free.size)])
    np.testing.assert_allclose(fd, 2.0 * g[12:], rtol=1e-6, atol=1e-6)


def test_preference_moves_motion_off_the_faps_and_zero_is_the_default(model):
    """A larger λ_a gives a smaller Σ_FAP (d_j·a_j)² on the same face; λ_a = 0 fits exactly as no
    experiment; Fitters(experiment=...) hands its settings to the Fitters that name none."""
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces

    _, fs = benchmark_faces(model, 2, 0, noise_px=2.0)
    fap = np.array([u.startswith("FAP") for u in model.animation_unit_ids])
    d = np.sqrt(_d2(model))[model.n_shape_units:]
    pen = []
    for lam in (0.0, 1e3, 1e5):
        r = Fitter(model, "ibug68", experiment=Experiment(lambda_a=lam)).fit(fs[1], IMAGE_SIZE)
        pen.append(float(np.sum((d * r.parameters.a)[fap] ** 2)))
    assert pen[0] > pen[1] > pen[2], pen
    base = Fitter(model, "ibug68").fit(fs[1], IMAGE_SIZE)
    zero = Fitter(model, "ibug68", experiment=Experiment(lambda_a=0.0)).fit(fs[1], IMAGE_SIZE)
    np.testing.assert_array_equal(zero.parameters.a, base.parameters.a)
    held = Fitter(model, "ibug68", experiment=Experiment(lambda_a=1e3)).fit(fs[1], IMAGE_SIZE,
                                                                           fixed_shape=np.zeros(model.n_shape_units))
    assert np.isfinite(held.parameters.standard_errors["AUV6"])  # the SE's shape-free setup has its own ridge
    fitters = Fitters(model, Experiment(lambda_a=1e3))
    assert fitters.get("ibug68").experiment.lambda_a == 1e3
    assert fitters.get("ibug68", experiment=Experiment()).experiment.lambda_a == 0.0
