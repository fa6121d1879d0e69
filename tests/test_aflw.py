"""Tests of candidefit.evaluation.aflw_data / aflw (``evaluate aflw2000``): AFLW2000-3D's angle
convention checked on the data set's exact-pose images (their ``.mat`` files), the one frame change from
a camera rotation (candidefit, solvePnP, eos) to AFLW's convention, the metrics, the reader's bad input
and the command's JSON keys."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import candidefit
from candidefit.evaluation.aflw_data import (
    aflw_angles,
    aflw_rotation,
    aflw_rotation_from_camera,
    angle_error_deg,
    camera_rotation_from_opengl,
    geodesic_deg,
    protocol_faces,
    read_aflw,
)
from candidefit.geometry.rotations import rotation_from_euler

AFLW = Path(__file__).resolve().parents[1].parent / "shared" / "aflw2000"
EOS_DIR = AFLW.parent / "eos-sfm"
needs_aflw = pytest.mark.skipif(not (AFLW / "images").is_dir(), reason=f"AFLW2000-3D {AFLW} not found")
#: iBUG-68 left/right pairs (0-based): brows, eyes, nostrils, mouth corners.
PAIRS = ((17, 26), (19, 24), (21, 22), (36, 45), (39, 42), (31, 35), (48, 54), (0, 16), (4, 12))
KEYS = ("yaw_mae_deg", "pitch_mae_deg", "roll_mae_deg", "mae_deg", "geodesic_median_deg", "geodesic_p95_deg",
        "over_10deg_fraction", "pitch_bias_frontal_deg", "bins", "ms_per_face")


def _mat(stem: str):
    """``(yaw, pitch, roll, t, scale, pt3d (68, 3), height)`` of one of the nine images."""
    Image = pytest.importorskip("PIL.Image", reason="the image's height needs Pillow (the image extra)")
    from scipy.io import loadmat

    m = loadmat(str(AFLW / "images" / f"{stem}.mat"))
    pp = m["Pose_Para"].ravel()
    pitch, yaw, roll = np.degrees(pp[:3])
    with Image.open(AFLW / "images" / f"{stem}.jpg") as im:
        height = im.size[1]
    return yaw, pitch, roll, pp[3:6], pp[6], m["pt3d_68"].T, height


def _model_points(stem: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The face's 3D landmarks in AFLW's model frame (the ground-truth pose undone), its 2D landmarks
    (0-based) and its rotation: ``V = (u, H + 1 − v, z)``, ``X = Rᵀ (V − t) / s``."""
    yaw, pitch, roll, t, s, pt, h = _mat(stem)
    R = aflw_rotation(yaw, pitch, roll)
    V = np.column_stack([pt[:, 0], h + 1 - pt[:, 1], pt[:, 2]])
    return (V - t) @ R / s, pt[:, :2] - 1.0, R


def _stems():
    return sorted(p.stem for p in (AFLW / "images").glob("*.mat")) if (AFLW / "images").is_dir() else []


@needs_aflw
@pytest.mark.parametrize("stem", _stems())
def test_mat_pose_applied_to_a_symmetric_face_reproduces_the_2d_landmarks(stem):
    """AFLW's convention (README): with the exact pose, the face's 3D landmarks come back to a
    frontal, left/right symmetric face in the model frame (x to the image's right, y up, z to the
    camera), even at 70° yaw; that symmetric face, posed with R·X·s + t and put in pixels as
    u = V_x, v = H + 1 − V_y, lands on the 2D landmarks."""
    yaw, pitch, roll, t, s, pt, h = _mat(stem)
    X, uv, R = _model_points(stem)
    eyes = float(np.linalg.norm(X[45] - X[36]))
    for a, b in PAIRS:
        assert abs(X[a, 0] + X[b, 0]) < 0.1 * eyes, (a, b)  # mirrored across x = 0 (measured: at most 0.075)
        assert abs(X[a, 1] - X[b, 1]) < 0.1 * eyes and abs(X[a, 2] - X[b, 2]) < 0.1 * eyes, (a, b)
    assert X[30, 2] > X[36, 2] + 0.3 * eyes and X[36, 1] > X[8, 1] + eyes  # nose toward the camera, eyes above chin
    sym = X.copy()
    for a, b in PAIRS:
        sym[[a, b]] = (X[[a, b]] + X[[b, a]] * [-1.0, 1.0, 1.0]) / 2.0
    V = s * sym @ R.T + t
    back = np.column_stack([V[:, 0], h + 1 - V[:, 1]]) - 1.0
    eyes_px = float(np.linalg.norm(uv[45] - uv[36]))
    assert np.max(np.linalg.norm(back - uv, axis=1)) < 0.1 * max(eyes_px, 20.0)


@needs_aflw
def test_pose_gt_files_agree_with_the_mat_files():
    import csv

    rows = {r["id"]: r for r in csv.DictReader(open(AFLW / "images" / "pose_gt_exact.csv", encoding="utf-8"))}
    for stem in _stems():
        yaw, pitch, roll, *_ = _mat(stem)
        r = rows[stem]
        assert np.allclose([float(r["yaw_deg"]), float(r["pitch_deg"]), float(r["roll_deg"])], [yaw, pitch, roll],
                           atol=1e-3)


