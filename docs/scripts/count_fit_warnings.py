"""Count the sanity-check warning codes of every fit of the default evaluation.

Runs the fits of ``candidefit evaluate`` (synthetic, 200 faces, with the sweeps) and of
``candidefit evaluate real`` (annotated and dlib-detected photos) through
:func:`candidefit.evaluation.protocol.evaluate_face` with a wrapper that keeps each result's
``warning_codes``, and prints the counts per code and method, every warned fit, and the largest
RMS-error-to-radius ratio per method and group (docs/estimator.md, "Sanity checks").

    .venv/bin/python docs/scripts/count_fit_warnings.py [--jobs 2] [--no-sweeps] [--no-real]
"""

from __future__ import annotations

import argparse
import collections
from concurrent.futures import ProcessPoolExecutor

from candidefit import load_model
from candidefit.evaluation.protocol import EvaluationConfig, evaluate_face, fit_configs, real_faces
from candidefit.evaluation.synthetic import SyntheticGenerator, face_seeds
from candidefit.fit.checks import rms_radius
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.schemes import get_scheme

_STATE: dict = {}


def init_worker(syn_config) -> None:
    """A worker's model, scheme and synthetic face generator (its set-up computed once)."""
    model = load_model()
    scheme = get_scheme("ibug68", model)
    _STATE.update(model=model, scheme=scheme, generator=SyntheticGenerator(model, scheme, syn_config))


def run_face(task):
    """Fit one face with every configuration; (method, group, face, codes, messages, ratio) per fit."""
    from threadpoolctl import threadpool_limits

    kind, index, payload, configs = task
    model, scheme = _STATE["model"], _STATE["scheme"]
    out = []

    def fit(*args, **kwargs):
        r = fit_landmarks(*args, **kwargs)
        out.append((kwargs.get("method"), kind, index, [w.code for w in r.warnings], [str(w) for w in r.warnings],
                    r.diagnostics.reprojection_rmse_px / rms_radius(r.mesh.landmarks)))
        return r

    with threadpool_limits(1):
        face = _STATE["generator"].face(payload, index) if kind == "synthetic" else payload
        evaluate_face(face, configs, model, scheme, index, fit=fit)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-sweeps", action="store_true")
    ap.add_argument("--no-real", action="store_true")
    args = ap.parse_args()
    syn = EvaluationConfig(sweeps=not args.no_sweeps).validated()
    model = load_model()
    scheme = get_scheme("ibug68", model)
    tasks = [("synthetic", i, ss, fit_configs(syn)) for i, ss in enumerate(face_seeds(syn.seed, syn.trials))]
    if not args.no_real:
        real = EvaluationConfig(data="real", sweeps=not args.no_sweeps).validated()
        faces = real_faces(real.images, scheme, "auto", print)
        tasks += [("real", i, f, fit_configs(real)) for i, f in enumerate(faces)]
    codes, per_method, ratios, n = collections.Counter(), collections.Counter(), {}, 0
    with ProcessPoolExecutor(args.jobs, initializer=init_worker, initargs=(syn.synthetic,)) as ex:
        for fits in ex.map(run_face, tasks):
            for method, group, index, cs, messages, ratio in fits:
                n += 1
                ratios[(method, group)] = max(ratios.get((method, group), 0.0), ratio)
                for c, msg in zip(cs, messages, strict=True):
                    codes[c] += 1
                    per_method[(method, c)] += 1
                    print(f"{group} face {index} {method}: {msg}")
    print(f"fits: {n}")
    print("codes:", dict(codes))
    print("per method:", {f"{m}/{c}": k for (m, c), k in sorted(per_method.items())})
    print("largest rmse / RMS radius:", {f"{m}/{g}": round(r, 4) for (m, g), r in sorted(ratios.items())})


if __name__ == "__main__":
    main()
