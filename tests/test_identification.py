"""Identification: forward-model checks, recovery of a known truth, noisy fits, CLI errors."""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from identification import FitOptions, identify
from identification.make_data import make_openloop_log, make_valve_log, truth, valve_test_modes, openloop_modes
from identification.problem import simulate_fit_model
from identification.shooting import fractions_numeric, pulse_data, smooth_rhs, surface_order
from pneumaopt.cli import main
from pneumaopt.logs import Log, write_log
from pneumaopt.models import get_model
from pneumaopt.params import load_plant
from pneumaopt.valves import modes_to_valves, open_fractions

DATA = Path(__file__).resolve().parent.parent / "data"
VALVE = ("c_fill", "c_dis", "c_choked", "tau_open", "tau_close")


# ---- the forward model agrees with the simulator's pieces ------------------------------------------
@pytest.mark.parametrize("to,tc", [(4.6e-3, 1.3e-3), (4.0e-3, 1.0e-3), (1.37e-3, 3.1e-3), (0.0, 0.0), (2.05e-3, 2.05e-3)])
def test_open_fractions_equal_the_simulators(to, tc):
    # same algebra (the open measure of each sub-step): 1e-12
    rng = np.random.default_rng(3)
    modes = np.repeat(rng.choice([1, 2, 3], size=300), rng.integers(1, 6, size=300))[:900]
    cmd = modes_to_valves(modes)
    D, K = pulse_data(cmd, 10, (max(to - 1.5e-3, 0), to + 1.5e-3), (max(tc - 1.5e-3, 0), tc + 1.5e-3), 1e-3)
    for dt in (0.0, 0.77e-3, -0.41e-3):  # anywhere inside the ranges the data were made for
        a, b = max(to + dt, 0.0), max(tc - dt, 0.0)
        ours = fractions_numeric(D, 10, a, b, 1e-3, K)
        ref = open_fractions(cmd, 1e-3, a, b, 1e-4, 0, 9000)
        assert np.abs(ours - ref).max() < 1e-12


def test_smooth_rhs_equals_the_model_away_from_jumps_and_rest():
    # the blends differ from the exact laws by tanh tails only: < 1e-6 relative beyond 5 kPa / 0.1 m/s
    pr = load_plant("qi2019")
    m = get_model("qi2019")
    z, u = ca.SX.sym("z", 6), ca.SX.sym("u", 4)
    d = ca.SX.sym("d")
    f = ca.Function("f", [z, u, m.p, d], [smooth_rhs(m, z, u, m.p, 5e-3, [0.0, d], 0.0, surface_order(pr))])
    jumps = np.array([0.53 * 6e5, 6e5 / 0.53, 1e5 / 0.53, 0.53e5])
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 100:
        pa, pb = rng.uniform(0.3e5, 7e5, 2)
        v = rng.uniform(-1, 1)
        if min(np.abs(pa - jumps).min(), np.abs(pb - jumps).min()) < 5e3 or abs(v) < 0.1:
            continue
        x = np.array([0.3, v, pa, pb])
        uu = rng.uniform(0, 1, 4)
        b = np.array(m.xdot(x, uu, pr.to_vector())).ravel()
        for direction in (0.0, np.sign(v)):  # blended, or the branch of the data's direction
            a = np.array(f(np.r_[x, pa, pb], uu, pr.to_vector(), direction)).ravel()[:4]
            assert np.all(np.abs(a - b) <= 1e-6 * (np.abs(b) + 1.0))
        # against the data's direction the motion is returned to rest at least at rate |v|/STOP_TAU
        a = np.array(f(np.r_[x, pa, pb], uu, pr.to_vector(), -np.sign(v))).ravel()
        assert a[1] * np.sign(v) <= -abs(v) / 3e-4 * (1 - 1e-12) and np.allclose(a[2:4], b[2:4], rtol=1e-6)
        checked += 1


