"""Tests of candidefit.io.tables: long/short column names and header checks (the OpenFace CSV:
tests/test_openface.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from candidefit.errors import InputError
from candidefit.io.tables import (
    BASE_COLUMNS,
    check_columns,
    long_columns,
    read_track_table,
    short_column_names,
    short_columns,
    short_table,
)


def test_short_names_of_candide3(model):
    names = short_column_names(model)
    assert list(names) == long_columns(model)
    assert len(names) == len(BASE_COLUMNS) + 14 + 65 == 100
    short = short_columns(model)
    assert len(set(short)) == 100
    # the pose keeps the names that say its unit (degrees about the model's axes, the fit JSON's
    # yaw/pitch/roll); OpenFace's pose_R* (radians) are the OpenFace view's alone
    assert all(names[c] == c for c in ("yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz"))
    assert not any(s.startswith("pose_") for s in names.values())
    assert names["frame"] == "frame" and names["e_flip"] == "e_flip"
    assert names["shape:Head height"] == "SU0" and names["shape:Chin width"] == "SU13"
    assert names["animation:AUV11 Jaw drop (AU26/27)"] == "AUV11"
    assert names["animation:FAP 3 open_jaw"] == "FAP3" and names["animation:FAP64 bend_nose"] == "FAP64"
    assert model.shape_unit_ids == tuple(f"SU{k}" for k in range(14))
    # every short id is a plain identifier (usable as a column name in pandas/R/SQL)
    assert all(s.replace("_", "").isalnum() for s in short)


def test_short_table_keeps_values(model):
    row = {c: float(k) for k, c in enumerate(long_columns(model))}
    (short,), columns = short_table(model, [row])
    assert list(short) == columns == short_columns(model)
    assert short["AUV11"] == row["animation:AUV11 Jaw drop (AU26/27)"]
    assert short["pitch_deg"] == row["pitch_deg"] and short["SU13"] == row["shape:Chin width"]


def test_shared_short_ids_refused(model):
    names = list(model.animation_unit_names)
    names[1] = "AUV0 another"
    other = dataclasses.replace(model, animation_unit_names=tuple(names))
    with pytest.raises(InputError, match="share the short ids AUV0"):
        short_column_names(other)


def test_check_columns(model):
    assert check_columns(long_columns(model), model) == "long"
    assert check_columns(short_columns(model), model) == "short"
    cols = long_columns(model)
    cols.remove("yaw_deg")
    with pytest.raises(InputError, match=r"^t\.csv: .*long names.*missing columns yaw_deg$"):
        check_columns(cols, model, "t.csv")
    with pytest.raises(InputError, match=r"missing columns frame, time_s, .* \(100 in all\)"):
        check_columns(["a", "b"], model, "t.csv")
    # a table of another model (one unit renamed) names the unit it lacks
    names = list(model.shape_unit_names)
    names[0] = "Skull height"
    other = dataclasses.replace(model, shape_unit_names=tuple(names))
    with pytest.raises(InputError, match=r"missing columns shape:Skull height$"):
        check_columns(long_columns(model), other, "t.csv")


def _write_table(path, columns, rows):
    import csv

    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        w.writerows(rows)
    return path


def test_read_track_table_bad_input(model, tmp_path):
    cols = long_columns(model)
    good = ["0", "0.0", "False"] + [""] * (len(cols) - 3)
    good[cols.index("shape_fixed")] = good[cols.index("warm_start")] = "False"
    good[cols.index("detected")] = "1"
    rows = read_track_table(_write_table(tmp_path / "t.csv", cols, [good]), model)
    assert len(rows) == 1 and rows[0]["face_found"] is False and rows[0]["e_flip"] is None
    assert math.isnan(rows[0]["yaw_deg"]) and rows[0]["detected"] is True  # an older table's 1/0: a bool
    for text, value in (("True", True), ("False", False), ("0", False)):
        good[cols.index("detected")] = text
        assert read_track_table(_write_table(tmp_path / "t.csv", cols, [good]), model)[0]["detected"] is value
    good[cols.index("detected")] = "2"
    with pytest.raises(InputError, match=r"d\.csv:2: column detected: bad value '2'"):
        read_track_table(_write_table(tmp_path / "d.csv", cols, [good]), model)
    good[cols.index("detected")] = "1"
    # missing columns: one line naming the file and the columns
    path = _write_table(tmp_path / "m.csv", cols[:-1], [good[:-1]])
    with pytest.raises(InputError, match=r"m\.csv: .*missing columns animation:FAP64 bend_nose$") as info:
        read_track_table(path, model)
    assert "\n" not in str(info.value)
    # a table of another model
    names = list(model.animation_unit_names)
    names[0] = "AUV0 Upper lip lifter (AU10)"
    other = dataclasses.replace(model, animation_unit_names=tuple(names))
    with pytest.raises(InputError, match=r"missing columns animation:AUV0 Upper lip lifter \(AU10\)$"):
        read_track_table(tmp_path / "t.csv", other)
    bad = list(good)
    bad[cols.index("face_found")] = "maybe"
    with pytest.raises(InputError, match=r"b\.csv:2: column face_found: bad value 'maybe'"):
        read_track_table(_write_table(tmp_path / "b.csv", cols, [bad]), model)
    with pytest.raises(InputError, match=r"s\.csv:2: 3 cells for 100 columns"):
        read_track_table(_write_table(tmp_path / "s.csv", cols, [["1", "2", "3"]]), model)
    (tmp_path / "e.csv").write_bytes(b"")
    with pytest.raises(InputError, match=r"e\.csv: not a candidefit track table: the file is empty$"):
        read_track_table(tmp_path / "e.csv", model)
    (tmp_path / "u.csv").write_bytes(b"\xff\xfe")
    with pytest.raises(InputError, match=r"u\.csv: not a UTF-8 text file"):
        read_track_table(tmp_path / "u.csv", model)
    # broken given: bad rows are read as far as they can be and their lines listed
    faceless = list(good)
    faceless[cols.index("face_found")] = "True"  # a face without its units
    broken: list[int] = []
    rows = read_track_table(_write_table(tmp_path / "r.csv", cols, [good, bad, ["1", "2"], faceless]), model, broken)
    assert broken == [3, 4, 5] and len(rows) == 4 and rows[0]["face_found"] is False
    assert rows[1]["face_found"] is None and rows[2]["frame"] == 1 and rows[2]["time_s"] == 2.0
    assert rows[2]["face_found"] is None and math.isnan(rows[2]["yaw_deg"]) and rows[3]["face_found"] is True
    # a Parquet table (by its name or its magic bytes) that is not one: one line (without pyarrow:
    # the line naming the extra, as the core-only install has it)
    from importlib.util import find_spec

    why = "not a Parquet table: " if find_spec("pyarrow") else "reading a Parquet track table needs pyarrow"
    for name in ("v_track.parquet", "w_track.csv"):
        (tmp_path / name).write_bytes(b"PAR1" + b"\0" * 8)
        with pytest.raises(InputError, match=r"^[^\n]*" + name + ": " + why + r"[^\n]+$"):
            read_track_table(tmp_path / name, model)


def test_read_track_table_reads_the_parquet_beside_the_csv(model, tmp_path, monkeypatch):
    import sys

    from candidefit.io.tables import write_table
    from candidefit.photo.rows import frame_row, table_columns

    pytest.importorskip("pyarrow", reason="the Parquet table needs pyarrow")
    rows = [frame_row(model, k, k / 10, None) for k in range(3)]
    csv_path, parquet = write_table(rows, table_columns(model), tmp_path / "t_track.csv")
    from_csv, from_parquet = read_track_table(csv_path, model), read_track_table(parquet, model)
    assert len(from_parquet) == 3 and [r["frame"] for r in from_parquet] == [0, 1, 2]
    assert str(from_parquet) == str(from_csv)  # the same values (NaN alike)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with pytest.raises(InputError, match=r"needs pyarrow: pip install 'candidefit\[parquet\]'"):
        read_track_table(parquet, model)
