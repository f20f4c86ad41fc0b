"""Aerodynamic coefficients, forces and moments, and the rotational dynamics.

These functions are the *only* place where the aircraft's aerodynamics and
rigid-body rotation are written.  The reduced filter model
(:mod:`emmae.models.reduced`) and the 6-DOF truth plant
(:mod:`emmae.models.sixdof`) both call them.  They accept CasADi expressions
(and plain floats) and return CasADi expressions.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .aircraft import Aircraft
from .layout import SURFACES


def moment_coefficients(ac: Aircraft, p, q, r, alpha, beta, V, u):
    """Roll, pitch and yaw moment coefficients, Eqs. (6)-(7).

    Parameters
    ----------
    ac : Aircraft
    p, q, r : body rates [rad/s]
    alpha, beta : angle of attack and sideslip [rad]
    V : true airspeed [m/s]
    u : surface deflections in :data:`SURFACES` order [rad]

    Returns
    -------
    CL, CM, CN : dimensionless coefficients (CasADi expressions)
    """
    a = ac.aero
    ph = ac.b * p / (2 * V)  # p~, Eq. (7)
    qh = ac.c * q / (2 * V)  # q~
    rh = ac.b * r / (2 * V)  # r~
    d = {s: u[i] for i, s in enumerate(SURFACES)}
    CL = sum(a[f"CL_{s}"] * d[s] for s in SURFACES) + a["CL_p"] * ph + a["CL_r"] * rh + a["CL_beta"] * beta
    CM = (
        a["CM_0"]
        + sum(a[f"CM_{s}"] * d[s] for s in SURFACES)
        + a["CM_q"] * qh
        + a["CM_alpha"] * alpha
    )
    CN = sum(a[f"CN_{s}"] * d[s] for s in SURFACES) + a["CN_p"] * ph + a["CN_r"] * rh + a["CN_beta"] * beta
    return CL, CM, CN


def moments(ac: Aircraft, V, coefficients):
    """Body-axis aerodynamic moments L, M, N [N m] from their coefficients, Eq. (5)."""
    qbar = 0.5 * ac.rho * V**2
    CL, CM, CN = coefficients
    return ca.vertcat(qbar * ac.S * ac.b * CL, qbar * ac.S * ac.c * CM, qbar * ac.S * ac.b * CN)


def wind_force_coefficients(ac: Aircraft, alpha, beta):
    """Force coefficients in the wind frame, Appendix A.

    Returns
    -------
    CX, CY, CZ : X along the air-relative velocity (negative is drag), Z negative
        is lift.
    """
    a = ac.aero
    CX = a["CX1"] + a["CX2"] * alpha + a["CX3"] * alpha**2 + a["CX4"] * beta**2
    CY = a["CY1"] * beta
    CZ = a["CZ1"] + a["CZ2"] * alpha
    return CX, CY, CZ


def rotational_dynamics(ac: Aircraft, omega, LMN):
    """Body angular acceleration [rad/s^2], Eq. (4): I^-1 (M - omega x I omega)."""
    inertia = ca.DM(ac.inertia)
    inertia_inv = ca.DM(np.linalg.inv(ac.inertia))
    return inertia_inv @ (LMN - ca.cross(omega, inertia @ omega))
