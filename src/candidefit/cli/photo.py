"""``fit``, ``track`` and ``demo``: photos and videos (registered by :mod:`candidefit.cli.app`).

A problem with one input (unreadable, no face, a corrupt video, an output that cannot be written)
is one line ``candidefit: error: FILE: message`` on stderr, and the other inputs still go on
(inputs of the same file stem get distinct output names: ``x``, ``x-2``, with a warning line).
Exit status: 0 every input done, 1 some failed, 2 nothing done (or a bad option), 130/143
interrupted (``track`` keeps a video's frames done as ``NAME_track.partial``). ``--json`` prints
one JSON object: the input's, or ``{"images": [...]}`` (``{"videos": [...]}``) for several."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import suppress
from dataclasses import replace
from pathlib import Path

import typer

from candidefit._version import versioned
from candidefit.cli.common import (
    JsonOpt,
    ModelOpt,
    ProgressBar,
    cli_message,
    console,
    env_shared,
    error_line,
    flagged,
    interruptible,
    note_cold_kernels,
    output_kept_only_if_written,
    stderr_line,
    stdout_line,
    table,
    warning_line,
)
from candidefit.cli.common import print_json as _print_json
from candidefit.cli.options import (
    AllFacesOpt,
    Detection,
    Fitting,
    ImageSizeOpt,
    MaxFramesOpt,
    MaxPixelsOpt,
    ProgressOpt,
    SchemeOpt,
    check_gltf,
    check_image_size,
    check_scheme,
    max_pixels_limit,
    shared_options,
)
from candidefit.cli.person import check_same_person, hold_shared_shape, parse_identity
from candidefit.errors import CandidefitError, FitError, InputError
from candidefit.util.files import repeated_inputs, unique_inputs
from candidefit.util.paths import stored_path
from candidefit.util.signals import signal_of
from candidefit.util.words import counted

__all__ = ["fit", "track", "demo", "find_demo_images", "DEMO_IMAGES"]

#: The photos ``candidefit demo`` fits (in ``../shared/images`` beside the checkout).
DEMO_IMAGES = ("einstein.jpg", "image_0010.png", "obama.jpg", "biden.jpg")

def _input_error(source, exc: Exception) -> str:
    """One line reporting ``exc`` against the input ``source``: ``SOURCE: message`` (an error naming
    a file, the input or its landmarks file, is kept as it is; an unexpected exception, a bug, is
    shown with its type).

    >>> _input_error("a.jpg", ValueError("boom"))
    'a.jpg: internal error (ValueError): boom'
    """
    if not isinstance(exc, CandidefitError):
        return f"{source}: internal error ({type(exc).__name__}): {exc}"
    msg = cli_message(exc)
    return msg if getattr(exc, "path", None) is not None else f"{source}: {msg}"


def _not_a_photo_hint(source) -> str:
    """What to do with an IMAGE argument that is a folder, a candidefit result or a landmark file."""
    path = Path(source)
    if path.is_dir():
        return f" (a folder of photos: candidefit batch {source} fits every photo in it)"
    if path.suffix.lower() not in (".pts", ".json", ".csv") or not path.is_file():
        return ""
    with suppress(OSError, UnicodeDecodeError):
        head = path.read_text(encoding="utf-8")[:4096]
        if '"faces"' in head or '"video"' in head or head.startswith("frame,"):
            return f" (a candidefit result: candidefit view {source} shows it)"
    return f" (a landmark file? fit it with --landmarks {source})"


MeshFrameOpt = typer.Option("y-up", "--mesh-frame", help="Axes of the meshes: y-up (Blender, three.js) or camera "
                            "(OpenCV).")
OpenFaceOpt = typer.Option(False, "--openface", help="Also write OpenFace 2.0's CSV: FeatureExtraction's columns "
                           "that CANDIDE-3 fills, in its names, order and units (docs/formats.md).")


class _Tally:
    """The entries of a command's inputs (one JSON object each; a failed one has its ``error``)."""

    def __init__(self) -> None:
        self.entries: list[dict] = []
        self.extra: dict = {}  # more keys of the JSON object and of each input's (fit --same-person)

    def finish(self, json_out: bool, key: str) -> None:
        """Print the one JSON object with ``json_out``; exit 1 when some inputs failed, 2 when all did."""
        if json_out:
            _print_json(self.entries[0] if len(self.entries) == 1 else {key: self.entries, **self.extra})
        failed = sum("error" in e for e in self.entries)
        if failed:
            raise typer.Exit(1 if failed < len(self.entries) else 2)

    def finish_interrupted(self, json_out: bool, key: str, n_inputs: int, exc: KeyboardInterrupt) -> None:
        """With ``json_out``, the one JSON object of a run interrupted by ``exc``."""
        if not json_out:
            return
        if n_inputs == 1 and self.entries:
            _print_json(self.entries[0])
        else:
            _print_json({key: self.entries, **self.extra, "complete": False, "interrupted_by": signal_of(exc).name})


