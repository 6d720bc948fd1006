"""The ``random`` backend: seeded sampling, the floor every other backend must beat.

The first block starts with the job's start point; every other point is drawn with
``numpy.random.default_rng(seed)`` uniformly in the unit coordinates of the free parameters — so
uniformly in the value, or log-uniformly for ``log = true`` parameters, and integers rounded.
Points are drawn in blocks of the job's ``block`` size until the budget is used.  Sampling stops
early when 100 blocks in a row bring no new point (a small integer domain fully explored).
"""
from __future__ import annotations

import numpy as np


def run(problem) -> str:
    rng = np.random.default_rng(problem.seed)
    first = True
    stale = 0
    while not problem.stopped:
        us = rng.random((problem.block, problem.n))
        points = [problem.to_x(u) for u in us]
        if first:
            points[0] = dict(problem.job.start())
            first = False
        before = problem.counter
        problem.evaluate(points)
        stale = stale + 1 if problem.counter == before else 0
        if stale >= 100:
            return "no new points in 100 blocks: the domain is exhausted"
    return problem.stop_reason
