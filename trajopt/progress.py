"""Progress reporting for long solves: a tqdm bar on a terminal, silence elsewhere."""

from __future__ import annotations

import sys
import time
from typing import Any

#: A solve shows its bar only once it has run this long, seconds.
SHOW_AFTER_S = 1.0


class Progress:
    """A step counter that draws a terminal progress bar for solves longer than a second.

    Planners call :meth:`start` with the expected number of steps, :meth:`update` per step
    and :meth:`close` at the end. With ``enabled=False`` (the library default) nothing is
    drawn; the CLI enables it when stderr is a terminal.
    """

    def __init__(self, enabled: bool = False, desc: str = "") -> None:
        self.enabled = enabled
        self.desc = desc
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

    def close(self) -> None:
        """Remove the bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
