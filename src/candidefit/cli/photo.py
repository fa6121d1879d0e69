"""Command functions for photos and videos: ``fit``, ``track`` and ``demo``.

They are plain Typer command functions; :mod:`candidefit.cli.app` registers them
(``app.command()(fit)`` ...). Every problem with one input (an unreadable or non-image file,
an image without a face, a corrupt video, a file that cannot be written) is printed as one
line ``candidefit: error: FILE: message`` on stderr and the other inputs are still processed.

Every exception while one input is processed (a bug included) is reported against that input
on one line, and the batch goes on. Inputs of the same file stem get distinct output names
(``x``, ``x-2``, in input order; a warning line says so, and ``notes`` in the JSON).

Exit status: 0 when every input was processed, 1 when some failed, 2 when nothing could be
done (every input failed, a bad option, or an output folder that cannot be written), 128 +
the signal number when interrupted by SIGINT (130) or SIGTERM (143): the outputs committed
so far stay, the input in progress leaves nothing (``track`` keeps its frames done as the
``NAME_track.partial`` set).

``--json`` prints exactly one JSON object on stdout: for one input the per-image object
(``image``, ``image_size``, ``n_detected``, ``faces``, ``timing``, ``outputs``; plus ``error``
if it failed), for several inputs ``{"images": [per-image object, ...]}``.
"""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import typer

from candidefit.cli.common import (
    SCHEMES,
    JsonOpt,
    ModelOpt,
    ProgressBar,
    cli_message,
    error_line,
    interruptible,
    note_cold_kernels,
    output_kept_only_if_written,
    printable,
    stderr_line,
    stdout_line,
    warning_line,
)
from candidefit.cli.common import print_json as _print_json
from candidefit.cli.options import (
    Detection,
    Fitting,
    MaxPixelsOpt,
    check_image_size,
    max_pixels_limit,
    shared_options,
)
from candidefit.errors import CandidefitError, FitError, InputError
from candidefit.util.paths import stored_path

__all__ = ["fit", "track", "demo", "find_demo_images", "DEMO_IMAGES", "pose_of"]

#: The photos ``candidefit demo`` fits (in ``../shared/images`` beside the checkout).
DEMO_IMAGES = ("einstein.jpg", "image_0010.png", "obama.jpg", "biden.jpg")


#: What to try when a detector finds no face, by --detector (MediaPipe has no such settings).
_NO_FACE_HINTS = {"dlib": " (try --upsample 2 or --cnn)"}


def _error(message) -> None:
    """``candidefit: error: MESSAGE`` as exactly one stderr line (:func:`cli_common.error_line`)."""
    error_line(printable(message))


def _warning(message) -> None:
    """``candidefit: warning: MESSAGE`` as exactly one stderr line (:func:`cli_common.warning_line`)."""
    warning_line(printable(message))


def _warning_counter(counts: Counter) -> Callable[[int, object], None]:
    """A tracker's ``on_frame(k, face)`` that counts the frame's warnings in ``counts``."""
    return lambda _k, face: _count_warnings(counts, face)


def _count_warnings(counts: Counter, face) -> None:
    """Count a tracked frame's warning codes in ``counts`` (key ``''``: frames with any)."""
    codes = {w.code for w in face.result.warnings} if face is not None else set()
    if codes:
        counts.update(codes | {""})


def _check_faces(source, faces) -> None:
    """Print each face's sanity-check warnings (``SOURCE: face K: code: message``, one line
    each) and refuse the input if a face's result is not finite (NaN or inf somewhere).

    Raises
    ------
    FitError
        A face whose :attr:`FitResult.finite` is False (nothing of this input is written).
    """
    for k, face in enumerate(faces):
        for w in face.result.warnings:
            _warning(f"{source}: face {k}: {w}")
    bad = [k for k, face in enumerate(faces) if not face.result.finite]
    if bad:
        raise FitError(f"face {', '.join(map(str, bad))}: the fit is not finite (NaN or inf); "
                       "nothing written for this input")


def _echo(message) -> None:
    """``message`` as exactly one stdout line, escaped as the stderr lines are (:func:`cli_common.stdout_line`)."""
    stdout_line(printable(message))


