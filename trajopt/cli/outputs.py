"""The output paths of a run command (``--out``, ``--record``): checked before any work, and
the lines that say where the outputs went (docs/results.md, "Output paths")."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from trajopt.core.errors import ProblemError
from trajopt.core.outputs import check_output_file, check_output_folder
from trajopt.models.result import RESULT_FILES, not_a_result


def not_a_comparison(folder: Path) -> str | None:
    """Why the existing folder ``folder`` may not take ``compare --out``'s one result
    folder per method (None when it may: empty, or holding only result folders)."""
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        if not entry.is_dir(follow_symlinks=False):
            if entry.name in RESULT_FILES:
                return (f"holds one result ({entry.name}), not compare's folder per "
                        "method")
            return f"holds {entry.name}, which is not a trajopt result folder"
        why = not_a_result(entry.path)
        if why:
            return f"holds {entry.name}/, which {why}"
    return None


def check_outputs(args: argparse.Namespace, *, per_method: bool = False) -> None:
    """Check every output path of a run (``--out``, ``--record``) before any work: a
    :class:`ProblemError` naming the path, the option and the fix (exit 2) for one that
    could not be written, or whose writing would replace what is not a previous output
    (:mod:`trajopt.core.outputs`). ``per_method``: ``--out`` takes one result folder per
    method (``compare``)."""
    out, rec = getattr(args, "out", None), getattr(args, "record", None)
    created: list[Path] = []
    if out:
        created = check_output_folder(out, "--out",
                                      not_a_comparison if per_method else not_a_result)
    if rec:
        from trajopt.record.read import not_a_recording

        check_output_file(rec, "--record", reason_not_ours=not_a_recording, created=created)
        if out and Path(os.path.abspath(rec)).is_relative_to(os.path.abspath(out)):
            raise ProblemError("is inside the --out folder, which holds results only",
                               file=rec, field="--record",
                               fix=f"write it beside, e.g. --record {Path(out)}.rrd")


def output_lines(args: argparse.Namespace) -> list[str]:
    """Where a run's outputs went: the ``saved to`` and ``recording:`` lines."""
    lines = []
    if getattr(args, "out", None):
        lines.append(f"saved to {args.out}/")
    if getattr(args, "record", None):
        lines.append(f"recording: {args.record} (open it with: trajopt view {args.record})")
    return lines


def print_outputs(args: argparse.Namespace) -> None:
    """Print :func:`output_lines`: on stdout, or on stderr with ``--json`` (whose stdout
    is the JSON alone)."""
    for line in output_lines(args):
        print(line, file=sys.stderr if getattr(args, "json", False) else sys.stdout)
