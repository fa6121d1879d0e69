"""Tracking a video: :func:`track_video` fits every frame (:mod:`candidefit.photo.warmstart`),
writes the per-frame table, the overlay video and ``NAME_track.json`` as one output set.
"""

from __future__ import annotations

import signal
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import FitOptions
from candidefit.fit.result import FitResult
from candidefit.io.fileset import FileSet
from candidefit.io.gltf import save_glb, track_glb_bytes
from candidefit.io.tablefiles import csv_text, have_pyarrow, write_table_files
from candidefit.io.tables import TABLE_NAMINGS, openface_columns, openface_rows, short_table
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import load_model
from candidefit.photo.outputs import _owned_by, _write_bytes, check_output_dir, output_name
from candidefit.photo.pipeline import FaceFit, ImageFit, _fit_options
from candidefit.photo.rows import frame_row, table_columns
from candidefit.photo.warmstart import (
    DETECT_EVERY_DEFAULT,
    ExponentialSmoother,
    RedetectionPolicy,
    WarmStartGuard,
    fit_tracked_frame,
)
from candidefit.util.jsonable import to_jsonable

__all__ = ["TrackResult", "track_video", "SHAPE_SETTLE_FRAMES"]

#: Frames whose shape parameters are pooled (median) before the shape is fixed in tracking.
SHAPE_SETTLE_FRAMES = 10
#: ``identity="auto"``: the keyframes are picked among this many times ``settle_frames`` frames.
AUTO_POOL = 3


@dataclass(frozen=True, eq=False)
class TrackResult:
    """What :func:`track_video` did.

    Attributes
    ----------
    rows : list of dict
        The per-frame table (:func:`frame_row`), one row per decoded frame.
    columns : list of str
    shape : ndarray or None
        The shared shape parameters once settled (None if fewer than ``settle_frames`` frames
        had a face).
    files : dict
        ``name`` (the output name), ``table`` (list of paths), ``video`` (path or None),
        ``json`` (the manifest, or None when nothing was written).
    warnings : list of str
        E.g. a truncated video, warm starts rejected.
    warm_start_rejected : list of (int, str)
        Frames whose warm-started fit the :class:`WarmStartGuard` rejected (they were fitted
        cold), with the reason.
    complete : bool
        False for a run interrupted before the end (its table is the ``.partial`` set).
    interrupted : int or None
        The signal number that interrupted the run (``signal.SIGINT``, ``signal.SIGTERM``).
    redetected : list of (int, str)
        Frames detected ahead of the schedule because the face was taken to be lost
        (:meth:`RedetectionPolicy.tracking_box`, :meth:`RedetectionPolicy.lost`), with the reason.
    timing : dict
        Seconds spent per stage over all frames: ``detection``, ``landmarks``, ``fit``,
        ``total`` (wall time of the frame loop, decoding and writing included).
    detect_every : int
        The detection interval used (1 when the detector cannot place landmarks in a box).
    model_fingerprint : str or None
        :attr:`CandideModel.fingerprint <candidefit.model.candide.CandideModel.fingerprint>` of
        the model tracked with.
    options : FitOptions or None
        The fit options the frames were fitted with.
    """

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
    model_fingerprint: str | None = None
    options: FitOptions | None = None

    @property
    def n_frames(self) -> int:
        return len(self.rows)

    def gltf_bytes(self, model: CandideModel | None = None) -> bytes:
        """The track as glTF 2.0 binary: the shared :attr:`shape` as the base, the units as morph
        targets, one keyframe per frame (:func:`candidefit.io.gltf.track_glb_bytes`).

        Parameters
        ----------
        model : CandideModel, optional
            The model tracked with (default :func:`candidefit.model.lookup.load_model`).

        Returns
        -------
        bytes

        Raises
        ------
        InputError
            No frame with a face, rows not of ``model``, pygltflib not installed.
        """
        model = model if model is not None else load_model()
        return track_glb_bytes(model, self.rows, self.shape)

    def to_gltf(self, path: str | Path, model: CandideModel | None = None) -> Path:
        """Write :meth:`gltf_bytes` to ``path`` (``.glb``) atomically; returns ``path``."""
        return save_glb(path, self.gltf_bytes(model))

    def openface_rows(self, model: CandideModel | None = None) -> list[dict]:
        """The OpenFace view of :attr:`rows` (:func:`candidefit.io.tables.openface_rows`)."""
        return openface_rows(model if model is not None else load_model(), self.rows)

    @property
    def n_found(self) -> int:
        return sum(1 for r in self.rows if r["face_found"])

    def summary(self) -> dict[str, Any]:
        """JSON-able summary: ``model_fingerprint``, ``options`` (:meth:`FitOptions.to_dict`), counts
        (``warm_start_rejected``: frames refitted cold; ``frames_detected``: frames scanned by the
        face detector), ``complete``,
        ``interrupted_by``, shared ``shape`` (by unit name, :meth:`shape_dict`), per-stage ``timing``
        (seconds and frames per second),
        files, warnings."""
        n = self.n_frames
        fps = {k: (n / v if v > 0 else None) for k, v in self.timing.items() if v is not None}
        return to_jsonable({"model_fingerprint": self.model_fingerprint,
                       "options": None if self.options is None else self.options.to_dict(),
                       "frames": self.n_frames, "frames_with_face": self.n_found,
                       "complete": self.complete,
                       "interrupted_by": None if self.interrupted is None else signal.Signals(self.interrupted).name,
                       "frames_warm_started": sum(1 for r in self.rows if r.get("warm_start")),
                       "warm_start_rejected": len(self.warm_start_rejected),
                       "warm_start_rejected_frames": [k for k, _ in self.warm_start_rejected],
                       "detect_every": self.detect_every,
                       "frames_detected": sum(1 for r in self.rows if r.get("detected")),
                       "redetected_frames": [k for k, _ in self.redetected],
                       "timing": {"seconds": self.timing, "frames_per_second": fps},
                       "shape": self.shape_dict(),
                       "files": self.files, "warnings": self.warnings})

    def shape_dict(self) -> dict[str, float] | None:
        """The shared shape parameters by unit name, as the fit JSON's ``shape`` (the names of
        the rows' ``shape:NAME`` columns, in model order); None before the shape settled."""
        if self.shape is None or not self.rows:
            return None
        names = [c[len("shape:"):] for c in self.rows[0] if c.startswith("shape:")]
        return {n: float(v) for n, v in zip(names, self.shape, strict=True)}


