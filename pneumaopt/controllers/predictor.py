"""The DVMPC prediction (Qi, Bone & Zhang 2019, Algorithm 1) and the move-blocked mode search, fast and reference.

Prediction
----------
Algorithm 1 predicts with explicit Euler steps of the sampling period ``Ts`` from the measured
position and pressures and the backward-difference velocity.  The step is generated from the plant's
symbolic model (``PlantModel.xdot``, the same expressions the simulator integrates), with two
additions that keep an explicit step physical: a predicted velocity that changes sign within a step
ends the step at rest (eq. 19's rest case — without it the 80 N Coulomb friction of Table 1 flips the
predicted velocity every step), and the hard end stops.  Valve openings over the horizon follow the
delays of docs/design.md §3.3 on the sample grid: at prediction step ``i`` valve q is open when the mode
commanded ``d_open`` samples earlier and the one ``d_close`` samples earlier both open it, with the
modes before ``t_k`` taken from the commands already sent.

Search
------
Sequences of ``n_moves`` modes of the mode set (``modes = 3``: Qi, Bone & Zhang's (2019) eq. 1; ``modes = 7``: those
plus the four single-valve modes, :data:`pneumaopt.valves.MODE_VALVES`), each held for ``n_delta`` samples (``Np = n_moves·n_delta``); cost
(30) in mm: ``Σ e² + λ1·Σ j·Ts·|e| + λ2·N_psps`` with ``e = y_d(t_{k+j}) − ŷ(t_{k+j})``,
``j = 1..Np``; ``N_psps`` (31)–(32) counts the switches between consecutive modes of the sequence
*including* the switch from the mode applied over the previous sample (the printed index range of
(31) is off by one; counting the first switch makes PSPS measure what SPS measures); a switch counts
the valves whose command changes (eq. 32's 0/2/4 for the three modes, 1 for e.g. mode 1 -> v1 alone).  Constraint (38):
``V(t_{k+Np}) < V(t_k)`` or ``V(t_{k+Np}) < V_threshold`` with ``V = e² + d·ė²`` [mm²].  When no
sequence satisfies it the best unconstrained sequence is returned, flagged as a fallback.

The search is depth first and exact (its answer is the one of enumerating every sequence; the
proofs are in ``docs/dvmpc7.md``): it starts from an incumbent (the previous step's plan, when given
as ``hint``), predicts the children of a node together and stops predicting a child once its
partial cost reaches the best feasible cost (every term is non-negative and accumulates along the
horizon), adds to a child's key the cost of the first ``lookahead`` samples after its block — they
depend on no later mode, because of the valve delays and the integrator chain from the valves to the
position (:func:`position_lag`) — and explores children cheapest key first (on equal keys the
previous mode first — no switch for nothing — then the lower mode).  Where the plant model supplies
flow and friction bounds (:meth:`~pneumaopt.models.base.PlantModel.reach_bounds`; both plants do), a
reachable-set bound (:class:`ReachBound`) adds a lower bound of the rest of the cost to the key and
certifies subtrees in which no sequence can satisfy (38); below a certified node the search prunes
on the best cost of *all* leaves, elsewhere on the best feasible cost, so the fallback (no feasible
sequence) is exact too without evaluating every sequence.  ``budget`` (predicted nodes; 0 = none) is a
safety net: a search stopped by it returns its best feasible answer so far, flagged ``stopped``; if it
had none, a second search over all sequences, pruned on their own best cost (and with its own
budget), gives the fallback — the exact unconstrained optimum when that search completes; only the
proof that no sequence satisfies (38) was cut short.

Two implementations with identical arithmetic order: the fast path, C compiled once per plant model
(the generated prediction step plus ``csrc/dvmpc_search.c``), and the reference path in Python over
CasADi functions, used where no compiler exists and as the oracle the fast path is tested against.
"""
from __future__ import annotations

import ctypes
import struct
import dataclasses
import math
from functools import lru_cache
from importlib import resources

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..models import PlantModel, get_model
from ..native import CFLAGS, _build, generate_source, isa_flags, native_enabled
from ..valves import MODE_SETS, VALVE_TABLE, mode_and, mode_switches
from .base import BackwardDifference, ControllerBase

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
    v_threshold : [mm²];  lyapunov : enforce (38);  prune : 1 (True) the search, 0 (False) enumerate all,
    2 the plain sorted DFS (children predicted whole, no lookahead bound: the benchmark's baseline)
    x0 : [y, v̂, pa, pb];  hist : modes applied at t_{k−H}..t_{k−1} (H ≥ both delays)
    yref : y_d at t_{k+1}..t_{k+Np} [m];  v_now : V(t_k) [mm²];  yref_end, vref_end : y_d, ẏ_d at t_{k+Np}
    n_modes : the mode set, 3 or 7;  hint : a sequence evaluated first as the incumbent (or None)
    budget : stop after this many predicted nodes (0: never) and flag the answer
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
    prune: int
    x0: np.ndarray
    hist: np.ndarray
    yref: np.ndarray
    v_now: float
    yref_end: float
    vref_end: float
    n_modes: int = 3
    hint: tuple | None = None
    budget: int = 0

    @property
    def last_mode(self) -> int:
        return int(self.hist[-1]) if len(self.hist) else 3


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """seq : chosen modes per block;  cost : its cost (30);  feasible : (38) holds;
    nodes : predicted blocks (started);  fallback : no sequence satisfied (38);
    stopped : the node budget ended the search (the answer is the best found, not proven optimal)."""

    seq: tuple
    cost: float
    feasible: bool
    nodes: int
    fallback: bool
    stopped: bool = False


_switches = mode_switches

_PROBLEM_FIELDS = tuple(f.name for f in dataclasses.fields(SearchProblem))
_RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(SearchResult))


def _fast(cls, names, values):
    """An instance of the frozen dataclass ``cls`` with its fields ``names`` set to ``values``, without
    the generated ``__init__``: that sets the fields one ``object.__setattr__`` at a time (6 µs for
    SearchProblem's 20, against about 1 µs here), and the controllers build one problem and one
    result per step, each a few per cent of a step.  Neither class has a ``__post_init__``; equality,
    ``repr`` and ``dataclasses.replace`` read the same fields."""
    obj = object.__new__(cls)
    obj.__dict__.update(zip(names, values))
    return obj


