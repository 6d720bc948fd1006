"""The PID law of Lin et al. 2021, eq. (50), shared by PID-PWM and PID-DS.

``u_pid = k_p·e + k_i·∫e dt + k_d·ė`` with ``e = y_ref − y``, evaluated once per controller period
``T`` (Lin et al. 2021, §5.1: ``T_t = 20 ms``):

* integral by the rectangle rule over the period, ``I_k = I_{k−1} + e_k·T`` (the error of the
  present call included);
* derivative by the backward difference ``(e_k − e_{k−1}) / T``, 0 at the first call after
  :meth:`PID.reset` (the only instants a controller with period T sees);
* **units**: the error enters in **mm** and time in s, so ``k_p`` is per mm, ``k_i`` per mm·s and
  ``k_d`` s per mm.  With the paper's gains (k_p 0.22, k_i 0.025, k_d 0.001) and e in m, a 30 mm step
  would give ``k_p·e = 0.0066``: a 0.13 ms PWM pulse, far below the 3 ms a valve needs to open at
  all — the servo would never move.  With e in mm, ``k_p·e`` reaches 1 (full duty) at 4.5 mm of error,
  the derivative term is a lead of ``k_d/k_p = 4.5 ms`` (a fifth of a period) and the integral acts
  with ``k_p/k_i = 8.8 s``: a sensible, if slow, PID whose proportional part does the positioning.
  This is the conversion at the boundary that docs/design.md §2 asks for: positions are m everywhere else.
* **output**: PID-PWM reads ``u_pid`` as the duty cycle ``D`` [1] (saturated to [0, 1]); PID-DS reads
  it as ``ΔP`` in **bar** (1e5 Pa, :data:`BAR`) — the same gains then ask for 22 kPa per mm of error,
  about the smallest increment DS delivers in one period on lin2021 (``T_r`` min 7 ms at
  ``Ṗ ≈ 3.5e6 Pa/s``: ≈ 25 kPa), and for the largest (``T_r`` max 13 ms: ≈ 45 kPa) beyond 2 mm, so both
  modulators are at full drive over most of a step and modulate only in its last millimetres, as
  Lin et al. 2021, §5.1 describes ("the PID parameters are same in PID+DS and PID+PWM").
* **anti-windup** by conditional integration (clamping): the integral is not advanced when the
  output is beyond the actuator's limit (duty 1; for DS the ``ΔP`` of the longest ``T_r`` at the
  present charging rate) *and* the error has the output's sign — integrating would only push
  deeper into saturation.  Inside the controllers' error band (:data:`E_BAND`) the valves are closed
  and the integral is frozen (:meth:`PID.hold`), since there the output has no effect.
* **error band** ("all valves are closed if the error is small enough", Lin et al. 2021, §3.4): the PID
  controllers have no ``e_min`` setting (docs/design.md §5 fixes their keys to ``period, kp, ki, kd``), so
  :data:`E_BAND` is the constant 1 mm — the ``e_min`` Lin et al. 2021, §3.4 and §5.1 give the SMC on the same
  bench for the same purpose.
"""
from __future__ import annotations

import math

#: the error band inside which the PID controllers close every valve [m] (Lin et al. 2021, §3.4 e_min)
E_BAND = 1e-3
#: the unit of the PID-DS output [Pa]: u_pid = 1 means ΔP = 1 bar
BAR = 1e5
#: m -> mm, the boundary conversion of the error
MM = 1e3


class PID:
    """Discrete PID of Lin et al. 2021, eq. (50) (see the module docs).

    kp     : proportional gain [output/mm]
    ki     : integral gain [output/(mm·s)]
    kd     : derivative gain [output·s/mm]
    period : controller period T [s]

    ``integral`` [mm·s] and the previous error are its only state.
    """

    def __init__(self, kp: float, ki: float, kd: float, period: float):
        self.kp, self.ki, self.kd, self.period = float(kp), float(ki), float(kd), float(period)
        self.integral = 0.0
        self._e = None
        self.saturated = False

    def reset(self, e: float | None = None) -> None:
        """Forget the history; ``e`` [m], when given, is the error before the first call (so the
        first derivative is taken from it)."""
        self.integral = 0.0
        self._e = None if e is None else e * MM
        self.saturated = False

    def _derivative(self, e_mm: float) -> float:
        d = 0.0 if self._e is None else (e_mm - self._e) / self.period
        self._e = e_mm
        return d

    def update(self, e: float, limit_pos: float = math.inf, limit_neg: float = math.inf) -> float:
        """The output for error ``e`` [m]; ``limit_pos`` / ``limit_neg`` (≥ 0) are the magnitudes of a
        positive / negative output beyond which the actuator saturates (anti-windup)."""
        e_mm = e * MM
        d = self._derivative(e_mm)
        base = self.kp * e_mm + self.kd * d
        candidate = self.integral + e_mm * self.period
        u = base + self.ki * candidate
        limit = limit_pos if u >= 0.0 else limit_neg
        self.saturated = abs(u) > limit
        if self.saturated and u * e_mm > 0.0:
            u = base + self.ki * self.integral  # clamp: keep the integral where it was
        else:
            self.integral = candidate
        return u

    def hold(self, e: float) -> None:
        """A call inside the error band: the derivative's memory moves on, the integral is frozen."""
        self._derivative(e * MM)
        self.saturated = False


__all__ = ["E_BAND", "BAR", "MM", "PID"]
