"""Tests of the evaluation (candidefit.evaluation, report, cli_evaluate); tiny runs only."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from candidefit.cli_evaluate import evaluate
from candidefit.errors import FitError, InputError
from candidefit.evaluation import (VARIANTS, EvaluationConfig, FitConfig, RealFace, estimable_counts,
                                   evaluate_face, fit_configs, run_evaluation, similarity_align, summarise)
from candidefit.landmarks import get_scheme
from candidefit.report import write_report

JSON_VARIANT_KEYS = {"mse_px2", "e_flip_mean", "e_flip_max", "e_flip_trial_fraction", "e_flipw_mean",
                     "estimated_animation_units", "estimated_shape_units", "time_ms_median", "vertex_mse",
                     "failed"}


def _app():
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command("evaluate")(evaluate)

    @app.command("other")
    def _other():  # a second command so that "evaluate" is a subcommand, as in cli.py
        pass

    return app


def _run_cli(args, capsys):
    _app()(args=["evaluate", *args], standalone_mode=False)
    return capsys.readouterr().out


@settings(max_examples=25, deadline=None)
@given(st.floats(0.1, 10), st.integers(0, 2 ** 31 - 1))
def test_similarity_align_recovers_a_similarity(scale, seed):
    rng = np.random.default_rng(seed)
    Y = rng.normal(size=(30, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    X = (Y @ R.T) * scale + rng.normal(size=3)
    np.testing.assert_allclose(similarity_align(X, Y), Y, atol=1e-9)


def test_noise_free_faces_fit_nearly_exactly_by_dlt_s(model):
    """Noise-free faces: DLT-S (subsets, no prior) run to convergence fits the feature points
    to near zero. The subsets are solved one after another, so convergence is linear (block
    coordinate descent over correlated blocks): measured 1e-4 to 6e-6 px² after 200
    iterations on these faces, against a noise floor of 2 px² at 1 px noise."""
    from functools import partial

    from candidefit.fitting import fit_landmarks
    from candidefit.landmarks import get_scheme
    from candidefit.synthetic import generate_faces

    scheme = get_scheme("ibug68", model)
    faces = generate_faces(model, scheme, 3, seed=5)
    fit = partial(fit_landmarks, tol=1e-12, max_iterations=300)
    configs = [FitConfig.make("DLT-S", 10.0, 0.3, 0.0)]
    for i, face in enumerate(faces):
        (rec,) = evaluate_face(face, configs, model, scheme, i, fit=fit)
        assert rec.ok
        assert rec.noise_floor == 0.0
        assert rec.mse_px2 < 1e-3  # the true parameters give 0


def test_estimated_unit_counts(model):
    cfg = EvaluationConfig(trials=1, seed=1, variants=("A6", "A6-WP", "DLT-S-lambda"), sweeps=False)
    s = run_evaluation(cfg, model).summary["variants"]
    assert s["A6"]["estimated_animation_units"] == 6
    assert s["A6-WP"]["estimated_animation_units"] == 6
    assert s["DLT-S-lambda"]["estimated_animation_units"] == 52
    assert s["DLT-S-lambda"]["estimated_shape_units"] == 13
    est = estimable_counts(model)
    assert (est["all"]["animation_units"], est["all"]["shape_units"]) == (65, 14)
    assert (est["ibug68"]["animation_units"], est["ibug68"]["shape_units"]) == (52, 13)


def test_fit_configs_cover_main_table_and_sweeps_once():
    cfg = EvaluationConfig().validated()
    cs = fit_configs(cfg)
    assert len(cs) == len(set(cs))
    # 9 variants + 3 new λ_t + 2x5 new λ_c + 4 variants x 4 new noise levels
    assert len(cs) == 9 + 3 + 10 + 16
    assert FitConfig.make("DLT-S-lambda", 100.0, 0.3, 1.0) in cs
    assert FitConfig.make("A6-WP", 10.0, 0.3, 4.0).lambda_t is None  # no prior, no λ_t


def test_json_output_has_the_issue_keys(capsys):
    out = _run_cli(["--trials", "2", "--seed", "3", "--json", "--jobs", "1"], capsys)
    d = json.loads(out)
    assert d["data"] == "synthetic" and d["trials"] == 2 and d["seed"] == 3
    assert list(d["variants"]) == list(VARIANTS)
    for v, s in d["variants"].items():
        assert JSON_VARIANT_KEYS <= set(s), v
        assert s["failed"] == 0
    assert [x["lambda_t"] for x in d["sweeps"]["lambda_t"]["DLT-S-lambda"]] == [0.1, 1.0, 10.0, 100.0]
    assert d["sweeps"]["lambda_c"]["DLT-S"][0]["lambda_c"] == 0.1
    assert [x["noise_px"] for x in d["sweeps"]["noise"]["DLT-S"]] == [0.0, 0.5, 1.0, 2.0, 4.0]
    # the sweep entry at the main settings is the main table's value
    main = d["variants"]["DLT-S-lambda"]["mse_px2"]
    assert [x["mse_px2"] for x in d["sweeps"]["lambda_t"]["DLT-S-lambda"] if x["lambda_t"] == 10.0] == [main]


@pytest.mark.parametrize("args,option", [
    (["--noise", "-1"], "--noise"),
    (["--trials", "0"], "--trials"),
    (["--lambda-c", "0"], "--lambda-c"),
    (["--lambda-c", "1"], "--lambda-c"),
    (["--lambda-c", "1.5"], "--lambda-c"),
    (["--lambda", "-2"], "--lambda"),
    (["--variants", "A6,DLT-Z"], "DLT-Z"),
    (["--data", "video"], "--data"),
    (["--landmarks", "ibug49"], "--landmarks"),
    (["--jobs", "0"], "--jobs"),
    (["--data", "real", "--images", "/nonexistent/dir"], "--images"),
])
def test_bad_options_refused_with_one_line(args, option, capsys):
    with pytest.raises(InputError) as exc:
        _run_cli(args, capsys)
    msg = str(exc.value)
    assert option in msg and "\n" not in msg


def test_failing_fits_are_counted_not_dropped(model):
    scheme = get_scheme("ibug68", model)
    bad = RealFace("broken", np.full((68, 2), np.nan), (640, 480))
    configs = [FitConfig.make(v, 10.0, 0.3, None) for v in ("A6-WP", "DLT-S-lambda")]
    recs = evaluate_face(bad, configs, model, scheme, 0)
    assert len(recs) == 2 and not any(r.ok for r in recs)
    assert all("InputError" in r.error for r in recs)

    calls = []

    def flaky(landmarks, scheme, model, **kw):  # fails for one variant only
        calls.append(kw["method"])
        if kw["method"] == "DLT-S-lambda":
            raise FitError("degenerate")
        from candidefit.fitting import fit_landmarks
        return fit_landmarks(landmarks, scheme, model, **kw)

    from candidefit.synthetic import generate_faces

    faces = generate_faces(model, scheme, 2, seed=0)
    configs = [FitConfig.make(v, 10.0, 0.3, 1.0) for v in ("A6-WP", "DLT-S-lambda")]
    recs = [r for i, f in enumerate(faces) for r in evaluate_face(f, configs, model, scheme, i, fit=flaky)]
    cfg = EvaluationConfig(trials=2, variants=("A6-WP", "DLT-S-lambda"), sweeps=False).validated()
    s = summarise(recs, cfg, model)
    assert s["variants"]["DLT-S-lambda"]["failed"] == 2 and s["variants"]["DLT-S-lambda"]["faces"] == 2
    assert s["variants"]["DLT-S-lambda"]["mse_px2"] is None
    assert s["variants"]["DLT-S-lambda"]["errors"] == ["FitError: degenerate"]
    assert s["variants"]["A6-WP"]["failed"] == 0 and s["failed"] == 2


def test_results_do_not_depend_on_jobs(model):
    cfg = EvaluationConfig(trials=3, seed=9, variants=("A6-WP", "DLT-S-lambda"), sweeps=False)
    one = run_evaluation(cfg, model)
    two = run_evaluation(replace(cfg, jobs=2), model)

    def strip(recs):
        return [{k: v for k, v in r.to_dict().items() if k != "time_ms"} for r in recs]

    assert strip(one.records) == strip(two.records)


def test_real_annotated_faces_and_report(model, shared_dir, tmp_path):
    cfg = EvaluationConfig(data="real", images=shared_dir / "images", variants=("A6-WP", "A-WP", "DLT-S",
                                                                                   "DLT-S-lambda"))
    res = run_evaluation(cfg, model)
    s = res.summary
    assert s["faces"] == ["einstein", "image_0010"] and s["trials"] == 2
    assert "vertex_mse" not in s["variants"]["A6-WP"] and "noise" not in s["sweeps"]
    comp = s["comparison"]["dlt_s_lambda_vs_a6_wp"]
    assert comp["faces_compared"] == 2
    files = write_report(res, tmp_path / "out")
    names = sorted(p.name for p in files)
    assert names == ["boxplots.png", "lambda_c.png", "lambda_t.png", "per_face.png", "records.csv",
                     "report.md", "results.json"]
    for p in files:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| DLT-S-lambda |" in md and "98.95" in md
    rows = (tmp_path / "out" / "records.csv").read_text().splitlines()
    assert len(rows) == 1 + len(res.records)
