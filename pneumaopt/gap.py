"""How far are the real-time searches from the optimum?  The gap report behind ``pneumaopt gap``.

States are sampled from a closed-loop DVMPC2 run of a scenario (three or, with ``modes = 7`` in the
settings, seven modes; the MINLPs then solve the seven-mode problem) (evenly over the steps at which the
search runs, the zero-order hold excluded); at each, the horizon problem DVMPC2 solved is handed to

* DVMPC2's sorted depth-first search (compiled; the real-time controller),
* the move-blocked MINLP by Bonmin (DVMPC2's own search space),
* the free-switching MINLP by Bonmin (a mode per zero-order-hold slot; contains the blocked space),
* the NLP relaxation + sum-up rounding (move-blocked),

(:mod:`pneumaopt.controllers.mimpc`).  Every answer is evaluated on one yardstick — cost (30) and
constraint (38) of its mode plan on the predicted horizon
(:func:`~pneumaopt.controllers.predictor.evaluate_plan`) — and compared with the best answer found
for that state.  A free-switching cost above the blocked optimum marks a local Bonmin solution; they
are counted.  Bonmin's status is kept per solve and failures are counted; a failure is never an
exception in the report.  ``time_limit`` caps the wall time of each solve (building a solver for a new
problem shape excluded; :mod:`pneumaopt.controllers.mimpc` says how the cap is held); a solve stopped
by it is a failure with status ``time limit``, counted per method as ``time_limited``, and its answer
(Bonmin's incumbent, if it had one) is still measured.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from .controllers.dvmpc2 import DVMPC2
from .controllers.mimpc import MinlpSearch
from .controllers.predictor import searcher, zoh_samples
from . import atomic
from .errors import ConfigError, DataError
from .params import load_plant
from .results import Result, StatusTable, jsonable
from .scenarios import get_scenario
from .simulation import Simulator

METHODS = ("dvmpc2", "mb_bonmin", "fs_bonmin", "mb_relaxed")
LABELS = {"dvmpc2": "DVMPC2 (sorted DFS)", "mb_bonmin": "Bonmin, move-blocked", "fs_bonmin": "Bonmin, free switching",
          "mb_relaxed": "relaxation + rounding"}


#: the status words of a :class:`GapReport` (a solver failure is counted, never a failed report)
GAP_STATUS = StatusTable("gap report", {
    "ok": (True, "every solve of every state succeeded"),
    "solver failures": (True, "some Bonmin/IPOPT solves failed or were stopped by the time limit; they are "
                                "counted per method"),
})


@dataclasses.dataclass
class GapReport(Result):
    """Per state and method: cost, (38) feasibility, first mode, solve time [s], solver status."""

    rows: list
    settings: dict

    STATUS = GAP_STATUS

    @property
    def failures(self) -> int:
        """Solves that failed, over every state and method."""
        return int(sum(r[m]["failed"] for r in self.rows for m in METHODS))

    @property
    def time_limited(self) -> int:
        """Solves stopped by the time limit, over every state and method (they are failures too)."""
        return int(sum(r[m].get("time_limited", False) for r in self.rows for m in METHODS))

    @property
    def status(self) -> str:
        return "solver failures" if self.failures else "ok"

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        return (f"{len(self.rows)} states, {len(METHODS)} methods"
                + (f", {self.failures} failed solve(s)" if self.failures else ", every solve succeeded")
                + (f" ({self.time_limited} stopped by the time limit)" if self.time_limited else ""))

    def to_dict(self) -> dict:
        """The report's figures as plain data (what ``pneumaopt gap --json`` prints)."""
        out = {**self.result_fields(), "states": len(self.rows), "settings": self.settings, "methods": {}}
        dv_times = [r["dvmpc2"]["time_s"] for r in self.rows]
        for m in METHODS:
            gaps = [r[m]["gap"] for r in self.rows]
            times = [r[m]["time_s"] for r in self.rows]
            out["methods"][m] = {
                "label": LABELS[m],
                "gap_median": float(np.median(gaps)), "gap_max": float(np.max(gaps)),
                "best_count": int(sum(g <= 1e-9 for g in gaps)),
                "first_mode_agrees_with_dvmpc2": int(sum(r[m]["seq"][0] == r["dvmpc2"]["seq"][0] for r in self.rows)),
                "feasible": int(sum(r[m]["feasible"] for r in self.rows)),
                "time_s_median": float(np.median(times)), "time_s_p95": float(np.percentile(times, 95)),
                "speed_ratio_to_dvmpc2": float(np.median(times) / max(np.median(dv_times), 1e-12)),
                "failures": int(sum(r[m]["failed"] for r in self.rows)),
                "time_limited": int(sum(r[m].get("time_limited", False) for r in self.rows)),
            }
        out["free_switching_above_blocked"] = int(sum(
            r["fs_bonmin"]["cost"] > r["mb_bonmin"]["cost"] * (1 + 1e-6) and r["fs_bonmin"]["feasible"] >=
            r["mb_bonmin"]["feasible"] for r in self.rows))
        return out

    def format(self) -> str:
        s = self.to_dict()
        lines = [f"Gap report: {s['states']} states from a closed-loop DVMPC2 run "
                 f"({s['settings']['plant']}, {s['settings']['scenario']}); gap = cost / best cost found - 1",
                 f"{'method':<26}{'gap med':>9}{'gap max':>9}{'best':>6}{'1st mode=':>10}{'(38) ok':>8}"
                 f"{'t med [s]':>11}{'t p95 [s]':>11}{'x DVMPC2':>10}{'failed':>8}{'t-limit':>8}"]
        for m, v in s["methods"].items():
            lines.append(f"{v['label']:<26}{v['gap_median']:>9.3g}{v['gap_max']:>9.3g}{v['best_count']:>6}"
                         f"{v['first_mode_agrees_with_dvmpc2']:>10}{v['feasible']:>8}{v['time_s_median']:>11.3g}"
                         f"{v['time_s_p95']:>11.3g}{v['speed_ratio_to_dvmpc2']:>10.3g}{v['failures']:>8}"
                         f"{v['time_limited']:>8}")
        lines.append(f"free-switching solutions above the move-blocked optimum (local Bonmin solutions): "
                     f"{s['free_switching_above_blocked']}")
        return "\n".join(lines)

    def write(self, out: Path) -> list[Path]:
        out.mkdir(parents=True, exist_ok=True)
        files = [out / "gap.json", out / "gap.png"]
        atomic.write_text(files[0], json.dumps(jsonable({"summary": self.to_dict(), "rows": self.rows}), indent=1,
                                       allow_nan=False))
        from matplotlib.figure import Figure
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot(1, 1, 1)
        for m in METHODS:
            gaps = np.array([max(r[m]["gap"], 1e-12) for r in self.rows])
            ax.plot(np.sort(gaps), np.arange(1, gaps.size + 1) / gaps.size, drawstyle="steps-post", label=LABELS[m])
        ax.set_xscale("log")
        ax.set_xlabel("cost gap to the best answer found (cost / best - 1; 1e-12 = best)")
        ax.set_ylabel("share of states")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        atomic.save_figure(fig, files[1], dpi=110)
        return files


