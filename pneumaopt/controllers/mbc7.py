"""``mbc7`` — seven-mode model-based sliding control, after Hodgson, Tavakoli, Pham & Lelevé 2015.

The full text of Hodgson et al. 2015 ("Nonlinear discontinuous dynamics averaging and PWM-based
sliding control of solenoid-valve pneumatic actuators") was not available to this project.  This
controller is written from its title and abstract and from Lin et al. 2021's description (MBC7
improves SC7 with a model of the valve-switched dynamics; Lin et al. ran it without the
acceleration circuits, with sliding parameters "as consistent as possible" with their SMC).  What
is taken from there: the seven modes, a sliding surface, a model of the discontinuous (mode-switched)
dynamics, and PWM-based averaging between modes.  Everything else is this project's choice:

* Surface: SMC3's ``s = ë/ω² + 2ξ·ė/ω + e`` (:mod:`.smc3`: backward-difference velocity over the
  controller period, acceleration from the force balance with the plant's friction law).
* Model: each period, the plant model's own right-hand side gives the pressure rates under every
  mode at the measured state, so ``ṡ(mode) = (y⃛_d − y⃛(mode))/ω² + 2ξ(ÿ_d − ÿ)/ω + (ẏ_d − ẏ)`` with
  ``y⃛(mode) = (A_a·ṗ_a − A_b·ṗ_b)/M`` (the friction force is taken as constant over a period).
* Reaching law: ``ṡ* = −k·s`` (exponential reaching, rate ``k`` [1/s]); inside ``|s| ≤ ε`` every
  valve closes (mode 3), as in SMC3, to keep the valves still at the target.
* Choice: the modes sorted by ``ṡ(mode)``; if ``ṡ*`` lies beyond them the extreme mode is applied for
  the whole period; otherwise the two adjacent modes that bracket it are mixed by PWM — the share
  ``δ = (ṡ* − ṡ_lo)/(ṡ_hi − ṡ_lo)`` of the period in the upper mode (the averaged ṡ then equals ṡ*),
  quantised to ``n_sub`` equal parts.  "Where the valves allow it": a part shorter than ``min_pulse``
  (default: the plant's ``τ_open − τ_close``, below which a pulse never opens a valve) is either
  dropped or stretched to ``min_pulse``, whichever is nearer; what quantisation and this rule leave
  out is carried to the next period's split between the same two modes (sigma-delta rounding), so
  that a small persistent demand still gets its pulses instead of being rounded away forever.  The
  part in the mode applied last comes first (no toggle at the period boundary for nothing).
* Defaults: ω, ξ, ε of SMC3; ``k = 30 /s``; period 10 ms in 10 parts (this project's choices).

Commands: an ``(n_sub, 4)`` schedule of valve booleans per period (one row when a single mode).
"""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..models import get_model
from ..native import compile_functions
from ..valves import MODE_SETS, VALVE_TABLE
from .base import Measurement, setting
from .smc3 import SMC3, SMC3Settings


@dataclasses.dataclass(frozen=True)
class MBC7Settings(SMC3Settings):
    """Settings of MBC7: SMC3's surface and dead band, the reaching rate and the PWM split."""

    CONTROLLER = "mbc7"

    k: float = setting(30.0, "1/s", "choice (reaching law ds/dt = -k s)", "reaching rate", low=0, strict=True)
    period: float = setting(1e-2, "s", "choice (PWM period)", "controller (PWM) period", low=0, strict=True)
    n_sub: int = setting(10, "1", "choice", "equal parts of the period a PWM split is quantised to", low=1,
                         high=100, integer=True)
    min_pulse: float = setting(-1.0, "s", "choice; < 0: the plant's tau_open - tau_close",
                               "shortest part of a split (shorter parts are rounded away)")


def _rates_function(model):
    """``rates(x, p) -> (4 × 7)``: the model's right-hand side under each of the seven modes."""
    x, p = model.x, model.p
    cols = [model.xdot(x, ca.DM(VALVE_TABLE[m]), p) for m in MODE_SETS[7]]
    return ca.Function("mode_rates", [x, p], [ca.horzcat(*cols)], ["x", "p"], ["xdot"])


