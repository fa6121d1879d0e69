"""Tests of candidefit.evaluation.consistency: the model's left/right structure, the ICC, the rig and mirror
measures, and the fast head pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from candidefit.evaluation.consistency import (
    FitParams,
    _swap_sides,
    identity_consistency,
    intraclass_correlation,
    mirror_consistency,
    mirror_parameters,
    mirror_unit_pairs,
    rig_consistency,
    side_key,
    vertex_mirror_map,
)

MUCT = Path(__file__).resolve().parents[1].parent / "shared" / "muct" / "muct68.csv"


# ------------------------------------------------------------------------------------------
# Left/right structure of the model
# ------------------------------------------------------------------------------------------

def test_vertex_mirror_map(model):
    m = vertex_mirror_map(model)
    assert np.all(m >= 0) and np.array_equal(m[m], np.arange(model.n_vertices))
    np.testing.assert_allclose(model.vertices[m], model.vertices * [-1, 1, 1], atol=1e-9)
    # the closed lips: upper and lower inner-lip vertices coincide; the neighbours decide
    assert (m[81], m[83], m[87], m[40]) == (82, 84, 87, 40)
    assert (m[53], m[56], m[62], m[10]) == (20, 23, 29, 10)


def test_mirror_unit_pairs_mirror_the_deformation(model):
    """Mirroring the parameters mirrors the deformed mesh: v(p')[m(i)] = F·v(p)[i]."""
    mir = mirror_unit_pairs(model)
    m = vertex_mirror_map(model)
    rng = np.random.default_rng(3)
    s = rng.uniform(-1, 1, model.n_shape_units)
    a = rng.uniform(-1, 1, model.n_animation_units) * 0.3
    v = model.deform(s, a)
    s2, a2 = mirror_parameters(s, a, mir)
    v2 = model.deform(s2, a2)
    np.testing.assert_allclose(v2[m], v * [-1, 1, 1], atol=1e-6)
    # 21 left/right pairs of animation units, named alike with l/r swapped
    assert len(mir.animation_pairs) == 21 and mir.shape_pairs == ()
    for a_name, b_name in mir.animation_pairs:
        assert _swap_sides(side_key(a_name)) == side_key(b_name), (a_name, b_name)
    names = model.animation_unit_names
    neg = {names[j] for j, x in enumerate(mir.animation_sign) if x < 0}
    assert {"FAP15 shift_jaw", "FAP64 bend_nose"} <= neg
    assert [model.shape_unit_names[j] for j, x in enumerate(mir.shape_sign) if x < 0] == ["Eyes vertical difference"]
    # twice mirrored = unchanged
    s3, a3 = mirror_parameters(s2, a2, mir)
    np.testing.assert_allclose(s3, s)
    np.testing.assert_allclose(a3, a)


def test_swap_sides():
    assert _swap_sides("FAP31 raise_l_i_eyebrow") == "FAP31 raise_r_i_eyebrow"
    assert _swap_sides("raise_b_lip_lm") == "raise_b_lip_rm"  # left-middle <-> right-middle
    assert side_key("FAP 6 stretch_l_cornerlip") == "stretch_l_cornerlip"
    assert _swap_sides("Lip stretcher (AU20)") == "Lip stretcher (AU20)"
    assert _swap_sides("Outer brow raiser left") == "Outer brow raiser right"


# ------------------------------------------------------------------------------------------
# ICC
# ------------------------------------------------------------------------------------------

def test_icc_balanced_example_by_hand():
    # 3 subjects x 2 faces: means 1, 2, 6; within deviations ±0.5
    x = [0.5, 1.5, 1.5, 2.5, 5.5, 6.5]
    g = [0, 0, 1, 1, 2, 2]
    icc, ratio = intraclass_correlation(x, g)
    # MSW = 6*0.25/3 = 0.5; MSB = 2*((1-3)^2+(2-3)^2+(6-3)^2)/2 = 14; n0 = 2
    var_b = (14 - 0.5) / 2
    assert icc == pytest.approx(var_b / (var_b + 0.5))
    assert ratio == pytest.approx(np.sqrt(0.5 / var_b))


def test_icc_limits():
    rng = np.random.default_rng(0)
    g = np.repeat(np.arange(50), 4)
    same = np.repeat(rng.normal(size=50), 4)  # no within-subject spread
    assert intraclass_correlation(same, g)[0] == pytest.approx(1.0)
    noise = rng.normal(size=200)  # no subject effect
    assert intraclass_correlation(noise, g)[0] < 0.15
    mixed = same + 0.5 * rng.normal(size=200)  # σ_b = 1, σ_w = 0.5: ICC 0.8
    assert intraclass_correlation(mixed, g)[0] == pytest.approx(0.8, abs=0.1)
    assert intraclass_correlation([1.0, 2.0], [0, 0]) == (None, None)  # one subject
    assert intraclass_correlation([1.0, np.nan, 2.0, 3.0], [0, 0, 1, 1])[0] is None  # subject 0 once


def _row(variant="V", subject=0, session="q", camera="a", mirrored=False, yaw=0.0, pitch=0.0, roll=0.0,
         shape=None, animation=None, model=None):
    ks, ka = (14, 65) if model is None else (model.n_shape_units, model.n_animation_units)
    return FitParams(variant, subject, session, camera, mirrored, yaw, pitch, roll,
                     tuple(np.zeros(ks) if shape is None else shape),
                     tuple(np.zeros(ka) if animation is None else animation))


def test_identity_consistency_mirrored_shape_mirrored_back(model):
    mir = mirror_unit_pairs(model)
    rng = np.random.default_rng(1)
    rows = []
    for subj in range(6):
        s = rng.normal(size=model.n_shape_units)
        rows.append(_row(subject=subj, shape=s, model=model))
        rows.append(_row(subject=subj, mirrored=True, shape=mirror_parameters(s, np.zeros(65), mir)[0], model=model))
    out = identity_consistency(rows, model.shape_unit_names, mir)
    assert out["subjects"] == 6 and len(out["units"]) == 14
    assert out["icc_mean"] == pytest.approx(1.0)
    # without mirroring back, "Eyes vertical difference" changes sign within each subject
    raw = identity_consistency(rows, model.shape_unit_names)
    assert raw["units"]["Eyes vertical difference"]["icc"] < 0.5


def test_rig_consistency():
    rows = []
    for subj, (yb, pb) in enumerate([(20.0, 1.0), (22.0, 3.0), (24.0, 2.0)]):
        a0 = float(subj)
        rows += [_row(subject=subj, camera="a", yaw=a0, pitch=a0),
                 _row(subject=subj, camera="b", yaw=a0 + yb, pitch=a0 + pb),
                 _row(subject=subj, camera="b", mirrored=True, yaw=99.0)]  # mirrored: not counted
    out = rig_consistency(rows)
    p = out["pairs"]["a-b"]
    assert p["shots"] == 3 and p["yaw_diff_mean_deg"] == pytest.approx(22.0)
    assert p["yaw_diff_sd_deg"] == pytest.approx(2.0) and p["pitch_diff_sd_deg"] == pytest.approx(1.0)
    assert out["yaw_sd_deg"] == pytest.approx(2.0)


def test_mirror_consistency(model):
    mir = mirror_unit_pairs(model)
    a = np.zeros(65)
    a[model.animation_unit_index("FAP31")] = 0.5  # left inner brow up -> the mirror raises the right
    am = mirror_parameters(np.zeros(14), a, mir)[1]
    assert am[model.animation_unit_index("FAP32")] == 0.5
    rows = [_row(yaw=10.0, roll=3.0, pitch=5.0, animation=a),
            _row(mirrored=True, yaw=-10.5, roll=-3.0, pitch=5.0, animation=am),
            _row(camera="b", yaw=30.0), _row(camera="b", mirrored=True, yaw=-28.0)]
    out = mirror_consistency(rows, mir)
    assert out["faces"] == 2
    assert out["yaw_deg_median"] == pytest.approx(1.25)  # |10 - 10.5| and |30 - 28|
    assert out["roll_deg_median"] == 0.0 and out["pitch_deg_median"] == 0.0
    assert out["animation_rms_median"] == 0.0


# ------------------------------------------------------------------------------------------
# A record's head pose
# ------------------------------------------------------------------------------------------

def test_a_records_head_pose_is_the_fits_pose(model):
    if not MUCT.is_file():
        pytest.skip(f"MUCT landmarks {MUCT} not found")
    from candidefit.evaluation.muct_data import read_muct, select_faces
    from candidefit.evaluation.protocol import _params_of
    from candidefit.fit.fitting import fit_landmarks
    from candidefit.fit.schemes import muct68

    faces = select_faces(read_muct(MUCT).faces, "all", 6)  # cameras a-c, with mirrors
    s = muct68()
    for f in faces:
        for method in ("DLT-S-lambda", "A6-WP"):
            r = fit_landmarks(f.landmarks, f.scheme(s), model, image_size=f.image_size, method=method)
            ref = r.pose.to_dict()
            got = _params_of(r)
            np.testing.assert_allclose([got[k] for k in ("yaw", "pitch", "roll")],
                                       (ref["yaw"], ref["pitch"], ref["roll"]), atol=0.02)
