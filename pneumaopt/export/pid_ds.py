"""C emitters of ``pid-ds`` and ``pid-pwm`` (:mod:`pneumaopt.controllers.pid`): the PID of Lin et al.
2021, eq. (50), with error in mm and conditional integration, then the DS modulator or the classic PWM.
``diag``: [0] the PID output (bar for PID-DS, duty for PID-PWM), [1] and [2] as the modulator's.
"""
from __future__ import annotations

from ..controllers.ds import EDGE_GRID, DSModulator, cells
from ..controllers.pid import BAR, E_BAND, MM
from .ds import DSEmitter
from .emitter import Const, Emitter, setting_const

PID_STATE = ("    $R integral; /* integral of the error [mm*s] */\n"
             "    $R e_prev;   /* error at the previous call [mm] */\n")
PID_INIT = "    s->integral = PN_C(0.0);\n    s->e_prev = ($R)(m0->y_ref - m0->y) * K_MM;\n"
PID_CODE = """\
/* pid.PID.update: error e [m]; lim_pos / lim_neg the output magnitudes beyond which it saturates */
static $R pid_update(S *s, $R e, $R lim_pos, $R lim_neg) {
    $R e_mm = e * K_MM, d, base, cand, u, limit;
    d = (e_mm - s->e_prev) / K_T;
    s->e_prev = e_mm;
    base = K_KP * e_mm + K_KD * d;
    cand = s->integral + e_mm * K_T;
    u = base + K_KI * cand;
    limit = u >= PN_C(0.0) ? lim_pos : lim_neg;
    if (PN_FABS(u) > limit && u * e_mm > PN_C(0.0)) u = base + K_KI * s->integral;
    else s->integral = cand;
    return u;
}
"""


def pid_consts(s):
    return [setting_const(s, "period", "K_T"), setting_const(s, "kp", "K_KP"), setting_const(s, "ki", "K_KI"),
            setting_const(s, "kd", "K_KD"),
            Const("K_MM", MM, "mm/m", "pid.MM: the error enters the PID in mm"),
            Const("K_E_BAND", E_BAND, "m", "pid.E_BAND: error band, every valve closed")]


class PIDDSEmitter(DSEmitter):
    controller = "pid-ds"
    statuses = ("ok", "stop-band", "stop", "min-pulse", "below-min", "saturated")

    def modulator(self):
        return DSModulator(self.params, self.settings.period, 0.0, self.controller)

    def consts(self):
        return [*pid_consts(self.settings), Const("K_BAR", BAR, "Pa/bar", "pid.BAR: the PID output is in bar"),
                *self.ds_consts()]

    def code_c(self):
        return self.ds_code() + PID_CODE

    def state_c(self):
        return PID_STATE

    def init_c(self):
        return PID_INIT

    def step_c(self):
        return """\
    $R y = ($R)m->y, pa = ($R)m->pa, pb = ($R)m->pb, e, ra, rb, lp, ln, u;
    (void)preview;
    e = ($R)(m->y_ref - m->y);
    if (PN_FABS(e) < K_E_BAND) {
        s->e_prev = e * K_MM;
        ds_clear(out);
        return PN_STOP_BAND;
    }
    ds_rates_at(y, pa, pb, ($R)m->ps, &ra, &rb);
    lp = (PN_C(0.0) > ra ? PN_C(0.0) : ra) * ($R)K_R_MAX * K_GRID / K_BAR;
    ln = (PN_C(0.0) > rb ? PN_C(0.0) : rb) * ($R)K_R_MAX * K_GRID / K_BAR;
    u = pid_update(s, e, lp, ln);
    s->diag[0] = (double)u;
    return ds_command(u * K_BAR, ra, rb, out, s->diag);
"""

    def diag_doc(self):
        return "diag[0]: PID output [bar]; diag[1]: T_r in cells before rounding; diag[2]: T_r cells applied"

    def python_diag(self, controller):
        last = getattr(controller, "last", {}) or {}
        return (float(last.get("u", 0.0)) / BAR,)


class PIDPWMEmitter(Emitter):
    controller = "pid-pwm"
    statuses = ("ok", "stop-band", "saturated", "short-pulse")

    @property
    def n_sub(self):
        return cells(self.period)

    def consts(self):
        p = self.params
        return [*pid_consts(self.settings), Const("K_M", self.n_sub, "cells", "cells per period: period / 0.1 ms", "int"),
                Const("K_GRID", EDGE_GRID, "s", "edge grid of the pulses (0.1 ms)"),
                Const("K_MIN_OPEN", cells(max(float(p.tau_open) - float(p.tau_close), 0.0)), "cells",
                      "tau_open - tau_close on the grid: a pulse up to this long does not open the valves", "int")]

    def code_c(self):
        return PID_CODE

    def state_c(self):
        return PID_STATE

    def init_c(self):
        return PID_INIT

    def step_c(self):
        return """\
    $R e, u, au;
    int32_t n, i;
    (void)preview;
    out->n_sub = K_M;
    memset(out->valve, 0, sizeof(out->valve[0]) * (size_t)K_M);
    e = ($R)(m->y_ref - m->y);
    if (PN_FABS(e) < K_E_BAND) {
        s->e_prev = e * K_MM;
        return PN_STOP_BAND;
    }
    u = pid_update(s, e, PN_C(1.0), PN_C(1.0));
    s->diag[0] = (double)u;
    au = PN_FABS(u);
    n = (int32_t)PN_FLOOR((PN_C(1.0) < au ? PN_C(1.0) : au) * K_T / K_GRID + PN_C(0.5));
    s->diag[2] = (double)n;
    for (i = 0; i < n && i < K_M; ++i) {
        if (u > PN_C(0.0)) { out->valve[i][0] = 1; out->valve[i][3] = 1; }
        else { out->valve[i][1] = 1; out->valve[i][2] = 1; }
    }
    if (au >= PN_C(1.0)) return PN_SATURATED;
    if (n <= K_MIN_OPEN) return PN_SHORT_PULSE;
    return PN_OK;
"""

    def diag_doc(self):
        return "diag[0]: PID output (duty) [1]; diag[2]: pulse length [cells]"

    def python_diag(self, controller):
        last = getattr(controller, "last", {}) or {}
        return (float(last.get("u", 0.0)),)
