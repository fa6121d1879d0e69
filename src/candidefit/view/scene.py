"""What the viewer shows (:class:`Scene` of :class:`ViewFrame`), read from a ``fit -o`` result
JSON or a ``track`` table (CSV or Parquet, long or short column names) by :func:`load_scene`.
Unreadable rows are shown as far as they can be read and counted in one note."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.result import FitResult, check_same_model
from candidefit.fit.uncertainty import typical_ranges, undetermined
from candidefit.geometry.rotations import R_FRONTAL, rotation_from_euler
from candidefit.io.tables import read_track_table
from candidefit.model.candide import CandideModel
from candidefit.model.frame import R_HEAD
from candidefit.photo.imaging import VIDEO_SUFFIXES, is_video_name, iter_video_frames, read_image
from candidefit.photo.rows import se_columns
from candidefit.util.files import read_regular_file
from candidefit.util.jsonable import parse_json
from candidefit.util.paths import shown_path
from candidefit.util.words import counted
from candidefit.view.frames import Background, FrameImages, encode_jpeg, image_of_row, read_frame_images

__all__ = ["ViewFrame", "Background", "Scene", "read_result", "read_track", "load_scene", "check_viewable",
           "read_background", "MAX_INPUT_BYTES", "MAX_BACKGROUND_SIDE", "VIDEO_SUFFIXES"]

#: Largest result JSON or track manifest read (bytes).
MAX_INPUT_BYTES = 256 * 1024 * 1024
#: The photo (or video frame) is scaled down to at most this many pixels on its longer side.
MAX_BACKGROUND_SIDE = 1280
_JPEG_QUALITY = 85


@dataclass(frozen=True, eq=False)
class ViewFrame:
    """One shown state of the face (a photo's face or a video frame): ``shape``, ``animation`` (Eq. 1,
    NaN-free), the 3×4 ``projection`` to image pixels (None without a face or pose), the head's
    ``rotation`` (``R_FRONTAL`` without one), ``pose_deg``, ``e_flip``, ``error_px``, ``time_s``,
    ``label``, which of the scene's frame images is under it (``image``; None: the background) and the
    short ids of the units the landmarks leave ``undetermined`` (the result's, marked on the sliders)."""

    shape: np.ndarray
    animation: np.ndarray
    projection: np.ndarray | None
    rotation: np.ndarray
    pose_deg: tuple[float, float, float] | None
    e_flip: int | None
    error_px: float | None
    time_s: float | None
    label: str
    image: int | None = None
    undetermined: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a viewer page shows: ``title`` (printable), ``kind`` (``photo`` or ``track``),
    ``frames``, the ``image_size`` the projections map into, the ``background``, ``notes`` (why
    something is missing) and a track's ``frame_images``."""

    title: str
    kind: str
    frames: tuple[ViewFrame, ...]
    image_size: tuple[int, int] | None
    background: Background | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    frame_images: FrameImages | None = None


# --- reading files --------------------------------------------------------------------------------

def _read_text(path: Path, what: str) -> str:
    data = read_regular_file(path, MAX_INPUT_BYTES, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} is not UTF-8 text (byte {exc.start})", path) from None


def _finite(value: Any) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


_RESULT_KEYS = ("camera", "shape", "animation", "e_flip", "reprojection_rmse_px")


def _image_entry(path: Path, doc: Mapping, image: int) -> Mapping:
    """Photo ``image`` of ``fit --json``'s output for several photos; ``doc`` itself otherwise."""
    entries = doc.get("images") if "images" in doc and "faces" not in doc and "camera" not in doc else [doc]
    if not isinstance(entries, list) or not entries:
        raise InputError("the file holds no photo's result ('images' is empty or not a list)", path)
    if not -len(entries) <= image < len(entries):
        raise InputError(f"image {image} asked for, but the file holds the results of "
                         f"{counted(len(entries), 'photo')}", path, param="image")
    entry = entries[image]
    if not isinstance(entry, Mapping):
        raise InputError(f"not a candidefit result: photo {image} of 'images' is not an object", path)
    if entry.get("error") and not entry.get("faces"):
        raise InputError(f"photo {image} ({entry.get('image')}) was not fitted: {entry['error']}", path)
    return entry


def read_result(path: str | Path, model: CandideModel, face: int = 0,
                background: str | Path | None = None, image: int = 0) -> Scene:
    """The scene of face ``face`` of a ``fit -o`` result, a ``FitResult.to_dict`` JSON, or photo
    ``image`` of ``fit --json``'s output for several photos, shown over ``background`` (default: the
    file's ``image``). InputError for a file that is no candidefit result, a face or image out of
    range (``param``), or a result of another model."""
    path = Path(path)
    doc = parse_json(_read_text(path, "result"), path, "a candidefit result")
    if isinstance(doc, Mapping):
        doc = _image_entry(path, doc, image)
    if not isinstance(doc, Mapping) or not ("faces" in doc or "camera" in doc):
        hint = " (a track manifest: view its NAME_track.csv)" if isinstance(doc, Mapping) and "video" in doc else ""
        raise InputError(f"not a candidefit result: no 'faces' or 'camera'{hint}", path)
    faces = doc.get("faces", [doc])
    if not isinstance(faces, list) or not faces:
        raise InputError("the result has no fitted face ('faces' is empty)", path)
    if not -len(faces) <= face < len(faces):
        raise InputError(f"face {face} asked for, but the result has only {len(faces)}", path, param="face")
    d = faces[face]
    missing = [k for k in _RESULT_KEYS if not isinstance(d, Mapping) or k not in d]
    if missing:
        raise InputError(f"not a candidefit result: the face lacks {', '.join(repr(k) for k in missing)}", path)
    check_same_model(d, model, "a result", path)
    try:
        result = FitResult.from_dict(d, model)
    except InputError as exc:
        raise InputError(f"not a candidefit result: {exc.message}", path) from None
    pose = result.pose
    frame = ViewFrame(shape=np.nan_to_num(result.parameters.s), animation=np.nan_to_num(result.parameters.a),
                      projection=np.asarray(result.camera.matrix, dtype=float) if result.finite else None,
                      rotation=R_FRONTAL if pose is None else np.asarray(pose.camera.R, dtype=float),
                      pose_deg=None if pose is None else (pose.yaw, pose.pitch, pose.roll),
                      e_flip=int(result.diagnostics.e_flip), error_px=_finite(result.diagnostics.reprojection_rmse_px),
                      time_s=None, label=f"face {face % len(faces)}",
                      undetermined=result.parameters.undetermined)
    size = doc.get("image_size", d.get("image_size"))
    image_size = None if size is None else (int(size[0]), int(size[1]))
    notes = [] if result.finite else [_not_finite_note(result)]
    strict = background is not None
    if background is None and doc.get("image"):
        background = _beside(path, str(doc["image"]))
        if background is None:
            notes.append(f"the photo {doc['image']} was not found")
    bg = _load_background(background, notes, strict)
    if bg is not None:
        notes.extend(_size_notes(bg, image_size, "the fit's image"))
        image_size = image_size or _pixels(bg)
    return Scene(shown_path(path.name), "photo", (frame,), image_size, bg, tuple(notes))


def _not_finite_note(result: Any) -> str:
    """What the page shows of a result with NaN or infinite values (a failed fit)."""
    units = np.concatenate([np.ravel(result.parameters.s), np.ravel(result.parameters.a)])
    bad = int(np.count_nonzero(~np.isfinite(units)))
    units_shown = (f"{bad} of its {units.size} unit values are NaN or infinite, shown as 0 (the mean face), and "
                   if bad else "")
    return f"the result is not finite (a failed fit): {units_shown}no mesh over the photo"


def _beside(path: Path, name: str) -> Path | None:
    """``name`` as given (relative to the working folder), else beside ``path``; None if neither exists."""
    for candidate in (Path(name), path.parent / name, path.parent / Path(name).name):
        if candidate.is_file():
            return candidate
    return None


# --- the track table ------------------------------------------------------------------------

def _track_projection(rotation: np.ndarray, t: np.ndarray, focal: float,
                      image_size: tuple[int, int] | None) -> np.ndarray:
    """``K [R | t]`` of the head pose's pinhole camera: focal length ``focal``, principal point
    at the image centre ``((w-1)/2, (h-1)/2)`` (the origin when the image size is unknown)."""
    cx, cy = (0.0, 0.0) if image_size is None else ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)
    K = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
    return K @ np.hstack([rotation, t.reshape(3, 1)])


