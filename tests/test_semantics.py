"""Units that mean what their names say (issue 22): the ties of fit/ties.py, the correlates and
blinks of evaluation/semantics.py, ``candidefit evaluate semantics``."""

from __future__ import annotations

import numpy as np
import pytest

import candidefit
from candidefit.cli.app import main
from candidefit.evaluation.semantics import (
    NO_CORRELATE,
    UNIT_CORRELATES,
    blink_response,
    clip_semantics,
    correlates,
    face_points,
    missing_correlates,
    muct_semantics,
    spearman,
)
from candidefit.fit.fitter import Fitter
from candidefit.fit.options import Experiment
from candidefit.fit.schemes import LandmarkScheme, get_scheme
from candidefit.fit.ties import TIE_CORRELATION, unit_ties
from candidefit.model.lookup import load_model


@pytest.fixture(scope="module")
def model():
    return load_model()


def _ids(model, units):
    return sorted(model.animation_unit_ids[j] for j in units)


def test_the_ties_of_each_scheme(model):
    ibug = unit_ties(model, get_scheme("ibug68", model))
    i6, i8, i10 = (model.animation_unit_index(u) for u in ("AUV6", "AUV8", "AUV10"))
    assert {model.animation_unit_ids[n]: _ids(model, js) for n, js in ibug.groups().items()} == {
        "AUV6": ["AUV10", "AUV7", "FAP19", "FAP20"], "AUV8": ["FAP63"]}
    assert ibug.tied[i10][1] < -TIE_CORRELATION  # the raiser: the opposite motion
    assert all(abs(c) >= TIE_CORRELATION and n in (i6, i8) for n, c in ibug.tied.values())
    muct = unit_ties(model, get_scheme("muct68", model)).groups()
    assert _ids(model, muct[model.animation_unit_index("AUV14")]) == ["FAP59", "FAP60"]
    mp = unit_ties(model, get_scheme("mediapipe478", model))  # its AUVs all stay: tied, they fold the lids
    assert list(mp.groups()) == [i10] and _ids(model, mp.groups()[i10]) == ["FAP19", "FAP20"]
    assert mp.tied[model.animation_unit_index("FAP19")][1] == pytest.approx(-0.98, abs=0.01)
    assert unit_ties(model, get_scheme("all", model)).tied == {}  # every vertex seen: nothing tied


def test_tied_units_are_held_at_zero_and_the_paper_keeps_them(model):
    scheme = get_scheme("ibug68", model)
    f = np.full((68, 2), np.nan)
    f[scheme.point_indices] = 320 + 150 * scheme.pair_points(model.vertices)[:, :2] * [1, -1]
    tied = Fitter(model, scheme).fit(f, image_size=(640, 480))
    paper = Fitter(model, scheme, experiment=Experiment(untied_units=True)).fit(f, image_size=(640, 480))
    held = {model.animation_unit_index(u) for u in ("AUV7", "AUV10", "FAP19", "FAP20", "FAP63")}
    assert held <= set(paper.parameters.estimated_animation)
    assert not held & set(tied.parameters.estimated_animation)
    assert set(paper.parameters.estimated_animation) - set(tied.parameters.estimated_animation) == held
    assert all(tied.parameters.a[j] == 0.0 for j in held)


def test_correlates_and_their_signs_are_defined_once():
    assert set(UNIT_CORRELATES).isdisjoint(NO_CORRELATE)
    assert UNIT_CORRELATES["AUV6"] == ("lid_gap", -1) and UNIT_CORRELATES["AUV10"] == ("lid_gap", 1)
    assert UNIT_CORRELATES["AUV11"] == ("mouth_opening", 1)
    assert len(UNIT_CORRELATES) + len(NO_CORRELATE) == 65


