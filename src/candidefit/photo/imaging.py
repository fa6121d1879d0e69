"""Image and video input/output and fit overlays (OpenCV): images are ``HxWx3`` uint8 BGR; a bad
file raises InputError naming it; every file is written atomically.
"""

from __future__ import annotations

import io
import math
import os
import re
import sys
import warnings
from collections.abc import Callable, Generator, Iterator
from contextlib import ExitStack, contextmanager, suppress
from fractions import Fraction
from pathlib import Path
from typing import Any, Literal

import numpy as np

from candidefit.errors import InputError
from candidefit.util.atomic import atomic_path, cannot_write, write_file
from candidefit.util.files import DEFAULT_MAX_PIXELS, check_regular_file, read_regular_file
from candidefit.util.paths import opencv_path, shown_path
from candidefit.util.words import counted

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "is_image_name", "is_video_name", "skipped_files_line", "read_image",
           "write_image", "encode_image", "as_bgr", "image_header_size", "c_stderr_silenced", "DEFAULT_MAX_PIXELS",
           "count_video_frames", "VideoFrames", "capture_rates", "draw_overlay", "mesh_edges", "line_thickness",
           "iter_video_frames", "VideoOverlayWriter", "DEFAULT_FOURCC", "H264_FOURCCS"]

#: File name endings (lower case) of the still images read from a folder: the formats ``imdecode``
#: reads in every supported OpenCV (4.8 to 5); :func:`read_image` decodes any named file by content.
IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".jpe", ".png", ".bmp", ".dib", ".tif", ".tiff", ".webp",
                                   ".jp2", ".ppm", ".pgm", ".pbm", ".pnm", ".pfm", ".sr", ".ras", ".hdr", ".pic")
#: File name endings (lower case) of the videos candidefit reads (OpenCV's FFmpeg backend).
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")


def is_image_name(name: str | os.PathLike) -> bool:
    """Whether the file name ends in one of :data:`IMAGE_SUFFIXES` (any case)."""
    return os.path.splitext(os.fspath(name))[1].lower() in IMAGE_SUFFIXES


def is_video_name(name: str | os.PathLike) -> bool:
    """Whether the file name ends in one of :data:`VIDEO_SUFFIXES` (any case)."""
    return os.path.splitext(os.fspath(name))[1].lower() in VIDEO_SUFFIXES


def skipped_files_line(folder: str | os.PathLike, names: list[str], why: str) -> str | None:
    """The one line that says which files of ``folder`` were left out: ``FOLDER: skipped N
    file(s) (WHY): a, b, c, …`` (three named); None when ``names`` is empty."""
    if not names:
        return None
    shown = ", ".join(names[:3]) + (", …" if len(names) > 3 else "")
    return f"{os.fspath(folder)}: skipped {counted(len(names), 'file')} ({why}): {shown}"


#: Video codec (fourcc) used for each file suffix when none is given: H.264 (``avc1``, written
#: with PyAV's libx264 as yuv420p, which browsers play; OpenCV's wheel has no H.264 encoder) for
#: the MPEG-4 containers, Motion-JPEG (OpenCV) for .avi and .mkv. Any other fourcc is OpenCV's.
DEFAULT_FOURCC = {".mp4": "avc1", ".m4v": "avc1", ".mov": "avc1", ".avi": "MJPG", ".mkv": "MJPG"}
#: The fourccs written as H.264 through PyAV (:class:`_H264Writer`).
H264_FOURCCS = frozenset({"avc1", "h264", "H264", "x264", "X264"})

# Colours (BGR) of the overlay.
MESH_COLOR = (255, 200, 0)  # light blue wireframe
LANDMARK_COLOR = (0, 255, 0)  # green dots: detected/annotated landmarks
PROJECTED_COLOR = (0, 0, 255)  # red crosses: fitted (projected) landmark positions
RESIDUAL_COLOR = (0, 255, 255)  # yellow: landmark -> fitted position

_SHIFT = 4  # fixed-point fraction bits for sub-pixel anti-aliased drawing
_MAX_COORD = 2**31 / 2**_SHIFT / 4  # keep fixed-point coordinates far from int32 overflow


