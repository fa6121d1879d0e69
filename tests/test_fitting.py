"""The estimator: recovery of known parameters, the reference methods, bad input."""

import json

import numpy as np
import pytest

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit import checks
from candidefit.fit import setup as fit_setup
from candidefit.fit.fitter import Fitter
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import METHODS, Experiment, FitOptions
from candidefit.fit.prior import e_flip
from candidefit.fit.schemes import get_scheme
from candidefit.fit.setup import prepare

POSE = (25.0, -12.0, 8.0)  # yaw, pitch, roll: clearly non-frontal
F_PX = 1000.0
SIZE = (640, 480)


def _true_face(model, seed=0, n_active=6, amp_a=0.08, amp_s=0.05):
    """A face with a few active units and no folded triangle, seen by a pinhole camera."""
    rng = np.random.default_rng(seed)
    mxa = np.linalg.norm(model.A.reshape(model.n_vertices, 3, -1), axis=1).max(0)
    mxs = np.linalg.norm(model.S.reshape(model.n_vertices, 3, -1), axis=1).max(0)
    while True:
        s = rng.uniform(-1, 1, 14) * amp_s / mxs
        a = np.zeros(65)
        k = rng.choice(65, n_active, replace=False)
        a[k] = rng.uniform(-1, 1, n_active) * amp_a / mxa[k]
        v = model.deform(s, a)
        if e_flip(v, model.vertices, model.triangles) == 0:
            break
    cam = cams.PinholeCamera.for_image(cams.axis_angle_from_euler(*POSE), [0.1, -0.2, 10.0], F_PX, *SIZE)
    return s, a, v, cam


def _landmarks(scheme, cam, v, noise=0.0, seed=0):
    f = np.full((scheme.n_points, 2), np.nan)
    f[scheme.point_indices] = cam.project(v)[scheme.vertex_indices]
    if noise:
        f += np.random.default_rng(seed + 100).normal(0, noise, f.shape)
    return f


def _converged_weak_perspective(X, x):
    """The weak-perspective camera of least reprojection error for fixed points X, by damped
    Gauss–Newton from the closed form until a step lowers the error by at most 1e-15 (relative)."""
    from candidefit.geometry.gauss_newton import StoppingRule, refine_camera

    return refine_camera(cams.estimate_weak_perspective(X, x), X, x, StoppingRule(200, 10, 1e-15),
                         lambda H, g, mu: -np.linalg.solve(H + np.diag(mu * np.diag(H) + 1e-12), g))


def _vertex_rms(model, result, v):
    d = (result.mesh.v_hat - v)[model.used_vertices]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


@pytest.fixture(scope="module")
def face(model):
    return _true_face(model)


def test_noise_free_projective_fit_is_exact(model, face):
    s, a, v, cam = face
    scheme = get_scheme("all", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT", max_iterations=400,
                      tol=1e-15)
    assert r.diagnostics.reprojection_rmse_px < 1e-3
    assert len(r.parameters.estimated_animation) == 65 and len(r.parameters.estimated_shape) == 14


def test_noise_free_pinhole_fit_recovers_the_mesh(model, face):
    s, a, v, cam = face
    scheme = get_scheme("all", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT", camera="pinhole",
                      focal_length=F_PX, image_size=SIZE, max_iterations=400, tol=1e-15)
    assert _vertex_rms(model, r, v) < 1e-3
    assert r.diagnostics.reprojection_rmse_px < 1e-3
    yaw, pitch, roll = cams.euler_from_rotation(r.camera.R)
    assert np.allclose([yaw, pitch, roll], POSE, atol=1e-3)
    assert r.to_dict()["camera"]["model"] == "pinhole"


def test_noise_free_with_prior_keeps_the_mesh_unfolded(model, face):
    """λ_t = 10 pulls towards the neutral normals: bounded bias, no fold."""
    s, a, v, cam = face
    scheme = get_scheme("all", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT-S-lambda", lambda_t=10.0)
    assert r.diagnostics.e_flip == 0
    # the prior's bias on a face whose true normals differ from the neutral ones; measured on
    # four such faces: 0.24-0.97 px RMS, 0.006-0.013 model units (head ≈ 2 units)
    assert r.diagnostics.reprojection_rmse_px < 1.5
    rp = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT-S-lambda", camera="pinhole",
                       focal_length=F_PX, image_size=SIZE)
    assert rp.diagnostics.e_flip == 0
    assert _vertex_rms(model, rp, v) < 0.02


def test_prior_prevents_folding_on_noisy_ibug68(model):
    scheme = get_scheme("ibug68", model)
    flips = {"DLT": [], "DLT-S-lambda": []}
    for seed in range(4):
        s, a, v, cam = _true_face(model, seed)
        f = _landmarks(scheme, cam, v, noise=1.0, seed=seed)
        for m in flips:
            flips[m].append(fit_landmarks(f, scheme, model, method=m, image_size=SIZE).diagnostics.e_flip)
    assert max(flips["DLT-S-lambda"]) == 0
    assert sum(flips["DLT"]) > 0


