"""Valve commands and timing (docs/design.md §3.3).

Commands are given on a uniform *command grid* of period ``g`` (the sampling period ``Ts`` for
mode controllers, a finer edge grid of at most 0.1 ms for PWM-type controllers): row ``j`` holds the
four valve commands (0/1) applied on ``[j·g, (j+1)·g)``.  Before the first row every command is off;
the last row holds to the end of the run.

A valve opens ``τ_open`` after its command turns on and closes ``τ_close`` after it turns off: it is
open at time ``t`` when its command was on both at ``t − τ_open`` and at ``t − τ_close``, so a
pulse shorter than ``τ_open − τ_close`` never opens it.

The simulator integrates in sub-steps of length ``h``; what it needs per sub-step and valve is the
*open fraction* — the share of the sub-step during which the valve is open (0 or 1 when the edges
fall on sub-step boundaries, as they do for delays and command grids that are multiples of ``h``).
Since the chamber mass flows are linear in the valve openings, using the fraction is exact to first
order in ``h`` for edges inside a sub-step and keeps results continuous in the delays.
"""
from __future__ import annotations

import numpy as np

from .errors import DataError

#: mode -> valve commands (v1, v2, v3, v4).  Modes 1..3 are Qi, Bone & Zhang's (2019) eq. 1 (1 extend +y, 2 retract,
#: 3 all closed); 4..7 are the single-valve modes of the seven-mode set (Hodgson et al.'s SC7/MBC7):
#: 4 = v1 alone (fill A), 5 = v4 alone (vent B), 6 = v2 alone (vent A), 7 = v3 alone (fill B).  The two
#: patterns that fill or vent both chambers are not modes.  This is the one valve table of the package.
MODE_VALVES: dict[int, tuple[int, int, int, int]] = {
    1: (1, 0, 0, 1),
    2: (0, 1, 1, 0),
    3: (0, 0, 0, 0),
    4: (1, 0, 0, 0),
    5: (0, 0, 0, 1),
    6: (0, 1, 0, 0),
    7: (0, 0, 1, 0),
}
#: the mode sets by size: ``modes = 3`` (Qi, Bone & Zhang 2019) or ``modes = 7`` (the three plus the single-valve modes)
MODE_SETS: dict[int, tuple[int, ...]] = {3: (1, 2, 3), 7: (1, 2, 3, 4, 5, 6, 7)}
#: valve openings of the modes as a float table indexed by mode (row 0, unused, is all closed)
VALVE_TABLE = np.zeros((8, 4))
for _m, _v in MODE_VALVES.items():
    VALVE_TABLE[_m] = _v
VALVE_TABLE.setflags(write=False)
_SNAP = 1e-9  # relative snapping of grid positions to integers (float rounding of t/h)

# valve code v1*8 + v2*4 + v3*2 + v4 -> mode (0: not a mode)
_CODE_TO_MODE = np.zeros(16, dtype=np.int64)
for _m, _v in MODE_VALVES.items():
    _CODE_TO_MODE[_v[0] * 8 + _v[1] * 4 + _v[2] * 2 + _v[3]] = _m
_VALVE_TABLE = VALVE_TABLE.astype(np.int8)


def mode_set(n, where: str = "setting 'modes'") -> tuple[int, ...]:
    """The modes of the set of size ``n`` (3 or 7); raises :class:`ConfigError` otherwise."""
    from .errors import ConfigError
    if isinstance(n, bool) or n not in MODE_SETS:
        raise ConfigError(f"{where} must be 3 (extend, retract, all closed) or 7 (those plus v1, v4, v2, v3 "
                          f"alone), got {n!r}.")
    return MODE_SETS[int(n)]


def mode_switches(a: int, b: int) -> int:
    """Valve toggles between modes ``a`` and ``b`` (Qi, Bone & Zhang 2019, eq. 32 for the three modes: 0, 2 or 4)."""
    return int(np.abs(_VALVE_TABLE[a] - _VALVE_TABLE[b]).sum())


def mode_and(a: int, b: int) -> int:
    """The mode whose valves are open where both ``a`` and ``b`` open them.  Within the seven-mode set
    this is always a mode: every pattern is a subset of {v1, v4} or of {v2, v3}, and so is any
    intersection of two of them."""
    v = _VALVE_TABLE[a] & _VALVE_TABLE[b]
    return int(_CODE_TO_MODE[v[0] * 8 + v[1] * 4 + v[2] * 2 + v[3]])


