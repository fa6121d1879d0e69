"""The ``>>>`` examples of every candidefit module, and the README's Python example, run as tests.

Each module is imported with importlib and its examples found with ``doctest.DocTestFinder``;
a module whose import needs a package of an optional extra that is not installed is skipped
with a reason naming the extra (so the core-only CI environment passes), and any other import
error fails. A module without examples contributes no doctest (it must still import).
"""

from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import pytest

import candidefit

PACKAGE = Path(candidefit.__file__).resolve().parent
REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = REPO_ROOT.parent / "shared"
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE

#: The top-level packages of the optional extras (pyproject.toml) -> the extra that installs them.
EXTRA_OF = {
    "cv2": "detect", "dlib": "detect", "av": "detect", "face_recognition_models": "detect",
    "PIL": "image", "matplotlib": "plot", "pyarrow": "parquet", "mediapipe": "mediapipe",
    "pygltflib": "gltf", "dask": "batch", "distributed": "batch", "pandas": "batch",
    "psutil": "batch", "eos": "eos", "playwright": "browser",
}


def module_names() -> list[str]:
    """Every module of the installed package, by file (nothing imported); ``__main__`` left out."""
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def import_or_skip(name: str):
    """The module, or a skip naming the extra whose package it needs."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if top in EXTRA_OF:
            pytest.skip(f"{name} needs {top}: pip install 'candidefit[{EXTRA_OF[top]}]'")
        raise


def run_examples(tests: list[doctest.DocTest]) -> tuple[int, str]:
    """Run the doctests; (the number of examples run, the failure report)."""
    lines: list[str] = []
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    for test in tests:
        runner.run(test, out=lines.append)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, "".join(lines)
    return result.attempted, "".join(lines)


@pytest.mark.parametrize("name", module_names())
def test_module_examples(name, monkeypatch):
    """The module imports (or needs a named extra) and its examples give what they show."""
    module = import_or_skip(name)
    monkeypatch.chdir(REPO_ROOT)  # the examples' relative paths are the README's: ../shared
    run_examples(doctest.DocTestFinder().find(module, name))


def test_the_modules_are_all_found():
    """The file walk sees the package's layers and leaves ``__main__`` out."""
    names = module_names()
    for layer in ("candidefit", "candidefit.errors", "candidefit.model.candide", "candidefit.fit.fitter",
                  "candidefit.photo.detectors", "candidefit.cli.app"):
        assert layer in names
    assert not [n for n in names if n.endswith("__main__")]
    assert len(names) == len(set(names)) > 60


def test_the_public_api_has_examples():
    """The finder sees examples in the API ``candidefit`` exports (a harness that found none
    would pass every module vacuously)."""
    modules = {importlib.import_module(m) for m in candidefit._EXPORTS.values()}
    found = [t for m in modules for t in doctest.DocTestFinder().find(m) if t.examples]
    assert len(found) >= 3, [t.name for t in found]


def test_a_missing_extra_is_a_skip_naming_it(monkeypatch):
    """A module that needs an extra's package is skipped with ``pip install 'candidefit[extra]'``;
    a missing package of no extra is an error."""
    def missing(name, *args, **kwargs):
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    monkeypatch.setattr(importlib, "import_module", lambda name: missing("pyarrow.parquet"))
    with pytest.raises(pytest.skip.Exception, match=r"needs pyarrow: pip install 'candidefit\[parquet\]'"):
        import_or_skip("candidefit.io.tables")
    monkeypatch.setattr(importlib, "import_module", lambda name: missing("no_such_package"))
    with pytest.raises(ModuleNotFoundError, match="no_such_package"):
        import_or_skip("candidefit.io.tables")


def readme_example() -> tuple[str, int]:
    """The README's first ``python`` code block and the 0-based line it starts on."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(r"```python\n(.*?)```", text, re.S)
    assert match, "README.md has no ```python block"
    return match.group(1), text.count("\n", 0, match.start(1))


def test_readme_python_example(tmp_path, monkeypatch):
    """The README's Python example runs as a doctest and shows what it gives (run in a
    temporary folder, ``../shared`` read in place)."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"shared data directory {SHARED_DIR} not found")
    source, line = readme_example()
    assert ">>> " in source
    monkeypatch.chdir(tmp_path)
    source = source.replace('"../shared/', f'"{SHARED_DIR.as_posix()}/')
    test = doctest.DocTestParser().get_doctest(source, {}, "README.md", str(REPO_ROOT / "README.md"), line)
    attempted, _ = run_examples([test])
    assert attempted == len(test.examples) >= 8
