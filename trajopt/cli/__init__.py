"""The ``trajopt`` command. Thin: every subcommand is a call of the public API.

Exit codes: 0 when every solved status is ``reached`` (for ``compare``: every method that
ran and plans avoidance; a baseline such as ``consensus`` may collide, and a method that
declines the problem is listed, not counted) or a check passes, 1 for any other solve
outcome, 2 for bad input (an invalid problem file, an unknown method, a bad ``--set``, a
``compare`` that no method takes), 3 for an internal error, 141 when stdout's reader closed
the pipe.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from trajopt import api
from trajopt.api import NO_UNIT, Method, units_for
from trajopt.cli.outputs import check_outputs, print_outputs
from trajopt.core.errors import ProblemError, SolverNotFound, TrajoptError
from trajopt.core.plugins import Registry
from trajopt.io.bundled import bundled_problems, describe, expected
from trajopt.models.result import Result

EXIT_OK, EXIT_OUTCOME, EXIT_INPUT, EXIT_INTERNAL = 0, 1, 2, 3
#: exit code after the reader of stdout closed the pipe (128 + SIGPIPE, as a shell reports)
EXIT_SIGPIPE = 141


def _fmt(v: Any, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


#: Units of the fields ``compare`` adds to the summaries (:func:`comparison_rows`).
COMPARE_UNITS = {"path_gap_pct": "%", "baseline": NO_UNIT}


def summary_lines(s: dict[str, Any], units: dict[str, str] | None = None) -> list[str]:
    """The summary as aligned ``key  value [unit]`` lines (empty values left out).

    ``units``: ``{field: unit}``, by default the family's
    (:func:`trajopt.metrics.units_for` of ``s["family"]``)."""
    units = units_for(str(s.get("family", ""))) if units is None else units
    width = max(len(k) for k in s)
    return [f"{k:<{width}}  {_fmt(v)}" + (f" {units[k]}" if units.get(k) else "")
            for k, v in s.items() if v not in (None, "")]


#: Columns of the comparison table: (header, summary key); the header gets the field's
#: unit of the family, e.g. ``min clear (m)`` or ``min clear (rad)``.
COMPARE_COLUMNS = (
    ("method", "method"), ("status", "status"), ("wall", "solve_wall_s"),
    ("steps", "steps"), ("min clear", "min_clearance"),
    ("min safe", "min_safety_clearance"),  # against the kept radii (r* + E, or r*)
    ("collisions", "collisions"),
    ("max viol", "max_violation"), ("path len", "path_length_total"),
    ("goal err", "goal_error_max"), ("path gap", "path_gap_pct"),
)


#: ``status`` of a ``compare`` row whose method declined the problem before any work (its
#: ``message`` says why); such a row has no figures and does not count for the exit code.
DECLINED = "declined"


def comparison_rows(summaries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Summaries with ``path_gap_pct``: path length relative to the first method's that
    ran (rows with status :data:`DECLINED` have none and are not the reference), in %."""
    ran = [s for s in summaries if s.get("status") != DECLINED]
    ref = ran[0].get("path_length_total") if ran else None
    rows = []
    for s in summaries:
        r = dict(s)
        pl = s.get("path_length_total")
        r["path_gap_pct"] = (100.0 * (pl - ref) / ref) if (ref and pl is not None) else None
        rows.append(r)
    return rows


def comparison_table(summaries: Sequence[dict[str, Any]],
                     units: dict[str, str] | None = None) -> str:
    """A plain-text table of several summaries (one row per method); each numeric
    column's header names its unit (``units``, by default the family's:
    :func:`trajopt.metrics.units_for` of the first summary's ``family``)."""
    rows = comparison_rows(summaries)
    if units is None:
        units = units_for(str(rows[0].get("family", ""))) if rows else {}
    units = {**units, **COMPARE_UNITS}
    extra = []
    ran = [r for r in rows if r.get("status") != DECLINED]
    for s in ran:  # family-specific numeric fields common to every row that ran
        for k, v in s.items():
            if k not in {c[1] for c in COMPARE_COLUMNS} and k not in extra and isinstance(
                    v, float) and all(isinstance(r.get(k), float) for r in ran) and k not in (
                    "min_safety_clearance",):
                extra.append(k)
    def header(h: str, k: str) -> str:  # a field named for its unit (makespan_s) keeps its name
        u = units.get(k)
        return f"{h} ({u})" if u and not (h == k and k.endswith(f"_{u}")) else h

    cols = [(header(h, k), k) for h, k in list(COMPARE_COLUMNS) + [(k, k) for k in extra]]
    cells = [[h for h, _ in cols]] + [
        [_fmt(r.get(k)) + (" (baseline)" if k == "method" and r.get("baseline") else "")
         for _, k in cols] for r in rows]
    w = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(row)) for row in cells]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def _record(results: list[Result], path: str | None, stream: bool) -> None:
    if not path and not stream:
        return
    from trajopt import record

    record.record_results(results, path=path, stream=stream)


