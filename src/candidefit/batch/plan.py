"""The plan of a batch: its inputs expanded into work units (:mod:`candidefit.batch.units`; which
input becomes which units: docs/batch.md). An input that cannot be planned is a
:class:`~candidefit.batch.units.FailedInput` unit: one error row, the run goes on."""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable, Iterable, Sequence
from itertools import groupby
from pathlib import Path

from candidefit.batch.dataset import LOCK, MANIFEST, OVERLAYS
from candidefit.batch.units import (
    FailedInput,
    LandmarkFile,
    MuctChunk,
    PhotoChunk,
    SkippedRows,
    VideoFile,
    VideoRange,
    WorkUnit,
    frames_of,
)
from candidefit.batch.work import BatchConfig
from candidefit.errors import InputError
from candidefit.photo.imaging import IMAGE_SUFFIXES, VIDEO_SUFFIXES, is_image_name, is_video_name, skipped_files_line
from candidefit.util.files import check_regular_file, unique_inputs

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "LANDMARK_SUFFIXES", "input_slug", "plan_units", "PHOTOS_PER_CHUNK",
           "keep_whole_videos", "keep_photo_chunks", "folder_inputs"]

LANDMARK_SUFFIXES = (".pts", ".json")
#: Photos per unit of a folder (a photo takes about 0.3-1 s to detect: chunks of this many keep
#: the Dask overhead per task, a few ms, negligible); fewer in a folder of under 128 photos, so that
#: its photos are spread over the workers (a folder of 4 photos is 4 units).
PHOTOS_PER_CHUNK = 8


def input_slug(source: str) -> str:
    """The partition name of an input: its file name (safe characters, 60 at most) and a hash of its path."""
    absolute = os.fsencode(os.path.abspath(source))
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(source).name or "input")[:60].lstrip("._") or "input"
    return f"{name}-{hashlib.sha1(absolute).hexdigest()[:8]}"


def _folder_files(folder: Path, out: str) -> tuple[list[str], list[str], list[str]]:
    """The photos, videos and other files under ``folder`` (sorted; hidden ones and ``out`` left out)."""
    from candidefit.photo.outputs import is_output_image

    photos: list[str] = []
    videos: list[str] = []
    others: list[str] = []
    skip = os.path.realpath(out)
    for root, dirs, files in os.walk(folder):
        ours = _dataset_entry if os.path.realpath(root) == skip else (lambda name: False)  # -o the folder itself
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not ours(d)
                         and os.path.realpath(os.path.join(root, d)) != skip)
        for name in sorted(files):
            if name.startswith(".") or ours(name):
                continue
            path = os.path.join(root, name)
            photo = is_image_name(name) and not is_output_image(name)
            (photos if photo else videos if is_video_name(name) else others).append(path)
    return photos, videos, [os.path.relpath(p, folder) for p in others]


def _dataset_entry(name: str) -> bool:
    """Whether ``name`` in a batch's output folder is one of the dataset's own entries."""
    return name in (MANIFEST, LOCK, OVERLAYS) or name.startswith("input=")


def _photo_beside(path: Path) -> str | None:
    for suffix in IMAGE_SUFFIXES:
        for s in (suffix, suffix.upper()):
            p = path.with_suffix(s)
            if p.is_file():
                return str(p)
    return None


def _muct_units(source: str, config: BatchConfig, warn: Callable[[str], None]) -> list[WorkUnit]:
    import numpy as np

    from candidefit.evaluation.muct_data import read_muct

    notes: list[str] = []
    data = read_muct(source, warn=notes.append)
    skipped = {str(r) for r in data.skipped}  # reported by their error rows, not also warned about
    for note in notes:
        if note not in skipped:
            warn(note)
    slug = input_slug(source)
    out: list[WorkUnit] = []
    for c, (faces, persons) in enumerate(_muct_chunks(data.faces, config.chunk_size, config.group is not None)):
        out.append(MuctChunk(slug, source, c, names=tuple(f.name for f in faces), lines=tuple(f.line for f in faces),
                             landmarks=np.stack([f.landmarks for f in faces]), image_size=faces[0].image_size,
                             persons=persons))
    if data.skipped:
        out.append(SkippedRows(slug, source, len(out), skipped=tuple((r.line, r.name, r.reason) for r in data.skipped)))
    return out


def muct_person(name: str) -> str | None:
    """The person a MUCT face shows, for ``group="subject"``: its subject, a mirrored copy apart
    (mirroring flips the shape's asymmetric unit), as its name begins; None for another name.

    >>> muct_person("i012sc-mg"), muct_person("ir012qa-fn"), muct_person("face.jpg")
    ('i012', 'ir012', None)
    """
    from candidefit.evaluation.muct_data import parse_muct_name

    info = parse_muct_name(name)
    return None if info is None else f"{'ir' if info.mirrored else 'i'}{info.subject:03d}"


