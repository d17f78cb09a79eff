"""One MAVLink 2 connection per vehicle (:class:`MavLink`) and a queue of its messages
(:class:`Subscription`).

Receiving is :class:`vehicles.link.receive.FrameReceiver`'s (the frame filter: pin, system id,
signing, then decode). Sending is thread-safe and never blocks: sockets are non-blocking and
the encoder lock is held only to pack bytes (and, with signing, to stamp them). The link sends
the GCS heartbeat (1 Hz, ``MAV_TYPE_GCS``) and a ``TIMESYNC`` probe (1 Hz) from the hub thread.
"""

from __future__ import annotations

import logging
import math
import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from vehicles import wire
from vehicles.link.addresses import format_address, parse_url
from vehicles.link.dialects import AUTOPILOT_COMPID, GCS_COMPID, GCS_SYSID, dialect_module, mavlink
from vehicles.link.health import LinkEvent, LinkHealth, SigningObservation
from vehicles.link.hub import LinkHub, SystemClock
from vehicles.link.receive import FrameReceiver
from vehicles.link.transports import _Transport, _UdpTransport, open_transport
from vehicles.signing import SignatureVerifier, SigningConfig, configure_signing, signing_timestamp

log = logging.getLogger(__name__)

Listener = Callable[[Any, float], None]
RawListener = Callable[[bytes], None]


