"""Robustness of the fit layer: what fit_landmarks refuses, and the sanity checks every fit gets.

Each test is one case of the audit (issue 8): the input that crashed or passed silently, and the
behaviour it has now.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import types
import warnings

import numpy as np
import pytest

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.evaluation.synthetic import SyntheticConfig, generate_faces
from candidefit.fit import options
from candidefit.fit.camera_step import with_head_pose
from candidefit.fit.checks import FOCAL_RANGE, WARNING_CODES, FitWarning
from candidefit.fit.fitter import Fitter
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import METHODS
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import get_scheme
from candidefit.io.landmarks import read_landmarks

IMAGE_0010 = (1280, 1024)
EINSTEIN = (817, 1024)


@pytest.fixture(scope="module")
def scheme(model):
    return get_scheme("ibug68", model)


@pytest.fixture(scope="module")
def pts(shared_dir):
    """The two annotated photos' 68 points and image sizes."""
    return {"image_0010": (read_landmarks(shared_dir / "images" / "image_0010.pts"), IMAGE_0010),
            "einstein": (read_landmarks(shared_dir / "images" / "einstein.pts"), EINSTEIN)}


@pytest.fixture(scope="module")
def f10(pts):
    return pts["image_0010"][0]


def _codes(r: FitResult) -> set[str]:
    return {w.code for w in r.warnings}


def _no_runtime_warning(fn, *a, **k):
    """Call fn, failing if a RuntimeWarning escapes."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*a, **k)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]
    return out


# ---------------------------------------------------------------------------------------------
# good fits carry no warning
# ---------------------------------------------------------------------------------------------

#: The warnings the methods other than DLT-S-λ earn on clean faces: without the fold prior (or its
#: subsets) they fold the mesh or bend units far out (issue 25; the paper's point), and their
#: distorted shapes may leave no rigid turn that explains the points (``pose_unreliable``).
PLAUSIBILITY = {"mesh_folded", "extreme_units", "pose_unreliable"}


def _allowed(method: str) -> set[str]:
    return set() if method == "DLT-S-lambda" else PLAUSIBILITY


def _angle_deg(R1, R2) -> float:
    """The angle between two rotations, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R1 @ R2.T) - 1) / 2, -1.0, 1.0))))


@pytest.mark.parametrize("method", list(METHODS))
def test_annotated_photos_fit_without_warnings(model, pts, method):
    """No warning, except ``pose_unreliable`` for a method whose pose is off: more than 5° from the
    default's (A, A-WP, DLT: their unregularised shapes are distorted)."""
    for name, (f, size) in pts.items():
        r = fit_landmarks(f, "ibug68", model, image_size=size, method=method)
        assert {w.code for w in r.warnings} <= _allowed(method), (name, r.warnings)
        assert ("mesh_folded" in [w.code for w in r.warnings]) == (r.diagnostics.e_flip > 0)
        assert r.finite and r.diagnostics.converged and r.pose is not None, (name, r.warnings)
        if "pose_unreliable" in [w.code for w in r.warnings] and "extreme_units" not in [w.code for w in r.warnings]:
            # a fit that bends the face (extreme_units) may be unreliable near the default's pose too
            default = fit_landmarks(f, "ibug68", model, image_size=size)
            assert _angle_deg(r.pose.camera.R, default.pose.camera.R) > 5.0, (name, r.warnings)
        assert r.pose.to_camera(r.mesh.v_hat).shape == (model.n_vertices, 3)


def test_annotated_photos_pinhole_fits_without_warnings(model, pts):
    for name, (f, size) in pts.items():
        r = fit_landmarks(f, "ibug68", model, image_size=size, camera="pinhole")
        lo, hi = FOCAL_RANGE[0] * max(size), FOCAL_RANGE[1] * max(size)
        assert r.warnings == () and lo < r.camera.focal_length < hi, (name, r.warnings)


