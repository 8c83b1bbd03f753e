"""``trajopt report SWEEP_DIR``: a static HTML page of a sweep's table (docs/sweeps.md).

The page (``SWEEP_DIR/report.html``, no script, no server needed) shows, per method:

- success rate (share of runs ``reached`` among the runs that ran: a run its method
  declined, message ``rejected: ...``, is neither a success nor a failure and is left out),
  path ratio and makespan (means over the runs that reached) and wall time (mean over the
  runs that ran), each against every swept
  variable (a swept field with more than one value, and the problem when there are
  several), averaged over the other coordinates; every plot is also a PNG file in
  ``SWEEP_DIR/plots/``;
- the runs by status and method;
- a table of the runs that did not reach, with their message and a link to their result
  folder (``runs/<key>/summary.json``).
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from trajopt.core.outputs import cannot_write
from trajopt.models.result import write_whole
from trajopt.sweep.table import is_rejected

#: The plotted metrics: (file stem, title, y label, value of one group of rows or None).
Metric = tuple[str, str, str, Callable[[list[dict[str, Any]]], float | None]]


def _mean(rows: list[dict[str, Any]], col: str, *, reached: bool) -> float | None:
    vals = [r[col] for r in rows if isinstance(r.get(col), int | float)
            and not isinstance(r.get(col), bool) and math.isfinite(r[col])
            and (not reached or r.get("status") == "reached") and not is_rejected(r)]
    return sum(vals) / len(vals) if vals else None


def _success(rows: list[dict[str, Any]]) -> float | None:
    """Share of the runs that ran which reached (None when every run was rejected)."""
    ran = [r for r in rows if not is_rejected(r)]
    return sum(r.get("status") == "reached" for r in ran) / len(ran) if ran else None


METRICS: tuple[Metric, ...] = (
    ("success_rate", "Success rate", "share of runs reached (rejected runs left out)",
     _success),
    ("path_ratio", "Path ratio", "path length / straight line (reached runs)",
     lambda rows: _mean(rows, "path_ratio", reached=True)),
    ("makespan", "Makespan", "makespan, s (reached runs)",
     lambda rows: _mean(rows, "makespan_s", reached=True)),
    ("wall_time", "Wall time", "solve wall time, s (runs that ran)",
     lambda rows: _mean(rows, "solve_wall_s", reached=False)),
)
#: The table column each metric needs (a metric whose column no run has is not plotted).
_NEEDS = {"path_ratio": "path_ratio", "makespan": "makespan_s", "wall_time": "solve_wall_s"}


def variables(rows: Sequence[dict[str, Any]], axes: Sequence[str]) -> list[str]:
    """The swept variables to plot against: ``problem`` when there are several, then every
    axis with more than one distinct value."""
    out = []
    for v in ["problem", *axes]:
        distinct = {json.dumps(r.get(v), sort_keys=True) for r in rows if r.get(v) is not None}
        if len(distinct) > 1:
            out.append(v)
    return out


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def _sort_key(v: Any) -> tuple[int, Any]:
    return (0, v) if isinstance(v, int | float) and not isinstance(v, bool) else (1, str(v))


def series(rows: Sequence[dict[str, Any]], variable: str, metric: Metric
           ) -> tuple[list[Any], dict[str, list[tuple[Any, float]]]]:
    """The values of ``variable`` (sorted) and, per method, the points (value, metric of
    the runs of that method with that value, the other coordinates pooled); a value
    without any run to measure is left out of the method's points."""
    value = metric[3]
    xs = sorted({r[variable] for r in rows if r.get(variable) is not None
                 and not isinstance(r[variable], list | dict)}, key=_sort_key)
    out: dict[str, list[tuple[Any, float]]] = {}
    for m in dict.fromkeys(r["method"] for r in rows):
        pts = []
        for x in xs:
            y = value([r for r in rows if r["method"] == m and r.get(variable) == x])
            if y is not None:
                pts.append((x, y))
        out[m] = pts
    return xs, out


