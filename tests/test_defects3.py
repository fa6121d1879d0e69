"""Real-use defects of the third round (task defects3): an implausible focal length warned, a photo
given twice to ``fit --same-person`` used once, the batch summary's grammar, a resume noticing
overlay files deleted, nested folder inputs fitted once, one repeat detection, no private name
crossing from io.fileset."""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

EINSTEIN_SIZE = ("817", "1024")




def _main(capsys, *args) -> tuple[int, str, str]:
    """``candidefit ARGS`` in this process: the exit status, stdout and stderr."""
    from candidefit.cli.app import main

    rc = main([str(a) for a in args])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    return rc, captured.out, captured.err


def _warnings(err: str) -> list[str]:
    return [line.removeprefix("candidefit: warning: ") for line in err.splitlines()
            if line.startswith("candidefit: warning: ")]


# ------------------------------------------------------------------ 1. an implausible focal length


@pytest.fixture(scope="module")
def einstein(shared_dir):
    from candidefit.io.landmarks import read_landmarks

    return read_landmarks(shared_dir / "images" / "einstein.pts")


def _focal_warnings(model, points, focal, camera="pinhole") -> list[str]:
    from candidefit.fit.fitting import fit_landmarks

    res = fit_landmarks(points, model=model, image_size=(817, 1024), camera=camera, focal_length=focal)
    return [w.message for w in res.warnings if w.code == "implausible_focal_length"]


def test_a_focal_length_outside_1_to_170_degrees_of_view_is_warned(model, einstein):
    """``focal_length`` 1e12, 1 or 0.01 px for the 817 px wide image (fields of view of ~0° and ~180°)
    carry one ``implausible_focal_length`` warning naming the value and the range in pixels (they
    were silent); 1,000 px (44°) and the bounds' inside none."""
    from candidefit.fit.checks import FOV_RANGE_DEG

    lo, hi = (817 / (2 * np.tan(np.radians(d) / 2)) for d in FOV_RANGE_DEG[::-1])
    assert (round(lo, 1), round(hi)) == (35.7, 46809)
    for focal, fov in ((1e12, "4.681e-08°"), (1.0, "179.7°"), (0.01, "180°")):
        (message,) = _focal_warnings(model, einstein, focal)
        assert message.startswith(f"the focal length {focal:.4g} px is a horizontal field of view of {fov} for the "
                                  "817 px wide image (plausible: 1° to 170°, 35.7 to 4.68e+04 px)"), message
        assert message.endswith("give focal_length in pixels, or none to estimate it"), message
    for focal in (1000.0, lo * 1.001, hi * 0.999):
        assert _focal_warnings(model, einstein, focal) == []
    (message,) = _focal_warnings(model, einstein, 1e12, camera=None)  # the default camera ignores it: said
    assert message.endswith("; the projective camera does not use it (camera='pinhole' does)"), message


def test_the_fit_command_warns_of_an_implausible_focal_length_in_flag_words(shared_dir, capsys):
    """``candidefit fit --landmarks ... --focal-length 1e12``: one warning line in flag words (the
    library's names mapped by ``flagged``), exit 0 (a warning, not a refusal); every warning code is
    in docs/formats.md's table."""
    from candidefit.fit.checks import WARNING_CODES

    pts = shared_dir / "images" / "einstein.pts"
    for extra, tail in (("pinhole", "give --focal-length in pixels, or none to estimate it"),
                        (None, "; the projective camera does not use it (--camera pinhole does)")):
        camera = ["--camera", extra] if extra else []
        rc, _, err = _main(capsys, "fit", "--landmarks", pts, "--image-size", *EINSTEIN_SIZE, "--focal-length", "1e12",
                           *camera)
        lines = [w for w in _warnings(err) if "implausible_focal_length" in w]
        assert rc == 0 and len(lines) == 1 and lines[0].endswith(tail), err
        assert "focal_length in" not in lines[0] and "camera='" not in lines[0]
    doc = (Path(__file__).resolve().parents[1] / "docs" / "formats.md").read_text(encoding="utf-8")
    assert [c for c in WARNING_CODES if f"| `{c}` |" not in doc] == []


