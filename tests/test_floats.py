"""The float filters (``Registry(..., floats=True)``, ``float_filters``, ``q_float``): a second EMMAE
filter for each surface, its deflection with a rate state, beside the plain lock filter (2N + 1)."""
import copy
import dataclasses

import numpy as np
import pytest

from emmae.codegen import FunctionSet, Registry, find_compiler
from emmae.fdi import FdiSettings, FdiSettingsError, FilterBank
from emmae.models import SURFACES, emmae_hypotheses
from emmae.models.errors import ConfigurationError
from emmae.sim.errors import ScenarioFileError
from emmae.sim.runner import run_scenario
from emmae.sim.scenario import scenario_from_dict

from test_logic import DT, Logic

N = len(SURFACES)
needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def floats(aircraft):
    return Registry(aircraft, floats=True)


@pytest.fixture(scope="module")
def rated(aircraft):
    return Registry(aircraft, rates=True)


@pytest.fixture(scope="module")
def floats_compiled(floats):
    """The float registry's functions from the compiled generated C (strict flags)."""
    return FunctionSet(registry=floats, backend="compiled")


def test_the_bank_has_a_lock_and_a_float_filter_per_surface(floats, registry, rated):
    assert floats.model_name == "paper_uav_floats"
    assert floats.bank_sizes() == registry.bank_sizes() + rated.bank_sizes()[1:]
    assert floats.filter_names() == ["nf"] + list(SURFACES.names) + [f"{s}_float" for s in SURFACES.names]
    assert floats.surface_of() == [None] + list(range(N)) * 2
    assert floats.bank_sizes("mmae") == registry.bank_sizes("mmae")
    assert Registry(floats.aircraft, measurement="vaneless", gusts=True, floats=True).model_name == (
        "paper_uav_vaneless_gusts_floats")
    with pytest.raises(ConfigurationError, match="rates and floats exclude each other"):
        Registry(floats.aircraft, rates=True, floats=True)
    with pytest.raises(FdiSettingsError, match="rate_states and float_filters exclude each other"):
        FdiSettings(rate_states=True, float_filters=True).validate()


@pytest.mark.parametrize("hyp", emmae_hypotheses()[1:], ids=lambda h: h.name)
def test_a_float_hypothesis_is_the_rate_registrys_and_a_lock_the_plain_one(floats, registry, rated, rng, hyp):
    """``<model>_<surface>_float_<quantity>`` are the rate states' functions of the hypothesis, and
    ``<model>_<surface>_<quantity>`` the plain ones, bit for bit (the same substitution; their
    Jacobians are checked against central differences in test_rates and test_jacobians)."""
    for q in ("f", "F", "G", "H", "disc"):
        for mine, ref, n in ((f"{hyp.name}_float_{q}", rated.function(f"{hyp.name}_{q}"), 7),
                             (f"{hyp.name}_{q}", registry.function(f"{hyp.name}_{q}"), 6)):
            f = floats.function(mine)
            for _ in range(3):
                args = [rng.normal(0, 0.2, f.size1_in(j)) for j in range(f.n_in())]
                assert f.size1_in(0) == n
                for a, b in zip(f.call(args), ref.call(args)):
                    assert np.array_equal(np.asarray(a), np.asarray(b))


def _bank_args(sizes, rng):
    Z = np.concatenate([np.r_[rng.normal(0, 0.05, 5), rng.normal(0, 0.05, n - 5)] for n in sizes])
    P = np.concatenate([(np.eye(n) * rng.uniform(1e-4, 1e-2, n)).ravel(order="F") for n in sizes])
    return Z, P


