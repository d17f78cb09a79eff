"""The receiving half of :class:`executor.bus.bus.Bus`: declared subscriptions, the checks
every payload passes before it is decoded (size, UTF-8, depth, then the message's own fields),
the filters (session, station, own messages with increasing ``seq``), and the accounting of
what was dropped and why.

Messages that another ground station publishes on the same mission's keys (``foreign``,
``session``, ``station``) are the expected consequence of sharing a bus, not an attack: they
are reported once per reason for the whole bus (not once per key), and counted; :meth:`Receiver.
drop_summary` gives the one line with the count that :meth:`Bus.close` logs.
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from executor.bus.caches import EventLog, PlanCache, StatusCache
from executor.bus.messages import (
    MAX_ANY_PAYLOAD_BYTES,
    MAX_PAYLOAD_BYTES,
    BusEvent,
    BusMessageError,
    PayloadRejected,
    TrajectoryMessage,
    VehicleStatus,
    check_payload,
)
from executor.bus.names import (
    MAX_REPORTED_KEYS,
    STREAMS,
    WILDCARD,
    BusError,
    Stream,
    _short,
    key_expr,
    parse_key,
    validate_name,
)

log = logging.getLogger("executor.bus.bus")


# reasons a received message is dropped (keys of Bus.dropped)
DROP_REASONS = ("size", "utf8", "depth", "json", "invalid", "key", "foreign", "replay",
                "session", "station")
# other ground stations' messages: reported once per reason for the whole bus
OTHER_STATION_REASONS = ("foreign", "session", "station")


class Subscription:
    """A declared subscriber; :meth:`close` undeclares it (idempotent)."""

    def __init__(self, bus: Receiver, subscriber: Any, key: str) -> None:
        self._bus = bus
        self._subscriber = subscriber
        self.key = key

    def close(self) -> None:
        sub, self._subscriber = self._subscriber, None
        if sub is None:
            return
        self._bus._forget(self)
        try:
            sub.undeclare()
        except Exception as exc:  # session already closed
            log.debug("undeclare %s: %s", self.key, exc)

    @property
    def closed(self) -> bool:
        return self._subscriber is None


class Receiver:
    """Subscriptions and drop accounting; :class:`executor.bus.bus.Bus` adds the session,
    publishing and ``is_own``. Subclasses call :meth:`_init_receiver` from ``__init__``."""

    session: Any
    mission: str
    session_id: str
    _lock: threading.Lock
    _closed: bool

    def _init_receiver(self) -> None:
        self._subscriptions: list[Subscription] = []
        self._reported: set[tuple[str, str]] = set()
        self._reject_listeners: list[Callable[[str, str, str], None]] = []
        self._other_keys: set[str] = set()
        self.dropped: collections.Counter[str] = collections.Counter()

    def is_own(self, payload: bytes) -> bool:  # pragma: no cover - Bus defines it
        raise NotImplementedError

    # ------------------------------------------------------------------ subscribing

    def _forget(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)

    def _declare(self, key: str, on_sample: Callable[[Any], None]) -> Subscription:
        with self._lock:
            if self._closed:
                raise BusError("bus is closed")
        subscriber = self.session.declare_subscriber(key, on_sample)
        sub = Subscription(self, subscriber, key)
        with self._lock:
            self._subscriptions.append(sub)
        log.debug("subscribed to %s", key)
        return sub

    def add_reject_listener(self, listener: Callable[[str, str, str], None]) -> None:
        """Call ``listener(key, reason, text)`` the first time a (key, reason) is dropped.

        ``reason`` is one of :data:`DROP_REASONS`; ``text`` one line. Runs on zenoh's thread:
        keep it short (e.g. queue a flight-log event).
        """
        with self._lock:
            self._reject_listeners.append(listener)

    def drop_counts(self) -> dict[str, int]:
        """Messages dropped so far, by reason (a copy of :attr:`dropped`)."""
        with self._lock:
            return dict(self.dropped)

    def _drop(self, key: str, reason: str, text: str) -> None:
        """Count a dropped message; report it once per (key, reason), or once per reason for
        the whole bus when it is another ground station's (:data:`OTHER_STATION_REASONS`)."""
        other = reason in OTHER_STATION_REASONS
        report_key = (WILDCARD if other else key, reason)
        with self._lock:
            self.dropped[reason] += 1
            if other and len(self._other_keys) < MAX_REPORTED_KEYS:
                self._other_keys.add(key)
            first = report_key not in self._reported and \
                len(self._reported) < MAX_REPORTED_KEYS
            if first:
                self._reported.add(report_key)
            listeners = list(self._reject_listeners) if first else []
        if not first:
            log.debug("bus: dropping message on %s (%s): %s", key, reason, text)
            return
        if other:
            log.info("bus: ignoring another ground station's messages on this mission's keys "
                     "(%s: %s); they are counted, the count is logged at close", reason, text)
        else:
            log.warning("bus: dropping message on %s (%s): %s (further drops of this kind on "
                        "this key are counted, not logged)", key[:120], reason, text)
        for listener in listeners:
            try:
                listener(key, reason, text)
            except Exception:
                log.exception("bus: reject listener failed")

    def drop_summary(self) -> str | None:
        """One line counting the other ground stations' messages this bus ignored, or
        ``None``: ``bus: ignored 1234 messages of other ground stations on 9 keys (foreign
        1234)``."""
        with self._lock:
            counts = {r: self.dropped[r] for r in OTHER_STATION_REASONS if self.dropped[r]}
            keys = len(self._other_keys)
        if not counts:
            return None
        total = sum(counts.values())
        parts = ", ".join(f"{r} {n}" for r, n in counts.items())
        return (f"bus: ignored {total} message{'s' if total != 1 else ''} of other ground "
                f"stations on {keys} key{'s' if keys != 1 else ''} ({parts})")

    def _read_sample(self, sample: Any, stream: str) -> tuple[str, bytes] | None:
        """``(key, payload bytes)`` if the payload is within the size limit, else drop."""
        key = str(sample.key_expr)
        payload = sample.payload
        limit = MAX_PAYLOAD_BYTES.get(stream, MAX_ANY_PAYLOAD_BYTES)
        size = len(payload)
        if size > limit:  # checked before copying it out of zenoh
            self._drop(key, "size", f"{size} bytes, more than the {limit} allowed")
            return None
        return key, payload.to_bytes()

    def _subscribe_typed(self, stream: Stream, cls: type, callback: Callable[[Any], None],
                         vehicle: str, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        key = key_expr(self.mission, vehicle, stream)
        if session is not None:
            validate_name(session, "session id")
        if station is not None:
            validate_name(station, "station")
        last_seq: dict[str, int] = {}  # own: per vehicle, the last seq accepted

        def on_sample(sample: Any) -> None:
            try:
                read = self._read_sample(sample, stream)
                if read is None:
                    return
                k, raw = read
                if own and not self.is_own(raw):
                    self._drop(k, "foreign", "not published by this bus session "
                                             f"({self.session_id})")
                    return
                try:
                    msg = cls.from_json(raw)
                except PayloadRejected as exc:
                    self._drop(k, exc.reason, str(exc))
                    return
                except BusMessageError as exc:
                    self._drop(k, "invalid", str(exc))
                    return
                parts = parse_key(k)
                if parts is None or parts[0] != msg.mission or parts[1] != msg.vehicle:
                    self._drop(k, "key", f"message of {_short(msg.mission)}/"
                                         f"{_short(msg.vehicle)} on another key")
                    return
                if session is not None and msg.session != session:
                    self._drop(k, "session", f"session {msg.session!r} from station "
                                             f"{msg.station!r}, not {session!r}")
                    return
                if station is not None and msg.station != station:
                    self._drop(k, "station", f"station {msg.station!r}, not {station!r}")
                    return
                if own:
                    prev = last_seq.get(msg.vehicle)
                    if prev is not None and msg.seq <= prev:
                        self._drop(k, "replay", f"seq {msg.seq} after {prev}")
                        return
                    last_seq[msg.vehicle] = msg.seq
            except Exception:  # never let a payload raise into zenoh
                log.exception("bus: unexpected error reading %s", stream)
                with self._lock:
                    self.dropped["invalid"] += 1
                return
            try:
                callback(msg)
            except Exception:
                log.exception("bus: %s callback failed on %s", stream, k)

        return self._declare(key, on_sample)

    def subscribe_status(self, callback: Callable[[VehicleStatus], None],
                         vehicle: str = WILDCARD, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(VehicleStatus)`` for every status of ``vehicle`` (default all).

        Filters: ``session`` / ``station``: only messages stamped with that session id /
        station id (self-declared, so this separates flights, it does not authenticate);
        ``own=True``: only messages this very bus published (``auth`` tag checked, ``seq``
        increasing), which no other process can forge or replay. A monitor acting on its own
        flight's statuses uses ``own=True``.
        """
        return self._subscribe_typed("status", VehicleStatus, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_events(self, callback: Callable[[BusEvent], None],
                         vehicle: str = WILDCARD, *, session: str | None = None,
                         station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(BusEvent)`` for every event of ``vehicle`` (filters as for status)."""
        return self._subscribe_typed("events", BusEvent, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_plans(self, callback: Callable[[TrajectoryMessage], None],
                        vehicle: str = WILDCARD, *, session: str | None = None,
                        station: str | None = None, own: bool = False) -> Subscription:
        """Call ``callback(TrajectoryMessage)`` for every new plan of ``vehicle``."""
        return self._subscribe_typed("plan", TrajectoryMessage, callback, vehicle,
                                     session=session, station=station, own=own)

    def subscribe_raw(self, callback: Callable[[str, str], None],
                      streams: Sequence[str] = STREAMS,
                      vehicle: str = WILDCARD) -> list[Subscription]:
        """Call ``callback(key, payload_text)`` with the undecoded messages of ``streams``.

        Payloads still pass the size, UTF-8 and depth checks (others are dropped and counted);
        they are not decoded, so filters do not apply.
        """
        subs = []
        for stream in streams:
            def on_sample(sample: Any, stream: str = stream) -> None:
                try:
                    read = self._read_sample(sample, stream)
                    if read is None:
                        return
                    k, raw = read
                    text = check_payload(raw, max_bytes=MAX_PAYLOAD_BYTES[stream])
                except PayloadRejected as exc:
                    self._drop(str(sample.key_expr), exc.reason, str(exc))
                    return
                except Exception:
                    log.exception("bus: unexpected error reading raw %s", stream)
                    return
                try:
                    callback(k, text)
                except Exception:
                    log.exception("bus: raw callback failed on %s", k)

            subs.append(self._declare(key_expr(self.mission, vehicle, stream), on_sample))
        return subs

    def status_cache(self, window_s: float = 2.0, *, session: str | None = None,
                     station: str | None = None, own: bool = False) -> StatusCache:
        """A :class:`StatusCache` fed by a status subscription that lives as long as the bus
        (filters as in :meth:`subscribe_status`)."""
        cache = StatusCache(window_s)
        self.subscribe_status(cache.update, session=session, station=station, own=own)
        return cache

    def event_log(self, maxlen: int = 100, *, session: str | None = None,
                  station: str | None = None, own: bool = False) -> EventLog:
        """An :class:`EventLog` fed by an events subscription that lives as long as the bus."""
        events = EventLog(maxlen)
        self.subscribe_events(events.append, session=session, station=station, own=own)
        return events

    def plan_cache(self, *, session: str | None = None, station: str | None = None,
                   own: bool = False) -> PlanCache:
        """A :class:`PlanCache` fed by a plan subscription that lives as long as the bus."""
        plans = PlanCache()
        self.subscribe_plans(plans.update, session=session, station=station, own=own)
        return plans