def _face_line(k: int, face) -> str:
    """The text summary of one face (without a head pose: it says so)."""
    r = face.result
    if r.pose is not None:
        p = r.pose.to_dict()
        pose = "yaw/pitch/roll " + "/".join(f"{round(p[k_], 1) + 0.0:.1f}" for k_ in ("yaw", "pitch", "roll")) + " deg"
    else:
        pose = "no head pose (see the no_head_pose warning)"
    scored = face.confidence is not None and face.confidence == face.confidence  # NaN: no score (MediaPipe)
    score = f"score {face.confidence:.2f}  " if scored else ""
    return (f"  face {k}: box {', '.join(f'{v:.0f}' for v in face.box)}  {score}{pose}  "
            f"rmse {r.diagnostics.reprojection_rmse_px:.2f} px  e_flip {r.diagnostics.e_flip}  "
            f"fit {face.timing['fit']:.2f} s")


@interruptible()
@output_kept_only_if_written
@shared_options()
def fit(
    images: list[Path] | None = typer.Argument(None, help="Photos to detect faces in and fit.", show_default=False),
    output: Path | None = typer.Option(None, "-o", "--output", help="Output folder (default: the current folder; "
                                       "with --landmarks none: nothing is written)."),
    all_faces: bool = AllFacesOpt,
    landmarks: Path | None = typer.Option(None, "--landmarks", help="Landmarks of one face (.pts, .csv, .json) "
                                          "instead of detection."),
    image: Path | None = typer.Option(None, "--image", help="The photo of the --landmarks (its size, the "
                                 "overlay); only with --landmarks."),
    image_size: tuple[int, int] | None = ImageSizeOpt,
    scheme: str = SchemeOpt,
    same_person: bool = typer.Option(False, "--same-person", help="Every photo shows one person: one shared shape "
                                     "from all photos, then each photo fitted with it held (one photo: its plain "
                                     "fit)."),
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # the detection options
    max_pixels: int | None = MaxPixelsOpt,
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
    gltf: bool = typer.Option(False, "--gltf", help="Also write NAME_face{k}.morph.glb (units as morph targets)."),
    mesh_frame: str = MeshFrameOpt,
    openface: bool = OpenFaceOpt,
):
    """Fit CANDIDE-3 to the faces in photos (detected), or to given landmarks.

    \b
    candidefit fit IMAGE... [-o DIR] [--all-faces | --same-person] [--landmarks FILE] [--json]
    candidefit fit --landmarks FILE (--image IMAGE | --image-size W H) [--method M] [--json] [-o DIR]"""
    from candidefit.fit.result import MESH_FRAMES
    from candidefit.model.lookup import load_model
    from candidefit.photo.pipeline import FaceSearch

    if mesh_frame not in MESH_FRAMES:
        raise InputError(f"--mesh-frame must be one of {', '.join(MESH_FRAMES)}, got {mesh_frame!r}")
    check_gltf(gltf)
    images = _fit_photos(images, image, image_size, landmarks)
    if same_person:  # one photo given twice is one view of the person, not two (a plain fit keeps both)
        check_same_person(all_faces, landmarks)
        for line in repeated_inputs(images, used="used once"):
            warning_line(line)
        images = [Path(p) for p in unique_inputs(images)]
    detection.check()  # the same check, whatever the input
    m = load_model(model)
    chosen = check_scheme(scheme, m)
    options = fitting.options(chosen if landmarks is not None else None)
    _warn_ignored(detection, landmarks, scheme, all_faces, image_size is not None and max_pixels is not None)
    detect = landmarks is None
    out_dir = _fit_output_dir(output, detect, "--gltf" if gltf else "--openface" if openface else None)
    job = _PhotoJob(detection, detect, out_dir, not json_out, model=m, gltf=gltf, mesh_frame=mesh_frame,
                    openface=openface)
    inputs: list = images if images else [None]
    sources = [p if p is not None else landmarks for p in inputs]
    job.check_outputs(inputs, sources, landmarks)
    note_cold_kernels()
    fit_kw: dict = dict(landmarks=landmarks, scheme=scheme, options=options, image_size=image_size,
                        search=FaceSearch(all_faces, detection.min_score, max_pixels_limit(max_pixels)))
    if same_person:
        hold_shared_shape(job, images, fit_kw, m, text=not json_out)
    # photos by their stem; the --image-size form by the landmarks file's (einstein.pts -> einstein.json)
    job.run(inputs, sources, **fit_kw)
    if out_dir is None and images and job.fitted and not json_out:  # a photo given: files expected, as fit IMAGE
        stderr_line("candidefit: nothing written: with --landmarks, -o DIR writes NAME.json, the meshes and the "
                    "overlay")
    job.finish(json_out, "images")


