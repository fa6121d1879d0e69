"""Plain JSON types from NumPy-laden values (the one converter every JSON output uses)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["to_jsonable"]


def to_jsonable(x: Any) -> Any:
    """``x`` with NumPy values turned into plain Python ones, ready for ``json.dumps(allow_nan=False)``.

    Parameters
    ----------
    x : object
        A value, or dicts / lists / tuples of values, nested to any depth.

    Returns
    -------
    object
        Mappings become dicts with ``str`` keys, tuples and arrays become lists, NumPy
        scalars become ``int`` / ``float`` / ``bool``, and non-finite floats (NaN, ±inf)
        become None. Anything else is returned as it is.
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
