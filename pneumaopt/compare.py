"""The papers' comparison tables reproduced in simulation: the report behind ``pneumaopt compare``
(:func:`run_table2`, :func:`run_table3`, :func:`compare`).  Each run is a closed-loop run of a named
scenario (:func:`pneumaopt.run.run_scenario`); the papers' numbers are :mod:`pneumaopt.published`.

The tables
----------
The paper values (:data:`~pneumaopt.published.TABLE2_PAPER`, :data:`~pneumaopt.published.TABLE3_PAPER`,
:data:`~pneumaopt.published.SINE_PAPER`) are data with their source in :mod:`pneumaopt.published`:
mostly the papers' experiments, the 0.2 Hz sine a simulation.  Our numbers are
simulations of the preset plants with each controller's default settings (the papers' values), so
they are expected to agree in order of magnitude and, where the papers say so, in ordering — not in
value.  The orderings the papers claim are checked and reported as "holds" / "does not hold" with the
numbers (:class:`Ordering`); nothing is asserted.

Decisions where the papers and docs/design.md are silent:

* Table 3 compares the step metrics (rise time, overshoot %, SSE) on ``step30``; the sines
  (``sine02``, ``sine1``) add RMSE and the maximum and mean |e|.  Lin et al. 2021 ran its 0.2 Hz sine with
  σ = 150 (§3.4) and its 1 Hz experiment with the §5.2 settings (σ = 28, ε = 4.5, k = 55,
  e_min = 2 mm; and a wave of 0.2 Hz then 1 Hz, not our 1 Hz sine).  With ``paper_settings=True``
  (the default) :func:`run_table3` therefore adds one SMC-DS row per sine with those settings
  (:data:`SINE_PAPER_SETTINGS`), labelled in the ``settings`` column; the rows with default
  settings stay.  The paper's sine numbers are shown beside every SMC-DS row of that sine, with the
  settings they were obtained with in ``paper_note``.
* The orderings of Qi, Bone & Zhang 2019 are checked at each mass separately (the paper's Table 2 has them at
  every mass); those of Lin et al. 2021 on ``step30``.  An ordering whose controllers were not run (a
  reduced table) is left out; one whose metric is undefined (NaN) is reported as "not evaluated".
* The figures overlay the controllers on the nominal case (the plant's own mass; default settings).
* The CSV tables have one row per run: ``controller``, ``scenario``, ``mass_kg`` (simulated),
  ``model_mass_kg`` (the controller's model), our metric under its key of docs/design.md §6 and the paper's
  beside it as ``<key>_paper`` (NaN where the paper has none), the tracking errors, the timing
  (``step_us_median``, ``step_us_p99``, ``step_us_max``, ``steps``, ``throughput``, ``wall_s``), the
  step statuses (``"ok=3900;hold=80"``), ``success``, ``message`` and the run's ``log`` file.
* A run's log samples the valve commands at each row's time (docs/design.md §4); the DS and PWM controllers
  switch on a 0.1 ms grid inside the 1 ms rows, so SPS is computed from the command grid
  (:meth:`SimResult.metrics`), not from the log's rows.
"""
from __future__ import annotations

import dataclasses
import math
import types
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import atomic
from .controllers.base import ControllerConfig
from .errors import ConfigError, DataError, suggest
from .metrics import METRIC_UNITS
from .params import load_plant
from .provenance import provenance
from .published import (SINE_PAPER, SINE_PAPER_SETTINGS, TABLE2_METRICS, TABLE2_PAPER, TABLE2_SOURCE, TABLE3_METRICS,
                        TABLE3_PAPER, TABLE3_SOURCE)
from .results import Result, StatusTable, fmt
from .run import ERROR_KEYS, ERROR_UNITS, RunResult, require_controllers, resolve_controller, run_scenario, \
    sensor_model, step_time_text, step_timing
from .scenarios import MASS_VARIANTS, get_scenario

