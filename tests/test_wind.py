"""Dryden turbulence: closed-form discretization, spectra and variances against MIL-F-8785C / MIL-HDBK-1797,
coefficients following airspeed and altitude, rotational gusts in the 6-DOF model."""
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm
from scipy.signal import csd, welch

from emmae.models import SIXDOF_STATE, load_aircraft
from emmae.sim import SimConfig, Simulation, WindModel
from emmae.sim.errors import ScenarioFileError, SimulationError
from emmae.sim.scenario import scenario_from_dict
from emmae.sim.wind import GUSTS, dryden_functions, dryden_parameters, dryden_spectra, shaping_filters

TS = 0.01
SPAN = load_aircraft().b


def van_loan(A, B, Ts):
    """Exact A_d and Q_d (noise of two-sided density 1) by the matrix exponential."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    E = expm(M * Ts)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


def sample(n, V, h, seed=11, intensity="severe", V_of_k=None):
    """n samples of the six gusts at fixed (or ``V_of_k(k)``) airspeed and altitude h."""
    w = WindModel(intensity, h, V, Ts=TS, seed=seed, span=SPAN)
    g = np.empty((n, 6))
    for k in range(n):
        g[k] = w.gusts(h)
        w.advance(V if V_of_k is None else V_of_k(k), h)
    return g


def band_ratios(g, V, h, spectra=None, freqs=(0.2, 0.5, 1.5, 4.0)):
    """Welch PSD over the model's PSD, averaged over +-20 % bands around ``freqs`` [Hz]: shape (6, len(freqs))."""
    f, P = welch(g, fs=1 / TS, axis=0, nperseg=2**12)
    spectra = spectra or (lambda om: dryden_spectra(om, V, h, "severe", SPAN))
    out = np.empty((6, len(freqs)))
    for j, fk in enumerate(freqs):
        band = np.abs(f - fk) <= 0.2 * fk
        model = spectra(2 * math.pi * f[band])
        # welch's one-sided PSD per Hz is 2 pi times the one-sided PSD per rad/s
        out[:, j] = np.mean(P[band], axis=0) / (2 * math.pi) / np.mean(model, axis=1)
    return out


def model_variances(V, h, spectra=None):
    """The integrals of the six Phi over omega in [0, inf) (sigma_u^2, sigma_v^2, sigma_w^2 for the model's)."""
    spectra = spectra or (lambda om: dryden_spectra(om, V, h, "severe", SPAN))
    return np.array([quad(lambda om: spectra(np.array([om]))[i][0], 0, np.inf, limit=400)[0] for i in range(6)])


def mutated(V, h, scale_length=1.0, sqrt3=True, span=SPAN):
    """The model's spectra with a wrong scale length, without sqrt(3), or with a wrong span."""
    (su, sv, sw), (Lu, Lv, Lw) = dryden_parameters(h, "severe")
    Lu, Lv, Lw = (L * scale_length for L in (Lu, Lv, Lw))
    k = 3.0 if sqrt3 else 1.0

    def spectra(om):
        out = dryden_spectra(om, V, h, "severe", span)
        xu, xv, xw = (Lu * om / V) ** 2, (Lv * om / V) ** 2, (Lw * om / V) ** 2
        out[0] = su**2 * 2 * Lu / (math.pi * V) / (1 + xu)
        out[1] = sv**2 * Lv / (math.pi * V) * (1 + k * xv) / (1 + xv) ** 2
        out[2] = sw**2 * Lw / (math.pi * V) * (1 + k * xw) / (1 + xw) ** 2
        out[4] = (om / V) ** 2 / (1 + (4 * span * om / (math.pi * V)) ** 2) * out[2]
        out[5] = (om / V) ** 2 / (1 + (3 * span * om / (math.pi * V)) ** 2) * out[1]
        return out
    return spectra


