"""Plain JSON types from NumPy-laden values (the one converter every JSON output uses), and the
one parser of a user's JSON file (:func:`parse_json`: every failure one :class:`InputError`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError

__all__ = ["to_jsonable", "parse_json"]


def to_jsonable(x: Any) -> Any:
    """``x`` (nested to any depth) with NumPy values as plain Python ones, non-finite floats as None,
    tuples and arrays as lists, ready for ``json.dumps(allow_nan=False)``.

    >>> to_jsonable({"a": np.float64(1.5), "b": (np.int64(2), float("nan"))})
    {'a': 1.5, 'b': [2, None]}
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def parse_json(text: str, path: str | Path | None, what: str) -> Any:
    """The JSON document ``text`` of the file ``path``, or one InputError naming the file (a syntax
    error with its line, a too long integer, nesting too deep for ``what``)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON: {exc.msg}", path, exc.lineno) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise InputError(f"invalid JSON: {str(exc).split(':')[0]}", path) from None
    except RecursionError:
        raise InputError(f"JSON nested too deeply for {what}", path) from None
