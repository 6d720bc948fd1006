"""Frozen dataclasses of named numbers with units, sources and bounds: the common base of plant
parameter sets, controller settings and the valve model's parameters.

A field is declared with :func:`number`, which records its unit, its source (table or equation of
a seed, or "assumption: ..."), its meaning and its valid range.  The base validates every field on
construction (a number, finite, in range, whole where required), converts to and from plain dicts
with unknown keys rejected and the closest key suggested, and gives the fixed key order that
vectors (e.g. a CasADi parameter vector) use.  Errors name the field, its owner, the rule and the
value.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Mapping

import numpy as np

from .errors import ConfigError, suggest


def number(default, unit: str, source: str, doc: str, *, low: float | None = None, high: float | None = None,
           strict: bool = False, integer: bool = False):
    """Declare one field: its default, unit, source, meaning and valid range (``strict``: the value must
    exceed ``low``; ``integer``: a whole number, stored as ``int``)."""
    value = int(default) if integer else float(default)
    return dataclasses.field(default=value, metadata={"unit": unit, "source": source, "doc": doc, "low": low,
                                                      "high": high, "strict": strict, "integer": integer})


@dataclasses.dataclass(frozen=True)
class FieldSet:
    """Base class; subclasses set ``KIND`` ("parameter", "setting") and say who they belong to in
    :meth:`owner` (e.g. "model 'qi2019'"), and may add cross-field rules in :meth:`_check`."""

    KIND: ClassVar[str] = "field"

    @classmethod
    def owner(cls) -> str:
        return cls.__name__

    # ---- keys and metadata ------------------------------------------------------------------------
    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The keys in the fixed field (vector) order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def _unknown(cls, key, where: str = "") -> ConfigError:
        loc = f" in {where}" if where else ""
        return ConfigError(f"unknown {cls.KIND} '{key}'{loc} for {cls.owner()}." + suggest(str(key), cls.keys()))

    @classmethod
    def meta(cls, key: str) -> Mapping[str, Any]:
        """Unit, source, doc and bounds of one key."""
        for f in dataclasses.fields(cls):
            if f.name == key:
                return f.metadata
        raise cls._unknown(key)

    @classmethod
    def index(cls, key: str) -> int:
        """Position of ``key`` in the vector order."""
        keys = cls.keys()
        if key not in keys:
            raise cls._unknown(key)
        return keys.index(key)

    # ---- validation -----------------------------------------------------------------------------
    def __post_init__(self):
        for f in dataclasses.fields(self):
            m, value = f.metadata, getattr(self, f.name)
            what = f"{self.KIND} '{f.name}' of {self.owner()}"
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ConfigError(f"{what} must be a number [{m['unit']}], got {value!r}.")
            if not math.isfinite(float(value)):
                raise ConfigError(f"{what} must be finite, got {value!r}.")
            if m["integer"]:
                if float(value) != int(value):
                    raise ConfigError(f"{what} must be a whole number, got {value!r}.")
                value = int(value)
            else:
                value = float(value)
            object.__setattr__(self, f.name, value)
            low, high = m["low"], m["high"]
            if low is not None and (value <= low if m["strict"] else value < low):
                raise ConfigError(f"{what} must be {'>' if m['strict'] else '>='} {low:g} [{m['unit']}], got {value!r}.")
            if high is not None and value > high:
                raise ConfigError(f"{what} must be <= {high:g} [{m['unit']}], got {value!r}.")
        self._check()

    def _check(self) -> None:
        """Cross-field rules; subclasses extend."""

    # ---- conversions ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, float | int]:
        """``{key: value}`` in key order."""
        return {k: getattr(self, k) for k in self.keys()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, base: "FieldSet | None" = None, where: str = ""):
        """Build from a mapping; keys left out keep ``base``'s values (default: the declared defaults)."""
        if not isinstance(values, Mapping):
            loc = f" in {where}" if where else ""
            raise ConfigError(f"the {cls.KIND}s{loc} of {cls.owner()} must be a table of key = number, "
                              f"got {type(values).__name__}.")
        for k in values:
            if k not in cls.keys():
                raise cls._unknown(k, where)
        start = (base or cls()).to_dict()
        start.update(values)
        return cls(**start)

    def replace(self, **changes):
        """A copy with some fields changed (validated)."""
        return self.from_dict(changes, base=self)

    def to_vector(self) -> np.ndarray:
        """The values as a float vector in key order."""
        return np.array([getattr(self, k) for k in self.keys()], dtype=float)

    @classmethod
    def from_vector(cls, vector):
        vector = np.asarray(vector, dtype=float).ravel()
        if vector.size != len(cls.keys()):
            raise ConfigError(f"a vector of {cls.owner()} has {len(cls.keys())} entries, got {vector.size}.")
        return cls(**dict(zip(cls.keys(), vector.tolist())))

    def describe(self) -> str:
        """A table of key, value, unit and source, one line each."""
        return "\n".join(f"{f.name:<15} {getattr(self, f.name)!r:>12} {f.metadata['unit']:<12} {f.metadata['source']}"
                         for f in dataclasses.fields(self))
