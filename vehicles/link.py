"""One MAVLink 2 connection per vehicle (the IO layer; no autopilot knowledge here).

URLs (the mission file's ``vehicles[i].url``, or ``--connect ID=URL``)::

    udpin://HOST:PORT     listen on HOST:PORT; reply to whoever sent (PX4 SITL's GCS side)
    udpout://HOST:PORT    send to HOST:PORT (and receive the replies on the same socket)
    udp://HOST:PORT       same as udpin (MAVSDK spelling)
    tcp://HOST:PORT       connect to a TCP server (ArduPilot SITL's 5760)
    tcpin://HOST:PORT     accept one TCP client
    serial:///dev/ttyUSB0:57600   (or ?baud=57600)   a serial radio (needs pyserial)

The :class:`MavLink` owns the port (opened by :func:`pymavlink.mavutil.mavlink_connection`),
one receiver thread that reads every datagram, parses it, keeps link statistics and hands each
message to the listeners, and sends the GCS heartbeat (1 Hz, ``MAV_TYPE_GCS``) and a
``TIMESYNC`` probe (1 Hz) from the same thread. Sending is thread-safe and never blocks: the
sockets are non-blocking and the encoder is guarded by a lock that is held only to pack bytes.

Link health: age of the last vehicle heartbeat, packet loss from the MAVLink sequence numbers
per (system, component) (loss = missing / (received + missing)), and the round-trip latency
from ``TIMESYNC`` (the vehicle echoes our ``ts1``).
"""

from __future__ import annotations

import logging
import os
import select
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

log = logging.getLogger(__name__)

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1

Listener = Callable[[Any, float], None]


class LinkError(ValueError):
    """A URL that cannot be used, or a port that cannot be opened; one line."""


# --------------------------------------------------------------------------------------------
# URLs
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkAddress:
    """A parsed vehicle URL."""

    scheme: str  # udpin | udpout | tcp | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def mavutil_device(self) -> str:
        """The ``device`` string of :func:`mavutil.mavlink_connection`."""
        if self.scheme == "serial":
            return self.device
        return f"{self.scheme}:{self.host}:{self.port}"

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp",
            "tcpin": "tcpin", "serial": "serial"}


def parse_url(url: str) -> LinkAddress:
    """Parse a vehicle URL; raises :class:`LinkError` naming what is wrong."""
    parts = urlsplit(url)
    scheme = _SCHEMES.get(parts.scheme.lower())
    if scheme is None:
        raise LinkError(f"{url!r}: unknown scheme {parts.scheme!r}; use one of "
                        f"{sorted(_SCHEMES)}")
    if scheme == "serial":
        path = parts.path or parts.netloc
        baud = 57600
        if "baud" in parse_qs(parts.query):
            baud_text = parse_qs(parts.query)["baud"][0]
        elif ":" in path:
            path, baud_text = path.rsplit(":", 1)
        else:
            baud_text = str(baud)
        try:
            baud = int(baud_text)
        except ValueError:
            raise LinkError(f"{url!r}: baud rate {baud_text!r} is not a number") from None
        if not path:
            raise LinkError(f"{url!r}: no serial device")
        return LinkAddress("serial", device=path, baud=baud)
    try:
        port = parts.port
    except ValueError:
        raise LinkError(f"{url!r}: port is not a number in 0..65535") from None
    if port is None:
        raise LinkError(f"{url!r}: no port (write {scheme}://HOST:PORT)")
    host = parts.hostname or ("0.0.0.0" if scheme in ("udpin", "tcpin") else "127.0.0.1")
    return LinkAddress(scheme, host=host, port=port)


# --------------------------------------------------------------------------------------------
# Health
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkHealth:
    """A snapshot of a link's quality (times in the link clock's seconds, latency in wall ms)."""

    connected: bool
    heartbeat_age: float  # s since the vehicle's last heartbeat (inf: never)
    received: int  # packets received from the vehicle
    lost: int  # packets missing in its sequence numbers
    loss: float  # lost / (received + lost)
    latency_ms: float | None  # TIMESYNC round trip
    bad_data: int  # undecodable bytes / CRC errors
    sent: int

    def healthy(self, max_heartbeat_age: float = 3.0, max_loss: float = 0.2) -> bool:
        return (self.connected and self.heartbeat_age <= max_heartbeat_age
                and self.loss <= max_loss)

    def describe(self) -> str:
        lat = f"{self.latency_ms:.0f} ms" if self.latency_ms is not None else "? ms"
        return f"hb {self.heartbeat_age:.1f} s, loss {100 * self.loss:.1f} %, rtt {lat}"

    def as_dict(self) -> dict[str, Any]:
        return {"connected": self.connected, "heartbeat_age": _finite(self.heartbeat_age),
                "received": self.received, "lost": self.lost, "loss": self.loss,
                "latency_ms": self.latency_ms, "bad_data": self.bad_data, "sent": self.sent}


