"""Symbolic truth: aircraft parameters, the reduced filter model, the 6-DOF model
and the fault hypotheses, all written once in CasADi."""
from .aircraft import (
    BUILTIN_AIRCRAFT, MAX_SURFACES, MIN_SURFACES, Aircraft, AircraftFileError, Surface, SurfaceLimits, aircraft_from_dict,
    load_aircraft, null_space_basis,
)
from .hypotheses import (
    NO_FAULT, AugmentedModel, Hypothesis, HypothesisError, augment, emmae_hypotheses,
    loss_of_effectiveness, mmae_hypotheses, second_fault, second_fault_hypotheses, single_fault,
)
from .layout import (
    AIRDATA, FILTER_STATE, GUST_RATES, GUST_STATE, MEASUREMENT, MEASUREMENT_SETS, SIXDOF_STATE, VANELESS_MEASUREMENT, SURFACES, THRUST, VIRTUAL_CONTROL, WIND, Layout, LayoutError,
)
from .reduced import DRYDEN_SPAN_FACTORS, ReducedModel, gust_time_constants, measurement_model, reduced_dynamics, state_from_measurement
from .sixdof import SixDofModel, air_data, ned_velocity, sixdof_dynamics
from .trim import Trim, TrimError, trim_straight_level

__all__ = [n for n in dir() if not n.startswith("_")]
