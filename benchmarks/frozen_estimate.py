"""The first fault's frozen estimate when a second fault starts: its error over seeds.

    python benchmarks/frozen_estimate.py [--seeds 1 10]

The case of ``tests/test_fdi.py::test_two_simultaneous_faults_isolated_in_order``:
da1 locked at 4 deg at 10-70 s, de1 locked at 3 deg at 25-50 s, 80 s straight and
level at 30 m/s in calm air, supervisor on.  Prints, per seed, how far da1's
estimate (the frozen value once de1 is the second fault) is from 4 deg at 40 s
[deg], with emmae's defaults and with the paper's excitation amplitude and no servo
model (``declared_deg = 0``, ``servo_model`` off), then the range and median.
"""
from __future__ import annotations

import argparse

import numpy as np

from emmae.codegen import FunctionSet
from emmae.fdi import FdiSettings
from emmae.models.units import DEG
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation

FAULTS = (Fault("da1", "lock", 10.0, 70.0, value=4 * DEG), Fault("de1", "lock", 25.0, 50.0, value=3 * DEG))


def frozen_error(fs, seed: int, declared_deg: float, servo_model: bool) -> float:
    """da1's estimate minus its 4 deg at 40 s [deg]."""
    st = FdiSettings(servo_model=servo_model)
    st.supervisor.enabled = True
    st.supervisor.declared_deg = declared_deg
    cfg = SimConfig(duration=80.0, faults=FaultSchedule(list(FAULTS)), fdi=st, seed=seed, reconfigure=False)
    r = Simulation(cfg, fs).run()
    k = np.searchsorted(r.t, 40.0)
    return float(np.degrees(r.fdi_dhat[k, 0]) - 4.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(1, 10), metavar=("FIRST", "LAST"))
    args = ap.parse_args()
    fs = FunctionSet(backend="compiled")
    seeds = range(args.seeds[0], args.seeds[1] + 1)
    for label, dd, servo in (("defaults", 4.0, True), ("declared_deg 0, no servo model", 0.0, False)):
        errs = [frozen_error(fs, s, dd, servo) for s in seeds]
        print(f"{label:32s} " + " ".join(f"{e:+.2f}" for e in errs)
              + f"   |error| {min(map(abs, errs)):.2f}-{max(map(abs, errs)):.2f} deg, median {np.median(np.abs(errs)):.2f}")


if __name__ == "__main__":
    main()
