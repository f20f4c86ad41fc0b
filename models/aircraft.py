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
from .layout import Layout
from .tomlfiles import read_toml

BUILTIN_AIRCRAFT = ("paper_uav", "paper_uav_as_extracted", "vtail_uav")

#: Number of control surfaces an aircraft may declare.
MIN_SURFACES, MAX_SURFACES = 2, 12

#: Longest aircraft name: it names the generated functions, files and cached libraries (with the
#: option suffixes and a hash, within a file system's 255 bytes).
MAX_NAME = 64

#: A surface name: a letter, then letters and digits (it is part of C identifiers
#: and of second-fault hypothesis names ``<first>_<second>``, hence no underscore).
SURFACE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9]*")

#: Names a surface may not take: the no-fault hypothesis, the generated functions' other
#: prefixes (``<model>_mmae_...``, ``<model>_sixdof_...``), the float filters' label
#: (``<model>_<surface>_float_...``, which a second-fault hypothesis ``<surface>_float`` would
#: collide with) and the log rows' other columns.
RESERVED_SURFACE_NAMES = ("nf", "mmae", "emmae", "sixdof", "coefficients", "effectiveness", "state", "float",
                          "t", "V", "p", "q", "r", "alpha", "beta", "ay", "az")


def null_space_basis(B) -> np.ndarray:
    """Orthonormal basis of the null space of a moment effectiveness B (3 x N), shape
    (N, N - rank B), rows in surface order: the deflection patterns that produce no moment
    (rank: singular values above 1e-10 of the largest)."""
    B = np.asarray(B, dtype=float)
    _, sv, Vt = np.linalg.svd(B)
    rank = int(np.sum(sv > sv[0] * 1e-10)) if sv.size else 0
    return Vt[rank:].T.copy()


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
        # roll, Eq. (6); the surfaces' terms are in their own sections
        "CL_p": ("-", "", None), "CL_r": ("-", "", None), "CL_beta": ("1/rad", "", None),
        # pitch, Eq. (6)
        "CM_0": ("-", "", None),
        "CM_q": ("-", "", None), "CM_alpha": ("1/rad", "", None),
        # yaw, Eq. (6)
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

# key -> (unit, description, check or None, default or None when required)
_SURFACE_SCHEMA: dict[str, tuple[str, str, object, object]] = {
    "min_deg": ("deg", "lower position limit", None, None),
    "max_deg": ("deg", "upper position limit", None, None),
    "rate_deg_s": ("deg/s", "rate limit", _positive, None),
    "tau": ("s", "first-order servo time constant", _positive, None),
    "CL": ("1/rad", "roll-moment effectiveness dC_L/d delta, Eq. (6)", None, None),
    "CM": ("1/rad", "pitch-moment effectiveness dC_M/d delta, Eq. (6)", None, None),
    "CN": ("1/rad", "yaw-moment effectiveness dC_N/d delta, Eq. (6)", None, None),
    "CX": ("1/rad", "wind-frame X-force effectiveness (added to CX of Appendix A)", None, 0.0),
    "CY": ("1/rad", "wind-frame Y-force effectiveness (added to CY)", None, 0.0),
    "CZ": ("1/rad", "wind-frame Z-force effectiveness (added to CZ)", None, 0.0),
}
#: Keys of a surface's section that are not numbers.
_SURFACE_FLAGS = ("description", "trim")


@dataclass(frozen=True)
class Surface:
    """One control surface: limits, servo and effectiveness.

    Attributes
    ----------
    min, max : float
        Position limits [rad].
    rate : float
        Rate limit [rad/s].
    tau : float
        First-order servo time constant [s].
    CL, CM, CN : float
        Moment effectiveness [1/rad], the surface's column of Eq. (6).
    CX, CY, CZ : float
        Wind-frame force effectiveness [1/rad] (0 where the file gives none).
    trim : bool
        The surface takes part in the straight-level trim (all trim surfaces
        share one deflection, e.g. both elevators or both ruddervators).
    description : str
    """

    min: float
    max: float
    rate: float
    tau: float
    CL: float = 0.0
    CM: float = 0.0
    CN: float = 0.0
    CX: float = 0.0
    CY: float = 0.0
    CZ: float = 0.0
    trim: bool = False
    description: str = ""


