"""The EMMAE FDI on the compiled C library (``emmae codegen --library``).

:class:`CompiledFdi` has the interface of :class:`emmae.fdi.EmmaeFdi` and the
same step contract; every step is one C call (bank, declaration, supervisor,
second stage, second fault), and the outputs are numpy views into the C state.
It gives the same numbers as :class:`EmmaeFdi` (both call the same generated
bank, compiled with the same flags) at a fraction of the Python overhead; the
closed-loop simulation uses it when it can (``SimConfig.fdi_engine``).
"""
from __future__ import annotations

import ctypes
import math

import numpy as np

from emmae.codegen import FunctionSet
from emmae.codegen.library import _INT_FIELDS, SETTINGS_FIELDS, _get, compiled_fdi_library
from emmae.models import SURFACES

from .errors import FdiSettingsError, MeasurementError
from .settings import FdiSettings
from .system import FdiEvent, FdiOutputs

N = len(SURFACES)
_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


class CSettings(ctypes.Structure):
    """``emmae_settings`` of ``emmae_fdi.h``, field for field."""

    _fields_ = [(c, (ctypes.c_int if c in _INT_FIELDS else ctypes.c_double) * n if n > 1
                 else (ctypes.c_int if c in _INT_FIELDS else ctypes.c_double)) for c, n, _ in SETTINGS_FIELDS]


def c_settings(settings: FdiSettings) -> CSettings:
    s = CSettings()
    for c, n, path in SETTINGS_FIELDS:
        v = _get(settings, path)
        if n > 1:
            getattr(s, c)[:] = [float(x) for x in v]
        else:
            setattr(s, c, int(v) if c in _INT_FIELDS else float(v))
    return s


def _bind(lib) -> None:
    vp = ctypes.c_void_p
    sigs = {
        "emmae_size": (ctypes.c_ulong, []),
        "emmae_init": (ctypes.c_int, [vp, ctypes.POINTER(CSettings)]),
        "emmae_step": (ctypes.c_int, [vp, ctypes.c_double, _DP, ctypes.c_double, _DP]),
        "emmae_estimate": (ctypes.c_double, [vp, ctypes.c_int]),
        "emmae_excitation": (None, [vp, ctypes.c_double, _DP]),
        "emmae_first_fault": (ctypes.c_int, [vp]),
        "emmae_skipped": (ctypes.c_long, [vp]),
        "emmae_event_count": (ctypes.c_long, [vp]),
        "emmae_event": (ctypes.c_int, [vp, ctypes.c_long, _DP, _IP, _IP, _IP, _DP]),
        "emmae_run": (ctypes.c_long, [vp, ctypes.c_long, _DP, _DP, _DP, _DP, _DP]),
    }
    for name in ("emmae_probabilities", "emmae_surface_probabilities", "emmae_filtered",
                 "emmae_state_estimate", "emmae_deflections"):
        sigs[name] = (_DP, [vp])
    for name in ("emmae_declared_flags", "emmae_excited_flags"):
        sigs[name] = (_IP, [vp])
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


