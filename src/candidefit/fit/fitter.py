"""The estimator of Eq. 10 as an object: a :class:`Fitter` validates its options and scheme and
precomputes the :class:`~candidefit.fit.setup.FitSetup` once, then fits any number of faces
(validate -> :class:`Problem` -> the method's procedure -> :class:`FitResult`).
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Generator, Iterable
from contextlib import closing, suppress
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from candidefit.errors import FitError, InputError
from candidefit.fit import checks
from candidefit.fit.options import COORDINATE_MAX_PX, Experiment, FitOptions, merge_options
from candidefit.fit.procedures import PROCEDURES, FitState, Problem
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import LandmarkScheme, count_hint, get_scheme
from candidefit.fit.setup import FitSetup, prepare
from candidefit.fit.ties import unit_ties
from candidefit.fit.uncertainty import normal_matrices, standard_errors
from candidefit.geometry.cameras import camera_class
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.util.words import counted

if TYPE_CHECKING:
    from candidefit.fit.person import PersonFit
    from candidefit.util.workers import WorkerPool

__all__ = ["Fitter", "Fitters", "effective_lambda"]

#: The feature points' RMS radius must be at least this many pixels, and at least
#: ``MIN_RELATIVE_SPREAD`` of their largest coordinate magnitude (measured: below, the
#: projective fit's error grows by more than a third).
MIN_RADIUS_PX = 1e-3
MIN_RELATIVE_SPREAD = 1e-6
#: RMS radius (pixels) of the feature points of the reference face that ``λ_t`` refers to
#: (a face of MUCT size, as in the paper); see :func:`effective_lambda`.
REFERENCE_RADIUS_PX = 50.0
#: The fold hinge's weights β of a folded fit's refits, in turn (:meth:`Fitter._unfold`; the first is
#: the hinge prior's default).
UNFOLD_HINGE_WEIGHTS = (100.0, 1000.0)
#: A refit is kept only if its landmark error (mean squared) is at most this times the folded fit's.
UNFOLD_MAX_MSE_RATIO = 2.5


def _real_array(value, name: str) -> np.ndarray:
    """``value`` as a float array (a copy) of floats or integers of 16 bits or more, else InputError naming ``name``."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nesting
        raise InputError(f"{name} must be a numeric array: {exc}", param=name) from None
    kind = a.dtype.kind
    if kind == "f" or (kind in "iu" and a.dtype.itemsize >= 2):
        return a.astype(float)
    byte = "8-bit integers (their values may have wrapped around; use int16 or wider, or floats)"
    what = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects",
            "i": byte, "u": byte}.get(kind, f"values of type {a.dtype}")
    raise InputError(f"{name} must be real numbers (floats or integers of 16 bits or more), got {what}", param=name)


def _check_landmarks(landmarks, scheme: LandmarkScheme) -> np.ndarray:
    """The landmarks as an (M, 2) float array; InputError (``param='landmarks'``) for a wrong
    type, shape or count, infinite values, or coordinates beyond ±COORDINATE_MAX_PX. NaN
    marks a missing point (:meth:`Fitter._for_points` leaves its pair out)."""
    f_all = _real_array(landmarks, "landmarks")
    if f_all.ndim != 2 or f_all.shape[1] != 2:
        raise InputError(f"landmarks must be an (M, 2) array, got shape {f_all.shape}", param="landmarks")
    if f_all.shape[0] != scheme.n_points:
        raise InputError(f"{f_all.shape[0]} landmarks given, but the scheme {scheme.name!r} has "
                         f"{scheme.n_points} points{count_hint(f_all.shape[0], scheme)}", param="landmarks")
    # the usual case: every given (non-NaN) coordinate finite and in range (fmax skips NaN)
    if f_all.size and float(np.fmax.reduce(np.abs(f_all), axis=None)) <= COORDINATE_MAX_PX:
        return f_all
    if np.any(np.isinf(f_all)):
        bad = np.flatnonzero(np.any(np.isinf(f_all), axis=1))
        raise InputError(f"landmark coordinates must be finite; point(s) {_some(bad)} are infinite",
                         param="landmarks")
    big = np.abs(np.nan_to_num(f_all)) > COORDINATE_MAX_PX
    if big.any():
        bad = np.flatnonzero(big.any(axis=1))
        raise InputError(f"landmark coordinates must lie within ±{COORDINATE_MAX_PX:g} px; point(s) "
                         f"{_some(bad)} reach {np.abs(np.nan_to_num(f_all)).max():.3g} px", param="landmarks")
    return f_all