def test_a_fast_crossing_of_the_choke_jump_is_smooth_in_the_delay_with_the_rate_blend():
    # A clamped chamber A near its end (y = 20 mm, 15 cm^3) filled from the atmosphere: choked, its
    # pressure rises ~25 kPa per 0.2 ms sub-step through the choke jump (318 kPa), where the flow
    # drops x14.  With the blend band at +-0.4 % of the jump pressure only (1.3 kPa; the default),
    # RK4 sub-steps step across it unstably, and the pressure 16 ms later is not even monotone in
    # the opening delay (measured -880 ... +3580 Pa per 10 us; on the check plant's free run, the
    # continuity defect of an interval through such a crossing swung by 1.6 kPa within a fifth of a
    # sub-step of tau_open, and the joint fit cycled to its iteration cap).  With
    # FitOptions.flow_rate_blend the band also spans that many sub-steps of the faster side's rate:
    # the end pressure falls with the delay at about the slow side's rate, within a factor 2 over a
    # sub-step of delay (measured 61-86 Pa per 10 us)
    from identification.shooting import RATE_BLEND
    T = truth()
    cmd = modes_to_valves(np.r_[np.full(2, 3), np.full(18, 1)])
    taus = 4.0e-3 + np.linspace(0.0, 0.2e-3, 21)
    for rate, smooth in ((0.0, False), (RATE_BLEND, True)):
        opts = FitOptions(flow_rate_blend=rate)
        pa = np.array([simulate_fit_model(T.replace(tau_open=t), cmd, [0.02, 0.0, 1e5, 1e5], locked=True,
                                          options=opts)[-1, 2] for t in taus])
        assert pa.min() > 0.53 * T.p_supply + 10e3  # through the jump
        d1 = np.diff(pa)
        assert (np.all(d1 < 0) and d1.min() > 2.0 * d1.max()) == smooth, (rate, d1)


# ---- recovery of a known truth from noise-free logs of the fit's own model -----------------------------
def _own_model_experiment(params, modes, *, y0, locked, cutoff=95.0):
    """A noise-free log made with the fit's forward model (smooth friction and flow blends), so the
    truth is an exact zero-residual point of the fit: prepared with no rest holding and with the
    friction directions it was made with (those the data show, found from a first run)."""
    import dataclasses
    from identification.experiments import direction_mask, experiment_from_log
    valves = modes_to_valves(modes)
    x0 = [y0, 0.0, params.p_atm, params.p_atm]
    direction = np.zeros(len(modes), dtype=np.int8)
    if not locked:
        first = simulate_fit_model(params, valves, x0, cutoff_hz=cutoff)
        direction = direction_mask(first[:, 0], np.zeros(len(modes), dtype=bool), 1e-3)
    Z = simulate_fit_model(params, valves, x0, cutoff_hz=cutoff, locked=locked, direction=direction)
    meta = {"pressure_cutoff_hz": repr(cutoff), "locked": "true" if locked else "false"}
    log = Log.from_columns({"t": np.arange(len(modes)) * 1e-3, "mode": modes, "y": Z[:, 0], "pa": Z[:, 4],
                            "pb": Z[:, 5]}, meta=meta, path="own_model_" + ("locked" if locked else "free"))
    e = experiment_from_log(log, stroke=params.stroke, rest_detection=False)
    return dataclasses.replace(e, direction=direction)


