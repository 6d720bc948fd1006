"""Check data the fit model did not make: a second, separately written qi2019 plant.

The identification fit (:mod:`identification.shooting`, :mod:`identification.problem`) and the
project's exact simulator (:mod:`pneumaopt.simulation`) are both built on the plant's CasADi
expressions (:mod:`pneumaopt.models`).  Logs made with either share their code with the fit.  This
module writes the Qi, Bone & Zhang (2019) plant once more, in plain Python and NumPy, from the
equations, and imports nothing of the models, the simulator, the sensors or the fit: only the
parameter set (numbers) and the log writer (the file format).  Use it to make logs "from a bench
this project did not build" for tests and benchmarks.

The plant (defaults: the same equations as the paper)
-----------------------------------------------------
* State ``y, v, pa, pb`` (position [m], velocity [m/s], chamber pressures [Pa abs]), plus the
  supply droop and, with LuGre friction, the bristle deflection.  Integrated by classical RK4 with a
  FIXED step ``h = Ts / substeps`` (default 20 sub-steps per 1 ms sample, 50 µs); the friction branch
  is fixed during a step; nothing is event-located.
* Valves: valve ``i`` is open at ``t`` when its command was on at ``t − τ_open`` and at
  ``t − τ_close``; the open share of each step is computed exactly (overlap of the step with the
  open intervals), on a grid of 40 points per step.
* Flows (paper eqs. 16–17): filling ``c_choked·Ps`` when ``P/Ps < 0.53`` else
  ``c_fill·√(Ps − P)``; discharging ``c_choked·P`` when ``P0/P < 0.53`` else ``c_dis·(P − P0)``;
  each reversed with a minus sign when the pressure difference reverses; linear (laminar) within
  0.1 % of the upstream pressure, as ISO 6358-1.  The ×17 jump at the choke ratio is kept: a
  fixed-step integrator chatters about it (the exact simulator slides on it), which the fit has to
  live with.
* Chambers: ``dp/dt = n·(R·T·ṁ − p·A·v)/V`` (sign for chamber B reversed), ``V = A·y + V_dead``.
* Friction (eq. 19): moving ``±[Fc + (Fs − Fc)·exp(−(|v|/vs)^δ)] + Cv·v`` per direction, Karnopp
  stick–slip at rest: a resting piston stays at rest while ``−Fs,n ≤ F_net ≤ Fs,p``; a velocity that
  changes sign during a step ends the step at rest; hard inelastic end stops.
* Sensors are applied afterwards to the fine-grid (50 µs) true signals: see :class:`SensorChain`.

Departures (each off by default; :class:`Departures`)
-----------------------------------------------------
``stribeck_exponent``  δ in the Stribeck term (paper: 2).
``lugre``              LuGre friction instead of eq. 19 (Canudas de Wit et al. 1995): bristle
                       state ``z``, ``ż = v − σ0·|v|·z/g(v)``, ``F = σ0·z + σ1·ż + Cv·v`` with
                       ``g(v) = Fc + (Fs − Fc)·exp(−(v/vs)²)`` of the direction of ``v``
                       (``σ0`` = 1e5 N/m, ``σ1`` = 50 N·s/m); no Karnopp logic; its steady state is
                       eq. 19, its pre-sliding and breakaway are not.
``polytropic``         the exponent ``n`` of the chamber law (paper: γ = 1.4; e.g. 1.25 for a chamber
                       that exchanges heat with its walls).
``leak``               a leak from each chamber to atmosphere, ``ṁ = leak·(P − P0)`` [kg/(s·Pa)]
                       (e.g. 3 % of ``c_dis``).
``supply_droop``       the supply pressure sags by ``supply_droop`` [Pa] while a filling valve is
                       open, first-order with ``droop_tau`` [s] (a supply line with resistance).

Sensor chains (:class:`SensorChain`)
------------------------------------
``filter``   ``"none"``; ``"analog1"`` the first-order analog low-pass the fit models;
             ``"discrete1"`` a first-order IIR run at the sampling rate on the sampled pressure
             (``y_k = y_{k−1} + α(x_k − y_{k−1})``, ``α = 1 − exp(−2π·fc·Ts)``: it lags by about half
             a sample less than the analog one, and its response is a staircase); ``"butter2"`` a second-order Butterworth analog
             low-pass (its group delay at low frequency is √2/(2π·fc), 1.41× the first-order one).
``cutoff_hz`` the filter's true cut-off (e.g. 30 % off what the log's header declares).
``delay``    a pure delay of the pressure signals [s] (0–2 ms), on the 50 µs grid.
``pressure_noise`` white noise after the filter [Pa]; ``encoder`` the position quantum [m].
Noise comes from ``numpy.random.PCG64(seed)``: runs are exactly repeatable; a chain is applied to a
stored true run, so many noise seeds cost one simulation.

Logs shaped like a user's (:func:`valve_test`, :func:`free_run`): a clamped valve test of random
20–400 ms mode blocks; a free-piston run of random 5–120 ms mode blocks, 40 % extend / 40 % retract /
20 % closed, with many reversals without a rest, speeds to about 0.6 m/s in −y and 1.1 m/s in +y
(the +y peak from its start at a retracted position with vented chambers: :func:`free_run`).  :func:`write_user_log` writes them with free-text
headers only (no ``# key: value`` metadata: nothing says locked or what filter was used).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from pneumaopt.errors import ConfigError
from pneumaopt.params import load_plant

#: ratio of specific heats and gas constant of air (the paper's values)
GAMMA_AIR = 1.4
R_GAS = 287.0
#: choke ratio of the paper's eqs. 16–17
CHOKE = 0.53
#: laminar band: flows linear in the difference above this pressure ratio
LAMINAR = 0.999
#: fine grid points per step used for the valves' open shares
_FRACTION_POINTS = 40

#: the truth of the check logs: qi2019 with the valve and friction values moved 7–50 % from the
#: paper's Table 1 (with tau_close 2 ms, fs_pos 60 N as a user's bench might have)
TRUTH_CHANGES = {
    "c_fill": 1.9e-6, "c_dis": 5.5e-9, "c_choked": 2.4e-8, "tau_open": 4.2e-3, "tau_close": 2.0e-3,
    "fs_pos": 60.0, "fs_neg": 44.0, "fc_pos": 72.0, "fc_neg": 85.0, "cv_pos": 10.0, "cv_neg": 18.0,
    "vs_pos": 0.30, "vs_neg": 0.42,
}


def truth(**changes):
    """The check logs' truth: the qi2019 preset with :data:`TRUTH_CHANGES` (and ``changes``)."""
    return load_plant("qi2019").replace(**{**TRUTH_CHANGES, **changes})