def _fit_many_item(k: int, item) -> tuple:
    """Item ``k`` of :meth:`Fitter.fit_many` as ``(landmarks, image_size)``; InputError for a tuple
    of another length (a NumPy message otherwise: its tuple would be taken as the landmarks)."""
    if not isinstance(item, tuple):
        return item, None
    if len(item) != 2:
        raise InputError(f"input {k}: a tuple of {len(item)}; fit_many takes landmarks or (landmarks, image_size) "
                         "(a scheme is the Fitter's)", param="batch")
    return item


def _check_not_one_face(batch) -> None:
    """InputError when ``batch`` of :meth:`Fitter.fit_many` is one face: an (M, 2) array or list of
    points (its rows would be taken as faces), or a ``(landmarks, image_size)`` pair."""
    if isinstance(batch, np.ndarray) and batch.ndim == 2:
        raise InputError(f"batch must hold one landmark array per face, got one {batch.shape} array: pass "
                         "[landmarks] for one face", param="batch")
    if not isinstance(batch, (list, tuple)) or len(batch) < 2:
        return
    if all(_is_point(p) for p in batch):
        raise InputError(f"batch must hold one landmark array per face, got one face's {len(batch)} points: pass "
                         "[landmarks] for one face", param="batch")
    # (object arrays: a ragged face is the fit's to refuse, by its index, not numpy's to raise on here)
    if isinstance(batch, tuple) and len(batch) == 2 and _is_point(batch[1]) and \
            np.asarray(batch[0], dtype=object).ndim == 2:
        raise InputError("batch must hold one entry per face, got one (landmarks, image_size) pair: pass "
                         "[(landmarks, image_size)] for one face", param="batch")


def _is_point(p) -> bool:
    return isinstance(p, (list, tuple)) and len(p) == 2 and all(isinstance(v, (int, float, np.number)) for v in p)


def _some(indices: np.ndarray, most: int = 10) -> str:
    """``[0, 1, 2]``, or the first ``most`` and how many more: ``[0, …, 9] and 58 more``."""
    shown = indices.tolist()[:most]
    return f"{shown}" + (f" and {len(indices) - most} more" if len(indices) > most else "")


def _check_spread(f: np.ndarray, indices: np.ndarray) -> float:
    """The RMS radius of the used feature points f (n, 2); InputError (``param='landmarks'``) when
    they are too close together for their precision or (nearly) on one line, naming the point
    (``indices``: their scheme indices) when one alone spoils the spread."""
    centred = checks.centred_points(f)
    rho = checks.rms_radius(f, centred)
    need = max(MIN_RADIUS_PX, MIN_RELATIVE_SPREAD * float(np.abs(f).max()))
    if not rho >= need:
        raise InputError(f"the feature points span only {rho:.3g} px (RMS radius about their centroid); "
                         f"at least {need:.3g} px is needed for coordinates up to {np.abs(f).max():.3g} px "
                         "(are they pixels, and distinct points?)", param="landmarks")
    c = centred / rho
    # the usual case first: the 2x2 scatter's eigenvalues are the squared singular values; its
    # rounding error (~1e-16 of the largest) cannot move a ratio this far above 1e-6 to below it
    (sxx, sxy), (_, syy) = c.T @ c
    half_gap = math.hypot(0.5 * (sxx - syy), sxy)
    lo, hi = 0.5 * (sxx + syy) - half_gap, 0.5 * (sxx + syy) + half_gap
    if hi > 0 and lo > 1e-6 * hi:  # sv[1] / sv[0] > 1e-3
        return rho
    sv = np.linalg.svd(c, compute_uv=False)
    if sv[1] <= 1e-6 * sv[0]:
        # one far-off point makes the rest look like a line: name it
        d = np.linalg.norm(f - np.median(f, axis=0), axis=1)
        k = int(np.argmax(d))
        rest = np.delete(f, k, axis=0)
        sv_rest = np.linalg.svd(rest - rest.mean(axis=0), compute_uv=False)
        if sv_rest[1] > 1e-6 * sv_rest[0]:
            raise InputError(f"landmark {int(indices[k])} at ({f[k, 0]:.4g}, {f[k, 1]:.4g}) lies {d[k]:.3g} px "
                             f"from the others, whose spread is {sv_rest[0] / math.sqrt(len(rest)):.3g} px; "
                             "the points are degenerate (the second singular value of the "
                             f"centred points is {sv[1] / sv[0]:.1e} of the first)", param="landmarks")
        raise InputError("the feature points lie on one line (the second singular value of "
                         f"the centred points is {sv[1] / sv[0]:.1e} of the first, limit 1e-6); no camera can "
                         "be estimated", param="landmarks")
    return rho


