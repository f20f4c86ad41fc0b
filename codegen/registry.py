"""The one registry of generated functions.

Every numeric function emmae uses is built here from the symbolic models of
:mod:`emmae.models`, and named after what it returns::

    <model>_<hypothesis>_<quantity>     e.g. paper_uav_da1_F
    <model>_<group>_<quantity>          e.g. paper_uav_emmae_bank, paper_uav_sixdof_rk4

The same :class:`Registry` feeds the CasADi (in-process) backend, the C code
generator and the compiled backend, so all three are the same functions.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from emmae.models import (
    FILTER_STATE, MEASUREMENT_SETS, Aircraft, AugmentedModel, Hypothesis, gust_time_constants,
    ReducedModel, SixDofModel, augment, state_from_measurement, emmae_hypotheses, mmae_hypotheses, second_fault_hypotheses,
)

from emmae.models.errors import ConfigurationError

from .fdi_logic import StepBuilder
from .tables import RowLayout, row_layout

#: What a float filter's hypothesis and filter names append to its surface's
#: (``<model>_da1_float_F``; filter ``da1_float``).
FLOAT_LABEL = "_float"

#: Default fault levels lambda of the classical MMAE bank (k = 3 per surface, Sec. IV.G).
DEFAULT_MMAE_LEVELS = (0.0, 1.0 / 3.0, 2.0 / 3.0)


@dataclass(frozen=True)
class Entry:
    """One generated function: its CasADi definition and a one-line description.

    ``unit`` names the compiled library of :class:`~emmae.codegen.numeric.FunctionSet` that
    holds it (default: its ``group``); a FunctionSet compiles a unit the first time one of
    its functions is asked for.
    """

    name: str
    function: ca.Function
    doc: str
    group: str
    unit: str = ""

    @property
    def library_unit(self) -> str:
        """The compiled library unit of this function: ``unit``, or ``group`` when it is empty."""
        return self.unit or self.group


def _dense_function(name, ins, outs, in_names, out_names) -> ca.Function:
    """A CasADi function whose outputs are dense (plain arrays for every caller)."""
    return ca.Function(name, ins, [ca.densify(o) for o in outs], in_names, out_names)


def _sym(name: str, n: int, m: int = 1) -> ca.SX:
    return ca.SX.sym(name, n, m)


def _symmetric(M):
    """The symmetric matrix of M's lower triangle: exactly symmetric, and the
    upper triangle is never computed (CasADi drops the unused nodes)."""
    return ca.tril2symm(ca.tril(M))


#: Covariance measurement updates the EKF can be generated with.
COVARIANCE_UPDATES = ("standard", "joseph")


def _check_covariance_update(form: str) -> None:
    if form not in COVARIANCE_UPDATES:
        raise ConfigurationError(f"covariance_update must be one of {COVARIANCE_UPDATES}, got {form!r}")


def cholesky_upper(S):
    """Upper triangular R with S = R' R, as lists of expressions, and 1 / diag(R).

    Only the reciprocals of the diagonal are formed (one division and one
    square root per row; ``R[i][i]`` is left None); every later use of the
    factor multiplies by them.
    CasADi rewrites ``a * (1 / d)`` as ``a / d``, so the reciprocal is built
    as ``sqrt(1 / d)``.  A non-positive pivot gives NaN, never an exception.
    """
    m = S.shape[0]
    R = [[None] * m for _ in range(m)]
    inv = [None] * m
    for i in range(m):
        d = S[i, i]
        for k in range(i):
            d = d - R[k][i] * R[k][i]
        inv[i] = ca.sqrt(1 / d)
        for j in range(i + 1, m):
            a = S[i, j]
            for k in range(i):
                a = a - R[k][i] * R[k][j]
            R[i][j] = a * inv[i]
    return R, inv


def solve_lower(R, inv, B):
    """X = R'^{-1} B by forward substitution, R from :func:`cholesky_upper`."""
    rows = []
    for i in range(len(inv)):
        a = B[i, :]
        for k in range(i):
            a = a - R[k][i] * rows[k]
        rows.append(a * inv[i])
    return ca.vertcat(*rows)


