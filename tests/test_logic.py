"""Closed-form tests of every rule of the FDI logic, on the generated functions themselves.

Each rule the paper states (or emmae chooses) is driven with a synthetic
probability sequence through ``<model>_<kind>_logic`` (and the step and
excitation functions), and its outcome is computed by hand here: a mutation
of any rule fails one of these tests, not only the golden file.  Time steps
are powers of two so dwell times accumulate exactly.
"""
import math

import numpy as np
import pytest

from emmae.codegen.fdi_settings import FdiSettings, settings_vector
from emmae.models import SURFACES
from emmae.models.units import DEG

N = len(SURFACES)
DT = 0.125  # exact in binary: a 0.5 s dwell is exactly four steps


class Logic:
    """Drives the generated logic function with hand-made probabilities."""

    def __init__(self, registry, settings=None, kind="emmae"):
        self.registry, self.kind = registry, kind
        self.settings = settings or FdiSettings.paper()
        self.sv = np.array(settings_vector(self.settings))
        b = registry.step_builder(kind)
        self.lay, self.state_lay = b.logic_layout, b.layout
        self.f = registry.function(f"{kind}_logic")
        x0 = np.asarray(registry.function(f"{kind}_init")(self.sv)).ravel()
        o = self.state_lay.offset("sp")
        self.L = x0[o:o + len(self.lay)]
        self.nf = len(b.sizes)
        self.events = []
        self.t = 0.0

    def block(self, name):
        return self.L[self.lay.slice(name)]

    def step(self, p_surf=None, p=None, dhat=None, dt=DT):
        """One logic update with surface probabilities ``p_surf`` (the no-fault filter gets the rest)."""
        if p is None:
            p = np.zeros(self.nf)
            p[1:N + 1] = p_surf
            p[0] = 1 - sum(p_surf)
        dhat = np.zeros(N) if dhat is None else np.asarray(dhat, float)
        out = self.f(self.L, p, dhat, dt, self.sv)
        self.L = np.asarray(out[0]).ravel()
        self.t += dt
        ev, role, d = (np.asarray(o).ravel() for o in out[1:4])
        self.p_next = np.asarray(out[4]).ravel()
        self.moved = int(np.asarray(out[5]).ravel()[0])
        for i in range(N):
            if ev[i]:
                self.events.append((self.t, SURFACES.names[i], "declared" if ev[i] > 0 else "removed",
                                    "first" if role[i] else "second", d[i]))
        return ev

    @property
    def declared(self):
        return self.block("declared").astype(bool)

    @property
    def first(self):
        return int(self.block("first")[0])


def only(i, value):
    p = np.full(N, 0.001)
    p[i] = value
    return p


def test_declaration_after_exactly_the_dwell_above_the_threshold(registry):
    lg = Logic(registry)
    for k in range(3):  # 0.375 s above 0.9: not yet
        lg.step(only(0, 0.95))
        assert not lg.declared[0], k
    lg.step(only(0, 0.95))  # 0.5 s: declared at this sample
    assert lg.declared[0] and lg.events == [(0.5, "da1", "declared", "first", 0.0)]


def test_a_dip_below_the_threshold_restarts_the_dwell_and_the_threshold_is_strict(registry):
    lg = Logic(registry)
    for v in (0.95, 0.95, 0.95, 0.9, 0.95, 0.95, 0.95):  # exactly 0.9 is not above it
        lg.step(only(1, v))
    assert not lg.declared[1]
    lg.step(only(1, 0.95))
    assert lg.declared[1]


def test_removal_after_the_dwell_below_the_removal_threshold(registry):
    lg = Logic(registry)
    for _ in range(4):
        lg.step(only(2, 0.95))
    assert lg.declared[2]
    for v in (0.5, 0.04, 0.04, 0.04, 0.06, 0.04, 0.04, 0.04):  # 0.06 restarts the removal dwell
        lg.step(only(2, v))
        assert lg.declared[2]
    lg.step(only(2, 0.04))
    assert not lg.declared[2]
    assert lg.events[-1][:3] == (lg.t, "de1", "removed")


def test_dwell_decay_takes_a_single_sample_off_the_dwell_instead_of_restarting_it(registry):
    st = FdiSettings.paper()
    assert st.dwell_decay == 0.0 and FdiSettings().dwell_decay == 0.0  # the paper's: a dip restarts
    st.dwell_decay = 1.0  # a dip takes 1 x dt = 0.125 s off
    lg = Logic(registry, st)
    for v in (0.95, 0.95, 0.95, 0.5):  # 0.375 s, then a dip: 0.25 s
        lg.step(only(1, v))
    np.testing.assert_array_equal(lg.block("above")[1], 0.25)
    lg.step(only(1, 0.95))  # 0.375 s
    assert not lg.declared[1]
    lg.step(only(1, 0.95))  # 0.5 s: declared two samples after the dip, not four
    assert lg.declared[1]
    for v in (0.04, 0.04, 0.04, 0.06):  # removal: 0.375 s below, then 0.25 s
        lg.step(only(1, v))
    np.testing.assert_array_equal(lg.block("below")[1], 0.25)
    lg.step(only(1, 0.04))
    assert lg.declared[1]
    lg.step(only(1, 0.04))  # 0.5 s below
    assert not lg.declared[1] and lg.events[-1][:3] == (lg.t, "da2", "removed")
    st.dwell_decay = 10.0  # a dip longer than the dwell's worth: back to 0, never below
    lg = Logic(registry, st)
    for v in (0.95, 0.95, 0.5):
        lg.step(only(1, v))
    np.testing.assert_array_equal(lg.block("above")[1], 0.0)


def test_supervisor_starts_after_its_dwell_above_five_percent_and_releases_after_one_second(registry):
    st = FdiSettings.paper()
    st.supervisor.trigger_dwell = 0.25
    lg = Logic(registry, st)
    lg.step(only(4, 0.06))
    assert not lg.block("excited")[4]
    lg.step(only(4, 0.06))  # 0.25 s above 5 %
    assert lg.block("excited")[4] and not lg.block("excited")[:4].any()
    for _ in range(7):  # 0.875 s at or below 5 % (exactly 5 % counts as below)
        lg.step(only(4, 0.05))
        assert lg.block("excited")[4]
    lg.step(only(4, 0.01))  # 1 s
    assert not lg.block("excited")[4]


def test_supervisor_off_never_excites(registry):
    st = FdiSettings()
    assert not st.supervisor.enabled
    lg = Logic(registry, st)
    for _ in range(20):
        lg.step(only(0, 0.5))
    assert not lg.block("excited").any()


