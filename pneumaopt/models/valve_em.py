"""The electromechanical model of lin2021's valves (Lin et al. 2021, eqs. 1–16): an N-MOSFET driver
(eq. 1), the solenoid's magnetic circuit and coil (eqs. 2–11), the magnetic force (eq. 12) and the
spool's motion with hard stops (eqs. 13–16), as a symbolic CasADi model ``xdot = f(x, u, p, p_in)``:

* state ``x = [I, x, xdot]`` — coil current [A], spool travel from its seat [m], spool velocity [m/s];
* input ``u`` — the 0/1 gate command (the gate-source voltage is ``u·v_gate``);
* ``p`` — the parameter vector in :meth:`ValveEMParameters.keys` order
  (:class:`pneumaopt.params.valve_em.ValveEMParameters`);
* ``p_in`` — the valve's inlet pressure [Pa abs] (eq. 14).

The default lin2021 plant switches its valves with pure delays; this model is the physics behind
them.  The equations as implemented, the printed typos resolved, the values the paper omits and
what the Table 1 values give (far from the paper's 5 ms / 2 ms) are in docs/valve_electromechanics.md.
The physics below is written once for floats, numpy arrays and CasADi symbols; the simulator with
located impacts and the timing analysis are :mod:`pneumaopt.valve_dynamics`.
"""
from __future__ import annotations

import functools

import casadi as ca

from ..errors import ConfigError
from ..params.valve_em import ValveEMParameters

__all__ = ["ValveEMParameters", "valve_em_function", "STATE_NAMES"]

#: names of the state vector entries, in order
STATE_NAMES = ("current", "position", "velocity")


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


def _static_force(P: _P, cur, pos, p_in):
    """Net force [N] on a spool at rest (magnetic + pressure − spring)."""
    return (_force_constant(P, pos) * cur ** 2 + P.pressure_area * p_in
            - P.spring_rate * (pos + P.spring_preload))
