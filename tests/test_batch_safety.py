"""``candidefit batch`` against what real use and an audit met (issue 25): a scheduler address
where something else answers, a dataset folder holding links or a forged manifest, two runs on
one folder, inputs changed between runs, bad inputs refused before anything starts, a bad
member of a folder, conflicting flags, worker counts above the CPUs.

Every test asserts the property the issue asks for: one ``candidefit: error:`` line and exit 2
(no traceback), no hang, nothing read, written or removed outside ``-o``, no stale dataset."""

from __future__ import annotations

import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from candidefit.errors import InputError


def _main(capsys, *args: str) -> tuple[int, str]:
    """``candidefit batch ARGS`` in this process: the exit status and stderr."""
    from candidefit.cli.app import main

    rc = main(["batch", *args])
    return rc, capsys.readouterr().err


def _one_error_line(err: str) -> str:
    """The single ``candidefit: error:`` line of ``err`` (and no traceback)."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("candidefit: error: ")]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------ 1. --scheduler at a non-Dask service


@contextmanager
def _tcp_server(answer: bytes | None) -> Iterator[str]:
    """A TCP server on 127.0.0.1 that sends ``answer`` to each connection and closes it (None:
    accepts and never answers, holding the connection open); yields its ``tcp://`` address."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(0.2)
    stop = threading.Event()
    held: list[socket.socket] = []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            if answer is None:
                held.append(conn)
                continue
            try:
                conn.sendall(answer)
            except OSError:
                pass
            conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        t.join(5)
        for c in held:
            c.close()
        srv.close()