def position_lag(model: PlantModel) -> int:
    """The number of prediction steps ``r`` between a valve opening and the first predicted position
    that depends on it: ``y(x_{i+1})`` depends on ``u_{i−r}`` and on no later opening.  Found from the
    structural sparsity of the prediction step (for the Euler step of a pneumatic model, valves ->
    pressures -> velocity -> position: r = 2).  The search's lookahead bound rests on it."""
    step = build_pred_step(model)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 4)
    xn = step(x, u, model.p, ca.SX.sym("ts"))
    jx = np.array(ca.DM(ca.jacobian(xn, x).sparsity(), 1)).astype(bool)
    ju = np.array(ca.DM(ca.jacobian(xn, u).sparsity(), 1)).astype(bool)
    dep = ju.copy()  # dep[s, q]: component s of x_{i+1} depends on u_{i-r} (r = 0 now)
    for r in range(4):
        if dep[0].any():
            return r
        dep = (jx.astype(int) @ dep.astype(int)) > 0
    return 4 if dep[0].any() else 8  # no dependence within 4 steps: no valve ever moves it (bound stays exact)


#: pieces of the terminal-position range in the reachable-set bound's coupled bound (``dv_couple``);
#: 0: the boxes alone
COUPLE_PIECES = 12
#: the coupled bound is computed from states with at most this many samples left (at the paper's size
#: every child's but the root's): with these and COUPLE_PIECES the largest recorded searches cost the
#: fewest instructions (docs/dvmpc7.md, "The coupled bound's window")
COUPLE_WINDOW = 96
#: at most this many samples in the coupled bound (DV_COUPLE_MAX); its pieces at most
#: (DV_COUPLE_PIECES_MAX) and the narrowest piece it halves [m] (DV_COUPLE_RES)
COUPLE_MAX, COUPLE_PIECES_MAX, COUPLE_RES = 128, 64, 1e-6

#: the order of the reachable-set bound's constants (``csrc/dvmpc_search.c``, enum DV_RC_*)
REACH_CONSTANTS = ("area_a", "area_b", "v_dead_a", "v_dead_b", "stroke", "mass", "f_ext", "k", "gamma",
                   "m_in", "p_in", "m_in_hi", "kappa", "p_out", "kappa_lo", "f_lo_pos", "f_lo_neg", "slope_pos",
                   "slope_neg", "fs_pos", "fs_neg", "m_in_dis", "p_fill_rev")


@lru_cache(maxsize=None)
def reach_constants(model_name: str) -> ca.Function | None:
    """``dv_reach_consts(p) -> c``: the constants of the search's reachable-set bound
    (:data:`REACH_CONSTANTS`; ``k`` = γ·R·T), built from the plant model's geometry and its
    :meth:`~pneumaopt.models.base.PlantModel.reach_bounds`; ``None`` when the plant supplies no
    bounds (the search then prunes without the certificate, as before)."""
    from ..models.base import GAMMA, R_AIR, PlantModel
    model = get_model(model_name)
    P = model.P
    bounds = model.reach_bounds(P)
    # the bound's proof reads the chamber, force and friction laws of the base class: a plant that
    # replaces one of them gets no certificate (the search stays exact without it)
    shared = ("volumes", "net_force", "pressure_rates", "friction_eq19", "_rhs")
    if bounds is None or any(getattr(type(model), f) is not getattr(PlantModel, f) for f in shared):
        return None
    fsp, fsn = model.static_band(P)
    # the one-valve bounds are optional: without them the general ones (m_in; no pressure without outflow)
    one_valve = [bounds.get("m_in_dis", bounds["m_in"]), bounds.get("p_fill_rev", -ca.inf)]
    out = [P["area_a"], P["area_b"], P["v_dead_a"], P["v_dead_b"], P["stroke"], P["mass"], P["f_ext"],
           GAMMA * R_AIR * P["temperature"], ca.SX(GAMMA)] + [bounds[k] for k in REACH_CONSTANTS[9:-4]] + [fsp, fsn] \
        + one_valve
    return ca.Function("dv_reach_consts", [model.p], [ca.vertcat(*out)], ["p"], ["c"])


@lru_cache(maxsize=None)
def reach_friction(model_name: str) -> ca.Function:
    """``dv_friction(v, p) -> f``: the friction opposing motion at v[0] > 0 (``friction_moving(v, +1)``)
    and at v[1] < 0 (``−friction_moving(v, −1)``) [N], for the reachable-set bound's velocity step."""
    model = get_model(model_name)
    v = ca.SX.sym("v", 2)
    f = ca.vertcat(model.friction_moving(v[0], 1, model.P), -model.friction_moving(v[1], -1, model.P))
    return ca.Function("dv_friction", [v, model.p], [f], ["v", "p"], ["f"])


@lru_cache(maxsize=None)
def reach_friction_split(model_name: str) -> tuple:
    """``dv_friction_up(v, p)`` and ``dv_friction_dn(v, p)``: the two outputs of :func:`reach_friction`, each
    alone (the same expressions, so the same operations and the same numbers), for the C search: where a
    velocity box moves one way, its step needs the friction at two speeds of one direction, and the
    two-output function would evaluate the other direction's law (an ``exp``) for nothing."""
    model = get_model(model_name)
    v = ca.SX.sym("v")
    up = ca.Function("dv_friction_up", [v, model.p], [model.friction_moving(v, 1, model.P)], ["v", "p"], ["f"])
    dn = ca.Function("dv_friction_dn", [v, model.p], [-model.friction_moving(v, -1, model.P)], ["v", "p"], ["f"])
    return up, dn


def lookahead_samples(lag: int, d_open: int, d_close: int) -> int:
    """Samples after a block whose predicted positions depend on no later mode: ``e_i`` depends on the
    openings up to ``u_{i−r}``, and ``u_t`` on the modes commanded at ``t − d_open`` and ``t − d_close``,
    so on nothing after ``i − r − min(d_open, d_close)``."""
    return lag + min(d_open, d_close)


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
    plan = np.asarray(plan, dtype=int)
    X = np.array(_horizon_fn(model_name, pr.n_moves * pr.n_delta)(pr.x0, _plan_openings(pr, plan).T, p, pr.ts))
    return _plan_cost(pr, plan, X)


def evaluate_plans(model_name: str, pr: SearchProblem, plans, p) -> list[tuple[float, bool]]:
    """:func:`evaluate_plan` for each of ``plans`` (as in an enumeration), with one call of the horizon
    mapped over the plans: the same operations per plan, so the same results to the bit, without a
    CasADi call per plan."""
    plans = [np.asarray(plan, dtype=int) for plan in plans]
    np_ = pr.n_moves * pr.n_delta
    U = np.hstack([_plan_openings(pr, plan).T for plan in plans])
    X = np.array(_horizon_map(model_name, np_, len(plans))(pr.x0, U, p, pr.ts))
    return [_plan_cost(pr, plan, np.ascontiguousarray(X[:, i * np_:(i + 1) * np_])) for i, plan in enumerate(plans)]


@lru_cache(maxsize=None)
def _horizon_map(model_name: str, n: int, count: int) -> ca.Function:
    return _horizon_fn(model_name, n).map(count)


