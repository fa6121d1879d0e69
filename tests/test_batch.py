"""``candidefit batch`` / :mod:`candidefit.batch` on a real ``dask.distributed`` LocalCluster
(2 worker processes): a slice of the MUCT table and the shared photos into the Parquet
dataset; the rows equal the library's own fits; resume, exactly once after SIGKILL, a folder of
other settings refused, failures recorded and retried, no process left behind.

The plan, the units' rows, the fingerprint and the manifest need no Dask: those tests also run
in the core-only environment (the others skip there)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from candidefit import batch
from candidefit.batch.dataset import MANIFEST, done_keys, load_manifest, remove_dataset, write_manifest
from candidefit.batch.plan import input_slug, plan_units
from candidefit.batch.units import FailedInput, LandmarkChunk, LandmarkFile, MuctChunk, PhotoChunk, SkippedRows
from candidefit.batch.work import BatchConfig, WorkerState
from candidefit.errors import InputError
from candidefit.io.fileset import FileSet
from candidefit.util.atomic import TMP_PREFIX

#: Columns that hold times (they differ between runs; every other column must not).
TIMES = ("t_read_s", "t_detection_s", "t_landmarks_s", "t_fit_s", "t_pose_s")



@pytest.fixture(scope="module")
def scheduler(dask_env):
    """A LocalCluster of 2 worker processes (one thread each), shared by the module's tests."""
    import logging

    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


@pytest.fixture(scope="module")
def muct_slice(tmp_path_factory, shared_dir) -> Path:
    """The first 90 faces of the MUCT table plus two bad rows (a short row, a coordinate that is
    not a number): 90 faces and 2 skipped rows."""
    lines = (shared_dir / "muct" / "muct68.csv").read_text(encoding="utf-8").splitlines()
    bad_short = "i999qa-fn,0,1,2,3"
    cells = lines[1].split(",")
    cells[0], cells[5] = "i998qa-fn", "abc"
    path = tmp_path_factory.mktemp("muct") / "slice.csv"
    path.write_text("\n".join(lines[:46] + [bad_short] + lines[46:91] + [",".join(cells)]) + "\n", encoding="utf-8")
    return path


def _same(a, b) -> None:
    """Two datasets equal row by row, every column but the times (NaN equal to NaN)."""
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for col in a.columns:
        if col in TIMES:
            continue
        x, y = a[col].to_numpy(), b[col].to_numpy()
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), col
        else:
            assert [None if (isinstance(v, float) and math.isnan(v)) else v for v in x] == \
                   [None if (isinstance(v, float) and math.isnan(v)) else v for v in y], col


@pytest.mark.slow
def test_muct_slice_rows_are_the_library_fits(scheduler, muct_slice, model, tmp_path):
    """90 faces, each row the Fitter's result for its per-face sub-scheme; the 2 bad rows are
    error rows naming file and line; 4 units of 25 rows + the skipped rows' unit."""
    from candidefit.evaluation.muct_data import read_muct
    from candidefit.fit.fitter import Fitters
    from candidefit.fit.schemes import muct68

    warned: list[str] = []
    s = batch.run([muct_slice], tmp_path / "out", BatchConfig(chunk_size=25), scheduler=scheduler, model=model,
                  hooks=batch.BatchHooks(warn=warned.append))
    assert (s.faces, s.failures, s.units, s.units_run, s.workers) == (90, 2, 5, 5, 2)
    assert warned == []  # the 2 bad rows are reported once, by their error rows (s.failed), not also warned
    assert len(s.failed) == 2 and all(line.startswith(f"{muct_slice}:") for line in s.failed)
    df = batch.read(tmp_path / "out")
    assert len(df) == 92
    import pandas as pd

    plain = pd.read_parquet(tmp_path / "out")  # the manifest (_manifest.json) is no data to pyarrow
    assert len(plain) == 92 and set(plain.columns) == set(df.columns)
    assert sorted(p.name for p in (tmp_path / "out").glob("input=*/part-*.parquet")) == \
        [f"part-{k:05d}.parquet" for k in range(5)]
    shape_cols = [f"SU{k}" for k in range(14)]
    anim_cols = list(model.animation_unit_ids)
    assert list(df.columns[df.columns.get_loc("SU0"):][:79]) == shape_cols + anim_cols
    assert anim_cols[:2] == ["AUV0", "AUV11"] and "FAP3" in anim_cols
    errors = df[df.error.notna()]
    assert errors.line.tolist() == [47, 93] and errors.face.tolist() == [-1, -1]
    assert errors.error.str.startswith(f"{muct_slice}:").all()
    faces = df[df.error.isna()]
    data = read_muct(muct_slice, warn=lambda _m: None)
    assert faces.item.tolist() == [f.name for f in data.faces]
    fitters, scheme = Fitters(model), muct68()
    for k in (0, 1, 44, 89):
        f = data.faces[k]
        res = fitters.get(f.scheme(scheme)).fit(f.landmarks, image_size=f.image_size)
        row = faces.iloc[k]
        assert [row[c] for c in shape_cols] == pytest.approx(res.parameters.s.tolist(), abs=1e-12)
        assert [row[c] for c in anim_cols] == pytest.approx(res.parameters.a.tolist(), abs=1e-12)
        assert row.e_flip == res.diagnostics.e_flip and row.mse_px2 == pytest.approx(res.diagnostics.mse_px2, rel=1e-12)
        assert row.yaw_deg == pytest.approx(res.pose.to_dict()["yaw"], abs=1e-9)
    assert faces.converged.all() and (faces.e_flip == 0).all()

    # the same command again: nothing to do, the same dataset
    again = batch.run([muct_slice], tmp_path / "out", BatchConfig(chunk_size=25), scheduler=scheduler, model=model,
                      hooks=batch.BatchHooks(warn=lambda _m: None))
    assert (again.units_run, again.faces, again.faces_run) == (0, 90, 0)
    _same(batch.read(tmp_path / "out"), df)

    # other settings: refused with one line naming what differs; nothing touched
    with pytest.raises(InputError, match=r"other settings \(options.method 'DLT-S-lambda' there, 'A6-WP' now\)") \
            as exc:
        batch.run([muct_slice], tmp_path / "out", BatchConfig(chunk_size=25), scheduler=scheduler, model=model,
                  method="A6-WP")
    assert exc.value.param == "out" and "\n" not in str(exc.value)
    _same(batch.read(tmp_path / "out"), df)


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "candidefit", "batch", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


