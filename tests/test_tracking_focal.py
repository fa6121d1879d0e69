"""A pinhole track holds one focal length (docs/tracking.md "One focal length"): estimated on the
first frames with a face, or the user's ``focal_length``; the default camera is untouched."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import FitOptions
from candidefit.io.landmarks import read_landmarks
from candidefit.photo.detect import Detection, landmarks_box
from candidefit.photo.tracking import TrackOptions, track_video
from candidefit.photo.warmstart import FOCAL_FRAMES, held_focal
from videos import write_video

N = 8  # frames of the clip
SIZE = (640, 512)  # width, height


class _JitteredDetector:
    """The annotated face in every frame, its landmarks moved by seeded noise (1.5 px) chosen by
    the frame's grey level (frame k is all 20·k): each frame's focal estimate differs."""

    def __init__(self, landmarks):
        self.landmarks = np.asarray(landmarks, dtype=float)
        self.calls = 0

    def of_frame(self, k: int) -> np.ndarray:
        return self.landmarks + np.random.default_rng(k).normal(0.0, 1.5, self.landmarks.shape)

    def detect(self, image):
        self.calls += 1
        lm = self.of_frame(round(float(image.mean()) / 20.0))
        return [Detection(tuple(landmarks_box(lm)), lm, "ibug68", 1.0)]


@pytest.fixture(scope="module")
def clip_and_detector(shared_dir, tmp_path_factory):
    pytest.importorskip("cv2")
    lm = read_landmarks(shared_dir / "images" / "image_0010.pts") * 0.5  # the 1280 x 1024 photo's, halved
    frames = [np.full((SIZE[1], SIZE[0], 3), 20 * k, np.uint8) for k in range(N)]
    return write_video(frames, tmp_path_factory.mktemp("focal") / "clip.avi"), _JitteredDetector(lm)


def _focal(res) -> list[float]:
    return [r["scale_or_focal"] for r in res.rows]


def test_pinhole_track_holds_the_median_of_the_first_frames_focal(clip_and_detector, model, tmp_path):
    """Every frame has one focal length: the median of the first FOCAL_FRAMES frames' own pinhole
    fits (as photos), recorded in the options and the manifest (focal_frames)."""
    clip, det = clip_and_detector
    pinhole = FitOptions(camera="pinhole")
    own = [fit_landmarks(det.of_frame(k), model=model, image_size=SIZE, options=pinhole) for k in range(N)]
    per_frame = [r.camera.focal_length for r in own]
    assert np.ptp(per_frame) > 10.0  # frames fitted alone disagree: the test can tell
    assert all(not any(w.code == "camera_degenerate" for w in r.warnings) for r in own[:FOCAL_FRAMES])
    det.calls = 0
    res = track_video(clip, det, tmp_path / "out", model=model, options=pinhole,
                      track=TrackOptions(write_video=False, settle_frames=2))
    assert res.n_found == N and det.calls == N + FOCAL_FRAMES  # the first frames fitted once more, ahead
    expected = float(np.median(per_frame[:FOCAL_FRAMES]))
    assert _focal(res) == pytest.approx([expected] * N, rel=1e-12)
    assert len(set(_focal(res))) == 1
    manifest = json.loads(Path(res.files["json"]).read_text())
    assert manifest["focal_frames"] == list(range(FOCAL_FRAMES))
    assert manifest["options"]["focal_length"] == pytest.approx(expected, rel=1e-12)
    assert not any("focal length" in w for w in res.warnings)
    assert not any("camera_degenerate" in r["warnings"] for r in res.rows)


def test_given_focal_length_is_kept_and_the_default_camera_untouched(clip_and_detector, model, tmp_path):
    clip, det = clip_and_detector
    det.calls = 0
    given = track_video(clip, det, tmp_path / "given", model=model, options=FitOptions(camera="pinhole",
                        focal_length=900.0), track=TrackOptions(write_video=False, settle_frames=2))
    assert _focal(given) == [900.0] * N and det.calls == N  # nothing read ahead
    assert given.settings["focal_frames"] is None
    det.calls = 0
    default = track_video(clip, det, tmp_path / "default", model=model,
                          track=TrackOptions(write_video=False, settle_frames=2))
    assert det.calls == N and default.settings["focal_frames"] is None and default.options.focal_length is None


def test_held_focal_medians_the_plausible_fits_and_warns_at_a_bound(model, shared_dir):
    """held_focal on its own: implausible fits are left out of the median; all implausible, or
    the median at a bound of the plausible range, is a warning naming focal_length."""
    from dataclasses import replace

    from candidefit.fit.checks import FitWarning
    from candidefit.photo.pipeline import FaceFit

    lm = read_landmarks(shared_dir / "images" / "image_0010.pts")
    r = fit_landmarks(lm, model=model, image_size=(1280, 1024), options=FitOptions(camera="pinhole"))

    def face(f: float, bad: bool = False) -> FaceFit:
        res = replace(r, camera=replace(r.camera, focal_length=f),
                      warnings=(FitWarning("camera_degenerate", "x"),) if bad else ())
        return FaceFit(res, lm, "ibug68", (0.0, 0.0, 1.0, 1.0), 1.0, {"fit": 0.0})

    assert held_focal([(0, face(1000.0)), (1, face(9e9, bad=True)), (3, face(2000.0)), (4, face(1400.0))],
                      (1280, 1024)) == (1400.0, [0, 3, 4], None)
    value, frames, warning = held_focal([(0, face(38400.0, bad=True)), (2, face(38400.0, bad=True))], (1280, 1024))
    assert (value, frames) == (38400.0, [0, 2])
    assert warning is not None and "at a bound of the plausible range [128, 3.84e+04] px" in warning
    assert "median of frames 0, 2" in warning and warning.endswith("give focal_length")
    value, frames, warning = held_focal([(5, face(3000.0, bad=True))], (1280, 1024))
    assert (value, frames) == (3000.0, [5]) and "all implausible" in warning


def test_cli_track_warns_of_a_focal_length_at_a_bound_naming_the_flag(shared_dir, tmp_path, monkeypatch):
    """The held focal length's warning names the video and, in the CLI, --focal-length; the table
    holds the one value (here made to be the bound)."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from typer.testing import CliRunner

    import candidefit.photo.tracking as tracking
    from candidefit.cli.app import app
    from videos import shifted_clip

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    clip = shifted_clip(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), 3, tmp_path / "c.avi")
    real = tracking.held_focal

    def at_bound(faces, image_size):
        frames = real(faces, image_size)[1]
        return 30.0 * max(image_size), frames, "held at the bound (test); give focal_length"

    monkeypatch.setattr(tracking, "held_focal", at_bound)
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "out"), "--no-video", "--json",
                                 "--camera", "pinhole", "--settle-frames", "1"])
    assert r.exit_code == 0, r.output
    assert f"candidefit: warning: {clip}: held at the bound (test); give --focal-length" in r.stderr
    summary = json.loads(r.stdout)
    assert summary["focal_frames"] == [0, 1, 2] and summary["options"]["focal_length"] == 30.0 * 260
    import csv

    with open(tmp_path / "out" / "c_track.csv", newline="") as fh:
        assert [float(row["scale_or_focal"]) for row in csv.DictReader(fh)] == [7800.0] * 3
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "text"), "--no-video",
                                 "--camera", "pinhole", "--settle-frames", "1"])  # the text output says it
    assert r.exit_code == 0 and "face in 3 of 3 frames; focal length 7800 px held (from 3 frames)" in r.stdout


