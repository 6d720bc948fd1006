"""Running a tuning job: :func:`tune` (the function behind ``pneumaopt tune``) and :class:`TuneResult`.

``tune(job, out)`` opens (or resumes) the output folder, runs the job's backend on a
:class:`~tuning.problem.Problem` with the right executor, and writes the results:

* ``OUT/journal.jsonl`` — every finished evaluation (:mod:`tuning.journal`);
* ``OUT/job.json`` — the job's identity (hashes, the job text) for resuming;
* ``OUT/history.csv``, ``OUT/convergence.png`` — one row per evaluation, the convergence plot;
* ``OUT/tuned.toml`` — the best feasible point as a controller config (when there is one);
* ``OUT/summary.json`` — what ``--json`` prints.

Resuming: running the same job on an existing folder runs the backend again from its start with
the same seed; every point already in the journal is served from it without running, so the
search replays exactly up to where it was stopped and goes on from there.  A job killed at any
moment (Ctrl-C, SIGTERM, SIGKILL) loses only the evaluations in flight and repeats none.

The job is checked against the folder on resume by its *problem hash*: the SHA-256 of everything
that decides which points are evaluated and what they give (plant parameters, controller, fixed
settings, free parameters, scenarios, objective, constraints, backend and its options, seed).  A
different problem in an existing folder is an error (exit 2: use another ``--out`` or delete the
folder).  The budget (evaluations, seconds), the per-simulation timeout, the workers and the
scheduler may change between runs — raising ``evaluations`` continues a finished job; the backends
ask for the same points whatever the budget.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping

from pneumaopt import atomic, interrupt
from pneumaopt.errors import ConfigError
from pneumaopt.results import Result, StatusTable, jsonable

from .backends import get_backend
from .export import (best_record, bound_advice, convergence_figure, on_bounds, tuned_config, write_history,
                     write_tuned)
from .job import Job
from .journal import Journal
from .pool import make_executor
from .problem import Problem
from .progress import Progress


def problem_hash(job: Job) -> str:
    """SHA-256 of the job's problem (see the module documentation)."""
    return hashlib.sha256(json.dumps(problem_doc(job), sort_keys=True).encode()).hexdigest()


def problem_doc(job: Job) -> dict[str, Any]:
    """What :func:`problem_hash` hashes, as plain data (kept in ``job.json`` to name what differs)."""
    return {"plant_model": job.plant_model, "plant_params": {k: repr(v) for k, v in job.plant_params.items()},
           "controller": job.controller, "fixed": {k: repr(v) for k, v in sorted(job.fixed.items())},
           "free": [dataclasses.asdict(f) for f in job.free],
           "scenarios": [dataclasses.asdict(s) for s in job.scenarios], "objective": job.objective,
           "aggregate": job.aggregate, "constraints": [dataclasses.asdict(c) for c in job.constraints],
           "backend": job.backend, "seed": job.seed, "block": job.block, "barrier": job.barrier,
           "penalty": job.penalty, "opportunistic": job.opportunistic}


