"""``dvmpc1`` — discrete-valued MPC with one move (Qi, Bone & Zhang 2019, §3.2).

Exhaustive search over the three modes (or, with ``modes = 7``, the seven-mode set), each held over the whole horizon ``Np``, cost (23)
``Σ e²`` (in mm²), predictions by Algorithm 1 (see :mod:`pneumaopt.controllers.predictor`), and the
zero-order hold of ``max(τ_open, τ_close)``.  Default ``Np = 61``: the paper's NOMAD-tuned value.
"""
from __future__ import annotations

import dataclasses

from .base import Measurement, Settings, setting
from ..valves import mode_set
from .predictor import MAX_PLAN, ModeMPC


@dataclasses.dataclass(frozen=True)
class DVMPC1Settings(Settings):
    """Settings of DVMPC1."""

    CONTROLLER = "dvmpc1"

    n_p: int = setting(61, "samples", "Qi, Bone & Zhang 2019, §4 (N_p)", "prediction horizon", low=1, high=MAX_PLAN - 64,
                       integer=True)
    period: float = setting(1e-3, "s", "Qi, Bone & Zhang 2019, Table 1 (T_s)", "controller (sampling) period", low=0, strict=True)
    modes: int = setting(3, "1", "Qi, Bone & Zhang 2019, eq. 1 (3); Hodgson et al. (7)",
                         "mode set: 3 (extend, retract, closed) or 7 (also v1, v4, v2, v3 alone)", low=3, high=7,
                         integer=True)

    def _check(self):
        mode_set(self.modes, where="DVMPC1 setting 'modes'")


class DVMPC1(ModeMPC):
    """DVMPC1 (see module doc)."""

    name = "dvmpc1"
    settings_cls = DVMPC1Settings

    def step(self, m: Measurement) -> int:
        # one move of Np samples, cost (23): no PITAE, no PSPS, no Lyapunov constraint
        return self._mpc_step(m, 1, self.settings.n_p, 0.0, 0.0, 0.0, 0.0, False)
