"""Output paths checked before the work: the folders and files a command will write.

``trajopt solve --out DIR``, ``--record FILE.rrd``, ``trajopt sweep --out DIR`` (and the
library calls behind them) check here, before any solve starts, that what they will write
can be written, and that writing it replaces only what the user asked to replace: a
:class:`~trajopt.core.errors.ProblemError` naming the path, the option and the fix
otherwise (exit 2 on the command line). See docs/results.md, "Output paths".

The rules:

* an output folder is created with its missing parents (``mkdir -p``: the user named
  that path), never below a regular file; an existing one is taken only when the caller's
  ``reason_not_ours`` accepts it (an empty folder, or a previous result of the same kind);
  never the current directory or one of its parents, never the filesystem root;
* an output file's folder must exist already (no directory is made for it, unless the
  same command creates it as an output folder) and the file must not be a folder;
* the folders written into must accept new entries: checked by creating (and removing)
  a temporary folder there, which is what the write will do, so a read-only filesystem,
  missing permissions or a full inode table show up now rather than after the work.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from trajopt.core.errors import ProblemError

#: Prefix of the probe folders created (and removed at once) to test that a folder is
#: writable.
PROBE_PREFIX = ".trajopt-probe-"

#: Why an existing folder may not be taken as an output (None: it may).
ReasonNotOurs = Callable[[Path], str | None]


def cannot_write(folder: Path) -> str | None:
    """Why new entries cannot be made in the existing folder ``folder`` (None when they
    can): a probe folder is created there and removed."""
    try:
        probe = tempfile.mkdtemp(prefix=PROBE_PREFIX, dir=folder)
    except OSError as e:
        return e.strerror or type(e).__name__
    try:
        os.rmdir(probe)
    except OSError:
        pass  # the folder was replaced meanwhile (another save's exchange): still writable
    return None


def _below_a_file(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` that is not a folder, if any."""
    for parent in path.parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def _nearest_existing(path: Path) -> Path:
    for parent in path.parents:
        if parent.is_dir():
            return parent
    return Path(path.anchor or ".")


def missing_folders(path: Path) -> list[Path]:
    """The folders ``mkdir -p path`` would create, outermost first (absolute paths)."""
    path = Path(os.path.abspath(path))
    out = []
    for p in [path, *path.parents]:
        if p.exists():
            break
        out.append(p)
    return out[::-1]


def _error(path: Path, flag: str, message: str, fix: str) -> ProblemError:
    return ProblemError(message, file=path, field=flag, fix=fix)


def check_output_folder(path: str | Path, flag: str, reason_not_ours: ReasonNotOurs,
                        *, example: str = "results", replaced: bool = True) -> list[Path]:
    """Check that the folder ``path`` can be written as an output (see the module
    docstring), before any work.

    Parameters
    ----------
    path
        The folder the command writes (``--out``).
    flag
        The option that named it (``"--out"``), named in the error.
    reason_not_ours
        For an existing folder: why it may not be taken (a sentence), or None when it may
        (e.g. it is empty, or holds a previous result of this kind).
    example
        A folder name for the fix's example.
    replaced
        Whether the folder is replaced whole (a result: a symbolic link would be replaced,
        not its target, so it is refused) or written into (a sweep folder).

    Returns
    -------
    The folders that writing ``path`` will create (its missing parents and itself),
    outermost first, absolute.

    Raises
    ------
    ProblemError
        Naming ``path``, ``flag`` and the fix.
    """
    p = Path(path)
    here = Path.cwd().resolve()
    where = p.resolve()
    if where == here or where in here.parents:
        what = "the current folder" if where == here else "a parent of the current folder"
        raise _error(p, flag, f"is {what}; trajopt writes its output as a folder of its "
                     "own and replaces that folder whole",
                     f"name a new folder, e.g. {flag} {example}")
    if p.is_symlink() and not p.exists():
        raise _error(p, flag, "is a broken symbolic link", "name a new folder, or fix the link")
    if p.is_symlink() and replaced:
        raise _error(p, flag, f"is a symbolic link (to {os.readlink(p)}); a result replaces "
                     "its folder whole, which would replace the link, not its target",
                     f"name the folder itself, e.g. {flag} {p.resolve()}")
    if p.exists() and not p.is_dir():
        raise _error(p, flag, "is a file, not a folder (it is left untouched)",
                     f"name a folder, e.g. {flag} {example}")
    blocker = _below_a_file(p)
    if blocker is not None:
        raise _error(p, flag, f"is below {blocker}, which is a file, not a folder",
                     f"name a folder outside it, e.g. {flag} {example}")
    if p.is_dir():
        why = reason_not_ours(p)
        if why:
            raise _error(p, flag, why, f"name a new or an empty folder, e.g. {flag} "
                         f"{example}, or move those files away (trajopt never deletes them)")
        targets = [p, p.parent if p.parent.is_dir() else _nearest_existing(p)]
    else:
        targets = [_nearest_existing(p)]
    for t in dict.fromkeys(targets):
        why = cannot_write(t)
        if why:
            raise _error(p, flag, f"cannot be written: no new entry can be made in {t} "
                         f"({why})", f"name a folder you can write, e.g. {flag} "
                         f"~/{example}")
    return missing_folders(p)


def check_output_file(path: str | Path, flag: str, *,
                      reason_not_ours: ReasonNotOurs | None = None,
                      created: Iterable[Path] = (), example: str = "out.rrd") -> None:
    """Check that the file ``path`` can be written as an output, before any work: its
    folder exists (or is in ``created``, the folders the same command makes), is
    writable, and ``path`` is not a folder (nor, when ``reason_not_ours`` says so, a file
    that is not an output of this kind).

    Raises
    ------
    ProblemError
        Naming ``path``, ``flag`` and the fix (``mkdir -p FOLDER`` for a missing folder).
    """
    p = Path(path)
    if p.is_dir():
        raise _error(p, flag, "is a folder, not a file", f"name a file, e.g. {flag} "
                     f"{p / example}")
    if p.is_symlink() and not p.exists():
        raise _error(p, flag, "is a broken symbolic link", "name a new file, or fix the link")
    if p.exists() and reason_not_ours is not None:
        why = reason_not_ours(p)
        if why:
            raise _error(p, flag, why, f"name a new file, e.g. {flag} {example}, or move "
                         "it away (trajopt never deletes it)")
    blocker = _below_a_file(p)
    if blocker is not None:
        raise _error(p, flag, f"is below {blocker}, which is a file, not a folder",
                     f"name a file in a folder, e.g. {flag} {example}")
    folder = Path(os.path.abspath(p)).parent
    if not folder.is_dir():
        if folder in {Path(os.path.abspath(c)) for c in created}:
            return  # an output folder of the same command: made before the file is written
        raise _error(p, flag, f"is in the folder {p.parent}, which does not exist (trajopt "
                     "makes no folder for it)", f"mkdir -p {p.parent}")
    why = cannot_write(folder)
    if why:
        raise _error(p, flag, f"cannot be written: no new file can be made in {p.parent} "
                     f"({why})", f"name a file in a folder you can write, e.g. {flag} "
                     f"~/{example}")
