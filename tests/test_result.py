"""FitResult: its groups, parameters by short id, the explicit head pose, the JSON round trip,
``to_jsonable`` and mesh export of a result."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit.camera_step import FRONTAL_TILT_DEG, R_HEAD, with_head_pose
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.result import FitDiagnostics, FitMesh, FitParameters, FitPose, FitResult, check_same_model
from candidefit.fit.schemes import get_scheme
from candidefit.geometry.rotations import R_FRONTAL
from candidefit.util.jsonable import to_jsonable

POSE = (20.0, -10.0, 5.0)
F_PX = 900.0
SIZE = (640, 480)
# a face with a known expression: jaw drop AUV11, lip stretcher AUV2 (FAP-free ids), brow lowerer
TRUE_ANIMATION = {"AUV11": 0.3, "AUV2": 0.2, "AUV3": -0.15}
TRUE_SHAPE = {"Eyes vertical position": 0.04, "Mouth vertical position": -0.03}


@pytest.fixture(scope="module")
def truth(model):
    a = np.zeros(model.n_animation_units)
    for k, v in TRUE_ANIMATION.items():
        a[model.animation_unit_index(k)] = v
    s = np.zeros(model.n_shape_units)
    for k, v in TRUE_SHAPE.items():
        s[model.shape_unit_index(k)] = v
    cam = cams.PinholeCamera.for_image(cams.axis_angle_from_euler(*POSE), [0.05, -0.1, 8.0], F_PX, *SIZE)
    return s, a, model.deform(s, a), cam


def _landmarks(scheme, cam, v):
    f = np.full((scheme.n_points, 2), np.nan)
    f[scheme.point_indices] = cam.project(v)[scheme.vertex_indices]
    return f


@pytest.fixture(scope="module")
def exact(model, truth):
    """A noise-free fit of every unit on every vertex (pinhole, known focal length): exact."""
    s, a, v, cam = truth
    scheme = get_scheme("all", model)
    return fit_landmarks(_landmarks(scheme, cam, v), scheme, model, method="DLT", camera="pinhole",
                         focal_length=F_PX, image_size=SIZE, max_iterations=400, tol=1e-15)


@pytest.fixture(scope="module")
def fits(model, truth):
    """A projective, a weak-perspective and a pinhole fit of the ibug68 points."""
    s, a, v, cam = truth
    scheme = get_scheme("ibug68", model)
    f = _landmarks(scheme, cam, v) + np.random.default_rng(3).normal(0, 0.4, (68, 2))
    return {
        "projective": fit_landmarks(f, scheme, model, image_size=SIZE),
        "weak": fit_landmarks(f, scheme, model, method="A6-WP", image_size=SIZE),
        "pinhole": fit_landmarks(f, scheme, model, camera="pinhole", image_size=SIZE),
    }


# --- groups ----------------------------------------------------------------------------------

def test_groups(model, fits):
    r = fits["projective"]
    assert isinstance(r.parameters, FitParameters) and isinstance(r.diagnostics, FitDiagnostics)
    assert isinstance(r.mesh, FitMesh) and isinstance(r.camera, cams.Camera) and isinstance(r.pose, FitPose)
    g = r.diagnostics
    assert g.reprojection_rmse_px == pytest.approx(math.sqrt(g.mse_px2))
    assert r.parameters.animation_ids == model.animation_unit_ids
    assert r.parameters.shape_names == model.shape_unit_names
    assert r.parameters.s.shape == (model.n_shape_units,) and r.parameters.a.shape == (model.n_animation_units,)
    # the paper's MSE from the mesh group's points
    d = r.mesh.projected_landmarks - r.mesh.landmarks
    assert g.mse_px2 == pytest.approx(float(np.mean(np.sum(d * d, axis=1))), rel=1e-12)
    assert r.mesh.v_hat.shape == (model.n_vertices, 3) and r.mesh.model_points.shape == (r.mesh.landmarks.shape[0], 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.diagnostics.e_flip = 3


def test_at_most_twenty_public_members():
    public = {n for n in dir(FitResult) if not n.startswith("_")} | {f.name for f in dataclasses.fields(FitResult)}
    assert public == {"method", "camera", "parameters", "diagnostics", "mesh", "pose", "warnings", "image_size",
                      "focal_length", "options", "finite", "to_trimesh", "export", "to_dict", "from_dict"}


# --- parameters by short id ------------------------------------------------------------------

def test_parameters_by_short_id_recover_the_truth(model, exact):
    assert exact.diagnostics.reprojection_rmse_px < 1e-3
    p = exact.parameters
    for key, value in TRUE_ANIMATION.items():
        assert p[key] == pytest.approx(value, abs=1e-3), key
        assert p[key] == exact.parameters.a[model.animation_unit_index(key)]
    for key, value in TRUE_SHAPE.items():
        assert p[key] == pytest.approx(value, abs=1e-3), key
    # a FAP unit by id, with a space, and by its full name; all the same entry
    fap = model.animation_unit_ids.index("FAP3")
    name = model.animation_unit_names[fap]
    assert p["FAP3"] == p["FAP 3"] == p[name] == p["open_jaw"] == exact.parameters.a[fap]
    jaw = model.animation_unit_ids.index("AUV11")  # the name alone, without id and parenthesis
    assert p["Jaw drop"] == p["jaw  drop"] == p["AUV11 Jaw drop (AU26/27)"] == exact.parameters.a[jaw]
    assert "lip" not in p and "Jaw" not in p  # a part of a name is not a name
    assert p.se is not None  # the standard error by the same keys
    assert p.standard_error("Jaw drop") == p.standard_error("AUV11") == p.standard_errors["AUV11"]
    assert p.standard_error("SU0") == p.standard_errors["SU0"]
    with pytest.raises(KeyError, match="AUV999"):
        p.standard_error("AUV999")
    assert p["FAP3"] == pytest.approx(0.0, abs=1e-3)  # not in the true expression
    assert "AUV11" in p and "head height" in p and "AUV999" not in p
    # a shape unit by its short id (as the tables' columns name it) and by its name: the same entry
    assert p.shape_ids == model.shape_unit_ids == tuple(f"SU{k}" for k in range(14))
    assert p["SU0"] == p["su 0"] == p[model.shape_unit_names[0]] == exact.parameters.s[0]
    assert p["SU13"] == exact.parameters.s[13] and "SU14" not in p


def test_unknown_parameter_names_the_key(exact):
    with pytest.raises(KeyError, match="AUV999"):
        exact.parameters["AUV999"]
    with pytest.raises(KeyError, match="parameter keys"):
        exact.parameters[3]
    with pytest.raises(KeyError, match="NoSuchUnit") as info:
        exact.parameters["NoSuchUnit"]
    assert str(info.value) == ("\"unknown parameter 'NoSuchUnit': a short id (SU0 … SU13 for the shape units, "
                               "AUV0, AUV11, AUV2, … for the animation units) or a unit's name\"")


# --- head pose -------------------------------------------------------------------------------

def test_a_result_holds_its_rotation_vector_within_pi(model, fits):
    """A result's camera (and its JSON) has |rvec| <= π, even when the solver's last iterate
    crossed the ±π wrap (a frontal face sits at 180 degrees about x): the fits of the bench faces,
    and a result built with a camera stepped past π."""
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
    from candidefit.fit.fitter import Fitter

    _, faces = benchmark_faces(model, n=5)
    fitter = Fitter(model, "ibug68", method="A-WP")
    for x in faces:
        assert np.linalg.norm(fitter.fit(x, image_size=IMAGE_SIZE).camera.rvec) <= math.pi
    r = fits["weak"]
    rvec = r.camera.rvec
    step = np.zeros(r.camera.n_params)
    step[:3] = -2 * math.pi * rvec / np.linalg.norm(rvec)  # the same rotation, |r| = 2π - |rvec|
    wrapped = r.camera.stepped(step)
    assert np.linalg.norm(wrapped.rvec) > math.pi
    built = dataclasses.replace(r, camera=wrapped)
    assert np.linalg.norm(built.camera.rvec) <= math.pi
    np.testing.assert_allclose(built.camera.R, wrapped.R, atol=1e-12)
    assert np.linalg.norm(built.to_dict()["camera"]["rvec"]) <= math.pi


def test_head_pose_of_a_pinhole_fit_is_its_camera(exact):
    assert exact.pose.camera is exact.camera and exact.pose.standard_errors is None
    assert np.allclose(cams.euler_from_rotation(exact.pose.camera.R), POSE, atol=1e-3)


def _codes(result):
    return [w.code for w in result.warnings]


def _repose(result, **changes):
    """``result`` with ``changes``, its head pose computed afresh (its warnings: the pose's only)."""
    return with_head_pose(dataclasses.replace(result, pose=None, warnings=(), **changes))


def _flat(result):
    """``result`` with its rigid (pose) points flattened onto a plane: no pose can be read off."""
    return _repose(result, mesh=dataclasses.replace(result.mesh, rigid_points=result.mesh.rigid_points * [1, 1, 0]))


def test_head_pose_is_computed_once_where_the_result_is_made(monkeypatch, model, truth, fits):
    import candidefit.fit.camera_step as step
    import candidefit.geometry.estimation as est

    calls, pinhole = [], []
    real = step.scaled_orthographic_pose

    def counting(*args, **kw):
        calls.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(step, "scaled_orthographic_pose", counting)
    monkeypatch.setattr(est, "estimate_pinhole", lambda *a, **k: pinhole.append(1))
    s, a, v, cam = truth
    scheme = get_scheme("ibug68", model)
    r = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, image_size=SIZE)
    assert len(calls) == 1  # the fit computed its pose
    pose = r.pose
    r.warnings, r.to_dict(), r.to_trimesh(), r.pose.to_dict()
    assert len(calls) == 1 and pinhole == []  # reading it computes nothing, and no nonlinear pinhole fit
    assert r.pose is pose and r.pose.yaw == pytest.approx(POSE[0], abs=3.0)
    fresh = _repose(fits["projective"])  # computed again from the same points: the same pose
    assert len(calls) == 2
    np.testing.assert_allclose(fresh.pose.camera.R, fits["projective"].pose.camera.R, rtol=0, atol=1e-12)


