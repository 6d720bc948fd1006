"""Optional high-fidelity valve model of lin2021: N-MOSFET driver, solenoid and spool (seed 000 §2.1–2.3).

The default lin2021 plant switches its valves with pure delays (``tau_open`` 5 ms, ``tau_close``
2 ms, DESIGN §3.2–3.3).  This module is the electromechanical model behind them in the seed
(eqs. 1–16): a DC solid-state relay represented by an N-MOSFET (eq. 1), the solenoid's magnetic
circuit and coil (eqs. 2–11), the magnetic force (eq. 12) and the spool's motion (eqs. 13–16).
It is a symbolic CasADi model ``xdot = f(x, u, p, p_in)`` with

* state ``x = [I, x, xdot]`` — coil current [A], spool travel from its seat [m], spool velocity [m/s];
* input ``u`` — the 0/1 gate command (the gate-source voltage is ``u·v_gate``);
* ``p`` — the parameter vector in :meth:`ValveEMParameters.keys` order;
* ``p_in`` — the valve's inlet pressure [Pa abs] (eq. 14).

The valve's opening fraction is ``x / x_max`` (0 on the seat, 1 against the stop).  When this model
drives the flow, the orifice flow of eq. 17 is scaled by that fraction, i.e. the sonic conductance
``C_s·rho`` grows linearly with the spool travel — an assumption (the paper gives no area law; a
poppet's curtain area ``pi·d·x`` is linear in the lift below the seat area).

Equations as implemented (``mu_a`` = ``mu_air``, ``mu_f = core_mu_r·mu_a``)
---------------------------------------------------------------------------
* air gap, eq. 10: two gaps in series, ``L_a = 2·(x_max − x)``; the gap closes as the spool opens.
* inductance, eq. 7: ``l(x) = A_r·mu_a·mu_f·N² / (mu_a·L_f + mu_f·L_a)``.
* flux, eq. 4/6: ``phi = l·I / N``.
* coil, eq. 8: ``V_coil = r·I + d(l·I)/dt = r·I + l·dI/dt + (dl/dx)·xdot·I``, which is eq. 11.
* force, eq. 12: ``F_m = phi² / (A_r·mu_a) = A_r·mu_a·mu_f²·N²·I² / (mu_a·L_f + mu_f·L_a)²`` — two
  gaps of area ``A_r`` each pulling ``phi²/(2·A_r·mu_a)``; it equals the co-energy force
  ``½·I²·dl/dx`` of the inductance above, so the electrical and mechanical parts exchange energy
  consistently.
* motion, eqs. 13–16: ``m_j·x'' + B_j·x' + k_s·(x + q) = F_m + A_d1·P_in``.
* driver, eq. 1: with ``V_DSAT = u·v_gate − V_T`` the MOSFET conducts for ``V_DSAT > 0``; in the
  triode region the drain-source drop at the coil current ``I`` is
  ``V_DS = V_DSAT − sqrt(V_DSAT² − 2·I/eps)`` (eq. 1 solved for ``V_DS``, the root below ``V_DSAT``),
  and the coil sees ``V_coil = v_supply − V_DS``.  Once ``I`` reaches ``eps·V_DSAT²/2`` the MOSFET
  saturates and acts as a current limit: ``dI/dt`` is capped at 0 there (the drain voltage rises
  to absorb the rest), and the simulator clips ``I`` to that limit like a hard stop.
* free-wheel: when the MOSFET turns off, the coil current flows on through a free-wheel diode across
  the coil (assumption below): ``V_coil = −v_freewheel`` while ``I > 0``; the diode blocks reverse
  current, so ``I`` stays at 0 once it gets there.
* hard stops: the spool travel is limited to ``[0, x_max]`` (seat and stop).  A spool resting on a
  stop and pushed into it stays there (``x' = x'' = 0``); an impact is inelastic (the simulator
  locates it within the step and sets the velocity to 0 and the position to the stop).

Typos of the printed equations resolved here
--------------------------------------------
* eq. 8 prints ``rI + lI + lI``; it is ``r·I + l·İ + l̇·I`` (Faraday's law on ``N·phi = l·I``).
* eq. 9's last term carries ``L_a``; it must be ``dL_a/dt`` (= ``−2·x'``), which is what eq. 11 has.
* eq. 10 gives ``L_a/2 = x_max − x``: ``L_a`` is the total of two equal gaps, ``2·(x_max − x)``.
* eq. 12: ``2·phi²/(2·A_r·nu_a)`` is the force of two gaps; its printed right-hand side is correct.
* eq. 13 prints ``m_j·x'' + B_j·x``; the damping acts on the velocity, ``B_j·x'``.
* eq. 15 prints ``F_s = k_s·x + q`` with ``q`` given in metres (Table 1, "spring pre-tension
  0.001 m"); ``q`` is read as a pre-compression, so ``F_s = k_s·(x + q)`` and the pre-load is
  ``k_s·q = 10 N``.
* eq. 16 prints ``(B_j + k_s)·x`` and ``A_d1·F_i − q``; it is ``B_j·x' + k_s·x`` and
  ``A_d1·P_in − k_s·q``.
* eq. 2's ``nu_fa`` is the relative permeability ``nu_f/nu_a``; it is taken as a true relative
  permeability, ``mu_f = 110·mu_0`` (any other reading of "110" gives a dimensionally broken
  circuit).

Values the paper omits (assumptions; each field's ``source`` says so)
--------------------------------------------------------------------
* ``v_supply = 24 V``: the MX821 is driven as a "24 V/DC" valve (seed 000 §3.4, §4).
* ``v_gate = 5 V``: the TTL level of §2.1, taken as the MOSFET's gate-source voltage as the paper does.
* ``v_threshold = 2 V`` and ``drivability = 3 A/V²``: a logic-level power MOSFET; its on-resistance
  ``1/(eps·V_DSAT) ≈ 0.11 Ω`` is typical of small DC SSRs (the paper's KYOTTO KF0604D is a 60 V /
  4 A part), and its saturation current ``eps·V_DSAT²/2 = 13.5 A`` is far above the 2.4 A coil
  current, so the SSR never limits the valve.
* ``v_freewheel = 0.7 V``: a plain free-wheel diode across the coil, the usual protection that DC SSR
  makers require for inductive loads (a Zener in series would speed the release; set
  ``v_freewheel`` to diode + Zener voltage, at most ``60 V − v_supply`` for a 60 V SSR).
* ``mass = 6.7e-3 kg``: a steel moving core of the flux-path cross-section ``A_r`` and an assumed
  length of 10 mm (``7850 kg/m³ · 8.5e-5 m² · 0.01 m``); the push pin is light beside it.
* ``pressure_area = 1.77e-6 m²`` (``A_d1``): the seat of a 1.5 mm orifice, the size whose choked flow
  matches ``C_s·rho = 3.4e-9 kg/(Pa·s)`` with a discharge coefficient of 0.8.  With the paper's sign
  (eq. 13) the inlet pressure helps to open the valve; ``F_p = A_d1·P_in`` with ``P_in`` absolute as
  printed (``A_d2 ≈ 0``).  At 3e5 Pa it is 0.53 N against the 10 N spring pre-load.
* ``mu_air = 4·pi·1e-7 H/m`` (air's relative permeability is 1 to within 4e-7).

What the model gives with the Table 1 values — and why it is far from 5 ms / 2 ms
----------------------------------------------------------------------------------
Table 1 gives ``N = 1.05e4`` turns on ``A_r = 8.5e-5 m²`` with an iron path that is worth
``L_f/110 = 0.91 mm`` of air.  Eq. 7 then gives ``l = 7.60 H`` with the valve closed (gap 0.64 mm)
and ``l = 12.95 H`` fully open, so the coil's time constant ``l/r`` is 0.76–1.3 s; at the steady
2.37 A the flux density would be 20–34 T (iron saturates near 2 T, which the linear magnetic
circuit of eqs. 2–7 ignores) and the magnetic force 28–80 kN against a 10–13 N spring.  With the
assumptions above, ``valve_timing()`` at ``p_in = 3e5 Pa`` gives:

* opening: the spool leaves its seat when the current reaches the pull-in current of 43.9 mA, at
  14.0 ms (the coil must first build the flux linkage ``l·I_pull ≈ 0.33 Wb`` at ~24 V), and is fully
  open at **16.5 ms** (peak current 45.4 mA) — three times the paper's 5 ms, but of its order;
* closing after a long command (from the steady 2.37 A): the current has to fall to the release
  current of 29.8 mA through the free-wheel diode with the 1.3 s time constant; the spool leaves its
  stop after 4.14 s and is seated at **4.19 s** — three orders of magnitude above the paper's 2 ms.
  The last 49 ms are a slow return: the diode keeps the flux nearly constant, and at constant flux
  the magnetic force does not weaken as the gap opens;
* closing after a 20 ms command (``valve_timing(t_on=0.02)``; the paper's valves are switched within
  20 ms periods, so the current never gets near 2.37 A): first motion 85.6 ms, closed 134 ms.

No choice of the omitted values brings the closing near 2 ms.  A Zener clamp of 36 V, about the largest a
60 V SSR allows at 24 V (``v_freewheel = 36.7``), still gives 637 ms; a lower supply voltage slows the
opening and barely shortens the closing (12 V: 32 ms / 3.3 s), a higher one does the reverse.  So the
supply voltage (24 V, the valve's rating), the plain diode (the usual practice) and the reading
``mu_f = 110·mu_0`` (the only dimensionally sound one) are kept at their most defensible values and
the result is reported as it is.  The cause is the inductance the table implies, most likely through
the turn count: ``l`` scales with ``N²``, and ``turns = 1.05e3`` (not the default) would give a
76–130 mH coil, typical of a small 24 V valve, with 2.6 ms opening and 26 ms closing (6.3 ms with the
36 V clamp).  The pure-delay valve of the default plant remains the reference.

Use
---
``valve_em_function()`` returns the CasADi ``Function`` ``valve_em_xdot(x, u, p, p_in)``;
``simulate_valve`` integrates a command with a fixed-step RK4 (default step 1e-5 s, 1/500 of the
spool's 5.1 ms natural period ``2·pi·sqrt(m_j/k_s)``) in which impacts on the stops and departures from
them are located inside the step, so the timings converge with the RK4 order: halving the step
changes them by less than 1e-8 s (see the tests); ``valve_timing`` reports the opening and closing
times; ``inductance``, ``magnetic_force``, ``mosfet_drop``, ``steady_current``, ``pull_in_current``,
``release_current`` and ``opening_fraction`` evaluate the same formulas numerically.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from typing import ClassVar, Sequence

import casadi as ca
import numpy as np
import tomli_w

from ..errors import ConfigError, SolverError, suggest
from ..params.base import param
from ..fieldset import FieldSet

__all__ = ["ValveEMParameters", "ValveSimulation", "ValveTiming", "valve_em_function", "simulate_valve",
           "valve_timing", "inductance", "magnetic_force", "mosfet_drop", "steady_current",
           "pull_in_current", "release_current", "opening_fraction", "STATE_NAMES"]

#: names of the state vector entries, in order
STATE_NAMES = ("current", "position", "velocity")

_SEED = "seed 000 Table 1"


@dataclasses.dataclass(frozen=True)
class ValveEMParameters(FieldSet):
    """Parameters of the electromechanical valve model (SI units; field order = CasADi ``p`` order)."""

    KIND: ClassVar[str] = "parameter"
    MODEL: ClassVar[str] = "valve_em"

    @classmethod
    def owner(cls) -> str:
        return f"model '{cls.MODEL}'"

    turns: float = param(1.05e4, "1", f"{_SEED} (N)", "number of solenoid turns", low=0, strict=True)
    resistance: float = param(10.0, "ohm", f"{_SEED} (r)", "coil resistance", low=0, strict=True)
    core_length: float = param(0.1, "m", f"{_SEED} (L_f)", "length of the magnetic circuit inside the fixed core",
                               low=0, strict=True)
    core_mu_r: float = param(110.0, "1", f"{_SEED} (nu_fa), read as mu_f = 110*mu_0",
                             "relative permeability of the fixed core", low=1.0)
    flux_area: float = param(8.5e-5, "m^2", f"{_SEED} (A_r)", "effective cross-section of the flux path",
                             low=0, strict=True)
    x_max: float = param(3.2e-4, "m", f"{_SEED} (x_max)", "spool travel from seat to stop", low=0, strict=True)
    damping: float = param(0.21, "N*s/m", f"{_SEED} (B_j)", "viscous damping of the spool", low=0)
    spring_rate: float = param(1.0e4, "N/m", f"{_SEED} (k_s)", "return spring rate", low=0)
    spring_preload: float = param(1.0e-3, "m", f"{_SEED} (q), read as a pre-compression: force k_s*q",
                                  "pre-compression of the return spring with the valve closed", low=0)
    mass: float = param(6.7e-3, "kg", "assumption: steel moving core of section A_r and 10 mm length",
                        "moving mass (core, push pin, spool) m_j", low=0, strict=True)
    pressure_area: float = param(1.767e-6, "m^2", "assumption: seat of a 1.5 mm orifice, matching C_s*rho "
                                 "with discharge coefficient 0.8", "effective pressure area A_d1 (eq. 14; "
                                 "positive: the inlet pressure pushes the valve open)")
    v_supply: float = param(24.0, "V", "assumption: the MX821 is a 24 V DC valve (seed 000 §3.4)",
                            "supply voltage of the valve coil", low=0, strict=True)
    v_gate: float = param(5.0, "V", "assumption: 5 V TTL gate drive (seed 000 §2.1)",
                          "gate-source voltage when the command is on", low=0)
    v_threshold: float = param(2.0, "V", "assumption: logic-level power MOSFET",
                               "MOSFET threshold voltage V_T", low=0)
    drivability: float = param(3.0, "A/V^2", "assumption: on-resistance 1/(eps*V_DSAT) ~ 0.11 ohm, typical "
                               "of a small DC SSR", "MOSFET drivability factor eps (eq. 1)", low=0, strict=True)
    v_freewheel: float = param(0.7, "V", "assumption: plain free-wheel diode across the coil",
                               "reverse coil voltage while the current free-wheels after turn-off", low=0)
    mu_air: float = param(4e-7 * math.pi, "H/m", "assumption: air as vacuum, mu_0",
                          "permeability of air nu_a", low=0, strict=True)

    def _check(self) -> None:
        if self.v_gate <= self.v_threshold:
            raise ConfigError(f"v_gate ({self.v_gate:g} V) must exceed v_threshold ({self.v_threshold:g} V) "
                              f"for model '{self.MODEL}', or the MOSFET never turns on; raise v_gate or "
                              f"lower v_threshold.")

    # ---- TOML ----------------------------------------------------------------------------------
    def to_toml(self) -> str:
        """The file text: ``model = "valve_em"`` and a ``[parameters]`` table."""
        return tomli_w.dumps({"model": self.MODEL, "parameters": self.to_dict()})

    @classmethod
    def from_toml(cls, text: str, *, where: str = "<string>") -> "ValveEMParameters":
        """Parse :meth:`to_toml` text; keys left out take the default values, unknown keys are errors."""
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{where}: not valid TOML ({exc}). Fix the syntax; a valve file holds "
                              f"'model = \"{cls.MODEL}\"' and a [parameters] table.") from None
        allowed = ("model", "parameters")
        for k in doc:
            if k not in allowed:
                raise ConfigError(f"{where}: unknown top-level key '{k}'." + suggest(k, allowed))
        model = doc.get("model", cls.MODEL)
        if model != cls.MODEL:
            raise ConfigError(f"{where}: model must be \"{cls.MODEL}\", got {model!r}.")
        try:
            return cls.from_dict(doc.get("parameters", {}), where=where)
        except ConfigError as exc:
            msg = str(exc)
            raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None


# ---- the physics, written once for floats, numpy arrays and CasADi symbols ------------------------
class _P:
    """Attribute access to a parameter vector (numbers or CasADi symbols) by key."""

    def __init__(self, vector):
        for i, k in enumerate(ValveEMParameters.keys()):
            setattr(self, k, vector[i])


def _as_p(params: "ValveEMParameters | None") -> _P:
    if params is None:
        params = ValveEMParameters()
    if not isinstance(params, ValveEMParameters):
        raise ConfigError(f"expected a ValveEMParameters, got {type(params).__name__}; build one with "
                          f"ValveEMParameters() or ValveEMParameters.from_dict({{...}}).")
    return _P(params.to_vector().tolist())


def _magnetics(P: _P, pos):
    """Inductance l(x) [H] (eq. 7 with eq. 10) and its derivative dl/dx [H/m]."""
    gap = 2.0 * (P.x_max - pos)                                  # L_a, eq. 10
    mu_f = P.core_mu_r * P.mu_air
    den = P.mu_air * P.core_length + mu_f * gap
    num = P.flux_area * P.mu_air * mu_f * P.turns ** 2
    return num / den, 2.0 * mu_f * num / den ** 2


def _force_constant(P: _P, pos):
    """F_m / I² [N/A²] (eq. 12) = ½·dl/dx."""
    return 0.5 * _magnetics(P, pos)[1]


def _ode(P: _P, state, u, p_in, stops: str = "hard"):
    """The right-hand side as CasADi SX expressions; returns (xdot, i_sat, conducting).

    stops : "hard" — the model (the spool rests on a stop it is pushed into); "free" — no stops
            (used to locate an impact inside a step); "pinned" — the spool held where it is (used to
            locate the instant it leaves a stop)
    """
    cur, pos, vel = state[0], state[1], state[2]
    ind, dind = _magnetics(P, pos)
    # spool (eqs. 12-16) with hard stops
    f_static = 0.5 * dind * cur ** 2 + P.pressure_area * p_in - P.spring_rate * (pos + P.spring_preload)
    f_net = f_static - P.damping * vel
    # a spool resting on a stop and pushed into it stays there; a moving one is free (its impact is
    # an event of the simulator)
    held = ca.logic_and(vel == 0, ca.logic_or(ca.logic_and(pos <= 0, f_net <= 0),
                                              ca.logic_and(pos >= P.x_max, f_net >= 0)))
    if stops == "free":
        held = ca.SX(0)
    elif stops == "pinned":
        held = ca.SX(1)
    dpos = ca.if_else(held, 0, vel)
    dvel = ca.if_else(held, 0, f_net / P.mass)
    # driver (eq. 1) and coil (eqs. 8, 11)
    v_dsat = u * P.v_gate - P.v_threshold
    conducting = v_dsat > 0
    v_dsat_pos = ca.fmax(v_dsat, 0)
    i_sat = 0.5 * P.drivability * v_dsat_pos ** 2
    v_ds = v_dsat_pos - ca.sqrt(ca.fmax(v_dsat_pos ** 2 - 2 * ca.fmax(cur, 0) / P.drivability, 0))
    emf = P.resistance * cur + dind * dpos * cur
    di_on = (P.v_supply - v_ds - emf) / ind
    di_on = ca.if_else(cur >= i_sat, ca.fmin(di_on, 0), di_on)       # saturation: current limit
    di_off = (ca.if_else(cur > 0, -P.v_freewheel, 0) - emf) / ind    # free-wheel diode
    dcur = ca.if_else(conducting, di_on, di_off)
    return ca.vertcat(dcur, dpos, dvel), i_sat, conducting


def _symbols():
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", len(ValveEMParameters.keys()))
    p_in = ca.SX.sym("p_in")
    return x, u, p, p_in


@functools.lru_cache(maxsize=None)
def valve_em_function() -> ca.Function:
    """The model ``valve_em_xdot(x, u, p, p_in) -> xdot``.

    x    : [I, x, xdot] — coil current [A], spool travel [m], spool velocity [m/s]
    u    : gate command, 0 (off) or 1 (on)
    p    : parameters in :meth:`ValveEMParameters.keys` order (``params.to_vector()``)
    p_in : inlet pressure [Pa abs]

    A spool resting on a stop (velocity exactly 0) and pushed into it is held there; a moving spool
    is free, so an integrator of this function alone must handle the impacts on the stops (as
    :func:`simulate_valve` does) or it lets the spool travel beyond them.
    """
    x, u, p, p_in = _symbols()
    xdot, _, _ = _ode(_P(p), x, u, p_in)
    return ca.Function("valve_em_xdot", [x, u, p, p_in], [xdot], ["x", "u", "p", "p_in"], ["xdot"])


@functools.lru_cache(maxsize=None)
def _step_function(stops: str = "hard") -> ca.Function:
    """One RK4 step of length h with the hard stops applied afterwards.

    Outputs the next (projected) state and the unprojected spool position (for event times).
    ``stops`` selects the spool regime inside the step (see :func:`_ode`).
    """
    x, u, p, p_in = _symbols()
    h = ca.SX.sym("h")
    P = _P(p)

    def f(z):
        return _ode(P, z, u, p_in, stops)[0]

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    raw = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    _, i_sat, conducting = _ode(P, x, u, p_in)
    cur = ca.if_else(conducting, ca.fmin(ca.fmax(raw[0], 0), i_sat), ca.fmax(raw[0], 0))
    pos = ca.fmin(ca.fmax(raw[1], 0), P.x_max)
    vel = ca.if_else(raw[1] <= 0, ca.fmax(raw[2], 0), ca.if_else(raw[1] >= P.x_max, ca.fmin(raw[2], 0), raw[2]))
    return ca.Function("valve_em_step", [x, u, p, p_in, h], [ca.vertcat(cur, pos, vel), raw[1]],
                       ["x", "u", "p", "p_in", "h"], ["x_next", "pos_raw"])


_CHUNK = 4000


@functools.lru_cache(maxsize=64)
def _stepper(n: int) -> ca.Function:
    """``n`` RK4 steps in one call (the state is fed back, the other inputs broadcast)."""
    return _step_function().mapaccum("valve_em_steps", n)


# ---- numeric helpers (the same formulas, evaluated) --------------------------------------------
def inductance(params: "ValveEMParameters | None", x) -> np.ndarray | float:
    """Coil inductance l [H] at spool travel ``x`` [m] (eq. 7 with eq. 10)."""
    out = _magnetics(_as_p(params), np.asarray(x, dtype=float))[0]
    return float(out) if np.ndim(out) == 0 else out


def magnetic_force(params: "ValveEMParameters | None", current, x) -> np.ndarray | float:
    """Magnetic force F_m [N] at coil current ``current`` [A] and spool travel ``x`` [m] (eq. 12)."""
    out = _force_constant(_as_p(params), np.asarray(x, dtype=float)) * np.asarray(current, dtype=float) ** 2
    return float(out) if np.ndim(out) == 0 else out


def mosfet_drop(params: "ValveEMParameters | None", current: float) -> float:
    """Drain-source voltage [V] of the conducting MOSFET at drain current ``current`` [A] (eq. 1, triode).

    Raises :class:`ConfigError` when the current exceeds the saturation current ``eps·V_DSAT²/2``.
    """
    P = _as_p(params)
    v_dsat = P.v_gate - P.v_threshold
    i_sat = 0.5 * P.drivability * v_dsat ** 2
    if not 0 <= current <= i_sat:
        raise ConfigError(f"the MOSFET drop is defined for 0 <= current <= {i_sat:g} A (its saturation "
                          f"current eps*V_DSAT^2/2), got {current!r} A.")
    return v_dsat - math.sqrt(max(v_dsat ** 2 - 2 * current / P.drivability, 0.0))


def steady_current(params: "ValveEMParameters | None" = None) -> float:
    """Coil current [A] with the command on and everything settled: ``v_supply = r·I + V_DS(I)``.

    The root of ``(eps/2)·d² − (eps·V_DSAT + 1/r)·d + v_supply/r = 0`` for the drop ``d`` below
    ``V_DSAT``; the saturation current when the MOSFET cannot carry ``v_supply/r``.
    """
    P = _as_p(params)
    v_dsat = P.v_gate - P.v_threshold
    i_sat = 0.5 * P.drivability * v_dsat ** 2
    b = P.drivability * v_dsat + 1.0 / P.resistance
    disc = b * b - 2.0 * P.drivability * P.v_supply / P.resistance
    if disc < 0:
        return i_sat
    d = (b - math.sqrt(disc)) / P.drivability
    if d > v_dsat:
        return i_sat
    return (P.v_supply - d) / P.resistance


def pull_in_current(params: "ValveEMParameters | None" = None, p_in: float = 3e5) -> float:
    """Current [A] at which the seated spool starts to move: ``F_m(I, 0) = k_s·q − A_d1·p_in``."""
    P = _as_p(params)
    need = P.spring_rate * P.spring_preload - P.pressure_area * p_in
    return math.sqrt(max(need, 0.0) / _force_constant(P, 0.0))


def release_current(params: "ValveEMParameters | None" = None, p_in: float = 3e5) -> float:
    """Current [A] below which the spool leaves its stop: ``F_m(I, x_max) = k_s·(x_max + q) − A_d1·p_in``."""
    P = _as_p(params)
    need = P.spring_rate * (P.x_max + P.spring_preload) - P.pressure_area * p_in
    return math.sqrt(max(need, 0.0) / _force_constant(P, P.x_max))


def opening_fraction(params: "ValveEMParameters | None", x) -> np.ndarray | float:
    """Opening fraction ``x / x_max`` in [0, 1]; the flow of eq. 17 is scaled by it (an assumption)."""
    P = _as_p(params)
    out = np.clip(np.asarray(x, dtype=float) / P.x_max, 0.0, 1.0)
    return float(out) if np.ndim(out) == 0 else out


def _static_force(P: _P, cur, pos, p_in):
    """Net force [N] on a spool at rest (magnetic + pressure − spring)."""
    return (_force_constant(P, pos) * cur ** 2 + P.pressure_area * p_in
            - P.spring_rate * (pos + P.spring_preload))


# ---- simulation -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ValveSimulation:
    """A simulated valve run.

    t        : sample times [s], ``t[0]`` the start
    current  : coil current [A];  position : spool travel [m];  velocity : spool velocity [m/s]
    opening  : opening fraction x/x_max [1];  command : gate command applied from each sample on [0/1]
    pos_raw  : spool position of each step before the hard stops were applied [m] (``pos_raw[0] = x[0]``)
    p_in     : inlet pressure [Pa abs];  dt : the requested step [s];  params : the parameters used
    success, status, message : ``True``/``0``/"ok" (a run that produces non-finite values raises
               :class:`~pneumaopt.errors.SolverError` instead)
    """

    t: np.ndarray
    current: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    opening: np.ndarray
    command: np.ndarray
    pos_raw: np.ndarray
    p_in: float
    dt: float
    params: ValveEMParameters
    success: bool = True
    status: int = 0
    message: str = "ok"


def _check_run_args(p_in, dt):
    if isinstance(p_in, bool) or not isinstance(p_in, (int, float, np.floating, np.integer)) \
            or not math.isfinite(p_in) or p_in < 0:
        raise ConfigError(f"p_in must be a finite absolute pressure >= 0 [Pa], got {p_in!r}.")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)) or not math.isfinite(dt) \
            or not 0 < dt <= 1e-3:
        raise ConfigError(f"dt must satisfy 0 < dt <= 1e-3 s (the spool's period is ~5 ms), got {dt!r}.")


class _Runner:
    """Fixed-step integration in segments of constant command, appending to arrays."""

    def __init__(self, params: ValveEMParameters, p_in: float, dt: float, x0):
        self.params, self.p_in, self.dt = params, float(p_in), float(dt)
        self.pvec = params.to_vector()
        self.x_max = params.x_max
        self.t = [np.array([0.0])]
        self.x = [np.asarray(x0, dtype=float).reshape(3, 1)]
        self.raw = [np.array([float(self.x[0][1, 0])])]
        self.cmd: list[np.ndarray] = []
        self.now = 0.0

    @property
    def state(self) -> np.ndarray:
        return self.x[-1][:, -1]

    def run(self, duration: float, command: float, stop=None, max_chunk: int = _CHUNK) -> bool:
        """Integrate ``duration`` seconds with ``command``; ``stop(t, x, raw)`` may end it early.

        Steps run in chunks; a step in which the spool hits a stop is redone with the impact located
        (:meth:`_impact_step`), so the impact costs no O(dt) error.  Returns ``True`` if ``stop`` fired.
        """
        n_total = max(1, int(math.ceil(duration / self.dt - 1e-9)))
        h = duration / n_total
        start = self.now
        done = 0
        while done < n_total:
            n = min(max_chunk, n_total - done)
            x_prev = self.state
            xs, raw = _stepper(n)(x_prev, float(command), self.pvec, self.p_in, h)
            xs, raw = np.asarray(xs), np.asarray(raw).ravel()
            pos_before = np.concatenate([[x_prev[1]], xs[1, :-1]])
            vel_before = np.concatenate([[x_prev[2]], xs[2, :-1]])
            impact = ((raw > self.x_max) & (pos_before < self.x_max)) | ((raw < 0) & (pos_before > 0))
            depart = (vel_before == 0) & (((pos_before == 0) & (xs[1] > 0))
                                          | ((pos_before == self.x_max) & (xs[1] < self.x_max)))
            events = np.nonzero(impact | depart)[0]
            if events.size:
                j = int(events[0])
                x_start = x_prev if j == 0 else xs[:, j - 1]
                x_new, raw_j = self._event_step(x_start, float(command), h, bool(impact[j]))
                xs = np.column_stack([xs[:, :j], x_new])
                raw = np.concatenate([raw[:j], [raw_j]])
                n = j + 1
            if not np.all(np.isfinite(xs)):
                raise SolverError(f"the valve simulation produced non-finite values near t = {self.now:.6g} s; "
                                  f"reduce dt (now {self.dt:g} s) or check the parameters.")
            ts = start + h * np.arange(done + 1, done + n + 1)     # from the segment start: exact edges
            self.t.append(ts)
            self.x.append(xs)
            self.raw.append(raw)
            self.cmd.append(np.full(n, float(command)))
            self.now = float(ts[-1])
            done += n
            if stop is not None and stop(ts, xs, raw):
                return True
        return False

    def _event_step(self, x0: np.ndarray, command: float, h: float, impact: bool):
        """One step of length ``h`` from ``x0`` in which the spool hits a stop or leaves one.

        The fraction ``theta`` of the step at which the event happens is found by regula falsi on the
        RK4 sub-step of length ``theta·h``: for an impact, where the position reaches the stop; for a
        departure, where the net static force on the resting spool changes sign.  At ``theta`` the
        spool is put on the stop at rest (an impact is inelastic) and the rest of the step is
        integrated from there, so the change of regime costs no O(dt) error.  Returns the state at
        the end of the step and the position to record as "raw": for an impact, one that puts the
        linear interpolation of the impact time at ``theta``.
        """
        P = _P(self.pvec.tolist())

        def run(stops, x, dh):
            out = _step_function(stops)(x, command, self.pvec, self.p_in, dh)
            return np.asarray(out[0]).ravel(), float(out[1])

        x_full, raw_full = run("hard", x0, h)
        if impact:
            stop = self.x_max if raw_full > x0[1] else 0.0
            sign = 1.0 if stop > 0.0 else -1.0

            def sub(dh):
                return run("free", x0, dh)

            def g(theta):
                return sign * (sub(theta * h)[1] - stop) / self.x_max
        else:
            stop = 0.0 if x0[1] == 0 else self.x_max
            sign = 1.0 if stop == 0.0 else -1.0

            def sub(dh):
                return run("pinned", x0, dh)

            def g(theta):
                return sign * float(_static_force(P, sub(theta * h)[0][0], stop, self.p_in))
        lo, g_lo, hi, g_hi = 0.0, g(0.0), 1.0, g(1.0)
        theta = 1.0
        if g_lo < 0 < g_hi:
            for _ in range(40):
                theta = lo - g_lo * (hi - lo) / (g_hi - g_lo)
                g_t = g(theta)
                if abs(g_t) <= 1e-13 or hi - lo <= 1e-12:
                    break
                if g_t > 0:
                    hi, g_hi = theta, g_t
                else:
                    lo, g_lo = theta, g_t
        elif not impact:        # no sign change found: keep the plain step
            return x_full, raw_full
        x_hit = sub(theta * h)[0]
        x_hit[1], x_hit[2] = stop, 0.0
        x_end = run("hard", x_hit, (1.0 - theta) * h)[0] if theta < 1.0 else x_hit
        if impact:
            return x_end, x0[1] + (stop - x0[1]) / max(theta, 1e-300)
        return x_end, float(x_end[1])

    def result(self) -> ValveSimulation:
        t = np.concatenate(self.t)
        x = np.hstack(self.x)
        cmd = np.concatenate(self.cmd + [self.cmd[-1][-1:]]) if self.cmd else np.zeros(1)
        P = _P(self.pvec.tolist())
        return ValveSimulation(t=t, current=x[0], position=x[1], velocity=x[2],
                               opening=np.clip(x[1] / P.x_max, 0.0, 1.0), command=cmd,
                               pos_raw=np.concatenate(self.raw), p_in=self.p_in, dt=self.dt, params=self.params)


def _edges(command_times) -> list[float]:
    if isinstance(command_times, (int, float, np.floating)) and not isinstance(command_times, bool):
        edges = [0.0, float(command_times)]
    else:
        try:
            edges = [float(e) for e in command_times]
        except (TypeError, ValueError):
            raise ConfigError(f"command_times must be a number t_off [s] or a sequence of edge times "
                              f"[on, off, on, ...] in s, got {command_times!r}.") from None
    if not edges or any(not math.isfinite(e) for e in edges) or edges[0] < 0 \
            or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ConfigError(f"command edge times must be finite, >= 0 and strictly increasing "
                          f"[on, off, on, ...] in s, got {edges!r}.")
    return edges


def simulate_valve(params: "ValveEMParameters | None" = None, command_times: "float | Sequence[float]" = 0.02,
                   t_end: float = 0.1, *, p_in: float = 3e5, dt: float = 1e-5, x0=None) -> ValveSimulation:
    """Simulate the valve for a gate command with a fixed-step RK4 and hard spool stops.

    params        : the valve parameters (default: Table 1 with the documented assumptions)
    command_times : ``t_off`` [s] — on from t = 0 until ``t_off`` — or the edge times
                    ``[t_on1, t_off1, t_on2, ...]`` [s] (the command is off before the first edge and
                    after an odd number of edges)
    t_end         : end of the run [s]
    p_in          : inlet pressure [Pa abs]
    dt            : largest integration step [s]; each segment between edges is split into equal steps
                    of at most ``dt`` so that the edges fall on steps
    x0            : initial state [I, x, xdot] (default: at rest, closed, no current)
    """
    params = params if params is not None else ValveEMParameters()
    _as_p(params)
    _check_run_args(p_in, dt)
    if isinstance(t_end, bool) or not isinstance(t_end, (int, float, np.floating)) or not t_end > 0 \
            or not math.isfinite(t_end):
        raise ConfigError(f"t_end must be a finite time > 0 [s], got {t_end!r}.")
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0.size != 3 or not np.all(np.isfinite(x0)):
        raise ConfigError(f"x0 must be 3 finite numbers [I (A), x (m), xdot (m/s)], got {x0!r}.")
    edges = [e for e in _edges(command_times) if e < t_end]
    bounds = [0.0] + [e for e in edges if e > 0] + [float(t_end)]
    runner = _Runner(params, p_in, dt, x0)
    for a, b in zip(bounds, bounds[1:]):
        on = sum(1 for e in edges if e <= a) % 2
        runner.run(b - a, float(on))
    return runner.result()


# ---- timing -------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ValveTiming:
    """Opening and closing times of the electromechanical valve model.

    t_open_start  : command on → the spool leaves its seat (the current reaches the pull-in current) [s]
    t_open        : command on → the spool reaches its stop at x_max (fully open) [s]
    t_close_start : command off → the spool leaves its stop [s]
    t_close       : command off → the spool is back on its seat (closed) [s]
    i_peak        : largest coil current between command on and full opening — the peak before the
                    dip that the moving spool's back-EMF causes [A]
    i_steady      : coil current with the command on and everything settled [A]
    i_pull_in, i_release : currents at which the spool leaves its seat / its stop [A]
    inductance_closed, inductance_open : coil inductance at x = 0 / x = x_max [H]
    t_on          : how long the command was on before it turned off [s]; ``None``: from the steady
                    on-state (a long command)
    p_in, dt      : inlet pressure [Pa abs], integration step [s]
    success, status, message : ``status`` 0 if both times are finite, 1 if the valve did not open,
                    2 if it did not close within the simulated time
    """

    t_open_start: float
    t_open: float
    t_close_start: float
    t_close: float
    i_peak: float
    i_steady: float
    i_pull_in: float
    i_release: float
    inductance_closed: float
    inductance_open: float
    t_on: float | None
    p_in: float
    dt: float
    success: bool
    status: int
    message: str

    def __str__(self) -> str:
        def ms(v):
            return "not reached" if not math.isfinite(v) else f"{1e3 * v:9.3f} ms"
        on = "steady on-state" if self.t_on is None else f"{1e3 * self.t_on:.3f} ms pulse"
        return "\n".join([
            f"valve_em timing at p_in = {self.p_in:.4g} Pa, dt = {self.dt:g} s ({self.message})",
            f"  opening: first motion {ms(self.t_open_start)}, fully open {ms(self.t_open)}",
            f"  closing (after a {on}): first motion {ms(self.t_close_start)}, closed {ms(self.t_close)}",
            f"  currents: peak {self.i_peak:.4g} A, steady {self.i_steady:.4g} A, "
            f"pull-in {self.i_pull_in:.4g} A, release {self.i_release:.4g} A",
            f"  inductance: {self.inductance_closed:.4g} H closed, {self.inductance_open:.4g} H open",
        ])


def _cross_up(t, y, level):
    """First time ``y`` rises above ``level`` (linear interpolation), or ``None``."""
    above = np.nonzero(y > level)[0]
    if above.size == 0:
        return None
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (t[k] - t[k - 1]) * (level - y[k - 1]) / (y[k] - y[k - 1]))


def valve_timing(params: "ValveEMParameters | None" = None, p_in: float = 3e5, *, t_on: float | None = None,
                 dt: float = 1e-5, t_max: float = 30.0) -> ValveTiming:
    """Opening and closing times that the model gives.

    params : the valve parameters (default: Table 1 with the documented assumptions)
    p_in   : inlet pressure [Pa abs]
    t_on   : ``None`` (default): the closing starts from the settled on-state, as after a long command
             (a data-sheet response time); a number [s]: the command is on from t = 0 for ``t_on``
             seconds and the closing follows that pulse
    dt     : integration step [s]
    t_max  : longest simulated time for the opening and for the closing [s]

    Times are interpolated within the step: the spool's first motion where the net static force on
    it changes sign, its arrival at a stop where its unconstrained position crosses the stop.
    """
    params = params if params is not None else ValveEMParameters()
    P = _as_p(params)
    _check_run_args(p_in, dt)
    if t_on is not None and (isinstance(t_on, bool) or not isinstance(t_on, (int, float, np.floating))
                             or not math.isfinite(t_on) or t_on <= 0):
        raise ConfigError(f"t_on must be None (steady on-state) or a time > 0 [s], got {t_on!r}.")
    if float(_static_force(P, 0.0, 0.0, p_in)) > 0:
        raise ConfigError(f"at p_in = {p_in:g} Pa the pressure force A_d1*p_in = {P.pressure_area * p_in:.4g} N "
                          f"exceeds the spring pre-load k_s*q = {P.spring_rate * P.spring_preload:.4g} N: "
                          f"the valve does not stay closed without current. Lower pressure_area or p_in, "
                          f"or raise spring_preload.")
    inf = math.inf
    i_ss = steady_current(params)
    i_pull = pull_in_current(params, p_in)
    i_rel = release_current(params, p_in)
    common = dict(i_steady=i_ss, i_pull_in=i_pull, i_release=i_rel,
                  inductance_closed=inductance(params, 0.0), inductance_open=inductance(params, P.x_max),
                  t_on=None if t_on is None else float(t_on), p_in=float(p_in), dt=float(dt))

    if i_ss <= i_pull:   # a seated spool sees a current rising monotonically towards i_ss: never opens
        return ValveTiming(inf, inf, inf, inf, i_ss, success=False, status=1,
                           message=f"the valve never opens: steady current {i_ss:.4g} A <= pull-in current "
                                   f"{i_pull:.4g} A", **common)

    # opening, from rest
    run = _Runner(params, p_in, dt, np.zeros(3))
    reached = run.run(t_max, 1.0, stop=lambda ts, xs, raw: bool(np.any(raw >= P.x_max)))
    sim = run.result()
    t_open_start = t_open = inf
    i_peak = float(np.max(sim.current))
    if reached:
        k = int(np.nonzero(sim.pos_raw >= P.x_max)[0][0])
        t_open = float(sim.t[k - 1] + (sim.t[k] - sim.t[k - 1]) * (P.x_max - sim.position[k - 1])
                       / (sim.pos_raw[k] - sim.position[k - 1]))
        i_peak = float(np.max(sim.current[:k + 1]))
    f_seat = _static_force(P, sim.current, 0.0, p_in)
    cross = _cross_up(sim.t, f_seat, 0.0)
    if cross is not None:
        t_open_start = cross
    if not reached:
        return ValveTiming(t_open_start, inf, inf, inf, i_peak, success=False, status=1,
                           message=f"the valve did not open within {t_max:g} s (steady current {i_ss:.4g} A "
                                   f"vs pull-in {i_pull:.4g} A)", **common)

    # closing
    if t_on is None:
        if i_ss <= i_rel:
            return ValveTiming(t_open_start, t_open, 0.0, inf, i_peak, success=False, status=2,
                               message="the steady current cannot hold the valve open", **common)
        run = _Runner(params, p_in, dt, np.array([i_ss, P.x_max, 0.0]))
        t_off = 0.0
    else:
        run = _Runner(params, p_in, dt, np.zeros(3))
        run.run(float(t_on), 1.0)
        t_off = float(t_on)
    closed = run.run(t_max, 0.0, stop=lambda ts, xs, raw: bool(np.any(raw <= 0)))
    sim = run.result()
    off = sim.t >= t_off - 1e-12
    t, cur, pos, raw = sim.t[off] - t_off, sim.current[off], sim.position[off], sim.pos_raw[off]
    t_close_start = t_close = inf
    if pos[0] <= 0:     # a pulse too short to lift the spool: nothing to close
        t_close_start = t_close = 0.0
        closed = True
    else:
        if pos[0] >= P.x_max:
            cross = _cross_up(t, -_static_force(P, cur, P.x_max, p_in), 0.0)
            if cross is not None:
                t_close_start = cross
        else:           # a pulse too short to open fully: the spool is already on its way back
            t_close_start = 0.0
        if closed:
            k = int(np.nonzero(raw[1:] <= 0)[0][0]) + 1
            t_close = float(t[k - 1] + (t[k] - t[k - 1]) * pos[k - 1] / (pos[k - 1] - raw[k]))
    if not closed:
        return ValveTiming(t_open_start, t_open, t_close_start, inf, i_peak, success=False, status=2,
                           message=f"the valve did not close within {t_max:g} s", **common)
    return ValveTiming(t_open_start, t_open, t_close_start, t_close, i_peak, success=True, status=0,
                       message="ok", **common)
