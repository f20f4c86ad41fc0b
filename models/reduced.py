"""The reduced filter model of Sec. IV.B: x = [p q r alpha beta], y = h(x).

Airspeed V_T is a measured, known input.  The rotational part is Eq. (4) with
the moments of :mod:`emmae.models.aero`; alpha and beta follow Eq. (8), the
paper's small-angle, wings-level approximation of the same wind-frame forces.

With ``gusts`` (not in the paper) the model also carries the rotational gusts
g = [g_p g_q g_r] (:data:`~emmae.models.layout.GUST_STATE`), the angular
velocity of the air in body axes: the moments see the air-relative rates
p - g_p, q - g_q, r - g_r, as the 6-DOF plant's do, and each gust is a
first-order Gauss-Markov process, g' = -g / tau, with the Dryden model's time
constants (MIL-F-8785C: tau = 4 b / (pi V) for g_p and g_q, 3 b / (pi V) for
g_r; q_g and r_g are in truth high-passed derivatives of the linear gusts, of
which this keeps the correlation time).  The filters' process noise gives them
their RMS (:class:`~emmae.codegen.fdi_settings.FdiSettings` ``gust_rms``).

Two measurement sets (:data:`~emmae.models.layout.MEASUREMENT_SETS`):

* ``"paper"``: y = x, rates and vanes (Sec. IV.B);
* ``"vaneless"``: y = [p q r a_y a_z], rates and the accelerometers' body
  specific forces, a_y = Y_b / m and a_z = Z_b / m from the same aerodynamic
  force as the 6-DOF plant (:func:`~emmae.models.aero.body_aero_force`).
  Thrust acts along body x, so a_y and a_z do not depend on it; a_x, which
  would, is not used.  Gravity is not in a specific force.
"""
from __future__ import annotations

import casadi as ca

from .aero import (
    body_aero_force, is_zero_term, moment_coefficients, moments, rotational_dynamics, surface_force_coefficients,
)
from .aircraft import Aircraft
from .errors import ConfigurationError
from .layout import AIRDATA, FILTER_STATE, GUST_STATE, MEASUREMENT_SETS


def reduced_dynamics(ac: Aircraft, x, u, V, g=None):
    """Right-hand side xdot = f(x, u, V), Eqs. (4)-(8).

    Parameters
    ----------
    ac : Aircraft
    x : filter state in :data:`FILTER_STATE` order
    u : surface deflections in the aircraft's surface order [rad]
    V : true airspeed [m/s]
    g : rotational gusts in :data:`GUST_STATE` order [rad/s], optional (none)
    """
    p, q, r, alpha, beta = (x[i] for i in range(5))
    if g is None:
        coeffs = moment_coefficients(ac, p, q, r, alpha, beta, V, u)
    else:
        coeffs = moment_coefficients(ac, p - g[0], q - g[1], r - g[2], alpha, beta, V, u)
    omega_dot = rotational_dynamics(ac, ca.vertcat(p, q, r), moments(ac, V, coeffs))
    a = ac.aero
    qbar = 0.5 * ac.rho * V**2
    _, dY, dZ = surface_force_coefficients(ac, u)
    cz = (a["CX1"] + a["CZ2"]) * alpha + a["CZ1"]
    alpha_dot = q + ac.g / V * (1 + qbar * ac.S / (ac.m * ac.g) * (cz if is_zero_term(dZ) else cz + dZ))
    if is_zero_term(dY):
        beta_dot = -r + qbar * ac.S * a["CY1"] / (ac.m * V) * beta
    else:
        beta_dot = -r + qbar * ac.S / (ac.m * V) * (a["CY1"] * beta + dY)
    return ca.vertcat(omega_dot, alpha_dot, beta_dot)


#: The Dryden model's rotational gusts (MIL-F-8785C): p_g, q_g and r_g are filtered with the corner
#: frequencies pi V / (c b) [rad/s], span b [m], these c [-]; the simulated turbulence
#: (:mod:`emmae.sim.wind`) and the filters' gust states (:func:`gust_time_constants`) share them.
DRYDEN_SPAN_FACTORS = (4, 4, 3)


def gust_time_constants(ac: Aircraft, V):
    """Correlation times c b / (pi V) [s] of the rotational gusts g_p, g_q, g_r at airspeed V [m/s]
    (Dryden, :data:`DRYDEN_SPAN_FACTORS`)."""
    return ca.vertcat(*[c * ac.b / (ca.pi * V) for c in DRYDEN_SPAN_FACTORS])