def test_closed_form_discretization_is_the_exact_one():
    step = dryden_functions()["emmae_dryden_step"]
    for V in (10.0, 22.0, 40.0, 60.0):
        for h in (3.0, 3.95, 30.0, 160.0, 305.0):  # 3.95 m: L_w = 4 b / pi, the pole of q_g meets w's
            for Ts in (0.002, 0.01, 0.05):
                Ad = np.column_stack([np.asarray(step(e, np.zeros(8), V, h, SPAN, Ts)).ravel() for e in np.eye(8)])
                L = np.column_stack([np.asarray(step(np.zeros(8), e, V, h, SPAN, Ts)).ravel() for e in np.eye(8)])
                A, B, _ = shaping_filters(V, h, "severe", SPAN)
                Ad0, Q0 = van_loan(A, B, Ts)
                assert np.linalg.norm(Ad - Ad0) <= 1e-12 * np.linalg.norm(Ad0)
                # Q_d = P - A_d P A_d' cancels digits when Ts is short against the time constants
                assert np.linalg.norm(L @ L.T - Q0) <= (1e-12 if Ts >= 0.01 else 1e-9) * np.linalg.norm(Q0)


def test_realization_has_the_standard_transfer_functions():
    """|C (j omega I - A)^-1 B|^2 / pi of the realization is Dryden's Phi at every frequency."""
    V, h = 30.0, 100.0
    A, B, C = shaping_filters(V, h, "severe", SPAN)
    om = np.geomspace(0.01, 300, 60)
    phi = dryden_spectra(om, V, h, "severe", SPAN)
    for j, w in enumerate(om):
        H = C @ np.linalg.solve(1j * w * np.eye(8) - A, B)
        np.testing.assert_allclose(np.sum(np.abs(H) ** 2, axis=1) / math.pi, phi[:, j], rtol=1e-10)


@pytest.mark.parametrize("V, b", [(15.0, 1.2), (30.0, SPAN), (45.0, 6.0)])
def test_the_filters_gust_states_decay_as_the_simulated_rotational_gusts(V, b):
    """The filters' gust correlation times (``gust_time_constants``) are the MIL-F-8785C values
    4b / (pi V), 4b / (pi V), 3b / (pi V) and the poles of p_g, zeta_q and zeta_r in the
    simulated turbulence's shaping filters."""
    from types import SimpleNamespace

    from emmae.models import gust_time_constants

    tau = np.asarray(gust_time_constants(SimpleNamespace(b=b), V), dtype=float).ravel()
    np.testing.assert_allclose(tau, [4 * b / (math.pi * V), 4 * b / (math.pi * V), 3 * b / (math.pi * V)], rtol=1e-15)
    A, _, _ = shaping_filters(V, 100.0, "severe", b)
    np.testing.assert_allclose(-1 / tau, [A[7, 7], A[6, 6], A[3, 3]], rtol=1e-15)


@pytest.fixture(scope="module")
def long_sequence():
    V, h = 40.0, 20.0
    return V, h, sample(600_000, V, h)


def test_spectra_and_variances_match_the_model(long_sequence):
    """Welch PSDs within 12 % of Phi in four bands per gust (0.2-4 Hz); variances within 8 % of sigma^2 and
    of the integrals of Phi_p, Phi_q, Phi_r; a wrong scale length, a missing sqrt(3) or a wrong span fails."""
    V, h, g = long_sequence
    r = band_ratios(g, V, h)
    assert np.all(np.abs(r - 1) < 0.12), r
    var = g.var(axis=0)
    model = model_variances(V, h)
    np.testing.assert_allclose(model[:3], np.square(dryden_parameters(h, "severe")[0]), rtol=1e-6)
    np.testing.assert_allclose(var, model, rtol=0.08)
    # the same data against wrong models: each fails the same tolerances
    wrong_L = band_ratios(g, V, h, mutated(V, h, scale_length=1.5))
    assert np.any(np.abs(wrong_L[:3] - 1) >= 0.12, axis=1).all()
    no_sqrt3 = mutated(V, h, sqrt3=False)
    assert np.any(np.abs(band_ratios(g, V, h, no_sqrt3)[[1, 2]] - 1) >= 0.12, axis=1).all()
    assert np.all(np.abs(var[[1, 2]] / model_variances(V, h, no_sqrt3)[[1, 2]] - 1) >= 0.08)
    wrong_b = mutated(V, h, span=1.5 * SPAN)
    assert np.any(np.abs(band_ratios(g, V, h, wrong_b)[3:] - 1) >= 0.12, axis=1).all()
    assert np.all(np.abs(var[3:] / model_variances(V, h, wrong_b)[3:] - 1) >= 0.08)