def test_synthetic_faces_fit_without_warnings(model, scheme):
    """Faces of the evaluation protocol at its largest noise (4 px), every method: no warning but
    the plausibility ones, among them ``pose_unreliable`` for the methods other than the default
    (whose shapes, unregularised or weak-perspective, need a stretch of more than 20% at 4 px; their
    poses are then 5-44° off) and for face 2 under DLT-S-λ: its fit folded one triangle, the
    refit without the fold (``Fitter._unfold``) needs a 24% stretch (its pose 14.8° off)."""
    faces = generate_faces(model, scheme, 3, seed=11, config=SyntheticConfig())
    for face in faces:
        for noise in (4.0,):
            for method in METHODS:
                r = fit_landmarks(face.landmarks_at(noise), scheme, model, image_size=face.image_size,
                                  method=method, contour="fixed")
                assert {w.code for w in r.warnings} <= PLAUSIBILITY, (face.index, noise, method, r.warnings)
                assert ("mesh_folded" in [w.code for w in r.warnings]) == (r.diagnostics.e_flip > 0)
                if "pose_unreliable" in [w.code for w in r.warnings]:
                    assert method != "DLT-S-lambda" or face.index == 2, (face.index, noise, method, r.warnings)
                    assert _angle_deg(r.pose.camera.R, face.camera.R) > 4.0, (face.index, method, r.warnings)


# ---------------------------------------------------------------------------------------------
# implausible faces: folds, extreme units, one outlier landmark (issue 25)
# ---------------------------------------------------------------------------------------------

def _moved(f, k, d):
    g = f.copy()
    g[k] += d
    return g


@pytest.mark.parametrize("photo", ["einstein", "image_0010"])
def test_one_landmark_moved_150_px_warns_of_folds_units_and_the_landmark(model, pts, photo):
    """The nose tip (landmark 30) moved 150 px down: the fit folds triangles and bends shape
    units to ±7 (einstein: pitch 46° instead of 0°); it said nothing. On image_0010 the refit
    without the fold (``Fitter._unfold``) may be kept: whatever stays is warned of."""
    f, size = pts[photo]
    r = fit_landmarks(_moved(f, 30, [0.0, 150.0]), "ibug68", model, image_size=size)
    by_code = {w.code: w.message for w in r.warnings}
    flips = r.diagnostics.e_flip
    if flips:
        assert by_code["mesh_folded"].startswith(f"{flips} triangles of the fitted mesh turned")
    else:
        assert "mesh_folded" not in by_code
    p = np.r_[r.parameters.s, r.parameters.a]
    ids = model.shape_unit_ids + model.animation_unit_ids
    far = [ids[i] for i in np.flatnonzero(np.abs(p[:model.n_shape_units]) > 4)]
    assert (flips > 0 and bool(far)) or photo == "image_0010"
    assert all(f"{u} = " in by_code["extreme_units"] for u in far)
    assert by_code["outlier_landmark"].startswith("landmark 30 lies ")
    assert [w.code for w in r.warnings].count("outlier_landmark") == 1


def test_duplicated_points_fold_and_warn(model, pts):
    """The right brow's points given at the left brow's (duplicated pairs) fold the mesh."""
    f, size = pts["einstein"]
    g = f.copy()
    g[22:27] = f[17:22]
    r = fit_landmarks(g, "ibug68", model, image_size=size)
    assert r.diagnostics.e_flip > 0
    assert f"mesh_folded: {r.diagnostics.e_flip} triangles of the fitted mesh turned by more than 90° (folded): " \
           "a misplaced or duplicated landmark?" in r.warnings


@pytest.mark.parametrize("name", ["mediapipe478", "mediapipe468"])
def test_mediapipe_fits_of_synthetic_faces_are_fold_free(model, name):
    """Issue 22: the 30 first synthetic faces (seed 0) fitted by the default with Face Mesh's
    points fold no triangle (mediapipe478 folded 7 of them, the sliver triangles 173 and 179
    beside the outer eye corners: the eyeball square lifted by the iris pair, a fold Eq. 9 keeps)."""
    sch = get_scheme(name, model)
    flips = [fit_landmarks(f.landmarks, sch, model, image_size=f.image_size, contour=f.contour).diagnostics.e_flip
             for f in generate_faces(model, sch, 30, seed=0)]
    assert flips == [0] * 30


