"""Digest of many fits, to check that a change of the compiled kernels leaves every result as it was.

``write OUT`` fits the 50 bench faces with every method of ``METHODS`` and both contour modes
(dynamic, fixed), and DLT-S-lambda with the shape ridge, a hinge prior and the λ_t
continuation (the evaluation's ``Experiment`` settings), and pickles per fit the iterations, ``e_flip``,
the warnings and the numbers (shape, animation, the camera's ``to_dict`` numbers, MSE, ``e_flipw``,
the prior, the cost history). ``compare A B`` prints the fits that differ in a count or warning
code, how many are bit-identical and the largest relative change of a number. Run ``write``
once with the tree before the change (e.g. ``PYTHONPATH=<checkout of main>/src``) and once after.

    python docs/scripts/fit_digest.py write before.pkl
    python docs/scripts/fit_digest.py compare before.pkl after.pkl
"""

from __future__ import annotations

import argparse
import pickle

import numpy as np


def _numbers(value, out: list) -> list:
    """The numbers of a camera's ``to_dict`` (nested dicts and lists), in a fixed order."""
    if isinstance(value, dict):
        for k in sorted(value):
            _numbers(value[k], out)
    elif isinstance(value, (list, tuple)):
        for v in value:
            _numbers(v, out)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out.append(float(value))
    return out


def write(path: str) -> None:
    from candidefit.evaluation.bench import IMAGE_SIZE, benchmark_faces
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.options import METHODS, Experiment
    from candidefit.model.lookup import load_model

    model = load_model()
    scheme, faces = benchmark_faces(model)
    cases = [(m, {"contour": c}) for m in METHODS for c in ("dynamic", "fixed")]
    cases += [("DLT-S-lambda", {"lambda_s": 0.5}), ("DLT-S-lambda", {"prior": "normals-hinge", "hinge_weight": 10.0}),
              ("DLT-S-lambda", {"lambda_t": 30.0, "lambda_floor": 3.0})]
    research = {f.name for f in Experiment.__dataclass_fields__.values()}
    digest = {}
    for method, options in cases:
        experiment = Experiment(**{k: v for k, v in options.items() if k in research})
        fitter = Fitter(model, scheme, method=method, experiment=experiment,
                        **{k: v for k, v in options.items() if k not in research})
        rows = []
        for face in faces:
            r = fitter.fit(face, image_size=IMAGE_SIZE)
            d = r.diagnostics
            numbers = [d.mse_px2, d.e_flipw, d.prior, *d.cost_history]
            rows.append({"iterations": d.iterations, "e_flip": d.e_flip, "converged": d.converged,
                         "codes": tuple(w.code for w in r.warnings), "warnings": tuple(str(w) for w in r.warnings),
                         "numbers": np.concatenate([r.parameters.s, r.parameters.a, _numbers(r.camera.to_dict(), []), numbers])})
        digest[(method, tuple(sorted(options.items())))] = rows
    with open(path, "wb") as fh:
        pickle.dump(digest, fh)
    print(f"{sum(len(v) for v in digest.values())} fits in {len(digest)} cases -> {path}")


def compare(path_a: str, path_b: str) -> None:
    with open(path_a, "rb") as fh:
        a = pickle.load(fh)
    with open(path_b, "rb") as fh:
        b = pickle.load(fh)
    if a.keys() != b.keys():
        raise SystemExit(f"different cases: {sorted(a.keys() ^ b.keys())}")
    fits = identical = discrete = 0
    worst, where = 0.0, None
    for case in a:
        for i, (x, y) in enumerate(zip(a[case], b[case])):
            fits += 1
            for key in ("iterations", "e_flip", "converged", "codes"):
                if x[key] != y[key]:
                    discrete += 1
                    print(f"{case} face {i}: {key} {x[key]} -> {y[key]}")
            u, v = x["numbers"], y["numbers"]
            if u.shape != v.shape:
                discrete += 1
                print(f"{case} face {i}: {u.size} numbers -> {v.size}")
                continue
            identical += bool(np.array_equal(u, v, equal_nan=True))
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.abs(u - v) / np.abs(u)
            rel = rel[np.isfinite(rel)]
            if rel.size and rel.max() > worst:
                worst, where = float(rel.max()), (case, i)
    print(f"fits {fits}, bit-identical {identical}, differing counts/warnings {discrete}, "
          f"largest relative change {worst:.3g}" + (f" ({where})" if where else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("write").add_argument("out")
    cmp = sub.add_parser("compare")
    cmp.add_argument("a")
    cmp.add_argument("b")
    args = parser.parse_args()
    if args.command == "write":
        write(args.out)
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
