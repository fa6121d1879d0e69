"""One person in many images: one shared shape ``s``, a camera and expression ``a_i`` per image
(:meth:`candidefit.fit.fitter.Fitter.fit_person`): Eq. 10 summed over the images with one shape,
by one round of block-coordinate descent (each view alone, the shape step :func:`shape_step`,
each view again with the shape held; docs/research/identity.md, "How the shape is estimated").
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import numpy as np
from scipy.linalg import lapack

from candidefit.errors import FitError, InputError
from candidefit.fit.contour import _Corr, _update_contour
from candidefit.fit.kernels import normal_equations, triangle_columns
from candidefit.fit.result import FitResult
from candidefit.fit.uncertainty import NormalMatrices
from candidefit.geometry.gauss_newton import damped_step

if TYPE_CHECKING:
    from candidefit.fit.fitter import Fitter

__all__ = ["PersonView", "PersonFit", "BAD_VIEW_CODES", "fit_person", "shape_step", "shape_standard_error",
           "spread_views"]

#: A view whose own fit has one of these warnings is left out of the shared shape.
BAD_VIEW_CODES = ("non_finite", "large_reprojection_error", "camera_degenerate")
#: The shape step's stopping rule: damped solves per step, relative decrease.
_TRIES, _RTOL = 8, 1e-6


@dataclass(frozen=True)
class PersonView:
    """One image of the person: its landmarks (in ``scheme``'s order, default the Fitter's),
    the image size and a name for messages (default ``view <k>``)."""

    landmarks: Any
    image_size: tuple[int, int] | None = None
    scheme: Any = None
    name: str | None = None


@dataclass(frozen=True, eq=False)
class PersonFit:
    """The result of :meth:`Fitter.fit_person <candidefit.fit.fitter.Fitter.fit_person>`.

    Attributes
    ----------
    shape, shape_se : ndarray (14,)
        The shared shape and its standard error (NaN for a unit no view estimates).
    results : tuple of FitResult or None
        One per view, in input order: the fit with the shared shape held; a left-out view's
        own fit (None when its input was bad or its fit failed with a FitError).
    names : tuple of str
        One per view, told apart: a name given again gets `` (2)``, `` (3)``, ...
    left_out : dict
        View name → why, for the views the shared shape was not estimated from.
    """

    shape: np.ndarray
    shape_se: np.ndarray
    results: tuple[FitResult | None, ...]
    names: tuple[str, ...]
    left_out: dict[str, str]

    @property
    def used(self) -> tuple[str, ...]:
        """The names of the views the shared shape was estimated from.

        >>> PersonFit(np.zeros(14), np.zeros(14), (None, None), ("a.jpg", "b.jpg"), {"b.jpg": "bad input"}).used
        ('a.jpg',)
        """
        return tuple(n for n in self.names if n not in self.left_out)


def _as_view(item, k: int) -> PersonView:
    """Item ``k`` of :func:`fit_person` as a PersonView (named ``view <k>`` unless named)."""
    if isinstance(item, PersonView):
        return item if item.name else PersonView(item.landmarks, item.image_size, item.scheme, f"view {k}")
    if isinstance(item, tuple) and len(item) in (2, 3):
        return PersonView(*item, name=f"view {k}")  # type: ignore[misc]
    if isinstance(item, tuple) and (not item or np.ndim(item[0]) == 2):  # a tuple of views, not of points
        raise InputError(f"view {k} is a tuple of {len(item)}: a view is a PersonView, a tuple (landmarks, "
                         "image_size) or (landmarks, image_size, scheme), or the landmarks alone", param="items")
    return PersonView(item, name=f"view {k}")


def _distinct(names) -> tuple[str, ...]:
    """``names``, a repeated one followed by `` (2)``, `` (3)``, ... (the views' keys of ``left_out``).

    >>> _distinct(["img", "img", "gap"])
    ('img', 'img (2)', 'gap')
    """
    out: list[str] = []
    for name in names:
        k, new = 1, name
        while new in out:
            k += 1
            new = f"{name} ({k})"
        out.append(new)
    return tuple(out)


def _fitters_for(fitter: Fitter, views: list[PersonView]) -> list[Fitter | InputError]:
    """Each view's Fitter: ``fitter``, or one of its model and options per other scheme (made
    once); the InputError of a scheme that is not one."""
    from candidefit.fit.fitter import Fitter

    made: dict = {None: fitter, fitter.scheme: fitter}
    for scheme in dict.fromkeys(v.scheme for v in views if v.scheme not in made):  # each other scheme once
        try:
            made[scheme] = Fitter(fitter.model, scheme, fitter.options)
        except InputError as exc:
            made[scheme] = exc
    return [made[v.scheme] for v in views]


@functools.lru_cache(maxsize=16)
def _prior_columns(setup, cols: tuple[int, ...]):
    """The prior's triangle columns (:func:`~candidefit.fit.kernels.triangle_columns`) of a
    setup's moved triangles in the parameters ``cols``, made once."""
    return triangle_columns(setup.prior.de1, setup.prior.de2, np.array(cols, dtype=np.int64), setup.free_triangles)