def _fit_photos(images: list[Path] | None, image: Path | None, image_size: tuple[int, int] | None,
                landmarks: Path | None) -> list[Path]:
    """The photos of ``fit``, every combination of IMAGE, ``--image``, ``--image-size`` and
    ``--landmarks`` that does not fit refused."""
    photos = list(images or [])
    if image is not None:
        if photos:
            raise InputError("give the photo either as IMAGE or as --image, not both")
        if image_size is not None:
            raise InputError("give --image IMAGE or --image-size W H, not both (the photo has its own size)")
        photos = [image]
    if landmarks is None and image_size is not None:
        raise InputError("--image-size needs --landmarks (detection needs the photo itself)")
    if landmarks is None and image is not None:
        raise InputError("--image is the photo of --landmarks FILE; to detect the faces of a photo, give it as "
                         f"IMAGE: candidefit fit {image}")
    check_image_size(image_size)
    if landmarks is not None and len(photos) > 1:
        raise InputError(f"--landmarks holds one face of one photo, but {len(photos)} photos were given")
    if not photos and landmarks is None:
        raise InputError("give one or more photos, or --landmarks FILE with --image IMAGE or --image-size W H")
    if landmarks is not None and not photos and image_size is None:
        raise InputError("--landmarks needs the photo (--image IMAGE) or its size (--image-size W H)")
    return photos


def _warn_ignored(detection: Detection, landmarks: Path | None, scheme: str, all_faces: bool,
                  max_pixels: bool) -> None:
    """One warning line for the options ``fit`` does not use (detection's with ``--landmarks``, ...)."""
    from candidefit.cli.options import given_flags, ignored

    if landmarks is not None:  # the detection options given are not used
        also = ["--all-faces"] * all_faces + ["--max-pixels"] * max_pixels
        ignored([*given_flags(detection), *also], "--landmarks gives the points, nothing is detected" if not max_pixels
                else "--landmarks gives the points and --image-size the size: no photo is read")
    elif scheme != SchemeOpt.default:
        ignored(["--scheme"], f"the points of {detection.detector_name} are in its scheme "
                f"({detection.used()['scheme']}); --scheme is the scheme of --landmarks files")


def _fit_output_dir(output: Path | None, detect: bool, needs: str | None) -> Path | None:
    """The folder ``fit`` writes into, checked (None: ``--landmarks`` without ``-o``)."""
    from candidefit.photo.outputs import check_output_dir

    out_dir = output if output is not None else (Path(".") if detect else None)
    if needs is not None and out_dir is None:
        what = "NAME_face{k}.morph.glb" if needs == "--gltf" else "NAME.openface.csv"
        raise InputError(f"{needs} writes {what}: give the folder with -o DIR")
    if out_dir is not None:
        check_output_dir(out_dir)
    return out_dir


