"""The truth plant: 6-DOF rigid body (generated code), servos, faults, thrust lag."""
from __future__ import annotations

import math

import numpy as np

from emmae.codegen import fast_sum, FunctionSet
from emmae.models import SIXDOF_STATE

from .errors import AirspeedTooLowError, AttitudeLimitError, GroundContactError, NonFiniteStateError, SimulationError
from .faults import FaultSchedule


_DOWN, _THETA = SIXDOF_STATE.index("pd"), SIXDOF_STATE.index("theta")


def check_state(state, t: float, theta_max: float, on_ground: bool = False) -> None:
    """The documented stops after a step to ``t`` [s], for every plant: a non-finite state
    (:class:`NonFiniteStateError`), the ground (altitude 0 m, or ``on_ground`` when the plant has
    its own contact model: :class:`GroundContactError`), the pitch guard ``theta_max`` [rad]
    (:class:`AttitudeLimitError`)."""
    if not math.isfinite(fast_sum(state)):
        raise NonFiniteStateError(f"non-finite state at t = {t:.3f} s")
    if on_ground or state[_DOWN] >= 0.0:
        raise GroundContactError(f"ground contact at t = {t:.3f} s")
    if abs(state[_THETA]) > theta_max:
        raise AttitudeLimitError(f"pitch angle beyond {math.degrees(theta_max):.0f} deg at t = {t:.3f} s")


def check_airspeed(V: float, t: float, V_min: float) -> None:
    """Stop (:class:`AirspeedTooLowError`) when the airspeed ``V`` [m/s] at ``t`` [s] is below ``V_min``."""
    if V < V_min:
        raise AirspeedTooLowError(f"airspeed {V:.2f} m/s below {V_min} m/s at t = {t:.3f} s")


#: What a fault does to its surface over one step (:func:`fault_effect`): the codes of both
#: engines of the closed loop (this module's :class:`Actuators` and ``templates/emmae_loop.c``).
HEALTHY, LOCK_HERE, LOCK_AT, SET, RUN_TO, WITH_ALPHA, SCALE = range(7)


def fault_effect(f, i: int, t_end: float, dt: float, lower, upper, rate) -> tuple:
    """``(code, a, b)``: what fault ``f`` of surface ``i`` does over the step that ends at ``t_end`` [s].

    LOCK_HERE: held where it is when the fault starts; LOCK_AT: held at ``a`` [rad] (both keep the
    value of the fault's first step until the surface is healthy again); SET: at ``a`` [rad];
    RUN_TO: towards ``a`` [rad] at most ``b`` [rad] a step; WITH_ALPHA: ``a + b alpha``; SCALE: ``a``
    times the healthy servo's position.  Every position is then clipped to the surface's limits.
    """
    if f.kind == "lock":
        return (LOCK_HERE, 0.0, 0.0) if f.value is None else (LOCK_AT, f.value, 0.0)
    if f.kind == "hardover":
        return RUN_TO, (upper[i] if f.direction > 0 else lower[i]), rate[i] * dt
    if f.kind == "float_square":
        phase = ((t_end - f.start) / f.period) % 1.0
        return SET, (f.high if phase < 0.5 else f.low), 0.0
    if f.kind == "float_sine":
        return SET, f.offset + f.amplitude * math.sin(2 * math.pi * (t_end - f.start) / f.period), 0.0
    if f.kind == "float_alpha":
        return WITH_ALPHA, f.offset, f.gain
    return SCALE, f.factor, 0.0


