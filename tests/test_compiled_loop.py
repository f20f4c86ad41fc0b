"""The compiled closed loop (engine "compiled") against the Python loop, the reference: the same
numbers bit for bit, through every path of the C step (faults, turbulence, guidance, the second
fault, the healthy twin, the exact fallback, null-space injection, the vane-less set, stops)."""
import copy
import dataclasses
import json
import math

import numpy as np
import pytest

import emmae.sim.compiled_loop as compiled_loop
from emmae.allocation import AllocatorSettings, InjectionSettings
from emmae.codegen import FunctionSet
from emmae.fdi import FdiSettings
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.errors import SimulationError
from emmae.sim.metrics import metrics
from emmae.sim.scenario import load_scenario
from emmae.models.units import DEG


def _fly(cfg, fs, engine):
    c = copy.deepcopy(cfg)
    c.engine = engine
    return Simulation(c, fs).run()


def _events(r):
    return [(e.t, e.surface, e.kind, e.role, None if math.isnan(e.dhat) else e.dhat) for e in r.events]


def assert_same_run(cfg, fs):
    """Both engines fly ``cfg``: every logged number, event, count and metric identical."""
    a, b = _fly(cfg, fs, "python"), _fly(cfg, fs, "compiled")
    assert a.data.shape == b.data.shape
    bad = np.argwhere(~((a.data == b.data) | (np.isnan(a.data) & np.isnan(b.data))))
    assert bad.size == 0, (f"first difference at row {bad[0][0]}, column {a.history.columns[bad[0][1]][0]}: "
                           f"{a.data[tuple(bad[0])]!r} vs {b.data[tuple(bad[0])]!r}")
    for name in ("fdi_p", "fdi_surface_p", "fdi_filtered", "fdi_declared", "fdi_dhat", "fdi_xhat", "fdi_first"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), name
    assert _events(a) == _events(b)
    assert (a.skipped, a.stopped, a.stop_reason, a.degraded_time) == (b.skipped, b.stopped, b.stop_reason,
                                                                      b.degraded_time)
    assert json.dumps(metrics(a, "x"), sort_keys=True) == json.dumps(metrics(b, "x"), sort_keys=True)  # NaN-aware
    return a, b


def _scenario(name, duration=None, **changes):
    cfg = load_scenario(name).config
    if duration is not None:
        cfg.duration = duration
    for k, v in changes.items():
        setattr(cfg, k, v)
    return cfg


@pytest.mark.parametrize("name", ["golden-short", "paper-vi", "paper-vii", "paper-viii", "paper-viii-nofault",
                                  "paper-viii-nofault-nosup", "paper-ix", "paper-x"])
def test_paper_scenarios_fly_the_same_on_both_engines(compiled, name):
    a, _ = assert_same_run(_scenario(name), compiled)
    if "nofault" not in name:
        assert a.events  # the runs declare faults: the comparison covers the FDI's logic, not only its filters


def test_second_fault_and_reconfiguration_with_the_healthy_twin(compiled):
    faults = FaultSchedule([Fault("da1", "lock", 5.0, 25.0, value=-6 * DEG), Fault("de2", "lock", 12.0, 35.0)])
    cfg = SimConfig(duration=45.0, seed=5, turbulence="moderate", faults=faults, fdi=FdiSettings(), reconfigure=True)
    a, _ = assert_same_run(cfg, compiled)
    assert sum(e.kind == "declared" for e in a.events) >= 2  # merged limits: the healthy twin's QP ran


@pytest.mark.parametrize("kind", ["hardover", "float_sine", "float_square", "float_alpha", "loss"])
def test_every_fault_kind(compiled, kind):
    extra = dict(hardover=dict(direction=-1), float_sine=dict(amplitude=4 * DEG, period=2.0),
                 float_square=dict(low=-3 * DEG, high=2 * DEG, period=1.5), float_alpha=dict(offset=1 * DEG, gain=0.5),
                 loss=dict(factor=0.3))[kind]
    faults = FaultSchedule([Fault("de1", kind, 3.0, 12.0, **extra), Fault("dr", "lock", 6.0, 9.0)])
    assert_same_run(SimConfig(duration=16.0, seed=2, turbulence="light", faults=faults, fdi=FdiSettings()), compiled)


