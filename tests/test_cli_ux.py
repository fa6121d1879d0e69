"""What a new user met on a fresh clone, through the real command line (``candidefit.cli.app.main``
in-process): demo's fitting options, output names of landmark files, absolute input paths, option
errors once and naming their flag, the same keys in the written JSON and on stdout, the help texts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from candidefit.cli.app import main
from conftest import SHARED_DIR


def _errors(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("candidefit: error: ")]


def _run(capsys, args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.fixture(scope="module")
def small_photo(shared_dir, tmp_path_factory) -> Path:
    """obama.jpg cropped and halved (fast to detect)."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.imaging import read_image, write_image

    img = read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760]
    path = tmp_path_factory.mktemp("photo") / "face.png"
    return write_image(path, cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))


# --- demo -----------------------------------------------------------------------------------

def test_demo_takes_the_shared_fitting_options(small_photo, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "obama.jpg").symlink_to(small_photo)
    code, out, err = _run(capsys, ["demo", "-o", tmp_path / "dm", "--images", folder, "--json", "--lambda", 3,
                                   "--contour", "fixed", "--lambda-c", 0.5, "--min-score", 0.0, "--upsample", 1])
    assert code == 0, err
    d = json.loads(out)
    face = d["images"][0]["faces"][0]
    assert face["lambda_t"] == 3 and face["lambda_c"] == 0.5
    written = json.loads((tmp_path / "dm" / "obama.json").read_text())
    assert written["detector"] == "dlib" and written["scheme"] == "ibug68"
    assert written["image"] == str(folder / "obama.jpg")  # absolute (the folder is)


def test_demo_says_where_the_outputs_are_only_when_written(small_photo, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "obama.jpg").symlink_to(small_photo)
    code, out, err = _run(capsys, ["demo", "-o", tmp_path / "dm", "--images", folder, "--max-pixels", 1000])
    assert code == 2 and len(_errors(err)) == 1 and "--max-pixels" in err
    assert "overlays and JSON in" not in out
    code, out, err = _run(capsys, ["demo", "-o", tmp_path / "dm", "--images", folder, "--method", "A6-WP"])
    assert code == 0 and f"overlays and JSON in {tmp_path / 'dm'}/" in out


# --- fit ------------------------------------------------------------------------------------

def test_landmark_outputs_are_named_after_the_landmarks_file(shared_dir, tmp_path, capsys):
    src = shared_dir / "images" / "einstein.pts"
    other = tmp_path / "second.pts"
    other.write_bytes(src.read_bytes())
    out = tmp_path / "out"
    for pts in (src, other):
        code, _, err = _run(capsys, ["fit", "--landmarks", pts, "--image-size", 817, 1024, "-o", out,
                                     "--method", "A6-WP"])
        assert code == 0, err
    assert (out / "einstein.json").is_file() and (out / "second.json").is_file()
    assert not (out / "landmarks.json").exists()
    assert json.loads((out / "second.json").read_text())["outputs"]["name"] == "second"