def test_pose_has_standard_errors_and_head_angles(fits):
    pose = fits["projective"].pose
    d = pose.to_dict()
    se = d["standard_errors"]
    assert set(se) == {"yaw", "pitch", "roll"} and all(2.0 <= v < 10.0 for v in se.values())  # floor 2°
    assert pose.standard_errors == (se["yaw"], se["pitch"], se["roll"])
    # the reported angles are the head frame's: the model frame turned by frontal_tilt_deg about x
    yaw, pitch, roll = cams.euler_from_rotation(np.asarray(d["rotation"]) @ R_HEAD)
    assert (d["yaw"], d["pitch"], d["roll"]) == pytest.approx((yaw, pitch, roll), abs=1e-9)
    assert (pose.yaw, pose.pitch, pose.roll) == (d["yaw"], d["pitch"], d["roll"])
    assert d["frontal_tilt_deg"] == FRONTAL_TILT_DEG and 1.0 <= d["anisotropy"] < 1.2
    np.testing.assert_array_equal(pose.translation, d["translation"])
    v = fits["projective"].mesh.v_hat
    np.testing.assert_allclose(pose.to_camera(v), v @ pose.camera.R.T + pose.camera.t, atol=1e-12)


def test_no_head_pose_is_a_warning_saying_why(fits):
    good = fits["projective"]
    deep = _flat(good)
    assert deep.pose is None and deep.to_dict()["pose"] is None
    (why,) = [w.message for w in deep.warnings if w.code == "no_head_pose"]
    assert why.startswith("no scaled-orthographic pose fits the 41 rigid model points (depth extent 0 model units")
    assert "the 3D points are coplanar" in why
    np.testing.assert_array_equal(deep.to_trimesh().vertices, good.mesh.v_hat)  # model coordinates


