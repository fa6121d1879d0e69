"""ProjectiveCamera.project/linearize take (N, 3) C-contiguous float64 arrays straight to the
compiled kernels; every other input (lists, other dtypes and layouts, batches) is converted first,
with the same results."""

from __future__ import annotations

import numpy as np

from candidefit.geometry.cameras import ProjectiveCamera
from candidefit.geometry.cameras.base import _plain_points


def test_plain_and_converted_points_project_alike():
    rng = np.random.default_rng(0)
    cam = ProjectiveCamera(np.array([[700.0, 5, 320, 40], [0, -690, 240, 20], [0.01, 0.02, 1, 9]]))
    X = rng.normal(size=(30, 3))
    assert _plain_points(X)
    x, Jx, Jp = cam.linearize(X)
    assert x.shape == (30, 2) and Jx.shape == (30, 2, 3) and Jp.shape == (30, 2, 12)
    np.testing.assert_array_equal(cam.project(X), x)
    for other in (X.tolist(), np.asfortranarray(X), X.astype(np.float32).astype(np.float64, order="F"),
                  np.repeat(X, 2, axis=0)[::2], np.c_[X, np.zeros(30)][:, :3]):
        assert not (isinstance(other, np.ndarray) and _plain_points(other))
        np.testing.assert_array_equal(cam.project(other), cam.project(np.ascontiguousarray(other, dtype=float)))
        for a, b in zip(cam.linearize(other), cam.linearize(np.ascontiguousarray(other, dtype=float)), strict=True):
            np.testing.assert_array_equal(a, b)
    batch = np.stack([X, 2 * X])  # (2, 30, 3): the general path, per batch member the same
    np.testing.assert_array_equal(cam.project(batch)[1], cam.project(2 * X))
    assert cam.linearize(batch)[2].shape == (2, 30, 2, 12)
    assert not _plain_points(X[:, :2]) and not _plain_points(X.astype(np.float32)) and not _plain_points(X[None])