def _track_frame(row: Mapping[str, Any], model: CandideModel, ranges: np.ndarray,
                 image_size: tuple[int, int] | None, index: int, image: int | None = None) -> ViewFrame:
    """One table row as a frame; ``ranges`` the units' typical ranges (:func:`_undetermined_of_row`)."""
    def value(column: str) -> float | None:
        return _finite(row.get(column))

    frame = row["frame"]
    label = f"frame {frame}" if frame is not None else f"row {index + 1}"
    s = np.array([value(f"shape:{n}") or 0.0 for n in model.shape_unit_names])
    a = np.array([value(f"animation:{n}") or 0.0 for n in model.animation_unit_names])
    found = bool(row["face_found"])
    pose = [x for x in map(value, ("yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", "scale_or_focal"))
            if x is not None]
    posed = found and len(pose) == 7 and pose[6] > 0
    rotation = rotation_from_euler(*pose[:3]) @ R_HEAD.T if posed else R_FRONTAL  # head angles (model.frame)
    projection = _track_projection(rotation, np.array(pose[3:6]), pose[6], image_size) if posed else None
    e_flip = row["e_flip"]
    return ViewFrame(s, a, projection, np.asarray(rotation, dtype=float),
                     (pose[0], pose[1], pose[2]) if posed else None,
                     int(e_flip) if found and e_flip is not None else None,
                     value("reprojection_rmse_px") if found else None, value("time_s"), label, image,
                     _undetermined_of_row(row, model, ranges) if found else ())


