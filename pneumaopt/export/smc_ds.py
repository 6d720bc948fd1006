"""C emitter of ``smc-ds`` (:mod:`pneumaopt.controllers.smc_ds`) on the shared DS modulator.

Preview: the reference at ``t − 1 ms``, ``t`` and ``t + 1 ms`` — the stencil of the controller's
central differences for ``ẏ0`` and ``ÿ0`` (NULL: both 0, as without a reference).
``diag``: [0] the output u = ΔP [Pa], [1] T_r in cells before rounding, [2] T_r cells applied.
"""
from __future__ import annotations

import numpy as np

from ..controllers.ds import DSModulator, PlantTerms
from ..controllers.smc_ds import REF_STEP, reference_derivatives
from .ds import DSEmitter
from .emitter import Const, setting_const


class SMCDSEmitter(DSEmitter):
    controller = "smc-ds"
    preview = 3
    preview_doc = "y_ref at t - 1 ms, t and t + 1 ms [m] (NULL: reference rate and acceleration taken as 0)"
    statuses = ("ok", "stop-band", "stop", "min-pulse", "below-min", "saturated")

    def modulator(self):
        s = self.settings
        return DSModulator(self.params, s.period, s.t_sync, self.controller)

    def consts(self):
        s, pt = self.settings, PlantTerms.of(self.params)
        src = "PlantTerms.of(plant)"
        return [setting_const(s, "period", "K_T"), setting_const(s, "sigma", "K_SIGMA"),
                setting_const(s, "eps", "K_EPS"), setting_const(s, "k", "K_K"), setting_const(s, "e_min", "K_E_MIN"),
                Const("K_2H", 2.0 * REF_STEP, "s", "2 h of the reference's central difference (h = 1 ms)"),
                Const("K_HH", REF_STEP * REF_STEP, "s^2", "h^2 of the reference's second difference"),
                Const("K_AA", pt.area_a, "m^2", "piston area A_1 " + src),
                Const("K_AB", pt.area_b, "m^2", "piston area A_2 " + src),
                Const("K_MASS", pt.mass, "kg", "moving mass m_p " + src),
                Const("K_FEXT", pt.f_ext, "N", "external force " + src),
                Const("K_B_POS", pt.b_pos, "N*s/m", "viscous coefficient B_p for v >= 0 " + src),
                Const("K_B_NEG", pt.b_neg, "N*s/m", "viscous coefficient B_p for v < 0 " + src),
                Const("K_G_POS", pt.area_a / pt.mass, "m^2/kg", "g+ = A_1/m_p (eq. 41)"),
                Const("K_G_NEG", pt.area_b / pt.mass, "m^2/kg", "g- = A_2/m_p (eq. 41)"),
                *self.ds_consts()]

    def code_c(self):
        return self.ds_code()

    def state_c(self):
        return "    double y_prev; /* measured position at the previous call [m] */\n"

    def init_c(self):
        return "    s->y_prev = m0->y;\n"

    def step_c(self):
        return """\
    $R y = ($R)m->y, pa = ($R)m->pa, pb = ($R)m->pb, v, e, yd = PN_C(0.0), ydd = PN_C(0.0);
    $R ed, sl, sgn, w, b, gamma, need, u, ra, rb;
    /* differences of positions in double (the measurement's precision), then the bundle's */
    v = ($R)(m->y - s->y_prev) / K_T;
    s->y_prev = m->y;
    e = ($R)(m->y_ref - m->y);
    if (PN_FABS(e) < K_E_MIN) {
        ds_clear(out);
        return PN_STOP_BAND;
    }
    if (preview != NULL) {
        $R back = ($R)(preview[1] - preview[0]), fwd = ($R)(preview[2] - preview[1]);
        if ((back == PN_C(0.0)) == (fwd == PN_C(0.0))) {
            yd = (fwd + back) / K_2H;
            ydd = (fwd - back) / K_HH;
        }
    }
    ed = yd - v;
    sl = ed + K_SIGMA * e;
    sgn = sl > PN_C(0.0) ? PN_C(1.0) : (sl < PN_C(0.0) ? PN_C(-1.0) : PN_C(0.0));
    w = ydd + K_SIGMA * ed + K_EPS * sgn + K_K * sl;
    b = v >= PN_C(0.0) ? K_B_POS : K_B_NEG;
    gamma = (pa * K_AA - pb * K_AB + K_FEXT - b * v) / K_MASS;
    need = w - gamma;
    u = need >= PN_C(0.0) ? need / K_G_POS : need / K_G_NEG;
    s->diag[0] = (double)u;
    if (u == PN_C(0.0)) {
        ds_clear(out);
        return PN_STOP;
    }
    ds_rates_at(y, pa, pb, ($R)m->ps, &ra, &rb);
    return ds_command(u, ra, rb, out, s->diag);
"""

    def diag_doc(self):
        return "diag[0]: u = dP [Pa]; diag[1]: T_r in cells before rounding; diag[2]: T_r cells applied"

    def preview_source(self, reference, t0):
        if reference is None:
            return lambda t, y_ref: None
        h, block = float(REF_STEP), 4096
        st = {"k0": 0, "values": np.empty(0)}

        def preview(t, y_ref):  # smc_ds.ReferencePreview, returning the stencil instead of the differences
            x = t / h
            k = round(x)
            if abs(x - k) > 1e-6:
                return np.asarray(reference(np.array((t - h, t, t + h))), dtype=float)
            i = k - 1 - st["k0"]
            if i < 0 or i + 3 > st["values"].size:
                st["k0"] = k - 1
                st["values"] = np.asarray(reference(np.arange(st["k0"], st["k0"] + block + 3) * h), dtype=float)
                i = 0
            return st["values"][i:i + 3].copy()
        return preview

    def python_diag(self, controller):
        last = getattr(controller, "last", {}) or {}
        return (float(last.get("u", 0.0)),)


__all__ = ["SMCDSEmitter", "reference_derivatives"]
