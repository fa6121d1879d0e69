"""The work units of a batch (MUCT rows, photos, a landmark file, a range of a video's frames),
each one partition that fits itself on a worker (:meth:`WorkUnit.rows`); a failure is a row
with its ``error``, never an exception."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from candidefit.errors import CandidefitError, InputError

__all__ = ["WorkUnit", "MuctChunk", "PhotoChunk", "LandmarkFile", "LandmarkChunk", "VideoFile", "VideoRange",
           "FailedInput", "SkippedRows", "FACE_COLUMNS", "error_message", "face_row", "face_rows"]

#: The columns of a row, before the shape and animation parameters (the model's short ids ``SU0`` …
#: ``SU13``, ``AUV0``, ``FAP3`` …) and :data:`TAIL_COLUMNS`.
FACE_COLUMNS = ("chunk", "row", "source", "item", "line", "frame", "time_s", "face", "n_detected",
                "box_x0", "box_y0", "box_x1", "box_y1", "score",
                "yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", "scale_or_focal")
#: The columns after the parameters (``overlay``: the photo's overlay PNG relative to the dataset
#: folder, empty when none was written).
TAIL_COLUMNS = ("e_flip", "e_flipw", "mse_px2", "reprojection_rmse_px", "converged", "method", "warnings",
                "t_read_s", "t_detection_s", "t_landmarks_s", "t_fit_s", "t_pose_s", "error", "overlay")


def error_message(exc: BaseException) -> str:
    """One line for a failed face or input (an unexpected exception: ``internal error (Type): ...``)."""
    text = str(exc) if isinstance(exc, CandidefitError) else f"internal error ({type(exc).__name__}): {exc}"
    return " ".join(text.split())


def _float(value) -> float:
    return math.nan if value is None else float(value)


_RESULT_NAN = ("yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", "scale_or_focal", "e_flipw", "mse_px2",
               "reprojection_rmse_px")


def face_row(model, base: dict[str, Any], result=None, box=None, score=None, timing=None,
             error: str | None = None) -> dict[str, Any]:
    """One row: ``base``, the fit's columns (NaN/None without a result), the stage seconds, the error."""
    return face_rows(model, [base], [result], [box], [score], [timing], [error])[0]


def face_rows(model, bases: list[dict[str, Any]], results: list, boxes: list, scores: list, timings: list,
              errors: list) -> list[dict[str, Any]]:
    """The rows of many faces (each list one entry per row), the parameter columns made at once."""
    from candidefit.photo.rows import POSE_SE_COLUMNS, se_columns

    ids = (*model.shape_unit_ids, *model.animation_unit_ids)
    fitted = [np.concatenate([r.parameters.s, r.parameters.a]) for r in results if r is not None]
    params = iter(np.array(fitted, dtype=float).tolist())
    out = []
    for base, result, box, score, timing, error in zip(bases, results, boxes, scores, timings, errors, strict=True):
        row: dict[str, Any] = {"line": None, "frame": 0, "time_s": math.nan, "face": -1, "n_detected": None,
                               "item": None, "overlay": "", **base, "score": _float(score), "error": error,
                               "t_pose_s": math.nan}
        box = box if box is not None else (None,) * 4
        row.update(zip(("box_x0", "box_y0", "box_x1", "box_y1"), map(_float, box), strict=True))
        timing = timing or {}
        row.update((f"t_{stage}_s", _float(timing.get(stage))) for stage in ("read", "detection", "landmarks", "fit"))
        if result is None:
            row.update(dict.fromkeys((*_RESULT_NAN, *POSE_SE_COLUMNS, *se_columns(model), *ids), math.nan),
                       e_flip=None, converged=None,
                       method=None, warnings="")
        else:
            row.update(_result_values(result, model), **dict(zip(ids, next(params), strict=True)))
        out.append(row)
    return out


def _result_values(result, model) -> dict[str, Any]:
    """The track table's pose, fit and standard-error columns and the batch's own measures."""
    from candidefit.photo.rows import result_columns, warning_codes

    t0 = time.perf_counter()
    values = result_columns(result, model)  # the pose's dict and angles (computed in the fit)
    return dict(values, t_pose_s=time.perf_counter() - t0, mse_px2=float(result.diagnostics.mse_px2),
                converged=bool(result.diagnostics.converged), method=result.method,
                warnings=warning_codes(result))


