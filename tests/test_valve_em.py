"""The electromechanical valve model of Lin et al. 2021 (eqs. 1-16) with its documented assumptions."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumaopt.errors import ConfigError
from pneumaopt.models.valve_em import valve_em_function
from pneumaopt.params.valve_em import ValveEMParameters
from pneumaopt.valve_dynamics import (inductance, magnetic_force, mosfet_drop, opening_fraction, pull_in_current,
                                      release_current, simulate_valve, steady_current, valve_timing)

P0 = ValveEMParameters()


@pytest.fixture(scope="module")
def timing():
    return valve_timing(P0, p_in=3e5)


# ---- magnetics ----------------------------------------------------------------------------------
def test_inductance_matches_a_hand_computation_of_eq7():
    # eq. 7 with Table 1 as printed: nu_a = mu_0, nu_f = 110 mu_0, L_a = 2 (x_max - x)
    mu0 = 4e-7 * math.pi
    nu_a, nu_f = mu0, 110 * mu0
    for x, gap in ((0.0, 6.4e-4), (1.6e-4, 3.2e-4), (3.2e-4, 0.0)):
        hand = 8.5e-5 * nu_a * nu_f * (1.05e4) ** 2 / (nu_a * 0.1 + nu_f * gap)
        assert inductance(P0, x) == pytest.approx(hand, rel=1e-12)   # same algebra
    # the numbers quoted in the module docs
    assert inductance(P0, 0.0) == pytest.approx(7.602, rel=1e-3)
    assert inductance(P0, P0.x_max) == pytest.approx(12.954, rel=1e-3)


def test_force_is_the_coenergy_derivative_of_the_inductance():
    # eq. 12 must equal 1/2 I^2 dl/dx (central difference; 1e-6 from the difference formula)
    x, i, dx = 1.0e-4, 0.05, 1e-9
    dl = (inductance(P0, x + dx) - inductance(P0, x - dx)) / (2 * dx)
    assert magnetic_force(P0, i, x) == pytest.approx(0.5 * i ** 2 * dl, rel=1e-6)


# ---- driver and steady state ------------------------------------------------------------------------
def test_steady_current_is_supply_over_resistance_plus_mosfet_drop():
    i_ss = steady_current(P0)
    drop = mosfet_drop(P0, i_ss)
    assert 0 < drop < 0.5                                         # triode, ~0.11 ohm on-resistance
    assert i_ss == pytest.approx((P0.v_supply - drop) / P0.resistance, rel=1e-12)
    # the drop satisfies eq. 1 as printed
    v_dsat = P0.v_gate - P0.v_threshold
    assert P0.drivability * (v_dsat * drop - drop ** 2 / 2) == pytest.approx(i_ss, rel=1e-12)
    # the model's current derivative vanishes there with the valve open
    f = valve_em_function()
    xdot = np.asarray(f([i_ss, P0.x_max, 0.0], 1.0, P0.to_vector(), 3e5)).ravel()
    assert abs(xdot[0]) < 1e-12 and xdot[1] == 0 and xdot[2] == 0


def test_simulated_current_settles_at_the_steady_current():
    # 12 s is > 9 time constants l/r of the open valve; a coarse step suffices for a steady state
    sim = simulate_valve(P0, 12.0, 12.0, dt=1e-4)
    assert sim.position[-1] == P0.x_max and sim.opening[-1] == 1.0
    assert sim.current[-1] == pytest.approx(steady_current(P0), rel=1e-3)


def test_mosfet_saturation_limits_the_current():
    weak = P0.replace(drivability=0.2)                            # eps V_DSAT^2 / 2 = 0.9 A < 2.4 A
    i_sat = 0.5 * 0.2 * (weak.v_gate - weak.v_threshold) ** 2
    assert steady_current(weak) == pytest.approx(i_sat, rel=1e-12)
    sim = simulate_valve(weak, 10.0, 10.0, dt=1e-4)
    assert np.max(sim.current) <= i_sat * (1 + 1e-12)
    assert sim.current[-1] == pytest.approx(i_sat, rel=1e-9)
    with pytest.raises(ConfigError, match="saturation"):
        mosfet_drop(weak, 1.0)


# ---- pull-in ------------------------------------------------------------------------------------------
def test_seated_spool_is_held_below_and_pushed_off_above_the_pull_in_current():
    i_pull = pull_in_current(P0, 3e5)
    f = valve_em_function()
    below = np.asarray(f([0.99 * i_pull, 0.0, 0.0], 1.0, P0.to_vector(), 3e5)).ravel()
    above = np.asarray(f([1.01 * i_pull, 0.0, 0.0], 1.0, P0.to_vector(), 3e5)).ravel()
    assert below[1] == 0 and below[2] == 0
    assert above[2] > 0


@pytest.mark.parametrize("ratio, opens", [(0.95, False), (1.05, True)])
def test_valve_opens_only_if_the_steady_current_exceeds_pull_in(ratio, opens):
    i_target = ratio * pull_in_current(P0, 3e5)
    params = P0.replace(v_supply=P0.resistance * i_target + mosfet_drop(P0, i_target))
    assert steady_current(params) == pytest.approx(i_target, rel=1e-9)
    sim = simulate_valve(params, 8.0, 8.0, p_in=3e5, dt=1e-4)    # > 10 closed-valve time constants
    if opens:
        assert sim.position[-1] == params.x_max
    else:
        assert np.max(sim.position) == 0.0


# ---- timing -------------------------------------------------------------------------------------------
def test_opening_then_closing_gives_ordered_finite_times(timing):
    t = timing
    assert t.success and t.status == 0
    assert 0 < t.t_open_start < t.t_open < math.inf
    assert 0 < t.t_close_start < t.t_close < math.inf
    assert t.i_pull_in < t.i_peak < t.i_steady
    assert t.i_release == pytest.approx(release_current(P0, 3e5))
    # the values quoted in the module docs (1e-3 relative: quoted to 3-4 digits)
    assert t.t_open == pytest.approx(16.49e-3, rel=1e-3)
    assert t.t_close == pytest.approx(4.1906, rel=1e-3)
    text = str(t)
    assert "fully open" in text and "closed" in text and "ms" in text


def test_timing_converges_with_the_step():
    # events are located inside the step, so halving it changes the times only at the RK4 level;
    # 1e-6 s is the tolerance across discretisations (seen: < 1e-8 s)
    coarse = valve_timing(P0, t_on=0.02, dt=2e-5)
    fine = valve_timing(P0, t_on=0.02, dt=1e-5)
    for key in ("t_open_start", "t_open", "t_close_start", "t_close"):
        assert abs(getattr(coarse, key) - getattr(fine, key)) < 1e-6, key
    assert coarse.success and fine.success


def test_a_valve_that_cannot_open_says_so():
    weak = P0.replace(v_supply=0.3)                               # 30 mA < 44 mA pull-in
    t = valve_timing(weak)
    assert not t.success and t.status == 1 and "never opens" in t.message
    assert math.isinf(t.t_open) and math.isinf(t.t_close)


def test_short_pulse_closes_faster_than_a_long_command(timing):
    pulse = valve_timing(P0, t_on=0.02)
    assert pulse.t_open == pytest.approx(timing.t_open, abs=1e-9)
    assert 0 < pulse.t_close < timing.t_close


def test_opening_fraction_follows_the_spool():
    sim = simulate_valve(P0, [0.0, 0.02], 0.03, dt=2e-5)
    assert np.all((sim.opening >= 0) & (sim.opening <= 1))
    assert np.all((sim.position >= 0) & (sim.position <= P0.x_max))
    np.testing.assert_allclose(sim.opening, sim.position / P0.x_max, rtol=0, atol=1e-15)
    assert opening_fraction(P0, 2 * P0.x_max) == 1.0 and opening_fraction(P0, -1.0) == 0.0
    assert sim.command[0] == 1.0 and sim.command[-1] == 0.0
    assert sim.t[-1] == pytest.approx(0.03, abs=1e-15)


# ---- parameters ---------------------------------------------------------------------------------------
def test_unknown_key_is_an_error_with_a_suggestion():
    with pytest.raises(ConfigError, match="Did you mean 'resistance'"):
        ValveEMParameters.from_dict({"resistence": 12.0})
    with pytest.raises(ConfigError, match="Did you mean 'turns'"):
        P0.replace(turn=1e3)


@pytest.mark.parametrize("key, value, match", [
    ("resistance", 0.0, "must be > 0"),
    ("mass", -1e-3, "must be > 0"),
    ("damping", -0.1, "must be >= 0"),
    ("turns", float("nan"), "finite"),
    ("v_supply", "24", "must be a number"),
    ("v_gate", 1.5, "v_threshold"),
])
def test_bad_values_are_errors(key, value, match):
    with pytest.raises(ConfigError, match=match):
        ValveEMParameters.from_dict({key: value})


def test_toml_round_trip():
    params = P0.replace(v_supply=12.0, mass=4e-3, pressure_area=-1e-6)
    text = params.to_toml()
    back = ValveEMParameters.from_toml(text)
    assert back == params
    assert back.to_toml() == text
    np.testing.assert_array_equal(ValveEMParameters.from_vector(params.to_vector()).to_vector(),
                                  params.to_vector())


@settings(max_examples=50, deadline=None)
@given(st.fixed_dictionaries({
    "turns": st.floats(1.0, 1e5), "resistance": st.floats(0.1, 100.0), "mass": st.floats(1e-4, 0.1),
    "pressure_area": st.floats(-1e-5, 1e-5), "v_supply": st.floats(1.0, 60.0),
    "v_freewheel": st.floats(0.0, 40.0)}))
def test_toml_round_trip_property(values):
    params = ValveEMParameters.from_dict(values)
    assert ValveEMParameters.from_toml(params.to_toml()) == params


def test_toml_errors_name_the_file_and_suggest():
    with pytest.raises(ConfigError, match="valve.toml: unknown parameter 'x_mx'.*Did you mean 'x_max'"):
        ValveEMParameters.from_toml('model = "valve_em"\n[parameters]\nx_mx = 1e-4\n', where="valve.toml")
    with pytest.raises(ConfigError, match="unknown top-level key 'paramters'.*Did you mean 'parameters'"):
        ValveEMParameters.from_toml('[paramters]\nturns = 1e3\n')
    with pytest.raises(ConfigError, match="model must be"):
        ValveEMParameters.from_toml('model = "lin2021"\n')


def test_every_field_has_unit_and_source():
    for key in ValveEMParameters.keys():
        meta = ValveEMParameters.meta(key)
        assert meta["unit"] and meta["doc"]
        assert meta["source"].startswith(("Lin et al. 2021, Table 1", "assumption: ")), key


def test_bad_run_arguments_are_errors():
    with pytest.raises(ConfigError, match="dt"):
        simulate_valve(P0, 0.01, 0.02, dt=0.0)
    with pytest.raises(ConfigError, match="strictly increasing"):
        simulate_valve(P0, [0.0, 0.02, 0.01], 0.03)
    with pytest.raises(ConfigError, match="pre-load"):
        valve_timing(P0.replace(pressure_area=1e-4), p_in=3e5)