def _check_image_size(image_size) -> tuple[int, int] | None:
    """``image_size`` as two positive whole numbers (width, height), or InputError."""
    if image_size is None:
        return None
    if type(image_size) is tuple and len(image_size) == 2 and all(
            type(v) is int and 1 <= v <= COORDINATE_MAX_PX for v in image_size):
        return image_size  # the usual case: two whole numbers in range (Python ints, not bools)
    try:
        bools = any(isinstance(v, (bool, np.bool_)) for v in image_size)
    except TypeError:  # not a sequence
        bools = True
    a = _real_array(image_size, "image_size")
    if bools or a.shape != (2,) or not np.all(np.isfinite(a)) or np.any(a != np.round(a)) or np.any(a < 1) \
            or np.any(a > COORDINATE_MAX_PX):
        raise InputError(f"image_size must be two whole numbers (width, height) in [1, {COORDINATE_MAX_PX:g}] "
                         f"pixels, got {image_size!r}", param="image_size")
    return int(a[0]), int(a[1])


class InitialPoint(Protocol):
    """What a warm start (``initial``) needs: a previous fit's parameters and camera — a
    :class:`FitResult`, or e.g. the tracker's damped :class:`~candidefit.photo.warmstart.WarmStart`."""

    @property
    def parameters(self) -> Any: ...  # with ``s`` and ``a`` (a FitParameters)
    @property
    def camera(self) -> Any: ...


def _check_initial(initial, model: CandideModel) -> None:
    """A warm start must be a finite FitResult of this model's parameter count (or any object
    with ``parameters.s``, ``parameters.a`` and ``camera``, the camera None or a finite camera)."""
    if initial is None:
        return
    if not (hasattr(initial, "camera") and all(hasattr(getattr(initial, "parameters", None), a) for a in "sa")):
        raise InputError(f"initial must be a FitResult (a previous fit), got {type(initial).__name__}",
                         param="initial")
    shape, anim = _real_array(initial.parameters.s, "initial"), _real_array(initial.parameters.a, "initial")
    if shape.shape != (model.n_shape_units,) or anim.shape != (model.n_animation_units,):
        raise InputError(f"initial has {shape.size} shape and {anim.size} animation parameters; the model has "
                         f"{model.n_shape_units} and {model.n_animation_units}", param="initial")
    matrix = getattr(initial.camera, "matrix", None)  # a camera of another kind is not used
    cam_ok = matrix is None or bool(np.all(np.isfinite(np.asarray(matrix, dtype=float))))
    if not (np.all(np.isfinite(shape)) and np.all(np.isfinite(anim)) and cam_ok
            and getattr(initial, "finite", True)):
        raise InputError("initial contains NaN or infinite values (a failed fit cannot be a warm start)",
                         param="initial")


def effective_lambda(f: np.ndarray, lambda_t: float, scale_invariant: bool = True) -> float:
    """The prior weight used for feature points ``f`` (M, 2): ``λ_t·(ρ/ρ_ref)²`` (ρ their RMS radius,
    ``ρ_ref`` = :data:`REFERENCE_RADIUS_PX`), so that one ``λ_t`` means one trade-off at any face size.

    >>> import numpy as np
    >>> effective_lambda(np.array([[0.0, 0.0], [100.0, 0.0]]), 10.0)  # ρ = 50 px: λ_t itself
    10.0
    """
    if not scale_invariant:
        return float(lambda_t)
    c = checks.centred_points(f)
    rho2 = float(np.add.reduce(np.add.reduce(c * c, axis=1))) / len(f)
    return float(lambda_t) * rho2 / REFERENCE_RADIUS_PX ** 2


