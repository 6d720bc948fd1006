"""The ``nlopt:*`` backends: derivative-free algorithms of NLopt in the unit coordinates.

=============  ==================  ======================================================
name           NLopt algorithm     constraints
=============  ==================  ======================================================
``cobyla``     ``LN_COBYLA``       native inequality constraints (the scaled violations)
``bobyqa``     ``LN_BOBYQA``       exact penalty
``newuoa``     ``LN_NEWUOA_BOUND`` exact penalty
``sbplx``      ``LN_SBPLX``        exact penalty
``direct``     ``GN_DIRECT_L``     exact penalty (global; the start point is not used)
=============  ==================  ======================================================

* Search space: every free parameter in its unit coordinate in [0, 1] (log scale for
  ``log = true``); the local algorithms start at the job's start point with an initial step of
  0.25.
* Integers: NLopt searches reals; the value is rounded inside the evaluation, so the objective is
  piecewise constant in that coordinate and two points that round alike are one evaluation
  (served from the journal the second time).
* Exact penalty: ``f + penalty · Σ max(0, v_i)`` with ``v_i`` the constraint violations scaled by
  their bound (``penalty`` from the job's ``[backend]``, default 100 objective units per unit of
  relative violation — at SPS ≤ 15, an SPS of 15.15 costs 1 s·mm of ITAE).
* Failed points: NLopt cannot take a failure, so a failed point gets a finite bad value: an
  objective of 10 × the largest |objective| seen so far and, for COBYLA, violations of 10 × the
  largest |violation| seen so far (never NaN, and deterministic given the evaluation order).
* Restarts: when an algorithm converges before the budget is used, it is run again from a seeded
  uniform point (``numpy.random.default_rng(seed)``), so every backend uses the same budget; the
  run ends when 20 restarts in a row bring no new point (DIRECT, which ignores the start, after
  one).  A run that meets ``max(10, 4n)`` failed points in a row is stopped and restarted the same
  way: a plateau of failure values gives a local algorithm nothing to follow.
* One point at a time: these algorithms ask for one point per call, so the executor runs that
  point's scenarios in parallel but not several points.  Budget and wall time stop the run with
  ``nlopt.ForcedStop``.  ``nlopt.srand(seed)`` seeds the library.
"""
from __future__ import annotations

import nlopt as _nlopt
import numpy as np

from pneumaopt import interrupt

ALGORITHMS = {"cobyla": "LN_COBYLA", "bobyqa": "LN_BOBYQA", "newuoa": "LN_NEWUOA_BOUND", "sbplx": "LN_SBPLX",
              "direct": "GN_DIRECT_L"}


def cobyla(problem) -> str:
    return run(problem, "cobyla")


def bobyqa(problem) -> str:
    return run(problem, "bobyqa")


def newuoa(problem) -> str:
    return run(problem, "newuoa")


def sbplx(problem) -> str:
    return run(problem, "sbplx")


def direct(problem) -> str:
    return run(problem, "direct")


def run(problem, algorithm: str) -> str:
    code = getattr(_nlopt, ALGORITHMS[algorithm])
    n = problem.n
    opt = _nlopt.opt(code, n)
    _nlopt.srand(int(problem.seed))
    opt.set_lower_bounds([0.0] * n)
    opt.set_upper_bounds([1.0] * n)
    opt.set_maxeval(max(10 * problem.budget, 100))
    opt.set_xtol_rel(1e-8)
    opt.set_xtol_abs(1e-6)
    if algorithm != "direct":
        opt.set_initial_step(0.25)
    native = algorithm == "cobyla" and problem.n_violations > 0
    last: dict = {}
    streak = [0]
    stuck = max(10, 4 * n)

    def outcome(u):
        if interrupt.requested():               # NLopt turns an exception here into a forced stop
            raise _nlopt.ForcedStop("interrupted")
        key = tuple(float(v) for v in u)
        if last.get("u") == key:
            return last["o"]
        o = problem.evaluate([problem.to_x(u)])[0]
        if o is None:
            raise _nlopt.ForcedStop(problem.stop_reason)
        last.update(u=key, o=o)
        streak[0] = streak[0] + 1 if o.failed else 0
        if streak[0] >= stuck:                  # lost on a plateau of failures: restart elsewhere
            streak[0] = 0
            raise _nlopt.ForcedStop("restart")
        return o

    def objective(u, grad):
        o = outcome(u)
        if native:
            return problem.failure_objective() if o.failed else float(o.objective)
        return problem.penalised(o)

    if native:
        def constraints(result, u, grad):
            o = outcome(u)
            for i in range(problem.n_violations):
                result[i] = problem.failure_violation() if o.failed else float(o.violations[i])
        opt.add_inequality_mconstraint(constraints, [0.0] * problem.n_violations)
    opt.set_min_objective(objective)
    u0 = [min(1.0, max(0.0, v)) for v in problem.start_u()]
    rng = np.random.default_rng(problem.seed)
    runs, stale = 0, 0
    while True:
        before = problem.counter
        runs += 1
        try:
            opt.optimize(u0)
        except KeyboardInterrupt:
            raise
        except _nlopt.ForcedStop:
            if problem.stopped:
                return problem.stop_reason + f" ({runs} NLopt run(s))"
        except (_nlopt.RoundoffLimited, ValueError, RuntimeError) as exc:
            if problem.stopped:
                return problem.stop_reason + f" ({runs} NLopt run(s))"
            if isinstance(exc, (ValueError, RuntimeError)) and "ForcedStop" not in type(exc).__name__ and runs == 1 \
                    and problem.counter == before:
                return f"NLopt {ALGORITHMS[algorithm]} failed: {type(exc).__name__}: {exc}"
        finally:
            interrupt.check()                   # an interrupt is never a converged run or a restart
        if problem.stopped:
            return problem.stop_reason + f" ({runs} NLopt run(s))"
        stale = stale + 1 if problem.counter == before else 0
        if stale >= 20 or algorithm == "direct" and stale >= 1:
            return f"NLopt {ALGORITHMS[algorithm]} converged; restarts bring no new points ({runs} run(s))"
        u0 = rng.random(n).tolist()             # converged with budget left: restart
        last.clear()
