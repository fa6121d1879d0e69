"""The methods (:data:`METHODS`) and the options of a fit (:class:`FitOptions`), validated in
one place.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Literal, get_args

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.subsets import LAMBDA_C_DEFAULT, check_lambda_c

__all__ = [
    "Method",
    "METHODS",
    "MethodName",
    "CameraKind",
    "ContourMode",
    "Procedure",
    "A6_UNITS",
    "CAMERA_KINDS",
    "COORDINATE_MAX_PX",
    "PRIOR_NAMES",
    "CONTOUR_MODES",
    "FitOptions",
    "Experiment",
    "merge_options",
]

#: The six action unit vectors of the usual practice (Ahlberg & Forchheimer 2003).
A6_UNITS = ("AUV0", "AUV11", "AUV2", "AUV3", "AUV14", "AUV5")
MethodName = Literal["A", "A6", "A-WP", "A6-WP", "WP-S", "DLT", "DLT-S", "DLT-lambda", "DLT-S-lambda"]
#: Camera models of a fit: the kinds of :data:`candidefit.geometry.cameras.CAMERAS`, in its order
#: (named here so that options import neither SciPy nor the kernels; tests/test_fitting.py checks them).
CameraKind = Literal["weak", "pinhole", "projective"]
#: The prior terms of :data:`candidefit.fit.prior.PRIORS`, in its order (named here, likewise).
PriorName = Literal["normals", "area-normals", "turn-hinge", "normals-hinge"]
#: Treatments of the sliding jaw-line (contour) landmarks.
ContourMode = Literal["fixed", "exclude", "dynamic"]
#: How a method estimates (:mod:`candidefit.fit.procedures`): camera and subsets in turn, camera
#: and parameters jointly (Ahlberg A-WP/A6-WP), or Ahlberg's linear Eq. 5 (A/A6).
Procedure = Literal["alternating", "joint", "linear"]
ActionUnits = Literal["estimable", "a6"]
CAMERA_KINDS: tuple[str, ...] = get_args(CameraKind)
PRIOR_NAMES: tuple[str, ...] = get_args(PriorName)
CONTOUR_MODES: tuple[str, ...] = get_args(ContourMode)
#: Landmark coordinates (and an image size) must lie within ±COORDINATE_MAX_PX pixels (no image is
#: that large; beyond, the camera estimates lose the digits they need).
COORDINATE_MAX_PX = 1e6
LAMBDA_T_DEFAULT = 10.0
#: Largest prior weight accepted: beyond, the prior term swamps the landmark term by more than
#: float64 can resolve (the paper used 0.1 to 100).
LAMBDA_T_MAX = 1e6
#: Cap of ``max_iterations`` (the default is 100).
MAX_ITERATIONS_MAX = 100_000


@dataclass(frozen=True)
class Method:
    """A fitting procedure: its ``camera`` (A/A6 report the weak-perspective camera of their linear
    fit), whether it estimates the ``subsets`` ``U_k`` in turn, adds the ``prior`` ``λ_t·g``, which
    ``action_units`` it may estimate (``estimable`` or ``a6``) and its ``procedure``
    (:mod:`candidefit.fit.procedures`).
    """

    name: str
    camera: CameraKind
    subsets: bool
    prior: bool
    action_units: ActionUnits = "estimable"
    procedure: Procedure = "alternating"


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("A", "weak", False, False, "estimable", "linear"),
    Method("A6", "weak", False, False, "a6", "linear"),
    Method("A-WP", "weak", False, False, "estimable", "joint"),
    Method("A6-WP", "weak", False, False, "a6", "joint"),
    Method("WP-S", "weak", True, False),
    Method("DLT", "projective", False, False),
    Method("DLT-S", "projective", True, False),
    Method("DLT-lambda", "projective", False, True),
    Method("DLT-S-lambda", "projective", True, True),
)}
_ALIASES = {"dlt-s-λ": "dlt-s-lambda", "dlt-λ": "dlt-lambda"}
_BY_KEY = {name.lower(): m for name, m in METHODS.items()}


def get_method(name: str | Method) -> Method:
    """Look a method up by name (case-insensitive; ``λ`` may stand for ``lambda``)."""
    if isinstance(name, Method):
        return name
    if not isinstance(name, str):
        raise InputError(f"method must be a method name, got {name!r}", param="method")
    method = _BY_KEY.get(_ALIASES.get(name.lower(), name.lower()))
    if method is not None:
        return method
    raise InputError(f"method must be one of {', '.join(METHODS)} (any case), got {name!r}", param="method")


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`~candidefit.fit.fitting.fit_landmarks` (validated by :meth:`validated`).

    Attributes
    ----------
    method : str
        A key of :data:`METHODS` (default ``DLT-S-lambda``).
    camera : str, optional
        Override the method's camera: ``projective``, ``pinhole`` (calibrated; its pose is the
        head pose) or ``weak``.
    lambda_t : float
        Weight of the prior, in [0, 1e6] (the paper found 10 best of 0.1, 1, 10, 100).
    lambda_c : float
        Correlation threshold of the subsets ``U_k``, in (0, 1].
    contour : {'fixed', 'exclude', 'dynamic'}
        How the jaw-line landmarks correspond: fixed vertices (the paper), left out, or matched
        to the nearest point of the projected model outline at every iteration.
    focal_length : float, optional
        Pinhole focal length in pixels; estimated when None, within
        :data:`candidefit.fit.checks.FOCAL_RANGE` × max(width, height).
    principal_point : (float, float), optional
        Pinhole principal point; default the image centre.
    max_iterations : int
        Cap on the outer (camera ↔ subsets) iterations (1 to 100 000).
    tol : float
        Stop when the cost decreases by less than ``tol`` times its value in one outer
        iteration (and, with the prior on, no triangle is folded).
    scale_invariant : bool
        ``λ_t`` is the weight for a face of RMS radius 50 px, scaled by ``(ρ/50)²``
        (:func:`~candidefit.fit.fitter.effective_lambda`); False: the literal Eq. 10.
    prior : str
        The topology prior ``g`` (a key of :data:`candidefit.fit.prior.PRIORS`; ``normals`` is
        Eq. 9).

    Examples
    --------
    >>> FitOptions(method="dlt-s-λ", lambda_t=5).validated().method
    'DLT-S-lambda'
    >>> FitOptions(method="A6-WP").camera_kind
    'weak'
    """

    method: MethodName | str = "DLT-S-lambda"
    camera: CameraKind | None = None
    lambda_t: float = LAMBDA_T_DEFAULT
    lambda_c: float = LAMBDA_C_DEFAULT
    contour: ContourMode = "dynamic"
    focal_length: float | None = None
    principal_point: tuple[float, float] | None = None
    max_iterations: int = 100
    tol: float = 3e-2
    scale_invariant: bool = True
    prior: str = "normals"

    def to_dict(self) -> dict:
        """Every option as JSON values (``FitResult.to_dict()["options"]``; :meth:`from_dict`
        reads it back)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if d["principal_point"] is not None:
            d["principal_point"] = [float(v) for v in d["principal_point"]]
        return d

    @classmethod
    def from_dict(cls, d) -> FitOptions:
        """The options recorded by :meth:`to_dict` (missing fields take their defaults),
        validated; InputError for a non-mapping, an unknown key (``param`` = the key) or a bad
        value."""
        if not isinstance(d, Mapping):
            raise InputError(f"options must be a mapping of option names to values, got {type(d).__name__}",
                             param="options")
        return merge_options(None, dict(d))

    @property
    def camera_kind(self) -> CameraKind:
        """The camera of the fit: ``camera``, else the method's (the one place kinds are chosen)."""
        return self.camera or get_method(self.method).camera

    def validated(self) -> FitOptions:
        """The options with the method's canonical name; :class:`InputError` naming the first
        bad option (``param`` = its name)."""
        m = get_method(self.method)
        if self.camera is not None:
            _check_choice(self.camera, CAMERA_KINDS, "camera")
        if m.procedure == "linear" and self.camera not in (None, m.camera):
            raise InputError(f"camera does not apply to method {m.name}: it has its own (linear "
                             "orthographic) camera", param="camera")
        lam = _number(self.lambda_t, "lambda_t")
        lc = check_lambda_c(self.lambda_c)
        _check_choice(self.contour, CONTOUR_MODES, "contour")
        focal = self.focal_length
        if focal is not None and not _real_option(focal, "focal_length") > 0:
            raise InputError(f"focal_length must be a positive number of pixels, got {focal!r}", param="focal_length")
        pp = None if self.principal_point is None else _point_option(self.principal_point, "principal_point")
        n = self.max_iterations
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not (1 <= n <= MAX_ITERATIONS_MAX):
            raise InputError(f"max_iterations must be a whole number in [1, {MAX_ITERATIONS_MAX}], got {n!r}",
                             param="max_iterations")
        tol = _number(self.tol, "tol", 1.0, closed=False)
        _check_choice(self.prior, PRIOR_NAMES, "prior")
        if not isinstance(self.scale_invariant, (bool, np.bool_)):
            raise InputError(f"scale_invariant must be True or False, got {self.scale_invariant!r}",
                             param="scale_invariant")
        return replace(self, method=m.name, lambda_t=lam, lambda_c=lc,
                       focal_length=None if focal is None else float(focal), principal_point=pp,
                       max_iterations=int(n), tol=tol, scale_invariant=bool(self.scale_invariant))