class Actuators:
    """The aircraft's servos: first-order lag, rate limit, position limit, and their faults.

    ``step(cmd, t, dt, alpha)`` moves the servos over [t, t + dt]; ``position``
    is the true deflection acting on the aircraft [rad].
    """

    def __init__(self, aircraft, faults: FaultSchedule | None = None):
        self.lower, self.upper = aircraft.surface_min, aircraft.surface_max
        self.rate, self.tau = aircraft.surface_rate, aircraft.surface_tau
        self.faults = faults or FaultSchedule()
        surfaces = aircraft.surface_layout
        self.faults.check(surfaces)
        self._index = {f: f.index_in(surfaces) for f in self.faults}
        self.servo = np.zeros(len(surfaces))     # healthy servo state
        self.position = np.zeros(len(surfaces))  # true surface deflection
        self._locked: dict[int, float] = {}
        self._faulty: set[int] = set()
        self._dt = None

    def reset(self, position) -> None:
        self.servo[:] = position
        self.position[:] = position
        self._locked.clear()
        self._faulty = set()

    def schedule(self, t_end, dt: float) -> tuple:
        """``(code, a, b)`` of :func:`fault_effect` for steps ending at ``t_end`` [s] (arrays of shape
        (len(t_end), N); code HEALTHY where no fault is active): the compiled loop's fault inputs."""
        t_end = np.asarray(t_end, dtype=float)
        shape = (len(t_end), len(self.lower))
        code, a, b = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        for f in self.faults:
            i = self._index[f]
            on = np.flatnonzero((f.start <= t_end) & (t_end < f.end))
            if not on.size:
                continue
            if f.kind in ("float_square", "float_sine"):  # the value changes with time
                for r in on:
                    code[r, i], a[r, i], b[r, i] = fault_effect(f, i, float(t_end[r]), dt, self.lower, self.upper,
                                                                self.rate)
            else:
                code[on, i], a[on, i], b[on, i] = fault_effect(f, i, float(t_end[on[0]]), dt, self.lower,
                                                               self.upper, self.rate)
        return code, a, b

    def step(self, cmd, t: float, dt: float, alpha: float) -> None:
        if dt != self._dt:
            self._lag = 1.0 - np.exp(-dt / self.tau)
            self._max_step = self.rate * dt
            self._dt = dt
        lo, hi = self.lower, self.upper
        cmd = np.minimum(np.maximum(cmd, lo), hi)
        # exact first-order lag over dt, then the rate limit
        step = np.minimum(np.maximum((cmd - self.servo) * self._lag, -self._max_step), self._max_step)
        self.servo = np.minimum(np.maximum(self.servo + step, lo), hi)
        if not self.faults.faults:
            self.position = self.servo.copy()
            return
        pos = self.servo.copy()
        t_end = t + dt
        active = set()
        for f in self.faults.active(t_end):
            i = self._index[f]
            active.add(i)
            code, a, b = fault_effect(f, i, t_end, dt, self.lower, self.upper, self.rate)
            if code == LOCK_HERE or code == LOCK_AT:
                if i not in self._locked:
                    self._locked[i] = self.position[i] if code == LOCK_HERE else a
                pos[i] = self._locked[i]
            elif code == RUN_TO:
                pos[i] = self.position[i] + np.clip(a - self.position[i], -b, b)
            elif code == SET:
                pos[i] = a
            elif code == WITH_ALPHA:
                pos[i] = a + b * alpha
            elif code == SCALE:
                pos[i] = a * self.servo[i]
            pos[i] = min(max(pos[i], self.lower[i]), self.upper[i])
        for i in self._faulty - active:  # recovered: the servo resumes from where the surface is
            self._locked.pop(i, None)
            self.servo[i] = pos[i] = self.position[i]
        self._faulty = active
        self.position = pos