@needs_aflw
@pytest.mark.parametrize("stem", _stems())
def test_a_solvepnp_camera_rotation_converts_to_the_mat_angles(stem):
    """OpenCV's solvePnP of the face's own 3D landmarks to its 2D landmarks (near-orthographic
    camera: the data set's projection is weak-perspective) gives a camera rotation; the frame
    change turns it into the .mat's angles."""
    cv2 = pytest.importorskip("cv2")
    yaw, pitch, roll, *_ = _mat(stem)
    X, uv, R = _model_points(stem)
    f = 1e5
    K = np.array([[f, 0, 224.5], [0, f, 224.5], [0, 0, 1.0]])
    ok, rv, tv = cv2.solvePnP(X, uv, K, None, flags=cv2.SOLVEPNP_EPNP)
    ok, rv, tv = cv2.solvePnP(X, uv, K, None, rv, tv, True, flags=cv2.SOLVEPNP_ITERATIVE)
    Ra = aflw_rotation_from_camera(cv2.Rodrigues(rv)[0])
    assert geodesic_deg(Ra, R) < 1.0
    assert np.max(np.abs(angle_error_deg(aflw_angles(Ra), (yaw, pitch, roll)))) < 1.0


def test_aflw_rotation_and_angles_are_inverse_and_follow_zhu():
    rng = np.random.default_rng(0)
    for yaw, pitch, roll in rng.uniform([-89, -99, -99], [89, 99, 99], size=(50, 3)):
        R = aflw_rotation(yaw, pitch, roll)
        assert np.allclose(aflw_angles(R), (yaw, pitch, roll), atol=1e-9)
    p, y, r = np.radians([20.0, 30.0, 10.0])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    Ry = np.array([[np.cos(y), 0, -np.sin(y)], [0, 1, 0], [np.sin(y), 0, np.cos(y)]])
    Rz = np.array([[np.cos(r), np.sin(r), 0], [-np.sin(r), np.cos(r), 0], [0, 0, 1]])
    assert np.allclose(aflw_rotation(30.0, 20.0, 10.0), Rx @ Ry @ Rz)


@pytest.mark.parametrize("head, expected", [((30.0, 0.0, 0.0), (-30.0, 0.0, 0.0)),
                                            ((0.0, 20.0, 0.0), (0.0, -20.0, 0.0)),
                                            ((0.0, 0.0, 15.0), (0.0, 0.0, -15.0))])
def test_candidefit_single_angles_convert_to_aflw_signs(head, expected):
    """candidefit: yaw > 0 nose to the viewer's right, pitch > 0 looking down, roll > 0 counter-clockwise;
    AFLW: yaw > 0 toward image left, pitch > 0 chin up, roll > 0 clockwise: each sign reversed."""
    assert np.allclose(aflw_angles(aflw_rotation_from_camera(rotation_from_euler(*head))), expected, atol=1e-9)


def test_candidefit_rotation_converts_to_the_aflw_pose_that_draws_the_same_image(model):
    """A known candidefit pose (weak-perspective camera of the CANDIDE-3 vertices, candidefit's own
    projection) and the AFLW pose the frame change gives draw the same image (AFLW's projection
    u = V_x, v = H + 1 − V_y), for a combined yaw, pitch and roll."""
    from candidefit.geometry.cameras import WeakPerspectiveCamera
    from candidefit.geometry.rotations import axis_angle_from_euler

    X = model.vertices
    for head in ((35.0, -20.0, 12.0), (-60.0, 25.0, -8.0), (5.0, 40.0, 30.0)):
        cam = WeakPerspectiveCamera(axis_angle_from_euler(*head), 150.0, np.array([225.0, 225.0]))
        ours = cam.project(X)
        yaw, pitch, roll = aflw_angles(aflw_rotation_from_camera(rotation_from_euler(*head)))
        V = 150.0 * X @ aflw_rotation(yaw, pitch, roll).T
        theirs = np.column_stack([V[:, 0], 451 - V[:, 1]]) - 1.0
        assert np.allclose(ours - ours.mean(axis=0), theirs - theirs.mean(axis=0), atol=1e-9)


def test_opengl_rotation_of_a_frontal_face_is_aflw_identity():
    assert np.allclose(aflw_rotation_from_camera(camera_rotation_from_opengl(np.eye(3))), np.eye(3))