@pytest.mark.slow
def test_killed_and_resumed_run_equals_an_uninterrupted_one(scheduler, muct_slice, model, tmp_path):
    """SIGKILL of the whole run (client and its local cluster) after some partitions; the same
    command finishes the rest; the dataset equals the uninterrupted run's row by row."""
    ref = tmp_path / "ref"
    batch.run([muct_slice], ref, BatchConfig(chunk_size=10), scheduler=scheduler, model=model,
              hooks=batch.BatchHooks(warn=lambda _m: None))
    expected = batch.read(ref)
    out = tmp_path / "out"
    args = (str(muct_slice), "-o", str(out), "--workers", "2", "--chunk-size", "10", "--no-progress")
    p = _cli(*args)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None and len(list(out.glob("input=*/part-*.parquet"))) < 2:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)
    p.communicate()
    done_at_kill = len(list(out.glob("input=*/part-*.parquet")))
    assert 2 <= done_at_kill < 10, "the run must be killed halfway"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _group_alive(p.pid):
        time.sleep(0.1)
    assert not _group_alive(p.pid)
    r = _cli(*args)
    stdout, stderr = r.communicate(timeout=180)
    assert r.returncode == 1, stderr  # the 2 bad rows
    assert "batch: 90 faces, 2 failures" in stdout
    assert f"(10 units); this run: {10 - done_at_kill} units, " in stdout
    _same(batch.read(out), expected)
    assert not list(out.rglob(".candidefit-tmp-*"))
    deadline = time.monotonic() + 10  # the run ended: its fork server and workers too
    while time.monotonic() < deadline and _group_alive(r.pid):
        time.sleep(0.1)
    assert not _group_alive(r.pid)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _children() -> set[int]:
    import psutil

    return {c.pid for c in psutil.Process().children(recursive=True) if c.is_running()
            and c.status() != "zombie"}


@pytest.mark.slow
def test_local_cluster_is_shut_down_on_success_and_on_interrupt(scheduler, muct_slice, model, tmp_path):
    """Without a scheduler run() starts 2 local workers and leaves no process behind (but the fork
    server, one per process), also when interrupted (KeyboardInterrupt from the progress callback);
    the interrupted run resumes."""
    from candidefit.batch.runner import start_fork_server

    start_fork_server()
    before = _children()
    lines: list[str] = []
    s = batch.run([muct_slice], tmp_path / "a", BatchConfig(chunk_size=45), workers=2, model=model,
                  hooks=batch.BatchHooks(warn=lambda _m: None, report=lines.append))
    assert s.workers == 2 and s.faces == 90 and len(s.memory_per_worker_mb) == 2
    assert all(30 < mb < 2000 for mb in s.memory_per_worker_mb)
    assert lines[0].startswith("cluster: tcp://127.0.0.1:")
    assert lines[1] in ("dashboard: not available (pip install bokeh)",) or lines[1].startswith("dashboard: http")
    assert _wait_no_children(before)

    calls = []
    ended = subprocess.Popen(["true"])
    ended.wait()
    dead = ended.pid
    left = tmp_path / "b" / "_overlays" / "x" / f"{TMP_PREFIX}{dead}-abc.png"  # a killed worker's file

    def interrupt(done, total):
        calls.append(done)
        if done > 0:
            left.parent.mkdir(parents=True)
            left.write_bytes(b"half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.run([muct_slice], tmp_path / "b", BatchConfig(chunk_size=45), workers=1, model=model,
                  hooks=batch.BatchHooks(warn=lambda _m: None, progress=interrupt))
    assert _wait_no_children(before)
    assert len(list((tmp_path / "b").glob("input=*/part-*.parquet"))) == 1
    assert not left.exists()  # removed when the interruption ended the run
    left.parent.rmdir()
    s = batch.run([muct_slice], tmp_path / "b", BatchConfig(chunk_size=45), scheduler=scheduler, model=model,
                  hooks=batch.BatchHooks(warn=lambda _m: None))
    assert (s.units_run, s.faces) == (2, 90)
    _same(batch.read(tmp_path / "b"), batch.read(tmp_path / "a"))


