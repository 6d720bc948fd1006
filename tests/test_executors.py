"""The executor contract (pneumaopt.testing.executors) for the serial, local-process and Dask executors."""
import pytest

from pneumaopt.testing import executors as contract
from tuning.pool import DaskExecutor, ProcessExecutor, SerialExecutor

#: [s]; the slow task sleeps three times this
TIMEOUT = 0.4


def _contract(ex) -> None:
    try:
        contract.check_results_in_task_order(ex)
        contract.check_failure_is_an_outcome(ex)
        contract.check_timeout(ex, TIMEOUT)
    finally:
        ex.close()


def test_serial_executor():
    _contract(SerialExecutor(contract.EVALUATOR, timeout=TIMEOUT))


def test_process_executor():
    _contract(ProcessExecutor(2, contract.EVALUATOR, timeout=TIMEOUT))  # the clock starts when a worker takes a task


def test_dask_executor():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        _contract(DaskExecutor(cluster.scheduler_address, contract.EVALUATOR, timeout=TIMEOUT))


def test_shared_pool_serves_several_jobs_at_once():
    """Two jobs (client processes) on one pool of two workers: each gets its own outcomes, in its task
    order, with failures and timeouts as outcomes; a job process that dies is an answer, not a hang."""
    from tuning.pool import SharedPool

    pool = SharedPool(2)
    try:
        ids = [pool.client(contract.pool_client, (TIMEOUT,), priority=p, name=f"job{p}") for p in (1, 0)]
        dead = pool.client(_die, (), name="dying")
        done = pool.serve()
    finally:
        pool.close()
    assert [done[i] for i in ids] == [("done", "ok")] * 2, done
    assert done[dead][0] == "error" and "dying" in done[dead][1]


def _die(conn):
    import os
    os._exit(3)
