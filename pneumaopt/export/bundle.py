"""Writing a controller bundle: golden run, C texts, build and check.

:func:`export_bundle` records a closed-loop run of the Python controller on a scenario (the golden
vectors: measurement, reference preview, command and status of every step), writes the bundle —
``pn_<name>.h``, ``pn_<name>.c``, ``golden_<name>.h``, ``test_<name>.c``, ``bench_<name>.c``,
``Makefile``, ``README.md`` and ``bundle.json`` (the manifest ``simulate`` reads) — then compiles
the test program and runs it.

Float bundles: the Python controllers compute in double, so a float bundle cannot be expected to
reproduce the double decisions at every step.  The exporter replays the golden run's measurements
through the compiled float unit on this host, counts the decisions that differ from the double
ones and says why (the decision variable of each differing step in both precisions), and records
the float unit's own commands as the golden vectors of ``test_<name>`` and of ``selftest``: on the
target they check that its compiler and FPU compute what this host's do.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from string import Template
from typing import Any

import casadi as ca
import numpy as np

from .. import __version__
from ..controllers.base import REGISTRY, ControllerConfig, load_controller
from ..errors import ConfigError, DataError, SolverError, suggest
from ..native import cache_dir, compiler
from ..results import Result, StatusTable
from ..params import load_plant
from ..valves import command_rows
from . import cgen
from .cgen import COMMON_HEADER, STATUS_CODES, c_array, c_string, comment, dlit, inline_casadi
from .emitter import Const, Table

#: scenario of the golden run when none is given, per plant model
DEFAULT_SCENARIO = {"qi2019": "multistep", "lin2021": "step30"}
#: steps replayed by selftest() on the target
SELFTEST_STEPS = 16
#: flags of every host compilation the exporter runs (the bundle's Makefile uses the same by default):
#: no FMA contraction and no fast-math (the decisions stay those of pneumaopt), -fno-math-errno (sqrt
#: inlined: 15 % off DVMPC2's step, the values are the same — only errno is not set), -O3 (DVMPC2's
#: step p99 about 10 % lower than with -O2, the golden vectors pass unchanged: without fast-math the
#: optimiser may not reorder floating-point arithmetic)
CFLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-Wpedantic", "-ffp-contract=off", "-fno-math-errno")
#: the same with -O2, for the size and stack report of a small target (:mod:`.target`), where code
#: size matters more than the last 10 % of speed
SIZE_CFLAGS = tuple("-O2" if f == "-O3" else f for f in CFLAGS)
PRECISIONS = ("double", "float")


def emitter_class(name: str):
    """The C emitter of controller ``name`` (ConfigError for mimpc and unknown names)."""
    from .mbc7 import MBC7Emitter
    from .mode_mpc import DVMPC1Emitter, DVMPC2Emitter
    from .pid_ds import PIDDSEmitter, PIDPWMEmitter
    from .relay import RelayEmitter
    from .smc3 import SMC3Emitter
    from .smc7 import SMC7Emitter
    from .smc_ds import SMCDSEmitter
    table = {"smc3": SMC3Emitter, "dvmpc1": DVMPC1Emitter, "dvmpc2": DVMPC2Emitter, "relay": RelayEmitter,
             "smc-ds": SMCDSEmitter, "pid-ds": PIDDSEmitter, "pid-pwm": PIDPWMEmitter, "smc7": SMC7Emitter,
             "mbc7": MBC7Emitter}
    if name == "mimpc":
        raise ConfigError("controller 'mimpc' cannot be exported to C: it solves a mixed-integer NLP with Bonmin "
                          "(an offline reference, not a real-time controller). Export dvmpc2, which solves the same "
                          "horizon problem by its real-time search.")
    if name in NOT_YET:
        raise ConfigError(f"controller {name!r} has no C export yet: {NOT_YET[name]}. Exportable: "
                          f"{', '.join(sorted(table))}.")
    if name not in table:
        raise ConfigError(f"controller {name!r} has no C export." + suggest(name, table))
    return table[name]


#: registered controllers without an emitter yet, and why
NOT_YET: dict[str, str] = {}


def exportable() -> tuple[str, ...]:
    return tuple(n for n in REGISTRY if n != "mimpc" and n not in NOT_YET)


# ---- files ------------------------------------------------------------------------------------------
def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` through :mod:`pneumaopt.atomic` (a temporary file beside it, renamed into place)."""
    from .. import atomic
    return atomic.write_text(path, text)


