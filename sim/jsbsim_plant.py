"""JSBSim as a second truth plant: the same aircraft, flown by an independent flight-dynamics engine.

:class:`JsbsimPlant` has the interface :class:`~emmae.sim.simulation.Simulation`
uses of :class:`~emmae.sim.plant.Plant` (``reset``, ``airdata``,
``ned_velocity``, ``step``, ``check_airspeed``, ``state``, ``actuators``,
``thrust``).  The aircraft is exported with
:func:`emmae.models.jsbsim_export.export_jsbsim` into a temporary JSBSim root
directory and flown by ``jsbsim.FGFDMExec``; JSBSim integrates its own
equations of motion (its round, here non-rotating, planet; quaternion attitude;
its integrators) from the exported aerodynamics.  What stays in Python, shared
with emmae's plant: the servos and their faults (:class:`Actuators`), the thrust
lag, and emmae's wind (steady wind plus Dryden turbulence in NED, passed to
JSBSim as ``atmosphere/wind-{north,east,down}-fps`` and held over each step).

With ``turbulence="light"|"moderate"|"severe"`` the plant switches on JSBSim's
own turbulence instead (``atmosphere/turb-type`` 3, MIL-F-8785C as written in
MIL-STD-1797A, with its rotational gusts ``velocities/{p,q,r}-aero-rad_sec``);
the simulation then gives emmae's wind model no turbulence
(``simulation.turbulence_model = "jsbsim"``).

The state is read back in emmae's :data:`~emmae.models.SIXDOF_STATE` layout:
north and east from latitude and longitude on the sphere, down = -altitude,
body velocity relative to the ground (the planet does not rotate: inertial),
Euler angles (psi unwrapped: continuous, as emmae integrates it) and body rates.
"""
from __future__ import annotations

import math
import shutil
import tempfile

import numpy as np

from emmae.models import SIXDOF_STATE
from emmae.models.jsbsim_export import (
    FT, LBF, PLANET_RADIUS, THRUST_PROPERTY, command_property, export_jsbsim, gust_rate_property,
)

from .errors import JsbsimModelError, JsbsimUnavailableError, NonFiniteStateError, SimulationError
from .plant import Actuators, check_airspeed, check_state

#: JSBSim's MIL-F-8785C turbulence: probability-of-exceedance index of each intensity (3: light, 4:
#: moderate, 6: severe, JSBSim's table) and the wind speed at 20 ft [kn] (15, 30, 45, as sim/wind.py).
JSBSIM_TURBULENCE = {"light": (3, 15.0), "moderate": (4, 30.0), "severe": (6, 45.0)}
KNOT = 0.514444  # [m/s]
#: JSBSim integrator of each state group: 4 = Adams-Bashforth 3 (JSBSim's eIntegrateType).
INTEGRATOR = 4

_STATE = [("velocities/u-fps", FT), ("velocities/v-fps", FT), ("velocities/w-fps", FT),
          ("attitude/phi-rad", 1.0), ("attitude/theta-rad", 1.0), ("attitude/psi-rad", 1.0),
          ("velocities/p-rad_sec", 1.0), ("velocities/q-rad_sec", 1.0), ("velocities/r-rad_sec", 1.0)]
_PN, _PE, _PD = (SIXDOF_STATE.index(n) for n in ("pn", "pe", "pd"))
_U, _PSI = SIXDOF_STATE.index("u"), SIXDOF_STATE.index("psi")
_WIND = ("atmosphere/wind-north-fps", "atmosphere/wind-east-fps", "atmosphere/wind-down-fps")
_TOTAL_WIND = ("atmosphere/total-wind-north-fps", "atmosphere/total-wind-east-fps", "atmosphere/total-wind-down-fps")


def import_jsbsim():
    """The ``jsbsim`` module, or :class:`JsbsimUnavailableError` naming the extra that installs it."""
    try:
        import jsbsim
    except ImportError:
        raise JsbsimUnavailableError(
            'simulation.plant = "jsbsim" needs the jsbsim package: pip install "emmae[jsbsim]"') from None
    return jsbsim