def test_rotational_gusts_are_the_rotation_of_the_air(long_sequence):
    """Cross spectra: q_g / w_g = -(s / V) / (1 + (4 b / (pi V)) s), r_g / v_g = +(s / V) / (1 + (3 b / (pi V)) s)."""
    V, h, g = long_sequence
    for out, inp, k, sign in ((4, 2, 4, -1), (5, 1, 3, +1)):
        f, Pxy = csd(g[:, inp], g[:, out], fs=1 / TS, nperseg=2**12)
        _, Pxx = welch(g[:, inp], fs=1 / TS, nperseg=2**12)
        band = (f > 0.2) & (f < 3.0)
        s = 2j * math.pi * f[band]
        H = sign * (s / V) / (1 + k * SPAN / (math.pi * V) * s)
        est = Pxy[band] / Pxx[band]
        assert np.median(np.abs(est / H - 1)) < 0.05
        assert np.median(np.abs(est / -H - 1)) > 1.5  # the opposite sign is far off


def test_spectra_follow_airspeed_and_altitude():
    """The filters at 20 and 40 m/s, and at 30 and 150 m, each match their own Phi and not the other's."""
    n = 200_000
    cases = [(20.0, 60.0), (40.0, 60.0), (30.0, 30.0), (30.0, 150.0)]
    seqs = {c: sample(n, *c, seed=3) for c in cases}
    freqs = (0.2, 1.0, 3.0)
    for pair in (cases[:2], cases[2:]):
        for own, other in (pair, pair[::-1]):
            g = seqs[own]
            assert np.all(np.abs(band_ratios(g, *own, freqs=freqs) - 1) < 0.2)
            wrong = band_ratios(g, *own, freqs=freqs,
                                spectra=lambda om: dryden_spectra(om, *other, "severe", SPAN))
            assert np.max(np.abs(wrong - 1)) > 0.4


