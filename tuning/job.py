"""Tuning jobs: the job file (TOML, docs/design.md §9) as validated, frozen data.

A :class:`Job` describes one tuning problem and never solves it: the plant, the controller and its
fixed settings, the free parameters (:class:`Free`) with their bounds, type and scale, the
scenarios, the objective, the constraints, the backend, the budget, the seed and the workers.
:func:`load_job` reads a file, :func:`parse_job` a text; both raise
:class:`~pneumaopt.errors.ConfigError` with the file, the table, the key, the value and the fix.

Job file keys (every table but ``[plant]``, ``[controller]`` and ``[[free]]`` is optional)::

    [plant]        preset = "qi2019"  |  file = "plant.toml" (relative to the job file; a fitted
                   plant from ``pneumaopt identify`` is a plant file)
    [controller]   name = "smc3"; settings = { ... } (fixed settings; the free ones override them)
    [[free]]       name (a setting of the controller); low; high; start (default: the fixed or
                   default setting, clipped into the bounds); log = false; type = "real"|"integer"
                   (default: the setting's own type — n_p, n_moves, n_delta are integers)
    [[scenario]]   name = "multistep"; mass = 3.36 (optional). Default: one multistep scenario.
    [objective]    metric = "itae"; aggregate = "mean" | "max" (over the scenarios)
    [[constraint]] metric = "sps"; max = 15.0 and/or min = ...; aggregate = "max" (the worst
                   scenario must satisfy it) | "mean". Default: sps <= 15. An empty list
                   (``constraint = []``) means no constraint.
    [backend]      name = "nomad" | "nlopt:cobyla" | "nlopt:bobyqa" | "nlopt:newuoa" | "nlopt:sbplx"
                   | "nlopt:direct" | "random"; seed = 0; block = 4 (points per block);
                   barrier = "pb" | "eb" (nomad: progressive or extreme barrier); penalty = 100.0
                   (nlopt without constraint support: the exact-penalty weight);
                   opportunistic = true (nomad: stop a block's poll at the first success;
                   false evaluates whole blocks, which keeps more workers busy)
    [budget]       evaluations = 200; seconds = 600 (optional, per invocation); timeout = 60.0
                   (seconds per scenario simulation; a longer one is recorded as failed)
    [workers]      count = 1 (local worker processes; ``--workers`` overrides);
                   scheduler = "tcp://host:8786" (a Dask distributed scheduler; the environment
                   variable PNEUMAOPT_DASK_SCHEDULER gives one too)

``seed`` may also be given at the top level (the backend's seed is used when both are absent: 0).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

from pneumaopt.controllers.base import REGISTRY, controller_class
from pneumaopt.errors import ConfigError, suggest
from pneumaopt.metrics import METRIC_KEYS
from pneumaopt.params import PRESETS, read_plant
from pneumaopt.scenarios import SCENARIOS, get_scenario

from .backends import REGISTRY as BACKEND_REGISTRY

#: the backends by name (the registry of :mod:`tuning.backends`)
BACKENDS = BACKEND_REGISTRY
#: aggregations over scenarios
AGGREGATES = ("mean", "max")

_TOP = ("plant", "controller", "free", "scenario", "objective", "constraint", "backend", "budget", "workers", "seed")
_TABLES = {
    "plant": ("preset", "file"),
    "controller": ("name", "settings"),
    "free": ("name", "low", "high", "start", "log", "type"),
    "scenario": ("name", "mass"),
    "objective": ("metric", "aggregate"),
    "constraint": ("metric", "max", "min", "aggregate"),
    "backend": ("name", "seed", "block", "barrier", "penalty", "opportunistic"),
    "budget": ("evaluations", "seconds", "timeout"),
    "workers": ("count", "scheduler"),
}


@dataclasses.dataclass(frozen=True)
class Free:
    """One free parameter: a setting of the controller.

    name    : the settings key; ``low``/``high``: its bounds [the setting's unit]
    start   : the start point [unit]; ``log``: search on a logarithmic scale (needs ``low > 0``)
    integer : a whole-number setting (searched on integers; rounded inside the evaluation for
              backends that search real numbers)
    """

    name: str
    low: float
    high: float
    start: float
    log: bool = False
    integer: bool = False

    def to_unit(self, x: float) -> float:
        """The value ``x`` [unit] as a coordinate in [0, 1] (log scale if ``log``)."""
        if self.high == self.low:
            return 0.0
        if self.log:
            return (math.log(x) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (x - self.low) / (self.high - self.low)

    def from_unit(self, u: float) -> float:
        """The value [unit] of the coordinate ``u`` (clipped into [0, 1]; rounded if integer)."""
        u = min(1.0, max(0.0, float(u)))
        if u == 0.0 or u == 1.0:                      # the bounds exactly (no exp/log rounding)
            x = self.low if u == 0.0 else self.high
            return float(int(round(x))) if self.integer else float(x)
        if self.log:
            x = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            x = self.low + u * (self.high - self.low)
        x = min(self.high, max(self.low, x))
        return float(int(round(x))) if self.integer else x

    def value(self, x: float):
        """``x`` as the setting's value type (``int`` for integers)."""
        return int(round(x)) if self.integer else float(x)


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A scenario of the job: a named scenario and an optional moving-mass override [kg]."""

    name: str
    mass: float | None = None

    @property
    def label(self) -> str:
        return self.name if self.mass is None else f"{self.name}@{self.mass:g}kg"


@dataclasses.dataclass(frozen=True)
class Constraint:
    """``min <= aggregate(metric over scenarios) <= max`` (either bound may be absent)."""

    metric: str
    max: float | None = None
    min: float | None = None
    aggregate: str = "max"

    @property
    def label(self) -> str:
        parts = []
        if self.min is not None:
            parts.append(f"{self.min:g} <= ")
        parts.append(f"{self.aggregate}({self.metric})")
        if self.max is not None:
            parts.append(f" <= {self.max:g}")
        return "".join(parts)

    def violations(self, value: float) -> list[float]:
        """Signed violations, ``<= 0`` when satisfied, relative to the bound's magnitude (at least 1)."""
        out = []
        if self.max is not None:
            out.append((value - self.max) / max(1.0, abs(self.max)))
        if self.min is not None:
            out.append((self.min - value) / max(1.0, abs(self.min)))
        return out


@dataclasses.dataclass(frozen=True)
class Job:
    """A tuning job (see the module documentation for the file keys).

    path        : the job file (empty for a job built in code); ``text_hash`` the SHA-256 of its text
    plant       : preset name or plant file path (resolved); ``plant_params`` its parameters as a dict
                  and ``plant_model`` its model name
    controller  : controller name; ``fixed`` the fixed settings (the free ones override them)
    free        : the free parameters, in the order of the search vector
    scenarios   : the scenarios; ``objective``/``aggregate`` the objective metric and aggregation
    constraints : the constraints
    backend     : backend name; ``seed``, ``block``, ``barrier``, ``penalty``, ``opportunistic`` its options
    evaluations : evaluation budget; ``seconds`` wall-time budget per invocation (None: none);
                  ``timeout`` per simulation [s]
    workers     : local worker processes; ``scheduler`` a Dask scheduler address (or None)
    """

    path: str
    text_hash: str
    plant: str
    plant_model: str
    plant_params: Mapping[str, float]
    controller: str
    fixed: Mapping[str, float]
    free: tuple[Free, ...]
    scenarios: tuple[ScenarioSpec, ...] = (ScenarioSpec("multistep"),)
    objective: str = "itae"
    aggregate: str = "mean"
    constraints: tuple[Constraint, ...] = (Constraint("sps", max=15.0),)
    backend: str = "nomad"
    seed: int = 0
    block: int = 4
    barrier: str = "pb"
    penalty: float = 100.0
    opportunistic: bool = True
    evaluations: int = 200
    seconds: float | None = None
    timeout: float = 60.0
    workers: int = 1
    scheduler: str | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.free)

    def plant_hash(self) -> str:
        """SHA-256 of the plant's model name and parameters (repr of each value, key order)."""
        from pneumaopt.params import plant_sha256
        return plant_sha256(self.plant_model, self.plant_params)

    def settings(self, x: Mapping[str, float]) -> dict[str, float]:
        """The full settings dict for the free values ``x`` (validated by the settings class)."""
        values = dict(self.fixed)
        for f in self.free:
            values[f.name] = f.value(x[f.name])
        cls = controller_class(self.controller).settings_cls
        return cls.from_dict(values).to_dict()

    def start(self) -> dict[str, float]:
        return {f.name: f.start for f in self.free}


