"""Paths: where the shared data lies (``$CANDIDEFIT_SHARED``, else ``../shared`` beside the checkout), how a path is
shown in a message, and a path OpenCV can take."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from candidefit.errors import InputError

#: The variable naming the data folder that :func:`shared_dir` gives (else ``../shared`` of the checkout).
SHARED_ENV_VAR = "CANDIDEFIT_SHARED"

__all__ = ["shared_dir", "checkout_shared_dir", "SHARED_ENV_VAR", "in_source_checkout", "shown_path", "opencv_path",
           "stored_path", "output_folder"]


def shared_dir() -> Path:
    """The data folder (the data sets, the demo photos, the eos files): ``$CANDIDEFIT_SHARED`` when
    set, else ``../shared`` beside the repository root (``src/candidefit/util/paths.py`` → root is
    ``parents[3]``), which an installed copy does not have."""
    root = os.environ.get(SHARED_ENV_VAR)
    return Path(root) if root else checkout_shared_dir()


def checkout_shared_dir() -> Path:
    """``../shared`` beside the repository root (meaningful only :func:`in_source_checkout`)."""
    return Path(__file__).resolve().parents[3].parent / "shared"


def in_source_checkout(package_file: str | Path = __file__) -> bool:
    """Whether the package runs from a source checkout (``ROOT/src/candidefit/...`` with
    ``ROOT/pyproject.toml``), where :func:`shared_dir` means something; not from an installed copy
    (``site-packages/candidefit``).

    >>> in_source_checkout("/venv/lib/python3.12/site-packages/candidefit/util/paths.py")
    False
    """
    root = Path(package_file).resolve().parents[3]  # ROOT/src/candidefit/util/paths.py
    return (root / "pyproject.toml").is_file() and (root / "src" / "candidefit").is_dir()


def stored_path(path: str | Path) -> str:
    """The path to record in a result file: absolute (symbolic links kept) when it names an existing
    file, else as given (a camera, a URL)."""
    p = Path(path)
    try:
        return os.path.abspath(p) if p.exists() else str(path)
    except (OSError, RuntimeError):  # a symlink loop, a path the OS refuses
        return str(path)


# --------------------------------------------------------------------------- reading input files


def shown_path(path: str | Path) -> str:
    """``path`` as printable text: bytes that are not UTF-8 appear as ``\\xff`` escapes."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def _opencv_safe(s: str) -> bool:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


@contextmanager
def opencv_path(path: str | Path) -> Iterator[str]:
    """A path string OpenCV can take for ``path`` (it crashes on undecodable bytes): such a path is
    reached through an ASCII symbolic link in a temporary folder, removed afterwards."""
    s = os.fspath(path)
    if _opencv_safe(s):
        yield s
        return
    base = tempfile.mkdtemp(prefix="candidefit-")
    try:
        if not _opencv_safe(base):
            raise InputError(f"the temporary folder {shown_path(base)} is not UTF-8; set TMPDIR")
        p = Path(os.path.abspath(s))
        if _opencv_safe(p.name):
            os.symlink(p.parent, os.path.join(base, "d"))
            yield os.path.join(base, "d", p.name)
        else:
            suffix = p.suffix if p.suffix.isascii() and _opencv_safe(p.suffix) else ""
            link = os.path.join(base, "f" + suffix)
            os.symlink(p, link)
            yield link
    finally:
        shutil.rmtree(base, ignore_errors=True)


@contextmanager
def output_folder(path: str | Path | None) -> Iterator[None]:
    """Run the block, then remove the folders of ``path`` (None: nothing) that it created and that are
    still empty: a command that fails before writing leaves no empty output folder."""
    missing: list[Path] = []
    if path is not None:
        p = Path(path).absolute()
        while not p.exists() and p != p.parent:
            missing.append(p)
            p = p.parent
    try:
        yield
    finally:
        for p in missing:  # innermost first; a folder holding anything stays (rmdir refuses it)
            try:
                p.rmdir()
            except OSError:
                break
