"""Named test scenarios: reference trajectories, start positions and mass variants (docs/design.md §7).

A :class:`Scenario` is data: a name, a duration, a start position, the reference as data
(:class:`Steps` or :class:`Sine`) and an optional mass override.  It never simulates; it answers
questions about itself given a plant parameter set (the reference at given times, the start
position, the plant with its mass applied, whether it fits the plant's stroke).  Every scenario
starts at rest with both chambers at atmospheric pressure P0.  Positions are in m from the
chamber-A end (``0 <= y <= stroke``); "mid" means ``stroke / 2``.

=============  =======  ==========  ==============================================================
name           plant    duration    reference
=============  =======  ==========  ==============================================================
``multistep``  qi2019   4 s         start 0.2 m; 0.4 m from 0 s, 0.2 m from 1 s, 0.3 m from 2 s,
                                    0.31 m from 3 s (Qi, Bone & Zhang 2019, Fig. 3)
``step30``     lin2021  2 s         start mid; mid + 30 mm from 0 s (Lin et al. 2021, Figs. 6, 10)
``randsteps``  lin2021  12 s        start mid; a new reference every 1.5 s, drawn in
                                    [−25, +35] mm about mid (Lin et al. 2021, Fig. 11)
``sine02``     lin2021  10 s        start mid; mid + 30 mm · sin(2π · 0.2 Hz · t) (Lin et al. 2021, Fig. 7)
``sine1``      lin2021  5 s         start mid; mid + 30 mm · sin(2π · 1 Hz · t) (Lin et al. 2021, Fig. 12)
=============  =======  ==========  ==============================================================

The "plant" column is the plant the paper ran the scenario on; any plant whose stroke contains the
reference may run it (:meth:`Scenario.check`).

Decisions where docs/design.md §7 is silent
-----------------------------------
* The sines start at rest at mid-stroke with zero phase: ``y_ref = mid + 0.03·sin(2π f t)``, so the
  reference starts where the piston is, moving in +y.
* ``randsteps``: 8 references, at t = 0, 1.5, ..., 10.5 s, drawn by :func:`random_steps` with
  ``numpy.random.default_rng(RANDSTEPS_SEED)`` (``RANDSTEPS_SEED = 2021``), uniform in
  [−25, +35] mm about mid, rounded to 0.1 mm, and redrawn while a value is less than 10 mm from
  the previous one (the first from the start position) so that every segment is a real step.
  The values are computed once at import and stored in the scenario as data.
* A step at ``t_s`` takes effect at every sample time ``t >= t_s − 1e-9 s`` (guards against float
  rounding of k·Ts); before 0 the reference holds its first value, after the duration its last.
* :meth:`Scenario.times` gives ``k·Ts`` for the integers ``k`` with ``k·Ts < duration`` (counted in
  integer arithmetic, each time computed as a product: no accumulated drift).
* Mass variants (:data:`MASS_VARIANTS`) are recorded as data; ``with_mass`` accepts any mass > 0.
  The lin2021 preset's nominal mass is 1.2 kg (Lin et al. 2021, §5.1); its payload tests use 1.25, 3.25
  and 5.25 kg (Lin et al. 2021, §5.3).
"""
from __future__ import annotations

import dataclasses
import math
import types
from typing import Mapping, Union

import numpy as np

from .errors import ConfigError, DataError, suggest

#: the start position / reference origin meaning ``stroke / 2``
MID = "mid"

#: the numpy seed of ``randsteps`` (``numpy.random.default_rng(RANDSTEPS_SEED)``)
RANDSTEPS_SEED = 2021

#: the masses [kg] each seed tests: nominal first (Qi, Bone & Zhang 2019, Table 2; Lin et al. 2021, §5.3)
MASS_VARIANTS: Mapping[str, tuple[float, ...]] = types.MappingProxyType(
    {"qi2019": (2.14, 3.36, 0.95), "lin2021": (1.25, 3.25, 5.25)})

#: tolerance on step times when comparing with sample times [s]
TIME_TOL = 1e-9

_ORIGINS = ("zero", MID)