def _input_error(source, exc: Exception) -> str:
    """One line reporting ``exc`` against the input ``source``: ``SOURCE: message``.

    An error that names the input already is kept as it is; one naming another file (an
    output) or none gets the input in front; an unexpected exception (a bug) is shown with
    its type. Library argument names become flags (:func:`cli_common.cli_message`); line
    breaks are escaped when the line is printed (:func:`cli_common.error_line`).
    """
    if isinstance(exc, CandidefitError):
        msg = cli_message(exc)
        if getattr(exc, "path", None) != str(source):
            msg = f"{source}: {msg}"
    else:
        msg = f"{source}: internal error ({type(exc).__name__}): {exc}"
    return msg


GltfOpt = typer.Option(
    False, "--gltf",
    help="Also write NAME_face{k}.morph.glb per face: the units as morph targets, the head pose as node transform.",
)
OpenFaceOpt = typer.Option(
    False, "--openface",
    help="Also write OpenFace 2.0's CSV, FeatureExtraction's columns that CANDIDE-3 fills in its names, order and "
         "units (docs/formats.md): NAME.openface.csv, with track NAME_track.openface.csv",
)
MeshFrameOpt = typer.Option(
    "y-up", "--mesh-frame",
    help="Axes of NAME_face{k}.obj/.ply: y-up (x right, y up, z toward the viewer; Blender, three.js) or camera "
         "(OpenCV: y down, z forward).",
)


def _check_tracking(smooth: float | None, settle_frames: int) -> None:
    """Refuse a bad ``--smooth`` or ``--settle-frames`` once, before any video is opened (the
    library's checks, naming the flags)."""
    from candidefit.photo.warmstart import ExponentialSmoother

    if smooth is not None:
        try:
            ExponentialSmoother(smooth)
        except InputError as exc:
            raise InputError(cli_message(exc)) from None
    if settle_frames < 1:
        raise InputError(f"--settle-frames must be at least 1, got {settle_frames}")


def _no_face(res, detector_name: str, path) -> InputError:
    """The error of a photo without a face to fit: how many faces scored below ``--min-score``
    and what to try (:data:`_NO_FACE_HINTS`)."""
    low = "" if res.n_detected == 0 else f" scoring at least --min-score ({res.n_detected} below it)"
    return InputError(f"no face found{low}{_NO_FACE_HINTS.get(detector_name, '')}", path)


class _Tally:
    """The entries of a command's inputs (one JSON object each) and how many succeeded and failed."""

    def __init__(self) -> None:
        self.entries: list[dict] = []
        self.extra: dict = {}  # more keys of the JSON object (fit --same-person)
        self.n_ok = self.n_failed = 0

    def finish(self, json_out: bool, key: str) -> None:
        """Print the one JSON object (the entry of one input, else ``{KEY: [entries]}``) with
        ``json_out``; exit with 1 when some inputs failed, 2 when all did."""
        if json_out:
            _print_json(self.entries[0] if len(self.entries) == 1 and not self.extra
                        else {key: self.entries, **self.extra})
        if self.n_failed:
            raise typer.Exit(1 if self.n_ok else 2)


def pose_of(result) -> dict:
    """``yaw``, ``pitch``, ``roll`` (degrees) of a FitResult's head pose (None without one)."""
    d = {} if result.pose is None else result.pose.to_dict()
    return {k: d.get(k) for k in ("yaw", "pitch", "roll")}


def _face_line(k: int, face) -> str:
    """The text summary of one face; without a head pose it says so instead of printing angles
    (the reason is the face's ``no_head_pose`` warning line)."""
    r = face.result
    if r.pose is not None:
        p = pose_of(r)
        pose = "yaw/pitch/roll " + "/".join(f"{p[k_]:.1f}" for k_ in ("yaw", "pitch", "roll")) + " deg"
    else:
        pose = "no head pose (see the no_head_pose warning)"
    score = "" if face.confidence is None else f"score {face.confidence:.2f}  "
    return (f"  face {k}: box {', '.join(f'{v:.0f}' for v in face.box)}  {score}{pose}  "
            f"rmse {r.diagnostics.reprojection_rmse_px:.2f} px  e_flip {r.diagnostics.e_flip}  "
            f"fit {face.timing['fit']:.2f} s")


