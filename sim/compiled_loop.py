"""The compiled closed loop (``SimConfig.engine = "compiled"``): the whole step in C, Python in blocks.

:class:`emmae.sim.simulation.Simulation` sets a run up (trim, wind, sensors, plant, autopilot,
allocator, FDI) and hands it here.  One C call (``templates/emmae_loop.c``) then flies a block of
steps: the Dryden filters, air data, sensors, the FDI step and its excitation, guidance and the
autopilot, the allocation QPs, the servos with their faults, the thrust lag and the 6-DOF, in the
order of the step contract of :mod:`emmae.sim.simulation`.  Every model is the generated function
the Python engine calls (its symbol in the same compiled library), the allocation QPs are solved
by OSQP's embedded code generated for this allocator (the solver code and settings of the Python
engine's OSQP), and Python supplies per block what it keeps: the noise samples from the same
generators, the faults' schedule (:meth:`emmae.sim.plant.Actuators.schedule`), the null-space
injection's offsets, and the exact fallback when a QP gets no KKT certificate.  The two engines
give the same numbers (``tests/test_compiled_loop.py`` compares them).

OSQP's embedded workspaces are global to the compiled library, so a process flies one compiled
run at a time (a lock serialises them); campaign workers are separate processes.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import re
import subprocess
import tempfile
import threading
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from emmae.allocation import AllocationError
from emmae.codegen import FunctionSet
from emmae.codegen.generate import STRICT_CFLAGS, CodegenError, find_compiler, library_suffix
from emmae.codegen.numeric import cache_dir, cached_build, library_of
from emmae.fdi import FdiEvent
from emmae.models import SIXDOF_STATE

from .errors import SimulationError
from .plant import check_airspeed, check_state

#: Steps per C call (the noise and fault inputs of one block are built at once).
BLOCK = 4096
#: Events the C side may hold before the caller drains them.
EVENT_CAPACITY = 256
_DP = ctypes.POINTER(ctypes.c_double)
_LOCK = threading.Lock()
_PREFIX = "emmae_qp_"
#: Optimisation of the loop's own C and OSQP's, with no flag that changes a floating-point result
#: (no -ffast-math) and no fused multiply-add (targets with FMA, aarch64 among them, contract by
#: default; numpy, the Python engine's arithmetic, rounds every product).
_OPT = ("-O3", "-fno-math-errno", "-ffp-contract=off")
_DONE, _EVENTS, _FALLBACK_MAIN, _FALLBACK_TWIN, _STOP_AIRSPEED, _STOP_STATE, _BAD_V, _BAD_ESTIMATE, _INJECTION = range(9)

#: Argument and output names the C step calls each function with, in its order.
_SIGNATURES = {
    "gusts": (("x", "h", "W20", "b", "psi"), ("gusts", "wind_ned", "rates_ned")),
    "airdata": (("s", "wind"), ("air", "v_ned")),
    "specific_force": (("s", "u", "thrust", "wind"), None),
    "fdi_step": (("state", "t", "y", "V", "u_prev", "settings"),
                 ("state_next", "status", "reason", "n_events", "event", "event_role", "event_dhat", "R", "loglik",
                  "S")),
    "fdi_excitation": (("state", "t", "settings"), ("excitation",)),
    "autopilot": (("x", "V_meas", "att", "h", "hdot", "V_ref", "h_ref", "state", "v_shortfall"),
                  ("v", "throttle", "state_next")),
    "prepare": (("v", "prev", "fixed", "value", "Mv", "q0", "c", "D_inv", "lower", "upper", "step"),
                ("q", "l", "u", "lb", "ub")),
    "certificate": (("x0", "y0", "q", "l", "u", "H", "tol", "c", "D", "lb", "ub"), ("x", "ok", "delta")),
    "certificate_guess": (("x0", "y0", "q", "l", "u", "H", "tol", "c", "D", "lb", "ub"), ("x", "ok", "delta")),
    "moment": (("B", "delta"), ("v",)),
    "plant": (("s", "u", "thrust", "wind", "gust", "dt"), ("s_next",)),
    "dryden": (("x", "n", "V", "h", "b", "Ts"), ("x_next",)),
}


class LoopLibrary:
    """The compiled loop of one allocator QP: the C step and OSQP's two embedded workspaces
    (the allocation and its healthy twin), compiled once and cached under the hash of their sources."""

    def __init__(self, allocator):
        self.path = loop_library(allocator)
        self.lib = ctypes.CDLL(str(self.path))
        lib = self.lib
        for name in ("slot", "function", "cfg", "par", "col", "counter"):
            getattr(lib, f"emmae_loop_{name}_names").restype = ctypes.c_char_p
        self.slots = lib.emmae_loop_slot_names().decode().split()
        self.functions = lib.emmae_loop_function_names().decode().split()
        self.cfg = lib.emmae_loop_cfg_names().decode().split()
        self.par = lib.emmae_loop_par_names().decode().split()
        self.cols = lib.emmae_loop_col_names().decode().split()
        self.counters = lib.emmae_loop_counter_names().decode().split()
        lib.emmae_loop_size.restype = ctypes.c_ulong
        lib.emmae_loop_bind.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p]
        lib.emmae_loop_bind_function.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p]
        lib.emmae_loop_run.argtypes = [ctypes.c_void_p]
        lib.emmae_loop_reset_qp.argtypes = [ctypes.c_double, ctypes.c_int]
        self.max_surfaces = lib.emmae_loop_max_surfaces()


_LIBRARIES: dict = {}


def _osqp_sources(allocator, out: Path) -> None:
    """OSQP's embedded code (mode 2: vector and matrix updates, so rho adapts as in the library)
    for ``allocator``'s scaled QP, as two workspaces: ``main`` and ``twin``."""
    import osqp

    P = sp.csc_matrix(np.triu(allocator._Hx))
    A = sp.csc_matrix(np.eye(allocator.n))
    for role in ("main", "twin"):
        solver = osqp.OSQP()
        solver.setup(P, np.zeros(allocator.n), A, -np.ones(allocator.n), np.ones(allocator.n),
                     **allocator.settings.osqp)
        solver.codegen(str(out), parameters="matrices", prefix=f"{_PREFIX}{role}_", extension_name=None,
                       force_rewrite=True)
    for f in out.glob("*.[ch]"):  # OSQP stamps the date into its files: drop it so the hash is stable
        text = f.read_text()
        f.write_text(re.sub(r"This file was autogenerated by OSQP on .*\n", "This file was autogenerated by OSQP.\n",
                            text))
    (out / "emosqp.c").unlink(missing_ok=True)


