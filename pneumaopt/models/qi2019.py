"""``qi2019`` plant model: Qi, Bone & Zhang 2019, §2.2 (Qi, Bone, Zhang 2019).

Valve flows (eqs. 16–17), empirical, with Table 1's coefficients::

    λ_fill(P) = c_choked·Ps          if P/Ps < 0.53,   c_fill·sqrt(Ps − P)  otherwise
    λ_dis(P)  = c_choked·P           if P0/P < 0.53,   c_dis·(P − P0)       otherwise

Both are signed beyond their range (docs/design.md §3.1): the filling flow reverses (chamber → supply) when
``P > Ps`` and the discharging flow reverses (atmosphere → chamber) when ``P < P0``, each by the
mirror of its law.  The square root uses the laminar band of :data:`~pneumaopt.models.base.LAMINAR_RATIO`.
As printed (``c_choked = 2.65e-8``) both laws are discontinuous at the choke ratio 0.53; this is kept.
A chamber whose expansion or compression asks for a flow between the two sides of a jump holds its
pressure on the jump (a sliding mode); the simulator resolves it exactly
(:func:`pneumaopt.simulation.build_substep`).

Friction (eq. 19): direction-dependent Stribeck + Coulomb + viscous::

    v > 0:  Ff =  [Fc,p + (Fs,p − Fc,p)·exp(−(v/vs,p)²)] + Cv,p·v
    v < 0:  Ff = −[Fc,n + (Fs,n − Fc,n)·exp(−(v/vs,n)²)] + Cv,n·v

and the static band ``(Fs,p, Fs,n)`` at rest.
"""
from __future__ import annotations

import casadi as ca

from ..params import Qi2019Parameters
from .base import PlantModel, laminar_sqrt

#: choke ratio of eqs. 16–17
CHOKE_RATIO = 0.53


def stribeck_friction(v, direction, P, exponent=2.0, lib=ca):
    """The moving friction of eq. 19 [N] (positive for motion in +y) on the branch ``direction``
    (+1 or −1) at velocity ``v`` [m/s], with the Stribeck term ``exp(−(|v|/vs)^exponent)``::

        ±[Fc + (Fs − Fc)·exp(−(|v|/vs)^δ)] + Cv·v        (the paper: δ = 2)

    The one implementation of the law: ``lib = casadi`` (the default) for the model's symbolic
    expressions, ``lib = numpy`` for arrays of speeds with ``P`` a dict of floats
    (:mod:`identification.identifiability`).  ``exponent`` [1] must be a number; δ = 2 is written
    ``(v/vs)²`` (the model's expression graph, and so its generated code, as before), other
    exponents through ``|v|`` (for δ > 1 the law is continuously differentiable at ``v = 0``)."""
    s = "pos" if direction > 0 else "neg"
    fs, fc, cv, vs = P[f"fs_{s}"], P[f"fc_{s}"], P[f"cv_{s}"], P[f"vs_{s}"]
    x = (v / vs) ** 2 if exponent == 2 else (lib.fabs(v) / vs) ** exponent
    g = fc + (fs - fc) * lib.exp(-x)
    return (g if direction > 0 else -g) + cv * v