def test_the_bank_runs_the_plain_and_the_rate_filters_side_by_side(floats, registry, rated, rng):
    """Filters 0..N of the float bank are the plain bank's, filters N+1..2N the rate bank's fault
    filters, bit for bit (state, covariance, likelihood), and its Bayes test weighs all 2N + 1."""
    sizes = floats.bank_sizes()
    nf = len(sizes)
    Z, P = _bank_args(sizes, rng)
    st = FdiSettings()
    y, U, V, Ts = rng.normal(0, 0.05, 5), rng.normal(0, 0.05, (5, nf)), 27.0, 0.01
    qd, qr = rng.uniform(1e-6, 1e-4, nf), rng.uniform(1e-3, 1e-2, nf)
    common = dict(y=y, V=V, Ts=Ts, Rw=np.array(st.Rw) * Ts, Rv=np.array(st.Rv), floor=st.floor)
    p = rng.dirichlet(np.ones(nf))
    p[[2, 7]] = 1e-6  # two hypotheses far below the floor, so that it acts
    p /= p.sum()
    out = floats.function("emmae_bank")(Z_prev=Z, P_prev=P, p_prior=p, U=U, qd=qd, qr=qr, rd=0.95, **common)
    nz = [0] + list(np.cumsum(sizes))
    npp = [0] + list(np.cumsum([n * n for n in sizes]))
    for ref, ks, extra in ((registry, list(range(N + 1)), {}),
                           (rated, [0] + list(range(N + 1, nf)), dict(qr=qr[[0] + list(range(N + 1, nf))], rd=0.95))):
        r = ref.function("emmae_bank")(Z_prev=np.concatenate([Z[nz[k]:nz[k + 1]] for k in ks]),
                                       P_prev=np.concatenate([P[npp[k]:npp[k + 1]] for k in ks]),
                                       p_prior=np.full(N + 1, 1 / (N + 1)), U=U[:, ks], qd=qd[ks], **common, **extra)
        Zr, Pr, llr = (np.asarray(r[k]).ravel() for k in ("Z", "P", "loglik"))
        Zf, Pf, llf = (np.asarray(out[k]).ravel() for k in ("Z", "P", "loglik"))
        assert np.array_equal(np.concatenate([Zf[nz[k]:nz[k + 1]] for k in ks]), Zr)
        assert np.array_equal(np.concatenate([Pf[npp[k]:npp[k + 1]] for k in ks]), Pr)
        assert np.array_equal(llf[ks], llr)
    ll = np.asarray(out["loglik"]).ravel()
    e = np.exp(np.log(p) + ll - np.max(np.log(p) + ll))
    q = e / e.sum()
    low, want = q < st.floor, q
    for _ in range(nf):  # the floor of Sec. VI.A: raised to it, the rest rescaled, until none falls below
        want = np.where(low, st.floor, q * (1 - st.floor * low.sum()) / q[~low].sum())
        low = low | (want < st.floor)
    assert low.any() and not low.all()  # the floor is exercised
    np.testing.assert_allclose(np.asarray(out["p"]).ravel(), want, rtol=1e-12)
    assert np.asarray(out["dhat"]).size == 2 * N


def _p(lock, fl):
    """Bank probabilities with surface i's lock and float filters at ``lock[i]``, ``fl[i]``."""
    p = np.r_[0.0, lock, fl]
    p[0] = 1 - p[1:].sum()
    return p


def test_a_surface_is_declared_on_its_two_filters_together(floats):
    """The surface probability is the sum of its lock and float filters' (0.5 + 0.45 > 0.9): declared
    after exactly the dwell, though neither filter alone passes the threshold."""
    lg = Logic(floats, FdiSettings.paper())
    lock, fl = np.full(N, 0.001), np.full(N, 0.001)
    lock[3], fl[3] = 0.5, 0.45
    steps = round(lg.settings.declare_dwell / DT)
    for k in range(steps):
        assert not lg.declared[3], k
        lg.step(p=_p(lock, fl))
    assert lg.declared[3] and not lg.declared[[0, 1, 2, 4]].any()
    np.testing.assert_array_equal(lg.block("sp"), lock + fl)
    lg2 = Logic(floats, FdiSettings.paper())
    for _ in range(3 * steps):
        lg2.step(p=_p(np.where(np.arange(N) == 3, 0.5, 0.001), np.full(N, 0.001)))
    assert not lg2.declared.any()


def test_the_hand_over_gives_the_no_fault_probability_to_both_filters_in_proportion(floats):
    """With second-fault release, when the first fault da1 is removed while de1 is declared, the
    no-fault filter's probability moves to de1's two filters in the proportion they had, and theirs
    to the no-fault filter (the total is kept); ``moved`` names de1."""
    st = FdiSettings()
    lg = Logic(floats, st)
    lay = lg.lay
    L = lg.L
    L[lay.slice("declared")] = [1, 0, 1, 0, 0]
    L[lay.slice("first")] = 0
    L[lay.slice("frozen")] = -0.05
    L[lay.slice("held")] = [np.nan, np.nan, 0.07, np.nan, np.nan]
    L[lay.slice("below")] = [st.remove_dwell, 0, 0, 0, 0]
    lock, fl = np.full(N, 0.001), np.full(N, 0.001)
    lock[2], fl[2] = 0.012, 0.004  # de1's filters (with da1 frozen)
    p = _p(lock, fl)
    ev = lg.step(p=p)
    assert ev[0] == -1 and lg.first == 2 and lg.moved == 2
    own = p[3] + p[3 + N]
    want = p.copy()
    want[0], want[3], want[3 + N] = own, p[0] * p[3] / own, p[0] * p[3 + N] / own
    np.testing.assert_allclose(lg.p_next, want, rtol=1e-15)
    np.testing.assert_allclose(lg.p_next.sum(), 1.0, rtol=1e-15)