def _undetermined_of_row(row: Mapping[str, Any], model: CandideModel, ranges: np.ndarray) -> tuple[str, ...]:
    """The short ids of the units whose ``_se`` cell exceeds their typical range ``ranges`` (the
    fit's rule, :func:`candidefit.fit.uncertainty.undetermined`); none without ``_se`` columns."""
    se = np.array([row.get(c, np.nan) for c in se_columns(model)], dtype=float)
    ids = tuple(model.shape_unit_ids) + tuple(model.animation_unit_ids)
    return tuple(ids[i] for i in undetermined(se, ranges))


def read_track(path: str | Path, model: CandideModel, background: str | Path | None = None, face: int = 0) -> Scene:
    """The scene of a ``track`` table (CSV, or Parquet with pyarrow), one frame per row, over
    ``background`` (default the manifest's ``video``; another size than that video's: a note). A
    ``face`` other than 0 is a note (a track has one face). InputError for another format, missing
    columns (a table of another model) or no frame rows."""
    path = Path(path)
    broken: list[int] = []
    rows = read_track_table(path, model, broken)
    if not rows:
        raise InputError("the track table has no frame rows", path)
    notes: list[str] = []
    if face:
        notes.append(f"face {face} asked for, but a track has one face per frame: the tracked face is shown")
    if broken:
        notes.append(f"{len(broken)} of {len(rows)} rows are ragged or hold values that are not numbers (the first: "
                     f"{'row' if path.suffix.lower() == '.parquet' else 'line'} {broken[0]}); shown as far as they "
                     "can be read (no pose: no mesh over the video)")
    strict = background is not None
    video, note = _track_video(path, model)
    if background is None:
        background = video
        notes.extend(note)
    numbers = [r["frame"] for r in rows]

    def read(p: str | Path) -> FrameImages | Background:  # the video frames of the rows, or a photo
        wanted = [int(n) for n in numbers if n is not None]
        return read_frame_images(p, wanted) if is_video_name(p) else read_background(p)

    loaded = _load_background(background, notes, strict, read)
    images = loaded if isinstance(loaded, FrameImages) else None
    bg = images.first if images is not None else loaded
    notes.extend(() if images is None else images.notes)
    image_size = None if bg is None else _pixels(bg)
    if strict and video is not None and bg is not None:  # another background than the track's video
        own = _load_background(video, [], False)
        notes.extend(_size_notes(bg, None if own is None else _pixels(own), "the track's video"))
    ranges = typical_ranges(model)  # once per table, not per row
    frames = tuple(_track_frame(r, model, ranges, image_size, k, None if images is None else image_of_row(images, n))
                   for k, (r, n) in enumerate(zip(rows, numbers, strict=True)))
    if all(f.projection is None for f in frames):
        notes.append(f"none of the {len(frames)} rows has a face with a head pose: no mesh over the video")
    return Scene(shown_path(path.name), "track", frames, image_size, bg, tuple(notes), images)


