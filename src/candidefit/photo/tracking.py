"""Tracking a video: :func:`track_video` fits every frame (:mod:`candidefit.photo.warmstart`) and
writes the per-frame table, the overlay video and ``NAME_track.json`` as one output set
(docs/tracking.md)."""

from __future__ import annotations

import signal
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from candidefit._version import versioned
from candidefit.errors import InputError, whole_number
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import Experiment, FitOptions, _real_option, merge_options
from candidefit.fit.person import PersonView, spread_views
from candidefit.fit.result import FitResult
from candidefit.io.fileset import FileSet
from candidefit.io.gltf import track_glb_bytes
from candidefit.io.tables import TABLE_NAMINGS, have_pyarrow, short_table, write_table_files
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.photo.detect import NMS_IOU, BoxLandmarker, box_iou
from candidefit.photo.imaging import VideoOverlayWriter, draw_overlay, is_image_name, iter_video_frames, mesh_edges
from candidefit.photo.openface import openface_columns, openface_csv, openface_row, with_video_neutral
from candidefit.photo.outputs import _owned_by, check_output_dir, output_name, write_set_file
from candidefit.photo.pipeline import FaceFit, FrameStart, ImageFit, checked_detector
from candidefit.photo.rows import frame_row, frame_warnings, se_columns, table_columns
from candidefit.photo.warmstart import (
    DETECT_EVERY_DEFAULT,
    FOCAL_FRAMES,
    FOCAL_LOOKAHEAD,
    ExponentialSmoother,
    RedetectionPolicy,
    WarmStartGuard,
    _refit_cold,
    fit_tracked_frame,
    held_focal,
    needs_focal,
    plausible_focal,
)
from candidefit.util.atomic import write_file
from candidefit.util.jsonable import to_jsonable
from candidefit.util.paths import stored_path
from candidefit.util.signals import Interrupted, signal_of

__all__ = ["TrackOptions", "TrackResult", "track_video", "SHAPE_SETTLE_FRAMES"]

#: Frames whose shape parameters are pooled (median) before the shape is fixed in tracking.
SHAPE_SETTLE_FRAMES = 10
#: ``identity="auto"``: the keyframes are picked among this many times ``settle_frames`` frames.
AUTO_POOL = 3


@dataclass(frozen=True)
class TrackOptions:
    """How :func:`track_video` tracks and what it writes.

    ``settle_frames``: frames with a face whose median shape is then fixed (``share_shape``);
    ``warm_start``: once the shape is fixed, start each fit from the last cold fit; ``smooth``: α in
    (0, 1] of the :class:`ExponentialSmoother` of the actions; ``detect_every``: frames from one face
    detection to the next while tracked; ``min_score``: as for :func:`fit_image`; ``columns``:
    ``'long'`` or ``'short'`` names in the table files; ``openface`` / ``gltf``: also write
    ``NAME_track.openface.csv`` / ``NAME_track.glb``; ``name``: the output name (default the video's
    stem); ``manifest``: keys written into ``NAME_track.json``; ``identity``: how the shape is
    fixed: the median of the first ``settle_frames`` frames' shapes (None), their joint fit
    (``"joint"``), the joint fit of ``settle_frames`` keyframes far apart in pose and expression
    among the first :data:`AUTO_POOL` × ``settle_frames`` (``"auto"``), or this shape (14 numbers)
    from the first frame.

    >>> TrackOptions(settle_frames=2).warm_start
    True
    """

    settle_frames: int = SHAPE_SETTLE_FRAMES
    share_shape: bool = True
    warm_start: bool = True
    smooth: float | None = None
    detect_every: int = DETECT_EVERY_DEFAULT
    min_score: float | None = None
    max_frames: int | None = None
    write_video: bool = True
    columns: str = "long"
    openface: bool = False
    gltf: bool = False
    name: str | None = None
    manifest: dict[str, Any] | None = None
    identity: Any = None

    def checked(self) -> TrackOptions:
        """These options; InputError naming the first field of a wrong type or out of range."""
        for flag in ("share_shape", "warm_start", "write_video", "openface", "gltf"):
            if not isinstance(getattr(self, flag), bool):
                raise InputError(f"{flag} must be True or False, got {getattr(self, flag)!r}", param=flag)
        for count in ("settle_frames", "detect_every", "max_frames"):
            if not (count == "max_frames" and self.max_frames is None):  # None: every frame
                whole_number(getattr(self, count), count)
        if self.columns not in TABLE_NAMINGS:
            raise InputError(f"columns must be {' or '.join(TABLE_NAMINGS)}, got {self.columns!r}", param="columns")
        for number in ("smooth", "min_score"):
            if getattr(self, number) is not None:
                _real_option(getattr(self, number), number)
        if self.smooth is not None:
            ExponentialSmoother(self.smooth)  # its check, naming smooth
        name = self.name
        if name is not None and (not isinstance(name, str) or name in ("", ".", "..")
                                 or any(c in name for c in "/\\\0")):
            raise InputError(f"name must be a plain file name (no folder), got {name!r}", param="name")
        if self.identity is not None and not self.share_shape:
            raise InputError("identity holds one shape for the whole video, and share_shape=False fixes none: "
                             "drop one of them", param="identity")
        if self.manifest is not None and not (isinstance(self.manifest, dict)
                                              and all(isinstance(k, str) for k in self.manifest)):
            raise InputError(f"manifest must be a dict of str keys or None, got {self.manifest!r}", param="manifest")
        return self