def track_video(
    video: str | Path,
    detector,
    out_dir: str | Path,
    *,
    model: CandideModel | None = None,
    options: FitOptions | None = None,
    settle_frames: int = SHAPE_SETTLE_FRAMES,
    share_shape: bool = True,
    warm_start: bool = True,
    smooth: float | None = None,
    write_video: bool = True,
    progress: Callable[[int, int | None], None] | None = None,
    max_frames: int | None = None,
    name: str | None = None,
    on_frame: Callable[[int, FaceFit | None], None] | None = None,
    min_score: float | None = None,
    detect_every: int = DETECT_EVERY_DEFAULT,
    frames=None,
    columns: str = "long",
    openface: bool = False,
    gltf: bool = False,
    manifest: dict[str, Any] | None = None,
    identity=None,
    **fit_kwargs,
) -> TrackResult:
    """Fit every frame of a video; write ``NAME_track.csv`` (+ ``.parquet``) and ``NAME_overlay.mp4``.

    Each frame: the chosen face (:func:`fit_image`) is fitted, starting from the previous
    frame's parameters when that frame had a face (``warm_start``; :func:`warm_start_point`:
    the camera is re-estimated every frame and the parameters leak towards the neutral face).
    The warm-started fit is kept only if the :class:`WarmStartGuard` accepts it; otherwise the
    frame is refitted cold, ``warm_start`` is false in its row, and the frame is counted in
    ``warm_start_rejected`` and a warning. Once ``settle_frames`` frames
    have a face, the shape parameters are fixed to the median of their shapes and later frames
    are fitted with that shape (the first frames keep their own; ``shape_fixed`` marks the rows).
    ``smooth`` (α of :class:`ExponentialSmoother`) smooths the action parameters causally in
    the table and the overlay (``e_flip`` and the error are those of the unsmoothed fit).
    Frames without a face get a row with ``face_found`` false, and the plain frame in the video.
    The face detector scans a frame only when :class:`RedetectionPolicy` says so (every
    ``detect_every`` frames, and at once when the face is lost); in between, the landmarks are
    placed in the box from the previous frame's (``detected`` 0 in the row).

    Parameters
    ----------
    video : str or Path
    detector : LandmarkDetector
    out_dir : str or Path
    model, options, **fit_kwargs
        As for :func:`fit_image`.
    settle_frames : int
        Frames pooled before the shape is fixed.
    share_shape : bool
        Fix the shape after ``settle_frames`` (else every frame estimates its own).
    identity : {"joint", "auto"} or array_like (14,), optional
        How the shape is fixed: the median of the first ``settle_frames`` frames' shapes (None);
        their joint fit (``"joint"``, :meth:`Fitter.fit_person <candidefit.fit.fitter.Fitter.fit_person>`);
        the joint fit of ``settle_frames`` keyframes far apart in pose and expression among the first
        :data:`AUTO_POOL` × ``settle_frames`` frames with a face (``"auto"``,
        :func:`candidefit.fit.person.spread_views`); or this shape, held from the first frame.
    warm_start : bool
        Start each fit from the previous frame's result (False: every frame is fitted cold,
        ``--no-warm-start``).
    smooth : float, optional
        Exponential smoothing factor in (0, 1] for the action parameters.
    write_video : bool
    progress : callable, optional
        Called as ``progress(done, total)``: once with ``done`` 0 before the first frame, then
        after every frame with the frames done so far; ``total`` is the frames expected (the
        container's count, capped by ``max_frames``; None if unknown). Drawing a bar is the
        caller's business (the command line draws one with rich).
    max_frames : int, optional
        Stop after this many frames.
    on_frame : callable, optional
        Called as ``on_frame(index, face)`` after every frame (``face`` None without a face).
    min_score : float, optional
        Lowest detector score of a face (:func:`fit_image`).
    name : str, optional
        Output name (default the video's stem, see :func:`output_name`).
    detect_every : int
        Frames from one face detection to the next while the face is tracked
        (:data:`DETECT_EVERY_DEFAULT`; 1: every frame is detected). A detector without
        ``landmarks_in`` (:class:`candidefit.photo.detect.BoxLandmarker`) detects every frame.
    frames : iterable of (int, float, ndarray), optional
        Frames already opened (a camera or stream: :func:`candidefit.photo.live.open_source`),
        with ``fps``, ``frame_count`` and ``close()``; ``video`` then only names the run.
    columns : str
        Column names of the table files: ``'long'`` (default, ``yaw_deg``,
        ``animation:AUV11 Jaw drop (AU26/27)``) or ``'short'`` (``yaw_deg``, ``SU0``, ``AUV11``,
        :func:`candidefit.io.tables.short_column_names`); :attr:`TrackResult.rows` keep the long
        names either way.
    openface : bool
        Also write ``NAME_track.openface.csv``, the OpenFace-style view
        (:func:`candidefit.io.tables.openface_row`).
    gltf : bool
        Also write ``NAME_track.glb``, the units as morph targets with one keyframe per frame
        (:meth:`TrackResult.gltf_bytes`; skipped with a warning when no frame has a face or the
        time stamps do not increase).
    manifest : dict, optional
        Keys written into ``NAME_track.json`` after ``video`` (the command line's ``detector``
        and ``scheme``).

    Returns
    -------
    TrackResult
        The files are one set committed together (:class:`candidefit.io.fileset.FileSet`), the
        manifest ``NAME_track.json`` last; the overlay video is read back and its frames
        counted before it replaces anything. Interrupted (KeyboardInterrupt: SIGINT, or
        SIGTERM inside :func:`candidefit.util.signals.signals_raise`) after some frames: the
        table of the frames done is committed as the separate set ``NAME_track.partial.json``
        / ``NAME_track.partial.csv`` (``complete`` false, no video; an earlier complete set
        stays) and returned with ``complete`` False; the caller decides whether to stop.

    Raises
    ------
    InputError
        Missing, corrupt or empty video (before anything is written), bad options, an output
        folder that cannot be written, an overlay video that reads back short (nothing of the
        set is then written and an earlier set stays).
    """
    from candidefit.photo.imaging import iter_video_frames

    model = model if model is not None else load_model()
    opts = _fit_options(options, fit_kwargs)
    _check_track_settings(settle_frames, progress, columns)
    exports = _TrackExports(model, columns, bool(openface), bool(gltf))
    smoother = ExponentialSmoother(smooth) if smooth is not None else None
    policy = _redetection_policy(detector, detect_every)
    video = Path(video)
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        frames = iter_video_frames(video) if frames is None else frames  # raises on a missing/corrupt video
        fps, total = frames.fps, frames.frame_count
        out_dir = check_output_dir(out_dir)
        stem = name if name is not None else output_name(video.stem)[0]
        loop = _FrameLoop(detector, model, opts, policy, smoother, warm_start=warm_start,
                          settle_frames=settle_frames if share_shape else None, min_score=min_score,
                          identity=_check_identity(identity, model))
        out = _TrackWriter(video, out_dir, stem, fps, write_video, exports, manifest)
        expected = total if max_frames is None else min(total or max_frames, max_frames)
        interrupted = _run_frames(loop, out, frames, max_frames, expected, progress, on_frame)
        extra = {"redetected": loop.redetected, "timing": loop.stages, "detect_every": policy.every,
                 "model_fingerprint": model.fingerprint, "options": opts}
        return out.commit(loop, wlist, interrupted, extra)


