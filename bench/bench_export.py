"""Benchmark of the C export (not a test): export time (golden run + compilation + test) and the C
step times of the bundles, each controller on its paper's scenario with the paper's settings.

For each case the bundle is exported (wall time of ``export_bundle``, which records the golden run,
writes the bundle, compiles the unit and the test program and runs it, and cross-compiles it for
the Cortex-M4F), then ``bench_<name>`` (built by the bundle's Makefile with its default flags) is
run RUNS times; each run replays the golden run five times and reports the median, 99th percentile
and maximum step time from the monotonic clock and from the thread's CPU clock (which does not
count time spent preempted: on a shared machine the monotonic p99 mostly measures other
processes).  The figures below are the medians over the RUNS runs.  Results are printed and written
to bench/results_export.json with the machine description and the load average.

    nice -n 10 python bench/bench_export.py [--runs 3] [--out DIR]

Goals: DVMPC2 step median <= 45 us and p99 <= 200 us; SMC3 and SMC-DS median <= 2 us; the export
of DVMPC2 including compilation < 20 s.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumaopt.export import export_bundle  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_controllers import machine  # noqa: E402

CASES = [("dvmpc2", "qi2019", "multistep"), ("dvmpc1", "qi2019", "multistep"), ("smc3", "qi2019", "multistep"),
         ("smc-ds", "lin2021", "step30"), ("pid-ds", "lin2021", "step30"), ("pid-pwm", "lin2021", "step30"),
         ("relay", "qi2019", "multistep"), ("smc7", "qi2019", "multistep"), ("mbc7", "lin2021", "step30")]
GOALS = {"dvmpc2": {"step_us_median": 45.0, "step_us_p99": 200.0, "export_s": 20.0},
         "smc3": {"step_us_median": 2.0}, "smc-ds": {"step_us_median": 2.0}}
KEYS = ("step_us_median", "step_us_p99", "step_us_max", "cpu_us_median", "cpu_us_p99", "cpu_us_max")


def bench_case(name, plant, scenario, runs, root: Path, precision="double") -> dict:
    folder = root / f"{name}_{precision}"
    t0 = time.perf_counter()
    res = export_bundle(name, plant, folder, scenario=scenario, precision=precision)
    export_s = time.perf_counter() - t0
    subprocess.run(["make", "-s", f"bench_{res.name}"], cwd=folder, check=True, capture_output=True)
    docs = [json.loads(subprocess.run([f"./bench_{res.name}"], cwd=folder, check=True, capture_output=True,
                                      text=True).stdout) for _ in range(runs)]
    out = {"controller": name, "plant": plant, "scenario": scenario, "precision": precision,
           "export_s": export_s, "steps": docs[0]["steps"], "repeats_per_run": docs[0]["repeats"], "runs": runs,
           "state_bytes": docs[0]["state_bytes"], "compiler": docs[0]["compiler"], "flags": docs[0]["flags"]}
    for k in KEYS:
        out[k] = float(np.median([d[k] for d in docs]))
    tg = res.manifest.get("targets", {})
    for key in ("cortex-m4f", "host"):
        r = tg.get(key) or {}
        if "stack" in r:
            out[f"{key}_text_bytes"] = r.get("text")
            out[f"{key}_stack_step_bytes"] = r.get("stack_step_bytes")
    if "float_vs_double" in res.manifest:
        out["float_differ"] = res.manifest["float_vs_double"]["differ"]
    goals = GOALS.get(name, {}) if precision == "double" else {}
    out["goals"] = {k: {"goal": v, "value": out[k], "met": out[k] <= v} for k, v in goals.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default=None, help="export folder root (default: a temporary folder)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out or tmp)
        results = [bench_case(n, p, s, args.runs, root) for n, p, s in CASES]
        results += [bench_case(n, p, s, args.runs, root, "float") for n, p, s in CASES[:1] + CASES[2:4]]
    doc = {"machine": machine() | {"load_average": os.getloadavg()}, "results": results}
    for r in results:
        print(f"{r['controller']:<8} {r['precision']:<6} export {r['export_s']:5.1f} s  step median "
              f"{r['step_us_median']:8.3f} us  p99 {r['step_us_p99']:9.3f} us  (cpu clock: median "
              f"{r['cpu_us_median']:8.3f}, p99 {r['cpu_us_p99']:8.3f} us)  M4F text {r.get('cortex-m4f_text_bytes')} B"
              f" stack {r.get('cortex-m4f_stack_step_bytes')} B"
              + "".join(f"  [{k} {'met' if g['met'] else 'NOT met'}: {g['value']:.3g} <= {g['goal']:g}]"
                        for k, g in r["goals"].items()))
    Path(__file__).with_name("results_export.json").write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
