"""The filters' rotational-gust states (``Registry(..., gusts=True)``, ``gust_states``, ``gust_rms``)."""
import dataclasses
import math

import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.fdi import FdiSettings, FdiSettingsError
from emmae.fdi.replay import read_log, replay
from emmae.models import GUST_STATE, NO_FAULT, emmae_hypotheses, mmae_hypotheses, second_fault_hypotheses
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.errors import ScenarioFileError, SimulationError
from emmae.sim.scenario import scenario_from_dict

from test_jacobians import awkward_points, central_jacobian, extra_args

DEG = math.pi / 180
needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
HYPOTHESES = (NO_FAULT, emmae_hypotheses()[3], second_fault_hypotheses()[7], mmae_hypotheses()[4])


@pytest.fixture(scope="module")
def gusty(aircraft):
    return Registry(aircraft, gusts=True)


def test_every_filter_carries_the_gusts_after_x_and_before_its_deflection(gusty, registry):
    assert gusty.model_name == "paper_uav_gusts" and gusty.shared_states == 8
    assert gusty.bank_sizes() == [n + 3 for n in registry.bank_sizes()]
    assert gusty.bank_sizes("mmae") == [8] * 16
    z = gusty.augmented(emmae_hypotheses()[1]).state
    assert z.names == ("p", "q", "r", "alpha", "beta") + GUST_STATE.names + ("d_da1",)
    assert Registry(gusty.aircraft, measurement="vaneless", gusts=True).model_name == "paper_uav_vaneless_gusts"


@pytest.mark.parametrize("hyp", HYPOTHESES, ids=lambda h: h.name)
def test_F_and_G_with_gusts_equal_central_differences(gusty, hyp):
    rng = np.random.default_rng(11 + HYPOTHESES.index(hyp))
    f, F, G = (gusty.function(f"{hyp.name}_{q}") for q in ("f", "F", "G"))
    nz = gusty.augmented(hyp).z.numel()
    for z, u, V in awkward_points(rng, 20, nz):
        ex = extra_args(hyp, rng)
        Fa, Ga = np.asarray(F(z, u, V, *ex)), np.asarray(G(z, u, V, *ex))
        Fn = central_jacobian(lambda zz: np.asarray(f(zz, u, V, *ex)).ravel(), z, 1e-6)
        Gn = central_jacobian(lambda uu: np.asarray(f(z, uu, V, *ex)).ravel(), u, 1e-6)
        assert np.max(np.abs(Fa - Fn)) <= 1e-6 * max(1.0, np.max(np.abs(Fa)))
        assert np.max(np.abs(Ga - Gn)) <= 1e-6 * max(1.0, np.max(np.abs(Ga)))


def test_gusts_decay_with_the_dryden_time_constants(gusty, aircraft):
    """g' = -g / tau: tau = 4 b / (pi V) for g_p and g_q, 3 b / (pi V) for g_r."""
    F = gusty.function("nf_F")
    for V in (15.0, 30.0, 45.0):
        Fg = np.asarray(F(np.r_[0.1, -0.2, 0.3, 0.05, -0.02, 0.1, 0.2, -0.1], np.zeros(5), V))
        tau = np.array([4, 4, 3]) * aircraft.b / (math.pi * V)
        np.testing.assert_allclose(np.diag(Fg[5:8, 5:8]), -1 / tau, rtol=1e-14)
        assert np.all(Fg[5:8, :5] == 0) and np.all(Fg[:5, 5:8][3:] == 0)  # gusts move no angle directly


def test_the_moments_see_the_air_relative_rates_as_the_sixdof_plant(gusty, rng):
    """Wings level and heading north (body = NED axes): the reduced model's rotation with gusts g
    is the 6-DOF plant's with gust rates g, to rounding."""
    f6, air, fr = gusty.function("sixdof_f"), gusty.function("sixdof_airdata"), gusty.function("nf_f")
    for _ in range(10):
        s = np.zeros(12)
        s[3:6] = [rng.uniform(15, 40), rng.normal(0, 2), rng.normal(0, 3)]
        s[9:12] = rng.normal(0, 1, 3)
        g = rng.normal(0, 0.2, 3)
        u = rng.uniform(-0.3, 0.3, 5)
        V, alpha, beta = np.asarray(air(s, np.zeros(3))[0]).ravel()
        sd = np.asarray(f6(s, u, 30.0, np.zeros(3), g)).ravel()
        xd = np.asarray(fr(np.r_[s[9:12], alpha, beta, g], u, V)).ravel()
        np.testing.assert_allclose(xd[:3], sd[9:12], rtol=1e-12, atol=1e-12)
        calm = np.asarray(fr(np.r_[s[9:12], alpha, beta, 0, 0, 0], u, V)).ravel()
        assert np.max(np.abs(calm[:3] - xd[:3])) > 1e-3  # the gusts do move the rates


