"""Campaigns: many closed-loop runs on Dask distributed, one tidy results table.

A campaign file (TOML) names a base scenario, a range of seeds and the
variants to fly::

    name = "speeds"
    base = "paper-vii"          # built-in scenario or a path relative to this file
    seeds = [1, 5]              # inclusive
    duration = 70.0             # [s], optional: overrides simulation.duration
    [grid]
    "simulation.speed" = [22.0, 28.0, 32.0, 38.0]
    "faults.0.surface" = ["da1", "da2", "de1", "de2", "dr"]

The runs are the Cartesian product of the grid's values times the seeds.
``[[grids]]`` (an array of grid tables) adds further products, ``[[cases]]``
explicit variants (a table of dotted keys and single values).  The key
``base`` may itself be a grid axis.  A grid key is a dotted path into the
base scenario's TOML table (``faults.0.value_deg`` is the first fault's
``value_deg``); every variant is built with
:func:`emmae.sim.scenario.scenario_from_dict` when the campaign is loaded,
so a key the scenario schema does not know is reported before any run.

A campaign may fly another's variants with more axes, without copying its
grids::

    name = "trigger-robustness"
    extends = "robustness"      # built-in campaign or a path relative to this file
    seeds = [1, 1]              # optional here: the extended campaign's otherwise
    [axes]
    "fdi.trigger" = [0.05, 0.02, 0.01]

``extends`` takes the other file's grids and cases (their relative ``base``
paths still meaning the files next to it), then this file's own; every
``[axes]`` key multiplies every grid and every case (a case becomes one case
per combination).  ``description``, ``base``, ``seeds``, ``duration`` and
``summary_by`` come from the extended file unless this one gives them.

:func:`run_campaign` flies the runs on a ``distributed`` cluster, a few runs
per task; each worker process builds the generated functions once.
Results go to ``DIR/results.parquet`` and ``DIR/results.csv`` after every
finished task: a row per (run, injected fault), or one row for a run
without faults or one that failed (``error`` holds the exception).
"""
from __future__ import annotations

import contextlib
import copy
import csv
import hashlib
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from emmae.models import FILTER_STATE

from ..errors import CampaignError, CampaignFileError, ScenarioFileError
from ..metrics import DISTURBANCE
from ..scenario import builtin_scenarios, load_scenario, scenario_from_dict, structure_of

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Most runs a campaign may have (seeds times variants; a typo in the seeds must not hang the engine).
MAX_RUNS = 10_000_000

_TOP = {"name": str, "description": str, "base": str, "seeds": list, "duration": (int, float),
        "grid": dict, "grids": list, "cases": list, "summary_by": list, "extends": str, "axes": dict}
#: Keys a campaign that ``extends`` another takes from it unless it gives its own.
_INHERITED = ("description", "base", "seeds", "duration", "summary_by")

STATE_NAMES = FILTER_STATE.names
FAULT_COLUMNS = ["fault_index", "surface", "kind", "start", "end", "detection", "isolation", "isolation_filtered",
                 "declared", "removed", "removal", "removal_filtered", "dhat_error_deg", "wrong_isolation",
                 "bank_max_deg", "altitude_loss_m", "controlled"] + [f"recovery_{n}" for n in DISTURBANCE]
RUN_COLUMNS = (["run_id", "campaign", "variant", "case", "seed", "base", "scenario", "second_stage", "error",
                "wall_time", "sim_time", "duration", "stopped", "stop_reason", "false_alarm_time", "declarations", "skipped_samples"]
               + [f"state_rmse_{n}" for n in STATE_NAMES] + [f"measurement_rmse_{n}" for n in STATE_NAMES]
               + [f"disturbance_{n}" for n in DISTURBANCE])
_TYPES = {"run_id": "string", "campaign": "string", "variant": "int64", "case": "int64", "seed": "int64",
          "base": "string", "scenario": "string", "second_stage": "bool", "error": "string", "stopped": "string",
          "stop_reason": "string", "controlled": "bool",
          "declarations": "int64", "skipped_samples": "int64", "fault_index": "int64", "surface": "string",
          "kind": "string", "wrong_isolation": "bool"}


def builtin_campaigns() -> list[str]:
    """Names of the built-in campaign files (``sim/campaigns/*.toml``)."""
    files = resources.files("emmae.sim").joinpath("campaigns")
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


@dataclass
class Run:
    """One run of a campaign: a scenario table (the variant applied to its base) and a seed."""

    run_id: str
    variant: int
    case: int | None
    seed: int
    base: str
    values: dict
    raw: dict
    source: str