def _cv2(needs: str = "image input/output", hint: str = "pip install 'candidefit[image]'"):
    """OpenCV, or InputError saying what ``needs`` it and the ``hint`` to install it."""
    # FFmpeg's own messages ("moov atom not found", ...) would add lines of noise to our one
    # clear error line per bad video; users can still raise the level through the variable
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    try:
        import cv2  # noqa: PLC0415
    except ImportError as exc:
        raise InputError(f"{needs} needs OpenCV ({exc}): {hint}") from None
    return cv2


# --------------------------------------------------------------------------- still images

_JPEG_MARKER = re.compile(rb"\xff[^\x00\xd0-\xd7]")  # a marker inside entropy-coded data


def _jpeg_is_complete(data: bytes) -> bool:
    """True if the JPEG ``data`` reaches its end-of-image marker (OpenCV 4 decodes a truncated one)."""
    i, n = 2, len(data)
    while i + 1 < n:
        if data[i] != 0xFF:
            return False
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0xD9:  # end of image
            return True
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        if i + 3 >= n:
            return False
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker
            m = _JPEG_MARKER.search(data, i)
            if m is None:
                return False
            i = m.start()
    return False


#: Bytes per allowed pixel that an image file may hold (16-bit RGBA uncompressed is 8).
_BYTES_PER_PIXEL = 8
_MIN_MAX_BYTES = 64 * 2**20


@contextmanager
def c_stderr_silenced() -> Iterator[None]:
    """Send what C libraries print on file descriptor 2 to ``/dev/null`` while inside."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable fd 2
        yield
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 2)
        finally:
            os.close(devnull)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


#: The formats whose EXIF orientation OpenCV applies when decoding, and Pillow not when opening
#: (a TIFF's it applies: its size is already the displayed one).
_TURNED_ON_DECODING = ("JPEG", "MPO", "PNG", "WEBP")


def image_header_size(data: bytes) -> tuple[int, int] | int | None:
    """``(width, height)`` of an encoded image from its header (Pillow), as displayed (and decoded by
    :func:`read_image`: an EXIF orientation of a quarter turn swaps them); the pixel count alone
    beyond Pillow's bomb check; None when Pillow is missing or does not know the format."""
    try:
        from PIL import Image
    except ImportError:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # DecompressionBombWarning: we judge the size ourselves
            with Image.open(io.BytesIO(data)) as im:
                w, h = int(im.size[0]), int(im.size[1])
                return (h, w) if _quarter_turned(im) else (w, h)
    except Image.DecompressionBombError as e:  # "Image size (N pixels) exceeds limit of ..."
        found = re.search(r"\((\d+) pixels\)", str(e))
        return int(found.group(1)) if found else 2 * int(Image.MAX_IMAGE_PIXELS or 0) + 1
    except Exception:  # noqa: BLE001 - unknown or corrupt header: OpenCV decides
        return None


def _quarter_turned(im) -> bool:
    """Whether the opened Pillow image ``im`` is displayed a quarter turned (EXIF orientation 5-8)."""
    if im.format not in _TURNED_ON_DECODING:
        return False
    try:
        return im.getexif().get(0x0112) in (5, 6, 7, 8)
    except Exception:  # noqa: BLE001 - a corrupt EXIF block: the size as stored
        return False


def _check_pixels(size: tuple[int, int] | int, max_pixels: int | None, path) -> None:
    pixels = size if isinstance(size, int) else size[0] * size[1]
    if max_pixels and pixels > max_pixels:
        dims = "" if isinstance(size, int) else f"{size[0]} x {size[1]} = "
        raise InputError(f"max_pixels {max_pixels} refuses this image of {dims}{pixels:,} pixels "
                         f"({pixels / 1e6:.1f} MP; downscale it, or raise the limit; 0 = no limit)", path=path,
                         param="max_pixels")


