"""``qi2019`` plant model: seed 001 §2.2 (Qi, Bone, Zhang 2019).

Valve flows (eqs. 16–17), empirical, with Table 1's coefficients::

    λ_fill(P) = c_choked·Ps          if P/Ps < 0.53,   c_fill·sqrt(Ps − P)  otherwise
    λ_dis(P)  = c_choked·P           if P0/P < 0.53,   c_dis·(P − P0)       otherwise

Both are signed beyond their range (DESIGN §3.1): the filling flow reverses (chamber → supply) when
``P > Ps`` and the discharging flow reverses (atmosphere → chamber) when ``P < P0``, each by the
mirror of its law.  The square root uses the laminar band of :data:`~pneumaopt.models.base.LAMINAR_RATIO`.
As printed (``c_choked = 2.65e-8``) both laws are discontinuous at the choke ratio 0.53; this is kept.

Friction (eq. 19): direction-dependent Stribeck + Coulomb + viscous::

    v > 0:  Ff =  [Fc,p + (Fs,p − Fc,p)·exp(−(v/vs,p)²)] + Cv,p·v
    v < 0:  Ff = −[Fc,n + (Fs,n − Fc,n)·exp(−(v/vs,n)²)] + Cv,n·v

and the static band ``(Fs,p, Fs,n)`` at rest.
"""
from __future__ import annotations

import casadi as ca

from ..params import Qi2019Parameters
from .base import PlantModel, laminar_sqrt, signed

#: choke ratio of eqs. 16–17
CHOKE_RATIO = 0.53


class Qi2019Model(PlantModel):
    name = "qi2019"
    params_cls = Qi2019Parameters

    def valve_flows(self, pa, pb, P):
        def fill_law(p_up, p_down):
            return ca.if_else(p_down < CHOKE_RATIO * p_up, P["c_choked"] * p_up,
                              P["c_fill"] * laminar_sqrt(p_up, p_down))

        def dis_law(p_up, p_down):
            return ca.if_else(p_down < CHOKE_RATIO * p_up, P["c_choked"] * p_up,
                              P["c_dis"] * (p_up - p_down))

        ps, p0 = P["p_supply"], P["p_atm"]
        return (signed(fill_law, ps, pa), signed(dis_law, pa, p0),
                signed(fill_law, ps, pb), signed(dis_law, pb, p0))

    def friction_moving(self, v, direction, P):
        if direction > 0:
            return P["fc_pos"] + (P["fs_pos"] - P["fc_pos"]) * ca.exp(-(v / P["vs_pos"]) ** 2) + P["cv_pos"] * v
        return -(P["fc_neg"] + (P["fs_neg"] - P["fc_neg"]) * ca.exp(-(v / P["vs_neg"]) ** 2)) + P["cv_neg"] * v

    def static_band(self, P):
        return P["fs_pos"], P["fs_neg"]
