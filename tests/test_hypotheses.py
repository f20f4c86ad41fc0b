"""Structure of the augmented models, Eqs. (16)-(19), and the substitutions of Sec. X and Eq. (2)."""

import numpy as np
import pytest

from emmae.models import (
    SURFACES, Hypothesis, HypothesisError, ReducedModel, augment, emmae_hypotheses, load_aircraft,
    loss_of_effectiveness, second_fault, second_fault_hypotheses, single_fault,
)


def point(rng, nz=5):
    z = np.concatenate([rng.normal(0, 0.5, 3), rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.3, 0.3, nz - 5)])
    return z, rng.uniform(-0.3, 0.3, 5), rng.uniform(15, 45)


@pytest.mark.parametrize("i,surface", list(enumerate(SURFACES)))
def test_augmented_structure(registry, rng, i, surface):
    Fz, Gz, Hz = (registry.function(f"{surface}_{q}") for q in ("F", "G", "H"))
    Fnf, Gnf = registry.function("nf_F"), registry.function("nf_G")
    for _ in range(5):
        z, u, V = point(rng, 6)
        u_sub = u.copy()
        u_sub[i] = z[5]  # the nominal model evaluated with u_i replaced by delta_i
        F, G = np.asarray(Fz(z, u, V)), np.asarray(Gz(z, u, V))
        np.testing.assert_allclose(F[:5, 5], np.asarray(Gnf(z[:5], u_sub, V))[:, i], rtol=1e-14)  # Eq. (16)
        np.testing.assert_allclose(F[:5, :5], np.asarray(Fnf(z[:5], u_sub, V)), rtol=1e-14)
        assert np.all(F[5, :] == 0.0)
        assert np.all(G[:, i] == 0.0)  # Eq. (17): column i zeroed
        G_expected = np.asarray(Gnf(z[:5], u_sub, V))
        G_expected[:, i] = 0.0
        np.testing.assert_allclose(G[:5], G_expected, rtol=1e-14)
        assert np.all(G[5] == 0.0)
        np.testing.assert_array_equal(np.asarray(Hz(z)), np.hstack([np.eye(5), np.zeros((5, 1))]))  # Eq. (18)


def test_no_fault_H_is_identity(registry):
    np.testing.assert_array_equal(np.asarray(registry.function("nf_H")(np.zeros(5))), np.eye(5))


def test_second_fault_is_single_fault_with_known_input(registry, rng):
    """Sec. X: hypothesis (i known, j estimated) = filter j fed delta_hat_i instead of u_i."""
    for a in SURFACES:
        for b in SURFACES:
            if a == b:
                continue
            f2 = registry.function(f"{a}_{b}_f")
            fj = registry.function(f"{b}_f")
            z, u, V = point(rng, 6)
            dhat = rng.uniform(-0.3, 0.3)
            u_sub = u.copy()
            u_sub[SURFACES.index(a)] = dhat
            np.testing.assert_allclose(np.asarray(f2(z, u, V, dhat)), np.asarray(fj(z, u_sub, V)), rtol=1e-14)


def test_mmae_hypothesis_scales_one_column(registry, rng):
    fnf = registry.function("nf_f")
    for j, s in enumerate(SURFACES):
        f = registry.function(f"mmae_{s}_f")
        z, u, V = point(rng)
        np.testing.assert_allclose(np.asarray(f(z, u, V, 1.0)), np.asarray(fnf(z, u, V)), rtol=1e-14)
        u0 = u.copy()
        u0[j] = 0.4 * u[j]
        np.testing.assert_allclose(np.asarray(f(z, u, V, 0.4)), np.asarray(fnf(z, u0, V)), rtol=1e-14)


def test_hypothesis_validation():
    assert [h.name for h in emmae_hypotheses()] == ["nf", "da1", "da2", "de1", "de2", "dr"]
    assert single_fault("de1").source("de1") == "state"
    assert second_fault("da1", "de1").source("da1") == "known"
    assert loss_of_effectiveness("dr").source("dr") == "scaled"
    with pytest.raises(HypothesisError, match="unknown surface 'flap'; expected one of da1, da2"):
        Hypothesis("x", estimated=("flap",)).check(SURFACES)
    with pytest.raises(HypothesisError, match="unknown surface 'flap'"):  # augment checks against the model's surfaces
        augment(ReducedModel(load_aircraft()), Hypothesis("x", estimated=("flap",)))
    vt = load_aircraft("vtail_uav").surface_layout
    assert [h.name for h in emmae_hypotheses(vt)] == ["nf", "da1", "da2", "rv1", "rv2"]
    assert len(second_fault_hypotheses(vt)) == 4 * 3
    with pytest.raises(HypothesisError, match="appears twice"):
        Hypothesis("x", estimated=("da1",), known=("da1",))


def test_reduced_rotation_is_the_sixdof_rotation(registry, rng):
    """Both models share the moment code: pdot, qdot, rdot agree exactly."""
    f6, air = registry.function("sixdof_f"), registry.function("sixdof_airdata")
    fr = registry.function("nf_f")
    for _ in range(10):
        s = np.zeros(12)
        s[3:6] = [rng.uniform(15, 40), rng.normal(0, 2), rng.normal(0, 3)]
        s[6:9] = rng.normal(0, 0.3, 3)
        s[9:12] = rng.normal(0, 1, 3)
        u = rng.uniform(-0.3, 0.3, 5)
        V, alpha, beta = np.asarray(air(s, np.zeros(3))[0]).ravel()
        sd = np.asarray(f6(s, u, 30.0, np.zeros(3), np.zeros(3))).ravel()
        xd = np.asarray(fr(np.r_[s[9:12], alpha, beta], u, V)).ravel()
        np.testing.assert_allclose(xd[:3], sd[9:12], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(air(s, np.zeros(3))[1]).ravel(), sd[:3], rtol=1e-14)


def test_eq8_approximates_sixdof_at_trim(registry, aircraft):
    """Eq. (8) ignores thrust and uses small angles: its alphadot error at trim is small but not zero."""
    from emmae.models import trim_straight_level

    t = trim_straight_level(aircraft, 30.0)
    fr = registry.function("nf_f")
    xd = np.asarray(fr([0, 0, 0, t.alpha, 0], t.surfaces, 30.0)).ravel()
    assert abs(xd[3]) < 0.01  # [rad/s], 6-DOF value is exactly 0 at trim
    assert abs(xd[4]) < 1e-15