def _finite(x: float) -> float | None:
    return None if x == float("inf") else x


class SystemClock:
    """The default clock: monotonic seconds, at speedup 1 (see ``executor.flight.Clock``)."""

    speedup = 1.0

    def now(self) -> float:
        return time.monotonic()


# --------------------------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------------------------

class MavLink:
    """A MAVLink 2 connection to one vehicle.

    ``sysid`` None: discovered from the first autopilot heartbeat. ``dialect`` is ``common``
    (PX4) or ``ardupilotmega`` (ArduPilot). ``clock`` provides ``now()`` (seconds, possibly
    scaled by a speedup) and ``speedup``; the heartbeat and timesync periods are in its seconds.
    """

    def __init__(self, url: str, *, sysid: int | None = None, dialect: str = "common",
                 clock: Any = None, name: str = "", source_system: int = GCS_SYSID,
                 source_component: int = GCS_COMPID, heartbeat_period: float = 1.0,
                 timesync_period: float = 1.0, hub: LinkHub | None = None) -> None:
        self.url = url
        self.address = parse_url(url)
        self.name = name or url
        self.clock = clock or SystemClock()
        self.dialect = dialect
        self.heartbeat_period = heartbeat_period
        self.timesync_period = timesync_period
        self._wanted_sysid = sysid
        self.target_system: int | None = sysid
        self.target_component = AUTOPILOT_COMPID
        self._source = (source_system, source_component)
        self._listeners: list[Listener] = []
        self._send_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._heartbeat_event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self.mav: Any = None
        self._last_seq: dict[tuple[int, int], int] = {}
        self._received = 0
        self._lost = 0
        self._bad = 0
        self._sent = 0
        self._last_heartbeat: float | None = None
        self._rtt_ms: float | None = None
        self.last_heartbeat: Any = None
        self.hub = hub
        self._next_hb = 0.0
        self._next_ts = 0.0

    # ---- lifecycle ---------------------------------------------------------------------------
    def open(self) -> MavLink:
        """Open the port and start the receiver thread."""
        a = self.address
        try:
            if a.scheme == "serial":
                conn = mavutil.mavlink_connection(a.device, baud=a.baud,
                                                  source_system=self._source[0],
                                                  source_component=self._source[1])
            else:
                conn = mavutil.mavlink_connection(a.mavutil_device(),
                                                  source_system=self._source[0],
                                                  source_component=self._source[1])
        except ImportError as exc:
            raise LinkError(f"{self.url!r}: cannot open ({exc})") from None
        except OSError as exc:
            raise LinkError(f"{self.url!r}: cannot open ({exc.strerror or exc})") from None
        module = _dialect_module(self.dialect)
        conn.mav = module.MAVLink(conn, srcSystem=self._source[0],
                                  srcComponent=self._source[1])
        conn.mav.robust_parsing = True
        self._conn = conn
        self.mav = conn.mav
        self._stop.clear()
        self._next_hb = self.clock.now()
        self._next_ts = self._next_hb + 0.5 * self.timesync_period
        if self.hub is not None:
            self.hub.add(self)
        else:
            self._thread = threading.Thread(target=self._run, name=f"mavlink-rx-{self.name}",
                                            daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self.hub is not None and self._conn is not None:
            self.hub.remove(self)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass

    def __enter__(self) -> MavLink:
        return self.open() if self._conn is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- listeners ---------------------------------------------------------------------------
    def add_listener(self, listener: Listener) -> None:
        """``listener(msg, t)`` is called in the receiver thread for every vehicle message;
        ``t`` is the link clock's time of receipt. It must be quick and must not raise."""
        self._listeners = [*self._listeners, listener]

    def remove_listener(self, listener: Listener) -> None:
        self._listeners = [x for x in self._listeners if x is not listener]

    # ---- sending -----------------------------------------------------------------------------
    def send(self, msg: Any) -> bool:
        """Encode and send ``msg`` (a pymavlink message object); never blocks."""
        if self._conn is None:
            return False
        with self._send_lock:
            try:
                buf = msg.pack(self.mav)
            except Exception:  # noqa: BLE001 - a bad field must not kill the caller's loop
                log.exception("%s: cannot pack %s", self.name, msg.get_type())
                return False
            self.mav.seq = (self.mav.seq + 1) % 256
            self.mav.total_packets_sent += 1
            self.mav.total_bytes_sent += len(buf)
        return self.send_bytes(buf)

    def send_bytes(self, buf: bytes) -> bool:
        """Send already-encoded bytes (non-blocking; dropped on a full socket buffer)."""
        try:
            self._conn.write(buf)
        except OSError as exc:  # EAGAIN on a full buffer, ECONNREFUSED, ...
            log.debug("%s: send failed: %s", self.name, exc)
            return False
        self._sent += 1
        return True

    def next_seq(self) -> int:
        """Reserve a sequence number for a message encoded outside :meth:`send`."""
        with self._send_lock:
            seq = self.mav.seq
            self.mav.seq = (seq + 1) % 256
            return seq

    @property
    def source(self) -> tuple[int, int]:
        return self._source

    # ---- waiting -----------------------------------------------------------------------------
    def wait_heartbeat(self, timeout: float) -> bool:
        """Wait (``timeout`` in link-clock seconds) for the vehicle's first heartbeat."""
        return self._heartbeat_event.wait(timeout / self.clock.speedup)

    @property
    def connected(self) -> bool:
        return self._heartbeat_event.is_set()

    def health(self) -> LinkHealth:
        now = self.clock.now()
        with self._stats_lock:
            age = float("inf") if self._last_heartbeat is None else now - self._last_heartbeat
            total = self._received + self._lost
            return LinkHealth(
                connected=self.connected, heartbeat_age=age, received=self._received,
                lost=self._lost, loss=(self._lost / total) if total else 0.0,
                latency_ms=self._rtt_ms, bad_data=self._bad, sent=self._sent)

    # ---- receiver ----------------------------------------------------------------------------
    def fileno(self) -> int:
        conn = self._conn
        return conn.fd if getattr(conn, "fd", None) is not None else conn.port.fileno()

    def timers(self, now: float) -> float:
        """Send the heartbeat / timesync when due; returns the clock time of the next one."""
        if now >= self._next_hb:
            self._send_heartbeat()
            self._next_hb = max(self._next_hb + self.heartbeat_period, now)
        if now >= self._next_ts:
            if self.target_system is not None:
                self._send_timesync()
            self._next_ts = max(self._next_ts + self.timesync_period, now)
        return min(self._next_hb, self._next_ts)

    def read_available(self) -> None:
        """Read and handle every datagram waiting on the socket (never blocks)."""
        conn = self._conn
        for _ in range(256):  # drain what is there, then look at the timers again
            try:
                data = conn.recv()
            except OSError as exc:
                if not self._stop.is_set():
                    log.debug("%s: recv failed: %s", self.name, exc)
                return
            if not data:
                return
            self._handle_bytes(data if isinstance(data, bytes | bytearray)
                               else bytes(data, "latin-1"))
            if not self.address.scheme.startswith("udp"):
                return

    def _run(self) -> None:
        fd = self.fileno()
        while not self._stop.is_set():
            now = self.clock.now()
            wait = max(0.0, self.timers(now) - now) / self.clock.speedup
            try:
                readable, _, _ = select.select([fd], [], [], min(wait, 0.1))
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                raise
            if readable:
                self.read_available()

    def _handle_bytes(self, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - pymavlink raises MAVError on garbage
            with self._stats_lock:
                self._bad += 1
            log.debug("%s: parse error: %s", self.name, exc)
            return
        now = self.clock.now()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                with self._stats_lock:
                    self._bad += 1
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src[0] == self._source[0]:
                continue  # another GCS or our own echo
            if self.target_system is None:
                if msg.get_type() != "HEARTBEAT" or not _is_vehicle(msg):
                    continue
                self.target_system = src[0]
                log.info("%s: vehicle system id %d", self.name, src[0])
            elif src[0] != self.target_system:
                continue
            self._count(src, msg.get_seq())
            kind = msg.get_type()
            if kind == "HEARTBEAT" and src[1] == self.target_component and _is_vehicle(msg):
                with self._stats_lock:
                    self._last_heartbeat = now
                self.last_heartbeat = msg
                self._heartbeat_event.set()
            elif kind == "TIMESYNC" and msg.tc1 != 0:
                rtt = (time.monotonic_ns() - msg.ts1) / 1e6
                if 0 <= rtt < 10_000:
                    with self._stats_lock:
                        self._rtt_ms = rtt
            elif kind == "TIMESYNC" and msg.tc1 == 0:
                # the vehicle probes us: answer (PX4 does this)
                self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
            for listener in self._listeners:
                try:
                    listener(msg, now)
                except Exception:  # noqa: BLE001 - a listener must not kill the receiver
                    log.exception("%s: listener failed on %s", self.name, kind)

    def _count(self, src: tuple[int, int], seq: int) -> None:
        with self._stats_lock:
            last = self._last_seq.get(src)
            if last is not None:
                gap = (seq - last - 1) % 256
                if gap < 128:  # larger: a reordered or duplicated packet, not loss
                    self._lost += gap
            self._last_seq[src] = seq
            self._received += 1

    def _send_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, mavlink.MAV_STATE_ACTIVE))

    def _send_timesync(self) -> None:
        self.send(self.mav.timesync_encode(0, time.monotonic_ns()))


