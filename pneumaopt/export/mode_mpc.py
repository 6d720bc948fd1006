"""C emitters of ``dvmpc1`` and ``dvmpc2`` (:mod:`pneumaopt.controllers.predictor`).

The search is the package's own ``csrc/dvmpc_search.c`` — its text, read from the package, with
``dv_solve`` made ``static`` — after the prediction steps CasADi generates for it
(:func:`~pneumaopt.controllers.predictor.search_functions`): the bundle runs exactly what the fast
path compiles.  Around it, the logic of :class:`~pneumaopt.controllers.predictor.ModeMPC`: the
backward-difference velocity, the reference rate, the zero-order hold and the history of applied
modes.  The search keeps double precision in both bundle precisions (its costs are sums of
thousands of terms); a float bundle predicts in float — the prediction steps are the bulk of the
arithmetic — through shims that convert the state at each step.

``diag``: [0] the chosen sequence's cost (30), [1] the nodes predicted, [2] 1 when (38) held
(all three are those of the last search; a hold step leaves them unchanged).
"""
from __future__ import annotations

from ..controllers.predictor import (MAX_MOVES, delay_samples, lookahead_samples, position_lag, search_functions, search_source,
                                     zoh_samples)
from ..models import get_model
from .cgen import inline_casadi
from .emitter import MODE_PATTERNS, Const, Emitter, mode_preview_source, plant_table, setting_const


