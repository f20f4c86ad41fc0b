"""The EMMAE FDI: Bayes recursion, covariance health, closed-loop isolation, replay, MMAE baseline."""
import json
import math

import casadi as ca
import numpy as np
import pytest

from emmae.codegen import FastFunction, FunctionSet, bayes_update
from emmae.fdi import EmmaeFdi, FdiSettings, FdiSettingsError, FilterBank, LogFormatError, MeasurementError
from emmae.fdi.replay import read_log, replay, write_outputs
from emmae.models import SURFACES, trim_straight_level
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.models.units import DEG


def bayes_function(n):
    lp, ll, fl = ca.SX.sym("lp", n), ca.SX.sym("ll", n), ca.SX.sym("fl")
    return FastFunction(ca.Function("bayes", [lp, ll, fl], [bayes_update(lp, ll, fl)]))


def test_bayes_two_hypotheses_by_hand():
    f = bayes_function(2)
    prior = np.array([0.7, 0.3])
    L = np.array([0.2, 0.9])  # likelihoods
    post = f(np.log(prior), np.log(L), 0.001)[0].copy()
    expected = prior * L / np.sum(prior * L)  # 0.14 / 0.41, 0.27 / 0.41
    np.testing.assert_allclose(post, expected, rtol=1e-14)
    # floor: a hypothesis pushed below it sits exactly at it, the rest shares the remainder
    post = f(np.log([0.5, 0.5]), [0.0, -50.0], 0.001)[0]
    np.testing.assert_allclose(post, [0.999, 0.001], rtol=1e-14)


def test_no_underflow_after_1e5_wrong_steps():
    f = bayes_function(6)
    f.args[1][:] = [-800.0, 0.0, -3.0, -1e4, -2.0, -1.0]
    f.args[2][:] = 0.001
    p = np.full(6, 1 / 6)
    for _ in range(100_000):
        np.log(p, out=f.args[0])
        f.eval()
        p = f.out[0]
    assert np.all(np.isfinite(p)) and abs(p.sum() - 1) < 1e-12 and p.min() >= 0.001 - 1e-15
    assert p[1] == pytest.approx(1 - 5 * 0.001)


def synthetic_flight(compiled, n, seed=0, fault=None):
    """Measurements of the reduced model itself at trim, with Sec. VI.A noise (open loop)."""
    ac = compiled.aircraft
    trim = trim_straight_level(ac, 30.0)
    f = compiled.fast("nf_f")
    rng = np.random.default_rng(seed)
    sig = np.array([5 * DEG] * 3 + [2 * DEG] * 2)
    x = np.array([0, 0, 0, trim.alpha, 0.0])
    u = trim.surfaces.copy()
    for k in range(n):
        cmd = u + 0.5 * DEG * np.sin(2 * np.pi * 0.3 * k * 0.01 + np.arange(5))
        true = cmd.copy()
        if fault is not None and k >= fault[1]:
            true[fault[0]] = fault[2]
        yield k * 0.01, x + sig * rng.standard_normal(5), cmd
        xd = f(x, true, 30.0)[0]
        x = x + 0.01 * xd
        x[:3] *= 0.995  # a little damping keeps the open-loop reduced model near trim


def test_probabilities_stay_valid_and_P_stays_positive_definite_for_an_hour(compiled):
    bank = FilterBank(compiled, FdiSettings())
    fdi = EmmaeFdi(compiled, FdiSettings())
    u_prev = None
    worst_asym, worst_eig = 0.0, np.inf
    for t, y, cmd in synthetic_flight(compiled, 360_000, seed=1, fault=(2, 180_000, -1 * DEG)):
        fdi.step(t, y, 30.0, cmd if u_prev is None else u_prev)
        u_prev = cmd
        if int(round(t * 100)) % 20_000 == 0:
            p = fdi.p
            assert np.all(p >= 0.001 - 1e-15) and abs(p.sum() - 1) < 1e-12
            for k in range(fdi.n_filters):
                P = fdi.covariance(k)
                worst_asym = max(worst_asym, np.max(np.abs(P - P.T)))
                worst_eig = min(worst_eig, np.min(np.linalg.eigvalsh(P)))
    assert worst_asym == 0.0 and worst_eig > 0
    assert fdi.n_filters == bank.n_filters == 6


