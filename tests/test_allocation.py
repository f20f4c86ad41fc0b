"""The allocation QP against independent exact references, merged limits, rate limits, bad input."""
import math

import numpy as np
import pytest
import qpsolvers
from scipy.optimize import lsq_linear

from emmae.allocation import AllocationError, AllocatorSettings, ControlAllocator
from emmae.models import SURFACES

from qp_reference import enumerate_qp, kkt_violation, qp_terms
from emmae.models.units import DEG

BACKENDS = ["osqp"] + [s for s in ("daqp", "quadprog", "clarabel") if s in qpsolvers.available_solvers]


@pytest.fixture(scope="module")
def B(compiled):
    return np.asarray(compiled["effectiveness"](np.zeros(5), 30.0))


def make(compiled, solver="osqp", **kw):
    return ControlAllocator.from_functions(compiled, solver=solver, **kw)


def bvls_reference(al, v, lb, ub):
    """Bounded least squares (scipy BVLS) of the same objective: a second, different exact solver."""
    eps = al.settings.eps
    A = np.vstack([al.Wv[:, None] * al.B, math.sqrt(eps) * np.diag(al.Wd)])
    b = np.concatenate([al.Wv * v, math.sqrt(eps) * al.Wd * al.delta_pref])
    fixed = lb >= ub
    x = np.where(fixed, lb, 0.0)
    free = ~fixed
    sol = lsq_linear(A[:, free], b - A[:, fixed] @ lb[fixed], bounds=(lb[free], ub[free]), method="bvls", tol=1e-15)
    x[free] = sol.x
    return x


def random_cases(rng, al, n):
    for _ in range(n):
        al.failed.clear()
        scale = rng.choice([0.1, 1.0, 5.0])  # 5x the authority saturates
        v = rng.normal(0, 1, 3) * np.array([0.03, 0.15, 0.03]) * scale
        k = rng.integers(0, 3)
        for i in rng.choice(5, size=k, replace=False):
            al.merge_limits(int(i), rng.uniform(-15 * DEG, 15 * DEG))
        prev = rng.uniform(-20 * DEG, 20 * DEG, 5) if rng.random() < 0.5 else None
        yield v, prev


def test_effectiveness_is_generated(compiled, B, aircraft):
    for j, s in enumerate(SURFACES):
        v = aircraft.surfaces[s]
        np.testing.assert_array_equal(B[:, j], [v.CL, v.CM, v.CN])


def test_osqp_is_exact_on_10000_random_cases(compiled):
    al = make(compiled)
    rng = np.random.default_rng(11)
    worst, worst_kkt, fallbacks, saturated, merged = 0.0, 0.0, 0, 0, 0
    for k, (v, prev) in enumerate(random_cases(rng, al, 10000)):
        r = al.allocate(v, prev)
        ref = bvls_reference(al, v, r.lower, r.upper)
        worst = max(worst, np.max(np.abs(r.delta - ref)))
        H, q = qp_terms(al.B, v, al.Wv, al.Wd, al.settings.eps, al.delta_pref)
        worst_kkt = max(worst_kkt, kkt_violation(H, q, r.delta, r.lower, r.upper) / np.max(np.abs(q)))
        fallbacks += r.solver != "osqp"
        saturated += (r.active_lower | r.active_upper).any() and not (r.lower == r.upper).all()
        merged += bool(al.failed)
        if k < 1000:  # active-set enumeration, fully independent, on the first thousand
            assert np.max(np.abs(r.delta - enumerate_qp(H, q, r.lower, r.upper))) <= 1e-6
    assert worst <= 1e-6, worst
    assert worst_kkt <= 1e-6, worst_kkt
    assert saturated > 2000 and merged > 5000  # the cases do exercise bounds and merged limits
    assert fallbacks <= 10  # OSQP + certificate nearly always; a fallback is still exact


