"""Bounded time, clean interrupts and solver accounting for one solve.

:func:`trajopt.solve` runs every planner inside a :class:`Deadline` (:meth:`Deadline.activate`);
this module is the ONE place that decides whether a solve must stop:

- planners need not ask: :meth:`trajopt.core.progress.Progress.update` (called once per step,
  window, round or outer iteration by every planner) calls :func:`check`, and so does the
  Ipopt backend's iteration callback (it returns "stop" to Ipopt, then :func:`check`
  raises once Ipopt has returned) and every conic backend after its solve;
- :func:`check` raises :class:`TimeLimitReached` once the time limit has passed and
  :class:`KeyboardInterrupt` after a Ctrl-C (SIGINT); :func:`trajopt.solve` turns the first
  into a ``stalled`` result holding the states reported so far (a whole, judged result),
  the second ends the solve (the CLI exits 130, nothing saved);
- conic backends cap their own solver's time limit at :func:`remaining` and run large
  programs in a worker thread (:func:`run_interruptible`), and NLP backends build and
  solve every Ipopt program there, so that neither a Ctrl-C nor the time limit waits for a
  long Clarabel or OSQP factorisation, CasADi's derivative build or one long Ipopt
  iteration (the worker is left behind; the CLI ends with :func:`exit_if_abandoned`).

SIGINT: while a deadline is active in the main thread, a handler is installed that sets a
process-wide flag and raises :class:`KeyboardInterrupt` -- except inside a native solver
call that looks at the flag itself (:func:`native`: Ipopt, whose iteration callback returns
"stop"). CasADi would swallow an exception raised in its callback (with a warning, and
Ipopt returning ``NonIpopt_Exception_Thrown``, which a planner could retry with another
barrier strategy and end ``reached``); the backend raises once Ipopt has returned.

Time limit: the limit is checked at those points, and a backstop catches the stretches
between them (a long Python loop over thousands of vehicles, building a large program's
expressions): the outermost activation in the main thread arms a real-time timer whose
SIGALRM raises :class:`TimeLimitReached` :data:`GRACE_S` after the limit, wherever the
Python code is, as a Ctrl-C raises :class:`KeyboardInterrupt` (inside :func:`native` it
waits for the call to return). So a solve ends by its limit + :data:`GRACE_S` + the
longest single native call that runs in the main thread (long ones run in
:func:`run_interruptible`'s worker). An outermost solve's planner gets
``1 - FINISH_SHARE`` of the limit: the rest is for judging and saving what it kept, so
that the judged result, not only the plan, is out by the limit.

Solver accounting: every backend reports the status of each call to :func:`record`; the
active deadline counts calls, failures (``error``, ``max_iter``, ``unbounded``, a point with
NaN) and inaccurate answers, and :func:`trajopt.solve` puts them into the summary
(``solver_calls``, ``solver_failures``, ``solver_inaccurate``). A nested solve (the NLP's
warm start runs ``relax``) shares its parent's time budget and adds its counts to the
parent's.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, TypeVar

from trajopt.core.errors import TrajoptError

T = TypeVar("T")


class TimeLimitReached(TrajoptError):
    """The solve ran out of its time limit (:func:`trajopt.solve` returns a ``stalled``
    result with what was computed so far)."""


@dataclass
class SolverCounts:
    """Solver calls of one solve, by what they returned."""

    calls: int = 0  #: every call of a solver backend
    failures: int = 0  #: no usable point: error, max_iter, unbounded, NaN in the point
    inaccurate: int = 0  #: a point of reduced accuracy (Ipopt acceptable, Clarabel almost)
    infeasible: int = 0  #: the solver reported the (step's) program infeasible
    by_backend: dict[str, list[int]] = field(default_factory=dict)  #: name -> [calls, fail, inacc]

    def add(self, other: SolverCounts) -> None:
        """Add ``other``'s counts to these."""
        self.calls += other.calls
        self.failures += other.failures
        self.inaccurate += other.inaccurate
        self.infeasible += other.infeasible
        for k, v in other.by_backend.items():
            mine = self.by_backend.setdefault(k, [0, 0, 0])
            for i in range(3):
                mine[i] += v[i]

    def summary(self) -> dict[str, int]:
        """The summary fields (``solver_calls``, ``solver_failures``, ``solver_inaccurate``)."""
        return {"solver_calls": self.calls, "solver_failures": self.failures,
                "solver_inaccurate": self.inaccurate}


