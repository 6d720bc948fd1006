"""Experiments: a bench log prepared for fitting (docs/design.md §4 logs, §8 identification).

An :class:`Experiment` is data: the log's commands and measurements plus what the fit needs to know
about the run and never guesses silently:

* **Pressure sensor low-pass.**  The fit models the sensors' first-order low-pass (the simulator's
  :class:`~pneumaopt.sensors.SensorModel`) as two extra states.  Its cut-off is read from the log's
  metadata: ``# pressure_cutoff_hz: 95`` (0 = unfiltered), or ``# sensors: bench`` (the Qi, Bone & Zhang 2019
  bench, 95 Hz), ``# sensors: ideal`` (none).  A log without either is taken as unfiltered.
* **Locked piston.**  ``# locked: true`` (as ``pneumaopt replay --locked`` writes), or
  ``identify --locked LOG``, marks a valve test with the piston held; the piston states are then
  frozen in the fit.  A log that declares nothing and whose position never moves while the
  measured pressure force exceeds what any plausible friction could hold is recognised as clamped
  (:func:`clamp_evidence`), and the fit says so in a notice.  A log said to be locked whose piston
  moves is bad input.
* **Default cut-off.**  ``identify --pressure-cutoff HZ`` declares the cut-off of every log that
  declares none of its own.
* **Rest.**  Where the data show the piston at rest the fit does not hold it by force: its stick
  law (:func:`identification.shooting.smooth_rhs`) holds a resting model piston until the model's
  own net force breaks it away, in the direction the data show next.  The rests only decide those
  directions.  A rest is seeded where the reading stays within :data:`REST_TOL_QUANTA` encoder
  steps for ±:data:`REST_HALF_WINDOW` samples (5 samples: sticks of a few ms in closed loop must
  be seen too), then extended to every neighbouring sample whose reading lies inside the seed's
  range (:func:`rest_mask`): it starts at the first sample that reads the resting value and ends
  at the last one.  (Holding the model where the data show rest released it one to three samples
  late with a 0.01 mm encoder, 11 mm/s behind the truth.)
* **Direction of motion.**  Where the measured position shows the piston moving one way (the
  Savitzky–Golay velocity beyond ±:data:`DIRECTION_SPEED`, and the slow stretches next to a rest or
  between two stretches of one sign) the fit uses that branch of the friction law; around a
  reversal without a rest it blends the branches (:func:`direction_mask`,
  :mod:`identification.shooting`).
* **End stops.**  Samples within ``end_margin`` of either end stop are excluded (the hard,
  inelastic stops are not differentiable); the log is cut into *windows* of usable samples, each
  with its own initial state.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import savgol_filter

from pneumaopt.errors import DataError
from pneumaopt.logs import Log
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator

#: half-width [samples] of the window in which a resting piston's reading must not change
REST_HALF_WINDOW = 2
#: encoder steps the reading may move inside the window and still count as at rest
REST_TOL_QUANTA = 1.0
#: speed [m/s] beyond which the measured velocity shows the direction of motion (3 blend widths)
DIRECTION_SPEED = 0.015
#: cut-off of the Qi, Bone & Zhang 2019 bench's pressure low-pass [Hz] (``# sensors: bench``)
BENCH_CUTOFF_HZ = 95.0
#: a plausible friction is at most this many times the plant file's largest static or Coulomb
#: friction (a bench's seals are not 50 % stiffer than the plant believed before the fit; a fit of a
#: clamped log as a free piston ends at 3-4 times the truth) ...
PLAUSIBLE_FRICTION_FACTOR = 1.5
#: ... and at most this share of the largest pressure force the supply can make (plants without
#: static friction, such as lin2021's viscous damping)
PLAUSIBLE_FRICTION_SHARE = 0.2
#: the pressure force must exceed the plausible friction for this long in all [s] (not one noisy sample)
CLAMP_MIN_TIME_S = 0.02


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One log prepared for fitting.

    name        : label (the file name)
    Ts          : sampling period [s]
    valves      : (N, 4) valve commands
    y, pa, pb   : (N,) measurements [m, Pa abs]; ``pa``/``pb`` None when not logged
    cutoff_hz   : pressure low-pass cut-off [Hz] (0: none)
    locked      : the piston is held for the whole run
    rest        : (N,) bool — samples where the data show the piston at rest
    direction   : (N,) int — +1 / −1 the direction of motion the data show, 0 around a reversal
    usable      : (N,) bool — samples inside the stroke margin (fitted)
    quantum     : encoder step [m] estimated from the data (0 when it cannot be seen)
    log         : the source log
    """

    name: str
    Ts: float
    valves: np.ndarray
    y: np.ndarray
    pa: np.ndarray | None
    pb: np.ndarray | None
    cutoff_hz: float
    locked: bool
    rest: np.ndarray
    direction: np.ndarray
    usable: np.ndarray
    quantum: float
    log: Log

    @property
    def n(self) -> int:
        return int(self.y.size)

    @property
    def has_pressures(self) -> bool:
        return self.pa is not None and self.pb is not None

    @property
    def wc(self) -> float:
        """Filter cut-off [rad/s]."""
        return 2.0 * np.pi * self.cutoff_hz

    def windows(self) -> list[tuple[int, int]]:
        """Maximal runs ``[a, b)`` of usable samples."""
        u = np.concatenate(([False], self.usable, [False]))
        d = np.diff(u.astype(np.int8))
        return list(zip(np.flatnonzero(d > 0).tolist(), np.flatnonzero(d < 0).tolist()))

    def velocity(self) -> np.ndarray:
        """Velocity estimate [m/s] from the measured position (:func:`sg_velocity`)."""
        return sg_velocity(self.y, self.Ts)