def test_photo_path_is_stored_absolute_and_view_finds_it_from_elsewhere(small_photo, tmp_path, capsys,
                                                                        monkeypatch):
    work = tmp_path / "work"
    (work / "imgs").mkdir(parents=True)
    (work / "imgs" / "face.png").symlink_to(small_photo)
    monkeypatch.chdir(work)
    code, out, err = _run(capsys, ["fit", Path("imgs") / "face.png", "-o", "out", "--json", "--method", "A6-WP"])
    assert code == 0, err
    written = json.loads((work / "out" / "face.json").read_text())
    assert written["image"] == str(work / "imgs" / "face.png") == json.loads(out)["image"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    pytest.importorskip("cv2")
    code, out, err = _run(capsys, ["view", work / "out" / "face.json", "-o", "page.html"])
    assert code == 0 and "was not found" not in err and out == "wrote page.html (1 frame, photo)\n", err


def test_fit_json_on_stdout_has_the_keys_of_the_written_file(small_photo, tmp_path, capsys):
    code, out, err = _run(capsys, ["fit", small_photo, "-o", tmp_path, "--json", "--method", "A6-WP"])
    assert code == 0, err
    printed, written = json.loads(out), json.loads((tmp_path / "face.json").read_text())
    assert printed == written and written["detector"] == "dlib" and written["scheme"] == "ibug68"


def test_track_json_on_stdout_has_the_keys_of_the_manifest(small_photo, tmp_path, capsys):
    import numpy as np

    from candidefit.photo.imaging import VideoOverlayWriter, read_image

    img = read_image(small_photo)
    clip = tmp_path / "clip.avi"
    with VideoOverlayWriter(clip, fps=10) as w:
        for k in range(2):
            w.write(np.roll(img, 2 * k, axis=1))
    code, out, err = _run(capsys, ["track", clip, "-o", tmp_path / "t", "--json", "--method", "A6-WP",
                                   "--no-video", "--no-progress"])
    assert code == 0, err
    printed, written = json.loads(out), json.loads((tmp_path / "t" / "clip_track.json").read_text())
    assert set(printed) == set(written) and "files" not in printed
    assert printed["outputs"] == written["outputs"] and written["outputs"]["files"]
    assert written["detector"] == "dlib" and written["scheme"] == "ibug68" and written["video"] == str(clip)


@pytest.mark.parametrize("args, flag", [
    (["--upsample", 9], "--upsample must be an integer from 0 to 4"),
    (["--min-score", "nan"], "--min-score must be a finite number"),
    (["--detector", "bogus"], "--detector must be one of dlib, mediapipe"),
    (["--scheme", "bogus"], "--scheme must be one of ibug68, ibug49, muct68, mediapipe468, mediapipe478, all or a "
                            "CSV file with header 'point,vertex[,contour]', got 'bogus'"),
    (["--method", "FOO"], "--method must be one of A, A6, A-WP, A6-WP, WP-S, DLT, DLT-S, DLT-lambda, DLT-S-lambda "
                          "(any case), got 'FOO'"),
])
def test_an_option_error_is_one_line_before_any_input(small_photo, tmp_path, capsys, args, flag):
    code, out, err = _run(capsys, ["fit", small_photo, tmp_path / "nosuch.jpg", "-o", tmp_path, *args])
    assert code == 2 and out == ""
    assert err.splitlines() == [f"candidefit: error: {err.splitlines()[0].split(': ', 2)[2]}"]
    assert flag in err and "nosuch" not in err and str(small_photo) not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, message", [
    (["--upsample", 100], "--upsample must be an integer from 0 to 4 (or a list of them), got 100"),
    (["--min-score", "nan"], "--min-score must be a finite number, got nan"),
    (["--detect-scale", 7], "--detect-scale must be 'auto' or a number in (0, 1], got '7'"),
    (["--detector", "bogus"], "--detector must be one of dlib, mediapipe, got 'bogus'"),
    (["--detector", "mediapipe", "--cnn"], "--cnn is a setting of the dlib detector, not of mediapipe"),
    (["--upsample", 2, "--cnn", "--detector", "mediapipe"],
     "--upsample and --cnn are settings of the dlib detector, not of mediapipe"),
    (["--detector", "MediaPipe", "--cnn", "--detect-scale", 0.5],
     "--cnn and --detect-scale are settings of the dlib detector, not of mediapipe"),
])
def test_detection_options_are_checked_also_with_landmarks(shared_dir, tmp_path, capsys, args, message):
    """``fit --landmarks`` detects nothing, but its detection options are checked as with a photo
    (one check): one line, exit 2, nothing written."""
    code, out, err = _run(capsys, ["fit", "--landmarks", shared_dir / "images" / "einstein.pts", "--image-size",
                                   600, 800, "-o", tmp_path / "out", *args])
    assert (code, out, err) == (2, "", f"candidefit: error: {message}\n")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, message", [
    (["evaluate", "prior", "--lambda", "nan"], "No such option: --lambda (see 'candidefit evaluate prior --help')"),
    (["evaluate", "muct", "--muct", SHARED_DIR / "muct" / "muct68.csv", "--variants", "bogus"],
     "--variants: unknown variant 'bogus'; choose from"),
    (["evaluate", "aflw2000", "--trials", 3], "No such option: --trials"),
    (["bench", "--detector", "dlib"], "No such option: --detector (see 'candidefit bench --help')"),
    (["bench", "--faces", 3, "video", "clip.mp4"], "--faces: an option of 'bench' itself, not of 'bench video'"),
])
def test_each_subcommand_takes_its_own_options(tmp_path, capsys, args, message):
    """evaluate's data sets and bench's modes are subcommands, each with only its own options: another's
    option is one usage line naming the subcommand's help, exit 2, nothing run."""
    code, out, err = _run(capsys, [*args, "-o", tmp_path / "out"] if args[0] == "evaluate" else args)
    assert (code, out) == (2, "") and err.startswith(f"candidefit: error: {message}") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args,old,new", [
    (["evaluate", "--data", "synthetic", "--trials", 2], "evaluate --data synthetic", "evaluate synthetic"),
    (["evaluate", "--data=muct", "--json"], "evaluate --data muct", "evaluate muct"),
    (["evaluate", "--json", "--data", "aflw"], "evaluate --data aflw",
     "evaluate aflw2000|muct|real|semantics|synthetic"),
    (["evaluate", "--trials", 2, "--json"], "evaluate OPTIONS", "evaluate synthetic OPTIONS"),
    (["evaluate", "--prior-study", "--jobs", 0], "evaluate --prior-study", "evaluate prior"),
    (["evaluate", "aflw2000", "--landmarks", "ibug68"], "evaluate aflw2000 --landmarks ibug68",
     "evaluate aflw2000 --landmarks both"),
    (["bench", "--video", "clip.mp4", "--json"], "bench --video FILE", "bench video FILE"),
    (["subsets", "--landmarks", "ibug49", "--json"], "subsets --landmarks SCHEME", "subsets --scheme SCHEME"),
])
def test_the_old_spellings_are_refused_naming_the_new_one(tmp_path, capsys, args, old, new):
    """``evaluate --data DATA``, ``evaluate OPTIONS`` (synthetic), ``evaluate --prior-study``,
    ``evaluate aflw2000 --landmarks ibug68``, ``bench --video FILE`` and ``subsets --landmarks``: one
    error line naming the new spelling, exit 2, nothing run (no -o folder); with ``--json`` on a
    command that takes it, the line is the one JSON object."""
    code, out, err = _run(capsys, [*args, "-o", tmp_path / "out"] if args[0] == "evaluate" else args)
    line = f"'candidefit {old}' is now 'candidefit {new}'"
    assert code == 2 and err.splitlines() == [f"candidefit: error: {line}"], err
    json_taken = "--json" in args and args[0] != "evaluate"  # the evaluate group itself takes no --json
    assert out == (json.dumps({"error": line}, indent=2) + "\n" if json_taken else "")
    assert not (tmp_path / "out").exists()