_ACTIVE: contextvars.ContextVar[Deadline | None] = contextvars.ContextVar(
    "trajopt_deadline", default=None)
_INTERRUPTED = threading.Event()  #: set by the SIGINT handler, cleared by a new solve
_CLOCK: contextvars.ContextVar[float | None] = contextvars.ContextVar(
    "trajopt_clock", default=None)  #: set by :func:`clock_from`


@contextlib.contextmanager
def clock_from(t0: float | None) -> Iterator[None]:
    """Count the time limit of a solve started in the block from ``t0``
    (:func:`time.monotonic` seconds; None: from the planner's start, the default) instead
    of from the planner's start: ``trajopt solve`` counts its ``--time-limit`` from the
    command's start, so loading a file of thousands of vehicles is inside the budget. Only
    an outermost solve reads it."""
    token = _CLOCK.set(t0)
    try:
        yield
    finally:
        _CLOCK.reset(token)


#: Share of an outermost solve's time limit kept for what follows the planner: judging the
#: kept states and saving them (on teams of thousands, seconds). The planner stops at
#: ``(1 - FINISH_SHARE)`` of the limit, so the judged result is out by the limit.
FINISH_SHARE = 0.1
#: Oldest process start :func:`process_started` believes, seconds before now (a larger age
#: means a clock it cannot compare, and the caller's "now" is used).
MAX_START_AGE_S = 600.0


def process_started() -> float:
    """:func:`time.monotonic` of this process's start (Linux: ``/proc/self/stat``, to the
    kernel's clock tick), so that ``trajopt solve --time-limit`` counts the interpreter's
    start-up and imports too, as a user timing the command does; the current time where
    the start cannot be read."""
    import os

    now = time.monotonic()
    try:
        with open("/proc/self/stat", "rb") as f:
            stat = f.read()
        # field 22, starttime in clock ticks since boot (the name, field 2, may hold spaces)
        ticks = int(stat[stat.rindex(b")") + 2:].split()[19])
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return now
    return now - age if 0.0 <= age <= MAX_START_AGE_S else now


_NATIVE = threading.local()  #: depth of :func:`native` blocks in this thread


def _on_sigint(signum: int, frame: Any) -> None:
    _INTERRUPTED.set()
    if not getattr(_NATIVE, "depth", 0):
        raise KeyboardInterrupt


@contextlib.contextmanager
def native() -> Iterator[None]:
    """Mark a call into a solver that polls :func:`should_stop` itself (Ipopt's iteration
    callback): a Ctrl-C inside only sets the flag, and the caller raises after the call."""
    _NATIVE.depth = getattr(_NATIVE, "depth", 0) + 1
    try:
        yield
    finally:
        _NATIVE.depth -= 1


