"""``smc3`` — three-mode sliding-mode control (Qi, Bone & Zhang 2019, §3.1, after Nguyen et al. 2007).

Sliding surface (20) ``s = ë/ω² + 2ξ·ė/ω + e`` with ``e = y_d − y``; mode (21): 1 when ``s > ε``,
2 when ``s < −ε``, 3 otherwise.  A bench measures position and pressures only, so:

* ``ẏ`` is the backward difference of the measured position over the controller period
  (:class:`~pneumaopt.controllers.base.BackwardDifference`, as Qi, Bone & Zhang 2019, Algorithm 1 step 1);
* ``ÿ`` comes from the force balance (18) with the measured pressures and the friction law (19) of
  the plant model at the estimated velocity: ``ÿ = (pa·Aa − pb·Ab + Fext − Ff(ẏ)) / M`` — at
  ``ẏ = 0`` eq. 19 holds the piston inside the static band, so ``ÿ = 0`` there;
* ``ẏ_d`` and ``ÿ_d`` are backward differences of the reference samples (zero for a constant
  reference; a step gives one sample of large ``ė``, which only hastens the first switch).

The force balance is the plant model's own ``forces`` function (compiled where possible), so the
controller and the simulator share one friction law.  Defaults: the paper's tuned ω = 86.9 rad/s,
ξ = 1.77, ε = 0.52 mm (SI: 5.2e-4 m).
"""
from __future__ import annotations

import dataclasses


from ..models import get_model
from ..native import compile_functions
from .base import BackwardDifference, ControllerBase, Measurement, Settings, setting


@dataclasses.dataclass(frozen=True)
class SMC3Settings(Settings):
    """Settings of SMC3."""

    CONTROLLER = "smc3"

    omega: float = setting(86.9, "rad/s", "Qi, Bone & Zhang 2019, §4 (omega), eq. 20", "natural frequency of the surface", low=0,
                           strict=True)
    xi: float = setting(1.77, "1", "Qi, Bone & Zhang 2019, §4 (xi), eq. 20", "damping ratio of the surface", low=0)
    epsilon: float = setting(5.2e-4, "m", "Qi, Bone & Zhang 2019, §4 (epsilon = 0.52 mm), eq. 21", "dead band on s", low=0)
    period: float = setting(1e-3, "s", "Qi, Bone & Zhang 2019, Table 1 (T_s)", "controller (sampling) period", low=0, strict=True)


class SMC3(ControllerBase):
    """SMC3 (see module doc)."""

    name = "smc3"
    settings_cls = SMC3Settings

    def __init__(self, params, settings=None, *, native=None):
        super().__init__(params, settings)
        (self._forces,) = compile_functions([get_model(params.MODEL).forces], f"{params.MODEL}_forces", native=native)
        self._forces.inputs[1][:] = params.to_vector()
        self._x = self._forces.inputs[0]
        self._vel = BackwardDifference(self.period)
        self._mass = params.mass

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self._vel.reset(measurement.y)
        self._ref = [measurement.y_ref, measurement.y_ref]  # y_d at t_{k-1}, t_{k-2}
        self._vd_prev = 0.0

    def acceleration(self, y: float, v: float, pa: float, pb: float) -> float:
        """Estimated acceleration [m/s²] from the force balance (18) with friction (19)."""
        x = self._x
        x[0], x[1], x[2], x[3] = y, v, pa, pb
        self._forces.run()
        f_net, f_fric = self._forces.outputs[0][0], self._forces.outputs[1][0]
        return (f_net - f_fric) / self._mass

    def step(self, m: Measurement) -> int:
        s, T = self.settings, self.period
        v = self._vel(m.y)
        a = self.acceleration(m.y, v, m.pa, m.pb)
        vd = (m.y_ref - self._ref[0]) / T
        ad = (vd - self._vd_prev) / T
        self._ref[1], self._ref[0], self._vd_prev = self._ref[0], m.y_ref, vd
        e, ed, edd = m.y_ref - m.y, vd - v, ad - a
        sigma = edd / s.omega ** 2 + 2.0 * s.xi * ed / s.omega + e
        self.sigma = sigma
        if sigma > s.epsilon:
            return 1
        if sigma < -s.epsilon:
            return 2
        return 3