class ModeMPCEmitter(Emitter):
    statuses = ("ok", "hold", "fallback", "budget")
    mode_output = True
    generates_own = True
    preview_doc = ("y_ref at the next PN_{N}_PREVIEW sample times t + Ts, ..., t + Np*Ts [m] "
                   "(NULL: the present reference is held over the horizon)")

    def problem(self):
        """(n_moves, n_delta, lambda1, lambda2, d, v_threshold, lyapunov)."""
        raise NotImplementedError

    @property
    def preview(self):
        n_moves, n_delta = self.problem()[:2]
        return n_moves * n_delta

    @property
    def n_hist(self):
        return zoh_samples(self.params, self.period)

    def casadi_functions(self):
        return search_functions(self.params.MODEL)

    def header_defines(self):
        return {"NHIST": self.n_hist, "NP": self.preview}

    def consts(self):
        s, p, T = self.settings, self.params, self.period
        n_moves, n_delta, l1, l2, d, vth, lyap = self.problem()
        src = "derived: ceil(tau / period) (predictor.delay_samples)"
        out = [setting_const(s, "period", "K_TS"),
               Const("K_NMOVES", n_moves, "1", "moves (blocks)", "int"),
               Const("K_NDELTA", n_delta, "samples", "samples per move", "int"),
               Const("K_NP", n_moves * n_delta, "samples", "horizon Np = n_moves * n_delta", "int"),
               Const("K_DOPEN", delay_samples(p.tau_open, T), "samples", "tau_open " + src, "int"),
               Const("K_DCLOSE", delay_samples(p.tau_close, T), "samples", "tau_close " + src, "int"),
               Const("K_HOLD", self.n_hist, "samples", "zero-order hold max(tau_open, tau_close) (predictor.zoh_samples)",
                     "int"),
               Const("K_LYAP", int(lyap), "1", "Lyapunov constraint (38) enforced", "int"),
               Const("K_L1", l1, "mm/(s*mm)", "lambda1 (weight of PITAE)", "double"),
               Const("K_L2", l2, "mm^2*s", "lambda2 (weight of PSPS)", "double"),
               Const("K_D", d, "s^2", "d (weight of the velocity error in V)", "double"),
               Const("K_VTH", vth, "mm^2", "V_threshold (38)", "double"),
               Const("K_NMODES", int(getattr(s, "modes", 3)), "1", "mode set: 3 or 7", "int"),
               Const("K_LOOK", lookahead_samples(position_lag(get_model(p.MODEL)), delay_samples(p.tau_open, T),
                                                 delay_samples(p.tau_close, T)), "samples",
                     "lookahead of the search's bound (predictor.lookahead_samples)", "int"),
               Const("K_BUDGET", int(getattr(s, "node_budget", 0)), "1", "node budget per phase (0: exact)", "int"),
               plant_table(p, "K_P", "double"), MODE_PATTERNS]
        if self.precision == "float":
            out.append(plant_table(p, "K_PF", "real"))
        return out

    def code_c(self):
        fns = search_functions(self.params.MODEL)
        if self.precision == "double":
            gen = inline_casadi(fns, "pred", "double")
            shims = ""
        else:
            gen = inline_casadi(fns, "pred", "float", rename={f.name(): f.name() + "_f" for f in fns})
            shims = "\n".join(self._shim(f) for f in fns)
        return (gen + "\n" + shims + "\n#define DV_API static\n" + search_source(fns) + "\n")

    @staticmethod
    def _shim(f) -> str:
        lines = [f"/* {f.name()} with the search's double interface around the float prediction step */",
                 f"static int {f.name()}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{"]
        decl, pre, post = [], [], []
        for i in range(f.n_in()):
            n = f.nnz_in(i)
            if f.name_in(i) == "p":
                pre.append(f"    fa[{i}] = K_PF;")
                continue
            decl.append(f"    float in{i}[{n}];")
            pre.append(f"    for (i = 0; i < {n}; ++i) in{i}[i] = (float)arg[{i}][i];")
            pre.append(f"    fa[{i}] = in{i};")
        for i in range(f.n_out()):
            n = f.nnz_out(i)
            decl.append(f"    float out{i}[{n}];")
            pre.append(f"    fr[{i}] = out{i};")
            post.append(f"    if (res[{i}]) for (i = 0; i < {n}; ++i) res[{i}][i] = (double)out{i}[i];")
        lines += decl
        lines += [f"    const float* fa[{f.n_in()}];", f"    float* fr[{f.n_out()}];",
                  f"    float fw[{max(f.sz_w(), 1)}];", f"    casadi_int fiw[{max(f.sz_iw(), 1)}];", "    int i, r;",
                  "    (void)iw; (void)w; (void)mem;"]
        lines += pre
        lines.append(f"    r = {f.name()}_f(fa, fr, fiw, fw, 0);")
        lines += post
        lines += ["    return r;", "}", ""]
        return "\n".join(lines)

    def state_c(self):
        return ("    double y_prev;      /* measured position at the previous call [m] */\n"
                "    double yref_prev;   /* reference at the previous call [m] */\n"
                "    long long hist[$NHIST]; /* modes applied at the last PN_${N}_NHIST samples, oldest first */\n"
                "    int32_t hold;       /* samples the present mode is still held */\n"
                "    int32_t mode;       /* mode applied now (1 extend, 2 retract, 3 all closed, 4..7 one valve) */\n"
                f"    long long seq_prev[{MAX_MOVES}]; /* the last search's plan: the next search's incumbent */\n"
                "    int32_t has_prev;   /* seq_prev holds a plan */\n"
                "    double yref[$NP];   /* the held reference when no preview is given [m] */\n")

    def init_c(self):
        return ("    int32_t j;\n    s->y_prev = m0->y;\n    s->yref_prev = m0->y_ref;\n"
                "    for (j = 0; j < K_HOLD; ++j) s->hist[j] = 3;\n    s->hold = 0;\n    s->mode = 3;\n"
                "    s->has_prev = 0;\n")

    def step_c(self):
        vref_end = ("(yref[K_NP - 1] - yref[K_NP - 2]) / K_TS" if self.preview >= 2 else "0.0")
        return f"""\
    double y = m->y, v_hat, vref_now, e_now, ed_now, vref_end;
    const double *yref;
    long long ints[12], seq[DV_MAX_MOVES];
    double reals[8], x0[4], res[5];
    int32_t j, mode, st;
    v_hat = (y - s->y_prev) / K_TS;
    s->y_prev = y;
    vref_now = (m->y_ref - s->yref_prev) / K_TS;
    s->yref_prev = m->y_ref;
    if (s->hold > 0) {{
        s->hold -= 1;
        mode = s->mode;
        st = PN_HOLD;
    }} else {{
        if (preview != NULL) {{
            yref = preview;
        }} else {{
            for (j = 0; j < K_NP; ++j) s->yref[j] = m->y_ref;
            yref = s->yref;
        }}
        e_now = (m->y_ref - y) * 1e3;
        ed_now = (vref_now - v_hat) * 1e3;
        vref_end = {vref_end};
        ints[0] = K_NMOVES; ints[1] = K_NDELTA; ints[2] = K_DOPEN; ints[3] = K_DCLOSE;
        ints[4] = K_HOLD; ints[5] = K_LYAP; ints[6] = 1; ints[7] = s->hist[K_HOLD - 1];
        ints[8] = K_NMODES; ints[9] = K_LOOK; ints[10] = K_BUDGET; ints[11] = s->has_prev;
        for (j = 0; j < K_NMOVES; ++j) seq[j] = s->seq_prev[j];
        reals[0] = K_TS; reals[1] = K_L1; reals[2] = K_L2; reals[3] = K_D; reals[4] = K_VTH;
        reals[5] = e_now * e_now + K_D * ed_now * ed_now;
        reals[6] = yref[K_NP - 1];
        reals[7] = vref_end;
        x0[0] = y; x0[1] = v_hat; x0[2] = m->pa; x0[3] = m->pb;
        if (dv_solve(ints, reals, K_P, x0, s->hist, yref, seq, res) != 0) return PN_ERR_ARG;
        mode = (int32_t)seq[0];
        for (j = 0; j < K_NMOVES; ++j) s->seq_prev[j] = seq[j];
        s->has_prev = 1;
        st = res[4] != 0.0 ? PN_BUDGET : res[3] != 0.0 ? PN_FALLBACK : PN_OK;
        s->diag[0] = res[0]; s->diag[1] = res[2]; s->diag[2] = res[1];
        if (mode != s->mode) s->hold = K_HOLD - 1;
        s->mode = mode;
    }}
    for (j = 0; j + 1 < K_HOLD; ++j) s->hist[j] = s->hist[j + 1];
    s->hist[K_HOLD - 1] = mode;
    out->n_sub = 1;
    memcpy(out->valve[0], K_MODE_VALVES[mode], 4);
    return st;
"""

    def recursion(self):
        # the depth-first search recurses once per move, plus the leaf call
        return {"dv_dfs": self.problem()[0] + 1}

    def diag_doc(self):
        return "diag[0]: cost (30) of the chosen sequence; diag[1]: nodes predicted; diag[2]: 1 if (38) held"

    def preview_source(self, reference, t0):
        return mode_preview_source(self.period, self.preview, reference, t0)

    def python_diag(self, controller):
        r = getattr(controller, "last_result", None)
        return () if r is None else (float(r.cost), float(r.nodes), float(r.feasible))


class DVMPC2Emitter(ModeMPCEmitter):
    controller = "dvmpc2"

    def problem(self):
        s = self.settings
        return s.n_moves, s.n_delta, s.lambda1, s.lambda2, s.d, s.v_threshold, True


class DVMPC1Emitter(ModeMPCEmitter):
    controller = "dvmpc1"

    def problem(self):
        return 1, self.settings.n_p, 0.0, 0.0, 0.0, 0.0, False