@dataclass(frozen=True)
class WorkUnit:
    """One partition's worth of work: its ``input`` slug, the ``source`` as given, its ``chunk`` number."""

    fits: ClassVar[bool] = True

    input: str
    source: str
    chunk: int

    @property
    def key(self) -> str:
        """The partition file, relative to the dataset folder."""
        return self.input_key(self.chunk)

    def input_key(self, chunk: int) -> str:
        """The partition file of unit ``chunk`` of this unit's input."""
        return f"input={self.input}/part-{chunk:05d}.parquet"

    @property
    def n_items(self) -> int:
        """Items (faces, photos, frames) this unit stands for in the progress bar."""
        return 1

    @property
    def planned_errors(self) -> tuple[str, ...]:
        """The planning's errors this unit's rows record (reported once, as failure rows)."""
        return ()

    @property
    def draws_overlays(self) -> bool:
        """Whether, with ``overlays``, the unit writes ``_overlays/INPUT`` (photos do)."""
        return False

    def rows(self, state, config) -> list[dict[str, Any]]:
        """Fit the unit with the worker's ``state``; one row per face (failures are rows with ``error``)."""
        raise NotImplementedError

    def _base(self, row: int, **kw) -> dict[str, Any]:
        return {"chunk": self.chunk, "row": row, "source": self.source, **kw}


@dataclass(frozen=True)
class FailedInput(WorkUnit):
    """An input that could not even be planned (missing file, unreadable table): one error row."""

    fits: ClassVar[bool] = False

    message: str = ""

    @property
    def planned_errors(self) -> tuple[str, ...]:
        return (self.message,)

    def rows(self, state, config) -> list[dict[str, Any]]:
        return [face_row(state.model, self._base(0), error=self.message)]


@dataclass(frozen=True)
class SkippedRows(WorkUnit):
    """The rows of a landmark table that give no face: one error row each."""

    fits: ClassVar[bool] = False

    skipped: tuple[tuple[int, str | None, str], ...] = ()

    @property
    def n_items(self) -> int:
        return len(self.skipped)

    @property
    def planned_errors(self) -> tuple[str, ...]:
        return tuple(f"{self.source}:{line}: {reason}" for line, _, reason in self.skipped)

    def rows(self, state, config) -> list[dict[str, Any]]:
        return [face_row(state.model, self._base(k, item=name, line=line), error=error)
                for k, ((line, name, _), error) in enumerate(zip(self.skipped, self.planned_errors, strict=True))]


@dataclass(frozen=True)
class MuctChunk(WorkUnit):
    """Consecutive faces of a MUCT-style table, each fitted with its available points; ``persons``
    (one per face, None: alone) fits one person's faces with one shared shape."""

    names: tuple[str, ...] = ()
    lines: tuple[int, ...] = ()
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 68, 2)), compare=False)
    image_size: tuple[int, int] = (480, 640)
    persons: tuple[str | None, ...] = ()

    @property
    def n_items(self) -> int:
        return len(self.names)

    def rows(self, state, config) -> list[dict[str, Any]]:
        persons = self.persons or (None,) * len(self.names)
        fits: dict[int, tuple] = {}  # face -> (result, error, seconds, person)
        for person in dict.fromkeys(persons):
            ks = [k for k, p in enumerate(persons) if p == person]
            if person is None:
                fits.update((k, (*self._fit(state, config.options, k), None)) for k in ks)
            else:
                fits.update(zip(ks, self._fit_person(state, config.options, ks, person), strict=True))
        results, errors, seconds, shared = zip(*(fits[k] for k in range(len(self.names))), strict=True)
        bases, boxes = [], []
        for k, (name, line, lm, res) in enumerate(zip(self.names, self.lines, self.landmarks, results, strict=True)):
            extra = {"person": shared[k]} if self.persons else {}
            bases.append(self._base(k, item=name, line=int(line), n_detected=None, **extra,
                                    **({"face": 0} if res is not None else {})))
            ok = np.all(np.isfinite(lm), axis=1)
            boxes.append((*np.min(lm[ok], axis=0), *np.max(lm[ok], axis=0)) if res is not None else None)
        return face_rows(state.model, bases, list(results), boxes, [None] * len(bases),
                         [{"fit": t} for t in seconds], list(errors))

    def _fit(self, state, options, k: int) -> tuple:
        """Face ``k`` fitted alone: ``(result or None, error or None, seconds)``."""
        t = time.perf_counter()
        lm = self.landmarks[k]
        try:
            res = state.muct_fitter(np.all(np.isfinite(lm), axis=1), options).fit(lm, image_size=self.image_size)
            return res, None, time.perf_counter() - t
        except Exception as exc:  # noqa: BLE001 - recorded against this face; the others go on
            return None, error_message(exc), time.perf_counter() - t

    def _fit_person(self, state, options, ks: list[int], person: str) -> list[tuple]:
        """The faces ``ks`` fitted with one shared shape (per face ``(result, error, seconds, person)``)."""
        from candidefit.fit.person import PersonView

        t = time.perf_counter()
        fitters = [state.muct_fitter(np.all(np.isfinite(self.landmarks[k]), axis=1), options) for k in ks]
        views = [PersonView(self.landmarks[k], self.image_size, f.scheme, self.names[k]) for k, f in zip(ks, fitters,
                                                                                                       strict=True)]
        try:
            joint = fitters[0].fit_person(views)
        except InputError:
            return [(*self._fit(state, options, k), None) for k in ks]
        share = (time.perf_counter() - t) / len(ks)
        out = []
        for i, res in enumerate(joint.results):
            why = joint.left_out.get(joint.names[i])
            error = None if res is not None else " ".join(str(why).removeprefix("bad input: ").split())
            out.append((res, error, share, None if why else person))
        return out


