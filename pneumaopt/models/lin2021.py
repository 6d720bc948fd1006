"""``lin2021`` plant model: Lin et al. 2021, §2.3–2.5 (Lin et al. 2021).

Valve flows: the ISO 6358-style orifice of eq. 17 for all four valves, with ``T0/T = 1``::

    m(p_up, p_down) = Cs·ρ·p_up                                   if p_down/p_up ≤ b
                    = Cs·ρ·p_up·sqrt(1 − ((p_down/p_up − b)/(1 − b))²)  otherwise

signed beyond its range (reverse flow by the mirrored law) and with the laminar band of
:data:`~pneumaopt.models.base.LAMINAR_RATIO` near equal pressures.  Motion (eq. 23): viscous damping
only (``m_p·dv = pa·A1 − pb·A2 − B_p·v + Fex``); the anti-stiction cylinder has no static band.
"""
from __future__ import annotations

import casadi as ca

from ..params import Lin2021Parameters
from .base import LAMINAR_RATIO, PlantModel, signed


class Lin2021Model(PlantModel):
    name = "lin2021"
    params_cls = Lin2021Parameters

    def valve_flows(self, pa, pb, P, sel=None):  # continuous laws: no branch to fix
        b, c = P["b_crit"], P["cs_rho"]

        def subsonic(r):
            return ca.sqrt(ca.fmax(1.0 - ((r - b) / (1.0 - b)) ** 2, 0.0))

        def law(p_up, p_down):
            r = p_down / p_up
            lam = subsonic(LAMINAR_RATIO) * (1.0 - r) / (1.0 - LAMINAR_RATIO)
            return c * p_up * ca.if_else(r <= b, 1.0, ca.if_else(r <= LAMINAR_RATIO, subsonic(r), lam))

        ps, p0 = P["p_supply"], P["p_atm"]
        return signed(law, ps, pa), signed(law, pa, p0), signed(law, ps, pb), signed(law, pb, p0)

    def reach_bounds(self, P):
        """Bounds of the flows and the friction for the search's certificate (docs/dvmpc7.md).

        Every valve's flow is ``cs_rho·p_up·φ`` with 0 ≤ φ ≤ 1 (choked: 1; subsonic: a square root
        of a number ≤ 1; laminar band: below the subsonic value at the band edge), from the
        higher-pressure port.  Inflow into a chamber at p ≥ 0 comes from the supply or the
        atmosphere: ≤ cs_rho·max(Ps, P0) (no tighter piece: p_in = inf).  Outflow leaves from the
        chamber: ≤ cs_rho·p (p_out = 0).  Friction: damping·v, ≥ 0 for motion in either direction
        when damping ≥ 0 (else no bound: −inf); no static band; its slope is the damping.  One valve:
        the discharging valve alone lets in only the atmosphere's flow (p < P0): ≤ cs_rho·P0 =
        m_in_dis; the filling valve alone lets out only at p > Ps: p_fill_rev = Ps."""
        m_in = P["cs_rho"] * ca.fmax(P["p_supply"], P["p_atm"])
        f = ca.if_else(P["damping"] >= 0, 0.0, -ca.inf)
        return dict(m_in=m_in, p_in=ca.inf, m_in_hi=m_in, kappa=P["cs_rho"], p_out=0.0, kappa_lo=P["cs_rho"],
                    f_lo_pos=f, f_lo_neg=f, slope_pos=ca.fmax(P["damping"], 0), slope_neg=ca.fmax(P["damping"], 0),
                    m_in_dis=P["cs_rho"] * P["p_atm"], p_fill_rev=P["p_supply"])

    def friction_moving(self, v, direction, P):
        return P["damping"] * v

    def static_band(self, P):
        return 0.0, 0.0
