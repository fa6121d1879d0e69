"""OpenFace 2.0's CSV (candidefit.photo.openface, issue 22): its header, the AU columns, failed
frames, the confidence and the pose convention."""

from __future__ import annotations

import csv
import math
import re

import numpy as np
import pytest

from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.schemes import get_scheme
from candidefit.geometry.rotations import R_FRONTAL
from candidefit.model.frame import R_HEAD
from candidefit.photo.openface import (
    AU_MEASURES,
    OPENFACE_AUS_C,
    OPENFACE_AUS_R,
    au_intensities,
    mm_per_unit,
    openface_columns,
    openface_confidence,
    openface_euler,
    openface_header,
    openface_row,
    with_video_neutral,
)
from candidefit.photo.pipeline import FaceFit

#: OpenFace 2.0 FeatureExtraction's columns that CANDIDE-3 fills, written out (its names and order).
EXPECTED = (["frame", "face_id", "timestamp", "confidence", "success",
             "pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx", "pose_Ry", "pose_Rz"]
            + [f"x_{i}" for i in range(68)] + [f"y_{i}" for i in range(68)]
            + ["AU01_r", "AU02_r", "AU04_r", "AU05_r", "AU07_r", "AU09_r", "AU10_r", "AU12_r", "AU15_r", "AU17_r",
               "AU20_r", "AU23_r", "AU25_r", "AU26_r", "AU45_r"]
            + ["AU01_c", "AU02_c", "AU04_c", "AU05_c", "AU07_c", "AU09_c", "AU10_c", "AU12_c", "AU15_c", "AU17_c",
               "AU20_c", "AU23_c", "AU25_c", "AU26_c", "AU45_c"])


def _rot(axis: str, t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def test_the_header_is_openface_2s():
    full = openface_header()
    assert len(full) == len(set(full)) == 714
    assert full.index("pose_Tx") == 293 and full.index("x_0") == 299 and full.index("AU01_r") == 679
    assert full[679:696] == [f"AU{a:02d}_r" for a in OPENFACE_AUS_R]
    assert full[696:] == [f"AU{a:02d}_c" for a in OPENFACE_AUS_C] and "AU28_c" in full
    assert openface_columns("ibug68") == EXPECTED
    assert openface_columns("mediapipe478") == [c for c in EXPECTED if not c.startswith(("x_", "y_"))]
    # only columns OpenFace writes, in its order, none twice; AU06, AU14 and AU28 left out (docs/formats.md)
    assert [c for c in full if c in set(EXPECTED)] == EXPECTED and len(set(EXPECTED)) == len(EXPECTED)
    assert {"AU06_r", "AU14_r", "AU28_c", "AU13_r", "AU27_r", "AU42_r"}.isdisjoint(EXPECTED)


def test_au_columns_are_in_range_and_distinct(model):
    rng = np.random.default_rng(3)
    rows = [au_intensities(model, rng.normal(0.0, 0.3, model.n_animation_units)) for _ in range(200)]
    values = np.array([list(r.values()) for r in rows])
    assert values.min() == 0.0 and values.max() == 5.0 and values.shape == (200, len(AU_MEASURES))
    for j in range(values.shape[1]):  # no column repeats another on every row
        for k in range(j):
            assert not np.allclose(values[:, j], values[:, k]), (list(AU_MEASURES)[j], list(AU_MEASURES)[k])
    a = np.zeros(model.n_animation_units)
    for unit, au in (("AUV6", 45), ("AUV11", 26), ("AUV3", 4), ("AUV10", 5), ("AUV0", 10), ("AUV2", 20),
                     ("AUV14", 15), ("AUV5", 2)):
        k = model.animation_unit_index(unit)
        a[k] = 0.6
        high = au_intensities(model, a)[au]
        a[k] = 0.4
        low = au_intensities(model, a)[au]
        a[k] = 0.0
        assert high - low == pytest.approx(1.0), unit  # 5 at the unit named for the AU at 1


def _face(result, landmarks, scheme="ibug68", score=None) -> FaceFit:
    return FaceFit(result, landmarks, scheme, (0.0, 0.0, 1.0, 1.0), score, {})


def _synthetic(model, rx, ry, rz, t=(0.3, -0.2, 10.0), f=640.0):
    """Landmarks of the mean face (ibug68, at the vertices) seen with OpenFace angles (rx, ry, rz)."""
    scheme = get_scheme("ibug68", model)
    R_of = _rot("x", rx) @ _rot("y", ry) @ _rot("z", rz)
    R_cam = R_of @ R_FRONTAL @ R_HEAD.T  # OpenFace's head axes -> CANDIDE-3's head frame -> camera
    X = scheme.pair_points(model.vertices) @ R_cam.T + np.asarray(t)
    pts = np.full((68, 2), np.nan)
    pts[scheme.point_indices] = f * X[:, :2] / X[:, 2:] + [319.5, 239.5]
    return pts, scheme


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.25, 0.0, 0.0), (0.0, 0.35, 0.0), (0.0, 0.0, 0.3),
                                    (-0.2, -0.3, 0.15)])
