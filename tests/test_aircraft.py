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
    sf = ac.surfaces
    assert sf["da1"].CL == -sf["da2"].CL == 3.395e-2
    # the default reads the pitch rows swapped: elevators dominate pitch
    assert sf["de1"].CM == 0.2725 and sf["da1"].CM == 0.0389
    extracted = load_aircraft("paper_uav_as_extracted")
    assert extracted.surfaces["da1"].CM == 0.2725 and extracted.surfaces["de1"].CM == 0.0389
    assert extracted.aero["CM_0"] == 0.0
    assert set(BUILTIN_AIRCRAFT) == {"paper_uav", "paper_uav_as_extracted", "vtail_uav"}
    assert math.isclose(sf["dr"].max, math.radians(25.0))
    # the surfaces in the file's order are the order of every surface vector
    assert ac.surface_layout.names == ("da1", "da2", "de1", "de2", "dr")
    assert ac.surface_layout.descriptions[4] == "rudder" and ac.trim_surfaces == ("de1", "de2")
    np.testing.assert_array_equal(ac.effectiveness[:, 4], [0.0, 0.0, -8.0e-2])
    assert all(v.CX == v.CY == v.CZ == 0.0 for v in sf.values())


def test_user_file_loads(tmp_path):
    ac = load_aircraft(write(tmp_path, DEFAULT_TEXT.replace('name = "paper_uav"', 'name = "my_uav"')))
    assert ac.name == "my_uav" and ac.source == "plane.toml" and len(ac.digest) == 16


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("CN_beta = 8.67e-2", "", "aero.CN_beta"),                   # missing key
        ("CN_beta = 8.67e-2", "CN_beta = 8.67e-2\nCN_xx = 1.0", "aero.CN_xx"),  # unknown key
        ("CN_beta = 8.67e-2", "CN_beta = 8.67e-2\nCN_dr = 1.0", "aero.CN_dr"),  # a surface term in [aero]
        ("CN = -8.0e-2", "", "surfaces.dr.CN"),                      # a surface's effectiveness missing
        ("CN = -8.0e-2", 'CN = "big"', "surfaces.dr.CN"),            # not a number
        ("CN = -8.0e-2", "CN = -8.0e-2\nCQ = 1.0", "surfaces.dr.CQ"),  # unknown surface key
        ("CN = -8.0e-2", "CN = -8.0e-2\ntrim = 1", "surfaces.dr.trim"),  # trim not a boolean
        ("m = 28.0", 'm = "heavy"', "mass.m"),                         # not a number
        ("m = 28.0", "m = -28.0", "mass.m"),                           # not positive
        ("m = 28.0", "m = nan", "mass.m"),                             # not finite
        ('name = "paper_uav"', 'name = "my uav"', "name"),             # not a C identifier
        ("Ixz = 0.5", "Ixz = 6.0", "mass.Ixz"),                        # inertia not positive definite
        ("Ixz = 0.5", "Ixz = 1e300", "mass.Ixz"),                      # ... and Ixz^2 would overflow
        ('name = "paper_uav"', f'name = "{"a" * 65}"', "name"),        # longer than a file name allows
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
    text = DEFAULT_TEXT.replace("elevator 2\"\nmin_deg = -20.0", "elevator 2\"\nmin_deg = 30.0")
    with pytest.raises(AircraftFileError, match=r"surfaces\.de2\.min_deg: must be below max_deg"):
        load_aircraft(write(tmp_path, text))
    # surface names: a letter, then letters and digits, none the functions or log rows already use
    for bad in ("d_r", "1dr", "nf", "d-r", "mmae", "sixdof", "float", "r", "alpha", "az", "t", "V"):
        text = DEFAULT_TEXT.replace("[surfaces.dr]", f'[surfaces."{bad}"]')
        with pytest.raises(AircraftFileError, match="a surface name is a letter followed by letters and digits"):
            load_aircraft(write(tmp_path, text))
    text = DEFAULT_TEXT.replace("[surfaces.dr]", "[surfaces.rudder]")  # any valid name is a surface
    assert load_aircraft(write(tmp_path, text)).surface_layout.names[-1] == "rudder"


def test_surface_count_and_trim_surfaces(tmp_path):
    one = DEFAULT_TEXT.split("[surfaces.da1]")[0] + "[surfaces.de]\n" + _surface_body(CM=0.5, trim=True)
    with pytest.raises(AircraftFileError, match="must declare 2 to 12 surfaces, got 1"):
        load_aircraft(write(tmp_path, one))
    many = DEFAULT_TEXT.split("[surfaces.da1]")[0] + "".join(
        f"[surfaces.s{i}]\n" + _surface_body(CM=0.1, trim=True) for i in range(13))
    with pytest.raises(AircraftFileError, match="must declare 2 to 12 surfaces, got 13"):
        load_aircraft(write(tmp_path, many))
    untrimmed = DEFAULT_TEXT.replace("trim = true", "trim = false")
    with pytest.raises(AircraftFileError, match="no surface has trim = true"):
        load_aircraft(write(tmp_path, untrimmed))
    no_pitch = DEFAULT_TEXT.replace("CM = 2.725e-1\nCN = 0.0\ntrim = true", "CM = 0.0\nCN = 0.0\ntrim = true")
    with pytest.raises(AircraftFileError, match="the trim surfaces have no pitch effectiveness"):
        load_aircraft(write(tmp_path, no_pitch))


