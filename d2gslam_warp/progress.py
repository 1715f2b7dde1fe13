"""Progress lines on stderr for long work, quiet when told to be."""

import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def track(items: Iterable[T], total: int, desc: str, enabled: bool = True,
          status: Callable[[], str] | None = None) -> Iterator[T]:
    """Yield ``items`` while reporting ``desc: done/total`` on stderr.

    On a terminal the line is rewritten in place; otherwise a line is printed at most every
    10 % of the work and at the end, so logs stay short.

    Args:
        items: the work, one item per step.
        total: number of steps expected.
        desc: short label, e.g. ``"rendering frames"``.
        enabled: False yields the items without printing anything.
        status: optional text appended to each line, asked for after each step (e.g. losses).
    """
    if not enabled:
        yield from items
        return
    tty = sys.stderr.isatty()
    start = time.perf_counter()
    step = max(1, total // 10)
    done = 0
    for item in items:
        yield item
        done += 1
        if tty or done % step == 0 or done == total:
            elapsed = time.perf_counter() - start
            end = "\r" if tty and done < total else "\n"
            extra = f", {status()}" if status is not None else ""
            sys.stderr.write(f"{desc}: {done}/{total} ({elapsed:.1f} s, {done / elapsed:.2f} frames/s{extra}){end}")
            sys.stderr.flush()
