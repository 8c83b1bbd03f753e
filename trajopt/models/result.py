"""Results: sampled trajectories, solver statistics and the judged summary.

Saved layout (``Result.save(out)``; written whole or not at all, replacing only a
previous result)::

    out/summary.json      the summary (one JSON object, see docs/results.md)
    out/trajectory.npz    t (K,) s; x (K, n, d) m  or  q (K, n, 4) scalar-last;
                          radii (n,) m; safety_radii (n,) m; targets (n, d|4);
                          plus method-specific arrays (u, w, tau, ...)
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.core.errors import ProblemError
from trajopt.core.outputs import PROBE_PREFIX
from trajopt.models.problem import Problem
from trajopt.models.state import POSITIONS, QUATERNIONS, StateKind


class Status(StrEnum):
    """The verdict of a run (``summary["status"]``)."""

    REACHED = "reached"  #: every agent at its target, no collision, no violation, kept radii kept
    STALLED = "stalled"  #: no collision, but some agent did not arrive within the budget
    INFEASIBLE = "infeasible"  #: the solver proved (or reported) the problem infeasible
    COLLIDED = "collided"  #: a collision or a hard-constraint violation occurred
    #: no collision, but the run entered a kept safety radius (r* + E where E is a margin)
    UNSAFE = "unsafe"
    ERROR = "error"  #: the solver failed (numerical trouble, exception, time-out)


class Outcome(StrEnum):
    """What the planner itself reports, before the metrics judge the trajectory."""

    CONVERGED = "converged"
    STALLED = "stalled"
    INFEASIBLE = "infeasible"
    ERROR = "error"


class Guarantee(StrEnum):
    """The safety rule a method declares that every trajectory it plans keeps (its
    :class:`trajopt.planners.Method`'s ``guarantee``): its family's one rule, stated in the
    family's doc ("The one safety rule"), which the family's judge checks independently."""

    #: nothing promised: a baseline that plans no avoidance, or a flight of another plan
    #: (judged against its tracking budget, docs/tracking.md)
    NONE = "none"
    #: positions: every pair at least the sum of the kept radii apart and every vehicle its
    #: kept radius from every obstacle (r* + E, or r* where E is a detection width), on the
    #: continuous straight segments (judge: ``min_safety_clearance`` >= -SAFETY_TOL)
    KEPT_RADII = "kept_radii"
    #: sphere: every constrained pair at least its separation beta apart and every vehicle
    #: at least alpha from every keep-out cone's axis, on the great-circle arcs (judge:
    #: ``min_clearance`` >= -VIOLATION_TOL rad)
    SEPARATION = "separation"
    #: attitudes: every camera at least the keep-out angle theta out of every active
    #: keep-out cone, on the slerp between samples (judge: ``min_cone_margin_deg`` >= 0)
    KEEP_OUT = "keep_out"


@dataclass
class Result:
    """One run of one method on one problem.

    Attributes
    ----------
    problem, method
        What was solved and how.
    outcome
        The planner's own report (:class:`Outcome`).
    t
        Sample times, shape (K,), seconds.
    x
        Positions, shape (K, n, d), metres (positions, sphere, tracking families).
    q
        Attitudes, shape (K, n, 4), unit quaternions scalar-last (attitudes family).
    targets
        What the run is judged against: shape (n, d) positions or (n, 4) quaternions.
    radii, safety_radii
        Physical radii r* and safety radii r* + E used by the metrics, shape (n,), m.
    solve_wall_s
        Wall time of the solve, seconds.
    stats
        Solver statistics (``steps``, ``iterations``, ``avoidance_attempts``, solver
        names, objective values ...): JSON-serialisable scalars.
    arrays
        Further named arrays saved in the npz (controls ``u``, rates ``w`` ...).
    message
        Human note from the planner (why it stalled, the solver's status text).
    summary
        The judged summary, filled by :func:`trajopt.metrics.evaluate`.
    parts
        The results this one was composed from, by role (a tracking run's ``"plan"``): the
        judge judges them too (a tracking summary's ``plan_status``). Not saved.
    """

    problem: Problem
    method: str
    outcome: Outcome
    t: np.ndarray
    x: np.ndarray | None = None
    q: np.ndarray | None = None
    targets: np.ndarray | None = None
    radii: np.ndarray | None = None
    safety_radii: np.ndarray | None = None
    solve_wall_s: float = 0.0
    stats: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    message: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    parts: dict[str, Result] = field(default_factory=dict)

    @property
    def status(self) -> Status:
        """The verdict (after :func:`trajopt.metrics.evaluate`)."""
        return Status(self.summary["status"]) if "status" in self.summary else Status.ERROR

    @property
    def state_kind(self) -> StateKind:
        """The kind of state this result holds (:mod:`trajopt.models.state`): the
        problem's ``state`` when its field (``x`` or ``q``) is set, else whichever of
        ``x`` (positions) and ``q`` (quaternions) is."""
        kind = getattr(self.problem, "state", POSITIONS)
        if getattr(self, kind.key) is not None:
            return kind
        return QUATERNIONS if self.x is None and self.q is not None else POSITIONS

    @property
    def states(self) -> np.ndarray:
        """``x`` or ``q``, whichever the family uses (:attr:`state_kind`)."""
        s = getattr(self, self.state_kind.key)
        if s is None:
            raise ValueError("this result holds no trajectory")
        return s

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Sample the trajectory at time(s) ``t`` (seconds), clamped to the run.

        Between samples the state follows :meth:`StateKind.interpolate` of
        :attr:`state_kind`: positions the straight segments the metrics check;
        quaternions normalised linear interpolation on the shorter arc; the unit vectors
        of the sphere family likewise (a point of the great-circle arc).
        """
        tt = np.clip(np.atleast_1d(np.asarray(t, float)), self.t[0], self.t[-1])
        k = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, len(self.t) - 2)
        if len(self.t) < 2:
            out = np.repeat(self.states[:1], len(tt), axis=0)
        else:
            s = ((tt - self.t[k]) / np.maximum(self.t[k + 1] - self.t[k], 1e-300))[:, None, None]
            out = self.state_kind.interpolate(self.states[k], self.states[k + 1], s)
        return out[0] if np.ndim(t) == 0 else out

    def trajectory_arrays(self) -> dict[str, np.ndarray]:
        """Everything that goes into ``trajectory.npz``."""
        out: dict[str, np.ndarray] = {"t": np.asarray(self.t, float)}
        for name in ("x", "q", "targets", "radii", "safety_radii"):
            v = getattr(self, name)
            if v is not None:
                out[name] = np.asarray(v)
        for k, v in self.arrays.items():
            if k in out:
                raise ValueError(f"extra array '{k}' would overwrite a standard one")
            out[k] = np.asarray(v)
        return out

    def save(self, out: str | Path) -> Path:
        """Write ``summary.json`` and ``trajectory.npz`` into the folder ``out``.

        ``out`` may be new (its missing parents are made), empty, or hold a previous
        result (:func:`not_a_result` is None for it), which is replaced; anything else (a
        file, a folder holding other files) is a :class:`ProblemError` and is left
        untouched. The files are written into a temporary sibling folder first, and only
        when both are complete does it take ``out``'s place (:func:`replace_folder`): at
        every instant a whole result exists, the previous one or the new one. What a save
        killed half-way (SIGKILL: no chance to clean up) left beside ``out`` is set right
        first (:func:`recover_folder`).
        """
        if not self.summary:
            raise ValueError("evaluate the result (trajopt.metrics.evaluate) before saving")
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        recover_folder(out)
        check_replaceable(out)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
        _IN_FLIGHT.add(tmp.name)
        tmp.chmod(0o777 & ~_UMASK)  # mkdtemp makes it private; a result folder is not
        try:
            np.savez_compressed(tmp / "trajectory.npz", **self.trajectory_arrays())
            (tmp / "summary.json").write_text(json.dumps(self.summary, indent=2) + "\n")
            _fsync_folder(tmp)
            _fault("written")
            replace_folder(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        finally:
            _IN_FLIGHT.discard(tmp.name)
        return out


#: The files of a saved result folder.
RESULT_FILES = ("summary.json", "trajectory.npz")


def not_a_result(folder: str | Path) -> str | None:
    """Why the existing folder ``folder`` may not be replaced by a result (None when it
    may: it is empty, or holds only a result's files)."""
    names = sorted(os.listdir(folder))
    # a writability probe left by a killed check is ours, not the user's
    others = [n for n in names if n not in RESULT_FILES and not n.startswith(PROBE_PREFIX)]
    if not others:
        return None
    shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
    return f"holds files that are not a trajopt result ({shown})"


def check_replaceable(out: str | Path, field: str = "out") -> None:
    """Raise :class:`ProblemError` unless a result may be saved to ``out``: a new path, an
    empty folder or a previous result (never a file, never a folder of other files)."""
    out = Path(out)
    if out.is_symlink():
        raise ProblemError("is a symbolic link (it is left untouched)", file=out,
                           field=field, fix="name the folder itself, or a new folder")
    if out.exists() and not out.is_dir():
        raise ProblemError("is a file, not a result folder (it is left untouched)", file=out,
                           field=field, fix="name a new folder")
    if out.is_dir():
        why = not_a_result(out)
        if why:
            raise ProblemError(why, file=out, field=field, fix="name a new or an empty "
                               "folder, or move those files away (trajopt never deletes them)")


#: Test seam: ``_fault_hook(point)`` is called at each step of a save (``"written"``,
#: ``"exchanged"``, ``"backed_up"``, ``"replaced"``), so a test can kill the process there.
_fault_hook: Callable[[str], None] | None = None
#: Whether :func:`replace_folder` may swap folders in one step (Linux ``renameat2``).
_EXCHANGE = True
_RENAME_EXCHANGE = 2  # renameat2 flag (linux/fs.h)
_AT_FDCWD = -100
#: Names of this process's temporaries still being written (:func:`recover_folder` must
#: not take them for a killed save's: in a container every run may have the same pid).
_IN_FLIGHT: set[str] = set()
#: The process's umask, read once at import (reading it means setting it, which is not
#: safe once other threads create files).
_UMASK = os.umask(0)
os.umask(_UMASK)


def _fsync_folder(folder: Path) -> None:
    """Flush the files of ``folder`` and the folder itself to the disk, so a renamed
    result is whole after a power loss too (not only after SIGKILL)."""
    for f in folder.iterdir():
        fd = os.open(f, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _foreign(folder: Path, out: Path) -> ProblemError | None:
    """The error to raise when the previous content of ``out``, now at ``folder``, holds
    files that are not a result's (put there by someone else while the new result was
    being written): None when it is only a previous result."""
    why = not_a_result(folder)
    if why is None:
        return None
    return ProblemError(f"{why}, put there while the result was being written (they are "
                        "left in place and the result was not saved)", file=out,
                        field="out", fix="name a new folder, or move those files away")


def _remove_result(folder: Path) -> None:
    """Remove a folder known to hold only a result's files, by name (never a blind
    ``rmtree`` of something not re-listed)."""
    for name in RESULT_FILES:
        (folder / name).unlink(missing_ok=True)
    for probe in folder.glob(PROBE_PREFIX + "*"):
        with contextlib.suppress(OSError):
            probe.rmdir()
    try:
        folder.rmdir()
    except OSError:
        pass  # something appeared since the listing: leave it (recover_folder reports)


def _fault(point: str) -> None:
    if _fault_hook is not None:
        _fault_hook(point)


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` in one step (``renameat2(RENAME_EXCHANGE)``);
    False where the system cannot (not Linux, old kernel or libc, a filesystem without
    it), and nothing moved."""
    if not _EXCHANGE or not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    if err == errno.ENOENT:
        raise FileNotFoundError(err, os.strerror(err), str(b))
    raise OSError(err, os.strerror(err), str(b))


def replace_folder(new: Path, out: Path) -> None:
    """Put the complete folder ``new`` in ``out``'s place, keeping a whole folder at every
    instant.

    Where the system swaps two folders in one step (Linux), ``new`` and ``out`` are
    swapped and the previous content (now at ``new``) removed: ``out`` is never missing.
    Elsewhere the previous ``out`` is renamed to ``.<name>.old-<pid>`` first, then ``new``
    to ``out``; a process killed between the two renames leaves the previous result whole
    in the backup, which :func:`recover_folder` (the next save, or a reader) puts back.
    """
    for _ in range(3):  # another process may create `out` between the test and the move
        if not out.exists():
            try:
                os.rename(new, out)
                return
            except OSError as e:
                if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
                continue
        try:
            swapped = _exchange(new, out)
        except FileNotFoundError:  # `out` removed by another process since the test
            continue
        if swapped:
            _fault("exchanged")
            err = _foreign(new, out)
            if err is not None:
                _exchange(new, out)  # its own inverse: the user's files back, in one step
                raise err
            _remove_result(new)
            return
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-",
                                    dir=out.parent))
        _IN_FLIGHT.add(old.name)
        try:
            os.replace(out, old)
            _fault("backed_up")
            err = _foreign(old, out)
            if err is not None:
                os.replace(old, out)
                raise err
            os.replace(new, out)
            _fault("replaced")
            _remove_result(old)
        finally:
            _IN_FLIGHT.discard(old.name)
        return
    raise FileExistsError(errno.EEXIST, "kept being created by another process", str(out))


def write_whole(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Write one file whole or not at all: ``write`` fills a temporary beside ``path``
    (``.<name>.tmp-<pid>-*``), which then replaces ``path`` in one step; on any failure the
    temporary is removed and the error raised. Returns ``path``."""
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    tmp.chmod(0o666 & ~_UMASK)  # mkstemp makes it private; the file it becomes is not
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return True
    return True


def recover_folder(out: str | Path) -> list[Path]:
    """Set right what saves to ``out`` that were killed (SIGKILL) left beside it, once
    their process is gone (a save still running is left alone): a ``.<name>.old-<pid>``
    backup is put back in ``out``'s place when ``out`` is missing (the save was killed
    between its two renames, :func:`replace_folder`), else removed; temporaries
    ``.<name>.tmp-<pid>-*`` (being written, or the previous result after a swap) are
    removed. Returns the paths removed or restored."""
    out = Path(out)
    done: list[Path] = []
    if not out.parent.is_dir():
        return done
    prefix = f".{out.name}."
    stale: list[tuple[str, Path]] = []
    for p in out.parent.iterdir():
        rest = p.name[len(prefix):] if p.name.startswith(prefix) else None
        if rest is None or not p.is_dir():
            continue
        kind, _, tail = rest.partition("-")
        pid_text = tail.split("-")[0] if kind in ("tmp", "old") else ""
        if not pid_text.isdigit() or p.name in _IN_FLIGHT:
            continue
        if int(pid_text) != os.getpid() and _pid_alive(int(pid_text)):
            continue  # another process's save, still running (on this machine)
        stale.append((kind, p))
    for kind, p in sorted(stale, key=lambda e: e[0] != "old"):  # backups first
        if kind == "old" and not out.exists():
            os.replace(p, out)
        else:
            shutil.rmtree(p, ignore_errors=True)
        done.append(p)
    return done


def load_result_arrays(folder: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a saved result back: (summary dict, arrays dict)."""
    folder = Path(folder)
    recover_folder(folder)
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "trajectory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return summary, arrays
