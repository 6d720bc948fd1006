"""CSV logs of one run each: the :class:`Log` data object, a strict reader and a lossless writer.

The format (docs/design.md §4)
----------------------
One run per file, UTF-8 text (a UTF-8 byte-order mark is accepted), a header row, fields separated by
``,``, ``.`` as the decimal separator, SI units.  Lines whose first non-blank character is ``#`` are
comments; a comment of the form ``# key: value`` is metadata (``meta``; the key is the text before the
first ``:``, both sides stripped, a repeated key keeps its last value; comments without ``:`` are free
text and are not kept).  Blank lines are skipped.  The first line that is neither a comment nor blank
is the header.  Column names are case-sensitive; blanks around names and cells are ignored.

========  ===================================================================  =================
column    meaning                                                              required
========  ===================================================================  =================
``t``     time [s], strictly increasing, uniform (jitter ≤ 1 % of the period)  yes
``mode``  commanded mode 1/2/3 (see :data:`MODE_VALVES`)                       ``mode`` or all
``v1..4`` valve commands 0/1 (v1 supply→A, v2 A→exhaust, v3 supply→B,          of ``v1..v4``
          v4 B→exhaust)
``y``     measured position [m], from the chamber-A end, ``0 ≤ y ≤ L``         by default
``pa``    chamber A pressure [Pa abs]                                          for valve fits
``pb``    chamber B pressure [Pa abs]                                          for valve fits
``ps``    supply pressure [Pa abs]                                             no
``y_ref`` reference position [m]                                               no
``v``     velocity [m/s] (simulated logs)                                      no
========  ===================================================================  =================

Any other column is an *extra*: it must be numeric and finite like every other column, it is kept in
:attr:`Log.extra` and written back, and nothing in pneumaopt interprets it.

Row semantics: the measurements of a row are taken at the row's ``t``, before its command acts; the
command of a row is applied from its ``t`` to the next row's ``t``.

Decisions
---------
- A log needs **at least 2 data rows** so that its sampling period is defined.
- Mode cells and valve cells may be written ``2`` or ``2.0``; any value that is not an integer is an
  error.  When a file has both ``mode`` and ``v1..v4``, they must agree on every row.
- Every rule violation raises :class:`~pneumaopt.errors.LogError` for the *first* offending row, with
  the file, the 1-based line number in the file (comments, blank lines and the header count), the
  column, the cell text, the rule and the fix.  Nothing is ever repaired, resampled or interpolated.
- :func:`valves_to_modes` returns ``None`` when any row's valve pattern is not one of the three modes
  (e.g. a PWM or differential-switching log); the valve-level representation is always available.
- A :class:`Log` validates itself on construction with the same rules (except the stroke bound, which
  needs the plant: pass ``stroke=`` to :func:`read_log` or :meth:`Log.from_columns`), so every ``Log``
  can be written and read back.  Its arrays are read-only; equality (``==``) is bitwise on the data,
  ``meta`` and ``extra`` and ignores ``path``.
- :func:`write_log` writes floats with ``repr`` (the shortest text that reads back to the same
  double), so a written log reads back bit-identical.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from . import atomic
from .errors import DataError, LogError
from .valves import MODE_VALVES, modes_to_valves, valves_to_modes

__all__ = ["Log", "read_log", "write_log", "format_log", "check_plausible", "guess_pressure_unit", "MODE_VALVES", "VALVE_COLUMNS", "COLUMN_ORDER",
           "modes_to_valves", "valves_to_modes"]

#: the valve command columns, in valve order
VALVE_COLUMNS: tuple[str, ...] = ("v1", "v2", "v3", "v4")
#: float columns that a :class:`Log` holds as fields (besides ``t``)
SIGNAL_COLUMNS: tuple[str, ...] = ("y", "v", "pa", "pb", "ps", "y_ref")
#: the columns pneumaopt knows, in the order :func:`write_log` writes them (extras follow)
COLUMN_ORDER: tuple[str, ...] = ("t", "mode") + VALVE_COLUMNS + SIGNAL_COLUMNS
#: columns holding absolute pressures [Pa abs]
PRESSURE_COLUMNS: tuple[str, ...] = ("pa", "pb", "ps")
#: columns holding positions [m] (checked against the stroke when it is given)
POSITION_COLUMNS: tuple[str, ...] = ("y", "y_ref")
#: the fewest data rows of a log (the sampling period must be defined)
MIN_ROWS = 2
#: largest allowed deviation of a time step from the median period, as a fraction of the period
JITTER = 0.01

_FIX_SEPARATORS = "export with '.' as the decimal separator and ',' as the field separator"
_MAX_SHOWN = 80  # characters of a line shown in a message

# ------------------------------------------------------------------------------------------------
# where a value came from (for error messages)
# ------------------------------------------------------------------------------------------------
class _MemorySource:
    """Locates values of in-memory columns: no line numbers, the row index goes into the rule."""

    def __init__(self, path: str, columns: Mapping[str, np.ndarray]):
        self.path = path
        self._columns = columns

    def line(self, i: int) -> int | None:
        return None

    def row(self, i: int) -> str:
        return f" (row {i})"

    def text(self, column: str, i: int) -> str:
        value = self._columns[column][i]
        return repr(value.item() if hasattr(value, "item") else value)


class _FileSource:
    """Locates values of a parsed file: 1-based line numbers and the cells' text."""

    def __init__(self, path: str, line_numbers: np.ndarray, cells: Mapping[str, tuple[str, ...]]):
        self.path = path
        self._lines = line_numbers
        self._cells = cells

    def line(self, i: int) -> int | None:
        return int(self._lines[i])

    def row(self, i: int) -> str:
        return ""

    def text(self, column: str, i: int) -> str:
        return self._cells[column][i].strip()