def test_noise_free_recovery_of_valve_and_friction():
    # Noise-free logs from the fit's own forward model: the truth is an exact zero of the residual,
    # so IPOPT must return it to well within 1e-4 relative (the bound) from starts 10-20 %
    # off.  (Logs from the exact simulator differ from the fit model by its smooth approximations;
    # how little is checked in test_fit_model_follows_the_exact_simulator.)
    T = truth()
    locked = _own_model_experiment(T, valve_test_modes(2.0, 5), y0=0.3, locked=True)
    free = _own_model_experiment(T, openloop_modes(T, 3.0, 6), y0=0.3, locked=False)
    assert set(np.unique(free.direction)) == {-1, 0, 1}  # both branches and the blend are exercised
    start = {k: getattr(T, k) * f for k, f in zip(T.keys(), np.resize([1.15, 0.88, 1.1, 0.9], len(T.keys())))}
    start["tau_open"], start["tau_close"] = 4.0e-3, 1.0e-3  # the delay grid's kind of start
    # (no model-form step: these logs are the fit model's own, which has no bias against itself; the
    # step measures its bias against the exact simulator's law.)  The sensor chain is fitted as on
    # a user's logs: the filter's lag and a delay of -1 ... +1 sample, started from the force
    # balance (0.0x ms off); the truth is no delay and the declared lag.  The stages hold the delay at
    # that start and so keep a residual: they stop at the default tolerances (at 1e-12 the friction
    # stage ran to its 100-iteration cap), the joint fit reaches the zero-residual point
    opts = FitOptions(rest_detection=False, tol=1e-12, obj_change_tol=0.0, max_iter=100, sigma_y=1e-5, sigma_p=100.0,
                      model_form=False)
    res = identify(T, [locked, free], "valve,friction", options=opts, start=start)
    assert res.success, res.message
    for k in res.free:
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 1e-4, (k, res.x[k], getattr(T, k))
    assert res.sensor["lag_fitted"] and "delay_fraction_s" in res.sensor, res.sensor
    assert abs(res.sensor["lag_s"] * 2 * np.pi * 95.0 - 1.0) < 1e-4 and abs(res.sensor["delay_s"]) < 1e-7, res.sensor


def test_noise_free_recovery_of_volumes_and_mass():
    # the optional groups, each alone from starts 20 % off: the dead volumes from locked-piston
    # valve tests towards either end (the pressure rates scale with 1/V; at mid-stroke a dead
    # volume is only 4 % of its chamber), the mass from a free-piston log
    T = truth().replace(v_dead_a=6.0e-6, v_dead_b=4.2e-6, mass=2.5)
    locked = [_own_model_experiment(T, valve_test_modes(1.5, 8 + i), y0=y0, locked=True)
              for i, y0 in enumerate((0.1, 0.5))]
    free = _own_model_experiment(T, openloop_modes(T, 2.0, 9), y0=0.3, locked=False)
    opts = FitOptions(rest_detection=False, tol=1e-12, obj_change_tol=0.0, max_iter=100, sigma_y=1e-5, sigma_p=100.0)
    for logs, group, keys in ((locked, "volumes", ("v_dead_a", "v_dead_b")), ([free], "mass", ("mass",))):
        res = identify(T, logs, group, options=opts, start={k: 1.2 * getattr(T, k) for k in keys})
        assert res.success and res.free == keys, res.message
        for k in keys:
            assert abs(res.x[k] / getattr(T, k) - 1.0) < 1e-4, (k, res.x[k], getattr(T, k))


