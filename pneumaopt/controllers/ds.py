"""Differential switching (DS): the valve modulator of Lin et al. 2021, §3.1–3.2, shared by SMC-DS and PID-DS.

A DS controller decides once per period ``T_t`` a signed pressure variation ``u = ΔP`` [Pa]; this
module turns it into the (m, 4) valve schedule of that period on the 0.1 ms edge grid
(``m = T_t / 0.1 ms``), exactly as Lin et al. 2021, Table 2.  Every valve that is open starts at the
beginning of the period:

============  ===============  ====  ================
valve         forward (u > 0)  stop  backward (u < 0)
============  ===============  ====  ================
v1 supply→A   T_s + T_r        0     T_t
v2 A→exhaust  T_s              0     T_t
v3 supply→B   T_t              0     T_s + T_r
v4 B→exhaust  T_t              0     T_s
============  ===============  ====  ================

Forward charges chamber A for the differential time ``T_r`` after both of its valves were open for
the synchronised time ``T_s``, while both valves of chamber B stay open (its pressure tends to the
fixed-volume balance pressure ``P_b``, 2.42e5 Pa on lin2021); backward is the mirror image; stop
closes everything.  Command semantics are those of docs/design.md §3.3: a valve opens ``τ_open`` after its
command rises and closes ``τ_close`` after it falls.  Since the two valves of a chamber share their
delays, the charging valve stays open exactly ``T_r`` longer than the discharging one.

Timing (Lin et al. 2021, eqs. 26–30)
----------------------------
* ``T_o1 = τ_open`` and ``T_o2 = τ_close`` of the plant (the minimum opening and closing times of
  eq. 26).  ``T_s`` is the controller's ``t_sync`` setting (Lin et al. 2021, §5.1: 7 ms), or
  ``T_o1 + T_o2`` (eq. 27) when ``t_sync = 0``.  It must satisfy (26): ``T_o1 + T_o2 ≤ T_s ≤ T_t``;
  a value outside is a :class:`~pneumaopt.errors.ConfigError` when the controller is built for the
  plant.
* ``T_r = |ΔP| / Ṗ`` (eq. 29) with ``Ṗ = γ·R·T/V · ṁ(P_s, P)`` (eq. 28): eq. (30) read as docs/design.md §5
  says, the fixed-volume pressure rate *at the chamber's present state* — ``V`` the present volume of
  the chamber being charged (``A_a·y + V0a`` forward, ``A_b·(L − y) + V0b`` backward, from the
  measured position), ``P`` its measured pressure, ``P_s`` the measured supply pressure and ``ṁ`` the
  plant model's own charging-valve flow (``flows`` of :mod:`pneumaopt.models`, compiled once with
  :func:`pneumaopt.native.compile_functions`: one source of truth, evaluated numerically).  The
  integral of eq. (30) over ``[t, t + T_r]`` is replaced by ``ṁ·T_r`` at the present state, which
  removes the implicit equation.
* Bounds (26): ``T_o1 + T_o2 ≤ T_r ≤ T_t − T_o1 − T_o2``, and also ``T_r ≤ T_t − T_s`` so that the
  charging pulse fits in its period (the same bound when ``T_s`` is eq. 27; on qi2019 with
  ``T_s = 7 ms`` and delays 4 + 1 ms it is the tighter one: 13 ms instead of 15 ms).
* **Below the minimum**: the valves' minimum opening and closing times leave a gap in what one
  period can deliver: the realisable increments are ``{0} ∪ [Ṗ·T_r,min, Ṗ·T_r,max]``.  A computed
  ``0 < T_r < T_r,min`` is replaced by the *nearest* realisable one: ``T_r,min`` (status
  ``"min-pulse"``) when ``T_r ≥ T_r,min / 2``, else "stop" (all valves closed, status
  ``"below-min"``) — the quantiser that makes the delivered increment closest to the requested one
  and biases it neither up nor down.  The alternatives are biased, with consequences one can work
  out beforehand on lin2021 (mid-stroke, ``Ṗ ≈ 3.5e6 Pa/s`` near ``P_b``, so ``Ṗ·T_r,min ≈ 25 kPa``,
  i.e. 11 N on A_1, ≈ 2 mm of travel in one 20 ms period):

  - always rounding up over-delivers every small request by up to a whole minimum increment; the
    excess must be undone by an opposite pulse, itself at least a minimum increment — a limit
    cycle of a few mm about the target that never enters a 1 mm band reliably;
  - always stopping under-delivers and creates a second, state-dependent dead band: at rest near
    the target the sliding-mode law of Lin et al. 2021 (σ 35, ε 5, k 50) asks for ``m_p·(ε + k·σ·e)/A_1``,
    which reaches 25 kPa only beyond ``e ≈ 2.4 mm`` — the piston would stay there, although seed
    000 §3.4 gives ``e_min`` (1 mm) the role of the accuracy limit.

  Stopping (all valves closed) is the right "zero": it keeps both chambers' air, whereas a forward
  or backward pattern also drives the chambers' pressures towards ``P_b`` during ``T_s``.
* A computed ``T_r`` above the maximum is cut to the maximum (status ``"saturated"``); so is a
  charging rate ``Ṗ ≤ 0`` (the chamber at or above the supply pressure: no ``T_r`` reaches ``|ΔP|``).
* **Grid**: edges lie on the 0.1 ms grid (:data:`EDGE_GRID`).  ``T_s`` and ``T_r`` are rounded to the
  nearest grid cell (halves up); the bounds are rounded inwards (the minimum up, the maximum down),
  so that (26) holds for the rounded times.  ``T_s = 0`` (eq. 27) is rounded up.
"""
from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import casadi as ca
import numpy as np

