"""Any set of surfaces: made-up aircraft of 3 and 8 surfaces through codegen, the bank, the
allocator, the C library, a short closed loop and a replay; the V-tail built in."""
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from emmae.allocation import AllocationError, ControlAllocator
from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.codegen.generate import generate_c
from emmae.codegen.library import compile_library, generate_library
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings
from emmae.fdi.logs import LogMapError, load_map, map_from_dict
from emmae.fdi.replay import read_log, replay_log
from emmae.models import HypothesisError, load_aircraft, single_fault, trim_straight_level
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.errors import FaultScheduleError, ScenarioFileError
from emmae.sim.runner import run_scenario
from emmae.sim.scenario import load_scenario, scenario_from_dict

from made_up_aircraft import made_up, made_up_raw
from emmae.models.units import DEG

COUNTS = (3, 8)


@pytest.fixture(scope="module", params=COUNTS, ids=lambda n: f"{n}surfaces")
def case(request):
    """(aircraft, functions on CasADi's virtual machine): nothing compiled for the whole set."""
    ac = made_up(request.param)
    return ac, FunctionSet(ac, backend="casadi")


def test_layouts_hypotheses_and_bank_follow_the_file(case):
    ac, fs = case
    reg, n = fs.registry, ac.n_surfaces
    names = tuple(made_up_raw(n)["surfaces"])
    assert reg.surfaces.names == names == ac.surface_layout.names
    assert reg.filter_names() == ["nf", *names]
    assert reg.bank_sizes() == [5] + [6] * n
    assert len(reg.second) == n * (n - 1) and len(reg.mmae) == n
    assert len(reg.filter_names("mmae")) == 1 + 3 * n
    assert reg.row.columns == ("t", "p", "q", "r", "alpha", "beta", "V", *names)
    assert f"{ac.name}_{names[-1]}_{names[0]}_F" in reg.entries  # a second-fault pair, named after both
    with pytest.raises(HypothesisError, match=f"unknown surface 'da1'; expected one of {', '.join(names)}"):
        reg.augmented(single_fault("da1"))


def test_effectiveness_and_input_jacobian_hand_derived(case, rng):
    """B is the file's columns, and each column of G (Eq. 17) is I^-1 qbar S [b CL, c CM, b CN]."""
    ac, fs = case
    B = np.asarray(fs["effectiveness"](np.zeros(5), 30.0))
    np.testing.assert_array_equal(B, ac.effectiveness)
    Ixx, Iyy, Izz, Ixz = ac.inertia[0, 0], ac.inertia[1, 1], ac.inertia[2, 2], ac.inertia[0, 2]
    D1 = Ixx * Izz - Ixz**2
    for _ in range(3):
        x = np.r_[rng.normal(0, 0.3, 3), rng.uniform(-0.2, 0.2, 2)]
        u, V = rng.uniform(-0.3, 0.3, ac.n_surfaces), rng.uniform(15, 45)
        G = np.asarray(fs["nf_G"](x, u, V))
        qS = 0.5 * ac.rho * V**2 * ac.S
        for j, s in enumerate(ac.surfaces.values()):
            expected = [qS * ac.b * (Izz * s.CL - Ixz * s.CN) / D1, qS * ac.c * s.CM / Iyy,
                        qS * ac.b * (Ixx * s.CN - Ixz * s.CL) / D1, 0.0, 0.0]
            np.testing.assert_allclose(G[:, j], expected, rtol=1e-12, atol=1e-15)


def test_trim_uses_the_trim_surfaces(case):
    ac, _ = case
    t = trim_straight_level(ac, 30.0)
    on = [i for i, s in enumerate(ac.surfaces.values()) if s.trim]
    assert np.all(t.surfaces[on] == t.elevator) and np.all(np.delete(t.surfaces, on) == 0.0)


