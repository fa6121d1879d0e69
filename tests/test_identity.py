"""Model and scheme identity: ``fingerprint`` (SHA-256 of what the fit uses), ``==`` and ``hash``
from it; ``load_model`` reads the file every call (no hidden cache)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from candidefit.fit.schemes import LandmarkScheme, get_scheme, ibug49, ibug68, muct68
from candidefit.model.candide import fingerprint_of
from candidefit.model.lookup import load_model
from candidefit.model.wfm import read_wfm, write_wfm


def test_the_same_model_from_two_files_is_equal_and_hashes_equal(model, model_path, tmp_path):
    copy = read_wfm(write_wfm(model, tmp_path / "copy.wfm"))
    assert copy is not model and copy.path != model.path
    assert copy.fingerprint == model.fingerprint and len(model.fingerprint) == 64
    assert copy == model and hash(copy) == hash(model)
    assert len({model, copy, read_wfm(model_path)}) == 1
    assert {model: "shipped"}[copy] == "shipped"


@pytest.mark.parametrize("field", ["vertices", "triangles", "shape_units", "animation_units",
                                   "shape_unit_names", "animation_unit_names"])
def test_each_fingerprinted_part_changes_identity(model, field):
    value = getattr(model, field)
    if field == "triangles":
        changed = value.copy()
        changed[0] = changed[0][::-1]  # same vertices, other orientation
    elif field.endswith("names"):
        changed = (value[0] + " x",) + value[1:]
    else:
        changed = value.copy()
        changed.flat[7] += 1e-12  # one number, far below any tolerance
    other = dataclasses.replace(model, **{field: changed})
    assert other.fingerprint != model.fingerprint
    assert other != model and hash(other) != hash(model)


def test_path_defaults_and_comments_do_not_change_identity(model, tmp_path):
    other = dataclasses.replace(model, path=tmp_path / "elsewhere.wfm",
                                animation_parameters=np.full(model.n_animation_units, 0.5),
                                global_motion=np.eye(3), texture=("# texture",),
                                animation_unit_fap_units=(None,) * model.n_animation_units)
    assert other == model and hash(other) == hash(model)
    assert not other.equals(model)  # equals() compares every field


def test_negative_zero_and_shape_are_handled(model):
    flipped = dataclasses.replace(model, vertices=np.where(model.vertices == 0, -0.0, model.vertices))
    assert np.signbit(flipped.vertices).sum() > np.signbit(model.vertices).sum()
    assert flipped == model
    a = np.arange(6.0)
    assert fingerprint_of([a.reshape(2, 3)]) != fingerprint_of([a.reshape(3, 2)])
    assert fingerprint_of([a], [None]) != fingerprint_of([a], [()]) != fingerprint_of([a], [("",)])
    assert fingerprint_of([np.arange(3)]) == fingerprint_of([np.arange(3, dtype=np.int32)])
    assert model != "candide3" and model.__eq__(object()) is NotImplemented


def test_load_model_reads_the_file_every_call(model_path, tmp_path, model):
    a, b = load_model(model_path), load_model(model_path)
    assert a is not b and a == b == model
    p = write_wfm(model, tmp_path / "m.wfm")
    first = load_model(p)
    bigger = dataclasses.replace(model, vertices=model.vertices * 2.0)
    write_wfm(bigger, p)
    assert load_model(p) == bigger != first  # a changed file is seen at once


def test_scheme_identity_counts_the_name_and_every_pair():
    a, b = ibug68(), get_scheme("IBUG")
    assert a is not b and a == b and hash(a) == hash(b) and a.fingerprint == b.fingerprint
    assert len({ibug68(), ibug68(), ibug49(), muct68()}) == 3
    renamed = LandmarkScheme("mine", a.n_points, a.point_indices, a.vertex_indices, a.contour, a.point_names)
    assert renamed != a  # the name counts: results and messages call the scheme by it
    unnamed = LandmarkScheme(a.name, a.n_points, a.point_indices, a.vertex_indices, a.contour)
    assert unnamed != a
    moved = a.vertex_indices.copy()
    moved[3] += 1
    assert LandmarkScheme(a.name, a.n_points, a.point_indices, moved, a.contour, a.point_names) != a
    assert LandmarkScheme(a.name, a.n_points, a.point_indices, a.vertex_indices, ~a.contour,
                          a.point_names) != a
    assert a.restricted(np.ones(68, bool)) is a
    fewer = np.ones(68, bool)
    fewer[36] = False
    assert a.restricted(fewer) != a and len(a.restricted(fewer)) == len(a) - 1
    assert LandmarkScheme(a.name, a.n_points, a.point_indices.tolist(), a.vertex_indices.tolist(), a.contour.tolist(),
                          list(a.point_names)) == a  # rebuilt from plain lists
    assert a != "ibug68" and a.__eq__(3) is NotImplemented


def test_models_are_not_schemes(model):
    assert model != ibug68() and ibug68() != model
    # equal models hash alike (a copy finds the original's dict entry); the hash is the fingerprint's
    twin = copy.deepcopy(model)
    assert twin is not model and hash(twin) == hash(model) and {model: 1}[twin] == 1
    assert hash(model) == int(model.fingerprint[:16], 16) != hash(ibug68())


def test_no_model_found_names_the_argument_and_the_cli_names_its_flag(monkeypatch, tmp_path):
    from candidefit.cli.common import cli_message
    from candidefit.errors import InputError
    from candidefit.model import lookup

    monkeypatch.delenv(lookup.MODEL_ENV_VAR, raising=False)
    monkeypatch.setattr(lookup, "user_model_path", lambda: tmp_path / "user" / "candide3.wfm")
    monkeypatch.setattr(lookup, "_repo_shared_path", lambda: tmp_path / "shared" / "candide3.wfm")
    with pytest.raises(InputError) as info:
        load_model()
    assert info.value.param == "path" and "--" not in str(info.value)
    assert "path not given and no CANDIDE-3 model found" in str(info.value)
    cli = cli_message(info.value)
    assert "--model not given and no CANDIDE-3 model found" in cli
    assert str(tmp_path / "user" / "candide3.wfm") in cli and "'candidefit model install PATH'" in cli