@interruptible()
@output_kept_only_if_written
@shared_options()
def fit(
    images: list[Path] | None = typer.Argument(None, help="Photos to detect faces in and fit.", show_default=False),
    output: Path | None = typer.Option(
        None, "-o", "--output",
        help="Folder for NAME.json, NAME_overlay.png, NAME_face{k}.obj/.ply (default: the current folder for IMAGE "
             "arguments; nothing is written in the --image/--image-size form without -o).",
    ),
    all_faces: bool = typer.Option(
        False, "--all-faces",
        help="Fit every detected face scoring at least --min-score (default: the largest face whose score is within 1"
             " of the best).",
    ),
    landmarks: Path | None = typer.Option(None, "--landmarks",
                                          help="Landmarks of one face (.pts, .csv, .json) instead of detection."),
    image: Path | None = typer.Option(
        None, "--image",
        help="The photo the --landmarks belong to (for its size and the overlay).",
    ),
    image_size: tuple[int, int] | None = typer.Option(
        None, "--image-size",
        help="Image width and height in pixels, when there is no photo.",
        show_default=False,
    ),
    scheme: str = typer.Option("ibug68", "--scheme", help=f"Scheme of --landmarks: {SCHEMES} or a CSV file."),
    same_person: bool = typer.Option(
        False, "--same-person",
        help="Every photo shows one person: fit one shared shape from all photos, then each photo with it held.",
    ),
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # the detection options
    max_pixels: int | None = MaxPixelsOpt,
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
    gltf: bool = GltfOpt,
    mesh_frame: str = MeshFrameOpt,
    openface: bool = OpenFaceOpt,
):
    """Fit CANDIDE-3 to the faces in photos (detected), or to given landmarks.

    \b
    candidefit fit IMAGE... [-o DIR] [--all-faces | --same-person] [--landmarks FILE] [--json]
    candidefit fit --landmarks FILE (--image IMAGE | --image-size W H) [--method M] [--json] [-o DIR]
    """
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import output_names
    from candidefit.photo.pipeline import FaceSearch

    _check_mesh_frame(mesh_frame)
    images = _fit_photos(images, image, image_size, landmarks)
    if same_person:
        from candidefit.cli.person import check_same_person

        check_same_person(all_faces, landmarks)
    detection.check()  # the same check, whatever the input
    options = fitting.options()
    m = load_model(model)
    _check_scheme(scheme, m)
    out_dir = _fit_output_dir(output, images, image, "--gltf" if gltf else "--openface" if openface else None)
    max_px = max_pixels_limit(max_pixels)
    detect = landmarks is None
    job = _FitJob(detection.detector() if detect else None, detection.detector_name,
                  detection.used() if detect else {}, out_dir, json_out,
                  fit_kw={"landmarks": landmarks, "scheme": scheme, "model": m, "options": options,
                          "image_size": image_size, "search": FaceSearch(all_faces, detection.min_score, max_px)},
                  write_kw={"model": m, "gltf": gltf, "mesh_frame": mesh_frame, "openface": openface})
    inputs: list = images if images else [None]
    note_cold_kernels()
    if same_person:
        from candidefit.cli.person import shared_shape
        from candidefit.photo.pipeline import FrameStart

        job.extra["same_person"] = person = shared_shape(images, job.detector, job.fit_kw)
        job.fit_kw["start"] = FrameStart(fixed_shape=None if person is None else person["shape"])
        if person is not None and not json_out:
            _echo(f"same person: one shape from {len(person['used'])} of {person['photos']} photo(s)")
    # photos by their stem; the --image-size form by the landmarks file's (einstein.pts -> einstein.json)
    names = output_names([Path(p if p is not None else landmarks or "landmarks").stem for p in inputs])
    for path, (name, note) in zip(inputs, names, strict=True):  # one iteration per photo
        job.run(path, path if path is not None else landmarks, name, note)
    job.finish(json_out, "images")


def _check_mesh_frame(mesh_frame: str) -> None:
    from candidefit.fit.result import MESH_FRAMES

    if mesh_frame not in MESH_FRAMES:
        raise InputError(f"--mesh-frame must be one of {', '.join(MESH_FRAMES)}, got {mesh_frame!r}")


