"""One evaluation of a tuning job: plain-data tasks, the worker function, and the aggregation.

An evaluation is one point ``x`` (the free parameters by name) run through every scenario of the
job.  Each (point, scenario) pair is a :func:`task`: a dict of plain data (plant model and
parameters, controller name and full settings, scenario name and mass) that crosses process and
machine boundaries as it is; :func:`simulate_task` rebuilds the plant, the controller and the
simulator from it in whatever process runs it (CasADi objects never cross processes) and returns
the metrics of docs/design.md §6.  It is the default evaluator; any picklable top-level function taking a
task and returning a metrics dict may replace it (for tests of the machinery).

A task fails — and the whole evaluation with it — when the simulation diverges, raises, takes
longer than the job's ``timeout`` or returns a non-finite objective or constraint metric.
:func:`assemble` turns the per-scenario outcomes into one journal record with the aggregated
objective, the constraint values and their violations; failures are recorded with their reason
and are infeasible for every backend (never NaN).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from typing import Any, Callable, Mapping, Sequence

from pneumaopt import interrupt
from pneumaopt.results import jsonable

from .job import Job

#: significant digits of the evaluation key (points closer than this are the same evaluation)
KEY_DIGITS = 12


def eval_key(x: Mapping[str, float], names: Sequence[str]) -> str:
    """The evaluation key: SHA-256 (16 hex digits) of ``x`` rounded to :data:`KEY_DIGITS` digits."""
    text = ";".join(f"{n}={float(x[n]):.{KEY_DIGITS}g}" for n in names)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def task(job: Job, settings: Mapping[str, float], scenario_index: int) -> dict[str, Any]:
    """The plain-data task of one scenario of one point."""
    sc = job.scenarios[scenario_index]
    return {"plant_model": job.plant_model, "plant_params": dict(job.plant_params),
            "controller": job.controller, "settings": dict(settings),
            "scenario": sc.name, "mass": sc.mass, "label": sc.label}


def simulate_task(t: Mapping[str, Any]) -> dict[str, float]:
    """Run one task closed loop (:func:`pneumaopt.run.run_scenario`) and return its metrics.

    Raises :class:`RuntimeError` for a diverged run (the message says why)."""
    from pneumaopt.controllers.base import ControllerConfig, controller_class
    from pneumaopt.params import MODELS
    from pneumaopt.run import run_scenario

    params = MODELS[t["plant_model"]].from_dict(t["plant_params"])
    cls = controller_class(t["controller"]).settings_cls
    config = ControllerConfig(t["controller"], cls.from_dict(t["settings"]), {}, t["controller"])
    run = run_scenario(params, config, t["scenario"], mass=t["mass"])
    if run.diverged:   # a flagged run (no motion, not settled...) is a point with metrics, penalised by them
        raise RuntimeError(f"simulation failed: {run.message}")
    return run.metrics()


def resolve(evaluator: "Callable | str | None") -> Callable:
    """The evaluator function: a callable, a "module:function" string, or the default."""
    if evaluator is None:
        return simulate_task
    if callable(evaluator):
        return evaluator
    import importlib
    module, name = str(evaluator).split(":")
    return getattr(importlib.import_module(module), name)


def run_task(evaluator: "Callable | str | None", t: Mapping[str, Any]) -> dict[str, Any]:
    """Run one task in this process; never raises: ``{"status", "reason", "metrics", "wall_s", "worker"}``."""
    fn = resolve(evaluator)
    t0 = time.perf_counter()
    try:
        metrics = fn(t)
        interrupt.check()   # a solver inside the simulation may have swallowed Ctrl-C: not a result
        metrics = {str(k): (float(v) if v is not None else math.nan) for k, v in dict(metrics).items()}
        out = {"status": "ok", "reason": "", "metrics": metrics}
    except Exception as exc:  # an evaluation that raises is a failed point, recorded with its reason
        out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"[:500], "metrics": {}}
    out["wall_s"] = time.perf_counter() - t0
    out["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return out


def _agg(values: Sequence[float], how: str) -> float:
    return float(max(values)) if how == "max" else float(sum(values) / len(values))


def assemble(job: Job, index: int, x: Mapping[str, float], outcomes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The journal record of evaluation ``index`` at ``x`` from its per-scenario outcomes (job order)."""
    names = job.names
    rec: dict[str, Any] = {"index": int(index), "key": eval_key(x, names),
                           "x": {n: job.free[i].value(x[n]) for i, n in enumerate(names)}}
    metrics = {}
    reasons = []
    for sc, out in zip(job.scenarios, outcomes):
        metrics[sc.label] = dict(out.get("metrics", {}))
        if out["status"] != "ok":
            reasons.append(f"{sc.label}: {out['reason']}")
    needed = [job.objective] + [c.metric for c in job.constraints]
    if not reasons:
        for sc in job.scenarios:
            m = metrics[sc.label]
            for key in needed:
                v = m.get(key, math.nan)
                if not isinstance(v, float) or not math.isfinite(v):
                    reasons.append(f"{sc.label}: metric '{key}' is {v!r} (not finite)")
    rec["metrics"] = jsonable(metrics)
    rec["wall_s"] = float(sum(o.get("wall_s", 0.0) for o in outcomes))
    rec["worker"] = [o.get("worker", "") for o in outcomes]
    if reasons:
        rec.update(status="failed", reason="; ".join(reasons), objective=None, constraints={}, violations=[], violation=None,
                   feasible=False)
        return rec
    rec["objective"] = _agg([metrics[sc.label][job.objective] for sc in job.scenarios], job.aggregate)
    cons, viol = {}, []
    for c in job.constraints:
        value = _agg([metrics[sc.label][c.metric] for sc in job.scenarios], c.aggregate)
        cons[c.label] = value
        viol.extend(c.violations(value))
    rec["constraints"] = cons
    rec["violations"] = viol
    rec["violation"] = float(sum(max(0.0, v) for v in viol))
    rec.update(status="ok", reason="", feasible=all(v <= 0.0 for v in viol))
    return rec


def record_line(rec: Mapping[str, Any]) -> str:
    """One journal line: compact JSON, keys sorted, no NaN."""
    return json.dumps(rec, sort_keys=True, allow_nan=False, separators=(",", ":"))
