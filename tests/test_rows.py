"""Consistent outputs (issue 25): the short track table's pose columns say their unit (the fit JSON's
yaw/pitch/roll in degrees, not OpenFace's radians ``pose_R*``; older short tables still read), the
track JSON names its shared shape by unit as the fit JSON does, a fit of given landmarks records
that no detection ran (``n_detected`` None), and the track table and the batch dataset take their
pose and fit columns from one function (:func:`candidefit.photo.rows.result_columns`)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from candidefit.batch.units import face_row
from candidefit.io.landmarks import read_landmarks
from candidefit.io.tables import long_columns, read_track_table, short_columns, short_table
from candidefit.photo.pipeline import fit_image
from candidefit.photo.rows import frame_row
from candidefit.photo.tracking import TrackResult


@pytest.fixture(scope="module")
def given(model, shared_dir):
    """A fit of the annotated Einstein face's landmarks (no detection)."""
    lm = read_landmarks(shared_dir / "images" / "einstein.pts")
    return fit_image(None, landmarks=lm, image_size=(817, 1024), model=model)


def test_short_table_pose_names_say_degrees_and_match_the_fit_json(model, given):
    face = given.faces[0]
    row = frame_row(model, 0, 0.0, face)
    rows, cols = short_table(model, [row])
    assert not any(c.startswith("pose_") for c in cols)
    pose = face.result.pose.to_dict()
    assert (rows[0]["yaw_deg"], rows[0]["pitch_deg"], rows[0]["roll_deg"]) == (pose["yaw"], pose["pitch"],
                                                                               pose["roll"])


def test_an_older_short_table_with_pose_r_names_still_reads(model, given, tmp_path):
    row = frame_row(model, 0, 0.0, given.faces[0])
    old = {"pitch_deg": "pose_Rx", "yaw_deg": "pose_Ry", "roll_deg": "pose_Rz", "tx": "pose_Tx", "ty": "pose_Ty",
           "tz": "pose_Tz"}
    short_rows, cols = short_table(model, [row])
    header = [old.get(c, c) for c in cols]
    cells = ["" if isinstance(v, float) and math.isnan(v) else str(v) for v in short_rows[0].values()]
    path = tmp_path / "old_track.csv"
    path.write_text(",".join(header) + "\n" + ",".join(cells) + "\n", encoding="utf-8")
    back = read_track_table(path, model)
    assert back[0]["pitch_deg"] == pytest.approx(row["pitch_deg"]) and back[0]["tz"] == pytest.approx(row["tz"])
    n = len(long_columns(model))
    assert list(back[0])[:n] == long_columns(model) and len(short_columns(model)) == n
    # the standard errors and the warnings read back too
    assert list(back[0])[n:] == [c for c in row if c.endswith("_se")] + ["warnings"]
    assert back[0]["warnings"] == row["warnings"]
    assert back[0]["AUV11_se"] == pytest.approx(row["AUV11_se"])


def test_track_json_names_the_shared_shape(model, given):
    face = given.faces[0]
    rows = [frame_row(model, k, k / 30, face) for k in range(2)]
    shape = np.asarray(face.result.parameters.s)
    res = TrackResult(rows, long_columns(model), shape, {}, [])
    d = json.loads(json.dumps(res.summary()))
    assert d["shape"] == face.result.to_dict()["shape"] == dict(zip(model.shape_unit_names, shape.tolist(),
                                                                    strict=True))
    assert TrackResult(rows, long_columns(model), None, {}, []).summary()["shape"] is None


def test_given_landmarks_record_that_no_detection_ran(given):
    assert given.n_detected is None and len(given.faces) == 1
    assert given.to_dict()["n_detected"] is None


def test_track_and_batch_rows_share_the_pose_and_fit_columns(model, given):
    from candidefit.photo.rows import POSE_SE_COLUMNS, RESULT_COLUMNS, result_columns

    face = given.faces[0]
    values = result_columns(face.result)
    assert tuple(values) == RESULT_COLUMNS + POSE_SE_COLUMNS
    track = frame_row(model, 0, 0.0, face)
    batch = face_row(model, {"chunk": 0, "row": 0, "source": "x", "face": 0}, face.result, box=face.box)
    for c in RESULT_COLUMNS + POSE_SE_COLUMNS:
        assert track[c] == batch[c] == values[c], c
    assert all(np.isfinite(values[c]) for c in ("yaw_deg", "tz", "scale_or_focal"))
    se = face.result.pose.standard_errors  # the pose's standard errors (yaw, pitch, roll), as NAME.json has them
    assert (values["yaw_deg_se"], values["pitch_deg_se"], values["roll_deg_se"]) == tuple(se)
    assert 0 < values["yaw_deg_se"] < 30


# ------------------------------------------------------------------------------------------
# The frames' sanity-check warnings in the track table, its manifest and track --json
# ------------------------------------------------------------------------------------------

