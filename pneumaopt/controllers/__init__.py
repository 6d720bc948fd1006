"""Controllers: the shared protocol (:mod:`.base`); one module per controller."""
from .base import Controller, Measurement

__all__ = ["Controller", "Measurement"]
