"""Fits of the bench faces match a digest recorded on main (first before the Python path of a fit
was made leaner, issue 11, commit fa2bbbe; re-recorded when the projective camera's steps moved to
the landmarks' normalised frame, Camera.step_basis, and for A-WP, A6-WP and WP-S when the
weak-perspective camera's did): every method, both contour modes, 5 faces.

The digest holds, per fit, the iterations, ``converged``, ``e_flip``, the warning codes, ``mse``,
the prior's value, the camera's parameters and the parameters ``[s; a]`` (13 significant digits).
The counts and codes must be equal; the numbers agree within 1e-9 relative (to the largest
magnitude of each array) -- except the parameters of ``DLT``: without prior and subsets the shape
is a nearly flat direction of Eq. 10, where a change in the last digit of the start camera moves it
by ~1e-8 relative (its camera and error move by less than 1e-11), so they get 1e-6. A recorded
rotation vector (the first 3 of a weak-perspective or pinhole camera's 6 or 7 parameters) is
compared normalised to ``|r| <= π``, as a result's camera now holds it (issue 25; the digest was
recorded before). The plausibility warnings of issue 25 (``mesh_folded``, ``extreme_units``,
``outlier_landmark``) came after the digest: they are left out of the comparison of the codes, and
``mesh_folded`` is checked against ``e_flip``.

Re-record (on the commit the digest is to describe): ``python tests/test_fit_digest.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

PATH = Path(__file__).parent / "fit_digest.json"
N_FACES = 5
CONTOURS = ("dynamic", "fixed")
#: relative tolerance of the parameters per method (default 1e-9), see the module docstring
PARAMETER_RTOL = {"DLT": 1e-6}


def _digits(values) -> list[float]:
    """``values`` rounded to 13 significant digits (the digest's precision)."""
    return [float(f"{v:.13g}") for v in np.asarray(values, dtype=float).ravel()]


def _fits(model, faces, method: str, contour: str) -> list[dict]:
    from candidefit.evaluation.bench import IMAGE_SIZE
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.options import Experiment

    # the paper's procedure, every estimable unit (the digest predates the tied units of issue 22)
    fitter = Fitter(model, "ibug68", method=method, contour=contour, experiment=Experiment(untied_units=True))
    out = []
    for x in faces:
        r = fitter.fit(x, image_size=IMAGE_SIZE)
        d = r.diagnostics
        out.append({"iterations": d.iterations, "converged": bool(d.converged), "e_flip": int(d.e_flip),
                    "warnings": [w.code for w in r.warnings], "mse": d.mse_px2, "prior": d.prior,
                    "camera": _digits(r.camera.params),
                    "parameters": _digits(np.r_[r.parameters.s, r.parameters.a])})
    return out


def _record() -> dict:
    from candidefit.evaluation.bench import benchmark_faces
    from candidefit.fit.options import METHODS
    from candidefit.model.lookup import load_model

    model = load_model()
    _, faces = benchmark_faces(model, n=N_FACES)
    return {f"{m}/{c}": _fits(model, faces, m, c) for m in METHODS for c in CONTOURS}


def _recorded_camera(params: list[float]) -> np.ndarray:
    """A recorded camera's parameters, a rotation vector normalised (``|r| <= π``)."""
    from candidefit.geometry.rotations import normalized_rotvec

    p = np.array(params, dtype=float)
    if len(p) in (6, 7):  # weak perspective or pinhole: [rvec, ...]
        p[:3] = normalized_rotvec(p[:3])
    return p


#: the warning codes added after the digest was recorded (issue 25)
NEW_CODES = {"mesh_folded", "extreme_units", "outlier_landmark"}


def _rel(got, want) -> float:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape
    return float(np.max(np.abs(got - want), initial=0.0) / max(np.max(np.abs(want), initial=0.0), 1e-300))


DIGEST = json.loads(PATH.read_text()) if PATH.exists() else {}  # missing: test_the_digest_covers_every_fit fails


def test_the_digest_covers_every_fit():
    """The digest file is there and holds every method in both contour modes (without it, or with
    fewer cases, the comparison below would have nothing to compare)."""
    from candidefit.fit.options import METHODS

    assert PATH.is_file(), f"{PATH} is missing: re-record it (see the module docstring)"
    assert sorted(DIGEST) == sorted(f"{m}/{c}" for m in METHODS for c in CONTOURS)
    assert all(len(fits) == N_FACES for fits in DIGEST.values())


@pytest.mark.parametrize("case", sorted(DIGEST))
def test_fits_match_the_recorded_digest(model, case):
    from candidefit.evaluation.bench import benchmark_faces

    method, contour = case.split("/")
    _, faces = benchmark_faces(model, n=N_FACES)
    got = _fits(model, faces, method, contour)
    for g, w in zip(got, DIGEST[case], strict=True):
        same = ("iterations", "converged", "e_flip")
        assert [g[k] for k in same] == [w[k] for k in same]
        assert [c for c in g["warnings"] if c not in NEW_CODES] == [c for c in w["warnings"] if c not in NEW_CODES]
        assert ("mesh_folded" in g["warnings"]) == (g["e_flip"] > 0)
        for key in ("mse", "prior"):
            assert _rel(g[key], w[key]) <= 1e-9, key
        assert _rel(g["camera"], _recorded_camera(w["camera"])) <= 1e-9, "camera"
        assert _rel(g["parameters"], w["parameters"]) <= PARAMETER_RTOL.get(method, 1e-9)


if __name__ == "__main__":  # re-record
    PATH.write_text(json.dumps(_record()) + "\n")
    sys.exit(0)