def _action_preference_mask(model: CandideModel, experiment: Experiment) -> np.ndarray:
    """The parameters ``[s, a]`` the experiment's action preference penalises (``lambda_a_units``;
    None: every FAP unit); InputError naming ``lambda_a_units`` for an id the model lacks."""
    ids = model.animation_unit_ids
    units = experiment.lambda_a_units
    if units is None:
        units = tuple(u for u in ids if u.startswith("FAP"))
    unknown = [u for u in units if u not in ids]
    if unknown:
        raise InputError(f"lambda_a_units: {', '.join(unknown)} not an action unit of the model",
                         param="lambda_a_units")
    mask = np.zeros(model.n_shape_units + len(ids), dtype=bool)
    mask[[model.n_shape_units + ids.index(u) for u in units]] = True
    return mask


#: How many precomputations :func:`shared_precomputation` keeps (the most recently used).
SETUP_CACHE_SIZE = 8


@functools.lru_cache(maxsize=SETUP_CACHE_SIZE)
def shared_precomputation(model: CandideModel, scheme: LandmarkScheme, options: FitOptions,
                          fix_shape: bool, tied: bool = True) -> FitSetup:
    """The :class:`~candidefit.fit.setup.FitSetup` of :func:`~candidefit.fit.setup.prepare`, cached
    by content for the :data:`SETUP_CACHE_SIZE` most recently used arguments; ``tied``: the units
    the scheme cannot tell apart held at 0 (:mod:`candidefit.fit.ties`).
    """
    excluded = tuple(unit_ties(model, scheme).tied) if tied else ()
    return prepare(model, scheme, options, fix_shape=fix_shape, excluded_a=excluded)


