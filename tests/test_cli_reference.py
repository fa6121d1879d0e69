"""``docs/cli.md``, the command-line reference, is the text ``candidefit.devtools.cli_reference``
renders from the Typer app (so CI fails when an option is added without regenerating it:
``python -m candidefit.devtools.cli_reference docs/cli.md``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer

from candidefit.cli.app import app
from candidefit.devtools.cli_reference import main, render

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def _commands(cmd, path="candidefit"):
    yield path, cmd
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _commands(sub, f"{path} {name}")


def test_the_committed_reference_is_the_generated_text():
    assert DOC.read_text(encoding="utf-8") == render(), \
        "docs/cli.md is stale: run python -m candidefit.devtools.cli_reference docs/cli.md"


def _option_names(section: str) -> set[str]:
    """The option names of a section's table rows (``-o, --output PATH`` -> -o, --output; a row of the
    options described as in an earlier command names several: `--model PATH`, `--json`)."""
    rows = [name for line in section.splitlines() if line.startswith("| `")
            for name in line.split(" | ")[0].split("`")[1::2]]
    return {tok for row in rows for tok in row.replace(",", " ").replace("/", " ").split() if tok.startswith("-")}


def test_an_option_described_above_is_named_in_one_row():
    """The fitting options of ``track`` are those of ``fit``: one row names them all."""
    track = render().split("\n## `candidefit track`")[1].split("\n## ")[0]
    row = next(line for line in track.splitlines() if "`--method TEXT`" in line)
    assert row.endswith("| as in `candidefit fit` | |") and "`--lambda FLOAT`" in row and "`--min-score FLOAT`" in row


def test_every_command_and_option_is_in_the_reference():
    """Each command has its section, and each option of it its row there (among them those the
    README's hand-written reference lacked: fit --gltf, track --openface/--columns/--progress), but
    for a hidden one (``subsets --landmarks``, an old spelling, refused)."""
    sections = {s.split("`", 1)[0]: s for s in render().split("\n## `")[1:]}
    for path, cmd in _commands(typer.main.get_command(app)):
        opts = {o for p in cmd.params if p.param_type_name == "option" and not p.hidden  # hidden: an old spelling
                for o in (*p.opts, *p.secondary_opts)}
        assert path in sections and opts <= _option_names(sections[path]), (path, opts - _option_names(sections[path]))
    for path, opt in (("candidefit fit", "--gltf"), ("candidefit track", "--openface"),
                      ("candidefit track", "--columns"), ("candidefit track", "--no-progress"),
                      ("candidefit model install", "--model")):
        assert opt in _option_names(sections[path]), (path, opt)


@pytest.mark.parametrize(("argv", "status"), [(["--help"], 0), (["-o"], 2)])
def test_an_option_is_no_file_to_write(argv, status, tmp_path, monkeypatch, capsys):
    """``cli_reference --help`` prints the usage and writes nothing (it once wrote a file named
    ``--help``); another option is exit 2."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == status
    assert "usage:" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
