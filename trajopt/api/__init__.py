"""The public Python API: load a problem, check it, solve it, compare its methods, fly
its plan (:func:`track`).

The one way through for the ``trajopt`` command and the sweep (tests/test_architecture.py,
``test_the_front_goes_through_the_api``): what they need of the layers below is here,
called (:func:`check`, :func:`solve`, :func:`compare`, :func:`track`) or named
(:func:`load`, :class:`Method`, :class:`Problem`, :func:`units_for`, :data:`NO_UNIT`).
The work is in two private modules: ``_solve`` (check, solve, compare) and ``_track``
(check_track, track).
"""

from __future__ import annotations

from trajopt.api._solve import (
    Checked,
    check,
    compare,
    default_method,
    failed,
    method,
    methods,
    score_in_objectives,
    solve,
)
from trajopt.api._track import (
    BODY_FAMILIES,
    TRACK_AIRFRAMES,
    TRACK_ENGINES,
    TRACK_METHOD,
    TRACK_OPTIONS,
    Flight,
    Spelling,
    check_track,
    keyword,
    track,
)
from trajopt.io.loader import load
from trajopt.metrics import NO_UNIT, units_for
from trajopt.models.problem import Problem
from trajopt.planners import Method

__all__ = [
    "BODY_FAMILIES", "NO_UNIT", "TRACK_AIRFRAMES", "TRACK_ENGINES", "TRACK_METHOD",
    "TRACK_OPTIONS", "Checked", "Flight", "Method", "Problem", "Spelling", "check",
    "check_track", "compare", "default_method", "failed", "keyword", "load", "method",
    "methods", "score_in_objectives", "solve", "track", "units_for",
]