#: Width of the family and expected-status columns of ``trajopt list``, characters.
LIST_FAMILY_WIDTH, LIST_STATUS_WIDTH = 10, 10


def cmd_list(args: argparse.Namespace) -> int:
    """Print each bundled problem: name, family, the status its default method's run is
    expected to get (its ``[expect]`` table; ``-`` when it declares none), title, and for a
    run not expected to reach its goals a second line saying why."""
    probs = bundled_problems()
    if not probs:
        print("no bundled problems found", file=sys.stderr)
        return EXIT_INPUT
    width = max(len(n) for n in probs)
    indent = " " * (width + 2 + LIST_FAMILY_WIDTH + 1 + LIST_STATUS_WIDTH + 1)
    for name, path in probs.items():
        family, title = describe(path)
        try:
            e = expected(path)
            status, why = (e.status, e.why) if e is not None else ("-", "")
        except ProblemError as err:
            status, why = "?", f"invalid [expect]: {err}"
        print(f"{name:<{width}}  {family:<{LIST_FAMILY_WIDTH}} {status:<{LIST_STATUS_WIDTH}} "
              f"{title}")
        if status != "reached" and why:
            print(f"{indent}why: {why}")
    return EXIT_OK


def parse_sets(items: Sequence[str] | None) -> dict[str, dict[str, Any]]:
    """``--set METHOD.KEY=VALUE`` arguments as ``{method: {key: value}}``; VALUE is read as
    a TOML value (``100``, ``1.5``, ``true``, ``"soc"``), and a bare word as a string."""
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        name, eq, text = item.partition("=")
        method, dot, key = name.strip().partition(".")
        if not eq or not dot or not method or not key:
            raise ProblemError(f"--set '{item}' is not METHOD.KEY=VALUE",
                               field="--set", fix="e.g. --set relax.phi_deg=100")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out.setdefault(method, {})[key] = value
    return out


def checked(p: Any, args: argparse.Namespace, names: Sequence[str],
            must_take: Sequence[str] = ()) -> api.Checked:
    """:func:`trajopt.api.check` of problem ``p`` for the methods ``names`` with the
    ``--set`` overrides, before any work: the options of each method that takes the file,
    resolved once (the solves trust them), and why each other one declines it (an error
    on the field ``method.<name>``, e.g. a team too large for the NLP), except a method of
    ``must_take``, whose refusal is the error.

    The command line's own rules: a ``--set`` for a method that does not run here, or one
    that is not ``METHOD.KEY=VALUE``, is an error on the field ``--set``; a bad value given
    by ``--set`` is reported on the field ``--set METHOD.KEY``."""
    try:
        sets = parse_sets(getattr(args, "set", None))
    except ProblemError as e:
        raise e.located(p.source) from None
    for method in sets:
        if method not in names:
            raise ProblemError(f"--set names method '{method}', which does not run here",
                               file=p.source, field="--set",
                               fix="methods: " + ", ".join(names))
    try:
        return api.check(p, [n for n in api.methods(p.family) if n in names], options=sets,
                         must_take=must_take)
    except ProblemError as e:
        method, _, key = (e.field or "").removeprefix("method.").partition(".")
        if key and key in sets.get(method, {}):  # the bad value came from the command line
            raise ProblemError(e.message, file=p.source, field=f"--set {method}.{key}",
                               fix=e.fix) from None
        raise


