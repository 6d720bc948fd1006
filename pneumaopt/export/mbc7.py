"""C emitter of ``mbc7`` (:mod:`pneumaopt.controllers.mbc7`): the same arithmetic in the same order.

* SMC3's surface (the C of :mod:`.smc3`) plus the reference jerk, a third backward difference;
* the plant model's right-hand side under each of the seven modes (the controller's ``mode_rates``
  CasADi function, inlined from CasADi's generated C like the force balance), giving ``ṡ(mode)``
  with numpy's element order: ``(j_d − y⃛)/ω² + 2ξ(ä_d − ÿ)/ω + (ẏ_d − ẏ)`` left to right;
* the modes sorted by ``ṡ`` with a stable insertion sort (``numpy.argsort(kind="stable")``: equal
  rates keep the lower mode first), the bracketing pair found as ``numpy.searchsorted(side="right")``
  does (the first sorted rate above the target);
* the PWM split: quantisation to ``n_sub`` parts, the minimum-pulse rule and the carried remainder
  (``MBC7._split``; the minimum part ``n_min`` is resolved at export time as the controller
  computes it), the part in the mode applied last first.

Every command is ``n_sub`` rows (a single mode repeats its row), status ``ok`` or ``pwm``.
``diag``: [0] the wanted upper-mode parts of the split (``want``, the number the split rounds: the
decision variable of a PWM period; 0 when no two modes bracket the target), [1] the sliding
variable σ [m], [2] the wanted rate ``−k·σ`` [m/s] (when |σ| > ε).  A float unit whose split differs
by one part carries a different remainder: the following splits then differ too, by that remainder.
"""
from __future__ import annotations

import numpy as np

from ..controllers.mbc7 import _rates_function
from ..models import get_model
from .emitter import Const, setting_const
from .smc3 import SURFACE_C, SMC3Emitter

_AFTER = "    s->vd_prev = vd;\n"


def min_parts(params, settings) -> int:
    """Parts of the shortest split part (:class:`~pneumaopt.controllers.mbc7.MBC7`'s ``n_min``)."""
    min_pulse = (params.tau_open - params.tau_close) if settings.min_pulse < 0 else settings.min_pulse
    cell = settings.period / settings.n_sub
    return min(settings.n_sub, int(np.ceil(min_pulse / cell - 1e-9)))