class _PhotoJob(_Tally):
    """``fit``'s and ``demo``'s work on photos: each fitted, checked, written and reported."""

    def __init__(self, detection: Detection, detect: bool, out_dir: Path | None, text: bool, **write_kw) -> None:
        super().__init__()
        self.detector = detection.detector() if detect else None
        self.used = detection.used() if detect else {}
        self.no_face_hint = detection.no_face_hint()
        self.out_dir, self.text, self.write_kw = out_dir, text, write_kw
        self.fitted: list = []  # (source, ImageFit) of each photo done

    def check_outputs(self, inputs: list, sources: list, landmarks: Path | None = None) -> None:
        """Refuse outputs that would replace an input or a file candidefit did not write."""
        from candidefit.photo.outputs import output_names, photo_set

        given = {**{f"inputs[{k}]": p for k, p in enumerate(inputs)}, "landmarks": landmarks}  # every photo's
        for name, _ in output_names([Path(p).stem for p in sources]):
            if self.out_dir is not None:
                photo_set(self.out_dir, name, given).check_owned()

    def run(self, inputs: list, sources: list, **fit_kw) -> None:
        """Fit ``inputs`` (paths; None: the ``--image-size`` form), named ``sources`` in messages."""
        from candidefit.photo.each import fit_each
        from candidefit.photo.outputs import output_names

        names = output_names([Path(p).stem for p in sources])
        notes = [{"notes": [note]} if note is not None and self.out_dir is not None else {} for _, note in names]

        def done(k: int, res):
            if notes[k]:  # said when that input is fitted, not all up front
                warning_line(f"{sources[k]}: {notes[k]['notes'][0]}")
            for w in res.warnings:  # of reading the photo (a transparent one), naming it
                warning_line(w)
            if not res.faces:
                raise InputError(flagged(f"no face found{res.no_face_reason() or self.no_face_hint}"), inputs[k])
            for j, face in enumerate(res.faces):  # its sanity-check warnings
                for w in face.result.warnings:
                    warning_line(f"{sources[k]}: face {j}: {w}")
            bad = [j for j, face in enumerate(res.faces) if not face.result.finite]
            if bad:
                raise FitError(f"face {', '.join(map(str, bad))}: the fit is not finite (NaN or inf); "
                               "nothing written for this input")
            extra = {**self.used, **notes[k], **self.extra}  # fit --same-person: its same_person in every JSON
            if self.out_dir is None:
                return res, versioned({**res.to_dict(), **extra})  # as NAME.json
            from candidefit.photo.outputs import write_outputs

            return res, write_outputs(res, self.out_dir, name=names[k][0], extra=extra, **self.write_kw)

        fits = fit_each(inputs, self.detector, done, model=self.write_kw["model"], **fit_kw)
        for k, (path, outcome) in enumerate(fits):
            if isinstance(outcome, Exception):
                hint = _not_a_photo_hint(sources[k]) if self.detector is not None else ""  # not --landmarks
                error_line(_input_error(sources[k], outcome) + hint)
                self.entries.append({"image": None if path is None else stored_path(path), "faces": [], **self.used,
                                     **notes[k], "error": str(outcome)})
                continue
            res, entry = outcome
            self.entries.append(entry)
            self.fitted.append((sources[k], res))
            if not self.text:
                continue
            what = (f"{len(res.faces)} face fitted to the given landmarks" if res.n_detected is None
                    else f"{len(res.faces)} of {counted(res.n_detected, 'face')} fitted")
            stdout_line(f"{sources[k]}: {what} in {res.timing['total']:.2f} s")  # the faces, the files written
            for j, face in enumerate(res.faces):
                stdout_line(_face_line(j, face))
            if self.out_dir is not None:
                o = entry["outputs"]
                stdout_line("  wrote " + ", ".join(str(p) for p in [*o["meshes"], *o.get("gltf", []),
                                                                    o.get("openface"), o["overlay"], o["json"]] if p))


