"""File-system helpers shared by every writer and reader.

- Temporary files are named ``.candidefit-tmp-PID-XXXXXXXX.SUFFIX`` (:data:`TMP_PREFIX`, ASCII,
  the writing process's id): :func:`remove_stale_temp_files` removes those of processes that
  no longer run (a run killed with SIGKILL), never those of a running process.
- :func:`atomic_path` writes one file atomically; :class:`FileSet` writes the files of one
  result and commits them together, its JSON manifest last (the protocol is in
  :class:`FileSet`).
- (Reading user-given input files safely is :mod:`candidefit.safe_io`'s job.)
- :func:`opencv_path` gives OpenCV a path it can take: OpenCV crashes (SIGSEGV) on a ``str``
  holding undecodable bytes (``os.fsdecode`` surrogates), so such paths go through an ASCII
  symbolic link in a temporary folder.
- :func:`signals_raise` turns SIGTERM into an exception like SIGINT's, so that every context
  manager cleans up; :func:`signals_deferred` holds SIGINT/SIGTERM back during a commit.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator

from .errors import InputError

__all__ = [
    "TMP_PREFIX",
    "DEFAULT_MAX_PIXELS",
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_path",
    "temp_path",
    "remove_stale_temp_files",
    "opencv_path",
    "shown_path",
    "FileSet",
    "Interrupted",
    "signals_raise",
    "signals_deferred",
]

#: Largest image (width x height) read by default (``--max-pixels``); larger ones are refused
#: before they are decoded (:func:`candidefit.imaging.read_image`).
DEFAULT_MAX_PIXELS = 40_000_000

#: Start of the name of every temporary file candidefit makes beside its outputs.
TMP_PREFIX = ".candidefit-tmp-"
_TMP_NAME = re.compile(re.escape(TMP_PREFIX) + r"(\d+)-")


# --------------------------------------------------------------------------- temporary files


def temp_path(folder: str | Path, suffix: str = "") -> Path:
    """Create an empty temporary file ``FOLDER/.candidefit-tmp-PID-XXXXXXXX.SUFFIX`` and return it.

    The name is ASCII whatever the folder's name (only ``suffix`` is kept from the target, so
    writers that look at the extension, OpenCV and trimesh, pick the right format).
    """
    if suffix and not suffix.isascii():
        suffix = ""
    fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{os.getpid()}-", suffix=suffix, dir=folder)
    os.close(fd)
    return Path(tmp)


def _unlink(path: str | Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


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
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    An exception (or an interrupted run, see :func:`signals_raise`) leaves no half-written file
    at ``path`` and removes the temporary file. The temporary name keeps ``path``'s suffix
    (or ``suffix``).
    """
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


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _pid_running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temp_files(folder: str | Path) -> list[Path]:
    """Remove the temporary files of earlier runs into ``folder`` whose process has ended.

    Only files named ``.candidefit-tmp-PID-*`` are touched, and only when no process ``PID``
    runs (a concurrent run's files stay).

    Returns
    -------
    list of Path
        The files removed.
    """
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:  # one folder listing
        m = _TMP_NAME.match(name)
        if m is None or _pid_running(int(m.group(1))):
            continue
        p = Path(folder) / name
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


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
    """A path string for OpenCV's file functions (VideoCapture, VideoWriter) naming ``path``.

    OpenCV converts a ``str`` argument to UTF-8 and crashes (SIGSEGV) on one holding
    undecodable bytes, as ``os.fsdecode`` makes for non-UTF-8 file names. Such a path is
    reached through an ASCII symbolic link in a new temporary folder, removed afterwards:
    a link to the parent folder when the file name itself is safe (so a file OpenCV creates
    lands in the right folder), else a link to the file.
    """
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


# --------------------------------------------------------------------------- signals


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which (exit status ``128 + signum``)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(signum).name)


class _RaisingHandler:
    """The SIGINT/SIGTERM handler of :func:`signals_raise`: raises :class:`Interrupted`, or,
    inside :func:`signals_deferred`, records the signal to raise on leaving it. (Blocking the
    signals with ``pthread_sigmask`` alone is not enough: the kernel may deliver a process's
    signal to another thread, e.g. a BLAS worker, and Python then runs the handler in the
    main thread all the same.)"""

    def __init__(self):
        self.depth = 0
        self.pending: int | None = None

    def __call__(self, signum, frame):  # noqa: ARG002 - signal handler API
        if self.depth:
            self.pending = self.pending or int(signum)
            return
        raise Interrupted(signum)


