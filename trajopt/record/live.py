"""Live streaming: the states a planner reports while it runs, sent to a viewer at once.

Planners report states through :meth:`trajopt.core.progress.Progress.report` (the contract is in
docs/architecture.md, "Step states"); :func:`trajopt.solve` hands them to an ``on_step``
hook. :class:`LiveRecorder` is such a hook: it logs each state to the same entity paths the
final recording uses (``<method>/vehicles/<i>``, ``<method>/spacecraft/<i>`` ...) at the
state's time on ``sim_time``, so the final result, logged into the same recording
afterwards, completes what was watched live.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from urllib.parse import urlsplit

import numpy as np
import rerun as rr

from trajopt import families
from trajopt.core.progress import StepState
from trajopt.models.problem import Problem
from trajopt.record.scene import (
    TRAIL_VERTICES,
    RecordingError,
    entity,
    pad3,
    set_time,
    trail_strip,
)

#: A live trail is re-sent every this many reported states (a strip costs O(length)).
LIVE_TRAIL_EVERY = 10


def check_listening(url: str, timeout: float) -> None:
    """Raise :class:`~trajopt.record.RecordingError` unless something accepts TCP
    connections at the host and port of the gRPC ``url``."""
    parts = urlsplit(url)
    host = parts.hostname or "127.0.0.1"
    try:
        port = parts.port or 9876
    except ValueError as e:
        raise RecordingError(f"bad viewer URL '{url}': {e}") from e
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as e:
        raise RecordingError(
            f"no Rerun viewer is listening at {url} ({e.strerror or e}); start one with "
            f"`rerun` (or `rerun --serve-grpc` on a machine without a display), or set "
            f"$TRAJOPT_RERUN_URL to its address") from e


class LiveRecorder:
    """An ``on_step`` hook that logs every reported state into ``rec`` as it arrives.

    Parameters
    ----------
    problem
        The problem being solved; its static scene (vehicle looks, goals, obstacles, the
        sphere, spacecraft) is logged under a method's root before that method's first state.
    rec
        The recording to log into (a gRPC stream for ``--stream``; any sink works).
    log_scene
        ``log_scene(rec, root, problem)``: logs the problem's static scene
        (:func:`trajopt.record.log_scene`, which dispatches to the family's recorder).

    Understood state values: ``x`` (n, d) metres, or ``q`` (n, 4) scalar-last; other
    values are ignored here (the final recording has them).
    """

    def __init__(self, problem: Problem, rec: rr.RecordingStream,
                 log_scene: Callable[[rr.RecordingStream, str, Problem], None]) -> None:
        self.problem = problem
        self.rec = rec
        self.log_scene = log_scene
        self._history: dict[str, list[np.ndarray]] = {}
        self.count = 0  #: states logged so far

    def _begin(self, root: str) -> None:
        self._history[root] = []
        self.log_scene(self.rec, root, self.problem)

    def __call__(self, state: StepState) -> None:
        root = state.method or "live"
        if root not in self._history:
            self._begin(root)
        set_time(self.rec, state.t)
        if "x" in state.values:
            self._positions(root, np.asarray(state.values["x"], float))
        elif "q" in state.values:
            from trajopt.record.attitudes import log_frames_at

            log_frames_at(self.rec, root, self.problem, np.asarray(state.values["q"], float))
        self.count += 1

    def _positions(self, root: str, x: np.ndarray) -> None:
        from trajopt.record.positions import log_vehicles_at

        _, _, radii, safety = families.of(self.problem).initial_state(self.problem)
        x3 = pad3(x)
        log_vehicles_at(self.rec, root, x3, radii, safety)
        hist = self._history[root]
        hist.append(x3)
        if (len(hist) - 1) % LIVE_TRAIL_EVERY == 0:
            path = np.array(hist)
            for i in range(x3.shape[0]):
                self.rec.log(entity(root, "vehicles", i, "trail"), rr.LineStrips3D(
                    [trail_strip(path[:, i], len(hist) - 1, TRAIL_VERTICES)]))
