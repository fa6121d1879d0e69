"""Tests of the synthetic ground-truth generator (candidefit.evaluation.synthetic)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.evaluation.synthetic import (
    SyntheticConfig,
    SyntheticGenerator,
    face_seeds,
    fold_free_limits,
    generate_faces,
    max_displacement,
    noise_floor,
)
from candidefit.fit.prior import e_flip
from candidefit.fit.schemes import get_scheme


@pytest.fixture(scope="module")
def scheme(model):
    return get_scheme("ibug68", model)


@pytest.fixture(scope="module")
def gen(model, scheme):
    """One generator of the default configuration (jaw="silhouette") for the tests that draw
    faces one at a time: a new generator would recompute the fold-free limits for each."""
    return SyntheticGenerator(model, scheme)


@pytest.fixture(scope="module")
def gen_vertices(model, scheme):
    """One generator of jaw="vertices" (else the default configuration)."""
    return SyntheticGenerator(model, scheme, SyntheticConfig(jaw="vertices"))


@pytest.fixture(scope="module")
def faces(model, scheme):
    return generate_faces(model, scheme, 20, seed=7)


def test_max_displacement_of_candide3(model):
    d_a = max_displacement(model.A, model.n_vertices)
    d_s = max_displacement(model.S, model.n_vertices)
    # FAP units move a vertex by 1 model unit per unit value (two diagonal ones by sqrt 2);
    # the AUVs and shape units by 0.03-0.28 and 0.05-0.2
    assert np.all((d_a[11:] >= 1.0 - 1e-9) & (d_a[11:] <= np.sqrt(2) + 1e-3))
    assert 0.03 <= d_a[:11].min() and d_a[:11].max() <= 0.28
    assert 0.05 - 1e-9 <= d_s.min() and d_s.max() <= 0.2 + 1e-9


def test_same_seed_same_faces_and_face_i_independent_of_batch(model, scheme):
    a = generate_faces(model, scheme, 3, seed=11)
    b = generate_faces(model, scheme, 5, seed=11)
    for fa, fb in zip(a, b, strict=False):  # the first 3 of b
        np.testing.assert_array_equal(fa.landmarks, fb.landmarks)
        np.testing.assert_array_equal(fa.v_true, fb.v_true)
    assert not np.allclose(a[0].shape, a[1].shape)
    c = generate_faces(model, scheme, 1, seed=12)
    assert not np.allclose(a[0].shape, c[0].shape)


def test_true_meshes_do_not_fold_and_respect_the_ranges(model, faces):
    cfg = SyntheticConfig()
    d_s = max_displacement(model.S, model.n_vertices)
    d_a = max_displacement(model.A, model.n_vertices)
    for f in faces:
        assert e_flip(f.v_true, model.vertices, model.triangles) == 0
        np.testing.assert_allclose(f.v_true, model.deform(f.shape, f.animation), atol=1e-12)
        assert np.all(np.abs(f.shape) * d_s <= cfg.shape_amplitude + 1e-12)
        assert np.all(np.abs(f.animation) * d_a <= cfg.animation_amplitude + 1e-12)
        assert len(f.active_units) == cfg.active_action_units
        assert set(np.flatnonzero(f.animation)) <= set(f.active_units)
        assert abs(f.yaw) <= 30 and abs(f.pitch) <= 20 and abs(f.roll) <= 15
        assert 9.0 <= f.camera.t[2] <= 11.0


def test_fold_free_limits_cap_the_fragile_units(model):
    lim = fold_free_limits(model, "shape", 0.1)
    assert lim.shape == (14, 2) and np.all((lim >= 0) & (lim <= 0.1))
    eyes_height = model.shape_unit_index("Eyes, height")
    assert lim[eyes_height].max() < 0.01  # this unit folds the eye triangles almost at once
    # each unit alone, at its limit, leaves the mesh unfolded
    d = max_displacement(model.S, model.n_vertices)
    for j in range(14):
        for col, sign in enumerate((1, -1)):
            s = np.zeros(14)
            s[j] = sign * lim[j, col] / d[j]
            assert e_flip(model.deform(s, None), model.vertices, model.triangles) == 0


def test_feature_points_are_projected_true_vertices(model, scheme, faces, gen_vertices):
    f = faces[0]
    idx = scheme.point_indices
    inner = ~scheme.contour  # the jaw points are on the silhouette (default), tested below
    np.testing.assert_allclose(f.clean_points[idx[inner]], f.camera.project(f.v_true[scheme.vertex_indices[inner]]))
    g = gen_vertices.face(123)
    np.testing.assert_allclose(g.clean_points[idx], g.camera.project(g.v_true[scheme.vertex_indices]))
    assert g.contour == "fixed" and f.contour == "dynamic"
    missing = np.setdiff1d(np.arange(scheme.n_points), idx)
    assert missing.size == 18 and np.all(np.isnan(f.landmarks[missing]))
    np.testing.assert_array_equal(f.landmarks_at(0.0)[idx], f.clean_points[idx])
    # faces about 200 px tall in a 640 x 480 image, inside it
    for g in faces:
        pts = g.clean_points[idx]
        assert 80 < np.ptp(pts[:, 1]) < 250
        assert pts.min() > 0 and pts[:, 0].max() < 640 and pts[:, 1].max() < 480


def test_noise_floor_is_two_sigma_squared(scheme, faces):
    for sigma in (0.0, 1.0, 3.0):
        floors = [noise_floor(f, scheme, f.landmarks_at(sigma)) for f in faces]
        # 20 faces x 50 points: the mean of chi2(2)·σ² has sd 2σ²/sqrt(1000) ≈ 0.063σ²
        assert abs(np.mean(floors) - 2 * sigma ** 2) <= 0.25 * sigma ** 2 + 1e-12


def test_all_scheme_has_every_used_vertex(model):
    sc = get_scheme("all", model)
    f = SyntheticGenerator(model, sc).face(3)
    assert f.landmarks.shape == (104, 2) and np.all(np.isfinite(f.landmarks))


@pytest.mark.parametrize("field,value", [("noise_px", -1.0), ("shape_amplitude", float("nan")),
                                         ("distance_range", (0.0, 5.0)), ("focal_length", 0.0),
                                         ("active_action_units", -2)])
def test_bad_ranges_refused(model, scheme, field, value):
    with pytest.raises(InputError, match=field.split("_")[0] if field != "noise_px" else "noise"):
        SyntheticGenerator(model, scheme, SyntheticConfig(**{field: value}))


def test_impossible_ranges_refused_not_looped_forever(model, scheme):
    cfg = SyntheticConfig(active_action_units=None, animation_amplitude=0.2, max_resample=2)
    with pytest.raises(InputError, match="fold-free"):
        SyntheticGenerator(model, scheme, cfg).face(0)


def _segment_distance(q, a, b):
    ab = b - a
    t = np.clip(np.sum((q - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0, 1)
    return np.linalg.norm(q - (a + t[:, None] * ab), axis=1)


def test_silhouette_jaw_points_lie_on_the_projected_outline_outside_their_vertices(model, scheme, gen,
                                                                                   gen_vertices):
    """jaw="silhouette": every contour point is on an edge of the projected outline (the fit's
    own dynamic-contour outline), no nearer the face centre than its vertex, and the same
    face's other points and parameters are those of jaw="vertices"."""
    from candidefit.fit.contour import projected_outline
    from candidefit.fit.options import FitOptions
    from candidefit.fit.setup import prepare

    setup = prepare(model, scheme, FitOptions(method="DLT", contour="dynamic"))
    moved = 0
    for seed in range(40):
        f, g = gen.face(seed), gen_vertices.face(seed)
        np.testing.assert_array_equal(f.shape, g.shape)
        np.testing.assert_array_equal(f.noise_pattern, g.noise_pattern)
        p = np.concatenate([f.shape, f.animation])
        idx, ov, E, allowed, x2 = projected_outline(setup, f.camera, p)
        pts = setup.point_indices[idx]
        centre = f.camera.project(f.v_true[model.used_vertices].mean(axis=0)[None])[0]
        for k, q in enumerate(f.clean_points[pts]):
            e = E[allowed[k]]
            assert _segment_distance(np.broadcast_to(q, (len(e), 2)), x2[e[:, 0]], x2[e[:, 1]]).min() < 1e-6
        r_sil = np.linalg.norm(f.clean_points[pts] - centre, axis=1)
        r_vtx = np.linalg.norm(g.clean_points[pts] - centre, axis=1)
        assert np.all(r_sil >= r_vtx - 1e-9)
        moved += int(np.sum(r_sil > r_vtx + 1e-6))
        inner = np.setdiff1d(scheme.point_indices, pts)
        np.testing.assert_array_equal(f.clean_points[inner], g.clean_points[inner])
    assert moved > 0  # some jaw points of turned faces leave their vertices


