"""``pid-pwm`` — the PID of Lin et al. 2021, eq. (50) with the classic PWM of its Fig. 4a (§3.4, §5.1).

Once per period ``T_t`` (20 ms) the PID (:mod:`pneumaopt.controllers.pid`: error in mm, conditional
integration) gives ``u_pid``; the duty cycle is ``D = min(|u_pid|, 1)`` and the pulse ``D·T_t``,
rounded to the nearest 0.1 ms cell, starts at the beginning of the period:

* ``u_pid > 0`` (forward): v1 + v4 open for ``D·T_t`` (mode 1 of docs/design.md §2);
* ``u_pid < 0`` (backward): v2 + v3 open for ``D·T_t`` (mode 2);
* ``|e| < 1 mm`` (:data:`~pneumaopt.controllers.pid.E_BAND`, "all valves are closed if the error is
  small enough"): every valve closed, the integral frozen (status ``"stop-band"``).

Nothing hides the valves' minimum opening: a pulse shorter than ``τ_open − τ_close`` (3 ms on
lin2021, ``D < 0.15``) is sent as computed and the valve does not open at all (docs/design.md §3.3), and a
slightly longer one opens it for only ``D·T_t − (τ_open − τ_close)``.  That is the overshoot
mechanism Lin et al. 2021, §3.4 names: small PID outputs cannot be turned into small flows.  Such periods
report status ``"short-pulse"``; a saturated duty (``|u_pid| ≥ 1``) reports ``"saturated"``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .base import ControllerBase, Measurement, Settings, setting
from .ds import EDGE_GRID, cells, check_period, check_plant
from .pid import E_BAND, PID


@dataclasses.dataclass(frozen=True)
class PIDPWMSettings(Settings):
    """Settings of PID-PWM (defaults from Lin et al. 2021, §5.1; the gains take the error in mm).

    period : PWM period T_t [s], a whole multiple of 1 ms
    kp     : proportional gain [1/mm] (duty per mm of error)
    ki     : integral gain [1/(mm·s)]
    kd     : derivative gain [s/mm]
    """

    CONTROLLER = "pid-pwm"

    period: float = setting(0.02, "s", "Lin et al. 2021, §5.1 (T_t = 20 ms)", "PWM period T_t", low=0, strict=True)
    kp: float = setting(0.22, "1/mm", "Lin et al. 2021, §5.1 (k_p), eq. 50", "proportional gain (duty per mm)", low=0)
    ki: float = setting(0.025, "1/(mm*s)", "Lin et al. 2021, §5.1 (k_i), eq. 50", "integral gain", low=0)
    kd: float = setting(0.001, "s/mm", "Lin et al. 2021, §5.1 (k_d), eq. 50", "derivative gain", low=0)

    def _check(self) -> None:
        check_period(self.period, self.CONTROLLER)


class PIDPWM(ControllerBase):
    """PID with classic PWM (see the module docs).

    params   : the plant parameter set (its valve delays name the short pulses)
    settings : :class:`PIDPWMSettings` or a mapping of its keys

    ``last`` holds the latest step's ``e`` [m], ``u`` (u_pid [1]) and ``pulse`` [s].
    """

    name = "pid-pwm"
    settings_cls = PIDPWMSettings

    def __init__(self, params, settings=None):
        super().__init__(params, settings)
        check_plant(params, self.name)
        s = self.settings
        self.m = cells(self.period)
        self.pid = PID(s.kp, s.ki, s.kd, s.period)
        self._min_open = cells(max(float(params.tau_open) - float(params.tau_close), 0.0))
        self.last: dict = {}

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self.pid.reset(measurement.y_ref - measurement.y)
        self.last = {}

    def step(self, m: Measurement) -> np.ndarray:
        e = m.y_ref - m.y
        out = np.zeros((self.m, 4), dtype=np.int8)
        if abs(e) < E_BAND:
            self.pid.hold(e)
            self.status = "stop-band"
            self.last = {"e": e, "u": 0.0, "pulse": 0.0}
            return out
        u = self.pid.update(e, 1.0, 1.0)
        n = cells(min(abs(u), 1.0) * self.period)
        if n > 0:
            if u > 0.0:
                out[:n, 0] = out[:n, 3] = 1
            else:
                out[:n, 1] = out[:n, 2] = 1
        if abs(u) >= 1.0:
            self.status = "saturated"
        elif n <= self._min_open:
            self.status = "short-pulse"
        else:
            self.status = "ok"
        self.last = {"e": e, "u": u, "pulse": n * EDGE_GRID}
        return out


__all__ = ["PIDPWM", "PIDPWMSettings"]