def test_a_mistyped_subcommand_is_not_an_old_spelling(capsys):
    """``evaluate muc``: Click's one usage line with its suggestion, not an old spelling's refusal."""
    code, out, err = _run(capsys, ["evaluate", "muc"])
    assert (code, out) == (2, "") and err.splitlines() == [
        "candidefit: error: No such command 'muc'. Did you mean 'muct'? (see 'candidefit evaluate --help')"]


def test_stdout_lines_escape_odd_file_names(shared_dir, tmp_path, capsys):
    """A file name with a line break and an escape sequence: every stdout line of ``fit`` names
    it escaped as stderr does (``\\n``, ``\\x1b``), never a raw line break or a dropped escape."""
    odd = tmp_path / "a\nb\x1b[31mc.pts"
    odd.write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    code, out, err = _run(capsys, ["fit", "--landmarks", odd, "--image-size", 600, 800, "-o", tmp_path / "out"])
    assert code == 0, err
    lines = out.splitlines()
    assert len(lines) == 3
    assert lines[0].startswith(f"{tmp_path}/a\\nb\\x1b[31mc.pts: 1 face fitted to the given landmarks")
    assert lines[2].startswith("  wrote ") and lines[2].count("a\\nb\\x1b[31mc") == 3, lines[2]
    assert "\x1b" not in out


def test_landmarks_with_both_image_and_image_size_is_refused(shared_dir, tmp_path, capsys):
    images = shared_dir / "images"
    code, _, err = _run(capsys, ["fit", "--landmarks", images / "einstein.pts", "--image", images / "einstein.jpg",
                                 "--image-size", 3, 4, "-o", tmp_path])
    assert code == 2 and len(err.splitlines()) == 1 and "--image IMAGE or --image-size W H, not both" in err


def test_a_folder_is_not_an_image_file(tmp_path, capsys):
    pytest.importorskip("dlib")
    code, _, err = _run(capsys, ["fit", tmp_path, "-o", tmp_path / "out"])
    assert code == 2 and err == (f"candidefit: error: {tmp_path}: is a directory, not an image file (a folder of "
                                 f"photos: candidefit batch {tmp_path} fits every photo in it)\n")


# --- view, evaluate, subsets, info --------------------------------------------------------------

def test_view_refuses_a_negative_face_and_names_a_missing_file(tmp_path, capsys):
    code, _, err = _run(capsys, ["view", tmp_path / "nosuch.json"])
    assert code == 2 and err == f"candidefit: error: {tmp_path / 'nosuch.json'}: result file not found\n"
    (tmp_path / "r.json").write_text("{}")
    code, _, err = _run(capsys, ["view", tmp_path / "r.json", "--face", -1])
    assert code == 2 and len(_errors(err)) == 1 and "--face" in err and not (tmp_path / "r.html").exists()


def test_lambda_c_one_is_accepted_everywhere_and_jaw_errors_name_the_flag(capsys):
    from candidefit.errors import InputError
    from candidefit.evaluation.protocol import EvaluationConfig

    EvaluationConfig(lambda_c=1.0).validated()  # as fit and subsets: (0, 1]
    with pytest.raises(InputError, match=r"lambda_c_sweep must be in \(0, 1\], got 1.5"):
        EvaluationConfig(lambda_c_sweep=(0.3, 1.5)).validated()
    code, out, err = _run(capsys, ["subsets", "--lambda-c", 1, "--json"])
    assert code == 0 and json.loads(out)["lambda_c"] == 1.0
    code, _, err = _run(capsys, ["evaluate", "synthetic", "--jaw", "bogus", "--trials", 1])
    assert code == 2 and err == "candidefit: error: --jaw must be one of silhouette, vertices, got 'bogus'\n"


def test_evaluate_real_skips_its_own_outputs_and_needs_an_annotated_photo(shared_dir, tmp_path, capsys):
    pytest.importorskip("cv2")
    from candidefit.evaluation.protocol import real_faces
    from candidefit.fit.schemes import get_scheme

    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("einstein.jpg", "einstein.pts"):
        (folder / name).symlink_to(shared_dir / "images" / name)
    (folder / "einstein_overlay.png").write_bytes(b"not read: candidefit's own output")
    warned: list[str] = []
    faces = real_faces(folder, get_scheme("ibug68"), None, warn=warned.append)
    assert [f.name for f in faces] == ["einstein.jpg"] and warned == []
    only_photo = tmp_path / "only"
    only_photo.mkdir()
    (only_photo / "einstein.jpg").symlink_to(shared_dir / "images" / "einstein.jpg")
    (only_photo / "einstein_overlay.png").symlink_to(shared_dir / "images" / "einstein.jpg")
    code, out, err = _run(capsys, ["evaluate", "real", "--images", only_photo, "--no-detect", "--json"])
    message = (f"{only_photo}: --images: no annotated photo in the folder (an image with its .pts annotation "
               "beside it)")
    assert code == 2 and json.loads(out) == {"error": message} and err.splitlines() == [
        f"candidefit: error: {message}"]


