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

Scheduling (``workers`` ≥ 2): every tuning job of the tables runs at once, each in a process of its
own (NOMAD keeps its random generator per process), and all their evaluations go to one pool of
``workers`` worker processes (:class:`tuning.pool.SharedPool`), the waiting tasks of the longest job
first (:data:`PRIORITY`).  So no worker idles while any job has a task waiting — a job alone keeps
two workers busy only during the blocks NOMAD fills — and the workers, started once, keep what they
built (compiled searches, CasADi functions) across jobs.  Meanwhile this process runs the tables
with the default settings, then each controller's tuned runs as soon as its job ends.  The results
do not depend on any of this: each job's search sees the same outcomes in the same blocks (the
points NOMAD asks for depend only on the job and its seed), every run is the same deterministic
simulation wherever it runs.  With ``workers`` = 1 the jobs run one after the other in this process.

Files under ``--out``: ``tuning/<table>/<label>.job.toml`` (each job) and ``tuning/<table>/<label>/``
(its journal, history, summary), the tuned
configs ``tuned/<table>/<label>.toml``, and the combined tables ``<table>_tuned.csv`` (rows with
``settings`` = "tuned" and "defaults").
"""
from __future__ import annotations

import dataclasses
import queue
import threading
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from pneumaopt.compare import (TABLE2_EXTENDED, TABLE3_EXTENDED, TABLES, CompareResult, TableResult, base_name,
                               config_for, run_table2, run_table3)
from pneumaopt.controllers.base import ControllerConfig, parse_controller_toml
from pneumaopt.errors import ConfigError, suggest
from pneumaopt.provenance import provenance
from pneumaopt.run import require_controllers, run_scenario, sensor_model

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


#: the order in which a shared pool serves the jobs' waiting tasks (lower first): the longest job
#: first, so that it is not left running alone at the end.  CPU seconds of each job at 60
#: evaluations on qi2019, measured with jobs one after the other at 5aa4c98 (before the faster
#: seven-mode search): DVMPC2 with seven modes 124, DVMPC2 28, SMC7 24, MBC7 10, DVMPC1 9 (28
#: evaluations: NOMAD stops on its integer mesh), SMC3 8; on lin2021 the model-based MBC7 first
PRIORITY: Mapping[str, int] = {"dvmpc2-7": 0, "dvmpc2": 1, "smc7": 2, "mbc7": 3, "dvmpc1": 4, "smc3": 5,
                               "smc-ds": 6, "pid-ds": 7, "pid-pwm": 8}


def tune_label(table: str, label: str, out: Path, *, budget: int = 60, backend: str = "nomad", workers: int = 1,
               seed: int = 0, progress: bool = False, executor=None) -> TunedEntry:
    """Tune controller ``label`` of ``table`` with the table's job (module doc); ``executor`` as in
    :func:`tuning.runner.tune`."""
    from pneumaopt import atomic
    text = job_text(table, label, budget=budget, backend=backend, seed=seed)
    folder = out / "tuning" / table / label
    folder.parent.mkdir(parents=True, exist_ok=True)
    job_file = folder.parent / f"{label}.job.toml"   # beside the tuning folder, which tune owns
    atomic.write_text(job_file, text)
    job = parse_job(text, where=str(job_file))
    if callable(executor):                          # a factory given the job (its timeout)
        executor = executor(job)
    res = tune(job, folder, workers=workers, progress=progress, plot=False, executor=executor)
    if res.success:
        cfg = parse_controller_toml(Path(res.files["tuned"]).read_text(encoding="utf-8"), res.files["tuned"])
        cfg = ControllerConfig(cfg.name, cfg.settings, cfg.provenance, f"{label} (tuned)")
        dest = out / "tuned" / table / f"{label}.toml"
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(dest, cfg.to_toml())
        return TunedEntry(label, cfg, True, res)
    return TunedEntry(label, config_for(label), False, res)


def tune_table(table: str, out: Path, *, budget: int = 60, backend: str = "nomad", workers: int = 1,
               seed: int = 0, progress: bool = False) -> dict[str, TunedEntry]:
    """Tune every controller of ``table`` ("table2" or "table3") with the table's job, one after the
    other (module doc)."""
    return {label: tune_label(table, label, out, budget=budget, backend=backend, workers=workers, seed=seed,
                              progress=progress) for label in JOBS[table]["controllers"]}


def _tune_in_pool(conn, table, label, out, budget, backend, seed, workers) -> TunedEntry:
    """A client process of the shared pool: tune ``label`` with its evaluations on the pool."""
    from .pool import RemoteExecutor
    return tune_label(table, label, Path(out), budget=budget, backend=backend, workers=workers, seed=seed,
                      executor=lambda job: RemoteExecutor(conn, None, job.timeout, workers))


class RunCache:
    """``run_scenario`` that keeps each run it made, so that a table can be assembled from runs made
    ahead (the same call gives the same, deterministic run)."""

    def __init__(self):
        self._runs: dict[str, Any] = {}

    def __call__(self, plant, controller, scenario="multistep", **kw):
        key = repr((str(plant), controller, str(scenario), sorted(kw.items())))
        if key not in self._runs:
            self._runs[key] = run_scenario(plant, controller, scenario, **kw)
        return self._runs[key]


def _table_kw(table: str) -> dict:
    return {"paper_settings": False, "scenarios": ("step30",)} if table == "table3" else {}


def _tune_shared(wanted, folder: Path, *, budget, backend, workers, sensors, seed, cache: RunCache):
    """Every job of the ``wanted`` tables at once on one shared pool (module doc); meanwhile the
    default tables and each tuned controller's runs are made here.  Returns (entries per table,
    default table per table)."""
    from pneumaopt import interrupt
    from pneumaopt.errors import SolverError
    from .pool import SharedPool

    pool = SharedPool(workers)
    answered: "queue.Queue[int]" = queue.Queue()
    pool.on_answer = lambda cid, value: answered.put(cid)
    owner: dict[int, tuple[str, str]] = {}
    server = None
    try:
        jobs = [(t, label) for t in wanted for label in JOBS[t]["controllers"]]
        for t, label in sorted(jobs, key=lambda j: PRIORITY.get(j[1], len(PRIORITY))):
            cid = pool.client(_tune_in_pool, (t, label, str(folder), budget, backend, seed, workers),
                              priority=PRIORITY.get(label, len(PRIORITY)), name=f"tune-{t}-{label}")
            owner[cid] = (t, label)
        server = threading.Thread(target=pool.serve, name="pneumaopt-pool", daemon=True)
        server.start()
        runner = {"table2": run_table2, "table3": run_table3}
        defaults = {t: runner[t](controllers=JOBS[t]["controllers"], sensors=sensors, seed=seed, run=cache,
                                 **_table_kw(t)) for t in wanted}
        entries: dict[str, dict[str, TunedEntry]] = {t: {} for t in wanted}
        while sum(len(e) for e in entries.values()) < len(owner):
            try:
                cid = answered.get(timeout=0.5)
            except queue.Empty:
                interrupt.check()
                if not server.is_alive() and answered.empty():
                    raise SolverError("compare --tuned: the worker pool stopped before every tuning job answered.")
                continue
            t, label = owner[cid]
            kind, value = pool.done[cid]
            if kind != "done":
                if value.startswith("Interrupted"):
                    raise interrupt.Interrupted(interrupt.requested() or "SIGINT")
                raise SolverError(f"compare --tuned: tuning {label} ({t}) failed: {value}")
            entries[t][label] = value
            # its tuned runs now, while the other jobs go on (the table takes them from the cache)
            runner[t](controllers=[label], configs={label: value.config}, settings_label="tuned", sensors=sensors,
                      seed=seed, run=cache, **_table_kw(t))
    finally:
        pool.stop()
        if server is not None:
            server.join()
        pool.close()
    ordered = {t: {label: entries[t][label] for label in JOBS[t]["controllers"]} for t in wanted}
    return ordered, defaults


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
    cache = RunCache()
    shared = None
    if int(workers) > 1:
        shared = _tune_shared(wanted, folder, budget=budget, backend=backend, workers=int(workers), sensors=sensors,
                              seed=seed, cache=cache)
    for t in wanted:
        if shared is None:
            entries = tune_table(t, folder, budget=budget, backend=backend, workers=workers, seed=seed,
                                 progress=progress)
        else:
            entries = shared[0][t]
        configs = {k: e.config for k, e in entries.items()}
        runner = run_table2 if t == "table2" else run_table3
        ctrls = JOBS[t]["controllers"]
        tuned = runner(controllers=ctrls, configs=configs, settings_label="tuned", sensors=sensors, seed=seed,
                       run=cache, **_table_kw(t))
        default = shared[1][t] if shared is not None else runner(controllers=ctrls, sensors=sensors, seed=seed,
                                                                  **_table_kw(t))
        merged = _merge(tuned, default, entries, folder, budget, backend)
        tables[merged.name] = merged
    return CompareResult(tables, provenance("pneumaopt compare --tuned", table=table, budget=int(budget),
                                            backend=backend, sensors=sensors, seed=int(seed)))
