"""``smc7`` — seven-mode sliding-mode control, after Hodgson, Le, Tavakoli & Pham 2012 (SC7).

The full text of Hodgson et al. 2012 was not available to this project: this controller is written
from its abstract and from how Qi, Bone & Zhang 2019 (§1) and Lin et al. 2021 (§1, §4) describe it —
"a more sophisticated SMC algorithm with seven operating modes … the four additional modes and two
additional tuning parameters … improve both the tracking errors and valve switching frequency".
What is taken from there: SMC3's sliding surface and the seven modes; two additional thresholds.
Everything else is this project's choice, recorded here:

* Surface: SMC3's ``s = ë/ω² + 2ξ·ė/ω + e`` with the same estimates (backward-difference velocity,
  acceleration from the force balance with the plant's friction law — :mod:`.smc3`).
* Mode by ``|s|`` against nested thresholds ``ε ≤ ε₂ ≤ ε₃`` [m] (``epsilon``, ``epsilon2``,
  ``epsilon3``), in the direction of ``s``:

  ==================  =====================  ======================
  ``|s|``             ``s > 0`` (extend)     ``s < 0`` (retract)
  ==================  =====================  ======================
  ``≤ ε``             3 (all closed: hold)   3
  ``(ε, ε₂]``         weak                   weak
  ``(ε₂, ε₃]``        medium                 medium
  ``> ε₃``            1 (v1 + v4: full)      2 (v2 + v3: full)
  ==================  =====================  ======================

  The weak and medium modes are the two single-valve modes of the direction: for extending, vent B
  (v4 alone) and fill A (v1 alone); for retracting, vent A (v2 alone) and fill B (v3 alone).
  ``fill_first = 0`` (default) makes venting the weak mode — near the target both chambers sit well
  above atmosphere, so venting the opposing chamber moves the force less than charging the driving
  one from the supply; ``fill_first = 1`` swaps them.  Which order Hodgson et al. use is not stated
  in the sources available; the order is therefore a setting.
* Equal thresholds (``ε = ε₂ = ε₃``) leave no room for the single-valve modes: the controller is
  then SMC3 step for step (tested).
* Defaults: ω, ξ, ε of SMC3 (the tuned values of Qi et al. 2019), ``ε₂ = 1.5 mm``, ``ε₃ = 4 mm``
  (this project's starting point; tune them with the other settings).

Commands leave as valve booleans v1..v4 (seven-mode commands are written that way everywhere).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import ConfigError
from ..valves import VALVE_TABLE
from .base import Measurement, setting
from .smc3 import SMC3, SMC3Settings


@dataclasses.dataclass(frozen=True)
class SMC7Settings(SMC3Settings):
    """Settings of SMC7: SMC3's plus the two thresholds and the order of the single-valve modes."""

    CONTROLLER = "smc7"

    epsilon2: float = setting(1.5e-3, "m", "choice (Hodgson et al. 2012's second threshold)",
                              "|s| above which the medium single-valve mode replaces the weak one", low=0)
    epsilon3: float = setting(4.0e-3, "m", "choice (Hodgson et al. 2012's third threshold)",
                              "|s| above which the full mode (1 or 2) is used", low=0)
    fill_first: int = setting(0, "1", "choice", "0: weak = vent the opposing chamber, medium = fill the driving "
                              "one; 1: the other way round", low=0, high=1, integer=True)

    def _check(self):
        if not (self.epsilon <= self.epsilon2 <= self.epsilon3):
            raise ConfigError(f"controller 'smc7': the thresholds must be nested, epsilon <= epsilon2 <= epsilon3 "
                              f"[m]; got {self.epsilon!r}, {self.epsilon2!r}, {self.epsilon3!r}. Raise epsilon2/"
                              f"epsilon3 (equal values give SMC3).")


#: single-valve modes by direction: (vent, fill) — extend: v4 alone, v1 alone; retract: v2 alone, v3 alone
_SINGLE = {1: (5, 4), -1: (6, 7)}
_ROWS = {m: np.array(VALVE_TABLE[m], dtype=np.int8) for m in range(1, 8)}


class SMC7(SMC3):
    """SMC7 (see module doc)."""

    name = "smc7"
    settings_cls = SMC7Settings

    def mode(self, sigma: float) -> int:
        """The mode for surface value ``sigma`` [m] (the table in the module doc)."""
        s = self.settings
        mag = abs(sigma)
        if mag <= s.epsilon:
            return 3
        direction = 1 if sigma > 0 else -1
        if mag > s.epsilon3:
            return 1 if direction > 0 else 2
        vent, fill = _SINGLE[direction]
        weak, medium = (fill, vent) if s.fill_first else (vent, fill)
        return weak if mag <= s.epsilon2 else medium

    def step(self, m: Measurement):
        super().step(m)  # SMC3's surface (sets self.sigma)
        self.last_mode = self.mode(self.sigma)
        return _ROWS[self.last_mode]
