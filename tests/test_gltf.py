"""Tests of the glTF export (candidefit.io.gltf, FitResult.export of .morph.glb, TrackResult.to_gltf,
``fit --gltf``, ``track --gltf/--openface/--columns``): read back with pygltflib and trimesh."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest

#: The tests that write or read a .glb need pygltflib (extra ``gltf``; not in the core install).
needs_pygltflib = pytest.mark.skipif(importlib.util.find_spec("pygltflib") is None,
                                     reason="pygltflib not installed (extra gltf)")

from candidefit.errors import InputError  # noqa: E402
from candidefit.fit.fitting import fit_landmarks  # noqa: E402
from candidefit.geometry.rotations import R_FRONTAL, rotation_from_euler  # noqa: E402
from candidefit.io.gltf import (  # noqa: E402
    INSTALL_HINT,
    HeadPose,
    glb_bytes,
    read_glb,
    track_animation,
    track_glb_bytes,
)
from candidefit.io.landmarks import read_landmarks  # noqa: E402
from candidefit.io.mesh import outward_triangles  # noqa: E402
from candidefit.io.tables import (  # noqa: E402
    long_columns,
    read_track_table,
    short_columns,
)
from candidefit.model.frame import R_HEAD  # noqa: E402
from candidefit.photo.openface import au_intensities, openface_columns, video_neutral  # noqa: E402
from candidefit.photo.rows import POSE_SE_COLUMNS, se_columns  # noqa: E402


def morph_bytes(result, model) -> bytes:
    """What ``result.export("NAME.morph.glb", model=model)`` writes."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return result.export(Path(d) / "face.morph.glb", model=model).read_bytes()


@pytest.fixture(scope="module")
def fitted(shared_dir, model):
    lm = read_landmarks(shared_dir / "images" / "image_0010.pts")
    return fit_landmarks(lm, model=model, image_size=(1280, 1024))


@needs_pygltflib
def test_fit_glb_round_trip(fitted, model):
    r = fitted
    assert r.pose is not None
    c = read_glb(morph_bytes(r, model))
    assert c.targets.shape == (65, 113, 3) and c.base.shape == (113, 3) and c.triangles.shape == (184, 3)
    # the model's triangles, each wound counter-clockwise seen from outside; unit normals, the material
    np.testing.assert_array_equal(np.sort(c.triangles, axis=1), np.sort(model.triangles, axis=1))
    np.testing.assert_array_equal(c.triangles, outward_triangles(model.triangles, c.base))
    assert c.normals.shape == (113, 3)
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-6)
    assert c.material == {"name": "face", "doubleSided": True,
                          "baseColorFactor": pytest.approx([224 / 255, 172 / 255, 150 / 255, 1.0])}
    assert c.target_names == list(model.animation_unit_ids) and c.target_names[1] == "AUV11"
    assert c.unit_names[1] == "AUV11 Jaw drop (AU26/27)" and len(set(c.target_names)) == 65
    # base = v̄ + S·s, targets = columns of A, default weights = a: together v̂ (Eq. 1)
    np.testing.assert_allclose(c.base, model.deform(r.parameters.s, None), atol=1e-6)
    np.testing.assert_allclose(c.targets[1], model.A[:, 1].reshape(-1, 3), atol=1e-7)
    np.testing.assert_allclose(c.weights, r.parameters.a, atol=1e-7)
    np.testing.assert_allclose(c.vertices(), r.mesh.v_hat, atol=1e-5)
    # the node transform is the head pose: glTF world = F · camera coordinates, F = diag(1, -1, -1)
    v_cam = r.pose.to_camera(r.mesh.v_hat)
    np.testing.assert_allclose(c.world_vertices(), v_cam @ R_FRONTAL, atol=1e-5 * np.abs(v_cam).max())
    np.testing.assert_allclose(np.linalg.norm(c.rotation), 1.0, atol=1e-6)
    assert c.n_animations == 0 and c.times is None
    # the photo's camera: the pose camera's focal length over the 1280 x 1024 image
    cam = r.pose.camera
    f = cam.focal_length
    assert c.camera["yfov"] == pytest.approx(2.0 * np.arctan(1024 / (2.0 * f))) and c.camera["aspectRatio"] == 1.25
    # seen by that camera (glTF: looking down -z, y up), the vertices land on the pose camera's pixels
    w = c.world_vertices()
    scale = (1024 / 2.0) / np.tan(c.camera["yfov"] / 2.0)
    px = np.column_stack([640 + scale * w[:, 0] / -w[:, 2], 512 - scale * w[:, 1] / -w[:, 2]])
    np.testing.assert_allclose(px, cam.project(r.mesh.v_hat) - cam.principal_point + [640, 512], atol=1e-3)
    assert c.extras["model_fingerprint"] == model.fingerprint and c.extras["method"] == r.method
    assert c.extras["shape_unit_names"] == list(model.shape_unit_names)