def _image_rows(unit: WorkUnit, state, k0: int, fit, item: str | None, frame: int = 0,
                time_s: float = math.nan, no_face_error: bool = True) -> list[dict[str, Any]]:
    """The rows of one fitted image: one per face, or one without a face."""
    model = state.model
    if not fit.faces:
        base = unit._base(k0, item=item, frame=frame, time_s=time_s, n_detected=fit.n_detected)
        error = f"no face found{fit.no_face_reason()}" if no_face_error else None
        return [face_row(model, base, timing=fit.timing, error=error)]
    rows = []
    for j, face in enumerate(fit.faces):
        base = unit._base(k0 + j, item=item, frame=frame, time_s=time_s, face=j, n_detected=fit.n_detected)
        timing = {"read": fit.timing.get("read"), **face.timing}
        error = None if face.result.finite else "the fit is not finite (NaN or inf)"
        rows.append(face_row(model, base, face.result, box=face.box, score=face.confidence, timing=timing, error=error))
    return rows


def _name_overlay(rows: list[dict[str, Any]], overlay: str) -> None:
    """Each row of a photo names its ``overlay`` file (every face is drawn on the one image)."""
    for row in rows:
        row["overlay"] = overlay


@dataclass(frozen=True)
class PhotoChunk(WorkUnit):
    """Photos, each detected and fitted; ``names``: their overlay sets' names (one per photo, planned
    by :func:`candidefit.batch.plan.plan_units`; needed with ``overlays``)."""

    @property
    def draws_overlays(self) -> bool:
        return True

    files: tuple[str, ...] = ()
    names: tuple[str, ...] = ()

    @property
    def n_items(self) -> int:
        return len(self.files)

    def rows(self, state, config) -> list[dict[str, Any]]:
        from candidefit.photo.each import fit_each
        from candidefit.photo.pipeline import FaceSearch, FrameStart

        out: list[dict[str, Any]] = []
        try:
            detector = state.detector(config)
        except Exception as exc:  # noqa: BLE001 - no detector: each photo's row says why
            return [face_row(state.model, self._base(k, item=p), error=error_message(exc))
                    for k, p in enumerate(self.files)]

        def rows_of(k: int, fit) -> list[dict[str, Any]]:
            rows = _image_rows(self, state, len(out), fit, self.files[k])
            if config.overlays and fit.faces:
                _name_overlay(rows, state.write_overlay(fit, config, self, self.names[k]))
            return rows

        for path, rows in fit_each(self.files, detector, rows_of, model=state.model, options=config.options,
                                   search=FaceSearch(config.all_faces, config.min_score, config.max_pixels),
                                   start=FrameStart(fitters=state.fitters)):
            # an exception: recorded against this photo; the others went on
            out += rows if isinstance(rows, list) else [face_row(state.model, self._base(len(out), item=path),
                                                                 error=error_message(rows))]
        return out


@dataclass(frozen=True)
class LandmarkFile(WorkUnit):
    """One face's landmark file with its photo beside it or the given image size; ``name``: its overlay
    set's name (planned; needed with ``overlays`` and a photo)."""

    @property
    def draws_overlays(self) -> bool:
        return self.image is not None

    image: str | None = None
    image_size: tuple[int, int] | None = None
    scheme: str = "ibug68"
    name: str = ""

    def rows(self, state, config) -> list[dict[str, Any]]:
        return _landmark_rows(self, state, config, (self.source, self.image, self.name), self.image)


