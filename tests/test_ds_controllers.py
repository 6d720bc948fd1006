"""Lin et al.'s (2021) period controllers: the differential-switching modulator (Table 2, eqs. 26–30), SMC-DS,
PID-DS and PID-PWM — their timing rules, the closed-loop contract on both plants, settings, and the
Table-3 comparison and step() timings (reported, not asserted)."""
from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings as hyp_settings, strategies as st

from pneumaopt.controllers.base import ControllerConfig, Measurement, controller_class, parse_controller_toml
from pneumaopt.controllers.ds import (BACKWARD, EDGE_GRID, FORWARD, STOP, DSModulator, PlantTerms,
                                      table2_schedule)
from pneumaopt.controllers.pid import E_BAND, PID
from pneumaopt.controllers.pid_ds import PIDDS
from pneumaopt.controllers.pid_pwm import PIDPWM
from pneumaopt.controllers.smc_ds import SMCDS, ReferencePreview, reference_derivatives
from pneumaopt.errors import ConfigError
from pneumaopt.models import GAMMA, R_AIR, get_model
from pneumaopt.params import load_plant
from pneumaopt.scenarios import get_scenario
from pneumaopt.simulation import Simulator

LIN = load_plant("lin2021")
QI = load_plant("qi2019")
PLANTS = {"lin2021": LIN, "qi2019": QI}
NAMES = ("smc-ds", "pid-ds", "pid-pwm")
M = 200  # cells of 0.1 ms in the 20 ms period


def _meas(params, y, y_ref, pa=2.42e5, pb=2.42e5, t=0.0):
    return Measurement(t=t, y=y, pa=pa, pb=pb, ps=params.p_supply, y_ref=y_ref)


def _run(name, params, scenario=None, *, settings=None, y_ref=None, duration=None):
    ctrl = controller_class(name)(params, settings)
    if scenario is not None:
        sc = get_scenario(scenario)
        return ctrl, Simulator(params).run_closed_loop(ctrl, lambda t: sc.reference(t, params), sc.duration,
                                                       y0=sc.initial_position(params))
    L = params.stroke
    return ctrl, Simulator(params).run_closed_loop(ctrl, lambda t: np.full_like(t, y_ref), duration, y0=L / 2)


def _runs(col):
    """Lengths of the leading run of ones of a 0/1 column, and whether it is the only run."""
    n = int(np.argmin(col)) if not col.all() else col.size
    return n, not col[n:].any()


def _decode(period_cmd):
    """(direction, T_s cells, T_r cells) of one period's schedule, checked against Table 2's shape:
    every valve that is open starts at the period start and stays open in one piece."""
    lengths = []
    for i in range(4):
        n, single = _runs(period_cmd[:, i])
        assert single, f"valve v{i + 1} opens twice in one period"
        lengths.append(n)
    v1, v2, v3, v4 = lengths
    if lengths == [0, 0, 0, 0]:
        return STOP, 0, 0
    if v3 == v4 == M:
        return FORWARD, v2, v1 - v2
    assert v1 == v2 == M, f"not a Table 2 pattern: open cells {lengths}"
    return BACKWARD, v4, v3 - v4


# ---- one source of truth for the flows -------------------------------------------------------------
@pytest.mark.parametrize("plant", PLANTS)
def test_charging_rates_equal_the_model_flow_law(plant):
    """Same algebra (compiled C vs CasADi's VM on the model's own flows and volumes): 1e-12."""
    params = PLANTS[plant]
    model, p = get_model(plant), params.to_vector()
    mod = DSModulator(params, 0.02, 0.007)
    rng = np.random.default_rng(3)
    for _ in range(50):
        y = rng.uniform(0, params.stroke)
        pa, pb = rng.uniform(0.9e5, 1.1 * params.p_supply, 2)
        ps = params.p_supply * rng.uniform(0.9, 1.1)
        p_meas = params.replace(p_supply=ps).to_vector()
        m1, _, m3, _ = (float(v) for v in model.flows(ca.DM([y, 0.0, pa, pb]), p_meas))
        va = params.area_a * y + params.v_dead_a
        vb = params.area_b * (params.stroke - y) + params.v_dead_b
        k = GAMMA * R_AIR * params.temperature
        ra, rb = mod.rates(y, pa, pb, ps)
        assert ra == pytest.approx(k * m1 / va, rel=1e-12, abs=1e-6)
        assert rb == pytest.approx(k * m3 / vb, rel=1e-12, abs=1e-6)
    assert np.array_equal(mod._p, p)  # the parameter vector is the plant's


