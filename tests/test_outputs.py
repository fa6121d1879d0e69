"""Outputs that are never lost or mixed, and inputs that cannot crash or block a batch.

The command-line runs are forked (``forked_cli``): a crash (SIGSEGV) or a blocked read kills or
times out the child only, and the child's file descriptor 2 is read, so C-level messages
(``libpng error:``) count too.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
import zlib
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from candidefit.errors import InputError  # noqa: E402
from candidefit.io.fileset import FileSet  # noqa: E402
from candidefit.photo.imaging import (  # noqa: E402
    VideoOverlayWriter,
    count_video_frames,
    read_image,
    write_image,
)
from candidefit.photo.outputs import MAX_NAME_BYTES, check_output_dir, output_names, write_outputs  # noqa: E402
from candidefit.photo.pipeline import fit_image  # noqa: E402
from candidefit.util.atomic import TMP_PREFIX, remove_stale_temp_files  # noqa: E402
from candidefit.util.files import read_regular_file  # noqa: E402
from forked_cli import run_cli  # noqa: E402

BAD = os.fsdecode(b"caf\xff")  # a name that is not UTF-8 (os.fsdecode's surrogate escape)


def temp_files(folder: Path) -> list[str]:
    return sorted(n for n in os.listdir(folder) if n.startswith(TMP_PREFIX))


def check_set(manifest: Path) -> list[str]:
    """Assert the output set of ``manifest`` is complete: it parses, and every file it lists
    exists with the listed size and SHA-256 and parses. Returns the listed names."""
    d = json.loads(manifest.read_text())
    names = []
    for f in d["outputs"]["files"]:
        p = manifest.parent / f["name"]
        data = p.read_bytes()
        assert len(data) == f["bytes"] and hashlib.sha256(data).hexdigest() == f["sha256"], p
        if p.suffix == ".png":
            assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None
        elif p.suffix == ".obj":
            assert data.count(b"\nv ") + data.startswith(b"v ") == 113
        elif p.suffix == ".mp4":
            assert count_video_frames(p) == d["frames"]
        elif p.suffix == ".csv":
            assert data.count(b"\n") == d["frames"] + 1
        names.append(f["name"])
    return names


@pytest.fixture(scope="module")
def einstein_fit(shared_dir, model):
    """einstein.jpg fitted to its annotated points (no detector)."""
    img = shared_dir / "images"
    return fit_image(img / "einstein.jpg", landmarks=img / "einstein.pts", model=model, method="A6-WP")


@pytest.fixture(scope="module")
def small_photo(shared_dir, tmp_path_factory) -> Path:
    img = read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760]
    return write_image(tmp_path_factory.mktemp("photo") / "face.png",
                       cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))


# --------------------------------------------------------------------------- the set commit


def test_json_lists_its_files_and_stale_faces_are_removed(einstein_fit, model, tmp_path):
    two = replace(einstein_fit, faces=einstein_fit.faces * 2)  # as an --all-faces run with 2 faces
    write_outputs(two, tmp_path, model=model)
    assert (tmp_path / "einstein_face1.obj").is_file()
    assert sorted(check_set(tmp_path / "einstein.json")) == sorted(
        ["einstein_overlay.png"] + [f"einstein_face{k}.{e}" for k in (0, 1) for e in ("obj", "ply")])
    (tmp_path / "einstein_face7.obj").write_text("a user's file that no manifest lists")
    d = write_outputs(einstein_fit, tmp_path, model=model)  # now one face: face1 files are stale
    assert sorted(os.listdir(tmp_path)) == ["einstein.json", "einstein_face0.obj", "einstein_face0.ply",
                                            "einstein_face7.obj", "einstein_overlay.png"]
    assert sorted(check_set(tmp_path / "einstein.json")) == sorted(f["name"] for f in d["outputs"]["files"])
    assert d["outputs"]["name"] == "einstein" and len(d["outputs"]["files"]) == 3
    from candidefit import __version__

    assert next(iter(d)) == "candidefit_version" and d["candidefit_version"] == __version__  # what made it
    assert json.loads((tmp_path / "einstein.json").read_text()) == d


def test_a_failing_step_leaves_no_file_and_the_old_set(einstein_fit, model, tmp_path, monkeypatch):
    write_outputs(einstein_fit, tmp_path, model=model)
    before = {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)}
    from candidefit.fit.result import FitResult

    def broken(self, *args, **kwargs):
        raise AttributeError("'ProjectiveCamera' object has no attribute 'R'")

    monkeypatch.setattr(FitResult, "export", broken)
    with pytest.raises(AttributeError):
        write_outputs(replace(einstein_fit, faces=einstein_fit.faces * 2), tmp_path, model=model)
    assert {n: (tmp_path / n).read_bytes() for n in os.listdir(tmp_path)} == before  # no orphans


def test_full_disk_keeps_the_old_set(einstein_fit, model, tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1500k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        write_outputs(einstein_fit, mnt, model=model)
        before = {n: (mnt / n).read_bytes() for n in os.listdir(mnt)}
        free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
        (mnt / "filler").write_bytes(b"\0" * (free - 300_000))  # room for less than a second set
        with pytest.raises(InputError, match="No space left"):
            write_outputs(einstein_fit, mnt, model=model)
        (mnt / "filler").unlink()
        assert {n: (mnt / n).read_bytes() for n in os.listdir(mnt)} == before and not temp_files(mnt)
        check_set(mnt / "einstein.json")
        # the overlay video on a nearly full disk: OpenCV's writer fails silently, the check does not
        (mnt / "clip.avi").write_bytes(b"the previous good video")
        free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
        (mnt / "filler").write_bytes(b"\0" * (free - 200_000))
        rng = np.random.default_rng(0)
        with pytest.raises(InputError, match="reads back"):
            with VideoOverlayWriter(mnt / "clip.avi", fps=10) as w:
                for _ in range(40):  # ~3 MB of noise frames
                    w.write(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8))
        assert (mnt / "clip.avi").read_bytes() == b"the previous good video" and not temp_files(mnt)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_short_video_is_refused(tmp_path, monkeypatch):
    import candidefit.photo.imaging as imaging

    (tmp_path / "v.mp4").write_bytes(b"previous")
    monkeypatch.setattr(imaging, "count_video_frames", lambda path: 3)  # as on a full disk
    with pytest.raises(InputError, match="reads back 3 of the 5 frames"):
        with VideoOverlayWriter(tmp_path / "v.mp4", fps=10) as w:
            for k in range(5):
                w.write(np.full((48, 64, 3), 20 * k, np.uint8))
    assert os.listdir(tmp_path) == ["v.mp4"] and (tmp_path / "v.mp4").read_bytes() == b"previous"


def test_stale_temp_files_of_ended_runs_are_removed(tmp_path):
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True).stdout.strip()
    dead = tmp_path / f"{TMP_PREFIX}{ended}-abcd.png"
    alive = tmp_path / f"{TMP_PREFIX}{os.getpid()}-abcd.png"  # a running process's
    other = tmp_path / ".other-tmp-1-x.png"
    for p in (dead, alive, other):
        p.write_bytes(b"x")
    check_output_dir(tmp_path)
    assert sorted(os.listdir(tmp_path)) == sorted([alive.name, other.name])
    assert remove_stale_temp_files(tmp_path) == []


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="zombies are seen in Linux's /proc")
def test_a_killed_runs_temp_file_goes_while_its_process_is_still_a_zombie(tmp_path):
    """A run started right after a SIGKILLed one whose parent has not reaped it yet (a new user's
    finding: its .candidefit-tmp-PID-*.mp4 stayed until a later run)."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        p.send_signal(signal.SIGKILL)
        deadline = time.monotonic() + 10
        while Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z":
            assert time.monotonic() < deadline
            time.sleep(0.01)
        stale = tmp_path / f"{TMP_PREFIX}{p.pid}-abcd.mp4"
        stale.write_bytes(b"x")
        assert remove_stale_temp_files(tmp_path) == [stale] and not stale.exists()
    finally:
        p.wait()


