"""The controller protocol, settings objects, the velocity estimator and the controller registry.

A controller is built from a plant parameter set and a settings object, then::

    controller.reset(measurement, reference)     # at the start of a run
    command = controller.step(measurement)       # once per controller period

``period`` [s] is the controller's own period (a multiple of the sampling period).  ``step`` gets a
:class:`Measurement` — what a real bench measures at that instant, nothing else — and returns a
mode (1, 2, 3), four valve booleans, or an (m, 4) array of valve commands splitting its period into
m equal parts (for PWM-type controllers; each part must be at least the simulator's edge grid).
After each step, ``status`` holds a short text (``"ok"``, or e.g. ``"fallback"``), recorded per step
by the simulator together with the compute time of ``step``.

Settings are frozen dataclasses whose fields are declared with :func:`setting` (unit, source in the
papers, bounds); unknown keys are rejected with a suggestion, and they round-trip through TOML.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Protocol, runtime_checkable

import tomli_w

from ..errors import ConfigError, suggest
from ..fieldset import FieldSet, number
from ..registry import Registry


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One sample of the bench's sensors.

    t     : float — time [s]
    y     : float — measured position [m] from the chamber-A end
    pa    : float — measured chamber A pressure [Pa abs]
    pb    : float — measured chamber B pressure [Pa abs]
    ps    : float — measured supply pressure [Pa abs] (the plant's supply when not measured)
    y_ref : float — the reference position at ``t`` [m]
    """

    t: float
    y: float
    pa: float
    pb: float
    ps: float
    y_ref: float


@runtime_checkable
class Controller(Protocol):
    """What the closed-loop simulator needs of a controller."""

    period: float
    status: str

    def reset(self, measurement: Measurement, reference: Callable[[float], float] | None = None) -> None:
        """Forget all history; ``reference(t)`` [m] (vectorised) may be used for preview."""

    def step(self, measurement: Measurement):
        """The command for the period starting at ``measurement.t``."""


# ---- settings ------------------------------------------------------------------------------------
def setting(default, unit: str, source: str, doc: str, *, low: float | None = None,
            high: float | None = None, strict: bool = False, integer: bool = False):
    """Declare one controller setting: its default (the paper's value), unit, source, meaning and
    valid range (see :func:`pneumaopt.fieldset.number`)."""
    return number(default, unit, source, doc, low=low, high=high, strict=strict, integer=integer)


@dataclasses.dataclass(frozen=True)
class Settings(FieldSet):
    """Base of the controllers' settings; subclasses set ``CONTROLLER`` and declare fields."""

    KIND: ClassVar[str] = "setting"
    CONTROLLER: ClassVar[str] = ""

    @classmethod
    def owner(cls) -> str:
        return f"controller '{cls.CONTROLLER}'"


# ---- velocity estimation ---------------------------------------------------------------------------
class BackwardDifference:
    """Velocity from the measured position by the backward difference of Qi, Bone & Zhang 2019, Algorithm 1,
    step 1: ``v̂(t_k) = (y(t_k) − y(t_k − T)) / T`` with ``T`` the controller period.  With the 0.01 mm
    encoder at 1 kHz its resolution is 10 mm/s.  The first call (no previous sample) gives 0."""

    def __init__(self, period: float):
        self.period = period
        self._y = None

    def reset(self, y: float) -> None:
        self._y = y

    def __call__(self, y: float) -> float:
        v = 0.0 if self._y is None else (y - self._y) / self.period
        self._y = y
        return v


