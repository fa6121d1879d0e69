"""A bad argument of a public function raises one InputError naming it (``param``) or its file
(``path``), not a TypeError or AttributeError from deep inside (the README's promise; new-user
trial of 2026-12-24)."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.fit.schemes import get_scheme
from candidefit.io.landmarks import read_landmarks
from candidefit.model.candide import deform
from candidefit.model.lookup import load_model
from candidefit.model.wfm import write_wfm
from candidefit.photo.tracking import track_video


@pytest.fixture(scope="module")
def model():
    return load_model()


CASES = {
    "get_scheme(model=5)": (lambda m, tmp: get_scheme("ibug68", 5), "model must be a CandideModel, got int", "model"),
    "get_scheme(model=str)": (lambda m, tmp: get_scheme("ibug68", "x.wfm"), "model must be a CandideModel, got str",
                              "model"),
    "load_model(5)": (lambda m, tmp: load_model(5), "path must be a file path, got 5", "path"),
    "read_landmarks(5)": (lambda m, tmp: read_landmarks(5), "path must be a file path, got 5", "path"),
    "read_landmarks(n_points=-1)": (lambda m, tmp: read_landmarks(tmp / "a.csv", n_points=-1),
                                    "n_points must be a whole number >= 1, got -1", "n_points"),
    "deform(s=3 values)": (lambda m, tmp: deform(m, np.zeros(3)), "s must have shape (14,) or (B, 14), got (3,)", "s"),
    "deform(a=3 values)": (lambda m, tmp: deform(m, None, np.zeros(3)), "a must have shape (65,) or (B, 65), got (3,)",
                           "a"),
    "track_video(track=dict)": (lambda m, tmp: track_video(tmp / "v.mp4", None, tmp / "out", model=m,
                                                           track={"max_frames": 5}),
                                "track must be a TrackOptions, e.g. TrackOptions(max_frames=5), got dict", "track"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_argument_is_an_input_error_naming_it(case, model, tmp_path):
    call, message, param = CASES[case]
    (tmp_path / "a.csv").write_text("x,y\n1,2\n")
    with pytest.raises(InputError) as info:
        call(model, tmp_path)
    assert (str(info.value), info.value.param) == (message, param)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]  # nothing written


def test_write_wfm_onto_a_folder_names_it_and_leaves_nothing(model, tmp_path):
    with pytest.raises(InputError) as info:
        write_wfm(model, tmp_path)
    assert str(info.value) == f"{tmp_path}: cannot write: Is a directory" and info.value.path == str(tmp_path)
    assert list(tmp_path.iterdir()) == []  # no temporary file left
