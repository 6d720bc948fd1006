"""Plant parameter sets: the cited presets and plant files (docs/design.md §3).

``load_plant("qi2019")`` returns the preset; ``load_plant("my_plant.toml")`` reads a plant file
whose keys left out take the preset's values.  ``read_plant`` also returns the fitted tables.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from ..errors import ConfigError, suggest
from .base import PlantFile, PlantParameters, check_magnitudes, parse_plant_toml, plant_sha256
from .lin2021 import Lin2021Parameters
from .qi2019 import Qi2019Parameters

#: model name -> parameter class
MODELS: dict[str, type[PlantParameters]] = {
    Qi2019Parameters.MODEL: Qi2019Parameters,
    Lin2021Parameters.MODEL: Lin2021Parameters,
}

#: the shipped presets (file name in data/ without .toml)
PRESETS = tuple(MODELS)


def preset_path(name: str) -> Path:
    """The shipped TOML file of preset ``name``."""
    return Path(str(resources.files("pneumaopt.data").joinpath(f"{name}.toml")))


def read_plant(spec: "str | Path | PlantParameters") -> PlantFile:
    """Read a plant given as a preset name, a TOML path, or a parameter set (returned as is)."""
    if isinstance(spec, PlantParameters):
        return PlantFile(spec, {}, {}, spec.MODEL)
    text_spec = str(spec)
    path = Path(text_spec)
    if text_spec in PRESETS:
        path = preset_path(text_spec)
        return parse_plant_toml(path.read_text(), where=f"preset '{text_spec}' ({path})", registry=MODELS)
    if path.suffix.lower() == ".toml" or path.exists():
        if path.is_dir():
            raise ConfigError(f"plant file '{path}' is a folder, not a TOML file. Give a preset name "
                              f"({', '.join(PRESETS)}) or the path of a plant TOML file.")
        if not path.is_file():
            raise ConfigError(f"plant file '{path}' does not exist. Give a preset name "
                              f"({', '.join(PRESETS)}) or the path of a plant TOML file.")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"plant file '{path}' cannot be read: {exc}.") from None
        plant = parse_plant_toml(text, where=str(path), registry=MODELS)
        check_magnitudes(plant.parameters, str(path))  # a mass in g or a stroke in mm is refused
        return plant
    raise ConfigError(f"unknown plant {text_spec!r}: neither a preset nor a .toml file." + suggest(text_spec, PRESETS))


def load_plant(spec: "str | Path | PlantParameters") -> PlantParameters:
    """The parameter set of a preset name, a plant TOML path, or a parameter set."""
    return read_plant(spec).parameters


__all__ = ["MODELS", "PRESETS", "PlantFile", "PlantParameters", "plant_sha256", "Qi2019Parameters", "Lin2021Parameters",
           "load_plant", "read_plant", "preset_path"]
