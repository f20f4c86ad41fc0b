"""The deflection rate states (``Registry(..., rates=True)``, ``rate_states``, ``q_rate``, ``P0_rate``)."""
import copy
import dataclasses

import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.fdi import FdiSettings, FdiSettingsError, FilterBank
from emmae.models import emmae_hypotheses, second_fault_hypotheses
from emmae.sim.errors import ScenarioFileError
from emmae.sim.runner import run_scenario
from emmae.sim.scenario import scenario_from_dict
from emmae.models.units import DEG

from test_jacobians import KIND_HYPOTHESES as HYPOTHESES, check_F_and_G
from test_logic import declared_bank_step

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def rated(aircraft):
    return Registry(aircraft, rates=True)


@pytest.fixture(scope="module")
def rated_compiled(rated):
    """The rate registry's functions from the compiled generated C (strict flags)."""
    return FunctionSet(registry=rated, backend="compiled")


def test_each_estimated_deflection_carries_its_rate_after_the_deflections(rated, registry):
    assert rated.model_name == "paper_uav_rates" and rated.shared_states == 5
    assert rated.bank_sizes() == [5] + [n + 1 for n in registry.bank_sizes()[1:]]
    assert rated.bank_sizes("mmae") == registry.bank_sizes("mmae")  # MMAE estimates no deflection
    assert rated.augmented(emmae_hypotheses()[1]).state.names == ("p", "q", "r", "alpha", "beta", "d_da1", "w_da1")
    two = rated.augmented(second_fault_hypotheses()[7])
    assert two.state.names[5:] == tuple(f"d_{s}" for s in two.hypothesis.estimated) + tuple(
        f"w_{s}" for s in two.hypothesis.estimated)
    assert Registry(rated.aircraft, measurement="vaneless", gusts=True, rates=True).model_name == (
        "paper_uav_vaneless_gusts_rates")


@pytest.mark.parametrize("hyp", HYPOTHESES, ids=lambda h: h.name)
def test_F_and_G_with_rates_equal_central_differences(rated, hyp):
    check_F_and_G(rated, hyp, np.random.default_rng(21 + HYPOTHESES.index(hyp)))


def test_the_deflection_moves_at_its_rate_and_the_rate_is_a_random_walk(rated, registry, rng):
    """delta' = w, w' = 0; the rest of f is the plain hypothesis's at the same deflection."""
    f_r, f_p, F = rated.function("da2_f"), registry.function("da2_f"), rated.function("da2_F")
    for _ in range(5):
        x, d, w, u, V = rng.normal(0, 0.2, 5), rng.normal(0, 0.1), rng.normal(0, 1), rng.normal(0, 0.1, 5), 30.0
        zd = np.asarray(f_r(np.r_[x, d, w], u, V)).ravel()
        np.testing.assert_allclose(zd[:5], np.asarray(f_p(np.r_[x, d], u, V)).ravel()[:5], rtol=1e-14, atol=1e-14)
        assert zd[5] == w and zd[6] == 0
        Fz = np.asarray(F(np.r_[x, d, w], u, V))
        assert Fz[5, 6] == 1 and np.all(Fz[6] == 0) and np.all(Fz[:5, 6] == 0)


@pytest.mark.parametrize("rd", [1.0, 0.9])
def test_one_bank_step_adds_the_integrated_random_walk(rated, rd):
    """From a deflection and rate known exactly, the first prediction's covariance is, in closed
    form, P_dd = q_delta Ts, P_dw = 0, P_ww = q_rate Ts, before the measurement (which sees delta
    only through the rates' derivatives) informs them; the rate first decays by rd (1: the random
    walk; exp(-rate_decay Ts) with rate_decay) and the deflection then moves by Ts rd w."""
    bank = rated.function("emmae_bank")
    sizes = rated.bank_sizes()
    st = FdiSettings()
    Ts, w = 0.01, 0.7
    Z = np.concatenate([np.r_[0.01, 0.0, 0.0, 0.05, 0.0] if n == 5 else np.r_[0.01, 0.0, 0.0, 0.05, 0.0, 0.02, w]
                        for n in sizes])
    P = np.concatenate([np.diag([0.0] * n).ravel(order="F") for n in sizes])
    out = bank(Z_prev=Z, P_prev=P, p_prior=np.full(6, 1 / 6), y=Z[:5], U=np.zeros((5, 6)), V=30.0, Ts=Ts,
               Rw=np.zeros(5), qd=np.full(6, st.q_delta * Ts), Rv=np.array(st.Rv), floor=st.floor, qr=2.0 * Ts,
               rd=rd)
    Pn = np.asarray(out["P"]).ravel()[25:74].reshape(7, 7, order="F")  # filter da1
    np.testing.assert_allclose([Pn[5, 5], Pn[5, 6], Pn[6, 6]], [st.q_delta * Ts, 0.0, 2.0 * Ts], rtol=1e-12, atol=1e-18)
    z = np.asarray(out["Z"]).ravel()
    assert z[5 + 5] == pytest.approx(0.02 + Ts * rd * w, rel=1e-12) and z[5 + 6] == pytest.approx(rd * w, rel=1e-12)


