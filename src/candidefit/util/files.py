"""Reading user-given input files safely: regular files only, bounded in size, never blocking.

A path a user gives may name something that is not a file: a directory, a FIFO (``mkfifo``;
opening it for reading waits for a writer forever), a character device (``/dev/zero`` never
ends, ``/dev/tty`` waits for typing), a socket; or a regular file far larger than any input
candidefit reads. :func:`read_regular_file` refuses all of these with one
:class:`~candidefit.errors.InputError` naming the file, *before* reading a byte:

1. ``os.stat`` the path (following symbolic links) and refuse anything but a regular file, or a
   size above the limit;
2. open it with ``O_NONBLOCK`` (so that a FIFO swapped in after the check cannot block the
   open) and ``fstat`` the open descriptor again (so that what is read is what was checked);
3. read at most ``max_bytes + 1`` bytes (a file that grew past the limit is refused too).

:func:`check_regular_file` does steps 1 only, for readers that must hand a *path* to another
library (OpenCV's ``imread`` and ``VideoCapture``, dlib).

The limits used by candidefit's own readers:

========================  =====================  =======================================
input                     limit                  constant
========================  =====================  =======================================
landmark/scheme/MUCT CSV  16 MiB                 :data:`LANDMARK_MAX_BYTES`
``.wfm`` model files      16 MiB                 :data:`MODEL_MAX_BYTES`
images                    8 bytes per pixel of   :func:`candidefit.photo.imaging.read_image`
                          ``--max-pixels``
videos                    none (a path check)    :func:`candidefit.photo.imaging.iter_video_frames`
========================  =====================  =======================================

(The shipped CANDIDE-3 model is 46 kB; a 68-point ``.pts`` file is about 1 kB.)
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from candidefit.errors import InputError

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "read_regular_file",
    "check_regular_file",
    "file_kind",
    "LANDMARK_MAX_BYTES",
    "MODEL_MAX_BYTES",
    "MiB",
]

MiB = 1 << 20
#: Largest landmark (.pts, .csv, .json) or scheme CSV file read, in bytes.
LANDMARK_MAX_BYTES = 16 * MiB
#: Largest ``.wfm`` model file read, in bytes.
MODEL_MAX_BYTES = 16 * MiB

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)
_CHUNK = 1 << 20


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


def _check_stat(st: os.stat_result, path: Path, max_bytes: int | None, what: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is {file_kind(st.st_mode)}, not {_article(what)} {what} file", path)
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{what} file too large: {_size_text(st.st_size)} (the limit is "
                         f"{_size_text(max_bytes)})", path)


def _os_error(exc: OSError, path: Path, what: str) -> InputError:
    if isinstance(exc, FileNotFoundError):
        return InputError(f"{what} file not found", path)
    return InputError(f"cannot read {what} file: {exc.strerror or exc}", path)


def check_regular_file(path: str | Path, max_bytes: int | None, what: str) -> Path:
    """Refuse ``path`` unless it names an existing regular file of at most ``max_bytes``.

    For readers that pass the path on to another library; between this check and that
    library's ``open`` the file could still be replaced (use :func:`read_regular_file` where
    the bytes can be read here).

    Parameters
    ----------
    path : str or Path
    max_bytes : int or None
        Size limit in bytes (None: no limit).
    what : str
        What the file should be, for the message (``'landmark'``, ``'model'``, ``'video'``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        Naming the file: missing, not readable, a directory, FIFO, socket or device, or larger
        than ``max_bytes``.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    except ValueError:  # a NUL byte in the path
        raise InputError(f"invalid {what} file name (NUL byte)", path) from None
    _check_stat(st, path, max_bytes, what)
    return path


def read_regular_file(path: str | Path, max_bytes: int | None, what: str) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` bytes, never blocking.

    ``os.stat`` first (a directory, FIFO, socket or device is refused before it is opened),
    then ``open`` with ``O_NONBLOCK``, ``fstat`` of the descriptor (what is read is what was
    checked), and a read of at most ``max_bytes + 1`` bytes.

    Parameters
    ----------
    path : str or Path
    max_bytes : int or None
        Size limit in bytes (e.g. :data:`LANDMARK_MAX_BYTES`; None: no limit).
    what : str
        What the file should be, for the message (``'landmark'``, ``'model'``).

    Returns
    -------
    bytes

    Raises
    ------
    InputError
        Naming the file: missing, not readable, not a regular file (directory, FIFO, socket,
        character or block device), or larger than ``max_bytes``.
    """
    path = check_regular_file(path, max_bytes, what)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    try:
        _check_stat(os.fstat(fd), path, max_bytes, what)
        chunks, total = [], 0
        while max_bytes is None or total <= max_bytes:
            chunk = os.read(fd, _CHUNK if max_bytes is None else min(_CHUNK, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise _os_error(exc, path, what) from None
    finally:
        os.close(fd)
    if max_bytes is not None and total > max_bytes:
        raise InputError(f"{what} file too large: it grew past the limit of {_size_text(max_bytes)} "
                         "while being read", path)
    return b"".join(chunks)


#: Largest image (width x height) read by default (``--max-pixels``); larger ones are refused
#: before they are decoded (:func:`candidefit.photo.imaging.read_image`).
DEFAULT_MAX_PIXELS = 40_000_000
