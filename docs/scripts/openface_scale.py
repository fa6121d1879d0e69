"""The 0-5 scale of the OpenFace CSV's AU columns (``candidefit.photo.openface.AU_MEASURES``):
fits the 5,000 MUCT faces (``../shared/muct/muct68.csv``, DLT-S-λ, the ``muct68`` table) and prints,
per AU, the measure's 50th and 99th percentiles (model units: the 50th is the AU's 0; the 99th
minus the 50th its rise to 5 for the AUs only FAP units move, AU01, AU12, AU17), its rise to 5
(``full``), and the share of the faces where the AU is present (``AUxx_c``: intensity ≥ 1).

    .venv/bin/python docs/scripts/openface_scale.py [--muct FILE] [--faces N]
"""

from __future__ import annotations

import argparse

import numpy as np

from candidefit import load_model
from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE, default_muct_path, read_muct
from candidefit.fit.fitter import Fitter
from candidefit.fit.schemes import muct68
from candidefit.photo.openface import AU_MEASURES, PRESENT_FROM, _au_weights, au_intensities


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--muct", default=str(default_muct_path()))
    ap.add_argument("--faces", type=int, default=None)
    args = ap.parse_args()
    model = load_model()
    faces = read_muct(args.muct, warn=lambda _: None).faces[:args.faces]
    scheme, fitters = muct68(), {}
    A = []
    for f in faces:  # faces with the same available points share one Fitter
        key = f.available.tobytes()
        if key not in fitters:
            fitters[key] = Fitter(model, scheme.restricted(f.available))
        A.append(fitters[key].fit(f.landmarks, image_size=MUCT_IMAGE_SIZE).parameters.a)
    A = np.array(A)
    W, _, full = _au_weights(model)
    measures = A @ W.T  # (faces, AUs)
    present = np.array([[v >= PRESENT_FROM for v in au_intensities(model, a).values()] for a in A])
    print(f"{len(faces)} MUCT faces")
    print("AU   p50       p99       full      present")
    for j, au in enumerate(AU_MEASURES):
        p50, p99 = np.percentile(measures[:, j], [50, 99])
        print(f"{au:02d}  {p50:+.4f}  {p99:+.4f}  {full[j]:.4f}  {present[:, j].mean():.1%}")


if __name__ == "__main__":
    main()