def closed_loop(compiled, faults, duration, seed=5, declared_deg=None, **fdi_kw):
    st = FdiSettings(**fdi_kw)
    st.supervisor.enabled = True
    if declared_deg is not None:
        st.supervisor.declared_deg = declared_deg
    cfg = SimConfig(duration=duration, faults=FaultSchedule(faults), fdi=st, seed=seed, reconfigure=False)
    return Simulation(cfg, compiled).run()


@pytest.mark.parametrize("surface", SURFACES.names)
def test_lock_at_plus_4_deg_is_isolated_estimated_and_removed(compiled, surface):
    r = closed_loop(compiled, [Fault(surface, "lock", 10.0, 40.0, value=4 * DEG)], 52.0)
    ev = [(e.surface, e.kind) for e in r.events]
    assert ev == [(surface, "declared"), (surface, "removed")], r.events
    declared, removed = r.events
    assert 10.0 < declared.t < 30.0 and 40.0 < removed.t < 50.0
    i = SURFACES.index(surface)
    err = np.degrees(r.fdi_dhat[(r.t >= 30.0) & (r.t < 40.0), i]) - 4.0
    # the deflection estimate converged: no bias, and its noise (a random walk of q_delta against
    # the measurements: about 0.2 deg RMS with the default 1e-4 rad^2/s, 0.4 with 1e-3) bounded
    assert abs(err.mean()) < 0.25 and np.sqrt(np.mean(err ** 2)) < 0.6, (err.mean(), np.sqrt(np.mean(err ** 2)))


def test_fault_free_flight_declares_nothing(compiled):
    r = closed_loop(compiled, [], 300.0, seed=6)
    assert r.events == []
    assert np.mean(r.fdi_p[r.t > 20, 0]) > 0.95


def test_floating_square_wave_is_isolated(compiled):
    r = closed_loop(compiled, [Fault("da2", "float_square", 10.0, 40.0, low=-3 * DEG, high=3 * DEG, period=4.0)], 45.0)
    declared = [e for e in r.events if e.kind == "declared"]
    assert {e.surface for e in declared} == {"da2"} and declared[0].t < 20.0
    window = (r.t > 20.0) & (r.t < 40.0)
    # a 6 deg jump every 2 s briefly favours the no-fault filter: the declaration may drop out for a moment
    assert np.mean(r.fdi_declared[window, SURFACES.index("da2")]) > 0.7


def test_the_removed_metric_is_the_fdis_removal_after_the_faults_end(compiled):
    """metrics' ``removed``: the removal event of the surface's declaration after the fault's end,
    in seconds after it; None for a fault still on when the run ends."""
    from emmae.sim.metrics import fault_metrics

    faults = [Fault("da1", "lock", 5.0, 15.0, value=4 * DEG), Fault("de1", "lock", 20.0, 40.0, value=-6 * DEG)]
    r = closed_loop(compiled, faults, 30.0)
    removed = [e.t for e in r.events if e.surface == "da1" and e.kind == "removed"]
    assert len(removed) == 1 and removed[0] > 15.0, r.events
    m = fault_metrics(r)
    assert m[0]["removed"] == round(removed[0] - 15.0, 4) and m[1]["removed"] is None
    assert m[1]["declared"] is not None


def test_two_simultaneous_faults_isolated_in_order(compiled):
    faults = [Fault("da1", "lock", 10.0, 70.0, value=4 * DEG), Fault("de1", "lock", 25.0, 50.0, value=3 * DEG)]
    r = closed_loop(compiled, faults, 80.0)
    decl = [(e.surface, e.role) for e in r.events if e.kind == "declared"]
    assert decl[:2] == [("da1", "first"), ("de1", "second")], r.events
    first = next(e for e in r.events if e.surface == "de1" and e.kind == "declared")
    assert 25.0 < first.t < 45.0
    removed = [e.surface for e in r.events if e.kind == "removed"]
    assert removed[:2] == ["de1", "da1"]
    # the bank stayed N + 1 filters and the first fault's estimate was frozen before the second fault;
    # the second fault's onset pulls it before p_da1 falls below 0.9: on seeds 1-10 the frozen value
    # is 0.3-1.1 deg high, 0.74 deg on this seed (0.2-1.1 deg, 0.63 here, with declared_deg = 0 and
    # no servo model; python benchmarks/frozen_estimate.py)
    assert r.fdi_p.shape[1] == 6
    k = np.searchsorted(r.t, 40.0)
    assert abs(r.fdi_dhat[k, 0] - 4 * DEG) < 1.2 * DEG
    assert abs(r.fdi_dhat[k, SURFACES.index("de1")] - 3 * DEG) < 0.7 * DEG


