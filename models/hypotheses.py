"""Fault hypotheses as substitutions on the one reduced model.

A hypothesis says, for each surface, where its deflection comes from:

* ``command`` - the commanded value (healthy surface);
* ``state``   - an augmented state delta_j with delta_j' = 0 (EMMAE, Eqs. 13-15); with
  rate states (``augment(..., rates=True)``, beyond the paper) delta_j' = w_j, w_j' = 0,
  the rate w_j a second augmented state, so the filter follows a moving (floating) surface;
* ``known``   - a known input delta_hat_j, the frozen estimate of an isolated
  first fault (second-fault handling, Sec. X);
* ``scaled``  - the command times a loss-of-effectiveness factor lambda_j
  (classical MMAE, Eq. 2).

:func:`augment` substitutes these into the reduced model's f and returns the
augmented model (z, f_z, h_z) with its inputs.  No equation is ever copied.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

from .errors import ConfigurationError
from .layout import FILTER_STATE, GUST_STATE, SURFACES, Layout
from .reduced import ReducedModel


class HypothesisError(ConfigurationError):
    """A hypothesis names an unknown surface or uses one surface twice."""


@dataclass(frozen=True)
class Hypothesis:
    """One fault hypothesis.

    Parameters
    ----------
    name : str
        Identifier used in generated function names, e.g. ``"nf"``, ``"da1"``,
        ``"da1_de1"`` or ``"mmae_da1"``.
    estimated : tuple of str
        Surfaces whose deflection is an augmented state (Eq. 13).
    known : tuple of str
        Surfaces whose deflection is a known input (Sec. X).
    scaled : tuple of str
        Surfaces whose command is scaled by an effectiveness factor (Eq. 2).
    """

    name: str
    estimated: tuple[str, ...] = ()
    known: tuple[str, ...] = ()
    scaled: tuple[str, ...] = ()
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        used = list(self.estimated) + list(self.known) + list(self.scaled)
        if len(set(used)) != len(used):
            raise HypothesisError(f"hypothesis {self.name!r}: a surface appears twice in {used}")

    def check(self, surfaces: Layout) -> None:
        """:class:`HypothesisError` if the hypothesis names a surface that ``surfaces`` does not have."""
        for s in list(self.estimated) + list(self.known) + list(self.scaled):
            if s not in surfaces:
                raise HypothesisError(f"hypothesis {self.name!r}: unknown surface {s!r}; "
                                      f"expected one of {', '.join(surfaces.names)}")

    def source(self, surface: str) -> str:
        """Where ``surface``'s deflection comes from under this hypothesis."""
        if surface in self.estimated:
            return "state"
        if surface in self.known:
            return "known"
        if surface in self.scaled:
            return "scaled"
        return "command"


NO_FAULT = Hypothesis("nf", description="no fault")


def single_fault(surface: str) -> Hypothesis:
    """EMMAE hypothesis of Sec. IV.E: ``surface`` is locked or floating at an unknown deflection."""
    return Hypothesis(surface, estimated=(surface,), description=f"{surface} failed (deflection estimated)")


def second_fault(first: str, second: str) -> Hypothesis:
    """Sec. X: ``first`` isolated (deflection known, frozen), ``second`` estimated."""
    return Hypothesis(
        f"{first}_{second}",
        estimated=(second,),
        known=(first,),
        description=f"{first} failed (frozen estimate) and {second} failed (estimated)",
    )


def loss_of_effectiveness(surface: str) -> Hypothesis:
    """Classical MMAE hypothesis of Eq. (2): column of ``surface`` scaled by lambda."""
    return Hypothesis(f"mmae_{surface}", scaled=(surface,), description=f"{surface} effectiveness scaled by lambda")


def emmae_hypotheses(surfaces: Layout = SURFACES) -> tuple[Hypothesis, ...]:
    """The N+1 EMMAE hypotheses: no fault, then one per surface in ``surfaces``' order
    (an aircraft's ``surface_layout``; default the paper aircraft's)."""
    return (NO_FAULT,) + tuple(single_fault(s) for s in surfaces)


def second_fault_hypotheses(surfaces: Layout = SURFACES) -> tuple[Hypothesis, ...]:
    """All N(N-1) ordered pairs (first isolated, second estimated)."""
    return tuple(second_fault(a, b) for a in surfaces for b in surfaces if a != b)


def mmae_hypotheses(surfaces: Layout = SURFACES) -> tuple[Hypothesis, ...]:
    """One loss-of-effectiveness hypothesis per surface (the fault level lambda is an input)."""
    return tuple(loss_of_effectiveness(s) for s in surfaces)


