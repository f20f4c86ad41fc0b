"""Calibration of the turbulence meter (``[fdi] gust_meter``) from fault-free flights.

Fly ``sim/campaigns/tuning/gust-meter-calibration.toml`` (or a copy for your
aircraft, sensors and airs) with ``--keep-logs``, then::

    python benchmarks/gust_meter.py DIR [--after 30]

Every kept run's log is replayed through the FDI with the gust states and the
meter (``gust_meter``; the meter's own filter flies the fixed ``gust_rms``
either way), and the meter's gust estimates g_p g_q g_r
are compared with the plant's body-axis gust rates over the run after
``--after`` seconds.  Printed: per run, the RMS of both [deg/s] and the
turbulence level the meter then reports (with the settings' calibration);
then the calibration these runs give, to set as ``gust_meter_floor`` (the
largest RMS of the estimates in air without rotational gusts, 3 % over it, so
that such air reads a level near 0) and ``gust_meter_gain`` (the least-squares
slope of sqrt(RMS^2 - floor^2) against the true RMS, through 0).
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from emmae.codegen import FunctionSet
from emmae.fdi import EmmaeFdi, FdiSettings
from emmae.models.units import DEG

#: The floor's margin over the largest RMS of the meter's estimates without rotational gusts.
MARGIN = 1.03
LOG = ["t", "y_p", "y_q", "y_r", "y_alpha", "y_beta", "y_V"]


def body_gusts(ts: pd.DataFrame) -> np.ndarray:
    """The plant's gust angular velocity in body axes [rad/s] from its NED components and the attitude."""
    phi, th, psi = (ts[c].to_numpy() for c in ("phi", "theta", "psi"))
    w = ts[["gust_rate_n", "gust_rate_e", "gust_rate_d"]].to_numpy()
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    R = np.array([[ct * cp, ct * sp, -st],
                  [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
                  [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct]])  # NED -> body, per sample
    return np.einsum("ijn,nj->ni", R, w)


def meter_rms(ts: pd.DataFrame, fs: FunctionSet, st: FdiSettings, after: float, surfaces) -> tuple:
    """RMS of the meter's gust estimates over a replay of one run's log, and the level the meter
    reports at its end (with ``gust_meter`` on: the filters' RMS over ``gust_rms``, roll axis)."""
    rows = ts[LOG + [f"cmd_{s}" for s in surfaces]].to_numpy()
    fdi = EmmaeFdi(fs, st)
    g = np.full((len(rows), 3), np.nan)
    for k, row in enumerate(rows):
        fdi.step(row[0], row[1:6], row[6], row[7:])
        g[k] = fdi.meter_gusts
    keep = rows[:, 0] > after
    return np.sqrt(np.mean(g[keep] ** 2, axis=0)), float(fdi.gust_sigma[0] / st.gust_rms[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", help="a campaign output directory flown with --keep-logs")
    ap.add_argument("--after", type=float, default=30.0, help="start of the averaged part of each run [s]")
    args = ap.parse_args(argv)
    out = Path(args.dir)
    res = pd.read_parquet(out / "results.parquet")
    fs = FunctionSet(gusts=True)
    st = dataclasses.replace(FdiSettings(), gust_states=True, gust_meter=True)
    surfaces = fs.registry.surfaces.names
    print(f"{'turbulence':10s} {'rot':5s} {'seed':>4s}  {'meter RMS p q r [deg/s]':26s} {'true RMS p q r [deg/s]':26s} level")
    calm, windy = [], []
    for _, r in res.sort_values(["simulation.turbulence", "simulation.rotational_gusts", "seed"]).iterrows():
        ts = pd.read_csv(out / "runs" / r.run_id / "timeseries.csv")
        rms, lv = meter_rms(ts, fs, st, args.after, surfaces)
        keep = ts.t.to_numpy() > args.after
        true = np.sqrt(np.mean(body_gusts(ts)[keep] ** 2, axis=0))
        (windy if np.any(true > 0) else calm).append((rms, true))
        print(f"{r['simulation.turbulence']!s:10s} {r['simulation.rotational_gusts']!s:5s} {r.seed:4d}  "
              f"{' '.join(f'{v / DEG:8.2f}' for v in rms):26s} {' '.join(f'{v / DEG:8.2f}' for v in true):26s} {lv:.2f}")
    if not calm or not windy:
        raise SystemExit("the calibration needs runs without rotational gusts and runs with them")
    floor = MARGIN * np.max([c[0] for c in calm], axis=0)
    x = np.array([w[1] for w in windy])
    y = np.sqrt(np.maximum(np.array([w[0] for w in windy]) ** 2 - floor ** 2, 0))
    gain = np.sum(x * y, axis=0) / np.sum(x * x, axis=0)
    print(f"\nfrom {len(calm)} runs without rotational gusts and {len(windy)} with them:")
    print(f"gust_meter_floor = [{', '.join(f'{v:.6g}' for v in floor)}]  # {' '.join(f'{v / DEG:.2f}' for v in floor)} deg/s")
    print(f"gust_meter_gain = [{', '.join(f'{v:.3f}' for v in gain)}]")


if __name__ == "__main__":
    main()