# ------------------------------------------------------------------ 2. fit --same-person of one photo twice


def test_same_person_uses_a_photo_given_twice_once(shared_dir, tmp_path, capsys):
    """``fit a.jpg LINK-TO-a.jpg b.jpg --same-person``: one warning ``a.jpg: given 2 times; used
    once``, the shared shape from 2 photos (it took 3 views: one photo counted twice), one output set
    per photo; without --same-person both are fitted (a, a-2: unchanged)."""
    pytest.importorskip("dlib")
    pytest.importorskip("cv2")
    import json

    photo, other = shared_dir / "images" / "obama.jpg", shared_dir / "images" / "biden.jpg"
    (tmp_path / "link.jpg").symlink_to(photo)
    rc, out, err = _main(capsys, "fit", photo, tmp_path / "link.jpg", other, "--same-person", "-o", tmp_path / "o",
                         "--json")
    assert rc == 0 and _warnings(err)[:1] == [f"{photo}: given 2 times; used once"], err
    doc = json.loads(out)
    assert doc["same_person"]["photos"] == 2 and len(doc["same_person"]["used"]) == 2, doc["same_person"]
    assert sorted(p.name for p in (tmp_path / "o").glob("*.json")) == ["biden.json", "obama.json"]
    rc, out, err = _main(capsys, "fit", photo, photo, "-o", tmp_path / "p", "--json")
    assert rc == 0 and not any("given 2 times" in w for w in _warnings(err)), err
    assert sorted(p.name for p in (tmp_path / "p").glob("*.json")) == ["obama-2.json", "obama.json"]


# ------------------------------------------------------------------ 3. the batch summary's grammar


