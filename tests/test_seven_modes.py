"""The seven-mode set: its valve table, the exact seven-mode search (fast and reference path) against
enumeration, seven-mode runs and their SPS, the seven-mode MI-MPC dynamics, settings errors."""
from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np
import pytest

from pneumaopt.cli import main as run
from pneumaopt.controllers.dvmpc1 import DVMPC1, DVMPC1Settings
from pneumaopt.controllers.dvmpc2 import DVMPC2, DVMPC2Settings
from pneumaopt.controllers.predictor import (CompiledSearch, ReferenceSearch, _horizon_fn, evaluate_plan,
                                             lookahead_samples, position_lag, searcher)
from pneumaopt.errors import ConfigError
from pneumaopt.models import get_model
from pneumaopt.params import load_plant
from pneumaopt.scenarios import get_scenario
from pneumaopt.simulation import Simulator
from pneumaopt.valves import (MODE_SETS, MODE_VALVES, VALVE_TABLE, command_rows, mode_and, mode_switches,
                              valves_to_modes)

from test_mode_controllers import _random_problems

QI = load_plant("qi2019")
P = QI.to_vector()


def test_the_seven_modes_and_their_algebra():
    # docs/design.md: v1 alone, v4 alone, v2 alone, v3 alone; no pattern fills or vents both chambers
    assert MODE_VALVES[4] == (1, 0, 0, 0) and MODE_VALVES[5] == (0, 0, 0, 1)
    assert MODE_VALVES[6] == (0, 1, 0, 0) and MODE_VALVES[7] == (0, 0, 1, 0)
    assert len(set(MODE_VALVES.values())) == 7 and MODE_SETS[3] == (1, 2, 3)
    for v in MODE_VALVES.values():
        assert not (v[0] and v[2]) and not (v[1] and v[3])
    for a, b in itertools.product(MODE_SETS[7], repeat=2):
        # the delayed openings of two modes are a mode again, and a switch counts the toggled valves
        assert tuple(VALVE_TABLE[mode_and(a, b)]) == tuple(np.minimum(VALVE_TABLE[a], VALVE_TABLE[b]))
        assert mode_switches(a, b) == sum(x != y for x, y in zip(MODE_VALVES[a], MODE_VALVES[b]))
    assert (mode_switches(1, 2), mode_switches(1, 3), mode_switches(1, 4), mode_switches(4, 6)) == (4, 2, 1, 2)
    # seven-mode patterns are written as v1..v4: they are not modes of a log's mode column
    assert valves_to_modes([[1, 0, 0, 0]]) is None and valves_to_modes([[1, 0, 0, 0]], n_modes=7).tolist() == [4]
    assert command_rows(7, 1).tolist() == [[0, 0, 1, 0]]


def test_lookahead_rests_on_the_models_integrator_chain():
    for name in ("qi2019", "lin2021"):
        assert position_lag(get_model(name)) == 2  # valves -> pressures -> velocity -> position
    assert lookahead_samples(2, 4, 1) == 3


def _brute_force(pr, n_modes):
    """Every n_modes^Nm sequence through evaluate_plan's horizon function (mapped over all of them in
    one call), not the search's code: the feasible cheapest, else the cheapest; all costs."""
    np_ = pr.n_moves * pr.n_delta
    seqs = np.array(list(itertools.product(MODE_SETS[n_modes], repeat=pr.n_moves)))
    full = np.concatenate([np.tile(np.asarray(pr.hist), (len(seqs), 1)), np.repeat(seqs, pr.n_delta, axis=1)], axis=1)
    idx = len(pr.hist) + np.arange(np_)
    U = VALVE_TABLE[full[:, idx - pr.d_open]] * VALVE_TABLE[full[:, idx - pr.d_close]]  # S × Np × 4
    X = np.array(_horizon_fn("qi2019", np_).map(len(seqs))(pr.x0, np.concatenate(list(U.transpose(0, 2, 1)), axis=1),
                                                             P, pr.ts)).reshape(4, len(seqs), np_)
    prev = np.concatenate([np.full((len(seqs), 1), pr.last_mode), seqs], axis=1)
    sw = np.array([sum(mode_switches(int(a), int(b)) for a, b in zip(r[:-1], r[1:])) for r in prev])
    return score_enumeration(pr, seqs, X, sw)


