"""Live video input: a camera device or a stream URL that OpenCV opens (``track --source``).

:func:`open_source` returns the frames of a camera (``"0"``, ``"1"``, ...), a stream URL
(``rtsp://``, ``http://``, ...) or a video file path in the interface of
:class:`candidefit.photo.imaging.VideoFrames` (``fps``, ``frame_count``, iteration over
``(index, time_s, frame)``, ``close``), for :func:`candidefit.photo.tracking.track_video`'s
``frames`` argument. A source that stops delivering frames (a camera unplugged, a stream
dropped) ends the iteration with a warning naming the frames read; the track of the frames
before is then written as usual. :func:`pose_line` is the per-frame line ``track --source``
prints: the head pose and the strongest action units.
"""

from __future__ import annotations

import math
import os
import stat
import time
import warnings
from collections.abc import Generator

import numpy as np

from candidefit.errors import InputError
from candidefit.util.files import file_kind

__all__ = ["SourceFrames", "open_source", "check_source", "source_name", "pose_line"]


def _capture_target(source: str) -> int | str:
    """A camera index for a source of digits, else the text itself (a URL or a path)."""
    text = str(source).strip()
    if not text:
        raise InputError("source must be a camera number, a stream URL or a video file, got ''", param="source")
    return int(text) if text.isdigit() else text


def check_source(source: str) -> None:
    """Refuse a source path that names something OpenCV's open would wait on forever: a FIFO
    (it waits for a writer, in C code that no signal handler interrupts), a socket, a folder.
    A regular file and a character device (a camera, ``/dev/video0``) are left to OpenCV, as are
    camera numbers, URLs and paths that do not exist (OpenCV's own error).

    Raises
    ------
    InputError
        Naming ``--source`` (``param='source'``).
    """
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


class SourceFrames:
    """The frames of an opened camera, stream or video file: iterate for ``(index, time_s, frame)``.

    Attributes
    ----------
    source : str
    fps : float
        The frame rate the source declares (30 when it declares none).
    frame_count : int or None
        The frame count a file declares; None for a camera or stream.
    """

    def __init__(self, cap, source: str, first: np.ndarray, fps: float, frame_count: int | None):
        self.source = source
        self.fps = fps
        self.frame_count = frame_count
        self._cap = cap
        self._gen = self._frames(first)

    def _frames(self, first: np.ndarray) -> Generator[tuple[int, float, np.ndarray], None, None]:
        t0 = time.perf_counter()
        index, frame = 0, first
        try:
            while True:
                yield index, time.perf_counter() - t0 if self.frame_count is None else index / self.fps, frame
                ok, frame = self._cap.read()
                if not ok or frame is None or frame.size == 0:
                    break
                index += 1
        finally:
            self._cap.release()
        if self.frame_count is None or index + 1 < self.frame_count - 1:  # a live source, or a file cut short
            warnings.warn(f"{self.source}: the source stopped delivering frames after {index + 1}", stacklevel=2)

    def __iter__(self) -> SourceFrames:
        return self

    def __next__(self) -> tuple[int, float, np.ndarray]:
        return next(self._gen)

    def close(self) -> None:
        """Release the source (also done when the frames run out)."""
        self._gen.close()
        self._cap.release()


def open_source(source: str) -> SourceFrames:
    """Open a camera (``"0"``), a stream URL or a video file with OpenCV and read its first frame.

    Parameters
    ----------
    source : str
        Digits: a camera device number; anything else: a URL or a path OpenCV opens.

    Returns
    -------
    SourceFrames

    Raises
    ------
    InputError
        Naming the source: a FIFO, socket or folder (:func:`check_source`), OpenCV
        cannot open it, or it delivers no frame.
    """
    from candidefit.photo.detect import _import_cv2
    from candidefit.photo.imaging import c_stderr_silenced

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
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else 30.0
    declared = cap.get(cv2.CAP_PROP_FRAME_COUNT) if isinstance(target, str) else 0
    count = int(declared) if declared and math.isfinite(declared) and declared > 0 else None
    return SourceFrames(cap, str(source), first, fps, count)


def pose_line(index: int, face, names: tuple[str, ...] | list[str], strongest: int = 3) -> str:
    """One frame's line: head pose (degrees) and the ``strongest`` action units by magnitude.

    Parameters
    ----------
    index : int
        Frame number.
    face : FaceFit or None
        The frame's fitted face (None: no face).
    names : sequence of str
        Action unit names, in parameter order.
    strongest : int
        How many units to list.

    Returns
    -------
    str
    """
    if face is None:
        return f"frame {index}: no face"
    r = face.result
    pose = {} if r.pose is None else r.pose.to_dict()
    ypr = "/".join("-" if pose.get(k) is None else f"{pose[k]:.0f}" for k in ("yaw", "pitch", "roll"))
    a = np.asarray(r.parameters.a, dtype=float)
    top = np.argsort(-np.abs(a))[:strongest]
    units = ", ".join(f"{names[k]} {a[k]:+.2f}" for k in top)
    return f"frame {index}: yaw/pitch/roll {ypr} deg; {units}"