@pytest.mark.parametrize("seed", [1, 2, 5])
def test_first_fault_clearing_before_the_second_is_removed_at_once(compiled, seed):
    """da1 locked 10-40 s, de1 20-70 s: da1's removal follows its clearing while de1 persists
    (second-fault release), and nothing else is declared."""
    faults = [Fault("da1", "lock", 10.0, 40.0, value=4 * DEG), Fault("de1", "lock", 20.0, 70.0, value=3 * DEG)]
    r = closed_loop(compiled, faults, 74.0, seed=seed)
    ev = [(e.surface, e.kind, e.role) for e in r.events]
    assert ev == [("da1", "declared", "first"), ("de1", "declared", "second"), ("da1", "removed", "first"),
                  ("de1", "removed", "first")], r.events
    assert 40.0 < r.events[2].t < 42.0 and 70.0 < r.events[3].t < 72.0
    # while de1 alone persists its estimate is the held one
    k = np.searchsorted(r.t, 60.0)
    assert abs(r.fdi_dhat[k, SURFACES.index("de1")] - 3 * DEG) < 0.7 * DEG


def test_null_space_injection_isolates_a_near_trim_lock_sooner_at_no_flight_cost(compiled):
    """de1 locked at -1 deg (near its trim) in light turbulence, seeds 1-3: with 1 deg of
    null-space injection every seed declares it within 1.5 s and sooner than without; before
    the fault the injection moves roll, pitch and altitude by less than 0.1 deg / 0.1 m RMS."""
    from emmae.allocation import InjectionSettings
    from emmae.sim.metrics import disturbance

    times, cost = {False: [], True: []}, {False: [], True: []}
    for inj in (False, True):
        for seed in (1, 2, 3):
            st = FdiSettings()
            st.supervisor.enabled = True
            cfg = SimConfig(duration=25.0, faults=FaultSchedule([Fault("de1", "lock", 10.0, 25.0, value=-1 * DEG)]),
                            fdi=st, seed=seed, reconfigure=False, turbulence="light",
                            rotational_gusts=False,  # the paper's turbulence (README: "Rotational gusts and the FDI")
                            injection=InjectionSettings() if inj else None)
            r = Simulation(cfg, compiled).run()
            dec = [e for e in r.events if e.kind == "declared"]
            assert [e.surface for e in dec][:1] == ["de1"], r.events
            times[inj].append(dec[0].t - 10.0)
            cost[inj].append(disturbance(r))
    assert max(times[True]) <= 1.5 and np.median(times[True]) < np.median(times[False]), times
    for a, b in zip(cost[True], cost[False]):
        assert abs(a["phi_deg"] - b["phi_deg"]) < 0.1 and abs(a["theta_deg"] - b["theta_deg"]) < 0.1
        assert abs(a["altitude_m"] - b["altitude_m"]) < 0.1


def test_paused_injection_does_not_hand_a_fast_float_to_its_twin(compiled):
    """de1 floating as a +-5 deg square wave of 1 s period, straight and level in moderate and
    severe turbulence (robustness's case), seeds 1-4: with the injection running on through the
    fault, the elevators' null-space pattern no longer cancels (de1 does not follow its share) and
    most runs isolate or declare de2 for a while; paused while the FDI excites or has declared a
    surface, none of the 8 runs does."""
    import tomllib
    from importlib import resources

    from emmae.sim.runner import run_scenario
    from emmae.sim.scenario import scenario_from_dict

    path = resources.files("emmae.sim").joinpath("campaigns", "bases", "robustness-straight.toml")
    raw = tomllib.loads(path.read_text())
    raw["faults"][0] = dict(surface="de1", kind="float_square", start=20.0, end=50.0, low_deg=-5.0, high_deg=5.0,
                            period=1.0)
    false = {False: [], True: []}
    for pause in (False, True):
        for turbulence in ("moderate", "severe"):
            for seed in (1, 2, 3, 4):
                raw["simulation"]["turbulence"] = turbulence
                sc = scenario_from_dict(dict(raw, injection=dict(amplitude_deg=1.0, pause=pause)), str(path))
                _, result, m = run_scenario(sc, seed=seed, functions=compiled)
                false[pause].append(m["false_alarm_time"])
    assert all(f == 0.0 for f in false[True]), false
    assert sum(f > 0.0 for f in false[False]) >= 4, false


