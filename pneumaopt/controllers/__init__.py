"""Controllers: the shared protocol, settings and registry (:mod:`.base`); one module per controller."""
from .base import (REGISTRY, BackwardDifference, Controller, ControllerBase, ControllerConfig, Measurement,
                   Settings, controller_class, load_controller, setting)

__all__ = ["REGISTRY", "BackwardDifference", "Controller", "ControllerBase", "ControllerConfig", "Measurement",
           "Settings", "controller_class", "load_controller", "setting"]
