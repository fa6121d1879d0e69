"""One person in many images: one shared shape ``s``, a camera and expression ``a_i`` per image
(:meth:`candidefit.fit.fitter.Fitter.fit_person`).

The joint problem is Eq. 10 summed over the images with one shape::

    min  Σ_i ‖v′_i(s, a_i) − f_i‖² + λ_i·g(T̂(s, a_i))     over s and every camera_i, a_i

solved approximately in three steps (one round of block-coordinate descent, the shape step
with the prior of the one shape counted once):

1. each image is fitted alone (``Fitter.fit``: its scheme, the paper's prior and subsets);
   a view whose fit fails (bad input, non-finite, a large reprojection error, a degenerate
   camera) is left out of the shared shape, with a warning naming it;
2. the shape step (:func:`shape_step`): the cameras and expressions of step 1 held, one damped
   Gauss–Newton problem in ``s`` over all views' landmark and prior residuals, from the mean of
   their shapes (normal equations ``Σ JᵢᵀJᵢ δ = −Σ Jᵢᵀrᵢ``); each view's prior weight is
   ``λ_i/n``, so that the prior on the one shape counts once, not once per image;
3. each view fitted again with the shape held at ``s`` (``Fitter.fit(fixed_shape=s)``, warm
   started from step 1: pose and expression free).

The standard error of ``s`` is ``sqrt(diag(σ̂²·(Σ JᵢᵀJᵢ)⁻¹))``, ``σ̂²`` the landmark residuals'
variance (their sum of squares over their count less the parameters fitted): conditional on
the cameras and expressions.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.contour import _Corr, _update_contour
from candidefit.fit.prior import unit_normals_from_edges
from candidefit.fit.result import FitResult
from candidefit.geometry.gauss_newton import damped_step

if TYPE_CHECKING:
    from candidefit.fit.fitter import Fitter

__all__ = ["PersonView", "PersonFit", "BAD_VIEW_CODES", "fit_person", "shape_step", "spread_views"]

#: A view whose own fit has one of these warnings is left out of the shared shape.
BAD_VIEW_CODES = ("non_finite", "large_reprojection_error", "camera_degenerate")
#: The shape step's stopping rule: damped solves per step, relative decrease.
_TRIES, _RTOL = 8, 1e-6
#: Finite-difference step of the landmark Jacobian (the model points are linear in ``s``).
_H = 1e-6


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
        own fit (None when its input was bad).
    names : tuple of str
    left_out : dict
        Name → why, for the views the shared shape was not estimated from.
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
    if isinstance(item, PersonView):
        return item if item.name else PersonView(item.landmarks, item.image_size, item.scheme, f"view {k}")
    if isinstance(item, tuple) and len(item) in (2, 3):
        return PersonView(*item, name=f"view {k}")  # type: ignore[misc]
    return PersonView(item, name=f"view {k}")


def _fitter_for(fitter: Fitter, scheme) -> Fitter:
    """``fitter``, or one of its model and options with another scheme."""
    if scheme is None or scheme is fitter.scheme or scheme == fitter.scheme:
        return fitter
    from candidefit.fit.fitter import Fitter

    return Fitter(fitter.model, scheme, fitter.options)


class _ViewTerms:
    """One view's residuals of Eq. 10 in the shape units ``cols``, its camera and expression
    held: the landmarks ``P(X(s)) − f`` and ``√(λ·prior_share)·r`` of the prior (Eq. 9)."""

    def __init__(self, fitter: Fitter, start: _Start, cols: np.ndarray, prior_share: float = 1.0):
        setup = fitter.setup()
        self.f, self.camera, p = start.f, start.camera, start.p
        corr = _Corr(setup.vertex_indices.copy(), setup.edge_vertices.copy(), setup.edge_t.copy())
        if setup.contour_mode == "dynamic" and bool(setup.contour.any()):
            _update_contour(corr, setup, self.camera, p, self.f)
        X, B = corr.points_and_basis(setup, p)
        self.s0, self.X0, self.B = p[cols], X, np.ascontiguousarray(B[:, :, cols])
        self.B_units = np.ascontiguousarray(np.moveaxis(self.B, 2, 0))  # (k, n, 3)
        prior = setup.prior
        self.e1, self.e2 = prior.edges(p)
        self.de1, self.de2 = prior.de1[cols], prior.de2[cols]  # (k, T, 3)
        self.term = fitter.term
        self.root_lam = math.sqrt(start.lam * prior_share) if setup.method.prior else 0.0
        self.n_params = self.camera.n_params + int(np.count_nonzero(setup.free >= setup.n_shape))

    def _edges(self, s: np.ndarray):
        d = s - self.s0
        k = len(d)
        return (self.e1 + (d @ self.de1.reshape(k, -1)).reshape(self.e1.shape),
                self.e2 + (d @ self.de2.reshape(k, -1)).reshape(self.e2.shape))

    def residuals(self, s: np.ndarray) -> np.ndarray:
        r = (self.camera.project(self.X0 + self.B @ (s - self.s0)) - self.f).ravel()
        if not self.root_lam:
            return r
        return np.concatenate([r, self.root_lam * self.term.residuals(*self._edges(s))])

    def jacobian(self, s: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The Jacobian of :meth:`residuals` at ``s`` (``r`` its value), (len(r), k): the
        landmarks' by forward differences (the model points are linear in ``s``), the paper's
        prior's in closed form (other prior terms: forward differences)."""
        X = self.X0 + self.B @ (s - self.s0)
        k, n = len(s), len(X)
        Xs = (X[None] + _H * self.B_units).reshape(-1, 3)  # every unit's step at once
        J = np.empty((len(r), k))
        J[:2 * n] = ((self.camera.project(Xs).reshape(k, -1) - (r[:2 * n] + self.f.ravel())) / _H).T
        if self.root_lam:
            J[2 * n:] = self.root_lam * self._prior_jacobian(s, r[2 * n:] / self.root_lam)
        return J

    def _prior_jacobian(self, s: np.ndarray, r: np.ndarray) -> np.ndarray:
        e1, e2 = self._edges(s)
        if self.term.name != "normals":
            return np.stack([(self.term.residuals(e1 + _H * a, e2 + _H * b) - r) / _H
                             for a, b in zip(self.de1, self.de2, strict=True)], axis=1)
        n, norm = unit_normals_from_edges(e1, e2)  # r = n − n̄: dn = (dc − n·(n·dc)) / ‖c‖
        dc = np.cross(self.de1, e2[None]) + np.cross(e1[None], self.de2)  # (k, T, 3)
        dn = (dc - n[None] * np.einsum("ktj,tj->kt", dc, n)[:, :, None]) / norm[None, :, None]
        return dn.reshape(len(s), -1).T


