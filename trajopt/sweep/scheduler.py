"""Running a sweep's runs (docs/sweeps.md): serially in this process, on a local Dask
cluster or on an existing Dask scheduler, one task per run
(:func:`trajopt.sweep.isolation.execute`), with the progress over runs; then its table.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.core.errors import ProblemError
from trajopt.core.progress import Progress
from trajopt.sweep.folder import check_sweep_folder, write_meta
from trajopt.sweep.isolation import Solver, execute, save_failed
from trajopt.sweep.schema import Run, Sweep
from trajopt.sweep.table import done_runs, row, write_table

#: How long to try to reach a given Dask scheduler, seconds.
CONNECT_TIMEOUT_S = 10
#: Scheduler settings for sweeps (set for the local cluster; give them to a scheduler you
#: start, e.g. as ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1`` and
#: ``DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0``, see docs/sweeps.md).
SCHEDULER_CONFIG = {"distributed.scheduler.allowed-failures": 1,
                    "distributed.scheduler.worker-saturation": 1.0}


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did: the table's rows and how many runs it executed now."""

    rows: list[dict[str, Any]]
    executed: int
    skipped: int
    table: Path


def run_sweep(sweep: Sweep, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, serial: bool = False,
              time_limit_s: float | None = None, retry_errors: bool = False,
              progress: bool = False, solver: Solver | None = None,
              client: Any = None) -> SweepOutcome:
    """Execute the sweep's runs that are not done in ``out`` yet and write its table.

    Parameters
    ----------
    out
        The sweep folder (its layout: :mod:`trajopt.sweep`): new, empty, or this sweep's
        own (:func:`~trajopt.sweep.folder.check_sweep_folder`; another sweep's folder, or
        one holding other files, is a :class:`ProblemError` before any run). Runs whose
        result folder holds a whole result there are skipped (with ``retry_errors``, except
        those recorded as ``error``); an incomplete one
        (:func:`~trajopt.sweep.folder.complete_run`) runs again.
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); default: the sweep
        file's ``scheduler``, else a ``distributed.LocalCluster`` of ``workers`` processes
        (default: the file's ``workers``, else the number of cores) on 127.0.0.1. Its
        workers must see ``out`` at the same path (one machine, or a shared filesystem).
    serial
        Run in this process, one run after another, without Dask.
    time_limit_s
        Per-run limit, seconds (default: the file's ``time_limit_s``).
    progress
        Show the progress over runs on stderr (:class:`trajopt.core.progress.Progress`: a bar
        on a terminal, a line every few seconds elsewhere).
    solver
        ``solver(problem, method) -> Result`` instead of :func:`trajopt.solve` (tests).
    client
        A ``distributed.Client`` to use as is.
    """
    out = Path(out)
    check_sweep_folder(sweep, out)
    out.mkdir(parents=True, exist_ok=True)
    write_meta(sweep, out)  # first: the folder is this sweep's from now on
    (out / "runs").mkdir(exist_ok=True)
    limit = sweep.time_limit_s if time_limit_s is None else time_limit_s
    done = done_runs(sweep, out, retry_errors=retry_errors)
    todo = [r for r in sweep.runs if r.key not in done]
    summaries = dict(done)
    prog = _RunsProgress(enabled=progress, desc=f"sweep {sweep.name}")
    prog.start(len(todo))
    errors = 0

    def record(run: Run, summary: dict[str, Any]) -> None:
        nonlocal errors
        summaries[run.key] = summary
        errors += summary.get("status") == "error"
        prog.update(1, errors=errors)

    try:
        if serial or not todo:
            for run in todo:
                record(run, execute(run, out, limit, solver))
        else:
            _run_on_dask(todo, out, limit, solver, record,
                         client=client, scheduler=scheduler or sweep.scheduler,
                         workers=workers or sweep.workers, source=sweep.file)
    finally:
        prog.close()
        rows = [row(r, summaries[r.key]) for r in sweep.runs if r.key in summaries]
        table = write_table(rows, out)
    return SweepOutcome(rows=rows, executed=len(summaries) - len(done), skipped=len(done),
                        table=table)


class _RunsProgress(Progress):
    """The progress of trajopt.core.progress (a bar on a terminal, a line every few seconds
    elsewhere), counting runs; its last line says how many ran and how long they took."""

    def final_line(self, steps: int | None = None) -> str:
        return f"{self.desc}: {self._n} runs in {time.perf_counter() - self._t0:.1f} s"


def _local_cluster(workers: int | None) -> Any:
    import dask
    from distributed import LocalCluster

    # a run that kills its worker is retried once on another (the kill may not have been
    # the run's fault), then recorded as error; a worker holds one run at a time, so that a
    # worker's death makes only the run it was executing suspect
    with dask.config.set(SCHEDULER_CONFIG):
        return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                            processes=True, host="127.0.0.1", dashboard_address=None)


def _run_on_dask(todo: list[Run], out: Path, limit: float | None, solver: Solver | None,
                 record: Callable[[Run, dict[str, Any]], None], *, client: Any,
                 scheduler: str | None, workers: int | None,
                 source: Path | None = None) -> None:
    """Submit every run as a Dask task and record each as it completes; a task that fails
    outside the run (its worker died more often than the scheduler allows) is recorded as
    ``error`` with the scheduler's message."""
    from distributed import Client, as_completed

    own: list[Any] = []
    if client is None:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as e:
                raise ProblemError(f"cannot reach the Dask scheduler at '{scheduler}' "
                                   f"({type(e).__name__}: {e})", file=source,
                                   field="scheduler (or --scheduler)",
                                   fix="start one (dask scheduler; dask worker ADDRESS), or "
                                   "leave the scheduler out for a local cluster") from None
        else:
            cluster = _local_cluster(workers)
            own.append(cluster)
            client = Client(cluster)
        own.insert(0, client)
    try:
        by_key = {}
        futures = []
        # a solver other than trajopt.solve travels as cloudpickle bytes: Dask pickles a
        # task by reference when it can, and the scheduler unpickles it
        packed = None
        if solver is not None:
            import cloudpickle

            packed = cloudpickle.dumps(solver)
        # the task's key names the run and the sweep folder: two sweeps on one scheduler
        # with the same run (into two folders) are two tasks
        where = hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:8]
        for run in todo:
            fut = client.submit(_execute_packed, run, str(out), limit, packed,
                                key=f"trajopt-run-{run.key}-{where}", pure=False)
            by_key[fut.key] = run
            futures.append(fut)
        for fut in as_completed(futures):
            run = by_key[fut.key]
            if fut.status == "cancelled":  # not run: a restart of the sweep does it
                continue
            if fut.status == "finished":
                summary = fut.result()
            else:
                exc = fut.exception()
                msg = f"{type(exc).__name__}: {exc}"
                if type(exc).__name__ == "KilledWorker":
                    msg = f"killed its worker (the scheduler gave up on it): {exc}"
                summary = save_failed(run, out / "runs" / run.key, msg, 0.0)
            fut.release()
            record(run, summary)
    finally:
        for obj in own:
            obj.close()


def _execute_packed(run: Run, out: str, time_limit_s: float | None,
                    solver: bytes | None) -> dict[str, Any]:
    """:func:`execute` with the solver as cloudpickle bytes (a Dask task)."""
    import cloudpickle

    return execute(run, out, time_limit_s, None if solver is None else cloudpickle.loads(solver))