@pytest.mark.slow
def test_a_script_without_a_main_guard_runs_once(dask_env, muct_slice, model_path, tmp_path):
    """A script calling batch.run at its top level (no ``if __name__ == "__main__":``) works, and its
    top level runs once: the fork server's workers do not run the client's script again."""
    script = tmp_path / "unguarded.py"
    script.write_text("import candidefit\nimport candidefit.batch as b\n"
                      "print('top level ran', flush=True)\n"
                      f"m = candidefit.load_model({str(model_path)!r})\n"
                      f"s = b.run([{str(muct_slice)!r}], {str(tmp_path / 'out')!r}, b.BatchConfig(chunk_size=45), "
                      "workers=2, model=m, hooks=b.BatchHooks(warn=lambda m: None))\n"
                      "print('faces', s.faces)\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["top level ran", "faces 90"], r.stdout


def _wait_no_children(before: set[int], seconds: float = 10) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not (_children() - before):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line(dask_env, muct_slice, model, tmp_path, monkeypatch):
    import candidefit.batch.runner as runner

    monkeypatch.setattr(runner, "SCHEDULER_TIMEOUT_S", 1.0)
    with pytest.raises(InputError, match=r"^scheduler tcp://127.0.0.1:9: cannot reach it: ") as exc:
        batch.run([muct_slice], tmp_path / "o", scheduler="tcp://127.0.0.1:9", model=model,
                  hooks=batch.BatchHooks(warn=lambda _m: None))
    assert exc.value.param == "scheduler" and "\n" not in str(exc.value)


@pytest.mark.slow
def _annotated(shared_dir: Path, folder: Path) -> Path:
    """A copy of the shared annotated face (einstein.pts and its photo) in ``folder``, outside the
    shared photos' folder (an input there is planned as the folder's); the .pts."""
    import shutil

    folder.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder)
    return Path(shutil.copy(shared_dir / "images" / "einstein.pts", folder))