def test_a_decaying_rate_scales_its_covariance_rows_and_columns(rated):
    """With rd, P_ww becomes rd^2 P_ww and P_dw rd P_dw before the prediction (then P_dd gains
    2 Ts P_dw + Ts^2 P_ww of it, the Euler step's): checked with the measurement made
    uninformative (Rv huge)."""
    bank = rated.function("emmae_bank")
    sizes = rated.bank_sizes()
    Ts, rd = 0.01, 0.8
    Z = np.concatenate([np.r_[0.01, 0.0, 0.0, 0.05, 0.0, *([0.02, 0.1] if n > 5 else [])] for n in sizes])
    blocks = []
    for n in sizes:
        M = np.zeros((n, n))
        if n > 5:
            M[5, 5], M[6, 6], M[5, 6] = 0.01, 0.3, 0.02
            M[6, 5] = M[5, 6]
        blocks.append(M.ravel(order="F"))
    out = bank(Z_prev=Z, P_prev=np.concatenate(blocks), p_prior=np.full(6, 1 / 6), y=Z[:5], U=np.zeros((5, 6)),
               V=30.0, Ts=Ts, Rw=np.zeros(5), qd=np.zeros(6), Rv=np.full(5, 1e12), floor=1e-3, qr=np.zeros(6), rd=rd)
    Pn = np.asarray(out["P"]).ravel()[25:74].reshape(7, 7, order="F")  # filter da1
    pdw, pww = rd * 0.02, rd * rd * 0.3
    np.testing.assert_allclose([Pn[6, 6], Pn[5, 6], Pn[5, 5]], [pww, pdw + Ts * pww, 0.01 + 2 * Ts * pdw + Ts * Ts * pww],
                               rtol=1e-9)


@pytest.mark.parametrize("case", ["first", "second", "no_second_fault", "none"])
def test_a_declared_fault_alone_in_its_filter_gets_the_isolated_rate_noise(rated_compiled, case):
    """The rate state of filter i has Q = q_rate rate_isolated_factor dt when surface i is declared
    and estimated alone there (as q_isolated: the isolated first fault; any declared surface without
    second-fault handling), q_rate dt otherwise (a second fault's filter holds the first one frozen;
    none declared).  Checked on the step's covariance against the bank's with the per-filter
    process noise passed explicitly (and the step's rate decay, exp(-rate_decay dt))."""
    st = FdiSettings(rate_states=True, q_rate=0.3, rate_isolated_factor=0.1, rate_decay=2.0,
                     second_fault=case != "no_second_fault")
    fdi, bank, want = declared_bank_step(rated_compiled, st, case)
    qd, qr = np.full(6, st.q_delta * 0.01), np.full(6, st.q_rate * 0.01)
    qd[want] = st.q_isolated * 0.01
    qr[want] = st.q_rate * st.rate_isolated_factor * 0.01
    bank.arg("qd")[:], bank.arg("qr")[:] = qd, qr
    bank.eval()
    np.testing.assert_array_equal(fdi._v_P, bank.res("P"))
    bank.arg("qr")[:] = st.q_rate * 0.01 if want else 3.0 * 0.01
    bank.eval()
    assert not np.array_equal(fdi._v_P, bank.res("P"))


@pytest.mark.parametrize("rates", [False, True])
@pytest.mark.parametrize("kind", ["emmae", "mmae"])
def test_a_bank_driven_alone_starts_at_the_measurement_the_commands_and_P0(compiled, rated_compiled, rates, kind):
    """FilterBank.initialize (``<model>_<kind>_bank_start``): every filter at the measurement, each
    deflection state at its surface's command and its rate at 0; the covariances diagonal,
    P0_state, P0_delta and P0_rate, read from the settings when it is called."""
    fs = rated_compiled if rates else compiled
    st = FdiSettings(rate_states=rates, P0_state=0.02, P0_delta=0.003, P0_rate=0.4)
    bank = FilterBank(fs, dataclasses.replace(st, P0_delta=0.5), kind=kind)
    bank.settings.P0_delta = st.P0_delta
    y, u = np.array([0.01, -0.02, 0.03, 0.08, -0.01]), np.array([0.05, -0.04, 0.03, -0.02, 0.01])
    bank.initialize(y, u)
    for k, n in enumerate(bank.sizes):
        z, P = bank.filter_state(k), bank.covariance(k)
        np.testing.assert_array_equal(z[:5], y)
        d = [st.P0_state] * 5
        if n > 5:
            i = bank.surfaces.index(bank.surface_of[k])
            assert z[5] == u[i] and np.all(z[6:] == 0) and n == (7 if rates else 6)
            d += [st.P0_delta] + [st.P0_rate] * (n - 6)
        np.testing.assert_array_equal(P, np.diag(d))
    np.testing.assert_array_equal(bank.xhat, y)


