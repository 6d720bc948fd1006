"""``dvmpc2`` — discrete-valued MPC with move blocking and sorted depth-first search (Qi, Bone & Zhang 2019, §3.3).

``n_moves`` blocks of ``n_delta`` samples (``Np = n_moves·n_delta``), cost (30) with PITAE and PSPS
terms, Lyapunov constraint (38) with a flagged fallback, over the three modes or (``modes = 7``) the
seven-mode set — Qi, Bone & Zhang's (2019) stated extension, solved exactly in real time (``docs/dvmpc7.md``), predictions by Algorithm 1 from the same
CasADi plant model as the simulator (see :mod:`pneumaopt.controllers.predictor` for the details and
the decisions where the paper is ambiguous).  Defaults: the paper's NOMAD-tuned values (§4).
"""
from __future__ import annotations

import dataclasses

from ..errors import ConfigError
from .base import Measurement, Settings, setting
from ..valves import mode_set
from .predictor import MAX_MOVES, MAX_PLAN, ModeMPC


@dataclasses.dataclass(frozen=True)
class DVMPC2Settings(Settings):
    """Settings of DVMPC2 (cost terms in mm as the paper writes them)."""

    CONTROLLER = "dvmpc2"

    n_moves: int = setting(4, "1", "Qi, Bone & Zhang 2019, §4 (N_m)", "number of moves (blocks)", low=1, high=MAX_MOVES, integer=True)
    n_delta: int = setting(32, "samples", "Qi, Bone & Zhang 2019, §4 (N_delta)", "samples per move", low=1, integer=True)
    lambda1: float = setting(0.0269, "mm/(s*mm)", "Qi, Bone & Zhang 2019, §4 (lambda_1), eq. 30", "weight of PITAE", low=0)
    lambda2: float = setting(2.50, "mm^2*s", "Qi, Bone & Zhang 2019, §4 (lambda_2), eq. 30", "weight of PSPS", low=0)
    v_threshold: float = setting(93.3, "mm^2", "Qi, Bone & Zhang 2019, §4 (V_threshold), eq. 38", "Lyapunov threshold", low=0)
    d: float = setting(1.94e-5, "s^2", "Qi, Bone & Zhang 2019, §4 (d), eq. 38", "weight of the velocity error in V", low=0)
    period: float = setting(1e-3, "s", "Qi, Bone & Zhang 2019, Table 1 (T_s)", "controller (sampling) period", low=0, strict=True)
    modes: int = setting(3, "1", "Qi, Bone & Zhang 2019, eq. 1 (3); its conclusion's extension, Hodgson et al. (7)",
                         "mode set: 3 (extend, retract, closed) or 7 (also v1, v4, v2, v3 alone)", low=3, high=7,
                         integer=True)
    node_budget: int = setting(0, "1", "choice (safety net)", "stop the search after this many predicted blocks "
                               "and flag the step 'budget' (0: never; the search is then exact)", low=0,
                               integer=True)

    def _check(self):
        mode_set(self.modes, where="DVMPC2 setting 'modes'")
        if self.n_moves * self.n_delta > MAX_PLAN - 64:
            raise ConfigError(f"DVMPC2 horizon n_moves*n_delta = {self.n_moves * self.n_delta} samples exceeds the "
                              f"search's limit of {MAX_PLAN - 64}; lower n_delta or n_moves.")


class DVMPC2(ModeMPC):
    """DVMPC2 (see module doc)."""

    name = "dvmpc2"
    settings_cls = DVMPC2Settings

    def step(self, m: Measurement) -> int:
        s = self.settings
        return self._mpc_step(m, s.n_moves, s.n_delta, s.lambda1, s.lambda2, s.d, s.v_threshold, True)
