"""The DLT start without SVDs: the certified inverse-iteration null vector against NumPy's SVD
(geometry/kernels.py: dlt_null_vector, dlt_denormalised) and the minors' rank test of a 3 x 4
camera against ``np.linalg.matrix_rank`` (geometry/cameras.py: has_full_rank)."""

from __future__ import annotations

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.geometry import kernels as GK
from candidefit.geometry.cameras import ProjectiveCamera, has_full_rank
from candidefit.geometry.estimation import _DLT_GAP, estimate_projective_dlt


def _camera(rng) -> np.ndarray:
    K = np.array([[rng.uniform(300, 2000), 0, rng.uniform(200, 400)], [0, rng.uniform(300, 2000), 240], [0, 0, 1]])
    a = rng.normal(size=3) * 0.4
    ca, sa = np.cos(a), np.sin(a)
    Rx = np.array([[1, 0, 0], [0, ca[0], -sa[0]], [0, sa[0], ca[0]]])
    Ry = np.array([[ca[1], 0, sa[1]], [0, 1, 0], [-sa[1], 0, ca[1]]])
    Rz = np.array([[ca[2], -sa[2], 0], [sa[2], ca[2], 0], [0, 0, 1]])
    t = np.array([rng.normal(), rng.normal(), rng.uniform(4, 40)])
    return K @ np.column_stack([Rx @ Ry @ Rz, t])


def _views(rng, n=50, noise=0.5, flat=1.0):
    """A camera, n 3D points (z spread ``flat``) and their noisy projections."""
    P = _camera(rng)
    X = rng.normal(size=(n, 3)) * [1.0, 1.2, flat]
    q = np.c_[X, np.ones(n)] @ P.T
    return P, X, q[:, :2] / q[:, 2:] + rng.normal(0, noise, (n, 2))


def _svd_dlt(X, x):
    """The normalised DLT as it was: NumPy's SVD, ``np.linalg.solve`` and ``det`` (H&Z Algorithm 7.1)."""
    A, U, T = GK.dlt_system(X, x, np.ones(len(X)), False)
    P = np.linalg.solve(T, np.linalg.svd(A)[2][-1].reshape(3, 4) @ U)
    P /= np.linalg.norm(P[2, :3]) * np.sign(np.linalg.det(P[:, :3]))
    return P


def test_the_null_vector_is_the_svds_where_certified():
    """On 40 random views (noisy, 6 to 80 points) the certified inverse iteration gives the SVD's
    unit null vector within 1e-11 (up to its sign), and the camera within 1e-11 relative."""
    rng = np.random.default_rng(3)
    certified = 0
    for k in range(40):
        _, X, x = _views(rng, n=[6, 8, 20, 50, 80][k % 5], noise=[0.0, 0.3, 2.0, 10.0][k % 4])
        A, _, _ = GK.dlt_system(X, x, np.ones(len(X)), False)
        p, ok = GK.dlt_null_vector(A, _DLT_GAP)
        if not ok:
            continue
        certified += 1
        v = np.linalg.svd(A)[2][-1]
        assert abs(np.linalg.norm(p) - 1.0) < 1e-14
        assert np.abs(p * np.sign(p @ v) - v).max() < 1e-11
        want = _svd_dlt(X, x)
        got = estimate_projective_dlt(X, x)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.abs(want).max())
    assert certified >= 36  # general views are certified (6-point ones may not be)


def test_a_small_gap_is_not_certified_and_the_svd_decides():
    """Nearly coplanar points (a second near-null direction): no certificate, and the DLT is the
    SVD's; exactly coplanar ones keep raising the degeneracy error."""
    rng = np.random.default_rng(5)
    _, X, x = _views(rng, n=40, noise=0.0, flat=1e-5)
    A, _, _ = GK.dlt_system(X, x, np.ones(len(X)), False)
    s = np.linalg.svd(A, compute_uv=False)
    assert (s[-2] / s[0]) ** 2 < _DLT_GAP  # the case the certificate must reject
    assert not GK.dlt_null_vector(A, _DLT_GAP)[1]
    want = _svd_dlt(X, x)
    np.testing.assert_allclose(estimate_projective_dlt(X, x, validate=False), want, rtol=0,
                               atol=1e-12 * np.abs(want).max())
    Xp = X.copy()
    Xp[:, 2] = 0.0
    with pytest.raises(InputError, match="unique camera"):
        estimate_projective_dlt(Xp, x, validate=False)


