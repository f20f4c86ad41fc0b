"""Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797, low altitude) at the instantaneous airspeed and altitude.

Spectra
-------
One-sided power spectral densities in the circular frequency omega [rad/s]
(variance = integral over omega in [0, inf)), for an aircraft of span b
flying at the true airspeed V through a frozen field (the Dryden form of
the atmospheric disturbance models of MIL-F-8785C and MIL-HDBK-1797)::

    Phi_u = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2)
    Phi_v = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v omega / V)^2) / (1 + (L_v omega / V)^2)^2
    Phi_w = sigma_w^2 (L_w / (pi V)) (1 + 3 (L_w omega / V)^2) / (1 + (L_w omega / V)^2)^2
    Phi_p = sigma_w^2 (0.8 / V) (pi / (4 b))^(1/3) / (L_w^(2/3) (1 + (4 b omega / (pi V))^2))
    Phi_q = (omega / V)^2 / (1 + (4 b omega / (pi V))^2) Phi_w
    Phi_r = (omega / V)^2 / (1 + (3 b omega / (pi V))^2) Phi_v

that is, from white noise of unit one-sided density, H_u, H_v, H_w of the
standard (H_v = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v / V) s) /
(1 + (L_v / V) s)^2), p_g from its own noise, q_g = -/+ (s / V) / (1 + (4 b
/ (pi V)) s) w_g and r_g = +/- (s / V) / (1 + (3 b / (pi V)) s) v_g.
MIL-HDBK-1797 writes the handbook's Dryden forms with 2 L_v = L_u and
2 L_w = h, which is the same model.  Low altitude (h < 1000 ft): L_w = h,
L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (feet), sigma_w = 0.1 W20,
sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4, with the wind
speed at 20 ft W20 = 15, 30, 45 knots for light, moderate and severe
turbulence.  The altitude is held within 10-1000 ft (3.05-305 m), where the
low-altitude model is defined; the airspeed of the filters is at least
1 m/s.

Sign of the rotational gusts
----------------------------
p_g, q_g, r_g are the angular velocity of the air: the aerodynamic rate
damping sees the air-relative rates p - p_g, q - q_g, r - r_g, as the air
data see the air-relative velocity v - v_gust.  Writing the airframe's
points at x forward and y right of the centre of gravity, the air-relative
normal velocity at (x, 0) is (w - w_g) - x (q + dw_g/dx) and at (0, y)
(w - w_g) + y (p - dw_g/dy), the lateral one at (x, 0) (v - v_g) +
x (r - dv_g/dx); hence p_g = dw_g/dy, q_g = -dw_g/dx, r_g = dv_g/dx, and
with Taylor's frozen field (d/dt = V d/dx at the centre of gravity)
q_g = -(dw_g/dt) / V, r_g = +(dv_g/dt) / V: the lower signs of the +- and
-+ above.  The references print both signs because they differ in how the
gust gradients are named (q_g = +dw_g/dx, r_g = -dv_g/dx is the other
reading, the opposite rotation, which would enter as q + q_g, r + r_g);
the spectra are the same, only the correlation of q_g with w_g and of r_g
with v_g changes sign, and that is what ``tests/test_wind.py`` checks.

Realization and discretization
------------------------------
The filters act on dimensionless states of unit scale: x_u and x_p are
first-order Gauss-Markov processes of unit variance (time constants L_u / V
and 4 b / (pi V)); v and w are each two identical first-order lags in
cascade (x1, x2; time constant L / V), whose output y = sqrt(3) x1 +
(1 - sqrt(3)) x2 has the transfer sqrt(2 L / V) (1 + sqrt(3) (L / V) s) /
(1 + (L / V) s)^2 and variance 2; a further lag zeta of y (time constant
4 b / (pi V) for w, 3 b / (pi V) for v) gives the rotational gusts, since
(s / V) / (1 + T s) = (1 / (V T)) (1 - 1 / (1 + T s)) and V T = 4 b / pi is
constant.  The gusts are::

    u_g = sigma_u x_u                      p_g = sigma_p x_p
    v_g = sigma_v y_v / sqrt(2)            r_g = +(pi / (3 b)) sigma_v (y_v - zeta_r) / sqrt(2)
    w_g = sigma_w y_w / sqrt(2)            q_g = -(pi / (4 b)) sigma_w (y_w - zeta_q) / sqrt(2)

with sigma_p^2 = 0.1 pi^2 sigma_w^2 (pi / (4 b))^(1/3) / (b L_w^(2/3)).  So
the airspeed sets only the filters' time constants (the variances of
Dryden's gusts do not depend on it) and the altitude the scale lengths and
intensities.  Each step is discretized over the simulation period with the
airspeed and altitude of its start held: exactly, in closed form (the
matrix exponential of each filter block, lower triangular with the poles
V / L (double) and pi V / (4 b) or pi V / (3 b); the noise covariance
Q_d = P - A_d P A_d' from the block's stationary covariance P, also closed
form), then one standard normal draw per state through the Cholesky
factor of Q_d.  Against the matrix exponential (scipy) and Van Loan's
integral for Q_d, over 10-60 m/s and 3-305 m: A_d agrees to 1e-16 and Q_d
to 1e-14 at Ts = 0.01 s (relative, Frobenius norm; ``tests/test_wind.py``
asserts 1e-12).  Q_d = P - A_d P A_d' cancels digits when the period is
short against the filters' time constants: at Ts = 0.002 s and 10 m/s it
is good to 1e-10 (asserted 1e-9), the innovation variance of zeta to 1e-4
of itself, 1e-12 of zeta's variance.  The only approximation is holding
V and h over a period.  The step is generated code (compiled once and
cached like the plant's), about 1 us a call; the whole wind update of a
closed-loop step costs about 3 us in Python.

Frames
------
u_g is along the aircraft's heading in the horizontal plane, v_g across it
(right), w_g down; p_g, q_g, r_g are about the same axes.  Both vectors are
given to the plant in NED (rotated by the heading), which takes them to
body axes with its attitude.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from emmae.codegen import FastFunction, compile_functions
from emmae.models import DRYDEN_SPAN_FACTORS

from .errors import SimulationError

FT = 0.3048
KNOT = 0.514444
W20 = {"none": 0.0, "light": 15 * KNOT, "moderate": 30 * KNOT, "severe": 45 * KNOT}
#: The low-altitude model's altitude range [ft], and the least airspeed [m/s] of the filters.
H_MIN_FT, H_MAX_FT, V_MIN = 10.0, 1000.0, 1.0
SQ3 = math.sqrt(3.0)
#: Gust components, in the order of :meth:`WindModel.gusts`.
GUSTS = ("u", "v", "w", "p", "q", "r")
#: Filter states: x_u, (x1, x2, zeta_r) of v, (x1, x2, zeta_q) of w, x_p.
N_STATES, N_NOISE = 8, 4


def w20_of(intensity: str | float) -> float:
    """W20 [m/s] of an intensity name ("none", "light", "moderate", "severe") or of W20 itself [m/s]."""
    if isinstance(intensity, str):
        if intensity not in W20:
            raise SimulationError(f"turbulence intensity must be one of {', '.join(W20)} or W20 [m/s], "
                                  f"got {intensity!r}")
        return W20[intensity]
    if isinstance(intensity, bool) or not isinstance(intensity, (int, float)) or not (
            math.isfinite(intensity) and intensity >= 0):
        raise SimulationError(f"turbulence W20 must be a finite number >= 0 [m/s], got {intensity!r}")
    return float(intensity)


def dryden_parameters(altitude: float, intensity: str | float):
    """(sigma_u, sigma_v, sigma_w) [m/s] and (L_u, L_v, L_w) [m] of the low-altitude model at ``altitude`` [m]."""
    w20 = w20_of(intensity)
    h = min(max(altitude / FT, H_MIN_FT), H_MAX_FT)
    sw = 0.1 * w20
    k = 0.177 + 0.000823 * h
    su = sw / k**0.4
    Lw, Lu = h * FT, h / k**1.2 * FT
    return (su, su, sw), (Lu, Lu, Lw)


def dryden_spectra(omega, V: float, altitude: float, intensity: str | float, span: float) -> np.ndarray:
    """One-sided PSDs Phi(omega) of u_g, v_g, w_g [(m/s)^2 / (rad/s)] and p_g, q_g, r_g [(rad/s)^2 / (rad/s)].

    Parameters
    ----------
    omega : array of circular frequencies [rad/s]
    V : true airspeed [m/s]
    altitude : [m]
    intensity : "none", "light", "moderate", "severe" or W20 [m/s]
    span : wing span b [m]

    Returns
    -------
    array, shape (6, len(omega)), in the order of :data:`GUSTS` (the formulas of the module docstring).
    """
    om = np.asarray(omega, dtype=float)
    (su, sv, sw), (Lu, Lv, Lw) = dryden_parameters(altitude, intensity)
    b = span
    xu, xv, xw = (Lu * om / V) ** 2, (Lv * om / V) ** 2, (Lw * om / V) ** 2
    pu = su**2 * 2 * Lu / (math.pi * V) / (1 + xu)
    pv = sv**2 * Lv / (math.pi * V) * (1 + 3 * xv) / (1 + xv) ** 2
    pw = sw**2 * Lw / (math.pi * V) * (1 + 3 * xw) / (1 + xw) ** 2
    kp, kq, kr = DRYDEN_SPAN_FACTORS
    pp = sw**2 * 0.8 / V * (math.pi / (kp * b)) ** (1 / 3) / Lw ** (2 / 3) / (1 + (kp * b * om / (math.pi * V)) ** 2)
    pq = (om / V) ** 2 / (1 + (kq * b * om / (math.pi * V)) ** 2) * pw
    pr = (om / V) ** 2 / (1 + (kr * b * om / (math.pi * V)) ** 2) * pv
    return np.array([pu, pv, pw, pp, pq, pr])


def shaping_filters(V: float, altitude: float, intensity: str | float, span: float):
    """Continuous (A, B, C) of the realization of the module docstring: x' = A x + B e, gusts = C x.

    e is white noise of two-sided density 1 (4 channels: u, v, w, p); 8 states
    in the order x_u, v (x1, x2, zeta_r), w (x1, x2, zeta_q), x_p; outputs in
    the order of :data:`GUSTS`.  For the tests and as the reference of the
    closed-form discretization.
    """
    (su, sv, sw), (Lu, Lv, Lw) = dryden_parameters(altitude, intensity)
    b = span
    A = np.zeros((N_STATES, N_STATES))
    B = np.zeros((N_STATES, N_NOISE))
    C = np.zeros((len(GUSTS), N_STATES))
    kp, kq, kr = DRYDEN_SPAN_FACTORS
    a_u, c_p = V / Lu, math.pi * V / (kp * b)
    A[0, 0], B[0, 0] = -a_u, math.sqrt(2 * a_u)
    A[7, 7], B[7, 3] = -c_p, math.sqrt(2 * c_p)
    for o, L, c, noise in ((1, Lv, math.pi * V / (kr * b), 1), (4, Lw, math.pi * V / (kq * b), 2)):
        a = V / L
        A[o:o + 3, o:o + 3] = [[-a, 0, 0], [a, -a, 0], [c * SQ3, c * (1 - SQ3), -c]]
        B[o, noise] = math.sqrt(2 * a)
    y = np.array([SQ3, 1 - SQ3])
    C[0, 0] = su
    C[1, 1:3] = sv / math.sqrt(2) * y
    C[2, 4:6] = sw / math.sqrt(2) * y
    C[3, 7] = sw * math.pi * math.sqrt(0.1 / b) * (math.pi / (kp * b)) ** (1 / 6) / Lw ** (1 / 3)
    C[4, 4:7] = -math.pi / (kq * b) * sw / math.sqrt(2) * np.r_[y, -1.0]
    C[5, 1:4] = math.pi / (kr * b) * sv / math.sqrt(2) * np.r_[y, -1.0]
    return A, B, C


# ------------------------------------------------------------------ generated step
def _series_or(x, direct, coefficients, small=0.05):
    """``direct`` for |x| >= small, else the power series sum_n coefficients[n] x^n (no cancellation)."""
    s = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        s = s * x + c
    return ca.if_else(ca.fabs(x) < small, s, direct)


def _e1(x):
    """(1 - exp(-x)) / x: the integral of exp(-x v) over v in [0, 1]."""
    return _series_or(x, -ca.expm1(-x) / x, [(-1) ** n / math.factorial(n + 1) for n in range(9)])


def _f1(x):
    """(x - 1 + exp(-x)) / x^2: the integral of (1 - v) exp(-x v) over v in [0, 1]."""
    return _series_or(x, (x + ca.expm1(-x)) / x**2,
                      [(-1) ** n / (math.factorial(n) * (n + 1) * (n + 2)) for n in range(9)])


def _gauss_markov(x, n, rate, Ts):
    """Exact step of a unit-variance first-order Gauss-Markov state over Ts."""
    return ca.exp(-rate * Ts) * x + ca.sqrt(-ca.expm1(-2 * rate * Ts)) * n


def _block_step(x, n, a, c, Ts):
    """Exact step of (x1, x2, zeta) over Ts: A_d x + chol(Q_d) n, in closed form.

    x1' = -a x1 + sqrt(2 a) e, x2' = a (x1 - x2), zeta' = c (sqrt(3) x1 + (1 - sqrt(3)) x2 - zeta).
    """
    fa, fc, tau = ca.exp(-a * Ts), ca.exp(-c * Ts), a * Ts
    z = (c - a) * Ts
    i0 = Ts * fa * _e1(z)            # integral_0^Ts exp(-c (Ts - s) - a s) ds
    i1 = Ts**2 * fa * _f1(z)         # integral_0^Ts s exp(-c (Ts - s) - a s) ds
    Ad = ca.SX.zeros(3, 3)
    Ad[0, 0] = fa
    Ad[1, 0], Ad[1, 1] = tau * fa, fa
    Ad[2, 0] = c * (SQ3 * i0 + (1 - SQ3) * a * i1)
    Ad[2, 1] = c * (1 - SQ3) * i0
    Ad[2, 2] = fc
    rho = c / (a + c)
    p31 = rho * (1 + SQ3) / 2
    p32 = (1 - rho) * p31 + rho / 2
    p33 = SQ3 * p31 + (1 - SQ3) * p32
    P = ca.blockcat([[1.0, 0.5, p31], [0.5, 0.5, p32], [p31, p32, p33]])
    Q = P - Ad @ P @ Ad.T
    q11 = ca.fmax(Q[0, 0], 0)
    l11 = ca.sqrt(q11)
    inv11 = ca.if_else(l11 > 0, 1 / l11, 0)
    l21, l31 = Q[1, 0] * inv11, Q[2, 0] * inv11
    l22 = ca.sqrt(ca.fmax(Q[1, 1] - l21**2, 0))
    inv22 = ca.if_else(l22 > 0, 1 / l22, 0)
    l32 = (Q[2, 1] - l31 * l21) * inv22
    l33 = ca.sqrt(ca.fmax(Q[2, 2] - l31**2 - l32**2, 0))
    noise = ca.vertcat(l11 * n[0], l21 * n[0] + l22 * n[1], l31 * n[0] + l32 * n[1] + l33 * n[2])
    return Ad @ x + noise


def _sigmas(h, w20, b):
    """sigma_u (= sigma_v), sigma_w [m/s], sigma_p [rad/s] of the low-altitude model (symbolic)."""
    hf = ca.fmin(ca.fmax(h / FT, H_MIN_FT), H_MAX_FT)
    sw = 0.1 * w20
    su = sw / (0.177 + 0.000823 * hf) ** 0.4
    sp = sw * math.pi * ca.sqrt(0.1 / b) * (math.pi / (DRYDEN_SPAN_FACTORS[0] * b)) ** (1 / 6) / (hf * FT) ** (1 / 3)
    return su, sw, sp, hf


@lru_cache(maxsize=None)
def dryden_functions() -> dict:
    """The generated ``dryden_step`` and ``dryden_gusts`` (compiled and cached; CasADi's VM without a compiler).

    ``dryden_step(x[8], n[8], V, h, b, Ts) -> x_next``: one exact step of the
    filters with their coefficients at airspeed V [m/s] and altitude h [m]
    (n: independent standard normal draws, one per state).
    ``dryden_gusts(x[8], h, W20, b, psi) -> (gusts[6], wind_ned[3], rates_ned[3])``:
    u_g, v_g, w_g [m/s], p_g, q_g, r_g [rad/s] in the heading frame, and the
    linear and rotational gusts in NED for the heading psi [rad].
    """
    x, n = ca.SX.sym("x", N_STATES), ca.SX.sym("n", N_STATES)
    V, h, b, Ts, w20, psi = (ca.SX.sym(s) for s in ("V", "h", "b", "Ts", "W20", "psi"))
    Vf = ca.fmax(V, V_MIN)
    hf = ca.fmin(ca.fmax(h / FT, H_MIN_FT), H_MAX_FT)
    Lw = hf * FT
    Lu = hf / (0.177 + 0.000823 * hf) ** 1.2 * FT
    kp, kq, kr = DRYDEN_SPAN_FACTORS
    x_next = ca.vertcat(
        _gauss_markov(x[0], n[0], Vf / Lu, Ts),
        _block_step(x[1:4], n[1:4], Vf / Lu, math.pi * Vf / (kr * b), Ts),
        _block_step(x[4:7], n[4:7], Vf / Lw, math.pi * Vf / (kq * b), Ts),
        _gauss_markov(x[7], n[7], math.pi * Vf / (kp * b), Ts),
    )
    step = ca.Function("emmae_dryden_step", [x, n, V, h, b, Ts], [x_next],
                       ["x", "n", "V", "h", "b", "Ts"], ["x_next"])
    su, sw, sp, _ = _sigmas(h, w20, b)
    r2 = 1 / math.sqrt(2)
    yv = SQ3 * x[1] + (1 - SQ3) * x[2]
    yw = SQ3 * x[4] + (1 - SQ3) * x[5]
    g = ca.vertcat(su * x[0], su * r2 * yv, sw * r2 * yw, sp * x[7],
                   -math.pi / (kq * b) * sw * r2 * (yw - x[6]), math.pi / (kr * b) * su * r2 * (yv - x[3]))
    cp, sn = ca.cos(psi), ca.sin(psi)
    def ned(v):
        return ca.vertcat(cp * v[0] - sn * v[1], sn * v[0] + cp * v[1], v[2])
    gusts = ca.Function("emmae_dryden_gusts", [x, h, w20, b, psi], [g, ned(g[:3]), ned(g[3:])],
                        ["x", "h", "W20", "b", "psi"], ["gusts", "wind_ned", "rates_ned"])
    return compile_functions("emmae_dryden", [step, gusts])


def stationary_covariance(altitude: float, span: float) -> np.ndarray:
    """Stationary covariance of the 8 dimensionless filter states (it does not depend on the airspeed)."""
    A, B, _ = shaping_filters(1.0, altitude, "light", span)
    P = solve_continuous_lyapunov(A, -B @ B.T)
    return 0.5 * (P + P.T)


@dataclass
class WindModel:
    """Steady wind plus Dryden turbulence with linear and rotational gusts, deterministic for a seed.

    Each sample: :meth:`ned` and :meth:`rates_ned` give the gusts of the
    current filter state at the aircraft's altitude, then :meth:`advance`
    steps the filters with the airspeed and altitude of that sample.

    Parameters
    ----------
    intensity : "none", "light", "moderate", "severe" or W20 [m/s]
    altitude : initial altitude [m] (its stationary distribution starts the filters)
    V : initial airspeed [m/s] (the filters follow the airspeed given to :meth:`advance`)
    steady_ned : steady wind [m/s] in NED
    Ts : period [s]
    seed : int
    span : wing span b [m] of the rotational gusts
    rotational : bool
        False: p_g = q_g = r_g = 0 (the linear gusts are the same numbers).
    """

    intensity: str | float = "none"
    altitude: float = 100.0
    V: float = 30.0
    steady_ned: tuple = (0.0, 0.0, 0.0)
    Ts: float = 0.01
    seed: int = 0
    span: float = 3.1
    rotational: bool = True

    def __post_init__(self):
        self.w20 = w20_of(self.intensity)
        if not (isinstance(self.span, (int, float)) and self.span > 0 and math.isfinite(self.span)):
            raise SimulationError(f"wing span must be positive [m], got {self.span!r}")
        self.sigmas, self.lengths = dryden_parameters(self.altitude, self.intensity)
        self.steady = np.array(self.steady_ned, dtype=float)
        self.steady.setflags(write=False)  # handed out as it is when there is no turbulence
        self.enabled = self.w20 > 0
        self._zero = np.zeros(3)
        self._zero.setflags(write=False)
        self._h = float(self.altitude)
        if not self.enabled:
            return
        self._rng = np.random.default_rng(self.seed)
        fs = dryden_functions()
        self._step = FastFunction(fs["emmae_dryden_step"])
        self._x, self._n = self._step.args[0], self._step.args[1]
        self._step.args[4][0], self._step.args[5][0] = self.span, self.Ts
        self._out = FastFunction(fs["emmae_dryden_gusts"], bind={"x": self._x})
        self._out.args[2][0], self._out.args[3][0] = self.w20, self.span
        P = stationary_covariance(self.altitude, self.span)
        self._x[:] = np.linalg.cholesky(P + 1e-15 * np.eye(N_STATES)) @ self._rng.standard_normal(N_STATES)
        self._at = None  # (psi, h) of the outputs in self._out, None when the state moved since

    def _outputs(self, psi: float | None, altitude: float | None):
        h = self._h if altitude is None else float(altitude)
        if psi is None:
            psi = 0.0 if self._at is None else self._at[0]
        if self._at != (psi, h):
            a = self._out.args
            a[1][0], a[4][0] = h, psi
            self._out.eval()
            self._at = (psi, h)
        return self._out.out

    def gusts(self, altitude: float | None = None) -> np.ndarray:
        """u_g, v_g, w_g [m/s] (along the heading, right, down) and p_g, q_g, r_g [rad/s] of the current sample."""
        if not self.enabled:
            return np.zeros(6)
        g = self._outputs(None, altitude)[0].copy()
        if not self.rotational:
            g[3:] = 0.0
        return g

    def gust_body(self) -> np.ndarray:
        """Linear gusts u_g, v_g, w_g [m/s] of the current sample (along the heading, right, down)."""
        return self.gusts()[:3]

    def ned(self, psi: float, altitude: float | None = None) -> np.ndarray:
        """Wind (steady plus gusts) in NED [m/s] for the heading ``psi`` [rad] at ``altitude`` [m]
        (default: the last altitude given); a read-only array without turbulence."""
        if not self.enabled:
            return self.steady
        return self.steady + self._outputs(psi, altitude)[1]

    def rates_ned(self, psi: float, altitude: float | None = None) -> np.ndarray:
        """Rotational gusts p_g, q_g, r_g rotated by the heading ``psi`` [rad] into NED [rad/s]; zero (a
        read-only array) without turbulence or with ``rotational=False``."""
        if not (self.enabled and self.rotational):
            return self._zero
        return self._outputs(psi, altitude)[2].copy()

    def advance(self, V: float | None = None, altitude: float | None = None) -> None:
        """Step the filters over Ts, their coefficients at airspeed ``V`` [m/s] and ``altitude`` [m].

        Either left out keeps its last value (initially the constructor's).
        """
        if not self.enabled:
            return
        if V is not None:
            self.V = float(V)
        if altitude is not None:
            self._h = float(altitude)
        a = self._step.args
        a[2][0], a[3][0] = self.V, self._h
        self._n[:] = self._rng.standard_normal(N_STATES)
        self._step.eval()
        self._x[:] = self._step.out[0]
        self._at = None
