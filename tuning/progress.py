"""The progress bar on stderr: evaluations done of the budget, failures, the best feasible
objective and its constraint values.  On a terminal it redraws one line; otherwise it prints a
line at most every 5 s (and at the end), so logs of batch runs stay short."""
from __future__ import annotations

import math
import sys
import time
from typing import Any, Mapping

from .job import Job


class Progress:
    def __init__(self, job: Job, *, enabled: bool = True, stream=None):
        self.job = job
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0
        self.failed = 0
        self.best: Mapping[str, Any] | None = None
        self._last = 0.0
        self._t0 = time.monotonic()
        self._drawn = 0

    def update(self, rec: Mapping[str, Any]) -> None:
        self.done += 1
        if rec["status"] != "ok":
            self.failed += 1
        elif rec.get("feasible") and (self.best is None or rec["objective"] < self.best["objective"]):
            self.best = rec
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty or now - self._last >= 5.0 or self.done == self.job.evaluations:
            self._draw(end="\r" if self.tty else "\n")
            self._last = now

    def line(self) -> str:
        n, budget = self.done, self.job.evaluations
        width = 24
        fill = min(width, int(width * n / budget)) if budget else width
        bar = "#" * fill + "-" * (width - fill)
        text = f"[{bar}] {n}/{budget} evals, {self.failed} failed, {time.monotonic() - self._t0:5.0f} s"
        if self.best is None:
            text += ", no feasible point yet"
        else:
            text += f", best {self.job.objective} {self.best['objective']:.5g}"
            cons = self.best.get("constraints", {})
            if cons:
                text += " (" + ", ".join(f"{c.aggregate} {c.metric} {cons[c.label]:.4g}" for c in self.job.constraints) + ")"
        return text

    def _draw(self, end: str) -> None:
        self.stream.write(self.line().ljust(100 if self.tty else 0) + end)
        self.stream.flush()
        self._drawn = self.done

    def close(self) -> None:
        if self.enabled and self._drawn and (self.tty or self._drawn != self.done):
            self._draw(end="\n")
