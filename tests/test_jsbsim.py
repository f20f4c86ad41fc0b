"""JSBSim as a second truth plant: the export loads, the two plants agree at trim and after
doublets, the bad inputs are typed errors, and the FDI isolates a fault flown by JSBSim."""
import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("jsbsim")

import emmae.models.jsbsim_export as jexport  # noqa: E402
from emmae.models import SIXDOF_STATE, SURFACES, trim_straight_level  # noqa: E402
from emmae.models.jsbsim_export import FT, export_jsbsim  # noqa: E402
from emmae.sim import SimConfig, Simulation  # noqa: E402
from emmae.sim.errors import (  # noqa: E402
    GroundContactError, JsbsimModelError, JsbsimUnavailableError, NonFiniteStateError, ScenarioFileError,
    SimulationError,
)
from emmae.sim.jsbsim_plant import JsbsimPlant, load_fdm  # noqa: E402
from emmae.sim.metrics import metrics  # noqa: E402
from emmae.sim.plant import Plant  # noqa: E402
from emmae.sim.scenario import scenario_from_dict  # noqa: E402

G = 9.81


@pytest.fixture(scope="module")
def trim(aircraft):
    return trim_straight_level(aircraft, 30.0, 100.0)


def test_export_is_a_model_jsbsim_loads_with_the_aircraft_numbers(aircraft, tmp_path):
    path = export_jsbsim(aircraft, tmp_path)
    assert path == tmp_path / "aircraft" / aircraft.name / f"{aircraft.name}.xml"
    root = ET.parse(path).getroot()
    assert root.tag == "fdm_config"
    axes = {a.get("name") for a in root.iter("axis")}
    assert axes == {"DRAG", "SIDE", "LIFT", "ROLL", "PITCH", "YAW"}
    channels = [c.get("name") for c in root.iter("channel")]
    assert channels == list(SURFACES.names)
    fdm = load_fdm(tmp_path, aircraft.name)
    slug = 14.593902937  # [kg]
    assert fdm["inertia/mass-slugs"] * slug == pytest.approx(aircraft.m, rel=1e-6)
    assert fdm["metrics/Sw-sqft"] * FT**2 == pytest.approx(aircraft.S, rel=1e-6)
    assert fdm["metrics/bw-ft"] * FT == pytest.approx(aircraft.b, rel=1e-6)
    assert fdm["metrics/cbarw-ft"] * FT == pytest.approx(aircraft.c, rel=1e-6)


def test_jsbsim_at_emmae_trim_is_in_equilibrium(aircraft, trim):
    """JSBSim at emmae's trim state: body and angular accelerations near zero.

    Tolerance: the only modelling difference left at trim is gravity on the round planet,
    g (1 - 2 h / R) at h = 100 m, 3e-4 m/s^2 less than emmae's constant g; 1e-3 m/s^2
    (1e-4 g) and 1e-6 rad/s^2 leave room for JSBSim's unit conversions (1e-6 relative).
    """
    p = JsbsimPlant(aircraft)
    p.reset(trim.state, trim.surfaces, trim.thrust)
    np.testing.assert_allclose(p.state, trim.state, atol=1e-9)
    fdm = p.fdm
    acc = np.array([fdm[f"accelerations/{c}dot-ft_sec2"] for c in "uvw"]) * FT
    ang = np.array([fdm[f"accelerations/{c}dot-rad_sec2"] for c in "pqr"])
    assert np.max(np.abs(acc)) < 1e-3
    assert np.max(np.abs(ang)) < 1e-6
    # the trim would not be one without the aerodynamics: JSBSim's lift carries the weight
    assert -fdm["forces/fbz-aero-lbs"] * 4.4482216152605 == pytest.approx(
        aircraft.m * G * math.cos(trim.alpha), rel=0.01)
    # and it holds: 2 s later the state has not moved off trim (but for the distance flown)
    for k in range(200):
        p.step(k * 0.01, 0.01, trim.surfaces, trim.throttle, np.zeros(3), trim.alpha)
    drift = p.state - trim.state
    drift[SIXDOF_STATE.index("pn")] -= 2.0 * trim.V * math.cos(0.0)
    assert np.max(np.abs(drift)) < 2e-3


def _doublet(plant, trim, surface, amplitude, T=3.0, dt=0.01, wind=np.zeros(3), gust_rates=None):
    plant.reset(trim.state, trim.surfaces, trim.thrust)
    i = SURFACES.index(surface)
    rows = []
    for k in range(int(round(T / dt)) + 1):
        t = k * dt
        air = plant.airdata(wind)
        rows.append(np.r_[plant.state, air])
        u = trim.surfaces.copy()
        u[i] += amplitude if 0.5 <= t < 1.0 else (-amplitude if 1.0 <= t < 1.5 else 0.0)
        plant.step(t, dt, u, trim.throttle, wind, float(air[1]), gust_rates)
    return np.array(rows)