@pytest.mark.skipif(not (EOS_DIR / "sfm_shape_3448.bin").is_file(), reason="no Surrey Face Model")
def test_eos_and_solvepnp_recover_a_known_aflw_pose_of_the_sfm_mean_face():
    """Landmarks drawn from the Surrey Face Model's mean shape at a known AFLW pose, with each method's
    own camera (eos: AFLW's weak-perspective projection, the inner points; solvePnP: the pinhole camera of focal length
    450 px, the model rotated by diag(1, −1, −1)·R into OpenCV's camera frame): each, through the frame
    change, gives the pose back."""
    pytest.importorskip("eos")
    cv2 = pytest.importorskip("cv2")
    from candidefit.evaluation import aflw
    from candidefit.evaluation.bench import eos_landmarks, eos_setup

    pts = aflw.sfm_ibug_points(EOS_DIR)
    eos, morph, mapper, edges, contour, model_contour = eos_setup(EOS_DIR)
    K = np.array([[450.0, 0, 224.5], [0, 450.0, 224.5], [0, 0, 1]])
    for truth in ((40.0, 15.0, -10.0), (-25.0, -10.0, 5.0), (10.0, 0.0, 20.0), (70.0, -5.0, 0.0)):
        R = aflw_rotation(*truth)
        rv = cv2.Rodrigues(np.diag([1.0, -1.0, -1.0]) @ R)[0]
        uv = cv2.projectPoints(np.nan_to_num(pts), rv, np.array([10.0, -5.0, 900.0]), K, None)[0].reshape(-1, 2)
        uv[np.isnan(pts[:, 0])] = np.nan
        Rp = aflw_rotation_from_camera(aflw.solvepnp_rotation(pts, uv, (450, 450)))
        assert geodesic_deg(Rp, R) < 0.01, truth
        V = 1.2 * np.nan_to_num(pts) @ R.T + [225.0, 225.0, 0.0]
        uv = np.column_stack([V[:, 0], 451 - V[:, 1]]) - 1.0
        uv[np.isnan(pts[:, 0])] = np.nan
        uv[:17] = np.nan  # the jaw: eos moves it to the silhouette, these are fixed vertices
        _, rp, _, _ = eos.fitting.fit_shape_and_pose(morph, eos_landmarks(eos, uv), mapper, 450, 450, edges,
                                                     contour, model_contour)
        Re = aflw_rotation_from_camera(camera_rotation_from_opengl(np.asarray(rp.get_modelview())[:3, :3]))
        assert geodesic_deg(Re, R) < 0.1, truth


def _rec(yaw_gt, err, method="m"):
    from candidefit.evaluation.aflw import PoseRecord

    return PoseRecord("f", yaw_gt, 0.0, 0.0, "pt3d68", method, 1.0, yaw_gt + err[0], err[1], err[2],
                      float(np.linalg.norm(err)))


def test_pose_metrics_mae_bins_bias_and_over_10():
    from candidefit.evaluation.aflw import PoseRecord, pose_metrics

    recs = [_rec(10.0, (2.0, 4.0, 0.0)), _rec(-20.0, (-2.0, -2.0, 0.0)), _rec(45.0, (0.0, 12.0, 1.0)),
            _rec(95.0, (359.0 - 360.0, 0.0, 0.0)),
            PoseRecord("g", 0.0, 0.0, 0.0, "pt3d68", "m", 3.0, error="no head pose")]
    m = pose_metrics(recs)
    assert set(KEYS) <= set(m) and m["faces"] == 5 and m["no_pose"] == 1
    assert m["yaw_mae_deg"] == pytest.approx((2 + 2 + 0 + 1) / 4)
    assert m["pitch_mae_deg"] == pytest.approx((4 + 2 + 12 + 0) / 4)
    assert m["over_10deg_fraction"] == pytest.approx(0.25)
    assert m["pitch_bias_frontal_deg"] == pytest.approx(1.0)
    assert [m["bins"][b]["faces"] for b in ("0-30", "30-60", "60-90")] == [2, 1, 1]
    assert m["bins"]["30-60"]["pitch_bias_deg"] == pytest.approx(12.0)
    assert m["ms_per_face"] == pytest.approx(1.0)


def test_pose_metrics_se_coverage_and_warned_counts():
    """se_coverage counts the faces whose head-angle error is within 1.96 SE; warned counts
    pose_unreliable among the faces off by > 10° and among the others; baselines have neither."""
    from dataclasses import replace

    from candidefit.evaluation.aflw import pose_metrics

    recs = [replace(_rec(0.0, (1.0, 0.0, 0.0)), se=(1.0, 1.0, 1.0), warned=False),   # yaw inside
            replace(_rec(0.0, (3.0, 0.0, 0.0)), se=(1.0, 1.0, 1.0), warned=True),    # yaw outside
            replace(_rec(0.0, (0.0, 15.0, 0.0)), se=(1.0, 10.0, 1.0), warned=True),  # pitch inside, off by 15
            replace(_rec(0.0, (0.0, 0.0, 12.0)), se=(1.0, 1.0, 2.0), warned=False)]  # roll outside, off by 12
    m = pose_metrics(recs)
    assert m["se_coverage"] == pytest.approx({"yaw": 0.75, "pitch": 1.0, "roll": 0.75})
    assert m["warned"] == {"over_10deg": 1, "over_10deg_faces": 2, "good": 1, "good_faces": 2}
    assert "se_coverage" not in pose_metrics([_rec(0.0, (1.0, 0.0, 0.0))])


