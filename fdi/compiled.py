"""The EMMAE FDI on the compiled C library (``emmae codegen --library``).

:class:`CompiledFdi` has the interface of :class:`emmae.fdi.EmmaeFdi` and the
same step contract: both are bindings of the same generated step
(``<model>_<kind>_step``), here called through the C library, one C call a
step, with the outputs as numpy views into the C state.  The closed-loop
simulation uses it with ``SimConfig.fdi_engine = "c"``.
"""
from __future__ import annotations

import ctypes

import numpy as np

from emmae.codegen import FunctionSet
from emmae.codegen.fdi_settings import get_path, schema
from emmae.codegen.library import compiled_fdi_library, library_id

from .errors import FdiError, FdiSettingsError, MeasurementError
from .settings import FdiSettings
from .system import FdiBinding, FdiEvent

_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


class CSettings(ctypes.Structure):
    """``emmae_settings`` of ``emmae_fdi.h``, field for field (both from the settings schema)."""

    _fields_ = [(f.c_name, (ctypes.c_int if f.kind == "bool" else ctypes.c_double) * f.size if f.size > 1
                 else (ctypes.c_int if f.kind == "bool" else ctypes.c_double)) for f in schema()]


def c_settings(settings: FdiSettings) -> CSettings:
    """The C struct of ``settings``."""
    s = CSettings()
    for f in schema():
        v = get_path(settings, f.path)
        if f.size > 1:
            getattr(s, f.c_name)[:] = [float(x) for x in v]
        else:
            setattr(s, f.c_name, int(v) if f.kind == "bool" else float(v))
    return s


def _bind(lib) -> None:
    vp = ctypes.c_void_p
    sigs = {
        "emmae_size": (ctypes.c_ulong, []),
        "emmae_id": (ctypes.c_char_p, []),
        "emmae_init": (ctypes.c_int, [vp, ctypes.POINTER(CSettings)]),
        "emmae_step": (ctypes.c_int, [vp, ctypes.c_double, _DP, ctypes.c_double, _DP]),
        "emmae_excitation": (None, [vp, ctypes.c_double, _DP]),
        "emmae_event_count": (ctypes.c_long, [vp]),
        "emmae_event": (ctypes.c_int, [vp, ctypes.c_long, _DP, _IP, _IP, _IP, _DP]),
        "emmae_run": (ctypes.c_long, [vp, ctypes.c_long, _DP, _DP, _DP, _DP, _DP]),
        "emmae_run_table": (ctypes.c_long, [vp, ctypes.c_long, _DP, _DP, ctypes.POINTER(ctypes.c_long)]),
        "emmae_format_rows": (ctypes.c_long, [_DP, ctypes.c_long, ctypes.c_int, ctypes.c_char_p, ctypes.c_long]),
        "emmae_state": (_DP, [vp]),
        "emmae_step_output": (_DP, [vp, ctypes.c_int]),
        "emmae_reason_counts": (ctypes.POINTER(ctypes.c_long), [vp]),
    }
    for name, (res, args) in sigs.items():
        try:
            fn = getattr(lib, name)
        except AttributeError:
            raise FdiError(f"{lib._name} is not an emmae FDI library of this version (emmae codegen --library "
                           f"generates one): no {name}") from None
        fn.restype, fn.argtypes = res, args


def open_library(path, registry, kind: str):
    """The C library at ``path``, bound, once it has said it was generated for ``registry``'s
    ``kind`` bank in double precision (``emmae_id``, :func:`emmae.codegen.library.library_id`):
    another aircraft's, bank kind's or build's state layout would be written past.

    Raises
    ------
    FdiError
        The file cannot be loaded, is not an emmae FDI library, or was generated for another FDI.
    """
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        raise FdiError(f"cannot load the FDI library {path}: {e}") from None
    _bind(lib)
    want = f"{library_id(registry, kind)} real=double"
    have = lib.emmae_id().decode(errors="replace")
    if have != want:
        raise FdiError(f"the FDI library {path} was generated for '{have}', not for '{want}' "
                       f"(compiled_fdi_library(registry, kind={kind!r}) builds the matching one)")
    return lib