def solve_upper(R, inv, B):
    """X = R^{-1} B by back substitution, R from :func:`cholesky_upper`."""
    m = len(inv)
    rows = [None] * m
    for i in reversed(range(m)):
        a = B[i, :]
        for k in range(i + 1, m):
            a = a - R[i][k] * rows[k]
        rows[i] = a * inv[i]
    return ca.vertcat(*rows)


def ekf_step_expressions(am: AugmentedModel, z, P, y, inputs, Ts, Q, Rv, covariance_update="standard"):
    """One EKF cycle, Sec. IV.C steps 1-5, as CasADi expressions.

    The cycle starts from the previous corrected estimate z(k-1|k-1), P(k-1|k-1)
    and the inputs that acted over [t_{k-1}, t_k]: linearization there,
    Phi = I + F Ts, Euler propagation of the nonlinear f (step 5) and
    P = Phi P Phi' + Q (step 4); then the measurement update with y_k (steps
    1-3).  Ordering the paper's steps predict-then-update lets a control loop
    use z(k|k) before it computes the inputs of step k.

    The residual covariance S = H P H' + Rv is factored S = R' R (Cholesky)
    and W = R'^{-1} H P is formed once.  Then the gain is K = W' R'^{-1}, the
    correction K r = W' w with w = R'^{-1} r, and the Gaussian
    log-likelihood of the residual r = y_k - h(z(k|k-1)), Eq. (24), is
    -(w'w + log det S + m log 2 pi) / 2.  The covariance update is

    * ``"standard"``: P - K S K' = P - W' W, the paper's (I - K H) P written
      so that it is symmetric by construction (only its lower triangle is
      computed); about a third fewer operations than the Joseph form;
    * ``"joseph"``: (I - K H) P (I - K H)' + K Rv K', which stays positive
      definite for any gain.

    The two are the same matrix for the optimal gain used here; they differ
    only in rounding.  log det S = -2 log prod(1 / diag R), one logarithm
    per filter (the product stays in range for noise variances above 1e-100).

    A decaying state (``am.decaying``, the rotational gusts: z_i' = -z_i / tau_i)
    keeps its Euler factor 1 - Ts / tau_i while that is positive and 0 beyond:
    over a step longer than tau_i (a bridged gap, a fast aircraft of small span)
    Euler would overshoot through zero, and for Ts > 2 tau_i diverge; the
    clamped step forgets the old value, as the exact exp(-Ts / tau_i) nearly does.

    Returns
    -------
    z_post, P_post, z_pred, r, S, loglik
    """
    _check_covariance_update(covariance_update)
    n = am.z.numel()
    m = am.h.numel()
    subs_from = [am.z] + am.input_symbols
    f, F = ca.substitute([am.f, am.F], subs_from, [z] + list(inputs))
    Phi = ca.SX.eye(n) + F * Ts
    z_pred = z + Ts * f
    if am.decaying is not None:  # the rows of a decaying state hold its diagonal entry alone
        for i in range(am.decaying.start, am.decaying.stop):
            a = Phi[i, i]
            z_pred[i] = ca.if_else(a > 0, z_pred[i], 0)
            Phi[i, i] = ca.fmax(a, 0)
    P_pred = _symmetric(Phi @ P @ Phi.T + Q)
    if am.h_depends_on_inputs:  # h(z, u, V): the inputs of the step, as f's
        H, h = ca.substitute([am.H, am.h], subs_from, [z_pred] + list(inputs))
    else:
        H = ca.substitute(am.H, am.z, z_pred)  # the paper's constant [I 0]; substitution keeps it general
        h = ca.substitute(am.h, am.z, z_pred)
    r = y - h
    HP = H @ P_pred
    S = _symmetric(HP @ H.T + Rv)
    R, inv = cholesky_upper(S)
    W = solve_lower(R, inv, HP)
    w = solve_lower(R, inv, r)
    z_post = z_pred + W.T @ w
    if covariance_update == "standard":
        P_post = _symmetric(P_pred - W.T @ W)
    else:
        K = solve_upper(R, inv, W).T
        IKH = ca.SX.eye(n) - K @ H
        P_post = _symmetric(IKH @ P_pred @ IKH.T + K @ Rv @ K.T)
    det_inv = inv[0]
    for v in inv[1:]:
        det_inv = det_inv * v
    loglik = -0.5 * (ca.dot(w, w) - 2 * ca.log(det_inv) + m * np.log(2 * np.pi))
    return z_post, P_post, z_pred, r, S, loglik


