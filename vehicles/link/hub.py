"""The hub: one receiver thread for many links (a selector over their sockets, and their timers).

Every endpoint is served by one :class:`LinkHub` thread (a link without a hub gets a private
one); an endpoint has ``name``, ``fds()``, ``on_readable(fd)`` and ``timers(now) -> next due``.
"""

from __future__ import annotations

import logging
import os
import selectors
import socket
import threading
import time
from typing import Any

log = logging.getLogger(__name__)


class SystemClock:
    """The default clock: monotonic seconds, at speedup 1 (see ``executor.flight.flight.Clock``)."""

    speedup = 1.0

    def now(self) -> float:
        return time.monotonic()



class LinkHub:
    """One receiver thread for many endpoints: a selector over their sockets, and their timers.

    With 30 vehicles this replaces 30 threads (and their GIL hand-overs) by one that wakes
    once per burst of datagrams. Links join with ``MavLink(url, hub=hub)``; other endpoints
    (GCS forwarding) with :meth:`add`.
    """

    def __init__(self, clock: Any = None, name: str = "mavlink-hub",
                 realtime_priority: int | None = None) -> None:
        self.clock = clock or SystemClock()
        self.realtime_priority = realtime_priority
        self.realtime = False
        self.cpu = 0.0  # s of CPU the receiver thread used (set when it ends)
        #: held while reading one endpoint; a sender that holds it (the setpoint streamer
        #: during a tick) is not interrupted by receive work competing for the GIL
        self.gate = threading.Lock()
        self._selector = selectors.DefaultSelector()
        self._endpoints: list[Any] = []
        self._registered: dict[int, tuple[int, ...]] = {}
        self._pending: list[tuple[str, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread.start()

    def add(self, endpoint: Any) -> None:
        with self._lock:
            self._pending.append(("add", endpoint))
        self._wake()

    def remove(self, endpoint: Any) -> None:
        with self._lock:
            self._pending.append(("remove", endpoint))
        self._wake()
        if threading.current_thread() is not self._thread:
            deadline = time.monotonic() + 1.0
            while endpoint in self._endpoints and time.monotonic() < deadline:
                time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._wake()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._selector.close()
        self._wake_r.close()
        self._wake_w.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _sync_fds(self, endpoint: Any) -> None:
        """(Re-)register ``endpoint``'s sockets when they changed (a TCP accept)."""
        want = endpoint.fds()
        have = self._registered.get(id(endpoint), ())
        if want == have:
            return
        for fd in have:
            if fd not in want:
                try:
                    self._selector.unregister(fd)
                except (KeyError, ValueError, OSError):
                    pass
        for fd in want:
            if fd not in have:
                try:
                    self._selector.register(fd, selectors.EVENT_READ, endpoint)
                except (KeyError, ValueError, OSError):
                    log.exception("%s: cannot watch fd %d", endpoint.name, fd)
        self._registered[id(endpoint)] = want

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for op, endpoint in pending:
            if op == "add" and endpoint not in self._endpoints:
                self._endpoints.append(endpoint)
                self._sync_fds(endpoint)
            elif op == "remove" and endpoint in self._endpoints:
                for fd in self._registered.pop(id(endpoint), ()):
                    try:
                        self._selector.unregister(fd)
                    except (KeyError, ValueError, OSError):
                        pass
                self._endpoints.remove(endpoint)

    def _run(self) -> None:
        if self.realtime_priority is not None:
            self.realtime = realtime_thread(self.realtime_priority)
        while not self._stop.is_set():
            self._apply_pending()
            now = self.clock.now()
            due = now + 0.1
            for endpoint in self._endpoints:
                try:
                    due = min(due, endpoint.timers(now))
                except Exception:  # noqa: BLE001
                    log.exception("%s: timers failed", endpoint.name)
            wait = min(max(0.0, due - now) / self.clock.speedup, 0.1)
            try:
                ready = self._selector.select(wait)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                continue
            for key, _ in ready:
                endpoint = key.data
                if endpoint is None:
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                    continue
                try:
                    with self.gate:
                        endpoint.on_readable(key.fd)
                except Exception:  # noqa: BLE001 - one bad link must not stop the others
                    log.exception("%s: receive failed", endpoint.name)
                self._sync_fds(endpoint)
        self.cpu = time.thread_time()


def realtime_thread(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO ``priority`` (Linux, needs CAP_SYS_NICE);
    False when refused. For threads that sleep between short bursts of work."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        return False
    return True