class _LateFaceDetector(_JitteredDetector):
    """No face in frames 0 and 1, then the jittered face."""

    def detect(self, image):
        return [] if float(image.mean()) < 30.0 else super().detect(image)


def test_focal_read_ahead_stops_at_max_frames_and_reads_on_past_frames_without_a_face(
        clip_and_detector, model, tmp_path, monkeypatch):
    """max_frames below FOCAL_FRAMES: the focal length of those frames only, nothing fitted past
    them; frames without a face read ahead (here 2 at a time) do not count, the next ones do."""
    import candidefit.photo.tracking as tracking

    clip, det = clip_and_detector
    pinhole = FitOptions(camera="pinhole")
    det.calls = 0
    res = track_video(clip, det, tmp_path / "three", model=model, options=pinhole,
                      track=TrackOptions(write_video=False, max_frames=3, settle_frames=1))
    assert res.n_frames == 3 and det.calls == 6 and res.settings["focal_frames"] == [0, 1, 2]
    assert len({r["scale_or_focal"] for r in res.rows}) == 1
    monkeypatch.setattr(tracking, "FOCAL_LOOKAHEAD", 2)
    late = _LateFaceDetector(det.landmarks)
    res = track_video(clip, late, tmp_path / "late", model=model, options=pinhole,
                      track=TrackOptions(write_video=False, settle_frames=1))
    assert [r["face_found"] for r in res.rows] == [False, False] + [True] * (N - 2)
    assert res.settings["focal_frames"] == [2, 3] and res.n_found == N - 2
    own = [fit_landmarks(det.of_frame(k), model=model, image_size=SIZE, options=pinhole).camera.focal_length
           for k in (2, 3)]
    held = [r["scale_or_focal"] for r in res.rows if r["face_found"]]
    assert held == pytest.approx([float(np.median(own))] * (N - 2), rel=1e-12) and len(set(held)) == 1