def sg_velocity(y: np.ndarray, Ts: float) -> np.ndarray:
    """Velocity estimate [m/s] from a position record (Savitzky–Golay, 21 samples, cubic; central
    differences for records shorter than 23 samples)."""
    if y.size < 23:
        return np.gradient(y, Ts)
    return savgol_filter(y, 21, 3, deriv=1, delta=Ts)


def declares_cutoff(meta: dict) -> bool:
    """The log's metadata declares its pressure sensors' filter."""
    return "pressure_cutoff_hz" in meta or "sensors" in meta


def _cutoff(meta: dict, where: str, default: float = 0.0) -> float:
    if "pressure_cutoff_hz" in meta:
        try:
            value = float(meta["pressure_cutoff_hz"])
        except ValueError:
            raise DataError(f"{where}: metadata 'pressure_cutoff_hz' must be a number of Hz, got "
                            f"{meta['pressure_cutoff_hz']!r}. Write e.g. '# pressure_cutoff_hz: 95' "
                            f"(0 = no filter).") from None
        if not np.isfinite(value) or value < 0:
            raise DataError(f"{where}: metadata 'pressure_cutoff_hz' must be >= 0 Hz, got {value!r}.")
        return value
    if "sensors" in meta:
        return BENCH_CUTOFF_HZ if meta["sensors"].strip() == "bench" else 0.0
    return float(default)


def declared_locked(meta: dict, where: str) -> bool | None:
    """``# locked: ...`` of the metadata: True, False, or None when the log does not say."""
    if "locked" not in meta:
        return None
    text = meta["locked"].strip().lower()
    if text in ("true", "yes", "1"):
        return True
    if text in ("false", "no", "0"):
        return False
    raise DataError(f"{where}: metadata 'locked' must be true or false, got {meta['locked']!r}. Write "
                    f"'# locked: true' for a clamped piston, '# locked: false' for a free one.")


def plausible_friction(params) -> float:
    """The largest friction force [N] a plausible bench of this plant could hold a piston with
    (see :data:`PLAUSIBLE_FRICTION_FACTOR`, :data:`PLAUSIBLE_FRICTION_SHARE`)."""
    f = max((abs(float(getattr(params, k))) for k in ("fs_pos", "fs_neg", "fc_pos", "fc_neg")
             if hasattr(params, k)), default=0.0)
    full = (params.p_supply - params.p_atm) * max(params.area_a, params.area_b)
    return max(PLAUSIBLE_FRICTION_FACTOR * f, PLAUSIBLE_FRICTION_SHARE * full)