@dataclass
class Campaign:
    """A loaded, checked campaign file.

    ``variants`` holds, per variant, the base and the overrides applied;
    ``axes`` the grid keys in file order (``base`` included when it varies);
    ``column_types`` the results-table type of each axis column; ``summary_by``
    the columns the summary groups the faults by (None: its default).
    """

    name: str
    description: str
    source: str
    seeds: tuple[int, int]
    duration: float | None
    axes: list[str]
    variants: list[dict] = field(default_factory=list)
    column_types: dict = field(default_factory=dict)
    summary_by: list | None = None
    _bases: dict = field(default_factory=dict, repr=False)

    @property
    def n_runs(self) -> int:
        return len(self.variants) * (self.seeds[1] - self.seeds[0] + 1)

    def runs(self):
        """Every run, variant by variant, seeds inner (a generator of :class:`Run`)."""
        for v in self.variants:
            raw = self.variant_raw(v)
            for seed in range(self.seeds[0], self.seeds[1] + 1):
                yield Run(run_id(v["values"], v["base"], seed, self.duration), v["index"], v["case"], seed,
                          v["base"], v["values"], raw, f"{self.name}:{v['index']}")

    def variant_raw(self, v: dict) -> dict:
        raw = copy.deepcopy(self._bases[v["base"]][0])
        if self.duration is not None:
            raw.setdefault("simulation", {})["duration"] = float(self.duration)
        for key, value in v["overrides"]:
            _apply(raw, key, value)
        return raw


def run_id(values: dict, base: str, seed: int, duration) -> str:
    """A stable id: a hash of the base, the variant's values and the duration, then the seed."""
    text = json.dumps({"base": base, "values": values, "duration": duration}, sort_keys=True, default=str)
    return f"{hashlib.sha1(text.encode()).hexdigest()[:12]}-s{seed}"


def _apply(raw: dict, key: str, value) -> None:
    """Set ``raw[a][b][c] = value`` for ``key = "a.b.c"`` (integer parts index arrays)."""
    parts = key.split(".")
    node = raw
    for n, part in enumerate(parts):
        last = n == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise KeyError(".".join(parts[:n + 1]))
            if last:
                node[int(part)] = copy.deepcopy(value)
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = copy.deepcopy(value)
            else:
                node = node.setdefault(part, {})
        else:
            raise KeyError(".".join(parts[:n + 1]))


def _column_type(values: list) -> str:
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return "float64"
    return "string"


def column_value(value, kind: str):
    """A grid value as stored in the results table."""
    if kind == "float64":
        return float(value)
    if kind == "bool":
        return bool(value)
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def _check_top(data: dict, source: str) -> None:
    for k, v in data.items():
        if k not in _TOP:
            raise CampaignFileError(k, f"unknown key (expected {', '.join(_TOP)})", source)
        want = _TOP[k]
        if not isinstance(v, want) or isinstance(v, bool):
            name = want.__name__ if isinstance(want, type) else "number"
            raise CampaignFileError(k, f"expected {name}, got {v!r}", source)
    if not isinstance(data.get("name"), str) or not data["name"]:
        raise CampaignFileError("name", "missing or not a string", source)
    seeds = data.get("seeds")
    if seeds is None:
        raise CampaignFileError("seeds", "missing: seeds = [first, last]", source)
    if len(seeds) != 2 or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise CampaignFileError("seeds", f"expected [first, last] (two integers), got {seeds!r}", source)
    if seeds[0] > seeds[1]:
        raise CampaignFileError("seeds", f"out of order: first {seeds[0]} > last {seeds[1]}", source)
    if seeds[0] < 0:
        raise CampaignFileError("seeds", f"seeds must be >= 0, got {seeds[0]}", source)
    if seeds[1] - seeds[0] + 1 > MAX_RUNS:
        raise CampaignFileError("seeds", f"{seeds[1] - seeds[0] + 1:,} seeds, more than a campaign's {MAX_RUNS:,} "
                                "runs", source)
    if "duration" in data and not (math.isfinite(data["duration"]) and data["duration"] > 0):
        raise CampaignFileError("duration", f"must be positive [s], got {data['duration']}", source)