def _err(where: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: {msg}")


def _number(where, table, key, value, *, positive=False, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(where, f"[{table}] {key} must be a number, got {value!r}.")
    if not math.isfinite(float(value)):
        raise _err(where, f"[{table}] {key} must be finite, got {value!r}.")
    if integer and float(value) != int(value):
        raise _err(where, f"[{table}] {key} must be a whole number, got {value!r}.")
    if positive and value <= 0:
        raise _err(where, f"[{table}] {key} must be > 0, got {value!r}.")
    return int(value) if integer else float(value)


def _keys(where, table, doc, allowed):
    if not isinstance(doc, dict):
        raise _err(where, f"[{table}] must be a table, got {type(doc).__name__}.")
    for k in doc:
        if k not in allowed:
            raise _err(where, f"unknown key '{k}' in [{table}]." + suggest(str(k), allowed))


def _list(where, key, doc) -> list:
    value = doc.get(key, None)
    if value is None:
        return []
    if isinstance(value, dict):
        return [value]
    if not isinstance(value, list):
        raise _err(where, f"'{key}' must be an array of tables ([[{key}]]), got {type(value).__name__}.")
    return value


def _metric(where, table, value) -> str:
    if value not in METRIC_KEYS:
        raise _err(where, f"[{table}] unknown metric {value!r}; expected one of {', '.join(METRIC_KEYS)}."
                   + suggest(str(value), METRIC_KEYS))
    return str(value)


def _aggregate(where, table, value) -> str:
    if value not in AGGREGATES:
        raise _err(where, f"[{table}] aggregate must be one of {', '.join(AGGREGATES)}, got {value!r}."
                   + suggest(str(value), AGGREGATES))
    return str(value)


def parse_job(text: str, where: str = "<job>", base: Path | None = None, *, plant: "str | Path | None" = None) -> Job:
    """Parse and validate job-file text; ``where`` names it in errors, ``base`` is the folder that
    relative plant paths are resolved against (default: the current folder).  ``plant`` (a preset
    name or a plant file, e.g. one fitted by ``pneumaopt identify``) replaces the job's [plant]."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(where, f"not valid TOML ({exc}). Fix the syntax; see the README section 'Tuning jobs'.") from None
    for k in doc:
        if k not in _TOP:
            raise _err(where, f"unknown top-level key '{k}'." + suggest(str(k), _TOP))
    text_hash = hashlib.sha256(text.encode()).hexdigest()
    base = Path(".") if base is None else base

    # plant
    plant_doc = doc.get("plant")
    if plant is not None:
        plant_doc = {"preset": str(plant)} if str(plant) in PRESETS else {"file": str(Path(plant).resolve())}
    if plant_doc is None:
        raise _err(where, "missing [plant] table. Add [plant] preset = \"qi2019\" or file = \"plant.toml\".")
    _keys(where, "plant", plant_doc, _TABLES["plant"])
    if ("preset" in plant_doc) == ("file" in plant_doc):
        raise _err(where, "[plant] needs exactly one of 'preset' (a preset name: "
                   f"{', '.join(PRESETS)}) or 'file' (a plant TOML file).")
    if "preset" in plant_doc:
        plant = str(plant_doc["preset"])
        if plant not in PRESETS:
            raise _err(where, f"[plant] unknown preset {plant!r}." + suggest(plant, PRESETS))
    else:
        path = Path(str(plant_doc["file"]))
        plant = str(path if path.is_absolute() else (base / path))
    try:
        pf = read_plant(plant)
    except ConfigError as exc:
        raise _err(where, f"[plant] {exc}") from None
    params = pf.parameters

    # controller
    ctrl_doc = doc.get("controller")
    if ctrl_doc is None:
        raise _err(where, "missing [controller] table. Add [controller] name = \"smc3\".")
    _keys(where, "controller", ctrl_doc, _TABLES["controller"])
    name = ctrl_doc.get("name")
    if name not in REGISTRY:
        raise _err(where, f"[controller] unknown controller {name!r}." + suggest(str(name), REGISTRY))
    cls = controller_class(str(name)).settings_cls
    fixed = ctrl_doc.get("settings", {})
    if not isinstance(fixed, dict):
        raise _err(where, "[controller] settings must be a table of key = number.")
    try:
        defaults = cls.from_dict(fixed).to_dict()
    except ConfigError as exc:
        raise _err(where, f"[controller] settings: {exc}") from None

    # free parameters
    frees = []
    raw_free = _list(where, "free", doc)
    if not raw_free:
        raise _err(where, "no [[free]] parameters. Add at least one, e.g. [[free]] name = \"omega\"; "
                   "low = 20.0; high = 300.0.")
    for i, fd in enumerate(raw_free):
        tbl = f"free #{i + 1}"
        _keys(where, tbl, fd, _TABLES["free"])
        fname = fd.get("name")
        if fname not in cls.keys():
            raise _err(where, f"[{tbl}] {fname!r} is not a setting of controller '{name}'."
                       + suggest(str(fname), cls.keys()))
        tbl = f"free '{fname}'"
        if any(f.name == fname for f in frees):
            raise _err(where, f"[{tbl}] is given twice; give each free parameter once.")
        if fname in fixed:
            raise _err(where, f"[{tbl}] is also a fixed setting in [controller] settings; remove one of them.")
        for key in ("low", "high"):
            if key not in fd:
                raise _err(where, f"[{tbl}] missing '{key}'.")
        meta = cls.meta(fname)
        kind = fd.get("type", "integer" if meta["integer"] else "real")
        if kind not in ("real", "integer"):
            raise _err(where, f"[{tbl}] type must be 'real' or 'integer', got {kind!r}.")
        integer = kind == "integer"
        if integer and not meta["integer"]:
            raise _err(where, f"[{tbl}] type = 'integer', but setting '{fname}' of '{name}' is real "
                       f"[{meta['unit']}]. Remove 'type' (it follows the setting).")
        if meta["integer"] and not integer:
            raise _err(where, f"[{tbl}] type = 'real', but setting '{fname}' of '{name}' is a whole number. "
                       "Remove 'type' (it follows the setting).")
        low = _number(where, tbl, "low", fd["low"])
        high = _number(where, tbl, "high", fd["high"])
        for key, v in (("low", fd["low"]), ("high", fd["high"])):
            if integer and float(v) != int(v):
                raise _err(where, f"[{tbl}] {key} must be a whole number for the integer setting '{fname}', got {v!r}.")
        if low > high:
            raise _err(where, f"[{tbl}] low <= high must hold, but got low = {low!r} > high = {high!r}. Swap them.")
        mlow, mhigh = meta["low"], meta["high"]
        if mlow is not None and (low <= mlow if meta["strict"] else low < mlow):
            raise _err(where, f"[{tbl}] low = {low!r} is outside the valid range of '{fname}' "
                       f"({'>' if meta['strict'] else '>='} {mlow:g} [{meta['unit']}]).")
        if mhigh is not None and high > mhigh:
            raise _err(where, f"[{tbl}] high = {high!r} is outside the valid range of '{fname}' (<= {mhigh:g} [{meta['unit']}]).")
        log = fd.get("log", False)
        if not isinstance(log, bool):
            raise _err(where, f"[{tbl}] log must be true or false, got {log!r}.")
        if log and low <= 0:
            raise _err(where, f"[{tbl}] log = true needs low > 0, got low = {low!r}.")
        if "start" in fd:
            start = _number(where, tbl, "start", fd["start"])
            if not (low <= start <= high):
                raise _err(where, f"[{tbl}] start = {start!r} is outside [low, high] = [{low!r}, {high!r}].")
            if integer and start != int(start):
                raise _err(where, f"[{tbl}] start must be a whole number, got {start!r}.")
        else:
            start = min(high, max(low, float(defaults[fname])))
        frees.append(Free(str(fname), low, high, start, log, integer))

    # scenarios
    scenarios = []
    for i, sd in enumerate(_list(where, "scenario", doc)):
        tbl = f"scenario #{i + 1}"
        _keys(where, tbl, sd, _TABLES["scenario"])
        sname = sd.get("name", "multistep")
        if sname not in SCENARIOS:
            raise _err(where, f"[{tbl}] unknown scenario {sname!r}." + suggest(str(sname), SCENARIOS))
        mass = sd.get("mass")
        if mass is not None:
            mass = _number(where, tbl, "mass", mass, positive=True)
        spec = ScenarioSpec(str(sname), mass)
        try:
            get_scenario(spec.name, spec.mass).check(params)
        except ConfigError as exc:
            raise _err(where, f"[{tbl}] {exc}") from None
        if spec in scenarios:
            raise _err(where, f"[{tbl}] scenario {spec.label} is given twice.")
        scenarios.append(spec)
    if not scenarios:
        try:
            get_scenario("multistep").check(params)
        except ConfigError as exc:
            raise _err(where, f"no [[scenario]] given and the default 'multistep' does not fit: {exc}") from None
        scenarios = [ScenarioSpec("multistep")]

    # objective and constraints
    od = doc.get("objective", {})
    _keys(where, "objective", od, _TABLES["objective"])
    objective = _metric(where, "objective", od.get("metric", "itae"))
    aggregate = _aggregate(where, "objective", od.get("aggregate", "mean"))
    if "constraint" in doc:
        raw_cons = _list(where, "constraint", doc)
    else:
        raw_cons = [{"metric": "sps", "max": 15.0}]
    constraints = []
    for i, cd in enumerate(raw_cons):
        tbl = f"constraint #{i + 1}"
        _keys(where, tbl, cd, _TABLES["constraint"])
        if "metric" not in cd:
            raise _err(where, f"[{tbl}] missing 'metric'.")
        metric = _metric(where, tbl, cd["metric"])
        hi = _number(where, tbl, "max", cd["max"]) if "max" in cd else None
        lo = _number(where, tbl, "min", cd["min"]) if "min" in cd else None
        if hi is None and lo is None:
            raise _err(where, f"[{tbl}] needs 'max' and/or 'min', e.g. max = 15.0.")
        if hi is not None and lo is not None and lo > hi:
            raise _err(where, f"[{tbl}] min <= max must hold, but got min = {lo!r} > max = {hi!r}.")
        constraints.append(Constraint(metric, hi, lo, _aggregate(where, tbl, cd.get("aggregate", "max"))))

    # backend, budget, workers
    bd = doc.get("backend", {})
    _keys(where, "backend", bd, _TABLES["backend"])
    backend = bd.get("name", "nomad")
    if backend not in BACKENDS:
        raise _err(where, f"[backend] unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}."
                   + suggest(str(backend), BACKENDS))
    seed = bd.get("seed", doc.get("seed", 0))
    seed = _number(where, "backend", "seed", seed, integer=True)
    if seed < 0:
        raise _err(where, f"[backend] seed must be >= 0, got {seed!r}.")
    block = _number(where, "backend", "block", bd.get("block", 4), positive=True, integer=True)
    barrier = bd.get("barrier", "pb")
    if barrier not in ("pb", "eb"):
        raise _err(where, f"[backend] barrier must be 'pb' (progressive) or 'eb' (extreme), got {barrier!r}.")
    penalty = _number(where, "backend", "penalty", bd.get("penalty", 100.0), positive=True)
    opportunistic = bd.get("opportunistic", True)
    if not isinstance(opportunistic, bool):
        raise _err(where, f"[backend] opportunistic must be true or false, got {opportunistic!r}.")
    gd = doc.get("budget", {})
    _keys(where, "budget", gd, _TABLES["budget"])
    evaluations = _number(where, "budget", "evaluations", gd.get("evaluations", 200), positive=True, integer=True)
    seconds = _number(where, "budget", "seconds", gd["seconds"], positive=True) if "seconds" in gd else None
    timeout = _number(where, "budget", "timeout", gd.get("timeout", 60.0), positive=True)
    wd = doc.get("workers", {})
    _keys(where, "workers", wd, _TABLES["workers"])
    workers = _number(where, "workers", "count", wd.get("count", 1), positive=True, integer=True)
    scheduler = wd.get("scheduler")
    if scheduler is not None and not isinstance(scheduler, str):
        raise _err(where, f"[workers] scheduler must be an address string such as 'tcp://host:8786', got {scheduler!r}.")

    return Job(path=where, text_hash=text_hash, plant=plant, plant_model=params.MODEL,
               plant_params=params.to_dict(), controller=str(name), fixed=dict(fixed), free=tuple(frees),
               scenarios=tuple(scenarios), objective=objective, aggregate=aggregate,
               constraints=tuple(constraints), backend=str(backend), seed=int(seed), block=int(block),
               barrier=str(barrier), penalty=float(penalty), opportunistic=opportunistic, evaluations=int(evaluations), seconds=seconds,
               timeout=float(timeout), workers=int(workers), scheduler=scheduler)


def load_job(path: "str | Path", *, plant: "str | Path | None" = None) -> Job:
    """Read and validate a job file; plant file paths in it are relative to its folder.
    ``plant`` replaces the job's [plant] (see :func:`parse_job`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"job file '{path}' does not exist. Give the path of a tuning job TOML file "
                          "(see the README section 'Tuning jobs' and data/job_*.toml).")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"job file '{path}' cannot be read: {exc}.") from None
    return parse_job(text, where=str(path), base=path.parent, plant=plant)
