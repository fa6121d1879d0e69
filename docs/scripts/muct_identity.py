"""The MUCT identity transfer (issue 23) alone, without the rest of ``candidefit evaluate muct``
(which reports the same tables as ``identity_transfer``): each camera of each not mirrored
MUCT shot held out in turn, the shape fitted jointly from the other four
(``Fitter.fit_person``), the held-out view fitted with a shape held; markdown tables on stdout.

    .venv/bin/python docs/scripts/muct_identity.py [--shots N] [--held abcde] [--muct FILE] [--all-five]

``--all-five``: instead, the shape fitted jointly from all five cameras and each view fitted with
it held (how close a shape shared with the other views can come to a view's own fit).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from candidefit.evaluation.identity import _shots, identity_tables, identity_transfer
from candidefit.evaluation.muct_data import MUCT_CAMERAS, MUCT_IMAGE_SIZE, read_muct
from candidefit.evaluation.report import markdown_table
from candidefit.fit.fitter import Fitters
from candidefit.fit.person import PersonView
from candidefit.fit.schemes import muct68


def all_five(shots: dict, keys: list) -> dict[str, float]:
    """Mean MSE px² of each camera's view fitted with the joint shape of all five cameras held."""
    fitters, scheme, mse = Fitters(), muct68(), {c: [] for c in MUCT_CAMERAS}
    for key in keys:
        by = shots[key]
        fit = {c: fitters.get(f.scheme(scheme)) for c, f in by.items()}
        shape = fit["a"].fit_person([PersonView(by[c].landmarks, MUCT_IMAGE_SIZE, fit[c].scheme, c)
                                     for c in MUCT_CAMERAS]).shape
        for c in MUCT_CAMERAS:
            held = fit[c].fit(by[c].landmarks, image_size=MUCT_IMAGE_SIZE, fixed_shape=shape)
            mse[c].append(held.diagnostics.mse_px2)
    return {c: float(np.mean(v)) for c, v in mse.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shots", type=int, default=None, help="only the first N shots (default all)")
    ap.add_argument("--held", default="abcde", help="the cameras held out in turn")
    ap.add_argument("--muct", default=None, help="MUCT landmark CSV (default ../shared/muct/muct68.csv)")
    ap.add_argument("--all-five", action="store_true", help="the joint shape of all five cameras, each view held")
    args = ap.parse_args()
    shots = _shots(read_muct(args.muct).faces)
    keys = list(shots)[:args.shots]
    if args.all_five:
        print("each view held at the joint shape of all five cameras, mean MSE px²:",
              {c: round(v, 3) for c, v in all_five(shots, keys).items()})
        return
    t0, cpu0 = time.perf_counter(), time.process_time()
    out = identity_transfer([f for k in keys for f in shots[k].values()], held=tuple(args.held))
    for title, (headers, rows) in identity_tables(out).items():
        print(f"## {title[0].upper() + title[1:]}\n\n{markdown_table(headers, rows)}\n")
    print(f"{out['shots']} shots, {out['left_out']} views left out of a joint shape, targets (camera e): "
          f"{out.get('targets')}; {time.perf_counter() - t0:.0f} s wall, {time.process_time() - cpu0:.0f} s CPU")


if __name__ == "__main__":
    main()
