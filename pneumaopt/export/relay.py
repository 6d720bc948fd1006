"""C emitter of ``relay`` (:mod:`pneumaopt.controllers.relay`).  ``diag[0]`` is the predicted error [m]."""
from __future__ import annotations

from .emitter import MODE_PATTERNS, Emitter, setting_const


class RelayEmitter(Emitter):
    controller = "relay"
    statuses = ("ok",)
    mode_output = True

    def consts(self):
        s = self.settings
        return [setting_const(s, "period", "K_T"), setting_const(s, "band", "K_BAND"),
                setting_const(s, "t_lead", "K_LEAD"), MODE_PATTERNS]

    def state_c(self):
        return "    double y_prev; /* measured position at the previous call [m] */\n"

    def init_c(self):
        return "    s->y_prev = m0->y;\n"

    def step_c(self):
        return """\
    $R v, e;
    int mode;
    (void)preview;
    /* differences of positions in double (the measurement's precision), then the bundle's */
    v = ($R)(m->y - s->y_prev) / K_T;
    s->y_prev = m->y;
    e = ($R)(m->y_ref - (m->y + (double)(K_LEAD * v)));
    s->diag[0] = (double)e;
    mode = e > K_BAND ? 1 : (e < -K_BAND ? 2 : 3);
    out->n_sub = 1;
    memcpy(out->valve[0], K_MODE_VALVES[mode], 4);
    return PN_OK;
"""

    def diag_doc(self):
        return "diag[0]: predicted error y_ref - (y + t_lead*v) [m]"
