"""Progress reporting for long solves: a tqdm bar on a terminal, and one plain line every
few seconds on stderr when it is not one (a pipe, a log file, CI); and the optional
per-step state hook (``on_step``) that live recordings listen to.

What the bar counts is what is known about the solve, not a step budget it will rarely use:

- a per-step planner that gives :meth:`Progress.start` its ``target`` (the states it steers
  to) shows the share of the initial distance to go that is covered, updated from the
  states it reports (:meth:`Progress.report`), with the distance left beside it;
- planners with natural units (tour legs, receding windows, active-set rounds) count those;
- an Ipopt solve shows its iterations, objective and infeasibility as they happen (the
  Ipopt backend's iteration callback calls :func:`active` 's :meth:`Progress.iteration`).

Off a terminal, an enabled progress writes a line every :func:`line_interval` seconds
(:data:`LINE_INTERVAL_S`, or ``$TRAJOPT_PROGRESS_S``) from a heartbeat thread, so a phase
that reports nothing for a while (one long Ipopt iteration, a Dask task) still shows the
time going on. When a bar or a line was shown, the run ends with one plain line on stderr
saying what it did; inside :func:`trajopt.planners.run` that line waits for the result and
counts the result's steps (an NLP's knots, not its one program).

:meth:`Progress.update` is also where a solve stops: it calls :func:`trajopt.core.deadline.check`
(time limit, Ctrl-C), so every planner, which updates once per step, window or round, stops
there without a check of its own; the states reported so far (:meth:`Progress.samples`) are
what a solve that ran out of time returns.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from trajopt.core import deadline

#: A solve shows its bar only once it has run this long, seconds.
SHOW_AFTER_S = 1.0
#: Resolution of the distance-covered bar (its total), so the bar moves smoothly.
DISTANCE_TICKS = 1000
#: Seconds between two progress lines when stderr is not a terminal (the first comes after
#: as long; a shorter run prints none).
LINE_INTERVAL_S = 5.0
#: Environment variable that sets the interval between progress lines, seconds.
INTERVAL_ENV = "TRAJOPT_PROGRESS_S"


def line_interval() -> float:
    """Seconds between two progress lines off a terminal: ``$TRAJOPT_PROGRESS_S`` when it
    is a positive number, else :data:`LINE_INTERVAL_S`."""
    try:
        v = float(os.environ.get(INTERVAL_ENV, ""))
    except ValueError:
        return LINE_INTERVAL_S
    return v if 0 < v < float("inf") else LINE_INTERVAL_S


def on_terminal() -> bool:
    """Whether stderr is a terminal (where a progress bar can redraw itself)."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False

_ACTIVE: contextvars.ContextVar[Progress | None] = contextvars.ContextVar(
    "trajopt_progress", default=None)


def active() -> Progress | None:
    """The :class:`Progress` of the solve running in this context (``None`` outside
    :func:`trajopt.solve`); solver backends report their iterations to it."""
    return _ACTIVE.get()


def distance_to_go(values: Mapping[str, np.ndarray], target: np.ndarray) -> float | None:
    """The largest distance of an agent to its target: metres for ``x`` (n, d), radians
    for ``q`` (n, 4; the angle between attitudes, sign-blind); ``None`` if neither."""
    if "x" in values and np.shape(values["x"]) == np.shape(target):
        return float(np.max(np.linalg.norm(np.asarray(values["x"]) - target, axis=-1)))
    if "q" in values and np.shape(values["q"]) == np.shape(target):
        dots = np.abs(np.sum(np.asarray(values["q"]) * target, axis=-1))
        return float(np.max(2.0 * np.arccos(np.clip(dots, 0.0, 1.0))))
    return None


@dataclass(frozen=True)
class StepState:
    """One state a planner reports while it runs (see :meth:`Progress.report`).

    Attributes
    ----------
    method
        The method running (set by :func:`trajopt.solve`; ``""`` when unknown).
    k
        Sample index of the state in the trajectory being built (0 = the initial state).
    t
        Its time, seconds (the result's ``t[k]``).
    values
        Read-only copies: ``x`` (n, d) metres or ``q`` (n, 4) scalar-last, plus optional
        per-agent extras (``u`` ...), shaped like one sample of the result's arrays.
    """

    method: str
    k: int
    t: float
    values: Mapping[str, np.ndarray]


#: A listener of reported states: ``hook(state)``.
StepHook = Callable[[StepState], None]


