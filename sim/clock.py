"""Wall-clock pacing of a fixed-period loop (the REALTIME clock's 1 kHz)."""

from __future__ import annotations

import time

__all__ = ["Pacer"]


class Pacer:
    """`wait()` sleeps until the next period boundary of a schedule that started at `start()`.

    A loop that falls behind runs its ticks back to back to catch up, but not by more than
    `max_lag_s`: beyond that the schedule is re-anchored to now (no burst of ticks after a
    long stall). `overruns` counts ticks that began more than one period late.
    Share one Pacer between the idle hold loop and the executions, so the rate stays steady
    across them.
    """

    def __init__(self, period_s: float = 1e-3, *, max_lag_s: float = 0.1) -> None:
        if not (period_s > 0.0 and max_lag_s >= period_s):
            raise ValueError("need period_s > 0 and max_lag_s >= period_s")
        self.period_s = float(period_s)
        self.max_lag_s = float(max_lag_s)
        self.overruns = 0
        self._next: float | None = None

    def start(self) -> None:
        self._next = time.monotonic() + self.period_s

    def wait(self) -> None:
        """Block until the current tick's slot ends; then the next slot begins."""
        if self._next is None:
            self.start()
        now = time.monotonic()
        if now < self._next:
            time.sleep(self._next - now)
        elif now - self._next > self.period_s:
            self.overruns += 1
            if now - self._next > self.max_lag_s:
                self._next = now
        self._next += self.period_s