def test_the_batch_summary_says_1_face_1_unit_1_failure(in_process, shared_dir, tmp_path, capsys, monkeypatch):
    """One landmark file: ``1 face ... (1 unit); this run: 1 unit, 1 face``, then ``nothing to do: 1
    unit already done`` (it said "1 faces", "1 units"); with 21 missing files beside it, ``21
    failures`` and ``... and 1 more failure``."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(shared_dir / "images" / "einstein.pts", "a.pts")
    args = ("--image-size", *EINSTEIN_SIZE, "--no-progress")
    rc, out, _ = _main(capsys, "batch", "a.pts", "-o", "out", *args)
    assert rc == 0 and re.fullmatch(r"batch: 1 face, 0 failures in out \(1 unit\); this run: 1 unit, 1 face in "
                                    r"[0-9.]+ s = [0-9.]+ (faces/s|s/face) on 0 workers\n", out), out
    rc, out, _ = _main(capsys, "batch", "a.pts", "-o", "out", *args)
    assert rc == 0 and out == ("batch: 1 face, 0 failures in out (1 unit); this run: nothing to do: 1 unit already "
                               "done\n")
    gone = [f"gone{k:02d}.pts" for k in range(21)]
    rc, out, err = _main(capsys, "batch", "a.pts", *gone, "-o", "out2", *args)
    assert rc == 1 and out.startswith("batch: 1 face, 21 failures in out2 (22 units); this run: 22 units, 1 face in ")
    assert err.splitlines()[-1] == "candidefit: error: ... and 1 more failure (the rows with 'error')", err


def test_counts_in_words():
    from candidefit.util.words import counted

    assert [counted(n, "worker") for n in (0, 1, 2)] == ["0 workers", "1 worker", "2 workers"]


# ------------------------------------------------------------------ 4. a resume whose overlay files were deleted


def test_a_resume_refits_the_units_whose_overlay_files_were_deleted(in_process, shared_dir, tmp_path, capsys):
    """``batch DIR --overlays``, then a photo's ``NAME_overlay.png`` (or mesh) deleted: the resume
    says which file is missing, refits that photo's unit only and draws it again (it said "nothing to
    do"); without --overlays nothing is redrawn; its ``NAME.json`` alone deleted: refused, one line,
    nothing touched (the files left are no longer known to be candidefit's), drawn once they are
    removed; a deleted partition is refitted as before."""
    pytest.importorskip("cv2", reason="drawing the overlay needs OpenCV (the image extra)")
    from candidefit.batch.plan import input_slug

    folder = tmp_path / "shots"
    folder.mkdir()
    for name in ("a", "b"):
        shutil.copy(shared_dir / "images" / "einstein.jpg", folder / f"{name}.jpg")
    out = tmp_path / "out"
    sets = out / "_overlays" / input_slug(str(folder))
    rc, _, err = _main(capsys, "batch", folder, "-o", out, "--overlays", "--no-progress")
    assert rc == 0 and len(in_process) == 2 and (sets / "b_overlay.png").is_file(), err
    for gone in ("b_overlay.png", "b_face0.obj"):
        in_process.clear()
        (sets / gone).unlink()
        rc, out_text, err = _main(capsys, "batch", folder, "-o", out, "--no-progress")  # no overlays asked
        assert rc == 0 and in_process == [] and "nothing to do: 2 units already done" in out_text, err
        rc, out_text, err = _main(capsys, "batch", folder, "-o", out, "--overlays", "--no-progress")
        assert rc == 0 and [u.files for u in in_process] == [(str(folder / "b.jpg"),)], err
        assert _warnings(err) == [f"{sets / gone}: written by an earlier run, missing now; its unit is fitted again"]
        assert (sets / gone).is_file() and "this run: 1 unit, 1 face in" in out_text
    in_process.clear()
    (sets / "b.json").unlink()  # its other files no longer known to be candidefit's: refused, nothing touched
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "_lock"}
    rc, _, err = _main(capsys, "batch", folder, "-o", out, "--overlays", "--no-progress")
    assert rc == 2 and in_process == [] and err.splitlines()[-1] == (
        f"candidefit: error: {sets / 'b.json'}: missing, so the files of its overlay set (b_face0.obj, b_face0.ply, "
        "b_overlay.png) are not known to be candidefit's and a redraw would not replace them: remove them to have "
        "the set redrawn, or resume without --overlays"), err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "_lock"} == before
    for p in sets.glob("b_*"):
        p.unlink()
    rc, _, err = _main(capsys, "batch", folder, "-o", out, "--overlays", "--no-progress")
    assert rc == 0 and len(in_process) == 1 and (sets / "b.json").is_file() and (sets / "b_overlay.png").is_file(), err
    in_process.clear()
    (out / in_process_key(folder, 0)).unlink()
    rc, _, err = _main(capsys, "batch", folder, "-o", out, "--overlays", "--no-progress")
    assert rc == 0 and [u.files for u in in_process] == [(str(folder / "a.jpg"),)] and _warnings(err) == [], err


def in_process_key(folder: Path, chunk: int) -> str:
    from candidefit.batch.plan import input_slug

    return f"input={input_slug(str(folder))}/part-{chunk:05d}.parquet"


# ------------------------------------------------------------------ 5. nested folder inputs


def test_a_folder_inside_a_folder_input_is_fitted_once_with_one_warning(in_process, shared_dir, tmp_path, capsys):
    """``batch DIR DIR/sub`` (or ``DIR/sub DIR``): each photo fitted once, as DIR's, one warning naming
    DIR/sub (it walked DIR/sub twice: its photo fitted twice, silently); a hidden subfolder, which
    DIR's walk skips, is fitted as its own input."""
    folder, sub, hidden = tmp_path / "shots", tmp_path / "shots" / "sub", tmp_path / "shots" / ".h"
    for d in (sub, hidden):
        d.mkdir(parents=True)
    for d in (folder, sub, hidden):
        shutil.copy(shared_dir / "images" / "einstein.jpg", d / "e.jpg")
    for n, args in enumerate([(folder, sub), (sub, folder)]):
        in_process.clear()
        rc, _, err = _main(capsys, "batch", *args, "-o", tmp_path / f"out{n}", "--no-progress")
        assert rc == 0 and sorted(f for u in in_process for f in u.files) == [str(folder / "e.jpg"),
                                                                               str(sub / "e.jpg")], err
        assert _warnings(err) == [f"{sub}: a folder inside the folder input {folder.resolve()}; fitted once, "
                                  "as the folder's"], err
    in_process.clear()
    rc, _, err = _main(capsys, "batch", folder, hidden, "-o", tmp_path / "out2", "--no-progress")
    assert rc == 0 and len([f for u in in_process for f in u.files]) == 3 and _warnings(err) == [], err


def test_a_nested_folder_input_is_not_recorded_as_an_input_of_its_own(in_process, shared_dir, tmp_path, capsys):
    """The manifest's ``inputs`` of ``batch DIR DIR/sub``: DIR's record only, listing sub's photo
    (:func:`~candidefit.batch.plan.folder_inputs`: the outermost folders, once each)."""
    import json

    from candidefit.batch.plan import folder_inputs, input_slug

    folder = tmp_path / "shots"
    (folder / "sub").mkdir(parents=True)
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder / "sub" / "e.jpg")
    rc, _, err = _main(capsys, "batch", folder, folder / "sub", "-o", tmp_path / "out", "--no-progress")
    inputs = json.loads((tmp_path / "out" / "_manifest.json").read_text())["inputs"]
    assert rc == 0 and {k: sorted(v["files"]) for k, v in inputs.items()} == {
        input_slug(str(folder)): [str(folder / "sub" / "e.jpg")]}, err
    assert folder_inputs([str(folder / "sub"), str(folder), f"{folder}/"]) == [str(folder)]


