"""Unit conversions: the one place where degrees meet radians.

Radians and SI are used inside everywhere; degrees appear only at the
user-facing edges (files with ``_deg`` keys, figures, printed output).
"""
from __future__ import annotations

import math

#: Radians per degree: ``angle_rad = angle_deg * DEG``.
DEG = math.pi / 180
#: Degrees per radian: ``angle_deg = angle_rad * RAD``.
RAD = 180 / math.pi
