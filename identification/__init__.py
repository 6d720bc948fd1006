"""Fitting plant parameters from bench logs (docs/design.md §8): ``identify`` and ``pneumaopt identify``.

The package imports :mod:`pneumaopt`, never ``tuning``.
"""
from __future__ import annotations

from .fit import IdentificationResult, identify, nrmse, replay, validate
from .groups import GROUPS, parse_free, read_fit_plant
from .problem import FitOptions

__all__ = ["identify", "IdentificationResult", "FitOptions", "GROUPS", "parse_free", "read_fit_plant", "nrmse",
           "replay", "validate"]
