"""The topology-preserving prior (Eq. 9), its derivative, and the fold counts."""

import numpy as np
import pytest

from candidefit.fit.options import Experiment
from candidefit.fit.prior import (
    PRIORS,
    TopologyPrior,
    e_flip,
    e_flipw,
    topology_prior,
    triangle_areas,
    triangle_normals,
)


def _term(name, v_bar, triangles, **params):
    """The prior term ``name`` of the neutral mesh ``v_bar``, ``triangles``."""
    return TopologyPrior.from_basis(v_bar, triangles, np.zeros((v_bar.size, 1))).term(name, **params)


@pytest.fixture(scope="module")
def prior(model):
    return TopologyPrior.from_basis(model.vertices, model.triangles, np.hstack([model.S, model.A]))


def test_normals_of_a_known_triangle():
    V = np.array([[0.0, 0, 0], [2.0, 0, 0], [0.0, 1, 0]])
    T = np.array([[0, 1, 2]])
    assert np.allclose(triangle_normals(V, T), [[0, 0, 1]])
    assert triangle_areas(V, T)[0] == pytest.approx(1.0)


def test_prior_zero_at_neutral_and_batch(model, prior):
    assert prior.measures(np.zeros(79))[0] == pytest.approx(0.0, abs=1e-24)
    rng = np.random.default_rng(0)
    P = rng.normal(0, 0.05, (4, 79))
    V = model.vertices + (P @ np.hstack([model.S, model.A]).T).reshape(4, -1, 3)
    batch = topology_prior(V, model.vertices, model.triangles)
    assert batch.shape == (4,)
    for k in range(4):
        assert batch[k] == pytest.approx(prior.measures(P[k])[0], rel=1e-12)


def _normal_equations(solver):
    """``H, g`` of a solver's current state without the camera columns (the compiled kernel with
    the solver's own arrays, as its iterations call it)."""
    from candidefit.fit.kernels import normal_equations

    x, Jx, Jc = solver.camera.linearize(solver.X)
    H, g, _ = normal_equations((x, Jx, Jc), solver.points(), solver.f, 0, solver.lam, solver.e1, solver.e2,
                               solver._prior_args)
    return H, g


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_solver_prior_block_is_the_finite_difference_jacobian(model, name):
    """The solver's prior block of JᵀJ and Jᵀr (the compiled normal equations, of the term a
    Fitter builds) is λ·JᵀJ and λ·Jᵀr of central differences of the term's residuals over the
    triangles the free parameters move (tests/test_kernels.py holds the dense analytic check)."""
    from candidefit import geometry as cams
    from candidefit.fit.contour import _Corr
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.solver import _Solver

    fitter = Fitter(model, "ibug68", prior=name)
    setup = fitter.setup()
    own = _term(name, model.vertices, model.triangles).weights  # the term of that name
    assert fitter.term.name == name and np.allclose(fitter.term.weights[0], own[0], rtol=1e-12)
    assert fitter.term.weights[1:] == own[1:]
    term = setup.prior.term(name, angle_deg=30.0)
    rng = np.random.default_rng(2)
    # large enough that some triangles turn past 30 degrees (the hinge is active)
    p = rng.normal(0, 0.3, 79)
    tri = setup.free_triangles
    e1, e2 = setup.prior.edges(p)
    r = term.residuals(e1, e2, tri)
    assert np.any(r != 0)
    h = 1e-6
    J = np.empty((r.size, setup.free.size))
    for k, i in enumerate(setup.free):
        e = np.zeros(79)
        e[i] = h
        rp, rm = term.residuals(*setup.prior.edges(p + e), tri), term.residuals(*setup.prior.edges(p - e), tri)
        J[:, k] = (rp - rm) / (2 * h)
    vi = setup.vertex_indices
    corr = _Corr(vi.copy(), vi.copy(), np.zeros(vi.size))
    X = corr.points_and_basis(setup, p)[0]
    f = X[:, :2] * 100.0 + 300.0
    lam = 7.0
    with_prior = _Solver(setup, f, lam, corr, cams.WeakPerspectiveCamera(np.zeros(3), 100.0, [300, 300]), p, term)
    without = _Solver(setup, f, 0.0, corr, with_prior.camera, p, term)
    H1, g1 = _normal_equations(with_prior)
    H0, g0 = _normal_equations(without)
    scale = max(1.0, float(np.abs(J.T @ J).max()))
    assert np.abs((H1 - H0) - lam * (J.T @ J)).max() < 1e-5 * lam * scale
    assert np.abs((g1 - g0) - lam * (J.T @ r)).max() < 1e-5 * lam * scale
    assert with_prior.cost() - without.cost() == pytest.approx(lam * term.value(e1, e2), rel=1e-12)


