"""The DVMPC prediction (seed 001 Algorithm 1) and the move-blocked mode search, fast and reference.

Prediction
----------
Algorithm 1 predicts with explicit Euler steps of the sampling period ``Ts`` from the measured
position and pressures and the backward-difference velocity.  The step is generated from the plant's
symbolic model (``PlantModel.xdot``, the same expressions the simulator integrates), with two
additions that keep an explicit step physical: a predicted velocity that changes sign within a step
ends the step at rest (eq. 19's rest case — without it the 80 N Coulomb friction of Table 1 flips the
predicted velocity every step), and the hard end stops.  Valve openings over the horizon follow the
delays of DESIGN §3.3 on the sample grid: at prediction step ``i`` valve q is open when the mode
commanded ``d_open`` samples earlier and the one ``d_close`` samples earlier both open it, with the
modes before ``t_k`` taken from the commands already sent.

Search
------
Sequences of ``n_moves`` modes, each held for ``n_delta`` samples (``Np = n_moves·n_delta``); cost
(30) in mm: ``Σ e² + λ1·Σ j·Ts·|e| + λ2·N_psps`` with ``e = y_d(t_{k+j}) − ŷ(t_{k+j})``,
``j = 1..Np``; ``N_psps`` (31)–(32) counts the switches between consecutive modes of the sequence
*including* the switch from the mode applied over the previous sample (the printed index range of
(31) is off by one; counting the first switch makes PSPS measure what SPS measures).  Constraint (38):
``V(t_{k+Np}) < V(t_k)`` or ``V(t_{k+Np}) < V_threshold`` with ``V = e² + d·ė²`` [mm²].  When no
sequence satisfies it the best unconstrained sequence is returned, flagged as a fallback.

The sorted depth-first search predicts the three children of a node, explores them cheapest first
(on equal cost the previous mode first — no switch for nothing — then the lower mode) and prunes a child whose partial cost is not below the best feasible cost found so far.  This is
exact — every term is non-negative and accumulates along the horizon — and before any feasible leaf
is found nothing is pruned, so the fallback is exact too.

Two implementations with identical arithmetic order: the fast path, C compiled once per plant model
(the generated prediction step plus ``csrc/dvmpc_search.c``), and the reference path in Python over
CasADi functions, used where no compiler exists and as the oracle the fast path is tested against.
"""
from __future__ import annotations

import ctypes
import dataclasses
from functools import lru_cache
from importlib import resources

import casadi as ca
import numpy as np

from ..models import PlantModel, get_model
from ..native import _build, generate_source, native_enabled
from .base import BackwardDifference, ControllerBase

#: valve openings of the modes (index 0 unused)
_VALVES = np.array([[0, 0, 0, 0], [1, 0, 0, 1], [0, 1, 1, 0], [0, 0, 0, 0]], dtype=float)
MAX_MOVES = 10
MAX_PLAN = 4096


def build_pred_step(model: PlantModel, valves=None, name: str = "pred_step") -> ca.Function:
    """``pred_step(x, u, p, ts) -> x_next``: one Euler step of Algorithm 1 (see module doc).

    With ``valves`` (four 0/1) the openings are fixed in the expressions instead — CasADi then drops
    the flows of closed valves — and the function is ``pred_step(x, p, ts)``."""
    x, p, ts = model.x, model.p, ca.SX.sym("ts")
    u = model.u if valves is None else ca.DM(np.asarray(valves, dtype=float))
    P = model.P
    xn = x + ts * model.xdot(x, u, p)
    v_next = ca.if_else(x[1] * xn[1] < 0, 0.0, xn[1])
    below, above = xn[0] < 0, xn[0] > P["stroke"]
    v_next = ca.if_else(ca.logic_or(ca.logic_and(below, v_next < 0), ca.logic_and(above, v_next > 0)), 0.0, v_next)
    y_next = ca.if_else(below, 0.0, ca.if_else(above, P["stroke"], xn[0]))
    out = ca.vertcat(y_next, v_next, xn[2], xn[3])
    if valves is None:
        return ca.Function(name, [x, u, p, ts], [out], ["x", "u", "p", "ts"], ["x_next"])
    return ca.Function(name, [x, p, ts], [out], ["x", "p", "ts"], ["x_next"])


