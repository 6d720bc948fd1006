"""The blackbox that backends optimise: points in, outcomes out, through the journal.

:class:`Problem` is what every backend sees.  It knows the free parameters (bounds, scale, type),
the start point, the seed and the block size, and it evaluates blocks of points with
:meth:`Problem.evaluate`, which

1. turns each point into the controller's settings and an evaluation key (:func:`eval_key` of the
   values as evaluated — integers rounded, so two real points that round to the same integers are
   one evaluation);
2. numbers the distinct points in the order the backend asks for them (``index``), so that a
   backend that is deterministic given its outcomes asks for the same points in the same order on
   every run — serial or parallel, interrupted or not;
3. serves a point already in the journal (finished before a kill, or asked twice) from there,
   without running it again or recording it again;
4. runs the new points of the block on the executor (all their scenarios at once) and appends each
   point's record to the journal the moment its last scenario finishes;
5. stops at the evaluation budget (distinct points; points past it come back as ``None``) or at
   the wall-time budget of this invocation.

Outcomes are :class:`Outcome`: the aggregated objective and the signed constraint violations
(``<= 0`` satisfied) or ``failed`` — never NaN.  The evaluation callbacks of the backends never
raise (NOMAD's C++ would abort); they read :attr:`Problem.stopped`.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Mapping, Sequence

from pneumaopt import interrupt
from pneumaopt.errors import ConfigError

from .evaluate import assemble, eval_key, task
from .job import Job
from .journal import Journal


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a backend learns of one point.

    index      : the evaluation index; ``failed``: the evaluation failed (infeasible)
    objective  : the aggregated objective (None when failed)
    violations : the signed, scaled constraint violations (``<= 0`` satisfied; empty when failed)
    """

    index: int
    failed: bool
    objective: float | None
    violations: tuple[float, ...]

    @property
    def feasible(self) -> bool:
        return (not self.failed) and all(v <= 0.0 for v in self.violations)

    @property
    def violation(self) -> float:
        return float(sum(max(0.0, v) for v in self.violations))


