"""Tests of the detection scale of candidefit.photo.detect (``detect_scale``, ``detect_sized``,
:func:`~candidefit.photo.detect.pyramid_levels`) and its use by the tracker's re-detection."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.photo.detect import PYRAMID_STEP, Detection, pyramid_levels

# ----------------------------------------------------------------------------- the rule (no dlib)


@pytest.mark.parametrize("side, levels", [
    (480, 0), (960, 0), (1024, 0), (1137, 0),  # every shared photo but the 1280 px and 2204 px ones
    (1152, 1),  # 960 x 1.2: exactly one level down
    (1280, 1), (1920, 3), (2204, 4), (7300, 11),
])
def test_pyramid_levels_from_the_image_size(side, levels):
    """A photo is scanned as far down as keeps faces of 1/24 of its longer side (40 px / (5/6)^m
    <= side / 24)."""
    assert pyramid_levels(side) == levels
    assert 40.0 / PYRAMID_STEP ** levels <= side / 24 + 1e-9 or levels == 0
    assert 40.0 / PYRAMID_STEP ** (levels + 1) > side / 24


@pytest.mark.parametrize("face, levels", [
    (50.0, 0), (100.0, 0), (119.9, 0), (120.0, 1), (144.0, 2), (321.0, 6), (600.0, 9),
])
def test_pyramid_levels_from_the_face_size(face, levels):
    """Given the face's size, the scan keeps it at 100 px or more, whatever the image size."""
    assert pyramid_levels(10_000, face) == levels
    assert pyramid_levels(640, face) == levels
    assert face * PYRAMID_STEP ** levels >= 100.0 - 1e-9 or levels == 0
    assert face * PYRAMID_STEP ** (levels + 1) < 100.0


def test_pyramid_levels_degenerate_inputs():
    assert pyramid_levels(0) == 0
    assert pyramid_levels(1280, float("nan")) == 0
    assert pyramid_levels(1280, 0.0) == 0


class _Recorder:
    """A detector recording how it was called (the pipeline's detection call site)."""

    def __init__(self, sized: bool):
        self.calls: list = []
        if sized:
            self.detect_sized = lambda image, face_size: self._found(("sized", face_size))

    def _found(self, call):
        self.calls.append(call)
        pts = np.array(_IBUG_FACE)
        return [Detection(box=(0, 0, 200, 200), landmarks=pts, confidence=1.0)]

    def detect(self, image):
        return self._found(("full", None))


#: 68 plausible iBUG points (a face about 120 px wide) for the fake detector.
_IBUG_FACE = None


@pytest.fixture(scope="module", autouse=True)
def _face_points(shared_dir):
    from candidefit.io.landmarks import read_landmarks

    global _IBUG_FACE
    _IBUG_FACE = read_landmarks(shared_dir / "images" / "einstein.pts", n_points=68)


@pytest.mark.parametrize("sized", [True, False], ids=["sized detector", "plain detector"])
def test_fit_image_passes_the_face_size_to_a_sized_detector(sized):
    from candidefit.photo.pipeline import FrameStart, fit_image

    img = np.zeros((800, 700, 3), np.uint8)
    det = _Recorder(sized)
    fit_image(img, det, start=FrameStart(face_size=150.0))
    fit_image(img, det)
    assert det.calls == ([("sized", 150.0), ("full", None)] if sized else [("full", None), ("full", None)])


def test_redetection_policy_face_size():
    """The re-detection scans for the size of the last face's box; none after a frame without one."""
    from dataclasses import replace

    pytest.importorskip("cv2", reason="the re-detection policy compares frames with OpenCV")

    from candidefit.photo.pipeline import fit_image
    from candidefit.photo.warmstart import RedetectionPolicy

    policy = RedetectionPolicy(30)
    assert policy.face_size is None
    face = fit_image(None, landmarks=np.asarray(_IBUG_FACE), image_size=(600, 600)).faces[0]
    face = replace(face, box=(100.0, 80.0, 340.0, 330.0))
    img = np.full((600, 600, 3), 90, np.uint8)
    policy.record(0, img, face, detected=True)
    assert policy.face_size == 240.0
    policy.record(1, img, None, detected=False)
    assert policy.face_size is None


# ----------------------------------------------------------------------------- dlib


@pytest.fixture(scope="module")
def dlib_images(shared_dir):
    pytest.importorskip("dlib")
    cv2 = pytest.importorskip("cv2")
    return {name: cv2.imread(str(shared_dir / "images" / name)) for name in ("obama.jpg", "einstein.jpg")}


def test_detect_scale_values():
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    scales = (1, "1", 0.95, 0.9, 0.5, 0.25)
    levels = {s: DlibDetector(detect_scale=s)._skipped_levels((1024, 1280, 3), None) for s in scales}
    assert levels == {1: 0, "1": 0, 0.95: 0, 0.9: 1, 0.5: 4, 0.25: 8}  # the nearest power of 5/6
    auto = DlibDetector()
    assert auto.detect_scale == "auto" and auto._skipped_levels((1024, 1280, 3), None) == 1
    assert auto._skipped_levels((1024, 1280, 3), 321.0) == 6
    assert auto._skipped_levels((4000, 3000), 50.0) == 0  # a small face in a large image: full scale
    # an explicit upsampling or the CNN: 'auto' is full scale (the user chose the face sizes)
    assert DlibDetector(upsample=1)._skipped_levels((2000, 3000, 3), None) == 0
    assert "detect_scale='auto'" in repr(auto)
    for bad in (0, -0.5, 1.5, "big", float("nan"), True, None):
        with pytest.raises(InputError, match="detect_scale must be 'auto' or a number in \\(0, 1\\]") as e:
            DlibDetector(detect_scale=bad)
        assert e.value.param == "detect_scale"
    with pytest.raises(InputError, match="face_size") as e:
        auto.detect_sized(np.zeros((100, 100, 3), np.uint8), -3.0)
    assert e.value.param == "face_size"


