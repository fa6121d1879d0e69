"""candidefit: fit the CANDIDE-3 face model to facial feature points, photos and videos.

Implements Grasshof, Ackermann and Ostermann, "Estimation of Face Parameters using Correlation
Analysis and a Topology Preserving Prior" (IAPR MVA 2015), and the reference method of Ahlberg
and Forchheimer (2003).

The public API is importable from here; the subpackages are the layers (each imports only
those before it): :mod:`~candidefit.util` and :mod:`~candidefit.errors` (files, signals,
workers), :mod:`~candidefit.model`, :mod:`~candidefit.geometry`, :mod:`~candidefit.io`,
:mod:`~candidefit.fit`, :mod:`~candidefit.photo`, :mod:`~candidefit.view`, :mod:`~candidefit.evaluation`,
:mod:`~candidefit.batch`, :mod:`~candidefit.cli`. Names are imported on first use (PEP 562), so ``import candidefit``
and the command line start fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from candidefit._version import __version__
from candidefit.errors import CandidefitError, FitError, InputError

#: Public name -> the module that defines it.
_EXPORTS = {
    "CandideModel": "candidefit.model.candide",
    "deform": "candidefit.model.candide",
    "read_wfm": "candidefit.model.wfm",
    "write_wfm": "candidefit.model.wfm",
    "find_model": "candidefit.model.lookup",
    "load_model": "candidefit.model.lookup",
    "LandmarkScheme": "candidefit.fit.schemes",
    "get_scheme": "candidefit.fit.schemes",
    "FitOptions": "candidefit.fit.options",
    "METHODS": "candidefit.fit.options",
    "Method": "candidefit.fit.options",
    "fit_landmarks": "candidefit.fit.fitting",
    "Fitter": "candidefit.fit.fitter",
    "FitResult": "candidefit.fit.result",
    "FitWarning": "candidefit.fit.checks",
    "read_landmarks": "candidefit.io.landmarks",
}

__all__ = [
    "CandidefitError", "FitError", "InputError", "__version__",
    "CandideModel", "deform", "read_wfm", "write_wfm", "find_model", "load_model",
    "LandmarkScheme", "get_scheme", "FitOptions", "METHODS", "Method", "fit_landmarks", "Fitter", "FitResult",
    "FitWarning", "read_landmarks",
]

if TYPE_CHECKING:  # pragma: no cover
    from candidefit.fit.checks import FitWarning
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.fitting import fit_landmarks
    from candidefit.fit.options import METHODS, FitOptions, Method
    from candidefit.fit.result import FitResult
    from candidefit.fit.schemes import LandmarkScheme, get_scheme
    from candidefit.io.landmarks import read_landmarks
    from candidefit.model.candide import CandideModel, deform
    from candidefit.model.lookup import find_model, load_model
    from candidefit.model.wfm import read_wfm, write_wfm


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'candidefit' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