from ..errors import ConfigError
from ..models import GAMMA, R_AIR, get_model
from ..native import compile_functions

#: the sampling period the controller periods must be a whole multiple of [s] (docs/design.md §3.1 Ts,
#: Lin et al. 2021, §4.3: the 1 ms acquisition loop)
SAMPLE_PERIOD = 1e-3
#: the edge grid of the valve schedules [s] (docs/design.md §3.3: at most 0.1 ms)
EDGE_GRID = 1e-4

#: directions of Table 2
FORWARD, STOP, BACKWARD = 1, 0, -1

_TOL = 1e-9  # relative tolerance of "whole number of grid cells"


def cells(duration: float, grid: float = EDGE_GRID) -> int:
    """The number of grid cells nearest to ``duration`` [s] (halves rounded up)."""
    return int(math.floor(duration / grid + 0.5))


def check_period(period: float, controller: str) -> None:
    """Raise :class:`ConfigError` unless ``period`` [s] is a whole multiple of 1 ms."""
    n = period / SAMPLE_PERIOD
    k = round(n)
    if k < 1 or abs(n - k) > _TOL * max(1.0, n):
        fix = f"{max(k, 1) * SAMPLE_PERIOD:g}"
        raise ConfigError(f"setting 'period' of controller '{controller}' must be a whole multiple of the "
                          f"{SAMPLE_PERIOD * 1e3:g} ms sampling period [s], got {period!r}. Use e.g. period = {fix}.")


def table2_schedule(direction: int, s_cells: int, r_cells: int, m: int) -> np.ndarray:
    """The valve schedule of one period by Lin et al. 2021, Table 2 (every open valve starts at the period
    start).

    direction : :data:`FORWARD` (+1), :data:`STOP` (0) or :data:`BACKWARD` (−1)
    s_cells   : synchronised opening time ``T_s`` in grid cells
    r_cells   : differential opening time ``T_r`` in grid cells
    m         : cells per period (``T_t`` / grid); requires ``s_cells + r_cells ≤ m``

    Returns an (m, 4) int8 array of commands (columns v1..v4).
    """
    out = np.zeros((m, 4), dtype=np.int8)
    if direction == STOP:
        return out
    if direction not in (FORWARD, BACKWARD):
        raise ConfigError(f"direction must be +1 (forward), 0 (stop) or -1 (backward), got {direction!r}.")
    if not (0 <= s_cells and 0 <= r_cells and s_cells + r_cells <= m):
        raise ConfigError(f"T_s + T_r = {s_cells} + {r_cells} cells does not fit in a period of {m} cells; "
                          f"both must be >= 0 and their sum at most the period.")
    charge, vent, other = (0, 1, (2, 3)) if direction == FORWARD else (2, 3, (0, 1))
    out[: s_cells + r_cells, charge] = 1
    out[:s_cells, vent] = 1
    out[:, other] = 1
    return out


