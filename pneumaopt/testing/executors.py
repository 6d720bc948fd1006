"""The executor contract: an executor's ``map(tasks, on_done)`` (``tuning.pool``: serial, local
processes, Dask) returns one outcome per task **in task order** whatever order they finish in,
calls ``on_done`` once per task, turns a task that raises into a ``"failed"`` outcome with the
reason (never an exception), and fails a task that runs past the timeout.

Build the executor with ``evaluator=EVALUATOR`` (an importable "module:function", so worker
processes and Dask workers can load it) and, for :func:`check_timeout`, a ``timeout`` [s].
"""
from __future__ import annotations

import time
from typing import Any, Mapping

#: the test evaluator, by name (importable in any worker)
EVALUATOR = "pneumaopt.testing.executors:evaluate"


def evaluate(task: Mapping[str, Any]) -> dict[str, float]:
    """Sleep ``task["sleep"]`` s, raise if ``task["fail"]``, else return ``{"square": i**2}``."""
    time.sleep(float(task.get("sleep", 0.0)))
    if task.get("fail"):
        raise RuntimeError(f"task {task['i']} fails on purpose")
    return {"square": float(task["i"]) ** 2}


def _map(executor, tasks):
    seen: list[int] = []
    out = executor.map(tasks, lambda i, outcome: seen.append(i))
    assert len(out) == len(tasks), f"{len(out)} outcomes for {len(tasks)} tasks"
    assert sorted(seen) == list(range(len(tasks))), f"on_done called for {seen}"
    return out


def check_results_in_task_order(executor, n: int = 6) -> None:
    """Later tasks are quicker (so a parallel executor finishes them first); the outcomes still
    come back in task order."""
    out = _map(executor, [{"i": i, "sleep": 0.02 * (n - i)} for i in range(n)])
    assert [o["status"] for o in out] == ["ok"] * n, [o.get("reason") for o in out]
    assert [o["metrics"]["square"] for o in out] == [float(i * i) for i in range(n)]


def check_failure_is_an_outcome(executor) -> None:
    """A task that raises is a failed outcome naming the exception; its neighbours are unaffected."""
    out = _map(executor, [{"i": 0}, {"i": 1, "fail": True}, {"i": 2}])
    assert [o["status"] for o in out] == ["ok", "failed", "ok"]
    assert "RuntimeError" in out[1]["reason"] and "fails on purpose" in out[1]["reason"]
    assert out[1]["metrics"] == {} and out[2]["metrics"]["square"] == 4.0


def check_timeout(executor, timeout: float) -> None:
    """A task sleeping three times the executor's ``timeout`` comes back failed ("timeout"), the
    quick one beside it is fine."""
    out = _map(executor, [{"i": 3}, {"i": 1, "sleep": 3.0 * timeout}])
    assert out[0]["status"] == "ok" and out[0]["metrics"]["square"] == 9.0
    assert out[1]["status"] == "failed" and "timeout" in out[1]["reason"], out[1]


def pool_client(conn, timeout: float) -> str:
    """A client process of a ``tuning.pool.SharedPool``: the three checks above through its
    ``RemoteExecutor`` (the pool's workers run the tasks of every client at once); returns "ok" or
    raises (the pool reports the error to its owner)."""
    from tuning.pool import RemoteExecutor
    ex = RemoteExecutor(conn, EVALUATOR, timeout, workers=2)
    check_results_in_task_order(ex)
    check_failure_is_an_outcome(ex)
    check_timeout(ex, timeout)
    return "ok"