def test_noise_floor(model):
    """With 1 px noise, DLT-S-λ's MSE is within 1.5x of the true parameters' MSE."""
    scheme = get_scheme("ibug68", model)
    s, a, v, cam = _true_face(model, 5)
    f = _landmarks(scheme, cam, v, noise=1.0, seed=5)
    r = fit_landmarks(f, scheme, model, image_size=SIZE)
    floor = np.mean(np.sum((cam.project(v)[scheme.vertex_indices] - f[scheme.point_indices]) ** 2, axis=1))
    assert r.diagnostics.mse_px2 < 1.5 * floor


def _camera_only_rmse(model, scheme, f):
    """RMS error (px) of the best camera-only fit (normalised DLT) to the neutral mesh: what a
    method that estimated no parameter would reach."""
    X = model.vertices[scheme.vertex_indices]
    cam = cams.ProjectiveCamera(cams.estimate_projective_dlt(X, f[scheme.point_indices]))
    return float(np.sqrt(np.mean(np.sum((cam.project(X) - f[scheme.point_indices]) ** 2, axis=1))))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_runs_to_a_sane_result(model, face, method):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    r = fit_landmarks(f, scheme, model, method=method, image_size=SIZE)
    # every method must explain the points clearly better than the camera alone on the neutral
    # mesh (measured: 3.38 px here; the methods reach 0.31 (DLT) to 2.54 px (A, whose
    # orthographic camera is the coarsest); the camera-based ones stay below 1.5 px)
    rmse0 = _camera_only_rmse(model, scheme, f)
    assert rmse0 > 3.0
    assert np.isfinite(r.diagnostics.mse_px2) and r.diagnostics.reprojection_rmse_px < 0.85 * rmse0
    if method not in ("A", "A6"):
        assert r.diagnostics.reprojection_rmse_px < 0.5 * rmse0
    # the reported projections are the reported camera's, for every method
    assert np.allclose(r.camera.project(r.mesh.model_points), r.mesh.projected_landmarks, rtol=0, atol=1e-9)
    d_px = r.mesh.projected_landmarks - r.mesh.landmarks
    assert r.diagnostics.mse_px2 == pytest.approx(float(np.mean(np.sum(d_px * d_px, axis=1))), rel=1e-12)
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    for key in ("camera", "shape", "animation", "estimable", "subsets", "e_flip", "e_flipw", "mse_px2",
                "reprojection_rmse_px", "landmarks", "projected_landmarks", "cost_history", "iterations",
                "converged", "time_s"):
        assert key in d
    assert len(d["landmarks"]) == scheme.point_indices.size
    if method.startswith("A6"):
        assert len(r.parameters.estimated_animation) == 6
        ids = [model.animation_unit_ids[i] for i in r.parameters.estimated_animation]
        assert sorted(ids) == sorted(["AUV0", "AUV11", "AUV2", "AUV3", "AUV14", "AUV5"])
    # the cost never increases
    h = np.array(r.diagnostics.cost_history)
    assert np.all(np.diff(h) <= 1e-9 * h[:-1])


def test_subsets_are_used_only_by_subset_methods(model):
    scheme = get_scheme("ibug68", model)
    s_setup = prepare(model, scheme, FitOptions(method="DLT-S-lambda"))
    j_setup = prepare(model, scheme, FitOptions(method="DLT-lambda"))
    assert len(s_setup.blocks) > 1 and len(j_setup.blocks) == 1
    assert np.array_equal(np.sort(np.concatenate(s_setup.blocks)), j_setup.free)


def test_result_mesh_outputs(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, image_size=SIZE, contour="fixed")
    x = r.camera.project(r.mesh.v_hat)
    assert x.shape == (model.n_vertices, 2)
    assert np.allclose(x[scheme.vertex_indices], r.mesh.projected_landmarks, atol=1e-9)
    cv = r.pose.to_camera(r.mesh.v_hat)
    assert cv.shape == (model.n_vertices, 3) and np.all(cv[:, 2] > 0)  # in front of the camera
    assert set(r.parameters.shape_dict()) == set(model.shape_unit_names)
    assert len(r.parameters.animation_dict()) == 65


def test_warm_start_and_fixed_shape(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    r0 = fit_landmarks(f, scheme, model, image_size=SIZE)
    r1 = fit_landmarks(f, scheme, model, image_size=SIZE, initial=r0)
    g0, g1 = r0.diagnostics, r1.diagnostics
    assert g1.iterations <= g0.iterations and g1.cost_history[-1] <= g0.cost_history[-1] * (1 + 1e-9)
    r2 = fit_landmarks(f, scheme, model, image_size=SIZE, fixed_shape=r0.parameters.s)
    assert np.array_equal(r2.parameters.s, r0.parameters.s) and r2.parameters.estimated_shape == ()


def test_a_fit_does_not_depend_on_the_fits_before_it(model, face):
    """A fitter that fitted another face (with another contour match and camera) gives the same
    digits as a new one: nothing of a fit stays behind in the fitter or its cached setup."""
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=1.0)
    _, _, v7, cam7 = _true_face(model, 7)
    other = _landmarks(scheme, cam7, v7, noise=2.0)
    fitter = Fitter(model, scheme)
    r1 = fitter.fit(f)
    fitter.fit(other)
    r2 = fitter.fit(f)
    r3 = Fitter(model, scheme).fit(f)
    for r in (r2, r3):
        assert np.array_equal(r1.parameters.a, r.parameters.a) and np.array_equal(r1.camera.P, r.camera.P)


