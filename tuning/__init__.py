"""Constrained blackbox tuning of the controllers on closed-loop simulations (docs/design.md §9).

A job file (:mod:`tuning.job`) says what to tune; :func:`tune` runs it with a backend
(:mod:`tuning.backends`: ``nomad``, ``nlopt:*``, ``random``) on local workers or a Dask cluster
(:mod:`tuning.pool`), recording every evaluation in a crash-safe journal (:mod:`tuning.journal`),
and exports the best feasible point as a controller config (:mod:`tuning.export`).

    from tuning import load_job, tune
    result = tune(load_job("data/job_smc3.toml"), "out/tune_smc3")
    result.best["x"], result.files["tuned"]
"""
from .job import BACKENDS, Constraint, Free, Job, ScenarioSpec, load_job, parse_job
from .runner import TuneResult, problem_hash, tune, tune_file

__all__ = ["BACKENDS", "Constraint", "Free", "Job", "ScenarioSpec", "TuneResult", "load_job", "parse_job",
           "problem_hash", "tune", "tune_file"]