@interruptible("a video in progress keeps its frames done, in the files the line above names (no line: none began)")
@output_kept_only_if_written
@shared_options()
def track(
    videos: list[Path] | None = typer.Argument(None, help="Video files (mp4, avi, mov, mkv...).", show_default=False),
    source: str | None = typer.Option(None, "--source", help="Live input instead: a camera number, a stream URL or a "
                                      "video path (one line per frame)."),
    output: Path = typer.Option(Path("."), "-o", "--output", help="Folder of NAME_track.csv and NAME_overlay.mp4."),
    smooth: float | None = typer.Option(None, "--smooth", help="Smoothing factor of the action parameters in (0, 1] "
                                        "(default 1 = none)."),
    settle_frames: int = typer.Option(10, "--settle-frames",  # = tracking.SHAPE_SETTLE_FRAMES
                                      help="Frames whose median shape the later frames share."),
    share_shape: bool = typer.Option(True, "--share-shape/--no-share-shape", help="Fix the shape once settled."),
    identity: str | None = typer.Option(None, "--identity", help="How the shape is fixed: auto, frames:N or a fit "
                                        "JSON FILE (default: the median of the settle frames' shapes)."),
    warm_start: bool = typer.Option(True, "--warm-start/--no-warm-start", help="Start each fit from the last cold "
                                    "fit's (checked)."),
    detect_every: int = typer.Option(30, "--detect-every", min=1, help="Detect every N frames while the face is "
                                     "tracked (at once when lost)."),  # = warmstart.DETECT_EVERY_DEFAULT
    video_out: bool = typer.Option(True, "--video/--no-video", help="Write the overlay video."),
    max_frames: int | None = MaxFramesOpt,
    progress: bool = ProgressOpt,
    fitting: Fitting = Fitting(),  # the fitting options (cli/options.py)
    detection: Detection = Detection(),  # the detection options
    model: Path | None = ModelOpt,
    json_out: bool = JsonOpt,
    columns: str = typer.Option("long", "--columns", help="Column names: long (yaw_deg) or short (SU0, AUV11)."),
    openface: bool = OpenFaceOpt,
    gltf: bool = typer.Option(False, "--gltf", help="Also write NAME_track.glb (a keyframe per frame)."),
):
    """Fit every frame of videos; write a per-frame table and an overlay video."""
    videos = _track_videos(videos, source)  # a bad --source is refused before the fitting code loads
    from candidefit.model.lookup import load_model
    from candidefit.photo.outputs import check_output_dir, output_names
    from candidefit.photo.tracking import TrackOptions

    TrackOptions(settle_frames, smooth=smooth, columns=columns).checked()  # before any video is opened
    check_gltf(gltf)
    options = fitting.options()
    m = load_model(model)
    held, settles = parse_identity(identity, settle_frames, share_shape, m)
    check_output_dir(output)
    how = TrackOptions(settles or settle_frames, share_shape, warm_start, smooth, detect_every, detection.min_score,
                       max_frames, video_out, columns, openface, gltf, identity=held)
    job = _TrackJob(lambda: detection.detector(tracking=True), source, json_out, model=m, options=options,
                    track=how, output=output, progress=progress and not json_out and source is None)
    note_cold_kernels()
    try:
        for video, (name, note) in zip(videos, output_names([Path(v).stem for v in videos]), strict=True):
            job.run(video, name, note)  # one iteration per video
    except KeyboardInterrupt as exc:  # --json: the partial summary is still the one object
        job.finish_interrupted(json_out, "videos", len(videos), exc)
        raise
    job.finish(json_out, "videos")


def _track_videos(videos: list[Path] | None, source: str | None) -> list[Path]:
    """The videos of ``track``: the files, or the one ``--source`` (checked before the fitting code loads)."""
    from candidefit.photo.live import check_source, source_name

    if source is not None and videos:
        raise InputError("give video files or --source, not both")
    if source is None and not videos:
        raise InputError("give one or more video files, or --source CAMERA|URL|FILE")
    if source is None:
        return list(videos or [])
    check_source(source)
    return [Path(source_name(source))]