@pytest.mark.parametrize("missing, left_out", [("eos", {"eos"}), ("cv2", {"solvepnp"})])
def test_a_missing_extra_leaves_its_baseline_out_with_one_line_naming_the_extra(monkeypatch, missing, left_out):
    import importlib.util

    from candidefit.evaluation.aflw import available_baselines

    for other in {"eos", "cv2"} - {missing}:  # the other baseline's extra must be there for the count
        pytest.importorskip(other)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == missing else real(name, *a))
    lines: list[str] = []
    got = available_baselines(EOS_DIR, lines.append)
    assert set(got) == {"eos", "solvepnp"} - left_out and len(lines) == len(left_out)
    extra = "candidefit[eos]" if missing == "eos" else "candidefit[image]"
    assert all(ln.startswith("baseline ") and extra in ln for ln in lines), lines


def test_the_solvepnp_points_are_read_without_eos_as_eos_reads_them(monkeypatch, tmp_path):
    """solvePnP's 68 Surrey Face Model points come from the model files alone (a lean install
    without eos-py runs the solvePnP baseline): the same points as through eos's own readers; a
    file that is not the model is an InputError naming the folder."""
    import shutil
    import sys

    from candidefit.errors import InputError
    from candidefit.evaluation import aflw

    if not (EOS_DIR / "sfm_shape_3448.bin").is_file():
        pytest.skip(f"no Surrey Face Model in {EOS_DIR}")
    with monkeypatch.context() as mp:
        mp.setitem(sys.modules, "eos", None)  # import eos: ImportError
        pts = aflw.sfm_ibug_points(EOS_DIR)
    assert pts.shape == (68, 3) and [k for k in range(68) if np.isnan(pts[k, 0])] == [60, 64]
    eos = pytest.importorskip("eos")
    mean = np.asarray(eos.morphablemodel.load_model(str(EOS_DIR / "sfm_shape_3448.bin")).get_shape_model()
                      .get_mean(), float).reshape(-1, 3)
    assert np.array_equal(aflw._sfm_mean(EOS_DIR / "sfm_shape_3448.bin"), mean)
    mapper = eos.core.LandmarkMapper(str(EOS_DIR / "ibug_to_sfm.txt"))
    for k in range(17, 68):  # the points of the mapping (the jaw is on the model's outline)
        v = mapper.convert(str(k + 1))
        assert (v is None and np.isnan(pts[k, 0])) or np.array_equal(pts[k], mean[int(v)])
    bad = tmp_path / "sfm"
    shutil.copytree(EOS_DIR, bad)
    bad.chmod(0o755)
    (bad / "sfm_shape_3448.bin").chmod(0o644)
    (bad / "sfm_shape_3448.bin").write_bytes(b"\x01\x00\x00\x00\x05\x00\x00\x00\x01\x00\x00\x00")
    with pytest.raises(InputError, match="the Surrey Face Model files cannot be read: .*not a Surrey Face Model file"
                       ) as exc:
        aflw.sfm_ibug_points(bad)
    assert exc.value.path == str(bad)


# ------------------------------------------------------------------------------------------ reading


def _small_copy(tmp_path: Path, rows: int = 6) -> Path:
    """The first ``rows`` faces of each file, in a folder of their own."""
    out = tmp_path / "aflw"
    out.mkdir()
    for name in ("pose_gt.csv", "landmarks_pt3d68.csv", "landmarks_reannotated68.csv"):
        lines = (AFLW / name).read_text(encoding="utf-8").splitlines(keepends=True)
        (out / name).write_text("".join(lines[:rows + 1]), encoding="utf-8")
    shutil.copytree(AFLW / "images", out / "images")
    return out


@needs_aflw
def test_read_aflw_skips_and_counts_a_bad_row_naming_file_and_line(tmp_path):
    folder = _small_copy(tmp_path)
    p = folder / "landmarks_pt3d68.csv"
    lines = p.read_text(encoding="utf-8").splitlines(keepends=True)
    cells = lines[3].split(",")
    cells[5] = "abc"
    lines[3] = ",".join(cells)
    p.write_text("".join(lines), encoding="utf-8")
    warned = []
    data = read_aflw(folder, warn=warned.append)
    assert len(data.faces) == 5 and len(data.skipped) == 1  # the bad row, its face counted once
    assert warned[0].startswith(f"{p}:4: skipping row") and "'abc' is not a number" in warned[0] and len(warned) == 1
    assert [f.pose.index for f in protocol_faces(data.faces)] == sorted(f.pose.index for f in data.faces)


def _set_cell(path: Path, line: int, column: str, value: str | None) -> str:
    """Set ``column`` of line ``line`` (1-based) of a CSV file to ``value`` (None: cut the row
    before that column); the row's id."""
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    k = lines[0].strip().split(",").index(column)
    cells = lines[line - 1].rstrip("\n").split(",")
    cells = cells[:k] if value is None else cells[:k] + [value] + cells[k + 1:]
    lines[line - 1] = ",".join(cells) + "\n"
    path.write_text("".join(lines), encoding="utf-8")
    return cells[0]


