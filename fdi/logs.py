"""Flight logs of PX4 (ULog) and ArduPilot (DataFlash) as replay rows.

A *log map* (TOML) says where every FDI input is in a log and how to bring
it to emmae's units: for each measurement and airspeed input (``p q r alpha
beta V``) a topic (ULog) or message (DataFlash), a field and its unit; for
each surface of the aircraft (default: the paper aircraft's :data:`~emmae.models.SURFACES`) the servo output's topic or
message and field and its calibration (trim, the raw span on either side of
trim that gives the full throw, the throw, the sign); and the time field and
its unit, shared by every topic.  :func:`read_flight_log` reads the log
through ``pyulog`` or ``pymavlink`` and resamples every input onto one time
base at the FDI's rate: rows in the log-row order of :mod:`emmae.codegen.tables`
(SI, rad) for :func:`~emmae.fdi.replay.check_log` and
:func:`~emmae.fdi.replay.replay`.

The built-in maps are :data:`BUILTIN_MAPS` (``px4``, ``ardupilot``); each
file says which outputs and channels it assumes.
"""
from __future__ import annotations

import contextlib
import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from emmae.codegen.tables import row_layout
from emmae.models import AIRDATA, MEASUREMENT, MEASUREMENT_SETS, SURFACES, Layout
from emmae.models.tomlfiles import read_toml
from emmae.models.units import DEG

from .errors import LogChannelError, LogFormatError, LogMapError
from .replay import TIME_UNITS

BUILTIN_MAPS = ("px4", "ardupilot")
#: Log formats: the key naming a channel's source and the file suffix.
FORMATS = {"ulog": ("topic", ".ulg"), "dataflash": ("message", ".bin")}
#: Every input a map may name: those of every measurement set (a map may serve several; a
#: replay reads the ones of its set).
ALL_INPUTS = tuple(dict.fromkeys(n for m in MEASUREMENT_SETS.values() for n in (m + AIRDATA).names))
#: Units a map may give, per SI unit of an input: factor to the SI unit.
INPUT_UNITS = {
    "rad/s": {"rad/s": 1.0, "deg/s": DEG},
    "rad": {"rad": 1.0, "deg": DEG},
    "m/s": {"m/s": 1.0, "km/h": 1 / 3.6, "kn": 1852 / 3600},
    "m/s^2": {"m/s^2": 1.0, "g": 9.80665},
}
_CHANNEL_KEYS = ("field", "instance")
_INPUT_KEYS = _CHANNEL_KEYS + ("unit",)
_SURFACE_KEYS = _CHANNEL_KEYS + ("trim", "gain_above", "gain_below", "throw_deg", "sign")


@dataclass(frozen=True)
class Channel:
    """Where one signal is in a log.

    source : topic (ULog) or message (DataFlash) name;
    field : field name (ULog arrays as pyulog names them, ``xyz[0]``);
    instance : ULog multi-instance id, or the value of a DataFlash message's instance column.
    """

    source: str
    field: str
    instance: int = 0

    @property
    def name(self) -> str:
        return f"{self.source}.{self.field}"


@dataclass(frozen=True)
class ServoCalibration:
    """A servo output to a deflection.

    trim : raw value at zero deflection (PWM [us] or normalized);
    gain_above, gain_below : raw span from trim to the full throw above and below trim;
    throw : deflection at ``trim + gain_above`` [rad], minus it at ``trim - gain_below``;
    sign : +1 when raw values above trim are positive deflections (emmae's convention), -1 when reversed.
    """

    trim: float
    gain_above: float
    gain_below: float
    throw: float
    sign: int

    def to_rad(self, raw) -> np.ndarray:
        """Deflection [rad] of raw servo values (piecewise linear through trim)."""
        d = np.asarray(raw, dtype=float) - self.trim
        with np.errstate(invalid="ignore"):
            scaled = np.where(d >= 0, d / self.gain_above, d / self.gain_below)
        return self.sign * self.throw * scaled


