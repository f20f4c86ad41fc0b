"""Aircraft parameter files: loading, validation and the built-in defaults.

An aircraft is a TOML file.  Every key is required, every unknown key is an
error, and every error names the offending key (:class:`AircraftFileError`).
The paper's aircraft (Appendix A, Table A1) is the built-in default,
``paper_uav``; ``paper_uav_as_extracted`` keeps the table exactly as it was
extracted (pitch effectiveness of ailerons and elevators not swapped, no CM_0).
"""
from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .errors import ConfigurationError
from .layout import SURFACES
from .tomlfiles import read_toml

BUILTIN_AIRCRAFT = ("paper_uav", "paper_uav_as_extracted")


class AircraftFileError(ConfigurationError):
    """An aircraft file is malformed; ``key`` is the dotted name of the bad key."""

    def __init__(self, key: str, message: str, source: str = "<aircraft>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")


def _positive(v: float) -> bool:
    return v > 0


# section -> key -> (unit, description, check or None)
_SCHEMA: dict[str, dict[str, tuple[str, str, object]]] = {
    "mass": {
        "m": ("kg", "mass", _positive),
        "Ixx": ("kg m^2", "roll inertia", _positive),
        "Iyy": ("kg m^2", "pitch inertia", _positive),
        "Izz": ("kg m^2", "yaw inertia", _positive),
        "Ixz": ("kg m^2", "roll-yaw product of inertia", None),
    },
    "geometry": {
        "S": ("m^2", "wing area", _positive),
        "b": ("m", "wing span", _positive),
        "c": ("m", "mean aerodynamic chord", _positive),
    },
    "environment": {
        "rho": ("kg/m^3", "air density", _positive),
        "g": ("m/s^2", "gravity", _positive),
    },
    "aero": {
        # roll, Eq. (6)
        "CL_da1": ("1/rad", "", None), "CL_da2": ("1/rad", "", None),
        "CL_de1": ("1/rad", "", None), "CL_de2": ("1/rad", "", None),
        "CL_dr": ("1/rad", "", None),
        "CL_p": ("-", "", None), "CL_r": ("-", "", None), "CL_beta": ("1/rad", "", None),
        # pitch, Eq. (6)
        "CM_0": ("-", "", None),
        "CM_da1": ("1/rad", "", None), "CM_da2": ("1/rad", "", None),
        "CM_de1": ("1/rad", "", None), "CM_de2": ("1/rad", "", None),
        "CM_dr": ("1/rad", "", None),
        "CM_q": ("-", "", None), "CM_alpha": ("1/rad", "", None),
        # yaw, Eq. (6)
        "CN_da1": ("1/rad", "", None), "CN_da2": ("1/rad", "", None),
        "CN_de1": ("1/rad", "", None), "CN_de2": ("1/rad", "", None),
        "CN_dr": ("1/rad", "", None),
        "CN_p": ("-", "", None), "CN_r": ("-", "", None), "CN_beta": ("1/rad", "", None),
        # forces in the wind frame, Appendix A
        "CX1": ("-", "", None), "CX2": ("1/rad", "", None),
        "CX3": ("1/rad^2", "", None), "CX4": ("1/rad^2", "", None),
        "CY1": ("1/rad", "", None),
        "CZ1": ("-", "", None), "CZ2": ("1/rad", "", None),
    },
    "propulsion": {
        "thrust_max": ("N", "static thrust at full throttle", _positive),
        "tau": ("s", "first-order thrust lag", _positive),
    },
}

_SURFACE_SCHEMA: dict[str, tuple[str, str, object]] = {
    "min_deg": ("deg", "lower position limit", None),
    "max_deg": ("deg", "upper position limit", None),
    "rate_deg_s": ("deg/s", "rate limit", _positive),
    "tau": ("s", "first-order servo time constant", _positive),
}


@dataclass(frozen=True)
class SurfaceLimits:
    """Position [rad], rate [rad/s] and servo lag [s] of one control surface."""

    min: float
    max: float
    rate: float
    tau: float


@dataclass(frozen=True)
class Aircraft:
    """Validated aircraft parameters (SI units, radians).

    Attributes
    ----------
    name : str
        C identifier, prefix of every generated function (``<name>_<hyp>_<qty>``).
    m : float
        Mass [kg].
    inertia : ndarray, shape (3, 3)
        Inertia matrix in body axes [kg m^2], Eq. (4).
    S, b, c : float
        Wing area [m^2], span [m], mean aerodynamic chord [m].
    rho, g : float
        Air density [kg/m^3] and gravity [m/s^2].
    aero : dict
        Dimensionless aerodynamic coefficients, Eq. (6) and Appendix A.
    surfaces : dict
        :class:`SurfaceLimits` per surface name of :data:`SURFACES`.
    thrust_max, thrust_tau : float
        Propulsion: full-throttle thrust [N] and lag [s].
    source : str
        File name the parameters came from (no directory).
    digest : str
        SHA-256 of the file's bytes (first 16 hex digits).
    """

    name: str
    m: float
    inertia: np.ndarray
    S: float
    b: float
    c: float
    rho: float
    g: float
    aero: Mapping[str, float]
    surfaces: Mapping[str, SurfaceLimits]
    thrust_max: float
    thrust_tau: float
    source: str = "<dict>"
    digest: str = ""
    description: str = ""
    raw: Mapping = field(default_factory=dict, repr=False, compare=False)

    @property
    def surface_min(self) -> np.ndarray:
        """Lower position limits in :data:`SURFACES` order [rad]."""
        return np.array([self.surfaces[s].min for s in SURFACES])

    @property
    def surface_max(self) -> np.ndarray:
        """Upper position limits in :data:`SURFACES` order [rad]."""
        return np.array([self.surfaces[s].max for s in SURFACES])

    @property
    def surface_rate(self) -> np.ndarray:
        """Rate limits in :data:`SURFACES` order [rad/s]."""
        return np.array([self.surfaces[s].rate for s in SURFACES])

    @property
    def surface_tau(self) -> np.ndarray:
        """Servo time constants in :data:`SURFACES` order [s]."""
        return np.array([self.surfaces[s].tau for s in SURFACES])

    def with_aero(self, **changes: float) -> "Aircraft":
        """Copy with some aerodynamic coefficients replaced (validated like a file)."""
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.raw.items()}
        raw["aero"] = {**raw["aero"], **changes}
        return aircraft_from_dict(raw, source=f"{self.source}+changes")


