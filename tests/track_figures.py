"""The figures of docs/tracking.md: warm-started tracking against cold per-frame fits on the
known-motion videos of tests/videos.py (those of tests/test_tracking.py), with the warm start
as it was (the previous frame's camera and parameters, unchecked) and as it is (camera
re-estimated, leaky actions, guard).

    .venv/bin/python tests/track_figures.py          # the 8 videos, 480 px wide
    .venv/bin/python tests/track_figures.py --full   # full resolution, roll 1° per frame to 39°

Prints, per video, the largest |Δyaw|, |Δpitch|, |Δroll| (degrees) over the 40 frames, the
number of warm starts the guard rejected and, with ``--full``, how far the mesh reached (the
largest distance of a projected vertex outside the image, px). Not a test (pytest collects
``test_*.py`` only).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import candidefit.photo.tracking as tracking  # noqa: E402
import candidefit.photo.warmstart as warmstart  # noqa: E402
from candidefit.model.lookup import load_model  # noqa: E402
from candidefit.photo.detect import DlibDetector  # noqa: E402
from candidefit.photo.tracking import TrackOptions  # noqa: E402
from videos import CachingDetector, face_photo, known_motion_videos, rotated_frames, write_video  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def _poses(res) -> np.ndarray:
    return np.array([[r["yaw_deg"], r["pitch_deg"], r["roll_deg"]] for r in res.rows], dtype=float)


def _track_as_before(video, detector, out, model, **kwargs):
    """track_video with the previous warm start: the previous FitResult itself, no guard."""
    new_point, new_guard = warmstart.warm_start_point, tracking.WarmStartGuard
    warmstart.warm_start_point = lambda previous, leak=0.0: previous

    class _Accept(new_guard):
        def rejection(self, face):
            return None

    tracking.WarmStartGuard = _Accept
    try:
        return tracking.track_video(video, detector, out, model=model, **kwargs, track=TrackOptions(write_video=False))
    finally:
        warmstart.warm_start_point, tracking.WarmStartGuard = new_point, new_guard


def _outside(vertices: list, size: tuple[int, int]) -> float:
    """Largest distance of a projected vertex outside the image (0 if all are inside), px."""
    v = np.array(vertices)
    return float(max(0.0, -v[..., 0].min(), v[..., 0].max() - size[0], -v[..., 1].min(), v[..., 1].max() - size[1]))


def full_resolution() -> None:
    """image_0010.png, obama.jpg, biden.jpg at full size, rotated 1° per frame about the face."""
    model = load_model()
    detector = CachingDetector(DlibDetector(upsample=0))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("video | before: max |dyaw| |dpitch| |droll|, mesh outside px | after: ... | rejected")
        for photo in ("image_0010.png", "obama.jpg", "biden.jpg"):
            img, _, centre = face_photo(SHARED / "images", photo, detector, width=None)
            video = write_video(rotated_frames(img, centre, range(40)), tmp / f"{Path(photo).stem}_roll1.avi")
            size = (img.shape[1], img.shape[0])
            cold = _poses(tracking.track_video(video, detector, tmp, model=model,
                                               track=TrackOptions(write_video=False, warm_start=False)))
            seen: list = []
            keep = lambda k, face, s=seen: s.append(face.result.camera.project(face.result.mesh.v_hat))  # noqa: E731
            before = _poses(_track_as_before(video, detector, tmp, model, on_frame=keep))
            out_before = _outside(seen, size)
            seen.clear()
            res = tracking.track_video(video, detector, tmp, model=model, on_frame=keep,
                                       track=TrackOptions(write_video=False))
            after, out_after = _poses(res), _outside(seen, size)
            db, da = np.abs(before - cold).max(axis=0), np.abs(after - cold).max(axis=0)
            print(f"{Path(photo).stem} | " + " ".join(f"{v:.2f}" for v in db) + f", {out_before:.0f} | "
                  + " ".join(f"{v:.2f}" for v in da) + f", {out_after:.0f} | {len(res.warm_start_rejected)}")


def main() -> None:
    if "--full" in sys.argv[1:]:
        full_resolution()
        return
    model = load_model()
    detector = CachingDetector(DlibDetector(upsample=0))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("video | before: max |dyaw| |dpitch| |droll| | after: max |dyaw| |dpitch| |droll| | rejected")
        for photo, motion, video, _, _ in known_motion_videos(SHARED / "images", detector, tmp):
            cold = _poses(tracking.track_video(video, detector, tmp, model=model,
                                               track=TrackOptions(write_video=False, warm_start=False)))
            before = np.abs(_poses(_track_as_before(video, detector, tmp, model)) - cold).max(axis=0)
            res = tracking.track_video(video, detector, tmp, model=model, track=TrackOptions(write_video=False))
            after = np.abs(_poses(res) - cold).max(axis=0)
            print(f"{Path(photo).stem} {motion} | " + " ".join(f"{v:.2f}" for v in before) + " | "
                  + " ".join(f"{v:.2f}" for v in after) + f" | {len(res.warm_start_rejected)}")


if __name__ == "__main__":
    main()
