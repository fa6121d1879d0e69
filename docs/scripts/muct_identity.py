"""The MUCT identity transfer (issue 23) alone, without the rest of ``candidefit evaluate --data
muct`` (which reports the same tables as ``identity_transfer``): each camera of each not mirrored
MUCT shot held out in turn, the shape fitted jointly from the other four
(``Fitter.fit_person``), the held-out view fitted with a shape held; markdown tables on stdout.

    .venv/bin/python docs/scripts/muct_identity.py [--shots N] [--held abcde] [--muct FILE]
"""

from __future__ import annotations

import argparse
import time

from candidefit.evaluation.identity import _shots, identity_tables, identity_transfer
from candidefit.evaluation.muct_data import read_muct
from candidefit.evaluation.report import markdown_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shots", type=int, default=None, help="only the first N shots (default all)")
    ap.add_argument("--held", default="abcde", help="the cameras held out in turn")
    ap.add_argument("--muct", default=None, help="MUCT landmark CSV (default ../shared/muct/muct68.csv)")
    args = ap.parse_args()
    shots = _shots(read_muct(args.muct).faces)
    keys = list(shots)[:args.shots]
    t0, cpu0 = time.perf_counter(), time.process_time()
    out = identity_transfer([f for k in keys for f in shots[k].values()], held=tuple(args.held))
    for title, (headers, rows) in identity_tables(out).items():
        print(f"## {title[0].upper() + title[1:]}\n\n{markdown_table(headers, rows)}\n")
    print(f"{out['shots']} shots, {out['left_out']} views left out of a joint shape, targets (camera e): "
          f"{out.get('targets')}; {time.perf_counter() - t0:.0f} s wall, {time.process_time() - cpu0:.0f} s CPU")


if __name__ == "__main__":
    main()
