"""Tracking that cannot run away: warm-started fits on videos of known motion against cold
per-frame fits, the warm-start guard (candidefit.photo.warmstart.WarmStartGuard), and the
detection every N frames with the landmarks tracked in between (RedetectionPolicy)."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.camera_step import with_head_pose
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import FitOptions
from candidefit.geometry.rotations import rotation_from_euler
from candidefit.io.landmarks import read_landmarks
from candidefit.photo.detect import Detection, landmarks_box
from candidefit.photo.pipeline import FaceFit, FrameStart, fit_image
from candidefit.photo.tracking import SHAPE_SETTLE_FRAMES, TrackOptions, track_video
from candidefit.photo.warmstart import (
    DETECT_EVERY_DEFAULT,
    WARM_ITERATIONS,
    WARM_START_LEAK,
    RedetectionPolicy,
    WarmStartGuard,
    fit_tracked_frame,
    warm_options,
    warm_start_point,
)
from videos import (
    MOTIONS,
    N_FRAMES,
    PHOTOS,
    CachingDetector,
    FixedDetector,
    applied_roll,
    face_photo,
    jump_clip,
    known_motion_videos,
    shifted_clip,
    write_video,
)

POSE_TOLERANCE_DEG = 3.0


@pytest.fixture(scope="module")
def tracked(shared_dir, model, tmp_path_factory):
    """Every (photo, motion) video tracked warm (the default) and cold (``warm_start=False``):
    ``{(photo, motion): (warm TrackResult, cold TrackResult, per-frame projected vertices of
    the warm fit, face size in px, frame size)}``."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    detector = CachingDetector(DlibDetector(upsample=0))  # faces of ~130 px: one scan is enough
    tmp = tmp_path_factory.mktemp("motion")
    out = {}
    for photo, motion, video, face_size, size in known_motion_videos(shared_dir / "images", detector, tmp):
        vertices: list = []
        warm = track_video(video, detector, tmp / "warm", model=model, track=TrackOptions(write_video=False),
                           on_frame=lambda k, face, v=vertices: v.append(
                               None if face is None else face.result.camera.project(face.result.mesh.v_hat)))
        cold = track_video(video, detector, tmp / "cold", model=model,
                           track=TrackOptions(write_video=False, warm_start=False))
        out[photo, motion] = (warm, cold, vertices, face_size, size)
    return out


def _poses(res) -> np.ndarray:
    return np.array([[r["yaw_deg"], r["pitch_deg"], r["roll_deg"]] for r in res.rows], dtype=float)


@pytest.mark.slow
@pytest.mark.parametrize("photo", PHOTOS)
@pytest.mark.parametrize("motion", MOTIONS)
def test_warm_start_stays_with_cold_fits(tracked, photo, motion):
    warm, cold, vertices, face_size, (w, h) = tracked[photo, motion]
    assert warm.n_frames == cold.n_frames == N_FRAMES
    assert warm.n_found == cold.n_found == N_FRAMES
    # cold until the shape is fixed and on the frame after (the anchor), then warm-started and accepted;
    # --no-warm-start fits all cold
    cold_frames = SHAPE_SETTLE_FRAMES + 1
    assert [r["warm_start"] for r in warm.rows] == [False] * cold_frames + [True] * (N_FRAMES - cold_frames)
    assert warm.warm_start_rejected == [] and warm.summary()["warm_start_rejected"] == 0
    assert not any(r["warm_start"] for r in cold.rows) and cold.summary()["frames_warm_started"] == 0
    # yaw, pitch and roll within 3 degrees of the cold per-frame fit on EVERY frame
    diff = np.abs(_poses(warm) - _poses(cold))
    assert np.all(np.isfinite(diff))
    assert diff.max() <= POSE_TOLERANCE_DEG, (diff.max(axis=0), diff.argmax(axis=0))
    # no projected vertex leaves the image by more than the face size; no folds
    v = np.array(vertices)
    assert v.shape == (N_FRAMES, 113, 2)
    assert v[..., 0].min() >= -face_size and v[..., 0].max() <= w + face_size
    assert v[..., 1].min() >= -face_size and v[..., 1].max() <= h + face_size
    assert all(r["e_flip"] == 0 for r in warm.rows)


def _image_rotation_deg(yaw, pitch, roll, yaw0, pitch0, roll0) -> float:
    """The rotation about the optical axis between two head poses (degrees, counter-clockwise
    in the image): the angle of ``R·R₀ᵀ`` about the camera's z axis (y down)."""
    M = rotation_from_euler(yaw, pitch, roll) @ rotation_from_euler(yaw0, pitch0, roll0).T
    return -float(np.degrees(np.arctan2(M[1, 0], M[0, 0])))


@pytest.mark.slow
@pytest.mark.parametrize("photo", PHOTOS)
def test_roll_follows_the_applied_image_rotation(tracked, photo):
    warm, cold, *_ = tracked[photo, "roll"]
    for res in (warm, cold):
        p = _poses(res)
        fitted = np.array([_image_rotation_deg(*p[k], *p[0]) for k in range(N_FRAMES)])
        applied = np.array([applied_roll(k) for k in range(N_FRAMES)])
        assert np.abs(fitted - applied).max() <= POSE_TOLERANCE_DEG, np.round(fitted - applied, 1)
    if photo == "obama.jpg":  # a frontal face: the roll angle itself follows the rotation
        p = _poses(warm)
        assert np.abs((p[:, 2] - p[0, 2]) - applied).max() <= POSE_TOLERANCE_DEG


# --------------------------------------------------------------------------- the guard, without dlib


@pytest.fixture(scope="module")
def annotated_face(shared_dir, model):
    """The annotated image_0010 face fitted cold, as a FaceFit with its landmarks' box."""
    lm = read_landmarks(shared_dir / "images" / "image_0010.pts")
    res = fit_landmarks(lm, model=model, image_size=(1280, 1024))
    return FaceFit(res, lm, "ibug68", tuple(float(v) for v in landmarks_box(lm)), 1.0, {"fit": 0.0})


