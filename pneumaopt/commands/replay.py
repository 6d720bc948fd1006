"""``pneumaopt replay``: open-loop simulation of a command file, written as a log."""
from __future__ import annotations

import math

from ..errors import DataError, SolverError
from . import noise_seed, out_path


def start_position(y0, log, path, params) -> tuple[float, str]:
    """The start position [m] and where it comes from: ``--y0``, else the command file's
    ``# y0_m:`` metadata (a number inside the stroke), else mid-stroke."""
    if y0 is not None:
        return float(y0), "--y0"
    text = log.meta.get("y0_m")
    if text is None:
        return params.stroke / 2, "mid-stroke (the command file names no y0_m)"
    from ..errors import LogError
    line = _meta_line(path, "y0_m")
    try:
        value = float(text)
    except ValueError:
        raise LogError(path, "metadata 'y0_m' must be a start position in metres", "Write e.g. '# y0_m: 0.2', or "
                       "give --y0.", line=line, value=text) from None
    if not (math.isfinite(value) and 0.0 <= value <= params.stroke):
        raise LogError(path, f"metadata 'y0_m' must lie in the stroke [0, {params.stroke:g}] m of plant "
                       f"'{params.MODEL}'", "Correct the line, or give --y0.", line=line, value=text)
    return value, "command file"


def _meta_line(path, key: str) -> "int | None":
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for number, line in enumerate(fh, 1):
                s = line.strip()
                if not s.startswith("#"):
                    return None
                if s.lstrip("#").strip().split(":", 1)[0].strip() == key:
                    return number
    except OSError:
        return None
    return None


def add_arguments(r) -> None:
    r.description = ("Open-loop simulation of a command file (a CSV log with t and mode or "
                     "v1..v4). Starts at rest at --y0 (or the command file's '# y0_m:' metadata, else "
                     "mid-stroke) with both chambers at P0 and writes a log (t, mode, v1..v4, y, v, pa, pb) "
                     "at the command file's sampling times; its '# y0_m:' line says where it started.")
    r.add_argument("--plant", required=True, help="preset name (qi2019, lin2021) or plant TOML file")
    r.add_argument("--commands", required=True, help="CSV with t and mode or v1..v4 (docs/design.md §4)")
    r.add_argument("--y0", type=float, default=None, help="initial position [m] from the chamber-A end "
                                                          "(default: the command file's '# y0_m:' line, else "
                                                          "mid-stroke)")
    r.add_argument("--locked", action="store_true", help="hold the piston at --y0 (valve tests)")
    r.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the Qi, Bone & Zhang 2019 bench (0.01 mm encoder, 1 kPa noise, 95 Hz "
                        "low-pass)")
    r.add_argument("--seed", type=int, default=None, help="seed of the sensor noise (with --sensors bench only; "
                                                          "default 0)")
    r.add_argument("--max-step", type=float, default=1e-4, help="largest integration sub-step [s] "
                                                                "(default 1e-4)")
    r.add_argument("--out", required=True, help="output CSV log")


def run(args) -> int:
    import numpy as np

    from ..logs import read_log, write_log
    from ..params import load_plant
    from ..sensors import IDEAL, SensorModel
    from ..simulation import Simulator
    from ..valves import valves_to_modes

    if not (0 < args.max_step < math.inf):
        raise DataError(f"pneumaopt: --max-step must be a positive number of seconds, got {args.max_step!r}")
    params = load_plant(args.plant)
    log = read_log(args.commands, require=(), stroke=params.stroke)
    period = float(f"{(log.t[-1] - log.t[0]) / (log.n - 1):.12g}")  # uniform within 1 %: the mean step
    substeps = max(1, math.ceil(period / args.max_step - 1e-9))
    seed = noise_seed(args, "replay")
    sensors = SensorModel.bench(seed) if args.sensors == "bench" else IDEAL
    y0, y0_from = start_position(args.y0, log, args.commands, params)
    sim = Simulator(params, Ts=period, substeps=substeps, sensors=sensors)
    res = sim.run(log.valves, y0=y0, locked=args.locked)
    cols = {"t": np.asarray(log.t)}
    modes = log.mode if log.mode is not None else valves_to_modes(log.valves)
    if modes is not None:
        cols["mode"] = np.asarray(modes)
    cols.update({k: v for k, v in res.log_columns().items() if k != "t"})
    if log.y_ref is not None:
        cols["y_ref"] = np.asarray(log.y_ref)  # carried over from the command file
    meta = {"source": "pneumaopt replay (simulated)", "plant": str(args.plant), "model": params.MODEL,
            "commands": str(args.commands), "sampling_period_s": repr(period), "substeps": str(substeps),
            "sensors": args.sensors, "locked": str(bool(args.locked)).lower(), "y0_m": repr(float(y0)),
            "y0_from": y0_from}
    if args.sensors == "bench":
        meta["seed"] = str(seed)
    out = out_path(args.out)
    if not res.success:
        if res.n_valid < 2:
            raise SolverError(f"{res.message}; fewer than 2 samples before it, so no log was written to {out}")
        cols = {k: v[:res.n_valid] for k, v in cols.items()}
        meta["status"] = res.message
    write_log(out, cols, meta=meta)
    if not res.success:
        raise SolverError(f"{res.message}; the {len(cols['t'])} samples before it are in {out}")
    return 0
