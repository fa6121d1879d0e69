"""MediaPipe Face Mesh: the schemes mediapipe468/478, the detector, --detector, live input, bench video.

The scheme tests need nothing beyond the core; the detector tests skip without the extra
``candidefit[mediapipe]`` (and OpenCV), with the reason.
"""

from __future__ import annotations

import builtins
import json

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.schemes import get_scheme, ibug68, mediapipe468, mediapipe478, shared_vertex_points
from candidefit.fit.subsets import split_parameters

EYEBALL = set(range(67, 75))
#: MediaPipe's FACEMESH_FACE_OVAL (mediapipe.solutions.face_mesh_connections).
FACE_OVAL = {10, 21, 54, 58, 67, 93, 103, 109, 127, 132, 136, 148, 149, 150, 152, 162, 172, 176, 234, 251, 284,
             288, 297, 323, 332, 338, 356, 361, 365, 377, 378, 379, 389, 397, 400, 454}
PHOTOS = ("biden.jpg", "einstein.jpg", "image_0010.png", "obama.jpg")


# --------------------------------------------------------------------------- the schemes (core only)


def test_mediapipe478_table_counts_and_uniqueness(model):
    s = get_scheme("mediapipe478", model)
    assert (s.name, s.n_points, len(s)) == ("mediapipe478", 478, 85)
    assert len(set(s.point_indices.tolist())) == len(s) and len(set(s.vertex_indices.tolist())) == len(s)
    assert set(s.vertex_indices.tolist()) <= set(np.asarray(model.used_vertices).tolist())
    iris = s.point_indices >= 468
    assert iris.sum() == 2 and set(s.vertex_indices[iris].tolist()) <= EYEBALL  # only iris points see the eyeballs
    assert not (set(s.vertex_indices[~iris].tolist()) & EYEBALL)
    assert s.contour.sum() == 7 and set(s.point_indices[s.contour].tolist()) <= FACE_OVAL
    assert s.vertex_of(152) == 10 and s.vertex_of(1) == 5 and s.vertex_of(33) == 53  # chin, nose tip, eye corner


def test_mediapipe468_is_478_without_the_irises():
    full, base = mediapipe478(), mediapipe468()
    keep = full.point_indices < 468
    assert base.n_points == 468 and len(base) == 83
    np.testing.assert_array_equal(base.point_indices, full.point_indices[keep])
    np.testing.assert_array_equal(base.vertex_indices, full.vertex_indices[keep])
    assert get_scheme("mediapipe") == full and full != base


def test_estimable_units_per_scheme(model):
    """Targets: all 65 action and 14 shape units with the irises; the 8 gaze/pupil FAPs need them."""
    def counts(name):
        s = get_scheme(name, model)
        a = split_parameters(model.A, s.vertex_indices, model.animation_unit_names, 0.3, True)
        sh = split_parameters(model.S, s.vertex_indices, model.shape_unit_names, 0.3, True)
        return len(a.estimable), len(sh.estimable), a

    assert counts("mediapipe478")[:2] == (65, 14)
    n_a, n_s, a = counts("mediapipe468")
    assert (n_a, n_s) == (57, 14)
    missing = [model.animation_unit_names[k] for k in a.non_estimable]
    assert len(missing) == 8 and all("eyeball" in n or "pupil" in n for n in missing)
    assert counts("ibug68")[:2] == (52, 13)


def test_ibug_equivalent_points():
    pi, pm = shared_vertex_points(ibug68(), mediapipe478())
    assert len(pi) == 48
    pairs = dict(zip(pi.tolist(), pm.tolist(), strict=True))
    assert pairs[36] == 33 and pairs[45] == 263 and pairs[48] == 61 and pairs[54] == 291 and pairs[8] == 152


