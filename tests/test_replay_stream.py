"""The streaming replay (``emmae replay``): block by block, the same bytes as the whole-log replay."""
import json
import math

import numpy as np
import pytest

from emmae.codegen import find_compiler
from emmae.fdi import FdiSettings, LogFormatError
from emmae.fdi.replay import (BLOCK_ROWS, LOG_COLUMNS, ROW_T, ROW_V, ROW_Y, LogChecker, blocks_of, check_log,
                              format_rows, read_log, read_log_blocks, replay, replay_log, write_outputs)
from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation
from emmae.models.units import DEG

from test_bindings import random_log, twitchy_settings

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
ENGINES = [pytest.param("c", marks=needs_cc), "python"]


@pytest.fixture(scope="module")
def flight(tmp_path_factory, compiled):
    """A 30 s simulated log with a da1 lock and a de1 lock under it (declarations and removals)."""
    faults = FaultSchedule([Fault("da1", "lock", 5.0, 25.0, value=4 * DEG), Fault("de1", "lock", 12.0, 20.0, value=3 * DEG)])
    r = Simulation(SimConfig(duration=30.0, faults=faults, fdi=FdiSettings(), seed=4, reconfigure=False), compiled).run()
    d = tmp_path_factory.mktemp("flight")
    r.write_log(d / "log.csv")
    return d / "log.csv"


def limits(compiled):
    return compiled.aircraft.surface_min, compiled.aircraft.surface_max


def whole_log_replay(rows, out, compiled, st, kind="emmae"):
    """The replay before streaming: the whole log read, checked, replayed and written at once."""
    checked = check_log(rows, st, limits(compiled))
    fdi, table = replay(checked.rows, compiled, st, kind)
    write_outputs(out, fdi.names, table, fdi.events, fdi.skipped, fdi.kind,
                  extra={"samples": fdi.sample_counts, "log_warnings": checked.warnings})
    return fdi