def test_guard_accepts_a_good_fit_and_rejects_each_failure(annotated_face):
    guard = WarmStartGuard()
    guard.record(annotated_face)
    assert guard.rejection(annotated_face) is None
    r = annotated_face.result
    exploded = replace(r, mesh=replace(r.mesh, v_hat=r.mesh.v_hat * 20.0))  # the mesh leaves the face box
    assert guard.rejection(replace(annotated_face, result=exploded)) == "mesh outside the face box"
    g = r.diagnostics
    worse = replace(r, diagnostics=replace(g, reprojection_rmse_px=g.reprojection_rmse_px * 3.0))
    assert guard.rejection(replace(annotated_face, result=worse)) == "fit error"
    # the model points (and the head pose's rigid points) three times as large: the pose camera three
    # times as far (scale / 3)
    far = with_head_pose(replace(r, pose=None, mesh=replace(r.mesh, model_points=r.mesh.model_points * 3.0,
                                                            rigid_points=r.mesh.rigid_points * 3.0)))
    assert guard.rejection(replace(annotated_face, result=far)) == "camera scale"
    nan = replace(r, mesh=replace(r.mesh, v_hat=np.full_like(r.mesh.v_hat, np.nan)))
    assert guard.rejection(replace(annotated_face, result=nan)) == "not finite"
    guard.reset()  # no history: only the absolute tests remain
    assert guard.rejection(replace(annotated_face, result=worse)) is None
    assert guard.rejection(replace(annotated_face, result=exploded)) == "mesh outside the face box"


class _RejectingGuard(WarmStartGuard):
    def rejection(self, face):
        return "test"


def test_rejected_warm_start_is_refitted_cold(annotated_face, model):
    frame = np.zeros((1024, 1280, 3), dtype=np.uint8)
    det = FixedDetector(annotated_face.landmarks)
    opts = FitOptions()
    cold = fit_image(frame, det, model=model, options=opts).faces[0].result
    prev = annotated_face.result
    fit, warm, reason = fit_tracked_frame(frame, det, model, opts, prev, _RejectingGuard())
    assert (warm, reason) == (False, "test")
    np.testing.assert_allclose(fit.faces[0].result.parameters.a, cold.parameters.a)
    np.testing.assert_allclose(fit.faces[0].result.camera.P, cold.camera.P)
    fit, warm, reason = fit_tracked_frame(frame, det, model, opts, prev, WarmStartGuard())
    assert (warm, reason) == (True, None)
    fit, warm, reason = fit_tracked_frame(frame, det, model, opts, None, WarmStartGuard())
    assert (warm, reason) == (False, None)  # nothing to start from: cold, not a rejection


def test_warm_fit_runs_a_fixed_number_of_iterations(annotated_face, model):
    """A warm-started fit runs WARM_ITERATIONS outer iterations (no tol stop after 2 or 3, which moved
    the eyes-closed reading more than a blink: docs/tracking.md), reported as converged without the
    not_converged warning; the cold fit keeps the caller's tol."""
    assert (warm_options(FitOptions()).tol, warm_options(FitOptions()).max_iterations) == (0.0, WARM_ITERATIONS)
    assert warm_options(FitOptions(max_iterations=2)).max_iterations == 2
    frame = np.zeros((1024, 1280, 3), dtype=np.uint8)
    det = FixedDetector(annotated_face.landmarks)
    fit, warm, _ = fit_tracked_frame(frame, det, model, FitOptions(), annotated_face.result, WarmStartGuard())
    r = fit.faces[0].result
    assert warm and r.diagnostics.iterations == WARM_ITERATIONS and r.options.tol == 0.0
    assert r.diagnostics.converged and "not_converged" not in [w.code for w in r.warnings]
    cold = fit_tracked_frame(frame, det, model, FitOptions(), None, WarmStartGuard())[0].faces[0].result
    assert cold.options.tol == FitOptions().tol


@pytest.mark.slow
@pytest.mark.parametrize("detector", ["dlib", "mediapipe"])
@pytest.mark.parametrize("clip", ["single_face", "WolfgangLanger_Pexels"])
def test_blinks_raise_eyes_closed(model, detector, clip):
    """The real clips of ../shared/videos tracked with the defaults: the eyes-closed reading (AUV6) rises
    on >= 90% of the blink frames (lid gap below half its median) against their neighbours, never late
    by more than a frame (measured: single_face 100% both, Wolfgang 94.0% dlib, 95.9% MediaPipe; with
    the warm fit's tol stop and warm settle frames 51.9% and 89.8%: docs/research/unit_semantics.md)."""
    pytest.importorskip("dlib" if detector == "dlib" else "mediapipe")
    from candidefit.evaluation.semantics import _clip_rows, clip_semantics
    from candidefit.photo.detectors import detector_scheme

    blinks = clip_semantics(_clip_rows(clip, detector, model), model, detector_scheme(detector))["blinks"]
    assert blinks["blink_frames"] >= 3 and blinks["raised_pct"] >= 90.0, blinks
    # never behind by more than a frame (measured: every lag 0 but Wolfgang/dlib's 2-frame blink at
    # 132-133, whose reading moves within its noise: -3, i.e. "ahead", which a causal fit cannot be)
    assert max(x for x in blinks["lags"] if x is not None) <= 1, blinks["lags"]


def test_warm_start_point_drops_the_camera_and_leaks_the_actions(annotated_face):
    r = annotated_face.result
    start = warm_start_point(r)
    assert start.camera is None
    np.testing.assert_array_equal(start.parameters.s, np.zeros_like(r.parameters.s))
    np.testing.assert_allclose(start.parameters.a, (1.0 - WARM_START_LEAK) * r.parameters.a)
    np.testing.assert_array_equal(warm_start_point(r, 1.0).parameters.a, np.zeros_like(r.parameters.a))


