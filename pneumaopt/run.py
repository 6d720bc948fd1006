"""The closed-loop run of a named scenario: where a plant, a controller, sensors and a scenario meet.

:func:`run_scenario` is behind ``pneumaopt simulate``; the comparison tables
(:mod:`pneumaopt.compare`) and the tuning evaluations run it too.

One run (:func:`run_scenario`)
------------------------------
The controller is built from the plant parameters **as loaded** (the nominal plant); the simulator
runs the plant with the scenario's mass override applied (:meth:`Scenario.plant`).  This is the
mass-mismatch experiment of Qi, Bone & Zhang 2019, Table 2 and Lin et al. 2021, §5.3: the controllers keep the model and
settings of the nominal mass (docs/design.md §7).  Both masses are recorded (:attr:`RunResult.mass`, the
simulated plant's; :attr:`RunResult.model_mass`, the one in the controller's model).  The run starts
at rest at the scenario's start position with both chambers at P0 and lasts the scenario's
duration; a scenario that leaves the plant's stroke is a :class:`~pneumaopt.errors.ConfigError`.

Timing: ``step_us_*`` are the median, 99th percentile and maximum of the wall time of each
``controller.step`` call [µs] (:attr:`SimResult.compute_s`); ``throughput`` is the simulated time
divided by the wall time of the whole closed loop (plant integration, sensors and controller)
[simulated s per wall s].  Both depend on the machine; they are reported, never compared.

The tracking errors ``max_abs_e`` and ``mean_abs_e`` [mm] are the largest and the mean of
``|y_ref − y|`` over the whole run (the measured position, as for every metric); Lin et al. 2021, §3.4
quotes them ("maximum error", "average error") for its 0.2 Hz sine.

A run that diverges keeps what was computed: :meth:`RunResult.log` holds the samples before the
first non-finite state, the metrics are NaN and :attr:`RunResult.success` is False.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from collections import Counter
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from . import __version__
from .controllers.base import REGISTRY, ControllerConfig, controller_class, load_controller
from .errors import ConfigError, DataError, suggest
from .flags import run_flags
from .metrics import METRIC_KEYS, METRIC_UNITS
from .params import PlantParameters, load_plant, plant_sha256
from .results import Result, StatusTable, fmt
from .scenarios import Scenario, get_scenario
from .sensors import IDEAL, SensorModel
from .simulation import SimResult, Simulator

__all__ = ["SENSORS", "ERROR_KEYS", "ERROR_UNITS", "RUN_STATUS", "RunResult", "sensor_model", "resolve_controller",
           "require_controllers", "run_scenario", "step_timing"]

#: the sensor models by name (``--sensors``)
SENSORS = ("ideal", "bench")

#: the tracking-error keys added to the metrics of docs/design.md §6 [mm]
ERROR_KEYS = ("max_abs_e", "mean_abs_e")
ERROR_UNITS = {"max_abs_e": "mm", "mean_abs_e": "mm"}


def sensor_model(name: str, seed: int = 0) -> SensorModel:
    """The sensor model called ``name`` (``"ideal"`` or ``"bench"``, Qi, Bone & Zhang 2019, §5.1) with noise seed ``seed``."""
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


def step_timing(compute_s: np.ndarray | None) -> dict[str, float]:
    """Median, 99th percentile and maximum [µs] of per-step compute times [s], and their count."""
    if compute_s is None or compute_s.size == 0:
        return {"step_us_median": math.nan, "step_us_p99": math.nan, "step_us_max": math.nan, "steps": 0}
    us = np.asarray(compute_s, dtype=float) * 1e6
    return {"step_us_median": float(np.median(us)), "step_us_p99": float(np.percentile(us, 99)),
            "step_us_max": float(np.max(us)), "steps": int(us.size)}


def step_time_text(us: float) -> str:
    """A compute time given in µs, in the unit that reads best: "41.2 us", "3.86 ms", "386 ms", "1.02 s"."""
    if us is None or not math.isfinite(us):
        return "-"
    if us < 1e3:
        return f"{us:.3g} us"
    if us < 1e6:
        return f"{us / 1e3:.3g} ms"
    return f"{us / 1e6:.3g} s"


# ---- one run --------------------------------------------------------------------------------------
#: the status words of a :class:`RunResult` (add a row for a new outcome of a run)
RUN_STATUS = StatusTable("run", {
    "ok": (True, "the run reached the end of the scenario"),
    "diverged": (False, "the simulation diverged; the metrics are NaN and the log holds the samples before it"),
    "interrupted": (False, "stopped by Ctrl-C or SIGTERM; the log holds the samples before it"),
    # the flags of pneumaopt.flags: the run ended, but is not what a servo run is for
    "no motion": (False, "the reference asks for a move but the piston never moves"),
    "end-stop contact": (False, "the piston hits an end of the stroke that the reference does not ask for"),
    "not settled": (False, "the run ends on a constant reference with the piston still moving"),
})


@dataclasses.dataclass
class RunResult(Result):
    """One closed-loop run of a scenario (``success``, ``status`` a word of :data:`RUN_STATUS`,
    ``message``, :meth:`to_dict`, :meth:`format`).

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
    duration   : the simulated length [s] when only the first seconds of the scenario ran
                 (``--duration``); None for the whole scenario (see :attr:`length`)
    warnings   : sentences about the run that do not stop it (a config tuned on another plant:
                 :func:`plant_mismatch`; steps the controller says were not what it promises, e.g.
                 MI-MPC solves stopped by their time limit: ``step_warnings`` of the controller)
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
    duration: float | None = None
    warnings: list = dataclasses.field(default_factory=list)

    @property
    def length(self) -> float:
        """The simulated length [s]: :attr:`duration`, else the scenario's."""
        return float(self.scenario.duration if self.duration is None else self.duration)

    @property
    def span(self) -> str:
        """The run's length in words: ``"4 s"``, or ``"first 1 s of 4 s"`` for a shortened run."""
        if self.duration is None or self.duration == self.scenario.duration:
            return f"{self.scenario.duration:g} s"
        return f"first {self.duration:g} s of {self.scenario.duration:g} s"

    STATUS = RUN_STATUS

    @property
    def status(self) -> str:
        """The run's status word: the simulation's when it stopped early (``diverged``,
        ``interrupted``), else the first of :attr:`flags` (``no motion``...), else ``ok``."""
        if self.diverged:
            return self.result.status
        return self.flags[0].word if self.flags else "ok"

    @property
    def diverged(self) -> bool:
        """The simulation stopped early (a non-finite state; or an interrupted run's samples)."""
        return not bool(self.result.success)

    @functools.cached_property
    def flags(self) -> list:
        """The run's status words (:mod:`pneumaopt.flags`: "no motion", "end-stop contact", "not
        settled"), each a :class:`~pneumaopt.flags.RunFlag`; empty for a good or a diverged run."""
        if self.diverged or self.result.y_ref is None:
            return []
        res = self.result
        return run_flags(res.t, res.x[:, 0], res.x[:, 1], res.y_ref, float(self.params.stroke),
                         settling=self.duration is None or self.duration >= self.scenario.duration)

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def run_status(self) -> str:
        """The same word as :attr:`status` (the name of its column in the comparison tables)."""
        return self.status

    @property
    def message(self) -> str:
        if self.diverged:
            return self.result.message
        return "; ".join(f.text() for f in self.flags) or self.result.message

    @property
    def n_valid(self) -> int:
        """Number of samples before the first diverged state (all of them for a good run)."""
        return self.result.n_valid

    def metrics(self) -> dict[str, float]:
        """The metrics of docs/design.md §6 (:meth:`SimResult.metrics`); all NaN for a diverged run (a
        flagged run has its metrics: they are what happened)."""
        if self.diverged:
            return {k: math.nan for k in METRIC_KEYS}
        return self.result.metrics()

    def errors(self) -> dict[str, float]:
        """``max_abs_e`` and ``mean_abs_e`` [mm] over the whole run (NaN for a diverged run)."""
        if self.diverged:
            return {k: math.nan for k in ERROR_KEYS}
        e = np.abs(self.result.y_ref - self.result.y) * 1e3
        return {"max_abs_e": float(e.max()), "mean_abs_e": float(e.mean())}

    def timing(self) -> dict[str, float]:
        """Per-step compute times [µs] and the closed-loop throughput [simulated s per wall s]."""
        out = step_timing(self.result.compute_s)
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
                "scenario": self.scenario.name, "duration_s": repr(self.length),
                "scenario_duration_s": repr(float(self.scenario.duration)),
                "mass_kg": repr(self.mass), "controller_model_mass_kg": repr(self.model_mass),
                "sensors": self.sensors, "seed": str(self.seed),
                "sampling_period_s": repr(float(pr.t[1] - pr.t[0]) if pr.t.size > 1 else 1e-3),
                "status": "ok" if self.success else self.message}
        return meta

    def log(self):
        """The run as a :class:`~pneumaopt.logs.Log` (docs/design.md §4 columns, plus ``mode`` when every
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
                 f"{self.scenario.name} ({self.span}), moving mass {self.mass:g} kg (controller "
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
        lines.append(f"  {'controller step':<22} median {step_time_text(t['step_us_median'])}, p99 "
                     f"{step_time_text(t['step_us_p99'])}, max {step_time_text(t['step_us_max'])} over {t['steps']} calls")
        lines.append(f"  {'throughput':<22} {fmt(t['throughput'], 3)} simulated s per wall s")
        lines.append(f"  {'statuses':<22} " + ", ".join(f"{k} {v}" for k, v in self.status_counts().items()))
        if hasattr(self.controller, "bundle_report"):
            lines += self.controller.format_report(self)
        lines += [f"  warning: {w}" for w in self.warnings]
        for f in self.flags:
            lines.append(f"  FLAGGED: {f.text()}")
        if self.diverged:
            lines.append(f"  FAILED: {self.message}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The run as plain data (what ``pneumaopt simulate --json`` prints); ``statuses`` counts the
        controller's step statuses."""
        return {"metrics": self.metrics(), "units": dict(METRIC_UNITS), "errors": self.errors(),
                "timing": self.timing(),
                "controller": {"name": self.config.name, "settings": self.config.settings.to_dict(),
                               "source": self.config.source or self.config.name,
                               "provenance": dict(self.config.provenance)},
                "plant": self.plant, "model": self.params.MODEL, "scenario": self.scenario.name,
                "duration": self.length, "scenario_duration": float(self.scenario.duration), "mass": self.mass,
                "model_mass": self.model_mass, "sensors": self.sensors, "seed": self.seed,
                "statuses": self.status_counts(), **self.result_fields(), "warnings": list(self.warnings),
                "run_status": self.run_status, "flags": [f.to_dict() for f in self.flags],
                **({"bundle": self.controller.bundle_report(self)} if hasattr(self.controller, "bundle_report") else {})}