__all__ = ["TABLE2_CONTROLLERS", "TABLE3_CONTROLLERS", "TABLE3_SCENARIOS", "TABLES", "Ordering", "TableResult",
           "CompareResult", "run_table2", "run_table3", "compare"]

TABLE2_CONTROLLERS = ("smc3", "dvmpc1", "dvmpc2")
TABLE3_CONTROLLERS = ("smc-ds", "pid-ds", "pid-pwm")
#: the extended tables (``--tuned`` runs these): Table 2 adds SMC7, MBC7 and DVMPC2 over seven modes,
#: Table 3 adds MBC7 (Lin et al. 2021's comparator)
TABLE2_EXTENDED = ("smc3", "smc7", "mbc7", "dvmpc1", "dvmpc2", "dvmpc2-7")
TABLE3_EXTENDED = ("smc-ds", "pid-ds", "pid-pwm", "mbc7")
#: row labels that are a registered controller with fixed settings
VARIANTS: Mapping[str, tuple[str, dict]] = types.MappingProxyType({"dvmpc2-7": ("dvmpc2", {"modes": 7})})
TABLE3_SCENARIOS = ("step30", "sine02", "sine1")

#: ``--table`` values -> the tables they run
TABLES: Mapping[str, tuple[str, ...]] = types.MappingProxyType(
    {"qi2019": ("table2",), "lin2021": ("table3",), "all": ("table2", "table3")})

_LABEL = {"smc3": "SMC3", "dvmpc1": "DVMPC1", "dvmpc2": "DVMPC2", "smc-ds": "SMC-DS", "pid-ds": "PID-DS",
          "pid-pwm": "PID-PWM", "smc7": "SMC7", "mbc7": "MBC7", "dvmpc2-7": "DVMPC2 (7 modes)"}


def base_name(label: str) -> str:
    """The registered controller behind a row label (a variant's base, else the label itself)."""
    return VARIANTS[label][0] if label in VARIANTS else label


def config_for(label: str, configs: "Mapping[str, ControllerConfig] | None" = None) -> ControllerConfig:
    """The config a row label runs: ``configs[label]`` if given, else the default settings (with a
    variant's fixed settings)."""
    if configs and label in configs:
        return configs[label]
    if label in VARIANTS:
        name, values = VARIANTS[label]
        cfg = resolve_controller(name)
        return ControllerConfig(name, cfg.settings.replace(**values), {}, label)
    return resolve_controller(label)


def _label(name: str) -> str:
    return _LABEL.get(name, name)








# ---- orderings ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Ordering:
    """A claim of a seed that one controller beats another on a metric, checked on our runs.

    claim  : the claim in words; ``source`` where the paper makes it
    metric : the metric key; ``better``/``worse``: the controllers; ``case``: where it was checked
    values : (better's value, worse's value); ``holds``: None when a value is undefined
    """

    claim: str
    source: str
    metric: str
    better: str
    worse: str
    case: str
    values: tuple[float, float]
    holds: bool | None

    @property
    def verdict(self) -> str:
        return "not evaluated" if self.holds is None else ("holds" if self.holds else "does not hold")

    def text(self) -> str:
        unit = {**METRIC_UNITS, **ERROR_UNITS}.get(self.metric, "")
        a, b = self.values
        rel = "<" if self.holds else (">=" if self.holds is False else "?")
        return (f"{self.claim} [{self.case}]: {self.verdict} ({_label(self.better)} {a:.4g} {rel} "
                f"{_label(self.worse)} {b:.4g} {unit})")

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.claim, "source": self.source, "metric": self.metric, "better": self.better,
                "worse": self.worse, "case": self.case, "values": list(self.values), "holds": self.holds,
                "verdict": self.verdict}


def _ordering(claim, source, metric, better, worse, case, a, b) -> Ordering:
    holds = None if (math.isnan(a) or math.isnan(b)) else bool(a < b)
    return Ordering(claim, source, metric, better, worse, case, (float(a), float(b)), holds)