def _commit_x(folder: Path, tag: bytes) -> Path:
    """Commit the set ``x.json`` of 3 files ``x_a/b/c.bin`` (bytes: ``tag`` + name), ``writer``: ``tag``."""
    with FileSet(folder, "x.json") as fs:
        for name in ("x_a.bin", "x_b.bin", "x_c.bin"):
            fs.temp(name).write_bytes(tag + name.encode())
        return fs.commit({"candidefit_version": "0", "outputs": {"files": fs.listing()}, "writer": tag.decode()})


def test_a_commit_that_fails_halfway_leaves_the_previous_set(tmp_path):
    """A file of the set that cannot be renamed (a folder now stands at its name): the error names it,
    and the previous manifest and files are back as they were, no temporary file left."""
    commit = functools.partial(_commit_x, tmp_path)

    commit(b"A")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    (tmp_path / "x_b.bin").unlink()
    (tmp_path / "x_b.bin").mkdir()
    del before["x_b.bin"]
    with pytest.raises(InputError, match=r"x_b\.bin: cannot write: Is a directory"):
        commit(b"B")
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before and json.loads(after["x.json"])["writer"] == "A"
    (tmp_path / "x_b.bin").rmdir()
    assert json.loads(commit(b"C").read_text())["writer"] == "C" and (tmp_path / "x_a.bin").read_bytes() == b"Cx_a.bin"


