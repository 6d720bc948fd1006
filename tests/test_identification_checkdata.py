"""Identification on logs this fit did not make (identification.altplant: a separately written
qi2019 plant through sensor chains other than the fit's model), and fits that must fail."""
from __future__ import annotations

import numpy as np
import pytest

from identification import identify
from identification import altplant as A
from pneumaopt.logs import Log


def _named(res, k):
    return k in res.unidentified or any(k in c["keys"] for c in res.undetermined_combinations)


def test_valve_and_friction_through_a_delayed_sensor_chain():
    # A clamped valve test (2.5 s) and a free-piston run (4 s) of the other plant, through the declared
    # 95 Hz first-order filter plus a 1 ms converter delay the header does not mention.  Before the
    # fit estimated the delay and fitted the filter's lag, such logs stopped IPOPT at its iteration
    # cap with delays 30-60 % long (the 22 s logs of the benchmark).  Now: converged, the delay found,
    # flow coefficients within 3 %, delays within 0.3 ms (and the intervals below).
    T = A.truth()
    logs = A.check_logs("delay1ms", valve_s=2.5, free_s=4.0, seed=21)
    res = identify("qi2019", logs, "valve,friction")
    assert res.success, res.message
    assert res.sensor["delay_s"] == pytest.approx(1e-3)
    assert any("later than the declared filter" in w for w in res.warnings)
    for k in ("c_fill", "c_dis", "c_choked"):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.03, (k, res.x[k])
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 3e-4, (k, res.x[k])
    # Honest intervals: the delays, c_choked and the -y friction lie within 3 reported standard
    # errors of the truth or are named undetermined (so in all 10 noise seeds of the benchmark).
    # c_fill, c_dis and the +y friction are held to accuracy bounds here: the fit model's own bias on
    # such motion (the exact simulator's logs of the same commands give the same +30 % on cv_pos)
    # exceeded their statistical errors 3-8 times; the model-form step now corrects it and counts it
    # in their errors, which tests/test_identification_modelform.py and the benchmark's coverage
    # (bench/results_identification.json, check_data) check.
    for k in ("tau_open", "tau_close", "c_choked", "fs_neg", "fc_neg", "cv_neg", "vs_neg"):
        assert abs(res.x[k] - getattr(T, k)) < 3.0 * res.stderr[k] or _named(res, k), \
            (k, res.x[k], getattr(T, k), res.stderr[k])
    for k, tol in (("fs_pos", 0.05), ("fc_pos", 0.1), ("cv_pos", 0.5), ("vs_pos", 0.2)):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < tol, (k, res.x[k])
    for k in res.free:
        assert res.stderr[k] >= res.stderr_white[k]
    for c in res.undetermined_combinations:  # each named combination says what to do
        assert c["rel_sd"] > 0.1 and ("Add" in c["message"])
    doc = res.to_dict()
    assert {"undetermined_combinations", "friction_bands", "sensor"} <= set(doc)
    assert {b["direction"] for b in doc["friction_bands"]} == {"+y", "-y"}


def test_a_discrete_first_order_sensor_filter_is_fitted_as_a_lead():
    # The discrete filter leads its analog version by about half a sample.  With only the lag
    # fitted, the valve delays took the lead up and IPOPT stopped at its iteration cap (delays
    # +10 % / +21 % on these logs, -11 % / -24 % on the benchmark's 22 s).  Now: converged, a
    # negative sensor delay fitted, the valve delays within 0.2 ms (a fifth of the sampling period;
    # -3 % / -8 % here) and the warning says the declared filter does not fit and what would.
    # The clamped valve test and the 4 s free run (the +y sweep first) of the test above, through a
    # discrete first-order filter at the sampling rate of the declared 95 Hz.  IPOPT cycled about
    # the optimum on these logs (objective 5810.43 +- 0.005 for 150 iterations, exit 1 at the cap):
    # a 14 ms rest inside one shooting interval (arrival from +y, breakaway to -y) sits on a kink of
    # the discretised stick law, and the Newton steps jumped across it and back
    # (FitOptions.obj_settled).  Now it stops there with the objective settled (12 iterations,
    # "solved to acceptable level").
    T = A.truth()
    res = identify("qi2019", A.check_logs("discrete1", valve_s=2.5, free_s=4.0, seed=21),
                   "valve,friction")
    assert res.success and res.nit < 30, res.message
    assert -0.6e-3 < res.sensor["delay_s"] < -0.1e-3, res.sensor
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 2e-4, (k, res.x[k])
    for k in ("c_fill", "c_dis", "c_choked"):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.03, (k, res.x[k])
    assert not res.sensor["declared_fits"]
    assert any("advanced by" in w and "--pressure-cutoff" in w for w in res.warnings), res.warnings