class MavLink(FrameReceiver):
    """A MAVLink 2 connection to one vehicle.

    ``sysid`` None: discovered from the first autopilot heartbeat. ``dialect`` is ``common``
    (PX4) or ``ardupilotmega`` (ArduPilot). ``clock`` provides ``now()`` (seconds, possibly
    scaled by a speedup) and ``speedup``; the heartbeat and timesync periods are in its seconds.
    ``signing``: sign what is sent and accept only verified frames (see the module docstring).
    ``min_loss_timeout``/``heartbeat_misses`` set the loss timeout; ``repin_after``: with
    signing, how long the pinned address must be silent before a verified heartbeat from a
    new address takes over.
    """

    def __init__(self, url: str, *, sysid: int | None = None, dialect: str = "common",
                 clock: Any = None, name: str = "", source_system: int = GCS_SYSID,
                 source_component: int = GCS_COMPID, heartbeat_period: float = 1.0,
                 timesync_period: float = 1.0, hub: LinkHub | None = None,
                 signing: SigningConfig | None = None, min_loss_timeout: float = 1.5,
                 heartbeat_misses: float = 2.5, repin_after: float = 3.0) -> None:
        self.url = url
        self.address = parse_url(url)
        self.name = name or url
        self.clock = clock or SystemClock()
        self.dialect = dialect
        self._module = dialect_module(dialect)
        self.heartbeat_period = heartbeat_period
        self.timesync_period = timesync_period
        self.min_loss_timeout = min_loss_timeout
        self.heartbeat_misses = heartbeat_misses
        self.repin_after = repin_after
        self._wanted_sysid = sysid
        self.target_system: int | None = sysid
        self.target_component = AUTOPILOT_COMPID
        self._source = (source_system, source_component)
        self._listeners: list[Listener] = []
        self._raw_listeners: list[RawListener] = []
        self._event_listeners: list[Callable[[LinkEvent], None]] = []
        self._events: deque[LinkEvent] = deque(maxlen=200)
        self._reported: set[tuple[str, Any]] = set()
        self._send_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._heartbeat_event = threading.Event()
        self._transport: _Transport | None = None
        self.mav: Any = None
        self._rx: Any = None
        self._extras = wire.crc_extras(self._module.mavlink_map)
        self._framer: wire.StreamFramer | None = None
        self._signing: tuple[SigningConfig, SignatureVerifier] | None = None
        self._signing_config = signing
        self._last_seq: dict[tuple[int, int], int] = {}
        self._received = 0
        self._lost = 0
        self._bad = 0
        self._sent = 0
        self._spoofed = 0
        self._unsigned_dropped = 0
        self._bad_sig_dropped = 0
        self._replay_dropped = 0
        self._verified = 0
        self._verified_hb = 0
        self._seen_signed = 0
        self._seen_unsigned = 0
        self._unsigned_sources: dict[str, None] = {}
        self._unsigned_hb = 0
        self._unsigned_autopilot: int | None = None
        self._last_heartbeat: float | None = None
        self._last_message: float | None = None
        self._hb_intervals: deque[float] = deque(maxlen=9)
        #: addresses whose frames verify but carry an old timestamp (a vehicle whose signing
        #: clock restarted from its stored value): our heartbeat goes there too until the pin,
        #: so that the vehicle hears a current timestamp and moves its own clock up to it
        self._probe: dict[Any, None] = {}
        self._rtt_ms: float | None = None
        self.last_heartbeat: Any = None
        self.hub = hub
        self._own_hub = False
        self._next_hb = 0.0
        self._next_ts = 0.0
        self._closed = False
        #: the GCS heartbeat (1 Hz). False: a listen-only link whose vehicle's GCS-loss
        #: failsafe (PX4 NAV_DLL_ACT, ArduPilot FS_GCS_ENABLE) sees no ground station
        self.send_heartbeats = True

    # ---- lifecycle ---------------------------------------------------------------------------
    def open(self) -> MavLink:
        """Open the port and start receiving (raises :class:`LinkError`, one line)."""
        self._transport = open_transport(self.address, self.url)
        if not self._transport.datagram:
            self._framer = wire.StreamFramer(self._extras)
        self.mav = self._module.MAVLink(None, srcSystem=self._source[0],
                                        srcComponent=self._source[1])
        self._rx = self._module.MAVLink(None)
        self.set_signing(self._signing_config)
        self._closed = False
        self._next_hb = self.clock.now()
        self._next_ts = self._next_hb + 0.5 * self.timesync_period
        if self.hub is None:
            self.hub = LinkHub(self.clock, name=f"mavlink-rx-{self.name}")
            self._own_hub = True
        self.hub.add(self)
        return self

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.hub is not None and self._transport is not None:
            self.hub.remove(self)
            if self._own_hub:
                self.hub.close()
        if self._transport is not None:
            try:
                self._transport.close()
            except OSError:
                pass

    def __enter__(self) -> MavLink:
        return self.open() if self._transport is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- signing -----------------------------------------------------------------------------
    def set_signing(self, config: SigningConfig | None) -> None:
        """Start (or, with None, stop) signing: outgoing frames are signed from the next one
        on, incoming ones verified from the next datagram on."""
        self._signing_config = config
        if self.mav is not None:
            with self._send_lock:
                configure_signing(self.mav, config)
        self._signing = None if config is None else (config, SignatureVerifier(config.secret_key))

    @property
    def signing(self) -> SigningConfig | None:
        return self._signing_config

    def observed_signing(self) -> SigningObservation:
        with self._stats_lock:
            return SigningObservation(
                configured=self._signing is not None, signed=self._seen_signed,
                unsigned=self._seen_unsigned, verified=self._verified,
                verified_heartbeats=self._verified_hb, unsigned_dropped=self._unsigned_dropped,
                bad_signature_dropped=self._bad_sig_dropped,
                replay_dropped=self._replay_dropped,
                unsigned_sources=tuple(list(self._unsigned_sources)[:3]),
                unsigned_heartbeats=self._unsigned_hb,
                unsigned_autopilot=self._unsigned_autopilot)

    def signing_problem(self) -> str | None:
        """One line when the link is meant to be signed but the vehicle answers unsigned or
        with another key, or has no key while the vehicle signs (for preflight: do not fly
        it); None otherwise (see :meth:`SigningObservation.problem`)."""
        return self.observed_signing().problem(self.name)

    # ---- listeners ---------------------------------------------------------------------------
    def add_listener(self, listener: Listener) -> None:
        """``listener(msg, t)`` is called in the receiver thread for every vehicle message;
        ``t`` is the link clock's time of receipt. It must be quick and must not raise."""
        self._listeners = [*self._listeners, listener]

    def remove_listener(self, listener: Listener) -> None:
        self._listeners = [x for x in self._listeners if x is not listener]

    def add_raw_listener(self, listener: RawListener) -> None:
        """``listener(data)``: the accepted frames of each datagram (or stream read), bytes
        unchanged (signatures intact), in the receiver thread; must not block."""
        self._raw_listeners = [*self._raw_listeners, listener]

    def remove_raw_listener(self, listener: RawListener) -> None:
        self._raw_listeners = [x for x in self._raw_listeners if x is not listener]

    def add_event_listener(self, listener: Callable[[LinkEvent], None]) -> None:
        """``listener(event)`` for each new :class:`LinkEvent` (receiver thread; quick)."""
        self._event_listeners = [*self._event_listeners, listener]

    def events(self) -> list[LinkEvent]:
        """The events reported so far (the last 200)."""
        return list(self._events)

    # ---- sending -----------------------------------------------------------------------------
    def pack(self, msg: Any) -> bytes:
        """Encode ``msg`` with the next sequence number (and signature); thread-safe."""
        with self._send_lock:
            mav = self.mav
            if mav.signing.sign_outgoing:
                now = signing_timestamp()
                if now > mav.signing.timestamp:
                    mav.signing.timestamp = now
            buf = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(buf)
        return buf

    def send(self, msg: Any) -> bool:
        """Encode and send ``msg`` (a pymavlink message object); never blocks."""
        if self._transport is None or self._closed:
            return False
        try:
            buf = self.pack(msg)
        except Exception:  # noqa: BLE001 - a bad field must not kill the caller's loop
            log.exception("%s: cannot pack %s", self.name, msg.get_type())
            return False
        return self.send_bytes(buf)

    def send_bytes(self, buf: bytes) -> bool:
        """Send already-encoded bytes (non-blocking; dropped on a full socket buffer)."""
        transport = self._transport
        if transport is None or not transport.write(buf):
            return False
        self._sent += 1
        return True

    @property
    def source(self) -> tuple[int, int]:
        return self._source

    # ---- waiting -----------------------------------------------------------------------------
    def wait_heartbeat(self, timeout: float) -> bool:
        """Wait (``timeout`` in link-clock seconds) for the vehicle's first heartbeat."""
        return self._heartbeat_event.wait(timeout / self.clock.speedup)

    def clock_sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of the link clock (on the clock itself where it can: a lockstep
        clock then passes them only as the vehicles do)."""
        sleep = getattr(self.clock, "sleep", None)
        if sleep is not None:
            sleep(max(0.0, seconds))
        else:
            time.sleep(max(0.0, seconds) / self.clock.speedup)

    @property
    def connected(self) -> bool:
        return self._heartbeat_event.is_set()

    @property
    def pinned_address(self) -> str | None:
        t = self._transport
        return format_address(t.peer) if t is not None and t.datagram and t.pinned else None

    def heartbeat_interval(self) -> float | None:
        """Median interval (link clock s) of the vehicle's recent heartbeats."""
        with self._stats_lock:
            if not self._hb_intervals:
                return None
            return statistics.median(self._hb_intervals)

    def loss_timeout(self, interval: float | None = None) -> float:
        """Silence (link clock s) after which the vehicle counts as lost: at least
        ``min_loss_timeout``, and ``heartbeat_misses`` heartbeat intervals (1 Hz assumed
        until two heartbeats were timed)."""
        if interval is None:
            interval = self.heartbeat_interval()
        return max(self.min_loss_timeout,
                   self.heartbeat_misses * (1.0 if interval is None else interval))

    def health(self) -> LinkHealth:
        now = self.clock.now()
        interval = self.heartbeat_interval()
        timeout = self.loss_timeout(interval)
        problem = self.signing_problem()
        with self._stats_lock:
            age = math.inf if self._last_heartbeat is None else now - self._last_heartbeat
            msg_age = math.inf if self._last_message is None else now - self._last_message
            total = self._received + self._lost
            return LinkHealth(
                connected=self.connected, heartbeat_age=age, received=self._received,
                lost=self._lost, loss=(self._lost / total) if total else 0.0,
                latency_ms=self._rtt_ms, bad_data=self._bad, sent=self._sent,
                message_age=msg_age, heartbeat_interval=interval, loss_timeout=timeout,
                pinned=self.pinned_address, signing=self._signing is not None,
                signed_received=self._verified, unsigned_dropped=self._unsigned_dropped,
                bad_signature_dropped=self._bad_sig_dropped,
                replay_dropped=self._replay_dropped, spoofed_dropped=self._spoofed,
                signing_problem=problem)

    # ---- hub endpoint ------------------------------------------------------------------------
    def fds(self) -> tuple[int, ...]:
        t = self._transport
        return () if t is None or self._closed else t.fds()

    def fileno(self) -> int:
        return self.fds()[-1]

    def on_readable(self, fd: int) -> None:
        t = self._transport
        if t is not None and not self._closed:
            t.read(fd, self)

    def timers(self, now: float) -> float:
        """Send the heartbeat / timesync when due; returns the clock time of the next one."""
        if self._transport is not None:
            self._transport.flush()
        if now >= self._next_hb:
            if self.send_heartbeats:
                self._send_heartbeat()
            self._next_hb = max(self._next_hb + self.heartbeat_period, now)
        if now >= self._next_ts:
            if self.target_system is not None:
                self._send_timesync()
            self._next_ts = max(self._next_ts + self.timesync_period, now)
        return min(self._next_hb, self._next_ts)

    def _send_heartbeat(self) -> None:
        msg = self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, mavlink.MAV_STATE_ACTIVE)
        t = self._transport
        if self._probe and isinstance(t, _UdpTransport) and not t.pinned:
            for addr in list(self._probe):
                t.write_to(self.pack(msg), addr)
            return
        self.send(msg)

    def _send_timesync(self) -> None:
        self.send(self.mav.timesync_encode(0, time.monotonic_ns()))


