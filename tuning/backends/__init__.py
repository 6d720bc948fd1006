"""Tuning backends, one module each: ``nomad`` (NOMAD 4's MADS through PyNomadBBO), ``nlopt``
(COBYLA with constraints; BOBYQA, NEWUOA, Sbplx and DIRECT with an exact penalty) and ``random``
(seeded uniform / log-uniform sampling, the floor every backend must beat).

A backend is a function ``run(problem) -> str`` (its stop message) that asks
:meth:`tuning.problem.Problem.evaluate` for blocks of points until it converges or
``problem.stopped`` is set.  A backend holds no problem data of its own; the record of what was
evaluated is the journal, never the backend's state.
"""
from __future__ import annotations

from typing import Callable

from pneumaopt.errors import ConfigError


def get_backend(name: str) -> Callable:
    """The ``run(problem)`` function of backend ``name`` (e.g. ``"nomad"``, ``"nlopt:cobyla"``)."""
    if name == "nomad":
        from .nomad import run
        return run
    if name == "random":
        from .random import run
        return run
    if name.startswith("nlopt:"):
        from . import nlopt as nlopt_backend
        algorithm = name.split(":", 1)[1]
        if algorithm not in nlopt_backend.ALGORITHMS:
            raise ConfigError(f"unknown nlopt algorithm {algorithm!r}; expected one of "
                              f"{', '.join(nlopt_backend.ALGORITHMS)}.")
        return lambda problem: nlopt_backend.run(problem, algorithm)
    raise ConfigError(f"unknown backend {name!r}.")
