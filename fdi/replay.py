"""Offline replay of a recorded flight through the FDI (``emmae replay LOG.csv --out DIR``).

Log format: CSV with a header row naming at least the columns
``t, p, q, r, alpha, beta, V, da1, da2, de1, de2, dr`` (any order, extra
columns ignored; an optional second row of units in brackets is skipped).
Units: SI and radians -- t [s], p q r [rad/s] body rates, alpha beta [rad],
V [m/s] true airspeed, and the *commanded* surface deflections [rad] issued
at time t.  Sign conventions are emmae's (README, "Conventions"): body axes x
forward, y right, z down; alpha = atan2(w, u), beta = asin(v / V); a positive
deflection produces the moment of the sign of its effectiveness coefficient
(default aircraft: +da1 rolls right, +da2 rolls left, +de pitches nose up,
+dr yaws nose left).  Row k's measurements are processed with row k-1's
commands, exactly as online.  Rows with a missing or non-finite value, an
airspeed below the FDI's ``V_min`` or a time stamp that does not increase are
skipped and counted.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emmae.codegen import FunctionSet
from emmae.models import AIRDATA, FILTER_STATE, MEASUREMENT, SURFACES, Layout

from .errors import LogFormatError, TimeOrderError
from .settings import FdiSettings
from .system import EmmaeFdi

LOG_COLUMNS = ("t",) + MEASUREMENT.names + AIRDATA.names + SURFACES.names
#: A log row as a layout: time, measurement, airspeed, the commands issued at t.
LOG_ROW = Layout("row", LOG_COLUMNS, ("s",) + MEASUREMENT.units + AIRDATA.units + SURFACES.units)
ROW_T, ROW_V = LOG_ROW.index("t"), LOG_ROW.index("V")
ROW_Y = LOG_ROW.range(MEASUREMENT.names[0], MEASUREMENT.names[-1])
ROW_U = LOG_ROW.range(SURFACES.names[0], SURFACES.names[-1])
STATE_NAMES = FILTER_STATE.names


def read_log(path) -> np.ndarray:
    """Rows of :data:`LOG_COLUMNS` (NaN where a cell is empty or not a number)."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    try:
        return _read_rows(path)
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a UTF-8 text (CSV) file") from None


def _read_rows(path: Path) -> np.ndarray:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise LogFormatError(f"{path}: empty log") from None
        missing = [c for c in LOG_COLUMNS if c not in header]
        if missing:
            raise LogFormatError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header)})")
        idx = [header.index(c) for c in LOG_COLUMNS]
        rows = []
        for line in reader:
            if not line or (line[0].strip().startswith("[")):
                continue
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


def fdi_columns(filter_names) -> list[str]:
    """Columns of ``fdi.csv``: t, P_<filter>, Pf_nf, Pf_<surface>, fault_<surface>, dhat_<surface>, xhat_<state>."""
    names = ["t"] + [f"P_{n}" for n in filter_names]
    names += ["Pf_nf"] + [f"Pf_{s}" for s in SURFACES]
    names += [f"fault_{s}" for s in SURFACES] + [f"dhat_{s}" for s in SURFACES]
    names += [f"xhat_{s}" for s in STATE_NAMES]
    return names


def fdi_row(t: float, fdi: EmmaeFdi) -> list[float]:
    return ([t] + list(fdi.p) + list(fdi.filtered) + [float(d) for d in fdi.declared]
            + [fdi.estimate(i) for i in range(len(SURFACES))] + list(fdi.xhat))


def replay(rows: np.ndarray, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae"):
    """Run the FDI over log rows; returns (fdi, table) with one table row per processed sample."""
    fdi = EmmaeFdi(functions, settings, kind)
    table = []
    u_prev = np.zeros(len(SURFACES))  # unused by the first valid sample
    for row in rows:
        t, y, V, u = row[ROW_T], row[ROW_Y], row[ROW_V], row[ROW_U]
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


def check_log(rows: np.ndarray, settings: FdiSettings, limits=None, time_unit: str = "s") -> LogCheck:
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

    Raises
    ------
    LogFormatError
        Where the replay would be meaningless, naming the column and the fix.
    """
    if time_unit not in TIME_UNITS:
        raise LogFormatError(f"time unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
    rows = np.array(rows, dtype=float)
    out = LogCheck(rows)
    t = rows[:, ROW_T] = rows[:, ROW_T] * TIME_UNITS[time_unit]
    ok = np.isfinite(t)
    steps = np.diff(t[ok])
    steps = steps[steps > 0]
    if steps.size:
        med = float(np.median(steps))
        for unit, scale in (("ms", 1e3), ("us", 1e6)):
            if 0.5 * scale * settings.Ts < med < 2 * scale * settings.Ts:
                raise LogFormatError(f"column t: the median time step is {med:g} against Ts = {settings.Ts:g} s; "
                                     f"the time looks like {unit}: replay with --time-unit {unit}")
        if not 0.2 * settings.Ts <= med <= 5 * settings.Ts:
            out.warnings.append(f"the log's median time step {med:g} s differs from the FDI's Ts = {settings.Ts:g} s")
    k = np.flatnonzero(ok)
    if k.size >= 3:
        tk = t[k]
        glitch = np.zeros(k.size, bool)
        glitch[1:-1] = (tk[1:-1] > tk[2:]) & (tk[:-2] <= tk[2:])
        if glitch.any():
            rows[k[glitch], ROW_T] = np.nan
            out.warnings.append(f"{int(glitch.sum())} time stamp(s) ahead of the next one (neighbours in order) "
                                f"treated as missing")
    y = rows[:, ROW_Y]
    with np.errstate(invalid="ignore"):
        rates, angles = np.abs(y[:, :3]), np.abs(y[:, 3:])
        if _p99(angles) > 1.2:
            raise LogFormatError("columns alpha, beta: values beyond 1.2 rad (69 deg) in more than 1 % of the rows: "
                                 "the angles look like degrees; the log must be in radians")
        if _p99(rates) > 15:
            raise LogFormatError("columns p, q, r: rates beyond 15 rad/s in more than 1 % of the rows: "
                                 "they look like deg/s; the log must be in rad/s")
        if limits is not None:
            u = rows[:, ROW_U]
            lo, hi = np.asarray(limits[0]), np.asarray(limits[1])
            beyond = (u < lo - 1e-6) | (u > hi + 1e-6)
            if _p99(np.abs(u)) > 3 * max(np.max(np.abs(lo)), np.max(hi)):
                raise LogFormatError("surface columns: commands far beyond the position limits: they look like degrees; "
                                     "the log must be in radians")
            if beyond.any():
                out.warnings.append(f"{int(beyond.any(axis=1).sum())} row(s) command a surface beyond its position "
                                    f"limits (clipped by the FDI)")
        V = rows[:, ROW_V]
        odd = (V < 0) | (V > 150)
        if odd.any():
            out.warnings.append(f"{int(odd.sum())} row(s) with an airspeed outside 0-150 m/s")
    return out


def write_outputs(out_dir, filter_names, table: np.ndarray, events, skipped: int, kind: str,
                  extra: dict | None = None) -> None:
    """``fdi.csv`` (columns of :func:`fdi_columns`) and ``events.json`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "fdi.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(fdi_columns(filter_names))
        for row in table:
            w.writerow([f"{v:.12g}" for v in row])
    doc = {"events": [e.as_dict() for e in events], "skipped_samples": skipped, "filters": list(filter_names),
           "kind": kind}
    if extra:
        doc.update(extra)
    (out / "events.json").write_text(json.dumps(doc, indent=2) + "\n")
