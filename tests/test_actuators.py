"""The FDI's servo law (emmae.models.actuators) against the simulated servos."""
import casadi as ca
import numpy as np

from emmae.models import load_aircraft
from emmae.models.actuators import servo_step
from emmae.sim.plant import Actuators


def _law(ac):
    x, u, dt = ca.SX.sym("x", 5), ca.SX.sym("u", 5), ca.SX.sym("dt")
    out = [servo_step(x[i], u[i], dt, ac.surface_tau[i], ac.surface_rate[i], ac.surface_min[i], ac.surface_max[i])
           for i in range(5)]
    return ca.Function("servo", [x, u, dt], [ca.vertcat(*out)])


def test_the_simulated_servos_move_by_the_servo_law():
    """Healthy servos from random positions and commands, small moves (the lag), jumps beyond the
    rate limit and commands beyond the position limits, at two step lengths: the plant's numpy
    servos and the CasADi law agree to rounding, and each regime occurs."""
    ac = load_aircraft()
    law, rng = _law(ac), np.random.default_rng(4)
    lo, hi, rate = ac.surface_min, ac.surface_max, ac.surface_rate
    seen = {"lag": 0, "rate": 0, "clip": 0}
    for dt in (0.01, 0.004):
        act = Actuators(ac)
        for _ in range(200):
            x = rng.uniform(lo, hi)
            u = x + rng.choice([0.02, 0.5, 1.5]) * rng.uniform(-1, 1, 5)
            act.reset(x)
            act.step(u, 0.0, dt, 0.0)
            want = np.asarray(law(x, u, dt)).ravel()
            np.testing.assert_allclose(act.position, want, rtol=0, atol=1e-15)
            move = np.abs(want - x)
            uc = np.clip(u, lo, hi)
            seen["rate"] += int(np.sum(np.isclose(move, rate * dt)))
            seen["clip"] += int(np.sum((u < lo) | (u > hi)))
            seen["lag"] += int(np.sum(np.isclose(move, np.abs(uc - x) * (1 - np.exp(-dt / ac.surface_tau)))))
    assert min(seen.values()) > 50, seen


def test_the_servo_law_is_the_exact_first_order_lag_below_the_rate_limit():
    ac = load_aircraft()
    law = _law(ac)
    x, u, dt = np.zeros(5), np.full(5, 0.01), 0.01
    np.testing.assert_allclose(np.asarray(law(x, u, dt)).ravel(), 0.01 * (1 - np.exp(-dt / ac.surface_tau)), rtol=1e-15)
