"""Why warm-started track frames read some units off the cold fits of the same frames (trial 9:
``single_face``'s AUV3 +0.15, AUV6 +0.05 from the first warm frame on; docs/research/unit_semantics.md).

    .venv/bin/python docs/scripts/warm_offset.py [VIDEO] [--frame K]

Detects (dlib) the first ``K + 1`` frames of VIDEO (default ../shared/videos/single_face.mp4,
K 11), fixes the shape as ``track`` does (the median of the first 10 cold fits), fits frame K - 1
cold with it (the anchor), then fits frame K cold, warm from the anchor's ``0.7·a`` as ``track``
does (``WARM_ITERATIONS``, no ``tol``), and both with ``k`` outer iterations and no ``tol``: the
readings and the final cost of each show the flat valley that the stopping rule places them in.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import cv2
import numpy as np

from candidefit.fit.fitter import Fitter
from candidefit.fit.options import FitOptions
from candidefit.fit.schemes import get_scheme
from candidefit.model.lookup import load_model
from candidefit.photo.detect import DlibDetector
from candidefit.photo.warmstart import warm_options, warm_start_point

UNITS = ("AUV3", "AUV6")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?", default=str(Path(__file__).resolve().parents[2].parent / "shared" / "videos"
                                                    / "single_face.mp4"))
    ap.add_argument("--frame", type=int, default=11)
    args = ap.parse_args()
    model, det = load_model(), DlibDetector(upsample=0)
    cap = cv2.VideoCapture(args.video)
    marks = []
    for _ in range(args.frame + 1):
        ok, frame = cap.read()
        if not ok:
            raise SystemExit(f"{args.video}: fewer than {args.frame + 1} frames")
        marks.append(det.detect(frame)[0].landmarks)
    size = frame.shape[1], frame.shape[0]
    opts, scheme = FitOptions(), get_scheme("ibug68", model)
    fitter = Fitter(model, scheme, opts)
    shape = np.median([fitter.fit(m, image_size=size).parameters.s for m in marks[:10]], axis=0)
    anchor = fitter.fit(marks[args.frame - 1], image_size=size, fixed_shape=shape)
    here = marks[args.frame]

    def show(tag: str, fit: Fitter, initial=None) -> None:
        r = fit.fit(here, image_size=size, fixed_shape=shape, initial=initial)
        d = r.diagnostics
        units = " ".join(f"{u} {r.parameters[u]:+.3f}" for u in UNITS)
        print(f"{tag:30s} {units}  iterations {d.iterations:3d}  cost {d.cost_history[-1]:.1f}")

    print(f"{args.video}, frame {args.frame}; the anchor (frame {args.frame - 1}): "
          + " ".join(f"{u} {anchor.parameters[u]:+.3f}" for u in UNITS))
    show("cold (tol)", fitter)
    show("warm as track (0.7·a, 5 it.)", Fitter(model, scheme, warm_options(opts)), warm_start_point(anchor))
    for k in (2, 3, 10, 30):
        fk = Fitter(model, scheme, dataclasses.replace(opts, tol=0.0, max_iterations=k))
        show(f"cold, {k} it., no tol", fk)
        show(f"warm, {k} it., no tol", fk, warm_start_point(anchor))
    warm = Fitter(model, scheme, warm_options(opts))
    for leak in (1.0, 0.0):
        show(f"warm from {1 - leak:g}·a, 5 it.", warm, warm_start_point(anchor, leak))


if __name__ == "__main__":
    main()