class Qi2019Model(PlantModel):
    name = "qi2019"
    params_cls = Qi2019Parameters

    def valve_flows(self, pa, pb, P, sel=None):
        ps, p0 = P["p_supply"], P["p_atm"]
        sa, sb = (pa, pb) if sel is None else sel

        def flow(law, p_from, p_to, chamber_is_from, p_sel):
            # choke test on the selector pressure, value at the true pressures; signed by the
            # direction of the pressure difference (continuous: the flow vanishes there)
            q_from, q_to = (p_sel, p_to) if chamber_is_from else (p_from, p_sel)
            fwd = law(p_from, p_to, q_to < CHOKE_RATIO * q_from)
            rev = -law(p_to, p_from, q_from < CHOKE_RATIO * q_to)
            return ca.if_else(p_from >= p_to, fwd, rev)

        def fill_law(p_up, p_down, choked):
            return ca.if_else(choked, P["c_choked"] * p_up, P["c_fill"] * laminar_sqrt(p_up, p_down))

        def dis_law(p_up, p_down, choked):
            return ca.if_else(choked, P["c_choked"] * p_up, P["c_dis"] * (p_up - p_down))

        return (flow(fill_law, ps, pa, False, sa), flow(dis_law, pa, p0, True, sa),
                flow(fill_law, ps, pb, False, sb), flow(dis_law, pb, p0, True, sb))

    def friction_moving(self, v, direction, P, exponent=2.0):
        """Eq. 19's moving branch ``direction`` (±1) at ``v`` [m/s]; ``exponent`` the Stribeck
        term's (the paper's 2; others for the friction-law step, :func:`stribeck_friction`)."""
        return stribeck_friction(v, direction, P, exponent)

    def static_band(self, P):
        return P["fs_pos"], P["fs_neg"]

    def reach_bounds(self, P):
        """Bounds of the flows and the friction for the search's certificate (docs/dvmpc7.md).

        Inflow into a chamber at pressure p ≥ 0 (its filling valve forward, p ≤ Ps, or its
        discharging valve reversed, p < P0): the filling law is c_choked·Ps when choked and
        c_fill·sqrt(Ps − p) ≤ c_fill·sqrt(Ps) otherwise (the laminar band lies below the square
        root: linear up to the band edge, where it equals it); the reversed discharging law is
        c_choked·P0 or c_dis·(P0 − p) ≤ c_dis·P0.  So m_in = max(c_choked·Ps, c_fill·sqrt(Ps), c_dis·P0).
        Above the choke pressure p_in = 0.53·Ps (≥ P0) only the unchoked filling flow enters:
        m_in_hi = c_fill·sqrt(Ps − p_in).
        Outflow at p ≥ 0 (discharging forward, p ≥ P0, or filling reversed, p > Ps): c_choked·p,
        c_dis·(p − P0) ≤ c_dis·p, and c_fill·sqrt(p − Ps) (or its laminar part, smaller) ≤
        c_fill·sqrt(p) ≤ (c_fill/sqrt(Ps))·p since p > Ps; kappa = max(c_choked, c_dis, c_fill/sqrt(Ps)).
        Below the discharging law's choke pressure p_out = P0/0.53 (≤ Ps) only the unchoked
        discharging flow leaves: kappa_lo = c_dis.
        Friction in +y for v > 0: Fc + (Fs − Fc)·exp(−(v/vs)²) + Cv·v ≥ min(Fs, Fc) when Cv ≥ 0
        (else no bound: −inf), and the breakaway band is Fs: f_lo_pos = min(Fs, Fc); the same in −y.
        Slope: Cv + (Fc − Fs)·2·(v/vs²)·exp(−(v/vs)²); the Stribeck part rises only when Fc > Fs, and
        2·x·exp(−x²) ≤ sqrt(2)·exp(−1/2): slope ≤ max(Cv, 0) + max(Fc − Fs, 0)·sqrt(2)·exp(−1/2)/vs.
        One valve: the discharging valve alone lets in only its reversed flow, c_choked·P0 or
        c_dis·(P0 − p) ≤ c_dis·P0 (p < P0; none at p ≥ P0): m_in_dis = max(c_choked, c_dis)·P0; the
        filling valve alone lets out only its reversed flow, at p > Ps: p_fill_rev = Ps."""
        ps, p0 = P["p_supply"], P["p_atm"]
        m_in = ca.fmax(ca.fmax(P["c_choked"] * ps, P["c_fill"] * ca.sqrt(ps)), P["c_dis"] * p0)
        kappa = ca.fmax(ca.fmax(P["c_choked"], P["c_dis"]), P["c_fill"] / ca.sqrt(ps))
        p_in = CHOKE_RATIO * ps
        ok_in = p_in >= p0
        m_in_hi = ca.if_else(ok_in, ca.fmin(P["c_fill"] * ca.sqrt(ps - p_in), m_in), m_in)
        p_out = p0 / CHOKE_RATIO
        kappa_lo = ca.if_else(p_out <= ps, ca.fmin(P["c_dis"], kappa), kappa)
        f_pos = ca.if_else(P["cv_pos"] >= 0, ca.fmin(P["fs_pos"], P["fc_pos"]), -ca.inf)
        f_neg = ca.if_else(P["cv_neg"] >= 0, ca.fmin(P["fs_neg"], P["fc_neg"]), -ca.inf)
        k = ca.sqrt(2.0) * ca.exp(-0.5)
        s_pos = ca.fmax(P["cv_pos"], 0) + ca.fmax(P["fc_pos"] - P["fs_pos"], 0) * k / P["vs_pos"]
        s_neg = ca.fmax(P["cv_neg"], 0) + ca.fmax(P["fc_neg"] - P["fs_neg"], 0) * k / P["vs_neg"]
        return dict(m_in=m_in, p_in=p_in, m_in_hi=m_in_hi, kappa=kappa, p_out=p_out, kappa_lo=kappa_lo,
                    f_lo_pos=f_pos, f_lo_neg=f_neg, slope_pos=s_pos, slope_neg=s_neg,
                    m_in_dis=ca.fmax(P["c_choked"], P["c_dis"]) * p0, p_fill_rev=ps)

    def flow_discontinuities(self, P):
        # choke ratio of the filling law (forward, reverse) and of the discharging law (forward, reverse)
        ps, p0 = P["p_supply"], P["p_atm"]
        return [CHOKE_RATIO * ps, ps / CHOKE_RATIO, p0 / CHOKE_RATIO, CHOKE_RATIO * p0]
