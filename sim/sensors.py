"""Sensors: the FDI's noisy rate, air-data (or accelerometer) sensors (Sec. VI.A) and a navigation solution."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emmae.codegen.fdi_settings import SENSOR_SIGMA_ACCEL
from emmae.models import MEASUREMENT, SIXDOF_STATE, Layout
from emmae.models.units import DEG

_EULER = SIXDOF_STATE.range("phi", "psi")
_POSITION = SIXDOF_STATE.range("pn", "pd")


@dataclass(frozen=True)
class SensorSettings:
    """Zero-mean Gaussian noise (Sec. VI.A) and optional constant biases.

    sigma_rates [rad/s] (5 deg/s), sigma_angles [rad] (alpha, beta: 2 deg),
    sigma_accel [m/s^2] (the vane-less set's a_y, a_z: 0.3 m/s^2, vibration-dominated MEMS
    accelerometers), sigma_V [m/s] (1 m/s); bias_y (5,) [the measurement's units] and bias_V [m/s].
    The navigation solution used by the outer autopilot loops (attitude,
    position, climb rate) is not part of the paper; it is the truth plus small
    noise: sigma_attitude [rad], sigma_position [m], sigma_climb [m/s].
    """

    sigma_rates: float = 5 * DEG
    sigma_angles: float = 2 * DEG
    sigma_V: float = 1.0
    sigma_accel: float = SENSOR_SIGMA_ACCEL
    bias_y: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    bias_V: float = 0.0
    sigma_attitude: float = 0.2 * DEG
    sigma_position: float = 0.5
    sigma_climb: float = 0.1


class Sensors:
    """Seeded sensor models; ``measure`` returns (y, V_measured), ``navigate`` the navigation solution."""

    def __init__(self, settings: SensorSettings | None = None, seed_sequence: np.random.SeedSequence | None = None,
                 measurement: Layout = MEASUREMENT):
        self.settings = settings or SensorSettings()
        self.measurement = measurement
        ss = seed_sequence or np.random.SeedSequence(0)
        a, b = ss.spawn(2)
        self._rng = np.random.default_rng(a)
        self._nav = np.random.default_rng(b)
        s = self.settings
        sigma = {"rad/s": s.sigma_rates, "rad": s.sigma_angles, "m/s^2": s.sigma_accel}
        self.sigma_y = np.array([sigma[u] for u in measurement.units])
        self.bias_y = np.asarray(s.bias_y, dtype=float)

    def measure(self, x_true, V_true: float):
        """(y, V_measured) from the true measured signals ``x_true`` (the measurement set's) and airspeed."""
        m = len(self.measurement)
        noise = self._rng.standard_normal(m + 1)  # the measurement, then the airspeed
        y = x_true + self.bias_y + self.sigma_y * noise[:m]
        return y, V_true + self.settings.bias_V + self.settings.sigma_V * noise[m]

    def navigate(self, state, climb_rate: float):
        """(phi, theta, psi, north, east, altitude, climb rate) with navigation noise."""
        s = self.settings
        n = self._nav.standard_normal(7)  # phi, theta, psi, north, east, altitude, climb rate
        phi, theta, psi = state[_EULER]
        north, east, down = state[_POSITION]
        return (phi + s.sigma_attitude * n[0], theta + s.sigma_attitude * n[1], psi + s.sigma_attitude * n[2],
                north + s.sigma_position * n[3], east + s.sigma_position * n[4],
                -down + s.sigma_position * n[5], climb_rate + s.sigma_climb * n[6])
