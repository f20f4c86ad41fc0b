"""The complete EMMAE FDI system: bank, declaration, active supervisor, second
filtering stage and second-simultaneous-fault handling (Secs. V-X, Figs. 7, 15, 17).

Step contract
-------------
``fdi.step(t, y, V, u_prev)`` processes the measurement taken at time ``t``
[s] (y = [p q r alpha beta] in rad/s and rad, V in m/s) given the surface
commands ``u_prev`` [rad] that acted since the previous sample (the commands
issued at the previous sample time, excitation included; with the setting
``servo_model``, the default, the filters take the deflections a model of the
aircraft file's servos makes of them, so turn it off when ``u_prev`` holds
measured surface positions).  After it,
``fdi.xhat``, the probabilities, the declarations and ``fdi.excitation(t)``
(the supervisor's signal to add to the commands issued at ``t``) describe time
``t``.  Replaying a log row by row with the previous row's commands gives the
same numbers as the online run.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

import numpy as np

from emmae.codegen import FunctionSet
from emmae.codegen.fdi_logic import REASONS, STATUS_TIME
from emmae.codegen.fdi_settings import check_structure, settings_vector
from emmae.models import FILTER_STATE

from .bank import BankViews, checked_index
from .errors import FdiSettingsError, MeasurementError, TimeOrderError
from .settings import FdiSettings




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


_FAST_REAL = frozenset((float, np.float64))  # the types a flight's samples come in: one set lookup each


def _real(x, name: str) -> float:
    """``x`` as a float: a real number (numpy's too, or a 0-d array of one), not a bool."""
    if isinstance(x, bool) or not (isinstance(x, numbers.Real) or (
            isinstance(x, np.ndarray) and x.ndim == 0 and x.dtype.kind in "fiu")):
        raise MeasurementError(f"{name} must be a real number, got {x!r}")
    try:
        return float(x)
    except OverflowError:
        raise MeasurementError(f"{name} is beyond the range of a double, got {x!r}") from None


class FdiBinding(BankViews):
    """What :class:`EmmaeFdi` and :class:`emmae.fdi.CompiledFdi` share: the two are
    bindings of the same generated step (``<model>_<kind>_step``) and differ only in
    how they call it (CasADi's buffer interface or the C library).

    A subclass sets ``_state`` (the FDI state vector, blocks named by
    ``layout``), ``_out`` (the step's outputs by name) and ``_status`` /
    ``_n_events`` (one-element arrays), and implements ``_call``,
    ``_initial_state`` and the per-reason sample counts (``_count_reason``,
    ``_reason_counts``).
    """

    def _setup(self, functions: FunctionSet, settings: FdiSettings | None, kind: str) -> None:
        if kind not in ("emmae", "mmae"):
            raise FdiSettingsError(f"kind must be 'emmae' or 'mmae', got {kind!r}")
        self.settings = settings or FdiSettings()
        self.settings.validate()
        self.kind = kind
        reg = functions.registry
        check_structure(self.settings, reg)
        self.surfaces = reg.surfaces
        self.measurement = reg.output
        self.row = reg.row
        builder = reg.step_builder(kind)
        self.layout = builder.layout
        self.sizes = list(builder.sizes)
        self.n_filters = len(self.sizes)
        self.names = reg.filter_names(kind)
        self._filter_surface = reg.surface_of(kind)
        if not self.settings.floor * self.n_filters < 1:
            raise FdiSettingsError(
                f"probability floor {self.settings.floor} is too large for {self.n_filters} filters "
                f"(floor x filters must stay below 1)")
        self.second_fault = bool(self.settings.second_fault) and kind == "emmae"
        self._settings_vector = np.array(settings_vector(self.settings))
        self._gust_sigma = builder.gust_sigma_function() if builder.n_gust else None

    def _bind_views(self) -> None:
        st, lay = self._state, self.layout
        for b in ("p", "xhat", "dhat", "estimate", "sp", "filtered", "declared", "excited", "first", "frozen",
                  "skipped", "t_last", "started", "Z", "P"):
            setattr(self, "_v_" + b, st[lay.slice(b)])
        self._ev, self._role, self._evd = self._out["event"], self._out["event_role"], self._out["event_dhat"]
        self._Z_view, self._P_view = self._v_Z, self._v_P
        self._R_view, self._ll_view, self._S_view = self._out["R"], self._out["loglik"], self._out["S"]

    def reset(self) -> None:
        """Back to the state before the first sample (events cleared, step outputs zeroed)."""
        self._initial_state()
        self.events: list[FdiEvent] = []

    @property
    def sample_counts(self) -> dict:
        """How many samples each case of :data:`emmae.codegen.fdi_logic.REASONS` took, by its text."""
        counts = self._reason_counts()
        return {REASONS[r]: int(counts[r + 4]) for r in sorted(REASONS) if counts[r + 4]}

    # ------------------------------------------------------------------ step
    def step(self, t: float, y, V: float, u_prev) -> bool:
        """Process one sample (see the module docstring).  Returns False if it was skipped.

        Raises
        ------
        MeasurementError
            ``y`` or ``u_prev`` of the wrong size, or ``t`` or ``V`` not a real number (a NaN is one:
            the sample is skipped; numpy scalars and 0-d arrays are too).
        TimeOrderError
            ``t`` is not after the last processed sample (the sample is counted in ``skipped``).
        """
        if type(t) not in _FAST_REAL or type(V) not in _FAST_REAL:
            t, V = _real(t, "t"), _real(V, "V")
        y = np.asarray(y, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        N, m = len(self.surfaces), len(self.measurement)
        if y.shape != (m,) or u_prev.shape != (N,):
            raise MeasurementError(f"y must have {m} and u_prev {N} elements, got {y.shape} and {u_prev.shape}")
        t_last = self._v_t_last[0]
        self._call(t, y, V, u_prev)
        status = self._status[0]
        self._count_reason()
        if status > 0:
            if self._n_events[0]:
                self._collect_events(float(t))
            return True
        if status == STATUS_TIME:
            raise TimeOrderError(f"time must increase: {t} after {t_last}")
        return False

    def _collect_events(self, t: float) -> None:
        ev, role, d = self._ev, self._role, self._evd
        for i in range(len(self.surfaces)):
            if ev[i]:
                self.events.append(FdiEvent(t, self.surfaces.names[i], "declared" if ev[i] > 0 else "removed",
                                            "first" if role[i] else "second", float(d[i])))

    # ------------------------------------------------------------- accessors
    @property
    def p(self) -> np.ndarray:
        """Raw bank probabilities (``names`` labels them); a view, updated in place by each step."""
        return self._v_p

    @property
    def xhat(self) -> np.ndarray:
        """Probability-weighted state estimate [p q r alpha beta]; a view, updated in place."""
        return self._v_xhat

    @property
    def surface_p(self) -> np.ndarray:
        return self._v_sp.copy()

    @property
    def filtered(self) -> np.ndarray:
        return self._v_filtered.copy()

    @property
    def declared(self) -> np.ndarray:
        return self._v_declared != 0

    @property
    def excited(self) -> np.ndarray:
        return self._v_excited != 0

    @property
    def dhat(self) -> np.ndarray:
        """The surface filters' deflection estimates [rad] (NaN before the first commands): with float
        filters, each surface's two estimates weighted by their filters' probabilities."""
        return self._v_dhat.copy()

    @property
    def last_reason(self) -> int:
        """What happened to the last sample (a code of :data:`emmae.codegen.fdi_logic.REASONS`; 0 before any)."""
        return int(self._out["reason"][0])

    @property
    def first(self) -> int | None:
        f = int(self._v_first[0])
        return None if f < 0 else f

    @property
    def frozen(self) -> float:
        return float(self._v_frozen[0])

    @property
    def skipped(self) -> int:
        return int(self._v_skipped[0])

    @property
    def gust_sigma(self) -> np.ndarray:
        """RMS of the rotational gusts g_p g_q g_r the filters assume at the next sample [rad/s]:
        ``gust_rms``, or with ``gust_meter`` the turbulence meter's level times it (empty without
        ``gust_states``)."""
        if self._gust_sigma is None:
            return np.zeros(0)
        return np.asarray(self._gust_sigma(self._state, self._settings_vector), float).ravel()

    @property
    def meter_gusts(self) -> np.ndarray:
        """The turbulence meter's estimates of the rotational gusts g_p g_q g_r [rad/s] (its filter
        state's gust entries, a copy; empty without ``gust_states``): what ``gust_meter_floor`` and
        ``gust_meter_gain`` are calibrated from (``benchmarks/gust_meter.py``)."""
        if "Zm" not in self.layout:
            return np.zeros(0)
        zm = self._state[self.layout.slice("Zm")]  # the no-fault filter's [x, g]
        return np.array(zm[len(FILTER_STATE):], dtype=float)

    @property
    def meter_mean_squares(self) -> np.ndarray:
        """The meter's mean squares ms_k of g_p g_q g_r [rad^2/s^2] behind its level (a copy; empty
        without ``gust_states``)."""
        if "gust_ms" not in self.layout:
            return np.zeros(0)
        return np.array(self._state[self.layout.slice("gust_ms")], dtype=float)

    def estimate(self, i: int) -> float:
        """Best deflection estimate of surface ``i`` [rad] (frozen value for the first fault)."""
        return float(self._v_estimate[checked_index(i, self.surfaces.names, "surface")])

    def apply_to(self, allocator) -> None:
        """Reconfiguration hook (Sec. XI): merge the limits of declared surfaces to their estimates."""
        dec, est = self._v_declared, self._v_estimate
        for i in range(len(self.surfaces)):
            e = est[i]
            if dec[i] and not math.isnan(e):
                allocator.merge_limits(i, e)
            else:
                allocator.restore(i)

    def record_into(self, p, surface_p, filtered, declared, dhat, xhat) -> None:
        """Write the current outputs into preallocated rows (the simulation's logs)."""
        p[:] = self._v_p
        surface_p[:] = self._v_sp
        filtered[:] = self._v_filtered
        declared[:] = self._v_declared
        dhat[:] = self._v_estimate
        xhat[:] = self._v_xhat

    def combined_probabilities(self) -> dict:
        """Probabilities labelled with the faults they assume (Sec. X: Pbaf11, Pbaf13 ...)."""
        names, first = self.names, self.first
        if first is None:
            return {("none" if n == "nf" else n): float(self.p[k]) for k, n in enumerate(names)}
        f = self.surfaces.names[first]
        out = {"none": float(self.p[0])}
        for k, n in enumerate(names[1:], start=1):  # the first fault's own filters assume it alone
            out[n if self._filter_surface[k] == first else f"{f}+{n}"] = float(self.p[k])
        return out


class EmmaeFdi(FdiBinding):
    """EMMAE fault detection and isolation with supervision, on the generated functions.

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
        Raw bank probabilities (``names`` labels them).
    surface_p : ndarray (N,)
        Probability that each surface has failed: p_i (MMAE: summed over its
        levels), or for the isolated first fault i in second-fault mode
        1 - p_nf (every filter but the no-fault one then contains fault i).
    filtered : ndarray (N + 1,)
        Second-stage outputs (0 or 1) of [no fault, the surfaces in order], Sec. IX.
    declared, excited : ndarray of bool (N,)
    dhat : ndarray (N,)
        The surface filters' deflection estimates [rad]; :meth:`estimate`
        gives the isolated first fault's frozen value (Sec. X).
    xhat : ndarray (5,)
        Probability-weighted state estimate [p q r alpha beta] (whatever the measurement set).
    first : int or None
        Surface index of the isolated first fault (second-fault mode): a declared fault
        becomes it once its own filter has confirmed it (``first_confirm`` after the
        declaration dwell).
    events : list of FdiEvent
    skipped : int
        Samples skipped (non-finite, airspeed below ``V_min`` or above ``V_max``, non-increasing time).
    """

    def __init__(self, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae"):
        self._setup(functions, settings, kind)
        f = functions.fast(f"{kind}_step")
        f.arg("settings")[:] = self._settings_vector
        self._f = f
        self._state, self._next = f.arg("state"), f.res("state_next")
        self._t, self._y, self._V, self._u = f.arg("t"), f.arg("y"), f.arg("V"), f.arg("u_prev")
        self._out = {n: f.res(n) for n in f.name_out}
        self._status, self._n_events = self._out["status"], self._out["n_events"]
        self._init = functions.fast(f"{kind}_init", bind={"settings": f.arg("settings")})
        self._exc = functions.fast(f"{kind}_excitation", bind={"state": self._state, "settings": f.arg("settings")})
        self._bind_views()
        self.reset()

    def _initial_state(self) -> None:
        self._init.eval()
        self._state[:] = self._init.res("state")
        for a in self._out.values():  # as the C library's emmae_init leaves them
            a[:] = 0.0
        self._counts = np.zeros(9, dtype=np.int64)

    def _count_reason(self) -> None:
        self._counts[int(self._out["reason"][0]) + 4] += 1

    def _reason_counts(self) -> np.ndarray:
        return self._counts

    def _call(self, t, y, V, u) -> None:
        self._t[0] = t
        self._y[:] = y
        self._V[0] = V
        self._u[:] = u
        self._f.eval()
        if self._status[0] > 0:  # the step's contract: commit a processed sample, count a skipped one
            self._state[:] = self._next
        else:
            self._v_skipped[0] += 1

    def excitation(self, t: float) -> np.ndarray:
        """Supervisor's excitation [rad] to add to the commands issued at ``t`` (Sec. VII.A)."""
        self._exc.arg("t")[0] = t
        self._exc.eval()
        return self._exc.res("excitation").copy()