@needs_pygltflib
def test_trimesh_loads_the_base_mesh(fitted, model):
    trimesh = pytest.importorskip("trimesh")
    data = morph_bytes(fitted, model)
    mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    assert mesh.vertices.shape == (113, 3) and mesh.faces.shape == (184, 3)
    np.testing.assert_array_equal(mesh.faces, read_glb(data).triangles)
    assert (mesh.face_normals[:, 2] > 0).mean() > 0.8  # outwards: the face looks along +z (model coordinates)
    # TEXCOORD_0: where each vertex projects in the photo, as the OBJ/GLB mesh files have it (trial 6: none)
    np.testing.assert_allclose(mesh.visual.uv, fitted.to_trimesh().visual.uv, atol=1e-6)
    px = mesh.visual.uv * [1280, -1024] + [-0.5, 1024 - 0.5]  # trimesh's uv: origin bottom left
    np.testing.assert_allclose(px, fitted.camera.project(fitted.mesh.v_hat), atol=1e-3)


@needs_pygltflib
def test_frontal_pose_is_the_identity_node(model):
    c = read_glb(glb_bytes(model, np.zeros(14), np.zeros(65), HeadPose(R_FRONTAL, np.array([0.0, 0.0, 10.0]))))
    np.testing.assert_allclose(c.rotation, [0.0, 0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(c.translation, [0.0, 0.0, -10.0])  # in front of a glTF camera at the origin
    np.testing.assert_allclose(c.scale, [1.0, 1.0, 1.0])
    c = read_glb(glb_bytes(model, np.zeros(14), np.zeros(65)))  # no pose: no transform, model coordinates
    assert c.rotation is None and c.translation is None
    np.testing.assert_allclose(c.vertices(), model.vertices, atol=1e-6)


@needs_pygltflib
def test_morph_glb_export_writes_atomically(fitted, model, tmp_path):
    path = fitted.export(tmp_path / "face.morph.glb", model=model)
    assert path == tmp_path / "face.morph.glb" and read_glb(path).targets.shape == (65, 113, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.morph.glb"]  # no temporary file left
    other = fitted.export(tmp_path / "other.glb", "morph.glb", model=model)  # the type given, not the suffix
    assert other.read_bytes() == path.read_bytes()
    (tmp_path / "taken.morph.glb").mkdir()
    with pytest.raises(InputError, match=r"taken\.morph\.glb: cannot write"):
        fitted.export(tmp_path / "taken.morph.glb", model=model)


@needs_pygltflib
def test_bad_input(fitted, model, tmp_path):
    with pytest.raises(InputError, match="animation must have 65 values"):
        glb_bytes(model, np.zeros(14), np.zeros(3))
    with pytest.raises(InputError, match="shape contains NaN"):
        glb_bytes(model, np.full(14, np.nan), np.zeros(65))
    other = dataclasses.replace(model, vertices=model.vertices * 1.1)
    with pytest.raises(InputError, match="not of this model"):
        morph_bytes(fitted, other)
    bad = tmp_path / "x.glb"
    bad.write_bytes(b"not a glb")
    with pytest.raises(InputError, match=r"x\.glb: not a glTF binary"):
        read_glb(bad)
    with pytest.raises(InputError, match="directory"):  # refused before it is opened
        read_glb(tmp_path)
    with pytest.raises(InputError, match="glTF binary version 0, not 2"):
        read_glb(b"glTF" + bytes(20))
    with pytest.raises(InputError, match="not a candidefit glTF binary"):
        read_glb(b"glTF" + struct.pack("<II", 2, 20) + bytes(8))


def _rows(model, n=6, missing=(2,)):
    """A track table (long names): the jaw opening and the head turning frame by frame."""
    rows = []
    for k in range(n):
        row = dict.fromkeys(long_columns(model), float("nan"))
        row.update(frame=k, time_s=0.04 * k + 0.5, face_found=k not in missing, e_flip=None)
        if k not in missing:
            a = np.zeros(65)
            a[1] = 0.1 * k  # AUV11 Jaw drop
            a[3] = -0.05 * k
            row.update(yaw_deg=5.0 * k, pitch_deg=-2.0 * k, roll_deg=1.0 * k, tx=0.1 * k, ty=-0.2, tz=12.0 + k)
            row.update({f"animation:{u}": float(v) for u, v in zip(model.animation_unit_names, a, strict=True)})
            row.update({f"shape:{u}": 0.1 for u in model.shape_unit_names})
        rows.append(row)
    return rows


@needs_pygltflib
def test_track_glb_keyframes(model):
    rows = _rows(model)
    c = read_glb(track_glb_bytes(model, rows))
    assert c.n_animations == 1
    np.testing.assert_allclose(c.times, [r["time_s"] for r in rows], atol=1e-6)
    assert c.frame_weights.shape == (6, 65) and c.frame_rotations.shape == (6, 4)
    assert c.frame_translations.shape == (6, 3)
    np.testing.assert_allclose(c.base, model.deform(np.full(14, 0.1), None), atol=1e-6)
    for k, row in enumerate(rows):
        src = rows[1] if k == 2 else row  # frame 2 has no face: it holds frame 1's values
        a = np.array([src[f"animation:{u}"] for u in model.animation_unit_names])
        np.testing.assert_allclose(c.frame_weights[k], a, atol=1e-7)
        v = model.deform(np.full(14, 0.1), a)
        np.testing.assert_allclose(c.vertices(c.frame_weights[k]), v, atol=1e-5)
        R = rotation_from_euler(src["yaw_deg"], src["pitch_deg"], src["roll_deg"]) @ R_HEAD.T  # head angles
        cam = v @ R.T + [src["tx"], src["ty"], src["tz"]]
        np.testing.assert_allclose(c.world_vertices(frame=k), cam @ R_FRONTAL, atol=1e-5 * 14)
    # consecutive rotation keys in one hemisphere (shortest interpolation)
    assert np.all(np.sum(c.frame_rotations[1:] * c.frame_rotations[:-1], axis=1) > 0)
    # the default weights and node transform are the first frame's
    np.testing.assert_allclose(c.weights, c.frame_weights[0], atol=1e-7)


@needs_pygltflib
def test_track_glb_bad_rows(model, tmp_path):
    rows = _rows(model, 3, missing=(0, 1, 2))
    with pytest.raises(InputError, match="no frame of the track has a face"):
        track_glb_bytes(model, rows)
    rows = _rows(model, 3, missing=())
    rows[2]["time_s"] = rows[1]["time_s"]
    with pytest.raises(InputError, match="strictly increasing"):
        track_glb_bytes(model, rows)
    del rows[0]["yaw_deg"]
    with pytest.raises(InputError, match="lack the column 'yaw_deg'"):
        track_glb_bytes(model, rows)
    (tmp_path / "a.glb").write_bytes(glb_bytes(model, np.zeros(14), np.zeros(65)))
    assert read_glb(tmp_path / "a.glb").targets.shape == (65, 113, 3)


def test_track_animation_holds_missing_frames(model):
    """The keyframes of a table (no pygltflib needed): times, held values, poses, shape."""
    rows = _rows(model, 5, missing=(0, 3))
    shape, track = track_animation(model, rows)
    np.testing.assert_allclose(shape, np.full(14, 0.1))
    np.testing.assert_allclose(track.times, [0.5, 0.54, 0.58, 0.62, 0.66])
    assert track.weights.shape == (5, 65) and track.poses is not None and len(track.poses) == 5
    assert [w[1] for w in track.weights] == pytest.approx([0.1, 0.1, 0.2, 0.2, 0.4])  # frames 0, 3 held
    np.testing.assert_allclose(track.poses[3].rotation, rotation_from_euler(10.0, -4.0, 2.0) @ R_HEAD.T, atol=1e-12)
    np.testing.assert_allclose(track.poses[0].translation, [0.1, -0.2, 13.0])
    shape, _ = track_animation(model, rows, shape=np.zeros(14))
    np.testing.assert_array_equal(shape, np.zeros(14))
    q, t, sc = HeadPose(R_FRONTAL, np.array([1.0, 2.0, 3.0])).node_transform()
    assert q == pytest.approx([0.0, 0.0, 0.0, 1.0]) and t == [1.0, -2.0, -3.0] and sc == [1.0, 1.0, 1.0]
    with pytest.raises(InputError, match="no frame of the track has a face"):
        track_animation(model, _rows(model, 2, missing=(0, 1)))
    with pytest.raises(InputError, match="the track has no frames"):
        track_animation(model, [])
    rows = _rows(model, 2, missing=())
    del rows[1]["shape:Chin width"]
    with pytest.raises(InputError, match="lack the column 'shape:Chin width'"):
        track_animation(model, rows)


def test_without_pygltflib_one_error(model, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pygltflib", None)  # import fails as when it is not installed
    with pytest.raises(InputError, match="glTF export needs pygltflib") as info:
        glb_bytes(model, np.zeros(14), np.zeros(65))
    assert INSTALL_HINT in str(info.value)


class _MouthDetector:
    """The annotated face at quarter size with the jaw dropping 1 px per frame (the frame's grey
    level says which frame it is: 40·k), and no face in frame 2."""

    def __init__(self, landmarks):
        self.landmarks = np.asarray(landmarks, dtype=float) / 4.0

    def detect(self, image):
        from candidefit.photo.detect import Detection, landmarks_box

        k = int(round(float(image.mean()) / 40.0))
        if k == 2:
            return []
        lm = self.landmarks.copy()
        lm[list(range(5, 12)) + list(range(55, 60)) + list(range(64, 68)), 1] += 1.0 * k
        return [Detection(tuple(landmarks_box(lm)), lm, "ibug68", 1.0)]


@needs_pygltflib
def test_track_video_writes_glb_openface_and_short_table(shared_dir, model, tmp_path):
    pytest.importorskip("cv2")
    from candidefit.photo.tracking import TrackOptions, track_video
    from videos import write_video

    frames = [np.full((256, 320, 3), 40 * k, np.uint8) for k in range(5)]
    clip = write_video(frames, tmp_path / "clip.avi")
    det = _MouthDetector(read_landmarks(shared_dir / "images" / "image_0010.pts"))
    out = tmp_path / "out"
    res = track_video(clip, det, out, model=model,
                      track=TrackOptions(write_video=False, settle_frames=1, columns="short", openface=True, gltf=True))
    assert res.n_frames == 5 and res.n_found == 4
    assert res.files["gltf"] == str(out / "clip_track.glb")
    assert res.files["openface"] == str(out / "clip_track.openface.csv")
    with open(out / "clip_track.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == short_columns(model) + list(POSE_SE_COLUMNS) + se_columns(model) + ["warnings"]
    assert len(table) == 5
    assert float(table[3]["AUV11"]) == pytest.approx(res.rows[3]["animation:AUV11 Jaw drop (AU26/27)"], abs=1e-9)
    with open(out / "clip_track.openface.csv", newline="") as fh:
        of = list(csv.DictReader(fh, skipinitialspace=True))  # OpenFace's ", " between fields
    assert list(of[0]) == openface_columns("ibug68") and [r["frame"] for r in of] == ["1", "2", "3", "4", "5"]
    assert [r["success"] for r in of] == ["1", "1", "0", "1", "1"]
    assert [float(r["AU26_r"]) for r in of] == pytest.approx([r["AU26_r"] for r in res.openface_table], abs=0.006)
    assert {float(v) for k, v in of[2].items() if k not in ("frame", "timestamp")} == {0.0}  # failed: zeros
    a = [[r[f"animation:{n}"] for n in model.animation_unit_names] if r["face_found"] else None for r in res.rows]
    zero = video_neutral(model, [None if x is None else np.array(x) for x in a])  # the video's own neutral
    assert float(of[4]["AU26_r"]) == pytest.approx(au_intensities(model, np.array(a[4]), zero)[26], abs=0.006)
    assert float(of[4]["x_8"]) == pytest.approx(det.landmarks[8, 0], abs=0.06)
    c = read_glb(out / "clip_track.glb")
    assert res.to_gltf(out / "again" / "x.glb", model).read_bytes() == (out / "clip_track.glb").read_bytes()
    times = [r["time_s"] for r in res.rows]
    assert c.n_animations == 1 and c.times.size == 5 and times == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4], abs=1e-6)
    np.testing.assert_allclose(c.times, times, atol=1e-6)
    for k in (0, 1, 3, 4):  # the fitted vertices of every frame with a face (shape shared from frame 0)
        r = res.rows[k]
        s = np.array([r[f"shape:{u}"] for u in model.shape_unit_names])
        a = np.array([r[f"animation:{u}"] for u in model.animation_unit_names])
        np.testing.assert_allclose(c.vertices(c.frame_weights[k]), model.deform(s, a), atol=1e-5)
    assert c.frame_weights[3][1] > c.frame_weights[0][1]  # the jaw opens
    # the short CSV reads back to the rows (long names), and they give the same .glb
    back = read_track_table(out / "clip_track.csv", model)
    assert len(back) == 5 and list(back[0]) == list(res.rows[0])  # the long columns, the _se and the warnings
    for got, want in zip(back, res.rows, strict=True):
        assert list(got) == list(want)
        for key, v in ((k, want[k]) for k in got):
            assert got[key] == v or (v != v and got[key] != got[key]), key  # NaN == NaN here
    assert track_glb_bytes(model, back, res.shape) == (out / "clip_track.glb").read_bytes()
    manifest = json.loads((out / "clip_track.json").read_text())
    assert {f["name"] for f in manifest["outputs"]["files"]} == {"clip_track.csv", "clip_track.openface.csv",
                                                                 "clip_track.glb"} | (
        {"clip_track.parquet"} if (out / "clip_track.parquet").exists() else set())
    # the default run writes the long table and neither extra (and removes the earlier extras)
    res = track_video(clip, det, out, model=model, track=TrackOptions(write_video=False, settle_frames=1))
    with open(out / "clip_track.csv", newline="") as fh:
        assert next(csv.reader(fh)) == long_columns(model) + list(POSE_SE_COLUMNS) + se_columns(model) + ["warnings"]
    assert not (out / "clip_track.glb").exists() and not (out / "clip_track.openface.csv").exists()
    assert "gltf" not in res.files and "openface" not in res.files
    with pytest.raises(InputError, match="columns must be long or short"):
        track_video(clip, det, out, model=model, track=TrackOptions(write_video=False, columns="tiny"))


def test_track_without_faces_writes_no_glb(model, tmp_path, monkeypatch):
    pytest.importorskip("cv2")
    from types import SimpleNamespace

    import candidefit.photo.tracking as tracking
    from candidefit.photo.rows import frame_row
    from candidefit.photo.tracking import TrackOptions
    from videos import write_video

    class _NoFace:
        def detect(self, image):
            return []

    clip = write_video([np.zeros((64, 80, 3), np.uint8)] * 2, tmp_path / "clip.avi")
    with pytest.raises(InputError, match=r"clip\.avi: no face found in any of 2 frames; nothing written"):
        tracking.track_video(clip, _NoFace(), tmp_path / "a", model=model,
                             track=TrackOptions(write_video=False, gltf=True))
    assert list((tmp_path / "a").iterdir()) == []  # no set (nor temporary file) of a video without a face

    def write(rows, folder):  # the exports of these rows (an interrupted track's partial set writes them too)
        warns: list = []
        files: dict = {}
        (tmp_path / folder).mkdir()
        track = TrackOptions(write_video=False, gltf=True)
        out = tracking._TrackWriter(clip, tmp_path / folder, "x", 25.0, model, track)
        loop = SimpleNamespace(rows=rows, fixed_shape=None, openface=[], openface_columns=[])
        with out.fset as target:
            out._write_files(target, "x", loop, files, warns, [])
            target.discard()
        return files, warns

    no_face = [frame_row(model, k, k / 10, None) for k in range(2)]
    assert write(no_face, "b") == ({"table": [str(tmp_path / "b" / n) for n in ("x.csv", "x.parquet")][
        :2 if tracking.have_pyarrow() else 1], "gltf": None}, ["no frame has a face: no glTF written"])

    def refuse(*args, **kwargs):
        raise InputError("track times must be finite and strictly increasing", param="track")

    monkeypatch.setattr(tracking, "track_glb_bytes", refuse)
    files, warns = write([dict(r, face_found=True) for r in no_face], "c")  # faces whose glTF is refused
    assert files["gltf"] is None and warns == ["no glTF written: track times must be finite and strictly increasing"]


@needs_pygltflib
def test_cli_fit_gltf(shared_dir, model_path, tmp_path, capsys):
    from typer.testing import CliRunner

    from candidefit.cli.app import app

    pts = shared_dir / "images" / "image_0010.pts"
    r = CliRunner().invoke(app, ["fit", "--landmarks", str(pts), "--image-size", "1280", "1024", "-o", str(tmp_path),
                                 "--gltf", "--model", str(model_path)])
    assert r.exit_code == 0, r.output
    glb = tmp_path / "image_0010_face0.morph.glb"  # named after the landmarks file
    assert str(glb) in r.stdout
    doc = json.loads((tmp_path / "image_0010.json").read_text())
    assert doc["outputs"]["gltf"] == [str(glb)]
    c = read_glb(glb)
    a = np.array([doc["faces"][0]["animation"][u] for u in c.unit_names])
    np.testing.assert_allclose(c.weights, a, atol=1e-6)
    from candidefit.cli.app import main

    capsys.readouterr()
    assert main(["fit", "--landmarks", str(pts), "--image-size", "1280", "1024", "--gltf"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--gltf writes" in err and "-o DIR" in err


def test_docs_formats_is_linked():
    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "formats.md").read_text(encoding="utf-8")
    for word in ("pose_Rx", "AUV11", "AU26_r", "morph target", "OpenFace", "millimetres", "never filled"):
        assert word in text
    assert "docs/formats.md" in (root / "README.md").read_text(encoding="utf-8")


@pytest.mark.slow
@needs_pygltflib
def test_cli_track_gltf_openface_short(shared_dir, model, fast_detector, tmp_path):
    """``track --gltf --openface --columns short`` on a 3-frame clip of a photo (dlib)."""
    cv2 = pytest.importorskip("cv2")
    from typer.testing import CliRunner

    from candidefit.cli.app import app
    from videos import shifted_clip

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    img = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    clip = shifted_clip(img, 3, tmp_path / "clip.avi")
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(out), "--no-video", "--no-progress", "--gltf",
                                 "--openface", "--columns", "short"])
    assert r.exit_code == 0, r.output
    assert str(out / "clip_track.glb") in r.stdout and str(out / "clip_track.openface.csv") in r.stdout
    rows = read_track_table(out / "clip_track.csv", model)
    c = read_glb(out / "clip_track.glb")
    assert c.n_animations == 1 and c.targets.shape[0] == 65
    np.testing.assert_allclose(c.times, [row["time_s"] for row in rows], atol=1e-6)
    with open(out / "clip_track.openface.csv", newline="") as fh:
        assert [row["success"] for row in csv.DictReader(fh, skipinitialspace=True)] == ["1", "1", "1"]
    r = CliRunner().invoke(app, ["track", str(clip), "-o", str(out), "--columns", "tiny"])
    from candidefit.cli.common import cli_message

    assert r.exit_code != 0 and "--columns must be long or short" in cli_message(r.exception)  # (main's line)