class Plant:
    """6-DOF aircraft integrated with the generated RK4 (or Euler) step.

    Parameters
    ----------
    functions : FunctionSet
    integrator : {"rk4", "euler"}
    substeps : int
        Integration steps per control period.
    V_min : float
        Airspeed [m/s] below which the run stops with :class:`AirspeedTooLowError`.
    theta_max : float
        Pitch angle [rad] beyond which the run stops with :class:`AttitudeLimitError`.

    The run also stops, with :class:`GroundContactError`, when the altitude reaches 0 m
    (the ground: scenario altitudes are above ground level), and with
    :class:`NonFiniteStateError` when the state stops being finite.
    """

    def __init__(self, functions: FunctionSet, faults=None, integrator: str = "rk4", substeps: int = 1,
                 V_min: float = 8.0, theta_max: float = math.radians(80)):
        if integrator not in ("rk4", "euler"):
            raise SimulationError(f"integrator must be 'rk4' or 'euler', got {integrator!r}")
        if substeps < 1:
            raise SimulationError("substeps must be >= 1")
        ac = functions.aircraft
        self.aircraft = ac
        self.actuators = Actuators(ac, faults)
        self._step = functions.fast(f"sixdof_{integrator}")
        self._air = functions.fast("sixdof_airdata")
        self._functions = functions
        self._accel = None
        self.substeps = substeps
        self.V_min = V_min
        self.theta_max = theta_max
        self.state = np.zeros(len(SIXDOF_STATE))
        self.thrust = 0.0

    def reset(self, state, surfaces, thrust) -> None:
        self.state = np.array(state, dtype=float)
        self.actuators.reset(surfaces)
        self.thrust = float(thrust)

    def airdata(self, wind_ned) -> np.ndarray:
        """[V, alpha, beta] of the current state; ``ned_velocity`` is updated by the same call."""
        a = self._air.args
        a[0][:] = self.state
        a[1][:] = wind_ned
        self._air.eval()
        return self._air.out[0]

    @property
    def ned_velocity(self) -> np.ndarray:
        """Inertial velocity in NED [m/s] at the last :meth:`airdata` call."""
        return self._air.out[1]

    def specific_force(self, wind_ned) -> np.ndarray:
        """Body specific force [m/s^2] of the current state, surfaces and thrust (accelerometers at the CG;
        the vane-less functions' ``sixdof_specific_force``)."""
        if self._accel is None:
            if "sixdof_specific_force" not in self._functions:
                raise SimulationError("the specific force is generated with the vane-less measurement set: "
                                      "FunctionSet(..., measurement='vaneless')")
            self._accel = self._functions.fast("sixdof_specific_force")
        a = self._accel.args
        a[0][:] = self.state
        a[1][:] = self.actuators.position
        a[2][0] = self.thrust
        a[3][:] = wind_ned
        self._accel.eval()
        return self._accel.out[0]

    def step(self, t: float, dt: float, surface_cmd, throttle: float, wind_ned, alpha: float,
             gust_rates_ned=None) -> None:
        """Advance by ``dt`` with the commands issued at ``t`` (servo and thrust dynamics included).

        ``wind_ned`` [m/s] and ``gust_rates_ned`` [rad/s] (the angular velocity of the air, zero when
        None) are held over the step; ``alpha`` [rad] is the angle of attack at ``t`` (for surfaces
        floating with the flow).
        """
        self.actuators.step(surface_cmd, t, dt, alpha)
        ac = self.aircraft
        T_cmd = min(max(throttle, 0.0), 1.0) * ac.thrust_max
        self.thrust += (T_cmd - self.thrust) * (1.0 - math.exp(-dt / ac.thrust_tau))
        f = self._step
        a = f.args
        a[1][:] = self.actuators.position
        a[2][0] = self.thrust
        a[3][:] = wind_ned
        if gust_rates_ned is None:
            a[4].fill(0.0)
        else:
            a[4][:] = gust_rates_ned
        a[5][0] = dt / self.substeps
        s = self.state
        for _ in range(self.substeps):
            a[0][:] = s
            f.eval()
            s = f.out[0].copy()
        if math.isfinite(fast_sum(s)):
            self.state = s
        check_state(s, t + dt, self.theta_max)

    def check_airspeed(self, V: float, t: float) -> None:
        """Stop (AirspeedTooLowError) when the airspeed [m/s] at ``t`` is below ``V_min``."""
        check_airspeed(V, t, self.V_min)