# ---- Table 2 and the timing rules --------------------------------------------------------------------
def test_table2_patterns():
    fwd = table2_schedule(FORWARD, 70, 90, M)
    assert fwd.shape == (M, 4) and fwd.dtype == np.int8
    assert fwd[:, 0].sum() == 160 and fwd[:160, 0].all()     # v1: T_s + T_r from the start
    assert fwd[:, 1].sum() == 70 and fwd[:70, 1].all()       # v2: T_s
    assert fwd[:, 2].all() and fwd[:, 3].all()               # v3, v4: the whole T_t
    back = table2_schedule(BACKWARD, 70, 90, M)
    assert np.array_equal(back, fwd[:, [2, 3, 0, 1]])        # the mirror image
    assert not table2_schedule(STOP, 70, 90, M).any()
    for sched in (fwd, back):
        assert _decode(sched) == ((FORWARD if sched is fwd else BACKWARD), 70, 90)


@pytest.mark.parametrize("plant, r_min, r_max, s_cells", [("lin2021", 70, 130, 70), ("qi2019", 50, 130, 70)])
def test_differential_time_bounds_and_rounding(plant, r_min, r_max, s_cells):
    """Eq. 26 on the grid (qi2019: delays 4 + 1 ms, so T_r >= 5 ms, and T_s + T_r <= T_t caps it at
    13 ms); eq. 29 rounded to the nearest cell; nearest realisable below the minimum."""
    mod = DSModulator(PLANTS[plant], 0.02, 0.007)
    assert (mod.r_min, mod.r_max, mod.s_cells, mod.m) == (r_min, r_max, s_cells, M)
    rate = 3.0e6
    cell_dp = rate * EDGE_GRID
    assert mod.diff_cells(100.44 * cell_dp, rate) == (100, "ok")
    assert mod.diff_cells(100.5 * cell_dp, rate) == (101, "ok")
    assert mod.diff_cells(-100.6 * cell_dp, rate) == (101, "ok")          # |ΔP|
    assert mod.diff_cells(0.5 * r_min * cell_dp, rate) == (r_min, "min-pulse")
    assert mod.diff_cells(0.49 * r_min * cell_dp, rate) == (0, "below-min")
    assert mod.diff_cells(1e9, rate) == (r_max, "saturated")
    assert mod.diff_cells(1e3, -1.0) == (r_max, "saturated")              # chamber above the supply
    assert mod.dp_max(rate) == pytest.approx(rate * r_max * EDGE_GRID)


def test_t_r_from_eq29_at_the_present_volume():
    """Hand-made states: T_r = |ΔP| / (γRT/V · ṁ(Ps, P)) with V the charged chamber's present volume."""
    mod = DSModulator(LIN, 0.02, 0.007)
    y, pa, pb = 0.03, 1.5e5, 2.5e5
    m1, _, m3, _ = (float(v) for v in get_model("lin2021").flows(ca.DM([y, 0, pa, pb]), LIN.to_vector()))
    k = GAMMA * R_AIR * LIN.temperature
    rate_a = k * m1 / (LIN.area_a * y + LIN.v_dead_a)
    rate_b = k * m3 / (LIN.area_b * (LIN.stroke - y) + LIN.v_dead_b)
    dp = 9.3e-3 * rate_a      # 9.3 ms at chamber A's rate
    sched = mod.command(dp, y, pa, pb, LIN.p_supply)
    assert _decode(sched) == (FORWARD, 70, 93) and mod.last.status == "ok"
    dp = -10.2e-3 * rate_b    # 10.2 ms at chamber B's rate
    sched = mod.command(dp, y, pa, pb, LIN.p_supply)
    assert _decode(sched) == (BACKWARD, 70, 102)
    assert mod.last.t_diff == pytest.approx(10.2e-3) and mod.last.direction == BACKWARD
    assert not mod.command(0.0, y, pa, pb, LIN.p_supply).any() and mod.last.status == "stop"