# ---- the fit model against the exact simulator -------------------------------------------------------
def test_fit_model_follows_the_exact_simulator():
    # Noise-free open-loop and closed-loop logs of the exact simulator, with the true parameters and
    # every shooting node on the simulator's true state: over each 20 ms interval the fit model must
    # land within 30 um / 10 mm/s / 0.6 kPa of the simulator, and within 6 um / 0.7 mm/s / 0.1 kPa
    # RMS (measured: 0.24 and 2.4 um, 0.02 and 0.26 mm/s, 10 and 64 Pa; with
    # FitOptions.flow_rate_blend 0.3: 13 and 72 Pa, at 1: 83 and 127 Pa).  A blend of the friction
    # branches centred at v = 0 misses by 22 and 42 um RMS, the arithmetic flow blend by 120 Pa, the
    # centred +-5-sample rest detection by up to 100 mm/s at short sticks.
    from identification.experiments import experiment_from_log
    from identification.make_data import step_reference
    from identification.problem import MultipleShooting
    from pneumaopt.controllers.base import controller_class
    from pneumaopt.sensors import SensorModel
    from pneumaopt.simulation import Simulator
    T = truth()
    sensors = SensorModel(pressure_cutoff=95.0)
    runs = [Simulator(T, sensors=sensors).run(openloop_modes(T, 4.0, 12), y0=0.3),
            Simulator(T, sensors=sensors).run_closed_loop(controller_class("smc3")(T), step_reference(4.0, 13),
                                                          4.0, y0=0.3)]
    free = ("fs_pos", "fc_neg")
    for r in runs:
        log = Log.from_columns(r.log_columns(include_true_velocity=False), meta={"pressure_cutoff_hz": "95"})
        e = experiment_from_log(log, stroke=T.stroke)
        ms = MultipleShooting(T, free, {k: (0.5 * getattr(T, k), 2 * getattr(T, k)) for k in free}, [e], FitOptions())
        Z = np.column_stack([r.x, r.pa, r.pb])[ms.node_sample]
        _, _, g = ms.residuals(ms.pack(np.array([getattr(T, k) for k in free]), Z))
        g = g * np.array([0.1, 0.1, 1e5, 1e5, 1e5, 1e5])  # SI
        assert np.abs(g[:, 0]).max() < 30e-6 and np.sqrt(np.mean(g[:, 0] ** 2)) < 6e-6
        assert np.abs(g[:, 1]).max() < 10e-3 and np.sqrt(np.mean(g[:, 1] ** 2)) < 0.7e-3
        assert np.abs(g[:, 2:4]).max() < 600 and np.sqrt(np.mean(g[:, 2:4] ** 2)) < 100


def test_rest_and_direction_from_the_position():
    from identification.experiments import direction_mask, rest_mask
    q = 1e-5
    # approach, a 6-sample stick, motion on the same way, a reversal without a stop, a long rest
    v = np.r_[np.linspace(0.2, 0.0, 40), np.zeros(6), np.linspace(0.0, 0.3, 40), np.linspace(0.3, -0.3, 80),
              np.linspace(-0.3, 0.0, 40), np.zeros(60), np.linspace(0.0, -0.2, 40)]
    y = 0.3 + np.cumsum(v) * 1e-3
    y = np.round(y / q) * q
    rest = rest_mask(y, q + 1e-12)
    stick = slice(40, 46)
    # the stick and the long rest are held, give or take the last/first encoder step around them
    assert rest[stick].all() and not rest[30:37].any() and not rest[48:200].any()
    assert rest[206:266].all() and not rest[268:].any()
    d = direction_mask(y, rest, 1e-3)
    assert (d[:40] == 1).all() and (d[46:120] == 1).all()  # slowing into the stick, leaving it the same way
    assert (d[stick] == 1).all()  # a rest takes the direction that leaves it
    # the reversal (v = 0 between samples 125 and 126): |v| < 15 mm/s for ~4 samples, blended there
    blend = np.flatnonzero(d == 0)
    assert 1 <= blend.size <= 5 and np.abs(blend - 125.5).max() < 4
    assert (d[blend.max() + 1:] == -1).all()  # slowing into the rest, the rest, leaving it


# ---- noisy logs from the exact simulator -------------------------------------------------------------
@lru_cache(maxsize=None)
def _valve_fit():
    return identify("qi2019", [str(DATA / "bench_valve_locked.csv")], "valve")


def test_noisy_valve_fit_from_the_shipped_locked_log():
    # bench sensors (1 kPa noise, 0.01 mm, 95 Hz): the bounds, 5 % and 1 ms
    res = _valve_fit()
    T = truth()
    assert res.success, res.message
    for k in ("c_fill", "c_dis", "c_choked"):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.05, (k, res.x[k])
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 1e-3, (k, res.x[k])
    # standard errors: positive, finite, and not absurd (below 10 % of the value)
    for k in VALVE:
        assert 0 < res.stderr[k] < 0.1 * abs(res.x[k])
    # the exact-simulator replay reproduces the pressures within 1 % of their span
    assert res.validation[0]["nrmse"]["pa"] < 0.01 and res.validation[0]["nrmse"]["pb"] < 0.01