def test_the_guess_first_certificate_is_the_full_one(compiled):
    """_certified evaluates the guess alone before every swap: the same deflections, bit for bit,
    as the full certificate, on OSQP's guesses and on deliberately wrong ones (that need swaps)."""
    al = make(compiled)
    rng = np.random.default_rng(5)
    swapped = 0
    for v, prev in random_cases(rng, al, 2000):
        al.allocate(v, prev)
        q, l, u, lb, ub = (a.copy() for a in al._prepare(v, prev))
        x0 = al._osqp_solver.solution.x if rng.random() < 0.5 else rng.uniform(-1, 1, al.n)
        y0 = al._osqp_solver.solution.y if rng.random() < 0.5 else rng.normal(0, 1, al.n)
        got = al._certified(np.array(x0), np.array(y0), q, l, u, lb, ub)
        full = al._cert
        for name, val in zip(("x0", "y0", "q", "l", "u", "lb", "ub"), (x0, y0, q, l, u, lb, ub)):
            full.arg(name)[:] = val
        full.eval()
        want = full.res("delta").copy() if full.res("ok")[0] > 0.5 else None
        assert (got is None) == (want is None)
        if got is not None:
            assert np.array_equal(got, want)
        swapped += al._guess_ok[0] < 0.5
    assert swapped > 200  # the wrong guesses did take the full path


@pytest.mark.parametrize("solver", BACKENDS)
def test_backends_agree_with_reference(compiled, solver):
    al = make(compiled, solver=solver)
    rng = np.random.default_rng(5)
    for v, prev in random_cases(rng, al, 500):
        r = al.allocate(v, prev)
        assert np.max(np.abs(r.delta - bvls_reference(al, v, r.lower, r.upper))) <= 1e-6


@pytest.mark.parametrize("solver", BACKENDS)
def test_attainable_v_reproduced(compiled, solver):
    al = make(compiled, solver=solver, rate_limits=False)
    rng = np.random.default_rng(2)
    for _ in range(200):
        delta_true = rng.uniform(-10 * DEG, 10 * DEG, 5)
        v = al.B @ delta_true
        r = al.allocate(v)
        assert r.attainable
        # documented bound: relative error of the weighted error at most eps / sigma_min(W_v B)^2
        bound = al.settings.eps / np.linalg.svd(al.Wv[:, None] * al.B, compute_uv=False)[-1] ** 2
        assert np.linalg.norm(al.Wv * r.residual) <= bound * np.linalg.norm(al.Wv * v) * 1.01 + 1e-12


@pytest.mark.parametrize("solver", BACKENDS)
def test_unattainable_v_is_least_squares_saturated(compiled, solver):
    al = make(compiled, solver=solver, rate_limits=False)
    v = np.array([0.2, 0.5, -0.1])  # beyond the authority on every axis
    r = al.allocate(v)
    assert not r.attainable
    # the primary objective is optimal: compare with the saturating least-squares optimum
    lb, ub = al.lower, al.upper
    opt = lsq_linear(al.Wv[:, None] * al.B, al.Wv * v, bounds=(lb, ub), method="bvls", tol=1e-15)
    primary = np.sum((al.Wv * (al.B @ r.delta - v)) ** 2)
    assert primary <= np.sum(opt.fun**2) * (1 + 1e-6) + 1e-12
    assert (r.active_lower | r.active_upper).sum() >= 3


@pytest.mark.parametrize("solver", BACKENDS)
def test_merged_limits_hold_a_locked_surface_and_cancel_its_torque(compiled, solver):
    al = make(compiled, solver=solver, rate_limits=False)
    al.merge_limits("da1", 5 * DEG)
    r = al.allocate(np.zeros(3))
    assert r.delta[SURFACES.index("da1")] == 5 * DEG
    assert r.attainable and np.max(np.abs(r.v_achieved)) <= 1e-7
    assert abs(r.delta[SURFACES.index("da2")]) > 1 * DEG  # the healthy aileron compensates
    v = np.array([0.002, -0.01, 0.003])
    r = al.allocate(v)
    assert r.delta[0] == 5 * DEG and r.attainable
    # a second failed surface
    al.merge_limits("de1", -3 * DEG)
    r = al.allocate(v)
    assert r.delta[0] == 5 * DEG and r.delta[SURFACES.index("de1")] == -3 * DEG
    assert r.attainable and np.max(np.abs(r.residual)) <= 1e-7
    al.restore("da1")
    assert al.allocate(v).delta[0] != 5 * DEG


