"""The symbolic plant model shared by every role (simulator, predictor, fit residual, MI-MPC).

A plant module supplies the valve flow laws and the friction law of its seed; this base class turns
them into CasADi expressions of the state ``x = [y, v, pa, pb]``, the valve openings
``u = [v1, v2, v3, v4]`` (each in [0, 1]: 1 = fully open; a fraction is the time-average over an
integration step, see :mod:`pneumaopt.valves`) and the parameter vector ``p`` (the fixed key order of
the plant's parameter set).  Identification and tuning change ``p``, never the graph.

Chamber pressures (adiabatic, Qi, Bone & Zhang 2019, eqs. 2–9 with Algorithm 1's volumes, Lin et al. 2021, eq. 22)::

    dpa = (γ·R·T·ma − γ·pa·Aa·v) / (Aa·y + V0a)
    dpb = (γ·R·T·mb + γ·pb·Ab·v) / (Ab·(L − y) + V0b)

with ``ma = u1·m1 − u2·m2`` and ``mb = u3·m3 − u4·m4``, where ``m1..m4`` are the signed flows of the
four valves when open (supply→A, A→exhaust, supply→B, B→exhaust).  Motion (Qi, Bone & Zhang 2019, eq. 18)::

    M·dv = pa·Aa − pb·Ab − Ff + Fext

Friction: each plant gives the law for motion in +y and in −y and the static band
``(fs_pos, fs_neg)``; at ``v = 0`` the piston is held while ``−fs_neg < pa·Aa − pb·Ab + Fext < fs_pos``
(Qi, Bone & Zhang 2019, eq. 19, its case "0 < … < 0" read as this band).
"""
from __future__ import annotations

import casadi as ca

from ..params import PlantParameters

#: ratio of specific heats of air [1] (Qi, Bone & Zhang 2019, §2.2, Lin et al. 2021, §2.4)
GAMMA = 1.4
#: specific gas constant of air [J/(kg·K)] (Qi, Bone & Zhang 2019, Table 1 note, Lin et al. 2021, Table 1)
R_AIR = 287.0
#: pressure ratio above which an orifice flow is taken as laminar (linear in the pressure
#: difference), as ISO 6358-1:2013 does for ratios above 0.999.  It removes the infinite slope of
#: ``sqrt(p_up − p_down)`` at equal pressures, so that explicit integrators approach the supply
#: pressure monotonically instead of oscillating about it; flows differ from the papers' only
#: within 0.1 % of the upstream pressure.
LAMINAR_RATIO = 0.999

STATE_NAMES = ("y", "v", "pa", "pb")
VALVE_NAMES = ("v1", "v2", "v3", "v4")


def signed(law, p1, p2):
    """Flow from the port at ``p1`` to the port at ``p2`` for a law defined for ``p_up ≥ p_down``:
    the law itself when ``p1 ≥ p2``, its mirror with a minus sign when the flow reverses."""
    return ca.if_else(p1 >= p2, law(p1, p2), -law(p2, p1))


def laminar_sqrt(p_up, p_down):
    """``sqrt(p_up − p_down)`` with the laminar band: linear in the difference when
    ``p_down/p_up > LAMINAR_RATIO``, continuous at the band edge.  Requires ``p_up ≥ p_down``."""
    d_lam = p_up * (1.0 - LAMINAR_RATIO)
    d = p_up - p_down
    return ca.if_else(d >= d_lam, ca.sqrt(ca.fmax(d, 0.0)), d / ca.sqrt(ca.fmax(d_lam, 1e-300)))


