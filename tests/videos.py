"""Videos of known motion for the tracking tests (tests/test_tracking.py) and the figures of
docs/tracking.md (tests/track_figures.py): a shared photo moved by a known 2D motion about
its face, written as a Motion-JPEG AVI (also a face that jumps, and the full-size slow roll of
the detection-interval figures), and a detector wrapper that runs dlib once per distinct frame.
Not a test module (pytest collects ``test_*.py`` only)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

MOTIONS = ("roll", "shift", "scale", "static")
PHOTOS = ("image_0010.png", "obama.jpg")
N_FRAMES = 40
WIDTH = 480
ROLL_AMPLITUDE_DEG = 15.0


def _cv2():
    import cv2  # imported on use: the tests that need it skip without OpenCV

    return cv2


def applied_roll(k: int, n: int = N_FRAMES) -> float:
    """The roll video's image rotation at frame ``k`` (degrees, counter-clockwise).

    Parameters
    ----------
    k : int
        Frame index.
    n : int
        Frames in the video (one sine period).

    Returns
    -------
    float
    """
    return ROLL_AMPLITUDE_DEG * float(np.sin(2.0 * np.pi * k / n))


def rotated_frames(image: np.ndarray, centre: tuple[float, float], angles_deg: Sequence[float]) -> list:
    """``image`` rotated about ``centre`` by each of ``angles_deg`` (degrees, counter-clockwise),
    the borders reflected.

    Parameters
    ----------
    image : ndarray (H, W, 3)
    centre : (x, y)
    angles_deg : sequence of float

    Returns
    -------
    list of ndarray (H, W, 3)
    """
    cv2 = _cv2()
    h, w = image.shape[:2]
    return [cv2.warpAffine(image, cv2.getRotationMatrix2D(centre, float(a), 1.0), (w, h),
                           borderMode=cv2.BORDER_REFLECT) for a in angles_deg]


def motion_frames(image: np.ndarray, centre: tuple[float, float], motion: str, n: int = N_FRAMES) -> list:
    """``n`` frames of ``image`` moved by a known 2D motion about the face centre ``centre``.

    Parameters
    ----------
    image : ndarray (H, W, 3)
    centre : (x, y)
        The face centre (the rotation and scaling fix it).
    motion : str
        ``roll`` (rotation ±15°, one sine period, :func:`applied_roll`), ``shift`` (2 px per
        frame to the right, from -n px), ``scale`` (1.0 to 1.3) or ``static``.
    n : int

    Returns
    -------
    list of ndarray (H, W, 3)
    """
    cv2 = _cv2()
    if motion == "roll":
        return rotated_frames(image, centre, [applied_roll(k, n) for k in range(n)])
    h, w = image.shape[:2]
    frames = []
    for k in range(n):
        if motion == "shift":
            M = np.float32([[1, 0, 2 * k - n], [0, 1, 0]])
        elif motion == "scale":
            M = cv2.getRotationMatrix2D(centre, 0.0, 1.0 + 0.3 * k / (n - 1))
        elif motion == "static":
            M = np.float32([[1, 0, 0], [0, 1, 0]])
        else:
            raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
        frames.append(cv2.warpAffine(image, M, (w, h), borderMode=cv2.BORDER_REFLECT))
    return frames


def write_video(frames: list, path: Path, fps: float = 10.0) -> Path:
    """Write ``frames`` as a Motion-JPEG AVI at ``fps`` frames/s.

    Parameters
    ----------
    frames : list of ndarray (H, W, 3)
    path : Path
    fps : float

    Returns
    -------
    Path
        ``path``.
    """
    cv2 = _cv2()
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def shifted_clip(image: np.ndarray, n: int, path: Path, step_px: int = 2) -> Path:
    """A clip of ``n`` frames of ``image`` rolled ``step_px`` px to the right per frame.

    Parameters
    ----------
    image : ndarray (H, W, 3)
    n : int
    path : Path
    step_px : int

    Returns
    -------
    Path
    """
    return write_video([np.roll(image, step_px * k, axis=1) for k in range(n)], path)


def jump_clip(image: np.ndarray, n: int, jump_at: int, path: Path, jump_px: int = 100) -> Path:
    """A clip of ``n`` frames of ``image`` standing still, rolled ``jump_px`` px to the right from
    frame ``jump_at`` on (a face that jumps between two frames).

    Parameters
    ----------
    image : ndarray (H, W, 3)
    n, jump_at : int
    path : Path
    jump_px : int

    Returns
    -------
    Path
    """
    return write_video([image if k < jump_at else np.roll(image, jump_px, axis=1) for k in range(n)], path)


def slow_roll_clip(images: Path, detector, path: Path, photo: str = "image_0010.png", n: int = 60,
                   step_deg: float = 0.25) -> Path:
    """The clip of the detection-interval figures (docs/tracking.md): a shared photo at full size
    (image_0010.png is 1280×1024) rotated about its face by ``step_deg`` per frame.

    Parameters
    ----------
    images : Path
        The shared ``images`` folder.
    detector : LandmarkDetector
        Finds the face whose centre the rotation fixes.
    path : Path
    photo : str
    n : int
    step_deg : float

    Returns
    -------
    Path
    """
    img, _, centre = face_photo(images, photo, detector, width=None)
    return write_video(rotated_frames(img, centre, [step_deg * k for k in range(n)]), path)


class FixedDetector:
    """Finds the same face (given landmarks) in every image."""

    def __init__(self, landmarks):
        self.landmarks = np.asarray(landmarks, dtype=float)

    def detect(self, image):
        from candidefit.photo.detect import Detection, landmarks_box

        return [Detection(tuple(landmarks_box(self.landmarks)), self.landmarks, "ibug68", 1.0)]


class CachingDetector:
    """Runs the wrapped detector once per distinct frame (the warm and the cold pass decode the
    same frames), so that the two passes see identical landmarks and dlib runs once."""

    def __init__(self, detector):
        self.detector = detector
        self.seen: dict[str, list] = {}

    def detect(self, image):
        """The wrapped detector's detections of ``image`` (computed once per distinct frame).

        Parameters
        ----------
        image : ndarray

        Returns
        -------
        list of Detection
        """
        key = hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()
        if key not in self.seen:
            self.seen[key] = self.detector.detect(image)
        return self.seen[key]


def face_photo(images: Path, photo: str, detector, width: int | None = WIDTH):
    """A shared photo (resized to ``width`` px, None: as it is), its first face's box and centre.

    Parameters
    ----------
    images : Path
        The shared ``images`` folder.
    photo : str
        File name in it.
    detector : LandmarkDetector
    width : int, optional

    Returns
    -------
    image : ndarray (H, W, 3)
    box : (x0, y0, x1, y1)
    centre : (x, y)
    """
    cv2 = _cv2()
    img = cv2.imread(str(images / photo))
    if width is not None:
        img = cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1])), interpolation=cv2.INTER_AREA)
    box = detector.detect(img)[0].box
    return img, box, ((box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0)


def known_motion_videos(images: Path, detector, folder: Path, photos: Sequence[str] = PHOTOS,
                        motions: Sequence[str] = MOTIONS, width: int = WIDTH) -> Iterator[tuple]:
    """Every (photo, motion) video of :func:`motion_frames`, written into ``folder``.

    Parameters
    ----------
    images : Path
        The shared ``images`` folder.
    detector : LandmarkDetector
        Finds the face whose centre the motions fix.
    folder : Path
    photos, motions : sequence of str
    width : int
        Width the photos are resized to (px).

    Yields
    ------
    (photo, motion, video path, face size in px, (frame width, frame height))
    """
    for photo in photos:
        img, box, centre = face_photo(images, photo, detector, width)
        for motion in motions:
            video = write_video(motion_frames(img, centre, motion), folder / f"{Path(photo).stem}_{motion}.avi")
            yield photo, motion, video, box[2] - box[0], (img.shape[1], img.shape[0])