@pytest.mark.parametrize("first, second", [(("da2", -5.0), ("de2", -4.0)), (("de1", -5.0), ("de2", 4.0)),
                                           (("de2", -5.0), ("de1", 4.0))])
def test_decorrelated_excitation_while_declared_keeps_a_second_fault_off_its_neighbour(compiled, first, second):
    """Two locks of the two-faults campaign (the first at 15-50 s, the second at 25-60 s, calm air,
    seed 1, no reconfiguration): with the one excitation signal the bank declares a surface that
    did not fail for more than 5 s while the two are declared (the excited surfaces move in step, so a
    constant deflection of another one explains them as well); with declared_spread 0.3 every
    excited surface has its own frequency once one is declared, and nothing else is declared."""
    import tomllib
    from importlib import resources

    from emmae.sim.runner import run_scenario
    from emmae.sim.scenario import scenario_from_dict

    path = resources.files("emmae.sim").joinpath("campaigns", "bases", "two-faults-straight.toml")
    raw = tomllib.loads(path.read_text())
    raw["faults"][0].update(surface=first[0], value_deg=first[1])
    raw["faults"][1].update(surface=second[0], value_deg=second[1], end=60.0)
    false = {}
    for spread in (0.0, 0.3):
        raw["fdi"]["declared_spread"] = spread
        _, _, m = run_scenario(scenario_from_dict(raw, str(path)), seed=1, functions=compiled)
        false[spread] = m["false_alarm_time"]
        assert all(f["declared"] is not None for f in m["faults"])
    assert false[0.0] > 5.0 and false[0.3] == 0.0, false


def test_the_probe_isolates_a_near_trim_rudder_lock_within_the_targets(compiled):
    """dr locked at -1 deg (near trim, where the autopilot commands about what the stuck rudder
    does) in calm air, seeds 1-5: with the default probe every seed isolates it (p_dr > 0.9)
    within 3 s, median <= 1.5 s, and declares nothing else; without it (the trigger alone) the
    median is slower.  Before the fault the probe moves the sideslip by less than 0.1 deg RMS."""
    from emmae.sim.metrics import disturbance

    times, beta_rms = {True: [], False: []}, {True: [], False: []}
    for probe in (True, False):
        for seed in range(1, 6):
            st = FdiSettings()
            st.supervisor.enabled = True
            if not probe:
                st.supervisor.probe_deg = 0.0
            cfg = SimConfig(duration=25.0, faults=FaultSchedule([Fault("dr", "lock", 10.0, 25.0, value=-1 * DEG)]),
                            fdi=st, seed=seed, reconfigure=False)
            r = Simulation(cfg, compiled).run()
            p = r.fdi_p[:, r.fdi_names.index("dr")]
            after = r.t >= 10.0
            up = np.flatnonzero(after & (p > 0.9))
            times[probe].append(r.t[up[0]] - 10.0 if up.size else np.inf)
            if probe:
                assert {e.surface for e in r.events if e.kind == "declared"} == {"dr"}, r.events
            beta_rms[probe].append(disturbance(r)["beta_deg"])
    assert max(times[True]) <= 3.0 and np.median(times[True]) <= 1.5, times
    assert np.median(times[False]) > np.median(times[True]), times
    assert all(abs(a - b) < 0.1 for a, b in zip(beta_rms[True], beta_rms[False])), beta_rms


