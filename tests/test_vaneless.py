"""The vane-less measurement set [p q r a_y a_z]: its h(x) against the 6-DOF plant and a hand
derivation, its Jacobian H against finite differences, the filters' start, the C library, the
closed loop and the replay."""
import math

import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.codegen.fdi_settings import SENSOR_RV, VANELESS_RV
from emmae.codegen.library import compile_library, generate_library
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings, FdiSettingsError, LogFormatError, MeasurementError
from emmae.fdi.replay import check_log, read_log, replay_log
from emmae.models.errors import ConfigurationError
from emmae.models import MEASUREMENT_SETS, VANELESS_MEASUREMENT, load_aircraft, trim_straight_level
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.errors import ScenarioFileError, SimulationError
from emmae.sim.scenario import scenario_from_dict
from emmae.models.units import DEG


@pytest.fixture(scope="module")
def vaneless():
    """The paper aircraft's vane-less functions, compiled (CasADi's VM without a compiler)."""
    return FunctionSet(measurement="vaneless")


def test_h_is_the_plants_specific_force_and_the_hand_derived_one(vaneless, rng):
    """a_y, a_z of the filters equal the 6-DOF plant's accelerometers at the same air data, whatever
    the thrust (along body x), and the wind-frame forces of Appendix A rotated by hand."""
    ac = vaneless.aircraft
    h, acc = vaneless["nf_h"], vaneless["sixdof_specific_force"]
    a = ac.aero
    for _ in range(20):
        V, alpha, beta = rng.uniform(15, 45), rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25)
        x = np.r_[rng.normal(0, 0.5, 3), alpha, beta]
        u = rng.uniform(-0.3, 0.3, 5)
        y = np.asarray(h(x, u, V)).ravel()
        # a 6-DOF state flying at (V, alpha, beta) in still air
        s = np.zeros(12)
        s[3:6] = V * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta), math.sin(alpha) * math.cos(beta)])
        s[6:9] = rng.uniform(-0.5, 0.5, 3)
        s[9:12] = x[:3]
        for thrust in (0.0, 80.0):
            f = np.asarray(acc(s, u, thrust, np.zeros(3))).ravel()
            np.testing.assert_allclose(y[3:], f[1:], rtol=1e-12, atol=1e-12)
        qS = 0.5 * ac.rho * V**2 * ac.S
        CX = a["CX1"] + a["CX2"] * alpha + a["CX3"] * alpha**2 + a["CX4"] * beta**2
        CY, CZ = a["CY1"] * beta, a["CZ1"] + a["CZ2"] * alpha
        ay = qS * (math.sin(beta) * CX + math.cos(beta) * CY) / ac.m
        az = qS * (math.sin(alpha) * math.cos(beta) * CX - math.sin(alpha) * math.sin(beta) * CY
                   + math.cos(alpha) * CZ) / ac.m
        np.testing.assert_allclose(y, np.r_[x[:3], ay, az], rtol=1e-12, atol=1e-12)
    # level flight at trim: the accelerometers read -g in z (the lift carries the weight)
    t = trim_straight_level(ac, 30.0)
    f = np.asarray(acc(t.state, t.surfaces, t.thrust, np.zeros(3))).ravel()
    assert f[2] == pytest.approx(-ac.g * math.cos(t.alpha), rel=1e-9) and abs(f[1]) < 1e-12


def test_H_equals_central_differences_at_awkward_points(vaneless, rng):
    for name in ("nf", "da1", "dr_de1"):
        h, H = vaneless[f"{name}_h"], vaneless[f"{name}_H"]
        nz = vaneless.registry.augmented(next(x for x in vaneless.registry.emmae + vaneless.registry.second
                                              if x.name == name)).z.numel()
        for _ in range(10):
            z = np.r_[rng.uniform(-3, 3, 3), rng.uniform(-15 * DEG, 15 * DEG, 2), rng.uniform(-0.35, 0.35, nz - 5)]
            u, V = rng.uniform(-0.35, 0.35, 5), rng.uniform(15, 45)
            extra = [rng.uniform(-0.3, 0.3, 1)] if "_" in name else []
            Ha = np.asarray(H(z, u, V, *extra))
            cols = []
            for k in range(nz):
                e = np.zeros(nz)
                e[k] = 1e-6
                cols.append((np.asarray(h(z + e, u, V, *extra)) - np.asarray(h(z - e, u, V, *extra))).ravel() / 2e-6)
            assert np.max(np.abs(Ha - np.column_stack(cols))) <= 1e-6 * max(1.0, np.max(np.abs(Ha)))
            assert np.all(Ha[:3, :3] == np.eye(3)) and np.all(Ha[:3, 3:] == 0)


