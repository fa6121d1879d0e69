"""The benchmark's statistics and its eos code path (a fake ``eos`` module that burns a known CPU time)."""

from __future__ import annotations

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
    """Burn ``ms`` milliseconds of CPU time of this process."""
    end = time.process_time() + ms / 1000.0
    while time.process_time() < end:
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


def test_run_benchmark_keys_with_a_fake_eos(monkeypatch, model, eos_dir):
    monkeypatch.setitem(sys.modules, "eos", _fake_eos(3.0, 1.0, []))
    out = run_benchmark(model, n=2, methods=["DLT-S-lambda", "A6-WP"], repeat=1, eos_dir=eos_dir, jobs=(1,))
    d = out["methods"]["DLT-S-lambda"]
    assert out["proposed_ms_median"] == d["cpu_ms_median"] == d["ms_median"]
    assert out["proposed_wall_ms_median"] == d["wall_ms_median"]
    assert out["reference_ms_median"] == out["methods"]["A6-WP"]["cpu_ms_median"]
    assert set(out["fit_many_faces_per_s"]) == {"1"} and out["fit_many_faces_per_s"]["1"] > 0
    assert out["eos_ms_median"] >= 2.9 and out["eos_no_contour_ms_median"] >= 0.9 and out["eos_faces"] == 2
    monkeypatch.setitem(sys.modules, "eos", None)
    out = run_benchmark(model, n=1, methods=["A6-WP"], eos_dir=eos_dir, jobs=())
    assert out["eos_ms_median"] is None and out["eos_no_contour_ms_median"] is None
    assert out["fit_many_faces_per_s"] == {} and "proposed_ms_median" not in out
