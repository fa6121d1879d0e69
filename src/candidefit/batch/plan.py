"""The plan of a batch: its inputs expanded into work units (:mod:`candidefit.batch.units`; which
input becomes which units: docs/batch.md). An input that cannot be planned is a
:class:`~candidefit.batch.units.FailedInput` unit: one error row, the run goes on."""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from itertools import groupby
from pathlib import Path

from candidefit.batch.dataset import LOCK, MANIFEST, OVERLAYS
from candidefit.batch.units import (
    FailedInput,
    LandmarkChunk,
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
from candidefit.util.words import counted

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "LANDMARK_SUFFIXES", "input_slug", "plan_units", "PHOTOS_PER_CHUNK",
           "LANDMARKS_PER_CHUNK", "landmarks_slug", "keep_whole_videos", "keep_file_chunks", "folder_inputs"]

LANDMARK_SUFFIXES = (".pts", ".json")
#: Photos per unit of a folder (a photo takes about 0.3-1 s to detect: chunks of this many keep
#: the Dask overhead per task, a few ms, negligible); fewer in a folder of under 128 photos, so that
#: its photos are spread over the workers (a folder of 4 photos is 4 units).
PHOTOS_PER_CHUNK = 8
#: Landmark files per unit (a file fits in a few ms: 250, as a MUCT table's ``chunk_size``, make the
#: task and partition overhead per file small); fewer, as for photos, below 4,000 files.
LANDMARKS_PER_CHUNK = 250