# ---- the base class and the registry ---------------------------------------------------------------
class ControllerBase:
    """Common plumbing: plant parameters, settings, ``period`` and ``status``."""

    name: ClassVar[str] = ""
    settings_cls: ClassVar[type[Settings]] = Settings

    def __init__(self, params, settings: Settings | Mapping[str, Any] | None = None):
        self.params = params
        if settings is None:
            settings = self.settings_cls()
        elif isinstance(settings, Mapping):
            settings = self.settings_cls.from_dict(settings)
        elif not isinstance(settings, self.settings_cls):
            raise ConfigError(f"controller '{self.name}' takes {self.settings_cls.__name__}, got "
                              f"{type(settings).__name__}.")
        self.settings = settings
        self.status = "ok"
        self.period = float(getattr(settings, "period", 1e-3))

    def reset(self, measurement: Measurement, reference=None) -> None:
        self.status = "ok"

    def step(self, measurement: Measurement):  # pragma: no cover - interface
        raise NotImplementedError

    def step_warnings(self, counts: Mapping[str, int]) -> list[str]:
        """Sentences for a run's summary about its step statuses (``counts``: how many steps
        reported each), for statuses a reader must not miss in the counts; none by default."""
        return []


#: controller name -> "module:Class" (imported on first use: one module per controller)
REGISTRY = Registry("controller", {
    "relay": "pneumaopt.controllers.relay:Relay",
    "smc3": "pneumaopt.controllers.smc3:SMC3",
    "smc7": "pneumaopt.controllers.smc7:SMC7",
    "mbc7": "pneumaopt.controllers.mbc7:MBC7",
    "dvmpc1": "pneumaopt.controllers.dvmpc1:DVMPC1",
    "dvmpc2": "pneumaopt.controllers.dvmpc2:DVMPC2",
    "smc-ds": "pneumaopt.controllers.smc_ds:SMCDS",
    "pid-ds": "pneumaopt.controllers.pid_ds:PIDDS",
    "pid-pwm": "pneumaopt.controllers.pid_pwm:PIDPWM",
    "mimpc": "pneumaopt.controllers.mimpc:MIMPC",
})

#: add a controller (``target`` = "package.module:Class")
register = REGISTRY.register


def controller_class(name: str):
    """The class of controller ``name``."""
    return REGISTRY.load(name)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """A controller config: its name and settings (and, for exported configs, provenance)."""

    name: str
    settings: Settings
    provenance: dict = dataclasses.field(default_factory=dict)
    source: str = ""

    def build(self, params):
        return controller_class(self.name)(params, self.settings)

    def to_toml(self) -> str:
        doc: dict[str, Any] = {"controller": {"name": self.name, "settings": self.settings.to_dict()}}
        if self.provenance:
            doc["provenance"] = dict(self.provenance)
        return tomli_w.dumps(doc)


def parse_controller_toml(text: str, where: str) -> ControllerConfig:
    """Parse a controller config: ``[controller] name = "..."`` and a ``settings`` table."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc}). A controller config holds [controller] with "
                          f"name = \"smc3\" and a settings table.") from None
    for k in doc:
        if k not in ("controller", "provenance"):
            raise ConfigError(f"{where}: unknown top-level key '{k}'." + suggest(k, ("controller", "provenance")))
    ctrl = doc.get("controller")
    if not isinstance(ctrl, dict) or "name" not in ctrl:
        raise ConfigError(f"{where}: missing [controller] table with a name, e.g. [controller] name = \"dvmpc2\".")
    for k in ctrl:
        if k not in ("name", "settings"):
            raise ConfigError(f"{where}: unknown key '{k}' in [controller]." + suggest(k, ("name", "settings")))
    cls = controller_class(str(ctrl["name"]))
    values = ctrl.get("settings", {})
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: [controller] settings must be a table of key = number.")
    try:
        settings = cls.settings_cls.from_dict(values, where=where)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    return ControllerConfig(str(ctrl["name"]), settings, dict(doc.get("provenance", {})), where)


def load_controller(spec, params=None) -> ControllerConfig:
    """A controller config from a name (default settings) or a TOML file path."""
    text = str(spec)
    if text in REGISTRY:
        return ControllerConfig(text, controller_class(text).settings_cls(), {}, text)
    path = Path(text)
    if path.suffix.lower() == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"controller config '{path}' does not exist. Give a controller name "
                              f"({', '.join(sorted(REGISTRY))}) or a config TOML file.")
        return parse_controller_toml(path.read_text(encoding="utf-8"), str(path))
    raise ConfigError(f"unknown controller {text!r}: neither a controller name nor a .toml file." + suggest(text, REGISTRY))
