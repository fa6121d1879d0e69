"""Write a 640x480 test clip of one face moving: ``../shared/images/obama.jpg`` cropped around the
face, then shifted, scaled and turned in the image plane a little more every frame (a smooth
loop), for ``candidefit bench video`` and ``track --detector mediapipe``: one face, smooth motion
and a known frame count (the clips in ../shared/videos are real recordings).

    .venv/bin/python docs/scripts/make_face_clip.py OUT.mp4 [--frames 300] [--fps 30]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from candidefit.photo.imaging import VideoOverlayWriter, read_image
from candidefit.util.paths import shared_dir


def frames(photo: np.ndarray, n: int, size: tuple[int, int] = (640, 480)):
    """``n`` frames (``size`` = width, height) of ``photo``'s face: the crop (x 190-790, y 0-450
    of obama.jpg, scaled to the frame) moved by a similarity that loops once over the clip."""
    w, h = size
    crop = photo[0:450, 190:790]
    base = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA)
    for k in range(n):
        t = 2.0 * math.pi * k / n
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 8.0 * math.sin(t), 1.0 + 0.08 * math.sin(2 * t))
        m[:, 2] += (25.0 * math.sin(t), 12.0 * math.cos(t))
        yield cv2.warpAffine(base, m, (w, h), borderMode=cv2.BORDER_REPLICATE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fps", type=float, default=30.0)
    args = ap.parse_args()
    photo = read_image(shared_dir() / "images" / "obama.jpg")
    with VideoOverlayWriter(args.out, fps=args.fps) as writer:
        for frame in frames(photo, args.frames):
            writer.write(frame)
    print(f"wrote {args.out}: {args.frames} frames of 640x480 at {args.fps:g} frames/s")


if __name__ == "__main__":
    main()
