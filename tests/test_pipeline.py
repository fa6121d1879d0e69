"""Tests of candidefit.photo.pipeline on the shared photos: fits to annotations, dlib landmarks,
outputs (JSON, overlay, meshes), and video tracking on a tiny synthetic clip."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

cv2 = pytest.importorskip("cv2")

from candidefit.errors import InputError  # noqa: E402
from candidefit.io.landmarks import inter_ocular_distance, read_landmarks  # noqa: E402
from candidefit.io.mesh import read_mesh  # noqa: E402
from candidefit.photo.detect import box_iou, landmarks_box  # noqa: E402
from candidefit.photo.imaging import VideoOverlayWriter, read_image  # noqa: E402
from candidefit.photo.outputs import check_output_dir, write_outputs  # noqa: E402
from candidefit.photo.pipeline import FaceSearch, fit_image  # noqa: E402
from candidefit.photo.rows import table_columns  # noqa: E402
from candidefit.photo.tracking import TrackOptions, track_video  # noqa: E402
from candidefit.photo.warmstart import ExponentialSmoother  # noqa: E402

ANNOTATED = {"einstein": "einstein.jpg", "image_0010": "image_0010.png"}


@pytest.fixture(scope="module")
def detector():
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    return DlibDetector()


@pytest.fixture(scope="module")
def annotated_fits(shared_dir, model):
    """Fits of the annotated 68 points of einstein.jpg and image_0010.png (no detection)."""
    out = {}
    for stem, name in ANNOTATED.items():
        pts = shared_dir / "images" / f"{stem}.pts"
        out[stem] = (fit_image(shared_dir / "images" / name, landmarks=pts, model=model), read_landmarks(pts))
    return out


@pytest.fixture(scope="module")
def detected_fits(shared_dir, model, detector):
    """Every detected face of the two annotated photos, fitted (about 1 s per photo)."""
    return {stem: fit_image(shared_dir / "images" / name, detector, model=model, search=FaceSearch(all_faces=True))
            for stem, name in ANNOTATED.items()}


# --------------------------------------------------------------------------- the checks


@pytest.mark.parametrize("stem", list(ANNOTATED))
def test_fit_to_annotation_rms_under_5_percent_of_iod(annotated_fits, stem):
    fit, ref = annotated_fits[stem]
    assert len(fit.faces) == 1 and fit.faces[0].source == "landmarks"
    r = fit.faces[0].result
    rms = np.sqrt(np.mean(np.sum((r.mesh.projected_landmarks - r.mesh.landmarks) ** 2, axis=1)))
    assert rms == pytest.approx(r.diagnostics.reprojection_rmse_px)
    assert rms / inter_ocular_distance(ref) < 0.05


@pytest.mark.parametrize("stem", ["einstein", "image_0010"])
def test_fit_to_annotation_has_no_flipped_triangle(annotated_fits, stem):
    assert annotated_fits[stem][0].faces[0].result.diagnostics.e_flip == 0


@pytest.mark.parametrize("stem", list(ANNOTATED))
def test_dlib_landmarks_of_annotated_face_within_10_percent_of_iod(shared_dir, detected_fits, stem):
    ref = read_landmarks(shared_dir / "images" / f"{stem}.pts")
    fit = detected_fits[stem]
    iou = box_iou(np.array([f.box for f in fit.faces]), landmarks_box(ref))[:, 0]
    face = fit.faces[int(np.argmax(iou))]  # the annotated face, chosen by overlap
    assert iou.max() > 0.5
    err = np.linalg.norm(face.landmarks - ref, axis=1) / inter_ocular_distance(ref)
    assert err.mean() < 0.10
    # and the fit to the detected landmarks sits on them as well
    r = face.result
    assert r.diagnostics.reprojection_rmse_px / inter_ocular_distance(ref) < 0.05


def test_einstein_default_face_is_the_annotated_one(shared_dir, detected_fits, model, detector):
    ref = read_landmarks(shared_dir / "images" / "einstein.pts")
    assert detected_fits["einstein"].n_detected == 2
    default = fit_image(detected_fits["einstein"].image, detector, model=model, method="A6-WP")
    assert len(default.faces) == 1 and default.n_detected == 2
    assert box_iou(np.array(default.faces[0].box), landmarks_box(ref))[0, 0] > 0.5


# --------------------------------------------------------------------------- outputs


def test_write_outputs_files_and_json(tmp_path, detected_fits, model, shared_dir):
    fit = detected_fits["einstein"]
    d = write_outputs(fit, tmp_path, model=model)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["einstein.json", "einstein_face0.obj", "einstein_face0.ply", "einstein_face1.obj",
                     "einstein_face1.ply", "einstein_overlay.png"]  # and no temporary file left
    on_disk = json.loads((tmp_path / "einstein.json").read_text())
    assert on_disk == json.loads(json.dumps(d))
    assert on_disk["image_size"] == [817, 1024] and on_disk["n_detected"] == 2
    assert len(on_disk["faces"]) == 2
    for face, ff in zip(on_disk["faces"], fit.faces, strict=True):
        assert len(face["box"]) == 4 and face["confidence"] > 0
        assert set(face["timing"]) == {"detection", "landmarks", "fit"} and face["timing"]["fit"] > 0
        n_used = len(face["landmark_indices"])
        assert np.shape(face["landmarks"]) == np.shape(face["projected_landmarks"]) == (n_used, 2)
        assert np.shape(face["all_landmarks"]) == (68, 2)
        assert len(face["shape"]) == 14 and len(face["animation"]) == 65
        assert face["e_flip"] == ff.result.diagnostics.e_flip
    # meshes: every model vertex, in order, in the camera's frame with y up (outputs.mesh_frame)
    assert on_disk["outputs"]["mesh_frame"] == "y-up"
    for k, ff in enumerate(fit.faces):
        for ext in ("obj", "ply"):
            mesh = read_mesh(tmp_path / f"einstein_face{k}.{ext}")
            assert mesh.vertices.shape == (model.n_vertices, 3)
            np.testing.assert_allclose(mesh.vertices, ff.result.to_trimesh().vertices, rtol=1e-5, atol=1e-5)
            assert np.array_equal(mesh.faces, ff.result.to_trimesh().faces)
    # the overlay: the photo with drawing only around the faces
    over = read_image(tmp_path / "einstein_overlay.png")
    img = read_image(shared_dir / "images" / "einstein.jpg")
    assert over.shape == img.shape
    changed = np.any(over != img, axis=2)
    box = np.array(fit.faces[0].box)
    x0, y0, x1, y1 = (box + [-60, -60, 60, 60]).astype(int)
    inside = changed[y0:y1, x0:x1].sum()
    assert inside > 2000
    assert changed.sum() - inside < 0.5 * changed.sum()


def test_overlay_mesh_sits_on_the_face(detected_fits):
    """The fitted feature points land on the detected ones, and the projected mesh covers the face box."""
    for fit in detected_fits.values():
        face = fit.faces[0]
        r = face.result
        iod = inter_ocular_distance(face.landmarks)
        assert np.median(np.linalg.norm(r.mesh.projected_landmarks - r.mesh.landmarks, axis=1)) < 0.05 * iod
        pv = r.camera.project(r.mesh.v_hat)[np.unique(r.mesh.triangles)]
        x0, y0, x1, y1 = face.box
        centre = pv.mean(axis=0)
        assert x0 < centre[0] < x1 and y0 < centre[1] < y1
        assert 0.7 < np.ptp(pv[:, 0]) / (x1 - x0) < 2.0


def test_fit_image_landmarks_without_image(shared_dir, model, tmp_path):
    pts = shared_dir / "images" / "einstein.pts"
    fit = fit_image(None, landmarks=pts, image_size=(817, 1024), model=model, method="A6-WP")
    assert fit.image is None and fit.source is None and len(fit.faces) == 1
    d = write_outputs(fit, tmp_path, model=model)
    assert d["outputs"]["overlay"] is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["landmarks.json", "landmarks_face0.obj",
                                                          "landmarks_face0.ply"]


def test_fit_image_bad_input(tmp_path, model, shared_dir):
    (tmp_path / "notes.jpg").write_text("not a picture")
    with pytest.raises(InputError, match="notes.jpg"):
        fit_image(tmp_path / "notes.jpg", landmarks=shared_dir / "images" / "einstein.pts", model=model)
    with pytest.raises(InputError, match="detector"):
        fit_image(np.zeros((50, 50, 3), np.uint8), None, model=model)
    with pytest.raises(InputError, match="image_size"):
        fit_image(None, landmarks=shared_dir / "images" / "einstein.pts", model=model)
    with pytest.raises(InputError, match="49"):
        fit_image(None, landmarks=np.zeros((68, 2)), scheme="ibug49", image_size=(10, 10), model=model)
    with pytest.raises(InputError, match="unknown fit option"):
        fit_image(None, landmarks=np.zeros((68, 2)), image_size=(10, 10), model=model, bogus=1)


def test_no_face_gives_empty_faces(detector, model):
    fit = fit_image(np.full((120, 160, 3), 127, np.uint8), detector, model=model)
    assert fit.faces == () and fit.n_detected == 0 and fit.to_dict()["faces"] == []


def test_check_output_dir(tmp_path):
    assert check_output_dir(tmp_path / "a" / "b").is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="file"):
        check_output_dir(tmp_path / "file")
    with pytest.raises(InputError, match="cannot write"):
        check_output_dir(tmp_path / "file" / "sub")
    assert list((tmp_path / "a" / "b").iterdir()) == []


# --------------------------------------------------------------------------- tracking


def make_clip(shared_dir: Path, path: Path, n: int = 5, blank: int | None = None) -> Path:
    """A small clip: obama.jpg downscaled, shifted 4 px right per frame; frame ``blank`` is empty."""
    img = read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760]
    img = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    with VideoOverlayWriter(path, fps=10) as w:
        for k in range(n):
            frame = np.full_like(img, 127) if k == blank else np.roll(img, 4 * k, axis=1)
            w.write(frame)
    return path


@given(st.floats(0.05, 1.0), st.lists(st.floats(-5, 5), min_size=1, max_size=20))
@settings(max_examples=50, deadline=None)
def test_exponential_smoother(alpha, xs):
    sm = ExponentialSmoother(alpha)
    ys = [sm(np.array([x]))[0] for x in xs]
    assert ys[0] == xs[0]
    assert min(xs) - 1e-9 <= min(ys) and max(ys) <= max(xs) + 1e-9  # a convex combination
    if alpha == 1.0:
        assert ys == xs


def test_exponential_smoother_rejects_bad_alpha():
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="smooth"):
            ExponentialSmoother(bad)


def test_track_video_table_video_and_missing_face(shared_dir, tmp_path, detector, model):
    clip = make_clip(shared_dir, tmp_path / "clip.avi", n=5, blank=2)
    out = tmp_path / "out"
    res = track_video(clip, detector, out, model=model, method="A6-WP", track=TrackOptions(settle_frames=2, smooth=0.5))
    assert res.n_frames == 5 and res.n_found == 4
    assert [r["face_found"] for r in res.rows] == [True, True, False, True, True]
    assert [r["shape_fixed"] for r in res.rows] == [False, False, False, True, True]  # frame 2: no fit, no shape
    assert res.shape is not None and res.shape.shape == (14,)
    # the table on disk: one row per frame, every parameter by name
    with open(out / "clip_track.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5 and list(rows[0]) == table_columns(model)
    assert [r["face_found"] for r in rows] == ["True", "True", "False", "True", "True"]
    assert rows[2]["yaw_deg"] == "" and rows[2]["e_flip"] == ""
    assert [int(r["frame"]) for r in rows] == list(range(5))
    t = [float(r["time_s"]) for r in rows]
    np.testing.assert_allclose(t, np.arange(5) / 10.0, atol=1e-3)
    shapes = np.array([[float(r[f"shape:{n}"]) for n in model.shape_unit_names]
                       for r in rows if r["shape_fixed"] == "True" and r["face_found"] == "True"])
    np.testing.assert_allclose(shapes, np.broadcast_to(res.shape, shapes.shape))
    # the face moves 4 px right per frame: the fitted box follows
    x0 = np.array([float(r["box_x0"]) for r in rows if r["face_found"] == "True"])
    assert np.all(np.diff(x0) > 0)
    assert float(rows[0]["reprojection_rmse_px"]) < 10
    # the overlay video: every frame, the drawn ones differ from the input
    from candidefit.photo.imaging import iter_video_frames

    frames = [f for _, _, f in iter_video_frames(out / "clip_overlay.mp4")]
    assert len(frames) == 5
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["clip_track.csv", "clip_track.json", "clip_overlay.mp4"] + (["clip_track.parquet"] if _has_pyarrow() else []))
    manifest = json.loads((out / "clip_track.json").read_text())  # names the model tracked with
    assert manifest["model_fingerprint"] == res.summary()["model_fingerprint"] == model.fingerprint
    if _has_pyarrow():  # the Parquet table holds the same rows and columns as the CSV
        import pyarrow.parquet as pq

        table = pq.read_table(out / "clip_track.parquet")
        assert table.num_rows == len(rows) and table.column_names == list(rows[0].keys())
        assert table.column("frame").to_pylist() == list(range(5))
        assert table.column("face_found").to_pylist() == [r["face_found"] == "True" for r in rows]


def _has_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def test_track_video_corrupt_writes_nothing(tmp_path, detector, model):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"junk" * 100)
    with pytest.raises(InputError, match="bad.mp4"):
        track_video(bad, detector, tmp_path / "out", model=model)
    assert not (tmp_path / "out").exists()


def test_a_detector_given_by_name_is_refused_naming_make_detector(tmp_path):
    """``fit_image(path, 'dlib')``, ``track_video(v, 'dlib', out)``, ``fit_each([...], 'dlib')``:
    one InputError naming ``make_detector('dlib')`` (param detector), not an AttributeError, and no
    output folder made."""
    from candidefit.photo.each import fit_each

    message = ("detector must be a detector object such as make_detector('dlib') of candidefit.photo.detectors (a "
               "detect(image) method), got 'dlib'")
    calls = [lambda: fit_image(tmp_path / "a.jpg", "dlib"),
             lambda: track_video(tmp_path / "v.mp4", "dlib", tmp_path / "out"),
             lambda: next(fit_each([tmp_path / "a.jpg", tmp_path / "b.jpg"], "dlib"))]
    for call in calls:
        with pytest.raises(InputError) as err:
            call()
        assert err.value.message == message and err.value.param == "detector"
    with pytest.raises(InputError, match=r"such as make_detector\('dlib'\) .*got 3$"):
        fit_image(tmp_path / "a.jpg", 3)
    assert not (tmp_path / "out").exists()


def test_track_of_a_photo_is_refused_with_a_hint_as_fit_of_a_video_is(shared_dir, tmp_path):
    """``track_video(photo)`` (the CLI's ``track photo.jpg``) used to track it as a one-frame video:
    refused by its name, naming fit_image (the CLI: candidefit fit), nothing made; as ``fit_image(video)``
    names track_video."""
    from typer.testing import CliRunner

    from candidefit.cli.app import app

    photo = shared_dir / "images" / "obama.jpg"
    with pytest.raises(InputError) as err:
        track_video(photo, None, tmp_path / "out")
    assert str(err.value) == f"{photo}: a photo, not a video: fit_image (candidefit fit) fits photos"
    r = CliRunner().invoke(app, ["track", str(photo), "-o", str(tmp_path / "out"), "--no-progress"])
    assert r.exit_code == 2 and r.stderr.splitlines() == [  # the CLI names the command, not the Python function
        f"candidefit: error: {photo}: a photo, not a video: candidefit fit fits photos"], r.output
    assert not (tmp_path / "out").exists()
    clip = tmp_path / "clip.avi"
    clip.write_bytes(b"")
    with pytest.raises(InputError, match="a video, not a photo: track_video"):
        fit_image(clip, None)
