"""Speed benchmark: median time per fit of a fixed, seeded set of synthetic 68-point faces.

``candidefit bench`` runs every method of :data:`candidefit.fit.options.METHODS` on the same faces,
one BLAS thread, after one warm-up fit per method (precomputation is cached per model and
scheme, as in any real use), and reports the median wall time per fit. Optionally the eos
library's ``fit_shape_and_pose`` (``pip install eos-py``) runs on the same 68 landmarks for scale.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from candidefit.evaluation.synthetic import generate_faces
from candidefit.fit.fitter import Fitter
from candidefit.fit.options import METHODS
from candidefit.fit.schemes import get_scheme
from candidefit.model.candide import CandideModel

__all__ = ["benchmark_faces", "run_benchmark", "run_eos_benchmark"]

PROPOSED = "DLT-S-lambda"
REFERENCE = "A6-WP"


def _best_ms(fn, repeat: int):
    """Fastest of ``repeat`` calls of ``fn`` in milliseconds, and the last call's result."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1000.0, out


def benchmark_faces(model: CandideModel, n: int = 50, seed: int = 0, noise_px: float = 1.0):
    """``n`` seeded synthetic faces of the evaluation protocol (:mod:`candidefit.evaluation.synthetic`,
    default :class:`~candidefit.evaluation.synthetic.SyntheticConfig`): iBUG-68 landmarks (68, 2) of
    fold-free random expressions in random poses, 640 x 480, with ``noise_px`` Gaussian noise.

    Returns
    -------
    scheme : LandmarkScheme
    faces : list of ndarray (68, 2)
    """
    scheme = get_scheme("ibug68", model)
    faces = generate_faces(model, scheme, n, seed)
    return scheme, [face.landmarks_at(noise_px) for face in faces]


def run_benchmark(model: CandideModel, n: int = 50, seed: int = 0, methods=None, repeat: int = 1,
                  progress=None) -> dict:
    """Median time per fit (ms) of each method on :func:`benchmark_faces`.

    Returns
    -------
    dict
        ``faces``, ``seed``, ``methods`` (name → ``{"ms_median", "ms_p90", "mse_px2_mean",
        "e_flip_mean"}``), ``proposed_ms_median`` (DLT-S-lambda), ``reference_ms_median`` (A6-WP).
    """
    from threadpoolctl import threadpool_limits

    scheme, faces = benchmark_faces(model, n, seed)
    methods = list(methods or METHODS)
    out: dict = {"faces": n, "seed": seed, "landmarks": scheme.n_points, "threads": 1, "methods": {}}
    with threadpool_limits(limits=1):
        for name in methods:
            fitter = Fitter(model, scheme, method=name)  # the setup, precomputed once per method
            fitter.fit(faces[0], image_size=(640, 480))  # warm-up
            times, mses, flips = [], [], []
            for f in faces:
                ms, r = _best_ms(lambda fitter=fitter, f=f: fitter.fit(f, image_size=(640, 480)), repeat)
                times.append(ms)
                mses.append(r.mse_px2)
                flips.append(r.e_flip)
            times.sort()
            out["methods"][name] = {
                "ms_median": statistics.median(times),
                "ms_p90": times[min(len(times) - 1, int(0.9 * len(times)))],
                "mse_px2_mean": float(np.mean(mses)),
                "e_flip_mean": float(np.mean(flips)),
            }
            if progress is not None:
                progress(name)
    if PROPOSED in out["methods"]:
        out["proposed_ms_median"] = out["methods"][PROPOSED]["ms_median"]
    if REFERENCE in out["methods"]:
        out["reference_ms_median"] = out["methods"][REFERENCE]["ms_median"]
    return out


def run_eos_benchmark(model: CandideModel, eos_dir: Path, images_dir: Path, repeat: int = 20) -> dict | None:
    """Side by side with eos: ``fit_shape_and_pose`` (Surrey Face Model, 6 expression
    blendshapes, default 5 iterations) and DLT-S-lambda on the same 68 human-annotated points
    of every ``.pts`` file in ``images_dir`` (synthetic CANDIDE-3 faces have no points for the
    iBUG landmarks without a CANDIDE-3 vertex, so they cannot be given to eos).

    Returns None when eos-py is not installed; else ``{"eos_ms_median", "candidefit_ms_median",
    "faces", "repeat"}`` (each fit timed ``repeat`` times, fastest kept, median over faces).
    """
    try:
        import eos
    except ImportError:
        return None
    from threadpoolctl import threadpool_limits

    from candidefit.io.landmarks import read_landmarks

    scheme = get_scheme("ibug68", model)
    faces = [read_landmarks(p) for p in sorted(Path(images_dir).glob("*.pts"))]
    if not faces:
        return None
    mm = eos.morphablemodel.load_model(str(eos_dir / "sfm_shape_3448.bin"))
    blend = eos.morphablemodel.load_blendshapes(str(eos_dir / "expression_blendshapes_3448.bin"))
    morph = eos.morphablemodel.MorphableModel(mm.get_shape_model(), blend, color_model=eos.morphablemodel.PcaModel(),
                                              vertex_definitions=None, texture_coordinates=mm.get_texture_coordinates())
    mapper = eos.core.LandmarkMapper(str(eos_dir / "ibug_to_sfm.txt"))
    edges = eos.morphablemodel.load_edge_topology(str(eos_dir / "sfm_3448_edge_topology.json"))
    contour = eos.fitting.ContourLandmarks.load(str(eos_dir / "ibug_to_sfm.txt"))
    model_contour = eos.fitting.ModelContour.load(str(eos_dir / "sfm_model_contours.json"))

    t_eos, t_ours = [], []
    fitter = Fitter(model, scheme)
    with threadpool_limits(limits=1):
        for f in faces:
            lms = [eos.core.Landmark(str(i + 1), [float(x), float(y)]) for i, (x, y) in enumerate(f)]
            w, h = int(np.ceil(f[:, 0].max())) + 1, int(np.ceil(f[:, 1].max())) + 1
            t_eos.append(_best_ms(lambda lms=lms, w=w, h=h: eos.fitting.fit_shape_and_pose(
                morph, lms, mapper, w, h, edges, contour, model_contour), repeat)[0])
            fitter.fit(f)
            t_ours.append(_best_ms(lambda f=f: fitter.fit(f), repeat)[0])
    return {"eos_ms_median": statistics.median(t_eos), "candidefit_ms_median": statistics.median(t_ours),
            "faces": len(faces), "repeat": repeat}
