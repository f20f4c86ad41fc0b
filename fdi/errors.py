"""Typed errors of the FDI package."""
from emmae.codegen.fdi_settings import FdiSettingsError as _FdiSettingsError
from emmae.models.errors import ConfigurationError


class FdiError(ConfigurationError):
    """Base class of FDI errors."""


FdiSettingsError = _FdiSettingsError  # declared with the settings schema


class MeasurementError(FdiError):
    """A measurement or command vector has the wrong size."""


class TimeOrderError(MeasurementError):
    """A sample's time stamp is not after the last processed sample's (the sample is skipped and counted)."""


class LogFormatError(FdiError):
    """A flight log cannot be replayed (missing column, bad header, no valid sample)."""


class LogChannelError(LogFormatError):
    """A topic (ULog) or message (DataFlash) or one of its fields named by a log map is not in the log.

    ``channel`` is ``<topic>`` or ``<topic>.<field>`` as the map names it.
    """

    def __init__(self, channel: str, message: str):
        self.channel = channel
        super().__init__(message)


class LogMapError(FdiError):
    """A log map file is malformed; ``key`` is the dotted name of the bad key."""

    def __init__(self, key: str, message: str, source: str = "<map>"):
        self.key = key
        self.source = source
        super().__init__(f"{source}: {key}: {message}")
