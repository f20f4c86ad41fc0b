"""Offline replay of a recorded flight through the FDI (``emmae replay LOG.csv --out DIR``).

Log format: CSV with a header row naming at least the columns
``t, p, q, r, alpha, beta, V`` (the vane-less measurement set: ``ay, az`` in
place of ``alpha, beta``) and the aircraft's surfaces (the paper aircraft's
``da1, da2, de1, de2, dr``; any order, extra columns ignored; an optional
second row of units in brackets is skipped).
Units: SI and radians -- t [s], p q r [rad/s] body rates, alpha beta [rad]
(ay az [m/s^2] body specific forces), V [m/s] true airspeed, and the
*commanded* surface deflections [rad] issued at time t.  Sign conventions are emmae's (README, "Conventions"): body axes x
forward, y right, z down; alpha = atan2(w, u), beta = asin(v / V); a positive
deflection produces the moment of the sign of its effectiveness coefficient
(default aircraft: +da1 rolls right, +da2 rolls left, +de pitches nose up,
+dr yaws nose left).  Row k's measurements are processed with row k-1's
commands, exactly as online.  Rows with a missing or non-finite value, an
airspeed below the FDI's ``V_min`` or above its ``V_max`` or a time stamp that does not increase are
skipped and counted.

:func:`replay_log` streams: it reads, checks, replays and writes a log in
blocks of :data:`BLOCK_ROWS` rows (:func:`read_log_blocks`, :class:`LogChecker`,
``CompiledFdi.run_table``), so a long log needs the memory of one block; its
outputs are byte for byte those of :func:`read_log`, :func:`check_log`,
:func:`replay` and :func:`write_outputs` run on the whole log.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emmae.codegen import FunctionSet
from emmae.codegen.tables import (LOG_COLUMNS, LOG_ROW, PAPER_ROW, ROW_T, ROW_U, ROW_V, ROW_Y,  # noqa: F401
                                  STATE_NAMES, RowLayout, fdi_columns, row_layout)

from .errors import FdiError, LogFormatError, TimeOrderError
from .settings import FdiSettings
from .system import EmmaeFdi

#: Rows read, checked, replayed and written at a time by :func:`replay_log`.
BLOCK_ROWS = 16384
_FORMAT_ROWS = 8192  # rows formatted at a time (the text buffer's size)


def read_log(path, row: RowLayout = PAPER_ROW) -> np.ndarray:
    """Rows of ``row``'s columns (default :data:`LOG_COLUMNS`; NaN where a cell is empty or not a number)."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    try:
        return _read_rows(path, row.columns)
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a UTF-8 text (CSV) file") from None


def _missing(path: Path, header, columns) -> LogFormatError:
    missing = [c for c in columns if c not in header]
    return LogFormatError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header)})")


def _read_rows(path: Path, columns) -> np.ndarray:
    with open(path, newline="", encoding="utf-8-sig") as fh:  # a BOM is no part of "t"
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise LogFormatError(f"{path}: empty log") from None
        if any(c not in header for c in columns):
            raise _missing(path, header, columns)
        idx = [header.index(c) for c in columns]
        rows = []
        for line in reader:
            if not line or (len(line) == 1 and not line[0].strip()) or line[0].strip().startswith("["):
                continue  # a blank line (spaces only too), or units
            vals = []
            for i in idx:
                try:
                    vals.append(float(line[i]))
                except (ValueError, IndexError):
                    vals.append(math.nan)
            rows.append(vals)
    if not rows:
        raise LogFormatError(f"{path}: no data rows")
    return np.array(rows)


def _header(path: Path, columns) -> list[str]:
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:  # a BOM is no part of "t"
            header = [h.strip() for h in next(csv.reader(fh))]
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a UTF-8 text (CSV) file") from None
    except StopIteration:
        raise LogFormatError(f"{path}: empty log") from None
    if any(c not in header for c in columns):
        raise _missing(path, header, columns)
    return header


