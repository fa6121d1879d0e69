"""Fit a list of inputs, one outcome each: :func:`fit_each`, the loop of ``fit``, ``demo`` and the
batch's photo units."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["fit_each"]


def fit_each(inputs: Sequence, detector=None, then: Callable[[int, Any], Any] | None = None,
             **fit_kwargs) -> Iterator[tuple[Any, Any]]:
    """Fit each input in turn with :func:`~candidefit.photo.pipeline.fit_image` (``fit_kwargs``: its
    keywords; one model's Fitters shared by all) and yield ``(input, outcome)``: the :class:`ImageFit`,
    or ``then(k, fit)`` when given (``k``: the input's index), or the exception that stopped this
    input (the others still go on; an interruption is not caught). InputError for a ``detector``
    that is not one (a name: ``make_detector(name)``).

    >>> [(path, type(outcome).__name__) for path, outcome in fit_each(["missing.jpg"])]
    [('missing.jpg', 'InputError')]
    """
    from dataclasses import replace

    from candidefit.fit.fitter import Fitters
    from candidefit.model.lookup import load_model
    from candidefit.photo.pipeline import FrameStart, checked_detector, fit_image

    checked_detector(detector)  # a wrong one is every input's error: raised once, at the first input
    model = fit_kwargs.pop("model", None) or load_model()
    start = fit_kwargs.pop("start", None) or FrameStart()
    start = replace(start, fitters=start.fitters or Fitters(model))
    for k, source in enumerate(inputs):
        try:
            fit = fit_image(source, detector, model=model, start=start, **fit_kwargs)
            outcome = fit if then is None else then(k, fit)
        except Exception as exc:  # noqa: BLE001 - this input's outcome; the others go on
            outcome = exc
        yield source, outcome