def test_missing_extra_names_it(monkeypatch):
    real_import = builtins.__import__

    def no_mediapipe(name, *args, **kwargs):
        if name.startswith("mediapipe"):
            raise ImportError("No module named 'mediapipe'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mediapipe)
    from candidefit.photo.mediapipe import import_mediapipe

    with pytest.raises(InputError, match=r"pip install 'candidefit\[mediapipe\]'") as err:
        import_mediapipe()
    assert "\n" not in str(err.value)


def test_make_detector_bad_settings():
    from candidefit.photo.detectors import detector_scheme, make_detector

    with pytest.raises(InputError, match="detector must be one of dlib, mediapipe"):
        make_detector("openface")
    with pytest.raises(InputError, match="settings of the dlib detector"):
        make_detector("mediapipe", upsample=1)
    assert detector_scheme("mediapipe") == "mediapipe478" and detector_scheme("dlib") == "ibug68"


# --------------------------------------------------------------------------- the detector (the extra)


@pytest.fixture(scope="module")
def mp_detector():
    pytest.importorskip("cv2")
    pytest.importorskip("mediapipe", reason="the extra candidefit[mediapipe] is not installed")
    from candidefit.photo.mediapipe import MediaPipeDetector

    with MediaPipeDetector() as det:
        yield det


@pytest.fixture(scope="module")
def clip(shared_dir, tmp_path_factory, mp_detector):
    """12 frames of 320x240 of obama.jpg's face moving (docs/scripts/make_face_clip.py's motion)."""
    import cv2

    from candidefit.photo.imaging import VideoOverlayWriter, read_image

    photo = read_image(shared_dir / "images" / "obama.jpg")
    base = cv2.resize(photo[0:450, 190:790], (320, 240), interpolation=cv2.INTER_AREA)
    path = tmp_path_factory.mktemp("clip") / "face.avi"
    with VideoOverlayWriter(path, fps=10) as w:
        for k in range(12):
            w.write(np.roll(base, 2 * k, axis=1))
    return path


def test_a_face_on_every_shared_photo(shared_dir, mp_detector, model):
    """Every photo: one face, 478 points in the image, a score in [0, 1], the fit unfolded (e_flip 0);
    on the two annotated photos the iBUG-equivalent points lie within 12% of the eye distance of
    the annotation (einstein's 90-pixel face is found on a crop)."""
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.imaging import read_image
    from candidefit.photo.pipeline import fit_image

    pi, pm = shared_vertex_points(ibug68(), mediapipe478())
    for name in PHOTOS:
        img = read_image(shared_dir / "images" / name)
        dets = mp_detector.detect(img)
        assert len(dets) >= 1, name
        d = dets[0]
        assert d.scheme == "mediapipe478" and d.landmarks.shape == (478, 2) and 0.0 < d.confidence <= 1.0
        assert np.all(d.landmarks[:, 0] > -1) and np.all(d.landmarks[:, 0] < img.shape[1])
        pts = shared_dir / "images" / name.replace(".jpg", ".pts").replace(".png", ".pts")
        if pts.is_file():
            ann = read_landmarks(pts, n_points=68)
            iod = np.linalg.norm(ann[36] - ann[45])
            err = np.linalg.norm(d.landmarks[pm] - ann[pi], axis=1) / iod
            assert np.median(err) < 0.12, (name, np.median(err))
        fit = fit_image(img, mp_detector, model=model)
        assert fit.faces[0].scheme.name == "mediapipe478" and fit.faces[0].result.diagnostics.e_flip == 0, name


def test_grey_bgra_and_bad_images(shared_dir, mp_detector):
    import cv2

    from candidefit.photo.imaging import read_image

    img = read_image(shared_dir / "images" / "obama.jpg")
    assert len(mp_detector.detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))) == 1
    assert len(mp_detector.detect(cv2.cvtColor(img, cv2.COLOR_BGR2BGRA))) == 1
    assert mp_detector.detect(np.full((50, 70, 3), 127, np.uint8)) == []
    with pytest.raises(InputError, match="uint8"):
        mp_detector.detect(img.astype(float))
    with pytest.raises(InputError, match="HxWx3"):
        mp_detector.detect(np.zeros((10, 10, 2), np.uint8))