def test_photos_landmarks_video_and_bad_inputs(scheduler, shared_dir, model, tmp_path):
    """The shared photos (a folder: 4 photos, one face each, 2 of them fitted from the .pts beside
    them), an annotated face (.pts with its photo), a 3-frame video every 2nd frame, a broken photo
    and a missing file: every face fitted, the 2 bad inputs error rows; --retry-failed reruns only
    their 2 units."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.pipeline import fit_image

    img = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (img.shape[1], img.shape[0]))
    for _ in range(3):
        w.write(img)
    w.release()
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    pts = _annotated(shared_dir, tmp_path / "annotated")
    inputs = [shared_dir / "images", pts, video, broken, tmp_path / "missing.png"]
    out = tmp_path / "out"
    s = batch.run(inputs, out, BatchConfig(every=2, overlays=True), scheduler=scheduler, model=model,
                  hooks=batch.BatchHooks(warn=lambda _m: None))
    df = batch.read(out)
    overlays = sorted(p.name for p in (out / "_overlays").rglob("*_overlay.png"))
    assert overlays == ["biden_overlay.png", "einstein_overlay.png", "einstein_overlay.png", "image_0010_overlay.png",
                        "obama_overlay.png"]  # the folder's 4 and the annotated face's (its own input folder)
    assert (s.faces, s.failures) == (4 + 1 + 2, 2)
    photos = df[df.source == str(shared_dir / "images")]  # the photos detected, then those with a .pts
    assert [Path(p).name for p in photos.item] == ["biden.jpg", "obama.jpg", "einstein.jpg", "image_0010.png"]
    assert (photos.face == 0).all() and photos.error.isna().all()
    assert (photos.score.iloc[:2] > 0.05).all() and photos.n_detected.iloc[2:].isna().all()
    annotated = df[df.source == str(pts)].iloc[0]
    expected = fit_image(pts.with_suffix(".jpg"), landmarks=read_landmarks(pts), model=model)
    assert annotated["SU0"] == pytest.approx(expected.faces[0].result.parameters.s[0], abs=1e-12)
    frames = df[df.source == str(video)]
    assert frames.frame.tolist() == [0, 2] and (frames.face == 0).all()
    bad = df[df.error.notna()]
    assert sorted(Path(p).name for p in bad.source) == ["broken.jpg", "missing.png"]
    assert any("no such file" in e for e in bad.error)
    assert s.failed and all(line.count(str(tmp_path)) == 1 for line in s.failed)

    again = batch.run(inputs, out, BatchConfig(every=2), scheduler=scheduler, model=model, retry_failed=True,
                      hooks=batch.BatchHooks(warn=lambda _m: None))
    assert (again.units_run, again.faces, again.failures) == (2, 7, 2)
    _same(batch.read(out), df)


def test_cli_reports_a_bad_input_once_beside_a_good_one(scheduler, shared_dir, tmp_path, capsys):
    """``candidefit batch GOOD MISSING``: the missing file is one error line naming it (the
    failure row), not also a warning; exit 1 (some faces, some failures)."""
    from candidefit.cli.app import main

    gone = tmp_path / "gone.pts"
    rc = main(["batch", str(shared_dir / "images" / "einstein.pts"), str(gone), "--image-size", "817", "1024",
               "-o", str(tmp_path / "o"), "--scheduler", scheduler, "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.count(str(gone)) == 1 and f"candidefit: error: {gone}: no such file or folder" in err
    assert "candidefit: warning: " not in err
    # nothing to fit at all: still one error, naming the file, and nothing written
    rc = main(["batch", str(gone), "-o", str(tmp_path / "o2"), "--scheduler", scheduler, "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count(str(gone)) == 1 and not (tmp_path / "o2").exists()


@pytest.mark.slow
def test_cli_json_summary_and_exit_status(scheduler, muct_slice, tmp_path, capsys):
    """``candidefit batch --json``: one JSON object (the summary); exit 1 when some rows failed."""
    import json

    from candidefit.cli.app import main

    rc = main(["batch", str(muct_slice), "-o", str(tmp_path / "o"), "--scheduler", scheduler, "--chunk-size", "50",
               "--json"])
    captured = capsys.readouterr()
    assert rc == 1
    d = json.loads(captured.out)
    assert (d["faces"], d["failures"], d["units"], d["workers"]) == (90, 2, 3, 2)
    assert captured.err.count("candidefit: error: ") == 2 and captured.err.count("candidefit: warning: ") == 0
    assert captured.err.count(str(muct_slice)) == 2  # each bad row once, naming the file
    rc = main(["batch", str(muct_slice), "-o", str(tmp_path / "o"), "--scheduler", scheduler, "--chunk-size", "10"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "settings (chunk_size 50 there, 10 now)" in err and "--restart" in err and "--output" not in err


def test_cli_json_interrupted_prints_the_partial_summary(scheduler, muct_slice, tmp_path, capsys, monkeypatch):
    """``batch --json`` interrupted after its first partition: exit 130 and exactly one JSON object,
    the partial summary (complete false, interrupted_by, what the dataset holds then)."""
    import json

    import candidefit.batch.runner as runner
    from candidefit.cli.app import main

    def interrupt(_data):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "partition_warnings", interrupt)
    rc = main(["batch", str(muct_slice), "-o", str(tmp_path / "o"), "--scheduler", scheduler, "--chunk-size", "45",
               "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 130
    assert (d["complete"], d["interrupted_by"], d["output"], d["units"]) == (False, "SIGINT", str(tmp_path / "o"), 3)
    parts = list((tmp_path / "o").glob("input=*/part-*.parquet"))
    assert len(parts) == 1 == d["units_run"] and d["faces"] == d["faces_run"] and d["faces"] + d["failures"] > 0
    import pyarrow.parquet as pq

    rows = pq.read_table(parts[0]).to_pylist()
    assert d["faces"] == sum(1 for r in rows if r["error"] is None and r["face"] is not None and r["face"] >= 0)


# ------------------------------------------------------------------ without Dask (core too)


def test_plan_of_every_kind_of_input(muct_slice, shared_dir, tmp_path):
    """A table in chunks plus its skipped rows, a folder of photos, a landmark file with the
    photo beside it, a missing file and an unknown extension (a failed unit each; its error is
    the unit's, reported once by the failure rows, not also warned about); an input given twice
    is planned once; partition names are stable and unique."""
    (tmp_path / "notes.txt").write_text("x")
    warned: list[str] = []
    pts = _annotated(shared_dir, tmp_path / "annotated")
    inputs = [muct_slice, shared_dir / "images", pts, tmp_path / "gone.jpg", tmp_path / "notes.txt", muct_slice]
    units = plan_units(inputs, BatchConfig(chunk_size=25), warned.append)
    kinds = [type(u) for u in units]
    assert kinds == [MuctChunk] * 4 + [SkippedRows] + [PhotoChunk] * 2 + [LandmarkChunk] * 2 + [
        LandmarkFile, FailedInput, FailedInput]
    assert [u.n_items for u in units[:5]] == [25, 25, 25, 15, 2]
    assert [u.chunk for u in units[:5]] == [0, 1, 2, 3, 4]
    assert units[4].skipped[0][:2] == (47, "i999qa-fn")
    # a folder of 4 photos: one a unit (spread over the workers); 2 with a .pts beside them fitted from it
    assert [[Path(f).name for f in u.files] for u in units[5:9]] == [["biden.jpg"], ["obama.jpg"],
                                                                     ["einstein.pts"], ["image_0010.pts"]]
    assert units[7].images == (str(shared_dir / "images" / "einstein.jpg"),)
    assert units[9].image == str(pts.with_suffix(".jpg"))
    assert units[10].message == f"{tmp_path / 'gone.jpg'}: no such file or folder"
    assert "not a photo, video, landmark file" in units[11].message
    assert warned == [f"{shared_dir / 'images'}: skipped 1 file (not a photo, video or landmark file by its "
                      "extension, or candidefit's NAME_overlay.png): README.md"]
    assert units[10].planned_errors == (units[10].message,) and units[5].planned_errors == ()
    assert units[4].planned_errors[0].startswith(f"{muct_slice}:47: ")
    assert len({u.key for u in units}) == len(units)
    assert units[0].key == f"input={input_slug(str(muct_slice))}/part-00000.parquet"
    slug = input_slug(str(muct_slice))
    assert slug.startswith("slice.csv-") and len(slug) == len("slice.csv-") + 8
    other = tmp_path / "x" / "slice.csv"
    assert input_slug(str(other)) != slug and input_slug(str(other)).startswith("slice.csv-")
    with pytest.raises(InputError, match="no input given") as exc:
        plan_units([], BatchConfig(), warned.append)
    assert exc.value.param == "inputs"
    from candidefit.batch import DetectorSpec

    with pytest.raises(InputError, match="detector must be one of") as exc:
        DetectorSpec("nope").validated()
    assert exc.value.param == "detector" and DetectorSpec("mediapipe").validated().name == "mediapipe"


def test_unit_rows_are_the_library_fits(muct_slice, shared_dir, model):
    """A MUCT chunk's rows: each face's Fitter result for its available points; skipped rows and
    a failed input as error rows; a landmark file with only an image size fitted by fit_image,
    without one an error row naming image_size."""
    from candidefit.evaluation.muct_data import read_muct
    from candidefit.fit.fitter import Fitters
    from candidefit.fit.schemes import muct68
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.pipeline import fit_image

    config = BatchConfig(chunk_size=30)
    units = plan_units([muct_slice], config, lambda _m: None)
    state = WorkerState(model)
    rows = units[2].rows(state, config)  # faces 60-89: one with unavailable points among them?
    faces = read_muct(muct_slice, warn=lambda _m: None).faces[60:90]
    assert [r["item"] for r in rows] == [f.name for f in faces] and [r["row"] for r in rows] == list(range(30))
    fitters = Fitters(model)
    for r, f in zip(rows, faces, strict=True):
        res = fitters.get(f.scheme(muct68())).fit(f.landmarks, image_size=f.image_size)
        assert r["error"] is None and r["face"] == 0 and r["line"] == f.line
        assert [r[f"SU{k}"] for k in range(14)] == res.parameters.s.tolist()
        assert [r[a] for a in model.animation_unit_ids] == res.parameters.a.tolist()
        assert r["e_flip"] == res.diagnostics.e_flip and r["mse_px2"] == res.diagnostics.mse_px2
        assert r["box_x0"] == np.nanmin(f.landmarks[:, 0]) and r["box_y1"] == np.nanmax(f.landmarks[:, 1])
    assert any(not f.available.all() for f in faces)  # sub-schemes were used
    skipped = units[-1].rows(state, config)
    assert [(r["line"], r["face"]) for r in skipped] == [(47, -1), (93, -1)]
    assert skipped[0]["error"] == f"{muct_slice}:47: 5 columns, the header has 138"
    assert skipped[1]["error"] == f"{muct_slice}:93: y01 'abc' is not a number"
    assert math.isnan(skipped[0]["SU0"]) and skipped[0]["e_flip"] is None

    pts = shared_dir / "images" / "einstein.pts"
    sized = LandmarkFile("x", str(pts), 0, image=None, image_size=(600, 800))
    (row,) = sized.rows(state, config)
    expected = fit_image(None, landmarks=read_landmarks(pts), image_size=(600, 800), model=model).faces[0].result
    assert row["error"] is None and row["SU0"] == expected.parameters.s[0] and row["face"] == 0
    (row,) = LandmarkFile("x", str(pts), 0).rows(state, config)
    assert row["error"] == f"{pts}: no photo of the same name beside the landmark file, and no image_size given"
    (row,) = FailedInput("y", "/no/such", 0, message="/no/such: no such file or folder").rows(state, config)
    assert (row["source"], row["face"], row["error"]) == ("/no/such", -1, "/no/such: no such file or folder")


def test_muct_rows_grouped_by_subject_share_one_shape_per_person(muct_slice, model):
    """``group="subject"``: each person's faces (a subject, its mirrored copies apart) in one
    unit, fitted by ``Fitter.fit_person``: their rows hold its shared shape and per-face results,
    ``person`` names it; a face alone keeps its own fit."""
    from candidefit.batch.plan import muct_person
    from candidefit.evaluation.muct_data import read_muct
    from candidefit.fit.fitter import Fitters
    from candidefit.fit.person import PersonView
    from candidefit.fit.schemes import muct68

    config = BatchConfig(chunk_size=30, group="subject")
    chunks = [u for u in plan_units([muct_slice], config, lambda _m: None) if isinstance(u, MuctChunk)]
    faces = {f.name: f for f in read_muct(muct_slice, warn=lambda _m: None).faces}
    assert sorted(n for u in chunks for n in u.names) == sorted(faces)
    by_person: dict = {}
    for u in chunks:
        assert len(u.names) >= 30 or u is chunks[-1]
        for name, person in zip(u.names, u.persons, strict=True):
            assert person == muct_person(name) and person is not None
            by_person.setdefault(person, set()).add(u.chunk)
    assert len(by_person) >= 5 and all(len(c) == 1 for c in by_person.values())  # a person in one unit
    state = WorkerState(model)
    rows = {r["item"]: r for u in chunks for r in u.rows(state, config)}
    fitters = Fitters(model)
    for person in by_person:
        group = [f for f in faces.values() if muct_person(f.name) == person]
        views = [PersonView(f.landmarks, f.image_size, f.scheme(muct68()), f.name) for f in group]
        joint = fitters.get(views[0].scheme).fit_person(views)
        for f, res in zip(group, joint.results, strict=True):
            r = rows[f.name]
            assert r["person"] == (None if f.name in joint.left_out else person) and r["error"] is None
            assert [r[f"SU{k}"] for k in range(14)] == res.parameters.s.tolist()
            assert [r[a] for a in model.animation_unit_ids] == res.parameters.a.tolist()
            assert r["mse_px2"] == res.diagnostics.mse_px2 and r["line"] == f.line
    shared = [r for r in rows.values() if r["person"] == "i000"]
    assert len(shared) == 15 and len({tuple(r[f"SU{k}"] for k in range(14)) for r in shared}) == 1
    assert BatchConfig(group="subject").fingerprint() != BatchConfig().fingerprint()
    assert "group" not in BatchConfig().fingerprint_fields()  # older datasets keep their fingerprint
    from candidefit.batch.runner import _checked

    with pytest.raises(InputError, match="group must be 'subject', got 'session'"):
        _checked(BatchConfig(group="session"), None, "unused", {})


def test_cli_group_names_the_flag(dask_env, muct_slice, tmp_path, capsys):
    from candidefit.cli.app import main

    assert main(["batch", str(muct_slice), "--group", "session", "-o", str(tmp_path / "o"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "candidefit: error: --group must be 'subject', got 'session'"]
    assert not (tmp_path / "o").exists()


def test_grouped_partitions_have_the_person_column(muct_slice, model):
    pytest.importorskip("pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    from candidefit.batch.work import run_unit

    for group, names in ((None, []), ("subject", ["person"])):
        config = BatchConfig(chunk_size=30, group=group)
        unit = plan_units([muct_slice], config, lambda _m: None)[-1]  # the skipped rows: no fit needed
        table = pq.read_table(pa.BufferReader(run_unit(unit, config, model)))
        assert [c for c in table.column_names if c == "person"] == names


def test_fingerprint_and_manifest(tmp_path):
    """The fingerprint changes with what changes the rows, not with the output or the overlays;
    the manifest round-trips, keeps the units of an earlier plan, and a foreign one is refused;
    removing a dataset removes only its own files."""
    from candidefit.batch.runner import _check_fingerprint
    from candidefit.fit.options import FitOptions

    base = BatchConfig()
    assert base.fingerprint() == BatchConfig(out="elsewhere", overlays=True).fingerprint()
    for other in (BatchConfig(options=FitOptions(method="A6-WP")), BatchConfig(every=2), BatchConfig(chunk_size=10),
                  BatchConfig(all_faces=True), BatchConfig(min_score=0.5),
                  BatchConfig(detector=batch.DetectorSpec("mediapipe"))):
        assert other.fingerprint() != base.fingerprint()
    a = PhotoChunk("a-1", "a.jpg", 0, files=("a.jpg",))
    b = PhotoChunk("b-2", "b.jpg", 0, files=("b.jpg",))
    m1 = write_manifest(tmp_path, base.fingerprint(), base.fingerprint_fields(), [a, b], None)
    m2 = write_manifest(tmp_path, base.fingerprint(), base.fingerprint_fields(), [b], m1)
    assert [u["key"] for u in m2["units"]] == [b.key, a.key] and load_manifest(tmp_path) == m2
    other = BatchConfig(every=3)
    with pytest.raises(InputError, match=r"other settings \(every 1 there, 3 now\)") as exc:
        _check_fingerprint(tmp_path, m2, other.fingerprint(), other.fingerprint_fields())
    assert exc.value.param == "out"
    scored = BatchConfig(min_score=5.0)  # a setting given there only reads "not set" now, not None
    with pytest.raises(InputError, match=r"other settings \(min_score 5.0 there, not set now\)"):
        _check_fingerprint(tmp_path, {"fingerprint": scored.fingerprint(), "settings": scored.fingerprint_fields()},
                           base.fingerprint(), base.fingerprint_fields())
    (tmp_path / a.key).parent.mkdir()
    (tmp_path / a.key).write_bytes(b"")
    (tmp_path / "mine.txt").write_text("kept")
    overlays = tmp_path / "_overlays" / "a-1"
    overlays.mkdir(parents=True)
    with FileSet(overlays, "a.json") as fs:  # a photo's output set, as write_outputs makes it
        fs.temp("a_overlay.png").write_bytes(b"png")
        fs.commit({"candidefit_version": "0", "outputs": {"files": fs.listing()}})
    assert done_keys(tmp_path) == {a.key}
    remove_dataset(tmp_path, None)  # no manifest: nothing is removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["_manifest.json", "_overlays", "input=a-1", "mine.txt"]
    (overlays / "a_overlay.png").write_bytes(b"the user's edit")  # refused, nothing removed
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    with pytest.raises(InputError, match=r"a_overlay\.png: changed since candidefit wrote it"):
        remove_dataset(tmp_path, m2)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == before
    (overlays / "a_overlay.png").write_bytes(b"png")
    (overlays / "notes.txt").write_text("mine")  # a user's file among the overlays stays, with its folder
    remove_dataset(tmp_path, m2)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "_overlays", "_overlays/a-1", "_overlays/a-1/notes.txt", "mine.txt"]
    (tmp_path / MANIFEST).write_text('{"format": "something else"}')
    with pytest.raises(InputError, match="not a candidefit batch manifest"):
        load_manifest(tmp_path)


# ------------------------------------------------------------------ videos in frame ranges


@pytest.fixture(scope="module")
def small_clip(shared_dir, tmp_path_factory):
    """11 frames (Motion-JPEG AVI) of obama.jpg's face, cropped and halved, moved 2 px a frame;
    and an MPEG-4 Part 2 copy (key frames every few frames: seeking decodes from one)."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from videos import shifted_clip

    img = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[60:520, 240:760]
    img = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    folder = tmp_path_factory.mktemp("video")
    avi = shifted_clip(img, 11, folder / "clip.avi")
    mp4 = folder / "clip.mp4"
    w = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 10, (img.shape[1], img.shape[0]))
    for k in range(11):
        w.write(np.roll(img, 2 * k, axis=1))
    w.release()
    return avi, mp4


