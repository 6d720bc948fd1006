"""Simulation and timing analysis of the electromechanical valve model
(:mod:`pneumaopt.models.valve_em`, parameters :class:`pneumaopt.params.valve_em.ValveEMParameters`).

``simulate_valve`` integrates a gate command with a fixed-step RK4 (default step 1e-5 s, 1/500 of
the spool's 5.1 ms natural period ``2·pi·sqrt(m_j/k_s)``) in which impacts on the stops and
departures from them are located inside the step, so the timings converge with the RK4 order:
halving the step changes them by less than 1e-8 s (see the tests).  ``valve_timing`` reports the
opening and closing times; ``inductance``, ``magnetic_force``, ``mosfet_drop``, ``steady_current``,
``pull_in_current``, ``release_current`` and ``opening_fraction`` evaluate the model's formulas
numerically.  What these give with the Table 1 values is discussed in docs/valve_electromechanics.md.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import casadi as ca
import numpy as np

from .errors import ConfigError, SolverError
from .models.valve_em import _P, _as_p, _force_constant, _magnetics, _static_force, _step_function
from .params.valve_em import ValveEMParameters

__all__ = ["ValveEMParameters", "ValveSimulation", "ValveTiming", "simulate_valve", "valve_timing", "inductance",
           "magnetic_force", "mosfet_drop", "steady_current", "pull_in_current", "release_current",
           "opening_fraction"]


_CHUNK = 4000


@functools.lru_cache(maxsize=64)
def _stepper(n: int) -> ca.Function:
    """``n`` RK4 steps in one call (the state is fed back, the other inputs broadcast)."""
    return _step_function().mapaccum("valve_em_steps", n)


# ---- numeric helpers (the same formulas, evaluated) --------------------------------------------
def inductance(params: "ValveEMParameters | None", x) -> np.ndarray | float:
    """Coil inductance l [H] at spool travel ``x`` [m] (eq. 7 with eq. 10)."""
    out = _magnetics(_as_p(params), np.asarray(x, dtype=float))[0]
    return float(out) if np.ndim(out) == 0 else out


def magnetic_force(params: "ValveEMParameters | None", current, x) -> np.ndarray | float:
    """Magnetic force F_m [N] at coil current ``current`` [A] and spool travel ``x`` [m] (eq. 12)."""
    out = _force_constant(_as_p(params), np.asarray(x, dtype=float)) * np.asarray(current, dtype=float) ** 2
    return float(out) if np.ndim(out) == 0 else out


def mosfet_drop(params: "ValveEMParameters | None", current: float) -> float:
    """Drain-source voltage [V] of the conducting MOSFET at drain current ``current`` [A] (eq. 1, triode).

    Raises :class:`ConfigError` when the current exceeds the saturation current ``eps·V_DSAT²/2``.
    """
    P = _as_p(params)
    v_dsat = P.v_gate - P.v_threshold
    i_sat = 0.5 * P.drivability * v_dsat ** 2
    if not 0 <= current <= i_sat:
        raise ConfigError(f"the MOSFET drop is defined for 0 <= current <= {i_sat:g} A (its saturation "
                          f"current eps*V_DSAT^2/2), got {current!r} A.")
    return v_dsat - math.sqrt(max(v_dsat ** 2 - 2 * current / P.drivability, 0.0))


def steady_current(params: "ValveEMParameters | None" = None) -> float:
    """Coil current [A] with the command on and everything settled: ``v_supply = r·I + V_DS(I)``.

    The root of ``(eps/2)·d² − (eps·V_DSAT + 1/r)·d + v_supply/r = 0`` for the drop ``d`` below
    ``V_DSAT``; the saturation current when the MOSFET cannot carry ``v_supply/r``.
    """
    P = _as_p(params)
    v_dsat = P.v_gate - P.v_threshold
    i_sat = 0.5 * P.drivability * v_dsat ** 2
    b = P.drivability * v_dsat + 1.0 / P.resistance
    disc = b * b - 2.0 * P.drivability * P.v_supply / P.resistance
    if disc < 0:
        return i_sat
    d = (b - math.sqrt(disc)) / P.drivability
    if d > v_dsat:
        return i_sat
    return (P.v_supply - d) / P.resistance


def pull_in_current(params: "ValveEMParameters | None" = None, p_in: float = 3e5) -> float:
    """Current [A] at which the seated spool starts to move: ``F_m(I, 0) = k_s·q − A_d1·p_in``."""
    P = _as_p(params)
    need = P.spring_rate * P.spring_preload - P.pressure_area * p_in
    return math.sqrt(max(need, 0.0) / _force_constant(P, 0.0))


def release_current(params: "ValveEMParameters | None" = None, p_in: float = 3e5) -> float:
    """Current [A] below which the spool leaves its stop: ``F_m(I, x_max) = k_s·(x_max + q) − A_d1·p_in``."""
    P = _as_p(params)
    need = P.spring_rate * (P.x_max + P.spring_preload) - P.pressure_area * p_in
    return math.sqrt(max(need, 0.0) / _force_constant(P, P.x_max))


def opening_fraction(params: "ValveEMParameters | None", x) -> np.ndarray | float:
    """Opening fraction ``x / x_max`` in [0, 1]; the flow of eq. 17 is scaled by it (an assumption)."""
    P = _as_p(params)
    out = np.clip(np.asarray(x, dtype=float) / P.x_max, 0.0, 1.0)
    return float(out) if np.ndim(out) == 0 else out


# ---- simulation -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ValveSimulation:
    """A simulated valve run.

    t        : sample times [s], ``t[0]`` the start
    current  : coil current [A];  position : spool travel [m];  velocity : spool velocity [m/s]
    opening  : opening fraction x/x_max [1];  command : gate command applied from each sample on [0/1]
    pos_raw  : spool position of each step before the hard stops were applied [m] (``pos_raw[0] = x[0]``)
    p_in     : inlet pressure [Pa abs];  dt : the requested step [s];  params : the parameters used
    success, status, message : ``True``/``0``/"ok" (a run that produces non-finite values raises
               :class:`~pneumaopt.errors.SolverError` instead)
    """

    t: np.ndarray
    current: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    opening: np.ndarray
    command: np.ndarray
    pos_raw: np.ndarray
    p_in: float
    dt: float
    params: ValveEMParameters
    success: bool = True
    status: int = 0
    message: str = "ok"


def _check_run_args(p_in, dt):
    if isinstance(p_in, bool) or not isinstance(p_in, (int, float, np.floating, np.integer)) \
            or not math.isfinite(p_in) or p_in < 0:
        raise ConfigError(f"p_in must be a finite absolute pressure >= 0 [Pa], got {p_in!r}.")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)) or not math.isfinite(dt) \
            or not 0 < dt <= 1e-3:
        raise ConfigError(f"dt must satisfy 0 < dt <= 1e-3 s (the spool's period is ~5 ms), got {dt!r}.")


class _Runner:
    """Fixed-step integration in segments of constant command, appending to arrays."""

    def __init__(self, params: ValveEMParameters, p_in: float, dt: float, x0):
        self.params, self.p_in, self.dt = params, float(p_in), float(dt)
        self.pvec = params.to_vector()
        self.x_max = params.x_max
        self.t = [np.array([0.0])]
        self.x = [np.asarray(x0, dtype=float).reshape(3, 1)]
        self.raw = [np.array([float(self.x[0][1, 0])])]
        self.cmd: list[np.ndarray] = []
        self.now = 0.0

    @property
    def state(self) -> np.ndarray:
        return self.x[-1][:, -1]

    def run(self, duration: float, command: float, stop=None, max_chunk: int = _CHUNK) -> bool:
        """Integrate ``duration`` seconds with ``command``; ``stop(t, x, raw)`` may end it early.

        Steps run in chunks; a step in which the spool hits a stop is redone with the impact located
        (:meth:`_impact_step`), so the impact costs no O(dt) error.  Returns ``True`` if ``stop`` fired.
        """
        n_total = max(1, int(math.ceil(duration / self.dt - 1e-9)))
        h = duration / n_total
        start = self.now
        done = 0
        while done < n_total:
            n = min(max_chunk, n_total - done)
            x_prev = self.state
            xs, raw = _stepper(n)(x_prev, float(command), self.pvec, self.p_in, h)
            xs, raw = np.asarray(xs), np.asarray(raw).ravel()
            pos_before = np.concatenate([[x_prev[1]], xs[1, :-1]])
            vel_before = np.concatenate([[x_prev[2]], xs[2, :-1]])
            impact = ((raw > self.x_max) & (pos_before < self.x_max)) | ((raw < 0) & (pos_before > 0))
            depart = (vel_before == 0) & (((pos_before == 0) & (xs[1] > 0))
                                          | ((pos_before == self.x_max) & (xs[1] < self.x_max)))
            events = np.nonzero(impact | depart)[0]
            if events.size:
                j = int(events[0])
                x_start = x_prev if j == 0 else xs[:, j - 1]
                x_new, raw_j = self._event_step(x_start, float(command), h, bool(impact[j]))
                xs = np.column_stack([xs[:, :j], x_new])
                raw = np.concatenate([raw[:j], [raw_j]])
                n = j + 1
            if not np.all(np.isfinite(xs)):
                raise SolverError(f"the valve simulation produced non-finite values near t = {self.now:.6g} s; "
                                  f"reduce dt (now {self.dt:g} s) or check the parameters.")
            ts = start + h * np.arange(done + 1, done + n + 1)     # from the segment start: exact edges
            self.t.append(ts)
            self.x.append(xs)
            self.raw.append(raw)
            self.cmd.append(np.full(n, float(command)))
            self.now = float(ts[-1])
            done += n
            if stop is not None and stop(ts, xs, raw):
                return True
        return False

    def _event_step(self, x0: np.ndarray, command: float, h: float, impact: bool):
        """One step of length ``h`` from ``x0`` in which the spool hits a stop or leaves one.

        The fraction ``theta`` of the step at which the event happens is found by regula falsi on the
        RK4 sub-step of length ``theta·h``: for an impact, where the position reaches the stop; for a
        departure, where the net static force on the resting spool changes sign.  At ``theta`` the
        spool is put on the stop at rest (an impact is inelastic) and the rest of the step is
        integrated from there, so the change of regime costs no O(dt) error.  Returns the state at
        the end of the step and the position to record as "raw": for an impact, one that puts the
        linear interpolation of the impact time at ``theta``.
        """
        P = _P(self.pvec.tolist())

        def run(stops, x, dh):
            out = _step_function(stops)(x, command, self.pvec, self.p_in, dh)
            return np.asarray(out[0]).ravel(), float(out[1])

        x_full, raw_full = run("hard", x0, h)
        if impact:
            stop = self.x_max if raw_full > x0[1] else 0.0
            sign = 1.0 if stop > 0.0 else -1.0

            def sub(dh):
                return run("free", x0, dh)

            def g(theta):
                return sign * (sub(theta * h)[1] - stop) / self.x_max
        else:
            stop = 0.0 if x0[1] == 0 else self.x_max
            sign = 1.0 if stop == 0.0 else -1.0

            def sub(dh):
                return run("pinned", x0, dh)

            def g(theta):
                return sign * float(_static_force(P, sub(theta * h)[0][0], stop, self.p_in))
        lo, g_lo, hi, g_hi = 0.0, g(0.0), 1.0, g(1.0)
        theta = 1.0
        if g_lo < 0 < g_hi:
            for _ in range(40):
                theta = lo - g_lo * (hi - lo) / (g_hi - g_lo)
                g_t = g(theta)
                if abs(g_t) <= 1e-13 or hi - lo <= 1e-12:
                    break
                if g_t > 0:
                    hi, g_hi = theta, g_t
                else:
                    lo, g_lo = theta, g_t
        elif not impact:        # no sign change found: keep the plain step
            return x_full, raw_full
        x_hit = sub(theta * h)[0]
        x_hit[1], x_hit[2] = stop, 0.0
        x_end = run("hard", x_hit, (1.0 - theta) * h)[0] if theta < 1.0 else x_hit
        if impact:
            return x_end, x0[1] + (stop - x0[1]) / max(theta, 1e-300)
        return x_end, float(x_end[1])

    def result(self) -> ValveSimulation:
        t = np.concatenate(self.t)
        x = np.hstack(self.x)
        cmd = np.concatenate(self.cmd + [self.cmd[-1][-1:]]) if self.cmd else np.zeros(1)
        P = _P(self.pvec.tolist())
        return ValveSimulation(t=t, current=x[0], position=x[1], velocity=x[2],
                               opening=np.clip(x[1] / P.x_max, 0.0, 1.0), command=cmd,
                               pos_raw=np.concatenate(self.raw), p_in=self.p_in, dt=self.dt, params=self.params)


def _edges(command_times) -> list[float]:
    if isinstance(command_times, (int, float, np.floating)) and not isinstance(command_times, bool):
        edges = [0.0, float(command_times)]
    else:
        try:
            edges = [float(e) for e in command_times]
        except (TypeError, ValueError):
            raise ConfigError(f"command_times must be a number t_off [s] or a sequence of edge times "
                              f"[on, off, on, ...] in s, got {command_times!r}.") from None
    if not edges or any(not math.isfinite(e) for e in edges) or edges[0] < 0 \
            or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ConfigError(f"command edge times must be finite, >= 0 and strictly increasing "
                          f"[on, off, on, ...] in s, got {edges!r}.")
    return edges


def simulate_valve(params: "ValveEMParameters | None" = None, command_times: "float | Sequence[float]" = 0.02,
                   t_end: float = 0.1, *, p_in: float = 3e5, dt: float = 1e-5, x0=None) -> ValveSimulation:
    """Simulate the valve for a gate command with a fixed-step RK4 and hard spool stops.

    params        : the valve parameters (default: Table 1 with the documented assumptions)
    command_times : ``t_off`` [s] — on from t = 0 until ``t_off`` — or the edge times
                    ``[t_on1, t_off1, t_on2, ...]`` [s] (the command is off before the first edge and
                    after an odd number of edges)
    t_end         : end of the run [s]
    p_in          : inlet pressure [Pa abs]
    dt            : largest integration step [s]; each segment between edges is split into equal steps
                    of at most ``dt`` so that the edges fall on steps
    x0            : initial state [I, x, xdot] (default: at rest, closed, no current)
    """
    params = params if params is not None else ValveEMParameters()
    _as_p(params)
    _check_run_args(p_in, dt)
    if isinstance(t_end, bool) or not isinstance(t_end, (int, float, np.floating)) or not t_end > 0 \
            or not math.isfinite(t_end):
        raise ConfigError(f"t_end must be a finite time > 0 [s], got {t_end!r}.")
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0.size != 3 or not np.all(np.isfinite(x0)):
        raise ConfigError(f"x0 must be 3 finite numbers [I (A), x (m), xdot (m/s)], got {x0!r}.")
    edges = [e for e in _edges(command_times) if e < t_end]
    bounds = [0.0] + [e for e in edges if e > 0] + [float(t_end)]
    runner = _Runner(params, p_in, dt, x0)
    for a, b in zip(bounds, bounds[1:]):
        on = sum(1 for e in edges if e <= a) % 2
        runner.run(b - a, float(on))
    return runner.result()


# ---- timing -------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ValveTiming:
    """Opening and closing times of the electromechanical valve model.

    t_open_start  : command on → the spool leaves its seat (the current reaches the pull-in current) [s]
    t_open        : command on → the spool reaches its stop at x_max (fully open) [s]
    t_close_start : command off → the spool leaves its stop [s]
    t_close       : command off → the spool is back on its seat (closed) [s]
    i_peak        : largest coil current between command on and full opening — the peak before the
                    dip that the moving spool's back-EMF causes [A]
    i_steady      : coil current with the command on and everything settled [A]
    i_pull_in, i_release : currents at which the spool leaves its seat / its stop [A]
    inductance_closed, inductance_open : coil inductance at x = 0 / x = x_max [H]
    t_on          : how long the command was on before it turned off [s]; ``None``: from the steady
                    on-state (a long command)
    p_in, dt      : inlet pressure [Pa abs], integration step [s]
    success, status, message : ``status`` 0 if both times are finite, 1 if the valve did not open,
                    2 if it did not close within the simulated time
    """

    t_open_start: float
    t_open: float
    t_close_start: float
    t_close: float
    i_peak: float
    i_steady: float
    i_pull_in: float
    i_release: float
    inductance_closed: float
    inductance_open: float
    t_on: float | None
    p_in: float
    dt: float
    success: bool
    status: int
    message: str

    def __str__(self) -> str:
        def ms(v):
            return "not reached" if not math.isfinite(v) else f"{1e3 * v:9.3f} ms"
        on = "steady on-state" if self.t_on is None else f"{1e3 * self.t_on:.3f} ms pulse"
        return "\n".join([
            f"valve_em timing at p_in = {self.p_in:.4g} Pa, dt = {self.dt:g} s ({self.message})",
            f"  opening: first motion {ms(self.t_open_start)}, fully open {ms(self.t_open)}",
            f"  closing (after a {on}): first motion {ms(self.t_close_start)}, closed {ms(self.t_close)}",
            f"  currents: peak {self.i_peak:.4g} A, steady {self.i_steady:.4g} A, "
            f"pull-in {self.i_pull_in:.4g} A, release {self.i_release:.4g} A",
            f"  inductance: {self.inductance_closed:.4g} H closed, {self.inductance_open:.4g} H open",
        ])


def _cross_up(t, y, level):
    """First time ``y`` rises above ``level`` (linear interpolation), or ``None``."""
    above = np.nonzero(y > level)[0]
    if above.size == 0:
        return None
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (t[k] - t[k - 1]) * (level - y[k - 1]) / (y[k] - y[k - 1]))


def valve_timing(params: "ValveEMParameters | None" = None, p_in: float = 3e5, *, t_on: float | None = None,
                 dt: float = 1e-5, t_max: float = 30.0) -> ValveTiming:
    """Opening and closing times that the model gives.

    params : the valve parameters (default: Table 1 with the documented assumptions)
    p_in   : inlet pressure [Pa abs]
    t_on   : ``None`` (default): the closing starts from the settled on-state, as after a long command
             (a data-sheet response time); a number [s]: the command is on from t = 0 for ``t_on``
             seconds and the closing follows that pulse
    dt     : integration step [s]
    t_max  : longest simulated time for the opening and for the closing [s]

    Times are interpolated within the step: the spool's first motion where the net static force on
    it changes sign, its arrival at a stop where its unconstrained position crosses the stop.
    """
    params = params if params is not None else ValveEMParameters()
    P = _as_p(params)
    _check_run_args(p_in, dt)
    if t_on is not None and (isinstance(t_on, bool) or not isinstance(t_on, (int, float, np.floating))
                             or not math.isfinite(t_on) or t_on <= 0):
        raise ConfigError(f"t_on must be None (steady on-state) or a time > 0 [s], got {t_on!r}.")
    if float(_static_force(P, 0.0, 0.0, p_in)) > 0:
        raise ConfigError(f"at p_in = {p_in:g} Pa the pressure force A_d1*p_in = {P.pressure_area * p_in:.4g} N "
                          f"exceeds the spring pre-load k_s*q = {P.spring_rate * P.spring_preload:.4g} N: "
                          f"the valve does not stay closed without current. Lower pressure_area or p_in, "
                          f"or raise spring_preload.")
    inf = math.inf
    i_ss = steady_current(params)
    i_pull = pull_in_current(params, p_in)
    i_rel = release_current(params, p_in)
    common = dict(i_steady=i_ss, i_pull_in=i_pull, i_release=i_rel,
                  inductance_closed=inductance(params, 0.0), inductance_open=inductance(params, P.x_max),
                  t_on=None if t_on is None else float(t_on), p_in=float(p_in), dt=float(dt))

    if i_ss <= i_pull:   # a seated spool sees a current rising monotonically towards i_ss: never opens
        return ValveTiming(inf, inf, inf, inf, i_ss, success=False, status=1,
                           message=f"the valve never opens: steady current {i_ss:.4g} A <= pull-in current "
                                   f"{i_pull:.4g} A", **common)

    # opening, from rest
    run = _Runner(params, p_in, dt, np.zeros(3))
    reached = run.run(t_max, 1.0, stop=lambda ts, xs, raw: bool(np.any(raw >= P.x_max)))
    sim = run.result()
    t_open_start = t_open = inf
    i_peak = float(np.max(sim.current))
    if reached:
        k = int(np.nonzero(sim.pos_raw >= P.x_max)[0][0])
        t_open = float(sim.t[k - 1] + (sim.t[k] - sim.t[k - 1]) * (P.x_max - sim.position[k - 1])
                       / (sim.pos_raw[k] - sim.position[k - 1]))
        i_peak = float(np.max(sim.current[:k + 1]))
    f_seat = _static_force(P, sim.current, 0.0, p_in)
    cross = _cross_up(sim.t, f_seat, 0.0)
    if cross is not None:
        t_open_start = cross
    if not reached:
        return ValveTiming(t_open_start, inf, inf, inf, i_peak, success=False, status=1,
                           message=f"the valve did not open within {t_max:g} s (steady current {i_ss:.4g} A "
                                   f"vs pull-in {i_pull:.4g} A)", **common)

    # closing
    if t_on is None:
        if i_ss <= i_rel:
            return ValveTiming(t_open_start, t_open, 0.0, inf, i_peak, success=False, status=2,
                               message="the steady current cannot hold the valve open", **common)
        run = _Runner(params, p_in, dt, np.array([i_ss, P.x_max, 0.0]))
        t_off = 0.0
    else:
        run = _Runner(params, p_in, dt, np.zeros(3))
        run.run(float(t_on), 1.0)
        t_off = float(t_on)
    closed = run.run(t_max, 0.0, stop=lambda ts, xs, raw: bool(np.any(raw <= 0)))
    sim = run.result()
    off = sim.t >= t_off - 1e-12
    t, cur, pos, raw = sim.t[off] - t_off, sim.current[off], sim.position[off], sim.pos_raw[off]
    t_close_start = t_close = inf
    if pos[0] <= 0:     # a pulse too short to lift the spool: nothing to close
        t_close_start = t_close = 0.0
        closed = True
    else:
        if pos[0] >= P.x_max:
            cross = _cross_up(t, -_static_force(P, cur, P.x_max, p_in), 0.0)
            if cross is not None:
                t_close_start = cross
        else:           # a pulse too short to open fully: the spool is already on its way back
            t_close_start = 0.0
        if closed:
            k = int(np.nonzero(raw[1:] <= 0)[0][0]) + 1
            t_close = float(t[k - 1] + (t[k] - t[k - 1]) * pos[k - 1] / (pos[k - 1] - raw[k]))
    if not closed:
        return ValveTiming(t_open_start, t_open, t_close_start, inf, i_peak, success=False, status=2,
                           message=f"the valve did not close within {t_max:g} s", **common)
    return ValveTiming(t_open_start, t_open, t_close_start, t_close, i_peak, success=True, status=0,
                       message="ok", **common)
