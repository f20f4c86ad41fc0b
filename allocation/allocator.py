"""Fault-aware control allocation as a box-constrained quadratic program (Sec. XI).

The controller asks for a virtual control v = [C_L C_M C_N]_u (the
control-induced part of the moment coefficients).  The allocator solves

    minimize    ||W_v (B delta - v)||^2 + eps ||W_d (delta - delta_pref)||^2
    subject to  lb <= delta <= ub

where B (3 x N) is the generated control effectiveness and the bounds combine
the position limits, the rate limits over one step (delta_prev +- rate Ts) and,
for a failed surface, the limits merged to its estimated deflection
(delta_min = delta_max = delta_hat_i), so the healthy surfaces compensate the
torque the failed one produces.

OSQP is set up once (constant Hessian) and updated each step (q, l, u only)
and warm-started.  The problem is scaled: surfaces to [-1, 1] by their position
limits, each row of B by its authority (the default W_v), the objective by its
largest curvature.  OSQP's answer is then made exact: the bounds it found
active define a linear KKT system that is solved directly, and the result is
accepted only with a KKT certificate (feasible, multipliers of the right sign);
a wrong guess is corrected by a few primal-dual active-set swaps (all of it
one small compiled CasADi function).  Every
solve's status is checked; when OSQP fails or no certificate is reached, the
exact bounded least-squares solution (scipy's BVLS on the free surfaces) is
used and the result says so.  (OSQP's own polishing does the same refinement
but prints to standard output on every solve without active bounds.)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import math
import numbers

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from emmae.codegen import fast_sum, FastFunction, compile_functions
from emmae.models import VIRTUAL_CONTROL, null_space_basis
from emmae.models.errors import ConfigurationError



#: What a failed surface is commanded (:attr:`AllocatorSettings.failed_command`).
FAILED_COMMANDS = ("healthy", "estimate")


class AllocationError(ConfigurationError):
    """Invalid allocation request: non-finite v, inconsistent bounds or dimensions."""


@dataclass(frozen=True)
class AllocatorSettings:
    """Weights and solver settings of the allocation QP.

    Parameters
    ----------
    eps : float
        Weight of the secondary objective (surface deflection) relative to the
        primary one (virtual-control error).  Small: an attainable v is
        reproduced to about ``eps / sigma_min(W_v B)^2`` relative error.
    Wv : array, shape (3,), optional
        Weights of the roll, pitch and yaw errors.  Default: the inverse of
        each row's norm of B (errors measured in fractions of the authority
        per radian; an axis without authority gets weight 1).
    Wd : array, shape (N,), optional
        Weights of the surface deflections in the secondary objective (default 1 each).
    delta_pref : array, shape (N,), optional
        Preferred deflections [rad] (default 0 each).
    tol : float
        Absolute tolerance [-] on the virtual-control error under which v is
        reported attainable.
    active_tol : float
        A surface within this distance [rad] of a bound is reported at it
        (:attr:`AllocationResult.active_lower` / ``active_upper``): every solver,
        exact or interior-point, then reports the same active set.
    failed_command : {"healthy", "estimate"}
        What a failed (merged) surface is *commanded*: ``"healthy"``, what the
        allocator would command it were it healthy (a second QP without merged
        limits, :attr:`AllocationResult.command`), so that a surface that has
        recovered moves where the flight needs it and its recovery shows in the
        measurements at once; ``"estimate"``, its merged value (Sec. XI read
        literally: a recovered surface then stays where it was stuck and only the
        supervisor's excitation can reveal it).  Either way the other surfaces are
        allocated with the failed one at its estimate.
    """

    eps: float = 1e-6
    Wv: tuple | None = None
    Wd: tuple | None = None
    delta_pref: tuple | None = None
    tol: float = 1e-6
    active_tol: float = 1e-6
    failed_command: str = "healthy"
    max_swaps: int = 8
    solver_options: dict = field(default_factory=lambda: {
        # interior-point backends stop at ~1e-8 by default; the comparison needs them exact
        "clarabel": dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12),
    })
    osqp: dict = field(default_factory=lambda: dict(
        eps_abs=1e-4, eps_rel=1e-4, max_iter=400, polishing=False,
        warm_starting=True, adaptive_rho=True, verbose=False, scaling=0, check_termination=5,
    ))


@dataclass
class AllocationResult:
    """Outcome of one allocation (derived quantities computed when first asked for).

    Attributes
    ----------
    delta : ndarray (N,)
        Surface commands [rad], in the allocator's surface order.
    v : ndarray (3,)
        Requested virtual control.
    lower, upper : ndarray (N,)
        Bounds used [rad].
    solver : str
        ``"osqp"``, ``"bvls-fallback"`` or the qpsolvers backend name.
    iterations : int
        OSQP iterations (0 for other backends).
    v_achieved, residual : ndarray (3,)
        B delta and B delta - v (B delta summed by the generated :func:`moment_function`, the
        same operations in every engine of the simulation; numpy's ``B @ delta`` may round
        differently).
    attainable : bool
        ``max |residual| <= tol``.
    active_lower, active_upper : ndarray of bool (N,)
        Surfaces within ``active_tol`` of their lower / upper bound (merged surfaces are at both).
    command : ndarray (N,)
        The commands to send [rad]: ``delta``, except for failed surfaces with
        ``failed_command = "healthy"``, which get what the allocator would give
        them were they healthy.
    degraded : bool
        Every surface is failed: nothing is left to allocate, the surfaces are held at
        their estimates (best effort, the flight goes on).
    """

    delta: np.ndarray
    v: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    solver: str
    iterations: int
    B: np.ndarray = field(repr=False)
    tol: float = field(repr=False, default=1e-6)
    active_tol: float = field(repr=False, default=1e-6)
    command: np.ndarray | None = None
    degraded: bool = False
    moment: np.ndarray | None = field(repr=False, default=None)

    def __post_init__(self):
        if self.command is None:
            self.command = self.delta

    @property
    def v_achieved(self) -> np.ndarray:
        return self.B @ self.delta if self.moment is None else self.moment

    @property
    def residual(self) -> np.ndarray:
        return self.v_achieved - self.v

    @property
    def attainable(self) -> bool:
        return bool(np.max(np.abs(self.residual)) <= self.tol)

    @property
    def active_lower(self) -> np.ndarray:
        return self.delta <= self.lower + self.active_tol

    @property
    def active_upper(self) -> np.ndarray:
        return self.delta >= self.upper - self.active_tol


def _vec(x, n, what, finite: bool = True, nonnegative: bool = False) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise AllocationError(f"{what} must be {n} numbers, got {x!r}") from None
    if a.size != n:
        raise AllocationError(f"{what} must have {n} elements, got {a.size}")
    if finite and not np.all(np.isfinite(a)):
        raise AllocationError(f"{what} must be finite, got {a}")
    if nonnegative and np.any(a < 0):
        raise AllocationError(f"{what} must be >= 0, got {a}")
    return a


def kkt_certificate_function(n: int, swaps: int) -> ca.Function:
    """CasADi function: exact box-QP solution from an approximate one, with a KKT certificate.

    Inputs ``(x0, y0, q, l, u, H, tol)``: an approximate primal/dual solution
    of min 0.5 x'Hx + q'x, l <= x <= u.  The bounds it suggests active (x0
    within ``tol`` of a bound or a multiplier beyond ``tol``) are held and the
    linear KKT system S H S x + (I - S) x = -S (q + H (I - S) x_b) + (I - S) x_b
    (S selects the free variables) is solved exactly.  The result is certified
    when free variables are within their bounds and every active bound's
    multiplier has the right sign; otherwise violators are swapped, up to
    ``swaps`` times.  Outputs ``(x, ok)``.
    """
    x0, y0, q, l, u = (ca.SX.sym(nm, n) for nm in ("x0", "y0", "q", "l", "u"))
    H, tol = ca.SX.sym("H", n, n), ca.SX.sym("tol")
    c, D, lb, ub = (ca.SX.sym(nm, n) for nm in ("c", "D", "lb", "ub"))
    one = ca.SX.ones(n)
    fixed = l >= u
    lower = ca.logic_or(ca.logic_or(x0 <= l + tol, y0 < -tol), fixed)
    upper = ca.logic_and(ca.logic_or(x0 >= u - tol, y0 > tol), one - lower)
    candidates = []
    for _ in range(swaps + 1):
        free = one - lower - upper
        xb = lower * l + (one - lower) * u
        S, Sa = ca.diag(free), ca.diag(one - free)
        A = S @ H @ S + Sa
        R = ca.chol(A)  # A is SPD; Cholesky is backward stable (CasADi's symbolic QR is not)
        x = ca.solve(R, ca.solve(R.T, -S @ (q + H @ (Sa @ xb)) + Sa @ xb))
        g = H @ x + q
        mult = ca.if_else(fixed, one, (lower - upper) * g + 1e-14)
        slack = ca.fmin(x - l, u - x) + 1e-12
        ok = ca.logic_and(ca.mmin(mult) >= 0, ca.mmin(slack) >= 0)
        candidates.append((x, ok))
        wrong = mult < 0
        lower = ca.logic_or(ca.logic_or(ca.logic_and(lower, one - wrong), x < l - 1e-12), fixed)
        upper = ca.logic_and(ca.logic_or(ca.logic_and(upper, one - wrong), x > u + 1e-12), one - lower)
    x_out, ok_out = ca.SX.zeros(n), ca.SX(0)
    for x, ok in reversed(candidates):
        x_out = ca.if_else(ok, x, x_out)
        ok_out = ca.logic_or(ok, ok_out)
    delta = ca.fmin(ca.fmax(c + D * x_out, lb), ub)  # merged surfaces exactly at their value
    return ca.Function(f"box_qp_certificate_{n}_{swaps}", [x0, y0, q, l, u, H, tol, c, D, lb, ub],
                       [x_out, ok_out, delta],
                       ["x0", "y0", "q", "l", "u", "H", "tol", "c", "D", "lb", "ub"], ["x", "ok", "delta"])


def moment_function(m: int, n: int) -> ca.Function:
    """CasADi function: the control moment ``v = B delta`` of deflections (inputs ``(B, delta)``,
    B of shape (m, n), column-major), summed in a fixed order."""
    B, delta = ca.SX.sym("B", m, n), ca.SX.sym("delta", n)
    return ca.Function(f"box_qp_moment_{m}_{n}", [B, delta], [ca.mtimes(B, delta)], ["B", "delta"], ["v"])


def box_qp_prepare_function(n: int, m: int) -> ca.Function:
    """CasADi function: the bounds and the scaled QP data of one allocation.

    Inputs ``(v, prev, fixed, value, Mv, q0, c, D_inv, lower, upper, step)``:
    the virtual control (m), the previous deflections, a 0/1 mask of merged
    surfaces and their values, the scaled linear term q = Mv v + q0, the
    scaling delta = c + D x, the position limits and the per-step rate
    limits (``inf`` for none).  Outputs ``(q, l, u, lb, ub)``: the scaled QP
    data and the bounds in radians, lb = clip(prev - step), ub = clip(prev +
    step) within the position limits (a previous deflection outside them
    collapses the window onto the nearest limit), merged surfaces at their value.
    """
    v, Mv = ca.SX.sym("v", m), ca.SX.sym("Mv", n, m)
    prev, fixed, value, q0, c, D_inv, lower, upper, step = (
        ca.SX.sym(nm, n) for nm in ("prev", "fixed", "value", "q0", "c", "D_inv", "lower", "upper", "step"))
    lb = ca.if_else(fixed, value, ca.fmin(ca.fmax(prev - step, lower), upper))
    ub = ca.if_else(fixed, value, ca.fmin(ca.fmax(prev + step, lower), upper))
    q = Mv @ v + q0
    return ca.Function(f"box_qp_prepare_{n}_{m}", [v, prev, fixed, value, Mv, q0, c, D_inv, lower, upper, step],
                       [q, (lb - c) * D_inv, (ub - c) * D_inv, lb, ub],
                       ["v", "prev", "fixed", "value", "Mv", "q0", "c", "D_inv", "lower", "upper", "step"],
                       ["q", "l", "u", "lb", "ub"])


_COMPILED: dict = {}


def _compiled(builder, *key) -> FastFunction:
    """A compiled allocator function (built once per process and key)."""
    if (builder, key) not in _COMPILED:
        f = builder(*key)
        _COMPILED[builder, key] = compile_functions(f.name(), [f])[f.name()]
    return FastFunction(_COMPILED[builder, key])


class ControlAllocator:
    """Persistent QP allocator.

    Parameters
    ----------
    B : array (3, N)
        Control effectiveness d[C_L C_M C_N]/d delta [1/rad]; use
        :meth:`from_functions` to take it from the generated model.
    lower, upper : array (N,)
        Position limits [rad].
    rate : array (N,), optional
        Rate limits [rad/s]; with ``Ts`` they bound each step's change.
    Ts : float
        Allocation period [s].
    settings : AllocatorSettings
    solver : str
        ``"osqp"`` (persistent, default) or any qpsolvers backend name
        (``"daqp"``, ``"quadprog"``, ``"clarabel"``, ... fresh call each step).
    surfaces : sequence of str or Layout, optional
        The surfaces' names, in column order (errors and :meth:`surface_index`
        use them); default ``u0``, ``u1``, ...  :meth:`from_functions` passes
        the aircraft's.
    """

    def __init__(self, B, lower, upper, rate=None, Ts: float = 0.01,
                 settings: AllocatorSettings | None = None, solver: str = "osqp", surfaces=None):
        B = np.asarray(B, dtype=float)
        names = None if surfaces is None else tuple(surfaces)
        n_cols = "N" if names is None else str(len(names))
        if B.ndim != 2 or B.shape[0] != len(VIRTUAL_CONTROL) or B.shape[1] < 1 or (
                names is not None and B.shape[1] != len(names)):
            raise AllocationError(f"B must be {len(VIRTUAL_CONTROL)} x {n_cols} (moments x surfaces), got {B.shape}")
        self.names = names if names is not None else tuple(f"u{i}" for i in range(B.shape[1]))
        if len(set(self.names)) != len(self.names) or not all(isinstance(n, str) for n in self.names):
            raise AllocationError(f"surface names must be distinct strings, got {self.names}")
        if not np.all(np.isfinite(B)):
            raise AllocationError("B has non-finite entries")
        self.B = B
        self.n = B.shape[1]
        self.lower = _vec(lower, self.n, "lower", finite=False)
        self.upper = _vec(upper, self.n, "upper", finite=False)
        for name, lim in (("lower", self.lower), ("upper", self.upper)):
            if not np.all(np.isfinite(lim)):
                i = int(np.argmax(~np.isfinite(lim)))
                raise AllocationError(f"{name} position limit of {self.names[i]} is not finite ({lim[i]}): "
                                      "the scaling and the merged limits need finite limits")
        if np.any(self.lower >= self.upper):
            raise AllocationError(f"position limits must satisfy lower < upper, got {self.lower} / {self.upper}")
        self.rate = None if rate is None else _vec(rate, self.n, "rate")
        if self.rate is not None and np.any(self.rate <= 0):
            raise AllocationError("rate limits must be positive")
        if isinstance(Ts, bool) or not isinstance(Ts, numbers.Real) or not (Ts > 0 and math.isfinite(Ts)):
            raise AllocationError(f"Ts must be a positive, finite period [s], got {Ts!r}")
        self.Ts = float(Ts)
        self.settings = settings or AllocatorSettings()
        s = self.settings
        if s.Wv is None:
            norms = np.linalg.norm(B, axis=1)
            self.Wv = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
        else:
            self.Wv = _vec(s.Wv, 3, "Wv", nonnegative=True)
        self.Wd = np.ones(self.n) if s.Wd is None else _vec(s.Wd, self.n, "Wd", nonnegative=True)
        self.delta_pref = np.zeros(self.n) if s.delta_pref is None else _vec(s.delta_pref, self.n, "delta_pref")
        if isinstance(s.eps, bool) or not isinstance(s.eps, numbers.Real) or not (s.eps > 0 and math.isfinite(s.eps)):
            raise AllocationError(f"eps must be positive and finite (it makes the QP strictly convex), got {s.eps!r}")
        if s.failed_command not in FAILED_COMMANDS:
            raise AllocationError(f"failed_command must be one of {', '.join(FAILED_COMMANDS)}, got {s.failed_command!r}")
        if (isinstance(s.active_tol, bool) or not isinstance(s.active_tol, (int, float))
                or not (s.active_tol >= 0 and math.isfinite(s.active_tol))):
            raise AllocationError(f"active_tol must be a finite number >= 0, got {s.active_tol!r}")
        self._rate_arg, self._twin = rate, None
        self.solver = solver
        self.failed: dict[int, float] = {}
        # scaling: delta = c + D x, x in [-1, 1] for the position limits
        self._c = 0.5 * (self.upper + self.lower)
        self._D = 0.5 * (self.upper - self.lower)
        WB = self.Wv[:, None] * B
        Hd = 2 * (WB.T @ WB + s.eps * np.diag(self.Wd**2))  # Hessian in delta
        Hx = self._D[:, None] * Hd * self._D[None, :]
        self._kappa = float(np.max(np.linalg.eigvalsh(Hx)))
        self._Hd = Hd
        self._Hx = Hx / self._kappa
        self._Hx_inv = np.linalg.inv(self._Hx)
        self._bits = 1 << np.arange(self.n)
        # q_delta(v) = -2 (WB' Wv v + eps Wd^2 delta_pref), then scaled
        Qv = -2 * WB.T * self.Wv[None, :]
        q_pref = -2 * s.eps * self.Wd**2 * self.delta_pref
        self._Mv = (self._D[:, None] * Qv) / self._kappa
        self._q0 = self._D * (q_pref + Hd @ self._c) / self._kappa
        self._q_pref = self._D * (-2 * s.eps * self.Wd**2) / self._kappa  # per radian of preferred offset
        self._step = None if self.rate is None else self.rate * self.Ts
        self._D_inv = 1.0 / self._D
        self._osqp_solver = None
        guess_tol = 10 * max(s.osqp.get("eps_abs", 1e-5), s.osqp.get("eps_rel", 1e-5))
        self._cert = _compiled(kkt_certificate_function, self.n, s.max_swaps)
        f = self._cert
        f.arg("H")[:], f.arg("tol")[:], f.arg("c")[:], f.arg("D")[:] = self._Hx.ravel(order="F"), guess_tol, self._c, self._D
        self._prep = _compiled(box_qp_prepare_function, self.n, len(VIRTUAL_CONTROL))
        f = self._prep
        f.arg("Mv")[:], f.arg("q0")[:], f.arg("c")[:], f.arg("D_inv")[:] = self._Mv.ravel(order="F"), self._q0, self._c, self._D_inv
        f.arg("lower")[:], f.arg("upper")[:] = self.lower, self.upper
        self._prep_in = {n: f.arg(n) for n in ("v", "prev", "fixed", "value", "step", "q0")}
        self._prep_out = [f.res(n) for n in ("q", "l", "u", "lb", "ub")]
        self._cert_in = {n: self._cert.arg(n) for n in ("x0", "y0", "q", "l", "u", "lb", "ub")}
        self._cert_ok, self._cert_delta = self._cert.res("ok"), self._cert.res("delta")
        # the guess alone first (no swap: the first candidate of the full function, the same operations);
        # the full function, nine candidates, only when the guess is not certified
        guess = _compiled(kkt_certificate_function, self.n, 0).function
        self._guess = FastFunction(guess, bind={n: self._cert.arg(n) for n in self._cert.name_in})
        self._guess_ok, self._guess_delta = self._guess.res("ok"), self._guess.res("delta")
        self._moment = _compiled(moment_function, len(VIRTUAL_CONTROL), self.n)
        self._moment.arg("B")[:] = B.ravel(order="F")
        self._moment_delta, self._moment_v = self._moment.arg("delta"), self._moment.res("v")
        self._WB = WB
        self._osqp = None
        if solver == "osqp":
            self._setup_osqp()
        else:
            import qpsolvers

            if solver not in qpsolvers.available_solvers:
                raise AllocationError(f"solver {solver!r} is not installed; available: {qpsolvers.available_solvers}")

    @classmethod
    def from_functions(cls, functions, Ts: float = 0.01, settings=None, solver="osqp", rate_limits=True):
        """Allocator for the aircraft of a :class:`~emmae.codegen.FunctionSet` (B generated)."""
        ac = functions.aircraft
        B = np.asarray(functions["effectiveness"](np.zeros(5), 30.0))
        return cls(B, ac.surface_min, ac.surface_max, ac.surface_rate if rate_limits else None, Ts, settings, solver,
                   surfaces=ac.surface_layout.names)

    def null_space(self) -> np.ndarray:
        """Orthonormal basis of the null space of B, shape (N, N - rank B), rows in
        surface order: deflection patterns that produce no control moment.

        Each column's sign makes its largest entry positive (a deterministic basis)."""
        N = null_space_basis(self.B)
        for k in range(N.shape[1]):
            j = int(np.argmax(np.abs(N[:, k])))
            N[:, k] *= np.sign(N[j, k])
        return N

    # --------------------------------------------------------------- failures
    def surface_index(self, surface) -> int:
        """Position of a surface given by name or by index.

        Raises
        ------
        AllocationError
            An unknown name, or an index that is not a whole number in [0, n) (negative,
            fractional, boolean and out-of-range indices are all refused).
        """
        if isinstance(surface, str):
            if surface not in self.names:
                raise AllocationError(f"unknown surface {surface!r}; expected one of {', '.join(self.names)}")
            return self.names.index(surface)
        if isinstance(surface, (bool, np.bool_)) or not isinstance(surface, (int, np.integer)):
            raise AllocationError(f"a surface is a name or a whole-number index, got {surface!r}")
        if not 0 <= int(surface) < self.n:
            raise AllocationError(f"surface index {int(surface)} out of range 0..{self.n - 1}")
        return int(surface)

    def merge_limits(self, surface: str | int, deflection: float) -> None:
        """Merge the limits of a failed surface to its estimated deflection [rad] (Sec. XI).

        The estimate is clipped to the position limits.  A refused merge (unknown surface,
        non-finite deflection) raises :class:`AllocationError` and changes nothing.  Every
        surface failed is the degraded mode: :meth:`allocate` then holds them at their
        estimates and flags the result ``degraded``.
        """
        i = self.surface_index(surface)
        ok = (not isinstance(deflection, (bool, np.bool_, str, bytes)) and np.ndim(deflection) == 0
              and np.issubdtype(np.asarray(deflection).dtype, np.number))
        d = float(deflection) if ok else math.nan
        if not math.isfinite(d):
            raise AllocationError(f"estimated deflection of {self.names[i]} is not a finite number: {deflection!r}")
        self.failed[i] = min(max(d, self.lower[i]), self.upper[i])

    def restore(self, surface: str | int) -> None:
        """Give a surface back its own limits (fault removed); it is free in the next allocation."""
        self.failed.pop(self.surface_index(surface), None)

    @property
    def degraded(self) -> bool:
        """Every surface failed (see :meth:`merge_limits`)."""
        return len(self.failed) == self.n

    def bounds(self, delta_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """Per-surface bounds [rad]: position and rate limits, merged limits of failed surfaces.

        The rate window delta_prev +- rate Ts is intersected with the position
        limits; a previous deflection outside them collapses the window onto
        the nearest limit.
        """
        out = self._prepare(np.zeros(len(VIRTUAL_CONTROL)), delta_prev)
        return out[3].copy(), out[4].copy()

    def scaled_problem(self, v, delta_prev=None) -> tuple:
        """The scaled QP this allocator solves for ``v``, to hand to another solver.

        Returns ``(H, q, l, u, c, D)``: minimize 0.5 x'Hx + q'x subject to
        l <= x <= u, then delta = c + D x [rad] (surfaces scaled to [-1, 1]
        by their position limits, objective by its largest curvature).
        """
        v = np.asarray(v, dtype=float)
        if v.shape != (len(VIRTUAL_CONTROL),):
            raise AllocationError(f"v must have {len(VIRTUAL_CONTROL)} elements, got shape {v.shape}")
        q, l, u, _, _ = self._prepare(v, delta_prev)
        return self._Hx.copy(), q.copy(), l.copy(), u.copy(), self._c.copy(), self._D.copy()

    def _prepare(self, v, delta_prev) -> list:
        """Evaluate :func:`box_qp_prepare_function`; returns its output buffers (q, l, u, lb, ub)."""
        a = self._prep_in
        a["v"][:] = v
        if self.rate is not None and delta_prev is not None:
            prev = np.asarray(delta_prev, dtype=float)
            if prev.shape != (self.n,):
                raise AllocationError(f"delta_prev must have {self.n} elements, got shape {prev.shape}")
            if not math.isfinite(fast_sum(prev)):
                raise AllocationError("delta_prev has non-finite entries")
            a["prev"][:] = prev
            a["step"][:] = self._step
        else:
            a["prev"][:] = 0.0
            a["step"][:] = math.inf
        fixed, value = a["fixed"], a["value"]
        fixed[:] = 0.0
        for i, d in self.failed.items():
            fixed[i], value[i] = 1.0, d
        self._prep.eval()
        return self._prep_out

    # ------------------------------------------------------------------ solve
    def _setup_osqp(self) -> None:
        import osqp

        P = sp.csc_matrix(np.triu(self._Hx))
        A = sp.csc_matrix(np.eye(self.n))
        self._osqp = osqp.OSQP()
        self._osqp.setup(P, np.zeros(self.n), A, -np.ones(self.n), np.ones(self.n), **self.settings.osqp)
        solver = getattr(self._osqp, "_solver", None)
        self._osqp_solver = solver if all(hasattr(solver, a) for a in ("update_data_vec", "solve", "info", "solution")) else None

    def allocate(self, v, delta_prev=None, lower=None, upper=None, prefer=None) -> AllocationResult:
        """Allocate virtual control ``v`` (3,) to the surfaces.

        Parameters
        ----------
        v : array (3,)
            Requested [C_L C_M C_N]_u.
        delta_prev : array (N,), optional
            Previous commands [rad] for the rate limits.
        lower, upper : array (N,), optional
            Override the computed bounds (e.g. for tests).
        prefer : array (N,), optional
            Offset [rad] added to ``delta_pref`` for this solve.  An offset in the null
            space of B (:meth:`null_space`) moves the surfaces by exactly that offset,
            within the bounds, without changing B delta (null-space injection).

        Raises
        ------
        AllocationError
            Non-finite v, bounds with lower > upper, wrong dimensions.
        """
        v = np.asarray(v, dtype=float)
        if v.shape != (3,):
            raise AllocationError(f"v must have 3 elements, got shape {v.shape}")
        if not math.isfinite(fast_sum(v)):
            raise AllocationError(f"virtual control is not finite: {v}")
        if prefer is None:
            pref = self.delta_pref
            self._prep_in["q0"][:] = self._q0
        else:
            off = _vec(prefer, self.n, "prefer", finite=False)
            if not math.isfinite(fast_sum(off)):
                raise AllocationError(f"preferred offset is not finite: {off}")
            pref = self.delta_pref + off
            self._prep_in["q0"][:] = self._q0 + self._q_pref * off
        qx, lx, ux, lb, ub = self._prepare(v, delta_prev)
        if lower is not None or upper is not None:
            lb = lb.copy() if lower is None else _vec(lower, self.n, "lower", finite=False)
            ub = ub.copy() if upper is None else _vec(upper, self.n, "upper", finite=False)
            if not np.isfinite(lb.sum() + ub.sum()):
                raise AllocationError("bounds are not finite")
            if (lb > ub).any():  # bounds() itself always returns lb <= ub
                i = int(np.argmax(lb > ub))
                raise AllocationError(f"inconsistent bounds for {self.names[i]}: lower {lb[i]} > upper {ub[i]}")
            lx, ux = (lb - self._c) * self._D_inv, (ub - self._c) * self._D_inv
        else:
            lb, ub = lb.copy(), ub.copy()
        name, iters = self.solver, 0
        if self.degraded:
            delta = lb.copy()  # every bound merged: lb == ub, the estimates
            return self._result(delta, v, lb, ub, "degraded", 0, delta_prev, prefer)
        if self.solver == "osqp":
            delta, ok, iters = self._solve_osqp(qx, lx, ux, lb, ub)
            if not ok:
                delta, name = np.minimum(np.maximum(self._solve_exact(v, lb, ub, pref), lb), ub), "bvls-fallback"
        else:
            delta = np.minimum(np.maximum(self._solve_qpsolvers(qx, lx, ux), lb), ub)
        return self._result(delta, v, lb, ub, name, iters, delta_prev, prefer)

    def _result(self, delta, v, lb, ub, name, iters, delta_prev, prefer) -> AllocationResult:
        """The result, with the commands of failed surfaces (``failed_command``)."""
        command = delta
        if self.failed and self.settings.failed_command == "healthy":
            free = self._healthy_twin().allocate(v, delta_prev, prefer=prefer)
            command = delta.copy()
            for i in self.failed:
                command[i] = free.delta[i]
        self._moment_delta[:] = delta
        self._moment.eval()
        return AllocationResult(delta, v, lb, ub, name, iters, self.B, self.settings.tol, self.settings.active_tol,
                                command, self.degraded, self._moment_v.copy())

    def _healthy_twin(self) -> "ControlAllocator":
        """The same allocator without failed surfaces (built when first needed)."""
        if self._twin is None:
            self._twin = ControlAllocator(self.B, self.lower, self.upper, self._rate_arg, self.Ts, self.settings,
                                          self.solver, self.names)
        return self._twin

    def _solve_osqp(self, qx, lx, ux, lb, ub):
        """OSQP on the scaled QP, made exact by the KKT certificate; returns (delta, ok, iterations)."""
        solver = self._osqp_solver
        if solver is not None:  # the wrapper's own update/solve add ~25 us of Python per call
            solver.update_data_vec(q=qx, l=lx, u=ux)
            solver.solve()
            info, sol = solver.info, solver.solution
            status, iters, x0, y0 = info.status_val, info.iter, sol.x, sol.y
        else:
            self._osqp.update(q=qx, l=lx, u=ux)
            r = self._osqp.solve(raise_error=False)
            status, iters, x0, y0 = r.info.status_val, r.info.iter, r.x, r.y
        # 1 solved, 2 solved to reduced accuracy: both only seed the exact step below
        if status not in (1, 2) or x0 is None or not math.isfinite(fast_sum(x0)):
            return None, False, iters
        delta = self._certified(x0, y0, qx, lx, ux, lb, ub)
        return delta, delta is not None, iters

    def _certified(self, x0, y0, q, l, u, lb, ub):
        """Exact deflections [rad] on the active set suggested by OSQP's (x0, y0), or None.

        See :func:`kkt_certificate_function`; evaluated as compiled code, the guess alone
        first (``swaps = 0``, a ninth of the work) and all ``max_swaps`` only when the guess
        is not certified: the same result as the full function, which returns its first
        certified candidate.
        """
        a = self._cert_in
        a["x0"][:], a["y0"][:], a["q"][:], a["l"][:], a["u"][:] = x0, y0, q, l, u
        a["lb"][:], a["ub"][:] = lb, ub
        self._guess.eval()
        if self._guess_ok[0] > 0.5:
            return self._guess_delta.copy()
        self._cert.eval()
        return self._cert_delta.copy() if self._cert_ok[0] > 0.5 else None

    def _solve_qpsolvers(self, qx, lx, ux):
        import qpsolvers

        c, D = self._c, self._D
        # merged (lb == ub) surfaces are eliminated: some backends reject equal bounds
        free = lx < ux
        x = lx.copy()
        if free.any():
            H = self._Hx
            qf = qx[free] + H[np.ix_(free, ~free)] @ lx[~free]
            Hff = H[np.ix_(free, free)]
            if self.solver in qpsolvers.sparse_solvers:
                Hff = sp.csc_matrix(Hff)
            options = self.settings.solver_options.get(self.solver, {})
            xf = qpsolvers.solve_qp(Hff, qf, lb=lx[free], ub=ux[free], solver=self.solver, **options)
            if xf is None:
                raise AllocationError(f"solver {self.solver} found no solution")
            x[free] = xf
        return c + D * x

    def _solve_exact(self, v, lb, ub, pref=None):
        """Exact solution as a bounded least-squares problem (BVLS) on the free surfaces."""
        s = self.settings
        pref = self.delta_pref if pref is None else pref
        A = np.vstack([self._WB, np.sqrt(s.eps) * np.diag(self.Wd)])
        b = np.concatenate([self.Wv * v, np.sqrt(s.eps) * self.Wd * pref])
        fixed = lb >= ub
        delta = np.where(fixed, lb, 0.0)
        free = ~fixed
        if free.any():
            b_free = b - A[:, fixed] @ lb[fixed]
            sol = lsq_linear(A[:, free], b_free, bounds=(lb[free], ub[free]), method="bvls", tol=1e-14)
            delta[free] = sol.x
        return delta