def plant_mismatch(config: ControllerConfig, params: PlantParameters, plant: str) -> str:
    """A warning when ``config`` was tuned on another plant than ``params`` ("" otherwise).

    A tuned config records the plant it was tuned on (provenance ``plant``, ``plant_model``,
    ``plant_sha256``, ``plant_parameters``: see :mod:`tuning.export`); its metrics and constraint
    values hold for that plant only.  Running it on another plant is a legitimate experiment (the
    robustness of a tuned config on a fitted or perturbed plant, as the mass-mismatch runs are),
    so this is a warning, never a refusal — but never silent: it names the parameters that differ.
    """
    prov = config.provenance or {}
    recorded = prov.get("plant_sha256")
    if not isinstance(recorded, str) or not recorded:
        return ""
    here = plant_sha256(params.MODEL, params.to_dict())
    if recorded == here:
        return ""
    old_model = str(prov.get("plant_model", "?"))
    if old_model != params.MODEL:
        diff = f"the model differs ({old_model} vs {params.MODEL})"
    else:
        old = prov.get("plant_parameters") or {}
        keys = [k for k, v in params.to_dict().items() if k in old and old[k] != v]
        diff = ("its parameters differ: " + ", ".join(f"{k} {old[k]!r} vs {params.to_dict()[k]!r}" for k in keys[:4])
                + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")) if keys else "its parameters differ"
    limits = prov.get("constraints") or {}
    met = [f"{k} with {v:.4g}" for k, v in limits.items() if isinstance(v, (int, float))]
    held = (f"; it met {', '.join(met)} on that plant, which need not hold here" if met
            else "; its recorded metrics hold for that plant only")
    return (f"controller config {config.source or config.name} was tuned on plant {prov.get('plant', '?')!r} "
            f"(sha256 {recorded[:12]}), not on {plant!r} (sha256 {here[:12]}): {diff}{held}")


def _is_bundle(spec) -> bool:
    """True for an export folder (``pneumaopt export``: a folder holding ``bundle.json``)."""
    try:
        path = Path(spec)
        return path.is_dir() and (path / "bundle.json").is_file()
    except (OSError, ValueError):
        return False


def _step_warnings(ctrl, res) -> list[str]:
    """The controller's sentences about the run's step statuses (:meth:`ControllerBase.step_warnings`)."""
    hook = getattr(ctrl, "step_warnings", None)
    return list(hook(Counter(res.statuses or []))) if hook is not None else []


def _plant_name(plant) -> str:
    if isinstance(plant, PlantParameters):
        return plant.MODEL
    return str(plant)


def run_scenario(plant, controller, scenario: "str | Scenario" = "multistep", *, mass: float | None = None,
                 sensors: str = "ideal", seed: int = 0, native: bool | None = None,
                 duration: float | None = None, progress=None) -> RunResult:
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
    progress   : ``progress(t, duration)`` [s] after each controller step (slow controllers)

    Ctrl-C or SIGTERM raises :class:`~pneumaopt.interrupt.Interrupted` with the samples before it
    as ``exc.run`` (a :class:`RunResult` with ``success`` False), when there are any.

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
    if isinstance(controller, (str, Path)) and Path(controller).is_dir() and not _is_bundle(controller):
        raise ConfigError(f"controller folder '{controller}' holds no bundle.json, so it is not an export folder. "
                          f"Give a controller name, a config TOML, or a folder written by 'pneumaopt export'.")
    if isinstance(controller, (str, Path)) and _is_bundle(controller):
        from .export.loop import BundleController   # an export folder: the compiled C in the loop
        ctrl = BundleController(controller, params)
        config = ctrl.config
    else:
        config = resolve_controller(controller)
        ctrl = config.build(params)             # the nominal plant: the controller's model
    simulated = sc.plant(params)                # the plant with the mass override
    sim = Simulator(simulated, sensors=sens, native=native)
    t0 = time.perf_counter()
    model_mass = float(getattr(getattr(ctrl, "params", None), "mass", params.mass))

    def result(res):
        return RunResult(plant=_plant_name(plant), params=params, scenario=sc, config=config, sensors=sensors,
                         seed=int(seed), mass=float(simulated.mass), model_mass=model_mass, result=res,
                         wall_s=time.perf_counter() - t0, controller=ctrl,
                         duration=None if duration is None else length,
                         warnings=list(warnings) + _step_warnings(ctrl, res))
    mismatch = plant_mismatch(config, params, _plant_name(plant))
    warnings = [mismatch] if mismatch else []
    try:
        res = sim.run_closed_loop(ctrl, lambda t: sc.reference(t, simulated), length,
                                  y0=sc.initial_position(simulated), progress=progress)
    except KeyboardInterrupt as exc:
        if getattr(exc, "partial", None) is not None:
            exc.run = result(exc.partial)
        raise
    return result(res)