def test_the_filters_start_where_h_gives_the_measurement(vaneless, rng):
    x0, h = vaneless["state_from_measurement"], vaneless["nf_h"]
    for _ in range(20):
        x = np.r_[rng.normal(0, 0.5, 3), rng.uniform(-0.2, 0.25), rng.uniform(-0.25, 0.25)]
        V = rng.uniform(15, 45)
        y = np.asarray(h(x, np.zeros(5), V)).ravel()
        np.testing.assert_allclose(np.asarray(x0(y, V)).ravel(), x, atol=1e-9)


def test_a_measurement_no_attitude_explains_starts_at_the_angle_limit(vaneless):
    """At 10 m/s (V_min) the airspeed cannot lift -25 m/s^2: Newton's steps would leave the model's range;
    the start is held at +-30 deg, where the filters converge from."""
    from emmae.models.reduced import START_ANGLE_LIMIT

    x0 = np.asarray(vaneless["state_from_measurement"](np.array([0, 0, 0, 0.0, -25.0]), 10.0)).ravel()
    assert x0[3] == pytest.approx(START_ANGLE_LIMIT) and START_ANGLE_LIMIT == pytest.approx(math.radians(30))
    for y in ([0, 0, 0, 30.0, -25.0], [0, 0, 0, -30.0, 40.0], [0, 0, 0, 1e6, -1e6]):
        x0 = np.asarray(vaneless["state_from_measurement"](np.array(y), 10.0)).ravel()
        assert np.all(np.isfinite(x0)) and np.all(np.abs(x0[3:]) <= START_ANGLE_LIMIT), y


def test_sets_are_named_and_the_paper_set_is_unchanged(vaneless):
    reg = vaneless.registry
    assert reg.model_name == "paper_uav_vaneless" and reg.output == VANELESS_MEASUREMENT
    assert reg.row.columns == ("t", "p", "q", "r", "ay", "az", "V", "da1", "da2", "de1", "de2", "dr")
    assert set(MEASUREMENT_SETS) == {"paper", "vaneless"}
    paper = Registry(load_aircraft())
    assert "paper_uav_nf_h" not in paper.entries and "paper_uav_sixdof_specific_force" not in paper.entries
    assert paper.entries["paper_uav_nf_H"].function.n_in() == 1  # H = [I 0] of z alone, as before
    with pytest.raises(ConfigurationError, match="measurement must be one of paper, vaneless"):
        Registry(load_aircraft(), measurement="gps")


def test_settings_of_the_set(vaneless):
    st = FdiSettings.vaneless()
    assert st.measurement == "vaneless" and st.Rv == VANELESS_RV and VANELESS_RV[3] == pytest.approx(0.09)
    with pytest.raises(FdiSettingsError, match=r"Rv is a vane set's \(the default rates and vanes\) with the vaneless"):
        FdiSettings(measurement="vaneless").validate()
    paper = FdiSettings.paper()
    paper.use_measurement("vaneless")  # the paper's Rv is no default: it stays, and is refused
    with pytest.raises(FdiSettingsError, match=r"Rv is a vane set's \(the paper rates and vanes\)"):
        paper.validate()
    with pytest.raises(ScenarioFileError, match="fdi"):
        scenario_from_dict({"name": "x", "fdi": {"preset": "paper", "measurement": "vaneless"}})
    with pytest.raises(FdiSettingsError, match="measurement must be one of paper, vaneless"):
        FdiSettings(measurement="lidar").validate()
    with pytest.raises(FdiSettingsError, match="generated for 'vaneless'"):
        EmmaeFdi(vaneless, FdiSettings())
    st.use_measurement("paper")  # back: the Rv still at the set's default follows
    assert st.Rv == SENSOR_RV
    fdi = EmmaeFdi(vaneless, FdiSettings.vaneless())
    with pytest.raises(MeasurementError, match="y must have 5"):
        fdi.step(0.0, np.zeros(4), 30.0, np.zeros(5))
    # a scenario's [fdi] measurement key switches the set and its sensors' Rv, before the file's own Rv
    sc = scenario_from_dict({"name": "x", "fdi": {"measurement": "vaneless"}})
    assert sc.config.fdi.measurement == "vaneless" and sc.config.fdi.Rv == VANELESS_RV
    sc = scenario_from_dict({"name": "x", "fdi": {"measurement": "vaneless", "Rv": [0.01, 0.01, 0.01, 0.2, 0.2]}})
    assert sc.config.fdi.Rv == (0.01, 0.01, 0.01, 0.2, 0.2)
    with pytest.raises(ScenarioFileError, match="fdi.measurement"):
        scenario_from_dict({"name": "x", "fdi": {"measurement": "vanes"}})