def test_smc_ds_directions_and_stop_band_on_hand_made_states():
    ctrl = SMCDS(LIN)
    mid = LIN.stroke / 2
    for y_ref, direction in ((mid + 0.02, FORWARD), (mid - 0.02, BACKWARD)):
        m = _meas(LIN, mid, y_ref)
        ctrl.reset(m)
        d, s_cells, r_cells = _decode(ctrl.step(m))
        assert (d, s_cells, r_cells) == (direction, 70, 130) and ctrl.status == "saturated"
        assert math.copysign(1, ctrl.last["u"]) == direction and math.copysign(1, ctrl.last["s"]) == direction
    for e in (0.999e-3, -0.999e-3, 0.0):
        m = _meas(LIN, mid, mid + e)
        ctrl.reset(m)
        out = ctrl.step(m)
        assert out.shape == (M, 4) and not out.any() and ctrl.status == "stop-band"
    # the pressures already push harder than W asks: eq. 40 brakes (charges B) although s > 0
    m = _meas(LIN, mid, mid + 0.002, pa=2.9e5, pb=1.6e5)
    ctrl.reset(m)
    assert _decode(ctrl.step(m))[0] == BACKWARD and ctrl.last["s"] > 0


def test_pid_ds_and_pid_pwm_stop_band_and_patterns():
    mid = LIN.stroke / 2
    for cls in (PIDDS, PIDPWM):
        ctrl = cls(LIN)
        m = _meas(LIN, mid, mid + 0.9 * E_BAND)
        ctrl.reset(m)
        assert not ctrl.step(m).any() and ctrl.status == "stop-band"
    pwm = PIDPWM(LIN, {"ki": 0.0, "kd": 0.0})
    for e_mm, pulse, cols in ((2.0, 88, (0, 3)), (-3.0, 132, (1, 2)), (10.0, M, (0, 3))):
        m = _meas(LIN, mid, mid + e_mm * 1e-3)
        pwm.reset(m)
        out = pwm.step(m)
        assert [int(out[:, i].sum()) for i in range(4)] == [pulse if i in cols else 0 for i in range(4)]
        assert all(out[:pulse, i].all() for i in cols)       # from the start of the period
    m = _meas(LIN, mid, mid + 1.2e-3)                        # D = 0.264: 5.3 ms, opens 2.3 ms
    pwm.reset(m)
    assert pwm.step(m)[:, 0].sum() == 53 and pwm.status == "ok"
    pwm = PIDPWM(LIN, {"kp": 0.1, "ki": 0.0, "kd": 0.0})
    m = _meas(LIN, mid, mid + 1.2e-3)                        # D = 0.12: 2.4 ms < 3 ms, sent anyway
    pwm.reset(m)
    assert pwm.step(m)[:, 0].sum() == 24 and pwm.status == "short-pulse"


def test_ds_timing_in_closed_loop_respects_eq26():
    """Every period of lin2021 step30 is a Table 2 pattern with T_s = 7 ms and 7 <= T_r <= 13 ms."""
    for name in ("smc-ds", "pid-ds"):
        _, res = _run(name, LIN, "step30")
        periods = res.commands.reshape(-1, M, 4)
        seen = set()
        for cmd in periods:
            d, s_cells, r_cells = _decode(cmd)
            seen.add(d)
            if d != STOP:
                assert s_cells == 70 and 70 <= r_cells <= 130 and s_cells + r_cells <= M
        assert seen == {FORWARD, STOP, BACKWARD}


# ---- the PID law and the reference derivatives ---------------------------------------------------------
def test_pid_units_rectangle_rule_backward_difference_and_clamping():
    pid = PID(0.22, 0.025, 0.001, 0.02)
    pid.reset(0.0)
    u = pid.update(1e-3)                          # 1 mm: 0.22 + 0.025·(1·0.02) + 0.001·(1/0.02)
    assert u == pytest.approx(0.22 + 0.025 * 0.02 + 0.001 * 50.0, rel=1e-12)
    assert pid.integral == pytest.approx(0.02)    # mm·s
    u = pid.update(1e-3)
    assert u == pytest.approx(0.22 + 0.025 * 0.04, rel=1e-12)
    pid.update(10e-3, 1.0, 1.0)                   # saturated in the error's direction: no integration
    assert pid.saturated and pid.integral == pytest.approx(0.04)
    pid.hold(0.5e-3)                              # inside the band: frozen
    assert pid.integral == pytest.approx(0.04)


