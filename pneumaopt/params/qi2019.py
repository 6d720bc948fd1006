"""``qi2019`` — the rodless cylinder of Qi, Bone & Zhang 2019 (Qi, Bone, Zhang 2019), Table 1.

Festo DGPL-25-600 rodless cylinder, four MAC 34B-AAA-GDFB-1BA poppet valves.  Values are Table 1
exactly as printed; the dead volumes are an assumption (docs/design.md §3.1): the paper's chamber volumes
vanish at the stroke ends.  Note that with ``c_choked = 2.65e-8`` the published piecewise flows
(eqs. 16–17) jump at the choke ratio 0.53; the model keeps that discontinuity.
"""
from __future__ import annotations

import dataclasses

from .base import PlantParameters, param


@dataclasses.dataclass(frozen=True)
class Qi2019Parameters(PlantParameters):
    """Parameters of the qi2019 plant (SI units, absolute pressures)."""

    MODEL = "qi2019"
    FRICTION_KEYS = ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg")

    area_a: float = param(4.91e-4, "m^2", "Qi, Bone & Zhang 2019, Table 1 (A_a)", "chamber A piston area", low=0, strict=True)
    area_b: float = param(4.91e-4, "m^2", "Qi, Bone & Zhang 2019, Table 1 (A_b)", "chamber B piston area", low=0, strict=True)
    stroke: float = param(0.6, "m", "Qi, Bone & Zhang 2019, Table 1 (L)", "cylinder stroke", low=0, strict=True)
    mass: float = param(2.14, "kg", "Qi, Bone & Zhang 2019, Table 1 (M, nominal)", "total moving mass", low=0, strict=True)
    temperature: float = param(293.0, "K", "Qi, Bone & Zhang 2019, Table 1 (T)", "air temperature", low=0, strict=True)
    p_supply: float = param(6.0e5, "Pa", "Qi, Bone & Zhang 2019, Table 1 (P_s)", "supply pressure, absolute", low=0, strict=True)
    p_atm: float = param(1.0e5, "Pa", "Qi, Bone & Zhang 2019, Table 1 (P_0)", "atmospheric pressure, absolute", low=0, strict=True)
    c_fill: float = param(1.7e-6, "(m*kg)^0.5", "Qi, Bone & Zhang 2019, Table 1, eq. 16", "unchoked filling coefficient", low=0)
    c_dis: float = param(6.1e-9, "m*s", "Qi, Bone & Zhang 2019, Table 1, eq. 17", "unchoked discharging coefficient", low=0)
    c_choked: float = param(2.65e-8, "m*s", "Qi, Bone & Zhang 2019, Table 1, eqs. 16-17 (as printed)", "choked flow coefficient", low=0)
    tau_open: float = param(0.004, "s", "Qi, Bone & Zhang 2019, Table 1 (tau_d,open)", "valve energising delay", low=0)
    tau_close: float = param(0.001, "s", "Qi, Bone & Zhang 2019, Table 1 (tau_d,close)", "valve de-energising delay", low=0)
    fs_pos: float = param(54.0, "N", "Qi, Bone & Zhang 2019, Table 1 (F_s,p), eq. 19", "static friction, +y", low=0)
    fs_neg: float = param(48.0, "N", "Qi, Bone & Zhang 2019, Table 1 (F_s,n), eq. 19", "static friction, -y", low=0)
    fc_pos: float = param(81.0, "N", "Qi, Bone & Zhang 2019, Table 1 (F_c,p), eq. 19", "Coulomb friction, +y", low=0)
    fc_neg: float = param(78.0, "N", "Qi, Bone & Zhang 2019, Table 1 (F_c,n), eq. 19", "Coulomb friction, -y", low=0)
    cv_pos: float = param(7.9, "N*s/m", "Qi, Bone & Zhang 2019, Table 1 (C_v,p), eq. 19", "viscous friction, +y", low=0)
    cv_neg: float = param(23.0, "N*s/m", "Qi, Bone & Zhang 2019, Table 1 (C_v,n), eq. 19", "viscous friction, -y", low=0)
    vs_pos: float = param(0.37, "m/s", "Qi, Bone & Zhang 2019, Table 1 (v_s,p), eq. 19", "Stribeck velocity, +y", low=0, strict=True)
    vs_neg: float = param(0.36, "m/s", "Qi, Bone & Zhang 2019, Table 1 (v_s,n), eq. 19", "Stribeck velocity, -y", low=0, strict=True)
    v_dead_a: float = param(5.0e-6, "m^3", "assumption (docs/design.md §3.1)", "chamber A dead volume", low=0, strict=True)
    v_dead_b: float = param(5.0e-6, "m^3", "assumption (docs/design.md §3.1)", "chamber B dead volume", low=0, strict=True)
    f_ext: float = param(0.0, "N", "Qi, Bone & Zhang 2019, eq. 18 (F_ext)", "external force along +y")