@functools.lru_cache(maxsize=1)
def _thread_controller(n_modules: int):
    """threadpoolctl's controller of this process's BLAS libraries, made again when ``n_modules``
    (``len(sys.modules)``) changed."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


class Fitter:
    """Fits CANDIDE-3 to 2D feature points with one method and one set of options (Eq. 10), the setup
    computed once (shared with equal Fitters: :func:`shared_precomputation`). ``model``, ``scheme``,
    ``options`` and the option ``**overrides`` as :func:`candidefit.fit.fitting.fit_landmarks` takes
    them; ``experiment``: research settings of the evaluation's studies (not user options).
    InputError for a bad model, scheme or option (``param`` names it).
    """

    def __init__(self, model: CandideModel | None = None, scheme: str | LandmarkScheme = "ibug68",
                 options: FitOptions | None = None, *, experiment: Experiment | None = None, **overrides):
        model = given_model(model)
        self.model = model
        self.scheme = get_scheme(scheme, model)
        self.options = merge_options(options, overrides)
        self.kind = self.options.camera_kind
        self.experiment = (experiment or Experiment()).validated()
        self._preferred_against = _action_preference_mask(model, self.experiment)
        self._setups: dict[bool, FitSetup] = {}
        setup = self.setup()
        self.method = setup.method
        self.term = setup.prior.term(self.options.prior, hinge_weight=self.experiment.hinge_weight)
        self._pool: WorkerPool | None = None  # fit_many's workers, held between calls (start_workers)
        self._hinges: list = []  # the prior terms of :meth:`_unfold`, made at their first use
        self._restricted: dict[bytes, Fitter] = {}  # :meth:`_for_points`'s Fitters by the points given, LRU order

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_pool"], state["_restricted"] = None, {}  # the workers are this process's
        return state

    def _one_blas_thread(self):
        """A context holding BLAS to one thread during a fit, setting back the caller's setting."""
        return _thread_controller(len(sys.modules)).limit(limits=1)

    def setup(self, fixed_shape: bool = False) -> FitSetup:
        """The precomputed setup of the fits with the shape estimated (or held: ``fixed_shape``),
        made at its first use."""
        setup = self._setups.get(fixed_shape)
        if setup is None:
            setup = self._setups[fixed_shape] = shared_precomputation(self.model, self.scheme, self.options,
                                                                      fixed_shape, not self.experiment.untied_units)
        return setup

    # ------------------------------------------------------------------------------------------
    def fit(self, landmarks, image_size: tuple[int, int] | None = None, initial: InitialPoint | None = None,
            fixed_shape=None) -> FitResult:
        """Fit one face (Eq. 10 with the Fitter's method); arguments, result and errors as
        :func:`candidefit.fit.fitting.fit_landmarks`.
        """
        t_start = time.perf_counter()
        fitter = self._for_points(landmarks)
        problem = fitter._problem(landmarks, image_size, initial, fixed_shape)
        with self._one_blas_thread():
            outcome = fitter._solve(problem, t_start)
        return problem.setup.result(problem.f, outcome)

    def _for_points(self, landmarks) -> Fitter:
        """This Fitter, or where paired points of ``landmarks`` are NaN (missing) the Fitter of its
        scheme restricted to the given ones (:meth:`LandmarkScheme.restricted`, made once per set);
        InputError when too few remain for the camera."""
        try:
            a = landmarks if isinstance(landmarks, np.ndarray) else np.asarray(landmarks)
        except (TypeError, ValueError):  # not an array: _check_landmarks says so
            return self
        ok = a.dtype.kind == "f" and a.shape == (self.scheme.n_points, 2)
        given = np.asarray(~np.isnan(a).any(axis=1)) if ok else None
        if given is None or given[self.scheme.point_indices].all():
            return self
        if (fitter := self._restricted.pop(key := given.tobytes(), None)) is None:
            scheme, need = self.scheme.restricted(given), camera_class(self.kind).min_points
            n, of = scheme.point_indices.size, self.scheme.point_indices.size
            missing = (f"only {n} of the scheme's {of} points with model vertices are given "
                       f"(the other {of - n} NaN: missing)")
            if n < need:
                raise InputError(f"{missing}; the {self.kind} camera needs at least {need}", param="landmarks")
            fitter = Fitter(self.model, scheme, self.options, experiment=self.experiment)
            if camera_class(self.kind).needs_3d_points and not fitter.setup().spans_3d:  # the points' fault
                raise InputError(f"{missing}; the model vertices of the {n} feature points lie on one plane; the "
                                 f"{self.kind} camera cannot be estimated from them", param="landmarks")
            if len(self._restricted) >= SETUP_CACHE_SIZE:  # the least recently used goes
                del self._restricted[next(iter(self._restricted))]
        self._restricted[key] = fitter  # (again) the most recently used
        return fitter

    def start_workers(self, jobs: int) -> WorkerPool:
        """Start ``jobs`` worker processes held for :meth:`fit_many` until :meth:`close` (a context
        manager: ``with fitter.start_workers(2): ...``); each is warmed up with one fit of the mean
        face. InputError for a bad ``jobs``, CandidefitError when a worker dies or does not start;
        ``jobs`` above the usable CPUs is capped to them with a UserWarning.
        """
        from candidefit.util.workers import WorkerPool, capped_jobs

        jobs = capped_jobs(jobs)
        self.close()
        _warm_up(self)
        self._pool = WorkerPool(jobs, state=self, warm_up=_warm_up, what="a fit_many")
        return self._pool

    def close(self) -> None:
        """Stop the workers of :meth:`start_workers`, if any (and wait for them to exit)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.close()

    def __enter__(self) -> Fitter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def fit_person(self, items: Iterable) -> PersonFit:
        """Fit several images of one person with one shared shape, a pose and expression per
        image (Eq. 10 summed over the images; :func:`candidefit.fit.person.fit_person`).

        ``items``: :class:`~candidefit.fit.person.PersonView` objects, ``(landmarks,
        image_size[, scheme])`` tuples or landmark arrays. A view that cannot be fitted is left
        out of the shared shape with a warning naming it; one view gives its ``fit``.
        """
        from candidefit.fit.person import fit_person

        return fit_person(self, items)

    def fit_many(self, batch: Iterable, jobs: int | None = None) -> list[FitResult]:
        """Fit many faces (landmark arrays, or ``(landmarks, image_size)`` tuples) in the held workers
        (:meth:`start_workers`), else ``jobs`` started for this call (1 or None: this process).

        Returns ``[fit(x) for x in batch]`` (but ``time_s``) for any ``jobs`` (capped to the usable
        CPUs with a UserWarning); raises, once every input is fitted, the first failed input's
        InputError or FitError (``input K: ...``, K its 0-based index; the held workers stay), or
        CandidefitError when a worker died (the held workers are then closed).
        """
        from candidefit.util.workers import WorkerPool, capped_jobs

        _check_not_one_face(batch)
        jobs = None if jobs is None else capped_jobs(jobs)
        self._pool = self._pool if self._pool is None or self._pool.running else None  # closed (context, error)
        pool = self._pool if self._pool is not None and jobs in (None, self._pool.jobs) else None
        items = [_fit_many_item(k, item) for k, item in enumerate(batch)]
        if pool is not None:
            return self._collect(items, pool.map_chunks(_fit_one, items))
        n_jobs = jobs or 1
        if n_jobs > 1 and len(items) > 1:  # workers for this call only
            with WorkerPool(min(n_jobs, len(items)), state=self, what="a fit_many") as temporary:
                return self._collect(items, temporary.map_chunks(_fit_one, items))
        with self._one_blas_thread():
            return self._collect(items, ((i, [_fit_one(self, item)]) for i, item in enumerate(items)))

    def _collect(self, items: list, parts: Generator) -> list[FitResult]:
        """The results of fit_many's ``items`` in input order from ``parts``, ``(start, [outcomes])``
        in any order (:func:`_fit_one`); the first failed input's error raised once all are in."""
        results: list = [None] * len(items)
        bad: dict[int, InputError | FitError] = {}
        with closing(parts) as chunks:  # stopped early (Ctrl-C): the workers are terminated
            for start, outcomes in chunks:
                for i, outcome in enumerate(outcomes, start=start):
                    if isinstance(outcome, (InputError, FitError)):
                        bad[i] = outcome
                        continue
                    # the feature points as the worker took them (its input was valid, so no checks again)
                    setup = self._for_points(items[i][0]).setup()
                    f = _real_array(items[i][0], "landmarks")[setup.point_indices]
                    results[i] = setup.result(f, outcome)
        if bad:
            k, more = min(bad), f" (and {counted(len(bad) - 1, 'more failed input')})" if len(bad) > 1 else ""
            exc = bad[k]
            if isinstance(exc, InputError):
                raise InputError(f"input {k}: {exc.message}{more}", exc.path, exc.line, exc.param)
            raise FitError(f"input {k}: {exc}{more}")
        return results

    # the skeleton ---------------------------------------------------------------------------
    def _problem(self, landmarks, image_size, initial, fixed_shape) -> Problem:
        """Validate one fit's input and prepare its :class:`Problem` (``self``: the Fitter of the points
        given, :meth:`_for_points`, so that every paired point is finite)."""
        model, options = self.model, self.options
        image_size = _check_image_size(image_size)
        f_all = _check_landmarks(landmarks, self.scheme)
        _check_initial(initial, model)
        if fixed_shape is not None:
            fixed_shape = _real_array(fixed_shape, "fixed_shape")
            if fixed_shape.shape != (model.n_shape_units,) or not np.all(np.isfinite(fixed_shape)):
                raise InputError(f"fixed_shape must be {model.n_shape_units} finite numbers", param="fixed_shape")
        setup, kind = self.setup(fixed_shape is not None), self.kind
        f, n, camera = f_all[setup.point_indices], setup.point_indices.size, camera_class(kind)
        if n < camera.min_points:
            raise InputError(f"{n} feature points with model vertices; the {kind} camera needs at least "
                             f"{camera.min_points}", param="landmarks")
        rho = _check_spread(f, setup.point_indices)
        if camera.needs_3d_points and not setup.spans_3d:
            raise InputError(f"the model vertices of the {n} feature points lie on one plane; the {kind} camera "
                             "cannot be estimated from them", param="scheme")
        # the start: zeros, the warm start's parameters (and camera, when of this kind), a fixed shape
        p0 = np.zeros(setup.basis.shape[2])
        camera0 = None
        if initial is not None:
            p0[:setup.n_shape] = initial.parameters.s
            p0[setup.n_shape:] = initial.parameters.a
            p0[~setup.free_mask] = 0.0
            if getattr(initial.camera, "kind", None) == self.kind:
                camera0 = initial.camera
        if fixed_shape is not None:
            p0[:setup.n_shape] = fixed_shape
        # the prior's and ridges' weights scaled to the face: every given (finite) feature point
        lam = lam_s = lam_a = 0.0
        if self.method.prior:
            given = f_all if np.isfinite(f_all).all() else f_all[np.isfinite(f_all).all(axis=1)]
            lam, lam_s, lam_a = (effective_lambda(given, w, options.scale_invariant) if w else 0.0
                                 for w in (options.lambda_t, self.experiment.lambda_s, self.experiment.lambda_a))
        return Problem(setup, f, options, self.kind, image_size, p0, camera0, lam, self.term, lam_s,
                             self.experiment.lambda_floor, rho, lam_a, self._preferred_against)

    def _solve(self, problem: Problem, t_start: float, checked: bool = True, normal: bool = False) -> FitState:
        """Run the procedure on a prepared problem and measure its solution (BLAS threads as the
        caller set them); ``checked=False``: without standard errors and plausibility checks (a fit
        whose result is not made); ``normal``: keep their normal equations (``FitState.normal``)."""
        numeric: list[str] = []
        se = matrices = None
        with checks.numeric_warnings(numeric):
            state = _measured(problem, self._run(problem))
            if state.e_flip > 0 and problem.lambda_t > 0 and self.options.prior == "normals":
                state = self._unfold(problem, state)
            if checked:  # the standard errors count a held shape (tracking, fit_person's refits) as estimated
                held = not np.any(problem.setup.free < problem.setup.n_shape)
                with_shape = replace(problem, setup=self.setup()) if held else problem
                matrices = normal_matrices(with_shape, state)
                se = standard_errors(with_shape, matrices, self.model.shape_unit_ids + self.model.animation_unit_ids)
        warns, converged = checks.fit_checks(state, problem.f, state.projected, state.mse, problem.image_size,
                                             numeric, rho=problem.rho, contour=problem.setup.contour,
                                             focal_length=self.options.focal_length)
        if checked and not any(w.code == "non_finite" for w in warns):
            warns += checks.plausibility_checks(problem.setup, state.p, state.e_flip, problem.f, problem.rho)
        return replace(state, converged=converged, warnings=tuple(warns), image_size=problem.image_size,
                       time_s=time.perf_counter() - t_start, standard_errors=se, normal=matrices if normal else None)

    def _unfold(self, problem: Problem, state: FitState) -> FitState:
        """A fit of Eq. 10 that ended folded, refitted with an estimated camera (a warm-started fit
        first from its warm start with the fold hinge of each weight of :data:`UNFOLD_HINGE_WEIGHTS`,
        then from the neutral expression by Eq. 9 alone; every fit then from the neutral expression
        with the hinge) until a refit is fold-free; the refit with the fewest folds is kept if it has
        fewer than the fit and a landmark error at most :data:`UNFOLD_MAX_MSE_RATIO` times the fit's
        (docs/research/estimator.md, "Folds")."""
        p0 = problem.p0.copy()
        p0[problem.setup.n_shape:] = 0.0
        warm = problem.camera0 is not None or bool(np.any(p0 != problem.p0))
        if not self._hinges:
            self._hinges = [problem.setup.prior.term("normals-hinge", hinge_weight=w) for w in UNFOLD_HINGE_WEIGHTS]
        best, iterations = state, state.iterations
        starts = ([(problem.p0, h) for h in self._hinges] + [(p0, problem.term)] if warm else []) + [
            (p0, h) for h in self._hinges]
        for start, term in starts:
            again = replace(problem, p0=start, camera0=None, term=term)
            refit = _measured(again, self._run(again))
            iterations += refit.iterations
            if refit.e_flip < best.e_flip and refit.mse <= UNFOLD_MAX_MSE_RATIO * state.mse:
                best = refit
            if best.e_flip == 0:
                break
        return replace(best, iterations=iterations)  # the refit's costs

    def _run(self, problem: Problem) -> FitState:
        """The method's procedure (the tests replace it to inject failures)."""
        return PROCEDURES[self.method.procedure](problem)