@dataclass(frozen=True)
class Experiment:
    """Research settings of the studies in :mod:`candidefit.evaluation` (not user options: none
    is the default, docs/research/priors.md has the measurements). A Fitter takes them as
    ``Fitter(..., experiment=Experiment(...))``, the only route.

    Attributes
    ----------
    lambda_floor : float, optional
        λ_t continuation: after a fold-free convergence divide the prior weight by
        :data:`~candidefit.fit.procedures.LAMBDA_RELAX_FACTOR` and go on, down to ``lambda_floor``
        (units of ``lambda_t``); the last converged fold-free state is returned.
    lambda_s : float
        Weight of the shape ridge ``λ_s·Σ_j (d_j·s_j)²`` (``d_j`` the largest vertex
        displacement of shape unit ``j``), scaled like ``λ_t``; methods with a prior only.
    hinge_weight : float, optional
        ``β`` of the ``normals-hinge`` prior (None: its default, 100).
    untied_units : bool
        Report the animation units as the procedure fitted them (the paper's reading), without
        tying the units the scheme cannot tell apart (:mod:`candidefit.fit.ties`).
    lambda_a : float
        Weight of the action preference ``λ_a·Σ_j (d_j·a_j)²`` over the units ``lambda_a_units``
        (``d_j`` as for ``lambda_s``), scaled like ``λ_t``: motion they share with the other units
        goes to those (docs/research/unit_semantics.md); methods with a prior only.
    lambda_a_units : tuple of str, optional
        Short ids of the units ``lambda_a`` penalises (None: every FAP unit).
    """

    lambda_floor: float | None = None
    lambda_s: float = 0.0
    hinge_weight: float | None = None
    untied_units: bool = False
    lambda_a: float = 0.0
    lambda_a_units: tuple[str, ...] | None = None

    def validated(self) -> Experiment:
        """The settings as floats; InputError naming the first bad one."""
        floor = None if self.lambda_floor is None else _number(self.lambda_floor, "lambda_floor")
        hinge = None if self.hinge_weight is None else _number(self.hinge_weight, "hinge_weight", math.inf, False)
        units = self.lambda_a_units
        if units is not None and (isinstance(units, str) or not all(isinstance(u, str) for u in units)):
            raise InputError(f"lambda_a_units must be a tuple of unit ids or None, got {units!r}",
                             param="lambda_a_units")
        return Experiment(floor, _number(self.lambda_s, "lambda_s"), hinge, bool(self.untied_units),
                          _number(self.lambda_a, "lambda_a"), None if units is None else tuple(units))