def _short(value, width: int = 60) -> str:
    text = json.dumps(value, sort_keys=True) if not isinstance(value, str) else repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def problem_differences(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """The settings that differ between two :func:`problem_doc` s, each as "key old vs new"."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "(none)"), new.get(key, "(none)")
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += problem_differences(a, b, f"{prefix}{key}.")
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and all(
                isinstance(x, Mapping) and isinstance(y, Mapping) for x, y in zip(a, b)):
            for i, (x, y) in enumerate(zip(a, b)):
                out += problem_differences(x, y, f"{prefix}{key}[{i}].")
        else:
            out.append(f"{prefix}{key} {_short(a)} vs {_short(b)}")
    return out


#: the status words of a :class:`TuneResult`
TUNE_STATUS = StatusTable("tuning", {
    "feasible": (True, "a feasible point was found and exported (tuned.toml)"),
    "infeasible": (False, "no evaluated point met every constraint; nothing was exported"),
    "interrupted": (False, "stopped by Ctrl-C or SIGTERM; the journal holds what was evaluated, no tuned.toml"),
})
#: ``TuneResult.status`` of a run stopped by Ctrl-C or SIGTERM
STATUS_INTERRUPTED = "interrupted"


@dataclasses.dataclass
class TuneResult(Result):
    """The outcome of a tuning job.

    success     : a feasible point was found (``tuned.toml`` written); ``status`` a word of
                  :data:`TUNE_STATUS`: ``feasible``, ``infeasible`` or ``interrupted``
                  (:data:`STATUS_INTERRUPTED`: stopped by Ctrl-C or SIGTERM, no ``tuned.toml``)
    message     : why the backend stopped
    best        : the best feasible journal record (None if none)
    x           : its free parameters by name; ``objective`` its objective; ``constraints`` its values
    evaluations : evaluations in the journal; ``evaluated`` run in this invocation; ``served`` served
                  from the journal; ``failed`` failed evaluations in the journal
    start       : the record of the start point, if it was evaluated
    wall_s      : wall time of this invocation [s]; ``workers``: the executor's workers
    files       : name -> path of what was written; ``repaired``: what the journal repair did
    """

    success: bool
    status: str
    message: str
    best: Mapping[str, Any] | None
    evaluations: int
    evaluated: int
    served: int
    failed: int
    start: Mapping[str, Any] | None
    wall_s: float
    workers: int
    files: dict[str, str]
    repaired: str
    job: Job

    STATUS = TUNE_STATUS

    @property
    def x(self):
        return None if self.best is None else dict(self.best["x"])

    @property
    def objective(self):
        return None if self.best is None else self.best["objective"]

    @property
    def constraints(self):
        return None if self.best is None else dict(self.best["constraints"])

    @property
    def on_bound(self) -> list[dict[str, Any]]:
        """The best point's free parameters on a bound of their range (:func:`tuning.export.on_bounds`)."""
        return [] if self.best is None else on_bounds(self.job, self.best["x"])

    def to_dict(self) -> dict[str, Any]:
        return {**self.result_fields(), "job": self.job.path, "controller": self.job.controller, "backend": self.job.backend,
                "seed": self.job.seed, "objective_metric": self.job.objective, "aggregate": self.job.aggregate,
                "best": None if self.best is None else {
                    "index": self.best["index"], "x": self.best["x"], "objective": self.best["objective"],
                    "constraints": self.best["constraints"], "metrics": self.best["metrics"]},
                "start": None if self.start is None else {
                    "x": self.start["x"], "status": self.start["status"], "objective": self.start.get("objective"),
                    "constraints": self.start.get("constraints"), "feasible": self.start.get("feasible")},
                "evaluations": self.evaluations, "evaluated": self.evaluated, "served": self.served,
                "failed": self.failed, "wall_s": self.wall_s, "workers": self.workers, "files": self.files,
                "repaired": self.repaired, "on_bound": self.on_bound,
                "bound_advice": bound_advice(self.on_bound) or None}

    def format(self) -> str:
        job = self.job
        lines = [f"tuning job {job.path}: {job.controller} on {job.plant}, backend {job.backend}, seed {job.seed}",
                 f"  stopped: {self.message}",
                 f"  evaluations: {self.evaluations} in the journal ({self.evaluated} run now, {self.served} served "
                 f"from the journal, {self.failed} failed); {self.wall_s:.1f} s wall with {self.workers} worker(s)"]
        if self.repaired:
            lines.append(f"  journal repaired: {self.repaired}")
        head = f"  {'':<12}" + "".join(f"{n:>14}" for n in job.names) + f"{job.objective:>14}" + "".join(
            f"{c.label:>22}" for c in job.constraints)
        lines.append(head)
        for label, rec in (("start", self.start), ("best", self.best)):
            if rec is None:
                lines.append(f"  {label:<12}" + ("(not evaluated)" if label == "start" else "(no feasible point)"))
                continue
            row = f"  {label:<12}" + "".join(f"{rec['x'][n]:>14.6g}" for n in job.names)
            if rec["status"] != "ok":
                row += f"  failed: {rec['reason']}"
            else:
                row += f"{rec['objective']:>14.6g}" + "".join(f"{rec['constraints'][c.label]:>22.6g}" for c in job.constraints)
                if not rec.get("feasible"):
                    row += "  (infeasible)"
            lines.append(row)
        if self.best is not None:
            lines.append("  per scenario (best): " + "; ".join(
                f"{lab}: " + ", ".join(f"{k} {v:.4g}" for k, v in m.items() if k in (job.objective, *[c.metric for c in job.constraints]) and v is not None)
                for lab, m in self.best["metrics"].items()))
        if self.on_bound:
            lines.append(f"  on a bound: {bound_advice(self.on_bound)}")
        for key, path in self.files.items():
            lines.append(f"  {key + ' written':<22} {path}")
        return "\n".join(lines)


def _check_folder(job: Job, out: Path) -> bool:
    """Write or check ``OUT/job.json``; True when resuming."""
    ident = out / "job.json"
    phash = problem_hash(job)
    if ident.exists():
        try:
            doc = json.loads(ident.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{ident}: cannot be read ({exc}); it identifies the job of this output folder. "
                              "Delete the folder to start afresh.") from None
        if doc.get("problem_sha256") != phash:
            diffs = problem_differences(doc["problem"], problem_doc(job)) if isinstance(doc.get("problem"), dict) else []
            what = (f"it differs in {'; '.join(diffs[:4])}" + (f" and {len(diffs) - 4} more" if len(diffs) > 4 else "")
                    + " (the folder's vs this job's)") if diffs else (
                f"problem hash {str(doc.get('problem_sha256'))[:12]}, here {phash[:12]}")
            raise ConfigError(f"output folder '{out}' holds a different tuning job ({doc.get('job')!r}): {what}; only "
                              "the budget, timeout and workers may change on resume. Use another --out folder or "
                              "delete this one.")
        return True
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out '{out}' is a file; a tuning job writes into a folder (journal, history, tuned.toml). "
                          f"Give a new or empty folder, or the folder of this job to resume it.")
    if (out / "journal.jsonl").exists():
        raise ConfigError(f"output folder '{out}' has a journal.jsonl but no job.json, so the job it belongs to is "
                          "unknown. Use another --out folder or delete this one.")
    if out.is_dir():
        others = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
        if others:
            raise ConfigError(f"output folder '{out}' is not empty ({', '.join(others[:3])}"
                              f"{', ...' if len(others) > 3 else ''}) and is not a tuning folder (no job.json): it "
                              f"would be written into. Give a new or empty folder, or the folder of this job.")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out '{out}': cannot create the folder ({exc.strerror or exc}). Choose a folder you can "
                          f"write to.") from None
    atomic.write_text(ident, json.dumps({"job": str(Path(job.path).resolve()), "job_sha256": job.text_hash,
                                         "problem_sha256": phash, "problem": problem_doc(job)},
                                        indent=1, sort_keys=True))
    return False


