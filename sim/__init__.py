"""Closed-loop nonlinear 6-DOF simulation: plant, faulty actuators, sensors, Dryden wind, autopilot."""
from .autopilot import Autopilot, AutopilotGains, Guidance, Waypoint
from .errors import AirspeedTooLowError, AttitudeLimitError, FaultScheduleError, ScenarioFileError, SimulationError
from .faults import KINDS, Fault, FaultSchedule
from .plant import Actuators, Plant
from .sensors import Sensors, SensorSettings
from .simulation import COLUMN_INDEX, COLUMNS, SimConfig, SimResult, Simulation, TimeHistory, time_history
from .wind import WindModel, dryden_parameters, dryden_spectra

__all__ = [n for n in dir() if not n.startswith("_")]