def _check_identity(identity, model: CandideModel):
    """``identity`` of :func:`track_video` checked: None, "joint", "auto" or a finite shape."""
    if identity is None or (isinstance(identity, str) and identity in ("joint", "auto")):
        return identity
    shape = np.asarray(identity, dtype=float) if not isinstance(identity, str) else np.zeros(0)
    if shape.shape != (model.n_shape_units,) or not np.all(np.isfinite(shape)):
        raise InputError(f"identity must be 'joint', 'auto' or {model.n_shape_units} finite shape parameters, "
                         f"got {identity!r}", param="identity")
    return shape


def _check_track_settings(settle_frames: int, progress, columns: str) -> None:
    """Refuse :func:`track_video`'s bad ``settle_frames``, ``progress`` and ``columns``."""
    if settle_frames < 1:
        raise InputError(f"settle_frames must be at least 1, got {settle_frames}", param="settle_frames")
    if progress is not None and not callable(progress):
        raise InputError(f"progress must be a callable progress(done, total) or None, got {progress!r}",
                         param="progress")
    if columns not in TABLE_NAMINGS:
        raise InputError(f"columns must be one of {', '.join(TABLE_NAMINGS)}, got {columns!r}", param="columns")


def _redetection_policy(detector, detect_every: int) -> RedetectionPolicy:
    """Detect every ``detect_every`` frames; every frame with a detector that can only scan."""
    from candidefit.photo.detect import BoxLandmarker

    policy = RedetectionPolicy(detect_every)
    if not isinstance(detector, BoxLandmarker):  # it can only scan: every frame is detected
        policy = RedetectionPolicy(1)
    return policy