def plot(rows: Sequence[dict[str, Any]], variable: str, metric: Metric, path: Path) -> bool:
    """One PNG: ``metric`` against ``variable``, a line per method (:func:`series`). False
    (and no file) when no method has a point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stem, title, ylabel, _ = metric
    xs, lines = series(rows, variable, metric)
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs)
    pos = {x: (x if numeric else i) for i, x in enumerate(xs)}
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    drawn = False
    for m, pts in lines.items():
        if pts:
            ax.plot([pos[p[0]] for p in pts], [p[1] for p in pts], marker="o", label=m)
            drawn = True
    if numeric and len(xs) > 1 and min(xs) > 0 and max(xs) / min(xs) >= 10:
        ax.set_xscale("log")
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:g}" for x in xs])
        ax.minorticks_off()
    elif numeric and len(xs) <= 12:
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:g}" for x in xs])
    elif not numeric:
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels([str(x) for x in xs])
    if stem == "success_rate":
        ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(variable)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title} against {variable}")
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(title="method", fontsize="small")
        fig.tight_layout()
        fig.savefig(path)
    plt.close(fig)
    return drawn


_CSS = """
body { font-family: sans-serif; margin: 2em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.5em; }
table { border-collapse: collapse; font-size: 0.85em; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
figure { display: inline-block; margin: 0.5em; }
figure img { border: 1px solid #ddd; }
.msg { max-width: 40em; }
"""


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


#: The columns every row of a sweep table has (:data:`trajopt.sweep.COORDINATES`, status).
REQUIRED_COLUMNS = ("run", "key", "method", "status")


def _read_rows(d: Path) -> list[dict[str, Any]]:
    """The rows of ``d/results.parquet``; a file that is not a whole Parquet table of a
    sweep (cut short, overwritten, another table) is a :class:`ProblemError`."""
    import pyarrow as pa

    from trajopt.core.errors import ProblemError
    from trajopt.sweep.table import read_table

    table = d / "results.parquet"
    fix = ("run the sweep into the folder again (`trajopt sweep SWEEP.toml --out "
           f"{d}`): it rewrites the table from the run folders, solving only the runs not done")
    try:
        rows = read_table(d)
    except (pa.ArrowException, OSError) as e:
        raise ProblemError(f"is not a readable Parquet table ({type(e).__name__}: "
                           f"{str(e).splitlines()[0] if str(e) else 'no detail'})",
                           file=table, fix=fix) from None
    missing = [c for c in REQUIRED_COLUMNS if rows and c not in rows[0]]
    if missing:
        raise ProblemError(f"is not a trajopt sweep table (no column {', '.join(missing)})",
                           file=table, fix=fix)
    bad = [r for r in rows if not (isinstance(r.get("key"), str)
                                   and isinstance(r.get("method"), str))]
    if bad:
        raise ProblemError(f"has {len(bad)} row(s) without a run key or method", file=table,
                           fix=fix)
    return rows


def write_report(sweep_dir: str | Path) -> Path:
    """Write ``sweep_dir/report.html`` and its PNG plots (``sweep_dir/plots/``) from the
    sweep's table; returns the page's path. A folder without a table is a
    :class:`~trajopt.core.errors.ProblemError`."""
    from trajopt.core.errors import ProblemError

    d = Path(sweep_dir)
    if d.is_file():
        raise ProblemError("is a file, not a sweep folder", file=d,
                           fix="name the folder given to `trajopt sweep --out`")
    if not (d / "results.parquet").is_file():
        raise ProblemError("holds no sweep table (results.parquet)", file=d,
                           fix="run `trajopt sweep SWEEP.toml --out DIR` first, then "
                           "`trajopt report DIR`")
    rows = _read_rows(d)
    why = cannot_write(d)
    if why:
        raise ProblemError(f"cannot take the report: no file can be written there ({why})",
                           file=d, fix="copy the folder somewhere you can write, and report "
                           "that copy")
    try:
        meta = json.loads((d / "sweep.json").read_text())
    except (OSError, ValueError):
        meta = {}
    if not isinstance(meta, dict):
        meta = {}
    axes = meta.get("axes")
    if not (isinstance(axes, list) and all(isinstance(a, str) for a in axes)):
        axes = [c for c in (rows[0] if rows else {}) if "." in c]
    name = meta.get("name") or d.name
    plots = d / "plots"
    plots.mkdir(exist_ok=True)
    for old in plots.glob("*.png"):
        old.unlink()
    figures = []
    skipped = []
    for var in variables(rows, axes):
        for metric in METRICS:
            need = _NEEDS.get(metric[0])
            if need and not any(r.get(need) is not None for r in rows):
                skipped.append(f"{metric[1]} (no run measures {need})")
                continue
            png = plots / f"{metric[0]}__{_slug(var)}.png"
            if plot(rows, var, metric, png):
                figures.append((var, metric[1], png.relative_to(d).as_posix()))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    statuses = list(dict.fromkeys(r.get("status") for r in rows))
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<link rel="icon" href="data:,">',
        f"<title>Sweep {html.escape(name)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Sweep {html.escape(name)}</h1>",
    ]
    if meta.get("description"):
        parts.append(f"<p>{html.escape(meta['description'])}</p>")
    parts.append(f"<p>{len(rows)} runs; methods: {html.escape(', '.join(methods))}; "
                 f"swept: {html.escape(', '.join(axes) or 'nothing')}. Table: "
                 '<a href="results.csv">results.csv</a>, '
                 '<a href="results.parquet">results.parquet</a>.</p>')
    parts.append("<h2>Runs by status</h2><table><tr><th>method</th>"
                 + "".join(f"<th>{_cell(s)}</th>" for s in statuses) + "</tr>")
    for m in methods:
        parts.append(f"<tr><td>{_cell(m)}</td>" + "".join(
            f"<td>{sum(1 for r in rows if r['method'] == m and r.get('status') == s)}</td>"
            for s in statuses) + "</tr>")
    parts.append("</table>")
    parts.append("<h2>Plots</h2>")
    if not figures:
        parts.append("<p>Nothing swept with more than one value: no plot.</p>")
    for var in dict.fromkeys(f[0] for f in figures):
        parts.append(f"<h3>Against {html.escape(var)}</h3>")
        for v, title, src in figures:
            if v == var:
                parts.append(f'<figure><a href="{src}"><img src="{src}" width="640" '
                             f'height="400" alt="{html.escape(title)} against '
                             f'{html.escape(var)}"></a><figcaption>{html.escape(title)} '
                             f'against {html.escape(var)} (<a href="{src}">PNG</a>)'
                             "</figcaption></figure>")
    for s in dict.fromkeys(skipped):
        parts.append(f"<p>Not plotted: {html.escape(s)}.</p>")
    failures = [r for r in rows if r.get("status") != "reached"]
    cols = ["run", "problem", "method", "seed", "repetition", *axes, "status"]
    parts.append(f"<h2>Failures ({len(failures)} of {len(rows)} runs did not reach)</h2>")
    if failures:
        parts.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols)
                     + "<th>message</th><th>result folder</th></tr>")
        for r in failures:
            href = f"runs/{r['key']}/summary.json"
            parts.append("<tr>" + "".join(f"<td>{_cell(r.get(c))}</td>" for c in cols)
                         + f'<td class="msg">{_cell(r.get("message"))}</td>'
                         f'<td><a href="{href}">runs/{html.escape(r["key"])}/</a></td></tr>')
        parts.append("</table>")
    parts.append("</body></html>")
    text = "\n".join(parts) + "\n"
    return write_whole(d / "report.html", lambda p: p.write_text(text, encoding="utf-8"))
