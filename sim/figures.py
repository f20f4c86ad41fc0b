"""Figures like the paper's, written as PNG (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path


from emmae.models import SURFACES
from emmae.models.units import RAD

from .simulation import SimResult

LABELS = {"nf": "no fault", "da1": "aileron 1", "da2": "aileron 2", "de1": "elevator 1", "de2": "elevator 2", "dr": "rudder"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, r: SimResult, surface: str | None = None):
    for f in r.config.faults:
        if surface is None or f.surface == surface:
            ax.axvspan(f.start, min(f.end, r.t[-1]), color="tab:red", alpha=0.12, lw=0)


def controls(r: SimResult, path):
    """Fig. 5: control signals and true deflections."""
    plt = _plt()
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for ax, s in zip(axes, SURFACES):
        _shade(ax, r, s)
        ax.plot(r.t, r[f"cmd_{s}"] * RAD, lw=0.6, label="command")
        ax.plot(r.t, r[f"true_{s}"] * RAD, lw=1.0, label="true")
        ax.set_ylabel(f"{LABELS[s]} [deg]")
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def probabilities(r: SimResult, path, filtered: bool = False):
    """Figs. 6, 8, 13, 14 (raw) and 16, 18 (second stage)."""
    plt = _plt()
    names = ["nf"] + list(SURFACES.names)
    fig, axes = plt.subplots(6, 1, figsize=(9, 10), sharex=True)
    for k, (ax, n) in enumerate(zip(axes, names)):
        _shade(ax, r, None if n == "nf" else n)
        y = r.fdi_filtered[:, k] if filtered else (r.fdi_p[:, 0] if n == "nf" else r.fdi_surface_p[:, k - 1])
        ax.plot(r.t, y, lw=0.8)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(("Pf " if filtered else "P ") + LABELS[n], fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("second-stage fault probabilities" if filtered else "fault probabilities")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def state_estimate(r: SimResult, path):
    """Fig. 9: measurements, noiseless truth and the probability-weighted estimate."""
    plt = _plt()
    names = ("p", "q", "r", "alpha", "beta")
    units = ("deg/s",) * 3 + ("deg",) * 2
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for k, (ax, n, u) in enumerate(zip(axes, names, units)):
        ax.plot(r.t, r[f"y_{n}"] * RAD, lw=0.3, color="0.7", label="measured")
        ax.plot(r.t, r[n] * RAD, lw=1.0, color="k", label="truth")
        ax.plot(r.t, r.fdi_xhat[:, k] * RAD, lw=0.8, color="tab:blue", label="estimate")
        ax.set_ylabel(f"{n} [{u}]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def deflections(r: SimResult, path):
    """Figs. 10, 19: true positions and deflection estimates (valid during a fault)."""
    plt = _plt()
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for k, (ax, s) in enumerate(zip(axes, SURFACES)):
        _shade(ax, r, s)
        ax.plot(r.t, r[f"true_{s}"] * RAD, lw=1.0, color="k", label="true")
        ax.plot(r.t, r.fdi_dhat[:, k] * RAD, lw=0.8, color="tab:orange", label="estimate")
        ax.set_ylabel(f"{LABELS[s]} [deg]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def flight(r: SimResult, path):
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
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_all(r: SimResult, out_dir, second_stage: bool = False) -> list[Path]:
    out = Path(out_dir)
    paths = []
    def go(fn, name, **kw):
        p = out / name
        fn(r, p, **kw)
        paths.append(p)
    go(controls, "fig05_controls.png")
    go(flight, "fig12_flight.png")
    if r.fdi_p is not None:
        go(probabilities, "fig08_probabilities.png")
        go(state_estimate, "fig09_state_estimate.png")
        go(deflections, "fig10_deflections.png")
        if second_stage:
            go(probabilities, "fig16_filtered_probabilities.png", filtered=True)
    return paths