# ---- tables ---------------------------------------------------------------------------------------
#: the status words of a :class:`TableResult` and a :class:`CompareResult`
TABLE_STATUS = StatusTable("comparison table", {
    "ok": (True, "every run of the table reached its end"),
    "failed runs": (False, "some runs failed; their rows hold NaN metrics and their logs what was computed"),
})


@dataclasses.dataclass
class TableResult(Result):
    """One comparison table: rows (a pandas DataFrame, one row per run), the runs, the orderings,
    per-controller timing and the files written.

    name     : ``"table2_qi2019"`` or ``"table3_lin2021"``; ``title`` and ``source`` describe it
    rows     : DataFrame with our metrics beside the paper's (``<metric>_paper``), timing, statuses
    timing   : DataFrame, one row per controller: steps, step_us_median/p99/max over all its steps,
               throughput [simulated s per wall s] over all its runs
    files    : name -> path of the files written (``csv``, ``figure``, ``log:<case>``)
    """

    name: str
    title: str
    source: str
    rows: Any
    runs: list[RunResult]
    orderings: list[Ordering]
    timing: Any
    files: dict[str, Path]
    sensors: str

    STATUS = TABLE_STATUS

    @property
    def status(self) -> str:
        return "ok" if all(r.success for r in self.runs) else "failed runs"

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        return _message(len(self.runs), self.failures())

    def failures(self) -> list[str]:
        return [f"{r.config.name} on {r.scenario.label}: {r.message}" for r in self.runs if not r.success]

    def format(self) -> str:
        """The table as text: paper beside simulation, the orderings, and the timing."""
        if self.name.startswith("table2"):
            body = _format_table2(self.rows)
        else:
            body = _format_table3(self.rows)
        lines = [self.title, f"paper: {self.source}",
                 f"sim:   this simulation, sensors {self.sensors}, "
                 f"{'each controller' + chr(39) + 's default settings' if set(self.rows.get('settings', ['defaults'])) <= {'defaults'} else 'the settings named in each row'}"
                 f", controller model at the nominal mass", "", body, "", "Orderings claimed by the paper (checked on the simulation):"]
        lines += [f"  {o.text()}" for o in self.orderings] or ["  (none: their controllers were not all run)"]
        lines += ["", "Compute time per controller step and closed-loop throughput:", _format_timing(self.timing)]
        if self.files:
            lines += ["", "Files: " + ", ".join(str(v) for k, v in self.files.items() if not k.startswith("log:"))
                      + (f" and {sum(k.startswith('log:') for k in self.files)} run logs in "
                         f"{next((v.parent for k, v in self.files.items() if k.startswith('log:')), '')}"
                         if any(k.startswith("log:") for k in self.files) else "")]
        for f in self.failures():
            lines.append(f"FAILED: {f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "source": self.source, "sensors": self.sensors,
                **self.result_fields(), "failures": self.failures(),
                "rows": self.rows.to_dict(orient="records"),
                "orderings": [o.to_dict() for o in self.orderings],
                "timing": self.timing.to_dict(orient="records"),
                "files": {k: str(v) for k, v in self.files.items()}}




