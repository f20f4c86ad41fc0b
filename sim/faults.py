"""Actuator faults on a schedule: what the surface really does while its command is ignored.

Kinds (all angles in radians inside, degrees in scenario files):

``lock``        locked in place at ``value``, or where it is when the fault starts (``value=None``)
``hardover``    runs to its upper (``direction=+1``) or lower limit at the rate limit and stays
``float_square``  floating, square wave between ``low`` and ``high`` with ``period`` [s]
``float_sine``  floating, ``offset + amplitude sin(2 pi t / period)``
``float_alpha`` floating with the local flow: ``offset + gain * alpha``
``loss``        loss of effectiveness: the surface follows its command but acts as ``factor`` times it
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from emmae.models import Layout

from .errors import FaultScheduleError

KINDS = ("lock", "hardover", "float_square", "float_sine", "float_alpha", "loss")


@dataclass(frozen=True)
class Fault:
    """One fault of one surface over [start, end) [s].

    ``surface`` names a surface of the aircraft flown; :meth:`FaultSchedule.check`
    checks the names against its layout (the simulation does, before it flies).
    """

    surface: str
    kind: str
    start: float
    end: float = math.inf
    value: float | None = None
    low: float = 0.0
    high: float = 0.0
    period: float = 1.0
    amplitude: float = 0.0
    offset: float = 0.0
    gain: float = 1.0
    direction: int = 1
    factor: float = 0.0

    def __post_init__(self):
        if not isinstance(self.surface, str) or not self.surface:
            raise FaultScheduleError(f"a fault's surface is a surface name, got {self.surface!r}")
        if self.kind not in KINDS:
            raise FaultScheduleError(f"unknown fault kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise FaultScheduleError(f"{self.surface} fault: start must be finite and >= 0, got {self.start}")
        if not self.end > self.start:
            raise FaultScheduleError(f"{self.surface} fault: negative or zero duration ({self.start} to {self.end} s)")
        if self.kind in ("float_square", "float_sine") and not self.period > 0:
            raise FaultScheduleError(f"{self.surface} fault: period must be positive")
        if self.kind == "hardover" and self.direction not in (-1, 1):
            raise FaultScheduleError(f"{self.surface} fault: direction must be +1 or -1")
        if self.kind == "loss" and not 0 <= self.factor <= 1:
            raise FaultScheduleError(f"{self.surface} fault: loss factor must be within [0, 1]")

    def index_in(self, surfaces: Layout) -> int:
        """Position of the fault's surface in ``surfaces`` (:class:`FaultScheduleError` if it has none)."""
        if self.surface not in surfaces:
            raise FaultScheduleError(f"unknown surface {self.surface!r}; expected one of {', '.join(surfaces.names)}")
        return surfaces.index(self.surface)

    def active(self, t: float) -> bool:
        return self.start <= t < self.end


class FaultSchedule:
    """A list of faults, checked for contradictions (two faults on one surface at once)."""

    def __init__(self, faults=()):
        self.faults = tuple(faults)
        for a in range(len(self.faults)):
            for b in range(a + 1, len(self.faults)):
                fa, fb = self.faults[a], self.faults[b]
                if fa.surface == fb.surface and fa.start < fb.end and fb.start < fa.end:
                    raise FaultScheduleError(
                        f"contradictory faults on {fa.surface}: {fa.kind} {fa.start}-{fa.end} s overlaps "
                        f"{fb.kind} {fb.start}-{fb.end} s"
                    )

    def check(self, surfaces: Layout) -> None:
        """:class:`FaultScheduleError` naming the first fault whose surface ``surfaces`` does not have."""
        for f in self.faults:
            f.index_in(surfaces)

    def __iter__(self):
        return iter(self.faults)

    def __len__(self):
        return len(self.faults)

    def active(self, t: float) -> list[Fault]:
        return [f for f in self.faults if f.active(t)]
