"""The CANDIDE-3 model: its data and deformation ``v̂ = v̄ + S·s + A·a`` (Eq. 1), the ``.wfm``
file format, and where the model file is found and installed.

Modules: :mod:`~candidefit.model.candide` (:class:`CandideModel`, :func:`deform`),
:mod:`~candidefit.model.wfm` (read/parse/format/write ``.wfm``), :mod:`~candidefit.model.lookup`
(:func:`find_model`, :func:`load_model`, :func:`install_model`)."""
