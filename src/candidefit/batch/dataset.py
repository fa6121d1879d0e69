"""The dataset on disk (docs/batch.md): Parquet partitions ``OUT/input=SLUG/part-CCCCC.parquet``,
each written atomically (a partition on disk is a unit done), and ``OUT/_manifest.json``; only
the batch's own entries are read, written or removed, and only when they are what a batch makes."""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from candidefit.batch.units import WorkUnit
from candidefit.errors import InputError
from candidefit.io.fileset import finish_killed_commits, listed_files
from candidefit.util.atomic import remove_stale_temp_files, write_file

__all__ = ["MANIFEST", "load_manifest", "write_manifest", "done_keys", "remove_dataset", "read",
           "remove_stale", "check_folder", "check_owned", "locked", "LOCK", "missing_overlays"]

MANIFEST = "_manifest.json"
#: The lock file: held (``flock``) by the run writing the dataset, for the whole run.
LOCK = "_lock"
OVERLAYS = "_overlays"
_FORMAT = "candidefit-batch/1"
#: A partition's key (relative path): one partition folder, one Parquet file, nothing else.
_KEY = re.compile(r"input=[A-Za-z0-9._-]+/part-[0-9]{5}\.parquet")


def _refuse(path: Path, what: str) -> InputError:
    return InputError(f"{what}; a batch dataset holds none: nothing was read through it, written or removed "
                      "(remove it, or use another output folder)", path)


