"""Results of a tuning job: the best feasible point, ``tuned.toml``, ``history.csv`` and the
convergence figure.

* :func:`best_record` — the feasible record of least objective (ties: the lowest index), from
  the journal sorted by index; ``None`` when no point is feasible.
* :func:`tuned_config` / :func:`write_tuned` — the best point as a controller config
  (:class:`~pneumaopt.controllers.base.ControllerConfig`): ``[controller] name`` and the full
  ``settings`` (fixed and tuned), plus a ``[provenance]`` table: the job file and its hash, the
  plant, its parameters and their hash, the package version and git commit (when the package sits
  in a git checkout), the versions of the dependencies, the backend, the seed, the UTC date, the
  number of evaluations, and the objective and constraint values with the metrics per scenario.
  ``pneumaopt simulate --plant PLANT --controller tuned.toml --scenario S [--mass M]`` runs it as
  is and gives the recorded metrics exactly (the simulation is deterministic and the settings are
  written with all their digits).
* :func:`history_frame` / :func:`write_history` — one row per evaluation in index order.
* :func:`convergence_figure` — a matplotlib ``Figure``: the objective of every evaluation
  (feasible, infeasible, failed) and the best feasible objective so far.
"""
from __future__ import annotations

import datetime as _dt
import math
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping, Sequence

from pneumaopt import __version__, atomic
from pneumaopt.controllers.base import ControllerConfig, controller_class

from .job import Job

#: the distributions whose versions are recorded in the provenance
DEPENDENCIES = ("casadi", "numpy", "scipy", "pandas", "PyNomadBBO", "nlopt", "distributed")


def best_record(records: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    best = None
    for r in sorted(records, key=lambda r: r["index"]):
        if r.get("feasible") and (best is None or r["objective"] < best["objective"]):
            best = r
    return best


def git_commit() -> str:
    """The git commit of the checkout the package runs from ("" if none), with "-dirty" when it has
    uncommitted changes."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def versions() -> dict[str, str]:
    out = {}
    for name in DEPENDENCIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _clean(value):
    """TOML has no null: drop None entries of nested dicts."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value if v is not None]
    return value


def tuned_config(job: Job, best: Mapping[str, Any], *, evaluations: int, date: str | None = None) -> ControllerConfig:
    """The best point of ``job`` as a controller config with provenance."""
    settings = controller_class(job.controller).settings_cls.from_dict(job.settings(best["x"]))
    prov = {
        "source": "pneumaopt tune",
        "job": job.path, "job_sha256": job.text_hash,
        "plant": job.plant, "plant_model": job.plant_model, "plant_sha256": job.plant_hash(),
        "plant_parameters": dict(job.plant_params),
        "pneumaopt": __version__, "git_commit": git_commit(), "versions": versions(),
        "backend": job.backend, "seed": job.seed, "date": date or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "evaluations": int(evaluations), "best_index": int(best["index"]),
        "free": list(job.names),
        "objective": {"metric": job.objective, "aggregate": job.aggregate, "value": best["objective"]},
        "constraints": {c.label: best["constraints"][c.label] for c in job.constraints},
        "scenarios": {sc.label: {"name": sc.name, "mass": sc.mass, "metrics": best["metrics"][sc.label]}
                      for sc in job.scenarios},
    }
    return ControllerConfig(job.controller, settings, _clean(prov), "tuned.toml")


def write_tuned(path: "str | Path", config: ControllerConfig) -> Path:
    path = Path(path)
    atomic.write_text(path, config.to_toml())
    return path


def history_frame(job: Job, records: Sequence[Mapping[str, Any]]):
    import pandas as pd
    rows = []
    best = math.inf
    for r in sorted(records, key=lambda r: r["index"]):
        if r.get("feasible"):
            best = min(best, r["objective"])
        row = {"index": r["index"], "status": r["status"], "feasible": bool(r.get("feasible")),
               "objective": r["objective"] if r.get("objective") is not None else math.nan,
               "violation": r["violation"] if r.get("violation") is not None else math.nan,
               "best_feasible": best if math.isfinite(best) else math.nan}
        for c in job.constraints:
            row[c.label] = r.get("constraints", {}).get(c.label, math.nan)
        for n in job.names:
            row[n] = r["x"][n]
        row["wall_s"] = r.get("wall_s", math.nan)
        row["reason"] = r.get("reason", "")
        rows.append(row)
    return pd.DataFrame(rows)


def write_history(path: "str | Path", job: Job, records) -> Path:
    atomic.write_text(path, history_frame(job, records).to_csv(index=False))
    return Path(path)


def convergence_figure(job: Job, records):
    """The convergence plot as a matplotlib ``Figure`` (not shown, not saved)."""
    from matplotlib.figure import Figure
    df = history_frame(job, records)
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot(1, 1, 1)
    if len(df):
        ok = df[df.feasible]
        inf = df[(~df.feasible) & (df.status == "ok")]
        failed = df[df.status != "ok"]
        ax.plot(ok["index"], ok["objective"], "o", ms=3, color="tab:blue", label="feasible")
        ax.plot(inf["index"], inf["objective"], "x", ms=4, color="tab:orange", label="infeasible")
        if len(failed):
            top = df["objective"].max() if df["objective"].notna().any() else 1.0
            ax.plot(failed["index"], [top] * len(failed), "v", ms=4, color="tab:red", label="failed (at top)")
        ax.step(df["index"], df["best_feasible"], where="post", color="k", lw=1.5, label="best feasible")
        ax.set_yscale("log" if (df["objective"] > 0).all() and df["objective"].notna().all() else "linear")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(f"{job.aggregate} {job.objective}")
    ax.set_title(f"{job.controller}: {job.backend}, seed {job.seed}")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig
