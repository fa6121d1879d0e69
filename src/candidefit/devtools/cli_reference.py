"""The command-line reference, rendered from the Typer app itself:
``python -m candidefit.devtools.cli_reference [FILE]`` (default: print it; ``docs/cli.md`` is its
committed output, which ``tests/test_cli_reference.py`` checks is current): per command its usage,
help and a table of its options as ``--help`` shows them; an option described exactly so by an
earlier command is named in one row per that command instead."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

__all__ = ["render", "main"]

_HEADER = """# Command-line reference

Every `candidefit` command with its arguments and options, as its `--help` shows them. Generated
from the command line itself by `python -m candidefit.devtools.cli_reference docs/cli.md`; do not
edit by hand (`tests/test_cli_reference.py` fails when this file is not the generated text).
"""

#: Click's notes after an option's help: ``  [default: 30; x>=1]``.
_NOTES = re.compile(r"^(?P<help>.*?)\s*\[(?P<notes>[^\[\]]*)\]$", re.S)


def _cell(text: str) -> str:
    """``text`` as one Markdown table cell (one line, ``|`` escaped)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _help_markdown(text: str | None) -> str:
    """A command's help text as Markdown: paragraphs as they are, a ``\\b`` paragraph (kept
    unwrapped by Click) as a code block."""
    out = []
    for para in (text or "").strip().split("\n\n"):
        lines = para.strip("\n").split("\n")
        if lines and lines[0].strip() == "\b":
            out.append("```text\n" + "\n".join(ln.strip() for ln in lines[1:]) + "\n```")
        elif para.strip():
            out.append(" ".join(ln.strip() for ln in lines))
    return "\n\n".join(out)


def _param_row(param: Any, ctx: Any) -> tuple[str, str] | None:
    """The names and the rest of the table row of one argument or option (None for a hidden one)."""
    record = param.get_help_record(ctx)
    if record is None or getattr(param, "hidden", False):
        return None
    names, help_text = record
    if param.param_type_name == "argument":
        names = names.upper()
    m = _NOTES.match(help_text or "")
    help_text, notes = (m["help"], m["notes"]) if m else (help_text or "", "")
    return f"`{_cell(names)}`", f"{_cell(help_text)} | {_cell(notes)} |"


def _rows(cmd: Any, ctx: Any, seen: dict[tuple[str, str], str]) -> list[str]:
    """The table rows of a command: each parameter's, except those an earlier command (``seen``:
    row → command) described the same way, which are named in one row per that command."""
    rows: list[str] = []
    same: dict[str, list[str]] = {}
    for row in (r for p in cmd.get_params(ctx) if (r := _param_row(p, ctx)) is not None):
        if row in seen:
            same.setdefault(seen[row], []).append(row[0])
        else:
            seen[row] = ctx.command_path
            rows.append(f"| {row[0]} | {row[1]}")
    return rows + [f"| {', '.join(names)} | as in `{path}` | |" for path, names in same.items()]


def _section(cmd: Any, ctx: Any, seen: dict[tuple[str, str], str]) -> list[str]:
    """The Markdown section of one command (a group: its own, then one per subcommand)."""
    path = ctx.command_path
    lines = [f"## `{path}`", ""]
    usage = " ".join(cmd.collect_usage_pieces(ctx))
    lines += ["```text", f"{path} {usage}".rstrip(), "```", ""]
    text = _help_markdown(cmd.help)
    if text:
        lines += [text, ""]
    rows = _rows(cmd, ctx, seen)
    if rows:
        lines += ["| argument / option | description | default, range |", "|---|---|---|", *rows, ""]
    subcommands = getattr(cmd, "commands", {})
    if subcommands:
        lines += ["Commands: " + ", ".join(f"`{path} {name}`" for name in subcommands), ""]
    for name, sub in subcommands.items():
        lines += _section(sub, sub.context_class(sub, info_name=name, parent=ctx), seen)
    return lines


def render() -> str:
    """The reference of every command of ``candidefit`` as Markdown (deterministic: the
    app's own commands, parameters and help texts, in the order the app lists them)."""
    import typer

    from candidefit.cli.app import app

    root = typer.main.get_command(app)
    ctx = root.context_class(root, info_name="candidefit")
    return _HEADER + "\n" + "\n".join(_section(root, ctx, {})).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write the reference to the file given (or print it); 0, or 2 for an option (it is no file)."""
    args = sys.argv[1:] if argv is None else argv
    if args and args[0].startswith("-"):
        print("usage: python -m candidefit.devtools.cli_reference [FILE]  (FILE: e.g. docs/cli.md)",
              file=sys.stderr)
        return 0 if args[0] in ("-h", "--help") else 2
    text = render()
    if args:
        Path(args[0]).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