@dataclasses.dataclass(frozen=True)
class Departures:
    """Documented departures of the plant from the paper's equations (module doc); defaults: none."""

    stribeck_exponent: float = 2.0
    lugre: bool = False
    lugre_sigma0: float = 1.0e5
    lugre_sigma1: float = 50.0
    polytropic: float = GAMMA_AIR
    leak: float = 0.0
    supply_droop: float = 0.0
    droop_tau: float = 0.02

    def describe(self) -> str:
        parts = []
        if self.lugre:
            parts.append(f"LuGre friction (sigma0 {self.lugre_sigma0:g} N/m, sigma1 {self.lugre_sigma1:g} N s/m)")
        if self.stribeck_exponent != 2.0:
            parts.append(f"Stribeck exponent {self.stribeck_exponent:g}")
        if self.polytropic != GAMMA_AIR:
            parts.append(f"polytropic chambers n = {self.polytropic:g}")
        if self.leak:
            parts.append(f"chamber leak {self.leak:.3g} kg/(s Pa)")
        if self.supply_droop:
            parts.append(f"supply droop {self.supply_droop:g} Pa (tau {self.droop_tau:g} s)")
        return ", ".join(parts) or "none"


@dataclasses.dataclass(frozen=True)
class SensorChain:
    """What the bench's sensors do (module doc)."""

    filter: str = "analog1"
    cutoff_hz: float = 95.0
    delay: float = 0.0
    pressure_noise: float = 800.0
    encoder: float = 1e-5
    seed: int = 0

    def __post_init__(self):
        if self.filter not in ("none", "analog1", "discrete1", "butter2"):
            raise ConfigError(f"unknown sensor filter {self.filter!r}; expected none, analog1, discrete1 or butter2.")

    def describe(self) -> str:
        f = "no filter" if self.filter == "none" else f"{self.filter} {self.cutoff_hz:g} Hz"
        return f"{f}, delay {self.delay * 1e3:g} ms, noise {self.pressure_noise:g} Pa, encoder {self.encoder:g} m"


