"""Measure the codebase against issue 24's simplicity targets; print one line per target.

Run from the repository root: ``python -m candidefit.devtools.simplicity`` (exit 1 when a
target is missed; ``--json`` prints the figures as one object)."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

SRC = Path("src/candidefit")
TARGETS = {"src_lines": 20_000, "largest_module_lines": 800, "longest_function_lines": 80,
           "most_parameters_outside_cli": 10, "functions_over_complexity_15": 0, "fit_options_fields": 12,
           "fit_result_public_members": 20, "readme_words": 2_000, "user_docs_words": 12_000}


def _n_params(f: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = f.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    names += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
    return len([n for n in names if n not in ("self", "cls")])


def code_figures(src: Path = SRC) -> dict[str, object]:
    """Line counts, the longest function and the widest signature under ``src``."""
    lines, modules, long_ones, wide_ones = 0, [], [], []
    for path in sorted(src.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        n = len(text.splitlines())
        lines += n
        modules.append((str(path), n))
        for f in (n for n in ast.walk(ast.parse(text)) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            length = (f.end_lineno or f.lineno) - f.lineno + 1
            where = f"{path}:{f.lineno} {f.name}"
            long_ones.append((length, where))
            if "cli" not in path.parts:
                wide_ones.append((_n_params(f), where))
    modules.sort(key=lambda t: -t[1])
    long_ones.sort(reverse=True)
    wide_ones.sort(reverse=True)
    return {"src_lines": lines, "largest_module_lines": modules[0][1],
            "modules_over_800": [f"{p} ({n})" for p, n in modules if n > 800],
            "longest_function_lines": long_ones[0][0],
            "functions_over_80_lines": [f"{w} ({n})" for n, w in long_ones if n > 80],
            "most_parameters_outside_cli": wide_ones[0][0],
            "functions_over_10_parameters": [f"{w} ({n})" for n, w in wide_ones if n > 10]}


def complexity_over(limit: int = 15, src: Path = SRC) -> list[str]:
    """Functions whose McCabe complexity exceeds ``limit`` (ruff's C901)."""
    out = subprocess.run([sys.executable, "-m", "ruff", "check", str(src), "--select", "C901", "--output-format",
                          "concise", "--config", f"lint.mccabe.max-complexity={limit}", "--no-cache"],
                         capture_output=True, text=True, check=False).stdout
    return [line for line in out.splitlines() if "C901" in line]


def api_figures() -> dict[str, int]:
    """Fields of ``FitOptions`` and public members of ``FitResult``."""
    from candidefit.fit.options import FitOptions
    from candidefit.fit.result import FitResult

    members = {n for n in dir(FitResult) if not n.startswith("_")}
    if dataclasses.is_dataclass(FitResult):
        members |= {f.name for f in dataclasses.fields(FitResult) if not f.name.startswith("_")}
    return {"fit_options_fields": len(dataclasses.fields(FitOptions)), "fit_result_public_members": len(members)}


def words(path: Path) -> int:
    """Words of a Markdown file, code blocks included (``wc -w``)."""
    return len(re.findall(r"\S+", path.read_text(encoding="utf-8")))


def doc_figures(root: Path = Path(".")) -> dict[str, int]:
    """README words and the user docs' words (docs/*.md; research notes and the generated
    CLI reference counted apart)."""
    user = [p for p in sorted((root / "docs").glob("*.md")) if p.name != "cli.md"]
    return {"readme_words": words(root / "README.md"), "user_docs_words": sum(words(p) for p in user),
            "cli_reference_words": words(root / "docs" / "cli.md"),
            "research_words": sum(words(p) for p in (root / "docs" / "research").glob("*.md"))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    over = complexity_over()
    figures = {**code_figures(), "functions_over_complexity_15": len(over), "complex_functions": over, **api_figures(),
               **doc_figures()}
    missed = [k for k, limit in TARGETS.items() if int(figures[k]) > limit]  # type: ignore[call-overload]
    if args.json:
        print(json.dumps({**figures, "missed": missed}, indent=2))
    else:
        for key, value in figures.items():
            limit = TARGETS.get(key)
            mark = "" if limit is None else ("  ok" if key not in missed else f"  MISSED (≤ {limit})")
            if isinstance(value, list):
                print(f"{key}:" + "".join(f"\n  {item}" for item in value))
            else:
                print(f"{key}: {value}{mark}")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