def sample_problems(plant="qi2019", scenario="multistep", settings=None, samples=8):
    """Horizon problems of a closed-loop DVMPC2 run, ``samples`` of them evenly over the searches."""
    params = load_plant(plant)
    sc = get_scenario(scenario)
    sc.check(params)
    ctrl = DVMPC2(params, settings)
    problems = []

    class Recorder:
        period, status = ctrl.period, "ok"

        def reset(self, m, reference=None):
            ctrl.reset(m, reference)

        def step(self, m):
            out = ctrl.step(m)
            self.status = ctrl.status
            if ctrl.status != "hold":
                problems.append(ctrl.last_problem)
            return out

    Simulator(params).run_closed_loop(Recorder(), lambda t: sc.reference(t, params), sc.duration,
                                      y0=sc.initial_position(params))
    if samples < 1:
        raise DataError(f"samples must be >= 1, got {samples}.")
    idx = np.unique(np.linspace(0, len(problems) - 1, samples).round().astype(int))
    return params, [problems[i] for i in idx]


def _entry(search, pr, p):
    """One method's answer to one state; ``time_s`` is the wall time of the solve, building a solver for
    a new problem shape excluded (``build_s``)."""
    t0 = time.perf_counter()
    res = search.solve(pr, p)
    build = float(getattr(res, "build_s", 0.0))  # building a solver for a new shape: once, not the solve
    elapsed = time.perf_counter() - t0 - build
    return {"seq": list(res.seq), "cost": float(res.cost), "feasible": bool(res.feasible), "time_s": elapsed,
            "build_s": build,
            "result": getattr(res, "status", "ok"), "status": getattr(res, "solver_status", "ok"),
            "failed": not getattr(res, "success", True), "time_limited": getattr(res, "status", "") == "time limit"}


def gap_report(plant="qi2019", scenario="multistep", *, samples=8, time_limit=20.0, settings=None) -> GapReport:
    """Run the report (see module doc); ``time_limit`` [s] caps each Bonmin/IPOPT solve."""
    params = load_plant(plant)
    ctrl = DVMPC2(params, settings)
    hold = zoh_samples(params, ctrl.period)
    np_ = ctrl.settings.n_moves * ctrl.settings.n_delta
    if np_ % hold:  # checked before the closed-loop run, not after it
        raise ConfigError(f"the free-switching problem needs the horizon n_moves*n_delta = {np_} samples to be a "
                          f"multiple of the zero-order hold ({hold} samples on this plant); choose n_delta "
                          f"(or n_moves) so that it is.")
    params, problems = sample_problems(params, scenario, settings, samples)
    p = params.to_vector()
    solvers = {"dvmpc2": searcher(params.MODEL),
               "mb_bonmin": MinlpSearch(params.MODEL, time_limit=time_limit),
               "fs_bonmin": MinlpSearch(params.MODEL, free_switching=True, hold=hold, time_limit=time_limit),
               "mb_relaxed": MinlpSearch(params.MODEL, relaxed=True, time_limit=time_limit)}
    rows = []
    for pr in problems:
        pr = dataclasses.replace(pr, hint=None, budget=0)  # the exact search, not the controller's safety net
        row = {"x0": [float(v) for v in pr.x0]}
        for m, s in solvers.items():
            row[m] = _entry(s, pr, p)
        # best answer found for this state: feasible first, then cost
        best = min((not row[m]["feasible"], row[m]["cost"]) for m in METHODS)
        for m in METHODS:
            same_class = row[m]["feasible"] == (not best[0])
            row[m]["gap"] = (row[m]["cost"] / best[1] - 1.0) if same_class and best[1] > 0 else math.inf
        rows.append(row)
    return GapReport(rows, {"plant": str(plant), "scenario": scenario, "samples": len(rows), "time_limit_s": time_limit,
                            "dvmpc2": DVMPC2(params, settings).settings.to_dict()})