# ------------------------------------------------------------------------------------------------
# the rules (shared by the reader and by Log itself)
# ------------------------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _check_values(cols: Mapping[str, np.ndarray], src) -> None:
    """Check float columns (all of the same length >= MIN_ROWS) against the rules of docs/design.md §4.

    cols : column name -> float64 array; ``t`` present, ``mode`` and/or all of ``v1..v4`` present.
    """
    names = list(cols)
    # -- finite everywhere: first offending row over all columns (leftmost column on ties)
    first = None
    for name in names:
        bad = np.flatnonzero(~np.isfinite(cols[name]))
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    if first is not None:
        i, name = first
        raise LogError(src.path, f"value is not a finite number (NaN or infinity){src.row(i)}",
                       "Logs must not contain gaps or overflowed readings: cut the run before the bad "
                       "sample or re-measure (values are never interpolated on reading).",
                       line=src.line(i), column=name, value=src.text(name, i))

    # -- time: strictly increasing, then uniform
    t = cols["t"]
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = int(bad[0]) + 1
        prev_line = src.line(i - 1)
        after = f"on line {prev_line}" if prev_line is not None else f"in row {i - 1}"
        raise LogError(src.path, f"time must strictly increase, but t = {src.text('t', i)} s follows "
                                 f"t = {src.text('t', i - 1)} s {after}{src.row(i)}",
                       "Sort the rows by time and remove repeated samples; one file holds one run "
                       "(split concatenated runs into separate files).",
                       line=src.line(i), column="t", value=src.text("t", i))
    period = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - period) > JITTER * period)
    if bad.size:
        i = int(bad[0]) + 1
        prev_line = src.line(i - 1)
        since = f"since line {prev_line}" if prev_line is not None else f"since row {i - 1}"
        raise LogError(src.path, f"time step is not uniform: dt = {_fmt(float(dt[i - 1]))} s {since}, "
                                 f"expected {_fmt(period)} s (the median period) within "
                                 f"{JITTER * 100:g} %{src.row(i)}",
                       "Log on a uniform time grid: resample the run or split it at the gap into "
                       "separate files (logs are never resampled on reading).",
                       line=src.line(i), column="t", value=src.text("t", i))

    # -- mode: integers in {1, 2, 3}
    if "mode" in cols:
        m = cols["mode"]
        bad = np.flatnonzero(m != np.round(m))
        if bad.size:
            i = int(bad[0])
            raise LogError(src.path, f"mode is not an integer{src.row(i)}",
                           "Write the mode as 1, 2 or 3 (1 = v1+v4 open, 2 = v2+v3 open, 3 = all closed); "
                           "log other valve patterns with the columns v1..v4 instead of 'mode'.",
                           line=src.line(i), column="mode", value=src.text("mode", i))
        bad = np.flatnonzero(~np.isin(m, (1.0, 2.0, 3.0)))
        if bad.size:
            i = int(bad[0])
            raise LogError(src.path, f"mode must be 1, 2 or 3{src.row(i)}",
                           "Modes are 1 = v1+v4 open (extend), 2 = v2+v3 open (retract), 3 = all closed; "
                           "log other valve patterns with the columns v1..v4 instead of 'mode'.",
                           line=src.line(i), column="mode", value=src.text("mode", i))

    # -- valves: 0 or 1
    has_valves = all(v in cols for v in VALVE_COLUMNS)
    if has_valves:
        first = None
        for name in VALVE_COLUMNS:
            bad = np.flatnonzero(~np.isin(cols[name], (0.0, 1.0)))
            if bad.size and (first is None or bad[0] < first[0]):
                first = (int(bad[0]), name)
        if first is not None:
            i, name = first
            raise LogError(src.path, f"valve command must be 0 (closed) or 1 (open){src.row(i)}",
                           "Write each valve command as 0 or 1 (not a voltage or a duty cycle).",
                           line=src.line(i), column=name, value=src.text(name, i))

    # -- mode and valves agree
    if has_valves and "mode" in cols:
        valves = np.stack([cols[v] for v in VALVE_COLUMNS], axis=1)
        expected = modes_to_valves(cols["mode"])
        bad = np.flatnonzero(np.any(valves != expected, axis=1))
        if bad.size:
            i = int(bad[0])
            mode = int(cols["mode"][i])
            got = ",".join(src.text(v, i) for v in VALVE_COLUMNS)
            want = ",".join(str(x) for x in MODE_VALVES[mode])
            raise LogError(src.path, f"'mode' and 'v1'..'v4' disagree: mode {mode} means v1..v4 = {want}, "
                                     f"the row has v1..v4 = {got}{src.row(i)}",
                           "Correct the row, or keep only one command representation (drop 'mode' if the "
                           "valves were driven individually).",
                           line=src.line(i), column="mode", value=src.text("mode", i))

    # -- pressures: absolute, so > 0
    for name in PRESSURE_COLUMNS:
        if name not in cols:
            continue
        p = cols[name]
        bad = np.flatnonzero(~(p > 0))
        if bad.size:
            i = int(bad[0])
            if p.min() < 0 or np.median(p) < 2e4:
                fix = ("This looks like gauge pressure; add the atmospheric pressure (e.g. 101325 Pa) to "
                       "every value: pressures in logs are absolute [Pa abs].")
                if np.max(np.abs(p)) < 100:
                    fix += " The values also look like bar: give pressures in Pa (1 bar = 1e5 Pa)."
            else:
                fix = ("An absolute pressure cannot be <= 0: this sample is a sensor fault or a missing "
                       "reading; cut the run before it or re-measure (logs are never repaired on reading).")
            raise LogError(src.path, f"pressure must be > 0 Pa (absolute){src.row(i)}", fix,
                           line=src.line(i), column=name, value=src.text(name, i))


def _check_positions(cols: Mapping[str, np.ndarray], src, stroke: float) -> None:
    """Check that the position columns lie in [0, stroke] [m]."""
    for name in POSITION_COLUMNS:
        if name not in cols:
            continue
        y = cols[name]
        bad = np.flatnonzero((y < 0) | (y > stroke))
        if not bad.size:
            continue
        i = int(bad[0])
        fix = (f"Positions are in m from the chamber-A end, 0 <= y <= L = {stroke:g} m; the "
               f"lin2021 paper's mid-stroke coordinate is y - L/2, so a log in that coordinate needs "
               f"L/2 = {stroke / 2:g} m added.")
        if y.min() >= 0 and y.max() > stroke and y.max() <= 1000 * stroke:
            fix += " The values may also be in mm: divide them by 1000."
        fix += " Check too that the stroke given matches this plant."
        raise LogError(src.path, f"position outside the stroke [0, {stroke:g}] m{src.row(i)}", fix,
                       line=src.line(i), column=name, value=src.text(name, i))


