"""``mimpc`` — the DVMPC2 horizon problem as a mixed-integer NLP, solved by Bonmin (the optimality
reference, slow), or relaxed and rounded.

The problem is DVMPC2's (:mod:`pneumaopt.controllers.predictor`): the same Euler prediction of
Algorithm 1 from the same CasADi model, the same cost (30), the same constraint (38), the same valve
delays of commands already sent.  Only the search differs.

Formulation
-----------
* The horizon is cut into *slots*: ``n_moves`` blocks of ``n_delta`` samples (move-blocked, exactly
  DVMPC2's space), or — with ``free_switching = 1`` — slots of the zero-order hold
  ``max(τ_open, τ_close)`` (4 samples on qi2019), so that the mode may change at every hold slot.
* The mode of slot ``s`` is one-hot: binaries ``w[s, a]``, ``Σ_a w[s, a] = 1``.
* Dynamics by outer convexification over the valve patterns the delayed commands can give (the
  intersection of the two delayed modes' patterns, itself a mode of the set):
  ``x_{i+1} = Σ_q c_q(i)·F_q(x_i)`` with ``c_q(i) = Σ_{a∧b = q} w_a(i − d_open)·w_b(i − d_close)`` for
  every pattern q but all closed (products of binaries; the history of applied modes enters as
  constants) and ``c_3 = 1 − Σ c_q``; ``F_q`` is the Euler step with that pattern's openings (single
  shooting from the measured state).  Under the three modes this is ``c_a = w_a·w_a`` for a = 1, 2;
  ``modes = 7`` gives the seven-mode problem of DVMPC2 with ``modes = 7``.
* ``|e|`` of the PITAE term through slacks ``s_i ≥ ±e_i``; the PSPS switch count through slacks
  ``t[s, q] ≥ ±(v_q(s) − v_q(s−1))`` on the valve states ``v_q(s) = Σ_a w[s, a]·V_a[q]`` (eq. 32
  counts exactly the valve toggles), from the mode applied before.
* (38) ``V_end < V(t_k) ∨ V_end < V_threshold`` is one bound ``V_end < max(V(t_k), V_threshold)``,
  made strict by a relative margin of 1e-9.
  When Bonmin finds no feasible point the problem is solved again without (38) and flagged as a
  fallback, as DVMPC2 does.

Solvers
-------
* ``relaxed = 0``: Bonmin (B-BB, shipped inside CasADi) on the binaries.  Bonmin is a local method on
  this nonconvex problem: its status is reported per solve and failures are counted, never raised.
* ``relaxed = 1``: the NLP relaxation (``w ∈ [0, 1]``) by IPOPT, then sum-up rounding of ``w`` slot
  by slot (the mode with the largest accumulated deficit), which always gives a valid mode sequence.
Start: by default the solvers start from DVMPC2's choice (one-hot, spread over the slots).  Eq. 19
holds a stuck piston still, so where the piston is stuck the predicted position does not depend on
the mode weights at all: from uniform weights (1/3 each) IPOPT then often stalls and reports the
problem infeasible even when DVMPC2 holds a feasible sequence (``warm_start=False`` shows it).
Every returned sequence is re-evaluated with :func:`~pneumaopt.controllers.predictor.evaluate_plan`
so costs of all solvers compare on one yardstick.

Time limit
----------
``time_limit`` [s] is the wall time of one :meth:`MinlpSearch.solve`, both attempts (with and
without (38)) together; building the problem and its solvers for a new problem shape, and DVMPC2's
search that gives the warm start (seconds, once per process and shape), is not counted, and is
reported as ``build_s`` (counted, it used up a small limit before the first solve could start).  Bonmin's own limits cannot hold it: its
``time_limit`` is CPU time checked between nodes, while a single NLP of a dive heuristic or of a node
runs on unchecked (free-switching solves given 5 s ran 23-117 s, one of them mostly in a 527-iteration IPOPT
solve of the DiveMIPFractional heuristic), and on a loaded machine CPU time runs slower than the
clock.  CasADi's iteration callback is not called by this Bonmin build, so nothing can stop it from
inside.  So:

* Bonmin's ``time_limit`` and IPOPT's ``max_wall_time`` (each NLP inside Bonmin, or the relaxation)
  are set to :data:`OWN_LIMIT_SHARE` of the limit, so that the solver usually stops itself in time
  and hands back its best integer point (``LIMIT_EXCEEDED`` with an incumbent);
* the solve runs in a forked child process that is killed at the limit if it has not answered
  (POSIX; without ``fork`` it runs in this process under the solver's own limits only).

A solve therefore returns within the limit plus the time to kill the child and evaluate the answer
(milliseconds; the tests allow 1 s).  A solve stopped by the limit has status ``time limit`` (not a
success): its sequence is the solver's incumbent when it had one (``solver_status`` says so), else
the last iterate rounded, else the applied mode kept; ``incumbent`` is True for the first.  As a
controller, a step that applies such an incumbent has the status ``time-limit``, one that has nothing
converged to apply ``solver-failed``.  The attempt without (38) is made only when the first attempt
ended before the limit without a point satisfying it.

Speed: seconds per solve (see ``pneumaopt gap``) — a reference, not a real-time controller.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os
import pickle
import select
import signal
import sys
import time
from functools import lru_cache
from typing import ClassVar

import casadi as ca
import numpy as np

from .. import interrupt
from ..errors import ConfigError
from .dvmpc2 import DVMPC2Settings
from ..models import get_model
from ..results import Result, StatusTable, solver_succeeded
from .base import Measurement, setting
from ..valves import MODE_SETS, VALVE_TABLE, mode_and
from .predictor import ModeMPC, SearchProblem, SearchResult, build_pred_step, evaluate_plan, searcher

#: Bonmin/IPOPT options that keep the solvers quiet
_QUIET = {"print_time": False, "bonmin.bb_log_level": 0, "bonmin.nlp_log_level": 0, "bonmin.lp_log_level": 0,
          "bonmin.milp_log_level": 0, "bonmin.fp_log_level": 0, "bonmin.oa_log_level": 0,
          "bonmin.print_level": 0}


@dataclasses.dataclass(frozen=True)
class MIMPCSettings(DVMPC2Settings):
    """Settings of the MI-MPC reference: DVMPC2's (the same problem), plus the formulation and
    solver choices."""

    CONTROLLER = "mimpc"

    free_switching: int = setting(0, "1", "choice", "1: a mode per zero-order-hold slot instead of per block",
                                  low=0, high=1, integer=True)
    relaxed: int = setting(0, "1", "choice", "1: NLP relaxation + sum-up rounding instead of Bonmin",
                           low=0, high=1, integer=True)
    time_limit: float = setting(60.0, "s", "choice", "wall-time limit of one solve (both attempts)", low=0,
                                strict=True)


#: the status words of a :class:`MinlpResult`
MINLP_STATUS = StatusTable("MINLP solve", {
    "solved": (True, "the solver converged with every constraint asked"),
    "solved without lyapunov": (True, "the solver converged only once the Lyapunov constraint was dropped"),
    "not solved": (False, "no solve converged: the last iterate rounded, or the applied mode kept"),
    "time limit": (False, "stopped by the time limit before convergence: the solver's best integer point if it had "
                          "one (``incumbent``), else the last iterate rounded, else the applied mode kept (not proven "
                          "optimal)"),
})

#: the share of a solve's time limit given to the solver's own limits (Bonmin's ``time_limit``,
#: IPOPT's ``max_wall_time``): the solver usually stops itself, with its incumbent, before the child
#: process running it is killed at the limit (see the module doc)
OWN_LIMIT_SHARE = 0.8
#: a Bonmin objective at or above this means it had no integer point (it reports DBL_MAX)
_NO_INCUMBENT = 1e300


@dataclasses.dataclass(frozen=True)
class MinlpResult(SearchResult, Result):
    """A :class:`SearchResult` (``seq`` per slot, ``cost`` evaluated on the common yardstick) plus
    ``status`` (a word of :data:`MINLP_STATUS`), ``solver_status`` (the solvers' return statuses,
    "; " between attempts), ``solve_s`` [s] (wall time of the solve, building excluded), ``build_s``
    [s] (building solvers for a new problem shape, 0 when cached), ``time_limit`` [s] and
    ``objective`` (the solver's own) and ``incumbent`` (stopped by the time limit, the sequence is Bonmin's best
    integer point: a usable answer, not proven optimal)."""

    status: str = "solved"
    solver_status: str = ""
    solve_s: float = 0.0
    objective: float = float("nan")
    slot: int = 1
    build_s: float = 0.0
    time_limit: float = float("inf")
    incumbent: bool = False

    STATUS: ClassVar[StatusTable] = MINLP_STATUS

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        return f"{self.STATUS[self.status]} ({self.solver_status or 'no solve'}, {self.solve_s:.3g} s)"

    def to_dict(self) -> dict:
        return {**self.result_fields(), "seq": list(self.seq), "cost": self.cost, "feasible": self.feasible,
                "fallback": self.fallback, "solver_status": self.solver_status, "solve_s": self.solve_s,
                "objective": self.objective, "slot": self.slot, "build_s": self.build_s, "time_limit": self.time_limit,
                "incumbent": self.incumbent}

    def format(self) -> str:
        return f"modes {list(self.seq)}, cost {self.cost:.4g}, (38) {'holds' if self.feasible else 'violated'}: " \
               f"{self.message}"


@lru_cache(maxsize=None)
def _problem(model_name: str, n_slots: int, slot: int, d_open: int, d_close: int, n_hist: int, n_modes: int = 3):
    """The horizon NLP with the problem data as parameters (built once per shape and mode set)."""
    model = get_model(model_name)
    modes = MODE_SETS[n_modes]
    steps = {a: build_pred_step(model, VALVE_TABLE[a], f"pred_step{a}") for a in modes}
    np_ = n_slots * slot
    n_p = model.p.numel()
    nm = n_modes
    W = ca.MX.sym("w", nm, n_slots)           # one-hot mode per slot
    S = ca.MX.sym("s", np_)                   # |e| slacks
    T = ca.MX.sym("t", 4, n_slots)            # valve toggle slacks
    x0 = ca.MX.sym("x0", 4)
    H = ca.MX.sym("hist", nm, n_hist)         # one-hot history of applied modes
    yref = ca.MX.sym("yref", np_)
    q = ca.MX.sym("q", 7)                     # lambda1, lambda2, ts, d, v_bound, yref_end, vref_end
    p = ca.MX.sym("p", n_p)
    lam1, lam2, ts, dw, v_bound, y_end, v_end_ref = (q[i] for i in range(7))

    def onehot(i):
        return H[:, n_hist + i] if i < 0 else W[:, i // slot]

    x = x0
    e_list = []
    # the delayed openings are the intersection of the two delayed modes' patterns, itself a mode:
    # its weight is the sum of the products of the one-hot pairs that give it (all closed takes the rest)
    pairs = {pat: [(a, b) for a in modes for b in modes if mode_and(a, b) == pat] for pat in modes if pat != 3}
    for i in range(np_):
        a_o, a_c = onehot(i - d_open), onehot(i - d_close)
        xn, rest = 0, 1
        for pat, ab in pairs.items():
            weight = sum(a_o[a - 1] * a_c[b - 1] for a, b in ab)
            xn = xn + weight * steps[pat](x, p, ts)
            rest = rest - weight
        x = xn + rest * steps[3](x, p, ts)
        e_list.append((yref[i] - x[0]) * 1e3)
    e = ca.vertcat(*e_list)
    j = ca.DM(np.arange(1, np_ + 1))
    valves = ca.DM(VALVE_TABLE[1:nm + 1].T)   # 4 × n_modes: valve states of the modes
    prev = ca.mtimes(valves, H[:, n_hist - 1])
    toggles = []
    for s in range(n_slots):
        v = ca.mtimes(valves, W[:, s])
        toggles.append(v - prev)
        prev = v
    dv = ca.vertcat(*toggles)
    tt = ca.vec(T)
    f = ca.sumsqr(e) + lam1 * ca.dot(j * ts, S) + lam2 * ca.sum1(tt) / (4 * np_ * ts)
    ee, eed = (y_end - x[0]) * 1e3, (v_end_ref - x[1]) * 1e3
    v_end = ee * ee + dw * eed * eed
    g = ca.vertcat(ca.sum1(W).T, S - e, S + e, tt - dv, tt + dv, v_end - v_bound)
    xv = ca.vertcat(ca.vec(W), S, tt)
    pv = ca.vertcat(x0, ca.vec(H), yref, q, p)
    n_g = g.numel()
    lbg = np.concatenate([np.ones(n_slots), np.zeros(2 * np_ + 8 * n_slots), [-np.inf]])
    ubg = np.concatenate([np.ones(n_slots), np.full(2 * np_ + 8 * n_slots, np.inf), [0.0]])
    discrete = [True] * (nm * n_slots) + [False] * (np_ + 4 * n_slots)
    return {"nlp": {"x": xv, "p": pv, "f": f, "g": g}, "n_w": nm * n_slots, "n_x": xv.numel(), "n_g": n_g,
            "lbg": lbg, "ubg": ubg, "discrete": discrete}


@lru_cache(maxsize=None)
def _solver(model_name, n_slots, slot, d_open, d_close, n_hist, relaxed: bool, with_lyapunov: bool,
            time_limit: float, n_modes: int = 3):
    pb = _problem(model_name, n_slots, slot, d_open, d_close, n_hist, n_modes)
    nlp = dict(pb["nlp"])
    if not with_lyapunov:
        nlp["g"] = nlp["g"][:-1]
    own = OWN_LIMIT_SHARE * time_limit  # the solver's own limits (module doc)
    if relaxed:
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_wall_time": own,
                "ipopt.hessian_approximation": "limited-memory"}
        return ca.nlpsol("mimpc_relaxed", "ipopt", nlp, opts)
    opts = dict(_QUIET, discrete=pb["discrete"])
    # bonmin.time_limit: Cbc's CPU-time check between nodes; bonmin.max_wall_time: IPOPT's limit
    # of every NLP solved inside Bonmin (nodes, strong branching, heuristics)
    opts.update({"bonmin.time_limit": own, "bonmin.max_wall_time": own,
                 "bonmin.hessian_approximation": "limited-memory"})
    return ca.nlpsol("mimpc_bonmin", "bonmin", nlp, opts)


#: how often [s] the wait for a solver's child process looks for a recorded interrupt
_POLL_S = 0.05

#: the IPOPT and Bonmin return statuses that mean a time limit stopped the solve
_TIME_STATUSES = ("LIMIT_EXCEEDED", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")


def _solve_in_child(solver, args: dict, timeout: float) -> "dict | None":
    """``solver(**args)`` in a forked child process, given at most ``timeout`` seconds of wall time.

    Returns ``{"x", "f", "return_status", "success"}`` (or ``{"error"}`` when the solver raised), or
    None when the child had not answered by then (it is killed).  The child writes nothing on this
    process's standard output.

    Ctrl-C or SIGTERM kills the child at once: the handler of :mod:`pneumaopt.interrupt` raises out of
    the wait, and a signal only recorded (inside :func:`pneumaopt.interrupt.deferred`, or noted by a
    library) is seen within :data:`_POLL_S`; the child is killed and reaped, and the answer is
    ``{"error": "interrupted (...)"}`` (the caller's :func:`~pneumaopt.interrupt.check` raises it).  On
    Linux the child is also killed when this process dies (``PR_SET_PDEATHSIG``), so a SIGKILL'd run
    leaves no solver running on to its own limits."""
    read_fd, write_fd = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: solve, send the answer, leave without running any Python exit code
        code = 0
        try:
            os.close(read_fd)
            signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent answers signals (and kills us)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            if sys.platform.startswith("linux"):          # die with the parent (PR_SET_PDEATHSIG = 1) ...
                _LIBC.prctl(1, ctypes.c_ulong(int(signal.SIGKILL)), ctypes.c_ulong(0), ctypes.c_ulong(0),
                            ctypes.c_ulong(0))
                if os.getppid() != parent:                 # ... also if it died before that call
                    os._exit(1)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)                              # Bonmin's node log
            try:
                sol = solver(**args)
                stats = solver.stats()
                out = {"x": np.array(sol["x"], dtype=float).ravel(), "f": float(sol["f"]),
                       "return_status": str(stats.get("return_status", "unknown")),
                       "success": bool(stats.get("success", False))}
            except Exception as exc:
                out = {"error": f"{type(exc).__name__}: {exc}".splitlines()[0][:200]}
            data = pickle.dumps(out)
            view = memoryview(data)
            while view:
                view = view[os.write(write_fd, view):]
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks, done, stopped = [], False, None
    deadline = time.monotonic() + max(0.0, timeout)
    try:
        while True:
            left = deadline - time.monotonic()
            stopped = interrupt.requested()
            if left <= 0 or stopped:
                break
            ready, _, _ = select.select([read_fd], [], [], min(left, _POLL_S))
            if not ready:
                continue
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                done = True
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
        if not done:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    if stopped:
        return {"error": f"interrupted ({stopped})"}
    if not done:
        return None
    try:
        return pickle.loads(b"".join(chunks))
    except Exception:  # the child died mid-answer (e.g. a crash in compiled code)
        return {"error": "the solver process ended without an answer"}


_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def _silenced():
    """Bonmin's node log ignores the log-level options that CasADi passes on: send the C-level
    standard output to /dev/null while it runs (so that ``--json`` output stays one object)."""
    sys.stdout.flush()
    _LIBC.fflush(None)
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        _LIBC.fflush(None)  # what the C libraries buffered goes to /dev/null too
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def sum_up_rounding(w: np.ndarray) -> np.ndarray:
    """Sum-up rounding of relaxed one-hot slots ``w`` (n_slots × n_modes, rows summing to 1): slot by slot
    the mode whose accumulated relaxed share most exceeds its accumulated rounded share (ties: the
    lower mode).  Returns the modes 1..n_modes."""
    acc = np.zeros(w.shape[1])
    modes = np.empty(w.shape[0], dtype=int)
    for s in range(w.shape[0]):
        acc += w[s]
        a = int(np.argmax(acc))
        modes[s] = a + 1
        acc[a] -= 1.0
    return modes


class MinlpSearch:
    """Solves :class:`SearchProblem` horizons as the MINLP (or relaxation + rounding) above.

    model_name : plant model;  free_switching : one mode per ``hold`` samples instead of per block;
    relaxed : IPOPT relaxation + sum-up rounding instead of Bonmin;  hold : ZOH slot [samples]."""

    compiled = False

    def __init__(self, model_name: str, *, free_switching: bool = False, relaxed: bool = False, hold: int = 4,
                 time_limit: float = 60.0, warm_start: bool = True):
        self.model_name, self.free_switching, self.relaxed = model_name, free_switching, relaxed
        self.hold, self.time_limit, self.warm_start = hold, time_limit, warm_start

    def _shape(self, pr: SearchProblem):
        np_ = pr.n_moves * pr.n_delta
        if not self.free_switching:
            return pr.n_moves, pr.n_delta
        if np_ % self.hold:
            raise ConfigError(f"free switching needs the horizon ({np_} samples) to be a multiple of the "
                              f"zero-order hold ({self.hold} samples).")
        return np_ // self.hold, self.hold

    def solve(self, pr: SearchProblem, p) -> MinlpResult:
        """Solve the horizon problem ``pr`` within ``time_limit`` seconds of wall time (module doc)."""
        n_slots, slot = self._shape(pr)
        nm = pr.n_modes
        # building the problem for a new shape and DVMPC2's search (the warm start) is not solving:
        # once per process, excluded from the limit as the solvers' building is (build_s)
        t0 = time.perf_counter()
        pb = _problem(self.model_name, n_slots, slot, pr.d_open, pr.d_close, len(pr.hist), nm)
        fast = searcher(self.model_name) if self.warm_start else None
        build_s = time.perf_counter() - t0
        hist = np.zeros((nm, len(pr.hist)))
        hist[np.asarray(pr.hist, dtype=int) - 1, np.arange(len(pr.hist))] = 1.0
        v_bound = max(pr.v_now, pr.v_threshold)
        v_bound -= 1e-9 * (1.0 + v_bound)  # (38) is strict: V_end equal to the bound is infeasible
        q = [pr.lambda1, pr.lambda2, pr.ts, pr.d, v_bound, pr.yref_end, pr.vref_end]
        pv = np.concatenate([pr.x0, hist.ravel(order="F"), pr.yref[:n_slots * slot], q, p])
        w0 = np.full((n_slots, nm), 1.0 / nm)
        if self.warm_start:  # DVMPC2's choice, spread over the slots (see the module doc)
            seq = np.repeat(fast.solve(pr, p).seq, pr.n_delta)[::slot]
            w0 = np.eye(nm)[seq - 1]
        x0 = np.concatenate([w0.ravel(), np.zeros(pb["n_x"] - nm * n_slots)])
        lbx = np.concatenate([np.zeros(nm * n_slots), np.full(pb["n_x"] - nm * n_slots, -np.inf)])
        ubx = np.concatenate([np.ones(nm * n_slots), np.full(pb["n_x"] - nm * n_slots, np.inf)])
        statuses, modes, objective, last_w = [], None, float("nan"), None
        fallback = timed_out = from_incumbent = False
        for with_lyapunov in ((True, False) if pr.lyapunov else (False,)):
            lbg, ubg = (pb["lbg"], pb["ubg"]) if with_lyapunov else (pb["lbg"][:-1], pb["ubg"][:-1])
            tb = time.perf_counter()
            try:
                with _silenced():  # building prints IPOPT's banner
                    solver = _solver(self.model_name, n_slots, slot, pr.d_open, pr.d_close, len(pr.hist),
                                     self.relaxed, with_lyapunov, self.time_limit, nm)
            except RuntimeError as exc:
                interrupt.check()
                statuses.append(f"error: {exc}".splitlines()[0][:120])
                continue
            build_s += time.perf_counter() - tb
            left = self.time_limit - (time.perf_counter() - t0 - build_s)
            if left <= 0:
                timed_out = True
                statuses.append("not started: time limit")
                break
            args = dict(x0=x0, p=pv, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            out = self._run(solver, args, left)
            if out is None:
                timed_out = True
                statuses.append(f"stopped at the time limit ({self.time_limit:g} s)")
                break
            if "error" in out:
                statuses.append(f"error: {out['error']}"[:120])
                if interrupt.requested():   # recorded inside a deferred block: no second attempt
                    break
                continue
            status_word = out["return_status"]
            x = out["x"]
            timed_out = status_word in _TIME_STATUSES
            incumbent = not self.relaxed and out["f"] < _NO_INCUMBENT
            statuses.append(status_word + ((" (incumbent)" if incumbent else " (no integer point)")
                                           if timed_out and not self.relaxed else ""))
            last_w = x[:nm * n_slots].reshape(n_slots, nm)
            if solver_succeeded(out) or (timed_out and incumbent):
                modes = sum_up_rounding(last_w) if self.relaxed else np.argmax(last_w, axis=1) + 1
                objective = out["f"]
                fallback = pr.lyapunov and not with_lyapunov
                from_incumbent = timed_out and incumbent
                break
            if timed_out:
                break
        solved = modes is not None
        if not solved:
            fallback = True
            if last_w is not None and np.isfinite(last_w).all():
                # an unconverged point still rounds to a valid sequence (its cost is evaluated below)
                w = np.clip(last_w, 0.0, 1.0)
                modes = sum_up_rounding(w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12))
            else:  # nothing usable: keep the applied mode, flagged
                modes = np.full(n_slots, pr.last_mode)
        solve_s = time.perf_counter() - t0 - build_s
        cost, feasible = evaluate_plan(self.model_name, pr, np.repeat(modes, slot), p)
        status = ("time limit" if timed_out else "not solved" if not solved
                  else "solved without lyapunov" if fallback else "solved")
        return MinlpResult(tuple(int(m) for m in modes), cost, feasible, 0, fallback, status=status,
                           solver_status="; ".join(statuses), solve_s=solve_s, objective=objective, slot=slot,
                           build_s=build_s, time_limit=self.time_limit, incumbent=from_incumbent)

    def _run(self, solver, args: dict, left: float) -> "dict | None":
        """One solver call given ``left`` seconds: in a child process that is killed at the limit
        (POSIX), else in this process under the solver's own limits."""
        if hasattr(os, "fork"):
            out = _solve_in_child(solver, args, left)
            interrupt.check()
            return out
        try:
            # solving prints Bonmin's log; Bonmin (Cbc) installs a SIGINT handler of its own, keeps
            # it, and answers Ctrl-C with USER_INTERRUPT
            with _silenced(), interrupt.foreign(("USER_INTERRUPT",)) as caught:
                sol = solver(**args)
                stats = solver.stats()
                caught(stats.get("return_status", ""))
        except RuntimeError as exc:  # a solver error is a status, never an exception in the loop
            interrupt.check()
            return {"error": str(exc).splitlines()[0][:200]}
        interrupt.check()
        return {"x": np.array(sol["x"], dtype=float).ravel(), "f": float(sol["f"]),
                "return_status": str(stats.get("return_status", "unknown")), "success": bool(stats.get("success"))}


class MIMPC(ModeMPC):
    """MI-MPC reference controller (see module doc); ``last_result`` is the last :class:`MinlpResult`
    (``status`` its word, ``solver_status`` the solvers' return statuses).

    Step statuses: DVMPC2's ``ok``, ``fallback`` and ``hold``; ``time-limit`` when the solve was stopped by
    ``time_limit`` and Bonmin's best integer point is applied (an answer that is not proven optimal, as
    DVMPC2's ``budget``); ``solver-failed`` when no solve converged and none had an integer point (the
    last iterate rounded, or the applied mode kept).  Both are counted with the other statuses in
    the run's summary, which also says in words what they applied (:meth:`step_warnings`)."""

    name = "mimpc"
    settings_cls = MIMPCSettings

    def _make_search(self, params, native):
        s = self.settings
        return MinlpSearch(params.MODEL, free_switching=bool(s.free_switching), relaxed=bool(s.relaxed),
                           hold=self.hold_samples, time_limit=s.time_limit)

    def step(self, m: Measurement) -> int:
        s = self.settings
        mode = self._mpc_step(m, s.n_moves, s.n_delta, s.lambda1, s.lambda2, s.d, s.v_threshold, True)
        res = self.last_result
        if self.status != "hold" and not res.success:
            # stopped by the time limit with Bonmin's best integer point, which is applied: an anytime
            # answer (like DVMPC2's "budget"), not a failure; else no converged solve was usable
            self.status = "time-limit" if res.incumbent else "solver-failed"
        return mode

    def step_warnings(self, counts) -> list[str]:
        """A sentence for the run's summary when some solves did not converge (the counts alone do not
        say what was applied): how many of the solves (the steps outside the hold) applied Bonmin's
        best integer point at the time limit, how many had nothing converged to apply."""
        limited, failed = counts.get("time-limit", 0), counts.get("solver-failed", 0)
        if not limited and not failed:
            return []
        solves = sum(counts.values()) - counts.get("hold", 0)
        return [f"mimpc: {limited + failed} of {solves} solves did not converge (time_limit {self.settings.time_limit:g} s): "
                f"{limited} stopped by the limit applied Bonmin's best integer point ('time-limit', not proven "
                f"optimal), {failed} had nothing converged to apply and rounded the last iterate or kept the applied "
                f"mode ('solver-failed'). Those steps are not the MINLP optimum; raise time_limit (a solve at the "
                f"paper's size takes seconds) for a reference run."]