@pytest.mark.parametrize("surface, amplitude_deg, channels", [
    ("de1", 3.0, ("q", "theta", "alpha", "V")),
    ("da1", 3.0, ("p", "r", "phi", "beta")),
])
def test_doublet_responses_agree(compiled, aircraft, trim, surface, amplitude_deg, channels):
    """A 3 deg doublet (0.5 s up, 0.5 s down) from trim, flown 3 s by both plants.

    Tolerance: 2 % of each channel's excursion.  Measured at most 0.75 % at JSBSim's default
    10 frames per 10 ms (4.6-9.3 % at one frame): JSBSim's Adams-Bashforth integrators are
    first order across the surfaces' steps at every control period, emmae's RK4 holds them
    exactly over the period.
    """
    names = list(SIXDOF_STATE.names) + ["V", "alpha", "beta"]
    a = _doublet(Plant(compiled), trim, surface, math.radians(amplitude_deg))
    b = _doublet(JsbsimPlant(aircraft), trim, surface, math.radians(amplitude_deg))
    for c in channels:
        j = names.index(c)
        excursion = np.max(np.abs(a[:, j] - a[0, j]))
        assert excursion > 1e-3, c  # the doublet moved it
        assert np.max(np.abs(a[:, j] - b[:, j])) < 0.02 * excursion, c


def test_wind_reaches_jsbsim_as_emmae_gives_it(compiled, aircraft, trim):
    """A steady 5 m/s headwind with a 1 m/s updraft: the same air data and response on both plants."""
    wind = np.array([-5.0, 0.0, -1.0])
    a = _doublet(Plant(compiled), trim, "de1", 0.0, T=2.0, wind=wind)
    b = _doublet(JsbsimPlant(aircraft), trim, "de1", 0.0, T=2.0, wind=wind)
    assert a[0, -3] > trim.V + 4.5 and b[0, -3] == pytest.approx(a[0, -3], abs=1e-9)  # the headwind is airspeed
    for j, scale in ((-3, 1.0), (-2, 0.01), (SIXDOF_STATE.index("q"), 0.01)):  # V, alpha, q
        assert np.max(np.abs(a[:, j] - b[:, j])) < 0.03 * max(np.max(np.abs(a[:, j] - a[0, j])), scale)


def test_rotational_gusts_reach_jsbsim_as_emmae_gives_them(compiled, aircraft, trim):
    """A steady air rotation (0.1 rad/s about north, 0.05 about down) for 2 s from trim: the rate
    damping sees p - p_g, r - r_g on both plants, with the same response (2 % of the excursion)."""
    g = np.array([0.1, 0.0, 0.05])
    a = _doublet(Plant(compiled), trim, "de1", 0.0, T=2.0, gust_rates=g)
    b = _doublet(JsbsimPlant(aircraft), trim, "de1", 0.0, T=2.0, gust_rates=g)
    still = _doublet(Plant(compiled), trim, "de1", 0.0, T=2.0)
    for name in ("p", "r", "phi"):
        j = SIXDOF_STATE.index(name)
        excursion = np.max(np.abs(a[:, j] - still[:, j]))
        assert excursion > 1e-2
        assert np.max(np.abs(a[:, j] - b[:, j])) < 0.02 * excursion, name


def test_closed_loop_on_jsbsim_isolates_the_locked_elevator(aircraft):
    sc = scenario_from_dict({
        "name": "jsbsim-lock",
        # the paper's turbulence (linear gusts): the filters do not model rotational ones
        "simulation": {"duration": 16.0, "seed": 2, "turbulence": "light", "rotational_gusts": False,
                       "plant": "jsbsim"},
        "fdi": {"supervisor": True},
        "faults": [{"surface": "de1", "kind": "lock", "start": 5.0, "end": 16.0, "value_deg": -6.0}],
    })
    from emmae.codegen import FunctionSet

    r = Simulation(sc.config, FunctionSet(aircraft)).run()
    assert r.stopped is None
    m = metrics(r, sc.name)
    f = m["faults"][0]
    assert f["isolation"] is not None and f["isolation"] < 5.0
    assert not f["wrong_isolation"]
    declared = {e.surface for e in r.events if e.kind == "declared"}
    assert declared == {"de1"}