@dataclass(frozen=True, eq=False)
class TrackResult:
    """What :func:`track_video` did: the per-frame ``rows`` (:func:`frame_row`) and ``columns``; the
    shared ``shape`` once settled; ``files`` (``name``, ``table``, ``video``, ``json``, ``openface``,
    ``gltf``); ``warnings``; the OpenFace CSV's rows (``openface_table``; empty unless
    ``TrackOptions.openface``); the frames whose warm start was rejected (``warm_start_rejected``)
    or that were detected ahead of the schedule (``redetected``), each with the reason; the frames
    from which another face was tracked (``face_changed``: none detected overlapped the last box);
    ``complete`` (False: interrupted, by the signal ``interrupted``); the seconds per stage
    (``timing``); the ``detect_every`` and ``smooth`` used, the model's fingerprint, the fit
    ``options`` and the ``settings`` (:meth:`_FrameLoop.settings`)."""

    rows: list
    columns: list
    shape: np.ndarray | None
    files: dict
    warnings: list
    warm_start_rejected: list = field(default_factory=list)
    complete: bool = True
    interrupted: int | None = None
    redetected: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    detect_every: int = 1
    smooth: float | None = None
    model_fingerprint: str | None = None
    options: FitOptions | None = None
    openface_table: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    face_changed: list = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return len(self.rows)

    def to_gltf(self, path: str | Path, model: CandideModel | None = None) -> Path:
        """Write the track as glTF 2.0 binary (``.glb``) atomically (:func:`candidefit.io.gltf.track_glb_bytes`);
        InputError without a face or pygltflib."""
        return write_file(path, track_glb_bytes(given_model(model), self.rows, self.shape))

    @property
    def n_found(self) -> int:
        return sum(1 for r in self.rows if r["face_found"])

    @property
    def n_not_scanned(self) -> int:
        """Frames not looked at while no face was found (``face_found`` and ``detected`` False)."""
        return sum(1 for r in self.rows if not r["face_found"] and not r.get("detected"))

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (``NAME_track.json``): version, settings, options, frame counts, the
        shared ``shape`` by unit name, ``timing``, ``outputs``, warnings (``frame_warnings``: the
        frames by sanity-check code)."""
        fps = {k: (self.n_frames / v if v > 0 else None) for k, v in self.timing.items() if v is not None}
        names = [c[len("shape:"):] for c in self.rows[0] if c.startswith("shape:")] if self.rows else []
        shape = None if self.shape is None or not names else dict(zip(names, self.shape.tolist(), strict=True))
        return to_jsonable(versioned({**self.settings, "model_fingerprint": self.model_fingerprint,
                       "options": None if self.options is None else self.options.to_dict(),
                       "frames": self.n_frames, "frames_with_face": self.n_found,
                       "complete": self.complete,
                       "interrupted_by": None if self.interrupted is None else signal.Signals(self.interrupted).name,
                       "frames_warm_started": sum(1 for r in self.rows if r.get("warm_start")),
                       "warm_start_rejected": len(self.warm_start_rejected),
                       "warm_start_rejected_frames": [k for k, _ in self.warm_start_rejected],
                       "detect_every": self.detect_every, "smooth": self.smooth,
                       "frames_detected": sum(1 for r in self.rows if r.get("detected")),
                       "frames_not_scanned": self.n_not_scanned,
                       "redetected_frames": [k for k, _ in self.redetected],
                       "face_changed_frames": list(self.face_changed),
                       "frames_with_warnings": sum(1 for r in self.rows if r.get("warnings")),
                       "frame_warnings": frame_warnings(self.rows),
                       "timing": {"seconds": self.timing, "frames_per_second": fps},
                       "shape": shape,
                       "outputs": self.files, "warnings": self.warnings}))


def track_video(
    video: str | Path,
    detector,
    out_dir: str | Path,
    *,
    model: CandideModel | None = None,
    options: FitOptions | None = None,
    track: TrackOptions | None = None,
    progress: Callable[[int, int | None], None] | None = None,
    on_frame: Callable[[int, FaceFit | None], None] | None = None,
    frames=None,
    **fit_kwargs,
) -> TrackResult:
    """Fit every frame of a video; write ``NAME_track.csv`` (+ ``.parquet``), ``NAME_overlay.mp4``
    and ``NAME_track.json`` as one set (warm starts and re-detection: docs/tracking.md).

    ``model``, ``options``, ``fit_kwargs`` as for :func:`fit_image` (``fit_kwargs`` may also hold
    ``experiment``, :class:`~candidefit.fit.options.Experiment`); ``progress(done, total)`` with 0
    before the first frame, then after each (``total`` None if unknown); ``on_frame(index, face)``
    after each (``face`` None without one); ``frames``: frames already opened
    (:func:`candidefit.photo.live.open_source`), ``video`` then only names the run. Interrupted
    (KeyboardInterrupt, or SIGTERM inside :func:`candidefit.util.signals.signals_raise`), the frames
    done are committed as the set ``NAME_track.partial.json`` (no video) and the interruption raised
    (SIGTERM: :class:`~candidefit.util.signals.Interrupted`) with their TrackResult as ``partial``.
    InputError for a photo, a missing, corrupt or empty video, one without a face in any frame, bad
    options, an output folder that cannot be written, or an overlay video that reads back short
    (nothing of the set is then written).
    """
    model = given_model(model)
    experiment = fit_kwargs.pop("experiment", None)
    opts = merge_options(options, fit_kwargs)
    if track is not None and not isinstance(track, TrackOptions):
        raise InputError(f"track must be a TrackOptions, e.g. TrackOptions(max_frames=5), got {type(track).__name__}",
                         param="track")
    track = (track if track is not None else TrackOptions()).checked()
    hooks = {"progress": (progress, "progress(done, total)"), "on_frame": (on_frame, "on_frame(index, face)")}
    for name, (hook, call) in hooks.items():
        if hook is not None and not callable(hook):
            raise InputError(f"{name} must be a callable {call} or None, got {hook!r}", param=name)
    checked_detector(detector)  # before the output folder is made
    identity = _check_identity(track.identity, model)
    every = track.detect_every if isinstance(detector, BoxLandmarker) else 1  # else: only scans
    video = Path(video)
    if frames is None and is_image_name(video) and video.is_file():  # as fit_image refuses a video
        raise InputError("a photo, not a video: fit_image (candidefit fit) fits photos", path=video)
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        frames = iter_video_frames(video) if frames is None else frames  # raises on a missing/corrupt video
        if every != track.detect_every and track.detect_every != DETECT_EVERY_DEFAULT:
            warnings.warn(f"detect_every {track.detect_every} is not used: the detector "
                          f"{_detector_name(detector)} places no "
                          "landmarks in a known box, so it detects on every frame", UserWarning, stacklevel=2)
        fps, total, max_frames = frames.fps, frames.frame_count, track.max_frames
        out_dir = check_output_dir(out_dir)
        stem = track.name if track.name is not None else output_name(video.stem)[0]
        loop = _FrameLoop(detector, model, opts, RedetectionPolicy(every, fps), track, identity, experiment)
        out = None
        try:  # whatever ends the run before its commit (a signal at any point), no temporary file stays
            out = _TrackWriter(video, out_dir, stem, fps, model, track)
            expected = total if max_frames is None else min(total or max_frames, max_frames)
            interrupted = _run_frames(loop, out, frames, max_frames, expected, progress, on_frame)
        except BaseException:
            if out is not None:
                out.fset.discard()
            raise
        loop.warn_unsettled(interrupted, video)
        if track.write_video and interrupted is None:
            _warn_variable_rate(video, [r["time_s"] for r in loop.rows], fps)
        result = out.commit(loop, wlist, interrupted)
        if not result.complete:  # kept, and the interruption goes on to the caller
            raise _interruption(result)
        return result


def _interruption(result: TrackResult) -> KeyboardInterrupt:
    """What an interrupted :func:`track_video` raises, ``partial`` the frames it kept: for SIGINT a
    plain KeyboardInterrupt (a script stopped by it exits 130, as for any Ctrl-C), else
    :class:`~candidefit.util.signals.Interrupted`."""
    signum = result.interrupted or signal.SIGINT
    exc = KeyboardInterrupt() if signum == signal.SIGINT else Interrupted(signum)
    exc.partial = result  # type: ignore[attr-defined]  # the one attribute a caller reads
    return exc


#: Frame intervals that spread by more than this fraction of their median (+ 1 ms of timestamp
#: rounding) are a variable frame rate.
VFR_SPREAD = 0.1


def _warn_variable_rate(video: Path, times: list[float], fps: float) -> None:
    """A warning when the frames' intervals (``times``, seconds) vary by more than :data:`VFR_SPREAD`:
    the overlay video is written at the constant rate ``fps``, out of step with the video."""
    t = np.array(times, dtype=float)
    t = t[np.isfinite(t)]
    dt = np.diff(t)
    if len(dt) < 2 or dt.max() - dt.min() <= VFR_SPREAD * float(np.median(dt)) + 1e-3:
        return
    mean = f"{len(dt) / (t[-1] - t[0]):.3g} fps" if t[-1] > t[0] else "unknown"
    warnings.warn(f"{video}: the frame intervals vary from {1e3 * dt.min():.1f} to {1e3 * dt.max():.1f} ms (a "
                  f"variable frame rate): the overlay video is written at the container's constant {fps:.3g} fps "
                  f"(the frames' mean rate is {mean}), so it does not keep their times; the table's time_s does",
                  stacklevel=2)


def _detector_name(detector) -> str:
    """How the manifest and the warnings name a detector: its ``name``, else its class."""
    return getattr(detector, "name", type(detector).__name__)


def _check_identity(identity, model: CandideModel):
    """``identity`` of :func:`track_video` checked: None, "joint", "auto" or a finite shape."""
    if identity is None or (isinstance(identity, str) and identity in ("joint", "auto")):
        return identity
    shape = np.asarray(identity, dtype=float) if not isinstance(identity, str) else np.zeros(0)
    if shape.shape != (model.n_shape_units,) or not np.all(np.isfinite(shape)):
        raise InputError(f"identity must be 'joint', 'auto' or {model.n_shape_units} finite shape parameters, "
                         f"got {identity!r}", param="identity")
    return shape


def _run_frames(loop: _FrameLoop, out: _TrackWriter, frames, max_frames: int | None, expected: int | None,
                progress: Callable[[int, int | None], None] | None,
                on_frame: Callable[[int, FaceFit | None], None] | None) -> int | None:
    """The frame loop of :func:`track_video`: fit each frame (``loop``), write its overlay
    (``out``), report it. Returns the signal number when interrupted (KeyboardInterrupt), else
    None; on another exception the output set is discarded and the exception raised."""
    progress = progress or (lambda done, total: None)
    try:
        progress(0, expected)
        for index, t_s, frame in _focal_first(loop, frames, max_frames, out.video):
            if max_frames is not None and index >= max_frames:
                break
            face, animation = loop.step(index, t_s, frame)
            out.write(frame, face, animation)
            if on_frame is not None:
                on_frame(index, face)
            loop.settle()
            progress(len(loop.rows), expected)
        if loop.rows and not any(r["face_found"] for r in loop.rows):  # no result: the earlier set stays
            raise InputError(f"no face found in any of {len(loop.rows)} frames; nothing written", out.video)
    except BaseException as exc:  # an error: raised (track_video discards the set)
        out.abort(exc)
        if not isinstance(exc, KeyboardInterrupt):
            raise
        return int(signal_of(exc))  # SIGINT (SIGTERM too, inside signals_raise)
    finally:
        frames.close()
    return None


def _focal_first(loop: _FrameLoop, frames, max_frames: int | None, video: Path):
    """``frames``, read ahead (:meth:`_FrameLoop.hold_focal`) until the loop holds its focal length
    when it needs one, then as they come."""
    frames = iter(frames)
    while loop.needs_focal:
        lead = loop.hold_focal(frames, max_frames, video)
        yield from lead
        if not lead or (max_frames is not None and lead[-1][0] >= max_frames):
            return
    yield from frames


class _FrameLoop:
    """What :func:`track_video` carries from frame to frame: the previous result (the warm
    start), the guard, the shapes pooled until the shape is fixed, the smoother, the rows, the
    frames rejected or re-detected, and the seconds per stage."""

    def __init__(self, detector, model: CandideModel, options: FitOptions, policy: RedetectionPolicy,
                 track: TrackOptions, identity=None, experiment: Experiment | None = None) -> None:
        self.detector, self.model, self.options, self.policy = detector, model, options, policy
        self.smoother = ExponentialSmoother(track.smooth) if track.smooth is not None else None
        self.warm_start, self.min_score = track.warm_start, track.min_score
        self.settle_frames = track.settle_frames if track.share_shape else None
        self.rows: list[dict] = []
        #: the OpenFace CSV's columns, [] when it is not asked for (no OpenFace rows then)
        self.openface_columns = openface_columns(getattr(detector, "scheme", "ibug68")) if track.openface else []
        self.openface: list[dict] = []
        self.actions: list[np.ndarray | None] = []  # with openface: each frame's actions as written (None: no face)
        #: how the shape is fixed (track_video's identity): None, "joint", "auto", or a shape held now
        self.identity = identity if isinstance(identity, str) else None
        self.given: np.ndarray | None = identity if isinstance(identity, np.ndarray) else None
        self.fixed_shape = self.given
        self.views: list[tuple[int, FaceFit, tuple[int, int]]] = []  # the frames pooled until the shape is fixed
        self.scheme: str | None = None  # the first face's landmark scheme
        self.previous: FitResult | None = None
        self.guard = WarmStartGuard()
        self.fitters = Fitters(model, experiment)  # one precomputed setup for all frames
        self.rejected: list[tuple[int, str]] = []
        self.redetected: list[tuple[int, str]] = []
        self.changed: list[int] = []  # the frames where another face was taken (no detection overlapped)
        self.stages = {"detection": 0.0, "landmarks": 0.0, "fit": 0.0, "total": 0.0}
        self.t_start = time.perf_counter()
        self.needs_focal = needs_focal(options)  # a pinhole camera: its focal length held (hold_focal)
        self.focal_frames: list[int] | None = None  # the frames the held focal length came from

    def hold_focal(self, frames, max_frames: int | None, video: Path) -> list[tuple[int, float, np.ndarray]]:
        """Read frames, each fitted cold with its own shape (or the given identity's), until
        :data:`FOCAL_FRAMES` fits are plausible (:func:`plausible_focal`), :data:`FOCAL_LOOKAHEAD`
        frames were read or ``max_frames``, and hold the focal length :func:`held_focal` makes of
        their finite faces for the whole track (a warning naming ``video`` when it is at a bound).
        Returns the frames read (kept to be fitted again); none with a face: the next call reads on."""
        track = TrackOptions(share_shape=False, warm_start=False, min_score=self.min_score)
        policy = RedetectionPolicy(self.policy.every, self.policy.fps)
        probe = _FrameLoop(self.detector, self.model, self.options, policy, track,
                           self.given)  # a given identity's shape, else each frame its own
        probe.fitters = self.fitters
        lead: list[tuple[int, float, np.ndarray]] = []
        faces: list[tuple[int, FaceFit]] = []
        for index, t_s, frame in frames:
            lead.append((index, t_s, frame))
            if max_frames is not None and index >= max_frames:
                break
            face, _ = probe.step(index, t_s, frame)
            faces += [(index, face)] if face is not None and face.result.finite else []
            if sum(plausible_focal(f) for _, f in faces) >= FOCAL_FRAMES or len(lead) >= FOCAL_LOOKAHEAD:
                break
        _add_timing(self.stages, probe.stages)
        if faces:
            focal, self.focal_frames, warning = held_focal(faces, (lead[0][2].shape[1], lead[0][2].shape[0]))
            self.options, self.needs_focal = replace(self.options, focal_length=focal), False
            if warning is not None:
                warnings.warn(f"{video}: {warning}", stacklevel=2)
        return lead

    def step(self, index: int, t_s: float, frame: np.ndarray) -> tuple[FaceFit | None, np.ndarray | None]:
        """Fit frame ``index`` and append its row. Returns its face (None: no face) and its
        smoothed actions (None: not smoothed)."""
        fit, warm, reason, detected = self._fit(index, frame)
        face = fit.faces[0] if fit.faces else None
        self.previous = face.result if face is not None else None
        if reason is not None:
            self.rejected.append((index, reason))
        animation = animation_se = None
        if face is not None:
            self.scheme = self.scheme or face.scheme.name
            self.guard.record(face)
            if self.fixed_shape is None:
                self.views.append((index, face, (frame.shape[1], frame.shape[0])))
            animation, animation_se = self._smoothed(face.result.parameters)
        else:
            self.guard.reset()
            if self.smoother is not None:
                self.smoother.reset()
        self.rows.append(frame_row(self.model, index, t_s, face, animation,
                                   shape_fixed=self.fixed_shape is not None, warm_start=warm, detected=detected))
        if animation_se is not None:
            self.rows[-1].update(zip(se_columns(self.model)[self.model.n_shape_units:], animation_se.tolist(),
                                     strict=True))
        if self.openface_columns:  # only for the OpenFace CSV asked for (about 3% of a frame's time)
            self.openface.append(openface_row(self.model, self.openface_columns, index, t_s, face, animation=animation))
            self.actions.append(None if face is None else face.result.parameters.a if animation is None else animation)
        return face, animation

    def _smoothed(self, parameters) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The smoothed actions and their standard errors (None, None: not smoothed). The SEs are
        smoothed as the actions are: the SD of a weighted mean is at most the weighted mean of the
        SDs, whatever the frames' correlation, so that bound is what the ``_se`` columns give."""
        if self.smoother is None:
            return None, None
        n = self.model.n_animation_units
        se = parameters.se[-n:] if parameters.se is not None else np.full(n, np.nan)
        both = self.smoother(np.concatenate([parameters.a, se]))
        return both[:n], both[n:]

    def settings(self) -> dict[str, Any]:
        """What ``NAME_track.json`` records of how the video was tracked: the ``detector`` (its
        ``name``, else its class), the landmark ``scheme``, its ``detect_scale`` (None: it has none),
        the ``identity`` (None: the median; ``"joint"``, ``"auto"``, or the given shape by unit name),
        the ``settle_frames`` (None: no shape pooled) and the frames a pinhole camera's held focal
        length was estimated on (``focal_frames``; None: given, or not a pinhole camera)."""
        given = None if self.given is None else dict(zip(self.model.shape_unit_names, self.given.tolist(), strict=True))
        return {"detector": _detector_name(self.detector), "scheme": self.scheme,
                "detect_scale": getattr(self.detector, "detect_scale", None),
                "identity": self.identity if given is None else given,
                "settle_frames": self.settle_frames if given is None else None, "focal_frames": self.focal_frames}

    def settle(self) -> None:
        """After a frame is written: fix the shape once ``settle_frames`` frames had a face; the
        seconds so far."""
        pool = self._pool()
        if pool is not None and self.fixed_shape is None and len(self.views) >= pool:
            shapes = [f.result.parameters.s for _, f, _ in self.views]
            self.fixed_shape = np.median(np.array(shapes), axis=0) if self.identity is None else self._joint()
            self.guard.anchor = None  # the next frame is fitted cold with this shape: the new anchor
        self.stages["total"] = time.perf_counter() - self.t_start

    def _pool(self) -> int | None:
        """The frames with a face the shape is fixed from (None: not shared)."""
        return self.settle_frames * (AUTO_POOL if self.identity == "auto" else 1) if self.settle_frames else None

    def warn_unsettled(self, interrupted: int | None, video: Path) -> None:
        """A warning when a run that shares a shape went to its end without fixing it (fewer frames
        with a face than it pools)."""
        pool = self._pool()
        if pool is not None and self.fixed_shape is None and interrupted is None:
            why = f" (auto: {self.settle_frames} keyframes among the first {pool})" * (self.identity == "auto")
            n = len(self.views)
            warnings.warn(f"{video}: the shape was never fixed: {n} frame{'s' * (n != 1)} with a face, {pool} "
                          f"needed{why}; each frame kept its own shape", stacklevel=2)

    def _joint(self) -> np.ndarray:
        """The shape of the pooled frames fitted jointly (``"auto"``: of keyframes far apart in
        pose and expression, :func:`candidefit.fit.person.spread_views`)."""
        views = self.views
        if self.identity == "auto" and self.settle_frames is not None:
            views = [views[k] for k in sorted(spread_views([f.result for _, f, _ in views], self.settle_frames))]
        fitter = self.fitters.get(views[0][1].scheme, self.options)
        return fitter.fit_person([PersonView(f.landmarks, size, f.scheme, f"frame {i}")
                                  for i, f, size in views]).shape

    def _fit(self, index: int, frame: np.ndarray) -> tuple[ImageFit, bool, str | None, bool]:
        """One frame, tracked in the policy's box or detected (also when the tracked face is lost);
        :func:`fit_tracked_frame`'s three values and whether the frame was detected."""
        settled = self.fixed_shape is not None or self.settle_frames is None  # cold until the shape is fixed
        warm = self.warm_start and settled and self.guard.anchor is not None
        policy, previous = self.policy, self.previous if warm else None
        if not policy.scan_due(index):  # no face lately: this frame is not looked at
            return ImageFit(None, None, (frame.shape[1], frame.shape[0]), (), None, {"total": 0.0}), False, None, False
        box, lost = policy.tracking_box(index, frame)
        if lost is not None:
            self.redetected.append((index, lost))
        if box is not None:
            start = FrameStart(fixed_shape=self.fixed_shape, fitters=self.fitters)
            fit, warm, reason = fit_tracked_frame(frame, self.detector, self.model, self.options, previous,
                                                  self.guard, start, box=box)
            _add_timing(self.stages, fit.timing)
            lost = policy.lost(fit.faces[0] if fit.faces else None, reason)
            if lost is None:  # the table's box: this frame's face, not the box the landmarks were placed in
                face = replace(fit.faces[0], box=policy.face_box(fit.faces[0].landmarks))
                policy.record(index, frame, face, detected=False)
                return replace(fit, faces=(face,)), warm, reason, False
            self.redetected.append((index, lost))
        start = FrameStart(fixed_shape=self.fixed_shape, fitters=self.fitters, face_size=policy.face_size,
                           near=policy.box)
        fit, warm, reason = fit_tracked_frame(frame, self.detector, self.model, self.options, previous, self.guard,
                                              start, min_score=self.min_score)
        _add_timing(self.stages, fit.timing)
        if fit.faces and policy.box is not None and box_iou(policy.box, fit.faces[0].box)[0, 0] <= NMS_IOU:
            fit, warm, reason = self._another_face(index, fit), False, None
        policy.record(index, frame, fit.faces[0] if fit.faces else None, detected=True)
        return fit, warm, reason, True

    def _another_face(self, index: int, fit: ImageFit) -> ImageFit:
        """Frame ``index``'s face overlaps none of the tracked face's box: another face. Its fit
        cold, the anchor, smoothing and shape (unless given) of the face tracked so far forgotten."""
        self.changed.append(index)
        self.guard.reset()
        if self.smoother is not None:
            self.smoother.reset()
        self.fixed_shape, self.views = self.given, []
        fit = _refit_cold(fit, self.model, self.options, self.fixed_shape, self.fitters)
        self.guard.anchor = fit.faces[0].result
        return fit


def _add_timing(stages: dict[str, float], timing: dict) -> None:
    """Add a frame's ``detection``, ``landmarks`` and ``fit`` seconds (None: not run) to ``stages``."""
    for k in ("detection", "landmarks", "fit"):
        stages[k] += timing.get(k) or 0.0


def _track_warnings(wlist: list, rejected: list, rows: list, changed: list[int] | None = None,
                    given: bool = False) -> list[str]:
    """The warnings of a tracked video: those issued (a truncated video, ...), the frames where
    another face was taken (``changed``; ``given``: an identity shape), the warm starts rejected and
    the frames whose mesh folds (the first ten named)."""
    caught = [str(w.message) for w in wlist]
    if changed:
        caught.append(f"the tracked face was lost on frame{'s' * (len(changed) > 1)} {_listed(changed)}: no face "
                      "detected there overlaps its box, so another face is tracked from there, "
                      + ("with the given identity's shape" if given else "its shape settled anew"))
    if rejected:
        reasons = sorted({r for _, r in rejected})
        caught.append(f"warm start rejected on {len(rejected)} of {len(rows)} frames "
                      f"({', '.join(reasons)}); those frames were fitted cold")
    folded = [r["frame"] for r in rows if (r.get("e_flip") or 0) > 0]
    if folded:
        caught.append(f"the fitted mesh folds (e_flip > 0) on {len(folded)} of {len(rows)} frames "
                      f"({_listed(folded)})")
    return caught


def _listed(frames: list[int]) -> str:
    """The first ten frame numbers, comma-separated (``...`` after them if there are more)."""
    return ", ".join(str(k) for k in frames[:10]) + (", ..." if len(frames) > 10 else "")


_TRACK_FILES = r"(_track\.(partial\.)?(csv|parquet|openface\.csv|glb)|_overlay\.mp4)"
_PARTIAL_FILES = r"_track\.partial\.(csv|parquet|openface\.csv|glb)"
_MARKS = ("candidefit_version", "model_fingerprint")  # the keys of a track manifest (io.fileset)


class _TrackWriter:
    """The output set of a tracked video: the overlay video written frame by frame (if
    ``track.write_video``) into the set ``NAME_track.json``, committed with the table and the
    files ``track`` asks for (:meth:`commit`)."""

    def __init__(self, video: Path, out_dir: Path, stem: str, fps, model: CandideModel, track: TrackOptions) -> None:
        self.video, self.stem, self.model, self.track = video, stem, model, track
        self.edges = mesh_edges(model.triangles)
        self.columns = table_columns(model)
        self.fset = FileSet(out_dir, f"{stem}_track.json", owned=_owned_by(stem, _TRACK_FILES),
                            previous=[f"{stem}_track.partial.json"], inputs={"video": video}, marks=_MARKS)
        self.fset.check_owned()  # before the first frame: no output replaces an input or a file not ours
        try:
            self.writer = (VideoOverlayWriter(self.fset.temp(f"{stem}_overlay.mp4"), fps, atomic=False,
                                              shown_as=out_dir / f"{stem}_overlay.mp4") if track.write_video
                           else None)
        except BaseException:  # a signal or an error after the temporary file was made
            self.fset.discard()
            raise

    def write(self, frame: np.ndarray, face: FaceFit | None, animation: np.ndarray | None) -> None:
        """Append a frame with the face's wireframe (of the smoothed actions, if given) to the overlay video."""
        if self.writer is None:
            return
        if face is not None:
            r = face.result
            v = r.mesh.v_hat if animation is None else self.model.deform(r.parameters.s, animation)
            frame = draw_overlay(frame, r.camera.project(v), self.edges, r.mesh.landmarks, r.mesh.projected_landmarks)
        self.writer.write(frame)

    def abort(self, exc: BaseException) -> None:
        """Close the overlay video after ``exc`` (it is not kept)."""
        if self.writer is not None:
            self.writer.__exit__(type(exc), exc, exc.__traceback__)

    def commit(self, loop: _FrameLoop, wlist: list, interrupted: int | None) -> TrackResult:
        """Commit the set of ``loop``'s frames (:meth:`_commit`); interrupted while finishing the
        complete set: the frames are kept as the partial set."""
        try:
            return self._commit(loop, wlist, interrupted)
        except KeyboardInterrupt as exc:  # while finishing the complete set: keep the frames as partial
            if interrupted is not None or self.fset.committed:
                raise
            self.fset.discard()
            return self._commit(loop, wlist, int(signal_of(exc)))
        finally:
            self.fset.discard()

    def _commit(self, loop: _FrameLoop, wlist: list, interrupted: int | None) -> TrackResult:
        """Finish and commit the set: complete (``NAME_track.json``, the table, the verified video), or
        for an interrupted run the separate set ``NAME_track.partial.json`` (table, no video).
        """
        fset, stem, out_dir = self.fset, self.stem, self.fset.folder
        files: dict[str, Any] = {"name": stem, "json": None, "table": [], "video": None}
        warned = _track_warnings(wlist, loop.rejected, loop.rows, loop.changed, loop.given is not None)
        result = TrackResult(loop.rows, self.columns, loop.fixed_shape, files, warned, loop.rejected,
                             complete=interrupted is None, interrupted=interrupted, redetected=loop.redetected,
                             timing=loop.stages, detect_every=loop.policy.every, smooth=self.track.smooth,
                             model_fingerprint=self.model.fingerprint, options=loop.options,
                             openface_table=with_video_neutral(self.model, loop.openface, loop.actions)
                             if self.track.openface else [],
                             settings=loop.settings(), face_changed=loop.changed)
        if interrupted is not None:
            fset.discard()  # the overlay video of the frames done is not kept
            if not loop.rows:
                return result
            target = FileSet(out_dir, f"{stem}_track.partial.json", owned=_owned_by(stem, _PARTIAL_FILES), marks=_MARKS)
            base = f"{stem}_track.partial"
        else:
            if self.writer is not None:
                self.writer.close()  # verified: raises if the file reads back short
                files["video"] = str(out_dir / f"{stem}_overlay.mp4")
            target, base = fset, f"{stem}_track"
        with target:
            self._write_files(target, base, loop, files, warned, result.openface_table)
            files["json"] = str(out_dir / target.manifest)
            doc = versioned({"video": stored_path(self.video), **(self.track.manifest or {}), **result.summary()})
            doc["outputs"] = {**files, "files": target.listing()}
            target.commit(doc)
        return result

    def _write_files(self, target: FileSet, base: str, loop: _FrameLoop, files: dict, warnings_out: list,
                     openface: list[dict]) -> None:
        """Write ``loop``'s table files (CSV, Parquet when pyarrow imports) and the OpenFace CSV (its
        rows ``openface``) and glTF asked for of ``base`` into ``target``, recording their paths in ``files``."""
        out_dir, model, rows = target.folder, self.model, loop.rows
        table_rows, columns = short_table(model, rows) if self.track.columns == "short" else (rows, self.columns)
        names = [f"{base}.csv"] + ([f"{base}.parquet"] if have_pyarrow() else [])
        temps = [target.temp(n) for n in names]
        write_table_files(table_rows, columns, temps[0], temps[1] if len(temps) > 1 else None, out_dir / names[0])
        files["table"] = [str(out_dir / n) for n in names]
        if self.track.openface:
            text = openface_csv(openface, loop.openface_columns)
            files["openface"] = write_set_file(target, f"{base}.openface.csv", text.encode("utf-8"))
        if self.track.gltf:
            files["gltf"] = None
            if not any(r["face_found"] for r in rows):
                warnings_out.append("no frame has a face: no glTF written")
                return
            try:
                data = track_glb_bytes(model, rows, loop.fixed_shape)
            except InputError as exc:  # e.g. time stamps that do not increase: the table still stands
                warnings_out.append(f"no glTF written: {exc.message}")
                return
            files["gltf"] = write_set_file(target, f"{base}.glb", data)
