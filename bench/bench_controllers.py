"""Benchmark of the controllers' step() times and closed-loop throughput (not a test).

For each controller, on its paper's scenario with the paper's settings (SMC3, DVMPC1, DVMPC2 on
qi2019 multistep; SMC-DS, PID-DS, PID-PWM on lin2021 step30), REPEATS closed-loop runs: the step()
times of all runs pooled (median, 99th percentile, max, in µs) and the simulated seconds per wall
second (median over runs).  DVMPC2 is also timed on its reference (Python/CasADi) search path.
Results are printed and written to bench/results_controllers.json with the machine description.

    python bench/bench_controllers.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import casadi
import numpy as np

from pneumaopt.controllers.base import controller_class
from pneumaopt.params import load_plant
from pneumaopt.scenarios import get_scenario
from pneumaopt.simulation import Simulator

CASES = [("smc3", "qi2019", "multistep"), ("dvmpc1", "qi2019", "multistep"), ("dvmpc2", "qi2019", "multistep"),
         ("smc-ds", "lin2021", "step30"), ("pid-ds", "lin2021", "step30"), ("pid-pwm", "lin2021", "step30")]
TARGET_MEDIAN_US = {"dvmpc2": 150, "dvmpc1": 100, "smc3": 50, "smc-ds": 50, "pid-ds": 50, "pid-pwm": 50}


def machine() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os
    return {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "casadi": casadi.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S")}


def run_case(name, plant, scenario, repeats, **kw):
    params = load_plant(plant)
    sc = get_scenario(scenario)
    sim = Simulator(params)
    ref = lambda t: sc.reference(t, params)  # noqa: E731
    steps, speeds = [], []
    for _ in range(repeats):
        ctrl = controller_class(name)(params, **kw)
        t0 = time.perf_counter()
        res = sim.run_closed_loop(ctrl, ref, sc.duration, y0=sc.initial_position(params))
        speeds.append(sc.duration / (time.perf_counter() - t0))
        steps.append(res.compute_s * 1e6)
    us = np.concatenate(steps)
    return {"controller": name, "plant": plant, "scenario": scenario, "calls": int(us.size),
            "step_us_median": float(np.median(us)), "step_us_p99": float(np.percentile(us, 99)),
            "step_us_max": float(us.max()), "sim_s_per_wall_s": float(np.median(speeds)),
            "compiled": bool(getattr(ctrl, "compiled", True))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    info = machine()
    print(f"machine: {info['cpu']} ({info['cores']} cores), {info['platform']}, python {info['python']}, "
          f"casadi {info['casadi']}")
    rows = [run_case(*case, repeats=args.repeats) for case in CASES]
    rows.append({**run_case("dvmpc2", "qi2019", "multistep", 1, native=False), "controller": "dvmpc2 (reference path)"})
    print(f"{'controller':<24} {'median µs':>10} {'p99 µs':>9} {'max µs':>9} {'target':>7} {'sim s/wall s':>13}")
    for r in rows:
        target = TARGET_MEDIAN_US.get(r["controller"], float("nan"))
        print(f"{r['controller']:<24} {r['step_us_median']:>10.1f} {r['step_us_p99']:>9.1f} {r['step_us_max']:>9.1f} "
              f"{target:>7.0f} {r['sim_s_per_wall_s']:>13.2f}")
    out = Path(__file__).with_name("results_controllers.json")
    out.write_text(json.dumps({"machine": info, "repeats": args.repeats, "results": rows}, indent=2))
    print(f"written {out}")


if __name__ == "__main__":
    main()