def _plan_openings(pr: SearchProblem, plan: np.ndarray) -> np.ndarray:
    """The valve openings (Np × 4) a plan gives after the delays, the history before it."""
    np_ = pr.n_moves * pr.n_delta
    full = np.concatenate([np.asarray(pr.hist, dtype=int), plan])
    idx = len(pr.hist) + np.arange(np_)
    return VALVE_TABLE[full[idx - pr.d_open]] * VALVE_TABLE[full[idx - pr.d_close]]


def _plan_cost(pr: SearchProblem, plan: np.ndarray, X: np.ndarray) -> tuple[float, bool]:
    np_ = pr.n_moves * pr.n_delta
    e = (np.asarray(pr.yref[:np_]) - X[0]) * 1e3
    modes = np.concatenate([[pr.last_mode], plan])
    sw = sum(_switches(int(a), int(b)) for a, b in zip(modes[:-1], modes[1:]) if a != b)  # a mode held: 0
    j = np.arange(1, np_ + 1)
    cost = float(np.sum(e ** 2) + pr.lambda1 * np.sum(j * pr.ts * np.abs(e)) + pr.lambda2 * sw / (4 * np_ * pr.ts))
    ee, eed = (pr.yref_end - X[0, -1]) * 1e3, (pr.vref_end - X[1, -1]) * 1e3
    v_end = ee * ee + pr.d * eed * eed
    return cost, bool(not pr.lyapunov or v_end < pr.v_now or v_end < pr.v_threshold)


VMARGIN = 1e-9  # DV_VMARGIN [m/s]

_PY_OPS = {ca.OP_ADD: "{0} + {1}", ca.OP_SUB: "{0} - {1}", ca.OP_MUL: "{0} * {1}", ca.OP_DIV: "{0} / {1}",
           ca.OP_NEG: "-{0}", ca.OP_EXP: "_exp({0})", ca.OP_SQ: "{0} * {0}", ca.OP_SQRT: "_sqrt({0})",
           ca.OP_TWICE: "2.0 * {0}", ca.OP_FABS: "abs({0})", ca.OP_FMIN: "({0} if {0} <= {1} else {1})",
           ca.OP_FMAX: "({0} if {0} >= {1} else {1})", ca.OP_LT: "float({0} < {1})", ca.OP_LE: "float({0} <= {1})",
           ca.OP_EQ: "float({0} == {1})", ca.OP_NE: "float({0} != {1})", ca.OP_NOT: "float(not {0})",
           ca.OP_AND: "float(bool({0}) and bool({1}))", ca.OP_OR: "float(bool({0}) or bool({1}))",
           ca.OP_IF_ELSE_ZERO: "({1} if {0} else 0.0)", ca.OP_ASSIGN: "{0}"}


def _python_function(f: ca.Function):
    """A plain-Python evaluation of a scalar SX function with vector inputs, instruction for
    instruction as CasADi's generated C evaluates it (the same IEEE operations and libm calls), for the
    reference path's inner loop where a CasADi call per evaluation would dominate; ``None`` when the
    function uses an operation not translated here (the caller then calls ``f`` itself)."""
    lines, outs = [], {}
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            lines.append(f"w{o[0]} = {float(f.instruction_constant(k))!r}")
        elif op == ca.OP_INPUT:
            lines.append(f"w{o[0]} = a{i[0]}[{i[1]}]")
        elif op == ca.OP_OUTPUT:
            outs[(o[0], o[1])] = f"w{i[0]}"
            lines.append(f"r{o[0]}_{o[1]} = w{i[0]}")
        elif op in _PY_OPS:
            lines.append(f"w{o[0]} = " + _PY_OPS[op].format(*(f"w{a}" for a in i)))
        else:
            return None
    ret = ", ".join(f"r{j}_{n}" for j in range(f.n_out()) for n in range(f.nnz_out(j)))
    src = (f"def _f({', '.join(f'a{j}' for j in range(f.n_in()))}):\n    "
           + "\n    ".join(lines) + f"\n    return ({ret},)\n")
    env = {"_exp": math.exp, "_sqrt": math.sqrt}
    exec(compile(src, f"<{f.name()}>", "exec"), env)
    return env["_f"]


