"""``pneumaopt compare``: the papers' comparison tables in simulation, beside their numbers."""
from __future__ import annotations

import json
import time

from ..errors import SolverError
from . import noise_seed


def add_arguments(c) -> None:
    c.description = ("Runs Qi, Bone & Zhang 2019, Table 2 (SMC3, DVMPC1, DVMPC2 on qi2019, multistep, masses "
                     "2.14 / 3.36 / 0.95 kg with the controllers' model at 2.14 kg) and/or Lin et al. 2021 "
                     "Table 3 (SMC-DS, PID-DS, PID-PWM on lin2021: step30, sine02, sine1) with each "
                     "controller's default settings, prints them beside the papers' numbers, checks "
                     "the orderings the papers claim and reports compute times.")
    c.add_argument("--table", choices=("qi2019", "lin2021", "all"), default="all",
                   help="qi2019: Qi, Bone & Zhang 2019, Table 2; lin2021: Lin et al. 2021, Table 3; all (default): both")
    c.add_argument("--out", default=None, metavar="DIR", help="directory for table2_qi2019.csv, table3_lin2021.csv, the figures "
                                               "and every run's log (created if missing; default: write nothing)")
    c.add_argument("--sensors", choices=("ideal", "bench"), default="ideal",
                   help="sensor model: ideal, or the Qi, Bone & Zhang 2019 bench")
    c.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the sensor noise (with --sensors bench only; default 0)")
    c.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    c.add_argument("--tuned", action="store_true",
                   help="first tune every controller of the table(s) with the same job and budget (Table 2 also "
                        "with SMC7, MBC7 and seven-mode DVMPC2, Table 3 with MBC7), then report tuned, default and "
                        "paper figures side by side; needs --out")
    c.add_argument("--budget", type=int, default=60, metavar="N", help="evaluations per controller with --tuned "
                                                                       "(default 60)")
    c.add_argument("--backend", default="nomad", metavar="B", help="tuning backend with --tuned (default nomad)")
    c.add_argument("--workers", type=int, default=1, metavar="N", help="tuning worker processes with --tuned; "
                   "with 2 or more, every tuning job runs at once on one pool of N workers (same results)")


def _written_since(out, started: float) -> list[str]:
    """The table files (CSV) in ``out`` written since ``started`` [epoch s]."""
    from pathlib import Path
    if not out or not Path(out).is_dir():
        return []
    return sorted(p.name for p in Path(out).glob("*.csv") if p.stat().st_mtime >= started)


def run(args) -> int:
    from ..compare import compare
    from ..results import jsonable

    seed = noise_seed(args, "compare")
    started = time.time()
    try:
        if args.tuned:
            from tuning.compare import compare_tuned
            res = compare_tuned(args.table, out=args.out, budget=args.budget, backend=args.backend,
                                workers=args.workers, sensors=args.sensors, seed=seed, progress=not args.json)
        else:
            res = compare(args.table, out=args.out, sensors=args.sensors, seed=seed)
    except KeyboardInterrupt as exc:      # Ctrl-C / SIGTERM: say which tables were finished and written
        from ..interrupt import Interrupted
        stop = Interrupted.from_exception(exc, getattr(exc, "saved", ""))
        done = _written_since(args.out, started)
        if done and not stop.saved:
            stop.saved = (f"the tables finished before it are in {args.out} ({', '.join(done)}); the table that was "
                          f"running is not")
        raise stop from None
    if args.json:
        print(json.dumps(jsonable(res.to_dict()), allow_nan=False))
    else:
        print(res.format())
    if not res.success:
        failures = res.failures()
        raise SolverError(f"{len(failures)} run(s) failed, first: {failures[0]}; their rows say why in 'status' (a "
                          f"diverged run's metrics are NaN, a flagged run's are what happened)"
                          + (f" and their logs hold what was computed, in {args.out}" if args.out else ""))
    return 0