@pytest.mark.parametrize("p_i", [0.06, 0.3, 0.9])
def test_excitation_amplitude_is_one_plus_three_times_one_minus_p_deg_at_one_hertz(registry, p_i):
    b = registry.step_builder("emmae")
    sv = np.array(settings_vector(FdiSettings.paper()))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    x[b.layout.slice("sp")] = [p_i, 0.2, 0.0, 0.0, 0.0]
    x[b.layout.slice("excited")] = [1, 0, 0, 0, 0]
    exc = registry.function("emmae_excitation")
    amp = (1 + 3 * (1 - p_i)) * DEG
    for t in (0.0, 0.1, 0.25, 0.5, 1.0, 1.37):
        e = np.asarray(exc(x, t, sv)).ravel()
        np.testing.assert_allclose(e, [amp * math.cos(2 * math.pi * t), 0, 0, 0, 0], rtol=1e-14, atol=1e-17)
    off = FdiSettings()
    assert not np.asarray(exc(x, 0.0, np.array(settings_vector(off)))).any()  # supervisor disabled


def test_decorrelated_excitation_gives_surface_i_the_frequency_f_times_one_plus_spread_i(registry):
    b = registry.step_builder("emmae")
    st = FdiSettings.paper()
    st.supervisor.spread = 0.25
    sv = np.array(settings_vector(st))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    x[b.layout.slice("sp")] = [0.5, 0.0, 0.2, 0.0, 0.9]
    x[b.layout.slice("excited")] = [1, 0, 1, 0, 1]
    exc = registry.function("emmae_excitation")
    for t in (0.1, 0.37, 1.0, 2.2):
        e = np.asarray(exc(x, t, sv)).ravel()
        want = [(1 + 3 * (1 - p)) * DEG * math.cos(2 * math.pi * (1 + 0.25 * i) * t) if on else 0.0
                for i, (p, on) in enumerate(zip([0.5, 0.0, 0.2, 0.0, 0.9], [1, 0, 1, 0, 1]))]
        np.testing.assert_allclose(e, want, rtol=1e-13, atol=1e-17)


def test_declared_spread_replaces_spread_while_a_surface_is_declared(registry):
    """f_i = f (1 + declared_spread i) on every excited surface while one is declared, f (1 + spread i)
    otherwise; declared_spread 0 keeps spread."""
    b = registry.step_builder("emmae")
    st = FdiSettings.paper()
    assert st.supervisor.declared_spread == 0.0 and FdiSettings().supervisor.declared_spread == 0.0
    st.supervisor.spread, st.supervisor.declared_spread = 0.1, 0.3
    sv = np.array(settings_vector(st))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    sp, on = [0.95, 0.3, 0.2, 0.0, 0.6], [1, 1, 1, 0, 1]
    x[b.layout.slice("sp")], x[b.layout.slice("excited")] = sp, on
    exc = registry.function("emmae_excitation")

    def want(t, spread):
        return [(1 + 3 * (1 - p)) * DEG * math.cos(2 * math.pi * (1 + spread * i) * t) if o else 0.0
                for i, (p, o) in enumerate(zip(sp, on))]

    for t in (0.1, 0.37, 1.0):
        np.testing.assert_allclose(np.asarray(exc(x, t, sv)).ravel(), want(t, 0.1), rtol=1e-13, atol=1e-17)
    for k in (0, 3, 4):  # any declared surface, excited (da1, dr) or not (de2)
        x[b.layout.slice("declared")] = 0
        x[b.layout.slice("declared").start + k] = 1
        for t in (0.1, 0.37, 1.0):
            np.testing.assert_allclose(np.asarray(exc(x, t, sv)).ravel(), want(t, 0.3), rtol=1e-13, atol=1e-17)
    st.supervisor.declared_spread = 0.0
    np.testing.assert_allclose(np.asarray(exc(x, 0.37, np.array(settings_vector(st)))).ravel(), want(0.37, 0.1),
                               rtol=1e-13, atol=1e-17)


def test_a_declared_surface_is_excited_at_declared_hz_the_others_at_the_supervisor_frequency(registry):
    b = registry.step_builder("emmae")
    st = FdiSettings.paper()
    assert st.supervisor.declared_hz == 0.0 and FdiSettings().supervisor.declared_hz == 0.0
    st.supervisor.spread, st.supervisor.declared_hz = 0.25, 3.0
    sv = np.array(settings_vector(st))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    sp, on, declared = [0.95, 0.3, 0.2, 0.0, 0.0], [1, 1, 1, 0, 0], [1, 0, 0, 0, 1]
    x[b.layout.slice("sp")], x[b.layout.slice("excited")], x[b.layout.slice("declared")] = sp, on, declared
    exc = registry.function("emmae_excitation")
    for t in (0.1, 0.37, 1.0):  # declared and excited: 3 Hz; excited only: 1 Hz; declared only: nothing
        e = np.asarray(exc(x, t, sv)).ravel()
        want = [(1 + 3 * (1 - p)) * DEG * math.cos(2 * math.pi * (3.0 if d else 1.0) * (1 + 0.25 * i) * t) if o else 0.0
                for i, (p, o, d) in enumerate(zip(sp, on, declared))]
        np.testing.assert_allclose(e, want, rtol=1e-13, atol=1e-17)
    st.supervisor.declared_hz = 0.0  # the paper's: one frequency, declared or not
    sv0 = np.array(settings_vector(st))
    e = np.asarray(exc(x, 0.37, sv0)).ravel()
    np.testing.assert_allclose(e[0], (1 + 3 * 0.05) * DEG * math.cos(2 * math.pi * 0.37), rtol=1e-13)


