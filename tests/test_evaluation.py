"""Tests of the evaluation (candidefit.evaluation.protocol, report, cli_evaluate); tiny runs only."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import candidefit
from candidefit.cli.evaluate import evaluate
from candidefit.errors import FitError, InputError
from candidefit.evaluation.protocol import (
    VARIANTS,
    EvaluationConfig,
    FitConfig,
    RealFace,
    estimable_counts,
    evaluate_face,
    fit_configs,
    run_evaluation,
    summarise,
)
from candidefit.evaluation.report import write_report
from candidefit.fit.schemes import get_scheme
from candidefit.geometry.alignment import similarity_align

JSON_VARIANT_KEYS = {"mse_px2", "e_flip_mean", "e_flip_max", "e_flip_trial_fraction", "e_flipw_mean",
                     "estimated_animation_units", "estimated_shape_units", "time_ms_median", "vertex_mse",
                     "failed"}


def _app():
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.add_typer(evaluate, name="evaluate")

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

    from candidefit.evaluation.synthetic import SyntheticConfig, generate_faces
    from candidefit.fit.fitting import fit_landmarks
    from candidefit.fit.schemes import get_scheme

    scheme = get_scheme("ibug68", model)
    # jaw points at their vertices, fitted with the fixed contour (the paper's protocol)
    faces = generate_faces(model, scheme, 3, seed=5, config=SyntheticConfig(jaw="vertices"))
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


def test_json_output_has_the_issue_keys(capsys, model):
    out = _run_cli(["synthetic", "--trials", "2", "--seed", "3", "--json", "--jobs", "1"], capsys)
    d = json.loads(out)
    assert d["data"] == "synthetic" and d["trials"] == 2 and d["seed"] == 3
    assert (d["candidefit_version"], d["model_fingerprint"]) == (candidefit.__version__, model.fingerprint)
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


def test_jaw_option_chooses_the_synthetic_protocol(capsys):
    """--jaw vertices: jaw points on their vertices, fitted with the fixed contour; the default
    puts them on the silhouette and fits the dynamic contour (different fits, same faces)."""
    args = ["synthetic", "--trials", "3", "--no-sweeps", "--variants", "DLT-S-lambda", "--json"]
    sil = json.loads(_run_cli(args, capsys))
    ver = json.loads(_run_cli(args + ["--jaw", "vertices"], capsys))
    assert sil["config"]["synthetic"]["jaw"] == "silhouette" and ver["config"]["synthetic"]["jaw"] == "vertices"
    a, b = sil["variants"]["DLT-S-lambda"], ver["variants"]["DLT-S-lambda"]
    assert a["neutral_vertex_mse"] == b["neutral_vertex_mse"]  # the same true faces
    assert a["mse_px2"] != b["mse_px2"]
    assert a["e_flip_max"] == 0 and b["e_flip_max"] == 0


@pytest.mark.parametrize("args,option", [
    (["synthetic", "--noise", "-1"], "--noise"),
    (["synthetic", "--trials", "0"], "--trials"),
    (["synthetic", "--lambda-c", "0"], "--lambda-c"),
    (["synthetic", "--lambda-c", "1.5"], "--lambda-c"),
    (["synthetic", "--lambda", "-2"], "--lambda"),
    (["synthetic", "--variants", "A6,DLT-Z"], "DLT-Z"),
    (["--data", "video"], "--data"),  # the old spelling: refused naming it
    (["synthetic", "--landmarks", "ibug49"], "--landmarks"),
    (["synthetic", "--jobs", "0"], "--jobs"),
    (["synthetic", "--seed", "-1"], "--seed"),
    (["real", "--images", "/nonexistent/dir"], "--images"),
    (["synthetic", "--jaw", "chin"], "jaw"),
])
def test_bad_options_refused_with_one_line(args, option, capsys):
    from candidefit.cli.app import main

    assert main(["evaluate", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("candidefit: error: ") and option in err, err


@pytest.mark.parametrize("kw,param,flag", [
    ({"data": "video"}, "data", None),  # the data set is a subcommand: no flag
    ({"trials": 0}, "trials", "--trials"),
    ({"seed": -1}, "seed", "--seed"),
    ({"noise_px": -1.0}, "noise_px", "--noise"),
    ({"landmarks": "ibug49"}, "landmarks", "--landmarks"),
    ({"data": "real", "landmarks": "all"}, "landmarks", "--landmarks"),
    ({"lambda_t": -2.0}, "lambda_t", "--lambda"),
    ({"lambda_c": 1.5}, "lambda_c", "--lambda-c"),
    ({"jobs": 0}, "jobs", "--jobs"),
    ({"variants": ()}, "variants", "--variants"),
    ({"variants": ("DLT-Z",)}, "variants", "--variants"),
    ({"data": "real", "images": "/nonexistent/dir"}, "images", "--images"),
    ({"lambda_t_sweep": (1.0, -1.0)}, "lambda_t_sweep", None),
])
def test_library_errors_name_the_argument_and_the_cli_the_flag(kw, param, flag):
    """EvaluationConfig speaks Python (the argument's name, no command-line flag); the command
    line's message (cli_message) names the flag instead."""
    from candidefit.cli.common import cli_message

    with pytest.raises(InputError) as exc:
        EvaluationConfig(**kw).validated()
    e = exc.value
    assert e.param == param and "--" not in str(e) and param in e.message
    cli = cli_message(e)
    if flag is None:  # no flag: the sweeps are library-only
        assert cli == str(e)
    else:
        assert flag in cli and "--" not in cli.replace(flag, "")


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
        from candidefit.fit.fitting import fit_landmarks
        return fit_landmarks(landmarks, scheme, model, **kw)

    from candidefit.evaluation.synthetic import generate_faces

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


@pytest.fixture(scope="module")
def detector():
    """One dlib detector for the whole file (its models load once)."""
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    return DlibDetector()


SHARED_DLIB_FACES = ["biden.jpg#0", "einstein.jpg#0", "einstein.jpg#1", "image_0010.png#0", "obama.jpg#0"]


@pytest.fixture(scope="module")
def real_run(model, shared_dir, detector):
    cfg = EvaluationConfig(data="real", images=shared_dir / "images",
                           variants=("A6-WP", "A-WP", "DLT-S", "DLT-S-lambda"))
    warned = []
    return run_evaluation(cfg, model, detector=detector, warn=warned.append), warned


@pytest.mark.slow
def test_real_faces_annotated_and_dlib_groups(real_run, shared_dir):
    res, warned = real_run
    s = res.summary
    assert warned == s["warnings"] == []  # the folder's README.md is no photo to warn about
    assert s["faces"] == ["einstein.jpg", "image_0010.png"] + SHARED_DLIB_FACES and s["trials"] == 7
    assert list(s["groups"]) == ["annotated", "dlib"]
    assert s["groups"]["annotated"]["faces"] == ["einstein.jpg", "image_0010.png"]
    assert s["groups"]["dlib"]["faces"] == SHARED_DLIB_FACES  # both faces of einstein.jpg, largest first
    assert "vertex_mse" not in s["variants"]["A6-WP"] and "noise" not in s["sweeps"]
    for g, n in (("annotated", 2), ("dlib", 5)):
        block = s["groups"][g]
        assert all(v["faces"] == n and v["failed"] == 0 for v in block["variants"].values())
        assert [x["lambda_t"] for x in block["sweeps"]["lambda_t"]["DLT-S-lambda"]] == [0.1, 1.0, 10.0, 100.0]
        # the issue's real-face targets, per group
        comp = block["comparison"]["dlt_s_lambda_vs_a6_wp"]
        assert comp["faces_compared"] == n and comp["mse_lower_on_faces"] == n
        assert comp["e_flip_reduction_pct"] >= 90.0
    # records carry their group; pooled = annotated + dlib
    assert sorted({(r.face_name, r.group) for r in res.records}) == sorted(
        [(f, "annotated") for f in ("einstein.jpg", "image_0010.png")] + [(f, "dlib") for f in SHARED_DLIB_FACES])
    assert s["variants"]["A6-WP"]["faces"] == 7


@pytest.mark.slow
def test_real_report_files_per_group(real_run, tmp_path):
    res, _ = real_run
    files = write_report(res, tmp_path / "out")
    names = sorted(p.name for p in files)
    assert names == ["boxplots.png", "lambda_c.png", "lambda_t.png", "per_face.png", "records.csv",
                     "report.md", "results.json"]
    for p in files:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Variants: group `annotated` (2 faces)" in md and "## Variants: group `dlib` (5 faces)" in md
    assert md.count("| DLT-S-lambda |") >= 2 and md.count("98.95") == 2 and "einstein.jpg#1" in md
    rows = (tmp_path / "out" / "records.csv").read_text().splitlines()
    assert len(rows) == 1 + len(res.records)
    d = json.loads((tmp_path / "out" / "results.json").read_text())
    assert set(d["groups"]) == {"annotated", "dlib"}


def _folder_with_bad_images(shared_dir, tmp_path):
    """einstein.jpg + .pts (symlinks to the shared files) and two unreadable 'images'."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("einstein.jpg", "einstein.pts"):
        (folder / name).symlink_to(shared_dir / "images" / name)
    (folder / "broken.jpg").write_bytes(b"not a jpeg at all")
    (folder / "empty.png").write_bytes(b"")
    (folder / "notes.txt").write_text("not an image, named in one line")
    return folder


def test_unreadable_images_are_skipped_with_one_line_each(model, shared_dir, tmp_path, detector):
    from candidefit.evaluation.protocol import real_faces

    folder = _folder_with_bad_images(shared_dir, tmp_path)
    warned = []
    faces = real_faces(folder, get_scheme("ibug68", model), detector, warn=warned.append)
    assert [(f.name, f.group) for f in faces] == [("einstein.jpg", "annotated"), ("einstein.jpg#0", "dlib"),
                                                   ("einstein.jpg#1", "dlib")]
    assert all(f.landmarks.shape == (68, 2) and f.image_size == (817, 1024) for f in faces)
    assert warned[0] == f"{folder}: skipped 1 file (not a photo or a photo's .pts): notes.txt"
    assert len(warned) == 3 and all("\n" not in w and w.startswith("skipping ") for w in warned[1:])
    assert "broken.jpg" in warned[1] and "empty.png" in warned[2]


@pytest.mark.slow
def test_cli_real_prints_warnings_and_groups(shared_dir, tmp_path, capsys, detector):
    folder = _folder_with_bad_images(shared_dir, tmp_path)
    _app()(args=["evaluate", "real", "--images", str(folder), "--variants", "A6-WP,DLT-S-lambda",
                 "--no-sweeps", "--json"], standalone_mode=False)
    cap = capsys.readouterr()
    d = json.loads(cap.out)  # the JSON alone on stdout
    assert d["groups"]["annotated"]["faces"] == ["einstein.jpg"]
    assert d["groups"]["dlib"]["faces"] == ["einstein.jpg#0", "einstein.jpg#1"]
    assert len(d["warnings"]) == 3
    warn_lines = [ln for ln in cap.err.splitlines() if ln.startswith("candidefit: warning: skipping ")]
    assert len(warn_lines) == 2


def test_cli_real_no_detect_gives_annotated_group_only(shared_dir, capsys):
    out = _run_cli(["real", "--images", str(shared_dir / "images"), "--variants", "A6-WP",
                    "--no-sweeps", "--no-detect", "--json"], capsys)
    d = json.loads(out)
    assert list(d["groups"]) == ["annotated"] and d["trials"] == 2
    assert d["warnings"] == []  # the folder's README.md is no photo to warn about


def test_cli_real_reads_candidefit_shared_by_default(shared_dir, tmp_path, capsys, monkeypatch):
    """Without --images, ``evaluate real`` reads ``$CANDIDEFIT_SHARED/images`` (as ``demo``)."""
    (tmp_path / "images").mkdir()
    for name in ("einstein.jpg", "einstein.pts"):
        (tmp_path / "images" / name).write_bytes((shared_dir / "images" / name).read_bytes())
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path))
    d = json.loads(_run_cli(["real", "--variants", "A6-WP", "--no-sweeps", "--no-detect", "--json"], capsys))
    assert d["trials"] == 1 and d["groups"]["annotated"]["faces"] == ["einstein.jpg"]
    assert d["config"]["images"] == str(tmp_path / "images")


@pytest.mark.parametrize("args, env, message", [
    (["real"], "empty", "{env}/images: CANDIDEFIT_SHARED: no annotated photo in the folder"),
    (["real", "--detector", "mediapipe"], "no images", "{env}/images: CANDIDEFIT_SHARED: not a directory"),
    (["real"], None, "{shared}/images: the default of --images: not a directory"),
    (["real", "--images", "{env}"], "empty", "{env}: --images: no annotated photo in the folder"),
    (["muct"], None, "{shared}/muct/muct68.csv: the default of --muct: MUCT landmark file not found"),
    (["aflw2000"], None, "{shared}/aflw2000: the default of --aflw: not a directory"),
])
def test_cli_a_default_folder_is_named_by_where_it_came_from(model_path, tmp_path, capsys, monkeypatch, args, env,
                                                            message):
    """A data folder the user did not give is named CANDIDEFIT_SHARED (set: as ``demo``) or the
    flag's default, not by the flag; a folder given is named by its flag."""
    import candidefit.evaluation.protocol as protocol
    import candidefit.util.paths as paths
    from candidefit.cli.app import main

    shared = tmp_path / "nowhere"
    monkeypatch.setattr(paths, "shared_dir", lambda: shared)
    monkeypatch.setattr(protocol, "shared_dir", lambda: shared)
    monkeypatch.setattr(paths, "in_source_checkout", lambda *a: True)  # a checkout's wording (installed: trial 8)
    if env is not None:
        (tmp_path / "env").mkdir()
        if env == "empty":
            (tmp_path / "env" / "images").mkdir()
        monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path / "env"))
    else:
        monkeypatch.delenv("CANDIDEFIT_SHARED", raising=False)
    args = [a.format(env=tmp_path / "env") for a in args]
    assert main(["evaluate", *args, "--variants", "A6-WP", "--model", str(model_path)]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if not ln.startswith("candidefit: warning: dlib")]
    assert len(lines) == 1 and lines[0].startswith(  # one error line (without dlib: also its skip warning)
        "candidefit: error: " + message.format(env=tmp_path / "env", shared=shared)), lines


