"""Closed-loop runs of named scenarios, and the seeds' comparison tables reproduced in simulation.

This module is behind ``pneumaopt simulate`` (:func:`run_scenario`, one closed-loop run) and
``pneumaopt compare`` (:func:`run_table2`, :func:`run_table3`, :func:`compare`).  The command line
only parses arguments and dispatches here.

One run (:func:`run_scenario`)
------------------------------
The controller is built from the plant parameters **as loaded** (the nominal plant); the simulator
runs the plant with the scenario's mass override applied (:meth:`Scenario.plant`).  This is the
mass-mismatch experiment of seed 001 Table 2 and seed 000 §5.3: the controllers keep the model and
settings of the nominal mass (DESIGN §7).  Both masses are recorded (:attr:`RunResult.mass`, the
simulated plant's; :attr:`RunResult.model_mass`, the one in the controller's model).  The run starts
at rest at the scenario's start position with both chambers at P0 and lasts the scenario's
duration; a scenario that leaves the plant's stroke is a :class:`~pneumaopt.errors.ConfigError`.

Timing: ``step_us_*`` are the median, 99th percentile and maximum of the wall time of each
``controller.step`` call [µs] (:attr:`SimResult.compute_s`); ``throughput`` is the simulated time
divided by the wall time of the whole closed loop (plant integration, sensors and controller)
[simulated s per wall s].  Both depend on the machine; they are reported, never compared.

The tracking errors ``max_abs_e`` and ``mean_abs_e`` [mm] are the largest and the mean of
``|y_ref − y|`` over the whole run (the measured position, as for every metric); seed 000 §3.4
quotes them ("maximum error", "average error") for its 0.2 Hz sine.

A run that diverges keeps what was computed: :meth:`RunResult.log` holds the samples before the
first non-finite state, the metrics are NaN and :attr:`RunResult.success` is False.

The tables
----------
The paper values (:data:`TABLE2_PAPER`, :data:`TABLE3_PAPER`, :data:`SINE_PAPER`) are data with
their source.  They are the seeds' **experiments** (Table 2: means of five runs on the bench; Table 3:
means of 20 tests) except the 0.2 Hz sine, which is seed 000's simulation (§3.4).  Our numbers are
simulations of the preset plants with each controller's default settings (the seeds' values), so
they are expected to agree in order of magnitude and, where the seeds say so, in ordering — not in
value.  The orderings the seeds claim are checked and reported as "holds" / "does not hold" with the
numbers (:class:`Ordering`); nothing is asserted.

Decisions where the seeds and DESIGN are silent:

* Table 3 compares the step metrics (rise time, overshoot %, SSE) on ``step30``; the sines
  (``sine02``, ``sine1``) add RMSE and the maximum and mean |e|.  Seed 000 ran its 0.2 Hz sine with
  σ = 150 (§3.4) and its 1 Hz experiment with the §5.2 settings (σ = 28, ε = 4.5, k = 55,
  e_min = 2 mm; and a wave of 0.2 Hz then 1 Hz, not our 1 Hz sine).  With ``paper_settings=True``
  (the default) :func:`run_table3` therefore adds one SMC-DS row per sine with those settings
  (:data:`SINE_PAPER_SETTINGS`), labelled in the ``settings`` column; the rows with default
  settings stay.  The paper's sine numbers are shown beside every SMC-DS row of that sine, with the
  settings they were obtained with in ``paper_note``.
* The orderings of seed 001 are checked at each mass separately (the paper's Table 2 has them at
  every mass); those of seed 000 on ``step30``.  An ordering whose controllers were not run (a
  reduced table) is left out; one whose metric is undefined (NaN) is reported as "not evaluated".
* The figures overlay the controllers on the nominal case (the plant's own mass; default settings).
* The CSV tables have one row per run: ``controller``, ``scenario``, ``mass_kg`` (simulated),
  ``model_mass_kg`` (the controller's model), our metric under its key of DESIGN §6 and the paper's
  beside it as ``<key>_paper`` (NaN where the paper has none), the tracking errors, the timing
  (``step_us_median``, ``step_us_p99``, ``step_us_max``, ``steps``, ``throughput``, ``wall_s``), the
  step statuses (``"ok=3900;hold=80"``), ``success``, ``message`` and the run's ``log`` file.
* A run's log samples the valve commands at each row's time (DESIGN §4); the DS and PWM controllers
  switch on a 0.1 ms grid inside the 1 ms rows, so SPS is computed from the command grid
  (:meth:`SimResult.metrics`), not from the log's rows.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
import types
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from . import __version__, atomic
from .controllers.base import REGISTRY, ControllerConfig, controller_class, load_controller
from .errors import ConfigError, DataError, suggest
from .metrics import METRIC_KEYS, METRIC_UNITS
from .params import PlantParameters, load_plant
from .scenarios import MASS_VARIANTS, Scenario, get_scenario
from .sensors import IDEAL, SensorModel
from .simulation import SimResult, Simulator

__all__ = ["SENSORS", "TABLE2_PAPER", "TABLE2_SOURCE", "TABLE3_PAPER", "TABLE3_SOURCE", "SINE_PAPER",
           "SINE_PAPER_SETTINGS", "TABLE2_CONTROLLERS", "TABLE3_CONTROLLERS", "TABLE3_SCENARIOS", "TABLES",
           "RunResult", "Ordering", "TableResult", "CompareResult", "sensor_model", "resolve_controller",
           "require_controllers", "run_scenario", "run_table2", "run_table3", "compare", "jsonable"]

#: the sensor models by name (``--sensors``)
SENSORS = ("ideal", "bench")

#: the tracking-error keys added to the metrics of DESIGN §6 [mm]
ERROR_KEYS = ("max_abs_e", "mean_abs_e")
ERROR_UNITS = {"max_abs_e": "mm", "mean_abs_e": "mm"}

# ---- the papers' numbers (data) ---------------------------------------------------------------------
#: source of :data:`TABLE2_PAPER`
TABLE2_SOURCE = ("seed 001 (Qi, Bone & Zhang 2019) Table 2 'Experimental results': bench experiments on the "
                 "rodless cylinder, averages of five runs, multistep reference (Fig. 3), controllers tuned at "
                 "the nominal 2.14 kg")

#: seed 001 Table 2: (controller, total mass [kg]) -> SPS [1/s], RMSE [mm], ITAE [s*mm], SSE [mm], OS [mm]
TABLE2_PAPER: Mapping[tuple[str, float], Mapping[str, float]] = types.MappingProxyType({
    ("smc3", 2.14): {"sps": 7.75, "rmse": 64.7, "itae": 15.81, "sse": 0.876, "os": 8.02},
    ("dvmpc1", 2.14): {"sps": 22.08, "rmse": 51.3, "itae": 7.98, "sse": 1.145, "os": 4.16},
    ("dvmpc2", 2.14): {"sps": 5.70, "rmse": 32.2, "itae": 2.95, "sse": 0.578, "os": 3.78},
    ("smc3", 3.36): {"sps": 7.80, "rmse": 63.3, "itae": 16.99, "sse": 1.637, "os": 12.56},
    ("dvmpc1", 3.36): {"sps": 25.43, "rmse": 51.0, "itae": 9.07, "sse": 1.778, "os": 8.71},
    ("dvmpc2", 3.36): {"sps": 7.25, "rmse": 32.3, "itae": 3.81, "sse": 1.172, "os": 8.11},
    ("smc3", 0.95): {"sps": 7.20, "rmse": 60.9, "itae": 11.71, "sse": 0.326, "os": 1.92},
    ("dvmpc1", 0.95): {"sps": 36.23, "rmse": 48.5, "itae": 6.78, "sse": 0.968, "os": 0.67},
    ("dvmpc2", 0.95): {"sps": 5.15, "rmse": 26.7, "itae": 2.34, "sse": 0.782, "os": 1.03},
})

#: the metrics of Table 2, in the paper's column order
TABLE2_METRICS = ("sps", "rmse", "itae", "sse", "os")

#: source of :data:`TABLE3_PAPER`
TABLE3_SOURCE = ("seed 000 (Lin et al. 2021) Table 3: bench experiments on the single-rod cylinder, averages "
                 "of 20 step tests (Fig. 10), total mass 1.2 kg, settings of §5.1")

#: seed 000 Table 3 (step30): controller -> rise time [s], overshoot [%], SSE [mm]
TABLE3_PAPER: Mapping[str, Mapping[str, float]] = types.MappingProxyType({
    "smc-ds": {"rise": 0.31, "os_pct": 0.83, "sse": 0.18},
    "pid-ds": {"rise": 0.35, "os_pct": 3.33, "sse": 0.25},
    "pid-pwm": {"rise": 0.36, "os_pct": 5.57, "sse": 0.28},
})

#: the step metrics of Table 3, in the paper's row order
TABLE3_METRICS = ("rise", "os_pct", "sse")

#: seed 000's sine numbers: (controller, scenario) -> values [mm] and where they come from
SINE_PAPER: Mapping[tuple[str, str], Mapping[str, Any]] = types.MappingProxyType({
    ("smc-ds", "sine02"): {"max_abs_e": 2.54, "mean_abs_e": 0.97,
                           "note": "seed 000 §3.4, simulation (Fig. 7), sigma = 150"},
    ("smc-ds", "sine1"): {"mean_abs_e": 1.68,
                          "note": "seed 000 §5.2, experiment (Fig. 12), 0.2 Hz then 1 Hz wave, §5.2 settings"},
})

#: the SMC-DS settings seed 000 used for its sines (see the module docs)
SINE_PAPER_SETTINGS: Mapping[str, tuple[str, Mapping[str, float]]] = types.MappingProxyType({
    "sine02": ("paper §3.4 (sigma=150)", {"sigma": 150.0}),
    "sine1": ("paper §5.2 (sigma=28, eps=4.5, k=55, e_min=2 mm)",
              {"sigma": 28.0, "eps": 4.5, "k": 55.0, "e_min": 0.002}),
})

TABLE2_CONTROLLERS = ("smc3", "dvmpc1", "dvmpc2")
TABLE3_CONTROLLERS = ("smc-ds", "pid-ds", "pid-pwm")
TABLE3_SCENARIOS = ("step30", "sine02", "sine1")

#: ``--table`` values -> the tables they run
TABLES: Mapping[str, tuple[str, ...]] = types.MappingProxyType(
    {"qi2019": ("table2",), "lin2021": ("table3",), "all": ("table2", "table3")})

_LABEL = {"smc3": "SMC3", "dvmpc1": "DVMPC1", "dvmpc2": "DVMPC2", "smc-ds": "SMC-DS", "pid-ds": "PID-DS",
          "pid-pwm": "PID-PWM"}


def _label(name: str) -> str:
    return _LABEL.get(name, name)


# ---- helpers ---------------------------------------------------------------------------------------
def jsonable(value):
    """``value`` with numpy scalars and arrays made plain and non-finite floats made ``None``
    (JSON has no NaN), recursively through dicts, lists and tuples."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def sensor_model(name: str, seed: int = 0) -> SensorModel:
    """The sensor model called ``name`` (``"ideal"`` or ``"bench"``, seed 001 §5.1) with noise seed ``seed``."""
    if name == "ideal":
        return IDEAL
    if name == "bench":
        return SensorModel.bench(int(seed))
    raise ConfigError(f"unknown sensor model {name!r}; expected one of {', '.join(SENSORS)}." + suggest(str(name), SENSORS))