def _number(data: Mapping, section: str, key: str, spec, source: str) -> float:
    dotted = f"{section}.{key}"
    if key not in data:
        raise AircraftFileError(dotted, "missing", source)
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AircraftFileError(dotted, f"expected a number, got {value!r}", source)
    value = float(value)
    if not math.isfinite(value):
        raise AircraftFileError(dotted, f"must be finite, got {value!r}", source)
    check = spec[2]
    if check is not None and not check(value):
        raise AircraftFileError(dotted, f"must be positive, got {value!r}", source)
    return value


def _table(data: Mapping, key: str, source: str) -> Mapping:
    if key not in data:
        raise AircraftFileError(key, "missing section", source)
    if not isinstance(data[key], dict):
        raise AircraftFileError(key, "expected a table", source)
    return data[key]


def _no_unknown(table: Mapping, allowed, prefix: str, source: str) -> None:
    for k in table:
        if k not in allowed:
            raise AircraftFileError(f"{prefix}{k}", "unknown key", source)


def aircraft_from_dict(data: Mapping, source: str = "<dict>", digest: str = "") -> Aircraft:
    """Validate a parsed aircraft file and build an :class:`Aircraft`.

    Raises
    ------
    AircraftFileError
        Naming the first missing, unknown, non-numeric or out-of-range key.
    """
    _no_unknown(data, {"name", "description", *_SCHEMA, "surfaces"}, "", source)
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise AircraftFileError("name", f"must be a C identifier, got {name!r}", source)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise AircraftFileError("description", "expected a string", source)
    values: dict[str, dict[str, float]] = {}
    for section, keys in _SCHEMA.items():
        table = _table(data, section, source)
        _no_unknown(table, keys, f"{section}.", source)
        values[section] = {k: _number(table, section, k, spec, source) for k, spec in keys.items()}

    surf_table = _table(data, "surfaces", source)
    _no_unknown(surf_table, SURFACES.names, "surfaces.", source)
    surfaces = {}
    for s in SURFACES:
        t = _table(surf_table, s, source) if s in surf_table else None
        if t is None:
            raise AircraftFileError(f"surfaces.{s}", "missing section", source)
        _no_unknown(t, _SURFACE_SCHEMA, f"surfaces.{s}.", source)
        v = {k: _number(t, f"surfaces.{s}", k, spec, source) for k, spec in _SURFACE_SCHEMA.items()}
        if not v["min_deg"] < v["max_deg"]:
            raise AircraftFileError(
                f"surfaces.{s}.min_deg", f"must be below max_deg ({v['min_deg']} >= {v['max_deg']})", source
            )
        surfaces[s] = SurfaceLimits(
            math.radians(v["min_deg"]), math.radians(v["max_deg"]), math.radians(v["rate_deg_s"]), v["tau"]
        )

    mass = values["mass"]
    inertia = np.array(
        [[mass["Ixx"], 0.0, mass["Ixz"]], [0.0, mass["Iyy"], 0.0], [mass["Ixz"], 0.0, mass["Izz"]]]
    )
    if mass["Ixx"] * mass["Izz"] - mass["Ixz"] ** 2 <= 0:
        raise AircraftFileError("mass.Ixz", "inertia matrix is not positive definite", source)
    geo, env = values["geometry"], values["environment"]
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    raw["surfaces"] = {k: dict(v) for k, v in surf_table.items()}
    return Aircraft(
        name=name,
        m=mass["m"],
        inertia=inertia,
        S=geo["S"],
        b=geo["b"],
        c=geo["c"],
        rho=env["rho"],
        g=env["g"],
        aero=dict(values["aero"]),
        surfaces=surfaces,
        thrust_max=values["propulsion"]["thrust_max"],
        thrust_tau=values["propulsion"]["tau"],
        source=source,
        digest=digest,
        description=description,
        raw=raw,
    )


def load_aircraft(spec: str | Path | None = None) -> Aircraft:
    """Load an aircraft by built-in name or from a TOML file.

    Parameters
    ----------
    spec : str or Path or None
        ``None`` or ``"paper_uav"`` for the default, another name of
        :data:`BUILTIN_AIRCRAFT`, or the path of a user's TOML file.

    Raises
    ------
    AircraftFileError
        The file is missing, is not valid TOML, or fails validation.
    """
    data, source, data_bytes = read_toml("paper_uav" if spec is None else spec, "emmae.models", "data",
                                         BUILTIN_AIRCRAFT, AircraftFileError, "aircraft")
    digest = hashlib.sha256(data_bytes).hexdigest()[:16]
    return aircraft_from_dict(data, source=source, digest=digest)
