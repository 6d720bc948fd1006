"""Parameter sets: frozen dataclasses with units and sources, TOML round trip, CasADi vector order.

A parameter set is data and never computes anything.  Each field is declared with :func:`param`,
which records its unit, its source in the papers and a lower bound used for validation.  The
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
    #: the friction parameters (zero in :meth:`frictionless`)
    FRICTION_KEYS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def owner(cls) -> str:
        return f"model '{cls.MODEL}'"

    def _check(self) -> None:
        if self.p_supply <= self.p_atm:  # type: ignore[attr-defined]
            bar = (f" p_supply = {self.p_supply:g} looks like bar: write {self.p_supply * 1e5:g} Pa."  # type: ignore[attr-defined]
                   if self.p_supply < 100 < self.p_atm < self.p_supply * 1e5 else "")  # type: ignore[attr-defined]
            raise ConfigError(f"p_supply ({self.p_supply:g} Pa) must exceed p_atm ({self.p_atm:g} Pa) "  # type: ignore[attr-defined]
                              f"for model '{self.MODEL}': both are absolute pressures.{bar}")

    def frictionless(self) -> "PlantParameters":
        """The same plant with every friction parameter (:attr:`FRICTION_KEYS`) zero."""
        return self.replace(**{k: 0.0 for k in self.FRICTION_KEYS})

    def to_toml(self, *, uncertainty: Mapping[str, float] | None = None,
                provenance: Mapping[str, Any] | None = None) -> str:
        """The plant file text: ``model`` and a ``[parameters]`` table (sorted extra tables)."""
        doc: dict[str, Any] = {"model": self.MODEL, "parameters": self.to_dict()}
        if uncertainty:
            doc["uncertainty"] = dict(uncertainty)
        if provenance:
            doc["provenance"] = dict(provenance)
        return tomli_w.dumps(doc)


def plant_sha256(model: str, values) -> str:
    """The plant's identity: SHA-256 of its model name and its parameters (``repr`` of each value,
    in the parameter set's key order).  Recorded in a tuned config's provenance (``plant_sha256``)
    and compared with the plant a config is run on."""
    import hashlib
    text = str(model) + ";" + ";".join(f"{k}={values[k]!r}" for k in values)
    return hashlib.sha256(text.encode()).hexdigest()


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


#: a plant whose supply could accelerate its moving mass by less than this [m/s²] is refused: the
#: papers' plants reach 17 (Lin et al. 2021 with its 5.25 kg payload) to 115 m/s² (Qi et al. 2019), so the rule has a
#: margin of more than 30; below it the mass is surely in grams (3360 "kg" for 3.36 kg)
MIN_ACCELERATION = 0.5
#: plausible ranges of keys whose unit is easily mistaken, [low, high] in SI, with the unit the value
#: looks like outside it: strokes up to 20 m (the longest rodless cylinders are ~10 m), piston areas
#: up to 0.5 m² (bore 800 mm; standard bores end at 320 mm = 0.08 m²), atmospheres 3e4-2e5 Pa
#: (sea level to 9 km and a margin), supplies from 2e4 Pa
_PLAUSIBLE = {
    "stroke": (None, 20.0, "mm", 1e-3, "m"),
    "area_a": (None, 0.5, "mm²", 1e-6, "m²"),
    "area_b": (None, 0.5, "mm²", 1e-6, "m²"),
    "p_atm": (3e4, 2e5, "bar", 1e5, "Pa"),
    "p_supply": (2e4, None, "bar", 1e5, "Pa"),
}


def check_magnitudes(params: PlantParameters, where: str, keys=None) -> None:
    """Refuse values whose magnitude says they are in another unit (mm for m, g for kg, bar for Pa).

    keys : the keys to check (default all): a plant file checks the keys it sets.
    Raises :class:`ConfigError` naming the key, the value, the unit it looks like and the fix.
    """
    keys = set(params.keys() if keys is None else keys)
    for key, (low, high, unit, factor, si) in _PLAUSIBLE.items():
        if key not in keys or not hasattr(params, key):
            continue
        value = float(getattr(params, key))
        if (low is not None and value < low) or (high is not None and value > high):
            raise ConfigError(f"{where}: '{key}' = {value:g} {si} is implausible for a pneumatic cylinder "
                              f"({'below ' + format(low, 'g') if low is not None and value < low else 'above ' + format(high, 'g')} "
                              f"{si}); it looks like {unit}: {value:g} {unit} = {value * factor:g} {si}. "
                              f"Write {key} = {value * factor:g} (SI units).")
    if keys & {"mass", "area_a", "area_b", "p_supply", "p_atm"} and all(
            hasattr(params, k) for k in ("mass", "area_a", "area_b", "p_supply", "p_atm")):
        force = (params.p_supply - params.p_atm) * max(params.area_a, params.area_b)  # type: ignore[attr-defined]
        acc = force / params.mass  # type: ignore[attr-defined]
        if acc < MIN_ACCELERATION:
            grams = f" It looks like grams: {params.mass:g} g = {params.mass / 1000:g} kg; write mass = " \
                    f"{params.mass / 1000:g}." if acc * 1000 >= MIN_ACCELERATION else " Check the mass and the areas."  # type: ignore[attr-defined]
            raise ConfigError(f"{where}: 'mass' = {params.mass:g} kg is implausible: the supply could accelerate it by at "  # type: ignore[attr-defined]
                              f"most {acc:.3g} m/s² (({params.p_supply:g} - {params.p_atm:g}) Pa x {max(params.area_a, params.area_b):g} m², "  # type: ignore[attr-defined]
                              f"the plant's rule is >= {MIN_ACCELERATION:g} m/s²).{grams}")


def parse_plant_toml(text: str, *, where: str, registry: Mapping[str, type[PlantParameters]]) -> PlantFile:
    """Parse plant-file text (see docs/design.md §3.1); ``where`` names the file in error messages."""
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