def _grid_products(data: dict, source: str, labels: list | None = None, name=None) -> list[tuple[str, list[tuple[str, object]]]]:
    """(origin, overrides) of every grid variant, grids in file order.

    ``labels`` names the grids in errors (default ``grid``, ``grids[n]``); ``name(origin, key)``
    names a key of one (default ``origin.key``).
    """
    name = name or (lambda origin, key: f"{origin}.{key}")
    labels = labels or (["grid"] if "grid" in data else []) + [f"grids[{n}]" for n in range(len(data.get("grids", [])))]
    tables = ([data["grid"]] if "grid" in data else []) + list(data.get("grids", []))
    grids = []
    for label, g in zip(labels, tables):
        if not isinstance(g, dict):
            raise CampaignFileError(label, "expected a table", source)
        grids.append((label, g))
    out = []
    for origin, g in grids:
        if not g:
            raise CampaignFileError(origin, "empty grid: give at least one dotted key with a list of values", source)
        for k, vals in g.items():
            if not isinstance(vals, list):
                hint = " (quote dotted keys: \"simulation.speed\" = [...])" if isinstance(vals, dict) else ""
                raise CampaignFileError(name(origin, k), f"expected a list of values, got {vals!r}{hint}", source)
            if not vals:
                raise CampaignFileError(name(origin, k), "empty list of values", source)
        keys = list(g)
        for combo in itertools.product(*(g[k] for k in keys)):
            out.append((origin, list(zip(keys, combo))))
    return out


def _file(spec: str, here: Path | None, key: str, source: str, what: str, builtins: list[str]) -> Path:
    """The file a campaign's ``spec`` names, relative to ``here`` unless absolute (not a built-in)."""
    path = Path(spec)
    if not path.is_absolute() and here is not None:
        path = here / path
    if not path.is_file():
        raise CampaignFileError(key, f"{spec!r} is neither a built-in {what} ({', '.join(builtins)}) "
                                     f"nor a {what} file", source)
    return path


def _resolve_base(spec: str, here: Path | None, key: str, source: str) -> tuple[dict, str]:
    if spec in builtin_scenarios():
        sc = load_scenario(spec)
        return sc.raw, spec
    path = _file(spec, here, key, source, "scenario", builtin_scenarios())
    try:
        sc = load_scenario(path)
    except ScenarioFileError as exc:
        raise CampaignFileError(key, f"base scenario: {exc}", source) from None
    return sc.raw, str(path)


def _campaign_path(spec: str, here: Path | None, key: str, source: str) -> Path:
    """The file of a built-in campaign name, or of a path relative to ``here``."""
    if spec in builtin_campaigns():
        return Path(str(resources.files("emmae.sim").joinpath("campaigns", f"{spec}.toml")))
    return _file(spec, here, key, source, "campaign", builtin_campaigns())


def _read_toml(path: Path, key: str, source: str) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CampaignFileError(key, f"not valid TOML: {exc}", source) from None
    except UnicodeDecodeError:
        raise CampaignFileError(key, f"{path}: not a UTF-8 text (TOML) file", source) from None


def _moved_base(spec, frm: Path, to: Path | None):
    """A ``base`` written in a file of directory ``frm``, as a file of directory ``to`` writes it."""
    if not isinstance(spec, str) or spec in builtin_scenarios() or Path(spec).is_absolute():
        return spec
    target = frm / spec
    if to is None:
        return str(target)
    try:
        return os.path.relpath(target, to)
    except ValueError:  # another drive
        return str(target.resolve())


