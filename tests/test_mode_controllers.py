"""SMC3, DVMPC1 and DVMPC2: the search is exact, the fast path equals the reference path, and the
controllers' settings and commands behave."""
from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np
import pytest

from pneumaopt.controllers.base import Measurement, controller_class
from pneumaopt.controllers.dvmpc2 import DVMPC2, DVMPC2Settings
from pneumaopt.valves import VALVE_TABLE as _VALVES
from pneumaopt.controllers.predictor import (CompiledSearch, ReferenceSearch, SearchProblem,
                                             build_pred_step, evaluate_plan, evaluate_plans, searcher)
from pneumaopt.errors import ConfigError
from pneumaopt.metrics import sps_from_modes
from pneumaopt.models import get_model
from pneumaopt.params import load_plant
from pneumaopt.scenarios import get_scenario
from pneumaopt.simulation import Simulator

QI = load_plant("qi2019")
S = DVMPC2Settings()
N_STATES = 200


def _random_problems(n, seed=2019, n_moves=S.n_moves, n_delta=S.n_delta):
    """Random bench states, histories and references (some far from any feasible sequence)."""
    rng = np.random.default_rng(seed)
    out = []
    np_ = n_moves * n_delta
    for _ in range(n):
        y = rng.uniform(0.05, 0.55)
        x0 = np.array([y, rng.uniform(-1.5, 1.5), rng.uniform(1.1e5, 5.8e5), rng.uniform(1.1e5, 5.8e5)])
        target = np.clip(y + rng.choice([0.0, rng.uniform(-0.2, 0.2), rng.uniform(-0.003, 0.003)]), 0.01, 0.59)
        ramp = rng.uniform(-0.2, 0.2) if rng.random() < 0.3 else 0.0
        yref = np.clip(target + ramp * 1e-3 * np.arange(1, np_ + 1), 0.0, 0.6)
        hist = rng.integers(1, 4, size=4)
        e0, ed0 = (target - y) * 1e3, (ramp - x0[1]) * 1e3
        out.append(SearchProblem(n_moves, n_delta, 4, 1, 1e-3, S.lambda1, S.lambda2, S.d, S.v_threshold, True,
                                 True, x0, hist, yref, e0 * e0 + S.d * ed0 * ed0, float(yref[-1]), ramp))
    return out


def _brute_force(pr: SearchProblem, p):
    """Enumerate all 3^Nm sequences, each evaluated on its whole predicted horizon by
    :func:`evaluate_plan` (not the search's code): feasible first, then the cheapest."""
    seqs = list(itertools.product((1, 2, 3), repeat=pr.n_moves))
    plans = [np.repeat(seq, pr.n_delta) for seq in seqs]
    rows = [((not feasible, cost), seq, cost, feasible)
            for seq, (cost, feasible) in zip(seqs, evaluate_plans("qi2019", pr, plans, p))]
    return min(rows)[1:]


@pytest.fixture(scope="module")
def problems():
    return _random_problems(N_STATES)


@pytest.fixture(scope="module")
def fast():
    s = searcher("qi2019")
    if not isinstance(s, CompiledSearch):
        pytest.skip("no C compiler: the compiled search is not available")
    return s


def test_sorted_dfs_equals_brute_force_enumeration(problems, fast):
    p = QI.to_vector()
    nodes, fallbacks = [], 0
    for pr in problems:
        res = fast.solve(pr, p)
        seq, cost, feasible = _brute_force(pr, p)
        # same model, different summation order: equal to rounding
        assert res.cost == pytest.approx(cost, rel=1e-9)
        assert res.seq == seq
        assert res.feasible == feasible and res.fallback == (not feasible)
        nodes.append(res.nodes)
        fallbacks += res.fallback
    full = 3 + 9 + 27 + 81
    assert max(nodes) <= full and np.mean(nodes) < full  # pruning visits fewer nodes than enumeration
    assert 0 < fallbacks < len(problems)                  # both branches of (38) are exercised
    print(f"\nSDFS nodes visited over {len(problems)} states: mean {np.mean(nodes):.1f}, "
          f"median {np.median(nodes):.0f}, max {max(nodes)} of {full}; fallbacks {fallbacks}")