def test_a_scheme_without_eye_points_leaves_the_correlates_out_with_why(model):
    mouth = LandmarkScheme("mouth", 4, [0, 1, 2, 3], [87, 40, 64, 31])
    why = missing_correlates(mouth)
    assert set(why) >= {"lid_gap", "mouth_opening", "brow_to_eye"}
    assert why["mouth_opening"] == "mouth has no landmark at the eye corners (no inter-ocular distance)"
    eyes = LandmarkScheme("eyes", 4, [0, 1, 2, 3], [53, 56, 20, 23])
    assert missing_correlates(eyes)["lid_gap"] == "eyes has no landmark at the CANDIDE-3 vertices it needs"
    assert "lid_gap" not in correlates({53: np.zeros(2), 20: np.ones(2)})
    assert spearman([1, 2, 3], [3, 2, 1]) is None and spearman([1, 1, 1, 1, 1], [1, 2, 3, 4, 5]) is None


def test_a_clip_without_a_face_leaves_everything_out_with_why(model):
    out = clip_semantics([None, None, None], model, "ibug68")
    assert out["with_face"] == 0 and out["units"] == {} and out["why"].startswith("no face in any frame")
    assert out["blinks"]["blink_frames"] == 0 and out["blinks"]["raised_pct"] is None


def test_face_points_are_in_the_faces_frame_in_inter_ocular_units(model):
    scheme = get_scheme("ibug68", model)
    f = np.full((68, 2), np.nan)
    f[scheme.point_indices] = 320 + 150 * scheme.pair_points(model.vertices)[:, :2] * [1, -1]
    r = Fitter(model, scheme).fit(f, image_size=(640, 480))
    pts = face_points(f, scheme, r)
    eyes = [np.mean([pts[v] for v in pair], axis=0) for pair in ((20, 23), (53, 56))]
    assert np.linalg.norm(eyes[0] - eyes[1]) == pytest.approx(1.0)
    assert eyes[0][0] > eyes[1][0] and abs(eyes[0][1] - eyes[1][1]) < 1e-6  # x to the face's left, level eyes
    c = correlates(pts)
    assert c["lid_gap"] > 0 and c["mouth_width"] > 0 and c["brow_to_eye"] > 0 and c["upper_lip_to_nose"] > 0


def test_blink_response_counts_raised_frames_and_the_lag():
    gap = np.ones(30)
    gap[10:13] = [0.4, 0.2, 0.4]
    r = blink_response(gap, -gap)
    assert (r["blink_frames"], r["raised"], r["raised_pct"], r["lags"]) == (3, 3, 100.0, [0])
    late = np.roll(-gap, 2)
    assert blink_response(gap, late)["lags"] == [2]
    assert blink_response(gap, gap)["raised"] == 0  # a reading that falls in the blink
    assert blink_response(np.ones(10), np.zeros(10))["raised_pct"] is None


def test_muct_signs_of_the_key_units_within_subject(model, shared_dir):
    out = muct_semantics(model, faces=150, muct=shared_dir / "muct" / "muct68.csv")
    rep, paper = out["reported"], out["fitted"]
    assert out["subjects"] == 10
    assert rep["AUV6"]["spearman"] <= -0.6 and rep["AUV6"]["meets_target"]  # eyes closed against the lid gap
    assert paper["AUV6"]["spearman"] > -0.3  # the paper's fit: the motion split among AUV6, AUV7, AUV10, FAP19/20
    assert rep["AUV11"]["spearman"] >= 0.6 and rep["AUV14"]["spearman"] <= -0.6
    assert "AUV7" not in rep and "AUV10" not in rep and "FAP59" not in rep and "AUV7" in paper
    assert out["reported_fit"]["mean_mse_px2"] <= 1.1 * out["fitted_fit"]["mean_mse_px2"]
    assert out["reported_fit"]["fold_free_pct"] >= 99.0


@pytest.mark.parametrize("detector,scheme", [("dlib", "ibug68"), ("mediapipe", "mediapipe478")])
def test_a_blink_raises_eyes_closed_on_a_real_clip(model, detector, scheme):
    pytest.importorskip("cv2")
    pytest.importorskip(detector)
    from candidefit.evaluation.semantics import _clip_rows

    out = clip_semantics(_clip_rows("single_face", detector, model), model, scheme)
    b = out["blinks"]
    assert out["with_face"] == 72 and b["blink_frames"] == 3
    assert b["raised"] == 3 and b["max_abs_lag"] <= 1
    assert out["units"]["AUV6"]["spearman"] < 0 and "FAP19" not in out["units"]
    assert ("AUV10" in out["units"]) == (scheme == "mediapipe478")