def _flatten(data: dict, source: str, here: Path | None, chain: tuple = ()) -> tuple[dict, dict | None, list]:
    """The campaign table ``data`` with its ``extends`` and ``axes`` applied (a table with neither).

    Returns the table, the name in the files of each of its grids and cases (``{"grids": [...],
    "cases": [...]}``; None for a table without ``extends`` or ``axes``, returned as it is) and
    its own axes.  The extended file is read and flattened the same way (a file that extends
    itself, directly or not, is an error); its grids and cases come first, their relative bases
    rewritten relative to ``here``; then the ``[axes]`` multiply every grid and case.
    """
    if "extends" not in data and "axes" not in data:
        return data, None, []
    for k in ("extends", "axes", "grid", "grids", "cases"):
        if k in data and not isinstance(data[k], _TOP[k]):
            raise CampaignFileError(k, f"expected {_TOP[k].__name__}, got {data[k]!r}", source)
    out = {k: v for k, v in data.items() if k not in ("extends", "axes", "grid", "grids", "cases")}
    grids, cases = [], []
    labels = {"grids": [], "cases": []}  # the name of each grid and case in the files, for errors
    if "extends" in data:
        path = _campaign_path(data["extends"], here, "extends", source)
        if path.resolve() in chain or (here is not None and path.resolve() == (here / source).resolve()):
            raise CampaignFileError("extends", f"{data['extends']!r} extends this file again (a cycle)", source)
        parent, own, _ = _flatten(_read_toml(path, "extends", source), path.name, path.parent, chain + (path.resolve(),))
        _check_top(parent, path.name)
        frm = path.parent
        for k in _INHERITED:
            if k in parent and k not in out:
                out[k] = _moved_base(parent[k], frm, here) if k == "base" else parent[k]
        inherited = ([parent["grid"]] if "grid" in parent else []) + list(parent.get("grids", []))
        own = own or {"grids": (["grid"] if "grid" in parent else [])
                      + [f"grids[{n}]" for n in range(len(parent.get("grids", [])))],
                      "cases": [f"cases[{n}]" for n in range(len(parent.get("cases", [])))]}
        for g, label in zip(inherited, own["grids"]):
            grids.append({k: [_moved_base(b, frm, here) for b in v] if k == "base" and isinstance(v, list) else v
                          for k, v in g.items()} if isinstance(g, dict) else g)
            labels["grids"].append(label if ":" in label else f"{path.name}:{label}")
        for c, label in zip(parent.get("cases", []), own["cases"]):
            cases.append({k: _moved_base(v, frm, here) if k == "base" else v for k, v in c.items()}
                         if isinstance(c, dict) else c)
            labels["cases"].append(label if ":" in label else f"{path.name}:{label}")
    grids += ([data["grid"]] if "grid" in data else []) + list(data.get("grids", []))
    labels["grids"] += (["grid"] if "grid" in data else []) + [f"grids[{n}]" for n in range(len(data.get("grids", [])))]
    cases += list(data.get("cases", []))
    labels["cases"] += [f"cases[{n}]" for n in range(len(data.get("cases", [])))]
    axes = data.get("axes", {})
    for k, vals in axes.items():
        if not isinstance(vals, list) or not vals:
            raise CampaignFileError(f"axes.{k}", f"expected a non-empty list of values, got {vals!r}", source)
    if axes:
        if not grids and not cases:
            grids, labels["grids"] = [{}], ["axes"]
        for kind, tables in (("grids", grids), ("cases", cases)):
            for t, label in zip(tables, labels[kind]):
                clash = [k for k in axes if isinstance(t, dict) and k in t]
                if clash:
                    raise CampaignFileError(f"axes.{clash[0]}", f"also a key of {label}: give it in one place", source)
        grids = [{**axes, **g} if isinstance(g, dict) else g for g in grids]
        n_combos = math.prod(len(v) for v in axes.values())
        cases = [{**dict(zip(axes, combo)), **c} if isinstance(c, dict) else c
                 for c in cases for combo in itertools.product(*axes.values())]
        labels["cases"] = [label for label in labels["cases"] for _ in range(n_combos)]
    if grids:
        out["grids"] = grids
    if cases:
        out["cases"] = cases
    return out, labels, list(axes)