def test_subsets_json_lists_the_estimable_units_beside_their_counts(model, capsys):
    code, out, _ = _run(capsys, ["subsets", "--scheme", "ibug68", "--json"])
    d = json.loads(out)
    assert code == 0 and d["estimable_animation_units"] == len(d["estimable_animation_unit_names"]) == 52
    assert d["estimable_shape_units"] == len(d["estimable_shape_unit_names"]) == 13
    names = set(d["estimable_animation_unit_names"]) | set(d["non_estimable_animation_units"])
    assert names == set(model.animation_unit_names)
    brows = d["confounded_shape_units"]["Eyebrows vertical position"]
    assert brows["everywhere"] and [u[:5] for u in brows["animation_units"]] == [f"FAP{k}" for k in range(31, 37)]


def test_info_lists_the_animation_units_by_name(model, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "5000")
    code, out, _ = _run(capsys, ["info"])
    assert code == 0 and all(name in out for name in model.animation_unit_names)


# --- batch ------------------------------------------------------------------------------------

@pytest.mark.parametrize("content", [None, "", "a,b\n1,2\n"], ids=["missing", "empty-csv", "wrong-header"])
def test_batch_refuses_inputs_with_nothing_to_fit_before_the_cluster(tmp_path, capsys, content):
    pytest.importorskip("distributed")
    src = tmp_path / ("nosuch.jpg" if content is None else "table.csv")
    if content is not None:
        src.write_text(content)
    code, out, err = _run(capsys, ["batch", src, "-o", tmp_path / "B", "--workers", 1, "--no-progress"])
    assert code == 2 and out == "" and len(err.splitlines()) == 1 and err.startswith(f"candidefit: error: {src}")
    assert "cluster" not in err and not (tmp_path / "B").exists()


# --- help -----------------------------------------------------------------------------------

