"""Progress reporting for long solves: a tqdm bar on a terminal, silence elsewhere; and the
optional per-step state hook (``on_step``) that live recordings listen to."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

#: A solve shows its bar only once it has run this long, seconds.
SHOW_AFTER_S = 1.0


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
    """A step counter that draws a terminal progress bar for solves longer than a second.

    Planners call :meth:`start` with the expected number of steps, :meth:`update` per step
    and :meth:`close` at the end. With ``enabled=False`` (the library default) nothing is
    drawn; the CLI enables it when stderr is a terminal.

    Planners that can also call :meth:`report` with the state they have just computed;
    an ``on_step`` hook (e.g. :class:`trajopt.record.live.LiveRecorder`) receives it.
    """

    def __init__(self, enabled: bool = False, desc: str = "", on_step: StepHook | None = None,
                 method: str = "") -> None:
        self.enabled = enabled
        self.desc = desc
        self.on_step = on_step
        self.method = method
        self._bar: Any = None
        self._t0 = time.perf_counter()
        self._total: int | None = None
        self._n = 0
        self._post: dict[str, Any] = {}

    def start(self, total: int | None, desc: str | None = None) -> None:
        """Begin counting towards ``total`` steps (None: unknown)."""
        self._total, self._n = total, 0
        self._t0 = time.perf_counter()
        if desc:
            self.desc = desc

    def update(self, n: int = 1, **postfix: Any) -> None:
        """Advance by ``n`` steps; ``postfix`` values are shown beside the bar."""
        self._n += n
        self._post.update(postfix)
        if not self.enabled:
            return
        if self._bar is None and time.perf_counter() - self._t0 >= SHOW_AFTER_S:
            from tqdm import tqdm

            self._bar = tqdm(total=self._total, desc=self.desc, file=sys.stderr,
                             leave=False, dynamic_ncols=True)
            self._bar.update(self._n)
        elif self._bar is not None:
            self._bar.update(n)
        if self._bar is not None and self._post:
            self._bar.set_postfix(self._post, refresh=False)

    @property
    def wants_states(self) -> bool:
        """Whether anyone listens to :meth:`report` (planners may skip building states)."""
        return self.on_step is not None

    def report(self, k: int, t: float, **values: Any) -> None:
        """Report sample ``k`` (time ``t``, seconds) of the trajectory being built.

        ``values``: ``x=`` (n, d) metres or ``q=`` (n, 4) scalar-last, plus optional
        extras. Report each sample once, in order, with the values the final result will
        hold at that sample (k = 0 is the initial state). Copies are handed to the hook;
        without a hook this does nothing.
        """
        if self.on_step is None:
            return
        frozen = {}
        for name, v in values.items():
            a = np.array(v, dtype=float, copy=True)
            a.setflags(write=False)
            frozen[name] = a
        self.on_step(StepState(self.method, int(k), float(t), MappingProxyType(frozen)))

    def close(self) -> None:
        """Remove the bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
