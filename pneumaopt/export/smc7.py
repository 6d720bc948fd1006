"""C emitter of ``smc7`` (:mod:`pneumaopt.controllers.smc7`): SMC3's sliding surface (the same C as
:mod:`.smc3`, the same arithmetic in the same order as the Python controller), then the seven-mode
choice by ``|s|`` against the nested thresholds ``ε ≤ ε₂ ≤ ε₃``.

The weak and medium single-valve modes of each direction (which of venting and filling comes first,
setting ``fill_first``) are resolved at export time into four constants.
``diag[0]`` is the sliding variable σ [m] of the step.
"""
from __future__ import annotations

from ..controllers.smc7 import _SINGLE
from .emitter import Const, setting_const
from .smc3 import SURFACE_C, SMC3Emitter


class SMC7Emitter(SMC3Emitter):
    controller = "smc7"

    def weak_medium(self, direction: int) -> tuple[int, int]:
        """(weak, medium) modes of a direction (+1 extend, -1 retract), as SMC7.mode chooses them."""
        vent, fill = _SINGLE[direction]
        return (fill, vent) if self.settings.fill_first else (vent, fill)

    def consts(self):
        s = self.settings
        src = f"SMC7.mode with fill_first = {int(s.fill_first)}"
        wp, mp = self.weak_medium(1)
        wn, mn = self.weak_medium(-1)
        return [*super().consts(),
                setting_const(s, "epsilon2", "K_EPS2"), setting_const(s, "epsilon3", "K_EPS3"),
                Const("K_WEAK_POS", wp, "mode", f"s > 0, epsilon < |s| <= epsilon2 ({src})", "int"),
                Const("K_MEDIUM_POS", mp, "mode", f"s > 0, epsilon2 < |s| <= epsilon3 ({src})", "int"),
                Const("K_WEAK_NEG", wn, "mode", f"s < 0, epsilon < |s| <= epsilon2 ({src})", "int"),
                Const("K_MEDIUM_NEG", mn, "mode", f"s < 0, epsilon2 < |s| <= epsilon3 ({src})", "int")]

    def step_c(self):
        return SURFACE_C + """\
    s->diag[0] = (double)sigma;
    {
        $R mag = PN_FABS(sigma);
        if (mag <= K_EPS) mode = 3;
        else if (mag > K_EPS3) mode = sigma > PN_C(0.0) ? 1 : 2;
        else if (sigma > PN_C(0.0)) mode = mag <= K_EPS2 ? K_WEAK_POS : K_MEDIUM_POS;
        else mode = mag <= K_EPS2 ? K_WEAK_NEG : K_MEDIUM_NEG;
    }
    out->n_sub = 1;
    memcpy(out->valve[0], K_MODE_VALVES[mode], 4);
    return PN_OK;
"""

    def diag_doc(self):
        return ("diag[0]: sliding variable sigma [m] (|sigma| <= epsilon: mode 3; <= epsilon2: the weak single-valve "
                "mode; <= epsilon3: the medium one; beyond: mode 1 or 2)")
