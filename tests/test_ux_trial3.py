"""The command line's answers to the third new-user trial (2026-12-24): one line naming the flag,
exit 2, no traceback, nothing run or written."""

from __future__ import annotations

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
