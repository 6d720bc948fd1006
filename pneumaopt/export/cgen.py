"""C text for the exported bundles: exact literals, the CasADi-generated pieces made internal, the
shared header block and the golden-vector tables.

Literals
--------
A double is written with 17 significant digits (``%.17g`` reads back to the same double); a float
bundle writes the float32 rounding of the value with 9 significant digits and an ``f`` suffix
(``%.9g`` reads back to the same float).  Both are exact for the value the bundle computes with.

CasADi pieces
-------------
:func:`inline_casadi` takes the C that :func:`pneumaopt.native.generate_source` writes for a
group of SX functions — the very text the fast path compiles — and keeps only the arithmetic: the
helper functions (``casadi_sq``, ``casadi_fmax``, ...) and the function bodies become ``static``,
the entry points keep their names and calling convention but become ``static`` too, and the
exported bookkeeping (sparsity patterns, names, work sizes, reference counting) is dropped.  Nothing
of it is linked from outside the translation unit.  For a float bundle the same text is rewritten
to single precision: ``casadi_real`` is ``float``, literals get an ``f`` suffix (a literal whose
magnitude is below ``FLT_MIN``, such as the ``1e-300`` guard under a square root, becomes
``FLT_MIN``: it keeps its role of a positive lower bound) and the libm calls their ``f`` variants.
"""
from __future__ import annotations

import math
import re
import struct
from typing import Iterable, Sequence

from ..errors import ConfigError, ModelError
from ..native import generate_source

#: the shared block of every bundle's header (one include guard: two bundles link into one program)
COMMON_HEADER = """\
#ifndef PN_COMMON_H
#define PN_COMMON_H
/* Shared by every pneumaopt controller bundle (format 1): the measurement, the command and the
 * status codes.  All quantities SI: s, m, Pa absolute. */
#include <stdint.h>
#include <stddef.h>

#define PN_COMMON_FORMAT 1
/* sub-intervals a command can split its period into: a 20 ms period in 0.1 ms parts */
#define PN_MAX_SUB 200

typedef struct {
    double t;     /* time of the sample [s] */
    double y;     /* measured position from the chamber-A end [m] */
    double pa;    /* measured chamber A pressure [Pa abs] */
    double pb;    /* measured chamber B pressure [Pa abs] */
    double ps;    /* measured supply pressure [Pa abs] */
    double y_ref; /* reference position at t [m] */
} pn_measurement;

typedef struct {
    int32_t n_sub;                 /* equal sub-intervals of the period (1 for mode controllers) */
    uint8_t valve[PN_MAX_SUB][4];  /* valve[i][q]: command of valve q+1 (v1..v4) in sub-interval i, 0/1 */
    int32_t status;                /* PN_OK or one of the codes below */
} pn_command;

/* status codes (step's return value and pn_command.status) */
#define PN_OK           0  /* normal decision */
#define PN_FALLBACK     1  /* MPC: no sequence met the Lyapunov constraint; best unconstrained one */
#define PN_HOLD         2  /* MPC: the previous mode is held (zero-order hold of the valve delays) */
#define PN_STOP_BAND    3  /* |e| inside the error band: every valve closed */
#define PN_STOP         4  /* DS: zero pressure request: every valve closed */
#define PN_MIN_PULSE    5  /* DS: differential time raised to its minimum */
#define PN_BELOW_MIN    6  /* DS: request below half the minimum increment: every valve closed */
#define PN_SATURATED    7  /* DS/PWM: output cut to its largest value */
#define PN_SHORT_PULSE  8  /* PWM: pulse too short to open the valves fully */
#define PN_BUDGET       9  /* MPC: the node budget cut the search short; best sequence found */
#define PN_PWM         10  /* MBC7: the period is split between two modes (PWM) */
#define PN_ERR_ARG     -1  /* a NULL pointer was passed; nothing was done */
#define PN_ERR_INPUT   -2  /* a non-finite measurement; every valve closed, state unchanged */
#endif /* PN_COMMON_H */
"""

#: Python status texts -> the codes above
STATUS_CODES = {"budget": 9, "ok": 0, "fallback": 1, "hold": 2, "stop-band": 3, "stop": 4, "min-pulse": 5, "below-min": 6,
                "saturated": 7, "short-pulse": 8, "pwm": 10}
STATUS_NAMES = {v: k for k, v in STATUS_CODES.items()}
#: what each status means (the bundle README's table)
STATUS_MEANING = {m.group(1).lower().replace("_", "-"): m.group(2).strip()
                  for m in re.finditer(r"#define PN_(\w+)[ \t]+-?\d+[ \t]+/\* (.*?) \*/", COMMON_HEADER)}

FLT_MIN = 1.1754943508222875e-38


def f32(value: float) -> float:
    """``value`` rounded to float32."""
    return struct.unpack("f", struct.pack("f", float(value)))[0]