class Deadline:
    """The time budget of one solve (``limit_s`` seconds from creation, None: unbounded),
    the interrupt flag and the solver counts. See the module docstring."""

    def __init__(self, limit_s: float | None = None) -> None:
        if limit_s is not None and not (limit_s > 0 and math.isfinite(limit_s)):
            raise ValueError(f"time limit must be a positive number of seconds, not {limit_s}")
        self.limit_s = limit_s
        self.t0 = time.monotonic()
        self.expires = math.inf if limit_s is None else self.t0 + limit_s
        self.counts = SolverCounts()
        self._parent: Deadline | None = None

    def remaining(self) -> float:
        """Seconds left (``inf`` without a limit; 0 once expired)."""
        return max(0.0, self.expires - time.monotonic())

    def expired(self) -> bool:
        """Whether the time limit (this one's or an enclosing solve's) has passed."""
        return time.monotonic() >= self.expires

    def should_stop(self) -> bool:
        """Whether the solve must stop now (interrupted or out of time)."""
        return _INTERRUPTED.is_set() or self.expired()

    def check(self) -> None:
        """Raise :class:`KeyboardInterrupt` after a Ctrl-C, :class:`TimeLimitReached`
        once the limit has passed; return otherwise."""
        if _INTERRUPTED.is_set():
            raise KeyboardInterrupt
        if self.expired():
            raise TimeLimitReached(self.message())

    def message(self) -> str:
        """Why the solve stopped, in words."""
        lim = self.limit_s if self.limit_s is not None else (
            self._parent.limit_s if self._parent is not None else None)
        return (f"time limit of {lim:g} s reached" if lim is not None
                else "time limit reached")

    @contextlib.contextmanager
    def activate(self) -> Iterator[Deadline]:
        """Make this the :func:`current` deadline while the block runs.

        Inside an enclosing deadline this one expires no later than it, and its solver
        counts are added to it at the end. The outermost activation in the main thread
        installs the SIGINT handler (when the default one is in place) and clears the
        interrupt flag of an earlier, caught interrupt."""
        parent = _ACTIVE.get()
        handler_installed = False
        previous: Any = None
        alarm: Any = None
        if parent is not None:
            self._parent = parent
            self.expires = min(self.expires, parent.expires)
        else:
            _INTERRUPTED.clear()
            start = _CLOCK.get()
            if self.limit_s is not None:
                if start is not None:
                    self.t0 = min(self.t0, start)
                self.expires = self.t0 + self.limit_s * (1.0 - FINISH_SHARE)
            if threading.current_thread() is threading.main_thread():
                previous = signal.getsignal(signal.SIGINT)
                if previous is signal.default_int_handler:
                    signal.signal(signal.SIGINT, _on_sigint)
                    handler_installed = True
                alarm = self._arm_alarm()
        token = _ACTIVE.set(self)
        try:
            yield self
        finally:
            _ACTIVE.reset(token)
            if parent is not None:
                parent.counts.add(self.counts)
            if handler_installed:
                signal.signal(signal.SIGINT, previous)
            if alarm is not None:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
                signal.signal(signal.SIGALRM, alarm)

    def _arm_alarm(self) -> Any:
        """The backstop of the time limit (module docstring, "Time limit"): a real-time
        timer whose SIGALRM raises :class:`TimeLimitReached` in the main thread
        :data:`GRACE_S` after the limit, wherever the Python code is (a long expression
        build, a loop over thousands of vehicles), again every :data:`GRACE_S` until the
        solve ends. Armed only for a finite limit when SIGALRM has its default handler and
        no timer runs (pytest-timeout's, a caller's ``signal.alarm``); returns the
        handler to put back, or None when not armed."""
        if not math.isfinite(self.expires) or not hasattr(signal, "setitimer"):
            return None
        if signal.getsignal(signal.SIGALRM) not in (signal.SIG_DFL, None) or \
                signal.getitimer(signal.ITIMER_REAL)[0] > 0:
            return None

        def on_alarm(signum: int, frame: Any) -> None:
            if getattr(_NATIVE, "depth", 0):  # a native call that polls the flag itself
                signal.setitimer(signal.ITIMER_REAL, POLL_S)
                return
            signal.setitimer(signal.ITIMER_REAL, GRACE_S)  # again, if this one is caught
            raise TimeLimitReached(self.message())

        previous = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, self.remaining() + GRACE_S)
        return previous


def current() -> Deadline | None:
    """The deadline of the solve running in this context (None outside :func:`trajopt.solve`)."""
    return _ACTIVE.get()


def check() -> None:
    """:meth:`Deadline.check` of the running solve; after a Ctrl-C it raises even outside
    one. The single stop test every planner goes through (via
    :meth:`trajopt.core.progress.Progress.update`) and every backend calls after a solve."""
    d = _ACTIVE.get()
    if d is not None:
        d.check()
    elif _INTERRUPTED.is_set():
        raise KeyboardInterrupt


def should_stop() -> bool:
    """Whether the running solve must stop (for solver callbacks that cannot raise)."""
    d = _ACTIVE.get()
    return _INTERRUPTED.is_set() or (d is not None and d.expired())


def interrupted() -> bool:
    """Whether a Ctrl-C arrived during the running solve."""
    return _INTERRUPTED.is_set()


#: Words in a native solver's status that mean it caught a Ctrl-C itself (OSQP and SCS
#: install their own SIGINT handler while they iterate and return "interrupted": the
#: signal never reaches Python's handler).
INTERRUPTED_STATUS = "interrupt"


def note_native_interrupt(raw_status: object) -> None:
    """Set the interrupt flag when ``raw_status`` says the solver caught a Ctrl-C itself
    (:data:`INTERRUPTED_STATUS`), so the solve stops as after any Ctrl-C."""
    if INTERRUPTED_STATUS in str(raw_status).lower():
        _INTERRUPTED.set()


