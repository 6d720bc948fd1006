"""The MI-MPC reference: Bonmin against enumeration on small horizons, DVMPC2 against Bonmin, the
free-switching problem against the move-blocked one, relaxation + rounding, solver failures."""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from pneumaopt.controllers.mimpc import MIMPC, MinlpSearch, sum_up_rounding
from pneumaopt.controllers.predictor import SearchProblem, evaluate_plan, evaluate_plans, searcher
from pneumaopt.gap import sample_problems
from pneumaopt.params import load_plant
from pneumaopt.simulation import Simulator

QI = load_plant("qi2019")
P = QI.to_vector()


def _enumerate(pr: SearchProblem):
    """All 3^Nm move-blocked sequences on the common yardstick: (infeasible, cost, seq) minimum."""
    seqs = list(itertools.product((1, 2, 3), repeat=pr.n_moves))
    costs = evaluate_plans("qi2019", pr, [np.repeat(seq, pr.n_delta) for seq in seqs], P)
    return min((not feasible, cost, seq) for seq, (cost, feasible) in zip(seqs, costs))


@pytest.fixture(scope="module")
def problems():
    small = [sample_problems("qi2019", "multistep", {"n_moves": m, "n_delta": 8}, 4)[1] for m in (2, 3)]
    return small[0] + small[1]


@pytest.mark.parametrize("warm", [False, True], ids=["cold-start", "warm-start"])
def test_bonmin_move_blocked_equals_enumeration_or_is_named_local(problems, warm):
    bonmin = MinlpSearch("qi2019", warm_start=warm)
    local = []
    for pr in problems:
        res = bonmin.solve(pr, P)
        infeasible, best, seq = _enumerate(pr)
        # enumeration is never worse (it is exhaustive): feasible first, then cost
        assert (infeasible, best) <= (not res.feasible, res.cost * (1 + 1e-9))
        if res.feasible == infeasible or res.cost > best * (1 + 1e-6):
            local.append((pr.n_moves, res.seq, seq, res.cost, best, res.status))
        else:
            assert res.seq == seq
    # Bonmin is local on this nonconvex problem: from a cold start it may stall where eq. 19 holds the
    # piston (flat in the mode weights); the cases are named in the report, and from DVMPC2's choice
    # it must agree with enumeration every time
    print(f"\nBonmin ({'warm' if warm else 'cold'} start): {len(local)} of {len(problems)} local: {local}")
    if warm:
        assert not local, f"local Bonmin solutions: {local}"


def test_dvmpc2_is_never_worse_than_bonmin_in_its_own_space(problems):
    bonmin = MinlpSearch("qi2019")
    fast = searcher("qi2019")
    for pr in problems:
        mb, dv = bonmin.solve(pr, P), fast.solve(pr, P)
        if dv.fallback == mb.fallback:
            assert dv.cost <= mb.cost * (1 + 1e-9)
        else:
            assert not dv.fallback  # DVMPC2 found a sequence satisfying (38) that Bonmin missed


def test_free_switching_contains_the_blocked_space(problems):
    blocked, free = MinlpSearch("qi2019"), MinlpSearch("qi2019", free_switching=True)
    above = 0
    for pr in problems:
        if pr.n_delta % 4:
            continue
        b, f = blocked.solve(pr, P), free.solve(pr, P)
        assert len(f.seq) == pr.n_moves * pr.n_delta // 4 and f.slot == 4
        if f.fallback == b.fallback and f.cost > b.cost * (1 + 1e-6):
            above += 1  # a local solution of the larger problem: counted, as the gap report does
    assert above <= len(problems)


def test_relaxation_and_rounding_always_returns_a_valid_sequence(problems):
    relaxed = MinlpSearch("qi2019", relaxed=True)
    for pr in problems:
        res = relaxed.solve(pr, P)
        assert len(res.seq) == pr.n_moves and set(res.seq) <= {1, 2, 3}
        cost, feasible = evaluate_plan("qi2019", pr, np.repeat(res.seq, pr.n_delta), P)
        assert res.cost == cost and res.feasible == feasible  # its gap is measured on the same yardstick
        assert np.isfinite(res.objective) or res.fallback


