"""Benchmarks of the tuning jobs (not tests): wall times, backends at an equal budget, workers.

    python bench/bench_tuning.py [--quick] [--out DIR] [--only smc3,backends,workers,table2]

* ``smc3``     — the shipped SMC3 job (data/job_smc3.toml) on one worker: wall time, best point,
                 beside the paper's tuned values (Qi, Bone & Zhang 2019, §4), and the Table 2 metrics of the
                 tuned and the paper's settings at 2.14, 3.36 and 0.95 kg.
* ``backends`` — the SMC3 job at one equal budget under every backend: best feasible ITAE.
* ``workers``  — the SMC3 job with 1 and 2 local worker processes: wall time.
* ``dvmpc1``, ``dvmpc2`` — the shipped DVMPC1 / DVMPC2 jobs (wall time, best point and Table 2
                 metrics beside the paper's; DVMPC2 on 2 workers).

Results go to ``bench/results_tuning.json`` (and the jobs' folders under ``--out``).  Wall times
depend on the machine; they are reported, never compared in tests.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

from pneumaopt.run import run_scenario
from pneumaopt.controllers.base import ControllerConfig, controller_class
from tuning import load_job, tune

ROOT = Path(__file__).resolve().parent.parent

PAPER_SMC3 = {"omega": 86.9, "xi": 1.77, "epsilon": 0.52e-3}
PAPER_DVMPC2 = {"n_moves": 4, "n_delta": 32, "lambda1": 0.0269, "lambda2": 2.50, "v_threshold": 93.3, "d": 1.94e-5}
MASSES = (2.14, 3.36, 0.95)
BACKENDS = ("nomad", "nlopt:cobyla", "nlopt:bobyqa", "nlopt:direct", "random")


def _run(job, out, **kw):
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    res = tune(job, out, progress=False, **kw)
    return res, time.perf_counter() - t0


def table2(name, settings):
    cls = controller_class(name).settings_cls
    cfg = ControllerConfig(name, cls.from_dict(settings), {}, name)
    rows = {}
    for m in MASSES:
        r = run_scenario("qi2019", cfg, "multistep", mass=m)
        rows[f"{m:g} kg"] = {k: r.metrics()[k] for k in ("itae", "rmse", "os", "sse", "sps")}
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_tuning"))
    ap.add_argument("--only", default="smc3,backends,workers")
    ap.add_argument("--budget", type=int, default=60, help="evaluations per run of the backend comparison")
    ap.add_argument("--job", default=str(ROOT / "data" / "job_smc3.toml"),
                    help="job of the backend and worker comparisons (default the SMC3 job)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    only = set(args.only.split(","))
    results_path = ROOT / "bench" / "results_tuning.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    results["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    job = load_job(args.job)
    suffix = "" if Path(args.job).stem == "job_smc3" else "_" + Path(args.job).stem

    if "smc3" in only:
        res, wall = _run(job, out / "smc3")
        best = res.best
        print(f"SMC3 job ({job.evaluations} evaluations, {job.backend}): {wall:.1f} s wall; best {best['x']} "
              f"ITAE {best['objective']:.4g}, SPS {best['constraints']}")
        results["smc3_job"] = {"wall_s": wall, "evaluations": res.evaluations, "backend": job.backend,
                               "best_x": best["x"], "best_itae": best["objective"],
                               "best_constraints": best["constraints"], "paper_x": PAPER_SMC3,
                               "table2_tuned": table2("smc3", job.settings(best["x"])),
                               "table2_paper_settings": table2("smc3", PAPER_SMC3)}
        print(json.dumps(results["smc3_job"]["table2_tuned"], indent=1))

    if "backends" in only:
        rows = {}
        for b in BACKENDS:
            jb = dataclasses.replace(job, backend=b, evaluations=args.budget)
            res, wall = _run(jb, out / f"backend{suffix}_{b.replace(':', '_')}")
            rows[b] = {"best_itae": res.objective, "best_x": res.x, "constraints": res.constraints,
                       "evaluations": res.evaluations, "failed": res.failed, "wall_s": wall, "message": res.message}
            print(f"{b:<14} best feasible ITAE {res.objective if res.objective is not None else float('nan'):.4g} "
                  f"in {res.evaluations} evals, {wall:.1f} s")
        results["backends_equal_budget" + suffix] = {"budget": args.budget, "rows": rows}

    if "workers" in only:
        rows = {}
        jb = dataclasses.replace(job, evaluations=args.budget)
        for w in (1, 2):
            res, wall = _run(jb, out / f"workers{suffix}_{w}", workers=w)
            rows[str(w)] = {"wall_s": wall, "best_itae": res.objective}
            print(f"{w} worker(s): {wall:.1f} s for {res.evaluations} evaluations")
        jf = dataclasses.replace(job, evaluations=args.budget, opportunistic=False)
        for w in (1, 2):
            res, wall = _run(jf, out / f"workers{suffix}_full_blocks_{w}", workers=w)
            rows[f"{w} (opportunistic = false)"] = {"wall_s": wall, "best_itae": res.objective}
            print(f"{w} worker(s), whole blocks: {wall:.1f} s for {res.evaluations} evaluations, ITAE {res.objective:.4g}")
        results["workers" + suffix] = {"budget": args.budget, "backend": job.backend, "block": job.block, "rows": rows}

    if "dvmpc1" in only:
        j1 = load_job(ROOT / "data" / "job_dvmpc1.toml")
        res, wall = _run(j1, out / "dvmpc1")
        results["dvmpc1_job"] = {"wall_s": wall, "workers": 1, "evaluations": res.evaluations,
                                 "best_x": res.x, "best_itae": res.objective, "constraints": res.constraints,
                                 "paper_x": {"n_p": 61}, "table2_tuned": table2("dvmpc1", j1.settings(res.x)),
                                 "table2_paper_settings": table2("dvmpc1", {"n_p": 61})}
        print(f"DVMPC1 job: {wall:.1f} s, best {res.x} ITAE {res.objective}")

    if "dvmpc2" in only:
        j2 = load_job(ROOT / "data" / "job_dvmpc2.toml")
        res, wall = _run(j2, out / "dvmpc2", workers=2)
        results["dvmpc2_job"] = {"wall_s": wall, "workers": 2, "evaluations": res.evaluations,
                                 "best_x": res.x, "best_itae": res.objective, "constraints": res.constraints,
                                 "paper_x": PAPER_DVMPC2, "table2_tuned": table2("dvmpc2", j2.settings(res.x)),
                                 "table2_paper_settings": table2("dvmpc2", PAPER_DVMPC2)}
        print(f"DVMPC2 job: {wall:.1f} s, best {res.x} ITAE {res.objective}")

    results_path.write_text(json.dumps(results, indent=1, sort_keys=True))
    print(f"written {results_path}")


if __name__ == "__main__":
    main()
