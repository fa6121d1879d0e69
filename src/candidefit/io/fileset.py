"""The commit protocol of a result's files: :class:`FileSet` writes them beside each other and
commits them together, its JSON manifest last."""

from __future__ import annotations

import hashlib
import json
import os
import stat
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Literal

from candidefit.errors import InputError
from candidefit.util.atomic import _publishable, _unlink, cannot_write, stale_temp_files, temp_path
from candidefit.util.signals import signals_deferred

__all__ = ["FileSet", "check_not_input", "finish_killed_commits", "listed_files", "manifest_digest",
           "manifest_edited"]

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
        with suppress(OSError):  # a file system without flock: commit unlocked
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _sha256(path: Path) -> tuple[int, str]:
    with open(path, "rb") as f:
        return os.fstat(f.fileno()).st_size, hashlib.file_digest(f, "sha256").hexdigest()


def listed_files(manifest: str | Path, marks: Iterable[str] = ("candidefit_version",)) -> dict[str, str | None] | None:
    """The files a JSON manifest written by :class:`FileSet` lists (``outputs.files[*]``: name -> the
    ``sha256`` recorded, None if none); None for a missing file or one that is not such a manifest
    (without the keys ``marks``)."""
    doc = _manifest_doc(manifest)
    if doc is None or _missing_marks(doc, marks):
        return None
    return _listing(doc)


def _listing(doc: dict) -> dict[str, str | None]:
    return {f["name"]: f["sha256"] if isinstance(f.get("sha256"), str) else None
            for f in doc["outputs"]["files"] if isinstance(f, dict) and isinstance(f.get("name"), str)}


def _manifest_doc(path: str | Path) -> dict | None:
    """The JSON object of ``path`` if it has an ``outputs.files`` list (None: missing, or no such object)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        return doc if isinstance(doc["outputs"]["files"], list) else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _missing_marks(doc: dict, marks: Iterable[str]) -> list[str]:
    return [k for k in marks if not isinstance(doc.get(k), str)]


def manifest_digest(doc: dict) -> str:
    """The sha256 of a manifest's content without ``outputs.manifest_sha256``: its keys sorted, every
    number a float (``0`` and ``0.0`` alike, as ``jq`` rewrites them); ValueError for NaN or inf."""
    outputs = {k: v for k, v in doc["outputs"].items() if k != "manifest_sha256"}
    content = json.loads(json.dumps({**doc, "outputs": outputs}), parse_int=float)
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def manifest_edited(doc: dict) -> bool:
    """Whether a manifest was changed since :meth:`FileSet.commit` wrote it (False: no digest recorded;
    True: a NaN or inf, which no commit writes)."""
    recorded = doc["outputs"].get("manifest_sha256")
    try:
        return isinstance(recorded, str) and recorded != manifest_digest(doc)
    except ValueError:
        return True


def _changed(path: Path, sha256: str | None, missing: bool = False) -> bool:
    """Whether the regular file ``path`` no longer has the ``sha256`` recorded (None: not recorded);
    ``missing`` for a missing file or one not regular."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return missing
        return sha256 is not None and _sha256(path)[1] != sha256
    except OSError:
        return missing


def check_not_input(output: str | Path, inputs: Mapping[str, str | Path | None]) -> None:
    """InputError (``param``: the input's parameter) when ``output`` is the same file as one of
    ``inputs`` (parameter name -> path; None: not given): writing it would replace the input."""
    for param, given in inputs.items():
        with suppress(OSError):
            if given is not None and os.path.samefile(output, given):
                raise InputError(f"the output would replace the input {given}: write the output elsewhere",
                                 output, param=param)


