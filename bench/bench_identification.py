"""Benchmark: fit valve + friction (13 parameters) from the shipped 30 s of 1 kHz logs.

Compares ``identification.identify`` (equation-error starts, delay grid, multiple shooting with
IPOPT) with the tool a user would otherwise write: ``scipy.optimize.least_squares`` single
shooting, simulating every log with the exact simulator inside the residual, finite-difference
Jacobian, from the same starting values, with a wall-time budget.

    python bench/bench_identification.py [--scipy-budget SECONDS] [--out bench/results_identification.json]

Reports wall time and the relative error of every parameter against the truth
(``data/truth_bench.toml``) for both.

    python bench/bench_identification.py --check-data [--seeds 10] [--chains declared,butter2,...]
                                         [--departures stribeck1.5,lugre] [--no-model-form] [--sensor-chains]
                                         [--flow-rate-blend K]

fits the same 13 parameters on logs this project's models did not make (:mod:`identification.altplant`:
a 10 s clamped valve test and a 12 s free-piston run of random 5-120 ms mode blocks, 22 s in all),
once per sensor chain (seed 0), and over ``--seeds`` noise seeds on the declared chain: the
coverage of the truth by the reported standard errors (the share of seeds in which each key lies
within 3 of them of the truth, or is named undetermined), beside the coverage the uncorrected
estimate would have with the statistical errors alone (``coverage_uncorrected_statistical``: what
the fit reported before its model-form step, :mod:`identification.modelform`); ``--departures``
adds ``--seeds`` fits of each named departure of the plant (``departures``; :data:`DEPARTURES`:
other Stribeck exponents, LuGre friction, polytropic chambers, a chamber leak, a sagging supply).  The wall times
include the model-form step (``model_form_s_median`` of it).  Its figures go under ``check_data``
in the same results file, beside the others.  ``--sensor-chains`` fits only seed 0 of each of
``--chains`` and saves them under ``check_data_sensor_chains`` (converged, iterations, wall time,
the valve delays' errors before and after the model-form correction, the lag and delay found, the
largest other error, the load average before and after each fit), leaving ``check_data`` as it is.
"""
from __future__ import annotations

import argparse
import json
import os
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


#: departures of the check plant whose coverage can be measured too (--departures)
#: (leak: 3e-11 kg/(s Pa) from each chamber to atmosphere, 0.55 % of the truth's c_dis: a closed
#: chamber at mid-stroke and 3 bar abs loses 4.6 kPa/s, at 5 bar 9 kPa/s, a worn seal or a fitting
#: a user would not notice; droop: the supply sags by 0.4 bar while a filling valve is open, first
#: order with 20 ms, a 6 bar supply through a long hose or an undersized regulator)
DEPARTURES = {"stribeck1.8": {"stribeck_exponent": 1.8}, "stribeck1.5": {"stribeck_exponent": 1.5}, "lugre": {"lugre": True},
              "polytropic1.25": {"polytropic": 1.25}, "leak": {"leak": 3e-11},
              "droop0.4bar": {"supply_droop": 0.4e5, "droop_tau": 0.02}}


#: further FitOptions of every check-data fit (``--flow-rate-blend``)
FIT_EXTRA: dict = {}