def test_reference_derivatives():
    sine = get_scenario("sine1")
    ref = lambda t: sine.reference(t, LIN)  # noqa: E731
    w = 2 * np.pi
    preview = ReferencePreview(ref)
    for t in (0.0, 0.137, 0.25, 2.02, 4.98):
        yd, ydd = reference_derivatives(ref, t)
        # O(h²) central differences at h = 1 ms: relative error (ωh)²/6 ≈ 7e-6 (and ÿ0 → rounding)
        assert yd == pytest.approx(0.03 * w * np.cos(w * t), rel=1e-5, abs=1e-9)
        assert ydd == pytest.approx(-0.03 * w * w * np.sin(w * t), rel=1e-5, abs=2e-4)
        assert preview.derivatives(t) == pytest.approx((yd, ydd), rel=1e-6, abs=2e-4)
    steps = get_scenario("randsteps")
    ref = lambda t: steps.reference(t, LIN)  # noqa: E731
    for t in (0.0, 1.5, 1.499, 1.501, 3.0, 0.7):
        assert reference_derivatives(ref, t) == (0.0, 0.0)
        assert ReferencePreview(ref).derivatives(t) == (0.0, 0.0)
    assert ReferencePreview(None).derivatives(1.0) == (0.0, 0.0)


def test_plant_terms():
    lin, qi = PlantTerms.of(LIN), PlantTerms.of(QI)
    assert (lin.b_pos, lin.b_neg, lin.f_ext) == (46.0, 46.0, -5.0)
    assert (qi.b_pos, qi.b_neg) == (7.9, 23.0)      # qi2019 has no B_p: its viscous coefficients
    # at rest with P_b in both chambers only the area difference and the rod force act
    assert lin.gamma(0.0, 2.42e5, 2.42e5) == pytest.approx((2.42e5 * 0.5e-4 - 5.0) / 1.2)


# ---- the closed-loop contract: tests/test_controller_contract.py runs it over every controller ----------
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("name", NAMES)
def test_commands_are_legal(name, plant):
    params = PLANTS[plant]
    L = params.stroke
    ctrl = controller_class(name)(params)
    assert ctrl.period == 0.02
    m = _meas(params, L / 2, 0.75 * L, pa=params.p_atm, pb=params.p_atm)
    ctrl.reset(m)
    for y in np.linspace(0.3 * L, 0.9 * L, 7):
        out = ctrl.step(_meas(params, y, 0.75 * L, t=0.02))
        assert isinstance(out, np.ndarray) and out.shape == (M, 4) and out.dtype.kind == "i"
        assert np.isin(out, (0, 1)).all() and isinstance(ctrl.status, str)
    _, res = _run(name, params, y_ref=0.75 * L, duration=0.5)
    assert res.commands.shape == (5000, 4) and np.isin(res.commands, (0, 1)).all()
    assert len(res.statuses) == 25


# ---- settings ----------------------------------------------------------------------------------------------
def _settings_strategy(name):
    ms = st.integers(min_value=14, max_value=60).map(lambda k: k * 1e-3)
    gain = st.floats(min_value=0.0, max_value=10.0, allow_nan=False)
    pos = st.floats(min_value=1e-3, max_value=500.0, allow_nan=False)
    if name == "smc-ds":
        return st.fixed_dictionaries({"period": ms, "t_sync": st.sampled_from([0.0, 0.007, 0.0072]), "sigma": pos,
                                      "eps": pos, "k": pos, "e_min": st.floats(0.0, 0.01)})
    return st.fixed_dictionaries({"period": ms, "kp": gain, "ki": gain, "kd": gain})


@pytest.mark.parametrize("name", NAMES)
def test_settings_round_trip_through_toml(name):
    cls = controller_class(name).settings_cls

    @hyp_settings(max_examples=25, deadline=None)
    @given(_settings_strategy(name))
    def check(values):
        settings = cls.from_dict(values)
        back = parse_controller_toml(ControllerConfig(name, settings).to_toml(), "x.toml")
        assert back.name == name and back.settings == settings

    check()
    assert controller_class(name).settings_cls().to_dict()["period"] == 0.02


def test_defaults_are_the_papers():
    assert SMCDS(LIN).settings.to_dict() == {"period": 0.02, "t_sync": 0.007, "sigma": 35.0, "eps": 5.0,
                                              "k": 50.0, "e_min": 0.001}
    for cls in (PIDDS, PIDPWM):
        assert cls(LIN).settings.to_dict() == {"period": 0.02, "kp": 0.22, "ki": 0.025, "kd": 0.001}
        assert cls.settings_cls.keys() == ("period", "kp", "ki", "kd")
    assert SMCDS.settings_cls.keys() == ("period", "t_sync", "sigma", "eps", "k", "e_min")