@dataclass(frozen=True)
class LogMap:
    """A validated log map.

    Attributes
    ----------
    name, description : str
    format : str
        ``"ulog"`` or ``"dataflash"``.
    time_field : str
        Time stamp field of every topic or message.
    time_unit : str
        Its unit, a key of :data:`~emmae.fdi.replay.TIME_UNITS`.
    inputs : dict
        Input name of the measurement set and ``V`` -> (:class:`Channel`, factor to SI).
    surfaces : dict
        Surface name of the aircraft -> (:class:`Channel`, :class:`ServoCalibration`).
    source : str
        File name the map came from.
    measurement : Layout
        The measurement set the inputs make (:data:`emmae.models.MEASUREMENT_SETS`).
    """

    name: str
    description: str
    format: str
    time_field: str
    time_unit: str
    inputs: Mapping[str, tuple[Channel, float]]
    surfaces: Mapping[str, tuple[Channel, ServoCalibration]]
    source: str = "<dict>"
    measurement: Layout = MEASUREMENT

    @property
    def channels(self) -> list[Channel]:
        """Every channel the map reads, inputs first."""
        return [c for c, _ in self.inputs.values()] + [c for c, _ in self.surfaces.values()]


def _table(data: Mapping, key: str, dotted: str, source: str) -> Mapping:
    if key not in data:
        raise LogMapError(dotted, "missing", source)
    if not isinstance(data[key], dict):
        raise LogMapError(dotted, "expected a table", source)
    return data[key]


def _string(data: Mapping, key: str, dotted: str, source: str, choices=None) -> str:
    if key not in data:
        raise LogMapError(dotted, "missing", source)
    v = data[key]
    if not isinstance(v, str) or not v:
        raise LogMapError(dotted, f"expected a non-empty string, got {v!r}", source)
    if choices is not None and v not in choices:
        raise LogMapError(dotted, f"must be one of {', '.join(choices)}, got {v!r}", source)
    return v


def _number(data: Mapping, key: str, dotted: str, source: str, positive: bool = False) -> float:
    if key not in data:
        raise LogMapError(dotted, "missing", source)
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise LogMapError(dotted, f"expected a finite number, got {v!r}", source)
    if positive and not v > 0:
        raise LogMapError(dotted, f"must be positive, got {v!r}", source)
    return float(v)


def _no_unknown(table: Mapping, allowed, prefix: str, source: str, hint: str = "") -> None:
    for k in table:
        if k not in allowed:
            raise LogMapError(f"{prefix}{k}", f"unknown key{hint}", source)


def _channel(table: Mapping, fmt: str, allowed, prefix: str, source: str) -> Channel:
    src_key = FORMATS[fmt][0]
    for k in table:
        if k != src_key and k in {key for key, _ in FORMATS.values()}:
            raise LogMapError(prefix + k, f"a {fmt} map names a channel's {src_key}, not its {k}", source)
    _no_unknown(table, (src_key,) + allowed, prefix, source)
    instance = table.get("instance", 0)
    if isinstance(instance, bool) or not isinstance(instance, int) or instance < 0:
        raise LogMapError(f"{prefix}instance", f"expected a whole number >= 0, got {instance!r}", source)
    return Channel(_string(table, src_key, prefix + src_key, source), _string(table, "field", prefix + "field", source),
                   instance)


def map_from_dict(data: Mapping, source: str = "<dict>", surfaces: Layout = SURFACES,
                  measurement: Layout = MEASUREMENT) -> LogMap:
    """Validate a parsed log map and build a :class:`LogMap`.

    ``surfaces`` are the aircraft's (``Aircraft.surface_layout``; default the
    paper aircraft's): the map names each of them, and no other.  ``measurement``
    is the FDI's set: the map names its inputs and the airspeed (it may name
    those of other sets too, which this one does not read).

    Raises
    ------
    LogMapError
        Naming the first missing, unknown or ill-typed key (a surface that is
        not one of ``surfaces``, a unit that does not fit).
    """
    _no_unknown(data, ("name", "description", "format", "time", "inputs", "surfaces"), "", source)
    name = _string(data, "name", "name", source)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise LogMapError("description", "expected a string", source)
    fmt = _string(data, "format", "format", source, FORMATS)

    time = _table(data, "time", "time", source)
    _no_unknown(time, ("field", "unit"), "time.", source)
    time_field = _string(time, "field", "time.field", source)
    time_unit = _string(time, "unit", "time.unit", source, TIME_UNITS)

    table = _table(data, "inputs", "inputs", source)
    _no_unknown(table, ALL_INPUTS, "inputs.", source, f" (inputs: {', '.join(ALL_INPUTS)})")
    wanted = measurement + AIRDATA
    inputs = {}
    for n in wanted:
        prefix = f"inputs.{n}."
        t = _table(table, n, prefix[:-1], source)
        channel = _channel(t, fmt, _INPUT_KEYS, prefix, source)
        units = INPUT_UNITS[wanted.unit(n)]
        inputs[n] = (channel, units[_string(t, "unit", prefix + "unit", source, units)])

    table = _table(data, "surfaces", "surfaces", source)
    _no_unknown(table, surfaces.names, "surfaces.", source,
                f": not a surface of the aircraft model (surfaces: {', '.join(surfaces.names)})")
    layout, surfaces = surfaces, {}
    for s in layout:
        prefix = f"surfaces.{s}."
        t = _table(table, s, prefix[:-1], source)
        channel = _channel(t, fmt, _SURFACE_KEYS, prefix, source)
        if "sign" not in t:
            raise LogMapError(prefix + "sign", "missing", source)
        sign = t["sign"]
        if isinstance(sign, bool) or sign not in (1, -1):
            raise LogMapError(prefix + "sign", f"must be 1 or -1, got {sign!r}", source)
        cal = ServoCalibration(
            trim=_number(t, "trim", prefix + "trim", source),
            gain_above=_number(t, "gain_above", prefix + "gain_above", source, positive=True),
            gain_below=_number(t, "gain_below", prefix + "gain_below", source, positive=True),
            throw=_number(t, "throw_deg", prefix + "throw_deg", source, positive=True) * DEG,
            sign=int(sign),
        )
        surfaces[s] = (channel, cal)
    return LogMap(name, description, fmt, time_field, time_unit, inputs, surfaces, source, measurement)