def campaign_from_dict(data: dict, source: str = "<campaign>", here: Path | None = None) -> Campaign:
    """Check a campaign table key by key and build (and check) every variant.

    Parameters
    ----------
    data : dict
        The parsed campaign TOML.
    source : str
        The file name used in error messages.
    here : Path, optional
        Directory that relative ``base`` and ``extends`` paths start from.

    Raises
    ------
    CampaignFileError
        Naming the file and the bad key.
    """
    data, labels, own_axes = _flatten(data, source, here)
    _check_top(data, source)

    def name(origin: str, key: str) -> str:
        return f"axes.{key}" if key in own_axes else f"{origin}.{key}"

    specs = [(o, ov, None) for o, ov in _grid_products(data, source, labels and labels["grids"], name)]
    case_labels = labels["cases"] if labels else [f"cases[{n}]" for n in range(len(data.get("cases", [])))]
    for n, (label, case) in enumerate(zip(case_labels, data.get("cases", []))):
        if not isinstance(case, dict) or not case:
            raise CampaignFileError(label, "expected a non-empty table of dotted keys", source)
        specs.append((label, list(case.items()), n))
    if not specs:
        specs = [("", [], None)]
    if "base" not in data and any(not any(k == "base" for k, _ in ov) for _, ov, _ in specs):
        raise CampaignFileError("base", "missing (a built-in scenario name or a path)", source)

    camp = Campaign(data["name"], data.get("description", ""), source, tuple(data["seeds"]),
                    float(data["duration"]) if "duration" in data else None, [])
    axes: dict[str, list] = {}
    for origin, ov, _ in specs:
        for k, v in ov:
            axes.setdefault(k, []).append(v)
    camp.axes = [k for k in axes if not (k == "base" and len(set(map(str, axes[k]))) == 1)]
    camp.column_types = {k: _column_type(axes[k]) for k in camp.axes if k != "base"}
    clash = [k for k in camp.column_types if k in RUN_COLUMNS or k in FAULT_COLUMNS]
    if clash:
        raise CampaignFileError(clash[0], "not a dotted scenario key", source)
    if "summary_by" in data:
        known = set(camp.axes) | {"base", "surface", "kind"}
        bad = [c for c in data["summary_by"] if not isinstance(c, str) or c not in known]
        if bad or not data["summary_by"]:
            raise CampaignFileError("summary_by", f"expected a list of grid keys, base, surface or kind; "
                                    f"got {bad[0] if bad else '[]'!r}", source)
        camp.summary_by = list(data["summary_by"])

    seen = {}
    for index, (origin, ov, case_index) in enumerate(specs):
        base = data.get("base")
        rest = []
        for k, v in ov:
            if k == "base":
                if not isinstance(v, str):
                    raise CampaignFileError(name(origin, "base"), f"expected a scenario name or path, got {v!r}", source)
                base = v
            else:
                rest.append((k, v))
        if base not in camp._bases:
            camp._bases[base] = _resolve_base(base, here, name(origin, "base") if origin else "base", source)
        values = {k: column_value(v, camp.column_types[k]) for k, v in rest}
        variant = {"index": index, "origin": origin, "case": case_index,
                   "base": base, "overrides": rest, "values": values}
        try:
            raw = camp.variant_raw(variant)
        except KeyError as exc:
            bad = next(k for k, _ in rest if k.startswith(exc.args[0]))
            raise CampaignFileError(name(origin, bad), f"names no key of the base scenario ({exc.args[0]} does not exist)",
                                    source) from None
        try:
            scenario_from_dict(raw, f"{Path(base).name} with {origin}")
        except ScenarioFileError as exc:
            key = next((k for k, _ in rest if _same_key(k, exc.key)), None)
            where = name(origin, key) if key else (origin or "base")
            raise CampaignFileError(where, f"variant {dict(rest)!r}: {exc}", source) from None
        rid = run_id(values, base, 0, camp.duration)
        if rid in seen:
            raise CampaignFileError(origin, f"the same variant as {seen[rid]}", source)
        seen[rid] = f"{origin} {dict(rest)!r}"
        camp.variants.append(variant)
    return camp


def _same_key(grid_key: str, scenario_key: str) -> bool:
    """Whether a scenario error key (``faults[0].value_deg``) lies under a grid key (``faults.0``)."""
    norm = scenario_key.replace("[", ".").replace("]", "")
    return norm == grid_key or norm.startswith(grid_key + ".") or grid_key.startswith(norm + ".")


def load_campaign(spec: str | Path) -> Campaign:
    """A built-in campaign by name, or a campaign TOML file."""
    spec = str(spec)
    if spec in builtin_campaigns():
        path = Path(str(resources.files("emmae.sim").joinpath("campaigns", f"{spec}.toml")))
    else:
        path = Path(spec)
        if not path.is_file():
            raise CampaignFileError("<file>", f"no such campaign file or built-in (built-ins: {', '.join(builtin_campaigns())})",
                                    spec)
    return campaign_from_dict(_read_toml(path, "<toml>", path.name), path.name, path.parent)


# --------------------------------------------------------------------------- worker side

_FUNCTIONS: dict = {}


def _functions(aircraft, **structure):
    """The generated functions of an aircraft and FDI structure (``FunctionSet``'s measurement set,
    gust and rate states, float filters; the defaults' where not given), built once per worker process."""
    from emmae.codegen.fdi_settings import structure as default_structure

    structure = {**default_structure(None), **structure}
    key = (aircraft, tuple(sorted(structure.items())))
    if key not in _FUNCTIONS:
        from emmae.codegen import FunctionSet

        _FUNCTIONS[key] = FunctionSet(aircraft, **structure)
    return _FUNCTIONS[key]


def warm(aircraft=None, **structure) -> bool:
    """Build an aircraft's functions in this process now (``client.run(warm)`` on every worker)."""
    _functions(aircraft, **structure)
    return True