class _TrackJob(_Tally):
    """``track``'s work on one video after another (a fresh tracker for each)."""

    def __init__(self, new_detector: Callable[[], object], source: str | None, json_out: bool, *,
                 model, options, track, output: Path, progress: bool) -> None:
        super().__init__()
        self.new_detector, self.source, self.json_out = new_detector, source, json_out
        self.model, self.options, self.track, self.output, self.progress = model, options, track, output, progress
        self.detector = new_detector()  # bad settings: exit 2, before any video is opened

    def run(self, video: Path, name: str, note: str | None) -> None:
        from candidefit.photo.live import source_record

        entry: dict = versioned({"video": stored_path(video) if self.source is None else source_record(self.source)})
        try:
            if note is not None:
                warning_line(f"{video}: {note}")
                entry["notes"] = [note]
            if self.entries:  # a fresh tracker for every video
                self.detector = self.new_detector()
            res = self._track(video, name, entry)
            entry.update(_track_entry(res))
            self._check(video, res)
            if not self.json_out:
                files = [*res.files["table"], *(res.files[k] for k in ("video", "openface", "gltf")
                                                if res.files.get(k)), res.files["json"]]
                skipped = f" ({res.n_not_scanned} not scanned while no face was found)" * bool(res.n_not_scanned)
                stdout_line(f"{video}: face in {res.n_found} of {res.n_frames} frames{skipped}{_held_focal(res)}; "
                            "wrote "
                            + ", ".join(files))
        except Exception as exc:  # noqa: BLE001 - reported against this video; the batch goes on
            live = self.source is not None and getattr(exc, "param", None) == "source"  # names --source, not a file
            error_line(cli_message(exc) if live else _input_error(video, exc))
            entry["error"] = str(exc)
        except KeyboardInterrupt as exc:  # the entry says so (the partial summary when the frames were kept)
            kept = getattr(exc, "partial", None)
            if kept is not None:  # its frames done were kept: say so, then stop
                entry.update(_track_entry(kept))
                self._check(video, kept)
            entry.setdefault("complete", False)
            entry.setdefault("interrupted_by", signal_of(exc).name)
            raise
        finally:
            self.entries.append(entry)

    def _track(self, video: Path, name: str, entry: dict):
        """:func:`candidefit.photo.tracking.track_video` of one video; live (``--source``, no
        ``--json``) one line per frame instead of the bar."""
        from candidefit.photo.live import open_source, pose_line
        from candidefit.photo.tracking import track_video

        names = self.model.animation_unit_names
        live = self.source is not None and not self.json_out
        with ProgressBar("tracking", "frames", decimals=2) as bar:
            return track_video(video, self.detector, self.output, model=self.model, options=self.options,
                               track=replace(self.track, name=name, manifest=dict(entry)),  # video, notes
                               progress=bar if self.progress else None,
                               on_frame=(lambda index, face: stdout_line(pose_line(index, face, names))) if live
                               else None, frames=None if self.source is None else open_source(self.source))

    @staticmethod
    def _check(video: Path, res) -> None:
        """The warning lines of a tracked video (or of what an interrupted one kept)."""
        from candidefit.photo.rows import frame_warnings

        by_code = frame_warnings(res.rows)
        if by_code:
            warning_line(f"{video}: sanity-check warnings on {sum(1 for r in res.rows if r.get('warnings'))} of "
                         f"{res.n_frames} frames (" + ", ".join(f"{c} {len(f)}" for c, f in by_code.items()) + ")")
        for w in res.warnings:  # each naming the video
            warning_line(w if w.startswith(f"{video}:") else f"{video}: {w}")
        if not res.complete:
            extra = [res.files[k] for k in ("openface", "gltf") if res.files.get(k)]  # asked for, partial too
            written = (res.files["table"] + extra + [res.files["json"]]) if res.files["json"] else []
            stderr_line(f"{video}: interrupted after {res.n_frames} frames; "
                        + (f"wrote {', '.join(written)} (complete: false)" if written else "nothing written"))