def read_image(path: str | Path, max_pixels: int | None = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read a photo (any format OpenCV decodes) as an ``HxWx3`` uint8 BGR array.

    ``max_pixels``: refuse images of more pixels, from the header where Pillow reads it (0 or None:
    no limit); it also bounds the file size to 8 bytes per pixel (at least 64 MB). InputError for a
    missing, non-regular (FIFO, device), too large, undecodable or truncated file.
    """
    cv2 = _cv2()
    max_bytes = max(_MIN_MAX_BYTES, _BYTES_PER_PIXEL * max_pixels) if max_pixels else None
    if is_video_name(path) and Path(path).is_file():  # by its name: a video may also be too large to read here
        raise InputError("a video, not a photo: track_video (candidefit track) reads videos", path=path)
    data = read_regular_file(path, max_bytes, "image", empty=False)
    header = image_header_size(data)
    if header is not None:
        _check_pixels(header, max_pixels, path)
    if data[:3] == b"\xff\xd8\xff" and not _jpeg_is_complete(data):
        raise InputError("JPEG file is truncated or corrupt (no end-of-image marker)", path=path)
    with c_stderr_silenced():
        try:
            image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
        except cv2.error:  # e.g. above OpenCV's own pixel limit
            image = None
    if image is None or image.size == 0:
        raise InputError("not an image file OpenCV can read (unknown format or corrupt data)", path=path)
    _check_pixels((image.shape[1], image.shape[0]), max_pixels, path)
    _warn_if_transparent(cv2, data, path)
    return image


#: An image of which fewer pixels than this share are at least half opaque is "transparent".
TRANSPARENT_SHARE = 0.01


def _warn_if_transparent(cv2, data: bytes, path) -> None:
    """Warn when the alpha channel of the image file ``data`` hides (almost) all of it."""
    png = data[:8] == b"\x89PNG\r\n\x1a\n"
    if png and not (len(data) > 25 and data[25] in (4, 6)) and b"tRNS" not in data:  # colour type without alpha
        return
    if not (png or data[8:12] == b"WEBP" or data[:4] in (b"II*\x00", b"MM\x00*")):  # no other format has alpha
        return
    full = None
    with c_stderr_silenced(), suppress(cv2.error):
        full = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if full is None or full.ndim != 3 or full.shape[2] != 4 or full.dtype.kind != "u":
        return
    visible = float(np.mean(full[..., 3] >= np.iinfo(full.dtype).max / 2))
    if visible < TRANSPARENT_SHARE:
        warnings.warn(f"{shown_path(path)}: the image is transparent ({visible:.1%} of its pixels at least half "
                      "opaque): a viewer shows (almost) nothing, but its colour channels are fitted", stacklevel=3)


def _check_image(img: np.ndarray, what: str = "image") -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise InputError(f"{what} must be uint8, got {img.dtype}")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))) or min(img.shape[:2]) < 1:
        raise InputError(f"{what} must be HxW, HxWx3 or HxWx4 and non-empty, got shape {img.shape}")
    return img


def as_bgr(image: np.ndarray, what: str = "image") -> np.ndarray:
    """A uint8 grey, BGR or BGRA image as a contiguous ``HxWx3`` BGR array (InputError naming
    ``what`` for any other)."""
    img = _check_image(image, what)
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(img)
    cv2 = _cv2()
    return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR if img.ndim == 3 and img.shape[2] == 4 else cv2.COLOR_GRAY2BGR)


def encode_image(image: np.ndarray, suffix: str, path: str | Path | None = None) -> bytes:
    """``image`` encoded in the format of ``suffix`` (``'.png'``, ...); InputError naming ``path`` if not."""
    cv2 = _cv2()
    image = _check_image(image)
    ok = False
    if suffix and suffix.isascii():
        with suppress(cv2.error):
            ok, buf = cv2.imencode(suffix, image)
    if not ok:
        raise InputError(f"cannot write images of type {suffix or '(no suffix)'!r}; use .png or .jpg", path=path)
    return buf.tobytes()


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write ``image`` (uint8 BGR, BGRA or grey) to ``path`` atomically, the suffix picking the format;
    returns ``path``; InputError when it cannot."""
    return write_file(path, encode_image(image, Path(path).suffix, path))


# --------------------------------------------------------------------------- overlays


def mesh_edges(triangles: np.ndarray) -> np.ndarray:
    """The unique undirected edges (E, 2) of triangles (F, 3), each once as ``(i, j)``, ``i < j``, sorted.

    >>> mesh_edges(np.array([[0, 1, 2], [2, 1, 3]])).tolist()
    [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    """
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise InputError(f"triangles must be an (F, 3) integer array, got shape {tri.shape} {tri.dtype}")
    pairs = tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]  # degenerate triangles give no self-loops
    return np.unique(pairs, axis=0).astype(np.int64)


