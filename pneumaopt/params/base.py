"""Parameter sets: frozen dataclasses with units and sources, TOML round trip, CasADi vector order.

A parameter set is data and never computes anything.  Each field is declared with :func:`param`,
which records its unit, its source in the seed papers and a lower bound used for validation.  The
field order of the dataclass is the fixed order of the CasADi parameter vector ``p``.
"""
from __future__ import annotations

import dataclasses
import tomllib
from typing import Any, ClassVar, Mapping

import tomli_w

from ..errors import ConfigError, suggest
from ..fieldset import FieldSet, number


def param(default: float, unit: str, source: str, doc: str, *, low: float | None = None,
          strict: bool = False):
    """Declare one parameter field (see :func:`pneumaopt.fieldset.number`)."""
    return number(default, unit, source, doc, low=low, strict=strict)


@dataclasses.dataclass(frozen=True)
class PlantParameters(FieldSet):
    """Base of the plant parameter sets; subclasses set ``MODEL`` and declare fields with :func:`param`.
    The field order is the fixed order of the CasADi parameter vector."""

    KIND: ClassVar[str] = "parameter"
    MODEL: ClassVar[str] = ""

    @classmethod
    def owner(cls) -> str:
        return f"model '{cls.MODEL}'"

    def _check(self) -> None:
        if self.p_supply <= self.p_atm:  # type: ignore[attr-defined]
            raise ConfigError(f"p_supply ({self.p_supply:g} Pa) must exceed p_atm ({self.p_atm:g} Pa) "  # type: ignore[attr-defined]
                              f"for model '{self.MODEL}': both are absolute pressures.")

    def to_toml(self, *, uncertainty: Mapping[str, float] | None = None,
                provenance: Mapping[str, Any] | None = None) -> str:
        """The plant file text: ``model`` and a ``[parameters]`` table (sorted extra tables)."""
        doc: dict[str, Any] = {"model": self.MODEL, "parameters": self.to_dict()}
        if uncertainty:
            doc["uncertainty"] = dict(uncertainty)
        if provenance:
            doc["provenance"] = dict(provenance)
        return tomli_w.dumps(doc)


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
