"""C emitter of ``smc3`` (:mod:`pneumaopt.controllers.smc3`): the same arithmetic in the same order.

The force balance is the plant model's ``forces`` function, inlined from CasADi's generated C.
``diag[0]`` is the sliding variable σ [m] of the step (the decision compares it with ±ε).
"""
from __future__ import annotations

from ..models import get_model
from .emitter import MODE_PATTERNS, Const, Emitter, plant_table, setting_const


#: the body of step up to the sliding variable ``sigma`` (SMC3Emitter, SMC7Emitter): the same
#: arithmetic in the same order as :meth:`pneumaopt.controllers.smc3.SMC3.step`
SURFACE_C = """\
    $R y = ($R)m->y, pa = ($R)m->pa, pb = ($R)m->pb;
    $R v, x[4], f_net = PN_C(0.0), f_fric = PN_C(0.0), a, vd, ad, e, ed, edd, sigma;
    const pn_gen_real *arg[2];
    pn_gen_real *res[2];
    casadi_int iw[1];
    pn_gen_real w[1];
    int mode;
    (void)preview;
    /* differences of positions in double (the measurement's precision), then the bundle's */
    v = ($R)(m->y - s->y_prev) / K_T;
    s->y_prev = m->y;
    x[0] = y; x[1] = v; x[2] = pa; x[3] = pb;
    arg[0] = x; arg[1] = K_P;
    res[0] = &f_net; res[1] = &f_fric;
    forces(arg, res, iw, w, 0);
    a = (f_net - f_fric) / K_MASS;
    vd = ($R)(m->y_ref - s->ref_prev) / K_T;
    ad = (vd - s->vd_prev) / K_T;
    s->ref_prev = m->y_ref;
    s->vd_prev = vd;
    e = ($R)(m->y_ref - m->y);
    ed = vd - v;
    edd = ad - a;
    sigma = edd / K_OMEGA_SQ + PN_C(2.0) * K_XI * ed / K_OMEGA + e;
"""


class SMC3Emitter(Emitter):
    controller = "smc3"
    statuses = ("ok",)
    mode_output = True

    def casadi_functions(self):
        return [get_model(self.params.MODEL).forces]

    def consts(self):
        s, p = self.settings, self.params
        return [setting_const(s, "period", "K_T"),
                setting_const(s, "omega", "K_OMEGA"),
                Const("K_OMEGA_SQ", s.omega ** 2, "rad^2/s^2", "omega**2 of setting 'omega'"),
                setting_const(s, "xi", "K_XI"),
                setting_const(s, "epsilon", "K_EPS"),
                Const("K_MASS", p.mass, "kg", "plant parameter 'mass' (the controller's model)"),
                plant_table(p), MODE_PATTERNS]

    def state_c(self):
        return ("    double y_prev;   /* measured position at the previous call [m] */\n"
                "    double ref_prev; /* reference at the previous call [m] */\n"
                "    $R vd_prev;  /* reference rate at the previous call [m/s] */\n")

    def init_c(self):
        return ("    s->y_prev = m0->y;\n    s->ref_prev = m0->y_ref;\n    s->vd_prev = PN_C(0.0);\n")

    def step_c(self):
        return SURFACE_C + """\
    s->diag[0] = (double)sigma;
    mode = sigma > K_EPS ? 1 : (sigma < -K_EPS ? 2 : 3);
    out->n_sub = 1;
    memcpy(out->valve[0], K_MODE_VALVES[mode], 4);
    return PN_OK;
"""

    def diag_doc(self):
        return "diag[0]: sliding variable sigma [m] (mode 1 when > epsilon, 2 when < -epsilon)"

    def python_diag(self, controller):
        return (float(getattr(controller, "sigma", float("nan"))),)
