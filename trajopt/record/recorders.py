"""How each family is recorded: declared :class:`FamilyRecorder` objects in one registry.

A family's module ``trajopt/record/<family>.py`` ends with
``RECORDER = register("<family>", log_result, log_scene)``; :func:`recorder_for` finds it
by the family's name through the one scan of :class:`~trajopt.core.plugins.Registry` over
``trajopt.record`` (a family outside trajopt calls :func:`register` from anywhere). This
module imports no family module, so they can import it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import rerun as rr

from trajopt.core.plugins import Registry
from trajopt.models.problem import Problem
from trajopt.models.result import Result

#: Logs one result of a family under a root: (rec, result, root).
FamilyLogger = Callable[[rr.RecordingStream, Result, str], None]
#: Logs the static scene of a problem under a root: (rec, root, problem).
SceneLogger = Callable[[rr.RecordingStream, str, Problem], None]


@dataclass(frozen=True)
class FamilyRecorder:
    """How a family is recorded: its results, and its static scene before any result
    (None: the positions scene, :func:`trajopt.record.log_scene`)."""

    family: str
    log_result: FamilyLogger
    log_scene: SceneLogger | None = None


#: Every family's recorder, by family name.
RECORDERS: Registry[FamilyRecorder] = Registry("recorder", "trajopt.record",
                                               key=lambda r: r.family)


def register(family: str, log_result: FamilyLogger, log_scene: SceneLogger | None = None
             ) -> FamilyRecorder:
    """Record the results of ``family`` with ``log_result`` and its scene with
    ``log_scene`` (None: the positions scene); returns the :class:`FamilyRecorder`."""
    return RECORDERS.add(FamilyRecorder(family, log_result, log_scene))


def unregister(family: str) -> None:
    """Forget a recorder given to :func:`register` (tests)."""
    RECORDERS.remove(family)


def recorder_for(family: str) -> FamilyRecorder | None:
    """The recorder of ``family``; None when it has none (:func:`trajopt.record.log_result`
    then logs the trajectory generically)."""
    return RECORDERS.get(family)
