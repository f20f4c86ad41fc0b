"""The FDI logic and the whole FDI step, written once as CasADi expressions.

Everything the EMMAE system decides after the filter bank -- declaration and
removal with dwell times (Sec. VI.A), the active supervisor's trigger,
release and adaptive excitation (Sec. VII.A), the second filtering stage
(Sec. IX) and the first-fault / frozen-estimate switch of Sec. X -- is the
generated function ``<model>_<kind>_logic``.  ``<model>_<kind>_step`` wraps
the bank (``<model>_<kind>_bank``) and the logic with the input checks and
the sample bookkeeping (first sample, missing samples, long gaps,
non-finite updates), so a binding only copies its inputs in, calls the step
and acts on its ``status``: 1, commit ``state_next``; otherwise keep the
state and add one to its ``skipped`` entry.  The Python
:class:`emmae.fdi.EmmaeFdi` and the C library (:class:`emmae.fdi.CompiledFdi`)
are two bindings of these same generated functions, and so agree by
construction.

The FDI state is one flat vector whose blocks :func:`state_layout` names.
Booleans are stored as 0.0 / 1.0, the first-fault index as a number (-1: none).

Step status (output ``status``): 1 the sample was processed, 0 it was
skipped (non-finite input, airspeed below ``V_min`` or above ``V_max``, or a bank update that
would not be finite), -2 the time stamp does not increase; ``reason`` says
which case it was (:data:`REASONS`).  A skipped sample
leaves the state as it was (its estimates included) and is counted in
``skipped``; ``state_next`` is meaningful only with status 1 (leaving the
choice to the binding saves the step a select on every state entry).
Events (output ``event``, one per surface): 1 declared, -1 removed, 0 none;
``event_role`` 1 for the first fault (a declaration with no other fault declared, the
removal of the isolated first fault, or of the only declared one), 0 second;
``event_dhat`` the estimate at that moment [rad].
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from emmae.models.actuators import servo_step
from emmae.models.errors import ConfigurationError
from emmae.models.layout import Blocks
from emmae.models.units import DEG

from .fdi_settings import settings_names

#: Largest finite double: ``fabs(x) <= DBL_MAX`` is false exactly for NaN and +-Inf.
DBL_MAX = float(np.finfo(float).max)
DBL_MIN = float(np.finfo(float).tiny)

STATUS_PROCESSED, STATUS_SKIPPED, STATUS_TIME = 1, 0, -2

#: What happened to a sample (the step's ``reason`` output), by code.
REASONS = {
    1: "processed",
    2: "processed after a gap, bridged by one prediction",
    3: "re-initialized the filter states after a gap longer than max_gap",
    4: "first sample",
    -1: "skipped: a non-finite value",
    -2: "skipped: airspeed below V_min or above V_max",
    -3: "skipped: the update would not be finite",
    -4: "skipped: the time stamp does not increase",
}

#: Blocks of the logic state (a part of the FDI state).
LOGIC_BLOCKS = ("sp", "filtered", "lowpass", "above", "below", "ex_above", "ex_below", "declared", "excited",
                "first", "frozen", "held")


def logic_layout(n_surf: int) -> Blocks:
    """Blocks of the logic state: surface probabilities ``sp``, second-stage ``filtered`` and
    ``lowpass`` (no fault first), dwell accumulators [s], flags, first-fault index and frozen estimate [rad],
    and the held estimate of each declared surface [rad] (NaN when not declared)."""
    N = n_surf
    sizes = dict(sp=N, filtered=N + 1, lowpass=N + 1, above=N, below=N, ex_above=N, ex_below=N, declared=N,
                 excited=N, first=1, frozen=1, held=N)
    return Blocks("logic", tuple((b, sizes[b]) for b in LOGIC_BLOCKS))


def state_layout(sizes, n_surf: int, n_x: int = 5, meter: int = 0, n_gust: int = 0) -> Blocks:
    """Blocks of the whole FDI state of a bank with filter state sizes ``sizes``.

    ``Z``/``P`` stacked corrected filter states and covariances (column-major),
    ``p`` probabilities, ``xhat`` probability-weighted state estimate,
    ``dhat`` the surface filters' deflection estimates [rad], ``estimate`` the best
    estimate of each surface [rad] (the frozen value for the first fault), ``servo`` the
    modelled healthy deflection of each surface at the last sample [rad] (the servo model's
    state, :meth:`StepBuilder.servo_deflections`), the logic blocks,
    ``t_last`` [s] and ``V_last`` [m/s] of the last processed sample, ``started``,
    ``pending`` (the deflection states await the first commands) and the
    ``skipped`` count; with a turbulence meter of ``meter`` states (``gust_meter``),
    also its state ``Zm``, covariance ``Pm``, the mean squares ``gust_ms`` of its
    ``n_gust`` gust estimates [rad^2/s^2] and the time ``gust_t`` they have averaged [s].
    """
    nz, npp = sum(sizes), sum(n * n for n in sizes)
    head = (("Z", nz), ("P", npp), ("p", len(sizes)), ("xhat", n_x), ("dhat", n_surf), ("estimate", n_surf),
            ("servo", n_surf))
    if meter:
        head += (("Zm", meter), ("Pm", meter * meter), ("gust_ms", n_gust), ("gust_t", 1))
    tail = (("t_last", 1), ("V_last", 1), ("started", 1), ("pending", 1), ("skipped", 1))
    return Blocks("state", head + logic_layout(n_surf).blocks + tail)


def _finite(x):
    return ca.fabs(x) <= DBL_MAX


def _all(conds):
    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_and(out, c)
    return out


def _pick_first(cases, default):
    """The value of the first (condition, value) pair whose condition holds, else ``default``."""
    out = ca.SX(default)
    for cond, value in reversed(cases):
        out = ca.if_else(cond, value, out)
    return out


def carried(s: dict, first, declared, N: int) -> list:
    """Which surfaces the no-fault filter flies at their held estimate: with second-fault
    release on (``second_release`` and ``second_fault``), every declared surface other than
    the isolated first fault.  The no-fault filter then stands for "the first fault has
    cleared, the others persist", so that clearing stays detectable (Sec. X has no filter
    for it)."""
    on = _all([s["second_release"] != 0, s["second_fault"] != 0, first >= 0])
    return [_all([on, declared[i] != 0, first != i]) for i in range(N)]


def _pick(index, values, default):
    """values[index] for a symbolic integer index (``default`` when it matches none); NaN-safe."""
    out = default
    for j in reversed(range(len(values))):
        out = ca.if_else(index == j, values[j], out)
    return out


class LogicExpressions:
    """The logic of one step, as expressions of the logic state, probabilities and estimates.

    Parameters
    ----------
    kind : {"emmae", "mmae"}
    surface_of : list of int or None
        Surface index of each filter (None for the no-fault filter).
    settings : dict of SX
        The settings vector's entries by name (:func:`emmae.codegen.fdi_settings.settings_names`).
    """

    def __init__(self, kind: str, surface_of, settings: dict):
        self.kind, self.surface_of, self.s = kind, list(surface_of), settings
        self.N = max(i for i in surface_of if i is not None) + 1
        #: The filters of each surface, in bank order (EMMAE: its own filter, then with a
        #: registry's ``floats`` its float filter).
        self.filters_of = [[k for k, j in enumerate(self.surface_of) if j == i] for i in range(self.N)]

    def own_probabilities(self, p):
        """P(surface i failed) as its own filters say: the sum of their probabilities (EMMAE: p_i,
        or with float filters p_i + p_i,float)."""
        return [sum((p[k] for k in ks[1:]), p[ks[0]]) for ks in self.filters_of]

    def surface_probabilities(self, p):
        """P(surface i failed): the EMMAE filters' of surface i, or the MMAE levels of surface i summed."""
        if self.kind == "emmae":
            return self.own_probabilities(p)
        sp = [ca.SX(0)] * self.N
        for k, i in enumerate(self.surface_of):
            if i is not None:
                sp[i] = sp[i] + p[k]
        return sp

    def __call__(self, L: dict, p, dhat, dt):
        """One logic update (Secs. VI.A, VII.A, IX, X).

        Returns (L_next, event, role, event_dhat, p_next, moved): ``p_next`` is ``p``
        except at a hand-over with second-fault release, where the no-fault filter's
        hypothesis ("the first fault cleared, lo persists") becomes filter lo's: their
        probabilities swap and ``moved`` is lo (else -1), for the step to move the
        no-fault filter's state estimate into filter lo."""
        s, N = self.s, self.N
        second_fault = s["second_fault"] if self.kind == "emmae" else ca.SX(0)
        thr, rthr = s["declare_threshold"], s["remove_threshold"]
        p0 = p[0]
        own = self.own_probabilities(p)
        sp = list(own) if self.kind == "emmae" else self.surface_probabilities(p)
        first, frozen = L["first"], L["frozen"]
        dh = [dhat[i] for i in range(N)]
        held = [L["held"][i] for i in range(N)]
        if self.kind == "emmae":
            # Sec. X: with fault i isolated, every filter but the no-fault one contains i;
            # a carried second fault is in the no-fault filter too
            has_first = first >= 0
            carry = carried(s, first, L["declared"], N)
            sp = [ca.if_else(first == i, 1.0 - p0, ca.if_else(carry[i], sp[i] + p0, sp[i])) for i in range(N)]
            p_first = _pick(first, own, ca.SX(0))
            # "i alone" still dominant: keep tracking the estimate that is frozen
            frozen = ca.if_else(ca.logic_and(has_first, p_first > thr), _pick(first, dh, frozen), frozen)

        # declaration and removal with dwell times, Sec. VI.A
        dec = [L["declared"][i] for i in range(N)]
        removed_first = ca.SX(0)
        above, below = [], []
        event, role, ev_dhat = [], [], []
        for i in range(N):
            # a declared fault waiting to be confirmed as the first fault counts the time its own
            # filter dominates less the time it does not, so a float's dips do not restart it
            pending = _all([second_fault, dec[i], L["first"] < 0])
            a_i = ca.if_else(sp[i] > thr, L["above"][i] + dt,
                             _decayed(L["above"][i], dt, ca.if_else(pending, 1.0, s["dwell_decay"])))
            b_i = ca.if_else(sp[i] < rthr, L["below"][i] + dt, _decayed(L["below"][i], dt, s["dwell_decay"]))
            do_decl = _all([ca.logic_not(dec[i]), a_i >= s["declare_dwell"], sp[i] > thr])
            do_rem = _all([dec[i], b_i >= s["remove_dwell"], sp[i] < rthr])
            above.append(ca.if_else(ca.logic_and(pending, do_rem), 0, a_i))
            below.append(b_i)
            none_first = first < 0
            any_dec = _all([ca.logic_not(d) for d in dec])  # "no surface declared"
            is_first = first == i
            role_decl = ca.logic_and(none_first, any_dec)
            # a removal is the first fault's when it is the isolated first fault, or when no first
            # fault is isolated and no other surface is declared
            others = _all([ca.logic_not(dec[j]) for j in range(N) if j != i]) if N > 1 else ca.SX(1)
            role_rem = ca.logic_or(is_first, ca.logic_and(none_first, others))
            ed_rem = ca.if_else(is_first, frozen, dh[i])
            # flags are 0.0 / 1.0: boolean algebra instead of selects (do_decl and do_rem exclude each other)
            event.append(do_decl - do_rem)
            role.append(ca.logic_or(ca.logic_and(do_decl, role_decl), ca.logic_and(do_rem, role_rem)))
            ev_dhat.append(ca.if_else(do_decl, dh[i], ed_rem))
            if self.kind == "emmae":
                # held: the estimate at declaration, tracked while the surface's own filter dominates
                track = ca.logic_or(do_decl, ca.logic_and(dec[i], own[i] > thr))
                held[i] = ca.if_else(track, dh[i], held[i])
            dec[i] = ca.logic_or(do_decl, ca.logic_and(dec[i], ca.logic_not(do_rem)))
            held[i] = ca.if_else(dec[i], held[i], np.nan)
            # a first fault freezes its estimate once its own filter has confirmed it, at a sample where
            # it dominates (at its declaration with first_confirm 0; a first fault removed at this
            # sample is handed over below) ...
            confirmed = ca.logic_and(sp[i] > thr, a_i >= s["declare_dwell"] + s["first_confirm"])
            take = _all([dec[i], second_fault, none_first, confirmed,
                         ca.logic_or(do_decl, ca.logic_not(removed_first))])
            repl = ca.logic_and(do_rem, is_first)
            removed_first = ca.logic_or(removed_first, repl)
            first = ca.if_else(take, i, ca.if_else(repl, -1, first))
            frozen = ca.if_else(take, dh[i], ca.if_else(repl, np.nan, frozen))
        # ... and its removal, once this sample's removals are done, hands the role to the
        # lowest-numbered fault still declared (unless a fault declared at this sample took it)
        lo, lo_d = ca.SX(-1), ca.SX(np.nan)
        release = s["second_release"] != 0
        for j in reversed(range(N)):
            lo = ca.if_else(dec[j], j, lo)
            lo_d = ca.if_else(dec[j], ca.if_else(release, held[j], dh[j]), lo_d)
        hand = _all([removed_first, first < 0, second_fault, lo >= 0])
        first = ca.if_else(hand, lo, first)
        frozen = ca.if_else(hand, lo_d, frozen)
        # with release, the no-fault filter meant "the first fault cleared, lo persists": that is
        # what filter lo means from now on, so the two swap their probabilities (lo's own filters
        # share the no-fault filter's in the proportion they had)
        swap = ca.logic_and(hand, release) if self.kind == "emmae" else ca.SX(0)
        p_next = [p[k] for k in range(p.numel())]
        if self.kind == "emmae":
            p_next[0] = ca.if_else(swap, _pick(lo, own, p0), p0)
            for j, ks in enumerate(self.filters_of):
                for k in ks:
                    p_next[k] = ca.if_else(ca.logic_and(swap, lo == j), p0 if len(ks) == 1 else p0 * p[k] / own[j], p[k])
        moved = ca.if_else(swap, lo, -1)

        # active supervisor, Sec. VII.A
        # (the dwell accumulators run whether or not it is enabled; only an enabled one excites)
        en = s["supervisor"]
        ea_n, eb_n, ex_n = [], [], []
        for i in range(N):
            up = sp[i] > s["trigger"]
            ea = ca.if_else(up, L["ex_above"][i] + dt, 0)
            eb = ca.if_else(up, 0, L["ex_below"][i] + dt)
            start = ca.logic_or(L["excited"][i], ea >= s["trigger_dwell"])
            ex = ca.logic_and(en, ca.logic_and(start, ca.logic_not(eb >= s["release_dwell"])))
            ea_n.append(ea)
            eb_n.append(eb)
            ex_n.append(ex)

        # second filtering stage, Sec. IX: first-order low-pass, then hysteresis
        a = ca.if_else(dt > 0, dt / (1.0 / ((2 * np.pi) * s["cutoff"]) + dt), 1.0)
        lp_in = [p0] + sp
        lp, fl = [], []
        for k in range(N + 1):
            x = L["lowpass"][k]
            x = x + a * (lp_in[k] - x)
            lp.append(x)
            fl.append(ca.logic_or(x > s["high"], ca.logic_and(L["filtered"][k], ca.logic_not(x < s["low"]))))

        L_next = dict(sp=ca.vertcat(*sp), filtered=ca.vertcat(*fl), lowpass=ca.vertcat(*lp),
                      above=ca.vertcat(*above), below=ca.vertcat(*below), ex_above=ca.vertcat(*ea_n),
                      ex_below=ca.vertcat(*eb_n), declared=ca.vertcat(*dec), excited=ca.vertcat(*ex_n),
                      first=first, frozen=frozen, held=ca.vertcat(*held))
        return L_next, ca.vertcat(*event), ca.vertcat(*role), ca.vertcat(*ev_dhat), ca.vertcat(*p_next), moved


