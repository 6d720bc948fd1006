"""The ``pneumaopt`` command line (DESIGN §10).

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file, field, value and
fix), 1 for a run that failed (e.g. a diverged simulation; what was computed is still written).
"""
from __future__ import annotations

import argparse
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
    if not res.success:
        n_ok = int(np.argmax(~np.isfinite(res.x).all(axis=1))) if not np.isfinite(res.x).all() else res.t.size
        cols = {k: v[:n_ok] for k, v in cols.items()}
        meta["status"] = res.message
    out = _out_path(args.out)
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


def _out_path(out: str) -> Path:
    path = Path(out)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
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
    return parser


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "func", None) is None:
            raise DataError("pneumaopt: a command is required: replay, plot (see 'pneumaopt --help')")
        if getattr(args, "max_step", 1.0) is not None and not (0 < getattr(args, "max_step", 1.0) < math.inf):
            raise DataError(f"pneumaopt: --max-step must be a positive number of seconds, got {args.max_step!r}")
        return args.func(args)
    except SolverError as exc:
        print(f"error: {exc}", file=sys.stderr)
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
