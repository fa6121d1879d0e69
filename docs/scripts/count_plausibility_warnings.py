"""How often the plausibility warnings (``mesh_folded``, ``extreme_units``, ``outlier_landmark``)
fire on clean data: the 5,000 MUCT faces (``../shared/muct``, read as ``candidefit evaluate muct`` reads
them: scheme muct68 without each face's unavailable points, 480 x 640 images) and the
annotated photos (``../shared/images/*.pts``, scheme ibug68), for each method.

Prints, per data set and method, the fits and the count and rate of each code; the faces that warn
under ``--show`` (default DLT-S-lambda) with their messages; and what the bounds of
:mod:`candidefit.fit.checks` were measured on: the largest |s| and |a| of that method on MUCT.

    .venv/bin/python docs/scripts/count_plausibility_warnings.py [--methods DLT-S-lambda A6-WP ...]
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import numpy as np

from candidefit import load_model
from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE, read_muct
from candidefit.evaluation.protocol import VARIANTS
from candidefit.fit.fitter import Fitters
from candidefit.fit.schemes import get_scheme
from candidefit.io.landmarks import read_landmarks

CODES = ("mesh_folded", "extreme_units", "outlier_landmark")
IMAGES = Path(__file__).resolve().parents[2] / ".." / "shared" / "images"
PHOTO_SIZES = {"image_0010": (1280, 1024), "einstein": (817, 1024)}


def faces(model):
    """``(data set, name, landmarks, scheme, image size)`` of every clean face."""
    muct = get_scheme("muct68", model)
    for face in read_muct(None, muct, warn=lambda msg: None).faces:
        yield "muct", face.name, face.landmarks, face.scheme(muct), MUCT_IMAGE_SIZE
    ibug = get_scheme("ibug68", model)
    for name, size in PHOTO_SIZES.items():
        yield "photos", name, read_landmarks(IMAGES / f"{name}.pts"), ibug, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=list(VARIANTS))
    ap.add_argument("--show", default="DLT-S-lambda", help="list the warned faces of this method")
    args = ap.parse_args()
    model = load_model()
    fitters = Fitters(model)
    counts: dict = collections.defaultdict(collections.Counter)
    n: collections.Counter = collections.Counter()
    extremes: dict = collections.defaultdict(lambda: np.zeros(2))
    t0 = time.perf_counter()
    for data, name, lm, scheme, size in faces(model):
        for method in args.methods:
            r = fitters.fit_landmarks(lm, scheme, method=method, image_size=size)
            n[data, method] += 1
            codes = set([w.code for w in r.warnings]) & set(CODES)
            counts[data, method].update(codes)
            counts[data, method]["any"] += bool(codes)
            e = extremes[data, method]
            e[:] = np.maximum(e, [np.abs(r.parameters.s).max(), np.abs(r.parameters.a).max()])
            if method == args.show and codes:
                print(f"{data} {name} {method}:", "; ".join(w for w in r.warnings if w.code in CODES))
    print(f"{sum(n.values())} fits in {time.perf_counter() - t0:.0f} s")
    for (data, method), k in sorted(n.items()):
        c = counts[data, method]
        rates = ", ".join(f"{code} {c[code]} ({c[code] / k:.2%})" for code in (*CODES, "any"))
        s_max, a_max = extremes[data, method]
        print(f"{data:6s} {method:13s} {k:5d} fits: {rates}; largest |s| {s_max:.2f}, |a| {a_max:.2f}")


if __name__ == "__main__":
    main()