def test_pose_r_is_openfaces_convention(model, angles):
    """A synthetic face seen with known OpenFace angles reads them back (R = R_x R_y R_z, radians;
    x right, y down, z forward: a positive pose_Rx looks down, pose_Ry turns the nose to the image's
    left, pose_Rz turns the head clockwise in the image), and pose_T in millimetres."""
    pts, scheme = _synthetic(model, *angles)
    front = _synthetic(model, 0.0, 0.0, 0.0)[0]

    def nose_to_eyes(p):
        return p[30] - (p[36] + p[45]) / 2

    if angles[1] > 0:
        assert nose_to_eyes(pts)[0] < nose_to_eyes(front)[0] - 5  # the nose to the image's left
    if angles[0] > 0:
        assert nose_to_eyes(pts)[1] > nose_to_eyes(front)[1] + 2  # the nose lower: looks down
    if angles[2] > 0:
        assert pts[45, 1] > pts[36, 1] + 5  # the face's left eye (image right) lower: clockwise
    r = fit_landmarks(pts, scheme, model, image_size=(640, 480), contour="fixed")
    row = openface_row(model, openface_columns("ibug68"), 0, 0.0, _face(r, pts))
    got = (row["pose_Rx"], row["pose_Ry"], row["pose_Rz"])
    assert np.degrees(np.abs(np.subtract(got, angles))).max() < 3.0, got  # the head pose's error: below 2°
    k = mm_per_unit(model)
    assert k == pytest.approx(90.0 / 0.94, rel=1e-3)
    assert (row["pose_Tx"], row["pose_Ty"]) == pytest.approx((0.3 * k, -0.2 * k), abs=3.0)
    assert row["pose_Tz"] == pytest.approx(10.0 * k, rel=0.03)
    assert row["success"] == 1 and row["x_30"] == pts[30, 0] and row["y_8"] == pts[8, 1]


def test_openface_euler_inverts_rx_ry_rz():
    for a in ((0.1, -0.4, 0.7), (-1.0, 1.2, -2.5), (0.0, 0.0, 0.0)):
        R = _rot("x", a[0]) @ _rot("y", a[1]) @ _rot("z", a[2])
        assert openface_euler(R) == pytest.approx(a, abs=1e-12)


def test_failed_frames_as_openface_writes_them(model):
    cols = openface_columns("ibug68")
    row = openface_row(model, cols, 4, 0.2, None, face_id=1)
    assert list(row) == cols
    assert (row["frame"], row["face_id"], row["timestamp"], row["success"]) == (5, 1, 0.2, 0)
    assert all(row[c] == 0 for c in cols[3:]) and not any(isinstance(v, float) and math.isnan(v) for v in row.values())