@pytest.mark.parametrize("surface", ["da1", "da2"])
def test_a_floating_first_fault_is_followed_not_explained_away(compiled, surface):
    """An aileron floating +-8 deg with a 10 s period, seeds 1-3: with q_delta = 1e-4 in every
    filter (q_isolated = 0) the deflection estimate lags (median error over 1 deg); at the paper's
    excitation amplitude without the servo model the other aileron is then declared a second
    fault in every run, while with the defaults' 4 deg excitation of a suspected surface and
    servo model it is refuted (nothing else declared, the estimate still lagging); with the defaults (the declared fault's
    own filter at q_isolated = 5e-4) and with q_delta = 1e-3 the estimate follows the float (under
    0.7 deg) and nothing but the floating surface is declared."""
    other = {"da1": "da2", "da2": "da1"}[surface]
    i = SURFACES.index(surface)
    paper_amplitude = {"q_isolated": 0.0, "declared_deg": 0.0, "servo_model": False}
    for kw in (paper_amplitude, {"q_isolated": 0.0}, {}, {"q_delta": 1e-3}):
        for seed in (1, 2, 3):
            r = closed_loop(compiled, [Fault(surface, "float_sine", 10.0, 40.0, amplitude=8 * DEG, period=10.0)],
                            45.0, seed=seed, **kw)
            declared = [e.surface for e in r.events if e.kind == "declared"]
            k = (r.t > 15.0) & (r.t < 40.0)
            err = np.degrees(np.median(np.abs(r.fdi_dhat[k, i] - r["true_" + surface][k])))
            if kw is paper_amplitude:
                assert other in declared and err > 1.0, (r.events, err)
            elif kw.get("q_isolated") == 0.0:
                assert set(declared) == {surface} and err > 1.0, (r.events, err)
            else:
                assert declared == [surface] and err < 0.7, (kw, r.events, err)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_with_q_delta_1e_3_fast_floats_are_declared_once(compiled, seed):
    """The elevator floating +-6 deg with a 1.5 s period beats against the 1 Hz excitation: with
    q_delta = 1e-4 in every filter (q_isolated = 0) it is declared and removed several times in a
    run; with q_delta = 1e-3, at the paper's excitation amplitude, once.  (With the default 4 deg
    on a declared surface, q_delta = 1e-3 loses the declaration once on seed 2, 14.5-16.9 s.)"""
    fault = [Fault("de1", "float_sine", 10.0, 40.0, amplitude=6 * DEG, period=1.5)]
    r = closed_loop(compiled, fault, 45.0, seed=seed, q_delta=1e-3, declared_deg=0.0)
    assert [(e.surface, e.kind) for e in r.events] == [("de1", "declared"), ("de1", "removed")], r.events
    r = closed_loop(compiled, fault, 45.0, seed=seed, q_isolated=0.0)
    assert sum(e.kind == "declared" for e in r.events) > 1, r.events


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_probe_isolates_a_fast_rudder_float(compiled, seed):
    """The rudder floating +-5 deg with a 3 s period at 40 m/s (which the autopilot's command
    follows; declared up to 9 s after its start before the probe) is isolated within 3 s."""
    st = FdiSettings()
    st.supervisor.enabled = True
    cfg = SimConfig(duration=45.0, V0=40.0, fdi=st, seed=seed, reconfigure=False,
                    faults=FaultSchedule([Fault("dr", "float_sine", 10.0, 40.0, amplitude=5 * DEG, period=3.0)]))
    r = Simulation(cfg, compiled).run()
    assert [e.surface for e in r.events if e.kind == "declared"] == ["dr"], r.events
    up = np.flatnonzero((r.t >= 10.0) & (r.fdi_p[:, r.fdi_names.index("dr")] > 0.9))
    assert up.size and r.t[up[0]] - 10.0 <= 3.0, r.events  # isolated within the robustness target's 3 s