class MBC7Emitter(SMC3Emitter):
    controller = "mbc7"
    statuses = ("ok", "pwm")
    mode_output = False

    @property
    def n_sub(self):
        return int(self.settings.n_sub)

    def casadi_functions(self):
        model = get_model(self.params.MODEL)
        return [model.forces, _rates_function(model)]

    def consts(self):
        s, p = self.settings, self.params
        return [*super().consts(),
                setting_const(s, "k", "K_K"),
                Const("K_NSUB", s.n_sub, "parts", "setting 'n_sub': equal parts of the period", "int"),
                Const("K_NMIN", min_parts(p, s), "parts",
                      "shortest part: ceil(min_pulse / (period / n_sub) - 1e-9), at most n_sub (MBC7._split; "
                      "min_pulse < 0: tau_open - tau_close)", "int"),
                Const("K_AA", p.area_a, "m^2", "plant parameter 'area_a' (the controller's model)"),
                Const("K_AB", p.area_b, "m^2", "plant parameter 'area_b' (the controller's model)")]

    def state_c(self):
        return (super().state_c()
                + "    $R ad_prev;  /* reference acceleration at the previous call [m/s^2] */\n"
                  "    $R carry;    /* remainder of the last split carried to the next one [parts] */\n"
                  "    int32_t last;    /* mode applied last (1..7) */\n"
                  "    int32_t pair_lo; /* lower mode of the last split's pair (0: none) */\n"
                  "    int32_t pair_hi; /* upper mode of the last split's pair (0: none) */\n")

    def init_c(self):
        return (super().init_c()
                + "    s->ad_prev = PN_C(0.0);\n    s->carry = PN_C(0.0);\n    s->last = 3;\n"
                  "    s->pair_lo = 0;\n    s->pair_hi = 0;\n")

    def code_c(self):
        return """\
/* every part of the period in one mode */
static void mbc_fill(pn_command *out, int32_t mode) {
    int32_t i;
    out->n_sub = K_NSUB;
    for (i = 0; i < K_NSUB; ++i) memcpy(out->valve[i], K_MODE_VALVES[mode], 4);
}

/* MBC7._split: the upper mode's parts for a wanted (fractional) number, after quantisation and the
 * minimum-pulse rule */
static int32_t mbc_split($R want) {
    $R f = PN_FLOOR(want + PN_C(0.5));
    int32_t n_hi = f < PN_C(0.0) ? 0 : (f > ($R)K_NSUB ? K_NSUB : (int32_t)f);
    if (0 < n_hi && n_hi < K_NMIN) n_hi = PN_C(2.0) * want >= ($R)K_NMIN ? K_NMIN : 0;
    if (0 < K_NSUB - n_hi && K_NSUB - n_hi < K_NMIN)
        n_hi = PN_C(2.0) * (($R)K_NSUB - want) >= ($R)K_NMIN ? K_NSUB - K_NMIN : K_NSUB;
    return n_hi;
}
"""

    def step_c(self):
        surface = SURFACE_C.replace("ad, e,", "ad, jd, e,")
        assert _AFTER in surface and surface != SURFACE_C
        surface = surface.replace(_AFTER, _AFTER + "    jd = (ad - s->ad_prev) / K_T;\n    s->ad_prev = ad;\n")
        return surface + """\
    s->diag[0] = 0.0;
    s->diag[1] = (double)sigma;
    if (PN_FABS(sigma) <= K_EPS) {
        s->last = 3;
        s->pair_lo = 0; s->pair_hi = 0;
        mbc_fill(out, 3);
        return PN_OK;
    }
    {
        $R xd[28], sdot[7], target, span, delta, want, c;
        const pn_gen_real *arg_r[2];
        pn_gen_real *res_r[1];
        int32_t order[7], i, j, lo_i, hi_i, lo, hi, n_hi, first, second, n_first;
        arg_r[0] = x; arg_r[1] = K_P;
        res_r[0] = xd;
        mode_rates(arg_r, res_r, iw, w, 0);
        /* rate of s under each mode (column i of xdot: mode i + 1) */
        for (i = 0; i < 7; ++i) {
            $R jerk = (K_AA * xd[4 * i + 2] - K_AB * xd[4 * i + 3]) / K_MASS;
            sdot[i] = (jd - jerk) / K_OMEGA_SQ + PN_C(2.0) * K_XI * (ad - a) / K_OMEGA + (vd - v);
        }
        target = -K_K * sigma;
        s->diag[2] = (double)target;
        /* stable sort of the modes by their rate (argsort kind="stable") */
        for (i = 0; i < 7; ++i) {
            for (j = i; j > 0 && sdot[order[j - 1]] > sdot[i]; --j) order[j] = order[j - 1];
            order[j] = i;
        }
        lo_i = order[0];
        hi_i = order[6];
        if (target <= sdot[lo_i] || target >= sdot[hi_i]) {
            s->pair_lo = 0; s->pair_hi = 0;
        }
        if (target <= sdot[lo_i]) {
            mode = lo_i + 1;
        } else if (target >= sdot[hi_i]) {
            mode = hi_i + 1;
        } else {
            /* searchsorted(side="right"): the first sorted rate above the target */
            for (j = 0; j < 7 && sdot[order[j]] <= target; ++j) {}
            lo = order[j - 1] + 1;
            hi = order[j] + 1;
            span = sdot[hi - 1] - sdot[lo - 1];
            delta = span <= PN_C(0.0) ? PN_C(1.0) : (target - sdot[lo - 1]) / span;
            if (s->pair_lo != lo || s->pair_hi != hi) {
                s->carry = PN_C(0.0);
                s->pair_lo = lo; s->pair_hi = hi;
            }
            want = delta * ($R)K_NSUB + s->carry;
            s->diag[0] = (double)want;
            n_hi = mbc_split(want);
            c = want - ($R)n_hi;
            s->carry = c < -($R)K_NSUB ? -($R)K_NSUB : (c > ($R)K_NSUB ? ($R)K_NSUB : c);
            if (n_hi == 0 || n_hi == K_NSUB) {
                mode = n_hi == K_NSUB ? hi : lo;
            } else {
                if (s->last == lo) { first = lo; second = hi; n_first = K_NSUB - n_hi; }
                else { first = hi; second = lo; n_first = n_hi; }
                out->n_sub = K_NSUB;
                for (i = 0; i < K_NSUB; ++i) memcpy(out->valve[i], K_MODE_VALVES[i < n_first ? first : second], 4);
                s->last = second;
                return PN_PWM;
            }
        }
    }
    s->last = mode;
    mbc_fill(out, mode);
    return PN_OK;
"""

    def diag_doc(self):
        return ("diag[0]: wanted upper-mode parts of the split (0: no two modes bracket the target); diag[1]: sliding "
                "variable sigma [m]; diag[2]: wanted rate -k*sigma [m/s] (when |sigma| > epsilon)")

    def python_diag(self, controller):
        sigma = float(getattr(controller, "sigma", float("nan")))
        return (float(getattr(controller, "want", 0.0)), sigma, -self.settings.k * sigma)