def load_map(spec, surfaces: Layout = SURFACES, measurement: Layout = MEASUREMENT) -> LogMap:
    """A log map by built-in name (:data:`BUILTIN_MAPS`) or from a TOML file.

    Raises
    ------
    LogMapError
        The file is missing, is not valid TOML, or fails validation.
    """
    data, source, _ = read_toml(spec, "emmae.fdi", "maps", BUILTIN_MAPS, LogMapError, "log map")
    return map_from_dict(data, source, surfaces, measurement)


#: (source, instance) -> (time stamps in the log's unit, {field: values}).
Series = Mapping[tuple[str, int], tuple[np.ndarray, Mapping[str, np.ndarray]]]


def _needed(logmap: LogMap) -> dict[tuple[str, int], list[str]]:
    """Fields to read per (source, instance), the time field first."""
    out: dict[tuple[str, int], list[str]] = {}
    for c in logmap.channels:
        fields = out.setdefault((c.source, c.instance), [logmap.time_field])
        if c.field not in fields:
            fields.append(c.field)
    return out


def _missing_field(path: Path, what: str, source: str, instance: int, field: str, have) -> LogChannelError:
    inst = f" (instance {instance})" if instance else ""
    return LogChannelError(f"{source}.{field}", f"{path}: {what} {source}{inst} has no field {field!r} "
                                                f"(fields: {', '.join(have)})")


def read_ulog(path, logmap: LogMap) -> Series:
    """The map's topics from a PX4 ULog file (through ``pyulog``).

    Raises
    ------
    LogFormatError
        The file is not a ULog file.
    LogChannelError
        A topic (with its instance) or a field is not in the log, naming it.
    """
    from pyulog import ULog
    from pyulog.core import ULogException

    path = Path(path)
    needed = _needed(logmap)
    with open(path, "rb") as fh:
        if fh.read(len(ULog.HEADER_BYTES)) != ULog.HEADER_BYTES:
            raise LogFormatError(f"{path}: not a PX4 ULog file (no ULog header)")
    try:
        with _parser_chatter(path) as said:
            ulog = ULog(str(path), message_name_filter_list=sorted({s for s, _ in needed}))
    except ULogException as exc:
        raise LogFormatError(f"{path}: not a readable ULog file: {exc}") from None
    except Exception as exc:  # pyulog's parser on a corrupt file: OSError from a seek, struct or index errors
        raise LogFormatError(f"{path}: not a readable ULog file ({type(exc).__name__}: {exc}{said.text})") from None
    data = {(d.name, d.multi_id): d.data for d in ulog.data_list}
    out = {}
    for (topic, instance), fields in needed.items():
        if (topic, instance) not in data:
            inst = f" instance {instance}" if instance else ""
            raise LogChannelError(topic, f"{path}: no topic {topic}{inst} in the log")
        d = data[(topic, instance)]
        for f in fields:
            if f not in d:
                raise _missing_field(path, "topic", topic, instance, f, d)
        out[(topic, instance)] = (np.asarray(d[logmap.time_field], dtype=float),
                                  {f: np.asarray(d[f], dtype=float) for f in fields[1:]})
    return out


DATAFLASH_HEADER = bytes((0xA3, 0x95))


class _Said:
    text = ""