@pytest.mark.slow
def test_repeated_warm_starts_on_one_frame_do_not_drift(annotated_face, model):
    """The same landmarks 30 times with the shape fixed (a static video once settled): the leaky
    warm start with the camera re-estimated settles near the cold fit (a fixed point), instead
    of continuing the early-stopped descent frame after frame."""
    lm, shape = annotated_face.landmarks, annotated_face.result.parameters.s
    cold = fit_landmarks(lm, model=model, image_size=(1280, 1024), fixed_shape=shape)
    prev, pitches, norms = cold, [], []
    for _ in range(30):
        prev = fit_landmarks(lm, model=model, image_size=(1280, 1024), initial=warm_start_point(prev),
                             fixed_shape=shape)
        pitches.append(prev.pose.to_dict()["pitch"])
        norms.append(np.linalg.norm(prev.parameters.a))
    assert abs(pitches[-1] - cold.pose.to_dict()["pitch"]) < POSE_TOLERANCE_DEG
    assert abs(pitches[-1] - pitches[-10]) < 0.1  # settled, not still walking
    # the actions settle too: within a band (the tol stop may alternate between two points: measured
    # 0.4015 / 0.416 since the camera steps in the normalised frame) and without a trend
    assert np.ptp(norms[-12:]) < 0.05 * norms[-1]
    assert abs(np.mean(norms[-12:-6]) - np.mean(norms[-6:])) < 0.005 * norms[-1]


@pytest.mark.slow
def test_cli_track_no_warm_start(shared_dir, tmp_path):
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    import json

    from typer.testing import CliRunner

    from candidefit.cli.app import app

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    img = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    clip = shifted_clip(img, 4, tmp_path / "clip.avi")
    for flag, warm in (("--warm-start", 2), ("--no-warm-start", 0)):
        r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / flag), "--json", "--no-video", flag,
                                     "--settle-frames", "1"])
        assert r.exit_code == 0, r.output
        summary = json.loads(r.stdout)
        assert summary["frames"] == summary["frames_with_face"] == 4
        assert summary["frames_warm_started"] == warm and summary["warm_start_rejected"] == 0
        import csv

        with open(tmp_path / flag / "clip_track.csv", newline="") as fh:
            col = [row["warm_start"] for row in csv.DictReader(fh)]
        assert col == ["False", "False"] + ["True" if warm else "False"] * 2  # frame 1: the anchor, fixed shape
    # without --json the bar is drawn on stderr (the command's callback), counting to 4 of 4 (FORCE_COLOR: rich
    # takes the captured stderr for a terminal; a log file gets plain lines, tests/test_cli_ux.py)
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "bar"), "--no-video"],
                           env={"FORCE_COLOR": "1", "TERM": "xterm"})
    assert r.exit_code == 0, r.output
    assert "tracking" in r.stderr and "4/4" in r.stderr and "face in 4 of 4 frames" in r.stdout
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "bar"), "--no-video", "--no-progress"])
    assert r.exit_code == 0 and "tracking" not in r.stderr, r.stderr


def test_track_video_counts_and_marks_rejected_warm_starts(annotated_face, model, tmp_path, monkeypatch):
    """A guard that rejects frame 3's warm start (the second; frames 0 and 1 are cold: the shape
    fixed after one frame, then the anchor): that frame is fitted cold, its row says so, and the
    summary and the warnings count it."""
    pytest.importorskip("cv2")
    import candidefit.photo.tracking as tracking

    calls = []

    class _RejectSecond(WarmStartGuard):
        def rejection(self, face):
            calls.append(1)
            return "fit error" if len(calls) == 2 else None

    monkeypatch.setattr(tracking, "WarmStartGuard", _RejectSecond)
    frames = [np.zeros((1024, 1280, 3), np.uint8) + k for k in range(5)]
    clip = write_video(frames, tmp_path / "clip.avi")
    res = track_video(clip, FixedDetector(annotated_face.landmarks), tmp_path / "out", model=model,
                      track=TrackOptions(write_video=False, settle_frames=1, smooth=0.5))
    assert [r["warm_start"] for r in res.rows] == [False, False, True, False, True]
    assert res.warm_start_rejected == [(3, "fit error")]
    s = res.summary()
    manifest = json.loads(Path(res.files["json"]).read_text())
    assert s["smooth"] == manifest["smooth"] == 0.5  # recorded like detect_every
    # the summary's keys are the manifest's (docs/formats.md): outputs, not files
    assert s["outputs"] == res.files and "files" not in s and set(s) | {"video"} == set(manifest)
    # the library records how it tracked (not only the CLI): a detector without a name by its class
    assert {k: manifest[k] for k in ("detector", "scheme", "detect_scale", "identity", "settle_frames")} == \
        {"detector": "FixedDetector", "scheme": "ibug68", "detect_scale": None, "identity": None, "settle_frames": 1}
    assert (s["frames_warm_started"], s["warm_start_rejected"], s["warm_start_rejected_frames"]) == (2, 1, [3])
    assert s["options"] == FitOptions().validated().to_dict()  # how the frames were fitted
    assert json.loads(Path(res.files["json"]).read_text())["options"] == s["options"]
    assert any("warm start rejected on 1 of 5 frames (fit error)" in w for w in res.warnings)


def _timed_clip(path: Path, intervals_ms: list[int]) -> Path:
    """A clip of grey 1280x1024 frames whose presentation times step by ``intervals_ms`` (PyAV)."""
    av = pytest.importorskip("av")
    from fractions import Fraction

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = 1280, 1024, "yuv420p"
        stream.codec_context.time_base = stream.time_base = Fraction(1, 1000)
        for k, t in enumerate(np.concatenate([[0], np.cumsum(intervals_ms)])):
            frame = av.VideoFrame.from_ndarray(np.full((1024, 1280, 3), 40 + 10 * k, np.uint8), format="bgr24")
            frame.pts, frame.time_base = int(t), Fraction(1, 1000)
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))
    return path


