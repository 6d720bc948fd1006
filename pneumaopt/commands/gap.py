"""``pneumaopt gap``: how far DVMPC2's search is from the MINLP optimum."""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import DataError
from . import out_path


def add_arguments(g) -> None:
    g.description = ("Sample states from a closed-loop DVMPC2 run and solve each horizon problem "
                     "by DVMPC2's search, by Bonmin (move-blocked and free switching) and by "
                     "relaxation + rounding; report cost gaps, first-mode agreement, solve times "
                     "and solver statuses. Slow: seconds to minutes per state.")
    g.add_argument("--plant", default="qi2019", help="preset name or plant TOML (default qi2019)")
    g.add_argument("--scenario", default="multistep", help="scenario of the closed-loop run (default multistep)")
    g.add_argument("--samples", type=int, default=8, help="states to sample (default 8)")
    g.add_argument("--time-limit", type=float, default=20.0,
                   help="wall-time cap of one Bonmin/IPOPT solve [s] (both attempts, with and without constraint "
                        "(38); building a solver excluded); a solve stopped by it is counted as 'time limit' "
                        "(default 20)")
    g.add_argument("--modes", type=int, default=3, help="mode set of DVMPC2 and the MINLPs: 3 or 7 (default 3)")
    g.add_argument("--n-moves", type=int, default=None, metavar="NM",
                   help="DVMPC2's number of move blocks in the run and the horizon problems (default the "
                        "paper's 4); smaller horizons solve much faster")
    g.add_argument("--n-delta", type=int, default=None, metavar="ND",
                   help="samples per move block (default the paper's 32); NM*ND must be a multiple of the "
                        "zero-order hold (4 samples on qi2019) for the free-switching problem")
    g.add_argument("--out", default=None, metavar="DIR", help="write gap.json and the gap distribution gap.png")
    g.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args) -> int:
    from ..gap import gap_report
    from ..results import jsonable

    if args.samples < 1 or not (args.time_limit > 0):
        raise DataError(f"pneumaopt gap: --samples must be >= 1 and --time-limit > 0, got {args.samples} and "
                        f"{args.time_limit}")
    from ..controllers.dvmpc2 import DVMPC2Settings
    given = {"modes": args.modes, "n_moves": args.n_moves, "n_delta": args.n_delta}
    settings = DVMPC2Settings.from_dict({k: v for k, v in given.items() if v is not None},
                                        where="pneumaopt gap --modes/--n-moves/--n-delta")
    rep = gap_report(args.plant, args.scenario, samples=args.samples, time_limit=args.time_limit, settings=settings)
    if args.out:
        rep.write(out_path(Path(args.out) / "gap.json").parent)
    if args.json:
        print(json.dumps(jsonable(rep.to_dict()), allow_nan=False))
    else:
        print(rep.format())
    return 0