def tune(job: Job, out: "str | Path", *, workers: int | None = None, scheduler: str | None = None,
         evaluator: "Callable | str | None" = None, progress: bool = True, seconds: float | None = None,
         plot: bool = True, executor=None) -> TuneResult:
    """Run (or resume) ``job`` writing into folder ``out``.

    workers   : local worker processes (default: the job's); ``scheduler`` a Dask scheduler address
                (default: the job's, else ``PNEUMAOPT_DASK_SCHEDULER``)
    evaluator : replaces the closed-loop simulation of a task (a picklable top-level function or
                "module:function"; see :mod:`tuning.evaluate`) — for testing the machinery
    progress  : draw the progress bar on stderr; ``seconds`` overrides the job's wall-time budget
    plot      : write ``convergence.png``
    executor  : run the tasks on this executor instead of one made from ``workers`` / ``scheduler``
                (e.g. a :class:`~tuning.pool.RemoteExecutor` of a pool shared with other jobs)
    """
    out = Path(out)
    t0 = time.monotonic()
    if seconds is not None and (isinstance(seconds, bool) or not isinstance(seconds, (int, float))
                                or not (0 < seconds < math.inf)):
        raise ConfigError(f"--seconds must be a positive number of seconds (the wall-time budget of this run), got "
                          f"{seconds!r}. Give e.g. --seconds 600, or leave it out for the job's budget.")
    _check_folder(job, out)
    journal = Journal(out / "journal.jsonl")
    nworkers = int(workers if workers is not None else job.workers)
    if nworkers < 1:
        raise ConfigError(f"--workers must be >= 1, got {nworkers}.")
    bar = Progress(job, enabled=progress)
    if executor is None:
        executor = make_executor(nworkers, scheduler or job.scheduler, evaluator, job.timeout)
    else:
        nworkers = int(getattr(executor, "workers", nworkers))
    problem = Problem(job, journal, executor, progress=bar.update, seconds=seconds)
    stopped_by = None
    with interrupt.handling():              # Ctrl-C and SIGTERM alike, also when called as a library
        try:
            message = get_backend(job.backend)(problem)
            interrupt.check()               # an interrupt a backend's library swallowed
        except KeyboardInterrupt as exc:
            stopped_by = interrupt.Interrupted.from_exception(exc)
        finally:
            with interrupt.deferred(reraise=False):
                bar.close()
                executor.close()
                journal.close()
        if stopped_by is None:
            return _finish(job, out, journal, problem, message, plot=plot, t0=t0,
                           workers=getattr(executor, "workers", nworkers))
        # the journal is complete: write what follows from it (never tuned.toml), then stop
        with interrupt.deferred(reraise=False):
            res = _finish(job, out, journal, problem, f"interrupted ({stopped_by.signal})", plot=plot, t0=t0,
                          workers=getattr(executor, "workers", nworkers), interrupted=True)
        others = ", ".join(Path(f).name for k, f in res.files.items() if k != "journal")
        raise interrupt.Interrupted(stopped_by.signal, saved=(
            f"{res.evaluations} finished evaluation(s) are in {res.files['journal']} (and {others}); no tuned.toml "
            f"from an interrupted search. Run the same command again to resume"))