def modes_to_valves(modes, n_modes: int = 3) -> np.ndarray:
    """Valve commands of modes.

    modes   : int array_like, any shape — modes of the set (integer-valued floats are accepted)
    n_modes : the mode set, 3 (default: a log's ``mode`` column) or 7 (see :data:`MODE_VALVES`)

    Returns an int8 array of shape ``modes.shape + (4,)`` holding (v1, v2, v3, v4) in {0, 1}.
    Raises :class:`DataError` for a value that is not one of the set's modes.
    """
    arr = np.asarray(modes)
    allowed = MODE_SETS[7] if n_modes == 7 else MODE_SETS[3]
    if arr.dtype.kind not in "iuf":
        raise DataError(f"modes must be numbers in {set(allowed)}, got an array of dtype {arr.dtype}. "
                        f"Pass integers: 1 = v1+v4 open, 2 = v2+v3 open, 3 = all closed.")
    bad = ~np.isin(arr, allowed)
    if bad.any() and n_modes == 7:
        idx = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape) if arr.ndim else ()
        raise DataError(f"mode must be one of 1..7 (1 = v1+v4, 2 = v2+v3, 3 = all closed, 4 = v1, 5 = v4, "
                        f"6 = v2, 7 = v3 alone), got {arr[idx].item()!r} at index {tuple(int(i) for i in idx)}.")
    if bad.any():
        idx = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape) if arr.ndim else ()
        raise DataError(f"mode must be 1, 2 or 3 (1 = v1+v4 open, 2 = v2+v3 open, 3 = all closed), "
                        f"got {arr[idx].item()!r} at index {tuple(int(i) for i in idx)}. "
                        f"Use the valve-level representation (4 commands) for other patterns.")
    return _VALVE_TABLE[arr.astype(np.int64)]


def valves_to_modes(valves, n_modes: int = 3) -> np.ndarray | int | None:
    """Modes of valve commands, or ``None`` when some pattern is not a mode of the set.

    valves  : array_like of shape (..., 4) — commands (v1, v2, v3, v4) in {0, 1}
    n_modes : 3 (default: what a log's ``mode`` column may hold) or 7

    Returns an int64 array of shape ``valves.shape[:-1]`` (a plain ``int`` for one pattern of shape
    (4,)) with values in the set; ``None`` if any pattern is not one of the set's modes (for example
    a PWM or differential-switching log where v1 and v3 are open together, or, with ``n_modes = 3``,
    a seven-mode run: such runs are written as v1..v4).
    Raises :class:`DataError` for a wrong shape or a command outside {0, 1}.
    """
    arr = np.asarray(valves)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise DataError(f"valve commands must have shape (..., 4) for v1..v4, got shape {arr.shape}. "
                        f"Stack the four commands as the last axis.")
    if arr.dtype.kind not in "biuf":
        raise DataError(f"valve commands must be 0 or 1, got an array of dtype {arr.dtype}.")
    bad = ~np.isin(arr, (0, 1))
    if bad.any():
        idx = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)
        raise DataError(f"valve commands must be 0 (closed) or 1 (open), got {arr[idx].item()!r} at index "
                        f"{tuple(int(i) for i in idx)}.")
    a = arr.astype(np.int64)
    codes = a[..., 0] * 8 + a[..., 1] * 4 + a[..., 2] * 2 + a[..., 3]
    modes = _CODE_TO_MODE[codes]
    if np.any(modes == 0) or (n_modes != 7 and np.any(modes > 3)):
        return None
    if modes.ndim == 0:
        return int(modes)
    return modes



def as_valve_array(commands) -> np.ndarray:
    """Commands as an N×4 int8 array: accepts a mode sequence (1-D) or N×4 valve booleans."""
    arr = np.asarray(commands)
    if arr.ndim == 1:
        return modes_to_valves(arr)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DataError(f"valve commands must be a mode sequence or an N×4 array of v1..v4, got shape {arr.shape}.")
    if not np.isin(arr, (0, 1)).all():
        raise DataError("valve commands must be 0 (off) or 1 (on).")
    return arr.astype(np.int8)


