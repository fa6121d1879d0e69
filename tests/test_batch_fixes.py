"""``candidefit batch`` in real use (task batchfix): every overlay set named by the plan, warnings
after a refusal, the ``--json`` failures in the command line's words, an edited manifest refused,
an input given twice said so, each row naming its overlay file."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from candidefit.batch.plan import plan_units
from candidefit.batch.units import LandmarkFile, PhotoChunk
from candidefit.batch.work import BatchConfig, WorkerState


def _warnings(err: str) -> list[str]:
    assert "Traceback" not in err, err
    return [line.removeprefix("candidefit: warning: ") for line in err.splitlines()
            if line.startswith("candidefit: warning: ")]


def _errors(err: str) -> list[str]:
    return [line.removeprefix("candidefit: error: ") for line in err.splitlines()
            if line.startswith("candidefit: error: ")]


def _main(capsys, *args: str) -> tuple[int, str, str]:
    """``candidefit batch ARGS`` in this process: the exit status, stdout and stderr."""
    from candidefit.cli.app import main

    rc = main(["batch", *args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


# ------------------------------------------------------------------ 1. overlay names planned for every unit


def test_a_photo_or_landmark_file_given_alone_has_its_overlay_name_planned(tmp_path, shared_dir, model):
    """A photo and a landmark file given alone (not in a folder) get their overlay set's name from the
    plan, as a folder's photos do: a stem over 200 bytes shortened, one warning line each (none was
    said: the worker fell back to the stem); the worker writes the planned name, nothing else."""
    from candidefit.photo.outputs import output_name

    stem = "x" * 230
    folder = tmp_path / "in"
    folder.mkdir()
    photo, pts = folder / f"{stem}.jpg", folder / f"{stem}.pts"
    shutil.copy(shared_dir / "images" / "einstein.jpg", photo)
    shutil.copy(shared_dir / "images" / "einstein.pts", pts)
    out = tmp_path / "out"
    warned: list[str] = []
    units = plan_units([photo, pts], BatchConfig(out=str(out), overlays=True), warned.append)
    short = output_name(stem)[0]
    assert len(short) == 200 and short != stem
    assert [type(u) for u in units] == [PhotoChunk, LandmarkFile]
    assert units[0].names == (short,) and units[1].name == short
    note = f"overlay output name shortened to {short} (the file name is 230 bytes long)"
    assert warned == [f"{photo}: {note}", f"{pts}: {note}"]
    assert plan_units([photo, pts], BatchConfig(out=str(out)), warned.append) and len(warned) == 2  # no overlays

    pytest.importorskip("cv2", reason="drawing the overlay needs OpenCV (the image extra)")
    chosen = LandmarkFile(units[1].input, str(pts), 0, image=str(photo), name="chosen")
    (row,) = chosen.rows(WorkerState(model), BatchConfig(out=str(out), overlays=True))
    assert row["error"] is None
    assert sorted(p.name for p in (out / "_overlays" / chosen.input).iterdir()) == [
        "chosen.json", "chosen_face0.obj", "chosen_face0.ply", "chosen_overlay.png"]
    (row,) = LandmarkFile("y", str(pts), 0, image=str(photo)).rows(WorkerState(model),
                                                                    BatchConfig(out=str(out), overlays=True))
    assert row["error"] == "internal error (ValueError): an overlay set without a planned name"
    assert not (out / "_overlays" / "y").exists()


# ------------------------------------------------------------------ 2. refuse first, then warn


@pytest.mark.slow
def test_the_plans_warnings_come_after_a_refusal_and_overlay_ones_only_for_units_fitted(in_process, shared_dir,
                                                                                        tmp_path, capsys):
    """A folder of ``x.jpg``, ``x.png`` and ``notes.txt`` with ``--overlays``: its two warnings (the file
    skipped, the overlay set renamed ``x-2``) are said by a run that fits; a run then refused (other
    settings, ``-o`` a file) says its one error line and no warning; a resume with nothing to fit
    writes no overlay, and says no overlay warning (the skipped file's still)."""
    folder = tmp_path / "shots"
    folder.mkdir()
    for name in ("x.jpg", "x.png"):
        shutil.copy(shared_dir / "images" / "einstein.jpg", folder / name)
    (folder / "notes.txt").write_text("mine")
    out = tmp_path / "out"
    args = (str(folder), "-o", str(out), "--overlays", "--no-progress")
    skipped = f"{folder}: skipped 1 file (not a photo, video or landmark file by its extension, or candidefit's " \
              "NAME_overlay.png): notes.txt"
    renamed = f"{folder / 'x.png'}: overlay outputs named x-2 (an earlier input has the name x)"
    rc, _, err = _main(capsys, *args)
    assert rc == 0 and _warnings(err) == [skipped, renamed] and len(in_process) == 2, err
    assert sorted(p.name for p in out.glob("_overlays/*/*_overlay.png")) == ["x-2_overlay.png", "x_overlay.png"]

    rc, _, err = _main(capsys, *args, "--every", "2")
    assert rc == 2 and _warnings(err) == [], err
    assert _errors(err) == [f"{out}: holds a batch made with other settings (every 1 there, 2 now); use another "
                            "output folder, the same settings, or start again with --restart"]
    (tmp_path / "file").write_text("")
    rc, _, err = _main(capsys, str(folder), "-o", str(tmp_path / "file"), "--overlays", "--no-progress")
    assert rc == 2 and _warnings(err) == [] and _errors(err) == [f"{tmp_path / 'file'}: is not a folder"], err

    rc, _, err = _main(capsys, *args)
    assert rc == 0 and _warnings(err) == [skipped] and len(in_process) == 2, err


# ------------------------------------------------------------------ 3. --json's failures in the command line's words


def test_the_json_failures_name_flags_as_the_error_lines_do(in_process, shared_dir, tmp_path, capsys):
    """``batch --json`` of a landmark file without a photo or --image-size, one of 478 points (the
    scheme ibug68's 68) and a good one: exit 1; ``failed`` names ``--image-size`` and ``give --scheme
    mediapipe478`` (not ``image_size``, ``scheme='mediapipe478'``), the very lines of stderr."""
    import json

    lone, many, good = (tmp_path / d for d in ("lone", "many", "good"))
    for d in (lone, many, good):
        d.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.pts", lone / "face.pts")
    shutil.copy(shared_dir / "images" / "einstein.pts", good / "face.pts")
    points = "\n".join(f"{100 + k % 30 * 7} {100 + k // 30 * 9}" for k in range(478))
    (many / "face.pts").write_text(f"version: 1\nn_points: 478\n{{\n{points}\n}}\n")
    for d in (many, good):
        shutil.copy(shared_dir / "images" / "einstein.jpg", d / "face.jpg")
    rc, out, err = _main(capsys, str(lone / "face.pts"), str(many / "face.pts"), str(good / "face.pts"),
                         "-o", str(tmp_path / "out"), "--json", "--no-progress")
    summary = json.loads(out)
    assert rc == 1 and summary["faces"] == 1 and summary["failures"] == 2, err
    assert summary["failed"] == [
        f"{lone / 'face.pts'}: no photo of the same name beside the landmark file, and no image size given "
        "(--image-size)",
        f"{many / 'face.pts'}: 478 landmarks given, the scheme 'ibug68' has 68 points; for 478 points give --scheme "
        "mediapipe478"]
    assert _errors(err) == summary["failed"]


# ------------------------------------------------------------------ 4. an edited manifest refused


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_an_edited_batch_manifest_is_refused_a_reformatted_or_old_one_trusted(in_process, shared_dir, tmp_path,
                                                                             capsys):
    """``_manifest.json`` records its own digest (``outputs.manifest_sha256``, the output sets'): one edited
    to pass other settings (``every`` 2, its fingerprint) is refused by a resume, by --restart and by
    ``batch.read`` with one line naming it, exit 2, nothing touched (it was trusted: nothing to do, the rows
    of ``--every 1``); pretty-printed with its keys sorted it is the same manifest; one of an earlier release
    (no ``outputs``) is resumed and rewritten with its digest."""
    import json

    import candidefit.batch
    from candidefit.errors import InputError
    from candidefit.io.fileset import manifest_digest

    pts = tmp_path / "in" / "face.pts"
    pts.parent.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.pts", pts)
    out = tmp_path / "out"
    args = (str(pts), "-o", str(out), "--image-size", "817", "1024", "--no-progress")
    assert _main(capsys, *args)[0] == 0
    path = out / "_manifest.json"
    written = json.loads(path.read_text())
    assert written["outputs"] == {"manifest_sha256": manifest_digest(written)}
    edited = dict(written, fingerprint=BatchConfig(every=2).fingerprint(),
                  settings=BatchConfig(every=2, image_size=(817, 1024)).fingerprint_fields())
    path.write_text(json.dumps(edited, indent=1))
    before = _tree(tmp_path)
    for extra in (("--every", "2"), ("--every", "2", "--restart"), ()):
        rc, _, err = _main(capsys, *args, *extra)
        assert rc == 2 and _errors(err) == [
            f"{path}: changed since candidefit wrote it (its content is not its outputs.manifest_sha256): nothing "
            "was read, written or removed; put it back as it was, or use another output folder"], err
        assert _tree(tmp_path) == before and len(in_process) == 1
    with pytest.raises(InputError, match="changed since candidefit wrote it"):
        candidefit.batch.read(out)

    path.write_text(json.dumps(written, indent=4, sort_keys=True))  # as jq -S writes it
    rc, _, err = _main(capsys, *args)
    assert rc == 0 and len(in_process) == 1, err
    old = {k: v for k, v in written.items() if k != "outputs"}
    path.write_text(json.dumps(old))
    rc, _, err = _main(capsys, *args)
    assert rc == 0 and len(in_process) == 1, err
    assert json.loads(path.read_text())["outputs"] == {"manifest_sha256": manifest_digest(written)}
    assert len(candidefit.batch.read(out)) == 1


# ------------------------------------------------------------------ 5. an input given twice


def test_an_input_given_more_than_once_is_fitted_once_with_one_warning(in_process, shared_dir, tmp_path, capsys,
                                                                      monkeypatch):
    """``batch a.pts ./a.pts b.pts a.pts``: one warning line naming ``a.pts`` and its 3 times, each file
    fitted once (it was deduplicated silently; the two files of ``.`` are one input, in 2 units); a missing
    file given twice is its one error line only."""
    monkeypatch.chdir(tmp_path)
    for name in ("a.pts", "b.pts"):
        shutil.copy(shared_dir / "images" / "einstein.pts", name)
    rc, _, err = _main(capsys, "a.pts", "./a.pts", "b.pts", "a.pts", "-o", "out", "--image-size", "817", "1024",
                       "--no-progress")
    assert rc == 0 and _warnings(err) == ["a.pts: given 3 times; fitted once"], err
    assert sorted(f for u in in_process for f in u.files) == ["a.pts", "b.pts"] and len(in_process) == 2
    rc, _, err = _main(capsys, "gone.pts", "gone.pts", "-o", "out2", "--no-progress")
    assert rc == 2 and _warnings(err) == [] and _errors(err) == ["gone.pts: no such file or folder"], err
    assert not Path("out2").exists()


# ------------------------------------------------------------------ 6. each row names its overlay file


@pytest.mark.slow
def test_each_row_names_its_overlay_file_relative_to_the_dataset(in_process, shared_dir, tmp_path, capsys):
    """``--overlays`` on a folder (a face, a photo without one), a landmark file with its photo and one
    without: the rows of a drawn photo name its ``_overlays/INPUT/NAME_overlay.png`` (relative to -o, a
    file there), the others an empty ``overlay``; without --overlays every row's is empty."""
    import cv2
    import numpy as np

    import candidefit.batch
    from candidefit.batch.plan import input_slug

    shots, marked, lone = (tmp_path / d for d in ("shots", "marked", "lone"))
    for d in (shots, marked, lone):
        d.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.jpg", shots / "x.jpg")
    cv2.imwrite(str(shots / "blank.png"), np.full((120, 160, 3), 128, np.uint8))
    for d in (marked, lone):
        shutil.copy(shared_dir / "images" / "einstein.pts", d / "face.pts")
    shutil.copy(shared_dir / "images" / "einstein.jpg", marked / "face.jpg")
    inputs = (str(shots), str(marked / "face.pts"), str(lone / "face.pts"), "--image-size", "817", "1024",
              "--no-progress")
    out = tmp_path / "out"
    rc, _, err = _main(capsys, *inputs, "-o", str(out), "--overlays")
    assert rc == 1, err  # blank.png: no face found
    df = candidefit.batch.read(out)
    got = dict(zip(df["item"], df["overlay"], strict=True))
    assert got == {str(shots / "blank.png"): "", str(lone / "face.pts"): "",
                   str(shots / "x.jpg"): f"_overlays/{input_slug(str(shots))}/x_overlay.png",
                   str(marked / "face.jpg"): f"_overlays/{input_slug(str(marked / 'face.pts'))}/face_overlay.png"}
    assert sorted(p.relative_to(out).as_posix() for p in out.glob("_overlays/*/*_overlay.png")) == sorted(
        v for v in got.values() if v)
    rc, _, err = _main(capsys, *inputs, "-o", str(tmp_path / "plain"))
    assert rc == 1 and candidefit.batch.read(tmp_path / "plain")["overlay"].tolist() == [""] * 4, err


def test_a_resume_with_overlays_of_units_fitted_without_says_they_have_none(in_process, shared_dir, tmp_path,
                                                                            capsys):
    """``batch IN -o OUT`` then ``batch IN -o OUT --overlays``: nothing to fit, and one warning that the
    inputs already done have no overlays and ``--restart`` draws them (trial 2: it said nothing); a run
    that drew them says nothing more."""
    pytest.importorskip("cv2", reason="drawing the overlay needs OpenCV (the image extra)")
    folder = tmp_path / "shots"
    folder.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder / "e.jpg")
    out = tmp_path / "out"
    rc, _, err = _main(capsys, str(folder), "-o", str(out), "--no-progress")
    assert rc == 0 and _warnings(err) == [], err
    rc, _, err = _main(capsys, str(folder), "-o", str(out), "--overlays", "--no-progress")
    (line,) = _warnings(err)
    assert rc == 0 and line.startswith("1 input already done has no overlays") and line.endswith(
        "--restart draws every one"), err
    rc, _, err = _main(capsys, str(folder), "-o", str(out), "--overlays", "--restart", "--no-progress")
    assert rc == 0 and _warnings(err) == [] and list(out.glob("_overlays/*/e_overlay.png")), err
    rc, _, err = _main(capsys, str(folder), "-o", str(out), "--overlays", "--no-progress")
    assert rc == 0 and _warnings(err) == [], err


def test_a_photo_given_alone_and_in_a_folder_input_is_fitted_once(in_process, shared_dir, tmp_path, capsys):
    """``batch DIR DIR/e.jpg`` (or the photo first, or through a link to DIR): one warning naming
    the photo and the folder, one fit (trial 2: it was fitted twice, silently)."""
    folder = tmp_path / "shots"
    folder.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder / "e.jpg")
    (tmp_path / "link").symlink_to(folder, target_is_directory=True)
    for n, args in enumerate([(folder, folder / "e.jpg"), (folder / "e.jpg", folder),
                              (folder, tmp_path / "link")]):
        in_process.clear()
        rc, _, err = _main(capsys, *map(str, args), "-o", str(tmp_path / f"out{n}"), "--no-progress")
        assert rc == 0 and len(in_process) == 1, err
        expected = ([f"{args[1 if n == 0 else 0]}: also in the folder input {folder.resolve()}; fitted once, "
                     "as the folder's"] if n < 2 else [f"{folder}: given 2 times; fitted once"])
        assert _warnings(err) == expected, err