def test_head_pose_does_not_swallow_other_errors(monkeypatch, fits):
    import candidefit.fit.camera_step as step

    def broken(*args, **kw):
        raise RuntimeError("a bug, not a degenerate pose")

    monkeypatch.setattr(step, "scaled_orthographic_pose", broken)
    with pytest.raises(RuntimeError, match="a bug"):
        _repose(fits["weak"])


# --- to_jsonable -----------------------------------------------------------------------------

def test_to_jsonable():
    x = {1: np.array([[1.5, np.nan], [np.inf, -2.0]]), "b": (np.int64(3), np.bool_(True), np.float32(0.5)),
         "c": [None, "s", float("-inf"), True]}
    out = to_jsonable(x)
    assert out == {"1": [[1.5, None], [None, -2.0]], "b": [3, True, 0.5], "c": [None, "s", None, True]}
    assert type(out["b"][0]) is int and type(out["b"][1]) is bool and type(out["b"][2]) is float
    json.dumps(out, allow_nan=False)


# --- JSON round trip -------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["projective", "weak", "pinhole"])
def test_from_dict_round_trips(model, fits, kind):
    r = fits[kind]
    d = r.to_dict()
    assert d["camera"]["model"] == {"projective": "projective", "weak": "weak_perspective", "pinhole": "pinhole"}[kind]
    back = FitResult.from_dict(d, model)
    assert back.to_dict() == d
    again = FitResult.from_dict(json.loads(json.dumps(d, allow_nan=False)), model)  # through JSON text
    assert again.to_dict() == d
    # the groups themselves
    np.testing.assert_array_equal(back.parameters.s, r.parameters.s)
    np.testing.assert_array_equal(back.parameters.a, r.parameters.a)
    assert back.parameters.estimated_animation == r.parameters.estimated_animation
    assert back.parameters.animation_subsets == r.parameters.animation_subsets
    assert back.warnings == r.warnings and [w.code for w in back.warnings] == d["warning_codes"]
    assert back.diagnostics.cost_history == r.diagnostics.cost_history
    np.testing.assert_allclose(back.mesh.v_hat, r.mesh.v_hat, rtol=0, atol=1e-12)  # rebuilt by deform
    np.testing.assert_array_equal(back.mesh.model_points, r.mesh.model_points)
    np.testing.assert_allclose(back.camera.project(back.mesh.model_points), r.mesh.projected_landmarks, atol=1e-9)
    np.testing.assert_allclose(back.pose.to_camera(back.mesh.v_hat), r.pose.to_camera(r.mesh.v_hat), rtol=0, atol=1e-9)
    want = (r.pose.yaw, *(r.pose.standard_errors or ()))
    assert (back.pose.yaw, *(back.pose.standard_errors or ())) == pytest.approx(want)
    assert back.image_size == SIZE