def _per_unit(n_files: int, most: int) -> int:
    """Files per unit of ``n_files``: ``most``, or fewer so that a small input makes 16 units (spread
    over the workers)."""
    return min(most, max(1, n_files // 16))


def _is_landmark_name(name: str) -> bool:
    return Path(name).suffix.lower() in LANDMARK_SUFFIXES


def landmarks_slug(folder: str) -> str:
    """The partition name of the landmark files of ``folder`` (a folder input's, or the landmark-file
    arguments in it): its :func:`input_slug` and ``.landmarks`` (no input's slug ends so)."""
    return f"{input_slug(folder)}.landmarks"


def input_slug(source: str) -> str:
    """The partition name of an input: its file name (safe characters, 60 at most) and a hash of its path."""
    absolute = os.fsencode(os.path.abspath(source))
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(source).name or "input")[:60].lstrip("._") or "input"
    return f"{name}-{hashlib.sha1(absolute).hexdigest()[:8]}"


def _folder_files(folder: Path, out: str) -> tuple[list[str], list[str], list[str], list[str]]:
    """The photos, videos, landmark files and other files under ``folder`` (sorted; hidden ones and
    ``out`` left out; a ``NAME.json`` beside ``NAME_overlay.png`` is candidefit's, not landmarks)."""
    from candidefit.photo.outputs import is_output_image

    photos: list[str] = []
    videos: list[str] = []
    landmarks: list[str] = []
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
            marks = _is_landmark_name(name) and not (name.lower().endswith(".json")
                                                     and f"{Path(name).stem}_overlay.png" in files)
            (photos if photo else videos if is_video_name(name) else landmarks if marks else others).append(path)
    return photos, videos, landmarks, [os.path.relpath(p, folder) for p in others]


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


def keep_file_chunks(units: list[WorkUnit], previous_units: Iterable[dict]) -> list[WorkUnit]:
    """``units`` with each input's photos and landmark files chunked as ``previous_units`` did, a
    landmark file planned as a :class:`LandmarkFile` of its own planned so again (no face fitted twice)."""
    previous = list(previous_units)
    first = {e.get("key"): int(e.get("items") or 0) for e in previous
             if e.get("kind") in (PhotoChunk.__name__, LandmarkChunk.__name__)}
    alone = {e.get("key") for e in previous if e.get("kind") == LandmarkFile.__name__}
    out: list[WorkUnit] = []
    for (kind, _), run in groupby(units, key=lambda u: (type(u) if isinstance(u, PhotoChunk | LandmarkChunk)
                                                        else None, u.input)):  # an input's chunks
        same, singles = list(run), list[WorkUnit]()
        if kind is LandmarkChunk:
            singles, same = _landmark_files_alone(same, alone)
            out += singles
        n_old = first.get(same[0].input_key(0), 0) if same and kind is not None else 0
        if n_old > 0 or (kind is LandmarkChunk and singles):
            out += _rechunked(same, n_old or _per_unit(sum(u.n_items for u in same), LANDMARKS_PER_CHUNK))
        else:
            out += same
    return out


def _rechunked(same: list, n: int) -> list[WorkUnit]:
    """The chunks ``same`` (of one input, one kind) planned again with ``n`` files per unit."""
    if not same:
        return []
    fields = ("files", "names") if isinstance(same[0], PhotoChunk) else ("files", "images", "names")
    whole = {f: tuple(x for u in same for x in getattr(u, f)) for f in fields}
    return [replace(same[0], chunk=c, **{f: v[j:j + n] for f, v in whole.items()})
            for c, j in enumerate(range(0, len(whole["files"]), n))]


def _landmark_files_alone(chunks: list, alone: set) -> tuple[list[WorkUnit], list]:
    """The files of ``chunks`` an earlier run fitted as a :class:`LandmarkFile` of their own (its key
    in ``alone``), as such units, and ``chunks`` without them."""
    singles: list[WorkUnit] = []
    kept = []
    for u in chunks:
        own = [LandmarkFile(input_slug(f), f, 0, image=image, image_size=u.image_size, scheme=u.scheme)
               for f, image in zip(u.files, u.images, strict=True)]  # each file as a unit of its own
        keep = [k for k, one in enumerate(own) if one.key not in alone]
        singles += [replace(one, name=_overlay_names([one.source], None)[0]) for one in own if one.key in alone]
        if keep:
            kept.append(replace(u, files=tuple(u.files[k] for k in keep), images=tuple(u.images[k] for k in keep),
                                names=tuple(u.names[k] for k in keep)))
    return singles, kept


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


def _landmark_chunks(slug: str, source: str, members: list[tuple[str, str | None]], config: BatchConfig,
                     note: OverlayNote | None) -> list[WorkUnit]:
    """The units of the landmark files ``members`` (``(file, its photo or None)``), one input
    ``slug``: :data:`LANDMARKS_PER_CHUNK` files per unit (fewer in a small input)."""
    if not members:
        return []
    drawn = iter(_overlay_names([image for _, image in members if image is not None], note))
    files, images = tuple(f for f, _ in members), tuple(image for _, image in members)
    names = tuple(next(drawn) if image is not None else "" for image in images)
    n = _per_unit(len(files), LANDMARKS_PER_CHUNK)
    return [LandmarkChunk(slug, source, c, files=files[k:k + n], images=images[k:k + n], names=names[k:k + n],
                          image_size=config.image_size, scheme=config.scheme)
            for c, k in enumerate(range(0, len(files), n))]


def _paired(landmarks: list[str], photos: list[str]) -> tuple[list[tuple[str, str | None]], list[str]]:
    """Each landmark file with the photo of its stem beside it among ``photos`` (None: none), and the
    photos left (a photo with a landmark file is fitted from it, not detected too)."""
    listed = set(photos)
    members = []
    for f in landmarks:
        image = _photo_beside(Path(f))
        members.append((f, image if image in listed else None))
    used = {image for _, image in members}
    return members, [p for p in photos if p not in used]


def _folder_units(source: str, config: BatchConfig, warn: Callable[[str], None],
                  note: OverlayNote | None) -> list[WorkUnit]:
    """The units of a folder: its photos, its landmark files (their own input,
    :func:`landmarks_slug`), each video's."""
    photos, videos, landmarks, others = _folder_files(Path(source), config.out)
    members, photos = _paired(landmarks, photos)
    unsized = [os.path.relpath(f, source) for f, image in members if image is None and config.image_size is None]
    members = [m for m in members if m[1] is not None or config.image_size is not None]
    if not photos and not videos and not members:
        raise InputError(f"nothing to fit in the folder (or below it): its {counted(len(unsized), 'landmark file')} "
                         f"{'has' if len(unsized) == 1 else 'have'} no photo of the same name beside it, and no "
                         "image size is given (image_size)"
                         if unsized else "no photo, video or landmark file in the folder (or below it)", source)
    for files, reason in ((others, "not a photo, video or landmark file by its extension, or candidefit's "
                           "NAME_overlay.png"), (unsized, "landmark files without a photo of the same name beside "
                                                 "them, and no image size given (image_size)")):
        skipped = skipped_files_line(source, files, reason)
        if skipped is not None:
            warn(skipped)
    slug = input_slug(source)
    names = _overlay_names(photos, note)
    n = _per_unit(len(photos), PHOTOS_PER_CHUNK)
    units: list[WorkUnit] = [PhotoChunk(slug, source, c, files=tuple(photos[k:k + n]), names=names[k:k + n])
                             for c, k in enumerate(range(0, len(photos), n))]
    units += _landmark_chunks(landmarks_slug(source), source, members, config, note)
    for v in videos:  # a bad video is its own failed unit: the folder's other members are fitted
        try:
            units += _video_units(v, config)
        except InputError as exc:
            units.append(FailedInput(input_slug(v), v, 0, message=str(exc)))
    return units


def _one_input(source: str, config: BatchConfig, warn: Callable[[str], None],
               note: OverlayNote | None) -> list[WorkUnit]:
    """The units of one input argument (``note``: its overlay renamings, None without overlays)."""
    path = Path(source)
    slug = input_slug(source)
    suffix = path.suffix.lower()
    if path.is_dir():
        return _folder_units(source, config, warn, note)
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


def _folder_holding(source: str, folders: list[str], sized: bool) -> str | None:
    """The folder input (real path) whose walk (:func:`_folder_files`) lists the photo, video or
    folder ``source`` too and fits it, or None (also for a landmark file the folder skips: no photo
    beside it and not ``sized``, an image size given)."""
    if not folders:
        return None
    from candidefit.photo.outputs import is_output_image  # as _folder_files: only with a folder input

    name = os.path.basename(source)
    if not (os.path.isdir(source) or is_video_name(name) or _is_landmark_name(name)
            or is_image_name(name) and not is_output_image(name)):
        return None
    if _is_landmark_name(name) and not sized and _photo_beside(Path(source)) is None:
        return None  # its folder skips it: planned alone, its error row says why
    real = os.path.realpath(source)
    return next((folder for folder in folders if _inside(real, folder)), None)


def folder_inputs(sources: Iterable) -> list[str]:
    """The folder inputs among ``sources`` that no other folder input holds (``DIR DIR/sub``: ``DIR``),
    as given, once each."""
    folders = [os.fspath(f) for f in unique_inputs(sources) if os.path.isdir(f)]
    real = [os.path.realpath(f) for f in folders]
    return [f for f, r in zip(folders, real, strict=True) if not any(_inside(r, other) for other in real)]


def _landmark_groups(sources: list[str], config: BatchConfig) -> dict[str, list[str]]:
    """The landmark-file arguments planned together: each folder's (two or more, regular files, a
    photo beside them or ``image_size``), by the first of them; the others of a group map to ``[]``."""
    by_folder: dict[str, list[str]] = {}
    for source in sources:
        path = Path(source)
        if _is_landmark_name(source) and path.is_file() and (config.image_size is not None or _photo_beside(path)):
            by_folder.setdefault(os.path.abspath(path.parent), []).append(source)
    out: dict[str, list[str]] = {}
    for files in by_folder.values():
        if len(files) > 1:
            out.update(dict.fromkeys(files[1:], []))
            out[files[0]] = files
    return out


def _grouped(files: list[str], config: BatchConfig, note: OverlayNote | None) -> list[WorkUnit]:
    """The units of landmark-file arguments of one folder (``[]``: a group's file planned with its first)."""
    if not files:
        return []
    folder = os.path.dirname(files[0]) or "."
    return _landmark_chunks(landmarks_slug(folder), folder, [(f, _photo_beside(Path(f))) for f in files], config,
                            note)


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
    held = {source: _folder_holding(source, folders, config.image_size is not None) for source in sources}
    groups = _landmark_groups([s for s in sources if held[s] is None], config)
    for source in sources:
        folder = held[source]
        if folder is not None:
            what = "a folder inside" if os.path.isdir(source) else "also in"  # DIR DIR/sub: its files once
            warn(f"{source}: {what} the folder input {folder}; fitted once, as the folder's")
            continue
        try:
            planned = _grouped(groups[source], config, note) if source in groups else _one_input(source, config,
                                                                                                  warn, note)
        except InputError as exc:  # reported by the unit's error row (once), not warned about
            planned = [FailedInput(input_slug(source), source, 0, message=str(exc))]
        for u in planned:
            if u.key not in seen:
                seen.add(u.key)
                units.append(u)
    return units