def line_thickness(shape: tuple[int, ...]) -> int:
    """Overlay line width in pixels for an image of ``shape``: 1 px per 800 px of diagonal (at least 1)."""
    return max(1, int(round(math.hypot(shape[0], shape[1]) / 800.0)))


def _points(a, name: str, allow_nan: bool) -> np.ndarray:
    pts = np.asarray(a, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"{name} must have shape (N, 2), got {pts.shape}")
    if not allow_nan and not np.all(np.isfinite(pts)):
        raise InputError(f"{name} contain non-finite values")
    return pts


def _fixed(pts: np.ndarray) -> np.ndarray:
    """Pixel coordinates -> int32 fixed point with :data:`_SHIFT` fraction bits (clipped)."""
    return np.round(np.clip(pts, -_MAX_COORD, _MAX_COORD) * (1 << _SHIFT)).astype(np.int32)


def _draw_segments(cv2, img, starts, ends, color, thickness):
    """Draw all segments ``starts[k] -> ends[k]`` (K, 2) in one anti-aliased OpenCV call."""
    if len(starts) == 0:
        return
    segs = _fixed(np.stack([starts, ends], axis=1))  # (K, 2, 2)
    cv2.polylines(img, list(segs), False, color, int(thickness), cv2.LINE_AA, _SHIFT)


