"""Registries: a name -> ``"package.module:object"`` table, imported on first use.

Controllers (:data:`pneumaopt.controllers.base.REGISTRY`), plant models
(:data:`pneumaopt.models.REGISTRY`), tuning backends (``tuning.backends.REGISTRY``) and the
command line's commands (:data:`pneumaopt.cli.COMMANDS`) are all spelled this way: adding one is
one row naming where it lives, and nothing is imported until it is asked for.
"""
from __future__ import annotations

import importlib
from typing import Callable

from .errors import ConfigError, PneumaOptError, suggest


def load_object(target: str):
    """The object a ``"package.module:object"`` target names (``"package.module"``: the module)."""
    module, _, name = target.partition(":")
    mod = importlib.import_module(module)
    return getattr(mod, name) if name else mod


class Registry(dict):
    """A ``dict`` name -> ``"package.module:object"`` whose :meth:`load` imports the object.

    ``kind`` names what is registered in the messages ("controller", "plant model"...); ``error``
    is the error class raised for an unknown name.
    """

    def __init__(self, kind: str, entries: "dict[str, str]", error: Callable[[str], PneumaOptError] = ConfigError):
        super().__init__(entries)
        self.kind = kind
        self.error = error

    def register(self, name: str, target: str) -> None:
        """Add (or replace) ``name`` -> ``target`` ("package.module:object")."""
        self[name] = target

    def check(self, name: str) -> str:
        """``name``'s target, or the registry's error naming the closest registered name."""
        if name not in self:
            raise self.error(f"unknown {self.kind} {name!r}." + suggest(str(name), self))
        return self[name]

    def load(self, name: str):
        """The object registered as ``name`` (imported now)."""
        return load_object(self.check(name))
