"""Defects a ninth new-user trial (blinks, expressions and the head pose from real clips, read
back with pandas) found: each test failed before its fix."""

from __future__ import annotations

import pytest

from candidefit.errors import InputError


def test_identity_with_share_shape_false_is_refused():
    """``identity`` holds one shape for the whole video; ``share_shape=False`` fixes none (trial 9: the
    library ran and recorded an identity never used, or ignored share_shape=False)."""
    from candidefit.photo.tracking import TrackOptions

    for identity in ("auto", "joint", [0.0] * 14):
        with pytest.raises(InputError) as err:
            TrackOptions(identity=identity, share_shape=False).checked()
        assert err.value.param == "identity" and "share_shape=False fixes none" in err.value.message
    assert TrackOptions(identity="auto").checked().identity == "auto"


def test_detect_every_unused_by_a_detector_without_box_landmarks_warns(shared_dir, model, fast_detector, tmp_path):
    """A detector with no ``landmarks_in`` detects on every frame: a ``detect_every`` given is one
    warning naming it (trial 9: MediaPipe with --detect-every 10 was silent)."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from types import SimpleNamespace

    from candidefit.photo.tracking import TrackOptions, track_video
    from test_pipeline import make_clip

    clip = make_clip(shared_dir, tmp_path / "clip.avi", n=2)
    scan_only = SimpleNamespace(detect=fast_detector.detect, name="scan-only")  # no landmarks_in
    res = track_video(clip, scan_only, tmp_path / "a", model=model, track=TrackOptions(detect_every=10,
                                                                                      write_video=False))
    said = [w for w in res.warnings if w.startswith("detect_every")]
    assert said == ["detect_every 10 is not used: the detector scan-only places no landmarks in a known box, so "
                    "it detects on every frame"]
    res = track_video(clip, scan_only, tmp_path / "b", model=model, track=TrackOptions(write_video=False))
    assert not [w for w in res.warnings if w.startswith("detect_every")]  # the default: nothing to say


def test_an_interrupted_batch_says_what_it_kept(capsys):
    """Without --json an interrupted batch says what the folder holds and that the same command
    resumes (trial 9: only ``candidefit: interrupted``)."""
    from candidefit.batch.runner import BatchSummary
    from candidefit.cli.batch import _interrupted_line

    _interrupted_line(BatchSummary(output="out", units=12, faces=20, units_run=2))
    assert capsys.readouterr().err == ("batch: interrupted; 20 faces in out so far (this run: 2 of 12 units); "
                                       "the same command resumes\n")