def load_fdm(root_dir, name: str):
    """A ``jsbsim.FGFDMExec`` on the JSBSim root directory ``root_dir`` with the aircraft ``name`` loaded.

    Raises
    ------
    JsbsimUnavailableError
        The jsbsim package is not installed.
    JsbsimModelError
        JSBSim does not load the aircraft (malformed or incomplete definition).
    """
    jsbsim = import_jsbsim()
    jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
    messages: list[str] = []
    previous = None
    if hasattr(jsbsim, "set_logger"):  # JSBSim >= 1.3: collect its messages for the error (none on stdout)
        previous = jsbsim.get_logger()
        jsbsim.set_logger(_collector(jsbsim, messages))
    try:
        fdm = jsbsim.FGFDMExec(str(root_dir))
        fdm.set_debug_level(0)
        try:
            loaded = fdm.load_model(name)
        except Exception as exc:  # JSBSim raises its own errors (jsbsim.BaseError) on a malformed file
            messages.append(str(exc))
            loaded = False
    finally:
        if previous is not None:
            jsbsim.set_logger(previous)
    if not loaded:
        why = "; ".join(dict.fromkeys(" ".join(m.split()) for m in messages if m.strip())) or "no reason given"
        raise JsbsimModelError(f"JSBSim refused the aircraft {name!r}: {why}")
    return fdm


def _collector(jsbsim, messages: list):
    """A ``jsbsim.FGLogger`` appending each record's text to ``messages``."""

    class Collector(jsbsim.FGLogger):
        def __init__(self):
            super().__init__()
            self._parts: list[str] = []

        def set_level(self, level) -> None:
            self._parts = []

        def file_location(self, filename, line) -> None:
            self._parts.append(f"{filename}:{line}: ")

        def message(self, message) -> None:
            self._parts.append(message)

        def format(self, format) -> None:
            pass

        def flush(self) -> None:
            text = "".join(self._parts).strip()
            if text:
                messages.append(text)
            self._parts = []

    return Collector()


_AIR = None


def _air_function():
    """[V alpha beta], the NED velocity and C_bn of a 6-DOF state in a NED wind, from the model's
    own :func:`emmae.models.sixdof.air_data` (built once per process, evaluated by CasADi)."""
    global _AIR
    if _AIR is None:
        import casadi as ca

        from emmae.models.sixdof import air_data, body_from_ned, ned_velocity

        st, w = SIXDOF_STATE.sym(), ca.SX.sym("wind", 3)
        e = st[SIXDOF_STATE.range("phi", "psi")]
        _AIR = ca.Function("jsbsim_airdata", [st, w],
                           [ca.vertcat(*air_data(st, w)), ned_velocity(st), body_from_ned(e[0], e[1], e[2])])
    return _AIR