def test_help_texts(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")
    monkeypatch.setenv("TERM", "dumb")
    _, top, _ = _run(capsys, ["--help"])
    assert "issue #4" not in top and "<bool>" not in top
    for line in ("bench     Time every fitting method: CPU and wall time per fit on seeded synthetic faces.",
                 "view      Write one self-contained HTML viewer of a fit or a track."):
        assert line in top
    _, fit, _ = _run(capsys, ["fit", "--help"])
    assert "pip install 'candidefit[mediapipe]'" in fit and "'candidefit model path'" in fit
    assert "ibug68, ibug49, muct68, mediapipe468, mediapipe478, all or a CSV file" in fit
    assert not any(p in fit for p in ("<bool>", "<list[Path]>", "<float>", "<path>", "<int,int>"))
    assert "INT INT" in fit and "FLOAT" in fit
    _, track, _ = _run(capsys, ["track", "--help"])
    assert "--all-faces" not in track and "(default 1 = none)" in track
    _, demo, _ = _run(capsys, ["demo", "--help"])
    assert all(flag in demo for flag in ("--lambda ", "--contour", "--focal-length", "--upsample", "--cnn",
                                         "--min-score", "--prior", "--lambda-c", "--detect-scale"))
    for cmd in (["batch", "--help"], ["subsets", "--help"]):
        _, text, _ = _run(capsys, cmd)
        assert "ibug68, ibug49, muct68, mediapipe468, mediapipe478, all" in text
    _, path, _ = _run(capsys, ["model", "path", "--help"])  # it does not send you to itself
    assert "model path'" not in path and ("then $CANDIDEFIT_MODEL, the per-user data folder, candide3/ in "
                                          "$CANDIDEFIT_SHARED and in a checkout's ../shared" in path)
    _, real, _ = _run(capsys, ["evaluate", "real", "--help"])
    assert "mediapipe: instead of the evaluation, compare dlib's and MediaPipe's faces on the photos" in real


# --- the prior on the command line; the research settings are not flags ---------------------

def test_fit_takes_the_prior_and_refuses_the_research_settings(shared_dir, capsys):
    """``--prior normals-hinge --lambda 4.5`` is the library's fit with those options; the
    evaluation's research settings (shape ridge, hinge weight) are no flags (exit 2)."""
    import numpy as np

    from candidefit import fit_landmarks, load_model, read_landmarks

    pts = shared_dir / "images" / "einstein.pts"
    base = ["fit", "--landmarks", pts, "--image-size", 817, 1024, "--json"]
    code, out, _ = _run(capsys, [*base, "--prior", "normals-hinge", "--lambda", 4.5])
    assert code == 0
    shape = np.asarray(list(json.loads(out)["faces"][0]["shape"].values()), float)
    lib = fit_landmarks(read_landmarks(pts), "ibug68", load_model(), image_size=(817, 1024), prior="normals-hinge",
                        lambda_t=4.5)
    np.testing.assert_allclose(shape, lib.parameters.s, rtol=1e-9, atol=1e-12)
    for flag, value in (("--lambda-s", "1500"), ("--hinge-weight", "10"), ("--shape-ridge", "uniform")):
        code, _, err = _run(capsys, [*base, flag, value])
        assert code == 2 and flag in err


# --- a fresh clone, second round: demo's table and errors, output folders ---------------------

def test_demo_table_shows_the_faces_fitted_of_those_found(small_photo, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "obama.jpg").symlink_to(small_photo)
    code, out, err = _run(capsys, ["demo", "-o", tmp_path / "dm", "--images", folder, "--method", "A6-WP"])
    assert code == 0, err
    n = json.loads((tmp_path / "dm" / "obama.json").read_text())["n_detected"]
    row = next(ln for ln in out.splitlines() if "obama.jpg" in ln)
    assert f" 1 of {n} " in row


def test_no_face_hints_name_only_the_settings_not_tried(tmp_path, capsys):
    """A photo smaller than dlib's CNN filters is "no face found", not dlib's internal error; the
    hint suggests only what was not given."""
    pytest.importorskip("dlib")
    import numpy as np

    from candidefit.photo.imaging import encode_image

    tiny = tmp_path / "tiny.png"
    tiny.write_bytes(encode_image(np.zeros((5, 5, 3), np.uint8), ".png"))
    blank = tmp_path / "blank.png"
    blank.write_bytes(encode_image(np.zeros((40, 40, 3), np.uint8), ".png"))
    for flags, hint in (([], " (try --upsample 2 or --cnn)"), (["--cnn"], " (try --upsample 2)"),
                        (["--upsample", 1, "--cnn"], "")):
        code, out, err = _run(capsys, ["fit", blank, *flags])
        assert code == 2 and err == f"candidefit: error: {blank}: no face found{hint}\n"
        code, out, err = _run(capsys, ["fit", tiny, *flags])  # no setting would find a face there
        assert code == 2 and err == (f"candidefit: error: {tiny}: no face found (the photo is 5x5 px: too small for "
                                     "the smallest face a detector finds, 20 px)\n")


def test_demo_errors_say_what_is_wrong(small_photo, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "obama.jpg").symlink_to(small_photo)
    code, out, err = _run(capsys, ["demo", "-o", tmp_path / "d9", "--images", folder, "--min-score", 5])
    assert code == 2 and out == "" and not (tmp_path / "d9").exists()
    assert _errors(err) == [f"candidefit: error: {folder / 'obama.jpg'}: no face found scoring at least "
                            "--min-score (1 below it: try a lower --min-score)"]
    for images, what in ((tmp_path / "nosuch", "no such folder"), (small_photo, "not a folder"),
                         (tmp_path, "none of the demo photos einstein.jpg, image_0010.png, obama.jpg, biden.jpg "
                                    "is in the folder")):
        code, out, err = _run(capsys, ["demo", "-o", tmp_path / "d9", "--images", images])
        assert code == 2 and err == f"candidefit: error: {images}: --images: {what}\n"
        assert not (tmp_path / "d9").exists()


def test_a_failed_command_leaves_no_output_folder(small_photo, tmp_path, capsys):
    pytest.importorskip("cv2")
    (tmp_path / "notvideo.mp4").write_text("not a video")
    out = tmp_path / "new" / "out"
    for args in (["fit", tmp_path / "missing.jpg"], ["fit", small_photo, "--max-pixels", 1000],
                 ["track", tmp_path / "missing.mp4", "--no-progress"],
                 ["track", tmp_path / "notvideo.mp4", "--no-progress"],
                 ["evaluate", "real", "--images", tmp_path]):  # no annotated photo there
        code, _, err = _run(capsys, [*args, "-o", out])
        assert code == 2 and len(_errors(err)) == 1, err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["notvideo.mp4"], args
    code, _, err = _run(capsys, ["view", tmp_path / "notvideo.mp4", "-o", out / "page.html"])
    assert code == 2 and not (tmp_path / "new").exists()
    code, _, err = _run(capsys, ["fit", small_photo, "-o", out, "--method", "A6-WP"])
    assert code == 0 and (out / "face.json").is_file()  # created (parents too) once something is written
    page = tmp_path / "new2" / "sub" / "page.html"  # view -o: the same rule for the page's folder
    code, _, err = _run(capsys, ["view", out / "face.json", "-o", page])
    assert code == 0 and page.is_file(), err


def test_progress_to_a_log_file_is_a_plain_line_each_tenth(capsys, monkeypatch):
    from candidefit.cli.common import ProgressBar

    with ProgressBar("evaluate real", eta=True) as bar:  # a quick run: no line at all
        for k in range(21):
            bar(k, 20)
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(ProgressBar, "PLAIN_MIN_S", 0.0)
    with ProgressBar("tracking", "frames", decimals=2) as bar:
        bar(0, None)
        for k in range(41):
            bar(k, 40)
    lines = capsys.readouterr().err.splitlines()
    assert [ln.split(",")[0] for ln in lines] == [f"tracking: {4 * k}/40 ({10 * k}%)" for k in range(1, 11)] \
        + ["tracking: 40/40 (100%)"]
    assert lines[-1].endswith(" elapsed (done)") and " frames/s" in lines[0]
    with ProgressBar("evaluate muct") as bar:  # a new phase: the last one's line, then the phase's own
        bar(0, None)
        for k in range(3):
            bar(k, 2)
        for k in range(3):
            bar(k, 2, "identity transfer")
    lines = [ln.split(",")[0] for ln in capsys.readouterr().err.splitlines()]
    assert lines == [f"evaluate muct{phase}: {k}/2 ({50 * k}%)" for phase in ("", ": identity transfer")
                     for k in (1, 2, 2)]


def test_a_cold_kernel_cache_is_announced_once_before_the_first_fit(shared_dir, tmp_path, capsys):
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),  # the model: found whatever the install
           "CANDIDEFIT_MODEL": str(shared_dir / "candide3" / "candide3.wfm")}
    (tmp_path / "numba").mkdir()
    # a missing landmark file: no detector needed (the core install has no dlib), no fit run
    cold = subprocess.run([sys.executable, "-m", "candidefit", "fit", "--landmarks", tmp_path / "missing.pts",
                           "--image-size", "817", "1024", "-o", tmp_path],
                          env=env, capture_output=True, text=True, timeout=120)
    assert cold.returncode == 2 and cold.stderr.splitlines()[0] == (
        "candidefit: compiling the fitting kernels into numba's cache (once; about 30 s, longer on a busy "
        "machine)...")
    base = ["fit", "--landmarks", shared_dir / "images" / "einstein.pts", "--image-size", 817, 1024, "--json",
            "--model", shared_dir / "candide3" / "candide3.wfm"]
    _run(capsys, base)  # compiled (and cached) by now in this process's cache
    code, _, err = _run(capsys, base)
    assert code == 0 and "compiling" not in err