class LinkHub:
    """One receiver thread for many links: a selector over their sockets, and their timers.

    With 30 vehicles this replaces 30 threads (and their GIL hand-overs) by one that wakes
    once per burst of datagrams. Links join with ``MavLink(url, hub=hub)``.
    """

    def __init__(self, clock: Any = None, name: str = "mavlink-hub",
                 realtime_priority: int | None = None) -> None:
        self.clock = clock or SystemClock()
        self.realtime_priority = realtime_priority
        self.realtime = False
        self.cpu = 0.0  # s of CPU the receiver thread used (set when it ends)
        #: held while reading one link; a sender that holds it (the setpoint streamer during
        #: a tick) is not interrupted by receive work competing for the GIL
        self.gate = threading.Lock()
        self._selector = selectors.DefaultSelector()
        self._links: list[MavLink] = []
        self._pending: list[tuple[str, MavLink]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread.start()

    def add(self, link: MavLink) -> None:
        with self._lock:
            self._pending.append(("add", link))
        self._wake()

    def remove(self, link: MavLink) -> None:
        with self._lock:
            self._pending.append(("remove", link))
        self._wake()
        if threading.current_thread() is not self._thread:
            deadline = time.monotonic() + 1.0
            while link in self._links and time.monotonic() < deadline:
                time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._wake()
        self._thread.join(timeout=2.0)
        self._selector.close()
        self._wake_r.close()
        self._wake_w.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _apply_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for op, link in pending:
            if op == "add" and link not in self._links:
                self._selector.register(link.fileno(), selectors.EVENT_READ, link)
                self._links.append(link)
            elif op == "remove" and link in self._links:
                try:
                    self._selector.unregister(link.fileno())
                except (KeyError, ValueError, OSError):
                    pass
                self._links.remove(link)

    def _run(self) -> None:
        if self.realtime_priority is not None:
            self.realtime = realtime_thread(self.realtime_priority)
        while not self._stop.is_set():
            self._apply_pending()
            now = self.clock.now()
            due = min((link.timers(now) for link in self._links), default=now + 0.1)
            wait = min(max(0.0, due - now) / self.clock.speedup, 0.1)
            for key, _ in self._selector.select(wait):
                if key.data is None:
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                    continue
                try:
                    with self.gate:
                        key.data.read_available()
                except Exception:  # noqa: BLE001 - one bad link must not stop the others
                    log.exception("%s: receive failed", key.data.name)
        self.cpu = time.thread_time()


def realtime_thread(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO ``priority`` (Linux, needs CAP_SYS_NICE);
    False when refused. For threads that sleep between short bursts of work."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        return False
    return True


def _is_vehicle(msg: Any) -> bool:
    return (msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def _dialect_module(name: str) -> Any:
    if name == "common":
        return mavlink
    if name == "ardupilotmega":
        from pymavlink.dialects.v20 import ardupilotmega
        return ardupilotmega
    raise LinkError(f"unknown MAVLink dialect {name!r}")