@pytest.mark.parametrize("kill_at", range(8))
def test_a_commit_killed_between_its_renames_is_finished_by_the_next_run(tmp_path, kill_at):
    """SIGKILL before rename ``kill_at`` of a commit replacing a 3-file set (renames: the old manifest
    and 3 files aside, 3 files in, the manifest in): the next run's check_output_dir leaves the old set
    (killed before the first rename) or rolls the new one forward (after it), never a folder the next
    commit refuses; no temporary file is left."""
    import candidefit.io.fileset as fileset

    commit = functools.partial(_commit_x, tmp_path)

    commit(b"A")
    pid = os.fork()
    if pid == 0:
        try:
            calls = iter(range(100))
            real = os.replace

            def replace(src, dst):
                if next(calls) == kill_at:
                    os.kill(os.getpid(), signal.SIGKILL)
                real(src, dst)

            fileset.os.replace = replace  # the forked child's module only
            commit(b"B")
        finally:
            os._exit(1)
    assert os.waitpid(pid, 0)[1] == signal.SIGKILL
    assert (tmp_path / "x.json").exists() == (kill_at == 0)
    check_output_dir(tmp_path)
    writer = json.loads((tmp_path / "x.json").read_text())["writer"]
    assert len(check_set(tmp_path / "x.json")) == 3 and writer == ("A" if kill_at == 0 else "B")
    assert not temp_files(tmp_path)
    assert json.loads(commit(b"C").read_text())["writer"] == "C"


def test_concurrent_commits_never_mix(tmp_path):
    """Two processes commit the set ``x`` 40 times each; a reader holding a shared flock of
    the folder (the documented way to read a snapshot) always finds the manifest's files as
    listed, and so does the last state."""
    def writer(tag: bytes):
        for i in range(40):  # 40 commits
            with FileSet(tmp_path, "x.json") as fs:
                for name in ("x_a.bin", "x_b.bin"):
                    fs.temp(name).write_bytes(tag * (1000 + i) + name.encode())
                fs.commit({"candidefit_version": "0", "outputs": {"files": fs.listing()}, "writer": tag.decode()})
        os._exit(0)

    pids = []
    for tag in (b"A", b"B"):
        pid = os.fork()
        if pid == 0:
            try:
                writer(tag)
            finally:
                os._exit(1)
        pids.append(pid)
    fd = os.open(tmp_path, os.O_RDONLY | os.O_DIRECTORY)
    snapshots, running = 0, set(pids)
    try:
        while running:
            running = {p for p in running if os.waitpid(p, os.WNOHANG) == (0, 0)}
            fcntl.flock(fd, fcntl.LOCK_SH)
            try:
                if (tmp_path / "x.json").exists():
                    assert len(check_set(tmp_path / "x.json")) == 2
                    snapshots += 1
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
        for p in running:
            os.waitpid(p, 0)
    d = json.loads((tmp_path / "x.json").read_text())
    assert len(check_set(tmp_path / "x.json")) == 2 and snapshots > 0
    assert {(tmp_path / n).read_bytes()[:1] for n in ("x_a.bin", "x_b.bin")} == {d["writer"].encode()}
    assert not temp_files(tmp_path)


# --------------------------------------------------------------------------- names


def test_output_names_distinct_in_input_order():
    names = output_names(["obama", "obama", "obama-2", "einstein", "obama"])
    assert [n for n, _ in names] == ["obama", "obama-2", "obama-2-2", "einstein", "obama-3"]
    assert names[0][1] is None and "obama-2" in names[1][1]
    long_a, long_b = output_names(["é" * 240, "é" * 239 + "e"])
    assert len(os.fsencode(long_a[0])) <= MAX_NAME_BYTES and long_a[0] != long_b[0]
    assert "shortened" in long_a[1] and long_a[0].startswith("é" * 50)
    assert output_names([f"{TMP_PREFIX}1-x"])[0][0] == f"_{TMP_PREFIX}1-x"


