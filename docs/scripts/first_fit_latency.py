"""First-fit latency of a fresh process, with a cold and with a warm numba cache.

Runs ``python -c '<import candidefit, make a Fitter, fit one bench face>'`` in new processes
with ``NUMBA_CACHE_DIR`` pointing at an empty temporary directory: the first run compiles every
kernel and writes the cache (cold), the next ones load it (warm). Prints, per run, the wall and
CPU time of the import, of the Fitter and of the first fit, and a second fit for comparison.

    python docs/scripts/first_fit_latency.py [--model PATH] [--warm-runs N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time
t = [(time.perf_counter(), time.process_time())]
import candidefit.fit.fitter as F
from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
from candidefit.model.lookup import load_model
t.append((time.perf_counter(), time.process_time()))
model = load_model(sys.argv[1] or None)
scheme, faces = benchmark_faces(model, 2, 0)
fitter = F.Fitter(model, scheme)
t.append((time.perf_counter(), time.process_time()))
fitter.fit(faces[0], image_size=IMAGE_SIZE)
t.append((time.perf_counter(), time.process_time()))
fitter.fit(faces[1], image_size=IMAGE_SIZE)
t.append((time.perf_counter(), time.process_time()))
names = ["import", "fitter", "first_fit", "second_fit"]
print(json.dumps({n: {"wall_s": t[i + 1][0] - t[i][0], "cpu_s": t[i + 1][1] - t[i][1]} for i, n in enumerate(names)}))
"""


def run(cache_dir: str, model: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", CHILD, model], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="", help="CANDIDE-3 .wfm (default: candidefit's lookup)")
    ap.add_argument("--warm-runs", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        runs = [("cold", run(cache, args.model))] + [("warm", run(cache, args.model)) for _ in range(args.warm_runs)]
        n_files = sum(len(files) for _, _, files in os.walk(cache))
    print(f"{'run':5s} {'import':>16s} {'Fitter':>16s} {'first fit':>16s} {'second fit':>16s}   (wall / CPU, s)")
    for name, r in runs:
        cells = [f"{r[k]['wall_s']:7.3f}/{r[k]['cpu_s']:7.3f}" for k in ("import", "fitter", "first_fit", "second_fit")]
        print(f"{name:5s} " + " ".join(f"{c:>16s}" for c in cells))
    print(f"cache files written: {n_files}")


if __name__ == "__main__":
    main()