class _ViewTerms:
    """One view's part of the shape step, its camera and expression held: Eq. 10's landmark
    term ``‖P(X(s)) − f‖²`` and prior ``λ·prior_share·g(T̂(s, a))`` (Eq. 9) in the shape units
    ``cols``, with the solver's compiled normal equations (the camera's columns none)."""

    def __init__(self, fitter: Fitter, start: _Start, cols: np.ndarray, prior_share: float = 1.0):
        setup = fitter.setup()
        self.f, self.camera, self.p, self.cols = start.problem.f, start.outcome.camera, start.p.copy(), cols
        corr = _Corr(setup.vertex_indices.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
        if setup.options.contour == "dynamic" and bool(setup.contour.any()):
            _update_contour(corr, setup, self.camera, self.p, self.f)
        X, B = corr.points_and_basis(setup, self.p)
        self.s0, self.X0, self.B = self.p[cols], X, np.ascontiguousarray(B[:, :, cols])
        nz = np.any(self.B != 0.0, axis=1)  # each point's nonzero columns, first and increasing
        self.rows = (np.argsort(~nz, axis=1, kind="stable").astype(np.int64), nz.sum(axis=1).astype(np.int64))
        self.prior, self.term = setup.prior, fitter.term
        self.lam = start.outcome.lambda_used * prior_share if setup.method.prior else 0.0
        self.prior_args = self.term.arrays(_prior_columns(setup, tuple(int(c) for c in cols)))

    def _state(self, s: np.ndarray) -> tuple:
        p = self.p.copy()
        p[self.cols] = s
        return (self.X0 + self.B @ (s - self.s0), *self.prior.edges(p))

    def normal_equations(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``JᵀJ``, ``Jᵀr`` and the cost of the view at ``s`` (:func:`~candidefit.fit.kernels.normal_equations`)."""
        X, e1, e2 = self._state(s)
        H, g, rss = normal_equations(tuple(self.camera.linearize(X)), (X, self.B, *self.rows), self.f, 0,
                                     self.lam, e1, e2, self.prior_args)
        return H, g, rss + self.lam * self.term.value(e1, e2) if self.lam else rss


def _summed(terms: list[_ViewTerms], s: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    eqs = [t.normal_equations(s) for t in terms]
    return sum(e[0] for e in eqs), sum(e[1] for e in eqs), sum(e[2] for e in eqs)  # type: ignore[return-value]


def shape_step(terms: list[_ViewTerms], s: np.ndarray, steps: int = 2) -> np.ndarray:
    """The shape minimising the views' summed cost, their cameras and expressions held: damped
    Gauss–Newton steps (at most ``steps``) from ``s`` on the normal equations
    ``Σ JᵢᵀJᵢ δ = −Σ Jᵢᵀrᵢ`` (:func:`candidefit.geometry.gauss_newton.damped_step`)."""
    H, g, cost = _summed(terms, s)
    mu = 1e-3
    for _ in range(steps):
        D = np.diag(np.maximum(np.diag(H), 1e-12))

        def solve(m: float, H=H, g=g, D=D) -> np.ndarray:
            return -np.linalg.solve(H + m * D, g)

        def trial(delta: np.ndarray, cost=cost, s=s):
            H_new, g_new, c_new = _summed(terms, s + delta)
            return (s + delta, H_new, g_new, c_new) if math.isfinite(c_new) and c_new < cost else None

        state, mu = damped_step(solve, trial, mu, _TRIES)
        if state is None:
            break
        s, H, g, new = state
        done = cost - new <= _RTOL * cost
        cost = new
        if done:
            break
    return s


def _scaled_pinv(A: np.ndarray, rcond: float = 1e-15) -> np.ndarray:
    """The pseudo-inverse of the symmetric ``A`` after scaling it to a unit diagonal (its
    parameters' units differ by orders of magnitude), eigenvalues below ``rcond``·largest dropped."""
    d = 1.0 / np.sqrt(np.maximum(np.diag(A), 1e-300))
    w, V = np.linalg.eigh(A * d[:, None] * d[None])
    keep = w > rcond * w.max()
    return (d[:, None] * V[:, keep] / w[keep]) @ (V[:, keep].T * d[None])


def _marginal_information(normal: NormalMatrices, n_shape: int, prior_share: float) -> np.ndarray:
    """A view's information on its ``n_shape`` shape units (after the camera's columns) with its
    camera and expression free: the Schur complement ``H_ss − H_so·H_oo⁻¹·H_os`` of its normal
    equations ``JᵀJ + prior_share·λ·J_gᵀJ_g``."""
    k, H = n_shape, np.roll(normal.data + prior_share * normal.prior, -normal.nc, axis=(0, 1))  # [s, a, camera]
    H_so, H_oo = H[:k, k:], H[k:, k:]
    # a relative ridge of 1e-10 makes H_oo regular where the camera has a gauge (a projective P's
    # scale), a direction H_so does not see
    H_oo.flat[::len(H_oo) + 1] += 1e-10 * np.maximum(np.diag(H_oo), 1e-300)
    _, x, info = lapack.dposv(H_oo, H_so.T)
    return H[:k, :k] - H_so @ (x if info == 0 else np.linalg.solve(H_oo, H_so.T))


def shape_standard_error(finals: list[tuple[_Start, np.ndarray]], cols: np.ndarray, ks: int) -> np.ndarray:
    """The standard error ``sqrt(diag(σ̂²·(Σ_i M_i)⁻¹))`` of the shared shape (its units ``cols``),
    ``M_i`` each final fit's :func:`_marginal_information` (``finals``: with its Fitter's free
    parameters), σ̂² the landmark residuals' sum of squares over their degrees of freedom."""
    k = len(cols)
    info, rss, dof = np.zeros((k, k)), 0.0, -k
    for start, free in finals:
        normal = start.outcome.normal
        if normal is None:  # not finite
            return np.full(k, math.nan)
        at = np.searchsorted(cols, free[free < ks])
        info[np.ix_(at, at)] += _marginal_information(normal, len(at), 1.0 / len(finals))
        rss += float(normal.r @ normal.r)
        dof += len(normal.r) - normal.nc - int(np.count_nonzero(free >= ks))
    with np.errstate(invalid="ignore"):
        return np.sqrt((rss / dof if dof > 0 else math.nan) * np.diag(_scaled_pinv(info)))


class _Start(NamedTuple):
    """A view's fit as the alternation uses it: the validated problem and the solver's outcome."""

    problem: Any
    outcome: Any

    @property
    def p(self) -> np.ndarray:
        return self.outcome.p

    def result(self) -> FitResult:
        """The FitResult of the fit (as ``Fitter.fit`` makes it)."""
        return self.problem.setup.result(self.problem.f, self.outcome)


def _solve(fitter: Fitter, problem, checked: bool = True) -> _Start:
    """One fit of a validated problem as ``Fitter.fit`` runs it, without making its result;
    ``checked``: with what its result needs (standard errors, their normal equations, checks)."""
    return _Start(problem, fitter._solve(problem, time.perf_counter(), checked, normal=checked))


def _checked(fitter: Fitter, start: _Start) -> _Start:
    """``start``, solved again if it was not checked."""
    return start if start.outcome.standard_errors is not None else _solve(fitter, start.problem)


def _refit(fitter: Fitter, start: _Start, shape: np.ndarray) -> _Start:
    """``Fitter.fit(landmarks, fixed_shape=shape)`` warm started from the view's own fit (pose
    and expression free), its input not validated again; its result not yet made."""
    setup = fitter.setup(True)
    p0 = start.p.copy()
    p0[~setup.free_mask] = 0.0
    p0[:len(shape)] = shape
    return _solve(fitter, replace(start.problem, setup=setup, p0=p0, camera0=start.outcome.camera))


def _bad_reason(start: _Start) -> str | None:
    """Why a view's own fit cannot share in the shape, or None."""
    codes = [w.code for w in start.outcome.warnings if w.code in BAD_VIEW_CODES]
    if not np.all(np.isfinite(start.p)) and "non_finite" not in codes:
        codes.append("non_finite")
    return ", ".join(codes) or None


def _first_fits(fitters: list, views: list[PersonView]) -> tuple[list[_Start | None], dict[int, str]]:
    """Each view's own fit (None where its input or scheme is bad; checked if it is the only
    view; its Fitter in ``fitters`` that of the points given) and the views left out (by
    index), with why."""
    starts: list[_Start | None] = []
    left_out: dict[int, str] = {}
    for k, (fitter, view) in enumerate(zip(fitters, views, strict=True)):
        try:
            if isinstance(fitter, InputError):
                raise fitter
            fitter = fitters[k] = fitter._for_points(view.landmarks)
            problem = fitter._problem(view.landmarks, view.image_size, None, None)
            start = _solve(fitter, problem, checked=len(views) == 1)
        except (InputError, FitError) as exc:
            starts.append(None)
            left_out[k] = f"{'bad input' if isinstance(exc, InputError) else 'no fit'}: {exc}"
            continue
        starts.append(start)
        reason = _bad_reason(start)
        if reason:
            left_out[k] = reason
    return starts, left_out


def fit_person(fitter: Fitter, items) -> PersonFit:
    """Fit several images of one person with one shared shape (the module's alternation), each view
    with ``fitter``'s model, method and options: :meth:`Fitter.fit_person
    <candidefit.fit.fitter.Fitter.fit_person>` (``items`` as there). InputError (``param='items'``)
    when no view is given, a view is not one, or none can be fitted; a UserWarning per view left
    out, naming it and why.

    Examples
    --------
    >>> from candidefit.evaluation.identity import synthetic_person
    >>> from candidefit.evaluation.synthetic import SyntheticGenerator
    >>> from candidefit.fit.fitter import Fitter
    >>> fitter = Fitter()
    >>> s_true, views = synthetic_person(SyntheticGenerator(fitter.model, fitter.scheme), seed=1, n=3)
    >>> person = fit_person(fitter, views)
    >>> person.names, len(person.results), person.shape.shape
    (('view 0', 'view 1', 'view 2'), 3, (14,))
    >>> all((r.parameters.s == person.shape).all() for r in person.results)
    True
    """
    try:
        views = [_as_view(item, k) for k, item in enumerate(items)]
    except TypeError:
        raise InputError(f"items must be an iterable of views, got {type(items).__name__}", param="items") from None
    if not views:
        raise InputError("items must hold at least one view", param="items")
    names = _distinct(str(v.name) for v in views)
    made = _fitters_for(fitter, views)
    with fitter._one_blas_thread():  # small matrices: threads only cost
        starts, left_out = _first_fits(made, views)
        fitters = cast("list[Fitter]", made)  # a bad scheme's view has no start: its Fitter is not used
        for k, why in left_out.items():
            warnings.warn(f"{names[k]} left out of the shared shape: {why}", UserWarning, stacklevel=3)
        good = {k: st for k, st in enumerate(starts) if st is not None and k not in left_out}
        if not good:
            raise InputError("no view could be fitted: " + "; ".join(f"{names[k]}: {w}" for k, w in left_out.items()),
                             param="items")
        ks = fitter.model.n_shape_units
        cols = np.unique(np.concatenate([fitters[k].setup().free[fitters[k].setup().free < ks] for k in good]))
        results: list[FitResult | None] = [None if st is None or k in good else _checked(fitters[k], st).result()
                                           for k, st in enumerate(starts)]
        if len(good) > 1:
            terms = [_ViewTerms(fitters[k], st, cols, 1.0 / len(good)) for k, st in good.items()]
            full = np.zeros(ks)
            full[cols] = shape_step(terms, np.mean([st.p[cols] for st in good.values()], axis=0))
            final = {k: _refit(fitters[k], st, full) for k, st in good.items()}
        else:  # the one view's own fit is the answer
            final = {k: _checked(fitters[k], st) for k, st in good.items()}
        se = shape_standard_error([(st, fitters[k].setup().free) for k, st in final.items()], cols, ks)
        for k, st in final.items():
            results[k] = st.result()
    shape, shape_err = np.zeros(ks), np.full(ks, np.nan)
    shape[cols], shape_err[cols] = next(iter(final.values())).p[cols], se
    return PersonFit(shape, shape_err, tuple(results), names, {names[k]: why for k, why in left_out.items()})


def spread_views(results, n: int) -> list[int]:
    """The indices of ``n`` of ``results`` (FitResults of one person) far apart in head pose and
    expression: greedy farthest-point sampling from the first, on the yaw, pitch, roll (degrees,
    0 without a head pose) and action units, each standardised over the results.

    >>> from types import SimpleNamespace
    >>> class R:  # a stand-in FitResult: no head pose, one action unit
    ...     def __init__(self, a): self.parameters, self.pose = SimpleNamespace(a=np.array([a])), None
    >>> spread_views([R(0.0), R(0.1), R(1.0), R(0.5)], 3)
    [0, 2, 3]
    """
    rows = []
    for r in results:
        pose = (r.pose.yaw, r.pose.pitch, r.pose.roll) if r.pose is not None else (0.0, 0.0, 0.0)
        rows.append(np.concatenate([pose, r.parameters.a]))
    X = np.array(rows, dtype=float)
    X = (X - X.mean(axis=0)) / np.where(X.std(axis=0) > 0, X.std(axis=0), 1.0)
    chosen = [0]
    dist = np.linalg.norm(X - X[0], axis=1)
    while len(chosen) < min(n, len(X)):
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(X - X[k], axis=1))
    return chosen