def test_dlib_group_skipped_with_one_line_without_dlib(model, shared_dir, monkeypatch):
    import candidefit.photo.detect as detect
    from candidefit.evaluation.protocol import real_faces

    def unavailable(*a, **k):
        raise InputError(f"landmark detection needs dlib (No module named 'dlib'): {detect.INSTALL_HINT}")

    monkeypatch.setattr(detect, "DlibDetector", unavailable)
    warned = []
    faces = real_faces(shared_dir / "images", get_scheme("ibug68", model), "auto", warn=warned.append)
    assert [(f.name, f.group) for f in faces] == [("einstein.jpg", "annotated"), ("image_0010.png", "annotated")]
    assert len(warned) == 1 and warned[0].startswith("dlib group skipped: ") and "\n" not in warned[0]


def test_folder_without_any_face_is_refused(model, tmp_path):
    from candidefit.evaluation.protocol import real_faces

    (tmp_path / "broken.jpg").write_bytes(b"garbage")
    with pytest.raises(InputError) as exc:
        real_faces(tmp_path, get_scheme("ibug68", model), None, warn=lambda m: None)
    assert exc.value.param == "images" and "--" not in str(exc.value) and "\n" not in str(exc.value)
    from candidefit.cli.common import cli_message

    assert cli_message(exc.value).endswith(": --images: no annotated photo in the folder (an image with its .pts "
                                           "annotation beside it)")


