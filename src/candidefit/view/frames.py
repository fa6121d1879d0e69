"""The images under the mesh: a photo, or each track row's video frame, as JPEG bytes scaled to
:data:`TRACK_IMAGE_SIDE`; at most :data:`MAX_TRACK_IMAGES` frames (every k-th beyond) and
:data:`MAX_TRACK_IMAGE_BYTES` bytes are embedded, a row without its own showing the nearest
earlier one."""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from candidefit.errors import InputError
from candidefit.photo.imaging import iter_video_frames

__all__ = ["Background", "FrameImages", "encode_jpeg", "read_frame_images", "image_of_row", "MAX_TRACK_IMAGES",
           "MAX_TRACK_IMAGE_BYTES", "TRACK_IMAGE_SIDE", "TRACK_JPEG_QUALITY"]

#: Most video frames a track's page embeds (beyond: every k-th frame).
MAX_TRACK_IMAGES = 500
#: Most bytes of JPEG a track's page embeds (about 4/3 of it in the page: base64).
MAX_TRACK_IMAGE_BYTES = 32 * 1024 * 1024
#: A track's frames are scaled down to at most this many pixels on the longer side.
TRACK_IMAGE_SIDE = 640
#: JPEG quality of a track's frames.
TRACK_JPEG_QUALITY = 70


@dataclass(frozen=True, eq=False)
class Background:
    """The photo or video frame under the mesh: JPEG bytes, their ``width``/``height``, ``scale``
    (JPEG pixels per image pixel, ≤ 1) and whether it is a ``video_frame``."""

    jpeg: bytes
    width: int
    height: int
    scale: float = 1.0
    video_frame: bool = False


@dataclass(frozen=True, eq=False)
class FrameImages:
    """The embedded video frames of a track: the JPEGs (all of one size), their video frame indices
    (increasing), the ``stride`` used and ``notes`` on what was left out."""

    jpegs: tuple[bytes, ...]
    video_frames: tuple[int, ...]
    first: Background
    stride: int = 1
    notes: tuple[str, ...] = ()


def encode_jpeg(image: np.ndarray, side: int, quality: int, path: Path, video_frame: bool = False) -> Background:
    """``image`` (BGR) scaled down to at most ``side`` pixels on its longer side, as JPEG bytes
    (InputError naming ``path`` when OpenCV cannot encode it)."""
    import cv2  # the caller read the image with OpenCV

    h, w = image.shape[:2]
    scale = min(1.0, side / max(h, w))
    if scale < 1.0:
        image = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise InputError("cannot encode the image as JPEG", path)
    return Background(buf.tobytes(), int(image.shape[1]), int(image.shape[0]), image.shape[1] / w, video_frame)


def read_frame_images(video: str | Path, wanted: Sequence[int]) -> FrameImages:
    """The frames ``wanted`` (video frame indices, any order) of ``video`` as :class:`FrameImages`;
    InputError when the video cannot be read or has none of them."""
    video = Path(video)
    distinct = sorted({int(k) for k in wanted if k >= 0})
    stride = max(1, math.ceil(len(distinct) / MAX_TRACK_IMAGES))  # every stride-th: at most MAX_TRACK_IMAGES
    kept = distinct[::stride]
    if not kept:
        raise InputError("no frame of the video is wanted (the table has no frame numbers)", video)
    todo = set(kept)
    jpegs: list[Background] = []
    indices: list[int] = []
    size = 0
    with closing(iter_video_frames(video, start=kept[0])) as frames:
        for index, _, image in frames:
            if index > kept[-1] or size >= MAX_TRACK_IMAGE_BYTES:
                break
            if index in todo:
                jpegs.append(encode_jpeg(image, TRACK_IMAGE_SIDE, TRACK_JPEG_QUALITY, video, True))
                indices.append(index)
                size += len(jpegs[-1].jpeg)
    notes = _notes(kept, indices, stride, size)
    return FrameImages(tuple(b.jpeg for b in jpegs), tuple(indices), jpegs[0], stride, notes)


def _notes(kept: Sequence[int], indices: Sequence[int], stride: int, size: int) -> tuple[str, ...]:
    notes = []
    if stride > 1:
        notes.append(f"one video frame in {stride} is embedded (at most {MAX_TRACK_IMAGES} per page): the other "
                     "frames show the nearest earlier one under their mesh")
    if len(indices) < len(kept):
        why = (f"the page holds at most {MAX_TRACK_IMAGE_BYTES // 2**20} MiB of images"
               if size >= MAX_TRACK_IMAGE_BYTES else "the video ends there")
        notes.append(f"the frames after video frame {indices[-1]} keep its image ({why})")
    return tuple(notes)


def image_of_row(images: FrameImages, frame: float | None) -> int | None:
    """The index of the embedded image shown for a row of video frame ``frame``: its own, else
    the nearest earlier one (the first for a row before it); None: the row has no frame number."""
    if frame is None:
        return None
    k = int(np.searchsorted(np.asarray(images.video_frames), int(frame), side="right")) - 1
    return max(k, 0)