def finish_killed_commits(folder: str | Path) -> list[str]:
    """Finish the commits that a run killed inside :meth:`FileSet.commit` left half done (SIGKILL
    between its renames: the manifest is missing, some files are still under the killed process's
    temporary names): a killed run's manifest whose own name (``outputs.manifest``) is missing and
    whose every listed file is in place or under such a name with the listed ``sha256`` is renamed
    in with them, the newest first (roll forward). Run before the killed run's temporary files are
    removed; the names of the manifests put in place."""
    folder = Path(folder)
    finished: list[str] = []
    if not any(t.suffix == ".json" for t in stale_temp_files(folder)):
        return finished  # nothing a killed commit left (every run's start): no lock taken
    with _folder_lock(folder), signals_deferred(), suppress(OSError):  # (a file gone meanwhile: left as is)
        temps = stale_temp_files(folder)
        pending = [(t.stat().st_mtime_ns, t, doc) for t in temps
                   if t.suffix == ".json" and (doc := _manifest_doc(t)) is not None
                   and isinstance(doc["outputs"].get("manifest"), str)]
        by_sha = {_sha256(t)[1]: t for t in temps if pending and t.is_file() and not t.is_symlink()}
        for _, tmp, doc in sorted(pending, key=lambda p: p[0], reverse=True):
            name = doc["outputs"]["manifest"]
            if os.sep in name or os.path.lexists(folder / name) or not tmp.exists():
                continue
            need = {n: h for n, h in _listing(doc).items() if _changed(folder / n, h, missing=True)}
            moves = {n: src for n, h in need.items() if (src := by_sha.get(h or "")) and os.sep not in n}
            if len(moves) < len(need):
                continue  # a file lost: not this manifest's set
            for n, src in moves.items():
                os.replace(src, folder / n)
            os.replace(tmp, folder / name)
            finished.append(name)
    return finished