def test_silhouette_faces_fit_nearly_exactly_with_the_dynamic_contour(model, scheme, gen):
    from candidefit.fit.fitting import fit_landmarks

    for seed in (0, 1, 3):
        f = gen.face(seed)
        r = fit_landmarks(f.landmarks_at(0.0), scheme, model, image_size=f.image_size, method="DLT",
                          contour=f.contour, tol=1e-12, max_iterations=200)
        assert r.diagnostics.mse_px2 < 1e-2  # the true model has 0; the fixed vertices would not fit


def test_bad_jaw_mode_refused(model, scheme):
    with pytest.raises(InputError, match="jaw"):
        SyntheticGenerator(model, scheme, SyntheticConfig(jaw="chin"))


DIGEST = json.loads((Path(__file__).parent / "synthetic_digest.json").read_text())


def _weighted(x) -> float:
    """The digest of an array: ``sum(x.ravel() * (1 + (k % 7) / 7))``, NaN as 0."""
    x = np.nan_to_num(np.asarray(x, dtype=float).ravel(), nan=0.0)
    return float(np.sum(x * (1.0 + (np.arange(x.size) % 7) / 7.0)))


@pytest.mark.parametrize("case", sorted(DIGEST["cases"]))
def test_faces_match_the_recorded_digest(model, case):
    """The 50 faces of each case are those the generator drew before it was vectorised: the
    same redraws and active units, and parameters, true mesh, camera matrix, feature points,
    noise and pose within 1e-12 relative."""
    c = DIGEST["cases"][case]
    faces = generate_faces(model, get_scheme(c["scheme"], model), 50, seed=c["seed"],
                           config=SyntheticConfig(**c["config"]))
    assert len(faces) == len(c["faces"]) == 50
    for f, want in zip(faces, c["faces"], strict=True):
        assert [f.resamples, list(f.active_units)] == want[:2]
        got = [_weighted(f.shape), _weighted(f.animation), _weighted(f.v_true), _weighted(f.camera.matrix),
               _weighted(f.clean_points), _weighted(f.noise_pattern), f.yaw, f.pitch, f.roll]
        np.testing.assert_allclose(got, want[2:], rtol=1e-12, atol=1e-12)
    assert sum(f.resamples for f in faces) > 0  # the redraws of folded meshes are exercised


