"""Real-use defects fixed together: tracking's back-off while no face is found (RedetectionPolicy),
the OpenFace rows only when asked, the camera saying whether it has a focal length, batch's
error text as the CLI names the options, a landmark file without --image-size, OpenFace's
landmark CSV."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from candidefit.fit.fitting import fit_landmarks
from candidefit.io.landmarks import read_landmarks
from candidefit.photo.detect import Detection, landmarks_box
from candidefit.photo.pipeline import FaceFit
from candidefit.photo.tracking import TrackOptions, track_video
from candidefit.photo.warmstart import LOST_SCANS, RedetectionPolicy, lost_gap


@pytest.fixture(scope="module")
def ibug(shared_dir):
    """image_0010's 68 annotated landmarks (a 1280×1024 photo)."""
    return read_landmarks(shared_dir / "images" / "image_0010.pts")


class _FaceWhenBright:
    """A face (given landmarks) in bright frames only; ``detect`` calls recorded by frame."""

    def __init__(self, landmarks):
        self.landmarks = np.asarray(landmarks, dtype=float)
        self.scanned: list[int] = []
        self.frame = -1  # set by the test's on_frame: the frame being fitted is the next one

    def detect(self, image):
        self.scanned.append(self.frame + 1)
        if image.mean() < 20:
            return []
        return [Detection(tuple(landmarks_box(self.landmarks)), self.landmarks, "ibug68", 1.0)]

    def landmarks_in(self, image, box):
        return Detection(tuple(box), self.landmarks, "ibug68", float("nan"))


def _clip(path: Path, dark: int, bright: int, fps: float = 30.0) -> Path:
    """``dark`` black frames then ``bright`` frames of seeded noise (1280×1024), MJPG at ``fps``."""
    import cv2

    noise = np.random.default_rng(1).integers(0, 256, (1024, 1280, 3), dtype=np.uint8)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (1280, 1024))
    for k in range(dark + bright):
        vw.write(noise if k >= dark else np.zeros_like(noise))
    vw.release()
    return path


def _track(clip: Path, det: _FaceWhenBright, out: Path, model, every: int = 30):
    def seen(index, face):
        det.frame = index
    return track_video(clip, det, out, model=model, on_frame=seen,
                       track=TrackOptions(write_video=False, detect_every=every, settle_frames=1))