@dataclasses.dataclass(frozen=True)
class SearchProblem:
    """One horizon problem (all SI but ``v_now``/``v_threshold`` in mm², as the paper's (38)).

    n_moves, n_delta : blocks and samples per block;  d_open, d_close : valve delays [samples]
    ts : sampling period [s];  lambda1, lambda2 : weights of PITAE and PSPS;  d : weight of ė² in V [s²]
    v_threshold : [mm²];  lyapunov : enforce (38);  prune : sorted DFS (False: enumerate all)
    x0 : [y, v̂, pa, pb];  hist : modes applied at t_{k−H}..t_{k−1} (H ≥ both delays)
    yref : y_d at t_{k+1}..t_{k+Np} [m];  v_now : V(t_k) [mm²];  yref_end, vref_end : y_d, ẏ_d at t_{k+Np}
    """

    n_moves: int
    n_delta: int
    d_open: int
    d_close: int
    ts: float
    lambda1: float
    lambda2: float
    d: float
    v_threshold: float
    lyapunov: bool
    prune: bool
    x0: np.ndarray
    hist: np.ndarray
    yref: np.ndarray
    v_now: float
    yref_end: float
    vref_end: float

    @property
    def last_mode(self) -> int:
        return int(self.hist[-1]) if len(self.hist) else 3


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """seq : chosen modes per block;  cost : its cost (30);  feasible : (38) holds;
    nodes : predicted blocks;  fallback : no sequence satisfied (38)."""

    seq: tuple
    cost: float
    feasible: bool
    nodes: int
    fallback: bool


def _switches(a: int, b: int) -> int:
    if a == b:
        return 0
    return 4 if {a, b} == {1, 2} else 2


@lru_cache(maxsize=None)
def _horizon_fn(model_name: str, n: int) -> ca.Function:
    """``X = horizon(x0, U, p, ts)``: n prediction steps with valve openings U (4 × n)."""
    step = build_pred_step(get_model(model_name))
    x, U = ca.MX.sym("x", 4), ca.MX.sym("U", 4, n)
    p, ts = ca.MX.sym("p", step.size1_in(2)), ca.MX.sym("ts")
    return ca.Function("horizon", [x, U, p, ts], [step.mapaccum(n)(x, U, ca.repmat(p, 1, n), ca.repmat(ts, 1, n))])


def evaluate_plan(model_name: str, pr: SearchProblem, plan, p) -> tuple[float, bool]:
    """Cost (30) and whether (38) holds for a mode ``plan`` given per prediction step (length Np),
    evaluated directly on the whole predicted horizon: the common yardstick for every solver."""
    np_ = pr.n_moves * pr.n_delta
    plan = np.asarray(plan, dtype=int)
    full = np.concatenate([np.asarray(pr.hist, dtype=int), plan])
    idx = len(pr.hist) + np.arange(np_)
    U = _VALVES[full[idx - pr.d_open]] * _VALVES[full[idx - pr.d_close]]
    X = np.array(_horizon_fn(model_name, np_)(pr.x0, U.T, p, pr.ts))
    e = (np.asarray(pr.yref[:np_]) - X[0]) * 1e3
    modes = np.concatenate([[pr.last_mode], plan])
    sw = sum(_switches(int(a), int(b)) for a, b in zip(modes[:-1], modes[1:]))
    j = np.arange(1, np_ + 1)
    cost = float(np.sum(e ** 2) + pr.lambda1 * np.sum(j * pr.ts * np.abs(e)) + pr.lambda2 * sw / (4 * np_ * pr.ts))
    ee, eed = (pr.yref_end - X[0, -1]) * 1e3, (pr.vref_end - X[1, -1]) * 1e3
    v_end = ee * ee + pr.d * eed * eed
    return cost, bool(not pr.lyapunov or v_end < pr.v_now or v_end < pr.v_threshold)