def test_the_json_records_the_options_it_was_fitted_with(model, fits, truth):
    """``options`` in the JSON is every FitOptions field (from FitOptions itself, not a copy of
    some); a fit with ``lambda_t=4.5`` says so, and from_dict reads the options back (an old file
    without them loads, with None)."""
    from candidefit.fit.options import FitOptions

    r = fits["pinhole"]
    d = r.to_dict()
    assert list(d["options"]) == [f.name for f in dataclasses.fields(FitOptions)]
    assert d["options"]["camera"] == "pinhole" and d["options"]["method"] == "DLT-S-lambda"
    assert r.options == FitOptions(camera="pinhole").validated()
    s, a, v, cam = truth
    scheme = get_scheme("ibug68", model)
    ridge = fit_landmarks(_landmarks(scheme, cam, v), scheme, model, image_size=SIZE, lambda_t=4.5,
                          prior="normals-hinge", tol=0.01, contour="fixed")
    rd = json.loads(json.dumps(ridge.to_dict(), allow_nan=False))
    assert (rd["options"]["lambda_t"], rd["options"]["prior"], rd["options"]["tol"],
            rd["options"]["contour"]) == (4.5, "normals-hinge", 0.01, "fixed")
    back = FitResult.from_dict(rd, model)
    assert back.options == ridge.options and back.options.lambda_t == 4.5 and back.to_dict() == rd
    old = {k: v for k, v in d.items() if k != "options"}  # written before the options were recorded
    assert FitResult.from_dict(old, model).options is None
    with pytest.raises(InputError, match="unknown fit option 'lambda_x'") as exc:
        FitResult.from_dict({**d, "options": {**d["options"], "lambda_x": 1.0}}, model)
    assert exc.value.param == "lambda_x"
    with pytest.raises(InputError, match=r"lambda_t must be a number in \[0, 1e\+06\]"):
        FitResult.from_dict({**d, "options": {**d["options"], "lambda_t": -1.0}}, model)


