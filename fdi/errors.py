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