def test_contour_modes(model):
    scheme = get_scheme("ibug68", model)
    s, a, v, cam = _true_face(model, 3)
    f = _landmarks(scheme, cam, v, noise=0.5)
    n_contour = int(np.sum(scheme.contour))
    fixed = fit_landmarks(f, scheme, model, contour="fixed")
    excl = fit_landmarks(f, scheme, model, contour="exclude")
    dyn = fit_landmarks(f, scheme, model, contour="dynamic")
    assert len(excl.mesh.landmarks) == len(fixed.mesh.landmarks) - n_contour
    assert len(dyn.mesh.landmarks) == len(fixed.mesh.landmarks)
    # sliding along the outline can only bring the contour points closer than fixed vertices would
    # for the same pose; here the truth is the fixed vertices, so the dynamic fit stays as good
    assert dyn.diagnostics.reprojection_rmse_px < 2.0 * fixed.diagnostics.reprojection_rmse_px + 0.5


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------

def test_bad_input(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v)
    bad = f.copy()
    bad[36, 0] = np.inf
    with pytest.raises(InputError, match="finite"):
        fit_landmarks(bad, scheme, model)
    with pytest.raises(InputError, match="68"):
        fit_landmarks(f[:60], scheme, model)
    with pytest.raises(InputError, match="image_size"):
        fit_landmarks(f, scheme, model, image_size=(0, 480))
    with pytest.raises(InputError, match="method"):
        fit_landmarks(f, scheme, model, method="nope")
    with pytest.raises(InputError, match="lambda_c"):
        fit_landmarks(f, scheme, model, lambda_c=0.0)
    with pytest.raises(InputError, match="lambda_t"):
        fit_landmarks(f, scheme, model, lambda_t=-1.0)
    with pytest.raises(InputError, match="the pinhole camera needs image_size") as exc:
        fit_landmarks(f, scheme, model, camera="pinhole")
    assert exc.value.param == "image_size"


def test_nan_points_are_missing_and_left_out_of_the_fit(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v)
    g = f.copy()
    g[36, 0] = g[48] = np.nan  # two paired points missing (one coordinate is enough)
    given = ~np.isnan(g).any(axis=1)
    r = fit_landmarks(g, scheme, model, image_size=(640, 480))
    alone = fit_landmarks(g, scheme.restricted(given), model, image_size=(640, 480))
    assert r.mesh.landmark_indices.tolist() == [i for i in scheme.point_indices.tolist() if i not in (36, 48)]
    assert np.array_equal(r.parameters.s, alone.parameters.s) and np.array_equal(r.parameters.a, alone.parameters.a)
    full = fit_landmarks(f, scheme, model, image_size=(640, 480))  # measured: RMSE 0.990 vs 0.971 px, |Δa| 0.012
    assert r.diagnostics.reprojection_rmse_px < 1.05 * full.diagnostics.reprojection_rmse_px
    assert np.abs(r.parameters.a - full.parameters.a).max() < 0.05 and not r.warnings
    fitter = Fitter(model, scheme)
    many = fitter.fit_many([f, g, (g, (640, 480))])
    assert many[0].mesh.landmark_indices.size == 50 and many[1].mesh.landmark_indices.size == 48
    assert np.array_equal(many[2].parameters.a, r.parameters.a)
    few = np.full_like(f, np.nan)
    few[scheme.point_indices[:5]] = f[scheme.point_indices[:5]]
    with pytest.raises(InputError) as exc:
        fit_landmarks(few, scheme, model)
    assert exc.value.param == "landmarks" and str(exc.value) == (
        "only 5 of the scheme's 50 points with model vertices are given (the other 45 NaN: missing); the projective "
        "camera needs at least 6")
    # enough points given, but their vertices coplanar (62 of 68 NaN): the landmarks' fault, not the scheme's
    flat = [k for k, i in enumerate(scheme.point_indices) if model.vertices[scheme.vertex_indices[k], 2] == -0.328]
    assert len(flat) == 6
    plane = np.full_like(f, np.nan)
    plane[scheme.point_indices[flat]] = f[scheme.point_indices[flat]]
    assert np.isnan(plane).any(axis=1).sum() == 62
    with pytest.raises(InputError) as exc:
        fit_landmarks(plane, scheme, model)
    assert exc.value.param == "landmarks" and str(exc.value) == (
        "only 6 of the scheme's 50 points with model vertices are given (the other 44 NaN: missing); the model "
        "vertices of the 6 feature points lie on one plane; the projective camera cannot be estimated from them")