def test_the_json_names_the_model_and_from_dict_checks_it(model, fits):
    """``model_fingerprint`` is the fitted model's; from_dict refuses another model's result
    (one InputError naming the key) and accepts an old result without the key."""
    d = fits["projective"].to_dict()
    assert d["model_fingerprint"] == model.fingerprint and len(d["model_fingerprint"]) == 64
    with pytest.raises(InputError, match=r"^the result of another model \(fingerprint 000000000000, the model's "
                                         rf"is {model.fingerprint[:12]}\)$") as exc:
        FitResult.from_dict({**d, "model_fingerprint": "0" * 64}, model)
    assert exc.value.param == "model"
    old = {k: v for k, v in d.items() if k != "model_fingerprint"}  # written before the key existed
    back = FitResult.from_dict(old, model)
    assert back.to_dict() == d  # the model given is then taken to be the result's


def test_check_same_model_of_a_result_and_of_its_json(model, fits):
    """One check of "a result of another model" for a FitResult and for its JSON form: the
    fingerprint, then the units (their names and order), ``what`` starting the message."""
    r = fits["projective"]
    d = r.to_dict()
    check_same_model(r, model)
    check_same_model(d, model)
    check_same_model({}, model)  # nothing to tell: an old result without the keys
    with pytest.raises(InputError, match=r"^x\.json: --identity: a result of another model \(fingerprint ffff") as exc:
        check_same_model({**d, "model_fingerprint": "f" * 64}, model, "--identity: a result", "x.json")
    assert exc.value.path == "x.json" and exc.value.param == "model"
    swapped = dict(reversed(list(d["animation"].items())))
    with pytest.raises(InputError, match=r"^a result of another model: it has other animation units \(65 animation"):
        check_same_model({**d, "animation": swapped}, model)
    other = dataclasses.replace(r, parameters=dataclasses.replace(r.parameters, model_fingerprint=None,
                                                                   shape_names=r.parameters.shape_names[:-1]))
    with pytest.raises(InputError, match="it lacks the shape unit 'Chin width'"):
        check_same_model(other, model)
    with pytest.raises(InputError, match="^not a candidefit result: 'shape' is not an object of unit values$"):
        check_same_model({"shape": [1.0]}, model)


def test_from_dict_keeps_a_missing_pose_and_its_warning(model, fits):
    deep = _flat(fits["projective"])
    d = deep.to_dict()
    back = FitResult.from_dict(d, model)
    assert back.to_dict() == d and back.pose is None and back.warnings == deep.warnings
    assert "no_head_pose" in _codes(back)


def test_from_dict_of_a_null_unit_warns_non_finite_as_a_fit_does(model, fits):
    d = fits["projective"].to_dict()
    assert "non_finite" not in _codes(fits["projective"])
    back = FitResult.from_dict({**d, "shape": {**d["shape"], model.shape_unit_names[2]: None}}, model)
    assert not back.finite and _codes(back).count("non_finite") == 1
    assert np.isnan(back.parameters["SU2"])



def test_from_dict_of_an_extreme_unit_warns_extreme_units_as_a_fit_does(model, fits):
    """A unit of 1e300 in a file: finite, but not plausible: the fit's ``extreme_units`` warning,
    once (a file that has it keeps its own)."""
    d = fits["projective"].to_dict()
    assert "extreme_units" not in _codes(fits["projective"])
    head = model.shape_unit_names[0]
    back = FitResult.from_dict({**d, "shape": {**d["shape"], head: 1e300}}, model)
    assert back.finite and _codes(back).count("extreme_units") == 1 and "non_finite" not in _codes(back)
    assert [w.message for w in back.warnings if w.code == "extreme_units"] == [
        f"{model.shape_unit_ids[0]} = +1e+300 "
        "(plausible: |shape| <= 4, |action| <= 2): the fit bends the face to reach implausible points"]
    again = FitResult.from_dict(back.to_dict(), model)
    assert _codes(again).count("extreme_units") == 1 and again.to_dict() == back.to_dict()


