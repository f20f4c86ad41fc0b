"""Scenario files: a TOML description of a closed-loop run.

Every key is checked; an unknown or ill-typed key raises
:class:`ScenarioFileError` naming it.  Angles are in degrees in the file
(keys ending in ``_deg``) and radians everywhere else.  Built-in scenarios
live in ``sim/scenarios/`` (``emmae scenarios`` lists them).
"""
from __future__ import annotations

import copy
import math
import sys
from dataclasses import dataclass, fields
from functools import lru_cache
from importlib import resources
from pathlib import Path

from emmae.allocation import InjectionSettings
from emmae.codegen import DEFAULT_MMAE_LEVELS
from emmae.codegen.fdi_settings import FDI_PRESETS, schema, set_path, structure
from emmae.models import BUILTIN_AIRCRAFT, MEASUREMENT_SETS, Layout, load_aircraft
from emmae.models.units import DEG

from .autopilot import Guidance, Waypoint
from .errors import FaultScheduleError, ScenarioFileError
from .faults import KINDS, Fault, FaultSchedule
from .simulation import ENGINES, MAX_LOG_BYTES, PLANTS, TURBULENCE_MODELS, SimConfig, finite_number
from .wind import W20

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


_SIM_KEYS = {
    "duration": float, "Ts": float, "integrator": str, "substeps": int, "speed": float, "altitude": float,
    "heading_deg": float, "seed": int, "turbulence": object, "rotational_gusts": bool, "steady_wind": list,
    "reconfigure": bool, "control_source": str, "aircraft": str, "plant": str, "jsbsim_frames": int,
    "turbulence_model": str, "engine": str,
}
#: Keys of a scenario's [fdi] table that are not FDI settings; the settings' keys come from
#: the settings schema (emmae.codegen.fdi_settings), one per field.
_FDI_RUN_KEYS = {"enabled": bool, "kind": str, "second_stage": bool, "preset": str, "measurement": str,
                 "gust_states": bool, "rate_states": bool, "float_filters": bool}
_FDI_SETTING_FIELDS = {f.key: f for f in schema() if "." not in f.key}
_FDI_KEYS = {**_FDI_RUN_KEYS, **{k: (bool if f.kind == "bool" else (list if f.size > 1 else float))
                                 for k, f in _FDI_SETTING_FIELDS.items()}}
_FAULT_KEYS = {
    "surface": str, "kind": str, "start": float, "end": float, "value_deg": float, "low_deg": float,
    "high_deg": float, "period": float, "amplitude_deg": float, "offset_deg": float, "gain": float,
    "direction": int, "factor": float,
}
_GUIDANCE_KEYS = {"laps": int, "radius": float, "waypoints": list}
#: The [injection] table's keys, one per InjectionSettings field (a tuple is a TOML list).
_INJECTION_KEYS = {f.name: {"float": float, "tuple": list, "bool": bool}[str(f.type)] for f in fields(InjectionSettings)}
_TOP = {"name", "description", "simulation", "fdi", "faults", "guidance", "metrics", "injection"}
_METRIC_KEYS = {"probabilities": str}


@dataclass
class Scenario:
    """A loaded scenario: the :class:`SimConfig`, its name and the aircraft it flies."""

    name: str
    description: str
    config: SimConfig
    aircraft: str | None
    second_stage: bool
    source: str
    raw: dict


def _typed(table: dict, spec: dict, prefix: str, source: str) -> dict:
    if not isinstance(table, dict):
        raise ScenarioFileError(prefix.rstrip(".") or "<top>", f"expected a table, got {table!r}", source)
    out = {}
    for k, v in table.items():
        if k not in spec:
            raise ScenarioFileError(f"{prefix}{k}", "unknown key", source)
        want = spec[k]
        if want is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if want is int and isinstance(v, bool) or not isinstance(v, want):
            raise ScenarioFileError(f"{prefix}{k}", f"expected {want.__name__}, got {v!r}", source)
        if want is float and not math.isfinite(v):
            raise ScenarioFileError(f"{prefix}{k}", f"must be finite, got {v!r}", source)
        out[k] = v
    return out