class Fitters:
    """The Fitters of one model (default: :func:`candidefit.model.lookup.load_model`) for many
    (scheme, options) pairs, each made at its first use and kept; ``experiment``: the research
    settings of those that name none."""

    def __init__(self, model: CandideModel | None = None, experiment: Experiment | None = None):
        self.model = given_model(model)
        self.experiment = experiment
        self._fitters: dict[tuple, Fitter] = {}

    def get(self, scheme: str | LandmarkScheme = "ibug68", options: FitOptions | None = None, *,
            experiment: Experiment | None = None, **overrides) -> Fitter:
        """The Fitter of ``scheme``, ``options`` with ``overrides`` and ``experiment`` (see :class:`Fitter`)."""
        scheme = get_scheme(scheme, self.model)
        opts = merge_options(options, overrides)
        experiment = experiment if experiment is not None else self.experiment
        key = (scheme, opts, experiment)  # a scheme hashes and compares by its content (its fingerprint)
        fitter = self._fitters.get(key)
        if fitter is None:
            fitter = self._fitters[key] = Fitter(self.model, scheme, opts, experiment=experiment)
        return fitter

    def fit_landmarks(self, landmarks, scheme: str | LandmarkScheme = "ibug68", model: CandideModel | None = None,
                      options: FitOptions | None = None, image_size: tuple[int, int] | None = None,
                      initial: InitialPoint | None = None, fixed_shape=None, experiment: Experiment | None = None,
                      **kwargs) -> FitResult:
        """:func:`candidefit.fit.fitting.fit_landmarks` through these Fitters; InputError also when
        ``model`` is given and not this object's model."""
        if model is not None and model is not self.model:
            raise InputError("model must be the model these Fitters were made for", param="model")
        fitter = self.get(scheme, options, experiment=experiment, **kwargs)
        return fitter.fit(landmarks, image_size=image_size, initial=initial, fixed_shape=fixed_shape)