def result_rows(run: Run, campaign: str, column_types: dict, metrics: dict | None, second_stage=None,
                error: str | None = None, wall: float | None = None, sim: float | None = None) -> list[dict]:
    """The results-table rows of one run: one per injected fault, or one if it has none or failed."""
    base = {c: None for c in RUN_COLUMNS}
    base.update(run_id=run.run_id, campaign=campaign, variant=run.variant, case=run.case, seed=run.seed,
                base=Path(run.base).stem if run.base.endswith(".toml") else run.base, error=error, wall_time=wall,
                sim_time=sim, second_stage=second_stage, scenario=run.raw.get("name"))
    for k in column_types:
        base[k] = run.values.get(k)
    if metrics is not None:
        for k in ("duration", "stopped", "stop_reason", "false_alarm_time", "declarations", "skipped_samples"):
            base[k] = metrics.get(k)
        for group in ("state_rmse", "measurement_rmse", "disturbance"):
            for n, v in (metrics.get(group) or {}).items():
                base[f"{group}_{n}"] = v
    # a fault scheduled after the run's end was never injected
    faults = [f for f in (metrics or {}).get("faults") or [] if f["start"] < metrics["duration"]]
    if not faults:
        return [{**base, **{c: None for c in FAULT_COLUMNS}}]
    return [{**base, "fault_index": n, **{c: f.get(c) for c in FAULT_COLUMNS[1:]}} for n, f in enumerate(faults)]


def run_batch(runs: list[Run], campaign: str, column_types: dict, logs_dir: str | None = None,
              engine: str | None = None) -> list[dict]:
    """Fly runs one after the other in this process (a Dask task); never raises for a failing run.

    ``engine`` overrides the runs' engine of the closed loop (both give the same numbers)."""
    from ..runner import run_scenario

    rows = []
    for run in runs:
        t0 = time.perf_counter()
        try:
            sc = scenario_from_dict(copy.deepcopy(run.raw), run.source)
            fs = _functions(sc.aircraft, **structure_of(sc))
            t1 = time.perf_counter()
            sc, result, m = run_scenario(sc, run.seed, functions=fs, engine=engine)
            sim = time.perf_counter() - t1
            if logs_dir is not None:
                _write_logs(Path(logs_dir) / run.run_id, sc, result, m)
            rows += result_rows(run, campaign, column_types, m, sc.second_stage,
                                wall=time.perf_counter() - t0, sim=sim)
        except Exception as exc:  # a failing run is a result, the campaign goes on
            rows += result_rows(run, campaign, column_types, None, error=f"{type(exc).__name__}: {exc}",
                                wall=time.perf_counter() - t0)
    return rows


def _write_logs(out: Path, sc, r, m) -> None:
    from emmae.fdi.replay import write_outputs

    out.mkdir(parents=True, exist_ok=True)
    r.write_timeseries(out / "timeseries.csv")
    if r.fdi_p is not None:
        write_outputs(out, r.fdi_names, r.fdi_table(), r.events, r.skipped, r.config.fdi_kind,
                      extra={"scenario": sc.name, "seed": r.config.seed})
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")


# --------------------------------------------------------------------------- results store

def columns_of(camp: Campaign) -> list[str]:
    return RUN_COLUMNS[:7] + list(camp.column_types) + RUN_COLUMNS[7:] + FAULT_COLUMNS


def arrow_schema(columns: list[str], column_types: dict):
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "bool": pa.bool_(), "float64": pa.float64()}
    kinds = {**_TYPES, **column_types}
    return pa.schema([(c, types[kinds.get(c, "float64")]) for c in columns])