def test_from_dict_bad_input(model, fits):
    d = fits["projective"].to_dict()
    with pytest.raises(InputError, match="lacks the key 'mse_px2'"):
        FitResult.from_dict({k: v for k, v in d.items() if k != "mse_px2"}, model)
    own = model.fingerprint[:12]
    with pytest.raises(InputError, match="^the result of another model: it lacks the shape unit 'Head height' "
                                         rf"\(1 shape units, the model \(fingerprint {own}\) has 14\)$"):
        FitResult.from_dict({**d, "shape": {"x": 1.0}}, model)
    with pytest.raises(InputError, match=r"^bad value in the result: unknown warning code 'nope'$"):
        FitResult.from_dict({**d, "warnings": ["nope: a warning of no known kind"]}, model)
    with pytest.raises(InputError, match="face 1 asked for, but the result has 1 face"):
        FitResult.from_dict({"faces": [d]}, model, face=1)
    with pytest.raises(InputError, match="^the result has 2 faces: say which with face=0 to 1$"):
        FitResult.from_dict({"faces": [d, d]}, model)  # never face 0 without a word
    assert FitResult.from_dict({"faces": [d, d]}, model, face=-1).to_dict() == d
    assert FitResult.from_dict({"faces": [d]}, model).to_dict() == d
    with pytest.raises(InputError, match=r"^several photos' results \(\{'images': \[...\]\}\): pass one of its "
                                         r"images$"):
        FitResult.from_dict({"images": [{"faces": [d]}]}, model)
    with pytest.raises(InputError, match=r"^a track's manifest: its frames' results are in its table"):
        FitResult.from_dict({"video": "clip.mp4", "frames": 3}, model)
    with pytest.raises(InputError, match="must be a mapping"):
        FitResult.from_dict([d], model)
    with pytest.raises(InputError, match="^bad value in the result's shape: could not convert string to float") as e:
        FitResult.from_dict({**d, "shape": {**d["shape"], "Head height": "x"}}, model)
    assert e.value.param == "d"
    with pytest.raises(InputError, match=r"^the result's camera: P must have shape \(3, 4\), got \(1, 2\)$"):
        FitResult.from_dict({**d, "camera": {**d["camera"], "matrix": [[1, 2]]}}, model)
    with pytest.raises(InputError, match="^model must be a CandideModel, got str$") as e:
        FitResult.from_dict(d, "x")  # type: ignore[arg-type]
    assert e.value.param == "model"


