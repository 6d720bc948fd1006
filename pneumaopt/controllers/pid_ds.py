"""``pid-ds`` — the PID of Lin et al. 2021, eq. (50) driving the differential-switching modulator (§5.1).

Once per period ``T_t`` (20 ms) the PID (:mod:`pneumaopt.controllers.pid`: error in mm, output in
bar, conditional integration) gives ``u_pid``; ``ΔP = u_pid · 1e5 Pa`` is the pressure variation of
the period, handed to :class:`~pneumaopt.controllers.ds.DSModulator` exactly as SMC-DS hands it its
``u``: ``ΔP > 0`` forward (charge chamber A), ``ΔP < 0`` backward (charge B), ``T_r = |ΔP|/Ṗ`` at the
chamber's present state, bounded by Lin et al. 2021, eq. (26).  Inside ``|e| < 1 mm``
(:data:`~pneumaopt.controllers.pid.E_BAND`) every valve is closed and the integral frozen (status
``"stop-band"``).  The actuator limit of the anti-windup is the ``ΔP`` of the longest ``T_r`` at the
present charging rate of the chamber the output's sign would charge.

The settings are those of PID-PWM (Lin et al. 2021, §5.1 uses the same gains for both); only the unit of
the output differs (bar instead of duty).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .base import ControllerBase, Measurement, Settings, setting
from .ds import DSModulator, check_period
from .pid import BAR, E_BAND, PID


@dataclasses.dataclass(frozen=True)
class PIDDSSettings(Settings):
    """Settings of PID-DS (defaults from Lin et al. 2021, §5.1; error in mm, output ΔP in bar).

    period : controller (PWM) period T_t [s], a whole multiple of 1 ms
    kp     : proportional gain [bar/mm]
    ki     : integral gain [bar/(mm·s)]
    kd     : derivative gain [bar·s/mm]

    ``T_s`` is ``τ_open + τ_close`` of the plant (eq. 27; 7 ms on lin2021, as Lin et al. 2021, §5.1).
    """

    CONTROLLER = "pid-ds"

    period: float = setting(0.02, "s", "Lin et al. 2021, §5.1 (T_t = 20 ms)", "controller period T_t", low=0, strict=True)
    kp: float = setting(0.22, "bar/mm", "Lin et al. 2021, §5.1 (k_p), eq. 50", "proportional gain", low=0)
    ki: float = setting(0.025, "bar/(mm*s)", "Lin et al. 2021, §5.1 (k_i), eq. 50", "integral gain", low=0)
    kd: float = setting(0.001, "bar*s/mm", "Lin et al. 2021, §5.1 (k_d), eq. 50", "derivative gain", low=0)

    def _check(self) -> None:
        check_period(self.period, self.CONTROLLER)


class PIDDS(ControllerBase):
    """PID with differential switching (see the module docs).

    params   : the plant parameter set (flows, geometry, valve delays)
    settings : :class:`PIDDSSettings` or a mapping of its keys

    ``last`` holds the latest step's ``e`` [m] and ``u`` (ΔP [Pa]); ``modulator.last`` the DS decision.
    """

    name = "pid-ds"
    settings_cls = PIDDSSettings

    def __init__(self, params, settings=None):
        super().__init__(params, settings)
        s = self.settings
        self.modulator = DSModulator(params, s.period, 0.0, self.name)
        self.pid = PID(s.kp, s.ki, s.kd, s.period)
        self.last: dict = {}

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self.pid.reset(measurement.y_ref - measurement.y)
        self.last = {}

    def step(self, m: Measurement) -> np.ndarray:
        e = m.y_ref - m.y
        if abs(e) < E_BAND:
            self.pid.hold(e)
            self.status = "stop-band"
            self.last = {"e": e, "u": 0.0}
            return self.modulator.stop()
        mod = self.modulator
        ra, rb = mod.rates(m.y, m.pa, m.pb, m.ps)
        u = self.pid.update(e, mod.dp_max(ra) / BAR, mod.dp_max(rb) / BAR)
        dp = u * BAR
        command = mod.command_at(dp, ra, rb)
        self.status = mod.last.status
        self.last = {"e": e, "u": dp}
        return command


__all__ = ["PIDDS", "PIDDSSettings"]
