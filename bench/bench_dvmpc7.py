"""Benchmark of the seven-mode DVMPC2 search (not a test): exactness against enumeration and step times.

1. Exactness at the paper's size (Nm 4, Ndelta 32, 2401 sequences): the search's answer against an
   enumeration of every sequence through the predictor's horizon function (CasADi, compiled here so
   that 2401 horizons take milliseconds; not the search's code), on ``--states`` random states and on
   states sampled from the closed-loop multistep runs at the three masses.  Counts: equal sequence,
   equal cost (rel. 1e-9) with another sequence of the same cost, mismatches.
2. Step times of ``DVMPC2.step`` [µs] over the whole multistep run (4000 calls, hold steps included)
   at the masses 2.14, 3.36 and 0.95 kg (the controller keeps the nominal model), for: three modes;
   seven modes (the exact search); the same with the reachable-set boxes alone (no coupled bound);
   seven modes with a node budget (flagged safety net); the plain
   sorted DFS over seven modes (children predicted whole, no bound, no incumbent).  Median, p99, max,
   the steps above 1 ms, the predicted blocks per search (median, p99, max; the searches above 300
   blocks; median and max of the fallback searches) and the steps per status.  For the variants
   without a budget also the search's own time on the recorded problems, the least of three solves
   of each (what is left when the preemptions of a shared machine are removed), in wall and in the
   thread's CPU time.

    nice -n 10 python bench/bench_dvmpc7.py [--states 200] [--budget 200]

Writes bench/results_dvmpc7.json with the machine and its load average (the machine is shared: the
maximum is the least repeatable figure).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bench_controllers import machine  # noqa: E402
from pneumaopt.controllers.dvmpc2 import DVMPC2, DVMPC2Settings  # noqa: E402
from pneumaopt.controllers.predictor import _horizon_fn, searcher  # noqa: E402
from pneumaopt.native import compile_functions  # noqa: E402
from pneumaopt.params import load_plant  # noqa: E402
from pneumaopt.scenarios import get_scenario  # noqa: E402
from pneumaopt.simulation import Simulator  # noqa: E402
from pneumaopt.valves import MODE_SETS, VALVE_TABLE, mode_switches  # noqa: E402
from test_seven_modes import score_enumeration  # noqa: E402

QI = load_plant("qi2019")
P = QI.to_vector()
MASSES = (2.14, 3.36, 0.95)


class Enumeration:
    """Every 7^Nm sequence, evaluated as evaluate_plan does, in one compiled mapped horizon call."""

    def __init__(self, n_moves=4, n_delta=32):
        self.seqs = np.array(list(itertools.product(MODE_SETS[7], repeat=n_moves)))
        self.n_delta, self.np_ = n_delta, n_moves * n_delta
        (self.f,) = compile_functions([_horizon_fn("qi2019", self.np_).map(len(self.seqs))], "bench_enum7")
        prev = self.seqs
        self.sw_inner = np.array([sum(mode_switches(int(a), int(b)) for a, b in zip(r[:-1], r[1:])) for r in prev])

    def solve(self, pr):
        seqs, np_ = self.seqs, self.np_
        full = np.concatenate([np.tile(np.asarray(pr.hist), (len(seqs), 1)), np.repeat(seqs, self.n_delta, axis=1)], 1)
        idx = len(pr.hist) + np.arange(np_)
        U = VALVE_TABLE[full[:, idx - pr.d_open]] * VALVE_TABLE[full[:, idx - pr.d_close]]
        n = len(seqs)
        X = np.asarray(self.f(np.tile(np.asarray(pr.x0)[:, None], (1, n)), np.concatenate(list(U.transpose(0, 2, 1)), 1),
                              np.tile(P[:, None], (1, n)), np.full((1, n), pr.ts))[0])
        X = X.reshape(4, len(seqs), np_)
        sw = self.sw_inner + np.array([mode_switches(pr.last_mode, int(s0)) for s0 in seqs[:, 0]])
        return score_enumeration(pr, seqs, X, sw)


def exactness(problems, enum, fast):
    counts = collections.Counter()
    for pr in problems:
        res = fast.solve(pr, P)
        seq, cost, feasible, costs = enum.solve(pr)
        same_cost = abs(res.cost - cost) <= 1e-9 * abs(cost) and res.feasible == feasible
        if res.seq == seq and same_cost:
            counts["equal"] += 1
        elif same_cost and np.sum(np.abs(costs - cost) <= 1e-9 * abs(cost)) > 1:
            counts["tie"] += 1
        else:
            counts["mismatch"] += 1
        counts["fallback"] += res.fallback
    return dict(counts)


class Pieces:
    """The same search with ``pieces`` pieces of the coupled bound (0: the reachable-set boxes alone)."""

    compiled = True

    def __init__(self, inner, pieces):
        self.inner, self.pieces = inner, pieces

    def solve(self, pr, p):
        saved, self.inner.pieces = self.inner.pieces, self.pieces
        try:
            return self.inner.solve(pr, p)
        finally:
            self.inner.pieces = saved


class Plain:
    """The plain sorted DFS: the same C search with prune = 2 and no incumbent."""

    compiled = True

    def __init__(self, inner):
        self.inner = inner

    def solve(self, pr, p):
        return self.inner.solve(dataclasses.replace(pr, prune=2, hint=None), p)


def closed_loop(mass, settings, plain=False, pieces=None):
    params = QI.replace(mass=mass)
    sc = get_scenario("multistep")
    ctrl = DVMPC2(QI, settings)
    nodes, problems, fallback_nodes = [], [], []
    inner = Plain(ctrl._search) if plain else ctrl._search if pieces is None else Pieces(ctrl._search, pieces)

    class Recorder:
        compiled = True

        def solve(self, pr, p):
            r = inner.solve(pr, p)
            nodes.append(r.nodes)
            if r.fallback:
                fallback_nodes.append(r.nodes)
            problems.append(pr)
            return r

    ctrl._search = Recorder()
    res = Simulator(params).run_closed_loop(ctrl, lambda t: sc.reference(t, params), sc.duration,
                                            y0=sc.initial_position(params))
    us = res.compute_s * 1e6
    m = res.metrics()
    return {"mass_kg": mass, "calls": int(us.size), "step_us_median": float(np.median(us)),
            "step_us_p99": float(np.percentile(us, 99)), "step_us_max": float(us.max()),
            "steps_over_1ms": int(np.sum(us > 1000.0)),
            "nodes_median": float(np.median(nodes)), "nodes_p99": float(np.percentile(nodes, 99)),
            "nodes_max": int(max(nodes)), "searches_over_300_nodes": int(np.sum(np.array(nodes) > 300)),
            "fallback_nodes_median_max": [float(np.median(fallback_nodes)), int(max(fallback_nodes))]
            if fallback_nodes else None,
            "statuses": dict(collections.Counter(res.statuses)),
            "metrics": {k: float(m[k]) for k in ("itae", "rmse", "os", "sps")}}, problems


def ctrl_search(settings, pieces=None):
    search = DVMPC2(QI, settings)._search
    return search if pieces is None else Pieces(search, pieces)


def replay(search, problems, repeats=3):
    """The search's own time on the recorded problems of a run, the least of ``repeats`` solves of each:
    the preemptions of a shared machine removed (they are what the step maxima mostly measure).  Also
    the thread's CPU time (``cpu``, least of the same solves), which a preemption does not count."""
    us, cpu = [], []
    for pr in problems:
        best = best_cpu = np.inf
        for _ in range(repeats):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            search.solve(pr, P)
            t1 = time.perf_counter()
            best, best_cpu = min(best, t1 - t0), min(best_cpu, time.thread_time() - c0)
        us.append(best * 1e6)
        cpu.append(best_cpu * 1e6)
    us, cpu = np.array(us), np.array(cpu)
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "over_1ms": int(np.sum(us > 1000.0)), "over_600us": int(np.sum(us > 600.0)), "searches": int(us.size),
            "cpu": {"median": float(np.median(cpu)), "p99": float(np.percentile(cpu, 99)), "max": float(cpu.max()),
                    "over_1ms": int(np.sum(cpu > 1000.0))}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--closed-loop-states", type=int, default=100, help="closed-loop states checked per mass")
    ap.add_argument("--budget", type=int, default=200, help="node budget of the safety-net variant")
    args = ap.parse_args()
    info = machine()
    info["loadavg"] = os.getloadavg()
    print(f"machine: {info['cpu']} ({info['cores']} cores), load {info['loadavg']}")
    fast = searcher("qi2019")
    from test_mode_controllers import _random_problems
    enum = Enumeration()
    out = {"machine": info, "exactness": {}, "timing": []}

    rand = [dataclasses.replace(pr, n_modes=7, hint=None if k % 2 else tuple(int(v) for v in
                                np.random.default_rng(k).integers(1, 8, 4)))
            for k, pr in enumerate(_random_problems(args.states, seed=2401))]
    t0 = time.perf_counter()
    out["exactness"]["random"] = exactness(rand, enum, fast)
    print(f"exactness, {args.states} random states: {out['exactness']['random']} ({time.perf_counter() - t0:.0f} s)")

    variants = [("dvmpc2, 3 modes", DVMPC2Settings(), False, None),
                ("dvmpc2, 7 modes (exact)", DVMPC2Settings(modes=7), False, None),
                ("dvmpc2, 7 modes, boxes alone (no coupled bound)", DVMPC2Settings(modes=7), False, 0),
                (f"dvmpc2, 7 modes, budget {args.budget}", DVMPC2Settings(modes=7, node_budget=args.budget), False, None),
                ("plain sorted DFS, 7 modes", DVMPC2Settings(modes=7), True, None)]
    print(f"{'variant':<48} {'mass':>5} {'median':>8} {'p99':>8} {'max':>8} {'>1ms':>5} {'nodes med/p99/max':>18} "
          f"{'>300':>5} {'fallback med/max':>16}  statuses")
    for name, settings, plain, pieces in variants:
        for mass in MASSES:
            row, problems = closed_loop(mass, settings, plain, pieces)
            row["variant"] = name
            out["timing"].append(row)
            fb = row["fallback_nodes_median_max"] or [0, 0]
            print(f"{name:<48} {mass:>5.2f} {row['step_us_median']:>8.1f} {row['step_us_p99']:>8.1f} "
                  f"{row['step_us_max']:>8.1f} {row['steps_over_1ms']:>5d} {row['nodes_median']:>6.0f}/"
                  f"{row['nodes_p99']:>5.0f}/{row['nodes_max']:<5d} {row['searches_over_300_nodes']:>5d} "
                  f"{fb[0]:>7.0f}/{fb[1]:<7d}  {row['statuses']}")
            if not plain and settings.node_budget == 0:
                row["replayed_search_us"] = replay(ctrl_search(settings, pieces), problems)
                r = row["replayed_search_us"]
                print(f"    search alone, min of 3 replays per state [us]: median {r['median']:.1f}, p99 {r['p99']:.1f}, "
                      f"max {r['max']:.1f}, above 1 ms {r['over_1ms']}, above 600 us {r['over_600us']}; CPU time: "
                      f"median {r['cpu']['median']:.1f}, p99 {r['cpu']['p99']:.1f}, max {r['cpu']['max']:.1f}")
            if name.endswith("(exact)"):
                pick = np.unique(np.linspace(0, len(problems) - 1, args.closed_loop_states).round().astype(int))
                sel = [dataclasses.replace(problems[i], budget=0) for i in pick]
                out["exactness"][f"multistep {mass} kg"] = exactness(sel, enum, fast)
                print(f"    exactness on {len(sel)} of its states: {out['exactness'][f'multistep {mass} kg']}")
    path = Path(__file__).with_name("results_dvmpc7.json")
    path.write_text(json.dumps(out, indent=2))
    print(f"written {path}")


if __name__ == "__main__":
    main()