def _check_entry(path: Path, kind: int) -> None:
    """Refuse ``path`` (when it exists) unless it is a ``kind`` (``stat.S_IFREG``/``S_IFDIR``), not a link."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISLNK(mode):
        raise _refuse(path, "is a symbolic link")
    if stat.S_IFMT(mode) != kind:
        raise _refuse(path, f"is not a {'regular file' if kind == stat.S_IFREG else 'folder'}")


def check_folder(out: Path) -> None:
    """Refuse (InputError naming it) an entry of ``out`` a batch does not make (a link, a wrong kind)."""
    out = Path(out)
    for name in (MANIFEST, LOCK):
        _check_entry(out / name, stat.S_IFREG)
    for d in sorted(out.glob("input=*")):
        _check_entry(d, stat.S_IFDIR)
        for f in sorted(d.iterdir()):
            _check_entry(f, stat.S_IFREG)
    _check_entry(out / OVERLAYS, stat.S_IFDIR)
    for root, dirs, files in os.walk(out / OVERLAYS):
        for name in sorted(dirs) + sorted(files):
            if os.path.islink(os.path.join(root, name)):
                raise _refuse(Path(root) / name, "is a symbolic link")


def _open_lock(path: Path) -> tuple[int, bool]:
    """The ``flock``-ed lock file's descriptor and whether this call made it."""
    import fcntl

    for _ in range(10):
        made = not os.path.lexists(path)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise InputError(f"cannot make the dataset's lock file: {exc.strerror or exc}", path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            who = f" (process {holder})" if holder.isdigit() else ""
            raise InputError(f"another candidefit batch{who} is writing this dataset; wait for it to end, or use "
                             "another output folder", path.parent) from None
        try:
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, made
        os.close(fd)
    raise InputError("cannot take the dataset's lock (its file keeps being replaced)", path)


@contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold the dataset's lock ``OUT/_lock`` while inside (one run at a time; ``out`` made if
    missing); a run that fails before writing a partition removes the lock file and the
    manifest it made. InputError when another run holds it (naming its process)."""
    out = Path(out)
    path = out / LOCK
    _check_entry(path, stat.S_IFREG)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot make the folder: {exc.strerror or exc}", out) from None
    fd, made = _open_lock(path)
    manifest_made = not os.path.lexists(out / MANIFEST)
    before = set(_partitions(out))
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    except BaseException:
        if not set(_partitions(out)) - before:  # no partition written by this run
            for p, mine in ((out / MANIFEST, manifest_made), (path, made)):
                if mine:
                    p.unlink(missing_ok=True)
        raise
    finally:
        os.close(fd)  # releases the lock


def load_manifest(out: Path) -> dict | None:
    """The manifest of ``out`` (None: none); InputError for one that names anything but its partitions."""
    path = Path(out) / MANIFEST
    _check_entry(path, stat.S_IFREG)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the batch manifest: {exc}", path) from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise InputError(f"not a candidefit batch manifest (format {_FORMAT!r} expected)", path)
    if not isinstance(data.get("units"), list):
        raise InputError("not a candidefit batch manifest (no list of units)", path)
    for k, e in enumerate(data["units"]):  # each names a partition of this folder
        key = e.get("key") if isinstance(e, dict) else None
        if not (isinstance(key, str) and _KEY.fullmatch(key)):
            raise InputError(f"unit {k}: {key!r} is not a partition of this dataset (input=NAME/part-NNNNN.parquet)",
                             path)
        items = e.get("items")
        if not (isinstance(items, int) and not isinstance(items, bool) and items >= 0):
            raise InputError(f"unit {k}: items {items!r} is not a count", path)
    if _edited_manifest(data):
        raise InputError("changed since candidefit wrote it (its content is not its outputs.manifest_sha256): "
                         "nothing was read, written or removed; put it back as it was, or use another output folder",
                         path)
    return data


def _edited_manifest(data: dict) -> bool:
    """Whether a manifest was changed since :func:`write_manifest` wrote it (the output sets' digest,
    :mod:`candidefit.io.fileset`); False for one without ``outputs`` (an earlier release's)."""
    from candidefit.io.fileset import manifest_edited

    outputs = data.get("outputs")
    return outputs is not None and (not isinstance(outputs, dict) or manifest_edited(data))


def write_manifest(out: Path, fingerprint: str, settings: dict, units: Iterable[WorkUnit],
                   previous: dict | None, inputs: dict | None = None) -> dict:
    """Write the manifest of ``units`` and ``inputs``, keeping the units of ``previous`` this plan lacks,
    with its own digest ``outputs.manifest_sha256`` (as an output set's: :mod:`candidefit.io.fileset`)."""
    from candidefit._version import __version__
    from candidefit.io.fileset import manifest_digest

    entries = [{"key": u.key, "source": u.source, "kind": type(u).__name__, "items": u.n_items} for u in units]
    keys = {e["key"] for e in entries}
    records = dict(inputs or {})
    if previous is not None:
        entries += [e for e in previous.get("units", []) if e.get("key") not in keys]
        old = previous.get("inputs")
        records = {**(old if isinstance(old, dict) else {}), **records}
    m: dict[str, Any] = {"format": _FORMAT, "fingerprint": fingerprint, "settings": settings, "units": entries,
                         "inputs": records, "version": __version__, "outputs": {}}
    m["outputs"]["manifest_sha256"] = manifest_digest(m)
    write_file(Path(out) / MANIFEST, json.dumps(m, indent=1) + "\n")
    return m


def _partitions(out: Path) -> list[Path]:
    return sorted(Path(out).glob("input=*/part-*.parquet"))


def done_keys(out: Path) -> set[str]:
    """The partitions on disk (relative keys ``input=SLUG/part-CCCCC.parquet``)."""
    return {p.relative_to(out).as_posix() for p in _partitions(out)}


def remove_stale(out: Path) -> None:
    """Remove the temporary files of killed runs in ``out``, its partitions and its overlay folders
    (whose half-done commits are finished first)."""
    remove_stale_temp_files(out)
    for d in Path(out).glob("input=*"):
        remove_stale_temp_files(d)
    for d in Path(out).glob(f"{OVERLAYS}/*"):
        finish_killed_commits(d)
        remove_stale_temp_files(d)


def _inputs(manifest: dict | None) -> set[str]:
    """The partition folders' names (``SLUG`` of ``input=SLUG``) of the units ``manifest`` lists."""
    return {e["key"].split("/")[0].removeprefix("input=") for e in (manifest or {}).get("units", [])}


def check_owned(out: Path, manifest: dict | None) -> None:
    """Refuse (InputError naming it) an ``input=*`` or ``_overlays/*`` entry no unit of ``manifest`` names."""
    out = Path(out)
    mine = _inputs(manifest)
    why = f"no unit of its {MANIFEST} names it" if manifest is not None else f"the folder has no {MANIFEST}"
    found = [d for d in out.glob("input=*") if d.name.removeprefix("input=") not in mine]
    if (out / OVERLAYS).is_dir():
        found += [d for d in (out / OVERLAYS).iterdir() if d.name not in mine]
    if found:
        raise InputError(f"is not this batch's ({why}); a batch touches only its own entries: nothing was read, "
                         "written or removed (move it, or use another output folder)", min(found))


def remove_dataset(out: Path, manifest: dict | None) -> None:
    """Remove the partitions and overlays of the units ``manifest`` lists, then the manifest."""
    if manifest is None:
        return
    out = Path(out)
    overlays = [f for name in _inputs(manifest) for f in _overlay_sets(out / OVERLAYS / name)]  # checked first
    for e in manifest.get("units", []):
        (out / e["key"]).unlink(missing_ok=True)
    for f in overlays:
        f.unlink(missing_ok=True)
    for name in _inputs(manifest):
        for folder in (out / f"input={name}", out / OVERLAYS / name, out / OVERLAYS):
            remove_stale_temp_files(folder)
            with suppress(OSError):  # a folder still holding a file (the user's) stays
                folder.rmdir()
    (out / MANIFEST).unlink(missing_ok=True)


def _overlay_sets(folder: Path) -> list[Path]:
    """The files of the output sets in an overlay ``folder``; InputError for one edited since it was written."""
    from candidefit.io.fileset import FileSet

    files = []
    for m in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        fs = FileSet(folder, m.name)  # refuses a JSON that is not candidefit's
        listed = listed_files(m) or {}
        for name in listed:
            fs.check(name, listed)  # refuses a file edited since
            files.append(folder / name)
        files.append(m)
    return files


def missing_overlays(out: Path, unit: WorkUnit) -> list[str]:
    """The files of the overlay sets the rows of ``unit``'s partition name (``NAME_overlay.png``, its
    ``NAME.json`` and the files that lists) that are gone from ``out`` (paths relative to it);
    InputError for a set whose ``NAME.json`` is gone and other files are not (no run may replace them)."""
    import pyarrow.parquet as pq

    path, folder = Path(out) / unit.key, f"{OVERLAYS}/{unit.input}"
    if "overlay" not in pq.read_schema(path).names:  # a partition of an earlier release
        return []
    drawn = [p for p in pq.read_table(path, columns=["overlay"]).column("overlay").to_pylist() if p]
    missing: list[str] = []
    for png in dict.fromkeys(p for p in drawn if Path(p).parent.as_posix() == folder):  # only its own folder
        stem = Path(png).name.removesuffix("_overlay.png")
        listed = listed_files(Path(out) / folder / f"{stem}.json")
        if listed is None:
            _check_orphans(Path(out) / folder, stem)
        missing += [f"{folder}/{n}" for n in dict.fromkeys([f"{stem}.json", Path(png).name, *(listed or {})])
                    if os.sep not in n and not os.path.lexists(Path(out) / folder / n)]
    return missing


def _check_orphans(folder: Path, stem: str) -> None:
    """InputError when files of the overlay set ``stem`` remain in ``folder`` without its ``stem.json``:
    no manifest lists them, so a redraw may not replace them."""
    mine = re.compile(rf"{re.escape(stem)}_(overlay\.png|face[0-9]+\.[a-z.]+)")
    left = sorted(p.name for p in (folder.iterdir() if folder.is_dir() else ()) if mine.fullmatch(p.name))
    if left:
        raise InputError(f"missing, so the files of its overlay set ({', '.join(left[:3])}"
                         f"{', ...' if len(left) > 3 else ''}) are not known to be candidefit's and a redraw would not "
                         "replace them: remove them to have the set redrawn, or resume with overlays=False",
                         folder / f"{stem}.json")


def read(out) -> Any:
    """The dataset of a batch as one pandas DataFrame: one row per face (per frame of a video; a
    failure is a row with ``error``), the columns of :func:`candidefit.batch.work.columns` and
    ``input`` (the booleans and integers as pandas' nullable ``boolean`` and ``Int32``/``Int64``:
    null on a failure's row), in input order (the manifest's), a table's rows by ``line`` (its malformed rows too),
    else by unit and ``row``. InputError when ``out`` holds no batch or entries a batch does not make."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    out = Path(out)
    check_folder(out)
    manifest = load_manifest(out)
    if manifest is None:
        raise InputError(f"no batch dataset here (no {MANIFEST})", out, param="out")
    check_owned(out, manifest)
    order = {e["key"]: k for k, e in enumerate(manifest["units"])}
    files = [str(p) for p in _partitions(out) if p.relative_to(out).as_posix() in order]
    if not files:
        return pd.DataFrame()
    dataset = ds.dataset(files, format="parquet", partitioning="hive", partition_base_dir=str(out))
    # every file's columns (a partition of an earlier release lacks the newer ones: NaN there)
    schema = pa.unify_schemas([dataset.schema, *(pq.read_schema(f) for f in files)])
    nullable = {pa.bool_(): pd.BooleanDtype(), pa.int32(): pd.Int32Dtype(), pa.int64(): pd.Int64Dtype()}
    df = ds.dataset(files, schema=schema, format="parquet", partitioning="hive",  # one dtype with or without nulls
                    partition_base_dir=str(out)).to_table().to_pandas(types_mapper=nullable.get)
    df["input"] = df["input"].astype(str)
    df["warnings"] = df["warnings"].fillna("")  # older datasets wrote null for none, as rows without a result
    df["overlay"] = df["overlay"].fillna("")  # a partition of an earlier release has no overlay column
    unit = [order[f"input={i}/part-{c:05d}.parquet"] for i, c in zip(df["input"], df["chunk"], strict=True)]
    df.insert(0, "_unit", unit)
    df.insert(0, "_input", df.groupby("input")["_unit"].transform("min"))  # a table's skipped rows: by line
    df = df.sort_values(["_input", "line", "_unit", "row"], kind="stable", na_position="last")
    return df.drop(columns=["_input", "_unit"]).reset_index(drop=True)
