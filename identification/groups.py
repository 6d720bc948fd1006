"""Parameter groups that ``--free`` names, their default bounds, and the plant file's fit tables.

Groups per model (decided from the models' laws):

========  ==============================================  =====================================
group     qi2019                                          lin2021
========  ==============================================  =====================================
valve     c_fill, c_dis, c_choked, tau_open, tau_close    cs_rho, tau_open, tau_close
friction  fs_pos, fs_neg, fc_pos, fc_neg, cv_pos, cv_neg,  damping
          vs_pos, vs_neg
volumes   v_dead_a, v_dead_b                              v_dead_a, v_dead_b
mass      mass                                            mass
========  ==============================================  =====================================

lin2021's critical pressure ratio ``b_crit`` is not in ``valve``: with supply 3 bar and exhaust to
1 bar the chambers spend little time in the choked regime, so b_crit and cs_rho are nearly
collinear; name it alone (``--free valve,b_crit``) to fit it anyway — any parameter key is also
accepted as a group of its own.

A plant file may carry a ``[fit]`` table read by ``pneumaopt identify`` only (``read_plant`` and the
other commands do not accept it, so keep it in the file you pass to ``identify``)::

    [fit.start]                 # starting values (else: equation-error estimates / the plant's values)
    c_fill = 2.0e-6
    [fit.bounds]                # [low, high] in SI units (else: the defaults of DEFAULT_BOUNDS)
    tau_open = [0.002, 0.008]
    [fit.prior]                 # Gaussian priors (a MAP fit): a mean and an sd, or a relative sd
    cv_neg = { mean = 18.0, sd = 5.0 }
    vs_neg = { mean = 0.4, rel_sd = 0.25 }

A prior must be on a free key (one ``--free`` names); see :func:`identification.identify`.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import tomli_w

from pneumaopt.errors import ConfigError, suggest
from pneumaopt.params import MODELS, PRESETS, PlantParameters, preset_path
from pneumaopt.params.base import parse_plant_toml

from .shooting import SENS_KEYS as SENS_ALLOWED  # the keys the fit kernels can differentiate

GROUPS: dict[str, dict[str, tuple[str, ...]]] = {
    "qi2019": {
        "valve": ("c_fill", "c_dis", "c_choked", "tau_open", "tau_close"),
        "friction": ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg"),
        "volumes": ("v_dead_a", "v_dead_b"),
        "mass": ("mass",),
    },
    "lin2021": {
        "valve": ("cs_rho", "tau_open", "tau_close"),
        "friction": ("damping",),
        "volumes": ("v_dead_a", "v_dead_b"),
        "mass": ("mass",),
    },
}

#: keys that need the chamber pressures in every log that informs them
PRESSURE_KEYS = {"c_fill", "c_dis", "c_choked", "cs_rho", "b_crit", "tau_open", "tau_close", "v_dead_a", "v_dead_b"}
#: keys the data can inform only when the piston moves
MOTION_KEYS = {"fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg", "damping", "mass"}


def default_bounds(key: str, start: float) -> tuple[float, float]:
    """Default search range of ``key`` [SI] around its starting value."""
    s = abs(float(start))
    if key in ("tau_open", "tau_close"):
        return max(0.0, s - 1.5e-3), s + 1.5e-3
    if key in ("c_fill", "c_dis", "c_choked", "cs_rho", "v_dead_a", "v_dead_b", "mass"):
        return s / 5.0, s * 5.0
    if key in ("fs_pos", "fs_neg", "fc_pos", "fc_neg"):
        return 0.0, 4.0 * s + 50.0
    if key in ("cv_pos", "cv_neg", "damping"):
        return 0.0, 4.0 * s + 50.0
    if key in ("vs_pos", "vs_neg"):
        return 0.005, 5.0
    if key == "b_crit":
        return 0.05, 0.95
    return s / 5.0, s * 5.0


def parse_free(free: str, model: str) -> tuple[str, ...]:
    """The parameter keys of a ``--free`` list (groups or single keys), in the model's key order."""
    groups = GROUPS[model]
    keys = MODELS[model].keys()
    chosen: set[str] = set()
    items = [s.strip() for s in str(free).split(",") if s.strip()]
    if not items:
        raise ConfigError(f"--free is empty. Name groups to fit: {', '.join(groups)} (or parameter keys).")
    for item in items:
        if item in groups:
            chosen.update(groups[item])
        elif item in SENS_ALLOWED[model]:
            chosen.add(item)
        elif item in keys:
            raise ConfigError(f"--free: parameter '{item}' of model '{model}' is fixed by the plant (geometry, "
                              f"supply, temperature, external force) and cannot be fitted. Fittable groups: "
                              f"{', '.join(groups)}.")
        else:
            raise ConfigError(f"--free: unknown parameter group '{item}' for model '{model}'."
                              + suggest(item, list(groups) + list(SENS_ALLOWED[model])))
    return tuple(k for k in keys if k in chosen)



