"""What a bus subscriber keeps: the latest status per vehicle with reception statistics
(:class:`StatusCache`), recent events (:class:`EventLog`) and the latest plan per vehicle
(:class:`PlanCache`). All bounded, whatever keys a flood invents."""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from executor.bus.messages import (
    BusEvent,
    TrajectoryMessage,
    VehicleStatus,
)
from executor.bus.names import MAX_CACHE_ENTRIES

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- caches


@dataclass(frozen=True)
class CachedStatus:
    """The latest status of one vehicle as received, with reception statistics.

    ``received_wall`` [s, Unix] and ``received_mono`` [s, ``time.monotonic``] are when it
    arrived, ``rate_hz`` the arrival rate over the cache window, ``count`` the messages received,
    ``missed`` the gaps in ``seq``, ``latency_s`` = ``received_wall - status.wall_time`` (needs
    synchronised clocks across machines).
    """

    status: VehicleStatus
    received_wall: float
    received_mono: float
    count: int
    missed: int
    rate_hz: float
    latency_s: float | None

    @property
    def vehicle(self) -> str:
        return self.status.vehicle

    @property
    def mission(self) -> str:
        return self.status.mission

    @property
    def station(self) -> str:
        return self.status.station

    @property
    def session(self) -> str:
        return self.status.session

    def age(self, now_mono: float | None = None) -> float:
        """Seconds since this status arrived."""
        return (time.monotonic() if now_mono is None else now_mono) - self.received_mono


class _Entry:
    __slots__ = ("status", "received_wall", "received_mono", "count", "missed", "times",
                 "latency_s")

    def __init__(self) -> None:
        self.status: VehicleStatus | None = None
        self.received_wall = 0.0
        self.received_mono = 0.0
        self.count = 0
        self.missed = 0
        self.times: collections.deque[float] = collections.deque()
        self.latency_s: float | None = None


class StatusCache:
    """Latest :class:`VehicleStatus` per (mission, vehicle, session), fed by a subscription.

    Thread-safe: zenoh calls :meth:`update` from its own threads while the monitor reads.
    The rate estimate over the last ``window_s`` seconds is
    ``(n - 1) / max(t_now - t_first, t_last - t_first)`` for the ``n`` arrivals in the window,
    so it decays to 0 when a vehicle goes silent. Two sessions publishing the same vehicle
    (two ground stations, or a forger) are kept apart; at most ``max_entries`` are kept, later
    newcomers are counted in :attr:`overflow` and dropped.
    """

    def __init__(self, window_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 max_entries: int = MAX_CACHE_ENTRIES) -> None:
        if window_s <= 0:
            raise ValueError("window_s must be positive")
        self.window_s = float(window_s)
        self._clock = clock
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, str, str], _Entry] = {}
        self.max_entries = int(max_entries)
        self.overflow = 0

    def update(self, status: VehicleStatus, *, received_mono: float | None = None,
               received_wall: float | None = None) -> None:
        """Record a received status (the subscription callback)."""
        mono = self._clock() if received_mono is None else received_mono
        wall = self._wall() if received_wall is None else received_wall
        key = (status.mission, status.vehicle, status.session)
        with self._lock:
            e = self._entries.get(key)
            if e is None:
                if len(self._entries) >= self.max_entries:
                    self.overflow += 1
                    return
                e = self._entries[key] = _Entry()
            prev = e.status
            if prev is not None:
                gap = status.seq - prev.seq
                if gap > 1:
                    e.missed += gap - 1
                elif gap <= 0:  # publisher restarted: a new sequence
                    log.debug("status %s/%s (session %s): seq %d after %d, publisher "
                              "restarted", *key, status.seq, prev.seq)
            e.status = status
            e.received_mono = mono
            e.received_wall = wall
            e.count += 1
            e.times.append(mono)
            while e.times and e.times[0] < mono - self.window_s:
                e.times.popleft()
            e.latency_s = (wall - status.wall_time) if status.wall_time is not None else None

    __call__ = update

    def _rate(self, e: _Entry, now: float) -> float:
        times = [t for t in e.times if t >= now - self.window_s]
        if len(times) < 2:
            return 0.0
        span = max(now - times[0], times[-1] - times[0])
        return (len(times) - 1) / span if span > 0 else 0.0

    def _cached(self, e: _Entry, now: float) -> CachedStatus:
        assert e.status is not None
        return CachedStatus(e.status, e.received_wall, e.received_mono, e.count, e.missed,
                            self._rate(e, now), e.latency_s)

    def get(self, vehicle: str, mission: str | None = None,
            session: str | None = None) -> CachedStatus | None:
        """Latest status of ``vehicle`` (in ``mission`` and ``session`` if given, else the most
        recent of any)."""
        now = self._clock()
        with self._lock:
            found = [e for (m, v, s), e in self._entries.items()
                     if v == vehicle and (mission is None or m == mission)
                     and (session is None or s == session)]
            if not found:
                return None
            return self._cached(max(found, key=lambda e: e.received_mono), now)

    def snapshot(self) -> list[CachedStatus]:
        """All vehicles' latest statuses, sorted by (mission, vehicle, session)."""
        now = self._clock()
        with self._lock:
            return [self._cached(self._entries[k], now) for k in sorted(self._entries)]

    def vehicles(self) -> list[str]:
        """Vehicle names seen so far (sorted, de-duplicated across missions)."""
        with self._lock:
            return sorted({v for _, v, _s in self._entries})

    def rate(self, vehicle: str, mission: str | None = None,
             session: str | None = None) -> float:
        """Arrival rate [Hz] of ``vehicle``'s status over the window (0 if unknown)."""
        c = self.get(vehicle, mission, session)
        return c.rate_hz if c else 0.0

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)


@dataclass(frozen=True)
class ReceivedEvent:
    """A :class:`BusEvent` and its arrival time [s, Unix]."""

    event: BusEvent
    received_wall: float


class EventLog:
    """The last ``maxlen`` events received, oldest first (thread-safe)."""

    def __init__(self, maxlen: int = 100, wall_clock: Callable[[], float] = time.time) -> None:
        self._events: collections.deque[ReceivedEvent] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._wall = wall_clock
        self.total = 0

    def append(self, event: BusEvent) -> None:
        with self._lock:
            self._events.append(ReceivedEvent(event, self._wall()))
            self.total += 1

    __call__ = append

    def recent(self, n: int | None = None) -> list[ReceivedEvent]:
        with self._lock:
            items = list(self._events)
        return items if n is None else items[-n:] if n > 0 else []


class PlanCache:
    """Latest :class:`TrajectoryMessage` per (mission, vehicle), highest ``plan_version`` wins
    (at most ``max_entries`` vehicles; later newcomers are counted in :attr:`overflow`)."""

    def __init__(self, max_entries: int = MAX_CACHE_ENTRIES) -> None:
        self._plans: dict[tuple[str, str], TrajectoryMessage] = {}
        self._lock = threading.Lock()
        self.max_entries = int(max_entries)
        self.overflow = 0

    def update(self, plan: TrajectoryMessage) -> None:
        key = (plan.mission, plan.vehicle)
        with self._lock:
            old = self._plans.get(key)
            if old is None and len(self._plans) >= self.max_entries:
                self.overflow += 1
                return
            if old is None or plan.plan_version >= old.plan_version:
                self._plans[key] = plan

    __call__ = update

    def get(self, vehicle: str, mission: str | None = None) -> TrajectoryMessage | None:
        with self._lock:
            found = [p for (m, v), p in self._plans.items()
                     if v == vehicle and (mission is None or m == mission)]
        return max(found, key=lambda p: p.plan_version) if found else None