def lit(value: float, precision: str = "double") -> str:
    """An exact C literal of ``value`` in the bundle's precision (see the module doc)."""
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"non-finite constant {value!r} cannot be exported as C: every setting and plant "
                          f"parameter of an exported controller must be a finite number; set it to one")
    if precision == "float":
        text = f"{f32(value):.9g}"
        suffix = "f"
    else:
        text = f"{value:.17g}"
        suffix = ""
    if not re.search(r"[.eE]", text):
        text += ".0"
    return text + suffix


def dlit(value: float) -> str:
    """An exact double literal (hex float: short and exact), for the golden tables."""
    value = float(value)
    if value == 0.0:
        return "-0.0" if math.copysign(1.0, value) < 0 else "0.0"
    return value.hex()


def _block(src: str, start: int) -> str:
    """The text from ``start`` to the brace that closes the first ``{`` after it."""
    i = src.index("{", start)
    depth = 0
    for j in range(i, len(src)):
        c = src[j]
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
            if depth == 0:
                return src[start:j + 1]
    raise ModelError("unbalanced braces in the generated C: the code generator produced a unit that cannot be "
                     "split into functions; report this with the controller and plant that were exported")


_SIG = r"\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, casadi_real\* w, int mem\)"
_LIBM = ("sqrt", "exp", "log", "pow", "fabs", "fmax", "fmin", "floor", "ceil", "sin", "cos", "tan", "tanh",
         "atan", "atan2", "asin", "acos", "sinh", "cosh", "erf", "fmod", "copysign", "log1p", "expm1", "hypot",
         "cbrt", "round", "trunc")


def _to_float(code: str) -> str:
    def number(m):
        v = float(m.group(1))
        if v != 0.0 and abs(v) < FLT_MIN:
            return "1.17549435e-38f"
        return m.group(1) + "f"
    code = re.sub(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?)(?![\w.])", number, code)
    return re.sub(r"\b(" + "|".join(_LIBM) + r")\(", r"\1f(", code)


def inline_casadi(functions: Sequence, tag: str, precision: str = "double", *, rename: dict | None = None) -> str:
    """The arithmetic of ``functions`` as internal (static) C; entry points keep the CasADi calling
    convention ``int NAME(const pn_gen_real **arg, pn_gen_real **res, casadi_int *iw, pn_gen_real *w,
    int mem)`` under their own names, or ``rename[NAME]``.  ``pn_gen_real`` (the bundle's real type)
    and ``casadi_int`` must be defined before the text."""
    src = generate_source(list(functions), tag)
    rename = rename or {}
    parts = []
    for m in re.finditer(r"^casadi_real (casadi_\w+)\(", src, re.M):
        parts.append("static " + _block(src, m.start()))
    for m in re.finditer(r"^(/\* [^\n]*\*/\n)?static int (casadi_f\d+)" + _SIG + r" \{\n", src, re.M):
        body = _block(src, m.start())
        head = m.group(0)
        body = head + "  (void)iw; (void)w; (void)mem;\n" + body[len(head):]
        parts.append(body)
    found = []
    for m in re.finditer(r"^CASADI_SYMBOL_EXPORT int (\w+)" + _SIG + r"\{\n  return (casadi_f\d+)\(arg, res, iw, w, mem\);\n\}",
                         src, re.M):
        name = rename.get(m.group(1), m.group(1))
        found.append(m.group(1))
        parts.append(f"static int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, "
                     f"int mem) {{\n  return {m.group(2)}(arg, res, iw, w, mem);\n}}")
    missing = [f.name() for f in functions if f.name() not in found]
    if missing:
        raise RuntimeError(f"generated C of {tag}: entry points {missing} not recognised (CasADi's code layout changed)")
    code = "\n\n".join(parts).replace("casadi_real", "pn_gen_real") + "\n"
    return _to_float(code) if precision == "float" else code


def c_array(ctype: str, name: str, values: Iterable, fmt, per_line: int = 8, dims: str = "", row: int = 0) -> str:
    """``static const ctype name[dims] = {...};`` with ``fmt(value)`` per entry; ``row`` > 0 groups
    the entries in braced rows of that length (a 2-D array)."""
    vals = [fmt(v) for v in values]
    if not vals:
        vals = [fmt(0)] * max(row, 1)
    size = dims or f"[{len(vals)}]"
    if row:
        lines = ["{" + ", ".join(vals[i:i + row]) + "}" for i in range(0, len(vals), row)]
    else:
        lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
    return f"static const {ctype} {name}{size} = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def c_string(text: str) -> str:
    """``text`` as C string literal pieces (each below C99's 509-character minimum limit)."""
    esc = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    pieces = [esc[i:i + 200] for i in range(0, len(esc), 200)] or [""]
    # do not split an escape sequence
    out, carry = [], ""
    for p in pieces:
        p = carry + p
        carry = ""
        n = len(p) - len(p.rstrip("\\"))
        if n % 2:
            carry, p = "\\", p[:-1]
        out.append(f'"{p}"')
    if carry:
        out.append('"\\\\"')
    return "\n    ".join(out)


def comment(text: str) -> str:
    """``text`` safe inside a C block comment."""
    return text.replace("*/", "* /")
