"""Where tasks run: in this process, in local worker processes, or on a Dask distributed cluster.

Every executor has one method, ``map(tasks, on_done)``: it runs the plain-data tasks (see
:mod:`tuning.evaluate`) and returns their outcomes **in task order**, calling ``on_done(i, outcome)``
as each one finishes (in whatever order they finish).  An outcome never raises: a task that raises,
hangs past the timeout or kills its worker comes back as ``status = "failed"`` with the reason.
Results do not depend on the executor, only on the tasks: serial, local-parallel and Dask runs
of a job give the same journal.

* :class:`SerialExecutor` — this process.  The per-task timeout uses ``SIGALRM`` (main thread on
  POSIX only; elsewhere there is no timeout); a simulation is interrupted between two Python-level
  steps.
* :class:`ProcessExecutor` — ``n`` worker processes started with the ``spawn`` start method, each
  building its CasADi functions itself from the task data.  A task past its timeout (counted from
  the moment the worker starts it) has its worker killed and replaced; a worker that dies (e.g. a crash in compiled code) fails its task and is
  replaced.
* :class:`DaskExecutor` — a ``distributed.Client`` on a scheduler address; the tasks are submitted
  as pure functions of their data (``pure=False``: each submission runs).  The tasks of one call
  must finish within ``timeout × ceil(tasks / workers)``; those that have not are recorded as
  failed and their futures cancelled (a Dask worker thread already inside one cannot be
  interrupted and stays busy until it returns).
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from multiprocessing.connection import wait
from typing import Any, Callable, Mapping, Sequence

from .evaluate import run_task

OnDone = Callable[[int, Mapping[str, Any]], None]


def _failed(reason: str, worker: str = "", wall: float = 0.0) -> dict[str, Any]:
    return {"status": "failed", "reason": reason, "metrics": {}, "wall_s": wall, "worker": worker}


class _Timeout(BaseException):
    pass


class SerialExecutor:
    """Runs tasks one after the other in this process."""

    workers = 1

    def __init__(self, evaluator=None, timeout: float | None = None):
        self.evaluator = evaluator
        self.timeout = timeout

    def _one(self, t):
        use_alarm = (self.timeout is not None and hasattr(signal, "setitimer")
                     and threading.current_thread() is threading.main_thread())
        if not use_alarm:
            return run_task(self.evaluator, t)

        def on_alarm(signum, frame):
            raise _Timeout()
        old = signal.signal(signal.SIGALRM, on_alarm)
        t0 = time.perf_counter()
        try:
            signal.setitimer(signal.ITIMER_REAL, float(self.timeout))
            try:
                return run_task(self.evaluator, t)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
        except _Timeout:
            return _failed(f"timeout: the evaluation took longer than {self.timeout:g} s", f"{os.uname().nodename}:{os.getpid()}",
                           time.perf_counter() - t0)
        finally:
            signal.signal(signal.SIGALRM, old)

    def map(self, tasks: Sequence[Mapping[str, Any]], on_done: OnDone | None = None) -> list[dict[str, Any]]:
        out = []
        for i, t in enumerate(tasks):
            res = self._one(t)
            out.append(res)
            if on_done is not None:
                on_done(i, res)
        return out

    def close(self) -> None:
        pass


def _worker_main(conn, evaluator) -> None:
    """The loop of one local worker process: receive a task, send back its outcome."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C and SIGTERM are the parent's to handle (a
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # worker stopped by them would record a failed point)
    try:                                            # import before the first task starts its clock
        import pneumaopt.run  # noqa: F401
        from .evaluate import resolve
        resolve(evaluator)
    except Exception:                               # reported by the first task that needs it
        pass
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, t = msg
        conn.send(("start", i))
        conn.send((i, run_task(evaluator, t)))


