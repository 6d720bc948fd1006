"""The check plant (identification.altplant): a separately written qi2019 plant that the fit's
model did not make.  These tests check it against the project's exact simulator (two
implementations of the same equations must agree) and that each departure and sensor chain does
what its documentation says."""
import numpy as np
import pytest

from identification import altplant as A
from pneumaopt.logs import read_log
from pneumaopt.simulation import Simulator

QUIET = A.SensorChain("none", 0.0, pressure_noise=0.0, encoder=0.0)


@pytest.fixture(scope="module")
def plant():
    return A.AltPlant(A.truth())


def _rms(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def test_agrees_with_the_exact_simulator(plant):
    # same equations, written separately: a fixed 50 us RK4 step that chatters about the choke
    # jump against the simulator's event-located sliding; measured 84 Pa RMS locked, 33 um / 127 Pa free
    p = A.truth()
    modes = A.valve_test_modes(1.2, seed=5)
    a = plant.run(modes, y0=0.3, locked=True).sample(QUIET)
    s = Simulator(p).run(modes, y0=0.3, locked=True)
    assert _rms(a["pa"], s.pa) < 300.0 and _rms(a["pb"], s.pb) < 300.0
    assert np.ptp(a["pa"]) > 3e5  # the test moves the pressures over most of their range
    rng = np.random.default_rng(0)
    modes = np.repeat(rng.choice([1, 2, 3], 40, p=[0.4, 0.4, 0.2]), 25)
    a = plant.run(modes, y0=0.3).sample(QUIET)
    s = Simulator(p).run(modes, y0=0.3)
    assert _rms(a["y"], s.y) < 2e-4 and _rms(a["pa"], s.pa) < 500.0
    assert np.ptp(a["y"]) > 0.05


def test_departures_act_as_documented():
    p = A.truth()
    modes = np.array([1] * 150 + [3] * 250)  # fill A (B exhausts), then close all
    base = A.AltPlant(p).run(modes, locked=True).sample(QUIET)
    leak = A.AltPlant(p, A.Departures(leak=0.05 * p.c_dis)).run(modes, locked=True).sample(QUIET)
    droop = A.AltPlant(p, A.Departures(supply_droop=5e4)).run(modes, locked=True).sample(QUIET)
    # closed chamber: constant without a leak, decaying towards atmosphere with one
    assert abs(base["pa"][-1] - base["pa"][200]) < 1.0
    assert leak["pa"][200] - leak["pa"][-1] > 1e3
    # a sagging supply fills more slowly
    assert droop["pa"][100] < base["pa"][100] - 5e3
    # polytropic exponent: the filling rate scales with n (dp/dt = n R T m / V at rest)
    poly = A.AltPlant(p, A.Departures(polytropic=1.2)).run(modes[:30], locked=True).sample(QUIET)
    r = (poly["pa"][20] - poly["pa"][5]) / (base["pa"][20] - base["pa"][5])
    assert r == pytest.approx(1.2 / 1.4, rel=0.02)


def test_friction_departures_change_the_motion():
    p = A.truth()
    modes = np.array([1] * 120 + [3] * 60 + [2] * 120 + [3] * 60)
    ys = {}
    for name, dep in (("eq19", A.Departures()), ("delta1", A.Departures(stribeck_exponent=1.0)),
                      ("lugre", A.Departures(lugre=True))):
        ys[name] = A.AltPlant(p, dep).run(modes, y0=0.3).sample(QUIET)["y"]
    assert np.ptp(ys["eq19"]) > 0.05
    for name in ("delta1", "lugre"):
        assert 1e-4 < _rms(ys[name], ys["eq19"]) < 0.05


def test_sensor_chains():
    p = A.truth()
    modes = A.valve_test_modes(0.8, seed=3)
    run = A.AltPlant(p).run(modes, locked=True)
    raw = run.sample(QUIET)["pa"]
    lag = {}
    for name in ("analog1", "discrete1", "butter2"):
        f = run.sample(A.SensorChain(name, 95.0, pressure_noise=0.0, encoder=0.0))["pa"]
        # the lag that best aligns the filtered with the raw signal [samples, 0.05 resolution]
        shifts = np.arange(0.0, 6.0, 0.05)
        tt = np.arange(raw.size)
        err = [_rms(np.interp(tt - s, tt, raw)[20:], f[20:]) for s in shifts]
        lag[name] = shifts[int(np.argmin(err))]
    # first-order: 1/(2 pi fc) = 1.68 ms; discrete: about half a sample less; Butterworth: sqrt(2) x
    assert 1.3 < lag["analog1"] < 2.0
    assert lag["discrete1"] < lag["analog1"] - 0.2
    assert lag["butter2"] > lag["analog1"] + 0.4
    d = run.sample(A.SensorChain("none", 0.0, delay=2e-3, pressure_noise=0.0, encoder=0.0))["pa"]
    np.testing.assert_array_equal(d[2:], raw[:-2])  # 2 ms on the 1 ms samples, to the bit
    noisy = run.sample(A.SensorChain("none", 0.0, pressure_noise=800.0, seed=4))
    assert np.std(noisy["pa"] - raw) == pytest.approx(800.0, rel=0.06)
    again = run.sample(A.SensorChain("none", 0.0, pressure_noise=800.0, seed=4))
    np.testing.assert_array_equal(noisy["pa"], again["pa"])  # seeded: exactly repeatable


def test_user_logs_have_the_described_shape(tmp_path, plant):
    modes = A.valve_test_modes(10.0, seed=1)
    edges = np.flatnonzero(np.diff(modes)) + 1
    blocks = np.diff(np.concatenate([[0], edges, [modes.size]]))
    assert blocks[:-1].min() >= 20 and blocks.max() <= 400
    run = A.free_run(plant, 2.0, seed=2)
    edges = np.flatnonzero(np.diff(run.modes)) + 1
    blocks = np.diff(np.concatenate([[0], edges]))
    assert blocks.min() >= 5
    share = [np.mean(run.modes == m) for m in (1, 2, 3)]
    # 40 / 40 / 20 % drawn, but blocks near a stop are forced: over 2 s the shares scatter
    assert 0.2 < share[0] < 0.65 and 0.2 < share[1] < 0.65 and 0.05 < share[2] < 0.35
    v = run.v[:: run.substeps]
    s = np.sign(v[np.abs(v) > 0.02])
    assert np.count_nonzero(np.diff(s)) >= 10  # reversals without a rest between
    assert run.y.min() > 0.02 and run.y.max() < 0.58
    # speeds to about 1.1 m/s in +y (the start's sweep from 0.08 m, vented: measured 1.094) and
    # 0.6 m/s in -y (measured -0.62 over 12 s; random blocks alone reach about 0.85 m/s in +y)
    assert 1.0 < v.max() < 1.2 and v.min() < -0.3
    assert run.modes[0] == 1 and blocks[0] <= 120 and run.modes[blocks[0]] in (2, 3)
    again = A.free_run(plant, 0.3, seed=2)
    np.testing.assert_array_equal(again.modes, run.modes[:300])  # seeded: exactly repeatable
    np.testing.assert_array_equal(again.y, run.y[:again.y.size])
    path = A.write_user_log(tmp_path / "u.csv", run, A.SensorChain(seed=1), ["bench run on 16 Dec", "valves: 95 Hz"])
    log = read_log(path)
    assert log.meta == {}  # free text only: nothing says locked or what filter was used
    assert np.allclose(np.round(log.y / 1e-5) * 1e-5, log.y, atol=1e-12, rtol=0)
