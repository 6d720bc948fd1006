"""The ``nomad`` backend: NOMAD 4's mesh adaptive direct search (MADS) through PyNomadBBO, as
Qi, Bone & Zhang 2019, §4 tuned its controllers.

* Variables: real parameters are searched in their unit coordinates in [0, 1] (log scale for
  ``log = true``); integer parameters in their own values, declared ``I`` in ``BB_INPUT_TYPE``.
* Outputs: ``OBJ`` then one ``PB`` (progressive barrier, ``barrier = "pb"``) or ``EB`` (extreme
  barrier) output per constraint bound, the scaled signed violation (``<= 0`` satisfied).
* Block evaluation: ``BB_MAX_BLOCK_SIZE`` is the job's ``block``; every block goes to the executor
  at once, so the points of a block run in parallel.  The block size is a job setting, never the
  worker count, so the run does not depend on how many workers there are.
* Start: the job's start point; when its evaluation fails (NOMAD cannot start from a failed
  point) the first non-failing point of seeded uniform samples (:func:`first_point`).
* A failed evaluation is returned to NOMAD as a failed evaluation (infeasible).  Points past the
  budget are returned as failed too, without running: the callback never raises, because an
  exception inside it aborts the C++ library.
* ``opportunistic = false`` in ``[backend]`` sets ``EVAL_OPPORTUNISTIC false``: NOMAD then fills
  its blocks (more points per iteration, better use of parallel workers).
* ``SEED`` is the job's seed; ``MAX_BB_EVAL`` is the budget left plus a block (see :func:`run`): the
  budget itself is counted by :class:`~tuning.problem.Problem`.  The points NOMAD asks for do not
  depend on the budget, so a resumed job with a larger budget continues the same search.
  ``PyNomad.setSeed(seed)`` before each run: PyNomadBBO keeps its generator's state between runs
  in one process.  NOMAD's cache, history and solution
  files are not used (``HISTORY_FILE`` / ``SOLUTION_FILE`` make PyNomadBBO 4.6.0 abort or hang when
  an evaluation fails): the journal is the record, and on resume NOMAD is run again from the start
  with the finished points served from the journal, which replays its search exactly.
"""
from __future__ import annotations

import contextlib
import os
import sys

from pneumaopt import interrupt
from pneumaopt.errors import ConfigError


def _params(problem, max_bb_eval: int) -> list[str]:
    kinds = " ".join("I" if f.integer else "R" for f in problem.free)
    out = "OBJ" + (" " + " ".join([problem.job.barrier.upper()] * problem.n_violations) if problem.n_violations else "")
    return [f"BB_OUTPUT_TYPE {out}", f"BB_INPUT_TYPE ( {kinds} )", f"MAX_BB_EVAL {max_bb_eval}",
            f"BB_MAX_BLOCK_SIZE {problem.block}", f"SEED {problem.seed}", "DISPLAY_DEGREE 0",
            "NB_THREADS_PARALLEL_EVAL 1"] + ([] if problem.job.opportunistic else ["EVAL_OPPORTUNISTIC false"])


def _to_nomad(problem, x) -> list[float]:
    return [float(x[f.name]) if f.integer else f.to_unit(float(x[f.name])) for f in problem.free]


def _from_nomad(problem, coords) -> dict[str, float]:
    return {f.name: (float(round(c)) if f.integer else f.from_unit(c)) for f, c in zip(problem.free, coords)}


@contextlib.contextmanager
def _stdout_to_stderr():
    """NOMAD's C++ prints notices on the process's stdout (e.g. "All variables are granular ...");
    stdout belongs to ``--json``, so file descriptor 1 points at stderr while NOMAD runs."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def first_point(problem):
    """A start point NOMAD can use: the job's start, or — when that evaluation fails, which NOMAD
    cannot start from — the first of seeded uniform samples (blocks of ``block``,
    ``numpy.random.default_rng(seed)``) that does not fail.  None when the budget runs out first."""
    import numpy as np
    start = dict(problem.job.start())
    o = problem.evaluate([start])[0]
    if o is not None and not o.failed:
        return start
    rng = np.random.default_rng(problem.seed)
    while not problem.stopped:
        pts = [problem.to_x(u) for u in rng.random((problem.block, problem.n))]
        for p, o in zip(pts, problem.evaluate(pts)):
            if o is not None and not o.failed:
                return p
    return None


def run(problem) -> str:
    try:
        import PyNomad
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ConfigError(f"backend 'nomad' needs PyNomadBBO ({exc}). Install it: pip install PyNomadBBO==4.6.0") from None

    lb = [f.low if f.integer else 0.0 for f in problem.free]
    ub = [f.high if f.integer else 1.0 for f in problem.free]
    start = first_point(problem)
    if start is None:
        return problem.stop_reason or "no point could be evaluated"
    x0 = _to_nomad(problem, start)

    def block_cb(block):
        n = block.size()
        if interrupt.requested():           # stopping: fail the rest without running them
            return [False] * n
        pts = []
        for k in range(n):
            p = block.get_x(k)
            pts.append(_from_nomad(problem, [p.get_coord(i) for i in range(p.size())]))
        try:
            outcomes = problem.evaluate(pts)
        except BaseException as exc:  # never raise into NOMAD: record and stop
            problem.stopped = True
            problem.stop_reason = f"interrupted: {type(exc).__name__}: {exc}"
            problem.error = exc
            return [False] * n
        ok = []
        for k, o in enumerate(outcomes):
            if o is None or o.failed:
                ok.append(False)
                continue
            values = [repr(float(o.objective))] + [repr(float(v)) for v in o.violations]
            block.get_x(k).setBBO(" ".join(values).encode("utf-8"))
            ok.append(True)
        return ok

    problem.error = None
    # NOMAD's count includes its re-asking for x0 (served from the journal, not counted against
    # our budget); one block of margin more, so that NOMAD never stops before our budget does
    # (the points it asks for do not depend on MAX_BB_EVAL: it never trims its trial lists)
    max_bb_eval = max(0, problem.budget - problem.counter) + 1 + problem.block
    # PyNomadBBO keeps its random number generator across calls in one process: seed it anew so
    # that every run (a fresh process or not, resumed or not) asks for the same points
    PyNomad.setSeed(int(problem.seed))
    # NOMAD installs a SIGINT handler of its own while it runs and stops with "Ctrl-C" as its
    # stop reason: the same interrupt as anywhere else (pneumaopt.interrupt), never a finished run
    with _stdout_to_stderr(), interrupt.foreign(("ctrl-c",)) as caught:
        result = PyNomad.optimize(block_cb, x0, lb, ub, _params(problem, max_bb_eval))
        caught(result.get("stop_reason", ""))
    interrupt.check()
    if problem.error is not None:
        raise problem.error
    if problem.stopped:
        return problem.stop_reason
    return str(result.get("stop_reason", "NOMAD finished"))