def measurement_model(ac: Aircraft, x, u, V, measurement: str = "paper"):
    """y = h(x, u, V) of a measurement set (see the module docstring)."""
    if measurement not in MEASUREMENT_SETS:
        raise ConfigurationError(f"measurement set must be one of {', '.join(MEASUREMENT_SETS)}, got {measurement!r}")
    if measurement == "paper":
        return ca.SX(x)
    F = body_aero_force(ac, x[3], x[4], V, u)
    return ca.vertcat(x[0], x[1], x[2], F[1] / ac.m, F[2] / ac.m)


#: Largest angle of attack or sideslip [rad] the vane-less filters start at (30 deg).
START_ANGLE_LIMIT = 0.5235987755982988


def state_from_measurement(ac: Aircraft, y, V, measurement: str = "paper", iterations: int = 6):
    """A filter state x with h(x, 0, V) = y, to start the filters from a measurement.

    ``"paper"``: x = y.  ``"vaneless"``: the rates from y; alpha and beta from
    a_y and a_z by Newton's method on h itself (from alpha = beta = 0, a fixed
    number of steps: the specific forces are nearly linear in both angles),
    limited to +-:data:`START_ANGLE_LIMIT` (a measurement no attitude of the
    model explains, e.g. a_z far beyond what the airspeed can lift, starts the
    filters at the limit, and they converge from there).
    """
    if measurement == "paper":
        return ca.SX(y) if not isinstance(y, ca.SX) else y
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    zeros = ca.SX.zeros(ac.n_surfaces)
    hab = measurement_model(ac, ca.vertcat(0, 0, 0, a, b), zeros, V, measurement)[3:]
    J = ca.jacobian(hab, ca.vertcat(a, b))
    ab = ca.vertcat(0, 0)
    for _ in range(iterations):
        r = ca.substitute(hab, ca.vertcat(a, b), ab) - y[3:]
        Jk = ca.substitute(J, ca.vertcat(a, b), ab)
        det = Jk[0, 0] * Jk[1, 1] - Jk[0, 1] * Jk[1, 0]
        ab = ab - ca.vertcat(Jk[1, 1] * r[0] - Jk[0, 1] * r[1], -Jk[1, 0] * r[0] + Jk[0, 0] * r[1]) / det
    ab = ca.fmin(ca.fmax(ab, -START_ANGLE_LIMIT), START_ANGLE_LIMIT)
    return ca.vertcat(y[0], y[1], y[2], ab)


class ReducedModel:
    """Symbolic reduced model of one aircraft (the single source of the filters).

    Parameters
    ----------
    ac : Aircraft
    measurement : {"paper", "vaneless"}
        The filters' measurement set (:data:`~emmae.models.layout.MEASUREMENT_SETS`).
    gusts : bool
        Whether the model carries the rotational gusts (module docstring).

    Attributes
    ----------
    x, u, V : casadi.SX
        Symbols of the state, the surface commands [rad] and the airspeed [m/s].
    g : casadi.SX
        Symbols of the rotational gusts [rad/s] (empty without ``gusts``).
    f : casadi.SX
        xdot = f(x, g, u, V).
    f_g : casadi.SX
        g' = -g / tau(V) (empty without ``gusts``).
    h : casadi.SX
        y = h(x, u, V) (x itself for the paper's set).
    output : Layout
        The measurement's layout.
    """

    state = FILTER_STATE
    known = AIRDATA

    def __init__(self, ac: Aircraft, measurement: str = "paper", gusts: bool = False):
        self.aircraft = ac
        self.inputs = ac.surface_layout
        self.measurement = measurement
        self.gusts = bool(gusts)
        self.x = FILTER_STATE.sym()
        self.u = self.inputs.sym()
        self.V = AIRDATA.sym()
        self.g = GUST_STATE.sym() if self.gusts else ca.SX(0, 1)
        self.f = reduced_dynamics(ac, self.x, self.u, self.V, self.g if self.gusts else None)
        self.f_g = -self.g / gust_time_constants(ac, self.V) if self.gusts else ca.SX(0, 1)
        self.h = measurement_model(ac, self.x, self.u, self.V, measurement)
        self.output = MEASUREMENT_SETS[measurement]
        p, q, r, alpha, beta = (self.x[i] for i in range(5))
        self.coefficients = ca.vertcat(*moment_coefficients(ac, p, q, r, alpha, beta, self.V, self.u))