def _measured(pb: Problem, state: FitState) -> FitState:
    """A procedure's ``state`` with its projected landmarks ``state.camera.project(state.model_points)``
    (every method), ``mse`` their mean squared distance to the feature points, ``g(T̂)`` (Eq. 9) and
    the fold counts."""
    proj = state.camera.project(state.model_points)
    d = proj - pb.f
    mse = float(np.add.reduce(np.add.reduce(d * d, axis=1))) / len(d)  # np.mean(np.sum(..)), the same digits
    g, flips, flips_w = pb.setup.prior.measures(state.p) if np.isfinite(state.p).all() else (math.nan, 0, math.nan)
    return replace(state, projected=proj, mse=mse, prior=g, e_flip=flips, e_flipw=flips_w)


def _warm_up(fitter: Fitter) -> None:
    """The warm-up of :meth:`Fitter.start_workers`: one fit of the mean face seen from the front in
    640 x 480 (a face the scheme cannot fit is skipped)."""
    scheme = fitter.scheme
    f = np.full((scheme.n_points, 2), np.nan)
    f[scheme.point_indices] = [320.0, 240.0] + 150.0 * fitter.model.vertices[scheme.vertex_indices, :2] * [1.0, -1.0]
    with suppress(InputError):
        fitter.fit(f, image_size=(640, 480))


def _fit_one(fitter: Fitter, item: tuple) -> FitState | InputError | FitError:
    """The measured :class:`~candidefit.fit.procedures.FitState` of fitting one fit_many item
    ``(landmarks, image_size)`` (BLAS threads as the worker set them); a bad input's InputError, a
    failed fit's FitError."""
    landmarks, image_size = item
    t_start = time.perf_counter()
    try:
        one = fitter._for_points(landmarks)
        return one._solve(one._problem(landmarks, image_size, None, None), t_start)
    except (InputError, FitError) as exc:
        return exc