def test_variable_frame_rate_video_warns_that_the_overlay_has_a_constant_rate(annotated_face, model, tmp_path):
    """Frame intervals of 33 then 66 ms: one warning (also in the manifest) that the overlay video
    runs at a constant rate; the table keeps the times. A constant-rate clip, or no overlay: none."""
    pytest.importorskip("cv2")
    det = FixedDetector(annotated_face.landmarks)
    vfr = _timed_clip(tmp_path / "vfr.mp4", [33] * 3 + [66] * 3)
    res = track_video(vfr, det, tmp_path / "out", model=model, track=TrackOptions(settle_frames=1))
    assert [r["time_s"] for r in res.rows] == pytest.approx([0, 0.033, 0.066, 0.099, 0.165, 0.231, 0.297])
    warned = [w for w in res.warnings if "variable frame rate" in w]
    assert warned == [f"{vfr}: the frame intervals vary from 33.0 to 66.0 ms (a variable frame rate): the overlay "
                      f"video is written at the container's constant {_declared_fps(vfr):.3g} fps (the frames' mean "
                      "rate is 20.2 fps), so it does not keep their times; the table's time_s does"]
    assert json.loads(Path(res.files["json"]).read_text())["warnings"] == res.warnings
    no_video = track_video(vfr, det, tmp_path / "nv", model=model, track=TrackOptions(write_video=False))
    cfr = track_video(_timed_clip(tmp_path / "cfr.mp4", [33] * 6), det, tmp_path / "cfr", model=model)
    assert not [w for w in no_video.warnings + cfr.warnings if "variable frame rate" in w]


def _declared_fps(video: Path) -> float:
    from candidefit.photo.imaging import iter_video_frames

    frames = iter_video_frames(video)
    frames.close()
    return frames.fps


@pytest.mark.parametrize("identity, settle, why", [
    (None, 5, ""), ("auto", 2, " (auto: 2 keyframes among the first 6)")])
def test_a_shape_never_fixed_is_a_warning_in_the_manifest(annotated_face, model, tmp_path, identity, settle, why):
    """Fewer frames with a face than the shape pools (the median's ``settle_frames``; ``auto``'s
    3 x ``settle_frames``, docs/guide.md): the shape stays null and one warning says so, also
    for the default median; none once the shape is fixed."""
    pytest.importorskip("cv2")
    clip = write_video([np.zeros((1024, 1280, 3), np.uint8) + k for k in range(4)], tmp_path / "clip.avi")
    res = track_video(clip, FixedDetector(annotated_face.landmarks), tmp_path / "out", model=model,
                      track=TrackOptions(write_video=False, settle_frames=settle, identity=identity))
    needed = 3 * settle if why else settle
    message = (f"{clip}: the shape was never fixed: 4 frames with a face, {needed} needed{why}; each frame kept its "
               "own shape")
    doc = json.loads(Path(res.files["json"]).read_text())
    assert res.shape is None and doc["shape"] is None and res.warnings == doc["warnings"] == [message]
    res = track_video(clip, FixedDetector(annotated_face.landmarks), tmp_path / "fixed", model=model,
                      track=TrackOptions(write_video=False, settle_frames=4))
    assert res.shape is not None and res.warnings == []


def test_progress_callback_counts_every_frame_without_rich(annotated_face, model, tmp_path, monkeypatch):
    """``track_video(progress=...)``: called with 0 first, then once per frame, the counts
    monotone and ending at the frame count (or at ``max_frames``), the total the expected
    frames; the library draws nothing itself (it runs with rich unimportable)."""
    pytest.importorskip("cv2")
    import sys

    from candidefit.errors import InputError

    monkeypatch.setitem(sys.modules, "rich", None)  # `import rich` now raises ImportError
    clip = write_video([np.zeros((1024, 1280, 3), np.uint8) + k for k in range(6)], tmp_path / "clip.avi")
    det = FixedDetector(annotated_face.landmarks)
    for max_frames, n in ((None, 6), (4, 4)):
        calls: list[tuple[int, int | None]] = []
        res = track_video(clip, det, tmp_path / f"out{n}", model=model,
                          track=TrackOptions(write_video=False, max_frames=max_frames),
                          progress=lambda done, total, c=calls: c.append((done, total)))
        assert res.n_frames == n
        assert calls == [(k, n) for k in range(n + 1)]
    with pytest.raises(InputError, match="^progress must be a callable") as exc:
        track_video(clip, det, tmp_path / "bad", model=model, progress=True, track=TrackOptions(write_video=False))
    assert exc.value.param == "progress"
    assert not (tmp_path / "bad").exists()  # refused before anything is written
    with pytest.raises(InputError) as exc:
        track_video(clip, det, tmp_path / "bad", model=model, on_frame=3, track=TrackOptions(write_video=False))
    assert (exc.value.param, exc.value.message) == ("on_frame", "on_frame must be a callable on_frame(index, face) "
                                                                "or None, got 3")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(("fields", "param", "message"), [
    ({"min_score": "x"}, "min_score", "min_score must be a real number, got 'x'"),
    ({"min_score": float("nan")}, "min_score", "min_score must be a finite number, got nan"),
    ({"smooth": "x"}, "smooth", "smooth must be a real number, got 'x'"),
    ({"manifest": [1]}, "manifest", "manifest must be a dict of str keys or None, got [1]"),
    ({"name": "a/b"}, "name", "name must be a plain file name (no folder), got 'a/b'"),
    ({"name": "../x"}, "name", "name must be a plain file name (no folder), got '../x'"),
    ({"name": ""}, "name", "name must be a plain file name (no folder), got ''"),
    ({"name": 7}, "name", "name must be a plain file name (no folder), got 7"),
    ({"max_frames": 2.5}, "max_frames", "max_frames must be a whole number >= 1, got 2.5"),
    ({"max_frames": 0}, "max_frames", "max_frames must be a whole number >= 1, got 0"),
    ({"settle_frames": 2.5}, "settle_frames", "settle_frames must be a whole number >= 1, got 2.5"),
    ({"detect_every": "5"}, "detect_every", "detect_every must be a whole number >= 1, got '5'"),
    ({"detect_every": True}, "detect_every", "detect_every must be a whole number >= 1, got True"),
    ({"openface": "no"}, "openface", "openface must be True or False, got 'no'"),
    ({"write_video": 1}, "write_video", "write_video must be True or False, got 1"),
    ({"columns": [1]}, "columns", "columns must be long or short, got [1]"),
])
def test_track_options_checked_names_the_field(fields, param, message, tmp_path):
    """Every field of TrackOptions is checked for its type and range before anything is made."""
    with pytest.raises(InputError) as exc:
        TrackOptions(**fields).checked()
    assert (exc.value.param, exc.value.message) == (param, message)
    with pytest.raises(InputError):
        track_video(tmp_path / "v.avi", None, tmp_path / "o", track=TrackOptions(**fields))
    assert not (tmp_path / "o").exists()
    assert TrackOptions(name="clip 2", manifest={"k": 1}, max_frames=3, min_score=0).checked().name == "clip 2"