def test_too_few_and_degenerate_points(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v)
    few = np.full_like(f, np.nan)
    keep = scheme.point_indices[:5]
    few[keep] = f[keep]
    from candidefit.fit.schemes import LandmarkScheme

    small = LandmarkScheme("five", 68, scheme.point_indices[:5], scheme.vertex_indices[:5])
    with pytest.raises(InputError, match="at least 6"):
        fit_landmarks(few, small, model)
    line = f.copy()
    line[scheme.point_indices, 1] = 100.0  # all image points on one line
    with pytest.raises(InputError, match="line"):
        fit_landmarks(line, scheme, model)
    # all model points on one plane (z = -0.328), enough of them (8 >= 6) and their image points
    # well spread: the fit reaches the coplanar check, the DLT cannot determine the camera
    plane = np.array([12, 14, 28, 29, 30, 45, 47, 61])
    assert np.ptp(model.vertices[plane, 2]) == 0.0
    flat = LandmarkScheme("flat", 8, np.arange(8), plane)
    pts = cam.project(v)[plane]
    with pytest.raises(InputError, match="lie on one plane; the projective camera") as exc:
        fit_landmarks(pts, flat, model)
    assert exc.value.param == "scheme"
    # the weak-perspective camera's own estimate refuses the plane as well
    with pytest.raises(InputError, match="coplanar"):
        fit_landmarks(pts, flat, model, method="WP-S")


def test_a_hand_made_scheme_beyond_the_model_is_an_input_error_naming_the_model(model, face):
    """A LandmarkScheme object (not a name: get_scheme is skipped) pairing a point with vertex
    500 of the 113-vertex model is refused where scheme and model meet (prepare), as an
    InputError naming the model file, not an IndexError; checked once per setup."""
    from unittest import mock

    from candidefit.fit.schemes import LandmarkScheme

    ibug = get_scheme("ibug68", model)
    vi = np.array(ibug.vertex_indices)
    vi[30] = 500
    bad = LandmarkScheme("hand-made", 68, ibug.point_indices, vi, ibug.contour)
    s, a, v, cam = face
    pts = _landmarks(ibug, cam, v)
    with pytest.raises(InputError, match=r"113 vertices.*'hand-made'.*vertex 500") as exc:
        fit_landmarks(pts, bad, model)
    assert exc.value.path == str(model.path)
    # a good hand-made scheme fits; the check runs when the Fitter's setup is made, not at every fit
    good = LandmarkScheme("hand-made-ok", 68, ibug.point_indices, ibug.vertex_indices, ibug.contour)
    with mock.patch.object(fit_setup, "check_scheme_vertices", wraps=fit_setup.check_scheme_vertices) as spy:
        fitter = Fitter(model, good, method="DLT", contour="fixed")
        results = [fitter.fit(pts) for _ in range(2)]
    assert spy.call_count == 1
    assert results[0].diagnostics.reprojection_rmse_px < 1e-3


# ---------------------------------------------------------------------------------------------
# the Fitter
# ---------------------------------------------------------------------------------------------

#: DLT-S-lambda on face 0 (seed 0, 0.5 px noise, iBUG-68, 640 x 480) as fitted on main before
#: the Fitter / procedures restructuring (commit f0f6ed2), re-recorded when the projective camera's
#: steps moved to the landmarks' normalised frame (Camera.step_basis): a refactoring must not change it.
_REFERENCE_SHAPE = np.array([
    0.005462383127710073, -0.23305355800908506, -0.2726408805113292, 0.016022628214509158, 0.007144621817980922,
    -0.4305960282246479, 0.0, 0.04930692628337918, -0.34876218554211963, 0.35921970816084575, -0.592958453495677,
    0.20225042434224605, 0.2301664382540625, 0.4061539337046984,
])
_REFERENCE_ANIMATION = np.array([
    -0.07630467651336649, 0.04004665832700757, 0.043469869149040524, -0.018127600068525925, -0.03578209786117099,
    0.023923513187944726, -0.016897173287212873, -0.033042396776602395, 0.2396278148337989, -0.0333345178856391,
    -0.04300527744810548, -0.004034760016843839, -0.007651365338136777, 0.0036368425411821875,
    0.0010812622401802612, -0.006256960708354535, -0.0019886133533989973, -0.04632471352507621,
    0.003051972805685436, 0.007842943474984682, 0.003833793941562546, 0.0016506204767607916, 0.019113451076506853,
    0.00540524256718192, 0.019194512902629465, -0.02540887270823837, 0.0, 0.003220393494878045,
    0.001573170962227968, 0.0025349282466189853, -0.0007377500184998112, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    -0.0011388578505511378, -0.01182384002473773, 0.000750679314583932, -0.0004621724311145763,
    0.009422811461699538, -0.011017695662671032, -0.007103268404082994, -0.00019545647713553984, 0.0, 0.0, 0.0, 0.0,
    0.00039731657606004574, -0.00019523908436797546, 0.0032196736142419396, -3.320924130064068e-05,
    0.00206089443927023, -0.016150806725140555, 0.0046595613355656365, 0.0007987844054194608, 0.0016539379228629179,
    -0.0065984094663350396, 0.003540725067698402, -0.007944991103585078, -0.002872077127015348,
    0.0016030748709299734,
])


