"""The simulator: accuracy in step size, valve timing on the sample grid, compiled vs interpreted
kernels, closed loop vs replay, sensors, and input errors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from pneumaopt.controllers.relay import Relay
from pneumaopt.errors import ConfigError, DataError
from pneumaopt.logs import read_log
from pneumaopt.params import load_plant, preset_path
from pneumaopt.scenarios import get_scenario
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator
from pneumaopt.valves import DelayLine, _fractions_general, open_fractions

QI = load_plant("qi2019")
LIN = load_plant("lin2021")
COMMANDS = preset_path("qi2019").parent / "multistep_commands.csv"


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_multistep_accuracy_against_ten_times_finer_integration():
    """Issue target: position within 0.1 mm RMS, pressures within 0.3 % RMS of h/10."""
    modes = read_log(COMMANDS, require=()).mode
    coarse = Simulator(QI).run(modes, y0=0.2).x
    fine = Simulator(QI, substeps=100).run(modes, y0=0.2).x
    pos_mm = _rms(coarse[:, 0] - fine[:, 0]) * 1e3
    p_pct = 100 * _rms((coarse[:, 2:] - fine[:, 2:]) / fine[:, 2:])
    assert pos_mm < 0.1 and p_pct < 0.3
    assert np.ptp(fine[:, 0]) > 0.15  # the run really travels the multistep trajectory


def test_step_size_convergence_is_monotone_on_lin2021():
    modes = np.repeat([1, 3, 2, 3, 1, 2], 150)
    runs = {n: Simulator(LIN, substeps=n).run(modes).x for n in (5, 10, 20, 160)}
    err = [_rms(runs[n][:, 0] - runs[160][:, 0]) for n in (5, 10, 20)]
    assert err[0] > err[1] > err[2]
    assert err[1] * 1e3 < 0.1


def test_valve_delays_land_on_the_right_samples():
    """qi2019: τ_open 4 ms, τ_close 1 ms; a v1 command on samples 10..29 opens the valve on
    [14 ms, 31 ms)."""
    cmd = np.zeros((60, 4), dtype=int)
    cmd[10:30, 0] = 1
    pa = Simulator(QI).run(cmd, y0=0.3, locked=True).x[:, 2]
    assert np.all(pa[:15] == QI.p_atm)      # state at t = 14 ms: the valve has only just opened
    assert pa[15] > QI.p_atm
    assert pa[31] > pa[30]                  # still open during [30, 31) ms
    assert np.all(pa[31:] == pa[31])        # closed from 31 ms, piston locked: constant


@pytest.mark.parametrize("length, opens", [(2, False), (3, False), (4, True)])
def test_pulses_shorter_than_the_delay_difference_never_open(length, opens):
    cmd = np.zeros((40, 4), dtype=int)
    cmd[5:5 + length, 0] = 1
    pa = Simulator(QI).run(cmd, y0=0.3, locked=True).x[:, 2]
    assert (pa[-1] > QI.p_atm) == opens


def test_open_fractions_general_path_matches_the_aligned_path():
    rng = np.random.default_rng(7)
    grid = rng.integers(0, 2, (300, 4)).astype(np.int8)
    aligned = open_fractions(grid, 1e-3, 4e-3, 1e-3, 1e-4, 0, 3100)
    general = _fractions_general(grid, 10.0, 40.0, 10.0, 0, 3100)
    assert np.array_equal(aligned, general)
    # fractional delays: the open time is exact (total over the run, per valve)
    frac = open_fractions(grid, 1e-3, 4.05e-3, 1.02e-3, 1e-4, 0, 3100)
    assert np.all((frac >= 0) & (frac <= 1))
    assert np.any((frac > 0) & (frac < 1))
    # oracle: the definition of docs/design.md §3.3 evaluated on a 1000× finer time grid (midpoints)
    t = (np.arange(3100 * 1000) + 0.5) * 1e-7
    for i in range(4):
        def cmd_at(tt):
            j = np.floor(tt / 1e-3).astype(int)
            return np.where(j < 0, 0, grid[np.clip(j, 0, 299), i])
        is_open = cmd_at(t - 4.05e-3) * cmd_at(t - 1.02e-3)
        expected = is_open.reshape(3100, 1000).mean(axis=1)
        assert np.allclose(frac[:, i], expected, atol=1.5e-3)  # the oracle's grid resolution


@pytest.mark.parametrize("taus", [(4e-3, 1e-3), (4.05e-3, 1.02e-3), (0.0, 0.0), (1e-3, 3e-3)])
def test_delay_line_equals_open_fractions(taus):
    rng = np.random.default_rng(3)
    grid = rng.integers(0, 2, (80, 4)).astype(np.int8)
    line = DelayLine(80, 1e-3, *taus, 1e-4)
    for k in range(80):
        line.write(k, grid[k:k + 1])
        got = line.fractions(k * 10, 10)
        want = open_fractions(grid[:k + 1], 1e-3, *taus, 1e-4, k * 10, 10)
        assert np.allclose(got, want, atol=1e-12, rtol=0)  # same algebra


@pytest.mark.parametrize("params", [QI, LIN], ids=["qi2019", "lin2021"])
def test_compiled_and_interpreted_kernels_agree(params):
    modes = np.repeat([1, 3, 2, 1, 3], 60)
    native = Simulator(params, native=True)
    vm = Simulator(params, native=False)
    assert not vm.compiled
    a, b = native.run(modes).x, vm.run(modes).x
    # same expressions evaluated by C and by CasADi's VM: equal to rounding
    assert np.allclose(a, b, rtol=1e-9, atol=1e-12)


def test_closed_loop_equals_the_replay_of_its_commands():
    sc = get_scenario("multistep")
    sim = Simulator(QI)
    ref = lambda t: sc.reference(t, QI)  # noqa: E731
    closed = sim.run_closed_loop(Relay(), ref, 1.5, y0=sc.initial_position(QI))
    assert closed.compute_s.shape == (1500,) and closed.statuses[0] == "ok"
    replay = sim.run(closed.valves, y0=sc.initial_position(QI))
    assert np.array_equal(closed.x, replay.x)  # the same kernel on the same valve openings
    assert abs(closed.x[999, 0] - 0.4) < 0.01  # the relay tracks the first step
    assert abs(closed.x[-1, 0] - 0.2) < 0.01   # and the second


def test_controller_schedules_on_the_fine_grid():
    """A PWM-type controller commanding 0.1 ms edges inside a 20 ms period."""

    class Pulse:
        period = 0.02
        status = "ok"

        def reset(self, m, reference=None):
            pass

        def step(self, m):
            sched = np.zeros((200, 4), dtype=int)
            sched[:73, 0] = sched[:73, 3] = 1  # 7.3 ms of mode 1
            return sched

    res = Simulator(QI).run_closed_loop(Pulse(), lambda t: np.full_like(t, 0.3), 0.1, y0=0.3)
    assert res.commands.shape == (1000, 4) and res.grid == pytest.approx(1e-4)
    assert res.commands[:200, 0].sum() == 73
    replay = Simulator(QI).run(res.commands, grid=1e-4, y0=0.3)
    assert np.array_equal(res.x, replay.x)


def test_sensor_models():
    sensors = SensorModel.bench(seed=11)
    sim = Simulator(QI, sensors=sensors)
    modes = read_log(COMMANDS, require=()).mode[:1500]
    a = sim.run(modes, y0=0.2)
    b = sim.run(modes, y0=0.2)
    assert np.array_equal(a.y, b.y) and np.array_equal(a.pa, b.pa)  # seeded: exactly repeatable
    counts = a.y / 1e-5
    assert np.allclose(counts, np.round(counts), atol=1e-6)  # 0.01 mm encoder
    assert np.max(np.abs(a.y - a.x[:, 0])) <= 0.5e-5 + 1e-12
    c = Simulator(QI, sensors=SensorModel.bench(seed=12)).run(modes, y0=0.2)
    assert not np.array_equal(a.pa, c.pa)


def test_pressure_low_pass_is_a_first_order_95_hz_filter():
    """The filtered pressure against scipy's first-order response to the sub-step-resolved truth."""
    sensors = SensorModel(pressure_cutoff=95.0)
    cmd = np.zeros((600, 4), dtype=int)
    cmd[20:300, 0] = 1
    sim = Simulator(QI, Ts=1e-4, substeps=1, sensors=sensors)
    res = sim.run(np.repeat(cmd, 10, axis=0), grid=1e-4, y0=0.3, locked=True)
    wc = 2 * np.pi * 95.0
    _, ref, _ = signal.lsim(([wc], [1.0, wc]), res.x[:, 2] - QI.p_atm, res.t)
    # lsim interpolates the truth linearly between 0.1 ms samples: agreement to ~0.2 % of the swing
    assert np.max(np.abs(res.pa - QI.p_atm - ref)) < 2e-3 * np.ptp(res.x[:, 2])
    assert np.max(np.abs(res.pa - res.x[:, 2])) > 1e4  # and it really lags the truth


