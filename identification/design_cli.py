"""``pneumaopt design``: the command-line face of :func:`identification.design.design`.

Writes the proposed command file ``t, mode`` (``--out``) and prints the predicted standard errors
of the design keys before and after the experiment, and the closest approach to the stops — or,
with ``--json``, one JSON object.  Exit status 0 when the design keeps the piston the margin from
both stops on the exact simulator (nominal and ±SE corners), 1 when it does not (the file is still
written), 2 for bad input.
"""
from __future__ import annotations

import json
import sys

from pneumaopt.commands import out_path
from pneumaopt.results import jsonable


def add_arguments(d) -> None:
    """The arguments of ``pneumaopt design``."""
    d.description = ("Propose an open-loop mode sequence (t, mode at the plant's 1 kHz, from rest at --y0) that "
                     "determines the keys a fit left undetermined (D-, E- or A-optimal on the fitted model's information) "
                     "while keeping the piston at least 20 mm from both stops with the fitted parameters off by "
                     "their standard errors; prints the predicted standard errors before and after.")
    d.add_argument("--plant", required=True, metavar="FITTED",
                   help="a fitted plant TOML (pneumaopt identify --out): its values and [uncertainty]")
    d.add_argument("--free", required=True, metavar="GROUPS",
                   help="comma-separated groups or keys to determine (fitted keys of FITTED)")
    d.add_argument("--duration", type=float, required=True, metavar="S", help="length of the experiment [s]")
    d.add_argument("--y0", type=float, default=None, metavar="M",
                   help="start position [m] from the chamber-A end (default: mid-stroke)")
    d.add_argument("--criterion", choices=("D", "E", "A"), default="D",
                   help="optimal-design criterion on the scaled information of the keys: D maximises its log "
                        "det (default), E its smallest eigenvalue (the worst-determined combination), A minimises "
                        "the trace of its inverse (the sum of the relative variances)")
    d.add_argument("--out", required=True, metavar="CMDS.csv", help="the command file to write (t, mode)")
    d.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")


def run(args) -> int:
    from .design import design, write_design

    out = out_path(args.out, suffix=".csv", what="the design is a CSV command file")
    res = design(args.plant, args.free, args.duration, y0=args.y0, criterion=args.criterion)
    write_design(res, out)
    if args.json:
        doc = res.to_dict()
        doc["written"] = str(out)
        print(json.dumps(jsonable(doc), sort_keys=True, allow_nan=False))
    else:
        print(res.format())
        print(f"wrote {out}")
    if res.status == "short":
        print(f"notice: {res.message}", file=sys.stderr)
    if not res.success:
        print(f"error: {res.message}", file=sys.stderr)
        return 1
    return 0
