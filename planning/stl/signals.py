"""Signals and discrete time for the STL engine.

A *signal* maps a vehicle id to its positions over the grid t_k = k·Ts, k = 0..K-1: a numpy
array of shape (K, 3) (ENU metres) or a CasADi ``SX`` matrix K x 3 (decision variables of the
optimiser). Several vehicles may mix both: fixed numeric arrays for drones whose trajectories are
not being optimised (moving obstacles for the mutual-distance spec, eq. 3d).

Intervals are in whole sample steps, inclusive: [a, b] means t_k + [a·Ts, b·Ts].

Finite-trace semantics: a window [k+a, k+b] that runs past the last sample K-1 is clipped to
[min(k+a, K-1), min(k+b, K-1)], so a window that starts past the end is the last sample alone.
For min and max this is the same as holding the signal at its last value.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

Positions = Any  # np.ndarray (K, 3) or casadi.SX / casadi.DM (K x 3)
Signals = Mapping[str, Positions]


def steps(seconds: float, ts: float) -> int:
    """Whole sample steps in ``seconds``: round(t / Ts)."""
    if ts <= 0:
        raise ValueError(f"sample period must be positive, got {ts}")
    return int(round(seconds / ts))


@dataclass(frozen=True)
class Interval:
    """A bounded discrete interval [a, b] in sample steps, 0 <= a <= b, inclusive."""

    a: int
    b: int

    def __post_init__(self) -> None:
        if self.a < 0 or self.b < self.a:
            raise ValueError(f"interval [{self.a}, {self.b}] must satisfy 0 <= a <= b")

    @classmethod
    def from_seconds(cls, start: float, end: float, ts: float) -> Interval:
        """[round(start/Ts), round(end/Ts)]."""
        return cls(steps(start, ts), steps(end, ts))

    @property
    def length(self) -> int:
        """Number of samples in the interval, b - a + 1."""
        return self.b - self.a + 1

    def __str__(self) -> str:
        return f"[{self.a},{self.b}]"


def as_interval(interval: Interval | tuple[int, int] | int) -> Interval:
    """Accept an :class:`Interval`, an ``(a, b)`` pair or a single step ``b`` (meaning [0, b])."""
    if isinstance(interval, Interval):
        return interval
    if isinstance(interval, int | np.integer):
        return Interval(0, int(interval))
    a, b = interval
    return Interval(int(a), int(b))


def signal_length(signals: Signals) -> int:
    """K, the common number of samples of all vehicles' positions (they must agree)."""
    lengths = {vid: int(p.shape[0]) for vid, p in signals.items()}
    if not lengths:
        raise ValueError("no signals given")
    distinct = set(lengths.values())
    if len(distinct) != 1:
        raise ValueError(f"signals have different lengths: {lengths}")
    k = distinct.pop()
    if k < 1:
        raise ValueError("signals must have at least one sample")
    for vid, p in signals.items():
        if int(p.shape[1]) != 3:
            raise ValueError(f"signal {vid!r} must be K x 3 positions, got shape {p.shape}")
    return k


def clipped_window(k: int, interval: Interval, length: int) -> tuple[int, int]:
    """Inclusive sample range of window k + [a, b] clipped to a trace of ``length`` samples."""
    last = length - 1
    return min(k + interval.a, last), min(k + interval.b, last)
