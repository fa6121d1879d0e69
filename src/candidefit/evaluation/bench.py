"""Speed benchmark (``candidefit bench``): CPU and wall time per fit of every method on seeded
synthetic faces (one BLAS thread, medians of ``repeat`` fits), ``fit_many`` throughput with held
workers, and eos's ``fit_shape_and_pose`` on the same landmarks when installed."""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from candidefit.evaluation.protocol import provenance
from candidefit.evaluation.synthetic import generate_faces
from candidefit.fit.camera_step import head_pose
from candidefit.fit.fitter import Fitter
from candidefit.fit.options import METHODS
from candidefit.fit.schemes import get_scheme
from candidefit.io.landmarks import read_landmarks
from candidefit.model.candide import CandideModel
from candidefit.util.workers import worker_cpu_seconds

__all__ = ["benchmark_faces", "eos_landmarks", "eos_setup", "fit_many_throughput", "median_p90", "one_cpu",
           "run_benchmark", "run_eos_benchmark", "run_eos_on_faces", "run_video_benchmark"]

PROPOSED = "DLT-S-lambda"
REFERENCE = "A6-WP"
IMAGE_SIZE = (640, 480)
#: The timed ``fit_many`` call fits the bench faces repeated to at least this many (steady state:
#: the 50 faces alone take less than the workers' start-up).
FIT_MANY_FACES = 1000


def median_p90(values) -> tuple[float, float]:
    """Median and 90th percentile (the sorted value at ``min(n - 1, floor(0.9 n))``) of one or more ``values``.

    >>> median_p90(range(1, 11))
    (5.5, 10.0)
    """
    v = sorted(float(x) for x in values)
    if not v:
        raise ValueError("values must not be empty")
    return statistics.median(v), v[min(len(v) - 1, int(0.9 * len(v)))]


def _timed_ms(fn, repeat: int):
    """``(cpu_ms, wall_ms, result)`` of ``fn``: each time the median of ``repeat`` calls, the last call's result."""
    cpu, wall, out = [], [], None
    for _ in range(max(1, int(repeat))):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        c1, w1 = time.process_time(), time.perf_counter()
        cpu.append(c1 - c0)
        wall.append(w1 - w0)
    return statistics.median(cpu) * 1000.0, statistics.median(wall) * 1000.0, out


def benchmark_faces(model: CandideModel, n: int = 50, seed: int = 0, noise_px: float = 1.0):
    """``n`` seeded synthetic faces of the evaluation protocol (:mod:`candidefit.evaluation.synthetic`,
    default :class:`~candidefit.evaluation.synthetic.SyntheticConfig`): iBUG-68 landmarks (68, 2) of
    fold-free random expressions in random poses, 640 x 480, with ``noise_px`` Gaussian noise."""
    scheme = get_scheme("ibug68", model)
    faces = generate_faces(model, scheme, n, seed)
    return scheme, [face.landmarks_at(noise_px) for face in faces]


def fit_many_throughput(model: CandideModel, scheme, faces, jobs=(1, 2), n_faces: int = FIT_MANY_FACES) -> dict:
    """Steady-state ``fit_many`` throughput with ``j`` held workers for each ``j`` in ``jobs`` (after a
    warm-up call; ``faces`` repeated to ``n_faces``): ``faces_per_s``, ``startup_s``, ``cpu_ms_per_face``."""
    repeats = max(1, math.ceil(int(n_faces) / max(1, len(faces))))
    batch = [(f, IMAGE_SIZE) for f in faces] * repeats
    rates, startup, cpu = {}, {}, {}
    for j in jobs:
        fitter = Fitter(model, scheme, method=PROPOSED)
        t0 = time.perf_counter()
        with fitter.start_workers(j) as pool:
            startup[str(j)] = time.perf_counter() - t0
            fitter.fit_many(batch[:4 * j])  # the first call's own costs (pickling code paths) too
            c0, w0 = time.process_time(), sum(pool.each(worker_cpu_seconds))
            t0 = time.perf_counter()
            fitter.fit_many(batch)
            wall = time.perf_counter() - t0
            c1, w1 = time.process_time(), sum(pool.each(worker_cpu_seconds))
        rates[str(j)] = len(batch) / wall
        cpu[str(j)] = ((c1 - c0) + (w1 - w0)) * 1000.0 / len(batch)
    return {"faces_per_s": rates, "startup_s": startup, "cpu_ms_per_face": cpu, "faces": len(batch)}


