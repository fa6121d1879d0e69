"""The prior study (candidefit.evaluation.prior_study): its identity measures and a small run."""

import json

import numpy as np
import pytest

import candidefit
from candidefit.evaluation.prior_study import (
    StudyConfig,
    identity_icc,
    identity_spread,
    run_prior_study,
    study_configs,
    write_prior_study,
)


def test_identity_measures_on_constructed_shapes():
    rng = np.random.default_rng(0)
    subjects = np.repeat(np.arange(20), 5)
    means = rng.normal(0, 1.0, (20, 14))
    exact = means[subjects]
    assert identity_spread(exact, subjects) == pytest.approx(0.0, abs=1e-12)
    assert identity_icc(exact, subjects) == pytest.approx(1.0)
    noisy = exact + rng.normal(0, 1.0, exact.shape)  # as much within as between
    assert 0.7 < identity_spread(noisy, subjects) < 1.4
    assert 0.3 < identity_icc(noisy, subjects) < 0.7
    assert identity_icc(rng.normal(0, 1, exact.shape), subjects) < 0.2  # images say nothing
    # a per-unit scale changes the spread's weighting, not a uniform one
    assert identity_spread(noisy, subjects, np.full(14, 3.0)) == pytest.approx(identity_spread(noisy, subjects))
    assert np.isnan(identity_spread(exact[:5], subjects[:5]))


def test_study_configs_cover_every_prior_and_the_references():
    from candidefit.fit.prior import PRIORS

    configs = study_configs()
    assert {c.prior for c in configs if c.prior} == set(PRIORS)
    assert [c.method for c in configs[:2]] == ["A6-WP", "DLT"]
    assert any(c.lambda_floor is not None for c in configs)
    # the shape ridge's rows include SHAPE_RIDGE_SETTING, every prior option given
    from candidefit.evaluation.prior_study import SHAPE_RIDGE_SETTING

    want = {"method": "DLT-S-lambda", **SHAPE_RIDGE_SETTING["options"], "experiment": SHAPE_RIDGE_SETTING["experiment"]}
    assert [c.options() for c in configs].count(want) == 1 and SHAPE_RIDGE_SETTING["experiment"].lambda_s > 0


def test_small_prior_study_run_and_files(model, tmp_path, shared_dir):
    configs = [StudyConfig("A6-WP", "A6-WP"), StudyConfig("normals λ_t=10", "DLT-S-lambda", "normals", 10.0),
               StudyConfig("normals-hinge λ_t=5", "DLT-S-lambda", "normals-hinge", 5.0)]
    study = run_prior_study(model, configs, subject_step=92, trials=2, frontal=24,
                            muct_path=shared_dir / "muct" / "muct68.csv")
    assert study["frontal_faces"] == 24 and study["camera_subjects"] == 2
    assert (study["candidefit_version"], study["model_fingerprint"]) == (candidefit.__version__, model.fingerprint)
    a6, normals, hinge = study["rows"]
    assert a6["frontal_below_a6_wp"] == 0.0  # never strictly below itself
    for r in (normals, hinge):
        assert r["frontal_fold_free"] == 1.0  # both priors keep every frontal face unfolded
        assert r["frontal_mse"] < a6["frontal_mse"] and r["frontal_below_a6_wp"] > 0.9
        assert 0.0 <= r["cameras_fold_free"] <= 1.0 and 0.0 <= r["identity_icc"] <= 1.0
    # the weaker Eq. 9 term fits about as close: on the 500 frontal faces 3.15 vs 3.22 px² (with
    # the muct68 pairs all at vertices it was 5.59 vs 7.11; on these 24 faces now 3.11 vs 3.10)
    assert hinge["frontal_mse"] < 1.02 * normals["frontal_mse"]
    written = write_prior_study(study, tmp_path, "candidefit evaluate prior")
    names = {p.name for p in written}
    assert {"prior_study.json", "prior_study.md"} <= names
    d = json.loads((tmp_path / "prior_study.json").read_text())
    assert d["rows"][1]["prior"] == "normals" and {f["name"] for f in d["outputs"]["files"]} == names - {
        "prior_study.json"}  # one set, the JSON last (candidefit.evaluation.report.commit_run)
    assert (tmp_path / "prior_study.md").read_text().startswith("# Prior study\n\n"
                                                                 "`candidefit evaluate prior`")
    assert "| normals-hinge λ_t=5 |" in (tmp_path / "prior_study.md").read_text()