def same_outputs(a, b):
    for name in ("fdi.csv", "events.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def write_csv(path, rows, header=LOG_COLUMNS):
    path.write_text(",".join(header) + "\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows))
    return path


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("block", [97, 1000])
def test_a_streamed_replay_writes_the_bytes_of_the_whole_log_replay(flight, compiled, tmp_path, engine, block):
    st = FdiSettings()
    fdi = whole_log_replay(read_log(flight), tmp_path / "whole", compiled, st)
    r = replay_log(read_log_blocks(flight, block), tmp_path / "stream", compiled, st, limits=limits(compiled),
                   engine=engine)
    same_outputs(tmp_path / "whole", tmp_path / "stream")
    assert r.engine == engine and r.rows == 3001 and r.processed == 3001
    assert [e.as_dict() for e in r.fdi.events] == [e.as_dict() for e in fdi.events]
    assert len(fdi.events) >= 4 and not list(tmp_path.glob("stream/.*"))  # no temporary file left


@needs_cc
def test_the_mmae_bank_streams_too(flight, compiled, tmp_path):
    st = FdiSettings()
    whole_log_replay(read_log(flight), tmp_path / "whole", compiled, st, "mmae")
    replay_log(read_log_blocks(flight, 500), tmp_path / "stream", compiled, st, "mmae", limits=limits(compiled))
    same_outputs(tmp_path / "whole", tmp_path / "stream")
    assert (tmp_path / "stream" / "fdi.csv").read_text().splitlines()[0].count("P_") == 16


def glitchy_rows(flight, at):
    rows = read_log(flight)
    for k in at:
        rows[k, ROW_T] += 1000.0
    return rows


@pytest.mark.parametrize("block", [1, 2, 3, 50, 100, 101])
def test_the_glitch_rule_works_across_block_boundaries(flight, block):
    """Glitches on a block's last row, on its first, two blocks apart, and time stamps missing around them."""
    rows = glitchy_rows(flight, [99, 201, 450, 451, 700])
    rows[[300, 301, 302, 399], ROW_T] = np.nan
    rows[600:700, ROW_T] = np.nan  # a block with no finite time at all
    st = FdiSettings()
    whole = check_log(rows, st)
    checker = LogChecker(st)
    parts = [checker.feed(b) for b in blocks_of(rows, block)] + [checker.finish()]
    assert np.array_equal(np.concatenate(parts), whole.rows, equal_nan=True)
    assert checker.warnings == whole.warnings and checker.rows_in == len(rows)
    assert "3 time stamp(s) ahead" in whole.warnings[0]  # 99, 201 and 700; 450-451 are not isolated


@pytest.mark.parametrize("engine", ENGINES)
def test_a_glitch_at_a_block_boundary_and_a_block_with_no_valid_row(flight, compiled, tmp_path, engine):
    st = FdiSettings()
    rows = glitchy_rows(flight, [199, 800])
    rows[400:600, ROW_V] = 2.0       # airspeed below V_min for two blocks: no valid row in them
    rows[1000:1200, ROW_Y] = np.nan  # nor in these
    log = write_csv(tmp_path / "log.csv", rows)
    whole_log_replay(read_log(log), tmp_path / "whole", compiled, st)
    r = replay_log(read_log_blocks(log, 200), tmp_path / "stream", compiled, st, limits=limits(compiled),
                   engine=engine)
    same_outputs(tmp_path / "whole", tmp_path / "stream")
    doc = json.loads((tmp_path / "stream" / "events.json").read_text())
    assert doc["skipped_samples"] == 402 == r.fdi.skipped
    assert "2 time stamp(s) ahead" in doc["log_warnings"][0]


@needs_cc
def test_every_event_of_a_block_is_kept(compiled, tmp_path):
    """Far more than the C ring's 32 events in one block: the C calls stop before the ring wraps."""
    rng = np.random.default_rng(7)
    st = twitchy_settings(rng, "emmae")
    table = np.array([[t, *y, V, *u] for t, y, V, u in random_log(rng, 4000)])
    fdi_py, expected = replay(check_log(table, st).rows, compiled, st)  # the replay's glitch rule
    assert len(fdi_py.events) > 100
    r = replay_log(blocks_of(table, 4000), tmp_path / "o", compiled, st)
    assert r.engine == "c" and r.fdi.events_lost == 0
    assert [e.as_dict() for e in r.fdi.events] == [e.as_dict() for e in fdi_py.events]
    doc = json.loads((tmp_path / "o" / "events.json").read_text())
    assert len(doc["events"]) == len(fdi_py.events)
    got = np.genfromtxt(tmp_path / "o" / "fdi.csv", delimiter=",", skip_header=1)
    np.testing.assert_array_equal(got, np.array([[float(f"{v:.12g}") for v in row] for row in expected]))


def test_the_block_reader_reads_what_read_log_reads(tmp_path):
    """Units rows, empty, non-numeric and quoted cells, short and long rows, blank lines (spaces only too),
    columns in any order."""
    header = ["V", "t", "extra", "p", "q", "r", "alpha", "beta", "da1", "da2", "de1", "de2", "dr"]
    lines = [" V ,t,extra,p,q,r,alpha,beta,da1,da2,de1,de2,dr", "[m/s],[s],[-],[rad/s]"]
    rng = np.random.default_rng(3)
    for k in range(300):
        vals = [f"{v!r}" for v in rng.normal(size=len(header))]
        vals[1] = repr(k * 0.01)
        if k % 17 == 3:
            vals[3] = ""
        if k % 23 == 5:
            vals[4] = "n/a"
        if k % 29 == 7:
            vals[5] = '"0.25"'
        if k % 31 == 9:
            vals[6] = "inf"
        if k % 37 == 11:
            vals = vals[:8]  # a short row
        if k % 41 == 13:
            vals = vals + ["1", "2"]  # a long row
        if k % 43 == 15:
            lines.append("" if k % 2 else "   ")
        if k == 150:
            lines.append("[again],[units]")
        lines.append(",".join(vals))
    log = tmp_path / "odd.csv"
    log.write_text("\n".join(lines) + "\n")
    whole = read_log(log)
    for block in (1, 7, 64, 1000):
        got = np.concatenate(list(read_log_blocks(log, block)))
        assert np.array_equal(got, whole, equal_nan=True), block
    assert len(whole) == 300 and np.isnan(whole).any() and np.isinf(whole).any()


def test_the_block_reader_reports_bad_files(tmp_path):
    (tmp_path / "header.csv").write_text(",".join(LOG_COLUMNS) + "\n[s]\n")
    with pytest.raises(LogFormatError, match="no data rows"):
        list(read_log_blocks(tmp_path / "header.csv"))
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(LogFormatError, match="empty log"):
        read_log_blocks(tmp_path / "empty.csv")
    (tmp_path / "short.csv").write_text("t,p\n0,1\n")
    with pytest.raises(LogFormatError, match="missing column"):
        read_log_blocks(tmp_path / "short.csv")  # checked at once, before any block is read
    (tmp_path / "bin.csv").write_bytes(",".join(LOG_COLUMNS).encode() + b"\n" + b"0,\xff\xfe\n" * 10)
    with pytest.raises(LogFormatError, match="UTF-8"):
        list(read_log_blocks(tmp_path / "bin.csv"))
    with pytest.raises(LogFormatError, match="no such log file"):
        read_log_blocks(tmp_path / "missing.csv")


@pytest.mark.parametrize("engine", ENGINES)
def test_a_log_with_no_valid_sample_leaves_no_output(compiled, tmp_path, engine):
    rows = np.zeros((50, len(LOG_COLUMNS)))
    rows[:, ROW_T] = np.arange(50) * 0.01
    rows[:, ROW_V] = 3.0  # below V_min throughout
    with pytest.raises(LogFormatError, match="no valid sample"):
        replay_log(blocks_of(rows, 16), tmp_path / "o", compiled, limits=limits(compiled), engine=engine)
    assert list((tmp_path / "o").iterdir()) == []
    with pytest.raises(LogFormatError, match="no data rows"):
        replay_log(iter([]), tmp_path / "o", compiled, engine=engine)


def test_time_unit_and_degrees_are_judged_on_the_first_block(flight, compiled, tmp_path):
    rows = read_log(flight)
    ms = rows.copy()
    ms[:, ROW_T] *= 1000
    with pytest.raises(LogFormatError, match="--time-unit ms"):
        replay_log(blocks_of(ms, 256), tmp_path / "o", compiled)
    assert not (tmp_path / "o" / "fdi.csv").exists()
    r = replay_log(blocks_of(ms, 256), tmp_path / "ms", compiled, time_unit="ms")
    assert r.processed == 3001
    deg = rows.copy()
    deg[:, ROW_Y] *= 180 / math.pi
    with pytest.raises(LogFormatError, match="degrees"):
        replay_log(blocks_of(deg, 256), tmp_path / "d", compiled)


@needs_cc
def test_the_c_formatter_prints_what_python_prints(compiled):
    from emmae.fdi import CompiledFdi

    rng = np.random.default_rng(5)
    special = [0.0, -0.0, 1.0, -1.0, math.nan, -math.nan, math.inf, -math.inf, 5e-324, 1.7976931348623157e308,
               1e-5, 9.99999999999e-5, 0.0001, 123456789012.0, 1234567890123.0, 0.1, 1 / 3, 2.5e-13, 1e22,
               2.0 ** -18, 3 * 2.0 ** -20, 999999999999.5, 999999999999.4, 9.999999999995e-5, 1e-11, 9.99999999999e-12,
               0.00999999999999, 0.009999999999995]  # exact ties at 12 digits, exponent and range boundaries
    values = np.r_[special, rng.normal(size=2000) * 10.0 ** rng.integers(-14, 15, 2000),
                   rng.uniform(0, 1, 1000), np.round(rng.uniform(-1e6, 1e6, 500), 3),
                   rng.integers(1, 10 ** 6, 500) * 2.0 ** -rng.integers(0, 60, 500),
                   rng.integers(0, 2 ** 63, 1000, dtype=np.uint64).view(float)]
    values = np.r_[values, np.zeros((-len(values)) % 28)].reshape(-1, 28)
    text = bytes(CompiledFdi(compiled).format_rows(values)).decode()
    assert text == format_rows(values)
    assert text.splitlines()[0].split(",")[:8] == ["0", "-0", "1", "-1", "nan", "nan", "inf", "-inf"]


def test_the_cli_default_block_is_the_librarys():
    from emmae.cli.main import build_parser

    assert build_parser().parse_args(["replay", "log.csv"]).block_rows == BLOCK_ROWS


def test_an_unknown_engine_is_a_typed_error(compiled, tmp_path):
    from emmae.fdi import FdiError

    with pytest.raises(FdiError, match="engine must be"):
        replay_log(iter([]), tmp_path / "o", compiled, engine="gpu")