def resolve_controller(spec) -> ControllerConfig:
    """:func:`~pneumaopt.controllers.load_controller`, with a registered controller whose module
    cannot be imported (not installed, or not written yet) reported as a :class:`ConfigError`."""
    if isinstance(spec, ControllerConfig):
        _importable(spec.name)
        return spec
    try:
        return load_controller(spec)
    except (ImportError, AttributeError) as exc:
        name = str(spec)
        raise ConfigError(_missing_message(name if name in REGISTRY else "", exc)) from None


def _missing_message(name: str, exc: Exception) -> str:
    target = REGISTRY.get(name, "")
    what = f"controller '{name}' is registered as '{target}', but" if target else "a controller module"
    return (f"{what} cannot be loaded ({exc}). Install or finish that module, or choose one of the controllers "
            f"that load: {', '.join(n for n in sorted(REGISTRY) if _loads(n))}.")


def _loads(name: str) -> bool:
    try:
        controller_class(name)
        return True
    except (ImportError, AttributeError, ConfigError):
        return False


def _importable(name: str) -> None:
    try:
        controller_class(name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(_missing_message(name, exc)) from None


def require_controllers(names: Iterable[str]) -> None:
    """Raise one :class:`ConfigError` naming every controller of ``names`` that cannot be loaded."""
    names = list(names)
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise ConfigError(f"unknown controller {unknown[0]!r}." + suggest(unknown[0], REGISTRY))
    missing = [n for n in names if not _loads(n)]
    if missing:
        raise ConfigError(f"controller(s) {', '.join(repr(n) for n in missing)} are registered "
                          f"({', '.join(REGISTRY[n] for n in missing)}) but their modules cannot be loaded. "
                          f"Install or finish those modules, or run a table without them.")


def _timing(compute_s: np.ndarray | None) -> dict[str, float]:
    if compute_s is None or compute_s.size == 0:
        return {"step_us_median": math.nan, "step_us_p99": math.nan, "step_us_max": math.nan, "steps": 0}
    us = np.asarray(compute_s, dtype=float) * 1e6
    return {"step_us_median": float(np.median(us)), "step_us_p99": float(np.percentile(us, 99)),
            "step_us_max": float(np.max(us)), "steps": int(us.size)}


# ---- one run --------------------------------------------------------------------------------------
@dataclasses.dataclass
class RunResult:
    """One closed-loop run of a scenario.

    plant      : the plant as given (a preset name or a TOML path)
    params     : the nominal plant parameters (the controller's model)
    scenario   : the scenario, with its mass override if any
    config     : the controller config (name, settings, provenance, source)
    sensors    : the sensor model's name; ``seed`` its noise seed
    mass       : the simulated plant's moving mass [kg]
    model_mass : the moving mass [kg] of the controller's model (the nominal plant's)
    result     : the :class:`~pneumaopt.simulation.SimResult`
    wall_s     : wall time of the closed loop [s]
    controller : the controller object after the run
    """

    plant: str
    params: PlantParameters
    scenario: Scenario
    config: ControllerConfig
    sensors: str
    seed: int
    mass: float
    model_mass: float
    result: SimResult
    wall_s: float
    controller: Any = None

    @property
    def success(self) -> bool:
        return bool(self.result.success)

    @property
    def message(self) -> str:
        return self.result.message

    @property
    def n_valid(self) -> int:
        """Number of samples before the first diverged state (all of them for a good run)."""
        return self.result.n_valid

    def metrics(self) -> dict[str, float]:
        """The metrics of DESIGN §6 (:meth:`SimResult.metrics`); all NaN for a diverged run."""
        if not self.success:
            return {k: math.nan for k in METRIC_KEYS}
        return self.result.metrics()

    def errors(self) -> dict[str, float]:
        """``max_abs_e`` and ``mean_abs_e`` [mm] over the whole run (NaN for a diverged run)."""
        if not self.success:
            return {k: math.nan for k in ERROR_KEYS}
        e = np.abs(self.result.y_ref - self.result.y) * 1e3
        return {"max_abs_e": float(e.max()), "mean_abs_e": float(e.mean())}

    def timing(self) -> dict[str, float]:
        """Per-step compute times [µs] and the closed-loop throughput [simulated s per wall s]."""
        out = _timing(self.result.compute_s)
        sim_s = self.n_valid * (self.result.t[1] - self.result.t[0] if self.result.t.size > 1 else 0.0)
        out["simulated_s"] = float(sim_s)
        out["wall_s"] = float(self.wall_s)
        out["throughput"] = float(sim_s / self.wall_s) if self.wall_s > 0 else math.nan
        return out

    def status_counts(self) -> dict[str, int]:
        """How many controller steps reported each status (``{"ok": 3900, "hold": 80, ...}``)."""
        return dict(sorted(Counter(self.result.statuses or []).items(), key=lambda kv: (-kv[1], kv[0])))

    def meta(self) -> dict[str, str]:
        """Metadata for the run's log (``# key: value`` comments)."""
        pr = self.result
        meta = {"source": "pneumaopt simulate (closed loop, simulated)", "pneumaopt": __version__,
                "plant": self.plant, "model": self.params.MODEL, "controller": self.config.name,
                "controller_config": self.config.source or self.config.name,
                "settings": json.dumps(self.config.settings.to_dict(), sort_keys=True),
                "scenario": self.scenario.name, "duration_s": repr(self.scenario.duration),
                "mass_kg": repr(self.mass), "controller_model_mass_kg": repr(self.model_mass),
                "sensors": self.sensors, "seed": str(self.seed),
                "sampling_period_s": repr(float(pr.t[1] - pr.t[0]) if pr.t.size > 1 else 1e-3),
                "status": "ok" if self.success else pr.message}
        return meta

    def log(self):
        """The run as a :class:`~pneumaopt.logs.Log` (DESIGN §4 columns, plus ``mode`` when every
        command is a mode), truncated before the first non-finite sample; ``None`` if there is none."""
        from .logs import Log
        from .valves import valves_to_modes
        n = self.n_valid
        if n < 1:
            return None
        cols = dict(self.result.log_columns())
        modes = valves_to_modes(self.result.valves)
        if modes is not None:
            cols = {"t": cols["t"], "mode": np.asarray(modes), **{k: v for k, v in cols.items() if k != "t"}}
        cols = {k: np.asarray(v)[:n] for k, v in cols.items()}
        return Log.from_columns(cols, meta=self.meta())

    def format(self) -> str:
        """A short human summary: what ran, the metrics with units, timing and statuses."""
        src = self.config.source or self.config.name
        how = "default settings" if src == self.config.name else f"settings from {src}"
        lines = [f"{self.config.name} ({how}) on plant {self.plant} ({self.params.MODEL}), scenario "
                 f"{self.scenario.name} ({self.scenario.duration:g} s), moving mass {self.mass:g} kg (controller "
                 f"model {self.model_mass:g} kg), sensors {self.sensors}"
                 + (f" (seed {self.seed})" if self.sensors != "ideal" else "")]
        names = {"itae": "ITAE", "itae_global": "ITAE (global time)", "rmse": "RMSE", "os": "overshoot", "sse": "steady-state error", "rise": "rise time (10-90 %)",
                 "sps": "switching (SPS)", "max_abs_e": "max |e|", "mean_abs_e": "mean |e|"}
        values = {**self.metrics(), **self.errors()}
        units = {**METRIC_UNITS, **ERROR_UNITS}
        for key, value in values.items():
            if key == "os_pct":
                continue
            text = "undefined" if math.isnan(value) else f"{value:.4g} {units[key]}"
            if key == "os" and not math.isnan(values["os_pct"]):
                text += f" ({values['os_pct']:.4g} % of the step)"
            lines.append(f"  {names.get(key, key):<22} {text}")
        t = self.timing()
        lines.append(f"  {'controller step':<22} median {_fmt(t['step_us_median'], 3)} us, p99 "
                     f"{_fmt(t['step_us_p99'], 3)} us, max {_fmt(t['step_us_max'], 3)} us over {t['steps']} calls")
        lines.append(f"  {'throughput':<22} {_fmt(t['throughput'], 3)} simulated s per wall s")
        lines.append(f"  {'statuses':<22} " + ", ".join(f"{k} {v}" for k, v in self.status_counts().items()))
        if not self.success:
            lines.append(f"  FAILED: {self.message}")
        return "\n".join(lines)

    def summary(self) -> dict[str, Any]:
        """The run as plain data (what ``pneumaopt simulate --json`` prints)."""
        return {"metrics": self.metrics(), "units": dict(METRIC_UNITS), "errors": self.errors(),
                "timing": self.timing(),
                "controller": {"name": self.config.name, "settings": self.config.settings.to_dict(),
                               "source": self.config.source or self.config.name,
                               "provenance": dict(self.config.provenance)},
                "plant": self.plant, "model": self.params.MODEL, "scenario": self.scenario.name,
                "duration": self.scenario.duration, "mass": self.mass, "model_mass": self.model_mass,
                "sensors": self.sensors, "seed": self.seed, "status": self.status_counts(),
                "success": self.success, "message": self.message}


def _plant_name(plant) -> str:
    if isinstance(plant, PlantParameters):
        return plant.MODEL
    return str(plant)


def run_scenario(plant, controller, scenario: "str | Scenario" = "multistep", *, mass: float | None = None,
                 sensors: str = "ideal", seed: int = 0, native: bool | None = None,
                 duration: float | None = None) -> RunResult:
    """Run ``controller`` on ``plant`` through ``scenario`` closed loop.

    plant      : preset name, plant TOML path or parameter set — the nominal plant, which the
                 controller is built from
    controller : controller name (default settings), config TOML path or :class:`ControllerConfig`
    scenario   : scenario name or :class:`~pneumaopt.scenarios.Scenario`
    mass       : moving mass [kg] of the simulated plant (default: the scenario's override, else the
                 plant's own); the controller keeps the nominal plant's
    sensors    : ``"ideal"`` or ``"bench"``; ``seed`` seeds the bench's noise
    native     : passed to the :class:`~pneumaopt.simulation.Simulator`
    duration   : run only the first ``duration`` seconds of the scenario (e.g. a short run of the
                 slow MI-MPC reference); default the scenario's whole duration

    Raises :class:`ConfigError` for a scenario outside the stroke or a controller that cannot be
    loaded or built for the plant.  A diverged run is returned with ``success`` False.
    """
    params = load_plant(plant)
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(sc, Scenario):
        raise DataError(f"scenario must be a scenario name or a Scenario, got {type(scenario).__name__}.")
    if mass is not None:
        sc = sc.with_mass(mass)
    length = sc.duration
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0 < duration <= sc.duration:
            raise ConfigError(f"duration must be a number of seconds in (0, {sc.duration:g}] (the scenario "
                              f"'{sc.name}' lasts {sc.duration:g} s), got {duration!r}.")
        length = float(duration)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(f"seed must be an integer, got {seed!r}.")
    sens = sensor_model(sensors, int(seed))
    sc.check(params)
    config = resolve_controller(controller)
    ctrl = config.build(params)                 # the nominal plant: the controller's model
    simulated = sc.plant(params)                # the plant with the mass override
    sim = Simulator(simulated, sensors=sens, native=native)
    t0 = time.perf_counter()
    res = sim.run_closed_loop(ctrl, lambda t: sc.reference(t, simulated), length,
                              y0=sc.initial_position(simulated))
    wall = time.perf_counter() - t0
    model_mass = float(getattr(getattr(ctrl, "params", None), "mass", params.mass))
    return RunResult(plant=_plant_name(plant), params=params, scenario=sc, config=config, sensors=sensors,
                     seed=int(seed), mass=float(simulated.mass), model_mass=model_mass, result=res, wall_s=wall,
                     controller=ctrl)


# ---- orderings ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Ordering:
    """A claim of a seed that one controller beats another on a metric, checked on our runs.

    claim  : the claim in words; ``source`` where the seed makes it
    metric : the metric key; ``better``/``worse``: the controllers; ``case``: where it was checked
    values : (better's value, worse's value); ``holds``: None when a value is undefined
    """

    claim: str
    source: str
    metric: str
    better: str
    worse: str
    case: str
    values: tuple[float, float]
    holds: bool | None

    @property
    def verdict(self) -> str:
        return "not evaluated" if self.holds is None else ("holds" if self.holds else "does not hold")

    def text(self) -> str:
        unit = {**METRIC_UNITS, **ERROR_UNITS}.get(self.metric, "")
        a, b = self.values
        rel = "<" if self.holds else (">=" if self.holds is False else "?")
        return (f"{self.claim} [{self.case}]: {self.verdict} ({_label(self.better)} {a:.4g} {rel} "
                f"{_label(self.worse)} {b:.4g} {unit})")

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.claim, "source": self.source, "metric": self.metric, "better": self.better,
                "worse": self.worse, "case": self.case, "values": list(self.values), "holds": self.holds,
                "verdict": self.verdict}


