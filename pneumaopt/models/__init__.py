"""Symbolic CasADi plant models, one module per plant; :func:`get_model` returns a shared instance."""
from __future__ import annotations

from functools import lru_cache

from ..errors import ModelError, suggest
from .base import GAMMA, LAMINAR_RATIO, R_AIR, STATE_NAMES, VALVE_NAMES, PlantModel
from .lin2021 import Lin2021Model
from .qi2019 import Qi2019Model

MODEL_CLASSES: dict[str, type[PlantModel]] = {"qi2019": Qi2019Model, "lin2021": Lin2021Model}


@lru_cache(maxsize=None)
def get_model(name: str) -> PlantModel:
    """The symbolic model of plant ``name`` (built once per process)."""
    if name not in MODEL_CLASSES:
        raise ModelError(f"unknown plant model {name!r}." + suggest(name, MODEL_CLASSES))
    return MODEL_CLASSES[name]()


__all__ = ["GAMMA", "R_AIR", "LAMINAR_RATIO", "STATE_NAMES", "VALVE_NAMES", "PlantModel", "get_model",
           "Qi2019Model", "Lin2021Model", "MODEL_CLASSES"]