def _landmark_rows(unit: LandmarkFile | LandmarkChunk, state, config, member: tuple[str, str | None, str],
                   error_item: str | None, k0: int = 0) -> list[dict[str, Any]]:
    """The rows of one landmark file ``member`` (``(file, its photo or None, its overlay set's name)``)
    fitted on the worker's held Fitters (``image_size``, ``scheme``: the unit's), rows from ``k0``;
    a failure is one row with ``error_item`` as its item."""
    from candidefit.photo.pipeline import FaceSearch, FrameStart, fit_image

    file, image, name = member
    try:
        if image is None and unit.image_size is None:
            raise InputError("no photo of the same name beside the landmark file, and no image_size given",
                             file, param="image_size")
        fit = fit_image(image, landmarks=file, scheme=unit.scheme, model=state.model,
                        options=config.options, image_size=unit.image_size,
                        search=FaceSearch(max_pixels=config.max_pixels), start=FrameStart(fitters=state.fitters))
        rows = _image_rows(unit, state, k0, fit, image or file)
        if config.overlays and fit.faces and image is not None:
            _name_overlay(rows, state.write_overlay(fit, config, unit, name))
        return rows
    except Exception as exc:  # noqa: BLE001 - recorded against this file; a chunk's others go on
        return [face_row(state.model, unit._base(k0, item=error_item), error=error_message(exc))]


@dataclass(frozen=True)
class LandmarkChunk(WorkUnit):
    """Landmark files of a folder or of landmark-file arguments, each fitted as a :class:`LandmarkFile`
    is (its own rows, its own error row): ``images`` their photos beside them (None: fitted with
    ``image_size``), ``names`` their overlay sets' names (empty without a photo)."""

    files: tuple[str, ...] = ()
    images: tuple[str | None, ...] = ()
    names: tuple[str, ...] = ()
    image_size: tuple[int, int] | None = None
    scheme: str = "ibug68"

    @property
    def n_items(self) -> int:
        return len(self.files)

    @property
    def draws_overlays(self) -> bool:
        return any(image is not None for image in self.images)

    def rows(self, state, config) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        for member in zip(self.files, self.images, self.names, strict=True):
            out += _landmark_rows(self, state, config, member, member[1] or member[0], len(out))
        return out


@dataclass(frozen=True)
class VideoFile(WorkUnit):
    """Every ``every``-th frame of a video's frames ``start`` to ``stop`` (None: the end); as a unit of
    its own, the whole video (datasets made before videos were split)."""

    every: int = 1
    frames: int = 1
    start: int = 0
    stop: int | None = None

    @property
    def n_items(self) -> int:
        end = self.stop if self.stop is not None else max(self.frames, self.start + 1)
        return max(1, -(-end // self.every) - -(-self.start // self.every))

    def rows(self, state, config) -> list[dict[str, Any]]:
        from candidefit.photo.imaging import iter_video_frames
        from candidefit.photo.pipeline import FaceSearch, FrameStart, fit_image

        out: list[dict[str, Any]] = []
        try:
            frames = iter_video_frames(self.source, self.start)
        except Exception as exc:  # noqa: BLE001 - a missing or corrupt video: one error row
            if self.start and self._readable():
                return []  # the video ends before this range (its container declared more frames)
            return [face_row(state.model, self._base(0, frame=self.start), error=error_message(exc))]
        try:
            mark = time.perf_counter()  # t_read_s: the decoding since the last frame fitted (skipped ones too)
            for index, time_s, frame in frames:
                if self.stop is not None and index >= self.stop:
                    break
                if index % self.every:
                    continue
                time_s = round(float(time_s), 6)  # as the track table (photo.rows.frame_row)
                t = time.perf_counter()
                try:
                    fit = fit_image(frame, state.detector(config), model=state.model, options=config.options,
                                    search=FaceSearch(config.all_faces, config.min_score),
                                    start=FrameStart(fitters=state.fitters))
                    fit.timing["read"] = t - mark
                    out += _image_rows(self, state, len(out), fit, None, index, time_s, False)
                except Exception as exc:  # noqa: BLE001 - recorded against this frame
                    out.append(face_row(state.model, self._base(len(out), frame=index, time_s=time_s),
                                        timing={"read": t - mark, "fit": time.perf_counter() - t},
                                        error=error_message(exc)))
                mark = time.perf_counter()
        finally:
            frames.close()
        return out


    def _readable(self) -> bool:
        """Whether the video's first frame can be read."""
        from candidefit.photo.imaging import iter_video_frames

        try:
            iter_video_frames(self.source).close()
        except Exception:  # noqa: BLE001 - any reason: not readable
            return False
        return True


@dataclass(frozen=True)
class VideoRange(VideoFile):
    """A range of ``video_chunk`` frames of a video (a killed run resumes at the first not written)."""


def frames_of(path: Path) -> int:
    """The frame count a video's container declares (1 if unknown)."""
    from candidefit.photo.imaging import iter_video_frames

    frames = iter_video_frames(path)
    try:
        return max(1, int(frames.frame_count or 1))
    finally:
        frames.close()
