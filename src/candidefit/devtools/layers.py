"""Check the layer order of the package's imports: ``python -m candidefit.devtools.layers [PACKAGE_DIR]``.

The subpackages are layers; each may import only the layers before it, or modules of its own
layer (sideways)::

    errors, _version, util  <  model  <  geometry  <  io  <  fit  <  photo  <  view  <  evaluation  <  batch  <  cli

The top-level package may import all but ``cli``; only ``cli`` and ``candidefit/__main__.py`` import
``cli``; only ``devtools`` imports ``devtools`` (which may import anything). Every import counts
(function-local, ``TYPE_CHECKING``, relative, ``import_module("candidefit....")``). Exit status 1
with one ``file:line: A imports B`` line per violation."""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["LAYERS", "Violation", "layer_of", "imports_of", "check", "main"]

PACKAGE = "candidefit"

#: The layers, lowest first; a module may import modules of its own layer or of earlier ones.
LAYERS: tuple[tuple[str, ...], ...] = (("errors", "_version", "util"), ("model",), ("geometry",), ("io",), ("fit",),
                                       ("photo",), ("view",), ("evaluation",), ("batch",), ("cli",))

_RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}
_TOP = _RANK["cli"] - 0.5  # the top-level package: above everything but cli (which it must not import)


@dataclass(frozen=True)
class Violation:
    """One import against the layer order."""

    file: str
    line: int
    importer: str
    imported: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.importer} imports {self.imported}"


def layer_of(module: str) -> str | None:
    """The first component below ``candidefit`` of a dotted module name (None for the top-level
    package itself, or a module outside the package).

    >>> layer_of("candidefit.fit.solver"), layer_of("candidefit"), layer_of("numpy")
    ('fit', None, None)
    """
    parts = module.split(".")
    if parts[0] != PACKAGE or len(parts) < 2:
        return None
    return parts[1]


def module_name(path: Path, package_dir: Path) -> str:
    """The dotted module name of ``path``, a ``.py`` file under the ``candidefit`` directory ``package_dir``.

    >>> module_name(Path("pkg/fit/__init__.py"), Path("pkg")), module_name(Path("pkg/fit/solver.py"), Path("pkg"))
    ('candidefit.fit', 'candidefit.fit.solver')
    """
    rel = path.relative_to(package_dir).with_suffix("")
    parts = [PACKAGE, *rel.parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(node: ast.ImportFrom, importer: str, is_package: bool) -> str:
    """The absolute module a ``from ... import`` names (relative levels resolved)."""
    if not node.level:
        return node.module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(source: str, importer: str, is_package: bool = False,
               known_modules: frozenset[str] = frozenset()) -> Iterator[tuple[int, str]]:
    """Every module ``source`` (of module ``importer``, a package's ``__init__.py`` if ``is_package``)
    imports, as ``(line, dotted name)``; with ``known_modules``, ``from candidefit import geometry``
    yields ``candidefit.geometry`` (a module), ``from candidefit import InputError`` ``candidefit``.

    >>> list(imports_of("from .solver import x\\nimport numpy", "candidefit.fit.setup"))
    [(1, 'candidefit.fit.solver'), (2, 'numpy')]
    """
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, importer, is_package)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                yield node.lineno, sub if sub in known_modules else target
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name) and node.func.id == "import_module"))):
            yield node.lineno, node.args[0].value


def _rank(module: str, file: Path, package_dir: Path) -> float:
    """Rank of a module: its layer's; the top-level package sits above ``batch`` and below ``cli``;
    ``candidefit/__main__.py`` (``python -m candidefit``) belongs to ``cli``."""
    layer = layer_of(module)
    if layer == "__main__" and file.parent == package_dir:
        return _RANK["cli"]
    return _RANK.get(layer or "", _TOP)


def _allowed(importer: str, imported: str, importer_rank: float) -> bool:
    """Whether ``importer`` (of rank ``importer_rank``) may import ``imported``: a layer at or below
    its own; only the tools import the tools, which may import anything (cli_reference reads the app)."""
    src, dst = layer_of(importer), layer_of(imported)
    if "devtools" in (src, dst):
        return src == "devtools"
    return _RANK.get(dst or "", _TOP) <= importer_rank


def check(package_dir: str | Path) -> list[Violation]:
    """The imports under the ``candidefit`` directory ``package_dir`` against the layer order
    (:data:`LAYERS`), in file and line order; empty when every import goes downward or sideways."""
    package_dir = Path(package_dir)
    files = sorted(package_dir.rglob("*.py"))
    names = {f: module_name(f, package_dir) for f in files}
    known = frozenset(names.values())
    out = []
    for file, importer in names.items():
        rank = _rank(importer, file, package_dir)
        source = file.read_text(encoding="utf-8")
        for line, imported in imports_of(source, importer, file.name == "__init__.py", known):
            if imported.split(".")[0] != PACKAGE:
                continue
            if not _allowed(importer, imported, rank):
                out.append(Violation(str(file), line, importer, imported))
    return sorted(out, key=lambda v: (v.file, v.line, v.imported))


def main(argv: list[str] | None = None) -> int:
    """Print the layer order and return 0, or print each violation and return 1 (``argv``:
    ``[PACKAGE_DIR]``, default this installed package's directory)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        print("usage: python -m candidefit.devtools.layers [PACKAGE_DIR]", file=sys.stderr)
        return 2
    package_dir = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent
    if not (package_dir / "__init__.py").is_file():
        print(f"layers: {package_dir} is not a package directory", file=sys.stderr)
        return 2
    violations = check(package_dir)
    for v in violations:
        print(v)
    if violations:
        print(f"layers: {len(violations)} import(s) against the layer order", file=sys.stderr)
        return 1
    print("layers: " + " < ".join("/".join(names) for names in LAYERS)
          + f" (top-level {PACKAGE} may import all but cli; nothing imports cli): all imports follow")
    return 0


if __name__ == "__main__":
    sys.exit(main())