@needs_cc
def test_each_surface_estimate_weighs_its_two_filters_by_their_probabilities(floats_compiled):
    """The FDI's deflection estimate of each surface is (p_lock d_lock + p_float d_float) / (p_lock + p_float)
    of the state after the step, and ``combined_probabilities`` labels both filters of a first fault
    as that fault alone."""
    from emmae.fdi import EmmaeFdi

    st = FdiSettings(float_filters=True)
    fdi = EmmaeFdi(floats_compiled, st)
    rng = np.random.default_rng(5)
    u = np.array([0.01, 0.02, -0.03, 0.04, 0.05])
    for k in range(60):
        fdi.step(0.01 * k, np.array([0.01, -0.02, 0.005, 0.08, 0.01]) + rng.normal(0, 0.01, 5), 30.0,
                 u + (k > 20) * np.array([0.1, 0, 0, 0, 0]))
    lay = fdi.layout
    Z, p = fdi._state[lay.slice("Z")], fdi._state[lay.slice("p")]
    starts = np.cumsum([0] + fdi.sizes[:-1])
    d = np.array([Z[o + 5] for o in starts[1:]])
    want = [(0 + p[1 + i] * d[i] + p[1 + N + i] * d[N + i]) / (p[1 + i] + p[1 + N + i]) for i in range(N)]
    np.testing.assert_allclose(fdi.dhat, want, rtol=1e-14)
    assert not np.allclose(d[:N], d[N:])  # the two filters estimate differently
    fdi._state[lay.slice("first")] = 0
    labels = list(fdi.combined_probabilities())
    assert labels[:2] == ["none", "da1"] and "da1_float" in labels and "da1+de1_float" in labels


def test_settings_functions_and_scenario_keys_of_the_float_filters(floats, registry):
    from emmae.fdi import EmmaeFdi

    with pytest.raises(FdiSettingsError, match=r"float_filters is True but the functions are generated without"):
        EmmaeFdi(FunctionSet(registry=registry, backend="casadi"), FdiSettings(float_filters=True))
    with pytest.raises(FdiSettingsError, match=r"FunctionSet\(\.\.\., floats=False\)"):
        EmmaeFdi(FunctionSet(registry=floats, backend="casadi"), FdiSettings())
    with pytest.raises(FdiSettingsError, match="q_float"):
        dataclasses.replace(FdiSettings(), q_float=-1.0).validate()
    sc = scenario_from_dict({"name": "s", "fdi": {"float_filters": True, "q_float": 2.0}})
    assert sc.config.fdi.float_filters is True and sc.config.fdi.q_float == 2.0
    with pytest.raises(ScenarioFileError, match="fdi.float_filters"):
        scenario_from_dict({"name": "s", "fdi": {"float_filters": "yes"}})
    from emmae.sim.scenario import check_aircraft

    check_aircraft(scenario_from_dict({"name": "s", "fdi": {"floor": 0.1}}), SURFACES)  # 6 filters
    with pytest.raises(ScenarioFileError, match=r"0.1 x 11 filters"):
        check_aircraft(scenario_from_dict({"name": "s", "fdi": {"float_filters": True, "floor": 0.1}}), SURFACES)


