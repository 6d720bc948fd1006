"""``pneumaopt identify``: the command-line face of :func:`identification.identify` (DESIGN §10):
its arguments (:func:`add_arguments`) and what it does (:func:`run`), named in :data:`pneumaopt.cli.COMMANDS`.

Writes the fitted plant TOML (``--out``), optionally a report folder (``--report DIR``: one figure
per log, measured vs the exact-simulator replay, and ``validation.csv``), and prints a summary — or,
with ``--json``, one JSON object and nothing else on stdout.  Exit status 0 when IPOPT converged,
1 when it did not (the files hold the last iterate), 2 for bad input.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from pneumaopt import atomic
from pneumaopt.errors import DataError
from pneumaopt.params import load_plant
from pneumaopt.results import jsonable

from .fit import IdentificationResult, identify


def write_report(result: IdentificationResult, folder: Path) -> list[str]:
    """One figure per log (``fit_<log>.png``) and ``validation.csv`` in ``folder``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for e, run, row in zip(result.experiments, result.replays, result.validation):
        fig = Figure(figsize=(9, 6.5), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(3, 1, sharex=True)
        t = e.log.t - e.log.t[0]
        axes[0].plot(t, e.y * 1e3, label="measured", lw=1.0)
        axes[0].plot(t, run.y * 1e3, label="fitted model (exact simulator)", lw=1.0)
        axes[0].set_ylabel("y [mm]")
        for ax, name in ((axes[1], "pa"), (axes[2], "pb")):
            meas = getattr(e, name)
            if meas is not None:
                ax.plot(t, meas / 1e5, lw=1.0, label="measured")
            ax.plot(t, getattr(run, name) / 1e5, lw=1.0, label="fitted model")
            ax.set_ylabel(f"{name} [bar abs]")
        n = row["nrmse"]
        fmt = lambda v: "–" if v is None or not math.isfinite(v) else f"{100 * v:.2f} %"  # noqa: E731
        axes[0].set_title(f"{e.name}: replay of the logged commands — NRMSE y {fmt(n['y'])}, "
                          f"pa {fmt(n['pa'])}, pb {fmt(n['pb'])}", fontsize=9)
        axes[0].legend(fontsize=8, loc="best")
        axes[2].set_xlabel("t [s]")
        out = folder / f"fit_{Path(e.name).stem}.png"
        atomic.save_figure(fig, out, dpi=110)
        written.append(str(out))
    lines = ["log,samples,locked,nrmse_y,nrmse_pa,nrmse_pb"]
    for row in result.validation:
        n = row["nrmse"]
        cells = ["" if n[s] is None or not math.isfinite(n[s]) else repr(n[s]) for s in ("y", "pa", "pb")]
        lines.append(f"{row['name']},{row['samples']},{str(row['locked']).lower()}," + ",".join(cells))
    atomic.write_text(folder / "validation.csv", "\n".join(lines) + "\n")
    written.append(str(folder / "validation.csv"))
    return written


def add_arguments(i) -> None:
    """The arguments of ``pneumaopt identify``."""
    i.description = ("Fit the free parameter groups of a plant from one or more bench logs "
                     "(DESIGN §8); writes a fitted plant TOML usable anywhere a PLANT is.")
    i.add_argument("--plant", required=True, help="preset name or plant TOML fixing what is known (and bounds / "
                                                  "starting values of the free parameters)")
    i.add_argument("--log", action="append", required=True, metavar="CSV",
                   help="a bench log (DESIGN §4); repeat for several experiments")
    i.add_argument("--free", default="valve,friction",
                   help="comma-separated groups to fit: valve, friction, volumes, mass (default valve,friction)")
    i.add_argument("--out", required=True, help="fitted plant TOML")
    i.add_argument("--report", default=None, metavar="DIR", help="folder for validation figures and tables")
    i.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")


def run(args) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise DataError(f"--out {args.out!r}: the fitted plant is a TOML file; give a path ending in .toml.")
    if not out.parent.is_dir():
        try:  # as the other commands do: the output folder is made when missing
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"--out {args.out!r}: cannot create the folder '{out.parent}' ({exc.strerror or exc}). "
                            f"Choose an --out path in a folder you can write to.") from None
    if args.report is not None and Path(args.report).exists() and not Path(args.report).is_dir():
        raise DataError(f"--report {args.report!r} exists and is not a folder.")
    result = identify(args.plant, args.log, args.free)
    atomic.write_text(out, result.to_toml())  # a kill or a full disk never leaves half a plant file
    load_plant(out)  # the file must work anywhere a PLANT is accepted
    written = {"plant": str(out)}
    if args.report is not None:
        written["report"] = write_report(result, Path(args.report))
    summary = jsonable(result.summary())
    summary["written"] = written
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(result.message)
        print(f"{'parameter':<11} {'start':>12} {'fitted':>12} {'std. error':>11} {'rel.':>8}")
        for k in result.free:
            rel = result.stderr[k] / abs(result.x[k]) if result.x[k] else math.inf
            print(f"{k:<11} {result.start[k]:>12.5g} {result.x[k]:>12.5g} {result.stderr[k]:>11.3g} {rel:>8.2%}")
        print("validation replay (exact simulator), NRMSE:")
        for row in result.validation:
            n = row["nrmse"]
            cells = ", ".join(f"{s} {100 * n[s]:.2f} %" for s in ("y", "pa", "pb")
                              if n[s] is not None and math.isfinite(n[s]))
            print(f"  {row['name']}: {cells}")
        for w in result.warnings:
            print(f"warning: {w}")
        print(f"wrote {out}" + (f" and the report in {args.report}" if args.report else ""))
    if result.warnings and args.json:
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
    if not result.success:
        print(f"error: {result.message}", file=sys.stderr)
        return 1
    return 0