class ReferenceSearch:
    """The search in Python over CasADi functions (one CasADi call per predicted block)."""

    compiled = False

    def __init__(self, model_name: str):
        self.model = get_model(model_name)
        self.step = build_pred_step(self.model)
        self._blocks = {}

    def _block_fn(self, n):
        if n not in self._blocks:
            acc = self.step.mapaccum(n)
            x, U, p, ts = ca.MX.sym("x", 4), ca.MX.sym("U", 4, n), ca.MX.sym("p", self.model.p.numel()), ca.MX.sym("ts")
            self._blocks[n] = ca.Function("block", [x, U, p, ts], [acc(x, U, ca.repmat(p, 1, n), ca.repmat(ts, 1, n))])
        return self._blocks[n]

    def solve(self, pr: SearchProblem, p: np.ndarray) -> SearchResult:
        nh = len(pr.hist)
        np_ = pr.n_moves * pr.n_delta
        plan = np.zeros(nh + np_, dtype=int)
        plan[:nh] = pr.hist
        block = self._block_fn(pr.n_delta)
        psps = pr.lambda2 / (4.0 * np_ * pr.ts)
        weights = pr.lambda1 * (np.arange(1, np_ + 1) * pr.ts)
        st = {"nodes": 0, "best": None, "any": None}
        cur = [0] * pr.n_moves

        def run_block(m, mode, x0):
            i0 = m * pr.n_delta
            plan[nh + i0: nh + i0 + pr.n_delta] = mode
            idx = np.arange(i0, i0 + pr.n_delta)
            U = _VALVES[plan[nh + idx - pr.d_open]] * _VALVES[plan[nh + idx - pr.d_close]]
            X = np.array(block(x0, U.T, p, pr.ts))
            e = (pr.yref[idx] - X[0]) * 1e3
            # the same order of accumulation as the C code
            acc = 0.0
            for j in range(pr.n_delta):
                acc += e[j] * e[j] + weights[i0 + j] * abs(e[j])
            return acc, X[:, -1]

        def leaf(x, cost):
            feasible = True
            if pr.lyapunov:
                e = (pr.yref_end - x[0]) * 1e3
                ed = (pr.vref_end - x[1]) * 1e3
                v_end = e * e + pr.d * ed * ed
                feasible = v_end < pr.v_now or v_end < pr.v_threshold
            if st["any"] is None or cost < st["any"][0]:
                st["any"] = (cost, tuple(cur))
            if feasible and (st["best"] is None or cost < st["best"][0]):
                st["best"] = (cost, tuple(cur))

        def dfs(m, prev, x, partial):
            if m == pr.n_moves:
                leaf(x, partial)
                return
            kids = {}
            for k in (1, 2, 3):
                c, xk = run_block(m, k, x)
                kids[k] = (partial + c + psps * _switches(prev, k), xk)
                st["nodes"] += 1
            # cheapest first; ties: keep the previous mode (no switch), then the lower mode
            order = sorted((1, 2, 3), key=lambda k: (kids[k][0], k != prev, k))
            for k in order:
                if pr.prune and st["best"] is not None and kids[k][0] >= st["best"][0]:
                    break
                cur[m] = k
                plan[nh + m * pr.n_delta: nh + (m + 1) * pr.n_delta] = k
                dfs(m + 1, k, kids[k][1], kids[k][0])

        dfs(0, pr.last_mode, np.asarray(pr.x0, dtype=float), 0.0)
        if st["best"] is not None:
            return SearchResult(st["best"][1], float(st["best"][0]), True, st["nodes"], False)
        return SearchResult(st["any"][1], float(st["any"][0]), False, st["nodes"], True)


