"""The nonlinear 6-DOF rigid-body model: the truth plant of the simulation.

State :data:`SIXDOF_STATE` (NED position, body-axis inertial velocity, 3-2-1
Euler angles, body rates); inputs: surfaces [rad], thrust [N] along body x, the
wind velocity in NED [m/s] (:data:`WIND`) and the angular velocity of the air
in NED [rad/s] (:data:`GUST_RATES`, the rotational gusts).  Forces are the
wind-frame forces of Appendix A at the air-relative velocity, rotated to body
axes, plus thrust and gravity; moments and rotational dynamics are the shared
code of :mod:`emmae.models.aero` (Eqs. 4-7), the rate damping of the moments
at the air-relative rates omega - C_bn omega_g, the rigid-body rotation, the
Euler kinematics and the gyros at the inertial rates.  Euler angles are
singular at theta = +-90 deg; the simulation stops before that.
"""
from __future__ import annotations

import casadi as ca

from .aero import body_aero_force, body_from_wind, moment_coefficients, moments, rotational_dynamics  # noqa: F401
from .aircraft import Aircraft
from .layout import GUST_RATES, SIXDOF_STATE, THRUST, WIND


def body_from_ned(phi, theta, psi):
    """Rotation matrix C_bn taking NED vectors to body axes (3-2-1 Euler angles)."""
    cph, sph, cth, sth, cps, sps = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta), ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cth * cps, cth * sps, -sth),
        ca.horzcat(sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth),
        ca.horzcat(cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth),
    )


_EULER = SIXDOF_STATE.range("phi", "psi")
_VELOCITY = SIXDOF_STATE.range("u", "w")
_RATES = SIXDOF_STATE.range("p", "r")


def _euler(s):
    e = s[_EULER]
    return e[0], e[1], e[2]


def air_data(s, wind_ned):
    """Airspeed [m/s], angle of attack [rad] and sideslip [rad] of a 6-DOF state."""
    phi, theta, psi = _euler(s)
    v_air = s[_VELOCITY] - body_from_ned(phi, theta, psi) @ wind_ned
    V = ca.norm_2(v_air)
    alpha = ca.atan2(v_air[2], v_air[0])
    beta = ca.asin(v_air[1] / V)
    return V, alpha, beta


def ned_velocity(s):
    """Inertial velocity in NED [m/s] of a 6-DOF state (position kinematics)."""
    return body_from_ned(*_euler(s)).T @ s[_VELOCITY]


def sixdof_dynamics(ac: Aircraft, s, u, thrust, wind_ned, gust_rates_ned=None):
    """Right-hand side sdot of the 6-DOF model.

    Parameters
    ----------
    ac : Aircraft
    s : 6-DOF state (:data:`SIXDOF_STATE`)
    u : surface deflections in the aircraft's surface order [rad]
    thrust : [N]
    wind_ned : wind velocity in NED [m/s]
    gust_rates_ned : angular velocity of the air in NED [rad/s], optional (zero)
    """
    phi, theta, psi = _euler(s)
    vb = s[_VELOCITY]
    omega = s[_RATES]
    V, alpha, beta = air_data(s, wind_ned)
    F_aero = body_aero_force(ac, alpha, beta, V, u)
    C_bn = body_from_ned(phi, theta, psi)
    F_grav = C_bn @ ca.vertcat(0, 0, ac.m * ac.g)
    F = F_aero + F_grav + ca.vertcat(thrust, 0, 0)
    vb_dot = F / ac.m - ca.cross(omega, vb)
    omega_air = omega if gust_rates_ned is None else omega - C_bn @ gust_rates_ned
    coeffs = moment_coefficients(ac, omega_air[0], omega_air[1], omega_air[2], alpha, beta, V, u)
    omega_dot = rotational_dynamics(ac, omega, moments(ac, V, coeffs))
    euler_dot = ca.vertcat(
        omega[0] + (omega[1] * ca.sin(phi) + omega[2] * ca.cos(phi)) * ca.tan(theta),
        omega[1] * ca.cos(phi) - omega[2] * ca.sin(phi),
        (omega[1] * ca.sin(phi) + omega[2] * ca.cos(phi)) / ca.cos(theta),
    )
    return ca.vertcat(ned_velocity(s), vb_dot, euler_dot, omega_dot)


def specific_force(ac: Aircraft, s, u, thrust, wind_ned):
    """What body-fixed accelerometers at the CG measure [m/s^2]: (aerodynamic force + thrust) / m."""
    V, alpha, beta = air_data(s, wind_ned)
    return (body_aero_force(ac, alpha, beta, V, u) + ca.vertcat(thrust, 0, 0)) / ac.m


class SixDofModel:
    """Symbolic 6-DOF model of one aircraft.

    Attributes
    ----------
    s, u, thrust, wind, gust : casadi.SX
        Symbols of the state, surfaces [rad], thrust [N], NED wind [m/s] and
        NED angular velocity of the air [rad/s].
    f : casadi.SX
        sdot = f(s, u, thrust, wind, gust).
    airdata : casadi.SX
        [V, alpha, beta] of the state in the wind.
    specific_force : casadi.SX
        Body specific force [m/s^2] (:func:`specific_force`).
    v_ned : casadi.SX
        Inertial velocity in NED.
    """

    state = SIXDOF_STATE

    def __init__(self, ac: Aircraft):
        self.aircraft = ac
        self.s = SIXDOF_STATE.sym()
        self.inputs = ac.surface_layout
        self.u = self.inputs.sym()
        self.thrust = THRUST.sym()
        self.wind = WIND.sym()
        self.gust = GUST_RATES.sym()
        self.f = sixdof_dynamics(ac, self.s, self.u, self.thrust, self.wind, self.gust)
        self.airdata = ca.vertcat(*air_data(self.s, self.wind))
        self.v_ned = ned_velocity(self.s)
        self.specific_force = specific_force(ac, self.s, self.u, self.thrust, self.wind)
