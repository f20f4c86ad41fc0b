"""The command line never shows a traceback: every expected failure is one line on stderr and
exit code 2, checked on the real command in a subprocess, and no file outside --out changes."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from emmae.cli.main import main
from emmae.codegen import find_compiler

SHORT = """
name = "short"
[simulation]
duration = 2.0
seed = 3
[fdi]
supervisor = true
"""


def emmae(*args, cwd=None, env=None, stdin=None):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "emmae.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=e, timeout=600)


def snapshot(root: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def assert_clean_failure(proc, match):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stderr.strip(), proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if not ln.startswith("usage:") and ln.strip()]
    assert match in lines[-1], proc.stderr


@pytest.fixture
def work(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "taken").write_text("a file, not a directory\n")
    return tmp_path


@pytest.mark.parametrize("args,match", [
    (["trim", "--speed", "5"], "trim"),
    (["trim", "--speed", "-3"], "must be positive"),
    (["replay", "log.csv", "--Ts", "0"], "must be positive"),
    (["simulate", "short.toml", "--seed", "-1"], "must be >= 0"),
    (["simulate", "short.toml", "--out", "taken", "--no-figures"], "not a directory"),
    (["simulate", "huge.toml", "--no-figures"], "GiB"),
    (["simulate", "binary.toml"], "UTF-8"),
    (["replay", "binary.csv"], "UTF-8"),
    (["replay", "missing.csv"], "no such log file"),
    (["simulate", "no-such-scenario"], "no such scenario"),
    (["codegen", "--aircraft", "short.toml", "--no-compile", "--out", "gen"], "short.toml"),
    (["simulate", "table.toml", "--no-figures"], "expected a table"),
    (["campaign", "nofault", "--dry-run", "--show", "-1"], "must be >= 0"),
    (["table", "--jobs", "0"], "must be >= 1"),
])
def test_expected_failures_are_one_line_and_exit_code_2(work, args, match):
    (work / "huge.toml").write_text('name = "huge"\n[simulation]\nduration = 1e9\n')
    (work / "table.toml").write_text('name = "t"\nsimulation = 3\n')
    (work / "binary.toml").write_bytes(b"name = \"\xff\xfe\"\n")
    (work / "binary.csv").write_bytes(b"t,p\n\xff\xfe\x00\n")
    before = snapshot(work)
    proc = emmae(*args, cwd=work)
    assert_clean_failure(proc, match)
    assert snapshot(work) == before


def test_replay_refuses_to_write_over_its_input(work):
    out = work / "out"
    assert emmae("simulate", "short.toml", "--out", out, "--no-figures", cwd=work).returncode == 0
    log = out / "fdi.csv"
    before = snapshot(work)
    assert_clean_failure(emmae("replay", log, "--out", out, cwd=work), "write over the input")
    assert snapshot(work) == before
    # a log next to a simulation's own fdi.csv and events.json: refused too, nothing overwritten
    assert emmae("simulate", "short.toml", "--out", out, "--no-figures", "--log", cwd=work).returncode == 0
    before = snapshot(work)
    assert_clean_failure(emmae("replay", out / "log.csv", "--out", out, cwd=work), "directory of the input")
    assert snapshot(work) == before


def test_version_and_defaults_in_help():
    proc = emmae("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("emmae ")
    text = emmae("simulate", "--help").stdout
    for option in ("--seed", "--out", "--aircraft", "--no-figures", "--fdi-engine", "--engine"):
        line = text[text.index(option + " "):]
        assert "(default:" in line.split("\n  -")[0], option


def test_engine_option_flies_both_engines_to_the_same_outputs(work):
    from emmae.cli.main import _ENGINES
    from emmae.sim.simulation import ENGINES

    assert _ENGINES == ENGINES
    outs = {}
    for engine in ("python", "compiled"):
        out = work / engine
        assert emmae("simulate", "short.toml", "--out", out, "--no-figures", "--engine", engine,
                     cwd=work).returncode == 0
        outs[engine] = [(out / f).read_bytes() for f in ("metrics.json", "fdi.csv", "timeseries.csv")]
    assert outs["python"] == outs["compiled"]
    assert_clean_failure(emmae("simulate", "short.toml", "--engine", "fortran", cwd=work), "invalid choice")


def test_a_closed_pipe_is_not_an_error():
    proc = subprocess.Popen([sys.executable, "-m", "emmae.cli", "settings"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before anything is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0 and "Traceback" not in err and "BrokenPipe" not in err


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_a_compiler_that_fails_falls_back_to_the_virtual_machine(work):
    env = {"CC": "/bin/false", "EMMAE_CACHE_DIR": str(work / "fresh-cache")}
    proc = emmae("simulate", "short.toml", "--out", work / "out", "--no-figures", cwd=work, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "virtual machine" in proc.stderr and "Traceback" not in proc.stderr
    assert (work / "out" / "metrics.json").exists()


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_a_cached_library_cut_short_is_rebuilt_before_it_is_loaded(compiled, tmp_path):
    from emmae.codegen.library import compiled_fdi_library
    from emmae.fdi import CompiledFdi

    so = compiled_fdi_library(compiled.registry, tmp_path)
    size = so.stat().st_size
    so.write_bytes(so.read_bytes()[: size // 3])  # an interrupted copy, a full disk ...
    again = compiled_fdi_library(compiled.registry, tmp_path)
    assert again == so and so.stat().st_size == size
    fdi = CompiledFdi(compiled, library=again)
    assert fdi.step(0.0, [0, 0, 0, 0.05, 0], 30.0, [0] * 5)


def test_a_scenarios_aircraft_file_is_relative_to_the_scenario(tmp_path):
    from importlib import resources

    from emmae.sim.scenario import load_scenario

    d = tmp_path / "study"
    d.mkdir()
    (d / "my_uav.toml").write_text(resources.files("emmae.models").joinpath("data", "paper_uav.toml").read_text())
    (d / "s.toml").write_text('name = "s"\n[simulation]\nduration = 1.0\naircraft = "my_uav.toml"\n')
    sc = load_scenario(d / "s.toml")
    assert Path(sc.aircraft) == d / "my_uav.toml"


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory, compiled):
    """A 20 s simulated log with a da1 lock (10 s), written as emmae replay reads it."""
    import math

    from emmae.fdi import FdiSettings
    from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation

    faults = FaultSchedule([Fault("da1", "lock", 5.0, 15.0, value=4 * math.pi / 180)])
    st = FdiSettings.paper()
    r = Simulation(SimConfig(duration=20.0, faults=faults, fdi=st, seed=2), compiled).run()
    d = tmp_path_factory.mktemp("log")
    r.write_log(d / "log.csv")
    return d / "log.csv"


def rewrite(src, dst, fn):
    import numpy as np

    lines = Path(src).read_text().splitlines()
    header = lines[0].split(",")
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:] if not ln.startswith("[")])
    rows = fn(header, rows)
    Path(dst).write_text(",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")


def test_a_log_in_milliseconds_is_refused_then_replays_with_its_unit(flight_log, tmp_path):
    import json

    ms = tmp_path / "ms.csv"
    rewrite(flight_log, ms, lambda h, r: (r.__setitem__((slice(None), h.index("t")), r[:, h.index("t")] * 1000), r)[1])
    assert_clean_failure(emmae("replay", ms, "--out", tmp_path / "a"), "--time-unit ms")
    assert emmae("replay", flight_log, "--out", tmp_path / "s").returncode == 0
    assert emmae("replay", ms, "--out", tmp_path / "b", "--time-unit", "ms").returncode == 0
    ev_s = json.loads((tmp_path / "s" / "events.json").read_text())
    ev_ms = json.loads((tmp_path / "b" / "events.json").read_text())
    assert ev_s["events"] and [e["surface"] for e in ev_ms["events"]] == [e["surface"] for e in ev_s["events"]]
    assert ev_s["samples"]["processed"] > 1900


def test_a_log_in_degrees_is_refused(flight_log, tmp_path):
    deg = tmp_path / "deg.csv"

    def to_deg(h, r):
        for c in ("alpha", "beta", "p", "q", "r"):
            r[:, h.index(c)] *= 180 / 3.141592653589793
        return r
    rewrite(flight_log, deg, to_deg)
    assert_clean_failure(emmae("replay", deg, "--out", tmp_path / "o"), "degrees")


def test_one_forward_time_glitch_does_not_drop_the_rest_of_the_log(flight_log, tmp_path):
    import json

    bad = tmp_path / "glitch.csv"

    def glitch(h, r):
        r[700, h.index("t")] += 1000.0
        return r
    rewrite(flight_log, bad, glitch)
    proc = emmae("replay", bad, "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    assert "1 time stamp(s) ahead of the next one" in proc.stderr
    doc = json.loads((tmp_path / "o" / "events.json").read_text())
    assert doc["skipped_samples"] == 1 and doc["samples"]["skipped: a non-finite value"] == 1
    assert any(e["surface"] == "da1" and e["kind"] == "declared" for e in doc["events"])


def test_replay_in_small_blocks_and_without_a_compiler_writes_the_same_files(flight_log, tmp_path):
    """The streamed replay's output does not depend on the block size nor on the binding (the C
    library, or EmmaeFdi on CasADi's virtual machine when the compiler fails)."""
    runs = {"default": [], "blocks": ["--block-rows", "333"]}
    out = {}
    for name, extra in runs.items():
        proc = emmae("replay", flight_log, "--out", tmp_path / name, *extra)
        assert proc.returncode == 0, proc.stderr
        out[name] = proc.stdout.replace(str(tmp_path / name), "OUT")
    env = {"CC": "/bin/false", "EMMAE_CACHE_DIR": str(tmp_path / "fresh-cache")}
    proc = emmae("replay", flight_log, "--out", tmp_path / "vm", env=env)
    assert proc.returncode == 0 and "virtual machine" in proc.stderr, proc.stderr
    assert out["blocks"] == out["default"] == proc.stdout.replace(str(tmp_path / "vm"), "OUT")
    for name in ("blocks", "vm"):
        for f in ("fdi.csv", "events.json"):
            assert (tmp_path / name / f).read_bytes() == (tmp_path / "default" / f).read_bytes(), (name, f)