def test_failed_rudder_leaves_yaw_unattainable(compiled):
    al = make(compiled, rate_limits=False)
    al.merge_limits("dr", 0.0)
    r = al.allocate(np.array([0.001, 0.0, 0.01]))
    assert not r.attainable
    assert abs(r.residual[0]) <= 1e-7 and abs(r.residual[2] + 0.01) <= 1e-9


@pytest.mark.parametrize("solver", BACKENDS)
def test_rate_limits_hold_across_steps(compiled, solver, aircraft):
    al = make(compiled, solver=solver, Ts=0.01)
    step = aircraft.surface_rate * 0.01
    prev = np.zeros(5)
    for k in range(60):
        v = np.array([0.02, -0.1, 0.02]) if k >= 5 else np.zeros(3)
        r = al.allocate(v, prev)
        assert np.all(np.abs(r.delta - prev) <= step + 1e-12)
        prev = r.delta
    assert al.allocate(np.array([0.02, -0.1, 0.02]), prev).attainable  # it gets there eventually


def test_bad_input_raises_typed_errors(compiled, B):
    al = make(compiled)
    with pytest.raises(AllocationError, match="virtual control is not finite"):
        al.allocate([np.nan, 0, 0])
    with pytest.raises(AllocationError, match="v must have 3 elements"):
        al.allocate([0, 0])
    with pytest.raises(AllocationError, match="inconsistent bounds for da2"):
        al.allocate(np.zeros(3), lower=[-0.1, 0.2, -0.1, -0.1, -0.1], upper=[0.1, 0.1, 0.1, 0.1, 0.1])
    with pytest.raises(AllocationError, match="delta_prev has non-finite"):
        al.allocate(np.zeros(3), delta_prev=[0, 0, np.inf, 0, 0])
    with pytest.raises(AllocationError, match="estimated deflection of de2 is not a finite number"):
        al.merge_limits("de2", np.nan)
    with pytest.raises(AllocationError, match=r"B must be 3 x N \(moments x surfaces\), got \(2, 5\)"):
        ControlAllocator(B[:2], -np.ones(5), np.ones(5))
    with pytest.raises(AllocationError, match=r"B must be 3 x 4 \(moments x surfaces\), got \(3, 5\)"):
        ControlAllocator(B, -np.ones(5), np.ones(5), surfaces=("a", "b", "c", "d"))
    with pytest.raises(AllocationError, match="surface names must be distinct"):
        ControlAllocator(B, -np.ones(5), np.ones(5), surfaces=("a", "b", "c", "d", "a"))
    with pytest.raises(AllocationError, match="position limit of u2 is not finite"):  # names default to u0, u1, ...
        ControlAllocator(B, -np.ones(5), [1, 1, np.inf, 1, 1])
    with pytest.raises(AllocationError, match="lower < upper"):
        ControlAllocator(B, np.ones(5), -np.ones(5))
    with pytest.raises(AllocationError, match="not installed"):
        ControlAllocator(B, -np.ones(5), np.ones(5), solver="no-such-solver")
    with pytest.raises(AllocationError, match="upper position limit of de1 is not finite"):
        ControlAllocator(B, -np.ones(5), [1, 1, np.inf, 1, 1], surfaces=SURFACES)
    with pytest.raises(AllocationError, match="lower position limit of da1 is not finite"):
        ControlAllocator(B, [-np.inf, -1, -1, -1, -1], np.ones(5), surfaces=SURFACES)
    with pytest.raises(AllocationError, match="failed_command must be one of"):
        ControlAllocator(B, -np.ones(5), np.ones(5), settings=AllocatorSettings(failed_command="zero"))
    # a NaN rate limit once sent every surface to its lower limit, a NaN preference gave NaN deflections
    with pytest.raises(AllocationError, match="rate must be finite"):
        ControlAllocator(B, -np.ones(5), np.ones(5), rate=np.full(5, np.nan))
    with pytest.raises(AllocationError, match="delta_pref must be finite"):
        ControlAllocator(B, -np.ones(5), np.ones(5), settings=AllocatorSettings(delta_pref=(np.nan,) * 5))
    with pytest.raises(AllocationError, match="Wv must be >= 0"):
        ControlAllocator(B, -np.ones(5), np.ones(5), settings=AllocatorSettings(Wv=(1.0, -1.0, 1.0)))
    with pytest.raises(AllocationError, match="Wd must be finite"):
        ControlAllocator(B, -np.ones(5), np.ones(5), settings=AllocatorSettings(Wd=(1.0, np.inf, 1.0, 1.0, 1.0)))
    with pytest.raises(AllocationError, match="eps must be positive and finite"):
        ControlAllocator(B, -np.ones(5), np.ones(5), settings=AllocatorSettings(eps=np.inf))
    with pytest.raises(AllocationError, match="Ts must be a positive, finite period"):
        ControlAllocator(B, -np.ones(5), np.ones(5), Ts="0.01")


