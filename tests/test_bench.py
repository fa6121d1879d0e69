"""The benchmark's statistics and its eos code path (a fake ``eos`` module that burns a known CPU time)."""

from __future__ import annotations

import os
import sys
import time
import types

import numpy as np
import pytest

from candidefit.evaluation.bench import median_p90, run_benchmark, run_eos_on_faces

EOS_FILES = ("sfm_shape_3448.bin", "expression_blendshapes_3448.bin", "ibug_to_sfm.txt",
             "sfm_3448_edge_topology.json", "sfm_model_contours.json")


def test_median_p90():
    assert median_p90([3.0]) == (3.0, 3.0)
    assert median_p90([4.0, 1.0, 3.0, 2.0]) == (2.5, 4.0)
    med, p90 = median_p90(range(1, 21))  # 1..20: index floor(0.9 * 20) = 18 of the sorted values
    assert med == 10.5 and p90 == 19.0
    med, p90 = median_p90(list(range(10, 0, -1)))  # order does not matter: index 9 of 1..10
    assert med == 5.5 and p90 == 10.0
    with pytest.raises(ValueError, match="values"):
        median_p90([])


def _spin(ms: float) -> None:
    """Burn at least ``ms`` milliseconds of CPU time of this process and of wall time (another thread
    of the process, e.g. a BLAS thread still spinning, can make the process's CPU time run faster
    than the wall clock)."""
    cpu_end, wall_end = time.process_time() + ms / 1000.0, time.perf_counter() + ms / 1000.0
    while time.process_time() < cpu_end or time.perf_counter() < wall_end:
        pass


def _fake_eos(contour_ms: float, no_contour_ms: float, seen: list) -> types.ModuleType:
    """An ``eos`` module with the calls the benchmark makes; ``fit_shape_and_pose`` spends
    ``contour_ms`` of CPU with the contour arguments (8 positional) and ``no_contour_ms`` without them (5)."""
    shape_model = types.SimpleNamespace(get_shape_model=lambda: "shape", get_texture_coordinates=lambda: [])

    def fit_shape_and_pose(*args):
        assert len(args) in (5, 8)
        seen.append((len(args), len(args[1]), args[3], args[4]))
        _spin(contour_ms if len(args) == 8 else no_contour_ms)
        return None, None, [], []

    eos = types.ModuleType("eos")
    eos.morphablemodel = types.SimpleNamespace(
        load_model=lambda path: shape_model, load_blendshapes=lambda path: [], PcaModel=lambda: None,
        MorphableModel=lambda *a, **k: "morph", load_edge_topology=lambda path: "edges")
    eos.core = types.SimpleNamespace(LandmarkMapper=lambda path: "mapper", Landmark=lambda name, xy: (name, xy))
    eos.fitting = types.SimpleNamespace(
        ContourLandmarks=types.SimpleNamespace(load=lambda path: "contour"),
        ModelContour=types.SimpleNamespace(load=lambda path: "model_contour"),
        fit_shape_and_pose=fit_shape_and_pose)
    return eos


@pytest.fixture
def eos_dir(tmp_path):
    for name in EOS_FILES:
        (tmp_path / name).write_bytes(b"")
    return tmp_path


def test_eos_times_with_a_fake_eos(monkeypatch, eos_dir):
    faces = [np.full((68, 2), 100.0) for _ in range(3)]
    faces[0][[1, 5]] = np.nan  # points without a CANDIDE-3 vertex are not given to eos
    seen: list = []
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(8.0, 2.0, seen))
    fast = run_eos_on_faces(eos_dir, faces, repeat=1)
    assert fast["faces"] == 3 and len(seen) == 6
    assert sorted({s[0] for s in seen}) == [5, 8] and [s[1] for s in seen][:2] == [66, 66]
    assert all(s[2:] == (640, 480) for s in seen)
    assert 7.5 <= fast["eos_ms_median"] < 30 and 1.8 <= fast["eos_no_contour_ms_median"] < 15
    assert fast["eos_ms_median"] > fast["eos_no_contour_ms_median"]
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(20.0, 6.0, []))
    slow = run_eos_on_faces(eos_dir, faces, repeat=1)
    assert slow["eos_ms_median"] > fast["eos_ms_median"] + 8
    assert slow["eos_no_contour_ms_median"] > fast["eos_no_contour_ms_median"] + 2


def test_eos_missing_gives_none(monkeypatch, eos_dir, tmp_path_factory):
    faces = [np.full((68, 2), 100.0)]
    monkeypatch.setitem(sys.modules, "eos", None)  # import eos raises ImportError
    assert run_eos_on_faces(eos_dir, faces) is None
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(1.0, 1.0, []))
    assert run_eos_on_faces(tmp_path_factory.mktemp("empty"), faces) is None  # model files missing