def test_replay_preset_and_sensor_variances(flight_log, tmp_path):
    """--preset paper is the paper's configuration: on a single fault (no second-fault release at
    work, no excitation offline) it is the defaults with the paper's Rv, one deflection process
    noise (--q-isolated 0), the log's commands taken for the deflections (--servo-model off; on,
    the default, the filters see another input), filters that do not mix (--mixing-rate 0) and a
    first fault at its declaration (--first-confirm 0); a bad variance is a one-line error."""
    paper = emmae("replay", flight_log, "--out", tmp_path / "paper", "--preset", "paper", "--supervisor")
    paper_like = ("--q-isolated", "0", "--servo-model", "off", "--mixing-rate", "0", "--first-confirm", "0")
    rv = emmae("replay", flight_log, "--out", tmp_path / "rv", "--supervisor", "--Rv", "0.1", "0.1", "0.1", "0.02", "0.02",
               *paper_like)
    mixed = emmae("replay", flight_log, "--out", tmp_path / "mixed", "--supervisor", "--Rv", "0.1", "0.1", "0.1", "0.02",
                  "0.02", *paper_like[:-4], "--mixing-rate", "0.1", "--first-confirm", "0")
    assert mixed.returncode == 0 and (tmp_path / "mixed" / "fdi.csv").read_bytes() != (tmp_path / "rv" / "fdi.csv").read_bytes()
    q = emmae("replay", flight_log, "--out", tmp_path / "q", "--supervisor", "--Rv", "0.1", "0.1", "0.1", "0.02", "0.02",
              "--q-delta", "1e-3", *paper_like)
    servo = emmae("replay", flight_log, "--out", tmp_path / "servo", "--supervisor", "--Rv", "0.1", "0.1", "0.1", "0.02",
                  "0.02", "--q-isolated", "0", "--servo-model", "on", *paper_like[4:])
    assert servo.returncode == 0 and (tmp_path / "servo" / "fdi.csv").read_bytes() != (tmp_path / "rv" / "fdi.csv").read_bytes()
    on = emmae("replay", flight_log, "--out", tmp_path / "on", "--supervisor", "--servo-model", "on")
    default = emmae("replay", flight_log, "--out", tmp_path / "default", "--supervisor")
    assert paper.returncode == rv.returncode == default.returncode == 0, (paper.stderr, rv.stderr)
    assert (tmp_path / "paper" / "fdi.csv").read_bytes() == (tmp_path / "rv" / "fdi.csv").read_bytes()
    assert (tmp_path / "paper" / "fdi.csv").read_bytes() != (tmp_path / "default" / "fdi.csv").read_bytes()
    assert on.returncode == 0 and (tmp_path / "on" / "fdi.csv").read_bytes() == (tmp_path / "default" / "fdi.csv").read_bytes()
    assert q.returncode == 0 and (tmp_path / "q" / "fdi.csv").read_bytes() != (tmp_path / "rv" / "fdi.csv").read_bytes()
    bad = emmae("replay", flight_log, "--out", tmp_path / "bad", "--Rv", "0.1", "0.1", "0", "0.02", "0.02")
    assert bad.returncode == 2 and "Rv" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad").exists()
    bad = emmae("replay", flight_log, "--out", tmp_path / "bad", "--q-delta", "0")
    assert bad.returncode == 2 and "q-delta" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad").exists()
    bad = emmae("replay", flight_log, "--out", tmp_path / "bad", "--q-isolated", "-1e-3")
    assert bad.returncode == 2 and "q-isolated" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_replay_presets_are_the_fdi_presets():
    from emmae.cli.main import build_parser
    from emmae.codegen.fdi_settings import FDI_PRESETS

    replay = build_parser()._subparsers._group_actions[0].choices["replay"]
    preset = next(a for a in replay._actions if a.dest == "preset")
    assert tuple(preset.choices) == tuple(FDI_PRESETS)


