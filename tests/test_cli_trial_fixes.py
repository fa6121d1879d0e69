"""Small defects a new user's trial met, mostly through the real command line
(``candidefit.cli.app.main`` in-process): what ``fit --landmarks`` without ``-o`` says,
``--same-person`` of one photo, the evaluation reports' words, the model search of an installed
copy, ``--max-pixels`` on EXIF-rotated photos, the track rows of frames without a face."""

from __future__ import annotations

from pathlib import Path

import pytest

from candidefit.cli.app import main

NOTHING_WRITTEN = ("candidefit: nothing written: with --landmarks, -o DIR writes NAME.json, the meshes and the "
                   "overlay\n")


def _run(capsys, args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# --- 1. fit --landmarks with a photo, without -o ------------------------------------------------

def test_fit_landmarks_with_a_photo_without_o_says_nothing_was_written(shared_dir, tmp_path, capsys, monkeypatch):
    pytest.importorskip("cv2")
    monkeypatch.chdir(tmp_path)
    images = shared_dir / "images"
    code, out, err = _run(capsys, ["fit", "--landmarks", images / "einstein.pts", "--image", images / "einstein.jpg",
                                   "--method", "A6-WP"])
    assert code == 0 and err == NOTHING_WRITTEN and "wrote" not in out
    code, out, err = _run(capsys, ["fit", images / "einstein.jpg", "--landmarks", images / "einstein.pts",
                                   "--method", "A6-WP"])  # the IMAGE --landmarks spelling
    assert code == 0 and err == NOTHING_WRITTEN
    assert list(tmp_path.iterdir()) == []


def test_fit_landmarks_says_nothing_when_no_files_are_expected(shared_dir, tmp_path, capsys):
    pytest.importorskip("cv2")
    images = shared_dir / "images"
    base = ["fit", "--landmarks", images / "einstein.pts", "--method", "A6-WP"]
    assert _run(capsys, [*base, "--image-size", 817, 1024])[2] == ""  # no photo: documented as writing none
    assert _run(capsys, [*base, "--image", images / "einstein.jpg", "--json"])[2] == ""  # the result is stdout's
    code, out, err = _run(capsys, [*base, "--image", images / "einstein.jpg", "-o", tmp_path])
    assert code == 0 and err == "" and (tmp_path / "einstein.json").is_file()


def test_fit_help_says_what_o_defaults_to_with_landmarks(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")
    code, out, _ = _run(capsys, ["fit", "--help"])
    assert code == 0
    assert "Output folder (default: the current folder; with --landmarks none: nothing is written)." in out


# --- 2. fit --same-person of one photo ----------------------------------------------------------

def test_same_person_of_one_photo_is_its_plain_fit(shared_dir, tmp_path, capsys, monkeypatch):
    import json

    pytest.importorskip("dlib")
    monkeypatch.chdir(tmp_path)  # fit IMAGE writes into the current folder
    photo = shared_dir / "images" / "obama.jpg"
    code, out, err = _run(capsys, ["fit", photo, "--same-person", "--json"])
    assert code == 0, err
    joint = json.loads(out)
    code, out, err = _run(capsys, ["fit", photo, "--json"])
    assert code == 0, err
    plain = json.loads(out)
    untimed = [{k: v for k, v in d["faces"][0].items() if k not in ("time_s", "timing")} for d in (joint, plain)]
    assert untimed[0] == untimed[1]  # rmse 4.455 px both (4.475 with the one photo's shape refitted held)
    assert joint["same_person"]["shape"] == plain["faces"][0]["shape"] and joint["same_person"]["used"] == [str(photo)]


# --- 3. the evaluation reports' wording -----------------------------------------------------------

def test_muct_targets_show_the_time_only_for_the_full_run():
    import copy
    import json

    from candidefit.evaluation.report import TARGET_NAMES, muct_tables

    full = json.loads((Path(__file__).parents[1] / "docs/evaluation/muct/results.json").read_text(encoding="utf-8"))
    rows = {r[0]: r for r in muct_tables(full)["targets (DLT-S-lambda)"][1]}
    assert list(rows) == [TARGET_NAMES[k] for k in full["targets"]]  # readable names, not the JSON's keys
    assert rows["time of 5,000 faces × 9 variants, 2 jobs"][1:] == ["111 s", "300 s", "met"]
    assert rows["frontal MSE over DLT's"][1:] == ["2.23", "2", "missed"]
    assert not any("_" in name for name in rows)
    quick = copy.deepcopy(full)
    quick["faces"], quick["jobs"] = 20, 1
    quick["targets"]["time_5000_faces_9_variants_jobs2"]["met"] = None  # as muct_targets says of such a run
    quick["paper_protocol"]["faces"] = 1
    tables = muct_tables(quick)
    assert [r[0] for r in tables["targets (DLT-S-lambda)"][1]] == [k for k in rows if not k.startswith("time ")]
    assert "paper protocol: 1 frontal face (paper: 104)" in tables and "all 20 faces (all)" in tables
    assert not any("issue" in title for title in tables)


# --- 4. an installed copy does not look for ../shared beside a repository --------------------------

def test_in_source_checkout_needs_the_checkouts_layout(tmp_path):
    from candidefit.util.paths import in_source_checkout

    installed = tmp_path / "venv" / "lib" / "python3.12" / "site-packages" / "candidefit" / "util" / "paths.py"
    checkout = tmp_path / "repo" / "src" / "candidefit" / "util" / "paths.py"
    for f in (installed, checkout):
        f.parent.mkdir(parents=True)
        f.write_text("")
    assert not in_source_checkout(installed) and not in_source_checkout(checkout)  # no pyproject.toml yet
    (tmp_path / "repo" / "pyproject.toml").write_text("")
    assert in_source_checkout(checkout)
    (tmp_path / "venv" / "lib" / "pyproject.toml").write_text("")  # beside site-packages: not a checkout
    assert not in_source_checkout(installed)


def test_an_installed_copy_lists_no_shared_folder_beside_a_repository(tmp_path, monkeypatch, capsys):
    from candidefit.model import lookup

    monkeypatch.delenv(lookup.MODEL_ENV_VAR, raising=False)
    monkeypatch.setattr(lookup, "user_model_path", lambda: tmp_path / "user" / "candide3.wfm")
    monkeypatch.setattr(lookup, "in_source_checkout", lambda: False)
    assert [how for how, _ in lookup.model_search_path()] == ["per-user data directory"]
    code, out, err = _run(capsys, ["info"])
    assert code == 2 and out == "" and err == (
        f"candidefit: error: --model not given and no CANDIDE-3 model found (looked at per-user data directory: "
        f"{tmp_path / 'user' / 'candide3.wfm'}); give the model file's path, set CANDIDEFIT_MODEL=PATH, or run "
        "'candidefit model install PATH'.\n")
    monkeypatch.setattr(lookup, "in_source_checkout", lambda: True)  # from a checkout: ../shared beside it
    assert [how for how, _ in lookup.model_search_path()] == ["per-user data directory",
                                                              "../shared beside the repository"]


# --- 5. --max-pixels names the size fitted (EXIF-rotated photos) ---------------------------------

def _rotated_photo(path: Path, fmt: str, orientation: int = 6) -> Path:
    """A photo stored 60 x 40 whose EXIF orientation turns it (6: a quarter clockwise)."""
    import numpy as np
    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = orientation
    Image.fromarray(np.full((40, 60, 3), 128, np.uint8)).save(path, format=fmt, exif=exif.tobytes())
    return path


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP", "TIFF"])
def test_max_pixels_names_the_decoded_size(tmp_path, fmt):
    pytest.importorskip("cv2")
    pytest.importorskip("PIL")
    from candidefit.errors import InputError
    from candidefit.photo.imaging import read_image

    path = _rotated_photo(tmp_path / f"turned.{fmt.lower()}", fmt)
    h, w = read_image(path, 0).shape[:2]
    assert (w, h) == (40, 60)  # as displayed
    with pytest.raises(InputError, match=rf"refuses this image of {w} x {h} = "):
        read_image(path, 100)


def test_fit_max_pixels_on_an_exif_rotated_jpeg_reports_the_size_fitted(tmp_path, capsys):
    pytest.importorskip("cv2")
    pytest.importorskip("PIL")
    path = _rotated_photo(tmp_path / "turned.jpg", "JPEG")
    code, out, err = _run(capsys, ["fit", path, "--max-pixels", 100, "-o", tmp_path / "out"])
    assert code == 2 and out == "" and err == (f"candidefit: error: {path}: --max-pixels 100 refuses this image of "
                                               "40 x 60 = 2,400 pixels (0.0 MP; downscale it, or raise the limit; "
                                               "0 = no limit)\n")
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


# --- 6. track: a frame without a face has no fixed shape ------------------------------------------

def test_track_frames_without_a_face_have_no_fixed_shape(shared_dir, tmp_path, capsys):
    import csv

    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    import numpy as np

    photo = cv2.imread(str(shared_dir / "images" / "obama.jpg"))
    photo = cv2.resize(photo, (480, round(480 * photo.shape[0] / photo.shape[1])))
    video = tmp_path / "gap.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (photo.shape[1], photo.shape[0]))
    for frame in [photo] * 4 + [np.zeros_like(photo)] * 2 + [photo] * 2:  # the face gone in frames 4 and 5
        out.write(frame)
    out.release()
    code, _, err = _run(capsys, ["track", video, "--settle-frames", 2, "--no-video", "-o", tmp_path / "t"])
    assert code == 0, err
    with (tmp_path / "t" / "gap_track.csv").open(newline="") as fh:
        rows = [(r["face_found"], r["shape_fixed"], r["warm_start"]) for r in csv.DictReader(fh)]
    assert [r[0] for r in rows] == ["True"] * 4 + ["False"] * 2 + ["True"] * 2
    assert [r[1] for r in rows] == ["False", "False", "True", "True", "False", "False", "True", "True"]
    assert [r[2] for r in rows[4:6]] == ["False", "False"]


def test_every_warning_line_names_flags_not_library_arguments(capsys):
    """A warning the library words with its argument (``give focal_length``, camera_step's and the warm
    start's) reaches the terminal naming the flag, as the error lines do (trial 2)."""
    from candidefit.cli.common import warning_line

    warning_line("x.jpg: face 0: camera_degenerate: ... do not determine it (give focal_length)")
    warning_line("v.mp4: ... the feature points do not determine it; give focal_length")
    err = capsys.readouterr().err
    assert err.count("give --focal-length") == 2 and "focal_length" not in err.replace("--focal-length", "")
