"""Null-space excitation injected through the allocator (Sec. VII.A, refs. [13, 14]).

Where the allocator has redundancy, a deflection pattern n with B n = 0 moves
the surfaces without producing any control moment.  Superimposed on the
allocation (as a preferred offset of the QP, so the bounds still hold), it
excites every surface in the null space continuously without disturbing the
flight -- as long as the surfaces move.  A locked surface does not follow its
share of the pattern, the moment no longer cancels, and the fault filters see
it at once, long before the supervisor's trigger (p_i > 5 %) fires; a locked
surface that recovers follows the pattern again, which a constant-deflection
hypothesis cannot explain.  Each null-space direction gets its own frequency
(decorrelated excitation, Sec. VII.A).  A surface alone on its axis (the
rudder of the default aircraft) is not in the null space and still needs the
supervisor's visible excitation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from emmae.models.errors import ConfigurationError
from emmae.models.units import DEG


class InjectionError(ConfigurationError):
    """Invalid null-space injection settings; the message names the setting."""


@dataclass
class InjectionSettings:
    """Null-space injection: ``amplitude_deg`` [deg] on each direction's largest surface,
    one sine per null-space direction at ``frequencies_hz`` [Hz] (cycled when there are
    more directions than frequencies), from ``start`` [s] on; with ``pause`` (the default), none
    while the FDI excites or has declared a surface: the supervisor's own excitation then probes,
    and a failed surface does not follow its share of the pattern, so the moments no longer
    cancel and the other hypotheses see a disturbance (README, "Diagnosis beyond the paper")."""

    amplitude_deg: float = 1.0
    frequencies_hz: tuple = (0.8, 1.3)
    start: float = 0.0
    pause: bool = True

    def validate(self) -> None:
        a = self.amplitude_deg
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not (0 <= a <= 10):
            raise InjectionError(f"injection amplitude_deg must be a number in [0, 10], got {a!r}")
        f = self.frequencies_hz
        if (not isinstance(f, (tuple, list)) or not f
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not (0 < x < 25) for x in f)):
            raise InjectionError(f"injection frequencies_hz must be a non-empty list of numbers in (0, 25), got {f!r}")
        if len(set(float(x) for x in f)) != len(f):
            raise InjectionError(f"injection frequencies_hz must differ from each other (decorrelated), got {f!r}")
        s = self.start
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s >= 0):
            raise InjectionError(f"injection start must be a number >= 0, got {s!r}")
        if not isinstance(self.pause, bool):
            raise InjectionError(f"injection pause must be true or false, got {self.pause!r}")


class NullSpaceInjection:
    """The injected offset of an allocator's null space.

    Parameters
    ----------
    null_space : array (5, k)
        Basis of the null space of B (:meth:`ControlAllocator.null_space`).
    settings : InjectionSettings
    """

    def __init__(self, null_space, settings: InjectionSettings | None = None):
        self.settings = settings or InjectionSettings()
        self.settings.validate()
        N = np.asarray(null_space, dtype=float)
        if N.ndim != 2:
            raise InjectionError(f"null space basis must be a matrix, got shape {N.shape}")
        scale = np.max(np.abs(N), axis=0) if N.size else np.ones(0)
        self.directions = N / np.where(scale > 0, scale, 1.0)
        f = self.settings.frequencies_hz
        self.omega = np.array([2 * math.pi * float(f[k % len(f)]) for k in range(N.shape[1])])
        self.amplitude = float(self.settings.amplitude_deg) * DEG

    def paused(self, excited, declared) -> bool:
        """Whether the injection pauses, given the FDI's ``excited`` and ``declared`` flags."""
        return bool(self.settings.pause) and (bool(np.any(excited)) or bool(np.any(declared)))

    def offset(self, t: float) -> np.ndarray:
        """Preferred-deflection offset [rad] at time ``t`` [s] (zero before ``start``)."""
        if t < self.settings.start or self.directions.shape[1] == 0:
            return np.zeros(self.directions.shape[0])
        return self.directions @ (self.amplitude * np.sin(self.omega * (t - self.settings.start)))