def test_jsbsim_turbulence_is_deterministic_for_a_seed(aircraft, trim):
    def gusts(seed):
        p = JsbsimPlant(aircraft, turbulence="moderate", seed=seed)
        p.reset(trim.state, trim.surfaces, trim.thrust)
        out = []
        for k in range(100):
            p.airdata(np.zeros(3))
            out.append(p.turbulence_ned())
            p.step(k * 0.01, 0.01, trim.surfaces, trim.throttle, np.zeros(3), trim.alpha)
        return np.array(out)

    a, b, c = gusts(1), gusts(1), gusts(2)
    assert np.std(a) > 0.1  # moderate turbulence: m/s-level gusts
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


# -- bad input ------------------------------------------------------------------------------------

def _scenario(**sim):
    return {"name": "x", "simulation": {"duration": 1.0, **sim}, "fdi": {"enabled": False}}


@pytest.mark.parametrize("sim, key, text", [
    ({"plant": "xplane"}, "simulation.plant", "expected emmae or jsbsim, got 'xplane'"),
    ({"plant": 1}, "simulation.plant", "expected str"),
    ({"turbulence_model": "von_karman"}, "simulation.turbulence_model", "expected emmae or jsbsim"),
    ({"turbulence_model": "jsbsim"}, "simulation.turbulence_model", 'needs plant = "jsbsim"'),
    ({"plant": "jsbsim", "jsbsim_frames": 0}, "simulation.jsbsim_frames", "must be >= 1"),
])
def test_bad_plant_keys_are_scenario_errors_naming_the_key(sim, key, text):
    with pytest.raises(ScenarioFileError, match=text) as e:
        scenario_from_dict(_scenario(**sim))
    assert e.value.key == key


def test_unknown_plant_in_a_config_is_a_simulation_error():
    with pytest.raises(SimulationError, match="plant must be one of"):
        SimConfig(plant="xplane").validate()
    with pytest.raises(SimulationError, match="needs plant 'jsbsim'"):
        SimConfig(turbulence_model="jsbsim").validate()


def test_missing_jsbsim_names_the_extra(aircraft, monkeypatch):
    monkeypatch.setitem(sys.modules, "jsbsim", None)  # import jsbsim raises ImportError
    with pytest.raises(JsbsimUnavailableError, match=r'pip install "emmae\[jsbsim\]"'):
        JsbsimPlant(aircraft)


