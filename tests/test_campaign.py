"""Campaigns: campaign files, a real two-worker LocalCluster, resume, failing runs, statistics."""
import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from emmae.cli.main import main
from emmae.sim.campaign import builtin_campaigns, load_campaign, order_stat, statistics
from emmae.sim.errors import CampaignFileError
from emmae.sim.runner import run_scenario
from emmae.sim.scenario import scenario_from_dict

BASE = """
name = "tiny"
description = "8 s straight and level, one lock at 2-6 s"
[simulation]
duration = 8.0
seed = 1
turbulence = "none"
[fdi]
supervisor = true
[[faults]]
surface = "da1"
kind = "lock"
start = 2.0
end = 6.0
value_deg = -5.0
"""

SMALL = """
name = "small"
description = "two surfaces x two seeds, and a case that cannot run"
base = "tiny.toml"
seeds = [1, 2]
[grid]
"faults.0.surface" = ["da1", "de1"]
[[cases]]
"simulation.aircraft" = "no-such-aircraft.toml"
"""


@pytest.fixture
def spec(tmp_path):
    (tmp_path / "tiny.toml").write_text(BASE)
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def _write(tmp_path, text):
    (tmp_path / "tiny.toml").write_text(BASE)
    (tmp_path / "latin1.toml").write_bytes('name = "caf\xe9"\n'.encode("latin-1"))  # not UTF-8
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def test_the_q_isolated_tuning_campaigns_load_apart_from_the_checks():
    """The tuning sets q_isolated was chosen on (README): robustness's bases at seed 7 (150 faults
    x 6 values) and paper-vii / paper-viii at seeds 21-28; the checks fly other seeds."""
    from importlib import resources

    here = resources.files("emmae.sim").joinpath("campaigns", "tuning")
    grid = load_campaign(here / "q-isolated.toml")
    assert grid.n_runs == 150 * 6 and grid.seeds == (7, 7)
    assert {v["values"]["fdi.q_isolated"] for v in grid.variants} == {0.0, 3e-4, 5e-4, 7e-4, 1e-3, 3e-3}
    paper = load_campaign(here / "q-isolated-paper.toml")
    assert paper.n_runs == 2 * 4 * 8 and paper.seeds == (21, 28)
    assert load_campaign("robustness").seeds[0] != 7 and load_campaign("paper-seeds").seeds == (1, 20)


def test_the_declared_excitation_tuning_campaigns_load_apart_from_their_checks():
    """declared_hz and declared_deg were tuned on paper-vii / paper-viii seeds 21-28 and robustness's bases
    at seed 7; declared_deg was checked on the paper scenarios' seeds 1-20 and robustness seed 1 (README)."""
    from importlib import resources

    here = resources.files("emmae.sim").joinpath("campaigns", "tuning")
    for name, axis in (("declared-hz-paper", "fdi.declared_hz"), ("declared-deg-paper", "fdi.declared_deg")):
        c = load_campaign(here / f"{name}.toml")
        assert c.n_runs == 2 * 4 * 8 and c.seeds == (21, 28)
        assert {v["values"][axis] for v in c.variants} == {0.0, 2.0, 3.0, 4.0}
    losses = load_campaign(here / "declared-deg-losses.toml")
    assert losses.seeds == (7, 7) and losses.n_runs == 4 * (60 + 60 + 40)
    check = load_campaign(here / "declared-deg-check-robustness.toml")
    rob = load_campaign("robustness")
    per_seed = rob.n_runs // (rob.seeds[1] - rob.seeds[0] + 1)
    assert check.seeds == (1, 1) and check.n_runs == 3 * per_seed  # three values on robustness's first seed
    paper = load_campaign(here / "declared-deg-check-paper.toml")
    assert paper.seeds == (1, 20) and paper.n_runs == 7 * 3 * 20
    both = load_campaign(here / "injection-declared-paper.toml")
    assert both.seeds == (1, 20) and both.n_runs == 3 * 2 * 2 * 20
    nofault = load_campaign(here / "declared-deg-check-nofault.toml")
    assert nofault.seeds == (1, 20) and nofault.n_runs == (2 * 2 + 2) * 20 and nofault.duration == 300.0
    decay = load_campaign(here / "dwell-decay-check-robustness.toml")
    assert decay.seeds == (1, 1) and decay.n_runs == 2 * per_seed
    assert load_campaign(here / "dwell-decay-check-paper.toml").n_runs == 5 * 2 * 20
    floats = load_campaign(here / "fast-floats-q-delta.toml")
    assert floats.seeds == (7, 7) and floats.n_runs == 2 * 3 * 5 * 3 * 3 * 2  # bases, turbulences, ..., q_delta
    for name, axis, values in (("fast-floats-excitation", "fdi.frequency", {1.0, 1.3, 0.7}),
                               ("fast-floats-spread", "fdi.spread", {0.0, 0.15, 0.3})):
        c = load_campaign(here / f"{name}.toml")  # sine and square floats of periods 1 and 2 s, seed 7
        assert c.seeds == (7, 7) and c.n_runs == 3 * 2 * 3 * 5 * 3 * 2 * 2  # values, bases, ..., periods, kinds
        assert {v["values"][axis] for v in c.variants} == values
    rates = load_campaign(here / "fast-floats-rates.toml")  # the rate states over five q_rate values
    assert rates.seeds == (7, 7) and rates.n_runs == 5 * 2 * 3 * 5 * 3 * 2 * 2
    assert {(v["values"]["fdi.rate_states"], v["values"]["fdi.q_rate"]) for v in rates.variants} == {
        (True, q) for q in (0.1, 0.3, 1.0, 3.0, 10.0)}
    rob = load_campaign("robustness")
    per_seed = rob.n_runs // (rob.seeds[1] - rob.seeds[0] + 1)
    tune, check = load_campaign(here / "rates-robustness.toml"), load_campaign(here / "rates-check-robustness.toml")
    assert tune.seeds == (7, 7) and tune.n_runs == 5 * per_seed  # q_rate chosen on seed 7 ...
    assert {v["values"]["fdi.q_rate"] for v in tune.variants} == {0.01, 0.03, 0.1, 0.3, 1.0}
    assert check.seeds == (1, 3) and check.n_runs == 3 * per_seed  # ... and checked on seeds 1-3
    assert {v["values"]["fdi.rate_states"] for v in check.variants} == {True}
    assert load_campaign(here / "rates-paper.toml").n_runs == 3 * 2 * 20
    noise = load_campaign(here / "rates-deflection-noise-robustness.toml")  # q_delta x q_isolated, seed 7
    assert noise.seeds == (7, 7) and noise.n_runs == 4 * per_seed
    decay = load_campaign(here / "rates-decay-robustness.toml")  # a decaying rate, seed 7
    assert decay.seeds == (7, 7) and decay.n_runs == 4 * per_seed
    assert {v["values"]["fdi.rate_decay"] for v in decay.variants} == {1.0, 3.0, 10.0, 30.0}
    assert load_campaign(here / "rates-decay-paper.toml").n_runs == 3 * 5 * 8
    decay_q = load_campaign(here / "rates-decay-q-robustness.toml")  # with more rate noise, seed 7
    assert decay_q.seeds == (7, 7) and decay_q.n_runs == 4 * per_seed
    q_paper = load_campaign(here / "rates-q-paper.toml")  # q_rate on the paper scenarios, tuning seeds
    assert q_paper.seeds == (21, 28) and q_paper.n_runs == 3 * 4 * 8
    nofault = load_campaign(here / "rates-nofault.toml")
    assert nofault.n_runs == 2 * 20 and nofault.duration == 300.0
    iso = load_campaign(here / "rates-isolated-robustness.toml")  # a declared fault's rate noise, seed 7
    assert iso.seeds == (7, 7) and iso.n_runs == 3 * per_seed
    assert {v["values"]["fdi.rate_isolated_factor"] for v in iso.variants} == {0.0, 0.1, 1.0}
    inj = load_campaign(here / "rates-injection-robustness.toml")  # with the paused injection, seeds 1-3
    assert inj.seeds == (1, 3) and inj.n_runs == 3 * per_seed
    assert {(v["values"]["fdi.rate_states"], v["values"]["injection.pause"]) for v in inj.variants} == {(True, True)}
    assert load_campaign(here / "rates-injection-paper.toml").n_runs == 3 * 20
    assert load_campaign(here / "rates-injection-nofault.toml").n_runs == 2 * 20


