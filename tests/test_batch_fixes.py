"""``candidefit batch`` in real use (task batchfix): every overlay set named by the plan, warnings
after a refusal, the ``--json`` failures in the command line's words, an edited manifest refused,
an input given twice said so, each row naming its overlay file."""

from __future__ import annotations

import shutil

import pytest

from candidefit.batch.plan import plan_units
from candidefit.batch.units import LandmarkFile, PhotoChunk
from candidefit.batch.work import BatchConfig, WorkerState


@pytest.fixture(scope="module")
def dask_env():
    """Skip without the batch extra (the core-only environment)."""
    for module in ("distributed", "pyarrow", "pandas", "psutil"):
        pytest.importorskip(module)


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

    chosen = LandmarkFile(units[1].input, str(pts), 0, image=str(photo), name="chosen")
    (row,) = chosen.rows(WorkerState(model), BatchConfig(out=str(out), overlays=True))
    assert row["error"] is None
    assert sorted(p.name for p in (out / "_overlays" / chosen.input).iterdir()) == [
        "chosen.json", "chosen_face0.obj", "chosen_face0.ply", "chosen_overlay.png"]
    (row,) = LandmarkFile("y", str(pts), 0, image=str(photo)).rows(WorkerState(model),
                                                                    BatchConfig(out=str(out), overlays=True))
    assert row["error"] == "internal error (ValueError): an overlay set without a planned name"
    assert not (out / "_overlays" / "y").exists()
