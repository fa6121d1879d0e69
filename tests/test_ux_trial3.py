"""The command line's answers to the third new-user trial (2026-12-24): one line naming the flag,
exit 2, no traceback, nothing run or written."""

from __future__ import annotations

import re
import sys

import pytest

from candidefit.cli.app import main


def _run(capsys, args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_bench_eos_without_eos_py_is_refused_before_any_timing(monkeypatch, capsys):
    from candidefit.evaluation import bench

    monkeypatch.setitem(sys.modules, "eos", None)  # import eos: ImportError
    monkeypatch.setattr(bench, "run_benchmark", lambda *a, **k: pytest.fail("timed without eos"))
    assert _run(capsys, ["bench", "--eos"]) == (
        2, "", "candidefit: error: --eos needs eos-py, which is not installed: pip install 'candidefit[eos]'\n")


def test_bench_eos_without_the_surrey_model_names_the_folder(monkeypatch, tmp_path, capsys):
    pytest.importorskip("eos")
    from candidefit.evaluation import bench
    from candidefit.util import paths

    monkeypatch.setattr(paths, "shared_dir", lambda: tmp_path)
    monkeypatch.setattr(bench, "run_benchmark", lambda *a, **k: pytest.fail("timed without the model"))
    assert _run(capsys, ["bench", "--eos"]) == (
        2, "", f"candidefit: error: {tmp_path / 'eos-sfm'}: --eos: no Surrey Face Model here (sfm_shape_3448.bin)\n")


@pytest.mark.parametrize("args", [["--scheme", "ibug68", "--landmarks", "muct68"],
                                  ["--scheme", "ibug49", "--landmarks", "muct68"], ["--landmarks", "muct68"],
                                  ["--scheme", "muct68", "--landmarks", "muct68"]])
def test_subsets_refuses_the_old_name_of_scheme_with_or_without_scheme(args, capsys):
    """--landmarks (the old name of --scheme), alone, agreeing or not: one line naming --scheme, exit 2."""
    assert _run(capsys, ["subsets", *args]) == (2, "", "candidefit: error: 'candidefit subsets --landmarks SCHEME' "
                                                "is now 'candidefit subsets --scheme SCHEME'\n")


def test_batch_group_subject_without_a_muct_table_is_refused(shared_dir, tmp_path, capsys):
    pytest.importorskip("distributed")
    from candidefit.batch.runner import run
    from candidefit.batch.work import BatchConfig
    from candidefit.errors import InputError

    out = tmp_path / "out"
    assert _run(capsys, ["batch", shared_dir / "images", "-o", out, "--group", "subject"]) == (
        2, "", "candidefit: error: --group 'subject' groups a MUCT table's faces, and no input is a MUCT table with a "
        "usable face\n")
    with pytest.raises(InputError) as info:
        run(shared_dir / "images", out, BatchConfig(group="subject"))
    assert info.value.param == "group" and not out.exists()


@pytest.mark.parametrize("command", [["demo"], ["evaluate", "real"]])
def test_a_shared_variable_naming_no_folder_is_refused(command, monkeypatch, tmp_path, capsys):
    """``CANDIDEFIT_SHARED=/nonexist candidefit demo`` used to fall back to ../shared/images silently."""
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path / "nonexist"))
    out = tmp_path / "out"
    assert _run(capsys, [*command, "-o", out]) == (
        2, "", f"candidefit: error: {tmp_path / 'nonexist'}: CANDIDEFIT_SHARED names no folder: set it to the data "
        "folder or unset it\n")
    assert not out.exists()


def test_demo_reads_only_the_shared_variables_images_when_it_is_set(monkeypatch, tmp_path, capsys):
    """``CANDIDEFIT_SHARED`` with an images/ folder lacking the demo photos: demo used to fit ../shared/images
    (exit 0); like ``evaluate real`` it is an error naming that folder."""
    (tmp_path / "images").mkdir()
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path))
    out = tmp_path / "out"
    assert _run(capsys, ["demo", "-o", out]) == (
        2, "", f"candidefit: error: {tmp_path / 'images'}: CANDIDEFIT_SHARED: none of the demo photos einstein.jpg, "
        "image_0010.png, obama.jpg, biden.jpg is in the folder\n")
    assert _run(capsys, ["evaluate", "real", "-o", out])[0] == 2 and not out.exists()
    monkeypatch.setenv("CANDIDEFIT_SHARED", str(tmp_path / "images"))  # no images/ inside
    assert _run(capsys, ["demo", "-o", out])[2] == (
        f"candidefit: error: {tmp_path / 'images' / 'images'}: CANDIDEFIT_SHARED: no such folder\n")


