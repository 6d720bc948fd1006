"""``pneumaopt tune JOB.toml [--out DIR] [--workers N] [--json]`` (dispatched from
:mod:`pneumaopt.cli`).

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

from .job import load_job
from .runner import tune


def default_out(job_path: "str | Path") -> Path:
    return Path.cwd() / (Path(job_path).stem + ".out")


def run(args) -> int:
    job = load_job(args.job, plant=getattr(args, "plant", None))
    out = Path(args.out) if args.out else default_out(args.job)
    res = tune(job, out, workers=args.workers, scheduler=getattr(args, "scheduler", None),
               seconds=getattr(args, "seconds", None))
    if args.json:
        from pneumaopt.compare import jsonable
        print(json.dumps(jsonable(res.to_dict()), allow_nan=False, sort_keys=True))
    else:
        print(res.format())
    if not res.success:
        raise SolverError(f"tuning job {job.path}: no feasible point in {res.evaluations} evaluations "
                          f"({res.failed} failed); the journal and history are in {out}. Widen the bounds, relax the "
                          "constraints or raise the budget.")
    return 0