def score_enumeration(pr, seqs, X, sw):
    """Cost (30) and constraint (38) of every enumerated sequence, written out here, not the search's
    code: ``X`` the predicted states (4 × sequences × Np), ``sw`` each sequence's valve switches.
    Returns the feasible cheapest (else the cheapest) sequence, its cost and feasibility, all costs."""
    np_ = X.shape[2]
    e = (np.asarray(pr.yref[:np_]) - X[0]) * 1e3
    j = np.arange(1, np_ + 1)
    cost = (e ** 2).sum(1) + pr.lambda1 * (j * pr.ts * np.abs(e)).sum(1) + pr.lambda2 * sw / (4 * np_ * pr.ts)
    ee, eed = (pr.yref_end - X[0, :, -1]) * 1e3, (pr.vref_end - X[1, :, -1]) * 1e3
    v_end = ee * ee + pr.d * eed * eed
    feasible = (v_end < pr.v_now) | (v_end < pr.v_threshold)
    i = int(np.argmin(np.where(feasible, cost, np.inf))) if feasible.any() else int(np.argmin(cost))
    return tuple(int(v) for v in seqs[i]), float(cost[i]), bool(feasible[i]), cost


@pytest.fixture(scope="module")
def fast():
    s = searcher("qi2019")
    if not isinstance(s, CompiledSearch):
        pytest.skip("no C compiler: the compiled search is not available")
    return s


def _seven(pr, k):
    """the problem over seven modes; every other one with an incumbent hint (a random sequence)"""
    hint = tuple(int(v) for v in np.random.default_rng(k).integers(1, 8, pr.n_moves)) if k % 2 else None
    return dataclasses.replace(pr, n_modes=7, hint=hint)


def _check_exact(res, brute):
    seq, cost, feasible, costs = brute
    # same model, other summation order: equal to rounding; the sequence is the enumeration's unless
    # another one has the same cost to rounding (then either is an optimum)
    assert res.cost == pytest.approx(cost, rel=1e-9)
    assert res.feasible == feasible and res.fallback == (not feasible) and not res.stopped
    assert res.seq == seq or np.sum(np.abs(costs - cost) <= 1e-9 * cost) > 1