def _finish(job: Job, out: Path, journal: Journal, problem: Problem, message: str, *, plot: bool, t0: float,
            workers: int, interrupted: bool = False) -> TuneResult:
    """Write history, figure, ``tuned.toml`` (not for an ``interrupted`` run) and ``summary.json``."""
    records = sorted(journal.records, key=lambda r: r["index"])
    if problem.mismatches:
        message += (f" (warning: {problem.mismatches} point(s) served from the journal under another index: the "
                    "search did not replay exactly)")
    files = {"journal": str(out / "journal.jsonl")}
    files["history"] = str(write_history(out / "history.csv", job, records))
    if plot:
        fig = convergence_figure(job, records)
        atomic.save_figure(fig, out / "convergence.png", dpi=110)
        files["convergence"] = str(out / "convergence.png")
    best = best_record(records)
    if best is not None and not interrupted:
        files["tuned"] = str(write_tuned(out / "tuned.toml", tuned_config(job, best, evaluations=len(records))))
    start_key = None
    from .evaluate import eval_key
    try:
        sx = {f.name: (float(int(round(f.start))) if f.integer else f.start) for f in job.free}
        start_key = eval_key(sx, job.names)
    except (TypeError, ValueError):
        pass
    start = next((r for r in records if r["key"] == start_key), None)
    status = STATUS_INTERRUPTED if interrupted else ("feasible" if best is not None else "infeasible")
    res = TuneResult(success=best is not None and not interrupted, status=status,
                     message=message or "finished", best=best, evaluations=len(records),
                     evaluated=problem.evaluated, served=problem.served,
                     failed=sum(1 for r in records if r["status"] != "ok"), start=start,
                     wall_s=time.monotonic() - t0, workers=workers, files=files,
                     repaired=journal.repaired, job=job)
    summary = out / "summary.json"
    atomic.write_text(summary, json.dumps(jsonable(res.to_dict()), indent=1, sort_keys=True, allow_nan=False))
    res.files["summary"] = str(summary)
    return res


def tune_file(job_path: "str | Path", out: "str | Path | None" = None, *, plant: "str | Path | None" = None,
              **options) -> TuneResult:
    """Load the job file ``job_path`` (with its plant replaced by ``plant`` if given — e.g. a plant
    fitted by ``pneumaopt identify``) and :func:`tune` it into ``out`` (default
    ``<job name without .toml>.out`` in the current folder).  The step the main workflow chains between
    identification and simulation: ``tune_file("data/job_smc3.toml", "out/tune", plant="out/fitted.toml")``
    then ``pneumaopt simulate --plant out/fitted.toml --controller out/tune/tuned.toml``."""
    from .job import load_job
    job_path = Path(job_path)
    if out is None:
        from .cli import default_out
        out = default_out(job_path)
    return tune(load_job(job_path, plant=plant), out, **options)