class CompiledFdi(FdiBinding):
    """EMMAE FDI on the compiled C library, with the interface of :class:`EmmaeFdi`.

    Parameters
    ----------
    functions : FunctionSet
        Generated functions of the aircraft (its registry generates the library).
    settings : FdiSettings
    kind : {"emmae", "mmae"}
    library : path, optional
        A shared object built by :func:`emmae.codegen.library.compile_library`
        for this ``kind``; by default the library of ``functions``' aircraft,
        compiled once and cached (:func:`emmae.codegen.library.compiled_fdi_library`).

    Attributes
    ----------
    As :class:`EmmaeFdi`, plus ``events_lost`` (events of one :meth:`run`
    call older than the C library's ring of 32).

    Raises
    ------
    FdiSettingsError
        Settings out of range (checked in Python, then by ``emmae_init``).
    FdiError
        A ``library`` that cannot be loaded or was generated for another aircraft, bank kind or
        precision (:func:`open_library`).
    """

    def __init__(self, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae",
                 library=None):
        self._setup(functions, settings, kind)
        self.library = library if library is not None else compiled_fdi_library(functions.registry, kind=kind)
        lib = self._lib = open_library(self.library, functions.registry, kind)
        self._buf = ctypes.create_string_buffer(lib.emmae_size())
        self._settings_c = c_settings(self.settings)
        buf = self._buf
        self._y, self._u, self._exc = np.zeros(len(self.measurement)), np.zeros(len(self.surfaces)), np.zeros(len(self.surfaces))
        self._yp, self._up, self._excp = (a.ctypes.data_as(_DP) for a in (self._y, self._u, self._exc))
        self._state = np.ctypeslib.as_array(lib.emmae_state(buf), (len(self.layout),))
        step = functions[f"{kind}_step"]
        self._out = {}
        for k in range(step.n_out()):
            self._out[step.name_out(k)] = np.ctypeslib.as_array(lib.emmae_step_output(buf, k), (step.nnz_out(k),))
        self._status, self._n_events = self._out["status"], self._out["n_events"]
        self._counts = np.ctypeslib.as_array(lib.emmae_reason_counts(buf), (9,))
        self._step = lib.emmae_step
        self._text = None
        self._bind_views()
        self.reset()

    def _initial_state(self) -> None:
        if self._lib.emmae_init(self._buf, ctypes.byref(self._settings_c)) != 0:
            raise FdiSettingsError("emmae_init rejected the settings")
        self.events_lost = 0

    def _count_reason(self) -> None:
        pass  # emmae_step counts (emmae_run's samples too)

    def _reason_counts(self) -> np.ndarray:
        return self._counts

    def _call(self, t, y, V, u) -> None:
        self._y[:] = y
        self._u[:] = u
        self._step(self._buf, t, self._yp, V, self._up)

    def excitation(self, t: float) -> np.ndarray:
        """Supervisor's excitation [rad] to add to the commands issued at ``t`` (Sec. VII.A)."""
        self._lib.emmae_excitation(self._buf, t, self._excp)
        return self._exc.copy()

    def run(self, rows) -> np.ndarray:
        """Replay log rows (columns of :data:`emmae.fdi.replay.LOG_COLUMNS`) in one C call.

        Continues from the current state; rows whose time does not increase
        are skipped and counted, like rows with a non-finite value.  Returns
        the probabilities after each row, shape (n, n_filters).  The C
        library keeps the last ``EMMAE_MAX_EVENTS`` (32) events: older ones
        of one call are counted in ``events_lost`` (a step-by-step run
        collects every event).
        """
        rows = np.ascontiguousarray(rows, dtype=float)
        row = self.row
        if rows.ndim != 2 or rows.shape[1] != len(row):
            raise MeasurementError(f"log rows must have {len(row)} columns, got shape {rows.shape}")
        n = rows.shape[0]
        t, V = np.ascontiguousarray(rows[:, row.t]), np.ascontiguousarray(rows[:, row.V])
        y, u = np.ascontiguousarray(rows[:, row.y]), np.ascontiguousarray(rows[:, row.u])
        out = np.zeros((n, self.n_filters))
        n0 = self._lib.emmae_event_count(self._buf)
        self._lib.emmae_run(self._buf, n, *(a.ctypes.data_as(_DP) for a in (t, y, V, u, out)))
        kept = self.ring_events(n0)
        self.events_lost += self._lib.emmae_event_count(self._buf) - n0 - len(kept)
        self.events += kept
        return out

    def run_table(self, rows) -> np.ndarray:
        """Replay log rows like :meth:`run`, returning the ``fdi.csv`` rows of the processed samples.

        Columns of :func:`emmae.fdi.replay.fdi_columns`, one row per processed
        sample; the C library writes them (``emmae_run_table``).  Every event
        is collected: each C call stops before its events could overflow the
        ring of 32, and the next continues from there.
        """
        rows = np.ascontiguousarray(rows, dtype=float)
        row = self.row
        if rows.ndim != 2 or rows.shape[1] != len(row):
            raise MeasurementError(f"log rows must have {len(row)} columns, got shape {rows.shape}")
        n = rows.shape[0]
        table = np.empty((n, len(row.fdi_columns(self.names))))
        read, start, done = ctypes.c_long(), 0, 0
        while start < n:
            n0 = self._lib.emmae_event_count(self._buf)
            done += self._lib.emmae_run_table(self._buf, n - start, rows[start:].ctypes.data_as(_DP),
                                              table[done:].ctypes.data_as(_DP), ctypes.byref(read))
            self.events += self.ring_events(n0)
            start += read.value
        return table[:done]

    def format_rows(self, table) -> memoryview:
        """``table``'s rows as ``fdi.csv`` lines (``%.12g``, NaN as nan, CR LF), formatted by the C library.

        A view of ASCII text, valid until the next call.
        """
        table = np.ascontiguousarray(table, dtype=float)
        n, ncol = table.shape
        size = n * (20 * ncol + 2) + 1  # EMMAE_CSV_CHARS(ncol) per row and the NUL
        if self._text is None or len(self._text) < size:
            self._text = ctypes.create_string_buffer(size)
        length = self._lib.emmae_format_rows(table.ctypes.data_as(_DP), n, ncol, self._text, size)
        if length < 0:
            raise FdiError(f"emmae_format_rows: {n} rows of {ncol} values do not fit {size} chars")
        return memoryview(self._text)[:length]

    def ring_events(self, start: int = 0) -> list:
        """The events the C library's ring still holds (its last 32), from event number ``start`` on."""
        tt, d = ctypes.c_double(), ctypes.c_double()
        surface, kind, role = ctypes.c_int(), ctypes.c_int(), ctypes.c_int()
        refs = [ctypes.byref(v) for v in (tt, surface, kind, role, d)]
        out = []
        for k in range(start, self._lib.emmae_event_count(self._buf)):
            if self._lib.emmae_event(self._buf, k, *refs):
                out.append(FdiEvent(tt.value, self.surfaces.names[surface.value], "declared" if kind.value else "removed",
                                    "first" if role.value else "second", d.value))
        return out