@pytest.mark.parametrize("mangle, text", [
    (lambda x: x[: len(x) // 2], "XML parse error"),
    (lambda x: x.replace("<metrics>", "<metric>").replace("</metrics>", "</metric>"), "No metrics element"),
])
def test_a_model_jsbsim_refuses_is_a_typed_error(aircraft, monkeypatch, mangle, text):
    good = jexport.aircraft_xml
    monkeypatch.setattr(jexport, "aircraft_xml", lambda ac: mangle(good(ac)))
    with pytest.raises(JsbsimModelError, match=text):
        JsbsimPlant(aircraft)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "emmae.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_cli_export_writes_and_checks_and_fails_with_exit_code_2(tmp_path):
    r = _cli("export", "jsbsim", "--out", tmp_path / "root")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "root" / "aircraft" / "paper_uav" / "paper_uav.xml").is_file()
    assert "JSBSim loads it" in r.stdout
    (tmp_path / "file").write_text("x")
    r = _cli("export", "jsbsim", "--out", tmp_path / "file")
    assert r.returncode == 2 and r.stderr.startswith("emmae: --out") and "Traceback" not in r.stderr
    r = _cli("export", "jsbsim", "--aircraft", tmp_path / "none.toml", "--out", tmp_path / "x")
    assert r.returncode == 2 and "no such aircraft file" in r.stderr and "Traceback" not in r.stderr


def test_plants_table_pairs_seeds_and_counts_never():
    import pandas as pd

    from emmae.sim.report import plants_table

    rows = []
    for plant, model, times in (("emmae", None, [1.0, 2.0, 3.0]), ("jsbsim", None, [1.5, 2.0, None]),
                                ("jsbsim", "jsbsim", [4.0, 5.0, 6.0])):
        for seed, t in zip((1, 2, 3), times):
            rows.append({"run_id": f"{plant}{model}{seed}", "seed": seed, "base": "paper-vi",
                         "simulation.plant": plant, "simulation.turbulence_model": model, "error": None,
                         "fault_index": 0, "surface": "de1", "kind": "lock", "start": 190.0, "end": 220.0,
                         "isolation": t, "isolation_filtered": None, "declared": t,
                         "false_alarm_time": 0.5 if plant == "emmae" and seed == 1 else 0.0})
    text = plants_table(pd.DataFrame(rows), (1, 3))
    row = [line for line in text.splitlines() if "de1 lock" in line][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:] == ["2.00", "2.00", "5.00", "3.00", "never (1/3)", "6.00", "0.25 / 0.50"]
    fa = [line for line in text.splitlines() if "false-alarm" in line][0]
    assert "emmae: median 0.00 s, worst 0.50 s, in 1/3 runs" in fa
    assert all(line.count("|") == text.splitlines()[0].count("|") for line in text.splitlines())


def test_cli_refused_model_and_missing_jsbsim_exit_2_with_the_reason(tmp_path, monkeypatch, capsys):
    from emmae.cli.main import main

    good = jexport.aircraft_xml
    monkeypatch.setattr(jexport, "aircraft_xml", lambda ac: good(ac).replace("</metrics>", ""))
    assert main(["export", "jsbsim", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("emmae: JSBSim refused the aircraft 'paper_uav'") and "Traceback" not in err
    monkeypatch.setattr(jexport, "aircraft_xml", good)
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "s"\n[simulation]\nduration = 1.0\nplant = "jsbsim"\n[fdi]\nenabled = false\n')
    monkeypatch.setitem(sys.modules, "jsbsim", None)
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out"), "--no-figures"]) == 2
    assert 'pip install "emmae[jsbsim]"' in capsys.readouterr().err


def test_jsbsim_plant_stops_as_emmae_plant_does(aircraft, trim):
    p = JsbsimPlant(aircraft)
    p.reset(trim.state, trim.surfaces, trim.thrust)
    with pytest.raises(NonFiniteStateError, match="non-finite state at t = 0.010 s") as e:
        p.step(0.0, 0.01, trim.surfaces, math.nan, np.zeros(3), trim.alpha)
    assert e.value.reason == "non-finite"
    low = trim.state.copy()
    low[SIXDOF_STATE.index("pd")] = -0.01  # 1 cm above the ground, pitched 0.1 rad below the flight path
    low[SIXDOF_STATE.index("theta")] -= 0.1
    p.reset(low, trim.surfaces, trim.thrust)
    with pytest.raises(GroundContactError, match="ground contact at t = 0.010 s"):
        p.step(0.0, 0.01, trim.surfaces, trim.throttle, np.zeros(3), trim.alpha)


def test_jsbsim_plant_stops_at_the_ground_from_a_gentle_descent(compiled, aircraft, trim):
    """From 3 m, pitched 0.1 rad below the flight path (sinking about 3 m/s, where springs 0.5 m
    below the CG used to hold it up): both plants stop at the ground within a few samples of
    each other (JSBSim's contact points are at the CG's height)."""
    start = trim.state.copy()
    start[SIXDOF_STATE.index("pd")] = -3.0
    start[SIXDOF_STATE.index("theta")] -= 0.1
    when = {}
    for name, plant in (("emmae", Plant(compiled)), ("jsbsim", JsbsimPlant(aircraft))):
        plant.reset(start, trim.surfaces, trim.thrust)
        with pytest.raises(GroundContactError):
            for k in range(1000):
                air = plant.airdata(np.zeros(3))
                plant.step(k * 0.01, 0.01, trim.surfaces, trim.throttle, np.zeros(3), float(air[1]))
        when[name] = k * 0.01
    assert 0.5 < when["emmae"] < 4.0
    assert abs(when["jsbsim"] - when["emmae"]) <= 0.05


def test_jsbsim_accelerometers_are_its_own_forces_and_agree_with_emmae():
    """The vane-less set's a_y, a_z on JSBSim come from JSBSim's forces (aerodynamic, thrust, contact)
    over the mass; noiseless, flying the same loop, they follow emmae's to the one-frame lag."""
    from emmae.codegen import FunctionSet
    from emmae.fdi import FdiSettings
    from emmae.sim.sensors import SensorSettings

    fs = FunctionSet(measurement="vaneless")
    quiet = SensorSettings(sigma_rates=0.0, sigma_angles=0.0, sigma_V=0.0, sigma_accel=0.0)
    runs = {p: Simulation(SimConfig(duration=5.0, plant=p, fdi=FdiSettings.vaneless(), sensors=quiet, seed=1), fs).run()
            for p in ("emmae", "jsbsim")}
    a, b = runs["emmae"], runs["jsbsim"]
    assert a.stopped is None and b.stopped is None
    assert np.mean(b["y_az"]) == pytest.approx(-9.8, abs=0.2)
    assert np.max(np.abs(a["y_az"] - b["y_az"])) < 0.01 and np.max(np.abs(a["y_ay"] - b["y_ay"])) < 0.01
