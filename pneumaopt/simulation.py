"""The simulator: open loop (a command sequence) and closed loop (a controller), valves with their
real timing, exact stick–slip, hard end stops, sensor models, a locked-piston option.

Integration
-----------
Time is cut into sampling periods ``Ts`` (1 ms by default) and each period into ``substeps``
classical Runge–Kutta (RK4) sub-steps of length ``h = Ts/substeps`` (0.1 ms by default).  Within a
sub-step the valve openings are the open fractions of :mod:`pneumaopt.valves` and the friction
branch is fixed, chosen at the sub-step's start (Karnopp-style stick–slip, exact at rest):

* moving (``v ≠ 0``): the branch of the direction of motion;
* at rest (``v = 0``): stuck — position and velocity frozen — while the net force
  ``pa·Aa − pb·Ab + Fext`` lies inside the static band ``(−fs_neg, fs_pos)``; beyond it the piston
  breaks away in the direction of the force;
* a sub-step whose velocity changes sign ends at rest (``v = 0``), so reversals pass through the
  static band as eq. 19 requires;
* end stops at 0 and L are hard and inelastic: the position is clipped and the velocity into the
  stop set to zero; a piston at a stop cannot break away into it.

Flow laws with jumps (qi2019's choke ratio as printed) can hold a chamber pressure on the jump: when
the rates on its two sides point at each other the pressure stays there (Filippov sliding) — the
sub-step that crosses such a surface ends on it, and while the condition holds the pressure is
frozen, just as a stuck piston is.  This keeps the integration first-order accurate only at the
arrival and departure instants instead of chattering across the jump at every sub-step.

The filter states of the pressure sensors (:mod:`pneumaopt.sensors`) are integrated alongside.
Everything above is one CasADi function of the plant model (the same expressions every other role
uses); it is compiled to C where a compiler exists (:mod:`pneumaopt.native`).

Step size: with the default ``h = 0.1 ms`` the multistep scenario stays within 0.1 mm RMS in
position and 0.3 % RMS in pressure of a run at ``h = 0.01 ms`` (see ``tests/test_simulation.py``).
"""
from __future__ import annotations

import dataclasses
import gc
import math
import time
from functools import lru_cache
from typing import Callable

import casadi as ca
import numpy as np

from .controllers.base import Controller, Measurement
from .errors import ConfigError, DataError
from .models import PlantModel, get_model
from .native import compile_functions
from .params import PlantParameters
from .results import Result, StatusTable
from .sensors import IDEAL, SensorModel
from .valves import DelayLine, as_valve_array, check_grid, command_rows, open_fractions

#: periods per call of the compiled open-loop kernel
CHUNK = 256


#: relative offset at which the rate on each side of a flow discontinuity is evaluated
_SIDE = 1e-12