def test_campaign_seeds_option_flies_a_subset_with_the_same_run_ids(capsys):
    from emmae.sim.campaign import load_campaign

    assert main(["campaign", "robustness", "--seeds", "1", "1", "--dry-run", "--show", "1"]) == 0
    out = capsys.readouterr().out
    camp = load_campaign("robustness")
    assert out.startswith(f"campaign robustness: {len(camp.variants)} runs (") and "seeds 1-1" in out
    first = next(camp.runs())
    assert first.seed == 1 and first.run_id in out
    assert main(["campaign", "robustness", "--seeds", "3", "1", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "--seeds 3 1: out of order" in err and "Traceback" not in err


def test_replay_of_a_log_with_no_valid_sample_fails_cleanly_and_writes_nothing(tmp_path):
    log = tmp_path / "slow.csv"
    log.write_text("t,p,q,r,alpha,beta,V,da1,da2,de1,de2,dr\n"
                   + "".join(f"{k * 0.01},0,0,0,0.05,0,3.0,0,0,0,0,0\n" for k in range(100)))
    assert_clean_failure(emmae("replay", log, "--out", tmp_path / "o"), "no valid sample")
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_figure_resolution_too_large_to_draw_is_a_usage_error(tmp_path):
    """--dpi 100000 asked matplotlib for a 10^10-pixel canvas (MemoryError: std::bad_alloc)."""
    proc = emmae("simulate", "--dpi", "100000", "--out", tmp_path / "o")
    assert_clean_failure(proc, "must be positive and at most 1200")
    assert not (tmp_path / "o").exists()