class Subscription:
    """Messages of some types from a link, queued for a thread that waits for them.

    ``with Subscription(link, {"MISSION_ACK", ...}) as sub: msg = sub.get(timeout)``; the
    timeout is in link-clock seconds; ``get`` returns None when it expires.
    """

    def __init__(self, link: MavLink, types: set[str] | frozenset[str]) -> None:
        self.link = link
        self.types = frozenset(types)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def _on(self, msg: Any, now: float) -> None:
        if msg.get_type() in self.types:
            self._queue.put(msg)

    def __enter__(self) -> Subscription:
        self.link.add_listener(self._on)
        return self

    def __exit__(self, *exc: object) -> None:
        self.link.remove_listener(self._on)

    def get(self, timeout: float) -> Any:
        try:
            return self._queue.get(timeout=max(0.0, timeout) / self.link.clock.speedup)
        except queue.Empty:
            return None

    def get_until(self, deadline: float, accept: Callable[[Any], bool]) -> Any:
        """The first queued message that ``accept`` takes, before the link-clock ``deadline``
        (others are discarded); None on time-out."""
        while True:
            remaining = deadline - self.link.clock.now()
            if remaining <= 0:
                return None
            msg = self.get(remaining)
            if msg is None:
                return None
            if accept(msg):
                return msg