class Problem:
    """The job's blackbox on an executor and a journal (see the module documentation)."""

    def __init__(self, job: Job, journal: Journal, executor, *, progress: Callable[[Mapping[str, Any]], None] | None = None,
                 seconds: float | None = None):
        self.job = job
        self.journal = journal
        self.executor = executor
        self.progress = progress
        self.seconds = seconds if seconds is not None else job.seconds
        self.free = job.free
        self.n = len(job.free)
        self.n_violations = sum(len(c.violations(0.0)) for c in job.constraints)
        self.seed = job.seed
        self.block = job.block
        self.budget = job.evaluations
        self.counter = 0            # distinct points asked for so far (this run, in request order)
        self.served = 0             # of which served from the journal
        self.evaluated = 0          # of which run now
        self.stopped = False
        self.stop_reason = ""
        self.mismatches = 0         # points served whose recorded index differs (a replay that diverged)
        self._keys: dict[str, int] = {}
        self._t0 = time.monotonic()
        self.f_scale = 1.0          # largest |objective| seen so far (for the backends' failure values)
        self.v_scale = 1.0          # largest |violation| seen so far

    # ---- coordinates ----------------------------------------------------------------------------
    def to_x(self, u: Sequence[float]) -> dict[str, float]:
        """Unit coordinates (one per free parameter, in [0, 1]) to values by name.  A coordinate
        equal to the start point's gives the start value exactly (the log map does not round-trip
        to the last bit)."""
        su = self.start_u()
        start = self.job.start()
        return {f.name: (float(start[f.name]) if float(ui) == s0 else f.from_unit(ui))
                for f, ui, s0 in zip(self.free, u, su)}

    def to_u(self, x: Mapping[str, float]) -> list[float]:
        return [f.to_unit(float(x[f.name])) for f in self.free]

    def start_u(self) -> list[float]:
        return self.to_u(self.job.start())

    # ---- evaluation -----------------------------------------------------------------------------
    def _check_time(self) -> None:
        if self.seconds is not None and time.monotonic() - self._t0 >= self.seconds:
            self.stopped = True
            self.stop_reason = f"wall-time budget of {self.seconds:g} s reached"

    def evaluate(self, points: Sequence[Mapping[str, float]]) -> list[Outcome | None]:
        """Evaluate a block of points (values by name); ``None`` for points past the budget."""
        interrupt.check()       # a backend's library may have swallowed Ctrl-C or SIGTERM: stop here
        out: list[Outcome | None] = [None] * len(points)
        new: list[tuple[int, int, dict[str, float], dict[str, float]]] = []   # (slot, index, x, settings)
        self._check_time()
        for slot, p in enumerate(points):
            x = {f.name: (float(int(round(float(p[f.name])))) if f.integer else float(p[f.name])) for f in self.free}
            key = eval_key(x, self.job.names)
            if key in self._keys:                      # asked before in this run
                rec = self.journal.by_key.get(key)
                if rec is not None:
                    out[slot] = self._outcome(rec)
                else:                                  # the same point twice in one block
                    new.append((slot, self._keys[key], x, {}))
                continue
            if self.stopped or self.counter >= self.budget:
                self.stopped = True
                self.stop_reason = self.stop_reason or f"evaluation budget of {self.budget} reached"
                continue
            index = self.counter
            self.counter += 1
            self._keys[key] = index
            rec = self.journal.by_key.get(key)
            if rec is not None:                        # finished in an earlier invocation
                if rec["index"] != index:
                    self.mismatches += 1
                self.served += 1
                out[slot] = self._outcome(rec)
                self._report(rec, served=True)
                continue
            new.append((slot, index, x, {}))
        if new:
            self._run(new, out)
        for o in out:
            if o is not None and not o.failed:
                self.f_scale = max(self.f_scale, abs(o.objective))
                self.v_scale = max([self.v_scale] + [abs(v) for v in o.violations])
        return out

    def _run(self, new, out) -> None:
        job = self.job
        ns = len(job.scenarios)
        tasks, owners, records = [], [], {}
        firsts: dict[int, int] = {}
        for k, (slot, index, x, _) in enumerate(new):
            if index in firsts:                        # a duplicate within the block: filled in below
                continue
            firsts[index] = k
            try:
                settings = job.settings(x)
            except ConfigError as exc:
                rec = assemble(job, index, x, [{"status": "failed", "reason": f"invalid settings: {exc}",
                                                "metrics": {}, "wall_s": 0.0, "worker": ""}] * ns)
                self._finish(rec)
                records[index] = rec
                continue
            for s in range(ns):
                tasks.append(task(job, settings, s))
                owners.append((index, x, s))
        partial: dict[int, list] = {}

        def on_done(i, res):
            index, x, s = owners[i]
            slots = partial.setdefault(index, [None] * ns)
            slots[s] = res
            if all(r is not None for r in slots):
                rec = assemble(job, index, x, slots)
                self._finish(rec)
                records[index] = rec

        if tasks:
            self.executor.map(tasks, on_done)
        for slot, index, x, _ in new:
            out[slot] = self._outcome(records[index])

    def _finish(self, rec) -> None:
        self.journal.append(rec)
        self.evaluated += 1
        self._report(rec, served=False)

    def _report(self, rec, served: bool) -> None:
        if self.progress is not None:
            self.progress(rec)

    @staticmethod
    def _outcome(rec: Mapping[str, Any]) -> Outcome:
        if rec["status"] != "ok":
            return Outcome(int(rec["index"]), True, None, ())
        return Outcome(int(rec["index"]), False, float(rec["objective"]), tuple(float(v) for v in rec["violations"]))

    # ---- the values backends give to optimisers that cannot take failures -----------------------
    def failure_objective(self) -> float:
        """A finite objective for a failed point: 10 × the largest |objective| seen so far (≥ 10)."""
        return 10.0 * self.f_scale

    def failure_violation(self) -> float:
        """A finite, violated constraint value for a failed point: 10 × the largest |violation| seen (≥ 10)."""
        return 10.0 * self.v_scale

    def penalised(self, o: Outcome | None) -> float:
        """The exact-penalty objective ``f + penalty · Σ max(0, v_i)`` (failed: :meth:`failure_objective`
        plus the penalty times :meth:`failure_violation`)."""
        if o is None or o.failed:
            return self.failure_objective() + self.job.penalty * self.failure_violation()
        return float(o.objective) + self.job.penalty * o.violation
