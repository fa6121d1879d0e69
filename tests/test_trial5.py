"""Defects a fifth new-user trial (a video and expression researcher) found: each test failed
before its fix."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.photo.openface import with_video_neutral


def test_a_clip_that_smiles_most_of_the_time_reads_its_smiles_and_parted_lips(model):
    """The video's zero of each AU is a low percentile of its frames (25th), not the median: a
    person smiling with the lips apart on 6 of 10 frames reads AU12 and AU25 present on those 6
    (the median took the smile for neutral and read 0 on every frame)."""
    neutral = np.zeros(model.n_animation_units)
    smile = neutral.copy()
    smile[model.animation_unit_index("FAP59")] = smile[model.animation_unit_index("FAP60")] = 0.05  # corners up
    smile[model.animation_unit_index("AUV11")] = 0.6  # jaw drop: the lips apart
    actions = [neutral] * 4 + [smile] * 6
    out = with_video_neutral(model, [{"success": 1}] * 10, actions)
    assert [r["AU12_c"] for r in out] == [0] * 4 + [1] * 6
    assert [r["AU25_c"] for r in out] == [0] * 4 + [1] * 6
    assert all(r["AU12_r"] == 0.0 and r["AU25_r"] == 0.0 for r in out[:4])


def test_a_face_moving_steadily_is_tracked_ahead_not_redetected_on_every_frame(shared_dir, model, tmp_path):
    """A face panning by about a tenth of its box per frame: the box's content at the last box
    correlates too little, at the box moved on as it last moved it matches, so the face is
    tracked there (trial 5: 84 of 90 frames re-detected, 6.5 frames/s), its poses as steady as
    detecting every frame."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import TrackOptions, track_video
    from videos import write_video

    det = DlibDetector(upsample=0)
    photo = cv2.imread(str(shared_dir / "images" / "obama.jpg"))
    scale = min(200 / photo.shape[1], 250 / photo.shape[0])
    small = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)  # a face box ~50 px
    frames = []
    for k in range(16):  # 5 px a frame on a flat grey ground (trial 5's clip)
        frame = np.full((480, 640, 3), 90, np.uint8)
        frame[115:115 + small.shape[0], 5 * k:5 * k + small.shape[1]] = small
        frames.append(frame)
    clip = write_video(frames, tmp_path / "pan.avi")
    res = track_video(clip, det, tmp_path / "n30", model=model, track=TrackOptions(write_video=False, detect_every=30))
    every1 = track_video(clip, det, tmp_path / "n1", model=model, track=TrackOptions(write_video=False, detect_every=1))
    assert res.n_found == every1.n_found == 16
    assert sum(r["detected"] for r in res.rows) <= 3, [r["detected"] for r in res.rows]
    yaw = np.array([[r["yaw_deg"] for r in t.rows] for t in (res, every1)])  # the face does not turn
    assert np.std(yaw[0]) <= np.std(yaw[1]) + 0.3, yaw.std(axis=1)  # a ~50 px face: both jitter by about 1°


def test_view_output_is_a_folder_or_an_html_name(shared_dir, model, model_path, tmp_path, capsys):
    """``view -o FOLDER`` writes FOLDER/SOURCE.html, a missing FOLDER (a name without a suffix) made
    (trial 9: ``-o new/sub/``); ``-o NAME.png`` is refused, exit 2, and writes nothing (trial 5:
    ``-o myview`` wrote an extension-less HTML file)."""
    from candidefit.cli.app import main
    from view_inputs import write_result

    src = write_result(shared_dir, model, tmp_path)
    folder = tmp_path / "pages"
    folder.mkdir()
    assert main(["view", str(src), "-o", str(folder), "--model", str(model_path)]) == 0
    assert [p.name for p in folder.iterdir()] == ["einstein.html"]
    assert "(1 frame" in capsys.readouterr().out
    assert main(["view", str(src), "-o", str(tmp_path / "new" / "sub"), "--model", str(model_path)]) == 0
    assert [p.name for p in (tmp_path / "new" / "sub").iterdir()] == ["einstein.html"]
    assert main(["view", str(src), "-o", str(tmp_path / "page.png"), "--model", str(model_path)]) == 2
    assert "give a name ending in .html" in capsys.readouterr().err
    assert not (tmp_path / "page.png").exists()


def test_smoothed_actions_carry_smoothed_standard_errors(shared_dir, model, tmp_path):
    """``--smooth α``: a unit's ``_se`` is its SEs smoothed as its values are (the SD of a weighted
    mean is at most the weighted mean of the SDs, whatever the frames' correlation); trial 5: the
    values were smoothed and the SEs were each frame's own."""
    pytest.importorskip("cv2")
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.detect import landmarks_box
    from candidefit.photo.rows import se_columns
    from candidefit.photo.tracking import TrackOptions, track_video
    from videos import write_video

    base = read_landmarks(shared_dir / "images" / "image_0010.pts")

    class Jittered:  # the landmarks moved by noise seeded by the frame's grey level
        def detect(self, image):
            from candidefit.photo.detect import Detection

            lm = base + np.random.default_rng(int(image[0, 0, 0])).normal(0, 2.0, base.shape)
            return [Detection(tuple(landmarks_box(lm)), lm, "ibug68", 1.0)]

    clip = write_video([np.zeros((1024, 1280, 3), np.uint8) + 40 * k for k in range(5)], tmp_path / "clip.avi")
    units = se_columns(model)[model.n_shape_units:]

    def table(smooth):
        res = track_video(clip, Jittered(), tmp_path / f"out{smooth}", model=model,
                          track=TrackOptions(write_video=False, settle_frames=1, smooth=smooth))
        return np.array([[r[c] for c in units] for r in res.rows]), np.array([r["animation:" + n]
                        for r in res.rows for n in model.animation_unit_names]).reshape(5, -1)

    (se, a), (se_s, a_s) = table(None), table(0.5)
    ema, ema_a = se[0].copy(), a[0].copy()
    for t in range(1, 5):
        ema = np.where(np.isnan(ema), se[t], 0.5 * se[t] + 0.5 * ema)
        ema_a = 0.5 * a[t] + 0.5 * ema_a
        np.testing.assert_allclose(a_s[t], ema_a, atol=1e-9)  # the fits are the same: only smoothed
        np.testing.assert_allclose(se_s[t], ema, atol=1e-9, equal_nan=True)
    assert np.nanmax(np.abs(se_s[1:] - se[1:])) > 1e-4  # the frames' SEs differ: the smoothing shows