def _number(value, name: str, hi: float = LAMBDA_T_MAX, closed: bool = True) -> float:
    """``value`` as a float in ``[0, hi]`` (``[0, hi)`` unless ``closed``), else InputError naming ``name``."""
    v = _real_option(value, name)
    if not (v >= 0.0 and (v <= hi if closed else v < hi)):
        raise InputError(f"{name} must be a number in [0, {hi:g}{']' if closed else ')'}, got {value!r}", param=name)
    return v


def _check_choice(value, choices: tuple[str, ...], name: str) -> None:
    """InputError naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}, got {value!r}", param=name)


def _point_option(value, name: str) -> tuple[float, float]:
    """``value`` as two finite floats ``(x, y)``, else InputError naming ``name``."""
    try:
        xy = tuple(_real_option(v, name) for v in value)
    except TypeError:
        xy = ()
    if len(xy) != 2:
        raise InputError(f"{name} must be two numbers (x, y) in pixels, got {value!r}", param=name)
    return xy[0], xy[1]


def _real_option(value, name: str) -> float:
    """``value`` as a finite float (a real number, not a bool or string), else InputError naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a real number, got {value!r}", param=name)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be a finite number, got {value!r}", param=name)
    return v


def merge_options(options: FitOptions | None = None, overrides: dict | None = None) -> FitOptions:
    """``options`` (default :class:`FitOptions`) with the field ``overrides``, validated; InputError
    for an ``options`` that is not a FitOptions, an unknown field (``param`` = its name) or a bad
    value.
    """
    kwargs = dict(overrides or {})
    if options is not None and not isinstance(options, FitOptions):
        hint = " (an image size is passed as image_size=(width, height))" if isinstance(options, tuple) else ""
        raise InputError(f"options must be a FitOptions, got {type(options).__name__}{hint}", param="options")
    known = {f.name for f in fields(FitOptions)}
    for k in kwargs:
        if k not in known:
            raise InputError(f"unknown fit option {k!r}; the options are {', '.join(sorted(known))}", param=k)
    return replace(options or FitOptions(), **kwargs).validated()