def _video_rows(units, state, config):
    return [{k: v for k, v in r.items() if k not in TIMES + ("chunk", "row")}
            for u in units for r in u.rows(state, config)]


def test_a_video_is_cut_into_frame_ranges_whose_rows_are_the_whole_videos(small_clip, model):
    """11 frames in units of 3 (every 2nd frame): ranges 0-3, 3-6, 6-end; the frames and their
    counts add up; read in partition order their rows are the rows of the whole video (the one
    unit of earlier releases), for a Motion-JPEG and an MPEG-4 file."""
    from candidefit.batch.units import VideoFile, VideoRange

    state = WorkerState(model)
    for clip in small_clip:
        config = BatchConfig(every=2, video_chunk=3)
        units = plan_units([clip], config, lambda _m: None)
        assert [type(u) for u in units] == [VideoRange] * 3
        assert [(u.chunk, u.start, u.stop) for u in units] == [(0, 0, 3), (1, 3, 6), (2, 6, None)]
        assert [u.n_items for u in units] == [2, 1, 3] and len({u.key for u in units}) == 3
        whole = VideoFile(units[0].input, str(clip), 0, every=2, frames=11)
        assert whole.n_items == sum(u.n_items for u in units) == 6
        expected = _video_rows([whole], state, config)
        assert [r["frame"] for r in expected] == [0, 2, 4, 6, 8, 10] and all(r["face"] == 0 for r in expected)
        got = _video_rows(units, state, config)
        assert len(got) == 6
        for a, b in zip(got, expected, strict=True):
            assert a.keys() == b.keys()
            assert all(a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
                       for k in a), clip
    # t_read_s: each row's decoding time since the frame fitted before it (the skipped frame too)
    reads = [r["t_read_s"] for r in units[2].rows(state, config)]
    assert len(reads) == 3 and all(0 < t < 2 for t in reads), reads
    # a range past the end of the frames (a container that declares too many): no rows, no error
    past = VideoRange(units[0].input, str(small_clip[0]), 3, every=1, frames=20, start=15, stop=None)
    assert past.rows(state, BatchConfig()) == []
    # the default: 3,000 frames a unit; the fingerprint is that of earlier releases
    assert [(u.start, u.stop) for u in plan_units([small_clip[0]], BatchConfig(), lambda _m: None)] == [(0, None)]
    assert "video_chunk" not in BatchConfig().fingerprint_fields()
    assert BatchConfig(video_chunk=3).fingerprint() != BatchConfig().fingerprint()