def _check_fit(chain: str, noise_seed: int, departure: str = "none", model_form: bool = True,
               friction_law: bool = True) -> dict:
    from identification import altplant
    truth = altplant.truth()
    dep = altplant.Departures(**DEPARTURES[departure]) if departure != "none" else None
    logs = altplant.check_logs(chain, noise_seed=noise_seed, departures=dep)
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    res = identify("qi2019", logs, "valve,friction", options=FitOptions(model_form=model_form,
                                                                         friction_law=friction_law, **FIT_EXTRA))
    wall = time.perf_counter() - t0
    named = set(res.unidentified) | {k for c in res.undetermined_combinations for k in c["keys"]}
    form = res.model_form
    raw = form.get("uncorrected", res.x)
    law = res.friction_law
    # the errors without the friction-law term (the estimate is the same: the step does not move it)
    before = {k: float(np.sqrt(max(res.stderr[k] ** 2 - law.get("stderr_law", {}).get(k, 0.0) ** 2, 0.0)))
              for k in res.free}
    row = {"chain": chain, "departure": departure, "noise_seed": noise_seed, "status": res.status,
           "fit_options": dict(FIT_EXTRA),
           "solver_status": res.solver_status, "success": bool(res.success),
           "iterations": res.nit, "stage_iterations": [st["iterations"] for st in res.provenance["stages"]],
           "model_form": {"applied": bool(form.get("applied")), "iterations": form.get("iterations"),
                          "status": form.get("status"), "s": res.timings.get("model_form_s"),
                          "reason": form.get("reason"),
                          "rel_bias": {k: form["bias"][k] / abs(getattr(truth, k)) for k in res.free}
                          if form.get("applied") else None},
           "wall_s": wall, "load_average_before": load_before, "load_average_after": list(os.getloadavg()),
           "rel_error": rel_errors(res.x, truth), "rel_error_uncorrected": rel_errors(raw, truth),
           "rel_stderr": {k: res.stderr[k] / abs(getattr(truth, k)) for k in res.free},
           "rel_stderr_stat": {k: res.stderr_stat[k] / abs(getattr(truth, k)) for k in res.free},
           "z": {k: (res.x[k] - getattr(truth, k)) / res.stderr[k] for k in res.free},
           "z_uncorrected_stat": {k: (raw[k] - getattr(truth, k)) / res.stderr_stat[k] for k in res.free},
           "friction_law": {"applied": bool(law.get("applied")), "s": res.timings.get("friction_law_s"),
                            "iterations": law.get("iterations"), "status": law.get("status"),
                            "reason": law.get("reason")},
           "rel_stderr_law": {k: law.get("stderr_law", {}).get(k, 0.0) / abs(getattr(truth, k)) for k in res.free},
           "z_without_law": {k: (res.x[k] - getattr(truth, k)) / before[k] for k in res.free},
           "friction_bands": [{"direction": b["direction"], "speeds_m_s": b["speeds_m_s"],
                               "force_stderr_n": b["force_stderr_n"], "force_stderr_law_n": b.get("force_stderr_law_n")}
                              for b in res.friction_bands],
           "misfit": {"logs": res.misfit.get("logs"),
                      "scale_by_key": {k: round(x, 4) for k, x in res.misfit.get("scale_by_key", {}).items()}},
           "undetermined": sorted(named), "combinations": [c["keys"] for c in res.undetermined_combinations],
           "sensor": {k: v for k, v in res.sensor.items() if k not in ("lag_corr", "delay_corr")},
           "nrmse": {v["name"]: v["nrmse"] for v in res.validation}}
    row["covered"] = {k: bool(abs(row["z"][k]) <= 3.0 or k in named) for k in res.free}
    print(f"{chain:<11} {departure:<12} seed {noise_seed}: {res.status}, {res.nit} it (+{form.get('iterations')} "
          f"model-form, +{law.get('iterations')} friction-law in {res.timings.get('friction_law_s', 0):.1f} s), "
          f"{wall:.1f} s; worst |z| {max(abs(z) for z in row['z'].values()):.1f}; "
          f"undetermined {sorted(named)}", flush=True)
    for k in res.free:
        print(f"  {k:<10} error {100 * row['rel_error'][k]:+7.2f} % (uncorrected "
              f"{100 * row['rel_error_uncorrected'][k]:+7.2f} %)  se {100 * row['rel_stderr'][k]:6.2f} % (stat. "
              f"{100 * row['rel_stderr_stat'][k]:6.2f} %, law {100 * row['rel_stderr_law'][k]:6.2f} %)  "
              f"z {row['z'][k]:+6.2f} (without law {row['z_without_law'][k]:+6.2f})"
              f"{'' if row['covered'][k] else '  NOT COVERED'}", flush=True)
    return row