def bank_estimates(zs, p, n_shared: int):
    """The bank's estimates from its filters' states ``zs`` and probabilities ``p``: the
    probability-weighted state xhat = sum_k p_k z_k[:5], and the deflection state of each filter
    that has one (bank order), dhat."""
    xhat = sum(p[k] * zs[k][:5] for k in range(len(zs)))
    return xhat, ca.vertcat(*[z[n_shared] for z in zs if z.numel() > n_shared])


def bayes_update(logp_prior, loglik, floor):
    """Eq. (23) in the log domain, with the probability floor of Sec. VI.A.

    q_i = p_i L_i / sum_j p_j L_j is computed as exp(l_i - max l) / sum, so no
    product of small likelihoods ever underflows.  The floor keeps a wrong
    hypothesis recoverable: probabilities below it are raised to it and the
    rest share the remaining mass in proportion to q (repeated until none
    falls below), so every p_i >= floor and sum p = 1 exactly.  Unlike mixing
    a constant floor into every hypothesis, this takes nothing from a
    hypothesis that is already above the floor beyond what lifting the others
    needs, so a confirmed hypothesis settles at 1 - (n - 1) floor.
    """
    n = loglik.numel()
    l = logp_prior + loglik
    e = ca.exp(l - ca.mmax(l))
    q = e / ca.sum1(e)
    low = q < floor
    p = q
    for _ in range(n):
        scale = (1 - floor * ca.sum1(low)) / ca.sum1(ca.if_else(low, 0, q))
        p = ca.if_else(low, floor, q * scale)
        low = ca.logic_or(low, p < floor)
    return p