class CompiledFdi(FdiOutputs):
    """EMMAE FDI on the compiled C library, with the interface of :class:`EmmaeFdi`.

    Parameters
    ----------
    functions : FunctionSet
        Generated functions of the aircraft (its registry generates the library).
    settings : FdiSettings
    library : path, optional
        A shared object built by :func:`emmae.codegen.library.compile_library`;
        by default the library of ``functions``' aircraft, compiled once and
        cached (:func:`emmae.codegen.library.compiled_fdi_library`).

    Attributes
    ----------
    As :class:`EmmaeFdi` (``p``, ``surface_p``, ``filtered``, ``declared``,
    ``dhat``, ``xhat``, ``first``, ``events``, ``skipped``), plus ``names``
    and ``n_filters`` of the bank and ``events_lost``.

    Raises
    ------
    FdiSettingsError
        Settings out of range (checked in Python, then by ``emmae_init``).
    """

    kind = "emmae"

    def __init__(self, functions: FunctionSet, settings: FdiSettings | None = None, library=None):
        self.settings = settings or FdiSettings()
        self.settings.validate()
        reg = functions.registry
        self.names = ["nf"] + list(SURFACES.names)
        self.n_filters = len(reg.bank_sizes("emmae"))
        if not self.settings.floor * self.n_filters < 1:
            raise FdiSettingsError(
                f"probability floor {self.settings.floor} is too large for {self.n_filters} filters "
                f"(floor x filters must stay below 1)")
        self.library = library if library is not None else compiled_fdi_library(reg)
        lib = ctypes.CDLL(str(self.library))
        _bind(lib)
        self._lib = lib
        self._buf = ctypes.create_string_buffer(lib.emmae_size())
        self._settings_c = c_settings(self.settings)
        buf = self._buf
        self._y, self._u, self._exc = np.zeros(5), np.zeros(N), np.zeros(N)
        self._yp, self._up, self._excp = (a.ctypes.data_as(_DP) for a in (self._y, self._u, self._exc))
        self._p = np.ctypeslib.as_array(lib.emmae_probabilities(buf), (self.n_filters,))
        self._sp = np.ctypeslib.as_array(lib.emmae_surface_probabilities(buf), (N,))
        self._filtered = np.ctypeslib.as_array(lib.emmae_filtered(buf), (N + 1,))
        self._xhat = np.ctypeslib.as_array(lib.emmae_state_estimate(buf), (5,))
        self._raw_dhat = np.ctypeslib.as_array(lib.emmae_deflections(buf), (N,))
        self._declared = np.ctypeslib.as_array(lib.emmae_declared_flags(buf), (N,))
        self._excited = np.ctypeslib.as_array(lib.emmae_excited_flags(buf), (N,))
        self._step = lib.emmae_step
        self.reset()

    def reset(self) -> None:
        if self._lib.emmae_init(self._buf, ctypes.byref(self._settings_c)) != 0:
            raise FdiSettingsError("emmae_init rejected the settings")
        self.first: int | None = None
        self.frozen = math.nan
        self.events: list[FdiEvent] = []
        self.events_lost = 0
        self._n_events = 0
        self._t_last: float | None = None

    # ------------------------------------------------------------------ step
    def step(self, t: float, y, V: float, u_prev) -> bool:
        """Process one sample (see :meth:`EmmaeFdi.step`).  Returns False if it was skipped."""
        y = np.asarray(y, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        if y.shape != (5,) or u_prev.shape != (N,):
            raise MeasurementError(f"y must have 5 and u_prev {N} elements, got {y.shape} and {u_prev.shape}")
        self._y[:] = y
        self._u[:] = u_prev
        r = self._step(self._buf, t, self._yp, V, self._up)
        if r < 0:
            raise MeasurementError(f"time must increase: {t} after {self._t_last}")
        if r:
            self._t_last = t
            lib, buf = self._lib, self._buf
            first = lib.emmae_first_fault(buf)
            self.first = None if first < 0 else first
            self.frozen = lib.emmae_estimate(buf, first) if first >= 0 else math.nan
            n = lib.emmae_event_count(buf)
            if n != self._n_events:
                self._collect_events(n)
        return bool(r)

    def _collect_events(self, n: int) -> None:
        t, d = ctypes.c_double(), ctypes.c_double()
        surface, kind, role = ctypes.c_int(), ctypes.c_int(), ctypes.c_int()
        refs = [ctypes.byref(v) for v in (t, surface, kind, role, d)]
        for k in range(self._n_events, n):
            if not self._lib.emmae_event(self._buf, k, *refs):
                self.events_lost += 1
                continue
            self.events.append(FdiEvent(t.value, SURFACES.names[surface.value], "declared" if kind.value else "removed",
                                        "first" if role.value else "second", d.value))
        self._n_events = n

    # ------------------------------------------------------------- accessors
    @property
    def p(self) -> np.ndarray:
        return self._p

    @property
    def xhat(self) -> np.ndarray:
        return self._xhat

    @property
    def surface_p(self) -> np.ndarray:
        return self._sp.copy()

    @property
    def filtered(self) -> np.ndarray:
        return self._filtered.copy()

    @property
    def declared(self) -> np.ndarray:
        return self._declared.astype(bool)

    @property
    def excited(self) -> np.ndarray:
        return self._excited.astype(bool)

    @property
    def dhat(self) -> np.ndarray:
        """The surface filters' deflection estimates [rad] (NaN before the first commands)."""
        return self._raw_dhat.copy()

    @property
    def skipped(self) -> int:
        return self._lib.emmae_skipped(self._buf)

    def excitation(self, t: float) -> np.ndarray:
        """Supervisor's excitation [rad] to add to the commands issued at ``t`` (Sec. VII.A)."""
        self._lib.emmae_excitation(self._buf, t, self._excp)
        return self._exc.copy()

    def run(self, rows) -> np.ndarray:
        """Replay log rows (columns of :data:`emmae.fdi.replay.LOG_COLUMNS`) in one C call.

        Continues from the current state.  Returns the probabilities after
        each row, shape (n, N + 1).  The C library keeps the last
        ``EMMAE_MAX_EVENTS`` (32) events: older ones of one call are counted
        in ``events_lost`` (a step-by-step run collects every event).

        Raises
        ------
        MeasurementError
            Time does not increase in the log.
        """
        rows = np.ascontiguousarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 7 + N:
            raise MeasurementError(f"log rows must have {7 + N} columns, got shape {rows.shape}")
        n = rows.shape[0]
        t, V = np.ascontiguousarray(rows[:, 0]), np.ascontiguousarray(rows[:, 6])
        y, u = np.ascontiguousarray(rows[:, 1:6]), np.ascontiguousarray(rows[:, 7:12])
        out = np.zeros((n, self.n_filters))
        r = self._lib.emmae_run(self._buf, n, *(a.ctypes.data_as(_DP) for a in (t, y, V, u, out)))
        if r < 0:
            raise MeasurementError("time does not increase in the log")
        first = self._lib.emmae_first_fault(self._buf)
        self.first = None if first < 0 else first
        self.frozen = self._lib.emmae_estimate(self._buf, first) if first >= 0 else math.nan
        self._collect_events(self._lib.emmae_event_count(self._buf))
        return out