def _coverage(cover: list[dict], keys) -> dict:
    return {"seeds": len(cover), "rows": cover,
            "coverage": {k: float(np.mean([r["covered"][k] for r in cover])) for k in keys},
            "coverage_within_3se": {k: float(np.mean([abs(r["z"][k]) <= 3.0 for r in cover])) for k in keys},
            "coverage_uncorrected_statistical": {k: float(np.mean([abs(r["z_uncorrected_stat"][k]) <= 3.0
                                                                   for r in cover])) for k in keys},
            "coverage_within_3se_without_law": {k: float(np.mean([abs(r.get("z_without_law", r["z"])[k]) <= 3.0
                                                                  for r in cover])) for k in keys},
            "median_rel_stderr_law": {k: float(np.median([r.get("rel_stderr_law", {}).get(k, 0.0) for r in cover]))
                                      for k in keys},
            "converged": int(sum(r["success"] for r in cover)),
            "friction_law_s_median": float(np.median([r["friction_law"]["s"] for r in cover
                                                      if r.get("friction_law", {}).get("s") is not None] or [np.nan])),
            "mean_rel_error": {k: float(np.mean([r["rel_error"][k] for r in cover])) for k in keys},
            "mean_rel_error_uncorrected": {k: float(np.mean([r["rel_error_uncorrected"][k] for r in cover]))
                                           for k in keys},
            "sd_rel_error": {k: float(np.std([r["rel_error"][k] for r in cover])) for k in keys},
            "median_rel_stderr": {k: float(np.median([r["rel_stderr"][k] for r in cover])) for k in keys},
            "median_rel_stderr_stat": {k: float(np.median([r["rel_stderr_stat"][k] for r in cover])) for k in keys},
            "wall_s_median": float(np.median([r["wall_s"] for r in cover])),
            "iterations_median": float(np.median([r["iterations"] for r in cover]))}


def _summary(rows: list[dict]) -> dict:
    plain = [r for r in rows if r["departure"] == "none"]
    cover = [r for r in plain if r["chain"] == "declared"]
    keys = list(rows[0]["z"])
    forms = [r["model_form"]["s"] for r in rows if r["model_form"]["applied"]]
    out = {"logs": "identification.altplant: 10 s clamped valve test + 12 s free-piston run (22 s, 1 kHz)",
           "chains": [r for r in plain if r["chain"] != "declared" or r["noise_seed"] == 0],
           "coverage_chain": "declared", "coverage_seeds": len(cover), "coverage_rows": cover,
           "wall_s_median": float(np.median([r["wall_s"] for r in rows])),
           "iterations_median": float(np.median([r["iterations"] for r in rows])),
           "model_form_s_median": float(np.median(forms)) if forms else None,
           "model_form_iterations_median": float(np.median([r["model_form"]["iterations"] for r in rows
                                                            if r["model_form"]["applied"]])) if forms else None,
           "converged": int(sum(r["success"] for r in rows)), "fits": len(rows)}
    if cover:
        c = _coverage(cover, keys)
        c.pop("rows")
        c.pop("seeds")
        out.update(c)
    deps = sorted({r["departure"] for r in rows} - {"none"})
    out["departures"] = {d: dict(_coverage([r for r in rows if r["departure"] == d], keys),
                                 plant=DEPARTURES[d]) for d in deps}
    return out


