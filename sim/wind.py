"""Dryden turbulence (MIL-F-8785C low-altitude model) as filtered white noise, plus steady wind.

Transfer functions from white noise of unit one-sided spectral density
(variance sigma^2 = integral over omega in [0, inf) of |H(j omega)|^2)::

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2
    H_w(s) = sigma_w sqrt(L_w / (pi V)) (1 + sqrt(3) (L_w / V) s) / (1 + (L_w / V) s)^2

Low altitude (h < 1000 ft): L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (feet),
sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4, with the
wind speed at 20 ft W20 = 15, 30, 45 knots for light, moderate and severe turbulence.
Each filter is discretized exactly (zero-order hold of the state, exact noise
covariance by Van Loan's method) at the simulation period, for the nominal
airspeed of the scenario.  u and v are along and across the aircraft's
heading, w is down; rotational gusts are not modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

FT = 0.3048
KNOT = 0.514444
W20 = {"none": 0.0, "light": 15 * KNOT, "moderate": 30 * KNOT, "severe": 45 * KNOT}


def dryden_parameters(altitude: float, intensity: str | float):
    """(sigma_u, sigma_v, sigma_w) [m/s] and (L_u, L_v, L_w) [m] of the low-altitude model."""
    w20 = W20[intensity] if isinstance(intensity, str) else float(intensity)
    h = max(altitude / FT, 10.0)  # the model is not defined at the ground
    h = min(h, 1000.0)
    sw = 0.1 * w20
    k = 0.177 + 0.000823 * h
    su = sw / k**0.4
    Lw, Lu = h * FT, h / k**1.2 * FT
    return (su, su, sw), (Lu, Lu, Lw)


def shaping_filters(V: float, sigmas, lengths):
    """Continuous state-space (A, B, C) of H_u, H_v, H_w (block diagonal, 5 states)."""
    su, sv, sw = sigmas
    Lu, Lv, Lw = lengths
    blocks = []
    # H_u: first order
    a = V / Lu
    blocks.append((np.array([[-a]]), np.array([[1.0]]), np.array([[su * math.sqrt(2 * Lu / (math.pi * V)) * a]])))
    for s_, L in ((sv, Lv), (sw, Lw)):
        T = L / V
        K = s_ * math.sqrt(L / (math.pi * V))
        # K (1 + sqrt3 T s) / (1 + T s)^2 in controllable canonical form
        A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
        B = np.array([[0.0], [1.0]])
        C = np.array([[K / T**2, K * math.sqrt(3) / T]])
        blocks.append((A, B, C))
    n = sum(b[0].shape[0] for b in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    C = np.zeros((3, n))
    o = 0
    for i, (a_, b_, c_) in enumerate(blocks):
        m = a_.shape[0]
        A[o:o + m, o:o + m] = a_
        B[o:o + m, i:i + 1] = b_
        C[i:i + 1, o:o + m] = c_
        o += m
    return A, B, C


def discretize(A, B, Ts: float, intensity: float = math.pi):
    """Exact discretization: x+ = Ad x + w, w ~ N(0, Qd), for white noise of two-sided density ``intensity``.

    Unit one-sided density in omega equals two-sided density pi (see the module docstring).
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = B @ B.T * intensity
    M[n:, n:] = A.T
    E = expm(M * Ts)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


@dataclass
class WindModel:
    """Steady wind plus Dryden turbulence, deterministic for a seed.

    Parameters
    ----------
    intensity : "none", "light", "moderate", "severe" or W20 [m/s]
    altitude : [m] for the turbulence scales
    V : nominal airspeed [m/s] of the shaping filters
    steady_ned : steady wind [m/s] in NED
    Ts : period [s]
    seed : int
    """

    intensity: str | float = "none"
    altitude: float = 100.0
    V: float = 30.0
    steady_ned: tuple = (0.0, 0.0, 0.0)
    Ts: float = 0.01
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.intensity, str) and self.intensity not in W20:
            raise ValueError(f"turbulence intensity must be one of {', '.join(W20)}, got {self.intensity!r}")
        self.sigmas, self.lengths = dryden_parameters(self.altitude, self.intensity)
        A, B, self.C = shaping_filters(self.V, self.sigmas, self.lengths)
        self.Ad, Qd = discretize(A, B, self.Ts)
        self._L = np.linalg.cholesky(Qd + 1e-18 * np.eye(Qd.shape[0]))
        self._rng = np.random.default_rng(self.seed)
        self._x = np.zeros(A.shape[0])
        self.enabled = max(self.sigmas) > 0
        if self.enabled:  # start in the stationary distribution
            P = np.zeros_like(Qd)
            for _ in range(20000):
                P_next = self.Ad @ P @ self.Ad.T + Qd
                if np.max(np.abs(P_next - P)) < 1e-14:
                    break
                P = P_next
            self._x = np.linalg.cholesky(P + 1e-15 * np.eye(len(P))) @ self._rng.standard_normal(len(P))
        self.steady = np.asarray(self.steady_ned, dtype=float)

    def gust_body(self) -> np.ndarray:
        """Current turbulence (u along heading, v across, w down) [m/s]."""
        return self.C @ self._x if self.enabled else np.zeros(3)

    def advance(self) -> None:
        if self.enabled:
            self._x = self.Ad @ self._x + self._L @ self._rng.standard_normal(len(self._x))

    def ned(self, psi: float) -> np.ndarray:
        """Wind in NED [m/s] for an aircraft heading ``psi`` [rad]."""
        if not self.enabled:
            return self.steady.copy()
        g = self.gust_body()
        c, s = math.cos(psi), math.sin(psi)
        return self.steady + np.array([c * g[0] - s * g[1], s * g[0] + c * g[1], g[2]])