class FileSet:
    """The files of one result, written under temporary names ``.candidefit-tmp-PID-*`` in ``folder``
    and committed together (docs/guide.md): under a ``flock`` of the folder with SIGINT/SIGTERM
    held back, the files are renamed onto their names, then the JSON ``manifest`` (the commit
    point), then the stale files of the previous manifest(s) (``previous`` too; only names
    ``owned(name)`` allows) are removed. A manifest's listed files therefore exist and are complete;
    a failed run leaves the previous set as it was. A context manager: what is not committed is
    removed on leaving.

    A set never replaces one of ``inputs`` (parameter name -> path) nor a file candidefit did not
    write or that changed since (:meth:`check`): InputError, raised for the manifests when the set
    is made, for each file when it is started and for the stale files at the commit. A manifest is
    a JSON object with the keys ``marks`` (strings) and ``outputs.files``."""

    def __init__(self, folder: str | Path, manifest: str, owned: Callable[[str], bool] | None = None,
                 previous: Iterable[str] = (), inputs: Mapping[str, str | Path | None] | None = None,
                 marks: tuple[str, ...] = ("candidefit_version",)):
        self.folder = Path(folder)
        self.manifest = manifest
        self.owned = owned or (lambda name: True)
        self.previous = tuple(previous)
        self.inputs = dict(inputs or {})
        self.marks = marks
        self._temps: dict[str, Path] = {}
        self.committed = False
        for name in (manifest, *self.previous):
            self.check(name)

    def check(self, name: str, listed: dict[str, str | None] | None = None) -> None:
        """InputError when the file ``name`` exists and the set may not replace it: it is one of the
        inputs, or not written by candidefit (a manifest that is none, a file no manifest of the set
        lists), or changed since (its bytes are not the ``sha256`` listed)."""
        path = self.folder / name
        if not os.path.lexists(path):
            return
        check_not_input(path, self.inputs)
        if name in (self.manifest, *self.previous):
            doc = _manifest_doc(path)
            if doc is not None and (missing := _missing_marks(doc, self.marks)):
                raise InputError(f"a manifest without {' and '.join(missing)} (an earlier release's, or made by "
                                 f"hand), and the output would replace it: remove it{self._its_files(doc)} or "
                                 "write the output elsewhere", path)
            if doc is not None and manifest_edited(doc):
                raise InputError(f"changed since candidefit wrote it, and the output would replace it: remove "
                                 f"it{self._its_files(doc)} or write the output elsewhere", path)
            ours = doc is not None
        else:
            listed = self._listed() if listed is None else listed
            ours = name in listed
            if ours and _changed(path, listed[name]):
                raise InputError("changed since candidefit wrote it, and the output would replace it: remove it or "
                                 "write the output elsewhere", path)
        if not ours:
            raise InputError("not written by candidefit, and the output would replace it: remove it or write the "
                             "output elsewhere", path)

    def _its_files(self, doc: dict) -> str:
        """`` and the files it lists (a, b)``: those of a manifest ``doc`` that are in the folder."""
        names = [n for n in _listing(doc) if os.sep not in n and os.path.lexists(self.folder / n)]
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        return f" and the files it lists ({shown})" if names else ""

    def _listed(self) -> dict[str, str | None]:
        """The names the set's manifests (its own and the ``previous``) list, with their ``sha256``."""
        return {n: h for m in (self.manifest, *self.previous)
                for n, h in (listed_files(self.folder / m, self.marks) or {}).items()}

    def check_owned(self) -> None:
        """:meth:`check` every file of the folder the set owns (before the work that writes them; the
        manifests read once)."""
        listed = self._listed()
        with suppress(OSError), os.scandir(self.folder) as entries:
            for entry in entries:
                if self.owned(entry.name):
                    self.check(entry.name, listed)

    def __enter__(self) -> FileSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        self.discard()
        return False

    def temp(self, name: str) -> Path:
        """A new temporary file in the folder that the commit will rename to ``name``."""
        if name in self._temps or name == self.manifest or os.sep in name:
            raise ValueError(f"file set already has {name!r} (or it is the manifest)")
        self.check(name)
        try:
            with signals_deferred():  # no signal between creating the file and recording it
                self._temps[name] = temp_path(self.folder, Path(name).suffix)
        except OSError as exc:
            raise InputError(f"cannot write into output folder: {exc.strerror or exc}", self.folder) from None
        return self._temps[name]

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
        """Write ``document`` (listing :meth:`listing` in ``outputs.files``) as the manifest, with its own
        digest ``outputs.manifest_sha256``, and commit the set; the manifest's path. InputError when a
        file cannot be written (the previous set stays)."""
        target = self.folder / self.manifest
        try:
            document["outputs"]["manifest"] = self.manifest  # for finish_killed_commits
            document["outputs"]["manifest_sha256"] = manifest_digest(document)
            text = json.dumps(document, indent=2, allow_nan=False) + "\n"
            with signals_deferred():
                tmp_manifest = self._temps[self.manifest] = temp_path(self.folder, ".json")
            tmp_manifest.write_text(text, encoding="utf-8")
            for tmp in self._temps.values():
                _publishable(tmp)
        except OSError as exc:
            raise cannot_write(target, exc) from None
        new = set(self._temps)
        with _folder_lock(self.folder), signals_deferred():  # the wait for the lock stays interruptible
            listed = self._listed()
            stale = [n for n in listed if n not in new and self.owned(n) and os.sep not in n]
            for name in stale:
                self.check(name, listed)
            backups = self._swap_in()
            self._temps = {}
            self.committed = True
            for path in [*backups.values(), *(self.folder / m for m in self.previous)]:
                _unlink(path)
            for name in stale:
                _unlink(self.folder / name)
        return target

    def _swap_in(self) -> dict[str, Path]:
        """Rename the files onto their names, the manifest first aside and last in (the commit); the
        previous files moved aside (returned by name). On a failure everything is put back and
        InputError names the file that could not be written."""
        order = [self.manifest, *(n for n in self._temps if n != self.manifest)]
        backups: dict[str, Path] = {}
        done: list[str] = []
        name = self.manifest
        try:
            for name in order:  # aside: the old manifest first (the input then has none), then each file
                dest = self.folder / name
                if dest.is_dir() or (dest.exists() and not dest.is_file()):
                    raise IsADirectoryError(21, "Is a directory" if dest.is_dir() else "not a regular file")
                if dest.exists():
                    backups[name] = temp_path(self.folder, dest.suffix)
                    os.replace(dest, backups[name])
            for name in order[1:] + order[:1]:  # in: the files, then the manifest (the commit)
                os.replace(self._temps[name], self.folder / name)
                done.append(name)
        except OSError as exc:
            for put in done:
                _unlink(self.folder / put)
            for old, backup in backups.items():
                os.replace(backup, self.folder / old)
            raise cannot_write(self.folder / name, exc) from None
        return backups
