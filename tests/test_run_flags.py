"""A run that never moves, never settles or hits an end stop is flagged ("no motion", "not
settled", "end-stop contact") and is a failed run: in its result, its JSON, the compare table and
the exit status.  The thresholds are checked on trajectories written by hand (the oracle is the
definition, not a simulation), then on the runs the issue names."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pneumaopt.cli import main
from pneumaopt.flags import END_STOP_MM, NO_MOTION_MM_S, SETTLE_MM_S, run_flags
from pneumaopt.run import run_scenario

L = 0.1                                    # stroke [m]
T = np.arange(2000) * 1e-3                 # 2 s at 1 kHz


def _words(*a, **k):
    return [f.word for f in run_flags(*a, **k)]


def _settling(y_end=0.08):
    """A first-order approach from 0.05 to ``y_end`` [m] (time constant 0.1 s): it settles."""
    y = y_end + (0.05 - y_end) * np.exp(-T / 0.1)
    return y, np.gradient(y, T)


def test_a_settling_step_is_not_flagged():
    y, v = _settling()
    assert _words(T, y, v, np.full_like(T, 0.08), L) == []


def test_no_motion_below_the_speed_threshold():
    y = 0.05 + np.full_like(T, 0.0)
    v = np.full_like(T, 0.9 * NO_MOTION_MM_S * 1e-3)           # creeping just under 5 mm/s (in v, not in y)
    assert _words(T, y, v, np.full_like(T, 0.08), L) == ["no motion"]
    v[100] = 1.1 * NO_MOTION_MM_S * 1e-3                       # one sample over: it moved
    assert "no motion" not in _words(T, y, v, np.full_like(T, 0.08), L)
    assert _words(T, y, 0 * v, np.full_like(T, 0.0505), L) == []   # asked to move 0.5 mm only: not judged
    assert _words(T[:150], y[:150], 0 * v[:150], np.full(150, 0.08), L) == []   # 0.15 s: too short to judge


def test_not_settled_is_the_mean_speed_over_the_last_200_ms():
    y, v = _settling()
    f = 5.0                                                    # a 5 Hz limit cycle in the last hold
    amp = 1.2 * SETTLE_MM_S * 1e-3 / (2 * math.pi * f) * math.pi / 2   # its mean |v| is 1.2 x the threshold
    y2, v2 = y + amp * np.sin(2 * math.pi * f * T), v + amp * 2 * math.pi * f * np.cos(2 * math.pi * f * T)
    ref = np.full_like(T, 0.08)
    (flag,) = run_flags(T, y2, v2, ref, L)
    assert flag.word == "not settled" and "mean speed 6 mm/s > 5 mm/s" in flag.detail
    small = 0.8 / 1.2
    assert _words(T, y + small * (y2 - y), v + small * (v2 - v), ref, L) == []
    assert _words(T, y2, v2, ref, L, settling=False) == []     # a run cut short on purpose
    sine = 0.08 + 0.01 * np.sin(2 * math.pi * T)               # a moving reference is never judged
    assert _words(T, y2, v2, sine, L) == []


def test_end_stop_contact_only_where_the_reference_does_not_ask_for_it():
    y, v = _settling(y_end=L)                                  # runs into the chamber-B end
    y = np.minimum(y, L)
    assert _words(T, y, v, np.full_like(T, 0.095), L) == ["end-stop contact"]
    (flag,) = run_flags(T, y, v, np.full_like(T, 0.095), L)
    assert "chamber-B end (y = 100 mm)" in flag.detail and flag.detail.startswith("1 contact(s)")
    assert _words(T, y, v, np.full_like(T, L), L) == []        # the reference is at the end: asked for
    y0 = np.where(T < 0.5, 0.0, 0.01)                          # resting at the A end where it starts
    assert _words(T, y0, np.gradient(y0, T), np.full_like(T, 0.01), L) == []
    near = np.minimum(y, L - 1.5 * END_STOP_MM * 1e-3)         # 0.15 mm short of the end: no contact
    assert _words(T, near, v, np.full_like(T, 0.095), L) == []


# ---- the runs the issue names ------------------------------------------------------------------------
def test_smc_ds_on_qi2019_never_moves_and_exits_1(capsys, tmp_path):
    out = tmp_path / "run.csv"
    assert main(["simulate", "--plant", "qi2019", "--controller", "smc-ds", "--json", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["success"] is False and doc["run_status"] == "no motion"
    assert [f["word"] for f in doc["flags"]] == ["no motion"] and doc["metrics"]["sse"] > 100
    assert captured.err.startswith("error: smc-ds on qi2019, scenario multistep: no motion (peak speed ")
    from pneumaopt.logs import read_log
    assert read_log(out).meta["status"].startswith("no motion (")


def test_pid_pwm_limit_cycle_into_the_end_stop_is_flagged_with_its_metrics():
    run = run_scenario("lin2021", "pid-pwm", "step30")
    assert [f.word for f in run.flags] == ["end-stop contact", "not settled"]
    assert not run.success and run.run_status == "end-stop contact" and not run.diverged
    assert math.isfinite(run.metrics()["sse"]) and "FLAGGED: not settled" in run.format()
    good = run_scenario("lin2021", "smc-ds", "step30")
    assert good.success and good.flags == [] and good.run_status == "ok"
