"""The cost of ``Fitter.fit_person`` of 5 images against one ``Fitter.fit`` (issue 23: at most 6x),
and the shared shape's vertex error against the single views' (target: at most 0.5x): synthetic
people (:func:`candidefit.evaluation.identity.synthetic_person`, 1 px noise, jaw points at their
vertices, ``contour="fixed"``), CPU time, the best of ``--repeats`` rounds (each times both in turn).

    .venv/bin/python docs/scripts/person_cost.py [--people 10] [--repeats 5]

It also prints how far the shape's standard error can be trusted (the units' errors in SEs).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from candidefit.evaluation.identity import synthetic_person
from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator
from candidefit.fit.fitter import Fitter
from candidefit.fit.schemes import get_scheme
from candidefit.model.lookup import load_model


def best_cpu_ms(fns, repeats: int) -> list[float]:
    """The least CPU time of each of ``fns`` over ``repeats`` rounds (each round calls them in
    turn: a shared machine's load falls alike on all), milliseconds."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t = time.process_time()
            fn()
            best[k] = min(best[k], time.process_time() - t)
    return [1e3 * b for b in best]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--people", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    model = load_model()
    scheme = get_scheme("ibug68", model)
    fitter = Fitter(model, scheme, contour="fixed")
    generator = SyntheticGenerator(model, scheme, SyntheticConfig(jaw="vertices"))
    estimable = fitter.fit(synthetic_person(generator, 0)[1][0][0]).parameters.estimated_shape
    people = [synthetic_person(generator, seed, units=estimable) for seed in range(args.people)]
    fitter.fit_person(people[0][1])  # compiles the kernels, makes the fixed-shape setup

    def singles():
        return [[fitter.fit(lm, image_size=size) for lm, size in views] for _, views in people]

    def joints():
        return [fitter.fit_person(views) for _, views in people]

    one, person = best_cpu_ms([singles, joints], args.repeats)
    one, person = one / (5 * args.people), person / args.people
    used = model.used_vertices

    def err(s_true, s):
        return float(np.mean(np.sum((model.deform(s)[used] - model.deform(s_true)[used]) ** 2, axis=1)))

    fitted, single = joints(), singles()
    ratios = [err(s, j.shape) / np.mean([err(s, r.parameters.s) for r in rs])
              for (s, _), j, rs in zip(people, fitted, single, strict=True)]
    means = [err(s, np.mean([r.parameters.s for r in rs], axis=0)) / np.mean([err(s, r.parameters.s) for r in rs])
             for (s, _), rs in zip(people, single, strict=True)]
    units = list(estimable)
    z = np.array([np.abs(j.shape - s)[units] / j.shape_se[units] for (s, _), j in zip(people, fitted, strict=True)])
    print(f"one fit {one:.3f} ms CPU; fit_person of 5 images {person:.3f} ms = {person / one:.2f}x one fit "
          f"(target <= 6x)")
    print(f"shape vertex error, joint / mean single view: {np.mean(ratios):.3f} (target <= 0.5) "
          f"(the mean of their shapes: {np.mean(means):.3f}) over {args.people} people")
    print(f"shape SE: {np.mean(z <= 2):.0%} of the units' errors within 2 SE, median |error|/SE {np.median(z):.2f}")


if __name__ == "__main__":
    main()