class ReachBound:
    """The reachable-set bound of the search (``dv_reach`` of ``csrc/dvmpc_search.c``, operation for
    operation; the proof is in docs/dvmpc7.md).  ``consts``: :func:`reach_constants` at the plant's
    parameters; ``pr``: the horizon problem.

    ``bound(x, s, i_from, i_tail)`` -> (certified, lb, tail): from the state ``x`` after ``s``
    predicted samples, every completion's predicted states stay in boxes that grow step by step;
    ``certified`` when no completion can satisfy (38), ``lb`` and ``tail`` lower bounds of the cost of
    samples ``i_from`` .. Np−1 and ``i_tail`` .. Np−1.
    ``boxes`` (a list, optional) receives (ylo, yhi, vlo, vhi, pal, pah, pbl, pbh) after each step.
    ``lb`` and ``tail`` are raised to the coupled bound (:meth:`couple`, ``dv_couple``) over ``pieces``
    pieces of the terminal position (0: the boxes alone) when at most ``window`` samples are left.
    ``stop`` (optional, with ``base``): return (None, lb so far, 0.0) as soon as ``(base + lb) * (1 − 10⁻¹²)``
    reaches it (``dv_reach``'s early exit: the child's key reaches the pruning bound whatever follows)."""

    RMARGIN, PMARGIN, YMARGIN = 1e-9, 1e-3, 1e-12  # DV_RMARGIN, DV_PMARGIN, DV_YMARGIN

    def __init__(self, consts, pr: SearchProblem, friction=None, pieces=None, window=None):
        c = [float(v) for v in np.asarray(consts, dtype=float).ravel()]
        (self.AA, self.AB, self.V0A, self.V0B, self.L, self.M, self.FEXT, K, G, MIN, self.PIN, MINHI, KAP,
         self.POUT, KAPLO, self.FPOS, self.FNEG, SPOS, SNEG, self.FSP, self.FSN, MINDIS, self.PFILL) = c
        # the friction law at the boxes' extreme speeds when the velocity step is monotone (dv_solve)
        self.friction = friction if (friction is not None and pr.ts * SPOS <= self.M * (1.0 - 1e-9)
                                     and pr.ts * SNEG <= self.M * (1.0 - 1e-9)) else None
        self.K_MIN, self.K_MINHI, self.K_KAP, self.K_KAPLO = K * MIN, K * MINHI, K * KAP, K * KAPLO
        self.K_MINDIS = K * MINDIS
        self.GA, self.GB, self.INV_M = G * self.AA, G * self.AB, 1.0 / self.M
        self.pieces = COUPLE_PIECES if pieces is None else int(pieces)
        self.window = COUPLE_WINDOW if window is None else int(window)
        self.pr = pr
        self.np_ = pr.n_moves * pr.n_delta
        self.yref = [float(v) for v in pr.yref[:self.np_]]
        self.weights = [pr.lambda1 * (float(i + 1) * pr.ts) for i in range(self.np_)]

    @staticmethod
    def p_next(p, n, tv, tvx):
        """dv_p_next"""
        return p + (tv if n >= 0.0 else tvx) * n

    def p_up(self, ph, pl, gc, tv, tvx, shut=0):
        """dv_p_up: upper bound of the next pressure over [pl, ph] (gc signed); ``shut`` (:data:`SHUT`): the
        chamber's valves that may be open for every completion (1 none: no flow; 3 the discharging one
        alone: inflow at most m_in_dis)"""
        RM, PM, nxt = self.RMARGIN, self.PMARGIN, self.p_next
        k_minhi, k_min = ((0.0, 0.0) if shut == 1 else (self.K_MINDIS, self.K_MINDIS) if shut == 3
                          else (self.K_MINHI, self.K_MIN))
        if gc < 0.0 and not (1.0 + tv * gc >= 0.0):
            gc = 0.0
        if ph >= self.PIN:
            u = nxt(ph, k_minhi + ph * gc, tv, tvx)
            if pl < self.PIN:
                u2 = nxt(self.PIN, k_min + self.PIN * gc, tv, tvx)
                u = u2 if u2 > u else u
        else:
            u = nxt(ph, k_min + ph * gc, tv, tvx)
        return u * (1.0 + RM) + PM

    def p_lo(self, pl, ph, ge, tv, tvx, shut=0):
        """dv_p_lo: lower bound of the next pressure over [pl, ph] (ge signed), or -1 (no bound); ``shut``
        as :meth:`p_up` (1: no flow; 2 the filling valve alone: no outflow while ph <= p_fill_rev)"""
        RM, PM = self.RMARGIN, self.PMARGIN
        none = shut == 1 or (shut == 2 and ph <= self.PFILL)
        sh, sl = (0.0 if none else self.K_KAP) + ge, (0.0 if none else self.K_KAPLO) + ge
        kh = 1.0 - (tv if sh >= 0.0 else tvx) * sh
        kl = 1.0 - (tv if sl >= 0.0 else tvx) * sl
        if not (kh >= 0.0 and kl >= 0.0):
            return -1.0
        if pl > self.POUT:
            lo = pl * kh
        else:
            lo = pl * kl
            if ph > self.POUT:
                l2 = self.POUT * kh
                lo = l2 if l2 < lo else lo
        lo = lo * (1.0 - RM) - PM
        return lo if lo >= 0.0 else -1.0

    def velocity_step(self, vhi, vlo, fup, fdn, ts, top=True, bottom=True):
        """dv_vstep: the next velocity box from [vlo, vhi] and the net force bounds (fup upwards, fdn
        downwards), with the friction law at the box's extreme speeds; when the whole box moves one
        way, its slowest edge steps with the largest force against it (``top``/``bottom``: a completion
        may reach the stop at the stroke's end / at 0)"""
        RM, inv_m = self.RMARGIN, self.INV_M
        ra, rb = (fup - self.FSP) * inv_m, (fdn - self.FSN) * inv_m
        ra = ra * (1.0 + RM) + RM if ra > 0.0 else 0.0
        rb = rb * (1.0 + RM) + RM if rb > 0.0 else 0.0
        nvhi, nvlo = ts * ra, -(ts * rb)
        if vhi > 0.0 or vlo < 0.0:
            fp, fn = self.friction([vhi if vhi > 0.0 else 0.0, vlo if vlo < 0.0 else 0.0])
            if vhi > 0.0:
                a = (fup - fp) * inv_m
                a = a + RM * (abs(fup) + abs(fp)) * inv_m + RM
                h = vhi + ts * a
                h = h + RM * abs(h) + VMARGIN
                nvhi = h if h > nvhi else nvhi
            if vlo < 0.0:
                a = (fdn - fn) * inv_m
                a = a + RM * (abs(fdn) + abs(fn)) * inv_m + RM
                h = vlo - ts * a
                h = h - RM * abs(h) - VMARGIN
                nvlo = h if h < nvlo else nvlo
        if vlo > 0.0 or vhi < 0.0:
            fp, fn = self.friction([vlo if vlo > 0.0 else 0.0, vhi if vhi < 0.0 else 0.0])
            if vlo > 0.0:
                a = (fdn + fp) * inv_m
                a = a + RM * (abs(fdn) + abs(fp)) * inv_m + RM
                h = vlo - ts * a
                h = h - RM * abs(h) - VMARGIN
                nvlo = 0.0 if (top or not (h > 0.0)) else h
            if vhi < 0.0:
                a = (fup + fn) * inv_m
                a = a + RM * (abs(fup) + abs(fn)) * inv_m + RM
                h = vhi + ts * a
                h = h + RM * abs(h) + VMARGIN
                nvhi = 0.0 if (bottom or not (h < 0.0)) else h
        return nvhi, nvlo

    def couple(self, w0, win, i_from, i_tail, acc_w0, tl_w0, acc, tl, base=0.0, stop=None):
        """dv_couple: the coupled bound over the window of samples w0..Np−1; ``win`` holds (ylo, yhi,
        widened rise, widened fall) per sample.  Returns (acc, tail) raised to it, or (None, the least
        piece's bound, 0.0) when ``stop`` is reached (the early exit)."""
        n, K, yref, weights = len(win), min(self.pieces, COUPLE_PIECES_MAX), self.yref, self.weights
        U, D = [0.0] * n, [0.0] * n
        su = sd = 0.0
        for j in range(n - 1, -1, -1):
            U[j], D[j] = su, sd
            su += win[j][2]
            sd += win[j][3]
        ylo_end, yhi_end = win[n - 1][0], win[n - 1][1]
        cst = [0.0, acc_w0, 0.0, tl_w0]
        cf, cg = [], []

        def add(sums, k, t, err):
            """Sample t's cost term of a position error ``err`` [m] added to the sums of samples
            i_from.. (sums[k]) and i_tail.. (sums[k + 2]); k 0 the lower side (F), 1 the upper (G)."""
            e = err * 1e3
            term = e * e + weights[t] * abs(e)
            if t >= i_from:
                sums[k] += term
            if t >= i_tail:
                sums[k + 2] += term
        for j in range(n):
            t = w0 + j
            if t < i_from and t < i_tail:
                continue
            r, lo_top, hi_bot = yref[t], yhi_end - U[j], ylo_end + D[j]
            if lo_top > win[j][0]:
                if r < lo_top:
                    cf.append(j)
            elif r < win[j][0]:
                add(cst, 0, t, r - win[j][0])
            if hi_bot < win[j][1]:
                if r > hi_bot:
                    cg.append(j)
            elif r > win[j][1]:
                add(cst, 1, t, r - win[j][1])

        def fg(y):
            """dv_fg: F and G of samples i_from.., F and G of samples i_tail.."""
            out = list(cst)
            for j in cf:
                t = w0 + j
                lo, r = y - U[j], yref[t]
                lo = win[j][0] if lo < win[j][0] else lo
                if r < lo:
                    add(out, 0, t, r - lo)
            for j in cg:
                t = w0 + j
                hi, r = y + D[j], yref[t]
                hi = win[j][1] if hi > win[j][1] else hi
                if r > hi:
                    add(out, 1, t, r - hi)
            return tuple(out)

        pts, vals = [ylo_end, yhi_end], [fg(ylo_end), fg(yhi_end)]
        while True:
            best, jb = 0.0, 0
            for k in range(len(pts) - 1):
                b = vals[k][0] + vals[k + 1][1]
                if k == 0 or b < best:
                    best, jb = b, k
            if stop is not None and (base + best) * (1.0 - 1e-12) >= stop:
                return None, best, 0.0
            if len(pts) - 1 >= K or (not cf and not cg) or not (pts[jb + 1] - pts[jb] > COUPLE_RES):
                break
            m = pts[jb] + 0.5 * (pts[jb + 1] - pts[jb])
            pts.insert(jb + 1, m)
            vals.insert(jb + 1, fg(m))
        best_tl = 0.0
        for k in range(len(pts) - 1):
            b = vals[k][2] + vals[k + 1][3]
            if k == 0 or b < best_tl:
                best_tl = b
        return (best if best > acc else acc), (best_tl if best_tl > tl else tl)

    def __call__(self, x, s, i_from, i_tail=None, boxes=None, base=0.0, stop=None, shut=None):
        pr, L, AA, AB, RM = self.pr, self.L, self.AA, self.AB, self.RMARGIN
        ts, yref, weights = pr.ts, self.yref, self.weights
        y0, v0, pa0, pb0 = (float(v) for v in x[:4])
        yhi = ylo = y0
        vhi = vlo = v0
        pah = pal = pa0
        pbh = pbl = pb0
        acc = tl = 0.0
        i_tail = self.np_ if i_tail is None else i_tail
        np_ = self.np_
        w0 = s if (self.pieces > 0 and np_ - s <= min(self.window, COUPLE_MAX)) else np_
        acc_w0 = tl_w0 = 0.0
        ym = self.YMARGIN * (1.0 + L)
        win = []
        if not (y0 >= 0.0 and y0 <= L and pa0 >= 0.0 and pb0 >= 0.0 and v0 == v0):
            return False, 0.0, 0.0
        for t in range(s, self.np_):
            ya = ylo if ylo > 0.0 else 0.0
            yb = yhi if yhi < L else L
            ta, tb = ts / (AA * ya + self.V0A), ts / (AB * (L - yb) + self.V0B)
            vp = vhi if vhi > 0.0 else 0.0
            vn = -vlo if vlo < 0.0 else 0.0
            fup = pah * AA - pbl * AB + self.FEXT
            fdn = pbh * AB - pal * AA - self.FEXT
            yh, yl = yhi + ts * vhi, ylo + ts * vlo
            if self.friction is not None:
                nvhi, nvlo = self.velocity_step(vhi, vlo, fup, fdn, ts, yh > L, yl < 0.0)
            else:
                up = (fup - self.FPOS) * self.INV_M
                dn = (fdn - self.FNEG) * self.INV_M
            tax, tbx = ts / (AA * yb + self.V0A), ts / (AB * (L - ya) + self.V0B)
            sa, sb = shut(t) if shut is not None else (0, 0)
            pah1, pal1 = self.p_up(pah, pal, -(self.GA * vlo), ta, tax, sa), self.p_lo(pal, pah, self.GA * vhi, ta, tax, sa)
            pbh1, pbl1 = self.p_up(pbh, pbl, self.GB * vhi, tb, tbx, sb), self.p_lo(pbl, pbh, -(self.GB * vlo), tb, tbx, sb)
            if not (pal1 >= 0.0 and pbl1 >= 0.0):
                return False, acc, tl
            pah, pal, pbh, pbl = pah1, pal1, pbh1, pbl1
            if self.friction is None:
                up = (up if up > 0.0 else 0.0) * (1.0 + RM) + RM
                dn = (dn if dn > 0.0 else 0.0) * (1.0 + RM) + RM
                nvhi, nvlo = vp + ts * up, -vn - ts * dn
            yhi, ylo = yh, yl
            if yhi > L:
                yhi = L
            if yhi < 0.0:
                yhi = 0.0
            if ylo < 0.0:
                ylo = 0.0
            if ylo > L:
                ylo = L
            if yhi >= L and ylo <= 0.0:
                return False, acc, tl
            vhi, vlo = nvhi, nvlo
            if boxes is not None:
                boxes.append((ylo, yhi, vlo, vhi, pal, pah, pbl, pbh))
            if t == w0:
                acc_w0, tl_w0 = acc, tl
            if t >= w0:
                up, dn = ts * (vhi if vhi > 0.0 else 0.0), ts * (-vlo if vlo < 0.0 else 0.0)
                win.append((ylo, yhi, up + RM * up + ym, dn + RM * dn + ym))
            if t >= i_from or t >= i_tail:
                r = yref[t]
                e = (r - yhi) * 1e3 if r > yhi else (r - ylo) * 1e3 if r < ylo else 0.0
                term = e * e + weights[t] * abs(e)
                if t >= i_from:
                    acc += term
                    if stop is not None and (base + acc) * (1.0 - 1e-12) >= stop:
                        return None, acc, 0.0
                if t >= i_tail:
                    tl += term
        if w0 < np_:
            r = self.couple(w0, win, i_from, i_tail, acc_w0, tl_w0, acc, tl, base, stop)
            if r[0] is None:
                return None, r[1], 0.0
            acc, tl = r
        if not pr.lyapunov:
            return False, acc, tl
        r, rv = float(pr.yref_end), float(pr.vref_end)
        e = (r - yhi) * 1e3 if r > yhi else (r - ylo) * 1e3 if r < ylo else 0.0
        ed = (rv - vhi) * 1e3 if rv > vhi else (rv - vlo) * 1e3 if rv < vlo else 0.0
        v_end = e * e + pr.d * (ed * ed)
        return (not (v_end < pr.v_now)) and (not (v_end < pr.v_threshold)), acc, tl


