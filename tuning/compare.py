"""``pneumaopt compare --tuned``: tune every controller of a table with the same job and budget, then
report the table with the tuned settings, the default settings and the papers' numbers side by side.

The jobs (one per table, the same for every controller of it; only the free settings differ):

* **qi2019 (Table 2)** — Qi, Bone & Zhang 2019, §4: minimise the ITAE of the ``multistep`` run on the
  nominal plant (2.14 kg) subject to SPS ≤ 15 1/s.  Controllers: SMC3, SMC7, MBC7, DVMPC1, DVMPC2 and
  DVMPC2 over seven modes.
* **lin2021 (Table 3)** — Lin et al. 2021 tune by hand and report rise time, overshoot and steady-state
  error; this project's choice, the same for every controller: minimise the ITAE of ``step30`` on the
  nominal plant (1.2 kg) subject to an overshoot of at most 5 % (``os_pct ≤ 5``) — no switching bound,
  since differential switching opens every valve each period by design.  Controllers: SMC-DS, PID-DS,
  PID-PWM and MBC7.  The tuned Table 3 reports ``step30`` (the job's scenario; the sines of the
  untuned table are left out to keep the run short).

Free settings and their bounds are :data:`SPACES` (the start point is each controller's default).
DVMPC2 keeps the paper's horizon (Nm 4, Ndelta 32: the size it runs in real time at) and tunes its
weights, threshold and d; DVMPC1 tunes its horizon.  SMC7's three thresholds are searched in disjoint
ranges so that every point is nested.  A controller whose search finds no feasible point keeps its
default settings, labelled so.

Files under ``--out``: ``tuning/<table>/<label>.job.toml`` (each job) and ``tuning/<table>/<label>/``
(its journal, history, summary), the tuned
configs ``tuned/<table>/<label>.toml``, and the combined tables ``<table>_tuned.csv`` (rows with
``settings`` = "tuned" and "defaults").
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from pneumaopt.compare import (TABLE2_EXTENDED, TABLE3_EXTENDED, TABLES, CompareResult, TableResult, base_name,
                               config_for, run_table2, run_table3)
from pneumaopt.controllers.base import ControllerConfig, parse_controller_toml
from pneumaopt.errors import ConfigError, suggest
from pneumaopt.provenance import provenance
from pneumaopt.run import require_controllers, sensor_model

from .job import parse_job
from .runner import tune

#: free settings per row label: (name, low, high, log)
SPACES: Mapping[str, tuple[tuple[str, float, float, bool], ...]] = {
    "smc3": (("omega", 20.0, 300.0, True), ("xi", 0.3, 4.0, False), ("epsilon", 1e-4, 5e-3, True)),
    "smc7": (("omega", 20.0, 300.0, True), ("xi", 0.3, 4.0, False), ("epsilon", 1e-4, 1e-3, True),
             ("epsilon2", 1e-3, 3e-3, True), ("epsilon3", 3e-3, 1.5e-2, True)),
    "mbc7": (("omega", 20.0, 300.0, True), ("xi", 0.3, 4.0, False), ("epsilon", 1e-4, 5e-3, True),
             ("k", 1.0, 300.0, True)),
    "dvmpc1": (("n_p", 10, 150, False),),
    "dvmpc2": (("lambda1", 1e-3, 1.0, True), ("lambda2", 0.1, 50.0, True), ("v_threshold", 1.0, 1000.0, True),
               ("d", 1e-6, 1e-3, True)),
    "smc-ds": (("sigma", 5.0, 200.0, True), ("eps", 0.5, 50.0, True), ("k", 5.0, 200.0, True),
               ("e_min", 2e-4, 3e-3, False)),
    "pid-ds": (("kp", 0.01, 1.0, True), ("ki", 1e-4, 0.1, True), ("kd", 1e-5, 0.02, True)),
    "pid-pwm": (("kp", 0.01, 1.0, True), ("ki", 1e-4, 0.1, True), ("kd", 1e-5, 0.02, True)),
}
SPACES["dvmpc2-7"] = SPACES["dvmpc2"]

#: the job of each table: plant, scenario, objective, constraint (metric, max), controllers
JOBS: Mapping[str, Mapping[str, Any]] = {
    "table2": {"plant": "qi2019", "scenario": "multistep", "objective": "itae", "constraint": ("sps", 15.0),
               "controllers": TABLE2_EXTENDED},
    "table3": {"plant": "lin2021", "scenario": "step30", "objective": "itae", "constraint": ("os_pct", 5.0),
               "controllers": TABLE3_EXTENDED},
}


def job_text(table: str, label: str, *, budget: int, backend: str, seed: int = 0) -> str:
    """The tuning job of ``label`` in ``table`` as job-file TOML (see the module doc)."""
    spec = JOBS[table]
    name = base_name(label)
    fixed = config_for(label).settings.to_dict()
    free_names = {f[0] for f in SPACES[label]}
    fixed = {k: v for k, v in fixed.items() if k not in free_names}
    lines = [f'[plant]\npreset = "{spec["plant"]}"', "", f'[controller]\nname = "{name}"',
             "settings = { " + ", ".join(f"{k} = {v!r}" for k, v in fixed.items()) + " }"]
    for fname, low, high, log in SPACES[label]:
        lines += ["", "[[free]]", f'name = "{fname}"', f"low = {low!r}", f"high = {high!r}",
                  f"log = {'true' if log else 'false'}"]
    metric, bound = spec["constraint"]
    lines += ["", "[[scenario]]", f'name = "{spec["scenario"]}"', "", "[objective]", f'metric = "{spec["objective"]}"',
              "", "[[constraint]]", f'metric = "{metric}"', f"max = {bound!r}", "", "[backend]", f'name = "{backend}"',
              f"seed = {int(seed)}", "", "[budget]", f"evaluations = {int(budget)}", ""]
    return "\n".join(lines)


@dataclasses.dataclass
class TunedEntry:
    """One controller of a tuned table: its config (tuned, or the defaults if no feasible point),
    ``tuned`` whether the search found one, and the tuning result."""

    label: str
    config: ControllerConfig
    tuned: bool
    result: Any


def tune_table(table: str, out: Path, *, budget: int = 60, backend: str = "nomad", workers: int = 1,
               seed: int = 0, progress: bool = False) -> dict[str, TunedEntry]:
    """Tune every controller of ``table`` ("table2" or "table3") with the table's job (module doc)."""
    entries = {}
    for label in JOBS[table]["controllers"]:
        text = job_text(table, label, budget=budget, backend=backend, seed=seed)
        folder = out / "tuning" / table / label
        folder.parent.mkdir(parents=True, exist_ok=True)
        job_file = folder.parent / f"{label}.job.toml"   # beside the tuning folder, which tune owns
        from pneumaopt import atomic
        atomic.write_text(job_file, text)
        job = parse_job(text, where=str(job_file))
        res = tune(job, folder, workers=workers, progress=progress, plot=False)
        if res.success:
            cfg = parse_controller_toml(Path(res.files["tuned"]).read_text(encoding="utf-8"), res.files["tuned"])
            cfg = ControllerConfig(cfg.name, cfg.settings, cfg.provenance, f"{label} (tuned)")
            dest = out / "tuned" / table / f"{label}.toml"
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic.write_text(dest, cfg.to_toml())
            entries[label] = TunedEntry(label, cfg, True, res)
        else:
            entries[label] = TunedEntry(label, config_for(label), False, res)
    return entries