def check_out_dir(out) -> Path:
    """The export folder, created if missing; a path that is a file is bad input."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise DataError(f"export folder '{path}' is a file, not a folder. Give --out a folder path (it is created "
                        f"if missing).")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"cannot create the export folder '{path}': {exc.strerror or exc}. Choose an --out folder "
                        f"you can write to.") from None
    return path


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# ---- golden run -------------------------------------------------------------------------------------
@dataclasses.dataclass
class Golden:
    """The recorded steps: meas (n, 6) [t, y, pa, pb, ps, y_ref]; previews (list of arrays or None);
    cmd (n, n_sub) nibble codes (v1 | v2<<1 | v3<<2 | v4<<3); status (n,) codes; diag (python side)."""

    meas: np.ndarray
    previews: list
    cmd: np.ndarray
    status: np.ndarray
    diag: list
    scenario: str
    duration: float
    metrics: dict

    @property
    def n(self) -> int:
        return int(self.meas.shape[0])

    def with_outputs(self, cmd, status) -> "Golden":
        return dataclasses.replace(self, cmd=np.asarray(cmd), status=np.asarray(status))


def codes(rows: np.ndarray) -> np.ndarray:
    """(m, 4) valve rows -> (m,) nibble codes."""
    rows = np.asarray(rows, dtype=np.int64)
    return rows[:, 0] | (rows[:, 1] << 1) | (rows[:, 2] << 2) | (rows[:, 3] << 3)


class Recorder:
    """Wraps a Python controller in the loop and records what the bundle must reproduce."""

    def __init__(self, inner, emitter):
        self.inner, self.em = inner, emitter
        self.period = inner.period
        self.status = "ok"
        self.meas, self.previews, self.cmd, self.codes, self.diag = [], [], [], [], []

    def reset(self, m, reference=None):
        self.inner.reset(m, reference)
        self._preview = self.em.preview_source(reference, m.t)

    def step(self, m):
        p = self._preview(m.t, m.y_ref)
        command = self.inner.step(m)
        self.status = self.inner.status
        rows = command_rows(command, self.em.n_sub)
        if rows.shape[0] == 1 and self.em.n_sub > 1:  # one mode for the whole period (MBC7): the C repeats it
            rows = np.repeat(rows, self.em.n_sub, axis=0)
        if rows.shape[0] != self.em.n_sub:
            raise SolverError(f"controller {self.em.controller} returned {rows.shape[0]} sub-intervals, the export "
                              f"expects {self.em.n_sub}")
        self.meas.append((m.t, m.y, m.pa, m.pb, m.ps, m.y_ref))
        self.previews.append(None if p is None else np.array(p, dtype=float))
        self.cmd.append(codes(rows))
        self.codes.append(STATUS_CODES[self.status])
        self.diag.append(self.em.python_diag(self.inner))
        return command


def run_scenario_with(ctrl, params, scenario: str, duration: float | None):
    """Closed loop of ``ctrl`` on the nominal plant through ``scenario`` (ideal sensors)."""
    from ..scenarios import get_scenario
    from ..simulation import Simulator
    sc = get_scenario(scenario)
    sc.check(params)
    length = sc.duration if duration is None else min(float(duration), sc.duration)
    sim = Simulator(sc.plant(params))
    return sim.run_closed_loop(ctrl, lambda t: sc.reference(t, params), length, y0=sc.initial_position(params)), sc


def record_golden(emitter, config: ControllerConfig, params, scenario: str, duration: float | None) -> Golden:
    rec = Recorder(config.build(params), emitter)
    res, sc = run_scenario_with(rec, params, scenario, duration)
    if not res.success:
        raise SolverError(f"the golden run of {config.name} on {params.MODEL}, scenario {scenario}, failed: {res.message}")
    metrics = res.metrics()
    return Golden(np.array(rec.meas, dtype=float), rec.previews, np.array(rec.cmd, dtype=np.int64),
                  np.array(rec.codes, dtype=np.int64), rec.diag, sc.name, float(res.t.size * 1e-3), metrics)


# ---- C texts ----------------------------------------------------------------------------------------
class Names:
    def __init__(self, controller: str, precision: str):
        self.c = controller.replace("-", "_")
        self.N = self.c.upper()
        self.P = f"pn_{self.c}"
        self.R = f"pn_{self.c}_real"
        self.precision = precision


def _subst(text: str, nm: Names, extra: dict | None = None) -> str:
    d = {"P": nm.P, "R": nm.R, "N": nm.N}
    for k, v in (extra or {}).items():
        d[k] = f"PN_{nm.N}_{k}"
    return Template(text).substitute(d)


def _preview_tables(previews, name: str):
    """(table, offsets): previews packed into one array; a preview that continues the table's
    tail by one sample (the MPC's moving horizon) only appends its last value."""
    table: list[float] = []
    offs = []
    for p in previews:
        if p is None:
            offs.append(-1)
            continue
        p = [float(v) for v in p]
        n = len(p)
        if n > 1 and len(table) >= n - 1 and table[len(table) - (n - 1):] == p[:-1] and offs and offs[-1] >= 0:
            table.append(p[-1])
            offs.append(len(table) - n)
        else:
            offs.append(len(table))
            table.extend(p)
    return table, offs


def golden_tables(g: Golden, n: int, prefix: str, n_sub: int) -> str:
    """The first ``n`` golden steps as static const tables named ``prefix_*``."""
    table, offs = _preview_tables(g.previews[:n], prefix)
    parts = [f"#define {prefix}_N {n}\n",
             c_array("double", f"{prefix}_MEAS", [v for row in g.meas[:n] for v in row], dlit, 6, f"[{n}][6]", 6),
             c_array("int32_t", f"{prefix}_POFF", offs, str, 16),
             c_array("double", f"{prefix}_PREV", table, dlit, 6),
             c_array("uint8_t", f"{prefix}_CMD", [int(v) for row in g.cmd[:n] for v in row], str, 40, f"[{n}][{n_sub}]",
                     n_sub),
             c_array("int8_t", f"{prefix}_STATUS", [int(v) for v in g.status[:n]], str, 40)]
    return "\n".join(parts)


def header_text(em, nm: Names, prov_lines: list[str]) -> str:
    defines = getattr(em, "header_defines", lambda: {})()
    extra = "".join(f"#define PN_{nm.N}_{k} {v}\n" for k, v in defines.items())
    status = ", ".join(f"{s} = PN_{s.upper().replace('-', '_')}" for s in em.statuses)
    state = _subst(em.state_c(), nm, defines)
    R = "double" if nm.precision == "double" else "float"
    preview_doc = (em.preview_doc or "not used (pass NULL)").replace("PN_{N}", "PN_" + nm.N)
    return f"""\
/* {nm.P}.h — controller '{em.controller}' exported by pneumaopt as one C99 unit ({nm.precision} precision).
{chr(10).join(' * ' + comment(l) for l in prov_lines)}
 */
#ifndef PN_{nm.N}_H
#define PN_{nm.N}_H

{COMMON_HEADER}
#define PN_{nm.N}_PRECISION "{nm.precision}"
/* call {nm.P}_step once every period [s] */
#define PN_{nm.N}_PERIOD_S {cgen.lit(em.period)}
/* sub-intervals of a command (1: one mode for the whole period) */
#define PN_{nm.N}_N_SUB {em.n_sub}
/* reference values {nm.P}_step reads from y_ref_preview (0: none; NULL is always allowed) */
#define PN_{nm.N}_PREVIEW {em.preview}
{extra}
/* statuses this controller reports: {status} */

typedef {R} {nm.R};

/* all mutable memory of one instance: one struct per axis, owned by the caller */
typedef struct {{
    double diag[4]; /* {comment(em.diag_doc())} */
{state}}} {nm.P}_state;

/* Start an instance from the first measurement m0 (then call step with m0 at the same instant).
 * Returns PN_OK, or PN_ERR_ARG for a NULL pointer. */
int {nm.P}_init({nm.P}_state *s, const pn_measurement *m0);
/* One period: m measured at its start; y_ref_preview: {comment(preview_doc)}.
 * Fills *out with the valve commands of the period and returns its status (negative: error). */
int {nm.P}_step({nm.P}_state *s, const pn_measurement *m, const double *y_ref_preview, pn_command *out);
/* Replays {SELFTEST_STEPS} embedded steps of the golden run; returns the number of mismatches (0: pass). */
int {nm.P}_selftest(void);
/* Provenance: controller, settings, plant, hashes, versions. */
const char *{nm.P}_info(void);
/* sizeof({nm.P}_state), for bindings that do not read C headers. */
size_t {nm.P}_state_size(void);

#endif /* PN_{nm.N}_H */
"""


def unit_text(em, nm: Names, prov_lines: list[str], info: str, selftest: Golden) -> str:
    defines = getattr(em, "header_defines", lambda: {})()
    fl = nm.precision == "float"
    consts = []
    for c in em.consts():
        if isinstance(c, (Const, Table)):
            text = c.c(nm.precision)
            note = f" /* [{c.unit}] {comment(c.source)} */" if isinstance(c, Const) else ""
            consts.append(text + note)
        else:
            consts.append(c)
    fns = [] if em.generates_own else em.casadi_functions()
    gen = inline_casadi(fns, f"{nm.c}_gen", nm.precision) if fns else ""
    body = {
        "consts": "\n".join(consts),
        "code": em.code_c(),
        "init": em.init_c(),
        "step": em.step_c(),
    }
    body = {k: _subst(v, nm, defines) for k, v in body.items()}
    st_tables = golden_tables(selftest, min(SELFTEST_STEPS, selftest.n), "ST", em.n_sub)
    return f"""\
/* {nm.P}.c — controller '{em.controller}' exported by pneumaopt ({nm.precision} precision).
{chr(10).join(' * ' + comment(l) for l in prov_lines)}
 *
 * One C99 translation unit: includes only math.h, stdint.h, stddef.h and string.h; no heap, no
 * stdio, no mutable globals (all state in the caller's {nm.P}_state).  The plant-model pieces are
 * CasADi's generated code for the same symbolic model pneumaopt simulates, made internal (static).
 * Compile without -ffast-math and with -ffp-contract=off to reproduce pneumaopt's decisions exactly.
 */
#include "{nm.P}.h"
#include <math.h>
#include <string.h>

#define PN_C(x) {'x ## f' if fl else 'x'}
#define PN_FABS {'fabsf' if fl else 'fabs'}
#define PN_FLOOR {'floorf' if fl else 'floor'}
#define pn_gen_real {nm.R}
#define casadi_real double
#define casadi_int long long int
typedef {nm.P}_state S;

/* ---- generated plant-model code (CasADi {ca.__version__}) ---- */
{gen}
/* ---- constants: plant parameters and settings, written exactly ---- */
{body['consts']}

/* ---- controller ---- */
{body['code']}
int {nm.P}_init(S *s, const pn_measurement *m0) {{
    if (s == NULL || m0 == NULL) return PN_ERR_ARG;
    memset(s, 0, sizeof *s);
{body['init']}    return PN_OK;
}}

static int step_impl(S *s, const pn_measurement *m, const double *preview, pn_command *out) {{
{body['step']}}}

int {nm.P}_step(S *s, const pn_measurement *m, const double *y_ref_preview, pn_command *out) {{
    int st;
    if (s == NULL || m == NULL || out == NULL) return PN_ERR_ARG;
    if (!(isfinite(m->t) && isfinite(m->y) && isfinite(m->pa) && isfinite(m->pb) && isfinite(m->ps) &&
          isfinite(m->y_ref))) {{
        out->n_sub = PN_{nm.N}_N_SUB;
        memset(out->valve, 0, sizeof(out->valve[0]) * (size_t)PN_{nm.N}_N_SUB);
        out->status = PN_ERR_INPUT;
        return PN_ERR_INPUT;
    }}
    st = step_impl(s, m, y_ref_preview, out);
    out->status = st;
    return st;
}}

/* ---- selftest: the first steps of the golden run ---- */
{st_tables}
int {nm.P}_selftest(void) {{
    S s;
    pn_command out;
    pn_measurement m;
    int32_t i, j, bad = 0;
    for (i = 0; i < ST_N; ++i) {{
        int st, ok;
        m.t = ST_MEAS[i][0]; m.y = ST_MEAS[i][1]; m.pa = ST_MEAS[i][2];
        m.pb = ST_MEAS[i][3]; m.ps = ST_MEAS[i][4]; m.y_ref = ST_MEAS[i][5];
        if (i == 0) {nm.P}_init(&s, &m);
        st = {nm.P}_step(&s, &m, ST_POFF[i] < 0 ? NULL : ST_PREV + ST_POFF[i], &out);
        ok = st == ST_STATUS[i] && out.n_sub == PN_{nm.N}_N_SUB;
        for (j = 0; ok && j < PN_{nm.N}_N_SUB; ++j)
            ok = (out.valve[j][0] | (out.valve[j][1] << 1) | (out.valve[j][2] << 2) | (out.valve[j][3] << 3)) ==
                 ST_CMD[i][j];
        bad += !ok;
    }}
    return bad;
}}

static const char K_INFO[] =
    {c_string(info)};

const char *{nm.P}_info(void) {{
    return K_INFO;
}}

size_t {nm.P}_state_size(void) {{
    return sizeof(S);
}}
"""


def golden_header(g: Golden, nm: Names, n_sub: int) -> str:
    return (f"/* golden_{nm.c}.h — {g.n} steps recorded by pneumaopt from a closed-loop run (scenario {g.scenario}, "
            f"{g.duration:g} s): measurement, reference preview, command (v1 | v2<<1 | v3<<2 | v4<<3 per "
            f"sub-interval) and status of each step. */\n"
            f"#ifndef GOLDEN_{nm.N}_H\n#define GOLDEN_{nm.N}_H\n#include <stdint.h>\n"
            + golden_tables(g, g.n, "G", n_sub) + f"#endif\n")


def test_text(nm: Names) -> str:
    return f"""\
/* test_{nm.c}.c — replays the golden vectors through {nm.P}_step and runs {nm.P}_selftest.
 * Prints mismatches, then "N passed, M failed" as its last line; exit status 0 only when M = 0. */
#include <stdio.h>
#include "{nm.P}.h"
#include "golden_{nm.c}.h"

int main(void) {{
    static {nm.P}_state s;
    static pn_command out;
    pn_measurement m;
    long passed = 0, failed = 0;
    int32_t i, j, shown = 0;
    for (i = 0; i < G_N; ++i) {{
        int st, ok, bad_sub = -1;
        m.t = G_MEAS[i][0]; m.y = G_MEAS[i][1]; m.pa = G_MEAS[i][2];
        m.pb = G_MEAS[i][3]; m.ps = G_MEAS[i][4]; m.y_ref = G_MEAS[i][5];
        if (i == 0 && {nm.P}_init(&s, &m) != PN_OK) {{ printf("init failed\\n"); failed++; }}
        st = {nm.P}_step(&s, &m, G_POFF[i] < 0 ? NULL : G_PREV + G_POFF[i], &out);
        ok = st == G_STATUS[i] && out.n_sub == PN_{nm.N}_N_SUB;
        for (j = 0; ok && j < PN_{nm.N}_N_SUB; ++j) {{
            int code = out.valve[j][0] | (out.valve[j][1] << 1) | (out.valve[j][2] << 2) | (out.valve[j][3] << 3);
            if (code != G_CMD[i][j]) {{ ok = 0; bad_sub = j; }}
        }}
        if (ok) {{
            passed++;
        }} else {{
            failed++;
            if (shown++ < 10)
                printf("step %ld (t = %.4f s): status %d (expected %d), sub-interval %d: command %d (expected %d)\\n",
                       (long)i, m.t, st, (int)G_STATUS[i], bad_sub, bad_sub >= 0 ?
                       (out.valve[bad_sub][0] | (out.valve[bad_sub][1] << 1) | (out.valve[bad_sub][2] << 2) |
                        (out.valve[bad_sub][3] << 3)) : -1, bad_sub >= 0 ? (int)G_CMD[i][bad_sub] : -1);
        }}
    }}
    if ({nm.P}_selftest() == 0) passed++;
    else {{ failed++; printf("selftest failed\\n"); }}
    printf("%ld passed, %ld failed\\n", passed, failed);
    return failed == 0 ? 0 : 1;
}}
"""


def bench_text(nm: Names) -> str:
    return f"""\
/* bench_{nm.c}.c — times {nm.P}_step over the golden run (repeated) and prints one JSON object:
 * step_us_* from the monotonic clock (what a real-time loop sees), cpu_us_* from the thread's CPU
 * clock (robust on a shared machine: time spent preempted is not counted). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{nm.P}.h"
#include "golden_{nm.c}.h"

#ifndef PN_CFLAGS
#define PN_CFLAGS "unknown"
#endif
#define REPEATS 5

static double wall_us[REPEATS * G_N], cpu_us[REPEATS * G_N];

static int cmp(const void *a, const void *b) {{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}}

static double us(const struct timespec *a, const struct timespec *b) {{
    return (double)(b->tv_sec - a->tv_sec) * 1e6 + (double)(b->tv_nsec - a->tv_nsec) * 1e-3;
}}

int main(void) {{
    static {nm.P}_state s;
    static pn_command out;
    pn_measurement m;
    long k = 0, n, i99;
    int r, i, sink = 0;
    struct timespec t0, t1, c0, c1;
    for (r = 0; r < REPEATS; ++r) {{
        for (i = 0; i < G_N; ++i) {{
            m.t = G_MEAS[i][0]; m.y = G_MEAS[i][1]; m.pa = G_MEAS[i][2];
            m.pb = G_MEAS[i][3]; m.ps = G_MEAS[i][4]; m.y_ref = G_MEAS[i][5];
            if (i == 0) {nm.P}_init(&s, &m);
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
            clock_gettime(CLOCK_MONOTONIC, &t0);
            sink += {nm.P}_step(&s, &m, G_POFF[i] < 0 ? NULL : G_PREV + G_POFF[i], &out);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
            wall_us[k] = us(&t0, &t1);
            cpu_us[k++] = us(&c0, &c1);
        }}
    }}
    n = k;
    qsort(wall_us, (size_t)n, sizeof wall_us[0], cmp);
    qsort(cpu_us, (size_t)n, sizeof cpu_us[0], cmp);
    i99 = (long)(0.99 * (double)(n - 1) + 0.5);
#if defined(__clang__)
    const char *cc = "clang " __clang_version__;
#elif defined(__GNUC__)
    const char *cc = "gcc " __VERSION__;
#else
    const char *cc = "unknown";
#endif
    printf("{{\\"controller\\": \\"{nm.c}\\", \\"precision\\": \\"%s\\", \\"steps\\": %ld, \\"repeats\\": %d, "
           "\\"step_us_median\\": %.4f, \\"step_us_p99\\": %.4f, \\"step_us_max\\": %.4f, "
           "\\"cpu_us_median\\": %.4f, \\"cpu_us_p99\\": %.4f, \\"cpu_us_max\\": %.4f, \\"state_bytes\\": %lu, "
           "\\"compiler\\": \\"%s\\", \\"flags\\": \\"%s\\", \\"status_sum\\": %d}}\\n",
           PN_{nm.N}_PRECISION, (long)G_N, REPEATS, wall_us[n / 2], wall_us[i99], wall_us[n - 1],
           cpu_us[n / 2], cpu_us[i99], cpu_us[n - 1], (unsigned long)sizeof s, cc, PN_CFLAGS, sink);
    return 0;
}}
"""


def makefile_text(nm: Names) -> str:
    c = nm.c
    return f"""\
# Controller bundle pn_{c}: `make test` builds and runs ./test_{c}; `make bench` builds ./bench_{c}
# and runs it (one JSON object).  Override CC / CFLAGS as usual, e.g. make CC=clang test.
CC ?= cc
CFLAGS ?= {' '.join(CFLAGS)}
LDLIBS ?= -lm

.PHONY: all test bench object clean
all: test_{c} bench_{c}

test: test_{c}
\t./test_{c}

bench: bench_{c}
\t./bench_{c}

object: pn_{c}.o

test_{c}: test_{c}.c pn_{c}.c pn_{c}.h golden_{c}.h
\t$(CC) $(CFLAGS) -o $@ test_{c}.c pn_{c}.c $(LDLIBS)

bench_{c}: bench_{c}.c pn_{c}.c pn_{c}.h golden_{c}.h
\t$(CC) $(CFLAGS) -DPN_CFLAGS='"$(CFLAGS)"' -o $@ bench_{c}.c pn_{c}.c $(LDLIBS)

pn_{c}.o: pn_{c}.c pn_{c}.h
\t$(CC) $(CFLAGS) -c -o $@ pn_{c}.c

clean:
\trm -f test_{c} bench_{c} pn_{c}.o
"""


def readme_text(em, nm: Names, manifest: dict) -> str:
    statuses = "\n".join(f"| `PN_{s.upper().replace('-', '_')}` | {STATUS_CODES[s]} | {cgen.STATUS_MEANING.get(s, s)} |"
                          for s in em.statuses)
    period_ms = em.period * 1e3
    per = max(1, int(round(em.period / 1e-3)))
    preview = (f"`y_ref_preview` points at `PN_{nm.N}_PREVIEW` = {em.preview} doubles: "
               f"{em.preview_doc.replace('PN_{N}', 'PN_' + nm.N)}.  The reference trajectory is known in advance "
               f"on the bench (as in the papers' experiments): keep it in an array and pass a pointer into it."
               if em.preview else "The controller takes no preview: pass `NULL`.")
    fl = manifest.get("float_vs_double")
    float_note = ""
    if fl:
        float_note = (f"\n## Float precision\n\n{fl['summary']}\n\nThe golden vectors of `test_{nm.c}` and of "
                      f"`{nm.P}_selftest()` are this float unit's own commands on the golden run's measurements, "
                      f"computed on the exporting host: on the target they check that its compiler and FPU give "
                      f"the same decisions.\n")
    tg = manifest.get("targets") or {}
    rows = []
    for key in ("cortex-m4f", "host"):
        r = tg.get(key)
        if not r:
            continue
        if "skipped" in r or "error" in r:
            rows.append(f"| {key} | {r.get('skipped') or 'compile error: ' + r['error'][:120]} | | | |")
            continue
        st = r["stack"]
        rows.append(f"| {key} ({r['compiler']}) | {r.get('text', '?')} | {r.get('data', '?')} + {r.get('bss', '?')} | "
                    f"{st.get('step', {}).get('bytes')} | {st.get('selftest', {}).get('bytes')} |")
    target_note = ""
    if rows:
        target_note = (f"\n## Size and stack\n\n`-O2`, `size` of the object (text includes the constants and the "
                       f"selftest vectors) and the worst-case stack from `-fstack-usage -fcallgraph-info=su` "
                       f"(deepest call chain; each runtime call allowed {tg.get('external_frame_allowance')} bytes):\n\n"
                       f"| target | text [B] | data + bss [B] | stack of step [B] | stack of selftest [B] |\n"
                       f"|---|---|---|---|---|\n" + "\n".join(rows) + "\n\nCortex-M4F flags: "
                       f"`-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16` (double arithmetic is "
                       f"software there; a float bundle uses the FPU).\n")
    fmu_note = ""
    if manifest.get("fmu"):
        fmu_note = (f"\n## FMU\n\n`{nm.P}.fmu`: FMI 2.0 co-simulation (sources and a linux64 binary) around the same "
                    f"unit. Inputs (Real) `y`, `pa`, `pb`, `ps`, `y_ref`" + (f", `y_ref_preview_1..{em.preview}` with the "
                    f"Boolean `use_preview`" if em.preview else "") + "; outputs (Integer) `v1..v4`, `status`, "
                    f"`n_sub`. A `fmi2DoStep(t, h)` that starts a period steps the controller with the inputs as "
                    f"the measurement at `t`; the outputs are the commands over `[t, t + h)`. Step it with "
                    f"`h` = {em.period / em.n_sub:g} s (period / n_sub) to apply the schedule exactly.\n")
    return f"""\
# pn_{nm.c} — {em.controller} as dependency-free C ({nm.precision})

Exported by pneumaopt {__version__} from {manifest['controller']['source']} for plant
`{manifest['plant']['spec']}` (model `{manifest['plant']['model']}`).  Provenance: `{nm.P}_info()`,
the header comment and `bundle.json`.

Files: `pn_{nm.c}.h` / `pn_{nm.c}.c` (the controller: one C99 unit, includes only `math.h`,
`stdint.h`, `stddef.h`, `string.h`; no heap, no stdio, no mutable globals), `golden_{nm.c}.h`
(the recorded run: {manifest['golden']['steps']} steps of scenario `{manifest['golden']['scenario']}`),
`test_{nm.c}.c`, `bench_{nm.c}.c`, `Makefile`.

```sh
make test      # builds ./test_{nm.c}; last line "N passed, M failed", exit 0 iff M = 0
make -s bench  # builds ./bench_{nm.c} and prints one JSON object (step times, state size)
```

Compile without `-ffast-math` and with `-ffp-contract=off` (the Makefile's default flags) to
reproduce pneumaopt's decisions bit for bit.

## Calling it from a 1 kHz loop

All units SI: time s, position m (from the chamber-A end), pressures Pa **absolute**.  The
controller period is `PN_{nm.N}_PERIOD_S` = {period_ms:g} ms: call `{nm.P}_step` every
{per} tick(s) of a 1 kHz loop, with the measurement taken at the start of the period.

```c
#include "pn_{nm.c}.h"

static pn_{nm.c}_state axis;          /* one per axis; all of the controller's memory */
static pn_command cmd;
static long tick = 0;

void on_1khz_tick(double t, double y, double pa, double pb, double ps, double y_ref{', const double *preview' if em.preview else ''})
{{
    pn_measurement m = {{ t, y, pa, pb, ps, y_ref }};
    if (tick == 0) pn_{nm.c}_init(&axis, &m);
    {'if (tick % ' + str(per) + ' == 0) ' if per > 1 else ''}{{
        int st = pn_{nm.c}_step(&axis, &m, {'preview' if em.preview else 'NULL'}, &cmd);
        if (st < 0) {{ /* PN_ERR_ARG / PN_ERR_INPUT: every valve is closed in cmd */ }}
        /* cmd.valve[i][q] (q = 0..3 for v1..v4) is the command of sub-interval i of cmd.n_sub
         * equal parts of the period: apply row i at t + i * PN_{nm.N}_PERIOD_S / cmd.n_sub */
    }}
    tick++;
}}
```

{preview}

Valves: v1 supply→A, v2 A→exhaust, v3 supply→B, v4 B→exhaust; 1 = energise.  Check
`pn_{nm.c}_selftest() == 0` once at start-up on the target.

## Status codes

| macro | value | meaning |
|---|---|---|
{statuses}
| `PN_ERR_ARG` | -1 | a NULL pointer; nothing done |
| `PN_ERR_INPUT` | -2 | a non-finite measurement; every valve closed, state unchanged |

`diag` in the state: {em.diag_doc()}.
{target_note}{float_note}{fmu_note}"""


# ---- building ---------------------------------------------------------------------------------------
def _run(cmd, cwd, what: str):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SolverError(f"{what} failed: {' '.join(map(str, cmd))}: {(proc.stderr or proc.stdout).strip()[:800]}")
    return proc


def need_compiler() -> str:
    cc = compiler()
    if cc is None:
        raise SolverError("no C compiler found (set CC, or install cc/gcc): the export compiles and checks its bundle.")
    return cc


def _lib_key(folder: Path, c_name: str, cc: str, flags) -> str:
    src = (folder / f"pn_{c_name}.c").read_text()
    hdr = (folder / f"pn_{c_name}.h").read_text()
    return sha256_text("\n".join([src, hdr, cc, " ".join(flags)]))[:24]


def shared_library(folder: Path, c_name: str, obj: Path | None = None) -> Path:
    """The bundle's unit compiled as a shared library for ctypes (cached by content); ``obj``: the
    unit already compiled (position-independent) with the same flags, to be linked only."""
    cc = need_compiler()
    flags = [*CFLAGS, "-Werror", "-fPIC"]
    lib = cache_dir() / "bundles" / f"pn_{c_name}_{_lib_key(folder, c_name, cc, flags)}.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        if obj is None:
            for f in (f"pn_{c_name}.c", f"pn_{c_name}.h"):
                shutil.copy(folder / f, Path(tmp) / f)
            _run([cc, *flags, "-c", f"pn_{c_name}.c", "-o", "unit.o"], tmp, "compiling the bundle")
            obj = Path(tmp) / "unit.o"
        _run([cc, "-shared", str(obj), "-o", "lib.so", "-lm"], tmp, "linking the bundle")
        os.replace(Path(tmp) / "lib.so", lib)
    return lib


def build_and_test(folder: Path, c_name: str) -> dict:
    """Compile the unit (warnings are errors) and test_<name>, run it; also links the unit's shared
    library for the loop from the same object.  Returns the test's summary."""
    cc = need_compiler()
    obj = folder / f"pn_{c_name}.o"
    _run([cc, *CFLAGS, "-Werror", "-fPIC", "-c", f"pn_{c_name}.c", "-o", obj.name], folder, "compiling the bundle")
    exe = folder / f"test_{c_name}"
    _run([cc, *CFLAGS, "-Werror", "-o", str(exe), f"test_{c_name}.c", obj.name, "-lm"], folder,
         "compiling the test program")
    shared_library(folder, c_name, obj)
    obj.unlink()
    proc = subprocess.run([str(exe)], cwd=folder, capture_output=True, text=True)
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    m = re.fullmatch(r"(\d+) passed, (\d+) failed", last)
    return {"passed": int(m.group(1)) if m else 0, "failed": int(m.group(2)) if m else -1, "exit": proc.returncode,
            "output": proc.stdout[-2000:]}


# ---- the export -------------------------------------------------------------------------------------
EXPORT_STATUS = StatusTable("export", {
    "ok": (True, "the bundle was written and its golden-vector test built and passed on this machine"),
    "untested": (True, "the bundle was written; its test program was not built or run here"),
})


@dataclasses.dataclass
class ExportResult(Result):
    """What :func:`export_bundle` wrote (the common result convention of :mod:`pneumaopt.results`).

    A bundle whose test fails is never a result: :func:`export_bundle` raises :class:`SolverError`.
    """

    STATUS = EXPORT_STATUS

    folder: Path
    name: str
    files: list
    manifest: dict
    test: dict
    seconds: float

    @property
    def status(self) -> str:
        return "ok" if self.test.get("exit") == 0 else "untested"

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        if self.status == "ok":
            return (f"exported {self.name} to {self.folder}; its test passed "
                    f"({self.test['passed']} passed, {self.test['failed']} failed)")
        return f"exported {self.name} to {self.folder}; its test was not run"

    def to_dict(self) -> dict:
        return {**self.result_fields(), **self.summary()}

    def summary(self) -> dict:
        return {"folder": str(self.folder), "controller": self.manifest["controller"]["name"],
                "precision": self.manifest["precision"], "files": [str(f) for f in self.files],
                "golden": self.manifest["golden"], "test": {k: v for k, v in self.test.items() if k != "output"},
                "float_vs_double": self.manifest.get("float_vs_double"), "seconds": self.seconds,
                "state_bytes": self.manifest.get("state_bytes"),
                "targets": {k: {kk: vv for kk, vv in v.items() if kk != "stack"} if isinstance(v, dict) else v
                            for k, v in (self.manifest.get("targets") or {}).items()}}

    def format(self) -> str:
        """The text the command line prints."""
        s = self.summary()
        lines = [f"exported {s['controller']} ({s['precision']}) to {s['folder']} in {s['seconds']:.1f} s",
                 f"  golden run             {s['golden']['steps']} steps of {s['golden']['scenario']}",
                 f"  test_{self.name:<17} {s['test']['passed']} passed, {s['test']['failed']} failed"]
        for key, r in (s.get("targets") or {}).items():
            if isinstance(r, dict) and "text" in r:
                lines.append(f"  {key:<22} text {r['text']} B, data {r['data']} B, bss {r['bss']} B, worst-case "
                             f"stack of step {r['stack_step_bytes']} B")
            elif isinstance(r, dict) and ("skipped" in r or "error" in r):
                lines.append(f"  {key:<22} {r.get('skipped') or r.get('error')}")
        if s.get("float_vs_double"):
            lines.append(f"  float vs double        {s['float_vs_double']['summary']}")
        lines.append("  files                  " + ", ".join(f.split("/")[-1] for f in s["files"]))
        return "\n".join(lines)


def _prov_lines(manifest: dict) -> list[str]:
    c, p = manifest["controller"], manifest["plant"]
    lines = [f"pneumaopt {manifest['pneumaopt']} (git {manifest['git_commit'] or 'unknown'}), CasADi "
             f"{manifest['casadi']}, exported {manifest['date']}",
             f"controller {c['name']} from {c['source']} (config sha256 {c['config_sha256']})",
             f"settings {json.dumps(c['settings'], sort_keys=True)}",
             f"plant {p['spec']} (model {p['model']}, parameters sha256 {p['parameters_sha256']})",
             f"golden run: scenario {manifest['golden']['scenario']}, {manifest['golden']['steps']} steps"]
    tuned = c.get("provenance") or {}
    if tuned:
        keep = {k: tuned[k] for k in ("source", "job_sha256", "plant_sha256", "backend", "seed", "date", "objective")
                if k in tuned}
        lines.append(f"tuning provenance {json.dumps(keep, sort_keys=True, default=str)}")
    return lines


def _info(manifest: dict) -> str:
    text = "; ".join(_prov_lines(manifest)) + f"; precision {manifest['precision']}"
    return text[:3800]


def _git_commit() -> str:
    """The commit of the checkout the package runs from ("" if none), "-dirty" with uncommitted changes."""
    root = Path(__file__).resolve().parent.parent.parent
    try:
        p = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if p.returncode != 0:
            return ""
        d = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                           text=True, timeout=10)
        return p.stdout.strip() + ("-dirty" if d.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def export_bundle(controller, plant, out, *, scenario: str | None = None, precision: str = "double",
                  fmu: bool = False, duration: float | None = None, check: bool = True,
                  targets: bool = True) -> ExportResult:
    """Export ``controller`` (name, config TOML or :class:`ControllerConfig`) for ``plant`` into folder
    ``out`` (see the module doc).  ``duration`` shortens the golden run; ``check`` compiles and runs
    the test program (a failure is a :class:`SolverError`); ``targets`` adds the size and
    worst-case stack on a Cortex-M4F and on the host (:mod:`.target`)."""
    t_start = time.perf_counter()
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {precision!r}: expected 'double' or 'float'." + suggest(str(precision), PRECISIONS))
    config = controller if isinstance(controller, ControllerConfig) else load_controller(controller)
    cls = emitter_class(config.name)
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise DataError(f"export folder '{folder}' is a file, not a folder. Give --out a folder path (it is created "
                        f"if missing).")
    params = load_plant(plant)
    em = cls(params, config.settings, precision)
    if em.n_sub > 200:
        raise ConfigError(f"controller {config.name}: a period of {em.period:g} s splits into {em.n_sub} parts of "
                          f"0.1 ms, more than PN_MAX_SUB = 200 (20 ms). Export with period <= 0.02 s.")
    scenario = scenario or DEFAULT_SCENARIO.get(params.MODEL, "multistep")
    golden = record_golden(em, config, params, scenario, duration)
    folder = check_out_dir(folder)
    nm = Names(config.name, precision)
    cfg_text = Path(config.source).read_text(encoding="utf-8") if config.source and Path(config.source).is_file() \
        else config.to_toml()
    manifest: dict[str, Any] = {
        "format": "pneumaopt-c-bundle", "format_version": 1, "name": nm.c, "precision": precision,
        "pneumaopt": __version__, "casadi": ca.__version__, "git_commit": _git_commit(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "controller": {"name": config.name, "settings": config.settings.to_dict(),
                       "source": config.source or config.name, "config_sha256": sha256_text(cfg_text),
                       "provenance": config.provenance},
        "plant": {"spec": str(plant) if not hasattr(plant, "MODEL") else plant.MODEL, "model": params.MODEL,
                  "parameters": params.to_dict(), "parameters_sha256": sha256_text(params.to_toml())},
        "period": em.period, "n_sub": em.n_sub, "preview": em.preview, "mode_output": em.mode_output,
        "statuses": list(em.statuses),
        "golden": {"scenario": golden.scenario, "steps": golden.n, "duration": golden.duration,
                   "metrics": golden.metrics},
    }
    files = []

    def put(name, text):
        files.append(write_atomic(folder / name, text))

    prov = _prov_lines(manifest)
    put(f"pn_{nm.c}.h", header_text(em, nm, prov))
    put(f"pn_{nm.c}.c", unit_text(em, nm, prov, _info(manifest), golden))
    if precision == "float":
        from .loop import replay
        lib = shared_library(folder, nm.c)
        cmd, status, diag = replay(lib, nm.c, golden, em.n_sub)
        report = float_report(em, golden, cmd, status, diag)
        manifest["float_vs_double"] = report
        golden_f = golden.with_outputs(cmd, status)
        put(f"pn_{nm.c}.c", unit_text(em, nm, prov, _info(manifest), golden_f))
        golden_written = golden_f
    else:
        golden_written = golden
    put(f"golden_{nm.c}.h", golden_header(golden_written, nm, em.n_sub))
    put(f"test_{nm.c}.c", test_text(nm))
    put(f"bench_{nm.c}.c", bench_text(nm))
    put("Makefile", makefile_text(nm))
    test = {"passed": 0, "failed": 0, "exit": None, "output": "not run"}
    if check:
        test = build_and_test(folder, nm.c)
        if test["exit"] != 0 or test["failed"] != 0:
            raise SolverError(f"the exported bundle's test failed in {folder}: {test['output'].strip().splitlines()[-1:]}")
        manifest["state_bytes"] = _state_size(folder, nm.c)
    if targets:
        from .target import target_report
        manifest["targets"] = target_report(folder, nm.c, em.recursion())
    if fmu:
        from .fmu import write_fmu
        files.append(write_fmu(folder, nm, em, manifest))
        manifest["fmu"] = files[-1].name
    put("README.md", readme_text(em, nm, manifest))
    put("bundle.json", json.dumps(manifest, indent=2, sort_keys=True, default=_jsonable) + "\n")
    return ExportResult(folder, nm.c, files, manifest, test, time.perf_counter() - t_start)


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _state_size(folder: Path, c_name: str) -> int:
    import ctypes
    lib = ctypes.CDLL(str(shared_library(folder, c_name)))
    fn = getattr(lib, f"pn_{c_name}_state_size")
    fn.restype = ctypes.c_size_t
    return int(fn())


def classify_difference(d_double, d_float) -> str:
    """Why one float decision differs: the decision variables of both precisions compared."""
    if not d_double or not d_float:
        return "the decision variable is not available on the Python side"
    a, b = float(d_double[0]), float(d_float[0])
    rel = abs(a - b) / max(abs(a), abs(b), 1e-300)
    if rel <= 1e-4:
        return (f"near a threshold: the decision variable is {a:.9g} in double and {b:.9g} in float (relative "
                f"difference {rel:.1e}, float rounding), on opposite sides of its threshold or tie")
    return (f"the decision variable is {a:.6g} in double and {b:.6g} in float (relative difference {rel:.2g}): "
            f"more than rounding, so the two controllers' states had already parted (an earlier differing "
            f"decision changes the velocity estimate, the integral, the mode history or the carried PWM "
            f"remainder) or a branch of the model amplified the rounding")


def float_report(em, golden: Golden, cmd, status, diag) -> dict:
    """How the float unit's decisions on the golden measurements differ from the double ones, and why."""
    differ = [i for i in range(golden.n) if status[i] != golden.status[i] or not np.array_equal(cmd[i], golden.cmd[i])]
    first = []
    for i in differ[:5]:
        d_py = golden.diag[i] if i < len(golden.diag) else ()
        d_f = [float(v) for v in diag[i][:max(1, len(d_py))]]
        first.append({"step": i, "t": float(golden.meas[i, 0]), "double_status": int(golden.status[i]),
                      "float_status": int(status[i]), "double_diag": [float(v) for v in d_py], "float_diag": d_f,
                      "why": classify_difference(d_py, d_f)})
    if not differ:
        why = ("no decision differs: on this run every decision variable stays farther from its threshold than "
               "float rounding moves it (positions are differenced in double, from the double measurement)")
    else:
        why = (f"the first differing step is {differ[0]} (t = {golden.meas[differ[0], 0]:.3f} s; {em.diag_doc()}): "
               f"{first[0]['why']}")
    summary = (f"On the golden run's measurements ({golden.n} steps, scenario {golden.scenario}) the float unit "
               f"takes {len(differ)} decision(s) different from double ({100.0 * len(differ) / max(golden.n, 1):.2f} %). "
               f"Why: {why}.")
    return {"steps": golden.n, "differ": len(differ), "differing_steps": differ[:50], "first": first,
            "summary": summary}
