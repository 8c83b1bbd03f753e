"""Unit conversion at the problem-file boundary. Inside the code everything is SI:
metres, radians, seconds."""

from __future__ import annotations

import math

#: Length units a problem file may use, and their size in metres.
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "km": 1e3, "nmi": 1852.0, "ft": 0.3048}
#: Angle units a problem file may use, and their size in radians.
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
#: Time units a problem file may use, and their size in seconds.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "min": 60.0}

UNIT_KINDS = {"length": LENGTH_UNITS, "angle": ANGLE_UNITS, "time": TIME_UNITS}
DEFAULT_UNITS = {"length": "m", "angle": "deg", "time": "s"}