def test_normals_term_is_eq9(model, prior):
    term = _term("normals", model.vertices, model.triangles)
    p = np.random.default_rng(4).normal(0, 0.1, 79)
    assert term.value(*prior.edges(p)) == pytest.approx(prior.measures(p)[0], rel=1e-12)
    assert term.n_flipped(*prior.edges(p)) == prior.measures(p)[1]


def test_turn_hinge_is_zero_below_its_angle_and_quadratic_past_it():
    V = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    T = np.array([[0, 1, 2]])
    term = _term("turn-hinge", V, T, angle_deg=60.0)
    e1 = np.array([[1.0, 0, 0]])

    def tilted(deg):  # the triangle rotated about its x edge by deg degrees
        a = np.radians(deg)
        return np.array([[0.0, np.cos(a), np.sin(a)]])

    assert term.value(e1, tilted(59.0)) == 0.0
    assert term.value(e1, tilted(90.0)) == pytest.approx(0.25)  # (cos 60 - cos 90)^2
    assert term.value(e1, tilted(120.0)) == pytest.approx(1.0)
    assert term.n_flipped(e1, tilted(89.0)) == 0 and term.n_flipped(e1, tilted(91.0)) == 1


def test_area_normals_weights_average_one(model):
    term = _term("area-normals", model.vertices, model.triangles)
    assert np.mean(term.weights[0] ** 2) == pytest.approx(1.0)
    assert term.value(*TopologyPrior.from_basis(model.vertices, model.triangles,
                                                np.hstack([model.S, model.A])).edges(np.zeros(79))) \
        == pytest.approx(0.0, abs=1e-24)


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


@pytest.fixture(scope="module")
def noisy_faces(model):
    from candidefit.evaluation.synthetic import SyntheticConfig, generate_faces
    from candidefit.fit.schemes import get_scheme

    scheme = get_scheme("ibug68", model)
    return scheme, generate_faces(model, scheme, 4, seed=11, config=SyntheticConfig(jaw="vertices"))


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_every_prior_fits_with_a_cost_that_never_increases(model, noisy_faces, name):
    from candidefit.fit.fitting import fit_landmarks

    scheme, faces = noisy_faces
    lam = {"turn-hinge": 300.0}.get(name, 10.0)
    for f in faces:
        r = fit_landmarks(f.landmarks, scheme, model, image_size=f.image_size, contour="fixed", prior=name,
                          lambda_t=lam, experiment=Experiment(untied_units=True))  # the synthetic faces move every unit
        h = np.array(r.diagnostics.cost_history)
        assert np.all(np.diff(h) <= 1e-9 * h[:-1])
        assert r.diagnostics.mse_px2 < 4.0  # noise floor about 2 px²
        if name in ("normals", "normals-hinge"):
            assert r.diagnostics.e_flip == 0


def _fit(f, scheme, model, experiment=None, image_size=None, **options):
    """One fit with the evaluation's research settings (``Experiment``) beside the options."""
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.options import Experiment

    return Fitter(model, scheme, experiment=Experiment(**(experiment or {})), **options).fit(f, image_size=image_size)