def test_replay_of_a_simulated_log_matches_the_online_run(compiled, tmp_path):
    r = closed_loop(compiled, [Fault("de2", "lock", 5.0, 15.0, value=4 * DEG)], 20.0)
    log = tmp_path / "log.csv"
    r.write_log(log)
    fdi, table = replay(read_log(log), compiled, r.config.fdi)
    np.testing.assert_allclose(table[:, 1:7], r.fdi_p, rtol=0, atol=1e-12)
    assert [(e.surface, e.kind) for e in fdi.events] == [(e.surface, e.kind) for e in r.events]
    write_outputs(tmp_path / "out", fdi.names, table, fdi.events, fdi.skipped, fdi.kind)
    header = (tmp_path / "out" / "fdi.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "P_nf", "P_da1", "P_da2", "P_de1", "P_de2", "P_dr"]
    assert "Pf_nf" in header and "fault_de2" in header and "dhat_dr" in header and header[-1] == "xhat_beta"
    ev = json.loads((tmp_path / "out" / "events.json").read_text())
    assert ev["events"][0]["surface"] == "de2"


def test_replay_skips_bad_samples_and_names_missing_columns(compiled, tmp_path):
    lines = ["t,p,q,r,alpha,beta,V,da1,da2,de1,de2,dr"]
    for k in range(50):
        y = "nan" if k == 20 else "0.0"
        V = "0.5" if k == 30 else "30.0"
        lines.append(f"{k * 0.01},{y},0,0,0.088,0,{V},0,0,-0.035,-0.035,0")
    lines.append("0.6,,0,0,0.088,0,30,0,0,-0.035,-0.035,0")
    lines.append("0.49,0,0,0,0.088,0,30,0,0,-0.035,-0.035,0")  # repeated time stamp
    (tmp_path / "log.csv").write_text("\n".join(lines) + "\n")
    fdi, table = replay(read_log(tmp_path / "log.csv"), compiled)
    assert fdi.skipped == 4 and len(table) == 48
    assert np.all(np.isfinite(table[1:]))  # the first row has no deflection estimate yet (NaN, documented)
    assert np.all(np.isfinite(table[0, :18])) and np.all(np.isnan(table[0, 18:23]))
    (tmp_path / "bad.csv").write_text("t,p,q,r,alpha,beta,V,da1,da2,de1,de2\n0,0,0,0,0,0,30,0,0,0,0\n")
    with pytest.raises(LogFormatError, match="missing column.*dr"):
        read_log(tmp_path / "bad.csv")
    # a byte-order mark (spreadsheets write one) is no part of the first column's name
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "log.csv").read_bytes())
    np.testing.assert_array_equal(read_log(tmp_path / "bom.csv"), read_log(tmp_path / "log.csv"))
    from emmae.fdi.replay import read_log_blocks

    blocks = np.vstack(list(read_log_blocks(tmp_path / "bom.csv")))
    np.testing.assert_array_equal(blocks, read_log(tmp_path / "log.csv"))


def test_residuals_covariances_and_likelihood_are_consistent(compiled):
    """Eq. (24) recomputed from the exposed residual and residual covariance of every filter."""
    bank = FilterBank(compiled, FdiSettings())
    rng = np.random.default_rng(4)
    y0 = np.array([0.0, 0.0, 0.0, 0.088, 0.0])
    u = np.array([0.0, 0.0, -0.035, -0.035, 0.0])
    bank.initialize(y0, u)
    for _ in range(50):
        bank.step(y0 + rng.normal(0, 0.05, 5), u, 30.0)
    Rv = np.diag(FdiSettings().Rv)
    for k in range(bank.n_filters):
        S, r = bank.residual_covariances[k], bank.residuals[k]
        assert np.allclose(S, S.T) and np.min(np.linalg.eigvalsh(S - Rv)) > 0
        expected = -0.5 * (r @ np.linalg.solve(S, r) + np.log(np.linalg.det(S)) + 5 * np.log(2 * np.pi))
        assert bank.loglik[k] == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("structure,kind", [({}, "emmae"), ({}, "mmae"), ({"rates": True}, "emmae"),
                                            ({"floats": True}, "emmae")])
def test_a_bank_keeps_its_estimates_through_a_bad_sample_and_refuses_wrong_shapes(aircraft, structure, kind):
    """FilterBank.step: an update that is not finite (NaN measurement, NaN airspeed) returns False
    and keeps the states, and xhat and dhat are the kept states' (they were the failed update's
    NaN; ``<model>_<kind>_bank_estimates``, the bank's rule); a measurement of the wrong shape or
    a period that is not positive is a MeasurementError."""
    from emmae.codegen import Registry

    fs = FunctionSet(registry=Registry(aircraft, **structure))
    st = FdiSettings(rate_states="rates" in structure, float_filters="floats" in structure)
    bank = FilterBank(fs, st, kind=kind)
    y, u = np.array([0.0, 0.0, 0.0, 0.088, 0.0]), np.full(5, 0.01)
    bank.initialize(y, u)
    for _ in range(20):
        assert bank.step(y, u, 30.0)
    state = [a.copy() for a in (bank._Z, bank._P, bank.p, bank.xhat, bank.dhat)]
    for y_bad, V in ((np.r_[np.nan, y[1:]], 30.0), (y, np.nan)):
        assert not bank.step(y_bad, u, V)
        for kept, now in zip(state, (bank._Z, bank._P, bank.p, bank.xhat, bank.dhat)):
            np.testing.assert_array_equal(kept, now)
    for y_bad in (np.zeros(4), 0.1):
        with pytest.raises(MeasurementError, match=r"y must have shape \(5,\)"):
            bank.step(y_bad, u, 30.0)
    for Ts in (0.0, -0.01, np.nan, "0.01"):
        with pytest.raises(MeasurementError, match="the period Ts must be positive"):
            bank.step(y, u, 30.0, Ts=Ts)
    assert bank.step(y, u, 30.0)
    for k in (bank.n_filters, -1, 1.0):
        with pytest.raises(IndexError, match=f"filter index must be a whole number 0 to {bank.n_filters - 1} \\(nf, "):
            bank.covariance(k)
        with pytest.raises(IndexError, match="filter index must be a whole number"):
            bank.filter_state(k)


