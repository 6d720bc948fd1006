"""Tests of pneumaopt.metrics against hand computations, analytic responses and Qi, Bone & Zhang 2019, eqs. (39)–(40)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneumaopt.errors import DataError
from pneumaopt.metrics import (METRIC_KEYS, compute_metrics, segment_metrics, segments, sps,
                               sps_from_modes)

# valve pattern of each mode (docs/design.md §2), written out here rather than taken from the code under test
MODE_VALVES = {1: (1, 0, 0, 1), 2: (0, 1, 1, 0), 3: (0, 0, 0, 0)}


def valves_of(modes):
    return np.array([MODE_VALVES[m] for m in modes], dtype=int)


def closed(n):
    return np.zeros((n, 4), dtype=int)


# ---- a tiny run computed by hand ---------------------------------------------------------------------
# Ts = 0.1 s, two segments of 3 samples; e (mm) = 10, 5, 0 | 10, 5, 0
T6 = np.arange(6) * 0.1
REF6 = np.array([0.01, 0.01, 0.01, 0.02, 0.02, 0.02])
Y6 = np.array([0.0, 0.005, 0.01, 0.01, 0.015, 0.02])


def test_hand_computed_tiny_run():
    m = compute_metrics(T6, REF6, Y6, closed(6))
    assert set(m) == set(METRIC_KEYS)
    assert all(isinstance(v, float) for v in m.values())
    # itae: per segment (0·10 + 0.1·5 + 0.2·0)·0.1 = 0.05, two segments
    assert m["itae"] == pytest.approx(0.1, rel=1e-12)
    # itae_global: (0.1·5 + 0.3·10 + 0.4·5)·0.1 = 0.55
    assert m["itae_global"] == pytest.approx(0.55, rel=1e-12)
    assert m["rmse"] == pytest.approx(math.sqrt(250.0 / 6.0), rel=1e-12)
    # steady-state window 0.2 s = the last 2 samples of each segment: mean(5, 0) = 2.5
    assert m["sse"] == pytest.approx(2.5, rel=1e-12)
    assert m["os"] == 0.0 and m["os_pct"] == 0.0
    # 10 % level crossed at 0.2 of the first interval (0.02 s after the segment start), 90 % at
    # 0.8 of the second (0.18 s): rise 0.16 s in both segments (linear interpolation)
    assert m["rise"] == pytest.approx(0.16, rel=1e-9)
    assert m["sps"] == 0.0


def test_segments_of_tiny_run():
    np.testing.assert_array_equal(segments(T6, REF6), [0, 3])
    segs = segment_metrics(T6, REF6, Y6)
    assert [s.step for s in segs] == pytest.approx([0.01, 0.01])
    assert [s.itae for s in segs] == pytest.approx([0.05, 0.05])
    assert [s.duration for s in segs] == pytest.approx([0.3, 0.3])


def test_perfect_tracker_gives_zero():
    t = np.arange(4000) * 1e-3
    ref = np.select([t < 1, t < 2, t < 3], [0.4, 0.2, 0.3], 0.31)
    m = compute_metrics(t, ref, ref.copy(), closed(t.size))
    for key in ("itae", "itae_global", "rmse", "os", "os_pct", "sse", "rise", "sps"):
        assert m[key] == 0.0, key
    assert len(segments(t, ref)) == 4


# ---- overshoot ------------------------------------------------------------------------------------------
def _run(values_mm, ref_mm, ts=1e-3):
    y = np.asarray(values_mm, dtype=float) / 1000.0
    ref = np.asarray(ref_mm, dtype=float) / 1000.0
    return np.arange(y.size) * ts, ref, y


def test_known_overshoot_upward_step():
    # start at 0, target 10 mm, peak 12 mm: overshoot 2 mm = 20 %
    y = np.concatenate([np.linspace(0, 12, 100), np.linspace(12, 10, 100), np.full(300, 10.0)])
    t, ref, y = _run(y, np.full(500, 10.0))
    m = compute_metrics(t, ref, y, closed(t.size))
    assert m["os"] == pytest.approx(2.0, rel=1e-12)
    assert m["os_pct"] == pytest.approx(20.0, rel=1e-12)


def test_known_overshoot_downward_step_and_average():
    # segment 1: 0 -> 20 mm without overshoot; segment 2: 20 -> 10 mm dipping to 7 mm (3 mm, 30 %)
    y1 = np.concatenate([np.linspace(0, 20, 100), np.full(200, 20.0)])
    y2 = np.concatenate([np.linspace(20, 7, 100), np.linspace(7, 10, 50), np.full(150, 10.0)])
    ref = np.concatenate([np.full(300, 20.0), np.full(300, 10.0)])
    t, ref, y = _run(np.concatenate([y1, y2]), ref)
    segs = segment_metrics(t, ref, y)
    assert [s.overshoot for s in segs] == pytest.approx([0.0, 3.0], rel=1e-12)
    m = compute_metrics(t, ref, y, closed(t.size))
    assert m["os"] == pytest.approx(1.5, rel=1e-12)       # mean of 0 and 3 mm
    assert m["os_pct"] == pytest.approx(15.0, rel=1e-12)  # mean of 0 and 30 %


def test_motion_away_from_target_is_not_overshoot():
    # the step is +10 mm but the piston first moves 2 mm the wrong way and never passes the target
    y = np.concatenate([np.linspace(0, -2, 50), np.linspace(-2, 10, 150), np.full(300, 10.0)])
    t, ref, y = _run(y, np.full(500, 10.0))
    assert compute_metrics(t, ref, y, closed(t.size))["os"] == 0.0


# ---- rise time --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("direction", [1.0, -1.0])
@pytest.mark.parametrize("tau", [0.02, 0.05, 0.2])
def test_first_order_rise_time_is_tau_ln9(direction, tau):
    ts = 1e-3
    t = np.arange(2000) * ts
    y0, step = 0.3, direction * 0.03
    y = y0 + step * (1.0 - np.exp(-t / tau))
    m = compute_metrics(t, np.full(t.size, y0 + step), y, closed(t.size))
    # linear interpolation of an exponential between samples errs by about Ts²/(8τ) per crossing
    assert m["rise"] == pytest.approx(tau * math.log(9.0), abs=ts ** 2 / tau)


def test_first_order_rise_time_in_a_later_segment():
    ts, tau = 1e-3, 0.05
    t = np.arange(3000) * ts
    ref = np.where(t < 1.0 - 1e-9, 0.2, 0.25)
    # exact tracking of the first level, then a first-order response to the step at 1 s
    y = np.where(t < 1.0 - 1e-9, 0.2, 0.2 + 0.05 * (1.0 - np.exp(-(t - 1.0) / tau)))
    segs = segment_metrics(t, ref, y)
    assert not segs[0].is_step  # y[0] == y_ref[0]: the first segment is no step
    assert segs[1].rise == pytest.approx(tau * math.log(9.0), abs=ts ** 2 / tau)
    assert compute_metrics(t, ref, y, closed(t.size))["rise"] == segs[1].rise


def test_rise_is_nan_when_90_percent_never_reached():
    t = np.arange(1000) * 1e-3
    y = 0.02 * (1.0 - np.exp(-t / 0.05))  # settles at 80 % of the 25 mm step
    m = compute_metrics(t, np.full(t.size, 0.025), y, closed(t.size))
    assert math.isnan(m["rise"])
    assert m["os"] == 0.0 and m["sse"] == pytest.approx(5.0, rel=1e-6)


def test_sse_uses_last_200ms_of_each_segment():
    t = np.arange(1000) * 1e-3
    ref = np.full(1000, 0.01)
    y = np.full(1000, 0.01)
    y[800:] = 0.011           # last 200 samples off by 1 mm
    y[:100] = 0.0             # early error outside the window
    assert compute_metrics(t, ref, y, closed(1000))["sse"] == pytest.approx(1.0, rel=1e-9)


# ---- continuous references -----------------------------------------------------------------------------
def test_sine_reference_is_one_segment_without_step_metrics():
    t = np.arange(5000) * 1e-3
    ref = 0.05 + 0.03 * np.sin(2 * np.pi * 1.0 * t)
    y = ref - 0.001
    np.testing.assert_array_equal(segments(t, ref), [0])
    m = compute_metrics(t, ref, y, closed(t.size))
    assert math.isnan(m["os"]) and math.isnan(m["os_pct"]) and math.isnan(m["rise"])
    assert m["itae"] == m["itae_global"]
    assert m["rmse"] == pytest.approx(1.0, rel=1e-9)
    assert m["sse"] == pytest.approx(1.0, rel=1e-9)


def test_quantised_sine_is_still_continuous():
    # stored with 0.01 mm resolution, the 0.2 Hz sine repeats values near its peaks
    t = np.arange(10000) * 1e-3
    ref = np.round((0.05 + 0.03 * np.sin(2 * np.pi * 0.2 * t)) / 1e-5) * 1e-5
    assert np.any(ref[1:] == ref[:-1])
    np.testing.assert_array_equal(segments(t, ref), [0])


def test_no_step_when_start_is_on_target():
    t = np.arange(500) * 1e-3
    m = compute_metrics(t, np.full(500, 0.1), np.full(500, 0.1 + 5e-5), closed(500))
    assert math.isnan(m["os"]) and math.isnan(m["rise"])


# ---- SPS -------------------------------------------------------------------------------------------------
def test_sps_hand_made_sequence():
    # before the start mode 3; S_k = 2 (3→1), 0, 2 (1→3), 2 (3→2), 4 (2→1): 10 switches
    modes = [1, 1, 3, 2, 1]
    assert sps_from_modes(modes, 1e-3) == pytest.approx(10 / (4 * 5 * 1e-3), rel=1e-12)
    t = np.arange(5) * 1e-3
    assert sps(t, valves_of(modes)) == pytest.approx(500.0, rel=1e-12)
    assert compute_metrics(t, np.zeros(5), np.zeros(5), valves_of(modes))["sps"] == pytest.approx(500.0, rel=1e-12)


@pytest.mark.parametrize("modes, switches", [
    ([3, 3, 3, 3], 0),           # all closed throughout
    ([1, 1, 1, 1], 2),           # opening v1 and v4 at the start counts
    ([2, 1, 2, 1], 2 + 4 * 3),   # every 1↔2 change toggles all four valves
    ([1, 3, 1, 3], 2 * 4),
])
def test_sps_table(modes, switches):
    n, ts = len(modes), 0.01
    expected = switches / (4 * n * ts)
    assert sps_from_modes(modes, ts) == pytest.approx(expected, rel=1e-12)
    assert sps(np.arange(n) * ts, valves_of(modes)) == pytest.approx(expected, rel=1e-12)


def test_sps_single_valve_toggles():
    # v1 alone: open, close, open over 4 samples -> 3 toggles / (4·4·Ts)
    v = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]])
    assert sps(np.arange(4) * 0.5, v) == pytest.approx(3 / (4 * 4 * 0.5), rel=1e-12)


modes_lists = st.lists(st.sampled_from([1, 2, 3]), min_size=2, max_size=200)
periods = st.sampled_from([1e-4, 1e-3, 2e-3, 0.02])


@settings(max_examples=200, deadline=None)
@given(modes=modes_lists, ts=periods)
def test_sps_valves_equal_eq39_40(modes, ts):
    t = np.arange(len(modes)) * ts
    assert sps(t, valves_of(modes)) == pytest.approx(sps_from_modes(modes, ts), rel=1e-12)


valve_rows = st.lists(st.tuples(*[st.integers(0, 1)] * 4), min_size=2, max_size=200)


@settings(max_examples=200, deadline=None)
@given(rows=valve_rows, ts=periods)
def test_sps_time_reversal(rows, ts):
    # Reversal keeps every change between neighbouring rows; only the toggles from the closed
    # state before the start change: sps(rev) − sps = (open(last) − open(first)) / (4·N·Ts).
    # So sps is reversal-invariant exactly when the first and last rows open as many valves.
    v = np.array(rows)
    t = np.arange(len(rows)) * ts
    diff = sps(t, v[::-1]) - sps(t, v)
    assert diff == pytest.approx((v[-1].sum() - v[0].sum()) / (4 * len(rows) * ts), abs=1e-9 / ts)


@settings(max_examples=100, deadline=None)
@given(rows=valve_rows, perm=st.permutations(range(4)))
def test_sps_bounds_and_valve_symmetry(rows, perm):
    v = np.array(rows)
    t = np.arange(len(rows)) * 1e-3
    value = sps(t, v)
    assert 0.0 <= value <= 1.0 / 1e-3 + 1e-9  # at most one toggle per valve per sample
    assert sps(t, v[:, list(perm)]) == value


# ---- ITAE / RMSE properties ------------------------------------------------------------------------------
step_refs = st.lists(st.tuples(st.integers(60, 400), st.floats(0.0, 0.6)), min_size=1, max_size=5)


@settings(max_examples=100, deadline=None)
@given(pieces=step_refs, seed=st.integers(0, 2**32 - 1), scale=st.floats(0.1, 10.0))
def test_itae_properties(pieces, seed, scale):
    ref = np.concatenate([np.full(n, v) for n, v in pieces])
    t = np.arange(ref.size) * 1e-3
    e = np.random.default_rng(seed).normal(0, 1e-3, ref.size)
    m = compute_metrics(t, ref, ref - e, closed(ref.size))
    # time restarts at each segment, so each weight t_k − t_s is at most t_k − t_0
    assert m["itae"] <= m["itae_global"] * (1 + 1e-12)
    assert m["itae"] >= 0 and m["rmse"] >= 0 and m["sse"] >= 0
    # the error metrics are homogeneous of degree one in the error
    m2 = compute_metrics(t, ref, ref - scale * e, closed(ref.size))
    for key in ("itae", "itae_global", "rmse", "sse"):
        assert m2[key] == pytest.approx(scale * m[key], rel=1e-9), key
    # a time offset of the log changes nothing
    m3 = compute_metrics(t + 7.0, ref, ref - e, closed(ref.size))
    for key in ("itae", "itae_global", "rmse", "sse"):
        assert m3[key] == pytest.approx(m[key], rel=1e-6), key


# ---- bad input ---------------------------------------------------------------------------------------------
def test_bad_input_raises_data_error():
    t = np.arange(10) * 1e-3
    z = np.zeros(10)
    with pytest.raises(DataError, match="same length"):
        compute_metrics(t, z[:9], z, closed(10))
    with pytest.raises(DataError, match="at least 2 samples"):
        compute_metrics(t[:1], z[:1], z[:1], closed(1))
    bad_t = t.copy()
    bad_t[5] += 0.0005
    with pytest.raises(DataError, match="uniformly sampled"):
        compute_metrics(bad_t, z, z, closed(10))
    with pytest.raises(DataError, match="strictly increasing"):
        compute_metrics(t[::-1], z, z, closed(10))
    with pytest.raises(DataError, match=r"shape \(N, 4\)"):
        compute_metrics(t, z, z, np.zeros((10, 3)))
    half = closed(10).astype(float)
    half[2, 1] = 0.5
    with pytest.raises(DataError, match="column v2"):
        compute_metrics(t, z, z, half)
    nan_y = z.copy()
    nan_y[4] = np.nan
    with pytest.raises(DataError, match="finite.*index 4"):
        compute_metrics(t, z, nan_y, closed(10))
    with pytest.raises(DataError, match="1-D"):
        compute_metrics(t, np.zeros((10, 2)), z, closed(10))


def test_bad_modes_raise_data_error():
    with pytest.raises(DataError, match="got 4"):
        sps_from_modes([1, 4, 3], 1e-3)
    with pytest.raises(DataError, match="Ts"):
        sps_from_modes([1, 2], 0.0)
    with pytest.raises(DataError, match="at least one"):
        sps_from_modes([], 1e-3)