def test_dlt_s_lambda_is_unchanged_by_the_restructuring(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    # the paper's prior (Eq. 9, λ_t = 10, no shape ridge): the default before the shape ridge
    # the paper's procedure, every estimable unit (the reference predates the tied units of issue 22)
    r = Fitter(model, scheme, prior="normals", lambda_t=10.0, experiment=Experiment(untied_units=True)).fit(
        _landmarks(scheme, cam, v, noise=0.5, seed=0), image_size=SIZE)
    assert r.method == "DLT-S-lambda" and r.diagnostics.iterations == 4 and r.diagnostics.e_flip == 0
    assert np.allclose(r.parameters.s, _REFERENCE_SHAPE, rtol=0, atol=1e-9)
    assert np.allclose(r.parameters.a, _REFERENCE_ANIMATION, rtol=0, atol=1e-9)
    assert r.diagnostics.mse_px2 == pytest.approx(1.0530, abs=1e-4)


def _same_result(r1, r2):
    assert np.array_equal(r1.parameters.s, r2.parameters.s) and np.array_equal(r1.parameters.a, r2.parameters.a)
    assert np.array_equal(r1.camera.matrix, r2.camera.matrix)
    assert np.array_equal(r1.mesh.projected_landmarks, r2.mesh.projected_landmarks)
    g1, g2 = r1.diagnostics, r2.diagnostics
    assert g1.cost_history == g2.cost_history and g1.iterations == g2.iterations


def test_fit_many_in_workers_equals_one_by_one(model):
    scheme = get_scheme("ibug68", model)
    batch = []
    for seed in range(4):
        s, a, v, cam = _true_face(model, seed)
        batch.append(_landmarks(scheme, cam, v, noise=0.5, seed=seed))
    batch[1] = (batch[1], SIZE)  # (landmarks, image_size) pairs may be mixed in
    fitter = Fitter(model, scheme)
    one = [fitter.fit(*(b if isinstance(b, tuple) else (b,))) for b in batch]
    serial = fitter.fit_many(batch, jobs=1)
    parallel = fitter.fit_many(batch, jobs=2)
    assert len(serial) == len(parallel) == 4
    for r1, r2, r3 in zip(one, serial, parallel, strict=True):
        _same_result(r1, r2)
        _same_result(r1, r3)
    assert serial[1].image_size == SIZE and serial[0].image_size is None
    with pytest.raises(InputError, match="jobs must be"):
        fitter.fit_many(batch, jobs=0)
    bad = [batch[0], batch[0][:10]]
    with pytest.raises(InputError, match="10 landmarks given"):
        fitter.fit_many(bad, jobs=2)


def _dict_without_time(r):
    d = r.to_dict()
    assert d.pop("time_s") >= 0
    return d


def test_fit_many_chunks_keep_input_order_bit_for_bit(model):
    """More faces than one chunk: the results come back in input order and, but for the times,
    are those of ``fit`` bit for bit (the JSON form, floats as their repr), for 1 and 2 workers."""
    from candidefit.util.workers import chunk_size_for

    scheme = get_scheme("ibug68", model)
    faces = []
    for seed in range(5):
        s, a, v, cam = _true_face(model, seed)
        faces.append(_landmarks(scheme, cam, v, noise=0.5, seed=seed))
    batch = [(faces[i % 5] + 3.0 * i, SIZE if i % 3 else None) for i in range(19)]
    assert chunk_size_for(len(batch), 2) == 2  # 10 chunks over 2 workers
    fitter = Fitter(model, scheme, method="DLT-S-lambda")
    singles = [fitter.fit(f, size) for f, size in batch]
    one = [json.dumps(_dict_without_time(r)) for r in singles]
    for jobs in (1, 2):
        many = fitter.fit_many(batch, jobs=jobs)
        assert [json.dumps(_dict_without_time(r)) for r in many] == one
        for r, r1 in zip(many, singles, strict=True):
            assert np.array_equal(r.mesh.v_hat, r1.mesh.v_hat) and np.array_equal(r.mesh.landmarks, r1.mesh.landmarks)
            points = r.mesh.model_points  # its own memory, not a view into a chunk's
            assert points.base is None or memoryview(points.base).nbytes == points.nbytes
            assert r.warnings == r1.warnings
        assert [r.image_size for r in many] == [size for _, size in batch]
        assert all(r.diagnostics.time_s > 0 for r in many)
    # a bad face among many: its error (the first in input order), however the chunks fall
    bad = list(batch)
    bad[7] = (faces[0][:10], None)
    bad[15] = (faces[0][:11], None)
    with pytest.raises(InputError, match="10 landmarks given"):
        fitter.fit_many(bad, jobs=2)


def test_map_in_workers_state_chunks_and_order():
    """The map of fit_many and evaluate: each worker's state given once, results in input order
    for any chunk size and number of workers, progress after each chunk."""
    from candidefit.util.workers import chunk_size_for, map_in_workers

    tasks = list(range(23))
    expected = [(7, t * t) for t in tasks]
    for jobs, chunk in ((1, None), (2, None), (2, 1), (2, 5), (3, 100)):
        seen: list = []
        assert map_in_workers(_square_with_state, tasks, jobs, state=7, chunk_size=chunk,
                              progress=lambda done, total, seen=seen: seen.append((done, total))) == expected
        assert seen[-1] == (23, 23) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert map_in_workers(_square_with_state, [], 2, state=1) == []
    assert [chunk_size_for(n, 2) for n in (1, 16, 17, 50, 10_000)] == [1, 1, 2, 4, 256]


def _square_with_state(state, t):
    return state, t * t


def test_validation_fast_paths_refuse_what_the_full_checks_refuse(model):
    """The checks' shortcuts (finite landmarks in range, a plainly 2D spread, a tuple image size)
    take only inputs the full checks accept: NaN rows still pass, inf, far-off points, nearly
    collinear points and bad sizes are still refused with their messages."""
    from candidefit.fit import fitter as fitter_module

    scheme = get_scheme("ibug68", model)
    s, a, v, cam = _true_face(model, 0)
    f = _landmarks(scheme, cam, v, noise=0.5)
    assert np.isnan(f).any()  # iBUG-68 points without a model vertex
    got = fitter_module._check_landmarks(f, scheme)
    assert got is not f and np.array_equal(got, f, equal_nan=True)
    for value, match in ((np.inf, "infinite"), (2e6, "within")):
        g = f.copy()
        g[30] = value
        with pytest.raises(InputError, match=match):
            fitter_module._check_landmarks(g, scheme)
    assert fitter_module._check_image_size((640, 480)) == (640, 480)
    assert fitter_module._check_image_size([640.0, np.int64(480)]) == (640, 480)
    for bad in ((True, 480), (0, 480), (640, 2_000_000), (640.5, 480)):
        with pytest.raises(InputError, match="image_size"):
            fitter_module._check_image_size(bad)
    # spread: ratios of the singular values either side of the limit 1e-6, and the shortcut's 1e-3
    t = np.linspace(-50.0, 50.0, 40)
    idx = np.arange(40)
    for ratio, refused in ((1e-2, False), (1e-4, False), (1e-5, False), (1e-7, True), (0.0, True)):
        pts = np.column_stack([t, ratio * t[::-1] * np.cos(t)]) + [300.0, 200.0]
        sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        assert (sv[1] <= 1e-6 * sv[0]) == refused
        if refused:
            with pytest.raises(InputError, match="one line|degenerate"):
                fitter_module._check_spread(pts, idx)
        else:
            assert fitter_module._check_spread(pts, idx) == pytest.approx(float(np.sqrt(
                np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))), rel=1e-12)


