"""Issue 22's action preference ``λ_a·Σ_j (d_j·a_j)²`` (``Experiment.lambda_a``) measured against
today's default: the semantics target per data set, the blinks, MUCT's landmark error and folds,
and the still face (docs/research/unit_semantics.md, "A preference prior (measured)").

    .venv/bin/python docs/scripts/unit_preference.py --lambda-a 0 100 1000 [--units fap|tied]
        [--faces N] [--still] [-o out.json]

``--lambda-a 0`` is today's default (no experiment). ``--units fap``: every FAP unit penalised, the
ties as today; ``tied``: the ties of :mod:`candidefit.fit.ties` replaced by the preference on the
units they hold at 0 (``untied_units=True``). ``--still``: the still-face check of
tests/test_uncertainty.py (einstein, obama, biden repeated 100 frames, warm against cold, both
detectors): the largest distance of a determined unit from its frame's cold fit, in the cold fit's SE.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from candidefit.evaluation.semantics import run_semantics
from candidefit.fit.options import Experiment
from candidefit.fit.schemes import get_scheme
from candidefit.fit.ties import unit_ties
from candidefit.model.lookup import load_model

STILL_PHOTOS = ("einstein.jpg", "obama.jpg", "biden.jpg")
VIDEO_SCHEMES = ("ibug68", "mediapipe478")


def tied_units(model) -> tuple[str, ...]:
    """Every unit some video or MUCT scheme ties (holds at 0) today."""
    ids = model.animation_unit_ids
    out: set[str] = set()
    for name in ("muct68", *VIDEO_SCHEMES):
        out |= {ids[j] for j in unit_ties(model, get_scheme(name, model)).tied}
    return tuple(sorted(out))


def experiment_for(model, lam: float, units: str) -> Experiment | None:
    """The research settings of one row (None: today's default)."""
    if lam == 0:
        return None
    if units == "fap":
        return Experiment(lambda_a=lam)
    return Experiment(lambda_a=lam, lambda_a_units=tied_units(model), untied_units=True)


def summary(out: dict) -> dict:
    """The figures of one semantics run: units meeting the target per set, everywhere, AUV6/AUV11 ρ,
    blinks, MUCT MSE and fold-free share."""
    sets = ["muct", *out["videos"]]
    counts, everywhere = {}, []
    for s in sets:
        rows = [u for u in out["units"].values() if u["spearman"].get(s) is not None]
        counts[s] = f"{sum(bool(u['meets_target'][s]) for u in rows)}/{len(rows)}"
    for uid, u in out["units"].items():
        if u.get("correlate") is not None and all(u["meets_target"].get(s) for s in sets):
            everywhere.append(uid)
    videos_only = [uid for uid, u in out["units"].items() if u.get("correlate") is not None
                   and all(u["meets_target"].get(s) for s in sets[1:])]
    rho = {uid: {s: out["units"][uid]["spearman"].get(s) for s in sets} for uid in ("AUV6", "AUV11")}
    blinks = {k: {"raised": v["blinks"]["raised"], "frames": v["blinks"]["blink_frames"],
                  "pct": v["blinks"]["raised_pct"], "lags": v["blinks"]["lags"]} for k, v in out["videos"].items()}
    return {"counts": counts, "everywhere": everywhere, "videos": videos_only, "rho": rho, "blinks": blinks,
            "muct_fit": out["muct"]["reported_fit"], "wall_time_s": out["wall_time_s"]}


def still_face(model, experiment: Experiment | None, detector: str, photo: str, n: int = 100) -> tuple[float, float]:
    """tests/test_uncertainty.py's ``_still_tracks`` with ``experiment``: the largest z in the cold
    fit's SE (the check), and in the SE of today's default cold fit over the units it determines
    (with ``lambda_a`` the penalised units' SE shrinks: the penalty counts as information)."""
    import cv2

    from candidefit.photo.detectors import make_detector
    from candidefit.photo.tracking import TrackOptions, track_video
    from candidefit.util.paths import shared_dir

    img = cv2.imread(str(shared_dir() / "images" / photo))
    img = cv2.resize(img, (640, round(img.shape[0] * 640 / img.shape[1])), interpolation=cv2.INTER_AREA)
    runs = ((True, experiment), (False, experiment), (False, None))
    faces: dict[int, list] = {k: [] for k in range(len(runs))}
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "still.avi"
        vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (img.shape[1], img.shape[0]))
        for _ in range(n):
            vw.write(img)
        vw.release()
        for k, (warm, exp) in enumerate(runs if experiment is not None else runs[:2]):
            track_video(video, make_detector(detector, tracking=True), Path(tmp) / str(k), model=model,
                        track=TrackOptions(write_video=False, warm_start=warm), experiment=exp,
                        on_frame=lambda i, face, k=k: faces[k].append(face.result))
    if not faces[2]:
        faces[2] = faces[1]
    z = [0.0, 0.0]
    for w, c, d in zip(faces[0], faces[1], faces[2], strict=True):
        p, q = w.parameters, c.parameters
        diff = np.abs(np.r_[p.s, p.a] - np.r_[q.s, q.a])
        for i, ref in enumerate((q, d.parameters)):
            keep = np.isfinite(ref.se) & ~np.isin(ref.shape_ids + ref.animation_ids, ref.undetermined)
            z[i] = max(z[i], float(np.max(np.where(keep, diff / np.where(keep, ref.se, 1.0), 0.0))))
    return round(z[0], 2), round(z[1], 2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lambda-a", type=float, nargs="+", default=[0.0, 100.0, 1000.0])
    ap.add_argument("--units", choices=("fap", "tied"), default="fap")
    ap.add_argument("--faces", type=int, default=None)
    ap.add_argument("--still", action="store_true")
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args(argv)
    model = load_model()
    rows = []
    for lam in args.lambda_a:
        exp = experiment_for(model, lam, args.units)
        t0 = time.perf_counter()
        row = {"lambda_a": lam, "units": args.units if lam else "default",
               **summary(run_semantics(model, args.faces, experiment=exp))}
        if args.still:
            row["still_se"] = {f"{photo}/{det}": still_face(model, exp, det, photo)
                               for det in ("dlib", "mediapipe") for photo in STILL_PHOTOS}
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
