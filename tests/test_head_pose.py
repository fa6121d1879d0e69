"""The head pose (candidefit.geometry.head_pose and FitResult's pose): exact on an exact view,
right on the AFLW2000-3D faces whose ground truth is exact, its frame derived from the models."""

from __future__ import annotations

import csv
import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError
from candidefit.fit.camera_step import FRONTAL_TILT_DEG, R_HEAD, SE_DEPTH_SD, head_angles
from candidefit.fit.fitter import Fitter
from candidefit.fit.schemes import get_scheme
from candidefit.geometry.head_pose import head_pose
from candidefit.geometry.rotations import R_FRONTAL, euler_from_rotation, rotation_from_euler, yaw_pitch_roll

#: the AFLW2000-3D rows whose three angles are the data set's own (README of ../shared/aflw2000)
EXACT_SOURCES = ("gt_mat", "gt_pose_para_via_sharif_csv")


def _eye_mouth_tilt_deg(point) -> float:
    """How far the plane of the outer eye corners and mouth corners (iBUG 36, 45, 48, 54) leans
    back from the model's y axis, degrees (``point(i)``: the model point of iBUG point i)."""
    d = (point(36) + point(45)) / 2 - (point(48) + point(54)) / 2
    return -math.degrees(math.atan2(d[2], d[1]))