def test_same_stems_and_long_stem_via_cli(small_photo, fast_detector, tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "face.png").symlink_to(small_photo)
    long = tmp_path / ("x" * 240 + ".png")
    long.symlink_to(small_photo)
    out = tmp_path / "out"
    r = run_cli(["fit", tmp_path / "a" / "face.png", tmp_path / "b" / "face.png", long, "-o", out,
                 "--json", "--method", "DLT-S-lambda"], tmp_path)
    assert r.status == 0, r.stderr
    d = json.loads(r.stdout)
    names = [e["outputs"]["name"] for e in d["images"]]
    assert names[:2] == ["face", "face-2"] and len(os.fsencode(names[2])) <= MAX_NAME_BYTES
    for e, src in zip(d["images"], [tmp_path / "a" / "face.png", tmp_path / "b" / "face.png", long], strict=True):
        assert json.loads((out / f"{e['outputs']['name']}.json").read_text())["image"] == str(src)
        check_set(out / f"{e['outputs']['name']}.json")
    assert "notes" not in d["images"][0] and "face-2" in d["images"][1]["notes"][0]
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("candidefit: warning:")]
    assert len(warnings) == 2 and "outputs named face-2" in warnings[0] and "shortened" in warnings[1]


# --------------------------------------------------------------------------- no input, no file not ours replaced


def _contents(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in os.listdir(folder)}


@pytest.mark.parametrize("mine", ["einstein.json", "einstein_overlay.png", "einstein_face0.obj"])
def test_a_set_never_replaces_a_file_candidefit_did_not_write(einstein_fit, model, tmp_path, mine):
    (tmp_path / mine).write_text('{"my": "annotations"}')
    with pytest.raises(InputError) as err:
        write_outputs(einstein_fit, tmp_path, model=model)
    assert str(err.value) == (f"{tmp_path / mine}: not written by candidefit, and the output would replace it: "
                              "remove it or write the output elsewhere")
    assert _contents(tmp_path) == {mine: b'{"my": "annotations"}'}  # nothing written, no temporary file


def test_a_manifest_needs_candidefit_version_and_a_listed_file_its_bytes(einstein_fit, model, tmp_path):
    """A JSON with an ``outputs.files`` list but no ``candidefit_version`` is not candidefit's; a file
    the manifest lists but edited since (its sha256 differs) is refused as well, also when the new set
    would only remove it as stale: one line, every file as it was."""
    two = replace(einstein_fit, faces=einstein_fit.faces * 2)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "einstein.json").write_text('{"faces": [], "outputs": {"files": [{"name": "precious.txt"}]}}')
    with pytest.raises(InputError) as err:
        write_outputs(einstein_fit, foreign, model=model)
    assert str(err.value) == (f"{foreign / 'einstein.json'}: a manifest without candidefit_version (an earlier "
                              "release's, or made by hand), and the output would replace it: remove it or write "
                              "the output elsewhere")
    assert os.listdir(foreign) == ["einstein.json"]
    old = tmp_path / "earlier"  # an earlier release's set: the line names its files, one removal suffices
    write_outputs(einstein_fit, old, model=model)
    doc = json.loads((old / "einstein.json").read_text())
    del doc["candidefit_version"]
    (old / "einstein.json").write_text(json.dumps(doc))
    with pytest.raises(InputError) as err:
        write_outputs(einstein_fit, old, model=model)
    assert str(err.value).endswith(": remove it and the files it lists (einstein_overlay.png, einstein_face0.obj, "
                                   "einstein_face0.ply) or write the output elsewhere")
    for name in ("einstein.json", *(f["name"] for f in doc["outputs"]["files"])):
        (old / name).unlink()
    assert len(check_set(Path(write_outputs(einstein_fit, old, model=model)["outputs"]["json"]))) == 3
    for edited in ("einstein_overlay.png", "einstein_face1.obj"):  # replaced by the set / removed as stale
        out = tmp_path / edited
        write_outputs(two, out, model=model)
        (out / edited).write_bytes(b"the user's edit")
        before = _contents(out)
        with pytest.raises(InputError) as err:
            write_outputs(einstein_fit, out, model=model)
        assert str(err.value) == (f"{out / edited}: changed since candidefit wrote it, and the output would "
                                  "replace it: remove it or write the output elsewhere")
        assert _contents(out) == before
        (out / edited).unlink()  # as the line says: then the run writes its set
        assert len(check_set(Path(write_outputs(einstein_fit, out, model=model)["outputs"]["json"]))) == 3


