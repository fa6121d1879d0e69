"""Where ``candidefit batch`` spends its time on a MUCT table, stage by stage, beside ``fit_many``
and the head pose on the same faces (docs/batch.md, "Where the time goes").

In this process (one core, no Dask): every unit of the plan run by ``batch.work.run_unit`` under
``cProfile``, its CPU split into the stages (the cumulative time of the functions named in
:data:`STAGES`); then the same faces through ``Fitter.fit_many`` (one Fitter per set of available
points, in this process) and ``FitResult.pose.to_dict`` once per result, each timed on its own
(``time.process_time``, no profiler). Then, with ``--end-to-end N``, the two as programs run
them on 2 cores, alternating, N times each: ``candidefit batch FILE -o TMP --workers 2`` and a
new Python process that does what a program using the library would: import candidefit, read
the table, one warm-up fit, then 2 forked processes, each fitting half of the faces with
``Fitter.fit_many`` (one Fitter per set of available points; ``start_workers`` would start a pool
per Fitter) and ``pose.to_dict()`` per face. CPU: user + sys of the whole process tree
(``RUSAGE_CHILDREN``); wall from start to exit (the cluster's start-up included).

    python docs/scripts/batch_stages.py [FILE] [--faces N] [--end-to-end N] [--chunk-size N]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: The head pose's own stage: the pose itself is estimated inside the fit (``Fitter`` makes each
#: result with it, :meth:`FitResult.with_head_pose`), in both; what is left is its dict
#: (``FitResult.pose.to_dict()``: the camera's pose, the head-frame angles, a copy).
POSE = "pose.to_dict (the pose itself is in fit)"
#: The stages of a unit, each the cumulative time of these functions (file suffix, function name).
STAGES = {
    "Fitter setup (first use of a sub-scheme)": [("fit/fitter.py", "__init__")],
    "fit (and the head pose)": [("fit/fitter.py", "fit")],
    POSE: [("fit/camera_step.py", "to_dict")],
    "rows (dicts, warnings, parameters)": [("batch/units.py", "face_row"), ("batch/units.py", "face_rows")],
    "Arrow table + Parquet bytes": [("batch/work.py", "_parquet_bytes")],
}


def _cum(stats: pstats.Stats, suffix: str, name: str) -> float:
    return sum(v[3] for (f, _, fn), v in stats.stats.items() if f.endswith(suffix) and fn == name)  # type: ignore[attr-defined]


def _units(path: str, faces: int | None, chunk_size: int):
    from candidefit.batch.plan import plan_units
    from candidefit.batch.units import MuctChunk
    from candidefit.batch.work import BatchConfig

    config = BatchConfig(chunk_size=chunk_size)
    units = [u for u in plan_units([path], config, lambda m: None) if isinstance(u, MuctChunk)]
    if faces is not None:
        kept, n = [], 0
        for u in units:
            if n >= faces:
                break
            kept.append(u)
            n += u.n_items
        units = kept
    return units, config


def batch_stages(model, units, config) -> dict:
    """The CPU of run_unit over ``units`` (plain, then split into stages under cProfile)."""
    from candidefit.batch.work import WorkerState, run_unit

    n = sum(u.n_items for u in units)
    state = WorkerState(model)
    import candidefit.batch.work as work

    work_state = work._state
    work._state = lambda m: state  # type: ignore[assignment]  # one worker's state, as on a Dask worker
    try:
        run_unit(units[0], config, model)  # warm: kernels loaded
        state = WorkerState(model)  # a fresh worker: its Fitters are made again below
        t = time.process_time()
        for u in units:
            run_unit(u, config, model)
        total = time.process_time() - t
        state = WorkerState(model)
        prof = cProfile.Profile()
        prof.enable()
        for u in units:
            run_unit(u, config, model)
        prof.disable()
    finally:
        work._state = work_state  # type: ignore[assignment]
    stats = pstats.Stats(prof)
    whole = _cum(stats, "batch/work.py", "run_unit")
    shares = {k: sum(_cum(stats, f, fn) for f, fn in v) / whole for k, v in STAGES.items()}
    rows = "rows (dicts, warnings, parameters)"
    shares[rows] = max(0.0, shares[rows] - shares[POSE])
    shares["other (Fitter lookup, loop)"] = max(0.0, 1.0 - sum(shares.values()))
    return {"faces": n, "cpu_ms_per_face": 1000 * total / n,
            "stages_ms_per_face": {k: 1000 * total * s / n for k, s in shares.items()}}


def _groups(units):
    import numpy as np

    groups: dict[bytes, list] = {}
    for u in units:
        for lm in u.landmarks:
            available = np.all(np.isfinite(lm), axis=1)
            groups.setdefault(available.tobytes(), []).append(lm)
    return groups


def fit_many_stages(model, units) -> dict:
    """The CPU of fit_many (one Fitter per set of available points) and of pose.to_dict() per result."""
    import numpy as np

    from candidefit.fit.fitter import Fitters
    from candidefit.fit.options import FitOptions
    from candidefit.fit.schemes import muct68

    scheme, options = muct68(), FitOptions()
    groups = _groups(units)
    n = sum(len(g) for g in groups.values())
    size = units[0].image_size
    Fitters(model).get(scheme.restricted(np.ones(68, bool)), options).fit(units[0].landmarks[0], image_size=size)
    fitters = Fitters(model)
    t = time.process_time()
    made = {k: fitters.get(scheme.restricted(np.frombuffer(k, bool)), options) for k in groups}
    t_setup = time.process_time() - t
    t = time.process_time()
    results = [r for k, g in groups.items() for r in made[k].fit_many([(lm, size) for lm in g], jobs=1)]
    t_fit = time.process_time() - t
    t = time.process_time()
    for r in results:
        r.pose.to_dict() if r.pose is not None else None
    t_pose = time.process_time() - t
    return {"faces": n, "sub_schemes": len(groups),
            "stages_ms_per_face": {"Fitter setup": 1000 * t_setup / n,
                                   "fit_many (and the head pose)": 1000 * t_fit / n, POSE: 1000 * t_pose / n},
            "cpu_ms_per_face": 1000 * (t_setup + t_fit + t_pose) / n}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def batch_end_to_end(path: str, workers: int, chunk_size: int) -> dict:
    exe = Path(sys.executable).with_name("candidefit")
    with tempfile.TemporaryDirectory(prefix="batch-stages-") as tmp:
        cmd = [str(exe), "batch", path, "-o", os.path.join(tmp, "out"), "--workers", str(workers), "--json",
               "--chunk-size", str(chunk_size)]
        c0, t0 = _children_cpu(), time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return {"wall_s": time.perf_counter() - t0, "cpu_s": _children_cpu() - c0}


def fit_many_end_to_end(path: str, workers: int, faces: int | None, chunk_size: int) -> dict:
    """This script's ``--fit-many-run`` in a new process: the same work as a program that uses
    the library would do (import, read the table, one Fitter per set of available points,
    ``fit_many`` and ``pose.to_dict()`` per face) on ``workers`` processes forked after one warm-up fit."""
    cmd = [sys.executable, __file__, path, "--fit-many-run", str(workers), "--chunk-size", str(chunk_size)]
    if faces is not None:
        cmd += ["--faces", str(faces)]
    c0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": _children_cpu() - c0}


def fit_many_run(model, units, workers: int) -> None:
    """The child of :func:`fit_many_end_to_end`: the faces split over ``workers`` forked processes."""
    import numpy as np

    from candidefit.fit.fitter import Fitters
    from candidefit.fit.options import FitOptions
    from candidefit.fit.schemes import muct68

    faces = [(lm, u.image_size) for u in units for lm in u.landmarks]
    scheme = muct68()
    Fitters(model).get(scheme.restricted(np.ones(68, bool)), FitOptions()).fit(*faces[0])  # kernels loaded
    pids = []
    for w in range(workers):
        pid = os.fork()
        if pid == 0:  # the child: its share, grouped by available points
            groups: dict[bytes, list] = {}
            for lm, size in faces[w::workers]:
                groups.setdefault(np.all(np.isfinite(lm), axis=1).tobytes(), []).append((lm, size))
            fitters = Fitters(model)
            for k, g in groups.items():
                for r in fitters.get(scheme.restricted(np.frombuffer(k, bool)), FitOptions()).fit_many(g, jobs=1):
                    r.pose.to_dict() if r.pose is not None else None
            os._exit(0)
        pids.append(pid)
    for pid in pids:
        os.waitpid(pid, 0)


def main() -> None:
    from candidefit.batch.work import BatchConfig
    from candidefit.evaluation.muct_data import default_muct_path
    from candidefit.model.lookup import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default=str(default_muct_path()))
    ap.add_argument("--faces", type=int, default=None, help="only the units holding the first N faces")
    ap.add_argument("--chunk-size", type=int, default=BatchConfig().chunk_size, help="batch --chunk-size")
    ap.add_argument("--end-to-end", type=int, default=0, metavar="N",
                    help="also the two commands on 2 cores, N times each, alternating")
    ap.add_argument("--fit-many-run", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    model = load_model(None)
    units, config = _units(args.file, args.faces, args.chunk_size)
    if args.fit_many_run:
        fit_many_run(model, units, args.fit_many_run)
        return
    b = batch_stages(model, units, config)
    f = fit_many_stages(model, units)
    print(f"{b['faces']} faces, {len(units)} units, {f['sub_schemes']} sets of available points; "
          "CPU ms per face, one core, no Dask")
    print(f"batch (run_unit): {b['cpu_ms_per_face']:.2f}")
    for k, v in b["stages_ms_per_face"].items():
        print(f"  {k:42s} {v:6.2f}")
    print(f"fit_many + pose.to_dict(): {f['cpu_ms_per_face']:.2f}")
    for k, v in f["stages_ms_per_face"].items():
        print(f"  {k:42s} {v:6.2f}")
    print(f"ratio batch / fit_many (CPU, one core): {b['cpu_ms_per_face'] / f['cpu_ms_per_face']:.2f}")
    n = b["faces"]
    for _ in range(args.end_to_end):
        e = batch_end_to_end(args.file if args.faces is None else _slice(args.file, n), 2, args.chunk_size)
        g = fit_many_end_to_end(args.file, 2, args.faces, args.chunk_size)
        print(f"end to end, 2 cores, {n} faces: batch wall {e['wall_s']:.1f} s, CPU {e['cpu_s']:.1f} s "
              f"({1000 * e['cpu_s'] / n:.2f} ms/face); fit_many+pose wall {g['wall_s']:.1f} s, CPU {g['cpu_s']:.1f} s "
              f"({1000 * g['cpu_s'] / n:.2f} ms/face); ratio CPU {e['cpu_s'] / g['cpu_s']:.2f}, "
              f"wall {e['wall_s'] / g['wall_s']:.2f}; load {os.getloadavg()[0]:.1f}")


def _slice(path: str, n: int) -> str:
    """The header and first ``n`` rows of the table, in a temporary file."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()[:n + 1]
    fd, tmp = tempfile.mkstemp(suffix=".csv", prefix="batch-stages-")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return tmp


if __name__ == "__main__":
    main()