def test_floor_too_large_for_the_bank_is_rejected(compiled):
    FilterBank(compiled, FdiSettings(floor=0.1))  # 6 filters: fine
    with pytest.raises(FdiSettingsError, match="too large for 16 filters"):
        FilterBank(compiled, FdiSettings(floor=0.1), kind="mmae")


def test_bad_shapes_raise(compiled):
    fdi = EmmaeFdi(compiled)
    with pytest.raises(MeasurementError, match="y must have 5"):
        fdi.step(0.0, np.zeros(4), 30.0, np.zeros(5))
    for t, V in (("abc", 30.0), (0.0, "30"), (None, 30.0), (0.0, np.array([30.0, 1.0])), (True, 30.0)):
        with pytest.raises(MeasurementError, match="must be a real number"):
            fdi.step(t, np.zeros(5), V, np.zeros(5))
    with pytest.raises(MeasurementError, match="beyond the range of a double"):
        fdi.step(10 ** 400, np.zeros(5), 30.0, np.zeros(5))
    with pytest.raises(IndexError, match=r"surface index must be a whole number 0 to 4 \(da1, da2, de1, de2, dr\)"):
        fdi.estimate(5)
    # a real number of another type is one: an int, numpy's float32, a 0-d array
    other = EmmaeFdi(compiled)
    for k, (t, V) in enumerate(((1, 30), (np.float32(2.0), np.float32(30.0)), (np.array(3.0), np.array(30.0)))):
        assert other.step(t, np.zeros(5), V, np.zeros(5)), k
    fdi.step(0.0, np.zeros(5), 30.0, np.zeros(5))
    with pytest.raises(MeasurementError, match="time must increase"):
        fdi.step(0.0, np.zeros(5), 30.0, np.zeros(5))
    assert fdi.step(0.01, np.zeros(5), 3.0, np.zeros(5)) is False  # airspeed below V_min: skipped


@pytest.mark.parametrize("binding", ["python", "c"])
def test_an_airspeed_glitch_above_V_max_is_skipped_and_leaves_the_filters_as_they_were(compiled, binding):
    """A 1e10 m/s airspeed reading was processed, and the prediction at it left the filters at
    states the next samples could not update (10-17 of the next 1000 skipped, re-initialized):
    above V_max it is skipped (reason -2), as below V_min, and what follows is exactly what
    follows without the sample."""
    from emmae.fdi import CompiledFdi

    make = (lambda: EmmaeFdi(compiled)) if binding == "python" else (lambda: CompiledFdi(compiled))
    rng = np.random.default_rng(8)
    y = np.array([0.0, 0.0, 0.0, 0.088, 0.0]) + rng.normal(0, 0.01, (300, 5))
    u = np.array([0.0, 0.0, -0.035, -0.035, 0.0])
    without, glitched = make(), make()
    for k in range(300):
        t = 0.01 * k
        if k == 100:
            assert glitched.step(t, y[k], 1e10, u) is False and glitched.last_reason == -2
            assert not glitched.step(t + 0.001, y[k], 150.0 + 1e-9, u)
            continue
        assert without.step(t, y[k], 30.0, u) and glitched.step(t, y[k], 30.0, u), k
    assert glitched.skipped == 2 and without.skipped == 0
    keep = np.ones(len(glitched._state), bool)
    keep[glitched.layout.slice("skipped")] = False  # the state but its count of skipped samples
    np.testing.assert_array_equal(glitched._state[keep], without._state[keep])
    assert glitched.step(3.0, y[0], 150.0, u)  # at V_max itself: processed


def test_classical_mmae_bank_runs_on_the_same_loop(compiled):
    st = FdiSettings()
    cfg = SimConfig(duration=20.0, faults=FaultSchedule([Fault("dr", "lock", 5.0, 15.0, value=0.0)]),
                    fdi=st, fdi_kind="mmae", seed=2, reconfigure=False)
    r = Simulation(cfg, compiled).run()
    assert r.fdi_p.shape[1] == 16 == 3 * 5 + 1
    assert np.allclose(r.fdi_p.sum(axis=1), 1.0)
    assert r.stopped is None