def test_no_certificate_without_a_null_vector_gap():
    """A system whose two smallest singular values are equal is never certified; a zero or
    non-finite one neither."""
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.normal(size=(30, 12)))
    W, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    s = np.r_[np.linspace(5, 1, 10), 1e-3, 1e-3]
    A = (Q * s) @ W.T
    assert not GK.dlt_null_vector(A, _DLT_GAP)[1]
    assert not GK.dlt_null_vector(np.zeros((30, 12)), _DLT_GAP)[1]
    assert not GK.dlt_null_vector(np.full((30, 12), np.nan), _DLT_GAP)[1]


def test_denormalised_undoes_the_normalisations():
    """``dlt_denormalised`` is T⁻¹ P̃ U scaled to ‖P[2, :3]‖ = 1 with det P[:, :3] > 0, for
    either sign of p; an affine-like P gets ‖P‖ = 1 and a positive mean depth."""
    rng = np.random.default_rng(8)
    _, X, x = _views(rng)
    A, U, T = GK.dlt_system(X, x, np.ones(len(X)), False)
    p = np.linalg.svd(A)[2][-1]
    want = _svd_dlt(X, x)
    for sign in (1.0, -1.0):
        np.testing.assert_allclose(GK.dlt_denormalised(sign * p, U, T, X), want, rtol=0,
                                   atol=1e-13 * np.abs(want).max())
    affine = np.r_[rng.normal(size=8), 0.0, 0.0, 0.0, -1.0]  # P̃[2] = [0, 0, 0, -1]
    P = GK.dlt_denormalised(affine, U, T, X)
    ref = np.linalg.solve(T, affine.reshape(3, 4) @ U)
    ref /= np.linalg.norm(ref)
    np.testing.assert_allclose(P, ref if np.mean(np.c_[X, np.ones(len(X))] @ ref[2]) > 0 else -ref, atol=1e-14)


def test_rank_from_the_minors_agrees_with_matrix_rank():
    """``has_full_rank`` against ``matrix_rank`` on random cameras at scales 1e-150 to 1e150,
    exact rank-2 and rank-1 ones, and ones with σ₃/σ₁ from 1e-2 to 1e-18."""
    rng = np.random.default_rng(4)
    cases = []
    for scale in (1e-150, 1e-8, 1.0, 1e3, 1e150):
        cases += [scale * rng.normal(size=(3, 4)) for _ in range(20)]
        cases += [scale * _camera(rng) for _ in range(5)]
    for _ in range(20):
        B = rng.normal(size=(3, 4))
        cases.append(np.vstack([B[:2], rng.normal() * B[0] + rng.normal() * B[1]]))  # rank 2
        cases.append(np.outer(rng.normal(size=3), rng.normal(size=4)))  # rank 1
    for ratio in (1e-2, 1e-6, 1e-9, 1e-12, 1e-15, 1e-16, 3e-16, 1e-18):
        for _ in range(5):
            Uo, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            Vo, _ = np.linalg.qr(rng.normal(size=(4, 3)))
            cases.append((Uo * [1.0, 0.5, ratio]) @ Vo.T)
    cases += [np.zeros((3, 4)), np.eye(3, 4)]
    full = [has_full_rank(P) for P in cases]
    assert full == [bool(np.linalg.matrix_rank(P) == 3) for P in cases]
    assert 0 < sum(full) < len(full)
    with pytest.raises(InputError, match="rank 3"):
        ProjectiveCamera(np.outer([1.0, 2.0, 3.0], [1.0, 0.0, 2.0, 1.0]))
