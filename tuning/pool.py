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


def _stop_workers(conns, procs) -> None:
    """Ask every worker process to stop (``None`` on its pipe), then kill the ones still alive after 2 s."""
    for conn in conns:
        try:
            conn.send(None)
        except (OSError, BrokenPipeError):
            pass
    for p in procs:
        p.join(2)
        if p.is_alive():
            p.kill()
            p.join(2)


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


def _serve(conn, unpack) -> None:
    """A worker's loop: receive a message (``None``: stop), ``unpack`` it to ``(key, evaluator, task)``,
    announce the start and send back the task's outcome, until the pipe closes."""
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        key, evaluator, t = unpack(msg)
        conn.send(("start", key))
        conn.send((key, run_task(evaluator, t)))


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
    _serve(conn, lambda msg: (msg[0], evaluator, msg[1]))


#: what :func:`_worker_news` returns for a worker that has just started its task
_STARTED = object()


def _worker_news(conn, proc, ready, start, timeout, now, restart):
    """A busy worker's news this round (``ready``: what :func:`wait` returned): :data:`_STARTED`
    when it says it has begun its task (its clock starts now), the task's outcome, a failure when
    its process died or the task ran ``timeout`` s past ``start`` (``restart()`` has then replaced
    the worker), or None while there is nothing yet.  The reading of :class:`ProcessExecutor` and
    :class:`SharedPool`: only how they keep their busy workers differs."""
    if conn in ready:
        try:
            key, res = conn.recv()
        except (EOFError, OSError):
            key, res = None, None
        if key == "start":
            return _STARTED
        if res is not None:
            return res
        code = proc.exitcode
        restart()
        return _failed(f"worker process died (exit code {code})", f"pid {proc.pid}", now - (start or now))
    if proc.sentinel in ready:
        code = proc.exitcode
        restart()
        return _failed(f"worker process died (exit code {code})", f"pid {proc.pid}", now - (start or now))
    if timeout is not None and start is not None and now - start >= timeout:
        restart()
        return _failed(f"timeout: the evaluation took longer than {timeout:g} s", f"pid {proc.pid}", now - start)
    return None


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
                res = _worker_news(self._conns[k], self._procs[k], ready, start, self.timeout, now,
                                   lambda k=k: (self._kill(k), self._start(k)))
                if res is _STARTED:
                    busy[k] = (i, time.monotonic())
                    continue
                if res is not None:
                    del busy[k]
                    results[i] = res
                    if on_done is not None:
                        on_done(i, res)
        return results

    def close(self) -> None:
        _stop_workers(self._conns, self._procs)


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


# ---- one pool of workers shared by several tuning jobs running at once --------------------------

def _shared_worker_main(conn) -> None:
    """A worker of a :class:`SharedPool`: each message carries its evaluator with the task."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        import pneumaopt.run  # noqa: F401
    except Exception:
        pass
    _serve(conn, lambda msg: msg)


def _client_main(conn, target, args) -> None:
    """A client process of a :class:`SharedPool`: ``target(executor_conn, *args)``; its return value
    (or the error it raised, as text) goes back to the pool's owner."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the owner handles Ctrl-C and SIGTERM: it closes
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # our connection, and the job stops as interrupted
    try:
        out = ("done", target(conn, *args))
    except BaseException as exc:  # noqa: BLE001 - reported to the owner, which raises it
        out = ("error", f"{type(exc).__name__}: {exc}"[:2000])
    try:
        conn.send(out)
    except (OSError, BrokenPipeError):
        pass


class RemoteExecutor:
    """The executor of a job running in a client process of a :class:`SharedPool`: ``map`` sends the
    tasks to the pool and returns their outcomes in task order (``on_done`` as each finishes).
    ``workers`` is the pool's size (the job's results do not depend on it)."""

    def __init__(self, conn, evaluator=None, timeout: float | None = None, workers: int = 1):
        if evaluator is not None and not isinstance(evaluator, str):
            from pneumaopt.errors import ConfigError
            raise ConfigError("a shared worker pool takes an evaluator as a 'module:function' string only.")
        self.conn, self.evaluator, self.timeout, self.workers = conn, evaluator, timeout, int(workers)
        self._batch = 0

    def map(self, tasks: Sequence[Mapping[str, Any]], on_done: OnDone | None = None) -> list[dict[str, Any]]:
        from pneumaopt import interrupt
        self._batch += 1
        results: list[Any] = [None] * len(tasks)
        left = len(tasks)
        try:
            self.conn.send(("map", self._batch, [(self.evaluator, dict(t), self.timeout) for t in tasks]))
            while left:
                kind, batch, i, res = self.conn.recv()
                if kind != "result" or batch != self._batch:
                    continue
                results[i] = res
                left -= 1
                if on_done is not None:
                    on_done(i, res)
        except (EOFError, OSError):  # the pool's owner stopped (Ctrl-C or SIGTERM there)
            raise interrupt.Interrupted(interrupt.requested() or "SIGINT") from None
        return results

    def close(self) -> None:
        pass


