"""Figures: paper figure numbers in the file names, formats and resolution, thresholds and
declarations marked, deflection estimates only where their hypothesis holds, Sec. X labels."""
import copy

import numpy as np
import pytest

from emmae.sim import Fault, FaultSchedule, Simulation
from emmae.sim import figures
from emmae.sim.scenario import load_scenario
from emmae.models.units import DEG


@pytest.fixture(scope="module")
def two_faults(compiled):
    """paper-x's sequence, shortened: da1 locked, then de1 as well."""
    sc = copy.deepcopy(load_scenario("paper-x"))
    sc.config.duration = 40.0
    sc.config.faults = FaultSchedule([Fault("da1", "lock", 5.0, 35.0, value=-3 * DEG),
                                      Fault("de1", "lock", 15.0, 30.0, value=3 * DEG)])
    r = Simulation(sc.config, compiled).run()
    assert {e.surface for e in r.events if e.kind == "declared"} >= {"da1", "de1"}
    return r


def test_file_names_follow_the_paper_figures_formats_and_resolution(two_faults, tmp_path):
    import matplotlib.image as mpimg

    (tmp_path / "x").mkdir()
    paths = figures.write_all(two_faults, tmp_path / "x", scenario="paper-x")
    names = {p.name for p in paths}
    assert {"fig18_probabilities.png", "fig19_deflections.png", "controls.png", "wind.png"} <= names
    img = mpimg.imread(tmp_path / "x" / "fig18_probabilities.png")
    assert img.shape[:2] == (10 * 150, 9 * 150)  # 9 x 10 in at 150 dpi
    (tmp_path / "y").mkdir()
    for fmt in ("pdf", "svg"):
        paths = figures.write_all(two_faults, tmp_path / "y", scenario="paper-viii", fmt=fmt, dpi=72)
        assert {f"fig14_probabilities.{fmt}", f"fig11_wind.{fmt}", f"fig12_flight.{fmt}"} <= {p.name for p in paths}
        assert all(p.stat().st_size > 1000 for p in paths)
    with pytest.raises(ValueError, match="format"):
        figures.write_all(two_faults, tmp_path, fmt="bmp")


def test_probabilities_mark_thresholds_declarations_and_both_faults(two_faults):
    fig = figures.probabilities(two_faults)
    axes = fig.axes
    for k, s in enumerate(["nf", "da1", "da2", "de1", "de2", "dr"]):
        flat = {float(ln.get_ydata()[0]) for ln in axes[k].lines
                if len(set(np.atleast_1d(ln.get_ydata()))) == 1 and ln.get_linestyle() in ("--", ":")}
        assert {0.9, 0.05} <= flat, s
        if s != "nf":
            marks = [ln for ln in axes[k].lines if ln.get_color() == "tab:green"]
            assert len(marks) == sum(e.surface == s and e.kind == "declared" for e in two_faults.events), s
    legend = [t.get_text() for t in axes[3].get_legend().get_texts()]
    assert "P(da1+de1)" in legend  # filter de1 means "da1 and de1" while da1 is the first fault
    figures._plt().close(fig)


def test_deflection_estimates_only_where_their_hypothesis_holds(two_faults):
    held = figures.held_estimates(two_faults)
    holds = two_faults.fdi_surface_p > figures.HOLDS
    assert np.isnan(held[~holds]).all() and np.array_equal(held[holds], two_faults.fdi_dhat[holds])
    assert holds[:, 0].any() and not holds[:, 1].all()