def clamp_evidence(log: Log, params, end_margin: float = 5e-3) -> dict | None:
    """Evidence that ``log`` was recorded with the piston clamped, or None.

    The position never moves (a span of at most 4 encoder steps, or 1 µm) while the measured
    pressure force ``pa·A_a − pb·A_b + F_ext`` exceeds :func:`plausible_friction` for at least
    :data:`CLAMP_MIN_TIME_S` — a force pushing the piston into an end stop it rests against does not
    count (the stop holds it).  Returns ``{"force_n", "limit_n", "span_m", "time_s"}``."""
    if log.y is None or log.pa is None or log.pb is None or log.n < 2:
        return None
    y = np.asarray(log.y, dtype=float)
    span = float(np.ptp(y))
    if span > max(4.0 * _quantum(y), 1e-6):
        return None
    F = np.asarray(log.pa) * params.area_a - np.asarray(log.pb) * params.area_b + params.f_ext
    y_rest = float(np.median(y))
    if y_rest <= end_margin:
        F = np.maximum(F, 0.0)  # towards the chamber-A end stop: held by the stop
    elif y_rest >= params.stroke - end_margin:
        F = np.minimum(F, 0.0)
    limit = plausible_friction(params)
    over = np.abs(F) > limit
    time_over = float(np.count_nonzero(over)) * log.period
    if time_over < CLAMP_MIN_TIME_S:
        return None
    return {"force_n": float(np.abs(F).max()), "limit_n": float(limit), "span_m": span, "time_s": time_over}


def _quantum(y: np.ndarray) -> float:
    d = np.abs(np.diff(y))
    d = d[d > 1e-12]
    if d.size == 0:
        return 0.0
    q = float(np.min(d))
    # an encoder shows steps that are integer multiples of one quantum
    ratios = d[: 2000] / q
    return q if np.all(np.abs(ratios - np.rint(ratios)) < 1e-3) else 0.0


def rest_mask(y: np.ndarray, tol: float, half_window: int = REST_HALF_WINDOW) -> np.ndarray:
    """Samples at which the piston is at rest: seeds where the reading spans at most ``tol`` over
    ``±half_window`` samples, each run of seeds extended both ways over the samples whose reading
    stays inside the run's range."""
    y = np.asarray(y, dtype=float)
    n = y.size
    w = half_window
    pad = np.pad(y, w, mode="edge")
    win = sliding_window_view(pad, 2 * w + 1)
    rest = (win.max(axis=1) - win.min(axis=1)) <= tol
    d = np.diff(np.concatenate(([0], rest.astype(np.int8), [0])))
    eps = 1e-12
    for a, b in zip(np.flatnonzero(d > 0), np.flatnonzero(d < 0)):
        lo, hi = y[a:b].min() - eps, y[a:b].max() + eps
        while a > 0 and lo <= y[a - 1] <= hi:
            a -= 1
        while b < n and lo <= y[b] <= hi:
            b += 1
        rest[a:b] = True
    return rest


def direction_mask(y: np.ndarray, rest: np.ndarray, Ts: float, speed: float = DIRECTION_SPEED) -> np.ndarray:
    """Per sample the direction of motion the data show: +1, −1, or 0 around a reversal.

    Moving samples have the sign of the Savitzky–Golay velocity where it exceeds ``speed``; a slow
    stretch between them takes the sign of its neighbours when they agree or when one side is a
    rest or the end of the log (the piston speeding up from, or slowing into, a rest), and 0 when
    they disagree (a reversal without a rest: the fit blends the branches there).  Rest samples
    take the direction of the motion that leaves the rest."""
    y = np.asarray(y, dtype=float)
    n = y.size
    v = sg_velocity(y, Ts)
    lab = np.where(v > speed, 1, np.where(v < -speed, -1, 0)).astype(np.int8)
    lab[rest] = 2  # a rest
    out = lab.copy()
    d = np.diff(np.concatenate(([0], (lab == 0).astype(np.int8), [0])))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        left = int(lab[a - 1]) if a > 0 else 2
        right = int(lab[b]) if b < n else 2
        sides = {s for s in (left, right) if s != 2}
        if len(sides) == 1:
            out[a:b] = sides.pop()
        elif sides:
            out[a:b] = 0  # a reversal without a rest
        else:  # a slow creep between rests (or the ends of the log): the way it went
            out[a:b] = 1 if y[min(b, n - 1)] >= y[max(a - 1, 0)] else -1
    # a rest takes the direction of the motion that leaves it (it matters from the breakaway on),
    # the last one of the log that of the motion into it
    d = np.diff(np.concatenate(([0], (lab == 2).astype(np.int8), [0])))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        nxt = int(out[b]) if b < n else 0
        prev = int(out[a - 1]) if a > 0 else 0
        out[a:b] = nxt if nxt != 0 else (prev if prev != 0 else 1)
    return out.astype(np.int8)


