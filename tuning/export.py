"""Results of a tuning job: the best feasible point, ``tuned.toml``, ``history.csv`` and the
convergence figure.

* :func:`best_record` — the feasible record of least objective (ties: the lowest index), from
  the journal sorted by index; ``None`` when no point is feasible.
* :func:`tuned_config` / :func:`write_tuned` — the best point as a controller config
  (:class:`~pneumaopt.controllers.base.ControllerConfig`): ``[controller] name`` and the full
  ``settings`` (fixed and tuned), plus a ``[provenance]`` table: the job file and its hash, the
  plant, its parameters and their hash, the package version and git commit (when the package sits
  in a git checkout), the versions of the dependencies and the UTC date
  (:func:`pneumaopt.provenance.provenance`), the backend, the seed, the
  number of evaluations, and the objective and constraint values with the metrics per scenario.
  ``pneumaopt simulate --plant PLANT --controller tuned.toml --scenario S [--mass M]`` runs it as
  is and gives the recorded metrics exactly (the simulation is deterministic and the settings are
  written with all their digits).
* :func:`history_frame` / :func:`write_history` — one row per evaluation in index order.
* :func:`convergence_figure` — a matplotlib ``Figure``: the objective of every evaluation
  (feasible, infeasible, failed) and the best feasible objective so far.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from pneumaopt import atomic
from pneumaopt.controllers.base import ControllerConfig, controller_class
from pneumaopt.provenance import provenance

from .job import Job

#: a tuned value within this fraction of its search range (unit coordinate, log scale where the
#: parameter is searched so) from a bound counts as on the bound: 0.1 % is finer than any mesh or
#: step the backends take near a bound, and coarser than the rounding of the values written
BOUND_TOL = 1e-3


def on_bounds(job: Job, x: Mapping[str, float]) -> list[dict[str, Any]]:
    """The free parameters of ``x`` that sit on a bound of their search range (:data:`BOUND_TOL`):
    ``[{"name", "side" ("lower"/"upper"), "bound", "value"}]`` in the job's order.  The optimum may
    lie beyond such a bound: widen it."""
    out = []
    for f in job.free:
        v = float(x[f.name])
        if f.high == f.low:
            continue
        if f.integer:
            side = "lower" if v <= f.low else "upper" if v >= f.high else None
        else:
            u = f.to_unit(v)
            side = "lower" if u <= BOUND_TOL else "upper" if u >= 1.0 - BOUND_TOL else None
        if side is not None:
            out.append({"name": f.name, "side": side, "bound": f.low if side == "lower" else f.high, "value": v})
    return out


def bound_advice(hits: Sequence[Mapping[str, Any]]) -> str:
    """One sentence naming the parameters on a bound and what to do ("" when none)."""
    if not hits:
        return ""
    names = ", ".join(f"{h['name']} at its {h['side']} bound {h['bound']:g}" for h in hits)
    return (f"{names}: the best point may lie beyond; widen {'this bound' if len(hits) == 1 else 'these bounds'} "
            f"in the job's [[free]] table (low/high) and tune again in a new --out folder.")


def best_record(records: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    best = None
    for r in sorted(records, key=lambda r: r["index"]):
        if r.get("feasible") and (best is None or r["objective"] < best["objective"]):
            best = r
    return best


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
    hits = on_bounds(job, best["x"])
    prov = provenance(
        "pneumaopt tune", date=date,
        # absolute: the tuned file is used from other folders; the hash identifies the job if it moves
        job=str(Path(job.path).resolve()), job_sha256=job.text_hash,
        plant=job.plant, plant_model=job.plant_model, plant_sha256=job.plant_hash(),
        plant_parameters=dict(job.plant_params),
        backend=job.backend, seed=job.seed,
        evaluations=int(evaluations), best_index=int(best["index"]),
        free=list(job.names),
        **({"on_bound": [f"{h['name']} at its {h['side']} bound {h['bound']!r}" for h in hits],
            "bound_advice": bound_advice(hits)} if hits else {}),
        objective={"metric": job.objective, "aggregate": job.aggregate, "value": best["objective"]},
        constraints={c.label: best["constraints"][c.label] for c in job.constraints},
        scenarios={sc.label: {"name": sc.name, "mass": sc.mass, "metrics": best["metrics"][sc.label]}
                   for sc in job.scenarios},
    )
    return ControllerConfig(job.controller, settings, _clean(prov), "tuned.toml")


def write_tuned(path: "str | Path", config: ControllerConfig) -> Path:
    """Write ``config`` as TOML; a tuned point on a bound is said first, in a comment, too."""
    path = Path(path)
    advice = config.provenance.get("bound_advice", "")
    head = f"# NOTE: tuned on a bound of the search range: {advice}\n" if advice else ""
    atomic.write_text(path, head + config.to_toml())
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
    """The convergence plot as a matplotlib ``Figure`` (not shown, not saved).

    Top: the objective of every evaluation (feasible, infeasible, failed at the top) and the best
    feasible objective so far, with the objective's unit; a log axis with plain-number ticks when
    every objective is positive; whole-number evaluation ticks.  Below, one panel per constraint:
    its value at every evaluation against its bound (the feasible side shaded), so a run with no
    feasible point shows how far off it stayed ("closest: ... over the bound")."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    from pneumaopt.metrics import METRIC_UNITS

    df = history_frame(job, records)
    n_c = len(job.constraints)
    fig = Figure(figsize=(7.5, 4.0 + 2.2 * n_c), layout="constrained")
    axes = fig.subplots(1 + n_c, 1, sharex=True, squeeze=False,
                        gridspec_kw={"height_ratios": [2.0] + [1.0] * n_c})[:, 0]
    ax = axes[0]
    unit = METRIC_UNITS.get(job.objective, "")
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    if len(df):
        ok = df[df.feasible]
        inf = df[(~df.feasible) & (df.status == "ok")]
        failed = df[df.status != "ok"]
        ax.plot(ok["index"], ok["objective"], "o", ms=3, color="tab:blue", label="feasible")
        ax.plot(inf["index"], inf["objective"], "x", ms=4, color="tab:orange", label="infeasible")
        if len(failed):
            top = df["objective"].max() if df["objective"].notna().any() else 1.0
            ax.plot(failed["index"], [top] * len(failed), "v", ms=4, color="tab:red", label="failed (at top)")
        ax.step(df["index"], df["best_feasible"], where="post", color="k", lw=1.5, label="best feasible so far")
        values = df["objective"].dropna()
        if len(values) and (values > 0).all():
            ax.set_yscale("log")
            ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            ax.yaxis.set_major_formatter(plain)
            ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_ylabel(f"{job.aggregate} {job.objective}" + (f" [{unit}]" if unit else ""))
    feasible = bool(len(df)) and bool(df.feasible.any())
    ax.set_title(f"{job.controller} on {job.plant}: {job.backend}, seed {job.seed}, {len(df)} evaluations"
                 + ("" if feasible or not len(df) else " — no feasible point"), fontsize="medium")
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    ax.grid(True, alpha=0.3)
    for ax_c, c in zip(axes[1:], job.constraints):
        cunit = METRIC_UNITS.get(c.metric, "")
        if len(df) and c.label in df:
            vals = df[c.label]
            good = df.feasible
            ax_c.plot(df["index"][good], vals[good], "o", ms=3, color="tab:blue", label="feasible point")
            ax_c.plot(df["index"][~good], vals[~good], "x", ms=4, color="tab:orange", label="infeasible point")
            finite = vals.dropna()
            bounds = [b for b in (c.max, c.min) if b is not None]
            lo, hi = min(list(finite) + bounds), max(list(finite) + bounds)
            pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
            lo, hi = lo - pad, hi + pad
            ax_c.set_ylim(lo, hi)
            for bound, side in ((c.max, "max"), (c.min, "min")):
                if bound is None:
                    continue
                ax_c.axhline(bound, color="k", lw=1.0, ls="--", label=f"bound {'<=' if side == 'max' else '>='} {bound:g}")
                ax_c.axhspan(lo, bound, color="tab:green", alpha=0.08, lw=0) if side == "max" else \
                    ax_c.axhspan(bound, hi, color="tab:green", alpha=0.08, lw=0)
            if not feasible and vals.notna().any():
                viol = [max(c.violations(float(v))) if v == v else math.inf for v in vals]
                k = int(np.argmin(viol))
                bound = c.max if c.max is not None and vals.iloc[k] > c.max else c.min
                if bound is not None:
                    over = abs(vals.iloc[k] - bound)
                    ax_c.annotate(f"closest: {vals.iloc[k]:.4g} at evaluation {int(df['index'].iloc[k])}, "
                                  f"{over:.3g}{(' ' + cunit) if cunit else ''} past the bound "
                                  f"({100 * over / max(abs(bound), 1e-12):.0f} %)",
                                  (df["index"].iloc[k], vals.iloc[k]), xytext=(0.02, 0.9),
                                  textcoords="axes fraction", fontsize=8, color="tab:red", va="top",
                                  arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 0.8})
            ax_c.legend(loc="best", fontsize=7, framealpha=0.8)
        ax_c.set_ylabel(f"{c.aggregate} {c.metric}" + (f" [{cunit}]" if cunit else ""))
        ax_c.grid(True, alpha=0.3)
    axes[-1].set_xlabel("evaluation")
    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    return fig