def _substep_parts(model: PlantModel):
    """The SX building blocks of a sub-step (see :func:`build_substep`)."""
    z = ca.SX.sym("z", 6)
    u = ca.SX.sym("u", 4)
    h, lock, wc, d = ca.SX.sym("h"), ca.SX.sym("lock"), ca.SX.sym("wc"), ca.SX.sym("d")
    sel, hold = ca.SX.sym("sel", 2), ca.SX.sym("hold", 2)
    p, P = model.p, model.P
    surfaces = model.flow_discontinuities(P)

    # -- regime at the start of a sub-step: friction branch, law branches, held pressures
    y, v = z[0], z[1]
    fnet = model.net_force(z[:4], P)
    fsp, fsn = model.static_band(P)
    d0 = ca.if_else(v > 0, 1, ca.if_else(v < 0, -1, ca.if_else(fnet > fsp, 1, ca.if_else(fnet < -fsn, -1, 0))))
    into_stop = ca.logic_or(ca.logic_and(y <= 0, d0 < 0), ca.logic_and(y >= P["stroke"], d0 > 0))
    d_out = ca.if_else(ca.logic_or(lock > 0, into_stop), 0, d0)
    sel_out, hold_out = [], []
    for c in (2, 3):
        s_c, h_c = z[c], 0
        for ps in surfaces:
            hi, lo = ps * (1 + _SIDE), ps * (1 - _SIDE)
            up = model.pressure_rates(ca.vertcat(*[hi if i == c else z[i] for i in range(4)]), u, P)[c - 2]
            down = model.pressure_rates(ca.vertcat(*[lo if i == c else z[i] for i in range(4)]), u, P)[c - 2]
            on = z[c] == ps
            h_c = ca.logic_or(h_c, ca.logic_and(on, ca.logic_and(up < 0, down > 0)))
            s_c = ca.if_else(on, ca.if_else(up > 0, hi, ca.if_else(down < 0, lo, hi)), s_c)
        sel_out.append(s_c)
        hold_out.append(h_c)
    regime = ca.Function("regime", [z, u, p, lock], [d_out, ca.vertcat(*sel_out), ca.vertcat(*hold_out)],
                         ["z", "u", "p", "lock"], ["d", "sel", "hold"])
    on_any = 0
    for c in (2, 3):
        for ps in surfaces:
            on_any = ca.logic_or(on_any, z[c] == ps)
    on_surface = ca.Function("on_surface", [z, p], [on_any], ["z", "p"], ["on"])

    # -- one RK4 step with every branch fixed
    def f(zz):
        xd = model.rhs_branch(zz[:4], u, P, d, (sel[0], sel[1]))
        dpa = ca.if_else(hold[0], 0.0, xd[2])
        dpb = ca.if_else(hold[1], 0.0, xd[3])
        return ca.vertcat(xd[0], xd[1], dpa, dpb, wc * (zz[2:4] - zz[4:6]))

    k1 = f(z)
    k2 = f(z + 0.5 * h * k1)
    k3 = f(z + 0.5 * h * k2)
    k4 = f(z + h * k3)
    rk4 = ca.Function("rk4_fixed", [z, u, p, h, d, sel, hold, wc], [z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)],
                      ["z", "u", "p", "h", "d", "sel", "hold", "wc"], ["z_next"])

    # -- first crossing of a flow discontinuity within the step (theta = 2: none)
    z1 = ca.SX.sym("z1", 6)
    theta, hit, at = 2.0, [0, 0], [0.0, 0.0]
    for c in (2, 3):
        for ps in surfaces:
            crossed = ca.logic_and(ca.logic_not(hold[c - 2]), (sel[c - 2] >= ps) != (z1[c] >= ps))
            th = ca.fmin(ca.fmax((ps - z[c]) / (z1[c] - z[c]), 0.0), 1.0)
            th = ca.if_else(crossed, th, 2.0)
            first = th < theta
            theta = ca.if_else(first, th, theta)
            hit = [ca.if_else(first, 1 if cc == c else 0, hit[cc - 2]) for cc in (2, 3)]
            at = [ca.if_else(ca.logic_and(first, cc == c), ps, at[cc - 2]) for cc in (2, 3)]
    crossing = ca.Function("crossing", [z, z1, p, sel, hold], [theta, ca.vertcat(*hit), ca.vertcat(*at)],
                           ["z", "z1", "p", "sel", "hold"], ["theta", "hit", "at"])

    # -- after the step: reversals end at rest, hard inelastic end stops
    yn, vn = z1[0], z1[1]
    vn = ca.if_else(d * vn < 0, 0.0, vn)
    below, above = yn < 0, yn > P["stroke"]
    vn = ca.if_else(ca.logic_or(ca.logic_and(below, vn < 0), ca.logic_and(above, vn > 0)), 0.0, vn)
    yn = ca.if_else(below, 0.0, ca.if_else(above, P["stroke"], yn))
    finish = ca.Function("finish", [z1, p, d], [ca.vertcat(yn, vn, z1[2:])], ["z", "p", "d"], ["z_next"])

    # -- the common case as one SX function: no pressure on a surface at the start
    zz, uu, pp, hh, ll, ww = (ca.SX.sym(n, k) for n, k in
                              (("z", 6), ("u", 4), ("p", p.numel()), ("h", 1), ("lock", 1), ("wc", 1)))
    dd = regime(zz, uu, pp, ll)[0]
    s0, h0 = zz[2:4], ca.DM.zeros(2)
    zn = rk4(zz, uu, pp, hh, dd, s0, h0, ww)
    special = ca.logic_or(on_surface(zz, pp), crossing(zz, zn, pp, s0, h0)[0] <= 1) if surfaces else 0
    plain = ca.Function("plain", [zz, uu, pp, hh, ll, ww], [finish(zn, pp, dd), special],
                        ["z", "u", "p", "h", "lock", "wc"], ["z_next", "special"]).expand()
    return regime, rk4, crossing, finish, plain