def test_nonconvergence_falls_back_exactly(compiled):
    """An iteration limit OSQP cannot meet: the status is caught and the exact fallback used."""
    st = AllocatorSettings()
    st.osqp.update(max_iter=1, check_termination=1)
    al = make(compiled, settings=st)
    rng = np.random.default_rng(9)
    names = set()
    for v, prev in random_cases(rng, al, 200):
        r = al.allocate(v, prev)
        names.add(r.solver)
        assert np.max(np.abs(r.delta - bvls_reference(al, v, r.lower, r.upper))) <= 1e-6
    assert "bvls-fallback" in names


def test_bounds_and_scaled_problem_match_numpy(compiled, aircraft):
    al = make(compiled)
    rng = np.random.default_rng(23)
    lo, hi, step = aircraft.surface_min, aircraft.surface_max, aircraft.surface_rate * al.Ts
    for v, prev in random_cases(rng, al, 300):
        if prev is None:
            lb, ub = lo.copy(), hi.copy()
        else:  # a previous deflection outside the limits collapses the window onto the nearest one
            lb, ub = np.clip(prev - step, lo, hi), np.clip(prev + step, lo, hi)
        for i, d in al.failed.items():
            lb[i] = ub[i] = d
        got_lb, got_ub = al.bounds(prev)
        np.testing.assert_array_equal(got_lb, lb)
        np.testing.assert_array_equal(got_ub, ub)
        H, q, l, u, c, D = al.scaled_problem(v, prev)
        np.testing.assert_allclose(c + D * l, lb, atol=1e-15)
        np.testing.assert_allclose(c + D * u, ub, atol=1e-15)
        x = enumerate_qp(H, q, l, u)
        np.testing.assert_allclose(c + D * x, al.allocate(v, prev).delta, atol=1e-6)
    with pytest.raises(AllocationError, match="v must have 3 elements"):
        al.scaled_problem(np.zeros(2))


# ------------------------------------------------------------------ null-space injection
def test_null_space_produces_no_moment_and_misses_the_rudder(compiled, B):
    al = make(compiled)
    N = al.null_space()
    assert N.shape == (5, 2)  # 5 surfaces, 3 independent moments
    np.testing.assert_allclose(B @ N, 0, atol=1e-15)
    np.testing.assert_allclose(N.T @ N, np.eye(2), atol=1e-14)
    assert np.all(N[SURFACES.index("dr")] == 0)  # alone in yaw: no redundancy to hide it in
    # a hand-built null vector (symmetric ailerons, elevators compensating the pitch) lies in the span
    n = np.array([1.0, 1.0, -B[1, 0] / B[1, 2], -B[1, 0] / B[1, 2], 0.0])
    np.testing.assert_allclose(N @ (N.T @ n), n, atol=1e-14)


