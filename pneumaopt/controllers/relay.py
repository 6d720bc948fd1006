"""``relay`` — a three-mode relay with a dead band and velocity lead: the simplest closed loop.

Not from the seeds: it is the baseline used to exercise the closed-loop simulator and to make the
shipped command files.  Each period it estimates the velocity by the backward difference of the
measured position (the estimator of seed 001 Algorithm 1, step 1), forms the predicted error
``e = y_ref − (y + t_lead·v̂)`` and commands mode 1 (extend) when ``e > band``, mode 2 (retract)
when ``e < −band`` and mode 3 (all closed) otherwise.
"""
from __future__ import annotations

import dataclasses
import math

from ..errors import ConfigError
from .base import Measurement


@dataclasses.dataclass(frozen=True)
class RelaySettings:
    """period : float — controller period [s];  band : float — dead band [m];
    t_lead : float — velocity lead time [s]."""

    period: float = 1e-3
    band: float = 1e-3
    t_lead: float = 0.03

    def __post_init__(self):
        for name in ("period", "band", "t_lead"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"relay setting '{name}' must be a finite number >= 0, got {v!r}.")
        if self.period <= 0:
            raise ConfigError(f"relay setting 'period' must be > 0 s, got {self.period!r}.")


class Relay:
    """Three-mode relay controller (see module doc)."""

    def __init__(self, params=None, settings: RelaySettings | None = None):
        self.settings = settings or RelaySettings()
        self.period = self.settings.period
        self.status = "ok"
        self._y_prev = None

    def reset(self, measurement: Measurement, reference=None) -> None:
        self._y_prev = measurement.y
        self.status = "ok"

    def step(self, m: Measurement) -> int:
        s = self.settings
        v_hat = (m.y - self._y_prev) / self.period
        self._y_prev = m.y
        e = m.y_ref - (m.y + s.t_lead * v_hat)
        if e > s.band:
            return 1
        if e < -s.band:
            return 2
        return 3
