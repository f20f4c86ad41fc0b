import math
import sys

import numpy as np
import pytest

from emmae.models import BUILTIN_AIRCRAFT, AircraftFileError, load_aircraft

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

from importlib import resources

DEFAULT_TEXT = resources.files("emmae.models").joinpath("data", "paper_uav.toml").read_text()


def write(tmp_path, text, name="plane.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_builtins_load_and_match_table_a1():
    ac = load_aircraft()
    assert ac.name == "paper_uav"
    assert ac.m == 28.0 and ac.S == 1.80 and ac.b == 3.1 and ac.c == 0.58
    np.testing.assert_array_equal(ac.inertia, [[2.56, 0, 0.5], [0, 10.9, 0], [0.5, 0, 11.3]])
    assert ac.aero["CL_da1"] == -ac.aero["CL_da2"] == 3.395e-2
    # the default reads the pitch rows swapped: elevators dominate pitch
    assert ac.aero["CM_de1"] == 0.2725 and ac.aero["CM_da1"] == 0.0389
    extracted = load_aircraft("paper_uav_as_extracted")
    assert extracted.aero["CM_da1"] == 0.2725 and extracted.aero["CM_de1"] == 0.0389
    assert extracted.aero["CM_0"] == 0.0
    assert set(BUILTIN_AIRCRAFT) == {"paper_uav", "paper_uav_as_extracted"}
    assert math.isclose(ac.surfaces["dr"].max, math.radians(25.0))


def test_user_file_loads(tmp_path):
    ac = load_aircraft(write(tmp_path, DEFAULT_TEXT.replace('name = "paper_uav"', 'name = "my_uav"')))
    assert ac.name == "my_uav" and ac.source == "plane.toml" and len(ac.digest) == 16


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("CN_dr = -8.0e-2", "", "aero.CN_dr"),                       # missing key
        ("CN_dr = -8.0e-2", "CN_dr = -8.0e-2\nCN_xx = 1.0", "aero.CN_xx"),  # unknown key
        ("m = 28.0", 'm = "heavy"', "mass.m"),                         # not a number
        ("m = 28.0", "m = -28.0", "mass.m"),                           # not positive
        ("m = 28.0", "m = nan", "mass.m"),                             # not finite
        ('name = "paper_uav"', 'name = "my uav"', "name"),             # not a C identifier
        ("Ixz = 0.5", "Ixz = 6.0", "mass.Ixz"),                        # inertia not positive definite
        ("[propulsion]", "[propulsio]", "propulsio"),                   # unknown section
    ],
)
def test_malformed_file_names_the_key(tmp_path, old, new, key):
    assert old in DEFAULT_TEXT
    text = DEFAULT_TEXT.replace(old, new, 1)
    with pytest.raises(AircraftFileError) as err:
        load_aircraft(write(tmp_path, text))
    assert err.value.key == key
    assert key in str(err.value)


def test_surface_limits_validated(tmp_path):
    text = DEFAULT_TEXT.replace("[surfaces.de2]\nmin_deg = -20.0", "[surfaces.de2]\nmin_deg = 30.0")
    with pytest.raises(AircraftFileError, match=r"surfaces\.de2\.min_deg: must be below max_deg"):
        load_aircraft(write(tmp_path, text))
    text = DEFAULT_TEXT.replace("[surfaces.dr]", "[surfaces.rudder]")
    with pytest.raises(AircraftFileError, match=r"surfaces\.rudder: unknown key"):
        load_aircraft(write(tmp_path, text))


def test_missing_section_and_bad_toml(tmp_path):
    data = DEFAULT_TEXT.split("[propulsion]")[0]
    with pytest.raises(AircraftFileError, match="propulsion: missing section"):
        load_aircraft(write(tmp_path, data))
    with pytest.raises(AircraftFileError, match="not valid TOML"):
        load_aircraft(write(tmp_path, "name = \n"))
    with pytest.raises(AircraftFileError, match="no such aircraft file"):
        load_aircraft(tmp_path / "nope.toml")


def test_every_schema_key_is_in_the_default_file():
    data = tomllib.loads(DEFAULT_TEXT)
    from emmae.models.aircraft import _SCHEMA

    for section, keys in _SCHEMA.items():
        assert set(data[section]) == set(keys), section
