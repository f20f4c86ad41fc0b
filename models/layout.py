"""Named, ordered layouts of states, inputs and measurements.

Every vector in emmae (filter state, surface commands, 6-DOF state, log columns)
is declared exactly once here, as a :class:`Layout`.  Code indexes vectors by
name through the layout, never by a bare integer.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Mapping, Sequence

import casadi as ca
import numpy as np

from .errors import ConfigurationError, EmmaeError


class LayoutError(EmmaeError, KeyError):
    """A name that is not part of a layout was asked for."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


@dataclass(frozen=True)
class Layout:
    """An ordered set of named scalar signals.

    Parameters
    ----------
    name : str
        Short name of the vector (used as the CasADi symbol prefix).
    names : sequence of str
        Element names, in order.
    units : sequence of str
        Unit of each element, e.g. ``"rad/s"``.
    descriptions : sequence of str, optional
        One line per element.
    """

    name: str
    names: tuple[str, ...]
    units: tuple[str, ...]
    descriptions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "units", tuple(self.units))
        object.__setattr__(self, "descriptions", tuple(self.descriptions))
        if len(self.units) != len(self.names):
            raise ConfigurationError(f"layout {self.name!r}: {len(self.names)} names but {len(self.units)} units")
        if self.descriptions and len(self.descriptions) != len(self.names):
            raise ConfigurationError(f"layout {self.name!r}: descriptions do not match names")
        if len(set(self.names)) != len(self.names):
            raise ConfigurationError(f"layout {self.name!r}: duplicate names in {self.names}")

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __contains__(self, item: object) -> bool:
        return item in self.names

    def index(self, name: str) -> int:
        """Position of ``name`` in the layout; :class:`LayoutError` if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise LayoutError(
                f"{name!r} is not in layout {self.name!r}; expected one of {', '.join(self.names)}"
            ) from None

    def unit(self, name: str) -> str:
        return self.units[self.index(name)]

    def range(self, first: str, last: str) -> slice:
        """The slice from element ``first`` to element ``last``, both included."""
        a, b = self.index(first), self.index(last)
        if b < a:
            raise LayoutError(f"layout {self.name!r}: {last!r} comes before {first!r}")
        return slice(a, b + 1)

    def sym(self, prefix: str | None = None) -> ca.SX:
        """Column of CasADi symbols, one per element, named ``<prefix>_<element>``."""
        prefix = self.name if prefix is None else prefix
        return ca.vertcat(*[ca.SX.sym(f"{prefix}_{n}") for n in self.names])

    def split(self, vec) -> dict:
        """Map element names to the entries of ``vec`` (symbolic or numeric)."""
        if isinstance(vec, (ca.SX, ca.MX, ca.DM)):
            if vec.numel() != len(self):
                raise ConfigurationError(f"layout {self.name!r} has {len(self)} elements, vector has {vec.numel()}")
            return {n: vec[i] for i, n in enumerate(self.names)}
        arr = np.asarray(vec)
        if arr.shape[-1] != len(self):
            raise ConfigurationError(f"layout {self.name!r} has {len(self)} elements, vector has {arr.shape[-1]}")
        return {n: arr[..., i] for i, n in enumerate(self.names)}

    def pack(self, values: Mapping[str, float]) -> np.ndarray:
        """Numeric vector from a mapping that names every element exactly."""
        missing = [n for n in self.names if n not in values]
        extra = [k for k in values if k not in self.names]
        if missing or extra:
            raise LayoutError(
                f"layout {self.name!r}: missing {missing or 'nothing'}, unknown {extra or 'nothing'}"
            )
        return np.array([float(values[n]) for n in self.names])

    def subset(self, names: Sequence[str], name: str | None = None) -> "Layout":
        idx = [self.index(n) for n in names]
        return Layout(
            name or self.name,
            tuple(self.names[i] for i in idx),
            tuple(self.units[i] for i in idx),
            tuple(self.descriptions[i] for i in idx) if self.descriptions else (),
        )

    def __add__(self, other: "Layout") -> "Layout":
        return Layout(
            f"{self.name}{other.name}",
            self.names + other.names,
            self.units + other.units,
            (self.descriptions + other.descriptions) if (self.descriptions and other.descriptions) else (),
        )


#: Reduced filter state, Sec. IV.A: x = [p q r alpha beta].
FILTER_STATE = Layout(
    "x",
    ("p", "q", "r", "alpha", "beta"),
    ("rad/s", "rad/s", "rad/s", "rad", "rad"),
    ("body roll rate", "body pitch rate", "body yaw rate", "angle of attack", "sideslip angle"),
)

#: The paper aircraft's control surfaces, Sec. IV.A: u = [da1 da2 de1 de2 dr].  Every
#: other aircraft declares its own in its file (``Aircraft.surface_layout``); library
#: code takes the layout from the aircraft, never from here.
SURFACES = Layout(
    "u",
    ("da1", "da2", "de1", "de2", "dr"),
    ("rad",) * 5,
    ("left aileron", "right aileron", "left elevator", "right elevator", "rudder"),
)

#: Measurements used by the filters, Sec. IV.B: y = x.
MEASUREMENT = Layout(
    "y",
    FILTER_STATE.names,
    FILTER_STATE.units,
    tuple(f"measured {d}" for d in FILTER_STATE.descriptions),
)

#: The vane-less measurement set: body rates and the accelerometers' body specific forces
#: a_y, a_z (no a_x: thrust acts along body x and the filters do not know it).
VANELESS_MEASUREMENT = Layout(
    "y",
    ("p", "q", "r", "ay", "az"),
    ("rad/s", "rad/s", "rad/s", "m/s^2", "m/s^2"),
    ("measured body roll rate", "measured body pitch rate", "measured body yaw rate",
     "measured body y specific force", "measured body z specific force"),
)

#: The filters' measurement sets by name (``FdiSettings.measurement``).
MEASUREMENT_SETS = {"paper": MEASUREMENT, "vaneless": VANELESS_MEASUREMENT}

#: Known, measured signals entering the filters as inputs (not states).
AIRDATA = Layout("air", ("V",), ("m/s",), ("true airspeed V_T",))

#: Full 6-DOF rigid-body state (NED position, body velocity, Euler angles, body rates).
SIXDOF_STATE = Layout(
    "s",
    ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r"),
    ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s"),
    (
        "north position", "east position", "down position",
        "body x inertial velocity", "body y inertial velocity", "body z inertial velocity",
        "roll angle", "pitch angle", "yaw angle",
        "body roll rate", "body pitch rate", "body yaw rate",
    ),
)

#: Propulsion input of the 6-DOF model.
THRUST = Layout("T", ("thrust",), ("N",), ("thrust force along body x",))

#: Wind velocity in the NED frame (steady wind plus turbulence).
WIND = Layout("w", ("wn", "we", "wd"), ("m/s",) * 3, ("wind north", "wind east", "wind down"))

#: Angular velocity of the air (rotational gusts p_g, q_g, r_g) in the NED frame: the
#: aerodynamic rate damping sees the body rates minus it (see emmae.sim.wind).
GUST_RATES = Layout(
    "wr", ("wrn", "wre", "wrd"), ("rad/s",) * 3,
    ("gust angular velocity about north", "gust angular velocity about east", "gust angular velocity about down"),
)

#: The filters' rotational-gust states (``Registry(..., gusts=True)``): the body-axis angular
#: velocity of the air, which the aerodynamic damping sees as p - g_p, q - g_q, r - g_r.
GUST_STATE = Layout(
    "g", ("g_p", "g_q", "g_r"), ("rad/s",) * 3,
    ("rotational gust about body x", "rotational gust about body y", "rotational gust about body z"),
)

#: Virtual control of the allocator, Sec. XI: v = [C_L C_M C_N]_u.
VIRTUAL_CONTROL = Layout(
    "v",
    ("CL", "CM", "CN"),
    ("-", "-", "-"),
    ("control roll-moment coefficient", "control pitch-moment coefficient", "control yaw-moment coefficient"),
)


@dataclass(frozen=True)
class Blocks:
    """An ordered set of named blocks of a flat vector (e.g. the FDI state).

    Parameters
    ----------
    name : str
    blocks : sequence of (name, size)
    """

    name: str
    blocks: tuple[tuple[str, int], ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "blocks", tuple((str(n), int(s)) for n, s in self.blocks))
        names = [n for n, _ in self.blocks]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"blocks {self.name!r}: duplicate names in {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.blocks)

    def __len__(self) -> int:
        return sum(s for _, s in self.blocks)

    def __contains__(self, item: object) -> bool:
        return item in self.names

    def offset(self, name: str) -> int:
        o = 0
        for n, s in self.blocks:
            if n == name:
                return o
            o += s
        raise LayoutError(f"{name!r} is not a block of {self.name!r}; expected one of {', '.join(self.names)}")

    def size(self, name: str) -> int:
        self.offset(name)
        return dict(self.blocks)[name]

    def slice(self, name: str) -> slice:
        """The slice of block ``name`` in the flat vector."""
        o = self.offset(name)
        return slice(o, o + dict(self.blocks)[name])

    def split(self, vec) -> dict:
        """Map block names to the parts of ``vec`` (symbolic or numeric)."""
        n = vec.numel() if isinstance(vec, (ca.SX, ca.MX, ca.DM)) else np.shape(vec)[-1]
        if n != len(self):
            raise ConfigurationError(f"blocks {self.name!r} have {len(self)} entries, vector has {n}")
        return {b: vec[self.slice(b)] for b in self.names}

    def join(self, parts: Mapping[str, object]):
        """Symbolic vector of the blocks, in order, from a mapping naming each exactly."""
        missing = [n for n in self.names if n not in parts]
        extra = [k for k in parts if k not in self.names]
        if missing or extra:
            raise LayoutError(f"blocks {self.name!r}: missing {missing or 'nothing'}, unknown {extra or 'nothing'}")
        return ca.vertcat(*[parts[n] for n in self.names])