#: the sensor-chain variants of the checks: name -> (chain, the cut-off a header would declare)
CHAINS = {
    "declared": (SensorChain("analog1", 95.0), 95.0),
    "discrete1": (SensorChain("discrete1", 95.0), 95.0),
    "butter2": (SensorChain("butter2", 95.0), 95.0),
    "cutoff-30%": (SensorChain("analog1", 95.0 * 0.7), 95.0),
    "cutoff+30%": (SensorChain("analog1", 95.0 * 1.3), 95.0),
    "delay1ms": (SensorChain("analog1", 95.0, delay=1e-3), 95.0),
    "delay2ms": (SensorChain("analog1", 95.0, delay=2e-3), 95.0),
    "unfiltered": (SensorChain("none", 0.0), 0.0),
}


@dataclasses.dataclass
class TrueRun:
    """A simulated run on the fine grid: ``t`` (n·S+1,), states ``y, v, pa, pb`` on it, the 1 kHz
    commands (n, 4) and modes (n,), the sampling period and the sub-steps per sample."""

    t: np.ndarray
    y: np.ndarray
    v: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    valves: np.ndarray
    modes: np.ndarray
    Ts: float
    substeps: int
    locked: bool

    def sample(self, chain: SensorChain) -> dict:
        """Log columns (``t, mode, v1..v4, y, pa, pb``) through ``chain``."""
        S, n = self.substeps, self.modes.size
        rng = np.random.Generator(np.random.PCG64(chain.seed))
        h = self.Ts / S
        out = {"t": np.arange(n) * self.Ts, "mode": self.modes.astype(np.int64)}
        for i in range(4):
            out[f"v{i + 1}"] = self.valves[:, i].astype(np.int64)
        yq = self.y[0:n * S:S]
        if chain.encoder > 0:
            yq = np.round(yq / chain.encoder) * chain.encoder
        out["y"] = np.clip(yq, 0.0, None)
        shift = int(round(chain.delay / h))
        for name, sig in (("pa", self.pa), ("pb", self.pb)):
            fine = np.concatenate([np.full(shift, sig[0]), sig[: sig.size - shift]]) if shift else sig
            if chain.filter in ("analog1", "butter2"):
                fine = _analog_filter(fine, h, chain.filter, chain.cutoff_hz)
            s = fine[0:n * S:S]
            if chain.filter == "discrete1":
                a = 1.0 - math.exp(-2 * math.pi * chain.cutoff_hz * self.Ts)
                from scipy.signal import lfilter
                s = lfilter([a], [1.0, a - 1.0], s, zi=[(1.0 - a) * s[0]])[0]
            out[name] = s + rng.normal(0.0, chain.pressure_noise, n) if chain.pressure_noise else s
        return out


def _analog_filter(x: np.ndarray, h: float, kind: str, fc: float) -> np.ndarray:
    """An analog low-pass, discretised exactly for a signal held over each fine step (zero-order
    hold on the 50 µs grid), started at rest at the first value."""
    from scipy.signal import cont2discrete, lfilter, lfilter_zi
    w = 2 * math.pi * fc
    if kind == "analog1":
        num, den = [w], [1.0, w]
    else:
        num, den = [w * w], [1.0, math.sqrt(2.0) * w, w * w]
    b, a, _ = cont2discrete((num, den), h, method="zoh")
    b = np.ravel(b)
    zi = lfilter_zi(b, a) * x[0]
    return lfilter(b, a, x, zi=zi)[0]


