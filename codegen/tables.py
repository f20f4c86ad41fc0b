"""The two row layouts of a replay: a flight-log row and an ``fdi.csv`` row.

:mod:`emmae.fdi.replay` reads and writes them, and the C library's
``emmae_run_table`` takes and writes the same rows (``emmae_fdi_config.h``
names their columns, from here).  Both follow the aircraft's surfaces
(:class:`RowLayout`, :func:`row_layout`); the module constants are those of the
paper aircraft, the default.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

from emmae.models import AIRDATA, FILTER_STATE, MEASUREMENT, SURFACES, Layout

STATE_NAMES = FILTER_STATE.names


@dataclass(frozen=True)
class RowLayout:
    """A log row (time, measurement, airspeed, the commands issued at t) for one surface set.

    Attributes
    ----------
    surfaces, measurement : Layout
    columns : tuple of str
        The log's column names, in row order.
    layout : Layout
        The row as a layout (names and units).
    t, V : int
        Positions of the time [s] and airspeed [m/s].
    y, u : slice
        The measurement and the surface commands [rad].
    """

    surfaces: Layout
    measurement: Layout = MEASUREMENT

    @cached_property
    def columns(self) -> tuple[str, ...]:
        return ("t",) + self.measurement.names + AIRDATA.names + self.surfaces.names

    @cached_property
    def layout(self) -> Layout:
        return Layout("row", self.columns, ("s",) + self.measurement.units + AIRDATA.units + self.surfaces.units)

    def __len__(self) -> int:
        return len(self.columns)

    @cached_property
    def t(self) -> int:
        return 0

    @cached_property
    def V(self) -> int:
        return self.layout.index("V")

    @cached_property
    def y(self) -> slice:
        return self.layout.range(self.measurement.names[0], self.measurement.names[-1])

    @cached_property
    def u(self) -> slice:
        return self.layout.range(self.surfaces.names[0], self.surfaces.names[-1])

    def fdi_columns(self, filter_names) -> list[str]:
        """Columns of ``fdi.csv``: t, P_<filter>, Pf_nf, Pf_<surface>, fault_<surface>, dhat_<surface>, xhat_<state>."""
        names = ["t"] + [f"P_{n}" for n in filter_names]
        names += ["Pf_nf"] + [f"Pf_{s}" for s in self.surfaces]
        names += [f"fault_{s}" for s in self.surfaces] + [f"dhat_{s}" for s in self.surfaces]
        names += [f"xhat_{s}" for s in STATE_NAMES]
        return names


@lru_cache(maxsize=None)
def row_layout(surfaces: Layout, measurement: Layout = MEASUREMENT) -> RowLayout:
    """The :class:`RowLayout` of a surface set (and measurement set)."""
    return RowLayout(surfaces, measurement)


#: The paper aircraft's rows (the default aircraft).
PAPER_ROW = row_layout(SURFACES)
LOG_COLUMNS = PAPER_ROW.columns
#: A log row as a layout: time, measurement, airspeed, the commands issued at t.
LOG_ROW = PAPER_ROW.layout
ROW_T, ROW_V, ROW_Y, ROW_U = PAPER_ROW.t, PAPER_ROW.V, PAPER_ROW.y, PAPER_ROW.u


def fdi_columns(filter_names, row: RowLayout = PAPER_ROW) -> list[str]:
    """Columns of ``fdi.csv`` for ``row``'s surfaces (:meth:`RowLayout.fdi_columns`)."""
    return row.fdi_columns(filter_names)