def shape_step(terms: list[_ViewTerms], s: np.ndarray, steps: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The shape minimising the views' summed residuals, their cameras and expressions held, and
    its standard error: damped Gauss–Newton steps from ``s`` on the normal equations
    ``Σ JᵢᵀJᵢ δ = −Σ Jᵢᵀrᵢ`` (:func:`candidefit.geometry.gauss_newton.damped_step`; the
    Jacobian of the start kept: the model points are linear in ``s``). The standard error is
    ``sqrt(diag(σ̂²·(Σ JᵢᵀJᵢ)⁻¹))``, σ̂² the landmark residuals' sum of squares over their count
    less the parameters fitted. ``steps``: Gauss–Newton steps at most (0: the SE at ``s``)."""
    rs = [t.residuals(s) for t in terms]
    Js = [t.jacobian(s, r) for t, r in zip(terms, rs, strict=True)]
    H = sum((J.T @ J for J in Js), np.zeros((len(s), len(s))))
    D = np.diag(np.maximum(np.diag(H), 1e-12))
    cost, mu = sum(float(r @ r) for r in rs), 1e-3
    for _ in range(steps):
        g = sum((J.T @ r for J, r in zip(Js, rs, strict=True)), np.zeros(len(s)))

        def solve(m: float, g=g) -> np.ndarray:
            return -np.linalg.solve(H + m * D, g)

        def trial(delta: np.ndarray, cost=cost, s=s):
            r_new = [t.residuals(s + delta) for t in terms]
            c_new = sum(float(r @ r) for r in r_new)
            return (s + delta, r_new, c_new) if math.isfinite(c_new) and c_new < cost else None

        state, mu, _ = damped_step(solve, trial, mu, _TRIES)
        if state is None:
            break
        s, rs, new = state
        done = cost - new <= _RTOL * cost
        cost = new
        if done:
            break
    n_data = sum(2 * len(t.f) for t in terms)
    rss = sum(float(r[:2 * len(t.f)] @ r[:2 * len(t.f)]) for t, r in zip(terms, rs, strict=True))
    dof = n_data - len(s) - sum(t.n_params for t in terms)
    sigma2 = rss / dof if dof > 0 else math.nan
    with np.errstate(invalid="ignore"):
        return s, np.sqrt(sigma2 * np.diag(np.linalg.pinv(H, hermitian=True)))


class _Start(NamedTuple):
    """A view's fit as the alternation uses it (the solver's outcome, its result not yet made):
    the feature points used, the camera, ``p = [s; a]``, the prior weight used, the outcome."""

    f: np.ndarray
    camera: Any
    p: np.ndarray
    lam: float
    outcome: Any
    image_size: tuple[int, int] | None


class _Params(NamedTuple):
    s: np.ndarray
    a: np.ndarray


class _Warm(NamedTuple):
    """A warm start (:class:`~candidefit.fit.fitter.InitialPoint`) from a :class:`_Start`."""

    parameters: _Params
    camera: Any


def _solve(fitter: Fitter, view: PersonView, initial=None, fixed_shape=None) -> _Start:
    """One fit of ``view`` as ``Fitter.fit`` runs it, without making its result (InputError as
    ``fit``)."""
    t_start = time.perf_counter()
    _, posed = fitter._problem(view.landmarks, view.image_size, initial, fixed_shape)
    with fitter._one_blas_thread():
        out = fitter._solve(posed, t_start)
    return _Start(posed.problem.f, out.camera, out.p, out.lambda_used, out, out.image_size)


def _result(fitter: Fitter, start: _Start) -> FitResult:
    """The FitResult of a view's own fit (as ``Fitter.fit`` makes it)."""
    return fitter._prepared_for(False).result(start.f, start.image_size, start.outcome)


