"""Fly a scenario: the one entry point shared by the command line, the
comparison table, the golden files and campaigns."""
from __future__ import annotations

import copy

from emmae.codegen import FunctionSet

from .metrics import metrics
from .scenario import Scenario, load_scenario, with_seed
from .simulation import SimResult, Simulation


def run_scenario(spec, seed: int | None = None, progress: bool = False, aircraft=None,
                 fdi_engine: str = "auto", functions: FunctionSet | None = None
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

    Returns
    -------
    (Scenario, SimResult, dict)
        The scenario flown, its result and its metrics (:func:`emmae.sim.metrics.metrics`).
    """
    sc = copy.deepcopy(spec) if isinstance(spec, Scenario) else load_scenario(spec)
    sc = with_seed(sc, seed)
    sc.config.progress = progress
    sc.config.fdi_engine = fdi_engine
    fs = functions if functions is not None else FunctionSet(aircraft or sc.aircraft)
    result = Simulation(sc.config, fs).run()
    return sc, result, metrics(result, sc.name)