class MBC7(SMC3):
    """MBC7 (see module doc)."""

    name = "mbc7"
    settings_cls = MBC7Settings

    def __init__(self, params, settings=None, *, native=None):
        super().__init__(params, settings, native=native)
        model = get_model(params.MODEL)
        (self._rates,) = compile_functions([_rates_function(model)], f"{params.MODEL}_mode_rates", native=native)
        self._rates.inputs[1][:] = params.to_vector()
        s = self.settings
        self._cell = self.period / s.n_sub
        self._min_pulse = (params.tau_open - params.tau_close) if s.min_pulse < 0 else s.min_pulse
        self._aa, self._ab = params.area_a, params.area_b
        self._rows = np.array(VALVE_TABLE, dtype=np.int8)

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self._ad_prev = 0.0
        self._last = 3
        self._carry, self._pair = 0.0, None
        self.sdot = np.zeros(7)
        self.want = 0.0  # wanted upper-mode parts of the last split (0: the period was one mode by the law)

    def _split(self, want: float) -> int:
        """The number of upper-mode parts for a wanted (fractional) number, after quantisation and the
        minimum-pulse rule."""
        n = self.settings.n_sub
        n_min = min(n, int(np.ceil(self._min_pulse / self._cell - 1e-9)))
        n_hi = int(np.clip(np.floor(want + 0.5), 0, n))
        if 0 < n_hi < n_min:                 # upper part too short: drop it or stretch it
            n_hi = n_min if 2 * want >= n_min else 0
        if 0 < n - n_hi < n_min:             # lower part too short
            n_hi = n - n_min if 2 * (n - want) >= n_min else n
        return n_hi

    def step(self, m: Measurement):
        s, T = self.settings, self.period
        self.want = 0.0
        v = self._vel(m.y)
        a = self.acceleration(m.y, v, m.pa, m.pb)
        vd = (m.y_ref - self._ref[0]) / T
        ad = (vd - self._vd_prev) / T
        jd = (ad - self._ad_prev) / T
        self._ref[1], self._ref[0], self._vd_prev, self._ad_prev = self._ref[0], m.y_ref, vd, ad
        e, ed, edd = m.y_ref - m.y, vd - v, ad - a
        sigma = edd / s.omega ** 2 + 2.0 * s.xi * ed / s.omega + e
        self.sigma = sigma
        if abs(sigma) <= s.epsilon:
            self._last, self._pair = 3, None
            self.status = "ok"
            return self._rows[3]
        x = self._rates.inputs[0]
        x[0], x[1], x[2], x[3] = m.y, v, m.pa, m.pb
        self._rates.run()
        xdot = self._rates.outputs[0].reshape(4, 7, order="F")
        jerk = (self._aa * xdot[2] - self._ab * xdot[3]) / self._mass  # y''' under each mode
        sdot = (jd - jerk) / s.omega ** 2 + 2.0 * s.xi * (ad - a) / s.omega + (vd - v)
        self.sdot = sdot
        target = -s.k * sigma
        order = np.argsort(sdot, kind="stable")  # modes by their rate of s (ties: lower mode)
        lo_i, hi_i = order[0], order[-1]
        if target <= sdot[lo_i] or target >= sdot[hi_i]:
            self._pair = None
        if target <= sdot[lo_i]:
            mode = int(lo_i) + 1
        elif target >= sdot[hi_i]:
            mode = int(hi_i) + 1
        else:
            j = int(np.searchsorted(sdot[order], target, side="right"))
            lo, hi = int(order[j - 1]) + 1, int(order[j]) + 1
            span = sdot[hi - 1] - sdot[lo - 1]
            delta = 1.0 if span <= 0 else (target - sdot[lo - 1]) / span
            n = s.n_sub
            if self._pair != (lo, hi):
                self._carry, self._pair = 0.0, (lo, hi)
            want = delta * n + self._carry
            self.want = want
            n_hi = self._split(want)
            self._carry = float(np.clip(want - n_hi, -n, n))
            if n_hi in (0, n):
                mode = hi if n_hi == n else lo
            else:
                first, second, n_first = (lo, hi, n - n_hi) if self._last == lo else (hi, lo, n_hi)
                sched = np.empty((n, 4), dtype=np.int8)
                sched[:n_first] = self._rows[first]
                sched[n_first:] = self._rows[second]
                self._last = second
                self.status = "pwm"
                return sched
        self._last = mode
        self.status = "ok"
        return self._rows[mode]
