"""Gates that fit a hovering multirotor: averaged over a window, not one instant.

A multirotor hovering at a fixed setpoint does not stand still in its own estimate: real PX4
wanders 0.3–0.4 m (median) at 0.25–0.33 m/s in hover. A gate that needs every drone within
0.3 m and below 0.3 m/s *at the same instant* waits seconds to minutes for luck. These gates
average each drone's samples over the last ``window`` seconds (vehicle time):

    p̄ = mean{p(t_i) : t_i ∈ [t − W, t]},   v̄ = (p(t_last) − p(t_first)) / (t_last − t_first),
    ψ̄ = atan2(mean sin ψ_i, mean cos ψ_i),   ψ̇̄ = (ψ(t_last) − ψ(t_first)) / (t_last − t_first)
    (ψ unwrapped)

and pass when ‖p̄ − p_goal‖ ≤ tol, |wrap(ψ̄ − ψ_goal)| ≤ tol_ψ, ‖v̄‖ ≤ v_max and (arrival)
|ψ̇̄| ≤ ψ̇_max, once samples cover at least 80 % of the window: a drone still turning through
its goal heading has a mean heading near the goal, but it has not arrived.
:class:`ArrivalGate`: transit to the plan's first sample (position and heading).
:class:`SettleGate`: in the home box before LAND at the end.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

COVERAGE = 0.8  # the samples must span this fraction of the window


def wrap(angle: float) -> float:
    return float((angle + math.pi) % (2 * math.pi) - math.pi)


@dataclass(frozen=True)
class WindowMean:
    """A drone's averages over the window (nan/None where there are no samples)."""

    position: np.ndarray | None
    speed: float
    yaw: float | None
    span: float  # s covered by the samples
    yaw_rate: float = math.inf  # rad/s, |mean turn rate| over the window


class _Window:
    """The samples of the last ``keep`` seconds; means over any window up to that."""

    def __init__(self, window: float, keep: float | None = None) -> None:
        self.window = window
        self.keep = max(window, keep or window)
        self.samples: deque[tuple[float, np.ndarray, float]] = deque()

    def add(self, t: float, p: np.ndarray, yaw: float) -> None:
        if self.samples and t <= self.samples[-1][0]:
            return  # the same sample again (polled faster than it arrives)
        self.samples.append((t, np.asarray(p, float).copy(), float(yaw)))
        while self.samples and self.samples[0][0] < t - self.keep:
            self.samples.popleft()

    def mean(self, window: float | None = None) -> WindowMean:
        if not self.samples:
            return WindowMean(None, math.inf, None, 0.0)
        w = self.window if window is None else window
        t_last = self.samples[-1][0]
        recent = [x for x in self.samples if x[0] >= t_last - w]
        t = np.array([s[0] for s in recent])
        p = np.array([s[1] for s in recent])
        yaw = np.array([s[2] for s in recent])
        span = float(t[-1] - t[0])
        speed = float(np.linalg.norm(p[-1] - p[0]) / span) if span > 0 else math.inf
        finite = np.isfinite(yaw)
        y = float(math.atan2(np.sin(yaw[finite]).mean(), np.cos(yaw[finite]).mean())) \
            if finite.any() else None
        rate = math.inf
        if finite.sum() > 1:
            ty, turned = t[finite], np.unwrap(yaw[finite])
            if ty[-1] > ty[0]:
                rate = abs(float(turned[-1] - turned[0])) / float(ty[-1] - ty[0])
        return WindowMean(p.mean(axis=0), speed, y, span, rate)


