"""The servo law: what a healthy surface does with its command over one step.

The FDI's servo model (``servo_model``,
:meth:`emmae.codegen.fdi_logic.StepBuilder.servo_deflections`) builds its
expressions from :func:`servo_step`.  The simulated servos have their own code
(:class:`emmae.sim.plant.Actuators` in numpy, and the compiled loop's C, checked
against it bit for bit); ``tests/test_actuators.py`` checks them against this law.
"""
from __future__ import annotations

import casadi as ca


def servo_step(x, u, dt, tau, rate, lower, upper):
    """A healthy servo's deflection after one step [rad], held over the step.

    The command is clipped to the position limits, the servo moves toward it by an
    exact first-order lag over the step, that move is limited by the rate, and the
    result by the position limits.

    Parameters
    ----------
    x : SX or float
        Deflection at the start of the step [rad].
    u : SX or float
        Command over the step [rad].
    dt : SX or float
        Step [s].
    tau : float
        First-order time constant [s] (the aircraft file's ``tau``), > 0.
    rate : float
        Rate limit [rad/s] (``rate_deg_s``), > 0.
    lower, upper : float
        Position limits [rad].

    Returns
    -------
    SX
        x + clip((clip(u) - x) (1 - exp(-dt / tau)), +-rate dt), clipped to [lower, upper].
    """
    u = ca.fmin(ca.fmax(u, lower), upper)
    step = ca.fmin(ca.fmax((u - x) * (1 - ca.exp(-dt / tau)), -rate * dt), rate * dt)
    return ca.fmin(ca.fmax(x + step, lower), upper)