def _timed_fits(fitter: Fitter, faces, repeat: int) -> dict:
    """Median and p90 over ``faces`` of each face's median CPU and wall ms of ``repeat`` fits; mean MSE, e_flip."""
    fitter.fit(faces[0], image_size=IMAGE_SIZE)  # warm-up
    timed = [_timed_ms(lambda f=f: fitter.fit(f, image_size=IMAGE_SIZE), repeat) for f in faces]  # (cpu, wall, fit)
    cpu_med, cpu_p90 = median_p90(t[0] for t in timed)
    wall_med, wall_p90 = median_p90(t[1] for t in timed)
    return {"cpu_ms_median": cpu_med, "cpu_ms_p90": cpu_p90, "wall_ms_median": wall_med, "wall_ms_p90": wall_p90,
            "mse_px2_mean": float(np.mean([t[2].diagnostics.mse_px2 for t in timed])),
            "e_flip_mean": float(np.mean([t[2].diagnostics.e_flip for t in timed]))}


def _timed_pose(fitter: Fitter, faces, repeat: int) -> float:
    """CPU ms (median over faces of each face's median of ``repeat``) of the head pose alone (``head_pose``)."""
    results = [fitter.fit(f, image_size=IMAGE_SIZE) for f in faces]
    return median_p90(_timed_ms(lambda res=res: head_pose(res), repeat)[0] for res in results)[0]


@contextmanager
def one_cpu() -> Iterator[int | None]:
    """Pin this process to the CPU it runs on (as pyperf does: a fit moved between cores pays
    cache misses), yielding that CPU (None where it cannot pin); the affinity is restored on exit."""
    if not (hasattr(os, "sched_getaffinity") and hasattr(os, "sched_setaffinity")):
        yield None
        return
    before = os.sched_getaffinity(0)
    cpu = None
    with suppress(OSError, ValueError, IndexError), open("/proc/self/stat", encoding="ascii") as fh:
        cpu = int(fh.read().rsplit(")", 1)[1].split()[36])  # field 39: the CPU it last ran on
    if cpu not in before:
        cpu = min(before)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        yield None
        return
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, before)