def test_fitter_validates_and_precomputes_once(model, face, monkeypatch):
    from candidefit.fit import fitter as fitter_module

    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    calls = []
    real = fitter_module.prepare
    monkeypatch.setattr(fitter_module, "prepare", lambda *a, **k: calls.append(k) or real(*a, **k))
    fitter_module.shared_precomputation.cache_clear()  # an earlier test's Fitter may have made this setup
    fitter = Fitter(model, scheme, FitOptions(lambda_t=5.0), method="DLT-S")
    assert fitter.options.method == "DLT-S" and fitter.options.lambda_t == 5.0 and fitter.kind == "projective"
    results = [fitter.fit(f) for _ in range(3)]
    assert len(calls) == 1  # one setup for three fits
    r_fixed = fitter.fit(f, fixed_shape=results[0].parameters.s)
    fitter.fit(f, fixed_shape=results[0].parameters.s)
    assert len(calls) == 2 and calls[1]["fix_shape"] is True  # the fixed-shape setup, once
    # the units ibug68 cannot tell apart (AUV7, AUV10, FAP19, FAP20 into AUV6; FAP63 into AUV8) held at 0
    assert calls[1]["excluded_a"] == tuple(model.animation_unit_index(u) for u in ("AUV7", "AUV10", "FAP19",
                                                                                       "FAP20", "FAP63"))
    assert np.array_equal(r_fixed.parameters.s, results[0].parameters.s)
    # the same fit as the wrapper
    _same_result(results[0], fit_landmarks(f, scheme, model, method="DLT-S", lambda_t=5.0))
    # bad options are refused when the Fitter is made, naming the option, never a flag
    for bad, param in (({"lambda_c": 1.5}, "lambda_c"), ({"method": 3}, "method"),
                       ({"camera": "linear"}, "camera"), ({"contour": "sliding"}, "contour"),
                       ({"tol": 1.0}, "tol"), ({"camera_in_blocks": False}, "camera_in_blocks")):
        with pytest.raises(InputError) as exc:
            Fitter(model, scheme, **bad)
        assert exc.value.param == param and "--" not in str(exc.value)
    # an unknown name, as fit_landmarks, Fitter and FitOptions take it
    for make in (lambda: Fitter(model, scheme, method="nope"), lambda: FitOptions(method="nope").validated(),
                 lambda: fit_landmarks(f, scheme, model, method="nope")):
        with pytest.raises(InputError) as exc:
            make()
        assert exc.value.param == "method"
        assert str(exc.value) == ("method must be one of A, A6, A-WP, A6-WP, WP-S, DLT, DLT-S, DLT-lambda, "
                                  "DLT-S-lambda (any case), got 'nope'")
    for bad in ("foo", None):  # a bad scheme, as fit_landmarks and Fitter take it
        for make in (Fitter, lambda m, s: fit_landmarks(f, s, m, image_size=(640, 480))):
            with pytest.raises(InputError) as exc:
                make(model, bad)
            assert exc.value.param == "scheme" and "--" not in str(exc.value)