def test_one_bank_step_adds_the_gauss_markov_variance(gusty, aircraft):
    """From a gust covariance of 0, the first step's gust variance is sigma^2 (1 - (1 - Ts/tau)^2)
    (no measurement informs it yet), and the discrete process holds sigma^2: closed form."""
    bank = gusty.function("emmae_bank")
    sizes = gusty.bank_sizes()
    st = FdiSettings()
    sigma = np.array([0.2, 0.1, 0.15])
    Z = np.concatenate([np.r_[0.01, 0.0, 0.0, 0.05, 0.0, 0, 0, 0] if n == 8 else
                        np.r_[0.01, 0.0, 0.0, 0.05, 0.0, 0, 0, 0, 0.0] for n in sizes])
    P = np.concatenate([np.diag([0.01] * 5 + [0.0] * 3 + [0.003] * (n - 8)).ravel(order="F") for n in sizes])
    V, Ts = 30.0, 0.01
    out = bank(Z_prev=Z, P_prev=P, p_prior=np.full(6, 1 / 6), y=Z[:5], U=np.zeros((5, 6)), V=V, Ts=Ts,
               Rw=np.array(st.Rw) * Ts, qd=np.full(6, st.q_delta * Ts), Rv=np.array(st.Rv), floor=st.floor,
               gust_rms=sigma)
    keep = 1 - Ts * math.pi * V / (np.array([4, 4, 3]) * aircraft.b)
    Pn = np.asarray(out["P"]).ravel()[:64].reshape(8, 8, order="F")
    np.testing.assert_allclose(np.diag(Pn)[5:8], sigma ** 2 * (1 - keep ** 2), rtol=1e-12)
    # the process x' = keep x + w with var(w) = sigma^2 (1 - keep^2) is stationary at sigma^2
    v = sigma ** 2
    np.testing.assert_allclose(keep ** 2 * v + sigma ** 2 * (1 - keep ** 2), v, rtol=1e-15)


def test_a_step_longer_than_the_gusts_correlation_time_forgets_them(gusty, aircraft):
    """A bridged gap of 0.2 s at 40 m/s is 2-3 gust correlation times: the Euler factor 1 - Ts/tau
    would be -1.0 to -1.7 (overshoot, and a negative process noise); clamped at 0 the gusts are
    predicted at 0 with their stationary variance sigma^2, and every covariance stays positive."""
    bank = gusty.function("emmae_bank")
    sizes = gusty.bank_sizes()
    st = FdiSettings()
    sigma = np.array([0.2, 0.1, 0.15])
    V, Ts = 40.0, 0.2
    assert np.all(Ts * math.pi * V / (np.array([4, 4, 3]) * aircraft.b) > 2)
    Z = np.concatenate([np.r_[0.01, 0.0, 0.0, 0.05, 0.0, 0.1, -0.1, 0.05, [0.0] * (n - 8)] for n in sizes])
    P = np.concatenate([np.diag([0.01] * 5 + list(0.25 * sigma ** 2) + [0.003] * (n - 8)).ravel(order="F")
                        for n in sizes])
    out = bank(Z_prev=Z, P_prev=P, p_prior=np.full(6, 1 / 6), y=Z[:5], U=np.zeros((5, 6)), V=V, Ts=Ts,
               Rw=np.array(st.Rw) * Ts, qd=np.full(6, st.q_delta * Ts), Rv=np.array(st.Rv), floor=st.floor,
               gust_rms=sigma)
    Zn, Pv = np.asarray(out["Z"]).ravel(), np.asarray(out["P"]).ravel()
    oz = op = 0
    for n in sizes:
        Pk = Pv[op:op + n * n].reshape(n, n, order="F")
        assert np.all(Zn[oz + 5:oz + 8] == 0.0)
        np.testing.assert_allclose(np.diag(Pk)[5:8], sigma ** 2, rtol=1e-12)
        assert np.all(np.linalg.eigvalsh(Pk) > 0)
        oz, op = oz + n, op + n * n


@pytest.fixture(scope="module")
def flight_log(compiled, tmp_path_factory):
    """A 20 s closed-loop log with a da1 lock (a declaration and its removal)."""
    faults = FaultSchedule([Fault("da1", "lock", 4.0, 14.0, value=5 * DEG)])
    r = Simulation(SimConfig(duration=20.0, faults=faults, fdi=FdiSettings(), seed=3, reconfigure=False),
                   compiled).run()
    path = tmp_path_factory.mktemp("gusts") / "log.csv"
    r.write_log(path)
    return path


@pytest.fixture(scope="module")
def flight(flight_log):
    return read_log(flight_log)


