"""Control that survives a stuck surface: the inner loop's integrals and anti-windup (closed form),
stuck and hard-over surfaces flown with reconfiguration off, the ground, the control metrics and
reconfiguration's removal."""
import copy
import math

from pathlib import Path

import numpy as np
import pytest

import emmae.sim
from emmae.allocation import AllocatorSettings
from emmae.models import SIXDOF_STATE, trim_straight_level
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.autopilot import AutopilotGains, control_law
from emmae.sim.errors import GroundContactError
from emmae.sim.metrics import (
    ALTITUDE_LOSS_LIMIT, BANK_LIMIT_DEG, CONTROL_SETTLE, RECOVERY_WINDOW, control_metrics, metrics, recovery_disturbance,
)
from emmae.sim.plant import Plant
from emmae.sim.scenario import load_scenario
from emmae.sim.simulation import COLUMN_INDEX, COLUMNS, SimResult
from emmae.models.units import DEG


def law_call(f, x, short, z, V=30.0):
    """The control law at a level attitude on its references (so e = -omega) with rate integrals z."""
    args = dict(x=x, V_meas=V, att=[0.0, 0.0, 0.0], h=100.0, hdot=0.0, V_ref=V, h_ref=100.0,
                state=[V, 0.5, 0.0, 0.0, *z], v_shortfall=short)
    out = f(**args)
    return np.asarray(out["v"]).ravel(), np.asarray(out["state_next"]).ravel()


def test_rate_integrals_and_back_calculation_closed_form(compiled):
    """z' = K_i e + K_aw I^-1 qbar S diag(b, c, b) (B delta - v), bounded by z_max; v moves by
    I z / (qbar S diag(b, c, b)).  (The yaw axis has no integral by default: its z stays 0.)"""
    ac, g, Ts = compiled.aircraft, AutopilotGains(), 0.01
    f = control_law(compiled, g, Ts)
    x = np.array([0.1, -0.05, 0.02, 0.0, 0.0])
    short = np.array([0.002, -0.001, 0.0005])
    z0 = np.array([1.0, -2.0, 0.0])
    v0, s0 = law_call(f, x, np.zeros(3), np.zeros(3))
    v1, s1 = law_call(f, x, short, z0)
    qSl = 0.5 * ac.rho * ac.S * 30.0**2 * np.array([ac.b, ac.c, ac.b])
    I = np.asarray(ac.inertia)
    e = -x[:3]
    on = np.array([k != 0 for k in g.K_rates_i], dtype=float)
    np.testing.assert_allclose(s0[4:], np.array(g.K_rates_i) * e * Ts, rtol=1e-12, atol=1e-15)
    lost = np.linalg.solve(I, qSl * short)
    np.testing.assert_allclose(s1[4:], z0 + on * (np.array(g.K_rates_i) * e + g.K_aw * lost) * Ts, rtol=1e-12)
    np.testing.assert_allclose(v1 - v0, I @ z0 / qSl, rtol=1e-10)
    # bounded
    _, s2 = law_call(f, x, np.array([-10.0, 10.0, 0.0]), np.array([g.z_max, -g.z_max, 0.0]))
    assert np.all(np.abs(s2[4:]) <= g.z_max) and abs(s2[4]) == g.z_max
    # K_rates_i = 0: no integral, and no anti-windup memory either
    f0 = control_law(compiled, AutopilotGains(K_rates_i=(0.0, 0.0, 0.0)), Ts)
    _, s3 = law_call(f0, x, short, np.zeros(3))
    np.testing.assert_array_equal(s3[4:], 0.0)


def stuck_run(compiled, surface, kind, value, V, gains=None, altitude=100.0, duration=35.0):
    f = Fault(surface, kind, 5.0, math.inf, **({"value": value * DEG} if kind == "lock" else {"direction": value}))
    cfg = SimConfig(duration=duration, V0=V, altitude=altitude, faults=FaultSchedule([f]),
                    control_source="measurement", seed=2, gains=gains or AutopilotGains())
    return Simulation(cfg, compiled).run()