class Registry:
    """All generated functions of one aircraft.

    Parameters
    ----------
    aircraft : Aircraft
    mmae_levels : tuple of float
        Effectiveness factors lambda of the classical MMAE bank.
    covariance_update : {"standard", "joseph"}
        Form of the EKF covariance update (see :func:`ekf_step_expressions`).
    measurement : {"paper", "vaneless"}
        The filters' measurement set (:data:`~emmae.models.layout.MEASUREMENT_SETS`).  Any
        set but the paper's names the model ``<aircraft>_<set>`` (``paper_uav_vaneless_nf_ekf``):
        its functions are others under the same quantities.
    gusts : bool
        Whether every filter also estimates the rotational gusts
        (:class:`~emmae.models.reduced.ReducedModel`; not in the paper), their RMS a setting
        (``gust_rms``).  The model is then ``<aircraft>[_<set>]_gusts``.
    rates : bool
        Whether each estimated deflection has a rate state (:func:`~emmae.models.hypotheses.augment`;
        not in the paper), its process noise a setting (``q_rate``).  The model is then
        ``<aircraft>[_<set>][_gusts]_rates``.
    floats : bool
        Whether the EMMAE bank has a second filter for each surface, its deflection with a rate
        state (a float hypothesis) beside the plain one that holds it constant (a lock
        hypothesis): 2N + 1 filters, a surface's probability the sum of its two (not in the
        paper).  Not with ``rates``.  The model is then ``<aircraft>[_<set>][_gusts]_floats``.
    """

    def __init__(self, aircraft: Aircraft, mmae_levels=DEFAULT_MMAE_LEVELS, covariance_update="standard",
                 measurement: str = "paper", gusts: bool = False, rates: bool = False, floats: bool = False):
        _check_covariance_update(covariance_update)
        if measurement not in MEASUREMENT_SETS:
            raise ConfigurationError(f"measurement must be one of {', '.join(MEASUREMENT_SETS)}, got {measurement!r}")
        self.covariance_update = covariance_update
        self.aircraft = aircraft
        self.measurement = measurement
        self.output = MEASUREMENT_SETS[measurement]
        self.gusts = bool(gusts)
        self.rates = bool(rates)
        self.floats = bool(floats)
        if self.rates and self.floats:
            raise ConfigurationError("rates and floats exclude each other: floats adds a filter with rate states "
                                     "beside each plain fault filter, rates gives every fault filter one")
        self.model_name = (aircraft.name + ("" if measurement == "paper" else f"_{measurement}")
                           + ("_gusts" if self.gusts else "") + ("_rates" if self.rates else "")
                           + ("_floats" if self.floats else ""))
        self.mmae_levels = tuple(float(v) for v in mmae_levels)
        self.surfaces = aircraft.surface_layout
        self.reduced = ReducedModel(aircraft, measurement, self.gusts)
        #: States every filter has, before its deflection states: x, then the gusts if any.
        self.shared_states = len(FILTER_STATE) + self.reduced.g.numel()
        self.sixdof = SixDofModel(aircraft)
        self.emmae = emmae_hypotheses(self.surfaces)
        self.second = second_fault_hypotheses(self.surfaces)
        self.mmae = mmae_hypotheses(self.surfaces)
        self._augmented: dict[str, AugmentedModel] = {}
        self._steps: dict[str, StepBuilder] = {}

    @property
    def row(self) -> RowLayout:
        """The log and ``fdi.csv`` rows of this aircraft (:mod:`emmae.codegen.tables`)."""
        return row_layout(self.surfaces, self.output)

    # ------------------------------------------------------------------ models
    @property
    def has_rates(self) -> bool:
        """Whether some filter of the EMMAE bank has deflection rate states (``rates`` or ``floats``)."""
        return self.rates or self.floats

    def augmented(self, hyp: Hypothesis, rates: bool | None = None) -> AugmentedModel:
        """The augmented model of ``hyp``, with deflection rate states if ``rates`` (default: the
        registry's ``rates``)."""
        rates = self.rates if rates is None else bool(rates)
        key = (hyp.name, rates)
        if key not in self._augmented:
            self._augmented[key] = augment(self.reduced, hyp, rates)
        return self._augmented[key]

    def bank_filters(self, kind: str = "emmae") -> list:
        """The filters of a bank, in bank order: (hypothesis, MMAE level or None, with rate states).

        EMMAE: the no-fault filter and one per surface (Sec. VI), then with ``floats`` a second
        one per surface with rate states (its float filter).  MMAE: the no-fault filter and
        each surface at each level (Eq. 2)."""
        if kind == "emmae":
            out = [(h, None, self.rates) for h in self.emmae]
            if self.floats:
                out += [(h, None, True) for h in self.emmae[1:]]
            return out
        return [(self.emmae[0], None, self.rates)] + [(h, lam, self.rates) for h in self.mmae for lam in self.mmae_levels]

    def name(self, *parts: str) -> str:
        return "_".join((self.model_name,) + parts)

    # --------------------------------------------------------------- entries
    def _hypothesis_entries(self, hyp: Hypothesis, group: str, with_ekf: bool, rates: bool | None = None,
                            label: str = "") -> list[Entry]:
        """The functions of one hypothesis (with rate states if ``rates``, default the registry's),
        named ``<model>_<hypothesis><label>_<quantity>``."""
        am = self.augmented(hyp, rates)
        hname = hyp.name + label
        ins = [am.z] + am.input_symbols
        in_names = ["z"] + am.input_names
        out = []
        h_args = am.h_depends_on_inputs

        def add(qty, exprs, out_names, doc):
            fname = self.name(hname, qty)
            z_only = qty == "H" and not h_args
            out.append(Entry(fname, _dense_function(fname, [am.z] if z_only else ins, exprs,
                                                ["z"] if z_only else in_names, out_names), doc, group))
        add("f", [am.f], ["zdot"], f"z' = f_z(z, ...), Eq. (15), hypothesis {hname}")
        add("F", [am.F], ["F"], f"df_z/dz, Eq. (16), hypothesis {hname}")
        add("G", [am.G], ["G"], f"df_z/du, Eq. (17), hypothesis {hname}")
        add("H", [am.H], ["H"], f"dh/dz, Eqs. (18)-(19), hypothesis {hname}")
        if h_args:
            add("h", [am.h], ["y"], f"y = h(z, ...), the {self.measurement} measurement set, hypothesis {hname}")
        Ts = ca.SX.sym("Ts")
        fname = self.name(hname, "disc")
        n = am.z.numel()
        out.append(Entry(fname, _dense_function(fname, ins + [Ts],
                                            [ca.SX.eye(n) + am.F * Ts, am.G * Ts],
                                            in_names + ["Ts"], ["Phi", "Gd"]),
                         f"Phi = I + F Ts and G Ts (Sec. IV.C), hypothesis {hname}", group))
        if with_ekf:
            out.append(self._ekf_entry(hyp, group, rates, label))
        return out

    def _ekf_entry(self, hyp: Hypothesis, group: str, rates: bool | None = None, label: str = "") -> Entry:
        am = self.augmented(hyp, rates)
        n, m = am.z.numel(), len(self.output)
        z, P, y = _sym("z", n), _sym("P", n, n), _sym("y", m)
        inputs = [_sym(nm, sym.numel()) for nm, sym, _ in am.inputs]
        Ts, Q, Rv = _sym("Ts", 1), _sym("Q", n, n), _sym("Rv", m, m)
        outs = ekf_step_expressions(am, z, P, y, inputs, Ts, Q, Rv, self.covariance_update)
        fname = self.name(hyp.name + label, "ekf")
        fun = _dense_function(fname, [z, P, y] + inputs + [Ts, Q, Rv], list(outs),
                          ["z", "P", "y"] + am.input_names + ["Ts", "Q", "Rv"],
                          ["z_post", "P_post", "z_pred", "r", "S", "loglik"])
        return Entry(fname, fun, f"one EKF cycle (Sec. IV.C steps 1-5), hypothesis {hyp.name}{label}", group)

    def gust_noise(self, sigma, Ts, V):
        """Per-step process noise of the gust states [rad^2/s^2]: sigma^2 (1 - k^2) with
        k = max(1 - Ts/tau, 0), tau the gusts' correlation times at airspeed ``V`` [s], which keeps
        the discretized Gauss-Markov process at RMS ``sigma`` [rad/s] (:func:`ekf_step_expressions`)."""
        keep = ca.fmax(1 - Ts / gust_time_constants(self.aircraft, V), 0)
        return sigma ** 2 * (1 - keep ** 2)

    def _bank_entry(self, kind: str) -> Entry:
        """One step of a whole filter bank and the Bayes test, Eqs. (23)-(24).

        Inputs: stacked corrected states and covariances of step k-1, prior
        probabilities, y_k, the inputs of step k-1 (one column per filter:
        ``U[:, i]`` is what filter i is fed, Sec. X), V_{k-1}, Ts, the
        per-step process noise variances Rw (5 states) and qd (the deflection
        state of each filter), the measurement noise variances Rv (5), the floor (diagonal
        covariances: the structural zeros are skipped in the generated code); with ``gusts``,
        also the gusts' RMS sigma [rad/s], whose per-step variance sigma^2 (1 - k^2), with the
        step's factor k = max(1 - Ts/tau, 0) (:func:`ekf_step_expressions`), keeps the
        discretized Gauss-Markov process at RMS sigma; with ``rates``, also qr, the per-step
        process noise variance of the deflection rate state of each filter (like qd), and rd, the
        factor exp(-rate_decay Ts) by which every rate state (mean, and covariance rows and
        columns) decays before the prediction: a first-order Gauss-Markov rate, w' = -w / tau +
        noise, split from the rest of the step (rd = 1: the integrated random walk, the same
        numbers bit for bit).
        """
        m, nu = len(self.output), len(self.surfaces)
        filters = self.bank_filters(kind)
        sizes = [self.augmented(h, r).z.numel() for h, _, r in filters]
        nf = len(filters)
        Z = _sym("Z", sum(sizes))
        Pv = _sym("P", sum(s * s for s in sizes))
        p_prior = _sym("p", nf)
        y, U, V, Ts = _sym("y", m), _sym("U", nu, nf), _sym("V", 1), _sym("Ts", 1)
        Rw, qd, Rv, floor = _sym("Rw", 5), _sym("qd", nf), _sym("Rv", m), _sym("floor", 1)
        qr, rd = _sym("qr", nf), _sym("rd", 1)
        ns = self.shared_states
        sigma = _sym("gust_rms", self.reduced.g.numel())
        q_gust = self.gust_noise(sigma, Ts, V) if self.gusts else ca.SX(0, 1)
        zs_post, Ps_post, res, lls, Ss = [], [], [], [], []
        oz = op = 0
        for k, ((hyp, lam, rates), n) in enumerate(zip(filters, sizes)):
            am = self.augmented(hyp, rates)
            z = Z[oz:oz + n]
            P = ca.reshape(Pv[op:op + n * n], n, n)
            oz, op = oz + n, op + n * n
            inputs = [U[:, k], V]
            if lam is not None:
                inputs.append(ca.SX(lam))
            n_est = len(hyp.estimated)
            if n - ns - n_est > 0:  # each rate decays over the step by rd first (1: a random walk)
                d = ca.vertcat(ca.DM.ones(ns + n_est), *([rd] * (n - ns - n_est)))
                z, P = d * z, (d @ d.T) * P
            Q = ca.diag(ca.vertcat(Rw, q_gust, *([qd[k]] * n_est), *([qr[k]] * (n - ns - n_est))))
            z_post, P_post, _, r, S, ll = ekf_step_expressions(am, z, P, y, inputs, Ts, Q, ca.diag(Rv),
                                                                self.covariance_update)
            Ss.append(S)
            zs_post.append(z_post)
            Ps_post.append(ca.reshape(P_post, n * n, 1))
            res.append(r)
            lls.append(ll)
        loglik = ca.vertcat(*lls)
        p = bayes_update(ca.log(p_prior), loglik, floor)
        xhat, dh = bank_estimates(zs_post, p, ns)
        outs = [ca.vertcat(*zs_post), ca.vertcat(*Ps_post), p, xhat, ca.horzcat(*res), loglik]
        out_names = ["Z", "P", "p", "xhat", "R", "loglik"]
        if kind == "emmae":
            outs.append(dh)
            out_names.append("dhat")
        outs.append(ca.horzcat(*Ss))
        out_names.append("S")
        fname = self.name(kind, "bank")
        ins = [Z, Pv, p_prior, y, U, V, Ts, Rw, qd, Rv, floor] + ([sigma] if self.gusts else []) + (
            [qr, rd] if self.has_rates else [])
        names = (["Z_prev", "P_prev", "p_prior", "y", "U", "V", "Ts", "Rw", "qd", "Rv", "floor"]
                 + (["gust_rms"] if self.gusts else []) + (["qr", "rd"] if self.has_rates else []))
        fun = _dense_function(fname, ins, outs, names, out_names)
        doc = (f"one step of the {nf}-filter {kind.upper()} bank and the Bayes test, Eqs. (23)-(24)")
        return Entry(fname, fun, doc, "bank", unit=f"{kind}_bank")

    def _bank_estimates_entry(self, kind: str) -> Entry:
        """``<model>_<kind>_bank_estimates``: the bank's ``xhat`` (and EMMAE ``dhat``) of given
        stacked filter states and probabilities (:func:`bank_estimates`, as the bank computes
        them), for a bank driven alone that keeps its states after a failed update."""
        sizes = self.bank_sizes(kind)
        Z, p = _sym("Z", sum(sizes)), _sym("p", len(sizes))
        offsets = np.cumsum([0] + sizes)
        xhat, dh = bank_estimates([Z[offsets[k]:offsets[k + 1]] for k in range(len(sizes))], p, self.shared_states)
        outs, out_names = [xhat], ["xhat"]
        if kind == "emmae":
            outs.append(dh)
            out_names.append("dhat")
        fname = self.name(kind, "bank_estimates")
        return Entry(fname, _dense_function(fname, [Z, p], outs, ["Z", "p"], out_names),
                     f"{kind.upper()} bank estimates xhat and dhat of given filter states and probabilities",
                     "bank", unit=f"{kind}_bank")

    def _model_entries(self) -> list[Entry]:
        red, six = self.reduced, self.sixdof
        out = []
        n = self.name("coefficients")
        out.append(Entry(n, _dense_function(n, [red.x, red.u, red.V], [red.coefficients], ["x", "u", "V"], ["C"]),
                         "[C_L C_M C_N] of Eq. (6)", "model"))
        n = self.name("effectiveness")
        B = ca.jacobian(red.coefficients, red.u)
        out.append(Entry(n, _dense_function(n, [red.x, red.V], [ca.substitute(B, red.u, ca.SX.zeros(red.u.numel()))], ["x", "V"], ["B"]),
                         f"control effectiveness dC/du (3 x {red.u.numel()}), the allocator's B (Sec. XI)", "model"))
        ins = [six.s, six.u, six.thrust, six.wind, six.gust]
        names = ["s", "u", "thrust", "wind", "gust"]
        n = self.name("sixdof", "f")
        f6 = _dense_function(n, ins, [six.f], names, ["sdot"])
        out.append(Entry(n, f6, "6-DOF state derivative (wind and gust angular velocity in NED)", "sixdof"))
        n = self.name("sixdof", "airdata")
        out.append(Entry(n, _dense_function(n, [six.s, six.wind], [six.airdata, six.v_ned], ["s", "wind"], ["air", "v_ned"]),
                         "[V alpha beta] of a 6-DOF state in a wind, and its NED velocity", "sixdof"))
        if self.measurement != "paper":  # the simulated accelerometers of the vane-less set
            n = self.name("sixdof", "specific_force")
            out.append(Entry(n, _dense_function(n, [six.s, six.u, six.thrust, six.wind], [six.specific_force],
                                                ["s", "u", "thrust", "wind"], ["a"]),
                             "body specific force [m/s^2] of a 6-DOF state (accelerometers at the CG)", "sixdof"))
            y, V = _sym("y", len(self.output)), _sym("V", 1)
            n = self.name("state_from_measurement")
            out.append(Entry(n, _dense_function(n, [y, V], [state_from_measurement(self.aircraft, y, V, self.measurement)],
                                                ["y", "V"], ["x"]),
                             "a filter state whose measurement is y (the filters' start)", "model"))
        dt = ca.SX.sym("dt")
        held = [six.u, six.thrust, six.wind, six.gust]
        k1 = f6(six.s, *held)
        k2 = f6(six.s + dt / 2 * k1, *held)
        k3 = f6(six.s + dt / 2 * k2, *held)
        k4 = f6(six.s + dt * k3, *held)
        n = self.name("sixdof", "rk4")
        out.append(Entry(n, _dense_function(n, ins + [dt], [six.s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)], names + ["dt"], ["s_next"]),
                         "one RK4 step of the 6-DOF model (inputs held)", "sixdof"))
        n = self.name("sixdof", "euler")
        out.append(Entry(n, _dense_function(n, ins + [dt], [six.s + dt * k1], names + ["dt"], ["s_next"]),
                         "one explicit Euler step of the 6-DOF model (inputs held)", "sixdof"))
        return out

    @cached_property
    def entries(self) -> dict[str, Entry]:
        """All entries, in a fixed order (the order of the generated C)."""
        out: list[Entry] = self._model_entries()
        for h in self.emmae:
            out += self._hypothesis_entries(h, "emmae", with_ekf=True)
        if self.floats:  # the float filters' hypotheses: the same substitutions, with rate states
            for h in self.emmae[1:]:
                out += self._hypothesis_entries(h, "emmae", with_ekf=True, rates=True, label=FLOAT_LABEL)
        for h in self.second:
            out += self._hypothesis_entries(h, "second_fault", with_ekf=False)
        for h in self.mmae:
            out += self._hypothesis_entries(h, "mmae", with_ekf=True)
        for kind in ("emmae", "mmae"):
            bank = self._bank_entry(kind)
            out += [bank, self._bank_estimates_entry(kind)]
            out += self._step_entries(kind, bank.function)
        entries = {e.name: e for e in out}
        if len(entries) != len(out):  # the aircraft file's reserved names keep this from happening
            names = [e.name for e in out]
            raise ConfigurationError(f"generated function names collide: {sorted({n for n in names if names.count(n) > 1})}")
        return entries

    @cached_property
    def library_units(self) -> dict[str, list[str]]:
        """The entries' names by compiled library unit (:attr:`Entry.library_unit`), in entry order."""
        out: dict[str, list[str]] = {}
        for e in self.entries.values():
            out.setdefault(e.library_unit, []).append(e.name)
        return out

    def filter_names(self, kind: str = "emmae") -> list[str]:
        """One label per filter of a bank: ``nf``, the surface names (EMMAE; with ``floats`` then
        ``<surface>_float``) or ``<surface>@<lambda>`` (MMAE)."""
        if kind == "emmae":
            return ["nf"] + list(self.surfaces.names) + ([s + FLOAT_LABEL for s in self.surfaces.names] if self.floats else [])
        return ["nf"] + [f"{s}@{lam:.3g}" for s in self.surfaces for lam in self.mmae_levels]

    def surface_of(self, kind: str = "emmae") -> list:
        """Surface index of each filter of a bank (None for the no-fault filter)."""
        if kind == "emmae":
            return [None] + list(range(len(self.surfaces))) * (2 if self.floats else 1)
        return [None] + [i for i in range(len(self.surfaces)) for _ in self.mmae_levels]

    def step_builder(self, kind: str = "emmae") -> StepBuilder:
        """The builder of a bank's logic and step functions (its :attr:`StepBuilder.layout` names the state)."""
        self.entries  # builds them
        return self._steps[kind]

    def _step_entries(self, kind: str, bank: ca.Function) -> list[Entry]:
        x0 = None if self.measurement == "paper" else (
            lambda y, V: state_from_measurement(self.aircraft, y, V, self.measurement))
        lone = self.aircraft.lone_surfaces
        b = StepBuilder(kind, bank, self.bank_sizes(kind), self.surface_of(kind), len(self.surfaces),
                        limits=(self.aircraft.surface_min, self.aircraft.surface_max), n_y=len(self.output),
                        state_from_measurement=x0,
                        probed=[n in lone for n in self.surfaces.names],
                        servo=(self.aircraft.surface_tau, self.aircraft.surface_rate), n_gust=self.reduced.g.numel(),
                        meter=(self._ekf_entry(self.emmae[0], "emmae").function,
                               self.gust_noise) if self.gusts else None)
        self._steps[kind] = b
        K, unit = kind.upper(), f"{kind}_fdi"
        return [
            Entry(self.name(kind, "logic"), b.logic_function(self.name(kind, "logic")),
                  f"{K} logic: declaration, supervisor, second stage, second fault (Secs. VI.A, VII.A, IX, X)", "fdi", unit),
            Entry(self.name(kind, "init"), b.init_function(self.name(kind, "init")),
                  f"initial {K} FDI state from the settings", "fdi", unit),
            Entry(self.name(kind, "bank_start"), b.bank_start_function(self.name(kind, "bank_start")),
                  f"{K} bank states and covariances started from a measurement and the commands", "bank",
                  f"{kind}_bank"),
            Entry(self.name(kind, "bank_noise"), b.bank_noise_function(self.name(kind, "bank_noise")),
                  f"{K} bank process noise over a step, no surface declared (Q = intensity x dt)", "bank",
                  f"{kind}_bank"),
            Entry(self.name(kind, "step"), b.step_function(self.name(kind, "step")),
                  f"one {K} FDI step: input checks, bank, Bayes test and logic", "fdi", unit),
            Entry(self.name(kind, "excitation"), b.excitation_function(self.name(kind, "excitation")),
                  f"{K} supervisor excitation at time t (Sec. VII.A)", "fdi", unit),
        ]

    def function(self, name: str) -> ca.Function:
        """The CasADi function called ``name`` (full or without the model prefix)."""
        full = name if name.startswith(self.model_name + "_") else self.name(name)
        try:
            return self.entries[full].function
        except KeyError:
            raise KeyError(f"no generated function {full!r}; see Registry.entries") from None

    def bank_sizes(self, kind: str = "emmae") -> list[int]:
        """State dimension of each filter of a bank, in bank order."""
        return [self.augmented(h, r).z.numel() for h, _, r in self.bank_filters(kind)]