def test_tracking_run_fits_every_frame(clip, tmp_path, model):
    from candidefit.photo.mediapipe import MediaPipeDetector
    from candidefit.photo.rows import table_columns
    from candidefit.photo.tracking import TrackOptions, track_video

    with MediaPipeDetector(tracking=True) as det:
        res = track_video(clip, det, tmp_path, model=model, track=TrackOptions(write_video=False))
    assert res.n_frames == 12 and res.n_found == 12 and res.detect_every == 1
    units = [c for c in table_columns(model) if c.startswith("animation:")]
    assert len(units) == 65 and all(set(units) <= set(r) for r in res.rows)
    assert all(r["face_found"] for r in res.rows)
    # confidence: the full-range detector's score on every tracked frame, not a constant threshold
    scores = [r["confidence"] for r in res.rows]
    assert all(0.5 < c <= 1.0 for c in scores) and len(set(scores)) >= 6, scores
    # this small (320x240) clip's cold first frame folds one triangle (measured); the warm-started rest none
    assert sum(r["e_flip"] for r in res.rows) <= 1 and all(r["e_flip"] == 0 for r in res.rows[1:])
    assert (tmp_path / "face_track.csv").is_file()


def test_cli_track_source_prints_every_frame_and_json_names_detector(clip, tmp_path):
    from tests.test_cli_photo import Run

    r = Run(["track", "--source", clip, "--detector", "mediapipe", "-o", tmp_path, "--no-video"])
    assert r.code == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("frame ")]
    assert len(lines) == 12 and all("yaw/pitch/roll" in ln for ln in lines)
    r = Run(["track", clip, "--detector", "mediapipe", "-o", tmp_path, "--no-video", "--json", "--max-frames", 3])
    d = json.loads(r.stdout)
    assert (d["detector"], d["scheme"], d["frames"], d["frames_with_face"]) == ("mediapipe", "mediapipe478", 3, 3)


def test_cli_source_that_cannot_be_opened(tmp_path):
    pytest.importorskip("cv2")
    from tests.test_cli_photo import Run

    r = Run(["track", "--source", tmp_path / "nothing.mp4", "-o", tmp_path, "--no-video"])
    assert r.code == 2 and len(r.error_lines) == 1 and "cannot open" in r.error_lines[0]
    r = Run(["track", "-o", tmp_path])
    assert r.code == 2 and "--source" in r.error_lines[0]


def test_cli_no_face_says_so_without_dlib_hints(mp_detector, tmp_path):
    cv2 = pytest.importorskip("cv2")
    from tests.test_cli_photo import Run

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((240, 320, 3), 128, np.uint8))
    r = Run(["fit", blank, "--detector", "mediapipe"])
    assert r.code == 2 and len(r.error_lines) == 1 and "no face found" in r.error_lines[0]
    assert "--upsample" not in r.error_lines[0] and "--cnn" not in r.error_lines[0]


def test_cli_fit_json_names_detector_and_scheme(shared_dir, mp_detector, tmp_path):
    from tests.test_cli_photo import Run

    r = Run(["fit", shared_dir / "images" / "obama.jpg", "--detector", "mediapipe", "--json", "-o", tmp_path])
    d = json.loads(r.stdout)
    assert r.code == 0 and d["detector"] == "mediapipe" and d["scheme"] == "mediapipe478"
    assert len(d["faces"][0]["all_landmarks"]) == 478 and (tmp_path / "obama.json").is_file()


def test_bench_video_reports_every_stage(clip, model):
    from candidefit.evaluation.bench import run_video_benchmark

    out = run_video_benchmark(model, clip, "mediapipe", max_frames=6)
    assert out["frames"] == 6 and out["frames_with_face"] == 6 and out["frame_size"] == [320, 240]
    assert set(out["seconds"]) == {"decode", "detection", "landmarks", "fit", "rest", "total"}
    assert out["seconds"]["landmarks"] > 0 and out["seconds"]["fit"] > 0
    assert out["frames_per_second"]["total"] == pytest.approx(6 / out["seconds"]["total"])