def test_an_interrupted_parallel_run_terminates_its_workers(model):
    """Ctrl-C (here: KeyboardInterrupt from the progress callback after the first face) stops a
    jobs=2 run at once: the queued faces are cancelled and no worker process is left."""
    import multiprocessing
    import time

    def progress(done, total):
        raise KeyboardInterrupt

    config = EvaluationConfig(trials=40, jobs=2, variants=("A6-WP",), sweeps=False)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(config, model, progress)
    assert time.monotonic() - t0 < 20
    deadline = time.monotonic() + 5
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert multiprocessing.active_children() == []


def _die(worker, task):
    import os

    os._exit(9)


def test_a_dead_worker_is_one_error_not_a_traceback(model, monkeypatch):
    """A worker killed mid-run (out of memory, say) ends the run with a CandidefitError (one
    line, exit 1 on the command line) instead of concurrent.futures' BrokenProcessPool."""
    import multiprocessing
    import time

    import candidefit.evaluation.protocol as ev
    from candidefit.errors import CandidefitError

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the patched task reaches the workers only when they are forked")
    monkeypatch.setattr(ev, "_run_task", _die)
    config = EvaluationConfig(trials=4, jobs=2, variants=("A6-WP",), sweeps=False)
    with pytest.raises(CandidefitError, match="worker process died"):
        run_evaluation(config, model)
    deadline = time.monotonic() + 5
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert multiprocessing.active_children() == []


