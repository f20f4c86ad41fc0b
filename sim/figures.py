"""Figures like the paper's (matplotlib, Agg backend), in PNG, PDF or SVG.

File names carry the paper's figure number where the scenario is one of the
paper's (:data:`PAPER_FIGURES`: paper-viii's probabilities are Fig. 14,
``fig14_probabilities.png``) and the plain name otherwise
(``probabilities.png``).  Probability plots mark the declaration (0.9) and
removal (0.05) thresholds and every declaration and removal; deflection
estimates are drawn only where their fault hypothesis holds (the surface's
probability above 0.5); with a first fault isolated the fault filters are
labelled with both faults they assume (Sec. X, the paper's Pbaf).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from emmae.codegen.registry import FLOAT_LABEL
from emmae.models.errors import ConfigurationError
from emmae.models.units import RAD

from .simulation import SimResult

LABELS = {"nf": "no fault", "da1": "aileron 1", "da2": "aileron 2", "de1": "elevator 1", "de2": "elevator 2", "dr": "rudder"}


def label(r: SimResult, name: str) -> str:
    """A surface's (or ``"nf"``'s) label: the paper's names, else the aircraft file's description."""
    if name in LABELS:
        return LABELS[name]
    d = r.surfaces.descriptions
    return d[r.surfaces.index(name)] if d else name
FORMATS = ("png", "pdf", "svg")
#: Paper figure numbers of each plot, per built-in paper scenario.
PAPER_FIGURES = {
    "paper-vi": {"probabilities": 6},
    "paper-vii": {"controls": 5, "probabilities": 8, "state_estimate": 9, "deflections": 10},
    "paper-viii": {"wind": 11, "flight": 12, "probabilities": 14},
    "paper-viii-nofault-nosup": {"nofault_comparison": 13},
    "paper-viii-nofault": {"nofault_comparison": 13},
    "paper-ix": {"filtered_probabilities": 16},
    "paper-x": {"probabilities": 18, "deflections": 19},
}
#: Where the hypothesis of a surface's deflection estimate is taken to hold.
HOLDS = 0.5


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, r: SimResult, surface: str | None = None):
    for f in r.config.faults:
        if surface is None or f.surface == surface:
            ax.axvspan(f.start, min(f.end, r.t[-1]), color="tab:red", alpha=0.12, lw=0)


def _events(ax, r: SimResult, surface: str):
    for e in r.events:
        if e.surface == surface:
            declared = e.kind == "declared"
            ax.axvline(e.t, color="tab:green" if declared else "0.4", lw=0.9, ls="-" if declared else ":",
                       label="declared" if declared else "removed")


def _thresholds(ax, r: SimResult):
    st = r.config.fdi
    ax.axhline(st.declare_threshold, color="tab:purple", lw=0.6, ls="--", label=f"declare {st.declare_threshold:g}")
    ax.axhline(st.remove_threshold, color="tab:purple", lw=0.6, ls=":", label=f"remove {st.remove_threshold:g}")


def _dedupe_legend(ax, **kw):
    h, labels = ax.get_legend_handles_labels()
    seen = {}
    for hh, ll in zip(h, labels):
        seen.setdefault(ll, hh)
    ax.legend(seen.values(), seen.keys(), **kw)


def controls(r: SimResult):
    """Fig. 5: control signals and true deflections."""
    plt = _plt()
    n = len(r.surfaces)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2 * n), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, s in zip(axes, r.surfaces):
        _shade(ax, r, s)
        ax.plot(r.t, r[f"cmd_{s}"] * RAD, lw=0.6, label="command")
        ax.plot(r.t, r[f"true_{s}"] * RAD, lw=1.0, label="true")
        ax.set_ylabel(f"{label(r, s)} [deg]")
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def pbaf_labels(r: SimResult) -> dict:
    """Sec. X labels of the fault filters while a first fault is isolated: ``{(first, j): "da1+de1"}``."""
    out = {}
    if r.fdi_first is None:
        return out
    for f in np.unique(r.fdi_first[r.fdi_first >= 0]):
        for j, s in enumerate(r.surfaces):
            if j != f:
                out[int(f), j] = f"{r.surfaces.names[int(f)]}+{s}"
    return out


def probabilities(r: SimResult, filtered: bool = False):
    """Figs. 6, 8, 13, 14, 18 (raw surface probabilities) and 16 (second stage), thresholds and
    declarations marked."""
    plt = _plt()
    names = ["nf"] + list(r.surfaces.names)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 10 * len(names) / 6), sharex=True)
    labels = pbaf_labels(r)
    for k, (ax, n) in enumerate(zip(axes, names)):
        _shade(ax, r, None if n == "nf" else n)
        y = r.fdi_filtered[:, k] if filtered else (r.fdi_p[:, 0] if n == "nf" else r.fdi_surface_p[:, k - 1])
        ax.plot(r.t, y, lw=0.8, color="tab:blue", label="P" if not filtered else "Pf")
        if not filtered:
            _thresholds(ax, r)
            if n != "nf":
                for (f, j), text in labels.items():
                    if j == k - 1:  # surface j's filters (two with float filters) assume both faults while f is first
                        own = [c for c, fn in enumerate(r.fdi_names) if fn in (n, n + FLOAT_LABEL)]
                        both = np.where(r.fdi_first == f, r.fdi_p[:, own].sum(axis=1), np.nan)
                        ax.plot(r.t, both, lw=0.6, color="tab:orange", label=f"P({text})")
        if n != "nf":
            _events(ax, r, n)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(("Pf " if filtered else "P ") + label(r, n), fontsize=8)
        _dedupe_legend(ax, loc="upper right", fontsize=6, ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("second-stage fault probabilities" if filtered else "fault probabilities")
    fig.tight_layout()
    return fig


def nofault_comparison(r_without, r_with):
    """Fig. 13: the fault-free circuit without (top) and with (bottom) the supervisor."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, r, title in ((axes[0], r_without, "without supervisor"), (axes[1], r_with, "with supervisor")):
        for k, s in enumerate(r.surfaces):
            ax.plot(r.t, r.fdi_surface_p[:, k], lw=0.7, label=label(r, s))
        _thresholds(ax, r)
        for e in r.events:
            if e.kind == "declared":
                ax.axvline(e.t, color="tab:red", lw=0.8, label="false declaration")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("P")
        ax.set_title(title, fontsize=9)
        _dedupe_legend(ax, loc="upper right", fontsize=6, ncol=4)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def state_estimate(r: SimResult, zoom: float = 4.0):
    """Fig. 9: measurements, noiseless truth and the probability-weighted estimate, with a zoomed
    column of ``zoom`` seconds around the first fault's start (or the middle of the run)."""
    plt = _plt()
    names = ("p", "q", "r", "alpha", "beta")
    units = ("deg/s",) * 3 + ("deg",) * 2
    fig, axes = plt.subplots(5, 2, figsize=(12, 10), sharex="col", gridspec_kw={"width_ratios": [3, 1]})
    starts = sorted(f.start for f in r.config.faults)
    t0 = starts[0] if starts else r.t[len(r.t) // 2]
    win = (r.t >= t0 - zoom / 2) & (r.t <= t0 + zoom / 2)
    for k, (n, u) in enumerate(zip(names, units)):
        for ax, sel in ((axes[k, 0], slice(None)), (axes[k, 1], win)):
            ax.plot(r.t[sel], r[f"y_{n}"][sel] * RAD, lw=0.3, color="0.7", label="measured")
            ax.plot(r.t[sel], r[n][sel] * RAD, lw=1.0, color="k", label="truth")
            ax.plot(r.t[sel], r.fdi_xhat[sel, k] * RAD, lw=0.8, color="tab:blue", label="estimate")
        axes[k, 0].set_ylabel(f"{n} [{u}]")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 1].set_title(f"zoom: {t0 - zoom / 2:g}-{t0 + zoom / 2:g} s", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def held_estimates(r: SimResult) -> np.ndarray:
    """The deflection estimates [rad] where their hypothesis holds (probability above :data:`HOLDS`), NaN elsewhere."""
    return np.where(r.fdi_surface_p > HOLDS, r.fdi_dhat, np.nan)


def deflections(r: SimResult):
    """Figs. 10, 19: true positions, and the deflection estimates where their hypothesis holds."""
    plt = _plt()
    held = held_estimates(r)
    n = len(r.surfaces)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2 * n), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for k, (ax, s) in enumerate(zip(axes, r.surfaces)):
        _shade(ax, r, s)
        ax.plot(r.t, r[f"true_{s}"] * RAD, lw=1.0, color="k", label="true")
        ax.plot(r.t, held[:, k] * RAD, lw=0.9, color="tab:orange", label=f"estimate (P > {HOLDS:g})")
        _events(ax, r, s)
        ax.set_ylabel(f"{label(r, s)} [deg]")
        _dedupe_legend(ax, loc="upper right", fontsize=6, ncol=4)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def wind(r: SimResult):
    """Fig. 11: the wind, steady plus turbulence, in NED [m/s], and the rotational gusts in NED [deg/s]."""
    plt = _plt()
    fig, axes = plt.subplots(3, 2, figsize=(11, 6), sharex=True)
    for ax, c, label in zip(axes[:, 0], ("wind_n", "wind_e", "wind_d"), ("north", "east", "down")):
        ax.plot(r.t, r[c], lw=0.6)
        ax.set_ylabel(f"wind {label} [m/s]", fontsize=8)
    for ax, c, label in zip(axes[:, 1], ("gust_rate_n", "gust_rate_e", "gust_rate_d"), ("north", "east", "down")):
        ax.plot(r.t, np.degrees(r[c]), lw=0.6, color="tab:orange")
        ax.set_ylabel(f"gust rate about {label} [deg/s]", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    turb = r.config.turbulence
    fig.suptitle(f"wind ({turb if isinstance(turb, str) else f'W20 = {turb:g} m/s'} turbulence)")
    fig.tight_layout()
    return fig


def flight(r: SimResult):
    """Fig. 12: flight path, airspeed and altitude."""
    plt = _plt()
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(r["pe"], r["pn"], lw=1)
    if r.config.guidance is not None:
        for n, w in enumerate(r.config.guidance.waypoints):
            ax.plot(w.east, w.north, "o", color="tab:red")
            ax.annotate(str(n + 1), (w.east, w.north))
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", "datalim")
    a2 = fig.add_subplot(2, 2, 2)
    a2.plot(r.t, r["y_V"], lw=0.3, color="0.7", label="measured")
    a2.plot(r.t, r["V"], lw=1, label="true")
    a2.set_ylabel("airspeed [m/s]")
    a2.legend(fontsize=8)
    a3 = fig.add_subplot(2, 2, 4)
    a3.plot(r.t, -r["pd"], lw=1)
    a3.set_ylabel("altitude [m]")
    a3.set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def figure_name(scenario: str | None, plot: str, fmt: str = "png") -> str:
    """``fig<NN>_<plot>.<fmt>`` with the paper's number for a paper scenario, else ``<plot>.<fmt>``."""
    num = PAPER_FIGURES.get(scenario or "", {}).get(plot)
    return f"fig{num:02d}_{plot}.{fmt}" if num is not None else f"{plot}.{fmt}"


def write_all(r: SimResult, out_dir, second_stage: bool = False, scenario: str | None = None, fmt: str = "png",
              dpi: int = 150, nofault_pair: tuple | None = None) -> list[Path]:
    """Write every figure of a run; returns their paths.

    Parameters
    ----------
    scenario : str, optional
        The scenario's name (paper figure numbers for the paper's).
    fmt : {"png", "pdf", "svg"}
    dpi : int
        Resolution of raster output (at least 150).
    nofault_pair : (SimResult, SimResult), optional
        The fault-free circuit without and with the supervisor, for Fig. 13.
    """
    if fmt not in FORMATS:
        raise ConfigurationError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    dpi = max(int(dpi), 150)
    plt = _plt()
    out = Path(out_dir)
    paths = []

    def go(plot, fig):
        p = out / figure_name(scenario, plot, fmt)
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        paths.append(p)

    go("controls", controls(r))
    go("flight", flight(r))
    go("wind", wind(r))
    if r.fdi_p is not None:
        go("probabilities", probabilities(r))
        go("state_estimate", state_estimate(r))
        go("deflections", deflections(r))
        if second_stage:
            go("filtered_probabilities", probabilities(r, filtered=True))
        if nofault_pair is not None:
            go("nofault_comparison", nofault_comparison(*nofault_pair))
    return paths
