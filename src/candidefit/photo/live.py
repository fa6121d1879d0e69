"""Live video input (``track --source``): :func:`open_source` gives a camera's, a stream's or a
video file's frames as :class:`candidefit.photo.imaging.VideoFrames`; :func:`pose_line` is the
per-frame line printed.
"""

from __future__ import annotations

import os
import stat
import time
import warnings
from collections.abc import Generator
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from candidefit.errors import InputError
from candidefit.photo.detect import _import_cv2
from candidefit.photo.imaging import VideoFrames, c_stderr_silenced, capture_rates
from candidefit.util.files import file_kind
from candidefit.util.paths import stored_path

__all__ = ["source_frames", "open_source", "check_source", "source_name", "pose_line", "ypr_text"]


def _capture_target(source: str) -> int | str:
    """A camera index for a source of digits, else the text itself (a URL or a path)."""
    text = str(source).strip()
    if not text:
        raise InputError("source must be a camera number, a stream URL or a video file, got ''", param="source")
    return int(text) if text.isdigit() else text


def check_source(source: str) -> None:
    """Refuse (InputError, ``param='source'``) a path OpenCV would wait on forever: a FIFO, a socket, a folder."""
    target = _capture_target(source)
    if isinstance(target, int) or "://" in target:
        return
    try:
        mode = os.stat(target).st_mode
    except (OSError, ValueError):
        return
    if not (stat.S_ISREG(mode) or stat.S_ISCHR(mode)):
        raise InputError(f"source {target!r}: is {file_kind(mode)}, not a video file or camera device",
                         param="source")


def source_name(source: str) -> str:
    """The output name of a source: ``camera0`` for a camera, else the URL's or file's last part."""
    target = _capture_target(source)
    if isinstance(target, int):
        return f"camera{target}"
    stem = target.rstrip("/").rsplit("/", 1)[-1].split("?", 1)[0].rsplit(".", 1)[0]
    return stem or "stream"


def source_record(source: str) -> str:
    """What a track's manifest records as its ``video``: a file's absolute path, ``camera N`` for
    a camera, a URL without its user and password.

    >>> source_record("0"), source_record("rtsp://me:pw@cam.local/live")
    ('camera 0', 'rtsp://cam.local/live')
    """
    target = _capture_target(source)
    if isinstance(target, int):
        return f"camera {target}"
    if "://" not in target:
        return stored_path(target)
    url = urlsplit(target)
    return urlunsplit(url._replace(netloc=url.netloc.rsplit("@", 1)[-1]))


def source_frames(cap, source: str, first: np.ndarray, fps: float, frame_count: int | None) -> VideoFrames:
    """The frames of an opened capture ``cap`` from its first frame ``first`` on, timed by the clock
    (by ``fps`` for a file of ``frame_count`` frames); a source that stops early ends them with a warning."""

    def frames() -> Generator[tuple[int, float, np.ndarray], None, None]:
        t0 = time.perf_counter()
        index, frame = 0, first
        try:
            while True:
                yield index, time.perf_counter() - t0 if frame_count is None else index / fps, frame
                ok, frame = cap.read()
                if not ok or frame is None or frame.size == 0:
                    break
                index += 1
        finally:
            cap.release()
        if frame_count is None or index + 1 < frame_count - 1:  # a live source, or a file cut short
            warnings.warn(f"{source}: the source stopped delivering frames after {index + 1}", stacklevel=2)

    return VideoFrames(frames(), fps, frame_count, cap.release)


def open_source(source: str) -> VideoFrames:
    """Open a camera (digits), a stream URL or a video file with OpenCV and read its first frame
    (``fps`` 30 when undeclared); InputError naming the source when it cannot be opened or
    delivers nothing.
    """
    cv2 = _import_cv2()
    check_source(source)
    target = _capture_target(source)
    with c_stderr_silenced():
        cap = cv2.VideoCapture(target)
        opened = cap.isOpened()
        ok, first = cap.read() if opened else (False, None)
    if not opened:
        cap.release()
        raise InputError(f"source {source!r}: OpenCV cannot open it (no such camera, stream or video)",
                         param="source")
    if not ok or first is None or first.size == 0:
        cap.release()
        raise InputError(f"source {source!r}: opened, but it delivers no frame", param="source")
    fps, count = capture_rates(cv2, cap, 30.0)
    return source_frames(cap, str(source), first, fps, count if isinstance(target, str) else None)


def pose_line(index: int, face, names: tuple[str, ...] | list[str], strongest: int = 3) -> str:
    """One frame's line: the head pose (degrees) and the ``strongest`` action units (``names``) by
    magnitude, leaving out those these landmarks do not determine (``parameters.undetermined``)."""
    if face is None:
        return f"frame {index}: no face"
    p = face.result.parameters
    a = np.asarray(p.a, dtype=float)
    magnitude = np.where([i in p.undetermined for i in p.animation_ids], -1.0, np.abs(a))
    top = np.argsort(-magnitude, kind="stable")[:strongest]
    units = ", ".join(f"{names[k]} {a[k]:+.2f}" for k in top)
    return f"frame {index}: yaw/pitch/roll {ypr_text(face.result)} deg; {units}"


def ypr_text(result, sep: str = "/") -> str:
    """Yaw, pitch and roll of a result's head pose in whole degrees joined by ``sep`` (``-``: no pose).

    >>> ypr_text(type("R", (), {"pose": None})())
    '-/-/-'
    """
    pose = {} if result.pose is None else result.pose.to_dict()
    return sep.join("-" if pose.get(k) is None else str(round(pose[k])) for k in ("yaw", "pitch", "roll"))  # no -0
