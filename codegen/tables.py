"""The two row layouts of a replay: a flight-log row and an ``fdi.csv`` row.

:mod:`emmae.fdi.replay` reads and writes them, and the C library's
``emmae_run_table`` takes and writes the same rows (``emmae_fdi_config.h``
names their columns, from here).
"""
from __future__ import annotations

from emmae.models import AIRDATA, FILTER_STATE, MEASUREMENT, SURFACES, Layout

LOG_COLUMNS = ("t",) + MEASUREMENT.names + AIRDATA.names + SURFACES.names
#: A log row as a layout: time, measurement, airspeed, the commands issued at t.
LOG_ROW = Layout("row", LOG_COLUMNS, ("s",) + MEASUREMENT.units + AIRDATA.units + SURFACES.units)
ROW_T, ROW_V = LOG_ROW.index("t"), LOG_ROW.index("V")
ROW_Y = LOG_ROW.range(MEASUREMENT.names[0], MEASUREMENT.names[-1])
ROW_U = LOG_ROW.range(SURFACES.names[0], SURFACES.names[-1])
STATE_NAMES = FILTER_STATE.names


def fdi_columns(filter_names) -> list[str]:
    """Columns of ``fdi.csv``: t, P_<filter>, Pf_nf, Pf_<surface>, fault_<surface>, dhat_<surface>, xhat_<state>."""
    names = ["t"] + [f"P_{n}" for n in filter_names]
    names += ["Pf_nf"] + [f"Pf_{s}" for s in SURFACES]
    names += [f"fault_{s}" for s in SURFACES] + [f"dhat_{s}" for s in SURFACES]
    names += [f"xhat_{s}" for s in STATE_NAMES]
    return names