def test_a_second_order_sensor_filter_is_fitted_as_a_lag_and_a_delay():
    # A 95 Hz Butterworth filter (declared as 95 Hz first order) reads as a lag of about 1.05 ms and
    # a delay of about 1.45 ms (its group delay, 2.37 ms at low frequencies, shared between them).
    # The force balance puts the delay at 0.8 ms, so one sample is undone in the data; with the
    # delay then held at that 1 ms, the valve delays took up the missing 0.4 ms (+0.25 / +0.21 ms
    # here, +9 % / +15 % on the benchmark's 22 s).  Now the rest beyond the sample is fitted too,
    # started through the lag the clamped log shows: the valve delays within 0.1 ms (-0.02 / -0.06
    # ms here).  The clamped valve test and free run of the tests above through that filter;
    # without the model-form step, which moves the delays by 0.01-0.02 ms only.
    from identification import FitOptions
    T = A.truth()
    res = identify("qi2019", A.check_logs("butter2", valve_s=2.5, free_s=4.0, seed=21), "valve,friction",
                   options=FitOptions(model_form=False))
    assert res.success, res.message
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 1e-4, (k, res.x[k], res.sensor)
    assert 0.8e-3 < res.sensor["lag_s"] < 1.3e-3 and 1.2e-3 < res.sensor["delay_s"] < 1.7e-3, res.sensor
    assert not res.sensor["declared_fits"] and not res.sensor["delay_at_bound"]
    assert any("delayed by" in w and "--pressure-cutoff" in w for w in res.warnings), res.warnings


@pytest.fixture(scope="module")
def locked_logs():
    # a 1.5 s clamped valve test through a 95 Hz filter (declared as none) and without any filter
    out = {}
    for chain in ("declared", "unfiltered"):
        out[chain] = A.check_logs(chain, valve_s=1.5, free_s=0.3, seed=23, declared_cutoff=0.0)[0]
    return out


def test_an_undeclared_pressure_filter_is_found_in_the_residuals(locked_logs):
    # the logs say "no filter"; the valve fit then shifts its delays to absorb the filter's lag,
    # but the residuals keep its smoothing: the warning names a cut-off near the true 95 Hz
    # (measured 117 Hz on 4 s).  The same test without a filter gives no such warning.
    res = identify("qi2019", [locked_logs["declared"]], "valve")
    fc = 1.0 / (2 * np.pi * res.sensor["residual_filter_s"])
    assert 65.0 < fc < 160.0, res.sensor
    assert any("--pressure-cutoff" in w for w in res.warnings), res.warnings
    clean = identify("qi2019", [locked_logs["unfiltered"]], "valve")
    assert clean.sensor["residual_filter_s"] < 5e-4 and not any("--pressure-cutoff" in w for w in clean.warnings)
    T = A.truth()
    for k in ("tau_open", "tau_close"):  # the unfiltered test recovers the delays
        assert abs(clean.x[k] - getattr(T, k)) < 2e-4


def test_a_fit_that_does_not_explain_the_data_fails(locked_logs):
    # pressures logged in bar (the CLI's magnitude check refuses such a file; a prepared experiment
    # passes): IPOPT "succeeds" with c_fill -> 0, and the exact-simulator replay misses by thousands
    # of percent (measured 3735 %): a failed fit, with the reason
    from identification.experiments import experiment_from_log
    cols = locked_logs["unfiltered"].to_columns()
    cols["pa"], cols["pb"] = cols["pa"] / 1e5, cols["pb"] / 1e5
    e = experiment_from_log(Log.from_columns(cols, meta={"locked": "true"}, path="bar.csv"), stroke=0.6)
    res = identify("qi2019", [e], "valve")
    assert not res.success and res.status == "not explained" and res.solver_status.startswith("Solve")
    assert "does not explain the data" in res.message and "NRMSE" in res.message and "units" in res.message
    assert max(res.validation[0]["nrmse"][s] for s in ("pa", "pb")) > 0.25
    # stopped at an iteration cap as well (the check plant's valve test with pa and pb swapped
    # stopped at 60 iterations with NRMSE 59 %): the message gives both reasons
    from identification import FitOptions
    res = identify("qi2019", [e], "valve", options=FitOptions(max_iter=2))
    assert res.status == "not explained" and "did not converge" in res.message
    assert "misses" in res.message and "NRMSE" in res.message and "columns" in res.message


def test_a_window_starts_at_rest_where_its_log_is_clamped_or_resting():
    # A window's first node has no continuity constraint before it.  Where the log is clamped or
    # resting there, its velocity is held at 0: left free on a free run that starts at rest (the
    # check plant's, with its +y sweep), it sat on the stick law's kink at v = 0 and IPOPT cycled to
    # its iteration cap stepping it by 30-50 mm/s.  Every other node's velocity stays free.
    from identification import FitOptions
    from identification.fit import _load_logs
    from identification.problem import MultipleShooting
    T = A.truth()
    exps, *_ = _load_logs(A.check_logs("declared", valve_s=0.5, free_s=0.5, seed=33), T, True, FitOptions())
    assert exps[0].locked and not exps[1].locked and exps[1].rest[0]
    prob = MultipleShooting(T, ("fs_pos",), {"fs_pos": (1.0, 500.0)}, exps, FitOptions())
    lb, ub = prob.w_bounds()
    v_lo, v_hi = lb[prob.nf + 1::6], ub[prob.nf + 1::6]
    first = np.ones(prob.n_nodes, dtype=bool)
    first[prob.ib] = False
    resting = np.array([exps[j].locked or exps[j].rest[k] for j, k in zip(prob.node_exp, prob.node_sample)])
    held = first & resting
    assert held.sum() >= 2 and (~held).sum() > held.sum()  # both logs' first nodes, and more free ones
    assert np.all(v_lo[held] == 0.0) and np.all(v_hi[held] == 0.0)
    assert np.all(v_lo[~held] < 0.0) and np.all(v_hi[~held] > 0.0)