def test_video_ranges_resume_and_an_old_whole_video_partition_is_kept(scheduler, small_clip, model, tmp_path):
    """On the cluster: the ranges' partitions; one removed (a run killed before it was written) is
    the only unit the same command runs again, and the dataset is the same row by row. A dataset
    of an earlier release (the video as one VideoFile unit) resumes as it was made: nothing run,
    no range added beside its partition."""
    from candidefit.batch.units import VideoFile
    from candidefit.batch.work import run_unit

    clip = small_clip[1]
    out = tmp_path / "ranges"
    kw = dict(scheduler=scheduler, model=model, hooks=batch.BatchHooks(warn=lambda _m: None))
    first = batch.run([clip], out, BatchConfig(every=2, video_chunk=3), **kw)
    assert (first.units, first.units_run, first.faces, first.failures) == (3, 3, 6, 0)
    df = batch.read(out)
    assert df.frame.tolist() == [0, 2, 4, 6, 8, 10] and df.chunk.tolist() == [0, 0, 1, 2, 2, 2]
    (out / f"input={input_slug(str(clip))}" / "part-00001.parquet").unlink()
    again = batch.run([clip], out, BatchConfig(every=2, video_chunk=3), **kw)
    assert (again.units_run, again.faces) == (1, 6)
    _same(batch.read(out), df)

    old = tmp_path / "old"
    config = BatchConfig(every=2)
    whole = VideoFile(input_slug(str(clip)), str(clip), 0, every=2, frames=11)
    write_manifest(old, config.fingerprint(), config.fingerprint_fields(), [whole], None)
    (old / whole.key).parent.mkdir(parents=True)
    (old / whole.key).write_bytes(run_unit(whole, config, model))
    resumed = batch.run([clip], old, BatchConfig(every=2), scheduler=scheduler, model=model,
                        hooks=batch.BatchHooks(warn=lambda _m: None))
    assert (resumed.units, resumed.units_run, resumed.faces) == (1, 0, 6)
    assert [e["kind"] for e in load_manifest(old)["units"]] == ["VideoFile"]
    assert batch.read(old).frame.tolist() == [0, 2, 4, 6, 8, 10]