def test_plans_evaluated_together_equal_each_evaluated_alone(problems):
    """The enumeration's batch (one mapped horizon call) gives each plan's cost and (38) to the bit."""
    p = QI.to_vector()
    for pr in problems[:3]:
        plans = [np.repeat(seq, pr.n_delta) for seq in itertools.product((1, 2, 3), repeat=pr.n_moves)]
        assert evaluate_plans("qi2019", pr, plans, p) == [evaluate_plan("qi2019", pr, plan, p) for plan in plans]


def test_fast_path_equals_reference_path(problems, fast):
    ref = ReferenceSearch("qi2019")
    p = QI.to_vector()
    for pr in problems:
        a, b = fast.solve(pr, p), ref.solve(pr, p)
        assert a.seq == b.seq and a.nodes == b.nodes and a.fallback == b.fallback
        assert a.cost == pytest.approx(b.cost, rel=1e-9)  # same algorithm, C vs CasADi VM


def test_pruning_off_is_exhaustive(fast):
    pr = dataclasses.replace(_random_problems(1, seed=5)[0], prune=False)
    assert fast.solve(pr, QI.to_vector()).nodes == 3 + 9 + 27 + 81


def test_dvmpc1_picks_the_best_of_three_constant_modes(fast):
    step = build_pred_step(get_model("qi2019"))
    n = 61
    X, U, P, T = ca.MX.sym("x", 4), ca.MX.sym("U", 4, n), ca.MX.sym("p", QI.to_vector().size), ca.MX.sym("ts")
    horizon = ca.Function("h", [X, U, P, T], [step.mapaccum(n)(X, U, ca.repmat(P, 1, n), ca.repmat(T, 1, n))])
    for pr in _random_problems(30, seed=7, n_moves=1, n_delta=n):
        pr = dataclasses.replace(pr, lambda1=0.0, lambda2=0.0, lyapunov=False)
        res = fast.solve(pr, QI.to_vector())
        costs = {}
        for mode in (1, 2, 3):
            plan = np.concatenate([pr.hist, np.full(n, mode)])
            idx = 4 + np.arange(n)
            Uv = _VALVES[plan[idx - 4]] * _VALVES[plan[idx - 1]]
            Xs = np.array(horizon(pr.x0, Uv.T, QI.to_vector(), 1e-3))
            costs[mode] = np.sum(((pr.yref - Xs[0]) * 1e3) ** 2)
        assert res.seq[0] == min(costs, key=costs.get)
        assert res.cost == pytest.approx(min(costs.values()), rel=1e-9)


def test_prediction_step_is_euler_on_the_plant_model():
    model = get_model("qi2019")
    step = build_pred_step(model)
    x, u = np.array([0.3, 0.2, 3.1e5, 2.2e5]), np.array([1, 0, 0, 1])
    expected = x + 1e-3 * np.array(model.xdot(x, u, QI.to_vector())).ravel()
    assert np.allclose(np.array(step(x, u, QI.to_vector(), 1e-3)).ravel(), expected, rtol=1e-12)
    # a velocity that would change sign within the step ends the step at rest
    x = np.array([0.3, 0.01, 2.0e5, 2.0e5])
    assert float(step(x, [0, 0, 0, 0], QI.to_vector(), 1e-3)[1]) == 0.0


def test_controller_commands_and_sps_follow_eqs_39_40():
    sc = get_scenario("multistep")
    res = Simulator(QI).run_closed_loop(DVMPC2(QI), lambda t: sc.reference(t, QI), 2.0, y0=sc.initial_position(QI))
    modes = np.where(res.valves[:, 0] == 1, 1, np.where(res.valves[:, 1] == 1, 2, 3))
    assert np.array_equal(res.valves, _VALVES[modes].astype(res.valves.dtype))  # only the three modes
    assert res.metrics()["sps"] == pytest.approx(sps_from_modes(modes, 1e-3), rel=1e-12)
    # the zero-order hold: every commanded mode lasts at least max(tau_open, tau_close) = 4 samples
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], modes, [0]])) != 0))
    assert runs[:-1].min() >= 4
    assert set(res.statuses) <= {"ok", "hold", "fallback"}


