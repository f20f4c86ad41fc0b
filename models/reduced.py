"""The reduced filter model of Sec. IV.B: x = [p q r alpha beta], y = x.

Airspeed V_T is a measured, known input.  The rotational part is Eq. (4) with
the moments of :mod:`emmae.models.aero`; alpha and beta follow Eq. (8), the
paper's small-angle, wings-level approximation of the same wind-frame forces.
"""
from __future__ import annotations

import casadi as ca

from .aero import _is_zero, moment_coefficients, moments, rotational_dynamics, surface_force_coefficients
from .aircraft import Aircraft
from .layout import AIRDATA, FILTER_STATE, MEASUREMENT


def reduced_dynamics(ac: Aircraft, x, u, V):
    """Right-hand side xdot = f(x, u, V), Eqs. (4)-(8).

    Parameters
    ----------
    ac : Aircraft
    x : filter state in :data:`FILTER_STATE` order
    u : surface deflections in the aircraft's surface order [rad]
    V : true airspeed [m/s]
    """
    p, q, r, alpha, beta = (x[i] for i in range(5))
    coeffs = moment_coefficients(ac, p, q, r, alpha, beta, V, u)
    omega_dot = rotational_dynamics(ac, ca.vertcat(p, q, r), moments(ac, V, coeffs))
    a = ac.aero
    qbar = 0.5 * ac.rho * V**2
    _, dY, dZ = surface_force_coefficients(ac, u)
    cz = (a["CX1"] + a["CZ2"]) * alpha + a["CZ1"]
    alpha_dot = q + ac.g / V * (1 + qbar * ac.S / (ac.m * ac.g) * (cz if _is_zero(dZ) else cz + dZ))
    if _is_zero(dY):
        beta_dot = -r + qbar * ac.S * a["CY1"] / (ac.m * V) * beta
    else:
        beta_dot = -r + qbar * ac.S / (ac.m * V) * (a["CY1"] * beta + dY)
    return ca.vertcat(omega_dot, alpha_dot, beta_dot)


class ReducedModel:
    """Symbolic reduced model of one aircraft (the single source of the filters).

    Attributes
    ----------
    x, u, V : casadi.SX
        Symbols of the state, the surface commands [rad] and the airspeed [m/s].
    f : casadi.SX
        xdot = f(x, u, V).
    h : casadi.SX
        y = h(x) = x.
    """

    state = FILTER_STATE
    known = AIRDATA
    output = MEASUREMENT

    def __init__(self, ac: Aircraft):
        self.aircraft = ac
        self.inputs = ac.surface_layout
        self.x = FILTER_STATE.sym()
        self.u = self.inputs.sym()
        self.V = AIRDATA.sym()
        self.f = reduced_dynamics(ac, self.x, self.u, self.V)
        self.h = ca.SX(self.x)
        p, q, r, alpha, beta = (self.x[i] for i in range(5))
        self.coefficients = ca.vertcat(*moment_coefficients(ac, p, q, r, alpha, beta, self.V, self.u))
