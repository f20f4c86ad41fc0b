"""The command line never shows a traceback: every expected failure is one line on stderr and
exit code 2, checked on the real command in a subprocess, and no file outside --out changes."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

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
])
def test_expected_failures_are_one_line_and_exit_code_2(work, args, match):
    (work / "huge.toml").write_text('name = "huge"\n[simulation]\nduration = 1e9\n')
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


def test_version_and_defaults_in_help():
    proc = emmae("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("emmae ")
    text = emmae("simulate", "--help").stdout
    for option in ("--seed", "--out", "--aircraft", "--no-figures", "--fdi-engine"):
        line = text[text.index(option + " "):]
        assert "(default:" in line.split("\n  -")[0], option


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