def remaining() -> float:
    """Seconds left to the running solve (``inf`` without a limit or outside a solve)."""
    d = _ACTIVE.get()
    return math.inf if d is None else d.remaining()


def record(backend: str, status: Any) -> None:
    """Count one solver call of ``backend`` that returned ``status`` (a
    :class:`trajopt.backends.SolveStatus`) in the running solve."""
    d = _ACTIVE.get()
    if d is None:
        return
    c = d.counts
    row = c.by_backend.setdefault(backend, [0, 0, 0])
    c.calls += 1
    row[0] += 1
    s = str(status)
    if s in ("error", "max_iter", "unbounded"):
        c.failures += 1
        row[1] += 1
    elif s == "inaccurate":
        c.inaccurate += 1
        row[2] += 1
    elif s == "infeasible":
        c.infeasible += 1


#: Programs with at least this many nonzeros in ``A`` (and ``P``) are solved in a worker
#: thread by :func:`run_interruptible`: below it a solve takes milliseconds, and starting a
#: thread (~0.1 ms) would cost more than the per-step programs themselves.
THREAD_NNZ = 20_000
#: How often the waiting main thread looks for a Ctrl-C, seconds.
POLL_S = 0.05
#: How long past the time limit the main thread waits for a worker of
#: :func:`run_interruptible` before it leaves it, seconds: a solver whose own time limit
#: was capped at :func:`remaining` returns within it (no thread left behind).
GRACE_S = 0.5


_ABANDONED: list[threading.Thread] = []  #: workers left running by an interrupt


def exit_if_abandoned(code: int) -> None:
    """End the process now with ``code`` if an interrupted or time-limited solve left a
    solver working in a worker thread (:func:`run_interruptible`). The interpreter's normal
    exit would either wait for it or, finalising under it, abort the process (the native
    solver cannot be unwound); the console script (:func:`trajopt.cli.console`) calls this
    after every command. Only a program that owns its process may call it. Standard
    streams are flushed first; returns when no solve was abandoned. (Not "when no
    abandoned worker is alive": after a signal interrupted ``join``, Python 3.11 may mark
    a running thread stopped, bpo-45274; a worker interrupted inside ``start()`` is not
    alive yet.)"""
    if not _ABANDONED:
        return
    import os
    import sys

    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def run_interruptible(fn: Callable[[], T], size: int, *, force: bool = False) -> T:
    """``fn()``, in a worker thread when ``size`` (nonzeros of the program) is at least
    :data:`THREAD_NNZ` (or ``force``: a call that may take long whatever its size, such as
    building an Ipopt solver) and this is the main thread of a solve, so that a Ctrl-C is
    seen within :data:`POLL_S` and the time limit within :data:`GRACE_S` even while native
    code (Clarabel, OSQP, CasADi's derivatives, Ipopt: they release the GIL but never look
    at signals) works on a large program. The worker runs in a copy of the caller's
    context, so :func:`current`, :func:`should_stop` and the running progress are the
    caller's there too.

    On a Ctrl-C the caller gets :class:`KeyboardInterrupt`; once the time limit has passed
    by :data:`GRACE_S` (a solver capped at :func:`remaining` has returned by then, an
    uninterruptible setup or derivative build has not) it gets
    :class:`TimeLimitReached`. Either way the worker is left to finish on its own (a daemon
    thread that no one waits for); a program should end with :func:`exit_if_abandoned`, as
    the CLI does after every command."""
    d = _ACTIVE.get()
    if (size < THREAD_NNZ and not force) or d is None or \
            threading.current_thread() is not threading.main_thread():
        return fn()
    box: dict[str, Any] = {}
    ctx = contextvars.copy_context()

    def work() -> None:
        try:
            box["value"] = ctx.run(fn)
        except BaseException as e:  # handed to the caller below
            box["error"] = e

    th = threading.Thread(target=work, name="trajopt-solver", daemon=True)
    try:
        th.start()  # returns once the worker runs (a setup holding the GIL delays that)
        while th.is_alive():
            th.join(POLL_S)  # the SIGINT handler may raise in here
            if _INTERRUPTED.is_set():
                raise KeyboardInterrupt
            if th.is_alive() and time.monotonic() >= d.expires + GRACE_S:
                raise TimeLimitReached(d.message())
    except BaseException:
        # also when the interrupt came inside th.start(), before the thread counted as
        # alive: it may still be starting the native solver
        _ABANDONED.append(th)
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]
