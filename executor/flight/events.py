"""What a flight tells: events (operator, log, callbacks) and ticks (the monitor's hook), each
dispatched on a thread of its own so that a slow listener delays neither the receiver nor the
streamer."""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from vehicles.state import VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight

log = logging.getLogger("executor.flight.flight")


def vehicle_problem(vid: str, exc: BaseException, consequence: str) -> str:
    """One preflight problem line: the vehicle, what went wrong, what it means."""
    text = str(exc) if str(exc).startswith(vid) else f"{vid}: {exc}"
    return f"{text} ({consequence})"


@dataclass(frozen=True)
class FlightEvent:
    """Something the operator (and the monitor) should know."""

    t: float  # executor clock
    kind: str
    text: str
    level: str = "info"
    vehicle: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Tick:
    """What the streamer just did: mission tick ``k`` (t = k·Ts; negative before the start)."""

    j: int  # streamer tick
    k: int | None  # mission tick, None before the mission clock started
    t: float  # mission time (nan before the start)
    clock: float  # executor clock at the deadline
    states: dict[str, VehicleState]
    setpoints: dict[str, np.ndarray]  # ENU rows sent this tick
    active: frozenset[str]  # vehicles under control
    dropped: int = 0
    mission_offset: float = math.nan  # executor clock at mission time 0 (nan before the start)


class FlightAborted(RuntimeError):
    """The flight cannot go on; the message says why in words."""


class Interrupted(RuntimeError):
    """The operator interrupted (level 1: hold then land; 2: land now; 3: exit)."""



class EventBus:
    """Records events (``events``, the flight log, the Python log) and hands them to the
    operator's ``notify`` and the event callbacks on the ``flight-events`` thread."""

    def __init__(self, flight: Flight, notify: Callable[[FlightEvent], None] | None) -> None:
        self.f = flight
        self.notify = notify
        self.callbacks: list[Callable[[FlightEvent], None]] = []
        self.events: list[FlightEvent] = []
        self._queue: queue.SimpleQueue[FlightEvent | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="flight-events", daemon=True)
        self._thread.start()

    def emit(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
             **fields: Any) -> FlightEvent:
        f = self.f
        ev = FlightEvent(f.clock.now(), kind, text, level, vehicle, fields)
        self.events.append(ev)
        # the operator sees events through ``notify``; the log record mirrors it, marked so
        # that the CLI's handler does not print it a second time (executor.cli.main)
        py_level = logging.WARNING if level == "warning" else (
            logging.ERROR if level in ("error", "critical") else logging.INFO)
        if self.notify is not None:
            py_level = min(py_level, logging.INFO)
        if level == "debug":  # the flight log's only (executor.live.tui skips them too)
            py_level = logging.DEBUG
        log.log(py_level, "%s", text, extra={"stlfleet_event": self.notify is not None})
        if f.log is not None:
            f.log.event(kind, text, level=level, vehicle=vehicle, t_mission=ev.t, **fields)
        self._queue.put(ev)  # the operator and the callbacks hear it on their thread
        return ev

    def _run(self) -> None:
        """Event dispatch thread: a slow callback delays neither the receiver nor a tick."""
        while True:
            ev = self._queue.get()
            if ev is None:
                return
            if self.notify is not None:
                try:
                    self.notify(ev)
                except Exception:  # noqa: BLE001
                    log.exception("notify failed")
            for cb in self.callbacks:
                try:
                    cb(ev)
                except Exception:  # noqa: BLE001
                    log.exception("event callback failed")

    def close(self, timeout: float = 5.0) -> None:
        """Deliver what is queued, then stop and join the dispatch thread."""
        self._queue.put(None)
        self._thread.join(timeout=timeout)


class TickHooks:
    """The ``flight-hooks`` thread: each tick callback sees the latest streamer tick (the
    ones it was too slow for are counted in ``Tick.dropped``, never queued)."""

    def __init__(self, flight: Flight) -> None:
        self.f = flight
        self.callbacks: list[Callable[[Tick], None]] = []
        self._cond = threading.Condition()
        self._latest: tuple[int, float, dict[str, np.ndarray]] | None = None
        self._dropped = 0
        self._closed = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="flight-hooks", daemon=True)
        self._thread.start()

    def on_stream_tick(self, j: int, t: float, sent: dict[str, np.ndarray]) -> None:
        """Streamer listener (streamer thread): hand the tick over, never wait."""
        if not self.callbacks:
            return
        with self._cond:
            if self._latest is not None:
                self._dropped += 1
            self._latest = (j, t, sent)
            self._cond.notify()

    def _run(self) -> None:
        f = self.f
        while not self._closed:
            with self._cond:
                while self._latest is None and not self._closed:
                    self._cond.wait(0.2)
                if self._closed:
                    return
                j, t, sent = self._latest  # type: ignore[misc]
                dropped, self._latest, self._dropped = self._dropped, None, 0
            s = f.streamer
            k = None if s is None or s.mission_start is None else j - s.mission_start
            offset = s.clock_of(s.mission_start) if s is not None and \
                s.mission_start is not None else math.nan
            tick = Tick(j, k, t, s.clock_of(j) if s else math.nan,
                        {vid: d.state() for vid, d in f.drivers.items()}, sent,
                        frozenset(f.controlled), dropped, offset)
            for cb in self.callbacks:
                try:
                    cb(tick)
                except Exception:  # noqa: BLE001
                    log.exception("tick callback failed")

    def close(self, timeout: float = 5.0) -> None:
        """Stop and join the hook thread (a callback running now finishes first)."""
        self._closed = True
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout)