def _track_video(path: Path, model: CandideModel) -> tuple[Path | None, list[str]]:
    """The video a track table's manifest names (its ``model_fingerprint`` must be ``model``'s)."""
    manifest = path.with_suffix(".json")
    if not manifest.is_file():
        return None, [f"no manifest {manifest.name} beside the table: no video frame shown"]
    try:
        doc = parse_json(_read_text(manifest, "track manifest"), manifest, "a track manifest")
        video, fp = doc.get("video"), doc.get("model_fingerprint")
    except (InputError, AttributeError) as exc:
        why = exc.message if isinstance(exc, InputError) else "not a JSON object"
        return None, [f"the manifest {manifest.name} cannot be read ({why}): no video frame shown"]
    if fp is not None and fp != model.fingerprint:
        raise InputError(f"a track of another model (fingerprint {str(fp)[:12]}, the model's is "
                         f"{model.fingerprint[:12]})", manifest)
    found = _beside(path, str(video)) if video else None
    return (found, []) if found is not None else (None, [f"the video {video} was not found"])


# --- the background ---------------------------------------------------------------------------

def read_background(path: str | Path) -> Background:
    """The photo at ``path`` (or a video's first frame) as a JPEG of at most
    :data:`MAX_BACKGROUND_SIDE` pixels; InputError when it cannot be read or OpenCV is missing."""
    path = Path(path)
    video = is_video_name(path)
    if video:
        with closing(iter_video_frames(path)) as frames:
            image = next(frames)[2]
    else:
        image = read_image(path)
    return encode_jpeg(image, MAX_BACKGROUND_SIDE, _JPEG_QUALITY, path, video)


def _load_background(path: str | Path | None, notes: list[str], strict: bool,
                     read: Callable[[str | Path], Any] = read_background) -> Any:
    """``read(path)``; when not ``strict``, None with a note saying why it failed."""
    if path is None:
        return None
    try:
        return read(path)
    except InputError as exc:
        if strict:  # an error without a file (OpenCV missing) names the background
            raise exc if exc.path is not None else InputError(exc.message, path, param=exc.param) from None
        notes.append(f"no photo shown: {exc}")
        return None


def _pixels(bg: Background) -> tuple[int, int]:
    """The size (width, height) of the image ``bg`` was made from."""
    return round(bg.width / bg.scale), round(bg.height / bg.scale)


def _size_notes(bg: Background, size: tuple[int, int] | None, of: str) -> list[str]:
    """The note when the background ``bg`` is not ``size`` pixels (the image of ``of``)."""
    shown = _pixels(bg)
    if size is None or max(abs(shown[0] - size[0]), abs(shown[1] - size[1])) <= 1 / bg.scale:
        return []
    return [f"the background is {shown[0]}x{shown[1]} pixels, {of} {size[0]}x{size[1]}: the mesh does not line up "
            "with it"]


def load_scene(path: str | Path, model: CandideModel, face: int = 0,
               background: str | Path | None = None, image: int = 0) -> Scene:
    """The scene of a result ``.json`` (:func:`read_result`) or a track ``.csv``/``.parquet``
    (:func:`read_track`); ``face``, ``image`` and ``background`` as for :func:`read_result` (a
    ``background`` given that cannot be read is an error, a missing default a note)."""
    path = check_viewable(path)
    if path.suffix.lower() == ".json":
        return read_result(path, model, face, background, image)
    return read_track(path, model, background, face)


def check_viewable(path: str | Path) -> Path:
    """``path`` if it is a file :func:`load_scene` reads (by its suffix); InputError for a folder or another suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".csv", ".parquet") or path.is_dir():
        what = "a folder" if path.is_dir() else f"a {path.suffix or 'suffix-less'} file"
        raise InputError(f"cannot view {what}: give a result .json (candidefit fit -o) or a track .csv or "
                         ".parquet (candidefit track)", path)
    return path
