"""Closed-loop simulation: trim hold, locked surfaces, sensors, integrators, bad input (Dryden wind: test_wind.py)."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from emmae.codegen import FunctionSet
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings
from emmae.models import SURFACES, trim_straight_level
from emmae.sim import (
    Fault, FaultSchedule, FaultScheduleError, Guidance, Sensors, SensorSettings, SimConfig, Simulation, Waypoint,
)
from emmae.sim.errors import SimulationError
from emmae.sim.simulation import make_fdi
from emmae.models.units import DEG


def test_trim_holds_for_60_s(compiled):
    r = Simulation(SimConfig(duration=60.0, control_source="measurement", seed=3), compiled).run()
    assert r.stopped is None
    h, V = -r["pd"], r["V"]
    assert np.max(np.abs(h - 100.0)) < 1.0      # documented bound: altitude +-1 m
    assert np.max(np.abs(V - 30.0)) < 0.5       # airspeed +-0.5 m/s
    assert np.max(np.abs(r["phi"])) < 3 * DEG
    assert np.all(np.isfinite(r.data))


@pytest.mark.parametrize("value", [5.0, -5.0])
def test_locked_aileron_is_compensated(compiled, value):
    faults = FaultSchedule([Fault("da1", "lock", 5.0, 40.0, value=value * DEG)])
    r = Simulation(SimConfig(duration=30.0, faults=faults, control_source="measurement", seed=4), compiled).run()
    t = r.t
    during = t > 10
    assert np.all(r["true_da1"][t > 5.01] == pytest.approx(value * DEG))
    # asymmetric response: the first half second rolls the way the stuck aileron pushes
    early = (t > 5.0) & (t < 5.5)
    assert np.sign(np.mean(r["p"][early])) == np.sign(value)
    # and the autopilot holds attitude and altitude with the other surfaces
    assert np.max(np.abs(r["phi"][during])) < 5 * DEG
    assert np.max(np.abs(-r["pd"][during] - 100.0)) < 3.0
    # the healthy aileron takes over the roll (CL_da2 < 0: it deflects the same way)
    assert np.sign(np.mean(r["true_da2"][during])) == np.sign(value)
    assert abs(np.mean(r["true_da2"][during])) > 2 * DEG


def test_sensor_noise_statistics():
    s = Sensors(SensorSettings(), np.random.SeedSequence(5))
    x = np.array([0.1, -0.2, 0.05, 0.08, 0.01])
    ys, Vs = zip(*(s.measure(x, 30.0) for _ in range(100_000)))
    ys, Vs = np.array(ys), np.array(Vs)
    np.testing.assert_allclose(ys.std(axis=0), [5 * DEG] * 3 + [2 * DEG] * 2, rtol=0.02)
    assert np.std(Vs) == pytest.approx(1.0, rel=0.02)
    np.testing.assert_allclose(ys.mean(axis=0), x, atol=4e-4)
    biased = Sensors(SensorSettings(bias_y=(0.01, 0, 0, 0, 0), bias_V=2.0), np.random.SeedSequence(5))
    yb, Vb = zip(*(biased.measure(x, 30.0) for _ in range(20_000)))
    assert np.mean(np.array(yb)[:, 0]) == pytest.approx(0.11, abs=2e-3) and np.mean(Vb) == pytest.approx(32.0, abs=0.03)


def test_integrators_against_solve_ivp(compiled, aircraft):
    """Open-loop manoeuvre from trim (elevator and aileron steps), surfaces held, no wind."""
    trim = trim_straight_level(aircraft, 30.0)
    u = trim.surfaces.copy()
    u[SURFACES.index("de1")] += 2 * DEG
    u[SURFACES.index("da1")] += 1 * DEG
    f = compiled["sixdof_f"]
    ref = solve_ivp(lambda t, s: np.asarray(f(s, u, trim.thrust, np.zeros(3), np.zeros(3))).ravel(), (0, 3.0), trim.state,
                    rtol=1e-11, atol=1e-11, method="DOP853")
    end = ref.y[:, -1]
    out = {}
    for integ in ("rk4", "euler"):
        step = compiled[f"sixdof_{integ}"]
        s = trim.state.copy()
        for _ in range(300):
            s = np.asarray(step(s, u, trim.thrust, np.zeros(3), np.zeros(3), 0.01)).ravel()
        out[integ] = np.max(np.abs(s - end) / (1 + np.abs(end)))
    assert out["rk4"] < 1e-7      # stated bound: RK4 at 10 ms, 3 s manoeuvre
    assert out["euler"] < 5e-2    # Euler (the paper's choice) is first order
    assert out["euler"] > 100 * out["rk4"]


def test_bad_fault_schedules():
    with pytest.raises(FaultScheduleError, match="unknown surface 'flap'; expected one of da1, da2, de1, de2, dr"):
        FaultSchedule([Fault("flap", "lock", 1.0, 2.0)]).check(SURFACES)
    with pytest.raises(FaultScheduleError, match="a fault's surface is a surface name"):
        Fault("", "lock", 1.0, 2.0)
    with pytest.raises(FaultScheduleError, match="negative or zero duration"):
        Fault("da1", "lock", 5.0, 2.0)
    with pytest.raises(FaultScheduleError, match="unknown fault kind"):
        Fault("da1", "stuck", 1.0, 2.0)
    with pytest.raises(FaultScheduleError, match="contradictory faults on de1"):
        FaultSchedule([Fault("de1", "lock", 1.0, 5.0), Fault("de1", "float_square", 4.0, 8.0, period=1.0)])
    FaultSchedule([Fault("de1", "lock", 1.0, 5.0), Fault("de1", "lock", 5.0, 8.0)])  # back to back is fine


def test_bad_fdi_engine_is_rejected():
    with pytest.raises(SimulationError, match="fdi_engine must be one of"):
        SimConfig(fdi_engine="fortran").validate()


@pytest.mark.parametrize("kw,match", [
    ({"steady_wind": (5.0,)}, "steady_wind must be three finite numbers"),
    ({"steady_wind": ()}, "steady_wind must be three finite numbers"),
    ({"steady_wind": (1.0, 2.0, 3.0, 4.0)}, "steady_wind must be three finite numbers"),
    ({"steady_wind": (math.nan, 0.0, 0.0)}, "steady_wind must be three finite numbers"),
    ({"steady_wind": 5.0}, "steady_wind must be three finite numbers"),
    ({"V0": math.nan}, "V0 must be a positive airspeed"),
    ({"V0": 0.0}, "V0 must be a positive airspeed"),
    ({"heading": math.inf}, "heading must be a finite angle"),
    ({"sensors": SensorSettings(bias_y=(0.1,))}, r"sensors.bias_y must be 5 finite numbers"),
    ({"sensors": SensorSettings(bias_y=(0.0, 0.0, math.nan, 0.0, 0.0))}, r"sensors.bias_y must be 5 finite"),
    ({"sensors": SensorSettings(sigma_rates=-1.0)}, r"sensors.sigma_rates must be a finite standard deviation"),
    ({"sensors": SensorSettings(bias_V=math.inf)}, r"sensors.bias_V must be finite"),
    ({"guidance": Guidance([Waypoint(0, 0, 100, 30), Waypoint(500, 0, 100, math.nan)])},
     "waypoint 1 must have a finite position and a positive airspeed"),
])
def test_a_config_with_wrong_sizes_or_non_finite_values_is_refused(kw, match):
    """Both engines read these arrays by position (the compiled one past a short one's end), so
    a wrong length or a NaN is a typed error before the run, not a broadcast or garbage."""
    with pytest.raises(SimulationError, match=match):
        SimConfig(**kw).validate()


def test_engines_are_the_two_bindings(compiled, registry):
    assert isinstance(make_fdi(SimConfig(fdi=FdiSettings()), compiled), EmmaeFdi)
    mmae = make_fdi(SimConfig(fdi=FdiSettings(), fdi_kind="mmae", fdi_engine="c"), compiled)
    assert isinstance(mmae, CompiledFdi) and mmae.kind == "mmae" and mmae.n_filters == 16
    vm = FunctionSet(registry=registry, backend="casadi")
    assert isinstance(make_fdi(SimConfig(fdi=FdiSettings()), vm), EmmaeFdi)


def test_airspeed_near_zero_stops_the_run(compiled):
    # a 26 m/s tail wind leaves 4 m/s of airspeed: the run stops with a documented message
    r = Simulation(SimConfig(duration=5.0, steady_wind=(26.0, 0.0, 0.0), control_source="measurement"), compiled).run()
    assert r.stopped is not None and "airspeed" in r.stopped
    assert np.all(np.isfinite(r.data))
    assert len(r.t) < 10


def test_runs_are_deterministic(compiled):
    cfg = dict(duration=5.0, turbulence="moderate", seed=7, control_source="measurement")
    a = Simulation(SimConfig(**cfg), compiled).run()
    b = Simulation(SimConfig(**cfg), compiled).run()
    assert np.array_equal(a.data, b.data)
    c = Simulation(SimConfig(**{**cfg, "seed": 8}), compiled).run()
    assert not np.array_equal(a.data, c.data)


@pytest.mark.parametrize("kind,kw,expect", [
    ("float_square", dict(low=-1 * DEG, high=1 * DEG, period=2.0), {1 * DEG, -1 * DEG}),
    ("hardover", dict(direction=1), None),
    ("loss", dict(factor=0.0), None),
])
def test_fault_kinds_move_the_true_surface(compiled, kind, kw, expect):
    faults = FaultSchedule([Fault("da2", kind, 1.0, 4.0, **kw)])
    r = Simulation(SimConfig(duration=5.0, faults=faults, control_source="measurement"), compiled).run()
    t, true = r.t, r["true_da2"]
    window = (t > 1.5) & (t < 4.0)
    if expect is not None:
        assert set(np.round(true[window], 12)) == {round(v, 12) for v in expect}
    elif kind == "hardover":
        assert true[(t > 3.0) & (t < 4.0)] == pytest.approx(20 * DEG)
    else:
        assert np.all(true[window] == 0.0)
    assert abs(true[-1] - r["cmd_da2"][-2]) < 2 * DEG  # recovered: follows its command again