def test_frame_row_has_the_face_warning_codes_once_each(model, given):
    from dataclasses import replace

    from candidefit.fit.checks import FitWarning
    from candidefit.photo.rows import table_columns

    face = given.faces[0]
    codes = (FitWarning("pose_unreliable", "x"), FitWarning("mesh_folded", "2"), FitWarning("pose_unreliable", "y"))
    warned = replace(face, result=replace(face.result, warnings=codes))
    assert frame_row(model, 0, 0.0, warned)["warnings"] == "pose_unreliable; mesh_folded"
    assert frame_row(model, 0, 0.0, None)["warnings"] == ""
    assert table_columns(model)[-1] == "warnings" and list(frame_row(model, 0, 0.0, None)) == table_columns(model)
    rows, cols = short_table(model, [frame_row(model, 0, 0.0, warned)])
    assert cols[-83:] == [c for c in table_columns(model) if c.endswith("_se")] + ["warnings"]  # pose's, units'
    assert rows[0]["warnings"] == "pose_unreliable; mesh_folded" and cols[:-83] == short_columns(model)


class _OutsideOnFrame2:
    """The annotated face in every frame, moved 3000 px right (outside the image) in frame 2 (the
    frame whose pixels are 2 · 40)."""

    def __init__(self, landmarks):
        self.landmarks = np.asarray(landmarks, dtype=float)

    def detect(self, image):
        from candidefit.photo.detect import Detection, landmarks_box

        lm = self.landmarks + ([3000.0, 0.0] if round(float(image.mean()) / 40) == 2 else 0.0)
        return [Detection(tuple(landmarks_box(lm)), lm, "ibug68", 1.0)]


@pytest.fixture(scope="module")
def warned_clip(shared_dir, tmp_path_factory):
    """A 4-frame clip (frame k all pixels 40·k) and a detector whose face of frame 2 lies outside it."""
    pytest.importorskip("cv2")
    from videos import write_video

    clip = write_video([np.zeros((1024, 1280, 3), np.uint8) + 40 * k for k in range(4)],
                       tmp_path_factory.mktemp("warned") / "clip.avi")
    return clip, _OutsideOnFrame2(read_landmarks(shared_dir / "images" / "image_0010.pts"))


@pytest.mark.parametrize("columns", ["long", "short"])
def test_track_table_and_manifest_name_the_frames_warnings(model, warned_clip, tmp_path, columns):
    import csv

    from candidefit.photo.openface import openface_columns
    from candidefit.photo.tracking import TrackOptions, track_video

    clip, detector = warned_clip
    res = track_video(clip, detector, tmp_path, model=model,
                      track=TrackOptions(write_video=False, columns=columns, openface=True))
    assert [r["warnings"] for r in res.rows] == ["", "", "landmarks_outside_image", ""]
    with open(tmp_path / "clip_track.csv", encoding="utf-8", newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["warnings"] for r in table] == ["", "", "landmarks_outside_image", ""]
    manifest = json.loads((tmp_path / "clip_track.json").read_text())
    assert manifest["frame_warnings"] == {"landmarks_outside_image": [2]} and manifest["frames_with_warnings"] == 1
    assert res.summary()["frame_warnings"] == manifest["frame_warnings"]
    assert manifest["outputs"]["openface"] == str(tmp_path / "clip_track.openface.csv")
    header = (tmp_path / "clip_track.openface.csv").read_text().splitlines()[0].split(", ")
    assert header == openface_columns("ibug68") and "warnings" not in header  # OpenFace's columns only
    pq = pytest.importorskip("pyarrow.parquet")
    t = pq.read_table(tmp_path / "clip_track.parquet")
    assert t.column_names[-1] == "warnings" and str(t.schema.field("warnings").type) == "string"
    assert t.column("warnings").to_pylist() == ["", "", "landmarks_outside_image", ""]


def test_cli_track_json_and_warning_line_name_the_frames_warnings(model, warned_clip, tmp_path, capsys,
                                                                   monkeypatch):
    from candidefit.cli.app import main

    clip, detector = warned_clip
    monkeypatch.setattr("candidefit.photo.detectors.make_detector", lambda *a, **k: detector)
    assert main(["track", str(clip), "--no-video", "--no-progress", "--json", "-o", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    d = json.loads(out)
    assert d["frame_warnings"] == {"landmarks_outside_image": [2]} and d["frames_with_warnings"] == 1
    assert err.splitlines() == [f"candidefit: warning: {clip}: sanity-check warnings on 1 of 4 frames "
                                "(landmarks_outside_image 1)",
                                f"candidefit: warning: {clip}: the shape was never fixed: 1 frame with a face, 10 "
                                "needed; each frame kept its own shape",
                                f"candidefit: warning: {clip}: the tracked face was lost on frames 2, 3: no face "
                                "detected there overlaps its box, so another face is tracked from there, its shape "
                                "settled anew"]  # frame 2's face is 3000 px away