def check_data(chains, seeds: int, save=None, departures=(), model_form: bool = True, plain: bool = True,
               first_seed: int = 0) -> dict:
    """The fits in the order: seed 0 of each chain's first two, the declared chain's other seeds,
    the rest of the chains, then ``seeds`` noise seeds of each departure of the plant (declared
    chain); ``save(summary)`` after each fit (a long run keeps what it did)."""
    plan = [(c, 0, "none") for c in chains[:3]] + [("declared", s, "none") for s in range(1, seeds)] + \
        [(c, 0, "none") for c in chains[3:]]
    plan = (plan if plain else []) + [("declared", s, d) for d in departures
                                      for s in range(first_seed, first_seed + seeds)]
    rows = []
    for c, s, d in plan:
        rows.append(_check_fit(c, s, d, model_form))
        if save:
            save(_summary(rows))
    out = _summary(rows)
    print("coverage (within 3 SE or named):", {k: round(v, 2) for k, v in out.get("coverage", {}).items()})
    for d, c in out["departures"].items():
        print(f"coverage with {d}:", {k: round(v, 2) for k, v in c["coverage"].items()})
    return out


def _chain_line(row: dict) -> dict:
    """The figures of one chain's fit that the table shows."""
    tau = ("tau_open", "tau_close")
    other = {k: v for k, v in row["rel_error"].items() if k not in tau}
    worst = max(other, key=lambda k: abs(other[k]))
    sen = row["sensor"]
    return {"chain": row["chain"], "converged": row["success"], "iterations": row["iterations"],
            "stage_iterations": row["stage_iterations"], "model_form_iterations": row["model_form"]["iterations"],
            "wall_s": round(row["wall_s"], 1),
            "tau_error_uncorrected": {k: round(row["rel_error_uncorrected"][k], 4) for k in tau},
            "tau_error": {k: round(row["rel_error"][k], 4) for k in tau},
            "lag_ms": None if sen.get("lag_s") is None else round(1e3 * sen["lag_s"], 3),
            "delay_ms": round(1e3 * sen.get("delay_s", 0.0), 3), "delay_fitted": "delay_fraction_s" in sen,
            "largest_other_error": {"key": worst, "rel_error": round(other[worst], 4),
                                    "rel_error_uncorrected": round(row["rel_error_uncorrected"][worst], 4)}}