class AltPlant:
    """The qi2019 plant written from the equations (module doc), simulated at a fixed step.

    params : a qi2019 parameter set (only its numbers are used)
    departures : :class:`Departures`
    Ts, substeps : sampling period [s] and fixed RK4 steps per sample
    """

    def __init__(self, params, departures: Departures | None = None, Ts: float = 1e-3, substeps: int = 20):
        if params.MODEL != "qi2019":
            raise ConfigError(f"AltPlant simulates the qi2019 plant, got a {params.MODEL} parameter set.")
        self.P = {k: float(getattr(params, k)) for k in params.keys()}
        self.dep = departures or Departures()
        self.Ts, self.S = Ts, substeps
        self.h = Ts / substeps

    # ---- the laws ----------------------------------------------------------------------------
    def _fill(self, ps, p):
        """Mass flow supply -> chamber [kg/s] (signed)."""
        P = self.P
        if ps >= p:
            up, dn, sgn = ps, p, 1.0
        else:
            up, dn, sgn = p, ps, -1.0
        if dn < CHOKE * up:
            return sgn * P["c_choked"] * up
        d, dl = up - dn, up * (1.0 - LAMINAR)
        return sgn * P["c_fill"] * (math.sqrt(d) if d >= dl else d / math.sqrt(dl))

    def _dis(self, p, p0):
        """Mass flow chamber -> atmosphere [kg/s] (signed)."""
        P = self.P
        if p >= p0:
            up, dn, sgn = p, p0, 1.0
        else:
            up, dn, sgn = p0, p, -1.0
        if dn < CHOKE * up:
            return sgn * P["c_choked"] * up
        return sgn * P["c_dis"] * (up - dn)

    def _branch(self, v, d):
        """Friction of the moving branch ``d`` (+1/−1) at velocity ``v`` [N]."""
        P, ex = self.P, self.dep.stribeck_exponent
        if d > 0:
            return P["fc_pos"] + (P["fs_pos"] - P["fc_pos"]) * math.exp(-(abs(v) / P["vs_pos"]) ** ex) + P["cv_pos"] * v
        return -(P["fc_neg"] + (P["fs_neg"] - P["fc_neg"]) * math.exp(-(abs(v) / P["vs_neg"]) ** ex)) + P["cv_neg"] * v

    def _g(self, v):
        P = self.P
        if v >= 0:
            return P["fc_pos"] + (P["fs_pos"] - P["fc_pos"]) * math.exp(-(v / P["vs_pos"]) ** 2)
        return P["fc_neg"] + (P["fs_neg"] - P["fc_neg"]) * math.exp(-(v / P["vs_neg"]) ** 2)

    def _rhs(self, s, u, d, locked):
        """Derivative of ``s = [y, v, pa, pb, droop, z]`` for open shares ``u`` and branch ``d``."""
        P, dep = self.P, self.dep
        y, v, pa, pb, dr, z = s
        ps, p0 = P["p_supply"] - dr, P["p_atm"]
        m1, m2 = self._fill(ps, pa), self._dis(pa, p0)
        m3, m4 = self._fill(ps, pb), self._dis(pb, p0)
        ma = u[0] * m1 - u[1] * m2 - dep.leak * (pa - p0)
        mb = u[2] * m3 - u[3] * m4 - dep.leak * (pb - p0)
        va = P["area_a"] * y + P["v_dead_a"]
        vb = P["area_b"] * (P["stroke"] - y) + P["v_dead_b"]
        n, rt = dep.polytropic, R_GAS * P["temperature"]
        vm = 0.0 if locked else v
        dpa = n * (rt * ma - pa * P["area_a"] * vm) / va
        dpb = n * (rt * mb + pb * P["area_b"] * vm) / vb
        ddr = (dep.supply_droop * (u[0] + u[2]) - dr) / dep.droop_tau if dep.supply_droop else 0.0
        fnet = pa * P["area_a"] - pb * P["area_b"] + P["f_ext"]
        dz = 0.0
        if locked:
            acc, dy = 0.0, 0.0
        elif dep.lugre:
            dz = v - dep.lugre_sigma0 * abs(v) * z / self._g(v)
            ff = dep.lugre_sigma0 * z + dep.lugre_sigma1 * dz + (P["cv_pos"] if v >= 0 else P["cv_neg"]) * v
            acc, dy = (fnet - ff) / P["mass"], v
        elif d == 0:
            acc, dy = 0.0, 0.0
        else:
            acc, dy = (fnet - self._branch(v, d)) / P["mass"], v
        return (dy, acc, dpa, dpb, ddr, dz)

    # ---- valves ------------------------------------------------------------------------------
    def open_shares(self, valves: np.ndarray, first: int = 0) -> np.ndarray:
        """((n − first)·S, 4): the share of each fine step from sample ``first`` on that each valve is
        open (timing rule of the module doc)."""
        P = self.P
        n = valves.shape[0]
        m = _FRACTION_POINTS
        tt = (np.arange(first * self.S * m, n * self.S * m) + 0.5) * (self.h / m)
        out = np.zeros(((n - first) * self.S, 4))
        for i in range(4):
            c = valves[:, i].astype(bool)
            ko = np.floor((tt - P["tau_open"]) / self.Ts + 1e-9).astype(np.int64)
            kc = np.floor((tt - P["tau_close"]) / self.Ts + 1e-9).astype(np.int64)
            on = (ko >= 0) & (kc >= 0) & c[np.clip(ko, 0, n - 1)] & c[np.clip(kc, 0, n - 1)]
            out[:, i] = on.reshape(-1, m).mean(axis=1)
        return out

    # ---- simulation --------------------------------------------------------------------------
    def start(self, y0: float, pa0: float | None = None, pb0: float | None = None):
        """An initial state at rest (pressures default to atmospheric)."""
        p0 = self.P["p_atm"]
        return [float(y0), 0.0, float(pa0 if pa0 is not None else p0), float(pb0 if pb0 is not None else p0),
                0.0, 0.0], 0

    def advance(self, state, shares: np.ndarray, locked: bool = False):
        """Integrate from ``state`` = (s, d) over the fine steps whose open shares are ``shares``
        (k, 4); returns the new state and the (k, 4) trajectory ``y, v, pa, pb`` after each step."""
        P, h, dep = self.P, self.h, self.dep
        s, d = list(state[0]), state[1]
        L = P["stroke"]
        fsp, fsn = P["fs_pos"], P["fs_neg"]
        traj = np.empty((shares.shape[0], 4))
        for j in range(shares.shape[0]):
            u = shares[j]
            if not locked and not dep.lugre and d == 0:
                fnet = s[2] * P["area_a"] - s[3] * P["area_b"] + P["f_ext"]
                if fnet > fsp and s[0] < L:
                    d = 1
                elif fnet < -fsn and s[0] > 0.0:
                    d = -1
            k1 = self._rhs(s, u, d, locked)
            k2 = self._rhs([a + 0.5 * h * b for a, b in zip(s, k1)], u, d, locked)
            k3 = self._rhs([a + 0.5 * h * b for a, b in zip(s, k2)], u, d, locked)
            k4 = self._rhs([a + h * b for a, b in zip(s, k3)], u, d, locked)
            s = [a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
            if not locked:
                if not dep.lugre and d != 0 and d * s[1] <= 0.0:
                    s[1], d = 0.0, 0  # the velocity changed sign during the step: at rest (Karnopp)
                if s[0] <= 0.0 and s[1] <= 0.0:
                    s[0], s[1], d = 0.0, 0.0, 0  # inelastic end stop
                elif s[0] >= L and s[1] >= 0.0:
                    s[0], s[1], d = L, 0.0, 0
                if dep.lugre:
                    d = 1 if s[1] > 0 else (-1 if s[1] < 0 else 0)
            traj[j] = s[:4]
        return (s, d), traj

    def run(self, modes, y0: float = 0.3, locked: bool = False, pa0=None, pb0=None) -> TrueRun:
        """Simulate the 1 kHz ``modes`` (1 extend, 2 retract, 3 closed) from rest at ``y0``."""
        modes = np.asarray(modes, dtype=np.int64)
        valves = _valves_of(modes)
        state = self.start(y0, pa0, pb0)
        _, traj = self.advance(state, self.open_shares(valves), locked)
        return self._true_run(state[0], traj, valves, modes, locked)

    def _true_run(self, s0, traj, valves, modes, locked):
        full = np.vstack([np.array(s0[:4])[None, :], traj])
        t = np.arange(full.shape[0]) * self.h
        return TrueRun(t, full[:, 0], full[:, 1], full[:, 2], full[:, 3], valves, modes, self.Ts, self.S, locked)


def _valves_of(modes: np.ndarray) -> np.ndarray:
    table = {1: (1, 0, 0, 1), 2: (0, 1, 1, 0), 3: (0, 0, 0, 0)}
    return np.array([table[int(m)] for m in modes], dtype=np.int8).reshape(-1, 4)


# ---- logs shaped like a user's -----------------------------------------------------------------------
def valve_test_modes(duration: float = 10.0, seed: int = 1, Ts: float = 1e-3) -> np.ndarray:
    """A clamped valve test: random blocks of 20–400 ms, each a mode other than the one before."""
    rng = np.random.Generator(np.random.PCG64(seed))
    n = int(round(duration / Ts))
    out: list[int] = []
    mode = 3
    while len(out) < n:
        mode = int(rng.choice([m for m in (1, 2, 3) if m != mode]))
        out += [mode] * int(rng.integers(20, 401))
    return np.array(out[:n], dtype=np.int64)


def valve_test(plant: AltPlant, duration: float = 10.0, seed: int = 1, y0: float = 0.3) -> TrueRun:
    """The clamped valve test of :func:`valve_test_modes` with the piston held at ``y0``."""
    return plant.run(valve_test_modes(duration, seed, plant.Ts), y0=y0, locked=True)


def free_run(plant: AltPlant, duration: float = 12.0, seed: int = 2, y0: float = 0.08,
             margin: float = 0.07, sweep_speed: float | None = 1.05) -> TrueRun:
    """A free piston driven by random mode blocks of 5–120 ms: 40 % extend, 40 % retract, 20 %
    closed, drawn while simulating; within ``margin`` [m] of a stop (or heading into it at speed)
    the block is the mode that drives back.  Many reversals happen without a rest.

    The run starts at rest at ``y0`` (default 0.08 m, a retracted position) with both chambers at
    atmosphere, a bench just switched on.  Its first block is a sweep: extend until the first sample
    where the speed reaches ``sweep_speed`` [m/s] (about 70 ms from 0.08 m; at most 120 ms), then a
    retract or closed block (drawn 2 : 1, the 40 : 20 of the draw): the extending chamber's pressure
    and the valves' closing delay carry the piston on to about 1.1 m/s before it reverses.  Only
    this start reaches such speeds in +y: once the retracting chamber has been filled, the slow
    exhaust of that chamber (``c_dis``) keeps it at 2–3.5 bar through every later extend, and random
    blocks reach about 0.85 m/s in +y (measured: extend held for 240 ms from 0.06–0.15 m at −0.45
    m/s, 0.75–0.83 m/s), and about 0.6 m/s in −y.  ``sweep_speed=None`` draws the first block like
    the others.  Everything is drawn from one ``PCG64(seed)`` stream: a run is exactly repeatable."""
    rng = np.random.Generator(np.random.PCG64(seed))
    n = int(round(duration / plant.Ts))
    L = plant.P["stroke"]
    state = plant.start(y0)
    s0 = list(state[0])
    modes: list[int] = []
    trajs = []
    # the valves act after their delays: simulate each block once the next block's commands are
    # drawn, so that the fine steps of a block see all commands that reach them
    done = 0  # samples simulated
    after_sweep = False
    if sweep_speed is not None:
        # the sweep, sample by sample (a sample's commands fix its valves: delays > 0)
        while len(modes) < min(120, n):
            modes.append(1)
            state, tr = plant.advance(state, plant.open_shares(_valves_of(np.array(modes)), done))
            trajs.append(tr)
            done = len(modes)
            if done >= 5 and state[0][1] >= sweep_speed:
                break
        after_sweep = True
    while len(modes) < n:
        y, v = state[0][0], state[0][1]
        look = y + 0.08 * v  # where the piston will be in ~80 ms at this speed
        if look < margin:
            mode = 1
        elif look > L - margin:
            mode = 2
        elif after_sweep:
            mode = int(rng.choice([2, 3], p=[2 / 3, 1 / 3]))
        else:
            mode = int(rng.choice([1, 2, 3], p=[0.4, 0.4, 0.2]))
        after_sweep = False
        modes += [mode] * int(rng.integers(5, 121))
        upto = min(len(modes), n)
        valves = _valves_of(np.array(modes[:upto]))
        # the commands drawn so far fix the valves up to upto·Ts (delays > 0): simulate to there
        state, tr = plant.advance(state, plant.open_shares(valves, done))
        trajs.append(tr)
        done = upto
    modes_a = np.array(modes[:n], dtype=np.int64)
    return plant._true_run(s0, np.vstack(trajs), _valves_of(modes_a), modes_a, False)


def write_user_log(path, run: TrueRun, chain: SensorChain, text: list[str]) -> Path:
    """Write ``run`` through ``chain`` as a CSV with free-text header lines only (``text``: lines
    without ``:``, so no metadata is read from them)."""
    from pneumaopt.logs import write_log
    path = Path(path)
    write_log(path, run.sample(chain))
    body = path.read_text()
    head = "".join(f"# {line.replace(':', ' -')}\n" for line in text)
    path.write_text(head + body)
    return path


_RUNS: dict = {}


def true_runs(departures: Departures | None = None, *, valve_s: float = 10.0, free_s: float = 12.0,
              seed: int = 1, params=None, sweep: bool = True) -> tuple[TrueRun, TrueRun]:
    """The clamped valve test and the free run of the check data (simulated once per process).
    ``sweep=False``: the free run without its starting sweep, from rest at mid-stroke (0.3 m),
    its first block drawn like the others (the free runs before the sweep was added)."""
    params = params if params is not None else truth()
    base = (departures, seed, tuple(params.to_vector()))
    plant = AltPlant(params, departures)
    if ("valve", valve_s) + base not in _RUNS:
        _RUNS[("valve", valve_s) + base] = valve_test(plant, valve_s, seed=seed)
    if ("free", free_s, sweep) + base not in _RUNS:
        shape = {} if sweep else {"y0": 0.3, "sweep_speed": None}
        _RUNS[("free", free_s, sweep) + base] = free_run(plant, free_s, seed=seed + 1, **shape)
    return _RUNS[("valve", valve_s) + base], _RUNS[("free", free_s, sweep) + base]


def check_logs(chain: "str | SensorChain" = "declared", *, noise_seed: int = 0, metadata: bool = True,
               declared_cutoff: float | None = None, **run_kw):
    """The two check logs as :class:`~pneumaopt.logs.Log` objects through a sensor chain of
    :data:`CHAINS` (or a :class:`SensorChain`).  With ``metadata`` they carry ``locked: true`` (the
    valve test) and the ``pressure_cutoff_hz`` a header would declare, as a user who wrote them in
    by hand; without, no metadata at all."""
    from pneumaopt.logs import Log
    if isinstance(chain, str):
        sc, declared = CHAINS[chain]
    else:
        sc, declared = chain, chain.cutoff_hz
    if declared_cutoff is not None:
        declared = declared_cutoff
    runs = true_runs(**run_kw)
    out = []
    for j, (run, name) in enumerate(zip(runs, ("alt_valve_clamped.csv", "alt_free_run.csv"))):
        cols = run.sample(dataclasses.replace(sc, seed=1000 * noise_seed + j))
        meta = {}
        if metadata:
            meta = {"pressure_cutoff_hz": repr(float(declared))}
            if run.locked:
                meta["locked"] = "true"
        out.append(Log.from_columns(cols, meta=meta, path=name))
    return out