def test_allocator_is_3_by_n_and_named(case):
    ac, fs = case
    al = ControlAllocator.from_functions(fs)
    n = ac.n_surfaces
    assert al.B.shape == (3, n) and al.names == ac.surface_layout.names
    assert al.null_space().shape == (n, n - 3)
    v = np.array([0.004, 0.01, -0.002])
    r = al.allocate(v)
    assert r.attainable and np.allclose(al.B @ r.delta, v, atol=1e-6)
    last = ac.surface_layout.names[-1]
    al.merge_limits(last, 2 * DEG)
    r = al.allocate(v)
    assert r.delta[-1] == pytest.approx(2 * DEG, abs=1e-9) and al.surface_index(last) == n - 1
    with pytest.raises(AllocationError, match="unknown surface 'dr'"):
        al.merge_limits("dr", 0.0)


def test_generated_c_and_the_c_library_for_the_surface_set(case, tmp_path, rng):
    """The aircraft's C compiles under the strict flags (the 3-surface one, all of it; both, the FDI
    library) and the C library's FDI agrees with the Python binding sample by sample."""
    if find_compiler() is None:
        pytest.skip("no C compiler")
    ac, fs = case
    n = ac.n_surfaces
    if n == 3:
        c_path, _ = generate_c(fs.registry, tmp_path / "gen")
        assert f"{ac.name}_ail_F" in c_path.read_text()
        compiled = FunctionSet(ac, backend="compiled")
        x, u = np.array([0.1, -0.2, 0.3, 0.05, 0.02]), rng.uniform(-0.2, 0.2, n)
        for name in ("nf_f", "ail_F", "elev_rud_G"):
            z = x if name.startswith("nf") else np.r_[x, 0.03]
            args = [z, u, 30.0] + ([0.01] if name == "elev_rud_G" else [])
            np.testing.assert_allclose(np.asarray(compiled[name](*args)), np.asarray(fs[name](*args)), rtol=1e-12)
    files = generate_library(fs.registry, tmp_path / "lib")
    config = (tmp_path / "lib" / "emmae_fdi_config.h").read_text()
    assert f"#define EMMAE_NSURF {n}" in config and f"#define EMMAE_NFILT {n + 1}" in config
    assert any(f.name == f"{ac.name}_fdi.c" for f in files)
    lib = compile_library(tmp_path / "lib", tmp_path / "libfdi.so", opt="-O1")
    st = FdiSettings()
    st.supervisor.enabled = True
    c, py = CompiledFdi(fs, st, library=lib), EmmaeFdi(fs, st)
    rng2 = np.random.default_rng(7)
    t = 0.0
    for k in range(400):
        t += 0.01 if k != 200 else 0.5
        y = np.r_[rng2.normal(0, 0.05, 3), 0.06 + rng2.normal(0, 0.02), rng2.normal(0, 0.02)]
        if k == 50:
            y[1] = np.nan
        V = 30.0 + rng2.normal(0, 1)
        u = np.clip(rng2.normal(0, 0.05, n), -0.3, 0.3)
        assert py.step(t, y, V, u) == bool(c.step(t, y, V, u))
        np.testing.assert_allclose(c.p, py.p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.xhat, py.xhat, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(c.declared, py.declared)
    assert py.skipped == c.skipped == 1


def test_short_closed_loop_isolates_a_lock_and_replays(case, tmp_path):
    """A lock on the last surface from 2 s: the run flies, the right surface is declared and nothing
    else; the time history and the replay log are named after the aircraft's surfaces."""
    ac, fs = case
    names = ac.surface_layout.names
    st = FdiSettings()
    st.supervisor.enabled = True
    faults = FaultSchedule([Fault(names[-1], "lock", 2.0, 30.0, value=6 * DEG)])
    r = Simulation(SimConfig(duration=12.0, faults=faults, fdi=st, seed=2), fs).run()
    assert r.stopped is None and r.surfaces == ac.surface_layout
    assert r[f"true_{names[-1]}"][-1] == pytest.approx(6 * DEG, abs=1e-9)
    declared = {e.surface for e in r.events if e.kind == "declared"}
    assert declared == {names[-1]}, r.events
    r.write_log(tmp_path / "log.csv")
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    assert header == list(fs.registry.row.columns)
    summary = replay_log([read_log(tmp_path / "log.csv", fs.registry.row)], tmp_path / "out", fs, st, engine="python")
    assert [e.surface for e in summary.fdi.events] == [e.surface for e in r.events]
    fdi_header = (tmp_path / "out" / "fdi.csv").read_text().splitlines()[0].split(",")
    assert f"fault_{names[-1]}" in fdi_header and "fault_dr" not in fdi_header
    with pytest.raises(FaultScheduleError, match=f"unknown surface 'dr'; expected one of {', '.join(names)}"):
        Simulation(SimConfig(duration=1.0, faults=FaultSchedule([Fault("dr", "lock", 0.5)])), fs).run()
    # the figures: one panel per surface (and per filter), labelled from the aircraft file
    from emmae.sim.figures import controls, probabilities, write_all

    (tmp_path / "fig").mkdir()
    assert len(write_all(r, tmp_path / "fig")) >= 5
    fig = controls(r)
    assert len(fig.axes) == len(names) and fig.axes[0].get_ylabel().startswith(ac.surface_layout.descriptions[0] or names[0])
    assert len(probabilities(r).axes) == len(names) + 1


def test_scenarios_and_log_maps_name_unknown_surfaces(tmp_path):
    """A fault or a log-map surface the aircraft does not have is an error naming it and the
    aircraft's surfaces; so is a map that leaves one of them out."""
    data = {"name": "x", "simulation": {"aircraft": "vtail_uav"},
            "faults": [{"surface": "dr", "kind": "lock", "start": 1.0}]}
    with pytest.raises(ScenarioFileError, match=r"faults\[0\]\.surface: unknown surface 'dr'; the aircraft has "
                                                r"da1, da2, rv1, rv2") as err:
        scenario_from_dict(data)
    assert err.value.key == "faults[0].surface"
    data["faults"][0]["surface"] = "rv1"
    assert scenario_from_dict(data).aircraft == "vtail_uav"
    # a scenario of the paper aircraft flown on the V-tail
    sc_path = tmp_path / "s.toml"
    sc_path.write_text('name = "s"\n[simulation]\nduration = 1.0\n[[faults]]\nsurface = "de1"\nkind = "lock"\nstart = 0.5\n')
    with pytest.raises(ScenarioFileError, match="unknown surface 'de1'; the aircraft has da1, da2, rv1, rv2"):
        run_scenario(str(sc_path), aircraft="vtail_uav")
    # and one written for the V-tail without naming it, flown with --aircraft: checked against the V-tail
    sc_path.write_text(sc_path.read_text().replace('"de1"', '"rv1"'))
    with pytest.raises(ScenarioFileError, match="unknown surface 'rv1'; the aircraft has da1, da2, de1, de2, dr"):
        load_scenario(str(sc_path))
    assert load_scenario(str(sc_path), load_aircraft("vtail_uav").surface_layout).config.faults.faults[0].surface == "rv1"
    vt = load_aircraft("vtail_uav").surface_layout
    with pytest.raises(LogMapError, match=r"surfaces\.de1: .*not a surface of the aircraft model \(surfaces: da1, da2, rv1, rv2\)"):
        load_map("px4", vt)
    d = tomllib.loads(resources.files("emmae.fdi").joinpath("maps", "px4.toml").read_text())
    d["surfaces"] = {"da1": d["surfaces"]["da1"], "da2": d["surfaces"]["da2"], "rv1": d["surfaces"]["de1"]}
    with pytest.raises(LogMapError, match=r"surfaces\.rv2"):
        map_from_dict(d, "m.toml", vt)
    d["surfaces"]["rv2"] = d["surfaces"]["rv1"]
    assert tuple(map_from_dict(d, "m.toml", vt).surfaces) == vt.names


def test_surface_force_terms_reach_the_plant_the_filters_and_jsbsim(tmp_path):
    """A surface's wind-frame force effectiveness (CY of a rudder): the 6-DOF force, the reduced model's
    sideslip equation and the JSBSim export all carry qbar S CY delta; without it the terms are absent."""
    import casadi as ca

    from emmae.models import ReducedModel, SixDofModel, aircraft_from_dict
    from emmae.models.jsbsim_export import export_jsbsim

    raw = made_up_raw(3)
    raw["surfaces"]["rud"]["CY"] = 0.15
    ac, plain = aircraft_from_dict(raw), made_up(3)
    assert ac.surfaces["rud"].CY == 0.15 and plain.surfaces["rud"].CY == 0.0
    V, alpha, beta, d = 30.0, 0.05, 0.02, 0.1
    u = np.array([0.0, 0.0, d])
    qS = 0.5 * ac.rho * V**2 * ac.S
    red, red0 = ReducedModel(ac), ReducedModel(plain)
    f = ca.Function("f", [red.x, red.u, red.V], [red.f])
    f0 = ca.Function("f", [red0.x, red0.u, red0.V], [red0.f])
    x = np.array([0.1, 0.0, -0.05, alpha, beta])
    diff = np.asarray(f(x, u, V) - f0(x, u, V)).ravel()
    np.testing.assert_allclose(diff, [0, 0, 0, 0, qS * 0.15 * d / (ac.m * V)], rtol=1e-12, atol=1e-15)
    six, six0 = SixDofModel(ac), SixDofModel(plain)
    s = np.zeros(12)
    s[3:6] = V * np.array([math.cos(alpha) * math.cos(beta), math.sin(beta), math.sin(alpha) * math.cos(beta)])
    g = ca.Function("g", [six.s, six.u, six.thrust, six.wind, six.gust], [six.f])
    g0 = ca.Function("g", [six0.s, six0.u, six0.thrust, six0.wind, six0.gust], [six0.f])
    dv = np.asarray(g(s, u, 0.0, np.zeros(3), np.zeros(3)) - g0(s, u, 0.0, np.zeros(3), np.zeros(3))).ravel()[3:6]
    Cbw_y = np.array([-math.cos(alpha) * math.sin(beta), math.cos(beta), -math.sin(alpha) * math.sin(beta)])
    np.testing.assert_allclose(dv, qS * 0.15 * d / ac.m * Cbw_y, rtol=1e-12, atol=1e-15)
    with_cy = export_jsbsim(ac, tmp_path / "cy").read_text()
    without = export_jsbsim(plain, tmp_path / "plain").read_text()
    assert "aero/force/side_rud" in with_cy and "aero/force/side_rud" not in without


def test_vtail_table_pairs_fault_slots_and_counts_never():
    """`emmae table --vtail`: each fault slot of a scenario beside the paper aircraft's same slot, medians
    over the seeds with a never-isolated run counted as infinitely late, false declarations per scenario."""
    import pandas as pd

    from emmae.sim.report import TABLE_SCENARIOS, vtail_table

    def rows(surface, times, fa, preset):
        return [{"run_id": f"{surface}{preset}{seed}", "seed": seed, "base": "paper-vii", "fdi.preset": preset,
                 "error": None, "fault_index": 2, "surface": surface, "kind": "lock", "start": 130.0, "end": 160.0,
                 "isolation": t, "removal": None if t is None else 0.5, "isolation_filtered": None,
                 "removal_filtered": None, "declared": t, "false_alarm_time": f}
                for seed, t, f in zip((1, 2, 3), times, fa)]

    vt = pd.DataFrame(rows("rv1", [1.0, 2.0, None], [0.0, 1.5, 0.0], "default")
                      + rows("rv1", [3.0, 3.0, 3.0], [0.0] * 3, "paper"))
    pa = pd.DataFrame(rows("dr", [4.0, 5.0, 6.0], [0.0] * 3, "default") + rows("dr", [9.0] * 3, [0.0] * 3, "paper"))
    text = vtail_table(vt, pa, (1, 3))
    assert "paper-vii" in TABLE_SCENARIOS
    paper, default = text.split("\n\nemmae's default FDI")
    assert paper.startswith("The paper's FDI configuration, V-tail beside the paper aircraft:")
    assert len([ln for ln in text.splitlines() if ln.startswith("| paper-")]) == 2  # the scenarios flown only
    line = [ln for ln in default.splitlines() if "rv1 lock" in ln][0]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1:] == ["rv1 lock 130-160 s", "2.00", "never (1/3)", "0.50", "0.50", "1/3, worst 1.50 s",
                         "dr lock", "5.00", "0.50"]
    assert [c.strip() for c in [ln for ln in paper.splitlines() if "rv1 lock" in ln][0].strip("|").split("|")][2] == "3.00"
    assert all(ln.count("|") == 11 for ln in text.splitlines() if ln.startswith("|"))