def _finite(name: str, value, *, positive: bool = False, nonneg: bool = False) -> float:
    """``value`` as a float; ``name`` says what it is (it may hold quotes of its own: the scenario's name)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number, got {value!r}.")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value!r}.")
    if positive and value <= 0:
        raise ConfigError(f"{name} must be > 0, got {value!r}.")
    if nonneg and value < 0:
        raise ConfigError(f"{name} must be >= 0, got {value!r}.")
    return value


def _origin(origin: str) -> None:
    if origin not in _ORIGINS:
        raise ConfigError(f"reference origin must be one of {_ORIGINS}, got {origin!r}." + suggest(str(origin), _ORIGINS))


@dataclasses.dataclass(frozen=True)
class Steps:
    """A piecewise-constant reference.

    points : ``((t_start [s], value [m]), ...)``, times strictly increasing, the first at 0; each
             value holds from its time until the next
    origin : ``"zero"`` — values are positions from the chamber-A end; ``"mid"`` — offsets from
             mid-stroke
    """

    points: tuple[tuple[float, float], ...]
    origin: str = "zero"

    def __post_init__(self):
        _origin(self.origin)
        try:
            pts = tuple((float(a), float(b)) for a, b in self.points)
        except (TypeError, ValueError):
            raise ConfigError(f"step points must be (t_start [s], value [m]) pairs, got {self.points!r}.") from None
        if not pts:
            raise ConfigError("a step reference needs at least one (t_start, value) point, got none.")
        for k, (a, b) in enumerate(pts):
            _finite(f"points[{k}] time", a)
            _finite(f"points[{k}] value", b)
        if pts[0][0] != 0.0:
            raise ConfigError(f"the first step must start at t = 0 s, got {pts[0][0]!r}. "
                              f"Add a point (0.0, value) for the reference at the start.")
        for k in range(1, len(pts)):
            if pts[k][0] <= pts[k - 1][0]:
                raise ConfigError(f"step times must be strictly increasing, got {pts[k - 1][0]!r} then "
                                  f"{pts[k][0]!r} at points[{k}].")
        object.__setattr__(self, "points", pts)

    @property
    def times(self) -> np.ndarray:
        """The step times [s]."""
        return np.array([a for a, _ in self.points])

    @property
    def values(self) -> np.ndarray:
        """The step values [m] relative to :attr:`origin`."""
        return np.array([b for _, b in self.points])

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """The values [m, relative to the origin] at times ``t`` [s]."""
        idx = np.searchsorted(self.times, t + TIME_TOL, side="right") - 1
        return self.values[np.clip(idx, 0, None)]

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value [m, relative to the origin]."""
        return float(self.values.min()), float(self.values.max())


@dataclasses.dataclass(frozen=True)
class Sine:
    """A sine reference ``origin + offset + amplitude·sin(2π·frequency·t)``.

    amplitude : [m], >= 0
    frequency : [Hz], > 0
    offset    : centre relative to the origin [m]
    origin    : ``"mid"`` (default) or ``"zero"``, as for :class:`Steps`
    """

    amplitude: float
    frequency: float
    offset: float = 0.0
    origin: str = MID

    def __post_init__(self):
        _origin(self.origin)
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude, nonneg=True))
        object.__setattr__(self, "frequency", _finite("frequency", self.frequency, positive=True))
        object.__setattr__(self, "offset", _finite("offset", self.offset))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """The values [m, relative to the origin] at times ``t`` [s]."""
        return self.offset + self.amplitude * np.sin(2.0 * np.pi * self.frequency * t)

    def bounds(self) -> tuple[float, float]:
        """Smallest and largest value [m, relative to the origin] (the sine's extremes)."""
        return self.offset - self.amplitude, self.offset + self.amplitude


Signal = Union[Steps, Sine]