def cmd_check(args: argparse.Namespace) -> int:
    """Check a file as ``solve`` would: its default method must take it, and every other
    method that declines it is listed."""
    p = api.load(args.file)
    default = api.default_method(p)  # the file's default method must exist
    names = api.methods(p.family)
    declined = checked(p, args, names, must_take=[default.name]).declined
    print(f"{p.source}: ok ({p.family}, {getattr(p, 'n', '?')} agents; methods: "
          + ", ".join(n for n in names if n not in declined) + ")")
    for name, why in declined.items():
        print(f"  method {name} does not take this problem: {why}")
    return EXIT_OK


def live_hook_of(args: argparse.Namespace, problem: Any) -> Any:
    """With ``--stream``: the hook that streams the planner's states while it runs."""
    if not getattr(args, "stream", False):
        return None
    from trajopt import record

    return record.live_hook(problem)


def time_limit_arg(text: str) -> float:
    """``--time-limit SECONDS``: a positive, finite number of seconds."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"'{text}' is not a positive number of seconds")
    return v


def int_arg(lo: int, hi: int | None = None, what: str = "number") -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``lo..hi`` (``hi`` None: no upper bound),
    else the one line ``'TEXT' is not a WHAT (LO..HI)`` and exit 2."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < lo or (hi is not None and v > hi):
            span = f"{lo}..{hi}" if hi is not None else f"at least {lo}"
            raise argparse.ArgumentTypeError(f"'{text}' is not a {what} ({span})")
        return v

    return parse


def add_time_limit(s: argparse.ArgumentParser, what: str = "the solve") -> None:
    """Add ``--time-limit SECONDS`` to a subcommand's parser."""
    s.add_argument("--time-limit", type=time_limit_arg, metavar="SECONDS",
                   help=f"wall-clock budget of {what}, seconds (default: the file's [method] "
                   "time_limit_s, else none); a run that runs out ends 'stalled' with the "
                   "states computed so far")


def _solve_one(args: argparse.Namespace) -> Result:
    p = api.load(args.file)
    default = api.default_method(p)  # the file's default method must exist
    if args.method is not None and not args.method.strip():
        raise ProblemError("names no method", file=p.source, field="--method",
                           fix="name one of: " + ", ".join(api.methods(p.family))
                           + " (or leave --method out for the default)")
    m = api.method(p.family, args.method) if args.method else default  # unknown: exit 2
    resolved = checked(p, args, [m.name], must_take=[m.name]).options[m.name]  # once
    check_outputs(args)
    return api.solve(p, m.name, progress=True,
                     on_step=live_hook_of(args, p), time_limit=getattr(args, "time_limit", None),
                     resolved=resolved)


def cmd_solve(args: argparse.Namespace) -> int:
    from trajopt.core.deadline import clock_from

    with clock_from(getattr(args, "started", None)):  # --time-limit counts from the command's start
        result = _solve_one(args)
    return finish_run(result, args)


def finish_run(r: Result, args: argparse.Namespace) -> int:
    """Save (``--out``), record (``--record``/``--stream``) and print one run's summary
    (text, or JSON with ``--json``); returns the exit code for its status."""
    if args.out:
        r.save(args.out)
    _record([r], args.record, args.stream)
    if args.json:
        print(json.dumps(r.summary))
    else:
        print("\n".join(summary_lines(r.summary, units_for(r.problem.family, r.problem))))
    print_outputs(args)
    return EXIT_OK if r.summary["status"] == "reached" else EXIT_OUTCOME


def compare_methods(p: Any, text: str | None) -> list[Method]:
    """The methods of ``compare --methods`` (comma-separated names; None: every method of
    the family); an empty or repeated name is a :class:`ProblemError`."""
    if text is None:
        return [api.method(p.family, n) for n in api.methods(p.family)]
    names = [n.strip() for n in text.split(",")]
    known = ", ".join(api.methods(p.family))
    if not any(names):
        raise ProblemError("names no method", file=p.source, field="--methods",
                           fix=f"name one or more of: {known} (or leave --methods out for "
                           "all)")
    if "" in names:
        raise ProblemError(f"'{text}' has an empty name", file=p.source, field="--methods",
                           fix="separate the names by single commas, e.g. --methods "
                           "relax,nlp")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ProblemError(f"names {', '.join(twice)} more than once", file=p.source,
                           field="--methods", fix="name each method once")
    return [api.method(p.family, n) for n in names]


