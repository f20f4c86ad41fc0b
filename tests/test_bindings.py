"""Differential fuzz test: EmmaeFdi (CasADi buffer interface) and CompiledFdi (C library) are two
bindings of the same generated step and must agree exactly, whatever they are fed."""
import math

import numpy as np
import pytest

from emmae.codegen import find_compiler
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings, MeasurementError, TimeOrderError
from emmae.models.units import DEG

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


def twitchy_settings(rng, kind):
    """Settings that make declarations and removals frequent, so the logic is exercised."""
    st = FdiSettings()
    st.declare_threshold, st.declare_dwell = rng.uniform(0.4, 0.7), rng.choice([0.0, 0.02, 0.05])
    st.remove_threshold, st.remove_dwell = rng.uniform(0.1, 0.3), rng.choice([0.0, 0.02, 0.05])
    st.supervisor.enabled = bool(rng.integers(0, 2))
    st.supervisor.trigger_dwell = rng.choice([0.0, 0.03])
    st.supervisor.release_dwell = rng.choice([0.05, 0.3])
    st.second_fault = bool(rng.integers(0, 2))
    st.Rv = tuple(rng.uniform(0.002, 0.02, 5))  # the filters trust the (noisy) sensors too much
    st.floor = 0.01 if kind == "emmae" else 0.005
    st.supervisor.probe_deg, st.supervisor.probe_hz = rng.choice([0.0, 1.5, 4.0]), rng.uniform(0.5, 3.0)
    st.q_isolated = rng.choice([0.0, 5e-5, 1e-3, 1e-2])
    st.supervisor.declared_hz = rng.choice([0.0, 2.0])
    st.supervisor.declared_deg = rng.choice([0.0, 4.0])
    st.dwell_decay = rng.choice([0.0, 5.0])
    st.servo_model = bool(rng.integers(0, 2))
    st.first_confirm = rng.choice([0.0, 0.02, 0.05])
    st.mixing_rate = rng.choice([0.0, 1.0, 20.0])
    return st


def random_log(rng, n):
    """Rows (t, y, V, u): jumps between operating points, gaps longer than max_gap, repeated and
    backward time stamps, NaN and Inf, airspeed below V_min."""
    t, rows = 0.0, []
    x = np.array([0.0, 0.0, 0.0, 5 * DEG, 0.0])
    u = np.zeros(5)
    for _ in range(n):
        r = rng.uniform()
        t += 0.0 if r < 0.01 else (-0.05 if r < 0.015 else (rng.uniform(0.15, 0.6) if r < 0.03 else 0.01))
        if rng.uniform() < 0.02:  # a new operating point: a sudden, unexplained deflection
            u = rng.uniform(-10, 10, 5) * DEG
            x[:3] = rng.normal(0, 0.3, 3)
        y = x + rng.normal(0, 0.05, 5)
        V = rng.uniform(15, 40) if rng.uniform() > 0.01 else rng.uniform(0, 9)
        uu = u + rng.normal(0, 0.5 * DEG, 5)
        if rng.uniform() < 0.01:
            y[rng.integers(0, 5)] = rng.choice([np.nan, np.inf, -np.inf])
        if rng.uniform() < 0.005:
            uu[rng.integers(0, 5)] = np.nan
        if rng.uniform() < 0.003:
            V = np.nan
        if rng.uniform() < 0.002:
            t_bad = np.nan
            rows.append((t_bad, y, V, uu))
            continue
        rows.append((t, y, V, uu))
    return rows


def drive(fdi, rows, replay=False):
    """Step through rows with the previous row's commands; returns the per-step results.
    ``replay``: like a log replay, keep the last finite commands."""
    out, u_prev = [], np.zeros(5)
    for t, y, V, u in rows:
        try:
            r = fdi.step(t, y, V, u_prev)
        except TimeOrderError:
            r = "time"
        out.append(((r, fdi.last_reason), fdi._state.copy(), fdi.excitation(t if math.isfinite(t) else 0.0)))
        if not replay or np.isfinite(u).all():
            u_prev = u
    return out


def assert_bindings_agree(py, c, rows, min_events: int) -> None:
    """The two bindings driven through ``rows`` give equal results, states, excitations and events,
    ``min_events`` of them at least (the logic was exercised)."""
    a, b = drive(py, rows), drive(c, rows)
    for k, ((ra, sa, ea), (rb, sb, eb)) in enumerate(zip(a, b)):
        assert ra == rb, k
        assert np.array_equal(sa, sb, equal_nan=True), k
        assert np.array_equal(ea, eb), k
    assert [e.as_dict() for e in py.events] == [e.as_dict() for e in c.events]
    assert len(py.events) >= min_events, "the logic was not exercised"