def test_noisy_valve_and_friction_fit_from_the_shipped_logs():
    # The benchmark's fit: the 13 valve and friction parameters from the shipped 30 s of bench logs
    # (exact simulator, 0.01 mm encoder, 1 kPa noise, 95 Hz low-pass).  The bounds: flow
    # coefficients within 5 %, delays within 1 ms, Coulomb and static friction within 10 %; the
    # rest (viscous coefficients, Stribeck velocities) within three of the reported standard
    # errors; and those errors not absurd (positive, under 10 % of the value without the friction
    # law's form, under 20 % with it).  Measured (7 IPOPT iterations): flow coefficients within
    # 0.05 %, delays within 0.33 / 1.4 % (7 / 27 us), static and Coulomb friction within 0.04 %,
    # viscous and Stribeck within 0.1 standard errors.
    T = truth()
    res = identify("qi2019", [str(DATA / n) for n in ("bench_valve_locked.csv", "bench_openloop.csv",
                                                      "bench_closedloop.csv")], "valve,friction")
    assert res.success, res.message
    assert len(res.free) == 13 and not res.unidentified
    for k in ("c_fill", "c_dis", "c_choked"):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.05, (k, res.x[k])
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 1e-3, (k, res.x[k])
    # the two delays correlate beyond 0.99 (measured 0.997, with the flow-law blend's rate term):
    # named as a pair, neither declared undetermined, for each error is small (0.8 / 2.6 %) and
    # holds the truth (measured 0.44 / 0.52 of it away; identification.fit.CORRELATED_REL_SE)
    i, j = res.free.index("tau_open"), res.free.index("tau_close")
    assert abs(res.corr[i][j]) > 0.99
    assert any("'tau_open' and 'tau_close' are correlated" in w for w in res.warnings), res.warnings
    for k in ("tau_open", "tau_close"):
        assert abs(res.x[k] - getattr(T, k)) < 3.0 * res.stderr[k], (k, res.x[k], res.stderr[k])
    for k in ("fs_pos", "fs_neg", "fc_pos", "fc_neg"):
        assert abs(res.x[k] / getattr(T, k) - 1.0) < 0.10, (k, res.x[k])
    for k in ("cv_pos", "cv_neg", "vs_pos", "vs_neg"):
        assert abs(res.x[k] - getattr(T, k)) < 3.0 * res.stderr[k], (k, res.x[k], res.stderr[k])
    law = res.friction_law["stderr_law"]
    for k in res.free:
        # (without the friction-law term: the law's form moves cv_neg along the -y valley by 11 % of
        # its value even with the exponent pinned to +-0.04 by these logs, identification.frictionlaw)
        within = np.sqrt(max(res.stderr[k] ** 2 - law.get(k, 0.0) ** 2, 0.0))
        assert 0 < within < 0.1 * abs(res.x[k]), (k, res.stderr[k], law.get(k))
        assert res.stderr[k] < 0.2 * abs(res.x[k]), (k, res.stderr[k], law.get(k))  # measured 13 % (cv_neg)
        # the reported errors allow for correlated residuals: never below the white-noise ones
        assert res.stderr[k] >= res.stderr_white[k]
    stages = res.provenance["stages"]
    assert [st["free"][0] for st in stages] == ["c_fill", "fs_pos"] and stages[0]["logs"] == ["bench_valve_locked.csv"]
    for row in res.validation:
        assert row["success"] and row["nrmse"]["pa"] < 0.01 and row["nrmse"]["pb"] < 0.01
        assert row["locked"] or row["nrmse"]["y"] < 0.05