def _fit_photos(images: list[Path] | None, image: Path | None, image_size: tuple[int, int] | None,
                landmarks: Path | None) -> list[Path]:
    """The photos of ``fit`` (IMAGE arguments, or ``--image``), with the refusal of every
    combination of IMAGE, ``--image``, ``--image-size`` and ``--landmarks`` that does not fit."""
    photos = list(images or [])
    if image is not None:
        if photos:
            raise InputError("give the photo either as IMAGE or as --image, not both")
        if image_size is not None:
            raise InputError("give --image IMAGE or --image-size W H, not both (the photo has its own size)")
        photos = [image]
    if landmarks is None and image_size is not None:
        raise InputError("--image-size needs --landmarks (detection needs the photo itself)")
    check_image_size(image_size)
    if landmarks is not None and len(photos) > 1:
        raise InputError(f"--landmarks holds one face of one photo, but {len(photos)} photos were given")
    if not photos and landmarks is None:
        raise InputError("give one or more photos, or --landmarks FILE with --image IMAGE or --image-size W H")
    if landmarks is not None and not photos and image_size is None:
        raise InputError("--landmarks needs the photo (--image IMAGE) or its size (--image-size W H)")
    return photos


def _check_scheme(scheme: str, model) -> None:
    """Refuse an unknown ``--scheme``, also when it is not used (detection)."""
    from candidefit.fit.schemes import get_scheme

    try:
        get_scheme(scheme, model)
    except InputError as exc:
        raise InputError(f"--scheme: {exc.message}", exc.path, exc.line) from None


def _fit_output_dir(output: Path | None, images: list[Path], image: Path | None, needs: str | None) -> Path | None:
    """The folder ``fit`` writes into, checked (an unwritable folder: one line, nothing done, exit
    2): ``-o``, else the current folder for IMAGE arguments, else none (nothing written; refused
    with the flag ``needs`` that writes files)."""
    from candidefit.photo.outputs import check_output_dir

    out_dir = output if output is not None else (Path(".") if (images and image is None) else None)
    if needs is not None and out_dir is None:
        what = "NAME_face{k}.morph.glb" if needs == "--gltf" else "NAME.openface.csv"
        raise InputError(f"{needs} writes {what}: give the folder with -o DIR")
    if out_dir is not None:
        check_output_dir(out_dir)
    return out_dir


class _FitJob(_Tally):
    """``fit``'s work on one input after another: fit, check, write and report it, or report
    its error on one line and go on."""

    def __init__(self, detector, detector_name: str, used: dict, out_dir: Path | None, json_out: bool, *,
                 fit_kw: dict, write_kw: dict) -> None:
        super().__init__()
        self.detector, self.detector_name, self.used = detector, detector_name, used
        self.out_dir, self.json_out, self.fit_kw, self.write_kw = out_dir, json_out, fit_kw, write_kw

    def run(self, path: Path | None, source, name: str, note: str | None) -> None:
        """Fit the photo ``path`` (None: the ``--image-size`` form), named ``source`` in messages."""
        from candidefit.photo.pipeline import fit_image

        entry: dict = {"image": None if path is None else stored_path(path), "faces": []}
        notes = {"notes": [note]} if note is not None and self.out_dir is not None else {}
        try:
            if notes:
                _warning(f"{source}: {note}")
            res = fit_image(path, self.detector, **self.fit_kw)
            if not res.faces:
                raise _no_face(res, self.detector_name, path)
            _check_faces(source, res.faces)
            entry = self._written(res, name, notes)
            self.n_ok += 1
            if not self.json_out:
                self._report(source, res, entry)
        except Exception as exc:  # noqa: BLE001 - reported against this input; the batch goes on
            self.n_failed += 1
            _error(_input_error(source, exc))
            entry.update({**self.used, **notes, "error": str(exc)})
        self.entries.append(entry)

    def _written(self, res, name: str, notes: dict) -> dict:
        """The input's entry: its outputs written into the folder, or (no folder) the result alone."""
        from candidefit.photo.outputs import write_outputs

        if self.out_dir is None:
            return {**res.to_dict(), **self.used}
        return write_outputs(res, self.out_dir, name=name, extra={**self.used, **notes}, **self.write_kw)

    def _report(self, source, res, entry: dict) -> None:
        """The text lines of a fitted input: the faces, each face's line, the files written."""
        what = (f"{len(res.faces)} face fitted to the given landmarks" if res.n_detected is None
                else f"{len(res.faces)} of {res.n_detected} face(s) fitted")
        _echo(f"{source}: {what} in {res.timing['total']:.2f} s")
        for k, face in enumerate(res.faces):
            _echo(_face_line(k, face))
        if self.out_dir is not None:
            o = entry["outputs"]
            _echo("  wrote " + ", ".join(str(p) for p in [*o["meshes"], *o.get("gltf", []), o.get("openface"),
                                                          o["overlay"], o["json"]] if p))