def test_cli_frame_bar_draws_the_counts_on_stderr(capsys, monkeypatch):
    """The command line's bar of track (cli.common.ProgressBar as cli.photo makes it), fed as
    track_video feeds it: drawn on stderr (a terminal: FORCE_COLOR) from the first call, stopped
    when its block ends, the last count shown."""
    from candidefit.cli.common import ProgressBar

    def _frame_bar():
        return ProgressBar("tracking", "frames", decimals=2)

    monkeypatch.setenv("FORCE_COLOR", "1")
    monkeypatch.setenv("TERM", "xterm")

    with _frame_bar() as bar:
        for k in range(4):
            bar(k, 3)
    out, err = capsys.readouterr()
    assert out == "" and "tracking" in err and "3/3" in err
    with _frame_bar():  # never called (no frame decoded): nothing drawn, nothing to stop
        pass
    assert capsys.readouterr() == ("", "")


class _SequenceDetector:
    """Finds, in the k-th image it is given, the k-th set of landmarks."""

    def __init__(self, landmarks_seq):
        self.seq = list(landmarks_seq)
        self.k = 0

    def detect(self, image):
        lm = self.seq[self.k]
        self.k += 1
        return [Detection(tuple(landmarks_box(lm)), lm, "ibug68", 1.0)]


def _track_landmarks(seq, model, image_size, old_warm_start=False):
    """The tracking loop of track_video on given landmarks (fit_tracked_frame, shape fixed after
    10 frames); ``old_warm_start``: the previous result itself as the start, unchecked.
    Returns per-frame (yaw, pitch, roll, largest vertex distance from the landmarks' centroid)
    and the guard's rejections."""
    det = _SequenceDetector(seq)
    frame = np.zeros((image_size[1], image_size[0], 3), np.uint8)
    guard, prev, shapes, fixed, out, rejected = WarmStartGuard(), None, [], None, [], 0
    for lm in seq:
        if old_warm_start:
            fit = fit_image(frame, det, model=model, start=FrameStart(initial=prev, fixed_shape=fixed))
        else:
            fit, _, reason = fit_tracked_frame(frame, det, model, FitOptions(), prev, guard,
                                               FrameStart(fixed_shape=fixed))
            rejected += reason is not None
            guard.record(fit.faces[0])
        prev = fit.faces[0].result
        if fixed is None:
            shapes.append(prev.parameters.s)
            if len(shapes) >= 10:
                fixed = np.median(shapes, axis=0)
        p = prev.pose.to_dict()
        reach = np.abs(prev.camera.project(prev.mesh.v_hat) - lm.mean(axis=0)).max()
        out.append([p["yaw"], p["pitch"], p["roll"], reach])
    return np.array(out), rejected


@pytest.mark.slow
def test_noisy_rolling_landmarks_do_not_run_away(shared_dir, model):
    """einstein.pts turned 1° per frame for 40 frames, 1 px of seeded noise: the former warm
    start (previous camera and parameters) drifted by 11° of pitch and its mesh grew to 6 times
    the cold fits' extent; now every frame stays within 3° of the cold fit."""
    lm0 = read_landmarks(shared_dir / "images" / "einstein.pts")
    c = lm0.mean(axis=0)
    rng = np.random.default_rng(0)
    seq = []
    for k in range(N_FRAMES):
        a = np.radians(float(k))
        R = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        seq.append((lm0 - c) @ R.T + c + rng.standard_normal(lm0.shape))
    size = (817, 1024)
    cold = [fit_landmarks(lm, model=model, image_size=size) for lm in seq[:10]]
    fixed = np.median([r.parameters.s for r in cold], axis=0)
    cold += [fit_landmarks(lm, model=model, image_size=size, fixed_shape=fixed) for lm in seq[10:]]
    C = np.array([[*(r.pose.to_dict()[k] for k in ("yaw", "pitch", "roll")),
                   np.abs(r.camera.project(r.mesh.v_hat) - lm.mean(axis=0)).max()]
                  for r, lm in zip(cold, seq, strict=True)])
    new, rejected = _track_landmarks(seq, model, size)
    assert np.abs(new[:, :3] - C[:, :3]).max() <= POSE_TOLERANCE_DEG
    assert new[:, 3].max() <= 1.2 * C[:, 3].max()
    assert rejected == 0
    old, _ = _track_landmarks(seq, model, size, old_warm_start=True)
    # the test can see a drift (3.9° since the camera steps in the normalised frame; 5.95° with the
    # eyelid units tied, issue 22; 11° before)
    assert np.abs(old[:, :3] - C[:, :3]).max() > POSE_TOLERANCE_DEG
    assert old[:, 3].max() > 2 * C[:, 3].max()  # its mesh grows: 2.4 times with the fold refit and the tied units


# --------------------------------------------------------------------------- detection every N frames


class _CountingBoxDetector(FixedDetector):
    """The same face in every image, by ``detect`` or by ``landmarks_in`` (both calls counted)."""

    def __init__(self, landmarks):
        super().__init__(landmarks)
        self.detected: list[int] = []
        self.placed = 0

    def detect(self, image):
        self.detected.append(self.placed + len(self.detected))  # the frame index
        return super().detect(image)

    def landmarks_in(self, image, box):
        self.placed += 1
        return Detection(tuple(box), self.landmarks, "ibug68", float("nan"))


def _textured_frames(n: int, jump_at: int | None = None) -> list:
    """``n`` equal frames of seeded noise (1280×1024), rolled 300 px from ``jump_at`` on."""
    base = np.random.default_rng(1).integers(0, 256, (1024, 1280, 3), dtype=np.uint8)
    return [base if jump_at is None or k < jump_at else np.roll(base, 300, axis=1) for k in range(n)]