def _grid(header: list[list[str]], rows: list[list[str]], left: int = 2) -> str:
    """A text table; the first ``left`` columns are left-aligned, the others right-aligned."""
    allrows = header + rows
    widths = [max(len(r[i]) for r in allrows) for i in range(len(allrows[0]))]
    out = []
    for r in allrows:
        out.append("  ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
    out.insert(len(header), "  ".join("-" * w for w in widths))
    return "\n".join(out)


def _format_table2(rows) -> str:
    head1 = ["controller", "settings", "mass"]
    head2 = ["", "", "[kg]"]
    for m in TABLE2_METRICS:
        head1 += [f"{m.upper()} [{METRIC_UNITS[m]}]", ""]
        head2 += ["paper", "sim"]
    body = []
    head1.append("status")
    head2.append("")
    for _, r in rows.iterrows():
        line = [_label(r["controller"]), str(r.get("settings", "defaults")), f"{r['mass_kg']:g}"]
        for m in TABLE2_METRICS:
            line += [fmt(r[f"{m}_paper"]), fmt(r[m])]
        body.append(line + [_status(r)])
    return _grid([head1, head2], body, left=3)


def _status(row) -> str:
    """A row's status words (pneumaopt.flags), or the run's status word ("ok", "diverged")."""
    return str(row.get("flags") or row.get("run_status") or "ok").replace("; ", ", ")


def _format_table3(rows) -> str:
    steps = rows[rows["scenario"] == "step30"]
    sines = rows[rows["scenario"] != "step30"]
    parts = []
    if len(steps):
        head1, head2 = ["controller", "scenario", "settings"], ["", "", ""]
        for m, title in (("rise", "rise [s]"), ("os_pct", "OS [%]"), ("sse", "SSE [mm]")):
            head1 += [title, ""]
            head2 += ["paper", "sim"]
        head1 += ["OS [mm]", "SPS [1/s]", "status"]
        head2 += ["sim", "sim", ""]
        body = []
        for _, r in steps.iterrows():
            line = [_label(r["controller"]), r["scenario"], str(r.get("settings", "defaults"))]
            for m in ("rise", "os_pct", "sse"):
                line += [fmt(r[f"{m}_paper"]), fmt(r[m])]
            line += [fmt(r["os"]), fmt(r["sps"]), _status(r)]
            body.append(line)
        parts.append(_grid([head1, head2], body, left=3))
    if len(sines):
        head1 = ["controller", "scenario", "settings", "RMSE [mm]", "max|e| [mm]", "", "mean|e| [mm]", "", "SPS [1/s]",
                 "status"]
        head2 = ["", "", "", "sim", "paper", "sim", "paper", "sim", "sim", ""]
        body = []
        for _, r in sines.iterrows():
            body.append([_label(r["controller"]), r["scenario"], r["settings"], fmt(r["rmse"]),
                         fmt(r["max_abs_e_paper"]), fmt(r["max_abs_e"]), fmt(r["mean_abs_e_paper"]),
                         fmt(r["mean_abs_e"]), fmt(r["sps"]), _status(r)])
        text = _grid([head1, head2], body, left=3)
        notes = sorted({r["paper_note"] for _, r in sines.iterrows() if r["paper_note"]})
        parts.append(text + "".join(f"\n  paper values: {n}" for n in notes))
    return "\n\n".join(parts)


def _format_timing(timing) -> str:
    head = [["controller", "steps", "median", "p99", "max", "throughput [sim s/wall s]"]]
    body = []
    for _, r in timing.iterrows():   # each time in the unit that reads best (us, ms, s)
        body.append([_label(r["controller"]), f"{int(r['steps'])}", step_time_text(r["step_us_median"]),
                     step_time_text(r["step_us_p99"]), step_time_text(r["step_us_max"]), fmt(r["throughput"], 3)])
    return _grid(head, body, left=1)


def _timing_frame(runs: Sequence[RunResult]):
    import pandas as pd
    out = []
    names = list(dict.fromkeys(r.config.name for r in runs))
    for name in names:
        mine = [r for r in runs if r.config.name == name]
        steps = np.concatenate([r.result.compute_s for r in mine if r.result.compute_s is not None] or [np.empty(0)])
        t = step_timing(steps)
        sim_s = sum(r.timing()["simulated_s"] for r in mine)
        wall = sum(r.wall_s for r in mine)
        out.append({"controller": name, "steps": t["steps"], "step_us_median": t["step_us_median"],
                    "step_us_p99": t["step_us_p99"], "step_us_max": t["step_us_max"],
                    "throughput": sim_s / wall if wall > 0 else math.nan, "wall_s": wall})
    return pd.DataFrame(out, columns=["controller", "steps", "step_us_median", "step_us_p99", "step_us_max",
                                      "throughput", "wall_s"])


def _run_columns(run: RunResult) -> dict[str, Any]:
    """The columns every table has for a run: metrics, errors, timing, statuses, success."""
    t = run.timing()
    return {**run.metrics(), **run.errors(),
            "step_us_median": t["step_us_median"], "step_us_p99": t["step_us_p99"], "step_us_max": t["step_us_max"],
            "steps": t["steps"], "throughput": t["throughput"], "wall_s": t["wall_s"],
            "statuses": ";".join(f"{k}={v}" for k, v in run.status_counts().items()),
            "success": run.success, "run_status": run.run_status,
            "flags": "; ".join(f.word for f in run.flags), "message": run.message}


def _prepare_out(out) -> Path | None:
    if out is None:
        return None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise DataError(f"--out {str(path)!r} is a file; expected a directory for the tables, figures and logs. "
                        f"Give a directory path (it is created if missing).")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _write_logs(runs: Sequence[RunResult], keys: Sequence[str], folder: Path, files: dict[str, Path]) -> list[str]:
    from .logs import write_log
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for run, key in zip(runs, keys):
        log = run.log()
        if log is None:
            paths.append("")
            continue
        p = folder / f"{key}.csv"
        write_log(p, log)
        files[f"log:{key}"] = p
        paths.append(str(p))
    return paths


#: line styles of the overlaid controllers: the first drawn is the widest, so none hides another
_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)), (0, (1, 1)))