@contextlib.contextmanager
def _parser_chatter(path):
    """What a log parser prints (pyulog's "file is most likely corrupt" on stdout, DFReader's "bad
    header" for every byte it skips on stderr) kept off the terminal: on success one warning with
    its first line, on failure in ``said.text`` for the error message."""
    buf, said = io.StringIO(), _Said()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            yield said
    except BaseException:
        lines = buf.getvalue().strip().splitlines()
        said.text = f"; the reader said {lines[0]!r}" if lines else ""
        raise
    lines = buf.getvalue().strip().splitlines()
    if lines:
        warnings.warn(f"{path}: the log reader reported {len(lines)} problem(s), the first: {lines[0]} "
                      "(the file may be corrupt)", RuntimeWarning, stacklevel=3)


def read_dataflash(path, logmap: LogMap) -> Series:
    """The map's messages from an ArduPilot DataFlash (``.bin``) file (through ``pymavlink``'s DFReader).

    A message with an instance column (ArduPilot's ``I``, or the one the
    log's FMTU marks) is filtered on the channel's ``instance``; a message
    without one has instance 0 only.

    Raises
    ------
    LogFormatError
        The file is not a DataFlash log, or not a readable one.
    LogChannelError
        A message (with its instance) or a field is not in the log, naming it.
    """
    from pymavlink.DFReader import DFReader_binary

    path = Path(path)
    with open(path, "rb") as fh:
        if fh.read(2) != DATAFLASH_HEADER:
            raise LogFormatError(f"{path}: not an ArduPilot DataFlash log (no message header)")
    needed = _needed(logmap)
    try:
        with _parser_chatter(path) as said:
            return _dataflash_series(path, logmap, needed, DFReader_binary)
    except LogFormatError:
        raise
    except Exception as exc:  # pymavlink on a corrupt file raises bare exceptions
        raise LogFormatError(f"{path}: not a readable DataFlash log ({type(exc).__name__}: {exc}{said.text})") from None


def _dataflash_series(path: Path, logmap: LogMap, needed, DFReader_binary) -> Series:
    reader = DFReader_binary(str(path), zero_time_base=True)
    try:
        formats = {f.name: f for f in reader.formats.values()}
        names = sorted({s for s, _ in needed})
        for s in names:
            if s not in formats:
                raise LogChannelError(s, f"{path}: no message {s} in the log")
        inst_col = {s: formats[s].instance_field or ("I" if "I" in formats[s].columns else None) for s in names}
        for (s, instance), fields in needed.items():
            for f in fields:
                if f not in formats[s].columns:
                    raise _missing_field(path, "message", s, instance, f, formats[s].columns)
            if instance and inst_col[s] is None:
                raise LogChannelError(s, f"{path}: message {s} has no instance column, so no instance {instance}")
        rows: dict[tuple[str, int], list] = {k: [] for k in needed}
        by_source: dict[str, list] = {}
        for (s, instance), fields in needed.items():
            by_source.setdefault(s, []).append((instance, fields, rows[(s, instance)]))
        while (m := reader.recv_match(type=names)) is not None:
            s = m.get_type()
            col = inst_col[s]
            inst = int(getattr(m, col)) if col is not None else 0
            for instance, fields, acc in by_source[s]:
                if inst == instance:
                    acc.append([float(getattr(m, f)) for f in fields])
    finally:
        reader.close()
    out = {}
    for (s, instance), fields in needed.items():
        a = np.array(rows[(s, instance)], dtype=float).reshape(-1, len(fields))
        if not len(a):
            inst = f" instance {instance}" if instance else ""
            raise LogChannelError(s, f"{path}: no {s}{inst} messages in the log")
        out[(s, instance)] = (a[:, 0], {f: a[:, i] for i, f in enumerate(fields[1:], start=1)})
    return out


#: Largest table :func:`resample` makes [bytes] (a stray time stamp must not exhaust memory).
MAX_RESAMPLED_BYTES = 4 * 2**30