# ------------------------------------------------------------------ 6. one repeat detection


def test_batch_plan_and_the_warning_use_one_repeat_detection(tmp_path, monkeypatch):
    """``plan_units`` drops repeats with :func:`util.files.unique_inputs`, the function whose
    counts :func:`repeated_inputs` says (no second set of its own): a link, ``./``, a repeat."""
    import candidefit.batch.plan as plan
    from candidefit.batch.work import BatchConfig
    from candidefit.util.files import repeated_inputs, unique_inputs

    monkeypatch.chdir(tmp_path)
    Path("a.jpg").write_bytes(b"x")
    Path("l.jpg").symlink_to("a.jpg")
    given = ["a.jpg", "./a.jpg", "l.jpg", "b.jpg", "b.jpg"]
    assert unique_inputs(given) == ["a.jpg", "b.jpg"]
    assert repeated_inputs(given) == ["a.jpg: given 3 times; fitted once", "b.jpg: given 2 times; fitted once"]
    assert repeated_inputs(given, used="used once")[1] == "b.jpg: given 2 times; used once"
    calls: list = []
    monkeypatch.setattr(plan, "unique_inputs", lambda inputs: calls.append(list(inputs)) or unique_inputs(inputs))
    units = plan.plan_units(given, BatchConfig(out=str(tmp_path / "out")), warn=lambda _line: None)
    assert calls[0] == given and [u.source for u in units] == ["a.jpg", "b.jpg"]
    assert "given: set" not in Path(plan.__file__).read_text(encoding="utf-8")


# ------------------------------------------------------------------ 7. no private name crosses from io.fileset


def test_batch_dataset_imports_no_private_name_of_another_module():
    """batch/dataset.py uses io.fileset's manifest digest by its public names (in ``__all__``)."""
    import candidefit.batch.dataset as dataset
    import candidefit.io.fileset as fileset

    tree = ast.parse(Path(dataset.__file__).read_text(encoding="utf-8"))
    private = [a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module != "__future__"
               for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
    assert private == []
    assert {"manifest_digest", "manifest_edited", "listed_files"} <= set(fileset.__all__)
    doc = {"a": 1, "outputs": {"files": []}}
    doc["outputs"]["manifest_sha256"] = fileset.manifest_digest(doc)
    assert not fileset.manifest_edited(doc) and fileset.manifest_edited({**doc, "a": 2})