@pytest.mark.parametrize("surface, kind, value, V, lost_before", [
    ("de1", "lock", -12.0, 38.0, True),   # dived into the ground with the proportional inner loop
    ("da1", "lock", 15.0, 38.0, True),    # rolled inverted
    ("de2", "hardover", -1, 30.0, True),
    ("da2", "hardover", 1, 22.0, False),
])
def test_stuck_surface_stays_controlled_without_reconfiguration(compiled, surface, kind, value, V, lost_before):
    """Reconfiguration off (the allocator believes the surface moves): the integrals take up the
    stuck surface's moment; the proportional inner loop (K_rates_i = 0) loses the aircraft."""
    r = stuck_run(compiled, surface, kind, value, V)
    m = control_metrics(r, 5.0, 35.0 + 0.01)
    assert r.stopped is None
    assert m["controlled"], m
    assert m["bank_max_deg"] < BANK_LIMIT_DEG and m["altitude_loss_m"] < ALTITUDE_LOSS_LIMIT
    late = r.t > 25.0
    assert np.max(np.abs(np.degrees(r["phi"][late]))) < 5.0       # and it settles
    if lost_before:
        p = stuck_run(compiled, surface, kind, value, V, AutopilotGains(K_rates_i=(0.0, 0.0, 0.0)))
        assert not control_metrics(p, 5.0, 35.0 + 0.01)["controlled"]


def test_ground_contact_stops_the_run_with_its_reason(compiled):
    # the proportional inner loop with an elevator locked nose-down at low altitude
    r = stuck_run(compiled, "de1", "lock", -12.0, 38.0, AutopilotGains(K_rates_i=(0.0, 0.0, 0.0)), altitude=40.0)
    assert r.stop_reason == "ground" and "ground contact at t = " in r.stopped
    assert -r["pd"][-1] > 0.0          # the last row logged is still above the ground
    assert np.all(np.isfinite(r.data))
    assert not control_metrics(r, 5.0, 35.0)["controlled"]


def test_altitude_at_or_below_the_ground_is_refused():
    from emmae.sim.errors import ScenarioFileError, SimulationError
    from emmae.sim.scenario import scenario_from_dict

    with pytest.raises(SimulationError, match="altitude must be above the ground"):
        SimConfig(altitude=0.0).validate()
    for key, table in (("simulation.altitude", {"simulation": {"altitude": -5.0}}),
                       ("guidance.waypoints[1]", {"guidance": {"waypoints": [[0, 0, 100, 30], [500, 0, 0, 30]]}})):
        with pytest.raises(ScenarioFileError, match="above the ground") as e:
            scenario_from_dict({"name": "low", **table})
        assert e.value.key == key


def test_plant_refuses_to_go_below_the_ground(compiled):
    trim = trim_straight_level(compiled.aircraft, 30.0, 100.0)
    plant = Plant(compiled)
    s = trim.state.copy()
    s[SIXDOF_STATE.index("pd")] = -0.01   # 1 cm above the ground, descending at 5 m/s
    s[SIXDOF_STATE.index("w")] += 5.0
    plant.reset(s, trim.surfaces, trim.thrust)
    with pytest.raises(GroundContactError, match="ground contact at t = 0.010 s"):
        plant.step(0.0, 0.01, trim.surfaces, trim.throttle, np.zeros(3), trim.alpha)


def synthetic(phi_deg, alt, h_ref, Ts=0.1, stopped=None):
    n = len(phi_deg)
    data = np.zeros((n, len(COLUMNS)))
    data[:, COLUMN_INDEX["t"]] = np.arange(n) * Ts
    data[:, COLUMN_INDEX["phi"]] = np.radians(phi_deg)
    data[:, COLUMN_INDEX["pd"]] = -np.asarray(alt, dtype=float)
    data[:, COLUMN_INDEX["h_ref"]] = h_ref
    return SimResult(SimConfig(Ts=Ts), data, [], stopped=stopped)


def test_control_metrics_closed_form():
    n = 200  # 20 s at 0.1 s
    phi = np.zeros(n)
    phi[55] = -59.0                        # in the fault window [5, 15)
    phi[160] = 80.0                        # after it
    alt = np.full(n, 100.0)
    alt[60] = 40.0                         # 6 s: inside the transient, not judged
    alt[int(10 * (5.0 + CONTROL_SETTLE)) + 10] = 100.0 - 29.0
    m = control_metrics(synthetic(phi, alt, 100.0), 5.0, 15.0)
    assert m == {"bank_max_deg": 59.0, "altitude_loss_m": 29.0, "controlled": True}
    phi[70] = 60.5
    assert not control_metrics(synthetic(phi, alt, 100.0), 5.0, 15.0)["controlled"]
    phi[70] = 0.0
    alt[130] = 100.0 - 31.0
    m = control_metrics(synthetic(phi, alt, 100.0), 5.0, 15.0)
    assert m["altitude_loss_m"] == 31.0 and not m["controlled"]
    # above the reference is no loss; a run that stopped inside the window is not controlled
    assert control_metrics(synthetic(np.zeros(n), np.full(n, 150.0), 100.0), 5.0, 15.0)["altitude_loss_m"] == 0.0
    short = synthetic(np.zeros(100), np.full(100, 100.0), 100.0, stopped="ground contact at t = 9.9 s")
    assert not control_metrics(short, 5.0, 15.0)["controlled"]


