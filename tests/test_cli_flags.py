"""The command line's answers to options a new user got wrong (tests/test_user_findings.py's
sequel, the defects of 2026-12-24): errors naming the flag, options that do nothing said so, the
extras a flag needs checked before any work, ``--json``'s one object."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from candidefit.cli.app import main


def _run(capsys, args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.fixture(scope="module")
def pts(shared_dir) -> Path:
    return shared_dir / "images" / "image_0010.pts"


# --- errors name the flag (defects 4, 16) ------------------------------------------------------

def test_a_focal_length_that_admits_no_pose_names_the_flag(pts, tmp_path, capsys):
    """image_0010 seen through a 1 px pinhole: no pose has every point in front (the library's
    InputError names focal_length; the command line, --focal-length), exit 2, nothing written."""
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--camera", "pinhole",
                                   "--focal-length", 1, "-o", tmp_path / "o"])
    assert code == 2 and out == ""
    assert err.splitlines()[-1] == (f"candidefit: error: {pts}: --focal-length 1 px: no pinhole pose with all points "
                                    "in front of the camera was found (without it, the focal length is estimated)")
    assert not (tmp_path / "o").exists()


def test_the_library_names_focal_length(pts):
    from candidefit.errors import InputError
    from candidefit.fit.fitting import fit_landmarks
    from candidefit.io.landmarks import read_landmarks

    with pytest.raises(InputError) as exc:
        fit_landmarks(read_landmarks(pts), camera="pinhole", focal_length=1, image_size=(640, 480))
    assert exc.value.param == "focal_length" and str(exc.value).startswith("focal_length 1 px: no pinhole pose")


def test_subsets_names_its_own_flag_for_a_bad_scheme(capsys):
    """--scheme as elsewhere: a bad one is one error line naming it (--landmarks, its old name, is
    refused: tests/test_cli_ux.py)."""
    code, out, err = _run(capsys, ["subsets", "--scheme", "ibug70"])
    assert code == 2 and out == ""
    assert err.startswith("candidefit: error: --scheme must be one of ibug68, ") and err.endswith("got 'ibug70'\n")
    code, out, err = _run(capsys, ["subsets", "--scheme", "ibug49", "--json"])
    assert code == 0 and json.loads(out)["landmarks"] == "ibug49"


# --- options that do nothing are said so (defects 8, 9) -----------------------------------------

def _warnings(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("candidefit: warning: ") and ": face 0: " not in ln]


def test_detection_options_with_landmarks_are_one_warning(pts, capsys):
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--detector", "dlib",
                                   "--cnn", "--min-score", 0.3, "--all-faces", "--json"])
    assert code == 0, err
    assert _warnings(err) == ["candidefit: warning: --cnn, --min-score and --all-faces are ignored: --landmarks "
                              "gives the points, nothing is detected"]  # --detector dlib: the default


def test_lambda_and_prior_of_a_method_without_the_prior_are_one_warning(pts, capsys):
    for method, flags in (("DLT-S", ["--lambda", 5]), ("A6-WP", ["--lambda", 5, "--prior", "turn-hinge"])):
        code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--method", method,
                                       *flags, "--json"])
        assert code == 0, err
        named = "--lambda is" if len(flags) == 2 else "--lambda and --prior are"
        assert _warnings(err) == [f"candidefit: warning: {named} ignored: method {method} has no topology prior "
                                  "(the methods with one: DLT-lambda, DLT-S-lambda)"]
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--lambda", 5, "--json"])
    assert code == 0 and _warnings(err) == []  # DLT-S-lambda uses it


def test_lambda_c_of_a_method_without_subsets_is_one_warning(pts, capsys):
    for method in ("A", "A6", "A-WP", "A6-WP", "DLT", "DLT-lambda"):
        code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--method", method,
                                       "--lambda-c", 0.9, "--json"])
        assert code == 0, err
        assert _warnings(err) == [f"candidefit: warning: --lambda-c is ignored: method {method} has no parameter "
                                  "subsets (the methods with them: WP-S, DLT-S, DLT-S-lambda)"]
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--method", "DLT-S",
                                   "--lambda-c", 0.9, "--json"])
    assert code == 0 and _warnings(err) == []  # DLT-S uses it


def test_contour_of_a_scheme_without_contour_points_is_one_warning(pts, tmp_path, capsys):
    from candidefit.fit.schemes import IBUG49_FROM_IBUG68
    from candidefit.io.landmarks import read_landmarks

    f49 = tmp_path / "face49.csv"
    f49.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in read_landmarks(pts)[list(IBUG49_FROM_IBUG68)]))
    base = ["fit", "--landmarks", f49, "--image-size", 640, 480, "--scheme", "ibug49", "--json"]
    mse = []
    for contour in ("dynamic", "fixed", "exclude"):
        code, out, err = _run(capsys, [*base, "--contour", contour])
        assert code == 0, err
        mse.append(json.loads(out)["faces"][0]["mse_px2"])
        assert _warnings(err) == ([] if contour == "dynamic" else [  # dynamic: the default, not given
            "candidefit: warning: --contour is ignored: the scheme ibug49 has no contour (jaw-line) points"])
    assert mse[0] == mse[1] == mse[2]  # ignored indeed
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--contour", "fixed", "--json"])
    assert code == 0 and _warnings(err) == []  # ibug68 has its jaw line


def test_max_pixels_without_a_photo_is_one_warning(pts, shared_dir, capsys):
    pytest.importorskip("cv2")  # the second half reads a photo
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 640, 480, "--max-pixels", 5,
                                   "--cnn", "--json"])
    assert code == 0 and _warnings(err) == ["candidefit: warning: --cnn and --max-pixels are ignored: --landmarks "
                                            "gives the points and --image-size the size: no photo is read"]
    code, out, err = _run(capsys, ["fit", "--landmarks", pts, "--image", shared_dir / "images" / "image_0010.png",
                                   "--max-pixels", 5, "--json"])
    assert code == 2 and "--max-pixels" in err  # the photo is read: the limit holds


def test_scheme_when_detecting_is_one_warning(shared_dir, tmp_path, capsys, fast_detector):
    code, out, err = _run(capsys, ["fit", shared_dir / "images" / "image_0010.png", "--scheme", "ibug49",
                                   "-o", tmp_path])
    assert code == 0, err
    assert _warnings(err) == ["candidefit: warning: --scheme is ignored: the points of dlib are in its scheme "
                              "(ibug68); --scheme is the scheme of --landmarks files"]


def test_image_without_landmarks_is_an_error_naming_the_way(shared_dir, tmp_path, capsys):
    photo = shared_dir / "images" / "image_0010.png"
    code, out, err = _run(capsys, ["fit", "--image", photo, "-o", tmp_path / "o"])
    assert code == 2 and out == ""
    assert err == (f"candidefit: error: --image is the photo of --landmarks FILE; to detect the faces of a photo, "
                   f"give it as IMAGE: candidefit fit {photo}\n")
    assert not (tmp_path / "o").exists()


# --- the extra a flag needs, checked before any work (defect 5) ----------------------------------

@pytest.mark.parametrize("command", ["fit", "track"])
def test_gltf_without_pygltflib_is_one_line_before_any_work(shared_dir, tmp_path, capsys, monkeypatch, command):
    import sys

    monkeypatch.setitem(sys.modules, "pygltflib", None)  # import pygltflib: ImportError, as on a lean install
    inputs = ([shared_dir / "images" / "obama.jpg", shared_dir / "images" / "biden.jpg"] if command == "fit"
              else [shared_dir / "videos" / "nosuch.mp4"])
    code, out, err = _run(capsys, [command, *inputs, "--gltf", "-o", tmp_path / "o", "--json"])
    message = "--gltf needs pygltflib, which is not installed: pip install 'candidefit[gltf]'"
    assert code == 2 and json.loads(out) == {"error": message}  # nothing fitted
    assert err == f"candidefit: error: {message}\n"
    assert not (tmp_path / "o").exists()


# --- --json: one object, also for an error before any input (defect 6) --------------------------

@pytest.mark.parametrize("args, message", [
    (["fit", "a.jpg", "--method", "FOO"], "--method must be one of A, A6, A-WP, A6-WP, WP-S, DLT, DLT-S, "
                                          "DLT-lambda, DLT-S-lambda (any case), got 'FOO'"),
    (["fit", "a.jpg", "--lambda", "abc"], "--lambda must be a number, got abc (see 'candidefit fit --help')"),
    (["track", "v.mp4", "--max-frames", "0"], "--max-frames must be 1 or more, got 0 (see 'candidefit track --help')"),
    (["track", "v.mp4", "--detect-every=-1"], "--detect-every must be 1 or more, got -1 (see 'candidefit track "
                                              "--help')"),
    (["fit"], "give one or more photos, or --landmarks FILE with --image IMAGE or --image-size W H"),
    (["track", "v.mp4", "--columns", "wide"], "--columns must be long or short, got 'wide'"),
    (["info", "--model", "/nosuch/m.wfm"], "/nosuch/m.wfm: model file not found (explicit path)"),
])
def test_json_with_an_error_before_any_input_prints_one_error_object(capsys, args, message):
    code, out, err = _run(capsys, [*args, "--json"])
    assert code == 2
    assert json.loads(out) == {"error": message}
    assert err == f"candidefit: error: {message}\n"


def test_json_error_object_only_for_a_command_that_takes_json(capsys):
    code, out, err = _run(capsys, ["model", "path", "--json"])
    assert code == 2 and out == ""
    assert err == "candidefit: error: No such option: --json (see 'candidefit model path --help')\n"
    code, out, err = _run(capsys, ["fit", "a.jpg", "--method", "FOO", "--", "--json"])  # a file named --json
    assert code == 2 and out == ""