def _frame_bar() -> ProgressBar:
    """The progress bar of ``track`` (frames done of the total, frames per second) on stderr, as
    the ``progress(done, total)`` callback of :func:`candidefit.photo.tracking.track_video`."""
    return ProgressBar("tracking", "frames", decimals=2)


@interruptible("a video interrupted while tracking keeps its frames done as NAME_track.partial.csv")
@output_kept_only_if_written
@shared_options()
def track(
    videos: list[Path] | None = typer.Argument(None, help="Video files (mp4, avi, mov, mkv...).",
                                               show_default=False),
    source: str | None = typer.Option(
        None, "--source",
        help="Live input instead of files: a camera number (0), a stream URL or a video path that OpenCV opens; "
             "prints the pose and the strongest action units of every frame.",
    ),
    output: Path = typer.Option(
        Path("."), "-o", "--output",
        help="Folder for NAME_track.csv (+ .parquet with pyarrow) and NAME_overlay.mp4.",
    ),
    smooth: float | None = typer.Option(
        None, "--smooth",
        help="Exponential smoothing of the action parameters, factor in (0, 1] (default 1 = none).",
    ),
    settle_frames: int = typer.Option(
        10, "--settle-frames",
        help="Frames whose median shape is then shared by all later frames.",
    ),
    share_shape: bool = typer.Option(True, "--share-shape/--no-share-shape", help="Fix the shape once settled."),
    identity: str | None = typer.Option(
        None, "--identity",
        help="How the shape is fixed: auto (jointly from --settle-frames keyframes far apart in pose and expression), "
             "frames:N (jointly from the first N frames) or FILE (the shape of a candidefit fit JSON, from the first "
             "frame); default the median of the first --settle-frames frames' shapes.",
    ),
    warm_start: bool = typer.Option(
        True, "--warm-start/--no-warm-start",
        help="Start each frame's fit from the previous frame's (checked; a failing warm start is refitted cold). "
             "--no-warm-start fits every frame cold.",
    ),
    detect_every: int = typer.Option(
        30, "--detect-every", min=1,  # = candidefit.photo.warmstart.DETECT_EVERY_DEFAULT (test_cli_track_detect_every)
        help="Run the face detector every N frames while the face is tracked (at once when it is lost: "
             "it jumped, left the frame, or its fit got worse); in between, only the landmarks are placed "
             "in the box from the previous frame's. 1 = detect every frame.",
    ),
    video_out: bool = typer.Option(True, "--video/--no-video", help="Write the overlay video."),
    max_frames: int | None = typer.Option(None, "--max-frames", help="Stop after this many frames."),
    progress: bool = typer.Option(
        True, "--progress/--no-progress",
        help="Progress bar with frames per second on stderr.",
    ),
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # the detection options
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
    columns: str = typer.Option(
        "long", "--columns",
        help="Column names of the table: long (yaw_deg, 'animation:AUV11 Jaw drop (AU26/27)') or short "
             "(SU0, AUV11; docs/formats.md).",
    ),
    openface: bool = OpenFaceOpt,
    gltf: bool = typer.Option(
        False, "--gltf", help="Also write NAME_track.glb: the units as morph targets, one keyframe per frame."
    ),
):
    """Fit every frame of videos; write a per-frame table and an overlay video."""
    videos = _track_videos(videos, source)  # a bad --source is refused before the fitting code loads
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import check_output_dir, output_names
    from candidefit.photo.tracking import TrackOptions

    _check_track_options(max_frames, columns, smooth, settle_frames)
    options = fitting.options()
    m = load_model(model)
    from candidefit.cli.person import parse_identity

    held, settle_frames = parse_identity(identity, settle_frames, share_shape, m)
    check_output_dir(output)
    job = _TrackJob(lambda: detection.detector(tracking=True), detection.used(), source, json_out, model=m,
                    options=options, track=TrackOptions(settle_frames, share_shape, warm_start, smooth, detect_every,
                                                         detection.min_score, max_frames, video_out, columns,
                                                         openface, gltf, identity=held),
                    output=output, progress=progress and not json_out and source is None)
    note_cold_kernels()
    for video, (name, note) in zip(videos, output_names([Path(v).stem for v in videos]), strict=True):
        job.run(video, name, note)  # one iteration per video
    job.finish(json_out, "videos")