def _origin_value(origin: str, params) -> float:
    return 0.5 * float(params.stroke) if origin == MID else 0.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named test: reference, start and duration (data only).

    name        : registry name (``--scenario``)
    duration    : run length [s]
    y0          : start position [m from the chamber-A end], or ``"mid"`` for stroke / 2
    description : one line: what it is and where it comes from
    signal      : the reference, :class:`Steps` or :class:`Sine`
    mass        : moving-mass override [kg] applied by :meth:`plant`, or ``None`` (plant's own)
    model       : the plant the paper ran it on (information; any plant with room may run it)
    """

    name: str
    duration: float
    y0: "float | str"
    description: str
    signal: Signal
    mass: "float | None" = None
    model: "str | None" = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"a scenario name must be a non-empty string, got {self.name!r}.")
        object.__setattr__(self, "duration", _finite(f"scenario '{self.name}' duration", self.duration, positive=True))
        if isinstance(self.y0, str):
            if self.y0 != MID:
                raise ConfigError(f"scenario '{self.name}': y0 must be a position [m] or 'mid', got {self.y0!r}.")
        else:
            object.__setattr__(self, "y0", _finite(f"scenario '{self.name}' y0", self.y0))
        if not isinstance(self.signal, (Steps, Sine)):
            raise ConfigError(f"scenario '{self.name}': signal must be a Steps or a Sine, got {type(self.signal).__name__}.")
        if isinstance(self.signal, Steps) and self.signal.times[-1] >= self.duration:
            raise ConfigError(f"scenario '{self.name}': the last step (t = {self.signal.times[-1]:g} s) must come "
                              f"before the end of the run ({self.duration:g} s).")
        if self.mass is not None:
            object.__setattr__(self, "mass", _finite(f"the moving mass of scenario '{self.name}' [kg]", self.mass, positive=True))

    # ---- derived data ----------------------------------------------------------------------------
    @property
    def label(self) -> str:
        """The name, with the mass override if any (``"multistep@3.36kg"``)."""
        return self.name if self.mass is None else f"{self.name}@{self.mass:g}kg"

    def reference(self, t, params) -> np.ndarray:
        """The reference position [m] at times ``t`` [s] (array-like, any shape) on plant ``params``."""
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise DataError(f"scenario '{self.name}': reference times must be finite, got a non-finite value.")
        return _origin_value(self.signal.origin, params) + self.signal.evaluate(t)

    def initial_position(self, params) -> float:
        """The start position [m] on plant ``params`` (at rest, both chambers at P0)."""
        return 0.5 * float(params.stroke) if self.y0 == MID else float(self.y0)

    def reference_bounds(self, params) -> tuple[float, float]:
        """Smallest and largest reference position [m] on plant ``params``."""
        lo, hi = self.signal.bounds()
        base = _origin_value(self.signal.origin, params)
        return base + lo, base + hi

    def times(self, Ts: float = 1e-3) -> np.ndarray:
        """Sample times ``k·Ts`` [s] for every integer ``k >= 0`` with ``k·Ts < duration``."""
        Ts = _finite("Ts [s]", Ts, positive=True)
        ratio = self.duration / Ts
        nearest = round(ratio)
        n = int(nearest) if abs(ratio - nearest) <= 1e-9 * max(1.0, ratio) else int(math.ceil(ratio))
        return np.arange(n, dtype=np.int64) * Ts

    # ---- variants and checks ---------------------------------------------------------------------
    def with_mass(self, kg: "float | None") -> "Scenario":
        """A copy with the moving-mass override ``kg`` [kg] (``None`` removes it)."""
        if kg is not None:
            kg = _finite(f"the moving mass of scenario '{self.name}' [kg]", kg, positive=True)
        return dataclasses.replace(self, mass=kg)

    def plant(self, params):
        """``params`` with the mass override applied (``params.replace(mass=...)``), else ``params``."""
        if self.mass is None:
            return params
        from .params.base import check_magnitudes
        out = params.replace(mass=self.mass)
        check_magnitudes(out, f"scenario '{self.name}' (--mass)", keys=("mass",))
        return out

    def check(self, params) -> None:
        """Raise :class:`ConfigError` unless the start and the whole reference lie in [0, stroke]."""
        stroke = float(params.stroke)
        model = getattr(params, "MODEL", "") or "the plant"
        y0 = self.initial_position(params)
        lo, hi = self.reference_bounds(params)
        problems = []
        if not 0.0 <= y0 <= stroke:
            problems.append(f"starts at y = {y0:g} m")
        if lo < 0.0 or hi > stroke:
            problems.append(f"has references from {lo:g} to {hi:g} m")
        if problems:
            fit = [s.name for s in SCENARIOS.values() if s._fits(params)]
            hint = (f" Scenarios that fit this plant: {', '.join(fit)}." if fit else "")
            raise ConfigError(f"scenario '{self.name}' {' and '.join(problems)}, outside the stroke [0, {stroke:g}] m "
                              f"of plant '{model}'. Use a plant with a longer stroke or another scenario.{hint}")

    def _fits(self, params) -> bool:
        lo, hi = self.reference_bounds(params)
        y0 = self.initial_position(params)
        return 0.0 <= lo and hi <= float(params.stroke) and 0.0 <= y0 <= float(params.stroke)


def random_steps(seed: int, count: int, low: float, high: float, *, min_change: float = 0.01,
                 resolution: float = 1e-4, start: float = 0.0) -> tuple[float, ...]:
    """Draw ``count`` step references [m] uniformly in [low, high], rounded to ``resolution``.

    A value closer than ``min_change`` [m] to the previous one (the first: to ``start``) is redrawn.
    Deterministic: ``numpy.random.default_rng(seed)``, one ``uniform`` draw per candidate.
    """
    if not low < high or high - low < min_change:
        raise ConfigError(f"random steps need low < high with room for a change of {min_change:g} m, "
                          f"got low = {low!r}, high = {high!r}.")
    rng = np.random.default_rng(seed)
    out: list[float] = []
    prev = start
    for _ in range(count):
        for _attempt in range(10000):
            value = float(np.clip(round(rng.uniform(low, high) / resolution) * resolution, low, high))
            if abs(value - prev) >= min_change:
                break
        else:  # pragma: no cover - the bounds check above makes this practically unreachable
            raise ConfigError(f"could not draw a step of at least {min_change:g} m in [{low:g}, {high:g}] m.")
        out.append(value)
        prev = value
    return tuple(out)


_RANDSTEPS_PERIOD = 1.5
_RANDSTEPS_DURATION = 12.0
_RANDSTEPS_VALUES = random_steps(RANDSTEPS_SEED, int(_RANDSTEPS_DURATION / _RANDSTEPS_PERIOD), -0.025, 0.035)

_ALL = (
    Scenario("multistep", 4.0, 0.2,
             "Qi, Bone & Zhang 2019, Fig. 3 (qi2019): steps of +200, -200, +100, +10 mm from y = 0.2 m",
             Steps(((0.0, 0.4), (1.0, 0.2), (2.0, 0.3), (3.0, 0.31))), model="qi2019"),
    Scenario("step30", 2.0, MID,
             "Lin et al. 2021, Figs. 6, 10 (lin2021): a 30 mm step from mid-stroke",
             Steps(((0.0, 0.03),), origin=MID), model="lin2021"),
    Scenario("randsteps", _RANDSTEPS_DURATION, MID,
             f"Lin et al. 2021, Fig. 11 (lin2021): a new reference every 1.5 s in [-25, +35] mm about mid-stroke "
             f"(numpy seed {RANDSTEPS_SEED})",
             Steps(tuple((k * _RANDSTEPS_PERIOD, v) for k, v in enumerate(_RANDSTEPS_VALUES)), origin=MID),
             model="lin2021"),
    Scenario("sine02", 10.0, MID,
             "Lin et al. 2021, Fig. 7 (lin2021): +-30 mm sine about mid-stroke at 0.2 Hz",
             Sine(0.03, 0.2), model="lin2021"),
    Scenario("sine1", 5.0, MID,
             "Lin et al. 2021, Fig. 12 (lin2021): +-30 mm sine about mid-stroke at 1 Hz",
             Sine(0.03, 1.0), model="lin2021"),
)

#: the named scenarios (read-only)
SCENARIOS: Mapping[str, Scenario] = types.MappingProxyType({s.name: s for s in _ALL})


def get_scenario(name: str, mass: "float | None" = None) -> Scenario:
    """The scenario called ``name``, with the mass override ``mass`` [kg] if given."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}." + suggest(str(name), SCENARIOS))
    scenario = SCENARIOS[name]
    return scenario if mass is None else scenario.with_mass(mass)


__all__ = ["MID", "RANDSTEPS_SEED", "MASS_VARIANTS", "TIME_TOL", "Steps", "Sine", "Scenario", "SCENARIOS",
           "get_scenario", "random_steps"]