def test_a_folded_fit_is_refitted_without_the_fold_and_warned_if_it_stays(model, monkeypatch):
    """Synthetic face 17 under mediapipe478 (at its vertex, the iris pair of before): Eq. 9 alone
    ends with one triangle turned (faces 17, 23, 28, 34 of 40; face 6 until the camera stepped in
    the normalised frame); the refit with the fold hinge (``Fitter._unfold``) has none.
    A fold that stays carries the ``mesh_folded`` warning."""
    import candidefit.fit.schemes as schemes

    monkeypatch.setattr(schemes, "_MEDIAPIPE_EDGES", {})
    sch = get_scheme("mediapipe478", model)
    face = generate_faces(model, sch, 18, seed=0)[17]
    fitter = Fitter(model, sch, contour=face.contour)
    assert fitter.fit(face.landmarks, image_size=face.image_size).diagnostics.e_flip == 0
    monkeypatch.setattr(Fitter, "_unfold", lambda self, problem, state: state)
    r = fitter.fit(face.landmarks, image_size=face.image_size)
    assert r.diagnostics.e_flip == 1
    assert r.warnings == ("mesh_folded: 1 triangle of the fitted mesh turned by more than 90° (folded): a "
                          "misplaced or duplicated landmark?",)


def test_a_smoothed_row_counts_the_folds_of_its_own_mesh(model, f10):
    """A track row with smoothed actions describes the smoothed mesh: its e_flip is that mesh's
    (AUV8 at −1 turns the sliver triangles 173 and 179 of this face), not the fit's."""
    from candidefit.photo.pipeline import FaceFit
    from candidefit.photo.rows import frame_row

    r = fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010)
    face = FaceFit(r, f10, "ibug68", (0.0, 0.0, 1.0, 1.0), None, {})
    assert frame_row(model, 0, 0.0, face)["e_flip"] == r.diagnostics.e_flip == 0
    a = r.parameters.a.copy()
    a[model.animation_unit_index("AUV8")] = -1.0
    row = frame_row(model, 0, 0.0, face, animation=a)
    assert row["e_flip"] == 2 and row["e_flipw"] > 0


def test_a_track_names_its_folded_frames():
    from candidefit.photo.tracking import _track_warnings

    rows = [{"frame": k, "e_flip": e} for k, e in enumerate([0, 2, None, 1, 0])]
    assert _track_warnings([], [], rows) == [
        "the fitted mesh folds (e_flip > 0) on 2 of 5 frames (1, 3)"]
    assert _track_warnings([], [], rows[:1]) == []


def test_plausibility_warning_messages(model):
    from candidefit.fit.checks import fold_checks, outlier_checks, unit_checks

    assert fold_checks(0) == [] and fold_checks(1) == [FitWarning(
        "mesh_folded", "1 triangle of the fitted mesh turned by more than 90° (folded): a misplaced or "
        "duplicated landmark?")]
    assert "no fold prior" in fold_checks(3, prior=False)[0]
    p = np.zeros(model.n_shape_units + model.n_animation_units)
    assert unit_checks(p, model) == []
    p[0], p[model.n_shape_units + 1], p[1] = -4.5, 2.5, 3.9  # 3.9 is within |shape| <= 4
    (w,) = unit_checks(p, model)
    assert w.code == "extreme_units" and w.message.startswith(
        f"{model.shape_unit_ids[0]} = -4.50, {model.animation_unit_ids[1]} = +2.50 (plausible")
    rng = np.random.default_rng(1)
    X = rng.normal(size=(68, 3))
    basis = np.linalg.qr(X - X.mean(axis=0))[0]
    f = X[:, :2] * 100 + rng.normal(0, 1.0, (68, 2))  # an affine view with 1 px noise
    idx = np.arange(68) + 100
    assert outlier_checks(f, basis, idx, 100.0) == []
    f[7] += [80.0, 0.0]
    (w,) = outlier_checks(f, basis, idx, 100.0)
    assert w.code == "outlier_landmark" and w.message.startswith("landmark 107 lies ")
    assert outlier_checks(f[:9], basis[:9], idx[:9], 100.0) == []  # too few points to tell


