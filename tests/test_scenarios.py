"""Scenario files, the simulate/replay/scenarios commands, golden metrics and the comparison table."""
import csv
import json
import math
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

import pytest

from emmae.cli.main import main
from emmae.sim.runner import golden_differences, golden_record
from emmae.sim import ScenarioFileError, Simulation
from emmae.sim.metrics import metrics
from emmae.sim.report import BEGIN, END, update_readme
from emmae.sim.scenario import builtin_scenarios, load_scenario, scenario_from_dict

GOLDEN = Path(__file__).parent / "golden"
UPDATE = "emmae golden golden-short --write tests/golden/golden-short.json"

SHORT = """
name = "short"
description = "a short run"
[simulation]
duration = 12.0
seed = 4
[fdi]
supervisor = true
second_stage = true
[[faults]]
surface = "de2"
kind = "lock"
start = 3.0
end = 9.0
value_deg = 4.0
"""


def test_builtin_scenarios_load():
    names = builtin_scenarios()
    for required in ("paper-vi", "paper-vii", "paper-viii", "paper-viii-nofault", "paper-viii-nofault-nosup",
                     "paper-ix", "paper-x", "golden-short"):
        assert required in names
    vii = load_scenario("paper-vii")
    assert vii.config.fdi.supervisor.enabled and len(vii.config.faults) == 5
    assert [f.surface for f in vii.config.faults] == ["da1", "da2", "dr", "de1", "de2"]
    assert vii.config.faults.faults[0].value == pytest.approx(-math.radians(1.0))
    assert load_scenario("paper-viii").config.turbulence == "severe"
    assert load_scenario("paper-viii").config.guidance is not None
    assert not load_scenario("paper-vi").config.fdi.supervisor.enabled


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_builtin_scenario_flies(compiled, name):
    sc = load_scenario(name)
    sc.config.duration = 15.0  # the full runs are `emmae table`'s job
    r = Simulation(sc.config, compiled).run()
    assert r.stopped is None and len(r.t) == 1501
    m = metrics(r, name)
    assert m["stopped"] is None


@pytest.mark.parametrize("patch,key", [
    ({"simulation": {"duratoin": 3.0}}, "simulation.duratoin"),
    ({"simulation": {"duration": "long"}}, "simulation.duration"),
    ({"simulation": {"turbulence": "hurricane"}}, "simulation.turbulence"),
    ({"faults": [{"surface": "flap", "kind": "lock", "start": 1.0}]}, "faults[0].surface"),
    ({"faults": [{"surface": "da1", "kind": "lock"}]}, "faults[0].start"),
    ({"faults": [{"surface": "da1", "kind": "jam", "start": 1.0}]}, "faults[0].kind"),
    ({"faults": [{"surface": "da1", "kind": "lock", "start": 1.0, "end": 5.0},
                 {"surface": "da1", "kind": "lock", "start": 2.0, "end": 3.0}]}, "faults"),
    ({"fdi": {"floor": 0.5}}, "fdi.floor"),
    ({"fdi": {"declare_threshold": 1.5}}, "fdi"),
    ({"guidance": {"waypoints": [[0, 0, 100]]}}, "guidance.waypoints[0]"),
    ({"guidance": {"waypoints": [[0, 0, 100, 30], [500, 0, 100, float("nan")]]}}, "guidance.waypoints[1]"),
    ({"guidance": {"waypoints": [[0, 0, 100, 0], [500, 0, 100, 30]]}}, "guidance.waypoints[0]"),
    ({"guidance": {"waypoints": [[float("inf"), 0, 100, 30], [500, 0, 100, 30]]}}, "guidance.waypoints[0]"),
    ({"simulation": {"steady_wind": [float("nan"), 0.0, 0.0]}}, "simulation.steady_wind"),
    ({"simulation": {"steady_wind": [1.0, 0.0]}}, "simulation.steady_wind"),
    ({"simulation": {"speed": -30.0}}, "simulation.speed"),
    ({"simulation": {"speed": float("nan")}}, "simulation.speed"),
    ({"extra": 1}, "extra"),
    ({"fdi": {"preset": "fast"}}, "fdi.preset"),
    ({"injection": {"amplitude_deg": -1.0}}, "injection"),
    ({"injection": {"frequencies_hz": [1.0, 1.0]}}, "injection"),
    ({"injection": {"phase": 1.0}}, "injection.phase"),
    ({"injection": {"healthy": 1}}, "injection.healthy"),
    ({"injection": 1.0}, "injection"),
])
def test_malformed_scenarios_name_the_key(patch, key):
    data = {"name": "x", **patch}
    with pytest.raises(ScenarioFileError) as err:
        scenario_from_dict(data, "x.toml")
    assert err.value.key == key and key in str(err.value)