def sensor_chains(chains, out_path: Path, model_form: bool = True) -> dict:
    """Seed 0 of each sensor chain (22 s check logs), saved under ``check_data_sensor_chains`` after
    each fit with the load average before and after it (the rest of the results file is kept)."""
    rows, table = [], []
    for c in chains:
        before = list(os.getloadavg())
        row = _check_fit(c, 0, "none", model_form)
        row["load_average_before"], row["load_average_after"] = before, list(os.getloadavg())
        rows.append(row)
        table.append(dict(_chain_line(row), load_average=[round(before[0], 2), round(row["load_average_after"][0], 2)]))
        doc = json.loads(out_path.read_text()) if out_path.is_file() else {}
        doc["check_data_sensor_chains"] = {
            "logs": "identification.altplant: 10 s clamped valve test + 12 s free-piston run (22 s, 1 kHz), noise seed 0",
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "model_form": model_form,
            "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
            "table": table, "rows": rows}
        out_path.write_text(json.dumps(doc, indent=2, sort_keys=True, default=float))
    for t in table:
        print(json.dumps(t))
    return {"table": table, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scipy-budget", type=float, default=600.0, help="wall-time budget of the scipy fit [s]")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results_identification.json"))
    ap.add_argument("--check-data", action="store_true", help="only the fits on the check plant's logs")
    ap.add_argument("--seeds", type=int, default=10, help="noise seeds of the coverage figures")
    ap.add_argument("--chains", default="declared,delay2ms,butter2,cutoff-30%,discrete1,cutoff+30%,delay1ms")
    ap.add_argument("--departures", default="", help="comma-separated departures of the check plant to measure the "
                                                     f"coverage of too ({', '.join(DEPARTURES)}; 'none' with "
                                                     "--only-departures: the plain plant's seeds), --seeds each")
    ap.add_argument("--no-model-form", action="store_true", help="fit without the model-form step (as before it)")
    ap.add_argument("--flow-rate-blend", type=float, default=None,
                    help="FitOptions.flow_rate_blend of the check-data fits (0.3: the flow-law blends span 0.3 RK4 "
                         "sub-steps of the pressure rate; default: FitOptions' own)")
    ap.add_argument("--sensor-chains", action="store_true",
                    help="with --check-data: only seed 0 of each of --chains, saved under check_data_sensor_chains "
                         "(the other figures are left as they are)")
    ap.add_argument("--only-departures", action="store_true",
                    help="with --check-data: only the --departures fits (no chains, no noise seeds of the plain plant)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="with --only-departures: the departures' noise seeds start here (runs split over processes)")
    ap.add_argument("--section", default="check_data",
                    help="with --check-data: the key of the results file the figures go under (the others are kept)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="with --check-data: recompute the check-data figures from the rows of these results files "
                         "(runs made in parallel, each with its own --out) into --out")
    ap.add_argument("--redo-unconverged", action="store_true",
                    help="with --check-data: fit again only the rows of the results file whose fit did not converge "
                         "(after a change that concerns them) and recompute the figures")
    args = ap.parse_args(argv)
    if args.flow_rate_blend is not None:
        FIT_EXTRA["flow_rate_blend"] = float(args.flow_rate_blend)
    if args.check_data:
        out_path = Path(args.out)

        def save(summary):
            doc = json.loads(out_path.read_text()) if out_path.is_file() else {}
            # chains this run did not fit keep their rows from the run before, marked as such
            old = doc.get(args.section, {})
            ran = {r["chain"] for r in summary["chains"]}
            kept = [dict(r, measured=old.get("date", "before")) for r in old.get("chains", []) + old.get("chains_kept", [])
                    if r["chain"] not in ran and not r.get("model_form", {}).get("applied")]
            if kept:
                summary["chains_kept"] = kept
                summary["chains_kept_note"] = ("rows of chains this run did not fit, from the run of their 'measured' "
                                               "date (without the model-form step when they have no model_form)")
            summary["date"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            summary["machine"] = {"platform": platform.platform(), "python": platform.python_version(),
                                  "cpus": os.cpu_count(), "load_average": list(os.getloadavg())}
            doc[args.section] = summary
            out_path.write_text(json.dumps(doc, indent=2, sort_keys=True, default=float))

        if args.sensor_chains:
            sensor_chains(args.chains.split(","), out_path, not args.no_model_form)
            print(f"wrote {out_path}")
            return 0
        if args.redo_unconverged:
            cd = json.loads(out_path.read_text())["check_data"]
            rows = list(cd["coverage_rows"]) + [r for d in cd.get("departures", {}).values() for r in d["rows"]]
            rows += [r for r in cd["chains"] if r["chain"] != "declared"]
            for i, r in enumerate(rows):
                if not r["success"]:
                    rows[i] = _check_fit(r["chain"], r["noise_seed"], r.get("departure", "none"), not args.no_model_form)
                    save(_summary(rows))
            print(f"wrote {out_path}")
            return 0
        deps = [d for d in args.departures.split(",") if d]
        for d in deps:
            if d not in DEPARTURES and d != "none":
                ap.error(f"--departures: unknown departure {d!r}; expected {', '.join(DEPARTURES)}")
        if args.merge:
            rows = []
            for f in args.merge:
                cd = json.loads(Path(f).read_text())["check_data"]
                rows += list(cd.get("coverage_rows", [])) + [r for d in cd.get("departures", {}).values() for r in d["rows"]]
                rows += [r for r in cd.get("chains", []) if r["chain"] != "declared"]
            save(_summary(rows))
            print(f"wrote {out_path}")
            return 0
        check_data(args.chains.split(","), args.seeds, save, deps, not args.no_model_form, not args.only_departures,
                   args.first_seed if args.only_departures else 0)
        print(f"wrote {out_path}")
        return 0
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
