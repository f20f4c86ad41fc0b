"""Typed errors of the simulation package."""


class SimulationError(RuntimeError):
    """The simulation cannot go on (documented stop)."""


class AirspeedTooLowError(SimulationError):
    """True airspeed fell below the simulation's minimum: the aerodynamic model is meaningless there."""


class AttitudeLimitError(SimulationError):
    """Pitch angle reached the Euler-angle singularity guard."""


class FaultScheduleError(ValueError):
    """A fault schedule names an unknown surface, a negative duration or contradictory faults."""


class ScenarioFileError(ValueError):
    """A scenario file is malformed; ``key`` names the bad key."""

    def __init__(self, key: str, message: str, source: str = "<scenario>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")


class CampaignFileError(ValueError):
    """A campaign file is malformed; ``key`` names the bad key."""

    def __init__(self, key: str, message: str, source: str = "<campaign>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")


class CampaignError(RuntimeError):
    """A campaign cannot start or go on: the output path, the scheduler or earlier results are unusable."""