@pytest.mark.parametrize("jaw", ["silhouette", "vertices"])
def test_a_face_does_not_depend_on_its_batch(model, scheme, jaw):
    """Drawn one at a time (a generator's face, and a new generator's), in
    batches of 3 or all together, face i is the same, bit for bit."""
    cfg = SyntheticConfig(jaw=jaw)
    seeds = face_seeds(3, 8)
    together = generate_faces(model, scheme, 8, seed=3, config=cfg)
    gen = SyntheticGenerator(model, scheme, cfg)
    gen.chunk_size = 3
    chunked = gen.faces(seeds)
    for i, (f, g) in enumerate(zip(together, chunked, strict=True)):
        single = [gen.face(seeds[i], index=i)]
        if i in (0, 5):  # a new generator recomputes the set-up: two faces suffice
            single.append(SyntheticGenerator(model, scheme, cfg).face(seeds[i], index=i))
        for other in (g, *single):
            assert (other.index, other.resamples, other.active_units) == (i, f.resamples, f.active_units)
            assert (other.yaw, other.pitch, other.roll) == (f.yaw, f.pitch, f.roll)
            for name in ("shape", "animation", "v_true", "clean_points", "noise_pattern"):
                np.testing.assert_array_equal(getattr(other, name), getattr(f, name))
            np.testing.assert_array_equal(other.camera.matrix, f.camera.matrix)
    # a generator's own stream: the next face continues it
    rng = np.random.default_rng(99)
    first, second = gen.face(rng), gen.face(rng)
    assert not np.array_equal(first.shape, second.shape)
    rng = np.random.default_rng(99)
    np.testing.assert_array_equal(SyntheticGenerator(model, scheme, cfg).face(rng).shape, first.shape)


def test_the_fold_test_decides_as_e_flip(model):
    """SyntheticGenerator's fold test, e_flip of the batch of meshes at once, gives e_flip(v̂) == 0
    of each mesh, folded or not, a triangle collapsed to a segment too."""
    n = model.n_vertices
    rng = np.random.default_rng(5)
    basis = np.hstack([model.S, model.A])
    p = rng.normal(scale=0.05, size=(100, basis.shape[1])) * rng.uniform(0, 1, (100, 1)) ** 2
    meshes = model.vertices + (p @ basis.T).reshape(-1, n, 3)
    collapsed = model.vertices.copy()
    i0, i1, _ = model.triangles[10]
    collapsed[i1] = collapsed[i0]
    meshes = np.concatenate([meshes, collapsed[None], model.vertices[None]])
    want = np.array([e_flip(v, model.vertices, model.triangles) == 0 for v in meshes])
    assert 10 < want.sum() < len(meshes) - 10  # both kinds, plenty of each
    np.testing.assert_array_equal(np.asarray(e_flip(meshes, model.vertices, model.triangles)) == 0, want)