def test_recovery_disturbance_closed_form():
    """RMS deviations from the mean over the 3 s after a fault's end, cut at the next fault's start."""
    assert RECOVERY_WINDOW == 3.0
    n = 200  # 20 s at 0.1 s
    phi = np.full(n, 7.0)
    phi[100:130] = 7.0 + 2.0 * np.resize([1.0, -1.0], 30)  # [10, 13) s: +-2 deg about 7 deg
    phi[130:] = 50.0                                         # after the window: not counted
    alt = np.full(n, 100.0)
    alt[100:130] = 100.0 + np.resize([3.0, 1.0], 30)        # mean 102 m, deviations +-1 m
    r = synthetic(phi, alt, 100.0)
    m = recovery_disturbance(r, 10.0)
    assert m["recovery_phi_deg"] == pytest.approx(2.0, abs=1e-12)
    assert m["recovery_altitude_m"] == pytest.approx(1.0, abs=1e-12)
    assert m["recovery_theta_deg"] == 0.0 and m["recovery_beta_deg"] == 0.0
    phi[116:130] = 7.0  # the next fault starts at 11.6 s: only [10, 11.6) counts, still +-2 deg there
    assert recovery_disturbance(synthetic(phi, alt, 100.0), 10.0, 11.6)["recovery_phi_deg"] == pytest.approx(2.0)
    assert recovery_disturbance(synthetic(phi, alt, 100.0), 10.0)["recovery_phi_deg"] < 2.0
    assert recovery_disturbance(r, 25.0) == {f"recovery_{k}": None for k in ("phi_deg", "theta_deg", "beta_deg",
                                                                             "altitude_m")}  # after the run


def test_a_removed_surface_is_free_at_once(compiled):
    """Reconfiguration on: a declared surface is commanded what it would get were it healthy, so its
    recovery shows at once; commanded at its merged estimate, it stays where it was stuck."""
    sc = load_scenario(Path(emmae.sim.__file__).parent / "campaigns" / "bases" / "robustness-straight.toml")
    cfg = copy.deepcopy(sc.config)
    cfg.duration, cfg.reconfigure = 30.0, True
    cfg.faults = FaultSchedule([Fault("de1", "lock", 5.0, 15.0, value=5 * DEG)])
    removal = {}
    for mode in ("healthy", "estimate"):
        cfg.allocator = AllocatorSettings(failed_command=mode)
        r = Simulation(cfg, compiled).run()
        fault = metrics(r)["faults"][0]
        assert fault["declared"] is not None and fault["controlled"]
        ev = [e.t for e in r.events if e.surface == "de1" and e.kind == "removed"]
        removal[mode] = ev[0] - 15.0 if ev else math.inf
    assert removal["healthy"] <= 1.5
    assert removal["estimate"] > removal["healthy"]


def test_every_surface_declared_flies_on_flagged(compiled, monkeypatch):
    """The allocator's degraded mode in the closed loop: with every surface declared from 5 s on
    (the FDI's reconfiguration hook made to declare all five), the run flies its duration and
    counts the time in ``degraded_time``."""
    from emmae.fdi import EmmaeFdi, FdiSettings

    real = EmmaeFdi.apply_to

    def declare_all(self, allocator):
        real(self, allocator)
        if self._v_t_last[0] >= 5.0:
            for i in range(5):
                allocator.merge_limits(i, 0.0)

    monkeypatch.setattr(EmmaeFdi, "apply_to", declare_all)
    cfg = SimConfig(duration=10.0, fdi=FdiSettings(), reconfigure=True, seed=1, engine="python")  # the patch is Python's
    r = Simulation(cfg, compiled).run()
    assert r.stopped is None and r.t[-1] == pytest.approx(10.0)
    assert r.degraded_time == pytest.approx(5.0, abs=0.02)
    assert metrics(r)["degraded_time"] == pytest.approx(5.0, abs=0.02)
    assert np.max(np.abs(np.degrees(r["phi"]))) < 30.0
