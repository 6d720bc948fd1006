"""Tuning backends, one module each: ``nomad`` (NOMAD 4's MADS through PyNomadBBO), ``nlopt``
(COBYLA with constraints; BOBYQA, NEWUOA, Sbplx and DIRECT with an exact penalty) and ``random``
(seeded uniform / log-uniform sampling, the floor every backend must beat).

A backend is a function ``run(problem) -> str`` (its stop message) that asks
:meth:`tuning.problem.Problem.evaluate` for blocks of points until it converges or
``problem.stopped`` is set.  A backend holds no problem data of its own; the record of what was
evaluated is the journal, never the backend's state.  :data:`REGISTRY` names them as the
controllers and plant models are named: backend name -> ``"module:function"``.
"""
from __future__ import annotations

from typing import Callable

from pneumaopt.registry import Registry

#: backend name -> "module:function" (imported on first use)
REGISTRY = Registry("backend", {
    "nomad": "tuning.backends.nomad:run",
    "nlopt:cobyla": "tuning.backends.nlopt:cobyla",
    "nlopt:bobyqa": "tuning.backends.nlopt:bobyqa",
    "nlopt:newuoa": "tuning.backends.nlopt:newuoa",
    "nlopt:sbplx": "tuning.backends.nlopt:sbplx",
    "nlopt:direct": "tuning.backends.nlopt:direct",
    "random": "tuning.backends.random:run",
})


def get_backend(name: str) -> Callable:
    """The ``run(problem)`` function of backend ``name`` (e.g. ``"nomad"``, ``"nlopt:cobyla"``)."""
    return REGISTRY.load(name)