def test_compare_detectors_on_an_annotated_photo(shared_dir, mp_detector, model, tmp_path):
    from candidefit.evaluation.detectors import compare_detectors

    for name in ("image_0010.png", "image_0010.pts"):
        (tmp_path / name).symlink_to(shared_dir / "images" / name)
    out = compare_detectors(tmp_path, model, ("mediapipe",))
    (row,) = out["rows"]
    assert (row["image"], row["detector"], row["scheme"], row["faces"], row["e_flip"]) == \
        ("image_0010.png", "mediapipe", "mediapipe478", 1, 0)
    assert row["landmark_error"]["points"] == 48 and row["landmark_error"]["median"] < 0.06
    assert row["landmarks_s"] > 0 and row["fit_s"] > 0


def test_evaluate_detector_needs_real_data(capsys):
    from candidefit.cli.app import main

    assert main(["evaluate", "synthetic", "--trials", "2", "--detector", "mediapipe", "--no-sweeps"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No such option: --detector" in err  # an option of 'evaluate real' only


def test_a_source_that_stops_keeps_the_track_so_far(clip, tmp_path, model):
    """A camera unplugged mid-run: the frames end with one warning, the track of those before is written."""
    from candidefit.photo.imaging import iter_video_frames
    from candidefit.photo.live import source_frames
    from candidefit.photo.mediapipe import MediaPipeDetector
    from candidefit.photo.tracking import TrackOptions, track_video

    class Camera:  # delivers 4 frames of the clip, then fails like an unplugged device
        def __init__(self):
            self.frames = [f for _, _, f in iter_video_frames(clip)][:5]
            self.released = False

        def read(self):
            return (True, self.frames.pop(0)) if self.frames else (False, None)

        def release(self):
            self.released = True

    cam = Camera()
    first = cam.read()[1]
    source = source_frames(cam, "0", first, 30.0, None)
    with MediaPipeDetector(tracking=True) as det:
        res = track_video("camera0", det, tmp_path, model=model, frames=source, track=TrackOptions(write_video=False))
    assert res.complete and res.n_frames == 5 and res.n_found == 5 and cam.released
    assert any("stopped delivering frames after 5" in w for w in res.warnings)
    assert (tmp_path / "camera0_track.csv").read_text().count("\n") == 6  # header + 5 rows


def test_cli_fit_leaks_no_native_log_line(shared_dir, mp_detector, tmp_path):
    """MediaPipe's TensorFlow Lite start-up line (``W0000 ... inference_feedback_manager.cc``),
    written by its threads a moment after a graph's first run, never reaches stderr: 3 runs of the
    real executable, each with only our own lines on stderr."""
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("candidefit")
    if not exe.is_file():
        pytest.skip("the candidefit executable is not installed")
    for k in range(3):
        res = subprocess.run([str(exe), "fit", str(shared_dir / "images" / "obama.jpg"), "--detector", "mediapipe",
                              "-o", str(tmp_path / str(k))], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        assert "W0000" not in res.stderr and "inference_feedback_manager" not in res.stderr, res.stderr
        assert (tmp_path / str(k) / "obama.json").is_file()
    # a clip whose first frames have no face: the mesh's first face logs "NORM_RECT without
    # IMAGE_DIMENSIONS" (landmark_projection_calculator.cc) on fd 2, silenced as well
    import cv2

    img = cv2.resize(cv2.imread(str(shared_dir / "images" / "obama.jpg")), (320, 400))
    clip = tmp_path / "gap.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 400))
    for k in range(5):
        writer.write(img if k >= 3 else np.zeros_like(img))
    writer.release()
    res = subprocess.run([str(exe), "track", str(clip), "--detector", "mediapipe", "--no-video", "-o",
                          str(tmp_path / "t")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "W0000" not in res.stderr and "NORM_RECT" not in res.stderr, res.stderr
