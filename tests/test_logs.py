"""PX4 ULog and ArduPilot DataFlash logs into the FDI replay: real files in the real binary formats,
read back through pyulog and pymavlink, the map's schema, unit and servo conversions, the resampling,
and the command line."""
import copy
import json
import math
import struct
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from emmae.cli.main import main
from emmae.fdi import FdiSettings, LogChannelError, LogFormatError, LogMapError
from emmae.fdi.logs import DATAFLASH_HEADER, load_map, map_from_dict, read_flight_log
from emmae.fdi.replay import LOG_COLUMNS, check_log, read_log, replay
from emmae.models import SURFACES
from emmae.models.units import DEG

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

COL = {c: i for i, c in enumerate(LOG_COLUMNS)}


# --- fixture writers: the binary formats as the autopilots write them -------------------------------------------

ULOG_TYPES = {"uint64_t": "Q", "float": "f", "double": "d", "uint8_t": "B", "int8_t": "b", "uint16_t": "H",
              "int32_t": "i", "bool": "?"}


def write_ulog(path, topics):
    """A ULog file (PX4's format, version 1): header, flag bits, formats, subscriptions, then data by time.

    ``topics``: list of (name, multi_id, fields, samples) with ``fields`` a list of (type, name), the first
    ``("uint64_t", "timestamp")``, arrays as ``"float[3]"``, and ``samples`` a list of flat value tuples.
    """
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))

    def message(kind, payload):
        out.extend(struct.pack("<HB", len(payload), ord(kind)) + payload)

    message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    codes, done = {}, set()
    for name, _, fields, _ in topics:
        code = "<"
        for ftype, _ in fields:
            base, _, n = ftype.partition("[")
            code += (n.rstrip("]") if n else "") + ULOG_TYPES[base]
        codes[name] = code
        if name not in done:
            message("F", (name + ":" + "".join(f"{t} {n};" for t, n in fields)).encode())
            done.add(name)
    for msg_id, (name, multi_id, _, _) in enumerate(topics):
        message("A", struct.pack("<BH", multi_id, msg_id) + name.encode())
    data = [(s[0], msg_id, struct.pack("<H", msg_id) + struct.pack(codes[name], *s))
            for msg_id, (name, _, _, samples) in enumerate(topics) for s in samples]
    for _, _, payload in sorted(data, key=lambda d: (d[0], d[1])):
        message("D", payload)
    Path(path).write_bytes(bytes(out))


DF_TYPES = {"Q": "Q", "f": "f", "B": "B", "H": "H", "h": "h", "i": "i", "I": "I", "d": "d", "n": "4s", "N": "16s",
            "Z": "64s"}


def write_dataflash(path, messages):
    """An ArduPilot DataFlash (.bin) file: the FMT of FMT, one FMT per message type, then the messages by time.

    ``messages``: list of (name, format chars, columns, rows) with ``rows`` value tuples, TimeUS first.
    """
    def frame(msg_type, code, values):
        return bytes((0xA3, 0x95, msg_type)) + struct.pack("<" + code, *values)

    fmt_code = "BB4s16s64s"
    out = bytearray(frame(0x80, fmt_code, (0x80, 3 + struct.calcsize("<" + fmt_code), b"FMT", b"BBnNZ",
                                           b"Type,Length,Name,Format,Columns")))
    data = []
    for msg_type, (name, chars, columns, rows) in enumerate(messages, start=100):
        code = "".join(DF_TYPES[c] for c in chars)
        out += frame(0x80, fmt_code, (msg_type, 3 + struct.calcsize("<" + code), name.encode(), chars.encode(),
                                      ",".join(columns).encode()))
        data += [(r[0], msg_type, frame(msg_type, code, r)) for r in rows]
    for _, _, payload in sorted(data, key=lambda d: (d[0], d[1])):
        out += payload
    Path(path).write_bytes(bytes(out))