def declined_row(p: Any, method: Method, reason: str) -> dict[str, Any]:
    """The ``compare`` row (table and JSON) of a method that declined problem ``p`` before
    any work: status :data:`DECLINED`, ``message`` the reason (with its fix)."""
    return {"problem": p.name, "family": p.family, "method": method.name,
            "status": DECLINED, "message": reason, "baseline": not method.avoids}


def compare_plan(p: Any, args: argparse.Namespace
                 ) -> tuple[list[Method], list[Method], dict[str, str], dict[str, Any]]:
    """What ``compare`` will do with problem ``p``, decided before any work: the methods
    asked for (``--methods``, else the family's), those of them that take the problem,
    ``{name: reason}`` for those that decline it (an error on the field
    ``method.<name>``, :func:`checked`; the file's default method may decline too), and
    the options of those that take it, resolved with the ``--set`` overrides. A bad option
    or ``--set`` is a :class:`ProblemError`, and so is a problem that no asked-for method
    takes."""
    api.default_method(p)  # the file's default method must exist
    ms = compare_methods(p, args.methods)
    c = checked(p, args, [m.name for m in ms])
    declined = c.declined
    ran = [m for m in ms if m.name not in declined]
    if not ran:
        others = [n for n in api.methods(p.family) if n not in declined and _takes(p, n)]
        raise ProblemError(
            "no method " + ("named by --methods " if args.methods else "")
            + "takes this problem: " + "; ".join(f"{n}: {why}" for n, why in declined.items()),
            file=p.source, field="--methods" if args.methods else "method",
            fix=("compare with a method that takes it: " + ", ".join(others)) if others
            else "each method's own fix is given with its reason")
    return ms, ran, declined, c.options


def _takes(p: Any, name: str) -> bool:
    """Whether the method ``name`` would run problem ``p`` with the file's options."""
    try:
        return name in api.check(p, [name]).options
    except TrajoptError:
        return False


def cmd_compare(args: argparse.Namespace) -> int:
    """Every method that takes the file runs (one row each); a method that declines it
    gets a row saying why (:func:`compare_plan`). Exit code from the methods that ran;
    exit 2 when none takes the file."""
    p = api.load(args.file)
    ms, ran, declined, sets = compare_plan(p, args)
    check_outputs(args, per_method=True)
    results = api.compare(p, [m.name for m in ran],
                          progress=True,
                          on_step=live_hook_of(args, p), resolved=sets,
                          time_limit=getattr(args, "time_limit", None))
    if args.out:
        for r in results:
            r.save(Path(args.out) / r.method)
    _record(results, args.record, args.stream)
    solved = dict(zip((m.name for m in ran), comparison_rows([r.summary for r in results]),
                      strict=True))
    for m in ran:
        solved[m.name]["baseline"] = not m.avoids
    rows = [solved[m.name] if m.name in solved else declined_row(p, m, declined[m.name])
            for m in ms]
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{p.name} ({p.family})")
        print(comparison_table(rows, units_for(p.family, p)))
        if any(row["baseline"] for row in rows):
            print("(baseline): plans no avoidance; its collisions do not fail the comparison")
        for name, why in declined.items():
            print(f"{DECLINED}: {name} does not take this problem: {why}")
    print_outputs(args)
    # the comparison passes when every method that ran and plans avoidance reached; the
    # baselines are there to be compared against, and collide by design; a method that
    # declined the problem did not run and counts neither way
    ran_rows = [solved[m.name] for m in ran]
    judged = [row for row in ran_rows if not row["baseline"]] or ran_rows
    return EXIT_OK if all(row["status"] == "reached" for row in judged) else EXIT_OUTCOME


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``trajopt solve: error: ... (see:
    trajopt solve --help)``) and exit 2, as every other bad input of the command."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (subcommands register their handler as ``func``)."""
    ap = Parser(prog="trajopt", description=__doc__.split("\n")[0])
    ap.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("list", help="list the bundled problems")
    s.set_defaults(func=cmd_list)
    s = sub.add_parser("check", help="validate a problem file")
    s.add_argument("file", help="problem file, or a bundled problem's name")
    s.set_defaults(func=cmd_check)
    for name, func, hlp in (("solve", cmd_solve, "solve a problem with one method"),
                            ("compare", cmd_compare, "solve with every method, one table")):
        s = sub.add_parser(name, help=hlp)
        s.add_argument("file", help="problem file, or a bundled problem's name")
        if name == "solve":
            s.add_argument("--method", help="method name (default: the file's, else the "
                           "family's first)")
        else:
            s.add_argument("--methods", help="comma-separated methods (default: all)")
        s.add_argument("--out", help="folder to save results in (summary.json, "
                       "trajectory.npz%s)" % ("" if name == "solve" else ", one per method"))
        s.add_argument("--json", action="store_true", help="print JSON on stdout only")
        s.add_argument("--record", metavar="FILE.rrd", help="write a Rerun recording")
        s.add_argument("--stream", action="store_true",
                       help="stream the recording to a running Rerun viewer")
        add_time_limit(s, "the solve" if name == "solve" else "each method's solve")
        s.set_defaults(func=func)
    _extend_parser(sub)
    for s in sub.choices.values():  # options every subcommand takes after its name too
        s.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks of internal errors")
        if s.prog.split()[-1] in ("check", "solve", "compare"):
            s.add_argument("--set", action="append", metavar="METHOD.KEY=VALUE",
                           help="override a method option, validated like the file's "
                           "[method.METHOD] table (repeatable), e.g. --set relax.phi_deg=100")
    return ap