def build_substep(model: PlantModel) -> ca.Function:
    """One sub-step: regime at its start, an RK4 step with every branch fixed, a split at the first
    crossing of a flow discontinuity (evaluated only when one happens), then stops and end stops.

    Inputs: ``z`` (6: y, v, pa, pb, pa_filtered, pb_filtered), ``u`` (4 open fractions), ``p``,
    ``h`` [s], ``lock`` (1 = piston locked), ``wc`` (filter cut-off [rad/s]).  Output: ``z_next``.
    """
    regime, rk4, crossing, finish, plain = _substep_parts(model)
    if not model.flow_discontinuities(model.P):
        zz = [ca.SX.sym(n, plain.size1_in(i)) for i, n in enumerate(plain.name_in())]
        return ca.Function("substep", zz, [plain(*zz)[0]], plain.name_in(), ["z_next"])
    z = ca.MX.sym("z", 6)
    u = ca.MX.sym("u", 4)
    p = ca.MX.sym("p", model.p.numel())
    h, lock, wc = ca.MX.sym("h"), ca.MX.sym("lock"), ca.MX.sym("wc")
    d, sel, hold = regime(z, u, p, lock)
    z1 = rk4(z, u, p, h, d, sel, hold, wc)
    theta, hit, at = crossing(z, z1, p, sel, hold)
    # split path: integrate to the crossing, land on the surface, re-decide, integrate the rest
    zm = rk4(z, u, p, theta * h, d, sel, hold, wc)
    zm = ca.vertcat(zm[0], zm[1], ca.if_else(hit[0], at[0], zm[2]), ca.if_else(hit[1], at[1], zm[3]), zm[4:])
    _, sel2, hold2 = regime(zm, u, p, lock)
    z2 = rk4(zm, u, p, (1 - theta) * h, d, sel2, hold2, wc)
    careful = ca.Function("careful", [z, u, p, h, lock, wc],
                          [finish(ca.if_else(theta <= 1, z2, z1, True), p, d)])
    zp, special = plain(z, u, p, h, lock, wc)
    out = ca.if_else(special, careful(z, u, p, h, lock, wc), zp, True)
    return ca.Function("substep", [z, u, p, h, lock, wc], [out], ["z", "u", "p", "h", "lock", "wc"], ["z_next"])


def build_kernels(model: PlantModel, substeps: int, chunk: int = CHUNK):
    """``period`` (one sampling period of ``substeps`` sub-steps) and ``chunk`` (``chunk`` periods,
    returning the state at the end of each) as CasADi functions."""
    sub = build_substep(model)
    z = ca.MX.sym("z", 6)
    U = ca.MX.sym("U", 4, substeps)
    p = ca.MX.sym("p", model.p.numel())
    h, lock, wc = ca.MX.sym("h"), ca.MX.sym("lock"), ca.MX.sym("wc")
    acc = sub.mapaccum(substeps)
    zs = acc(z, U, ca.repmat(p, 1, substeps), ca.repmat(h, 1, substeps), ca.repmat(lock, 1, substeps),
             ca.repmat(wc, 1, substeps))
    name = f"{model.name}_period{substeps}"
    period = ca.Function(name, [z, U, p, h, lock, wc], [zs[:, -1]], ["z", "U", "p", "h", "lock", "wc"], ["z_next"])
    Uc = ca.MX.sym("U", 4, substeps * chunk)
    accp = period.mapaccum(chunk)
    # mapaccum maps over horizontally concatenated inputs: Uc = [U_0, U_1, ...], each 4 × substeps
    Z = accp(z, Uc, ca.repmat(p, 1, chunk), ca.repmat(h, 1, chunk), ca.repmat(lock, 1, chunk), ca.repmat(wc, 1, chunk))
    chunk_f = ca.Function(f"{model.name}_chunk{substeps}x{chunk}", [z, Uc, p, h, lock, wc], [Z],
                          ["z", "U", "p", "h", "lock", "wc"], ["Z"])
    return period, chunk_f