def _track_videos(videos: list[Path] | None, source: str | None) -> list[Path]:
    """The videos of ``track``: the files, or the one ``--source`` (checked: a FIFO would block
    OpenCV's open for good, refused before the fitting code loads)."""
    from candidefit.photo.live import check_source, source_name

    if source is not None and videos:
        raise InputError("give video files or --source, not both")
    if source is None and not videos:
        raise InputError("give one or more video files, or --source CAMERA|URL|FILE")
    if source is None:
        return list(videos or [])
    check_source(source)
    return [Path(source_name(source))]


def _check_track_options(max_frames: int | None, columns: str, smooth: float | None, settle_frames: int) -> None:
    """Refuse a bad ``--max-frames``, ``--columns``, ``--smooth`` or ``--settle-frames`` before any video is opened."""
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames must be at least 1, got {max_frames}")
    if columns not in ("long", "short"):
        raise InputError(f"--columns must be long or short, got {columns!r}")
    _check_tracking(smooth, settle_frames)


class _TrackJob(_Tally):
    """``track``'s work on one video after another (a fresh tracker for each): track it, report
    its warnings and files, or its error on one line, and go on."""

    def __init__(self, new_detector: Callable[[], object], used: dict, source: str | None, json_out: bool, *,
                 model, options, track, output: Path, progress: bool) -> None:
        super().__init__()
        self.new_detector, self.used, self.source, self.json_out = new_detector, used, source, json_out
        self.model, self.options, self.track, self.output, self.progress = model, options, track, output, progress
        self.detector = new_detector()  # bad settings: exit 2, before any video is opened

    def run(self, video: Path, name: str, note: str | None) -> None:
        entry: dict = {"video": stored_path(video), **self.used}
        try:
            if note is not None:
                _warning(f"{video}: {note}")
                entry["notes"] = [note]
            counts: Counter = Counter()
            if self.entries:  # a fresh tracker for every video
                self.detector = self.new_detector()
            res = self._track(video, name, counts, entry)
            entry.update(_track_entry(res))
            self._check(video, res, counts)
            self.n_ok += 1
            if not self.json_out:
                _echo(f"{video}: face in {res.n_found} of {res.n_frames} frames; wrote "
                      + ", ".join([*res.files["table"], *([res.files["video"]] if res.files["video"] else []),
                                   *(res.files[k] for k in ("openface", "gltf") if res.files.get(k)),
                                   res.files["json"]]))
        except Exception as exc:  # noqa: BLE001 - reported against this video; the batch goes on
            self.n_failed += 1
            live = self.source is not None and getattr(exc, "param", None) == "source"  # names --source, not a file
            _error(cli_message(exc) if live else _input_error(video, exc))
            entry["error"] = str(exc)
        self.entries.append(entry)

    def _track(self, video: Path, name: str, counts: Counter, entry: dict):
        """:func:`candidefit.photo.tracking.track_video` of one video, its frames' warnings counted in ``counts``."""
        from candidefit.photo.live import open_source
        from candidefit.photo.tracking import track_video

        with _frame_bar() as bar:
            manifest = {**self.used, **({"notes": entry["notes"]} if "notes" in entry else {})}
            return track_video(video, self.detector, self.output, model=self.model, options=self.options,
                               track=replace(self.track, name=name, manifest=manifest),
                               progress=bar if self.progress else None, on_frame=self._on_frame(counts),
                               frames=None if self.source is None else open_source(self.source))

    def _on_frame(self, counts: Counter) -> Callable[[int, object], None]:
        """The per-frame callback: count the frame's warnings; live (``--source``, no ``--json``)
        also one line per frame instead of the bar."""
        from candidefit.photo.live import pose_line

        count = _warning_counter(counts)
        if self.source is None or self.json_out:
            return count
        names = self.model.animation_unit_names

        def on_frame(index, face):
            count(index, face)
            _echo(pose_line(index, face, names))

        return on_frame

    @staticmethod
    def _check(video: Path, res, counts: Counter) -> None:
        """The warning lines of a tracked video; an interrupted one re-raises the interruption,
        one without any face is an error (its table is written)."""
        from candidefit.util.signals import Interrupted

        if counts:
            _warning(f"{video}: sanity-check warnings on {counts.pop('')} of {res.n_frames} frames ("
                     + ", ".join(f"{code} {n}" for code, n in sorted(counts.items())) + ")")
        for w in res.warnings:
            _warning(w)
        if not res.complete:
            written = (res.files["table"] + [res.files["json"]]) if res.files["json"] else []
            stderr_line(printable(f"{video}: interrupted after {res.n_frames} frames; "
                                  + (f"wrote {', '.join(written)} (complete: false)" if written
                                     else "nothing written")))
            raise Interrupted(res.interrupted if res.interrupted is not None else signal.SIGINT)
        if res.n_found == 0:
            raise InputError(f"no face found in any of {res.n_frames} frames (table written)", video)