def test_exact_orthographic_view_gives_the_pose_exactly():
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.3, (40, 3))
    R = rotation_from_euler(35.0, -12.0, 8.0)
    x = 500.0 * X @ R[:2].T + [320.0, 240.0]
    pose = head_pose(X, x, 640.0, (319.5, 239.5), frame=R_HEAD, se_floor_deg=2.0)
    np.testing.assert_allclose(pose.camera.R, R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(head_angles(pose.camera.R), head_angles(R), rtol=0, atol=1e-9)
    # the pinhole camera puts the model's origin at depth f / s, where the view shows it
    assert pose.camera.t[2] == pytest.approx(640.0 / 500.0)
    np.testing.assert_allclose(pose.camera.project(np.zeros((1, 3))), [[320.0, 240.0]], rtol=0, atol=1e-9)
    assert pose.anisotropy == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(pose.standard_errors, 2.0, rtol=1e-9)  # no residual: the floor alone


def test_standard_errors_grow_with_the_noise():
    rng = np.random.default_rng(2)
    X = rng.normal(0, 0.3, (40, 3))
    R = rotation_from_euler(20.0, 5.0, -4.0)
    x = 500.0 * X @ R[:2].T + [320.0, 240.0]
    se = [head_pose(X, x + rng.normal(0, sd, x.shape), 640.0, (319.5, 239.5), se_floor_deg=2.0).standard_errors
          for sd in (1.0, 8.0)]
    assert np.all(se[1] > se[0]) and np.all(se[0] > 2.0)


def test_depth_term_is_the_yaw_change_under_a_deeper_face():
    """On an exact view turned by yaw y, depth scaled by k turns the pose to atan(tan y / k): the
    depth term of the yaw's standard error is depth_sd · sin(2y)/2 (radians); pitch and roll keep
    none, and a frontal face none at all."""
    X = np.random.default_rng(5).normal(0, 0.3, (40, 3))
    for yaw in (0.0, 40.0):
        R = rotation_from_euler(yaw, 0.0, 0.0)
        x = 500.0 * X @ R[:2].T + [320.0, 240.0]
        se = head_pose(X, x, 640.0, (319.5, 239.5), depth_sd=0.15).standard_errors
        expected = 0.15 * math.degrees(math.sin(math.radians(2 * yaw)) / 2)
        np.testing.assert_allclose(se, [expected, 0.0, 0.0], rtol=0, atol=1e-3)


def test_the_yaw_depth_sd_is_at_least_the_spread_of_scanned_faces(model, shared_dir):
    """The SD of the depth-to-width scale (z/x) of Surrey Face Model samples, each aligned to
    CANDIDE-3's mean non-contour feature points with one scale per axis, is 0.15; the depth SD
    the yaw's standard error takes (set on AFLW2000-3D) is no smaller."""
    eos = pytest.importorskip("eos")
    from scipy.optimize import least_squares

    sfm = shared_dir / "eos-sfm"
    if not (sfm / "sfm_shape_3448.bin").is_file():
        pytest.skip("no Surrey Face Model files")
    shape_model = eos.morphablemodel.load_model(str(sfm / "sfm_shape_3448.bin")).get_shape_model()
    mapper = eos.core.LandmarkMapper(str(sfm / "ibug_to_sfm.txt"))
    scheme = get_scheme("ibug68", model)
    pairs = [(v, mapper.convert(str(i + 1))) for i, v, c in
             zip(scheme.point_indices.tolist(), scheme.vertex_indices.tolist(), scheme.contour.tolist(), strict=True)
             if not c and mapper.convert(str(i + 1)) is not None]
    C = model.vertices[[v for v, _ in pairs]]
    rows = np.ravel([[3 * int(k), 3 * int(k) + 1, 3 * int(k) + 2] for _, k in pairs])
    mean = np.asarray(shape_model.get_mean(), float)[rows]
    basis = np.asarray(shape_model.get_orthonormal_pca_basis(), float)[rows]
    sd = np.sqrt(np.asarray(shape_model.get_eigenvalues(), float))

    def depth_to_width(P):
        def res(p):
            return ((C @ Rotation.from_rotvec(p[:3]).as_matrix().T) * p[3:6] + p[6:] - P).ravel()
        p = least_squares(res, np.r_[0, 0, 0, 100, 100, 100, 0, 0, 0]).x
        return p[5] / p[3]

    rng = np.random.default_rng(0)
    ratios = [depth_to_width((mean + basis @ (sd * rng.standard_normal(sd.size))).reshape(-1, 3)) for _ in range(200)]
    assert len(pairs) == 39
    assert float(np.std(ratios)) == pytest.approx(0.15, abs=0.015) and SE_DEPTH_SD[0] >= float(np.std(ratios))
    # CANDIDE-3's depth for its width is the scanned mean's within 5%, a third of the spread
    assert depth_to_width(mean.reshape(-1, 3)) == pytest.approx(1.05, abs=0.005)


@pytest.mark.parametrize("bad", ["coplanar", "few"])
def test_degenerate_points_are_refused(bad):
    X = np.random.default_rng(3).normal(0, 0.3, (20, 3))
    x = 500.0 * X[:, :2]
    if bad == "coplanar":
        X[:, 2] = 0.0
    else:
        X, x = X[:3], x[:3]
    with pytest.raises(InputError, match="coplanar" if bad == "coplanar" else "at least 4"):
        head_pose(X, x, 640.0, (0.0, 0.0))


def test_euler_angles_are_scipys():
    """euler_from_rotation (its closed form, SciPy's conversion near gimbal lock) gives SciPy's YXZ
    angles of ``R_FRONTAL @ R``, also at and next to gimbal lock."""
    R = Rotation.random(200, random_state=4).as_matrix()
    R[:3] = rotation_from_euler([10.0, -20.0, 40.0], [90.0, -89.5, 88.9], [30.0, 5.0, -7.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # SciPy's note on gimbal lock
        want = Rotation.from_matrix(R_FRONTAL @ R).as_euler("YXZ", degrees=True)
    got = np.stack(euler_from_rotation(R), -1)
    np.testing.assert_allclose((got - want + 180.0) % 360.0 - 180.0, 0.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(yaw_pitch_roll(R[1:]), got[1:], rtol=0, atol=1e-9)  # the closed form off the lock


def test_frontal_tilt_is_candide_minus_the_scanned_mean_face(model, shared_dir):
    """FRONTAL_TILT_DEG is CANDIDE-3's eye-mouth plane tilt minus the Surrey Face Model mean's."""
    scheme = get_scheme("ibug68", model)
    vertex = dict(zip(scheme.point_indices.tolist(), scheme.vertex_indices.tolist(), strict=True))
    candide = _eye_mouth_tilt_deg(lambda i: model.vertices[vertex[i]])
    assert candide == pytest.approx(10.3, abs=0.05)
    eos = pytest.importorskip("eos")
    sfm = shared_dir / "eos-sfm"
    if not (sfm / "sfm_shape_3448.bin").is_file():
        pytest.skip("no Surrey Face Model files")
    mean = np.asarray(eos.morphablemodel.load_model(str(sfm / "sfm_shape_3448.bin")).get_shape_model().get_mean())
    mapper = eos.core.LandmarkMapper(str(sfm / "ibug_to_sfm.txt"))
    surrey = _eye_mouth_tilt_deg(lambda i: mean.reshape(-1, 3)[int(mapper.convert(str(i + 1)))].astype(float))
    assert surrey == pytest.approx(6.2, abs=0.05)
    assert FRONTAL_TILT_DEG == pytest.approx(candide - surrey, abs=0.06)
    # R_HEAD turns the model frame by that angle about x: the eye-mouth plane leans back by the SFM's
    assert np.allclose(R_HEAD[0], [1, 0, 0]) and math.degrees(math.atan2(R_HEAD[2, 1], R_HEAD[1, 1])) == \
        pytest.approx(FRONTAL_TILT_DEG)


def _aflw_exact_faces(shared_dir):
    root = shared_dir / "aflw2000"
    if not (root / "pose_gt.csv").is_file():
        pytest.skip("no AFLW2000-3D data")
    with open(root / "pose_gt.csv", newline="") as fh:
        poses = {r["id"]: r for r in csv.DictReader(fh) if r["source"] in EXACT_SOURCES}
    with open(root / "landmarks_pt3d68.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["id"] in poses]
    out = []
    for r in rows:
        xy = np.array([[float(r[f"x{i}"]), float(r[f"y{i}"])] for i in range(68)]) - 1.0  # 1-based
        p = poses[r["id"]]
        out.append((xy, *(float(p[k]) for k in ("yaw_deg", "pitch_deg", "roll_deg"))))
    return out


def test_pose_is_right_on_the_aflw_faces_with_exact_ground_truth(model, shared_dir):
    """The 11 faces of AFLW2000-3D here whose three angles are the data set's own (yaw -11° to 71°):
    the default fit's head pose within 7° of the truth on each, 2.1° mean absolute error (the pose
    read off a pinhole camera from all fitted model points: 5.7°, up to 18.8° and pitch 22° off)."""
    faces = _aflw_exact_faces(shared_dir)
    assert len(faces) == 11
    fitter = Fitter(model, "ibug68")
    flip = np.diag([1.0, -1.0, -1.0])  # OpenCV camera -> AFLW's (x right, y up, z to the camera)
    errors, abs_err = [], []
    for xy, yaw, pitch, roll in faces:
        r = fitter.fit(xy, image_size=(450, 450))
        R = flip @ r.pose.camera.R @ R_HEAD
        truth = Rotation.from_euler("ZYX", [roll, yaw, pitch], degrees=True).as_matrix().T  # Zhu's convention
        errors.append(math.degrees(Rotation.from_matrix(R.T @ truth).magnitude()))
        got = Rotation.from_matrix(R.T).as_euler("ZYX", degrees=True)[::-1]  # pitch, yaw, roll
        abs_err.append(np.abs(got - [pitch, yaw, roll]))
        assert r.pose.to_dict()["standard_errors"] is not None
        assert "pose_unreliable" not in [w.code for w in r.warnings], r.warnings  # folds or bent units may be warned of
    assert max(errors) < 7.0, np.round(errors, 1)
    assert float(np.mean(abs_err)) < 3.0


def test_the_pose_standard_errors_rank_and_cover_the_errors_on_aflw(model, shared_dir):
    """On the first 300 AFLW2000-3D protocol faces, both landmark sets: the yaw SE grows with the
    yaw error (Spearman ρ ≥ 0.4; 0.54 / 0.53 on all 987, against −0.15 / −0.20 for the former
    ×2.5 normal-equation SE), and the yaw and pitch SEs cover their errors within ±1.96 SE for
    90–98% of the faces (the pitch's 99.2% on pt3d68 before)."""
    from scipy.stats import spearmanr

    from candidefit.evaluation.aflw import _head_angles_of
    from candidefit.evaluation.aflw_data import (
        aflw_angles,
        aflw_pose_of_result,
        angle_error_deg,
        protocol_faces,
        read_aflw,
    )

    faces = protocol_faces(read_aflw(shared_dir / "aflw2000", ("pt3d68", "reannotated")).faces, 300)
    fitter = Fitter(model, "ibug68")
    for name in ("pt3d68", "reannotated"):
        err, se = [], []
        for face in faces:
            r = fitter.fit(face.landmarks[name], image_size=face.image_size)
            truth = _head_angles_of(face.pose.yaw, face.pose.pitch, face.pose.roll)
            err.append(np.abs(angle_error_deg(_head_angles_of(*aflw_angles(aflw_pose_of_result(r))), truth)))
            se.append(r.pose.standard_errors)
        err, se = np.array(err), np.array(se)
        assert spearmanr(err[:, 0], se[:, 0])[0] >= 0.4, name
        coverage = np.mean(err <= 1.96 * se, axis=0)
        assert np.all((0.90 <= coverage[:2]) & (coverage[:2] <= 0.98)), (name, coverage)
