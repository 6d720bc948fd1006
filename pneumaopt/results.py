"""What every result object of pneumaopt shares, and the one conversion of results to plain data.

:func:`jsonable` turns a result's ``to_dict()`` (numpy scalars and arrays, paths, non-finite
floats) into what :func:`json.dumps` writes with ``allow_nan=False``: every JSON output of the
command line and every JSON file (summaries, journals, reports) goes through it.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np


def jsonable(value):
    """``value`` with numpy scalars and arrays made plain and non-finite floats made ``None``
    (JSON has no NaN), recursively through dicts, lists and tuples."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def fmt(x, digits: int = 4) -> str:
    """``x`` with ``digits`` significant digits, ``"-"`` for ``None`` or NaN (text tables and summaries)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}"