@needs_cc
def test_a_bank_driven_alone_with_float_filters(floats_compiled):
    """FilterBank on the float bank: every fault filter starts at its surface's command, the float
    filters' rates at 0 with P0_rate; its step feeds the float filters q_float (and not q_rate)."""
    st = FdiSettings(float_filters=True, P0_rate=0.4)
    bank = FilterBank(floats_compiled, st)
    y, u = np.array([0.01, -0.02, 0.03, 0.08, -0.01]), np.array([0.05, -0.04, 0.03, -0.02, 0.01])
    bank.initialize(y, u)
    assert bank.surface_of == [None] + list(SURFACES.names) * 2
    for k in range(1, bank.n_filters):
        z, P = bank.filter_state(k), bank.covariance(k)
        assert z[5] == u[(k - 1) % N] and (len(z) == 6) == (k <= N)
        if k > N:
            assert z[6] == 0 and P[6, 6] == 0.4
    np.testing.assert_array_equal(bank.dhat, np.r_[u, u])
    bank.step(y, u, 30.0)
    assert np.all(bank._f.arg("qr") == st.q_float * st.Ts)


@needs_cc
def test_the_two_bindings_agree_exactly_with_the_float_filters(floats_compiled):
    """The C library of the float bank against the Python FDI on the same functions: a random log
    with gaps and bad samples, twitchy settings, a random q_float and P0_rate."""
    from emmae.fdi import CompiledFdi, EmmaeFdi
    from test_bindings import assert_bindings_agree, random_log, twitchy_settings

    rng = np.random.default_rng(93)
    st = dataclasses.replace(twitchy_settings(rng, "emmae"), float_filters=True, q_float=float(rng.uniform(0.3, 10)),
                             P0_rate=float(rng.uniform(0.01, 0.5)))
    st.floor = 0.005
    rows = random_log(rng, 1500)
    assert_bindings_agree(EmmaeFdi(floats_compiled, st), CompiledFdi(floats_compiled, st), rows, 4)


def _flight(functions, fdi: dict, seed: int, surface: str, fault: dict, turbulence: str = "moderate"):
    """Straight and level at 30 m/s, supervisor on, one fault of ``surface`` from 20 s to 40 s."""
    from importlib import resources

    import tomllib

    base = tomllib.loads(resources.files("emmae.sim").joinpath("campaigns", "bases", "robustness-straight.toml")
                         .read_text())
    base["simulation"].update(duration=50.0, turbulence=turbulence)
    base["faults"] = [dict(surface=surface, start=20.0, end=40.0, **fault)]
    base["fdi"].update(fdi)
    return run_scenario(scenario_from_dict(copy.deepcopy(base)), seed=seed, functions=functions)


@needs_cc
def test_float_filters_declare_fast_floats_and_hold_locks_still(floats_compiled, compiled):
    """A small campaign, moderate turbulence, seeds 1-2: every surface floating +-5 deg (a 1 s
    square wave, the supervisor's period: the plain filters' hardest case) and locked at 8 deg.
    Measured: the floats declared within 3 s 10 of 10 times with the float filters, 4 of 10 with
    the plain filters (8 with the rate states); the locks' estimate 2 s after isolation 0.06-0.44
    deg off, median 0.20 deg, with the float filters (0.10 deg, up to 0.58, at q_float_isolated =
    q_float; plain filters: median 0.32 deg; rate states: 0.26 deg, up to 1.14); no surface that
    did not fail declared by any."""
    float_fault = dict(kind="float_square", low_deg=-5.0, high_deg=5.0, period=1.0)
    within, errors = {True: 0, False: 0}, []
    for fl in (True, False):
        fs = floats_compiled if fl else compiled
        for seed in (1, 2):
            for surface in SURFACES.names:
                _, r, m = _flight(fs, {"float_filters": fl}, seed, surface, float_fault)
                d = m["faults"][0]["declared"]
                within[fl] += d is not None and d <= 3.0
                assert {e.surface for e in r.events} <= {surface}, (fl, seed, surface, r.events)
                if fl:
                    _, r, m = _flight(fs, {"float_filters": True}, seed, surface, dict(kind="lock", value_deg=8.0))
                    assert {e.surface for e in r.events} <= {surface}, (seed, surface, r.events)
                    errors.append(m["faults"][0]["dhat_error_deg"])
    assert within[True] >= 9 and within[False] <= 6, within
    assert np.median(errors) <= 0.25 and max(errors) <= 0.6, errors


def test_codegen_takes_the_float_filters(tmp_path):
    from emmae.cli.main import main

    assert main(["codegen", "--float-filters", "--out", str(tmp_path / "gen"), "--no-compile"]) == 0
    text = (tmp_path / "gen" / "paper_uav_floats.c").read_text()
    assert "paper_uav_floats_da1_float_F" in text and "paper_uav_floats_emmae_step" in text
    assert main(["codegen", "--float-filters", "--rate-states", "--out", str(tmp_path / "x"), "--no-compile"]) != 0