@needs_aflw
@pytest.mark.parametrize("value", ["1e12", "5000", "-1000"])
def test_read_aflw_skips_a_row_with_a_point_far_outside_the_image(tmp_path, value):
    """A landmark far outside the image: the row skipped with MUCT's words, counted (a point a
    little outside, as pt3d_68's model points of a face at the crop's edge lie, is kept)."""
    folder = _small_copy(tmp_path)
    p = folder / "landmarks_pt3d68.csv"
    rid = _set_cell(p, 2, "x0", value)
    _set_cell(p, 3, "y5", "-100")  # 1-based: 101 px above a 450-px image, kept
    warned = []
    data = read_aflw(folder, warn=warned.append)
    header, row = p.read_text(encoding="utf-8").splitlines()[:2]
    y0 = float(row.split(",")[header.split(",").index("y0")])  # the file's values, 1-based as it gives them
    assert warned[0] == (f"{p}:2: skipping row ({rid}): point 0 ({float(value):g}, {y0:g}) lies outside "
                         "the 450 x 450 image")
    assert len(warned) == 1  # the face is not counted again for the pose file
    assert len(data.faces) == 5 and len(data.skipped) == 1 and rid not in {f.id for f in data.faces}


@needs_aflw
def test_read_aflw_names_the_id_of_a_truncated_row(tmp_path):
    folder = _small_copy(tmp_path)
    p = folder / "landmarks_pt3d68.csv"
    rid = _set_cell(p, 4, "x9", None)
    warned = []
    read_aflw(folder, warn=warned.append)
    assert warned[0] == f"{p}:4: skipping row ({rid}): 21 columns, the header has 141"


def test_a_non_finite_rotation_is_a_failed_record():
    """A baseline that returns a NaN rotation (eos on absurd points) is a failed record, not an SVD
    traceback."""
    from candidefit.evaluation.aflw import _record
    from candidefit.evaluation.aflw_data import AflwFace, AflwPose

    face = AflwFace(AflwPose("f", 0, 10.0, 0.0, 0.0, "gt_mat", True, 2), {}, (450, 450))
    rec = _record(face, "pt3d68", "eos", np.full((3, 3), np.nan), 1.0, None)
    assert rec.error == "the head pose is not finite" and rec.geodesic_deg is None


@needs_aflw
def test_a_negative_scale_of_the_linear_solve_is_a_fitted_face(model):
    """aflw2000_1081's re-annotated landmarks (point 16 ~194 px off): A6's and A's linear solve give a
    negative scale; the face is fitted (``negative_scale``), not a failed record with an InputError."""
    from candidefit.evaluation.aflw import _AflwWorker, _face_records

    face = next(f for f in read_aflw(AFLW, sets=("reannotated",)).faces if f.id == "aflw2000_1081")
    recs = _face_records(_AflwWorker(model, ("A6", "A"), (), EOS_DIR), face)
    assert [(r.method, r.ok, r.error) for r in recs] == [("A6", True, None), ("A", True, None)]
    assert all(r.geodesic_deg is not None and r.se is not None for r in recs)


@needs_aflw
@pytest.mark.slow
def test_cli_skips_a_row_with_a_huge_landmark(tmp_path):
    """The trial's repro: x0 = 1e12 on the first row, one warning line naming it, exit 0, the JSON
    counts it among the skipped rows (it was an SVD traceback, exit 1)."""
    from tests.forked_cli import run_cli

    folder = _small_copy(tmp_path, rows=3)
    rid = _set_cell(folder / "landmarks_pt3d68.csv", 2, "x0", "1e12")
    child = run_cli(["evaluate", "aflw2000", "--aflw", str(folder), "--faces", "2", "--no-detect", "--landmarks",
                     "pt3d68", "--variants", "DLT-S-lambda", "--json"], tmp_path)
    assert child.status == 0 and "Traceback" not in child.stderr, child.stderr
    hits = [ln for ln in child.stderr.splitlines() if "lies outside the 450 x 450 image" in ln]
    assert len(hits) == 1 and f"landmarks_pt3d68.csv:2: skipping row ({rid}): point 0 (1e+12," in hits[0]
    out = json.loads(child.stdout)
    assert out["skipped"] == 1 and out["faces"] == 2


@needs_aflw
def test_more_faces_asked_than_there_are_is_one_warning_line(tmp_path, model):
    """``faces=5`` on a folder of 3 protocol faces: the 3 are evaluated with one warning line saying so."""
    from candidefit.evaluation.aflw import AflwConfig, run_aflw

    folder = _small_copy(tmp_path, rows=3)
    for asked in (5, 3):
        warned: list[str] = []
        summary, _ = run_aflw(AflwConfig(aflw=folder, sets=("pt3d68",), faces=asked, variants=("A6-WP",),
                                         photos=False), model, warn=warned.append)
        ours = [w for w in warned if w.startswith("faces:")]
        line = f"faces: only 3 in the protocol faces of {folder} (5 asked); all 3 are evaluated"
        expect = [line] if asked == 5 else []
        assert summary["faces"] == 3 and ours == expect and [w for w in summary["warnings"] if w in ours] == expect
        made_by = (summary["candidefit_version"], summary["model_fingerprint"])
        assert made_by == (candidefit.__version__, model.fingerprint)


