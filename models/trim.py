"""Straight-level trim of the 6-DOF model (scipy root finding on CasADi functions)."""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from .aircraft import Aircraft
from .errors import EmmaeError
from .layout import SIXDOF_STATE
from .sixdof import SixDofModel


class TrimError(EmmaeError, RuntimeError):
    """No straight-level trim exists within the surface and throttle limits."""


@dataclass(frozen=True)
class Trim:
    """A straight-level, wings-level trim point.

    Attributes
    ----------
    V : airspeed [m/s];  alpha : angle of attack [rad];  elevator : the one
    deflection of the aircraft's trim surfaces (both elevators, both
    ruddervators) [rad];  thrust [N];  throttle [0-1];
    state : 6-DOF state (theta = alpha, heading north);  surfaces [rad].
    """

    V: float
    altitude: float
    alpha: float
    elevator: float
    thrust: float
    throttle: float
    state: np.ndarray
    surfaces: np.ndarray


def trim_straight_level(ac: Aircraft, V: float = 30.0, altitude: float = 100.0) -> Trim:
    """Trim for straight-level flight at airspeed ``V`` [m/s], no wind.

    Solves udot = wdot = qdot = 0 for (alpha, elevator, thrust) with the
    aircraft's trim surfaces (``trim = true`` in its file, e.g. both elevators)
    at one common deflection and the other surfaces at zero.
    """
    if not np.isfinite(V) or V <= 0:
        raise TrimError(f"airspeed must be positive and finite, got {V!r}")
    if not np.isfinite(altitude):
        raise TrimError(f"altitude must be finite, got {altitude!r}")
    model = SixDofModel(ac)
    f = ca.Function("f", [model.s, model.u, model.thrust, model.wind, model.gust], [model.f])
    surfaces = ac.surface_layout
    itrim = [surfaces.index(n) for n in ac.trim_surfaces]
    iu, iw, iq = SIXDOF_STATE.index("u"), SIXDOF_STATE.index("w"), SIXDOF_STATE.index("q")

    def build(v):
        alpha, de, thrust = v
        s = np.zeros(len(SIXDOF_STATE))
        s[SIXDOF_STATE.index("pd")] = -altitude
        s[iu], s[iw] = V * np.cos(alpha), V * np.sin(alpha)
        s[SIXDOF_STATE.index("theta")] = alpha
        u = np.zeros(len(surfaces))
        u[itrim] = de
        return s, u, thrust

    def residual(v):
        s, u, thrust = build(v)
        sd = np.asarray(f(s, u, thrust, np.zeros(3), np.zeros(3))).ravel()
        return np.array([sd[iu], sd[iw], sd[iq]])

    try:
        sol = least_squares(residual, x0=[0.05, 0.0, 0.3 * ac.thrust_max], xtol=1e-14, ftol=1e-14, gtol=1e-14)
    except ValueError as exc:  # the residuals overflow (an airspeed far outside the aircraft's)
        raise TrimError(f"no trim at V = {V} m/s: {exc}") from None
    if not sol.success or np.max(np.abs(sol.fun)) > 1e-8:
        raise TrimError(f"no trim at V = {V} m/s: residual {np.max(np.abs(sol.fun)):.3g}")
    s, u, thrust = build(sol.x)
    de = float(u[itrim[0]])
    inside = all(ac.surfaces[n].min <= de <= ac.surfaces[n].max for n in ac.trim_surfaces)
    if not inside or not (0 <= thrust <= ac.thrust_max):
        raise TrimError(
            f"trim at V = {V} m/s needs {'/'.join(ac.trim_surfaces)} at {np.degrees(de):.2f} deg and thrust "
            f"{thrust:.1f} N, outside the limits"
        )
    return Trim(V, altitude, float(sol.x[0]), de, float(thrust), float(thrust / ac.thrust_max), s, u)