def _check_stroke_arg(stroke) -> float | None:
    if stroke is None:
        return None
    if isinstance(stroke, bool) or not isinstance(stroke, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(stroke)) or float(stroke) <= 0:
        raise DataError(f"stroke must be a finite number > 0 [m], got {stroke!r}. "
                        f"Pass the plant's stroke, e.g. load_plant('qi2019').stroke, or None to skip the check.")
    return float(stroke)


def _check_require_arg(require) -> tuple[str, ...]:
    if isinstance(require, str) or not all(isinstance(r, str) for r in require):
        raise DataError(f"require must be a tuple of column names, e.g. ('y', 'pa', 'pb'), got {require!r}.")
    return tuple(require)


def _check_meta(meta: Mapping[str, Any], where: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in meta.items():
        if not isinstance(key, str):
            raise DataError(f"{where}: metadata keys must be strings, got {key!r}.")
        k = key.strip()
        v = str(value).strip()
        if not k or ":" in k or "\n" in k or "\r" in k:
            raise DataError(f"{where}: metadata key {key!r} cannot be written as a '# key: value' comment; "
                            f"use a non-empty key without ':' or line breaks.")
        if "\n" in v or "\r" in v:
            raise DataError(f"{where}: metadata value of {k!r} contains a line break ({value!r}); "
                            f"metadata values are single lines.")
        out[k] = v
    return out


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


# ------------------------------------------------------------------------------------------------
# Log
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Log:
    """One run: commands and measurements on a uniform time grid (docs/design.md §4).

    t      : float ndarray (N,) — sample times [s], strictly increasing, uniform within 1 %
    valves : int8 ndarray (N, 4) — valve commands v1..v4 in {0, 1} applied from ``t[k]`` to
             ``t[k+1]`` (v1 supply→A, v2 A→exhaust, v3 supply→B, v4 B→exhaust); may be left ``None``
             when ``mode`` is given, it is then derived with :data:`MODE_VALVES`
    mode   : int64 ndarray (N,) or None — commanded mode in {1, 2, 3}; kept only if given (see
             :attr:`modes` for the modes derived from the valves)
    y      : float ndarray (N,) or None — measured position [m] from the chamber-A end
    pa     : float ndarray (N,) or None — chamber A pressure [Pa abs]
    pb     : float ndarray (N,) or None — chamber B pressure [Pa abs]
    ps     : float ndarray (N,) or None — supply pressure [Pa abs]
    y_ref  : float ndarray (N,) or None — reference position [m]
    v      : float ndarray (N,) or None — velocity [m/s] (simulated logs)
    extra  : dict str -> float ndarray (N,) — other numeric columns, kept and not interpreted
    meta   : dict str -> str — the ``# key: value`` comments
    path   : str or None — the file the log was read from

    Measurements of row k are taken at ``t[k]``, before the command of row k acts.  Construction
    validates every rule of the format except the stroke bound and raises :class:`LogError`; the
    arrays are stored as read-only copies.
    """

    t: np.ndarray
    valves: np.ndarray | None = None
    mode: np.ndarray | None = None
    y: np.ndarray | None = None
    pa: np.ndarray | None = None
    pb: np.ndarray | None = None
    ps: np.ndarray | None = None
    y_ref: np.ndarray | None = None
    v: np.ndarray | None = None
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    meta: dict[str, str] = dataclasses.field(default_factory=dict)
    path: str | None = None

    def __post_init__(self):
        where = self.path if self.path is not None else "<log>"
        path = None if self.path is None else str(self.path)
        object.__setattr__(self, "path", path)
        if self.valves is None and self.mode is None:
            raise LogError(where, "a log needs commands: neither 'valves' nor 'mode' was given",
                           "Pass valves (N x 4 commands v1..v4 in {0, 1}) or mode (N modes in {1, 2, 3}).")
        raw: dict[str, Any] = {"t": self.t}
        if self.mode is not None:
            raw["mode"] = self.mode
        if self.valves is not None:
            va = np.asarray(self.valves)
            if va.ndim != 2 or va.shape[1] != 4:
                raise LogError(where, f"valves must have shape (N, 4) for v1..v4, got shape {va.shape}",
                               "Stack the four valve commands as columns.", column="valves")
            for k, name in enumerate(VALVE_COLUMNS):
                raw[name] = va[:, k]
        for name in SIGNAL_COLUMNS:
            value = getattr(self, name)
            if value is not None:
                raw[name] = value
        if not isinstance(self.extra, Mapping):
            raise LogError(where, f"extra must be a dict of column name -> array, got {type(self.extra).__name__}",
                           "Pass extra={'name': array, ...}.", column="extra")
        for name, value in self.extra.items():
            _check_extra_name(name, where)
            raw[name] = value
        if not isinstance(self.meta, Mapping):
            raise DataError(f"{where}: meta must be a dict of str -> str, got {type(self.meta).__name__}.")
        cols = _float_columns(raw, where)
        _check_values(cols, _MemorySource(where, raw))

        object.__setattr__(self, "t", _readonly(cols["t"]))
        if self.mode is not None:
            object.__setattr__(self, "mode", _readonly(cols["mode"].astype(np.int64)))
        if self.valves is not None:
            valves = np.stack([cols[v] for v in VALVE_COLUMNS], axis=1).astype(np.int8)
        else:
            valves = modes_to_valves(cols["mode"].astype(np.int64))
        object.__setattr__(self, "valves", _readonly(valves))
        for name in SIGNAL_COLUMNS:
            if name in cols:
                object.__setattr__(self, name, _readonly(cols[name]))
        object.__setattr__(self, "extra", {k: _readonly(cols[k]) for k in self.extra})
        object.__setattr__(self, "meta", _check_meta(self.meta, where))

    # -- construction from columns --------------------------------------------------------------
    @classmethod
    def from_columns(cls, columns: Mapping[str, Any], *, meta: Mapping[str, Any] | None = None,
                     path: str | None = None, stroke: float | None = None,
                     require: Iterable[str] = ()) -> "Log":
        """Build a log from named columns, as in a file.

        columns : column name -> 1-D array_like; ``t`` [s], ``mode`` or all of ``v1..v4``, and any of
                  ``y`` [m], ``v`` [m/s], ``pa``, ``pb``, ``ps`` [Pa abs], ``y_ref`` [m]; other names
                  become extras
        meta    : metadata, str -> str (other values are converted with ``str``)
        path    : recorded as :attr:`path`
        stroke  : if given, positions must lie in [0, stroke] [m]
        require : further column names that must be present, e.g. ``("y", "pa", "pb")``
        """
        where = path if path is not None else "<columns>"
        if not isinstance(columns, Mapping):
            raise DataError(f"columns must be a mapping of column name -> array, got {type(columns).__name__}.")
        stroke = _check_stroke_arg(stroke)
        require = _check_require_arg(tuple(require))
        names = list(columns)
        _check_required(names, require, where, line=None)
        cols = _float_columns(dict(columns), where)
        if stroke is not None:
            _check_positions(cols, _MemorySource(where, cols), stroke)
        valves = np.stack([cols[v] for v in VALVE_COLUMNS], axis=1) \
            if all(v in cols for v in VALVE_COLUMNS) else None
        return cls(t=cols["t"], valves=valves, mode=cols.get("mode"),
                   extra={k: cols[k] for k in names if k not in COLUMN_ORDER},
                   meta=dict(meta or {}), path=path,
                   **{name: cols[name] for name in SIGNAL_COLUMNS if name in cols})

    # -- views ----------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of rows (samples)."""
        return int(self.t.size)

    @property
    def period(self) -> float:
        """Sampling period [s]: the median time step."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """Time spanned by the samples, ``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def has_pressures(self) -> bool:
        """True if both chamber pressures ``pa`` and ``pb`` are logged."""
        return self.pa is not None and self.pb is not None

    @property
    def modes(self) -> np.ndarray | None:
        """The modes: ``mode`` if logged, else derived from the valves (``None`` if not mode-based)."""
        if self.mode is not None:
            return self.mode
        return valves_to_modes(self.valves)

    @property
    def columns(self) -> tuple[str, ...]:
        """The column names in file order (``v1..v4`` always, ``mode`` only if logged)."""
        return tuple(self.to_columns())

    def to_columns(self) -> dict[str, np.ndarray]:
        """The columns in file order: t, mode (if any), v1..v4, y, v, pa, pb, ps, y_ref, extras."""
        out: dict[str, np.ndarray] = {"t": self.t}
        if self.mode is not None:
            out["mode"] = self.mode
        for k, name in enumerate(VALVE_COLUMNS):
            out[name] = self.valves[:, k]
        for name in SIGNAL_COLUMNS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        out.update(self.extra)
        return out

    def __eq__(self, other) -> bool:
        """Bitwise equality of all columns, ``meta`` and ``extra`` (``path`` is ignored)."""
        if not isinstance(other, Log):
            return NotImplemented
        a, b = self.to_columns(), other.to_columns()
        if list(a) != list(b) or self.meta != other.meta:
            return False
        return all(a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and a[k].tobytes() == b[k].tobytes()
                   for k in a)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (f"Log(n={self.n}, period={self.period:.6g} s, columns={list(self.columns)}, "
                f"path={self.path!r})")


def _check_extra_name(name, where: str) -> None:
    if not isinstance(name, str) or not name or name != name.strip() or any(c in name for c in ",\r\n"):
        raise LogError(where, f"extra column name {name!r} cannot be written in a CSV header",
                       "Use a non-empty name without commas, line breaks or surrounding blanks.",
                       column=str(name))
    if name in COLUMN_ORDER:
        raise LogError(where, f"extra column '{name}' has the name of a standard column",
                       f"Pass '{name}' as the Log field of that name, or rename the extra column.",
                       column=name)


def _float_columns(raw: Mapping[str, Any], where: str) -> dict[str, np.ndarray]:
    """Convert in-memory columns to 1-D float64 arrays of one common length >= MIN_ROWS."""
    cols: dict[str, np.ndarray] = {}
    for name, value in raw.items():
        try:
            arr = np.asarray(value)
            if arr.dtype.kind not in "biuf":
                raise TypeError(arr.dtype)
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            raise LogError(where, "column is not numeric", "Give a 1-D array of numbers in SI units.",
                           column=name, value=type(value).__name__) from None
        if arr.ndim != 1:
            raise LogError(where, f"column must be 1-D, got shape {arr.shape}",
                           "Give one value per sample.", column=name)
        cols[name] = arr
    n = cols["t"].size
    for name, arr in cols.items():
        if arr.size != n:
            raise LogError(where, f"column has {arr.size} values but 't' has {n}",
                           "Give every column one value per sample.", column=name)
    if n < MIN_ROWS:
        raise LogError(where, f"a log needs at least {MIN_ROWS} samples so that its sampling period is "
                              f"defined, got {n}",
                       "Log at least two samples.", column="t")
    return cols


def _check_required(names: list[str], require: tuple[str, ...], path: str, line: int | None,
                    header_looks_like_data: bool = False) -> None:
    """Check that ``t``, the commands and ``require`` are among ``names``."""
    have = ", ".join(f"'{n}'" for n in names) or "no columns"
    missing = [r for r in dict.fromkeys(("t",) + require) if r not in names and r not in ("mode",) + VALVE_COLUMNS]
    commands_ok = "mode" in names or all(v in names for v in VALVE_COLUMNS)
    explicit = [r for r in dict.fromkeys(require) if r in ("mode",) + VALVE_COLUMNS and r not in names]
    partial = [v for v in VALVE_COLUMNS if v in names]
    if commands_ok and partial and len(partial) < len(VALVE_COLUMNS) and not missing and not explicit:
        absent = [v for v in VALVE_COLUMNS if v not in names]
        raise LogError(path, f"incomplete valve columns: the file has {', '.join(repr(v) for v in partial)} "
                             f"but not {', '.join(repr(v) for v in absent)}",
                       "Give all four valve columns v1..v4 (0/1) or none of them (a 'mode' column alone "
                       "is enough for mode-based runs).", line=line, column=absent[0])
    if not missing and commands_ok and not explicit:
        return
    lead = ("The first non-comment line must be the header row, and it looks like a data row: add the "
            "header. " if header_looks_like_data else "")
    hints = []
    for m in missing + explicit:
        close = [n for n in names if n.lower() == m.lower()]
        if close:
            hints.append(f"'{close[0]}' must be written '{m}' (names are case-sensitive)")
    hint = (" " + "; ".join(hints) + ".") if hints else ""
    if missing or explicit:
        miss = missing + explicit
        listed = ", ".join(f"'{m}'" for m in miss)
        need = ""
        if any(m in PRESSURE_COLUMNS for m in miss):
            need = " Chamber pressures 'pa', 'pb' [Pa abs] are needed for valve fits."
        raise LogError(path, f"missing required column{'s' if len(miss) > 1 else ''} {listed} "
                             f"(the file has {have})",
                       f"{lead}Add the column{'s' if len(miss) > 1 else ''} to the header and every row.{need}"
                       f"{hint}", line=line, column=miss[0])
    found = [v for v in VALVE_COLUMNS if v in names]
    absent = [v for v in VALVE_COLUMNS if v not in names]
    got = f" (found only {', '.join(repr(v) for v in found)})" if found else ""
    for cand in ("mode",) + VALVE_COLUMNS:
        close = [n for n in names if n.lower() == cand.lower() and n != cand]
        if close:
            hint += f" '{close[0]}' must be written '{cand}' (names are case-sensitive)."
    raise LogError(path, f"missing the command columns: need 'mode' or all of 'v1', 'v2', 'v3', 'v4'{got} "
                         f"(the file has {have})",
                   f"{lead}Add a 'mode' column (1/2/3) or the valve columns "
                   f"{', '.join(repr(v) for v in absent)} (0/1).{hint}",
                   line=line, column="mode" if not found else absent[0])


# ------------------------------------------------------------------------------------------------
# reading
# ------------------------------------------------------------------------------------------------
_DECIMAL_COMMA = re.compile(r"\d,\d")
_QUOTED_DECIMAL_COMMA = re.compile(r'"[^",]*\d,\d[^",]*"')


def _shown(line: str) -> str:
    line = line.strip()
    return line if len(line) <= _MAX_SHOWN else line[:_MAX_SHOWN - 3] + "..."


def _read_text(path: Path, where: str) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LogError(where, "file not found",
                       f"Check the path (relative paths start at {str(Path.cwd())!r}).") from None
    except IsADirectoryError:
        raise LogError(where, "is a directory, not a file", "Give the path of a CSV log file.") from None
    except OSError as exc:
        raise LogError(where, f"file cannot be read ({exc.strerror or exc})",
                       "Check the file's permissions: you must be allowed to read it.") from None
    if data.startswith(b"PK\x03\x04"):
        raise LogError(where, "file is not UTF-8 text: it looks like a zip archive or an Excel workbook",
                       "Export the sheet as CSV (UTF-8, comma separated).", line=1)
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise LogError(where, "file is not UTF-8 text: it is UTF-16 ('Unicode text')",
                       "Save the file as UTF-8 CSV.", line=1)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise LogError(where, f"file is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start} "
                              f"cannot be decoded)",
                       "Save the file as UTF-8 (plain CSV text, not a spreadsheet, UTF-16 or Latin-1).",
                       line=line) from None
    nul = text.find("\x00")
    if nul >= 0:
        raise LogError(where, "file is not UTF-8 text: it contains NUL bytes (binary data or UTF-16)",
                       "Save the file as UTF-8 CSV text.", line=text.count("\n", 0, nul) + 1)
    return text


def _parse_meta(content: str, meta: dict[str, str]) -> None:
    body = content.lstrip()[1:]
    if ":" in body:
        key, value = body.split(":", 1)
        key = key.strip()
        if key:
            meta[key] = value.strip()


def read_log(path, *, stroke: float | None = None, require: tuple[str, ...] = ("y",)) -> Log:
    """Read and validate a CSV log (docs/design.md §4).

    path    : str or Path — the CSV file
    stroke  : float or None — the plant's stroke L [m]; if given, ``y`` and ``y_ref`` must lie in
              [0, L] (pass ``load_plant(...).stroke``)
    require : column names that must be present besides ``t`` and the commands; the default
              ``("y",)`` suits most uses, ``("y", "pa", "pb")`` valve fits, ``()`` command files

    Returns the :class:`Log`.  Raises :class:`LogError` for the first rule the file breaks, naming
    the file, the line, the column, the cell text, the rule and the fix.
    """
    try:
        return _read_log(path, stroke=stroke, require=require)
    except LogError as exc:
        hint = _import_hint(exc, stroke)
        if not hint:
            raise
        raise LogError(exc.path, exc.rule, exc.fix + hint, line=exc.line, column=exc.column,
                       value=exc.value) from None


def _read_log(path, *, stroke, require) -> Log:
    stroke = _check_stroke_arg(stroke)
    require = _check_require_arg(require)
    where = str(path)
    text = _read_text(Path(path), where)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")

    meta: dict[str, str] = {}
    header_at: int | None = None
    data_at: list[int] = []
    n_comments = 0
    for k, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s[0] == "#":
            n_comments += 1
            _parse_meta(s, meta)
        elif header_at is None:
            header_at = k
        else:
            data_at.append(k)

    # -- empty / header only / too short
    if header_at is None:
        if n_comments:
            raise LogError(where, f"file has no header row: it holds only comment or blank lines "
                                  f"({n_comments} comment line{'s' if n_comments > 1 else ''})",
                           "Write a header row (t, mode or v1..v4, y, ...) and at least 2 data rows "
                           "below the comments.")
        raise LogError(where, "file is empty",
                       "Write a header row (t, mode or v1..v4, y, ...) and at least 2 data rows.")
    header_line = header_at + 1
    header = lines[header_at]
    data_lines = [lines[k] for k in data_at]
    names = [n.strip() for n in header.split(",")]

    # -- separators and decimal commas
    if len(names) == 1:
        for sep, label in ((";", "';'"), ("\t", "tabs")):
            if sep in header:
                bad = next((k for k, d in enumerate(data_lines) if _DECIMAL_COMMA.search(d)), None)
                if bad is not None:
                    raise LogError(where, f"decimal commas found (the fields are separated by {label})",
                                   f"The log format is plain CSV: {_FIX_SEPARATORS}.",
                                   line=data_at[bad] + 1, value=_shown(data_lines[bad]))
                raise LogError(where, f"fields are separated by {label}, not ','",
                               f"The log format is plain CSV: {_FIX_SEPARATORS}.",
                               line=header_line, value=_shown(header))
    quoted = next((k for k, d in enumerate(data_lines) if '"' in d and _QUOTED_DECIMAL_COMMA.search(d)), None)
    if quoted is not None:
        raise LogError(where, "decimal commas found (quoted numbers such as \"0,5\")",
                       f"The log format is plain CSV without quotes: {_FIX_SEPARATORS}.",
                       line=data_at[quoted] + 1, value=_shown(data_lines[quoted]))

    # -- header names
    for k, name in enumerate(names):
        if not name:
            raise LogError(where, f"header field {k + 1} of {len(names)} is empty",
                           "Name every column and remove trailing or doubled commas from the header.",
                           line=header_line, value=_shown(header))
    seen: dict[str, int] = {}
    for k, name in enumerate(names):
        if name in seen:
            raise LogError(where, f"duplicated column name: '{name}' is header field {seen[name] + 1} "
                                  f"and field {k + 1}",
                           "Rename or remove one of the two columns; every column name must be unique.",
                           line=header_line, column=name, value=name)
        seen[name] = k
    looks_like_data = all(_is_number(n) for n in names)
    _check_required(names, require, where, line=header_line, header_looks_like_data=looks_like_data)

    if not data_lines:
        raise LogError(where, "no data rows after the header",
                       f"Add the samples below the header: at least {MIN_ROWS} data rows are required "
                       f"(the sampling period must be defined).", line=header_line)
    if len(data_lines) < MIN_ROWS:
        raise LogError(where, f"only 1 data row; at least {MIN_ROWS} are required so that the sampling "
                              f"period is defined",
                       f"Log at least {MIN_ROWS} samples.", line=data_at[0] + 1)

    # -- field counts
    ncol = len(names)
    counts = np.fromiter((d.count(",") for d in data_lines), dtype=np.int64, count=len(data_lines)) + 1
    wrong = np.flatnonzero(counts != ncol)
    if wrong.size:
        k = int(wrong[0])
        more = counts > ncol
        if counts[k] > ncol and more.mean() >= 0.5 and any(_DECIMAL_COMMA.search(data_lines[j])
                                                           for j in np.flatnonzero(more)[:20]):
            raise LogError(where, f"decimal commas found: {int(more.sum())} of {len(data_lines)} rows have "
                                  f"more fields than the {ncol} of the header (first: {int(counts[k])})",
                           f"{_FIX_SEPARATORS[0].upper()}{_FIX_SEPARATORS[1:]}.",
                           line=data_at[k] + 1, value=_shown(data_lines[k]))
        raise LogError(where, f"wrong number of fields: expected {ncol} as in the header (line {header_line}), "
                              f"got {int(counts[k])}",
                       "Give every row exactly one value per header column; look for a missing or extra "
                       "comma.", line=data_at[k] + 1, value=_shown(data_lines[k]))

    # -- numbers
    rows = [d.split(",") for d in data_lines]
    cells = dict(zip(names, zip(*rows)))
    line_numbers = np.asarray(data_at, dtype=np.int64) + 1
    src = _FileSource(where, line_numbers, cells)
    cols: dict[str, np.ndarray] = {}
    first_bad: tuple[int, int] | None = None
    for c, name in enumerate(names):
        try:
            cols[name] = np.fromiter(map(float, cells[name]), dtype=np.float64, count=len(rows))
        except ValueError:
            i = next(i for i, s in enumerate(cells[name]) if not _is_number(s))
            if first_bad is None or i < first_bad[0]:
                first_bad = (i, c)
    if first_bad is None:
        body = "\n".join(data_lines)
        if "_" in body or not body.isascii():
            for i, row in enumerate(rows):
                c = next((c for c, s in enumerate(row) if "_" in s or not s.isascii()), None)
                if c is not None:
                    first_bad = (i, c)
                    break
    if first_bad is not None:
        i, c = first_bad
        name = names[c]
        value = cells[name][i].strip()
        if not value:
            raise LogError(where, "empty cell (missing value)",
                           "Fill in the value or cut the run before this row; missing values are not "
                           "allowed (logs are never interpolated on reading).",
                           line=src.line(i), column=name, value=value)
        fix = "Write plain numbers in SI units with '.' as the decimal separator (no units, text or quotes)."
        if ";" in value or "\t" in value:
            fix = f"The log format is plain CSV: {_FIX_SEPARATORS}."
        raise LogError(where, "not a number", fix, line=src.line(i), column=name, value=value)

    # -- the rules
    _check_values(cols, src)
    if stroke is not None:
        _check_positions(cols, src, stroke)

    valves = np.stack([cols[v] for v in VALVE_COLUMNS], axis=1) if all(v in cols for v in VALVE_COLUMNS) \
        else None
    return Log(t=cols["t"], valves=valves, mode=cols.get("mode"),
               **{name: cols[name] for name in SIGNAL_COLUMNS if name in cols},
               extra={k: cols[k] for k in names if k not in COLUMN_ORDER},
               meta=meta, path=where)


def _is_number(text: str) -> bool:
    s = text.strip()
    if not s or "_" in s or not s.isascii():
        return False
    try:
        float(s)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------------------------------------
# foreign layouts: refusals that point to ``pneumaopt import``
# ------------------------------------------------------------------------------------------------
_KEY_WORDS = {  # lower-case fragments of a logger's column names that suggest a log column
    "t": ("time", "zeit", "temps", "tiempo", "timestamp", "sec"),
    "y": ("position", "pos", "weg", "stroke", "hub", "displacement", "x_"),
    "mode": ("mode", "modus"),
    "pa": ("p_a", "pa ", "druck a", "pressure a", "chamber a", "kammer a", "p1"),
    "pb": ("p_b", "pb ", "druck b", "pressure b", "chamber b", "kammer b", "p2"),
    "ps": ("p_s", "supply", "versorgung", "zuluft"),
}


def _guess_source(key: str, names: list[str]) -> str | None:
    low = [(n, n.lower() + " ") for n in names]
    if key in VALVE_COLUMNS:
        k = key[1]
        for n, l in low:
            if k in l and any(w in l for w in ("do", "valve", "ventil", "vent", "y" + k, "out")):
                return n
        return None
    for n, l in low:
        if any(w in l for w in _KEY_WORDS.get(key, ())):
            return n
    return None


def _quote(name: str) -> str:
    """``name`` as a shell word (quoted with ' when it holds blanks or shell characters)."""
    return name if re.fullmatch(r"[A-Za-z0-9_./+:=\-]+", name) else "'" + name.replace("'", "'\\''") + "'"


def _import_command(path: str, flags: str) -> str:
    """The ``pneumaopt import`` command line for ``path`` with ``flags``, in double quotes."""
    return f'"pneumaopt import {_quote(path)} --out LOG{" " + flags if flags else ""}"'


def _import_hint(exc: LogError, stroke: float | None) -> str:
    """The ``pneumaopt import`` command that would read a file the strict reader refused because of
    a foreign layout, or "" when the refusal is not about the layout."""
    path = exc.path
    if path.startswith("<") or not Path(path).is_file():
        return ""
    rule = exc.rule
    try:
        text = Path(path).read_text(encoding="utf-8-sig", errors="replace")
    except OSError:
        return ""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if rule.startswith(("decimal commas", "fields are separated")):
        header = lines[exc.line - 1] if exc.line and exc.line <= len(lines) else ""
        delim = "tab" if "\t" in header and ";" not in header else "';'"
        dec = " --decimal ','" if rule.startswith("decimal commas") or re.search(r"\d,\d", text[:20000]) else ""
        return (f" If this is a bench export, bring it in with {_import_command(path, '--delimiter ' + delim + dec)}"
                f" plus --column KEY=SOURCE and --unit KEY=UNIT for its names and units.")
    if rule.startswith(("missing required column", "missing the command columns", "incomplete valve columns")):
        start = (exc.line or 1) - 1
        for k in range(start + 1, min(len(lines), start + 400)):
            for d, label in ((",", None), (";", "';'"), ("\t", "tab")):
                fields = [f.strip() for f in lines[k].split(d)]
                if "t" in fields and ("mode" in fields or all(v in fields for v in VALVE_COLUMNS)):
                    extra = f" --delimiter {label}" if label else ""
                    return (f" The header looks like line {k + 1}, after a preamble: bring the file in with "
                            f"{_import_command(path, f'--header-row {k + 1}{extra}')} (the preamble is kept "
                            f"as comments).")
        header = lines[start] if start < len(lines) else ""
        names = [n.strip() for n in header.split(",") if n.strip()]
        if ";" in header and len(header.split(";")) > len(names):
            names = [n.strip() for n in header.split(";") if n.strip()]
        flags = []
        for key in ("t", "y", "mode", "v1", "v2", "v3", "v4", "pa", "pb"):
            if key in names:
                continue
            guess = _guess_source(key, names)
            if guess is not None:
                flags.append(f"--column {key}={_quote(guess)}")
        if not flags:
            flags = ["--column t=SOURCE --column y=SOURCE --column mode=SOURCE"]
        return (f" If this is a bench export with its own column names, map them: "
                f"{_import_command(path, ' '.join(flags))} (and --unit KEY=UNIT for ms, mm, bar...).")
    if rule.startswith("time step is not uniform"):
        m = re.search(r"expected ([0-9.eE+-]+) s", rule)
        dt = m.group(1) if m else "DT"
        return (f" A logger's jittered time stamps come onto a uniform grid with "
                f"{_import_command(path, '--resample ' + dt)}.")
    if rule.startswith("position outside the stroke") and stroke is not None:
        try:
            value = float(str(exc.value))
        except ValueError:
            return ""
        for unit, f in (("mm", 1e-3), ("um", 1e-6)):
            if 0 <= value * f <= stroke and value > stroke:
                return f" The values look like {unit}: convert them with {_import_command(path, f'--unit {exc.column}={unit}')}."
        return ""
    if rule.startswith("pressure must be > 0"):
        return (f" If the sensor reads gauge pressure, convert with "
                f"{_import_command(path, f'--unit {exc.column}=Pa_g --p-atm 101325')} (or bar_g, kPa_g, psi_g; "
                f"--p-atm is the atmosphere the sensor was referred to).")
    return ""


# ------------------------------------------------------------------------------------------------
# magnitudes against the plant
# ------------------------------------------------------------------------------------------------
#: a pressure column whose median is below this fraction of p_atm is refused: a cylinder venting to
#: the atmosphere spends most of a run at or above p_atm, so a median under a quarter of it is a unit
#: (bar, kPa, MPa, psi) or gauge reading, never a measurement in Pa abs (margin: a factor 4)
PRESSURE_LOW_FRACTION = 0.25
#: a pressure above this multiple of the plant's supply is refused (a unit ×1000 or a wrong plant);
#: between WARN and REFUSE times the supply it is a warning (compression of a closed chamber by a
#: decelerating mass can exceed the supply briefly, so such a log could be meant)
PRESSURE_REFUSE_SUPPLY = 3.0
PRESSURE_WARN_SUPPLY = 1.5
_PRESSURE_UNITS = (("bar", 1e5), ("kPa", 1e3), ("psi", 6894.757293168361), ("MPa", 1e6), ("Pa", 1.0))


def guess_pressure_unit(values: np.ndarray, p_atm: float = 101325.0, p_supply: float = 6e5) -> str:
    """The unit (``bar``, ``kPa_g``, ...) that ``values`` of a chamber or supply pressure look like.

    A chamber venting to the atmosphere sits at p_atm: readings whose low end (5th percentile) is
    near 0 — below 5 % of the largest reading, or any negative reading — are gauge, and their scale
    is the one that puts the largest reading nearest ``p_supply`` (log scale, at most 1.2 p_supply:
    ambiguous for a run that stays far below the supply); otherwise the scale is the one that puts
    the low end nearest ``p_atm``.  (A hint for messages, never a conversion.)
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return "Pa"
    low, top = float(np.percentile(v, 5)), float(v.max())
    gauge = v.min() < 0 or low <= 0.05 * top
    best, score = "Pa", np.inf
    for unit, f in _PRESSURE_UNITS:
        if gauge:  # the scale is only determined by how close the run came to the supply
            high = top * f + p_atm
            sc = abs(np.log(high / p_supply)) if 0 < high <= 1.2 * p_supply else np.inf
        else:
            sc = abs(np.log(low * f / p_atm)) if low > 0 else np.inf
        if sc < score:
            best, score = unit + ("_g" if gauge else ""), sc
    return best


def check_plausible(log: Log, *, plant=None, where: str | None = None) -> list[str]:
    """Check a log's magnitudes against the plant: pressures in Pa abs and positions in m.

    log   : the :class:`Log`
    plant : a parameter set (``stroke``, ``p_atm``, ``p_supply``) or None (then only the plant-free
            rule: pressures far below one atmosphere)
    where : the file named in messages (default ``log.path``)

    Refuses (:class:`LogError`) a pressure column whose median is below
    :data:`PRESSURE_LOW_FRACTION` · p_atm or whose maximum is above :data:`PRESSURE_REFUSE_SUPPLY` ·
    p_supply, and positions outside [0, stroke]; the message names the unit the values look like and
    the ``pneumaopt import`` flags that convert them.  Returns warnings (one line each) for maxima
    between :data:`PRESSURE_WARN_SUPPLY` and :data:`PRESSURE_REFUSE_SUPPLY` times the supply.
    """
    where = where or log.path or "<log>"
    p_atm = float(getattr(plant, "p_atm", 101325.0))
    p_supply = getattr(plant, "p_supply", None)
    src = where if not where.startswith("<") else "RAW"
    warnings: list[str] = []
    for name in PRESSURE_COLUMNS:
        p = getattr(log, name)
        if p is None:
            continue
        med, top = float(np.median(p)), float(np.max(p))
        if med < PRESSURE_LOW_FRACTION * p_atm:
            unit = guess_pressure_unit(p, p_atm, float(p_supply) if p_supply else 6e5)
            raise LogError(where, f"pressures are far below one atmosphere (median {med:.4g}, largest {top:.4g}; "
                                  f"a log holds Pa absolute, the atmosphere is {p_atm:.6g} Pa): the values look like "
                                  f"{unit}{' (gauge; another gauge unit if the run stayed far below the supply)' if unit.endswith('_g') else ''}",
                           f"Convert the file with "
                           + _import_command(src, f"--unit {name}={unit}" + (f" --p-atm {p_atm:g}" if unit.endswith("_g") else ""))
                           + " (and the same --unit for the other pressure columns).", column=name, value=med)
        if p_supply:
            ratio = top / float(p_supply)
            if ratio > PRESSURE_REFUSE_SUPPLY:
                i = int(np.argmax(p))
                raise LogError(where, f"pressure {top:.6g} Pa (row {i}) is {ratio:.3g} x the plant's supply "
                                      f"{float(p_supply):.6g} Pa abs",
                               "Check the unit (a log holds Pa absolute; convert with "
                               f"{_import_command(src, f'--unit {name}=UNIT')}) or give the plant whose p_supply "
                               "this log had.",
                               column=name, value=top)
            if ratio > PRESSURE_WARN_SUPPLY:
                warnings.append(f"{where}: column '{name}' reaches {top:.6g} Pa, {ratio:.3g} x the plant's supply "
                                f"{float(p_supply):.6g} Pa: compression by the moving mass, or check the unit and "
                                f"the plant's p_supply.")
    stroke = getattr(plant, "stroke", None)
    if stroke is not None:
        for name in POSITION_COLUMNS:
            y = getattr(log, name)
            if y is None:
                continue
            bad = np.flatnonzero((y < 0) | (y > stroke))
            if bad.size:
                i = int(bad[0])
                fix = f"Positions are in m from the chamber-A end, 0 <= y <= L = {stroke:g} m."
                for unit, f in (("mm", 1e-3), ("um", 1e-6)):
                    if y.max() > stroke and y.min() >= 0 and y.max() * f <= stroke:
                        fix += f" The values look like {unit}: convert with {_import_command(src, f'--unit {name}={unit}')}."
                        break
                raise LogError(where, f"position outside the stroke [0, {stroke:g}] m (row {i})", fix,
                               column=name, value=float(y[i]))
    return warnings


# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------
def format_log(log_or_columns: "Log | Mapping[str, Any]", *, meta: Mapping[str, Any] | None = None,
               comments: Iterable[str] = (), where: str = "<log>") -> str:
    """The text :func:`write_log` writes (same arguments); ``comments`` are free-form lines written
    as ``# line`` after the metadata (a line of the form ``key: value`` reads back as metadata, and
    of repeated keys the last is kept)."""
    if isinstance(log_or_columns, Log):
        log = log_or_columns
    elif isinstance(log_or_columns, Mapping):
        log = Log.from_columns(log_or_columns)
    else:
        raise DataError(f"write_log needs a Log or a mapping of column name -> array, got "
                        f"{type(log_or_columns).__name__}.")
    all_meta = dict(log.meta)
    all_meta.update(_check_meta(meta or {}, where))
    columns = log.to_columns()
    texts = []
    for name, arr in columns.items():
        if arr.dtype.kind in "iu":
            texts.append(list(map(str, arr.tolist())))
        else:
            texts.append(list(map(float.__repr__, arr.tolist())))
    parts = [f"# {k}: {v}\n" for k, v in all_meta.items()]
    for line in comments:
        line = str(line)
        if "\n" in line or "\r" in line:
            raise DataError(f"{where}: a comment line contains a line break ({line!r}); comments are single lines.")
        parts.append(f"# {line.strip()}\n")
    parts.append(",".join(columns) + "\n")
    parts.append("\n".join(map(",".join, zip(*texts))))
    parts.append("\n")
    return "".join(parts)


def write_log(path, log_or_columns: "Log | Mapping[str, Any]", *, meta: Mapping[str, Any] | None = None,
              comments: Iterable[str] = ()) -> Path:
    """Write a log as CSV (docs/design.md §4) so that :func:`read_log` gives it back bit-identical.

    path           : str or Path — the file to write (its directory must exist); overwritten
    log_or_columns : a :class:`Log`, or a mapping column name -> 1-D array_like as accepted by
                     :meth:`Log.from_columns` (validated by the same rules)
    meta           : extra ``# key: value`` metadata written before the header; it updates the log's
                     own ``meta`` (str -> str, other values converted with ``str``)
    comments       : free-form comment lines written after the metadata (see :func:`format_log`)

    Layout: the metadata comments, the header, then one row per sample with the columns in the
    order t, mode (if any), v1..v4, y, v, pa, pb, ps, y_ref, extras.  Floats are written with
    ``repr`` (shortest round-trip text), mode and valve commands as integers.  The file is written
    atomically (:mod:`pneumaopt.atomic`): an existing file is replaced whole or not at all.
    Returns the path.
    """
    out = Path(path)
    text = format_log(log_or_columns, meta=meta, comments=comments, where=str(out))
    if not out.parent.is_dir():
        raise DataError(f"cannot write log {str(out)!r}: directory {str(out.parent)!r} does not exist. "
                        f"Create it first.")
    atomic.write_text(out, text)  # a kill or a full disk never leaves half a log
    return out