_TIMINGS = {"wall_s", "time_ms_median"}


@pytest.mark.slow
def test_prior_study_with_two_workers_gives_the_same_numbers(model, shared_dir):
    """jobs=2 (candidefit.util.workers.map_in_workers) computes exactly what jobs=1 does, rows in
    the configurations' order; only the timings differ."""
    configs = [StudyConfig("A6-WP", "A6-WP"), StudyConfig("normals λ_t=10", "DLT-S-lambda", "normals", 10.0)]
    kw = dict(subject_step=92, trials=2, frontal=6, muct_path=shared_dir / "muct" / "muct68.csv")
    one = run_prior_study(model, configs, jobs=1, **kw)
    seen = []
    two = run_prior_study(model, configs, jobs=2, progress=lambda done, total: seen.append((done, total)), **kw)
    assert seen == [(1, 2), (2, 2)]
    assert [r["label"] for r in two["rows"]] == ["A6-WP", "normals λ_t=10"]
    for a, b in zip(one["rows"], two["rows"], strict=True):
        assert {k: v for k, v in a.items() if k not in _TIMINGS} == {k: v for k, v in b.items() if k not in _TIMINGS}
    assert {k: v for k, v in one.items() if k not in ("rows", "wall_time_s")} == \
        {k: v for k, v in two.items() if k not in ("rows", "wall_time_s")}


def test_study_fits_a_face_with_missing_points_as_evaluate_does(model, shared_dir):
    """A MUCT face with unavailable points: the study's fit is ``evaluate muct``'s (per-face
    sub-scheme, the points NaN), not the fit with the points fed as 0,0, which counts them in the
    face size and so in the effective λ_t of Eq. 9."""
    from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE
    from candidefit.evaluation.prior_study import _StudyWorker
    from candidefit.evaluation.protocol import FitConfig, RealFace, evaluate_face

    d = _StudyWorker(model, 92, 1, 0, shared_dir / "muct" / "muct68.csv", 1)
    face = next(f for f in d.cameras if 0 < (~f.available).sum() and len(f.scheme(d.muct)) >= 30)
    kw = StudyConfig("normals λ_t=10", "DLT-S-lambda", "normals", 10.0).options()
    ours = d.fit_muct(face, kw)
    real = RealFace(face.name, face.landmarks, MUCT_IMAGE_SIZE, face.info.camera)
    rec, = evaluate_face(real, [FitConfig("DLT-S-lambda", 10.0, 0.3, None)], model, face.scheme(d.muct), 0,
                         fit=d.fitters.fit_landmarks)
    assert rec.ok and ours.diagnostics.mse_px2 == pytest.approx(rec.mse_px2, rel=1e-9)
    zeros = d.fitters.fit_landmarks(np.nan_to_num(face.landmarks), face.scheme(d.muct), model,
                                    image_size=face.image_size, **kw)
    # the 0,0 points inflate the face size and so λ_t's effective weight
    assert zeros.diagnostics.lambda_t_effective > 1.05 * ours.diagnostics.lambda_t_effective


def test_reference_rows_are_fitted_untied_as_evaluate_muct_fits_them(model, shared_dir):
    """The references (A6-WP, DLT) read the units as every prior row and ``evaluate muct`` do
    (untied, the paper's procedure): the study's DLT on a frontal face is evaluate_face's DLT."""
    from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE
    from candidefit.evaluation.prior_study import REFERENCES, _StudyWorker
    from candidefit.evaluation.protocol import FitConfig, RealFace, evaluate_face
    from candidefit.fit.subsets import LAMBDA_C_DEFAULT

    assert all(c.options()["experiment"].untied_units for c in study_configs())
    d = _StudyWorker(model, 92, 1, 0, shared_dir / "muct" / "muct68.csv", 6)
    for method in REFERENCES:
        kw = StudyConfig(method, method).options()
        for face in d.frontal:
            ours = d.fit_muct(face, kw)
            real = RealFace(face.name, face.landmarks, MUCT_IMAGE_SIZE, face.info.camera)
            rec, = evaluate_face(real, [FitConfig(method, None, LAMBDA_C_DEFAULT, None)], model,
                                 face.scheme(d.muct), 0, fit=d.fitters.fit_landmarks)
            assert rec.ok and ours.diagnostics.mse_px2 == pytest.approx(rec.mse_px2, rel=1e-9), (method, face.name)