class Progress:
    """A step counter that shows long solves: a terminal progress bar for solves longer
    than a second, or, when stderr is not a terminal, a plain line every few seconds.

    Planners call :meth:`start` with the expected number of steps, :meth:`update` per step
    and :meth:`close` at the end. With ``enabled=False`` (the library default) nothing is
    shown; the CLI enables it for every solve. ``lines`` picks the display: None (default)
    a bar on a terminal and lines elsewhere, True lines, False a bar.

    Planners that can also call :meth:`report` with the state they have just computed;
    an ``on_step`` hook (e.g. :class:`trajopt.record.live.LiveRecorder`) receives it.
    """

    def __init__(self, enabled: bool = False, desc: str = "", on_step: StepHook | None = None,
                 method: str = "", *, lines: bool | None = None) -> None:
        self.enabled = enabled
        self.desc = desc
        self.on_step = on_step
        self.method = method
        self.lines = lines
        self._bar: Any = None
        self._shown = False
        self._heartbeat: threading.Thread | None = None
        self._stop = threading.Event()
        self._begin = time.perf_counter()
        self._t0 = time.perf_counter()
        self._total: int | None = None
        self._budget: int | None = None
        self._n = 0
        self._post: dict[str, Any] = {}
        self._target: np.ndarray | None = None
        self._d0: float | None = None
        self._covered = 0
        self._steps = 0
        self._last_to_go: float | None = None
        self._iterations = 0
        self._samples: dict[int, tuple[float, str, np.ndarray]] = {}

    def start(self, total: int | None, desc: str | None = None, *,
              target: np.ndarray | None = None) -> None:
        """Begin counting towards ``total`` steps (None: unknown).

        With ``target`` (the states the planner steers to: (n, d) metres or (n, 4)
        quaternions), the bar shows the share of the initial distance to go covered so far,
        read from the states given to :meth:`report`; ``total`` is then the step budget,
        shown beside it.
        """
        deadline.check()  # a phase (a leg, the horizon program) does not start past the limit
        if target is not None:
            self.target = np.asarray(target, float)
        self._total, self._n, self._budget = total, 0, total
        self._t0 = time.perf_counter()
        self._target = None if target is None else np.asarray(target, float)
        self._d0, self._covered, self._steps, self._last_to_go = None, 0, 0, None
        if self._target is not None:
            self._total = DISTANCE_TICKS
        if desc:
            self.desc = desc
        if self.enabled and self._lines_mode():
            self._start_heartbeat()

    def update(self, n: int = 1, **postfix: Any) -> None:
        """Advance by ``n`` steps; ``postfix`` values are shown beside the bar. With a
        ``target`` (see :meth:`start`) the steps are counted beside the bar, which moves
        with the distance covered instead."""
        if self._target is not None:
            self._steps += n
            n = 0
            postfix = {"step": self._steps, **postfix}
        self._advance(n, postfix)
        deadline.check()

    def iteration(self, k: int, objective: float, infeasibility: float) -> None:
        """Report iteration ``k`` of an iterative solver (Ipopt): shown beside the bar."""
        self._iterations += 1
        self._advance(0, {"iter": k, "obj": f"{objective:.4g}", "inf": f"{infeasibility:.1e}"})

    def _advance(self, n: int, postfix: Mapping[str, Any]) -> None:
        self._n += n
        self._post.update(postfix)
        if not self.enabled:
            return
        if self._lines_mode():
            self._start_heartbeat()
            return
        if self._bar is None and time.perf_counter() - self._t0 >= SHOW_AFTER_S:
            from tqdm import tqdm

            self._bar = tqdm(total=self._total, desc=self.desc, file=sys.stderr,
                             leave=False, dynamic_ncols=True)
            self._bar.update(self._n)
        elif self._bar is not None:
            self._bar.update(n)
        if self._bar is not None:
            self._shown = True
            if self._post:
                self._bar.set_postfix(self._post, refresh=False)

    def _lines_mode(self) -> bool:
        if self.lines is None:
            self.lines = not on_terminal()
        return self.lines

    def _start_heartbeat(self) -> None:
        """Start the thread that writes a line every :func:`line_interval` seconds."""
        if self._heartbeat is not None:
            return
        self._stop.clear()
        self._heartbeat = threading.Thread(target=self._beat, args=(line_interval(),),
                                           name="trajopt-progress", daemon=True)
        self._heartbeat.start()

    def _beat(self, interval: float) -> None:
        while not self._stop.wait(interval):
            print(self.line(), file=sys.stderr, flush=True)
            self._shown = True

    def line(self) -> str:
        """One line saying where the solve is: its name, the time so far, the share of
        the distance covered (or steps done of the total), and the values shown beside
        the bar (step, distance to go, solver iteration, objective ...)."""
        parts = [f"{self.desc or 'solve'}: {time.perf_counter() - self._begin:.0f} s"]
        if self._target is not None:
            parts.append(f"{100.0 * self._covered / DISTANCE_TICKS:.0f} % of the way")
        elif self._total:
            parts.append(f"{self._n}/{self._total}")
        elif self._n:
            parts.append(f"{self._n} done")
        post = dict(self._post)  # a copy: the solve goes on updating it meanwhile
        parts += [f"{k} {v}" for k, v in post.items()]
        return ", ".join(parts)

    @property
    def wants_states(self) -> bool:
        """Whether anyone listens to :meth:`report` (planners may skip building states)."""
        return self.on_step is not None

    def report(self, k: int, t: float, **values: Any) -> None:
        """Report sample ``k`` (time ``t``, seconds) of the trajectory being built.

        ``values``: ``x=`` (n, d) metres or ``q=`` (n, 4) scalar-last, plus optional
        extras. Report each sample once, in order, with the values the final result will
        hold at that sample (k = 0 is the initial state). Copies are handed to the hook;
        without a hook only the trajectory state (``x`` or ``q``) is kept, for the
        partial result of a solve that runs out of time (:meth:`samples`).
        """
        for name in ("x", "q"):
            if name in values:
                self._samples[int(k)] = (float(t), name, np.array(values[name], float))
                break
        if self._target is not None:
            self._measure(values)
        if self.on_step is None:
            return
        frozen = {}
        for name, v in values.items():
            a = np.array(v, dtype=float, copy=True)
            a.setflags(write=False)
            frozen[name] = a
        self.on_step(StepState(self.method, int(k), float(t), MappingProxyType(frozen)))

    def _measure(self, values: Mapping[str, Any]) -> None:
        """Move the distance bar to the share of the initial distance to go covered."""
        to_go = distance_to_go(values, self._target)
        if to_go is None:  # states of another shape than the target: count steps instead
            self._target, self._total, self._n = None, self._budget, self._steps
            if self._bar is not None:
                self._bar.reset(total=self._total)
                self._bar.update(self._n)
            return
        self._last_to_go = to_go
        if self._d0 is None:
            self._d0 = max(to_go, 1e-12)
        ticks = int(DISTANCE_TICKS * min(1.0, max(0.0, 1.0 - to_go / self._d0)))
        gain, self._covered = max(0, ticks - self._covered), max(ticks, self._covered)
        self._advance(gain, {"to go": f"{to_go:.3g}"})

    #: The last target given to :meth:`start` ((n, d) or (n, 4)), or None.
    target: np.ndarray | None = None

    def samples(self) -> tuple[np.ndarray, str, np.ndarray] | None:
        """The states reported so far, in sample order: (t (K,) s, ``"x"`` or ``"q"``,
        states (K, n, d|4)); None when nothing was reported. Only samples 0, 1, ..., K-1
        without a gap are returned (what a planner reports in order)."""
        if 0 not in self._samples:
            return None
        ks = [0]
        while ks[-1] + 1 in self._samples:
            ks.append(ks[-1] + 1)
        name = self._samples[0][1]
        rows = [self._samples[k] for k in ks if self._samples[k][1] == name]
        try:
            states = np.stack([r[2] for r in rows])
        except ValueError:  # states of different shapes: keep the first only
            rows = rows[:1]
            states = rows[0][2][None]
        return np.array([r[0] for r in rows]), name, states

    @contextlib.contextmanager
    def activate(self) -> Iterator[Progress]:
        """Make this the :func:`active` progress while the block runs (and, enabled off a
        terminal, start its lines: the run may build its program before it starts)."""
        if self.enabled and self._lines_mode():
            self._start_heartbeat()
        token = _ACTIVE.set(self)
        try:
            yield self
        finally:
            _ACTIVE.reset(token)

    def close(self, steps: int | None = None) -> None:
        """Remove the bar (or stop the lines); if one was shown, say in one line what the
        solve did.

        Inside :meth:`activate` (a planner closing its progress inside
        :func:`trajopt.planners.run`) only the bar goes: the line waits for the run's end,
        where ``planners.run`` closes again with ``steps``, the result's step count (an
        NLP's knots rather than its one program), so the line and the summary agree.
        """
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if _ACTIVE.get() is self:
            return
        if self._heartbeat is not None:
            self._stop.set()
            self._heartbeat.join()
            self._heartbeat = None
        if self._shown:
            self._shown = False
            print(self.final_line(steps), file=sys.stderr, flush=True)

    def final_line(self, steps: int | None = None) -> str:
        """The line that ends a shown progress: time taken, steps (``steps``, else those
        counted), the distance left, the solver iterations."""
        parts = [f"{self.desc or 'solve'}: finished in "
                 f"{time.perf_counter() - self._begin:.1f} s"]
        count = steps if steps is not None else (
            self._steps or (self._n if self._target is None else 0))
        if count:
            parts.append(f"{count} steps")
        if self._last_to_go is not None:
            parts.append(f"largest distance to go {self._last_to_go:.3g}")
        if self._iterations:
            parts.append(f"{self._iterations} solver iterations")
        return ", ".join(parts)