# ---------------------------------------------------------------------------------------------
# no head pose: reported, never a crash
# ---------------------------------------------------------------------------------------------

def _random_points(seed, n=68, size=400):
    return np.random.default_rng(seed).uniform(0, size, (n, 2))


def test_no_head_pose_is_a_warning_saying_why(model, f10):
    # the rigid (pose) points flattened onto a plane: no pose can be read off
    good = fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010)
    flat = with_head_pose(dataclasses.replace(good, pose=None, warnings=(), mesh=dataclasses.replace(
        good.mesh, rigid_points=good.mesh.rigid_points * [1.0, 1.0, 0.0])))
    for seed in (0, 3):  # random points: a pose, but flagged (unreliable or turned away), the fit as not a face
        rnd = fit_landmarks(_random_points(seed), "ibug68", model, image_size=(400, 400), method="DLT-S")
        assert "large_reprojection_error" in _codes(rnd), rnd.warnings
        assert _codes(rnd) & {"pose_unreliable", "face_turned_away"}, rnd.warnings
    for r in (flat,):
        assert r.pose is None and "no_head_pose" in _codes(r)
        assert "coplanar" in next(w.message for w in r.warnings if w.code == "no_head_pose")
        d = r.to_dict()
        assert d["pose"] is None and "no_head_pose" in d["warning_codes"]
        json.dumps(d, allow_nan=False)