def _run_frames(loop: _FrameLoop, out: _TrackWriter, frames, max_frames: int | None, expected: int | None,
                progress: Callable[[int, int | None], None] | None,
                on_frame: Callable[[int, FaceFit | None], None] | None) -> int | None:
    """The frame loop of :func:`track_video`: fit each frame (``loop``), write its overlay
    (``out``), report it. Returns the signal number when interrupted (KeyboardInterrupt), else
    None; on another exception the output set is discarded and the exception raised."""
    try:
        out.open()
        if progress is not None:
            progress(0, expected)
        for index, t_s, frame in frames:
            if max_frames is not None and index >= max_frames:
                break
            face, animation = loop.step(index, t_s, frame)
            out.write(frame, face, animation)
            if on_frame is not None:
                on_frame(index, face)
            loop.settle()
            if progress is not None:
                progress(len(loop.rows), expected)
    except KeyboardInterrupt as exc:  # SIGINT (SIGTERM too, inside io_utils.signals_raise)
        out.abort(exc)
        return getattr(exc, "signum", int(signal.SIGINT))
    except BaseException as exc:
        out.abort(exc)
        out.fset.discard()
        raise
    finally:
        frames.close()
    return None


class _FrameLoop:
    """What :func:`track_video` carries from frame to frame: the previous result (the warm
    start), the guard, the shapes pooled until the shape is fixed (``settle_frames``; None: never
    fixed), the smoother, the rows, the frames whose warm start was rejected or that were
    detected ahead of the schedule, and the seconds per stage."""

    def __init__(self, detector, model: CandideModel, options: FitOptions, policy: RedetectionPolicy,
                 smoother: ExponentialSmoother | None, *, warm_start: bool, settle_frames: int | None,
                 min_score: float | None, identity=None) -> None:
        self.detector, self.model, self.options, self.policy = detector, model, options, policy
        self.smoother, self.warm_start, self.settle_frames, self.min_score = (smoother, warm_start, settle_frames,
                                                                              min_score)
        self.rows: list[dict] = []
        self.shapes: list[np.ndarray] = []
        #: how the shape is fixed (track_video's identity): None, "joint", "auto", or a shape held now
        self.identity = identity if isinstance(identity, str) else None
        self.fixed_shape: np.ndarray | None = identity if isinstance(identity, np.ndarray) else None
        self.views: list[tuple[int, FaceFit, tuple[int, int]]] = []  # the frames pooled for a joint shape
        self.previous: FitResult | None = None
        self.guard = WarmStartGuard()
        self.fitters = Fitters(model)  # one precomputed setup for all frames
        self.rejected: list[tuple[int, str]] = []
        self.redetected: list[tuple[int, str]] = []
        self.stages = {"detection": 0.0, "landmarks": 0.0, "fit": 0.0, "total": 0.0}
        self.t_start = time.perf_counter()

    def step(self, index: int, t_s: float, frame: np.ndarray) -> tuple[FaceFit | None, np.ndarray | None]:
        """Fit frame ``index`` and append its row. Returns its face (None: no face) and its
        smoothed actions (None: not smoothed)."""
        fit, warm, reason, detected = self._fit(index, frame)
        face = fit.faces[0] if fit.faces else None
        self.previous = face.result if face is not None else None
        if reason is not None:
            self.rejected.append((index, reason))
        if face is not None:
            self.guard.record(face)
        else:
            self.guard.reset()
        animation = None
        if face is not None:
            if self.fixed_shape is None:
                self.shapes.append(face.result.shape.copy())
                if self.identity is not None:
                    self.views.append((index, face, (frame.shape[1], frame.shape[0])))
            animation = self.smoother(face.result.animation) if self.smoother is not None else None
        elif self.smoother is not None:
            self.smoother.reset()
        self.rows.append(frame_row(self.model, index, t_s, face, None, animation,
                                   shape_fixed=self.fixed_shape is not None, warm_start=warm, detected=detected))
        return face, animation

    def settle(self) -> None:
        """After a frame is written: fix the shape once ``settle_frames`` frames had a face; the
        seconds so far."""
        pool = self.settle_frames * (AUTO_POOL if self.identity == "auto" else 1) if self.settle_frames else None
        if pool is not None and self.fixed_shape is None and len(self.shapes) >= pool:
            self.fixed_shape = np.median(np.array(self.shapes), axis=0) if self.identity is None else self._joint()
        self.stages["total"] = time.perf_counter() - self.t_start

    def _joint(self) -> np.ndarray:
        """The shape of the pooled frames fitted jointly (``"auto"``: of keyframes far apart in
        pose and expression, :func:`candidefit.fit.person.spread_views`)."""
        from candidefit.fit.person import PersonView, spread_views

        views = self.views
        if self.identity == "auto" and self.settle_frames is not None:
            views = [views[k] for k in sorted(spread_views([f.result for _, f, _ in views], self.settle_frames))]
        fitter = self.fitters.get(views[0][1].scheme, self.options)
        return fitter.fit_person([PersonView(f.landmarks, size, f.scheme, f"frame {i}")
                                  for i, f, size in views]).shape

    def _fit(self, index: int, frame: np.ndarray) -> tuple[ImageFit, bool, str | None, bool]:
        """One frame: tracked in the policy's box, or detected (also when the tracked fit is
        lost, which is appended to ``redetected``); the stage seconds are added to ``stages``
        and the policy records the frame; a detection ahead of the schedule is appended to
        ``redetected`` with its reason. Returns :func:`fit_tracked_frame`'s three values and
        whether the frame was detected."""
        policy, previous = self.policy, self.previous if self.warm_start else None
        box, lost = policy.tracking_box(index, frame)
        if lost is not None:
            self.redetected.append((index, lost))
        if box is not None:
            fit, warm, reason = fit_tracked_frame(frame, self.detector, self.model, self.options, previous,
                                                  self.guard, self.fixed_shape, fitters=self.fitters, box=box)
            _add_timing(self.stages, fit.timing)
            lost = policy.lost(fit.faces[0] if fit.faces else None, reason)
            if lost is None:  # the table's box: this frame's face, not the box the landmarks were placed in
                face = replace(fit.faces[0], box=policy.face_box(fit.faces[0].landmarks))
                policy.record(index, frame, face, detected=False)
                return replace(fit, faces=(face,)), warm, reason, False
            self.redetected.append((index, lost))
        fit, warm, reason = fit_tracked_frame(frame, self.detector, self.model, self.options, previous, self.guard,
                                              self.fixed_shape, min_score=self.min_score, fitters=self.fitters,
                                              face_size=policy.face_size)
        _add_timing(self.stages, fit.timing)
        policy.record(index, frame, fit.faces[0] if fit.faces else None, detected=True)
        return fit, warm, reason, True


