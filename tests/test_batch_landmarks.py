"""``candidefit batch`` on many landmark files (task lmchunks): planned in chunks (one unit, one
partition per up to LANDMARKS_PER_CHUNK files), each file its own rows or error row, a folder of
them accepted, a resume chunking as the run it resumes (no face fitted twice)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from candidefit.batch.dataset import done_keys
from candidefit.batch.plan import (
    LANDMARKS_PER_CHUNK,
    _per_unit,
    input_slug,
    keep_file_chunks,
    landmarks_slug,
    plan_units,
)
from candidefit.batch.units import FailedInput, LandmarkChunk, LandmarkFile, PhotoChunk
from candidefit.batch.work import BatchConfig, WorkerState
from candidefit.io.landmarks import read_landmarks, write_pts

SIZE = (450, 450)


def _pts_folder(shared_dir: Path, folder: Path, n: int) -> list[Path]:
    """``n`` AFLW2000 faces' landmarks (images 450 x 450) as ``face000.pts`` ... in ``folder``."""
    folder.mkdir(parents=True)
    with open(shared_dir / "aflw2000" / "landmarks_pt3d68.csv", newline="") as f:
        rows = [r for _, r in zip(range(n), csv.DictReader(f), strict=False)]
    return [write_pts(folder / f"face{k:03d}.pts", np.array([[float(r[f"x{i}"]) - 1, float(r[f"y{i}"]) - 1]
                                                               for i in range(68)])) for k, r in enumerate(rows)]