#: the valves of a chamber that may be open at a step for every completion (``dv_reach``'s shut_a, shut_b):
#: 0 any, 1 none, 2 the filling one alone, 3 the discharging one alone
SHUT = {(0, 0): 1, (1, 0): 2, (0, 1): 3, (1, 1): 0}


def shut_chambers(kn: int, mode_at, d_open: int, d_close: int):
    """``shut(t) -> (a, b)``: which of chamber A's (B's) valves may be open at prediction step t for every
    completion of a path whose modes are fixed before plan index ``kn`` (``mode_at(i)``, i < kn), as
    :data:`SHUT`: within the opening delay (t − d_open < kn) the valves open at t are at most those of the
    mode commanded at t − d_open, and within the closing delay also of the one at t − d_close
    (docs/dvmpc7.md, Lemma 3, "Shut chambers")."""
    def shut(t):
        if t - d_open >= kn:
            return 0, 0
        v = VALVE_TABLE[mode_at(t - d_open)]
        if t - d_close < kn:
            v = v * VALVE_TABLE[mode_at(t - d_close)]
        return SHUT[(int(v[0]), int(v[1]))], SHUT[(int(v[2]), int(v[3]))]
    return shut


@lru_cache(maxsize=None)
def _friction_py(model_name: str):
    return _python_function(reach_friction(model_name))