def _add_timing(stages: dict[str, float], timing: dict) -> None:
    """Add a frame's ``detection``, ``landmarks`` and ``fit`` seconds (None: not run) to ``stages``."""
    for k in ("detection", "landmarks", "fit"):
        stages[k] += timing.get(k) or 0.0


def _track_warnings(wlist: list, rejected: list, rows: list) -> list[str]:
    """The warnings of a tracked video: those issued (a truncated video, ...) and the warm starts rejected."""
    caught = [str(w.message) for w in wlist]
    if rejected:
        reasons = sorted({r for _, r in rejected})
        caught.append(f"warm start rejected on {len(rejected)} of {len(rows)} frames "
                      f"({', '.join(reasons)}); those frames were fitted cold")
    return caught


_TRACK_FILES = r"(_track\.(partial\.)?(csv|parquet|openface\.csv|glb)|_overlay\.mp4)"
_PARTIAL_FILES = r"_track\.partial\.(csv|parquet|openface\.csv|glb)"


@dataclass(frozen=True)
class _TrackExports:
    """What a track writes beside its table (:func:`track_video`'s ``columns``, ``openface``,
    ``gltf``) and the model the rows are of."""

    model: CandideModel
    columns: str = "long"
    openface: bool = False
    gltf: bool = False

    def write(self, target: FileSet, base: str, rows: list, shape: np.ndarray | None, files: dict,
              warnings_out: list) -> None:
        """Write the table files (CSV, Parquet when pyarrow imports) and the extra files of
        ``base`` into ``target``, recording their paths in ``files``."""
        out_dir = target.folder
        table_rows, columns = (short_table(self.model, rows) if self.columns == "short"
                               else (rows, table_columns(self.model)))
        names = [f"{base}.csv"] + ([f"{base}.parquet"] if have_pyarrow() else [])
        temps = [target.temp(n) for n in names]
        write_table_files(table_rows, columns, temps[0], temps[1] if len(temps) > 1 else None, out_dir / names[0])
        files["table"] = [str(out_dir / n) for n in names]
        if self.openface:
            fname = f"{base}.openface.csv"
            _write_bytes(target.temp(fname), csv_text(openface_rows(self.model, rows),
                                                       openface_columns(self.model)).encode("utf-8"),
                         out_dir / fname)
            files["openface"] = str(out_dir / fname)
        if self.gltf:
            files["gltf"] = None
            if not any(r["face_found"] for r in rows):
                warnings_out.append("no frame has a face: no glTF written")
                return
            try:
                data = track_glb_bytes(self.model, rows, shape)
            except InputError as exc:  # e.g. time stamps that do not increase: the table still stands
                warnings_out.append(f"no glTF written: {exc.message}")
                return
            fname = f"{base}.glb"
            _write_bytes(target.temp(fname), data, out_dir / fname)
            files["gltf"] = str(out_dir / fname)