def test_a_suspected_surface_is_excited_at_declared_deg_in_place_of_the_formula(registry):
    """declared_deg replaces {base + gain (1 - p_i)} on a surface declared or with p_i above the
    declaration threshold (0.9 exactly is not above)."""
    b = registry.step_builder("emmae")
    st = FdiSettings.paper()
    assert st.supervisor.declared_deg == 0.0 and FdiSettings().supervisor.declared_deg == 4.0
    st.supervisor.declared_deg = 3.5
    sv = np.array(settings_vector(st))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    sp, on, declared = [0.3, 0.9, 0.99, 0.0, 0.92], [1, 1, 0, 0, 1], [1, 0, 1, 0, 0]
    x[b.layout.slice("sp")], x[b.layout.slice("excited")], x[b.layout.slice("declared")] = sp, on, declared
    exc = registry.function("emmae_excitation")
    # da1 declared: 3.5 deg; de1 at exactly 0.9: the formula; de2 not excited: nothing; dr above 0.9: 3.5 deg
    for t in (0.1, 0.37, 1.0):
        e = np.asarray(exc(x, t, sv)).ravel()
        want = [(3.5 if (d or p > 0.9) else 1 + 3 * (1 - p)) * DEG * math.cos(2 * math.pi * t) if o else 0.0
                for p, o, d in zip(sp, on, declared)]
        np.testing.assert_allclose(e, want, rtol=1e-13, atol=1e-17)
    assert e[4] != 0 and abs(e[4]) == pytest.approx(3.5 * DEG * abs(math.cos(2 * math.pi)), rel=1e-13)
    st.declare_threshold = 0.95  # the threshold is the declaration's: dr at 0.92 is no longer suspected
    e = np.asarray(exc(x, 0.37, np.array(settings_vector(st)))).ravel()
    np.testing.assert_allclose(e[4], (1 + 3 * 0.08) * DEG * math.cos(2 * math.pi * 0.37), rtol=1e-13)
    st.supervisor.declared_hz = 2.0  # both: the declared surface at 3.5 deg and 2 Hz
    e = np.asarray(exc(x, 0.37, np.array(settings_vector(st)))).ravel()
    np.testing.assert_allclose(e[0], 3.5 * DEG * math.cos(2 * math.pi * 2.0 * 0.37), rtol=1e-13)
    np.testing.assert_allclose(e[1], (1 + 3 * 0.1) * DEG * math.cos(2 * math.pi * 0.37), rtol=1e-13)


def test_the_probe_moves_the_lone_rudder_continuously_and_adds_to_its_excitation(registry):
    b = registry.step_builder("emmae")
    assert b.probed == (False, False, False, False, True)  # the paper aircraft's rudder, alone in yaw
    st = FdiSettings()
    st.supervisor.enabled = True
    st.supervisor.probe_deg, st.supervisor.probe_hz = 0.75, 2.5
    sv = np.array(settings_vector(st))
    x = np.asarray(registry.function("emmae_init")(sv)).ravel()
    exc = registry.function("emmae_excitation")
    for t in (0.0, 0.1, 0.37, 1.0):  # nothing excited: the probe alone, on the rudder alone
        e = np.asarray(exc(x, t, sv)).ravel()
        np.testing.assert_allclose(e, [0, 0, 0, 0, 0.75 * DEG * math.sin(2 * math.pi * 2.5 * t)], rtol=1e-13, atol=1e-17)
    x[b.layout.slice("sp")] = [0.0, 0.0, 0.0, 0.0, 0.3]
    x[b.layout.slice("excited")] = [0, 0, 0, 0, 1]
    for t in (0.1, 0.37):  # excited: the supervisor's excitation plus the probe
        e = np.asarray(exc(x, t, sv)).ravel()
        want = (1 + 3 * 0.7) * DEG * math.cos(2 * math.pi * t) + 0.75 * DEG * math.sin(2 * math.pi * 2.5 * t)
        np.testing.assert_allclose(e, [0, 0, 0, 0, want], rtol=1e-13, atol=1e-17)
    st.supervisor.enabled = False  # no supervisor, no probe
    assert not np.asarray(exc(x, 0.37, np.array(settings_vector(st)))).any()
    assert FdiSettings.paper().supervisor.probe_deg == 0.0  # the paper waits for the trigger
    assert FdiSettings().supervisor.probe_deg == 1.5


def test_second_stage_low_pass_step_response_and_hysteresis(registry):
    """Pf follows a first-order low-pass of cutoff 0.2 Hz, then the 0.6 / 0.4 hysteresis (Sec. IX)."""
    st = FdiSettings.paper()
    st.second_fault = False  # surface probabilities stay the raw ones
    lg = Logic(registry, st)
    dt = 1 / 64
    tau = 1 / (2 * math.pi * 0.2)
    a = dt / (tau + dt)
    lp_expected, pf = 0.0, 0.0
    for k in range(1, 800):
        v = 0.999 if k < 400 else 0.001  # a step up, then down
        lg.step(only(0, v), dt=dt)
        lp_expected += a * (v - lp_expected)
        lp = lg.block("lowpass")[1]
        assert lp == pytest.approx(lp_expected, rel=1e-12, abs=1e-15)
        pf = 1.0 if lp > 0.6 else (0.0 if lp < 0.4 else pf)
        assert lg.block("filtered")[1] == pf, k
    # the step response reaches 1 - 1/e of the way after about one time constant
    lg2 = Logic(registry, st)
    for _ in range(round(tau / dt)):
        lg2.step(only(0, 1.0 - 4 * 0.001), dt=dt)
    assert lg2.block("lowpass")[1] == pytest.approx((1 - 0.004) * (1 - math.exp(-1)), rel=0.02)


def test_hysteresis_holds_inside_the_band(registry):
    lg = Logic(registry)
    # (low-pass value, expected output): into the band from below stays 0, from above stays 1
    for lp, expected in ((0.59, 0.0), (0.61, 1.0), (0.41, 1.0), (0.39, 0.0)):
        lg.L[lg.lay.slice("lowpass")][1] = lp
        lg.step(only(0, lp), dt=1e-9)
        assert lg.block("filtered")[1] == expected, lp