def test_golden_scenario_metrics_and_events_are_unchanged():
    stored = json.loads((GOLDEN / "golden-short.json").read_text())
    new = json.loads(json.dumps(golden_record("golden-short")))  # the same rounding and types as the file
    diffs = golden_differences(new, stored)
    assert not diffs, f"golden-short changed ({len(diffs)} differences: {'; '.join(diffs[:8])}); " \
                      f"if deliberate, update with: {UPDATE}"
    # and what the stored values say
    # (wrong_isolation, another surface's p above 0.9 for a moment, is recorded, not required absent:
    # with sensor-matched Rv the other aileron passes 0.9 for 0.1 s when da1 locks)
    # (since q_isolated, the stored seed declares the rudder for 2.01 s as da2's fast square float
    # ends: 1 of golden-short's first 20 seeds, 0 of 20 with q_isolated = 0; README, "Diagnosis
    # beyond the paper")
    assert all(f["declared"] is not None for f in stored["metrics"]["faults"])
    declared = {e["surface"] for e in stored["events"] if e["kind"] == "declared"}
    assert {f["surface"] for f in stored["metrics"]["faults"]} <= declared
    # the false-alarm time is what the event list says: declarations that start outside a fault
    # of their surface, until their removal
    windows = [(f.surface, f.start, f.end) for f in load_scenario("golden-short").config.faults]
    false = 0.0
    for e in stored["events"]:
        if e["kind"] == "declared" and not any(s == e["surface"] and a <= e["t"] <= b for s, a, b in windows):
            end = next(x["t"] for x in stored["events"] if x["surface"] == e["surface"] and x["kind"] == "removed"
                       and x["t"] > e["t"])
            false += end - e["t"]
    assert stored["metrics"]["false_alarm_time"] == pytest.approx(false, abs=0.011)


def test_golden_comparison_sees_every_field():
    rec = {"metrics": {"faults": [{"isolation": 1.0, "kind": "lock"}], "seed": 1}, "events": [{"t": 1.0}]}
    assert golden_differences(rec, rec) == []
    changed = json.loads(json.dumps(rec))
    changed["metrics"]["faults"][0]["isolation"] = 1.1
    changed["events"].append({"t": 2.0})
    changed["metrics"]["seed"] = 2
    d = golden_differences(changed, rec)
    assert len(d) == 3 and any("isolation" in x for x in d) and any("events" in x for x in d)


def test_simulate_command_writes_everything(tmp_path):
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out), "--no-progress", "--seed", "9"]) == 0
    for name in ("timeseries.csv", "fdi.csv", "events.json", "metrics.json", "controls.png",
                 "probabilities.png", "state_estimate.png", "deflections.png",
                 "filtered_probabilities.png", "flight.png", "wind.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.reader(open(out / "timeseries.csv")))
    assert rows[0][:3] == ["t", "pn", "pe"] and len(rows) == 1 + 1201
    assert json.loads((out / "timeseries.units.json").read_text())["V"] == "m/s"
    m = json.loads((out / "metrics.json").read_text())
    assert m["seed"] == 9 and m["faults"][0]["surface"] == "de2" and m["faults"][0]["declared"] is not None
    ev = json.loads((out / "events.json").read_text())
    assert ev["events"][0]["surface"] == "de2" and ev["scenario"] == "short"


def test_outputs_load_in_one_pandas_call_and_the_log_replays(tmp_path):
    import pandas as pd

    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out), "--no-figures", "--log"]) == 0
    ts, fdi = pd.read_csv(out / "timeseries.csv"), pd.read_csv(out / "fdi.csv")
    assert len(ts) == 1201 and all(dt.kind in "fi" for dt in ts.dtypes) and ts["V"].between(20, 40).all()
    assert len(fdi) == 1201 and all(dt.kind in "fi" for dt in fdi.dtypes)
    pq = pd.read_parquet(out / "timeseries.parquet")
    assert list(pq.columns[:len(ts.columns)]) == list(ts.columns) and "P_nf" in pq.columns
    assert abs(pq["V"] - ts["V"]).max() < 1e-6 and abs(pq["P_nf"] - fdi["P_nf"]).max() < 1e-9
    assert main(["replay", str(out / "log.csv"), "--out", str(tmp_path / "rep"), "--supervisor"]) == 0
    rep = pd.read_csv(tmp_path / "rep" / "fdi.csv")
    assert abs(rep["P_nf"].to_numpy() - fdi["P_nf"].to_numpy()).max() < 1e-9


def test_replay_command(tmp_path, compiled):
    sc = scenario_from_dict(tomllib.loads(SHORT))
    r = Simulation(sc.config, compiled).run()
    r.write_log(tmp_path / "log.csv")
    assert main(["replay", str(tmp_path / "log.csv"), "--out", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "fdi.csv").exists()
    (tmp_path / "bad.csv").write_text("time,p\n0,0\n")
    assert main(["replay", str(tmp_path / "bad.csv"), "--out", str(tmp_path / "rep2")]) == 2


def test_bad_scenario_exit_code(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "no such scenario" in capsys.readouterr().err


def test_scenarios_command(capsys):
    assert main(["scenarios"]) == 0
    assert "paper-vii" in capsys.readouterr().out


def test_readme_table_is_replaced_between_markers(tmp_path):
    p = tmp_path / "README.md"
    p.write_text(f"intro\n{BEGIN}\nold table\n{END}\noutro\n")
    update_readme(p, "| new |")
    assert p.read_text() == f"intro\n{BEGIN}\n| new |\n{END}\noutro\n"


def test_the_injection_table_has_one_key_per_setting():
    from dataclasses import fields

    from emmae.allocation import InjectionSettings

    sc = scenario_from_dict({"name": "x", "injection": {"amplitude_deg": 2.0, "frequencies_hz": [0.5, 0.9],
                                                        "start": 3.0, "pause": False, "healthy": True}}, "x.toml")
    assert sc.config.injection == InjectionSettings(2.0, (0.5, 0.9), 3.0, False, True)
    assert len(fields(InjectionSettings)) == 5
