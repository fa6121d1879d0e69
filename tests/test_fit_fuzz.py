"""Property test of the fit API: whatever it is given, fit_landmarks returns a FitResult or raises
InputError/FitError, never another exception and never a RuntimeWarning on the terminal; a
result is never non-finite and converged, and its warnings are all of the documented codes.

Inputs: the annotated face of image_0010 moved, scaled (10^-250 to 10^8), rotated, mirrored or
replaced by random, duplicated or collinear points; NaN/inf injected; every dtype; wrong shapes;
options drawn from their valid and invalid ranges.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from candidefit.errors import FitError, InputError
from candidefit.fit.checks import WARNING_CODES
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import METHODS
from candidefit.fit.prior import PRIORS
from candidefit.fit.result import FitResult
from candidefit.io.landmarks import read_landmarks

FUZZ = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

VALID_DTYPES = [np.float64] * 6 + [np.float32, np.float16, np.int16, np.int32, np.int64, np.uint16]
BAD_DTYPES = [np.int8, np.uint8, bool, complex, object, str]
BAD_NUMBERS = [float("nan"), float("inf"), -1.0, 1e308, "x", None, True, complex(1, 1)]

#: (valid values, invalid values) of every option
OPTIONS = {
    "method": (st.sampled_from(list(METHODS) + ["dlt-s-λ"]), st.sampled_from(["nope", 3, None])),
    "lambda_t": (st.floats(0, 1e6), st.sampled_from(BAD_NUMBERS)),
    "lambda_c": (st.floats(0.05, 1.0), st.sampled_from(BAD_NUMBERS + [0.0, 1.5])),
    "camera": (st.sampled_from([None, "projective", "pinhole", "weak"]), st.sampled_from(["fisheye", 1])),
    "contour": (st.sampled_from(["fixed", "exclude", "dynamic"]), st.sampled_from(["slide", None])),
    "focal_length": (st.one_of(st.none(), st.floats(1.0, 1e7)), st.sampled_from(BAD_NUMBERS + [0.0])),
    "max_iterations": (st.integers(1, 4), st.sampled_from([0, -3, 2.5, "5"])),
    "tol": (st.floats(0.0, 0.5), st.sampled_from(BAD_NUMBERS + [2.0])),
    "scale_invariant": (st.booleans(), st.sampled_from(["no", None])),
    "prior": (st.sampled_from(sorted(PRIORS)), st.sampled_from(["smooth", 1])),
    "principal_point": (st.one_of(st.none(), st.tuples(st.floats(0, 640), st.floats(0, 480))),
                        st.sampled_from([(1.0,), "xy", (float("nan"), 1.0), 0])),
    "unknown_option": (st.nothing(), st.just(1)),
}
BAD_SIZES = [(0, 10), (np.nan, 5), "big", (640,), (1.5, 2.0)]


@pytest.fixture(scope="module")
def face(shared_dir):
    return read_landmarks(shared_dir / "images" / "image_0010.pts")


@st.composite
def landmarks_and_options(draw, face):
    """(landmarks, options, image_size): valid with probability ~1/2, else one aspect is bad."""
    bad = draw(st.sampled_from([None] * 5 + ["dtype", "shape", "values", "image_size", "option"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["face"] * 6 + ["random", "duplicates", "collinear", "one_point"]))
    if kind == "face":
        f = face - face.mean(axis=0)
        a = np.deg2rad(draw(st.floats(-180, 180)))
        f = f @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        if draw(st.booleans()):
            f[:, 0] = -f[:, 0]
        exponent = draw(st.one_of(st.floats(-2, 2), st.floats(-2, 2), st.floats(-250, 8)))
        f = f * 10.0 ** exponent + draw(st.sampled_from([0.0, 640.0, 640.0, 1e4, 1e6, 6e9, -1e5]))
        f = f + rng.normal(0, draw(st.sampled_from([0.0, 1.0, 20.0])), f.shape)
    elif kind == "random":
        f = rng.uniform(0, 10.0 ** draw(st.floats(-3, 7)), (68, 2))
    elif kind == "duplicates":
        n_distinct = draw(st.integers(1, 8))  # every point one of a few
        f = rng.uniform(0, 500, (n_distinct, 2))[rng.integers(0, n_distinct, 68)]
    elif kind == "collinear":
        t = rng.uniform(-100, 100, 68)
        f = np.column_stack([t, 0.5 * t + 3]) + rng.normal(0, draw(st.sampled_from([0.0, 1e-9, 1e-3, 1.0])), (68, 2))
    else:
        f = np.zeros((68, 2))
        f[draw(st.integers(0, 67))] = 1e5
    if bad == "values":  # NaN / inf / huge entries
        for _ in range(draw(st.integers(1, 3))):
            f[rng.integers(0, 68), rng.integers(0, 2)] = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e300]))
    if bad == "shape":
        shape = draw(st.sampled_from(["short", "flat", "3col", "empty", "3d"]))
        f = {"short": lambda: f[:draw(st.integers(0, 67))], "flat": f.ravel, "empty": lambda: np.zeros((0, 2)),
             "3col": lambda: np.column_stack([f, f[:, :1]]), "3d": lambda: f[None]}[shape]()
    dtype = draw(st.sampled_from(BAD_DTYPES if bad == "dtype" else VALID_DTYPES))
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arr = f.astype(dtype) if dtype is not bool else f > np.nanmean(f)
    opts = {k: draw(valid) for k, (valid, _) in OPTIONS.items()
            if k != "unknown_option" and draw(st.integers(0, 3)) == 0}
    opts.setdefault("max_iterations", draw(OPTIONS["max_iterations"][0]))  # keep every fit fast
    if bad == "option":
        k = draw(st.sampled_from(sorted(OPTIONS)))
        opts[k] = draw(OPTIONS[k][1])
    size = draw(st.sampled_from(BAD_SIZES) if bad == "image_size" else st.sampled_from([None, (1280, 1024), (64, 48)]))
    return arr, opts, size


@pytest.mark.slow
@FUZZ
@given(data=st.data())
def test_fit_landmarks_returns_a_result_or_a_library_error(model, face, data):
    f, opts, size = data.draw(landmarks_and_options(face))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            r = fit_landmarks(f, "ibug68", model, image_size=size, **opts)
        except (InputError, FitError) as exc:
            event(f"{type(exc).__name__}: {getattr(exc, 'param', None) or str(exc)[:60]}")
            assert str(exc) and "\n" not in str(exc)
            if isinstance(exc, InputError) and exc.param is not None:
                assert exc.param in ("landmarks", "image_size", "model", "initial", "fixed_shape") or \
                    exc.param in opts or exc.param == "unknown_option"
            r = None
        if r is not None:
            assert isinstance(r, FitResult)
            assert not (r.diagnostics.converged and not r.finite)
            codes = [w.code for w in r.warnings]  # the head-pose checks included
            event("result: " + (",".join(sorted(set(codes))) or "no warning"))
            assert set(codes) <= set(WARNING_CODES)
            assert r.finite == ("non_finite" not in codes)
            json.dumps(r.to_dict(), allow_nan=False)
            if r.pose is not None:
                assert np.all(np.isfinite(r.pose.to_camera(r.mesh.v_hat)))
            else:
                assert "no_head_pose" in codes
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
