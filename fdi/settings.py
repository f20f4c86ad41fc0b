"""Tuning and logic settings of the EMMAE FDI system.

Declared once, with units, ranges and paper references, in
:mod:`emmae.codegen.fdi_settings` (the generated step takes them as one
vector); re-exported here for the FDI's users.
"""
from emmae.codegen.fdi_settings import (  # noqa: F401
    FdiSettings, FdiSettingsError, SecondStageSettings, SettingField, SupervisorSettings, schema, settings_markdown,
)
