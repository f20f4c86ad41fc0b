"""Typed errors of the FDI package."""


class FdiError(ValueError):
    """Base class of FDI errors."""


class FdiSettingsError(FdiError):
    """A setting is out of range."""


class MeasurementError(FdiError):
    """A measurement or command vector has the wrong size."""


class LogFormatError(FdiError):
    """A flight log cannot be replayed (missing column, bad header, no valid sample)."""
