"""The measured replan latencies and the splice time and deadline they imply."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SpliceTiming:
    """When a replan's result is spliced in (mission step / time) and by when (wall clock,
    ``time.perf_counter()``) the replanner must hand it over so that the splice is not late."""

    splice_step: int
    splice_time: float
    deadline: float
    lead: float  # mission seconds between now and the splice


class LatencyModel:
    """The measured distribution of replan latencies (wall s) per kind ("single", "attrition"),
    and the splice time it implies: the one latency model of the flight side (the monitor
    records into it and takes its splice times from it; ``bench/replan_bench.py`` too).

    The monitor records every replan's latency (the splice timing taken → the result spliced)
    with :meth:`observe`; :meth:`splice` puts the splice at

        t_s = now + K·(min(q_0.95, cap) + margin) + 2 Ts        (K the clock's speedup)

    with q_0.95 the ``q``-quantile of the last ``window`` latencies of that kind — not the
    median: a median splice is late half the time. Until ``min_samples`` are measured the
    largest of the prior and the measurements is used (a slow first replan counts at once). A
    latency that ended at its deadline is censored (the replanner had more to do): it is
    recorded 1.5x so the lead grows. The lead is capped (``cap``): the replanner returns by the
    deadline whatever it costs (it hands over the checked minimum-jerk correction, or a hold,
    when the solver is not done), so a longer lead would only start the correction later from
    a state predicted further ahead. The deadline is 1.5 Ts before the splice, so the result is
    in the flight loop before the tick that first uses it (``Flight.splice`` refuses a splice
    at or before the next tick: that is a late splice).
    """

    def __init__(self, prior: Mapping[str, float] | None = None, window: int = 50,
                 min_samples: int = 5, cap: Mapping[str, float] | None = None) -> None:
        self.prior = {"single": 0.15, "attrition": 1.0, **(prior or {})}
        self.cap = {"single": 0.5, "attrition": 2.0, **(cap or {})}
        self.window = int(window)
        self.min_samples = int(min_samples)
        self._samples: dict[str, list[float]] = {}
        self._lock = threading.Lock()

    def observe(self, kind: str, seconds: float, hit_deadline: bool = False) -> None:
        """Record one latency (wall s) of ``kind``; ``hit_deadline``: censored (x1.5)."""
        if not math.isfinite(seconds) or seconds < 0:
            return
        with self._lock:
            values = self._samples.setdefault(kind, [])
            values.append(seconds * (1.5 if hit_deadline else 1.0))
            del values[:-self.window]

    def samples(self, kind: str) -> list[float]:
        with self._lock:
            return list(self._samples.get(kind, []))

    def quantile(self, kind: str, q: float = 0.95) -> float:
        """The q-quantile of the recorded latencies of ``kind`` (the prior until enough)."""
        values = self.samples(kind)
        prior = self.prior.get(kind, self.prior["single"])
        if len(values) < self.min_samples:
            return max(prior, max(values, default=0.0))
        return float(np.quantile(values, q))

    def expected(self, kind: str, q: float = 0.95) -> float:
        """The latency the next splice of ``kind`` is timed for: min(quantile, cap)."""
        return min(self.quantile(kind, q), self.cap.get(kind, math.inf))

    def summary(self, kind: str) -> dict[str, float]:
        """{n, median, p95, max, expected} of the recorded latencies of ``kind`` (wall s)."""
        values = self.samples(kind)
        out: dict[str, float] = {"n": float(len(values)), "expected": self.expected(kind)}
        if values:
            arr = np.asarray(values)
            out.update(median=float(np.median(arr)), p95=float(np.quantile(arr, 0.95)),
                       max=float(arr.max()))
        return out

    def splice(self, kind: str, now: float, ts: float, speedup: float = 1.0,
               q: float = 0.95, margin: float = 0.05,
               wall_now: float | None = None) -> SpliceTiming:
        """Splice step / time for a replan triggered at mission time ``now`` (read at wall time
        ``wall_now``, default now) and the hand-over deadline: 1.5 Ts of mission time before
        the splice, so the result is in the flight loop before its tick."""
        wall_now = time.perf_counter() if wall_now is None else wall_now
        lead = speedup * (self.expected(kind, q) + margin) + 2 * ts
        k_s = int(math.ceil((now + lead) / ts - 1e-9))
        t_s = k_s * ts
        deadline = wall_now + max(0.0, (t_s - 1.5 * ts - now)) / max(speedup, 1e-9)
        return SpliceTiming(k_s, t_s, deadline, t_s - now)


