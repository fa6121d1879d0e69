"""The photo commands on the terminal (``candidefit.cli.app.main`` in-process): each face's
sanity-check warnings are one ``candidefit: warning: PATH: face K: ...`` line, a face whose
result is not finite fails its input, every error is one line with the flags' names."""

from __future__ import annotations

import math

import pytest

import candidefit.photo.pipeline
import candidefit.photo.tracking
from candidefit.cli.app import main
from candidefit.cli.common import cli_message, flag_names
from candidefit.errors import InputError
from candidefit.fit.checks import FitWarning
from candidefit.fit.result import FitResult
from candidefit.photo.pipeline import fit_image
from candidefit.photo.tracking import TrackOptions
from candidefit.photo.warmstart import ExponentialSmoother


@pytest.fixture
def einstein_pts(shared_dir):
    return shared_dir / "images" / "einstein.pts"


def _lines(err: str, kind: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith(f"candidefit: {kind}: ")]


def _not_finite_on_call(monkeypatch, bad_calls: set[int]):
    """Make the faces of the ``bad_calls``-th calls (1-based) of ``fit_image`` not finite."""
    real_fit, real_finite = candidefit.photo.pipeline.fit_image, FitResult.__dict__["finite"]
    bad_ids: set[int] = set()
    calls = []

    def fit(*args, **kwargs):
        res = real_fit(*args, **kwargs)
        calls.append(1)
        if len(calls) in bad_calls:
            bad_ids.update(id(face.result) for face in res.faces)
        return res

    monkeypatch.setattr(candidefit.photo.pipeline, "fit_image", fit)
    monkeypatch.setattr(FitResult, "finite",
                        property(lambda self: id(self) not in bad_ids and real_finite.__get__(self, FitResult)))


def _warnings_of_each_fit(monkeypatch, warnings):
    """Each fit's result gets ``warnings()`` as its warnings (where the setup adds its head pose)."""
    import dataclasses

    import candidefit.fit.setup

    def with_pose(result):
        return dataclasses.replace(result, warnings=warnings())

    monkeypatch.setattr(candidefit.fit.setup, "with_head_pose", with_pose)


def test_fit_prints_each_face_warning_as_one_line_and_exits_0(einstein_pts, capsys):
    assert main(["fit", "--landmarks", str(einstein_pts), "--image-size", "10", "10", "--method", "A6-WP"]) == 0
    err = capsys.readouterr().err
    warnings = _lines(err, "warning")
    assert len(warnings) == len(err.splitlines())  # nothing else on stderr
    prefix = f"candidefit: warning: {einstein_pts}: face 0: "
    assert all(w.startswith(prefix) for w in warnings)
    assert (prefix + "landmarks_outside_image: 50 of 50 feature points lie more than 1 px outside "
            "the 10 x 10 image") in warnings
    # exactly the result's warnings, in order
    res = fit_image(None, landmarks=einstein_pts, image_size=(10, 10), method="A6-WP")
    assert warnings == [prefix + w for w in res.faces[0].result.warnings]


def test_fit_without_warnings_prints_none(shared_dir, tmp_path, capsys):
    pytest.importorskip("cv2")
    pts = shared_dir / "images" / "einstein.pts"
    assert main(["fit", "--landmarks", str(pts), "--image", str(shared_dir / "images" / "einstein.jpg"),
                 "--method", "A6-WP", "-o", str(tmp_path)]) == 0
    assert capsys.readouterr().err == ""


def test_a_non_finite_face_fails_its_only_input_with_status_2(einstein_pts, tmp_path, monkeypatch, capsys):
    _not_finite_on_call(monkeypatch, {1})
    out = tmp_path / "out"
    assert main(["fit", "--landmarks", str(einstein_pts), "--image-size", "800", "800", "--method", "A6-WP",
                 "-o", str(out)]) == 2
    errors = _lines(capsys.readouterr().err, "error")
    assert errors == [f"candidefit: error: {einstein_pts}: face 0: the fit is not finite (NaN or inf); "
                      "nothing written for this input"]
    assert not out.exists() or list(out.iterdir()) == []  # nothing written


def test_a_non_finite_face_in_a_batch_is_status_1(shared_dir, tmp_path, monkeypatch, capsys):
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    _not_finite_on_call(monkeypatch, {2})
    photos = [shared_dir / "images" / n for n in ("einstein.jpg", "obama.jpg")]
    assert main(["fit", *map(str, photos), "--method", "A6-WP", "-o", str(tmp_path)]) == 1
    errors = _lines(capsys.readouterr().err, "error")
    assert len(errors) == 1 and errors[0].startswith(f"candidefit: error: {photos[1]}: face 0: the fit is not finite")
    assert (tmp_path / "einstein.json").is_file() and not (tmp_path / "obama.json").exists()