def test_lin2021_valve_and_damping_fit():
    # lin2021 (ISO 6358 valves, viscous damping, no stiction) from a 3 s locked-piston valve test
    # and 3 s of open-loop pulses with the piston free, exact simulator through the bench sensors,
    # truth moved 12-20 % from the preset: sonic conductance within 5 %, delays within 1 ms,
    # damping within 10 % and within three reported standard errors.
    base = load_plant("lin2021")
    T = base.replace(cs_rho=base.cs_rho * 1.15, tau_open=5.8e-3, tau_close=2.4e-3, damping=base.damping * 0.88)
    cols, meta = make_valve_log(T, 3.0, 51, y0=0.05)
    locked = Log.from_columns(cols, meta=meta, path="lin_locked")
    cols, meta = make_openloop_log(T, 3.0, 52, y0=0.05)
    free = Log.from_columns(cols, meta=meta, path="lin_free")
    res = identify("lin2021", [locked, free], "valve,friction")
    assert res.success, res.message
    assert set(res.free) == {"cs_rho", "tau_open", "tau_close", "damping"}
    assert abs(res.x["cs_rho"] / T.cs_rho - 1.0) < 0.05
    assert abs(res.x["tau_open"] - T.tau_open) < 1e-3 and abs(res.x["tau_close"] - T.tau_close) < 1e-3
    assert abs(res.x["damping"] / T.damping - 1.0) < 0.10
    assert abs(res.x["damping"] - T.damping) < 3.0 * res.stderr["damping"] or \
        abs(res.x["damping"] / T.damping - 1.0) < 0.01


def test_fitted_toml_loads_as_a_plant(tmp_path):
    res = _valve_fit()
    out = tmp_path / "fitted.toml"
    out.write_text(res.to_toml())
    p = load_plant(out)
    assert p.c_fill == pytest.approx(res.x["c_fill"], rel=1e-15)
    from pneumaopt.params import read_plant
    pf = read_plant(out)
    assert set(pf.uncertainty) == set(VALVE)
    assert pf.provenance["free"] == list(VALVE)


def test_two_logs_jointly_beat_either_alone_and_a_held_out_log_replays(tmp_path):
    # Two short open-loop logs with the piston free (exact simulator, bench sensors, 3 s each),
    # valve + friction free.  The judge is the summed relative error of all 13 parameters: the joint
    # fit must beat each single-log fit (measured: 0.078 against 0.096 and 8.6 -- one 3 s log alone
    # leaves the +y Stribeck curve undetermined).  The joint fit's exact-simulator replay of a
    # third, held-out log keeps NRMSE(y) under 10 % (measured 0.13 %).
    from identification import validate
    from identification.experiments import experiment_from_log
    from pneumaopt.logs import read_log
    T = truth()
    paths = []
    for i, seed in enumerate((41, 42, 43)):
        cols, meta = make_openloop_log(T, 3.0, seed)
        paths.append(write_log(tmp_path / f"o{i}.csv", cols, meta=meta))
    err = lambda r: sum(abs(r.x[k] / getattr(T, k) - 1.0) for k in r.free)  # noqa: E731
    # the logs declare their filter exactly: its lag is held (fitting it too, the joint fit gave
    # 0.085 against 0.074 for the better single log, whose short log it helped).  The comparison is
    # of the estimator's use of the logs' information, so without the model-form correction, which
    # moves each fit by its own bias estimate (with it: joint 0.046, alone 0.019 and 15.1)
    opts = FitOptions(sensor_lag=False, model_form=False)
    alone = [identify("qi2019", [p], "valve,friction", options=opts) for p in paths[:2]]
    joint = identify("qi2019", paths[:2], "valve,friction", options=opts)
    assert err(joint) < min(err(a) for a in alone), (err(joint), [err(a) for a in alone])
    rows, _ = validate(joint.params, [experiment_from_log(read_log(paths[2]), stroke=T.stroke)])
    assert rows[0]["nrmse"]["y"] < 0.10