@pytest.mark.parametrize(("answer", "expected"), [
    (b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n", "not Dask: it sent something that"),
    (b"\x30\x00\x00\x00\x00\x00\x00\x00" + b"\x01" * 48, "not Dask: it sent something that"),
    (b"", "not Dask: it closed the connection"),
    (None, "sent no Dask handshake within 1 s"),
])
def test_scheduler_that_is_not_dask_is_one_line_quickly(dask_env, answer, expected, tmp_path, capsys, monkeypatch,
                                                        shared_dir):
    """An HTTP server (whose ``HTTP/1.1`` Dask read as a 3.07 EiB frame), garbage, a peer that
    closes, one that accepts and never answers: one line naming the address, exit 2, within the
    timeout, and no -o folder made."""
    import candidefit.batch.runner as runner

    monkeypatch.setattr(runner, "SCHEDULER_TIMEOUT_S", 1.0)
    out = tmp_path / "o"
    with _tcp_server(answer) as address:
        t0 = time.monotonic()
        rc, err = _main(capsys, str(shared_dir / "images" / "einstein.pts"), "-o", str(out), "--scheduler", address,
                        "--no-progress")
        elapsed = time.monotonic() - t0
    line = _one_error_line(err)
    assert rc == 2 and line.startswith(f"candidefit: error: --scheduler {address}: ") and expected in line, err
    assert elapsed < 10
    assert not out.exists()


def test_unreachable_scheduler_leaves_nothing(dask_env, tmp_path, capsys, shared_dir):
    """A closed port: the one line of old, and no -o folder."""
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "o"
    rc, err = _main(capsys, str(shared_dir / "images" / "einstein.pts"), "-o", str(out), "--scheduler",
                    f"tcp://127.0.0.1:{port}", "--no-progress")
    assert rc == 2 and _one_error_line(err).startswith(f"candidefit: error: --scheduler tcp://127.0.0.1:{port}: "
                                                       "cannot reach it: ")
    assert not out.exists()


def test_check_scheduler_accepts_a_real_scheduler(dask_env):
    """The check passes a real Dask scheduler (an in-process one, no worker)."""
    import logging

    from distributed import LocalCluster

    from candidefit.batch.scheduler import check_scheduler

    with LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        check_scheduler(cluster.scheduler_address, 5.0)
    with pytest.raises(InputError, match="cannot reach"):
        check_scheduler(cluster.scheduler_address, 1.0)


# ------------------------------------------------------------------ a dataset made without a cluster



PTS_ARGS = ("--image-size", "817", "1024", "--no-progress")


@pytest.fixture
def pts(shared_dir, tmp_path) -> Path:
    """A copy of the annotated face's landmarks (fitted with --image-size, no photo beside it)."""
    p = tmp_path / "in" / "face.pts"
    p.parent.mkdir()
    p.write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    return p


def _tree(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder`` (links as their target, files as their bytes)."""
    out: dict[str, bytes | str] = {}
    for p in sorted(folder.rglob("*")):
        key = p.relative_to(folder).as_posix()
        out[key] = f"-> {p.readlink()}" if p.is_symlink() else (p.read_bytes() if p.is_file() else "dir")
    return out


def test_in_process_dataset_is_made_and_resumed(in_process, pts, tmp_path, capsys):
    """The helper of the tests below: a dataset of one face, made and resumed (nothing to do)."""
    out = tmp_path / "out"
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS)
    assert rc == 0, err
    assert len(in_process) == 1 and len(list(out.glob("input=*/part-*.parquet"))) == 1
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS)
    assert rc == 0 and len(in_process) == 1, err


# ------------------------------------------------------------------ 2. the dataset folder trusted too far


def _made(capsys, pts: Path, out: Path) -> Path:
    """A one-face dataset in ``out``; its partition folder."""
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS)
    assert rc == 0, err
    (part,) = out.glob("input=*")
    return part


@pytest.mark.parametrize("key", ["../keep.parquet", "/KEEP", "input=x/../../keep.parquet", "input=x/part-00000.txt"])
def test_manifest_naming_a_file_outside_the_dataset_is_refused(in_process, pts, tmp_path, capsys, key):
    """A manifest whose unit names a file outside the dataset (or anything but a partition):
    one line naming the manifest, exit 2; the file is not read, the dataset is not touched."""
    import json

    out = tmp_path / "out"
    _made(capsys, pts, out)
    keep = tmp_path / "keep.parquet"
    keep.write_text("not ours\n")
    key = key.replace("/KEEP", str(keep))
    manifest = json.loads((out / "_manifest.json").read_text())
    manifest["units"].append({"key": key, "source": str(pts), "kind": "LandmarkFile", "items": 1})
    (out / "_manifest.json").write_text(json.dumps(manifest))
    before = _tree(tmp_path)
    for extra in ((), ("--restart",)):
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
        line = _one_error_line(err)
        assert rc == 2 and str(out / "_manifest.json") in line and "not a partition of this dataset" in line, err
        assert _tree(tmp_path) == before
    with pytest.raises(InputError, match="not a partition of this dataset"):
        import candidefit.batch

        candidefit.batch.read(out)


def test_partition_folder_linked_elsewhere_is_refused(in_process, pts, tmp_path, capsys):
    """A partition folder replaced by a symbolic link to another folder: nothing is written
    through it (resume) nor removed (``--restart``); one line naming it, exit 2."""
    out = tmp_path / "out"
    part = _made(capsys, pts, out)
    elsewhere = tmp_path / "elsewhere"
    part.rename(elsewhere)
    for f in elsewhere.iterdir():
        f.unlink()  # the resume would write the partition again, through the link
    (elsewhere / "mine.txt").write_text("mine\n")
    part.symlink_to(elsewhere, target_is_directory=True)
    before = _tree(tmp_path)
    for extra in ((), ("--restart",), ("--retry-failed",)):
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
        line = _one_error_line(err)
        assert rc == 2 and str(part) in line and "symbolic link" in line, err
        assert _tree(tmp_path) == before
    assert len(in_process) == 1  # only the first run fitted


@pytest.mark.parametrize("what", ["partition", "manifest", "overlays", "overlay file"])
def test_links_inside_the_dataset_are_refused(in_process, pts, tmp_path, capsys, what):
    """A partition file, the manifest, the overlays folder or a file in it that is a symbolic
    link: one line, exit 2, nothing read through it, nothing removed (also with --restart)."""
    import candidefit.batch

    out = tmp_path / "out"
    part = _made(capsys, pts, out)
    outside = tmp_path / "outside"
    outside.mkdir()
    if what == "partition":
        (part_file,) = part.iterdir()
        part_file.rename(outside / "p.parquet")
        link, target = part_file, outside / "p.parquet"
    elif what == "manifest":
        (out / "_manifest.json").rename(outside / "m.json")
        link, target = out / "_manifest.json", outside / "m.json"
    elif what == "overlays":
        link, target = out / "_overlays", outside
    else:
        (out / "_overlays" / "x").mkdir(parents=True)
        (outside / "o.png").write_bytes(b"png")
        link, target = out / "_overlays" / "x" / "o.png", outside / "o.png"
    link.symlink_to(target)
    before = _tree(tmp_path)
    for extra in ((), ("--restart",)):
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
        line = _one_error_line(err)
        assert rc == 2 and str(link) in line and "symbolic link" in line, err
        assert _tree(tmp_path) == before
    if what != "overlays" and what != "overlay file":
        with pytest.raises(InputError, match="symbolic link"):
            candidefit.batch.read(out)


@pytest.mark.parametrize("entry", ["input=survey2024/responses.csv", "input=survey2024/part-00000.parquet",
                                   "_overlays/mine/notes.txt"])
@pytest.mark.parametrize("manifest", [False, True])
def test_restart_removes_only_the_manifests_entries(in_process, pts, tmp_path, capsys, entry, manifest):
    """An ``input=*`` folder or ``_overlays/*`` entry that no unit of the manifest names (or in a
    folder without one, a Hive dataset of the user's): one line naming it, exit 2, nothing removed,
    also by --restart; once it is gone, --restart refits and keeps the folder's other files."""
    out = tmp_path / "out"
    if manifest:
        _made(capsys, pts, out)
    foreign = out / entry
    foreign.parent.mkdir(parents=True)
    foreign.write_text("my data\n")
    (out / "mine.txt").write_text("kept\n")
    before = _tree(tmp_path)
    for extra in ((), ("--restart",), ("--retry-failed",)):
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
        line = _one_error_line(err)
        assert rc == 2 and f"{foreign.parent}: is not this batch's" in line, err
        assert ("no unit of its _manifest.json names it" if manifest else "the folder has no _manifest.json") in line
        assert _tree(tmp_path) == before
    foreign.unlink()
    foreign.parent.rmdir()
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, "--restart")
    assert rc == 0 and len(in_process) == 1 + manifest, err
    assert [p.name[:15] for p in out.glob("input=*")] == ["input=face.pts-"]
    assert (out / "mine.txt").read_text() == "kept\n" and not list(out.glob("_overlays/*"))


# ------------------------------------------------------------------ 3. two runs on one folder


@contextmanager
def _held_lock(out: Path) -> Iterator[None]:
    """The dataset's lock (``OUT/_lock``, flock) held as another run holds it (process 4242)."""
    import fcntl
    import os

    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / "_lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.ftruncate(fd, 0)
        os.write(fd, b"4242\n")
        yield
    finally:
        os.close(fd)


@pytest.mark.parametrize("extra", [(), ("--restart",)])
def test_a_second_run_on_a_locked_dataset_is_refused(in_process, pts, tmp_path, capsys, extra):
    """While a run holds the dataset's lock, another (resume or --restart) is one line naming
    the folder and the holder, exit 2; nothing in the folder is touched; once released, the
    run goes ahead."""
    out = tmp_path / "out"
    _made(capsys, pts, out)
    with _held_lock(out):
        before = _tree(out)
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
        assert _tree(out) == before
    line = _one_error_line(err)
    assert rc == 2 and line == (f"candidefit: error: {out}: another candidefit batch (process 4242) is writing this "
                                "dataset; wait for it to end, or use another output folder"), err
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *extra)
    assert rc == 0, err


@pytest.mark.slow
def test_two_runs_on_one_folder_one_refused_the_other_whole(dask_env, muct_table, tmp_path):
    """A run of the table (local cluster) and, while it runs, the same with --restart: the
    second is refused in one line (exit 2); the first finishes with every row (no traceback)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    args = [sys.executable, "-m", "candidefit", "batch", str(muct_table), "-o", str(out), "--workers", "1",
            "--chunk-size", "50", "--no-progress"]
    first = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and first.poll() is None and not (out / "_manifest.json").exists():
        time.sleep(0.02)
    second = subprocess.run([*args, "--restart"], capture_output=True, text=True, timeout=120)
    assert first.poll() is None, "the first run must still be running when the second is refused"
    stdout, stderr = first.communicate(timeout=600)
    assert second.returncode == 2 and "another candidefit batch (process " in _one_error_line(second.stderr)
    assert first.returncode == 0 and "Traceback" not in stderr, stderr
    assert "batch: 1000 faces, 0 failures" in stdout
    import candidefit.batch

    assert len(candidefit.batch.read(out)) == 1000


@pytest.fixture(scope="module")
def muct_table(tmp_path_factory, shared_dir) -> Path:
    """The first 1,000 faces of the MUCT table (a run of a few seconds at least)."""
    lines = (shared_dir / "muct" / "muct68.csv").read_text(encoding="utf-8").splitlines()
    path = tmp_path_factory.mktemp("muct") / "first1000.csv"
    path.write_text("\n".join(lines[:1001]) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------ 4. an input changed between runs


@pytest.fixture
def table(shared_dir, tmp_path) -> tuple[Path, list[str]]:
    """A MUCT table of 10 faces (a copy: the tests change it) and the original's lines."""
    lines = (shared_dir / "muct" / "muct68.csv").read_text(encoding="utf-8").splitlines()
    path = tmp_path / "in" / "t.csv"
    path.parent.mkdir(exist_ok=True)
    path.write_text("\n".join(lines[:11]) + "\n", encoding="utf-8")
    return path, lines


def test_a_landmark_file_without_a_size_names_the_flag(in_process, pts, table, tmp_path, capsys):
    """A .pts without a photo beside it and without --image-size names the flag, alone (the one error
    line) and beside a table (its failure line); the row keeps the library's words."""
    import candidefit.batch

    why = f"{pts}: no photo of the same name beside the landmark file, and no image size given"
    rc, err = _main(capsys, str(pts), "-o", str(tmp_path / "a"), "--no-progress")
    assert rc == 2 and _one_error_line(err) == f"candidefit: error: {why} (--image-size)", err
    rc, err = _main(capsys, str(pts), str(table[0]), "-o", str(tmp_path / "b"), "--no-progress")
    assert rc == 1 and _one_error_line(err) == f"candidefit: error: {why} (--image-size)", err
    assert candidefit.batch.read(tmp_path / "b").error.dropna().tolist() == [f"{why} (image_size)"]


def test_a_photo_whose_faces_score_too_low_names_the_flag(in_process, shared_dir, tmp_path, capsys):
    """``--min-score`` above every detection: the failure line names --min-score (the row: min_score)."""
    import candidefit.batch

    photo = shared_dir / "images" / "obama.jpg"
    rc, err = _main(capsys, str(photo), "-o", str(tmp_path / "o"), "--min-score", "100", "--no-progress")
    line = _one_error_line(err)
    assert rc == 2 and line == (f"candidefit: error: {photo}: no face found scoring at least --min-score (1 below "
                                "it: try a lower --min-score)")
    assert "at least min_score (" in candidefit.batch.read(tmp_path / "o").error[0]


def test_summary_counts_the_dataset_and_this_run_apart(in_process, pts, table, tmp_path, capsys):
    """A table run into a folder that holds a landmark file's run: ``faces``, ``failures`` and
    ``units`` count the whole dataset (2 units, 11 faces), ``units_run``/``faces_run`` this run's;
    the summary line says which is which, and a rerun with nothing left that there was nothing to do."""
    import json

    from candidefit.cli.app import main

    out = tmp_path / "out"
    _made(capsys, pts, out)
    rc = main(["batch", str(table[0]), "-o", str(out), *PTS_ARGS, "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and (d["units"], d["faces"], d["failures"], d["units_run"], d["faces_run"]) == (2, 11, 0, 1, 10)
    rc = main(["batch", str(table[0]), "-o", str(out), *PTS_ARGS])
    assert rc == 0 and capsys.readouterr().out == (  # no "0.0 faces/s on 0 worker(s)"
        f"batch: 11 faces, 0 failures in {out} (2 units); this run: nothing to do: 2 units already done\n")


@pytest.mark.parametrize("extra", [(), ("--group", "subject")])
def test_a_table_of_other_face_names_says_why_it_has_no_face(in_process, table, tmp_path, capsys, extra):
    """A MUCT-style table whose faces are named otherwise (face000, ...): the one error line gives the
    first skipped row's reason (the MUCT naming), also with --group subject; nothing is made."""
    path, lines = table
    rows = [",".join([f"face{k:03d}", *line.split(",")[1:]]) for k, line in enumerate(lines[1:11])]
    path.write_text("\n".join([lines[0], *rows]) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    rc, err = _main(capsys, str(path), "-o", str(out), "--no-progress", *extra)
    assert rc == 2 and _one_error_line(err) == (
        f"candidefit: error: {path}: no usable face in the MUCT landmark file: 10 rows skipped, the first (line 2, "
        "face000): the name does not follow the MUCT naming iSSSLC-GX (e.g. i000qa-fn)"), err
    assert not out.exists() and in_process == []


def test_resume_after_the_input_changed_is_refused(in_process, table, tmp_path, capsys):
    """The table with a row removed and another added, or the same size with one value changed:
    one line naming the table and what changed, exit 2, the dataset untouched; touched only
    (same content, a new time): resumed, nothing fitted again; --restart fits the new table."""
    import os

    import candidefit.batch

    path, lines = table
    out = tmp_path / "out"
    args = (str(path), "-o", str(out), "--chunk-size", "4", "--no-progress")
    rc, err = _main(capsys, *args)
    assert rc == 0 and len(in_process) == 3, err
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched: the same content
    rc, err = _main(capsys, *args)
    assert rc == 0 and len(in_process) == 3, err

    path.write_text("\n".join(lines[:3] + lines[4:11] + [lines[11]]) + "\n", encoding="utf-8")
    before = _tree(out)
    rc, err = _main(capsys, *args)
    line = _one_error_line(err)
    assert rc == 2 and line.startswith(f"candidefit: error: {path}: changed since the dataset was made (") and \
        "--restart" in line, err
    assert _tree(out) == before and len(in_process) == 3

    cells = lines[5].split(",")
    cells[2] = cells[2][:-1] + ("1" if cells[2][-1] != "1" else "2")  # one digit: the same size
    same_size = "\n".join(lines[:5] + [",".join(cells)] + lines[6:11]) + "\n"
    path.write_text("\n".join(lines[:11]) + "\n", encoding="utf-8")
    assert len(same_size) == path.stat().st_size
    path.write_text(same_size, encoding="utf-8")
    rc, err = _main(capsys, *args)
    assert rc == 2 and "(modified, its content differs)" in _one_error_line(err), err
    assert _tree(out) == before

    rc, err = _main(capsys, *args, "--restart")
    assert rc == 0 and len(in_process) == 6, err
    df = candidefit.batch.read(out)
    assert df.item.tolist() == [line.split(",")[0] for line in same_size.splitlines()[1:]]


def test_retry_failed_refits_a_failed_photo_fixed_since(in_process, shared_dir, tmp_path, capsys):
    """A truncated photo (an error row) fixed since: --retry-failed refits its unit (resume without
    it refuses the change); a photo changed since whose unit had succeeded is still refused."""
    import candidefit.batch

    folder = tmp_path / "rf"
    folder.mkdir()
    photo, good = folder / "a.jpg", (shared_dir / "images" / "einstein.jpg").read_bytes()
    photo.write_bytes(good[:20000])
    out = tmp_path / "out"
    args = (str(folder), "-o", str(out), "--no-progress")
    rc, err = _main(capsys, *args)
    assert rc == 2 and len(in_process) == 1 and "truncated" in err, err  # nothing fitted
    photo.write_bytes(good)
    rc, err = _main(capsys, *args)
    line = _one_error_line(err)
    assert rc == 2 and f"({photo}: 20000 bytes then, {len(good)} now)" in line, err
    assert "of the old input; refit them with --retry-failed (they failed), start again with --restart" in line
    rc, err = _main(capsys, *args, "--retry-failed")
    assert rc == 0 and len(in_process) == 2, err
    df = candidefit.batch.read(out)
    assert len(df) == 1 and df.error.isna().all() and df.face.tolist() == [0]
    photo.write_bytes(good + b"\0")  # changed again, and its rows are of the old photo now
    before = _tree(out)
    rc, err = _main(capsys, *args, "--retry-failed")
    line = _one_error_line(err)
    assert rc == 2 and f"({photo}: {len(good)} bytes then, {len(good) + 1} now)" in line, err
    assert "of the old input; start again with --restart" in line  # --retry-failed would not refit it
    assert len(in_process) == 2 and _tree(out) == before


@pytest.mark.slow
def test_resume_after_a_photo_was_added_to_a_folder_is_refused(in_process, shared_dir, tmp_path, capsys):
    """A folder input: a photo added since the dataset was made is named, exit 2, nothing fitted."""
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes((shared_dir / "images" / "einstein.jpg").read_bytes())
    out = tmp_path / "out"
    rc, err = _main(capsys, str(folder), "-o", str(out), "--no-progress")
    assert rc == 0 and len(in_process) == 1, err
    (folder / "b.jpg").write_bytes((shared_dir / "images" / "obama.jpg").read_bytes())
    rc, err = _main(capsys, str(folder), "-o", str(out), "--no-progress")
    assert rc == 2 and len(in_process) == 1
    added = folder / "b.jpg"
    assert _one_error_line(err) == (f"candidefit: error: {folder}: changed since the dataset was made ({added}"
                                    ": added): its rows there are of the old input; start again with --restart, or "
                                    "use another output folder")


# ------------------------------------------------------------------ 5. bad inputs refused before anything starts


def _fifo(path: Path) -> Path:
    import os

    os.mkfifo(path)
    return path


@pytest.mark.parametrize(("make", "args", "expected"), [
    (lambda d: d / "face.pts", (), "no photo of the same name beside the landmark file, and no image size given"),
    (lambda d: d / "empty.pts", ("--image-size", "640", "480"), "empty"),
    (lambda d: _fifo(d / "pipe.pts"), ("--image-size", "640", "480"), "is a FIFO (named pipe)"),
    (lambda d: _fifo(d / "pipe.jpg"), (), "is a FIFO (named pipe)"),
])
def test_bad_only_input_is_refused_before_anything_starts(in_process, shared_dir, tmp_path, capsys, monkeypatch,
                                                          make, args, expected):
    """A .pts without photo or --image-size, an empty .pts, a FIFO (named .pts or .jpg): one
    line naming the file, exit 2, nothing fitted, no cluster, no -o folder; in under 10 s (a
    FIFO is never opened)."""
    import candidefit.batch.runner as runner

    monkeypatch.setattr(runner, "_cluster", None)  # any cluster start would fail loudly
    d = tmp_path / "in"
    d.mkdir()
    (d / "face.pts").write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    (d / "empty.pts").write_bytes(b"")
    path = make(d)
    out = tmp_path / "deep" / "out"
    t0 = time.monotonic()
    rc, err = _main(capsys, str(path), "-o", str(out), "--no-progress", *args)
    line = _one_error_line(err)
    assert rc == 2 and line.startswith(f"candidefit: error: {path}") and expected in line, err
    assert time.monotonic() - t0 < 10
    assert not in_process and not (tmp_path / "deep").exists()


@pytest.mark.parametrize("table", [False, True])
def test_a_bad_scheme_is_refused_before_anything_starts(in_process, pts, shared_dir, tmp_path, capsys, monkeypatch,
                                                        table):
    """--scheme bogus, on a landmark file or on a MUCT table (which does not use it): one line
    naming --scheme, exit 2, no cluster, no -o folder."""
    import candidefit.batch.runner as runner

    monkeypatch.setattr(runner, "_cluster", None)
    source = shared_dir / "muct" / "muct68.csv" if table else pts
    out = tmp_path / "deep" / "out"
    rc, err = _main(capsys, str(source), "-o", str(out), "--scheme", "bogus", *PTS_ARGS)
    assert rc == 2 and _one_error_line(err).startswith("candidefit: error: --scheme must be one of ibug68, "), err
    assert err.rstrip().endswith("got 'bogus'")
    assert not in_process and not (tmp_path / "deep").exists()


def test_a_scheme_no_input_uses_is_said_to_be_ignored(in_process, table, tmp_path, capsys):
    """--scheme ibug49 on a MUCT table (its points are muct68 whatever it says): one warning line, the run goes on."""
    rc, err = _main(capsys, str(table[0]), "-o", str(tmp_path / "o"), "--scheme", "ibug49", "--no-progress")
    assert rc == 0 and [ln for ln in err.splitlines() if "warning" in ln] == [
        "candidefit: warning: --scheme is ignored: it is the scheme of landmark files (.pts, .json), and no input "
        "is one or a folder"]
    rc, err = _main(capsys, str(table[0]), "-o", str(tmp_path / "o"), "--no-progress")
    assert rc == 2 and "other settings" in err  # the scheme is in the fingerprint all the same


def test_max_pixels_failure_names_the_flag(in_process, shared_dir, tmp_path, capsys):
    """A photo over --max-pixels: its failure line names --max-pixels (the row keeps max_pixels)."""
    rc, err = _main(capsys, str(shared_dir / "images" / "einstein.jpg"), "-o", str(tmp_path / "o"),
                    "--max-pixels", "1000", "--no-progress")
    assert rc == 2 and _one_error_line(err) == (
        f"candidefit: error: {shared_dir / 'images' / 'einstein.jpg'}: --max-pixels 1000 refuses this image of "
        "817 x 1024 = 836,608 pixels (0.8 MP; downscale it, or raise the limit; 0 = no limit)"), err


def test_a_run_refused_once_the_folder_was_made_leaves_nothing(in_process, pts, tmp_path, capsys, monkeypatch):
    """A cluster that cannot be started (after the checks): one line, exit 2, and neither the
    new -o (nor its new parents), nor a manifest or lock file left in an existing empty folder."""
    import candidefit.batch.runner as runner

    def no_cluster(*_a, **_k):
        raise InputError("scheduler tcp://127.0.0.1:1: cannot reach it: refused", param="scheduler")

    monkeypatch.setattr(runner, "_run_units", no_cluster)
    out = tmp_path / "deep" / "out"
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS)
    assert rc == 2 and "cannot reach it" in _one_error_line(err)
    assert not (tmp_path / "deep").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    rc, err = _main(capsys, str(pts), "-o", str(mine), *PTS_ARGS)
    assert rc == 2 and list(mine.iterdir()) == []


# ------------------------------------------------------------------ 6. a bad member of a folder


def _zero_frame_video(path: Path) -> Path:
    """An AVI that OpenCV opens but that holds no frame."""
    cv2 = pytest.importorskip("cv2")
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    w.release()
    return path


def test_a_zero_frame_video_in_a_folder_is_one_failed_row(shared_dir, tmp_path):
    """The plan of a folder of a photo and a 0-frame video: the photo's unit and one failed
    unit for the video (its own partition, naming it), not the whole folder failed."""
    from candidefit.batch.plan import input_slug, plan_units
    from candidefit.batch.units import FailedInput, PhotoChunk
    from candidefit.batch.work import BatchConfig

    folder = tmp_path / "mixed"
    folder.mkdir()
    (folder / "a.jpg").write_bytes((shared_dir / "images" / "einstein.jpg").read_bytes())
    video = _zero_frame_video(folder / "empty.avi")
    units = plan_units([folder], BatchConfig(), lambda _m: None)
    assert [type(u) for u in units] == [PhotoChunk, FailedInput]
    assert units[0].files == (str(folder / "a.jpg"),)
    assert units[1].input == input_slug(str(video)) and units[1].source == str(video)
    assert units[1].message.startswith(f"{video}: ")


@pytest.mark.slow
def test_a_folder_with_a_zero_frame_video_fits_its_photos(in_process, shared_dir, tmp_path, capsys):
    """``batch FOLDER`` (a photo and a 0-frame video): the photo fitted, the video one error
    line, exit 1 (some rows failed), as when the video is given on its own beside the photo."""
    import candidefit.batch

    folder = tmp_path / "mixed"
    folder.mkdir()
    (folder / "a.jpg").write_bytes((shared_dir / "images" / "einstein.jpg").read_bytes())
    video = _zero_frame_video(folder / "empty.avi")
    out = tmp_path / "out"
    rc, err = _main(capsys, str(folder), "-o", str(out), "--no-progress")
    assert rc == 1 and _one_error_line(err).startswith(f"candidefit: error: {video}: "), err
    df = candidefit.batch.read(out)
    assert df.error.isna().tolist() == [True, False] and df.face.tolist() == [0, -1]


# ------------------------------------------------------------------ 7. conflicting flags, warnings, SIGTERM


def test_resume_and_restart_together_are_refused(in_process, pts, tmp_path, capsys):
    """``--resume --restart`` (either order): one line naming both, exit 2, nothing touched;
    each alone works."""
    out = tmp_path / "out"
    _made(capsys, pts, out)
    before = _tree(out)
    for flags in (("--resume", "--restart"), ("--restart", "--resume")):
        rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, *flags)
        line = _one_error_line(err)
        assert rc == 2 and "--resume" in line and "--restart" in line, err
        assert _tree(out) == before
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, "--resume")
    assert rc == 0 and len(in_process) == 1, err
    rc, err = _main(capsys, str(pts), "-o", str(out), *PTS_ARGS, "--restart")
    assert rc == 0 and len(in_process) == 2, err


def _truncated_avi(path: Path) -> Path:
    """A 30-frame MJPG AVI (noise, no face) cut to half its bytes: OpenCV decodes 14 of the 30
    frames it declares."""
    import os

    cv2 = pytest.importorskip("cv2")
    import numpy as np

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(30):
        w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    w.release()
    os.truncate(path, path.stat().st_size // 2)
    return path


def test_a_units_warnings_travel_in_its_partition(dask_env, model, tmp_path):
    """The truncated video's warning is recorded in the partition's bytes (for the client to
    report as a candidefit warning), not raised where the unit runs."""
    import warnings

    pytest.importorskip("dlib")
    from candidefit.batch.plan import plan_units
    from candidefit.batch.work import BatchConfig, partition_warnings, run_unit

    video = _truncated_avi(tmp_path / "cut.avi")
    (unit,) = plan_units([video], BatchConfig(), lambda _m: None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        data = run_unit(unit, BatchConfig(), model)
    assert [str(w.message) for w in caught] == []
    assert partition_warnings(data) == [f"{video}: decoded 14 frames, the file declares 30 (truncated?)"]


@pytest.mark.slow
def test_a_truncated_video_is_a_candidefit_warning(tmp_path):
    """``batch`` of a truncated AVI on a local cluster: one ``candidefit: warning:`` line naming
    it, no raw Python warning from a worker."""
    import subprocess
    import sys

    pytest.importorskip("dlib")
    video = _truncated_avi(tmp_path / "cut.avi")
    r = subprocess.run([sys.executable, "-m", "candidefit", "batch", str(video), "-o", str(tmp_path / "o"),
                        "--workers", "1", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"candidefit: warning: {video}: decoded 14 frames, the file declares 30 (truncated?)" in \
        r.stderr.splitlines(), r.stderr
    assert "UserWarning" not in r.stderr and "warnings.warn" not in r.stderr, r.stderr


class _LogLevelAtTeardown:
    """A worker plugin that writes, when its worker closes, the level its ``distributed.worker``
    logger then has into ``folder/PID``."""

    name = "log-level-at-teardown"

    def __init__(self, folder: str):
        self.folder = folder

    def setup(self, worker) -> None:
        pass

    def teardown(self, worker) -> None:
        import logging
        import os

        level = logging.getLogger("distributed.worker").getEffectiveLevel()
        Path(self.folder, str(os.getpid())).write_text(str(level))


@pytest.mark.slow
def test_distributed_logs_are_silenced_while_a_local_cluster_shuts_down(dask_env, tmp_path):
    """While the local cluster shuts down (also on SIGTERM: the same exit), distributed's loggers
    are silenced in its workers and in this process (the connection errors of a shutdown were a
    44-line traceback before the interrupted message), and restored here afterwards."""
    import logging

    from distributed.diagnostics.plugin import WorkerPlugin

    import candidefit.batch.runner as runner

    plugin = type("P", (_LogLevelAtTeardown, WorkerPlugin), {})(str(tmp_path))
    seen: list[int] = []
    before = logging.getLogger("distributed").level
    with runner._cluster(None, 1) as c:
        c.client.register_plugin(plugin)
        close = c.cluster.close

        def watched_close(*a, **k):
            seen.append(logging.getLogger("distributed.scheduler").getEffectiveLevel())
            return close(*a, **k)

        c.cluster.close = watched_close
    levels = [int(p.read_text()) for p in tmp_path.iterdir()]
    assert levels == [logging.CRITICAL + 1] and seen == [logging.CRITICAL + 1]
    assert logging.getLogger("distributed").level == before


# ------------------------------------------------------------------ 8. --workers above the CPUs


def test_workers_above_the_cpus_are_capped_with_one_warning(in_process, pts, tmp_path, capsys, monkeypatch):
    """``batch --workers 1000`` on this machine: one warning line (the rule of ``evaluate
    --jobs``), and the local cluster gets the usable CPUs' number of workers."""
    import candidefit.batch.runner as runner
    from candidefit.util.workers import usable_cpus

    asked: list = []
    fit = runner._run_units

    def recorded(job, *rest):
        asked.append(job.workers)
        return fit(job, *rest)

    monkeypatch.setattr(runner, "_run_units", recorded)
    n = usable_cpus()
    rc, err = _main(capsys, str(pts), "-o", str(tmp_path / "out"), *PTS_ARGS, "--workers", "1000")
    assert rc == 0 and asked == [n], err
    assert [line for line in err.splitlines() if line.startswith("candidefit: ")] == [
        f"candidefit: warning: --workers 1000 is more than the {n} usable CPUs; using {n}"]
    rc, err = _main(capsys, str(pts), "-o", str(tmp_path / "out2"), *PTS_ARGS, "--workers", "1")
    assert rc == 0 and asked == [n, 1] and "warning" not in err


def test_a_video_removed_from_a_folder_is_a_change_of_the_folder(tmp_path):
    """A folder's record lists its videos too (they have partitions of their own): a video
    removed from the folder is refused as a change of the folder, naming the video."""
    from candidefit.batch.inputs import check_unchanged, record_inputs
    from candidefit.batch.units import VideoRange

    folder = tmp_path / "clips"
    folder.mkdir()
    for name in ("a.mp4", "b.mp4"):
        (folder / name).write_bytes(name.encode())
    units = [VideoRange(f"{n}-x", str(folder / n), 0) for n in ("a.mp4", "b.mp4")]
    then = record_inputs(units, folders=[str(folder)])
    check_unchanged(then, record_inputs(units, then, [str(folder)]))
    (folder / "b.mp4").unlink()
    with pytest.raises(InputError, match=rf"^{folder}: changed since the dataset was made \({folder / 'b.mp4'}: "
                       r"removed\)"):
        check_unchanged(then, record_inputs(units[:1], then, [str(folder)]))


def test_the_output_folder_inside_an_input_folder_is_not_an_input(shared_dir, tmp_path, monkeypatch):
    """``batch photos -o photos/out --overlays``: the dataset's overlays (PNG) are not planned as
    photos of the folder on the next run (they were: fitted, and now a change of the folder)."""
    from candidefit.batch.plan import plan_units
    from candidefit.batch.work import BatchConfig

    folder = tmp_path / "photos"
    (folder / "out" / "_overlays" / "x").mkdir(parents=True)
    (folder / "a.jpg").write_bytes((shared_dir / "images" / "einstein.jpg").read_bytes())
    (folder / "out" / "_overlays" / "x" / "a_overlay.png").write_bytes(b"png")
    monkeypatch.chdir(tmp_path)
    for out in (folder / "out", "photos/out"):
        units = plan_units([folder], BatchConfig(out=str(out)), lambda _m: None)
        assert [f for u in units for f in u.files] == [str(folder / "a.jpg")]
    # -o the photo folder itself: the dataset's entries there are neither inputs nor skipped files
    shutil.rmtree(folder / "out")
    for entry in ("_manifest.json", "_lock", "input=photos-1/part-00000.parquet", "_overlays/photos-1/a.json",
                  "notes.txt"):
        (folder / entry).parent.mkdir(parents=True, exist_ok=True)
        (folder / entry).write_text("x")
    warned: list[str] = []
    units = plan_units([folder], BatchConfig(out=str(folder)), warned.append)
    assert [f for u in units for f in u.files] == [str(folder / "a.jpg")]
    assert warned == [f"{folder}: skipped 1 file (not a photo, video or landmark file by its "
                      "extension, or candidefit's NAME_overlay.png): notes.txt"]


def test_read_keeps_a_tables_malformed_row_at_its_line(in_process, table, tmp_path, capsys):
    """Line 5 of a 10-face table made malformed: batch.read lists the rows by line, the failed
    one (its own unit, fitted after the table's chunk) in its place, with its error."""
    import candidefit.batch

    path, lines = table
    changed = lines[:11]
    changed[4] = "abc"
    path.write_text("\n".join(changed) + "\n", encoding="utf-8")
    rc, err = _main(capsys, str(path), "-o", str(tmp_path / "out"), "--no-progress")
    assert rc == 1 and _one_error_line(err) == f"candidefit: error: {path}:5: 1 columns, the header has 138"
    df = candidefit.batch.read(tmp_path / "out")
    assert df["line"].tolist() == list(range(2, 12))
    assert df["item"].tolist()[2:5] == [lines[3].split(",")[0], "abc", lines[5].split(",")[0]]
    assert df["error"].notna().tolist() == [False] * 3 + [True] + [False] * 6
    # warnings: "" where none, as in the track table, in the partitions themselves (no null) and as read
    import pyarrow.parquet as pq

    parts = sorted((tmp_path / "out").glob("input=*/part-*.parquet"))
    assert len(parts) == 2 and all(pq.read_table(p).column("warnings").null_count == 0 for p in parts)
    assert df["warnings"][3] == "" and all(isinstance(w, str) for w in df["warnings"])
    # an older dataset's null warnings read as "" too
    import pyarrow as pa

    old = pq.read_table(parts[0])
    k = old.schema.get_field_index("warnings")
    pq.write_table(old.set_column(k, old.schema.field(k), pa.nulls(old.num_rows, pa.string())), parts[0])
    assert candidefit.batch.read(tmp_path / "out")["warnings"].tolist() == [""] * 10


def test_batch_md_example_and_column_count(in_process, table, shared_dir, tmp_path, capsys):
    """docs/batch.md: its groupby's ``item.str[-4]`` is MUCT's camera a-e (plain and mirrored
    names, 1000 faces each), and a dataset read has the 197 columns it states."""
    import candidefit.batch

    names = [line.split(",")[0] for line in table[1][1:]]
    assert {len(n) for n in names} == {9, 10}  # i000qa-fn, ir027re-mn
    assert {c: sum(n[-4] == c for n in names) for c in "abcde"} == dict.fromkeys("abcde", 1000)
    doc = (Path(__file__).parents[1] / "docs" / "batch.md").read_text(encoding="utf-8")
    example = 'df[~df.item.str.startswith("ir")].groupby(df.item.str[-4])["yaw_deg"].median()'
    assert example in doc and "197 columns as read" in doc
    assert _main(capsys, str(table[0]), "-o", str(tmp_path / "out"), "--no-progress")[0] == 0
    df = candidefit.batch.read(tmp_path / "out")
    assert len(df.columns) == 197 and sum(c.endswith("_se") for c in df.columns) == 82
    # the mirrored copies (ir...) have the yaw negated: without the filter every camera's median is ~0
    pairs = {f"{p}000q{c}-fn" for p in ("i", "ir") for c in "abcde"}
    (tmp_path / "pairs.csv").write_text("\n".join([table[1][0]] + [ln for ln in table[1] if ln.split(",")[0] in pairs])
                                        + "\n", encoding="utf-8")
    assert _main(capsys, str(tmp_path / "pairs.csv"), "-o", str(tmp_path / "pairs"), "--no-progress")[0] == 0
    df = candidefit.batch.read(tmp_path / "pairs")
    plain = df[~df.item.str.startswith("ir")]
    plain = plain.set_index(plain.item.str[-4])["yaw_deg"]
    assert eval(example, {"df": df}).round(6).to_dict() == plain.round(6).to_dict() and plain["c"] > 10
    assert df.groupby(df.item.str[-4])["yaw_deg"].median().abs().max() < 0.5


def test_a_partition_of_an_earlier_release_reads_beside_newer_ones(in_process, table, tmp_path, capsys):
    """A dataset resumed across releases holds partitions with fewer columns (here without the pose's
    standard errors): read gives every column of every partition, NaN where a partition lacks it (the
    first file's schema alone dropped the newer columns of all)."""
    import pyarrow.parquet as pq

    import candidefit.batch

    path, _ = table
    out = tmp_path / "out"
    rc, _ = _main(capsys, str(path), "-o", str(out), "--chunk-size", "5", "--no-progress")
    assert rc == 0
    first, second = sorted(out.glob("input=*/part-*.parquet"))
    pq.write_table(pq.read_table(first).drop(["yaw_deg_se", "pitch_deg_se", "roll_deg_se"]), first)
    df = candidefit.batch.read(out)
    assert len(df) == 10 and len(df.columns) == 197
    assert df["yaw_deg_se"].isna().tolist() == [True] * 5 + [False] * 5


def test_photos_of_one_stem_in_a_folder_get_distinct_overlay_names(tmp_path):
    """``cam1/img001.jpg``, ``cam2/img001.jpg``, ``x.jpg``, ``x.png`` in one folder with ``--overlays``:
    overlay sets ``img001``, ``img001-2``, ``x``, ``x-2`` as ``fit`` names them, each renaming one warning
    line; the names follow their photos when a resume keeps the earlier chunking (one set replaced the
    other, a different one on each run)."""
    from candidefit.batch.plan import keep_file_chunks, plan_units
    from candidefit.batch.units import PhotoChunk
    from candidefit.batch.work import BatchConfig

    folder = tmp_path / "shots"
    for rel in ("cam1/img001.jpg", "cam2/img001.jpg", "x.jpg", "x.png"):
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(b"photo")
    warned: list[str] = []
    units = plan_units([folder], BatchConfig(out=str(tmp_path / "o"), overlays=True), warned.append)
    named = {f: n for u in units for f, n in zip(u.files, u.names, strict=True)}
    assert named == {str(folder / "cam1/img001.jpg"): "img001", str(folder / "cam2/img001.jpg"): "img001-2",
                     str(folder / "x.jpg"): "x", str(folder / "x.png"): "x-2"}
    assert sorted(warned) == [
        f"{folder / 'cam2/img001.jpg'}: overlay outputs named img001-2 (an earlier input has the name img001)",
        f"{folder / 'x.png'}: overlay outputs named x-2 (an earlier input has the name x)"]
    assert plan_units([folder], BatchConfig(out=str(tmp_path / "o")), warned.append) and len(warned) == 2
    kept = keep_file_chunks(units, [{"kind": PhotoChunk.__name__, "key": units[0].input_key(0), "items": 3}])
    assert [len(u.files) for u in kept] == [3, 1]
    assert {f: n for u in kept for f, n in zip(u.files, u.names, strict=True)} == named
