"""The coverage of the units' standard errors on synthetic faces (issue 22: the truth within ±1.96 SE
for 90-98% of 200 faces, every estimable unit, 1 px and 3 px noise) and their cost per fit.

    .venv/bin/python docs/scripts/se_coverage.py [--faces 200] [--seed 1] [--scheme ibug68]
    .venv/bin/python docs/scripts/se_coverage.py --calibrate --seed 0   # rewrite fit/se_calibration.json

It prints min/median/max coverage over the units (determined on at least half the faces) per noise
level, the units outside 90-98%, and ``standard_errors_ms_median`` (CPU time of
:func:`candidefit.fit.uncertainty.standard_errors` per fit). ``--calibrate`` fits the per-unit
``(a, b)`` on this seed (docs/research/uncertainty.md) and writes them; check them on another seed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator, face_seeds
from candidefit.evaluation.uncertainty import calibrate, coverage, unit_errors
from candidefit.fit import fitter as fitter_module
from candidefit.fit import uncertainty
from candidefit.fit.fitter import Fitter
from candidefit.fit.uncertainty import SE_CALIBRATION
from candidefit.model.lookup import load_model

CALIBRATION_FILE = Path(uncertainty.__file__).with_name("se_calibration.json")


def calibration_json(table: dict[str, dict[str, tuple[float, float]]]) -> str:
    """``table`` as the package data file's JSON: one unit ``"id": [a, b]`` a line, units sorted."""
    blocks = []
    for key, units in table.items():
        rows = ",\n".join(f"  {json.dumps(u)}: [{a!r}, {b!r}]" for u, (a, b) in sorted(units.items()))
        blocks.append(f"{json.dumps(key)}: {{\n{rows}\n}}")
    return "{" + ",\n".join(blocks) + "}\n"


def cost_ms(model, scheme: str, n: int = 40) -> tuple[float, float]:
    """Median CPU ms of ``standard_errors`` and of the whole fit over ``n`` synthetic faces."""
    fitter = Fitter(model, scheme, contour="dynamic")
    faces = SyntheticGenerator(model, fitter.scheme, SyntheticConfig()).faces(face_seeds(7, n))
    spent: list[float] = []
    inner = fitter_module.standard_errors

    def timed(*args):
        t = time.process_time()
        out = inner(*args)
        spent.append(time.process_time() - t)
        return out

    fitter.fit(faces[0].landmarks, image_size=faces[0].image_size)  # warm
    spent.clear()
    fit_ms = []
    fitter_module.standard_errors = timed
    try:
        for face in faces:
            t = time.process_time()
            fitter.fit(face.landmarks, image_size=face.image_size)
            fit_ms.append(1000 * (time.process_time() - t))
    finally:
        fitter_module.standard_errors = inner
    return 1000 * float(np.median(spent)), float(np.median(fit_ms))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scheme", default="ibug68")
    ap.add_argument("--calibrate", action="store_true")
    args = ap.parse_args()
    model = load_model()
    studies = [unit_errors(model, args.scheme, args.faces, args.seed, noise) for noise in (1.0, 3.0)]
    if args.calibrate:
        table = dict(SE_CALIBRATION, **{f"{args.scheme}/DLT-S-lambda": calibrate(studies)})
        CALIBRATION_FILE.write_text(calibration_json(table), encoding="utf-8")
        print(f"wrote {CALIBRATION_FILE} (seed {args.seed}, {args.faces} faces); rerun to see its coverage")
        return
    print(f"{args.scheme}, DLT-S-lambda, {args.faces} synthetic faces, seed {args.seed}")
    print("noise_px  units  coverage_min  median  max  outside_90_98")
    for s in studies:
        c = coverage(s)
        v = np.array(list(c.values()))
        bad = {k: round(x, 3) for k, x in c.items() if not 0.90 <= x <= 0.98}
        print(f"{s.noise_px:8.1f}  {len(c):5d}  {v.min():12.3f}  {np.median(v):6.3f}  {v.max():.3f}  {bad or '-'}")
    se_ms, fit_ms = cost_ms(model, args.scheme)
    print(f"standard_errors_ms_median {se_ms:.3f}  (fit_ms_median {fit_ms:.2f}, CPU)")


if __name__ == "__main__":
    main()
