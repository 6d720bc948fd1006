"""Benchmark: fit valve + friction (13 parameters) from the shipped 30 s of 1 kHz logs.

Compares ``identification.identify`` (equation-error starts, delay grid, multiple shooting with
IPOPT) with the tool a user would otherwise write: ``scipy.optimize.least_squares`` single
shooting, simulating every log with the exact simulator inside the residual, finite-difference
Jacobian, from the same starting values, with a wall-time budget.

    python bench/bench_identification.py [--scipy-budget SECONDS] [--out bench/results_identification.json]

Reports wall time and the relative error of every parameter against the truth
(``data/truth_bench.toml``) for both.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from identification import FitOptions, identify
from identification.experiments import experiment_from_log
from identification.fit import replay
from pneumaopt.logs import read_log
from pneumaopt.params import load_plant

ROOT = Path(__file__).resolve().parent.parent
LOGS = [ROOT / "data" / n for n in ("bench_valve_locked.csv", "bench_openloop.csv", "bench_closedloop.csv")]


def rel_errors(x: dict, truth) -> dict:
    return {k: float(v / getattr(truth, k) - 1.0) for k, v in x.items()}


def scipy_single_shooting(base, free, start: dict, bounds: dict, exps, budget_s: float):
    """least_squares on the exact simulator (single shooting per log, finite differences)."""
    scale = np.array([abs(start[k]) if start[k] else 1e-3 for k in free])
    x0 = np.array([start[k] for k in free]) / scale
    lo = np.array([bounds[k][0] for k in free]) / scale
    hi = np.array([bounds[k][1] for k in free]) / scale
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    t0 = time.perf_counter()
    evals = [0]

    class Budget(Exception):
        pass

    best = {"cost": np.inf, "x": x0}

    def resid(xs):
        if time.perf_counter() - t0 > budget_s:
            raise Budget()
        evals[0] += 1
        p = base.replace(**{k: float(v) for k, v in zip(free, xs * scale)})
        out = []
        for e in exps:
            r = replay(p, e)
            if not e.locked:
                out.append((r.y - e.y)[e.usable] / 1e-4)
            out.append((r.pa - e.pa) / 1e3)
            out.append((r.pb - e.pb) / 1e3)
        res = np.nan_to_num(np.concatenate(out), nan=1e6)
        c = float(res @ res)
        if c < best["cost"]:
            best.update(cost=c, x=xs.copy())
        return res

    status = "converged"
    try:
        sol = least_squares(resid, x0, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=10 ** 6)
        x = sol.x
        status = sol.message
    except Budget:
        x = best["x"]
        status = f"stopped at the {budget_s:g} s budget"
    return {k: float(v) for k, v in zip(free, x * scale)}, time.perf_counter() - t0, evals[0], status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scipy-budget", type=float, default=600.0, help="wall-time budget of the scipy fit [s]")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results_identification.json"))
    args = ap.parse_args(argv)
    truth = load_plant(ROOT / "data" / "truth_bench.toml")
    t0 = time.perf_counter()
    res = identify("qi2019", [str(p) for p in LOGS], "valve,friction", options=FitOptions())
    t_ms = time.perf_counter() - t0
    print(f"multiple shooting + IPOPT: {t_ms:.1f} s, {res.message}")
    for k in res.free:
        print(f"  {k:<10} {res.x[k]:>12.5g}  truth {getattr(truth, k):>10.5g}  "
              f"error {100 * (res.x[k] / getattr(truth, k) - 1):+7.2f} %  se {res.stderr[k]:.3g}")
    exps = [experiment_from_log(read_log(p), stroke=truth.stroke) for p in LOGS]
    bounds = {k: (res.provenance["start"][k] / 5, res.provenance["start"][k] * 5) for k in res.free}
    for k in ("tau_open", "tau_close"):
        bounds[k] = (max(res.start[k] - 1.5e-3, 0.0), res.start[k] + 1.5e-3)
    for k in ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg"):
        bounds[k] = (0.0, 4 * res.start[k] + 50)
    for k in ("vs_pos", "vs_neg"):
        bounds[k] = (0.005, 5.0)
    base = load_plant("qi2019")
    x_sc, t_sc, nfev, status = scipy_single_shooting(base, res.free, res.start, bounds, exps, args.scipy_budget)
    print(f"scipy least_squares single shooting: {t_sc:.1f} s, {nfev} simulations, {status}")
    for k in res.free:
        print(f"  {k:<10} {x_sc[k]:>12.5g}  error {100 * (x_sc[k] / getattr(truth, k) - 1):+7.2f} %")
    out = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "machine": {"platform": platform.platform(), "python": platform.python_version()},
           "logs": [p.name for p in LOGS], "samples": sum(e.n for e in exps),
           "multiple_shooting": {"wall_s": t_ms, "status": res.status, "solver_status": res.solver_status, "iterations": res.nit,
                                 "timings": res.timings, "x": res.x, "rel_error": rel_errors(res.x, truth),
                                 "stderr": res.stderr, "validation": res.validation},
           "scipy_single_shooting": {"wall_s": t_sc, "simulations": nfev, "status": status, "x": x_sc,
                                     "rel_error": rel_errors(x_sc, truth)}}
    Path(args.out).write_text(json.dumps(out, indent=2, sort_keys=True))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