@needs_aflw
def test_no_photo_path_is_photos_null_and_a_missing_images_folder_one_warning_line(tmp_path, model):
    """Without the photo path (``photos=False``, the CLI's ``--no-detect``) ``photos`` is null; with it,
    a folder without ``images/`` (or with no image in it) is one warning line naming it, ``photos`` null."""
    from dataclasses import replace

    from candidefit.evaluation.aflw import AflwConfig, run_aflw

    folder = _small_copy(tmp_path, rows=2)
    shutil.rmtree(folder / "images")
    base = AflwConfig(aflw=folder, sets=("pt3d68",), variants=("A6-WP",))
    for photos, make, expect in ((False, False, []), (True, False, [f"{folder / 'images'}: no such folder"]),
                                 (True, True, [f"{folder / 'images'}: no .jpg with its .mat"])):
        if make:
            (folder / "images").mkdir()
        warned: list[str] = []
        summary, _ = run_aflw(replace(base, photos=photos), model, warn=warned.append)
        assert "photos" in summary and summary["photos"] is None
        assert [w for w in warned if "photo" in w] == [f"photo path left out: {e}" for e in expect]


@needs_aflw
@pytest.mark.parametrize("damage", ["missing", "header"])
def test_read_aflw_refuses_a_missing_or_malformed_file(tmp_path, damage):
    from candidefit.errors import InputError

    folder = _small_copy(tmp_path)
    p = folder / "pose_gt.csv"
    if damage == "missing":
        p.unlink()
    else:
        p.write_text("id,yaw\n1,2\n", encoding="utf-8")
    with pytest.raises(InputError) as exc:
        read_aflw(folder)
    assert exc.value.path == str(p) and (damage == "missing" or exc.value.line == 1)


# ------------------------------------------------------------------------------------------ the command