def test_a_file_name_with_a_line_break_is_one_error_line(tmp_path, capsys):
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    bad = tmp_path / "two\nlines.png"
    assert main(["fit", str(bad), "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == f"candidefit: error: {tmp_path}/two\\nlines.png: image file not found\n"


# --------------------------------------------------------------------------- Python names, CLI flags


@pytest.mark.parametrize("call, param, message", [
    (lambda p: fit_image(None, landmarks=p, image_size=(0, 10)), "image_size",
     "image_size must be positive, got 0 x 10"),
    (lambda p: fit_image(None, landmarks=p), "image_size",
     "without an image, give landmarks and image_size (width, height)"),
    (lambda p: ExponentialSmoother(1.5), "smooth", "smooth must be in (0, 1], got 1.5"),
])
def test_library_messages_speak_python(einstein_pts, call, param, message):
    """The library names its argument; the CLI shows the flag in its place where the message starts
    with it (a message naming it further on is shown as it is: the CLI refuses that case first)."""
    with pytest.raises(InputError) as exc:
        call(einstein_pts)
    assert exc.value.param == param and exc.value.message == message
    flag = flag_names()[param]
    shown = flag + message.removeprefix(param) if message.startswith(param) else message
    assert cli_message(exc.value) == shown


def test_every_parameter_name_has_one_flag():
    """The flag of a library argument is read from the commands' declarations (cli_message): a
    parameter name is spelt by one flag in every command that has it."""
    import typer

    from candidefit.cli.app import app

    seen: dict[str, set] = {}

    def walk(command):
        for p in command.params:
            if p.param_type_name == "option":
                seen.setdefault(p.name, set()).add(max((o for o in p.opts if o.startswith("--")), key=len))
        for sub in getattr(command, "commands", {}).values():
            walk(sub)

    walk(typer.main.get_command(app))
    assert {n: f for n, f in seen.items() if len(f) > 1} == {}
    assert flag_names()["lambda_t"] == "--lambda" and flag_names()["lambda_c"] == "--lambda-c"
    assert flag_names()["noise_px"] == "--noise" and flag_names()["path"] == "--model"


def test_settle_frames_message_and_flag(tmp_path):
    with pytest.raises(InputError) as exc:
        candidefit.photo.tracking.track_video(tmp_path / "v.avi", None, tmp_path, track=TrackOptions(settle_frames=0))
    assert exc.value.param == "settle_frames"
    assert exc.value.message == "settle_frames must be a whole number >= 1, got 0"
    assert cli_message(exc.value) == "--settle-frames must be a whole number >= 1, got 0"
    for bad in (0, -3):  # 0 and negative frames wrote an empty "complete" track
        with pytest.raises(InputError) as exc:
            candidefit.photo.tracking.track_video(tmp_path / "v.avi", None, tmp_path,
                                                  track=TrackOptions(max_frames=bad))
        assert exc.value.param == "max_frames" and not list(tmp_path.iterdir())


def test_detector_messages_speak_python():
    from candidefit.photo.detect import select_faces

    with pytest.raises(InputError) as exc:
        select_faces([], min_score=math.inf)
    assert exc.value.param == "min_score" and cli_message(exc.value) == "--min-score must be a finite number, got inf"
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    with pytest.raises(InputError) as exc:
        DlibDetector(upsample=7)
    assert exc.value.message.startswith("upsample must be an integer from 0 to 4") and exc.value.param == "upsample"
    assert cli_message(exc.value).startswith("--upsample must be an integer from 0 to 4")


def test_cli_prints_the_flags(einstein_pts, tmp_path, capsys):
    assert main(["fit", "--landmarks", str(einstein_pts), "--image-size", "0", "10"]) == 2
    assert capsys.readouterr().err == ("candidefit: error: --image-size must be two whole numbers (width, height) in "
                                       "[1, 1e+06] pixels, got 0 10\n")  # an option error: the flag, not the file
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    photo = einstein_pts.with_suffix(".jpg")
    assert main(["fit", str(photo), "--upsample", "7", "-o", str(tmp_path)]) == 2
    assert capsys.readouterr().err == ("candidefit: error: --upsample must be an integer from 0 to 4 "
                                       "(or a list of them), got 7\n")
    assert main(["fit", str(photo), "--min-score", "nan", "-o", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "candidefit: error: --min-score must be a finite number, got nan\n"


def test_track_prints_one_warning_count_summary_per_video(shared_dir, tmp_path, monkeypatch, capsys):
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from test_pipeline import make_clip

    clip = make_clip(shared_dir, tmp_path / "clip.avi", n=4, blank=1)
    codes = iter([("no_head_pose",), (), ("no_head_pose", "landmarks_outside_image")])  # faces of frames 0, 2, 3
    _warnings_of_each_fit(monkeypatch, lambda: tuple(FitWarning(c, "x") for c in next(codes, ())))
    assert main(["track", str(clip), "-o", str(tmp_path / "out"), "--no-progress", "--no-video",
                 "--method", "A6-WP", "--no-warm-start"]) == 0
    warnings = _lines(capsys.readouterr().err, "warning")
    # and the track's own warning naming the frames whose mesh folds (A6-WP has no fold prior)
    assert warnings == [f"candidefit: warning: {clip}: sanity-check warnings on 2 of 4 frames "
                        "(landmarks_outside_image 1, no_head_pose 2)",
                        f"candidefit: warning: {clip}: the shape was never fixed: 3 frames with a face, 10 needed; "
                        "each frame kept its own shape",
                        f"candidefit: warning: {clip}: the fitted mesh folds (e_flip > 0) on 3 of 4 frames (0, 2, 3)"]


def test_demo_prints_each_face_warning_and_fails_a_non_finite_face(shared_dir, tmp_path, monkeypatch, capsys):
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.imaging import read_image, write_image

    folder = tmp_path / "imgs"
    folder.mkdir()
    img = read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760]
    write_image(folder / "obama.png", cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    (folder / "obama.jpg").symlink_to(folder / "obama.png")  # OpenCV reads by content
    shown = (FitWarning("face_turned_away", "yaw 95 deg"), FitWarning("not_converged", "200 iterations"))
    _warnings_of_each_fit(monkeypatch, lambda: shown)
    args = ["demo", "-o", str(tmp_path / "demo"), "--images", str(folder), "--method", "A6-WP"]
    assert main(args) == 0
    photo = folder / "obama.jpg"
    err = capsys.readouterr().err
    assert err.splitlines() == [f"candidefit: warning: {photo}: face 0: {w}" for w in shown]
    _not_finite_on_call(monkeypatch, {1})
    assert main(args) == 2  # its only photo failed
    errors = _lines(capsys.readouterr().err, "error")
    assert errors == [f"candidefit: error: {photo}: face 0: the fit is not finite (NaN or inf); "
                      "nothing written for this input"]


def test_face_line_says_no_head_pose_instead_of_angles(shared_dir):
    """A face without head pose prints no yaw/pitch/roll (issue 8: say why, don't print nan)."""
    import dataclasses

    from candidefit.cli.photo import _face_line
    from candidefit.fit.camera_step import with_head_pose

    fit = fit_image(None, landmarks=shared_dir / "images" / "image_0010.pts", image_size=(1280, 1024))
    face = fit.faces[0]
    line = _face_line(0, face)
    assert "yaw/pitch/roll" in line and "nan" not in line
    deep = with_head_pose(dataclasses.replace(face.result, pose=None, mesh=dataclasses.replace(  # flat: no pose
        face.result.mesh, rigid_points=face.result.mesh.rigid_points * [1.0, 1.0, 0.0])))
    assert deep.pose is None
    line = _face_line(0, dataclasses.replace(face, result=deep))
    assert "no head pose" in line and "yaw/pitch/roll" not in line and "nan" not in line


def test_pose_lines_print_no_negative_zero():
    """``--source``'s per-frame line and ``fit``'s face line round a small negative angle to 0,
    not ``-0`` (defect 22)."""
    from types import SimpleNamespace

    from candidefit.cli.photo import _face_line
    from candidefit.photo.live import pose_line

    pose = SimpleNamespace(to_dict=lambda: {"yaw": -0.3, "pitch": -0.04, "roll": -1.6})
    diag = SimpleNamespace(reprojection_rmse_px=1.0, e_flip=0)
    params = SimpleNamespace(a=[0.5, -0.25], animation_ids=("AUV0", "AUV1"), undetermined=())
    result = SimpleNamespace(pose=pose, parameters=params, diagnostics=diag)
    face = SimpleNamespace(result=result, box=(0, 0, 10, 10), confidence=None, timing={"fit": 0.1})
    assert pose_line(3, face, ["AUV0", "AUV1"], strongest=1) == "frame 3: yaw/pitch/roll 0/0/-2 deg; AUV0 +0.50"
    assert "yaw/pitch/roll -0.3/0.0/-1.6 deg" in _face_line(0, face)
    result.parameters = SimpleNamespace(a=[0.5, -0.25], animation_ids=("AUV0", "AUV1"), undetermined=("AUV0",))
    assert pose_line(3, face, ["AUV0", "AUV1"], strongest=1).endswith("AUV1 -0.25")  # AUV0: not determined