def _track_entry(res) -> dict:
    """A tracked video's summary as its manifest ``NAME_track.json`` has it: the files under
    ``outputs`` (with ``files``, the listing, when the manifest was written)."""
    d = res.summary()
    files = d.pop("files")
    d["outputs"] = files
    if files.get("json"):
        import json

        try:
            d["outputs"] = json.loads(Path(files["json"]).read_text(encoding="utf-8"))["outputs"]
        except (OSError, ValueError, KeyError):  # the manifest as written is what counts; else the summary's
            pass
    return d


def find_demo_images() -> Path:
    """The folder of the demo photos: ``$CANDIDEFIT_SHARED/images``, else ``../shared/images``
    beside the checkout (or beside the current folder).

    Raises
    ------
    InputError
        If none holds the demo photos.
    """
    candidates = []
    if os.environ.get("CANDIDEFIT_SHARED"):
        candidates.append(Path(os.environ["CANDIDEFIT_SHARED"]) / "images")
    from candidefit.util.paths import shared_dir

    candidates += [shared_dir() / "images",
                   Path.cwd().parent / "shared" / "images", Path.cwd() / "shared" / "images"]
    for c in candidates:
        if any((c / n).is_file() for n in DEMO_IMAGES):
            return c
    raise InputError("demo photos not found; looked in " + ", ".join(str(c) for c in candidates)
                     + " (set CANDIDEFIT_SHARED or use --images DIR)")


@interruptible()
@output_kept_only_if_written
@shared_options()
def demo(
    output: Path = typer.Option(Path("candidefit-demo"), "-o", "--output", help="Folder for the overlays and JSON."),
    images_dir: Path | None = typer.Option(
        None, "--images",
        help="Folder holding the demo photos einstein.jpg, image_0010.png, obama.jpg and biden.jpg (those of "
             "them present are fitted; default ../shared/images).",
    ),
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # the detection options
    max_pixels: int | None = MaxPixelsOpt,
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
):
    """Detect and fit the faces of the shared demo photos; write overlays + JSON, print a table."""
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import check_output_dir
    from candidefit.photo.pipeline import FaceSearch

    folder, names = _demo_photos(images_dir)
    options = fitting.options()
    max_px = max_pixels_limit(max_pixels)
    m = load_model(model)
    check_output_dir(output)
    detector = detection.detector()
    used = detection.used()
    note_cold_kernels()
    tally, rows = _Tally(), []
    for name in names:  # four photos
        row = _demo_fit(folder / name, detector, detection.detector_name, used, output, tally, model=m,
                        options=options, search=FaceSearch(min_score=detection.min_score, max_pixels=max_px))
        rows += [(name, *row)] if row else []
    if json_out:
        _print_json({"output": str(output), **used, "images": tally.entries})
    elif rows:  # no table when no photo was fitted (each one's error line says why)
        _demo_table(rows, f"candidefit demo ({options.method}, {detection.detector_name}) -> {output}")
        if tally.n_ok:  # only when something was written
            _echo(f"overlays and JSON in {output}/ (NAME_overlay.png, NAME.json)")
    tally.finish(False, "images")


