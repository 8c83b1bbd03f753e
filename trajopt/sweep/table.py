"""A sweep's table (docs/sweeps.md, "The table"): one row per run, its coordinates then
its summary, written whole as Parquet and CSV (pyarrow); which runs a resumed sweep finds
done; how two tables compare.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from trajopt.models.result import write_whole
from trajopt.sweep.folder import complete_run
from trajopt.sweep.schema import COORDINATES, REJECTED, Run, Sweep

#: Columns that differ between two executions of the same sweep (wall times).
TIMING_COLUMNS = ("solve_wall_s",)


def done_runs(sweep: Sweep, out: str | Path, *, retry_errors: bool = False
              ) -> dict[str, dict[str, Any]]:
    """Summaries of the runs whose result folder already exists in ``out`` (by key); with
    ``retry_errors``, runs recorded as ``error`` count as not done."""
    done = {}
    for run in sweep.runs:
        s = complete_run(Path(out) / "runs" / run.key)
        if s is None or (retry_errors and s.get("status") == "error"):
            continue
        done[run.key] = s
    return done


def row(run: Run, summary: dict[str, Any]) -> dict[str, Any]:
    """One row of the table: the run's coordinates then its summary (without the summary's
    ``problem`` and ``method``, which the coordinates hold)."""
    out = run.coordinates()
    out["family"] = summary.get("family")
    for k, v in summary.items():
        if k not in ("problem", "method", "family"):
            out[k] = v
    return out


def _column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else
                     json.dumps(v, default=repr) for v in values], pa.string())


def write_table(rows: Sequence[dict[str, Any]], out: str | Path) -> Path:
    """Write ``rows`` to ``out/results.parquet`` and ``out/results.csv`` (columns: the
    union of the rows' keys in order of first appearance; each file replaced whole)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out = Path(out)
    cols = list(dict.fromkeys(k for r in rows for k in r))
    table = pa.table({c: _column([r.get(c) for r in rows]) for c in cols}) if cols else (
        pa.table({c: pa.array([], pa.string()) for c in COORDINATES}))
    write_whole(out / "results.csv", lambda p: pacsv.write_csv(table, p))
    return write_whole(out / "results.parquet", lambda p: pq.write_table(table, p))


def read_table(out: str | Path) -> list[dict[str, Any]]:
    """The sweep's table (``out/results.parquet``) as a list of row dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out) / "results.parquet").to_pylist()


def same_table(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]], *,
               ignore: Iterable[str] = TIMING_COLUMNS, rtol: float = 1e-9) -> list[str]:
    """The differences between two sweep tables (empty when they agree): same runs, same
    columns, equal values except the ``ignore`` d ones, floats within ``rtol``."""
    skip = set(ignore)
    diffs = []
    if len(a) != len(b):
        return [f"{len(a)} rows against {len(b)}"]
    for ra, rb in zip(a, b, strict=True):
        if set(ra) != set(rb):
            diffs.append(f"run {ra.get('run')}: columns {sorted(set(ra) ^ set(rb))} differ")
            continue
        for k, va in ra.items():
            vb = rb[k]
            if k in skip or va == vb:
                continue
            if isinstance(va, float) and isinstance(vb, float) and (
                    abs(va - vb) <= rtol * max(abs(va), abs(vb)) or (va != va and vb != vb)):
                continue
            diffs.append(f"run {ra.get('run')} ({ra.get('problem')}, {ra.get('method')}): "
                         f"{k} = {va!r} against {vb!r}")
    return diffs


def is_rejected(row: dict[str, Any]) -> bool:
    """Whether a table row is a run its method declined without solving (message
    ``rejected: ...``): neither a success nor a failure of the method."""
    return str(row.get("message") or "").startswith(REJECTED)


def status_counts(rows: Iterable[dict[str, Any]]) -> dict[str, int]:
    """Runs per status, e.g. ``{"reached": 40, "stalled": 2}``."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("status"))] = counts.get(str(r.get("status")), 0) + 1
    return counts
