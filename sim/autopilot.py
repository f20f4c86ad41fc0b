"""Cascaded nonlinear autopilot and waypoint guidance.

Inner loop (nonlinear dynamic inversion on the generated reduced model):
desired body angular accelerations, proportional on the rate error
e = omega_ref - omega plus an integral z,

    omega_dot_d = K e + z,    z' = K_i e + K_aw (omega_dot_achieved - omega_dot_d),

are turned into the virtual control v = [C_L C_M C_N]_u of Sec. XI,

    v = (qbar S diag(b, c, b))^-1 I (omega_dot_d - f_omega(x, 0, V)),

where f_omega(x, 0, V) is the rotational part of the generated
``<model>_nf_f`` with the surfaces at zero (Eqs. 4-7).  The integral z takes
up a moment the inversion does not know of (a stuck surface that the
allocator still believes it moves, a trim error); it is protected against
windup by back-calculation from what the allocator could deliver (the
previous step's achieved minus requested v, mapped through the same
inversion) and bounded by ``z_max``.  The whole control law
is one compiled CasADi function (:func:`control_law`); waypoint selection
stays in Python.  Middle loop: roll and
pitch attitude to body rates, with coordinated-turn feed-forward and
proportional-integral sideslip feedback on the yaw rate.  Outer loops: altitude (PI on pitch
attitude with climb-rate damping), airspeed (PI on throttle), heading (bank
angle), and line-of-sight waypoint guidance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from emmae.codegen import FastFunction, FunctionSet, compile_functions
from emmae.models import SIXDOF_STATE
from emmae.models.units import DEG



def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class AutopilotGains:
    """Loop gains (chosen for the default aircraft; rates in 1/s)."""

    K_rates: tuple = (12.0, 6.0, 3.0)
    K_rates_i: tuple = (18.0, 8.0, 0.0)  # [1/s^2] rate-error integrals into omega_dot_d (0: none on that axis;
                                         # yaw has the sideslip integral of the middle loop)
    K_aw: float = 5.0                   # [1/s] back-calculation anti-windup of the rate integrals
    z_max: float = 200.0                # [rad/s^2] bound of each rate integral (a safety net: the back-calculation bounds it first)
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
        dn, de = wp.north - north, wp.east - east
        if dn * dn + de * de < self.radius * self.radius and self.lap < self.laps:  # the compiled loop's test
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
        f = self._law = FastFunction(control_law(self.functions, self.gains, self.Ts))
        self._in = {n: f.arg(n) for n in f.name_in}
        self._v, self._thr, self._next = f.res("v"), f.res("throttle"), f.res("state_next")
        self._in["state"][:] = [self.trim.V, self.trim.throttle, self.trim.state[SIXDOF_STATE.index("theta")],
                                0.0, 0.0, 0.0, 0.0]
        self._in["v_shortfall"][:] = 0.0
        self.last_references = (self.V_ref, self.h_ref, self.psi_ref)

    @property
    def state(self) -> np.ndarray:
        """Controller states: filtered airspeed [m/s], throttle integrator, pitch integrator [rad],
        sideslip integral [rad s], rate integrals z [rad/s^2] (p, q, r)."""
        return self._in["state"]

    def references(self, north, east):
        """(airspeed [m/s], altitude [m], heading [rad]) to fly at this position; also kept
        as :attr:`last_references`."""
        if self.guidance is None:
            ref = (self.V_ref, self.h_ref, self.psi_ref)
        else:
            wp = self.guidance.target(north, east)
            ref = (wp.speed, wp.altitude, math.atan2(wp.east - east, wp.north - north))
        self.last_references = ref
        return ref

    def step(self, x, V_meas: float, nav, v_shortfall=None) -> tuple[np.ndarray, float]:
        """One control step.

        Parameters
        ----------
        x : array (5,)
            [p q r alpha beta] [rad/s, rad] (estimate or measurement).
        V_meas : float
            Measured airspeed [m/s].
        nav : tuple
            (phi, theta, psi, north, east, altitude, climb rate) [rad, m, m/s].
        v_shortfall : array (3,), optional
            What the allocator delivered of the previous step's v, minus v (``B delta - v``,
            :attr:`~emmae.allocation.AllocationResult.residual`) [-]: the anti-windup of the
            rate integrals.  Default zero (everything asked for was delivered).

        Returns
        -------
        (v, throttle) : (ndarray (3,), float)
        """
        phi, theta, psi, north, east, h, hdot = nav
        V_ref, h_ref, psi_ref = self.references(north, east)
        a = self._in
        if v_shortfall is None:
            a["v_shortfall"][:] = 0.0
        else:
            a["v_shortfall"][:] = v_shortfall
        a["x"][:] = x
        a["V_meas"][0] = V_meas
        att = a["att"]
        att[0], att[1], att[2] = phi, theta, wrap(psi_ref - psi)
        a["h"][0], a["hdot"][0], a["V_ref"][0], a["h_ref"][0] = h, hdot, V_ref, h_ref
        self._law.eval()
        a["state"][:] = self._next
        return self._v.copy(), float(self._thr[0])


def control_law(functions: FunctionSet, gains: AutopilotGains, Ts: float) -> ca.Function:
    """The autopilot of this module as one compiled CasADi function.

    Inputs ``(x, V_meas, attitude, h, hdot, V_ref, h_ref, state, v_shortfall)`` with
    attitude = (phi, theta, heading error) and v_shortfall the previous allocation's
    achieved minus requested v; outputs ``(v, throttle, state_next)``.
    The inversion uses the generated reduced model ``<model>_nf_f`` with the
    surfaces at zero.
    """
    ac = functions.aircraft
    k, dt = gains, Ts
    x, Vm, att = ca.SX.sym("x", 5), ca.SX.sym("V_meas"), ca.SX.sym("att", 3)
    h, hdot, V_ref, h_ref = (ca.SX.sym(n) for n in ("h", "hdot", "V_ref", "h_ref"))
    st, short = ca.SX.sym("state", 7), ca.SX.sym("v_shortfall", 3)
    V_f, thr_int, theta_int, beta_int, z = st[0], st[1], st[2], st[3], st[4:7]
    phi, theta, e_psi = att[0], att[1], att[2]
    V_f = V_f + (Vm - V_f) * dt / (k.V_filter + dt)
    V = ca.fmax(V_f, 10.0)
    # airspeed -> throttle (PI with anti-windup)
    eV = V_ref - V
    thr_raw = thr_int + k.K_V * eV
    thr_int = ca.if_else(ca.logic_and(thr_raw > 0, thr_raw < 1), thr_int + k.K_Vi * eV * dt, thr_int)
    thr = ca.fmin(ca.fmax(thr_raw, 0.0), 1.0)
    # altitude -> pitch attitude
    eh = h_ref - h
    th_raw = theta_int + k.K_h * eh - k.K_hd * hdot
    theta_int = ca.if_else(ca.fabs(th_raw) < k.theta_max, theta_int + k.K_hi * eh * dt, theta_int)
    theta_ref = ca.fmin(ca.fmax(th_raw, -k.theta_max), k.theta_max)
    # heading -> bank
    phi_ref = ca.fmin(ca.fmax(k.K_psi * e_psi, -k.phi_max), k.phi_max)
    # attitude -> body rates, coordinated turn, PI sideslip
    turn = ac.g / V * ca.sin(phi)
    p_ref = k.K_phi * (phi_ref - phi)
    q_ref = k.K_theta * (theta_ref - theta) * ca.cos(phi) + turn * ca.sin(phi) * ca.cos(theta)
    beta_int = ca.fmin(ca.fmax(beta_int + x[4] * dt, -0.5), 0.5)
    r_ref = turn * ca.cos(phi) * ca.cos(theta) + k.K_beta * x[4] + k.K_betai * beta_int
    # nonlinear dynamic inversion on the generated model
    reg = functions.registry
    x_nf = ca.vertcat(x, ca.SX.zeros(reg.shared_states - x.numel()))  # calm air: no rotational gust
    free = reg.function("nf_f")(x_nf, ca.SX.zeros(len(reg.surfaces)), V)[:3]
    e = ca.vertcat(p_ref, q_ref, r_ref) - x[:3]
    wdot = ca.DM(k.K_rates) * e + z - free
    gain_i = ca.DM(k.K_rates_i)
    qSl = 0.5 * ac.rho * ac.S * V * V * ca.DM([ac.b, ac.c, ac.b])
    v = (ca.DM(ac.inertia) @ wdot) / qSl
    # back-calculation: the angular acceleration the allocator could not deliver last step
    lost = ca.solve(ca.DM(ac.inertia), qSl * short)
    on = ca.DM([float(g != 0) for g in k.K_rates_i])  # no gain, no integral
    z = ca.fmin(ca.fmax(z + on * (gain_i * e + k.K_aw * lost) * dt, -k.z_max), k.z_max)
    law = ca.Function("autopilot", [x, Vm, att, h, hdot, V_ref, h_ref, st, short],
                      [v, thr, ca.vertcat(V_f, thr_int, theta_int, beta_int, z)],
                      ["x", "V_meas", "att", "h", "hdot", "V_ref", "h_ref", "state", "v_shortfall"],
                      ["v", "throttle", "state_next"])
    name = f"{ac.name}_autopilot"
    return list(compile_functions(name, [law]).values())[0]