@pytest.mark.parametrize("case", range(8))
def test_the_two_bindings_agree_exactly(compiled, case):
    rng = np.random.default_rng(1000 + case)
    kind = "mmae" if case % 4 == 3 else "emmae"
    st = twitchy_settings(rng, kind)
    rows = random_log(rng, 1500)
    py, c = EmmaeFdi(compiled, st, kind), CompiledFdi(compiled, st, kind)
    assert_bindings_agree(py, c, rows, 6)
    assert [e.as_dict() for e in c.ring_events()] == [e.as_dict() for e in py.events[-32:]]  # the C ring
    kinds = {(e.kind, e.role) for e in py.events}
    if kind == "emmae" and st.second_fault:  # second faults declared, first faults removed under them
        assert {("declared", "second"), ("removed", "first"), ("removed", "second")} <= kinds
    assert py.skipped == c.skipped > 0
    assert py.sample_counts == c.sample_counts and len(py.sample_counts) >= 6  # most cases of a sample occurred
    assert np.array_equal(py.declared, c.declared) and np.array_equal(py.p, c.p)
    assert py.first == c.first and py.combined_probabilities() == c.combined_probabilities()
    np.testing.assert_array_equal(py.residuals, c.residuals)
    np.testing.assert_array_equal(py.residual_covariances, c.residual_covariances)


def test_batch_replay_keeps_the_last_events_of_the_ring_and_counts_the_rest(compiled):
    rng = np.random.default_rng(7)
    st = twitchy_settings(rng, "emmae")
    rows = random_log(rng, 4000)
    py = EmmaeFdi(compiled, st)
    drive(py, rows, replay=True)
    assert len(py.events) > 32
    table = np.array([[t, *y, V, *u] for t, y, V, u in rows])
    c = CompiledFdi(compiled, st)
    c.run(table)
    assert c.events_lost == len(py.events) - 32
    assert c.events == py.events[-32:]
    assert np.array_equal(c._state, py._state, equal_nan=True)


def test_batch_replay_in_chunks_is_one_replay(compiled):
    rng = np.random.default_rng(11)
    st = twitchy_settings(rng, "emmae")
    table = np.array([[t, *y, V, *u] for t, y, V, u in random_log(rng, 600)])
    whole, chunked = CompiledFdi(compiled, st), CompiledFdi(compiled, st)
    whole.run(table)
    chunked.run(table[:250])
    chunked.run(table[250:])
    assert np.array_equal(whole._state, chunked._state, equal_nan=True)
    assert whole.sample_counts == chunked.sample_counts and sum(whole.sample_counts.values()) == 600
    assert [e.as_dict() for e in whole.events] == [e.as_dict() for e in chunked.events]


def test_reset_leaves_both_bindings_alike(compiled):
    for fdi in (EmmaeFdi(compiled), CompiledFdi(compiled)):
        fdi.step(0.0, [0, 0, 0, 0.05, 0], 30.0, [0] * 5)
        fdi.step(0.01, [0, 0, 0, 0.05, 0], 30.0, [0] * 5)
        fdi.reset()
        assert fdi.last_reason == 0 and fdi.sample_counts == {} and fdi.events == [] and fdi.skipped == 0


def test_both_bindings_check_their_inputs_the_same_way(compiled):
    for fdi in (EmmaeFdi(compiled), CompiledFdi(compiled)):
        with pytest.raises(MeasurementError, match="y must have 5"):
            fdi.step(0.0, np.zeros(4), 30.0, np.zeros(5))
        y = np.array([0.0, 0.0, 0.0, 0.05, 0.0])
        assert fdi.step(0.0, y, 30.0, np.zeros(5))
        assert not fdi.step(math.nan, y, 30.0, np.zeros(5))  # non-finite time: skipped
        with pytest.raises(TimeOrderError, match="time must increase"):
            fdi.step(0.0, y, 30.0, np.zeros(5))
        assert fdi.skipped == 2 and isinstance(fdi.p, np.ndarray) and isinstance(fdi.surface_p, np.ndarray)
        before = fdi.p
        fdi.step(0.01, y, 30.0, np.zeros(5))
        assert np.shares_memory(before, fdi.p) and np.shares_memory(fdi.p, fdi._state)  # p a view ...
        assert not np.shares_memory(fdi.surface_p, fdi._state)  # ... surface_p a copy
