"""The closed-loop simulation.

Step contract at t_k = k Ts (one time convention: a sample at t holds the state
at t and the surfaces acting on it at t):

1. wind and rotational gusts at t_k (Dryden filters at the altitude of t_k); air data and
   the noiseless filter state x(t_k) of the plant;
2. sensors: y_k, V_k (Sec. VI.A noise) and the navigation solution;
3. FDI: ``fdi.step(t_k, y_k, V_k, u_{k-1})`` -> estimate, probabilities, declarations;
4. autopilot on the estimate (or the raw measurement) -> v_k, throttle;
5. reconfiguration: declared faults merge their limits in the allocator (Sec. XI);
   a removed fault's surface is free again in the same step;
6. allocator -> surface commands (a declared surface is commanded what it would get
   were it healthy, ``AllocatorSettings.failed_command``); plus the supervisor's
   excitation = u_k; the allocator's shortfall B delta - v feeds the autopilot's
   anti-windup in the next step;
7. log row k; plant (servos, faults, thrust lag, 6-DOF) advances to t_{k+1} with u_k and the
   gusts of t_k held; the Dryden filters advance with the airspeed and altitude of t_k.
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from emmae.allocation import AllocatorSettings, ControlAllocator, InjectionSettings, NullSpaceInjection
from emmae.codegen import FunctionSet
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings
from emmae.codegen.fdi_settings import FdiSettingsError, check_structure
from emmae.codegen.tables import RowLayout, row_layout
from emmae.models import AIRDATA, MEASUREMENT, SIXDOF_STATE, SURFACES, VIRTUAL_CONTROL, Layout, trim_straight_level

from .autopilot import Autopilot, AutopilotGains, Guidance
from .errors import SimulationError
from .faults import FaultSchedule
from .plant import Plant
from .sensors import Sensors, SensorSettings
from .wind import W20, WindModel, w20_of

FDI_ENGINES = ("auto", "c", "python")
#: Engines of the closed loop: this module's Python loop (the reference) and one compiled C step
#: (:mod:`emmae.sim.compiled_loop`), the same numbers; "auto" flies the compiled one where it can
#: (:func:`engine_of`).
ENGINES = ("auto", "python", "compiled")
#: Truth plants: emmae's own 6-DOF (generated code) and JSBSim (sim/jsbsim_plant.py).
PLANTS = ("emmae", "jsbsim")
#: Turbulence models: emmae's Dryden in NED (sim/wind.py, given to either plant) or JSBSim's own.
TURBULENCE_MODELS = ("emmae", "jsbsim")


@dataclass
class SimConfig:
    """Everything a closed-loop run needs (defaults: 60 s straight-level at 30 m/s, no wind, no FDI).

    duration [s]; Ts [s]; integrator "rk4" or "euler"; substeps; V0 [m/s];
    altitude [m]; heading [rad]; seed; turbulence ("none", "light", "moderate",
    "severe" or W20 [m/s], :mod:`emmae.sim.wind`); rotational_gusts (p_g, q_g,
    r_g of the turbulence act on the rate damping); steady_wind NED [m/s];
    faults; fdi (FdiSettings, None for no FDI);
    fdi_kind ("emmae" or "mmae"); fdi_engine ("auto" or "python":
    :class:`EmmaeFdi`; "c": :class:`CompiledFdi` on the C library; both give
    the same numbers); reconfigure (merge limits of declared faults);
    control_source ("estimate": the FDI's weighted estimate, or "measurement");
    guidance (Guidance or None); allocator settings; solver; injection
    (InjectionSettings: null-space excitation through the allocator, None for
    none); sensors; gains; plant ("emmae": the generated 6-DOF of
    :class:`Plant`; "jsbsim": :class:`~emmae.sim.jsbsim_plant.JsbsimPlant`);
    jsbsim_frames (JSBSim frames per period Ts: its dt is Ts / jsbsim_frames);
    turbulence_model ("emmae": the Dryden gusts of :mod:`emmae.sim.wind`, given
    to either plant as wind; "jsbsim": JSBSim's own MIL-F-8785C turbulence of
    the same intensity, with rotational gusts, on plant "jsbsim" only);
    engine ("python": the loop of :meth:`Simulation.run`, the reference;
    "compiled": the whole step in C, :mod:`emmae.sim.compiled_loop`, the same
    numbers, plant "emmae" and solver "osqp" only; "auto": :func:`engine_of`).
    """

    duration: float = 60.0
    Ts: float = 0.01
    integrator: str = "rk4"
    substeps: int = 1
    V0: float = 30.0
    altitude: float = 100.0
    heading: float = 0.0
    seed: int = 0
    turbulence: str | float = "none"
    rotational_gusts: bool = True
    steady_wind: tuple = (0.0, 0.0, 0.0)
    faults: FaultSchedule = field(default_factory=FaultSchedule)
    fdi: FdiSettings | None = None
    fdi_kind: str = "emmae"
    fdi_engine: str = "auto"
    reconfigure: bool = True
    control_source: str = "estimate"
    guidance: Guidance | None = None
    allocator: AllocatorSettings | None = None
    solver: str = "osqp"
    injection: InjectionSettings | None = None
    sensors: SensorSettings = field(default_factory=SensorSettings)
    gains: AutopilotGains = field(default_factory=AutopilotGains)
    progress: bool = False
    plant: str = "emmae"
    jsbsim_frames: int = 10
    turbulence_model: str = "emmae"
    engine: str = "auto"

    def validate(self) -> None:
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise SimulationError(f"duration must be positive, got {self.duration}")
        if not self.Ts > 0:
            raise SimulationError(f"Ts must be positive, got {self.Ts}")
        if self.control_source not in ("estimate", "measurement"):
            raise SimulationError(f"control_source must be 'estimate' or 'measurement', got {self.control_source!r}")
        if self.fdi_engine not in FDI_ENGINES:
            raise SimulationError(f"fdi_engine must be one of {FDI_ENGINES}, got {self.fdi_engine!r}")
        if self.engine not in ENGINES:
            raise SimulationError(f"engine must be one of {ENGINES}, got {self.engine!r}")
        if self.engine == "compiled" and (self.plant != "emmae" or self.solver != "osqp"):
            raise SimulationError(f"engine 'compiled' flies plant 'emmae' with solver 'osqp', got plant "
                                  f"{self.plant!r} and solver {self.solver!r}")
        if self.plant not in PLANTS:
            raise SimulationError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        if self.turbulence_model not in TURBULENCE_MODELS:
            raise SimulationError(f"turbulence_model must be one of {TURBULENCE_MODELS}, got {self.turbulence_model!r}")
        if self.turbulence_model == "jsbsim" and self.plant != "jsbsim":
            raise SimulationError("turbulence_model 'jsbsim' needs plant 'jsbsim'")
        if self.turbulence_model == "jsbsim" and not (isinstance(self.turbulence, str) and self.turbulence in W20):
            raise SimulationError(f"turbulence_model 'jsbsim' takes the intensity by name ({', '.join(W20)}), "
                                  f"got {self.turbulence!r}")
        if not (isinstance(self.altitude, (int, float)) and math.isfinite(self.altitude) and self.altitude > 0):
            raise SimulationError(f"altitude must be above the ground (> 0 m), got {self.altitude!r}")
        if not (finite_number(self.V0) and self.V0 > 0):
            raise SimulationError(f"V0 must be a positive airspeed [m/s], got {self.V0!r}")
        if not finite_number(self.heading):
            raise SimulationError(f"heading must be a finite angle [rad], got {self.heading!r}")
        if not finite_vector(self.steady_wind, 3):
            raise SimulationError(f"steady_wind must be three finite numbers [m/s] (north, east, down), "
                                  f"got {self.steady_wind!r}")
        self._validate_sensors()
        if self.guidance is not None:
            low = [wp.altitude for wp in self.guidance.waypoints if not wp.altitude > 0]
            if low:
                raise SimulationError(f"waypoint altitude must be above the ground (> 0 m), got {low[0]!r}")
            for n, wp in enumerate(self.guidance.waypoints):
                if not (all(finite_number(v) for v in (wp.north, wp.east, wp.altitude, wp.speed)) and wp.speed > 0):
                    raise SimulationError(f"waypoint {n} must have a finite position and a positive airspeed, got {wp!r}")
        if isinstance(self.jsbsim_frames, bool) or not isinstance(self.jsbsim_frames, (int, np.integer)) \
                or self.jsbsim_frames < 1:
            raise SimulationError(f"jsbsim_frames must be a whole number >= 1, got {self.jsbsim_frames!r}")
        if self.fdi is not None and abs(self.fdi.Ts - self.Ts) > 1e-12:
            raise SimulationError(f"FDI period {self.fdi.Ts} differs from the simulation period {self.Ts}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise SimulationError(f"seed must be a whole number >= 0, got {self.seed!r}")
        w20_of(self.turbulence)
        if self.injection is not None:
            self.injection.validate()
        need = self.log_bytes()
        if need > MAX_LOG_BYTES:
            raise SimulationError(f"a {self.duration:g} s run at Ts = {self.Ts:g} s would log {need / 2**30:.1f} GiB "
                                  f"(limit {MAX_LOG_BYTES / 2**30:.0f} GiB): shorten the duration or raise Ts")

    def _validate_sensors(self) -> None:
        s = self.sensors
        if not isinstance(s, SensorSettings):
            raise SimulationError(f"sensors must be SensorSettings, got {s!r}")
        for name in (f.name for f in dataclasses.fields(s) if f.name.startswith("sigma_")):
            v = getattr(s, name)
            if not (finite_number(v) and v >= 0):
                raise SimulationError(f"sensors.{name} must be a finite standard deviation >= 0, got {v!r}")
        if not finite_number(s.bias_V):
            raise SimulationError(f"sensors.bias_V must be finite [m/s], got {s.bias_V!r}")
        if not finite_vector(s.bias_y, len(MEASUREMENT)):
            raise SimulationError(f"sensors.bias_y must be {len(MEASUREMENT)} finite numbers, one per measured "
                                  f"signal, got {s.bias_y!r}")

    def log_bytes(self, n_surfaces: int = len(SURFACES)) -> int:
        """Memory the run's time history and FDI logs take [bytes] with ``n_surfaces`` surfaces,
        checked before allocating them."""
        steps = int(round(self.duration / self.Ts)) + 1
        per_step = len(_HEAD_COLUMNS) + len(MEASUREMENT) + 1 + 3 * n_surfaces + len(_TAIL_COLUMNS)
        if self.fdi is not None:  # probabilities (up to 1 + 3 N filters), filtered, surface, declared, dhat, xhat, first
            per_step += (1 + 3 * n_surfaces) + (n_surfaces + 1) + 3 * n_surfaces + len(MEASUREMENT) + 1
        return steps * per_step * 8


def finite_number(x) -> bool:
    """A real number (not a bool) that is finite."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)


def finite_vector(v, n: int) -> bool:
    try:
        return len(v) == n and all(finite_number(x) for x in v)
    except TypeError:
        return False


#: Largest time history a run may allocate [bytes] (a typo in a duration must not exhaust memory).
MAX_LOG_BYTES = 4 * 2**30

_HEAD_COLUMNS = (
    [("t", "s")]
    + [(n, u) for n, u in zip(SIXDOF_STATE.names, SIXDOF_STATE.units)]
    + [("V", "m/s"), ("alpha", "rad"), ("beta", "rad")]
)
_TAIL_COLUMNS = (
    [("v_CL", "-"), ("v_CM", "-"), ("v_CN", "-"), ("throttle", "-"), ("thrust", "N")]
    + [("wind_n", "m/s"), ("wind_e", "m/s"), ("wind_d", "m/s")]
    + [("V_ref", "m/s"), ("h_ref", "m"), ("psi_ref", "rad")]
    + [("gust_rate_n", "rad/s"), ("gust_rate_e", "rad/s"), ("gust_rate_d", "rad/s")]
)


@dataclass(frozen=True)
class TimeHistory:
    """The columns of a run's time history for one surface set and measurement set, with units.

    Attributes
    ----------
    surfaces, measurement : Layout
    columns : list of (name, unit)
        t, the 6-DOF state, air data, the measurement ``y_*`` and ``y_V``, the commands
        ``cmd_<surface>``, the true deflections ``true_<surface>``, the excitation
        ``exc_<surface>``, the virtual control, throttle and thrust, the wind, the
        autopilot's references and the gust rates.
    index : dict
        Column name -> position.
    layout : Layout
        The row as a layout (slices of its groups: ``state``, ``air``, ``y``,
        ``cmd``, ``true``, ``exc``, ``v``, ``wind``, ``gust``, ``ref``).
    """

    surfaces: Layout
    measurement: Layout = MEASUREMENT

    @cached_property
    def columns(self) -> list:
        sf = self.surfaces
        y = [(f"y_{n}", u) for n, u in zip(self.measurement.names, self.measurement.units)] + [("y_V", "m/s")]
        return (_HEAD_COLUMNS + y + [(f"cmd_{s}", "rad") for s in sf] + [(f"true_{s}", "rad") for s in sf]
                + [(f"exc_{s}", "rad") for s in sf] + _TAIL_COLUMNS)

    @cached_property
    def index(self) -> dict:
        return {n: i for i, (n, _) in enumerate(self.columns)}

    @cached_property
    def layout(self) -> Layout:
        return Layout("log", tuple(n for n, _ in self.columns), tuple(u for _, u in self.columns))

    def group(self, prefix: str) -> slice:
        """The slice of ``cmd_*``, ``true_*`` or ``exc_*``."""
        names = self.surfaces.names
        return self.layout.range(f"{prefix}_{names[0]}", f"{prefix}_{names[-1]}")

    @property
    def log_row(self) -> RowLayout:
        """The replay log row of these sets (:func:`emmae.codegen.tables.row_layout`)."""
        return row_layout(self.surfaces, self.measurement)

    @property
    def y(self) -> slice:
        """The measurement's columns ``y_*`` (not ``y_V``)."""
        names = self.measurement.names
        return self.layout.range(f"y_{names[0]}", f"y_{names[-1]}")

    def replay_columns(self) -> list:
        """The time-history columns that make a replay log row, in its order."""
        return (["t"] + [f"y_{n}" for n in self.measurement.names + AIRDATA.names]
                + [f"cmd_{s}" for s in self.surfaces])


_HISTORIES: dict = {}


def time_history(surfaces: Layout, measurement: Layout = MEASUREMENT) -> TimeHistory:
    """The (cached) :class:`TimeHistory` of a surface set and measurement set."""
    key = (surfaces, measurement)
    if key not in _HISTORIES:
        _HISTORIES[key] = TimeHistory(surfaces, measurement)
    return _HISTORIES[key]


#: Largest time history a run may allocate [bytes] (a typo in a duration must not exhaust memory).
MAX_LOG_BYTES = 4 * 2**30

#: Columns of the paper aircraft's time history, with units (:class:`TimeHistory` of any other).
COLUMNS = time_history(SURFACES).columns
COLUMN_INDEX = time_history(SURFACES).index
#: The paper aircraft's time-history columns as a layout.
LOG_ROW = time_history(SURFACES).layout
_STATE_COLS = LOG_ROW.range(SIXDOF_STATE.names[0], SIXDOF_STATE.names[-1])
_AIR_COLS = LOG_ROW.range("V", "beta")
_RATES, _PSI, _PD = SIXDOF_STATE.range("p", "r"), SIXDOF_STATE.index("psi"), SIXDOF_STATE.index("pd")


@dataclass
class SimResult:
    """A run's time history (``result[name]``, columns of :attr:`history`) and its FDI outputs.

    ``stopped`` is the message of the stop that ended the run early (None when it flew its
    duration) and ``stop_reason`` its kind: ``"ground"``, ``"airspeed"``, ``"attitude"`` or
    ``"non-finite"`` (:attr:`emmae.sim.errors.SimulationError.reason`).  ``degraded_time`` [s]:
    how long every surface was declared failed (the allocator's degraded mode: the surfaces
    held at their estimates, the flight goes on).
    """

    config: SimConfig
    data: np.ndarray
    fdi_names: list
    fdi_p: np.ndarray | None = None
    fdi_surface_p: np.ndarray | None = None
    fdi_filtered: np.ndarray | None = None
    fdi_declared: np.ndarray | None = None
    fdi_dhat: np.ndarray | None = None
    fdi_xhat: np.ndarray | None = None
    fdi_first: np.ndarray | None = None
    events: list = field(default_factory=list)
    skipped: int = 0
    stopped: str | None = None
    stop_reason: str | None = None
    degraded_time: float = 0.0
    surfaces: Layout = SURFACES
    measurement: Layout = MEASUREMENT

    @property
    def history(self) -> TimeHistory:
        """The columns of :attr:`data` (:class:`TimeHistory` of the aircraft's surfaces and the measurement set)."""
        return time_history(self.surfaces, self.measurement)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.history.index[name]]
        except KeyError:
            raise SimulationError(f"no column {name!r} in the time history; columns: "
                                  f"{', '.join(self.history.index)}") from None

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    def write_timeseries(self, path) -> None:
        """CSV with one header row of names (``pandas.read_csv`` reads it as it is); the units go to
        a side-car ``<name>.units.json`` ({column: unit})."""
        path = Path(path)
        columns = self.history.columns
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([n for n, _ in columns])
            for row in self.data:
                w.writerow([f"{v:.10g}" for v in row])
        path.with_suffix(".units.json").write_text(json.dumps(dict(columns), indent=1) + "\n")

    def to_dataframe(self):
        """The time history and, with an FDI, its outputs (columns of ``fdi.csv``) as one
        ``pandas.DataFrame``, a row per sample; ``df.attrs["units"]`` gives each column's unit."""
        import pandas as pd

        columns = self.history.columns
        df = pd.DataFrame(self.data, columns=[n for n, _ in columns])
        units = dict(columns)
        if self.fdi_p is not None:
            cols = self.history.log_row.fdi_columns(self.fdi_names)[1:]
            fdi = pd.DataFrame(self.fdi_table()[:, 1:], columns=cols)
            df = pd.concat([df, fdi], axis=1)
            units.update({c: ("rad" if c.startswith("dhat_") else "-") for c in cols})
        df.attrs["units"] = units
        return df

    def write_parquet(self, path) -> None:
        """:meth:`to_dataframe` as a Parquet file (units in the file's metadata)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        df = self.to_dataframe()
        table = pa.Table.from_pandas(df, preserve_index=False)
        meta = dict(table.schema.metadata or {})
        meta[b"emmae.units"] = json.dumps(df.attrs["units"]).encode()
        pq.write_table(table.replace_schema_metadata(meta), path)

    def fdi_table(self) -> np.ndarray:
        """The FDI outputs in the column order of ``fdi.csv`` (:meth:`RowLayout.fdi_columns`)."""
        return np.column_stack([self.t, self.fdi_p, self.fdi_filtered, self.fdi_declared.astype(float),
                                self.fdi_dhat, self.fdi_xhat])

    def write_log(self, path) -> None:
        """A flight log in the format ``emmae replay`` reads (measurements and commands)."""
        h = self.history
        write_log_rows(path, self.data[:, [h.index[c] for c in h.replay_columns()]], h.log_row)


def write_log_rows(path, rows, row: RowLayout | None = None) -> None:
    """A flight log ``emmae replay`` reads: a header of ``row``'s columns, then ``rows``.

    Parameters
    ----------
    path : str or Path
    rows : array, shape (n, len(row))
        t [s], the measurement [rad/s, rad], the airspeed [m/s] and the commands issued at t [rad].
        Values are written with ``repr``, so reading the file back gives the same numbers.
    row : RowLayout, optional
        The log's columns (default: the paper aircraft's, :data:`~emmae.fdi.replay.LOG_COLUMNS`).
    """
    row = row or row_layout(SURFACES, MEASUREMENT)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(row.columns)
        for row in rows:
            w.writerow([repr(float(v)) for v in row])


def engine_of(cfg: SimConfig, functions: FunctionSet) -> str:
    """The engine that flies ``cfg``: its ``engine``, or for "auto" the compiled loop when it can
    (plant "emmae", solver "osqp", compiled functions) and the FDI binding is not chosen
    explicitly (``fdi_engine`` "c" or "python" ask for that binding in the Python loop)."""
    if cfg.engine != "auto":
        return cfg.engine
    from .compiled_loop import available

    ok = (cfg.plant == "emmae" and cfg.solver == "osqp" and functions.backend == "compiled"
          and cfg.fdi_engine == "auto" and available())
    return "compiled" if ok else "python"


def make_fdi(cfg: SimConfig, functions: FunctionSet):
    """The FDI of a run: :class:`EmmaeFdi` (``"auto"``, ``"python"``) or :class:`CompiledFdi` (``"c"``).

    Both are bindings of the same generated step and give the same numbers; from Python the
    CasADi buffer interface calls it faster than ctypes calls the C library (benchmarks/run.py).
    """
    if cfg.fdi_engine == "c":
        return CompiledFdi(functions, cfg.fdi, cfg.fdi_kind)
    return EmmaeFdi(functions, cfg.fdi, cfg.fdi_kind)


def make_plant(cfg: SimConfig, functions: FunctionSet, seed: int = 0):
    """The truth plant of a run: :class:`Plant` (``cfg.plant == "emmae"``) or :class:`JsbsimPlant` ("jsbsim").

    ``seed`` seeds JSBSim's turbulence (``cfg.turbulence_model == "jsbsim"``).

    Raises
    ------
    JsbsimUnavailableError
        "jsbsim" without the jsbsim package installed.
    JsbsimModelError
        JSBSim refused the exported aircraft.
    """
    if cfg.plant == "jsbsim":
        from .jsbsim_plant import JsbsimPlant

        turbulence = cfg.turbulence if cfg.turbulence_model == "jsbsim" else "none"
        return JsbsimPlant(functions.aircraft, cfg.faults, substeps=cfg.jsbsim_frames, turbulence=turbulence,
                           seed=seed)
    return Plant(functions, cfg.faults, cfg.integrator, cfg.substeps)


class Simulation:
    """Closed loop of plant, sensors, FDI, supervisor, autopilot and allocator."""

    def __init__(self, config: SimConfig | None = None, functions: FunctionSet | None = None):
        self.config = config or SimConfig()
        self.config.validate()
        self.functions = functions or FunctionSet()

    def run(self) -> SimResult:
        cfg, fs = self.config, self.functions
        ac = fs.aircraft
        trim = trim_straight_level(ac, cfg.V0, cfg.altitude)
        s0 = trim.state.copy()
        psi0 = cfg.heading
        if cfg.guidance is not None:
            wp = cfg.guidance.waypoints[0]
            psi0 = math.atan2(wp.east, wp.north)
        # heading psi0: rotate the trim state (body velocity unchanged, yaw set)
        s0[SIXDOF_STATE.index("psi")] = psi0
        seeds = np.random.SeedSequence(cfg.seed).spawn(2)
        wind_seed = int(seeds[0].generate_state(1)[0])
        jsbsim_turbulence = cfg.turbulence_model == "jsbsim"
        wind = WindModel("none" if jsbsim_turbulence else cfg.turbulence, cfg.altitude, cfg.V0, cfg.steady_wind,
                         cfg.Ts, wind_seed, span=ac.b, rotational=cfg.rotational_gusts)
        measurement = fs.registry.output
        vaneless = fs.registry.measurement != "paper"
        if cfg.fdi is not None:
            try:
                check_structure(cfg.fdi, fs.registry)
            except FdiSettingsError as exc:
                raise SimulationError(str(exc)) from None
        if vaneless and cfg.control_source == "measurement":
            raise SimulationError("control_source 'measurement' needs measured alpha and beta: the vane-less set "
                                  "has none (fly on the FDI's estimate)")
        sensors = Sensors(cfg.sensors, seeds[1], measurement)
        plant = make_plant(cfg, fs, wind_seed)
        plant.reset(s0, trim.surfaces, trim.thrust)
        guidance = copy.deepcopy(cfg.guidance)  # guidance keeps its own progress: each run starts afresh
        autopilot = Autopilot(fs, trim, cfg.V0, cfg.altitude, psi0, guidance, cfg.gains, cfg.Ts)
        allocator = ControlAllocator.from_functions(fs, cfg.Ts, cfg.allocator, cfg.solver)
        fdi = make_fdi(cfg, fs) if cfg.fdi is not None else None
        inject = NullSpaceInjection(allocator.null_space(), cfg.injection) if cfg.injection is not None else None

        surfaces = fs.registry.surfaces
        N = len(surfaces)
        hist = time_history(surfaces, measurement)
        need = cfg.log_bytes(N)
        if need > MAX_LOG_BYTES:
            raise SimulationError(f"a {cfg.duration:g} s run at Ts = {cfg.Ts:g} s would log {need / 2**30:.1f} GiB "
                                  f"(limit {MAX_LOG_BYTES / 2**30:.0f} GiB): shorten the duration or raise Ts")
        n = int(round(cfg.duration / cfg.Ts)) + 1
        data = np.full((n, len(hist.layout)), np.nan)
        if fdi is not None:
            nfilt = fdi.n_filters
            log_p, log_sp = np.zeros((n, nfilt)), np.zeros((n, N))
            log_f, log_dec = np.zeros((n, N + 1)), np.zeros((n, N), dtype=bool)
            log_dhat, log_xhat, log_first = np.zeros((n, N)), np.zeros((n, 5)), np.full(n, -1)
        u_prev = trim.surfaces.copy()
        engine = engine_of(cfg, fs)
        if engine == "compiled" and cfg.engine == "auto":
            from .compiled_loop import loaded

            engine = "compiled" if loaded(allocator) else "python"
        if engine == "compiled":
            from types import SimpleNamespace

            from .compiled_loop import check_supported, run_compiled

            check_supported(cfg, fs)
            logs = {}
            if fdi is not None:  # the C step writes doubles; converted below
                log_dec, log_first = np.zeros((n, N)), np.full(n, -1.0)
                logs = dict(log_p=log_p, log_sp=log_sp, log_f=log_f, log_dec=log_dec, log_dhat=log_dhat,
                            log_xhat=log_xhat, log_first=log_first)
            parts = SimpleNamespace(plant=plant, wind=wind, sensors=sensors, autopilot=autopilot, allocator=allocator,
                                    fdi=fdi, inject=inject, hist=hist, n=n, data=data, u_prev=u_prev, fdi_logs=logs)
            k_last, stopped, reason, degraded = run_compiled(self, parts)
            if fdi is not None:
                log_dec, log_first = log_dec != 0, log_first.astype(int)
        else:
            k_last, stopped, reason, degraded = self._loop(
                cfg, n, plant, wind, sensors, autopilot, allocator, fdi, inject, data, hist, vaneless, u_prev,
                (log_p, log_sp, log_f, log_dec, log_dhat, log_xhat, log_first) if fdi is not None else None)
        m = k_last + 1
        result = SimResult(cfg, data[:m], fdi.names if fdi else [], stopped=stopped, stop_reason=reason,
                           degraded_time=degraded * cfg.Ts, surfaces=surfaces, measurement=measurement)
        if fdi is not None:
            result.fdi_p, result.fdi_surface_p, result.fdi_filtered = log_p[:m], log_sp[:m], log_f[:m]
            result.fdi_declared, result.fdi_dhat, result.fdi_xhat = log_dec[:m], log_dhat[:m], log_xhat[:m]
            result.fdi_first = log_first[:m]
            result.events = list(fdi.events)
            result.skipped = fdi.skipped
        return result

    @staticmethod
    def _loop(cfg, n, plant, wind, sensors, autopilot, allocator, fdi, inject, data, hist, vaneless, u_prev, logs):
        """The reference engine: steps 0 .. n - 1 in Python; returns (k_last, stopped, reason, degraded steps)."""
        N = len(hist.surfaces)
        y_cols = hist.y
        lay = hist.layout
        cmd_cols, true_cols, exc_cols = hist.group("cmd"), hist.group("true"), hist.group("exc")
        v_cols, wind_cols = lay.range("v_CL", "v_CN"), lay.range("wind_n", "wind_d")
        gust_cols, ref_cols = lay.range("gust_rate_n", "gust_rate_d"), lay.range("V_ref", "psi_ref")
        col = {c: lay.index(c) for c in ("t", "y_V", "throttle", "thrust")}
        if fdi is not None:
            log_p, log_sp, log_f, log_dec, log_dhat, log_xhat, log_first = logs
        alloc_prev = u_prev.copy()
        shortfall = np.zeros(len(VIRTUAL_CONTROL))
        degraded = 0
        x_true = np.zeros(5)
        iterator = range(n)
        if cfg.progress and n > 500:
            from tqdm import tqdm

            iterator = tqdm(iterator, total=n, unit="step", desc="simulating", leave=False)
        stopped = reason = None
        k_last = -1
        try:
            for k in iterator:
                t = k * cfg.Ts
                s = plant.state
                h = -float(s[_PD])
                w_ned = wind.ned(s[_PSI], h)
                g_ned = wind.rates_ned(s[_PSI], h)
                air = plant.airdata(w_ned)  # V, alpha, beta
                V, alpha = float(air[0]), float(air[1])
                plant.check_airspeed(V, t)
                x_true[:3] = s[_RATES]  # [p q r alpha beta], or [p q r a_y a_z]
                x_true[3:] = plant.specific_force(w_ned)[1:] if vaneless else air[1:]
                y, V_meas = sensors.measure(x_true, V)
                climb = -float(plant.ned_velocity[2])  # NED: up is minus down
                nav = sensors.navigate(s, climb)
                if fdi is not None:
                    fdi.step(t, y, V_meas, u_prev)
                x_ctrl = fdi.xhat if (fdi is not None and cfg.control_source == "estimate") else y
                v, thr = autopilot.step(x_ctrl, V_meas, nav, shortfall)
                if fdi is not None and cfg.reconfigure:
                    fdi.apply_to(allocator)
                if inject is None or (fdi is not None and inject.paused(fdi.excited, fdi.declared)):
                    offset = None
                else:
                    offset = inject.offset(t, fdi.declared if fdi is not None else None)
                res = allocator.allocate(v, alloc_prev, prefer=offset)
                alloc_prev = res.command  # what the servos were told: the next step's rate windows
                shortfall = res.residual
                exc = fdi.excitation(t) if fdi is not None else np.zeros(N)
                u = res.command + exc
                degraded += res.degraded
                row = data[k]
                row[col["t"]] = t
                row[_STATE_COLS] = s
                row[_AIR_COLS] = air
                row[y_cols] = y
                row[col["y_V"]] = V_meas
                row[cmd_cols] = u
                row[true_cols] = plant.actuators.position
                row[exc_cols] = exc
                row[v_cols] = v
                row[col["throttle"]], row[col["thrust"]] = thr, plant.thrust
                row[wind_cols] = w_ned
                row[gust_cols] = g_ned
                row[ref_cols] = autopilot.last_references
                if fdi is not None:
                    fdi.record_into(log_p[k], log_sp[k], log_f[k], log_dec[k], log_dhat[k], log_xhat[k])
                    log_first[k] = -1 if fdi.first is None else fdi.first
                k_last = k
                if k == n - 1:
                    break
                plant.step(t, cfg.Ts, u, thr, w_ned, alpha, g_ned)
                wind.advance(V, h)
                u_prev = u
        except SimulationError as exc:
            stopped, reason = str(exc), exc.reason
        return k_last, stopped, reason, degraded