@pytest.mark.parametrize("case", ["elevators", "ailerons"])
def test_a_surface_declared_in_its_twins_place_does_not_stay_declared(compiled, case):
    """Two robustness runs where the twin of the locked surface is declared first, during the
    lock's onset: de1 locked at +5 deg on the circuit in moderate turbulence (seed 2; de2 declared
    0.66 s after the onset) and da2 at -10 deg, straight at 28 m/s in severe turbulence (seed 4; da1
    declared after 0.66 s).  Without confirmation (first_confirm 0, the paper's) the twin is the
    first fault at once, no filter means "the locked one alone" any more,
    and the twin stays declared for over 25 s; with the defaults (first_confirm 0.5 s) it is removed
    within 1 s, before it is confirmed, and the locked surface is declared at its lock."""
    import tomllib
    from importlib import resources

    from emmae.sim.runner import run_scenario
    from emmae.sim.scenario import scenario_from_dict

    locked, twin, base, seed = {"elevators": ("de1", "de2", "robustness-circuit", 2),
                                "ailerons": ("da2", "da1", "robustness-straight", 4)}[case]
    path = resources.files("emmae.sim").joinpath("campaigns", "bases", f"{base}.toml")
    raw = tomllib.loads(path.read_text())
    raw["simulation"]["turbulence"] = "moderate" if case == "elevators" else "severe"
    if case == "ailerons":
        raw["simulation"]["speed"] = 28.0
    value = 5.0 if case == "elevators" else -10.0
    raw["faults"][0].update(surface=locked, value_deg=value)
    for paper_like in (True, False):
        fdi = dict(raw["fdi"], first_confirm=0.0) if paper_like else raw["fdi"]
        sc = scenario_from_dict(dict(raw, fdi=fdi), str(path))
        _, result, m = run_scenario(sc, seed=seed, functions=compiled)
        twin_t = [e.t for e in result.events if e.surface == twin]
        span = (twin_t[1] if len(twin_t) > 1 else raw["simulation"]["duration"]) - twin_t[0] if twin_t else 0.0
        mine = [e for e in result.events if e.surface == locked and e.kind == "declared"]
        if paper_like:
            assert 20.0 < twin_t[0] < 21.0 and span > 25.0, result.events
        else:
            assert 20.0 < twin_t[0] < 21.0 and span < 1.0 and m["false_alarm_time"] < 1.0, result.events
            assert len(mine) == 1 and mine[0].t < 22.0, result.events
            assert abs(math.degrees(mine[0].dhat) - value) < 1.0, result.events


@pytest.mark.parametrize("servo_model", [False, True])
def test_one_wild_command_does_not_latch_a_fault(compiled, servo_model):
    """A single 10 ms command of pi rad on da1 (a glitch the surface cannot follow) enters the
    filters clipped to the surface's limits (and, with the servo model, limited by its rate, 3 deg
    in a step) and declares nothing."""
    fdi = EmmaeFdi(compiled, FdiSettings(servo_model=servo_model))
    u_prev = None
    for k, (t, y, cmd) in enumerate(synthetic_flight(compiled, 800, seed=4)):
        u = cmd if u_prev is None else u_prev
        if k == 300:
            u = u.copy()
            u[0] = math.pi
        fdi.step(t, y, 30.0, u)
        u_prev = cmd
    assert not any(e.kind == "declared" for e in fdi.events), fdi.events


def test_a_sample_skipped_for_overflow_keeps_the_estimates(compiled):
    fdi = EmmaeFdi(compiled, FdiSettings())
    flight = synthetic_flight(compiled, 100, seed=2)
    for t, y, cmd in flight:
        fdi.step(t, y, 30.0, cmd)
    before = (fdi.xhat.copy(), fdi.p.copy(), fdi.dhat.copy(), fdi.skipped)
    y_bad = np.array([1e300, 0.0, 0.0, 0.05, 0.0])  # finite, but its update overflows
    assert not fdi.step(1.0, y_bad, 30.0, cmd)
    assert np.array_equal(fdi.xhat, before[0]) and np.all(np.isfinite(fdi.xhat))
    assert np.array_equal(fdi.p, before[1]) and np.array_equal(fdi.dhat, before[2])
    assert fdi.skipped == before[3] + 1