def _merge(tuned: TableResult, default: TableResult, entries: Mapping[str, TunedEntry], folder: Path | None,
           budget: int, backend: str) -> TableResult:
    rows = pd.concat([tuned.rows, default.rows], ignore_index=True)
    untuned = {k for k, e in entries.items() if not e.tuned}
    if untuned:  # a controller whose search found no feasible point ran with its defaults: say so
        mask = (rows["settings"] == "tuned") & rows["controller"].isin(untuned)
        rows.loc[mask, "settings"] = "defaults (no feasible tuned point)"
    orderings = [dataclasses.replace(o, case=f"{o.case}, tuned") for o in tuned.orderings] + \
                [dataclasses.replace(o, case=f"{o.case}, defaults") for o in default.orderings]
    files = {}
    if folder is not None:
        from pneumaopt import atomic
        csv = folder / f"{tuned.name}_tuned.csv"
        atomic.write_text(csv, rows.to_csv(index=False))
        files["csv"] = csv
        for label, e in entries.items():
            if e.tuned:
                files[f"tuned:{label}"] = folder / "tuned" / tuned.name.split("_")[0] / f"{label}.toml"
    title = (f"{tuned.title} — tuned ({backend}, {budget} evaluations per controller, the same job for all) "
             f"beside the default settings")
    return TableResult(tuned.name, title, tuned.source, rows, tuned.runs + default.runs, orderings,
                       tuned.timing, files, tuned.sensors)


def compare_tuned(table: str = "all", *, out=None, budget: int = 60, backend: str = "nomad", workers: int = 1,
                  sensors: str = "ideal", seed: int = 0, progress: bool = False) -> CompareResult:
    """Tune, then run the extended tables with tuned and default settings (module doc)."""
    if table not in TABLES:
        raise ConfigError(f"unknown table {table!r}; expected one of {', '.join(TABLES)}." + suggest(str(table), TABLES))
    if out is None:
        raise ConfigError("compare --tuned needs --out DIR: the tuning journals and the tuned configs are written "
                          "there (and a rerun with the same DIR resumes them).")
    if int(budget) < 1:
        raise ConfigError(f"--budget must be >= 1 evaluation per controller, got {budget}.")
    sensor_model(sensors, seed)
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"--out {str(folder)!r} is a file; give a directory.")
    folder.mkdir(parents=True, exist_ok=True)
    wanted = TABLES[table]
    for t in wanted:
        require_controllers([base_name(c) for c in JOBS[t]["controllers"]])
    tables = {}
    for t in wanted:
        entries = tune_table(t, folder, budget=budget, backend=backend, workers=workers, seed=seed, progress=progress)
        configs = {k: e.config for k, e in entries.items()}
        runner = run_table2 if t == "table2" else run_table3
        kw = {"paper_settings": False, "scenarios": ("step30",)} if t == "table3" else {}
        ctrls = JOBS[t]["controllers"]
        tuned = runner(controllers=ctrls, configs=configs, settings_label="tuned", sensors=sensors, seed=seed, **kw)
        default = runner(controllers=ctrls, sensors=sensors, seed=seed, **kw)
        merged = _merge(tuned, default, entries, folder, budget, backend)
        tables[merged.name] = merged
    return CompareResult(tables, provenance("pneumaopt compare --tuned", table=table, budget=int(budget),
                                            backend=backend, sensors=sensors, seed=int(seed)))