@pytest.mark.parametrize("name", NAMES)
def test_bad_settings_give_clear_errors(name):
    cls = controller_class(name)
    with pytest.raises(ConfigError, match=r"'period'.*must be > 0.*got -0.02"):
        cls(LIN, {"period": -0.02})
    with pytest.raises(ConfigError, match="whole multiple of the 1 ms sampling period.*Use e.g. period = 0.02"):
        cls(LIN, {"period": 0.0205})
    with pytest.raises(ConfigError, match="Did you mean 'period'"):
        cls(LIN, {"perod": 0.02})
    with pytest.raises(ConfigError, match=r"x\.toml.*Did you mean 'kp'" if name != "smc-ds" else r"x\.toml.*'k'"):
        parse_controller_toml(f'[controller]\nname = "{name}"\nsettings = {{ kpp = 1.0 }}\n', "x.toml")
    with pytest.raises(ConfigError, match="needs the plant parameter set"):
        cls(None)


def test_ds_settings_that_break_eq26_for_the_plant():
    with pytest.raises(ConfigError, match=r"t_sync' must be >= tau_open \+ tau_close = 7 ms"):
        SMCDS(LIN, {"t_sync": 0.005})
    assert DSModulator(QI, 0.02, 0.005).s_cells == 50    # 4 + 1 ms delays: 5 ms is allowed there
    assert DSModulator(LIN, 0.02, 0.0).s_cells == 70     # eq. 27
    with pytest.raises(ConfigError, match="no differential opening time.*at least 0.014 s"):
        SMCDS(LIN, {"period": 0.01})
    with pytest.raises(ConfigError, match="no differential opening time"):
        PIDDS(LIN, {"period": 0.013})
    with pytest.raises(ConfigError, match="must not exceed the period"):
        SMCDS(LIN, {"period": 0.014, "t_sync": 0.015})


# ---- Table 3 and timings (reported) --------------------------------------------------------------------------
PAPER_TABLE3 = {"smc-ds": (0.31, 0.83, 0.18), "pid-ds": (0.35, 3.33, 0.25), "pid-pwm": (0.36, 5.57, 0.28)}


@pytest.fixture(scope="module")
def table3_runs():
    return {(name, sc): _run(name, LIN, sc)[1] for name in NAMES for sc in ("step30", "sine02", "sine1")}


def test_table3_comparison(table3_runs):
    """Report rise / overshoot / SSE of lin2021 step30 and the sines' RMSE next to Lin et al. 2021, Table 3;
    the ordering SMC-DS < PID-DS < PID-PWM in overshoot holds (the magnitudes do not: see the report)."""
    print("\ncontroller  rise [s] (paper)   os [%] (paper)   sse [mm] (paper)   sine02 rmse [mm]  sine1 rmse [mm]")
    os_pct = {}
    for name in NAMES:
        m = table3_runs[(name, "step30")].metrics()
        r02 = table3_runs[(name, "sine02")].metrics()["rmse"]
        r1 = table3_runs[(name, "sine1")].metrics()["rmse"]
        paper = PAPER_TABLE3[name]
        print(f"{name:9s}  {m['rise']:6.3f} ({paper[0]:.2f})   {m['os_pct']:6.2f} ({paper[1]:.2f})   "
              f"{m['sse']:6.3f} ({paper[2]:.2f})   {r02:8.3f}   {r1:8.3f}")
        assert all(math.isfinite(m[k]) for k in ("rise", "os_pct", "sse"))
        os_pct[name] = m["os_pct"]
    assert os_pct["smc-ds"] < os_pct["pid-ds"] < os_pct["pid-pwm"]


def test_step_timings_reported(table3_runs):
    print("\ncontroller  step median [us]  p99 [us]  throughput [simulated s / wall s]")
    for name in NAMES:
        ctrl = controller_class(name)(LIN)
        sc = get_scenario("sine02")
        t0 = time.perf_counter()
        res = Simulator(LIN).run_closed_loop(ctrl, lambda t: sc.reference(t, LIN), 4.0, y0=LIN.stroke / 2)
        wall = time.perf_counter() - t0
        us = res.compute_s * 1e6
        print(f"{name:9s}  {np.median(us):8.1f}  {np.percentile(us, 99):8.1f}  {4.0 / wall:8.1f}")
        assert np.isfinite(us).all() and us.size == 200
