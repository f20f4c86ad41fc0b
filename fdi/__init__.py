"""EMMAE fault detection and isolation (Secs. III-X of the paper)."""
from .bank import FilterBank
from .errors import (FdiError, FdiSettingsError, LogChannelError, LogFormatError, LogMapError, MeasurementError,
                     TimeOrderError)
from .settings import FdiSettings, SecondStageSettings, SupervisorSettings
from .system import EmmaeFdi, FdiEvent
from .compiled import CompiledFdi

__all__ = ["CompiledFdi", "EmmaeFdi", "FdiError", "FdiEvent", "FdiSettings", "FdiSettingsError", "FilterBank",
           "LogChannelError", "LogFormatError", "LogMapError", "MeasurementError", "SecondStageSettings",
           "SupervisorSettings", "TimeOrderError"]