def test_steady_face_is_detected_on_frames_0_n_2n_only(annotated_face, model, tmp_path):
    """detect_every=4 on a still face: the detector runs on frames 0, 4, 8 and nowhere else; the
    other frames place the landmarks in the box; the table and the summary say which were which."""
    pytest.importorskip("cv2")
    clip = write_video(_textured_frames(10), tmp_path / "still.avi")
    det = _CountingBoxDetector(annotated_face.landmarks)
    res = track_video(clip, det, tmp_path / "every4", model=model,
                      track=TrackOptions(write_video=False, detect_every=4, settle_frames=1))
    assert det.detected == [0, 4, 8] and det.placed == 7
    assert [r["detected"] for r in res.rows] == [1, 0, 0, 0, 1, 0, 0, 0, 1, 0]
    assert all(type(r["detected"]) is bool for r in res.rows)  # a bool, as face_found, shape_fixed, warm_start
    s = res.summary()
    assert (s["detect_every"], s["frames_detected"], s["redetected_frames"], s["frames_with_face"]) == (4, 3, [], 10)
    assert [r["warm_start"] for r in res.rows] == [False, False] + [True] * 8 and res.warm_start_rejected == []
    assert set(s["timing"]["seconds"]) == {"detection", "landmarks", "fit", "total"}
    assert s["timing"]["frames_per_second"]["total"] > 0
    # tracked frames: the box of their landmarks as the detection's sat around them, no score
    assert [r["box_x0"] for r in res.rows] == pytest.approx([res.rows[0]["box_x0"]] * 10, abs=1e-9)
    assert all(np.isnan(r["confidence"]) for r in res.rows if not r["detected"])
    # every frame the same landmarks: the poses are those of detect_every=1, which never tracks
    det1 = _CountingBoxDetector(annotated_face.landmarks)
    every1 = track_video(clip, det1, tmp_path / "every1", model=model,
                         track=TrackOptions(write_video=False, detect_every=1, settle_frames=1))
    assert det1.detected == list(range(10)) and det1.placed == 0
    assert every1.summary()["frames_detected"] == 10
    np.testing.assert_allclose(_poses(res), _poses(every1), atol=1e-9)
    # a detector that cannot place landmarks in a box detects every frame whatever detect_every says
    plain = track_video(clip, FixedDetector(annotated_face.landmarks), tmp_path / "plain", model=model,
                        track=TrackOptions(write_video=False, detect_every=4))
    assert plain.summary()["frames_detected"] == 10 and plain.summary()["detect_every"] == 1


def test_jumping_face_is_redetected_on_the_jump_frame(annotated_face, model, tmp_path):
    """The frame content jumps by 300 px at frame 5: the box from frame 4's landmarks no longer
    holds what it held, so frame 5 is detected at once (not at 30), then tracked again."""
    pytest.importorskip("cv2")
    clip = write_video(_textured_frames(9, jump_at=5), tmp_path / "jump.avi")
    det = _CountingBoxDetector(annotated_face.landmarks)
    res = track_video(clip, det, tmp_path / "out", model=model, track=TrackOptions(write_video=False, detect_every=30))
    assert det.detected == [0, 5]
    assert [r["detected"] for r in res.rows] == [1, 0, 0, 0, 0, 1, 0, 0, 0]
    assert res.redetected == [(5, "box content changed")]
    assert res.summary()["redetected_frames"] == [5]


def test_redetection_rule_lost_face_box_leaving_and_schedule(annotated_face):
    """RedetectionPolicy on its own: the schedule, a box leaving the frame, a fit error jump, a
    rejected warm start, a frame without a face; bad ``every`` refused naming the parameter."""
    pytest.importorskip("cv2")  # the box's content is compared with OpenCV
    image = np.random.default_rng(2).integers(0, 256, (1024, 1280, 3), dtype=np.uint8)
    policy = RedetectionPolicy(every=3)
    assert policy.tracking_box(0, image) == (None, None)  # no face yet: detect (on schedule)
    policy.record(0, image, annotated_face, detected=True)
    box, lost = policy.tracking_box(1, image)
    assert lost is None and box == pytest.approx(annotated_face.box)  # the detection's box again
    assert policy.tracking_box(3, image) == (None, None)  # 3 frames since the detection: due
    x1 = int(annotated_face.box[2])
    assert policy.tracking_box(1, image[:, : x1 - 5]) == (None, "box leaving the frame")
    assert policy.lost(annotated_face, None) is None
    r = annotated_face.result
    g = r.diagnostics
    worse = replace(r, diagnostics=replace(g, reprojection_rmse_px=g.reprojection_rmse_px * 3.0))
    assert policy.lost(replace(annotated_face, result=worse), None) == "fit error"
    assert policy.lost(annotated_face, "camera scale") == "warm start rejected"
    assert policy.lost(None, None) == "no face"
    policy.record(1, image, None, detected=False)  # no face: the next frame is detected
    assert policy.tracking_box(2, image) == (None, None)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(InputError, match="detect_every must be a whole number >= 1") as exc:
            RedetectionPolicy(every=bad)
        assert exc.value.param == "detect_every"
    assert RedetectionPolicy().every == DETECT_EVERY_DEFAULT


@pytest.mark.slow
def test_dlib_jump_is_redetected_and_tracks_like_per_frame_detection(shared_dir, model, tmp_path):
    """The real detector on image_0010 (480 px wide) jumping 100 px at frame 6: detected on frames
    0 and 6 only, the box follows the jump, and every pose is within 1° of detecting every frame."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    det = DlibDetector(upsample=0)
    img, box, _ = face_photo(shared_dir / "images", "image_0010.png", det)
    clip = jump_clip(img, 12, 6, tmp_path / "jump.avi")
    res = track_video(clip, det, tmp_path / "n30", model=model, track=TrackOptions(write_video=False, detect_every=30))
    every1 = track_video(clip, det, tmp_path / "n1", model=model, track=TrackOptions(write_video=False, detect_every=1))
    assert [r["detected"] for r in res.rows] == [1] + [0] * 5 + [1] + [0] * 5
    assert res.redetected == [(6, "box content changed")]
    assert res.warnings == every1.warnings == [  # a jump of 0.8 face widths: no overlap, maybe another person
        f"{clip}: the shape was never fixed: 6 frames with a face, 10 needed; each frame kept its own shape",
        "the tracked face was lost on frame 6: no face detected there overlaps its box, so another face is "
        "tracked from there, its shape settled anew"]
    assert res.n_found == every1.n_found == 12
    x0 = [r["box_x0"] for r in res.rows]
    assert x0[:6] == pytest.approx([box[0]] * 6, abs=1e-6) and x0[6:] == pytest.approx([box[0] + 100] * 6, abs=3)
    assert np.abs(_poses(res) - _poses(every1)).max() <= 1.0


@pytest.fixture(scope="module")
def tracked_every10(shared_dir, model, tmp_path_factory):
    """The known-motion videos of ``tracked`` (the same frames) tracked with detect_every=10:
    ``{(photo, motion): TrackResult}``."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    detector = DlibDetector(upsample=0)
    tmp = tmp_path_factory.mktemp("every10")
    return {(photo, motion): track_video(video, detector, tmp / "out", model=model,
                                         track=TrackOptions(write_video=False, detect_every=10))
            for photo, motion, video, _, _ in known_motion_videos(shared_dir / "images", detector, tmp)}