def test_closed_loop_isolates_locks_without_vanes_and_replays(vaneless, tmp_path):
    st = FdiSettings.vaneless()
    st.supervisor.enabled = True
    for surface in ("da1", "de2", "dr"):
        faults = FaultSchedule([Fault(surface, "lock", 3.0, 30.0, value=-3 * DEG)])
        r = Simulation(SimConfig(duration=12.0, faults=faults, fdi=st, seed=4, reconfigure=False), vaneless).run()
        assert r.stopped is None and r.measurement == VANELESS_MEASUREMENT
        assert [(e.surface, e.kind) for e in r.events] == [(surface, "declared")]
        assert r.events[0].t - 3.0 < 3.0
        # alpha and beta are estimated, not measured: the estimate is far better than a 2 deg vane
        assert np.degrees(np.sqrt(np.mean((r.fdi_xhat[:, 3] - r["alpha"]) ** 2))) < 1.0
    assert r["y_az"].mean() == pytest.approx(-9.8, abs=0.3)
    r.write_log(tmp_path / "log.csv")
    rows = read_log(tmp_path / "log.csv", vaneless.registry.row)
    check_log(rows, st, row=vaneless.registry.row)  # a_z of -9.8 m/s^2 is no angle in degrees
    in_g = rows.copy()
    in_g[:, 4:6] /= 9.80665
    with pytest.raises(LogFormatError, match="column az: .* it looks like g; the log must be in m/s"):
        check_log(in_g, st, row=vaneless.registry.row)
    with pytest.raises(LogFormatError, match=r"the log's columns \(t, p, q, r, alpha, beta,"):  # paper rows, vane-less FDI
        replay_log([rows], tmp_path / "bad", vaneless, st, engine="python", row=Registry(load_aircraft()).row)
    summary = replay_log([rows], tmp_path / "out", vaneless, st, engine="python")
    assert [(e.surface, e.t) for e in summary.fdi.events] == [(e.surface, e.t) for e in r.events]
    with pytest.raises(SimulationError, match="generated for 'vaneless'"):
        Simulation(SimConfig(duration=1.0, fdi=FdiSettings()), vaneless).run()
    with pytest.raises(SimulationError, match="needs measured alpha and beta"):
        Simulation(SimConfig(duration=1.0, fdi=FdiSettings.vaneless(), control_source="measurement"), vaneless).run()


def test_c_library_of_the_set_agrees_with_the_python_binding(vaneless, tmp_path, rng):
    if find_compiler() is None:
        pytest.skip("no C compiler")
    from emmae.cli.main import main

    assert main(["codegen", "--library", "--measurement", "vaneless", "--out", str(tmp_path / "lib")]) == 0
    assert (tmp_path / "lib" / "paper_uav_vaneless_fdi.c").exists()
    config = (tmp_path / "lib" / "emmae_fdi_config.h").read_text()
    assert "#define EMMAE_NY 5 /* measurement: p q r ay az */" in config
    lib = compile_library(tmp_path / "lib", tmp_path / "libfdi.so", opt="-O1")
    st = FdiSettings.vaneless()
    st.supervisor.enabled = True
    c, py = CompiledFdi(vaneless, st, library=lib), EmmaeFdi(vaneless, st)
    t = 0.0
    for k in range(300):
        t += 0.01 if k != 150 else 0.4
        y = np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.3), -9.8 + rng.normal(0, 0.3)]
        if k == 40:
            y[4] = np.inf
        V, u = 30.0 + rng.normal(0, 1), np.clip(rng.normal(0, 0.05, 5), -0.3, 0.3)
        assert py.step(t, y, V, u) == bool(c.step(t, y, V, u))
        np.testing.assert_allclose(c.p, py.p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.xhat, py.xhat, rtol=0, atol=1e-9)
    assert py.skipped == c.skipped == 1
    assert abs(py.xhat[3]) < 0.3  # alpha from a_z near -g: the filters started where h says
    # the library's own defaults are the set's (its replay_example runs on them), and a vane set's
    # Rv is refused by emmae_init as by FdiSettings.validate
    import ctypes

    from emmae.codegen.fdi_settings import PAPER_RV, SENSOR_RV
    from emmae.fdi.compiled import CSettings

    so = ctypes.CDLL(str(lib))
    s = CSettings()
    so.emmae_default_settings(ctypes.byref(s))
    assert tuple(s.Rv) == tuple(FdiSettings.vaneless().Rv)
    buf = ctypes.create_string_buffer(so.emmae_size())
    assert so.emmae_init(buf, ctypes.byref(s)) == 0
    for rv in (SENSOR_RV, PAPER_RV):
        s.Rv[:] = rv
        assert so.emmae_init(buf, ctypes.byref(s)) != 0
