"""Writing files atomically: temporary files ``.candidefit-tmp-PID-XXXXXXXX.SUFFIX``
(:data:`TMP_PREFIX`; :func:`stale_temp_files` lists and :func:`remove_stale_temp_files` removes those of
ended processes),
:func:`atomic_path` and :func:`write_file` (a failure is one InputError
``PATH: cannot write: REASON``)."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from candidefit.errors import InputError
from candidefit.util.paths import shown_path
from candidefit.util.signals import signals_deferred

__all__ = ["TMP_PREFIX", "write_file", "cannot_write", "atomic_path",
           "temp_path", "stale_temp_files", "remove_stale_temp_files"]

#: Start of the name of every temporary file candidefit makes beside its outputs.
TMP_PREFIX = ".candidefit-tmp-"
_TMP_NAME = re.compile(re.escape(TMP_PREFIX) + r"(\d+)-")


# --------------------------------------------------------------------------- temporary files


def temp_path(folder: str | Path, suffix: str = "") -> Path:
    """Create an empty temporary file ``FOLDER/.candidefit-tmp-PID-XXXXXXXX.SUFFIX`` (an ASCII name
    keeping only ``suffix``) and return it."""
    if suffix and not suffix.isascii():
        suffix = ""
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{os.getpid()}-", suffix=suffix, dir=folder)
    os.close(fd)
    return Path(tmp)


def _unlink(path: str | Path) -> None:
    Path(path).unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publishable(tmp: str | Path) -> None:
    """Give a finished temporary file the usual mode (mkstemp makes 0600) and flush it to disk."""
    os.chmod(tmp, 0o666 & ~_umask())
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (with its suffix, or ``suffix``); renamed onto ``path``
    on success, removed on an exception or interruption."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        with signals_deferred():  # no signal between creating the file and knowing its name
            tmp = temp_path(path.parent, suffix or path.suffix)
        yield tmp
        _publishable(tmp)
        os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            _unlink(tmp)
        raise


def cannot_write(path: str | Path, exc: OSError) -> InputError:
    """The one error of a file that cannot be written: ``PATH: cannot write: REASON``.

    >>> str(cannot_write("out/a.png", PermissionError(13, "Permission denied")))
    'out/a.png: cannot write: Permission denied'
    """
    return InputError(f"cannot write: {exc.strerror or exc}", path)


def write_file(path: str | Path, data: bytes | str | Callable[[Path], object]) -> Path:
    """Write ``data`` (bytes, UTF-8 text with undecodable names escaped as
    :func:`candidefit.util.paths.shown_path` prints them, or a function that writes the file at the
    temporary path it is given) to ``path`` atomically, making missing folders; returns ``path``;
    InputError (:func:`cannot_write`) when the file system refuses."""
    path = Path(path)
    if isinstance(data, str):
        data = shown_path(data).encode("utf-8")
    try:
        with atomic_path(path) as tmp:
            if callable(data):
                data(tmp)
            else:
                tmp.write_bytes(data)
    except OSError as exc:
        raise cannot_write(path, exc) from None
    return path


def _pid_running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    """An ended process its parent has not reaped yet (Linux's ``/proc``; elsewhere False)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[:1] == ["Z"]  # the state after "(command name)"


def stale_temp_files(folder: str | Path) -> list[Path]:
    """The temporary files in ``folder`` whose process ``PID`` no longer runs (a killed run's)."""
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return []
    return [Path(folder) / n for n in names if (m := _TMP_NAME.match(n)) and not _pid_running(int(m.group(1)))]


def remove_stale_temp_files(folder: str | Path) -> list[Path]:
    """Remove (and return) the temporary files in ``folder`` whose process ``PID`` no longer runs."""
    removed: list[Path] = []
    for p in stale_temp_files(folder):
        with suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
    return removed