_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def signals_raise() -> Iterator[None]:
    """While inside, SIGINT and SIGTERM raise :class:`Interrupted` (a KeyboardInterrupt), so
    ``finally`` blocks and context managers remove temporary files; the previous handlers are
    restored on leaving. Does nothing outside the main thread."""
    if not _in_main_thread():
        yield
        return
    current = signal.getsignal(signal.SIGINT)
    handler = current if isinstance(current, _RaisingHandler) else _RaisingHandler()
    old = {s: signal.signal(s, handler) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while inside: a commit of a few renames is never cut in the
    middle by them. Inside :func:`signals_raise` a signal that came is raised as
    :class:`Interrupted` on leaving (also if the block raised, chained to its exception);
    elsewhere the signals are blocked in this thread (``pthread_sigmask``) and delivered on
    leaving."""
    if not _in_main_thread():
        yield
        return
    handler = signal.getsignal(signal.SIGINT)
    if not isinstance(handler, _RaisingHandler):
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        return
    handler.depth += 1
    try:
        yield
    finally:
        handler.depth -= 1
        if handler.depth == 0 and handler.pending is not None:
            signum, handler.pending = handler.pending, None
            raise Interrupted(signum)


# --------------------------------------------------------------------------- sets of files


@contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on the folder itself (no lock file), held during a commit."""
    import fcntl

    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # a file system without flock: commit unlocked
            pass
        yield
    finally:
        os.close(fd)  # releases the lock


def _sha256(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return n, h.hexdigest()


def listed_files(manifest: str | Path) -> list[str]:
    """File names (in the manifest's folder) a JSON manifest written by :class:`FileSet` lists.

    Reads ``outputs.files[*].name``; an older manifest's ``outputs`` paths (``overlay``,
    ``meshes``, ``table``, ``video``) are read by their base names. A missing or unreadable
    manifest lists nothing.
    """
    try:
        d = json.loads(Path(manifest).read_text(encoding="utf-8"))
        out = d.get("outputs") or {}
    except (OSError, ValueError, AttributeError):
        return []
    if not isinstance(out, dict):
        return []
    if isinstance(out.get("files"), list):
        return [f["name"] for f in out["files"] if isinstance(f, dict) and isinstance(f.get("name"), str)]
    names = []
    for key in ("overlay", "video", "meshes", "table"):
        v = out.get(key)
        for p in v if isinstance(v, list) else [v]:
            if isinstance(p, str):
                names.append(os.path.basename(p))
    return names


class FileSet:
    """The files of one result (one input), written under temporary names and committed together.

    Protocol (what a reader may rely on):

    1. every file is first written to a temporary name ``.candidefit-tmp-PID-*`` in the target
       folder (files of that name are never results);
    2. the commit, under an exclusive ``flock`` of the folder and with SIGINT/SIGTERM held
       back, removes the previous manifest, renames every file onto its name, renames the new
       JSON manifest onto its name (**last**: the commit point), then removes the files the
       previous manifest(s) listed that the new one does not (stale files);
    3. the manifest lists its files (``outputs.files``: ``name``, ``bytes``, ``sha256``); a
       file no manifest lists is not part of a result.

    So at any moment a manifest's listed files exist and are complete, and an interrupted or
    failed run leaves the previous set as it was (or, killed inside the few renames of a
    commit, no manifest for that input). Two runs writing the same set into one folder commit
    one after the other; the manifest then present lists exactly its own run's files.

    Parameters
    ----------
    folder : str or Path
        The output folder (must exist).
    manifest : str
        File name of the JSON manifest (``NAME.json``).
    owned : callable, optional
        ``owned(name) -> bool``: which names listed by an earlier manifest this set may remove
        as stale (a guard against a hand-edited manifest naming other files).
    previous : sequence of str
        Further manifests whose sets this commit replaces (removed with their listed files).

    Use as a context manager: temporary files not committed are removed on leaving.
    """

    def __init__(self, folder: str | Path, manifest: str, owned: Callable[[str], bool] | None = None,
                 previous: Iterable[str] = ()):
        self.folder = Path(folder)
        self.manifest = manifest
        self.owned = owned or (lambda name: True)
        self.previous = tuple(previous)
        self._temps: dict[str, Path] = {}
        self.committed = False

    def __enter__(self) -> "FileSet":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.discard()
        return False

    def temp(self, name: str) -> Path:
        """A new temporary file in the folder that the commit will rename to ``name``."""
        if name in self._temps or name == self.manifest or os.sep in name:
            raise ValueError(f"file set already has {name!r} (or it is the manifest)")
        try:
            with signals_deferred():  # no signal between creating the file and recording it
                self._temps[name] = temp_path(self.folder, Path(name).suffix)
        except OSError as exc:
            raise InputError(f"cannot write into output folder: {exc.strerror or exc}", self.folder) from None
        return self._temps[name]

    @property
    def names(self) -> list[str]:
        """File names of the set (the manifest excluded), in the order they were added."""
        return list(self._temps)

    def discard(self) -> None:
        """Remove every temporary file not committed."""
        for tmp in self._temps.values():
            _unlink(tmp)
        self._temps = {}

    def listing(self) -> list[dict]:
        """``name``, ``bytes``, ``sha256`` of every file written so far."""
        out = []
        for name, tmp in self._temps.items():
            n, h = _sha256(tmp)
            out.append({"name": name, "bytes": n, "sha256": h})
        return out

    def commit(self, document: dict) -> Path:
        """Write ``document`` (which should list :meth:`listing` in ``outputs.files``) as the
        manifest and commit the set (protocol above). Returns the manifest's path.

        Raises
        ------
        InputError
            A file cannot be written; the previous set then stays (a rename failing inside
            the commit, which a full disk cannot cause, would leave no manifest).
        """
        target = self.folder / self.manifest
        try:
            text = json.dumps(document, indent=2, allow_nan=False) + "\n"
            with signals_deferred():
                tmp_manifest = self._temps[self.manifest] = temp_path(self.folder, ".json")
            tmp_manifest.write_text(text, encoding="utf-8")
            for tmp in self._temps.values():
                _publishable(tmp)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", target) from None
        new = set(self._temps)
        with signals_deferred(), _folder_lock(self.folder):
            old_manifests = [self.manifest, *self.previous]
            stale = [n for m in old_manifests for n in listed_files(self.folder / m)
                     if n not in new and self.owned(n) and os.sep not in n]
            try:
                _unlink(target)  # from here until the rename below the input has no manifest
                for name, tmp in self._temps.items():
                    if name != self.manifest:
                        os.replace(tmp, self.folder / name)
                os.replace(tmp_manifest, target)  # the commit
            except OSError as exc:
                raise InputError(f"cannot write: {exc.strerror or exc}", target) from None
            self._temps = {}
            self.committed = True
            for m in self.previous:
                _unlink(self.folder / m)
            for name in stale:
                _unlink(self.folder / name)
        return target
