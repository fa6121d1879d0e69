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
    assert list(back[0]) == long_columns(model) and len(short_columns(model)) == len(long_columns(model))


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
    from candidefit.photo.rows import RESULT_COLUMNS, result_columns

    face = given.faces[0]
    values = result_columns(face.result)
    assert tuple(values) == RESULT_COLUMNS
    track = frame_row(model, 0, 0.0, face)
    batch = face_row(model, {"chunk": 0, "row": 0, "source": "x", "face": 0}, face.result, box=face.box)
    for c in RESULT_COLUMNS:
        assert track[c] == batch[c] == values[c], c
    assert all(np.isfinite(values[c]) for c in ("yaw_deg", "tz", "scale_or_focal"))