def test_a_run_into_a_previous_runs_folder_leaves_one_run(tmp_path, capsys):
    """``evaluate -o DIR`` commits its files as one set (candidefit.io.fileset): results.json lists
    them (``outputs.files``); a second run with fewer plots removes the first run's other plots, a
    file no run listed stays, and a run that fails while writing leaves the previous set as it was."""
    pytest.importorskip("matplotlib")
    from candidefit.cli.app import main
    from candidefit.evaluation import report

    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "mine.png").write_bytes(b"not a plot")
    foreign = {"notes.txt", "mine.png"}
    common = ["evaluate", "synthetic", "--trials", "2", "--variants", "DLT-S-lambda", "-o", str(out)]

    def listed():
        return [f["name"] for f in json.loads((out / "results.json").read_text())["outputs"]["files"]]

    assert main(common) == 0
    first = listed()
    assert {"lambda_t.png", "lambda_c.png", "noise.png", "report.md", "records.csv"} <= set(first)
    assert {p.name for p in out.iterdir()} == {*first, "results.json"} | foreign
    assert main([*common, "--no-sweeps"]) == 0
    assert capsys.readouterr().err.strip().endswith(f"wrote 5 files to {out}")
    second = listed()
    assert sorted(second) == ["boxplots.png", "per_face.png", "records.csv", "report.md"]
    assert {p.name for p in out.iterdir()} == {*second, "results.json"} | foreign
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine.png").read_bytes() == b"not a plot"
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(path):
        path.write_bytes(b"half a plot")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        report.commit_run(out, "results.json", {"faces": 1}, {"boxplots": broken}, lambda plots: {"report.md": "x"})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no temporary file, nothing replaced


def test_an_output_folder_it_would_refuse_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    """A user's ``report.md`` in ``-o``: one line naming it before any fit (it came after the whole
    evaluation, 7-9 s on a trial's folder), the file untouched."""
    pytest.importorskip("matplotlib")  # -o writes plots (without it: refused for that, first)
    from candidefit.errors import InputError
    from candidefit.evaluation import protocol

    def no_work(*args, **kwargs):
        raise AssertionError("the evaluation ran before the folder was checked")

    monkeypatch.setattr(protocol, "run_evaluation", no_work)
    (tmp_path / "report.md").write_text("my notes")
    with pytest.raises(InputError) as err:
        _run_cli(["synthetic", "--trials", "2", "-o", str(tmp_path)], capsys)
    assert str(err.value) == (f"{tmp_path / 'report.md'}: not written by candidefit, and the output would replace "
                              "it: remove it or write the output elsewhere")
    assert (tmp_path / "report.md").read_text() == "my notes"