def test_fit_landmarks_in_a_loop_reuses_one_setup_keyed_by_content(model, model_path, face):
    """fit_landmarks makes a Fitter per call: its setup comes from a bounded cache keyed by the
    model's and scheme's content and the options, so an equal model read again, an equal scheme
    made again, share it, other options do not, and the fits are those of a fresh setup."""
    from candidefit.fit import fitter as fitter_module
    from candidefit.model.lookup import load_model

    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    fitter_module.shared_precomputation.cache_clear()
    fresh = Fitter(model, scheme).fit(f, image_size=SIZE)
    again, other_model = get_scheme("ibug68", model), load_model(model_path)
    assert again is not scheme and other_model is not model
    assert Fitter(other_model, again).setup() is Fitter(model, scheme).setup()
    assert Fitter(model, scheme, lambda_c=0.5).setup() is not Fitter(model, scheme).setup()
    info = fitter_module.shared_precomputation.cache_info()
    assert (info.misses, info.currsize) == (2, 2)
    for _ in range(3):
        _same_result(fit_landmarks(f, again, other_model, image_size=SIZE), fresh)
    assert fitter_module.shared_precomputation.cache_info().misses == 2
    for k in range(fitter_module.SETUP_CACHE_SIZE + 2):  # bounded: the oldest setups are dropped
        Fitter(model, scheme, lambda_c=0.1 + 0.05 * k)
    assert fitter_module.shared_precomputation.cache_info().currsize == fitter_module.SETUP_CACHE_SIZE


def test_fitters_share_one_fitter_per_scheme_and_options(model, face):
    from candidefit.fit.fitter import Fitters

    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    fitters = Fitters(model)
    assert fitters.get(scheme, method="DLT") is fitters.get("ibug68", FitOptions(method="dlt"))
    assert fitters.get(scheme, method="DLT") is not fitters.get(scheme, method="DLT-S")
    _same_result(fitters.fit_landmarks(f, scheme, method="A6-WP"),
                 fit_landmarks(f, scheme, model, method="A6-WP"))
    import copy

    with pytest.raises(InputError, match="model must be the model"):
        fitters.fit_landmarks(f, scheme, model=copy.copy(model))


def test_methods_choose_their_procedure_and_camera(model, face):
    from candidefit.fit.options import CAMERA_KINDS, PRIOR_NAMES, get_method
    from candidefit.fit.prior import PRIORS

    assert {m.procedure for m in METHODS.values()} == {"alternating", "joint", "linear"}
    assert CAMERA_KINDS == tuple(cams.CAMERAS)  # the Literal names exactly geometry's cameras, in order
    assert PRIOR_NAMES == tuple(PRIORS)  # and the prior terms'
    assert all(m.camera in CAMERA_KINDS for m in METHODS.values())
    assert get_method("A").procedure == "linear" and get_method("A6-WP").procedure == "joint"
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    r = fit_landmarks(f, scheme, model, method="A6")
    assert isinstance(r.camera, cams.WeakPerspectiveCamera) and r.method == "A6"
    # the reported camera is the best weak-perspective camera of the fitted model points
    best = _converged_weak_perspective(r.mesh.model_points, r.mesh.landmarks)
    assert np.allclose(best.project(r.mesh.model_points), r.mesh.projected_landmarks, atol=1e-9)
    with pytest.raises(InputError, match="camera does not apply") as exc:
        fit_landmarks(f, scheme, model, method="A", camera="projective")
    assert exc.value.param == "camera"
    assert str(exc.value.named("--camera")).startswith("--camera does not apply to method A:")  # the CLI's line


@pytest.mark.parametrize("method", ["A", "A6"])
def test_a_negative_scale_of_the_linear_solve_is_a_warning_not_an_input_error(model, face, method):
    """An upside-down face (the landmarks turned 180° in the image): Eq. 5's linear solve gives a
    negative scale; the fit turns the camera 180° in the image plane (``negative_scale``), no InputError."""
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    upright = fit_landmarks(f, scheme, model, method=method)
    r = fit_landmarks(2.0 * np.nanmean(f, axis=0) - f, scheme, model, method=method)
    assert "negative_scale" not in [w.code for w in upright.warnings]
    w = next(w for w in r.warnings if w.code == "negative_scale")
    assert w.message.startswith("the linear solve gave the scale -") and "np." not in w.message
    assert r.finite and r.camera.scale > 0 and abs(r.pose.roll) > 170.0
    assert r.diagnostics.reprojection_rmse_px < checks.MAX_RMSE_RATIO * checks.rms_radius(f[scheme.point_indices])
    # the camera is as good as the best weak-perspective one of the fitted model points
    best = _converged_weak_perspective(r.mesh.model_points, r.mesh.landmarks)
    sse = float(np.sum((best.project(r.mesh.model_points) - r.mesh.landmarks) ** 2))
    assert r.diagnostics.mse_px2 * len(r.mesh.landmarks) <= sse * (1.0 + 1e-6)


