"""Made-up aircraft of 3 and 8 surfaces (the paper aircraft's airframe, other surface sets)."""
import copy

from emmae.models import aircraft_from_dict, load_aircraft


def surface(CL=0.0, CM=0.0, CN=0.0, trim=False, limit_deg=20.0, description=""):
    d = {"min_deg": -limit_deg, "max_deg": limit_deg, "rate_deg_s": 300.0, "tau": 0.02, "CL": CL, "CM": CM, "CN": CN}
    if trim:
        d["trim"] = True
    if description:
        d["description"] = description
    return d


#: Surface sets by count: one aileron, one elevator, one rudder; or flaperons, ailerons, elevators and split rudders.
SURFACE_SETS = {
    3: {"ail": surface(CL=0.06, CN=0.003, description="aileron (one servo, both sides)"),
        "elev": surface(CM=0.5, trim=True, description="elevator"),
        "rud": surface(CL=-0.004, CN=-0.08, limit_deg=25.0, description="rudder")},
    8: {"fl1": surface(CL=0.02, CM=0.01), "fl2": surface(CL=-0.02, CM=0.01),
        "a1": surface(CL=0.03, CM=0.03), "a2": surface(CL=-0.03, CM=0.03),
        "e1": surface(CL=0.004, CM=0.27, trim=True), "e2": surface(CL=-0.004, CM=0.27, trim=True),
        "r1": surface(CL=-0.002, CN=-0.045, limit_deg=25.0), "r2": surface(CL=-0.002, CN=-0.04, limit_deg=25.0)},
}


def made_up_raw(n: int) -> dict:
    raw = copy.deepcopy(dict(load_aircraft().raw))
    raw["name"] = {3: "tri_uav", 8: "octo_uav"}[n]
    raw["description"] = f"made-up aircraft with {n} surfaces (tests)"
    raw["surfaces"] = copy.deepcopy(SURFACE_SETS[n])
    return raw


def made_up(n: int):
    raw = made_up_raw(n)
    return aircraft_from_dict(raw, source=f"{raw['name']}.toml")