@dataclass(frozen=True)
class Subcommand:
    """A subcommand contributed by a module of this package (``track``, ``view``,
    ``sweep`` and ``report``), declared there with :func:`register_subcommand`:
    ``add(subparsers)`` adds its parser(s); lower ``priority`` comes first in ``--help``."""

    name: str
    add: Callable[[argparse._SubParsersAction], None]
    priority: int = 100


#: The contributed subcommands, found by the one scan of
#: :class:`~trajopt.core.plugins.Registry` over this package.
SUBCOMMANDS: Registry[Subcommand] = Registry("subcommand", __name__)


def register_subcommand(name: str, add: Callable[[argparse._SubParsersAction], None], *,
                        priority: int = 100) -> Subcommand:
    """Declare the subcommand ``name``, whose parser(s) ``add(subparsers)`` adds."""
    return SUBCOMMANDS.add(Subcommand(name, add, priority))


def _extend_parser(sub: argparse._SubParsersAction) -> None:
    """The subcommands the modules of this package declare (:data:`SUBCOMMANDS`)."""
    for command in sorted(SUBCOMMANDS.values(), key=lambda c: c.priority):
        command.add(sub)


def console(argv: Sequence[str] | None = None) -> int:
    """The ``trajopt`` console script (and ``python -m trajopt``): :func:`main`, and then,
    if a time-limited or interrupted solve left a native solver working in a worker
    thread, the process ends at once with the exit code
    (:func:`trajopt.core.deadline.exit_if_abandoned`) instead of waiting for it or
    aborting in the interpreter's finalisation. Only a process of its own may do that:
    :func:`main`, called from Python, returns."""
    from trajopt.core.deadline import exit_if_abandoned, process_started

    code = main(argv, started=process_started())
    exit_if_abandoned(code)
    return code


def main(argv: Sequence[str] | None = None, *, started: float | None = None) -> int:
    """Run one ``trajopt`` command line (``argv``: its words, default ``sys.argv[1:]``) in
    this process and return its exit code; never ends the process (:func:`console` is the
    script that does). ``started``: the :func:`time.monotonic` a ``--time-limit`` counts
    from (default: now; the script passes its process's start)."""
    started = time.monotonic() if started is None else started
    args = build_parser().parse_args(argv)
    args.started = started
    if not sys.stderr.isatty():  # piped or logged: no terminal colour codes from Rerun
        os.environ.setdefault("NO_COLOR", "1")
    try:
        return args.func(args)
    except (ProblemError, SolverNotFound) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except TrajoptError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_OUTCOME
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``trajopt list | head -1``): stop quietly, as Unix tools
        # do, and keep the interpreter's final flush from failing on the closed pipe
        with contextlib.suppress(OSError, ValueError):  # stdout may have no descriptor
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_SIGPIPE
    except Exception as e:  # an internal error: short message, traceback on --debug
        if args.debug:
            traceback.print_exc()
        print(f"internal error: {type(e).__name__}: {e} (rerun with --debug and report it)",
              file=sys.stderr)
        return EXIT_INTERNAL