@needs_aflw
def test_cli_json_has_the_keys(tmp_path):
    """``evaluate aflw2000 --json`` on a few faces: one JSON object with the issue's keys."""
    from tests.forked_cli import run_cli

    pytest.importorskip("matplotlib", reason="-o writes plots (the plot extra)")

    child = run_cli(["evaluate", "aflw2000", "--faces", "3", "--variants", "DLT-S-lambda,A6-WP",
                     "--no-detect", "--json", "-o", str(tmp_path / "out")], tmp_path)
    assert child.status == 0, child.stderr
    out = json.loads(child.stdout)
    written = json.loads((tmp_path / "out" / "results.json").read_text(encoding="utf-8"))
    files = written.pop("outputs")["files"]  # the run's set (candidefit.io.fileset), else the --json object
    assert written == out
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"report.md", "results.json", "records.csv",
                                                             "geodesic.png", "yaw_bins.png", "pitch_error.png"}
    assert {f["name"] for f in files} == {"report.md", "records.csv", "geodesic.png", "yaw_bins.png", "pitch_error.png"}
    report = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    assert "| DLT-S-lambda |" in report and "| DLT-S-lambda | pt3d68 |" in report  # the standard errors' table
    header = (tmp_path / "out" / "records.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    assert header[-3:] == ["se_yaw", "se_pitch", "se_roll"] and "warned" in header
    assert out["faces"] == 3 and out["landmarks"] == ["pt3d68", "reannotated"]
    for s in out["landmarks"]:
        block = out["sets"][s]
        for m in [block["methods"]["DLT-S-lambda"], block["methods"]["A6-WP"], *block["baselines"].values()]:
            assert set(KEYS) <= set(m)
            assert set(m["bins"]) == {"0-30", "30-60", "60-90"}
        dlt = block["methods"]["DLT-S-lambda"]
        assert set(dlt["se_coverage"]) == {"yaw", "pitch", "roll"}
        assert dlt["warned"]["over_10deg_faces"] + dlt["warned"]["good_faces"] == 3
        assert all("se_coverage" not in m for m in block["baselines"].values())
        assert set(block["baselines"]) <= {"eos", "solvepnp"}


@needs_aflw
@pytest.mark.slow
@pytest.mark.parametrize("case", ["no-folder", "bad-header", "bad-row"])
def test_cli_bad_input(tmp_path, case):
    """A missing folder or malformed file: one line naming it, exit 2, nothing in -o; a bad row:
    one warning line naming file and line, the run goes on."""
    from tests.forked_cli import run_cli

    pytest.importorskip("matplotlib", reason="-o writes plots (the plot extra)")

    folder = _small_copy(tmp_path, rows=3)
    if case == "no-folder":
        folder = tmp_path / "nowhere"
    elif case == "bad-header":
        (folder / "landmarks_reannotated68.csv").write_text("id,x0\n", encoding="utf-8")
    else:
        p = folder / "pose_gt.csv"
        lines = p.read_text(encoding="utf-8").splitlines(keepends=True)
        p.write_text("".join(lines[:2]) + "broken,row\n" + "".join(lines[2:]), encoding="utf-8")
    out = tmp_path / "out"
    child = run_cli(["evaluate", "aflw2000", "--aflw", str(folder), "--variants", "DLT-S-lambda",
                     "--no-detect", "--json", "-o", str(out)], tmp_path)
    lines = child.error_lines
    if case == "bad-row":
        assert child.status == 0, child.stderr
        assert any("pose_gt.csv:3: skipping row" in ln for ln in child.stderr.splitlines())
        assert json.loads(child.stdout)["skipped"] == 1 and json.loads(child.stdout)["faces"] == 3  # the 3 good rows
    else:
        assert child.status == 2 and len(lines) == 1 and "Traceback" not in child.stderr
        assert (f"{folder}: --aflw: not a directory" if case == "no-folder" else "landmarks_reannotated68.csv:1:") \
            in lines[0], lines
        assert not out.exists()


@pytest.mark.parametrize("args,option", [
    (["--landmarks", "ibug49"], "--landmarks"),
    (["--faces", "0"], "--faces"),
    (["--aflw", "/nonexistent/dir"], "--aflw"),
    (["--variants", "A6,DLT-Z"], "DLT-Z"),
    (["--jobs", "0"], "--jobs"),
])
def test_bad_aflw_options_refused_with_one_line(args, option, capsys):
    from candidefit.cli.app import main

    assert main(["evaluate", "aflw2000", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("candidefit: error: ") and option in err, err


@needs_aflw
@pytest.mark.slow
def test_the_nine_images_through_the_photo_path_with_their_mat_pose(model):
    """dlib and MediaPipe on the nine images (DLT-S-λ): every row has the .mat pose; MediaPipe
    poses every face, and its median error stays well below a sign or axis mix-up's."""
    from candidefit.evaluation.aflw import photo_poses

    lines: list[str] = []
    out = photo_poses(AFLW / "images", model, lines.append)
    assert out["images"] == 9 and len(out["rows"]) == 9 * len(out["detectors"])
    for r in out["rows"]:
        assert np.allclose(_mat(Path(r["image"]).stem)[:3], (r["yaw_gt"], r["pitch_gt"], r["roll_gt"]))
    if "mediapipe" in out["detectors"]:
        mp = out["detectors"]["mediapipe"]
        assert mp["posed"] == 9 and mp["geodesic_median_deg"] < 20.0


@needs_aflw
def test_a_bad_mat_or_photo_of_the_photo_path_is_left_out_with_one_line(model, tmp_path, monkeypatch):
    """A .mat scipy cannot read, one whose Pose_Para is short or NaN, and a truncated photo: each one
    warning line naming the file, the other images go on (no traceback, no NaN turned into 180°)."""
    pytest.importorskip("dlib")  # a detector to run the photo path with
    import scipy.io

    import candidefit.photo.pipeline as pipeline
    from candidefit.evaluation.aflw import photo_poses
    from candidefit.photo.pipeline import ImageFit

    good = sorted((AFLW / "images").glob("*.jpg"))[0]
    for stem in ("good", "garbage", "short", "nan", "truncated"):
        shutil.copy(good.with_suffix(".mat"), tmp_path / f"{stem}.mat")
        shutil.copy(good, tmp_path / f"{stem}.jpg")
    (tmp_path / "garbage.mat").write_text("garbage")
    scipy.io.savemat(tmp_path / "short.mat", {"Pose_Para": [[0.1, 0.2]]})
    scipy.io.savemat(tmp_path / "nan.mat", {"Pose_Para": [[np.nan, 0.2, 0.1, 0, 0, 0, 1]]})
    (tmp_path / "truncated.jpg").write_bytes(good.read_bytes()[:500])
    real = pipeline.fit_image  # reads the truncated photo (and fails); the others need no fit here
    monkeypatch.setattr(pipeline, "fit_image", lambda path, *a, **k: real(path, *a, **k) if "truncated" in path
                        else ImageFit(path, None, (450, 450), (), 0, {}))
    lines: list[str] = []
    out = photo_poses(tmp_path, model, lines.append)
    assert out["images"] == 2 and sorted({r["image"] for r in out["rows"]}) == ["good.jpg", "truncated.jpg"]
    skipped = [line for line in lines if "skipping" in line]
    assert len(skipped) == 3 and all(f"{tmp_path}/" in line for line in skipped)
    assert "Pose_Para must start with three finite angles (pitch, yaw, roll), got [nan, 0.2, 0.1]" in "".join(lines)
    bad = [r for r in out["rows"] if r["image"] == "truncated.jpg"]
    assert bad and all("truncated or corrupt" in r["error"] for r in bad)


def test_a_corrupt_surrey_face_model_leaves_the_baselines_out_with_a_line(tmp_path):
    """A truncated sfm_shape_3448.bin: eos and solvePnP are left out before any fit, each with one
    line saying why (they failed on every face, only the JSON's errors said so)."""
    from candidefit.evaluation.aflw import _sfm_problem, available_baselines

    if not (EOS_DIR / "sfm_shape_3448.bin").is_file():
        pytest.skip(f"no Surrey Face Model in {EOS_DIR}")
    bad = tmp_path / "eos-sfm"
    shutil.copytree(EOS_DIR, bad)
    (bad / "sfm_shape_3448.bin").write_bytes((bad / "sfm_shape_3448.bin").read_bytes()[:1000])
    assert _sfm_problem(bad).startswith(f"{bad}: the Surrey Face Model files cannot be read")
    assert _sfm_problem(tmp_path / "none") == f"no Surrey Face Model in {tmp_path / 'none'} (sfm_shape_3448.bin)"
    assert _sfm_problem(EOS_DIR) is None
    lines: list[str] = []
    assert available_baselines(bad, lines.append) == () and len(lines) == 2  # one line each (or: an extra missing)
    assert all(f"{bad}: the Surrey Face Model files cannot be read" in line for line in lines if "it needs" not in line)


@needs_aflw
def test_the_terminal_shows_the_photo_path_table(tmp_path, model, capsys):
    """The CLI's AFLW output ends with the photo path's table when there is one (it was only in the
    JSON and report.md)."""
    from candidefit.cli.evaluate import _print_aflw
    from candidefit.evaluation.aflw import AflwConfig, run_aflw

    folder = _small_copy(tmp_path, rows=2)
    summary, _ = run_aflw(AflwConfig(aflw=folder, sets=("pt3d68",), variants=("A6-WP",), photos=False), model,
                          warn=lambda _m: None)
    summary["photos"] = {"images": 1, "detectors": {}, "rows": [
        {"image": "image00050.jpg", "detector": "dlib", "yaw_gt": 1.0, "pitch_gt": 2.0, "roll_gt": 3.0, "yaw": 1.5,
         "pitch": 2.5, "roll": 3.5, "geodesic_deg": 0.8}]}
    _print_aflw(summary)
    out = capsys.readouterr().out
    assert "The photo path (DLT-S-λ): 1 image" in out and "image00050.jpg" in out and "0.8" in out


@needs_aflw
def test_faces_limits_the_photo_path_and_the_report_says_what_ran(tmp_path, model, monkeypatch):
    """``faces=2`` runs the first 2 of the nine photo-path images (it ran all nine and said "9 images"
    whatever ``--faces``): the JSON and the heading say 2 of the 9, and through which detectors."""
    pytest.importorskip("dlib")
    import candidefit.photo.pipeline as pipeline
    from candidefit.evaluation.aflw import AflwConfig, run_aflw
    from candidefit.evaluation.aflw_report import aflw_markdown_report, photo_title
    from candidefit.photo.pipeline import ImageFit

    fitted: list[str] = []
    monkeypatch.setattr(pipeline, "fit_image", lambda path, *a, **k: fitted.append(Path(path).name) or ImageFit(
        path, None, (450, 450), (), 0, {}))  # no face: the rows say so, no detector run
    folder = _small_copy(tmp_path, rows=3)
    summary, _ = run_aflw(AflwConfig(aflw=folder, sets=("pt3d68",), faces=2, variants=("A6-WP",)), model,
                          warn=lambda _m: None)
    photos = summary["photos"]
    first = sorted(p.name for p in (AFLW / "images").glob("*.jpg"))[:2]
    assert summary["faces"] == 2 and photos["images"] == 2 and photos["images_in_folder"] == 9
    assert sorted(set(fitted)) == first and [r["image"] for r in photos["rows"]] == first * len(photos["detectors"])
    title = photo_title(photos)
    assert title == f"The photo path (DLT-S-λ): 2 of the 9 images, through {' and '.join(photos['detectors'])}"
    assert f"## {title}" in aflw_markdown_report(summary)
    assert photo_title({**photos, "images": 9}).startswith("The photo path (DLT-S-λ): 9 images, through ")


@needs_aflw
def test_read_aflw_says_of_a_landmark_row_without_a_pose_and_of_two_image_sizes(tmp_path):
    """A landmark row whose id no pose row has, and a face whose two landmark files give other image
    sizes: each skipped once with a line naming file and line (they were ignored, or the first
    file's size used)."""
    folder = _small_copy(tmp_path)
    pose = folder / "pose_gt.csv"
    lines = pose.read_text(encoding="utf-8").splitlines(keepends=True)
    lone = lines[6].split(",")[lines[0].split(",").index("id")]
    pose.write_text("".join(lines[:6]), encoding="utf-8")  # the 6th face has landmarks, no pose
    rid = _set_cell(folder / "landmarks_reannotated68.csv", 2, "height", "900")
    warned: list[str] = []
    data = read_aflw(folder, warn=warned.append)
    assert len(data.faces) == 4 and len(data.skipped) == 2 and len(warned) == 2
    assert warned[0] == (f"{pose}:2: skipping row ({rid}): its landmark files give other image sizes: 450 x 450, "
                         "450 x 900")
    assert warned[1] == f"{folder / 'landmarks_pt3d68.csv'}:7: skipping row ({lone}): no pose in pose_gt.csv"