def test_fast_and_reference_controllers_give_the_same_run():
    sc = get_scenario("multistep")
    ref = lambda t: sc.reference(t, QI)  # noqa: E731
    sim = Simulator(QI)
    a = sim.run_closed_loop(DVMPC2(QI, native=True), ref, 0.3, y0=0.2)
    b = sim.run_closed_loop(DVMPC2(QI, native=False), ref, 0.3, y0=0.2)
    assert np.array_equal(a.valves, b.valves)


def test_smc3_surface_and_modes():
    c = controller_class("smc3")(QI)

    def first_step(y_ref):
        # at rest at 0.3 m with balanced pressures (a = 0: eq. 19 holds the piston), constant reference
        c.reset(Measurement(0.0, 0.3, 2e5, 2e5, 6e5, y_ref))
        return c.step(Measurement(1e-3, 0.3, 2e5, 2e5, 6e5, y_ref))

    assert first_step(0.3) == 3 and c.sigma == 0.0
    assert first_step(0.3 + 1e-3) == 1          # s = e beyond the dead band: extend
    assert c.sigma == pytest.approx(1e-3, rel=1e-9)
    assert first_step(0.3 - 1e-3) == 2
    assert first_step(0.3 + 4e-4) == 3          # inside the dead band (0.52 mm)
    # a reference that jumps contributes its rates: s = e + 2ξ·ė/ω + ë/ω²
    c.reset(Measurement(0.0, 0.3, 2e5, 2e5, 6e5, 0.3))
    c.step(Measurement(1e-3, 0.3, 2e5, 2e5, 6e5, 0.301))
    s = c.settings
    assert c.sigma == pytest.approx(1e-3 + 2 * s.xi * 1.0 / s.omega + 1000.0 / s.omega ** 2, rel=1e-9)
    # acceleration estimate: the force balance with eq. 19 friction at the estimated velocity
    a = c.acceleration(0.3, 0.2, 3e5, 2e5)
    ff = 81 + (54 - 81) * np.exp(-(0.2 / 0.37) ** 2) + 7.9 * 0.2
    assert a == pytest.approx(((3e5 - 2e5) * 4.91e-4 - ff) / 2.14, rel=1e-12)


@pytest.mark.parametrize("name, values, match", [
    ("dvmpc2", {"n_delta": 0}, "'n_delta'.*>= 1"),
    ("dvmpc2", {"n_moves": -2}, "'n_moves'.*>= 1"),
    ("dvmpc2", {"n_moves": 11}, "'n_moves'.*<= 10"),
    ("dvmpc2", {"n_moves": 2.5}, "whole number"),
    ("dvmpc2", {"lamda1": 0.1}, "unknown setting 'lamda1'.*Did you mean 'lambda1'"),
    ("dvmpc2", {"n_delta": 2000}, "exceeds the search's limit"),
    ("dvmpc1", {"n_p": -61}, "'n_p'.*>= 1"),
    ("dvmpc1", {"np": 61}, "unknown setting 'np'.*'n_p'"),
    ("smc3", {"omega": 0.0}, "'omega'.*> 0"),
    ("smc3", {"epsilon": float("nan")}, "finite"),
    ("smc3", {"xi": "high"}, "must be a number"),
])
def test_bad_settings_give_clear_errors(name, values, match):
    cls = controller_class(name)
    with pytest.raises(ConfigError, match=match):
        cls.settings_cls.from_dict(values)


@pytest.mark.parametrize("prev", [1, 2, 3])
def test_equal_costs_keep_the_previous_mode(prev, fast):
    """With a horizon shorter than the opening delay no candidate can open a valve: all three
    costs are equal and the search keeps the mode already applied instead of switching."""
    base = _random_problems(1, seed=11, n_moves=1, n_delta=3)[0]
    pr = dataclasses.replace(base, hist=np.array([3, 3, 3, prev]), lambda1=0.0, lambda2=0.0, lyapunov=False)
    for search in (fast, ReferenceSearch("qi2019")):
        res = search.solve(pr, QI.to_vector())
        assert res.seq == (prev,)