class _TrackWriter:
    """The output set of a tracked video: the overlay video written frame by frame (if
    ``write_video``) into the set ``NAME_track.json``, committed with the table and the exports
    (:meth:`commit`)."""

    def __init__(self, video: Path, out_dir: Path, stem: str, fps, write_video: bool, exports: _TrackExports,
                 manifest: dict[str, Any] | None) -> None:
        from candidefit.photo.imaging import VideoOverlayWriter

        self.video, self.stem, self.exports, self.manifest = video, stem, exports, manifest
        self.columns = table_columns(exports.model)
        self.fset = FileSet(out_dir, f"{stem}_track.json", owned=_owned_by(stem, _TRACK_FILES),
                            previous=[f"{stem}_track.partial.json"])
        self.writer = (VideoOverlayWriter(self.fset.temp(f"{stem}_overlay.mp4"), fps, atomic=False,
                                          shown_as=out_dir / f"{stem}_overlay.mp4") if write_video else None)

    def open(self) -> None:
        """Open the overlay video."""
        if self.writer is not None:
            self.writer.__enter__()

    def write(self, frame: np.ndarray, face: FaceFit | None, animation: np.ndarray | None) -> None:
        """Append a frame with the face's wireframe to the overlay video."""
        if self.writer is not None:
            self.writer.write(_frame_overlay(frame, face, self.exports.model, animation))

    def abort(self, exc: BaseException) -> None:
        """Close the overlay video after ``exc`` (it is not kept)."""
        if self.writer is not None:
            self.writer.__exit__(type(exc), exc, exc.__traceback__)

    def commit(self, loop: _FrameLoop, wlist: list, interrupted: int | None, extra: dict) -> TrackResult:
        """Commit the set of ``loop``'s frames (:meth:`_commit`); interrupted while finishing the
        complete set: the frames are kept as the partial set."""
        try:
            return self._commit(self.writer, loop, wlist, interrupted, extra)
        except KeyboardInterrupt as exc:  # while finishing the complete set: keep the frames as partial
            if interrupted is not None or self.fset.committed:
                raise
            self.fset.discard()
            return self._commit(None, loop, wlist, getattr(exc, "signum", int(signal.SIGINT)), extra)
        finally:
            self.fset.discard()

    def _commit(self, writer, loop: _FrameLoop, wlist: list, interrupted: int | None, extra: dict) -> TrackResult:
        """Finish and commit the output set of a tracked video: ``NAME_track.json`` (the manifest,
        ``complete: true``), ``NAME_track.csv`` (+ ``.parquet``) and ``NAME_overlay.mp4`` (verified);
        or, for a run interrupted after some frames, the separate set ``NAME_track.partial.json``
        (``complete: false``) with ``NAME_track.partial.csv`` (+ ``.parquet``) and no video, which
        leaves an earlier complete set in place."""
        fset, stem, rows, shape, rejected = self.fset, self.stem, loop.rows, loop.fixed_shape, loop.rejected
        out_dir = fset.folder
        partial = interrupted is not None
        files: dict[str, Any] = {"name": stem, "json": None, "table": [], "video": None}
        if partial:
            fset.discard()  # the overlay video of the frames done is not kept
            if not rows:
                return TrackResult(rows, self.columns, shape, files, _track_warnings(wlist, rejected, rows), rejected,
                                   complete=False, interrupted=interrupted, **extra)
            target = FileSet(out_dir, f"{stem}_track.partial.json", owned=_owned_by(stem, _PARTIAL_FILES))
            base = f"{stem}_track.partial"
        else:
            if writer is not None:
                writer.close()  # verified: raises if the file reads back short
                files["video"] = str(out_dir / f"{stem}_overlay.mp4")
            target, base = fset, f"{stem}_track"
        with target:
            export_warnings: list[str] = []
            self.exports.write(target, base, rows, shape, files, export_warnings)
            files["json"] = str(out_dir / target.manifest)
            result = TrackResult(rows, self.columns, shape, files,
                                 _track_warnings(wlist, rejected, rows) + export_warnings,
                                 rejected, complete=not partial, interrupted=interrupted, **extra)
            from candidefit.util.paths import stored_path

            doc = {"video": stored_path(self.video), **(self.manifest or {}), **result.summary()}
            doc.pop("files")
            doc["outputs"] = {**files, "files": target.listing()}
            target.commit(doc)
        return result


def _frame_overlay(frame, face: FaceFit | None, model: CandideModel, animation) -> np.ndarray:
    """A video frame with the face's wireframe (with the smoothed actions, if given)."""
    from candidefit.photo.imaging import draw_overlay, mesh_edges

    if face is None:
        return frame
    r = face.result
    v = r.mesh.v_hat if animation is None else model.deform(r.shape, animation)
    pts = r.camera.project(v)
    return draw_overlay(frame, pts, mesh_edges(model.triangles), r.mesh.landmarks, r.mesh.projected_landmarks)