def reach_bound(model_name: str, pr: SearchProblem, p, pieces=None, window=None) -> "ReachBound | None":
    """The search's reachable-set bound for a horizon problem at the plant parameters ``p``, with the
    friction law evaluated as ``dv_friction`` does and ``pieces`` pieces of the coupled bound from states
    with at most ``window`` samples left (defaults :data:`COUPLE_PIECES`, :data:`COUPLE_WINDOW`); ``None``
    when the plant supplies no bounds."""
    consts = reach_constants(model_name)
    if consts is None:
        return None
    pl = [float(a) for a in np.asarray(p, dtype=float).ravel()]
    py = _friction_py(model_name)
    if py is not None:
        fric = lambda v: py(v, pl)  # noqa: E731
    else:
        fr = reach_friction(model_name)
        fric = lambda v: tuple(float(a) for a in np.array(fr(v, pl)).ravel())  # noqa: E731
    return ReachBound(consts(pl), pr, fric, pieces, window)


class ReferenceSearch:
    """The search in Python over CasADi functions (one CasADi call per predicted block), with the
    decisions and the order of floating-point accumulation of the C search."""

    compiled = False

    def __init__(self, model_name: str):
        self.model = get_model(model_name)
        self.step = build_pred_step(self.model)
        self.lag = position_lag(self.model)
        self._name = model_name
        self.pieces, self.window = COUPLE_PIECES, COUPLE_WINDOW
        self._blocks = {}

    def _block_fn(self, n):
        if n not in self._blocks:
            acc = self.step.mapaccum(n)
            x, U, p, ts = ca.MX.sym("x", 4), ca.MX.sym("U", 4, n), ca.MX.sym("p", self.model.p.numel()), ca.MX.sym("ts")
            self._blocks[n] = ca.Function("block", [x, U, p, ts], [acc(x, U, ca.repmat(p, 1, n), ca.repmat(ts, 1, n))])
        return self._blocks[n]

    def solve(self, pr: SearchProblem, p: np.ndarray) -> SearchResult:
        hist = [int(h) for h in pr.hist]
        nh, nd, nm = len(hist), pr.n_delta, pr.n_moves
        np_ = nm * nd
        modes = MODE_SETS[pr.n_modes]
        look = lookahead_samples(self.lag, pr.d_open, pr.d_close)
        psps = pr.lambda2 / (4.0 * np_ * pr.ts)
        weights = [pr.lambda1 * (float(i + 1) * pr.ts) for i in range(np_)]
        yref = [float(v) for v in pr.yref[:np_]]
        st = {"nodes": 0, "best": None, "any": None, "stopped": False, "phase": 0, "phase_nodes": 0,
              "any_feasible": False}
        cur = [0] * nm

        def mode_at(i, m, mode):
            if i < 0:
                return hist[nh + i]
            b = i // nd
            return cur[b] if b < m else mode

        def predict(m, mode, x0, start, count):
            U = np.array([VALVE_TABLE[mode_and(mode_at(i - pr.d_open, m, mode), mode_at(i - pr.d_close, m, mode))]
                          for i in range(start, start + count)])
            return np.array(self._block_fn(count)(x0, U.T, p, pr.ts))

        def dead(key, rest, bound):
            """csrc/dvmpc_search.c dv_dead"""
            return key >= bound or (rest > 0.0 and (key + rest) * (1.0 - 1e-12) >= bound)

        def block(m, mode, x0, c, bound, rest=0.0):
            """the key after block m (from key c), the end state, and whether it stays alive (dv_dead)"""
            if bound is not None and dead(c, rest, bound):
                return c, None, False
            X = predict(m, mode, x0, m * nd, nd)
            for j in range(nd):
                e = (yref[m * nd + j] - float(X[0, j])) * 1e3
                c += e * e + weights[m * nd + j] * abs(e)
                if bound is not None and dead(c, rest, bound):
                    return c, None, False
            return c, X[:, -1], True

        def lookahead(m, mode, x1):
            """the lookahead's cost and its first state (the state after the block's next step)"""
            start = (m + 1) * nd
            count = min(look, np_ - start)
            if count <= 0:
                return 0.0, x1
            X = predict(m, mode, x1, start, count)
            acc = 0.0
            for j in range(count):
                e = (yref[start + j] - float(X[0, j])) * 1e3
                acc += e * e + weights[start + j] * abs(e)
            return acc, X[:, 0]

        rc = reach_bound(self._name, pr, p, self.pieces, self.window)

        def leaf(x, cost):
            feasible = True
            if pr.lyapunov:
                e = (pr.yref_end - x[0]) * 1e3
                ed = (pr.vref_end - x[1]) * 1e3
                v_end = e * e + pr.d * ed * ed
                feasible = v_end < pr.v_now or v_end < pr.v_threshold
            if st["any"] is None or cost < st["any"][0]:
                st["any"] = (cost, tuple(cur))
                st["any_feasible"] = feasible
            if feasible and (st["best"] is None or cost < st["best"][0]):
                st["best"] = (cost, tuple(cur))

        def bound_now(cert=False):
            """the pruning bound of the running phase: the best cost of all leaves (phase 0, or below a
            node certified to hold no feasible leaf), else of the feasible leaves; or None"""
            if not pr.prune:
                return None
            inc = st["any"] if (st["phase"] == 0 or (cert and st["any"] is not None)) else st["best"]
            return None if inc is None else inc[0]

        def dfs(m, prev, x, partial, cert, rest):
            if st["stopped"]:
                return
            if budget > 0 and st["phase_nodes"] + len(modes) > budget:
                st["stopped"] = True
                return
            st["nodes"] += len(modes)
            st["phase_nodes"] += len(modes)
            bound = bound_now(cert)
            is_leaf = m == nm - 1
            kids = {}
            for k in modes:
                c, xk, alive = block(m, k, x, partial + psps * _switches(prev, k), bound if pr.prune == 1 else None,
                                     rest)
                if alive:
                    if is_leaf or pr.prune != 1:
                        kids[k] = (c, c, xk, cert, 0.0)
                    else:
                        (la, x1), lb, ck, rk = lookahead(m, k, xk), 0.0, cert, 0.0
                        if use_reach:
                            s1 = (m + 1) * nd
                            # the boxes start after the block's next step, whose pattern is fixed (dv_dfs)
                            one = int(pr.d_open >= 1 and pr.d_close >= 1 and look >= 1 and s1 < np_)
                            shut = shut_chambers(s1, lambda i, m=m, k=k: mode_at(i, m, k), pr.d_open, pr.d_close)
                            ok, lb, rk = rc(x1 if one else xk, s1 + one, s1 + look, s1 + nd, base=c + la, stop=bound,
                                            shut=shut)
                            ck = bool(ok) or cert
                        kids[k] = (c, (c + la + lb) * (1.0 - 1e-12), xk, ck, rk)
            # cheapest key first; ties: keep the previous mode (no switch), then the lower mode
            for k in sorted(kids, key=lambda k: (kids[k][1], k != prev, k)):
                if st["stopped"]:
                    break
                c, key, xk, ck, rk = kids[k]
                bound = bound_now()
                if bound is not None and key >= bound:
                    break
                bound = bound_now(True)
                if ck and bound is not None and key >= bound:
                    continue
                cur[m] = k
                if is_leaf:
                    leaf(xk, c)
                else:
                    dfs(m + 1, k, xk, c, ck, rk)

        x0 = np.asarray(pr.x0, dtype=float)
        if pr.hint is not None:
            c, x, prev = 0.0, x0, pr.last_mode
            for m, k in enumerate(pr.hint):
                c += psps * _switches(prev, int(k))
                st["nodes"] += 1
                c, x, _ = block(m, int(k), x, c, None)
                cur[m] = prev = int(k)
            leaf(x, c)
        budget = max(pr.budget, nm * len(modes)) if pr.budget > 0 else 0  # at least one dive per phase
        # phase 1: the cheapest feasible sequence; phase 0 only when the budget cut phase 1 short
        # before any feasible leaf: the cheapest of all (see csrc/dvmpc_search.c)
        st.update(phase=1, phase_nodes=0)
        use_reach = rc is not None and pr.prune == 1
        shut0 = shut_chambers(0, lambda i: hist[nh + i], pr.d_open, pr.d_close)
        cert0, _, rest0 = rc(x0, 0, np_, nd, shut=shut0) if use_reach else (False, 0.0, 0.0)
        dfs(0, pr.last_mode, x0, 0.0, cert0, rest0)
        stopped = st["stopped"]
        if st["stopped"] and st["best"] is None:
            st.update(phase=0, phase_nodes=0, stopped=False)
            dfs(0, pr.last_mode, x0, 0.0, False, 0.0)
            stopped = stopped or st["stopped"]
        if st["best"] is not None:
            return SearchResult(st["best"][1], float(st["best"][0]), True, st["nodes"], False, stopped)
        return SearchResult(st["any"][1], float(st["any"][0]), False, st["nodes"], True, stopped)