class CompiledSearch:
    """The search in C (see ``csrc/dvmpc_search.c``), called through ctypes on persistent buffers."""

    compiled = True

    def __init__(self, lib: ctypes.CDLL):
        self._fn = lib.dv_solve
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p] * 8
        self._ints = np.zeros(8, dtype=np.int64)
        self._reals = np.zeros(8)
        self._p = np.zeros(64)
        self._x0 = np.zeros(4)
        self._hist = np.zeros(MAX_PLAN, dtype=np.int64)
        self._yref = np.zeros(MAX_PLAN)
        self._seq = np.zeros(MAX_MOVES, dtype=np.int64)
        self._out = np.zeros(4)
        bufs = (self._ints, self._reals, self._p, self._x0, self._hist, self._yref, self._seq, self._out)
        self._ptrs = [ctypes.c_void_p(b.ctypes.data) for b in bufs]
        self._lib = lib

    def solve(self, pr: SearchProblem, p: np.ndarray) -> SearchResult:
        nh, np_ = len(pr.hist), pr.n_moves * pr.n_delta
        if not (1 <= pr.n_moves <= MAX_MOVES and nh + np_ <= MAX_PLAN and len(p) <= self._p.size):
            raise ValueError(f"the search handles n_moves <= {MAX_MOVES} and history + horizon <= {MAX_PLAN} "
                             f"samples; got n_moves {pr.n_moves}, horizon {np_}, history {nh}")
        ints, reals = self._ints, self._reals
        ints[0], ints[1], ints[2], ints[3] = pr.n_moves, pr.n_delta, pr.d_open, pr.d_close
        ints[4], ints[5], ints[6], ints[7] = nh, pr.lyapunov, pr.prune, pr.last_mode
        reals[0], reals[1], reals[2], reals[3] = pr.ts, pr.lambda1, pr.lambda2, pr.d
        reals[4], reals[5], reals[6], reals[7] = pr.v_threshold, pr.v_now, pr.yref_end, pr.vref_end
        self._p[:len(p)] = p
        self._x0[:] = pr.x0
        self._hist[:nh] = pr.hist
        self._yref[:np_] = pr.yref[:np_]
        if self._fn(*self._ptrs) != 0:
            raise ValueError("dv_solve rejected the problem: each valve delay must be covered by the history")
        out = self._out
        return SearchResult(tuple(self._seq[:pr.n_moves].tolist()), float(out[0]), bool(out[1]),
                            int(out[2]), bool(out[3]))


def search_functions(model_name: str) -> list:
    """The CasADi functions ``csrc/dvmpc_search.c`` calls, in the order they are generated before it.

    Under the three modes the delayed openings are always one of the modes' own patterns (a valve
    is open only where the two delayed commands agree), so one specialised step per pattern.  The C
    export (:mod:`pneumaopt.export`) inlines the same functions and the same search text."""
    model = get_model(model_name)
    return [build_pred_step(model, _VALVES[m], f"pred_step{m}") for m in (1, 2, 3)]


def search_source(functions) -> str:
    """The text of ``csrc/dvmpc_search.c`` preceded by the work-size defines it needs for ``functions``."""
    search = resources.files("pneumaopt.controllers").joinpath("csrc/dvmpc_search.c").read_text()
    defines = (f"#define PRED_SZ_W {max(s.sz_w() for s in functions)}\n"
               f"#define PRED_SZ_IW {max(s.sz_iw() for s in functions)}\n")
    return defines + search


def _c_source(model_name: str) -> str:
    steps = search_functions(model_name)
    return generate_source(steps, f"{model_name}_pred") + "\n" + search_source(steps)


@lru_cache(maxsize=None)
def searcher(model_name: str, native: bool | None = None):
    """The mode search for a plant model: compiled where possible, else the reference path."""
    use = native_enabled() if native is None else native
    if use:
        path = _build(_c_source(model_name), f"{model_name}_dvmpc")
        if path is not None:
            return CompiledSearch(ctypes.CDLL(str(path)))
    return ReferenceSearch(model_name)


# ---- the controllers built on the search ------------------------------------------------------------
def delay_samples(tau: float, period: float) -> int:
    """A valve delay [s] in whole samples of ``period`` (rounded up: the command must have acted)."""
    return int(np.ceil(tau / period - 1e-9))


def zoh_samples(params, period: float) -> int:
    """The zero-order hold ``max(τ_open, τ_close)`` of seed 001 §3.2 in whole samples (at least 1)."""
    return max(1, delay_samples(params.tau_open, period), delay_samples(params.tau_close, period))


