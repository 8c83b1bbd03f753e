"""Rerun recordings of results: files (``--record out.rrd``) and live streams (``--stream``).

The library never touches Rerun's global recording: every recording is an explicit
:class:`rerun.RecordingStream` made by :func:`new_recording`. One entity tree per method
(``/<method>/...``), one simulation timeline (``sim_time``, seconds), static things logged
static; the family modules (:mod:`.positions`, :mod:`.attitudes`, :mod:`.sphere`,
:mod:`.tracking`) have one ``log_...`` function per kind of thing, and each declares its
:class:`FamilyRecorder` (result and scene) with :func:`register`, which
:func:`recorder_for` finds by the family's name.
See docs/recordings.md.

Python use::

    from trajopt import record
    record.record_results([result], path="out.rrd")          # a file
    rec = record.new_recording()                               # or your own stream
    rec.save("x.rrd"); record.log_result(rec, result)
"""

from __future__ import annotations

import os
import uuid
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from trajopt.core.errors import ProblemError
from trajopt.core.outputs import check_output_file
from trajopt.metrics import units_for
from trajopt.models.problem import Problem
from trajopt.models.result import Result, write_whole
from trajopt.record.layout import blueprint
from trajopt.record.recorders import (
    RECORDERS,
    FamilyLogger,
    FamilyRecorder,
    SceneLogger,
    recorder_for,
    register,
    unregister,
)
from trajopt.record.scene import TIMELINE, RecordingError, entity

#: Application id of every trajopt recording (the viewer groups recordings by it).
APP_ID = "trajopt"
#: Environment variable with the gRPC URL of the viewer ``--stream`` sends to.
STREAM_URL_ENV = "TRAJOPT_RERUN_URL"
#: Where a viewer started with plain ``rerun`` listens.
DEFAULT_STREAM_URL = "rerun+http://127.0.0.1:9876/proxy"
#: Seconds to wait for a viewer's port to answer before giving up on streaming.
CONNECT_TIMEOUT_S = 2.0
#: Seconds a final flush may take (a file, or a stream to a live viewer).
FLUSH_TIMEOUT_S = 30.0

