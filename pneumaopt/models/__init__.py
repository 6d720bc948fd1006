"""Symbolic CasADi plant models, one module per plant; :func:`get_model` returns a shared instance."""
from __future__ import annotations

from functools import lru_cache

from ..errors import ModelError
from ..registry import Registry
from .base import GAMMA, LAMINAR_RATIO, R_AIR, STATE_NAMES, VALVE_NAMES, PlantModel
from .lin2021 import Lin2021Model
from .qi2019 import Qi2019Model

#: plant model name -> "module:Class"
REGISTRY = Registry("plant model", {
    "qi2019": "pneumaopt.models.qi2019:Qi2019Model",
    "lin2021": "pneumaopt.models.lin2021:Lin2021Model",
}, error=ModelError)


@lru_cache(maxsize=None)
def get_model(name: str) -> PlantModel:
    """The symbolic model of plant ``name`` (built once per process)."""
    return REGISTRY.load(name)()


__all__ = ["GAMMA", "R_AIR", "LAMINAR_RATIO", "STATE_NAMES", "VALVE_NAMES", "PlantModel", "get_model",
           "Qi2019Model", "Lin2021Model", "REGISTRY"]