def test_an_edited_manifest_is_refused_and_a_reformatted_one_is_not(einstein_fit, model, tmp_path):
    """``NAME.json`` records its own digest (``outputs.manifest_sha256``, of its content): a value the
    user changed or added is refused, the line naming the files to remove with it; the same content
    re-indented is not."""
    doc = write_outputs(einstein_fit, tmp_path, model=model)
    path = tmp_path / "einstein.json"
    assert json.loads(path.read_text())["outputs"]["manifest_sha256"] == doc["outputs"]["manifest_sha256"]
    path.write_text(json.dumps(json.loads(path.read_text()), indent=4, sort_keys=True))  # the same content
    write_outputs(einstein_fit, tmp_path, model=model)
    as_jq = re.sub(r"(?<![\w.])(-?\d+)\.0(?![\d.e])", r"\1", path.read_text())  # jq writes 0.0 as 0
    assert as_jq != path.read_text()
    path.write_text(as_jq)
    write_outputs(einstein_fit, tmp_path, model=model)
    for edit in ({"my_note": "left eye occluded"}, {"faces": []}, {"image_size": [float("nan"), 1.0]}):
        edited = {**json.loads(path.read_text()), **edit}
        path.write_text(json.dumps(edited))
        before = _contents(tmp_path)
        with pytest.raises(InputError) as err:
            write_outputs(einstein_fit, tmp_path, model=model)
        assert str(err.value) == (f"{path}: changed since candidefit wrote it, and the output would replace it: "
                                  "remove it and the files it lists (einstein_overlay.png, einstein_face0.obj, "
                                  "einstein_face0.ply) or write the output elsewhere")
        assert _contents(tmp_path) == before
        for name in ("einstein.json", *(f["name"] for f in edited["outputs"]["files"])):
            (tmp_path / name).unlink()  # as the line says: then the run writes its set
        write_outputs(einstein_fit, tmp_path, model=model)


def test_a_set_replaces_its_own_files_and_never_an_input(tmp_path):
    """A rerun replaces the files its manifest (or a ``previous`` one) lists; an input at an output's
    name (a hard link here) is refused with its parameter, before any file is made."""
    def commit(tag: bytes, inputs=None):
        with FileSet(tmp_path, "x.json", previous=["x.partial.json"], inputs=inputs) as fs:
            fs.temp("x_a.bin").write_bytes(tag)
            return fs.commit({"candidefit_version": "0", "outputs": {"files": fs.listing()}})

    commit(b"A")
    (tmp_path / "x.partial.json").write_text(json.dumps({"candidefit_version": "0",
                                                        "outputs": {"files": [{"name": "x_b.bin"}]}}))
    (tmp_path / "x_b.bin").write_bytes(b"partial")
    commit(b"B")  # its own x_a.bin replaced, the partial set's x_b.bin and manifest removed
    assert _contents(tmp_path) == {"x.json": (tmp_path / "x.json").read_bytes(), "x_a.bin": b"B"}
    os.link(tmp_path / "x_a.bin", tmp_path / "video.mp4")
    with pytest.raises(InputError) as err:
        commit(b"C", inputs={"video": tmp_path / "video.mp4"})
    assert err.value.param == "video" and err.value.path == str(tmp_path / "x_a.bin")
    assert err.value.message == f"the output would replace the input {tmp_path / 'video.mp4'}: write the output " \
                                "elsewhere"
    (tmp_path / "x.partial.json").write_text("a user's notes")
    with pytest.raises(InputError, match=r"x\.partial\.json: not written by candidefit"):
        commit(b"D")  # a previous manifest is removed by the commit: it must be one
    assert (tmp_path / "x_a.bin").read_bytes() == b"B" and not temp_files(tmp_path)