@lru_cache(maxsize=None)
def kernels(model_name: str, substeps: int, native: bool | None = None):
    """Callables (compiled where possible) for the period and chunk kernels of a plant."""
    period, chunk = build_kernels(get_model(model_name), substeps)
    return compile_functions([period, chunk], f"{model_name}_sim{substeps}", native=native)


#: the status words of a :class:`SimResult`
SIM_STATUS = StatusTable("simulation", {
    "ok": (True, "the run reached its end"),
    "diverged": (False, "a state became non-finite; the samples before it are kept"),
    "interrupted": (False, "stopped by Ctrl-C or SIGTERM; the samples before it are kept"),
})


@dataclasses.dataclass
class SimResult(Result):
    """A simulated run, sampled at the sampling period.

    t         : (N,) sample times [s]
    x         : (N, 4) true state [y m, v m/s, pa Pa, pb Pa] at each sample, before its command acts
    x_end     : (4,) true state at the end of the last period
    y, pa, pb : (N,) measured position [m] and pressures [Pa] (after the sensor model)
    commands  : (M, 4) valve commands on the command grid of period ``grid`` [s]
    valves    : (N, 4) valve commands at each sample time
    y_ref     : (N,) reference [m] (closed loop), else None
    ps        : supply pressure [Pa]
    success   : False when the run diverged (non-finite state); ``status`` a word of
                :data:`SIM_STATUS`; ``message`` says where
    compute_s : (n_calls,) controller step times [s] (closed loop)
    statuses  : per-call controller status texts (closed loop)
    """

    t: np.ndarray
    x: np.ndarray
    x_end: np.ndarray
    y: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    commands: np.ndarray
    grid: float
    valves: np.ndarray
    ps: float
    y_ref: np.ndarray | None = None
    success: bool = True
    status: str = "ok"
    message: str = ""
    compute_s: np.ndarray | None = None
    statuses: list | None = None
    model: str = ""

    def log_columns(self, *, include_true_velocity: bool = True) -> dict:
        """The run as log columns (docs/design.md §4): t, v1..v4, y, v, pa, pb, ps, y_ref."""
        cols = {"t": self.t, "v1": self.valves[:, 0], "v2": self.valves[:, 1], "v3": self.valves[:, 2],
                "v4": self.valves[:, 3], "y": self.y}
        if include_true_velocity:
            cols["v"] = self.x[:, 1]
        cols.update({"pa": self.pa, "pb": self.pb})
        if self.y_ref is not None:
            cols["y_ref"] = self.y_ref
        return cols

    @property
    def n_valid(self) -> int:
        """Samples before the first diverged state (all of them for a run that succeeded)."""
        bad = ~np.isfinite(self.x).all(axis=1)
        return int(np.argmax(bad)) if bad.any() else int(self.t.size)

    STATUS = SIM_STATUS

    def to_dict(self) -> dict:
        """The run's outcome and size as plain data (the samples are :meth:`log_columns`)."""
        dt = float(self.t[1] - self.t[0]) if self.t.size > 1 else math.nan
        return {**self.result_fields(), "model": self.model, "samples": int(self.t.size), "n_valid": self.n_valid,
                "sampling_period_s": dt, "command_grid_s": float(self.grid), "closed_loop": self.y_ref is not None}

    def format(self) -> str:
        """One line: the model, the samples simulated and the outcome."""
        what = f"{self.model or 'plant'}: {self.n_valid} of {self.t.size} samples"
        return f"{what}, {self.status}" + (f": {self.message}" if self.message else "")

    def to_log(self, *, meta=None):
        """The run as a :class:`~pneumaopt.logs.Log` (validated, ready for ``write_log``)."""
        from .logs import Log
        return Log.from_columns(self.log_columns(), meta=meta)

    def metrics(self) -> dict[str, float]:
        """The metrics of docs/design.md §6 on the measured position; SPS counts every toggle of the
        command grid (edges inside a sampling period included)."""
        from .metrics import compute_metrics, sps
        if self.y_ref is None:
            raise DataError("metrics need a reference: run the simulation closed loop, or compute them with "
                            "pneumaopt.metrics.compute_metrics(t, y_ref, y, valves).")
        out = compute_metrics(self.t, self.y_ref, self.y, self.valves)
        m = self.commands.shape[0]
        out["sps"] = sps(np.arange(m) * self.grid, self.commands) if m >= 2 else out["sps"]
        return out


