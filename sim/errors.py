"""Typed errors of the simulation package."""
from emmae.models.errors import ConfigurationError, EmmaeError


class SimulationError(EmmaeError, RuntimeError):
    """The simulation cannot go on (documented stop); ``reason`` names the kind of stop
    (``SimResult.stop_reason``, ``metrics.json``'s ``stop_reason``)."""

    reason = "error"


class AirspeedTooLowError(SimulationError):
    """True airspeed fell below the simulation's minimum: the aerodynamic model is meaningless there."""

    reason = "airspeed"


class AttitudeLimitError(SimulationError):
    """Pitch angle reached the Euler-angle singularity guard."""

    reason = "attitude"


class GroundContactError(SimulationError):
    """The aircraft reached the ground (altitude 0 m, the scenario's altitudes are above ground)."""

    reason = "ground"


class NonFiniteStateError(SimulationError):
    """The plant's state stopped being finite."""

    reason = "non-finite"


class FaultScheduleError(ConfigurationError):
    """A fault schedule names an unknown surface, a negative duration or contradictory faults."""


class ScenarioFileError(ConfigurationError):
    """A scenario file is malformed; ``key`` names the bad key."""

    def __init__(self, key: str, message: str, source: str = "<scenario>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")


class CampaignFileError(ConfigurationError):
    """A campaign file is malformed; ``key`` names the bad key."""

    def __init__(self, key: str, message: str, source: str = "<campaign>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")


class CampaignError(EmmaeError, RuntimeError):
    """A campaign cannot start or go on: the output path, the scheduler or earlier results are unusable."""


class JsbsimUnavailableError(SimulationError):
    """The JSBSim plant was asked for but the jsbsim package is not installed (``pip install "emmae[jsbsim]"``)."""


class JsbsimModelError(SimulationError):
    """JSBSim refused the exported aircraft or its initial conditions."""
