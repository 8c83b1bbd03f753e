"""Which sweep a sweep folder belongs to, and which of its run folders are done
(docs/sweeps.md, "The sweep folder" and "Keys")."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trajopt.core.outputs import check_output_folder
from trajopt.models.result import write_whole
from trajopt.sweep.schema import Sweep


def text_hash(text: str) -> str:
    """SHA-256 (hex) of a sweep file's text: with its path, what owns a sweep folder."""
    return hashlib.sha256(text.encode()).hexdigest()


def not_this_sweep(file: Path, text: str) -> Callable[[Path], str | None]:
    """Why an existing folder may not take the runs of the sweep file ``file`` (whose
    text is ``text``): None when it may (empty, or the folder of the same sweep file, by
    its path or its text: ``sweep.json``'s ``file`` and ``sha256``). One sweep's folder
    is never taken over by another's."""

    def reason(folder: Path) -> str | None:
        names = sorted(os.listdir(folder))
        if not names:
            return None
        meta_file = folder / "sweep.json"
        if not meta_file.is_file():
            shown = ", ".join(names[:3]) + (" ..." if len(names) > 3 else "")
            return f"holds files that are not a trajopt sweep (no sweep.json; {shown})"
        try:
            meta = json.loads(meta_file.read_text())
        except (OSError, ValueError):
            meta = None
        if not isinstance(meta, dict):
            return "holds a sweep.json that is not a trajopt sweep's"
        if meta.get("sha256") == text_hash(text):
            return None
        owner = meta.get("file")
        if isinstance(owner, str) and Path(owner).resolve() == Path(file).resolve():
            return None
        return (f"holds the sweep '{meta.get('name')}' of {owner}, not one of {file} "
                "(sweep.json)")

    return reason


def check_folder(out: str | Path, flag: str, *, file: Path, text: str, name: str) -> None:
    """Check, before any run, that ``out`` can take the folder of the sweep file ``file``
    (text ``text``, named ``name``):
    :func:`trajopt.core.outputs.check_output_folder` with :func:`not_this_sweep`."""
    check_output_folder(out, flag, not_this_sweep(file, text), example=f"sweep_{name}",
                        replaced=False)


def complete_run(folder: Path) -> dict[str, Any] | None:
    """The summary of the run folder ``folder`` when it holds a whole result (a
    ``summary.json`` object with a status, and a ``trajectory.npz`` that is a whole zip
    file), else None: the run is not done, and a resumed sweep runs it again."""
    import zipfile

    try:
        s = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(s, dict) or not isinstance(s.get("status"), str):
        return None
    if not zipfile.is_zipfile(folder / "trajectory.npz"):
        return None
    return s


def check_sweep_folder(sweep: Sweep, out: str | Path, flag: str = "out") -> None:
    """Check, before any run, that ``out`` can take ``sweep``'s folder: new, empty, or
    this sweep file's own (:func:`trajopt.sweep.folder.check_folder`); a
    :class:`ProblemError` naming the folder, ``flag`` and the fix otherwise."""
    check_folder(out, flag, file=sweep.file, text=sweep.text, name=sweep.name)


def write_meta(sweep: Sweep, out: Path) -> None:
    """Make ``out`` the folder of ``sweep``: write ``sweep.json`` (its name, description,
    file, the SHA-256 of its text, axes, number of runs: what :func:`not_this_sweep` reads)
    and ``sweep.toml`` (its text), each whole."""
    meta = {"name": sweep.name, "description": sweep.description,
            "file": str(sweep.file.resolve()), "sha256": text_hash(sweep.text),
            "axes": sweep.axes, "runs": len(sweep.runs), **sweep.meta}
    write_whole(out / "sweep.json", lambda p: p.write_text(json.dumps(meta, indent=2) + "\n"))
    write_whole(out / "sweep.toml", lambda p: p.write_text(sweep.text))
