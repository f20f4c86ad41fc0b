"""Generated Jacobians against central finite differences and hand derivations."""

import numpy as np
import pytest

from emmae.models import NO_FAULT, SURFACES, emmae_hypotheses, mmae_hypotheses, second_fault_hypotheses
from emmae.models.units import DEG

ALL_HYPOTHESES = emmae_hypotheses() + second_fault_hypotheses() + mmae_hypotheses()
#: One hypothesis of each kind (no fault, a single fault, a second fault, an MMAE level), for the
#: Jacobian checks of a registry's structural options (gust states, rate states).
KIND_HYPOTHESES = (NO_FAULT, emmae_hypotheses()[3], second_fault_hypotheses()[7], mmae_hypotheses()[4])


def awkward_points(rng, n, nz):
    """High rates, alpha and beta of +-15 deg, V from 15 to 45 m/s, large deflections."""
    for _ in range(n):
        z = np.concatenate([rng.uniform(-3.0, 3.0, 3), rng.uniform(-15 * DEG, 15 * DEG, 2),
                            rng.uniform(-20 * DEG, 20 * DEG, nz - 5)])
        u = rng.uniform(-20 * DEG, 20 * DEG, 5)
        V = rng.uniform(15.0, 45.0)
        yield z, u, V


def extra_args(hyp, rng):
    out = []
    if hyp.known:
        out.append(rng.uniform(-20 * DEG, 20 * DEG, len(hyp.known)))
    if hyp.scaled:
        out.append(rng.uniform(0.0, 1.0, len(hyp.scaled)))
    return out


def central_jacobian(fun, x0, h):
    cols = []
    for k in range(x0.size):
        e = np.zeros_like(x0)
        e[k] = h
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * h))
    return np.column_stack(cols)


def check_F_and_G(registry, hyp, rng, n: int = 20):
    """F and G of ``hyp`` in ``registry`` against central differences of its f at ``n`` awkward points."""
    f, F, G = (registry.function(f"{hyp.name}_{q}") for q in ("f", "F", "G"))
    nz = registry.augmented(hyp).z.numel()
    # tolerance: central differences with h = 1e-6 have O(h^2) truncation and
    # O(eps/h) rounding error; relative 1e-6 of the Jacobian's scale bounds both.
    for z, u, V in awkward_points(rng, n, nz):
        ex = extra_args(hyp, rng)
        Fa = np.asarray(F(z, u, V, *ex))
        Ga = np.asarray(G(z, u, V, *ex))
        Fn = central_jacobian(lambda zz: np.asarray(f(zz, u, V, *ex)).ravel(), z, 1e-6)
        Gn = central_jacobian(lambda uu: np.asarray(f(z, uu, V, *ex)).ravel(), u, 1e-6)
        assert np.max(np.abs(Fa - Fn)) <= 1e-6 * max(1.0, np.max(np.abs(Fa)))
        assert np.max(np.abs(Ga - Gn)) <= 1e-6 * max(1.0, np.max(np.abs(Ga)))


@pytest.mark.parametrize("hyp", ALL_HYPOTHESES, ids=lambda h: h.name)
def test_F_and_G_equal_central_differences(registry, hyp):
    check_F_and_G(registry, hyp, np.random.default_rng(7 + ALL_HYPOTHESES.index(hyp)))


def test_hand_derived_entries(registry, aircraft, rng):
    """Entries derived by hand from Eqs. (4)-(8), not copied from the garbled Eq. (11)."""
    ac, a = aircraft, aircraft.aero
    Ixx, Iyy, Izz, Ixz = ac.inertia[0, 0], ac.inertia[1, 1], ac.inertia[2, 2], ac.inertia[0, 2]
    D1 = Ixx * Izz - Ixz**2
    F, G = registry.function("nf_F"), registry.function("nf_G")
    for z, u, V in awkward_points(rng, 10, 5):
        p, q, r, alpha, beta = z
        qbar = 0.5 * ac.rho * V**2
        Fa, Ga = np.asarray(F(z, u, V)), np.asarray(G(z, u, V))
        # d(pdot)/dp: roll damping plus the gyroscopic term of p x I p, Eq. (4)
        dpdot_dp = (qbar * ac.S * ac.b**2 / (2 * V) * (Izz * a["CL_p"] - Ixz * a["CN_p"])
                    - Ixz * (Ixx - Iyy + Izz) * q) / D1
        assert Fa[0, 0] == pytest.approx(dpdot_dp, rel=1e-12, abs=1e-12)
        # d(qdot)/dq: pitch damping only
        assert Fa[1, 1] == pytest.approx(qbar * ac.S * ac.c**2 * a["CM_q"] / (2 * V * Iyy), rel=1e-12)
        # qdot = (M - (Ixx - Izz) p r - Ixz (r^2 - p^2)) / Iyy, so
        # d(qdot)/dp = (-(Ixx - Izz) r + 2 Ixz p) / Iyy (Eq. 11 prints the garbled "- 2 Ixz p")
        assert Fa[1, 0] == pytest.approx((-(Ixx - Izz) * r + 2 * Ixz * p) / Iyy, rel=1e-12, abs=1e-12)
        # d(alphadot)/dalpha = rho V S (CX1 + CZ2) / (2 m), Eq. (8)
        assert Fa[3, 3] == pytest.approx(ac.rho * V * ac.S * (a["CX1"] + a["CZ2"]) / (2 * ac.m), rel=1e-12)
        assert Fa[3, 1] == 1.0 and Fa[4, 2] == -1.0
        # d(betadot)/dbeta = rho V S CY1 / (2 m)
        assert Fa[4, 4] == pytest.approx(ac.rho * V * ac.S * a["CY1"] / (2 * ac.m), rel=1e-12)
        for j, s in enumerate(SURFACES):
            sv = ac.surfaces[s]
            CL, CM, CN = sv.CL, sv.CM, sv.CN
            expected = [qbar * ac.S * ac.b * (Izz * CL - Ixz * CN) / D1,
                        qbar * ac.S * ac.c * CM / Iyy,
                        qbar * ac.S * ac.b * (Ixx * CN - Ixz * CL) / D1, 0.0, 0.0]
            np.testing.assert_allclose(Ga[:, j], expected, rtol=1e-12, atol=1e-15)
