"""Parameters of the electromechanical valve model of lin2021's valves (Lin et al. 2021, Table 1 and
§2.1–2.3): driver, solenoid and spool.  Each field's ``source`` names the table entry or says
that it is an assumption; docs/valve_electromechanics.md gives the reasoning behind every
assumption and reading of the table.  The symbolic model is :mod:`pneumaopt.models.valve_em`, its
simulator and timing analysis :mod:`pneumaopt.valve_dynamics`.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import ClassVar

import tomli_w

from ..errors import ConfigError, suggest
from ..fieldset import FieldSet
from .base import param

__all__ = ["ValveEMParameters"]

_SEED = "Lin et al. 2021, Table 1"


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
    v_supply: float = param(24.0, "V", "assumption: the MX821 is a 24 V DC valve (Lin et al. 2021, §3.4)",
                            "supply voltage of the valve coil", low=0, strict=True)
    v_gate: float = param(5.0, "V", "assumption: 5 V TTL gate drive (Lin et al. 2021, §2.1)",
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