def test_first_fault_freezes_its_estimate_and_the_other_filters_mean_both(registry):
    """Sec. X: once da1 is declared alone its estimate is frozen while 'da1 alone' dominates;
    then P(da1 failed) = 1 - p_nf and filter j means 'da1 and j'."""
    lg = Logic(registry)
    for k in range(4):
        lg.step(only(0, 0.95), dhat=[0.01 * (k + 1), 0, 0, 0, 0])
    assert lg.first == 0 and lg.block("frozen")[0] == pytest.approx(0.04)
    lg.step(only(0, 0.95), dhat=[0.07, 0, 0, 0, 0])  # still dominant: the frozen value follows
    assert lg.block("frozen")[0] == pytest.approx(0.07)
    p = np.array([0.02, 0.08, 0.001, 0.897, 0.001, 0.001])  # de1 filter dominant: da1 and de1
    lg.step(p=p, dhat=[0.5, 0, 0.03, 0, 0])
    assert lg.block("frozen")[0] == pytest.approx(0.07)  # no longer tracked
    sp = lg.block("sp")
    assert sp[0] == pytest.approx(1 - 0.02) and sp[2] == pytest.approx(0.897)
    for _ in range(4):
        lg.step(p=np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert lg.declared[0] and lg.declared[2]
    assert [e[1:4] for e in lg.events] == [("da1", "declared", "first"), ("de1", "declared", "second")]


def test_removing_the_first_fault_hands_the_role_to_the_remaining_one(registry):
    """Removals are processed in surface order; removing the first fault makes the lowest-numbered
    fault still declared the first (its estimate frozen), within the same sample."""
    lg = Logic(registry)
    for _ in range(4):
        lg.step(only(0, 0.95), dhat=[0.05, 0, 0, 0, 0])
    for _ in range(4):
        lg.step(p=np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert lg.first == 0 and lg.declared[2]
    # with da1 the first fault, 1 - p_nf < 0.05 means every filter containing da1 is below 0.05:
    # both are removed at the same sample, da1 (frozen 0.05) first, then de1, which became the first
    for _ in range(3):
        lg.step(p=np.array([0.96, 0.001, 0.001, 0.036, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
        assert lg.declared[0] and lg.declared[2]
    lg.step(p=np.array([0.96, 0.001, 0.001, 0.036, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert not lg.declared.any() and lg.first == -1 and math.isnan(lg.block("frozen")[0])
    assert [e[1:4] for e in lg.events[-2:]] == [("da1", "removed", "first"), ("de1", "removed", "first")]
    assert lg.events[-2][4] == pytest.approx(0.05) and lg.events[-1][4] == pytest.approx(0.03)


def test_the_remaining_fault_keeps_the_role_when_it_stays_declared(registry):
    """The same rule with probabilities that need not sum to one (the logic does not assume it):
    da1's removal leaves de1 declared as the first fault, its estimate frozen."""
    lg = Logic(registry)
    for _ in range(4):
        lg.step(only(0, 0.95), dhat=[0.05, 0, 0, 0, 0])
    for _ in range(4):
        lg.step(p=np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    for _ in range(4):
        lg.step(p=np.array([0.96, 0.001, 0.001, 0.3, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert not lg.declared[0] and lg.declared[2] and lg.first == 2
    assert lg.block("frozen")[0] == pytest.approx(0.03)
    lg.step(p=np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001]), dhat=[0.5, 0, 0.04, 0, 0])
    assert lg.block("frozen")[0] == pytest.approx(0.04)  # "de1 alone" dominant: tracked again


def test_a_declared_fault_becomes_the_first_fault_once_its_own_filter_confirms_it(registry):
    """first_confirm: declared after the 0.5 s dwell, da1 becomes the first fault of Sec. X
    (estimate frozen, P(da1 failed) = 1 - p_nf) once its own filter has dominated 0.25 s more
    than it has not since then, at a sample where it dominates; until then the bank keeps its
    single-fault meaning, and a dip (a float's) takes its own length off instead of restarting."""
    st = FdiSettings.paper()
    assert st.first_confirm == 0.0 and FdiSettings().first_confirm == 0.5
    st.first_confirm = 0.25
    lg = Logic(registry, st)
    for k in range(4):
        lg.step(only(0, 0.95), dhat=[0.01 * (k + 1), 0, 0, 0, 0])
    assert lg.declared[0] and lg.first == -1 and math.isnan(lg.block("frozen")[0])
    assert lg.events == [(0.5, "da1", "declared", "first", 0.04)]
    lg.step(only(0, 0.95), dhat=[0.05, 0, 0, 0, 0])  # 0.125 s of the 0.25
    # a dip: da1's probability is its own filter's, not 1 - p_nf, and the dip takes 0.125 s off
    lg.step(p=np.array([0.02, 0.5, 0.001, 0.477, 0.001, 0.001]), dhat=[0.05, 0, 0, 0, 0])
    assert lg.first == -1 and lg.block("sp")[0] == pytest.approx(0.5)
    np.testing.assert_array_equal(lg.block("above")[0], 0.5)
    for _ in range(2):  # 0.125 s, then 0.25 s
        lg.step(only(0, 0.95), dhat=[0.06, 0, 0, 0, 0])
        assert lg.first == (-1 if _ == 0 else 0)
    assert lg.block("frozen")[0] == pytest.approx(0.06)
    lg.step(p=np.array([0.02, 0.08, 0.001, 0.897, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert lg.block("sp")[0] == pytest.approx(1 - 0.02)
    lg.step(p=np.array([0.2, 0.08, 0.001, 0.717, 0.001, 0.001]), dhat=[0.5, 0, 0.03, 0, 0])
    assert lg.block("above")[0] == 0.0  # confirmed: a dip restarts the dwell again (dwell_decay 0)


def test_a_fault_declared_in_another_surfaces_place_is_removed_before_it_is_confirmed(registry):
    """The case first_confirm is for: de2 is declared during the transient of a de1 lock, then
    de1's filter takes over.  Unconfirmed, de2 is removed on its own filter's probability and de1
    is declared and confirmed as the first fault; with first_confirm 0 (the paper's), de2 is the
    first fault at once, de1's filter then means "de2 and de1" and de2 is never removed."""
    de1 = np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001])
    for confirm, want in ((0.5, [("de2", "declared"), ("de1", "declared"), ("de2", "removed")]),
                          (0.0, [("de2", "declared"), ("de1", "declared")])):
        st = FdiSettings.paper()
        st.first_confirm = confirm
        lg = Logic(registry, st)
        for _ in range(4):
            lg.step(only(3, 0.95), dhat=[0, 0, 0, 0.01, 0])
        assert lg.declared[3]
        for _ in range(12):
            lg.step(p=de1, dhat=[0, 0, 0.09, 0.01, 0])
        assert [e[1:3] for e in lg.events] == want, confirm
        if confirm:
            assert lg.first == 2 and not lg.declared[3] and lg.block("frozen")[0] == pytest.approx(0.09)
            assert lg.events[1][0] == lg.events[2][0] == 1.0  # both after 0.5 s of dwell, in surface order
        else:
            assert lg.first == 3 and lg.declared[3] and lg.block("sp")[3] == pytest.approx(1 - 0.001)


def _da1_then_de1(lg, de1_dhat=0.03):
    for _ in range(4):
        lg.step(only(0, 0.95), dhat=[0.05, 0, 0, 0, 0])
    for _ in range(4):
        lg.step(p=np.array([0.001, 0.001, 0.001, 0.995, 0.001, 0.001]), dhat=[0.5, 0, de1_dhat, 0, 0])
    assert lg.first == 0 and lg.declared[2]


def test_second_fault_release_carries_the_second_fault_in_the_no_fault_filter(registry):
    """With release on, a declared second fault j is in the no-fault filter (at its held
    estimate): P(j failed) = p_j + p_nf, and the first fault clears alone when p_nf rises."""
    st = FdiSettings.paper()
    st.second_release = True
    lg = Logic(registry, st)
    _da1_then_de1(lg)
    assert lg.block("held")[2] == pytest.approx(0.03)
    assert math.isnan(lg.block("held")[1])  # not declared
    # "da1 cleared, de1 persists": the no-fault filter dominates, de1's own filter keeps 0.036
    p = np.array([0.96, 0.001, 0.001, 0.036, 0.001, 0.001])
    for k in range(4):
        lg.step(p=p, dhat=[0.5, 0, 0.2, 0, 0])  # de1's own filter no longer dominant: held kept
        sp = lg.block("sp")
        assert sp[0] == pytest.approx(1 - 0.96) and sp[2] == pytest.approx(0.036 + 0.96)
        # at the hand-over, "da1 cleared, de1 persists" moves from the no-fault filter to de1's
        np.testing.assert_array_equal(lg.p_next, p if k < 3 else p[[3, 1, 2, 0, 4, 5]])
        assert lg.moved == (-1 if k < 3 else 2)
    assert not lg.declared[0] and lg.declared[2] and lg.first == 2
    assert lg.events[-1][1:4] == ("da1", "removed", "first")
    assert lg.block("frozen")[0] == pytest.approx(0.03)  # the held value, not the drifting 0.2


def test_at_the_hand_over_the_no_fault_filter_moves_into_the_new_first_faults_filter(registry, rng):
    """The step's move: filter lo takes the no-fault filter's state and, as its deflection
    state, the frozen value; every other entry stays."""
    import casadi as ca

    b = registry.step_builder("emmae")
    nz = sum(b.sizes)
    Z, mv, val = ca.SX.sym("Z", nz), ca.SX.sym("m"), ca.SX.sym("v")
    f = ca.Function("moved", [Z, mv, val], [b._moved(Z, mv, val)])
    z = rng.normal(size=nz)
    np.testing.assert_array_equal(np.asarray(f(z, -1, 0.123)).ravel(), z)
    z1 = np.asarray(f(z, 2, 0.123)).ravel()
    oz = 5 + 6 * 2  # de1's filter
    want = z.copy()
    want[oz:oz + 5], want[oz + 5] = z[:5], 0.123
    np.testing.assert_array_equal(z1, want)


def test_without_second_fault_release_the_second_fault_is_not_carried(registry):
    lg = Logic(registry)  # the paper's configuration
    _da1_then_de1(lg)
    p = np.array([0.96, 0.001, 0.001, 0.036, 0.001, 0.001])
    lg.step(p=p, dhat=[0.5, 0, 0.2, 0, 0])
    assert lg.block("sp")[2] == pytest.approx(0.036)


def test_the_no_fault_filter_flies_a_carried_second_fault_at_its_held_estimate(registry, compiled):
    """The step feeds the no-fault filter u_j = held_j for a carried second fault j, the other
    filters as Sec. X says: the nf filter's update equals the bank's with that input column."""
    from emmae.fdi import EmmaeFdi

    st = FdiSettings()
    y = np.array([0.01, -0.02, 0.005, 0.08, 0.01])
    u = np.array([0.01, 0.02, -0.03, 0.04, 0.05])
    bank = compiled.fast("emmae_bank")
    for release in (True, False):
        st.second_release = release
        fdi = EmmaeFdi(compiled, st)
        fdi.step(0.0, y, 30.0, np.zeros(5))
        fdi.step(0.01, y, 30.0, u)
        lay, x = fdi.layout, fdi._state
        x[lay.slice("first")] = 0
        x[lay.slice("frozen")] = -0.06
        x[lay.slice("declared")] = [1, 0, 1, 0, 0]
        x[lay.slice("held")] = [np.nan, np.nan, 0.07, np.nan, np.nan]
        before = x.copy()
        fdi.step(0.02, y, 30.0, u)
        U = np.tile(u, (6, 1))  # row k: what filter k is fed
        U[2:, 0] = -0.06  # da1 frozen in every filter but nf and the da1 filter
        if release:
            U[0, 2] = 0.07  # de1 carried in the no-fault filter
        for name in ("Z", "P", "p"):
            bank.arg({"Z": "Z_prev", "P": "P_prev", "p": "p_prior"}[name])[:] = before[lay.slice(name)]
        bank.arg("y")[:], bank.arg("U")[:], bank.arg("V")[:], bank.arg("Ts")[:] = y, U.ravel(), 30.0, 0.01
        qd = np.full(6, st.q_delta * 0.01)
        qd[1] = st.q_isolated * 0.01  # da1, the isolated first fault, in its own filter
        bank.arg("Rw")[:], bank.arg("qd")[:] = np.array(st.Rw) * 0.01, qd
        bank.arg("Rv")[:], bank.arg("floor")[:] = st.Rv, st.floor
        bank.eval()
        np.testing.assert_array_equal(fdi._v_Z, bank.res("Z"))
        np.testing.assert_array_equal(fdi.p, bank.res("p"))


#: Declared surfaces, first fault and the filters whose surface is declared and estimated alone
#: there, by case of :func:`declared_bank_step`.
DECLARED_CASES = {"first": ([1, 0, 0, 0, 0], 0, [1]), "second": ([1, 0, 1, 0, 0], 0, [1]),
                  "no_second_fault": ([1, 0, 1, 0, 0], -1, [1, 3]), "paper": ([1, 0, 0, 0, 0], 0, []),
                  "below": ([1, 0, 0, 0, 0], 0, []), "none": ([0, 0, 0, 0, 0], -1, [])}


def declared_bank_step(functions, st, case):
    """One FDI step from a state with ``case``'s declarations (:data:`DECLARED_CASES`: da1 the
    first fault at -0.06 rad, de1 a second one held at 0.07 rad), and the bank loaded with that
    step's inputs but for the per-filter process noise (qd, qr: the caller's).  Returns the FDI,
    the bank and the filters that estimate a declared surface alone."""
    from emmae.fdi import EmmaeFdi

    y = np.array([0.01, -0.02, 0.005, 0.08, 0.01])
    u = np.array([0.01, 0.02, -0.03, 0.04, 0.05])
    bank = functions.fast("emmae_bank")
    fdi = EmmaeFdi(functions, st)
    fdi.step(0.0, y, 30.0, np.zeros(5))
    fdi.step(0.01, y, 30.0, u)
    lay, x = fdi.layout, fdi._state
    declared, first, alone = DECLARED_CASES[case]
    x[lay.slice("declared")] = declared
    x[lay.slice("first")] = first
    x[lay.slice("frozen")] = np.nan if first < 0 else -0.06
    x[lay.slice("held")] = [np.nan if not d else 0.07 for d in declared]
    before = x.copy()
    fdi.step(0.02, y, 30.0, u)
    for name, arg in (("Z", "Z_prev"), ("P", "P_prev"), ("p", "p_prior")):
        bank.arg(arg)[:] = before[lay.slice(name)]
    sof = functions.registry.surface_of()
    U = np.tile(u, (len(sof), 1))
    if first == 0:
        U[[k for k in range(1, len(sof)) if sof[k] != 0], 0] = -0.06
        U[0, 2] = 0.07 if declared[2] else u[2]
    bank.arg("y")[:], bank.arg("U")[:], bank.arg("V")[:], bank.arg("Ts")[:] = y, U.ravel(), 30.0, 0.01
    bank.arg("Rw")[:], bank.arg("Rv")[:], bank.arg("floor")[:] = np.array(st.Rw) * 0.01, st.Rv, st.floor
    if "rd" in bank.name_in:
        bank.arg("rd")[:] = np.exp(-st.rate_decay * 0.01)
    # every filter of a surface alone (its own filter; with float filters, its lock and float filters)
    return fdi, bank, [k for k in range(1, len(sof)) if sof[k] is not None and sof[k] + 1 in alone]


@pytest.mark.parametrize("case", list(DECLARED_CASES))
def test_a_declared_fault_alone_in_its_filter_gets_the_isolated_process_noise(compiled, case):
    """The deflection state of filter i has Q = max(q_isolated, q_delta) dt when surface i is
    declared and estimated alone there (the isolated first fault; any declared surface without
    second-fault handling), q_delta dt otherwise (a second fault's filter holds the first one
    frozen; none declared); so q_isolated = 0 (the paper's) and any value below q_delta mean
    q_delta.  Checked on the step's covariance against the bank's with the per-filter process
    noise passed explicitly."""
    st = FdiSettings()
    st.q_isolated = 7e-3
    if case == "no_second_fault":
        st.second_fault = False
    if case in ("paper", "below"):
        st.q_isolated = 0.0 if case == "paper" else 0.5 * st.q_delta
    fdi, bank, want = declared_bank_step(compiled, st, case)
    qd = np.full(6, st.q_delta * 0.01)
    qd[want] = st.q_isolated * 0.01
    bank.arg("qd")[:] = qd
    bank.eval()
    np.testing.assert_array_equal(fdi._v_P, bank.res("P"))
    bank.arg("qd")[:] = st.q_delta * 0.01 if want else 3e-3 * 0.01
    bank.eval()
    assert not np.array_equal(fdi._v_P, bank.res("P"))


def imm_mixed_means(Z, p, sizes, eps):
    """The IMM interaction step (Blom and Bar-Shalom) on the state means, written out with its
    transition matrix: pi[j, k] = P(hypothesis k next | j now) = 1 - eps on the diagonal, eps
    shared by the others; x_k <- sum_j pi[j, k] p_j x_j / sum_j pi[j, k] p_j."""
    n = len(sizes)
    pi = np.full((n, n), eps / (n - 1))
    np.fill_diagonal(pi, 1 - eps)
    offs = np.cumsum([0] + list(sizes[:-1]))
    X = np.array([Z[o:o + 5] for o in offs])
    out = np.array(Z, float)
    for k, o in enumerate(offs):
        w = pi[:, k] * p
        out[o:o + 5] = w @ X / w.sum()
    return out


@pytest.mark.parametrize("kind", ["emmae", "mmae"])
def test_mixing_is_the_imm_interaction_of_the_state_means(registry, rng, kind):
    """mixing_rate r: each filter's first five states are mixed as the IMM estimator's interaction
    step does with eps = r dt, against its transition-matrix form; the deflection states are each
    filter's own, r = 0 (the paper's) returns the states bit for bit, and a filter at the floor
    takes mostly the others' mean while the dominant one keeps its own."""
    import casadi as ca

    b = registry.step_builder(kind)
    nz, n = sum(b.sizes), len(b.sizes)
    Z, P, dt = ca.SX.sym("Z", nz), ca.SX.sym("p", n), ca.SX.sym("dt")
    f = ca.Function("mixed", [Z, P, dt, b.settings], [b._mixed(Z, P, dt)])
    z = rng.normal(size=nz)
    p = np.full(n, 0.001)
    p[2] = 1 - 0.001 * (n - 1)
    st = FdiSettings()
    assert st.mixing_rate == FdiSettings.paper().mixing_rate == 0.0
    np.testing.assert_array_equal(np.asarray(f(z, p, 0.01, settings_vector(st))).ravel(), z)
    for rate in (0.1, 3.0, 200.0):  # 200 / s: eps capped at 0.5
        st.mixing_rate = rate
        got = np.asarray(f(z, p, 0.01, settings_vector(st))).ravel()
        np.testing.assert_allclose(got, imm_mixed_means(z, p, b.sizes, min(rate * 0.01, 0.5)), rtol=1e-12, atol=1e-14)
        own = np.ones(nz, bool)
        for o in np.cumsum([0] + b.sizes[:-1]):
            own[o:o + 5] = False
        np.testing.assert_array_equal(got[own], z[own])
    st.mixing_rate = 0.1  # eps = 1e-3: a filter at the floor keeps 1/1.2 of its mean, the dominant one all but 1e-6
    got = np.asarray(f(z, p, 0.01, settings_vector(st))).ravel()
    o2 = sum(b.sizes[:2])
    assert np.max(np.abs(got[o2:o2 + 5] - z[o2:o2 + 5])) < 1e-5 * np.max(np.abs(z))
    share = (0.001 * 0.999) / (0.001 * 0.999 + 1e-3 / (n - 1) * (1 - 0.001))
    xbar = sum(p[k] * z[o:o + 5] for k, o in enumerate(np.cumsum([0] + b.sizes[:-1])))
    np.testing.assert_allclose(got[:5], share * z[:5] + (1 - share) * (xbar - 0.001 * z[:5]) / (1 - 0.001),
                               rtol=1e-12)


def test_the_step_mixes_the_banks_updated_means(registry, compiled):
    """The generated step with mixing_rate > 0 commits the bank's updated states mixed once, with
    the step's probabilities and period; covariances and probabilities are the bank's."""
    from emmae.fdi import EmmaeFdi

    y = np.array([0.01, -0.02, 0.005, 0.08, 0.01])
    u = np.array([0.01, 0.02, -0.03, 0.04, 0.05])
    runs = {}
    for rate in (0.0, 2.0):
        st = FdiSettings(mixing_rate=rate)
        fdi = EmmaeFdi(compiled, st)
        for k, t in enumerate((0.0, 0.01, 0.02, 0.03)):
            fdi.step(t, y + 0.01 * k, 30.0, u * k)
        before = fdi._state.copy()
        fdi.step(0.045, y, 30.0, u)
        runs[rate] = (before, fdi._v_Z.copy(), fdi._v_P.copy(), fdi.p.copy(), fdi)
    fdi0 = runs[0.0][4]
    b = registry.step_builder("emmae")
    fdi0._state[:] = runs[2.0][0]  # the mixed run's state before the last step, stepped without mixing
    fdi0.step(0.045, y, 30.0, u)
    np.testing.assert_array_equal(fdi0._v_P, runs[2.0][2])
    np.testing.assert_array_equal(fdi0.p, runs[2.0][3])
    np.testing.assert_allclose(runs[2.0][1], imm_mixed_means(fdi0._v_Z, fdi0.p, b.sizes, 2.0 * 0.015),
                               rtol=1e-12, atol=1e-15)
    assert not np.allclose(runs[2.0][1], fdi0._v_Z, rtol=1e-9)


def test_without_second_fault_handling_nothing_is_frozen(registry):
    st = FdiSettings.paper()
    st.second_fault = False
    lg = Logic(registry, st)
    for _ in range(4):
        lg.step(only(0, 0.95), dhat=[0.05, 0, 0, 0, 0])
    assert lg.declared[0] and lg.first == -1 and math.isnan(lg.block("frozen")[0])
    for _ in range(4):  # a second declaration while another surface is declared: role "second"
        lg.step(p=np.array([0.001, 0.95, 0.95, 0.001, 0.001, 0.001]))
    assert [e[1:4] for e in lg.events] == [("da1", "declared", "first"), ("da2", "declared", "second")]
    for _ in range(4):  # da2 removed while da1 stays declared: still the second fault
        lg.step(p=np.array([0.049, 0.95, 0.001, 0.0, 0.0, 0.0]))
    for _ in range(4):  # then da1, the only one declared: the first
        lg.step(p=np.array([0.995, 0.001, 0.001, 0.001, 0.001, 0.001]))
    assert [e[1:4] for e in lg.events[2:]] == [("da2", "removed", "second"), ("da1", "removed", "first")]


def test_mmae_surface_probability_is_the_sum_of_its_levels(registry):
    lg = Logic(registry, kind="mmae")
    p = np.full(lg.nf, 0.001)
    p[1:4] = [0.3, 0.3, 0.35]  # the three levels of da1
    p[0] = 1 - p[1:].sum()
    for _ in range(4):
        lg.step(p=p)
    assert lg.block("sp")[0] == pytest.approx(0.95) and lg.declared[0] and lg.first == -1


def test_process_noise_is_the_intensity_times_the_period(registry, compiled):
    """Q = Rw Ts (Sec. VI.A read as an intensity): the step's covariance prediction equals the
    bank's with Q = diag(Rw dt) passed explicitly, for two periods."""
    from emmae.fdi import EmmaeFdi

    st = FdiSettings()
    y = np.array([0.01, -0.02, 0.005, 0.08, 0.01])
    bank = compiled.fast("emmae_bank")
    for dt in (0.01, 0.04):
        fdi = EmmaeFdi(compiled, st)
        fdi.step(0.0, y, 30.0, np.zeros(5))
        Z0, P0, p0 = fdi._v_Z.copy(), fdi._v_P.copy(), fdi.p.copy()
        u = np.full(5, 0.01)
        Z0[np.cumsum([0] + fdi.sizes[:-1])[1:] + 5] = u  # deflection states start at the first commands
        fdi.step(dt, y, 30.0, u)
        bank.arg("Z_prev")[:], bank.arg("P_prev")[:], bank.arg("p_prior")[:] = Z0, P0, p0
        bank.arg("y")[:], bank.arg("U")[:], bank.arg("V")[:], bank.arg("Ts")[:] = y, np.tile(u, 6), 30.0, dt
        bank.arg("Rw")[:] = np.array(st.Rw) * dt
        bank.arg("qd")[:] = st.q_delta * dt
        bank.arg("Rv")[:], bank.arg("floor")[:] = st.Rv, st.floor
        bank.eval()
        np.testing.assert_array_equal(fdi._v_P, bank.res("P"))
        bank.arg("Rw")[:] = np.array(st.Rw)  # the per-step reading gives another covariance
        bank.eval()
        assert not np.allclose(fdi._v_P, bank.res("P"))


@pytest.mark.parametrize("structure", [{}, {"rates": True}, {"floats": True}])
def test_a_bank_driven_alone_gets_the_steps_noise_with_no_surface_declared(aircraft, structure):
    """``<model>_<kind>_bank_noise`` (what FilterBank feeds its bank, the step's own noise rule):
    Q = intensity x dt for p q r alpha beta and for every filter's deflection, the rate noise of
    the rate states or float filters (q_rate, or q_float, not their isolated values), the decay
    exp(-rate_decay dt); and FilterBank passes them on, again when the period changes."""
    from emmae.codegen import FunctionSet, Registry
    from emmae.fdi import FilterBank

    fs = FunctionSet(registry=Registry(aircraft, **structure))
    st = FdiSettings(Rw=(1e-3, 2e-3, 3e-3, 4e-3, 5e-3), q_delta=2e-4, q_isolated=9e-3, q_rate=0.7, q_float=2.5,
                     q_float_isolated=0.1, rate_isolated_factor=0.2, rate_decay=1.5,
                     rate_states="rates" in structure, float_filters="floats" in structure)
    nf = len(fs.registry.bank_sizes())
    q = st.q_float if "floats" in structure else st.q_rate
    bank = FilterBank(fs, st)
    y, u = np.array([0.01, -0.02, 0.005, 0.08, 0.01]), np.full(5, 0.01)
    bank.initialize(y, u)
    for dt in (0.01, 0.037):
        noise = fs.fast("emmae_bank_noise")
        want = {"Rw": np.array(st.Rw) * dt, "qd": np.full(nf, st.q_delta * dt)}
        if structure:
            want.update(qr=np.full(nf, q * dt), rd=np.array([math.exp(-st.rate_decay * dt)]))
        out = dict(zip(noise.name_out, noise(dt, settings_vector(st))))
        assert sorted(out) == sorted(want)
        bank.step(y, u, 30.0, Ts=dt)
        for name, value in want.items():
            np.testing.assert_allclose(np.ravel(out[name]), value, rtol=1e-15, err_msg=name)
            np.testing.assert_array_equal(bank._f.arg(name), np.ravel(out[name]), err_msg=name)


def test_the_filters_take_the_servo_models_deflections_for_the_healthy_surfaces(registry, compiled):
    """servo_model: the deflection each filter is fed for a healthy surface is the servo model's,
    x + clip((u - x)(1 - exp(-dt / tau)), +-rate dt), clipped to the limits, from the commands
    ``u``; it starts at the first commands, restarts at them after a gap longer than max_gap, and
    is the commands themselves with servo_model off (the paper's).  Checked on the step's state
    and on the bank fed those deflections explicitly."""
    from emmae.fdi import EmmaeFdi

    ac = compiled.aircraft
    tau, rate, lo, hi = ac.surface_tau, ac.surface_rate, ac.surface_min, ac.surface_max
    y = np.array([0.01, -0.02, 0.005, 0.08, 0.01])
    # small moves (the lag), a 30 deg jump on da2 (the rate limit), beyond the limit on dr (the clip)
    cmds = [np.array([0.01, 0.02, -0.03, 0.04, 0.05]), np.array([0.03, 0.02, -0.01, 0.02, 0.05]),
            np.array([0.03, 0.02 + 30 * DEG, -0.01, 0.02, 0.05]), np.array([0.0, 0.0, 0.0, 0.0, hi[4] + 0.2])]
    bank = compiled.fast("emmae_bank")
    for on in (True, False):
        st = FdiSettings()
        st.servo_model = on
        assert FdiSettings().servo_model and not FdiSettings.paper().servo_model
        fdi = EmmaeFdi(compiled, st)
        lay = fdi.layout
        fdi.step(0.0, y, 30.0, np.zeros(5))
        fdi.step(0.01, y, 30.0, cmds[0])
        x = cmds[0].copy()
        np.testing.assert_array_equal(fdi._state[lay.slice("servo")], x)  # starts at the first commands
        t = 0.01
        for k, u in enumerate(cmds[1:], start=2):
            dt = k * 0.01 - t  # the step's own dt, to the last bit
            before = fdi._state.copy()
            fdi.step(k * 0.01, y, 30.0, u)
            t = k * 0.01
            uc = np.clip(u, lo, hi)
            want = np.clip(x + np.clip((uc - x) * (1 - np.exp(-dt / tau)), -rate * dt, rate * dt), lo, hi) if on else uc
            np.testing.assert_allclose(fdi._state[lay.slice("servo")], want, rtol=1e-15, atol=1e-18)
            for name, arg in (("Z", "Z_prev"), ("P", "P_prev"), ("p", "p_prior")):
                bank.arg(arg)[:] = before[lay.slice(name)]
            bank.arg("y")[:], bank.arg("V")[:], bank.arg("Ts")[:] = y, 30.0, dt
            bank.arg("U")[:] = np.tile(fdi._state[lay.slice("servo")], 6)
            bank.arg("Rw")[:], bank.arg("qd")[:] = np.array(st.Rw) * dt, st.q_delta * dt
            bank.arg("Rv")[:], bank.arg("floor")[:] = st.Rv, st.floor
            bank.eval()
            np.testing.assert_array_equal(fdi._v_Z, bank.res("Z"))
            x = want
        if on:
            assert abs(x[1] - cmds[2][1]) > 25 * DEG  # the rate limit held da2 back
        fdi.step(t + 0.5, y, 30.0, cmds[1])  # a gap: the servo model restarts at the commands
        np.testing.assert_array_equal(fdi._state[lay.slice("servo")], cmds[1])


def test_the_servo_model_is_where_the_simulated_servos_are_at_every_sample(compiled):
    """The timing: the command issued at t_(k-1) acts over [t_(k-1), t_k] and is the u_prev of the
    sample at t_k; the FDI's servo state at that sample is the simulated servos' position over
    that interval (to rounding), from the sample after the first on, over random commands with
    rate-limited jumps.  A skipped sample (airspeed below V_min) leaves the servo state as it was."""
    from emmae.fdi import EmmaeFdi
    from emmae.sim.plant import Actuators

    ac, rng = compiled.aircraft, np.random.default_rng(11)
    fdi, act = EmmaeFdi(compiled, FdiSettings()), Actuators(ac)
    y, lay = np.array([0.01, -0.02, 0.005, 0.08, 0.01]), fdi.layout
    u = rng.uniform(-0.05, 0.05, 5)
    fdi.step(0.0, y, 30.0, np.zeros(5))
    act.reset(u)  # the first commands start both (the FDI has seen none yet)
    for k in range(1, 60):
        act.step(u, (k - 1) * 0.01, 0.01, 0.0)
        assert fdi.step(k * 0.01, y, 30.0, u)
        if k > 1:
            np.testing.assert_allclose(fdi._state[lay.slice("servo")], act.position, rtol=0, atol=1e-14)
        u = u + rng.choice([0.01, 0.4], p=[0.8, 0.2]) * rng.uniform(-1, 1, 5)
    before = fdi._state[lay.slice("servo")].copy()
    assert not fdi.step(0.6, y, 5.0, u)  # below V_min: skipped
    np.testing.assert_array_equal(fdi._state[lay.slice("servo")], before)


def test_probability_floor_is_clip_and_share(registry):
    """Eq. (23) with the floor: hypotheses below 0.001 are raised to it, the others share the rest."""
    import casadi as ca

    from emmae.codegen import bayes_update

    ll, lp = ca.SX.sym("ll", 4), ca.SX.sym("lp", 4)
    f = ca.Function("b", [lp, ll], [bayes_update(lp, ll, 0.001)])
    prior = np.log([0.25, 0.25, 0.25, 0.25])
    p = np.asarray(f(prior, [0.0, -30.0, -40.0, math.log(0.5)])).ravel()
    q = np.array([1.0, 0.5])
    np.testing.assert_allclose(p, [(1 - 0.002) * q[0] / q.sum(), 0.001, 0.001, (1 - 0.002) * q[1] / q.sum()], rtol=1e-14)
    p = np.asarray(f(prior, [0.0, -30.0, -40.0, -50.0])).ravel()
    np.testing.assert_allclose(p, [0.997, 0.001, 0.001, 0.001], rtol=1e-14)
    assert p.sum() == pytest.approx(1, abs=1e-15)