_MODE_ROWS = {m: np.array([v], dtype=np.int8) for m, v in MODE_VALVES.items()}


def command_rows(command, n_cells: int) -> np.ndarray:
    """A controller's command for one control period as its (m, 4) int8 rows, m dividing ``n_cells``.

    command : a mode (1..7, :data:`MODE_VALVES`) or four valve booleans (one row for the whole period), or an array of
              shape (m, 4) whose rows split the period into m equal parts.
    """
    if isinstance(command, (int, np.integer)):
        rows = _MODE_ROWS.get(int(command))
        if rows is None:
            raise DataError(f"mode {command!r} is not one of the modes 1..7 (see pneumaopt.valves.MODE_VALVES).")
        return rows
    arr = np.asarray(command)
    if arr.shape == (4,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 4 or arr.shape[0] == 0 or n_cells % arr.shape[0]:
        raise DataError(f"a command must be a mode, 4 valve booleans or an (m, 4) schedule with m dividing "
                        f"{n_cells}; got shape {arr.shape}.")
    if not np.isin(arr, (0, 1)).all():
        raise DataError("valve commands must be 0 (off) or 1 (on).")
    return arr.astype(np.int8)


def _snap(a):
    r = np.rint(a)
    return np.where(np.abs(a - r) <= _SNAP * np.maximum(1.0, np.abs(r)), r, a)


def open_fractions(grid: np.ndarray, g: float, tau_open: float, tau_close: float, h: float,
                   start: int, count: int) -> np.ndarray:
    """Open fraction of each valve on sub-steps ``start .. start+count-1`` of length ``h``.

    grid      : (M, 4) commands on the command grid of period ``g`` [s], starting at t = 0
    tau_open  : opening delay [s];  tau_close : closing delay [s]
    Returns a (count, 4) float array in [0, 1].
    """
    grid = np.asarray(grid)
    m = grid.shape[0]
    r, do, dc = g / h, tau_open / h, tau_close / h  # everything in units of h
    r_i, do_i, dc_i = (float(_snap(np.array(v)) ) for v in (r, do, dc))
    if r_i.is_integer() and do_i.is_integer() and dc_i.is_integer():
        # edges fall on sub-step boundaries: an index shift of the up-sampled commands
        k = np.arange(start, start + count)
        out = np.empty((count, 4))
        on_o = _cmd_at(grid, np.floor_divide(k - int(do_i), int(r_i)), m)
        on_c = _cmd_at(grid, np.floor_divide(k - int(dc_i), int(r_i)), m)
        np.multiply(on_o, on_c, out=out)
        return out
    return _fractions_general(grid, r, do, dc, start, count)


def _cmd_at(grid, j, m):
    """Commands at grid indices ``j`` (off before 0, held after the end)."""
    jj = np.clip(j, 0, m - 1)
    val = grid[jj].astype(float)
    val[j < 0] = 0.0
    return val


def _fractions_general(grid, r, do, dc, start, count):
    """Exact open measure per sub-step for delays/grids that are not multiples of ``h``."""
    m = grid.shape[0]
    lo, hi = float(start), float(start + count)
    out = np.zeros((count, 4))
    edges_sub = np.arange(start, start + count + 1, dtype=float)
    for i in range(4):
        c = grid[:, i].astype(np.int8)
        # command edges (in units of h): changes of c, with c = 0 before the start
        d = np.diff(np.concatenate(([0], c)))
        ups = np.flatnonzero(d > 0) * r
        downs = np.flatnonzero(d < 0) * r
        pts = np.concatenate((ups + do, ups + dc, downs + do, downs + dc, edges_sub))
        pts = _snap(pts[(pts >= lo) & (pts <= hi)])
        pts = np.unique(np.concatenate((pts, [lo, hi])))
        mid = 0.5 * (pts[:-1] + pts[1:])
        on_o = _cmd_at(c, np.floor(_snap((mid - do) / r)).astype(np.int64), m)
        on_c = _cmd_at(c, np.floor(_snap((mid - dc) / r)).astype(np.int64), m)
        cum = np.concatenate(([0.0], np.cumsum(on_o * on_c * np.diff(pts))))
        out[:, i] = np.diff(np.interp(edges_sub, pts, cum))
    return np.clip(out, 0.0, 1.0)


class DelayLine:
    """Open fractions of the four valves, sub-step by sub-step, for commands that arrive one
    control period at a time (the closed loop).

    g, tau_open, tau_close, h : as in :func:`open_fractions`;  cells : command grid length.
    Write commands into ``commands`` (cells × 4) as they are decided; :meth:`fractions` then gives
    the open fractions of sub-steps whose delayed commands are all known.
    """

    def __init__(self, cells: int, g: float, tau_open: float, tau_close: float, h: float):
        self.commands = np.zeros((cells, 4), dtype=np.int8)
        self.g, self.tau_open, self.tau_close, self.h = g, tau_open, tau_close, h
        r = float(_snap(np.array(g / h)))
        # the command grid is a multiple of the sub-step (always, in the simulator): keep the commands
        # up-sampled to sub-steps, padded with closed valves before t = 0
        self.aligned = r.is_integer()
        if self.aligned:
            self._r = int(r)
            do, dc = (float(_snap(np.array(v / h))) for v in (tau_open, tau_close))
            self._do, self._fo = int(np.floor(do)), do - np.floor(do)
            self._dc, self._fc = int(np.floor(dc)), dc - np.floor(dc)
            self._pad = max(self._do, self._dc) + 2
            self._up = np.zeros((self._pad + cells * self._r, 4))
            # segments of a sub-step between the fractional parts of the two delays
            cuts = sorted({0.0, self._fo, self._fc, 1.0})
            self._segments = [(b - a, (a + b) / 2) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        self._back = int(np.ceil(max(tau_open, tau_close) / g)) + 2

    def write(self, start: int, schedule: np.ndarray, n: int | None = None) -> None:
        """Set the commands of cells ``start .. start+n-1`` from ``schedule``: its rows split the
        ``n`` cells (default ``len(schedule)``) into equal parts; cells past the end are dropped."""
        n = schedule.shape[0] if n is None else n
        stop = min(start + n, self.commands.shape[0])
        lo, hi = (self._pad + start * self._r, self._pad + stop * self._r) if self.aligned else (0, 0)
        if schedule.shape[0] == 1:  # one row for the whole period: broadcast, no copies
            self.commands[start:stop] = schedule[0]
            if self.aligned:
                self._up[lo:hi] = schedule[0]
            return
        full = np.repeat(schedule, n // schedule.shape[0], axis=0)[: stop - start]
        self.commands[start:stop] = full
        if self.aligned:
            self._up[lo:hi] = np.repeat(full, self._r, axis=0)

    def fractions(self, start: int, count: int) -> np.ndarray:
        """(count, 4) open fractions of sub-steps ``start .. start+count-1``.

        With the commands on the sub-step grid, a delay of ``(n + f)·h`` sees, within sub-step k,
        the command of sub-step ``k − n − 1`` over the first share ``f`` and that of ``k − n`` over the
        rest; the open fraction is the sum over the pieces cut by both delays' shares (exact)."""
        if self.aligned:
            k0 = self._pad + start
            if len(self._segments) == 1:  # both delays whole sub-steps: an index shift
                a, b = k0 - self._do, k0 - self._dc
                return self._up[a:a + count] * self._up[b:b + count]
            out = np.zeros((count, 4))
            for length, mid in self._segments:
                a = k0 - self._do - (1 if mid < self._fo else 0)
                b = k0 - self._dc - (1 if mid < self._fc else 0)
                out += length * (self._up[a:a + count] * self._up[b:b + count])
            return out
        first = max(0, int(np.floor(start * self.h / self.g)) - self._back)
        last = int(np.ceil((start + count) * self.h / self.g)) + 1
        window = self.commands[first:last]
        shift = first * self.g / self.h
        return open_fractions(window, self.g, self.tau_open, self.tau_close, self.h,
                              start - int(round(shift)), count) if float(shift).is_integer() else \
            open_fractions(self.commands[:last], self.g, self.tau_open, self.tau_close, self.h, start, count)


def check_grid(period: float, g: float, what: str = "command grid") -> int:
    """Number of grid cells per sampling period; raises unless ``g`` divides ``period``
    and ``g ≤ period``."""
    n = period / g
    n_i = int(round(n))
    if n_i < 1 or abs(n - n_i) > 1e-9 * n_i:
        raise DataError(f"the {what} period {g:g} s must divide the sampling period {period:g} s.")
    return n_i
