"""The controller protocol the simulator calls (the controllers themselves live one module each).

A controller is built from a plant parameter set and a settings object, then::

    controller.reset(measurement, reference)     # at the start of a run
    command = controller.step(measurement)       # once per controller period

``period`` [s] is the controller's own period (a multiple of the sampling period).  ``step`` gets a
:class:`Measurement` — what a real bench measures at that instant, nothing else — and returns a
mode (1, 2, 3), four valve booleans, or an (m, 4) array of valve commands splitting its period into
m equal parts (for PWM-type controllers; each part must be at least the simulator's edge grid).
After each step, ``status`` may hold a short text (e.g. ``"fallback"``), recorded per step.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Protocol, runtime_checkable


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One sample of the bench's sensors.

    t     : float — time [s]
    y     : float — measured position [m] from the chamber-A end
    pa    : float — measured chamber A pressure [Pa abs]
    pb    : float — measured chamber B pressure [Pa abs]
    ps    : float — measured supply pressure [Pa abs] (the plant's supply when not measured)
    y_ref : float — the reference position at ``t`` [m]
    """

    t: float
    y: float
    pa: float
    pb: float
    ps: float
    y_ref: float


@runtime_checkable
class Controller(Protocol):
    """What the closed-loop simulator needs of a controller."""

    period: float
    status: str

    def reset(self, measurement: Measurement, reference: Callable[[float], float] | None = None) -> None:
        """Forget all history; ``reference(t)`` [m] may be used for preview."""

    def step(self, measurement: Measurement):
        """The command for the period starting at ``measurement.t``."""
