"""Honest errors on logs of a plant that is not the fit model (identification.altplant with its
documented departures), and the misfit test the errors rest on."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from identification import FitOptions, identify
from identification import altplant as A
from identification.fit import MISFIT_WARN, noise_sd


def _named(res, k):
    return k in res.unidentified or any(k in c["keys"] for c in res.undetermined_combinations)


def test_the_noise_of_a_filtered_pressure_is_read_from_the_signal_itself():
    # a pressure behind a 95 Hz first-order low-pass (steps of 1-4 bar every 20-400 ms, 1 kHz) with
    # 800 Pa of white noise after the filter: the second differences' MAD gives the noise within
    # 5 %, whatever the steps; without the noise, far less than it
    rng = np.random.Generator(np.random.PCG64(5))
    steps = np.repeat(rng.uniform(1e5, 5e5, 60), rng.integers(20, 400, 60))
    a = 1.0 - np.exp(-2 * np.pi * 95.0 * 1e-3)
    p = lfilter([a], [1.0, a - 1.0], steps, zi=[(1.0 - a) * steps[0]])[0]
    assert noise_sd(p + rng.normal(0.0, 800.0, p.size)) == pytest.approx(800.0, rel=0.05)
    assert noise_sd(p) < 100.0
    assert np.isnan(noise_sd(np.zeros(3)))


@pytest.fixture(scope="module")
def droop_and_paper():
    # the valve keys from a 1.5 s clamped valve test of the check plant (random 20-400 ms mode
    # blocks, the declared 95 Hz filter, 800 Pa noise) whose supply sags by 0.4 bar (first order,
    # 20 ms) while a filling valve is open, and the same commands' test of the paper's equations
    out = {}
    for name, dep in (("droop", A.Departures(supply_droop=0.4e5, droop_tau=0.02)), ("paper", None)):
        log = A.check_logs("declared", valve_s=1.5, free_s=0.3, seed=23, departures=dep)[0]
        out[name] = identify("qi2019", [log], "valve")
    return A.truth(), out


def test_a_sagging_supply_leaves_residuals_above_the_noise_and_its_keys_are_named(droop_and_paper):
    # the fit model's supply is constant: the filling coefficient takes up the sag (measured on 2 s:
    # c_fill -20 %), with a statistical error of 0.65 %, 30 errors from the truth and not named
    # before.  The pressure residuals are 6.7 times the noise the log itself shows: the errors are
    # scaled by that and the keys named undetermined, with what to check
    T, out = droop_and_paper
    res = out["droop"]
    row = res.misfit["logs"][0]
    assert row["ratio"] > 3.0 and row["noise_pa"] == pytest.approx(800.0, rel=0.06), res.misfit
    assert any("does not explain" in w and "sagging supply" in w for w in res.warnings), res.warnings
    scale = res.misfit["scale_by_key"]
    assert abs(res.x["c_fill"] / T.c_fill - 1.0) > 0.05
    assert abs(res.x["c_fill"] - T.c_fill) > 5.0 * res.stderr["c_fill"] / scale["c_fill"]  # what it said before
    for k in res.free:
        assert scale[k] > MISFIT_WARN and k in res.unidentified, (k, scale[k])
        assert res.stderr[k] >= scale[k] * res.stderr_white[k] * 0.999 or res.stderr[k] > res.stderr_white[k]
    doc = res.to_dict()
    assert doc["misfit"]["logs"][0]["log"] == row["log"] and "scale_by_key" in doc["misfit"]
    assert "[provenance.misfit]" in res.to_toml()


def test_the_papers_equations_are_explained_to_their_noise_at_little_price(droop_and_paper):
    T, out = droop_and_paper
    res = out["paper"]
    row = res.misfit["logs"][0]
    assert row["ratio"] < 1.1 and row["noise_pa"] == pytest.approx(800.0, rel=0.06), res.misfit
    assert not any("does not explain" in w for w in res.warnings)
    assert max(res.misfit["scale_by_key"][k] for k in res.free) < 1.1
    for k in ("c_fill", "c_dis"):  # (c_choked and tau_open trade on so short a test, named as before)
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.01 and k not in res.unidentified


def test_the_delay_rest_is_fitted_within_the_range_it_is_given():
    # beyond whole samples undone, the rest is fitted about its force-balance estimate
    # (identification.fit.REST_RANGE), within -1 ... +1 sample at most
    from identification.fit import _load_logs
    from identification.problem import MultipleShooting
    T = A.truth()
    exps, *_ = _load_logs(A.check_logs("declared", valve_s=0.3, free_s=0.5, seed=33), T, True, FitOptions())
    kw = dict(lag=(1.6e-3, True))
    wide = MultipleShooting(T, ("fs_pos",), {"fs_pos": (1.0, 500.0)}, exps, FitOptions(), sensor_delay=(2e-4, True), **kw)
    assert tuple(wide.bounds[wide.i_delay]) == pytest.approx((-1e-3, 1e-3))
    near = MultipleShooting(T, ("fs_pos",), {"fs_pos": (1.0, 500.0)}, exps, FitOptions(),
                            sensor_delay=(2e-4, True, (-1e-4, 5e-4)), **kw)
    assert tuple(near.bounds[near.i_delay]) == pytest.approx((-1e-4, 5e-4))
    edge = MultipleShooting(T, ("fs_pos",), {"fs_pos": (1.0, 500.0)}, exps, FitOptions(),
                            sensor_delay=(8e-4, True, (5e-4, 1.1e-3)), **kw)
    assert tuple(edge.bounds[edge.i_delay]) == pytest.approx((5e-4, 1e-3))