class CompiledSearch:
    """The search in C (see ``csrc/dvmpc_search.c``), called through ctypes on persistent buffers."""

    compiled = True

    def __init__(self, lib: ctypes.CDLL, model_name: str):
        # no argtypes: the arguments are passed as the c_void_p objects below (ctypes skips a conversion per argument)
        self._fn = lib.dv_solve
        self._fn.restype = ctypes.c_int
        self.lag = position_lag(get_model(model_name))
        self.reach = int(reach_constants(model_name) is not None)
        self.pieces, self.window = COUPLE_PIECES, COUPLE_WINDOW
        self._look = {}
        self._ints = np.zeros(15, dtype=np.int64)
        self._reals = np.zeros(8)
        self._p = np.zeros(64)
        self._x0 = np.zeros(4)
        self._hist = np.zeros(MAX_PLAN, dtype=np.int64)
        self._yref = np.zeros(MAX_PLAN)
        self._seq = np.zeros(MAX_MOVES, dtype=np.int64)
        self._out = np.zeros(5)
        bufs = (self._ints, self._reals, self._p, self._x0, self._hist, self._yref, self._seq, self._out)
        self._ptrs = tuple(ctypes.c_void_p(b.ctypes.data) for b in bufs)
        # the settings, the reals and the hint are written by struct into the arrays' memory (a third of the
        # time of numpy's conversion of a tuple; the same int64 / float64 values)
        self._ints_mem, self._reals_mem, self._seq_mem = (memoryview(b).cast("B") for b in (self._ints, self._reals, self._seq))
        self._pack_ints, self._pack_reals = struct.Struct(f"={self._ints.size}q"), struct.Struct(f"={self._reals.size}d")
        self._pack_seq = [struct.Struct(f"={n}q") for n in range(MAX_MOVES + 1)]
        self._lib = lib

    def solve(self, pr: SearchProblem, p: np.ndarray) -> SearchResult:
        # called once per controller step: the buffers are filled with one assignment each
        nm, hist, hint = pr.n_moves, pr.hist, pr.hint
        nh, np_ = len(hist), nm * pr.n_delta
        if not (1 <= nm <= MAX_MOVES and nh + np_ <= MAX_PLAN and len(p) <= self._p.size):
            raise SolverError(f"the search handles n_moves <= {MAX_MOVES} and history + horizon <= {MAX_PLAN} "
                              f"samples; got n_moves {nm}, horizon {np_}, history {nh}")
        delays = (pr.d_open, pr.d_close)
        look = self._look.get(delays)
        if look is None:
            look = self._look[delays] = lookahead_samples(self.lag, *delays)
        self._pack_ints.pack_into(self._ints_mem, 0, nm, pr.n_delta, pr.d_open, pr.d_close, nh, pr.lyapunov, pr.prune,
                                  hist[-1] if nh else 3, pr.n_modes, look, pr.budget, hint is not None, self.reach,
                                  self.pieces, self.window)
        if hint is not None:
            if len(hint) != nm:
                raise SolverError(f"the hint has {len(hint)} modes where the problem has {nm} moves")
            self._pack_seq[nm].pack_into(self._seq_mem, 0, *hint)
        self._pack_reals.pack_into(self._reals_mem, 0, pr.ts, pr.lambda1, pr.lambda2, pr.d, pr.v_threshold, pr.v_now,
                                   pr.yref_end, pr.vref_end)
        self._p[:len(p)] = p
        self._x0[:] = pr.x0
        self._hist[:nh] = hist
        self._yref[:np_] = pr.yref[:np_]
        if self._fn(*self._ptrs) != 0:
            raise SolverError("dv_solve rejected the problem: each valve delay must be covered by the history, "
                              "modes must be of the set (3 or 7)")
        out = self._out.tolist()
        return _fast(SearchResult, _RESULT_FIELDS, (tuple(self._seq[:nm].tolist()), out[0], out[1] != 0.0,
                                                    int(out[2]), out[3] != 0.0, out[4] != 0.0))


