"""Property test of the option parser: random command lines, built from the real commands and
option names and hostile values, run in-process through ``candidefit.cli.app.main``. The exit
status is 0, 1 or 2, no exception escapes, stderr holds only ``candidefit: ...`` lines (no
traceback), and a status of 2 comes with an error line.

To stay cheap, ``load_model`` is replaced: the model-only commands (``info``, ``subsets``,
``model``) get the real model, every command that would fit something gets an InputError
instead, so that the parsing and option checks before it run, but no fit. Derandomised.
"""

from __future__ import annotations

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import candidefit.model.lookup
from candidefit.cli.app import app, main
from candidefit.errors import InputError

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

CHEAP = {"info", "subsets", "model"}


def _commands(group, path=()):
    """(command path, option names, whether it takes arguments) of every command."""
    for name, sub in group.commands.items():
        if hasattr(sub, "commands"):
            yield from _commands(sub, path + (name,))
        if not hasattr(sub, "commands") or sub.invoke_without_command:  # a group that runs on its own: bench
            opts = sorted(o for p in sub.params if p.param_type_name == "option" for o in p.opts + p.secondary_opts)
            yield path + (name,), opts


COMMANDS = list(_commands(typer.main.get_command(app)))
ALL_OPTIONS = sorted({o for _, opts in COMMANDS for o in opts})
VALUES = ["abc", "-1", "0", "1", "2", "0.5", "1e999", "-1e-320", "nan", "inf", "", " ", "--", "-", "ibug68",
          "ibug49", "all", "DLT", "A6-WP", "DLT-S-lambda", "synthetic", "real", "weak", "dynamic",
          "/nonexistent/x.pts", "x.pts", "x.csv", "x.json", ".", "/dev/null", "A6,,DLT", "\u00e9\u00e8",
          "9" * 400, "--help", "-h", "--json"]


@st.composite
def command_lines(draw):
    """[command path..., tokens...]: option names of that command (or any command), values, junk."""
    path, opts = draw(st.sampled_from(COMMANDS + [((), [])]))
    token = st.one_of(st.sampled_from(opts or ALL_OPTIONS), st.sampled_from(ALL_OPTIONS),
                      st.sampled_from(VALUES), st.text(max_size=5))
    return list(path) + draw(st.lists(token, max_size=7))


@pytest.fixture
def cheap_models(model, monkeypatch, tmp_path):
    state = {"argv": []}

    def load_model(path=None):
        if state["argv"][:1] and state["argv"][0] in CHEAP:
            return model
        raise InputError("fit commands are not run by this test")

    monkeypatch.setattr(candidefit.model.lookup, "load_model", load_model)
    monkeypatch.chdir(tmp_path)  # output folders land in the temporary folder
    return state


@FUZZ
@given(argv=command_lines())
def test_random_command_lines_exit_0_1_2_without_traceback(cheap_models, capsys, argv):
    cheap_models["argv"] = argv
    status = main(argv)
    out, err = capsys.readouterr()
    assert status in (0, 1, 2), (argv, status, err)
    lines = err.splitlines()
    assert all(line.startswith("candidefit: ") for line in lines), (argv, err)
    if status == 2:
        assert sum(line.startswith("candidefit: error: ") for line in lines) >= 1, (argv, err, out[:200])


def test_the_generator_reaches_every_command():
    names = {" ".join(p) for p, _ in COMMANDS}
    assert {"fit", "track", "demo", "evaluate synthetic", "evaluate real", "evaluate muct", "evaluate aflw2000",
            "evaluate prior", "bench", "bench video", "subsets", "info", "model install", "model path"} <= names