def test_a_vaneless_bank_starts_from_the_state_the_measurement_gives_at_its_airspeed():
    """The vane-less set's filters start at state_from_measurement(y, V) (alpha and beta from the
    accelerometers at airspeed V); without a positive, finite V there is no start: a typed error."""
    from emmae.fdi import MeasurementError

    fs = FunctionSet(measurement="vaneless")
    bank = FilterBank(fs, FdiSettings.vaneless())
    y, u = np.array([0.01, -0.02, 0.03, -0.4, -9.5]), np.array([0.05, -0.04, 0.03, -0.02, 0.01])
    bank.initialize(y, u, 25.0)
    x0 = np.asarray(fs["state_from_measurement"](y, 25.0)).ravel()
    for k in range(bank.n_filters):
        np.testing.assert_array_equal(bank.filter_state(k)[:5], x0)
    assert abs(x0[3]) > 0.01  # alpha from a_z, not the measurement's fourth entry
    for V in (None, 0.0, float("nan")):
        with pytest.raises(MeasurementError, match="positive, finite airspeed"):
            bank.initialize(y, u, V)
    for bad_y, bad_u in ((y[:4], u), (y, u[:4])):
        with pytest.raises(MeasurementError, match="initialize needs y of shape"):
            bank.initialize(bad_y, bad_u, 25.0)


def _flight(extra: dict, seed: int = 3, surface: str = "da2", kind: str = "float_square", start: float = 10.0,
            turbulence: str = "none"):
    """Straight and level at 30 m/s, supervisor on: ``surface`` floating +-5 deg with a 1 s period
    (the supervisor's) for 20 s from ``start``, 20 s before the end of the flight."""
    from importlib import resources

    import tomllib

    base = tomllib.loads(resources.files("emmae.sim").joinpath("campaigns", "bases", "robustness-straight.toml")
                         .read_text())
    base["simulation"].update(duration=start + 30.0, turbulence=turbulence)
    fault = dict(surface=surface, kind=kind, start=start, end=start + 20.0, period=1.0)
    fault.update(amplitude_deg=5.0) if kind == "float_sine" else fault.update(low_deg=-5.0, high_deg=5.0)
    base["faults"] = [fault]
    base["fdi"].update(extra)
    rates = bool(extra.get("rate_states", False))
    if rates not in _FUNCTIONS:
        _FUNCTIONS[rates] = FunctionSet(rates=rates)
    return run_scenario(scenario_from_dict(copy.deepcopy(base)), seed=seed, functions=_FUNCTIONS[rates])


#: The functions the flights of this file fly, by rate states (built once).
_FUNCTIONS: dict = {}


@needs_cc
def test_without_rate_noise_the_rate_filters_fly_bit_for_bit_as_the_plain_ones():
    """q_rate = 0 and P0_rate = 0 keep every rate at 0 with no variance: the same flight and FDI,
    bit for bit; with the default q_rate they differ."""
    _, plain, _ = _flight({})
    _, zero, _ = _flight({"rate_states": True, "q_rate": 0.0, "P0_rate": 0.0})
    assert np.array_equal(plain.data, zero.data) and np.array_equal(plain.fdi_p, zero.fdi_p)
    assert np.array_equal(plain.fdi_dhat, zero.fdi_dhat, equal_nan=True)
    assert [e.as_dict() for e in plain.events] == [e.as_dict() for e in zero.events]
    _, rates, _ = _flight({"rate_states": True})
    assert not np.array_equal(plain.fdi_p, rates.fdi_p)


@needs_cc
def test_fast_floats_at_the_excitation_frequency_are_declared_with_rate_states():
    """A small campaign: every surface floating +-5 deg (sine and square) with the supervisor's 1 s
    period in moderate turbulence, seeds 1-2 (20 runs each way).  Measured: 8 of 20 declared within
    3 s by the constant-deflection filters (the ailerons never: the other aileron's hypothesis
    explains the float half the time), 18 of 20 with the rate states; no surface that did not fail
    declared by either."""
    within = {False: 0, True: 0}
    for rates in (False, True):
        for seed in (1, 2):
            for surface in ("da1", "da2", "de1", "de2", "dr"):
                for kind in ("float_sine", "float_square"):
                    _, r, m = _flight({"rate_states": True} if rates else {}, seed, surface, kind, 20.0, "moderate")
                    d = m["faults"][0]["declared"]
                    within[rates] += d is not None and d <= 3.0
                    assert {e.surface for e in r.events} <= {surface}, (rates, seed, surface, kind, r.events)
    assert within[True] >= 16 and within[False] <= 12, within