def test_variances_do_not_depend_on_a_changing_airspeed():
    """Airspeed switching between 22 and 40 m/s every 2 s: Dryden's variances do not depend on V, nor do
    the filters' (their states are normalized, only the time constants follow V)."""
    V, h = 30.0, 20.0
    g = sample(300_000, V, h, seed=5, V_of_k=lambda k: 22.0 if (k // 200) % 2 else 40.0)
    np.testing.assert_allclose(g.var(axis=0), model_variances(V, h), rtol=0.1)


def test_no_turbulence_is_exactly_zero_and_seeds_are_deterministic(compiled):
    for calm in ("none", 0.0):
        w = WindModel(calm, 100.0, 30.0, steady_ned=(3.0, -1.0, 0.5), seed=1)
        for _ in range(3):
            assert np.array_equal(w.ned(0.7, 100.0), [3.0, -1.0, 0.5])
            assert np.array_equal(w.rates_ned(0.7, 100.0), np.zeros(3))
            assert np.array_equal(w.gusts(), np.zeros(6))
            w.advance(31.0, 101.0)
    r = Simulation(SimConfig(duration=2.0, control_source="measurement"), compiled).run()
    assert np.all(r["gust_rate_n"] == 0) and np.all(r["gust_rate_e"] == 0) and np.all(r["gust_rate_d"] == 0)
    assert np.all(r["wind_n"] == 0) and np.all(r["wind_d"] == 0)
    a, b, c = sample(500, 30.0, 100.0, seed=7), sample(500, 30.0, 100.0, seed=7), sample(500, 30.0, 100.0, seed=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(SimulationError, match="turbulence intensity"):
        WindModel("hurricane")
    with pytest.raises(SimulationError, match="W20"):
        WindModel(-1.0)


def test_rotational_gusts_enter_only_the_rate_damping(registry, aircraft, rng):
    """sixdof_f with a gust angular velocity omega_g (NED): the moments' rate damping at omega - C_bn omega_g,
    everything else (kinematics, forces, gyroscopic term) at the inertial rates."""
    f6, fr, air = registry.function("sixdof_f"), registry.function("nf_f"), registry.function("sixdof_airdata")
    I = np.asarray(aircraft.inertia)
    rates = SIXDOF_STATE.range("p", "r")
    for _ in range(10):
        s = np.zeros(12)
        s[3:6] = [rng.uniform(15, 40), rng.normal(0, 2), rng.normal(0, 3)]
        s[6:9] = rng.normal(0, 0.3, 3)
        s[9:12] = rng.normal(0, 1, 3)
        u, wind, og = rng.uniform(-0.3, 0.3, 5), rng.normal(0, 2, 3), rng.normal(0, 0.5, 3)
        calm = np.asarray(f6(s, u, 30.0, wind, np.zeros(3))).ravel()
        gust = np.asarray(f6(s, u, 30.0, wind, og)).ravel()
        assert np.array_equal(np.delete(gust, np.r_[9:12]), np.delete(calm, np.r_[9:12]))
        phi, th, psi = s[6:9]
        C_bn = (np.array([[1, 0, 0], [0, math.cos(phi), math.sin(phi)], [0, -math.sin(phi), math.cos(phi)]])
                @ np.array([[math.cos(th), 0, -math.sin(th)], [0, 1, 0], [math.sin(th), 0, math.cos(th)]])
                @ np.array([[math.cos(psi), math.sin(psi), 0], [-math.sin(psi), math.cos(psi), 0], [0, 0, 1]]))
        w_air = s[rates] - C_bn @ og
        V, alpha, beta = np.asarray(air(s, wind)[0]).ravel()
        # the reduced model's rotation at the air-relative rates, its gyroscopic term put back to the inertial rates
        red = np.asarray(fr(np.r_[w_air, alpha, beta], u, V)).ravel()[:3]
        gyro = np.linalg.solve(I, np.cross(w_air, I @ w_air) - np.cross(s[rates], I @ s[rates]))
        np.testing.assert_allclose(gust[9:12], red + gyro, rtol=1e-10, atol=1e-12)
        # and the derivative in the gust input is the automatic one
        J = np.asarray(registry.function("sixdof_f").jacobian()(s, u, 30.0, wind, og, np.zeros(12))[4])
        h = 1e-6
        fd = np.column_stack([(np.asarray(f6(s, u, 30.0, wind, og + h * e)).ravel()
                               - np.asarray(f6(s, u, 30.0, wind, og - h * e)).ravel()) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-8)


def test_rotational_gusts_in_the_closed_loop(compiled):
    """Same seed with and without rotational gusts: the same linear gusts at the start; p_g, q_g, r_g logged in NED and
    zero when switched off; the roll rate responds to them."""
    runs = {rot: Simulation(SimConfig(duration=20.0, turbulence="severe", seed=2, rotational_gusts=rot,
                                      control_source="measurement"), compiled).run() for rot in (True, False)}
    on, off = runs[True], runs[False]
    assert on.stopped is None and off.stopped is None
    for c in ("wind_n", "wind_e", "wind_d"):  # the first sample: the same state, the same filters
        assert on[c][0] == off[c][0]
    assert np.all(off["gust_rate_n"] == 0) and np.std(on["gust_rate_n"]) > 0.05
    assert np.std(on["p"]) > 1.5 * np.std(off["p"])


def test_scenario_turbulence_keys():
    base = {"name": "x", "fdi": {"enabled": False}}
    sc = scenario_from_dict({**base, "simulation": {"turbulence": 12, "rotational_gusts": False}})
    assert sc.config.turbulence == 12.0 and sc.config.rotational_gusts is False
    assert scenario_from_dict({**base, "simulation": {"turbulence": "light"}}).config.rotational_gusts is True
    for bad, key in (({"turbulence": "hurricane"}, "simulation.turbulence"), ({"turbulence": -3.0}, "simulation.turbulence"),
                     ({"turbulence": True}, "simulation.turbulence"), ({"rotational_gusts": "yes"}, "simulation.rotational_gusts")):
        with pytest.raises(ScenarioFileError, match=key):
            scenario_from_dict({**base, "simulation": bad})
    with pytest.raises(SimulationError, match="turbulence"):
        SimConfig(turbulence="hurricane").validate()


def test_gust_names():
    assert GUSTS == ("u", "v", "w", "p", "q", "r")