class ArrivalGate:
    """Every drone at its goal (position and heading), averaged over ``window`` s.

    ``long_window`` (optional, > ``window``): once :meth:`lengthen` was called (the transit
    took longer than planned: wind, turbulence), a drone also passes when its means over the
    longer window do — a turbulent hover averages out over a few seconds, over one second it
    is luck."""

    def __init__(self, goals: Mapping[str, tuple[np.ndarray, float]], *, window: float = 1.0,
                 tolerance: float = 0.3, yaw_tolerance: float = math.radians(10.0),
                 max_speed: float = 0.3, long_window: float | None = None,
                 max_yaw_rate: float = math.radians(10.0)) -> None:
        self.goals = {vid: (np.asarray(p, float), float(y)) for vid, (p, y) in goals.items()}
        self.max_yaw_rate = max_yaw_rate
        self.window = window
        self.tolerance = tolerance
        self.yaw_tolerance = yaw_tolerance
        self.max_speed = max_speed
        self.long_window = long_window if long_window and long_window > window else None
        self._long = False
        self._windows = {vid: _Window(window, self.long_window) for vid in self.goals}

    def lengthen(self) -> None:
        """From now on also accept the means over ``long_window``."""
        self._long = self.long_window is not None

    def add(self, vid: str, t: float, position: np.ndarray | None, yaw: float | None) -> None:
        if position is None or vid not in self._windows or not math.isfinite(t):
            return
        self._windows[vid].add(t, position, math.nan if yaw is None else yaw)

    def miss(self, vid: str, window: float | None = None) -> tuple[float, float, float, float]:
        """(distance m, heading error rad, speed m/s, window coverage s) of ``vid`` over the
        last ``window`` s (default :attr:`window`)."""
        m = self._windows[vid].mean(window)
        goal, goal_yaw = self.goals[vid]
        if m.position is None:
            return math.inf, math.inf, math.inf, 0.0
        dist = float(np.linalg.norm(m.position - goal))
        dyaw = abs(wrap(m.yaw - goal_yaw)) if m.yaw is not None else math.inf
        return dist, dyaw, m.speed, m.span

    def turn_rate(self, vid: str, window: float | None = None) -> float:
        """|mean turn rate| (rad/s) of ``vid`` over the last ``window`` s."""
        return self._windows[vid].mean(window).yaw_rate

    def _passes(self, vid: str, window: float) -> bool:
        dist, dyaw, speed, span = self.miss(vid, window)
        return (span >= COVERAGE * window and dist <= self.tolerance
                and dyaw <= self.yaw_tolerance and speed <= self.max_speed
                and self.turn_rate(vid, window) <= self.max_yaw_rate)

    def arrived(self, vid: str) -> bool:
        if self._passes(vid, self.window):
            return True
        return self._long and self.long_window is not None and \
            self._passes(vid, self.long_window)

    def all_arrived(self, vids: Iterable[str]) -> bool:
        return all(self.arrived(v) for v in vids)

    def describe(self, vid: str) -> str:
        """How far ``vid`` is from passing, in words (for a timeout)."""
        window = self.long_window if self._long and self.long_window else self.window
        dist, dyaw, speed, span = self.miss(vid, window)
        if span == 0.0 and not math.isfinite(dist):
            return f"{vid}: no position"
        parts = [f"{dist:.2f} m away (tolerance {self.tolerance:.2f} m)",
                 f"heading {math.degrees(dyaw):.0f}° off (tolerance "
                 f"{math.degrees(self.yaw_tolerance):.0f}°)" if math.isfinite(dyaw)
                 else "heading unknown",
                 f"moving {speed:.2f} m/s (limit {self.max_speed:.2f})"]
        rate = self.turn_rate(vid, window)
        if rate > self.max_yaw_rate:
            parts.append(f"turning {math.degrees(rate):.0f}°/s (limit "
                         f"{math.degrees(self.max_yaw_rate):.0f}°/s)")
        return f"{vid}: " + ", ".join(parts) + f", mean over {window:.1f} s"


class SettleGate:
    """Every drone settled inside its box (a home box): mean position inside ``box`` shrunk by
    ``margin``, mean speed ≤ ``max_speed``."""

    def __init__(self, boxes: Mapping[str, tuple[np.ndarray, np.ndarray]], *,
                 window: float = 1.0, margin: float = 0.0, max_speed: float = 0.25) -> None:
        self.boxes = {vid: (np.asarray(lo, float), np.asarray(hi, float))
                      for vid, (lo, hi) in boxes.items()}
        self.window = window
        self.margin = margin
        self.max_speed = max_speed
        self._windows = {vid: _Window(window) for vid in self.boxes}

    def add(self, vid: str, t: float, position: np.ndarray | None) -> None:
        if position is None or vid not in self._windows or not math.isfinite(t):
            return
        self._windows[vid].add(t, position, math.nan)

    def miss(self, vid: str) -> tuple[float, float, float]:
        """(m outside the shrunk box (0 inside), mean speed m/s, coverage s)."""
        m = self._windows[vid].mean()
        if m.position is None:
            return math.inf, math.inf, 0.0
        lo, hi = self.boxes[vid]
        gap = np.maximum(np.maximum(lo + self.margin - m.position,
                                    m.position - (hi - self.margin)), 0.0)
        return float(np.linalg.norm(gap)), m.speed, m.span

    def settled(self, vid: str) -> bool:
        gap, speed, span = self.miss(vid)
        return span >= COVERAGE * self.window and gap <= 0.0 and speed <= self.max_speed

    def describe(self, vid: str) -> str:
        gap, speed, _span = self.miss(vid)
        if not math.isfinite(gap):
            return f"{vid}: no position"
        return (f"{vid}: {gap:.2f} m outside its home box, moving {speed:.2f} m/s "
                f"(mean over {self.window:.1f} s)")


def home_gap(lo: np.ndarray, hi: np.ndarray, position: np.ndarray, footprint: bool) -> float:
    """Distance (m) of ``position`` outside the box [lo, hi] (0 inside); on the ground only the
    horizontal footprint counts (the home box may start in the air)."""
    p = np.asarray(position, float)
    gap = np.maximum(np.maximum(np.asarray(lo, float) - p, p - np.asarray(hi, float)), 0.0)
    if footprint:
        gap = gap[:2]
    return float(np.linalg.norm(gap))
