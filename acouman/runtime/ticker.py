"""Real-time pacing of the loop on a fixed grid of deadlines."""

from __future__ import annotations

import time
from array import array
from typing import Callable

__all__ = ["Ticker"]


class Ticker:
    """Fixed-rate pacing on a grid of deadlines ``t0 + k * period``.

    A period that ends past its deadline is counted as an overrun and the grid is kept (the
    next deadline is the next grid point in the future): the rate is never silently stretched.
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period, self.clock, self.sleep = period, clock, sleep
        self.t0 = clock()
        self.k = 0
        self.overruns = 0
        #: how late each overrun ended, s (8 bytes each)
        self.late = array("d")

    def start(self) -> None:
        """Put grid point 0 at now (the loop's first period)."""
        self.t0 = self.clock()
        self.k = 0

    def lateness(self) -> float:
        """Seconds since the current grid point ``t0 + k * period`` (how late this period starts)."""
        return self.clock() - (self.t0 + self.k * self.period)

    def wait(self) -> None:
        """Sleep to the next grid point; after an overrun, to the next one still ahead (the
        grid points passed are skipped, and ``k`` says how many)."""
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = self.clock()
        if now > deadline:
            self.overruns += 1
            self.late.append(now - deadline)
            self.k = int((now - self.t0) // self.period) + 1
            deadline = self.t0 + self.k * self.period
        self.sleep(max(0.0, deadline - self.clock()))
