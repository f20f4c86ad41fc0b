import numpy as np
import pytest

from emmae.models import FILTER_STATE, SURFACES, Layout, LayoutError


def test_named_access_round_trips():
    x = FILTER_STATE.pack({"p": 0.1, "q": -0.2, "r": 0.3, "alpha": 0.05, "beta": -0.01})
    assert FILTER_STATE.split(x)["q"] == -0.2
    assert FILTER_STATE.index("alpha") == 3 and FILTER_STATE.unit("p") == "rad/s"
    sym = SURFACES.sym()
    assert [str(v) for v in SURFACES.split(sym).values()] == ["u_da1", "u_da2", "u_de1", "u_de2", "u_dr"]
    both = FILTER_STATE + SURFACES
    assert len(both) == 10 and both.names[5] == "da1"
    assert SURFACES.subset(["dr", "da1"]).names == ("dr", "da1")


def test_layout_errors_name_the_element():
    with pytest.raises(LayoutError, match="'flap' is not in layout 'u'"):
        SURFACES.index("flap")
    with pytest.raises(LayoutError, match="missing \\['beta'\\]"):
        FILTER_STATE.pack({"p": 0, "q": 0, "r": 0, "alpha": 0})
    with pytest.raises(ValueError, match="duplicate"):
        Layout("x", ("a", "a"), ("m", "m"))
    with pytest.raises(ValueError, match="has 5 elements"):
        FILTER_STATE.split(np.zeros(4))