def test_resume_keeps_the_photo_chunks_of_an_earlier_plan(shared_dir, tmp_path):
    """A folder that an earlier run planned as one unit of 4 photos (its manifest's part-00000
    holds 4 items) is planned so again on resuming, so the partition on disk means the same
    photos; a folder the manifest does not know keeps today's plan (a photo a unit)."""
    import shutil

    from candidefit.batch.plan import keep_file_chunks

    for name in ("biden.jpg", "einstein.jpg", "image_0010.png", "obama.jpg"):  # without their .pts
        shutil.copy(shared_dir / "images" / name, tmp_path)
    units = plan_units([tmp_path], BatchConfig(), lambda _m: None)
    assert [u.n_items for u in units] == [1, 1, 1, 1]
    old = [{"key": units[0].input_key(0), "kind": "PhotoChunk", "items": 4}]
    kept = keep_file_chunks(units, old)
    assert len(kept) == 1 and kept[0].key == units[0].key
    assert kept[0].files == tuple(f for u in units for f in u.files)
    old3 = [{"key": units[0].input_key(0), "kind": "PhotoChunk", "items": 3}]
    assert [u.n_items for u in keep_file_chunks(units, old3)] == [3, 1]
    assert keep_file_chunks(units, [{"key": "input=other/part-00000.parquet", "kind": "PhotoChunk",
                                      "items": 8}]) == units