@pytest.mark.slow
def test_downscaled_scan_of_a_large_photo_matches_the_full_scan(dlib_images):
    """obama.jpg enlarged 1.6x (1456 x 1819 px: 3 pyramid levels down by the image size, 7 by
    its face's size): the face is found with its box within 3 px of the full-scale scan's, its
    score within 0.05, and the landmarks (placed at full resolution) close."""
    import cv2

    from candidefit.photo.detect import DlibDetector

    img = cv2.resize(dlib_images["obama.jpg"], None, fx=1.6, fy=1.6, interpolation=cv2.INTER_CUBIC)
    full = DlibDetector(detect_scale=1).detect(img)
    auto_det = DlibDetector()
    assert auto_det._skipped_levels(img.shape, None) == 3
    auto = auto_det.detect(img)
    width = full[0].box[2] - full[0].box[0]
    assert auto_det._skipped_levels(img.shape, width) == 7
    sized = auto_det.detect_sized(img, width)
    assert len(full) == len(auto) == len(sized) == 1
    for d in (auto[0], sized[0]):
        assert np.abs(np.subtract(d.box, full[0].box)).max() <= 3.0
        assert abs(d.confidence - full[0].confidence) < 0.1 * full[0].confidence
        assert np.abs(d.landmarks - full[0].landmarks).mean() < 2.0


@pytest.mark.slow
def test_a_downscaled_scan_that_finds_nothing_falls_back_to_full_scale(dlib_images):
    """einstein.jpg at scale 0.4 (5 levels down): its 86 px and 52 px faces are too small for the
    downscaled scan, so the full-scale scan runs and finds both, exactly as at scale 1."""
    from candidefit.photo.detect import DlibDetector

    img = dlib_images["einstein.jpg"]
    low = DlibDetector(detect_scale=0.4)
    assert low._skipped_levels(img.shape, None) == 5
    assert low._scans(low_rgb := _rgb(img), (0, 1), 5)[0][0].shape == (0, 4)
    assert not any(len(s) for _, s in low._scans(low_rgb, (0, 1), 5))
    got, ref = low.detect(img), DlibDetector(detect_scale=1).detect(img)
    assert [d.box for d in got] == [d.box for d in ref] and len(got) == 2
    assert all(np.array_equal(a.landmarks, b.landmarks) for a, b in zip(got, ref, strict=True))


def _rgb(img):
    from candidefit.photo.detect import _to_rgb

    return _to_rgb(img)


def test_make_detector_detect_scale():
    pytest.importorskip("dlib")
    from candidefit.photo.detectors import make_detector

    assert make_detector("dlib", detect_scale="0.5").detect_scale == 0.5
    with pytest.raises(InputError, match="detect_scale is a setting of the dlib detector") as e:
        make_detector("mediapipe", detect_scale=0.5)
    assert e.value.param == "detect_scale"


def test_cli_bad_detect_scale_names_the_flag(tmp_path):
    pytest.importorskip("dlib")
    import typer
    from typer.testing import CliRunner

    from candidefit.cli.common import cli_message
    from candidefit.cli.photo import track

    app = typer.Typer(pretty_exceptions_enable=False)
    app.command()(track)
    res = CliRunner().invoke(app, [str(tmp_path / "clip.avi"), "--detect-scale", "2", "-o", str(tmp_path / "out")])
    assert isinstance(res.exception, InputError)
    assert cli_message(res.exception) == "--detect-scale must be 'auto' or a number in (0, 1], got '2'"


def test_bench_video_detect_scale_is_passed_to_the_detector(tmp_path, monkeypatch, capsys):
    """``bench video FILE --detect-scale 0.5`` makes the detector with that scale (as track
    does), before any frame is read; a bad value is one line naming the flag (exit 2), also for
    a video that does not exist (checked first); without the video subcommand the flag is refused."""
    pytest.importorskip("dlib")
    from candidefit.cli.app import main
    from candidefit.photo import detectors

    made: list[dict] = []

    class Made(Exception):
        pass

    def spy(name, **kw):
        made.append({"name": name, **kw})
        raise Made

    monkeypatch.setattr(detectors, "make_detector", spy)
    with pytest.raises(Made):
        main(["bench", "video", str(tmp_path / "none.mp4"), "--detector", "dlib", "--detect-scale", "0.5"])
    assert made == [{"name": "dlib", "tracking": True, "detect_scale": "0.5"}]
    monkeypatch.undo()

    gone = str(tmp_path / "none.mp4")
    for args, message in (
            (["video", gone, "--detector", "dlib", "--detect-scale", "2"],
             "--detect-scale must be 'auto' or a number in (0, 1], got '2'"),
            (["video", gone, "--detector", "mediapipe", "--detect-scale", "0.5"], "--detect-scale is a setting"),
            (["--detect-scale", "0.5"], "No such option: --detect-scale")):
        rc = main(["bench", *args])
        err = capsys.readouterr().err
        assert rc == 2 and message in err and err.count("\n") == 1, err
