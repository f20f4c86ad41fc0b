import math

from scipy.optimize import brentq

from emmae.cli.main import main
from emmae.models import load_aircraft, trim_straight_level


def independent_trim(ac, V):
    """Force and moment balance in wind axes written out by hand (not the CasADi model)."""
    a = ac.aero
    qS = 0.5 * ac.rho * V**2 * ac.S

    def thrust(alpha):  # along the flight path: T cos(alpha) + X = 0
        return -qS * (a["CX1"] + a["CX2"] * alpha + a["CX3"] * alpha**2) / math.cos(alpha)

    def normal(alpha):  # normal to it: Z - T sin(alpha) + m g = 0
        return qS * (a["CZ1"] + a["CZ2"] * alpha) - thrust(alpha) * math.sin(alpha) + ac.m * ac.g

    alpha = brentq(normal, 0.0, 0.4, xtol=1e-15)
    elevator = -(a["CM_0"] + a["CM_alpha"] * alpha) / (ac.surfaces["de1"].CM + ac.surfaces["de2"].CM)
    return alpha, elevator, thrust(alpha)


def test_trim_matches_independent_balance():
    ac = load_aircraft()
    for V in (20.0, 30.0, 40.0):
        t = trim_straight_level(ac, V)
        alpha, elevator, thrust = independent_trim(ac, V)
        assert abs(t.alpha - alpha) < 1e-9
        assert abs(t.elevator - elevator) < 1e-9
        assert abs(t.thrust - thrust) < 1e-6


def test_default_trims_elevators_near_minus_two_degrees():
    ac = load_aircraft()
    t = trim_straight_level(ac, 30.0)
    assert abs(math.degrees(t.elevator) - (-2.0)) < 0.1
    # without CM_0 the swapped reading trims at +0.84 deg, as the parameter file says
    t0 = trim_straight_level(ac.with_aero(CM_0=0.0), 30.0)
    assert abs(math.degrees(t0.elevator) - 0.84) < 0.01


def test_trim_command_runs():
    assert main(["trim", "--speed", "25"]) == 0


def test_an_airspeed_no_trim_can_reach_is_a_typed_error():
    """1e300 m/s made the residuals overflow inside scipy's least_squares (a bare ValueError)."""
    import pytest

    from emmae.models.trim import TrimError

    ac = load_aircraft()
    for V, match in ((1e300, "no trim at V = 1e\\+300 m/s"), (float("nan"), "positive and finite")):
        with pytest.raises(TrimError, match=match):
            trim_straight_level(ac, V)
    with pytest.raises(TrimError, match="altitude must be finite"):
        trim_straight_level(ac, 30.0, altitude=float("nan"))