def _preview_of_a_step(n_moves=4, n_delta=32):
    """A state the closed loop meets before every large reference step: at rest on the current
    target, the horizon previewing a 200 mm step, so V(t_k) ~ 0 and no sequence satisfies (38)."""
    pr = _random_problems(1, seed=9, n_moves=n_moves, n_delta=n_delta)[0]
    np_ = n_moves * n_delta
    yref = np.where(np.arange(1, np_ + 1) > np_ // 3, 0.4, 0.2)
    return dataclasses.replace(pr, x0=np.array([0.2, 0.0, 2.3e5, 2.2e5]), yref=yref, v_now=0.0,
                               yref_end=0.4, vref_end=0.0)


def test_seven_mode_search_equals_enumeration_of_all_2401_sequences(fast):
    """Nm 4, Ndelta 32 (the paper's size) on a few states, and Nm 3 on more (enumerating 2401
    sequences takes ~2 s per state in CasADi's VM; bench/bench_dvmpc7.py runs 200 random states
    and the closed-loop states at the paper's size)."""
    cases = [(_seven(pr, k), False) for k, pr in enumerate(_random_problems(2, seed=2401))]
    cases.append((dataclasses.replace(_preview_of_a_step(), n_modes=7), True))
    cases += [(_seven(pr, k), None) for k, pr in enumerate(_random_problems(12, seed=343, n_moves=3, n_delta=16))]
    cases.append((dataclasses.replace(_preview_of_a_step(3, 16), n_modes=7), True))
    nodes, fallbacks = [], 0
    for pr, fallback in cases:
        res = fast.solve(pr, P)
        _check_exact(res, _brute_force(pr, 7))
        if fallback is not None:
            assert res.fallback == fallback
        if not res.fallback:
            nodes.append(res.nodes / sum(7 ** (m + 1) for m in range(pr.n_moves)))
        fallbacks += res.fallback
    assert 0 < fallbacks < len(cases)  # both branches of (38)
    assert np.median(nodes) < 0.5  # fewer predicted blocks than enumeration where (38) can hold


def test_reference_path_equals_fast_path_and_enumeration(fast):
    ref = ReferenceSearch("qi2019")
    for k, pr in enumerate(_random_problems(3, seed=77, n_moves=3, n_delta=16)):
        pr = _seven(pr, k)
        a, b = fast.solve(pr, P), ref.solve(pr, P)
        assert a.seq == b.seq and a.nodes == b.nodes and a.fallback == b.fallback
        assert a.cost == pytest.approx(b.cost, rel=1e-9)  # same algorithm, C vs CasADi VM
        _check_exact(b, _brute_force(pr, 7))


def test_pruning_off_enumerates_and_a_budget_is_flagged(fast):
    pr = dataclasses.replace(_random_problems(1, seed=5)[0], n_modes=7, prune=False)
    assert fast.solve(pr, P).nodes == 7 + 49 + 343 + 2401
    ref = ReferenceSearch("qi2019")
    hits = 0
    for k, pr in enumerate(_random_problems(8, seed=3)):
        pr = dataclasses.replace(pr, n_modes=7, budget=60)
        a = fast.solve(pr, P)
        if k < 2:
            b = ref.solve(pr, P)
            assert (a.seq, a.nodes, a.stopped) == (b.seq, b.nodes, b.stopped)
        hits += a.stopped
        exact = fast.solve(dataclasses.replace(pr, budget=0), P)
        if not a.stopped:
            assert a.seq == exact.seq
        elif exact.fallback and a.fallback and a.nodes < 2 * 60:
            # cut before any feasible leaf, fallback search complete: the exact unconstrained optimum
            assert a.seq == exact.seq
    assert hits > 0


def test_seven_mode_runs_use_single_valve_modes_and_sps_counts_toggles():
    sc = get_scenario("multistep")
    res = Simulator(QI).run_closed_loop(DVMPC2(QI, DVMPC2Settings(modes=7)), lambda t: sc.reference(t, QI), 1.2,
                                        y0=sc.initial_position(QI))
    modes = valves_to_modes(res.valves, n_modes=7)
    assert modes is not None  # every command is one of the seven modes
    assert set(np.unique(modes)) & {4, 5, 6, 7}  # and the single-valve modes are used
    # SPS: a literal count of valve toggles (closed before the start) over 4 valves and the duration
    toggles, prev = 0, [0, 0, 0, 0]
    for row in res.valves.tolist():
        toggles += sum(int(a != b) for a, b in zip(row, prev))
        prev = row
    assert res.metrics()["sps"] == pytest.approx(toggles / (4 * len(res.valves) * 1e-3), rel=1e-12)
    assert set(res.statuses) <= {"ok", "hold", "fallback"}


def test_dvmpc1_over_seven_modes_picks_the_best_constant_mode(fast):
    c = DVMPC1(QI, DVMPC1Settings(modes=7))
    assert c.n_modes == 7
    for pr in _random_problems(6, seed=8, n_moves=1, n_delta=61):
        pr = dataclasses.replace(pr, n_modes=7, lambda1=0.0, lambda2=0.0, lyapunov=False)
        costs = {m: evaluate_plan("qi2019", pr, np.full(61, m), P)[0] for m in MODE_SETS[7]}
        res = fast.solve(pr, P)
        assert res.seq[0] == min(costs, key=costs.get)
        assert res.cost == pytest.approx(min(costs.values()), rel=1e-9)


def test_seven_mode_minlp_dynamics_equal_the_prediction():
    """The MI-MPC's outer convexification over the intersections of delayed modes: at one-hot
    weights its cost is evaluate_plan's for the same sequence."""
    from pneumaopt.controllers.mimpc import _problem
    pr = dataclasses.replace(_random_problems(1, seed=12, n_moves=2, n_delta=6)[0], n_modes=7,
                             hist=np.array([1, 4, 6, 2]), lyapunov=False)
    pb = _problem("qi2019", 2, 6, pr.d_open, pr.d_close, 4, 7)
    f = ca.nlpsol("oracle", "ipopt", pb["nlp"], {"print_time": False, "ipopt.print_level": 0}).oracle()
    for seq in [(4, 6), (1, 5), (7, 7), (2, 4)]:
        cost, _ = evaluate_plan("qi2019", pr, np.repeat(seq, 6), P)
        W = np.eye(7)[np.array(seq) - 1]  # slots × modes
        hist = np.eye(7)[pr.hist - 1].T
        q = [pr.lambda1, pr.lambda2, pr.ts, pr.d, 1e9, pr.yref_end, pr.vref_end]
        pv = np.concatenate([pr.x0, hist.ravel(order="F"), pr.yref[:12], q, P])
        # slacks at their tight values: |e| and |valve toggles| evaluated from the constraint rows
        x = np.concatenate([W.ravel(), np.zeros(12), np.zeros(8)])
        g = np.array(f(x, pv)[1]).ravel()
        e = -g[2:14]   # S - e with S = 0
        dv = -g[2 + 24: 2 + 24 + 8]
        x = np.concatenate([W.ravel(), np.abs(e), np.abs(dv)])
        assert float(f(x, pv)[0]) == pytest.approx(cost, rel=1e-9)


@pytest.mark.parametrize("name", ["dvmpc2", "dvmpc1", "mimpc"])
def test_modes_other_than_3_or_7_are_rejected(name, tmp_path, capsys):
    from pneumaopt.controllers.base import controller_class
    with pytest.raises(ConfigError, match="'modes' must be 3 .* or 7"):
        controller_class(name).settings_cls.from_dict({"modes": 5})
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[controller]\nname = "{name}"\nsettings = {{ modes = 5 }}\n')
    assert run(["simulate", "--plant", "qi2019", "--controller", str(cfg), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "modes" in err and "5" in err


# ---- smc7 and mbc7 ---------------------------------------------------------------------------------
@pytest.mark.parametrize("plant", ["qi2019", "lin2021"])
def test_smc7_with_equal_thresholds_is_smc3_step_for_step(plant):
    from pneumaopt.controllers.smc3 import SMC3
    from pneumaopt.controllers.smc7 import SMC7, SMC7Settings
    params = load_plant(plant)
    sc = get_scenario("multistep" if plant == "qi2019" else "randsteps")
    ref = lambda t: sc.reference(t, params)  # noqa: E731
    eps = 5.2e-4
    sim = Simulator(params)
    a = sim.run_closed_loop(SMC3(params), ref, 1.5, y0=sc.initial_position(params))
    b = sim.run_closed_loop(SMC7(params, SMC7Settings(epsilon=eps, epsilon2=eps, epsilon3=eps)), ref, 1.5,
                            y0=sc.initial_position(params))
    assert np.array_equal(a.valves, b.valves) and np.array_equal(a.y, b.y)
    # with its default thresholds it does use the single-valve modes (so the test above can fail)
    c = sim.run_closed_loop(SMC7(params), ref, 1.5, y0=sc.initial_position(params))
    assert set(np.unique(valves_to_modes(c.valves, n_modes=7))) & {4, 5, 6, 7}


def test_smc7_threshold_table_and_order_setting():
    from pneumaopt.controllers.smc7 import SMC7, SMC7Settings
    c = SMC7(QI, SMC7Settings(epsilon=1e-3, epsilon2=2e-3, epsilon3=3e-3))
    table = {0.5e-3: 3, 1.5e-3: 5, 2.5e-3: 4, 3.5e-3: 1, -1.5e-3: 6, -2.5e-3: 7, -3.5e-3: 2}
    assert {s: c.mode(s) for s in table} == table  # weak = vent the opposing chamber, then fill
    f = SMC7(QI, SMC7Settings(epsilon=1e-3, epsilon2=2e-3, epsilon3=3e-3, fill_first=1))
    assert (f.mode(1.5e-3), f.mode(2.5e-3), f.mode(-1.5e-3), f.mode(-2.5e-3)) == (4, 5, 7, 6)
    with pytest.raises(ConfigError, match="nested"):
        SMC7Settings(epsilon=1e-3, epsilon2=0.5e-3)


def test_mbc7_follows_the_reaching_law_by_averaging_two_adjacent_modes():
    from pneumaopt.controllers.base import Measurement
    from pneumaopt.controllers.mbc7 import MBC7, MBC7Settings
    c = MBC7(QI, MBC7Settings(min_pulse=0.0, n_sub=100))
    y, pa, pb = 0.3, 3.0e5, 3.0e5
    c.reset(Measurement(0.0, y, pa, pb, 6e5, 0.3))
    out = np.asarray(c.step(Measurement(0.01, y, pa, pb, 6e5, 0.3 + 2e-3)))
    # the model's rates of s per mode, independently: xdot of the plant model at the measured state
    model = get_model("qi2019")
    s = c.settings
    v, ad, vd = 0.0, (2e-3 / 0.01) / 0.01, 2e-3 / 0.01
    jd = ad / 0.01
    sdot = {}
    for mode in MODE_SETS[7]:
        xd = np.array(model.xdot([y, v, pa, pb], VALVE_TABLE[mode], P)).ravel()
        jerk = (QI.area_a * xd[2] - QI.area_b * xd[3]) / QI.mass
        sdot[mode] = (jd - jerk) / s.omega ** 2 + 2 * s.xi * (ad - c.acceleration(y, v, pa, pb)) / s.omega + vd
    assert np.allclose([sdot[m] for m in MODE_SETS[7]], c.sdot, rtol=1e-9)
    target = -s.k * c.sigma
    rows = [valves_to_modes(r, n_modes=7) for r in (out if out.ndim == 2 else out[None])]
    used = sorted(set(rows), key=lambda m: sdot[m])
    if len(used) == 2:  # a split: the two modes bracket the target and are adjacent in rate
        lo, hi = used
        assert sdot[lo] <= target <= sdot[hi]
        assert not any(sdot[lo] < sdot[m] < sdot[hi] for m in MODE_SETS[7])
        share = rows.count(hi) / len(rows)
        assert share * sdot[hi] + (1 - share) * sdot[lo] == pytest.approx(target, abs=0.01 * abs(sdot[hi] - sdot[lo]))
    else:
        assert target >= max(sdot.values()) or target <= min(sdot.values())


def test_mbc7_min_pulse_rule_keeps_a_small_demand_alive():
    from pneumaopt.controllers.mbc7 import MBC7
    c = MBC7(QI)  # 10 ms in 10 parts; min pulse tau_open - tau_close = 3 ms
    assert [c._split(w) for w in (0.0, 1.0, 1.6, 3.0, 8.4, 9.4, 10.0)] == [0, 0, 3, 3, 7, 10, 10]