class ProcessExecutor:
    """``n`` local worker processes (``spawn``) with a per-task timeout."""

    def __init__(self, n: int, evaluator=None, timeout: float | None = None):
        self.n = int(n)
        self.workers = self.n
        self.evaluator = evaluator
        self.timeout = timeout
        self._ctx = mp.get_context("spawn")
        self._procs: list[Any] = [None] * self.n
        self._conns: list[Any] = [None] * self.n
        for k in range(self.n):
            self._start(k)

    def _start(self, k: int) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        p = self._ctx.Process(target=_worker_main, args=(child, self.evaluator), daemon=True,
                              name=f"pneumaopt-tune-worker-{k}")
        p.start()
        child.close()
        self._procs[k], self._conns[k] = p, parent

    def _kill(self, k: int) -> None:
        p = self._procs[k]
        try:
            self._conns[k].close()
        except OSError:
            pass
        if p is not None and p.is_alive():
            p.kill()
        if p is not None:
            p.join(5)

    def map(self, tasks: Sequence[Mapping[str, Any]], on_done: OnDone | None = None) -> list[dict[str, Any]]:
        results: list[Any] = [None] * len(tasks)
        pending = list(range(len(tasks)))
        busy: dict[int, tuple[int, float]] = {}          # worker -> (task index, start time)
        while pending or busy:
            for k in range(self.n):
                if k not in busy and pending:
                    i = pending.pop(0)
                    try:
                        self._conns[k].send((i, tasks[i]))
                    except (OSError, BrokenPipeError):
                        self._kill(k)
                        self._start(k)
                        self._conns[k].send((i, tasks[i]))
                    busy[k] = (i, None)                  # the clock starts when the worker says so
            wait_s = None
            started = [start for _, start in busy.values() if start is not None]
            if self.timeout is not None and started:
                now = time.monotonic()
                wait_s = max(0.0, min(start + self.timeout - now for start in started))
            ready = wait([self._conns[k] for k in busy] + [self._procs[k].sentinel for k in busy], wait_s)
            now = time.monotonic()
            for k in list(busy):
                i, start = busy[k]
                conn, proc = self._conns[k], self._procs[k]
                res = None
                if conn in ready:
                    try:
                        j, res = conn.recv()
                    except (EOFError, OSError):
                        j, res = None, None
                    if j == "start":
                        busy[k] = (i, time.monotonic())
                        continue
                    if res is None:
                        code = proc.exitcode
                        self._kill(k)
                        self._start(k)
                        res = _failed(f"worker process died (exit code {code})", f"pid {proc.pid}", now - (start or now))
                elif proc.sentinel in ready:
                    code = proc.exitcode
                    self._kill(k)
                    self._start(k)
                    res = _failed(f"worker process died (exit code {code})", f"pid {proc.pid}", now - (start or now))
                elif self.timeout is not None and start is not None and now - start >= self.timeout:
                    self._kill(k)
                    self._start(k)
                    res = _failed(f"timeout: the evaluation took longer than {self.timeout:g} s", f"pid {proc.pid}",
                                  now - start)
                if res is not None:
                    del busy[k]
                    results[i] = res
                    if on_done is not None:
                        on_done(i, res)
        return results

    def close(self) -> None:
        for k in range(self.n):
            try:
                self._conns[k].send(None)
            except (OSError, BrokenPipeError):
                pass
        for k in range(self.n):
            p = self._procs[k]
            p.join(2)
            if p.is_alive():
                p.kill()
                p.join(2)


class DaskExecutor:
    """The same tasks on a Dask distributed cluster (``scheduler``: its address)."""

    def __init__(self, scheduler: str, evaluator=None, timeout: float | None = None):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - a declared dependency
            from pneumaopt.errors import ConfigError
            raise ConfigError(f"a Dask scheduler was given ({scheduler}) but 'distributed' cannot be imported ({exc}). "
                              "Install it: pip install distributed.") from None
        try:
            self.client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as exc:
            from pneumaopt.errors import ConfigError
            raise ConfigError(f"cannot connect to the Dask scheduler at {scheduler!r} ({exc}). Check the address "
                              "([workers] scheduler or PNEUMAOPT_DASK_SCHEDULER).") from None
        self.scheduler = scheduler
        self.evaluator = evaluator
        self.timeout = timeout
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))

    def map(self, tasks: Sequence[Mapping[str, Any]], on_done: OnDone | None = None) -> list[dict[str, Any]]:
        from distributed import wait as dwait
        futures = [self.client.submit(run_task, self.evaluator, dict(t), pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        start = time.monotonic()
        remaining = set(futures)
        while remaining:
            left = None if self.timeout is None else max(0.0, start + self.timeout * max(1, -(-len(tasks) // self.workers))
                                                        - time.monotonic())
            try:
                done, not_done = dwait(list(remaining), timeout=left, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done, not_done = set(), set(remaining)
            if not done:
                for f in not_done:
                    i = index[f.key]
                    results[i] = _failed(f"timeout: the evaluation did not finish within {self.timeout:g} s per task "
                                         "on the Dask cluster", "dask", time.monotonic() - start)
                    f.cancel()
                    if on_done is not None:
                        on_done(i, results[i])
                break
            for f in done:
                remaining.discard(f)
                i = index[f.key]
                try:
                    results[i] = f.result()
                except Exception as exc:  # a worker that died or lost the task
                    results[i] = _failed(f"Dask task failed: {type(exc).__name__}: {exc}"[:500], "dask")
                if on_done is not None:
                    on_done(i, results[i])
        return results

    def close(self) -> None:
        self.client.close()


def make_executor(workers: int, scheduler: str | None, evaluator=None, timeout: float | None = None):
    """The executor for a job: Dask when a scheduler address is given (argument, else the
    environment variable ``PNEUMAOPT_DASK_SCHEDULER``), local processes for ``workers > 1``, else serial."""
    scheduler = scheduler or os.environ.get("PNEUMAOPT_DASK_SCHEDULER") or None
    if scheduler:
        return DaskExecutor(scheduler, evaluator, timeout)
    if workers > 1:
        return ProcessExecutor(workers, evaluator, timeout)
    return SerialExecutor(evaluator, timeout)
