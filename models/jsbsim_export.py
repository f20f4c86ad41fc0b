"""An aircraft file as a JSBSim aircraft definition (``emmae export jsbsim``).

The definition carries the mass, the inertia, the reference geometry and the
aerodynamic model of :mod:`emmae.models.aero` term for term, as JSBSim
``<function>`` elements:

* forces in JSBSim's wind axes (``DRAG``, ``SIDE``, ``LIFT``): JSBSim builds the
  wind-frame force vector (-D, S, -L) and rotates it to body axes with the same
  matrix as :func:`emmae.models.sixdof.body_from_wind`, so D = -qbar S CX,
  S = qbar S CY, L = -qbar S CZ with emmae's Appendix A coefficients;
* moments about the body axes (``ROLL``, ``PITCH``, ``YAW``: L, M, N positive about
  +x forward, +y right, +z down, as in :mod:`emmae.models.sixdof`), about the
  centre of gravity (the aerodynamic reference point is placed on it);
* one flight-control channel per surface: a unit gain from the property
  ``fcs/<surface>-cmd-rad`` to ``fcs/<surface>-pos-rad``, which the moments read.
  The servos (lag, rate and position limits, faults) stay in emmae's
  :class:`~emmae.sim.plant.Actuators`: the plant writes the true surface
  positions there every step;
* thrust as one external force along body +x through the centre of gravity,
  ``external_reactions/thrust/magnitude`` [lbf]; emmae's thrust lag stays in Python;
* a spherical, non-rotating planet with the aircraft file's gravity (at zero
  altitude) and no J2, so that the only differences left with emmae's flat-earth
  plant are of order altitude / radius.

The dynamic pressure is 0.5 rho V^2 with the aircraft file's constant density
``environment.rho`` (``aero/emmae/qbar-psf``), as in emmae's plant, not JSBSim's
standard atmosphere.  JSBSim works in feet, pounds and slugs; the conversions
are JSBSim's own (``unit=`` attributes) or written out next to each number.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from .aircraft import Aircraft
from .errors import ConfigurationError

FT = 0.3048                    # [m/ft], exact
LBF = 4.4482216152605          # [N/lbf], exact
SLUG_FT3 = 515.3788183931961   # [kg/m^3 per slug/ft^3] = 14.593902937 kg / 0.3048^3 m^3
#: Radius of the spherical planet [m] (the mean Earth radius); only its size against the distances flown matters.
PLANET_RADIUS = 6_371_000.0


class JsbsimExportError(ConfigurationError):
    """The aircraft cannot be written as a JSBSim definition, or the output path is unusable."""


def _num(x: float) -> str:
    return repr(float(x))


def _function(name: str, description: str, factors: list[str]) -> str:
    """``<function>`` of a product of properties (names) and numbers (already formatted)."""
    items = "\n".join(f"          <property>{f}</property>" if not _is_number(f) else f"          <value>{f}</value>"
                      for f in factors)
    return (f'      <function name="{name}">\n'
            f"        <description>{escape(description)}</description>\n"
            f"        <product>\n{items}\n        </product>\n"
            f"      </function>\n")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


_QS = ["aero/emmae/qbar-psf", "metrics/Sw-sqft"]                      # qbar S [lbf]
_ALPHA, _BETA = "aero/alpha-rad", "aero/beta-rad"                     # wind-relative alpha, beta [rad]
_PH = ["aero/bi2vel", "aero/emmae/p-air-rad_sec"]                     # p~ = b p / (2 V), Eq. (7)
_QH = ["aero/ci2vel", "aero/emmae/q-air-rad_sec"]                     # q~ = c q / (2 V)
_RH = ["aero/bi2vel", "aero/emmae/r-air-rad_sec"]                     # r~ = b r / (2 V)


def gust_rate_property(axis: str) -> str:
    """The property the plant writes emmae's rotational gust about body ``axis`` ("p", "q", "r")
    to [rad/s] (the air's angular velocity in body axes, zero without rotational gusts)."""
    return f"emmae/{axis}-gust-rad_sec"


def surface_property(surface: str) -> str:
    """The property holding a surface's true deflection [rad] in the exported model."""
    return f"fcs/{surface}-pos-rad"


def command_property(surface: str) -> str:
    """The property the plant writes a surface's deflection to [rad] (input of its FCS channel)."""
    return f"fcs/{surface}-cmd-rad"


THRUST_PROPERTY = "external_reactions/thrust/magnitude"  # [lbf] along body +x


def aircraft_xml(ac: Aircraft) -> str:
    """The JSBSim aircraft definition of ``ac`` as text (see the module docstring)."""
    a = ac.aero
    rho_slug = ac.rho / SLUG_FT3
    g_ft = ac.g / FT
    R_ft = PLANET_RADIUS / FT
    GM = g_ft * R_ft**2  # [ft^3/s^2]: g at zero altitude equals the aircraft file's g
    out = []
    w = out.append
    w('<?xml version="1.0"?>\n')
    w(f'<fdm_config name="{ac.name}" version="2.0" release="BETA">\n')
    w("  <!-- Written by emmae export jsbsim from the aircraft file "
      f"{escape(ac.source)} (sha256 {ac.digest or 'n/a'}).  Do not edit: export it again. -->\n")
    w("  <fileheader>\n    <author>emmae</author>\n"
      f"    <description>{escape(ac.description or ac.name)}</description>\n  </fileheader>\n\n")

    w("  <!-- Reference geometry.  All reference points at the structural origin: the CG, the\n"
      "       aerodynamic reference point (moments are about the CG, as in emmae) and the visual\n"
      "       reference point (latitude, longitude and altitude are those of the CG). -->\n")
    w("  <metrics>\n")
    w(f'    <wingarea unit="M2">{_num(ac.S)}</wingarea>      <!-- S, geometry.S -->\n')
    w(f'    <wingspan unit="M">{_num(ac.b)}</wingspan>       <!-- b, reference length of roll and yaw (C_l, C_n, p~, r~) -->\n')
    w(f'    <chord unit="M">{_num(ac.c)}</chord>             <!-- c, reference length of pitch (C_m, q~) -->\n')
    w('    <htailarea unit="M2">0</htailarea>\n    <htailarm unit="M">0</htailarm>\n')
    w('    <vtailarea unit="M2">0</vtailarea>\n    <vtailarm unit="M">0</vtailarm>\n')
    for point in ("AERORP", "EYEPOINT", "VRP"):
        w(f'    <location name="{point}" unit="M"><x>0</x><y>0</y><z>0</z></location>\n')
    w("  </metrics>\n\n")

    w("  <!-- JSBSim's inertia tensor is [[ixx, -ixy, ixz], [-ixy, iyy, -iyz], [ixz, -iyz, izz]]\n"
      "       (FGMassBalance): its (1,3) element is <ixz> itself, the same element as emmae's\n"
      "       inertia matrix [[Ixx, 0, Ixz], [0, Iyy, 0], [Ixz, 0, Izz]], so mass.Ixz goes in as it is. -->\n")
    w("  <mass_balance>\n")
    w(f'    <ixx unit="KG*M2">{_num(ac.inertia[0, 0])}</ixx>\n')
    w(f'    <iyy unit="KG*M2">{_num(ac.inertia[1, 1])}</iyy>\n')
    w(f'    <izz unit="KG*M2">{_num(ac.inertia[2, 2])}</izz>\n')
    w('    <ixy unit="KG*M2">0</ixy>\n')
    w(f'    <ixz unit="KG*M2">{_num(ac.inertia[0, 2])}</ixz>\n')
    w('    <iyz unit="KG*M2">0</iyz>\n')
    w(f'    <emptywt unit="KG">{_num(ac.m)}</emptywt>\n')
    w('    <location name="CG" unit="M"><x>0</x><y>0</y><z>0</z></location>\n')
    w("  </mass_balance>\n\n")

    w("  <!-- Spherical planet that does not rotate: no Coriolis or centripetal terms, which\n"
      "       emmae's flat-earth equations do not have.  GM = g R^2 gives the aircraft file's g\n"
      f"       ({_num(ac.g)} m/s^2) at zero altitude, g (1 - 2 h / R) above it.  The plant selects\n"
      "       the standard (central) gravity model, simulation/gravity-model = 0. -->\n")
    w('  <planet name="emmae-sphere">\n')
    w(f'    <equatorial_radius unit="M">{_num(PLANET_RADIUS)}</equatorial_radius>\n')
    w(f'    <polar_radius unit="M">{_num(PLANET_RADIUS)}</polar_radius>\n')
    w('    <rotation_rate unit="RAD/SEC">0</rotation_rate>\n')
    w(f'    <GM unit="FT3/SEC2">{_num(GM)}</GM>             <!-- g [ft/s^2] x R^2 [ft^2] -->\n')
    w("    <J2>0</J2>\n  </planet>\n\n")

    w("  <!-- Minimal ground contact so that JSBSim has something to stand on; the aircraft is\n"
      "       flown in the air only: the run stops, as on emmae's plant, when the CG reaches the\n"
      "       ground (the contact points are at the CG's height, so they touch then too).  Locations\n"
      "       are in JSBSim's structural frame (x aft, y right, z up): a nose point 1 m ahead, two 1 m out. -->\n")
    w("  <ground_reactions>\n")
    for name, (x, y) in {"nose": (-1.0, 0.0), "left": (0.5, -1.0), "right": (0.5, 1.0)}.items():
        w(f'    <contact type="STRUCTURE" name="{name}">\n'
          f'      <location unit="M"><x>{x}</x><y>{y}</y><z>0</z></location>\n'
          "      <static_friction>0.8</static_friction>\n      <dynamic_friction>0.5</dynamic_friction>\n"
          f'      <spring_coeff unit="N/M">{_num(20 * ac.m * ac.g)}</spring_coeff>\n'
          f'      <damping_coeff unit="N/M/SEC">{_num(4 * ac.m)}</damping_coeff>\n'
          "    </contact>\n")
    w("  </ground_reactions>\n\n")

    w("  <!-- Thrust: throttle x propulsion.thrust_max with a first-order lag (propulsion.tau), computed\n"
      "       by emmae and written here [lbf = N / 4.4482216152605] every step, along body +x through the CG.\n"
      "       In the BODY frame JSBSim's direction is in body axes (x forward). -->\n")
    w("  <external_reactions>\n")
    w('    <force name="thrust" frame="BODY" unit="LBS">\n'
      '      <location unit="M"><x>0</x><y>0</y><z>0</z></location>\n'
      "      <direction><x>1</x><y>0</y><z>0</z></direction>\n"
      "    </force>\n")
    w("  </external_reactions>\n\n")

    w("  <propulsion/>\n\n")

    w("  <!-- One channel per surface: the true deflection [rad] set by emmae's servo model\n"
      "       (lag, rate and position limits, faults) goes straight through.  Positive deflections\n"
      "       are those of the aircraft file: each one produces the moment of the sign of its\n"
      "       coefficient below. -->\n")
    w('  <flight_control name="emmae surfaces">\n')
    w("    <!-- emmae's rotational gusts (the air's angular velocity in body axes [rad/s]), written by\n"
      "         the plant each step; the rate terms below use the rates relative to the air. -->\n")
    for axis in "pqr":
        w(f'    <property value="0">{gust_rate_property(axis)}</property>\n')
    for s in ac.surfaces:
        w(f'    <channel name="{s}">\n'
          f'      <pure_gain name="{s}-position">\n'
          f"        <input>{command_property(s)}</input>\n"
          "        <gain>1</gain>\n"
          f"        <output>{surface_property(s)}</output>\n"
          "      </pure_gain>\n"
          "    </channel>\n")
    w("  </flight_control>\n\n")

    w("  <aerodynamics>\n")
    w("    <!-- qbar = 0.5 rho V^2 [lbf/ft^2] with the aircraft file's constant density\n"
      f"         rho = {_num(ac.rho)} kg/m^3 = {_num(rho_slug)} slug/ft^3 (kg/m^3 / 515.3788), V = true\n"
      "         airspeed (relative to the wind) [ft/s]. -->\n")
    w('    <function name="aero/emmae/qbar-psf">\n'
      "      <product>\n"
      f"        <value>{_num(0.5 * rho_slug)}</value>\n"
      "        <property>velocities/vt-fps</property>\n"
      "        <property>velocities/vt-fps</property>\n"
      "      </product>\n"
      "    </function>\n\n")
    w("    <!-- Body rates relative to the air [rad/s]: JSBSim's aero rates (its own rotational turbulence\n"
      "         removed) minus emmae's rotational gusts, as models/aero.py's rate-damping terms. -->\n")
    for axis in "pqr":
        w(f'    <function name="aero/emmae/{axis}-air-rad_sec">\n'
          "      <difference>\n"
          f"        <property>velocities/{axis}-aero-rad_sec</property>\n"
          f"        <property>{gust_rate_property(axis)}</property>\n"
          "      </difference>\n"
          "    </function>\n")
    w("\n")

    # ---- forces: wind axes --------------------------------------------------------------------
    def surface_forces(coef: str, axis: str, sign: int):
        """The surfaces' force terms of one wind axis (JSBSim's DRAG and LIFT are -CX and -CZ)."""
        for s, v in ac.surfaces.items():
            if getattr(v, coef) != 0:
                w(_function(f"aero/force/{axis}_{s}", f"{'-' if sign < 0 else ''}{coef} {s}",
                            _QS + [_num(sign * getattr(v, coef)), surface_property(s)]))

    w("    <!-- DRAG = -qbar S CX, CX = CX1 + CX2 alpha + CX3 alpha^2 + CX4 beta^2 (CX along the air-relative\n"
      "         velocity, negative is drag; JSBSim's DRAG is positive backwards). -->\n")
    w('    <axis name="DRAG">\n')
    w(_function("aero/force/drag_0", "-CX1", _QS + [_num(-a["CX1"])]))
    w(_function("aero/force/drag_alpha", "-CX2 alpha", _QS + [_num(-a["CX2"]), _ALPHA]))
    w(_function("aero/force/drag_alpha2", "-CX3 alpha^2", _QS + [_num(-a["CX3"]), _ALPHA, _ALPHA]))
    w(_function("aero/force/drag_beta2", "-CX4 beta^2", _QS + [_num(-a["CX4"]), _BETA, _BETA]))
    surface_forces("CX", "drag", -1)
    w("    </axis>\n\n")
    w("    <!-- SIDE = qbar S CY, CY = CY1 beta (along the wind frame's y axis; JSBSim does not change its sign). -->\n")
    w('    <axis name="SIDE">\n')
    w(_function("aero/force/side_beta", "CY1 beta", _QS + [_num(a["CY1"]), _BETA]))
    surface_forces("CY", "side", 1)
    w("    </axis>\n\n")
    w("    <!-- LIFT = -qbar S CZ, CZ = CZ1 + CZ2 alpha (CZ along the wind frame's z axis, negative is lift;\n"
      "         JSBSim's LIFT is positive up). -->\n")
    w('    <axis name="LIFT">\n')
    w(_function("aero/force/lift_0", "-CZ1", _QS + [_num(-a["CZ1"])]))
    w(_function("aero/force/lift_alpha", "-CZ2 alpha", _QS + [_num(-a["CZ2"]), _ALPHA]))
    surface_forces("CZ", "lift", -1)
    w("    </axis>\n\n")

    # ---- moments: body axes, Eqs. (5)-(7) ----------------------------------------------------
    def moment_axis(axis: str, prefix: str, ref: str, ref_name: str, terms):
        w(f'    <axis name="{axis}">\n')
        for name, coef, extra, text in terms:
            w(_function(f"aero/moment/{axis.lower()}_{name}", f"{prefix}_{name}{text}",
                        _QS + [ref, _num(coef)] + extra))
        w("    </axis>\n\n")

    w("    <!-- ROLL = L = qbar S b C_l (emmae's CL_*), about body +x (forward): positive rolls right.\n"
      "         C_l = sum CL_s delta_s + CL_p p~ + CL_r r~ + CL_beta beta, p~ = b p / (2V) = aero/bi2vel x p. -->\n")
    moment_axis("ROLL", "CL", "metrics/bw-ft", "b",
                [(s, v.CL, [surface_property(s)], f" {s}") for s, v in ac.surfaces.items()]
                + [("p", a["CL_p"], _PH, " p~"), ("r", a["CL_r"], _RH, " r~"), ("beta", a["CL_beta"], [_BETA], " beta")])
    w("    <!-- PITCH = M = qbar S c C_m (emmae's CM_*), about body +y (right): positive pitches nose up.\n"
      "         C_m = CM_0 + sum CM_s delta_s + CM_q q~ + CM_alpha alpha, q~ = c q / (2V) = aero/ci2vel x q. -->\n")
    moment_axis("PITCH", "CM", "metrics/cbarw-ft", "c",
                [("0", a["CM_0"], [], "")]
                + [(s, v.CM, [surface_property(s)], f" {s}") for s, v in ac.surfaces.items()]
                + [("q", a["CM_q"], _QH, " q~"), ("alpha", a["CM_alpha"], [_ALPHA], " alpha")])
    w("    <!-- YAW = N = qbar S b C_n (emmae's CN_*), about body +z (down): positive yaws nose right.\n"
      "         C_n = sum CN_s delta_s + CN_p p~ + CN_r r~ + CN_beta beta. -->\n")
    moment_axis("YAW", "CN", "metrics/bw-ft", "b",
                [(s, v.CN, [surface_property(s)], f" {s}") for s, v in ac.surfaces.items()]
                + [("p", a["CN_p"], _PH, " p~"), ("r", a["CN_r"], _RH, " r~"), ("beta", a["CN_beta"], [_BETA], " beta")])
    w("  </aerodynamics>\n")
    w("</fdm_config>\n")
    return "".join(out)


def export_jsbsim(ac: Aircraft, out_dir) -> Path:
    """Write ``<out_dir>/aircraft/<name>/<name>.xml`` (JSBSim's root-directory layout).

    Parameters
    ----------
    ac : Aircraft
    out_dir : str or Path
        JSBSim root directory to write into (created if missing); pass it to
        ``jsbsim.FGFDMExec(root_dir=...)`` and load the model by ``ac.name``.

    Returns
    -------
    Path
        The aircraft file written.

    Raises
    ------
    JsbsimExportError
        ``out_dir`` exists and is not a directory.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise JsbsimExportError(f"--out {out}: exists and is not a directory")
    path = out / "aircraft" / ac.name / f"{ac.name}.xml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(aircraft_xml(ac), encoding="utf-8")
    return path