@pytest.mark.slow
@pytest.mark.parametrize("photo", PHOTOS)
@pytest.mark.parametrize("motion", MOTIONS)
def test_detect_every_10_tracks_like_per_frame_detection(tracked, tracked_every10, photo, motion):
    """detect_every=10 on the known-motion videos: detected on frames 0, 10, 20, 30 only; the pose
    on average within 1.1° of per-frame detection (per angle; at most 4.5° on a frame), and no
    farther from the truth (a still photo moved in 2D: constant yaw and pitch) than per-frame
    detection is, give or take 1°. The per-frame detections themselves jitter: dlib's landmarks
    are whole pixels and one pixel moves the pitch by up to a degree (docs/tracking.md)."""
    every1, res = tracked[photo, motion][0], tracked_every10[photo, motion]
    assert [r["detected"] for r in res.rows] == ([1] + [0] * 9) * 4
    assert res.redetected == [] and res.warm_start_rejected == [] and res.n_found == N_FRAMES
    diff = np.abs(_poses(res) - _poses(every1))
    assert np.all(diff.mean(axis=0) <= 1.1) and diff.max() <= 4.5, (diff.mean(axis=0), diff.max(axis=0))
    spread = [np.abs(p[:, :2] - np.median(p[:, :2], axis=0)).max(axis=0) for p in (_poses(every1), _poses(res))]
    assert np.all(spread[1] <= spread[0] + 1.0), spread
    if motion == "static":  # the box holds still: the very landmarks of per-frame detection
        assert diff.max() == 0.0


@pytest.mark.slow
def test_cli_track_detect_every(shared_dir, tmp_path):
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    import csv
    import json

    from typer.testing import CliRunner

    from candidefit.cli.app import app

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    clip = shifted_clip(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), 5, tmp_path / "c.avi")
    for flag, detected in (([], 1), (["--detect-every", "2"], 3), (["--detect-every", "1"], 5)):
        out = tmp_path / f"o{detected}"
        r = CliRunner().invoke(app, ["track", str(clip), "-o", str(out), "--json", "--no-video", *flag])
        assert r.exit_code == 0, r.output
        summary = json.loads(r.stdout)
        assert (summary["frames_with_face"], summary["frames_detected"]) == (5, detected)
        assert summary["detect_every"] == (int(flag[1]) if flag else DETECT_EVERY_DEFAULT)  # the CLI's default
        with open(out / "c_track.csv", newline="") as fh:
            assert sum(row["detected"] == "True" for row in csv.DictReader(fh)) == detected
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "bad"), "--detect-every", "0"])
    assert r.exit_code == 2 and "Invalid value for '--detect-every'" in r.stderr, r.stderr


