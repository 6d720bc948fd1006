"""Runs that say "fine" when they are not: the status words of a closed-loop run.

A run can finish without diverging and still not be what a servo run is for.  Three words flag
it (:func:`run_flags`), from the simulated (true) position ``y`` and velocity ``v``:

``no motion``
    The reference asks the piston to move (it leaves the start position by more than
    :data:`MIN_DEMAND_MM` = 1 mm) but the piston's speed never exceeds :data:`NO_MOTION_MM_S`
    = 5 mm/s in a run of at least :data:`SETTLE_WINDOW_S` (a shorter one may not have started).  Any real move of these servos peaks at hundreds of mm/s (266–1053 mm/s in the
    shipped scenarios), while a piston held still by its friction creeps by well under 1 mm/s
    as the chamber pressures equalise (0.7 mm/s for SMC-DS on the qi2019 plant, whose four valves
    all open): 5 mm/s lies far from both.
``not settled``
    The run ends on a constant reference (a step, or a hold) and the mean speed over its last
    :data:`SETTLE_WINDOW_S` = 0.2 s exceeds :data:`SETTLE_MM_S` = 5 mm/s.  The window is the one
    the steady-state error (SSE) is measured over, so a run flagged here has an SSE that describes
    no steady state.  5 mm/s over 0.2 s is 1 mm of travel, the scale of the SSE itself; settled
    runs measure 0.00 mm/s there (static friction holds the piston), limit cycles 90–510 mm/s.
    A run that ends on a moving reference (a sine) is not judged, nor one cut short on purpose
    (``simulate --duration``: it ends where the user asked, not at the end of a hold).
``end-stop contact``
    The piston comes within :data:`END_STOP_MM` = 0.1 mm of either end of the stroke while the
    reference is at least :data:`MIN_DEMAND_MM` away from that end (contact the reference asks
    for is not flagged, nor resting at an end where the run starts).  The simulated end stop is a
    hard limit, so this is an impact on the end cap.

A flagged run is a failed run: ``success`` is False, ``pneumaopt simulate`` and ``compare`` exit
with status 1 (the metrics are still computed, printed and written: they are what happened).
"""
from __future__ import annotations

import dataclasses

import numpy as np

#: the piston's peak speed [mm/s] below which a run that should move counts as not moving
NO_MOTION_MM_S = 5.0
#: how far [mm] the reference must leave the start (or stay from an end) for a flag to apply
MIN_DEMAND_MM = 1.0
#: the final window [s] judged for settling (the window of the SSE)
SETTLE_WINDOW_S = 0.2
#: the mean speed [mm/s] over the final window above which the run has not settled
SETTLE_MM_S = 5.0
#: the distance [mm] from an end of the stroke that counts as contact
END_STOP_MM = 0.1

#: the words, in the order they are reported (the first is a run's status word)
WORDS = ("no motion", "end-stop contact", "not settled")


@dataclasses.dataclass(frozen=True)
class RunFlag:
    """One status word of a run and the numbers behind it (``detail``, a phrase with units)."""

    word: str
    detail: str

    def text(self) -> str:
        return f"{self.word} ({self.detail})"

    def to_dict(self) -> dict[str, str]:
        return {"word": self.word, "detail": self.detail}


def run_flags(t, y, v, y_ref, stroke: float, *, settling: bool = True) -> list[RunFlag]:
    """The flags of a run: sample times ``t`` [s], true position ``y`` [m] and velocity ``v``
    [m/s], reference ``y_ref`` [m], the plant's ``stroke`` [m] (see the module documentation).
    ``settling`` False skips "not settled" (a run cut short on purpose, ``--duration``)."""
    t, y, v, r = (np.asarray(a, dtype=float) for a in (t, y, v, y_ref))
    n = min(t.size, y.size, v.size, r.size)
    if n < 2:
        return []
    t, y, v, r = t[:n], y[:n], v[:n], r[:n]
    out: list[RunFlag] = []
    speed = np.abs(v) * 1e3
    demand = float(np.max(np.abs(r - y[0]))) * 1e3
    long_enough = float(t[-1] - t[0]) >= SETTLE_WINDOW_S   # a shorter run may not have started moving yet
    if long_enough and demand > MIN_DEMAND_MM and float(speed.max()) < NO_MOTION_MM_S:
        out.append(RunFlag("no motion", f"peak speed {speed.max():.2g} mm/s < {NO_MOTION_MM_S:g} mm/s while the "
                                        f"reference moves {demand:.4g} mm from the start"))
    tol, margin = END_STOP_MM * 1e-3, MIN_DEMAND_MM * 1e-3
    away = np.flatnonzero((y > tol) & (y < stroke - tol))
    if away.size:                               # contact after the piston first left an end
        k0 = int(away[0])
        low = (y[k0:] <= tol) & (r[k0:] >= margin)
        high = (y[k0:] >= stroke - tol) & (r[k0:] <= stroke - margin)
        hits = low | high
        if hits.any():
            first = k0 + int(np.argmax(hits))
            events = int(np.count_nonzero(hits[1:] & ~hits[:-1]) + (1 if hits[0] else 0))
            end = "chamber-A end (y = 0)" if y[first] <= tol else f"chamber-B end (y = {stroke * 1e3:g} mm)"
            out.append(RunFlag("end-stop contact", f"{events} contact(s) with the end stop, the first at t = "
                                                   f"{t[first]:.3f} s at the {end}"))
    ts = float(t[1] - t[0])
    m = int(round(SETTLE_WINDOW_S / ts)) if ts > 0 else 0
    if settling and 0 < m < n and float(np.ptp(r[-m:])) == 0.0:
        mean = float(speed[-m:].mean())
        if mean > SETTLE_MM_S:
            spread = float(np.ptp(y[-m:])) * 1e3
            out.append(RunFlag("not settled", f"mean speed {mean:.3g} mm/s > {SETTLE_MM_S:g} mm/s over the last "
                                              f"{SETTLE_WINDOW_S:g} s, position spread {spread:.3g} mm"))
    return sorted(out, key=lambda f: WORDS.index(f.word))