def _muct_chunks(faces: Sequence, n: int, grouped: bool) -> list[tuple[list, tuple]]:
    """The faces in chunks of ``n`` and, ``grouped``, each face's person (a person's faces in one chunk)."""
    if not grouped:
        return [(list(faces[k:k + n]), ()) for k in range(0, len(faces), n)]
    by_person: dict = {}
    for k, f in enumerate(faces):
        by_person.setdefault(muct_person(f.name) or k, []).append(f)  # an unnamed face alone
    chunks: list[tuple[list, tuple]] = []
    for key, group in by_person.items():
        if not chunks or len(chunks[-1][0]) >= n:
            chunks.append(([], ()))
        chunks[-1] = (chunks[-1][0] + group, chunks[-1][1] + (key if isinstance(key, str) else None,) * len(group))
    return chunks


def _video_units(source: str, config: BatchConfig) -> list[WorkUnit]:
    """A video's units: ranges of ``config.video_chunk`` frames, the last one to the end."""
    slug, n, size = input_slug(source), frames_of(Path(source)), config.video_chunk
    count = max(1, n // size)
    return [VideoRange(slug, source, c, every=config.every, frames=n, start=c * size,
                       stop=(c + 1) * size if c < count - 1 else None) for c in range(count)]


def keep_whole_videos(units: list[WorkUnit], previous_units: Iterable[dict]) -> list[WorkUnit]:
    """``units`` with each video an earlier run planned as one :class:`VideoFile` planned so again."""
    whole = {e.get("key") for e in previous_units if e.get("kind") == VideoFile.__name__}
    out: list[WorkUnit] = []
    for u in units:
        if not (isinstance(u, VideoRange) and u.input_key(0) in whole):
            out.append(u)
        elif u.chunk == 0:
            out.append(VideoFile(u.input, u.source, 0, every=u.every, frames=u.frames))
    return out


def keep_photo_chunks(units: list[WorkUnit], previous_units: Iterable[dict]) -> list[WorkUnit]:
    """``units`` with each folder's photos chunked as ``previous_units`` did (no photo fitted twice)."""
    first = {e.get("key"): int(e.get("items") or 0) for e in previous_units if e.get("kind") == PhotoChunk.__name__}
    out: list[WorkUnit] = []
    for (photos, _), run in groupby(units, key=lambda u: (isinstance(u, PhotoChunk), u.input)):  # a folder's chunks
        same = list(run)
        n_old = first.get(same[0].input_key(0), 0) if photos else 0
        if n_old <= 0:
            out += same
            continue
        files = [f for w in same if isinstance(w, PhotoChunk) for f in w.files]
        names = tuple(n for w in same if isinstance(w, PhotoChunk) for n in w.names)
        out += [PhotoChunk(same[0].input, same[0].source, c, files=tuple(files[j:j + n_old]), names=names[j:j + n_old])
                for c, j in enumerate(range(0, len(files), n_old))]
    return out


#: Says a photo's overlay renaming: ``(the file, the warning line)``.
OverlayNote = Callable[[str, str], None]


def _overlay_names(photos: list[str], note: OverlayNote | None) -> tuple[str, ...]:
    """The distinct overlay set names of a folder's photos (as ``fit``'s), each change said by ``note``."""
    from candidefit.photo.outputs import output_names

    names = output_names([Path(p).stem for p in photos])
    for p, (_, change) in zip(photos, names, strict=True):
        if change is not None and note is not None:
            note(p, f"{p}: overlay {change}")
    return tuple(name for name, _ in names)


def _landmark_unit(source: str, slug: str, config: BatchConfig, note: OverlayNote | None) -> LandmarkFile:
    """The unit of a landmark file, checked here (readable; a photo beside it or ``image_size``), its
    overlay set named as ``fit`` names it."""
    from candidefit.io.landmarks import read_landmarks

    read_landmarks(source)
    image = _photo_beside(Path(source))
    if image is None and config.image_size is None:
        raise InputError("no photo of the same name beside the landmark file, and no image size given "
                         "(image_size)", source)
    name = _overlay_names([source], note if image is not None else None)[0]
    return LandmarkFile(slug, source, 0, image=image, image_size=config.image_size, scheme=config.scheme, name=name)


def _one_input(source: str, config: BatchConfig, warn: Callable[[str], None],
               note: OverlayNote | None) -> list[WorkUnit]:
    """The units of one input argument (``note``: its overlay renamings, None without overlays)."""
    path = Path(source)
    slug = input_slug(source)
    suffix = path.suffix.lower()
    if path.is_dir():
        photos, videos, others = _folder_files(path, config.out)
        if not photos and not videos:
            raise InputError("no photo or video in the folder (or below it)", source)
        skipped = skipped_files_line(source, others, "not a photo or video by its extension, or candidefit's "
                                     "NAME_overlay.png")
        if skipped is not None:
            warn(skipped)
        names = _overlay_names(photos, note)
        n = min(PHOTOS_PER_CHUNK, max(1, len(photos) // 16))  # a small folder: a photo per unit, spread
        units: list[WorkUnit] = [PhotoChunk(slug, source, c, files=tuple(photos[k:k + n]), names=names[k:k + n])
                                 for c, k in enumerate(range(0, len(photos), n))]
        for v in videos:  # a bad video is its own failed unit: the folder's other members are fitted
            try:
                units += _video_units(v, config)
            except InputError as exc:
                units.append(FailedInput(input_slug(v), v, 0, message=str(exc)))
        return units
    if not path.exists():
        raise InputError("no such file or folder", source)
    check_regular_file(path, None, "input")  # a FIFO, a device: refused here, never opened
    if suffix == ".csv":
        return _muct_units(source, config, warn)
    if suffix in LANDMARK_SUFFIXES:
        return [_landmark_unit(source, slug, config, note)]
    if suffix in VIDEO_SUFFIXES:
        return _video_units(source, config)
    if suffix in IMAGE_SUFFIXES:
        names = _overlay_names([source], note)
        return [PhotoChunk(slug, source, 0, files=(source,), names=names)]
    raise InputError("not a photo, video, landmark file (.pts, .json) or MUCT table (.csv) by its extension "
                     f"({', '.join(IMAGE_SUFFIXES + VIDEO_SUFFIXES)})", source)


def _inside(path: str, folder: str) -> bool:
    """Whether the real path ``path`` is below the real folder ``folder`` along a path its walk
    (:func:`_folder_files`) takes: no hidden part."""
    rel = os.path.relpath(path, folder)
    return rel != "." and not rel.startswith("..") and not any(part.startswith(".") for part in Path(rel).parts)


def _folder_holding(source: str, folders: list[str]) -> str | None:
    """The folder input (real path) whose walk (:func:`_folder_files`) lists the photo, video or
    folder ``source`` too, or None."""
    if not folders:
        return None
    from candidefit.photo.outputs import is_output_image  # as _folder_files: only with a folder input

    name = os.path.basename(source)
    if not (os.path.isdir(source) or is_video_name(name) or is_image_name(name) and not is_output_image(name)):
        return None
    real = os.path.realpath(source)
    return next((folder for folder in folders if _inside(real, folder)), None)


def folder_inputs(sources: Iterable) -> list[str]:
    """The folder inputs among ``sources`` that no other folder input holds (``DIR DIR/sub``: ``DIR``),
    as given, once each."""
    folders = [os.fspath(f) for f in unique_inputs(sources) if os.path.isdir(f)]
    real = [os.path.realpath(f) for f in folders]
    return [f for f, r in zip(folders, real, strict=True) if not any(_inside(r, other) for other in real)]


def plan_units(inputs: Iterable, config: BatchConfig, warn: Callable[[str], None],
               overlay_note: OverlayNote | None = None) -> list[WorkUnit]:
    """Every unit of ``inputs``, in input order, each partition once (``warn``: the problems no error
    row records; ``overlay_note(file, line)``: with ``config.overlays``, each overlay set renamed,
    default said by ``warn``); an input given twice is planned once (:func:`unique_inputs`; the
    caller says it: :func:`~candidefit.util.files.repeated_inputs`); InputError when none is given."""
    sources = unique_inputs(inputs)
    if not sources:
        raise InputError("no input given (photos, videos, folders, landmark files or MUCT tables)", param="inputs")
    note = (overlay_note or (lambda _file, line: warn(line))) if config.overlays else None
    units: list[WorkUnit] = []
    seen: set[str] = set()
    folders = [os.path.realpath(f) for f in folder_inputs(sources)]
    for source in sources:
        folder = _folder_holding(source, folders)
        if folder is not None:
            what = "a folder inside" if os.path.isdir(source) else "also in"  # DIR DIR/sub: its files once
            warn(f"{source}: {what} the folder input {folder}; fitted once, as the folder's")
            continue
        try:
            planned = _one_input(source, config, warn, note)
        except InputError as exc:  # reported by the unit's error row (once), not warned about
            planned = [FailedInput(input_slug(source), source, 0, message=str(exc))]
        for u in planned:
            if u.key not in seen:
                seen.add(u.key)
                units.append(u)
    return units
