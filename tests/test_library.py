"""The embeddable C FDI library: strict build, equality with the Python FDI, sanitizers."""
import dataclasses
import shutil
import subprocess

import numpy as np
import pytest

from emmae.cli.main import main
from emmae.codegen import FunctionSet, find_compiler
from emmae.codegen.fdi_settings import schema
from emmae.codegen.library import compile_library, compiled_fdi_library
from emmae.fdi import CompiledFdi, EmmaeFdi, FdiSettings, FdiSettingsError, MeasurementError
from emmae.fdi.replay import read_log, read_log_blocks, replay_log
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from pathlib import Path
from emmae.models.units import DEG

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
FUZZ = Path(__file__).parent / "c" / "fuzz_fdi.c"
#: The single-precision build (the Makefile's REAL='...'): every constant a float, no promotion to double.
FLOAT_FLAGS = ["-DEMMAE_FLOAT", "-fsingle-precision-constant", "-Wdouble-promotion"]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    out = tmp_path_factory.mktemp("lib")
    assert main(["codegen", "--library", "--out", str(out)]) == 0
    return out


def test_library_builds_strictly_with_its_makefile(library):
    if shutil.which("make") is None:
        pytest.skip("no make")
    proc = subprocess.run(["make", "-C", str(library)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (library / "replay_example").exists() and (library / "libemmae_fdi.a").exists()
    head = (library / "emmae_fdi_config.h").read_text()
    assert "#define EMMAE_NFILT 6" in head and "do not edit" in head


def test_library_reproduces_the_python_fdi(library, compiled, tmp_path):
    st = FdiSettings()
    st.supervisor.enabled = True
    faults = FaultSchedule([Fault("da1", "lock", 5.0, 40.0, value=4 * DEG), Fault("de1", "lock", 15.0, 30.0, value=3 * DEG)])
    r = Simulation(SimConfig(duration=50.0, faults=faults, fdi=st, seed=3, reconfigure=False), compiled).run()
    r.write_log(tmp_path / "log.csv")
    rows = read_log(tmp_path / "log.csv")
    rows[100, 2] = np.nan  # a bad sample, skipped by both
    c = CompiledFdi(compiled, st, library=compile_library(library, tmp_path / "libfdi.so"))
    py = EmmaeFdi(compiled, st)
    u_prev = np.zeros(5)
    worst = 0.0
    for row in rows:
        t, y, V, u = row[0], row[1:6], row[6], row[7:12]
        assert py.step(t, y, V, u_prev) == bool(c.step(t, y, V, u_prev))
        worst = max(worst, np.max(np.abs(py.p - c.p)), np.max(np.abs(py.xhat - c.xhat)),
                    np.max(np.abs(py.filtered - c.filtered)), np.max(np.abs(py.excitation(t) - c.excitation(t))))
        e_py = np.array([py.estimate(i) for i in range(5)])
        e_c = np.array([c.estimate(i) for i in range(5)])
        assert np.array_equal(np.isnan(e_py), np.isnan(e_c))
        worst = max(worst, np.nanmax(np.abs(e_py - e_c)) if np.isfinite(e_py).any() else 0.0)
        assert np.array_equal(py.declared, c.declared), t
        u_prev = u
    assert worst <= 1e-9
    assert c.skipped == py.skipped == 1
    # batch replay: the whole log in one C call gives the same probabilities
    batch = CompiledFdi(compiled, st, library=compile_library(library, tmp_path / "libfdi2.so")).run(rows)
    np.testing.assert_allclose(batch[-1], py.p, rtol=0, atol=1e-12)
    assert len(py.events) == 4  # both faults declared and removed: the comparison covered the logic
    assert [(e.t, e.surface, e.kind, e.role) for e in c.events] == [(e.t, e.surface, e.kind, e.role) for e in py.events]
    np.testing.assert_allclose([e.dhat for e in c.events], [e.dhat for e in py.events], rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def example_log(compiled, tmp_path_factory):
    """A 20 s simulated flight with a da1 lock, then a de1 lock under it (declarations and removals)."""
    st = FdiSettings()
    st.supervisor.enabled = True
    faults = FaultSchedule([Fault("da1", "lock", 3.0, 17.0, value=4 * DEG), Fault("de1", "lock", 8.0, 14.0, value=3 * DEG)])
    r = Simulation(SimConfig(duration=20.0, faults=faults, fdi=st, seed=6, reconfigure=False), compiled).run()
    log = tmp_path_factory.mktemp("example") / "log.csv"
    r.write_log(log)
    return log


@pytest.fixture(scope="module")
def example(library):
    """``replay_example`` built by the library's Makefile (strict flags)."""
    if shutil.which("make") is None:
        pytest.skip("no make")
    proc = subprocess.run(["make", "-C", str(library), "replay_example"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return library / "replay_example"


def replay_example(exe, log, *options):
    proc = subprocess.run([str(exe), str(log), *options], capture_output=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.parametrize("options", [(), ("--supervisor",), ("--no-second-fault", "--cutoff", "0.5", "--high", "0.7")])
def test_replay_example_writes_the_fdi_csv_of_emmae_replay(example, compiled, example_log, tmp_path, options):
    st = FdiSettings()
    st.supervisor.enabled = "--supervisor" in options
    if "--no-second-fault" in options:
        st.second_fault, st.second_stage.cutoff, st.second_stage.high = False, 0.5, 0.7
    r = replay_log(read_log_blocks(example_log), tmp_path / "py", compiled, st,
                   limits=(compiled.aircraft.surface_min, compiled.aircraft.surface_max))
    assert any(e.kind == "declared" for e in r.fdi.events) and any(e.kind == "removed" for e in r.fdi.events)
    text = replay_example(example, example_log, *options)
    expected = (tmp_path / "py" / "fdi.csv").read_bytes()
    assert text.splitlines()[0] == expected.splitlines()[0]  # the same header
    assert text == expected  # the same formatter and the same numbers: the same bytes


def test_replay_example_checks_its_options(example, example_log):
    for bad, match in ((["--bogus"], b"unknown option"), (["--Ts", "-1"], b"rejected the settings"),
                       (["--Rv", "0.1,0.2"], b"bad value"), ([], b"usage"),
                       (["--gust-meter"], b"rejected the settings")):  # this library has no gust states
        args = [str(example), *([str(example_log)] if bad else []), *bad]
        proc = subprocess.run(args, capture_output=True)
        assert proc.returncode == 2 and match in proc.stderr, (bad, proc.stderr)
    vec = replay_example(example, example_log, "--Rv", ",".join(repr(v) for v in FdiSettings().Rv))
    assert vec == replay_example(example, example_log)  # the defaults, spelled out
    assert replay_example(example, example_log, "--Rv", "0.1,0.1,0.1,0.02,0.02") != vec
    assert replay_example(example, example_log, "--no-second-fault") != vec  # the option reached the FDI


@pytest.fixture(scope="module")
def float_example(library, tmp_path_factory):
    """``replay_example`` built by the Makefile in single precision (REAL=FLOAT_FLAGS)."""
    if shutil.which("make") is None:
        pytest.skip("no make")
    d = tmp_path_factory.mktemp("float")
    for f in library.iterdir():
        if f.suffix in (".c", ".h") or f.name == "Makefile":
            shutil.copy(f, d)
    proc = subprocess.run(["make", "-C", str(d), f"REAL={' '.join(FLOAT_FLAGS)}"], capture_output=True, text=True)
    if proc.returncode != 0 and "single-precision-constant" in proc.stderr:
        pytest.skip("the compiler has no -fsingle-precision-constant")
    assert proc.returncode == 0, proc.stderr
    return d / "replay_example"


def fdi_table(text: bytes):
    lines = text.decode().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def declarations(header, table):
    """(surface, declared or removed, time) of each change of a fault_ column."""
    out = []
    for j, name in enumerate(header):
        if name.startswith("fault_"):
            for k in np.flatnonzero(np.diff(table[:, j]) != 0) + 1:
                out.append((name[6:], int(table[k, j]), table[k, 0]))
    return sorted(out, key=lambda e: e[2])


@pytest.mark.parametrize("options", [("--supervisor",), ("--no-second-fault",)])
def test_the_single_precision_build_agrees_with_the_double_one(example, float_example, example_log, options):
    """Measured on this 20 s log (da1, then de1 under it): the same declarations and removals at
    the same samples; |dp| <= 2.1e-5, |dhat| <= 1.8e-7 rad, |xhat| <= 7.1e-6 (with and without the
    second-fault handling).  The tolerances give about 5x that, and one sample for the events (the
    dwell timers run on float time stamps; an earlier version of the logic had one a sample early)."""
    header, d = fdi_table(replay_example(example, example_log, *options))
    header_f, f = fdi_table(replay_example(float_example, example_log, *options))
    assert header_f == header and f.shape == d.shape  # the same samples processed
    np.testing.assert_allclose(f[:, 0], d[:, 0], rtol=1e-6, atol=0)  # time stamps as floats
    ev_d, ev_f = declarations(header, d), declarations(header, f)
    assert len(ev_d) >= 2 and [e[:2] for e in ev_f] == [e[:2] for e in ev_d]
    assert max(abs(a[2] - b[2]) for a, b in zip(ev_d, ev_f)) <= 0.01 + 1e-5  # within one sample
    col = {c: j for j, c in enumerate(header)}
    groups = {g: [j for c, j in col.items() if c.startswith(g)] for g in ("P_", "dhat_", "xhat_")}
    assert np.max(np.abs(f[:, groups["P_"]] - d[:, groups["P_"]])) <= 1e-4
    dh_d, dh_f = d[:, groups["dhat_"]], f[:, groups["dhat_"]]
    assert np.array_equal(np.isnan(dh_d), np.isnan(dh_f))
    assert np.nanmax(np.abs(dh_f - dh_d)) <= 1e-6
    assert np.max(np.abs(f[:, groups["xhat_"]] - d[:, groups["xhat_"]])) <= 4e-5


def test_the_single_precision_build_skips_infinities(example, float_example, example_log, tmp_path):
    """In float the step's finiteness bound is FLT_MAX, not DBL_MAX (which a float holds as +Inf)."""
    lines = example_log.read_text().splitlines()
    head = lines[0].split(",")
    for k, (col, v) in zip((100, 200, 300, 400), (("p", "inf"), ("V", "-inf"), ("da1", "inf"), ("q", "nan"))):
        cells = lines[k].split(",")
        cells[head.index(col)] = v
        lines[k] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    _, d = fdi_table(replay_example(example, bad))
    _, f = fdi_table(replay_example(float_example, bad))
    assert len(d) == len(f) == len(lines) - 1 - 3  # each bad measurement skipped; a bad command not used
    np.testing.assert_allclose(f[:, 0], d[:, 0], rtol=1e-6, atol=0)
    assert np.all(np.isfinite(f[:, 1:7])) and np.all(np.isfinite(f[:, -5:]))


@pytest.mark.parametrize("precision", ["double", "float"])
def test_library_survives_a_million_random_inputs_under_sanitizers(library, tmp_path, precision):
    cc = find_compiler()
    exe = tmp_path / "fuzz"
    srcs = [str(FUZZ), str(library / "emmae_fdi.c"), str(library / "paper_uav_fdi.c")]
    real = FLOAT_FLAGS if precision == "float" else []
    cmd = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1", "-g", "-fno-omit-frame-pointer",
           "-fsanitize=address,undefined", "-fno-sanitize-recover=undefined", *real, f"-I{library}", *srcs,
           "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 and "sanitize" in proc.stderr:
        pytest.skip(f"sanitizers unavailable: {proc.stderr[-300:]}")
    if proc.returncode != 0 and "single-precision-constant" in proc.stderr:
        pytest.skip(f"{cc} has no -fsingle-precision-constant")
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(exe), "1000000"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "1000000 steps" in run.stdout and "runtime error" not in run.stderr
    processed = int(run.stdout.split(",")[1].split()[0])
    assert 500_000 < processed < 1_000_000  # most samples are used, the bad ones are skipped


def test_compiled_fdi_checks_its_input(compiled):
    fdi = CompiledFdi(compiled, FdiSettings())
    with pytest.raises(MeasurementError, match="y must have 5"):
        fdi.step(0.0, np.zeros(4), 30.0, np.zeros(5))
    for t, V in (("abc", 30.0), (None, 30.0), (0.0, np.array([30.0, 1.0]))):  # were ctypes.ArgumentError
        with pytest.raises(MeasurementError, match="must be a real number"):
            fdi.step(t, np.zeros(5), V, np.zeros(5))
    y = np.array([0.0, 0.0, 0.0, 0.05, 0.0])
    assert fdi.step(0.0, y, 30.0, np.zeros(5))
    assert not fdi.step(0.01, np.r_[np.nan, y[1:]], 30.0, np.zeros(5))   # NaN measurement: skipped
    assert not fdi.step(0.01, y, 2.0, np.zeros(5))                       # airspeed below V_min: skipped
    assert fdi.skipped == 2 and np.all(np.isfinite(fdi.p))
    with pytest.raises(MeasurementError, match="time must increase"):
        fdi.step(0.0, y, 30.0, np.zeros(5))
    with pytest.raises(MeasurementError, match="must have 12 columns"):
        fdi.run(np.zeros((3, 5)))
    with pytest.raises(FdiSettingsError, match="floor"):
        CompiledFdi(compiled, FdiSettings(floor=0.2))


def test_compiled_fdi_refuses_a_library_generated_for_another_fdi(compiled, aircraft, tmp_path):
    """The C library says what it was generated for (emmae_id): another bank kind's, another
    aircraft's or a single-precision build's state layout would be written past, so the binding
    refuses them, and files that are not an FDI library, before it hands over a buffer."""
    from emmae.codegen import Registry
    from emmae.codegen.library import generate_library, library_id
    from emmae.fdi import FdiError
    from emmae.models import load_aircraft

    assert library_id(compiled.registry, "emmae").startswith("paper_uav emmae nfilt=6 nsurf=5 ny=5 nstate=325 "
                                                              "nsettings=62 build=")
    # an aircraft file edited but not renamed, or other MMAE levels, change the build
    assert library_id(Registry(compiled.registry.aircraft, mmae_levels=(0.0, 0.3, 0.6)), "mmae") != library_id(
        compiled.registry, "mmae")
    with pytest.raises(FdiError, match=r"generated for 'paper_uav mmae nfilt=16 .* real=double', not for 'paper_uav emmae"):
        CompiledFdi(compiled, kind="emmae", library=compiled_fdi_library(compiled.registry, kind="mmae"))
    vtail = compiled_fdi_library(Registry(load_aircraft("vtail_uav")))
    with pytest.raises(FdiError, match="generated for 'vtail_uav emmae"):
        CompiledFdi(compiled, library=vtail)
    src = tmp_path / "float"
    generate_library(compiled.registry, src, FdiSettings())
    single = compile_library(src, tmp_path / "libsingle.so", extra_flags=FLOAT_FLAGS)
    with pytest.raises(FdiError, match="real=float', not for 'paper_uav emmae .* real=double'"):
        CompiledFdi(compiled, library=single)
    with pytest.raises(FdiError, match="cannot load the FDI library"):
        CompiledFdi(compiled, library=tmp_path / "missing.so")
    (tmp_path / "junk.so").write_bytes(b"not a library")
    with pytest.raises(FdiError, match="cannot load the FDI library"):
        CompiledFdi(compiled, library=tmp_path / "junk.so")
    with pytest.raises(FdiError, match="is not an emmae FDI library of this version .*: no emmae_size"):
        CompiledFdi(compiled, library=compiled.library_of("emmae_step"))


def test_compiled_fdi_library_is_built_once(compiled, tmp_path):
    a = compiled_fdi_library(compiled.registry, tmp_path)
    mtime = a.stat().st_mtime_ns
    b = compiled_fdi_library(compiled.registry, tmp_path)
    assert a == b and b.stat().st_mtime_ns == mtime
    # the library, the lock its builds take and its digest
    assert sorted(p.name for p in tmp_path.iterdir()) == [a.name, a.name + ".lock", a.name + ".sha256"]


def test_concurrent_builds_of_one_library_build_it_once(tmp_path):
    """Two workers that need the same missing library: one builds it, the other waits on the lock
    and loads what the first built (both start together and the build takes a while)."""
    import threading
    import time

    from emmae.codegen.numeric import cached_build

    so, builds, start = tmp_path / "libx.so", [], threading.Barrier(2)

    def build(target):
        builds.append(threading.get_ident())
        time.sleep(0.5)
        target.write_bytes(b"built once")

    def worker(out):
        start.wait()
        out.append(cached_build(so, build))

    got = []
    threads = [threading.Thread(target=worker, args=(got,)) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1 and got == [so, so] and so.read_bytes() == b"built once"


def test_closed_loop_is_the_same_with_the_c_and_python_engines(compiled):
    st = FdiSettings()
    st.supervisor.enabled = True
    faults = FaultSchedule([Fault("da2", "lock", 2.0, 20.0, value=-3 * DEG), Fault("dr", "lock", 6.0, 20.0, value=4 * DEG)])
    runs = {}
    for engine in ("c", "python"):
        cfg = SimConfig(duration=20.0, faults=faults, fdi=st, seed=5, turbulence="light", fdi_engine=engine)
        runs[engine] = Simulation(cfg, compiled).run()
    c, py = runs["c"], runs["python"]
    assert [e.kind for e in py.events].count("declared") >= 2  # both faults isolated: the logic was exercised
    np.testing.assert_allclose(c.data, py.data, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.fdi_table(), py.fdi_table(), rtol=0, atol=1e-9)
    assert [(e.t, e.surface, e.kind, e.role) for e in c.events] == [(e.t, e.surface, e.kind, e.role) for e in py.events]


def test_every_fdi_setting_reaches_the_c_library():
    """A setting the C struct does not carry would make CompiledFdi silently differ from EmmaeFdi.
    The three structural fields, the measurement set, the gust states and the rate states, choose the
    generated functions themselves (and the bindings refuse settings the functions are not generated for)."""
    st = FdiSettings()
    expected, structural = set(), []
    for f in dataclasses.fields(st):
        v = getattr(st, f.name)
        if f.metadata.get("structural"):
            structural.append(f.name)
            continue
        if dataclasses.is_dataclass(v):
            expected |= {f"{f.name}.{g.name}" for g in dataclasses.fields(v)}
        else:
            expected.add(f.name)
    assert structural == ["measurement", "gust_states", "rate_states", "float_filters"]
    with pytest.raises(FdiSettingsError, match="generated for 'paper'"):
        EmmaeFdi(FunctionSet(backend="casadi"), FdiSettings.vaneless())
    with pytest.raises(FdiSettingsError, match="generated without the gust states"):
        EmmaeFdi(FunctionSet(backend="casadi"), FdiSettings(gust_states=True))
    with pytest.raises(FdiSettingsError, match="generated without the deflection rate states"):
        EmmaeFdi(FunctionSet(backend="casadi"), FdiSettings(rate_states=True))
        if dataclasses.is_dataclass(v):
            expected |= {f"{f.name}.{g.name}" for g in dataclasses.fields(v)}
        else:
            expected.add(f.name)
    assert {f.path for f in schema()} == expected
    from emmae.fdi.compiled import CSettings

    assert [name for name, _ in CSettings._fields_] == [f.c_name for f in schema()]