def test_from_a_file_written_by_candidefit_fit(model, shared_dir, tmp_path):
    from typer.testing import CliRunner

    from candidefit.cli.app import app

    pts = shared_dir / "images" / "einstein.pts"
    res = CliRunner().invoke(app, ["fit", "--landmarks", str(pts), "--image-size", "817", "1024",
                                   "-o", str(tmp_path)])
    assert res.exit_code == 0, res.output
    saved = json.loads((tmp_path / "einstein.json").read_text())  # no image: named after the landmarks file
    r = FitResult.from_dict(saved, model)
    face = saved["faces"][0]
    assert r.to_dict() == {k: face[k] for k in r.to_dict()}
    assert r.method == "DLT-S-lambda" and r.pose is not None and r.image_size == (817, 1024)
    assert face["options"]["lambda_t"] == 10.0 and face["options"]["contour"] == "dynamic"
    assert face["model_fingerprint"] == model.fingerprint
    # the mesh written beside it is the reloaded result's mesh (y-up frame, triangles wound outwards)
    from candidefit.io.mesh import read_mesh

    obj = read_mesh(tmp_path / "einstein_face0.obj")
    np.testing.assert_allclose(obj.vertices, r.to_trimesh().vertices, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(obj.faces, r.to_trimesh().faces)


# --- mesh export -----------------------------------------------------------------------------

FOREHEAD, CHIN = 0, 10  # CANDIDE-3's top of the head (largest model y) and tip of the chin (smallest)


@pytest.mark.parametrize("suffix, atol", [("obj", 1e-9), ("ply", 1e-5), ("glb", 1e-5)])
def test_export_result_in_the_y_up_frame(model, fits, tmp_path, suffix, atol):
    """Meshes are written y up (x right, z toward the viewer), the camera's frame on request: an OBJ
    read back has the top of the head above the chin (it was upside down in every y-up tool)."""
    pytest.importorskip("trimesh")
    if suffix == "ply":
        pytest.importorskip("PIL", reason="trimesh reads a PLY's texture coordinates with Pillow")
    from candidefit.io.mesh import read_mesh

    r = fits["projective"]
    path = r.export(tmp_path / "sub" / f"face.{suffix}")
    assert path.is_file() and [p.name for p in path.parent.iterdir()] == [f"face.{suffix}"]  # atomic: no temp left
    m = read_mesh(path)
    assert len(m.vertices) == model.n_vertices == 113 and len(m.faces) == 184
    assert m.vertices[FOREHEAD, 1] > m.vertices[CHIN, 1] + 1.0  # the head is ~2 units tall
    v_cam = r.pose.to_camera(r.mesh.v_hat)
    np.testing.assert_allclose(m.vertices, v_cam @ R_FRONTAL, rtol=0, atol=atol * 10)
    assert float(np.median(m.vertices[:, 2])) < 0  # in front of a y-up camera (looking down -z)
    cam = read_mesh(r.export(tmp_path / f"camera.{suffix}", frame="camera"))
    np.testing.assert_allclose(cam.vertices, v_cam, rtol=0, atol=atol * 10)
    assert cam.vertices[FOREHEAD, 1] < cam.vertices[CHIN, 1]  # OpenCV: y down
    tm = r.to_trimesh()
    np.testing.assert_array_equal(tm.vertices, v_cam @ R_FRONTAL)
    np.testing.assert_array_equal(np.sort(tm.faces, axis=1), np.sort(model.triangles, axis=1))
    with pytest.raises(InputError, match="frame must be one of y-up, camera") as exc:
        r.export(tmp_path / "x.obj", frame="opengl")
    assert exc.value.param == "frame" and not (tmp_path / "x.obj").exists()


@pytest.mark.parametrize("suffix", ["obj", "ply", "glb"])
def test_exported_mesh_has_outward_normals_and_texture_coordinates(model, fits, tmp_path, suffix):
    """Vertex normals (unit, pointing out of the face, toward the camera) and texture coordinates
    (where each vertex lies in the photo) are written; the GLB has a material."""
    from candidefit.io.mesh import read_mesh

    if suffix == "ply":
        pytest.importorskip("PIL", reason="trimesh reads a PLY's texture coordinates with Pillow")

    r = fits["projective"]
    path = r.export(tmp_path / f"face.{suffix}")
    m = read_mesh(path)
    n = np.asarray(r.to_trimesh().vertex_normals)  # the normals written
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    nose = int(np.argmax(r.mesh.v_hat[:, 2]))  # the vertex nearest the viewer in model coordinates
    to_camera = -m.vertices[nose] / np.linalg.norm(m.vertices[nose])
    assert float(n[nose] @ to_camera) > 0.5
    assert (m.face_normals @ to_camera > 0).mean() > 0.8  # the file's triangles wound outwards
    x = r.camera.project(r.mesh.v_hat)
    w, h = r.image_size
    want = np.column_stack([(x[:, 0] + 0.5) / w, 1 - (x[:, 1] + 0.5) / h])
    if suffix == "obj":  # trimesh reads no vt without a material: read the text
        lines = path.read_text().splitlines()
        uv = np.array([ln.split()[1:] for ln in lines if ln.startswith("vt ")], dtype=float)
        assert sum(ln.startswith("vn ") for ln in lines) == 113 and not any("mtllib" in ln for ln in lines)
    else:
        uv = np.asarray(m.visual.uv)
    used = np.unique(m.faces) if suffix == "ply" else slice(None)  # trimesh's PLY reader: uv of used vertices
    np.testing.assert_allclose(uv[used], want[used], atol=1e-6)
    if suffix == "glb":
        assert m.visual.material.doubleSided and m.visual.material.name == "face"


def test_fit_mesh_frame_option(model, shared_dir, tmp_path, capsys):
    """``fit --mesh-frame camera`` writes the OpenCV-frame meshes (y down) and says so in the JSON;
    a bad frame is one line, exit 2, nothing written."""
    from candidefit.cli.app import main
    from candidefit.io.mesh import read_mesh

    pts = shared_dir / "images" / "einstein.pts"
    args = ["fit", "--landmarks", str(pts), "--image-size", "817", "1024"]
    assert main([*args, "-o", str(tmp_path / "cam"), "--mesh-frame", "camera"]) == 0
    assert main([*args, "-o", str(tmp_path / "up")]) == 0
    cam, up = (read_mesh(tmp_path / d / "einstein_face0.obj").vertices for d in ("cam", "up"))
    np.testing.assert_allclose(cam, up @ R_FRONTAL, atol=1e-9)
    assert cam[FOREHEAD, 1] < cam[CHIN, 1] and up[FOREHEAD, 1] > up[CHIN, 1]
    assert json.loads((tmp_path / "cam" / "einstein.json").read_text())["outputs"]["mesh_frame"] == "camera"
    capsys.readouterr()
    assert main([*args, "-o", str(tmp_path / "bad"), "--mesh-frame", "opengl"]) == 2
    assert capsys.readouterr().err == ("candidefit: error: --mesh-frame must be one of y-up, camera, "
                                       "got 'opengl'\n")
    assert not (tmp_path / "bad").exists()


def test_export_result_without_pose_is_in_model_coordinates(fits, tmp_path):
    pytest.importorskip("trimesh")
    from candidefit.io.mesh import read_mesh

    good = fits["projective"]
    deep = _flat(good)
    assert deep.pose is None
    m = read_mesh(deep.export(tmp_path / "face.obj"))
    np.testing.assert_allclose(m.vertices, good.mesh.v_hat, rtol=0, atol=1e-9)
    with pytest.raises(InputError, match="unknown mesh file type '.gltf'"):
        good.export(tmp_path / "face.gltf")


@pytest.mark.parametrize("name,file_type,message,param", [
    ("x.xyz", None, "unknown mesh file type '.xyz'; use one of .obj, .ply, .glb, .off, .stl, .morph.glb", "path"),
    ("x", None, "unknown mesh file type (no suffix); use one of .obj, .ply, .glb, .off, .stl, .morph.glb", "path"),
    ("x.obj", "xyz", "unknown mesh file type '.xyz'; use one of .obj, .ply, .glb, .off, .stl, .morph.glb",
     "file_type"),
    ("", None, "is a folder; give a mesh file name (face.obj, face.morph.glb ...)", "path")])
def test_export_names_its_formats_and_the_argument(fits, tmp_path, name, file_type, message, param):
    """An unknown type lists every format export writes (.morph.glb too); a folder says so; nothing written."""
    path = tmp_path / name if name else tmp_path
    with pytest.raises(InputError) as info:
        fits["projective"].export(path, file_type)
    assert (str(info.value), info.value.param) == (f"{path}: {message}", param)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["face.obj", "face.ply", "face.morph.glb"])
def test_export_makes_the_folders_it_lacks_as_every_writer(fits, model, tmp_path, name):
    """``export("/nosuch/dir/face.obj")`` makes the folder, as ``write_pts``, ``TrackResult.to_gltf``
    and the command line's outputs do (one rule: :func:`candidefit.util.atomic.write_file`); a
    folder that cannot be made (a file in its place) is an InputError naming the path."""
    if name.endswith(".glb"):
        pytest.importorskip("pygltflib")
    r = fits["projective"]
    flat, deep = r.export(tmp_path / name, model=model), r.export(tmp_path / "a" / "b" / name, model=model)
    assert deep == tmp_path / "a" / "b" / name and deep.read_bytes() == flat.read_bytes()
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError) as exc:
        r.export(tmp_path / "file" / "sub" / name, model=model)
    assert str(tmp_path / "file" / "sub" / name) in str(exc.value)