def test_cli_track_identity_needing_more_frames_than_tracked_warns(shared_dir, tmp_path):
    """``--identity frames:20 --max-frames 3``: exit 0, one warning line (the shape never fixed),
    and the manifest records identity, settle_frames, detect_scale and detect_every."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    import json

    from typer.testing import CliRunner

    from candidefit.cli.app import app

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    clip = shifted_clip(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), 3, tmp_path / "c.avi")
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(tmp_path / "o"), "--no-video", "--no-progress",
                                 "--identity", "frames:20", "--detect-every", "4"])
    assert r.exit_code == 0, r.output
    message = f"{clip}: the shape was never fixed: 3 frames with a face, 20 needed; each frame kept its own shape"
    assert r.stderr.splitlines() == [f"candidefit: warning: {message}"]
    doc = json.loads((tmp_path / "o" / "c_track.json").read_text())
    assert (doc["identity"], doc["settle_frames"], doc["detect_scale"], doc["detect_every"]) == ("joint", 20,
                                                                                                 "auto", 4)
    assert doc["smooth"] is None  # no --smooth
    assert doc["shape"] is None and doc["warnings"] == [message]
    from candidefit import __version__

    assert doc["candidefit_version"] == __version__ and next(iter(doc)) == "candidefit_version"  # what made it, first
    # docs/formats.md's "Track manifest" names every key of the manifest
    text = (Path(__file__).parents[1] / "docs" / "formats.md").read_text(encoding="utf-8")
    section = text[text.index("### Track manifest"):text.index("## OpenFace CSV")]
    named = set(re.findall(r"`(\w+)`", section)) | {"warm_start_rejected_frames"}  # its (`_frames`)
    assert "`warm_start_rejected`(`_frames`)" in section and set(doc) <= named, set(doc) - named


# --------------------------------------------------------------------------- two faces: the tracked one kept


class _TwoFaceDetector(FixedDetector):
    """Frame 0 (the first call): the face alone; from frame 1 on also a face 1.2 times as large,
    500 px to the left (listed first); from frame ``lost_at`` on only that other face."""

    def __init__(self, landmarks, lost_at: int | None = None):
        super().__init__(landmarks)
        centre = self.landmarks.mean(axis=0)
        self.other = (self.landmarks - centre) * 1.2 + centre - [500.0, 0.0]
        self.lost_at, self.calls = lost_at, 0

    def detect(self, image):
        k, self.calls = self.calls, self.calls + 1
        one, other = super().detect(image)[0], Detection(tuple(landmarks_box(self.other)), self.other, "ibug68", 1.0)
        return [one] if k == 0 else [other] if self.lost_at is not None and k >= self.lost_at else [other, one]


def test_redetection_keeps_the_tracked_face_not_the_largest(annotated_face, model, tmp_path):
    """Every frame detected (a detector without landmarks_in), a larger face beside the tracked one
    from frame 1 on: every frame keeps the first frame's face (the largest then), no warning; the
    larger face would be the pick without the tracked box."""
    pytest.importorskip("cv2")
    from candidefit.photo.detect import select_faces

    clip = write_video(_textured_frames(6), tmp_path / "two.avi")
    det = _TwoFaceDetector(annotated_face.landmarks)
    res = track_video(clip, det, tmp_path / "out", model=model, track=TrackOptions(write_video=False, settle_frames=2))
    assert det.calls == 6 and res.summary()["frames_detected"] == 6 and res.warnings == []
    assert [r["box_x0"] for r in res.rows] == pytest.approx([annotated_face.box[0]] * 6)
    assert [r["shape_fixed"] for r in res.rows] == [False, False, True, True, True, True]
    dets = det.detect(None)
    assert select_faces(dets)[0] is dets[0] and select_faces(dets, near=annotated_face.box)[0] is dets[1]


@pytest.mark.parametrize("given", [False, True])
def test_tracked_face_gone_another_taken_with_one_warning(annotated_face, model, tmp_path, given):
    """From frame 3 only the other face (no overlap with the tracked box): one warning naming frame 3;
    the shape is settled anew from the other face's frames (frames 3, 4 unfixed) and frame 3 is fitted
    cold; an identity shape given is kept."""
    pytest.importorskip("cv2")
    clip = write_video(_textured_frames(7), tmp_path / "gone.avi")
    det = _TwoFaceDetector(annotated_face.landmarks, lost_at=3)
    identity = np.full(model.n_shape_units, 0.01) if given else None
    res = track_video(clip, det, tmp_path / "out", model=model,
                      track=TrackOptions(write_video=False, settle_frames=2, identity=identity))
    kept = "with the given identity's shape" if given else "its shape settled anew"
    assert res.warnings == ["the tracked face was lost on frame 3: no face detected there overlaps its box, so "
                            f"another face is tracked from there, {kept}"]
    assert res.summary()["face_changed_frames"] == [3]  # the rows of each face: before 3, from 3 on (trial 5)
    x_other = float(landmarks_box(det.other)[0])
    assert [r["box_x0"] for r in res.rows] == pytest.approx([annotated_face.box[0]] * 3 + [x_other] * 4)
    fixed = [True] * 7 if given else [False, False, True, False, False, True, True]
    assert [r["shape_fixed"] for r in res.rows] == fixed
    assert res.rows[3]["warm_start"] is False and res.rows[2]["warm_start"] is given  # re-anchored on frame 3
    if not given:
        other = [np.array([r[c] for c in res.rows[0] if c.startswith("shape:")]) for r in res.rows[3:5]]
        np.testing.assert_allclose(res.shape, np.median(other, axis=0), atol=1e-12)


@pytest.mark.slow
def test_dlib_face_beside_its_growing_mirror_stays_tracked(shared_dir, model, tmp_path):
    """image_0010 (480 px wide) beside its mirror, the mirror growing from 0.8 to 1.3 times its size:
    with detect_every=2 every frame's box stays on the left face (the mirror, the largest face by the
    last frame, is not taken), no warning."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector, select_faces

    det = DlibDetector(upsample=0)
    img, box, centre = face_photo(shared_dir / "images", "image_0010.png", det)
    w = img.shape[1]
    mirror_centre = (w - 1 - centre[0], centre[1])
    frames = [np.hstack([img, cv2.warpAffine(img[:, ::-1], cv2.getRotationMatrix2D(mirror_centre, 0.0, s),
                                             (w, img.shape[0]), borderMode=cv2.BORDER_REFLECT)])
              for s in np.linspace(0.8, 1.3, 8)]
    assert select_faces(det.detect(frames[0]))[0].box[0] < w and select_faces(det.detect(frames[-1]))[0].box[0] > w
    res = track_video(write_video(frames, tmp_path / "mirror.avi"), det, tmp_path / "out", model=model,
                      track=TrackOptions(write_video=False, detect_every=2))
    assert res.n_found == 8 and res.warnings == [f"{tmp_path / 'mirror.avi'}: the shape was never fixed: 8 frames "
                                                 "with a face, 10 needed; each frame kept its own shape"]
    assert all(r["box_x1"] < w for r in res.rows), [r["box_x0"] for r in res.rows]
    assert res.summary()["frames_detected"] >= 4


@pytest.mark.slow
def test_face_sliding_out_of_the_frame_warns_at_the_edge(shared_dir, model, tmp_path):
    """image_0010 (480 px wide) moved right 10 px a frame (black behind it) until dlib loses it:
    face_at_edge on exactly the frames whose brow and eye points reach the border (7, 8, 9; frame 9's
    yaw is more than 5° off), none before (the jaw alone clipped from frame 4 on)."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    det = DlibDetector(upsample=0)
    img, _, _ = face_photo(shared_dir / "images", "image_0010.png", det)
    frames = []
    for k in range(12):
        s = 100 + 10 * k
        frames.append(np.zeros_like(img))
        frames[-1][:, s:] = img[:, :img.shape[1] - s]
    res = track_video(write_video(frames, tmp_path / "slide.avi"), det, tmp_path / "out", model=model,
                      track=TrackOptions(write_video=False, detect_every=1))
    assert [r["frame"] for r in res.rows if "face_at_edge" in r["warnings"]] == [7, 8, 9]
    assert [r["face_found"] for r in res.rows] == [True] * 10 + [False] * 2
    assert res.summary()["frame_warnings"]["face_at_edge"] == [7, 8, 9]
    yaw = [r["yaw_deg"] for r in res.rows[:10]]
    assert abs(yaw[9] - np.median(yaw[:7])) > 5.0 > np.ptp(yaw[:9])