def scenario_from_dict(data: dict, source: str = "<scenario>", surfaces: Layout | None = None) -> Scenario:
    for k in data:
        if k not in _TOP:
            raise ScenarioFileError(k, "unknown key", source)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioFileError("name", "missing or not a string", source)
    if not isinstance(data.get("description", ""), str):
        raise ScenarioFileError("description", "expected a string", source)
    metrics = _typed(data.get("metrics", {}), _METRIC_KEYS, "metrics.", source)
    if metrics.get("probabilities", "raw") not in ("raw", "filtered"):
        raise ScenarioFileError("metrics.probabilities", "expected raw or filtered", source)
    sim = _typed(data.get("simulation", {}), _SIM_KEYS, "simulation.", source)
    fdi = _typed(data.get("fdi", {}), _FDI_KEYS, "fdi.", source)
    cfg = SimConfig()
    mapping = {"speed": "V0", "heading_deg": "heading"}
    for k, v in sim.items():
        if k == "aircraft":
            continue
        attr = mapping.get(k, k)
        if k == "heading_deg":
            v = v * DEG
        if k == "steady_wind":
            if len(v) != 3 or not all(finite_number(x) for x in v):
                raise ScenarioFileError("simulation.steady_wind", f"expected three finite numbers [m/s] (north, east, "
                                        f"down), got {v!r}", source)
            v = tuple(float(x) for x in v)
        if k == "speed" and not v > 0:  # finite: _typed checks every float
            raise ScenarioFileError("simulation.speed", f"must be positive [m/s], got {v!r}", source)
        setattr(cfg, attr, v)
    turb = cfg.turbulence
    if isinstance(turb, int) and not isinstance(turb, bool):
        turb = cfg.turbulence = float(turb)
    if not (turb in W20 if isinstance(turb, str) else
            isinstance(turb, float) and math.isfinite(turb) and turb >= 0):
        raise ScenarioFileError("simulation.turbulence", "expected none, light, moderate, severe or W20, the wind "
                                f"speed at 20 ft [m/s] (a number >= 0), got {turb!r}", source)
    if not cfg.duration > 0:
        raise ScenarioFileError("simulation.duration", f"must be positive, got {cfg.duration}", source)
    if not cfg.Ts > 0:
        raise ScenarioFileError("simulation.Ts", f"must be positive, got {cfg.Ts}", source)
    if cfg.control_source not in ("estimate", "measurement"):
        raise ScenarioFileError("simulation.control_source", "expected estimate or measurement", source)
    if cfg.integrator not in ("rk4", "euler"):
        raise ScenarioFileError("simulation.integrator", "expected rk4 or euler", source)
    if cfg.plant not in PLANTS:
        raise ScenarioFileError("simulation.plant", f"expected {' or '.join(PLANTS)}, got {cfg.plant!r}", source)
    if cfg.engine not in ENGINES:
        raise ScenarioFileError("simulation.engine", f"expected {', '.join(ENGINES)}, got {cfg.engine!r}", source)
    if cfg.turbulence_model not in TURBULENCE_MODELS:
        raise ScenarioFileError("simulation.turbulence_model",
                                f"expected {' or '.join(TURBULENCE_MODELS)}, got {cfg.turbulence_model!r}", source)
    if cfg.turbulence_model == "jsbsim" and cfg.plant != "jsbsim":
        raise ScenarioFileError("simulation.turbulence_model", 'JSBSim\'s turbulence needs plant = "jsbsim"', source)
    if cfg.turbulence_model == "jsbsim" and not isinstance(cfg.turbulence, str):
        raise ScenarioFileError("simulation.turbulence", "JSBSim's turbulence takes the intensity by name "
                                f"({', '.join(W20)}), got {cfg.turbulence!r}", source)
    if not cfg.altitude > 0:
        raise ScenarioFileError("simulation.altitude", f"must be above the ground (> 0 m), got {cfg.altitude}", source)
    if cfg.jsbsim_frames < 1:
        raise ScenarioFileError("simulation.jsbsim_frames", f"must be >= 1, got {cfg.jsbsim_frames}", source)
    if cfg.seed < 0:
        raise ScenarioFileError("simulation.seed", f"must be >= 0, got {cfg.seed}", source)
    if cfg.log_bytes() > MAX_LOG_BYTES:
        raise ScenarioFileError("simulation.duration", f"{cfg.duration:g} s at Ts = {cfg.Ts:g} s would log "
                                f"{cfg.log_bytes() / 2**30:.1f} GiB (limit {MAX_LOG_BYTES / 2**30:.0f} GiB)", source)
    second_stage = False
    if fdi.get("enabled", True):
        preset = fdi.get("preset", "default")
        if preset not in FDI_PRESETS:
            raise ScenarioFileError("fdi.preset", f"expected one of {', '.join(FDI_PRESETS)}, got {preset!r}", source)
        st = FDI_PRESETS[preset]()
        st.Ts = cfg.Ts
        if "measurement" in fdi:
            if fdi["measurement"] not in MEASUREMENT_SETS:
                raise ScenarioFileError("fdi.measurement", f"expected one of {', '.join(MEASUREMENT_SETS)}, got "
                                        f"{fdi['measurement']!r}", source)
            st.use_measurement(fdi["measurement"])  # before Rv, which a file may set for its sensors
        st.gust_states = fdi.get("gust_states", st.gust_states)
        st.rate_states = fdi.get("rate_states", st.rate_states)
        st.float_filters = fdi.get("float_filters", st.float_filters)
        for k, v in fdi.items():
            if k in _FDI_RUN_KEYS:
                continue
            f = _FDI_SETTING_FIELDS[k]
            if f.size > 1:
                if len(v) != f.size or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                    raise ScenarioFileError(f"fdi.{k}", f"expected {f.size} numbers [{f.unit}]", source)
                v = tuple(float(x) for x in v)
            set_path(st, f.path, v)
        try:
            st.validate()
        except ValueError as exc:
            raise ScenarioFileError("fdi", str(exc), source) from None
        cfg.fdi = st
        cfg.fdi_kind = fdi.get("kind", "emmae")
        if cfg.fdi_kind not in ("emmae", "mmae"):
            raise ScenarioFileError("fdi.kind", "expected emmae or mmae", source)
        second_stage = fdi.get("second_stage", False)
    else:
        cfg.fdi = None
    if "injection" in data:
        inj = _typed(data["injection"], _INJECTION_KEYS, "injection.", source)
        cfg.injection = InjectionSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in inj.items()})
        try:
            cfg.injection.validate()
        except ValueError as exc:
            raise ScenarioFileError("injection", str(exc), source) from None
    faults = []
    raw_faults = data.get("faults", [])
    if not isinstance(raw_faults, list):
        raise ScenarioFileError("faults", "expected an array of tables ([[faults]])", source)
    for n, f in enumerate(raw_faults):
        prefix = f"faults[{n}]."
        if not isinstance(f, dict):
            raise ScenarioFileError(f"faults[{n}]", "expected a table", source)
        f = _typed(f, _FAULT_KEYS, prefix, source)
        for req in ("surface", "kind", "start"):
            if req not in f:
                raise ScenarioFileError(prefix + req, "missing", source)
        if f["kind"] not in KINDS:
            raise ScenarioFileError(prefix + "kind", f"expected one of {', '.join(KINDS)}, got {f['kind']!r}", source)
        kw = {}
        for k, v in f.items():
            if k.endswith("_deg"):
                kw[k[:-4]] = v * DEG
            elif k not in ("surface", "kind", "start", "end"):
                kw[k] = v
        try:
            faults.append(Fault(f["surface"], f["kind"], f["start"], f.get("end", math.inf), **kw))
        except FaultScheduleError as exc:
            raise ScenarioFileError(f"faults[{n}]", str(exc), source) from None
    try:
        cfg.faults = FaultSchedule(faults)
    except FaultScheduleError as exc:
        raise ScenarioFileError("faults", str(exc), source) from None
    if "guidance" in data:
        g = _typed(data["guidance"], _GUIDANCE_KEYS, "guidance.", source)
        wps = []
        for n, w in enumerate(g.get("waypoints", [])):
            if not (isinstance(w, list) and len(w) == 4 and all(finite_number(x) for x in w)):
                raise ScenarioFileError(f"guidance.waypoints[{n}]", "expected [north_m, east_m, altitude_m, speed_m_s], "
                                        f"four finite numbers, got {w!r}", source)
            if not w[2] > 0:
                raise ScenarioFileError(f"guidance.waypoints[{n}]", f"altitude must be above the ground (> 0 m), "
                                        f"got {w[2]}", source)
            if not w[3] > 0:
                raise ScenarioFileError(f"guidance.waypoints[{n}]", f"speed must be positive [m/s], got {w[3]}", source)
            wps.append(Waypoint(*(float(x) for x in w)))
        if len(wps) < 2:
            raise ScenarioFileError("guidance.waypoints", "at least two waypoints are needed", source)
        if g.get("laps", 1) < 1:
            raise ScenarioFileError("guidance.laps", f"must be >= 1, got {g['laps']}", source)
        if not g.get("radius", 60.0) > 0:
            raise ScenarioFileError("guidance.radius", f"must be positive [m], got {g['radius']}", source)
        cfg.guidance = Guidance(wps, laps=g.get("laps", 1), radius=g.get("radius", 60.0))
    sc = Scenario(name, data.get("description", ""), cfg, sim.get("aircraft"), second_stage, source, data)
    if surfaces is not None:
        check_aircraft(sc, surfaces)
    elif sc.aircraft is None or sc.aircraft in BUILTIN_AIRCRAFT:
        check_aircraft(sc, _builtin_surfaces(sc.aircraft or "paper_uav"))
    return sc


