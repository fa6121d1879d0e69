"""The CANDIDE-3 model: its data and deformation ``v̂ = v̄ + S·s + A·a`` (Eq. 1), the ``.wfm``
file format, and where the model file is found and installed.

Modules: :mod:`~candidefit.model.candide` (:class:`CandideModel`, :func:`deform`),
:mod:`~candidefit.model.wfm` (read/parse/format/write ``.wfm``), :mod:`~candidefit.model.lookup`
(:func:`find_model`, :func:`load_model`, :func:`install_model`)."""

from candidefit.model.candide import CandideModel, deform
from candidefit.model.lookup import (
                                     MODEL_ENV_VAR,
                                     find_model,
                                     install_model,
                                     load_model,
                                     model_search_path,
                                     user_model_path,
)
from candidefit.model.wfm import format_wfm, parse_wfm, read_wfm, write_wfm

__all__ = ["CandideModel", "deform", "read_wfm", "parse_wfm", "write_wfm", "format_wfm",
           "find_model", "load_model", "install_model", "model_search_path", "user_model_path", "MODEL_ENV_VAR"]
