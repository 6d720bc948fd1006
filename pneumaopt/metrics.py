"""Performance metrics of a sampled run (docs/design.md §6).

Inputs are SI: sample times ``t`` [s] (uniform), reference ``y_ref`` [m], measured position ``y`` [m]
and valve commands ``valves`` (N×4, 0/1, columns v1..v4; row k's command is applied from ``t[k]`` to
the next sample).  The metrics are reported in the units of the papers (mm, s·mm): the conversion
from m to mm happens here, at the boundary, and nowhere else.

===============  ========  ==============================================================================
key              unit      definition (e = y_ref − y in mm, Ts the sample period, N the number of samples)
===============  ========  ==============================================================================
``itae``         s·mm      Σ over segments Σ_k (t_k − t_s)·|e_k|·Ts — time restarts at each segment start t_s
``itae_global``  s·mm      Σ_k (t_k − t_0)·|e_k|·Ts — time from the start of the run
``rmse``         mm        sqrt(mean(e²)) over the whole run
``os``           mm        per step segment the largest excursion past the new target in the step's
                           direction (≥ 0), averaged over the step segments
``os_pct``       %         the same excursion as % of that segment's step size, averaged
``sse``          mm        mean |e| over the last 200 ms of each segment, averaged over all segments
``rise``         s         10–90 % rise time per step segment, averaged over the step segments
``sps``          1/s       valve command toggles summed over the four valves / (4·N·Ts)
===============  ========  ==============================================================================

The ITAE unit is written "s·mm" as in Qi, Bone & Zhang 2019, Table 2 and docs/design.md §6; dimensionally the sum is
∫ t·|e| dt, i.e. s²·mm.

Decisions where docs/design.md §6 is silent
-----------------------------------
*Segments* (:func:`segments`).  A segment starts at the first sample and at every sample where the
reference changes value (exact comparison).  A reference counts as *piecewise constant* when every
constant run except the last holds for at least ``min_hold`` (default 50 ms) and at least two
samples; otherwise (sines, ramps, a sampled continuous signal — even one whose stored values repeat
for a few samples near its peaks) the whole run is one segment and it has no step: ``os``,
``os_pct`` and ``rise`` are NaN, ``itae`` equals ``itae_global`` and ``sse`` is taken over the
last 200 ms of the run.

*Step segments.*  A segment after a reference change is a step segment; its step goes from the
previous reference value to the new one (Qi, Bone & Zhang 2019, Fig. 3: "step heights 200, −200, 100, 10 mm").
The first segment has no earlier reference: its step goes from the first measured position
``y[0]`` to ``y_ref[0]`` and counts as a step only if that distance exceeds
:data:`FIRST_STEP_MIN` (0.1 mm — ``y[0]`` is a measurement, not an exact value).  ``os``,
``os_pct`` and ``rise`` are NaN when a run has no step segment.  ``os_pct`` is the mean of the
per-segment percentages (not the ratio of the means).

*Rise time.*  Per step segment the first times the position reaches the 10 % and the 90 % levels
of the step (measured from the step's starting level), each linearly interpolated between the two
samples around the crossing (so that a smooth response is resolved far better than one sample);
a level already reached at the first sample of the segment is reached at its start.  A step
segment that never reaches 90 % has no rise time (NaN), and then the averaged ``rise`` is NaN
too: a run that never rises must not report a good-looking average.  :func:`segment_metrics`
gives the per-segment values.

*Steady-state window.*  The last ``round(0.2 s / Ts)`` samples of a segment (all of it if the
segment is shorter).

*Switching (SPS).*  The duration of N samples at period Ts is N·Ts (row k's command lasts from
``t[k]`` to ``t[k] + Ts``).  Before the first sample all valves are closed (docs/design.md §3.3), so a first
command that opens a valve counts as a toggle of that valve.  This is Qi, Bone & Zhang 2019, eqs. (39)–(40) read
literally: their sum runs over k = 1..n and compares u((k−1)·Ts) with u(k·Ts), which needs n + 1
values for n data points — u(0) is the state before the first data point, i.e. mode 3 (all
closed).  For a mode sequence (1 = v1+v4, 2 = v2+v3, 3 = all closed) the valve toggles are
exactly S_k of eq. (40): 2 between a drive mode and mode 3, 4 between modes 1 and 2.
:func:`sps_from_modes` implements the equations as printed, as an independent check.

*Sampling.*  ``t`` must be strictly increasing and uniform within 1 % of its mean period (the log
rule of docs/design.md §4); Ts is the mean period (t[-1] − t[0]) / (N − 1).
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from .errors import DataError

#: the keys of :func:`compute_metrics`, in report order
METRIC_KEYS = ("itae", "itae_global", "rmse", "os", "os_pct", "sse", "rise", "sps")

#: the unit of each metric
METRIC_UNITS = {"itae": "s*mm", "itae_global": "s*mm", "rmse": "mm", "os": "mm", "os_pct": "%",
                "sse": "mm", "rise": "s", "sps": "1/s"}

#: length of the steady-state window at the end of each segment [s]
STEADY_WINDOW = 0.2

#: shortest hold of a reference value for the reference to count as piecewise constant [s]
MIN_HOLD = 0.05

#: smallest distance between ``y[0]`` and ``y_ref[0]`` that makes the first segment a step [m]
FIRST_STEP_MIN = 1e-4

#: largest deviation of a sampling interval from the mean period, as a fraction of it (docs/design.md §4)
JITTER = 0.01

_MM = 1000.0  # m -> mm, the one conversion of this module


# ---- input checks -----------------------------------------------------------------------------------
def _vector(name: str, value, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"'{name}' must be a 1-D array of numbers, got {type(value).__name__}. "
                        f"Pass a list or numpy array of floats.") from None
    if arr.ndim != 1:
        raise DataError(f"'{name}' must be a 1-D array (one value per sample), got shape {arr.shape}. "
                        f"Flatten it or pass one column.")
    if n is not None and arr.size != n:
        raise DataError(f"'{name}' must have one value per sample time: expected {n} values (len(t)), "
                        f"got {arr.size}. Pass arrays of the same length.")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise DataError(f"'{name}' must be finite, got {arr[bad[0]]!r} at index {int(bad[0])}"
                        f"{f' (and {bad.size - 1} more)' if bad.size > 1 else ''}. "
                        f"Remove or repair the samples of a diverged or corrupt run.")
    return arr


def _times(t) -> tuple[np.ndarray, float]:
    """Check the sample times; return them and the sample period Ts [s]."""
    t = _vector("t", t)
    if t.size < 2:
        raise DataError(f"a run needs at least 2 samples to define its sample period, got {t.size}. "
                        f"Pass a longer run.")
    dt = np.diff(t)
    k = int(np.argmin(dt))
    if dt[k] <= 0:
        raise DataError(f"'t' must be strictly increasing, got t[{k}] = {t[k]!r} and t[{k + 1}] = {t[k + 1]!r}. "
                        f"Sort the samples and drop duplicate times.")
    ts = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dt - ts)
    k = int(np.argmax(dev))
    if dev[k] > JITTER * ts:
        raise DataError(f"'t' must be uniformly sampled (each interval within {JITTER:.0%} of the mean period "
                        f"{ts:.6g} s), got an interval of {dt[k]:.6g} s between t[{k}] = {t[k]:.6g} and "
                        f"t[{k + 1}] = {t[k + 1]:.6g}. Resample the run onto a uniform grid.")
    return t, float(ts)


def _valves(valves, n: int) -> np.ndarray:
    try:
        arr = np.asarray(valves, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"'valves' must be an N×4 array of 0/1 commands, got {type(valves).__name__}.") from None
    if arr.ndim != 2 or arr.shape != (n, 4):
        raise DataError(f"'valves' must have shape (N, 4) = ({n}, 4): one row per sample time, one column per "
                        f"valve v1..v4, got shape {arr.shape}. Pass the four valve command columns.")
    bad = np.argwhere((arr != 0.0) & (arr != 1.0))
    if bad.size:
        r, c = (int(i) for i in bad[0])
        raise DataError(f"valve commands must be 0 (closed) or 1 (open), got {arr[r, c]!r} in row {r}, "
                        f"column v{c + 1}. Pass on/off commands, not valve openings.")
    return arr.astype(np.int8)


# ---- segments -----------------------------------------------------------------------------------------
def _segment_starts(t: np.ndarray, ts: float, y_ref: np.ndarray, min_hold: float) -> np.ndarray:
    changes = np.flatnonzero(y_ref[1:] != y_ref[:-1]) + 1
    starts = np.concatenate(([0], changes)).astype(np.intp)
    if starts.size == 1:
        return starts
    runs = np.diff(starts)  # sample counts of every run but the last
    if runs.min() < 2 or runs.min() * ts < min_hold * (1.0 - 1e-9):
        return starts[:1]   # a continuously varying reference: one segment
    return starts


def segments(t, y_ref, *, min_hold: float = MIN_HOLD) -> np.ndarray:
    """Start indices of the segments of a run (``0`` first, then every change of the reference).

    t        : sample times [s], uniform
    y_ref    : reference [m], one value per sample
    min_hold : shortest hold [s] of each reference value (all but the last) for the reference to
               count as piecewise constant; otherwise the run is one segment (module docs)

    Returns an integer array; a segment runs from its start to the next start (or the end).
    """
    t, ts = _times(t)
    y_ref = _vector("y_ref", y_ref, t.size)
    if not (math.isfinite(min_hold) and min_hold >= 0):
        raise DataError(f"'min_hold' must be a finite duration >= 0 [s], got {min_hold!r}.")
    return _segment_starts(t, ts, y_ref, min_hold)


@dataclasses.dataclass(frozen=True)
class SegmentMetrics:
    """The metrics of one segment of a run.

    start, stop   : sample indices: the segment is ``start <= k < stop``
    t_start       : time of its first sample [s]
    duration      : (stop − start)·Ts [s]
    target        : its reference value [m] (NaN for a continuously varying reference)
    step          : signed step size [m] (NaN when the segment is not a step segment)
    itae          : Σ_k (t_k − t_start)·|e_k|·Ts [s·mm]
    sse           : mean |e| over the last 200 ms [mm]
    overshoot     : largest excursion past the target in the step's direction [mm] (NaN: no step)
    overshoot_pct : ``overshoot`` as % of |step| (NaN: no step)
    rise          : 10–90 % rise time [s] (NaN: no step, or 90 % never reached)
    """

    start: int
    stop: int
    t_start: float
    duration: float
    target: float
    step: float
    itae: float
    sse: float
    overshoot: float
    overshoot_pct: float
    rise: float

    @property
    def is_step(self) -> bool:
        """Whether the segment begins with a step of the reference."""
        return not math.isnan(self.step)


def _crossing(t: np.ndarray, ts: float, y: np.ndarray, lo: int, hi: int, level: float, d: float) -> float:
    """First time in samples lo..hi-1 at which d·(y − level) >= 0, interpolated; NaN if never."""
    reached = np.flatnonzero(d * (y[lo:hi] - level) >= 0.0)
    if reached.size == 0:
        return math.nan
    j = lo + int(reached[0])
    if j == lo:
        return float(t[lo])
    frac = (level - y[j - 1]) / (y[j] - y[j - 1])
    return float(t[j - 1] + frac * ts)


def _segment_metrics(t, ts, y_ref, y, starts) -> list[SegmentMetrics]:
    n = t.size
    e_mm = (y_ref - y) * _MM
    window = max(1, int(round(STEADY_WINDOW / ts)))
    continuous = starts.size == 1 and np.any(y_ref != y_ref[0])
    out = []
    bounds = list(starts) + [n]
    for i in range(len(bounds) - 1):
        lo, hi = int(bounds[i]), int(bounds[i + 1])
        abs_e = np.abs(e_mm[lo:hi])
        itae = float(np.sum((t[lo:hi] - t[lo]) * abs_e) * ts)
        sse = float(np.mean(abs_e[-window:]))
        target = math.nan if continuous else float(y_ref[lo])
        if continuous:
            step = math.nan
        elif i == 0:
            step = float(y_ref[0] - y[0])
            if abs(step) <= FIRST_STEP_MIN:
                step = math.nan
        else:
            step = float(y_ref[lo] - y_ref[lo - 1])
        os_mm = os_pct = rise = math.nan
        if not math.isnan(step):
            d = 1.0 if step > 0 else -1.0
            from_level = target - step
            os_mm = max(0.0, float(np.max(d * (y[lo:hi] - target)))) * _MM
            os_pct = 100.0 * os_mm / (abs(step) * _MM)
            t10 = _crossing(t, ts, y, lo, hi, from_level + 0.1 * step, d)
            t90 = _crossing(t, ts, y, lo, hi, from_level + 0.9 * step, d)
            rise = t90 - t10
        out.append(SegmentMetrics(lo, hi, float(t[lo]), (hi - lo) * ts, target, step, itae, sse,
                                  os_mm, os_pct, rise))
    return out


def segment_metrics(t, y_ref, y) -> list[SegmentMetrics]:
    """Per-segment metrics (:class:`SegmentMetrics`) of a run; see the module docs for the rules.

    t : sample times [s], uniform;  y_ref : reference [m];  y : measured position [m]
    """
    t, ts = _times(t)
    y_ref = _vector("y_ref", y_ref, t.size)
    y = _vector("y", y, t.size)
    return _segment_metrics(t, ts, y_ref, y, _segment_starts(t, ts, y_ref, MIN_HOLD))


# ---- switching -----------------------------------------------------------------------------------------
def _toggles(valves: np.ndarray) -> int:
    padded = np.vstack([np.zeros((1, 4), dtype=np.int8), valves])  # all closed before the start
    return int(np.abs(np.diff(padded, axis=0)).sum())


def sps(t, valves) -> float:
    """Valve switches per second per valve [1/s]: toggles over v1..v4 / (4·N·Ts).

    t      : sample times [s], uniform (N >= 2)
    valves : N×4 on/off commands (columns v1..v4); all valves are closed before the first sample,
             so a first command that opens a valve is a toggle (module docs)
    """
    t, ts = _times(t)
    v = _valves(valves, t.size)
    return _toggles(v) / (4.0 * t.size * ts)


def sps_from_modes(modes, Ts: float, initial: int = 3) -> float:
    """SPS [1/s] of a mode sequence, by Qi, Bone & Zhang 2019, eqs. (39)–(40) as printed.

    modes   : the commanded modes u(k·Ts), k = 1..n (1 = extend, 2 = retract, 3 = all closed)
    Ts      : sample period [s]
    initial : u(0), the mode before the first data point (default 3: all valves closed)

    ``SPS = 1/(4·n·Ts) · Σ_{k=1..n} S_k`` with ``S_k = 0`` if u((k−1)Ts) = u(kTs), ``4`` if the pair is
    (1, 2) or (2, 1), ``2`` otherwise.  Written as a plain loop on purpose: it is the oracle that the
    valve-level :func:`sps` is checked against.
    """
    seq = list(np.asarray(modes).ravel().tolist())
    if len(seq) < 1:
        raise DataError("'modes' must hold at least one mode, got an empty sequence.")
    for k, m in enumerate([initial] + seq):
        if isinstance(m, bool) or m not in (1, 2, 3):
            where = "'initial'" if k == 0 else f"'modes' index {k - 1}"
            raise DataError(f"modes must be 1 (v1+v4), 2 (v2+v3) or 3 (all closed), got {m!r} at {where}.")
    if isinstance(Ts, bool) or not (isinstance(Ts, numbers.Real) and math.isfinite(Ts) and Ts > 0):
        raise DataError(f"'Ts' must be a sample period > 0 [s], got {Ts!r}.")
    u = [int(initial)] + [int(m) for m in seq]  # u[k] = u(k·Ts)
    n = len(seq)
    total = 0
    for k in range(1, n + 1):
        if u[k - 1] == u[k]:
            s_k = 0
        elif (u[k - 1] == 1 and u[k] == 2) or (u[k - 1] == 2 and u[k] == 1):
            s_k = 4
        else:
            s_k = 2
        total += s_k
    return total / (4.0 * n * Ts)


# ---- aggregate -----------------------------------------------------------------------------------------
def _mean(values) -> float:
    values = list(values)
    if not values or any(math.isnan(v) for v in values):
        return math.nan
    return float(np.mean(values))


def compute_metrics(t, y_ref, y, valves) -> dict[str, float]:
    """All metrics of a run as ``{key: float}`` with the keys :data:`METRIC_KEYS` (units: :data:`METRIC_UNITS`).

    t      : sample times [s], strictly increasing and uniform, N >= 2
    y_ref  : reference [m], N values
    y      : measured position [m], N values
    valves : N×4 on/off valve commands (v1..v4), row k applied from t[k] to the next sample

    ``os``, ``os_pct`` and ``rise`` are NaN when undefined (no step segment, or for ``rise`` a step
    that never reaches 90 %).  Raises :class:`~pneumaopt.errors.DataError` for bad input.
    """
    t, ts = _times(t)
    y_ref = _vector("y_ref", y_ref, t.size)
    y = _vector("y", y, t.size)
    v = _valves(valves, t.size)
    starts = _segment_starts(t, ts, y_ref, MIN_HOLD)
    segs = _segment_metrics(t, ts, y_ref, y, starts)
    e_mm = (y_ref - y) * _MM
    steps = [s for s in segs if s.is_step]
    return {
        "itae": float(sum(s.itae for s in segs)),
        "itae_global": float(np.sum((t - t[0]) * np.abs(e_mm)) * ts),
        "rmse": float(np.sqrt(np.mean(e_mm ** 2))),
        "os": _mean(s.overshoot for s in steps),
        "os_pct": _mean(s.overshoot_pct for s in steps),
        "sse": _mean(s.sse for s in segs),
        "rise": _mean(s.rise for s in steps),
        "sps": _toggles(v) / (4.0 * t.size * ts),
    }


__all__ = ["METRIC_KEYS", "METRIC_UNITS", "STEADY_WINDOW", "MIN_HOLD", "FIRST_STEP_MIN", "JITTER",
           "SegmentMetrics", "segments", "segment_metrics", "sps", "sps_from_modes", "compute_metrics"]