def draw_overlay(
    image: np.ndarray,
    mesh_points: np.ndarray,
    edges: np.ndarray,
    landmarks: np.ndarray | None = None,
    projected_landmarks: np.ndarray | None = None,
    *,
    thickness: int | None = None,
) -> np.ndarray:
    """A copy of ``image`` with the wireframe (``mesh_points`` (N, 2) joined by ``edges``), the
    ``landmarks`` as dots (NaN rows skipped) and their ``projected_landmarks`` as crosses joined to
    them; ``thickness`` default :func:`line_thickness`."""
    cv2 = _cv2()
    out = as_bgr(image).copy()
    t = line_thickness(out.shape) if thickness is None else int(thickness)
    if t < 1:
        raise InputError(f"overlay thickness must be at least 1, got {thickness}")

    mesh = _points(mesh_points, "mesh points", allow_nan=False)
    e = np.asarray(edges)
    if e.size == 0:
        e = e.reshape(0, 2)
    if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
        raise InputError(f"edges must be an (E, 2) integer array, got shape {e.shape} {e.dtype}")
    if e.size and (e.min() < 0 or e.max() >= len(mesh)):
        bad = int(e.max()) if e.max() >= len(mesh) else int(e.min())
        raise InputError(f"edges refer to vertex {bad}, but there are {len(mesh)} mesh points")
    _draw_segments(cv2, out, mesh[e[:, 0]], mesh[e[:, 1]], MESH_COLOR, t)

    lm = None if landmarks is None else _points(landmarks, "landmarks", allow_nan=True)
    pj = None if projected_landmarks is None else _points(projected_landmarks, "projected landmarks", allow_nan=True)
    if lm is not None and pj is not None:
        if len(lm) != len(pj):
            raise InputError(f"{len(lm)} landmarks but {len(pj)} projected landmarks")
        both = np.all(np.isfinite(lm), axis=1) & np.all(np.isfinite(pj), axis=1)
        _draw_segments(cv2, out, lm[both], pj[both], RESIDUAL_COLOR, max(1, t // 2))
    if pj is not None:
        p = pj[np.all(np.isfinite(pj), axis=1)]
        r = 2.0 * t + 1.0  # half-size of a cross
        dx, dy = np.array([r, 0.0]), np.array([0.0, r])
        ends_a, ends_b = np.concatenate([p - dx, p - dy]), np.concatenate([p + dx, p + dy])
        _draw_segments(cv2, out, ends_a, ends_b, PROJECTED_COLOR, t)
    if lm is not None:
        p = lm[np.all(np.isfinite(lm), axis=1)]
        # OpenCV draws thick lines with round caps: a zero-length segment is a filled disc.
        _draw_segments(cv2, out, p, p, LANDMARK_COLOR, 2 * t + 1)
    return out


# --------------------------------------------------------------------------- video


class VideoFrames:
    """The frames of an opened video file or live source: iterate for ``(index, time_s, frame)``;
    ``fps`` and ``frame_count`` (the container's estimate; None: unknown, or live).
    """

    def __init__(self, frames: Generator[tuple[int, float, np.ndarray], None, None], fps: float,
                 frame_count: int | None, release: Callable[[], object]):
        self.fps, self.frame_count = fps, frame_count
        self._gen, self._release = frames, release

    def __iter__(self) -> VideoFrames:
        return self

    def __next__(self) -> tuple[int, float, np.ndarray]:
        return next(self._gen)

    def close(self) -> None:
        """Release the video (also done when the frames run out)."""
        self._gen.close()
        self._release()  # if iteration never started


def capture_rates(cv2, cap, default_fps: float) -> tuple[float, int | None]:
    """An opened capture's frame rate (``default_fps`` when undeclared) and declared frame count (None)."""
    fps, declared = cap.get(cv2.CAP_PROP_FPS), cap.get(cv2.CAP_PROP_FRAME_COUNT)
    count = int(declared) if declared and math.isfinite(declared) and declared > 0 else None
    return (float(fps) if fps and math.isfinite(fps) and fps > 0 else default_fps), count


def iter_video_frames(path: str | Path, start: int = 0) -> VideoFrames:
    """The frames of a video file (any format OpenCV's FFmpeg reads) from frame ``start`` on, as
    :class:`VideoFrames`; InputError at once for a missing, non-regular, corrupt or empty video (the
    first frame is decoded here); a warning when decoding stops before the declared frame count.
    """
    cv2 = _cv2()
    path = Path(path)
    start = int(start)
    if start < 0:
        raise InputError(f"start must be a frame index >= 0, got {start}", param="start")
    check_regular_file(path, None, "video", empty=False)
    stack = ExitStack()
    try:
        name = stack.enter_context(opencv_path(path))
        with c_stderr_silenced():
            cap = cv2.VideoCapture(name)
            stack.callback(cap.release)
            if not cap.isOpened():
                raise InputError("not a video file OpenCV can open (unknown format or corrupt data)", path=path)
            if start and not (cap.set(cv2.CAP_PROP_POS_FRAMES, start)
                              and cap.get(cv2.CAP_PROP_POS_FRAMES) == start):
                cap.release()  # no exact seek: from the start, frame by frame
                cap.open(name)
                for _ in range(start):
                    if not cap.grab():
                        break
            ok, first = cap.read()
        if not ok or first is None or first.size == 0:
            where = f" at frame {start} or after it" if start else ""
            raise InputError(f"video has no decodable frame{where} (empty or corrupt)", path=path)
        fps, count = capture_rates(cv2, cap, 25.0)
        return VideoFrames(_frames(cv2, cap, path, first, stack, start), fps, count, stack.close)
    except BaseException:
        stack.close()
        raise


def _frames(cv2, cap, path: Path, first: np.ndarray, stack: ExitStack,
            start: int = 0) -> Generator[tuple[int, float, np.ndarray], None, None]:
    fps = cap.get(cv2.CAP_PROP_FPS)
    declared = cap.get(cv2.CAP_PROP_FRAME_COUNT)
    index, frame = start, first
    with stack:  # releases the capture and removes an ASCII link
        while True:
            t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0  # of the frame just read
            if index > 0 and not t > 0:  # backends without timestamps
                t = index / fps if fps > 0 else float("nan")
            yield index, t, frame
            ok, frame = cap.read()  # not silenced: a progress bar may be drawing on fd 2 meanwhile
            if not ok or frame is None:
                break
            index += 1
    if declared > 0 and index + 1 < declared - 1:  # container counts are estimates: allow 1 off
        warnings.warn(f"{path}: decoded {index + 1} frames, the file declares {int(declared)} (truncated?)",
                      stacklevel=2)


def count_video_frames(path: str | Path) -> int:
    """Frames that can be read back from a video file (every frame grabbed); 0 if OpenCV cannot open it."""
    cv2 = _cv2()
    n = 0
    with opencv_path(path) as name, c_stderr_silenced():
        cap = cv2.VideoCapture(name)
        try:
            if not cap.isOpened():
                return 0
            while cap.grab():
                n += 1
        finally:
            cap.release()
    return n


class _H264Writer:
    """H.264 video through PyAV (libx264, yuv420p, ``+faststart``); ``write`` and ``release`` raise
    when the file cannot be written.
    """

    def __init__(self, name: str | Path, fps: float, size: tuple[int, int]):
        import av  # noqa: PLC0415

        self._av = av
        with ExitStack() as opened:  # what was opened is closed if a later step fails
            try:
                os.fsdecode(name).encode("utf-8")
                target: Any = os.fspath(name)
            except UnicodeEncodeError:  # PyAV encodes a path as UTF-8: a non-UTF-8 name goes through a file
                target = opened.enter_context(open(name, "w+b"))
            self._container = opened.enter_context(av.open(target, mode="w", format=_MUXERS.get(
                Path(name).suffix.lower()), options={"movflags": "+faststart"}))
            self._stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
            self._stream.width, self._stream.height = size[0] + size[0] % 2, size[1] + size[1] % 2  # yuv420p: even
            self._stream.pix_fmt = "yuv420p"
            self._stream.options = {"crf": "23", "preset": "veryfast", "threads": "1"}  # 1 thread: deterministic
            self._opened = opened.pop_all()
        self._pad = (size[1] % 2, size[0] % 2)

    def write(self, frame: np.ndarray) -> None:
        if any(self._pad):  # an odd side: its last row / column repeated
            frame = np.pad(frame, ((0, self._pad[0]), (0, self._pad[1]), (0, 0)), mode="edge")
        for packet in self._stream.encode(self._av.VideoFrame.from_ndarray(frame, format="bgr24")):
            self._container.mux(packet)

    def release(self) -> None:
        with self._opened:  # closes the container, then a file object
            for packet in self._stream.encode(None):  # flush the encoder
                self._container.mux(packet)


#: FFmpeg's muxer of each container suffix for :class:`_H264Writer` (it writes to a file object).
_MUXERS = {".mp4": "mp4", ".m4v": "mp4", ".mov": "mov", ".mkv": "matroska", ".avi": "avi"}


def _open_writer(name: str | Path, fourcc: str, fps: float, size: tuple[int, int], shown: Path) -> Any:
    """An H.264 (:data:`H264_FOURCCS`) or OpenCV writer of ``name``; raises InputError naming ``shown``."""
    if fourcc in H264_FOURCCS:
        try:
            return _H264Writer(name, fps, size)
        except ImportError:  # of av
            raise InputError("writing H.264 video (which browsers play) needs PyAV: pip install "
                             "'candidefit[image]' (or the av package)", path=shown) from None
        except OSError as exc:
            raise cannot_write(shown, exc) from None
    cv2 = _cv2()
    with opencv_path(name) as cv_name, c_stderr_silenced():  # PyAV above takes any name; OpenCV a safe one
        writer = cv2.VideoWriter(cv_name, cv2.VideoWriter_fourcc(*fourcc), fps, size)
    if not writer.isOpened():
        writer.release()
        raise InputError(f"OpenCV cannot write {shown.suffix} video with codec {fourcc!r}", path=shown)
    return writer


class VideoOverlayWriter:
    """Write frames to a video (the suffix picks the container) as a context manager, verified and by
    default atomically: a failed write, or a file that reads back fewer frames than written, raises
    InputError and replaces nothing.

    ``fourcc``: default :data:`DEFAULT_FOURCC`; ``atomic`` False writes ``path`` itself (for a FileSet
    that owns the temporary name); ``shown_as``: the file the errors name.
    """

    def __init__(self, path: str | Path, fps: float, fourcc: str | None = None, atomic: bool = True,
                 shown_as: str | Path | None = None):
        self.path = Path(path)
        self.shown_as = Path(shown_as) if shown_as is not None else self.path
        suffix = self.path.suffix.lower()
        if fourcc is None:
            if suffix not in DEFAULT_FOURCC:
                raise InputError(f"unknown video type {self.path.suffix or '(no suffix)'!r}; use .mp4 or .avi",
                                 path=self.path)
            fourcc = DEFAULT_FOURCC[suffix]
        if not isinstance(fourcc, str) or len(fourcc) != 4:
            raise InputError(f"a fourcc must be 4 characters, got {fourcc!r}")
        if not (np.isfinite(fps) and fps > 0):
            raise InputError(f"video frame rate must be positive, got {fps!r}")
        self.fps = float(fps)
        self.fourcc = fourcc
        self.atomic = bool(atomic)
        self.frame_size: tuple[int, int] | None = None  # (width, height)
        self.frames_written = 0
        self._stack: ExitStack | None = None  # while open: removes or moves the file being written
        self._tmp = self.path  # the path being written (a temporary file beside path when atomic)
        self._writer: Any = None  # cv2.VideoWriter or _H264Writer once the first frame is written

    def __enter__(self) -> VideoOverlayWriter:
        stack = ExitStack()
        try:
            self._tmp = stack.enter_context(atomic_path(self.path)) if self.atomic else self.path
        except OSError as exc:
            raise cannot_write(self.path, exc) from None
        self._stack = stack
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one ``HxWx3`` ``uint8`` BGR frame of the first one's size (grey is converted)."""
        frame = as_bgr(frame, "a video frame")
        size = (frame.shape[1], frame.shape[0])
        if self._stack is None:
            self.__enter__()
        if self._writer is None:
            self._writer = _open_writer(self._tmp, self.fourcc, self.fps, size, self.shown_as)
            self.frame_size = size
        elif self.frame_size is not None and size != self.frame_size:  # (set with the writer)
            raise InputError(f"frame {self.frames_written} is {size[0]}x{size[1]}, "
                             f"the video is {self.frame_size[0]}x{self.frame_size[1]}", path=self.shown_as)
        try:
            self._writer.write(frame)
        except OSError as exc:  # PyAV's errors of a file that cannot be written are OSErrors
            raise cannot_write(self.shown_as, exc) from None
        self.frames_written += 1

    def close(self) -> Path:
        """Finish the file, verify it and move it onto ``path``; returns ``path``."""
        self.__exit__(None, None, None)
        return self.path

    def _finish(self, verify: bool) -> InputError | None:
        """Finish the file; with ``verify``, the error of one that could not be written, has no
        frames or reads back fewer than written (None: done)."""
        writer, self._writer = self._writer, None
        try:
            if writer is not None:
                with c_stderr_silenced():
                    writer.release()
        except OSError as exc:
            return cannot_write(self.shown_as, exc) if verify else None
        if not verify:
            return None
        if self.frames_written == 0:
            return InputError("no frames were written; no video file made", path=self.shown_as)
        n = count_video_frames(self._tmp)
        if n != self.frames_written:
            return InputError(f"the overlay video reads back {n} of the {self.frames_written} frames "
                              "written (disk full?); no video file made", path=self.shown_as)
        return None

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        stack, self._stack = self._stack, None
        err = self._finish(verify=stack is not None and exc_type is None)
        if stack is None:
            return False
        if err is not None:
            stack.__exit__(InputError, err, None)  # removes the temporary file
            raise err
        stack.__exit__(exc_type, exc, tb)
        return False