def run_benchmark(model: CandideModel, n: int = 50, seed: int = 0, methods=None, repeat: int = 1,
                  progress=None, eos_dir: Path | None = None, jobs=(1, 2),
                  fit_many_faces: int = FIT_MANY_FACES) -> dict:
    """CPU and wall time per fit (ms) of each method on :func:`benchmark_faces` (``progress(name)`` after
    each), the head pose's, the ``fit_many`` throughput (``jobs`` empty: none) and with ``eos_dir`` eos's."""
    scheme, faces = benchmark_faces(model, n, seed)
    methods = list(methods or METHODS)
    out: dict = {**provenance(model), "faces": n, "seed": seed, "landmarks": scheme.n_points, "threads": 1,
                 "repeat": repeat, "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                 "methods": {}}
    with threadpool_limits(limits=1), one_cpu() as cpu:
        out["pinned_cpu"] = cpu
        for name in methods:
            out["methods"][name] = _timed_fits(Fitter(model, scheme, method=name), faces, repeat)
            if progress is not None:
                progress(name)
        if PROPOSED in out["methods"]:
            out["proposed_fixed_contour"] = _timed_fits(Fitter(model, scheme, method=PROPOSED, contour="fixed"),
                                                        faces, repeat)
            out["pose_ms_median"] = _timed_pose(Fitter(model, scheme, method=PROPOSED), faces, repeat)
            out["fit_and_pose_ms_median"] = out["proposed_ms_median"] = out["methods"][PROPOSED]["cpu_ms_median"]
            out["proposed_wall_ms_median"] = out["methods"][PROPOSED]["wall_ms_median"]
            out["proposed_fixed_contour_ms_median"] = out["proposed_fixed_contour"]["cpu_ms_median"]
    for key in ("pose_ms_median", "fit_and_pose_ms_median"):
        out.setdefault(key, None)
    if REFERENCE in out["methods"]:
        out["reference_ms_median"] = out["methods"][REFERENCE]["cpu_ms_median"]
    many = (fit_many_throughput(model, scheme, faces, jobs, fit_many_faces) if jobs else
            {"faces_per_s": {}, "startup_s": {}, "cpu_ms_per_face": {}, "faces": 0})
    out.update({f"fit_many_{k}": v for k, v in many.items()})
    with one_cpu():  # eos timed as the fits are
        eos = run_eos_on_faces(eos_dir, faces, repeat) if eos_dir is not None else None
    out.update({key: eos[key] if eos else None for key in _EOS_KEYS}, eos_faces=eos["faces"] if eos else 0)
    out["eos_ratio"] = _ratio(out["eos_ms_median"], out.get("proposed_ms_median"))
    out["eos_no_contour_ratio"] = _ratio(out["eos_no_contour_ms_median"], out.get("proposed_fixed_contour_ms_median"))
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    """``a / b``, or None when either is missing (or ``b`` is not positive)."""
    return a / b if a is not None and b is not None and b > 0 else None


def eos_setup(eos_dir: Path):
    """``(eos, model_with_expressions, mapper, edge_topology, contour_landmarks, model_contour)``
    of the Surrey Face Model files in ``eos_dir``, or None without eos-py or a file."""
    try:
        import eos
    except ImportError:
        return None
    eos_dir = Path(eos_dir)
    names = ("sfm_shape_3448.bin", "expression_blendshapes_3448.bin", "ibug_to_sfm.txt",
             "sfm_3448_edge_topology.json", "sfm_model_contours.json")
    if not all((eos_dir / name).is_file() for name in names):
        return None
    mm = eos.morphablemodel.load_model(str(eos_dir / "sfm_shape_3448.bin"))
    blend = eos.morphablemodel.load_blendshapes(str(eos_dir / "expression_blendshapes_3448.bin"))
    morph = eos.morphablemodel.MorphableModel(mm.get_shape_model(), blend, color_model=eos.morphablemodel.PcaModel(),
                                              vertex_definitions=None, texture_coordinates=mm.get_texture_coordinates())
    mapper = eos.core.LandmarkMapper(str(eos_dir / "ibug_to_sfm.txt"))
    edges = eos.morphablemodel.load_edge_topology(str(eos_dir / "sfm_3448_edge_topology.json"))
    contour = eos.fitting.ContourLandmarks.load(str(eos_dir / "ibug_to_sfm.txt"))
    model_contour = eos.fitting.ModelContour.load(str(eos_dir / "sfm_model_contours.json"))
    return eos, morph, mapper, edges, contour, model_contour


def eos_landmarks(eos, f: np.ndarray) -> list:
    """eos landmarks (iBUG names ``"1"`` … ``"68"``) of the finite points of ``f`` (68, 2)."""
    return [eos.core.Landmark(str(i + 1), [float(x), float(y)]) for i, (x, y) in enumerate(f)
            if np.isfinite(x) and np.isfinite(y)]


def run_eos_on_faces(eos_dir: Path, faces, repeat: int = 1, image_size=IMAGE_SIZE) -> dict | None:
    """CPU and wall ms of eos's ``fit_shape_and_pose`` on each face, with and without its contour
    fitting (:data:`_EOS_KEYS`); None without eos-py or a model file. ``image_size`` None: the points' extent."""
    setup = eos_setup(eos_dir)
    if setup is None or not faces:
        return None
    eos, morph, mapper, edges, contour, model_contour = setup
    times: dict[str, list] = {"eos": [], "eos_wall": [], "eos_no_contour": [], "eos_no_contour_wall": []}
    with threadpool_limits(limits=1):
        for f in faces:
            f = np.asarray(f, dtype=float)
            lms = eos_landmarks(eos, f)
            w, h = (int(v) for v in (image_size or np.ceil(np.nanmax(f, axis=0)) + 1))
            for name, contours in (("eos", (edges, contour, model_contour)), ("eos_no_contour", ())):
                c, wt, _ = _timed_ms(lambda lms=lms, w=w, h=h, contours=contours: eos.fitting.fit_shape_and_pose(
                    morph, lms, mapper, w, h, *contours), repeat)
                times[name].append(c)
                times[f"{name}_wall"].append(wt)
    out: dict = {"faces": len(faces)}
    for name, values in times.items():
        out[f"{name}_ms_median"], out[f"{name}_ms_p90"] = median_p90(values)
    return out


#: The figures of :func:`run_eos_on_faces` that :func:`run_benchmark` reports.
_EOS_KEYS = tuple(f"{name}_ms_{stat}" for name in ("eos", "eos_wall", "eos_no_contour", "eos_no_contour_wall")
                  for stat in ("median", "p90"))


def run_eos_benchmark(model: CandideModel, eos_dir: Path, images_dir: Path, repeat: int = 20) -> dict | None:
    """eos's ``fit_shape_and_pose`` and DLT-S-lambda side by side on the annotated points of every
    ``.pts`` file in ``images_dir``: ``{"eos_ms_median", "candidefit_ms_median", "faces",
    "repeat"}`` (CPU, median over photos), or None without eos-py or a ``.pts`` file."""
    faces = [read_landmarks(p) for p in sorted(Path(images_dir).glob("*.pts"))]
    with one_cpu():
        eos = run_eos_on_faces(eos_dir, faces, repeat, image_size=None)
    if eos is None:
        return None
    fitter = Fitter(model, get_scheme("ibug68", model))
    fitter.fit(faces[0])  # warm-up
    with threadpool_limits(limits=1), one_cpu():
        t_ours = [_timed_ms(lambda f=f: fitter.fit(f), repeat)[0] for f in faces]
    return {"eos_ms_median": eos["eos_ms_median"], "candidefit_ms_median": statistics.median(t_ours),
            "faces": len(faces), "repeat": repeat}


# --------------------------------------------------------------------------- video (bench --video)


def run_video_benchmark(model: CandideModel, video, detector: str = "mediapipe", max_frames: int | None = None,
                        method: str = PROPOSED, detect_scale: str | float = "auto") -> dict:
    """Frames per second of :func:`~candidefit.photo.tracking.track_video` (without the video) per stage
    (``decode``, by a decode-only pass, ``detection``, ``landmarks``, ``fit``, ``rest``, ``total``) and
    the run's CPU time. Raises ``Interrupted`` when SIGINT/SIGTERM stopped it."""
    import tempfile

    from candidefit.photo.detectors import detector_scheme, make_detector
    from candidefit.photo.imaging import iter_video_frames
    from candidefit.photo.tracking import TrackOptions, track_video

    det = make_detector(detector, tracking=True, detect_scale=detect_scale)  # a bad setting: before any frame
    frames = iter_video_frames(video)  # a missing or corrupt video: InputError before anything runs
    t0, n_decoded, first = time.perf_counter(), 0, None
    try:
        for index, _, frame in frames:  # a decode-only pass: the decoder's share of the loop
            if max_frames is not None and index >= max_frames:
                break
            first = frame if first is None else first
            n_decoded += 1
    finally:
        frames.close()
    decode = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        c0, w0 = time.process_time(), time.perf_counter()
        res = track_video(video, det, tmp, model=model, method=method,
                          track=TrackOptions(write_video=False, max_frames=max_frames))
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    n = res.n_frames
    stages = {k: float(res.timing.get(k, 0.0)) for k in ("detection", "landmarks", "fit")}
    stages = {"decode": decode * n / max(n_decoded, 1), **stages}
    stages["rest"] = max(0.0, wall - sum(stages.values()))
    stages["total"] = wall
    return {"video": str(video), "frames": n, "frames_with_face": res.n_found,
            "frame_size": None if first is None else [int(first.shape[1]), int(first.shape[0])],
            "detector": detector, "detect_scale": getattr(det, "detect_scale", "auto"),
            "scheme": detector_scheme(detector), "method": method, "seconds": stages,
            "frames_per_second": {k: (n / v if v > 0 else None) for k, v in stages.items()},
            "cpu_seconds": cpu, "cpu_frames_per_second": n / cpu if cpu > 0 else None}
