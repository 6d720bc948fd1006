"""The differential-switching modulator in C (:class:`pneumaopt.controllers.ds.DSModulator`),
shared by the ``smc-ds`` and ``pid-ds`` emitters: the charging rates (the plant model's flows,
inlined from CasADi's generated C), ``T_r`` by Lin et al. (2021) eq. (29) with the bounds of eq. (26) and the
nearest-realisable rule below the minimum, and the Table 2 schedule on the 0.1 ms grid.
"""
from __future__ import annotations

from ..controllers.ds import EDGE_GRID, DSModulator, rates_function
from .emitter import Const, Emitter, plant_table


class DSEmitter(Emitter):
    """Common part of the DS controllers' emitters."""

    def modulator(self) -> DSModulator:
        raise NotImplementedError

    @property
    def n_sub(self):
        return self.modulator().m

    def casadi_functions(self):
        return [rates_function(self.params.MODEL)]

    def ds_consts(self):
        mod = self.modulator()
        return [Const("K_M", mod.m, "cells", "cells per period: period / 0.1 ms", "int"),
                Const("K_S_CELLS", mod.s_cells, "cells", "synchronised time T_s (eqs. 26-27) on the 0.1 ms grid", "int"),
                Const("K_R_MIN", mod.r_min, "cells", "minimum differential time T_o1 + T_o2 (eq. 26)", "int"),
                Const("K_R_MAX", mod.r_max, "cells", "maximum differential time (eq. 26, T_s + T_r <= T_t)", "int"),
                Const("K_GRID", EDGE_GRID, "s", "edge grid of the schedules (0.1 ms)"),
                plant_table(self.params)]

    def ds_code(self):
        return """\
/* charging rates [Pa/s] of chambers A (v1) and B (v3) at the measured state (eq. 28) */
static void ds_rates_at($R y, $R pa, $R pb, $R ps, $R *ra, $R *rb) {
    $R x[4], psv[1];
    const pn_gen_real *arg[3];
    pn_gen_real *res[2];
    casadi_int iw[1];
    pn_gen_real w[1];
    x[0] = y; x[1] = PN_C(0.0); x[2] = pa; x[3] = pb;
    psv[0] = ps;
    arg[0] = x; arg[1] = psv; arg[2] = K_P;
    res[0] = ra; res[1] = rb;
    ds_rates(arg, res, iw, w, 0);
}

static void ds_clear(pn_command *out) {
    out->n_sub = K_M;
    memset(out->valve, 0, sizeof(out->valve[0]) * (size_t)K_M);
}

/* the schedule for the pressure variation dp [Pa] (> 0 charges A) at rates ra, rb [Pa/s];
 * returns the status (DSModulator.command_at / diff_cells) */
static int ds_command($R dp, $R ra, $R rb, pn_command *out, double *diag) {
    $R rate, raw;
    int32_t n, i, charge, vent, o1, o2;
    int st;
    ds_clear(out);
    if (dp == PN_C(0.0)) return PN_STOP;
    rate = dp > PN_C(0.0) ? ra : rb;
    if (!(rate > PN_C(0.0))) {
        n = K_R_MAX; st = PN_SATURATED;
    } else {
        raw = PN_FABS(dp) / rate / K_GRID;
        diag[1] = (double)raw;
        if (raw >= ($R)K_R_MAX) {
            n = K_R_MAX; st = PN_SATURATED;
        } else if (raw < ($R)K_R_MIN) {
            if (PN_C(2.0) * raw >= ($R)K_R_MIN) { n = K_R_MIN; st = PN_MIN_PULSE; }
            else { n = 0; st = PN_BELOW_MIN; }
        } else {
            n = (int32_t)PN_FLOOR(raw + PN_C(0.5));
            if (n < K_R_MIN) n = K_R_MIN;
            st = PN_OK;
        }
    }
    diag[2] = (double)n;
    if (n == 0) return st;
    if (dp > PN_C(0.0)) { charge = 0; vent = 1; o1 = 2; o2 = 3; }
    else { charge = 2; vent = 3; o1 = 0; o2 = 1; }
    for (i = 0; i < K_M; ++i) {
        out->valve[i][charge] = (uint8_t)(i < K_S_CELLS + n);
        out->valve[i][vent] = (uint8_t)(i < K_S_CELLS);
        out->valve[i][o1] = 1;
        out->valve[i][o2] = 1;
    }
    return st;
}
"""