def test_bad_inputs():
    sim = Simulator(QI)
    with pytest.raises(DataError, match="outside the stroke"):
        sim.run(np.full(10, 3), y0=0.7)
    with pytest.raises(DataError, match="got 4 at index"):
        sim.run(np.array([1, 4, 3]))
    with pytest.raises(DataError, match="must divide"):
        sim.run(np.zeros((10, 4), int), grid=3e-4)
    with pytest.raises(DataError, match="locked piston must start at rest"):
        sim.run(np.full(10, 3), x0=[0.3, 0.1, 1e5, 1e5], locked=True)
    with pytest.raises(ConfigError, match="substeps"):
        Simulator(QI, substeps=0)

    class Slow:
        period = 1.5e-3
        status = "ok"

        def reset(self, m, reference=None):
            pass

        def step(self, m):
            return 3

    with pytest.raises(ConfigError, match="multiple of the sampling period"):
        sim.run_closed_loop(Slow(), lambda t: t * 0 + 0.3, 0.1)


def test_result_as_log_and_metrics(tmp_path):
    from pneumaopt.logs import write_log
    from pneumaopt.metrics import sps_from_modes
    sc = get_scenario("multistep")
    res = Simulator(QI).run_closed_loop(Relay(), lambda t: sc.reference(t, QI), sc.duration,
                                        y0=sc.initial_position(QI))
    log = res.to_log(meta={"plant": "qi2019"})
    back = read_log(write_log(tmp_path / "run.csv", log), stroke=QI.stroke)
    assert back == log and np.array_equal(back.y, res.y)
    m = res.metrics()
    modes = back.modes
    # SPS on the fine command grid equals eqs. (39)-(40) on the 1 kHz modes (no sub-sample edges)
    assert m["sps"] == pytest.approx(sps_from_modes(modes, 1e-3), rel=1e-12)
    assert 0 < m["itae"] < m["itae_global"] and m["rmse"] > 0
