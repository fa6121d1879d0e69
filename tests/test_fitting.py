"""The estimator: recovery of known parameters, the reference methods, bad input."""

import json

import numpy as np
import pytest

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit import setup as fit_setup
from candidefit.fit.fitter import Fitter
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import METHODS, FitOptions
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
    assert r.reprojection_rmse_px < 1e-3
    assert len(r.parameters.estimated_animation) == 65 and len(r.parameters.estimated_shape) == 14


def test_noise_free_pinhole_fit_recovers_the_mesh(model, face):
    s, a, v, cam = face
    scheme = get_scheme("all", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT", camera="pinhole",
                      focal_length=F_PX, image_size=SIZE, max_iterations=400, tol=1e-15)
    assert _vertex_rms(model, r, v) < 1e-3
    assert r.reprojection_rmse_px < 1e-3
    yaw, pitch, roll = cams.euler_from_rotation(r.camera.R)
    assert np.allclose([yaw, pitch, roll], POSE, atol=1e-3)
    assert r.to_dict()["camera"]["model"] == "pinhole"


def test_noise_free_with_prior_keeps_the_mesh_unfolded(model, face):
    """λ_t = 10 pulls towards the neutral normals: bounded bias, no fold."""
    s, a, v, cam = face
    scheme = get_scheme("all", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT-S-lambda", lambda_t=10.0)
    assert r.e_flip == 0
    # the prior's bias on a face whose true normals differ from the neutral ones; measured on
    # four such faces: 0.24-0.97 px RMS, 0.006-0.013 model units (head ≈ 2 units)
    assert r.reprojection_rmse_px < 1.5
    rp = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT-S-lambda", camera="pinhole",
                       focal_length=F_PX, image_size=SIZE)
    assert rp.e_flip == 0
    assert _vertex_rms(model, rp, v) < 0.02


def test_prior_prevents_folding_on_noisy_ibug68(model):
    scheme = get_scheme("ibug68", model)
    flips = {"DLT": [], "DLT-S-lambda": []}
    for seed in range(4):
        s, a, v, cam = _true_face(model, seed)
        f = _landmarks(scheme, cam, v, noise=1.0, seed=seed)
        for m in flips:
            flips[m].append(fit_landmarks(f, scheme, model, method=m, image_size=SIZE).e_flip)
    assert max(flips["DLT-S-lambda"]) == 0
    assert sum(flips["DLT"]) > 0


def test_noise_floor(model):
    """With 1 px noise, DLT-S-λ's MSE is within 1.5x of the true parameters' MSE."""
    scheme = get_scheme("ibug68", model)
    s, a, v, cam = _true_face(model, 5)
    f = _landmarks(scheme, cam, v, noise=1.0, seed=5)
    r = fit_landmarks(f, scheme, model, image_size=SIZE)
    floor = np.mean(np.sum((cam.project(v)[scheme.vertex_indices] - f[scheme.point_indices]) ** 2, axis=1))
    assert r.mse_px2 < 1.5 * floor


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_runs_to_a_sane_result(model, face, method):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    r = fit_landmarks(f, scheme, model, method=method, image_size=SIZE)
    assert np.isfinite(r.mse_px2) and r.reprojection_rmse_px < 5.0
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
    x = r.projected_vertices()
    assert x.shape == (model.n_vertices, 2)
    assert np.allclose(x[scheme.vertex_indices], r.mesh.projected_landmarks, atol=1e-9)
    cv = r.camera_vertices()
    assert cv.shape == (model.n_vertices, 3) and np.all(cv[:, 2] > 0)  # in front of the camera
    assert set(r.shape_dict()) == set(model.shape_unit_names)
    assert len(r.animation_dict()) == 65


def test_warm_start_and_fixed_shape(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=0.5)
    r0 = fit_landmarks(f, scheme, model, image_size=SIZE)
    r1 = fit_landmarks(f, scheme, model, image_size=SIZE, initial=r0)
    g0, g1 = r0.diagnostics, r1.diagnostics
    assert g1.iterations <= g0.iterations and g1.cost_history[-1] <= g0.cost_history[-1] * (1 + 1e-9)
    r2 = fit_landmarks(f, scheme, model, image_size=SIZE, fixed_shape=r0.shape)
    assert np.array_equal(r2.shape, r0.shape) and r2.parameters.estimated_shape == ()


def test_deterministic(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v, noise=1.0)
    r1 = fit_landmarks(f, scheme, model)
    r2 = fit_landmarks(f, scheme, model)
    assert np.array_equal(r1.animation, r2.animation) and np.array_equal(r1.camera.P, r2.camera.P)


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
    assert dyn.reprojection_rmse_px < 2.0 * fixed.reprojection_rmse_px + 0.5


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------

def test_bad_input(model, face):
    s, a, v, cam = face
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v)
    bad = f.copy()
    bad[36, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        fit_landmarks(bad, scheme, model)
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
    with pytest.raises(InputError, match="image_size or principal_point"):
        fit_landmarks(f, scheme, model, camera="pinhole")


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
    # all model points on one plane: the DLT cannot determine the camera
    flat = LandmarkScheme("flat", 4, np.arange(4), np.array([53, 56, 20, 23]))
    with pytest.raises(InputError):
        fit_landmarks(np.array([[0.0, 0], [10, 0], [30, 1], [40, 2]]), flat, model)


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
    assert results[0].reprojection_rmse_px < 1e-3