@pytest.mark.parametrize(("clip", "focal"), [("single_face", 2756.3), ("WolfgangLanger_Pexels", 522.1)])
def test_real_clip_tracked_pinhole_has_one_camera(shared_dir, model, tmp_path, clip, focal):
    """30 frames of each real clip, --camera pinhole: one focal length (measured 2,756 and 522 px;
    fitted frame by frame they swung 1,476 to 19,200 px and 13-23 frames were camera_degenerate),
    tz within 5% of its median, no frame camera_degenerate, no warning."""
    pytest.importorskip("dlib")
    from candidefit.photo.detectors import make_detector

    video = shared_dir / "videos" / f"{clip}.mp4"
    res = track_video(video, make_detector("dlib"), tmp_path, model=model, options=FitOptions(camera="pinhole"),
                      track=TrackOptions(write_video=False, max_frames=30))
    assert res.n_found == 30 and len({r["scale_or_focal"] for r in res.rows}) == 1
    assert res.rows[0]["scale_or_focal"] == pytest.approx(focal, abs=0.1)
    tz = np.array([r["tz"] for r in res.rows])
    assert np.abs(tz / np.median(tz) - 1).max() < 0.05
    assert not any("camera_degenerate" in r["warnings"] for r in res.rows) and res.warnings == []


def test_given_identity_estimates_the_focal_length_with_its_shape(clip_and_detector, model, tmp_path):
    """identity given: the frames read ahead are fitted with that shape, the held focal length the
    median of those fits'."""
    clip, det = clip_and_detector
    pinhole = FitOptions(camera="pinhole")
    shape = np.linspace(-0.2, 0.2, model.n_shape_units)
    own = [fit_landmarks(det.of_frame(k), model=model, image_size=SIZE, options=pinhole, fixed_shape=shape)
           for k in range(FOCAL_FRAMES)]
    res = track_video(clip, det, tmp_path / "given", model=model, options=pinhole,
                      track=TrackOptions(write_video=False, identity=shape))
    expected = float(np.median([r.camera.focal_length for r in own]))
    free = [fit_landmarks(det.of_frame(k), model=model, image_size=SIZE, options=pinhole) for k in range(FOCAL_FRAMES)]
    assert abs(expected / float(np.median([r.camera.focal_length for r in free])) - 1) > 1e-3  # the shape tells
    assert [r["scale_or_focal"] for r in res.rows] == pytest.approx([expected] * N, rel=1e-12)
    assert res.settings["focal_frames"] == list(range(FOCAL_FRAMES))
