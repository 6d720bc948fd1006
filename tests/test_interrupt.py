"""Ctrl-C and SIGTERM mean the same everywhere: the command stops, says so in one line on stderr,
keeps what is safely complete (a tuning journal with its history and summary; the samples of a
simulation before the signal, marked) and never a result of an interrupted solve (no tuned.toml,
no fitted plant), and exits with status 130.

The subprocess tests send real signals at moments a marker on stderr (or a journal line) shows,
through the real libraries (NOMAD's and Bonmin's own SIGINT handlers, NLopt's forced stop,
IPOPT's swallowed exception); the in-process tests send the signal from inside a phase with
``os.kill`` on this process, which is deterministic and cheap.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pneumaopt import interrupt
from pneumaopt.cli import main
from pneumaopt.logs import read_log

from test_tuning_helpers import BAD_JOB, journal_records, smc3_job

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
NAME = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}


def _run_until(cmd, sig, ready, timeout=120):
    """Start ``cmd``, send ``sig`` once ``ready(stderr_so_far)`` is true, return (code, stdout, stderr)."""
    import threading
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    sent = False
    while time.monotonic() < deadline and proc.poll() is None:
        if ready("".join(err)):
            proc.send_signal(sig)
            sent = True
            break
        time.sleep(0.02)
    out = proc.stdout.read()
    proc.wait(timeout)
    reader.join(10)
    assert sent, f"the command ended before the signal could be sent: {''.join(err)[-500:]}"
    return proc.returncode, out, "".join(err)


def _last_line(err: str) -> str:
    return err.strip().splitlines()[-1]


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def _signal_at_call(monkeypatch, cls, name, n, sig):
    """Patch ``cls.name`` so that its ``n``-th call sends ``sig`` to this process before running."""
    real = getattr(cls, name)
    calls = []

    def patched(self, *args):
        calls.append(1)
        if len(calls) == n:
            os.kill(os.getpid(), sig)
        return real(self, *args)
    monkeypatch.setattr(cls, name, patched)
    return calls


# ---- tune: NOMAD (which catches Ctrl-C itself) and NLopt (which turns it into a forced stop) --------
@pytest.mark.parametrize("backend,sig", [("nomad", signal.SIGINT), ("nlopt:cobyla", signal.SIGTERM)])
def test_tune_interrupted_keeps_the_journal_and_writes_no_tuned_config(tmp_path, backend, sig):
    # NOMAD installs a SIGINT handler of its own and stops with "Ctrl-C" as a normal stop reason;
    # NLopt turns an exception in its callback into a forced stop (and the old loop restarted)
    job = smc3_job(tmp_path, scenario="step30", backend=backend, seed=1, evaluations=400)
    out = tmp_path / "out"
    code, stdout, err = _run_until([sys.executable, "-m", "pneumaopt.cli", "tune", str(job), "--out", str(out),
                                    "--json"], sig, lambda e: _lines(out / "journal.jsonl") >= 2)
    assert code == 130, err
    line = _last_line(err)
    assert line.startswith(f"interrupted: pneumaopt tune stopped by {NAME[sig]}; ")
    assert "no tuned.toml" in line and "Run the same command again to resume" in line
    assert stdout == ""                                      # --json prints nothing for an interrupted run
    recs = journal_records(out / "journal.jsonl", drop=())   # every line parses: no torn record
    assert 2 <= len(recs) < 400 and sorted(r["index"] for r in recs) == list(range(len(recs)))
    assert all(r["status"] == "ok" for r in recs)            # the interrupt never became a failed point
    assert len(pd.read_csv(out / "history.csv")) == len(recs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is False and summary["status"] == "interrupted" and summary["message"].startswith("interrupted")
    assert summary["evaluations"] == len(recs)
    assert not (out / "tuned.toml").exists()
    assert f"{len(recs)} finished evaluation(s)" in line


def _bowl(task):
    """A test-only objective with its minimum at (0.3, 0.3), feasible where sps = 40·xi <= 15."""
    w, x = task["settings"]["omega"], task["settings"]["xi"]
    return {"itae": 1.0 + (w - 0.3) ** 2 + (x - 0.3) ** 2, "sps": 40.0 * x}


def _sigterm_at_third(task):
    """:func:`_bowl` that sends SIGTERM to its own (serial) process at its third call."""
    _sigterm_at_third.calls = getattr(_sigterm_at_third, "calls", 0) + 1
    if _sigterm_at_third.calls == 3:
        os.kill(os.getpid(), signal.SIGTERM)
    return _bowl(task)


@pytest.mark.parametrize("backend", ["random", "nlopt:cobyla"])
def test_tune_as_a_library_stops_on_sigterm_and_resumes_to_the_same_journal(tmp_path, backend):
    # the signal arrives inside the evaluation, i.e. inside NLopt's objective callback for cobyla
    from tuning import load_job, tune
    path = tmp_path / "bad.toml"
    path.write_text(BAD_JOB.format(backend=backend, evaluations=8))
    job = load_job(path)
    ref = tune(job, tmp_path / "ref", evaluator=_bowl, progress=False, plot=False)
    _sigterm_at_third.calls = 0
    out = tmp_path / "out"
    with pytest.raises(interrupt.Interrupted) as info:
        tune(job, out, evaluator=_sigterm_at_third, progress=False, plot=False)
    assert info.value.signal == "SIGTERM" and "no tuned.toml" in info.value.saved
    assert len(journal_records(out / "journal.jsonl")) == 2   # the third never finished: not recorded
    assert not (out / "tuned.toml").exists() and json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    assert signal.getsignal(signal.SIGTERM) is not interrupt._handler          # the handlers are restored
    again = tune(job, out, evaluator=_bowl, progress=False, plot=False)
    assert again.served == 2 and again.success and ref.success
    strip = lambda recs: [{k: v for k, v in r.items() if k not in ("wall_s", "worker")} for r in recs]  # noqa: E731
    assert strip(journal_records(out / "journal.jsonl")) == strip(journal_records(tmp_path / "ref" / "journal.jsonl"))
    assert (again.best or {}).get("x") == (ref.best or {}).get("x")


# ---- identify ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def valve_log(tmp_path_factory):
    """The first second of the shipped locked-piston valve test."""
    text = (ROOT / "data" / "bench_valve_locked.csv").read_text().splitlines()
    head = [ln for ln in text if ln.startswith("#")]
    rows = [ln for ln in text if not ln.startswith("#")][:1001]
    path = tmp_path_factory.mktemp("logs") / "valve.csv"
    path.write_text("\n".join(head + rows) + "\n")
    return path


def test_identify_ctrl_c_while_estimating_writes_no_plant(tmp_path, valve_log):
    out = tmp_path / "fit.toml"
    code, stdout, err = _run_until([sys.executable, "-m", "pneumaopt.cli", "identify", "--plant", "qi2019", "--log",
                                    str(valve_log), "--free", "valve", "--out", str(out)], signal.SIGINT,
                                   lambda e: "identify: starting values" in e)
    assert code == 130, err
    assert _last_line(err) == "interrupted: pneumaopt identify stopped by Ctrl-C; nothing was written"
    assert "Traceback" not in err and not out.exists() and stdout == ""


def test_identify_sigterm_inside_ipopt_writes_no_plant(tmp_path, valve_log, monkeypatch, capsys):
    # the signal arrives inside IPOPT's objective callback: CasADi swallows the exception and IPOPT
    # returns "NonIpopt_Exception_Thrown", which must not become a "not converged" fit on disk
    from identification.problem import MultipleShooting
    _signal_at_call(monkeypatch, MultipleShooting, "value", 3, signal.SIGTERM)
    out = tmp_path / "fit.toml"
    code = main(["identify", "--plant", "qi2019", "--log", str(valve_log), "--free", "valve", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 130, err
    assert _last_line(err) == "interrupted: pneumaopt identify stopped by SIGTERM; nothing was written"
    assert not out.exists()


# ---- simulate --------------------------------------------------------------------------------------------
def test_simulate_mimpc_sigint_keeps_the_samples_before_it(tmp_path):
    out = tmp_path / "run.csv"
    code, stdout, err = _run_until([sys.executable, "-m", "pneumaopt.cli", "simulate", "--plant", "qi2019",
                                    "--controller", "mimpc", "--duration", "0.2", "--out", str(out)], signal.SIGINT,
                                   # a progress line past t = 0, so a sample is done: under load the first, slow
                                   # step alone can outlast the 2 s before the first line ("0 of 0.2 s"); the
                                   # next comes a tenth of the run later
                                   lambda e: re.search(r"simulate: (?!0 of)[0-9.e-]+ of 0\.2 s simulated", e))
    assert code == 130, err
    line = _last_line(err)
    assert line.startswith("interrupted: pneumaopt simulate stopped by Ctrl-C; the ")
    log = read_log(out)                       # Bonmin answered Ctrl-C with USER_INTERRUPT: never a finished run
    assert log.meta["status"].startswith("interrupted (SIGINT) at t = ")
    assert 1 <= log.n < 200 and f"the {log.n} samples before it" in line
    assert stdout == ""


def test_simulate_sigterm_in_process_without_out_writes_nothing(tmp_path, monkeypatch, capsys):
    from pneumaopt.controllers.smc3 import SMC3
    calls = _signal_at_call(monkeypatch, SMC3, "step", 500, signal.SIGTERM)
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--json"]) == 130
    captured = capsys.readouterr()
    assert captured.out == ""
    assert _last_line(captured.err) == "interrupted: pneumaopt simulate stopped by SIGTERM; nothing was written"
    calls.clear()
    out = tmp_path / "run.csv"
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--out", str(out)]) == 130
    log = read_log(out)
    assert log.n == 499 and log.meta["status"] == "interrupted (SIGTERM) at t = 0.4990 s"
    assert math.isclose(log.t[-1], 0.498)


def test_deferred_holds_the_interrupt_until_the_block_ends():
    seen = []
    with interrupt.handling():
        with pytest.raises(interrupt.Interrupted):
            with interrupt.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                seen.append("after the signal, inside the block")
        assert interrupt.requested() == "SIGINT"
    assert seen and interrupt.requested() is None


def test_compare_sigterm_in_the_second_table_names_the_first(tmp_path, monkeypatch, capsys):
    import pneumaopt.compare as cmp
    table2, table3 = cmp.run_table2, cmp.run_table3

    def small_table2(**kw):               # one run (SMC3 at the nominal mass), written as the full table is
        return table2(masses=(2.14,), controllers=("smc3",), **kw)

    def interrupted_table3(**kw):         # Table 2 is finished and written when the signal comes
        os.kill(os.getpid(), signal.SIGTERM)
        return table3(**kw)
    monkeypatch.setattr(cmp, "run_table2", small_table2)
    monkeypatch.setattr(cmp, "run_table3", interrupted_table3)
    assert main(["compare", "--out", str(tmp_path)]) == 130
    line = _last_line(capsys.readouterr().err)
    assert line == (f"interrupted: pneumaopt compare stopped by SIGTERM; the tables finished before it are in "
                    f"{tmp_path} (table2_qi2019.csv); the table that was running is not")
    assert (tmp_path / "table2_qi2019.csv").is_file() and not (tmp_path / "table3_lin2021.csv").exists()


def test_simulate_interrupted_after_one_sample_writes_nothing_and_exits_130(tmp_path, monkeypatch, capsys):
    # one sample before the signal is no log (a log needs its sampling period): exit 130, not a data error
    from pneumaopt.controllers.smc3 import SMC3
    _signal_at_call(monkeypatch, SMC3, "step", 2, signal.SIGINT)
    out = tmp_path / "run.csv"
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc3", "--out", str(out)]) == 130
    assert _last_line(capsys.readouterr().err) == "interrupted: pneumaopt simulate stopped by Ctrl-C; nothing was written"
    assert not out.exists()


# ---- a MINLP solve in its forked process ---------------------------------------------------------------
class _SlowSolver:
    """Stands for Bonmin in the child process: answers only after 30 s (the time limit is 60 s)."""

    def __call__(self, **args):
        time.sleep(30.0)
        return {"x": [0.0], "f": 0.0}

    def stats(self):
        return {"return_status": "SUCCESS", "success": True}


def _forks(monkeypatch):
    pids = []
    real = os.fork

    def fork():
        pid = real()
        if pid:
            pids.append(pid)
        return pid
    monkeypatch.setattr(os, "fork", fork)
    return pids


def _gone(pid) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("inside", ["handler", "deferred"])
def test_an_interrupt_kills_the_solver_process_at_once(monkeypatch, inside):
    import threading
    from pneumaopt.controllers.mimpc import _solve_in_child
    pids = _forks(monkeypatch)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    t0 = time.monotonic()
    with interrupt.handling():
        with pytest.raises(interrupt.Interrupted):
            if inside == "handler":     # the handler raises out of the wait
                timer.start()
                _solve_in_child(_SlowSolver(), {}, 60.0)
            else:                       # only recorded: the wait sees it, answers, the block raises it
                with interrupt.deferred():
                    timer.start()
                    out = _solve_in_child(_SlowSolver(), {}, 60.0)
                    assert out == {"error": "interrupted (SIGINT)"}
    wall = time.monotonic() - t0
    timer.join()
    assert wall < 2.0, wall                     # not the 30 s of the solve, nor the 60 s of the limit
    assert len(pids) == 1 and _gone(pids[0])   # killed and reaped


def test_the_solver_process_dies_with_its_parent(tmp_path):
    # a SIGKILL'd run (no handler runs) leaves no solver going on to its own limits (Linux)
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    script = ("import os, sys, time\n"
              "sys.path.insert(0, os.getcwd()); sys.path.insert(0, 'tests')\n"
              "import pneumaopt.controllers.mimpc as mm\n"
              "from test_interrupt import _SlowSolver\n"
              "real = os.fork\n"
              "def fork():\n"
              "    pid = real()\n"
              "    if pid: print(pid, flush=True)\n"
              "    return pid\n"
              "os.fork = fork\n"
              "mm._solve_in_child(_SlowSolver(), {}, 60.0)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    child = int(proc.stdout.readline())
    time.sleep(0.2)
    assert not _gone(child)
    proc.kill()
    proc.wait(10)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:                            # the child is re-parented and reaped by init: gone or a zombie
            with open(f"/proc/{child}/stat") as f:
                if f.read().split(") ")[-1].startswith("Z"):
                    break
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the solver's process outlived its parent")