# ---- the plant terms the DS controllers use -------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PlantTerms:
    """What the DS controllers take from a plant parameter set (SI units).

    area_a, area_b : piston areas A_1, A_2 [m²]
    mass           : moving mass m_p [kg]
    f_ext          : external force along +y [N]
    b_pos, b_neg   : viscous coefficient B_p [N·s/m] for ẏ ≥ 0 and ẏ < 0

    ``B_p``: lin2021's ``damping`` (Lin et al. 2021, eq. 23) for both directions.  qi2019 has no ``B_p``: its
    friction (Qi, Bone & Zhang 2019, eq. 19) is Stribeck + Coulomb + viscous; the friction-free force balance of
    Lin et al. 2021, eq. (39) keeps its viscous part only, ``C_v,p`` for ẏ ≥ 0 and ``C_v,n`` for ẏ < 0 (the
    Coulomb and Stribeck terms, 78–81 N, are left to the feedback, as Lin et al. 2021 leaves stiction).
    """

    area_a: float
    area_b: float
    mass: float
    f_ext: float
    b_pos: float
    b_neg: float

    @classmethod
    def of(cls, params) -> "PlantTerms":
        if hasattr(params, "damping"):
            b_pos = b_neg = float(params.damping)
        elif hasattr(params, "cv_pos"):
            b_pos, b_neg = float(params.cv_pos), float(params.cv_neg)
        else:
            b_pos = b_neg = 0.0
        return cls(float(params.area_a), float(params.area_b), float(params.mass), float(params.f_ext),
                   b_pos, b_neg)

    def gamma(self, v: float, pa: float, pb: float) -> float:
        """Γ of Lin et al. 2021, eq. (39) [m/s²]: the friction-free acceleration at velocity ``v`` [m/s] and
        pressures ``pa``, ``pb`` [Pa abs], ``(−B_p·v + A_1·P_1 − A_2·P_2 + F_ex) / m_p``.  Eq. (39) as
        printed drops the external force ``F_ex`` of eq. (23); it is included here (on lin2021
        ``F_ex = −P0·(A_1 − A_2) = −5 N`` is 4.2 m/s², of the order of the reaching gain ε = 5 m/s²)."""
        b = self.b_pos if v >= 0.0 else self.b_neg
        return (pa * self.area_a - pb * self.area_b + self.f_ext - b * v) / self.mass


def check_plant(params, controller: str) -> None:
    """Raise :class:`ConfigError` unless ``params`` is a plant parameter set."""
    if params is None or not hasattr(params, "MODEL") or not hasattr(params, "to_vector"):
        raise ConfigError(f"controller '{controller}' needs the plant parameter set (it uses the plant's flows, "
                          f"areas, mass and valve delays), got {params!r}. Build it as "
                          f"controller_class('{controller}')(load_plant('lin2021')).")


# ---- charging rates ---------------------------------------------------------------------------------
@lru_cache(maxsize=None)
def rates_function(model_name: str) -> ca.Function:
    """``ds_rates(x, ps, p) -> (rate_a, rate_b)``: the fixed-volume pressure rates [Pa/s] of chambers A
    and B charged through v1 and v3, ``γ·R·T/V · ṁ(P_s, P)`` (Lin et al. 2021, eq. 28), at state
    ``x = [y, v, pa, pb]`` with supply pressure ``ps`` [Pa abs] in place of the parameter's; ``ṁ`` is the
    plant model's ``flows`` and ``V`` its ``volumes`` (the same expressions the simulator integrates)."""
    model = get_model(model_name)
    x, ps = ca.SX.sym("x", 4), ca.SX.sym("ps")
    keys = model.params_cls.keys()
    i = keys.index("p_supply")
    p = model.p
    p_meas = ca.vertcat(p[:i], ps, p[i + 1:])
    m1, _, m3, _ = model.flows(x, p_meas)
    P = {k: p_meas[j] for j, k in enumerate(keys)}
    va, vb = model.volumes(x[0], P)
    k = GAMMA * R_AIR * P["temperature"]
    return ca.Function("ds_rates", [x, ps, p], [k * m1 / va, k * m3 / vb], ["x", "ps", "p"],
                       ["rate_a", "rate_b"])


