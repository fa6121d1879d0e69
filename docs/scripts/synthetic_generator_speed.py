"""Time the synthetic face generator per face (issue 11, item 7).

Prints the milliseconds per face of :func:`candidefit.evaluation.synthetic.generate_faces` (a
batch, one :class:`~candidefit.evaluation.synthetic.SyntheticGenerator`) and of one generator's
:meth:`~candidefit.evaluation.synthetic.SyntheticGenerator.face` called once per face (what
``candidefit evaluate`` does in its workers; the generator made in the timed run), for the jaw
modes asked for; best of
``--repeats`` runs. With ``--reference FILE`` (a copy of an older ``synthetic.py``) the
reference is timed in turn with the current code, run by run, so both see the same machine
load, and the faces of both are compared.

    .venv/bin/python docs/scripts/synthetic_generator_speed.py [--faces 500] [--jaw silhouette,vertices]
        [--scheme ibug68] [--repeats 3] [--reference /tmp/synthetic_main.py]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time

import numpy as np

import candidefit.evaluation.synthetic as current
from candidefit import load_model
from candidefit.fit.schemes import get_scheme


def load_reference(path: str):
    """The module in ``path`` (an older synthetic.py), imported under its own name."""
    spec = importlib.util.spec_from_file_location("synthetic_reference", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def per_face_ms(mod, model, scheme, n: int, config, single: bool) -> float:
    """Milliseconds per face of one run: all faces at once, or one generator's face call each."""
    t = time.perf_counter()
    if single:
        gen = mod.SyntheticGenerator(model, scheme, config)
        for i, ss in enumerate(mod.face_seeds(1, n)):
            gen.face(ss, index=i)
    else:
        mod.generate_faces(model, scheme, n, seed=1, config=config)
    return (time.perf_counter() - t) / n * 1e3


def same_faces(a, b) -> bool:
    """Whether two lists of faces are identical, bit for bit."""
    names = ("shape", "animation", "v_true", "clean_points", "noise_pattern")
    return len(a) == len(b) and all(
        f.resamples == g.resamples and np.array_equal(f.camera.matrix, g.camera.matrix)
        and all(np.array_equal(getattr(f, k), getattr(g, k), equal_nan=True) for k in names)
        for f, g in zip(a, b, strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=500)
    ap.add_argument("--jaw", default="silhouette,vertices")
    ap.add_argument("--scheme", default="ibug68")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference", help="an older synthetic.py to time in turn with the current one")
    args = ap.parse_args()
    model = load_model()
    scheme = get_scheme(args.scheme, model)
    mods = {"current": current}
    if args.reference:
        mods["reference"] = load_reference(args.reference)
    for jaw in args.jaw.split(","):
        configs = {k: m.SyntheticConfig(jaw=jaw) for k, m in mods.items()}
        for k, m in mods.items():  # warm up (imports, BLAS)
            m.generate_faces(model, scheme, 2, seed=0, config=configs[k])
        if args.reference:
            faces = [m.generate_faces(model, scheme, min(args.faces, 100), seed=1, config=configs[k])
                     for k, m in mods.items()]
            print(f"jaw={jaw}: first {len(faces[0])} faces identical to the reference: "
                  f"{same_faces(*faces)}")
        for single in (False, True):
            best = {k: float("inf") for k in mods}
            for _ in range(args.repeats):
                for k, m in mods.items():
                    best[k] = min(best[k], per_face_ms(m, model, scheme, args.faces, configs[k], single))
            how = "SyntheticGenerator.face per face" if single else "generate_faces batch"
            line = ", ".join(f"{k} {v:.3f} ms/face" for k, v in best.items())
            print(f"jaw={jaw} {how} ({args.faces} faces, best of {args.repeats}): {line}")


if __name__ == "__main__":
    main()