def test_jaw_outline_is_model_data(model):
    """The dynamic contour's candidate edges (model.outline.jaw_outline_edges): 118 edges of the
    shipped mesh, all below the eyes; those within the mouth's x-range on the mesh boundary and
    not on the lips' contact line; the setup uses exactly these."""
    from candidefit.model import outline

    E = outline.jaw_outline_edges(model)
    assert E.shape == (118, 2) and np.all(E[:, 0] < E[:, 1])
    v = model.vertices
    assert np.all(v[E, 1] < outline.EYE_LINE_Y)
    inner = np.abs(v[E, 0]).max(axis=1) <= outline.MOUTH_HALF_WIDTH
    assert not np.any(np.all(np.abs(v[E, 1] - outline.MOUTH_LINE_Y) < 1e-6, axis=1) & inner)
    T = np.sort(np.concatenate([model.triangles[:, [0, 1]], model.triangles[:, [1, 2]], model.triangles[:, [2, 0]]]),
                axis=1)
    u, counts = np.unique(T, axis=0, return_counts=True)
    boundary = {tuple(e) for e in u[counts == 1].tolist()}
    assert inner.any() and all(tuple(e) in boundary for e in E[inner].tolist())
    setup = prepare(model, get_scheme("ibug68", model), FitOptions())
    assert np.array_equal(setup.outline_edges, E)


def test_a_fit_runs_with_one_blas_thread_and_restores_the_callers(model, monkeypatch):
    """Issue 11, item 3: the library holds BLAS to one thread during every fit, whoever calls it,
    and gives the caller back its own setting afterwards."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from candidefit import Fitter

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    if not blas_threads():
        pytest.skip("no BLAS library that threadpoolctl can control")
    fitter = Fitter(model, "ibug68", method="DLT")
    seen = []
    real_run = Fitter._run

    def run(self, problem):
        seen.append(blas_threads())
        return real_run(self, problem)

    monkeypatch.setattr(Fitter, "_run", run)
    pts = cams.WeakPerspectiveCamera([np.pi, 0.0, 0.0], 100.0, [320.0, 240.0]).project(model.vertices)
    pts = pts[fitter.scheme.vertex_indices][np.argsort(fitter.scheme.point_indices)]
    f = np.full((fitter.scheme.n_points, 2), np.nan)
    f[np.sort(fitter.scheme.point_indices)] = pts
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        fitter.fit(f)
        after = blas_threads()
    assert seen and all(n == 1 for n in seen[0])
    assert after == before


@pytest.mark.parametrize("method", ["DLT-S-lambda", "DLT", "A6-WP"])
def test_the_fit_does_not_depend_on_where_and_how_large_the_face_is_in_the_image(model, face, method):
    """The same landmarks moved by up to 10,000 px or scaled by 10 give the same fit (the parameters;
    the error scaled with the points): the projective camera steps in the landmarks' normalised frame
    (Camera.step_basis). Before, a face 1,000 px from the image origin was fitted worse (einstein.pts:
    MSE 3.10 -> 3.97 px²) and 10,000 px away in 4 iterations instead of 5."""
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=1.0, seed=3)
    fitter = Fitter(model, scheme, method=method)
    ref = fitter.fit(f)
    for k, d in ((1.0, 1000.0), (1.0, 10000.0), (10.0, 0.0), (0.1, -500.0)):
        r = fitter.fit(k * f + d)
        assert r.diagnostics.iterations == ref.diagnostics.iterations
        np.testing.assert_allclose(r.parameters.s, ref.parameters.s, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r.parameters.a, ref.parameters.a, rtol=0, atol=1e-6)
        assert r.diagnostics.mse_px2 == pytest.approx(k * k * ref.diagnostics.mse_px2, rel=1e-6)


@pytest.mark.parametrize("kw", [{"camera": "weak"}, {"method": "WP-S"}, {"method": "A6-WP"}, {"method": "A6"}])
def test_weak_perspective_fits_do_not_depend_on_the_size_of_the_face(model, face, kw):
    """Landmarks scaled by up to 100 give the same weak-perspective fit and camera to 1e-9: the
    camera's scale and translation step in units of the landmarks' RMS radius
    (WeakPerspectiveCamera.step_basis, in the solver and in A/A6's camera refinement). Before, the
    damping floor (relative to the largest diagonal of JᵀJ) damped those two columns ~k² more
    (image_0010.pts, WP-S: |Δparam| 3.5e-3 at k=30; A: the rotation 1.2e-5 rad at k=100)."""
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=1.0, seed=3)
    fitter = Fitter(model, scheme, **kw)
    ref = fitter.fit(f)
    for k in (5.0, 30.0, 100.0):
        r = fitter.fit(k * f - 300.0)
        assert r.diagnostics.iterations == ref.diagnostics.iterations
        np.testing.assert_allclose(r.parameters.s, ref.parameters.s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.parameters.a, ref.parameters.a, rtol=0, atol=1e-9)
        assert r.diagnostics.mse_px2 == pytest.approx(k * k * ref.diagnostics.mse_px2, rel=1e-9)
        np.testing.assert_allclose(r.camera.rvec, ref.camera.rvec, rtol=0, atol=1e-9)
        assert r.camera.scale == pytest.approx(k * ref.camera.scale, rel=1e-9)