def test_confidence_is_a_zero_to_one_score(model, shared_dir):
    from candidefit.io.landmarks import read_landmarks

    f10 = read_landmarks(shared_dir / "images" / "image_0010.pts")
    r = fit_landmarks(f10, "ibug68", model, image_size=(1280, 1024))
    fit_only = openface_confidence(_face(r, f10, score=None))
    assert 0.8 < fit_only < 1.0
    assert openface_confidence(_face(r, f10, score=2.5)) == pytest.approx(fit_only / (1 + math.exp(-2.5)))
    assert openface_confidence(_face(r, f10, score=-3.0)) < 0.05
    assert openface_confidence(_face(r, f10, score=float("nan"))) == fit_only  # tracked: no detector score
    # MediaPipe: the full-range detector's 0-1 score times the fit's quality
    assert openface_confidence(_face(r, f10, "mediapipe478", score=0.9)) == pytest.approx(0.9 * fit_only)
    noise = np.random.default_rng(0).uniform(0, 1000, (68, 2))
    bad = fit_landmarks(noise, "ibug68", model, image_size=(1280, 1024))
    assert openface_confidence(_face(bad, noise, score=3.0)) == 0.0


def test_fit_openface_writes_the_header(model, shared_dir, tmp_path):
    from candidefit.cli.app import main

    pts = shared_dir / "images" / "image_0010.pts"
    assert main(["fit", "--landmarks", str(pts), "--image-size", "1280", "1024", "-o", str(tmp_path),
                 "--openface"]) == 0
    lines = (tmp_path / "image_0010.openface.csv").read_text().splitlines()
    assert lines[0] == ", ".join(EXPECTED) and len(lines) == 2  # OpenFace's header, ", " between names
    rows = list(csv.reader(lines, skipinitialspace=True))
    row = dict(zip(rows[0], rows[1], strict=True))
    assert lines[1].startswith("1, 0, 0.000, 0.") and row["success"] == "1" and 0 < float(row["confidence"]) <= 1
    assert re.fullmatch(r"-?\d+\.\d", row["pose_Tz"]) and re.fullmatch(r"-?\d+\.\d{3}", row["pose_Rx"])
    assert re.fullmatch(r"\d\.\d\d", row["AU45_r"]) and row["AU45_c"] in ("0.0", "1.0")
    assert re.fullmatch(r"\d+\.\d", row["x_0"])
    assert all(0 <= float(row[f"AU{a:02d}_r"]) <= 5 for a in AU_MEASURES)
    assert main(["fit", "--landmarks", str(pts), "--image-size", "1280", "1024", "--openface"]) == 2


def test_a_video_measures_each_au_from_its_own_neutral_frames(model):
    """track's OpenFace rows: each AU's zero is its 25th percentile over the video's frames (the
    person's neutral), so a face whose expression holds reads 0 and a blink in it is present,
    whatever MUCT's zero is."""
    held = np.zeros(model.n_animation_units)
    held[model.animation_unit_index("AUV6")] = 0.2  # a face whose lids rest lower than MUCT's median
    blink = held.copy()
    blink[model.animation_unit_index("AUV6")] = 0.9
    assert au_intensities(model, held)[45] > 1  # MUCT's zero: 'present' on every frame
    rows = [{"success": 1, "AU45_r": -1.0, "AU45_c": -1}, *({"success": s} for s in (1, 1, 0, 1))]
    out = with_video_neutral(model, rows, [held, held, held, None, blink])
    assert [r.get("AU45_c") for r in out] == [0, 0, 0, None, 1]
    assert out[0]["AU45_r"] == 0.0 and out[4]["AU45_r"] == pytest.approx(5 * 0.7, abs=0.4)
    assert all(out[0][f"AU{au:02d}_r"] == 0.0 for au in (1, 4, 12, 25, 26))  # every AU's zero: the held face
    assert rows[0]["AU45_r"] == -1.0  # the rows given are not changed