def test_lambda_continuation_relaxes_the_weight_only_while_fold_free(model, noisy_faces):
    """Experiment.lambda_floor: the weight a continuation ends at is the start weight divided by
    a power of 3 (LAMBDA_RELAX_FACTOR) or the floor, fold-free, with a closer landmark fit when
    relaxed; a floor at the start weight is the plain fit."""
    from candidefit.fit.fitting import effective_lambda
    from candidefit.fit.procedures import LAMBDA_RELAX_FACTOR

    assert LAMBDA_RELAX_FACTOR == 3.0
    scheme, faces = noisy_faces
    steps = set()
    for f in faces:
        kw = dict(image_size=f.image_size, contour="fixed", lambda_t=30.0)
        fixed = _fit(f.landmarks, scheme, model, **kw)
        # a floor this low is not reached: the continuation stops at its last fold-free weight
        cont = _fit(f.landmarks, scheme, model, {"lambda_floor": 0.01}, **kw)
        start = effective_lambda(f.landmarks[scheme.point_indices], 30.0)
        lam = cont.diagnostics.lambda_t_effective
        k = np.log(start / lam) / np.log(3.0)
        assert cont.diagnostics.e_flip == 0 and start * 0.01 / 30.0 < lam <= start * (1.0 + 1e-9)
        assert abs(k - round(k)) < 1e-6
        steps.add(round(k))
        if lam < start * (1.0 - 1e-9):  # relaxed: the landmarks fit closer
            assert cont.diagnostics.mse_px2 < fixed.diagnostics.mse_px2
        same = _fit(f.landmarks, scheme, model, {"lambda_floor": 30.0}, **kw)
        assert same.diagnostics.mse_px2 == fixed.diagnostics.mse_px2
        assert same.diagnostics.lambda_t_effective == fixed.diagnostics.lambda_t_effective
    assert len(steps) >= 2  # the continuations stopped after different numbers of steps


@pytest.mark.parametrize("field, value", [("hinge_weight", -1.0), ("lambda_floor", float("nan")),
                                          ("lambda_floor", -1.0), ("lambda_s", "1")])
def test_bad_research_settings_refused(model, field, value):
    from candidefit.errors import InputError
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.options import Experiment

    with pytest.raises(InputError, match=field) as e:
        Fitter(model, "ibug68", experiment=Experiment(**{field: value}))
    assert e.value.param == field


def test_shape_ridge_shrinks_the_shape_and_is_part_of_the_cost(model, noisy_faces):
    """Experiment.lambda_s: a larger ridge weight gives a smaller ``Σ_j (d_j s_j)²`` and a larger
    landmark error, the cost never increases and ends at landmarks + λ_t·g + λ_s·Σ(d_j s_j)² of the
    returned fit; a method without prior ignores it (the same fit, bit for bit)."""
    from candidefit.evaluation.synthetic import max_displacement
    from candidefit.fit.fitting import effective_lambda

    scheme, faces = noisy_faces
    d = max_displacement(model.S, model.n_vertices)
    for f in faces[:2]:
        kw = dict(image_size=f.image_size, contour="fixed", prior="normals", lambda_t=10.0)
        fits = [_fit(f.landmarks, scheme, model, {"lambda_s": ls}, **kw) for ls in (0.0, 1e3, 1e4, 1e5)]
        size = [float(np.sum((r.parameters.s * d) ** 2)) for r in fits]
        assert size[0] > size[1] > size[2] > size[3] and size[3] < 0.2 * size[0]
        assert fits[3].diagnostics.mse_px2 > fits[0].diagnostics.mse_px2
        for ls, r in zip((0.0, 1e3, 1e4, 1e5), fits, strict=True):
            h = np.array(r.diagnostics.cost_history)
            assert np.all(np.diff(h) <= 1e-9 * h[:-1])
            pts = f.landmarks[scheme.point_indices]
            lam_s = effective_lambda(pts, ls)
            want = (r.diagnostics.mse_px2 * len(pts) + effective_lambda(pts, 10.0) * r.diagnostics.prior
                    + lam_s * float(np.sum((r.parameters.s * d) ** 2)))
            assert h[-1] == pytest.approx(want, rel=1e-9) or min(h) == pytest.approx(want, rel=1e-9)
        plain = _fit(f.landmarks, scheme, model, image_size=f.image_size, method="DLT-S")
        ridged = _fit(f.landmarks, scheme, model, {"lambda_s": 1e5}, image_size=f.image_size, method="DLT-S")
        assert np.array_equal(plain.parameters.s, ridged.parameters.s)
        assert plain.diagnostics.mse_px2 == ridged.diagnostics.mse_px2


@pytest.mark.parametrize("value", [-1.0, float("nan"), 2e6, "1", True])
def test_bad_lambda_s_refused(model, value):
    from candidefit.errors import InputError
    from candidefit.fit.options import Experiment

    with pytest.raises(InputError, match="lambda_s") as e:
        Experiment(lambda_s=value).validated()
    assert e.value.param == "lambda_s"
