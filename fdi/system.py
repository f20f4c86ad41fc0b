"""The complete EMMAE FDI system: bank, declaration, active supervisor, second
filtering stage and second-simultaneous-fault handling (Secs. V-X, Figs. 7, 15, 17).

Step contract
-------------
``fdi.step(t, y, V, u_prev)`` processes the measurement taken at time ``t``
[s] (y = [p q r alpha beta] in rad/s and rad, V in m/s) given the surface
commands ``u_prev`` [rad] that acted since the previous sample (the commands
issued at the previous sample time, excitation included).  After it,
``fdi.xhat``, the probabilities, the declarations and ``fdi.excitation(t)``
(the supervisor's signal to add to the commands issued at ``t``) describe time
``t``.  Replaying a log row by row with the previous row's commands gives the
same numbers as the online run.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from emmae.codegen import fast_sum, FunctionSet
from emmae.models import SURFACES

from .bank import FilterBank
from .errors import MeasurementError
from .settings import DEG, FdiSettings


N = len(SURFACES)


@dataclass(frozen=True)
class FdiEvent:
    """A declaration or removal.

    t : time [s]; surface : name; kind : "declared" or "removed";
    role : "first" (isolated with no other fault declared) or "second";
    dhat : deflection estimate at that moment [rad] (NaN for the MMAE bank).
    """

    t: float
    surface: str
    kind: str
    role: str
    dhat: float

    def as_dict(self) -> dict:
        d = asdict(self)
        d["dhat_deg"] = None if math.isnan(self.dhat) else math.degrees(self.dhat)
        d["dhat"] = None if math.isnan(self.dhat) else self.dhat
        return d


class FdiOutputs:
    """Outputs shared by :class:`EmmaeFdi` and :class:`emmae.fdi.CompiledFdi`.

    Uses their ``p``, ``xhat``, ``first``, ``frozen`` and the per-surface
    arrays ``_sp`` (surface probabilities), ``_filtered``, ``_declared`` and
    ``_raw_dhat`` (the surface filters' estimates).
    """

    def estimate(self, i: int) -> float:
        """Best deflection estimate of surface ``i`` [rad] (frozen value for the first fault)."""
        return self.frozen if i == self.first else float(self._raw_dhat[i])

    def apply_to(self, allocator) -> None:
        """Reconfiguration hook (Sec. XI): merge the limits of declared surfaces to their estimates."""
        for i in range(N):
            e = self.estimate(i)
            if self._declared[i] and not math.isnan(e):
                allocator.merge_limits(i, e)
            else:
                allocator.restore(i)

    def record_into(self, p, surface_p, filtered, declared, dhat, xhat) -> None:
        """Write the current outputs into preallocated rows (the simulation's logs)."""
        p[:] = self.p
        surface_p[:] = self._sp
        filtered[:] = self._filtered
        declared[:] = self._declared
        dhat[:] = self._raw_dhat
        if self.first is not None:
            dhat[self.first] = self.frozen
        xhat[:] = self.xhat


class EmmaeFdi(FdiOutputs):
    """EMMAE fault detection and isolation with supervision.

    Parameters
    ----------
    functions : FunctionSet
        Generated functions of the aircraft (compiled for speed).
    settings : FdiSettings
    kind : {"emmae", "mmae"}
        ``mmae`` runs the classical kN+1 bank (Eq. 2) with the same logic
        (no deflection estimate, no second-fault handling) for comparison.

    Attributes (after each step)
    ----------
    p : ndarray (n_filters,)
        Raw bank probabilities (``bank.names`` labels them).
    surface_p : ndarray (5,)
        Probability that each surface has failed: p_i, or for the isolated
        first fault i in second-fault mode 1 - p_nf (every filter but the
        no-fault one then contains fault i).
    filtered : ndarray (6,)
        Second-stage outputs (0 or 1) of [no fault, da1, ..., dr], Sec. IX.
    declared : ndarray of bool (5,)
    dhat : ndarray (5,)
        Deflection estimates [rad]; the isolated first fault's is its frozen
        value (Sec. X).
    xhat : ndarray (5,)
        Probability-weighted state estimate.
    first : int or None
        Surface index of the isolated first fault (second-fault mode).
    events : list of FdiEvent
    skipped : int
        Samples skipped (non-finite, airspeed below ``V_min``).
    """

    def __init__(self, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae"):
        self.settings = settings or FdiSettings()
        self.bank = FilterBank(functions, self.settings, kind)
        self.kind = kind
        self.second_fault = self.settings.second_fault and kind == "emmae"
        self.reset()

    def reset(self) -> None:
        self.bank.initialized = False
        self.bank.reset_probabilities()
        self._sp = [0.0] * N
        self._filtered = [1.0] + [0.0] * N
        self._lowpass = list(self._filtered)
        self._declared = [False] * N
        self._above, self._below = [0.0] * N, [0.0] * N
        self._excited = [False] * N
        self._ex_above, self._ex_below = [0.0] * N, [0.0] * N
        self.first: int | None = None
        self.frozen = math.nan
        self.dhat = np.full(N, math.nan)
        self.events: list[FdiEvent] = []
        self.skipped = 0
        self._t_last: float | None = None
        self._y_first: np.ndarray | None = None
        self._V_last = math.nan
        self._U = np.zeros((self.bank.n_filters, N))

    # ------------------------------------------------------------- accessors
    @property
    def names(self) -> list:
        """One label per filter of the bank."""
        return self.bank.names

    @property
    def n_filters(self) -> int:
        return self.bank.n_filters

    @property
    def p(self) -> np.ndarray:
        return self.bank.p

    @property
    def xhat(self) -> np.ndarray:
        return self.bank.xhat

    @property
    def _raw_dhat(self) -> np.ndarray:
        return self.dhat

    def excitation(self, t: float) -> np.ndarray:
        """Supervisor's excitation [rad] to add to the commands issued at ``t`` (Sec. VII.A)."""
        sup = self.settings.supervisor
        out = np.zeros(N)
        if not sup.enabled or not any(self._excited):
            return out
        c = math.cos(2 * math.pi * sup.frequency * t)
        for i in range(N):
            if self._excited[i]:
                out[i] = (sup.base_deg + sup.gain_deg * (1.0 - self._sp[i])) * DEG * c
        return out

    # ------------------------------------------------------------------ step
    def step(self, t: float, y, V: float, u_prev) -> bool:
        """Process one sample (see the module docstring).  Returns False if it was skipped."""
        y = np.asarray(y, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        if y.shape != (5,) or u_prev.shape != (N,):
            raise MeasurementError(f"y must have 5 and u_prev {N} elements, got {y.shape} and {u_prev.shape}")
        s = self.settings
        if not (math.isfinite(fast_sum(y)) and math.isfinite(V) and math.isfinite(fast_sum(u_prev))) or V < s.V_min:
            self.skipped += 1
            return False
        bank = self.bank
        if self._t_last is None:  # first sample: states from it; deflections wait for the first commands
            bank.initialize(y, np.zeros(N))
            self._y_first = y.copy()
            self._t_last, self._V_last = t, V
            self._update_logic(0.0)
            return True
        dt = t - self._t_last
        if dt <= 0:
            raise MeasurementError(f"time must increase: {t} after {self._t_last}")
        if self._y_first is not None:  # deflection states start at the commands that acted since
            bank.initialize(self._y_first, u_prev)
            self._y_first = None
        if dt > s.max_gap:
            bank.initialize(y, u_prev)
        else:
            U = self._U
            U[:] = u_prev
            if self.first is not None:
                U[1:, self.first] = self.frozen  # Sec. X: the other filters get the frozen estimate
                U[self.first + 1, :] = u_prev
            if not bank.step(y, U, self._V_last, dt):
                self.skipped += 1
                return False
        self._t_last, self._V_last = t, V
        self.dhat[:] = bank.dhat
        self._update_logic(dt)
        return True

    def _update_logic(self, dt: float) -> None:
        # plain floats: five-element numpy operations cost more than the arithmetic
        s, bank = self.settings, self.bank
        p = bank.p
        p0 = float(p[0])
        sp = (bank.surface_probabilities() if self.kind == "mmae" else p[1:]).tolist()
        if self.first is not None:
            sp[self.first] = 1.0 - p0
            if p[self.first + 1] > s.declare_threshold:  # "first fault only" dominant: keep tracking
                self.frozen = float(self.dhat[self.first])
        self._sp = sp
        # declaration with dwell times (Sec. VI.A), supervisor (Sec. VII.A) on the raw probabilities
        thr, rthr, ddw, rdw = s.declare_threshold, s.remove_threshold, s.declare_dwell, s.remove_dwell
        above, below, declared = self._above, self._below, self._declared
        t = self._t_last
        for i in range(N):
            spi = sp[i]
            a_i = above[i] = above[i] + dt if spi > thr else 0.0
            b_i = below[i] = below[i] + dt if spi < rthr else 0.0
            if not declared[i]:
                if a_i >= ddw and spi > thr:
                    self._declare(t, i)
            elif b_i >= rdw and spi < rthr:
                self._remove(t, i)
        sup = s.supervisor
        if sup.enabled:
            ea, eb, ex = self._ex_above, self._ex_below, self._excited
            trig, tdw, rldw = sup.trigger, sup.trigger_dwell, sup.release_dwell
            for i in range(N):
                if sp[i] > trig:
                    ea[i] += dt
                    eb[i] = 0.0
                else:
                    ea[i] = 0.0
                    eb[i] += dt
                if ea[i] >= tdw:
                    ex[i] = True
                if eb[i] >= rldw:
                    ex[i] = False
        # second filtering stage (Sec. IX): low-pass then hysteresis
        st = s.second_stage
        a = dt / (1.0 / (2 * math.pi * st.cutoff) + dt) if dt > 0 else 1.0
        lp, fl = self._lowpass, self._filtered
        lp[0] += a * (p0 - lp[0])
        for i in range(N):
            lp[i + 1] += a * (sp[i] - lp[i + 1])
        for i in range(N + 1):
            fl[i] = 1.0 if lp[i] > st.high else (0.0 if lp[i] < st.low else fl[i])

    @property
    def surface_p(self) -> np.ndarray:
        return np.array(self._sp)

    @property
    def filtered(self) -> np.ndarray:
        return np.array(self._filtered)

    @property
    def declared(self) -> np.ndarray:
        return np.array(self._declared)

    @property
    def excited(self) -> np.ndarray:
        return np.array(self._excited)

    def _declare(self, t: float, i: int) -> None:
        role = "first" if self.first is None and not any(self._declared) else "second"
        self._declared[i] = True
        d = float(self.dhat[i])
        if self.second_fault and self.first is None:
            self.first, self.frozen = i, d
        self.events.append(FdiEvent(float(t), SURFACES.names[i], "declared", role, d))

    def _remove(self, t: float, i: int) -> None:
        self._declared[i] = False
        role = "first" if i == self.first else ("second" if self.first is not None else "first")
        self.events.append(FdiEvent(float(t), SURFACES.names[i], "removed", role, self.estimate(i)))
        if i == self.first:
            self.first, self.frozen = None, math.nan
            others = [j for j in range(N) if self._declared[j]]
            if self.second_fault and others:  # the remaining fault becomes the first
                self.first, self.frozen = others[0], float(self.dhat[others[0]])

    def combined_probabilities(self) -> dict:
        """Probabilities labelled with the faults they assume (Sec. X: Pbaf11, Pbaf13 ...)."""
        names = self.bank.names
        if self.first is None:
            return {("none" if n == "nf" else n): float(self.p[k]) for k, n in enumerate(names)}
        f = SURFACES.names[self.first]
        out = {"none": float(self.p[0])}
        for k, n in enumerate(names[1:], start=1):
            out[f if n == f else f"{f}+{n}"] = float(self.p[k])
        return out