def test_evaluate_semantics_refuses_a_file_as_output_before_running(tmp_path, capsys):
    target = tmp_path / "report"
    target.write_text("")
    assert main(["evaluate", "semantics", "-o", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith("output folder is a file") and "Traceback" not in err


@pytest.mark.parametrize("faces", [0, -5, True, 2.0])
def test_muct_semantics_refuses_a_face_count_below_one(model, faces):
    with pytest.raises(Exception) as info:  # InputError, before any fit (-5 would drop the last five)
        muct_semantics(model, faces=faces)
    assert (type(info.value).__name__, info.value.param) == ("InputError", "faces")
    assert str(info.value) == f"faces must be a whole number >= 1, got {faces!r}"


@pytest.mark.parametrize("faces", ["0", "-5"])
def test_evaluate_semantics_refuses_faces_below_one_with_exit_2(faces, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["evaluate", "semantics", "--faces", faces, "-o", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not out.exists()
    assert captured.err == f"candidefit: error: --faces must be a whole number >= 1, got {faces}\n"


def test_run_semantics_reports_one_count_of_fits_then_frames(model):
    """``evaluate semantics`` draws a bar: the MUCT fits (two per face), then every frame tracked, on one total."""
    pytest.importorskip("dlib")
    from candidefit.evaluation.semantics import run_semantics

    calls: list = []
    out = run_semantics(model, faces=3, clips=("single_face",), detectors=("dlib",),
                        progress=lambda done, total: calls.append((done, total)))
    assert out["muct"]["faces"] == 3 and {t for _, t in calls} == {2 * 3 + 72}  # single_face: 72 frames
    assert (out["candidefit_version"], out["model_fingerprint"]) == (candidefit.__version__, model.fingerprint)
    assert calls[0] == (0, 78) and calls[-1] == (78, 78)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_muct_semantics_says_when_fewer_faces_are_there_than_asked(model, shared_dir, tmp_path):
    """A MUCT table of 4 faces and a malformed row with faces=10: one line for the skipped row, one
    for the count, the 4 evaluated and recorded, the skipped row counted."""
    rows = (shared_dir / "muct" / "muct68.csv").read_text().splitlines()[:5]
    table = tmp_path / "muct68.csv"
    table.write_text("\n".join(rows + ["abc,def"]) + "\n")
    lines: list[str] = []
    out = muct_semantics(model, faces=10, muct=table, warn=lines.append)
    assert (out["faces"], out["skipped"]) == (4, 1)
    assert lines[0].startswith(f"{table}:6: skipping row (abc): ")
    assert lines[1:] == ["faces: only 4 in the MUCT table (10 asked); all 4 are evaluated"]


def test_the_gaze_units_expected_signs_are_the_models_eyeball_motion(model):
    """FAP23-26 (eyeball yaw, pitch) against the iris point's offset from the eye centre: the
    expected sign is the direction CANDIDE-3 moves that eye's iris vertex; mediapipe478 measures
    the correlates, ibug68 (no iris) says it cannot."""
    from candidefit.evaluation.semantics import _IRIS, missing_correlates

    ids = list(model.animation_unit_ids)
    for uid, (side, axis) in {"FAP23": ("l", 0), "FAP24": ("r", 0), "FAP25": ("l", 1), "FAP26": ("r", 1)}.items():
        name, sign = UNIT_CORRELATES[uid]
        assert name == f"gaze_{'xy'[axis]}_{side}"
        motion = model.A[:, ids.index(uid)].reshape(-1, 3)[_IRIS[side][0], axis]
        assert motion != 0 and np.sign(motion) == sign
    assert not {"gaze_x_l", "gaze_y_r"} & set(missing_correlates(get_scheme("mediapipe478", model)))
    assert "gaze_x_l" in missing_correlates(get_scheme("ibug68", model))