def test_faceless_frames_back_off_to_every_8th_and_the_rows_say_not_scanned(ibug, model, tmp_path):
    """30 faceless frames at 30 fps, then a face: scanned on frames 0-3, then gaps 2, 4, 8, 8 (the
    cap: 8 frames, 0.25 s); the face entering at frame 30 is found at 33 (3 frames late); the
    frames not looked at have face_found and detected False and are counted in the summary."""
    pytest.importorskip("cv2")
    clip = _clip(tmp_path / "late.avi", 30, 10)
    det = _FaceWhenBright(ibug)
    res = _track(clip, det, tmp_path / "out", model)
    assert det.scanned == [0, 1, 2, 3, 5, 9, 17, 25, 33]
    first = next(r["frame"] for r in res.rows if r["face_found"])
    assert first == 33 and res.n_found == 7
    skipped = [r["frame"] for r in res.rows if not r["face_found"] and not r["detected"]]
    assert skipped == [k for k in range(33) if k not in det.scanned]
    assert res.n_not_scanned == 25 and res.summary()["frames_not_scanned"] == 25
    assert res.summary()["frames_detected"] == 9
    with open(tmp_path / "out" / "late_track.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == res.columns  # the column schema is the same
    assert sum(r["face_found"] == "False" and r["detected"] == "False" for r in rows) == 25
    # detect_every=1 scans every frame also while no face is found
    det1 = _FaceWhenBright(ibug)
    every1 = _track(clip, det1, tmp_path / "every1", model, every=1)
    assert det1.scanned == list(range(40)) and every1.n_found == 10 and every1.n_not_scanned == 0


def test_lost_gap_and_the_backoff_resets_when_a_face_is_found(ibug, model):
    """The widest gap is 8 frames, 0.25 s at the frame rate and never more than detect_every; a
    face found starts the count again (the next loss is scanned on every frame for LOST_SCANS)."""
    pytest.importorskip("cv2")  # the box content (a grey patch of the frame)
    assert [lost_gap(30, fps) for fps in (60.0, 30.0, 24.0, 10.0, 2.0, 0.0, None)] == [8, 8, 6, 2, 1, 8, 8]
    assert lost_gap(3, 30.0) == 3 and lost_gap(1, None) == 1
    image = np.zeros((1024, 1280, 3), np.uint8)
    policy = RedetectionPolicy(30, fps=30.0)
    face = fit_landmarks(ibug, model=model, image_size=(1280, 1024))
    found = FaceFit(face, ibug, "ibug68", tuple(float(v) for v in landmarks_box(ibug)), 1.0, {"fit": 0.0})

    def scanned(frames) -> list[int]:
        done = []
        for k in frames:
            if policy.scan_due(k):  # scanned, no face found
                done.append(k)
                policy.record(k, image, None, detected=True)
        return done

    assert scanned(range(20)) == [0, 1, 2, 3, 5, 9, 17]
    assert not policy.scan_due(24) and policy.scan_due(25)
    policy.record(25, image, found, detected=True)  # a face: the count starts again
    assert policy.scan_due(26)
    assert scanned(range(26, 40)) == [26, 27, 28, 29, 31, 35] and LOST_SCANS == 4


def test_openface_rows_only_when_asked(ibug, model, tmp_path, monkeypatch):
    """Without openface no OpenFace row is built (openface_row never called, openface_table
    empty, no CSV); with it one row per frame."""
    pytest.importorskip("cv2")
    import candidefit.photo.tracking as tracking

    calls: list[int] = []
    real = tracking.openface_row
    monkeypatch.setattr(tracking, "openface_row", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    clip = _clip(tmp_path / "c.avi", 0, 4)
    plain = _track(clip, _FaceWhenBright(ibug), tmp_path / "plain", model)
    assert calls == [] and plain.openface_table == [] and "openface" not in plain.files
    assert not (tmp_path / "plain" / "c_track.openface.csv").exists()
    asked = track_video(clip, _FaceWhenBright(ibug), tmp_path / "of", model=model,
                        track=TrackOptions(write_video=False, settle_frames=1, openface=True))
    assert calls == [0, 1, 2, 3] and [r["frame"] for r in asked.openface_table] == [1, 2, 3, 4]
    assert (tmp_path / "of" / "c_track.openface.csv").is_file()


def test_focal_checks_ask_the_camera_whether_it_uses_a_focal_length():
    """focal_checks has no type switch: a camera saying ``uses_focal_length`` gets no "does not use
    it" note, whatever its class; the three cameras say it (the pinhole only)."""
    from candidefit.fit.checks import focal_checks
    from candidefit.geometry.cameras import CAMERAS, WeakPerspectiveCamera

    assert {k: c.uses_focal_length for k, c in CAMERAS.items()} == {"weak": False, "pinhole": True,
                                                                   "projective": False}

    class _FocalWeak(WeakPerspectiveCamera):
        uses_focal_length = True

    cam = WeakPerspectiveCamera(np.zeros(3), 1.0, np.zeros(2))
    lm = np.zeros((2, 2))
    (weak,) = focal_checks(1e12, cam, (640, 480), lm)
    assert weak.message.endswith("; the weak camera does not use it (camera='pinhole' does)"), weak.message
    mine = _FocalWeak(np.zeros(3), 1.0, np.zeros(2))
    (used,) = focal_checks(1e12, mine, (640, 480), lm)
    assert used.message.endswith("give focal_length in pixels, or none to estimate it"), used.message


def _batch(capsys, *args) -> tuple[int, str]:
    """``candidefit batch ARGS --no-progress`` in this process: the exit status and stderr."""
    from candidefit.cli.app import main

    rc = main(["batch", *map(str, args), "--no-progress"])
    return rc, capsys.readouterr().err


def test_batch_landmark_file_inside_a_folder_input_without_image_size_names_it(in_process, shared_dir, tmp_path,
                                                                               capsys):
    """``batch DIR DIR/a.pts`` without --image-size: a.pts is not dropped as "fitted once, as the
    folder's" (the folder skips it): its own error names --image-size; with a photo to fit, a.pts
    is an error row; with --image-size it is fitted once, as the folder's."""
    folder = tmp_path / "DIR"
    folder.mkdir()
    (folder / "a.pts").write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    why = "no photo of the same name beside the landmark file, and no image size given"
    rc, err = _batch(capsys, folder, folder / "a.pts", "-o", tmp_path / "out")
    assert rc == 2 and "also in the folder input" not in err, err
    assert err.rstrip().endswith(f"; {folder / 'a.pts'}: {why} (--image-size)"), err
    photo = tmp_path / "p.png"
    photo.write_bytes((shared_dir / "images" / "image_0010.png").read_bytes())
    rc, err = _batch(capsys, photo, folder, folder / "a.pts", "-o", tmp_path / "mixed")
    assert rc == 1 and f"candidefit: error: {folder / 'a.pts'}: {why} (--image-size)\n" in err, err
    import candidefit.batch

    df = candidefit.batch.read(tmp_path / "mixed")
    assert df.loc[df.source == str(folder / "a.pts"), "error"].tolist() == [f"{folder / 'a.pts'}: {why} (image_size)"]
    in_process.clear()
    rc, err = _batch(capsys, folder, folder / "a.pts", "-o", tmp_path / "sized", "--image-size", 817, 1000)
    assert rc == 0 and len(in_process) == 1, err
    assert f"{folder / 'a.pts'}: also in the folder input {folder.resolve()}; fitted once, as the folder's" in err


def test_batch_error_column_speaks_the_library_and_batch_md_says_why(in_process, shared_dir, tmp_path, capsys):
    """The stored ``error`` names ``image_size`` where stderr and ``--json``'s ``failed`` name
    ``--image-size`` (the CLI maps its own lines, :func:`cli_message`); docs/batch.md says why."""
    import json

    import candidefit.batch

    lone = tmp_path / "b.pts"
    lone.write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    photo = tmp_path / "p.png"
    photo.write_bytes((shared_dir / "images" / "image_0010.png").read_bytes())
    from candidefit.cli.app import main

    rc = main(["batch", str(photo), str(lone), "-o", str(tmp_path / "out"), "--no-progress", "--json"])
    out = capsys.readouterr()
    (stored,) = candidefit.batch.read(tmp_path / "out").error.dropna().tolist()
    assert rc == 1 and stored.endswith("(image_size)")
    assert json.loads(out.out)["failed"] == [stored.replace("(image_size)", "(--image-size)")]
    assert f"candidefit: error: {stored.replace('(image_size)', '(--image-size)')}" in out.err
    doc = (Path(__file__).parents[1] / "docs" / "batch.md").read_text(encoding="utf-8")
    assert "the library's text (`image_size`; the CLI's lines say `--image-size`)" in doc


def test_openface_landmark_csv_reads_back_its_points(ibug, model, tmp_path, capsys):
    """A one-row OpenFace CSV (as ``fit --openface`` writes it: ``x_0 … x_67, y_0 … y_67`` among its
    714-or-fewer columns, ``", "`` between fields) is a landmark file: its 68 points, in order; the
    3D ``X_0 …`` columns are not taken; several rows, a failed row or unpaired columns: one error
    naming the file and line."""
    from candidefit.errors import InputError
    from candidefit.photo.outputs import openface_text
    from candidefit.photo.pipeline import fit_image

    fit = fit_image(None, landmarks=ibug, image_size=(1280, 1024), model=model)
    text = openface_text(fit, model)
    path = tmp_path / "face.openface.csv"
    path.write_text(text, encoding="utf-8")
    np.testing.assert_allclose(read_landmarks(path), ibug, atol=0.051)  # OpenFace's 1 decimal
    header, row = text.splitlines()
    names = header.split(", ")
    assert names.index("x_0") > 5 and len(read_landmarks(path, n_points=68)) == 68
    three_d = tmp_path / "3d.csv"  # OpenFace's 3D model points first: ignored
    three_d.write_text(", ".join(["X_0", "Y_0", *names]) + "\n" + ", ".join(["9", "9", *row.split(", ")]) + "\n")
    np.testing.assert_allclose(read_landmarks(three_d), read_landmarks(path))
    bad = {"rows.csv": (text + row + "\n", r":3: 2 rows of x_0 … y_67: a landmark file holds one face \(keep one "
                                           r"row\)"),
           "failed.csv": (header + "\n" + row.replace(", 1, ", ", 0, ", 1) + "\n",
                          r":2: success is 0: OpenFace found no face"),
           "gap.csv": (header.replace(", y_67", "") + "\n" + row.rsplit(", ", 1)[0] + "\n",
                       r":1: landmark CSV header: the x_K and y_K .* point 67 breaks it")}
    for name, (content, message) in bad.items():
        (tmp_path / name).write_text(content, encoding="utf-8")
        with pytest.raises(InputError, match=message) as exc:
            read_landmarks(tmp_path / name)
        assert name in str(exc.value)