def _decayed(dwell, dt, decay):
    """A dwell [s] after a sample on the wrong side of its threshold: 0 (restart) when ``decay`` is 0,
    else ``decay`` x dt less, not below 0."""
    return ca.if_else(decay > 0, ca.fmax(dwell - decay * dt, 0), 0)


def excitation_expression(sp, excited, t, s: dict, probed=(), declared=None):
    """Supervisor's excitation [rad] on each surface at time ``t``, Sec. VII.A:
    {base + gain (1 - p_i)} deg x cos(2 pi f_i t) on every excited surface, with
    f_i = f (1 + spread i) (``spread`` 0: the paper's one signal for all; declared_spread in
    place of spread while a surface is ``declared``, where it is > 0); declared_deg
    replaces the amplitude while surface i is ``declared`` or its p_i is above the
    declaration threshold, declared_hz times the same factor the frequency while it is declared,
    each where it is > 0 (0, the paper's: no change); plus,
    on each surface whose ``probed`` entry is true (the aircraft's lone surfaces),
    the continuous probe probe_deg x sin(2 pi probe_hz t), excited or not.  Nothing
    without the supervisor."""
    out = []
    spread = s["spread"]
    if declared is not None:
        any_declared = declared[0]
        for i in range(1, sp.numel()):
            any_declared = ca.logic_or(any_declared, declared[i])
        spread = ca.if_else(ca.logic_and(any_declared, s["declared_spread"] > 0), s["declared_spread"], spread)
    for i in range(sp.numel()):
        f = s["frequency"]
        if declared is not None:
            f = ca.if_else(ca.logic_and(declared[i], s["declared_hz"] > 0), s["declared_hz"], f)
        c = ca.cos((2 * np.pi) * (f * (1 + spread * i)) * t)
        a = s["base_deg"] + s["gain_deg"] * (1.0 - sp[i])
        if declared is not None:
            suspect = ca.logic_or(declared[i], sp[i] > s["declare_threshold"])
            a = ca.if_else(ca.logic_and(suspect, s["declared_deg"] > 0), s["declared_deg"], a)
        amp = a * DEG * c
        exc = ca.if_else(excited[i], amp, 0)
        if i < len(probed) and probed[i]:
            exc = exc + s["probe_deg"] * DEG * ca.sin((2 * np.pi) * s["probe_hz"] * t)
        out.append(ca.if_else(s["supervisor"], exc, 0))
    return ca.vertcat(*out)


