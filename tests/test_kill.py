"""Kill tests: ``fit`` on 8 small photos and ``track`` on a 300-frame clip, killed by SIGINT,
SIGTERM and SIGKILL at random (seeded) moments, 10 times each.

After every kill each output set on disk is complete or absent (its JSON parses and every file
it lists exists with the listed size and SHA-256 and parses), the previous outputs are intact,
and after SIGINT/SIGTERM no temporary file is left; the next unkilled run leaves none at all.

The commands run in forked children of the test process (``forked_cli``) that share one
prebuilt dlib detector, so each run costs its work only (no interpreter and model start-up):
what is killed is ``candidefit.cli.app.main`` with the signal handling of a real run.
"""

from __future__ import annotations

import json
import os
import random
import signal
import time
from pathlib import Path

import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("dlib")

from candidefit.photo.imaging import read_image, write_image  # noqa: E402
from forked_cli import run_cli, start_cli  # noqa: E402
from test_outputs import _clip, check_set, temp_files  # noqa: E402
from test_outputs import _has_pyarrow as _pq  # noqa: E402

pytestmark = pytest.mark.slow

RUNS = 10  # per signal and command
SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]


@pytest.fixture(scope="module")
def photos(shared_dir, tmp_path_factory) -> list[Path]:
    """8 small photos (obama.jpg and image_0010.png at 360 and 300 px, and mirrored)."""
    d = tmp_path_factory.mktemp("photos")
    out = []
    for name in ("obama.jpg", "image_0010.png"):
        img = read_image(shared_dir / "images" / name)
        for side in (360, 300):
            s = side / max(img.shape[:2])
            small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            for flip in (False, True):
                p = d / f"{Path(name).stem}_{side}{'_m' if flip else ''}.png"
                out.append(write_image(p, small[:, ::-1] if flip else small))
    return out


@pytest.fixture(scope="module")
def clip(shared_dir, tmp_path_factory) -> Path:
    """A 300-frame 320x240 clip of a moving face (from obama.jpg)."""
    d = tmp_path_factory.mktemp("clip")
    face = write_image(d / "face.png", read_image(shared_dir / "images" / "obama.jpg")[60:520, 240:760])
    return _clip(d / "clip.avi", face, 300)


@pytest.fixture(scope="module")
def warm(photos, clip, fast_detector, tmp_path_factory):
    """Run each command once in this process, so that the modules they import lazily (SciPy,
    trimesh, pyarrow, ...) are loaded before the children are forked."""
    from candidefit.cli.app import main

    d = tmp_path_factory.mktemp("warm")
    assert main(["fit", str(photos[0]), "-o", str(d), "--method", "A6-WP"]) == 0
    assert main(["track", str(clip), "-o", str(d), "--method", "A6-WP", "--camera", "weak", "--max-frames", "2",
                 "--no-progress"]) == 0


def _all_listed(out: Path) -> set[str]:
    names = set()
    for m in out.glob("[!.]*.json"):  # not the temporary files
        names |= set(check_set(m)) | {m.name}
    return names


def _expected_status(sig: int) -> set[int]:
    """0 (finished first), 128 + signal (our handlers), or killed by the signal itself (SIGKILL;
    SIGTERM before the command installed its handler, while nothing is written)."""
    return {0, 128 + sig, -sig} if sig != signal.SIGINT else {0, 130}


def _without_fit_warnings(stderr: str) -> list[str]:
    """The lines of ``stderr`` but the sanity-check warnings of the fits (``candidefit: warning:
    PATH: face K: code: ...``, track's ``sanity-check warnings on N of M frames`` and its folded frames)."""
    return [ln for ln in stderr.splitlines()
            if not (ln.startswith("candidefit: warning: ")
                    and (": face " in ln or "sanity-check warnings" in ln or "the fitted mesh folds" in ln))]


def _check_interrupted_message(stderr: str, sig: int) -> None:
    """One line ``candidefit: interrupted (SIG...)``; or nothing, for a signal that came while
    Typer was still parsing the command line (Typer turns that into a silent exit 130). The
    fits' own warning lines (A6-WP folds the mesh: ``mesh_folded``) are not part of it."""
    lines = _without_fit_warnings(stderr)
    if sig == signal.SIGINT and not lines:
        return
    if sig == signal.SIGINT:  # candidefit.cli.app.main's one line for exit status 130
        assert lines[-1] == "candidefit: interrupted" \
            or lines[-1].startswith("candidefit: interrupted (SIGINT)"), stderr
    else:
        assert lines[-1].startswith(f"candidefit: interrupted ({signal.Signals(sig).name})"), stderr
    assert all(("complete: false" in ln or "nothing written" in ln) and ": interrupted after " in ln
               for ln in lines[:-1]), stderr  # track's line naming the partial set


