"""The ``pneumaopt`` command line (DESIGN §10).

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file, field, value and
fix), 1 for a run that failed (e.g. a diverged simulation; what was computed is still written).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .errors import DataError, PneumaOptError, SolverError


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):  # noqa: D401 - argparse hook
        raise DataError(f"{self.prog}: {message} (see '{self.prog} --help')")


def _replay(args) -> int:
    import numpy as np

    from .logs import read_log, write_log
    from .params import load_plant
    from .sensors import IDEAL, SensorModel
    from .simulation import Simulator
    from .valves import valves_to_modes

    params = load_plant(args.plant)
    log = read_log(args.commands, require=(), stroke=params.stroke)
    period = float(f"{(log.t[-1] - log.t[0]) / (log.n - 1):.12g}")  # uniform within 1 %: the mean step
    substeps = max(1, math.ceil(period / args.max_step - 1e-9))
    sensors = SensorModel.bench(args.seed) if args.sensors == "bench" else IDEAL
    sim = Simulator(params, Ts=period, substeps=substeps, sensors=sensors)
    res = sim.run(log.valves, y0=args.y0, locked=args.locked)
    cols = {"t": np.asarray(log.t)}
    modes = log.mode if log.mode is not None else valves_to_modes(log.valves)
    if modes is not None:
        cols["mode"] = np.asarray(modes)
    cols.update({k: v for k, v in res.log_columns().items() if k != "t"})
    if log.y_ref is not None:
        cols["y_ref"] = np.asarray(log.y_ref)  # carried over from the command file
    meta = {"source": "pneumaopt replay (simulated)", "plant": str(args.plant), "model": params.MODEL,
            "commands": str(args.commands), "sampling_period_s": repr(period), "substeps": str(substeps),
            "sensors": args.sensors, "locked": str(bool(args.locked)).lower()}
    out = _out_path(args.out)
    if not res.success:
        if res.n_valid < 2:
            raise SolverError(f"{res.message}; fewer than 2 samples before it, so no log was written to {out}")
        cols = {k: v[:res.n_valid] for k, v in cols.items()}
        meta["status"] = res.message
    write_log(out, cols, meta=meta)
    if not res.success:
        raise SolverError(f"{res.message}; the {len(cols['t'])} samples before it are in {out}")
    return 0


def _plot(args) -> int:
    from .logs import read_log
    from .plotting import plot_log

    log = read_log(args.log, require=())
    plot_log(log, _out_path(args.out), title=Path(args.log).name)
    return 0


def _simulate(args) -> int:
    from .compare import jsonable, run_scenario
    from .logs import write_log
    from .plotting import FORMATS, plot_log

    if args.plot is not None and Path(args.plot).suffix.lower() not in FORMATS:
        raise DataError(f"--plot {args.plot!r}: unsupported figure format {Path(args.plot).suffix or '(no suffix)'!r}; "
                        f"expected one of {', '.join(FORMATS)}. Give the figure file one of these suffixes.")
    run = run_scenario(args.plant, args.controller, args.scenario, mass=args.mass, sensors=args.sensors,
                       seed=args.seed, duration=args.duration)
    log = run.log() if (args.out or args.plot) else None
    written = {}
    if args.out and log is not None:
        written["log"] = str(write_log(_out_path(args.out), log))
    if args.plot and log is not None and log.n >= 2:
        title = f"{run.config.name} on {run.plant}, {run.scenario.label}"
        written["plot"] = str(plot_log(log, _out_path(args.plot), title=title))
    if args.json:
        doc = run.summary()
        doc.update({"log": written.get("log"), "plot": written.get("plot")})
        print(json.dumps(jsonable(doc), allow_nan=False))
    else:
        text = run.format()
        for key in ("log", "plot"):
            if key in written:
                text += f"\n  {key + ' written':<22} {written[key]}"
        print(text)
    if not run.success:
        kept = f"; the {run.n_valid} samples before it are in {written['log']}" if "log" in written else ""
        raise SolverError(f"{run.config.name} on {run.plant}, scenario {run.scenario.label}: {run.message}{kept}")
    return 0


def _compare(args) -> int:
    from .compare import compare, jsonable

    res = compare(args.table, out=args.out, sensors=args.sensors, seed=args.seed)
    if args.json:
        print(json.dumps(jsonable(res.to_dict()), allow_nan=False))
    else:
        print(res.format())
    if not res.success:
        failures = res.failures()
        raise SolverError(f"{len(failures)} run(s) failed, first: {failures[0]}; their rows hold NaN metrics"
                          + (f" and their logs what was computed, in {args.out}" if args.out else ""))
    return 0


def _gap(args) -> int:
    from .compare import jsonable
    from .gap import gap_report

    if args.samples < 1 or not (args.time_limit > 0):
        raise DataError(f"pneumaopt gap: --samples must be >= 1 and --time-limit > 0, got {args.samples} and "
                        f"{args.time_limit}")
    rep = gap_report(args.plant, args.scenario, samples=args.samples, time_limit=args.time_limit)
    if args.out:
        rep.write(_out_path(Path(args.out) / "gap.json").parent)
    if args.json:
        print(json.dumps(jsonable(rep.summary()), allow_nan=False))
    else:
        print(rep.format())
    return 0


def _out_path(out) -> Path:
    """The output path, its folder created if needed (a folder that cannot be made is bad input)."""
    path = Path(out)
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"cannot create the output folder '{path.parent}': {exc.strerror or exc}. "
                            f"Choose an --out path in a folder you can write to.") from None
    return path


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pneumaopt", description="Workbench for pneumatic position servos with on/off valves.")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"pneumaopt {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    r = sub.add_parser("replay", help="simulate a command file open loop and write the log",
                       description="Open-loop simulation of a command file (a CSV log with t and mode or "
                                   "v1..v4). Starts at rest at --y0 with both chambers at P0 and writes a log "
                                   "(t, mode, v1..v4, y, v, pa, pb) at the command file's sampling times.")
    r.add_argument("--plant", required=True, help="preset name (qi2019, lin2021) or plant TOML file")
    r.add_argument("--commands", required=True, help="CSV with t and mode or v1..v4 (DESIGN §4)")
    r.add_argument("--y0", type=float, default=None, help="initial position [m] from the chamber-A end "
                                                          "(default: mid-stroke)")
    r.add_argument("--locked", action="store_true", help="hold the piston at --y0 (valve tests)")
    r.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the seed 001 bench (0.01 mm encoder, 1 kPa noise, 95 Hz "
                        "low-pass)")
    r.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (with --sensors bench)")
    r.add_argument("--max-step", type=float, default=1e-4, help="largest integration sub-step [s] "
                                                                "(default 1e-4)")
    r.add_argument("--out", required=True, help="output CSV log")
    r.set_defaults(func=_replay)

    p = sub.add_parser("plot", help="plot a log: position and reference, pressures, valve raster",
                       description="Plot a CSV log: position and reference [mm], pressures [bar abs], "
                                   "and a raster of the valve commands.")
    p.add_argument("log", help="CSV log (DESIGN §4)")
    p.add_argument("--out", required=True, help="figure file (.png, .pdf or .svg)")
    p.set_defaults(func=_plot)

    s = sub.add_parser("simulate", help="run a controller closed loop through a scenario",
                       description="Closed-loop simulation of a controller on a plant through a named scenario "
                                   "(its start position and duration). The controller is built from the plant as "
                                   "given; --mass changes only the simulated plant's mass (the controller keeps "
                                   "its model: the mass-mismatch test). Prints the metrics (DESIGN §6), the "
                                   "per-step compute time and the controller's step statuses.")
    s.add_argument("--plant", required=True, help="preset name (qi2019, lin2021) or plant TOML file")
    s.add_argument("--controller", required=True, metavar="CTRL",
                   help="controller name with default settings (smc3, dvmpc1, dvmpc2, smc-ds, pid-ds, pid-pwm, "
                        "relay) or a config TOML ([controller] name = ... and a settings table)")
    s.add_argument("--scenario", default="multistep", metavar="NAME",
                   help="multistep (default), step30, randsteps, sine02 or sine1 (DESIGN §7)")
    s.add_argument("--duration", type=float, default=None, metavar="S",
                   help="run only the first S seconds of the scenario (e.g. the slow mimpc reference)")
    s.add_argument("--mass", type=float, default=None, metavar="KG", help="moving mass of the simulated plant [kg] "
                                                            "(default: the plant's)")
    s.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the seed 001 bench (0.01 mm encoder, 1 kPa noise, 95 Hz "
                        "low-pass)")
    s.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the sensor noise (with --sensors bench)")
    s.add_argument("--out", default=None, metavar="CSV", help="write the run's log (CSV, DESIGN §4)")
    s.add_argument("--plot", default=None, metavar="FIG", help="write a figure of the run (.png, .pdf or .svg)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    s.set_defaults(func=_simulate)

    c = sub.add_parser("compare", help="the seeds' comparison tables in simulation, beside the papers' numbers",
                       description="Runs seed 001 Table 2 (SMC3, DVMPC1, DVMPC2 on qi2019, multistep, masses "
                                   "2.14 / 3.36 / 0.95 kg with the controllers' model at 2.14 kg) and/or seed 000 "
                                   "Table 3 (SMC-DS, PID-DS, PID-PWM on lin2021: step30, sine02, sine1) with each "
                                   "controller's default settings, prints them beside the papers' numbers, checks "
                                   "the orderings the seeds claim and reports compute times.")
    c.add_argument("--table", choices=("qi2019", "lin2021", "all"), default="all",
                   help="qi2019: seed 001 Table 2; lin2021: seed 000 Table 3; all (default): both")
    c.add_argument("--out", default=None, metavar="DIR", help="directory for table2_qi2019.csv, table3_lin2021.csv, the figures "
                                               "and every run's log (created if missing; default: write nothing)")
    c.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the seed 001 bench")
    c.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the sensor noise (with --sensors bench)")
    c.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    c.set_defaults(func=_compare)

    g = sub.add_parser("gap", help="how far DVMPC2's search is from the MINLP optimum (Bonmin)",
                       description="Sample states from a closed-loop DVMPC2 run and solve each horizon problem "
                                   "by DVMPC2's search, by Bonmin (move-blocked and free switching) and by "
                                   "relaxation + rounding; report cost gaps, first-mode agreement, solve times "
                                   "and solver statuses. Slow: seconds to minutes per state.")
    g.add_argument("--plant", default="qi2019", help="preset name or plant TOML (default qi2019)")
    g.add_argument("--scenario", default="multistep", help="scenario of the closed-loop run (default multistep)")
    g.add_argument("--samples", type=int, default=8, help="states to sample (default 8)")
    g.add_argument("--time-limit", type=float, default=20.0, help="wall-time cap of one Bonmin/IPOPT solve [s]")
    g.add_argument("--out", default=None, metavar="DIR", help="write gap.json and the gap distribution gap.png")
    g.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    g.set_defaults(func=_gap)

    i = sub.add_parser("identify", help="fit plant parameters from CSV logs",
                       description="Fit the free parameter groups of a plant from one or more bench logs "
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
    i.set_defaults(func=_lazy("identification.cli"))

    t = sub.add_parser("tune", help="run a constrained controller-tuning job",
                       description="Tune a controller by blackbox optimisation of closed-loop simulations "
                                   "(DESIGN §9). Re-running on an existing --out folder resumes the job.")
    t.add_argument("job", metavar="JOB.toml", help="tuning job file")
    t.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: JOB.out in the current folder)")
    t.add_argument("--workers", type=int, default=None, help="parallel worker processes (default: the job's)")
    t.add_argument("--plant", default=None, help="tune on this plant instead of the job's (preset or plant TOML, "
                                                 "e.g. one fitted by 'pneumaopt identify')")
    t.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="Dask scheduler address (default: the job's, else $PNEUMAOPT_DASK_SCHEDULER)")
    t.add_argument("--seconds", type=float, default=None, help="wall-time budget of this run [s]")
    t.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")
    t.set_defaults(func=_lazy("tuning.cli"))
    return parser


def _lazy(module: str):
    """Dispatch to ``module.run(args)``, imported only when the command runs: the core package never
    imports ``identification`` or ``tuning``."""
    def run(args) -> int:
        import importlib
        return importlib.import_module(module).run(args)
    return run


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "func", None) is None:
            raise DataError("pneumaopt: a command is required: replay, plot, simulate, compare "
                            "(see 'pneumaopt --help')")
        if getattr(args, "max_step", 1.0) is not None and not (0 < getattr(args, "max_step", 1.0) < math.inf):
            raise DataError(f"pneumaopt: --max-step must be a positive number of seconds, got {args.max_step!r}")
        return args.func(args)
    except SolverError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except (DataError, PneumaOptError) as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
