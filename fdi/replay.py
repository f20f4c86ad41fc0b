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
