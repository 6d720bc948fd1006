"""Benchmark: ``pneumaopt design`` for the 8 friction keys and 10 s, and the loop it serves.

1. An earlier log that leaves the −y friction undetermined: 2 s of +y pulses from 0.3 m with short
   −y pulses too weak to break the piston away (exact simulator, the truth of the shipped data,
   bench sensors); the plant known except friction (the truth's valve keys, the preset's
   friction); ``identify --free friction`` on it gives the fitted plant.
2. ``design(fitted, "friction", 10 s)``, timed ``--repeat`` times (median reported).
3. The designed modes run on the exact simulator with the truth (bench sensors, another noise seed),
   and ``identify --free friction`` on both logs; the errors of the friction keys are reported.

    python bench/bench_design.py [--repeat 3] [--out bench/results_design.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from identification import identify
from identification.design import design
from identification.make_data import truth
from pneumaopt.logs import write_log
from pneumaopt.params import load_plant
from pneumaopt.sensors import SensorModel
from pneumaopt.simulation import Simulator

FRICTION = ("fs_pos", "fs_neg", "fc_pos", "fc_neg", "cv_pos", "cv_neg", "vs_pos", "vs_neg")


def earlier_modes(duration: float, seed: int = 5) -> np.ndarray:
    """+y pulses of 15-40 ms, each followed by a 8-14 ms −y pulse (too short to break away), with
    150-300 ms of closed valves after each."""
    rng = np.random.default_rng(seed)
    modes: list[int] = []
    n = int(round(duration * 1000))
    while len(modes) < n:
        modes += [1] * int(rng.integers(15, 40)) + [3] * int(rng.integers(150, 300))
        modes += [2] * int(rng.integers(8, 14)) + [3] * int(rng.integers(150, 300))
    return np.array(modes[:n], dtype=np.int64)


def log_of(params, modes, seed: int, path: Path) -> Path:
    r = Simulator(params, sensors=SensorModel.bench(seed)).run(modes, y0=0.3)
    cols = r.log_columns(include_true_velocity=False)
    cols["mode"] = modes
    return write_log(path, cols, meta={"pressure_cutoff_hz": "95", "synthetic": "yes (bench/bench_design.py)"})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results_design.json"))
    args = ap.parse_args(argv)
    T = truth()
    pre = load_plant("qi2019")
    P0 = T.replace(**{k: getattr(pre, k) for k in FRICTION})
    tmp = Path(tempfile.mkdtemp(prefix="bench_design_"))
    (tmp / "plant.toml").write_text(P0.to_toml())
    e1 = log_of(T, earlier_modes(2.0), 5, tmp / "earlier.csv")
    t0 = time.perf_counter()
    first = identify(str(tmp / "plant.toml"), [e1], "friction")
    fit1_s = time.perf_counter() - t0
    (tmp / "fitted.toml").write_text(first.to_toml())
    design(str(tmp / "fitted.toml"), "friction", 0.3)  # the compiled kernels loaded (not timed)
    walls, res = [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = design(str(tmp / "fitted.toml"), "friction", args.duration)
        walls.append(time.perf_counter() - t0)
    e2 = log_of(T, res.modes, 77, tmp / "designed.csv")
    t0 = time.perf_counter()
    refit = identify(str(tmp / "plant.toml"), [e1, e2], "friction")
    refit_s = time.perf_counter() - t0
    out = {
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_average_at_end": os.getloadavg()},
        "design": {"keys": list(res.keys), "duration_s": args.duration, "wall_s": walls,
                   "wall_s_median": float(np.median(walls)), "blocks": len(res.blocks), "success": res.success,
                   "margins": res.margins, "stderr_before": res.stderr_before, "stderr_after": res.stderr_after},
        "earlier_fit": {"wall_s": fit1_s, "status": first.status, "solver_status": first.solver_status,
                        "rel_error": {k: first.x[k] / getattr(T, k) - 1 for k in FRICTION},
                        "rel_stderr": {k: first.stderr[k] / abs(first.x[k]) for k in FRICTION},
                        "unidentified": first.unidentified},
        "refit": {"wall_s": refit_s, "status": refit.status, "solver_status": refit.solver_status, "success": refit.success,
                  "rel_error": {k: refit.x[k] / getattr(T, k) - 1 for k in FRICTION},
                  "rel_stderr": {k: refit.stderr[k] / abs(refit.x[k]) for k in FRICTION}},
    }
    Path(args.out).write_text(json.dumps(out, indent=2, sort_keys=True, default=float) + "\n")
    print(json.dumps({"design_wall_s_median": out["design"]["wall_s_median"], "refit": out["refit"]["rel_error"],
                      "earlier": out["earlier_fit"]["rel_error"]}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
