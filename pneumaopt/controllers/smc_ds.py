"""``smc-ds`` — sliding mode control with differential switching (Lin et al. 2021, §3.3, Lin et al. 2021).

Once per period ``T_t`` (20 ms):

1. ``e = y_ref − y`` (eq. 31) from the measured position; inside ``|e| < e_min`` every valve is
   closed (Table 2 "stop", status ``"stop-band"``), Lin et al. 2021, §3.4.
2. Velocity ``ẏ`` by the backward difference of the measured position over the controller period
   (:class:`~pneumaopt.controllers.base.BackwardDifference`): the controller sees the sensors only
   at its own calls, so a 20 ms loop can do no better without a model-based observer; the estimate
   lags the true velocity by half a period (10 ms) and is 0 at the first call.
3. Reference derivatives ``ẏ0``, ``ÿ0`` by central differences of the reference function over
   ``h = 1 ms`` (``reset(..., reference)``; without one both are 0).  A step of the reference inside
   the stencil (one of the two one-sided differences exactly zero, the other not — a piecewise
   constant reference) has no derivative there: both are set to 0 rather than to ``Δ/h`` kicks.
   At a step at ``t = 0`` the reference before the start holds its first value, so no kick arises.
4. ``ė = ẏ0 − ẏ``, ``s = ė + σ·e`` (eq. 32); exponential reaching law ``ṡ = −ε·sgn(s) − k·s``
   (eq. 33) gives the wanted acceleration ``W = ÿ0 + σ·ė + ε·sgn(s) + k·s`` (eq. 35).  Units:
   ``s`` in m/s, so ``σ`` [1/s], ``ε`` [m/s²] (it adds to an acceleration) and ``k`` [1/s].
5. ``Γ`` (eq. 39) from the measured pressures and the estimated velocity, with the plant's
   external force (see :meth:`~pneumaopt.controllers.ds.PlantTerms.gamma`); on qi2019 ``B_p`` is the
   direction's viscous coefficient ``C_v`` and Coulomb/Stribeck friction is not modelled.
6. ``u = ΔP = (W − Γ)/g±`` (eqs. 40–41), ``g+ = A_1/m_p`` when ``W ≥ Γ`` (u ≥ 0), ``g− = A_2/m_p``
   otherwise.  **Signs** (eqs. 36–38): forward charging raises P_1 by ``u`` and ÿ by ``(A_1/m_p)·u``;
   backward charging raises P_2 by ``|u| = −u`` and changes ÿ by ``−(A_2/m_p)·|u| = g2·u``.  So
   eq. (37)'s ``−(A_2/m_p)·ΔP`` holds with ``ΔP`` read as the (positive) rise of P_2, and eq. (38)'s
   ``Γ + g2·u`` with the signed output ``u = −ΔP_2 < 0``; both say the same.
7. **Direction** from the sign of ``u`` (= the sign of ``W − Γ``, since ``g± > 0``): forward for
   ``u > 0``, backward for ``u < 0``, stop for ``u = 0``.  Lin et al. 2021 says after eq. (41) that a positive
   sliding function moves the piston forward with ``u ≥ 0``; this holds while ``W − Γ`` has the sign
   of ``s``, but when the pressures already accelerate the piston more than ``W`` asks (``s > 0``,
   ``Γ > W``: approaching the target fast) eq. (40) gives ``u < 0``, and only charging chamber B
   realises it.  The equations (40)–(41) are taken over the sentence.
8. ``T_r`` from ``|u|`` and the valve schedule by the DS modulator
   (:class:`~pneumaopt.controllers.ds.DSModulator`; its status ``"ok"``, ``"min-pulse"``, ``"below-min"``,
   ``"saturated"``, or ``"stop"`` for ``u = 0``, becomes the controller's).

The defaults are Lin et al. 2021, §5.1's experiment (Table 3): ``T_t`` 20 ms, ``T_s`` 7 ms, σ 35, ε 5,
k 50, e_min 1 mm (its simulation in §3.4 used σ 80).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .base import BackwardDifference, ControllerBase, Measurement, Settings, setting
from .ds import SAMPLE_PERIOD, DSModulator, PlantTerms, check_period

#: stencil of the reference's finite differences [s]
REF_STEP = SAMPLE_PERIOD


@dataclasses.dataclass(frozen=True)
class SMCDSSettings(Settings):
    """Settings of SMC-DS (SI units; defaults from Lin et al. 2021, §5.1).

    period : controller (PWM) period T_t [s], a whole multiple of 1 ms
    t_sync : synchronised opening time T_s [s]; 0 = tau_open + tau_close of the plant (eq. 27)
    sigma  : sliding-surface weight σ of the error [1/s] (eq. 32)
    eps    : reaching-law constant ε [m/s²] (eq. 33)
    k      : reaching-law rate k [1/s] (eq. 33)
    e_min  : error band inside which every valve is closed [m] (§3.4)
    """

    CONTROLLER = "smc-ds"

    period: float = setting(0.02, "s", "Lin et al. 2021, §5.1 (T_t = 20 ms)", "controller period T_t", low=0, strict=True)
    t_sync: float = setting(0.007, "s", "Lin et al. 2021, §5.1 (T_s = 7 ms), eqs. 26-27",
                            "synchronised opening time T_s (0: tau_open + tau_close)", low=0)
    sigma: float = setting(35.0, "1/s", "Lin et al. 2021, §5.1 (sigma), eq. 32", "weight of the error in s", low=0, strict=True)
    eps: float = setting(5.0, "m/s^2", "Lin et al. 2021, §5.1 (epsilon), eq. 33", "reaching-law constant", low=0, strict=True)
    k: float = setting(50.0, "1/s", "Lin et al. 2021, §5.1 (k), eq. 33", "reaching-law rate", low=0, strict=True)
    e_min: float = setting(0.001, "m", "Lin et al. 2021, §3.4, §5.1 (e_min = 0.001)", "error band: all valves closed", low=0)

    def _check(self) -> None:
        check_period(self.period, self.CONTROLLER)


def reference_derivatives(reference, t: float, h: float = REF_STEP) -> tuple[float, float]:
    """``(ẏ0 [m/s], ÿ0 [m/s²])`` of the vectorised ``reference`` at ``t`` [s] by central differences
    over ``h`` [s]; ``(0, 0)`` without a reference or where a step lies inside the stencil."""
    if reference is None:
        return 0.0, 0.0
    r = np.asarray(reference(np.array((t - h, t, t + h))), dtype=float)
    back, fwd = r[1] - r[0], r[2] - r[1]
    if (back == 0.0) != (fwd == 0.0):
        return 0.0, 0.0
    return float((fwd + back) / (2.0 * h)), float((fwd - back) / (h * h))


class ReferencePreview:
    """The reference's derivatives at controller instants, from values on the grid ``k·h`` evaluated
    in blocks of ``block`` samples (one vectorised call of the reference per block instead of one
    per step).  Instants off the grid fall back to :func:`reference_derivatives`.

    reference : vectorised ``reference(t) -> y_ref`` [m], or ``None`` (derivatives 0)
    h         : stencil and grid step [s]
    """

    def __init__(self, reference, h: float = REF_STEP, block: int = 4096):
        self.reference, self.h, self.block = reference, float(h), int(block)
        self._k0 = 0
        self._values = np.empty(0)

    def derivatives(self, t: float) -> tuple[float, float]:
        """``(ẏ0 [m/s], ÿ0 [m/s²])`` at ``t`` [s], as :func:`reference_derivatives`."""
        if self.reference is None:
            return 0.0, 0.0
        x = t / self.h
        k = round(x)
        if abs(x - k) > 1e-6:
            return reference_derivatives(self.reference, t, self.h)
        i = k - 1 - self._k0
        if i < 0 or i + 3 > self._values.size:
            self._k0 = k - 1
            grid = np.arange(self._k0, self._k0 + self.block + 3) * self.h
            self._values = np.asarray(self.reference(grid), dtype=float)
            i = 0
        r0, r1, r2 = self._values[i], self._values[i + 1], self._values[i + 2]
        back, fwd = r1 - r0, r2 - r1
        if (back == 0.0) != (fwd == 0.0):
            return 0.0, 0.0
        return float((fwd + back) / (2.0 * self.h)), float((fwd - back) / (self.h * self.h))


class SMCDS(ControllerBase):
    """Sliding mode control with differential switching (see the module docs).

    params   : the plant parameter set (flows, geometry, mass, valve delays)
    settings : :class:`SMCDSSettings` or a mapping of its keys

    ``last`` holds the latest step's internals: ``e`` [m], ``v`` [m/s] (estimated ẏ), ``s`` [m/s],
    ``W`` and ``gamma`` [m/s²], ``u`` [Pa]; ``modulator.last`` the DS decision.
    """

    name = "smc-ds"
    settings_cls = SMCDSSettings

    def __init__(self, params, settings=None):
        super().__init__(params, settings)
        s = self.settings
        self.modulator = DSModulator(params, s.period, s.t_sync, self.name)
        self.plant = PlantTerms.of(params)
        self._vel = BackwardDifference(self.period)
        self._preview = ReferencePreview(None)
        self._g_pos = self.plant.area_a / self.plant.mass
        self._g_neg = self.plant.area_b / self.plant.mass
        self.last: dict = {}

    def reset(self, measurement: Measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self._vel.reset(measurement.y)
        self._preview = ReferencePreview(reference)
        self.last = {}

    def step(self, m: Measurement) -> np.ndarray:
        st = self.settings
        v = self._vel(m.y)
        e = m.y_ref - m.y
        if abs(e) < st.e_min:
            self.status = "stop-band"
            self.last = {"e": e, "v": v}
            return self.modulator.stop()
        yd, ydd = self._preview.derivatives(m.t)
        ed = yd - v
        s = ed + st.sigma * e
        sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        w = ydd + st.sigma * ed + st.eps * sgn + st.k * s
        gamma = self.plant.gamma(v, m.pa, m.pb)
        need = w - gamma
        u = need / self._g_pos if need >= 0.0 else need / self._g_neg
        command = self.modulator.command(u, m.y, m.pa, m.pb, m.ps)
        self.status = self.modulator.last.status
        self.last = {"e": e, "v": v, "s": s, "W": w, "gamma": gamma, "u": u}
        return command


__all__ = ["SMCDS", "SMCDSSettings", "ReferencePreview", "reference_derivatives"]
