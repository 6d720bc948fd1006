"""Benchmark: ``pneumaopt design`` for the 8 friction keys and 10 s, and the loop it serves.

1. An earlier log that leaves the friction undetermined: 2 s of +y pulses from 0.3 m with short
   −y pulses too weak to break the piston away (exact simulator, the truth of the shipped data,
   bench sensors); the plant known except friction (the truth's valve keys, the preset's
   friction); ``identify --free friction`` on it gives the fitted plant (every friction error
   infinite: a point of a flat valley, e.g. fc_pos 0 and vs_pos 2.4 m/s).
2. ``design(fitted, "friction", 10 s)``, timed ``--repeat`` times (median reported).  Its ±SE
   corners (every key off by up to 50 % of its value) drift apart open loop; the design rations
   their spread over the 10 s (``identification.design.SPREAD_BUDGET``).  It used to spend the
   room in the first seconds and end short at 2.76 s (status ``short``), and before that to pad
   the rest with closed valves (2.5 s of pulses, 7.5 s of holds).
3. The designed modes run on the separately written check plant (``identification.altplant``, its
   own integrator and sensor chain) with the truth, and ``identify --free friction`` on both logs.
4. If the design was short: round 2, ``design`` from that refit for the rest of the 10 s (timed;
   a new run from rest at mid-stroke), run on the check plant, refit on all three logs.
5. Reported: the predicted errors after each design at the fitted values it was made at and, for the
   same sequence, at the truth (``identification.design.predict``): at a valley point the
   prediction says little about the truth; and the refits' errors against the loop's bounds (fs,
   fc within 10 %, cv, vs within 30 %).

    nice -n 10 python bench/bench_design.py [--repeat 3] [--out bench/results_design.json]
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
from identification import altplant
from identification.design import design, predict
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


BOUNDS = {"fs": 0.10, "fc": 0.10, "cv": 0.30, "vs": 0.30}


def alt_log(params, modes, seed: int, path: Path, y0: float) -> Path:
    """The modes run on the check plant (its RK4, Karnopp friction, 95 Hz analog filter, 800 Pa)."""
    run = altplant.AltPlant(params).run(modes, y0=y0)
    cols = run.sample(altplant.SensorChain("analog1", 95.0, seed=seed))
    return write_log(path, cols, meta={"pressure_cutoff_hz": "95", "synthetic": "yes (bench/bench_design.py)"})


def at_truth(fitted: Path, T, out: Path) -> Path:
    """The fitted file with the truth's friction values (its [uncertainty] and provenance kept)."""
    lines, sec = [], None
    for line in fitted.read_text().splitlines():
        st = line.strip()
        if st.startswith("[") and st.endswith("]"):
            sec = st[1:-1]
        key = st.split("=")[0].strip() if "=" in st else None
        if sec == "parameters" and key in FRICTION:
            line = f"{key} = {getattr(T, key)!r}"
        lines.append(line)
    out.write_text("\n".join(lines) + "\n")
    return out


def _rel(d, T):
    return {k: d[k] / getattr(T, k) for k in FRICTION}


def _fit_doc(res, T, wall):
    err = {k: res.x[k] / getattr(T, k) - 1 for k in FRICTION}
    return {"wall_s": wall, "status": res.status, "solver_status": res.solver_status, "success": res.success,
            "rel_error": err, "rel_stderr": {k: res.stderr[k] / abs(res.x[k]) for k in FRICTION},
            "within_bounds": {k: abs(err[k]) < BOUNDS[k[:2]] for k in FRICTION}}


def _design_doc(res, walls, fitted: Path, T, tmp: Path):
    truth_file = at_truth(fitted, T, tmp / ("truth_of_" + fitted.name))
    ref = predict(str(truth_file), "friction", res.modes, y0=res.y0)
    closed = float(np.mean(res.modes == 3))
    return {"keys": list(res.keys), "requested_s": res.requested_s, "duration_s": res.modes.size * res.Ts,
            "status": res.status, "success": res.success, "wall_s": walls,
            "wall_s_median": float(np.median(walls)), "blocks": len(res.blocks), "closed_share": closed,
            "margins": res.margins, "stderr_before": res.stderr_before,
            "stderr_after_at_fitted": res.stderr_after,
            "rel_stderr_after_at_fitted": {k: res.stderr_after[k] / abs(res.criterion["values"][k]) for k in FRICTION},
            "rel_stderr_after_at_truth": _rel(ref.stderr_after, T), "message": res.message}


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
    round1 = _design_doc(res, walls, tmp / "fitted.toml", T, tmp)
    e2 = alt_log(T, res.modes, 77, tmp / "designed.csv", res.y0)
    t0 = time.perf_counter()
    refit = identify(str(tmp / "plant.toml"), [e1, e2], "friction")
    refit_doc = _fit_doc(refit, T, time.perf_counter() - t0)
    out = {
        "design": round1,
        "earlier_fit": {"wall_s": fit1_s, "status": first.status, "solver_status": first.solver_status,
                        "rel_error": {k: first.x[k] / getattr(T, k) - 1 for k in FRICTION},
                        "rel_stderr": {k: first.stderr[k] / abs(first.x[k]) for k in FRICTION},
                        "unidentified": first.unidentified},
        "refit": refit_doc,
        "designed_logs_from": "identification.altplant (the check plant), analog 95 Hz, 800 Pa, 0.01 mm",
    }
    left = args.duration - res.modes.size * res.Ts
    if res.status == "short" and left >= 0.5:
        (tmp / "refitted.toml").write_text(refit.to_toml())
        t0 = time.perf_counter()
        res2 = design(str(tmp / "refitted.toml"), "friction", left)  # a new run: from rest at mid-stroke
        w2 = time.perf_counter() - t0
        out["design_round2"] = _design_doc(res2, [w2], tmp / "refitted.toml", T, tmp)
        e3 = alt_log(T, res2.modes, 78, tmp / "designed2.csv", res2.y0)
        t0 = time.perf_counter()
        refit2 = identify(str(tmp / "plant.toml"), [e1, e2, e3], "friction")
        out["refit_round2"] = _fit_doc(refit2, T, time.perf_counter() - t0)
        out["design_total_wall_s"] = float(np.median(walls)) + w2
    out["machine"] = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                      "cpus": os.cpu_count(), "python": platform.python_version(),
                      "load_average_at_end": os.getloadavg()}
    Path(args.out).write_text(json.dumps(out, indent=2, sort_keys=True, default=float) + "\n")
    print(json.dumps({"design_wall_s_median": round1["wall_s_median"], "design_status": round1["status"],
                      "designed_s": round1["duration_s"], "refit": refit_doc["rel_error"],
                      "round2": {k: out.get(k) for k in ("design_total_wall_s",)},
                      "refit_round2": out.get("refit_round2", {}).get("rel_error")}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