@pytest.mark.parametrize("solver", BACKENDS)
def test_a_preferred_null_space_offset_moves_the_surfaces_by_exactly_that(compiled, solver):
    """Away from the bounds the QP's answer with a null-space preference is the plain answer
    plus the offset (B delta unchanged); within them, the bounds still hold."""
    al = make(compiled, solver)
    tol = 1e-9 if solver == "osqp" else 1e-6  # OSQP's answer is made exact; the others stop at their tolerance
    off = al.null_space() @ np.array([1.5, -1.0]) * DEG
    for v in ([0.0, 0.0, 0.0], [0.002, -0.004, 0.001], [-0.003, 0.01, -0.002]):
        r0, r1 = al.allocate(v), al.allocate(v, prefer=off)
        np.testing.assert_allclose(r1.delta, r0.delta + off, rtol=0, atol=tol)
        np.testing.assert_allclose(r1.residual, r0.residual, rtol=0, atol=tol * 1e-3)  # B offset = 0
    if solver != "osqp":
        return  # along the null space the curvature is only eps: interior-point answers stop ~1e-6 rad off the bound
    lb = al.lower.copy()
    lb[0] = -0.2 * DEG  # da1 may not go below -0.2 deg: its share of the offset is cut there
    r = al.allocate([0.0, 0.0, 0.0], lower=lb, prefer=-off if off[0] > 0 else off)
    assert r.delta[0] == pytest.approx(-0.2 * DEG, abs=1e-12) and np.all(r.delta >= lb - 1e-12)
    ref = bvls_reference_pref(al, np.zeros(3), lb, al.upper, al.delta_pref + (-off if off[0] > 0 else off))
    np.testing.assert_allclose(r.delta, ref, rtol=0, atol=max(tol, 1e-8))


def bvls_reference_pref(al, v, lb, ub, pref):
    eps = al.settings.eps
    A = np.vstack([al.Wv[:, None] * al.B, math.sqrt(eps) * np.diag(al.Wd)])
    b = np.concatenate([al.Wv * v, math.sqrt(eps) * al.Wd * pref])
    return lsq_linear(A, b, bounds=(lb, ub), method="bvls", tol=1e-15).x


def test_a_bad_preferred_offset_is_a_typed_error(compiled):
    al = make(compiled)
    with pytest.raises(AllocationError, match="prefer must have 5"):
        al.allocate([0.0, 0.0, 0.0], prefer=np.zeros(4))
    with pytest.raises(AllocationError, match="preferred offset is not finite"):
        al.allocate([0.0, 0.0, 0.0], prefer=[0.0, math.nan, 0.0, 0.0, 0.0])


def test_injection_signal_is_one_sine_per_direction():
    from emmae.allocation import InjectionSettings, NullSpaceInjection

    N = np.array([[0.5, 0.0], [0.5, 0.2], [-1.0, 1.0], [0.0, -0.4], [0.0, 0.0]])
    inj = NullSpaceInjection(N, InjectionSettings(amplitude_deg=2.0, frequencies_hz=(1.0, 0.25), start=1.0))
    assert np.all(inj.offset(0.5) == 0)
    t = 1.0 + 0.25  # a quarter period of 1 Hz: first direction at its peak, second at sin(pi / 8)
    want = 2 * DEG * (N[:, 0] / 1.0 * 1.0 + N[:, 1] / 1.0 * math.sin(2 * math.pi * 0.25 * 0.25))
    np.testing.assert_allclose(inj.offset(t), want, atol=1e-15)