@needs_cc
def test_replay_with_float_filters(floats_compiled, tmp_path):
    """``emmae replay --float-filters`` replays on the float bank: one probability column per filter
    (the float filters' after the lock filters'), the Python FDI's numbers on the same functions."""
    from emmae.fdi.replay import read_log, replay
    from test_cli import emmae
    from test_rates import float_log

    log = float_log(tmp_path)
    out = emmae("replay", log, "--out", tmp_path / "f", "--float-filters")
    assert out.returncode == 0, out.stderr
    header = (tmp_path / "f" / "fdi.csv").read_text().splitlines()[0].split(",")
    assert [h for h in header if h.startswith("P_")] == [f"P_{n}" for n in floats_compiled.registry.filter_names()]
    _, table = replay(read_log(log), floats_compiled, dataclasses.replace(FdiSettings(), float_filters=True))
    written = np.loadtxt(tmp_path / "f" / "fdi.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(written[:, 1:12], table[:, 1:12], rtol=0, atol=1e-9)


@needs_cc
@pytest.mark.parametrize("case", ["first", "second", "no_second_fault", "none"])
def test_a_declared_fault_alone_gets_the_isolated_noise_in_both_its_filters(floats_compiled, case):
    """A surface declared and estimated alone (the isolated first fault; any declared surface without
    second-fault handling) has q_isolated on the deflection of both its filters and
    q_float_isolated on its float filter's rate; every other filter q_delta and q_float.  Checked
    on the step's covariance against the bank's with the per-filter process noise passed explicitly."""
    from test_logic import declared_bank_step

    st = FdiSettings(float_filters=True, q_float=3.0, q_float_isolated=0.2, rate_decay=2.0,
                     second_fault=case != "no_second_fault")
    fdi, bank, want = declared_bank_step(floats_compiled, st, case)
    assert len(want) == {"first": 2, "second": 2, "no_second_fault": 4, "none": 0}[case]
    nf = len(fdi.sizes)
    qd, qr = np.full(nf, st.q_delta * 0.01), np.full(nf, st.q_float * 0.01)
    qd[want] = st.q_isolated * 0.01
    qr[want] = st.q_float_isolated * 0.01
    bank.arg("qd")[:], bank.arg("qr")[:] = qd, qr
    bank.eval()
    np.testing.assert_array_equal(fdi._v_P, bank.res("P"))
    # the states too: with da1 the first fault every float filter but da1's flies it at its frozen
    # estimate (Sec. X), the no-fault filter a carried de1 at its held one (declared_bank_step's U)
    np.testing.assert_array_equal(fdi._v_Z, bank.res("Z"))
    if want:
        bank.arg("qr")[:] = st.q_float * 0.01
        bank.eval()
        assert not np.array_equal(fdi._v_P, bank.res("P"))


@needs_cc
def test_the_probabilities_figure_draws_a_second_faults_two_filters_summed(floats_compiled):
    """While da1 is the first fault, Fig. 18's P(da1+de1) is the sum of de1's lock and float filters."""
    import matplotlib

    matplotlib.use("Agg")
    from importlib import resources

    import tomllib

    from emmae.sim.figures import probabilities

    base = tomllib.loads(resources.files("emmae.sim").joinpath("campaigns", "bases", "robustness-straight.toml")
                         .read_text())
    base["simulation"].update(duration=30.0, turbulence="none")
    base["faults"] = [dict(surface="da1", kind="lock", start=5.0, end=25.0, value_deg=4.0),
                      dict(surface="de1", kind="lock", start=12.0, end=22.0, value_deg=3.0)]
    base["fdi"].update(float_filters=True)
    _, r, _ = run_scenario(scenario_from_dict(base), seed=1, functions=floats_compiled)
    assert (r.fdi_first == 0).any()
    fig = probabilities(r)
    line = [ln for ln in fig.axes[3].get_lines() if ln.get_label() == "P(da1+de1)"][0]
    want = np.where(r.fdi_first == 0, r.fdi_p[:, 3] + r.fdi_p[:, 3 + N], np.nan)
    np.testing.assert_array_equal(line.get_ydata(), want)
    assert np.nanmax(np.abs(want - r.fdi_p[:, 3])) > 1e-6  # the float filter's share shows