def test_the_float_filters_tuning_campaigns_load_apart_from_their_checks():
    """q_float and q_float_isolated chosen on robustness seed 7 (and the paper scenarios' tuning seeds
    21-28), checked on robustness seeds 1-3 (4-6 with --seeds), the paper seeds 1-20, nofault's
    circuit and the out-of-order clearing, alone and with the paused injection (README)."""
    from importlib import resources

    here = resources.files("emmae.sim").joinpath("campaigns", "tuning")
    rob = load_campaign("robustness")
    per_seed = rob.n_runs // (rob.seeds[1] - rob.seeds[0] + 1)
    q = load_campaign(here / "floats-robustness.toml")
    assert q.seeds == (7, 7) and q.n_runs == 4 * per_seed
    assert {(v["values"]["fdi.float_filters"], v["values"]["fdi.q_float"]) for v in q.variants} == {
        (True, x) for x in (0.3, 1.0, 3.0, 10.0)}
    iso = load_campaign(here / "floats-isolated-robustness.toml")
    assert iso.seeds == (7, 7) and iso.n_runs == 5 * per_seed
    assert {v["values"]["fdi.q_float_isolated"] for v in iso.variants} == {0.0, 0.09, 0.3, 0.9, 3.0}
    assert load_campaign(here / "floats-q-paper.toml").seeds == (21, 28)
    assert load_campaign(here / "floats-q-paper.toml").n_runs == 3 * 4 * 8
    for name, seeds, n in (("floats-check-robustness", (1, 3), 3 * per_seed),
                           ("floats-injection-robustness", (1, 3), 3 * per_seed),
                           ("floats-paper", (1, 20), 3 * 2 * 20), ("floats-injection-paper", (1, 20), 3 * 20),
                           ("floats-vi", (1, 20), 2 * 20), ("floats-nofault", (1, 20), 2 * 20),
                           ("floats-injection-nofault", (1, 20), 2 * 20), ("floats-out-of-order", (1, 20), 2 * 20),
                           ("floats-vtail", (1, 1), 2 * load_campaign("robustness-vtail").n_runs // 3)):
        c = load_campaign(here / f"{name}.toml")
        assert c.seeds == seeds and c.n_runs == n, name
        assert {v["values"].get("fdi.float_filters") for v in c.variants} >= {True}, name


def test_the_checks_of_todays_defaults_are_robustness_seed_1_and_the_paper_seeds_with_their_axes():
    from importlib import resources

    here = resources.files("emmae.sim").joinpath("campaigns", "tuning")
    check, rob = load_campaign(here / "servo-model-check-robustness.toml"), load_campaign("robustness")
    per_seed = rob.n_runs // (rob.seeds[1] - rob.seeds[0] + 1)
    assert check.seeds == (1, 1) and check.n_runs == 2 * per_seed
    assert {(v["values"]["fdi.servo_model"], v["values"]["fdi.declared_deg"]) for v in check.variants} == {
        (True, 0.0), (True, 4.0)}
    inj = load_campaign(here / "injection-check-robustness.toml")
    assert inj.seeds == (1, 1) and inj.n_runs == per_seed
    assert {v["values"]["injection.amplitude_deg"] for v in inj.variants} == {1.0}
    paper = load_campaign(here / "injection-check-paper.toml")
    assert paper.seeds == (1, 20) and paper.n_runs == 3 * 2 * 20
    cases = load_campaign(here / "suite-cases.toml")
    assert cases.seeds == (1, 20) and cases.n_runs == 2 * 2 * 2 * 20
    confirm = load_campaign(here / "first-confirm-robustness.toml")
    assert confirm.seeds == (1, 1) and confirm.n_runs == 3 * per_seed
    assert {v["values"]["fdi.first_confirm"] for v in confirm.variants} == {0.0, 0.5, 1.0}
    mixing = load_campaign(here / "mixing-robustness.toml")
    assert mixing.seeds == (1, 1) and mixing.n_runs == 5 * 2 * per_seed
    assert {(v["values"]["fdi.mixing_rate"], v["values"]["fdi.first_confirm"]) for v in mixing.variants} == {
        (m, c) for m in (0.0, 0.03, 0.1, 0.3, 1.0) for c in (0.0, 0.5)}
    check = load_campaign(here / "mixing-check-robustness.toml")
    assert check.seeds == (2, 3) and check.n_runs == 2 * 2 * 2 * per_seed
    fresh = load_campaign(here / "mixing-fresh-check-robustness.toml")
    assert fresh.seeds == (6, 7) and fresh.n_runs == 2 * 2 * 2 * per_seed
    assert load_campaign(here / "mixing-check-paper.toml").n_runs == 6 * 2 * 2 * 20
    assert load_campaign(here / "trigger-paper.toml").n_runs == 2 * 3 * 20
    assert load_campaign(here / "trigger-robustness.toml").n_runs == 3 * per_seed
    pause = load_campaign(here / "injection-pause-robustness.toml")
    assert pause.seeds == (1, 1) and pause.n_runs == 2 * per_seed
    assert {v["values"]["injection.pause"] for v in pause.variants} == {True, False}
    assert load_campaign(here / "injection-pause-paper.toml").n_runs == 3 * 3 * 20
    assert load_campaign(here / "injection-pause-nofault.toml").n_runs == 2 * 2 * 20
    unpaused = load_campaign(here / "injection-check-robustness.toml")
    assert {v["values"]["injection.pause"] for v in unpaused.variants} == {False}  # flown before the pause
    healthy = load_campaign(here / "injection-healthy-robustness.toml")
    assert healthy.seeds == (1, 1) and healthy.n_runs == per_seed
    assert {(v["values"]["injection.pause"], v["values"]["injection.healthy"]) for v in healthy.variants} == {(True, True)}
    assert load_campaign(here / "injection-healthy-paper.toml").n_runs == 4 * 2 * 20
    assert load_campaign(here / "injection-healthy-nofault.toml").n_runs == 2 * 20
    two = load_campaign("two-faults").n_runs // 5  # a seed of the two-faults campaign
    for name, n in (("spread", 2), ("declared-hz", 1), ("injection", 2), ("declared-spread", 2), ("paper", 1)):
        tf = load_campaign(here / f"two-faults-{name}.toml")
        assert tf.seeds == (1, 2) and tf.n_runs == n * 2 * two
    check = load_campaign(here / "two-faults-declared-spread-check.toml")  # the seeds not tuned on
    assert check.seeds == (3, 5) and check.n_runs == 3 * two
    assert {v["values"]["fdi.declared_spread"] for v in check.variants} == {0.3}
    ds = load_campaign(here / "declared-spread-robustness.toml")
    assert ds.seeds == (1, 1) and ds.n_runs == per_seed
    assert load_campaign(here / "declared-spread-paper.toml").n_runs == 4 * 2 * 20


def test_a_campaign_refuses_a_directory_another_campaign_is_writing_into(tmp_path, capsys):
    """The output directory's lock: held (here by a second open file, as another process would),
    the campaign stops before flying anything; released, the same directory is usable."""
    from emmae.sim.campaign.engine import LOCK_NAME, out_lock

    out = tmp_path / "out"
    out.mkdir()
    with out_lock(out):
        assert main(["campaign", "robustness", "--seeds", "1", "1", "--out", str(out), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "another campaign is writing into it" in err and LOCK_NAME in err
        assert not (out / "results.parquet").exists()
    with out_lock(out):  # released when its holder is done
        pass


def test_builtin_campaigns_load_with_the_issues_run_counts():
    assert builtin_campaigns() == ["control", "diagnosis", "nofault", "paper-seeds", "plants", "robustness",
                                   "robustness-vaneless", "robustness-vtail", "two-faults", "vtail-seeds"]
    two = load_campaign("two-faults")
    # ordered pairs of the 5 surfaces x lock signs 2 x 2 x second fault's end 2 x turbulence 2 x
    # reconfiguration 2, seeds 1-5
    assert len(two.variants) == 5 * 4 * 2 * 2 * 2 * 2 * 2 and two.n_runs == 5 * len(two.variants)
    raws = [two.variant_raw(v) for v in two.variants]
    assert all(r["faults"][0]["surface"] != r["faults"][1]["surface"] for r in raws)
    assert {(r["faults"][0]["start"], r["faults"][0]["end"], r["faults"][1]["start"]) for r in raws} == {(15.0, 50.0, 25.0)}
    assert {r["faults"][1]["end"] for r in raws} == {45.0, 60.0} and all(r["fdi"]["supervisor"] for r in raws)
    ctl = load_campaign("control")
    # reconfiguration off/on x 2 turbulences x 5 speeds x 5 surfaces x (8 lock values + 2 hardovers)
    assert ctl.n_runs == len(ctl.variants) == 2 * 2 * 5 * 5 * (8 + 2)
    raws = [ctl.variant_raw(v) for v in ctl.variants]
    assert {r["simulation"]["reconfigure"] for r in raws} == {False, True}
    assert {r["faults"][0]["kind"] for r in raws} == {"lock", "hardover"}
    plants = load_campaign("plants")
    assert plants.n_runs == (7 * 2 + 4) * 10
    assert plants.axes == ["base", "simulation.plant", "simulation.turbulence_model"]
    diag = load_campaign("diagnosis")
    # (locks 5 x 4 values x 2 speeds x 2 turbulences + floats 5 x 2 + hardovers 5 x 2) x (2 presets x 2
    # injections + the decorrelated supervisor + the defaults without the probe, with q_delta 1e-3 and
    # with q_isolated 0, declared_deg 0, declared_hz 2, servo_model off, mixing_rate 0.1, first_confirm 0
    # the rate states and the float filters)
    assert len(diag.variants) == (80 + 10 + 10) * 15 and diag.n_runs == len(diag.variants)
    assert {v["values"].get("fdi.rate_states") for v in diag.variants} == {None, True}
    assert {v["values"].get("fdi.float_filters") for v in diag.variants} == {None, True}
    assert {v["values"].get("fdi.mixing_rate") for v in diag.variants} == {None, 0.1}
    assert {v["values"].get("fdi.first_confirm") for v in diag.variants} == {None, 0.0}
    assert {v["values"].get("fdi.declared_deg") for v in diag.variants} == {None, 0.0}
    assert {v["values"].get("fdi.servo_model") for v in diag.variants} == {None, False}
    assert {v["values"].get("fdi.declared_hz") for v in diag.variants} == {None, 2.0}
    assert {v["values"].get("fdi.q_delta") for v in diag.variants} == {None, 1e-3}
    assert {v["values"].get("fdi.q_isolated") for v in diag.variants} == {None, 0.0}
    assert {v["values"].get("fdi.probe_deg") for v in diag.variants} == {None, 0.0}
    assert load_campaign("paper-seeds").n_runs == 7 * 2 * 20
    nofault = load_campaign("nofault")
    # supervisor x preset in the paper's turbulence, both presets with rotational gusts, the defaults with
    # the gust states in them at a fixed RMS and at the turbulence meter's level, the vane-less set
    assert nofault.n_runs == (2 * 2 + 2 + 1 + 1 + 1) * 20 and nofault.duration == 300.0
    assert {v["values"].get("fdi.gust_meter") for v in nofault.variants} == {None, True}
    rob = load_campaign("robustness")
    # locks: 5 surfaces x 8 values x (4 speeds straight + circuit) x 3 turbulences; sine and square floats
    # 5 x 4 periods x 3 amplitudes, hardovers 5 x 2, losses 5 x 3, each on both paths x 3 turbulences
    assert len(rob.variants) == 5 * 8 * 5 * 3 + 2 * 3 * (60 + 60 + 10 + 15)
    assert rob.n_runs == 3 * len(rob.variants)
    raws = [rob.variant_raw(v) for v in rob.variants]
    assert all(r["simulation"]["duration"] == 70.0 and r["fdi"]["supervisor"] for r in raws)
    assert {r["faults"][0]["kind"] for r in raws} == {"lock", "float_sine", "float_square", "hardover", "loss"}
    assert all(r["faults"][0]["start"] == 20.0 and r["faults"][0]["end"] == 50.0 for r in raws)
    # the same grids on the V-tail (its four surfaces) and with the vane-less measurement set
    vt, vl = load_campaign("robustness-vtail"), load_campaign("robustness-vaneless")
    assert len(vt.variants) == len(rob.variants) * 4 // 5 and len(vl.variants) == len(rob.variants)
    assert {vt.variant_raw(v)["simulation"]["aircraft"] for v in vt.variants} == {"vtail_uav"}
    assert {vt.variant_raw(v)["faults"][0]["surface"] for v in vt.variants} == {"da1", "da2", "rv1", "rv2"}
    assert {vl.variant_raw(v)["fdi"]["measurement"] for v in vl.variants} == {"vaneless"}
    # the paper scenarios on the V-tail: 7 scenarios x 2 presets x 20 seeds, the rudder's and the
    # elevators' faults on the ruddervators
    vs = load_campaign("vtail-seeds")
    assert vs.n_runs == 7 * 2 * 20
    surfaces = {s for v in vs.variants for s in (f["surface"] for f in vs.variant_raw(v).get("faults", []))}
    assert surfaces == {"da1", "da2", "rv1", "rv2"}


def test_variants_apply_dotted_keys_and_run_ids_are_stable(spec):
    camp = load_campaign(spec)
    assert camp.n_runs == 6 and camp.axes == ["faults.0.surface", "simulation.aircraft"]
    runs = list(camp.runs())
    assert [r.raw["faults"][0]["surface"] for r in runs[:4]] == ["da1", "da1", "de1", "de1"]
    assert runs[5].raw["simulation"]["aircraft"] == "no-such-aircraft.toml" and runs[5].case == 0
    assert len({r.run_id for r in runs}) == 6
    assert [r.run_id for r in load_campaign(spec).runs()] == [r.run_id for r in runs]


def test_dry_run_prints_the_count(spec, capsys):
    assert main(["campaign", str(spec), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "6 runs (3 variants x 2 seeds 1-2)" in out


@pytest.mark.parametrize("text, key", [
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\ncolour = "red"\n', "colour"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\n"simulation.sped" = [1.0]\n', "grid.simulation.sped"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\n"faults.3.surface" = ["da1"]\n', "grid.faults.3.surface"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\n"faults.0.surface" = ["da9"]\n', "grid.faults.0.surface"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\n', "grid"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\n"simulation.speed" = []\n', "grid.simulation.speed"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[grid]\nsimulation.speed = [25.0]\n', "grid.simulation"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [5, 1]\n', "seeds"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1]\n', "seeds"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [0, 9223372036854775807]\n', "seeds"),
    ('name = "x"\nextends = "latin1.toml"\n', "extends"),
    ('name = "x"\nbase = "nowhere.toml"\nseeds = [1, 2]\n', "base"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\nduration = -3.0\n', "duration"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[[cases]]\n"fdi.supervisr" = true\n', "cases[0].fdi.supervisr"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\nsummary_by = ["simulation.speed"]\n', "summary_by"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\nsummary_by = []\n', "summary_by"),
    ('name = "x"\nextends = "nowhere.toml"\n', "extends"),
    ('name = "x"\nextends = 3\n', "extends"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\ngrids = 3\n[axes]\n"fdi.supervisor" = [true]\n', "grids"),
    ('name = "x"\nextends = "bad.toml"\n', "extends"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[axes]\n"fdi.supervisor" = true\n', "axes.fdi.supervisor"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[axes]\n"fdi.supervisor" = []\n', "axes.fdi.supervisor"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[axes]\n"fdi.supervisr" = [true]\n', "axes.fdi.supervisr"),
    ('name = "x"\nbase = "tiny.toml"\nseeds = [1, 2]\n[axes]\n"simulation.speed" = [25.0]\n'
     '[grid]\n"simulation.speed" = [28.0]\n', "axes.simulation.speed"),
])
def test_bad_campaign_files_are_one_line_typed_errors_and_exit_2(tmp_path, capsys, text, key):
    path = _write(tmp_path, text)
    with pytest.raises(CampaignFileError) as exc:
        load_campaign(path)
    assert exc.value.key == key and "bad.toml" in str(exc.value)
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("emmae: bad.toml: ") and key in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_campaign_that_extends_another_flies_the_runs_of_the_copy_it_replaces(tmp_path):
    """``extends`` and ``[axes]`` against the file a user would otherwise write: the other file's
    grids and cases, each times the axes, their relative bases meaning the files next to it."""
    from emmae.sim.campaign import campaign_from_dict

    (tmp_path / "p").mkdir()
    (tmp_path / "c").mkdir()
    (tmp_path / "p" / "tiny.toml").write_text(BASE)
    (tmp_path / "p" / "parent.toml").write_text(
        'name = "parent"\nbase = "tiny.toml"\nseeds = [1, 2]\nsummary_by = ["kind"]\n'
        '[grid]\n"faults.0.surface" = ["da1", "de1"]\n'
        '[[grids]]\nbase = ["tiny.toml"]\n"faults.0.value_deg" = [3.0, 4.0]\n'
        '[[cases]]\n"simulation.speed" = 25.0\n')
    child = tmp_path / "c" / "child.toml"
    child.write_text('name = "child"\nextends = "../p/parent.toml"\nseeds = [3, 3]\n'
                     '[axes]\n"fdi.supervisor" = [true, false]\n"fdi.trigger" = [0.05, 0.02]\n')
    copy = {"name": "child", "base": "../p/tiny.toml", "seeds": [3, 3], "summary_by": ["kind"], "grids": [
        {"fdi.supervisor": [True, False], "fdi.trigger": [0.05, 0.02], "faults.0.surface": ["da1", "de1"]},
        {"fdi.supervisor": [True, False], "fdi.trigger": [0.05, 0.02], "base": ["../p/tiny.toml"],
         "faults.0.value_deg": [3.0, 4.0]}],
        "cases": [{"fdi.supervisor": a, "fdi.trigger": b, "simulation.speed": 25.0}
                  for a in (True, False) for b in (0.05, 0.02)]}
    got = load_campaign(child)
    want = campaign_from_dict(copy, "copy.toml", tmp_path / "c")
    assert got.n_runs == (2 + 2 + 1) * 4 == want.n_runs
    assert got.seeds == (3, 3) and got.summary_by == ["kind"] and got.axes == want.axes
    assert [(r.run_id, r.variant, r.case, r.base, r.raw) for r in got.runs()] == [
        (r.run_id, r.variant, r.case, r.base, r.raw) for r in want.runs()]
    # a chain of two, and a file extending a file that extends it
    (tmp_path / "c" / "grandchild.toml").write_text('name = "g"\nextends = "child.toml"\n')
    assert load_campaign(tmp_path / "c" / "grandchild.toml").n_runs == got.n_runs
    (tmp_path / "p" / "parent.toml").write_text('name = "parent"\nextends = "../c/child.toml"\n')
    with pytest.raises(CampaignFileError, match="cycle") as exc:
        load_campaign(child)
    assert exc.value.key == "extends"


def test_the_tuning_files_that_extend_robustness_fly_its_variants_times_their_axes():
    from importlib import resources

    here = resources.files("emmae.sim").joinpath("campaigns", "tuning")
    rob = load_campaign("robustness")
    per_seed = {json.dumps(r.raw, sort_keys=True) for r in rob.runs() if r.seed == 1}
    trig = load_campaign(here / "trigger-robustness.toml")
    assert trig.seeds == (1, 1) and trig.n_runs == 3 * len(per_seed)
    assert {v["values"]["fdi.trigger"] for v in trig.variants} == {0.05, 0.02, 0.01}
    for value in (0.05, 0.02, 0.01):
        runs = [r for r in trig.runs() if r.values["fdi.trigger"] == value]
        for r in runs:
            assert r.raw["fdi"]["trigger"] == value
            del r.raw["fdi"]["trigger"]
        assert {json.dumps(r.raw, sort_keys=True) for r in runs} == per_seed


def test_out_that_is_a_file_and_unreachable_scheduler_exit_2(spec, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("x")
    assert main(["campaign", str(spec), "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert "is not a directory" in err and err.count("\n") == 1 and "Traceback" not in err
    t0 = time.perf_counter()
    assert main(["campaign", str(spec), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert time.perf_counter() - t0 < 10.0
    err = capsys.readouterr().err
    assert "not reachable" in err and err.count("\n") == 1 and "Traceback" not in err
    assert main(["campaign", "summarize", str(tmp_path)]) == 2
    assert "no results.parquet" in capsys.readouterr().err


def test_two_worker_campaign_failing_run_resume_and_summary(spec, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--keep-logs", "--no-progress"]) == 0
    assert "6 runs flown" in capsys.readouterr().out
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 6 and df["run_id"].nunique() == 6
    failed = df[df["error"].notna()]
    assert len(failed) == 2 and failed["error"].str.startswith("AircraftFileError").all()
    ok = df[df["error"].isna()].sort_values(["faults.0.surface", "seed"])
    assert list(ok["surface"]) == ["da1", "da1", "de1", "de1"] and list(ok["seed"]) == [1, 2, 1, 2]
    assert (ok["duration"] == 8.0).all() and ok["isolation"].notna().all()
    assert (ok["sim_time"] < ok["wall_time"]).all()
    # a worker's run is the in-process run of the same scenario and seed
    camp = load_campaign(spec)
    run = next(r for r in camp.runs() if r.raw["faults"][0]["surface"] == "de1" and r.seed == 2)
    _, _, m = run_scenario(scenario_from_dict(run.raw), run.seed)
    row = ok[ok["run_id"] == run.run_id].iloc[0]
    assert row["isolation"] == m["faults"][0]["isolation"] and row["false_alarm_time"] == m["false_alarm_time"]
    assert json.loads((out / "runs" / run.run_id / "metrics.json").read_text())["faults"][0] == m["faults"][0]
    assert (out / "runs" / run.run_id / "timeseries.csv").is_file()
    csv = pd.read_csv(out / "results.csv")
    assert sorted(csv["run_id"]) == sorted(df["run_id"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 6 and summary["failed"] == 2
    assert {(g["surface"], g["N"]) for g in summary["groups"]} == {("da1", 2), ("de1", 2)}
    for fig in ("isolation_cdf.png", "false_alarm_per_seed.png"):
        assert (out / fig).stat().st_size > 1000

    # an interruption after two runs: the files hold what had finished
    keep = df[df["run_id"].isin(ok["run_id"].iloc[[0, 3]])]
    pq.write_table(pq.read_table(out / "results.parquet").take(list(keep.index)), out / "results.parquet")
    (out / "summary.md").unlink()
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--resume", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "4 runs flown in" in printed and "2 done before" in printed
    again = pd.read_parquet(out / "results.parquet")
    cols = ["run_id", "seed", "surface", "isolation", "declared", "removal", "false_alarm_time", "error"]
    pd.testing.assert_frame_equal(again.sort_values("run_id")[cols].reset_index(drop=True),
                                  df.sort_values("run_id")[cols].reset_index(drop=True))
    assert len(pd.read_csv(out / "results.csv")) == 6 and (out / "summary.md").is_file()
    # results are never overwritten by accident
    assert main(["campaign", str(spec), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "already holds results" in err and err.count("\n") == 1
    # nothing left: resume flies nothing
    assert main(["campaign", str(spec), "--out", str(out), "--resume", "--no-progress"]) == 0
    assert "0 runs flown" in capsys.readouterr().out

    (out / "summary.md").unlink()
    assert main(["campaign", "summarize", str(out)]) == 0
    assert "| da1 | lock | 2 |" in (out / "summary.md").read_text()

    # a case with a new key added to the file: resume flies it alone, the earlier rows hold nothing there
    spec.write_text(spec.read_text() + '[[cases]]\n"fdi.trigger" = 0.02\n')
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--resume", "--no-progress"]) == 0
    assert "2 runs flown" in capsys.readouterr().out
    grown = pd.read_parquet(out / "results.parquet")
    assert grown["run_id"].nunique() == 8 and grown["fdi.trigger"].notna().sum() == 2
    assert set(grown["run_id"]) > set(again["run_id"])
    # a table with another campaign's columns is still refused
    pq.write_table(pq.read_table(out / "results.parquet").drop(["isolation"]), out / "results.parquet")
    assert main(["campaign", str(spec), "--out", str(out), "--resume", "--no-progress"]) == 2
    assert "its columns are not this campaign's" in capsys.readouterr().err


def _table():
    """A hand-made results table: four da1 locks, two dr hardovers, one fault-free run, one failed run."""
    rows = []
    da1 = [(0.5, 1.0, False, 0.0, 1.0), (1.5, None, True, 0.0, None), (2.5, 3.0, False, 1.4, 2.75),
           (None, None, False, 0.0, None)]  # the second isolated (p > 0.9 for a moment) but never declared
    for n, (iso, rem, wrong, fa, dec) in enumerate(da1):
        rows.append(dict(run_id=f"a{n}", error=None, base="b", fault_index=0, surface="da1", kind="lock", start=20.0,
                         end=50.0, duration=70.0, isolation=iso, removal=rem, wrong_isolation=wrong,
                         false_alarm_time=fa, declared=dec))
    # dr: the second run stopped at 30 s, before the fault ended: its removal does not count
    for n, (iso, rem, dur) in enumerate([(4.0, 2.0, 70.0), (3.0, None, 30.0)]):
        rows.append(dict(run_id=f"r{n}", error=None, base="b", fault_index=0, surface="dr", kind="hardover",
                         start=20.0, end=50.0, duration=dur, isolation=iso, removal=rem, wrong_isolation=False,
                         false_alarm_time=0.0, declared=iso + 0.5))
    rows.append(dict(run_id="n0", error=None, base="b", fault_index=None, surface=None, kind=None, start=None, end=None,
                     duration=360.0, isolation=None, removal=None, wrong_isolation=None, false_alarm_time=2.0))
    rows.append(dict(run_id="x0", error="AircraftFileError: no", base="b", fault_index=None, surface=None, kind=None,
                     start=None, end=None, duration=None, isolation=None, removal=None, wrong_isolation=None,
                     false_alarm_time=None))
    return pd.DataFrame(rows)


def test_statistics_of_a_hand_made_table():
    stats = {(s["surface"], s["kind"]): s for s in statistics(_table())}
    assert set(stats) == {("da1", "lock"), ("dr", "hardover"), ("none", "none")}
    a = stats["da1", "lock"]
    # isolation times 0.5, 1.5, 2.5, never: order statistics
    assert a["N"] == 4 and a["isolation_median"] == 1.5 and math.isinf(a["isolation_p90"])
    assert math.isinf(a["isolation_max"]) and a["isolation_max_isolated"] == 2.5
    assert (a["isolated_within_1s"], a["isolated_within_2s"], a["isolated_within_3s"]) == (0.25, 0.5, 0.75)
    assert a["never_isolated"] == 1 and a["wrong_isolations"] == 1
    # declarations 1.0, never, 2.75, never: two never declared, one of them isolated
    assert a["never_declared"] == 2 and a["declared_median"] == 2.75 and math.isinf(a["declared_p90"])
    # removal over the three isolated faults: 1.0, never, 3.0
    assert a["removal_n"] == 3 and a["removal_median"] == 3.0 and math.isinf(a["removal_p90"])
    assert a["false_alarm_s_per_hour"] == pytest.approx(1.4 / (4 * 70.0 / 3600.0))
    assert a["runs_with_false_alarm"] == 1 and a["runs"] == 4
    d = stats["dr", "hardover"]
    assert d["N"] == 2 and d["isolation_median"] == 3.0 and d["isolation_max"] == 4.0
    assert d["isolated_within_3s"] == 0.5 and d["never_isolated"] == 0
    assert d["never_declared"] == 0 and d["declared_median"] == 3.5 and d["declared_p90"] == 4.5
    assert d["removal_n"] == 1 and d["removal_median"] == 2.0 and d["flight_hours"] == pytest.approx(100 / 3600, abs=1e-4)
    n = stats["none", "none"]
    assert n["N"] == 0 and n["runs"] == 1 and n["false_alarm_s_per_hour"] == pytest.approx(20.0)


def test_the_false_declaration_table_counts_runs_and_takes_a_seed_from_the_first_directory(tmp_path):
    """``benchmarks/false_declarations.py``: a run counts once however many fault rows it has, a
    directory without an axis flew its default, and the first directory given wins a seed."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "false_declarations.py"
    spec = importlib.util.spec_from_file_location("false_declarations", path)
    fd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fd)
    a = _table().assign(seed=1)
    a = pd.concat([a, a.iloc[[2]].assign(fault_index=1)], ignore_index=True)  # run a2: two fault rows
    b = _table().assign(seed=1, false_alarm_time=9.0)  # the same seed again: not counted
    c = _table().assign(seed=2, **{"fdi.trigger": 0.01})
    for name, df in (("a", a), ("b", b), ("c", c)):
        (tmp_path / name).mkdir()
        df.to_parquet(tmp_path / name / "results.parquet")
    df = fd.load([tmp_path / "a", tmp_path / "b", tmp_path / "c"], ["fdi.trigger"])
    assert sorted(df["fdi.trigger"].unique()) == [0.01, 0.05]  # 0.05: FdiSettings().supervisor.trigger
    first = df[df["seed"] == 1]
    assert (first["false_alarm_time"].fillna(0) < 9).all()
    n, total, worst = fd.false_runs(first)
    assert (n, total, worst) == (2, pytest.approx(3.4), 2.0)  # a2 (1.4 s, two rows) and n0 (2.0 s)
    assert fd.false_runs(first[first["kind"] == "lock"])[:2] == (1, pytest.approx(1.4))


def test_statistics_without_a_declared_column_say_so():
    a = {(s["surface"], s["kind"]): s for s in statistics(_table().drop(columns="declared"))}["da1", "lock"]
    assert a["never_declared"] is None and math.isnan(a["declared_median"])
    assert a["never_isolated"] == 1  # the rest as before


def test_order_statistic():
    assert order_stat([3.0, 1.0, 2.0], 0.5) == 2.0
    assert order_stat([1.0, 2.0, 3.0, 4.0], 0.5) == 2.0
    assert order_stat([1.0, 2.0, 3.0, 4.0], 0.9) == 4.0
    assert order_stat([1.0, np.inf], 1.0) == np.inf
    assert math.isnan(order_stat([], 0.5))


def test_statistics_group_by_base_and_fault_free_runs_apart():
    df = _table()
    other = df[df["run_id"] == "n0"].assign(run_id="n1", base="c", false_alarm_time=0.0)
    stats = statistics(pd.concat([df, other], ignore_index=True), by=("base", "surface", "kind"))
    assert [(s["base"], s["surface"], s["N"]) for s in stats if s["N"]] == [("b", "da1", 4), ("b", "dr", 2)]
    clean = [(s["base"], s["runs"], s["runs_with_false_alarm"], s["false_alarm_time_worst"]) for s in stats if not s["N"]]
    assert clean == [("b", 1, 1, 2.0), ("c", 1, 0, 0.0)]


def test_ctrl_c_keeps_the_finished_runs_and_resume_completes(tmp_path):
    import signal
    import subprocess
    import sys

    (tmp_path / "tiny.toml").write_text(BASE)
    spec = tmp_path / "many.toml"
    spec.write_text('name = "many"\nbase = "tiny.toml"\nseeds = [1, 30]\n[grid]\n"faults.0.surface" = ["da1", "dr"]\n')
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "emmae.cli", "campaign", str(spec), "--out", str(out), "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if pq.read_metadata(out / "results.parquet").num_rows > 0:
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "continue with --resume" in stderr and "Traceback" not in stderr
    kept = pd.read_parquet(out / "results.parquet")
    assert 0 < kept["run_id"].nunique() < 60 and kept["error"].isna().all()
    assert len(pd.read_csv(out / "results.csv")) == len(kept)
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--resume", "--no-progress"]) == 0
    final = pd.read_parquet(out / "results.parquet")
    assert final["run_id"].nunique() == 60 and len(final) == 60
    assert set(kept["run_id"]) <= set(final["run_id"])


def test_a_store_write_interrupted_half_way_is_made_whole_by_sync(tmp_path, monkeypatch):
    from emmae.sim.campaign.engine import ResultsStore

    store = ResultsStore(tmp_path, ["run_id", "error", "x"], {"x": "float64"})
    store.start()
    store.add([{"run_id": "a", "error": None, "x": 1.0}])
    real = ResultsStore._write_parquet

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(ResultsStore, "_write_parquet", interrupted)
    with pytest.raises(KeyboardInterrupt):
        store.add([{"run_id": "b", "error": None, "x": 2.0}, {"run_id": "c", "error": "E: x", "x": None}])
    assert len(pd.read_csv(tmp_path / "results.csv")) == 3 and pq.read_metadata(tmp_path / "results.parquet").num_rows == 1
    monkeypatch.setattr(ResultsStore, "_write_parquet", real)
    store.sync()
    table, text = pd.read_parquet(tmp_path / "results.parquet"), pd.read_csv(tmp_path / "results.csv")
    assert list(table["run_id"]) == list(text["run_id"]) == ["a", "b", "c"]
    assert table["x"].iloc[:2].tolist() == text["x"].iloc[:2].tolist() == [1.0, 2.0]


def test_a_ctrl_c_inside_the_drivers_store_write_leaves_the_two_tables_alike(spec, tmp_path, monkeypatch):
    """The driver's handler: a Ctrl-C that lands between a batch's CSV append and its Parquet
    rewrite (provoked there) stops the campaign with both tables holding the same rows."""
    from emmae.sim.campaign import run_campaign
    from emmae.sim.campaign.engine import ResultsStore

    real, calls = ResultsStore._write_parquet, []

    def write(self):
        calls.append(1)
        if len(calls) == 3:  # start(), the first batch, then the second batch's rewrite
            raise KeyboardInterrupt
        real(self)

    monkeypatch.setattr(ResultsStore, "_write_parquet", write)
    out = tmp_path / "out"
    outcome = run_campaign(load_campaign(spec), out, workers=1, runs_per_task=1, progress=False, summary=False)
    kept = pd.read_parquet(out / "results.parquet")
    assert outcome.interrupted and 0 < kept["run_id"].nunique() < 5
    assert list(pd.read_csv(out / "results.csv")["run_id"]) == list(kept["run_id"])
    assert outcome.flown == kept["run_id"].nunique()


def test_summary_groups_by_the_campaigns_summary_by_with_the_median_disturbance(tmp_path):
    from emmae.sim.campaign.summary import write_summary

    df = _table()
    df["cfg"] = ["p", "p", "d", "d", "p", "d", None, None]
    df["stopped"] = None
    df["disturbance_phi_deg"] = [0.1, 0.3, 0.5, 0.7, 0.2, 0.4, 0.9, None]
    df["disturbance_theta_deg"] = df["disturbance_phi_deg"] / 10
    df["disturbance_altitude_m"] = df["disturbance_phi_deg"] * 2
    df["disturbance_beta_deg"] = df["disturbance_phi_deg"] * 3
    # per fault (a fault that did not end has none): the median over the group's faults, not its runs
    df["recovery_theta_deg"] = [1.0, None, 2.0, 6.0, 3.0, 4.0, None, None]
    df.to_parquet(tmp_path / "results.parquet")
    (tmp_path / "campaign.json").write_text(json.dumps({"name": "t", "axes": ["cfg"], "summary_by": ["cfg", "kind"]}))
    summary = write_summary(tmp_path, with_figures=False)
    assert summary["group_by"] == ["cfg", "kind"]
    groups = {(g["cfg"], g["kind"]): g for g in summary["groups"] if g["N"]}
    assert {k: g["N"] for k, g in groups.items()} == {("d", "hardover"): 1, ("d", "lock"): 2, ("p", "hardover"): 1,
                                                       ("p", "lock"): 2}
    assert groups["p", "lock"]["disturbance_phi_deg"] == pytest.approx(0.2)  # median of 0.1 and 0.3
    assert groups["d", "lock"]["disturbance_altitude_m"] == pytest.approx(1.2)
    assert groups["d", "lock"]["disturbance_beta_deg"] == pytest.approx(1.8)  # median of 0.5 and 0.7, x 3
    assert groups["p", "lock"]["recovery_theta_deg"] == 1.0 and groups["d", "lock"]["recovery_theta_deg"] == 4.0
    assert groups["p", "lock"]["recovery_phi_deg"] is None  # no such column: null in summary.json, not a zero
    assert "| p | lock | 2 |" in (tmp_path / "summary.md").read_text()
    assert "| - / 4.00 / - |" in (tmp_path / "summary.md").read_text()


def test_fault_free_runs_split_on_an_axis_only_some_variants_set(tmp_path):
    """A case that adds a key (``fdi.gust_states = true`` in ``nofault``) is its own fault-free row,
    though the other variants leave the column empty."""
    from emmae.sim.campaign.summary import write_summary

    rows = [dict(run_id=f"n{k}", error=None, base="b", fault_index=None, surface=None, kind=None, duration=100.0,
                 isolation=None, removal=None, wrong_isolation=None, false_alarm_time=fa, declared=None, stopped=None,
                 **{"fdi.gust_states": gs}) for k, (fa, gs) in enumerate([(5.0, None), (3.0, None), (0.0, True)])]
    pd.DataFrame(rows).to_parquet(tmp_path / "results.parquet")
    (tmp_path / "campaign.json").write_text(json.dumps({"name": "t", "axes": ["fdi.gust_states"]}))
    groups = [g for g in write_summary(tmp_path, with_figures=False)["groups"] if g["N"] == 0]
    assert len(groups) == 2
    assert sorted((g["runs"], g["runs_with_false_alarm"]) for g in groups) == [(1, 0), (2, 2)]


def test_envelope_table_counts_controlled_faults_and_names_the_worst():
    import pandas as pd

    from emmae.sim.report import envelope_table

    rows = []
    for reconf in (False, True):
        for V in (20.0, 30.0):
            for val, bank in ((-10.0, 12.0), (10.0, 75.0 if (V == 30.0 and not reconf) else 14.0)):
                rows.append({"error": None, "fault_index": 0, "simulation.reconfigure": reconf, "simulation.speed": V,
                             "simulation.turbulence": "none", "surface": "da1", "kind": "lock",
                             "faults.0.value_deg": val, "faults.0.direction": None, "controlled": bank < 60,
                             "bank_max_deg": bank, "altitude_loss_m": 3.0, "stop_reason": None})
    rows.append({**rows[0], "error": "RuntimeError: x"})  # a failed run is not counted
    text = envelope_table(pd.DataFrame(rows))
    off, on = text.split("Reconfiguration on:")
    assert "| da1 | 2/2 | 1/2 (worst: da1 +10 deg, none, bank 75 deg, loss 3 m) |" in off
    assert "| da1 | 2/2 | 2/2 |" in on


def test_warm_builds_the_functions_a_default_run_flies():
    """``client.run(warm)`` (no arguments) caches the functions under the key a run of the default
    FDI structure asks for, so the warm-up serves the runs."""
    from emmae.sim.campaign import engine
    from emmae.sim.scenario import scenario_from_dict, structure_of

    saved = dict(engine._FUNCTIONS)
    engine._FUNCTIONS.clear()
    try:
        engine.warm()
        fs = next(iter(engine._FUNCTIONS.values()))
        sc = scenario_from_dict({"name": "s", "fdi": {"enabled": True}})
        assert engine._functions(sc.aircraft, **structure_of(sc)) is fs and len(engine._FUNCTIONS) == 1
    finally:
        engine._FUNCTIONS.clear()
        engine._FUNCTIONS.update(saved)


def test_a_campaign_directory_that_is_not_one_is_a_typed_error(tmp_path, capsys):
    """Truncated or foreign results tables and campaign.json files: a CampaignError naming the file
    (they were pyarrow's ArrowInvalid, KeyError 'base', JSONDecodeError, AttributeError), for
    `campaign summarize`, `--resume` and `table --envelope` alike."""
    from emmae.sim.campaign.summary import read_meta, read_results, write_summary
    from emmae.sim.errors import CampaignError

    d = tmp_path / "c"
    d.mkdir()
    (d / "results.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(CampaignError, match=r"results.parquet: not a readable results table"):
        read_results(d)
    assert main(["campaign", "summarize", str(d)]) == 2
    assert "not a readable results table" in capsys.readouterr().err
    pd.DataFrame({"x": [1.0]}).to_parquet(d / "results.parquet")
    with pytest.raises(CampaignError, match="no column run_id, base, error, fault_index"):
        write_summary(d, with_figures=False)
    _table().to_parquet(d / "results.parquet")
    with pytest.raises(CampaignError, match="no column simulation.speed"):
        read_results(d, columns=("simulation.speed",))
    assert main(["table", "--envelope", str(d)]) == 2
    assert "no column simulation.speed" in capsys.readouterr().err
    for text, match in (("{garbage", "campaign.json: not JSON"), ("[1, 2]", "expected a JSON object, got list")):
        (d / "campaign.json").write_text(text)
        with pytest.raises(CampaignError, match=match):
            read_meta(d)
        with pytest.raises(CampaignError, match=match):
            write_summary(d, with_figures=False)
    (d / "campaign.json").unlink()
    assert read_meta(d) == {}


def test_the_two_fault_table_counts_runs_stops_and_the_removal_while_the_second_persists():
    """``benchmarks/two_faults.py`` on three hand-made runs: a run counts once, a stopped run is
    counted apart and leaves the fault columns, and the first fault's removal is taken only where
    the second ends after it."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "two_faults.py"
    spec = importlib.util.spec_from_file_location("two_faults", path)
    tf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tf)
    nan = float("nan")

    def run(rid, second_end, removed, false, stopped=None, iso2=0.4):
        common = dict(run_id=rid, **{"simulation.reconfigure": False}, false_alarm_time=false, stopped=stopped)
        return [dict(common, fault_index=0, end=50.0, declared=0.8, isolation=0.3, removed=removed),
                dict(common, fault_index=1, end=second_end, declared=1.0, isolation=iso2, removed=0.5)]

    df = pd.DataFrame(run("a", 60.0, 1.5, 0.0) + run("b", 45.0, 9.0, 2.5) + run("c", 60.0, nan, 0.0, iso2=5.0)
                      + run("d", 60.0, nan, 7.0, stopped="ground contact", iso2=nan))
    (row,) = tf.rows(df, "x")
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:4] == ["x", "off", "3 (1)", "1, 2.5 s; 2.5 s"]  # d stopped: not flown through, its 7 s apart
    assert cells[4] == "100.0 / 100.0 %" and cells[5] == "0.30 (0.30) / 0.40 (5.00)"
    assert cells[6] == "1.50 s, 50 %"  # a (1.5 s) and c (never; the median an order statistic); b's second ended first