class FitPlant:
    """A plant file as ``identify`` reads it: the parameter set, where it came from, and the
    ``[fit]`` tables (``start``, ``bounds``, ``prior``: key -> (mean, sd) [SI])."""

    def __init__(self, parameters: PlantParameters, source: str, start: Mapping[str, float],
                 bounds: Mapping[str, tuple[float, float]], prior: Mapping[str, tuple[float, float]] | None = None):
        self.parameters = parameters
        self.source = source
        self.start = dict(start)
        self.bounds = dict(bounds)
        self.prior = dict(prior or {})


def parse_prior(table: Any, keys, where: str) -> dict[str, tuple[float, float]]:
    """``[fit.prior]``: key -> ``{ mean = m, sd = s }`` or ``{ mean = m, rel_sd = r }`` (sd = r·|m|);
    returns key -> (mean, sd) [SI]."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [fit.prior] must be a table of key = {{ mean = ..., sd = ... }}.")
    out = {}
    for k, v in table.items():
        if k not in keys:
            raise ConfigError(f"{where}: unknown key '{k}' in [fit.prior]." + suggest(k, keys))
        form = f"write {k} = {{ mean = ..., sd = ... }} or {k} = {{ mean = ..., rel_sd = 0.1 }}"
        if not isinstance(v, dict):
            raise ConfigError(f"{where}: [fit.prior] {k} must be a table, got {v!r}; {form}.")
        extra = set(v) - {"mean", "sd", "rel_sd"}
        if extra:
            bad = sorted(extra)[0]
            raise ConfigError(f"{where}: [fit.prior] {k}: unknown field '{bad}'." + suggest(bad, ("mean", "sd", "rel_sd")))
        nums = {f: x for f, x in v.items()}
        for f, x in nums.items():
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not np.isfinite(x):
                raise ConfigError(f"{where}: [fit.prior] {k}.{f} must be a finite number, got {x!r}.")
        if "mean" not in v or ("sd" in v) == ("rel_sd" in v):
            raise ConfigError(f"{where}: [fit.prior] {k} needs a 'mean' and exactly one of 'sd' and 'rel_sd', got "
                              f"{sorted(v)}; {form}.")
        mean = float(v["mean"])
        sd = float(v["sd"]) if "sd" in v else float(v["rel_sd"]) * abs(mean)
        if not sd > 0:
            raise ConfigError(f"{where}: [fit.prior] {k}: the sd must be > 0, got {sd!r}"
                              + (" (a relative sd of a zero mean)" if "rel_sd" in v and mean == 0 else "") + ".")
        out[k] = (mean, sd)
    return out


def read_fit_plant(spec: str) -> FitPlant:
    """Read a preset or plant TOML, accepting the ``[fit]`` table (see the module doc)."""
    text_spec = str(spec)
    if text_spec in PRESETS:
        path = preset_path(text_spec)
        where = f"preset '{text_spec}' ({path})"
        text = path.read_text()
    else:
        path = Path(text_spec)
        if not path.is_file():
            raise ConfigError(f"plant {text_spec!r} is neither a preset ({', '.join(PRESETS)}) nor an existing "
                              f"plant TOML file." + (suggest(text_spec, PRESETS) if path.suffix != ".toml" else ""))
        where = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"plant file '{path}' cannot be read: {exc}.") from None
    try:
        doc: dict[str, Any] = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc}).") from None
    fit = doc.pop("fit", {})
    pf = parse_plant_toml(tomli_w.dumps(doc), where=where, registry=MODELS)
    params = pf.parameters
    keys = params.keys()
    if not isinstance(fit, dict):
        raise ConfigError(f"{where}: 'fit' must be a table with sub-tables [fit.start] and [fit.bounds].")
    for k in fit:
        if k not in ("start", "bounds", "prior"):
            raise ConfigError(f"{where}: unknown table [fit.{k}]." + suggest(k, ("start", "bounds", "prior")))
    start, bounds = {}, {}
    for k, v in fit.get("start", {}).items():
        if k not in keys:
            raise ConfigError(f"{where}: unknown key '{k}' in [fit.start]." + suggest(k, keys))
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ConfigError(f"{where}: [fit.start] {k} must be a number, got {v!r}.")
        start[k] = float(v)
    for k, v in fit.get("bounds", {}).items():
        if k not in keys:
            raise ConfigError(f"{where}: unknown key '{k}' in [fit.bounds]." + suggest(k, keys))
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(b, (int, float)) for b in v)):
            raise ConfigError(f"{where}: [fit.bounds] {k} must be [low, high], got {v!r}.")
        lo, hi = float(v[0]), float(v[1])
        if not lo < hi:
            raise ConfigError(f"{where}: [fit.bounds] {k}: low < high must hold, but got [{lo!r}, {hi!r}].")
        bounds[k] = (lo, hi)
    for k, v in start.items():
        if k in bounds and not bounds[k][0] <= v <= bounds[k][1]:
            raise ConfigError(f"{where}: [fit.start] {k} = {v!r} lies outside [fit.bounds] {list(bounds[k])}.")
    prior = parse_prior(fit.get("prior", {}), keys, where)
    return FitPlant(params, text_spec, start, bounds, prior)
