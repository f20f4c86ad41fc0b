"""The two-faults campaign's table, per configuration and reconfiguration.

    python benchmarks/two_faults.py DIR [DIR ...] [--axis fdi.declared_spread] [--label NAME]

Each DIR is an ``emmae campaign --out`` directory of the `two-faults` campaign or of a tuning file
that extends it (``sim/campaigns/tuning/two-faults-*.toml``).  The directories are pooled; with
``--axis`` each value of that column is a configuration of its own.  Prints the README's rows of
"What the campaigns measured" (`two-faults`): the runs flown through (in brackets those stopped
early), the runs declaring a surface that did not fail (their time in all; the worst run), the
first and second faults declared within 3 s, their isolation median (worst) [s], and the first
fault's removal while the second persists (the runs whose second fault ends after the first):
median and share within 2 s.  A fault never declared, isolated or removed counts as infinitely
late; medians are order statistics (as the campaigns' summaries); the faults of runs stopped
early are left out of the fault columns.
"""
from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from emmae.sim.campaign import describe, read_results


def _within(series, limit: float) -> float:
    """Share [%] of the event times no later than ``limit`` [s] (missing ones: never)."""
    return float(np.mean(np.nan_to_num(series.to_numpy(dtype=float), nan=np.inf) <= limit)) * 100


def rows(df: pd.DataFrame, label: str) -> list[str]:
    out = []
    for reconfigure, g in df.groupby("simulation.reconfigure"):
        runs = g.drop_duplicates("run_id")
        stopped = runs["stopped"].notna()
        flown = runs[~stopped]
        false = flown[flown["false_alarm_time"] > 0]
        faults = g[g["stopped"].isna()]
        first, second = faults[faults["fault_index"] == 0], faults[faults["fault_index"] == 1]
        persists = first["end"] < faults.groupby("run_id")["end"].transform("max")[first.index]
        removal = describe(first["removed"][persists])
        iso1, iso2 = describe(first["isolation"]), describe(second["isolation"])
        worst = false["false_alarm_time"].max() if len(false) else 0.0
        out.append(
            f"| {label} | {'on' if reconfigure else 'off'} | {len(flown)} ({int(stopped.sum())}) "
            f"| {len(false)}, {false['false_alarm_time'].sum():.1f} s; {worst:.1f} s "
            f"| {_within(first['declared'], 3):.1f} / {_within(second['declared'], 3):.1f} % "
            f"| {iso1['median']:.2f} ({iso1['worst']:.2f}) / {iso2['median']:.2f} ({iso2['worst']:.2f}) "
            f"| {removal['median']:.2f} s, {_within(first['removed'][persists], 2):.0f} % |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", help="emmae campaign --out directories (pooled)")
    ap.add_argument("--axis", help="a results column whose values are configurations of their own")
    ap.add_argument("--label", default="defaults", help="the configuration's name without --axis")
    args = ap.parse_args(argv)
    df = pd.concat([read_results(d) for d in args.dirs], ignore_index=True)
    if args.axis:
        for value, g in df.groupby(args.axis):
            print("\n".join(rows(g, f"`{args.axis.removeprefix('fdi.').removeprefix('injection.')} = {value}`")))
    else:
        print("\n".join(rows(df, args.label)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
