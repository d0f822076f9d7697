"""The one JSON sanitiser: every JSON file and line the package writes is strict JSON.

NaN and infinities become null (``json`` would write the non-standard ``NaN``), NumPy scalars and
arrays become plain numbers and lists, paths become strings.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

__all__ = ["json_safe"]


def json_safe(value):
    """`value` with every part made strict-JSON serialisable (see the module docstring)."""
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, pathlib.PurePath):
        return str(value)
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
