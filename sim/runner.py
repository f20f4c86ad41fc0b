"""Fly a scenario: the one entry point shared by the command line, the
comparison table, the golden files and campaigns."""
from __future__ import annotations

import copy
import math

from emmae.codegen import FunctionSet
from emmae.models import load_aircraft

from .metrics import metrics
from .scenario import Scenario, check_aircraft, load_scenario, structure_of, with_seed
from .simulation import SimResult, Simulation


def run_scenario(spec, seed: int | None = None, progress: bool = False, aircraft=None,
                 fdi_engine: str = "auto", functions: FunctionSet | None = None, engine: str | None = None
                 ) -> tuple[Scenario, SimResult, dict]:
    """Load and fly a scenario.

    Parameters
    ----------
    spec : str, Path or Scenario
        A built-in scenario name, a TOML file, or a loaded :class:`Scenario`.
    seed : int, optional
        Overrides the scenario's seed.
    aircraft : str or Path, optional
        Overrides the scenario's aircraft (ignored when ``functions`` is given).
    fdi_engine : {"auto", "c", "python"}
    functions : FunctionSet, optional
        Generated functions to reuse (a campaign worker builds them once).
    engine : {"auto", "python", "compiled"}, optional
        Overrides the scenario's engine of the closed loop (:data:`emmae.sim.simulation.ENGINES`).

    Returns
    -------
    (Scenario, SimResult, dict)
        The scenario flown, its result and its metrics (:func:`emmae.sim.metrics.metrics`).
    """
    if isinstance(spec, Scenario):
        sc = copy.deepcopy(spec)
    else:  # checked against the aircraft that flies it
        surfaces = (functions.registry.surfaces if functions is not None
                    else load_aircraft(aircraft).surface_layout if aircraft is not None else None)
        sc = load_scenario(spec, surfaces)
    sc = with_seed(sc, seed)
    sc.config.progress = progress
    sc.config.fdi_engine = fdi_engine
    if engine is not None:
        sc.config.engine = engine
    fs = functions if functions is not None else FunctionSet(aircraft or sc.aircraft, **structure_of(sc))
    check_aircraft(sc, fs.registry.surfaces)
    result = Simulation(sc.config, fs).run()
    return sc, result, metrics(result, sc.name)


def golden_record(spec="golden-short") -> dict:
    """What a golden file stores of a scenario: every metric and the list of FDI events
    (times and estimates rounded to 1e-6 s and 1e-6 deg)."""
    _, result, m = run_scenario(spec)
    events = [{"t": round(e.t, 6), "surface": e.surface, "kind": e.kind, "role": e.role,
               "dhat_deg": None if e.dhat != e.dhat else round(e.dhat * 180 / math.pi, 6)} for e in result.events]
    return {"metrics": m, "events": events}


def golden_differences(new, old, path: str = "") -> list[str]:
    """Where two golden records differ (numbers within 1e-6), as ``path: new vs stored`` lines."""
    if isinstance(new, dict) and isinstance(old, dict):
        out = [f"{path}.{k}: missing in {'new' if k in old else 'stored'}" for k in sorted(set(new) ^ set(old))]
        for k in sorted(set(new) & set(old)):
            out += golden_differences(new[k], old[k], f"{path}.{k}" if path else k)
        return out
    if isinstance(new, list) and isinstance(old, list):
        if len(new) != len(old):
            return [f"{path}: {len(new)} entries vs stored {len(old)}"]
        return [d for i, (a, b) in enumerate(zip(new, old)) for d in golden_differences(a, b, f"{path}[{i}]")]
    if isinstance(new, (int, float)) and isinstance(old, (int, float)) and not isinstance(new, bool):
        return [] if abs(new - old) <= 1e-6 else [f"{path}: {new} vs stored {old}"]
    return [] if new == old else [f"{path}: {new!r} vs stored {old!r}"]