@pytest.mark.parametrize(("config", "param", "message"), [
    (BatchConfig(min_score="x"), "min_score", "min_score must be a real number, got 'x'"),
    (BatchConfig(min_score=math.nan), "min_score", "min_score must be a finite number, got nan"),
    (BatchConfig(max_pixels=-1), "max_pixels", "max_pixels must be a whole number >= 0 (0: no limit), got -1"),
    (BatchConfig(max_pixels=2.5), "max_pixels", "max_pixels must be a whole number >= 0 (0: no limit), got 2.5"),
])
def test_bad_search_settings_refused_before_anything(dask_env, shared_dir, tmp_path, config, param, message):
    """min_score / max_pixels are checked before the plan, the folder or a cluster: one InputError
    naming the parameter, nothing made."""
    with pytest.raises(InputError) as err:
        batch.run([str(shared_dir / "images" / "obama.jpg")], tmp_path / "o", config, workers=1)
    assert (err.value.message, err.value.param) == (message, param)
    assert not (tmp_path / "o").exists()


def test_hooks_must_be_batch_hooks(dask_env, shared_dir, tmp_path):
    with pytest.raises(InputError) as err:
        batch.run([str(shared_dir / "images" / "obama.jpg")], tmp_path / "o", hooks=print)  # type: ignore[arg-type]
    assert err.value.param == "hooks"
    assert err.value.message == ("hooks must be a BatchHooks, e.g. BatchHooks(progress=print), "
                                 "got builtin_function_or_method")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, message", [
    (["--min-score", "nan"], "--min-score must be a finite number, got nan"),
    (["--upsample", "9"], "--upsample must be an integer from 0 to 4 (or a list of them), got 9"),
    (["--detector", "mediapipe", "--cnn"], "--cnn is a setting of the dlib detector, not of mediapipe"),
])
def test_cli_detection_options_refused_before_any_row(dask_env, shared_dir, tmp_path, capsys, args, message):
    """batch checks the detection options once, by their flags, before any worker (not one failed
    row per photo in the library's words)."""
    from candidefit.cli.app import main

    out = tmp_path / "o"
    assert main(["batch", str(shared_dir / "images" / "obama.jpg"), *args, "-o", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"candidefit: error: {message}"]
    assert not out.exists()


def test_detector_spec_settings_checked_by_the_library(dask_env, shared_dir, tmp_path):
    with pytest.raises(InputError) as err:
        batch.run([str(shared_dir / "images" / "obama.jpg")], tmp_path / "o",
                  batch.BatchConfig(detector=batch.DetectorSpec(upsample=9)))
    assert err.value.param == "upsample" and not (tmp_path / "o").exists()
