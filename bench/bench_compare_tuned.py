"""Benchmark of ``pneumaopt compare --tuned`` on Table 2 (not a test): six controllers (SMC3, SMC7,
MBC7, DVMPC1, DVMPC2, DVMPC2 with seven modes), each tuned by NOMAD for ITAE on multistep subject to
SPS <= 15 with the same budget, then the table at the three masses with tuned and default settings.

    nice -n 10 python bench/bench_compare_tuned.py [--budget 60] [--workers 2] [--out OUT]

Prints the wall time (target: under 10 minutes with 2 workers at 60 evaluations each), the CPU
seconds of this process and all its workers (independent of the load, unlike the wall time), the
tuned table and the claims; writes bench/results_compare_tuned.json with the machine and its load
average.  Run it under ``nice -n 10`` on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_controllers import machine  # noqa: E402
from pneumaopt.results import jsonable  # noqa: E402
from tuning.compare import compare_tuned  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backend", default="nomad")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    info = machine()
    info["loadavg_start"] = os.getloadavg()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="compare_tuned_"))
    t0 = time.perf_counter()
    c0 = os.times()
    res = compare_tuned("qi2019", out=out, budget=args.budget, backend=args.backend, workers=args.workers)
    wall = time.perf_counter() - t0
    c1 = os.times()
    # this process and every worker and job process it started (all have ended and been waited for)
    cpu = sum(getattr(c1, k) - getattr(c0, k) for k in ("user", "system", "children_user", "children_system"))
    info["loadavg_end"] = os.getloadavg()
    print(res.format())
    print(f"\nwall time {wall:.0f} s ({wall / 60:.1f} min) with {args.workers} workers, {args.budget} evaluations "
          f"per controller; {cpu:.0f} CPU s; load average {info['loadavg_start']} -> {info['loadavg_end']}; "
          f"files in {out}")
    table = res.tables["table2_qi2019"]
    jobs = {}  # where the time went, per tuning job (from its journal and summary)
    for summary in sorted((out / "tuning" / "table2").glob("*/summary.json")):
        recs = [json.loads(line) for line in (summary.parent / "journal.jsonl").read_text().splitlines() if line]
        walls = sorted(r["wall_s"] for r in recs)
        jobs[summary.parent.name] = {"evaluations": len(recs), "eval_wall_s_sum": sum(walls),
                                     "eval_wall_s_median": walls[len(walls) // 2] if walls else None,
                                     "eval_wall_s_max": walls[-1] if walls else None,
                                     "job_wall_s": json.loads(summary.read_text())["wall_s"]}
        print(f"{summary.parent.name:>10}: {len(recs)} evaluations, {sum(walls):.0f} s of evaluation wall time "
              f"(median {jobs[summary.parent.name]['eval_wall_s_median']:.2f} s), job wall "
              f"{jobs[summary.parent.name]['job_wall_s']:.0f} s")
    doc = {"machine": info, "budget": args.budget, "workers": args.workers, "backend": args.backend, "wall_s": wall,
           "cpu_s": cpu, "jobs": jobs,
           "rows": table.rows[["controller", "settings", "mass_kg", "itae", "rmse", "os", "sps", "itae_paper",
                               "os_paper", "sps_paper"]].to_dict(orient="records"),
           "orderings": [o.to_dict() for o in table.orderings]}
    path = Path(__file__).with_name("results_compare_tuned.json")
    path.write_text(json.dumps(jsonable(doc), indent=2, allow_nan=False))
    print(f"written {path}")


if __name__ == "__main__":
    main()
