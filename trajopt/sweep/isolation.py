"""One run of a sweep, isolated (docs/sweeps.md, "Isolation"): an ordinary solve in a
forked child process, so that a per-run time limit can stop a hang and a crash takes down
only that run; its result folder is written whole
(:meth:`trajopt.models.result.Result.save`) whatever happened.
"""

from __future__ import annotations

import json
import os
import select
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trajopt import api
from trajopt.models.result import Result
from trajopt.sweep.schema import DEFAULT_TIME_LIMIT_S, Run

#: Least grace between a run's time limit and the kill of its process, seconds.
KILL_GRACE_S = 10.0
#: Longest single wait for a run's process, seconds (a longer time limit is waited for in
#: slices: ``select`` cannot take a timeout past the platform's ``time_t``).
SELECT_SLICE_S = 3600.0

#: ``solver(problem, method) -> Result``: what a run calls (default :func:`trajopt.solve`).
Solver = Callable[[Any, str], Result]


def _default_solver(problem: Any, method: str, time_limit_s: float | None = None) -> Result:
    """:func:`trajopt.solve` with the run's time limit as its own budget (the smaller of
    the sweep's and the file's ``[method] time_limit``): a run that uses it up ends
    ``stalled`` with the states computed so far, as ``trajopt solve --time-limit`` does."""
    own = getattr(problem, "time_limit", None)
    budgets = [v for v in (time_limit_s, own) if v is not None]
    return api.solve(problem, method, time_limit=min(budgets) if budgets else None)


def hard_limit(time_limit_s: float) -> float:
    """When a run's process is killed, seconds after its start: the time limit plus a grace
    of a tenth of it (at least :data:`KILL_GRACE_S`) for the solve to stop at its own
    budget and be saved."""
    return time_limit_s + max(KILL_GRACE_S, 0.1 * time_limit_s)


def _problem(run: Run) -> Any:
    """The run's problem, built from its document (:func:`trajopt.api.check`)."""
    return api.check(run.document, [], file=Path(run.file), name=run.problem).problem


def save_failed(run: Run, folder: Path, message: str, wall: float) -> dict[str, Any]:
    """Record a run that produced no result (rejected, raised, timed out, crashed): a
    result folder ``folder`` holding the initial state, status ``error`` and ``message``
    (:func:`trajopt.api.failed`), ``wall`` seconds spent; returns its summary."""
    r = api.failed(_problem(run), run.method, message, wall)
    r.save(folder)
    return r.summary


def _solve_and_save(run: Run, folder: Path, solver: Solver | None,
                    time_limit_s: float | None = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        r = (_default_solver(_problem(run), run.method, time_limit_s) if solver is None
             else solver(_problem(run), run.method))
    except Exception as e:  # a run that raises is recorded, the sweep goes on
        return save_failed(run, folder, f"raised {type(e).__name__}: {e}",
                            time.perf_counter() - t0)
    r.save(folder)
    return r.summary


def _signal_name(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            return f"killed by signal {signal.Signals(sig).name}"
        except ValueError:
            return f"killed by signal {sig}"
    return f"exited with code {os.WEXITSTATUS(status)}"


def _die_with_parent() -> None:
    """In a forked child: be killed when the parent (the worker) dies, so that a run
    orphaned by a killed worker does not race the retry of the same run (Linux; elsewhere
    the orphan finishes its run)."""
    parent = os.getppid()
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(70)


def execute(run: Run, out: str | Path, time_limit_s: float | None = DEFAULT_TIME_LIMIT_S,
            solver: Solver | None = None) -> dict[str, Any]:
    """Execute one run (on a Dask worker, or in this process for a serial sweep) and return
    its summary; its result folder ``out/runs/<key>`` is written whole.

    The solve runs in a forked child process (where ``os.fork`` exists). The default
    solver gets ``time_limit_s`` as its own budget (a run that uses it up ends ``stalled``,
    holding the states computed so far); a run still going at :func:`hard_limit` (a
    planner stuck in native code, or a ``solver`` that ignores the limit) is killed and
    recorded as ``error`` ("timed out"), and one that crashes (a signal, ``os._exit``) is
    recorded with how it died; this process (the worker) goes on. A run that raises is
    recorded with its exception.
    """
    folder = Path(out) / "runs" / run.key
    if run.rejected:
        return save_failed(run, folder, run.rejected, 0.0)
    if not hasattr(os, "fork"):
        return _solve_and_save(run, folder, solver, time_limit_s)
    t0 = time.perf_counter()
    rfd, wfd = os.pipe()
    with warnings.catch_warnings():  # Python >= 3.12 warns about fork in a threaded process
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: solve, save, report the summary, leave without cleanup
        code = 0
        try:
            os.close(rfd)
            _die_with_parent()
            # Ctrl-C reaches the whole process group: the parent (worker or serial sweep)
            # decides, and kills this child if it stops; a run is not an error for it
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            summary = _solve_and_save(run, folder, solver, time_limit_s)
            payload = json.dumps(summary, default=repr).encode()
            view = memoryview(payload)
            while view:
                view = view[os.write(wfd, view):]
        except BaseException:  # noqa: B036  (nothing may escape a forked child)
            code = 70
        finally:
            os._exit(code)
    os.close(wfd)
    chunks: list[bytes] = []
    deadline = None if time_limit_s is None else t0 + hard_limit(time_limit_s)
    timed_out = False
    stop = True  # kill the child unless it finished (timed out, or this process stops)
    try:
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.perf_counter())
            ready, _, _ = select.select([rfd], [], [], None if wait is None
                                        else min(wait, SELECT_SLICE_S))
            if not ready:
                if wait is not None and wait <= SELECT_SLICE_S:
                    timed_out = True
                    break
                continue
            chunk = os.read(rfd, 1 << 16)
            if not chunk:
                stop = False
                break
            chunks.append(chunk)
    finally:
        os.close(rfd)
        if stop:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    wall = time.perf_counter() - t0
    if timed_out:
        return save_failed(run, folder, f"timed out: killed still running "
                            f"{hard_limit(time_limit_s):g} s after its start (the sweep's "
                            f"per-run time limit is {time_limit_s:g} s)", wall)
    if chunks and status == 0:
        return json.loads(b"".join(chunks))
    return save_failed(run, folder, f"the run's process {_signal_name(status)}", wall)
