"""``pneumaopt export``: a controller as a dependency-free C99 bundle (the README's "Controller export")."""
from __future__ import annotations

import json


def add_arguments(p) -> None:
    p.description = ("Export a controller (a name with default settings, or a config TOML such as tuning's "
                     "tuned.toml) for a plant as one C99 unit with its header, golden-vector test, benchmark, "
                     "Makefile and README; the golden vectors come from a closed-loop run of the Python "
                     "controller on --scenario. The export compiles the test program and runs it. "
                     "'pneumaopt simulate --controller DIR' then runs the compiled bundle in the loop.")
    p.add_argument("--controller", required=True, metavar="CTRL",
                   help="controller name (smc3, dvmpc1, dvmpc2, smc-ds, pid-ds, pid-pwm, relay) or a config TOML")
    p.add_argument("--plant", required=True, help="preset name (qi2019, lin2021) or plant TOML file")
    p.add_argument("--out", required=True, metavar="DIR", help="export folder (created if missing)")
    p.add_argument("--scenario", default=None, metavar="NAME",
                   help="scenario of the golden run (default: multistep on qi2019, step30 on lin2021)")
    p.add_argument("--precision", default="double", metavar="double|float",
                   help="arithmetic of the controller: double (default; reproduces pneumaopt's decisions "
                        "exactly) or float (single precision; the differences are reported)")
    p.add_argument("--fmu", action="store_true", help="also write an FMI 2.0 co-simulation FMU of the controller")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")


def run(args) -> int:
    from ..results import jsonable
    from .bundle import export_bundle

    res = export_bundle(args.controller, args.plant, args.out, scenario=args.scenario, precision=args.precision,
                        fmu=args.fmu)
    if args.json:
        print(json.dumps(jsonable(res.to_dict()), allow_nan=False))
        return 0
    print(res.format())
    return 0