def _ordering(claim, source, metric, better, worse, case, a, b) -> Ordering:
    holds = None if (math.isnan(a) or math.isnan(b)) else bool(a < b)
    return Ordering(claim, source, metric, better, worse, case, (float(a), float(b)), holds)


# ---- tables ---------------------------------------------------------------------------------------
@dataclasses.dataclass
class TableResult:
    """One comparison table: rows (a pandas DataFrame, one row per run), the runs, the orderings,
    per-controller timing and the files written.

    name     : ``"table2_qi2019"`` or ``"table3_lin2021"``; ``title`` and ``source`` describe it
    rows     : DataFrame with our metrics beside the paper's (``<metric>_paper``), timing, statuses
    timing   : DataFrame, one row per controller: steps, step_us_median/p99/max over all its steps,
               throughput [simulated s per wall s] over all its runs
    files    : name -> path of the files written (``csv``, ``figure``, ``log:<case>``)
    """

    name: str
    title: str
    source: str
    rows: Any
    runs: list[RunResult]
    orderings: list[Ordering]
    timing: Any
    files: dict[str, Path]
    sensors: str

    @property
    def success(self) -> bool:
        return all(r.success for r in self.runs)

    def failures(self) -> list[str]:
        return [f"{r.config.name} on {r.scenario.label}: {r.message}" for r in self.runs if not r.success]

    def format(self) -> str:
        """The table as text: paper beside simulation, the orderings, and the timing."""
        if self.name.startswith("table2"):
            body = _format_table2(self.rows)
        else:
            body = _format_table3(self.rows)
        lines = [self.title, f"paper: {self.source}",
                 f"sim:   this simulation, sensors {self.sensors}, each controller's default settings, controller "
                 f"model at the nominal mass", "", body, "", "Orderings claimed by the seed (checked on the simulation):"]
        lines += [f"  {o.text()}" for o in self.orderings] or ["  (none: their controllers were not all run)"]
        lines += ["", "Compute time per controller step and closed-loop throughput:", _format_timing(self.timing)]
        if self.files:
            lines += ["", "Files: " + ", ".join(str(v) for k, v in self.files.items() if not k.startswith("log:"))
                      + (f" and {sum(k.startswith('log:') for k in self.files)} run logs in "
                         f"{next((v.parent for k, v in self.files.items() if k.startswith('log:')), '')}"
                         if any(k.startswith("log:") for k in self.files) else "")]
        for f in self.failures():
            lines.append(f"FAILED: {f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "source": self.source, "sensors": self.sensors,
                "success": self.success, "failures": self.failures(),
                "rows": self.rows.to_dict(orient="records"),
                "orderings": [o.to_dict() for o in self.orderings],
                "timing": self.timing.to_dict(orient="records"),
                "files": {k: str(v) for k, v in self.files.items()}}