class PlantModel:
    """Symbolic model of one plant: subclasses set ``name``/``params_cls`` and the two laws.

    After construction the model exposes CasADi functions (all with named inputs and outputs):

    ``xdot(x, u, p) -> xdot``            the ODE right-hand side with eq. 19 at ``v = 0``
    ``xdot_smooth(x, u, p, v_eps)``      the same with a smooth friction law for optimisers
    ``flows(x, p) -> m1, m2, m3, m4``    signed valve flows when open [kg/s]
    ``forces(x, u, p) -> fp, ff``        net pneumatic + external force and friction [N]
    """

    name: str = ""
    params_cls: type[PlantParameters] = PlantParameters

    def __init__(self):
        keys = self.params_cls.keys()
        self.p = ca.SX.sym("p", len(keys))
        self.P = {k: self.p[i] for i, k in enumerate(keys)}
        self.x = ca.SX.sym("x", 4)
        self.u = ca.SX.sym("u", 4)
        x, u, p = self.x, self.u, self.p
        m = self.valve_flows(x[2], x[3], self.P)
        self.flows = ca.Function("flows", [x, p], list(m), ["x", "p"], ["m1", "m2", "m3", "m4"])
        fnet = self.net_force(x, self.P)
        ff = self.friction_eq19(x[1], fnet, self.P)
        self.forces = ca.Function("forces", [x, p], [fnet, ff], ["x", "p"], ["f_net", "f_friction"])
        self.xdot = ca.Function("xdot", [x, u, p], [self._rhs(x, u, self.P, ff)], ["x", "u", "p"], ["xdot"])
        v_eps = ca.SX.sym("v_eps")
        ffs = self.friction_smooth(x[1], v_eps, self.P)
        self.xdot_smooth = ca.Function("xdot_smooth", [x, u, p, v_eps], [self._rhs(x, u, self.P, ffs)],
                                       ["x", "u", "p", "v_eps"], ["xdot"])

    # ---- laws the plant modules supply --------------------------------------------------------
    def valve_flows(self, pa, pb, P, sel=None):
        """Signed mass flows [kg/s] of the four valves when fully open: m1 supply→A, m2 A→exhaust,
        m3 supply→B, m4 B→exhaust (positive in the named direction).

        ``sel = (pa_sel, pb_sel)``, when given, are the chamber pressures that choose the branch of a
        piecewise law with jumps (see :meth:`flow_discontinuities`); the values are computed at
        ``pa``, ``pb``.  The simulator fixes the branch over a sub-step this way."""
        raise NotImplementedError

    def friction_moving(self, v, direction: int, P):
        """Friction force [N] (opposing motion: positive for motion in +y) for the branch
        ``direction`` = +1 or −1, evaluated at velocity ``v`` (smooth within a branch)."""
        raise NotImplementedError

    def static_band(self, P):
        """``(fs_pos, fs_neg)`` [N]: the piston at rest is held while −fs_neg < net force < fs_pos."""
        raise NotImplementedError

    def reach_bounds(self, P):
        """Bounds the search's reachable-set certificate rests on (docs/dvmpc7.md), as a dict of
        expressions of the parameters, or ``None`` when the plant supplies none (the search then
        prunes without the certificate).  For either chamber at pressure p ≥ 0 and every valve
        pattern of a mode:

        ``m_in``     [kg/s]        the net flow into the chamber is at most m_in,
        ``p_in``     [Pa]          and at most ``m_in_hi`` [kg/s] when p ≥ p_in;
        ``kappa``    [kg/(s·Pa)]   the net flow out of the chamber is at most kappa·p,
        ``p_out``    [Pa]          and at most ``kappa_lo``·p when p ≤ p_out;
        ``f_lo_pos`` [N]           the friction opposing motion in +y (``friction_moving(v, +1)``
                                   for v > 0) and the band ``fs_pos`` are at least f_lo_pos,
        ``f_lo_neg`` [N]           likewise in −y (``−friction_moving(v, −1)`` for v < 0, ``fs_neg``);
        ``slope_pos`` [N·s/m]      the opposing friction ``friction_moving(v, +1)`` grows by at most
                                   slope_pos·(v2 − v1) from v1 to v2 > v1 > 0 (its slope is ≤ slope_pos),
        ``slope_neg`` [N·s/m]      likewise ``−friction_moving(v, −1)`` as |v| grows, v < 0;
        and where only one of the chamber's two valves may be open (``m_in_dis``, ``p_fill_rev``
        optional: without them the general bounds serve):
        ``m_in_dis`` [kg/s]        with only its discharging valve (v2, v4): the net inflow is at most
                                   m_in_dis (the discharging flow reversed, from the atmosphere),
        ``p_fill_rev`` [Pa]        with only its filling valve (v1, v3): no outflow at p ≤ p_fill_rev
                                   (the filling flow reverses only above it).

        The search uses the friction law itself at the extreme speeds of its boxes when
        ``Ts·slope < mass`` (the step's velocity update is then non-decreasing in the velocity),
        else the constant bounds f_lo.

        Each plant proves its bounds in its docstring; ``tests/test_dvmpc_reach.py`` checks them on
        dense grids of pressures and velocities."""
        return None

    def flow_discontinuities(self, P) -> list:
        """Chamber pressures [Pa] at which the valve flow laws jump (none for continuous laws).
        The simulator treats a chamber pressure held on such a surface (Filippov sliding) exactly."""
        return []

    # ---- derived expressions ------------------------------------------------------------------
    def volumes(self, y, P):
        """Chamber volumes [m³] at position ``y`` [m] including dead volumes."""
        return P["area_a"] * y + P["v_dead_a"], P["area_b"] * (P["stroke"] - y) + P["v_dead_b"]

    def net_force(self, x, P):
        """Pneumatic plus external force along +y [N]."""
        return x[2] * P["area_a"] - x[3] * P["area_b"] + P["f_ext"]

    def friction_eq19(self, v, fnet, P):
        """Friction as Qi, Bone & Zhang 2019, eq. 19: the moving branches, and at ``v = 0`` the holding force
        inside the static band or the breakaway force ±F_s beyond it."""
        fsp, fsn = self.static_band(P)
        at_rest = ca.if_else(fnet >= fsp, fsp, ca.if_else(fnet <= -fsn, -fsn, fnet))
        return ca.if_else(v > 0, self.friction_moving(v, 1, P),
                          ca.if_else(v < 0, self.friction_moving(v, -1, P), at_rest))

    def friction_smooth(self, v, v_eps, P):
        """A smooth approximation of the friction law for gradient-based optimisers: the two
        moving branches blended by ``(1 + tanh(v / v_eps)) / 2``.  It does not hold the piston at
        rest (no static band); ``v_eps`` [m/s] sets the blend width (e.g. 1e-3)."""
        w = 0.5 * (1.0 + ca.tanh(v / v_eps))
        return w * self.friction_moving(v, 1, P) + (1.0 - w) * self.friction_moving(v, -1, P)

    def pressure_rates(self, x, u, P, sel=None):
        """``(dpa, dpb)`` [Pa/s] for valve openings ``u`` (``sel``: see :meth:`valve_flows`)."""
        y, v, pa, pb = x[0], x[1], x[2], x[3]
        m1, m2, m3, m4 = self.valve_flows(pa, pb, P, sel)
        ma = u[0] * m1 - u[1] * m2
        mb = u[2] * m3 - u[3] * m4
        va, vb = self.volumes(y, P)
        k = GAMMA * R_AIR * P["temperature"]
        dpa = (k * ma - GAMMA * pa * P["area_a"] * v) / va
        dpb = (k * mb + GAMMA * pb * P["area_b"] * v) / vb
        return dpa, dpb

    def _rhs(self, x, u, P, ff):
        dpa, dpb = self.pressure_rates(x, u, P)
        acc = (self.net_force(x, P) - ff) / P["mass"]
        return ca.vertcat(x[1], acc, dpa, dpb)

    def rhs_branch(self, x, u, P, direction, sel=None):
        """The right-hand side the simulator integrates over one step in which the friction branch
        is fixed: ``direction`` (symbolic, +1 / −1 moving, 0 stuck: y and v frozen); ``sel`` fixes
        the branches of flow laws with jumps (see :meth:`valve_flows`)."""
        dpa, dpb = self.pressure_rates(x, u, P, sel)
        ff = ca.if_else(direction > 0, self.friction_moving(x[1], 1, P), self.friction_moving(x[1], -1, P))
        moving = direction != 0
        acc = ca.if_else(moving, (self.net_force(x, P) - ff) / P["mass"], 0.0)
        return ca.vertcat(ca.if_else(moving, x[1], 0.0), acc, dpa, dpb)