@dataclasses.dataclass(frozen=True)
class DSDecision:
    """What the modulator made of one period's request.

    direction : +1 forward, 0 stop, −1 backward (Table 2)
    dp        : the requested pressure variation u = ΔP [Pa] (signed: > 0 charges A)
    rate      : the charging rate Ṗ of the chamber charged [Pa/s] (NaN for stop)
    t_sync    : T_s applied [s] (0 for stop)
    t_diff    : T_r applied [s] (0 for stop)
    status    : "ok", "min-pulse" (T_r raised to its minimum), "below-min" (too small a request:
                stop), "saturated" (T_r cut to its maximum) or "stop" (u = 0)
    """

    direction: int
    dp: float
    rate: float
    t_sync: float
    t_diff: float
    status: str


class DSModulator:
    """The DS modulator for one plant and one period (see the module docs for every rule).

    params : plant parameter set (its delays, geometry and flow law)
    period : ``T_t`` [s], a whole multiple of 1 ms
    t_sync : ``T_s`` [s]; 0 = ``τ_open + τ_close`` (eq. 27)
    name   : the controller's name, for error messages

    Attributes (after construction): ``m`` cells per period, ``s_cells`` (``T_s``), ``r_min`` and
    ``r_max`` (the bounds of ``T_r``) in cells of :data:`EDGE_GRID`; ``last`` the
    :class:`DSDecision` of the latest :meth:`command`.
    """

    def __init__(self, params, period: float, t_sync: float = 0.0, name: str = "ds"):
        check_plant(params, name)
        check_period(period, name)
        self.params, self.period, self.grid = params, float(period), EDGE_GRID
        self.m = cells(self.period)
        t_o = float(params.tau_open) + float(params.tau_close)
        self.t_o = t_o
        t_o_cells = math.ceil(t_o / EDGE_GRID - _TOL)
        where = f"controller '{name}' on plant '{params.MODEL}'"
        if t_sync == 0.0:
            self.s_cells = t_o_cells
        else:
            self.s_cells = cells(t_sync)
            if self.s_cells < t_o_cells:
                raise ConfigError(f"{where}: setting 't_sync' must be >= tau_open + tau_close = {t_o * 1e3:g} ms "
                                  f"(Lin et al. 2021, eq. 26: a shorter synchronised opening leaves the valves half "
                                  f"open), got {t_sync * 1e3:g} ms. Use t_sync >= {t_o_cells * EDGE_GRID:g} s, "
                                  f"or t_sync = 0 for eq. 27 (T_s = tau_open + tau_close).")
        if self.s_cells > self.m:
            raise ConfigError(f"{where}: setting 't_sync' ({self.s_cells * EDGE_GRID * 1e3:g} ms) must not exceed "
                              f"the period ({self.period * 1e3:g} ms) (Lin et al. 2021, eq. 26). Lower t_sync or lengthen "
                              f"the period.")
        self.r_min = t_o_cells
        self.r_max = min(math.floor((self.period - t_o) / EDGE_GRID + _TOL), self.m - self.s_cells)
        if self.r_max < self.r_min:
            need = (self.s_cells + self.r_min) * EDGE_GRID
            need = max(need, 2 * t_o)
            raise ConfigError(f"{where}: the period {self.period * 1e3:g} ms leaves no differential opening time "
                              f"within Lin et al. 2021, eq. 26 (T_o1 + T_o2 = {t_o * 1e3:g} ms <= T_r <= T_t - T_o1 - T_o2, "
                              f"T_s + T_r <= T_t with T_s = {self.s_cells * EDGE_GRID * 1e3:g} ms). Use a period of "
                              f"at least {math.ceil(need / SAMPLE_PERIOD - _TOL) * SAMPLE_PERIOD:g} s "
                              f"(Lin et al. 2021, §3.2 suggests 2.5 to 5 times T_o1 + T_o2).")
        # compiled charging rates: fixed buffers, the parameter vector written once
        self._rates = compile_functions([rates_function(params.MODEL)], f"{params.MODEL}_ds_rates")[0]
        self._x, self._ps, self._p = self._rates.inputs
        self._p[:] = params.to_vector()
        self._ra, self._rb = self._rates.outputs
        self._stop = table2_schedule(STOP, 0, 0, self.m)
        # every schedule this modulator can send, built once: [direction (0 fwd, 1 back), T_r cells]
        self._table = np.stack([np.stack([table2_schedule(d, self.s_cells, r, self.m) for r in range(self.r_max + 1)])
                                for d in (FORWARD, BACKWARD)])
        self.last = DSDecision(STOP, 0.0, math.nan, 0.0, 0.0, "stop")

    # ---- timing --------------------------------------------------------------------------------
    @property
    def t_sync(self) -> float:
        """``T_s`` applied [s] (on the grid)."""
        return self.s_cells * EDGE_GRID

    @property
    def t_diff_bounds(self) -> tuple[float, float]:
        """``(T_r min, T_r max)`` [s] on the grid (eq. 26 and ``T_s + T_r ≤ T_t``)."""
        return self.r_min * EDGE_GRID, self.r_max * EDGE_GRID

    def rates(self, y: float, pa: float, pb: float, ps: float) -> tuple[float, float]:
        """Charging rates ``(Ṗ_a, Ṗ_b)`` [Pa/s] of chambers A (through v1) and B (through v3) at
        position ``y`` [m], pressures ``pa``, ``pb`` and supply ``ps`` [Pa abs] (eq. 28)."""
        x = self._x
        x[0], x[2], x[3] = y, pa, pb
        self._ps[0] = ps
        self._rates.run()
        return float(self._ra[0]), float(self._rb[0])

    def diff_cells(self, dp: float, rate: float) -> tuple[int, str]:
        """``T_r`` in grid cells for ``|dp|`` [Pa] at charging rate ``rate`` [Pa/s] (eq. 29, bounds of
        eq. 26, nearest cell) and the status: ``"ok"``, ``"saturated"`` (cut to the maximum),
        ``"min-pulse"`` (raised to the minimum) or ``"below-min"`` (0 cells: the period is "stop")."""
        if not rate > 0.0:
            return self.r_max, "saturated"
        raw = abs(dp) / rate / EDGE_GRID
        if raw >= self.r_max:
            return self.r_max, "saturated"
        if raw < self.r_min:
            return (self.r_min, "min-pulse") if 2.0 * raw >= self.r_min else (0, "below-min")
        return max(int(math.floor(raw + 0.5)), self.r_min), "ok"

    def dp_max(self, rate: float) -> float:
        """The largest |ΔP| [Pa] one period delivers at charging rate ``rate`` [Pa/s] (``T_r`` max)."""
        return max(rate, 0.0) * self.r_max * EDGE_GRID

    # ---- schedules ------------------------------------------------------------------------------
    def stop(self) -> np.ndarray:
        """The "stop" schedule (all valves closed) as a fresh (m, 4) int8 array."""
        self.last = DSDecision(STOP, 0.0, math.nan, 0.0, 0.0, "stop")
        return self._stop.copy()

    def command(self, dp: float, y: float, pa: float, pb: float, ps: float) -> np.ndarray:
        """The schedule of one period for the pressure variation ``dp`` = u = ΔP [Pa] (> 0 charges A:
        forward, < 0 charges B: backward, 0: stop) at the measured state; see :meth:`rates`."""
        if dp == 0.0:
            return self.stop()
        ra, rb = self.rates(y, pa, pb, ps)
        return self.command_at(dp, ra, rb)

    def command_at(self, dp: float, rate_a: float, rate_b: float) -> np.ndarray:
        """As :meth:`command` with the charging rates [Pa/s] already evaluated."""
        if dp == 0.0:
            return self.stop()
        direction = FORWARD if dp > 0.0 else BACKWARD
        rate = rate_a if dp > 0.0 else rate_b
        n, status = self.diff_cells(dp, rate)
        if n == 0:
            self.last = DSDecision(STOP, float(dp), rate, 0.0, 0.0, status)
            return self._stop.copy()
        self.last = DSDecision(direction, float(dp), rate, self.s_cells * EDGE_GRID, n * EDGE_GRID, status)
        return self._table[0 if direction == FORWARD else 1, n].copy()


__all__ = ["SAMPLE_PERIOD", "EDGE_GRID", "FORWARD", "STOP", "BACKWARD", "cells", "check_period",
           "table2_schedule", "PlantTerms", "check_plant", "rates_function", "DSDecision", "DSModulator"]