def test_eos_benchmark_on_the_photos_with_a_fake_eos(monkeypatch, model, eos_dir, shared_dir):
    """bench --eos: eos (with its contour) and DLT-S-lambda on each annotated photo, eos given
    the photo's size as the extent of its points."""
    from candidefit.evaluation.bench import run_eos_benchmark
    from candidefit.io.landmarks import read_landmarks

    seen: list = []
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(4.0, 1.0, seen))
    out = run_eos_benchmark(model, eos_dir, shared_dir / "images", repeat=1)
    pts = sorted((shared_dir / "images").glob("*.pts"))
    assert out["faces"] == len(pts) == 2 and out["repeat"] == 1
    assert out["eos_ms_median"] >= 3.9 and 0 < out["candidefit_ms_median"] < 1000
    sizes = [tuple(int(v) for v in np.ceil(read_landmarks(p).max(axis=0)) + 1) for p in pts]
    assert [s[2:] for s in seen if s[0] == 8] == sizes
    monkeypatch.setitem(sys.modules, "eos", None)
    assert run_eos_benchmark(model, eos_dir, shared_dir / "images") is None


def test_run_benchmark_keys_with_a_fake_eos(monkeypatch, model, eos_dir):
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(3.0, 1.0, []))
    out = run_benchmark(model, n=2, methods=["DLT-S-lambda", "A6-WP"], repeat=1, eos_dir=eos_dir, jobs=(1,),
                        fit_many_faces=9)
    d = out["methods"]["DLT-S-lambda"]
    assert out["proposed_ms_median"] == d["cpu_ms_median"]
    assert out["proposed_wall_ms_median"] == d["wall_ms_median"]
    assert out["reference_ms_median"] == out["methods"]["A6-WP"]["cpu_ms_median"]
    fixed = out["proposed_fixed_contour"]
    assert out["proposed_fixed_contour_ms_median"] == fixed["cpu_ms_median"] > 0 and fixed["mse_px2_mean"] > 0
    assert 0 < out["pose_ms_median"] < out["fit_and_pose_ms_median"] == d["cpu_ms_median"]  # a fit makes its pose
    assert set(out["fit_many_faces_per_s"]) == set(out["fit_many_startup_s"]) == {"1"}
    assert out["fit_many_faces"] == 10  # the 2 faces repeated to at least 9
    assert out["fit_many_faces_per_s"]["1"] > 0 and out["fit_many_startup_s"]["1"] > 0
    assert out["fit_many_cpu_ms_per_face"]["1"] > 0.1  # the worker's CPU time is counted
    assert out["eos_ms_median"] >= 2.9 and out["eos_no_contour_ms_median"] >= 0.9 and out["eos_faces"] == 2
    assert out["eos_ms_p90"] >= out["eos_ms_median"] and out["eos_wall_ms_median"] >= 2.9
    assert out["eos_ratio"] == pytest.approx(out["eos_ms_median"] / out["proposed_ms_median"])
    assert out["eos_no_contour_ratio"] == pytest.approx(out["eos_no_contour_ms_median"] / fixed["cpu_ms_median"])
    assert len(out["load_average"]) == 3
    if hasattr(os, "sched_getaffinity"):  # the single fits ran pinned to one CPU, restored afterwards
        assert out["pinned_cpu"] in os.sched_getaffinity(0)
    monkeypatch.setitem(sys.modules, "eos", None)
    out = run_benchmark(model, n=1, methods=["A6-WP"], eos_dir=eos_dir, jobs=())
    from candidefit import __version__

    assert list(out)[:2] == ["candidefit_version", "model_fingerprint"]  # what made it, first, as evaluate's JSON
    assert (out["candidefit_version"], out["model_fingerprint"]) == (__version__, model.fingerprint)
    assert out["eos_ms_median"] is None and out["eos_no_contour_ms_median"] is None
    assert out["eos_ratio"] is None and out["eos_no_contour_ratio"] is None
    assert out["fit_many_faces_per_s"] == {} and out["fit_many_startup_s"] == {} and out["fit_many_faces"] == 0
    assert "proposed_ms_median" not in out and "proposed_fixed_contour" not in out
    assert out["pose_ms_median"] is None and out["fit_and_pose_ms_median"] is None


def test_eos_itself_on_three_faces(model, shared_dir):
    """The installed eos-py (the ``eos`` extra) on 3 bench faces beside candidefit: every eos
    figure finite, its contour search slower than its fit without it, the ratios of the medians."""
    pytest.importorskip("eos", reason="eos-py is not installed (pip install candidefit[eos])")
    eos_dir = shared_dir / "eos-sfm"
    if not all((eos_dir / name).is_file() for name in EOS_FILES):
        pytest.skip(f"the Surrey Face Model files are not in {eos_dir}")
    out = run_benchmark(model, n=3, methods=["DLT-S-lambda"], repeat=1, eos_dir=eos_dir, jobs=())
    keys = [k for k in out if k.startswith("eos_") and k.endswith(("_median", "_p90", "_ratio"))]
    assert len(keys) == 10 and all(np.isfinite(out[k]) and out[k] > 0 for k in keys), {k: out[k] for k in keys}
    assert out["eos_faces"] == 3
    assert out["eos_ms_median"] > out["eos_no_contour_ms_median"]
    assert out["eos_ratio"] == pytest.approx(out["eos_ms_median"] / out["proposed_ms_median"])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs os.sched_setaffinity (Linux)")
def test_one_cpu_pins_to_one_cpu_of_the_allowed_ones_and_restores_them():
    from candidefit.evaluation.bench import one_cpu

    before = os.sched_getaffinity(0)
    with one_cpu() as cpu:
        assert cpu in before and os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(0) == before
    with pytest.raises(RuntimeError), one_cpu():
        raise RuntimeError
    assert os.sched_getaffinity(0) == before