class StepBuilder:
    """Generated functions of one bank kind: ``logic``, ``init``, ``step`` and ``excitation``.

    Parameters
    ----------
    kind : {"emmae", "mmae"}
    bank : casadi.Function
        ``<model>_<kind>_bank`` (inlined into the step).
    sizes : list of int
        State size of each filter: the shared states (x and the gusts, if any), then for a
        fault filter its deflection and, with the registry's rate states, the deflection's rate.
    surface_of : list of int or None
        Surface index of each filter (None: the no-fault filter).
    n_surf : int
    limits : (array, array), optional
        Surface position limits [rad]: commands enter the filters clipped to them (a surface
        cannot go further, and one wild command must not look like a fault).
    n_y : int
        Size of the measurement.
    state_from_measurement : callable (y, V) -> x, optional
        The filter state a measurement starts the filters at (default x = y, the paper's set).
    probed : sequence of bool, optional
        Per surface: probed continuously by the supervisor (``supervisor.probe_deg``), the
        aircraft's :attr:`~emmae.models.Aircraft.lone_surfaces` (default: none).
    servo : (array, array), optional
        Per surface: the servo's first-order time constant [s] and rate limit [rad/s] (the
        aircraft file's ``tau`` and ``rate_deg_s``), for the ``servo_model`` setting.  Without
        them the servo model passes the commands through.
    n_gust : int
        Number of rotational-gust states each filter has after x (0, or 3 for a registry with
        ``gusts``): they start at 0 with the variance ``gust_rms`` ^ 2.
    meter : (casadi.Function, callable), optional
        With gust states: the no-fault filter's EKF cycle (``<model>_nf_ekf``) and the gusts'
        per-step process noise as a function of their RMS, the step and the airspeed
        (:meth:`Registry.gust_noise`), for the turbulence meter (``gust_meter``, :meth:`meter_update`).
    """

    def __init__(self, kind, bank: ca.Function, sizes, surface_of, n_surf: int, limits=None, n_y: int = 5,
                 state_from_measurement=None, probed=(), servo=None, n_gust: int = 0, meter=None):
        self.kind, self.bank, self.sizes, self.surface_of, self.N = kind, bank, list(sizes), list(surface_of), n_surf
        self.n_gust = int(n_gust)
        if meter is not None and not self.n_gust:
            raise ConfigurationError("a turbulence meter needs filters with gust states (n_gust > 0)")
        self.meter = meter
        self.n_shared = 5 + self.n_gust  # states every filter has before its deflection state
        if servo is not None:
            tau, rate = (np.asarray(v, float).reshape(-1) for v in servo)
            if tau.size != n_surf or rate.size != n_surf or not (np.all(tau > 0) and np.all(rate > 0)):
                raise ConfigurationError(f"servo must give a positive time constant and rate limit for each of the {n_surf} "
                                 f"surfaces, got {tau!r}, {rate!r}")
            servo = (tau, rate)
        self.servo = servo
        self.probed = tuple(bool(b) for b in probed)
        if len(self.probed) not in (0, n_surf):
            raise ConfigurationError(f"probed must have one entry per surface ({n_surf}), got {len(self.probed)}")
        self.n_y = n_y
        self._x0 = state_from_measurement
        self.limits = None if limits is None else (np.asarray(limits[0], float), np.asarray(limits[1], float))
        self.layout = state_layout(self.sizes, n_surf, meter=self.sizes[0] if meter is not None else 0,
                                   n_gust=self.n_gust)
        self.logic_layout = logic_layout(n_surf)
        self.names = settings_names()
        self.settings = ca.SX.sym("settings", len(self.names))
        self.S = {n: self.settings[i] for i, n in enumerate(self.names)}
        self.logic = LogicExpressions(kind, self.surface_of, self.S)
        #: Whether the bank has float filters (a second filter for some surface, EMMAE).
        self.floats = kind == "emmae" and any(len(ks) > 1 for ks in self.logic.filters_of)

    # -------------------------------------------------------------- pieces
    def _start(self, y, V):
        """The filter state a measurement y (at airspeed V) starts the filters at."""
        return y if self._x0 is None else self._x0(y, V)

    def _init_Z(self, x0, u):
        """Filter states from a measurement's state ``x0``; deflection states at the commands [rad],
        their rate states (a registry's ``rates``) at 0."""
        parts = []
        for k, n in enumerate(self.sizes):
            parts += [x0, ca.SX.zeros(self.n_gust)]
            if n > self.n_shared:
                parts += [u[self.surface_of[k]], ca.SX.zeros(n - self.n_shared - 1)]
        return ca.vertcat(*parts)

    def _with_deflections(self, Z, u, cond):
        """Z with each surface filter's deflection state set to its command, and its rate state
        (a registry's ``rates``) to 0, where ``cond`` holds."""
        parts, o = [], 0
        for k, n in enumerate(self.sizes):
            parts.append(Z[o:o + self.n_shared])
            if n > self.n_shared:
                parts.append(ca.if_else(cond, u[self.surface_of[k]], Z[o + self.n_shared]))
                parts += [ca.if_else(cond, 0, Z[o + j]) for j in range(self.n_shared + 1, n)]
            o += n
        return ca.vertcat(*parts)

    def _lower_sum(self, Pv, sizes=None):
        """Sum of the lower triangles of the stacked covariances (of filters with state sizes
        ``sizes``, default the bank's; the upper ones are the same entries)."""
        terms, o = [], 0
        for n in self.sizes if sizes is None else sizes:
            terms += [Pv[o + j * n + i] for j in range(n) for i in range(j, n)]
            o += n * n
        return sum(terms[1:], terms[0])

    def _reinit_P(self, cond, Pv, sizes=None, gust_sd=None):
        """The stacked covariances (of filters with state sizes ``sizes``, default the bank's): P0
        where ``cond`` holds, else ``Pv``; one select per entry of each lower triangle, the upper
        triangle the same entries (the covariances are symmetric).  The gust states' P0 is
        ``gust_sd`` ^ 2 (default ``gust_rms`` ^ 2)."""
        s, parts, o = self.S, [], 0
        if gust_sd is None:
            gust_sd = [s[f"gust_rms_{i}"] for i in range(self.n_gust)]
        for n in self.sizes if sizes is None else sizes:
            M = [[None] * n for _ in range(n)]
            for j in range(n):
                for i in range(j, n):
                    v = Pv[o + j * n + i]
                    if i == j:
                        p0 = (s["P0_state"] if i < 5 else gust_sd[i - 5] ** 2 if i < self.n_shared
                              else s["P0_delta"] if i == self.n_shared else s["P0_rate"])
                        M[i][j] = ca.if_else(cond, p0, v)
                    else:
                        M[i][j] = M[j][i] = ca.if_else(cond, 0, v)
            parts += [M[i][j] for j in range(n) for i in range(n)]
            o += n * n
        return ca.vertcat(*parts)

    def gust_sigma(self, X):
        """The gusts' RMS the filters assume over a step from state ``X`` [rad/s]: ``gust_rms``, or
        with ``gust_meter`` the meter's turbulence level lambda times ``gust_rms``, where

            lambda^2 = sum_k (ms_k - floor_k^2) / sum_k (gain_k rms_k)^2,  0 <= lambda <= 1,

        the least-squares level of the mean squares ms_k of the meter's gust estimates at the last
        sample (``gust_ms``) over their calm-air floors (``gust_meter_floor``) and the part
        ``gust_meter_gain`` of each axis's RMS they carry: the Dryden spectra of the three rotational
        gusts all scale with the one turbulence intensity, so the axes share one level, set mostly
        by the one the meter sees best (roll)."""
        s = self.S
        cap = [s[f"gust_rms_{i}"] for i in range(self.n_gust)]
        if self.meter is None:
            return ca.vertcat(*cap)
        excess = sum(X["gust_ms"][i] - s[f"gust_meter_floor_{i}"] ** 2 for i in range(self.n_gust))
        scale = sum((s[f"gust_meter_gain_{i}"] * cap[i]) ** 2 for i in range(self.n_gust))
        level = ca.if_else(scale > 0, ca.fmin(ca.sqrt(ca.fmax(excess, 0) / ca.fmax(scale, DBL_MIN)), 1), 0)
        on = s["gust_meter"] != 0
        return ca.vertcat(*[ca.if_else(on, level * cap[i], cap[i]) for i in range(self.n_gust)])

    def gust_sigma_function(self) -> ca.Function:
        """:meth:`gust_sigma` as a function of the FDI state and the settings vector (inputs
        ``state``, ``settings``; output ``gust_sigma`` [rad/s])."""
        x = ca.SX.sym("state", len(self.layout))
        return ca.Function("gust_sigma", [x, self.settings], [self.gust_sigma(self.layout.split(x))],
                           ["state", "settings"], ["gust_sigma"])

    def meter_update(self, X, y, u, dt, reinit, x0):
        """The turbulence meter over one step: (Zm, Pm, gust_ms, gust_t) of the next state.

        The meter is the no-fault filter with the gust states at the fixed RMS ``gust_rms``
        (its own state and covariance, outside the Bayes test), fed the healthy deflections
        ``u``.  ``gust_ms`` averages the squares of its gust estimates g over the time
        ``gust_t`` averaged so far, then over the last ``gust_meter_tau``:

            ms <- ms + a (g^2 - ms),  a = dt / (min(gust_t, tau) + dt),

        the mean of every sample while gust_t < tau (so the level is the flight's within
        seconds of the start, whatever the initial value), a first-order low-pass of time
        constant tau after.  Both hold while a surface is suspected or declared (a surface
        probability above the supervisor's ``trigger`` at the last sample: the no-fault model
        is then not the flight's, and a fault's first moments, a large float's above all, would
        read as strong gusts) and over a re-initialization (``reinit``: the first sample, a long
        gap), where the meter restarts at the measurement's state ``x0``."""
        ekf, gust_noise = self.meter
        s, n, ng = self.S, self.sizes[0], self.n_gust
        V = X["V_last"]
        sig = ca.vertcat(*[s[f"gust_rms_{i}"] for i in range(ng)])
        Q = ca.diag(ca.vertcat(*[s[f"Rw_{i}"] * dt for i in range(5)], gust_noise(sig, dt, V)))
        out = ekf.call({"z": X["Zm"], "P": ca.reshape(X["Pm"], n, n), "y": y, "u": u, "V": V, "Ts": dt, "Q": Q,
                        "Rv": ca.diag(ca.vertcat(*[s[f"Rv_{i}"] for i in range(self.n_y)]))})
        zm = ca.if_else(reinit, ca.vertcat(x0, ca.SX.zeros(ng)), out["z_post"])
        Pm = self._reinit_P(reinit, ca.reshape(out["P_post"], n * n, 1), [n])
        g = out["z_post"][5:5 + ng]
        elapsed = X["gust_t"]
        a = dt / (ca.fmin(elapsed, s["gust_meter_tau"]) + dt)
        calm = _all([ca.logic_and(X["declared"][i] == 0, X["sp"][i] <= s["trigger"]) for i in range(self.N)])
        hold = ca.logic_or(reinit, ca.logic_not(calm))
        ms = X["gust_ms"]
        ms_next = ca.vertcat(*[ca.if_else(hold, ms[i], ms[i] + a * (g[i] ** 2 - ms[i])) for i in range(ng)])
        return zm, Pm, ms_next, ca.if_else(hold, elapsed, elapsed + dt), out["z_post"], out["P_post"]

    def _moved(self, Z, moved, value):
        """Z with the no-fault filter's state copied into the filter of surface ``moved`` and
        that filter's deflection state set to ``value`` [rad]; unchanged when ``moved`` is -1.
        The filter keeps its covariance: what its old hypothesis got wrong is the estimate
        (tried: copying the no-fault covariance too, 350 operations a step more, made no
        difference to the events)."""
        nz = self.sizes[0]
        zs, oz = [Z[:nz]], nz
        for k, n in enumerate(self.sizes[1:], start=1):
            cond = moved == self.surface_of[k]
            zs += [ca.if_else(cond, Z[j], Z[oz + j]) for j in range(nz)]
            # the deflection at ``value``, its rate (a registry's ``rates``) at 0
            zs += [ca.if_else(cond, value if j == nz else 0, Z[oz + j]) for j in range(nz, n)]
            oz += n
        return ca.vertcat(*zs)

    def _mixed(self, Z, p, dt):
        """Z with each filter's state mean (its first five entries) mixed with the others', as the
        IMM estimator's interaction step does: with eps = ``mixing_rate`` dt the probability of
        leaving a hypothesis at this step (shared equally by the others, e = eps / (n - 1)),
        filter k's mean becomes

            x_k <- ((1 - eps) p_k x_k + e (sum_j p_j x_j - p_k x_k)) / c_k,
            c_k = (1 - eps) p_k + e (sum_j p_j - p_k),

        so a filter near the floor takes mostly the others' mean and a dominant one keeps its
        own.  Deflection states and covariances are not mixed.  Unchanged when eps is 0."""
        n = len(self.sizes)
        if n < 2:
            return Z
        eps = ca.fmin(ca.fmax(self.S["mixing_rate"] * dt, 0), 0.5)
        e = eps / (n - 1)
        offs = np.cumsum([0] + self.sizes[:-1])
        xs = [Z[o:o + 5] for o in offs]
        total = sum((p[k] * xs[k] for k in range(1, n)), p[0] * xs[0])
        p_sum = ca.sum1(p[:n])
        parts = []
        for k, (o, size) in enumerate(zip(offs, self.sizes)):
            c = (1 - eps) * p[k] + e * (p_sum - p[k])
            mixed = ((1 - eps) * p[k] * xs[k] + e * (total - p[k] * xs[k])) / c
            parts.append(ca.if_else(eps > 0, mixed, xs[k]))
            if size > 5:
                parts.append(Z[o + 5:o + size])
        return ca.vertcat(*parts)

    def _initial_state(self):
        """The state of a new FDI: no sample yet, all probability on no fault (within the floor)."""
        lay, s, N, nf = self.layout, self.S, self.N, len(self.sizes)
        fl = s["floor_value"]
        parts = {b: ca.SX.zeros(n) for b, n in lay.blocks}
        parts["p"] = ca.vertcat(1 - (nf - 1) * fl, *([fl] * (nf - 1)))
        parts["dhat"] = ca.SX(np.full(N, np.nan))
        parts["estimate"] = ca.SX(np.full(N, np.nan))
        parts["filtered"] = ca.vertcat(1.0, ca.SX.zeros(N))
        parts["lowpass"] = ca.vertcat(1.0, ca.SX.zeros(N))
        parts["first"] = ca.SX(-1)
        parts["frozen"] = ca.SX(np.nan)
        parts["held"] = ca.SX(np.full(N, np.nan))
        if self.meter is not None:  # until its first average, the meter's level is 1
            parts["gust_ms"] = ca.vertcat(*[(s[f"gust_meter_gain_{i}"] * s[f"gust_rms_{i}"]) ** 2
                                            + s[f"gust_meter_floor_{i}"] ** 2 for i in range(self.n_gust)])
        return lay.join(parts)

    def _bank_inputs_U(self, u_prev, X):
        """Inputs fed to each filter (column k for filter k): the commands, except that with a
        first fault i isolated every filter but the no-fault one and filter i gets its frozen
        estimate in place of u_i (Sec. X), and the no-fault filter gets the held estimate of
        each :func:`carried` second fault."""
        nf, cols, first = len(self.sizes), [], X["first"]
        frozen_in = [ca.if_else(first == i, X["frozen"], u_prev[i]) for i in range(self.N)]
        carry = carried(self.S, first, X["declared"], self.N) if self.kind == "emmae" else [None] * self.N
        nf_in = [u_prev[i] if c is None else ca.if_else(c, X["held"][i], u_prev[i]) for i, c in enumerate(carry)]
        for k in range(nf):
            col = []
            for i in range(self.N):
                if self.kind != "emmae":
                    col.append(u_prev[i])
                elif k == 0:
                    col.append(nf_in[i])
                else:
                    col.append(frozen_in[i] if self.surface_of[k] != i else u_prev[i])
            cols.append(ca.vertcat(*col))
        return ca.horzcat(*cols)

    # ------------------------------------------------------------ functions
    def logic_function(self, name: str) -> ca.Function:
        L = ca.SX.sym("L", len(self.logic_layout))
        nf = len(self.sizes)
        p, dhat, dt = ca.SX.sym("p", nf), ca.SX.sym("dhat", self.N), ca.SX.sym("dt")
        L_next, ev, role, evd, p_next, moved = self.logic(self.logic_layout.split(L), p, dhat, dt)
        return ca.Function(name, [L, p, dhat, dt, self.settings],
                           [ca.densify(o) for o in [self.logic_layout.join(L_next), ev, role, evd, p_next, moved]],
                           ["L", "p", "dhat", "dt", "settings"],
                           ["L_next", "event", "event_role", "event_dhat", "p_next", "moved"])

    def init_function(self, name: str) -> ca.Function:
        return ca.Function(name, [self.settings], [ca.densify(self._initial_state())], ["settings"], ["state"])

    def bank_start_function(self, name: str) -> ca.Function:
        """``<model>_<kind>_bank_start``: a bank's states and covariances started from one
        measurement y (at airspeed V [m/s], which the vane-less set needs) with each deflection
        state at its command u [rad] at once and its rate at 0, and P0 with the gusts' at
        ``gust_rms`` (the step's own :meth:`_start`, :meth:`_init_Z` and :meth:`_reinit_P`, for a
        bank driven alone, :class:`emmae.fdi.FilterBank`; the step itself starts its deflection
        states one sample later, at the first commands)."""
        y, V, u = ca.SX.sym("y", self.n_y), ca.SX.sym("V"), ca.SX.sym("u", self.N)
        Z = self._init_Z(self._start(y, V), u)
        P = self._reinit_P(ca.SX(1), ca.SX.zeros(sum(n * n for n in self.sizes)))
        return ca.Function(name, [y, V, u, self.settings], [ca.densify(Z), ca.densify(P)],
                           ["y", "V", "u", "settings"], ["Z", "P"])

    def bank_noise_function(self, name: str) -> ca.Function:
        """``<model>_<kind>_bank_noise``: the bank's process-noise inputs over a step of ``dt`` [s]
        with no surface declared (the step's own :meth:`_noise`), for a bank driven alone,
        :class:`emmae.fdi.FilterBank`; only those the bank takes."""
        dt = ca.SX.sym("dt")
        noise = self._noise(None, dt)
        names = [n for n in self.bank.name_in() if n in noise]
        return ca.Function(name, [dt, self.settings], [ca.densify(noise[n]) for n in names], ["dt", "settings"], names)

    def excitation_function(self, name: str) -> ca.Function:
        x, t = ca.SX.sym("state", len(self.layout)), ca.SX.sym("t")
        X = self.layout.split(x)
        return ca.Function(name, [x, t, self.settings], [ca.densify(excitation_expression(
                               X["sp"], X["excited"], t, self.S, self.probed, X["declared"]))],
                           ["state", "t", "settings"], ["excitation"])

    STEP_INPUTS = ("state", "t", "y", "V", "u_prev", "settings")
    STEP_OUTPUTS = ("state_next", "status", "reason", "n_events", "event", "event_role", "event_dhat", "R", "loglik", "S")

    def _step_symbols(self):
        lay, N = self.layout, self.N
        return [ca.SX.sym("state", len(lay)), ca.SX.sym("t"), ca.SX.sym("y", self.n_y), ca.SX.sym("V"),
                ca.SX.sym("u_prev", N), self.settings]

    def step_function(self, name: str) -> ca.Function:
        """``<model>_<kind>_step``: one FDI step (input checks, the bank, the bookkeeping and the logic)."""
        ins = self._step_symbols()
        X = self.layout.split(ins[0])
        # the clipped commands and the healthy deflections, once for the bank's inputs and the next state
        u = self._clipped(ins[4])
        served = self.servo_deflections(X, u, ins[1] - X["t_last"])
        b_in = self._bank_inputs(*ins[:4], u, served)
        out = self.bank.call({n: b_in[n] for n in self.bank.name_in()})
        outs = self._step_outputs(*ins[:5], u, out, served)
        return ca.Function(name, ins, [ca.densify(o) for o in outs], list(self.STEP_INPUTS), list(self.STEP_OUTPUTS))

    def _clipped(self, u_in):
        if self.limits is None:
            return u_in
        return ca.vertcat(*[ca.fmin(ca.fmax(u_in[i], self.limits[0][i]), self.limits[1][i]) for i in range(self.N)])

    def servo_deflections(self, X, u, dt):
        """The healthy deflections over the step [rad] (``servo_model``): the servo model moved
        from ``X["servo"]`` by the commands ``u`` over ``dt`` [s] by the servo law of
        :func:`emmae.models.actuators.servo_step` (as the simulated servos move), the value held
        over the step; the commands themselves with ``servo_model`` off (the paper's: the
        filters take the commands for the deflections), on the sample after the first (the
        servo state starts there) and without servo data."""
        if self.servo is None:
            return u
        tau, rate = self.servo
        lo, hi = self.limits if self.limits is not None else (np.full(self.N, -np.inf), np.full(self.N, np.inf))
        start = X["pending"] != 0
        out = []
        for i in range(self.N):
            d = servo_step(X["servo"][i], u[i], dt, tau[i], rate[i], lo[i], hi[i])
            out.append(ca.if_else(ca.logic_or(start, self.S["servo_model"] == 0), u[i], d))
        return ca.vertcat(*out)

    def _bank_inputs(self, x, t, y, V, u, served):
        """The bank's inputs from the step's, the clipped commands ``u`` and the healthy deflections ``served``."""
        s, X = self.S, self.layout.split(x)
        dt = t - X["t_last"]
        pending = X["pending"] != 0
        # the first sample set the states from its measurement and the deflection states to 0;
        # the first commands start the deflection states (their covariance is already P0)
        return {"Z_prev": self._with_deflections(X["Z"], u, pending), "P_prev": X["P"], "p_prior": X["p"], "y": y,
                "U": self._bank_inputs_U(served, X), "V": X["V_last"], "Ts": dt,
                "Rv": ca.vertcat(*[s[f"Rv_{i}"] for i in range(self.n_y)]),
                "floor": s["floor_value"], "gust_rms": self.gust_sigma(X), **self._noise(X, dt)}

    def _noise(self, X, dt):
        """The bank's process-noise inputs over a step of ``dt`` [s], Q = intensity x dt (Sec. VI.A):
        ``Rw`` of p q r alpha beta, per filter ``qd`` (:meth:`_deflection_noise`) and ``qr``
        (:meth:`_rate_noise`), and the rate states' decay ``rd`` = exp(-``rate_decay`` dt); with
        ``X`` None (no FDI state: a bank driven alone), every filter's as if none were declared."""
        s = self.S
        return {"Rw": ca.vertcat(*[s[f"Rw_{i}"] * dt for i in range(5)]), "qd": self._deflection_noise(X, dt),
                "qr": self._rate_noise(X, dt), "rd": ca.exp(-s["rate_decay"] * dt)}

    def _surface_deflections(self, out):
        """Each surface's deflection estimate [rad] from the bank's outputs: its own filter's, or with
        float filters the mean of its two filters' estimates weighted by their probabilities
        (a lock's when the lock filter dominates, a float's when the float filter does)."""
        if not self.floats:
            return out["dhat"]
        d, p = out["dhat"], out["p"]
        own = self.logic.own_probabilities(p)
        return ca.vertcat(*[sum(p[k] * d[k - 1] for k in ks) / own[i] for i, ks in enumerate(self.logic.filters_of)])

    def _alone(self, X):
        """Whether surface i is declared and estimated alone in its own filter i: the isolated
        first fault, or any declared surface without second-fault handling (one per surface)."""
        return [ca.logic_and(X["declared"][i], ca.logic_or(X["first"] < 0, X["first"] == i)) for i in range(self.N)]

    def _deflection_noise(self, X, dt):
        """Per-step process noise of each filter's deflection state [rad^2]: ``q_delta`` dt,
        except in the own filter of a declared surface that estimates it alone
        (:meth:`_alone`), which has max(``q_isolated``, ``q_delta``) dt: the surface has failed,
        and a floating one moves faster than the hypothesis of a constant deflection allows
        (followed there, it is not explained away by a second fault at a stale estimate)."""
        s = self.S
        return self._isolated_noise(X, s["q_delta"] * dt, ca.fmax(s["q_isolated"], s["q_delta"]) * dt)

    def _rate_noise(self, X, dt):
        """Per-step process noise of each filter's deflection rate state [rad^2/s^2].

        With ``rate_states``: ``q_rate`` dt, except in the own filter of a declared surface that
        estimates it alone (:meth:`_alone`), which has ``q_rate`` ``rate_isolated_factor`` dt (a
        factor below 1 keeps a lock's estimate stiller and lets a recovered surface's motion
        refute its filter sooner, and follows a floating surface less).  With ``float_filters``,
        the float filters': ``q_float`` dt, and ``q_float_isolated`` dt in the float filter of a
        declared surface estimated alone (its lock filter holds a lock meanwhile).  Filters
        without rate states ignore theirs."""
        s = self.S
        if self.floats:
            return self._isolated_noise(X, s["q_float"] * dt, s["q_float_isolated"] * dt)
        return self._isolated_noise(X, s["q_rate"] * dt, s["q_rate"] * s["rate_isolated_factor"] * dt)

    def _isolated_noise(self, X, base, iso):
        """One noise per filter: ``iso`` in the own filter of a surface declared and estimated
        alone (:meth:`_alone`; EMMAE only), ``base`` in every other (in all with ``X`` None)."""
        nf = len(self.sizes)
        if self.kind != "emmae" or X is None:
            return ca.vertcat(*([base] * nf))
        alone = self._alone(X)
        return ca.vertcat(base, *[ca.if_else(alone[i], iso, base) for i in self.surface_of[1:]])

    def _step_outputs(self, x, t, y, V, u_in, u, out, served):
        """The step's outputs from its inputs, the clipped commands ``u``, the bank's outputs ``out``
        and the healthy deflections ``served`` (:meth:`servo_deflections`)."""
        s, N, X = self.S, self.N, self.layout.split(x)
        finite_in = _all([_finite(t), _finite(V)] + [_finite(y[i]) for i in range(self.n_y)]
                         + [_finite(u_in[i]) for i in range(N)])
        valid = _all([finite_in, V >= s["V_min"], V <= s["V_max"]])
        started = X["started"] != 0
        dt = t - X["t_last"]
        m_first = ca.logic_and(valid, ca.logic_not(started))
        run = _all([valid, started, dt > 0])
        m_time = _all([valid, started, ca.logic_not(dt > 0)])
        gap = dt > s["max_gap"]
        m_gap = ca.logic_and(run, gap)
        m_reinit = ca.logic_or(m_first, m_gap)
        x0 = self._start(y, V)
        total = ca.sum1(out["Z"]) + self._lower_sum(out["P"]) + ca.sum1(out["p"])
        if self.meter is not None:
            zm, Pm, ms, m_t, zm_post, Pm_post = self.meter_update(X, y, served, dt, m_reinit, x0)
            total = total + ca.sum1(zm_post) + self._lower_sum(ca.reshape(Pm_post, -1, 1), [self.sizes[0]])
        ok = _finite(total)
        m_step = _all([run, ca.logic_not(gap), ok])
        m_proc = ca.logic_or(m_first, ca.logic_or(m_gap, m_step))
        u_init = ca.if_else(m_first, ca.SX.zeros(N), u)
        new = dict(X)
        # the next state of a processed sample (a binding commits it only when status is 1)
        if self.meter is not None:
            new["Zm"], new["Pm"], new["gust_ms"], new["gust_t"] = zm, Pm, ms, m_t
        new["Z"] = ca.if_else(m_reinit, self._init_Z(x0, u_init), out["Z"])
        sd = self.gust_sigma(X)  # a re-initialization starts the gusts at the RMS the filters assume
        new["P"] = self._reinit_P(m_reinit, out["P"], gust_sd=[sd[i] for i in range(self.n_gust)])
        new["p"] = ca.if_else(m_reinit, X["p"], out["p"])
        new["xhat"] = ca.if_else(m_reinit, x0, out["xhat"])
        dhat_bank = self._surface_deflections(out) if "dhat" in out else ca.SX(np.full(N, np.nan))
        new["dhat"] = ca.if_else(m_first, X["dhat"], ca.if_else(m_gap, u, dhat_bank))
        # a gap restarts the servo model at the commands, as it restarts the filters
        new["servo"] = ca.if_else(m_reinit, u_init, served)
        new["pending"] = ca.if_else(m_first, 1, 0)
        new["started"] = ca.SX(1)
        new["t_last"], new["V_last"] = t, V
        L = {b: X[b] for b in LOGIC_BLOCKS}
        L_next, ev, role, evd, p_next, moved = self.logic(L, new["p"], new["dhat"], ca.if_else(m_first, 0, dt))
        new["p"] = p_next
        if self.kind == "emmae":
            new["Z"] = self._moved(new["Z"], moved, L_next["frozen"])
        new["Z"] = self._mixed(new["Z"], new["p"], ca.if_else(m_first, 0, dt))
        new.update(L_next)
        carry = carried(s, new["first"], new["declared"], N) if self.kind == "emmae" else [ca.SX(0)] * N
        new["estimate"] = ca.vertcat(*[ca.if_else(new["first"] == i, new["frozen"],
                                                  ca.if_else(carry[i], new["held"][i], new["dhat"][i]))
                                       for i in range(N)])
        status = ca.if_else(m_proc, STATUS_PROCESSED, ca.if_else(m_time, STATUS_TIME, STATUS_SKIPPED))
        bridged = ca.logic_and(m_step, dt > 1.5 * s["Ts"])
        reason = _pick_first([(m_first, 4), (m_gap, 3), (bridged, 2), (m_step, 1), (ca.logic_not(finite_in), -1),
                              (ca.logic_not(valid), -2), (m_time, -4)], -3)
        ev = ca.if_else(m_proc, ev, 0)
        role = ca.if_else(m_proc, role, 0)
        n_events = sum(ev[i] != 0 for i in range(N))
        return [self.layout.join(new), status, reason, n_events, ev, role, evd, out["R"], out["loglik"], out["S"]]