@lru_cache(maxsize=None)
def _builtin_surfaces(name: str) -> Layout:
    return load_aircraft(name).surface_layout


def structure_of(sc: Scenario) -> dict:
    """The ``FunctionSet`` arguments the scenario's FDI settings choose (measurement set, gust
    and rate states, float filters: :func:`emmae.codegen.fdi_settings.structure`)."""
    return structure(sc.config.fdi)


def check_aircraft(sc: Scenario, surfaces: Layout) -> None:
    """Check a scenario against the surfaces of the aircraft it flies.

    Raises
    ------
    ScenarioFileError
        ``faults[n].surface`` names a surface the aircraft does not have, or
        ``fdi.floor`` times the bank's filters reaches 1.
    """
    for n, f in enumerate(sc.config.faults):
        if f.surface not in surfaces:
            raise ScenarioFileError(f"faults[{n}].surface", f"unknown surface {f.surface!r}; the aircraft has "
                                    f"{', '.join(surfaces.names)}", sc.source)
    cfg = sc.config
    if cfg.fdi is not None:
        per = (2 if cfg.fdi.float_filters else 1) if cfg.fdi_kind == "emmae" else len(DEFAULT_MMAE_LEVELS)
        n_filters = 1 + len(surfaces) * per
        if not cfg.fdi.floor * n_filters < 1:
            raise ScenarioFileError("fdi.floor", f"{cfg.fdi.floor} x {n_filters} filters must stay below 1", sc.source)