def test_exact_fallback_of_both_qps(compiled):
    """OSQP stopped after one iteration: every QP falls back to the exact bounded least squares in Python."""
    s = AllocatorSettings()
    alloc = dataclasses.replace(s, osqp={**s.osqp, "max_iter": 1})
    faults = FaultSchedule([Fault("da2", "lock", 2.0, 8.0, value=4 * DEG)])
    cfg = SimConfig(duration=10.0, seed=1, faults=faults, fdi=FdiSettings(), allocator=alloc)
    a, _ = assert_same_run(cfg, compiled)
    assert a["cmd_da1"].std() > 0


def test_blocks_and_event_drains_resume_where_they_stopped(compiled, monkeypatch):
    monkeypatch.setattr(compiled_loop, "BLOCK", 37)
    monkeypatch.setattr(compiled_loop, "EVENT_CAPACITY", 5)
    a, _ = assert_same_run(_scenario("golden-short", 60.0), compiled)
    assert len(a.events) > 1


def test_injection_measurement_control_and_estimate_commands(compiled):
    faults = FaultSchedule([Fault("da1", "lock", 4.0, 14.0, value=3 * DEG)])
    cfg = SimConfig(duration=18.0, seed=8, faults=faults, fdi=FdiSettings(), injection=InjectionSettings(pause=False),
                    control_source="measurement", allocator=AllocatorSettings(failed_command="estimate"),
                    steady_wind=(2.0, -1.0, 0.0), turbulence="severe", rotational_gusts=False, substeps=2)
    assert_same_run(cfg, compiled)


def test_injection_paused_by_the_fdi(compiled):
    """The pause reads the FDI's excited and declared flags of the step in both engines, the exact
    fallback's preferred deflection included (OSQP stopped after two iterations)."""
    s = AllocatorSettings()
    faults = FaultSchedule([Fault("de1", "lock", 3.0, 11.0, value=4 * DEG)])
    cfg = SimConfig(duration=14.0, seed=3, faults=faults, fdi=FdiSettings(), turbulence="moderate",
                    injection=InjectionSettings(), allocator=dataclasses.replace(s, osqp={**s.osqp, "max_iter": 2}))
    a, _ = assert_same_run(cfg, compiled)
    assert any(e.kind == "declared" and e.surface == "de1" for e in a.events)
    cfg.injection = InjectionSettings(pause=False)
    b = _fly(cfg, compiled, "compiled")
    k = np.searchsorted(a.t, 3.0)
    assert np.array_equal(a.data[:k], b.data[:k]) and not np.array_equal(a["cmd_da1"], b["cmd_da1"])


def test_injection_in_the_healthy_null_space(compiled, monkeypatch):
    """With ``healthy`` the pattern changes with the declared surfaces mid-block (the C loop asks
    for the rows of the new pattern): da1 then de2 locked, both engines to the same numbers; the
    paused injection's run is the same until da1 is declared, and differs after it."""
    from emmae.allocation import NullSpaceInjection

    monkeypatch.setattr(compiled_loop, "BLOCK", 301)
    faults = FaultSchedule([Fault("da1", "lock", 3.0, 22.0, value=2 * DEG), Fault("de2", "lock", 10.0, 22.0)])
    cfg = SimConfig(duration=26.0, seed=4, faults=faults, fdi=FdiSettings(), turbulence="light",
                    rotational_gusts=False, injection=InjectionSettings(healthy=True))
    a, _ = assert_same_run(cfg, compiled)
    dec = [(e.t, e.surface) for e in a.events if e.kind == "declared"]
    assert [s for _, s in dec][:2] == ["da1", "de2"], a.events
    asked, offset = [], NullSpaceInjection.offset
    monkeypatch.setattr(NullSpaceInjection, "offset", lambda self, t, declared=None:
                        asked.append(tuple(np.flatnonzero(declared))) or offset(self, t, declared))
    _fly(cfg, compiled, "compiled")
    assert {(), (0,), (0, 3)} <= set(asked)  # the compiled engine's rows of each declared set
    cfg.injection = InjectionSettings()
    b = _fly(cfg, compiled, "compiled")
    k0, k1 = np.searchsorted(a.t, dec[0][0]), np.searchsorted(a.t, dec[1][0])
    assert np.array_equal(a.data[:k0], b.data[:k0])  # paused alike until da1 is declared ...
    assert not np.array_equal(a["cmd_de1"][k0:k1], b["cmd_de1"][k0:k1])  # ... then only healthy injects
    # the exact fallback's preferred deflection after the rows changed (OSQP stopped after two iterations)
    s = AllocatorSettings()
    cfg.injection = InjectionSettings(healthy=True)
    cfg.allocator = dataclasses.replace(s, osqp={**s.osqp, "max_iter": 2})
    monkeypatch.setattr(NullSpaceInjection, "offset", offset)
    monkeypatch.setattr(compiled_loop, "BLOCK", 7)
    assert_same_run(cfg, compiled)