def test_gust_states_of_zero_rms_change_no_number(aircraft, flight):
    """gust_rms = 0 keeps every gust state and covariance at exactly 0: the FDI with the gust states
    gives the numbers of the FDI without them, bit for bit (the committed C without the gust states
    is the same code, with the settings vector three entries longer)."""
    plain = FunctionSet(aircraft, backend="casadi")
    gusty = FunctionSet(aircraft, backend="casadi", gusts=True)
    st = FdiSettings()
    st0 = dataclasses.replace(st, gust_states=True, gust_rms=(0.0, 0.0, 0.0))
    fa, ta = replay(flight, plain, st)
    fb, tb = replay(flight, gusty, st0)
    assert np.array_equal(ta, tb, equal_nan=True)
    assert fa.events == fb.events and fa.events
    # with the default RMS the gusts are estimated and the numbers differ
    fc, tc = replay(flight, gusty, dataclasses.replace(st, gust_states=True))
    assert not np.array_equal(ta, tc, equal_nan=True)


def test_settings_and_functions_must_agree_on_the_gust_states(aircraft):
    from emmae.fdi import EmmaeFdi

    plain = FunctionSet(aircraft, backend="casadi")
    with pytest.raises(FdiSettingsError, match="gust_states is True but the functions are generated without"):
        EmmaeFdi(plain, dataclasses.replace(FdiSettings(), gust_states=True))
    with pytest.raises(SimulationError, match="gusts=True"):
        Simulation(SimConfig(duration=1.0, fdi=dataclasses.replace(FdiSettings(), gust_states=True)), plain).run()


def test_scenario_files_set_the_gust_states_and_their_rms():
    base = {"name": "g", "simulation": {"duration": 1.0}}
    sc = scenario_from_dict({**base, "fdi": {"gust_states": True, "gust_rms": [0.1, 0.05, 0.05]}})
    assert sc.config.fdi.gust_states is True and sc.config.fdi.gust_rms == (0.1, 0.05, 0.05)
    assert scenario_from_dict(base).config.fdi.gust_states is False
    with pytest.raises(ScenarioFileError) as exc:
        scenario_from_dict({**base, "fdi": {"gust_states": 1}})
    assert exc.value.key == "fdi.gust_states"
    with pytest.raises(ScenarioFileError) as exc:
        scenario_from_dict({**base, "fdi": {"gust_rms": [0.1, 0.05]}})
    assert exc.value.key == "fdi.gust_rms"
    with pytest.raises(ScenarioFileError, match="gust_rms"):
        scenario_from_dict({**base, "fdi": {"gust_rms": [0.1, -0.05, 0.05]}})


@pytest.fixture(scope="module")
def gusty_compiled(gusty):
    """The gust registry's functions from the compiled generated C (strict flags)."""
    return FunctionSet(registry=gusty, backend="compiled")


@needs_cc
def test_gust_c_equals_casadi(gusty, gusty_compiled):
    """Every generated function of the gust registry, C against CasADi, on random inputs."""
    from test_codegen import check_compiled_equals_casadi

    check_compiled_equals_casadi(gusty, gusty_compiled)


@needs_cc
def test_replay_with_gust_states(gusty_compiled, flight_log, flight, tmp_path):
    """``emmae replay --gust-states`` replays on the gust filters: other numbers than the defaults',
    the same as the Python FDI on the same functions."""
    from test_cli import emmae

    log = flight_log
    gust = emmae("replay", log, "--out", tmp_path / "g", "--gust-states")
    plain = emmae("replay", log, "--out", tmp_path / "p")
    assert gust.returncode == plain.returncode == 0, gust.stderr
    assert (tmp_path / "g" / "fdi.csv").read_bytes() != (tmp_path / "p" / "fdi.csv").read_bytes()
    _, table = replay(flight, gusty_compiled, dataclasses.replace(FdiSettings(), gust_states=True))
    written = np.loadtxt(tmp_path / "g" / "fdi.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(written[:, 1:7], table[:, 1:7], rtol=0, atol=1e-9)


@needs_cc
def test_the_two_bindings_agree_exactly_with_the_gust_states(gusty_compiled):
    """The C library of the gust filters (``emmae codegen --library --gust-states``) against the Python
    FDI on the same functions: a random log with gaps and bad samples, twitchy settings, random RMS."""
    from emmae.fdi import CompiledFdi, EmmaeFdi
    from test_bindings import drive, random_log, twitchy_settings

    rng = np.random.default_rng(77)
    st = dataclasses.replace(twitchy_settings(rng, "emmae"), gust_states=True,
                             gust_rms=tuple(rng.uniform(0.02, 0.3, 3)))
    rows = random_log(rng, 1500)
    py, c = EmmaeFdi(gusty_compiled, st), CompiledFdi(gusty_compiled, st)
    a, b = drive(py, rows), drive(c, rows)
    for k, ((ra, sa, ea), (rb, sb, eb)) in enumerate(zip(a, b)):
        assert ra == rb and np.array_equal(sa, sb, equal_nan=True) and np.array_equal(ea, eb), k
    assert [e.as_dict() for e in py.events] == [e.as_dict() for e in c.events] and len(py.events) >= 4