def experiment_from_log(log: Log, *, stroke: float, end_margin: float = 5e-3, rest_detection: bool = True,
                        name: str | None = None, locked: bool | None = None,
                        default_cutoff_hz: float = 0.0) -> Experiment:
    """Prepare ``log`` for fitting (see the module doc for the rules).

    locked            : True marks the log as clamped (``identify --locked``) whatever its metadata
                        says not (a ``# locked: false`` log is then bad input); None: its metadata
    default_cutoff_hz : the pressure filter's cut-off [Hz] when the log declares none
                        (``identify --pressure-cutoff``)"""
    where = name or log.path or "<log>"
    if log.y is None:
        raise DataError(f"{where}: the log has no position column 'y'; the fit needs it. Add the measured "
                        f"position [m] from the chamber-A end.")
    meta = dict(log.meta)
    said = declared_locked(meta, str(where))
    if locked and said is False:
        raise DataError(f"{where}: the log says 'locked: false' but it is given as --locked. Drop --locked "
                        f"for this log or correct its '# locked' line.")
    how = "--locked" if locked else "'locked: true'"
    locked = bool(locked) or bool(said)
    y = np.asarray(log.y, dtype=float)
    q = _quantum(y)
    n = y.size
    if locked:
        rest = np.ones(n, dtype=bool)
        direction = np.zeros(n, dtype=np.int8)
        usable = np.ones(n, dtype=bool)
        if np.ptp(y) > max(4 * q, 1e-6):
            raise DataError(f"{where}: the log is marked as a clamped piston ({how}) but its position moves by "
                            f"{np.ptp(y) * 1e3:.3g} mm. "
                            + ("Drop --locked for this log" if how == "--locked" else "Remove its '# locked' line")
                            + " or check the log.")
    else:
        tol = REST_TOL_QUANTA * q + 1e-12
        rest = np.zeros(n, dtype=bool)
        if rest_detection:
            rest = rest_mask(y, tol)
        direction = direction_mask(y, rest, log.period)
        usable = (y > end_margin) & (y < stroke - end_margin)
    return Experiment(name=str(where), Ts=log.period, valves=np.asarray(log.valves, dtype=np.int8), y=y,
                      pa=None if log.pa is None else np.asarray(log.pa, dtype=float),
                      pb=None if log.pb is None else np.asarray(log.pb, dtype=float),
                      cutoff_hz=_cutoff(meta, str(where), default_cutoff_hz), locked=locked, rest=rest, direction=direction,
                      usable=usable, quantum=q,
                      log=log)


def replay(params, e: Experiment, cutoff_hz: float | None = None):
    """The log's commands through the exact simulator from the log's first measurement, with the
    log's pressure low-pass (or ``cutoff_hz``, e.g. the fitted one; no noise)."""
    pa0 = e.pa[0] if e.has_pressures else params.p_atm
    pb0 = e.pb[0] if e.has_pressures else params.p_atm
    y0 = min(max(e.y[0], 0.0), params.stroke)
    fc = e.cutoff_hz if (cutoff_hz is None or e.cutoff_hz <= 0) else cutoff_hz
    sim = Simulator(params, Ts=e.Ts, sensors=SensorModel(pressure_cutoff=fc))
    return sim.run(e.valves, x0=np.array([y0, 0.0, pa0, pb0]), locked=e.locked)