def _track_entry(res) -> dict:
    """A tracked video's summary with the files of its manifest ``NAME_track.json``."""
    d = res.summary()
    files = d["outputs"]
    if files.get("json"):
        import json
        from contextlib import suppress

        with suppress(OSError, ValueError, KeyError):  # the manifest as written is what counts; else the summary's
            d["outputs"] = json.loads(Path(files["json"]).read_text(encoding="utf-8"))["outputs"]
    return d


def _held_focal(res) -> str:
    """``; focal length F px held (from N frames)`` for a pinhole track that estimated it, else ""."""
    held = res.settings.get("focal_frames")
    if not held or res.options is None or not res.options.focal_length:
        return ""
    return f"; focal length {res.options.focal_length:.0f} px held (from {len(held)} frames)"


def find_demo_images() -> Path:
    """The folder of the demo photos: ``$CANDIDEFIT_SHARED/images`` when the variable is set (only
    it, as ``evaluate real``), else ``../shared/images`` beside the checkout or the current folder
    (none: an InputError)."""
    from candidefit.util.paths import in_source_checkout, shared_dir

    env = env_shared("images")
    if env is not None:
        return env
    beside = [shared_dir() / "images"] if in_source_checkout() else []  # an installed copy: no checkout beside
    candidates = [*beside, Path.cwd().parent / "shared" / "images", Path.cwd() / "shared" / "images"]
    for c in candidates:
        if any((c / n).is_file() for n in DEMO_IMAGES):
            return c
    raise InputError("demo photos not found; looked in " + ", ".join(str(c) for c in candidates)
                     + " (set CANDIDEFIT_SHARED or use --images DIR)")


@interruptible()
@output_kept_only_if_written
@shared_options()
def demo(
    output: Path = typer.Option(Path("candidefit-demo"), "-o", "--output", help="Folder of the overlays and JSON."),
    images_dir: Path | None = typer.Option(None, "--images", help="Folder of the demo photos (default "
                                           "$CANDIDEFIT_SHARED/images, else ../shared/images beside the "
                                           "checkout or the current folder)."),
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
    job = _PhotoJob(detection, True, output, False, model=m)
    photos = [folder / n for n in names]
    job.check_outputs(photos, photos)
    note_cold_kernels()
    job.run(photos, photos, options=options,
            search=FaceSearch(min_score=detection.min_score, max_pixels=max_px))  # four photos, the default pick
    if json_out:
        _print_json({"output": str(output), **job.used, "images": job.entries})
    elif job.fitted:  # no table when no photo was fitted (each one's error line says why)
        from candidefit.photo.live import ypr_text

        rows = []
        for path, res in job.fitted:
            r = res.faces[0].result
            rows.append([Path(path).name, f"{len(res.faces)} of {res.n_detected}", ypr_text(r, " / "),
                         f"{r.diagnostics.reprojection_rmse_px:.2f}", str(r.diagnostics.e_flip),
                         f"{res.timing['total']:.2f}"])
        console().print(table(f"candidefit demo ({options.method}, {detection.detector_name}) -> {output}",
                              ["image", "faces", "yaw/pitch/roll (deg)", "rmse (px)", "e_flip", "time (s)"], rows))
        stdout_line(f"overlays and JSON in {output}/ (NAME_overlay.png, NAME.json)")
    job.finish(False, "images")


def _demo_photos(images_dir: Path | None) -> tuple[Path, list[str]]:
    """The folder of ``demo``'s photos and the names of those of :data:`DEMO_IMAGES` in it."""
    folder = images_dir if images_dir is not None else find_demo_images()
    given = "--images" if images_dir is not None else "CANDIDEFIT_SHARED"
    if not folder.exists():
        raise InputError(f"{given}: no such folder", folder)
    if not folder.is_dir():
        raise InputError(f"{given}: not a folder", folder)
    names = [n for n in DEMO_IMAGES if (folder / n).is_file()]
    if not names:
        raise InputError(f"{given}: none of the demo photos {', '.join(DEMO_IMAGES)} is in the folder", folder)
    return folder, names