def test_fit_refuses_before_fitting_to_replace_its_input_or_a_users_file(shared_dir, tmp_path):
    """``fit --landmarks X.json --image X.png -o .`` (the landmark file named after its photo) and
    ``fit X.png`` beside a user's ``X.json`` / ``X_overlay.png``: one line naming the file, exit 2,
    nothing written; without them two runs in a row both write the set (the second replaces it)."""
    from candidefit.io.landmarks import read_landmarks

    img, work = shared_dir / "images", tmp_path / "work"
    work.mkdir()
    (work / "einstein.jpg").symlink_to(img / "einstein.jpg")
    points = read_landmarks(img / "einstein.pts")
    (work / "einstein.json").write_text(json.dumps(np.asarray(getattr(points, "points", points)).tolist()))
    before = _contents(work)
    r = run_cli(["fit", "--landmarks", "einstein.json", "--image", "einstein.jpg", "-o", "."], tmp_path, cwd=work)
    assert r.status == 2 and r.stderr == ("candidefit: error: einstein.json: the output would replace the input "
                                          "einstein.json: write the output elsewhere\n")
    assert _contents(work) == before
    (work / "einstein.json").rename(work / "mine.json")
    for mine in ("einstein.json", "einstein_overlay.png"):
        (work / mine).write_text("my own")
        r = run_cli(["fit", "einstein.jpg", "--json"], tmp_path, cwd=work)  # -o: the current folder
        why = f"{mine}: not written by candidefit, and the output would replace it: remove it or write the output " \
              "elsewhere"
        assert r.status == 2 and r.stderr == f"candidefit: error: {why}\n" and json.loads(r.stdout) == {"error": why}
        assert (work / mine).read_text() == "my own"
        (work / mine).unlink()
    for _ in range(2):
        r = run_cli(["fit", "--landmarks", "mine.json", "--image", "einstein.jpg", "-o", "."], tmp_path,
                    cwd=work)
        assert r.status == 0, r.stderr
        assert sorted(check_set(work / "einstein.json")) == [
            "einstein_face0.obj", "einstein_face0.ply", "einstein_overlay.png"]
    before = _contents(work)  # an output of one photo is another photo of the run
    r = run_cli(["fit", "einstein.jpg", "einstein_overlay.png"], tmp_path, cwd=work)
    assert r.status == 2 and r.stderr == ("candidefit: error: einstein_overlay.png: the output would replace the input "
                                          "einstein_overlay.png: write the output elsewhere\n")
    assert _contents(work) == before


# --------------------------------------------------------------------------- inputs


def test_fifo_and_device_are_refused_before_reading(tmp_path, small_photo, fast_detector):
    os.mkfifo(tmp_path / "pipe.png")
    os.mkfifo(tmp_path / "pipe.mp4")
    with pytest.raises(InputError, match="FIFO"):
        read_regular_file(tmp_path / "pipe.png", 100, "image")
    r = run_cli(["fit", tmp_path / "pipe.png", "/dev/zero", small_photo, "-o", tmp_path / "out",
                 "--method", "A6-WP"], tmp_path, timeout=60)
    assert r.status == 1 and len(r.error_lines) == 2, r.stderr
    assert "pipe.png: is a FIFO" in r.error_lines[0] and "/dev/zero: is a character device" in r.error_lines[1]
    r = run_cli(["track", tmp_path / "pipe.mp4", "/dev/zero", "-o", tmp_path / "out", "--no-progress"],
                tmp_path, timeout=60)
    assert r.status == 2 and len(r.error_lines) == 2 and "FIFO" in r.error_lines[0], r.stderr