#: Former name of :class:`Surface`.
SurfaceLimits = Surface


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
        :class:`Surface` per surface name, in the file's order (the order of
        every surface vector: :attr:`surface_layout`).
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
    def surface_layout(self) -> Layout:
        """The surface vector ``u`` [rad]: names and descriptions in the file's order."""
        return Layout("u", tuple(self.surfaces), ("rad",) * len(self.surfaces),
                      tuple(v.description or k for k, v in self.surfaces.items()))

    @property
    def surface_names(self) -> tuple[str, ...]:
        return tuple(self.surfaces)

    @property
    def n_surfaces(self) -> int:
        return len(self.surfaces)

    @property
    def surface_min(self) -> np.ndarray:
        """Lower position limits in surface order [rad]."""
        return np.array([v.min for v in self.surfaces.values()])

    @property
    def surface_max(self) -> np.ndarray:
        """Upper position limits in surface order [rad]."""
        return np.array([v.max for v in self.surfaces.values()])

    @property
    def surface_rate(self) -> np.ndarray:
        """Rate limits in surface order [rad/s]."""
        return np.array([v.rate for v in self.surfaces.values()])

    @property
    def surface_tau(self) -> np.ndarray:
        """Servo time constants in surface order [s]."""
        return np.array([v.tau for v in self.surfaces.values()])

    @property
    def effectiveness(self) -> np.ndarray:
        """Moment effectiveness [C_L; C_M; C_N] per surface, 3 x N [1/rad] (Eq. (6))."""
        return np.array([[v.CL for v in self.surfaces.values()], [v.CM for v in self.surfaces.values()],
                         [v.CN for v in self.surfaces.values()]])

    @property
    def lone_surfaces(self) -> tuple[str, ...]:
        """Surfaces alone on their axis: no deflection pattern that leaves the three moments
        unchanged moves them (their row of an orthonormal basis of the null space of
        :attr:`effectiveness` is zero), so only a visible excitation can probe them (the
        rudder of the paper aircraft; none of the V-tail's)."""
        share = np.linalg.norm(null_space_basis(self.effectiveness), axis=1)
        return tuple(n for n, s in zip(self.surfaces, share) if s < 1e-9)

    @property
    def trim_surfaces(self) -> tuple[str, ...]:
        """Surfaces that share the trim deflection (``trim = true`` in the file)."""
        return tuple(k for k, v in self.surfaces.items() if v.trim)

    def with_aero(self, **changes: float) -> "Aircraft":
        """Copy with some aerodynamic coefficients replaced (validated like a file)."""
        raw = self._raw_copy()
        raw["aero"] = {**raw["aero"], **changes}
        return aircraft_from_dict(raw, source=f"{self.source}+changes")

    def with_surface(self, name: str, **changes) -> "Aircraft":
        """Copy with keys of surface ``name``'s section replaced (validated like a file)."""
        if name not in self.surfaces:
            raise AircraftFileError(f"surfaces.{name}", f"no such surface; the aircraft has {', '.join(self.surfaces)}",
                                    self.source)
        raw = self._raw_copy()
        raw["surfaces"][name] = {**raw["surfaces"][name], **changes}
        return aircraft_from_dict(raw, source=f"{self.source}+changes")

    def _raw_copy(self) -> dict:
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.raw.items()}
        raw["surfaces"] = {k: dict(v) for k, v in raw["surfaces"].items()}
        return raw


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