def test_injection_pauses_only_when_asked_while_a_surface_is_excited_or_declared():
    from emmae.allocation import InjectionSettings, NullSpaceInjection

    N = np.array([[1.0], [-1.0], [0.0], [0.0], [0.0]])
    on, off = NullSpaceInjection(N), NullSpaceInjection(N, InjectionSettings(pause=False))  # paused by default
    quiet, one = np.zeros(5), np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    assert not on.paused(quiet, quiet)
    assert on.paused(one, quiet) and on.paused(quiet, one)
    assert not off.paused(one, one)


def test_healthy_injection_keeps_the_declared_surfaces_still(compiled):
    """The patterns of ``healthy``: in B's null space, exactly 0 on every declared surface, the
    largest entry 1; the rudder, in no pattern, changes nothing; two declared surfaces of the
    default aircraft leave none; and without ``healthy`` the declared flags change nothing."""
    from emmae.allocation import InjectionSettings, NullSpaceInjection

    al = make(compiled)
    inj = NullSpaceInjection(al.null_space(), InjectionSettings(healthy=True, amplitude_deg=2.0))
    plain = NullSpaceInjection(al.null_space(), InjectionSettings(amplitude_deg=2.0))
    t = 0.37
    for i in range(4):
        declared = np.zeros(5)
        declared[i] = 1.0
        d, _ = inj._pattern((i,))
        assert d.shape == (5, 1) and d[i, 0] == 0.0 and np.max(np.abs(d)) == 1.0
        np.testing.assert_allclose(al.B @ d, 0.0, atol=1e-14)
        off = inj.offset(t, declared)
        assert off[i] == 0.0 and np.max(np.abs(off)) > 0.1 * DEG
        np.testing.assert_allclose(al.B @ off, 0.0, atol=1e-14)
        np.testing.assert_allclose(off, 2 * DEG * d[:, 0] * math.sin(2 * math.pi * 0.8 * t), rtol=1e-15)
        assert np.array_equal(plain.offset(t, declared), plain.offset(t))
    assert np.array_equal(inj.offset(t, [0, 0, 0, 0, 1]), inj.offset(t)) and np.any(inj.offset(t) != 0)
    assert np.all(inj.offset(t, [1, 0, 1, 0, 0]) == 0)


def test_healthy_injection_pauses_only_for_an_excited_surface_not_declared():
    from emmae.allocation import InjectionSettings, NullSpaceInjection

    N = np.array([[1.0], [-1.0], [0.0], [0.0], [0.0]])
    inj = NullSpaceInjection(N, InjectionSettings(healthy=True))
    quiet, one, two = np.zeros(5), np.array([0.0, 0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, 1.0, 0.0])
    assert not inj.paused(quiet, quiet) and not inj.paused(one, one) and not inj.paused(quiet, one)
    assert inj.paused(one, quiet) and inj.paused(two, one)
    assert not NullSpaceInjection(N, InjectionSettings(healthy=True, pause=False)).paused(one, quiet)


@pytest.mark.parametrize("kw, match", [
    (dict(amplitude_deg=-1.0), "amplitude_deg"), (dict(amplitude_deg=math.nan), "amplitude_deg"),
    (dict(frequencies_hz=()), "frequencies_hz"), (dict(frequencies_hz=(1.0, 1.0)), "differ"),
    (dict(frequencies_hz=(0.0,)), "frequencies_hz"), (dict(start=-1.0), "start"), (dict(pause=1), "pause"),
    (dict(healthy="yes"), "healthy"),
])
def test_bad_injection_settings_are_typed_errors(kw, match):
    from emmae.allocation import InjectionError, InjectionSettings

    with pytest.raises(InjectionError, match=match):
        InjectionSettings(**kw).validate()