@pytest.mark.slow
def test_obama_biden_dlt_s_do_not_crash(model, shared_dir, tmp_path):
    """The audit's `candidefit fit obama.jpg biden.jpg --method DLT-S`: a pose failure is a
    warning, and the face gets no camera-coordinate mesh."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.outputs import write_outputs
    from candidefit.photo.pipeline import fit_image

    det = DlibDetector()
    poses = {}
    for name in ("obama.jpg", "biden.jpg"):
        fit = fit_image(shared_dir / "images" / name, det, model=model, method="DLT-S")
        r = fit.faces[0].result
        assert r.finite
        poses[name] = r.pose is not None
        if r.pose is not None:
            assert r.pose.to_camera(r.mesh.v_hat).shape == (model.n_vertices, 3)
        else:
            assert "no_head_pose" in _codes(r)
        d = write_outputs(fit, tmp_path, model=model)
        assert len(d["outputs"]["meshes"]) == (2 if r.pose is not None else 0)
        assert json.loads((tmp_path / f"{name[:-4]}.json").read_text())["faces"][0]["pose"] == d["faces"][0]["pose"]
    assert poses["biden.jpg"]  # (obama.jpg had none with the solver of Dec 2026: DLT-S made it 11 units deep)


# ---------------------------------------------------------------------------------------------
# implausible fits are flagged
# ---------------------------------------------------------------------------------------------

def test_random_points_have_a_large_reprojection_error(model, scheme):
    for seed in range(2):
        for method in ("DLT-S-lambda", "A6-WP"):
            r = fit_landmarks(_random_points(seed), scheme, model, image_size=(400, 400), method=method)
            assert "large_reprojection_error" in _codes(r), (seed, method)


def test_landmarks_far_outside_the_image(model, f10):
    r = fit_landmarks(f10 + 5000.0, "ibug68", model, image_size=IMAGE_0010)
    assert "landmarks_outside_image" in _codes(r)
    w = next(w for w in r.warnings if w.code == "landmarks_outside_image")
    assert w.message.startswith("68 of 68") or w.message.split()[0] == str(len(r.mesh.landmarks))
    # inside (the annotated face): none
    assert "landmarks_outside_image" not in _codes(fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010))


def test_face_at_the_image_border(model, f10):
    """image_0010's face (inner points up to x = 843.1: brow end 26, eye corner 45 at 811.0; the jaw
    to 912.8, the chin to y = 507.6) in images cut to clip it: a point off the outline within 1 px of
    the border warns, the jaw or chin alone does not, nor an unknown image size; points far outside
    give landmarks_outside_image only."""
    def edge(size, points=f10):
        r = fit_landmarks(points, "ibug68", model, image_size=size)
        return [w.message for w in r.warnings if w.code == "face_at_edge"], _codes(r)

    clipped = "the frame clips the face, so the head pose may be wrong"
    assert edge((844, 1024))[0] == [f"1 feature point touches the border of the 844 x 1024 image off the face "
                                    f"outline: {clipped}"]
    assert edge((845, 1024))[0] == [f"1 feature point touches the border of the 845 x 1024 image off the face "
                                    f"outline: {clipped}"]  # 843.1 is 0.9 px from the last column
    assert edge((812, 1024))[0] == [f"2 feature points touch the border of the 812 x 1024 image off the face "
                                    f"outline: {clipped}"]
    assert edge((846, 1024))[0] == [] and edge((1280, 480))[0] == []  # the jaw, the chin clipped: no warning
    assert edge(IMAGE_0010)[0] == [] and "face_at_edge" not in _codes(fit_landmarks(f10, "ibug68", model))
    assert edge(IMAGE_0010, f10 + 5000.0)[1] & {"face_at_edge", "landmarks_outside_image"} == {
        "landmarks_outside_image"}
    left = f10 - [f10[17:, 0].min(), 0.0]  # an inner point on column 0
    assert edge(IMAGE_0010, left)[0][0].startswith("1 feature point touches the border of the 1280 x 1024")


@pytest.mark.slow
def test_photos_of_the_shared_images_are_not_at_the_edge(shared_dir):
    """Every face dlib finds in the four shared photos (einstein.jpg has two): no face_at_edge."""
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.pipeline import FaceSearch, fit_image

    det = DlibDetector()
    photos = ("biden.jpg", "einstein.jpg", "image_0010.png", "obama.jpg")
    codes = [[w.code for w in face.result.warnings] for p in photos
             for face in fit_image(shared_dir / "images" / p, det, search=FaceSearch(all_faces=True)).faces]
    assert len(codes) == 5 and not any("face_at_edge" in c for c in codes)


def test_mirrored_points_face_turned_away(model, f10):
    mirrored = f10.copy()
    mirrored[:, 0] = IMAGE_0010[0] - 1 - mirrored[:, 0]  # x mirrored, same point order
    r = fit_landmarks(mirrored, "ibug68", model, image_size=IMAGE_0010)
    assert abs(r.pose.to_dict()["yaw"]) > 90 and "face_turned_away" in _codes(r)


def test_pinhole_focal_length_is_bounded(model, scheme):
    """An orthographic view leaves the focal length undetermined: it stops at 30·max(w, h)."""
    cam = cams.WeakPerspectiveCamera(cams.axis_angle_from_euler(20, -5, 3), 150.0, [320, 240])
    f = np.full((68, 2), np.nan)
    f[scheme.point_indices] = cam.project(model.vertices)[scheme.vertex_indices]
    r = fit_landmarks(f, scheme, model, image_size=(640, 480), camera="pinhole")
    assert r.camera.focal_length == pytest.approx(FOCAL_RANGE[1] * 640)
    assert _codes(r) == {"camera_degenerate"} and "focal length" in r.warnings[0]
    # with the focal length given there is nothing to run away
    r2 = fit_landmarks(f, scheme, model, image_size=(640, 480), camera="pinhole", focal_length=5000.0)
    assert r2.camera.focal_length == 5000.0 and "camera_degenerate" not in _codes(r2)


def test_non_finite_result_is_not_converged(model, f10, monkeypatch):
    real = Fitter._run

    def broken(self, problem):
        state = real(self, problem)
        return dataclasses.replace(state, p=state.p * np.nan, model_points=state.model_points * np.nan,
                                   converged=True)

    monkeypatch.setattr(Fitter, "_run", broken)
    r = fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010)
    assert not r.diagnostics.converged and not r.finite and "non_finite" in _codes(r)
    assert r.pose is None and "no_head_pose: the fit is not finite" in r.warnings
    d = r.to_dict()
    assert d["finite"] is False and d["converged"] is False
    json.dumps(d, allow_nan=False)


def test_runtime_warnings_become_result_warnings(model, f10, monkeypatch):
    real = Fitter._run

    def noisy(self, problem):
        np.float64(1e308) * 10.0  # overflow: a RuntimeWarning inside the fit
        return real(self, problem)

    monkeypatch.setattr(Fitter, "_run", noisy)
    r = _no_runtime_warning(fit_landmarks, f10, "ibug68", model, image_size=IMAGE_0010)
    assert r.finite and "numerical_warning" in _codes(r)
    assert "overflow" in next(w for w in r.warnings if w.code == "numerical_warning").message


def test_warnings_are_coded_strings(model, f10):
    r = fit_landmarks(f10 + 5000.0, "ibug68", model, image_size=IMAGE_0010)
    assert r.warnings and all(isinstance(w, FitWarning) and isinstance(w, str) for w in r.warnings)
    for w in r.warnings:
        assert w.code in WARNING_CODES and str(w) == f"{w.code}: {w.message}"
        assert pickle.loads(pickle.dumps(w)) == w and pickle.loads(pickle.dumps(w)).code == w.code
    d = r.to_dict()
    assert d["warnings"] == [str(w) for w in r.warnings] and d["warning_codes"] == [w.code for w in r.warnings]
    with pytest.raises(ValueError):
        FitWarning("no_such_code", "x")


def test_not_converged_is_coded(model, f10):
    r = fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010, max_iterations=1, tol=0.0)
    assert not r.diagnostics.converged and "not_converged" in _codes(r) and r.finite


# ---------------------------------------------------------------------------------------------
# what the library refuses
# ---------------------------------------------------------------------------------------------

def _refused(param, match, *a, **k):
    with pytest.raises(InputError, match=match) as e:
        fit_landmarks(*a, **k)
    assert e.value.param == param, (e.value.param, str(e.value))
    return e.value


def test_tiny_and_huge_coordinates(model, f10):
    _refused("landmarks", r"span only 1\.1e-198 px", f10 * 1e-200, "ibug68", model)
    _refused("landmarks", r"within ±1e\+06 px", f10 + 6e9, "ibug68", model)
    big = f10.copy()
    big[0] = 1e8
    _refused("landmarks", r"point\(s\) \[0\]", big, "ibug68", model)
    # a face of 0.1 px in pixel coordinates still fits, to the same relative error
    r0 = fit_landmarks(f10, "ibug68", model, method="A6-WP")
    small = fit_landmarks((f10 - f10.mean(0)) * 1e-3, "ibug68", model, method="A6-WP")
    assert small.diagnostics.reprojection_rmse_px / 1e-3 == pytest.approx(r0.diagnostics.reprojection_rmse_px, rel=1e-6)
    assert "small_face" in _codes(small) and "small_face" not in _codes(r0)


@pytest.mark.parametrize("shrink, warned", [(1, False), (15, False), (16, True), (100, True)])
def test_a_face_of_a_few_pixels_carries_a_warning(model, f10, shrink, warned):
    """image_0010's points shrunk 100x (a 3 px face) fitted with an RMS error of 0.06 px and no
    warning; below an RMS radius of 7 px (its 50 paired points: 110 px / 15.7; an inter-ocular
    distance of about 10 px) the result says that a pixel of landmark error weighs much."""
    c = f10.mean(axis=0)
    r = fit_landmarks(c + (f10 - c) / shrink, "ibug68", model, image_size=IMAGE_0010)
    small = [w for w in r.warnings if w.code == "small_face"]
    assert len(small) == int(warned)
    if warned:
        rho = 109.864 / shrink
        assert small[0].message == (f"the feature points' RMS radius is {rho:.3g} px (below 7 px, an inter-ocular "
                                    "distance of about 10 px): a pixel of landmark error turns the pose and units "
                                    "far; landmarks in other units than pixels?")


def test_degenerate_geometry_messages_say_why(model, f10):
    line = f10.copy()
    line[:, 1] = 100.0
    e = _refused("landmarks", "one line", line, "ibug68", model)
    assert "the second singular value of the centred points is" in str(e)
    # one far point makes the others look like a dot: the message names that point
    outlier = (f10 - f10.mean(0)) * 1e-3
    outlier[30] = [9e5, 9e5]
    e = _refused("landmarks", "landmark 30 at", outlier, "ibug68", model)
    assert "degenerate" in str(e) and "check '" not in str(e)
    # every point infinite: the first ten named, and how many more
    e = _refused("landmarks", "infinite", np.full((68, 2), np.inf), "ibug68", model)
    assert str(e).endswith("point(s) [0, 1, 2, 3, 4, 5, 6, 7, 8, 9] and 58 more are infinite")
    _refused("landmarks", r"are they pixels, and distinct points\?", np.zeros((68, 2)), "ibug68", model)


@pytest.mark.parametrize("dtype, what", [
    (complex, "complex"), (str, "strings"), (object, "objects"), (bool, "booleans"),
    (np.int8, "8-bit"), (np.uint8, "8-bit")])
def test_landmarks_of_the_wrong_type(model, f10, dtype, what):
    _refused("landmarks", what, f10.astype(dtype) if dtype is not bool else f10 > 300, "ibug68", model)


def test_landmarks_none_ragged_wrong_shape_inf_few(model, f10, scheme):
    _refused("landmarks", "objects", [[None, None]] * 68, "ibug68", model)
    _refused("landmarks", "numeric array", [[1.0, 2.0], [3.0]] * 34, "ibug68", model)
    _refused("landmarks", r"\(M, 2\)", f10.ravel(), "ibug68", model)
    _refused("landmarks", "68", f10[:60], "ibug68", model)
    inf = f10.copy()
    inf[5, 1] = np.inf
    _refused("landmarks", "infinite", inf, "ibug68", model)
    few = np.full_like(f10, np.nan)
    few[scheme.point_indices[:5]] = f10[scheme.point_indices[:5]]
    _refused("landmarks", "NaN", few, "ibug68", model)


@pytest.mark.parametrize("dtype", [np.int16, np.int32, np.int64, np.uint16, np.float32])
def test_wide_integer_and_float32_landmarks_fit(model, f10, dtype):
    r = fit_landmarks(np.round(f10).astype(dtype), "ibug68", model, image_size=IMAGE_0010)
    ref = fit_landmarks(np.round(f10).astype(float), "ibug68", model, image_size=IMAGE_0010)
    assert r.diagnostics.mse_px2 == pytest.approx(ref.diagnostics.mse_px2, rel=1e-6) and r.warnings == ()


def test_bad_initial_fixed_shape_image_size_model(model, f10):
    good = fit_landmarks(f10, "ibug68", model, image_size=IMAGE_0010)
    nan = dataclasses.replace(good, parameters=dataclasses.replace(good.parameters, s=np.full(14, np.nan)))
    _refused("initial", "NaN", f10, "ibug68", model, initial=nan)
    _refused("initial", "FitResult", f10, "ibug68", model, initial={"shape": [0] * 14})
    _refused("initial", "parameters", f10, "ibug68", model, initial=dataclasses.replace(
        good, parameters=dataclasses.replace(good.parameters, s=np.zeros(3))))
    _refused("fixed_shape", "14 finite", f10, "ibug68", model, fixed_shape=[np.nan] * 14)
    _refused("fixed_shape", "complex", f10, "ibug68", model, fixed_shape=np.zeros(14, complex))
    for size in [(0, 480), (640.5, 480), (np.nan, 480), ("640", "480"), (640,), (True, 480)]:
        _refused("image_size", "image_size", f10, "ibug68", model, image_size=size)
    assert fit_landmarks(f10, "ibug68", model, image_size=np.array([1280, 1024])).image_size == IMAGE_0010
    _refused("model", "CandideModel", f10, "ibug68", "candide3.wfm")


@pytest.mark.parametrize("option, value, match", [
    ("lambda_t", 1e308, r"lambda_t must be a number in \[0, 1e\+06\]"),
    ("lambda_t", -1.0, "lambda_t"),
    ("lambda_t", float("nan"), "lambda_t must be a finite"),
    ("lambda_t", "10", "lambda_t must be a real number"),
    ("lambda_c", 0.0, "lambda_c"),
    ("lambda_c", True, "lambda_c must be a real number"),
    ("camera", "fisheye", "camera must be"),
    ("contour", "sliding", "contour must be"),
    ("focal_length", -5.0, "focal_length"),
    ("focal_length", complex(1, 1), "focal_length must be a real number"),
    ("principal_point", (1.0,), "principal_point"),
    ("max_iterations", 0, "max_iterations"),
    ("max_iterations", 2.5, "max_iterations"),
    ("tol", -1.0, "tol"),
    ("scale_invariant", "yes", "scale_invariant"),
    ("sweeps", 2, "unknown fit option 'sweeps'"),
    ("prior", "smooth", "prior must be one of"),
    ("foo", 1, "unknown fit option 'foo'"),
])
def test_bad_options_name_the_parameter(model, f10, option, value, match):
    _refused(option, match, f10, "ibug68", model, **{option: value})


def test_lambda_t_at_its_maximum_still_fits(model, f10):
    r = fit_landmarks(f10, "ibug68", model, lambda_t=options.LAMBDA_T_MAX)
    assert r.finite and r.diagnostics.e_flip == 0 and np.isfinite(r.diagnostics.cost_history).all()


def test_input_error_param_maps_to_a_flag():
    from candidefit.cli.common import cli_message

    e = InputError("lambda_t must be a number in [0, 1e+06], got -1.0", param="lambda_t")
    assert cli_message(e) == "--lambda must be a number in [0, 1e+06], got -1.0"
    assert cli_message(InputError("lambda_c must be in (0, 1]", param="lambda_c")).startswith("--lambda-c must")
    assert cli_message(InputError("bad file", "x.pts", 3)) == "x.pts:3: bad file"
    again = pickle.loads(pickle.dumps(e))
    assert again.param == "lambda_t" and str(again) == str(e)


def test_rms_radius_and_the_checks_given_it():
    """rms_radius equals sqrt(mean ||f - f_mean||^2) (to the last digits for ordinary points,
    and without under- or overflow for tiny and huge ones), and fit_checks gives the same
    warnings whether it computes the radius or is given it."""
    from candidefit.fit.checks import fit_checks, rms_radius

    rng = np.random.default_rng(3)
    f = rng.normal(300.0, 40.0, (60, 2))
    plain = float(np.sqrt(np.mean(np.sum((f - f.mean(axis=0)) ** 2, axis=1))))
    assert rms_radius(f) == pytest.approx(plain, rel=1e-14)
    assert rms_radius(f * 1e-200) == pytest.approx(plain * 1e-200, rel=1e-12)
    assert rms_radius(f * 1e200) == pytest.approx(plain * 1e200, rel=1e-12)
    assert rms_radius(np.zeros((5, 2))) == 0.0
    cam = cams.WeakPerspectiveCamera([0.0, 0.0, 0.0], 1.0, [0.0, 0.0])
    X = np.column_stack([f, np.zeros(len(f))])
    proj = f + 30.0  # a large error: rmse 42 px > 25% of 40 px
    state = types.SimpleNamespace(camera=cam, model_points=X, p=np.zeros(79), converged=True, iterations=3, warnings=())
    for size in (None, (640, 480), (100, 100)):
        args = (state, f, proj, 1800.0, size, [])
        assert fit_checks(*args) == fit_checks(*args, rho=rms_radius(f))
        assert "large_reprojection_error" in [w.code for w in fit_checks(*args)[0]]
