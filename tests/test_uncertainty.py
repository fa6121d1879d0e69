"""The units' standard errors (issue 22, item 4): coverage on synthetic faces, the JSON round trip,
the ``_se`` columns, a Monte-Carlo check on one face and the still face with the warm start."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator, face_seeds
from candidefit.evaluation.uncertainty import coverage, unit_errors
from candidefit.fit.fitter import Fitter
from candidefit.fit.result import FitResult
from candidefit.fit.uncertainty import calibration
from candidefit.photo.rows import POSE_SE_COLUMNS, result_columns, se_columns

sys.path.insert(0, str(Path(__file__).parent))


@pytest.mark.parametrize("noise", [1.0, 3.0])
def test_coverage_on_synthetic_faces(model, noise):
    # seed 1 is not the calibration's (seed 0); 60 faces: one unit's coverage has a binomial SD of ~3%,
    # so the bounds are looser than the 200-face target (90-98%): median 0.90-0.98, every unit >= 0.80
    c = coverage(unit_errors(model, "ibug68", 60, 1, noise))
    v = np.array(list(c.values()))
    assert len(c) >= 45  # the units estimated and determined on most faces
    assert 0.90 <= np.median(v) <= 0.98, np.median(v)
    assert v.min() >= 0.80, {k: x for k, x in c.items() if x < 0.80}


def _face(model, seed=3, noise=1.0):
    fitter = Fitter(model, "ibug68", contour="dynamic")
    face = SyntheticGenerator(model, fitter.scheme, SyntheticConfig(noise_px=noise)).faces(face_seeds(seed, 1))[0]
    return fitter, face


def test_standard_errors_api_json_and_columns(model):
    fitter, face = _face(model)
    r = fitter.fit(face.landmarks, image_size=face.image_size)
    p = r.parameters
    se = p.standard_errors
    assert len(se) == 79 and set(se) == set(p.shape_ids + p.animation_ids)
    est = [p.shape_ids[i] for i in p.estimated_shape] + [p.animation_ids[i] for i in p.estimated_animation]
    assert all(np.isfinite(se[k]) and se[k] > 0 for k in est)
    assert all(np.isnan(se[k]) for k in set(se) - set(est))
    assert set(p.undetermined) <= set(est)
    d = json.loads(json.dumps(r.to_dict()))
    assert d["standard_errors"]["animation"]["AUV11 Jaw drop (AU26/27)"] == pytest.approx(se["AUV11"])
    back = FitResult.from_dict(d, model)
    np.testing.assert_array_equal(back.parameters.se, p.se)
    assert back.parameters.undetermined == p.undetermined and back.to_dict() == d
    cols = result_columns(r, model)
    assert [c for c in cols if c.endswith("_se")] == list(POSE_SE_COLUMNS) + se_columns(model)
    assert len(se_columns(model)) == 79 and cols["yaw_deg_se"] == pytest.approx(r.pose.standard_errors[0])
    assert cols["AUV11_se"] == pytest.approx(se["AUV11"]) and cols["SU0_se"] == pytest.approx(se["SU0"])
    assert set(p.undetermined) <= set(se) and list(se)[:2] == ["SU0", "SU1"]  # one convention: short ids


def test_standard_errors_json_bad_and_old(model):
    from candidefit.errors import InputError

    fitter, face = _face(model)
    d = json.loads(json.dumps(fitter.fit(face.landmarks, image_size=face.image_size).to_dict()))
    bad = dict(d, standard_errors={"shape": {"x": 1.0}, "animation": d["standard_errors"]["animation"]})
    with pytest.raises(InputError, match="standard_errors shape units are not the model's"):
        FitResult.from_dict(bad, model)
    old = {k: v for k, v in d.items() if k not in ("standard_errors", "undetermined")}  # written before issue 22
    p = FitResult.from_dict(old, model).parameters
    assert p.se is None and p.standard_errors == {} and p.undetermined == ()
    assert FitResult.from_dict(old, model).to_dict()["standard_errors"] is None
    named = dict(d, undetermined=["Eyebrows vertical position", "AUV9"])  # written before shape units had ids
    assert FitResult.from_dict(named, model).parameters.undetermined == ("SU1", "AUV9")
    with pytest.raises(InputError, match="unknown unit 'nose' in undetermined"):
        FitResult.from_dict(dict(d, undetermined=["nose"]), model)


def test_batch_rows_carry_se_columns(model):
    from candidefit.batch.units import face_rows
    from candidefit.batch.work import columns

    fitter, face = _face(model)
    r = fitter.fit(face.landmarks, image_size=face.image_size)
    ok, failed = face_rows(model, [{}, {}], [r, None], [None, None], [None, None], [None, None], [None, "x"])
    assert set(se_columns(model)) <= set(columns(model))
    assert ok["AUV11_se"] == pytest.approx(r.parameters.standard_errors["AUV11"]) and np.isnan(failed["AUV11_se"])


def test_calibration_table_is_package_data():
    """The calibration is read from the package's se_calibration.json: five scheme/method tables of
    (a, b) float pairs, the values the generator wrote (ibug68's AUV0)."""
    from importlib.resources import files

    from candidefit.fit.uncertainty import SE_CALIBRATION

    assert files("candidefit.fit").joinpath("se_calibration.json").is_file()
    assert sorted(SE_CALIBRATION) == [f"{s}/DLT-S-lambda" for s in ("ibug49", "ibug68", "mediapipe468",
                                                                    "mediapipe478", "muct68")]
    assert SE_CALIBRATION["ibug68/DLT-S-lambda"]["AUV0"] == (0.0059, 0.1259)
    assert all(isinstance(ab, tuple) and len(ab) == 2 for t in SE_CALIBRATION.values() for ab in t.values())
    assert calibration("ibug68", "DLT-S-lambda", ("AUV0",))[1].tolist() == [0.1259]


def test_se_against_monte_carlo(model):
    """The SEs against the spread of 80 noise draws (1 px) on one face: the uncalibrated σ̂²·H⁻¹
    (a = 1, b = 0; a posterior, the prior's share included) never below the sampling spread and
    equal to it within 1.5x where the data determine the unit; the calibrated SE never below it."""
    fitter, face = _face(model, seed=5)
    fits = []
    rng = np.random.default_rng(0)
    for _ in range(80):
        noisy = face.clean_points + rng.normal(0.0, 1.0, face.clean_points.shape)
        fits.append(fitter.fit(noisy, image_size=face.image_size).parameters)
    values = np.array([np.r_[p.s, p.a] for p in fits])
    ids = model.shape_unit_ids + model.animation_unit_ids
    a, b = calibration("ibug68", "DLT-S-lambda", ids)
    se = np.median([p.se for p in fits], axis=0)
    raw = np.sqrt(np.median([(p.se ** 2 - b ** 2) / a for p in fits], axis=0))
    sd = values.std(axis=0)
    est = np.isfinite(raw) & (raw < 1.0)
    assert est.sum() >= 45
    assert (raw[est] / sd[est]).min() >= 0.9
    assert (raw[est] / sd[est]).min() <= 1.5
    assert (se[est] / sd[est]).min() >= 0.9, dict(zip(np.array(ids)[est], (se[est] / sd[est]).round(2), strict=True))


def _still_tracks(model, shared_dir, tmp_path, detector: str, photo: str = "einstein.jpg", n: int = 100):
    """A clip of one photo repeated ``n`` times, tracked warm and cold: ``(warm results, cold
    results, z)``, z (n, 79) each unit's distance from the same frame's cold fit in the cold fit's
    standard errors (0 where the cold fit leaves it undetermined)."""
    cv2 = pytest.importorskip("cv2")
    from candidefit.photo.detectors import make_detector
    from candidefit.photo.tracking import TrackOptions, track_video
    from videos import write_video

    img = cv2.imread(str(shared_dir / "images" / photo))
    img = cv2.resize(img, (640, round(img.shape[0] * 640 / img.shape[1])), interpolation=cv2.INTER_AREA)
    video = write_video([img] * n, tmp_path / "still.avi")
    faces: dict[bool, list] = {True: [], False: []}
    for warm in (True, False):
        track_video(video, make_detector(detector, tracking=True), tmp_path / str(warm), model=model,
                    track=TrackOptions(write_video=False, warm_start=warm),
                    on_frame=lambda k, face, w=warm: faces[w].append(face.result))
    assert len(faces[True]) == len(faces[False]) == n
    z = []
    for w, c in zip(faces[True], faces[False], strict=True):
        p, q = w.parameters, c.parameters
        keep = np.isfinite(q.se) & ~np.isin(q.shape_ids + q.animation_ids, q.undetermined)
        z.append(np.where(keep, np.abs(np.r_[p.s, p.a] - np.r_[q.s, q.a]) / np.where(keep, q.se, 1.0), 0.0))
    return faces[True], faces[False], np.array(z)


@pytest.mark.slow
def test_still_face_warm_start_stays_within_two_se(model, shared_dir, tmp_path):
    """dlib (the same landmarks on every frame of a still clip): over 100 frames with the warm start
    every determined unit within ±2 SE of the same frame's cold fit (measured: 0.66 SE on einstein, 1.13
    obama, 1.35 biden; 0.76, 1.50, 1.72 with the warm fit's tol stop and warm settle frames)."""
    pytest.importorskip("dlib")
    _, _, z = _still_tracks(model, shared_dir, tmp_path, "dlib")
    assert z.max() <= 2.0, z.max()


@pytest.mark.slow
def test_still_face_mediapipe_warm_start_does_not_accumulate(model, shared_dir, tmp_path):
    """MediaPipe on a still clip (its landmarks change on identical frames): the warm start from the
    last cold fit keeps every unit within 2 SE of its frame's cold fit (measured 0.55 on einstein, 0.91
    obama, 0.37 biden; 1.55, 1.33, 0.65 before the settle frames were fitted cold) and "eyes closed"
    within the cold fits' range ± 1 SE; the warm start chained from the previous frame (before)
    drifted 19-52 SE, "eyes closed" up to 1.9 (cold 0.09-0.41; docs/research/uncertainty.md)."""
    pytest.importorskip("mediapipe")
    warm, cold, z = _still_tracks(model, shared_dir, tmp_path, "mediapipe")
    assert z.max() <= 2.0, z.max()
    eyes = np.array([r.parameters["AUV6"] for r in warm])
    eyes_cold = np.array([r.parameters["AUV6"] for r in cold])
    se = cold[0].parameters.standard_errors["AUV6"]
    assert eyes_cold.min() - se <= eyes.min() and eyes.max() <= eyes_cold.max() + se, (eyes, eyes_cold, se)