def builtin_scenarios() -> list[str]:
    files = resources.files("emmae.sim").joinpath("scenarios")
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


def load_scenario(spec: str | Path, surfaces: Layout | None = None) -> Scenario:
    """A built-in scenario by name, or a TOML file.

    Its faults and FDI are checked against ``surfaces`` (the aircraft that will fly it,
    when that is not the file's: ``--aircraft``), else against the file's aircraft.
    """
    spec = str(spec)
    if spec in builtin_scenarios():
        text = resources.files("emmae.sim").joinpath("scenarios", f"{spec}.toml").read_text()
        source = f"{spec}.toml"
    else:
        path = Path(spec)
        if not path.is_file():
            raise ScenarioFileError("<file>", f"no such scenario file or built-in (built-ins: {', '.join(builtin_scenarios())})", spec)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ScenarioFileError("<file>", "not a UTF-8 text file", spec) from None
        source = path.name
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFileError("<toml>", f"not valid TOML: {exc}", source) from None
    sc = scenario_from_dict(data, source, surfaces)
    if sc.aircraft is not None and sc.aircraft not in BUILTIN_AIRCRAFT and spec not in builtin_scenarios():
        ac = Path(sc.aircraft)
        if not ac.is_absolute():  # a scenario's aircraft file is relative to the scenario file
            sc.aircraft = str(Path(spec).parent / ac)
        if surfaces is None and Path(sc.aircraft).is_file():  # a missing file is the loader's error, at the run
            check_aircraft(sc, load_aircraft(sc.aircraft).surface_layout)
    return sc


def with_seed(sc: Scenario, seed: int | None) -> Scenario:
    if seed is None:
        return sc
    sc = copy.deepcopy(sc)
    sc.config.seed = seed
    return sc
