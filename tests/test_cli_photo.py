"""Tests of the fit / track / demo command functions (registered by candidefit.cli.app)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

cv2 = pytest.importorskip("cv2")
pytest.importorskip("dlib")

from candidefit.cli.common import cli_message  # noqa: E402
from candidefit.cli.photo import demo, find_demo_images, fit, track  # noqa: E402
from candidefit.cli.view import view  # noqa: E402
from candidefit.errors import InputError  # noqa: E402
from candidefit.io.landmarks import inter_ocular_distance, read_landmarks  # noqa: E402
from candidefit.photo.imaging import VideoOverlayWriter, read_image, write_image  # noqa: E402

app = typer.Typer(pretty_exceptions_enable=False)
app.command()(fit)
app.command()(track)
app.command()(demo)
app.command()(view)


class Run:
    """Outcome of a command as ``candidefit.cli.app.main`` reports it: InputError -> one line, status 2."""

    def __init__(self, args):
        res = CliRunner().invoke(app, [str(a) for a in args])
        self.stdout, self.stderr = res.stdout, res.stderr
        self.code = res.exit_code
        if isinstance(res.exception, InputError):
            self.stderr += f"candidefit: error: {cli_message(res.exception)}\n"
            self.code = 2
        elif res.exception is not None and not isinstance(res.exception, SystemExit):
            raise res.exception

    @property
    def error_lines(self):
        return [ln for ln in self.stderr.splitlines() if ln.startswith("candidefit: error:")]


@pytest.fixture(scope="module")
def small_photo(shared_dir, tmp_path_factory) -> Path:
    """obama.jpg cropped and halved (fast to detect)."""
    img = read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760]
    path = tmp_path_factory.mktemp("photo") / "face.png"
    return write_image(path, cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("bad")
    (d / "notes.jpg").write_text("hello")
    write_image(d / "blank.png", np.full((120, 160, 3), 127, np.uint8))
    return {"text": d / "notes.jpg", "noface": d / "blank.png", "missing": d / "missing.png"}


@pytest.mark.slow
def test_fit_photo_json_and_files(small_photo, tmp_path):
    r = Run(["fit", small_photo, "-o", tmp_path, "--json", "--method", "A6-WP"])
    assert r.code == 0, r.stderr
    d = json.loads(r.stdout)  # exactly one JSON object
    assert d["image"] == str(small_photo) and len(d["faces"]) == 1
    face = d["faces"][0]
    assert face["method"] == "A6-WP" and len(face["box"]) == 4
    assert set(face["timing"]) == {"detection", "landmarks", "fit"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.json", "face_face0.obj", "face_face0.ply",
                                                          "face_overlay.png"]
    assert json.loads((tmp_path / "face.json").read_text())["faces"][0]["box"] == face["box"]


def test_fit_human_output(small_photo, tmp_path):
    r = Run(["fit", small_photo, "-o", tmp_path, "--method", "A6-WP"])
    assert r.code == 0
    assert "1 of 1 face fitted" in r.stdout and "face_overlay.png" in r.stdout


def test_fit_several_inputs_with_bad_ones(small_photo, bad_inputs, tmp_path):
    args = ["fit", bad_inputs["text"], small_photo, bad_inputs["noface"], bad_inputs["missing"],
            "-o", tmp_path, "--json", "--method", "A6-WP"]
    r = Run(args)
    assert r.code == 1  # some inputs done, some not
    d = json.loads(r.stdout)
    assert [len(e["faces"]) for e in d["images"]] == [0, 1, 0, 0]
    assert [("error" in e) for e in d["images"]] == [True, False, True, True]
    # view takes this output with --image K: the fitted photo, or one line for the others
    out = tmp_path / "several.json"
    out.write_text(r.stdout, encoding="utf-8")
    page = Run(["view", out, "--image", "1", "-o", tmp_path / "page.html"])
    assert page.code == 0 and (tmp_path / "page.html").stat().st_size > 10_000, page.stderr
    assert page.stdout.splitlines()[-1].startswith(f"wrote {tmp_path / 'page.html'} (1 frame, photo)")
    for k, expected in (("4", f"{out}: --image 4 asked for, but the file holds the results of 4 photos"),
                        ("0", f"{out}: photo 0 ({bad_inputs['text']}) was not fitted: ")):
        bad = Run(["view", out, "--image", k, "-o", tmp_path / "bad.html"])
        assert bad.code == 2 and len(bad.error_lines) == 1 and bad.error_lines[0].startswith(
            f"candidefit: error: {expected}"), bad.error_lines
    assert not (tmp_path / "bad.html").exists()
    lines = r.error_lines
    assert len(lines) == 3
    assert "notes.jpg" in lines[0] and "not an image" in lines[0]
    assert "blank.png" in lines[1] and "no face" in lines[1]
    assert "missing.png" in lines[2] and "image file not found" in lines[2]
    assert (tmp_path / "face_overlay.png").is_file() and not (tmp_path / "blank.json").exists()


def test_fit_transparent_photo_warns_naming_it(small_photo, tmp_path):
    img = read_image(small_photo)
    clear = tmp_path / "clear.png"
    cv2.imwrite(str(clear), np.dstack([img, np.zeros(img.shape[:2], np.uint8)]))  # alpha 0 everywhere
    r = Run(["fit", clear, "-o", tmp_path / "out", "--json", "--method", "A6-WP"])
    assert r.code == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if "the image is transparent" in ln]
    assert warned == [f"candidefit: warning: {clear}: the image is transparent (0.0% of its pixels at least half "
                      "opaque): a viewer shows (almost) nothing, but its colour channels are fitted"]
    d = json.loads(r.stdout)
    assert len(d["faces"]) == 1 and d["warnings"] == [warned[0].removeprefix("candidefit: warning: ")]
    assert json.loads((tmp_path / "out" / "clear.json").read_text())["warnings"] == d["warnings"]
    assert "warnings" not in json.loads(Run(["fit", small_photo, "--json", "--method", "A6-WP", "-o",
                                             tmp_path / "out"]).stdout)


def test_fit_nothing_done_exits_2(bad_inputs, tmp_path):
    r = Run(["fit", bad_inputs["text"], bad_inputs["missing"], "-o", tmp_path])
    assert r.code == 2 and len(r.error_lines) == 2 and r.stdout == ""


def test_fit_unwritable_output_folder(small_photo, tmp_path):
    (tmp_path / "file").write_text("x")
    r = Run(["fit", small_photo, "-o", tmp_path / "file" / "out"])
    assert r.code == 2 and len(r.error_lines) == 1 and "cannot write into output folder" in r.error_lines[0]


def test_fit_landmark_only_form(shared_dir, tmp_path):
    pts = shared_dir / "images" / "einstein.pts"
    r = Run(["fit", "--landmarks", pts, "--image-size", 817, 1024, "--json", "--method", "A6-WP",
             "--camera", "weak", "--contour", "exclude"])
    assert r.code == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["image"] is None and d["image_size"] == [817, 1024] and len(d["faces"]) == 1
    face = d["faces"][0]
    assert face["source"] == "landmarks" and face["contour"] == "exclude" and face["confidence"] is None
    assert face["landmark_indices"] and min(face["landmark_indices"]) >= 17  # jaw line (0-16) left out
    ref = read_landmarks(pts)
    assert face["reprojection_rmse_px"] / inter_ocular_distance(ref) < 0.05
    assert list(tmp_path.iterdir()) == []  # nothing written without -o
    r = Run(["fit", shared_dir / "images" / "einstein.jpg", "--landmarks", pts, "--method", "A6-WP"])
    assert r.code == 0 and list(tmp_path.iterdir()) == []  # nor by the IMAGE --landmarks spelling


def test_fit_landmarks_with_image_writes_overlay(shared_dir, tmp_path):
    r = Run(["fit", "--landmarks", shared_dir / "images" / "einstein.pts", "--image",
             shared_dir / "images" / "einstein.jpg", "-o", tmp_path, "--lambda", 30, "--json"])
    assert r.code == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["faces"][0]["lambda_t"] == 30 and d["faces"][0]["e_flip"] == 0
    assert (tmp_path / "einstein_overlay.png").is_file()


def test_fit_landmarks_with_the_normals_hinge_prior(shared_dir):
    pts = shared_dir / "images" / "einstein.pts"
    base = ["fit", "--landmarks", pts, "--image-size", 640, 480, "--lambda", 3, "--json"]
    hinge, paper = Run(base + ["--prior", "normals-hinge"]), Run(base + ["--prior", "normals"])
    assert hinge.code == 0 and paper.code == 0, hinge.stderr + paper.stderr
    h, p = json.loads(hinge.stdout)["faces"][0], json.loads(paper.stdout)["faces"][0]
    assert h["e_flip"] == 0 and h["lambda_t"] == 3
    assert h["options"]["prior"] == "normals-hinge" and p["options"]["prior"] == "normals"
    # the option reaches the solver (where Eq. 9 alone folds, its refit with the hinge takes more iterations)
    assert (h["mse_px2"], h["iterations"]) != (p["mse_px2"], p["iterations"])


@pytest.mark.parametrize("args, message", [
    (["fit"], "give one or more photos"),
    (["fit", "a.jpg", "b.jpg", "--landmarks", "x.pts"], "one face of one photo"),
    (["fit", "--landmarks", "x.pts"], "--image-size"),
    (["fit", "--image-size", 10, 10], "needs --landmarks"),
    (["fit", "a.jpg", "--method", "nope"], "--method must be one of A, A6,"),
    (["fit", "a.jpg", "--lambda-c", 2], "--lambda-c"),
    (["fit", "a.jpg", "--prior", "smooth"], "--prior must be one of"),
])
def test_fit_option_errors(args, message):
    r = Run(args)
    assert r.code == 2 and len(r.error_lines) == 1 and message in r.error_lines[0]


def test_track_good_and_corrupt_video(small_photo, tmp_path):
    img = read_image(small_photo)
    clip = tmp_path / "clip.avi"
    with VideoOverlayWriter(clip, fps=10) as w:
        for k in range(3):
            w.write(np.roll(img, 3 * k, axis=1))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    out = tmp_path / "out"
    r = Run(["track", bad, clip, "-o", out, "--json", "--method", "A6-WP", "--settle-frames", 2, "--smooth", 0.7])
    assert r.code == 1
    d = json.loads(r.stdout)
    assert "error" in d["videos"][0] and d["videos"][1]["frames"] == 3 and d["videos"][1]["frames_with_face"] == 3
    manifest = json.loads((out / "clip_track.json").read_text())
    assert list(d["videos"][1])[:2] == list(manifest)[:2] == ["candidefit_version", "video"]  # trial 7: video first
    assert len(r.error_lines) == 1 and "bad.mp4" in r.error_lines[0]
    assert (out / "clip_track.csv").is_file() and (out / "clip_overlay.mp4").is_file()
    assert not any(p.name.startswith("bad") for p in out.iterdir())


def test_track_only_corrupt_exits_2(tmp_path):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"RIFF" + b"\x00" * 64)
    r = Run(["track", bad, "-o", tmp_path / "out", "--no-progress"])
    assert r.code == 2 and len(r.error_lines) == 1


def test_find_demo_images(shared_dir, tmp_path, monkeypatch):
    assert find_demo_images() == (shared_dir / "images").resolve() or \
        find_demo_images().resolve() == (shared_dir / "images").resolve()
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "obama.jpg").write_bytes((shared_dir / "images" / "obama.jpg").read_bytes())
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path))  # first, when set
    assert find_demo_images() == tmp_path / "images"


def test_demo_on_one_photo(small_photo, tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "obama.jpg").symlink_to(small_photo)  # a PNG named .jpg: OpenCV reads by content
    out = tmp_path / "demo"
    r = Run(["demo", "-o", out, "--images", folder, "--method", "A6-WP"])
    assert r.code == 0, r.stderr
    assert "obama.jpg" in r.stdout and "e_flip" in r.stdout
    assert (out / "obama_overlay.png").is_file() and (out / "obama.json").is_file()


def test_demo_without_photos(tmp_path):
    r = Run(["demo", "-o", tmp_path / "demo", "--images", tmp_path])
    assert r.code == 2 and "none of" in r.error_lines[0]


def test_track_truncated_video_warns_and_keeps_decoded_frames(small_photo, tmp_path):
    img = read_image(small_photo)
    clip = tmp_path / "clip.avi"
    with VideoOverlayWriter(clip, fps=10) as w:
        for k in range(6):
            w.write(np.roll(img, 2 * k, axis=1))
    cut = tmp_path / "cut.avi"
    data = clip.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])  # MJPG frames in AVI: the header survives
    r = Run(["track", cut, "-o", tmp_path / "out", "--json", "--method", "DLT-S-lambda", "--no-video"])
    assert r.code == 0, r.stderr
    d = json.loads(r.stdout)
    assert 1 <= d["frames"] < 6 and d["frames_with_face"] == d["frames"]
    assert any("truncated" in w for w in d["warnings"])
    assert sum("candidefit: warning:" in ln and "(truncated?)" in ln for ln in r.stderr.splitlines()) == 1
    assert (tmp_path / "out" / "cut_track.csv").is_file() and not (tmp_path / "out" / "cut_overlay.mp4").exists()


def test_track_of_a_video_without_a_face_writes_nothing_and_keeps_the_earlier_set(tmp_path, capsys):
    """As fit with a photo without a face: exit 2, one error line, no set written (the guide's
    guarantee: a failed run leaves the previous set as it was)."""
    from candidefit.cli.app import main
    from videos import write_video

    clip = write_video([np.full((120, 160, 3), 127, np.uint8)] * 3, tmp_path / "clip.avi")
    out = tmp_path / "out"
    out.mkdir()
    listing = {"candidefit_version": "0", "model_fingerprint": "0",  # an earlier set
               "outputs": {"files": [{"name": "clip_track.csv"}, {"name": "clip_overlay.mp4"}]}}
    earlier = {"clip_track.json": json.dumps(listing), "clip_track.csv": "frame\n0\n", "clip_overlay.mp4": "old"}
    for name, text in earlier.items():
        (out / name).write_text(text)
    assert main(["track", str(clip), "--no-progress", "-o", str(out)]) == 2
    o, err = capsys.readouterr()
    assert o == "" and err.splitlines() == [
        f"candidefit: error: {clip}: no face found in any of 3 frames; nothing written"]
    assert {p.name: p.read_text() for p in out.iterdir()} == earlier
    assert main(["track", str(clip), "--no-progress", "--json", "-o", str(out)]) == 2
    d = json.loads(capsys.readouterr().out)
    assert d["video"] == str(clip) and d["error"] == f"{clip}: no face found in any of 3 frames; nothing written"


def test_face_line_leaves_out_a_missing_score(model, shared_dir):
    """A face without a score (MediaPipe's mesh unseen by its full-range detector: NaN; given
    landmarks: None) has no ``score`` in its line; a scored one has it to two decimals."""
    import math

    from candidefit.cli.photo import _face_line
    from candidefit.fit.fitting import fit_landmarks
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.pipeline import FaceFit

    pts = read_landmarks(shared_dir / "images" / "einstein.pts")
    r = fit_landmarks(pts, "ibug68", model, image_size=(817, 1024))
    lines = [_face_line(0, FaceFit(r, pts, "ibug68", (0.0, 0.0, 9.0, 9.0), c, {"fit": 0.1}))
             for c in (math.nan, None, 0.934)]
    assert "score" not in lines[0] and "score" not in lines[1] and "  score 0.93  " in lines[2]


def test_track_json_interrupted_prints_the_partial_summary(small_photo, tmp_path, capsys, monkeypatch):
    """``track --json`` interrupted after 2 frames: exit 130 and still exactly one JSON object on
    stdout, the partial summary (complete false, interrupted_by SIGINT); with two videos, the list
    so far with complete false beside it."""
    import candidefit.photo.tracking as tracking
    from candidefit.cli.app import main
    from videos import write_video

    img = read_image(small_photo)
    clips = [write_video([np.roll(img, 2 * k, axis=1) for k in range(4)], tmp_path / f"{n}.avi") for n in "ab"]
    settle = tracking._FrameLoop.settle

    def interrupted_at_2(loop):
        settle(loop)
        if len(loop.rows) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(tracking._FrameLoop, "settle", interrupted_at_2)
    base = ["--no-progress", "--json", "--no-video", "--method", "A6-WP", "-o", str(tmp_path / "out")]
    assert main(["track", str(clips[0]), *base]) == 130
    out = capsys.readouterr().out
    d = json.loads(out)  # one object, nothing else
    assert (d["video"], d["complete"], d["interrupted_by"], d["frames"]) == (str(clips[0]), False, "SIGINT", 2)
    assert d["outputs"]["json"] == str(tmp_path / "out" / "a_track.partial.json")
    assert main(["track", *map(str, clips), *base]) == 130
    d = json.loads(capsys.readouterr().out)
    assert (d["complete"], d["interrupted_by"], len(d["videos"])) == (False, "SIGINT", 1)
    assert d["videos"][0]["frames"] == 2 and d["videos"][0]["complete"] is False


def test_track_source_file_records_its_path(small_photo, tmp_path, capsys):
    """``track --source FILE``: the entry and the manifest record the file's absolute path as
    ``video`` (view finds the frames there), not the output name; a camera or URL is recorded as
    what it is (a URL without its password)."""
    from candidefit.cli.app import main
    from candidefit.photo.live import source_record
    from videos import write_video

    img = read_image(small_photo)
    clip = write_video([np.roll(img, 2 * k, axis=1) for k in range(3)], tmp_path / "clip.avi")
    out = tmp_path / "out"
    assert main(["track", "--source", str(clip), "--json", "--no-video", "--method", "A6-WP", "-o", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    manifest = json.loads((out / "clip_track.json").read_text())
    assert d["video"] == manifest["video"] == str(clip.resolve())
    assert source_record("3") == "camera 3"
    assert source_record("http://u:secret@host:8080/s.mjpg?x=1") == "http://host:8080/s.mjpg?x=1"