def _surface(surf_table: Mapping, name: str, source: str) -> Surface:
    key = f"surfaces.{name}"
    if not SURFACE_NAME.fullmatch(name) or name in RESERVED_SURFACE_NAMES:
        raise AircraftFileError(key, "a surface name is a letter followed by letters and digits, and not "
                                f"{', '.join(RESERVED_SURFACE_NAMES)}", source)
    if not isinstance(surf_table[name], dict):
        raise AircraftFileError(key, "expected a table", source)
    t = surf_table[name]
    _no_unknown(t, (*_SURFACE_SCHEMA, *_SURFACE_FLAGS), f"{key}.", source)
    v = {k: (_number(t, key, k, spec, source) if spec[3] is None or k in t else spec[3])
         for k, spec in _SURFACE_SCHEMA.items()}
    if not v["min_deg"] < v["max_deg"]:
        raise AircraftFileError(f"{key}.min_deg", f"must be below max_deg ({v['min_deg']} >= {v['max_deg']})", source)
    if not v["min_deg"] <= 0.0 <= v["max_deg"]:
        raise AircraftFileError(f"{key}.min_deg", f"the limits must include 0 deg (a surface rests at 0 out of the "
                                f"trim), got {v['min_deg']} to {v['max_deg']}", source)
    trim = t.get("trim", False)
    if not isinstance(trim, bool):
        raise AircraftFileError(f"{key}.trim", f"expected true or false, got {trim!r}", source)
    description = t.get("description", "")
    if not isinstance(description, str):
        raise AircraftFileError(f"{key}.description", "expected a string", source)
    return Surface(math.radians(v["min_deg"]), math.radians(v["max_deg"]), math.radians(v["rate_deg_s"]), v["tau"],
                   v["CL"], v["CM"], v["CN"], v["CX"], v["CY"], v["CZ"], trim, description)


def aircraft_from_dict(data: Mapping, source: str = "<dict>", digest: str = "") -> Aircraft:
    """Validate a parsed aircraft file and build an :class:`Aircraft`.

    Raises
    ------
    AircraftFileError
        Naming the first missing, unknown, non-numeric or out-of-range key.
    """
    _no_unknown(data, {"name", "description", *_SCHEMA, "surfaces"}, "", source)
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) or len(name) > MAX_NAME:
        raise AircraftFileError("name", f"must be a C identifier of at most {MAX_NAME} characters (it names the "
                                f"generated functions and files), got {name!r}", source)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise AircraftFileError("description", "expected a string", source)
    values: dict[str, dict[str, float]] = {}
    for section, keys in _SCHEMA.items():
        table = _table(data, section, source)
        if section == "aero":
            for k in table:
                m = re.fullmatch(r"(C[LMN])_([A-Za-z][A-Za-z0-9]*)", k)
                if k not in keys and m and isinstance(data.get("surfaces"), dict) and m.group(2) in data["surfaces"]:
                    raise AircraftFileError(f"aero.{k}", f"a surface's effectiveness belongs to its own section: "
                                            f"write it as surfaces.{m.group(2)}.{m.group(1)}", source)
        _no_unknown(table, keys, f"{section}.", source)
        values[section] = {k: _number(table, section, k, spec, source) for k, spec in keys.items()}

    surf_table = _table(data, "surfaces", source)
    surfaces = {s_name: _surface(surf_table, s_name, source) for s_name in surf_table}
    if not MIN_SURFACES <= len(surfaces) <= MAX_SURFACES:
        raise AircraftFileError("surfaces", f"must declare {MIN_SURFACES} to {MAX_SURFACES} surfaces, got {len(surfaces)}",
                                source)
    if not any(v.trim for v in surfaces.values()):
        raise AircraftFileError("surfaces", "no surface has trim = true (the straight-level trim needs pitch surfaces)",
                                source)
    trim = [v for v in surfaces.values() if v.trim]
    if sum(v.CM for v in trim) == 0:
        raise AircraftFileError("surfaces", "the trim surfaces have no pitch effectiveness (CM = 0)", source)
    for c, what in (("CL", "roll"), ("CN", "yaw")):
        total, scale = sum(getattr(v, c) for v in trim), sum(abs(getattr(v, c)) for v in trim)
        if abs(total) > 1e-9 * scale + 1e-15:
            raise AircraftFileError("surfaces", f"the trim surfaces' {c} add to {total:g}, not 0: their shared trim "
                                    f"deflection would {what} the aircraft", source)

    mass = values["mass"]
    inertia = np.array(
        [[mass["Ixx"], 0.0, mass["Ixz"]], [0.0, mass["Iyy"], 0.0], [mass["Ixz"], 0.0, mass["Izz"]]]
    )
    if not abs(mass["Ixz"]) < math.sqrt(mass["Ixx"]) * math.sqrt(mass["Izz"]):  # Ixx Izz > Ixz^2, without overflow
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
