"""Tests of candidefit.geometry: projections, Jacobians, rotations, DLT, decomposition, estimators."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from candidefit.errors import InputError
from candidefit.geometry.cameras import (
    CAMERAS,
    Camera,
    PinholeCamera,
    ProjectiveCamera,
    WeakPerspectiveCamera,
    camera_class,
    camera_from_dict,
    decompose_projective,
    reprojection_rmse,
)
from candidefit.geometry.estimation import (
    estimate_pinhole,
    estimate_projective_dlt,
    estimate_weak_perspective,
)
from candidefit.geometry.gauss_newton import StoppingRule, refine_camera
from candidefit.geometry.rotations import (
    R_FRONTAL,
    axis_angle_from_euler,
    axis_angle_from_matrix,
    euler_from_rotation,
    normalized_rotvec,
    rotation_angle,
    rotation_from_euler,
    rotation_matrix,
    rotation_matrix_jacobian,
    skew,
)
from protocols import protocol_mismatches

RNG = np.random.default_rng(20150518)
FRONTAL_RVEC = np.array([math.pi, 0.0, 0.0])


def head_points(n=30, rng=RNG):
    """Non-coplanar points roughly the size of a head (2 units tall)."""
    return rng.uniform(-1, 1, size=(n, 3)) * [0.8, 1.0, 0.5]


def pose_rvec(yaw, pitch, roll):
    return axis_angle_from_euler(yaw, pitch, roll)


def numeric_jacobian(f, p, h=1e-6):
    """Central differences of f (returning any shape) w.r.t. the vector p; derivative axis last."""
    p = np.asarray(p, dtype=float)
    cols = []
    for i in range(p.size):
        e = np.zeros_like(p)
        e[i] = h
        cols.append((f(p + e) - f(p - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def rel_err(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


def cameras():
    rvec = pose_rvec(25, -10, 5)
    return [
        WeakPerspectiveCamera(rvec, 120.0, [320.0, 240.0]),
        PinholeCamera(rvec, [0.1, -0.2, 8.0], 900.0, [319.5, 239.5]),
        PinholeCamera(rvec, [0.1, -0.2, 8.0], 900.0, [319.5, 239.5], estimate_focal=True),
        PinholeCamera(rvec, [0.1, -0.2, 8.0], 900.0, [319.5, 239.5], estimate_focal=True,
                      focal_range=(450.0, 1800.0)),
        ProjectiveCamera(PinholeCamera(rvec, [0.1, -0.2, 8.0], 900.0, [319.5, 239.5]).matrix
                         + RNG.normal(scale=1.0, size=(3, 4)) * [[1], [1], [1e-3]]),
    ]


CAMERA_IDS = ["weak", "pinhole", "pinhole+f", "pinhole+f+range", "projective"]


# ----------------------------------------------------------------------------- rotations


@pytest.mark.parametrize("rvec", [
    [0.3, -0.2, 0.5], [2.0, 1.0, -0.5], [0.0, 0.0, 0.0], [1e-9, -2e-9, 3e-9],
    [4e-4, -5e-4, 6e-4],            # below the Taylor threshold
    [6e-4, -6e-4, 6e-4],            # just above it (|r| ~ 1.04e-3)
    [math.pi - 1e-3, 0.0, 0.0], [0.0, 3.1, 0.05],
])
def test_rotation_jacobian_matches_finite_differences(rvec):
    J = rotation_matrix_jacobian(rvec)
    Jn = numeric_jacobian(rotation_matrix, rvec)
    assert J.shape == (3, 3, 3)
    assert rel_err(J, Jn) < 1e-6


def test_rotation_jacobian_at_zero_is_generators():
    J = rotation_matrix_jacobian(np.zeros(3))
    # dR/dr_i = [e_i]_x
    assert np.array_equal(J[:, :, 0], [[0, 0, 0], [0, 0, -1], [0, 1, 0]])
    assert np.array_equal(J[:, :, 1], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]])
    assert np.array_equal(J[:, :, 2], [[0, -1, 0], [1, 0, 0], [0, 0, 0]])


def test_rotation_batches_equal_loop():
    r = RNG.normal(size=(5, 3))
    r[0] = 0.0
    R = rotation_matrix(r)
    J = rotation_matrix_jacobian(r)
    assert R.shape == (5, 3, 3) and J.shape == (5, 3, 3, 3)
    for i in range(5):
        np.testing.assert_allclose(R[i], rotation_matrix(r[i]), atol=1e-15)
        np.testing.assert_allclose(J[i], rotation_matrix_jacobian(r[i]), atol=1e-15)
        np.testing.assert_allclose(R[i] @ R[i].T, np.eye(3), atol=1e-14)


def test_rodrigues_known_value_and_inverse():
    R = rotation_matrix([0, 0, math.pi / 2])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    r = RNG.normal(size=(4, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True) / RNG.uniform(0, 3, size=(4, 1))
    np.testing.assert_allclose(axis_angle_from_matrix(rotation_matrix(r)), r, atol=1e-12)


def test_axis_angle_rejects_non_rotation():
    with pytest.raises(InputError, match="not a rotation"):
        axis_angle_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="not a rotation"):
        axis_angle_from_matrix(np.eye(3) * 2)
    with pytest.raises(InputError):
        rotation_matrix([1.0, np.nan, 0.0])


def test_frontal_pose_is_zero_euler():
    assert np.allclose(euler_from_rotation(R_FRONTAL), 0.0)
    np.testing.assert_allclose(rotation_from_euler(0, 0, 0), R_FRONTAL, atol=0)
    np.testing.assert_allclose(rotation_matrix(FRONTAL_RVEC), R_FRONTAL, atol=1e-15)


@settings(max_examples=150, deadline=None)
@given(st.floats(-89, 89), st.floats(-89, 89), st.floats(-179.9, 179.9))
def test_euler_round_trip(yaw, pitch, roll):
    R = rotation_from_euler(yaw, pitch, roll)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(euler_from_rotation(R), (yaw, pitch, roll), atol=1e-7)
    np.testing.assert_allclose(euler_from_rotation(rotation_matrix(axis_angle_from_euler(yaw, pitch, roll))),
                               (yaw, pitch, roll), atol=1e-7)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_rotation_euler_rotation_round_trip(rvec):
    R = rotation_matrix(rvec)
    np.testing.assert_allclose(rotation_from_euler(*euler_from_rotation(R)), R, atol=1e-12)


def test_euler_batches():
    yaw, pitch, roll = np.array([10.0, -20]), np.array([5.0, 30]), np.array([-40.0, 170])
    R = rotation_from_euler(yaw, pitch, roll)
    assert R.shape == (2, 3, 3)
    y, p, r = euler_from_rotation(R)
    np.testing.assert_allclose(np.stack([y, p, r]), np.stack([yaw, pitch, roll]), atol=1e-10)


# ----------------------------------------------------------------------------- head pose signs


FRONT = PinholeCamera(FRONTAL_RVEC, [0.0, 0.0, 10.0], 1000.0, [320.0, 240.0])
NOSE = np.array([[0.0, 0.0, 1.0]])


def test_positive_yaw_turns_nose_to_viewers_right():
    cam = PinholeCamera(pose_rvec(30, 0, 0), FRONT.t, 1000.0, FRONT.principal_point)
    u, v = cam.project(NOSE)[0]
    # R_y(30) nose = (sin30, 0, cos30) -> camera (0.5, 0, 10 - cos30)
    assert u == pytest.approx(320 + 1000 * 0.5 / (10 - math.cos(math.radians(30))), abs=1e-9)
    assert v == pytest.approx(240.0, abs=1e-9)
    assert u > FRONT.project(NOSE)[0, 0]


def test_positive_pitch_moves_nose_down():
    cam = PinholeCamera(pose_rvec(0, 20, 0), FRONT.t, 1000.0, FRONT.principal_point)
    u, v = cam.project(NOSE)[0]
    s, c = math.sin(math.radians(20)), math.cos(math.radians(20))
    # R_x(20) nose = (0, -sin20, cos20) -> camera (0, sin20, 10 - cos20): lower in the image
    assert v == pytest.approx(240 + 1000 * s / (10 - c), abs=1e-9)
    assert u == pytest.approx(320.0, abs=1e-9)
    assert v > 240.0


def test_positive_roll_is_counter_clockwise_in_image():
    cam = PinholeCamera(pose_rvec(0, 0, 90), FRONT.t, 1000.0, FRONT.principal_point)
    # the face's left (viewer's right) point (1, 0, 0) goes to the top of the image
    u, v = cam.project([[1.0, 0.0, 0.0]])[0]
    assert u == pytest.approx(320.0, abs=1e-9)
    assert v == pytest.approx(240 - 100.0, abs=1e-9)


# ----------------------------------------------------------------------------- projections


def test_frontal_pinhole_known_projection():
    X = np.array([[1.0, 2.0, 0.5], [1.0, 2.5, 0.5], [0.0, 0.0, 0.0]])
    x = FRONT.project(X)
    # camera coordinates (x, -y, 10 - z)
    np.testing.assert_allclose(x[0], [320 + 1000 * 1 / 9.5, 240 - 1000 * 2 / 9.5], atol=1e-9)
    np.testing.assert_allclose(x[2], [320, 240], atol=1e-12)
    assert x[1, 1] < x[0, 1]  # larger model y appears higher = smaller pixel y
    np.testing.assert_allclose(FRONT.depth(X), [9.5, 9.5, 10.0], atol=1e-12)
    np.testing.assert_allclose(FRONT.camera_center, [0, 0, 10], atol=1e-12)


def test_frontal_weak_perspective_known_projection():
    cam = WeakPerspectiveCamera(FRONTAL_RVEC, 100.0, [320.0, 240.0])
    np.testing.assert_allclose(cam.project([[1.0, 2.0, 0.7]]), [[420.0, 40.0]], atol=1e-9)


def test_for_image_principal_point_is_pixel_centre():
    cam = PinholeCamera.for_image(FRONTAL_RVEC, [0, 0, 10], 1000.0, 640, 480)
    np.testing.assert_array_equal(cam.principal_point, [319.5, 239.5])
    np.testing.assert_allclose(cam.project([[0.0, 0.0, 0.0]]), [[319.5, 239.5]], atol=1e-12)


def test_matrix_reproduces_projection():
    X = head_points(12)
    for cam in cameras():
        P = cam.matrix
        assert P.shape == (3, 4)
        q = np.column_stack([X, np.ones(len(X))]) @ P.T
        np.testing.assert_allclose(q[:, :2] / q[:, 2:], cam.project(X), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ProjectiveCamera(P).project(X), cam.project(X), atol=1e-9)


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_batch_projection_equals_loop(cam):
    Xb = RNG.normal(scale=0.5, size=(4, 7, 3))
    xb = cam.project(Xb)
    Jp, Jx = cam.jacobian_params(Xb), cam.jacobian_points(Xb)
    assert xb.shape == (4, 7, 2)
    assert Jp.shape == (4, 7, 2, cam.n_params) and Jx.shape == (4, 7, 2, 3)
    for b in range(4):
        np.testing.assert_array_equal(xb[b], cam.project(Xb[b]))
        np.testing.assert_allclose(Jp[b], cam.jacobian_params(Xb[b]), rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(Jx[b], cam.jacobian_points(Xb[b]), rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_params_round_trip(cam):
    p = cam.params
    assert p.shape == (cam.n_params,)
    assert cam.n_params == {WeakPerspectiveCamera: 6, ProjectiveCamera: 12}.get(
        type(cam), 7 if getattr(cam, "estimate_focal", False) else 6)
    cam2 = cam.with_params(p)
    assert type(cam2) is type(cam)
    np.testing.assert_array_equal(cam2.params, p)
    with pytest.raises(InputError, match="shape"):
        cam.with_params(np.zeros(cam.n_params + 1))


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_jacobian_params_matches_finite_differences(cam):
    X = head_points(10)
    J = cam.jacobian_params(X)
    Jn = numeric_jacobian(lambda p: cam.with_params(p).project(X), cam.params)
    assert J.shape == (10, 2, cam.n_params)
    assert rel_err(J, Jn) < 1e-6


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_jacobian_points_matches_finite_differences(cam):
    X = head_points(10)
    J = cam.jacobian_points(X)
    # derivative of point n's projection w.r.t. point n (points are independent)
    Jn = numeric_jacobian(lambda v: cam.project(v.reshape(-1, 3)), X.ravel())
    Jn = Jn.reshape(10, 2, 10, 3)[np.arange(10), :, np.arange(10)]
    assert J.shape == (10, 2, 3)
    assert rel_err(J, Jn) < 1e-6


def test_jacobian_params_at_zero_rotation():
    cam = PinholeCamera([0.0, 0.0, 0.0], [0.0, 0.0, 5.0], 500.0, [0.0, 0.0], estimate_focal=True)
    X = head_points(5)
    Jn = numeric_jacobian(lambda p: cam.with_params(p).project(X), cam.params)
    assert rel_err(cam.jacobian_params(X), Jn) < 1e-6


def test_camera_validation():
    with pytest.raises(InputError, match="scale"):
        WeakPerspectiveCamera(FRONTAL_RVEC, -1.0, [0, 0])
    with pytest.raises(InputError, match="focal_length"):
        PinholeCamera(FRONTAL_RVEC, [0, 0, 1], 0.0, [0, 0])
    with pytest.raises(InputError, match="rvec"):
        PinholeCamera([0, 0], [0, 0, 1], 10.0, [0, 0])
    with pytest.raises(InputError, match="rank"):
        ProjectiveCamera(np.zeros((3, 4)))
    with pytest.raises(InputError, match="3D points"):
        FRONT.project(np.zeros((4, 2)))


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_dict_is_json_and_round_trips(cam):
    d = json.loads(json.dumps(cam.to_dict()))
    assert {"model", "matrix", "rvec", "yaw", "pitch", "roll", "translation"} <= set(d)
    cam2 = camera_from_dict(d)
    X = head_points(5)
    np.testing.assert_allclose(cam2.project(X), cam.project(X), atol=1e-9)
    np.testing.assert_allclose(cam2.params, cam.params, atol=1e-12)
    if not isinstance(cam, ProjectiveCamera):
        np.testing.assert_allclose((d["yaw"], d["pitch"], d["roll"]), (25, -10, 5), atol=1e-9)


def test_to_dict_contents():
    d = FRONT.to_dict()
    assert d["focal_length"] == 1000.0 and d["translation"] == [0.0, 0.0, 10.0]
    assert np.allclose([d["yaw"], d["pitch"], d["roll"]], 0.0)
    w = WeakPerspectiveCamera(FRONTAL_RVEC, 3.0, [1, 2]).to_dict()
    assert w["scale"] == 3.0 and w["translation"] == [1.0, 2.0]
    a = ProjectiveCamera(WeakPerspectiveCamera(FRONTAL_RVEC, 3.0, [1, 2]).matrix).to_dict()
    assert a["rvec"] is None  # affine camera: no K R t decomposition


def test_camera_from_dict_errors():
    with pytest.raises(InputError, match="unknown camera model"):
        camera_from_dict({"model": "fisheye"})
    with pytest.raises(InputError, match="scale"):
        camera_from_dict({"model": "weak_perspective", "rvec": [0, 0, 0], "translation": [0, 0]})
    with pytest.raises(InputError, match="mapping"):
        camera_from_dict([1, 2])


# ----------------------------------------------------------------------------- DLT


def synthetic_camera():
    K = np.array([[1100.0, 2.0, 310.0], [0.0, 1050.0, 250.0], [0.0, 0.0, 1.0]])
    R = rotation_from_euler(35, -15, 20)
    t = np.array([0.3, -0.1, 9.0])
    return K, R, t, K @ np.column_stack([R, t])


def test_dlt_recovers_camera_up_to_scale():
    K, R, t, P = synthetic_camera()
    X = head_points(20)
    x = ProjectiveCamera(P).project(X)
    Pe = estimate_projective_dlt(X, x)
    a, b = Pe / np.linalg.norm(Pe), P / np.linalg.norm(P)
    assert np.abs(a - np.sign(np.sum(a * b)) * b).max() < 1e-8
    assert np.abs(ProjectiveCamera(Pe).project(X) - x).max() < 1e-6
    # normalisation: unit third row of M, det M > 0, so P[2] @ X~ is the depth
    assert np.linalg.norm(Pe[2, :3]) == pytest.approx(1.0)
    assert np.linalg.det(Pe[:, :3]) > 0
    depth = X @ R[2] + t[2]
    np.testing.assert_allclose(np.column_stack([X, np.ones(20)]) @ Pe[2], depth, rtol=1e-8)


def test_dlt_weights_drop_outliers():
    _, _, _, P = synthetic_camera()
    X = head_points(15)
    x = ProjectiveCamera(P).project(X)
    x_bad = x.copy()
    x_bad[:3] += 50.0
    w = np.ones(15)
    w[:3] = 0.0
    Pe = estimate_projective_dlt(X, x_bad, weights=w)
    assert np.abs(ProjectiveCamera(Pe).project(X) - x).max() < 1e-6
    Pu = estimate_projective_dlt(X, x_bad)
    assert np.abs(ProjectiveCamera(Pu).project(X) - x).max() > 1.0


def test_dlt_noise_gives_small_reprojection_error():
    _, _, _, P = synthetic_camera()
    rng = np.random.default_rng(1)
    X = head_points(60, rng)
    x = ProjectiveCamera(P).project(X)
    Pe = estimate_projective_dlt(X, x + rng.normal(scale=0.5, size=x.shape))
    assert reprojection_rmse(ProjectiveCamera(Pe), X, x) < 0.5


def test_dlt_input_errors():
    _, _, _, P = synthetic_camera()
    X = head_points(10)
    x = ProjectiveCamera(P).project(X)
    with pytest.raises(InputError, match="at least 6"):
        estimate_projective_dlt(X[:5], x[:5])
    with pytest.raises(InputError, match="at least 6"):
        estimate_projective_dlt(X, x, weights=[1, 1, 1, 1, 1, 0, 0, 0, 0, 0])
    Xn = X.copy()
    Xn[2, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        estimate_projective_dlt(Xn, x)
    xn = x.copy()
    xn[0, 0] = np.inf
    with pytest.raises(InputError, match="NaN"):
        estimate_projective_dlt(X, xn)
    Xp = X.copy()
    Xp[:, 2] = 0.3 * Xp[:, 0] - 0.2 * Xp[:, 1] + 1.0  # one plane
    with pytest.raises(InputError, match="coplanar"):
        estimate_projective_dlt(Xp, ProjectiveCamera(P).project(Xp))
    Xl = np.outer(np.linspace(-1, 1, 10), [0.3, 0.5, 0.2]) + [0.1, 0.0, 0.2]
    with pytest.raises(InputError, match="collinear"):
        estimate_projective_dlt(Xl, ProjectiveCamera(P).project(Xl))
    with pytest.raises(InputError, match="image points are collinear"):
        estimate_projective_dlt(X, np.column_stack([x[:, 0], 2 * x[:, 0] + 1]))
    with pytest.raises(InputError, match="coincide"):
        estimate_projective_dlt(np.ones((8, 3)), np.ones((8, 2)))
    with pytest.raises(InputError, match="image points"):
        estimate_projective_dlt(X, x[:9])
    with pytest.raises(InputError, match="weights"):
        estimate_projective_dlt(X, x, weights=-np.ones(10))


# ----------------------------------------------------------------------------- decomposition


def test_decomposition_recovers_K_R_t():
    K, R, t, P = synthetic_camera()
    for scale in (1.0, -3.7, 1e-3):
        Ke, Re, te = decompose_projective(scale * P)
        np.testing.assert_allclose(Ke, K, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(Re, R, atol=1e-12)
        np.testing.assert_allclose(te, t, atol=1e-12)
        assert np.linalg.det(Re) == pytest.approx(1.0)
        assert np.all(np.diag(Ke) > 0)


def test_decomposition_of_dlt_estimate():
    K, R, t, P = synthetic_camera()
    X = head_points(20)
    Ke, Re, te = decompose_projective(estimate_projective_dlt(X, ProjectiveCamera(P).project(X)))
    np.testing.assert_allclose(Ke, K, rtol=1e-7, atol=1e-5)
    np.testing.assert_allclose(Re, R, atol=1e-8)
    np.testing.assert_allclose(te, t, atol=1e-7)


def test_decomposition_rejects_affine_camera():
    with pytest.raises(InputError, match="not a finite camera"):
        decompose_projective(WeakPerspectiveCamera(FRONTAL_RVEC, 2.0, [0, 0]).matrix)
    with pytest.raises(InputError):
        decompose_projective(np.ones((3, 3)))


def test_decompose_projective_of_a_scaled_negated_pinhole():
    cam = PinholeCamera(pose_rvec(-40, 10, 3), [0.2, 0.1, 7.0], 850.0, [300.0, 200.0])
    K, R, t = decompose_projective(-2.0 * cam.matrix)
    np.testing.assert_allclose(R, cam.R, atol=1e-10)
    np.testing.assert_allclose(t, cam.t, atol=1e-10)
    np.testing.assert_allclose(K, cam.K, atol=1e-9)


# ----------------------------------------------------------------------------- estimators


def test_weak_perspective_recovered_exactly():
    cam = WeakPerspectiveCamera(pose_rvec(-30, 15, -8), 140.0, [300.0, 260.0])
    X = head_points(15)
    est = estimate_weak_perspective(X, cam.project(X))
    np.testing.assert_allclose(est.params, cam.params, atol=1e-9)


def test_weak_perspective_errors():
    X = head_points(6)
    with pytest.raises(InputError, match="at least 4"):
        estimate_weak_perspective(X[:3], np.zeros((3, 2)))
    X[:, 2] = 0.0
    with pytest.raises(InputError, match="coplanar"):
        estimate_weak_perspective(X, X[:, :2] * 10)


@pytest.mark.parametrize("pose", [(0, 0, 0), (40, -20, 10), (-60, 25, -30)])
def test_estimate_pinhole_recovers_pose(pose):
    cam = PinholeCamera.for_image(pose_rvec(*pose), [0.15, -0.1, 6.0], 800.0, 640, 480)
    X = head_points(25)
    x = cam.project(X)
    est = estimate_pinhole(X, x, 800.0, cam.principal_point)
    assert not est.estimate_focal
    # rotations, not vectors: a frontal face's rvec is ±π about x, either way
    np.testing.assert_allclose(est.R, cam.R, atol=1e-6)
    np.testing.assert_allclose(est.t, cam.t, atol=1e-6)
    np.testing.assert_allclose(euler_from_rotation(est.R), pose, atol=1e-6)
    assert reprojection_rmse(est, X, x) < 1e-6


def test_estimate_pinhole_with_focal_length():
    cam = PinholeCamera.for_image(pose_rvec(20, 10, -5), [0.1, 0.1, 5.0], 700.0, 640, 480)
    X = head_points(25)
    est = estimate_pinhole(X, cam.project(X), None, cam.principal_point)
    assert est.estimate_focal and est.n_params == 7
    assert est.focal_length == pytest.approx(700.0, rel=1e-6)
    np.testing.assert_allclose(est.params[:6], cam.params, atol=1e-6)


def test_estimate_pinhole_candide_model():
    from candidefit.model.lookup import load_model

    try:
        model = load_model()
    except Exception as e:  # pragma: no cover - shared data missing
        pytest.skip(f"CANDIDE-3 model not available: {e}")
    X = model.vertices[model.used_vertices] if hasattr(model, "used_vertices") else model.vertices
    cam = PinholeCamera.for_image(pose_rvec(30, -10, 5), [0.0, 0.0, 8.0], 1000.0, 800, 600)
    x = cam.project(X)
    est = estimate_pinhole(X, x, 1000.0, cam.principal_point)
    np.testing.assert_allclose(est.params, cam.params, atol=1e-6)
    rng = np.random.default_rng(3)
    noisy = estimate_pinhole(X, x + rng.normal(scale=1.0, size=x.shape), 1000.0,
                             cam.principal_point, loss="huber", f_scale=2.0)
    np.testing.assert_allclose(euler_from_rotation(noisy.R), (30, -10, 5), atol=2.0)


def test_estimate_pinhole_errors():
    X = head_points(8)
    with pytest.raises(InputError, match="principal_point"):
        estimate_pinhole(X, X[:, :2], 800.0, None)
    with pytest.raises(InputError, match="at least 6"):
        estimate_pinhole(X[:5], X[:5, :2], None, [0, 0])
    with pytest.raises(InputError, match="focal_length"):
        estimate_pinhole(X, X[:, :2], -1.0, [0, 0])


# ----------------------------------------------------------------------------- the Camera API


def exact_points(cam, n=20, rng=None):
    """Head-sized points and their exact projections by ``cam``."""
    X = head_points(n, rng or np.random.default_rng(7))
    return X, cam.project(X)


def test_registry_and_kinds():
    assert CAMERAS == {"weak": WeakPerspectiveCamera, "pinhole": PinholeCamera, "projective": ProjectiveCamera}
    assert [c.min_points for c in CAMERAS.values()] == [4, 4, 6]
    for kind, cls in CAMERAS.items():
        assert camera_class(kind) is cls and cls.kind == kind
    with pytest.raises(InputError, match="camera must be one of weak, pinhole, projective") as e:
        camera_class("fisheye")
    assert e.value.param == "camera"
    with pytest.raises(InputError):
        camera_class(None)


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_cameras_implement_the_protocol(cam):
    """Every method of the Camera protocol with its parameters, every class attribute of its type
    (isinstance against the runtime-checkable protocol looks for the names only)."""
    assert protocol_mismatches(cam, Camera) == []
    assert CAMERAS[cam.kind] is type(cam)

    class Changed(type(cam)):  # what the check catches
        min_points = "six"

        def project(self, X, clip):
            return X

    assert protocol_mismatches(Changed.__new__(Changed), Camera) == [
        "min_points: not a int", "project(self, X, clip) is not project(self, X: 'Any') -> 'np.ndarray'"]


def test_weak_estimate_recovers_camera():
    cam = WeakPerspectiveCamera(pose_rvec(-30, 15, -8), 140.0, [300.0, 260.0])
    X, x = exact_points(cam)
    est = WeakPerspectiveCamera.estimate(X, x)
    assert type(est) is WeakPerspectiveCamera
    np.testing.assert_allclose(est.params, cam.params, atol=1e-9)
    with pytest.raises(InputError, match="at least 4"):
        WeakPerspectiveCamera.estimate(X[:3], x[:3])
    with pytest.raises(TypeError, match="focal_length"):  # no keyword it would ignore
        WeakPerspectiveCamera.estimate(X, x, focal_length=5.0)


def test_pinhole_estimate_recovers_camera_with_image_centre():
    cam = PinholeCamera.for_image(pose_rvec(35, -12, 6), [0.1, -0.05, 6.0], 800.0, 640, 480)
    X, x = exact_points(cam)
    est = PinholeCamera.estimate(X, x, image_size=(640, 480), focal_length=800.0)
    np.testing.assert_array_equal(est.principal_point, [319.5, 239.5])
    assert not est.estimate_focal and est.focal_range is None
    np.testing.assert_allclose(est.params, cam.params, atol=1e-6)
    # an explicit principal point wins over the image centre
    cam2 = PinholeCamera(cam.rvec, cam.t, 800.0, [300.0, 250.0])
    est2 = PinholeCamera.estimate(X, cam2.project(X), image_size=(640, 480), focal_length=800.0,
                                  principal_point=(300.0, 250.0))
    np.testing.assert_allclose(est2.params, cam2.params, atol=1e-6)
    with pytest.raises(InputError, match="image_size") as e:
        PinholeCamera.estimate(X, x, focal_length=800.0)
    assert e.value.param == "image_size"


def test_pinhole_estimate_focal_length_within_range():
    cam = PinholeCamera.for_image(pose_rvec(20, 10, -5), [0.1, 0.1, 5.0], 700.0, 640, 480)
    X, x = exact_points(cam, 25)
    est = PinholeCamera.estimate(X, x, image_size=(640, 480), focal_range=(64.0, 19200.0))
    assert est.estimate_focal and est.focal_range == (64.0, 19200.0)
    assert est.focal_length == pytest.approx(700.0, rel=1e-6)
    np.testing.assert_allclose(est.params[:6], cam.params, atol=1e-6)
    # a range below the true focal length: the estimate stops at its upper bound
    low = PinholeCamera.estimate(X, x, image_size=(640, 480), focal_range=(100.0, 500.0))
    assert low.focal_length == pytest.approx(500.0, rel=1e-9)
    assert low.bounds()[1][6] == 500.0
    # estimating the focal length needs 6 points
    with pytest.raises(InputError, match="at least 6"):
        PinholeCamera.estimate(X[:5], x[:5], image_size=(640, 480))
    with pytest.raises(InputError, match="focal_range") as e:
        PinholeCamera.estimate(X, x, image_size=(640, 480), focal_range=(500.0, 100.0))
    assert e.value.param == "focal_range"


def test_projective_estimate_recovers_camera():
    _, _, _, P = synthetic_camera()
    X, x = exact_points(ProjectiveCamera(P))
    for validate in (True, False):
        est = ProjectiveCamera.estimate(X, x, validate=validate)
        a, b = est.P / np.linalg.norm(est.P), P / np.linalg.norm(P)
        assert np.abs(a - np.sign(np.sum(a * b)) * b).max() < 1e-8
    with pytest.raises(InputError, match="at least 6"):
        ProjectiveCamera.estimate(X[:5], x[:5])
    with pytest.raises(TypeError, match="image_size"):
        ProjectiveCamera.estimate(X, x, image_size=(640, 480))


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_stepped_zero_is_the_camera(cam):
    same = cam.stepped(np.zeros(cam.n_params))
    assert type(same) is type(cam)
    np.testing.assert_array_equal(same.params, cam.params)
    np.testing.assert_array_equal(same.matrix, cam.matrix)
    assert same.to_dict() == cam.to_dict()
    d = RNG.normal(scale=1e-3, size=cam.n_params)
    np.testing.assert_allclose(cam.stepped(d).params, cam.params + d, rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="delta") as e:
        cam.stepped(np.zeros(cam.n_params + 1))
    assert e.value.param == "delta"


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_stepped_keeps_bounds(cam):
    lower, upper = cam.bounds()
    assert lower.shape == upper.shape == (cam.n_params,)
    assert np.all(lower <= cam.params) and np.all(cam.params <= upper)
    rng = np.random.default_rng(11)
    for _ in range(20):
        try:
            new = cam.stepped(rng.normal(scale=1000.0, size=cam.n_params))
        except InputError:
            continue
        assert np.all(lower <= new.params) and np.all(new.params <= upper)
        assert np.all(new.bounds()[0] == lower) and np.all(new.bounds()[1] == upper)


def test_stepped_clips_focal_length_and_rejects_invalid_steps():
    rvec = pose_rvec(10, 0, 0)
    ranged = PinholeCamera(rvec, [0, 0, 8.0], 900.0, [0, 0], estimate_focal=True, focal_range=(450.0, 1800.0))
    up = np.zeros(7)
    up[6] = 5000.0
    assert ranged.stepped(up).focal_length == 1800.0
    assert ranged.stepped(-up).focal_length == 450.0
    assert ranged.stepped(up).focal_range == (450.0, 1800.0)
    free = PinholeCamera(rvec, [0, 0, 8.0], 900.0, [0, 0], estimate_focal=True)
    assert free.bounds()[0][6] == 0.0 and free.bounds()[1][6] == np.inf
    with pytest.raises(InputError, match="focal length"):
        free.stepped(-up)
    weak = WeakPerspectiveCamera(rvec, 100.0, [0, 0])
    assert weak.bounds()[0][3] == 0.0
    with pytest.raises(InputError, match="scale"):
        weak.stepped([0, 0, 0, -100.0, 0, 0])
    with pytest.raises(InputError, match="finite"):
        weak.stepped([np.nan, 0, 0, 0, 0, 0])
    proj = ProjectiveCamera(ranged.matrix)
    assert np.all(np.isinf(proj.bounds()[0])) and np.all(np.isinf(proj.bounds()[1]))
    # no rank check on the fast path (the solver checks the cost)
    assert np.linalg.matrix_rank(proj.stepped(-proj.params).P) == 0


def test_decomposed_projective_camera_has_the_pinhole_camera_coordinates():
    X = head_points(10)
    pin = PinholeCamera(pose_rvec(25, -10, 5), [0.1, -0.2, 8.0], 900.0, [319.5, 239.5])
    _, R, t = decompose_projective(-3.0 * pin.matrix)  # any scale, either sign
    np.testing.assert_allclose(X @ R.T + t, X @ pin.R.T + pin.t, atol=1e-10)
    np.testing.assert_allclose((X @ R.T + t)[:, 2], pin.depth(X), atol=1e-10)
    weak = WeakPerspectiveCamera(pose_rvec(25, -10, 5), 120.0, [320.0, 240.0])
    with pytest.raises(InputError, match="not a finite camera"):
        decompose_projective(weak.matrix)


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_linearize_matches_finite_differences(cam):
    X = head_points(8)
    x, Jx, Jp = cam.linearize(X)
    np.testing.assert_allclose(x, cam.project(X), rtol=1e-14, atol=1e-12)
    Jp_n = numeric_jacobian(lambda p: cam.with_params(p).project(X), cam.params)
    Jx_n = numeric_jacobian(lambda v: cam.project(v.reshape(-1, 3)), X.ravel())
    Jx_n = Jx_n.reshape(8, 2, 8, 3)[np.arange(8), :, np.arange(8)]
    assert Jp.shape == (8, 2, cam.n_params) and Jx.shape == (8, 2, 3)
    assert rel_err(Jp, Jp_n) < 1e-6
    assert rel_err(Jx, Jx_n) < 1e-6
    # the Jacobian of stepped() is the same: a small step moves the projections by J delta
    d = RNG.normal(scale=1e-6, size=cam.n_params)
    np.testing.assert_allclose(cam.stepped(d).project(X) - x, Jp @ d, rtol=1e-3, atol=1e-9)


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_camera_from_dict_round_trips_with_focal_range(cam):
    back = camera_from_dict(json.loads(json.dumps(cam.to_dict())))
    assert type(back) is type(cam)
    assert back.to_dict() == cam.to_dict()
    np.testing.assert_array_equal(back.params, cam.params)
    np.testing.assert_array_equal(back.bounds()[0], cam.bounds()[0])
    np.testing.assert_array_equal(back.bounds()[1], cam.bounds()[1])
    if cam.kind == "pinhole":
        assert back.focal_range == cam.focal_range
        assert back.estimate_focal == cam.estimate_focal


def test_focal_range_is_kept_and_validated():
    cam = cameras()[3]
    assert cam.focal_range == (450.0, 1800.0)
    assert cam.with_params(cam.params).focal_range == (450.0, 1800.0)
    assert cam.to_dict()["focal_range"] == [450.0, 1800.0]
    assert cameras()[1].to_dict()["focal_range"] is None
    for bad in [(0.0, 10.0), (10.0, 5.0), (1.0, np.inf), (1.0,), "ab"]:
        with pytest.raises(InputError, match="focal_range") as e:
            PinholeCamera(FRONTAL_RVEC, [0, 0, 8.0], 900.0, [0, 0], True, bad)
        assert e.value.param == "focal_range"


def test_skew_is_the_cross_product():
    v, u = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(v), u), np.cross(v, u), atol=1e-14)
    np.testing.assert_array_equal(skew([1.0, 2.0, 3.0]), [[0, -3, 2], [3, 0, -1], [-2, 1, 0]])


# --- the pinhole pose by Levenberg-Marquardt --------------------------------------------------

def _pinhole_gradient(cam, X, x):
    """``J^T r`` of ``1/2 |project(X) - x|²`` over ``cam.params`` and the cost."""
    r = (cam.project(X) - x).ravel()
    J = cam.jacobian_params(X).reshape(r.size, -1)
    return J.T @ r, 0.5 * float(r @ r)


@pytest.mark.parametrize("estimate_focal", [False, True])
def test_pinhole_estimate_is_the_least_squares_optimum(estimate_focal):
    """Noisy points: the estimate is a stationary point of the reprojection error (Eq. of the
    squared error's gradient J^T r = 0) and equals scipy's tightly converged least squares."""
    import scipy.optimize

    cam = PinholeCamera.for_image(pose_rvec(25, -10, 4), [0.05, -0.1, 4.0], 800.0, 640, 480)
    X, x = exact_points(cam, 40)
    x = x + np.random.default_rng(11).normal(0, 2.0, x.shape)
    est = estimate_pinhole(X, x, None if estimate_focal else 800.0, cam.principal_point)
    assert est.estimate_focal == estimate_focal
    g, cost = _pinhole_gradient(est, X, x)
    assert cost > 10.0  # a noisy fit, not an exact one
    J = est.jacobian_params(X).reshape(-1, est.n_params)
    # the gradient in units of each parameter's own curvature is at rounding level
    assert np.all(np.abs(g) / np.linalg.norm(J, axis=0) < 1e-9 * math.sqrt(cost))

    def fun(p):
        return (est.with_params(p).project(X) - x).ravel()

    ref = scipy.optimize.least_squares(fun, est.params + 1e-3, jac=lambda p: est.with_params(p).jacobian_params(X)
                                       .reshape(-1, est.n_params), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(est.params, ref.x, rtol=1e-7, atol=1e-9)
    assert est.depth(X).min() > 0


def test_normalized_rotvec_same_rotation_within_pi():
    """A rotation vector beyond π becomes the vector of the same rotation with |r| <= π (batches
    too); one within π is returned as given."""
    r = np.array([[3.1, 0.2, 0.7], [0.0, 0.0, 2 * math.pi + 0.1], [0.0, -7.0, 0.0], [0.1, 0.2, -0.3]])
    n = normalized_rotvec(r)
    assert np.all(np.linalg.norm(n, axis=-1) <= math.pi + 1e-15)
    np.testing.assert_allclose(rotation_matrix(n), rotation_matrix(r), atol=1e-14)
    np.testing.assert_allclose(n[1], [0.0, 0.0, 0.1], atol=1e-15)
    np.testing.assert_array_equal(n[3], r[3])
    inside = np.array([0.0, 0.0, math.pi])
    assert normalized_rotvec(inside) is inside
    assert rotation_angle(rotation_matrix([0.0, 0.0, 0.3]), rotation_matrix([0.0, 0.0, -0.2])) == pytest.approx(0.5)


@pytest.mark.parametrize("cls", [WeakPerspectiveCamera, PinholeCamera])
def test_camera_rvec_normalised_where_produced(cls):
    """Construction, normalized() and JSON (to_dict, from_dict) give |rvec| <= π; the
    optimisers' iterates (with_params, stepped) keep the vector as given."""
    far = np.array([3.0, 0.5, 0.4])  # |r| = 3.07, just below π
    cam = (WeakPerspectiveCamera(far, 1.0, [0.0, 0.0]) if cls is WeakPerspectiveCamera
           else PinholeCamera(far, [0.0, 0.0, 5.0], 700.0, [319.5, 239.5]))
    step = np.zeros(cam.n_params)
    step[:3] = 0.2 * far / np.linalg.norm(far)  # past π along the axis
    stepped = cam.stepped(step)
    np.testing.assert_array_equal(stepped.rvec, far + step[:3])
    assert np.linalg.norm(stepped.normalized().rvec) <= math.pi
    assert rotation_angle(stepped.normalized().R, stepped.R) < 1e-12
    p = cam.params + step
    raw = cam.with_params(p)
    np.testing.assert_array_equal(raw.params, p)
    assert np.linalg.norm(raw.normalized().rvec) <= math.pi
    d = raw.to_dict()
    assert np.linalg.norm(d["rvec"]) <= math.pi
    back = camera_from_dict(json.loads(json.dumps(d)))
    assert np.linalg.norm(back.rvec) <= math.pi
    assert np.linalg.norm(back.to_dict()["rvec"]) <= math.pi
    np.testing.assert_allclose(back.R, raw.R, atol=1e-14)
    wrapped = dataclasses.replace(cam, rvec=far * (1 + 2 * math.pi / np.linalg.norm(far)))
    np.testing.assert_allclose(wrapped.rvec, far, atol=1e-14)


def test_pinhole_estimate_best_start_and_robust_loss():
    """A far-off ``initial`` start does not change the optimum; a Huber loss (scipy) down-weights a
    gross outlier that pulls the squared-error pose away."""
    cam = PinholeCamera.for_image(pose_rvec(-30, 5, 10), [0.0, 0.05, 5.0], 700.0, 640, 480)
    X, x = exact_points(cam, 30)
    x = x + np.random.default_rng(5).normal(0, 0.5, x.shape)
    plain = estimate_pinhole(X, x, 700.0, cam.principal_point)
    far = PinholeCamera(pose_rvec(60, 40, -30), [1.0, -1.0, 50.0], 700.0, cam.principal_point)
    with_initial = estimate_pinhole(X, x, 700.0, cam.principal_point, initial=far)
    np.testing.assert_allclose(with_initial.params, plain.params, rtol=1e-12, atol=1e-12)
    bad = x.copy()
    bad[0] += [150.0, -120.0]
    linear = estimate_pinhole(X, bad, 700.0, cam.principal_point)
    huber = estimate_pinhole(X, bad, 700.0, cam.principal_point, loss="huber", f_scale=2.0)
    for est in (plain, with_initial, linear, huber):
        assert np.linalg.norm(est.rvec) <= math.pi
    # the rotations compared by their geodesic angle: near 180 degrees (a face seen from the front)
    # one rotation has two opposite vectors, |r| <= π on either side of the wrap
    rot_linear, rot_huber = (rotation_angle(est.R, cam.R) for est in (linear, huber))
    t_linear, t_huber = (np.linalg.norm(est.t - cam.t) for est in (linear, huber))
    assert rot_huber < 0.2 * rot_linear and t_huber < 0.2 * t_linear
    assert math.degrees(rot_huber) < 0.5



# ----------------------------------------------------------------------------- one damped Gauss-Newton


def _noisy(cam, n=40, seed=11, noise=2.0):
    rng = np.random.default_rng(seed)
    X = head_points(n, rng)
    return X, cam.project(X) + rng.normal(scale=noise, size=(n, 2)), rng


#: To convergence: until a step lowers the cost by at most 1e-15 (relative), or 10 tenfold dampings
#: of a step find no decrease (rounding level).
_CONVERGED = StoppingRule(max_steps=200, max_tries=10, rtol=1e-15)


def _lu_solve(H, g, mu):
    """The damped Gauss–Newton step ``δ = −(H + μ·diag H + 1e-12 I)⁻¹ g``."""
    return -np.linalg.solve(H + np.diag(mu * np.diag(H) + 1e-12), g)


@pytest.mark.parametrize("cam", cameras()[:4], ids=CAMERA_IDS[:4])
def test_refine_camera_converged_matches_scipy_least_squares(cam):
    """To convergence, the one damped Gauss-Newton loop finds scipy's optimum (noisy points,
    a start off by ~5% in every parameter)."""
    import scipy.optimize

    X, x, rng = _noisy(cam)
    start = cam.stepped(rng.normal(scale=0.05, size=cam.n_params) * np.maximum(np.abs(cam.params), 1.0))
    lo, hi = cam.bounds()
    res = scipy.optimize.least_squares(lambda p: (cam.with_params(p).project(X) - x).ravel(),
                                       start.params, bounds=(np.where(lo == 0, 1e-6, lo), hi), method="trf",
                                       x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=2000)
    ours = refine_camera(start, X, x, _CONVERGED, _lu_solve)
    assert type(ours) is type(cam)
    cost = float(np.sum((ours.project(X) - x) ** 2))
    assert cost == pytest.approx(2 * res.cost, rel=1e-11)
    np.testing.assert_allclose(ours.params, res.x, rtol=1e-7, atol=1e-9)


class _CountingSolve:
    """:func:`_lu_solve`, counting its calls and the distinct linearisations (``H``) it saw."""

    def __init__(self):
        self.calls, self.linearisations, self._last = 0, 0, None

    def __call__(self, H, g, mu):
        self.calls += 1
        if self._last is None or not np.array_equal(H, self._last):
            self.linearisations, self._last = self.linearisations + 1, H.copy()
        return _lu_solve(H, g, mu)


class _Invalid(WeakPerspectiveCamera):
    """A weak-perspective camera every step of which leaves the valid parameters."""

    def stepped(self, delta):
        raise InputError("scale must be positive")


def test_invalid_step_is_rejected():
    cam = _Invalid(pose_rvec(10, 0, 0), 100.0, [0.0, 0.0])
    X, x, _ = _noisy(cam)
    count = _CountingSolve()
    rule = StoppingRule(max_steps=3, max_tries=8)
    assert refine_camera(cam, X, x, rule, count) is cam
    assert (count.calls, count.linearisations) == (8, 1)  # 8 rejected tries, then no decrease: stop


def test_relative_decrease_rule_of_best_weak_perspective():
    """A/A6's camera (rtol 1e-6, the compiled Cholesky): within 1e-6 of the converged optimum's
    cost, in fewer linearisations; with rtol 0 and enough steps, the optimum itself."""
    from candidefit.fit.procedures import WEAK_REFINE, best_weak_perspective

    cam = cameras()[0]
    X, x, rng = _noisy(cam, noise=4.0)
    start = cam.stepped(rng.normal(scale=0.1, size=cam.n_params) * np.maximum(np.abs(cam.params), 1.0))
    best = refine_camera(start, X, x, _CONVERGED, _lu_solve)
    c_best = reprojection_rmse(best, X, x)
    fast = best_weak_perspective(X, x, start)
    assert c_best <= reprojection_rmse(fast, X, x) <= c_best * (1 + 1e-6)
    n_fast, n_conv = _CountingSolve(), _CountingSolve()
    refine_camera(start, X, x, WEAK_REFINE, n_fast)
    refine_camera(start, X, x, _CONVERGED, n_conv)
    assert n_fast.linearisations < n_conv.linearisations
    one = _CountingSolve()
    refine_camera(start, X, x, StoppingRule(max_steps=1, max_tries=8), solve=one)
    assert one.linearisations == 1


def test_damped_step_damping():
    """μ grows tenfold per rejected try, shrinks tenfold (floored) after the accepted one."""
    from candidefit.geometry.gauss_newton import damped_step

    seen = []

    def solve(mu):
        seen.append(mu)
        return np.array([mu])

    state, mu = damped_step(solve, lambda d: "ok" if len(seen) == 3 else None, 1e-3, 8, 1e-9)
    assert state == "ok" and len(seen) == 3  # three tries
    assert seen == pytest.approx([1e-3, 1e-2, 1e-1]) and mu == pytest.approx(1e-2)
    seen.clear()
    assert damped_step(solve, lambda d: None, 1.0, 4) == (None, 1e4) and len(seen) == 4
    assert damped_step(solve, lambda d: "ok", 1e-9, 8, 1e-9)[1] == 1e-9