class JsbsimPlant:
    """The 6-DOF aircraft flown by JSBSim, with emmae's servos, faults and thrust lag.

    Parameters
    ----------
    aircraft : Aircraft
    faults : FaultSchedule, optional
    substeps : int
        JSBSim frames per control period (JSBSim's dt = dt / substeps).
    V_min : float
        Airspeed [m/s] below which the run stops with :class:`AirspeedTooLowError`.
    theta_max : float
        Pitch angle [rad] beyond which the run stops with :class:`AttitudeLimitError`.
        As :class:`Plant`, the run also stops with :class:`GroundContactError` at 0 m of
        altitude and with :class:`NonFiniteStateError` when the state stops being finite.
    turbulence : {"none", "light", "moderate", "severe"}
        JSBSim's own turbulence (on top of the wind given to :meth:`step`).
    seed : int
        Seed of JSBSim's random numbers (its turbulence).

    Raises
    ------
    JsbsimUnavailableError
        The jsbsim package is not installed.
    JsbsimModelError
        JSBSim does not load the exported aircraft.
    """

    def __init__(self, aircraft, faults=None, substeps: int = 10, V_min: float = 8.0,
                 theta_max: float = math.radians(80), turbulence: str = "none", seed: int = 0):
        if substeps < 1:
            raise SimulationError("substeps must be >= 1")
        if turbulence != "none" and turbulence not in JSBSIM_TURBULENCE:
            raise SimulationError(f"JSBSim turbulence must be none, light, moderate or severe, got {turbulence!r}")
        self.aircraft = aircraft
        self.actuators = Actuators(aircraft, faults)
        self.substeps = substeps
        self.V_min = V_min
        self.theta_max = theta_max
        self.turbulence = turbulence
        self.state = np.zeros(len(SIXDOF_STATE))
        self.thrust = 0.0
        self._ned_velocity = np.zeros(3)
        root = tempfile.mkdtemp(prefix="emmae-jsbsim-")
        try:
            export_jsbsim(aircraft, root)
            fdm = load_fdm(root, aircraft.name)
        finally:
            shutil.rmtree(root, ignore_errors=True)  # JSBSim has read everything it needs
        self.fdm = fdm
        fdm["simulation/gravity-model"] = 0  # central gravity of the spherical planet (see the export)
        for group in ("rate/rotational", "rate/translational", "position/rotational", "position/translational"):
            fdm[f"simulation/integrator/{group}"] = INTEGRATOR
        if turbulence != "none":
            severity, w20_kn = JSBSIM_TURBULENCE[turbulence]
            fdm["simulation/randomseed"] = int(seed) % 2**31
            fdm["atmosphere/turb-type"] = 3  # ttMilspec
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_kn * KNOT / FT
            fdm["atmosphere/turbulence/milspec/severity"] = severity
        self._dt = None
        self._origin = (0.0, 0.0)
        self._radius = PLANET_RADIUS
        self._wind = np.zeros(3)

    # -- state ------------------------------------------------------------------------------------
    def _read_state(self) -> None:
        fdm, s = self.fdm, self.state
        h = fdm["position/h-sl-ft"] * FT
        lat, lon = fdm["position/lat-gc-rad"], fdm["position/long-gc-rad"]
        s[_PN] = self._origin[0] + lat * self._radius                  # north [m]: arc length on the sphere
        s[_PE] = self._origin[1] + lon * self._radius * math.cos(lat)  # east [m]
        s[_PD] = -h                                                    # down [m]
        psi_prev = s[_PSI]
        for i, (prop, scale) in enumerate(_STATE):
            s[_U + i] = fdm[prop] * scale
        if not math.isfinite(float(np.sum(s))):
            return
        # JSBSim's psi is in [0, 2 pi): unwrap it next to the previous value, as emmae integrates it
        s[_PSI] += 2 * math.pi * round((psi_prev - s[_PSI]) / (2 * math.pi))

    def reset(self, state, surfaces, thrust) -> None:
        """Start at ``state`` (:data:`SIXDOF_STATE`), surfaces [rad] and thrust [N], in still air."""
        state = np.asarray(state, dtype=float)
        ix = {n: SIXDOF_STATE.index(n) for n in SIXDOF_STATE.names}
        self.actuators.reset(surfaces)
        self.thrust = float(thrust)
        fdm = self.fdm
        altitude = -state[ix["pd"]]
        self._origin = (state[ix["pn"]], state[ix["pe"]])
        self._radius = PLANET_RADIUS + altitude
        self._wind[:] = 0.0
        for prop in _WIND:
            fdm[prop] = 0.0
        fdm["ic/lat-gc-rad"] = 0.0
        fdm["ic/long-gc-rad"] = 0.0
        fdm["ic/h-sl-ft"] = altitude / FT
        for name in ("u", "v", "w"):
            fdm[f"ic/{name}-fps"] = state[ix[name]] / FT  # body velocity over the ground (no wind at reset)
        fdm["ic/phi-rad"], fdm["ic/theta-rad"] = state[ix["phi"]], state[ix["theta"]]
        fdm["ic/psi-true-rad"] = state[ix["psi"]]
        for name in ("p", "q", "r"):
            fdm[f"ic/{name}-rad_sec"] = state[ix[name]]
        self._write_inputs()
        if not fdm.run_ic():
            raise JsbsimModelError("JSBSim did not accept the initial conditions")
        self.state[:] = state
        self._read_state()

    def _write_inputs(self) -> None:
        fdm = self.fdm
        for s, d in zip(self.aircraft.surfaces, self.actuators.position):
            fdm[command_property(s)] = float(d)
        fdm[THRUST_PROPERTY] = self.thrust / LBF

    # -- the Plant interface ----------------------------------------------------------------------
    def airdata(self, wind_ned) -> np.ndarray:
        """[V, alpha, beta] of the current state in ``wind_ned`` (plus JSBSim's turbulence when on);
        ``ned_velocity`` is updated by the same call."""
        wind = np.asarray(wind_ned, dtype=float)
        if self.turbulence != "none":
            wind = wind + self.turbulence_ned()
        air, v_ned, _ = _air_function()(self.state, wind)
        self._ned_velocity = np.asarray(v_ned).ravel()
        return np.asarray(air).ravel()

    @property
    def ned_velocity(self) -> np.ndarray:
        """Inertial velocity in NED [m/s] at the last :meth:`airdata` call."""
        return self._ned_velocity

    def specific_force(self, wind_ned) -> np.ndarray:
        """Body specific force [m/s^2]: JSBSim's own aerodynamic, external (the thrust) and contact
        forces over the mass (those of its last frame, computed at that frame's start)."""
        fdm = self.fdm
        F = np.array([sum(fdm[f"forces/fb{axis}-{kind}-lbs"] for kind in ("aero", "external", "gear"))
                      for axis in "xyz"]) * LBF
        return F / self.aircraft.m

    def turbulence_ned(self) -> np.ndarray:
        """JSBSim's turbulence velocity in NED [m/s] of its last frame (total wind minus the wind given)."""
        fdm = self.fdm
        return np.array([fdm[p] * FT for p in _TOTAL_WIND]) - self._wind

    def step(self, t: float, dt: float, surface_cmd, throttle: float, wind_ned, alpha: float,
             gust_rates_ned=None) -> None:
        """Advance by ``dt`` with the commands issued at ``t`` (servo and thrust dynamics as :class:`Plant`).

        ``wind_ned`` [m/s] and ``gust_rates_ned`` [rad/s] (emmae's rotational gusts, the air's
        angular velocity in NED; zero when None) are held over the step; the gust rates enter the
        exported model's rate-damping terms in body axes (as at the step's start attitude).
        ``alpha`` [rad] is the angle of attack at ``t`` (for surfaces floating with the flow).
        """
        self.actuators.step(surface_cmd, t, dt, alpha)
        ac = self.aircraft
        T_cmd = min(max(throttle, 0.0), 1.0) * ac.thrust_max
        self.thrust += (T_cmd - self.thrust) * (1.0 - math.exp(-dt / ac.thrust_tau))
        fdm = self.fdm
        if dt != self._dt:
            fdm.set_dt(dt / self.substeps)
            self._dt = dt
        self._write_inputs()
        self._wind[:] = wind_ned
        for prop, v in zip(_WIND, self._wind):
            fdm[prop] = v / FT
        if gust_rates_ned is None:
            gust = (0.0, 0.0, 0.0)
        else:
            C_bn = np.asarray(_air_function()(self.state, np.zeros(3))[2])
            gust = C_bn @ np.asarray(gust_rates_ned, dtype=float)
        for axis, g in zip("pqr", gust):
            fdm[gust_rate_property(axis)] = float(g)
        for _ in range(self.substeps):
            if not fdm.run():
                raise NonFiniteStateError(f"JSBSim stopped at t = {t + dt:.3f} s")
        self._read_state()
        touching = any(self.fdm[f"contact/unit[{k}]/WOW"] for k in range(3))
        check_state(self.state, t + dt, self.theta_max, on_ground=touching)

    def check_airspeed(self, V: float, t: float) -> None:
        """Stop (AirspeedTooLowError) when the airspeed [m/s] at ``t`` is below ``V_min``."""
        check_airspeed(V, t, self.V_min)