def _bad_reason(start: _Start) -> str | None:
    """Why a view's own fit cannot share in the shape, or None."""
    codes = [w.code for w in start.outcome.warnings if w.code in BAD_VIEW_CODES]
    if not np.all(np.isfinite(start.p)) and "non_finite" not in codes:
        codes.append("non_finite")
    return ", ".join(codes) or None


def _first_fits(fitters: list, views: list[PersonView]) -> tuple[list[_Start | None], dict[str, str]]:
    """Each view's own fit (None where its input is bad) and the views left out, with why."""
    starts: list[_Start | None] = []
    left_out: dict[str, str] = {}
    for fitter, view in zip(fitters, views, strict=True):
        try:
            start = _solve(fitter, view)
        except InputError as exc:
            starts.append(None)
            left_out[str(view.name)] = f"bad input: {exc}"
            continue
        starts.append(start)
        reason = _bad_reason(start)
        if reason:
            left_out[str(view.name)] = reason
    return starts, left_out


def fit_person(fitter: Fitter, items) -> PersonFit:
    """Fit several images of one person with one shared shape (the module's alternation).

    Parameters
    ----------
    fitter : Fitter
        Its model, method and options fit every view.
    items : iterable
        :class:`PersonView` objects, ``(landmarks, image_size[, scheme])`` tuples or landmark
        arrays, all of one person.

    Returns
    -------
    PersonFit

    Raises
    ------
    InputError
        No view given, or none could be fitted (``param='items'``).

    Warns
    -----
    UserWarning
        Once per view left out of the shared shape, naming it and why.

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
    views = [_as_view(item, k) for k, item in enumerate(items)]
    if not views:
        raise InputError("items must hold at least one view", param="items")
    fitters = [_fitter_for(fitter, v.scheme) for v in views]
    starts, left_out = _first_fits(fitters, views)
    names = tuple(str(v.name) for v in views)
    for name, why in left_out.items():
        warnings.warn(f"{name} left out of the shared shape: {why}", UserWarning, stacklevel=3)
    good = {k: st for k, st in enumerate(starts) if st is not None and names[k] not in left_out}
    if not good:
        raise InputError("no view could be fitted: " + "; ".join(f"{n}: {w}" for n, w in left_out.items()),
                         param="items")
    ks = fitter.model.n_shape_units
    cols = np.unique(np.concatenate([fitters[k].setup().free[fitters[k].setup().free < ks] for k in good]))
    results: list[FitResult | None] = [None if st is None or k in good else _result(fitters[k], st)
                                       for k, st in enumerate(starts)]
    terms = [_ViewTerms(fitters[k], st, cols, 1.0 / len(good)) for k, st in good.items()]
    s0 = np.mean([st.p[cols] for st in good.values()], axis=0)
    if len(good) == 1:  # the view's own fit is the answer
        s, se = shape_step(terms, s0, steps=0)
        (k, st), = good.items()
        results[k] = _result(fitters[k], st)
    else:
        s, se = shape_step(terms, s0)
        full = np.zeros(ks)
        full[cols] = s
        for k, st in good.items():
            results[k] = fitters[k].fit(views[k].landmarks, image_size=views[k].image_size,
                                        initial=_Warm(_Params(st.p[:ks], st.p[ks:]), st.camera), fixed_shape=full)
    shape, shape_err = np.zeros(ks), np.full(ks, np.nan)
    shape[cols], shape_err[cols] = s, se
    return PersonFit(shape, shape_err, tuple(results), names, left_out)


def spread_views(results, n: int) -> list[int]:
    """The indices of ``n`` of ``results`` (FitResults of one person) far apart in head pose and
    expression: greedy farthest-point sampling from the first, on the yaw, pitch, roll (degrees,
    0 without a head pose) and action units, each standardised over the results.

    >>> class R:  # a stand-in FitResult: no head pose, one action unit
    ...     def __init__(self, a): self.parameters, self.pose = _Params(np.zeros(0), np.array([a])), None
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
