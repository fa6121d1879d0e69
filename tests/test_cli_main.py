"""``candidefit.cli.app.main`` in-process: library warnings never reach the terminal, every error is
exactly one stderr line (even for a file name with a line break), Ctrl-C gives status 130."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import candidefit.model.lookup
from candidefit.cli.app import main
from candidefit.cli.common import stderr_line
from candidefit.errors import InputError


def test_numpy_warnings_then_an_error_give_exactly_one_line(monkeypatch, capsys):
    def load_model(path=None):
        np.log(np.zeros(1))                                  # RuntimeWarning: divide by zero
        warnings.warn("a library's opinion", UserWarning, stacklevel=2)
        raise InputError("broken model", "m.wfm", 3)

    monkeypatch.setattr(candidefit.model.lookup, "load_model", load_model)
    monkeypatch.setattr("sys.warnoptions", [])
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")                      # everything would be shown
        assert main(["info"]) == 2
    assert shown == []                                       # main silenced both
    out, err = capsys.readouterr()
    assert err == "candidefit: error: m.wfm:3: broken model\n" and out == ""


def test_explicit_python_warning_options_are_respected(monkeypatch, capsys):
    def load_model(path=None):
        warnings.warn("shown on request", UserWarning, stacklevel=2)
        raise InputError("x")

    monkeypatch.setattr(candidefit.model.lookup, "load_model", load_model)
    monkeypatch.setattr("sys.warnoptions", ["default"])
    with pytest.warns(UserWarning, match="shown on request"):  # not silenced
        assert main(["info"]) == 2


def test_a_file_name_with_a_line_break_stays_one_line(tmp_path, capsys):
    bad = tmp_path / "two\nlines.wfm"
    assert main(["info", "--model", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "two\\nlines.wfm" in err


def test_stderr_line_escapes_what_the_stream_cannot_encode(capsys):
    stderr_line("candidefit: error: caf\udce9.pts: \x1b[31mred")  # a non-UTF-8 name, an escape
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "caf\\xe9.pts" in err and "\\x1b" in err  # the name as shown_path shows it


@pytest.mark.parametrize("separator", ["\u2028", "\u2029", "\x85", "\x1c"])
def test_stderr_line_escapes_unicode_line_separators(capsys, separator):
    """Every character that ``str.splitlines`` breaks a line at is escaped (found by
    test_cli_fuzz: ``candidefit info U+2028`` gave two lines)."""
    stderr_line(f"candidefit: error: a{separator}b")
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.endswith("\n"), repr(err)
    assert main(["info", separator]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("candidefit: error: "), repr(err)


def test_keyboard_interrupt_is_status_130(monkeypatch, capsys):
    def load_model(path=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(candidefit.model.lookup, "load_model", load_model)
    assert main(["info"]) == 130
    assert capsys.readouterr().err == "candidefit: interrupted\n"


@pytest.mark.parametrize("argv", [["--help"], ["fit", "--help"]])
def test_help_is_status_0(argv, capsys):
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert "Usage" in out and err == ""


def test_progress_bar_columns_follow_its_arguments(capsys, monkeypatch):
    """The one bar builder (cli.common.ProgressBar) of track, batch and evaluate: its label, the
    counts, the rate in the unit given, the ETA only when asked; nothing when disabled. (On a
    terminal: FORCE_COLOR makes rich take the captured stderr for one; else the bar is plain lines,
    tests/test_cli_ux.py.)"""
    from candidefit.cli.common import ProgressBar

    monkeypatch.setenv("FORCE_COLOR", "1")
    monkeypatch.setenv("TERM", "xterm")

    with ProgressBar("batch", "items", eta=True) as bar:
        for k in range(6):
            bar(k, 5)
    out, err = capsys.readouterr()
    assert out == "" and "batch" in err and "5/5" in err and "items/s" in err and "ETA" in err
    with ProgressBar("evaluate muct") as bar:
        bar(0, None)
        bar(2, 2)
    err = capsys.readouterr().err
    assert "evaluate muct" in err and "2/2" in err and "/s" not in err and "ETA" not in err
    with ProgressBar("batch", "items", enabled=False) as bar:
        bar(1, 2)
    assert capsys.readouterr() == ("", "")


def test_fit_json_without_an_output_folder_says_what_made_it(shared_dir, capsys):
    """The object ``fit --json`` prints without ``-o`` starts as NAME.json does: ``candidefit_version``."""
    import json

    import candidefit

    pts = shared_dir / "images" / "einstein.pts"
    assert main(["fit", "--landmarks", str(pts), "--image-size", "640", "480", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert next(iter(d)) == "candidefit_version" and d["candidefit_version"] == candidefit.__version__