def _figure(panels: list[tuple[str, list[RunResult]]], path: Path, title: str) -> Path:
    """One row per case: position with the reference (left) and the tracking error (right), the
    controllers overlaid in distinct colours, styles and decreasing widths (each stays visible
    where curves coincide), a time axis label on every panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.0, 1.4 + 3.0 * len(panels)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 2, squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    for (ax, ax_e), (name, runs) in zip(axes, panels):
        if runs:
            res = runs[0].result
            ax.plot(res.t, res.y_ref * 1e3, color="0.55", lw=2.4, ls="-", drawstyle="steps-post",
                    label="reference", zorder=1)
        width = 2.6
        for k, run in enumerate(runs):
            res, n = run.result, run.n_valid
            label = (getattr(run, "label", None) or _label(run.config.name)) + (
                "" if run.success else f" ({run.run_status})")
            style = {"color": f"C{k}", "lw": width, "ls": _STYLES[k % len(_STYLES)], "alpha": 0.9, "zorder": 2 + k}
            ax.plot(res.t[:n], res.y[:n] * 1e3, label=label, **style)
            ax_e.plot(res.t[:n], (res.y_ref[:n] - res.y[:n]) * 1e3, label=label, **style)
            width = max(1.0, width - 0.5)
        ax_e.axhline(0.0, color="0.3", lw=0.6, zorder=0)
        ax.set_ylabel("position [mm]")
        ax_e.set_ylabel("error y_ref - y [mm]")
        ax.set_title(name, fontsize="medium", loc="left")
        ax_e.set_title("tracking error", fontsize="medium", loc="left")
        for a in (ax, ax_e):
            a.set_xlabel("time [s]")
            a.grid(True, lw=0.4, alpha=0.5)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(title)
    atomic.save_figure(fig, path, dpi=110)
    return path


def run_table2(*, masses: Sequence[float] = MASS_VARIANTS["qi2019"], controllers: Sequence[str] = TABLE2_CONTROLLERS,
               plant="qi2019", scenario: str = "multistep", sensors: str = "ideal", seed: int = 0,
               out=None, native: bool | None = None, configs: "Mapping[str, ControllerConfig] | None" = None,
               settings_label: str = "defaults", run=run_scenario) -> TableResult:
    """Qi, Bone & Zhang 2019, Table 2 in simulation: each controller at each mass on ``multistep``.

    The controllers are built from the nominal plant (``plant`` as loaded, 2.14 kg for the preset);
    the simulator runs the plant at each of ``masses`` [kg] — the mass-mismatch experiment.  With
    ``out`` (a directory) writes ``table2_qi2019.csv``, ``table2_qi2019.png`` (the nominal case) and
    each run's log under ``logs/table2_qi2019/``.

    ``controllers`` are row labels: registered names or :data:`VARIANTS` (``"dvmpc2-7"``); ``configs``
    (label -> config) replaces a label's default settings, and ``settings_label`` names them in the
    ``settings`` column ("defaults", "tuned").  ``run`` runs one case (``run_scenario``'s signature;
    ``compare --tuned`` passes one that serves runs it made ahead).
    """
    import pandas as pd

    require_controllers([base_name(c) for c in controllers])
    masses = [float(m) for m in masses]
    folder = _prepare_out(out)
    params = load_plant(plant)
    runs: list[RunResult] = []
    labels: list[str] = []
    cfgs = {label: config_for(label, configs) for label in controllers}
    for mass in masses:
        for label in controllers:
            runs.append(run(plant, cfgs[label], scenario, mass=mass, sensors=sensors, seed=seed, native=native))
            labels.append(label)
    records = []
    for label, run in zip(labels, runs):
        paper = TABLE2_PAPER.get((label, round(run.mass, 2)), {}) if scenario == "multistep" else {}
        rec = {"controller": label, "scenario": run.scenario.name, "settings": settings_label, "mass_kg": run.mass,
               "model_mass_kg": run.model_mass}
        cols = _run_columns(run)
        for m in TABLE2_METRICS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = paper.get(m, math.nan)
        rec.update({k: v for k, v in cols.items() if k not in rec})
        records.append(rec)
    rows = pd.DataFrame.from_records(records)
    orderings = []
    src = "Qi, Bone & Zhang 2019, §5.2 and Table 2"
    for mass in masses:
        by = {label: r for label, r in zip(labels, runs) if r.mass == mass}
        case = f"{mass:g} kg"
        m = {n: by[n].metrics() for n in by}
        if "dvmpc2" in m and "smc3" in m:
            for metric in ("itae", "rmse"):
                orderings.append(_ordering(f"DVMPC2 has a lower {metric.upper()} than SMC3", src, metric, "dvmpc2",
                                           "smc3", case, m["dvmpc2"][metric], m["smc3"][metric]))
        if "dvmpc2" in m and "dvmpc1" in m:
            orderings.append(_ordering("DVMPC2 has a lower SPS than DVMPC1", src, "sps", "dvmpc2", "dvmpc1", case,
                                       m["dvmpc2"]["sps"], m["dvmpc1"]["sps"]))
        # seven modes (Qi et al. 2019 §1 citing Hodgson et al. 2012, and their conclusion's expectation)
        for better, worse, claim_src in (("smc7", "smc3", "Qi et al. 2019 §1 (Hodgson et al. 2012)"),
                                         ("dvmpc2-7", "dvmpc2", "Qi et al. 2019 §6 (expected of seven modes)")):
            if better in m and worse in m:
                for metric, what in (("os", "overshoots less"), ("sps", "switches less")):
                    orderings.append(_ordering(f"{_label(better)} {what} than {_label(worse)}", claim_src, metric,
                                               better, worse, case, m[better][metric], m[worse][metric]))
    name = "table2_qi2019"
    files: dict[str, Path] = {}
    if folder is not None:
        keys = [f"{label}_{r.mass:g}kg" for label, r in zip(labels, runs)]
        rows["log"] = _write_logs(runs, keys, folder / "logs" / name, files)
        csv = folder / f"{name}.csv"
        atomic.write_text(csv, rows.to_csv(index=False))
        files["csv"] = csv
        nominal = [r for r in runs if math.isclose(r.mass, params.mass)] or [r for r in runs if r.mass == masses[0]]
        for r, label in zip(runs, labels):
            r.label = _label(label)
        files["figure"] = _figure([(f"{scenario}, {nominal[0].mass:g} kg (nominal)", nominal)],
                                  folder / f"{name}.png", f"Qi, Bone & Zhang 2019, Table 2 in simulation ({params.MODEL})")
    title = f"Qi, Bone & Zhang 2019, Table 2 in simulation: {params.MODEL}, scenario {scenario}, masses " \
            f"{', '.join(f'{m:g}' for m in masses)} kg"
    return TableResult(name, title, TABLE2_SOURCE, rows, runs, orderings, _timing_frame(runs), files, sensors)


def run_table3(*, controllers: Sequence[str] = TABLE3_CONTROLLERS, scenarios: Sequence[str] = TABLE3_SCENARIOS,
               paper_settings: bool = True, plant="lin2021", sensors: str = "ideal", seed: int = 0, out=None,
               native: bool | None = None, configs: "Mapping[str, ControllerConfig] | None" = None,
               settings_label: str = "defaults", run=run_scenario) -> TableResult:
    """Lin et al. 2021, Table 3 in simulation: each controller on ``step30`` (rise time, overshoot %, SSE)
    and on the sines (RMSE, max and mean |e|), on the nominal plant (1.2 kg for the preset).

    ``paper_settings``: add SMC-DS rows with the settings Lin et al. 2021 used for its sines (module docs).
    With ``out`` writes ``table3_lin2021.csv``, ``table3_lin2021.png`` and the run logs under
    ``logs/table3_lin2021/``.  ``run`` runs one case, as in :func:`run_table2`.
    """
    import pandas as pd

    require_controllers([base_name(c) for c in controllers])
    for s in scenarios:
        get_scenario(s)
    folder = _prepare_out(out)
    params = load_plant(plant)
    cases: list[tuple[str, str, str, ControllerConfig]] = []   # (key, scenario, settings label, config)
    for scn in scenarios:
        for name in controllers:
            cfg = config_for(name, configs)
            cases.append((f"{name}_{scn}", scn, settings_label, cfg))
            if paper_settings and name == "smc-ds" and scn in SINE_PAPER_SETTINGS:
                label, values = SINE_PAPER_SETTINGS[scn]
                cases.append((f"{name}-paper_{scn}", scn, label,
                              ControllerConfig(name, cfg.settings.replace(**values), {}, f"{name} ({label})")))
    runs = [run(plant, cfg, scn, sensors=sensors, seed=seed, native=native) for _, scn, _, cfg in cases]
    records = []
    for (key, scn, label, cfg), run in zip(cases, runs):
        cols = _run_columns(run)
        step_paper = TABLE3_PAPER.get(cfg.name, {}) if scn == "step30" else {}
        sine_paper = SINE_PAPER.get((cfg.name, scn), {})
        rec = {"controller": cfg.name, "scenario": scn, "settings": label, "mass_kg": run.mass,
               "model_mass_kg": run.model_mass}
        for m in TABLE3_METRICS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = step_paper.get(m, math.nan)
        rec["rmse"] = cols["rmse"]
        for m in ERROR_KEYS:
            rec[m] = cols[m]
            rec[f"{m}_paper"] = sine_paper.get(m, math.nan)
        rec["paper_note"] = sine_paper.get("note", "") or ("Lin et al. 2021, Table 3, experiment" if step_paper else "")
        rec.update({k: v for k, v in cols.items() if k not in rec})
        records.append(rec)
    rows = pd.DataFrame.from_records(records)
    orderings = []
    src = "Lin et al. 2021, Table 3 and §5.1"
    step = {cfg.name: run for (_, scn, label, cfg), run in zip(cases, runs)
            if scn == "step30" and label == settings_label}
    for better, worse in (("smc-ds", "pid-pwm"), ("pid-ds", "pid-pwm"), ("smc-ds", "pid-ds"), ("smc-ds", "mbc7")):
        if better in step and worse in step:
            orderings.append(_ordering(f"{_label(better)} overshoots less than {_label(worse)}", src, "os_pct",
                                       better, worse, "step30", step[better].metrics()["os_pct"],
                                       step[worse].metrics()["os_pct"]))
    if "smc-ds" in step and "mbc7" in step:  # Lin et al. 2021, §5.1: DS needs more switching than MBC7
        orderings.append(_ordering("MBC7 switches less than SMC-DS", "Lin et al. 2021, §5.1", "sps", "mbc7", "smc-ds",
                                   "step30", step["mbc7"].metrics()["sps"], step["smc-ds"].metrics()["sps"]))
    name = "table3_lin2021"
    files: dict[str, Path] = {}
    if folder is not None:
        rows["log"] = _write_logs(runs, [c[0] for c in cases], folder / "logs" / name, files)
        csv = folder / f"{name}.csv"
        atomic.write_text(csv, rows.to_csv(index=False))
        files["csv"] = csv
        panels = []
        for scn in scenarios:
            mine = [run for (_, s, label, _), run in zip(cases, runs) if s == scn and label == settings_label]
            panels.append((f"{scn}, {params.mass:g} kg (nominal), default settings", mine))
        files["figure"] = _figure(panels, folder / f"{name}.png", f"Lin et al. 2021, Table 3 in simulation ({params.MODEL})")
    title = f"Lin et al. 2021, Table 3 in simulation: {params.MODEL}, scenarios {', '.join(scenarios)}, mass {params.mass:g} kg"
    return TableResult(name, title, TABLE3_SOURCE, rows, runs, orderings, _timing_frame(runs), files, sensors)


def _message(runs: int, failures: Sequence[str]) -> str:
    if not failures:
        return f"all {runs} runs reached their end"
    return f"{len(failures)} of {runs} runs failed, first: {failures[0]}"


@dataclasses.dataclass
class CompareResult(Result):
    """The tables of one ``pneumaopt compare``: ``tables`` (name -> :class:`TableResult`) and the
    ``provenance`` of the report (:func:`pneumaopt.provenance.provenance`)."""

    tables: dict[str, TableResult]
    provenance: dict = dataclasses.field(default_factory=dict)

    STATUS = TABLE_STATUS

    @property
    def status(self) -> str:
        return "ok" if all(t.success for t in self.tables.values()) else "failed runs"

    @property
    def success(self) -> bool:
        return self.STATUS.success(self.status)

    @property
    def message(self) -> str:
        return _message(sum(len(t.runs) for t in self.tables.values()), self.failures())

    def failures(self) -> list[str]:
        return [f for t in self.tables.values() for f in t.failures()]

    def format(self) -> str:
        return ("\n\n" + "=" * 100 + "\n\n").join(t.format() for t in self.tables.values())

    def to_dict(self) -> dict[str, Any]:
        return {"tables": {k: t.to_dict() for k, t in self.tables.items()}, **self.result_fields(),
                "failures": self.failures(), "provenance": dict(self.provenance)}


def compare(table: str = "all", *, out=None, sensors: str = "ideal", seed: int = 0,
            native: bool | None = None) -> CompareResult:
    """Run the comparison tables ``table`` (``"qi2019"``: Qi, Bone & Zhang 2019, Table 2; ``"lin2021"``: Lin et al. 2021
    Table 3; ``"all"``: both).  Every controller needed is checked before anything runs."""
    if table not in TABLES:
        raise ConfigError(f"unknown table {table!r}; expected one of {', '.join(TABLES)}." + suggest(str(table), TABLES))
    sensor_model(sensors, seed)
    wanted = TABLES[table]
    need = (TABLE2_CONTROLLERS if "table2" in wanted else ()) + (TABLE3_CONTROLLERS if "table3" in wanted else ())
    require_controllers(need)
    tables: dict[str, TableResult] = {}
    if "table2" in wanted:
        t = run_table2(sensors=sensors, seed=seed, out=out, native=native)
        tables[t.name] = t
    if "table3" in wanted:
        t = run_table3(sensors=sensors, seed=seed, out=out, native=native)
        tables[t.name] = t
    return CompareResult(tables, provenance("pneumaopt compare", table=table, sensors=sensors, seed=int(seed)))
