"""Parameter sets: frozen dataclasses with units and sources, TOML round trip, CasADi vector order.

A parameter set is data and never computes anything.  Each field is declared with :func:`param`,
which records its unit, its source in the seed papers and a lower bound used for validation.  The
field order of the dataclass is the fixed order of the CasADi parameter vector ``p``.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, ClassVar, Mapping

import numpy as np
import tomli_w

from ..errors import ConfigError, suggest


def param(default: float, unit: str, source: str, doc: str, *, low: float | None = None,
          strict: bool = False):
    """Declare one parameter field.

    default : its value in the cited source, SI units
    unit    : the SI unit as text, e.g. ``"m^2"``
    source  : where the value comes from (table / equation of the seed, or "assumption: ...")
    doc     : what the parameter is
    low     : the smallest valid value (``None``: any finite value)
    strict  : ``True`` if the value must be strictly greater than ``low``
    """
    return dataclasses.field(default=float(default), metadata={
        "unit": unit, "source": source, "doc": doc, "low": low, "strict": strict})


@dataclasses.dataclass(frozen=True)
class PlantParameters:
    """Base of the plant parameter sets; subclasses set ``MODEL`` and declare fields with :func:`param`."""

    MODEL: ClassVar[str] = ""

    # ---- keys and metadata ------------------------------------------------------------------
    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The parameter keys in the fixed CasADi vector order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def meta(cls, key: str) -> Mapping[str, Any]:
        """Unit, source, doc and bounds of one key."""
        for f in dataclasses.fields(cls):
            if f.name == key:
                return f.metadata
        raise ConfigError(f"unknown parameter '{key}' for model '{cls.MODEL}'." + suggest(key, cls.keys()))

    @classmethod
    def index(cls, key: str) -> int:
        """Position of ``key`` in the parameter vector."""
        keys = cls.keys()
        if key not in keys:
            raise ConfigError(f"unknown parameter '{key}' for model '{cls.MODEL}'." + suggest(key, keys))
        return keys.index(key)

    # ---- validation ---------------------------------------------------------------------------
    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ConfigError(f"parameter '{f.name}' of model '{self.MODEL}' must be a number "
                                  f"[{f.metadata['unit']}], got {value!r}.")
            value = float(value)
            object.__setattr__(self, f.name, value)
            if not math.isfinite(value):
                raise ConfigError(f"parameter '{f.name}' of model '{self.MODEL}' must be finite, got {value!r}.")
            low = f.metadata["low"]
            if low is not None:
                bad = value <= low if f.metadata["strict"] else value < low
                if bad:
                    rel = ">" if f.metadata["strict"] else ">="
                    raise ConfigError(f"parameter '{f.name}' of model '{self.MODEL}' must be {rel} {low} "
                                      f"[{f.metadata['unit']}], got {value!r}.")
        self._check()

    def _check(self) -> None:
        """Cross-field checks; subclasses extend."""
        if self.p_supply <= self.p_atm:  # type: ignore[attr-defined]
            raise ConfigError(f"p_supply ({self.p_supply:g} Pa) must exceed p_atm ({self.p_atm:g} Pa) "  # type: ignore[attr-defined]
                              f"for model '{self.MODEL}': both are absolute pressures.")

    # ---- conversions --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, float]:
        """The parameters as ``{key: value}`` in vector order."""
        return {k: getattr(self, k) for k in self.keys()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, base: "PlantParameters | None" = None,
                  where: str = "") -> "PlantParameters":
        """Build from a mapping; keys left out take ``base``'s values (default: the preset)."""
        keys = cls.keys()
        for k in values:
            if k not in keys:
                loc = f" in {where}" if where else ""
                raise ConfigError(f"unknown parameter '{k}'{loc} for model '{cls.MODEL}'." + suggest(k, keys))
        start = (base or cls()).to_dict()
        start.update(values)
        return cls(**start)

    def to_vector(self) -> np.ndarray:
        """The parameters as a float vector in :meth:`keys` order (the CasADi ``p``)."""
        return np.array([getattr(self, k) for k in self.keys()], dtype=float)

    @classmethod
    def from_vector(cls, vector) -> "PlantParameters":
        vector = np.asarray(vector, dtype=float).ravel()
        if vector.size != len(cls.keys()):
            raise ConfigError(f"a '{cls.MODEL}' parameter vector has {len(cls.keys())} entries, got {vector.size}.")
        return cls(**dict(zip(cls.keys(), vector.tolist())))

    def replace(self, **changes) -> "PlantParameters":
        """A copy with some parameters changed (validated)."""
        return self.from_dict(changes, base=self)

    # ---- TOML ----------------------------------------------------------------------------------
    def to_toml(self, *, uncertainty: Mapping[str, float] | None = None,
                provenance: Mapping[str, Any] | None = None) -> str:
        """The plant file text: ``model`` and a ``[parameters]`` table (sorted extra tables)."""
        doc: dict[str, Any] = {"model": self.MODEL, "parameters": self.to_dict()}
        if uncertainty:
            doc["uncertainty"] = dict(uncertainty)
        if provenance:
            doc["provenance"] = dict(provenance)
        return tomli_w.dumps(doc)

    def describe(self) -> str:
        """A table of key, value, unit and source, one line each."""
        rows = []
        for f in dataclasses.fields(self):
            rows.append(f"{f.name:<12} {getattr(self, f.name):>12.6g} {f.metadata['unit']:<14} {f.metadata['source']}")
        return "\n".join(rows)


@dataclasses.dataclass(frozen=True)
class PlantFile:
    """A plant file as read: the parameters plus the optional fitted tables.

    parameters  : the parameter set
    uncertainty : standard errors by key (fitted files), else empty
    provenance  : free-form provenance table, else empty
    source      : the preset name or the file path it came from
    """

    parameters: PlantParameters
    uncertainty: dict[str, float]
    provenance: dict[str, Any]
    source: str


def parse_plant_toml(text: str, *, where: str, registry: Mapping[str, type[PlantParameters]]) -> PlantFile:
    """Parse plant-file text (see DESIGN §3.1); ``where`` names the file in error messages."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc}). Fix the syntax; a plant file holds "
                          f"'model = \"qi2019\"' and a [parameters] table.") from None
    allowed = {"model", "parameters", "uncertainty", "provenance"}
    for k in doc:
        if k not in allowed:
            raise ConfigError(f"{where}: unknown top-level key '{k}'." + suggest(k, allowed))
    model = doc.get("model")
    if model is None:
        raise ConfigError(f"{where}: missing 'model'. Add a line model = \"qi2019\" or model = \"lin2021\".")
    if model not in registry:
        raise ConfigError(f"{where}: unknown model {model!r}." + suggest(str(model), registry))
    cls = registry[model]
    values = doc.get("parameters", {})
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: 'parameters' must be a table of key = number.")
    try:
        params = cls.from_dict(values, where=where)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    unc = doc.get("uncertainty", {})
    for k in unc:
        if k not in cls.keys():
            raise ConfigError(f"{where}: unknown key '{k}' in [uncertainty]." + suggest(k, cls.keys()))
    return PlantFile(params, {k: float(v) for k, v in unc.items()}, dict(doc.get("provenance", {})), where)
