"""``pneumaopt simulate``: one controller closed loop through a named scenario."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import DataError, SolverError
from . import Progress, noise_seed, out_path


def add_arguments(s) -> None:
    s.description = ("Closed-loop simulation of a controller on a plant through a named scenario "
                     "(its start position and duration). The controller is built from the plant as "
                     "given; --mass changes only the simulated plant's mass (the controller keeps "
                     "its model: the mass-mismatch test). Prints the metrics (docs/design.md §6), the "
                     "per-step compute time and the controller's step statuses.")
    s.add_argument("--plant", required=True, help="preset name (qi2019, lin2021) or plant TOML file")
    from ..controllers.base import REGISTRY
    s.add_argument("--controller", required=True, metavar="CTRL",
                   help=f"controller name with default settings ({', '.join(REGISTRY)}; mimpc is the slow MINLP "
                        "reference), a config TOML ([controller] name = ... and a settings table) or an export "
                        "folder (pneumaopt export: the compiled C bundle runs in the loop)")
    s.add_argument("--scenario", default="multistep", metavar="NAME",
                   help="multistep (default), step30, randsteps, sine02 or sine1 (docs/design.md §7)")
    s.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run only the first S seconds of the scenario (e.g. the slow mimpc reference)")
    s.add_argument("--mass", type=float, default=None, metavar="KG", help="moving mass of the simulated plant [kg] "
                                                            "(default: the plant's)")
    s.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the Qi, Bone & Zhang 2019 bench (0.01 mm encoder, 1 kPa noise, 95 Hz "
                        "low-pass)")
    s.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the sensor noise (with --sensors bench only; default 0)")
    s.add_argument("--out", default=None, metavar="CSV", help="write the run's log (CSV, docs/design.md §4)")
    s.add_argument("--plot", default=None, metavar="FIG", help="write a figure of the run (.png, .pdf or .svg)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")


def run(args) -> int:
    from ..results import jsonable
    from ..run import run_scenario
    from ..logs import write_log
    from ..plotting import FORMATS, plot_log

    if args.plot is not None and Path(args.plot).suffix.lower() not in FORMATS:
        raise DataError(f"--plot {args.plot!r}: unsupported figure format {Path(args.plot).suffix or '(no suffix)'!r}; "
                        f"expected one of {', '.join(FORMATS)}. Give the figure file one of these suffixes.")
    try:
        run = run_scenario(args.plant, args.controller, args.scenario, mass=args.mass, sensors=args.sensors,
                           seed=noise_seed(args, "simulate"), duration=args.duration,
                           progress=Progress("simulate"))
    except KeyboardInterrupt as exc:        # Ctrl-C / SIGTERM: the samples before it, marked as such
        from ..interrupt import Interrupted
        stop = Interrupted.from_exception(exc)
        part = getattr(exc, "run", None)
        # a log needs two samples (its sampling period); with fewer before the signal nothing is written
        if args.out and part is not None and part.n_valid >= 2 and part.log() is not None:
            path = write_log(out_path(args.out), part.log())
            stop.saved = f"the {part.n_valid} samples before it are in {path} (marked '# status: {part.message}')"
        raise stop from None
    for w in run.warnings:                  # on stderr whatever the format (the JSON has them too)
        print(f"warning: {w}", file=sys.stderr)
    log = run.log() if (args.out or args.plot) else None
    written = {}
    if args.out and log is not None:
        written["log"] = str(write_log(out_path(args.out), log))
    if args.plot and log is not None and log.n >= 2:
        title = f"{run.config.name} on {run.plant}, {run.scenario.label} ({run.span})"
        written["plot"] = str(plot_log(log, out_path(args.plot), title=title))
    if args.json:
        doc = run.to_dict()
        doc.update({"log": written.get("log"), "plot": written.get("plot")})
        print(json.dumps(jsonable(doc), allow_nan=False))
    else:
        text = run.format()
        for key in ("log", "plot"):
            if key in written:
                text += f"\n  {key + ' written':<22} {written[key]}"
        print(text)
    if not run.success:   # diverged, or flagged (pneumaopt.flags): a failed run, exit status 1
        kept = (f"; the {run.n_valid} samples before it are in {written['log']}" if run.diverged else
                f"; the run is in {written['log']}") if "log" in written else ""
        raise SolverError(f"{run.config.name} on {run.plant}, scenario {run.scenario.label}: {run.message}{kept}")
    return 0
