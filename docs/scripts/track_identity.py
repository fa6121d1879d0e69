"""The video's identity (issue 23): the shape fixed from the first frames against from the whole
clip, and how steady pose and expression are with each (``track_video(identity=...)``).

For each clip of ``../shared/videos``: every frame fitted alone (no shared shape); the whole-clip
shape is the joint fit (``Fitter.fit_person``) of 10 keyframes far apart in pose and expression
among all frames (``spread_views``). Then the clip is tracked with the shape fixed as the median of
the first 10 frames' shapes (the default), jointly from 10 keyframes among the first 30
(``--identity auto``), and held at the whole-clip shape. Printed per run: the shape's distance from
the whole-clip shape (RMS over the used vertices of ``v̄ + S·s``, model units; the face is about 2
tall) and the median frame-to-frame change of yaw, pitch, roll (degrees) and of the action units
(mean absolute, over the units).

    .venv/bin/python docs/scripts/track_identity.py [--max-frames N]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from candidefit.fit.fitter import Fitter
from candidefit.fit.person import PersonView, spread_views
from candidefit.model.lookup import load_model
from candidefit.photo.detect import DlibDetector
from candidefit.photo.tracking import TrackOptions, track_video
from candidefit.util.paths import shared_dir

CLIPS = ("single_face.mp4", "WolfgangLanger_Pexels.mp4")


def steadiness(rows: list[dict], model) -> tuple[float, ...]:
    """Median |Δ| between consecutive frames with a face: yaw, pitch, roll and the mean over the
    action units."""
    cols = ["yaw_deg", "pitch_deg", "roll_deg"]
    au = [f"animation:{n}" for n in model.animation_unit_names]
    found = [r for r in rows if r.get("face_found")]
    X = np.array([[r[c] for c in cols] + [float(np.mean(np.abs([r[a] for a in au])))] for r in found])
    A = np.array([[r[a] for a in au] for r in found])
    d = np.abs(np.diff(X[:, :3], axis=0))
    return (*np.nanmedian(d, axis=0), float(np.median(np.mean(np.abs(np.diff(A, axis=0)), axis=1))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args()
    model = load_model()
    used = model.used_vertices

    def distance(a, b) -> float:
        return float(np.sqrt(np.mean(np.sum((model.deform(a)[used] - model.deform(b)[used]) ** 2, axis=1))))

    for clip in CLIPS:
        path = shared_dir() / "videos" / clip
        with tempfile.TemporaryDirectory() as tmp:
            seen: list = []
            kw = {"write_video": False, "max_frames": args.max_frames}
            alone = track_video(path, DlibDetector(upsample=0), tmp, model=model,
                                track=TrackOptions(share_shape=False, **kw),
                                on_frame=lambda _k, face, seen=seen: seen.append(face))
            faces = [f for f in seen if f is not None]
            size = (640, 360)
            keys = spread_views([f.result for f in faces], 10)
            whole = Fitter(model).fit_person([PersonView(faces[k].landmarks, size, name=f"frame {k}")
                                             for k in sorted(keys)]).shape
            runs = {"own shape per frame": alone}
            for name, identity in (("median of the first 10", None), ("auto (first 30)", "auto"),
                                   ("whole-clip shape held", whole)):
                runs[name] = track_video(path, DlibDetector(upsample=0), tmp, model=model,
                                         track=TrackOptions(identity=identity, **kw))
        print(f"\n{clip}: {len(faces)} frames with a face\n")
        print("| shape | distance from the whole-clip shape | Δyaw° | Δpitch° | Δroll° | Δ action units |")
        print("|---|---|---|---|---|---|")
        for name, res in runs.items():
            dist = "–" if res.shape is None else f"{distance(res.shape, whole):.4f}"
            print(f"| {name} | {dist} | " + " | ".join(f"{x:.3g}" for x in steadiness(res.rows, model)) + " |")


if __name__ == "__main__":
    main()