def test_surfaces_are_addressed_by_name_or_valid_index_only(compiled):
    al = make(compiled)
    al.merge_limits("da1", 5 * DEG)
    before = dict(al.failed), al.bounds()
    bad = [("xx", "unknown surface 'xx'"), (5, "out of range 0..4"), (-1, "out of range 0..4"),
           (1.5, "whole-number index"), (2.0, "whole-number index"), (True, "whole-number index"),
           (None, "whole-number index")]
    for surface, msg in bad:
        with pytest.raises(AllocationError, match=msg):
            al.merge_limits(surface, 0.0)
        with pytest.raises(AllocationError, match=msg):
            al.restore(surface)
    for d in (np.nan, np.inf, "1", None, True, np.array([0.1, 0.2])):
        with pytest.raises(AllocationError, match="not a finite number"):
            al.merge_limits("de1", d)
    # a refused merge or restore leaves nothing half-done
    assert al.failed == before[0]
    np.testing.assert_array_equal(al.bounds()[0], before[1][0])
    np.testing.assert_array_equal(al.bounds()[1], before[1][1])
    al.merge_limits(np.int64(3), np.array(1 * DEG))  # a 0-d array is a number
    assert set(al.failed) == {0, 3} and al.failed[3] == 1 * DEG


def test_every_surface_failed_is_a_flagged_degraded_mode(compiled, aircraft):
    al = make(compiled)
    est = np.array([5, -3, 2, 40, -1]) * DEG  # de2's estimate beyond its limit: clipped
    for i, d in enumerate(est):
        al.merge_limits(i, d)
    assert al.degraded
    r = al.allocate([0.01, -0.02, 0.003], np.zeros(5))
    held = np.clip(est, aircraft.surface_min, aircraft.surface_max)
    assert r.degraded and r.solver == "degraded"
    np.testing.assert_array_equal(r.delta, held)
    assert not r.attainable
    # a removal gives the surface back at once: the next allocation moves it
    al.restore("de1")
    assert not al.degraded
    r = al.allocate([0.0, 0.03, 0.0], np.zeros(5))
    assert not r.degraded and r.solver == "osqp"
    assert r.delta[2] != held[2] and r.lower[2] < r.upper[2]
    np.testing.assert_array_equal(np.delete(r.delta, 2), np.delete(held, 2))


@pytest.mark.parametrize("solver", BACKENDS)
def test_active_bounds_are_the_same_with_every_solver(compiled, solver):
    """Active sets within ``active_tol``: an interior-point answer a hair inside a bound counts as at it."""
    rng = np.random.default_rng(31)
    ref, al = make(compiled), make(compiled, solver=solver)
    n_active = 0
    for v, prev in random_cases(rng, ref, 150):
        al.failed = dict(ref.failed)
        r, s = ref.allocate(v, prev), al.allocate(v, prev)
        exact = bvls_reference(ref, v, r.lower, r.upper)
        tol = ref.settings.active_tol  # 1e-6 rad: the exactness every backend reaches here
        lo, hi = exact <= r.lower + tol, exact >= r.upper - tol
        np.testing.assert_array_equal(s.active_lower, lo)
        np.testing.assert_array_equal(s.active_upper, hi)
        np.testing.assert_array_equal(r.active_lower, lo)
        n_active += int(lo.sum() + hi.sum())
    assert n_active > 100


def test_a_failed_surface_is_commanded_as_if_healthy(compiled):
    """``failed_command``: the others are allocated with the failed surface at its estimate; the
    failed one gets what a healthy allocation would give it ("healthy") or its estimate."""
    v, prev = np.array([0.004, -0.03, 0.002]), np.zeros(5)
    free = make(compiled).allocate(v, prev)
    for mode in ("healthy", "estimate"):
        al = make(compiled, settings=AllocatorSettings(failed_command=mode))
        al.merge_limits("de1", 4 * DEG)
        r = al.allocate(v, prev)
        assert r.delta[2] == 4 * DEG
        expected = free.delta[2] if mode == "healthy" else 4 * DEG
        assert abs(r.command[2] - expected) <= 1e-12
        np.testing.assert_array_equal(np.delete(r.command, 2), np.delete(r.delta, 2))
        assert abs(r.command[2] - r.delta[2]) > 1 * DEG or mode == "estimate"
