"""The per-face work of a batch unit is the library's, once (issue 25, "Batch cost"): one head-pose
dict per fitted face (the rows and the warning codes share it), one Fitter lookup per set of
available points per worker (not one per face), and the local cluster's workers run without Dask's
statistical profiler. Timing itself is measured by docs/scripts/batch_stages.py, not here."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.batch.plan import plan_units
from candidefit.batch.work import BatchConfig, WorkerState
from candidefit.fit.camera_step import FitPose
from candidefit.fit.fitter import Fitters


@pytest.fixture(scope="module")
def chunk(shared_dir):
    units = plan_units([shared_dir / "muct" / "muct68.csv"], BatchConfig(chunk_size=40), lambda m: None)
    return units[0]


def test_one_pose_dict_and_one_fitter_lookup(chunk, model, monkeypatch):
    calls = {"pose": 0, "get": 0}
    pose_dict, get = FitPose.to_dict, Fitters.get

    def counted_pose(self):
        calls["pose"] += 1
        return pose_dict(self)

    def counted_get(self, *a, **k):
        calls["get"] += 1
        return get(self, *a, **k)

    monkeypatch.setattr(FitPose, "to_dict", counted_pose)
    monkeypatch.setattr(Fitters, "get", counted_get)
    state = WorkerState(model)
    rows = chunk.rows(state, BatchConfig())
    sets = {np.all(np.isfinite(lm), axis=1).tobytes() for lm in chunk.landmarks}
    assert len(rows) == 40 and all(r["error"] is None for r in rows)
    assert 1 < len(sets) < 40
    assert calls == {"pose": 40, "get": len(sets)}
    assert all(np.isfinite(r["yaw_deg"]) and r["t_pose_s"] >= 0 for r in rows)
    chunk.rows(state, BatchConfig())  # the same worker again: no new lookup
    assert calls["get"] == len(sets)


def test_pose_dicts_are_copies(chunk, model):
    state = WorkerState(model)
    lm = chunk.landmarks[0]
    res = state.muct_fitter(np.all(np.isfinite(lm), axis=1), BatchConfig().options).fit(lm, image_size=(480, 640))
    a, b = res.pose.to_dict(), res.pose.to_dict()
    assert a == b and a is not b and a["rotation"] is not b["rotation"]
    a["rotation"][0][0] = 99.0
    assert res.pose.to_dict() == b


def test_local_cluster_workers_run_without_the_profiler(dask_env_skip):
    import dask

    from candidefit.batch.runner import LOCAL_CLUSTER_CONFIG, _cluster

    with _cluster(None, 1) as c:
        got = c.client.run(lambda: (dask.config.get("distributed.worker.profile.enabled"),
                                    dask.config.get("distributed.admin.tick.interval")))
    assert list(got.values()) == [(False, LOCAL_CLUSTER_CONFIG["distributed.admin.tick.interval"])]
    assert dask.config.get("distributed.worker.profile.enabled") is True  # the client's own config unchanged


@pytest.fixture()
def dask_env_skip():
    for module in ("distributed", "pyarrow", "pandas", "psutil"):
        pytest.importorskip(module)


_CLIENT = """import atexit, sys
atexit.register(lambda: print("loaded:", [m for m in ("numba", "scipy", "candidefit.fit.fitter") if m in sys.modules]))
from candidefit.cli.app import main
sys.argv = ["candidefit", "batch", sys.argv[1], "-o", sys.argv[2], "--workers", "1"]
main()
"""


def test_the_client_of_a_batch_imports_no_fitting_code(shared_dir, tmp_path, dask_env_skip):
    """The client only plans, validates and writes: SciPy, numba and the compiled kernels are the
    workers' (each imports them anyway); the client's own import of them was ~0.8 s of CPU a run."""
    import subprocess
    import sys

    table = tmp_path / "three.csv"
    table.write_text("".join((shared_dir / "muct" / "muct68.csv").read_text().splitlines(True)[:4]))
    out = subprocess.run([sys.executable, "-c", _CLIENT, str(table), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "loaded: []"
    assert (tmp_path / "out").is_dir()
