"""Reading user-given input files safely: regular files only, bounded in size, never blocking (a
FIFO, a device, a folder are refused before a byte is read; how and the limits:
docs/research/robustness.md)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from candidefit.errors import InputError

__all__ = ["DEFAULT_MAX_PIXELS", "read_regular_file", "check_regular_file", "file_kind", "LANDMARK_MAX_BYTES",
           "MODEL_MAX_BYTES", "MiB", "repeated_inputs", "unique_inputs"]

MiB = 1 << 20
#: Largest landmark (.pts, .csv, .json) or scheme CSV file read, in bytes.
LANDMARK_MAX_BYTES = 16 * MiB
#: Largest ``.wfm`` model file read, in bytes.
MODEL_MAX_BYTES = 16 * MiB

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words (``'a regular file'``, ``'a FIFO (named pipe)'`` ...)."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _article(word: str) -> str:
    """``'an'`` before a vowel (``an image file``), else ``'a'``."""
    return "an" if word[:1].lower() in "aeiou" else "a"


def _size_text(n: int) -> str:
    return f"{n / MiB:.1f} MiB" if n >= MiB else f"{n} bytes"


def _check_stat(st: os.stat_result, path: Path, max_bytes: int | None, what: str, empty: bool = True) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is {file_kind(st.st_mode)}, not {_article(what)} {what} file", path)
    if not empty and st.st_size == 0:
        raise InputError("is empty (0 bytes)", path)
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{what} file too large: {_size_text(st.st_size)} (the limit is "
                         f"{_size_text(max_bytes)})", path)


def _os_error(exc: OSError, path: Path, what: str) -> InputError:
    if isinstance(exc, FileNotFoundError):
        return InputError(f"{what} file not found", path)
    return InputError(f"cannot read {what} file: {exc.strerror or exc}", path)


def check_regular_file(path: str | Path, max_bytes: int | None, what: str, empty: bool = True) -> Path:
    """Refuse (InputError naming the file) ``path`` unless it is an existing regular file of at most
    ``max_bytes`` (None: no limit), and not of 0 bytes unless ``empty``; for readers that hand the
    path on to another library; returns ``path``. ``what`` names the file's kind in the message."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    except ValueError:  # a NUL byte in the path
        raise InputError(f"invalid {what} file name (NUL byte)", path) from None
    _check_stat(st, path, max_bytes, what, empty)
    return path


def read_regular_file(path: str | Path, max_bytes: int | None, what: str, empty: bool = True) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (None: no limit; 0 bytes refused unless
    ``empty``), never blocking (stat, open with ``O_NONBLOCK``, fstat, bounded read); InputError
    naming the file otherwise."""
    path = check_regular_file(path, max_bytes, what, empty)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    try:
        with open(fd, "rb") as f:  # closes fd
            _check_stat(os.fstat(fd), path, max_bytes, what)
            data = f.read(-1 if max_bytes is None else max_bytes + 1)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    if max_bytes is not None and len(data) > max_bytes:
        raise InputError(f"{what} file too large: it grew past the limit of {_size_text(max_bytes)} "
                         "while being read", path)
    return data


#: Largest image (width x height) read by default (``--max-pixels``); larger ones are refused
#: before they are decoded (:func:`candidefit.photo.imaging.read_image`).
DEFAULT_MAX_PIXELS = 40_000_000


def _by_file(inputs) -> dict[str, tuple[str, int]]:
    """Each file of ``inputs`` (paths), by its real path (``a.pts``, ``./a.pts`` and a link to it are
    one), in the order first given: the path as first given and how many times it was given."""
    out: dict[str, tuple[str, int]] = {}
    for p in map(os.fspath, inputs):
        key = os.path.realpath(p)
        first, n = out.get(key, (p, 0))
        out[key] = (first, n + 1)
    return out


def repeated_inputs(inputs, used: str = "fitted once") -> list[str]:
    """One line for each input path given more than once (``a.pts``, ``./a.pts``: one file), as first
    given, saying how many times and what was done (``used``; a link to it is the same file).

    >>> repeated_inputs(["a.pts", "b.pts", "./a.pts", "a.pts"])
    ['a.pts: given 3 times; fitted once']
    """
    return [f"{first}: given {n} times; {used}" for first, n in _by_file(inputs).values() if n > 1]


def unique_inputs(inputs) -> list[str]:
    """The paths of ``inputs`` without their repeats (:func:`repeated_inputs`), as first given.

    >>> unique_inputs(["a.pts", "b.pts", "./a.pts"])
    ['a.pts', 'b.pts']
    """
    return [first for first, _ in _by_file(inputs).values()]
