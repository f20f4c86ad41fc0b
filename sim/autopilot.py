"""Cascaded nonlinear autopilot and waypoint guidance.

Inner loop (nonlinear dynamic inversion on the generated reduced model):
desired body angular accelerations K (omega_ref - omega) are turned into the
virtual control v = [C_L C_M C_N]_u of Sec. XI,

    v = (qbar S diag(b, c, b))^-1 I (omega_dot_d - f_omega(x, 0, V)),

where f_omega(x, 0, V) is the rotational part of the generated
``<model>_nf_f`` with the surfaces at zero (Eqs. 4-7).  Middle loop: roll and
pitch attitude to body rates, with coordinated-turn feed-forward and
proportional-integral sideslip feedback on the yaw rate.  Outer loops: altitude (PI on pitch
attitude with climb-rate damping), airspeed (PI on throttle), heading (bank
angle), and line-of-sight waypoint guidance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emmae.codegen import FunctionSet

DEG = math.pi / 180


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class AutopilotGains:
    """Loop gains (chosen for the default aircraft; rates in 1/s)."""

    K_rates: tuple = (8.0, 6.0, 3.0)
    K_phi: float = 2.5
    K_theta: float = 2.0
    K_beta: float = 1.5
    K_betai: float = 0.5       # [1/s^2] sideslip integral: a stuck rudder cannot hide behind a steady sideslip
    K_h: float = 0.02          # [rad/m]
    K_hi: float = 0.002        # [rad/(m s)]
    K_hd: float = 0.03         # [rad/(m/s)]
    K_V: float = 0.08          # [1/(m/s)] throttle
    K_Vi: float = 0.03         # [1/(m s)]
    K_psi: float = 1.2         # [rad bank / rad heading error]
    phi_max: float = 35 * DEG
    theta_max: float = 20 * DEG
    V_filter: float = 1.0      # [s] time constant of the airspeed low-pass


@dataclass
class Waypoint:
    """A guidance target: NED position [m] (altitude positive up), airspeed [m/s]."""

    north: float
    east: float
    altitude: float
    speed: float


@dataclass
class Guidance:
    """Line-of-sight guidance through a closed list of waypoints, flown ``laps`` times.

    A waypoint is reached within ``radius`` [m]; after the last lap the
    aircraft keeps heading for the first waypoint.
    """

    waypoints: list
    laps: int = 2
    radius: float = 60.0
    index: int = 0
    lap: int = 0

    def target(self, north: float, east: float) -> Waypoint:
        wp = self.waypoints[self.index]
        if math.hypot(wp.north - north, wp.east - east) < self.radius and self.lap < self.laps:
            self.index += 1
            if self.index == len(self.waypoints):
                self.index = 0
                self.lap += 1
            wp = self.waypoints[self.index]
        return wp


@dataclass
class Autopilot:
    """Speed, altitude and attitude autopilot producing v = [C_L C_M C_N]_u and throttle.

    Parameters
    ----------
    functions : FunctionSet
    trim : emmae.models.Trim
        Initial trim (integrators start there).
    V_ref, h_ref, psi_ref : references when no guidance is given.
    guidance : Guidance, optional
    """

    functions: FunctionSet
    trim: object
    V_ref: float
    h_ref: float
    psi_ref: float = 0.0
    guidance: Guidance | None = None
    gains: AutopilotGains = field(default_factory=AutopilotGains)
    Ts: float = 0.01

    def __post_init__(self):
        ac = self.functions.aircraft
        self._f = self.functions.fast("nf_f")
        self._inertia = ac.inertia
        self._geo = np.array([ac.b, ac.c, ac.b])
        self._rhoS = 0.5 * ac.rho * ac.S
        self.theta_int = self.trim.state[7]
        self.beta_int = 0.0
        self.thr_int = self.trim.throttle
        self.V_f = self.trim.V
        self.g = ac.g
        self._K_rates = np.asarray(self.gains.K_rates, dtype=float)
        self._wref = np.zeros(3)

    def references(self, north, east):
        if self.guidance is None:
            return self.V_ref, self.h_ref, self.psi_ref
        wp = self.guidance.target(north, east)
        return wp.speed, wp.altitude, math.atan2(wp.east - east, wp.north - north)

    def step(self, x, V_meas: float, nav) -> tuple[np.ndarray, float]:
        """One control step.  ``x`` = [p q r alpha beta] (estimate or measurement),
        ``nav`` = (phi, theta, psi, north, east, altitude, climb rate)."""
        k, dt = self.gains, self.Ts
        phi, theta, psi, north, east, h, hdot = nav
        self.V_f += (V_meas - self.V_f) * dt / (k.V_filter + dt)
        V = max(self.V_f, 10.0)
        V_ref, h_ref, psi_ref = self.references(north, east)
        # airspeed -> throttle (PI with anti-windup)
        eV = V_ref - V
        thr = self.thr_int + k.K_V * eV
        if 0.0 < thr < 1.0:
            self.thr_int += k.K_Vi * eV * dt
        thr = min(max(thr, 0.0), 1.0)
        # altitude -> pitch attitude
        eh = h_ref - h
        theta_ref = self.theta_int + k.K_h * eh - k.K_hd * hdot
        if abs(theta_ref) < k.theta_max:
            self.theta_int += k.K_hi * eh * dt
        theta_ref = min(max(theta_ref, -k.theta_max), k.theta_max)
        # heading -> bank
        phi_ref = min(max(k.K_psi * wrap(psi_ref - psi), -k.phi_max), k.phi_max)
        # attitude -> body rates, coordinated turn
        turn = self.g / V * math.sin(phi)
        p_ref = k.K_phi * (phi_ref - phi)
        q_ref = k.K_theta * (theta_ref - theta) * math.cos(phi) + turn * math.sin(phi) * math.cos(theta)
        self.beta_int = min(max(self.beta_int + x[4] * dt, -0.5), 0.5)
        r_ref = turn * math.cos(phi) * math.cos(theta) + k.K_beta * x[4] + k.K_betai * self.beta_int
        # nonlinear dynamic inversion on the generated model
        a = self._f.args
        a[0][:] = x
        a[1][:] = 0.0
        a[2][0] = V
        self._f.eval()
        free = self._f.out[0][:3]
        w = self._wref
        w[0], w[1], w[2] = p_ref, q_ref, r_ref
        M = self._inertia @ (self._K_rates * (w - x[:3]) - free)
        return M / (self._rhoS * V * V * self._geo), thr
