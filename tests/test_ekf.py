"""The generated EKF cycle against an independent numpy EKF, for both covariance updates."""

import casadi as ca
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from emmae.codegen import COVARIANCE_UPDATES, Registry, ekf_step_expressions
from emmae.models import emmae_hypotheses
from emmae.models.units import DEG


def ekf_function(registry, hyp, form):
    am = registry.augmented(hyp)
    n, m = am.z.numel(), am.h.numel()
    z, P, y = ca.SX.sym("z", n), ca.SX.sym("P", n, n), ca.SX.sym("y", m)
    inputs = [ca.SX.sym(name, sym.numel()) for name, sym, _ in am.inputs]
    Ts, Q, Rv = ca.SX.sym("Ts"), ca.SX.sym("Q", n, n), ca.SX.sym("Rv", m, m)
    outs = ekf_step_expressions(am, z, P, y, inputs, Ts, Q, Rv, form)
    return ca.Function(f"ekf_{form}", [z, P, y] + inputs + [Ts, Q, Rv], list(outs))


def numpy_ekf(registry, hyp, z, P, y, u, V, Ts, Q, Rv):
    """Predict with Phi = I + F Ts, then the textbook Joseph-form update (numpy.linalg)."""
    f = registry.function(f"{hyp.name}_f")
    F = registry.function(f"{hyp.name}_F")
    n = z.size
    Phi = np.eye(n) + np.asarray(F(z, u, V)) * Ts
    zp = z + Ts * np.asarray(f(z, u, V)).ravel()
    Pp = Phi @ P @ Phi.T + Q
    H = np.hstack([np.eye(5), np.zeros((5, n - 5))])
    r = y - H @ zp
    S = H @ Pp @ H.T + Rv
    K = Pp @ H.T @ np.linalg.inv(S)
    IKH = np.eye(n) - K @ H
    return zp + K @ r, IKH @ Pp @ IKH.T + K @ Rv @ K.T, zp, r, S, multivariate_normal(np.zeros(5), S).logpdf(r)


def awkward_points(rng, n, count):
    """Random states far from trim: high alpha and beta, fast rates, low and high airspeed."""
    for _ in range(count):
        x = np.r_[rng.uniform(-2, 2, 3), rng.uniform(-5, 18) * DEG, rng.uniform(-12, 12) * DEG]
        z = np.r_[x, rng.uniform(-20, 20, n - 5) * DEG]
        A = rng.normal(size=(n, n)) * rng.uniform(0.01, 0.3)
        P = A @ A.T + 1e-4 * np.eye(n)
        y = x + rng.normal(size=5) * 0.05
        u = rng.uniform(-15, 15, 5) * DEG
        V = rng.uniform(12, 45)
        Q = np.diag(rng.uniform(1e-6, 1e-3, n))
        Rv = np.diag(rng.uniform(0.001, 0.1, 5))
        yield z, P, y, u, V, rng.choice([0.005, 0.01, 0.02]), Q, Rv


@pytest.mark.parametrize("form", COVARIANCE_UPDATES)
@pytest.mark.parametrize("hyp", emmae_hypotheses()[:3], ids=lambda h: h.name)
def test_generated_ekf_equals_a_numpy_ekf(registry, hyp, form, rng):
    fun = ekf_function(registry, hyp, form)
    n = registry.augmented(hyp).z.numel()
    for z, P, y, u, V, Ts, Q, Rv in awkward_points(rng, n, 20):
        got = [np.asarray(v) for v in fun(z, P, y, u, V, Ts, Q, Rv)]
        ref = numpy_ekf(registry, hyp, z, P, y, u, V, Ts, Q, Rv)
        for name, g, e in zip(["z_post", "P_post", "z_pred", "r", "S"], got, ref):
            np.testing.assert_allclose(g.reshape(np.shape(e)), e, rtol=1e-9, atol=1e-12, err_msg=name)
        assert got[5].item() == pytest.approx(ref[5], rel=1e-10)
        P_post = got[1]
        assert np.array_equal(P_post, P_post.T)
        assert np.linalg.eigvalsh(P_post).min() > 0


def test_unknown_covariance_update_is_rejected(aircraft, registry):
    with pytest.raises(ValueError, match="covariance_update must be one of"):
        Registry(aircraft, covariance_update="square-root")
    with pytest.raises(ValueError, match="covariance_update must be one of"):
        ekf_function(registry, emmae_hypotheses()[1], "kalman")


def test_joseph_bank_is_a_registry_option(aircraft, registry, rng):
    """The whole bank generated with the Joseph form agrees with the default to rounding."""
    a = registry.function("emmae_bank")
    b = Registry(aircraft, covariance_update="joseph")._bank_entry("emmae").function
    sizes = registry.bank_sizes("emmae")
    Z = np.concatenate([np.r_[0.1, -0.05, 0.02, 6 * DEG, 1 * DEG, [2 * DEG] * (n - 5)] for n in sizes])
    P = np.concatenate([np.diag([0.01] * 5 + [0.008] * (n - 5)).ravel() for n in sizes])
    args = [Z, P, np.full(6, 1 / 6), np.r_[0.12, -0.04, 0.03, 6.2 * DEG, 0.8 * DEG],
            rng.uniform(-3, 3, (5, 6)) * DEG, 28.0, 0.01, np.full(5, 2e-5), 1e-6, [0.1, 0.1, 0.1, 0.02, 0.02], 1e-3]
    for x, y in zip(a(*args), b(*args)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-10, atol=1e-14)
