"""Executor time: monotonic seconds scaled by the speedup K (vehicle time)."""

from __future__ import annotations

import time


class Clock:
    """Executor time: monotonic seconds since creation, scaled by ``speedup`` K (vehicle time).

    At K = 5 one wall second is five clock seconds, as in the mocks at the same speedup, so
    every period and timeout written in vehicle seconds scales.
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be positive")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def wall(self, t: float) -> float:
        """The ``time.monotonic()`` at clock time ``t``."""
        return self._t0 + t / self.speedup

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt / self.speedup)
