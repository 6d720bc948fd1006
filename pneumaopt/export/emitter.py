"""What every controller's C emitter provides, and the pieces they share.

An emitter turns one controller (its plant parameters and settings) into the controller-specific
parts of a bundle: the constants (written exactly, with unit and source), the members of the state
struct, the bodies of ``init`` and ``step``, the CasADi functions to inline, and the reference
preview the C step expects — computed in Python exactly as the Python controller samples its
reference, so that the bundle in the loop sees the same numbers.

C conventions of the emitted text: ``$P`` is the bundle prefix (``pn_smc3``), ``$R`` the real type
of the bundle (``double`` or ``float``), ``PN_C(x)`` a literal in that precision, ``S`` the state
struct type.  ``step`` bodies see ``s`` (state), ``m`` (measurement), ``preview`` (may be NULL) and
``out``; they fill ``out->n_sub`` and ``out->valve`` and return a status code.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from .cgen import lit


@dataclasses.dataclass(frozen=True)
class Const:
    """One constant of the unit: C name, value, unit, source; ``kind`` real (bundle precision),
    double (always double) or int."""

    name: str
    value: float
    unit: str
    source: str
    kind: str = "real"

    def c(self, precision: str) -> str:
        if self.kind == "int":
            return f"static const int32_t {self.name} = {int(self.value)};"
        if self.kind == "double":
            return f"static const double {self.name} = {lit(self.value, 'double')};"
        return f"static const $R {self.name} = {lit(self.value, precision)};"


@dataclasses.dataclass(frozen=True)
class Table:
    """A constant array (e.g. the plant parameter vector): name, values, per-entry comments."""

    name: str
    values: Sequence[float]
    notes: Sequence[str]
    kind: str = "real"

    def c(self, precision: str) -> str:
        ctype = "$R" if self.kind == "real" else "double"
        prec = precision if self.kind == "real" else "double"
        rows = [f"    {lit(v, prec)}, /* [{i}] {note} */" for i, (v, note) in enumerate(zip(self.values, self.notes))]
        return f"static const {ctype} {self.name}[{len(self.values)}] = {{\n" + "\n".join(rows) + "\n};"


def plant_table(params, name: str = "K_P", kind: str = "real") -> Table:
    """The plant parameter vector (the CasADi functions' ``p``), one commented entry per key."""
    cls = type(params)
    notes = []
    for k in cls.keys():
        meta = cls.meta(k)
        notes.append(f"{k} [{meta.get('unit', '')}] {meta.get('source', '')}".replace("*/", "* /"))
    return Table(name, params.to_vector().tolist(), notes, kind)


def setting_const(settings, key: str, cname: str, value=None) -> Const:
    """A setting as a constant, commented with its unit and source."""
    meta = type(settings).meta(key)
    v = getattr(settings, key) if value is None else value
    return Const(cname, v, meta.get("unit", ""), f"setting '{key}' ({meta.get('source', '')})")


def param_const(params, key: str, cname: str) -> Const:
    meta = type(params).meta(key)
    return Const(cname, getattr(params, key), meta.get("unit", ""), f"plant parameter '{key}' ({meta.get('source', '')})")


class Emitter:
    """Base of the controller emitters (see the module doc)."""

    controller: str = ""
    #: number of reference values ``step`` takes (0: none)
    preview: int = 0
    preview_doc: str = ""
    #: the status texts this controller reports
    statuses: tuple[str, ...] = ("ok",)
    #: True when the command is one mode a period (n_sub 1)
    mode_output: bool = False
    #: True when code_c() inlines the CasADi functions itself (the MPCs: before the search text)
    generates_own: bool = False

    def __init__(self, params, settings, precision: str = "double"):
        self.params, self.settings, self.precision = params, settings, precision

    @property
    def period(self) -> float:
        return float(self.settings.period)

    @property
    def n_sub(self) -> int:
        return 1

    def casadi_functions(self) -> list:
        """CasADi SX functions the C calls (inlined, static)."""
        return []

    def consts(self) -> list:
        """:class:`Const` / :class:`Table` entries."""
        return []

    def state_c(self) -> str:
        """Members of the state struct (after ``double diag[4]``)."""
        return ""

    def code_c(self) -> str:
        """Static helper code placed before init/step."""
        return ""

    def init_c(self) -> str:
        raise NotImplementedError

    def step_c(self) -> str:
        raise NotImplementedError

    def diag_doc(self) -> str:
        """What ``diag[0..3]`` hold after a step."""
        return "unused"

    def preview_source(self, reference, t0: float) -> Callable[[float, float], "np.ndarray | None"]:
        """``f(t, y_ref)`` giving the preview array for the step at ``t`` (None: no preview)."""
        return lambda t, y_ref: None

    def python_diag(self, controller) -> tuple:
        """The Python controller's counterpart of ``diag`` after a step (for float reports)."""
        return ()

    def recursion(self) -> dict:
        """Depth bounds of the unit's recursive functions (for the worst-case stack)."""
        return {}


def _mode_patterns() -> str:
    from ..valves import MODE_VALVES
    rows = ["{0, 0, 0, 0}"] + ["{%d, %d, %d, %d}" % MODE_VALVES[m] for m in range(1, 8)]
    return f"static const uint8_t K_MODE_VALVES[8][4] = {{{', '.join(rows)}}};"


#: valves of the modes 1..7 (pneumaopt.valves.MODE_VALVES; row 0 unused)
MODE_PATTERNS = _mode_patterns()


def mode_preview_source(period: float, n: int, reference, t0: float):
    """The preview of :class:`~pneumaopt.controllers.predictor.ModeMPC`: y_d at the next ``n`` sample
    times, sampled from ``reference`` in the same chunks the controller samples it."""
    if reference is None:
        return lambda t, y_ref: None
    ts = period
    k0 = int(round(t0 / ts))
    st = {"span": (k0, k0 + 65536), "cache": np.asarray(reference(ts * np.arange(k0, k0 + 65536)), dtype=float)}

    def preview(t, y_ref):
        k = int(round(t / ts))
        lo, hi = st["span"]
        if k + 1 < lo or k + n + 1 > hi:
            lo, hi = k + 1, k + 1 + max(4 * n, 65536)
            st["cache"] = np.asarray(reference(ts * np.arange(lo, hi)), dtype=float)
            st["span"] = (lo, hi)
        return st["cache"][k + 1 - lo: k + 1 - lo + n]
    return preview