class SharedPool:
    """``n`` local worker processes shared by client processes, each running a job of its own (see
    :func:`tuning.compare.compare_tuned`): every task any client sends goes to whichever worker is
    free, the waiting tasks of the client with the lower ``priority`` number first (then in the
    order they came), so that no worker idles while any job has a task waiting.

    The per-task timeout is each client's (counted from the moment a worker starts the task); a task
    past it, or one whose worker dies, comes back failed and the worker is replaced, as in
    :class:`ProcessExecutor`.  :meth:`serve` runs the pool until every client has answered; it may run
    in a thread of the owner (the owner's main thread doing other work meanwhile).
    """

    def __init__(self, n: int):
        self.n = int(n)
        self._ctx = mp.get_context("spawn")
        self._procs: list[Any] = [None] * self.n
        self._conns: list[Any] = [None] * self.n
        for k in range(self.n):
            self._start(k)
        self._clients: dict[int, dict[str, Any]] = {}
        self._pending: list[tuple] = []      # (priority, arrival, client, batch, index, evaluator, task, timeout)
        self._arrivals = 0
        self._stop = threading.Event()
        self.done: dict[int, Any] = {}       # client -> ("done", value) or ("error", text)
        self.on_answer: Callable[[int, Any], None] | None = None

    def _start(self, k: int) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        p = self._ctx.Process(target=_shared_worker_main, args=(child,), daemon=True, name=f"pneumaopt-pool-worker-{k}")
        p.start()
        child.close()
        self._procs[k], self._conns[k] = p, parent

    def _restart(self, k: int) -> None:
        with_suppressed_close(self._conns[k])
        p = self._procs[k]
        if p.is_alive():
            p.kill()
        p.join(5)
        self._start(k)

    def client(self, target, args: tuple, priority: float = 0.0, name: str = "client") -> int:
        """Start a client process running ``target(conn, *args)`` (a picklable top-level function whose
        jobs use ``RemoteExecutor(conn, ...)``); returns its id."""
        parent, child = self._ctx.Pipe(duplex=True)
        p = self._ctx.Process(target=_client_main, args=(child, target, args), daemon=True, name=f"pneumaopt-{name}")
        p.start()
        child.close()
        cid = len(self._clients)
        self._clients[cid] = {"proc": p, "conn": parent, "priority": float(priority), "name": name}
        return cid

    def stop(self) -> None:
        """Ask :meth:`serve` to return at once (the owner was interrupted)."""
        self._stop.set()

    def _answer(self, cid: int, value) -> None:
        self.done[cid] = value
        with_suppressed_close(self._clients[cid]["conn"])
        if self.on_answer is not None:
            self.on_answer(cid, value)

    def serve(self) -> dict[int, Any]:
        """Run until every client has answered (or :meth:`stop`); returns :attr:`done`."""
        import heapq
        busy: dict[int, list] = {}           # worker -> [client, batch, index, start or None, timeout]
        while len(self.done) < len(self._clients) and not self._stop.is_set():
            for k in range(self.n):          # hand waiting tasks to idle workers, best priority first
                while k not in busy and self._pending:
                    _, _, cid, batch, i, evaluator, t, timeout = heapq.heappop(self._pending)
                    if cid in self.done:
                        continue
                    try:
                        self._conns[k].send(((cid, batch, i), evaluator, t))
                    except (OSError, BrokenPipeError):
                        self._restart(k)
                        self._conns[k].send(((cid, batch, i), evaluator, t))
                    busy[k] = [cid, batch, i, None, timeout]
            live = {cid: c for cid, c in self._clients.items() if cid not in self.done}
            waits = [c["conn"] for c in live.values()] + [c["proc"].sentinel for c in live.values()]
            waits += [self._conns[k] for k in busy] + [self._procs[k].sentinel for k in busy]
            now = time.monotonic()
            deadlines = [b[3] + b[4] for b in busy.values() if b[3] is not None and b[4] is not None]
            wait_s = 0.5 if not deadlines else max(0.0, min(min(deadlines) - now, 0.5))
            ready = set(wait(waits, wait_s))
            now = time.monotonic()
            for cid, c in live.items():      # requests and answers of the clients
                if c["conn"] in ready:
                    try:
                        msg = c["conn"].recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is None:
                        code = c["proc"].exitcode
                        c["proc"].join(5)
                        self._answer(cid, ("error", f"the job process {c['name']} ended without an answer "
                                                    f"(exit code {c['proc'].exitcode if code is None else code})"))
                    elif msg[0] == "map":
                        _, batch, items = msg
                        for i, (evaluator, t, timeout) in enumerate(items):
                            self._arrivals += 1
                            heapq.heappush(self._pending, (c["priority"], self._arrivals, cid, batch, i, evaluator,
                                                           t, timeout))
                    else:
                        self._answer(cid, msg)
                        c["proc"].join(5)
                elif c["proc"].sentinel in ready and cid not in self.done:
                    if c["conn"].poll():
                        continue             # its answer is still in the pipe: read it next round
                    self._answer(cid, ("error", f"the job process {c['name']} died (exit code {c['proc'].exitcode})"))
            for k in list(busy):             # outcomes, deaths and timeouts of the workers
                cid, batch, i, start, timeout = busy[k]
                res = _worker_news(self._conns[k], self._procs[k], ready, start, timeout, now,
                                   lambda k=k: self._restart(k))
                if res is _STARTED:
                    busy[k][3] = time.monotonic()
                    continue
                if res is not None:
                    del busy[k]
                    if cid not in self.done:
                        try:
                            self._clients[cid]["conn"].send(("result", batch, i, res))
                        except (OSError, BrokenPipeError):
                            pass
        return self.done

    def close(self) -> None:
        """Stop the clients still running (their jobs stop as interrupted) and the workers."""
        for cid, c in self._clients.items():
            with_suppressed_close(c["conn"])
        for c in self._clients.values():
            c["proc"].join(10)
            if c["proc"].is_alive():
                c["proc"].kill()
                c["proc"].join(2)
        _stop_workers(self._conns, self._procs)


def with_suppressed_close(conn) -> None:
    try:
        conn.close()
    except OSError:
        pass
