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


def moment_coefficients(ac: Aircraft, p, q, r, alpha, beta, V, u):
    """Roll, pitch and yaw moment coefficients, Eqs. (6)-(7).

    Parameters
    ----------
    ac : Aircraft
    p, q, r : body rates [rad/s]
    alpha, beta : angle of attack and sideslip [rad]
    V : true airspeed [m/s]
    u : surface deflections in the aircraft's surface order [rad]

    Returns
    -------
    CL, CM, CN : dimensionless coefficients (CasADi expressions)
    """
    a = ac.aero
    ph = ac.b * p / (2 * V)  # p~, Eq. (7)
    qh = ac.c * q / (2 * V)  # q~
    rh = ac.b * r / (2 * V)  # r~
    surf = list(ac.surfaces.values())
    CL = sum(v.CL * u[i] for i, v in enumerate(surf)) + a["CL_p"] * ph + a["CL_r"] * rh + a["CL_beta"] * beta
    CM = (
        a["CM_0"]
        + sum(v.CM * u[i] for i, v in enumerate(surf))
        + a["CM_q"] * qh
        + a["CM_alpha"] * alpha
    )
    CN = sum(v.CN * u[i] for i, v in enumerate(surf)) + a["CN_p"] * ph + a["CN_r"] * rh + a["CN_beta"] * beta
    return CL, CM, CN


def moments(ac: Aircraft, V, coefficients):
    """Body-axis aerodynamic moments L, M, N [N m] from their coefficients, Eq. (5)."""
    qbar = 0.5 * ac.rho * V**2
    CL, CM, CN = coefficients
    return ca.vertcat(qbar * ac.S * ac.b * CL, qbar * ac.S * ac.c * CM, qbar * ac.S * ac.b * CN)


def surface_force_coefficients(ac: Aircraft, u):
    """The surfaces' terms of the wind-frame force coefficients: sum of C*_delta delta [-].

    Zero (as plain floats, adding nothing to an expression) for surfaces whose
    file gives no force effectiveness, as the paper's aircraft.
    """
    out = []
    for c in ("CX", "CY", "CZ"):
        terms = [getattr(v, c) * u[i] for i, v in enumerate(ac.surfaces.values()) if getattr(v, c) != 0]
        out.append(sum(terms[1:], terms[0]) if terms else 0.0)
    return tuple(out)


def wind_force_coefficients(ac: Aircraft, alpha, beta, u=None):
    """Force coefficients in the wind frame, Appendix A, plus the surfaces' force terms
    (:func:`surface_force_coefficients`) when ``u`` is given.

    Returns
    -------
    CX, CY, CZ : X along the air-relative velocity (negative is drag), Z negative
        is lift.
    """
    a = ac.aero
    CX = a["CX1"] + a["CX2"] * alpha + a["CX3"] * alpha**2 + a["CX4"] * beta**2
    CY = a["CY1"] * beta
    CZ = a["CZ1"] + a["CZ2"] * alpha
    if u is not None:
        CX, CY, CZ = (c if is_zero_term(d) else c + d for c, d in zip((CX, CY, CZ), surface_force_coefficients(ac, u)))
    return CX, CY, CZ


def is_zero_term(d) -> bool:
    """Whether a term of :func:`surface_force_coefficients` is the plain 0.0 of no surface force
    (then it is left out of the expression, so an aircraft without surface forces gets the same graph)."""
    return isinstance(d, float) and d == 0.0


def body_from_wind(alpha, beta):
    """Rotation matrix C_bw taking wind-frame vectors to body axes."""
    ca_, sa, cb, sb = ca.cos(alpha), ca.sin(alpha), ca.cos(beta), ca.sin(beta)
    return ca.vertcat(
        ca.horzcat(ca_ * cb, -ca_ * sb, -sa),
        ca.horzcat(sb, cb, 0),
        ca.horzcat(sa * cb, -sa * sb, ca_),
    )


def body_aero_force(ac: Aircraft, alpha, beta, V, u):
    """Aerodynamic force in body axes [N]: the wind-frame forces of Appendix A rotated by C_bw.

    The 6-DOF plant's force and the vane-less filters' accelerometer model
    (:mod:`emmae.models.reduced`) are both this expression.
    """
    qbar = 0.5 * ac.rho * V**2
    CX, CY, CZ = wind_force_coefficients(ac, alpha, beta, u)
    return body_from_wind(alpha, beta) @ (qbar * ac.S * ca.vertcat(CX, CY, CZ))


def rotational_dynamics(ac: Aircraft, omega, LMN):
    """Body angular acceleration [rad/s^2], Eq. (4): I^-1 (M - omega x I omega)."""
    inertia = ca.DM(ac.inertia)
    inertia_inv = ca.DM(np.linalg.inv(ac.inertia))
    return inertia_inv @ (LMN - ca.cross(omega, inertia @ omega))