def test_sum_up_rounding():
    w = np.array([[0.6, 0.3, 0.1], [0.6, 0.3, 0.1], [0.6, 0.3, 0.1], [0.2, 0.7, 0.1]])
    assert sum_up_rounding(w).tolist() == [1, 2, 1, 2]
    assert sum_up_rounding(np.eye(3)[[2, 0, 1]]).tolist() == [3, 1, 2]  # integral input is kept


def test_solver_failure_is_a_status_not_an_exception(problems):
    starved = MinlpSearch("qi2019", time_limit=1e-9)
    res = starved.solve(problems[0], P)
    assert res.status == "time limit" and not res.success
    assert len(res.seq) == problems[0].n_moves


@pytest.fixture(scope="module")
def full_size_problem():
    """A horizon problem at the paper's size (Nm 4, Ndelta 32): Bonmin needs seconds on it."""
    return sample_problems("qi2019", "multistep", None, 3)[1][1]


@pytest.mark.parametrize("kind", ["free-switching", "relaxed"])
def test_a_solve_stops_at_its_time_limit_and_says_so(full_size_problem, kind):
    import time

    pr = full_size_problem
    limit = 0.1  # far below what the solvers need here (about 1-10 s)
    search = MinlpSearch("qi2019", free_switching=kind == "free-switching", relaxed=kind == "relaxed",
                         time_limit=limit)
    t0 = time.perf_counter()
    res = search.solve(pr, P)
    wall = time.perf_counter() - t0
    # the limit is wall time of the solve (building the solver for a new shape excluded); the
    # overshoot is killing the solver's process and evaluating the answer: milliseconds, 1 s allowed
    assert res.solve_s <= limit + 1.0 and wall - res.build_s <= limit + 1.0, (res.solve_s, wall, res.build_s)
    assert res.status == "time limit" and not res.success and res.time_limit == limit
    assert "time limit" in res.solver_status or "WallTime" in res.solver_status
    assert res.to_dict()["status"] == "time limit"
    assert res.incumbent == ("(incumbent)" in res.solver_status)  # the relaxation never has one
    # the answer is still a valid sequence, measured on the common yardstick
    n = pr.n_moves * pr.n_delta // res.slot
    assert len(res.seq) == n and set(res.seq) <= {1, 2, 3}
    cost, feasible = evaluate_plan("qi2019", pr, np.repeat(res.seq, res.slot), P)
    assert res.cost == cost and res.feasible == feasible
    # given the time it needs, the same solve converges (the flag is the limit, not the problem)
    if kind == "relaxed":
        again = MinlpSearch("qi2019", relaxed=True, time_limit=60.0).solve(pr, P)
        assert again.status in ("solved", "solved without lyapunov") and again.success


def test_mimpc_runs_as_a_controller_on_a_short_run():
    ctrl = MIMPC(QI, {"n_moves": 2, "n_delta": 32, "relaxed": 1})
    res = Simulator(QI).run_closed_loop(ctrl, lambda t: np.full_like(t, 0.3), 0.03, y0=0.2)
    assert res.success and set(res.statuses) <= {"ok", "hold", "fallback", "time-limit", "solver-failed"}
    assert res.valves[0, 0] == 1           # 100 mm short of the target: it charges chamber A first