def test_help_is_readable_at_80_columns(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    monkeypatch.setenv("TERM", "dumb")
    for cmd in ("fit", "track", "batch", "demo", "bench", "evaluate", "view"):
        _, text, _ = _run(capsys, [cmd, "--help"])
        assert "…" not in text and max(map(len, text.splitlines())) <= 80, cmd
        if cmd not in ("bench", "evaluate", "view"):
            lines = [ln.strip("│ ") for ln in text.splitlines()]
            k = next(i for i, ln in enumerate(lines) if ln.endswith("'candidefit[mediapipe]'"))
            assert "pip install 'candidefit[mediapipe]'" in " ".join(lines[k - 2:k + 1]), cmd
    _, text, _ = _run(capsys, ["bench", "--help"])
    about = text.split("╭")[0].splitlines()[4:]  # the description below the usage line and the summary
    for line, after in zip(about[:-1], about[1:], strict=True):  # a line followed by more of its paragraph is filled
        assert not (line.strip() and after.strip()) or len(line.rstrip()) > 60, line


@pytest.mark.parametrize("n, sizes", [(4, [1, 1, 1, 1]), (40, [2] * 20), (130, [8] * 16 + [2])])
def test_batch_spreads_a_small_folder_over_the_workers(tmp_path, n, sizes):
    pytest.importorskip("pyarrow")
    from candidefit.batch.plan import plan_units
    from candidefit.batch.work import BatchConfig

    for k in range(n):
        (tmp_path / f"p{k:03d}.jpg").write_bytes(b"")  # planned by extension, not read
    units = plan_units([tmp_path], BatchConfig(), lambda line: None)
    assert [len(u.files) for u in units] == sizes
    assert [f for u in units for f in u.files] == sorted(str(p) for p in tmp_path.iterdir())


def test_batch_rate_is_never_rounded_to_zero():
    from candidefit.cli.batch import _rate

    assert _rate(4 / 87.6) == "21.9 s/face" and _rate(1303.4) == "1303.4 faces/s" and _rate(0.0) == "0.0 faces/s"


def test_evaluation_times_exclude_a_workers_first_fits(shared_dir, model):
    """The first fit of a worker (loading or compiling the kernels) is not averaged into ms/fit."""
    import time

    from candidefit.evaluation.protocol import EvaluationConfig, RealFace, _EvaluationWorker, _run_task, fit_configs
    from candidefit.fit.schemes import get_scheme
    from candidefit.io.landmarks import read_landmarks
    from candidefit.util.workers import map_in_workers

    scheme = get_scheme("ibug68", model)
    worker = _EvaluationWorker(model, scheme)
    real_fit, calls = worker.fitters.fit_landmarks, []

    def slow_first(*args, **kw):
        if not calls:
            time.sleep(0.5)  # as a cold kernel cache would
        calls.append(1)
        return real_fit(*args, **kw)

    worker.fitters.fit_landmarks = slow_first
    face = RealFace("einstein.jpg", read_landmarks(shared_dir / "images" / "einstein.pts"), (817, 1024), "annotated")
    configs = fit_configs(EvaluationConfig(data="real", sweeps=False, variants=("A6", "DLT-S-lambda")))
    # as run_evaluation runs its tasks: the worker's first task once, untimed, before the timed ones
    [(_, records)] = map_in_workers(_run_task, [("real", 0, face, scheme, configs)], 1, worker, warm_up=True)
    assert [r.variant for r in records] == ["A6", "DLT-S-lambda"] and all(r.ok for r in records)
    assert max(r.time_ms for r in records) < 400 and len(calls) == 4


@pytest.mark.parametrize("args, message", [
    (["fit", "--landmarks", "{pts}", "--image-size", 0, 10],
     "--image-size must be two whole numbers (width, height) in [1, 1e+06] pixels, got 0 10"),
    (["fit", "--landmarks", "{pts}", "--image-size", 800, -1],
     "--image-size must be two whole numbers (width, height) in [1, 1e+06] pixels, got 800 -1"),
    (["batch", "{pts}", "-o", "{tmp}/B", "--image-size", 0, 10],
     "--image-size must be two whole numbers (width, height) in [1, 1e+06] pixels, got 0 10"),
    (["fit", "--landmarks", "{pts}", "--image-size", "640x480"],  # then -o: not Typer's words, the value named
     "--image-size takes two whole numbers: --image-size W H (width, height in pixels), got 640x480"),
    (["fit", "--landmarks", "{pts}", "-o", "{tmp}/o", "--image-size", "640x480"],
     "--image-size takes two whole numbers: --image-size W H (width, height in pixels), got 640x480"),
    (["batch", "{pts}", "-o", "{tmp}/B", "--image-size", 640, "abc"],
     "--image-size takes two whole numbers: --image-size W H (width, height in pixels), got 640 abc"),
    (["fit", "--landmarks", "{pts}", "--image-size", "1e7", 5],  # a float where Typer wants an int
     "--image-size takes two whole numbers: --image-size W H (width, height in pixels), got 1e7 5"),
    (["track", "{tmp}/clip.mp4", "--smooth", 2], "--smooth must be in (0, 1], got 2.0"),
    (["track", "{tmp}/clip.mp4", "--settle-frames", -3], "--settle-frames must be a whole number >= 1, got -3"),
])
def test_option_errors_name_the_flag_not_a_file(shared_dir, tmp_path, capsys, args, message):
    (tmp_path / "clip.mp4").write_text("not read: the options are checked first")
    pts = shared_dir / "images" / "einstein.pts"
    args = [str(a).format(pts=pts, tmp=tmp_path) for a in args]
    code, out, err = _run(capsys, [*args, "-o", tmp_path / "out"] if "-o" not in args else args)
    assert code == 2 and out == "" and err == f"candidefit: error: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_a_live_source_that_cannot_be_opened_names_the_flag(tmp_path, capsys, monkeypatch):
    pytest.importorskip("cv2")
    from candidefit.errors import InputError

    def refuse(source):
        raise InputError(f"source {source!r}: OpenCV cannot open it (no such camera, stream or video)",
                         param="source")

    monkeypatch.setattr("candidefit.photo.live.open_source", refuse)
    code, out, err = _run(capsys, ["track", "--source", 7, "-o", tmp_path / "b8"])
    assert code == 2 and not (tmp_path / "b8").exists()
    assert err == "candidefit: error: --source '7': OpenCV cannot open it (no such camera, stream or video)\n"


def test_view_of_a_track_says_video_frame_on_stdout(small_photo, tmp_path, capsys):
    import numpy as np

    from candidefit.photo.imaging import VideoOverlayWriter, read_image

    img = read_image(small_photo)
    clip = tmp_path / "clip.avi"
    with VideoOverlayWriter(clip, fps=10) as w:
        for k in range(2):
            w.write(np.roll(img, 2 * k, axis=1))
    code, _, err = _run(capsys, ["track", clip, "-o", tmp_path, "--method", "A6-WP", "--no-video", "--no-progress"])
    assert code == 0, err
    code, out, err = _run(capsys, ["view", tmp_path / "clip_track.csv", "-o", tmp_path / "t.html"])
    assert code == 0 and err == "" and out == f"wrote {tmp_path / 't.html'} (2 frames, video frame)\n"


def test_info_and_model_path_show_the_same_model_file(model_path, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "5000")
    link = tmp_path / "link.wfm"
    link.symlink_to(model_path)
    monkeypatch.chdir(tmp_path)
    _, info, _ = _run(capsys, ["info", "--model", "link.wfm"])
    _, where, _ = _run(capsys, ["model", "path", "--model", "link.wfm"])
    expected = str(Path(model_path).resolve())
    assert info.splitlines()[0] == f"CANDIDE-3 model {expected}" and where.splitlines()[-1] == f"using: {expected}"
    assert where.splitlines()[0] == f"explicit path: link.wfm  (exists: {expected})"  # the link and where it leads


def test_evaluate_semantics_prints_and_writes_through_the_shared_run(monkeypatch, tmp_path, capsys):
    """``evaluate semantics`` goes through evaluate's shared _prepare/_run: the table on stdout, with
    ``-o`` report.md and results.json and one ``wrote 2 files`` line, ``--json`` one object, a progress bar."""
    import hashlib
    import json

    from candidefit.evaluation import semantics

    seen = {}

    def fake_run(model, faces, warn=None, progress=None):
        seen["faces"], seen["bar"] = faces, type(progress).__name__
        return {"faces": faces}

    monkeypatch.setattr(semantics, "run_semantics", fake_run)
    monkeypatch.setattr(semantics, "semantics_table", lambda s: f"| table of {s['faces']} |\n")
    out = tmp_path / "out"
    assert main(["evaluate", "semantics", "--faces", "3", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert seen == {"faces": 3, "bar": "ProgressBar"} and captured.out == "| table of 3 |\n"
    assert captured.err.strip() == f"wrote 2 files to {out}"
    assert (out / "report.md").read_text().endswith("| table of 3 |\n")
    md = (out / "report.md").read_bytes()
    written = json.loads((out / "results.json").read_text())
    assert written == {"faces": 3, "outputs": {"files": [
        {"name": "report.md", "bytes": len(md), "sha256": hashlib.sha256(md).hexdigest()}],
        "manifest": "results.json", "manifest_sha256": written["outputs"]["manifest_sha256"]}}
    assert main(["evaluate", "semantics", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"faces": None}


def test_subsets_names_the_units_the_fit_ties_and_the_unit_reporting_each(model, shared_dir, capsys):
    from candidefit import fit_landmarks, read_landmarks

    code, out, _ = _run(capsys, ["subsets", "--json"])
    d = json.loads(out)
    assert code == 0 and d["tied_animation_units"] == {"AUV6": ["AUV7", "AUV10", "FAP19", "FAP20"], "AUV8": ["FAP63"]}
    assert d["estimable_animation_units"] == 52  # the paper's analysis is kept
    code, out, _ = _run(capsys, ["subsets"])
    assert code == 0 and ("tied by the fit (held at 0, reported by the named unit): "
                          "AUV6 <- AUV7, AUV10, FAP19, FAP20; AUV8 <- FAP63") in out.splitlines()
    # exactly the estimable units a default fit does not estimate
    r = fit_landmarks(read_landmarks(shared_dir / "images" / "image_0010.pts"), "ibug68", model)
    ids = model.animation_unit_ids
    estimable = {ids[model.animation_unit_index(n)] for n in d["estimable_animation_unit_names"]}
    fitted = {ids[j] for j in r.parameters.estimated_animation}
    assert estimable - fitted == {j for js in d["tied_animation_units"].values() for j in js}
    assert estimable - fitted <= {ids[j] for j in r.parameters.non_estimable_animation}


def test_fit_image_without_a_detector_names_the_detector_parameter(shared_dir):
    pytest.importorskip("cv2")  # reads a photo
    from candidefit.errors import InputError
    from candidefit.photo.pipeline import fit_image

    with pytest.raises(InputError) as info:
        fit_image(shared_dir / "images" / "einstein.jpg")
    assert info.value.param == "detector" and str(info.value) == (
        "no detector and no landmarks: pass detector= (candidefit.photo.detectors.make_detector()) or landmarks=")


def test_view_of_a_folder_says_it_is_a_folder(tmp_path, capsys):
    for folder in (tmp_path / "bout", tmp_path / "out.json"):
        folder.mkdir()
        code, out, err = _run(capsys, ["view", folder])
        assert code == 2 and err == (f"candidefit: error: {folder}: cannot view a folder: give a result .json "
                                     "(candidefit fit -o) or a track .csv or .parquet (candidefit track)\n")


def test_landmarks_of_another_scheme_are_one_prefix_and_name_the_scheme(model, shared_dir, tmp_path, capsys):
    pytest.importorskip("cv2")  # reads a photo
    import numpy as np

    from candidefit import fit_landmarks
    from candidefit.errors import InputError
    from candidefit.photo.pipeline import fit_image

    f478 = np.column_stack([np.arange(478) % 30 * 3.0 + 100, np.arange(478) // 30 * 3.0 + 100])
    path = tmp_path / "mp478.json"
    path.write_text(json.dumps(f478.tolist()))
    code, out, err = _run(capsys, ["fit", "--landmarks", path, "--image", shared_dir / "images" / "einstein.jpg"])
    assert code == 2 and err == (f"candidefit: error: {path}: 478 landmarks given, the scheme 'ibug68' has 68 points; "
                                 "for 478 points give --scheme mediapipe478\n")
    with pytest.raises(InputError, match=r"has 68 points; for 478 points give scheme='mediapipe478'$"):
        fit_image(None, landmarks=path, image_size=(640, 480), model=model)
    with pytest.raises(InputError, match=r"but the scheme 'ibug68' has 68 points; for 478 points give "
                                         r"scheme='mediapipe478'$"):
        fit_landmarks(f478, model=model)
    with pytest.raises(InputError, match=r"but the scheme 'ibug68' has 68 points$"):  # no scheme of 10 points
        fit_landmarks(f478[:10], model=model)


@pytest.mark.parametrize("command", [["info"], ["subsets"], ["fit", "--landmarks", "x.pts", "--image-size", 9, 9]])
def test_an_empty_model_path_is_refused_naming_the_flag(command, capsys):
    code, out, err = _run(capsys, [*command, "--model", ""])
    assert code == 2 and err.splitlines() == [
        f"candidefit: error: Invalid value for '--model': an empty path: give the .wfm file (see 'candidefit "
        f"{command[0]} --help')"]


def test_fit_of_a_landmark_file_says_to_give_it_as_landmarks(capsys, tmp_path):
    """An IMAGE argument that is a landmark file: the line says which option fits it (a folder:
    test_a_folder_is_not_an_image_file)."""
    pytest.importorskip("cv2")
    pts = tmp_path / "a.pts"
    pts.write_text("version: 1\nn_points: 1\n{\n1 2\n}\n")
    code, _, err = _run(capsys, ["fit", str(pts)])
    assert code == 2 and err.endswith(f"(a landmark file? fit it with --landmarks {pts})\n")
    result = tmp_path / "a.json"  # one of candidefit's results: view it
    result.write_text('{"candidefit_version": "0.1.0", "faces": []}')
    code, _, err = _run(capsys, ["fit", str(result)])
    assert code == 2 and err.endswith(f"(a candidefit result: candidefit view {result} shows it)\n")
    code, _, err = _run(capsys, ["fit", "--landmarks", str(pts), "--image-size", "100", "100"])
    assert code == 2 and "--landmarks" not in err.split(": ", 2)[-1], err  # given as landmarks: no hint
