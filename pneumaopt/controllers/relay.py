"""``relay`` — a three-mode relay with a dead band and velocity lead: the simplest closed loop.

Not from the papers: it is the baseline used to exercise the closed-loop simulator and to make the
shipped command files.  Each period it estimates the velocity by the backward difference of the
measured position (:class:`~pneumaopt.controllers.base.BackwardDifference`), forms the predicted
error ``e = y_ref − (y + t_lead·v̂)`` and commands mode 1 (extend) when ``e > band``, mode 2
(retract) when ``e < −band`` and mode 3 (all closed) otherwise.
"""
from __future__ import annotations

import dataclasses

from .base import BackwardDifference, ControllerBase, Measurement, Settings, setting


@dataclasses.dataclass(frozen=True)
class RelaySettings(Settings):
    """Settings of the relay controller."""

    CONTROLLER = "relay"

    period: float = setting(1e-3, "s", "sampling period of Qi, Bone & Zhang 2019, Table 1", "controller period", low=0, strict=True)
    band: float = setting(1e-3, "m", "choice", "dead band on the predicted error", low=0)
    t_lead: float = setting(0.03, "s", "choice", "velocity lead time", low=0)


class Relay(ControllerBase):
    """Three-mode relay controller (see module doc)."""

    name = "relay"
    settings_cls = RelaySettings

    def __init__(self, params=None, settings=None):
        super().__init__(params, settings)
        self._vel = BackwardDifference(self.period)

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self._vel.reset(measurement.y)

    def step(self, m: Measurement) -> int:
        s = self.settings
        e = m.y_ref - (m.y + s.t_lead * self._vel(m.y))
        if e > s.band:
            return 1
        if e < -s.band:
            return 2
        return 3
