"""``pneumaopt identify``: the command-line face of :func:`identification.identify` (docs/design.md §10):
its arguments (:func:`add_arguments`) and what it does (:func:`run`), named in :data:`pneumaopt.cli.COMMANDS`.

Writes the fitted plant TOML (``--out``), optionally a report folder (``--report DIR``, see
:mod:`identification.report`), and prints a summary — or,
with ``--json``, one JSON object and nothing else on stdout.  Exit status 0 when IPOPT converged,
1 when it did not (the files hold the last iterate), 2 for bad input.
"""
from __future__ import annotations

import argparse

import json
import sys
from pathlib import Path

from pneumaopt import atomic
from pneumaopt.commands import out_path
from pneumaopt.errors import DataError
from pneumaopt.params import load_plant
from pneumaopt.results import jsonable

from .fit import identify
from .problem import FitOptions
from .shooting import RATE_BLEND
from .report import write_report


def _blend(text: str) -> float:
    """``--flow-rate-blend``'s value: a finite number >= 0 (argparse turns the error into exit 2)."""
    try:
        k = float(text)
    except ValueError:
        k = float("nan")
    if not (k >= 0.0 and k < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a number of sub-steps >= 0 (0: off, 0.3: the measured value), "
                                         f"got {text!r}")
    return k


def add_arguments(i) -> None:
    """The arguments of ``pneumaopt identify``."""
    i.description = ("Fit the free parameter groups of a plant from one or more bench logs "
                     "(docs/design.md §8); writes a fitted plant TOML usable anywhere a PLANT is.")
    i.add_argument("--plant", required=True, help="preset name or plant TOML fixing what is known (and bounds / "
                                                  "starting values of the free parameters)")
    i.add_argument("--log", action="append", required=True, metavar="CSV",
                   help="a bench log (docs/design.md §4); repeat for several experiments")
    i.add_argument("--free", default="valve,friction",
                   help="comma-separated groups to fit: valve, friction, volumes, mass (default valve,friction)")
    i.add_argument("--locked", action="append", default=[], metavar="CSV",
                   help="one of the --log files was recorded with the piston clamped (repeatable); a log whose "
                        "position never moves under a pressure force no plausible friction could hold is "
                        "recognised without it")
    i.add_argument("--pressure-cutoff", type=float, default=None, metavar="HZ",
                   help="the pressure sensors' nominal first-order low-pass [Hz] for every log that does not "
                        "declare its own (# pressure_cutoff_hz or # sensors); 0: unfiltered")
    i.add_argument("--profile", default=None, metavar="KEYS",
                   help="comma-separated free keys: profile-likelihood 95 %% intervals (re-fits with each key "
                        "held on a grid, each end refined by further re-fits), in the JSON and, with --report, as figures")
    i.add_argument("--no-model-form", action="store_true",
                   help="skip the model-form step (by default, when a stick-slip friction key is free and a log has "
                        "the piston free, the exact simulator's noise-free replay of the logs with the fitted "
                        "parameters is refitted: the shift is the fit model's own bias at reversals without a rest; "
                        "the estimate is corrected by it and its size joins the standard errors as a model-form "
                        "term). Without it the errors are statistical only; the step took 15 s (median) of the 13-key fit of 22 s of logs")
    i.add_argument("--no-friction-law", action="store_true",
                   help="skip the friction-law step (by default, for qi2019 with a Stribeck velocity free and a log "
                        "with the piston free, the friction keys are refitted with Stribeck exponents of 1.75 and 2.25 "
                        "instead of the paper's 2, and their spread over an exponent of 2 +- 0.5 joins the standard "
                        "errors as a friction-law term). Without it the errors assume the paper's friction law; the step took 5-6 s of the 13-key fit of "
                        "22 s of logs at a load average of 2")
    i.add_argument("--flow-rate-blend", type=_blend, default=RATE_BLEND, metavar="K",
                   help=f"the fit model's blend across a flow-law jump spans at least K RK4 sub-steps of the "
                        f"chamber's pressure rate (default {RATE_BLEND:g}, the value measured in "
                        f"identification.shooting; 0: the fixed band alone). On logs whose chambers fill through the "
                        f"choke ratio near an end of stroke the fit with the fixed band can cycle to its iteration "
                        f"cap; with {RATE_BLEND:g} the check plant's 22 s logs converge in 8-18 iterations (see the README)")
    i.add_argument("--out", required=True, help="fitted plant TOML")
    i.add_argument("--report", default=None, metavar="DIR", help="folder for validation figures and tables")
    i.add_argument("--json", action="store_true", help="print one JSON summary object on stdout")


def run(args) -> int:
    out = out_path(args.out, suffix=".toml", what="the fitted plant is a TOML file")
    if args.report is not None and Path(args.report).exists() and not Path(args.report).is_dir():
        raise DataError(f"--report {args.report!r} exists and is not a folder.")
    result = identify(args.plant, args.log, args.free, options=FitOptions(model_form=not args.no_model_form,
                                                                    friction_law=not args.no_friction_law,
                                                                    flow_rate_blend=args.flow_rate_blend),
                      locked=args.locked, pressure_cutoff=args.pressure_cutoff,
                      profile=args.profile or (),
                      progress=lambda phrase: print(f"identify: {phrase}", file=sys.stderr, flush=True))
    for n in result.notices:  # what was assumed about the logs: on stderr whatever the format
        print(f"notice: {n}", file=sys.stderr)
    atomic.write_text(out, result.to_toml())  # a kill or a full disk never leaves half a plant file
    load_plant(out)  # the file must work anywhere a PLANT is accepted
    written = {"plant": str(out)}
    if args.report is not None:
        written["report"] = write_report(result, Path(args.report))
    summary = jsonable(result.to_dict())
    summary["written"] = written
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(result.format())
        print(f"wrote {out}" + (f" and the report in {args.report}" if args.report else ""))
    if result.warnings and args.json:
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
    if not result.success:
        print(f"error: {result.message}", file=sys.stderr)
        return 1
    return 0