def test_surface_tables_limits_and_trim_roles(tmp_path):
    text = DEFAULT_TEXT.replace('[surfaces.dr]\ndescription = "rudder"', '[surfaces]\ndr = 1\n[surfaces.xx]\ndescription = "x"')
    with pytest.raises(AircraftFileError, match=r"surfaces\.dr: expected a table") as err:
        load_aircraft(write(tmp_path, text))
    assert err.value.key == "surfaces.dr"
    # limits that leave out 0: the surfaces rest at 0 outside the trim
    text = DEFAULT_TEXT.replace('"rudder"\nmin_deg = -25.0', '"rudder"\nmin_deg = 5.0')
    with pytest.raises(AircraftFileError, match=r"surfaces\.dr\.min_deg: the limits must include 0 deg"):
        load_aircraft(write(tmp_path, text))
    # trim surfaces whose roll (or yaw) does not cancel would trim the aircraft rolling (yawing)
    text = DEFAULT_TEXT.replace("CL = -4.85e-3", "CL = 0.0")
    with pytest.raises(AircraftFileError, match="the trim surfaces' CL add to 0.00485, not 0: .* would roll"):
        load_aircraft(write(tmp_path, text))
    text = DEFAULT_TEXT.replace("CL = -4.85e-3\nCM = 2.725e-1\nCN = 0.0", "CL = -4.85e-3\nCM = 2.725e-1\nCN = 0.01")
    with pytest.raises(AircraftFileError, match="the trim surfaces' CN add to 0.01, not 0: .* would yaw"):
        load_aircraft(write(tmp_path, text))


def _surface_body(CM: float, trim: bool) -> str:
    return (f"min_deg = -20.0\nmax_deg = 20.0\nrate_deg_s = 300.0\ntau = 0.02\nCL = 0.0\nCM = {CM}\nCN = 0.0\n"
            f"trim = {'true' if trim else 'false'}\n\n")


def test_vtail_derived_from_the_paper_tail():
    """The V-tail's ruddervators, from paper_uav's tail as its file derives them: together the
    elevators' pitch, opposite the rudder's yaw, at the dihedral tan G = (|CN_dr|/2) b / (CM_de c)."""
    paper, vt = load_aircraft(), load_aircraft("vtail_uav")
    assert vt.surface_layout.names == ("da1", "da2", "rv1", "rv2") and vt.trim_surfaces == ("rv1", "rv2")
    p, v = paper.surfaces, vt.surfaces
    G = math.atan(abs(p["dr"].CN) / 2 * paper.b / (p["de1"].CM * paper.c))
    assert math.isclose(math.degrees(G), 38.1, abs_tol=0.05)
    assert v["rv1"].CM + v["rv2"].CM == p["de1"].CM + p["de2"].CM
    assert v["rv1"].CN - v["rv2"].CN == pytest.approx(-p["dr"].CN)
    assert v["rv1"].CL == pytest.approx(-p["de1"].CL / math.cos(G) ** 2, rel=1e-3)
    assert v["rv1"].CL == -v["rv2"].CL and v["rv1"].CN > 0 > v["rv1"].CL
    # everything but the tail is the paper aircraft's
    assert vt.aero == paper.aero and vt.m == paper.m and np.array_equal(vt.inertia, paper.inertia)
    assert v["da1"] == p["da1"] and v["da2"] == p["da2"]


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


def test_lone_surfaces_are_those_no_moment_free_pattern_moves():
    from made_up_aircraft import made_up

    assert load_aircraft().lone_surfaces == ("dr",)  # alone in yaw
    assert load_aircraft("vtail_uav").lone_surfaces == ()  # differential ruddervators against the ailerons
    assert made_up(3).lone_surfaces == ("ail", "elev", "rud")  # B square and regular: no redundancy at all
    assert made_up(8).lone_surfaces == ()
    assert load_aircraft().with_surface("dr", CL=-0.004).lone_surfaces == ("dr",)  # its yaw is still its own
    # an aileron with adverse yaw can cancel the rudder's: the rudder is no longer alone
    yawing = load_aircraft().with_surface("da1", CN=0.01)
    assert yawing.lone_surfaces == ()
    B = yawing.effectiveness
    _, sv, Vt = np.linalg.svd(B)
    n = Vt[-1]  # a moment-free pattern that moves the rudder, checked against B itself
    assert abs(n[4]) > 0.01 and np.allclose(B @ n, 0, atol=1e-14)