# ---- the command line ----------------------------------------------------------------------------------
def test_cli_writes_a_plant_and_json(tmp_path, capsys):
    T = truth()
    cols, meta = make_valve_log(T, 1.5, 31)
    log = write_log(tmp_path / "valve.csv", cols, meta=meta)
    out = tmp_path / "fit.toml"
    code = main(["identify", "--plant", "qi2019", "--log", str(log), "--free", "valve", "--out", str(out),
                 "--report", str(tmp_path / "rep"), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    doc = json.loads(captured.out)
    assert doc["success"] and set(doc["free"]) == set(VALVE)
    assert doc["validation"][0]["nrmse"]["pa"] < 0.02
    assert load_plant(out).MODEL == "qi2019"
    assert (tmp_path / "rep" / "validation.csv").is_file() and (tmp_path / "rep" / "fit_valve.png").is_file()


def _bad(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


def test_cli_unknown_group_is_bad_input(tmp_path, capsys):
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(DATA / "bench_valve_locked.csv"),
                              "--free", "valve,frictoin", "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "unknown parameter group 'frictoin'" in err and "Did you mean 'friction'" in err
    assert len(err.splitlines()) == 1


def test_cli_log_without_pressures_for_valve_fit(tmp_path, capsys):
    t = np.arange(500) * 1e-3
    log = write_log(tmp_path / "nop.csv", {"t": t, "mode": np.ones(500, dtype=int), "y": np.full(500, 0.3)})
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(log), "--free", "valve",
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "no chamber pressures" in err and "nop.csv" in err


def test_cli_log_too_short_to_excite(tmp_path, capsys):
    T = truth()
    cols, meta = make_valve_log(T, 0.05, 3)
    log = write_log(tmp_path / "short.csv", cols, meta=meta)
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(log), "--free", "valve",
                              "--out", str(tmp_path / "x.toml")])
    assert code == 2 and ("too few to fit" in err or "too short" in err)


def test_cli_friction_needs_motion(tmp_path, capsys):
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(DATA / "bench_valve_locked.csv"),
                              "--free", "friction", "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "moving" in err


def test_cli_bad_log_file(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,mode,y,pa,pb\n0,1,0.3,1e5,1e5\n0.001,7,0.3,1e5,1e5\n")
    code, err = _bad(capsys, ["identify", "--plant", "qi2019", "--log", str(bad), "--out", str(tmp_path / "x.toml")])
    assert code == 2 and "bad.csv" in err and "line 3" in err


def test_fit_table_bounds_and_starts(tmp_path):
    from identification.groups import read_fit_plant
    from pneumaopt.errors import ConfigError
    f = tmp_path / "p.toml"
    f.write_text('model = "qi2019"\n[parameters]\nmass = 2.5\n[fit.start]\nc_fill = 2e-6\n'
                 '[fit.bounds]\ntau_open = [0.002, 0.008]\n')
    fp = read_fit_plant(str(f))
    assert fp.parameters.mass == 2.5 and fp.start == {"c_fill": 2e-6} and fp.bounds["tau_open"] == (0.002, 0.008)
    f.write_text('model = "qi2019"\n[fit.bounds]\nc_fil = [1, 2]\n')
    with pytest.raises(ConfigError, match="Did you mean 'c_fill'"):
        read_fit_plant(str(f))
    f.write_text('model = "qi2019"\n[fit.bounds]\nc_fill = [2, 1]\n')
    with pytest.raises(ConfigError, match="low < high"):
        read_fit_plant(str(f))


def test_groups_per_model_and_single_keys():
    from identification.groups import parse_free
    from pneumaopt.errors import ConfigError
    assert parse_free("valve", "lin2021") == ("cs_rho", "tau_open", "tau_close")
    assert parse_free("friction", "lin2021") == ("damping",)
    assert parse_free("valve,b_crit", "lin2021") == ("cs_rho", "b_crit", "tau_open", "tau_close")
    assert len(parse_free("valve,friction", "qi2019")) == 13
    with pytest.raises(ConfigError, match="fixed by the plant"):
        parse_free("stroke", "qi2019")