def loop_library(allocator, directory=None) -> Path:
    """The shared object of the compiled loop for ``allocator``'s QP (built once, cached).

    Raises
    ------
    CodegenError
        No C compiler, or it failed.
    """
    cc = find_compiler()
    if cc is None:
        raise CodegenError("the compiled loop needs a C compiler (set CC or install gcc)")
    directory = Path(directory) if directory is not None else cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        _osqp_sources(allocator, out)
        template = resources.files("emmae.sim").joinpath("templates", "emmae_loop.c").read_text()
        (out / "emmae_loop.c").write_text(template.replace("@PREFIX@", _PREFIX))
        files = sorted(p for p in out.rglob("*") if p.suffix in (".c", ".h"))
        h = hashlib.sha256(" ".join(_OPT).encode())
        for f in files:
            h.update(str(f.relative_to(out)).encode() + b"\0" + f.read_bytes())
        so = directory / f"libemmae_loop_{allocator.n}_{h.hexdigest()[:16]}{library_suffix()}"

        def build(target: Path) -> None:
            inc = [f"-I{out / 'inc' / 'public'}", f"-I{out / 'inc' / 'private'}", f"-I{out}"]
            objs = []
            # emmae's own C strictly, OSQP's as its Makefile builds it
            for src, flags in ([(out / "emmae_loop.c", list(STRICT_CFLAGS))]
                               + [(p, ["-std=c99"]) for p in sorted(out.glob("*.c")) if p.name != "emmae_loop.c"]
                               + [(p, ["-std=c99"]) for p in sorted((out / "src").glob("*.c"))]):
                obj = src.with_suffix(".o")
                cmd = [cc, *flags, *_OPT, "-fPIC", *inc, "-c", str(src), "-o", str(obj)]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    raise CodegenError(f"compilation failed: {' '.join(cmd)}\n{proc.stderr[-4000:]}")
                objs.append(str(obj))
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp_so = target.with_name(f".{target.name}.{os.getpid()}.tmp")
            cmd = [cc, "-shared", "-o", str(tmp_so), *objs, "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise CodegenError(f"linking failed: {' '.join(cmd)}\n{proc.stderr[-4000:]}")
            os.replace(tmp_so, target)

        cached_build(so, build)
    return so


def _library(allocator) -> LoopLibrary:
    """The loaded loop library of ``allocator``'s QP (looked up by the QP's data within a process)."""
    key = (allocator.n, allocator._Hx.tobytes(), repr(sorted(allocator.settings.osqp.items())))
    if key not in _LIBRARIES:
        _LIBRARIES[key] = LoopLibrary(allocator)
    return _LIBRARIES[key]


def _symbol(function, library: Path | None, libs: list) -> int:
    """The address of a compiled CasADi function's C symbol in ``library``."""
    if library is None:
        raise SimulationError(f"engine 'compiled' needs {function.name()} compiled (a C compiler and the "
                              "compiled backend of FunctionSet)")
    lib = ctypes.CDLL(str(library))
    libs.append(lib)
    return ctypes.cast(getattr(lib, function.name()), ctypes.c_void_p).value


def _check_signature(role: str, function) -> None:
    ins, outs = _SIGNATURES[role]
    got_in = tuple(function.name_in(i) for i in range(function.n_in()))
    got_out = tuple(function.name_out(i) for i in range(function.n_out()))
    if got_in != ins or (outs is not None and got_out != outs):
        raise CodegenError(f"the compiled loop calls {function.name()} as {ins} -> {outs}, "
                           f"it is {got_in} -> {got_out}")


def available() -> bool:
    """Whether this machine can build the compiled loop: a C compiler and OSQP's code generation."""
    if find_compiler() is None:
        return False
    try:
        import osqp

        return bool(osqp.OSQP().has_capability("OSQP_CAPABILITY_CODEGEN"))
    except Exception:  # an OSQP without the capability query or the codegen extension
        return False


def loaded(allocator) -> bool:
    """Build (or find) and load the compiled loop of ``allocator``'s QP now; False, with a warning,
    when the compiler fails (engine "auto" then flies the Python loop)."""
    try:
        _library(allocator)
        return True
    except CodegenError as exc:
        warnings.warn(f"the compiled loop could not be built ({str(exc).splitlines()[0]}): flying the Python "
                      "loop", RuntimeWarning)
        return False


def check_supported(cfg, functions: FunctionSet) -> None:
    """:class:`SimulationError` for a configuration the compiled loop does not fly (plant "jsbsim",
    a qpsolvers backend, the CasADi virtual machine)."""
    if cfg.plant != "emmae":
        raise SimulationError(f"engine 'compiled' flies plant 'emmae' only, got {cfg.plant!r}")
    if cfg.solver != "osqp":
        raise SimulationError(f"engine 'compiled' solves the allocation with OSQP only, got solver {cfg.solver!r}")
    if functions.backend != "compiled":
        raise SimulationError("engine 'compiled' needs FunctionSet(backend='compiled') (a C compiler)")
    if not available():
        raise SimulationError("engine 'compiled' needs a C compiler and OSQP's code generation (osqp >= 1.0)")


def run_compiled(sim, parts) -> tuple:
    """Fly the run whose parts :meth:`Simulation.run` built; returns ``(k_last, stopped, reason, degraded)``
    and fills ``parts``' logs and FDI state as the Python loop does."""
    with _LOCK:
        return _run(sim, parts)


def _arr(n) -> np.ndarray:
    return np.zeros(max(int(n), 1))


class _Loop:
    """One ``emmae_loop`` of a loaded library: its buffer, the arrays bound to its slots by name
    (kept alive here) and its functions: ``fns`` {role: (function, library)} plus the allocator's."""

    def __init__(self, lib: LoopLibrary, allocator, fns: dict):
        self.lib = lib
        self._buf = ctypes.create_string_buffer(lib.lib.emmae_loop_size())
        self.L = ctypes.cast(self._buf, ctypes.c_void_p)
        self.slots: dict = {}
        self._libs: list = []
        fns = dict(fns)
        for role, ff in (("prepare", allocator._prep), ("certificate", allocator._cert),
                         ("certificate_guess", allocator._guess), ("moment", allocator._moment)):
            fns[role] = (ff.function, library_of(ff.function.name()))
        sz_w = sz_iw = 1
        for role, (fn, path) in fns.items():
            _check_signature(role, fn)
            lib.lib.emmae_loop_bind_function(self.L, lib.functions.index(role), _symbol(fn, path, self._libs))
            sz_w, sz_iw = max(sz_w, fn.sz_w()), max(sz_iw, fn.sz_iw())
        self.bind("work", np.zeros(sz_w + 1))
        self.bind("iwork", np.zeros(sz_iw + 1))  # 8-byte integers: the same bytes as float64
        self.bind("rate_step", allocator._step)
        self.bind("B", allocator._moment.arg("B"))
        self.bind("H", allocator._cert.arg("H"))
        self.bind("c", allocator._c)
        self.bind("D", allocator._D)
        self.bind("D_inv", allocator._D_inv)
        self.bind("Mv", allocator._prep.arg("Mv"))
        self.bind("q0", allocator._q0)
        self.bind("lower", allocator.lower)  # the position limits of the servos, of the QP and of merging
        self.bind("upper", allocator.upper)
        lib.lib.emmae_loop_reset_qp(float(allocator.settings.osqp.get("rho", 0.1)), allocator.n)

    def bind(self, name: str, array) -> np.ndarray:
        """Bind ``array`` (float64, contiguous: not copied if it is already) to slot ``name``."""
        a = np.ascontiguousarray(array, dtype=np.float64)
        self.slots[name] = a
        self.lib.lib.emmae_loop_bind(self.L, self.lib.slots.index(name), a.ctypes.data)
        return a

    @staticmethod
    def named(names, values: dict) -> np.ndarray:
        """A vector in the C side's order of ``names``, from ``values`` by name (zero elsewhere)."""
        out = np.zeros(len(names))
        for k, v in values.items():
            out[names.index(k)] = v
        return out


def allocate_many(allocator, v, prev, fixed, value) -> tuple:
    """``n`` allocations of ``allocator``'s QP by the compiled step's QP path (OSQP's embedded code
    and the KKT certificate, warm-started from case to case as the persistent Python allocator).

    Parameters
    ----------
    v : array (n, 3); prev, fixed, value : arrays (n, N)
        Virtual controls, previous deflections [rad] (the rate windows), merged-surface flags
        (0/1) and their values [rad].

    Returns
    -------
    (delta, ok, seconds)
        The deflections [rad] (n, N), whether each case was certified (the others need the exact
        fallback) and the wall time of the C call [s].
    """
    import time

    if allocator.solver != "osqp":
        raise SimulationError(f"the compiled QP path is OSQP's, got solver {allocator.solver!r}")
    with _LOCK:
        lib = _library(allocator)
        loop = _Loop(lib, allocator, {})
        loop.bind("cfg", loop.named(lib.cfg, dict(N=allocator.n)))
        loop.bind("par", loop.named(lib.par, dict(certificate_tol=allocator._cert.arg("tol")[0])))
        loop.bind("alloc_prev", np.zeros(allocator.n))
        v, prev, fixed, value = (np.ascontiguousarray(a, dtype=np.float64) for a in (v, prev, fixed, value))
        n = v.shape[0]
        delta, ok = np.zeros((n, allocator.n)), np.zeros(n)
        f = lib.lib.emmae_loop_allocate_many
        f.restype = ctypes.c_long
        f.argtypes = [ctypes.c_void_p, ctypes.c_long] + [_DP] * 6
        t0 = time.perf_counter()
        f(loop.L, n, *(a.ctypes.data_as(_DP) for a in (v, prev, fixed, value, delta, ok)))
        return delta, ok != 0, time.perf_counter() - t0


def _run(sim, P) -> tuple:
    cfg, fs = sim.config, sim.functions
    reg = fs.registry
    plant, wind, sensors, autopilot, allocator, fdi, inject = (P.plant, P.wind, P.sensors, P.autopilot, P.allocator,
                                                                P.fdi, P.inject)
    N = len(reg.surfaces)
    lib = _library(allocator)
    if N > lib.max_surfaces:
        raise SimulationError(f"engine 'compiled' flies at most {lib.max_surfaces} surfaces, got {N}")
    if len(reg.output) != 5:
        raise SimulationError("engine 'compiled' needs a measurement of 5 signals")
    names = {"airdata": "sixdof_airdata", "plant": f"sixdof_{cfg.integrator}"}
    if reg.measurement != "paper":
        names["specific_force"] = "sixdof_specific_force"
    if fdi is not None:
        names["fdi_step"], names["fdi_excitation"] = f"{fdi.kind}_step", f"{fdi.kind}_excitation"
    fns = {role: (fs[name], fs.library_of(name)) for role, name in names.items()}
    if wind.enabled:
        for role, fn in (("gusts", wind._out.function), ("dryden", wind._step.function)):
            fns[role] = (fn, library_of(fn.name()))
    law = autopilot._law.function
    fns["autopilot"] = (law, library_of(law.name()))
    if not (np.array_equal(plant.actuators.lower, allocator.lower) and np.array_equal(plant.actuators.upper,
                                                                                      allocator.upper)):
        raise SimulationError("engine 'compiled' needs the servos' and the allocator's position limits equal")
    loop = _Loop(lib, allocator, fns)
    L, bind, named, slots = loop.L, loop.bind, loop.named, loop.slots
    # ---------------------------------------------------------------- settings
    ac = fs.aircraft
    act = plant.actuators
    Ts = cfg.Ts
    n = P.n
    guidance = autopilot.guidance
    wps = [] if guidance is None else [(w.north, w.east, w.altitude, w.speed) for w in guidance.waypoints]
    has_fdi = fdi is not None
    cfgv = bind("cfg", named(lib.cfg, dict(
        N=N, k0=0, k1=0, n_steps=n, has_fdi=has_fdi, turbulence=wind.enabled, rotational=wind.rotational,
        vaneless=reg.measurement != "paper", estimate=cfg.control_source == "estimate",
        reconfigure=cfg.reconfigure, healthy=allocator.settings.failed_command == "healthy",
        has_faults=bool(act.faults.faults), substeps=plant.substeps, n_waypoints=len(wps),
        laps=0 if guidance is None else guidance.laps, fdi_nstate=0 if fdi is None else len(fdi.layout),
        n_filters=0 if fdi is None else fdi.n_filters, event_capacity=EVENT_CAPACITY, prefer=inject is not None,
        pause=inject is not None and inject.settings.pause,
        inject_healthy=inject is not None and inject.settings.healthy)))
    ss = sensors.settings
    bind("par", named(lib.par, dict(
        Ts=Ts, W20=wind.w20, span=wind.span, V_min=plant.V_min, theta_max=plant.theta_max, bias_V=ss.bias_V,
        sigma_V=ss.sigma_V, sigma_attitude=ss.sigma_attitude, sigma_position=ss.sigma_position,
        sigma_climb=ss.sigma_climb, thrust_max=ac.thrust_max, thrust_factor=1.0 - math.exp(-Ts / ac.thrust_tau),
        V_ref=autopilot.V_ref, h_ref=autopilot.h_ref, psi_ref=autopilot.psi_ref,
        radius=0.0 if guidance is None else guidance.radius,
        certificate_tol=allocator._cert.arg("tol")[0], rho=allocator.settings.osqp.get("rho", 0.1))))
    bind("lag", 1.0 - np.exp(-Ts / act.tau))
    bind("max_step", act.rate * Ts)
    bind("bias_y", sensors.bias_y)
    bind("sigma_y", sensors.sigma_y)
    bind("steady", wind.steady)
    bind("waypoints", np.array(wps, dtype=float).ravel() if wps else _arr(1))
    bind("fdi_settings", fdi._settings_vector if has_fdi else _arr(1))
    hist = P.hist
    lay = hist.layout
    cols = {"ncol": len(lay), "t": lay.index("t"), "state": lay.index(SIXDOF_STATE.names[0]), "air": lay.index("V"),
            "y": hist.y.start, "y_V": lay.index("y_V"), "cmd": hist.group("cmd").start,
            "true": hist.group("true").start, "exc": hist.group("exc").start, "v": lay.index("v_CL"),
            "throttle": lay.index("throttle"), "thrust": lay.index("thrust"), "wind": lay.index("wind_n"),
            "ref": lay.index("V_ref"), "gust": lay.index("gust_rate_n")}
    if has_fdi:
        fl = fdi.layout
        cols.update({f"fdi_{b}": fl.slice(b if b != "sp" else "sp").start for b in
                     ("p", "sp", "filtered", "declared", "excited", "estimate", "xhat", "first", "skipped")})
    for name, (a, b) in (("state_position", ("pn", "pd")), ("state_euler", ("phi", "psi")), ("state_rates", ("p", "r"))):
        block = SIXDOF_STATE.range(a, b)
        if block.stop - block.start != 3:
            raise CodegenError(f"the compiled loop needs {a} .. {b} next to each other in the 6-DOF state")
        cols[name] = block.start
    bind("cols", named(lib.cols, cols))
    # ---------------------------------------------------------------- state
    state = bind("s", plant.state)
    bind("servo", act.servo)
    bind("position", act.position)
    bind("thrust", [plant.thrust])
    bind("locked", np.zeros(N))
    bind("locked_flag", np.zeros(N))
    bind("faulty", np.zeros(N))
    bind("wind_x", wind._x if wind.enabled else _arr(8))
    bind("ap_state", autopilot.state)
    F = bind("fdi_state", fdi._state if has_fdi else _arr(1))
    bind("u_prev", P.u_prev.copy())
    bind("alloc_prev", P.u_prev.copy())
    bind("shortfall", np.zeros(3))
    counters = bind("counters", named(lib.counters, dict(
        wp_index=0 if guidance is None else guidance.index, wp_lap=0 if guidance is None else guidance.lap)))
    counts = bind("reason_counts", np.zeros(9))
    for name in ("ev_t", "ev_surface", "ev_kind", "ev_role", "ev_dhat"):
        bind(name, np.zeros(EVENT_CAPACITY))
    cand = bind("s_candidate", np.zeros(12))
    stop_value = bind("stop_value", np.zeros(1))
    qp_v, qp_lb, qp_ub = bind("qp_v", np.zeros(3)), bind("qp_lb", np.zeros(N)), bind("qp_ub", np.zeros(N))
    qp_delta, pending = bind("qp_delta", np.zeros(N)), bind("qp_pending", np.zeros(1))
    still = bind("inj_still", np.zeros(N))
    if has_fdi:
        step_fn = fns["fdi_step"][0]
        for name, out in (("fdi_next", "state_next"), ("fdi_R", "R"), ("fdi_loglik", "loglik"), ("fdi_S", "S")):
            bind(name, np.zeros(step_fn.nnz_out(step_fn.index_out(out))))
    else:
        for name in ("fdi_next", "fdi_R", "fdi_loglik", "fdi_S"):
            bind(name, _arr(1))
    ix = {name: lib.cfg.index(name) for name in ("k0", "k1")}
    K_K, K_STOP = lib.counters.index("k"), lib.counters.index("stop_k")
    K_EV, K_DEG = lib.counters.index("n_events"), lib.counters.index("degraded")
    names = reg.surfaces.names
    events = []

    def drain() -> None:
        for e in range(int(counters[K_EV])):
            events.append(FdiEvent(float(slots["ev_t"][e]), names[int(slots["ev_surface"][e])],
                                   "declared" if slots["ev_kind"][e] else "removed",
                                   "first" if slots["ev_role"][e] else "second", float(slots["ev_dhat"][e])))
        counters[K_EV] = 0.0

    stopped = reason = None
    k_last = n - 1
    k0 = 0
    bar = None
    if cfg.progress and n > 500:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="step", desc="simulating", leave=False)
    m = len(reg.output)
    while k0 < n:
        k1 = min(n, k0 + BLOCK)
        K = k1 - k0
        cfgv[ix["k0"]], cfgv[ix["k1"]] = k0, k1
        bind("n_sens", sensors._rng.standard_normal((K, m + 1)))
        bind("n_nav", sensors._nav.standard_normal((K, 7)))
        bind("n_wind", wind._rng.standard_normal((K, 8)) if wind.enabled else _arr(1))
        t_end = np.arange(k0, k1) * Ts + Ts
        code, fa, fb = act.schedule(t_end, Ts)
        bind("fault_code", code)
        bind("fault_a", fa)
        bind("fault_b", fb)
        if inject is not None:
            offs = np.array([inject.offset(k * Ts, still) for k in range(k0, k1)])
            bind("q0_step", allocator._q0 + allocator._q_pref * offs)
            bind("pref_step", allocator.delta_pref + offs)
        else:
            bind("q0_step", _arr(1))
            bind("pref_step", _arr(1))
        bind("data", P.data[k0:k1])
        if has_fdi:
            for name, arr in P.fdi_logs.items():
                lib.lib.emmae_loop_bind(L, lib.slots.index(name), arr[k0:k1].ctypes.data)
        else:
            for name in ("log_p", "log_sp", "log_f", "log_dec", "log_dhat", "log_xhat", "log_first"):
                bind(name, _arr(1))
        while True:
            rc = lib.lib.emmae_loop_run(L)
            if rc == _DONE:
                break
            k = int(counters[K_STOP]) if rc >= _STOP_AIRSPEED else int(counters[K_K])
            if rc == _EVENTS:
                drain()
            elif rc == _INJECTION:
                still[:] = F[fl.slice("declared")] != 0
                offs = np.array([inject.offset(j * Ts, still) for j in range(k, k1)])
                slots["q0_step"][k - k0:] = allocator._q0 + allocator._q_pref * offs
                slots["pref_step"][k - k0:] = allocator.delta_pref + offs
            elif rc in (_FALLBACK_MAIN, _FALLBACK_TWIN):
                if inject is None or (has_fdi and inject.paused(F[fl.slice("excited")], F[fl.slice("declared")])):
                    pref = allocator.delta_pref
                else:
                    pref = slots["pref_step"][k - k0]
                delta = allocator._solve_exact(qp_v.copy(), qp_lb.copy(), qp_ub.copy(), pref)
                qp_delta[:] = np.minimum(np.maximum(delta, qp_lb), qp_ub)
                pending[0] = 1.0 if rc == _FALLBACK_MAIN else 2.0
            elif rc in (_STOP_AIRSPEED, _STOP_STATE):
                # the C step stops where the Python checks would; they word the reason
                try:
                    if rc == _STOP_AIRSPEED:
                        check_airspeed(float(stop_value[0]), k * Ts, plant.V_min)
                    else:
                        check_state(cand, k * Ts + Ts, plant.theta_max)
                except SimulationError as exc:
                    stopped, reason = str(exc), exc.reason
                else:
                    raise SimulationError(f"the compiled loop stopped at t = {k * Ts:g} s where the Python "
                                          "engine's checks would fly on: the two engines disagree")
                k_last = k - 1 if rc == _STOP_AIRSPEED else k
                break
            elif rc == _BAD_V:
                raise AllocationError(f"virtual control is not finite: {qp_v.copy()}")
            else:
                i = int(stop_value[0])
                raise AllocationError(f"estimated deflection of {allocator.names[i]} is not a finite number: "
                                      f"{F[fdi.layout.slice('estimate')][i]!r}")
        if bar is not None:
            bar.update(k1 - k0)
        if stopped is not None:
            break
        k0 = k1
    if bar is not None:
        bar.close()
    drain()
    plant.state = state.copy()
    if has_fdi:
        fdi._state[:] = F
        fdi.events = events
        fdi._counts = counts.astype(np.int64)
    return k_last, stopped, reason, int(counters[K_DEG])
