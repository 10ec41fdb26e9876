"""Values made JSON-ready: reports, summaries and solver statistics are written with :func:`jsonable`."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["jsonable"]


def jsonable(value):
    """``value`` with NumPy arrays and scalars as lists and numbers, tuples as lists, dict keys as strings,
    dataclasses as dicts of their fields, NaN and infinities as None and anything else unknown as its text."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value if isinstance(value, (str, int, float, bool, type(None))) else str(value)
