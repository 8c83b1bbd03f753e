"""Sweeps: many ordinary solves over problems x methods x option overrides x seeds x
repetitions, run as Dask tasks (docs/sweeps.md).

:func:`load_sweep` expands a sweep file into its runs, each validated like ``trajopt
check`` before any work; :func:`run_sweep` executes the runs that are not done yet
(serially, on a ``distributed.LocalCluster`` or on an existing Dask scheduler), each one an
ordinary :func:`trajopt.api.solve` in a forked child process whose result folder is
written whole, and writes one table of every run (Parquet + CSV). The parts, each a module:

- :mod:`~trajopt.sweep.schema`: the sweep file and its fields, validated;
- :mod:`~trajopt.sweep.expand`: its runs (the grid, overrides, seeds), checked, keyed and
  bounded in number;
- :mod:`~trajopt.sweep.isolation`: one run in its own process (time limit, crash, signals);
- :mod:`~trajopt.sweep.table`: the table of the runs, resume, comparing two tables;
- :mod:`~trajopt.sweep.scheduler`: serial, local Dask or remote scheduler, progress;
- :mod:`~trajopt.sweep.folder`: which sweep a folder belongs to, which runs are done;
- :mod:`~trajopt.sweep.report`: the HTML report of a sweep folder.

Sweep folder layout::

    OUT/sweep.json          the sweep's name, axes and file (for ``trajopt report``)
    OUT/runs/<key>/         one result folder per run (summary.json, trajectory.npz)
    OUT/results.parquet     one row per run: coordinates + summary (pyarrow)
    OUT/results.csv         the same table as CSV
"""

from __future__ import annotations

import sys

from trajopt.sweep.expand import check_size, load_sweep, run_key, set_field
from trajopt.sweep.folder import check_sweep_folder, complete_run
from trajopt.sweep.isolation import KILL_GRACE_S, SELECT_SLICE_S, Solver, execute, hard_limit
from trajopt.sweep.scheduler import CONNECT_TIMEOUT_S, SCHEDULER_CONFIG, SweepOutcome, run_sweep
from trajopt.sweep.schema import (
    COORDINATES,
    DEFAULT_TIME_LIMIT_S,
    REJECTED,
    SWEEP_KEYS,
    Run,
    Sweep,
    SweepFile,
    read_sweep_file,
    resolve_sweep,
    sweeps_dir,
)
from trajopt.sweep.table import (
    TIMING_COLUMNS,
    done_runs,
    is_rejected,
    read_table,
    row,
    same_table,
    status_counts,
    write_table,
)

__all__ = [
    "CONNECT_TIMEOUT_S", "COORDINATES", "DEFAULT_TIME_LIMIT_S", "KILL_GRACE_S", "REJECTED",
    "SCHEDULER_CONFIG", "SELECT_SLICE_S", "SWEEP_KEYS", "TIMING_COLUMNS", "Run", "Solver",
    "Sweep", "SweepFile", "SweepOutcome", "check_size", "check_sweep_folder",
    "complete_run", "done_runs", "execute", "hard_limit", "is_rejected", "load_sweep",
    "read_sweep_file", "read_table", "resolve_sweep", "row", "run_key", "run_sweep",
    "same_table", "set_field", "status_counts", "sweeps_dir", "write_table",
]

if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: trajopt sweep SWEEP.toml")
