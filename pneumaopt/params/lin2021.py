"""``lin2021`` — the single-rod cylinder of Lin et al. 2021, Table 1 and §2.

Airpel M24D100U anti-stiction cylinder, four Matrix MX821 valves.  Positions are measured from the
chamber-A end (the paper's mid-stroke coordinate is ``y - L/2``).  The rod side sees the atmosphere,
so the default external force is ``-P0·(A1 - A2)`` (docs/design.md §3.2).  Dead volumes and the valve
delays are docs/design.md §3.2 decisions; the paper's valve timing comes from its electromechanical model.
"""
from __future__ import annotations

import dataclasses

from .base import ConfigError, PlantParameters, param


@dataclasses.dataclass(frozen=True)
class Lin2021Parameters(PlantParameters):
    """Parameters of the lin2021 plant (SI units, absolute pressures)."""

    MODEL = "lin2021"
    FRICTION_KEYS = ("damping",)

    area_a: float = param(4.53e-4, "m^2", "Lin et al. 2021, Table 1 (A_1)", "cap-side piston area", low=0, strict=True)
    area_b: float = param(4.03e-4, "m^2", "Lin et al. 2021, Table 1 (A_2)", "rod-side piston area", low=0, strict=True)
    stroke: float = param(0.1, "m", "Lin et al. 2021, Table 1 (2*L_p)", "cylinder stroke", low=0, strict=True)
    mass: float = param(1.2, "kg", "docs/design.md §3.2 (m_p)", "piston and payload mass", low=0, strict=True)
    damping: float = param(46.0, "N*s/m", "Lin et al. 2021, Table 1 (B_p), eq. 23", "viscous damping", low=0)
    cs_rho: float = param(3.4e-9, "kg/(Pa*s)", "Lin et al. 2021, Table 1 (C_s*rho), eq. 17", "sonic conductance times density", low=0)
    b_crit: float = param(0.528, "1", "Lin et al. 2021, Table 1 (P_cu), eq. 17", "critical pressure ratio", low=0, strict=True)
    p_supply: float = param(3.0e5, "Pa", "Lin et al. 2021, Table 1 (P_s)", "supply pressure, absolute", low=0, strict=True)
    p_atm: float = param(1.0e5, "Pa", "Lin et al. 2021, Table 1 (P_atm)", "atmospheric pressure, absolute", low=0, strict=True)
    temperature: float = param(293.15, "K", "Lin et al. 2021, Table 1 (T)", "air temperature", low=0, strict=True)
    tau_open: float = param(0.005, "s", "docs/design.md §3.2", "valve opening delay", low=0)
    tau_close: float = param(0.002, "s", "docs/design.md §3.2", "valve closing delay", low=0)
    v_dead_a: float = param(5.0e-6, "m^3", "assumption (docs/design.md §3.1-3.2)", "chamber A dead volume", low=0, strict=True)
    v_dead_b: float = param(5.0e-6, "m^3", "assumption (docs/design.md §3.1-3.2)", "chamber B dead volume", low=0, strict=True)
    f_ext: float = param(-5.0, "N", "docs/design.md §3.2: -P0*(A1-A2)", "external force along +y (atmosphere on the rod)")

    def _check(self) -> None:
        super()._check()
        if self.b_crit >= 1.0:
            raise ConfigError(f"parameter 'b_crit' of model 'lin2021' must be < 1 (a pressure ratio), got {self.b_crit!r}.")