def px4_topics(t_us, rates=None, alpha=None, beta=None, V=None, servos=None, rates_t=None, alpha_t=None,
               beta_t=None, V_t=None, servos_t=None):
    """The topics of the built-in px4 map from arrays (each with its own time stamps, default ``t_us``)."""
    def stamps(ts):
        return t_us if ts is None else ts

    topics = []
    if rates is not None:
        topics.append(("vehicle_angular_velocity", 0,
                       [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[3]", "xyz")],
                       [(int(t), int(t), *map(float, v)) for t, v in zip(stamps(rates_t), rates)]))
    for name, field, vals, ts in (("airflow_aoa", "aoa_rad", alpha, alpha_t), ("airflow_slip", "slip_rad", beta, beta_t),
                                  ("airspeed_validated", "true_airspeed_m_s", V, V_t)):
        if vals is not None:
            topics.append((name, 0, [("uint64_t", "timestamp"), ("float", field), ("uint8_t", "valid")],
                           [(int(t), float(v), 1) for t, v in zip(stamps(ts), vals)]))
    if servos is not None:
        topics.append(("actuator_servos", 0,
                       [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[8]", "control")],
                       [(int(t), int(t), *map(float, v), *[0.0] * (8 - len(v))) for t, v in zip(stamps(servos_t), servos)]))
    return topics


def px4_map_dict():
    return tomllib.loads(resources.files("emmae.fdi").joinpath("maps", "px4.toml").read_text())


def ardupilot_map_dict():
    return tomllib.loads(resources.files("emmae.fdi").joinpath("maps", "ardupilot.toml").read_text())


def write_map(path, data):
    """A map dict as TOML (the flat two-level layout of the map files)."""
    lines = [f"{k} = {json.dumps(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            flat = {kk: vv for kk, vv in v.items() if not isinstance(vv, dict)}
            if flat:
                lines += [f"[{k}]"] + [f"{kk} = {json.dumps(vv)}" for kk, vv in flat.items()]
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    lines += [f"[{k}.{kk}]"] + [f"{a} = {json.dumps(b)}" for a, b in vv.items()]
    Path(path).write_text("\n".join(lines) + "\n")
    return path


# --- maps -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["px4", "ardupilot"])
def test_the_built_in_maps_name_every_input_and_surface(name):
    m = load_map(name)
    assert set(m.surfaces) == set(SURFACES.names)
    assert ["t", *m.inputs, *m.surfaces] == list(LOG_COLUMNS)
    assert m.format == {"px4": "ulog", "ardupilot": "dataflash"}[name]


def _unknown_surface(d):
    d["surfaces"]["flap"] = dict(d["surfaces"][SURFACES.names[0]])


@pytest.mark.parametrize("change,key", [
    (lambda d: d.__setitem__("extra", 1), "extra"),
    (lambda d: d.__setitem__("format", "csv"), "format"),
    (lambda d: d["time"].__setitem__("unit", "ns"), "time.unit"),
    (lambda d: d["time"].pop("field"), "time.field"),
    (lambda d: d["inputs"].pop("q"), "inputs.q"),
    (lambda d: d["inputs"].__setitem__("pdot", {}), "inputs.pdot"),
    (lambda d: d["inputs"]["p"].__setitem__("field", 3), "inputs.p.field"),
    (lambda d: d["inputs"]["p"].__setitem__("unit", "deg"), "inputs.p.unit"),
    (lambda d: d["inputs"]["alpha"].__setitem__("unit", "rad/s"), "inputs.alpha.unit"),
    (lambda d: d["inputs"]["p"].__setitem__("message", "IMU"), "inputs.p.message"),
    (lambda d: d["inputs"]["p"].__setitem__("scale", 2.0), "inputs.p.scale"),
    (lambda d: d["inputs"]["V"].__setitem__("instance", -1), "inputs.V.instance"),
    (lambda d: d["inputs"]["V"].__setitem__("instance", 1.0), "inputs.V.instance"),
    (_unknown_surface, "surfaces.flap"),
    (lambda d: d["surfaces"].pop(SURFACES.names[-1]), f"surfaces.{SURFACES.names[-1]}"),
    (lambda d: d["surfaces"]["de1"].__setitem__("sign", 0), "surfaces.de1.sign"),
    (lambda d: d["surfaces"]["de1"].__setitem__("sign", True), "surfaces.de1.sign"),
    (lambda d: d["surfaces"]["de1"].pop("sign"), "surfaces.de1.sign"),
    (lambda d: d["surfaces"]["de1"].__setitem__("gain_below", -1.0), "surfaces.de1.gain_below"),
    (lambda d: d["surfaces"]["da1"].__setitem__("throw_deg", "20"), "surfaces.da1.throw_deg"),
    (lambda d: d["surfaces"]["da1"].pop("trim"), "surfaces.da1.trim"),
    (lambda d: d["surfaces"]["da1"].__setitem__("pwm_min", 1100), "surfaces.da1.pwm_min"),
    (lambda d: d["surfaces"].__setitem__("da1", 3), "surfaces.da1"),
])
def test_map_schema_errors_name_the_key(change, key, tmp_path):
    d = px4_map_dict()
    map_from_dict(copy.deepcopy(d))  # the unchanged map is valid
    change(d)
    with pytest.raises(LogMapError) as e:
        map_from_dict(d, source="m.toml")
    assert e.value.key == key and f"m.toml: {key}:" in str(e.value)
    path = write_map(tmp_path / "mine.toml", d)
    with pytest.raises(LogMapError, match=f"mine.toml: {key}:"):
        load_map(path)


def test_a_surface_the_aircraft_does_not_have_is_named():
    d = px4_map_dict()
    _unknown_surface(d)
    with pytest.raises(LogMapError, match="flap: unknown key: not a surface of the aircraft model") as e:
        map_from_dict(d)
    assert all(s in str(e.value) for s in SURFACES)


def test_a_map_that_is_no_file_nor_built_in(tmp_path):
    with pytest.raises(LogMapError, match="no such log map file or built-in"):
        load_map(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("name = [\n")
    with pytest.raises(LogMapError, match="not valid TOML"):
        load_map(tmp_path / "bad.toml")


# --- conversions and resampling ---------------------------------------------------------------------------------

def test_pwm_and_degrees_convert_in_closed_form(tmp_path, aircraft):
    """A PWM of trim + gain gives exactly the throw (the aircraft's limit), trim - gain its negative, a negative
    sign flips them, a gain per side; degrees and deg/s become radians."""
    d = ardupilot_map_dict()
    d["inputs"]["p"]["unit"] = "deg/s"
    d["surfaces"]["da2"]["sign"] = -1
    d["surfaces"]["de1"]["gain_below"] = 300.0
    m = map_from_dict(d)
    t = [1_000_000 + 10_000 * k for k in range(4)]
    #          da1   de1   thr   dr    da2   de2
    pwm = [(1900, 1900, 1000, 1900, 1900, 1700),
           (1100, 1200, 1000, 1100, 1100, 1300),
           (1500, 1500, 1000, 1500, 1500, 1500),
           (1700, 1350, 1000, 1600, 1300, 1500)]
    write_dataflash(tmp_path / "f.bin", [
        ("IMU", "QBffff", ["TimeUS", "I", "GyrX", "GyrY", "GyrZ", "AccX"], [(ti, 0, 90.0, 0.5, -0.25, 9.81) for ti in t]),
        ("AOA", "Qff", ["TimeUS", "AOA", "SSA"], [(ti, 4.5, -2.25) for ti in t]),
        ("ARSP", "QBff", ["TimeUS", "I", "Airspeed", "DiffPress"], [(ti, 0, 27.5, 0.0) for ti in t]),
        ("RCOU", "QHHHHHH", ["TimeUS", "C1", "C2", "C3", "C4", "C5", "C6"], [(ti, *p) for ti, p in zip(t, pwm)]),
    ])
    rows = read_flight_log(tmp_path / "f.bin", m, Ts=0.01)
    lo, hi = aircraft.surface_min, aircraft.surface_max
    i = {s: SURFACES.index(s) for s in SURFACES}
    assert rows.shape == (4, len(LOG_COLUMNS))
    assert list(rows[:, COL["da1"]]) == [hi[i["da1"]], lo[i["da1"]], 0.0, hi[i["da1"]] / 2]
    assert list(rows[:, COL["da2"]]) == [lo[i["da2"]], hi[i["da2"]], 0.0, hi[i["da2"]] / 2]
    assert list(rows[:, COL["de1"]]) == [hi[i["de1"]], lo[i["de1"]], 0.0, lo[i["de1"]] / 2]
    assert list(rows[:, COL["dr"]]) == [hi[i["dr"]], lo[i["dr"]], 0.0, hi[i["dr"]] / 4]
    assert list(rows[:, COL["de2"]]) == [hi[i["de2"]] / 2, lo[i["de2"]] / 2, 0.0, 0.0]
    assert np.all(rows[:, COL["p"]] == 90.0 * DEG) and np.all(rows[:, COL["q"]] == 0.5)
    assert np.all(rows[:, COL["alpha"]] == 4.5 * DEG) and np.all(rows[:, COL["beta"]] == -2.25 * DEG)
    assert np.all(rows[:, COL["V"]] == 27.5)
    assert np.allclose(rows[:, COL["t"]], [1.0, 1.01, 1.02, 1.03], rtol=0, atol=1e-12)


def ramp(t_s, a, b):
    return a + b * t_s


@pytest.mark.parametrize("Ts", [0.01, 0.005])
def test_topics_at_different_rates_come_out_on_one_time_base(tmp_path, Ts):
    """Rates at 250 Hz, vanes at 50 and 100 Hz, airspeed at 20 Hz, servos at 50 Hz, none starting or ending
    together: the time base starts at the latest first stamp and ends by the earliest last one; ramps are
    interpolated exactly (nearest-previous would be up to a sample period late), servo outputs are held."""
    us = 1e-6
    rates_t = np.arange(1_000_000, 3_000_001, 4_000)
    aoa_t = np.arange(1_234_000, 3_000_001, 20_000)
    slip_t = np.arange(1_000_000, 2_800_001, 10_000)
    V_t = np.arange(900_000, 3_100_001, 50_000)
    servo_t = np.arange(1_010_000, 3_200_001, 20_000)
    servos = [[((j + s) % 7 - 3) / 4 for s in range(len(SURFACES))] for j in range(len(servo_t))]
    write_ulog(tmp_path / "f.ulg", px4_topics(
        None, rates=[(ramp(t * us, 0.5, 0.25), ramp(t * us, -0.1, 0.5), 0.125) for t in rates_t], rates_t=rates_t,
        alpha=ramp(aoa_t * us, 0.05, 0.01), alpha_t=aoa_t, beta=ramp(slip_t * us, -0.02, 0.01), beta_t=slip_t,
        V=ramp(V_t * us, 25.0, 2.0), V_t=V_t, servos=servos, servos_t=servo_t))
    rows = read_flight_log(tmp_path / "f.ulg", "px4", Ts=Ts)
    t = rows[:, COL["t"]]
    assert t[0] == pytest.approx(1.234, abs=1e-12)
    assert np.allclose(np.diff(t), Ts, rtol=0, atol=1e-12)
    assert 2.8 - Ts < t[-1] <= 2.8 + 1e-12
    for col, a, b in (("p", 0.5, 0.25), ("q", -0.1, 0.5), ("alpha", 0.05, 0.01), ("beta", -0.02, 0.01), ("V", 25.0, 2.0)):
        assert np.allclose(rows[:, COL[col]], ramp(t, a, b), rtol=0, atol=2e-6), col
    assert np.all(rows[:, COL["r"]] == 0.125)
    m = load_map("px4")
    j = (np.round(t / us).astype(int) - servo_t[0]) // 20_000  # the last servo output at or before t
    for k, s in enumerate(SURFACES):
        expected = np.array([servos[jj][k] for jj in j]) * m.surfaces[s][1].throw
        assert np.array_equal(rows[:, COL[s]], expected), s
    assert not np.array_equal(j, np.round((t / us - servo_t[0]) / 20_000).astype(int))  # held, not nearest
    checked = check_log(rows, FdiSettings(Ts=Ts))
    assert not checked.warnings


def _full_px4(path, drop=None, rates_fields=3):
    t = np.arange(0, 1_000_001, 10_000)
    n = len(t)
    topics = px4_topics(t, rates=np.full((n, 3), 0.1), alpha=np.full(n, 0.05), beta=np.zeros(n),
                        V=np.full(n, 30.0), servos=np.zeros((n, len(SURFACES))))
    write_ulog(path, [tp for tp in topics if tp[0] != drop])
    return path


def _full_ardupilot(path, drop=None, rcou=6, imu_instance=0):
    t = list(range(0, 1_000_001, 10_000))
    msgs = [("IMU", "QBfff", ["TimeUS", "I", "GyrX", "GyrY", "GyrZ"], [(ti, imu_instance, 0.1, 0.0, 0.0) for ti in t]),
            ("AOA", "Qff", ["TimeUS", "AOA", "SSA"], [(ti, 3.0, 0.0) for ti in t]),
            ("ARSP", "QBf", ["TimeUS", "I", "Airspeed"], [(ti, 0, 30.0) for ti in t]),
            ("RCOU", "Q" + "H" * rcou, ["TimeUS"] + [f"C{i + 1}" for i in range(rcou)],
             [(ti, *[1500] * rcou) for ti in t])]
    write_dataflash(path, [m for m in msgs if m[0] != drop])
    return path


@pytest.mark.parametrize("make,mapname,channel", [
    (lambda p: _full_px4(p / "f.ulg", drop="airflow_slip"), "px4", "airflow_slip"),
    (lambda p: _full_px4(p / "f.ulg", drop="actuator_servos"), "px4", "actuator_servos"),
    (lambda p: _full_ardupilot(p / "f.bin", drop="AOA"), "ardupilot", "AOA"),
    (lambda p: _full_ardupilot(p / "f.bin", rcou=4), "ardupilot", "RCOU.C5"),
    (lambda p: _full_ardupilot(p / "f.bin", imu_instance=1), "ardupilot", "IMU"),
])
def test_a_missing_topic_or_field_is_a_typed_error_naming_it(tmp_path, make, mapname, channel):
    path = make(tmp_path)
    with pytest.raises(LogChannelError) as e:
        read_flight_log(path, mapname)
    assert e.value.channel == channel and channel.split(".")[-1] in str(e.value)


def test_a_field_the_map_names_wrongly_is_named(tmp_path):
    d = px4_map_dict()
    d["inputs"]["r"]["field"] = "xyz[3]"
    with pytest.raises(LogChannelError, match=r"vehicle_angular_velocity has no field 'xyz\[3\]'") as e:
        read_flight_log(_full_px4(tmp_path / "f.ulg"), map_from_dict(d))
    assert e.value.channel == "vehicle_angular_velocity.xyz[3]"


def test_files_of_the_wrong_kind_are_typed_errors(tmp_path):
    (tmp_path / "x.ulg").write_text("t,p\n0,0\n")
    (tmp_path / "x.bin").write_bytes(b"\x00" * 64)
    with pytest.raises(LogFormatError, match="not a PX4 ULog file"):
        read_flight_log(tmp_path / "x.ulg", "px4")
    with pytest.raises(LogFormatError, match="not an ArduPilot DataFlash log"):
        read_flight_log(tmp_path / "x.bin", "ardupilot")
    with pytest.raises(LogFormatError, match="is for dataflash logs"):
        read_flight_log(_full_px4(tmp_path / "f.ulg"), "ardupilot")
    with pytest.raises(LogFormatError, match="no common time span"):
        t = np.arange(0, 100_001, 10_000)
        late = t + 1_000_000
        write_ulog(tmp_path / "g.ulg", px4_topics(t, rates=np.zeros((len(t), 3)), alpha=np.zeros(len(t)),
                                                 beta=np.zeros(len(t)), V=np.full(len(t), 30.0), V_t=late,
                                                 servos=np.zeros((len(t), 5))))
        read_flight_log(tmp_path / "g.ulg", "px4")


@pytest.mark.parametrize("fmt", ["ulog", "dataflash"])
def test_corrupt_and_truncated_logs_are_read_or_a_typed_error(tmp_path, fmt, capsys):
    """Bytes overwritten or the file cut anywhere: the readers' parsers (pyulog, pymavlink) raise
    bare exceptions (OSError from a seek, Exception "Unsupported format char") and pymavlink prints
    "bad header" for every byte it skips (on stderr); the log reader reads the file or raises
    LogFormatError, prints nothing, and says a read file's problems in one warning."""
    import warnings

    path = _full_px4(tmp_path / "f.ulg") if fmt == "ulog" else _full_ardupilot(tmp_path / "f.bin")
    mapname = "px4" if fmt == "ulog" else "ardupilot"
    good = path.read_bytes()
    rng = np.random.default_rng(11)
    outcomes = set()
    for case in range(40):
        data = bytearray(good)
        if case % 2:
            data = data[:int(rng.integers(2 + len(DATAFLASH_HEADER), len(data)))]
        else:
            at = rng.integers(2, len(data), size=int(rng.integers(1, 6)))
            for i in at:
                data[i] = int(rng.integers(0, 256))
        bad = tmp_path / f"bad{case}{path.suffix}"
        bad.write_bytes(bytes(data))
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                rows = read_flight_log(bad, mapname)
            outcomes.add("read")
            assert rows.ndim == 2 and rows.shape[1] == len(COL)
            said = [w for w in caught if "the log reader reported" in str(w.message)]
            assert len(said) <= 1
            if said:
                outcomes.add("read, with a warning")
        except LogFormatError:
            outcomes.add("error")
    assert outcomes == {"read", "read, with a warning", "error"}
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_a_time_span_too_long_for_the_period_is_a_typed_error(tmp_path):
    """A stray time stamp (2^62 us) or a tiny Ts would resample to petabytes: refused before allocating."""
    path = _full_px4(tmp_path / "f.ulg")
    with pytest.raises(LogFormatError, match=r"span 1 s: at Ts = 1e-09 s that is 1e\+09 rows, more than 4 GiB"):
        read_flight_log(path, "px4", Ts=1e-9)
    t = np.arange(0, 1_000_001, 10_000)
    n = len(t)
    stray = t.copy()
    stray[-1] = 2**62
    write_ulog(tmp_path / "g.ulg", px4_topics(t, rates=np.full((n, 3), 0.1), rates_t=stray, alpha=np.full(n, 0.05),
                                             beta=np.zeros(n), V=np.full(n, 30.0), servos=np.zeros((n, len(SURFACES))),
                                             alpha_t=stray, beta_t=stray, V_t=stray, servos_t=stray))
    with pytest.raises(LogFormatError, match="more than 4 GiB"):
        read_flight_log(tmp_path / "g.ulg", "px4")


# --- a simulated flight through the logs ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def flight(tmp_path_factory, compiled):
    """A 20 s simulated flight with a da1 lock (5-15 s): its own log.csv, and the same samples written as a
    PX4 ULog (float32 fields, servo outputs normalized by the px4 map's throws) and as an ArduPilot DataFlash
    log (AOA in degrees, RCOU in whole microseconds of PWM)."""
    from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation

    faults = FaultSchedule([Fault("da1", "lock", 5.0, 15.0, value=4 * math.pi / 180)])
    r = Simulation(SimConfig(duration=20.0, faults=faults, fdi=FdiSettings.paper(), seed=2), compiled).run()
    d = tmp_path_factory.mktemp("flight")
    r.write_log(d / "log.csv")
    rows = read_log(d / "log.csv")
    t_us = np.round(rows[:, COL["t"]] * 1e6).astype(int)
    u = rows[:, COL[SURFACES.names[0]]:COL[SURFACES.names[-1]] + 1]
    px4 = load_map("px4")
    throws = np.array([px4.surfaces[s][1].throw for s in SURFACES])
    write_ulog(d / "flight.ulg", px4_topics(t_us, rates=rows[:, COL["p"]:COL["r"] + 1], alpha=rows[:, COL["alpha"]],
                                            beta=rows[:, COL["beta"]], V=rows[:, COL["V"]], servos=u / throws))
    ap = load_map("ardupilot")
    fields = {s: ap.surfaces[s][0].field for s in SURFACES}
    pwm = {f"C{i}": np.full(len(t_us), 1500) for i in range(1, 7)}
    for k, s in enumerate(SURFACES):
        cal = ap.surfaces[s][1]
        pwm[fields[s]] = np.round(cal.trim + u[:, k] / cal.throw * cal.gain_above).astype(int)
    write_dataflash(d / "flight.bin", [
        ("IMU", "QBfff", ["TimeUS", "I", "GyrX", "GyrY", "GyrZ"],
         [(ti, 0, *v) for ti, v in zip(t_us, rows[:, COL["p"]:COL["r"] + 1])]),
        ("AOA", "Qff", ["TimeUS", "AOA", "SSA"],
         [(ti, a / DEG, b / DEG) for ti, a, b in zip(t_us, rows[:, COL["alpha"]], rows[:, COL["beta"]])]),
        ("ARSP", "QBf", ["TimeUS", "I", "Airspeed"], [(ti, 0, v) for ti, v in zip(t_us, rows[:, COL["V"]])]),
        ("RCOU", "QHHHHHH", ["TimeUS"] + [f"C{i}" for i in range(1, 7)],
         [(ti, *[int(pwm[f"C{i}"][k]) for i in range(1, 7)]) for k, ti in enumerate(t_us)]),
    ])
    return d


def events(fdi):
    return [(e.surface, e.kind, e.t) for e in fdi.events]


def test_a_simulated_flight_replays_through_the_logs_as_through_its_own_csv(flight, compiled):
    """Same FDI events from the ULog through the px4 map as from the simulation's log.csv.  The ULog stores
    float32, so the numbers differ by float32 rounding (~1e-7 relative) and the events are compared exactly,
    the filter probabilities to 1e-5.  The DataFlash log quantizes the commands to 1 us of PWM (0.05 deg of
    a 20 deg throw over 400 us): the same surfaces and kinds, declared within 0.1 s."""
    st = FdiSettings.paper()
    csv_rows = read_log(flight / "log.csv")
    ref_fdi, ref = replay(csv_rows, compiled, st)
    assert events(ref_fdi) and events(ref_fdi)[0][:2] == ("da1", "declared")

    ulog_rows = read_flight_log(flight / "flight.ulg", "px4", Ts=st.Ts)
    assert ulog_rows.shape == csv_rows.shape
    assert np.allclose(ulog_rows, csv_rows, rtol=2e-7, atol=1e-9)
    fdi, table = replay(check_log(ulog_rows, st).rows, compiled, st)
    assert events(fdi) == events(ref_fdi)
    assert np.allclose(table[:, 1:1 + len(fdi.names)], ref[:, 1:1 + len(fdi.names)], atol=1e-5)

    bin_rows = read_flight_log(flight / "flight.bin", "ardupilot", Ts=st.Ts)
    half_us = np.array([0.5 * c.throw / c.gain_above for _, c in load_map("ardupilot").surfaces.values()])
    assert np.all(np.abs(bin_rows[:, COL["da1"]:] - csv_rows[:, COL["da1"]:]) <= half_us + 1e-12)
    fdi_b, _ = replay(bin_rows, compiled, st)
    assert [e[:2] for e in events(fdi_b)] == [e[:2] for e in events(ref_fdi)]
    assert all(abs(a[2] - b[2]) <= 0.1 for a, b in zip(events(fdi_b), events(ref_fdi)))


# --- the command line -------------------------------------------------------------------------------------------

def emmae(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "emmae.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def snapshot(root: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_replay_and_convert_run_on_the_command_line(flight, tmp_path):
    """``emmae replay X.ulg --map px4`` and ``emmae log convert`` then ``emmae replay log.csv`` give the same
    fdi.csv byte for byte; the ArduPilot log replays too; nothing outside the outputs changes."""
    work = tmp_path / "w"
    work.mkdir()
    for name in ("flight.ulg", "flight.bin"):
        (work / name).write_bytes((flight / name).read_bytes())
    before = snapshot(work)
    proc = emmae("replay", "flight.ulg", "--map", "px4", "--out", "direct", cwd=work)
    assert proc.returncode == 0, proc.stderr
    proc = emmae("log", "convert", "flight.ulg", "--map", "px4", "--out", "converted.csv", cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert main(["replay", str(work / "converted.csv"), "--out", str(work / "via-csv")]) == 0
    assert main(["replay", str(work / "flight.bin"), "--map", "ardupilot", "--out", str(work / "bin")]) == 0
    assert (work / "direct" / "fdi.csv").read_bytes() == (work / "via-csv" / "fdi.csv").read_bytes()
    ev = [json.loads((work / d / "events.json").read_text()) for d in ("direct", "via-csv", "bin")]
    assert ev[0]["events"] and ev[0]["events"] == ev[1]["events"]
    assert [e["surface"] for e in ev[2]["events"]] == [e["surface"] for e in ev[0]["events"]]
    assert np.array_equal(read_log(work / "converted.csv"), read_flight_log(work / "flight.ulg", "px4"))
    after = snapshot(work)
    assert {p: b for p, b in after.items() if p in before} == before
    new = {p.relative_to(work).parts[0] for p in after if p not in before}
    assert new == {"direct", "converted.csv", "via-csv", "bin"}


@pytest.mark.parametrize("args,match", [
    (["replay", "flight.ulg", "--out", "o"], "needs --map"),
    (["replay", "flight.ulg", "--map", "none.toml", "--out", "o"], "no such log map file"),
    (["replay", "flight.ulg", "--map", "ardupilot", "--out", "o"], "is for dataflash logs"),
    (["replay", "flight.ulg", "--map", "bad.toml", "--out", "o"], "bad.toml: surfaces.flap: unknown key"),
    (["replay", "flight.ulg", "--map", "px4", "--time-unit", "ms", "--out", "o"], "--time-unit ms"),
    (["replay", "noslip.ulg", "--map", "px4", "--out", "o"], "no topic airflow_slip"),
    (["replay", "text.ulg", "--map", "px4", "--out", "o"], "not a PX4 ULog file"),
    (["replay", "flight.bin", "--map", "ardupilot", "--out", "o", "--Ts", "0"], "must be positive"),
    (["log", "convert", "flight.ulg", "--map", "px4", "--out", "flight.ulg"], "would write over the input"),
    (["log", "convert", "flight.ulg", "--map", "px4", "--out", "sub"], "is a directory"),
    (["log", "convert", "flight.ulg", "--map", "px4", "--out", "nodir/log.csv"], "no directory"),
    (["log", "convert", "flight.bin", "--map", "px4", "--out", "log.csv"], "is for ulog logs"),
    (["log", "convert", "missing.ulg", "--map", "px4", "--out", "log.csv"], "no such log file"),
    (["log", "convert", "flight.bin", "--map", "ardupilot"], "--out"),
])
def test_log_errors_are_one_line_and_exit_code_2(flight, tmp_path, monkeypatch, capsys, args, match):
    for name in ("flight.ulg", "flight.bin"):
        (tmp_path / name).write_bytes((flight / name).read_bytes())
    _full_px4(tmp_path / "noslip.ulg", drop="airflow_slip")
    (tmp_path / "text.ulg").write_text("t,p,q\n")
    (tmp_path / "sub").mkdir()
    d = px4_map_dict()
    _unknown_surface(d)
    write_map(tmp_path / "bad.toml", d)
    before = snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    usage = False
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors: the usage, then one line
        code, usage = exc.code, True
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and "Traceback" not in err and match in lines[-1], err
    assert usage == lines[0].startswith("usage:") and (usage or len(lines) == 1), err
    assert snapshot(tmp_path) == before


def test_a_log_error_in_a_subprocess_has_no_traceback(tmp_path):
    path = _full_ardupilot(tmp_path / "f.bin", drop="ARSP")
    before = snapshot(tmp_path)
    proc = emmae("log", "convert", path, "--map", "ardupilot", "--out", tmp_path / "log.csv")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"emmae: {path}: no message ARSP in the log"]
    assert snapshot(tmp_path) == before


# --- the vane-less measurement set through the logs -------------------------------------------------------------

def test_a_vaneless_flight_replays_through_the_px4_and_ardupilot_maps(tmp_path):
    """The built-in maps name the accelerometers too: a simulated vane-less flight written as a PX4 ULog
    (sensor_combined.accelerometer_m_s2, no airflow topics at all) and as an ArduPilot log (IMU AccY, AccZ)
    replays to the events of its own CSV; the paper set still needs the vanes."""
    from emmae.codegen import FunctionSet
    from emmae.models import VANELESS_MEASUREMENT
    from emmae.sim import Fault, FaultSchedule, SimConfig, Simulation

    fs = FunctionSet(measurement="vaneless")
    st = FdiSettings.vaneless()
    st.supervisor.enabled = True
    faults = FaultSchedule([Fault("de1", "lock", 4.0, 15.0, value=-4 * math.pi / 180)])
    r = Simulation(SimConfig(duration=12.0, faults=faults, fdi=st, seed=3), fs).run()
    r.write_log(tmp_path / "log.csv")
    row = fs.registry.row
    rows = read_log(tmp_path / "log.csv", row)
    col = {c: i for i, c in enumerate(row.columns)}
    t_us = np.round(rows[:, 0] * 1e6).astype(int)
    u = rows[:, row.u]
    throws = np.array([load_map("px4").surfaces[s][1].throw for s in SURFACES])
    topics = px4_topics(t_us, rates=rows[:, col["p"]:col["r"] + 1], V=rows[:, col["V"]], servos=u / throws)
    topics.append(("sensor_combined", 0, [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"),
                                          ("float[3]", "accelerometer_m_s2")],
                   [(int(t), 0.0, 0.0, 0.0, 0.0, float(ay), float(az))
                    for t, ay, az in zip(t_us, rows[:, col["ay"]], rows[:, col["az"]])]))
    write_ulog(tmp_path / "f.ulg", topics)
    ulog_rows = read_flight_log(tmp_path / "f.ulg", "px4", Ts=st.Ts, measurement=VANELESS_MEASUREMENT)
    assert np.allclose(ulog_rows, rows, rtol=2e-7, atol=1e-6)
    ref_fdi, _ = replay(rows, fs, st)
    fdi, _ = replay(check_log(ulog_rows, st, row=row).rows, fs, st)
    assert events(ref_fdi) and events(ref_fdi)[0][:2] == ("de1", "declared")
    # float32 a_z (-9.8 m/s^2 to 6e-7) may move a declaration by a sample
    assert [e[:2] for e in events(fdi)] == [e[:2] for e in events(ref_fdi)]
    assert all(abs(a[2] - b[2]) <= 0.02 for a, b in zip(events(fdi), events(ref_fdi)))
    with pytest.raises(LogChannelError, match="airflow_aoa"):  # the vanes' topics, which this log has not
        read_flight_log(tmp_path / "f.ulg", "px4", Ts=st.Ts)
    with pytest.raises(LogMapError, match="is for surfaces da1, da2, de1, de2, dr and measurement p q r alpha beta"):
        read_flight_log(tmp_path / "f.ulg", load_map("px4"), Ts=st.Ts, measurement=VANELESS_MEASUREMENT)
    ap = load_map("ardupilot", measurement=VANELESS_MEASUREMENT)
    assert ap.inputs["az"][0].name == "IMU.AccZ" and ap.inputs["az"][1] == 1.0 and "alpha" not in ap.inputs
    d = tomllib.loads(resources.files("emmae.fdi").joinpath("maps", "ardupilot.toml").read_text())
    d["inputs"]["az"]["unit"] = "g"
    assert map_from_dict(d, measurement=VANELESS_MEASUREMENT).inputs["az"][1] == pytest.approx(9.80665)
    del d["inputs"]["ay"]
    with pytest.raises(LogMapError, match=r"inputs\.ay"):
        map_from_dict(d, measurement=VANELESS_MEASUREMENT)
