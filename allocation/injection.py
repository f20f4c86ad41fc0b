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
    cancel and the other hypotheses see a disturbance (README, "Diagnosis beyond the paper").

    With ``healthy``, the pattern is drawn from the null space of the surfaces the FDI has not
    declared (the patterns of B's null space in which every declared surface stays still), so it
    keeps probing for a second fault while the first is declared; ``pause`` then stops it only
    while a surface that is not declared is excited.  With every pattern moving a declared
    surface there is nothing to inject (two declared surfaces of the default aircraft other than
    its rudder, which no pattern moves)."""

    amplitude_deg: float = 1.0
    frequencies_hz: tuple = (0.8, 1.3)
    start: float = 0.0
    pause: bool = True
    healthy: bool = False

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
        for name in ("pause", "healthy"):
            if not isinstance(getattr(self, name), bool):
                raise InjectionError(f"injection {name} must be true or false, got {getattr(self, name)!r}")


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
        self._basis = N
        self._patterns = {}
        self.directions, self.omega = self._pattern(())
        self.amplitude = float(self.settings.amplitude_deg) * DEG

    def _pattern(self, still: tuple) -> tuple:
        """Directions (columns, largest entry of each 1) of the null-space patterns in which the
        surfaces ``still`` do not move, and their angular frequencies [rad/s]."""
        if still in self._patterns:
            return self._patterns[still]
        N = self._basis
        tol = 1e-10 * max(1.0, float(np.max(np.abs(N)))) if N.size else 0.0
        moving = tuple(i for i in still if np.max(np.abs(N[i]), initial=0.0) > tol)
        if moving != still:  # a surface no pattern moves (the rudder) changes nothing
            self._patterns[still] = self._pattern(moving)
            return self._patterns[still]
        if still:
            _, sv, Vt = np.linalg.svd(N[list(still)])
            N = N @ Vt[int(np.sum(sv > tol)):].T
            N[list(still)] = 0.0
            for k in range(N.shape[1]):
                j = int(np.argmax(np.abs(N[:, k])))
                N[:, k] *= np.sign(N[j, k])
        scale = np.max(np.abs(N), axis=0) if N.size else np.ones(0)
        directions = N / np.where(scale > 0, scale, 1.0)
        f = self.settings.frequencies_hz
        omega = np.array([2 * math.pi * float(f[k % len(f)]) for k in range(N.shape[1])])
        self._patterns[still] = directions, omega
        return directions, omega

    def still(self, declared) -> tuple:
        """The surfaces the pattern keeps still: the ``declared`` ones with ``healthy``, else none."""
        if not self.settings.healthy or declared is None:
            return ()
        return tuple(int(i) for i in np.flatnonzero(np.asarray(declared)))

    def paused(self, excited, declared) -> bool:
        """Whether the injection pauses, given the FDI's ``excited`` and ``declared`` flags: with
        ``pause``, while a surface is excited or declared, or with ``healthy`` while a surface
        that is not declared is excited."""
        if not self.settings.pause:
            return False
        if self.settings.healthy:
            return bool(np.any(np.logical_and(np.asarray(excited) != 0, np.asarray(declared) == 0)))
        return bool(np.any(excited)) or bool(np.any(declared))

    def offset(self, t: float, declared=None) -> np.ndarray:
        """Preferred-deflection offset [rad] at time ``t`` [s] (zero before ``start``); with
        ``healthy``, in the patterns that keep the ``declared`` surfaces still."""
        directions, omega = self._pattern(self.still(declared))
        if t < self.settings.start or directions.shape[1] == 0:
            return np.zeros(directions.shape[0])
        return directions @ (self.amplitude * np.sin(omega * (t - self.settings.start)))