def _fmt(x, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}"


def _grid(header: list[list[str]], rows: list[list[str]], left: int = 2) -> str:
    """A text table; the first ``left`` columns are left-aligned, the others right-aligned."""
    allrows = header + rows
    widths = [max(len(r[i]) for r in allrows) for i in range(len(allrows[0]))]
    out = []
    for r in allrows:
        out.append("  ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
    out.insert(len(header), "  ".join("-" * w for w in widths))
    return "\n".join(out)


def _format_table2(rows) -> str:
    head1 = ["controller", "mass"]
    head2 = ["", "[kg]"]
    for m in TABLE2_METRICS:
        head1 += [f"{m.upper()} [{METRIC_UNITS[m]}]", ""]
        head2 += ["paper", "sim"]
    body = []
    for _, r in rows.iterrows():
        line = [_label(r["controller"]), f"{r['mass_kg']:g}"]
        for m in TABLE2_METRICS:
            line += [_fmt(r[f"{m}_paper"]), _fmt(r[m])]
        body.append(line)
    return _grid([head1, head2], body)


def _format_table3(rows) -> str:
    steps = rows[rows["scenario"] == "step30"]
    sines = rows[rows["scenario"] != "step30"]
    parts = []
    if len(steps):
        head1, head2 = ["controller", "scenario"], ["", ""]
        for m, title in (("rise", "rise [s]"), ("os_pct", "OS [%]"), ("sse", "SSE [mm]")):
            head1 += [title, ""]
            head2 += ["paper", "sim"]
        head1 += ["OS [mm]", "SPS [1/s]"]
        head2 += ["sim", "sim"]
        body = []
        for _, r in steps.iterrows():
            line = [_label(r["controller"]), r["scenario"]]
            for m in ("rise", "os_pct", "sse"):
                line += [_fmt(r[f"{m}_paper"]), _fmt(r[m])]
            line += [_fmt(r["os"]), _fmt(r["sps"])]
            body.append(line)
        parts.append(_grid([head1, head2], body))
    if len(sines):
        head1 = ["controller", "scenario", "settings", "RMSE [mm]", "max|e| [mm]", "", "mean|e| [mm]", "", "SPS [1/s]"]
        head2 = ["", "", "", "sim", "paper", "sim", "paper", "sim", "sim"]
        body = []
        for _, r in sines.iterrows():
            body.append([_label(r["controller"]), r["scenario"], r["settings"], _fmt(r["rmse"]),
                         _fmt(r["max_abs_e_paper"]), _fmt(r["max_abs_e"]), _fmt(r["mean_abs_e_paper"]),
                         _fmt(r["mean_abs_e"]), _fmt(r["sps"])])
        text = _grid([head1, head2], body, left=3)
        notes = sorted({r["paper_note"] for _, r in sines.iterrows() if r["paper_note"]})
        parts.append(text + "".join(f"\n  paper values: {n}" for n in notes))
    return "\n\n".join(parts)


def _format_timing(timing) -> str:
    head = [["controller", "steps", "median [us]", "p99 [us]", "max [us]", "throughput [sim s/wall s]"]]
    body = []
    for _, r in timing.iterrows():
        body.append([_label(r["controller"]), f"{int(r['steps'])}", _fmt(r["step_us_median"], 3),
                     _fmt(r["step_us_p99"], 3), _fmt(r["step_us_max"], 3), _fmt(r["throughput"], 3)])
    return _grid(head, body, left=1)


def _timing_frame(runs: Sequence[RunResult]):
    import pandas as pd
    out = []
    names = list(dict.fromkeys(r.config.name for r in runs))
    for name in names:
        mine = [r for r in runs if r.config.name == name]
        steps = np.concatenate([r.result.compute_s for r in mine if r.result.compute_s is not None] or [np.empty(0)])
        t = _timing(steps)
        sim_s = sum(r.timing()["simulated_s"] for r in mine)
        wall = sum(r.wall_s for r in mine)
        out.append({"controller": name, "steps": t["steps"], "step_us_median": t["step_us_median"],
                    "step_us_p99": t["step_us_p99"], "step_us_max": t["step_us_max"],
                    "throughput": sim_s / wall if wall > 0 else math.nan, "wall_s": wall})
    return pd.DataFrame(out, columns=["controller", "steps", "step_us_median", "step_us_p99", "step_us_max",
                                      "throughput", "wall_s"])


def _run_columns(run: RunResult) -> dict[str, Any]:
    """The columns every table has for a run: metrics, errors, timing, statuses, success."""
    t = run.timing()
    return {**run.metrics(), **run.errors(),
            "step_us_median": t["step_us_median"], "step_us_p99": t["step_us_p99"], "step_us_max": t["step_us_max"],
            "steps": t["steps"], "throughput": t["throughput"], "wall_s": t["wall_s"],
            "statuses": ";".join(f"{k}={v}" for k, v in run.status_counts().items()),
            "success": run.success, "message": run.message}


def _prepare_out(out) -> Path | None:
    if out is None:
        return None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise DataError(f"--out {str(path)!r} is a file; expected a directory for the tables, figures and logs. "
                        f"Give a directory path (it is created if missing).")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_logs(runs: Sequence[RunResult], keys: Sequence[str], folder: Path, files: dict[str, Path]) -> list[str]:
    from .logs import write_log
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for run, key in zip(runs, keys):
        log = run.log()
        if log is None:
            paths.append("")
            continue
        p = folder / f"{key}.csv"
        write_log(p, log)
        files[f"log:{key}"] = p
        paths.append(str(p))
    return paths


def _figure(panels: list[tuple[str, list[RunResult]]], path: Path, title: str) -> Path:
    """Position vs time, one panel per case, the controllers overlaid with the reference."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 2.2 + 2.6 * len(panels)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, squeeze=False)[:, 0]
    for ax, (name, runs) in zip(axes, panels):
        ref_drawn = False
        for k, run in enumerate(runs):
            res, n = run.result, run.n_valid
            if not ref_drawn:
                ax.plot(res.t, res.y_ref * 1e3, color="k", lw=1.0, ls="--", drawstyle="steps-post",
                        label="reference")
                ref_drawn = True
            ax.plot(res.t[:n], res.y[:n] * 1e3, color=f"C{k}", lw=1.2, label=_label(run.config.name)
                    + ("" if run.success else " (diverged)"))
        ax.set_ylabel("position [mm]")
        ax.set_title(name, fontsize="medium")
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    atomic.save_figure(fig, path, dpi=120)
    return path


def run_table2(*, masses: Sequence[float] = MASS_VARIANTS["qi2019"], controllers: Sequence[str] = TABLE2_CONTROLLERS,
               plant="qi2019", scenario: str = "multistep", sensors: str = "ideal", seed: int = 0,
               out=None, native: bool | None = None) -> TableResult:
    """Seed 001 Table 2 in simulation: each controller at each mass on ``multistep``.

    The controllers are built from the nominal plant (``plant`` as loaded, 2.14 kg for the preset);
    the simulator runs the plant at each of ``masses`` [kg] — the mass-mismatch experiment.  With
    ``out`` (a directory) writes ``table2_qi2019.csv``, ``table2_qi2019.png`` (the nominal case) and
    each run's log under ``logs/table2_qi2019/``.
    """
    import pandas as pd

    require_controllers(controllers)
    masses = [float(m) for m in masses]
    folder = _prepare_out(out)
    params = load_plant(plant)
    runs: list[RunResult] = []
    for mass in masses:
        for name in controllers:
            runs.append(run_scenario(plant, name, scenario, mass=mass, sensors=sensors, seed=seed, native=native))
    records = []
    for run in runs:
        paper = TABLE2_PAPER.get((run.config.name, round(run.mass, 2)), {}) if scenario == "multistep" else {}
        rec = {"controller": run.config.name, "scenario": run.scenario.name, "mass_kg": run.mass,
               "model_mass_kg": run.model_mass}
        cols = _run_columns(run)
        for m in TABLE2_METRICS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = paper.get(m, math.nan)
        rec.update({k: v for k, v in cols.items() if k not in rec})
        records.append(rec)
    rows = pd.DataFrame.from_records(records)
    orderings = []
    src = "seed 001 §5.2 and Table 2"
    for mass in masses:
        by = {r.config.name: r for r in runs if r.mass == mass}
        case = f"{mass:g} kg"
        m = {n: by[n].metrics() for n in by}
        if "dvmpc2" in m and "smc3" in m:
            for metric in ("itae", "rmse"):
                orderings.append(_ordering(f"DVMPC2 has a lower {metric.upper()} than SMC3", src, metric, "dvmpc2",
                                           "smc3", case, m["dvmpc2"][metric], m["smc3"][metric]))
        if "dvmpc2" in m and "dvmpc1" in m:
            orderings.append(_ordering("DVMPC2 has a lower SPS than DVMPC1", src, "sps", "dvmpc2", "dvmpc1", case,
                                       m["dvmpc2"]["sps"], m["dvmpc1"]["sps"]))
    name = "table2_qi2019"
    files: dict[str, Path] = {}
    if folder is not None:
        keys = [f"{r.config.name}_{r.mass:g}kg" for r in runs]
        rows["log"] = _write_logs(runs, keys, folder / "logs" / name, files)
        csv = folder / f"{name}.csv"
        atomic.write_text(csv, rows.to_csv(index=False))
        files["csv"] = csv
        nominal = [r for r in runs if math.isclose(r.mass, params.mass)] or [r for r in runs if r.mass == masses[0]]
        files["figure"] = _figure([(f"{scenario}, {nominal[0].mass:g} kg (nominal)", nominal)],
                                  folder / f"{name}.png", f"Seed 001 Table 2 in simulation ({params.MODEL})")
    title = f"Seed 001 Table 2 in simulation: {params.MODEL}, scenario {scenario}, masses " \
            f"{', '.join(f'{m:g}' for m in masses)} kg"
    return TableResult(name, title, TABLE2_SOURCE, rows, runs, orderings, _timing_frame(runs), files, sensors)


def run_table3(*, controllers: Sequence[str] = TABLE3_CONTROLLERS, scenarios: Sequence[str] = TABLE3_SCENARIOS,
               paper_settings: bool = True, plant="lin2021", sensors: str = "ideal", seed: int = 0, out=None,
               native: bool | None = None) -> TableResult:
    """Seed 000 Table 3 in simulation: each controller on ``step30`` (rise time, overshoot %, SSE)
    and on the sines (RMSE, max and mean |e|), on the nominal plant (1.2 kg for the preset).

    ``paper_settings``: add SMC-DS rows with the settings seed 000 used for its sines (module docs).
    With ``out`` writes ``table3_lin2021.csv``, ``table3_lin2021.png`` and the run logs under
    ``logs/table3_lin2021/``.
    """
    import pandas as pd

    require_controllers(controllers)
    for s in scenarios:
        get_scenario(s)
    folder = _prepare_out(out)
    params = load_plant(plant)
    cases: list[tuple[str, str, str, ControllerConfig]] = []   # (key, scenario, settings label, config)
    for scn in scenarios:
        for name in controllers:
            cfg = resolve_controller(name)
            cases.append((f"{name}_{scn}", scn, "defaults", cfg))
            if paper_settings and name == "smc-ds" and scn in SINE_PAPER_SETTINGS:
                label, values = SINE_PAPER_SETTINGS[scn]
                cases.append((f"{name}-paper_{scn}", scn, label,
                              ControllerConfig(name, cfg.settings.replace(**values), {}, f"{name} ({label})")))
    runs = [run_scenario(plant, cfg, scn, sensors=sensors, seed=seed, native=native) for _, scn, _, cfg in cases]
    records = []
    for (key, scn, label, cfg), run in zip(cases, runs):
        cols = _run_columns(run)
        step_paper = TABLE3_PAPER.get(cfg.name, {}) if scn == "step30" else {}
        sine_paper = SINE_PAPER.get((cfg.name, scn), {})
        rec = {"controller": cfg.name, "scenario": scn, "settings": label, "mass_kg": run.mass,
               "model_mass_kg": run.model_mass}
        for m in TABLE3_METRICS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = step_paper.get(m, math.nan)
        rec["rmse"] = cols["rmse"]
        for m in ERROR_KEYS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = sine_paper.get(m, math.nan)
        rec["paper_note"] = sine_paper.get("note", "") or ("seed 000 Table 3, experiment" if step_paper else "")
        rec.update({k: v for k, v in cols.items() if k not in rec})
        records.append(rec)
    rows = pd.DataFrame.from_records(records)
    orderings = []
    src = "seed 000 Table 3 and §5.1"
    step = {cfg.name: run for (_, scn, label, cfg), run in zip(cases, runs) if scn == "step30" and label == "defaults"}
    for better, worse in (("smc-ds", "pid-pwm"), ("pid-ds", "pid-pwm"), ("smc-ds", "pid-ds")):
        if better in step and worse in step:
            orderings.append(_ordering(f"{_label(better)} overshoots less than {_label(worse)}", src, "os_pct",
                                       better, worse, "step30", step[better].metrics()["os_pct"],
                                       step[worse].metrics()["os_pct"]))
    name = "table3_lin2021"
    files: dict[str, Path] = {}
    if folder is not None:
        rows["log"] = _write_logs(runs, [c[0] for c in cases], folder / "logs" / name, files)
        csv = folder / f"{name}.csv"
        atomic.write_text(csv, rows.to_csv(index=False))
        files["csv"] = csv
        panels = []
        for scn in scenarios:
            mine = [run for (_, s, label, _), run in zip(cases, runs) if s == scn and label == "defaults"]
            panels.append((f"{scn}, {params.mass:g} kg (nominal), default settings", mine))
        files["figure"] = _figure(panels, folder / f"{name}.png", f"Seed 000 Table 3 in simulation ({params.MODEL})")
    title = f"Seed 000 Table 3 in simulation: {params.MODEL}, scenarios {', '.join(scenarios)}, mass {params.mass:g} kg"
    return TableResult(name, title, TABLE3_SOURCE, rows, runs, orderings, _timing_frame(runs), files, sensors)


@dataclasses.dataclass
class CompareResult:
    """The tables of one ``pneumaopt compare``: ``tables`` (name -> :class:`TableResult`)."""

    tables: dict[str, TableResult]

    @property
    def success(self) -> bool:
        return all(t.success for t in self.tables.values())

    def failures(self) -> list[str]:
        return [f for t in self.tables.values() for f in t.failures()]

    def format(self) -> str:
        return ("\n\n" + "=" * 100 + "\n\n").join(t.format() for t in self.tables.values())

    def to_dict(self) -> dict[str, Any]:
        return {"tables": {k: t.to_dict() for k, t in self.tables.items()}, "success": self.success,
                "failures": self.failures()}


def compare(table: str = "all", *, out=None, sensors: str = "ideal", seed: int = 0,
            native: bool | None = None) -> CompareResult:
    """Run the comparison tables ``table`` (``"qi2019"``: seed 001 Table 2; ``"lin2021"``: seed 000
    Table 3; ``"all"``: both).  Every controller needed is checked before anything runs."""
    if table not in TABLES:
        raise ConfigError(f"unknown table {table!r}; expected one of {', '.join(TABLES)}." + suggest(str(table), TABLES))
    sensor_model(sensors, seed)
    wanted = TABLES[table]
    need = (TABLE2_CONTROLLERS if "table2" in wanted else ()) + (TABLE3_CONTROLLERS if "table3" in wanted else ())
    require_controllers(need)
    tables: dict[str, TableResult] = {}
    if "table2" in wanted:
        t = run_table2(sensors=sensors, seed=seed, out=out, native=native)
        tables[t.name] = t
    if "table3" in wanted:
        t = run_table3(sensors=sensors, seed=seed, out=out, native=native)
        tables[t.name] = t
    return CompareResult(tables)
