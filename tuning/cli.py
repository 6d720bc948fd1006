"""``pneumaopt tune JOB.toml [--out DIR] [--workers N] [--json]``: its arguments
(:func:`add_arguments`) and what it does (:func:`run`), named in :data:`pneumaopt.cli.COMMANDS`.

The output folder defaults to ``<job file name without .toml>.out`` in the current folder (running
a shipped job never writes into the package's ``data/``).  ``--plant`` tunes on another plant (e.g.
one fitted by ``pneumaopt identify``), ``--scheduler`` names a Dask scheduler, ``--seconds`` caps
the wall time of this run.  The job's
``[workers] scheduler`` or the environment variable ``PNEUMAOPT_DASK_SCHEDULER`` send the
evaluations to a Dask cluster.  Prints the summary table (or, with ``--json``, one JSON object
on stdout); the progress bar goes to stderr.  Exit status 0 when a feasible point was found and
exported, 1 when none was (``SolverError``), 2 for a bad job file or output folder.
"""
from __future__ import annotations

import json
from pathlib import Path

from pneumaopt.errors import SolverError
from pneumaopt.results import jsonable

from .job import load_job
from .runner import tune


def default_out(job_path: "str | Path") -> Path:
    return Path.cwd() / (Path(job_path).stem + ".out")


def add_arguments(t) -> None:
    """The arguments of ``pneumaopt tune``."""
    t.description = ("Tune a controller by blackbox optimisation of closed-loop simulations "
                     "(docs/design.md §9). Re-running on an existing --out folder resumes the job.")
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


def run(args) -> int:
    job = load_job(args.job, plant=args.plant)
    out = Path(args.out) if args.out else default_out(args.job)
    res = tune(job, out, workers=args.workers, scheduler=args.scheduler, seconds=args.seconds)
    if args.json:
        print(json.dumps(jsonable(res.to_dict()), allow_nan=False, sort_keys=True))
    else:
        print(res.format())
    if not res.success:
        raise SolverError(f"tuning job {job.path}: no feasible point in {res.evaluations} evaluations "
                          f"({res.failed} failed); the journal and history are in {out}. Widen the bounds, relax the "
                          "constraints or raise the budget.")
    return 0