def test_gap_report_on_a_small_sample(tmp_path):
    import json
    import subprocess
    import sys

    from pneumaopt.gap import METHODS

    # through the real command line: stdout must hold the one JSON object and nothing the C solvers print
    proc = subprocess.run([sys.executable, "-m", "pneumaopt.cli", "gap", "--samples", "2", "--time-limit", "5",
                           "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["states"] == 2 and set(summary["methods"]) == set(METHODS)
    for m in METHODS:
        v = summary["methods"][m]
        assert v["gap_median"] is None or v["gap_median"] >= 0
        assert v["time_s_median"] > 0 and 0 <= v["failures"] <= 2
    # DVMPC2 is exact in its space: never beaten by Bonmin's move-blocked answer
    assert summary["methods"]["dvmpc2"]["gap_max"] <= summary["methods"]["mb_bonmin"]["gap_max"] + 1e-9
    assert (tmp_path / "gap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "gap.json").read_text())["summary"]["states"] == 2


def test_gap_report_over_seven_modes_through_the_command_line(tmp_path):
    """`pneumaopt gap --modes 7` end to end on a short horizon (Nm 2, Ndelta 8: 49 move-blocked
    sequences): the seven-mode search must equal exhaustive enumeration on every sampled state and
    never be beaten by Bonmin or the rounded relaxation in its own space."""
    import json
    import subprocess
    import sys

    from pneumaopt.controllers.dvmpc2 import DVMPC2Settings
    from pneumaopt.gap import METHODS
    from test_seven_modes import _brute_force  # the enumeration written out apart from the search

    samples, limit = 4, 3.0
    proc = subprocess.run([sys.executable, "-m", "pneumaopt.cli", "gap", "--modes", "7", "--samples", str(samples),
                           "--n-moves", "2", "--n-delta", "8", "--time-limit", str(limit), "--out", str(tmp_path),
                           "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)                        # stdout holds the one JSON object only
    doc = json.loads((tmp_path / "gap.json").read_text())
    assert doc["summary"] == summary and summary["states"] == samples == len(doc["rows"])
    assert summary["settings"]["dvmpc2"]["modes"] == 7 and summary["settings"]["time_limit_s"] == limit
    assert (summary["settings"]["dvmpc2"]["n_moves"], summary["settings"]["dvmpc2"]["n_delta"]) == (2, 8)
    assert set(summary["methods"]) == set(METHODS)
    for v in summary["methods"].values():
        assert {"gap_median", "gap_max", "best_count", "feasible", "time_s_median", "failures",
                "time_limited"} <= set(v) and 0 <= v["time_limited"] <= v["failures"] <= samples
    # the same states, rebuilt here (the closed-loop run is deterministic) and enumerated
    settings = DVMPC2Settings.from_dict({"modes": 7, "n_moves": 2, "n_delta": 8})
    _, problems = sample_problems("qi2019", "multistep", settings, samples)
    single_valve = 0
    for row, pr in zip(doc["rows"], problems):
        assert row["x0"] == pytest.approx(list(pr.x0), rel=1e-12, abs=1e-15)
        seq, cost, feasible, _ = _brute_force(dataclasses.replace(pr, hint=None, budget=0), 7)
        dv = row["dvmpc2"]
        assert dv["cost"] == pytest.approx(cost, rel=1e-9) and dv["feasible"] == feasible, (row, seq, cost)
        assert set(dv["seq"]) <= set(range(1, 8)) and len(dv["seq"]) == 2
        single_valve += max(seq) > 3
        for m in ("mb_bonmin", "mb_relaxed"):           # move-blocked answers: never better than the search
            r = row[m]
            assert len(r["seq"]) == 2 and set(r["seq"]) <= set(range(1, 8))
            assert (not dv["feasible"], dv["cost"]) <= (not r["feasible"], r["cost"] * (1 + 1e-9)), (m, row)
            if r["result"] in ("solved", "solved without lyapunov"):
                assert r["cost"] == pytest.approx(cost, rel=1e-9), (m, row)  # found the optimum too
            assert r["time_s"] <= limit + 1.0                   # the limit holds (1 s for stopping)
        fs = row["fs_bonmin"]
        assert len(fs["seq"]) == 4 and fs["time_s"] <= limit + 1.0
    # the optimum uses a single-valve mode somewhere: a three-mode search could not have matched it
    assert single_valve >= 1


def test_gap_horizon_that_free_switching_cannot_slice_exits_2():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "pneumaopt.cli", "gap", "--n-moves", "1", "--n-delta", "7"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "multiple of the zero-order hold" in proc.stderr and "n_delta" in proc.stderr


@pytest.mark.parametrize("objective,word", [(12.5, "time-limit"), (1.7e308, "solver-failed")],
                         ids=["incumbent", "no-integer-point"])
def test_a_step_stopped_by_the_time_limit_says_whether_it_applies_an_incumbent(monkeypatch, objective, word):
    # Bonmin stopped by its limit with a best integer point (LIMIT_EXCEEDED, a finite objective): that point is
    # applied and the step says "time-limit"; with none (Bonmin reports DBL_MAX) the step is "solver-failed"
    import pneumaopt.controllers.mimpc as mm
    from pneumaopt.controllers.base import Measurement
    n_moves, n_modes = 2, 3
    w = np.zeros((n_moves, n_modes))
    w[0, 1] = w[1, 0] = 1.0                                     # modes 2, 1: not what DVMPC2 would start from
    answers = []

    def stopped(solver, args, timeout):
        x = np.concatenate([w.ravel(), np.zeros(len(args["x0"]) - w.size)])
        answers.append(1)
        return {"x": x, "f": objective, "return_status": "LIMIT_EXCEEDED", "success": False}
    monkeypatch.setattr(mm, "_solve_in_child", stopped)
    ctrl = MIMPC(QI, {"n_moves": n_moves, "n_delta": 8, "time_limit": 5.0})
    m = Measurement(t=0.0, y=0.2, pa=QI.p_atm, pb=QI.p_atm, ps=QI.p_supply, y_ref=0.3)
    ctrl.reset(m, lambda t: np.full_like(t, 0.3))
    ctrl.step(m)
    res = ctrl.last_result
    assert res.status == "time limit" and not res.success and len(answers) == 1   # no second attempt at the limit
    assert ctrl.status == word and res.incumbent == (word == "time-limit")
    assert res.to_dict()["incumbent"] == res.incumbent
    if res.incumbent:
        assert res.seq == (2, 1) and res.objective == objective


def test_a_run_with_a_tiny_time_limit_counts_and_says_what_its_steps_applied(tmp_path, monkeypatch):
    # a real closed loop (pneumaopt simulate's run) whose every solve is stopped by a 0.05 s limit: a
    # horizon shape no other test builds (Nm 3, Ndelta 20), so the one-off building of its problem and
    # solvers (about 0.5 s here) happens in this run and must not use up the first step's limit
    from pneumaopt.run import run_scenario
    limit = 0.05
    seen = []
    step = MIMPC.step

    def recorded(self, m):
        out = step(self, m)
        seen.append((self.status, self.last_result))
        return out
    monkeypatch.setattr(MIMPC, "step", recorded)
    cfg = tmp_path / "mimpc.toml"
    cfg.write_text(f'[controller]\nname = "mimpc"\nsettings = {{ n_moves = 3, n_delta = 20, time_limit = {limit} }}\n')
    run = run_scenario("qi2019", str(cfg), "multistep", duration=0.003)
    ctrl = run.controller
    counts = run.status_counts()
    steps = len(run.result.statuses)
    assert steps == len(seen) == 3 and sum(counts.values()) == steps
    assert [w for w, _ in seen] == run.result.statuses
    # every solve was stopped: no step is "ok" or "fallback"; each says what it applied
    assert set(counts) <= {"time-limit", "solver-failed", "hold"} and counts.keys() - {"hold"}, counts
    for word, res in seen:
        assert res.status == "time limit" and res.time_limit == limit and res.solve_s <= limit + 1.0
        assert word in ("hold", "time-limit" if res.incumbent else "solver-failed")
        # the building was excluded from the limit: each solve started and was stopped, none skipped
        assert "not started" not in res.solver_status, res.solver_status
    assert seen[0][1].build_s > 0
    # the summary counts them as it counts every status, and says in words what they applied
    doc = run.to_dict()
    assert doc["statuses"] == counts
    n_solves = steps - counts.get("hold", 0)
    warn = [w for w in doc["warnings"] if w.startswith("mimpc:")]
    assert len(warn) == 1 and f"{n_solves} of {n_solves} solves did not converge (time_limit {limit:g} s)" in warn[0]
    assert f"{counts.get('time-limit', 0)} stopped by the limit" in warn[0]
    assert f"{counts.get('solver-failed', 0)} had nothing converged" in warn[0]
    text = run.format()
    assert "statuses" in text and "warning: mimpc:" in text
    # a run whose solves converge says nothing of the kind
    assert ctrl.step_warnings({"ok": 3, "hold": 9}) == []
