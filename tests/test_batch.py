"""``candidefit batch`` / :mod:`candidefit.batch` on a real ``dask.distributed`` LocalCluster
(2 worker processes): a slice of the MUCT table and the shared photos into the Parquet
dataset; the rows equal the library's own fits; resume, exactly once after SIGKILL, a folder of
other settings refused, failures recorded and retried, no process left behind."""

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

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")
pytest.importorskip("pandas")
psutil = pytest.importorskip("psutil")

from candidefit import batch  # noqa: E402
from candidefit.errors import InputError  # noqa: E402

pytestmark = pytest.mark.slow

#: Columns that hold times (they differ between runs; every other column must not).
TIMES = ("t_read_s", "t_detection_s", "t_landmarks_s", "t_fit_s", "t_pose_s")


@pytest.fixture(scope="module")
def scheduler():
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


def test_muct_slice_rows_are_the_library_fits(scheduler, muct_slice, model, tmp_path):
    """90 faces, each row the Fitter's result for its per-face sub-scheme; the 2 bad rows are
    error rows naming file and line; 4 units of 25 rows + the skipped rows' unit."""
    from candidefit.evaluation.muct_data import read_muct
    from candidefit.fit.fitter import Fitters
    from candidefit.fit.schemes import muct68

    warned: list[str] = []
    s = batch.run([muct_slice], tmp_path / "out", scheduler=scheduler, chunk_size=25, model=model,
                  warn=warned.append)
    assert (s.faces, s.failures, s.units, s.units_run, s.workers) == (90, 2, 5, 5, 2)
    assert len(warned) == 2 and all(str(muct_slice) in w for w in warned)
    df = batch.read(tmp_path / "out")
    assert len(df) == 92
    assert sorted(p.name for p in (tmp_path / "out").glob("input=*/*.parquet")) == \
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
        assert [row[c] for c in shape_cols] == pytest.approx(res.shape.tolist(), abs=1e-12)
        assert [row[c] for c in anim_cols] == pytest.approx(res.animation.tolist(), abs=1e-12)
        assert row.e_flip == res.e_flip and row.mse_px2 == pytest.approx(res.mse_px2, rel=1e-12)
        assert row.yaw_deg == pytest.approx(res.pose_dict()["yaw"], abs=1e-9)
    assert faces.converged.all() and (faces.e_flip == 0).all()

    # the same command again: nothing to do, the same dataset
    again = batch.run([muct_slice], tmp_path / "out", scheduler=scheduler, chunk_size=25, model=model,
                      warn=lambda _m: None)
    assert (again.units_run, again.faces, again.faces_run) == (0, 90, 0)
    _same(batch.read(tmp_path / "out"), df)

    # other settings: refused with one line naming what differs; nothing touched
    with pytest.raises(InputError, match=r"other settings \(options.method 'DLT-S-lambda' there, 'A6-WP' now\)") \
            as exc:
        batch.run([muct_slice], tmp_path / "out", scheduler=scheduler, chunk_size=25, model=model, method="A6-WP")
    assert exc.value.param == "out" and "\n" not in str(exc.value)
    _same(batch.read(tmp_path / "out"), df)


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "candidefit", "batch", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def test_killed_and_resumed_run_equals_an_uninterrupted_one(scheduler, muct_slice, model, tmp_path):
    """SIGKILL of the whole run (client and its local cluster) after some partitions; the same
    command finishes the rest; the dataset equals the uninterrupted run's row by row."""
    ref = tmp_path / "ref"
    batch.run([muct_slice], ref, scheduler=scheduler, chunk_size=10, model=model, warn=lambda _m: None)
    expected = batch.read(ref)
    out = tmp_path / "out"
    args = (str(muct_slice), "-o", str(out), "--workers", "2", "--chunk-size", "10", "--no-progress")
    p = _cli(*args)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None and len(list(out.glob("input=*/*.parquet"))) < 2:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)
    p.communicate()
    done_at_kill = len(list(out.glob("input=*/*.parquet")))
    assert 2 <= done_at_kill < 10, "the run must be killed halfway"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _group_alive(p.pid):
        time.sleep(0.1)
    assert not _group_alive(p.pid)
    r = _cli(*args)
    stdout, stderr = r.communicate(timeout=180)
    assert r.returncode == 1, stderr  # the 2 bad rows
    assert "batch: 90 faces, 2 failures" in stdout
    assert f"({10} units, {10 - done_at_kill} run now)" in stdout
    _same(batch.read(out), expected)
    assert not list(out.rglob(".candidefit-tmp-*"))


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _children() -> set[int]:
    return {c.pid for c in psutil.Process().children(recursive=True) if c.is_running()
            and c.status() != psutil.STATUS_ZOMBIE}