class ResultsStore:
    """``results.parquet`` (rewritten after every task) and ``results.csv`` (appended) of a campaign directory."""

    def __init__(self, out: Path, columns: list[str], column_types: dict):
        self.out = out
        self.columns = columns
        self.axes = set(column_types)
        self.schema = arrow_schema(columns, column_types)
        self.rows: list[dict] = []
        self.parquet = out / "results.parquet"
        self.csv = out / "results.csv"

    def load(self) -> set[str]:
        """Read earlier results (``--resume``); the run ids already done.

        The earlier table may lack axis columns this campaign has (a grid or case added to the
        file since): its rows did not set those keys, and hold nothing there.  Any other
        difference in the columns is another campaign's table, or another version's."""
        import pyarrow.parquet as pq

        if self.parquet.exists():
            try:
                table = pq.read_table(self.parquet)
            except Exception as exc:  # ArrowInvalid, OSError on a truncated or foreign file
                raise CampaignError(f"{self.parquet}: not a readable results table ({type(exc).__name__}: {exc}); "
                                    "move it away to fly the campaign afresh") from None
            old = table.column_names
            added = [c for c in self.columns if c not in old]
            if not set(old) <= set(self.columns) or not set(added) <= self.axes:
                raise CampaignError(f"{self.parquet}: its columns are not this campaign's (another campaign's "
                                    "results, or a table written by another version of emmae?)")
            self.rows = [{**dict.fromkeys(added), **r} for r in table.to_pylist()]
        self._write_parquet()
        self._rewrite_csv()
        return {r["run_id"] for r in self.rows}

    def start(self) -> None:
        self.rows = []
        self._write_parquet()
        self._rewrite_csv()

    def add(self, rows: list[dict]) -> None:
        """Keep ``rows``: both files hold them on return, or, if interrupted, once :meth:`sync` has run."""
        self.rows += rows
        with open(self.csv, "a", newline="") as fh:
            w = csv.writer(fh)
            for r in rows:
                w.writerow(["" if r[c] is None else r[c] for c in self.columns])
        self._write_parquet()

    def sync(self) -> None:
        """Rewrite both files from the rows kept, after an :meth:`add` a Ctrl-C stopped half way
        (each file is replaced whole; a second Ctrl-C waits until both are written)."""
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            self._write_parquet()
            self._rewrite_csv()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)

    def _write_parquet(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        tmp = self.parquet.with_suffix(".parquet.tmp")
        pq.write_table(pa.Table.from_pylist(self.rows, schema=self.schema), tmp)
        os.replace(tmp, self.parquet)

    def _rewrite_csv(self) -> None:
        tmp = self.csv.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow(["" if r[c] is None else r[c] for c in self.columns])
        os.replace(tmp, self.csv)


# --------------------------------------------------------------------------- driver

@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` did: runs flown now, runs skipped (done before), failed runs, wall time [s]."""

    out: Path
    total: int
    flown: int
    skipped: int
    failed: int
    wall: float
    interrupted: bool = False


def prepare_out(out) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"--out {out}: cannot create it ({exc.strerror})") from None
    return out


#: The file a campaign holds locked in its output directory while it writes there.
LOCK_NAME = ".emmae-campaign.lock"


@contextlib.contextmanager
def out_lock(out: Path):
    """Hold ``out``'s campaign lock (an advisory ``flock`` on :data:`LOCK_NAME`, released with the
    process): two campaigns writing into one directory would interleave their results tables.

    Raises
    ------
    CampaignError
        When another process holds it.  Where ``fcntl`` does not exist (Windows) nothing is locked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX
        yield
        return
    fh = open(out / LOCK_NAME, "a+")
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise CampaignError(f"--out {out}: another campaign is writing into it (it holds {out / LOCK_NAME}); "
                                "wait for it or choose another directory") from None
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    finally:
        fh.close()


def connect(workers: int | None = None, scheduler: str | None = None, timeout: float = 8.0):
    """A ``distributed.Client``: an in-process ``LocalCluster`` of ``workers`` processes, or the cluster at ``scheduler``.

    Raises
    ------
    CampaignError
        When the scheduler does not answer within ``timeout`` [s].
    """
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f"{timeout}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"scheduler {scheduler}: not reachable within {timeout:g} s ({type(exc).__name__})") from None
    n = workers or os.cpu_count() or 1
    # the worker processes inherit an ignored SIGINT: a Ctrl-C reaches the driver only, which stops them cleanly;
    # their logs are kept to CRITICAL: a worker's heartbeat racing the shutdown logs a traceback at ERROR, and a
    # run's own failure reaches the results table, not the log
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if threading.current_thread() is threading.main_thread() else None
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.CRITICAL)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster


def batch_size(n_runs: int, n_workers: int) -> int:
    """Runs per task: enough tasks to balance the workers (about 8 per worker), at most 8 runs in one."""
    return max(1, min(8, n_runs // max(1, 8 * n_workers)))


def run_campaign(camp: Campaign, out, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
                 keep_logs: bool = False, progress: bool | None = None, client=None, runs_per_task: int | None = None,
                 summary: bool = True, engine: str | None = None) -> CampaignOutcome:
    """Fly a campaign and write its results and summary into ``out``.

    Parameters
    ----------
    camp : Campaign
    out : str or Path
        Output directory (created).
    workers : int, optional
        Worker processes of the local cluster (default: the machine's cores).
    scheduler : str, optional
        Address of a running ``dask scheduler`` (``tcp://host:port``) instead of a local cluster.
    resume : bool
        Keep ``out``'s results and fly only the runs missing from them
        (without it, a directory that holds results is refused).
    keep_logs : bool
        Write each run's time series, FDI outputs, events and metrics to ``out/runs/<run id>/``.
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    client : distributed.Client, optional
        An existing client to use (not closed here).
    runs_per_task : int, optional
        Runs per Dask task (default :func:`batch_size`).
    summary : bool
        Write ``summary.md``, ``summary.json`` and the figures at the end.
    engine : {"auto", "python", "compiled"}, optional
        The closed loop's engine for every run (default: each scenario's; the engines give the
        same numbers, so the run ids and results do not depend on it).

    Returns
    -------
    CampaignOutcome
        A Ctrl-C ends the campaign early with ``interrupted`` set; what finished is kept.

    Raises
    ------
    CampaignError
        ``out`` is not usable, holds another campaign's results, or another campaign is writing
        into it (:func:`out_lock`), or the campaign has more than :data:`MAX_RUNS` runs.
    """
    if camp.n_runs > MAX_RUNS:
        raise CampaignError(f"campaign {camp.name!r} has {camp.n_runs:,} runs, more than {MAX_RUNS:,} "
                            f"(seeds {camp.seeds[0]}-{camp.seeds[1]}: a typo?)")
    out = prepare_out(out)
    with out_lock(out):
        return _run_campaign(camp, out, workers, scheduler, resume, keep_logs, progress, client, runs_per_task,
                             summary, engine)


def _run_campaign(camp, out, workers, scheduler, resume, keep_logs, progress, client, runs_per_task, summary,
                  engine) -> CampaignOutcome:
    from distributed import as_completed
    from tqdm import tqdm

    columns = columns_of(camp)
    store = ResultsStore(out, columns, camp.column_types)
    from .summary import read_meta

    meta = out / "campaign.json"
    earlier = read_meta(out).get("name", camp.name) if resume else camp.name
    if earlier != camp.name:
        raise CampaignError(f"--out {out}: holds the results of campaign {earlier!r}, not {camp.name!r}")
    if not resume and store.parquet.is_file():
        raise CampaignError(f"--out {out}: already holds results; continue them with --resume or choose another directory")
    meta.write_text(json.dumps(
        {"name": camp.name, "description": camp.description, "source": camp.source, "seeds": list(camp.seeds),
         "duration": camp.duration, "axes": camp.axes, "runs": camp.n_runs, "summary_by": camp.summary_by},
        indent=2) + "\n")
    done = store.load() if resume else (store.start() or set())
    todo = [r for r in camp.runs() if r.run_id not in done]
    skipped = camp.n_runs - len(todo)
    logs = str(out / "runs") if keep_logs else None
    t0 = time.perf_counter()
    flown = failed = 0
    interrupted = False
    own = client is None
    cluster = None
    if todo:
        if own:
            client, cluster = connect(workers, scheduler)
        try:
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            size = runs_per_task or batch_size(len(todo), n_workers)
            batches = [todo[i:i + size] for i in range(0, len(todo), size)]
            futures = [client.submit(run_batch, b, camp.name, camp.column_types, logs, engine, pure=False) for b in batches]
            sizes = {f.key: len(b) for f, b in zip(futures, batches)}
            show = sys.stderr.isatty() if progress is None else progress
            bar = tqdm(total=len(todo), unit="run", desc=camp.name, disable=not show, smoothing=0.1)
            try:
                for fut in as_completed(futures):
                    try:
                        rows = fut.result()
                    except Exception as exc:  # the task itself died (worker lost): every run of it failed
                        batch = batches[futures.index(fut)]
                        rows = [row for r in batch for row in
                                result_rows(r, camp.name, camp.column_types, None, error=f"{type(exc).__name__}: {exc}")]
                    store.add(rows)
                    bar.update(sizes[fut.key])
            except KeyboardInterrupt:
                interrupted = True
                for f in futures:
                    f.cancel()
                store.sync()
            finally:
                bar.close()
                new = [r for r in store.rows if r["run_id"] not in done]
                flown = len({r["run_id"] for r in new})
                failed = len({r["run_id"] for r in new if r["error"]})
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    outcome = CampaignOutcome(out, camp.n_runs, flown, skipped, failed, time.perf_counter() - t0, interrupted)
    if summary:
        from .summary import write_summary

        write_summary(out)
    return outcome