class ModeMPC(ControllerBase):
    """Shared part of DVMPC1 and DVMPC2: velocity estimate, history of applied modes, reference
    preview, the zero-order hold and the call of the search.  ``native``: force the compiled (True)
    or the reference (False) search; by default compiled where a C compiler exists.

    Zero-order hold (seed 001 §3.2): a newly commanded mode is held for ``max(τ_open, τ_close)``
    (rounded up to whole samples) before the search may change it, so that every commanded valve
    state really takes effect; during the hold ``step`` only updates its estimates (status "hold").
    Reference: the search uses ``y_d(t_{k+j})`` from the reference function given to ``reset`` (the
    trajectory is known in advance, as in the seed's experiments); without one, the current
    reference is held over the horizon.  ``ẏ_d`` in V is the backward difference of the reference.
    """

    def __init__(self, params, settings=None, *, native=None):
        super().__init__(params, settings)
        period = self.period
        self._p = params.to_vector()
        self._ts = period
        self.d_open, self.d_close = delay_samples(params.tau_open, period), delay_samples(params.tau_close, period)
        # the hold covers both delays, and so does the history of applied modes the search needs
        self.hold_samples = self._n_hist = zoh_samples(params, period)
        self._search = self._make_search(params, native)
        self._vel = BackwardDifference(period)
        self.last_result: SearchResult | None = None
        self.last_problem: SearchProblem | None = None

    def _make_search(self, params, native):
        """The horizon solver: the move-blocked sorted DFS (a subclass may solve otherwise)."""
        return searcher(params.MODEL, native)

    @property
    def compiled(self) -> bool:
        return self._search.compiled

    def reset(self, measurement, reference=None) -> None:
        super().reset(measurement, reference)
        self._vel.reset(measurement.y)
        self._reference = reference
        self._ref_span = (0, 0)
        if reference is not None:  # sample a long stretch now, so that step() rarely has to
            k0 = int(round(measurement.t / self._ts))
            self._ref_span = (k0, k0 + 65536)
            self._ref_cache = np.asarray(reference(self._ts * np.arange(k0, k0 + 65536)), dtype=float)
        self._hist = np.full(self._n_hist, 3, dtype=np.int64)
        self._hold = 0
        self._mode = 3
        self._yref_prev = measurement.y_ref
        self.last_result = None

    def _preview(self, t: float, y_ref: float, n: int) -> np.ndarray:
        """``y_d`` at the next ``n`` sample times; the reference is sampled in chunks on the sample
        grid and cached (evaluating it 128 times per step would cost more than the search)."""
        if self._reference is None:
            return np.full(n, y_ref)
        k = int(round(t / self._ts))
        lo, hi = self._ref_span
        if k + 1 < lo or k + n + 1 > hi:
            lo, hi = k + 1, k + 1 + max(4 * n, 65536)
            self._ref_cache = np.asarray(self._reference(self._ts * np.arange(lo, hi)), dtype=float)
            self._ref_span = (lo, hi)
        return self._ref_cache[k + 1 - lo: k + 1 - lo + n]

    def _push(self, mode: int) -> int:
        self._hist[:-1] = self._hist[1:]
        self._hist[-1] = mode
        return mode

    def _mpc_step(self, m, n_moves, n_delta, lambda1, lambda2, d, v_threshold, lyapunov) -> int:
        v_hat = self._vel(m.y)
        vref_now = (m.y_ref - self._yref_prev) / self._ts
        self._yref_prev = m.y_ref
        if self._hold > 0:
            self._hold -= 1
            self.status = "hold"
            return self._push(self._mode)
        np_ = n_moves * n_delta
        yref = self._preview(m.t, m.y_ref, np_)
        e_now, ed_now = (m.y_ref - m.y) * 1e3, (vref_now - v_hat) * 1e3
        vref_end = (yref[-1] - yref[-2]) / self._ts if np_ >= 2 else 0.0
        pr = SearchProblem(n_moves, n_delta, self.d_open, self.d_close, self._ts, lambda1, lambda2, d, v_threshold,
                           lyapunov, True, np.array([m.y, v_hat, m.pa, m.pb]), self._hist.copy(), yref,
                           e_now * e_now + d * ed_now * ed_now, float(yref[-1]), vref_end)
        res = self._search.solve(pr, self._p)
        self.last_problem = pr
        self.last_result = res
        mode = int(res.seq[0])
        self.status = "fallback" if res.fallback else "ok"
        if mode != self._mode:
            self._hold = self.hold_samples - 1
        self._mode = mode
        return self._push(mode)