class Simulator:
    """Simulates one plant; holds no problem data beyond the plant and the integration settings.

    params     : the plant parameter set (its ``MODEL`` picks the symbolic model)
    Ts         : sampling period [s] (log rows, controller calls)
    substeps   : RK4 sub-steps per sampling period (h = Ts / substeps)
    sensors    : the sensor model (default: ideal sensors)
    native     : True / False forces compiled / interpreted kernels; None = compiled when possible
    """

    def __init__(self, params: PlantParameters, *, Ts: float = 1e-3, substeps: int = 10,
                 sensors: SensorModel = IDEAL, native: bool | None = None):
        if not (isinstance(Ts, (int, float)) and Ts > 0 and math.isfinite(Ts)):
            raise ConfigError(f"sampling period Ts must be a positive number of seconds, got {Ts!r}.")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ConfigError(f"substeps must be a positive integer, got {substeps!r}.")
        self.params = params
        self.model = get_model(params.MODEL)
        self.Ts = float(Ts)
        self.substeps = substeps
        self.h = self.Ts / substeps
        self.sensors = sensors
        self._p = params.to_vector()
        self._period, self._chunk = kernels(params.MODEL, substeps, native)

    @property
    def compiled(self) -> bool:
        return self._chunk.compiled

    # ---- helpers -------------------------------------------------------------------------------
    def initial_state(self, y0: float | None = None, x0=None) -> np.ndarray:
        """At rest at ``y0`` (default mid-stroke) with both chambers at P0, or ``x0`` as given."""
        L = self.params.stroke
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (4,) or not np.isfinite(x0).all():
                raise DataError(f"x0 must be 4 finite numbers [y, v, pa, pb], got {x0!r}.")
        else:
            y0 = L / 2 if y0 is None else float(y0)
            x0 = np.array([y0, 0.0, self.params.p_atm, self.params.p_atm])
        if not (0.0 <= x0[0] <= L):
            raise DataError(f"initial position {x0[0]:g} m is outside the stroke [0, {L:g}] m of plant "
                            f"'{self.params.MODEL}' (y is measured from the chamber-A end).")
        if x0[2] <= 0 or x0[3] <= 0:
            raise DataError(f"initial pressures must be absolute and > 0 Pa, got pa={x0[2]:g}, pb={x0[3]:g}.")
        return x0

    def _noise(self, n: int) -> np.ndarray:
        """(n, 2) pressure noise of a run of n samples, from the seeded generator."""
        return self.sensors.noise(self.sensors.generator(), (n, 2))

    def _measure(self, z, noise):
        """What the sensors read from kernel state(s) ``z`` (…, 6) with ``noise`` (…, 2)."""
        s = self.sensors
        pa, pb = (z[..., 4], z[..., 5]) if s.pressure_cutoff > 0 else (z[..., 2], z[..., 3])
        return s.quantise(z[..., 0]), pa + noise[..., 0], pb + noise[..., 1]

    def _result(self, Z, cmd, g, cells, n, ok, msg, **extra) -> SimResult:
        X = Z[:n]
        y, pa, pb = self._measure(X, self._noise(n))
        valves = cmd[np.minimum(np.arange(n) * cells, cmd.shape[0] - 1)]
        return SimResult(t=np.arange(n) * self.Ts, x=X[:, :4].copy(), x_end=Z[n, :4].copy(), y=y, pa=pa, pb=pb,
                         commands=cmd, grid=g, valves=valves, ps=self.params.p_supply, success=ok,
                         status="ok" if ok else "diverged", message=msg, model=self.params.MODEL, **extra)

    @staticmethod
    def _diverged(t: float) -> str:
        return f"the simulation diverged (non-finite state or a pressure <= 0) at t = {t:.4f} s"

    @staticmethod
    def _physical(z: np.ndarray) -> np.ndarray:
        """Per state (columns of a 6×k array): finite, with both pressures > 0."""
        return np.isfinite(z).all(axis=0) & (z[2] > 0) & (z[3] > 0)

    @staticmethod
    def _physical_one(z: np.ndarray) -> bool:
        """:meth:`_physical` for one state vector, without array temporaries (the closed-loop hot path)."""
        return math.isfinite(z.sum()) and z[2] > 0 and z[3] > 0

    # ---- open loop -----------------------------------------------------------------------------
    def run(self, commands, *, y0: float | None = None, x0=None, grid: float | None = None,
            n_samples: int | None = None, locked: bool = False) -> SimResult:
        """Open-loop run of a command sequence.

        commands  : mode sequence (1-D, values 1/2/3) or (M, 4) valve commands on the command grid
        grid      : command grid period [s] (default ``Ts``); must divide ``Ts``
        n_samples : number of samples to simulate (default: as many as the commands cover)
        locked    : hold the piston where it starts (valve tests)
        """
        cmd = as_valve_array(commands)
        g = self.Ts if grid is None else float(grid)
        cells = check_grid(self.Ts, g)
        if cmd.shape[0] == 0:
            raise DataError("the command sequence is empty.")
        n = n_samples if n_samples is not None else -(-cmd.shape[0] // cells)
        x0 = self.initial_state(y0, x0)
        if locked and x0[1] != 0:
            raise DataError("a locked piston must start at rest (v = 0).")
        z = np.concatenate([x0, x0[2:4]])
        pr = self.params
        U = open_fractions(cmd, g, pr.tau_open, pr.tau_close, self.h, 0, n * self.substeps)
        Z = np.empty((n + 1, 6))
        Z[0] = z
        lock = 1.0 if locked else 0.0
        wc = self.sensors.omega_c
        per_chunk = CHUNK * self.substeps
        done = 0
        ok, msg = True, ""
        while done < n:
            k = min(CHUNK, n - done)
            Uc = np.zeros((per_chunk, 4))
            Uc[: k * self.substeps] = U[done * self.substeps:(done + k) * self.substeps]
            out = self._chunk(Z[done], Uc.T, self._p, self.h, lock, wc)[0]
            Z[done + 1: done + 1 + k] = out[:, :k].T
            good = self._physical(out[:, :k])
            if not good.all():
                bad = done + 1 + int(np.argmax(~good))
                ok, msg = False, self._diverged(bad * self.Ts)
                Z[bad:] = np.nan
                break
            done += k
        return self._result(Z, cmd, g, cells, n, ok, msg)

    # ---- closed loop ---------------------------------------------------------------------------
    def run_closed_loop(self, controller: Controller, reference: Callable[[np.ndarray], np.ndarray],
                        duration: float, *, y0: float | None = None, x0=None, grid: float | None = None,
                        progress: Callable[[float, float], None] | None = None) -> SimResult:
        """Closed-loop run: ``controller.step`` is called every ``controller.period`` with what the
        sensors measure at that instant; its command acts from that instant on.

        reference : vectorised ``reference(t) -> y_ref`` [m]
        duration  : run length [s] (rounded down to whole sampling periods)
        grid      : command edge grid [s] for schedules (default: 0.1 ms or Ts, the finer)
        progress  : called as ``progress(t, duration)`` [s] after each controller step

        Ctrl-C or SIGTERM (:mod:`pneumaopt.interrupt`) stops the run: the exception carries the
        samples before it as ``exc.partial``, a :class:`SimResult` with status ``"interrupted"``.
        """
        n = int(math.floor(duration / self.Ts + 1e-9))
        if n < 1:
            raise DataError(f"duration {duration!r} s is shorter than one sampling period ({self.Ts:g} s).")
        g = float(grid) if grid is not None else min(self.Ts, 1e-4)
        cells = check_grid(self.Ts, g, "edge grid")
        ratio = controller.period / self.Ts
        per_ctrl = int(round(ratio))
        if per_ctrl < 1 or abs(ratio - per_ctrl) > 1e-9 * per_ctrl:
            raise ConfigError(f"controller period {controller.period!r} s must be a multiple of the sampling "
                              f"period {self.Ts:g} s.")
        t = np.arange(n) * self.Ts
        y_ref = np.asarray(reference(t), dtype=float)
        if y_ref.shape != t.shape or not np.isfinite(y_ref).all():
            raise DataError("the reference must give one finite position [m] per sample time.")
        x0 = self.initial_state(y0, x0)
        pr = self.params
        line = DelayLine(n * cells, g, pr.tau_open, pr.tau_close, self.h)
        Z = np.empty((n + 1, 6))
        Z[0] = np.concatenate([x0, x0[2:4]])
        noise = self._noise(n)
        n_calls = -(-n // per_ctrl)
        compute = np.empty(n_calls)
        statuses = []
        ok, msg = True, ""
        ctrl_cells = per_ctrl * cells
        call = 0
        kern = self._period
        bz, bU, bp, bh, block, bwc = kern.inputs
        bp[:] = self._p
        bh[0], block[0], bwc[0] = self.h, 0.0, self.sensors.omega_c
        out = kern.outputs[0]
        nsub = self.substeps
        gc_was_enabled = gc.isenabled()
        gc.disable()  # a real-time loop does not stop for the garbage collector: step times stay honest
        k = 0
        try:
            for k in range(n):
                zk = Z[k]
                if k % per_ctrl == 0:
                    ym, pam, pbm = self._measure(zk, noise[k])
                    meas = Measurement(t=float(t[k]), y=float(ym), pa=float(pam), pb=float(pbm),
                                       ps=pr.p_supply, y_ref=float(y_ref[k]))
                    if k == 0:
                        controller.reset(meas, reference)
                    t0 = time.perf_counter()
                    command = controller.step(meas)
                    compute[call] = time.perf_counter() - t0
                    statuses.append(getattr(controller, "status", "ok"))
                    call += 1
                    line.write(k * cells, command_rows(command, ctrl_cells), ctrl_cells)
                    if progress is not None:
                        progress(float(t[k]), n * self.Ts)
                bz[:] = zk
                bU[:] = line.fractions(k * nsub, nsub).ravel()
                kern.run()
                if not self._physical_one(out):
                    ok, msg = False, self._diverged((k + 1) * self.Ts)
                    Z[k + 1:] = np.nan
                    break
                Z[k + 1] = out
        except KeyboardInterrupt as exc:     # Ctrl-C / SIGTERM: the samples before it, marked
            from .interrupt import Interrupted
            stop = Interrupted.from_exception(exc)
            m = max(min(k, call * per_ctrl), 0)  # whole samples with their command applied
            Z[m + 1:] = np.nan
            if m >= 1:
                stop.partial = self._result(Z, line.commands, g, cells, m, False,
                                            f"interrupted ({stop.signal}) at t = {m * self.Ts:.4f} s", y_ref=y_ref[:m],
                                            compute_s=compute[:call], statuses=statuses[:call])
                stop.partial.status = "interrupted"
            raise stop from None
        finally:
            if gc_was_enabled:
                gc.enable()
        return self._result(Z, line.commands, g, cells, n, ok, msg, y_ref=y_ref, compute_s=compute[:call],
                            statuses=statuses)