def test_the_package_docstring_lists_the_layers_in_their_order():
    import candidefit
    from candidefit.devtools.layers import LAYERS

    named = re.findall(r":mod:`~candidefit\.(\w+)", candidefit.__doc__ or "")
    rank = {n: r for r, names in enumerate(LAYERS) for n in names}
    assert [n for n in named if n != "errors"] == ["util", "model", "geometry", "io", "fit", "photo", "view",
                                                   "evaluation", "batch", "cli"]
    assert [rank[n] for n in named] == sorted(rank[n] for n in named)


def test_formats_md_names_every_key_of_a_fits_outputs():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "formats.md").read_text(encoding="utf-8")
    start = text.index("`outputs`\n(")
    listed = set(re.findall(r"`(\w+)`", text[start + 10:text.index(")", start + 10)]))
    assert listed == {"name", "json", "overlay", "meshes", "mesh_frame", "gltf", "openface", "files", "manifest",
                      "manifest_sha256"}


def test_demo_images_help_names_the_variable_and_where_the_default_is(capsys):
    code, out, _ = _run(capsys, ["demo", "--help"])
    assert code == 0 and "$CANDIDEFIT_SHARED/images, else ../shared/images beside the checkout" in " ".join(
        out.replace("│", " ").split())


def test_fit_lambda_c_help_shows_the_default_that_subsets_shows(capsys):
    from candidefit.fit.subsets import LAMBDA_C_DEFAULT

    _, out, _ = _run(capsys, ["fit", "--help"])
    assert f"in (0, 1] (default {LAMBDA_C_DEFAULT:g})" in " ".join(out.replace("│", " ").split())
    assert LAMBDA_C_DEFAULT == 0.3


def test_fit_on_a_video_says_it_is_one_and_what_reads_it(shared_dir, tmp_path, capsys):
    pytest.importorskip("dlib")  # without the detect extra, fit of any photo says to install it first
    from candidefit.errors import InputError
    from candidefit.photo.imaging import read_image

    video = shared_dir / "videos" / "single_face.mp4"
    out = tmp_path / "out"
    assert _run(capsys, ["fit", video, "-o", out]) == (
        2, "", f"candidefit: error: {video}: a video, not a photo: candidefit track reads videos\n")  # no Python name
    assert not out.exists()
    with pytest.raises(InputError, match="^.*: a video, not a photo: track_video"):
        read_image(video)


def test_track_identity_of_several_photos_says_how_many_and_asks_for_one(shared_dir, tmp_path, capsys):
    """A ``fit --json`` of several photos is a candidefit fit JSON: say it holds N results."""
    import json

    multi = tmp_path / "multi.json"
    multi.write_text(json.dumps({"images": [{"faces": []}, {"faces": []}]}))
    out = tmp_path / "out"
    assert _run(capsys, ["track", shared_dir / "videos" / "single_face.mp4", "--identity", multi, "-o", out]) == (
        2, "", f"candidefit: error: {multi}: --identity: it holds the results of 2 photos; give one photo's "
        "NAME.json (fit -o writes one per photo)\n")
    assert not out.exists()


def test_view_warns_of_a_background_of_another_size(shared_dir, tmp_path, capsys):
    """``view einstein.json --background onepx.png`` (1x1 under an 817x1024 fit) used to say nothing."""
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    photo = shared_dir / "images" / "einstein.jpg"
    assert _run(capsys, ["fit", "--landmarks", shared_dir / "images" / "einstein.pts", "--image", photo,
                         "-o", tmp_path / "fit"])[0] == 0
    result = tmp_path / "fit" / "einstein.json"
    cv2.imwrite(str(tmp_path / "onepx.png"), np.zeros((1, 1, 3), np.uint8))
    assert _run(capsys, ["view", result, "--background", tmp_path / "onepx.png", "-o", tmp_path / "a.html"]) == (
        0, f"wrote {tmp_path / 'a.html'} (1 frame, photo)\n", f"candidefit: warning: {result}: the background is "
        "1x1 pixels, the fit's image 817x1024: the mesh does not line up with it\n")
    assert _run(capsys, ["view", result, "--background", photo, "-o", tmp_path / "b.html"])[2] == ""  # its own size