def test_corrupt_png_gives_one_line_and_no_libpng_chatter(small_photo, fast_detector, tmp_path):
    data = bytearray(small_photo.read_bytes())
    data[200:260] = bytes(60)
    (tmp_path / "corrupt.png").write_bytes(bytes(data))
    (tmp_path / "half.png").write_bytes(small_photo.read_bytes()[:3000])
    r = run_cli(["fit", tmp_path / "corrupt.png", tmp_path / "half.png", small_photo, "-o", tmp_path / "out",
                 "--method", "DLT-S-lambda"], tmp_path)
    assert r.status == 1
    lines = r.stderr.splitlines()
    assert lines == r.error_lines and len(lines) == 2, r.stderr  # nothing else on fd 2
    assert "corrupt.png: not an image file" in lines[0] and "half.png" in lines[1]


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height, with a few bytes of (broken) image data."""
    def chunk(kind, body):
        return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(100))) + chunk(b"IEND", b"")


def test_max_pixels_refuses_from_the_header(tmp_path, small_photo):
    pytest.importorskip("PIL")  # the header reader (in the image and detect extras)
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_header_only(10000, 10000))  # 100 MP claimed, 200 bytes of data
    with pytest.raises(InputError, match=r"max_pixels 40000000 refuses this image of 10000 x 10000 = "
                                         r"100,000,000 pixels \(100.0 MP"):
        read_image(bomb)  # refused from the header: decoding would say "not an image"
    with pytest.raises(InputError, match="not an image file"):
        read_image(bomb, max_pixels=0)  # no limit: OpenCV tries and finds the data broken
    bomb.write_bytes(_png_header_only(60000, 60000))  # beyond Pillow's own bomb check: its count
    with pytest.raises(InputError, match=r"refuses this image of 3,600,000,000 pixels \(3600.0 MP"):
        read_image(bomb)
    h, w = read_image(small_photo).shape[:2]
    with pytest.raises(InputError, match=f"{w} x {h}"):
        read_image(small_photo, max_pixels=w * h - 1)
    assert read_image(small_photo, max_pixels=w * h).shape == (h, w, 3)
    jpg = write_image(tmp_path / "f.jpg", read_image(small_photo))
    with pytest.raises(InputError, match="max_pixels 1000 refuses this image"):
        read_image(jpg, max_pixels=1000)
    big = tmp_path / "big.bmp"
    big.write_bytes(b"BM" + bytes(64 * 2**20))  # over the 64 MB floor of the byte bound
    with pytest.raises(InputError, match="image file too large"):
        read_image(big, max_pixels=1000)


def test_max_pixels_option(small_photo, tmp_path):
    r = run_cli(["fit", small_photo, "--max-pixels", 1000, "-o", tmp_path / "out"], tmp_path)
    assert r.status == 2 and len(r.error_lines) == 1 and "--max-pixels 1000 refuses this image" in r.error_lines[0]
    r = run_cli(["fit", small_photo, "--max-pixels", -1], tmp_path)
    assert r.status == 2 and "--max-pixels must be" in r.error_lines[0]


def _clip(path: Path, photo: Path, n: int, size=(320, 240)) -> Path:
    face = cv2.resize(read_image(photo), (200, 177))
    with VideoOverlayWriter(path, fps=25) as w:
        for k in range(n):
            frame = np.full((size[1], size[0], 3), 90, np.uint8)
            x = 40 + int(30 * np.sin(k / 20))
            frame[30:207, x:x + 200] = face
            w.write(frame)
    return path


@pytest.mark.slow
def test_non_utf8_paths_do_not_crash(small_photo, fast_detector, tmp_path):
    """OpenCV crashes (SIGSEGV) on such a str; every path now reaches it as bytes or an ASCII link."""
    d = tmp_path / BAD
    d.mkdir()
    photo = d / f"{BAD}.png"
    photo.write_bytes(small_photo.read_bytes())
    _clip(d / f"{BAD}.avi", small_photo, 4)
    out = tmp_path / f"out{BAD}"
    r = run_cli(["fit", photo, small_photo, "-o", out, "--method", "A6-WP", "--json"], tmp_path)
    assert r.status == 0, r.stderr
    assert sorted(check_set(out / f"{BAD}.json")) == [f"{BAD}_face0.obj", f"{BAD}_face0.ply", f"{BAD}_overlay.png"]
    check_set(out / "face.json")
    assert "\\xff" in (out / f"{BAD}.json").read_text().replace("\\udcff", "\\xff")  # escaped in JSON
    r = run_cli(["fit", photo, "-o", out, "--method", "A6-WP"], tmp_path)  # the human lines
    assert r.status == 0 and "caf\\xff.png: 1 of 1 face" in r.stdout, r.stderr
    r = run_cli(["track", d / f"{BAD}.avi", "-o", out, "--method", "A6-WP", "--camera", "weak",
                 "--no-progress"], tmp_path)
    assert r.status == 0, r.stderr
    assert sorted(check_set(out / f"{BAD}_track.json")) == sorted(
        [f"{BAD}_track.csv", f"{BAD}_overlay.mp4"] + [f"{BAD}_track.parquet"] * _has_pyarrow())
    assert not temp_files(out)


def _has_pyarrow() -> bool:
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def test_an_unexpected_exception_is_reported_against_its_input(small_photo, fast_detector, tmp_path, monkeypatch):
    from candidefit.fit.result import FitResult

    calls = []
    real = FitResult.export

    def first_fails(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise AttributeError("'ProjectiveCamera' object has no attribute 'R'")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(FitResult, "export", first_fails)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "other.png").symlink_to(small_photo)
    out = tmp_path / "out"
    r = run_cli(["fit", small_photo, tmp_path / "b" / "other.png", "-o", out, "--method", "DLT-S-lambda"], tmp_path)
    assert r.status == 1
    assert r.stderr.splitlines() == [f"candidefit: error: {small_photo}: internal error (AttributeError): "
                                     "'ProjectiveCamera' object has no attribute 'R'"]
    assert sorted(os.listdir(out)) == ["other.json", "other_face0.obj", "other_face0.ply", "other_overlay.png"]


# --------------------------------------------------------------------------- track


@pytest.mark.slow
def test_track_interrupted_keeps_a_partial_table_and_the_old_set(small_photo, model, tmp_path):
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import TrackOptions, track_video

    clip = _clip(tmp_path / "clip.avi", small_photo, 12)
    out = tmp_path / "out"
    det = DlibDetector(upsample=0)
    full = track_video(clip, det, out, model=model, method="A6-WP", camera="weak", track=TrackOptions(max_frames=6))
    assert full.complete and full.n_frames == 6
    before = {n: (out / n).read_bytes() for n in os.listdir(out)}

    def stop_at_4(index, face):
        if index == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as stopped:  # the frames done are kept, and the interruption raised
        track_video(clip, det, out, model=model, method="A6-WP", camera="weak", on_frame=stop_at_4)
    part = stopped.value.partial
    assert type(stopped.value) is KeyboardInterrupt  # plain: a script it stops exits 130
    assert part.interrupted == signal.SIGINT
    assert not part.complete and part.n_frames == 4
    assert part.summary()["interrupted_by"] == "SIGINT"
    names = check_set(out / "clip_track.partial.json")
    assert sorted(names) == sorted(["clip_track.partial.csv"] + ["clip_track.partial.parquet"] * _has_pyarrow())
    assert json.loads((out / "clip_track.partial.json").read_text())["complete"] is False
    assert {n: (out / n).read_bytes() for n in before} == before  # the complete set is untouched
    assert not temp_files(out)
    # a complete run replaces both sets; the partial one is gone
    again = track_video(clip, det, out, model=model, method="A6-WP", camera="weak", track=TrackOptions(max_frames=5))
    assert again.complete and not (out / "clip_track.partial.json").exists()
    assert sorted(os.listdir(out)) == sorted(before) and check_set(out / "clip_track.json")


def test_track_short_video_keeps_the_old_set(small_photo, model, tmp_path, monkeypatch):
    pytest.importorskip("dlib")
    import candidefit.photo.imaging as imaging
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import track_video

    clip = _clip(tmp_path / "clip.avi", small_photo, 4)
    out = tmp_path / "out"
    det = DlibDetector(upsample=0)
    track_video(clip, det, out, model=model, method="A6-WP", camera="weak")
    before = {n: (out / n).read_bytes() for n in os.listdir(out)}
    monkeypatch.setattr(imaging, "count_video_frames", lambda path: 2)  # VideoWriter failed silently
    with pytest.raises(InputError, match="reads back 2 of the 4 frames"):
        track_video(clip, det, out, model=model, method="A6-WP", camera="weak")
    assert {n: (out / n).read_bytes() for n in os.listdir(out)} == before


def test_track_interrupted_while_finishing_keeps_a_partial_table(small_photo, model, tmp_path, monkeypatch):
    pytest.importorskip("dlib")
    import candidefit.photo.imaging as imaging
    from candidefit.photo.detect import DlibDetector
    from candidefit.photo.tracking import track_video

    clip = _clip(tmp_path / "clip.avi", small_photo, 3)
    out = tmp_path / "out"

    def interrupted(path):
        raise KeyboardInterrupt  # Ctrl-C while the overlay video is read back

    monkeypatch.setattr(imaging, "count_video_frames", interrupted)
    with pytest.raises(KeyboardInterrupt) as stopped:
        track_video(clip, DlibDetector(upsample=0), out, model=model, method="A6-WP", camera="weak")
    res = stopped.value.partial
    assert not res.complete and res.n_frames == 3 and res.files["video"] is None
    assert sorted(check_set(out / "clip_track.partial.json")) == sorted(
        ["clip_track.partial.csv"] + ["clip_track.partial.parquet"] * _has_pyarrow())
    assert not (out / "clip_track.json").exists() and not temp_files(out)


def test_track_refuses_before_the_first_frame_to_replace_a_users_file(small_photo, model, tmp_path):
    """In this process (after the forked runs: a child forked after OpenCV read a video can hang)."""
    from candidefit.photo.tracking import track_video

    clip = _clip(tmp_path / "clip.avi", small_photo, 3)
    (tmp_path / "clip_track.csv").write_text("frame,mine\n")
    calls: list = []
    with pytest.raises(InputError, match=r"clip_track\.csv: not written by candidefit, and the output would"):
        track_video(clip, SimpleNamespace(detect=lambda image: calls.append(1) or []), tmp_path, model=model)
    assert calls == [] and sorted(os.listdir(tmp_path)) == ["clip.avi", "clip_track.csv"]
    (tmp_path / "clip_track.csv").unlink()
    os.link(clip, tmp_path / "clip_overlay.mp4")  # the video itself at an output's name
    with pytest.raises(InputError) as err:
        track_video(clip, SimpleNamespace(detect=lambda image: calls.append(1) or []), tmp_path, model=model)
    assert err.value.param == "video" and err.value.message.startswith(f"the output would replace the input {clip}:")
    assert calls == [] and sorted(os.listdir(tmp_path)) == ["clip.avi", "clip_overlay.mp4"]