def _demo_photos(images_dir: Path | None) -> tuple[Path, list[str]]:
    """The folder of ``demo``'s photos (``--images``, else :func:`find_demo_images`) and the
    names of those of :data:`DEMO_IMAGES` in it (none: an error naming the folder)."""
    folder = images_dir if images_dir is not None else find_demo_images()
    if not folder.exists():
        raise InputError("--images: no such folder", folder)
    if not folder.is_dir():
        raise InputError("--images: not a folder", folder)
    names = [n for n in DEMO_IMAGES if (folder / n).is_file()]
    if not names:
        raise InputError(f"--images: none of the demo photos {', '.join(DEMO_IMAGES)} is in the folder", folder)
    return folder, names


def _demo_fit(path: Path, detector, detector_name: str, used: dict, output: Path, tally: _Tally,
              **fit_kw) -> tuple | None:
    """Fit and write one demo photo (its entry in ``tally``); return its table row after the
    name (faces, pose, rmse, e_flip, seconds), or None when it failed (its error line printed)."""
    from candidefit.photo.outputs import write_outputs
    from candidefit.photo.pipeline import fit_image

    try:
        t = time.perf_counter()
        res = fit_image(path, detector, **fit_kw)  # the default pick
        if not res.faces:
            raise _no_face(res, detector_name, path)
        _check_faces(path, res.faces)
        entry = write_outputs(res, output, model=fit_kw["model"], extra=used)
        r = res.faces[0].result
        row = (f"{len(res.faces)} of {res.n_detected}", pose_of(r), r.diagnostics.reprojection_rmse_px,
               r.diagnostics.e_flip, time.perf_counter() - t)
        tally.entries.append(entry)
        tally.n_ok += 1
        return row
    except Exception as exc:  # noqa: BLE001 - reported against this photo; the others go on
        tally.n_failed += 1
        _error(_input_error(path, exc))
        tally.entries.append({"image": stored_path(path), "faces": [], **used, "error": str(exc)})
        return None


def _demo_table(rows: list, title: str) -> None:
    """``demo``'s table of the fitted photos on stdout."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=printable(title))
    for col in ("image", "faces", "yaw/pitch/roll (deg)", "rmse (px)", "e_flip", "time (s)"):
        table.add_column(col, justify="left" if col == "image" else "right")
    for name, n, p, rmse, ef, dt in rows:
        ypr = " / ".join("-" if p[k] is None else f"{p[k]:.0f}" for k in ("yaw", "pitch", "roll"))
        table.add_row(name, n, ypr, f"{rmse:.2f}", str(ef), f"{dt:.2f}")
    Console().print(table)


def bench_video(video: Path, detector_name: str, max_frames: int | None, model: Path | None, json_out: bool,
                detect_scale: str = "auto") -> None:
    """``candidefit bench --video FILE``: frames per second of ``track`` per stage
    (:func:`candidefit.evaluation.bench.run_video_benchmark`, ``--detect-scale`` passed to the
    detector), as a table or one JSON object."""
    from candidefit.evaluation.bench import run_video_benchmark
    from candidefit.model.lookup import load_model

    out = run_video_benchmark(load_model(model), video, detector_name, max_frames, detect_scale=detect_scale)
    if json_out:
        _print_json(out)
        return
    from rich.console import Console
    from rich.table import Table

    n = out["frames"]
    size = "x".join(str(v) for v in out["frame_size"] or ())
    scale = "" if out["detect_scale"] == "auto" else f" --detect-scale {out['detect_scale']:g}"
    t = Table(title=printable(f"track --detector {out['detector']}{scale} --no-video: {video} ({n} frames {size}, "
                               f"face in {out['frames_with_face']})"))
    for col in ("stage", "ms/frame", "frames/s"):
        t.add_column(col, justify="left" if col == "stage" else "right")
    for stage, sec in out["seconds"].items():
        fps = out["frames_per_second"][stage]
        t.add_row(stage, f"{1000 * sec / max(n, 1):.2f}", "-" if fps is None else f"{fps:.1f}")
    Console().print(t)
    cpu = out["cpu_frames_per_second"]
    _echo(f"end to end: {out['frames_per_second']['total']:.1f} frames/s wall, "
          + ("-" if cpu is None else f"{cpu:.1f}") + " frames/s CPU time of this process")