def resample(series: Series, logmap: LogMap, Ts: float) -> np.ndarray:
    """Every input on one time base at ``Ts`` [s]: log rows of the map's surfaces and measurement set (SI, rad).

    The time base starts where every channel has data, at the latest first
    time stamp, and ends at the earliest last one; time is converted to
    seconds.  Measurements (rates, angles, airspeed) are interpolated
    linearly between their two neighbouring samples: offline there is no
    causality to keep, and nearest-previous would add a delay of up to one
    sample period of the topic (up to 50 ms for a 20 Hz airspeed), which the
    filters would read as a model mismatch; a NaN sample (PX4's invalid
    airspeed) makes the rows next to it NaN, skipped and counted by the
    replay.  Commands are held (zero-order hold): row k carries the last
    servo output issued at or before its time, converted by the surface's
    calibration -- the command in force, as the FDI sees it online.

    Parameters
    ----------
    series : mapping
        What :func:`read_ulog` or :func:`read_dataflash` returned.
    logmap : LogMap
    Ts : float
        The FDI's sampling period [s].

    Raises
    ------
    LogFormatError
        The channels have no common time span, or it makes a table of more than
        :data:`MAX_RESAMPLED_BYTES` at ``Ts``.
    """
    scale = TIME_UNITS[logmap.time_unit]
    sorted_series = {}
    for key, (t, fields) in series.items():
        order = np.argsort(t, kind="stable")
        sorted_series[key] = (t[order], {f: v[order] for f, v in fields.items()})
    t0 = max(t[0] for t, _ in sorted_series.values())
    t1 = min(t[-1] for t, _ in sorted_series.values())
    if not t1 >= t0:
        raise LogFormatError(f"the map's topics have no common time span (the latest start, {t0 * scale:g} s, "
                             f"is after the earliest end, {t1 * scale:g} s)")
    step = Ts / scale  # whole for Ts in ms and time stamps in us: the grid lands on the log's own stamps
    columns = row_layout(Layout("u", tuple(logmap.surfaces), ("rad",) * len(logmap.surfaces)),
                         logmap.measurement).columns
    rows_f = (t1 - t0) / step + 1
    if not (math.isfinite(rows_f) and rows_f * len(columns) * 8 <= MAX_RESAMPLED_BYTES):
        raise LogFormatError(f"the map's topics span {(t1 - t0) * scale:.6g} s: at Ts = {Ts:g} s that is {rows_f:.3g} "
                             f"rows, more than {MAX_RESAMPLED_BYTES / 2**30:.0f} GiB (a wrong time_unit, Ts or "
                             f"time stamp?)")
    n = int(math.floor((t1 - t0) / step + 1e-9)) + 1
    grid = t0 + np.arange(n) * step
    rows = np.empty((n, len(columns)))
    rows[:, columns.index("t")] = grid * scale
    for name, (c, factor) in logmap.inputs.items():
        t, fields = sorted_series[(c.source, c.instance)]
        rows[:, columns.index(name)] = np.interp(grid, t, fields[c.field]) * factor
    for name, (c, cal) in logmap.surfaces.items():
        t, fields = sorted_series[(c.source, c.instance)]
        k = np.searchsorted(t, grid, side="right") - 1
        rows[:, columns.index(name)] = cal.to_rad(fields[c.field][k])
    return rows


def read_flight_log(path, logmap, Ts: float = 0.01, surfaces: Layout = SURFACES,
                    measurement: Layout = MEASUREMENT) -> np.ndarray:
    """A PX4 or ArduPilot log as replay rows (the log row of ``surfaces`` and ``measurement``, SI, rad, t [s]).

    Parameters
    ----------
    path : str or Path
        ``.ulg`` (PX4 ULog) or ``.bin`` (ArduPilot DataFlash); the map's
        format decides the reader, and a suffix of the other format is an error.
    logmap : LogMap or str or Path
        A map, a built-in name (:data:`BUILTIN_MAPS`) or a map file.
    Ts : float
        The FDI's sampling period [s], the step of the time base.
    surfaces, measurement : Layout
        The aircraft's surfaces and the FDI's measurement set, for a map given by name or file.

    Raises
    ------
    LogMapError, LogFormatError, LogChannelError
    """
    if not isinstance(logmap, LogMap):
        logmap = load_map(logmap, surfaces, measurement)
    elif tuple(logmap.surfaces) != surfaces.names or logmap.measurement != measurement:
        raise LogMapError("<map>", f"the map {logmap.source} is for surfaces {', '.join(logmap.surfaces)} and "
                          f"measurement {' '.join(logmap.measurement.names)}, not {', '.join(surfaces.names)} and "
                          f"{' '.join(measurement.names)}", logmap.source)
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    wrong = [f for f, (_, suffix) in FORMATS.items() if f != logmap.format and path.suffix.lower() == suffix]
    if wrong:
        raise LogFormatError(f"{path}: a {wrong[0]} log, but the map {logmap.source} is for {logmap.format} logs")
    reader = read_ulog if logmap.format == "ulog" else read_dataflash
    return resample(reader(path, logmap), logmap, Ts)