def test_settings_and_functions_that_disagree_on_the_rates_are_refused(rated, registry):
    from emmae.fdi import EmmaeFdi

    st = dataclasses.replace(FdiSettings(), rate_states=True)
    with pytest.raises(FdiSettingsError, match=r"rate_states is True but the functions are generated without"):
        EmmaeFdi(FunctionSet(registry=registry, backend="casadi"), st)
    with pytest.raises(FdiSettingsError, match=r"FunctionSet\(\.\.\., rates=False\)"):
        EmmaeFdi(FunctionSet(registry=rated, backend="casadi"), FdiSettings())
    for bad in ({"q_rate": -1.0}, {"P0_rate": float("nan")}):
        with pytest.raises(FdiSettingsError, match=list(bad)[0]):
            dataclasses.replace(FdiSettings(), **bad).validate()


def test_scenario_keys_of_the_rate_states():
    sc = scenario_from_dict({"name": "s", "fdi": {"rate_states": True, "q_rate": 0.5, "P0_rate": 0.2}})
    assert sc.config.fdi.rate_states is True and sc.config.fdi.q_rate == 0.5 and sc.config.fdi.P0_rate == 0.2
    with pytest.raises(ScenarioFileError, match="fdi.rate_states"):
        scenario_from_dict({"name": "s", "fdi": {"rate_states": "yes"}})
    with pytest.raises((ScenarioFileError, FdiSettingsError), match="q_rate"):
        scenario_from_dict({"name": "s", "fdi": {"q_rate": -0.1}})


@needs_cc
def test_the_two_bindings_agree_exactly_with_the_rate_states(rated_compiled):
    """The C library of the rate filters (``emmae codegen --library --rate-states``) against the Python
    FDI on the same functions: a random log with gaps and bad samples, twitchy settings, a random
    q_rate and P0_rate."""
    from emmae.fdi import CompiledFdi, EmmaeFdi
    from test_bindings import assert_bindings_agree, random_log, twitchy_settings

    rng = np.random.default_rng(91)
    st = dataclasses.replace(twitchy_settings(rng, "emmae"), rate_states=True, q_rate=float(rng.uniform(0.1, 5)),
                             P0_rate=float(rng.uniform(0.01, 0.5)))
    rows = random_log(rng, 1500)
    py, c = EmmaeFdi(rated_compiled, st), CompiledFdi(rated_compiled, st)
    assert_bindings_agree(py, c, rows, 4)


def test_codegen_takes_the_rate_states(tmp_path):
    from emmae.cli.main import main

    assert main(["codegen", "--rate-states", "--out", str(tmp_path / "gen"), "--no-compile"]) == 0
    text = (tmp_path / "gen" / "paper_uav_rates.c").read_text()
    assert "paper_uav_rates_da1_F" in text and "paper_uav_rates_emmae_step" in text


def float_log(tmp_path):
    """A 20 s closed-loop log (emmae's defaults, seed 3) with da1 floating +-5 deg, 1 s square wave,
    from 4 s to 14 s, written to ``tmp_path / "log.csv"``."""
    from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation

    faults = FaultSchedule([Fault("da1", "float_square", 4.0, 14.0, low=-5 * DEG, high=5 * DEG, period=1.0)])
    r = Simulation(SimConfig(duration=20.0, faults=faults, fdi=FdiSettings(), seed=3, reconfigure=False),
                   FunctionSet()).run()
    log = tmp_path / "log.csv"
    r.write_log(log)
    return log


@needs_cc
def test_replay_with_rate_states(rated_compiled, tmp_path):
    """``emmae replay --rate-states`` replays on the rate filters: other numbers than the defaults',
    the same as the Python FDI on the same functions."""
    from emmae.fdi.replay import read_log, replay
    from test_cli import emmae

    log = float_log(tmp_path)
    rates = emmae("replay", log, "--out", tmp_path / "r", "--rate-states")
    plain = emmae("replay", log, "--out", tmp_path / "p")
    assert rates.returncode == plain.returncode == 0, rates.stderr
    assert (tmp_path / "r" / "fdi.csv").read_bytes() != (tmp_path / "p" / "fdi.csv").read_bytes()
    _, table = replay(read_log(log), rated_compiled, dataclasses.replace(FdiSettings(), rate_states=True))
    written = np.loadtxt(tmp_path / "r" / "fdi.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(written[:, 1:7], table[:, 1:7], rtol=0, atol=1e-9)
