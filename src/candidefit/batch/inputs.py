"""What each input of a batch was when fitted (size, modification time, SHA-256: whole up to
:data:`FULL_HASH_BYTES`, else the size and first and last MiB), so that resuming a changed input
is refused (docs/batch.md)."""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from candidefit.batch.units import FailedInput, LandmarkChunk, LandmarkFile, PhotoChunk, WorkUnit
from candidefit.errors import InputError

__all__ = ["record_inputs", "check_unchanged", "unit_files", "FULL_HASH_BYTES"]

#: Files up to this size are hashed whole; larger ones by their first and last :data:`_SAMPLE` bytes.
FULL_HASH_BYTES = 16 << 20
_SAMPLE = 1 << 20


def unit_files(unit: WorkUnit) -> tuple[str, ...]:
    """The input files ``unit`` reads."""
    if isinstance(unit, FailedInput):
        return ()
    if isinstance(unit, PhotoChunk):
        return unit.files
    if isinstance(unit, LandmarkFile):
        return (unit.source,) if unit.image is None else (unit.source, unit.image)
    if isinstance(unit, LandmarkChunk):
        return (*unit.files, *(image for image in unit.images if image is not None))
    return (unit.source,)  # a table (its chunks, its skipped rows) or a video (its ranges)


def _hash(path: str, size: int) -> str:
    with open(path, "rb") as f:
        if size <= FULL_HASH_BYTES:
            return hashlib.file_digest(f, "sha256").hexdigest()
        h = hashlib.sha256(f.read(_SAMPLE))
        f.seek(size - _SAMPLE)
        h.update(f.read(_SAMPLE))
        h.update(str(size).encode())
    return h.hexdigest()


def _file_record(path: str, known: dict | None) -> dict[str, Any] | None:
    """``{size, mtime_ns, sha256}`` of ``path`` (``known``'s hash if size and time match; None: unreadable)."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            return None
        if known is not None and (known.get("size"), known.get("mtime_ns")) == (st.st_size, st.st_mtime_ns):
            return dict(known)
        return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": _hash(path, st.st_size)}
    except OSError:
        return None  # unreadable now: the unit's own error row says why


def record_inputs(units: Iterable[WorkUnit], previous: dict | None = None,
                  folders: Iterable[str] = ()) -> dict[str, dict]:
    """The record of each input of ``units`` (``{slug: {"source", "files": {path: record}}}``), a
    folder's listing its videos too; ``previous``'s hashes reused where size and time are unchanged."""
    from candidefit.batch.plan import input_slug

    previous = previous or {}
    given = {input_slug(f): (f, os.path.join(os.path.abspath(f), "")) for f in folders}
    out: dict[str, dict] = {}
    for u in units:
        names = {u.input: u.source}
        names.update({slug: f for slug, (f, inside) in given.items() if os.path.abspath(u.source).startswith(inside)})
        for name, source in names.items():
            entry = out.setdefault(name, {"source": source, "files": {}})
            known = (previous.get(name) or {}).get("files") or {}
            for path in unit_files(u):
                if path not in entry["files"]:
                    entry["files"][path] = _file_record(path, known.get(path))
    return out


def _differences(old: dict, new: dict) -> Iterator[tuple[str, str]]:
    """The files that changed between two records of one input, and how."""
    for path in sorted(set(old) | set(new)):
        a, b = old.get(path), new.get(path)
        if path not in old or path not in new:
            yield path, "added" if path not in old else "removed"
        elif (a is None) != (b is None):
            yield path, "readable now" if a is None else "unreadable now"
        elif a is None or b is None:
            continue
        elif a.get("size") != b.get("size"):
            yield path, f"{a.get('size')} bytes then, {b.get('size')} now"
        elif a.get("sha256") != b.get("sha256"):
            yield path, "modified, its content differs"


def check_unchanged(previous: dict | None, now: dict[str, dict],
                    refitted: Callable[[str], bool] = lambda path: False, retry_failed: bool = True) -> None:
    """Refuse (InputError naming the input and the change) a resume whose inputs changed since
    ``previous`` (the manifest's ``inputs``; None: nothing checked), but a file whose failed units
    are all ``refitted`` with ``retry_failed`` (a file added or removed changes the plan: always
    refused; without ``retry_failed`` the line says it would refit them)."""
    if not isinstance(previous, dict):
        return
    for name, entry in now.items():
        old = previous.get(name)
        if not isinstance(old, dict) or not isinstance(old.get("files"), dict):
            continue
        for path, how in _differences(old["files"], entry["files"]):
            planned = how not in ("added", "removed") and refitted(path)
            if not (planned and retry_failed):
                what = how if path == entry["source"] else f"{path}: {how}"
                retry = "refit them with retry_failed=True (they failed), " if planned else ""
                raise InputError(f"changed since the dataset was made ({what}): its rows there are of the old "
                                 f"input; {retry}start again with resume=False, or use another output folder",
                                 entry["source"])