__all__ = [
    "APP_ID", "RECORDERS", "TIMELINE", "FamilyLogger", "FamilyRecorder", "RecordingError",
    "SceneLogger", "blueprint", "live_hook", "log_result", "new_recording", "record_results",
    "recorder_for", "register", "stream_url", "unregister",
]


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A fresh, explicit recording stream (no sink yet), timeline ``sim_time`` only.

    Wall-clock and tick timelines are switched off, so the recording is a pure function of
    the logged results.
    """
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or uuid.uuid4().hex)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def log_scene(rec: rr.RecordingStream, root: str, problem: Problem) -> None:
    """The static scene of ``problem`` under ``/<root>`` before any result exists (what a
    live stream shows first): obstacles, goals, the vehicles' looks, the sphere ..."""
    from trajopt.record import positions

    rec.log(entity(root), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    recorder = recorder_for(problem.family)
    scene = recorder.log_scene if recorder and recorder.log_scene else positions.log_scene
    scene(rec, root, problem)


def log_generic(rec: rr.RecordingStream, result: Result, root: str) -> None:
    """A result of a family without its own recorder: positions ``x`` as vehicles with
    trails, or attitudes ``q`` as moving frames."""
    from trajopt.record import attitudes, positions

    if result.x is not None:
        positions.log_positions_result(rec, result, root)
    elif result.q is not None:
        attitudes.log_frames(rec, root, np.asarray(result.t, float), np.asarray(result.q, float))


def summary_markdown(result: Result) -> str:
    """The judged summary (and the planner's message) as a Markdown table."""
    units = units_for(result.problem.family, result.problem)
    lines = [f"# {result.problem.name}: {result.method}", "", "| field | value | unit |",
             "|---|---|---|"]
    for k, v in result.summary.items():
        if v not in (None, ""):
            value = f"{v:.6g}" if isinstance(v, float) else f"{v}"
            lines.append(f"| {k} | {value} | {units.get(k, '')} |")
    return "\n".join(lines) + "\n"


def log_result(rec: rr.RecordingStream, result: Result, root: str | None = None) -> None:
    """Log one result under ``/<root>`` (default: the method's name) into ``rec``.

    Dispatches on ``result.problem.family`` to the family's recorder (:func:`recorder_for`);
    a family without one gets :func:`log_generic`. The summary goes to ``<root>/summary``
    (static Markdown).
    """
    root = root or result.method
    rec.log(entity(root, "summary"), rr.TextDocument(summary_markdown(result),
                                                     media_type=rr.MediaType.MARKDOWN),
            static=True)
    rec.log(entity(root), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    recorder = recorder_for(result.problem.family)
    (recorder.log_result if recorder else log_generic)(rec, result, root)


def _roots(results: Sequence[Result]) -> list[str]:
    """One entity root per result: the method name, made unique (``relax``, ``relax_2``)."""
    out: list[str] = []
    for r in results:
        name, i = r.method or "result", 2
        while name in out:
            name, i = f"{r.method}_{i}", i + 1
        out.append(name)
    return out


def log_results(rec: rr.RecordingStream, results: Sequence[Result]) -> list[str]:
    """Log every result into ``rec`` under its own root; returns the roots."""
    roots = _roots(results)
    for r, root in zip(results, roots, strict=True):
        log_result(rec, r, root)
    return roots


def write_recording(results: Sequence[Result], path: str | Path) -> Path:
    """Write ``results`` into the ``.rrd`` file ``path`` (whole, or not at all).

    The file is written beside the target and moved into place once Rerun has finalised
    it, so a failed recording never leaves half a file under the requested name. Its
    folder must exist (no folder is made for it).
    """
    path = Path(path)
    try:
        check_output_file(path, "path")  # its folder exists, it is not a folder, ...
    except ProblemError as e:
        raise RecordingError(str(e)) from e

    def write(tmp: Path) -> None:
        rec = new_recording()
        rec.save(tmp, default_blueprint=blueprint(results, _roots(results)))
        rec.send_recording_name(results[0].problem.name)
        log_results(rec, results)
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        rec.disconnect()  # finalises the file (footer, manifest)

    return write_whole(path, write)


def stream_url(url: str | None = None) -> str:
    """The viewer URL to stream to: ``url``, else ``$TRAJOPT_RERUN_URL``, else Rerun's
    default (a viewer started with plain ``rerun``)."""
    return url or os.environ.get(STREAM_URL_ENV) or DEFAULT_STREAM_URL


def connect(url: str | None = None, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording streaming to the viewer at :func:`stream_url` (``url``).

    Raises
    ------
    RecordingError
        When nothing listens there (Rerun itself would block for seconds per message).
    """
    from trajopt.record.live import check_listening

    url = stream_url(url)
    check_listening(url, CONNECT_TIMEOUT_S)
    rec = new_recording(recording_id)
    rec.connect_grpc(url)
    return rec


#: Live sessions opened by :func:`live_hook`, by problem (so the final result joins them).
_SESSIONS: weakref.WeakKeyDictionary[Problem, rr.RecordingStream] = weakref.WeakKeyDictionary()


def live_hook(problem: Problem, url: str | None = None,
              rec: rr.RecordingStream | None = None) -> Callable:
    """A step hook (``trajopt.solve(..., on_step=hook)``) that streams every state the
    planner reports to a viewer while the solve runs.

    Parameters
    ----------
    problem
        What is being solved (its static scene is sent before the first state).
    url
        Viewer gRPC URL (see :func:`stream_url`); ignored when ``rec`` is given.
    rec
        An existing recording to log into instead (any sink: file, memory, gRPC).

    A later :func:`record_results` with ``stream=True`` for the same problem sends the
    final results into this same recording, so the viewer shows one recording.
    """
    from trajopt.record.live import LiveRecorder

    rec = rec if rec is not None else connect(url)
    _SESSIONS[problem] = rec
    return LiveRecorder(problem, rec, log_scene)


def record_results(results: list[Result], path: str | None = None, stream: bool = False, *,
                   url: str | None = None) -> None:
    """Record ``results`` (one problem; one or several methods) for Rerun.

    Parameters
    ----------
    results
        Evaluated results of one problem (``trajopt.solve`` / ``trajopt.compare``).
    path
        Write an ``.rrd`` file there (``--record``).
    stream
        Send the recording to a running viewer (``--stream``); joins the live session of
        :func:`live_hook` when the solve streamed its steps.
    url
        Viewer URL for ``stream`` (see :func:`stream_url`).
    """
    if not results:
        raise RecordingError("nothing to record: no results")
    if path:
        try:
            write_recording(results, path)
        except OSError as e:
            raise RecordingError(f"cannot write the recording {path}: {e}") from e
    if stream:
        rec = _SESSIONS.get(results[0].problem) or connect(url)
        rec.send_blueprint(blueprint(results, _roots(results)))
        rec.send_recording_name(results[0].problem.name)
        log_results(rec, results)
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