def _kill_runs(args, out: Path, logdir: Path, sig: int, seed: int, check, after=None) -> list[int]:
    """One run to its end, then ``RUNS`` runs killed by ``sig`` at seeded random moments within
    that run's duration, then one more run to its end. The moments are in CPU time of the run
    (the killed run is signalled once it has used a random fraction of the first run's CPU
    time), so that a loaded machine, which stretches the wall time, does not move them past
    the end of the runs.

    After every killed run ``check(status)`` judges the outputs, and (but for SIGKILL) no
    temporary file or file outside a set is left; ``after()`` is called after the first run and
    after every killed one (to note the sets the next runs must keep). Checks that some kill
    landed inside a run and that the last run leaves no temporary file. Returns the statuses
    of the killed runs."""
    base = run_cli(args, logdir)
    assert base.status == 0, base.stderr
    if after is not None:
        after()
    cpu = base.cpu_s
    assert cpu is not None and cpu > 0
    rng = random.Random(seed)
    statuses = []
    for _ in range(RUNS):  # 10 killed runs
        child = start_cli(args, logdir)
        child.wait_for_cpu(rng.uniform(0.0, cpu))
        child.send(sig)
        status = child.wait(120)
        assert status in _expected_status(sig), (status, child.stderr)
        statuses.append(status)
        if status == 128 + sig:
            _check_interrupted_message(child.stderr, sig)
        check(status)
        if sig != signal.SIGKILL:
            assert not temp_files(out)
            assert set(os.listdir(out)) == _all_listed(out)  # no file outside a set
        if after is not None:
            after()
    assert any(s != 0 for s in statuses)  # the kills did land inside runs
    final = run_cli(args, logdir)
    assert final.status == 0, final.stderr
    assert not temp_files(out)
    assert set(os.listdir(out)) == _all_listed(out)
    return statuses


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_fit_killed(sig, photos, fast_detector, warm, tmp_path):
    out = tmp_path / "out"
    args = ["fit", *photos, "-o", out, "--method", "A6-WP"]
    stems = [p.stem for p in photos]

    def check(status):
        present = [s for s in stems if (out / f"{s}.json").exists()]
        for s in present:
            assert len(check_set(out / f"{s}.json")) == 3  # overlay + 2 meshes
        if sig != signal.SIGKILL:  # the commit is never cut by SIGINT/SIGTERM
            assert present == stems

    _kill_runs(args, out, tmp_path, sig, seed=int(sig), check=check)
    assert sorted(p.name for p in out.glob("[!.]*.json")) == sorted(f"{s}.json" for s in stems)


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_track_killed(sig, clip, fast_detector, warm, tmp_path):
    out = tmp_path / "out"
    frames = 12
    args = ["track", clip, "-o", out, "--method", "A6-WP", "--camera", "weak", "--max-frames", frames,
            "--no-progress"]
    manifest, partial = out / "clip_track.json", out / "clip_track.partial.json"
    complete_before: dict[str, bytes] = {}

    def check(status):
        if manifest.exists():
            check_set(manifest)
            d = json.loads(manifest.read_text())
            assert d["complete"] is True and d["frames"] == frames
        else:
            assert sig == signal.SIGKILL  # only a SIGKILL inside the commit's renames
        if status == 128 + sig and manifest.read_bytes() == complete_before[manifest.name]:
            # interrupted: the complete set is the previous one, byte for byte (or, for a signal
            # held back during the final commit, the new complete set checked above)
            assert {n: (out / n).read_bytes() for n in complete_before} == complete_before
        if partial.exists():
            check_set(partial)
            d = json.loads(partial.read_text())
            assert d["complete"] is False and 1 <= d["frames"] <= frames  # all: cut while finishing
            assert d["interrupted_by"] in ("SIGINT", "SIGTERM")

    def snapshot():  # the complete set that later interrupted runs must keep
        if manifest.exists():
            complete_before.clear()
            for n in check_set(manifest) + [manifest.name]:
                complete_before[n] = (out / n).read_bytes()

    _kill_runs(args, out, tmp_path, sig, seed=100 + int(sig), check=check, after=snapshot)
    assert not partial.exists()
    assert set(os.listdir(out)) == {
        "clip_track.json", "clip_track.csv", "clip_overlay.mp4", *(["clip_track.parquet"] if _pq() else [])}


def test_real_process_sigint_track(clip, tmp_path):
    """One real ``candidefit`` process (interpreter start-up and all) interrupted mid-track."""
    import subprocess
    import sys

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "candidefit.cli", "track", str(clip), "-o", str(out),
                             "--method", "A6-WP", "--camera", "weak", "--upsample", "0", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    def video_started() -> bool:  # the first overlay frame is written
        return any(p.stat().st_size > 0 for p in out.glob(".candidefit-tmp-*.mp4"))

    while not video_started() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    lines = _without_fit_warnings(err.decode())
    assert "complete: false" in lines[-2] and lines[-1] == "candidefit: interrupted" and len(lines) == 2, err
    check_set(out / "clip_track.partial.json")
    d = json.loads((out / "clip_track.partial.json").read_text())
    assert d["complete"] is False and 1 <= d["frames"] < 300 and d["interrupted_by"] == "SIGINT"
    assert not temp_files(out) and not (out / "clip_track.json").exists()
    assert sorted(os.listdir(out)) == sorted(
        ["clip_track.partial.json", "clip_track.partial.csv"] + (["clip_track.partial.parquet"] if _pq() else []))


def test_real_process_sigterm_fit(photos, tmp_path):
    """One real ``candidefit fit`` process terminated (SIGTERM) once its first set is written."""
    import subprocess
    import sys

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "candidefit.cli", "fit", *map(str, photos * 3), "-o", str(out),
                             "--method", "A6-WP", "--upsample", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list(out.glob("[!.]*.json")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    lines = _without_fit_warnings(err.decode())
    assert lines[-1].startswith("candidefit: interrupted (SIGTERM)") and len(lines) <= 2, err  # (+ a name warning)
    assert not temp_files(out) and 1 <= len(list(out.glob("[!.]*.json"))) < 24
    assert set(os.listdir(out)) == _all_listed(out)