def test_local_cluster_is_shut_down_on_success_and_on_interrupt(scheduler, muct_slice, model, tmp_path):
    """Without a scheduler run() starts 2 local workers and leaves no process behind, also when
    interrupted (KeyboardInterrupt from the progress callback); the interrupted run resumes."""
    before = _children()
    lines: list[str] = []
    s = batch.run([muct_slice], tmp_path / "a", workers=2, chunk_size=45, model=model, warn=lambda _m: None,
                  report=lines.append)
    assert s.workers == 2 and s.faces == 90 and len(s.memory_per_worker_mb) == 2
    assert all(30 < mb < 2000 for mb in s.memory_per_worker_mb)
    assert lines[0].startswith("cluster: tcp://127.0.0.1:")
    assert lines[1] in ("dashboard: not available (pip install bokeh)",) or lines[1].startswith("dashboard: http")
    assert _wait_no_children(before)

    calls = []

    def interrupt(done, total):
        calls.append(done)
        if done > 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.run([muct_slice], tmp_path / "b", workers=1, chunk_size=45, model=model, warn=lambda _m: None,
                  progress=interrupt)
    assert _wait_no_children(before)
    assert len(list((tmp_path / "b").glob("input=*/*.parquet"))) == 1
    s = batch.run([muct_slice], tmp_path / "b", scheduler=scheduler, chunk_size=45, model=model, warn=lambda _m: None)
    assert (s.units_run, s.faces) == (2, 90)
    _same(batch.read(tmp_path / "b"), batch.read(tmp_path / "a"))


def _wait_no_children(before: set[int], seconds: float = 10) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not (_children() - before):
            return True
        time.sleep(0.1)
    return False


def test_unreachable_scheduler_is_one_line(muct_slice, model, tmp_path, monkeypatch):
    import candidefit.batch.runner as runner

    monkeypatch.setattr(runner, "SCHEDULER_TIMEOUT_S", 1.0)
    with pytest.raises(InputError, match=r"^scheduler: cannot reach the Dask scheduler tcp://127.0.0.1:9: ") as exc:
        batch.run([muct_slice], tmp_path / "o", scheduler="tcp://127.0.0.1:9", model=model, warn=lambda _m: None)
    assert exc.value.param == "scheduler" and "\n" not in str(exc.value)


def test_photos_landmarks_video_and_bad_inputs(scheduler, shared_dir, model, tmp_path):
    """The shared photos (a folder: 4 photos, one face each), an annotated face (.pts with its
    photo), a 3-frame video every 2nd frame, a broken photo and a missing file: every face
    fitted, the 2 bad inputs error rows; --retry-failed reruns only their 2 units."""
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
    inputs = [shared_dir / "images", shared_dir / "images" / "einstein.pts", video, broken, tmp_path / "missing.png"]
    out = tmp_path / "out"
    s = batch.run(inputs, out, scheduler=scheduler, every=2, model=model, warn=lambda _m: None, overlays=True)
    df = batch.read(out)
    overlays = sorted(p.name for p in (out / "_overlays").rglob("*_overlay.png"))
    assert overlays == ["biden_overlay.png", "einstein_overlay.png", "einstein_overlay.png", "image_0010_overlay.png",
                        "obama_overlay.png"]  # the folder's 4 and the annotated face's (its own input folder)
    assert (s.faces, s.failures) == (4 + 1 + 2, 2)
    photos = df[df.source == str(shared_dir / "images")]
    assert [Path(p).name for p in photos.item] == ["biden.jpg", "einstein.jpg", "image_0010.png", "obama.jpg"]
    assert (photos.face == 0).all() and photos.error.isna().all() and (photos.score > 0.05).all()
    annotated = df[df.source == str(shared_dir / "images" / "einstein.pts")].iloc[0]
    expected = fit_image(shared_dir / "images" / "einstein.jpg", landmarks=read_landmarks(
        shared_dir / "images" / "einstein.pts"), model=model)
    assert annotated["SU0"] == pytest.approx(expected.faces[0].result.shape[0], abs=1e-12)
    frames = df[df.source == str(video)]
    assert frames.frame.tolist() == [0, 2] and (frames.face == 0).all()
    bad = df[df.error.notna()]
    assert sorted(Path(p).name for p in bad.source) == ["broken.jpg", "missing.png"]
    assert any("no such file" in e for e in bad.error)
    assert s.failed and all(line.count(str(tmp_path)) == 1 for line in s.failed)

    again = batch.run(inputs, out, scheduler=scheduler, every=2, model=model, warn=lambda _m: None,
                      retry_failed=True)
    assert (again.units_run, again.faces, again.failures) == (2, 7, 2)
    _same(batch.read(out), df)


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
    assert captured.err.count("candidefit: error: ") == 2 and captured.err.count("candidefit: warning: ") == 2
    rc = main(["batch", str(muct_slice), "-o", str(tmp_path / "o"), "--scheduler", scheduler, "--chunk-size", "10"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "settings (chunk_size 50 there, 10 now)" in err and "--restart" in err and "--output" not in err
