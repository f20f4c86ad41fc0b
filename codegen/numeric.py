"""Numeric functions for the consumers (fdi, allocation, sim).

:class:`FunctionSet` hands out the registry's functions either as in-process
CasADi functions (``backend="casadi"``) or from the compiled generated C
(``backend="compiled"``, cached on disk, loaded with ``casadi.external``).
:class:`FastFunction` calls one of them through CasADi's buffer interface on
preallocated numpy arrays, with no per-call conversion.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: concurrent builds of one library both build it (each by atomic rename)
    fcntl = None

import casadi as ca
import numpy as np

from emmae.models import Aircraft, load_aircraft
from emmae.models.errors import ConfigurationError

from .generate import _PRAGMA, CodegenError, compile_shared, find_compiler, generate_c, library_suffix
from .registry import Registry

BACKENDS = ("auto", "compiled", "casadi")

#: Sum of an array without ndarray.sum's Python-level wrapper, for hot-path finiteness
#: checks: finite iff every entry is (an overflowing sum of huge entries counts as non-finite).
fast_sum = np.add.reduce


def cache_dir() -> Path:
    """Where compiled libraries are kept: ``$EMMAE_CACHE_DIR`` or the user cache."""
    env = os.environ.get("EMMAE_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "emmae"


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _intact(so: Path, side: Path) -> bool:
    try:
        return so.exists() and side.exists() and side.read_text().strip() == _file_digest(so)
    except OSError:
        return False


def cached_build(so: Path, build) -> Path:
    """A cached shared library, built by ``build(so)`` when it is missing or damaged.

    The digest of every library built is kept beside it (``<name>.sha256``); a
    library whose bytes no longer match it (cut short, overwritten) is rebuilt
    before anything loads it, since loading a damaged shared object can crash
    the process.  Processes that need the same missing library (campaign or
    test workers) build it once: the build holds an exclusive lock on
    ``<name>.lock`` (where the platform has ``fcntl``), and the others wait for
    it and then find the library intact.
    """
    side = so.with_name(so.name + ".sha256")
    if _intact(so, side):
        return so
    so.parent.mkdir(parents=True, exist_ok=True)
    with open(so.with_name(so.name + ".lock"), "a") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if _intact(so, side):
            return so
        build(so)
        tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
        tmp.write_text(_file_digest(so) + "\n")
        os.replace(tmp, side)
    return so


def compiled_library(registry: Registry, directory: str | Path | None = None) -> Path:
    """Generate, compile (once, keyed by the C source's hash) and return the library path of every
    function of ``registry`` in one library, the C of ``emmae codegen`` (a :class:`FunctionSet`
    compiles the registry's library units instead, each when it is first needed)."""
    directory = Path(directory) if directory is not None else cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        c_path, _ = generate_c(registry, tmp)
        digest = hashlib.sha256(c_path.read_bytes()).hexdigest()[:16]
        so = directory / f"lib{registry.model_name}_{digest}{library_suffix()}"
        cached_build(so, lambda target: compile_shared(c_path, target))
    return so


class FunctionSet:
    """The generated functions of one aircraft, ready to call.

    With the compiled backend the functions come in library units
    (:attr:`Registry.library_units`: the 6-DOF model, each bank kind's
    hypotheses, bank and FDI step, ...), each compiled the first time one of
    its functions is asked for and cached on disk by the hash of its C source.
    A run that flies the EMMAE FDI compiles neither the MMAE bank nor the
    second-fault hypotheses' Jacobians.

    Parameters
    ----------
    aircraft : Aircraft, str, Path or None
        An :class:`Aircraft`, a built-in name or a TOML path (default aircraft if None).
    backend : {"auto", "compiled", "casadi"}
        ``auto`` compiles when a C compiler is present and works (the small
        ``model`` unit is compiled at once to find out), and falls back to the
        CasADi virtual machine (slower, same numbers) with a warning otherwise;
        ``compiled`` raises :class:`CodegenError` instead, at construction or
        when a unit first needed does not compile.
    registry : Registry, optional
        The registry to take the functions from (instead of ``aircraft``'s).
    measurement : {"paper", "vaneless"}
        The filters' measurement set (:class:`Registry`); ignored with ``registry``.
    gusts : bool
        Whether the filters estimate the rotational gusts (:class:`Registry`); ignored with ``registry``.
    rates : bool
        Whether each estimated deflection has a rate state (:class:`Registry`); ignored with ``registry``.
    floats : bool
        Whether each surface has a float filter beside its lock filter (:class:`Registry`); ignored
        with ``registry``.
    """

    def __init__(self, aircraft: Aircraft | str | Path | None = None, backend: str = "auto", registry: Registry | None = None,
                 measurement: str = "paper", gusts: bool = False, rates: bool = False, floats: bool = False):
        if backend not in BACKENDS:
            raise ConfigurationError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if registry is None:
            ac = aircraft if isinstance(aircraft, Aircraft) else load_aircraft(aircraft)
            registry = Registry(ac, measurement=measurement, gusts=gusts, rates=rates, floats=floats)
        self.registry = registry
        self.aircraft = registry.aircraft
        self._cache: dict[str, ca.Function] = {}
        self._libraries: dict[str, Path | None] = {}  # unit -> its compiled library (None: not compiled)
        self._unit_of = {n: u for u, names in registry.library_units.items() for n in names}
        if backend == "auto" and find_compiler() is None:
            warnings.warn("no C compiler found: using CasADi's virtual machine (slower)", RuntimeWarning)
            backend = "casadi"
        self._strict = backend == "compiled"  # a unit that does not compile raises (else: the VM, warned)
        self.backend = "casadi" if backend == "casadi" else "compiled"
        if self.backend == "compiled":
            try:
                self._load_unit("model", probe=True)
            except CodegenError as exc:
                if self._strict:
                    raise
                first = str(exc).splitlines()[0]
                warnings.warn(f"the C compiler failed ({first}): using CasADi's virtual machine (slower)",
                              RuntimeWarning)
                self.backend = "casadi"

    def _load_unit(self, unit: str, probe: bool = False) -> None:
        """Compile (or find in the cache) and load the library of ``unit``; ``probe``: let a
        :class:`CodegenError` through (the constructor's compiler check)."""
        names = self.registry.library_units[unit]
        fns = [self.registry.entries[n].function for n in names]
        try:
            loaded = _compile_functions(f"{self.registry.model_name}_{unit}", fns, None)
        except CodegenError as exc:
            if self._strict or probe:
                raise
            warnings.warn(f"the C compiler failed on {unit} ({str(exc).splitlines()[0]}): its functions run on "
                          "CasADi's virtual machine (slower)", RuntimeWarning)
            self._libraries[unit] = None
            self._cache.update({n: self.registry.entries[n].function for n in names})
            return
        self._libraries[unit] = _LIBRARY_OF[names[0]]
        self._cache.update(loaded)

    def _full(self, name: str) -> str:
        """``name`` with the model prefix."""
        return name if name.startswith(self.registry.model_name + "_") else self.registry.name(name)

    def __getitem__(self, name: str) -> ca.Function:
        full = self._full(name)
        if full not in self._cache:
            if full not in self.registry.entries:
                raise KeyError(f"no generated function {full!r}")
            if self.backend == "casadi":
                self._cache[full] = self.registry.entries[full].function
            else:
                self._load_unit(self._unit_of[full])
        return self._cache[full]

    def library_of(self, name: str) -> Path | None:
        """The compiled library that holds the function ``name`` (full, or without the model prefix),
        compiling its unit if needed; None with the CasADi backend.  The compiled closed loop calls
        its C symbol directly."""
        full = self._full(name)
        self[full]
        return self._libraries.get(self._unit_of[full]) if self.backend != "casadi" else None

    def compiled_units(self) -> list[str]:
        """The library units compiled (or found in the cache) and loaded so far, in the order they were."""
        return [u for u, lib in self._libraries.items() if lib is not None]

    def __contains__(self, name: str) -> bool:
        """Whether the registry generates ``name`` (full, or without the model prefix)."""
        full = self._full(name)
        return full in self.registry.entries

    def fast(self, name: str, bind: dict | None = None) -> "FastFunction":
        """A :class:`FastFunction` around ``self[name]`` (``bind``: arrays for named inputs)."""
        return FastFunction(self[name], bind)


class FastFunction:
    """Zero-copy caller of a CasADi function with dense inputs and outputs.

    ``arg(name)`` and ``res(name)`` are flat float64 arrays (column-major for
    matrices) bound once to the function's buffers: write inputs into them,
    call :meth:`eval`, read the outputs.  ``__call__`` copies its arguments
    into the inputs first and returns the list of outputs.

    Parameters
    ----------
    f : casadi.Function
    bind : dict of str to ndarray, optional
        Arrays to use as the named inputs (shared with other functions or
        with the caller), float64, contiguous and of the input's size.
    """

    def __init__(self, f: ca.Function, bind: dict | None = None):
        self.function = f
        self.name_in = [f.name_in(i) for i in range(f.n_in())]
        self.name_out = [f.name_out(i) for i in range(f.n_out())]
        bind = dict(bind or {})
        unknown = [k for k in bind if k not in self.name_in]
        if unknown:
            raise CodegenError(f"{f.name()}: no input named {', '.join(unknown)}; inputs: {', '.join(self.name_in)}")
        self.args = []
        for i, n in enumerate(self.name_in):
            a = bind.get(n)
            if a is None:
                a = np.zeros(f.nnz_in(i))
            elif a.dtype != np.float64 or not a.flags.c_contiguous or a.size != f.nnz_in(i):
                raise CodegenError(f"{f.name()}: array bound to {n} must be contiguous float64 of size {f.nnz_in(i)}")
            self.args.append(a)
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i in range(f.n_in()):
            if f.sparsity_in(i).nnz() != f.sparsity_in(i).numel():
                raise CodegenError(f"{f.name()}: input {f.name_in(i)} is sparse; FastFunction needs dense I/O")
        for i in range(f.n_out()):
            if f.sparsity_out(i).nnz() != f.sparsity_out(i).numel():
                raise CodegenError(f"{f.name()}: output {f.name_out(i)} is sparse; FastFunction needs dense I/O")
        self._buf, self._eval = f.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self.out):
            self._buf.set_res(i, memoryview(o))

    def arg(self, name: str) -> np.ndarray:
        """The input array called ``name``."""
        try:
            return self.args[self.name_in.index(name)]
        except ValueError:
            raise CodegenError(f"{self.function.name()}: no input {name!r}; inputs: {', '.join(self.name_in)}") from None

    def res(self, name: str) -> np.ndarray:
        """The output array called ``name``."""
        try:
            return self.out[self.name_out.index(name)]
        except ValueError:
            raise CodegenError(f"{self.function.name()}: no output {name!r}; outputs: {', '.join(self.name_out)}") from None

    def eval(self) -> None:
        self._eval()

    def __call__(self, *args):
        for dst, src in zip(self.args, args):
            dst[:] = np.ravel(src, order="F")
        self._eval()
        return self.out


#: The shared library each function compiled by :func:`compile_functions` was loaded from, by name.
_LIBRARY_OF: dict = {}


def library_of(function_name: str) -> Path | None:
    """The compiled library that holds ``function_name`` (a function :func:`compile_functions`
    compiled in this process), or None.  The compiled closed loop calls its symbol directly."""
    return _LIBRARY_OF.get(function_name)


def compile_functions(name: str, functions: list[ca.Function], directory: str | Path | None = None) -> dict:
    """Compile a few stand-alone CasADi functions (cached by their C source) and load them.

    Used for numerics that are not part of an aircraft model (e.g. the
    allocator's KKT certificate).  Returns ``{function name: external function}``;
    without a C compiler, the CasADi functions themselves.
    """
    if find_compiler() is None:
        return {f.name(): f for f in functions}
    try:
        return _compile_functions(name, functions, directory)
    except CodegenError as exc:
        warnings.warn(f"the C compiler failed ({str(exc).splitlines()[0]}): {name} runs on CasADi's virtual machine",
                      RuntimeWarning)
        return {f.name(): f for f in functions}


def _compile_functions(name: str, functions: list[ca.Function], directory) -> dict:
    directory = Path(directory) if directory is not None else cache_dir()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c")
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        c_path = Path(tmp) / f"{name}.c"
        c_path.write_text(_PRAGMA + c_path.read_text())
        digest = hashlib.sha256(c_path.read_bytes()).hexdigest()[:16]
        so = directory / f"lib{name}_{digest}{library_suffix()}"
        cached_build(so, lambda target: compile_shared(c_path, target))
    for f in functions:
        _LIBRARY_OF[f.name()] = so
    return {f.name(): ca.external(f.name(), str(so)) for f in functions}
