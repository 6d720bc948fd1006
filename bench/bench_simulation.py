"""Simulator benchmark (not a test): speed of pneumaopt's simulator on this machine, and a comparison
with a hand-written ``scipy.integrate.solve_ivp`` implementation of the same qi2019 model.

Run from the repository root::

    python bench/bench_simulation.py [--ivp-budget 120] [--out bench/results_simulation.json]

What it measures
----------------
1. Open-loop replay: ``Simulator(load_plant(m)).run(modes, y0=...)`` on 20 s of 1 kHz mode commands
   (the modes of ``data/multistep_commands.csv``, 4 s, tiled five times), for ``qi2019`` (y0 = 0.2 m)
   and ``lin2021`` (y0 = mid-stroke; these commands were made for qi2019's 0.6 m stroke, so the
   0.1 m lin2021 piston runs into both end stops, which exercises them).  Compiled kernel (default)
   and interpreted kernel (``native=False``).  Median and min of the repetitions after one warm-up,
   and the real-time factor 20 s / median.  The kernels are built into a fresh temporary cache, so
   the reported build time includes C code generation and compilation.
2. Closed loop: the ``relay`` controller on the ``multistep`` scenario; simulated seconds per wall
   second, median of 5 runs after one warm-up.
3. A plain ``solve_ivp`` baseline of the qi2019 model (see :func:`make_qi2019_rhs` and
   :func:`solve_ivp_replay`) on the same 20 s of commands, against pneumaopt's simulator at 10x finer
   integration (``substeps=100``, h = 0.01 ms) as the reference: RMS position error [mm] and RMS
   relative pressure error [%], for pneumaopt at its default step and for ``solve_ivp``.  A
   ``solve_ivp`` run that exceeds its wall-time budget is stopped; its speed is then extrapolated
   from the simulated time it covered, and its accuracy is computed on the samples it completed
   (pneumaopt's accuracy is given on the same samples too).  The output says when this happened.
   It runs twice: at the stated tolerances (rtol 1e-6, atol [1e-7 m, 1e-6 m/s, 1 Pa, 1 Pa]) and,
   to show what looser tolerances buy, at rtol 1e-3, atol [1e-5, 1e-4, 100, 100].  The reference
   is the same algorithm as pneumaopt's default (same treatment of stiction and of the flow jump),
   so it measures discretisation error; its own convergence is checked against substeps=1000.
4. A results table on stdout and the same as JSON (with machine information and date).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ROOT / "data" / "multistep_commands.csv"
TILES = 5
G = 1e-3  # command / sampling period [s]


# ------------------------------------------------------------------------------------------------
# machine
# ------------------------------------------------------------------------------------------------
def machine_info() -> dict:
    import casadi
    import scipy

    import pneumaopt
    from pneumaopt.native import compiler

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "pneumaopt": pneumaopt.__version__,
        "c_compiler": compiler(),
    }


# ------------------------------------------------------------------------------------------------
# timing helpers
# ------------------------------------------------------------------------------------------------
def timed(fn, reps: int, warmup=None) -> list[float]:
    """Wall times [s] of ``reps`` calls of ``fn`` after one call of ``warmup`` (default ``fn``)."""
    (warmup or fn)()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def tiled_modes() -> np.ndarray:
    from pneumaopt.logs import read_log

    log = read_log(COMMANDS, require=())
    return np.tile(np.asarray(log.mode, dtype=np.int64), TILES)


# ------------------------------------------------------------------------------------------------
# the solve_ivp baseline: a plain Python right-hand side of the qi2019 model
# ------------------------------------------------------------------------------------------------
GAMMA, R_AIR = 1.4, 287.0  # Qi, Bone & Zhang 2019, §2.2
CHOKE_RATIO = 0.53  # eqs. 16-17
LAMINAR_RATIO = 0.999  # laminar band near equal pressures, as pneumaopt.models.base


def make_qi2019_rhs(P):
    """``rhs(t, x, u1, u2, u3, u4)`` of Qi, Bone & Zhang 2019, eqs. 2-19 for the parameter set ``P``, in plain
    Python floats: the same laws as :mod:`pneumaopt.models.qi2019` (signed flows, laminar band,
    Table 1 flows with their jump at the choke ratio, eq. 19 friction with its static band when
    ``v == 0`` exactly, dead volumes).  No event handling of any kind."""
    Aa, Ab, L, M = P.area_a, P.area_b, P.stroke, P.mass
    ps, p0 = P.p_supply, P.p_atm
    k = GAMMA * R_AIR * P.temperature
    cf, cd, cc = P.c_fill, P.c_dis, P.c_choked
    V0a, V0b, fext = P.v_dead_a, P.v_dead_b, P.f_ext
    fsp, fsn, fcp, fcn = P.fs_pos, P.fs_neg, P.fc_pos, P.fc_neg
    cvp, cvn, vsp, vsn = P.cv_pos, P.cv_neg, P.vs_pos, P.vs_neg
    sqrt, exp = math.sqrt, math.exp

    def lam_sqrt(pu, pd):  # sqrt(pu - pd), linear within 0.1 % of pu
        d_lam = pu * (1.0 - LAMINAR_RATIO)
        d = pu - pd
        return sqrt(d) if d >= d_lam else d / sqrt(d_lam)

    def fill(pu, pd):  # eq. 16, pu >= pd
        return cc * pu if pd < CHOKE_RATIO * pu else cf * lam_sqrt(pu, pd)

    def dis(pu, pd):  # eq. 17, pu >= pd
        return cc * pu if pd < CHOKE_RATIO * pu else cd * (pu - pd)

    def m_fill(p):  # supply -> chamber, reversed when p > Ps
        return fill(ps, p) if ps >= p else -fill(p, ps)

    def m_dis(p):  # chamber -> exhaust, reversed when p < P0
        return dis(p, p0) if p >= p0 else -dis(p0, p)

    def rhs(t, x, u1, u2, u3, u4):
        y, v, pa, pb = x
        ma = (m_fill(pa) if u1 else 0.0) - (m_dis(pa) if u2 else 0.0)
        mb = (m_fill(pb) if u3 else 0.0) - (m_dis(pb) if u4 else 0.0)
        dpa = (k * ma - GAMMA * pa * Aa * v) / (Aa * y + V0a)  # eqs. 2-9
        dpb = (k * mb + GAMMA * pb * Ab * v) / (Ab * (L - y) + V0b)
        fnet = pa * Aa - pb * Ab + fext
        if v > 0:  # eq. 19
            ff = fcp + (fsp - fcp) * exp(-(v / vsp) ** 2) + cvp * v
        elif v < 0:
            ff = -(fcn + (fsn - fcn) * exp(-(v / vsn) ** 2)) + cvn * v
        else:
            ff = fsp if fnet >= fsp else (-fsn if fnet <= -fsn else fnet)
        return [v, (fnet - ff) / M, dpa, dpb]  # eq. 18

    return rhs


def valve_intervals(valves: np.ndarray, g: float, tau_open: float, tau_close: float, T: float):
    """Constant-valve intervals of docs/design.md §3.3 timing.

    valves : (N, 4) commands on the grid of period ``g`` (row j on [j·g, (j+1)·g); off before 0,
             the last row holds to ``T``).  A valve is open at t when its command was on at both
             t − τ_open and t − τ_close, so its state can change only at a command edge plus
             τ_open or plus τ_close; between those instants it is evaluated by that rule.
    Returns (edges, states): interval k is [edges[k], edges[k+1]) with open states ``states[k]`` (4,).
    """
    n = valves.shape[0]
    cmd = valves.astype(np.int64)

    def command_at(t):  # commands at times t (off before 0, the last row held)
        j = np.floor(t / g + 1e-9).astype(np.int64)
        out = cmd[np.clip(j, 0, n - 1)]
        out[j < 0] = 0
        return out

    def snap(t):  # put edges that are grid points (to rounding) exactly on them
        j = np.rint(t / g)
        return np.where(np.abs(t - j * g) <= 1e-9 * g, j * g, t)

    rows = np.flatnonzero(np.any(np.diff(np.vstack([np.zeros((1, 4), np.int64), cmd]), axis=0) != 0, axis=1))
    cmd_edges = rows * g
    e = np.unique(snap(np.concatenate(([0.0, T], cmd_edges + tau_open, cmd_edges + tau_close))))
    e = e[(e >= 0.0) & (e <= T)]
    mids = 0.5 * (e[:-1] + e[1:])
    states = (command_at(mids - tau_open) * command_at(mids - tau_close)).astype(np.int8)
    # merge neighbours with the same state
    keep = np.concatenate(([True], np.any(states[1:] != states[:-1], axis=1)))
    return np.concatenate((e[:-1][keep], [T])), states[keep]


class _OutOfTime(Exception):
    pass


def solve_ivp_replay(P, modes, y0: float, *, rtol: float, atol, budget_s: float):
    """Open-loop replay of ``modes`` with ``scipy.integrate.solve_ivp`` (RK45): one call per
    constant-valve interval, sampled on the 1 ms grid (``t_eval``).  End stops are handled between
    intervals by clipping ``y`` into [0, L] and zeroing a velocity into the stop (within an interval
    the plain RHS has no stops).  Stops when ``budget_s`` of wall time is spent.

    Returns a dict with the samples ``x`` (n_done, 4), ``n_done`` (complete samples), the simulated
    time reached ``t_reached`` [s], ``wall_s``, ``nfev``, ``intervals`` (done / total), ``complete``,
    ``stop_clips`` (times the end-stop clipping acted) and the solver messages that were not success.
    """
    from scipy.integrate import solve_ivp

    from pneumaopt.valves import modes_to_valves

    valves = modes_to_valves(modes)
    n = valves.shape[0]
    T = n * G
    edges, states = valve_intervals(valves, G, P.tau_open, P.tau_close, T)
    rhs = make_qi2019_rhs(P)
    X = np.full((n, 4), np.nan)
    x = np.array([y0, 0.0, P.p_atm, P.p_atm])
    calls = [0]
    t_max = [0.0]
    deadline = time.perf_counter() + budget_s

    def f(t, xx, *u):  # the RHS plus a budget check every 500 calls
        calls[0] += 1
        if calls[0] % 500 == 0:
            if t > t_max[0]:
                t_max[0] = t
            if time.perf_counter() > deadline:
                raise _OutOfTime
        return rhs(t, xx, *u)

    n_done, done_iv, clips, failures = 0, 0, 0, []
    complete = True
    t0 = time.perf_counter()
    for k in range(states.shape[0]):
        a, b = float(edges[k]), float(edges[k + 1])
        j0 = int(math.ceil(a / G - 1e-9))
        j1 = int(math.ceil(b / G - 1e-9))  # samples j0 .. j1-1 lie in [a, b)
        grid = np.arange(j0, j1) * G
        t_eval = np.concatenate((grid, [b])) if (grid.size == 0 or grid[-1] < b) else grid
        try:
            sol = solve_ivp(f, (a, b), x, method="RK45", t_eval=t_eval, rtol=rtol, atol=atol,
                            args=tuple(int(s) for s in states[k]))
        except _OutOfTime:
            complete = False
            break
        if sol.status != 0:
            failures.append(f"[{a:.3f}, {b:.3f}] s: {sol.message}")
            complete = False
            break
        X[j0:j1] = sol.y[:, : j1 - j0].T
        x = sol.y[:, -1].copy()
        if x[0] < 0.0 or x[0] > P.stroke:  # hard inelastic stops, applied between intervals
            clips += 1
            x[1] = max(x[1], 0.0) if x[0] < 0.0 else min(x[1], 0.0)
            x[0] = min(max(x[0], 0.0), P.stroke)
        n_done, done_iv = j1, k + 1
        t_max[0] = max(t_max[0], b)
    wall = time.perf_counter() - t0
    return {"x": X[:n_done], "n_done": n_done, "t_reached": t_max[0] if not complete else T, "wall_s": wall,
            "nfev": calls[0], "intervals_done": done_iv, "intervals": int(states.shape[0]), "complete": complete,
            "stop_clips": clips, "failures": failures}


# ------------------------------------------------------------------------------------------------
# accuracy
# ------------------------------------------------------------------------------------------------
def errors(x, ref) -> dict:
    """RMS position error [mm] and RMS relative pressure error [%] (both chambers pooled), the
    largest position error [mm], and the RMS velocity [mm/s] on the samples where the reference
    piston is stuck (v = 0 exactly): a creep that shows mishandled stiction."""
    dy = (x[:, 0] - ref[:, 0]) * 1e3
    rel = (x[:, 2:4] - ref[:, 2:4]) / ref[:, 2:4]
    stuck = ref[:, 1] == 0.0
    creep = float(1e3 * np.sqrt(np.mean(x[stuck, 1] ** 2))) if stuck.any() else 0.0
    return {"rms_position_mm": float(np.sqrt(np.mean(dy ** 2))), "max_position_mm": float(np.max(np.abs(dy))),
            "rms_pressure_pct": float(100 * np.sqrt(np.mean(rel ** 2))),
            "rms_velocity_when_stuck_mm_s": creep, "stuck_samples": int(stuck.sum())}


# ------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=9, help="repetitions, compiled open loop (default 9)")
    ap.add_argument("--reps-interpreted", type=int, default=3, help="repetitions, interpreted (default 3)")
    ap.add_argument("--ivp-budget", type=float, default=120.0,
                    help="wall-time budget [s] of the solve_ivp run at the stated tolerances (default 120)")
    ap.add_argument("--ivp-loose-budget", type=float, default=60.0,
                    help="wall-time budget [s] of the loose-tolerance solve_ivp run (default 60)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results_simulation.json"))
    args = ap.parse_args(argv)

    # a fresh kernel cache: the first build below includes code generation and C compilation
    cache = tempfile.TemporaryDirectory(prefix="pneumaopt-bench-cache-")
    os.environ["PNEUMAOPT_CACHE"] = cache.name

    from pneumaopt.controllers.relay import Relay
    from pneumaopt.params import load_plant
    from pneumaopt.scenarios import get_scenario
    from pneumaopt.simulation import Simulator

    info = machine_info()
    date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    print(f"pneumaopt simulator benchmark, {date}")
    for k, v in info.items():
        print(f"  {k:<10} {v}")
    print(flush=True)

    modes = tiled_modes()
    duration = modes.size * G
    results = {"date": date, "machine": info, "commands": {
        "source": str(COMMANDS.relative_to(ROOT)), "tiles": TILES, "samples": int(modes.size),
        "duration_s": duration, "period_s": G}}

    # -- 1. open loop ------------------------------------------------------------------------------
    open_rows = []
    sims = {}
    for model, y0 in (("qi2019", 0.2), ("lin2021", None)):
        params = load_plant(model)
        for native, reps in ((None, args.reps), (False, args.reps_interpreted)):
            t0 = time.perf_counter()
            sim = Simulator(params, native=native)
            build = time.perf_counter() - t0
            sims[(model, native)] = sim
            short = modes[:256]
            warm = (lambda s=sim: s.run(modes, y0=y0)) if sim.compiled else (lambda s=sim: s.run(short, y0=y0))
            times = timed(lambda s=sim: s.run(modes, y0=y0), reps, warm)
            res = sim.run(modes, y0=y0)
            med = statistics.median(times)
            row = {"model": model, "path": "compiled" if sim.compiled else "interpreted", "y0_m": res.x[0, 0],
                   "reps": reps, "median_s": med, "min_s": min(times), "times_s": times,
                   "realtime_factor": duration / med, "us_per_sample": 1e6 * med / modes.size,
                   "build_s": build, "success": bool(res.success),
                   "y_range_m": [float(res.x[:, 0].min()), float(res.x[:, 0].max())]}
            open_rows.append(row)
            print(f"open loop {model:<8} {row['path']:<11} median {med:7.3f} s  min {min(times):7.3f} s  "
                  f"x{row['realtime_factor']:7.1f} real time  (build {build:.2f} s)", flush=True)
    results["open_loop"] = open_rows

    # -- 2. closed loop ----------------------------------------------------------------------------
    params = load_plant("qi2019")
    sc = get_scenario("multistep")
    sim = sims[("qi2019", None)]
    ref = lambda t: sc.reference(t, params)  # noqa: E731
    cl = lambda: sim.run_closed_loop(Relay(params), ref, sc.duration, y0=sc.initial_position(params))  # noqa: E731
    times = timed(cl, 5)
    res = cl()
    med = statistics.median(times)
    results["closed_loop"] = {"model": "qi2019", "controller": "relay", "scenario": "multistep",
                              "duration_s": sc.duration, "reps": 5, "median_s": med, "min_s": min(times),
                              "times_s": times, "sim_s_per_wall_s": sc.duration / med,
                              "us_per_period": 1e6 * med / res.t.size,
                              "controller_us_median": 1e6 * float(np.median(res.compute_s)),
                              "success": bool(res.success)}
    print(f"closed loop qi2019 relay multistep ({sc.duration:g} s): median {med:.3f} s, "
          f"{sc.duration / med:.1f} simulated s per wall s", flush=True)

    # -- 3. solve_ivp baseline and accuracy --------------------------------------------------------
    t0 = time.perf_counter()
    fine = Simulator(params, substeps=100).run(modes, y0=0.2)
    t_fine = time.perf_counter() - t0
    x_ref = fine.x
    pn = sims[("qi2019", None)].run(modes, y0=0.2).x
    pn_med = next(r["median_s"] for r in open_rows if r["model"] == "qi2019" and r["path"] == "compiled")
    acc_pn = errors(pn, x_ref)
    print(f"reference: pneumaopt substeps=100 (h = 0.01 ms), {t_fine:.2f} s wall", flush=True)
    # how converged is the reference? the same algorithm at h = 1 us on the first 2 s
    n_chk = 2000
    finer = Simulator(params, substeps=1000).run(modes[:n_chk], y0=0.2).x
    ref_check = errors(x_ref[:n_chk], finer)
    print(f"reference check: substeps=100 vs substeps=1000 on the first {n_chk * G:g} s: RMS y "
          f"{ref_check['rms_position_mm']:.2e} mm, RMS p {ref_check['rms_pressure_pct']:.2e} %", flush=True)

    ivp_rows = []
    for label, rtol, atol, budget in (("solve_ivp RK45 rtol=1e-6", 1e-6, [1e-7, 1e-6, 1.0, 1.0], args.ivp_budget),
                                      ("solve_ivp RK45 rtol=1e-3 (loose)", 1e-3, [1e-5, 1e-4, 100.0, 100.0],
                                       args.ivp_loose_budget)):
        print(f"{label}: running (budget {budget:g} s) ...", flush=True)
        out = solve_ivp_replay(params, modes, 0.2, rtol=rtol, atol=atol, budget_s=budget)
        nd = out["n_done"]
        covered = out["t_reached"]
        wall_20 = out["wall_s"] if out["complete"] else (out["wall_s"] * duration / covered if covered > 0
                                                          else math.inf)
        row = {"label": label, "method": "RK45", "rtol": rtol, "atol": atol, "budget_s": budget,
               "complete": out["complete"], "wall_s": out["wall_s"], "simulated_s": covered,
               "samples_done": nd, "wall_s_for_20s": wall_20, "extrapolated": not out["complete"],
               "speed_ratio_pneumaopt_over_ivp": wall_20 / pn_med, "nfev": out["nfev"],
               "us_per_rhs_call": 1e6 * out["wall_s"] / max(out["nfev"], 1),
               "rhs_calls_per_simulated_ms": out["nfev"] / max(covered * 1e3, 1e-12),
               "intervals_done": out["intervals_done"], "intervals": out["intervals"],
               "end_stop_clips": out["stop_clips"], "failures": out["failures"]}
        if nd > 0:
            row["accuracy_ivp"] = errors(out["x"], x_ref[:nd])
            row["accuracy_pneumaopt_same_samples"] = errors(pn[:nd], x_ref[:nd])
        ivp_rows.append(row)
        state = "complete" if out["complete"] else (f"STOPPED at the budget after {covered:.3f} s simulated "
                                                    f"({nd} samples complete); 20 s time extrapolated")
        print(f"  {state}; wall {out['wall_s']:.1f} s, {out['nfev']} RHS calls", flush=True)
    results["solve_ivp"] = {"rows": ivp_rows, "reference": {"substeps": 100, "h_s": 1e-5, "wall_s": t_fine,
                                                            "check_vs_substeps_1000_first_2s": ref_check},
                            "pneumaopt_default": {"substeps": 10, "h_s": 1e-4, "median_s": pn_med,
                                                  "accuracy_20s": acc_pn},
                            "end_stops": "clipped between constant-valve intervals (y into [0, L], velocity "
                                         "into the stop set to 0); none inside an interval",
                            "y_range_reference_m": [float(x_ref[:, 0].min()), float(x_ref[:, 0].max())]}

    # -- 4. table ----------------------------------------------------------------------------------
    print()
    print(f"Open loop, {duration:g} s of 1 kHz mode commands ({COMMANDS.name} x{TILES})")
    print(f"  {'model':<8} {'path':<11} {'reps':>4} {'median s':>9} {'min s':>8} {'x real time':>11} "
          f"{'us/sample':>9}")
    for r in open_rows:
        print(f"  {r['model']:<8} {r['path']:<11} {r['reps']:>4} {r['median_s']:>9.3f} {r['min_s']:>8.3f} "
              f"{r['realtime_factor']:>11.1f} {r['us_per_sample']:>9.1f}")
    c = results["closed_loop"]
    print(f"Closed loop, relay on multistep ({c['duration_s']:g} s, qi2019): median {c['median_s']:.3f} s "
          f"-> {c['sim_s_per_wall_s']:.1f} simulated s per wall s ({c['us_per_period']:.0f} us per 1 ms period)")
    print("Accuracy against pneumaopt at substeps=100 (h = 0.01 ms); qi2019, 20 s:")
    print(f"  {'integrator':<34} {'wall s (20 s)':>14} {'pneumaopt faster by':>20} {'RMS y mm':>9} "
          f"{'max y mm':>9} {'RMS p %':>8} {'creep mm/s':>10}  samples")

    def acc_cols(a):
        return (f"{a['rms_position_mm']:>9.4f} {a['max_position_mm']:>9.4f} {a['rms_pressure_pct']:>8.4f} "
                f"{a['rms_velocity_when_stuck_mm_s']:>10.4f}")

    print(f"  {'pneumaopt RK4 h=0.1 ms':<34} {pn_med:>14.3f} {'1':>20} {acc_cols(acc_pn)}  {modes.size}")
    for r in ivp_rows:
        wall = f"{r['wall_s_for_20s']:.1f}{'*' if r['extrapolated'] else ''}"
        a = r.get("accuracy_ivp")
        acc = acc_cols(a) if a else f"{'-':>9} {'-':>9} {'-':>8} {'-':>10}"
        print(f"  {r['label']:<34} {wall:>14} {r['speed_ratio_pneumaopt_over_ivp']:>20.0f} {acc}  "
              f"{r['samples_done']}")
        if a and r["extrapolated"]:
            b = r["accuracy_pneumaopt_same_samples"]
            print(f"  {'  pneumaopt on the same samples':<34} {'':>14} {'':>20} {acc_cols(b)}  {r['samples_done']}")
    print("  creep: RMS velocity on the samples where the reference piston is stuck (v = 0).")
    if any(r["extrapolated"] for r in ivp_rows):
        print("  * stopped at its wall-time budget; the 20 s wall time is extrapolated linearly from the "
              "simulated time covered, accuracy is over the samples completed.")
    for r in ivp_rows:
        print(f"  {r['label']}: {r['nfev']} RHS calls ({r['rhs_calls_per_simulated_ms']:.0f} per simulated ms), "
              f"{r['intervals_done']}/{r['intervals']} valve intervals, {r['end_stop_clips']} end-stop clips"
              + (f"; failures: {r['failures']}" if r["failures"] else ""))

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwritten {out}")
    cache.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