def search_functions(model_name: str) -> list:
    """The CasADi functions ``csrc/dvmpc_search.c`` calls, in the order they are generated before it.

    The delayed openings at a step are the intersection of two modes' patterns, which within the
    seven-mode set is always a mode: one specialised step per mode 1..7 (CasADi drops the closed
    valves' flows).  The three-mode search calls only the first three.  The C export
    (:mod:`pneumaopt.export`) inlines the same functions and the same search text."""
    model = get_model(model_name)
    return [build_pred_step(model, VALVE_TABLE[m], f"pred_step{m}") for m in MODE_SETS[7]]


def search_source(functions) -> str:
    """The text of ``csrc/dvmpc_search.c`` preceded by the work-size defines it needs for ``functions``."""
    search = resources.files("pneumaopt.controllers").joinpath("csrc/dvmpc_search.c").read_text()
    defines = (f"#define PRED_SZ_W {max(s.sz_w() for s in functions)}\n"
               f"#define PRED_SZ_IW {max(s.sz_iw() for s in functions)}\n")
    return defines + search


#: CasADi's C99 helpers casadi_fmax / casadi_fmin call libm's fmax / fmin, which GCC does not inline (NaN rules);
#: for the search they are written as what x86-64 libm computes (maxsd / minsd on ordered operands: x > y ? x : y,
#: the second operand on equal ones, so signed zeros too; the non-NaN operand when one is NaN): the same
#: value for every operand pair but two NaNs (a NaN either way), without the call
_MINMAX = (("  return fmax(x, y);", "  return (x > y || y != y) ? x : y;"),
           ("  return fmin(x, y);", "  return (x < y || y != y) ? x : y;"))


def _c_source(model_name: str) -> str:
    fns = search_functions(model_name)
    reach = reach_constants(model_name)
    if reach is not None:
        fns = fns + [reach, *reach_friction_split(model_name)]
    generated = generate_source(fns, f"{model_name}_pred")
    for call, inline in _MINMAX:
        generated = generated.replace(call, inline)
    return generated + "\n" + ("#define DV_REACH 1\n" if reach is not None else "") + search_source(fns)


#: the search's compiler flags: the common ones (no fast-math, no FMA contraction: IEEE round-to-nearest,
#: which the bounds' proofs in docs/dvmpc7.md assume) with -O3, -fno-math-errno (sqrt becomes the
#: instruction, correctly rounded as the library's) and -fno-semantic-interposition (calls between the
#: library's own functions are not routed through the PLT); none of them changes a single result (the
#: recorded searches of bench/bench_dvmpc7.py give the same answers and costs to the bit), ~11 % fewer
#: instructions per search than with -O2 alone
SEARCH_CFLAGS = tuple("-O3" if f == "-O2" else f for f in CFLAGS) + ("-fno-math-errno", "-fno-semantic-interposition")


@lru_cache(maxsize=None)
def searcher(model_name: str, native: bool | None = None):
    """The mode search for a plant model: compiled where possible, else the reference path."""
    use = native_enabled() if native is None else native
    if use:
        source, tag, isa = _c_source(model_name), f"{model_name}_dvmpc", isa_flags()
        # for this machine's instruction set where it has x86-64-v3 (~8 % faster here, the same results), else
        # (or when the compiler does not know the level) portable
        path = (_build(source, tag, SEARCH_CFLAGS + isa, warn=False) if isa else None) or _build(source, tag, SEARCH_CFLAGS)
        if path is not None:
            return CompiledSearch(ctypes.CDLL(str(path)), model_name)
    return ReferenceSearch(model_name)


# ---- the controllers built on the search ------------------------------------------------------------
def delay_samples(tau: float, period: float) -> int:
    """A valve delay [s] in whole samples of ``period`` (rounded up: the command must have acted)."""
    return int(np.ceil(tau / period - 1e-9))


def zoh_samples(params, period: float) -> int:
    """The zero-order hold ``max(τ_open, τ_close)`` of Qi, Bone & Zhang 2019, §3.2 in whole samples (at least 1)."""
    return max(1, delay_samples(params.tau_open, period), delay_samples(params.tau_close, period))


class ModeMPC(ControllerBase):
    """Shared part of DVMPC1 and DVMPC2: velocity estimate, history of applied modes, reference
    preview, the zero-order hold and the call of the search.  ``native``: force the compiled (True)
    or the reference (False) search; by default compiled where a C compiler exists.

    Zero-order hold (Qi, Bone & Zhang 2019, §3.2): a newly commanded mode is held for ``max(τ_open, τ_close)``
    (rounded up to whole samples) before the search may change it, so that every commanded valve
    state really takes effect; during the hold ``step`` only updates its estimates (status "hold").
    Reference: the search uses ``y_d(t_{k+j})`` from the reference function given to ``reset`` (the
    trajectory is known in advance, as in the paper's experiments); without one, the current
    reference is held over the horizon.  ``ẏ_d`` in V is the backward difference of the reference.
    """

    def __init__(self, params, settings=None, *, native=None):
        super().__init__(params, settings)
        period = self.period
        self.n_modes = int(getattr(self.settings, "modes", 3))
        self._budget = int(getattr(self.settings, "node_budget", 0))
        # seven-mode commands leave the controller as valve booleans v1..v4 (docs/design.md: 1/2/3 keep their meaning)
        self._rows = {m: np.array(VALVE_TABLE[m], dtype=np.int8) for m in MODE_SETS[7]}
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

    def _push(self, mode: int):
        self._hist[:-1] = self._hist[1:]
        self._hist[-1] = mode
        return self._rows[mode] if self.n_modes == 7 else mode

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
        y_end = float(yref[-1])
        vref_end = (y_end - float(yref[-2])) / self._ts if np_ >= 2 else 0.0
        last = self.last_result
        hint = last.seq if (last is not None and len(last.seq) == n_moves) else None  # the previous plan
        pr = _fast(SearchProblem, _PROBLEM_FIELDS, (
            n_moves, n_delta, self.d_open, self.d_close, self._ts, lambda1, lambda2, d, v_threshold, lyapunov, True,
            np.array((m.y, v_hat, m.pa, m.pb)), self._hist.copy(), yref, e_now * e_now + d * ed_now * ed_now, y_end,
            vref_end, self.n_modes, hint, self._budget))
        res = self._search.solve(pr, self._p)
        self.last_problem = pr
        self.last_result = res
        mode = int(res.seq[0])
        self.status = ("budget" if res.stopped else "fallback" if res.fallback else "ok")
        if mode != self._mode:
            self._hold = self.hold_samples - 1
        self._mode = mode
        return self._push(mode)