def test_mmae_bank_and_no_fdi(compiled):
    faults = FaultSchedule([Fault("de1", "lock", 3.0, 9.0, value=-4 * DEG)])
    assert_same_run(SimConfig(duration=12.0, seed=4, faults=faults, fdi=FdiSettings(), fdi_kind="mmae"), compiled)
    assert_same_run(SimConfig(duration=8.0, seed=4, faults=faults, integrator="euler"), compiled)


def test_vaneless_measurement_set(compiled):
    fs = FunctionSet(backend="compiled", measurement="vaneless")
    faults = FaultSchedule([Fault("dr", "lock", 3.0, 10.0, value=5 * DEG)])
    assert_same_run(SimConfig(duration=14.0, seed=6, faults=faults, fdi=FdiSettings.vaneless(),
                              turbulence="moderate"), fs)


def test_stops_are_the_same(compiled):
    # an elevator hardover at 20 m altitude flies into the ground
    faults = FaultSchedule([Fault("de1", "hardover", 1.0, direction=1), Fault("de2", "hardover", 1.0, direction=1)])
    a, _ = assert_same_run(SimConfig(duration=30.0, altitude=20.0, faults=faults, seed=1), compiled)
    assert a.stop_reason is not None and a.t[-1] < 30.0


def test_a_stop_the_python_checks_would_not_make_is_an_error(compiled, monkeypatch):
    """The C step's stop tests and the Python checks are one rule: where they disagree the run
    raises rather than skipping the rest of the block."""
    import emmae.sim.compiled_loop as cl

    faults = FaultSchedule([Fault("de1", "hardover", 1.0, direction=1), Fault("de2", "hardover", 1.0, direction=1)])
    monkeypatch.setattr(cl, "check_state", lambda *a, **k: None)
    with pytest.raises(SimulationError, match="the two engines disagree"):
        _fly(SimConfig(duration=30.0, altitude=20.0, faults=faults, seed=1), compiled, "compiled")


def test_unsupported_configurations_are_refused(compiled):
    with pytest.raises(SimulationError, match="engine 'compiled' flies plant 'emmae' with solver 'osqp'"):
        SimConfig(engine="compiled", solver="daqp").validate()
    with pytest.raises(SimulationError, match="engine must be one of"):
        SimConfig(engine="fortran").validate()
    with pytest.raises(SimulationError, match="needs FunctionSet\\(backend='compiled'\\)"):
        Simulation(SimConfig(duration=1.0, engine="compiled"), FunctionSet(backend="casadi")).run()


def test_scenario_files_choose_the_engine():
    from emmae.sim.errors import ScenarioFileError
    from emmae.sim.scenario import scenario_from_dict

    assert scenario_from_dict({"name": "x", "simulation": {"engine": "python"}}).config.engine == "python"
    with pytest.raises(ScenarioFileError, match="simulation.engine"):
        scenario_from_dict({"name": "x", "simulation": {"engine": "fortran"}})


def test_qp_path_gives_the_python_allocators_deflections(compiled, rng):
    """The compiled step's QP path (OSQP's embedded code, the certificate, the degraded mode) on a
    sequence of allocations: the persistent Python allocator's deflections, bit for bit."""
    from emmae.allocation import ControlAllocator

    settings = AllocatorSettings(failed_command="estimate")
    al = ControlAllocator.from_functions(compiled, settings=settings)
    n, N = 400, al.n
    v = rng.normal(0, 1, (n, 3)) * [0.03, 0.15, 0.03] * rng.choice([0.1, 1.0, 5.0], (n, 1))
    prev = rng.uniform(-20 * DEG, 20 * DEG, (n, N))
    fixed = (rng.random((n, N)) < 0.2).astype(float)
    fixed[::50] = 1.0  # every surface merged: the degraded mode
    value = rng.uniform(-15 * DEG, 15 * DEG, (n, N)) * fixed
    delta, ok, _ = compiled_loop.allocate_many(ControlAllocator.from_functions(compiled, settings=settings),
                                               v, prev, fixed, value)
    assert ok.mean() > 0.95
    for j in range(n):
        al.failed = {i: value[j, i] for i in range(N) if fixed[j, i]}
        r = al.allocate(v[j], prev[j])
        if ok[j]:
            assert np.array_equal(delta[j], r.delta), j
        if fixed[j].all():
            assert r.degraded and np.array_equal(delta[j], value[j])
