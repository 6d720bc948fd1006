"""Tests of pneumaopt.scenarios: the references of docs/design.md §7 at their documented times."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumaopt import load_plant
from pneumaopt.errors import ConfigError
from pneumaopt.metrics import segments
from pneumaopt.scenarios import (MASS_VARIANTS, RANDSTEPS_SEED, SCENARIOS, Scenario, Sine, Steps,
                                 get_scenario, random_steps)

QI = load_plant("qi2019")
LIN = load_plant("lin2021")


def test_registry_names():
    assert set(SCENARIOS) == {"multistep", "step30", "randsteps", "sine02", "sine1"}
    assert {s.name: s.duration for s in SCENARIOS.values()} == {
        "multistep": 4.0, "step30": 2.0, "randsteps": 12.0, "sine02": 10.0, "sine1": 5.0}


def test_mass_variants_recorded():
    assert MASS_VARIANTS == {"qi2019": (2.14, 3.36, 0.95), "lin2021": (1.25, 3.25, 5.25)}


def test_multistep_reference_at_documented_times():
    s = get_scenario("multistep")
    assert s.initial_position(QI) == 0.2
    times = [0.0, 0.5, 0.999, 1.0, 1.5, 1.999, 2.0, 2.999, 3.0, 3.999]
    want = [0.4, 0.4, 0.4, 0.2, 0.2, 0.2, 0.3, 0.3, 0.31, 0.31]
    np.testing.assert_array_equal(s.reference(times, QI), want)
    t = s.times(1e-3)
    ref = s.reference(t, QI)
    # on the 1 ms grid the changes fall exactly on samples 1000, 2000, 3000
    np.testing.assert_array_equal(segments(t, ref), [0, 1000, 2000, 3000])
    assert ref[999] == 0.4 and ref[1000] == 0.2 and ref[3000] == 0.31


def test_step30_is_mid_plus_30mm():
    s = get_scenario("step30")
    for params in (LIN, QI):
        mid = params.stroke / 2
        assert s.initial_position(params) == mid
        np.testing.assert_allclose(s.reference([0.0, 1.0, 1.999], params), mid + 0.03, rtol=0, atol=1e-15)
    assert s.reference(0.0, LIN) == pytest.approx(0.08, abs=1e-15)


@pytest.mark.parametrize("name, freq, duration", [("sine02", 0.2, 10.0), ("sine1", 1.0, 5.0)])
def test_sines(name, freq, duration):
    s = get_scenario(name)
    assert s.duration == duration
    mid = LIN.stroke / 2
    assert s.initial_position(LIN) == mid
    quarter = 1.0 / (4 * freq)
    ref = s.reference([0.0, quarter, 2 * quarter, 3 * quarter], LIN)
    np.testing.assert_allclose(ref, [mid, mid + 0.03, mid, mid - 0.03], rtol=0, atol=1e-15)
    t = s.times()
    np.testing.assert_allclose(s.reference(t, LIN), mid + 0.03 * np.sin(2 * np.pi * freq * t), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(segments(t, s.reference(t, LIN)), [0])


def test_randsteps_deterministic_and_bounded():
    s = get_scenario("randsteps")
    times, values = s.signal.times, s.signal.values
    np.testing.assert_array_equal(times, np.arange(8) * 1.5)
    assert s.signal.origin == "mid"
    # regenerated from the documented seed: bit-identical
    assert tuple(values) == random_steps(RANDSTEPS_SEED, 8, -0.025, 0.035)
    assert random_steps(RANDSTEPS_SEED, 8, -0.025, 0.035) == random_steps(RANDSTEPS_SEED, 8, -0.025, 0.035)
    assert np.all(values >= -0.025) and np.all(values <= 0.035)
    # each value differs from the one before (the first from the start, mid-stroke) by >= 10 mm
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], values]))) >= 0.01 - 1e-12)
    # on the 0.1 mm grid
    np.testing.assert_allclose(values / 1e-4, np.round(values / 1e-4), rtol=0, atol=1e-6)
    # the reference on the 1 ms grid: 8 segments starting every 1500 samples
    t = s.times()
    ref = s.reference(t, LIN)
    np.testing.assert_array_equal(segments(t, ref), np.arange(8) * 1500)
    assert ref.min() >= LIN.stroke / 2 - 0.025 - 1e-15 and ref.max() <= LIN.stroke / 2 + 0.035 + 1e-15


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(1, 20))
def test_random_steps_property(seed, count):
    values = random_steps(seed, count, -0.025, 0.035)
    assert values == random_steps(seed, count, -0.025, 0.035)
    assert len(values) == count
    assert all(-0.025 <= v <= 0.035 for v in values)
    prev = 0.0
    for v in values:
        assert abs(v - prev) >= 0.01 - 1e-12
        prev = v


@settings(max_examples=100, deadline=None)
@given(k=st.integers(0, 3), frac=st.floats(0.0, 0.999))
def test_multistep_reference_inside_intervals(k, frac):
    s = get_scenario("multistep")
    assert s.reference(k + frac, QI) == (0.4, 0.2, 0.3, 0.31)[k]


def test_times_integer_arithmetic():
    s = get_scenario("randsteps")
    t = s.times(1e-4)
    assert t.size == 120000
    assert t[0] == 0.0 and t[-1] == 119999 * 1e-4 and t[-1] < s.duration
    np.testing.assert_array_equal(t, np.arange(120000) * 1e-4)
    # a period that does not divide the duration: every k·Ts < 4 s
    t = get_scenario("multistep").times(0.003)
    assert t.size == 1334 and t[-1] < 4.0 and (t.size * 0.003) >= 4.0
    assert get_scenario("multistep").times().size == 4000
    with pytest.raises(ConfigError, match="Ts"):
        s.times(0.0)


def test_mass_override_and_plant():
    s = get_scenario("multistep", mass=3.36)
    assert s.mass == 3.36 and s.label == "multistep@3.36kg"
    p = s.plant(QI)
    assert p.mass == 3.36 and QI.mass == 2.14 and p.stroke == QI.stroke
    assert SCENARIOS["multistep"].mass is None
    assert SCENARIOS["multistep"].plant(QI) is QI
    assert s.with_mass(None).plant(QI) is QI
    for kg in MASS_VARIANTS["lin2021"]:
        assert get_scenario("step30").with_mass(kg).plant(LIN).mass == kg
    with pytest.raises(ConfigError, match="> 0"):
        get_scenario("step30", mass=-1.0)
    with pytest.raises(ConfigError, match="finite"):
        get_scenario("step30").with_mass(math.inf)


def test_check_against_stroke():
    for s in SCENARIOS.values():
        s.check(QI)  # the 0.6 m stroke holds them all
    for name in ("step30", "randsteps", "sine02", "sine1"):
        SCENARIOS[name].check(LIN)
    with pytest.raises(ConfigError, match=r"stroke \[0, 0.1\] m of plant 'lin2021'"):
        SCENARIOS["multistep"].check(LIN)
    edge = LIN.replace(stroke=0.06)  # mid 0.03 m: step30 and the sines reach exactly 0 and 0.06 m
    for name in ("step30", "sine02", "sine1"):
        SCENARIOS[name].check(edge)  # the stroke ends are inside
    with pytest.raises(ConfigError, match="outside the stroke"):
        SCENARIOS["randsteps"].check(edge)  # its largest reference is mid + 31.5 mm
    tiny = LIN.replace(stroke=0.04)
    with pytest.raises(ConfigError, match="step30"):
        SCENARIOS["step30"].check(tiny)


def test_unknown_scenario_suggests():
    with pytest.raises(ConfigError, match="Did you mean 'multistep'"):
        get_scenario("multstep")
    with pytest.raises(ConfigError, match="sine02"):
        get_scenario("sine2")


def test_every_scenario_starts_at_rest_data():
    for s in SCENARIOS.values():
        assert s.description and s.model in MASS_VARIANTS
        assert isinstance(s.signal, (Steps, Sine))


def test_invalid_definitions():
    with pytest.raises(ConfigError, match="t = 0"):
        Steps(((0.5, 0.1),))
    with pytest.raises(ConfigError, match="strictly increasing"):
        Steps(((0.0, 0.1), (1.0, 0.2), (1.0, 0.3)))
    with pytest.raises(ConfigError, match="origin"):
        Steps(((0.0, 0.1),), origin="middle")
    with pytest.raises(ConfigError, match="frequency"):
        Sine(0.03, 0.0)
    with pytest.raises(ConfigError, match="before the end"):
        Scenario("x", 1.0, 0.1, "d", Steps(((0.0, 0.1), (1.0, 0.2))))
    with pytest.raises(ConfigError, match="y0"):
        Scenario("x", 1.0, "middle", "d", Sine(0.01, 1.0))
    with pytest.raises(ConfigError, match="duration"):
        Scenario("x", 0.0, 0.1, "d", Sine(0.01, 1.0))
