"""The fitting side of the cameras (candidefit.fit.camera_step): the start camera and the
camera checks of a fitted face; one entry per camera kind."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.fit.camera_step import degeneracy, initial_camera
from candidefit.geometry.cameras import (
    CAMERAS,
    PinholeCamera,
    ProjectiveCamera,
    WeakPerspectiveCamera,
    reprojection_rmse,
)
from test_cameras import CAMERA_IDS, FRONTAL_RVEC, cameras, exact_points, head_points


def test_every_camera_kind_has_its_fitting_side():
    """initial_camera, degeneracy and the head pose dispatch on these three classes (the pinhole camera
    is its own pose): a new camera kind must be added there."""
    assert set(CAMERAS.values()) == {WeakPerspectiveCamera, PinholeCamera, ProjectiveCamera}


@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_initial_camera_passes_each_kind_only_its_options(cam):
    X, x = exact_points(cam, 30)
    pp = getattr(cam, "principal_point", None)
    est = initial_camera(cam.kind, X, x, focal_length=getattr(cam, "focal_length", None), principal_point=pp,
                         image_size=(640, 480))
    assert type(est) is type(cam) and reprojection_rmse(est, X, x) < 1e-6
    if cam.kind == "pinhole":
        assert est.focal_range is None  # a known focal length has no range
        free = initial_camera("pinhole", X, x, image_size=(640, 480))
        assert free.estimate_focal and free.focal_range == (64.0, 19200.0)  # focal_bounds: [0.1, 30] x 640








@pytest.mark.parametrize("cam", cameras(), ids=CAMERA_IDS)
def test_degeneracy_empty_for_good_camera(cam):
    assert degeneracy(cam, head_points(20)) == []


def test_degeneracy_flags_principal_plane_and_points_behind():
    X = head_points(20)
    pin = PinholeCamera(FRONTAL_RVEC, [0.0, 0.0, 0.1], 900.0, [319.5, 239.5])
    n_behind = int(np.count_nonzero(pin.depth(X) <= 0))
    assert 0 < n_behind < 20
    msgs = degeneracy(pin, X)
    assert msgs == [f"{n_behind} of 20 fitted model points are at or behind the camera"]
    # all behind: still flagged for the pinhole camera
    back = PinholeCamera(FRONTAL_RVEC, [0.0, 0.0, -5.0], 900.0, [319.5, 239.5])
    assert degeneracy(back, X) == ["20 of 20 fitted model points are at or behind the camera"]
    # the projective camera: only a principal plane through the points counts (P ~ -P)
    cut = ProjectiveCamera(pin.matrix)
    (msg,) = degeneracy(cut, X)
    assert "principal plane cuts through the face" in msg
    assert msg.split(": ")[1].startswith(f"{min(n_behind, 20 - n_behind)} of 20")
    assert degeneracy(ProjectiveCamera(back.matrix), X) == []
    assert degeneracy(ProjectiveCamera(-back.matrix), X) == []


def test_degeneracy_flags_focal_length_at_bound():
    X = head_points(20)
    cam = PinholeCamera(FRONTAL_RVEC, [0.0, 0.0, 8.0], 1800.0, [0, 0], estimate_focal=True,
                        focal_range=(450.0, 1800.0))
    (msg,) = degeneracy(cam, X)
    assert msg.startswith("the estimated focal length 1800 px reached the plausible range's bound [450, 1800]")
    inside = cam.stepped([0, 0, 0, 0, 0, 0, -100.0])
    assert degeneracy(inside, X) == []
    # a known focal length has no bound to reach
    known = PinholeCamera(FRONTAL_RVEC, [0.0, 0.0, 8.0], 1800.0, [0, 0], focal_range=(450.0, 1800.0))
    assert degeneracy(known, X) == []