@dataclass
class AugmentedModel:
    """The reduced model under one hypothesis, Eqs. (14)-(19).

    Attributes
    ----------
    z : casadi.SX
        Augmented state [x; delta_estimated] (Eq. 13); [x; g; delta_estimated] with the
        rotational-gust states of a model with ``gusts``; then [...; w_estimated], the
        deflection rates, with ``rates``.
    state : Layout
        Layout of z.
    inputs : list of (str, casadi.SX, Layout)
        Inputs besides z, in call order: ``u`` (commands of every surface,
        entries of non-commanded surfaces are ignored), ``V``, then ``dhat``
        (known deflections) and/or ``lam`` (effectiveness factors) when used.
    f : casadi.SX
        z' = f_z(z, inputs), Eq. (15).
    h : casadi.SX
        y = h(z, ...): x (Eq. 18) for the paper's measurement set, the
        measurement model of :mod:`emmae.models.reduced` otherwise.
    decaying : slice or None
        The states whose dynamics are a pure decay z_i' = -z_i / tau_i(V) (the rotational
        gusts), for the EKF cycle's discretization; None without them.
    """

    hypothesis: Hypothesis
    z: ca.SX
    state: Layout
    inputs: list
    f: ca.SX
    h: ca.SX
    u: ca.SX
    V: ca.SX
    decaying: slice | None = None

    @property
    def F(self) -> ca.SX:
        """Continuous dynamics Jacobian df_z/dz, Eq. (16)."""
        return ca.jacobian(self.f, self.z)

    @property
    def G(self) -> ca.SX:
        """Continuous input Jacobian df_z/du, Eq. (17)."""
        return ca.jacobian(self.f, self.u)

    @property
    def H(self) -> ca.SX:
        """Measurement Jacobian dh/dz, Eqs. (18)-(19)."""
        return ca.jacobian(self.h, self.z)

    @property
    def h_depends_on_inputs(self) -> bool:
        """Whether h reads the inputs (V, the deflections) besides z (not for the paper's set)."""
        return any(ca.depends_on(self.h, s) for s in self.input_symbols)

    @property
    def input_symbols(self) -> list:
        return [sym for _, sym, _ in self.inputs]

    @property
    def input_names(self) -> list:
        return [name for name, _, _ in self.inputs]


def augment(model: ReducedModel, hyp: Hypothesis, rates: bool = False) -> AugmentedModel:
    """Substitute hypothesis ``hyp`` into ``model`` (Eqs. 13-15 and Sec. X, Eq. 2).

    With ``rates`` (beyond the paper) each estimated deflection delta_j has a rate state w_j,
    delta_j' = w_j and w_j' = 0 (an integrated random walk with the process noise on w_j), so
    the filter can follow a surface that floats; without, delta_j' = 0 (Eq. 15)."""
    surfaces = model.inputs
    hyp.check(surfaces)
    est = surfaces.subset(hyp.estimated, "d") if hyp.estimated else None
    delta = est.sym("d") if est else ca.SX(0, 1)
    known = surfaces.subset(hyp.known, "dhat") if hyp.known else None
    dhat = known.sym("dhat") if known else None
    scaled = surfaces.subset(hyp.scaled, "lam") if hyp.scaled else None
    lam = ca.vertcat(*[ca.SX.sym(f"lam_{s}") for s in hyp.scaled]) if scaled else None

    u_eff = []
    for i, s in enumerate(surfaces):
        src = hyp.source(s)
        if src == "state":
            u_eff.append(delta[hyp.estimated.index(s)])
        elif src == "known":
            u_eff.append(dhat[hyp.known.index(s)])
        elif src == "scaled":
            u_eff.append(lam[hyp.scaled.index(s)] * model.u[i])
        else:
            u_eff.append(model.u[i])
    xdot = ca.substitute(model.f, model.u, ca.vertcat(*u_eff))
    h = ca.SX(model.x) if model.measurement == "paper" else ca.substitute(model.h, model.u, ca.vertcat(*u_eff))

    rate = ca.vertcat(*[ca.SX.sym(f"w_{s}") for s in hyp.estimated]) if (rates and est) else ca.SX(0, 1)
    z = ca.vertcat(model.x, model.g, delta, rate)
    f_z = ca.vertcat(xdot, model.f_g, rate if rate.numel() else ca.SX.zeros(delta.numel()),
                     ca.SX.zeros(rate.numel()))
    state = FILTER_STATE
    if model.gusts:
        state = Layout("z", state.names + GUST_STATE.names, state.units + GUST_STATE.units)
    if est:
        state = Layout("z", state.names + tuple(f"d_{s}" for s in est.names), state.units + ("rad",) * len(est))
    if rate.numel():
        state = Layout("z", state.names + tuple(f"w_{s}" for s in est.names), state.units + ("rad/s",) * len(est))
    inputs = [("u", model.u, surfaces), ("V", model.V, model.known)]
    if known:
        inputs.append(("dhat", dhat, known))
    if scaled:
        inputs.append(("lam", lam, Layout("lam", scaled.names, ("-",) * len(scaled))))
    nx, ng = model.x.numel(), model.g.numel()
    return AugmentedModel(hyp, z, state, inputs, f_z, h, model.u, model.V, slice(nx, nx + ng) if ng else None)
