"""False declarations per FDI configuration, over the results of several campaigns.

    python benchmarks/false_declarations.py DIR [DIR ...] [--axes fdi.mixing_rate fdi.first_confirm]

Each DIR is an ``emmae campaign --out`` directory of `robustness`'s grids (the tuning files
``mixing-robustness.toml``, ``first-confirm-robustness.toml``, ``mixing-check-robustness.toml``,
``mixing-fresh-check-robustness.toml`` with their ``--seeds``).  A configuration is a value of
each axis; a campaign that does not vary an axis flew its default (``FdiSettings()``).  Where two
directories hold the same seed and configuration, the first one given counts.  Prints, per
configuration, the README's table of "A confirmed first fault": the runs declaring a surface that
did not fail (their time in all and the worst run), split into locks, floats and hardovers
against losses of effectiveness, per seed, the declaration, isolation and removal of the locks,
floats and hardovers, and how many declared faults of every kind were removed (the FDI's removal)
within 2 s or not at all.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from emmae.codegen.fdi_settings import FdiSettings, get_path, schema
from emmae.sim.campaign.summary import statistics


def load(dirs, axes) -> pd.DataFrame:
    defaults = FdiSettings()
    paths = {f.key: f.path for f in schema()}  # a scenario's [fdi] key -> its FdiSettings attribute
    frames = []
    for k, d in enumerate(dirs):
        df = pd.read_parquet(Path(d) / "results.parquet")
        for a in axes:
            if a not in df:
                key = a.removeprefix("fdi.")
                df[a] = float(get_path(defaults, paths.get(key, key)))
        df["_order"] = k
        frames.append(df)
    df = pd.concat(frames, ignore_index=True)
    keep = df.groupby(["seed", *axes])["_order"].transform("min")
    return df[df["_order"] == keep]


def false_runs(df) -> tuple[int, float, float]:
    """Runs with a false declaration, their false-declaration time in all [s] and the worst run's [s]."""
    fa = df.drop_duplicates(["seed", "run_id"])["false_alarm_time"]
    return int((fa > 0).sum()), float(fa.sum()), float(fa.max()) if len(fa) else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--axes", nargs="+", default=["fdi.mixing_rate", "fdi.first_confirm"])
    args = ap.parse_args(argv)
    df = load(args.dirs, args.axes)
    for config, g in df.groupby(args.axes):
        seeds = sorted(int(s) for s in g["seed"].unique())
        modelled, loss = g[g["kind"] != "loss"], g[g["kind"] == "loss"]
        n, t, worst = false_runs(g)
        nm, tm, wm = false_runs(modelled)
        nl, tl, _ = false_runs(loss)
        per_seed = [false_runs(g[g["seed"] == s])[0] for s in seeds]
        runs = g.drop_duplicates(["seed", "run_id"])
        floats = modelled[modelled["kind"].str.startswith("float")]
        print(", ".join(f"{a} = {v}" for a, v in zip(args.axes, config)) + f": seeds {seeds}, {len(runs)} runs")
        print(f"  runs declaring a surface that did not fail: {n} ({t:.0f} s in all; the worst run {worst:.1f} s); "
              f"more than 5 s: {int((runs['false_alarm_time'] > 5).sum())}; per seed {per_seed}")
        print(f"  of them locks, floats, hardovers: {nm} ({tm:.0f} s; worst {wm:.1f} s); losses of effectiveness: "
              f"{nl} ({tl:.0f} s)")
        if not len(modelled):  # a campaign of losses of effectiveness only
            continue
        st = statistics(modelled.assign(configuration=1), by=("configuration",))[0]
        print(f"  locks, floats, hardovers declared within 3 s: {100 * modelled['declared'].le(3).mean():.1f} %; "
              f"floats never declared {int((~np.isfinite(floats['declared'])).sum())} of {len(floats)}; "
              f"isolated within 3 s {100 * st['isolated_within_3s']:.1f} %; removal median / p90 "
              f"{st['removal_median']:.2f} / {st['removal_p90']:.2f} s")
        declared = g[g["declared"].notna()]
        removed = np.nan_to_num(declared["removed"].to_numpy(dtype=float), nan=np.inf)
        print(f"  declared faults (every kind) {len(declared)}: never removed {int(np.isinf(removed).sum())}, "
              f"removed within 2 s {100 * np.mean(removed <= 2):.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