def _main(capsys, *args: str) -> tuple[int, str, str]:
    from candidefit.cli.app import main

    rc = main(["batch", *args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_landmark_files_are_planned_in_chunks_the_same_from_a_folder_or_as_arguments(shared_dir, tmp_path):
    """40 files: 20 units of 2 (a small input spread over 16 units or more), one input
    ``FOLDER.landmarks`` whether the folder or its files are given; 10,000: 250 a unit; a single
    file argument is still a LandmarkFile of its own."""
    files = _pts_folder(shared_dir, tmp_path / "marks", 40)
    config = BatchConfig(image_size=SIZE)
    warned: list[str] = []
    from_folder = plan_units([tmp_path / "marks"], config, warned.append)
    from_args = plan_units([str(f) for f in files], config, warned.append)
    assert warned == []
    assert [type(u) for u in from_folder] == [LandmarkChunk] * 20 and [u.n_items for u in from_folder] == [2] * 20
    assert [u.key for u in from_args] == [u.key for u in from_folder]
    assert from_folder[0].key == f"input={landmarks_slug(str(tmp_path / 'marks'))}/part-00000.parquet"
    assert [f for u in from_args for f in u.files] == [str(f) for f in files]
    assert from_args[0].source == str(tmp_path / "marks") and from_args[3].images == (None, None)
    assert (_per_unit(10_000, LANDMARKS_PER_CHUNK), _per_unit(600, LANDMARKS_PER_CHUNK)) == (250, 37)
    (one,) = plan_units([files[0]], config, warned.append)
    assert isinstance(one, LandmarkFile) and one.key == f"input={input_slug(str(files[0]))}/part-00000.parquet"


def test_a_bad_file_in_a_chunk_is_one_error_row_the_others_fitted(shared_dir, model, tmp_path):
    """A chunk of 3 files, the middle one not landmarks: 3 rows, in order, row 1 its error naming
    the file, rows 0 and 2 the library's fits of their files."""
    from candidefit.photo.pipeline import fit_image

    good = _pts_folder(shared_dir, tmp_path / "m", 2)
    bad = tmp_path / "m" / "face001b.pts"
    bad.write_text("version: 1\nn_points: 68\n{\n1 2\n}\n")
    files = (str(good[0]), str(bad), str(good[1]))
    unit = LandmarkChunk("x.landmarks", str(tmp_path / "m"), 0, files=files, images=(None,) * 3, names=("",) * 3,
                         image_size=SIZE)
    rows = unit.rows(WorkerState(model), BatchConfig(image_size=SIZE))
    assert [r["row"] for r in rows] == [0, 1, 2] and [r["item"] for r in rows] == list(files)
    assert [r["error"] is None for r in rows] == [True, False, True]
    assert rows[1]["error"].startswith(f"{bad}") and rows[1]["face"] == -1
    for k in (0, 2):
        expected = fit_image(None, landmarks=read_landmarks(files[k]), image_size=SIZE, model=model).faces[0].result
        assert rows[k]["SU0"] == expected.parameters.s[0] and rows[k]["yaw_deg"] == pytest.approx(
            expected.pose.yaw, abs=1e-12)


def test_a_folder_of_pts_is_accepted_by_the_cli_and_a_resume_fits_nothing_twice(in_process, shared_dir, tmp_path,
                                                                                  capsys):
    """``candidefit batch DIR --image-size 450 450`` on 40 .pts: exit 0, 40 rows, 20 partitions; a
    partition deleted: the resume fits that unit alone (2 faces), 40 rows, each file once; the same
    files given as arguments: nothing to do. Without --image-size: one error line, exit 2, nothing written."""
    import candidefit.batch

    files = _pts_folder(shared_dir, tmp_path / "marks", 40)
    out = tmp_path / "out"
    args = ("-o", str(out), "--image-size", "450", "450", "--no-progress", "--json")
    rc, stdout, err = _main(capsys, str(tmp_path / "marks"), *args)
    assert rc == 0 and "candidefit: warning" not in err, err
    assert (json.loads(stdout)["faces"], len(done_keys(out)), len(in_process)) == (40, 20, 20)
    first = candidefit.batch.read(out)
    assert first.item.tolist() == [str(f) for f in files] and first.error.isna().all()
    gone = sorted(done_keys(out))[7]
    (out / gone).unlink()
    rc, stdout, _ = _main(capsys, str(tmp_path / "marks"), *args)
    assert rc == 0 and (json.loads(stdout)["faces_run"], len(in_process)) == (2, 21)
    assert in_process[-1].key == gone and in_process[-1].files == tuple(map(str, files[14:16]))
    again = candidefit.batch.read(out)
    assert again.item.tolist() == first.item.tolist()
    assert again.drop(columns=[c for c in again.columns if c.startswith("t_")]).equals(
        first.drop(columns=[c for c in first.columns if c.startswith("t_")]))
    rc, stdout, _ = _main(capsys, *map(str, files), *args)
    assert rc == 0 and json.loads(stdout)["units_run"] == 0 and len(in_process) == 21
    rc, _, err = _main(capsys, str(tmp_path / "marks"), "-o", str(tmp_path / "o2"), "--no-progress")
    assert rc == 2 and not (tmp_path / "o2").exists()
    assert err.strip() == (f"candidefit: error: {tmp_path / 'marks'}: nothing to fit in the folder (or below it): "
                           "its 40 landmark files have no photo of the same name beside it, and no image size "
                           "is given (--image-size)")


def test_a_folder_with_photos_and_landmark_files(shared_dir, tmp_path):
    """a.jpg + a.pts: one face, fitted from a.pts (a.jpg its size and overlay, not detected too);
    b.jpg: detected; c.pts: fitted with the image size, or without one skipped with a warning;
    a NAME.json beside candidefit's NAME_overlay.png is not landmarks."""
    folder = tmp_path / "shots"
    folder.mkdir()
    for name in ("a.jpg", "b.jpg"):
        shutil.copy(shared_dir / "images" / "einstein.jpg", folder / name)
    shutil.copy(shared_dir / "images" / "einstein.pts", folder / "a.pts")
    shutil.copy(shared_dir / "images" / "einstein.pts", folder / "c.pts")
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder / "b_overlay.png")
    (folder / "b.json").write_text("{}")
    warned: list[str] = []
    units = plan_units([folder], BatchConfig(image_size=SIZE, overlays=True), warned.append)
    assert [type(u) for u in units] == [PhotoChunk, LandmarkChunk, LandmarkChunk]
    assert units[0].files == (str(folder / "b.jpg"),)
    assert [(u.files, u.images, u.names) for u in units[1:]] == [
        ((str(folder / "a.pts"),), (str(folder / "a.jpg"),), ("a",)), ((str(folder / "c.pts"),), (None,), ("",))]
    assert units[1].draws_overlays and not units[2].draws_overlays
    assert warned == [f"{folder}: skipped 2 files (not a photo, video or landmark file by its extension, or "
                      "candidefit's NAME_overlay.png): b.json, b_overlay.png"]
    warned.clear()
    units = plan_units([folder], BatchConfig(), warned.append)
    assert [type(u) for u in units] == [PhotoChunk, LandmarkChunk] and units[1].files == (str(folder / "a.pts"),)
    assert warned[1] == (f"{folder}: skipped 1 file (landmark files without a photo of the same name beside them, "
                         "and no image size given (image_size)): c.pts")
    only = tmp_path / "only"
    only.mkdir()
    (only / "x.pts").write_text("version: 1\n")
    (failed,) = plan_units([only], BatchConfig(), warned.append)
    assert isinstance(failed, FailedInput)
    assert failed.message == (f"{only}: nothing to fit in the folder (or below it): its 1 landmark file has no "
                              "photo of the same name beside it, and no image size is given (image_size)")


def test_a_resume_keeps_the_earlier_chunks_and_single_file_units(shared_dir, tmp_path):
    """Against an earlier manifest: chunks of 3 (another release's size) planned again as 3; files
    an earlier release fitted as LandmarkFile units of their own stay so, out of the chunks (each
    file in one unit only)."""
    files = [str(f) for f in _pts_folder(shared_dir, tmp_path / "marks", 40)]
    units = plan_units(files, BatchConfig(image_size=SIZE), lambda _m: None)
    slug = landmarks_slug(str(tmp_path / "marks"))
    three = keep_file_chunks(units, [{"key": f"input={slug}/part-00000.parquet", "kind": "LandmarkChunk",
                                       "items": 3}])
    assert [u.n_items for u in three] == [3] * 13 + [1] and [u.chunk for u in three] == list(range(14))
    assert [f for u in three for f in u.files] == files
    alone = [{"key": f"input={input_slug(f)}/part-00000.parquet", "kind": "LandmarkFile", "items": 1}
             for f in files[:2]]
    kept = keep_file_chunks(units, alone)
    singles = [u for u in kept if isinstance(u, LandmarkFile)]
    assert [u.source for u in singles] == files[:2] and [u.key for u in singles] == [e["key"] for e in alone]
    chunked = [f for u in kept if isinstance(u, LandmarkChunk) for f in u.files]
    assert chunked == files[2:] and [u.n_items for u in kept if isinstance(u, LandmarkChunk)] == [2] * 19
