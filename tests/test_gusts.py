"""The filters' rotational-gust states (``Registry(..., gusts=True)``, ``gust_states``, ``gust_rms``)."""
import dataclasses
import math

import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.fdi import FdiSettings, FdiSettingsError
from emmae.fdi.replay import read_log, replay
from emmae.models import GUST_STATE, emmae_hypotheses
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.sim.errors import ScenarioFileError, SimulationError
from emmae.sim.scenario import scenario_from_dict
from emmae.models.units import DEG

from test_jacobians import KIND_HYPOTHESES as HYPOTHESES, check_F_and_G

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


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
    check_F_and_G(gusty, hyp, np.random.default_rng(11 + HYPOTHESES.index(hyp)))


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
    fm, tm = replay(flight, gusty, dataclasses.replace(st0, gust_meter=True))  # the meter's level x 0
    assert np.array_equal(ta, tm, equal_nan=True) and fm.events == fa.events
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
    sc = scenario_from_dict({**base, "fdi": {"gust_states": True, "gust_meter": True, "gust_meter_tau": 5.0}})
    assert sc.config.fdi.gust_meter is True and sc.config.fdi.gust_meter_tau == 5.0
    with pytest.raises((ScenarioFileError, FdiSettingsError), match="gust_meter needs gust_states"):
        scenario_from_dict({**base, "fdi": {"gust_meter": True}})
    with pytest.raises(ScenarioFileError, match="gust_meter_gain"):
        scenario_from_dict({**base, "fdi": {"gust_states": True, "gust_meter_gain": [0.5, 1.5, 0.2]}})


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
    meter = emmae("replay", log, "--out", tmp_path / "m", "--gust-meter")
    assert meter.returncode == 0, meter.stderr
    _, table = replay(flight, gusty_compiled, dataclasses.replace(FdiSettings(), gust_states=True, gust_meter=True))
    written_m = np.loadtxt(tmp_path / "m" / "fdi.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(written_m[:, 1:7], table[:, 1:7], rtol=0, atol=1e-9)
    assert not np.allclose(written_m[:, 1:7], written[:, 1:7], rtol=0, atol=1e-6)


@needs_cc
@pytest.mark.parametrize("meter", [False, True], ids=["fixed-rms", "meter"])
def test_the_two_bindings_agree_exactly_with_the_gust_states(gusty_compiled, meter):
    """The C library of the gust filters (``emmae codegen --library --gust-states``) against the Python
    FDI on the same functions: a random log with gaps and bad samples, twitchy settings, random RMS,
    with and without the turbulence meter (a short time constant, so its level moves)."""
    from emmae.fdi import CompiledFdi, EmmaeFdi
    from test_bindings import assert_bindings_agree, random_log, twitchy_settings

    rng = np.random.default_rng(77 + meter)
    st = dataclasses.replace(twitchy_settings(rng, "emmae"), gust_states=True,
                             gust_rms=tuple(rng.uniform(0.02, 0.3, 3)), gust_meter=meter,
                             gust_meter_tau=float(rng.uniform(0.05, 2.0)))
    rows = random_log(rng, 1500)
    py, c = EmmaeFdi(gusty_compiled, st), CompiledFdi(gusty_compiled, st)
    assert_bindings_agree(py, c, rows, 4)
    for view in ("meter_gusts", "meter_mean_squares"):  # the meter's public views, a copy each
        va, vb = getattr(py, view), getattr(c, view)
        assert va.shape == (3,) and np.array_equal(va, vb, equal_nan=True)
        va[:] = 1e9
        assert not np.array_equal(getattr(py, view), va)


def test_a_binding_without_gust_states_has_no_meter(compiled):
    from emmae.fdi import EmmaeFdi

    fdi = EmmaeFdi(compiled, FdiSettings())
    assert fdi.meter_gusts.shape == (0,) and fdi.meter_mean_squares.shape == (0,) and fdi.gust_sigma.shape == (0,)


# ------------------------------------------------------------------ the turbulence meter (gust_meter)
def _meter_settings(**kw):
    return dataclasses.replace(FdiSettings(), gust_states=True, **kw)


def _level(ms, st):
    """The meter's turbulence level by hand: lambda^2 = sum (ms - floor^2) / sum (gain rms)^2, in [0, 1]."""
    f, g, c = (np.asarray(v) for v in (st.gust_meter_floor, st.gust_meter_gain, st.gust_rms))
    scale = np.sum((g * c) ** 2)
    return 0.0 if scale == 0 else min(math.sqrt(max(np.sum(ms - f ** 2), 0.0) / scale), 1.0)


def test_the_filters_assume_the_meters_level_times_gust_rms(gusty):
    """The RMS the step feeds the bank, against the level computed by hand: below the floors 0, above
    the calibration 1 (gust_rms), off the settings' gust_rms, with gust_rms = 0 no NaN."""
    import casadi as ca
    from emmae.codegen.fdi_settings import settings_vector

    b = gusty.step_builder()
    x = ca.SX.sym("x", len(b.layout))
    sigma = ca.Function("sigma", [x, b.settings], [b.gust_sigma(b.layout.split(x))])
    rng = np.random.default_rng(5)
    cases = [_meter_settings(gust_meter=True)] * 6 + [
        _meter_settings(gust_meter=True, gust_rms=tuple(rng.uniform(0.01, 0.3, 3)),
                        gust_meter_floor=tuple(rng.uniform(0, 0.1, 3)), gust_meter_gain=tuple(rng.uniform(0.05, 1, 3)))
        for _ in range(20)]
    for k, st in enumerate(cases):
        f, g, c = (np.asarray(v) for v in (st.gust_meter_floor, st.gust_meter_gain, st.gust_rms))
        ms = f ** 2 + (g * c) ** 2 * rng.uniform(-0.5, 1.5, 3) if k else f ** 2 + (g * c) ** 2  # k = 0: the start
        state = np.zeros(len(b.layout))
        state[b.layout.slice("gust_ms")] = ms
        got = np.asarray(sigma(state, settings_vector(st))).ravel()
        np.testing.assert_allclose(got, _level(ms, st) * c, rtol=1e-13, atol=1e-300)
        off = np.asarray(sigma(state, settings_vector(dataclasses.replace(st, gust_meter=False)))).ravel()
        assert np.array_equal(off, c)
    state[b.layout.slice("gust_ms")] = [10.0, 10.0, 10.0]
    assert np.asarray(sigma(state, settings_vector(_meter_settings(gust_meter=True, gust_rms=(0.0, 0.0, 0.0))))).ravel().tolist() == [0.0] * 3
    state[b.layout.slice("gust_ms")] = [0.0, 0.0, 0.0]
    assert np.asarray(sigma(state, settings_vector(_meter_settings(gust_meter=True)))).ravel().tolist() == [0.0] * 3


def test_the_meter_is_the_no_fault_filter_at_gust_rms_and_its_mean_square_a_low_pass(gusty, flight):
    """Meter off (the bank's no-fault filter then also flies gust_rms): the meter's state is the
    no-fault filter's, bit for bit; its mean squares are ms + dt / (min(t, tau) + dt) (g^2 - ms)
    with t the time averaged, held while a surface is suspected (p_i above the trigger) or declared
    and over a long gap; before its first average its level is 1."""
    from emmae.fdi import EmmaeFdi

    st = _meter_settings(gust_meter_tau=2.0)
    fdi = EmmaeFdi(FunctionSet(registry=gusty, backend="casadi"), st)
    lay = fdi.layout
    ms0 = np.asarray(fdi._state[lay.slice("gust_ms")]).copy()
    assert _level(ms0, dataclasses.replace(st, gust_meter=True)) == pytest.approx(1.0, abs=1e-12)
    rows = np.array(flight, dtype=float)
    rows[300:, 0] += 0.5  # a gap longer than max_gap: the meter restarts, its mean squares hold
    n_equal = n_held = 0
    for k, row in enumerate(rows):
        before = fdi._state.copy()
        assert fdi.step(row[0], row[1:6], row[6], row[7:12])
        after = fdi._state
        ms_b, ms_a = before[lay.slice("gust_ms")], after[lay.slice("gust_ms")]
        zm = after[lay.slice("Zm")]
        assert np.array_equal(fdi.meter_gusts, zm[5:8]) and np.array_equal(fdi.meter_mean_squares, ms_a)
        if k == 0 or k == 300:
            assert np.array_equal(ms_a, ms_b)
            assert np.array_equal(zm[:5], row[1:6]) and np.all(zm[5:] == 0)
            continue
        if np.any(before[lay.slice("declared")]) or np.any(before[lay.slice("sp")] > st.supervisor.trigger):
            assert np.array_equal(ms_a, ms_b)
            n_held += 1
            continue
        assert np.array_equal(zm, after[lay.slice("Z")][:8])
        dt = row[0] - before[lay.slice("t_last")][0]
        elapsed = before[lay.slice("gust_t")][0]
        a = dt / (min(elapsed, st.gust_meter_tau) + dt)
        np.testing.assert_allclose(ms_a, ms_b + a * (zm[5:8] ** 2 - ms_b), rtol=1e-14)
        assert after[lay.slice("gust_t")][0] == elapsed + dt
        if n_equal == 0:  # the first average is the first sample's square, whatever came before
            # ms + 1 (g^2 - ms) rounds twice, each within half an ulp of the larger of ms and g^2
            assert np.all(np.abs(ms_a - zm[5:8] ** 2) <= 2 * np.finfo(float).eps * np.maximum(ms_b, zm[5:8] ** 2))
        n_equal += 1
    assert n_equal > 300 and n_held > 100  # the log's lock is declared for a while
    assert elapsed > st.gust_meter_tau  # the low-pass was reached too


def test_the_meter_measures_the_turbulence(compiled, gusty):
    """Straight flights (the meter was calibrated on the circuit's seeds 21-22), two seeds each: after
    90 s the level is below 0.25 without rotational gusts (severe linear gusts) and above 0.7 in
    severe turbulence with them."""
    from emmae.fdi import EmmaeFdi

    fs = FunctionSet(registry=gusty, backend="casadi")
    st = _meter_settings(gust_meter=True)
    for seed in (1, 2):
        for rot in (False, True):
            r = Simulation(SimConfig(duration=90.0, turbulence="severe", rotational_gusts=rot, fdi=FdiSettings(),
                                     seed=seed, reconfigure=False), compiled).run()
            rows = r.data[:, [r.history.index[c] for c in r.history.replay_columns()]]
            fdi = EmmaeFdi(fs, st)
            for row in rows:
                fdi.step(row[0], row[1:6], row[6], row[7:12])
            level = _level(fdi.meter_mean_squares, st)
            assert (level > 0.7) if rot else (level < 0.25), (seed, rot, level)
