"""Problem families. Each module ``trajopt.families.<family>`` defines the family's
:class:`~trajopt.models.problem.Problem` subclass and ``parse(reader, common) -> Problem``,
which :func:`trajopt.io.loader.load` calls for files with ``family = "<family>"``."""

from __future__ import annotations

import numpy as np


def initial_states(problem) -> tuple[np.ndarray, str, np.ndarray | None, np.ndarray | None]:
    """(initial states, "x" or "q", radii, safety radii) of any problem, for results of
    failed solves. Families expose ``starts`` (positions) or ``q0`` (attitudes)."""
    if hasattr(problem, "q0"):
        return np.asarray(problem.q0), "q", None, None
    radii = getattr(problem, "radii", None)
    safety = getattr(problem, "safety_radii", None)
    return np.asarray(problem.starts), "x", radii, safety
