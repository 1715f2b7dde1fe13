"""Progress bars on stderr for long work (tqdm: count, rate and time left), quiet when told to be.

On a terminal the bar is redrawn in place. Elsewhere (a log file, a pipe) a line is written when
the work starts, at the first step and at every tenth of the work (but not within ``LINE_GAP_S``
of the line before), at least every ``LINE_EVERY_S`` seconds, and at the end, so that logs stay
short but never go silent for long.
"""

import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")

LINE_EVERY_S = 30.0
"""Away from a terminal, the longest stretch without a progress line, seconds."""

LINE_GAP_S = 1.0
"""Away from a terminal, the shortest stretch between two lines before the last, seconds (work
done within a second writes two lines: its start and its end)."""


class Bar:
    """One progress bar of ``total`` steps on stderr.

    Args:
        total: number of steps expected.
        desc: short label, e.g. ``"rendering frames"``.
        unit: what one step is, e.g. ``"frame"`` (the rate reads ``frame/s``).
        enabled: False counts without printing anything.
    """

    def __init__(self, total: int, desc: str, unit: str = "frame", enabled: bool = True):
        self._total, self._desc, self._unit, self._enabled = total, desc, unit, enabled
        self._done, self._postfix = 0, ""
        self._start = self._last_line = time.perf_counter()
        self._bar = (tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=True)
                     if enabled and sys.stderr.isatty() else None)
        if self._bar is None and enabled:
            self._write(0.0)

    def step(self, postfix: str | None = None, count: int = 1) -> None:
        """Count ``count`` steps done; ``postfix``: text shown after the rate (e.g. losses)."""
        self._done += count
        if postfix is not None:
            self._postfix = postfix
        if not self._enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(self._postfix, refresh=False)
            self._bar.update(count)
            return
        now = time.perf_counter()
        tenth = max(1, self._total // 10)
        milestone = self._done == count or self._done // tenth != (self._done - count) // tenth
        if (self._done >= self._total or now - self._last_line >= LINE_EVERY_S
                or (milestone and now - self._last_line >= LINE_GAP_S)):
            self._last_line = now
            self._write(now - self._start)

    def _write(self, elapsed: float) -> None:
        sys.stderr.write(self.line(elapsed) + "\n")
        sys.stderr.flush()

    def line(self, elapsed: float) -> str:
        """The bar as one line of plain text after ``elapsed`` seconds."""
        return tqdm.format_meter(self._done, self._total, elapsed, prefix=self._desc, unit=self._unit,
                                 postfix=self._postfix or None, ascii=True)

    def close(self) -> None:
        """End the bar (on a terminal: leave it on its line)."""
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> "Bar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def track(items: Iterable[T], total: int, desc: str, enabled: bool = True,
          status: Callable[[], str] | None = None, unit: str = "frame") -> Iterator[T]:
    """Yield ``items`` while a :class:`Bar` of ``total`` steps counts them.

    Args:
        items: the work, one item per step.
        total: number of steps expected.
        desc: short label, e.g. ``"rendering frames"``.
        enabled: False yields the items without printing anything.
        status: optional text shown after the rate, asked for after each step (e.g. losses).
        unit: what one item is.
    """
    with Bar(total, desc, unit, enabled) as bar:
        for item in items:
            yield item
            bar.step(status() if status is not None and enabled else None)


def single_step(work: Callable[[], T], desc: str, enabled: bool = True) -> T:
    """``work()`` under a bar of one step (for long work that cannot count its parts: the bar
    says it started and, at the end, how long it took)."""
    with Bar(1, desc, unit="pass", enabled=enabled) as bar:
        result = work()
        bar.step()
    return result
