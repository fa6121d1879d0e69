"""Findings of a new user's first run of the commands on a fresh clone (one test per defect)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _rendered_tables(markdown: str) -> list[tuple[int, list[int]]]:
    """Each table as GitHub renders it: (header cells, cells of every body row)."""
    markdown_it = pytest.importorskip("markdown_it")
    html = markdown_it.MarkdownIt("commonmark").enable("table").render(markdown)
    tables = []
    for table in re.findall(r"<table>(.*?)</table>", html, re.S):
        head, body = table.split("</thead>")
        rows = [len(re.findall(r"<td[ >]", row)) for row in body.split("<tr>")[1:]]
        tables.append((len(re.findall(r"<th[ >]", head)), rows))
    return tables


def test_markdown_table_keeps_a_pipe_inside_a_cell_in_its_cell():
    """``|yaw|`` in a header was three cell borders: GitHub then drew no table at all."""
    from candidefit.evaluation.report import markdown_table

    text = markdown_table(["method", "pitch bias° |yaw|<30", "MAE° |yaw| 0-30"], [["DLT-S-lambda", "1", "2"]])
    assert _rendered_tables(text) == [(3, [3])]


def test_every_table_of_the_aflw_report_renders_with_all_its_columns():
    """The AFLW report of the committed run: every table is a table, each row as wide as its header."""
    from candidefit.evaluation.aflw_report import aflw_markdown_report

    summary = json.loads((ROOT / "docs/evaluation/aflw2000/results.json").read_text(encoding="utf-8"))
    report = aflw_markdown_report(summary)
    tables = _rendered_tables(report)
    assert len(tables) == report.count("\n|---|")
    assert all(set(rows) == {header} for header, rows in tables), tables


def test_view_of_a_result_whose_name_is_not_utf8_writes_the_page(tmp_path, shared_dir):
    """``view`` of ``lat\\xe9.json`` died with a UnicodeEncodeError traceback (the page's title)."""
    import os

    from tests.forked_cli import run_cli

    bad = os.fsdecode(b"lat\xe9")
    pts = tmp_path / f"{bad}.pts"
    pts.write_bytes((shared_dir / "images" / "image_0010.pts").read_bytes())
    fit = run_cli(["fit", "--landmarks", pts, "--image-size", "1280", "1024", "-o", tmp_path / "out"], tmp_path)
    assert fit.status == 0, fit.stderr
    view = run_cli(["view", tmp_path / "out" / f"{bad}.json"], tmp_path / "out")
    assert view.status == 0 and "Traceback" not in view.stderr, view.stderr
    page = (tmp_path / "out" / f"{bad}.html").read_text(encoding="utf-8")
    assert "<title>lat\\xe9.json - candidefit view</title>" in page


def test_evaluate_report_into_a_folder_whose_name_is_not_utf8(tmp_path, shared_dir, monkeypatch):
    """``evaluate --images photos\\xe9 -o ev\\xe9``: the report's command line and protocol held the
    surrogate-escaped names and writing report.md raised UnicodeEncodeError (a traceback, the plots
    already written)."""
    import os
    import shlex
    import sys

    from tests.forked_cli import run_cli

    pytest.importorskip("matplotlib", reason="-o writes plots (the plot extra)")
    images = tmp_path / os.fsdecode(b"photos\xe9")  # the report names the folder too
    images.mkdir()
    for name in ("image_0010.png", "image_0010.pts"):
        (images / name).write_bytes((shared_dir / "images" / name).read_bytes())
    out = tmp_path / os.fsdecode(b"ev\xe9")
    args = ["evaluate", "real", "--images", str(images), "--no-detect", "--no-sweeps",
            "--variants", "DLT-S-lambda", "-o", str(out)]
    monkeypatch.setattr(sys, "argv", ["candidefit", *args])  # the report quotes the command line
    child = run_cli(args, tmp_path)
    assert child.status == 0 and "Traceback" not in child.stderr, child.stderr
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "-o " + shlex.quote(f"{tmp_path}/ev\\xe9") in report and f"`{tmp_path}/photos\\xe9`" in report


def test_a_batch_partition_of_a_file_whose_name_is_not_utf8(tmp_path, shared_dir, model):
    """``batch bad\\xe9.pts``: Arrow refused the surrogate-escaped name in the ``source`` column
    (UnicodeEncodeError in the worker, a traceback, status 1); the row names it with escapes."""
    import io
    import os

    pq = pytest.importorskip("pyarrow.parquet")
    from candidefit.batch.units import FailedInput, LandmarkFile
    from candidefit.batch.work import BatchConfig, run_unit

    pts = tmp_path / os.fsdecode(b"bad\xe9.pts")
    pts.write_bytes((shared_dir / "images" / "image_0010.pts").read_bytes())
    unit = LandmarkFile("bad", str(pts), 0, image=None, image_size=(1280, 1024))
    (row,) = pq.read_table(io.BytesIO(run_unit(unit, BatchConfig(), model))).to_pylist()
    assert row["source"] == f"{tmp_path}/bad\\xe9.pts" and row["error"] is None and row["face"] == 0
    missing = FailedInput("gone", str(pts) + "x", 0, message=f"{pts}x: no such file or folder")
    (row,) = pq.read_table(io.BytesIO(run_unit(missing, BatchConfig(), model))).to_pylist()
    assert row["error"] == f"{tmp_path}/bad\\xe9.ptsx: no such file or folder"



def test_an_error_line_shows_a_name_that_is_not_utf8_as_fit_does(tmp_path, capsys):
    """``view nope\\xe9.json`` said ``nope\\udce9.json`` (the surrogate), ``fit nope\\xe9.jpg`` ``nope\\xe9.jpg``."""
    import importlib.util
    import os

    from candidefit.cli.app import main

    cases = [(["view"], "result")] + [(["fit"], "image")] * bool(importlib.util.find_spec("dlib"))  # fit: detect extra
    for args, what in cases:
        name = os.fsdecode(b"nope\xe9") + (".json" if what == "result" else ".jpg")
        assert main([*args, str(tmp_path / name)]) == 2
        expected = f"candidefit: error: {tmp_path}/{os.fsencode(name).decode('utf-8', 'backslashreplace')}: "
        assert capsys.readouterr().err.splitlines() == [expected + f"{what} file not found"]


def test_batch_into_a_folder_whose_name_is_not_utf8_is_one_line_before_any_cluster(tmp_path, shared_dir):
    """``batch -o out\\xe9``: Arrow cannot open such a path; the run wrote the manifest, started the
    cluster, fitted, then died reading its own partition back (a traceback, status 1)."""
    import os

    pytest.importorskip("distributed")
    from tests.forked_cli import run_cli

    out = tmp_path / os.fsdecode(b"out\xe9")
    child = run_cli(["batch", shared_dir / "images" / "image_0010.pts", "--image-size", "1280", "1024",
                     "-o", out, "--workers", "1", "--no-progress"], tmp_path, timeout=60)
    assert child.status == 2, child.stderr
    assert child.stderr.splitlines() == [f"candidefit: error: {tmp_path}/out\\xe9: the folder's name is not "
                                         "UTF-8, which Parquet (Arrow) cannot open; choose another"]
    assert not os.path.lexists(out)
