"""The root of every typed error emmae raises.

``except EmmaeError`` catches all of them (the command line turns them into one
line on stderr).  Errors in what the user configured (an aircraft, scenario,
settings or log file, a request out of range) also subclass ``ValueError``
through :class:`ConfigurationError`; run-time conditions subclass
``RuntimeError``.
"""
from __future__ import annotations


class EmmaeError(Exception):
    """Base class of every typed emmae error."""


class ConfigurationError(EmmaeError, ValueError):
    """Something the user gave is malformed or out of range."""