def _cell(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _column(values) -> np.ndarray:
    """A parsed column as floats: numbers as parsed, any other cell through ``float`` (NaN if it fails)."""
    if values.dtype.kind in "fiu":
        return values.to_numpy(dtype=float, na_value=math.nan)
    return np.array([_cell(v) for v in values.to_numpy(dtype=object)], dtype=float)


class _AfterFirstLine(io.RawIOBase):
    """A binary file with ``line`` put after its first line (the tokenizer takes its width from it)."""

    def __init__(self, fh, line: bytes):
        self._fh, self._head = fh, fh.readline() + line

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        if self._head:
            n = min(len(b), len(self._head))
            b[:n], self._head = self._head[:n], self._head[n:]
            return n
        return self._fh.readinto(b)


def read_log_blocks(path, block_rows: int = BLOCK_ROWS, row: RowLayout = PAPER_ROW):
    """The rows of :func:`read_log` in blocks of up to ``block_rows`` rows (an iterator of arrays).

    The header is checked at once (:class:`LogFormatError` as in :func:`read_log`);
    the data are parsed by pandas' C parser one block at a time, a column
    with a cell that is not a number falling back to ``float`` cell by cell,
    so the values are those of :func:`read_log` (short rows end in NaN, cells
    beyond the header are ignored).  A log with no data row raises
    :class:`LogFormatError` once iterated.
    """
    import pandas as pd

    path = Path(path)
    header = _header(path, row.columns)
    idx = [header.index(c) for c in row.columns]
    use = sorted(set(idx) | {0})

    def chunks():
        with open(path, "rb") as raw:
            fh = io.BufferedReader(_AfterFirstLine(raw, b"," * (len(header) - 1) + b"\n"), 1 << 20)
            reader = pd.read_csv(fh, header=None, skiprows=1, names=range(len(header)), usecols=use,
                                 index_col=False, chunksize=block_rows, encoding="utf-8", engine="c")
            while True:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", pd.errors.ParserWarning)  # rows longer than the header
                    chunk = next(reader, None)
                if chunk is None:
                    return
                yield chunk

    def blocks():
        first, n = True, 0
        try:
            for chunk in chunks():
                if first:
                    chunk, first = chunk.iloc[1:], False  # the line of empty cells put after the header
                c0 = chunk[0]
                if c0.dtype.kind not in "fiu":  # the units row, or any row whose first cell is "[...]"
                    chunk = chunk[~c0.astype(str).str.strip().str.startswith("[").to_numpy(dtype=bool)]
                if len(chunk):
                    n += len(chunk)
                    yield np.column_stack([_column(chunk[i]) for i in idx])
        except UnicodeDecodeError:
            raise LogFormatError(f"{path}: not a UTF-8 text (CSV) file") from None
        except (pd.errors.ParserError, ValueError) as exc:
            raise LogFormatError(f"{path}: malformed CSV ({str(exc).splitlines()[0]})") from None
        if not n:
            raise LogFormatError(f"{path}: no data rows")

    return blocks()


def blocks_of(rows: np.ndarray, block_rows: int = BLOCK_ROWS):
    """A whole rows array (log-row order) as the blocks :func:`replay_log` takes."""
    rows = np.asarray(rows, dtype=float)
    for k in range(0, len(rows), block_rows):
        yield rows[k:k + block_rows]


def fdi_row(t: float, fdi: EmmaeFdi) -> list[float]:
    return ([t] + list(fdi.p) + list(fdi.filtered) + [float(d) for d in fdi.declared]
            + [fdi.estimate(i) for i in range(len(fdi.surfaces))] + list(fdi.xhat))


def replay(rows: np.ndarray, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae"):
    """Run the FDI over log rows; returns (fdi, table) with one table row per processed sample."""
    fdi = EmmaeFdi(functions, settings, kind)
    table = []
    lay = fdi.row
    u_prev = np.zeros(len(fdi.surfaces))  # unused by the first valid sample
    for row in rows:
        t, y, V, u = row[lay.t], row[lay.y], row[lay.V], row[lay.u]
        try:
            if fdi.step(t, y, V, u_prev):
                table.append(fdi_row(t, fdi))
        except TimeOrderError:
            pass  # a repeated or backward time stamp: skipped and counted by the step
        if np.isfinite(u).all():
            u_prev = u
    if not table:
        raise LogFormatError("no valid sample in the log")
    return fdi, np.array(table)


TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


@dataclass
class LogCheck:
    """What :func:`check_log` found in a log and did about it.

    rows : the rows with time in seconds and isolated time glitches set to NaN;
    warnings : one line per finding that does not stop the replay (with counts).
    """

    rows: np.ndarray
    warnings: list = field(default_factory=list)


def _p99(a) -> float:
    """99th percentile of the finite entries (0 when there are none)."""
    a = np.asarray(a)[np.isfinite(a)]
    return float(np.percentile(a, 99)) if a.size else 0.0


class LogChecker:
    """The checks of :func:`check_log`, block by block (see there for what they are).

    :meth:`feed` takes the next block of rows and returns the rows ready to
    replay (time in seconds, glitches set to NaN); a block's last row with a
    finite time waits for the next block, which decides whether it is a
    glitch, and :meth:`finish` returns what is left.  The time unit, the
    median time step and the degree checks are judged on the first block;
    the counts of the warnings are over all blocks.

    Raises
    ------
    LogFormatError
        As :func:`check_log`, from the first block.
    """

    def __init__(self, settings: FdiSettings, limits=None, time_unit: str = "s", row: RowLayout = PAPER_ROW):
        if time_unit not in TIME_UNITS:
            raise LogFormatError(f"time unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
        self.settings, self.limits, self.scale = settings, limits, TIME_UNITS[time_unit]
        self.row = row
        self.rows_in = 0
        self._median_warning = None
        self._counts = {"glitch": 0, "beyond": 0, "odd": 0}
        self._pending = np.zeros((0, len(self.row)))
        self._t_before = None  # the time of the last finite-time row handed out, as logged

    def feed(self, rows) -> np.ndarray:
        rows = np.array(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(self.row):
            raise LogFormatError(f"log rows must have {len(self.row)} columns, got shape {rows.shape}")
        rows[:, self.row.t] *= self.scale
        if self.rows_in == 0 and len(rows):
            self._first_block(rows)
        self.rows_in += len(rows)
        self._count(rows)
        rows = np.concatenate([self._pending, rows])
        k = np.flatnonzero(np.isfinite(rows[:, self.row.t]))
        if not k.size:
            self._pending = rows[:0]
            return rows
        tk = rows[k, self.row.t]
        before = np.r_[self._t_before if self._t_before is not None else np.nan, tk[:-1]]
        glitch = (tk[:-1] > tk[1:]) & (before[:-1] <= tk[1:])
        self._counts["glitch"] += int(glitch.sum())
        self._t_before = tk[-2] if k.size >= 2 else self._t_before
        out, self._pending = rows[:k[-1]], rows[k[-1]:]
        out[k[:-1][glitch], self.row.t] = np.nan
        return out

    def finish(self) -> np.ndarray:
        """The rows still held back (the last row with a finite time is never a glitch)."""
        out, self._pending = self._pending, self._pending[:0]
        return out

    @property
    def warnings(self) -> list:
        """One line per finding that does not stop the replay, with its count so far."""
        out = [self._median_warning] if self._median_warning else []
        c = self._counts
        if c["glitch"]:
            out.append(f"{c['glitch']} time stamp(s) ahead of the next one (neighbours in order) treated as missing")
        if c["beyond"]:
            out.append(f"{c['beyond']} row(s) command a surface beyond its position limits (clipped by the FDI)")
        if c["odd"]:
            out.append(f"{c['odd']} row(s) with an airspeed outside 0-150 m/s")
        return out

    def _first_block(self, rows: np.ndarray) -> None:
        st = self.settings
        t = rows[:, self.row.t]
        steps = np.diff(t[np.isfinite(t)])
        steps = steps[steps > 0]
        if steps.size:
            med = float(np.median(steps))
            for unit, scale in (("ms", 1e3), ("us", 1e6)):
                if 0.5 * scale * st.Ts < med < 2 * scale * st.Ts:
                    raise LogFormatError(f"column t: the median time step is {med:g} against Ts = {st.Ts:g} s; "
                                         f"the time looks like {unit}: replay with --time-unit {unit}")
            if not 0.2 * st.Ts <= med <= 5 * st.Ts:
                self._median_warning = f"the log's median time step {med:g} s differs from the FDI's Ts = {st.Ts:g} s"
        y = rows[:, self.row.y]
        angles = [i for i, u in enumerate(self.row.measurement.units) if u == "rad"]
        with np.errstate(invalid="ignore"):
            if angles and _p99(np.abs(y[:, angles])) > 1.2:
                names = ", ".join(self.row.measurement.names[i] for i in angles)
                raise LogFormatError(f"columns {names}: values beyond 1.2 rad (69 deg) in more than 1 % of the "
                                     "rows: the angles look like degrees; the log must be in radians")
            accel = [i for i, n in enumerate(self.row.measurement.names) if n == "az"]
            if accel and np.isfinite(y[:, accel]).any() and np.nanmedian(np.abs(y[:, accel])) < 3.0:
                raise LogFormatError("column az: the median |az| is below 3 m/s^2 where level flight reads about "
                                     "9.8: it looks like g; the log must be in m/s^2")
            if _p99(np.abs(y[:, :3])) > 15:
                raise LogFormatError("columns p, q, r: rates beyond 15 rad/s in more than 1 % of the rows: "
                                     "they look like deg/s; the log must be in rad/s")
            if self.limits is not None:
                lo, hi = np.asarray(self.limits[0]), np.asarray(self.limits[1])
                if _p99(np.abs(rows[:, self.row.u])) > 3 * max(np.max(np.abs(lo)), np.max(hi)):
                    raise LogFormatError("surface columns: commands far beyond the position limits: they look like "
                                         "degrees; the log must be in radians")

    def _count(self, rows: np.ndarray) -> None:
        with np.errstate(invalid="ignore"):
            if self.limits is not None:
                u = rows[:, self.row.u]
                lo, hi = np.asarray(self.limits[0]), np.asarray(self.limits[1])
                self._counts["beyond"] += int(((u < lo - 1e-6) | (u > hi + 1e-6)).any(axis=1).sum())
            V = rows[:, self.row.V]
            self._counts["odd"] += int(((V < 0) | (V > 150)).sum())


def check_log(rows: np.ndarray, settings: FdiSettings, limits=None, time_unit: str = "s",
              row: RowLayout = PAPER_ROW) -> LogCheck:
    """Sanity checks of a log before it is replayed.

    * time: converted from ``time_unit``; a median step far from the FDI's
      ``Ts`` that matches milliseconds or microseconds is an error (the filters
      would see every sample as a long gap); a time stamp ahead of the next
      one while its two neighbours are in order (a glitch that would make the
      rest of the log look backwards) is treated as missing, and counted;
    * angles that look like degrees (alpha, beta or rates far beyond what a
      fixed-wing UAV flies) are an error: the FDI would declare false faults;
    * commands beyond the surfaces' position ``limits`` [rad]: counted (the
      FDI clips them); far beyond, as if in degrees, an error;
    * airspeed outside 0-150 m/s: counted.

    The whole log is one block of :class:`LogChecker`.

    Raises
    ------
    LogFormatError
        Where the replay would be meaningless, naming the column and the fix.
    """
    checker = LogChecker(settings, limits, time_unit, row)
    out = np.concatenate([checker.feed(rows), checker.finish()])
    return LogCheck(out, checker.warnings)


def format_rows(table) -> str:
    """Rows as ``fdi.csv`` lines: each value ``%.12g``, comma separated, CR LF (as :mod:`csv` writes them)."""
    return "".join(",".join(f"{v:.12g}" for v in row) + "\r\n" for row in np.asarray(table).tolist())


def _events_doc(filter_names, events, skipped: int, kind: str, extra: dict | None) -> str:
    doc = {"events": [e.as_dict() for e in events], "skipped_samples": skipped, "filters": list(filter_names),
           "kind": kind}
    if extra:
        doc.update(extra)
    return json.dumps(doc, indent=2) + "\n"


def write_outputs(out_dir, filter_names, table: np.ndarray, events, skipped: int, kind: str,
                  extra: dict | None = None, row: RowLayout = PAPER_ROW) -> None:
    """``fdi.csv`` (columns of :func:`fdi_columns`) and ``events.json`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "fdi.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(row.fdi_columns(filter_names))
        for r in table:
            w.writerow([f"{v:.12g}" for v in r])
    (out / "events.json").write_text(_events_doc(filter_names, events, skipped, kind, extra))


@dataclass
class ReplaySummary:
    """What :func:`replay_log` did.

    fdi : the binding after the last row (events, sample counts, skipped);
    rows : log rows read; processed : rows of ``fdi.csv``;
    warnings : the log checks' warnings (:attr:`LogChecker.warnings`);
    engine : "c" (the C library) or "python" (:class:`EmmaeFdi`).
    """

    fdi: object
    rows: int
    processed: int
    warnings: list
    engine: str


def streaming_fdi(functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae",
                  engine: str = "auto"):
    """The FDI binding :func:`replay_log` runs: the C library (``"c"``) or :class:`EmmaeFdi` (``"python"``).

    ``"auto"`` takes the C library when ``functions`` are compiled and the
    library builds, else :class:`EmmaeFdi` (same numbers; on CasADi's virtual
    machine when there is no C compiler).
    """
    from emmae.codegen.generate import CodegenError

    if engine not in ("auto", "c", "python"):
        raise FdiError(f"engine must be 'auto', 'c' or 'python', got {engine!r}")
    if engine == "c" or (engine == "auto" and functions.backend == "compiled"):
        from .compiled import CompiledFdi

        try:
            return CompiledFdi(functions, settings, kind)
        except CodegenError as exc:
            if engine == "c":
                raise
            warnings.warn(f"the C FDI library did not build ({str(exc).splitlines()[0]}): replaying with EmmaeFdi",
                          RuntimeWarning)
    return EmmaeFdi(functions, settings, kind)


def _python_table(fdi: EmmaeFdi, rows: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """:func:`replay`'s loop over one block, continuing with the commands ``u_prev`` (updated in place)."""
    table = []
    lay = fdi.row
    for row in rows:
        t = row[lay.t]
        try:
            if fdi.step(t, row[lay.y], row[lay.V], u_prev):
                table.append(fdi_row(t, fdi))
        except TimeOrderError:
            pass
        u = row[lay.u]
        if np.isfinite(u).all():
            u_prev[:] = u
    return np.array(table, dtype=float).reshape(len(table), len(lay.fdi_columns(fdi.names)))


def replay_log(blocks, out_dir, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae",
               limits=None, time_unit: str = "s", engine: str = "auto", extra: dict | None = None,
               row: RowLayout | None = None) -> ReplaySummary:
    """Check, replay and write a log block by block: ``fdi.csv`` and ``events.json`` in ``out_dir``.

    Parameters
    ----------
    blocks : iterable of ndarray
        Rows of the aircraft's log columns (``fdi.row``), block after block (:func:`read_log_blocks`
        for a CSV file, :func:`blocks_of` for a rows array any reader returns).
    out_dir : path
    functions, settings, kind
        As :class:`EmmaeFdi`.
    limits, time_unit
        As :func:`check_log` (:class:`LogChecker` runs over the blocks).
    engine : {"auto", "c", "python"}
        :func:`streaming_fdi`.  With the C library one call replays a block and
        writes its ``fdi.csv`` rows, which it also formats.
    extra : dict, optional
        More entries of ``events.json``.
    row : RowLayout, optional
        The blocks' columns, when known (``read_log_blocks``' ``row``): a
        :class:`LogFormatError` unless they are the FDI's (``functions.registry.row``).

    The outputs are those of :func:`write_outputs` after :func:`check_log` and
    :func:`replay` on the whole log, byte for byte (``events.json`` adds the
    sample counts and the log warnings, as ``emmae replay`` always did).
    ``fdi.csv`` is written under a temporary name and renamed when the replay
    is complete: a failed replay leaves no output.

    Raises
    ------
    LogFormatError
        From the checks, the reader, or when no sample of the log is valid.
    """
    settings = settings or FdiSettings()
    fdi = streaming_fdi(functions, settings, kind, engine)
    if row is not None and row != fdi.row:
        raise LogFormatError(f"the log's columns ({', '.join(row.columns)}) are not the FDI's "
                             f"({', '.join(fdi.row.columns)})")
    checker = LogChecker(settings, limits, time_unit, fdi.row)
    compiled = hasattr(fdi, "run_table")
    u_prev = np.zeros(len(fdi.surfaces))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".fdi.csv.{os.getpid()}.tmp"
    processed = 0
    try:
        with open(tmp, "wb") as fh, ThreadPoolExecutor(1) as writer:
            fh.write((",".join(fdi.row.fdi_columns(fdi.names)) + "\r\n").encode())
            pending = None

            def write(table):
                for k in range(0, len(table), _FORMAT_ROWS):
                    fh.write(fdi.format_rows(table[k:k + _FORMAT_ROWS]))

            def run(rows):
                nonlocal processed, pending
                if not len(rows):
                    return
                if compiled:  # the C calls release the GIL: a block is formatted while the next one is replayed
                    table = fdi.run_table(rows)
                    if pending is not None:
                        pending.result()
                    pending = writer.submit(write, table)
                else:
                    table = _python_table(fdi, rows, u_prev)
                    fh.write(format_rows(table).encode())
                processed += len(table)

            for block in blocks:
                run(checker.feed(block))
            run(checker.finish())
            if pending is not None:
                pending.result()
        if checker.rows_in == 0:
            raise LogFormatError("no data rows in the log")
        if processed == 0:
            raise LogFormatError("no valid sample in the log")
        doc = dict(samples=fdi.sample_counts, log_warnings=checker.warnings, **(extra or {}))
        (out / "events.json").write_text(_events_doc(fdi.names, fdi.events, fdi.skipped, fdi.kind, doc))
        os.replace(tmp, out / "fdi.csv")
    finally:
        tmp.unlink(missing_ok=True)
    return ReplaySummary(fdi, checker.rows_in, processed, checker.warnings, "c" if compiled else "python")
