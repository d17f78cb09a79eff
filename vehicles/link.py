"""One MAVLink 2 connection per vehicle (the IO layer; no autopilot knowledge here).

URLs (the mission file's ``vehicles[i].url``, or ``--connect ID=URL``)::

    udpin://HOST:PORT     listen on HOST:PORT; reply to the vehicle's address (PX4 SITL's GCS side)
    udpout://HOST:PORT    send to HOST:PORT (and receive the replies on the same socket)
    udp://HOST:PORT       same as udpin (MAVSDK spelling)
    tcp://HOST:PORT       connect to a TCP server (ArduPilot SITL's 5760)
    tcpin://HOST:PORT     accept one TCP client
    serial:///dev/ttyUSB0:57600   (or ?baud=57600)   a serial radio (needs pyserial)

:func:`parse_url` and :meth:`MavLink.open` raise nothing but :class:`LinkError` (one line).

Receiving. Every endpoint is served by one :class:`LinkHub` thread (a selector over all sockets;
a link without a hub gets a private one). Each frame is looked at *before* pymavlink decodes it
(:mod:`vehicles.wire`), cheapest test first:

1. **Pinned address** (UDP). A ``udpin`` link pins the vehicle to the source address of its
   first heartbeat (``udpout``: to the address it sends to). A datagram from any other address
   is dropped right after ``recvfrom_into`` — no copy, no parse — counted and reported once per
   address (``spoof_suspected``). With signing, a vehicle that fell silent for
   ``repin_after`` s may come back from a new address, but only with a verified heartbeat.
2. **System id**: frames of other systems (and our own id, i.e. another GCS) are ignored.
3. **Signing** (:class:`~vehicles.signing.SigningConfig`): unsigned frames are dropped
   (``unsigned``), and signed ones must verify and carry a new timestamp (``bad_signature``,
   ``replay``), each counted and reported once per (address, system, component).
4. Only then ``decode``; listeners get the message, raw listeners (GCS forwarding) the accepted
   frames, bytes unchanged.

The kernel receive buffer is raised (``SO_RCVBUF``, up to ``net.core.rmem_max``) so that a
burst of junk on the port, read at ~1 µs a datagram, does not push the vehicle's own datagrams
out of the queue.

Sending is thread-safe and never blocks: sockets are non-blocking and the encoder lock is held
only to pack bytes (and, with signing, to stamp them). The link sends the GCS heartbeat (1 Hz,
``MAV_TYPE_GCS``) and a ``TIMESYNC`` probe (1 Hz) from the hub thread.

Health: the age of the last message of any kind from the vehicle (:attr:`LinkHealth.message_age`)
against a loss timeout that adapts to the heartbeat interval the vehicle really grants (PX4
keeps HEARTBEAT at 1 Hz whatever is asked: ``loss_timeout = max(min_loss_timeout,
heartbeat_misses × measured interval)``); packet loss from the MAVLink sequence numbers per
(system, component) (loss = missing / (received + missing)); the round-trip latency from
``TIMESYNC`` (the vehicle echoes our ``ts1``).
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import math
import os
import queue
import re
import selectors
import socket
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicles import wire  # noqa: E402
from vehicles.signing import (  # noqa: E402
    SIGNATURE_OK,
    SignatureVerifier,
    SigningConfig,
    configure_signing,
    signing_timestamp,
)

log = logging.getLogger(__name__)

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
RECV_BUFFER_BYTES = 4 * 1024 * 1024
READ_BUDGET = 512  # datagrams read per wake-up before the hub looks at the other links
STREAM_OUT_MAX = 256 * 1024  # bytes queued on a TCP/serial link before messages are dropped

Listener = Callable[[Any, float], None]
RawListener = Callable[[bytes], None]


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

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp",
            "tcpin": "tcpin", "serial": "serial"}
_DOTTED = re.compile(r"[0-9.]+")
_HOSTNAME = re.compile(r"(?=.{1,253}$)[A-Za-z0-9_]([A-Za-z0-9_-]{0,62})"
                       r"(\.[A-Za-z0-9_]([A-Za-z0-9_-]{0,62}))*\.?")


def parse_url(url: str) -> LinkAddress:
    """Parse a vehicle URL. Raises only :class:`LinkError`, whose text is one line naming the
    URL and what is wrong (scheme, IPv6 brackets, IPv4 address, port, baud rate)."""
    text = _show(url)
    if not isinstance(url, str):
        raise LinkError(f"{text}: a vehicle URL is text like udpin://127.0.0.1:14540")
    try:
        return _parse_url(url, text)
    except LinkError:
        raise
    except Exception as exc:  # noqa: BLE001 - the contract: nothing but LinkError escapes
        raise LinkError(f"{text}: not a vehicle URL ({_one_line(exc)})") from None


def _parse_url(url: str, text: str) -> LinkAddress:
    if any(c in url for c in "\x00\r\n\t "):
        raise LinkError(f"{text}: a URL cannot contain spaces or control characters")
    if "://" not in url:
        raise LinkError(f"{text}: not a URL; write e.g. udpin://127.0.0.1:14540")
    try:
        parts = urlsplit(url)
    except ValueError as exc:  # "Invalid IPv6 URL" for a missing bracket
        raise LinkError(f"{text}: {_one_line(exc)} (write IPv6 as udpin://[::1]:14540)"
                        ) from None
    scheme = _SCHEMES.get(parts.scheme.lower())
    if scheme is None:
        raise LinkError(f"{text}: unknown scheme {parts.scheme!r}; use one of "
                        f"{', '.join(sorted(_SCHEMES))}")
    if scheme == "serial":
        return _parse_serial(parts, text)
    try:
        port = parts.port
    except ValueError:
        raise LinkError(f"{text}: port is not a number in 1..65535") from None
    if port is None:
        raise LinkError(f"{text}: no port (write {scheme}://HOST:PORT)")
    if port == 0 and scheme in ("udpout", "tcp"):
        raise LinkError(f"{text}: port 0 cannot be connected to")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise LinkError(f"{text}: unexpected path or query after HOST:PORT")
    host = parts.hostname or ("0.0.0.0" if scheme in ("udpin", "tcpin") else "127.0.0.1")
    _check_host(host, text)
    return LinkAddress(scheme, host=host, port=port)


def _check_host(host: str, text: str) -> None:
    if ":" in host:
        try:
            ipaddress.IPv6Address(host.split("%", 1)[0])
        except ValueError:
            raise LinkError(f"{text}: {host!r} is not an IPv6 address") from None
        return
    if _DOTTED.fullmatch(host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise LinkError(f"{text}: {host!r} is not an IPv4 address") from None
        return
    if not _HOSTNAME.fullmatch(host):
        raise LinkError(f"{text}: {host!r} is not a host name")


def _parse_serial(parts: Any, text: str) -> LinkAddress:
    path = parts.path or parts.netloc
    query = parse_qs(parts.query)
    baud = 57600
    if "baud" in query:
        baud_text = query["baud"][0]
    elif ":" in path:
        path, baud_text = path.rsplit(":", 1)
    else:
        baud_text = str(baud)
    try:
        baud = int(baud_text)
    except ValueError:
        raise LinkError(f"{text}: baud rate {baud_text!r} is not a number") from None
    if not 50 <= baud <= 20_000_000:
        raise LinkError(f"{text}: baud rate {baud} is out of range")
    if not path:
        raise LinkError(f"{text}: no serial device")
    return LinkAddress("serial", device=path, baud=baud)


def _one_line(x: object) -> str:
    """``str(x)`` on one line, at most 120 characters."""
    text = " ".join(str(x).split())
    return text if len(text) <= 120 else text[:117] + "..."


def _show(url: object) -> str:
    """A URL as it appears in messages: quoted, one line, at most 120 characters."""
    return repr(_one_line(url)) if isinstance(url, str) else _one_line(repr(url))


def format_address(addr: Any) -> str:
    """``host:port`` of a socket address (``[v6]:port``), or ``str(addr)``."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        host = str(addr[0])
        return f"[{host}]:{addr[1]}" if ":" in host else f"{host}:{addr[1]}"
    return "" if addr is None else str(addr)


# --------------------------------------------------------------------------------------------
# Events and health
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkEvent:
    """Something a link noticed, reported once per ``(kind, source)``.

    ``kind``: ``pinned`` (first heartbeat: the vehicle's address), ``spoof_suspected``
    (datagrams from another address), ``unsigned`` / ``bad_signature`` / ``replay`` /
    ``stale`` (dropped by signing), ``repinned`` (a verified heartbeat from a new address after
    silence), ``closed`` (the TCP peer hung up), ``extra_client`` (a second TCP client).
    ``source``: the address (``host:port``); ``time``: the link clock.
    """

    kind: str
    link: str
    source: str
    message: str
    time: float
    sysid: int | None = None
    compid: int | None = None

    @property
    def is_attack(self) -> bool:
        """True for drops that suggest someone else is talking on the link."""
        return self.kind in ("spoof_suspected", "unsigned", "bad_signature", "replay", "stale",
                             "extra_client")


@dataclass(frozen=True)
class SigningObservation:
    """What the link saw of the vehicle's signing (for preflight and provisioning).

    ``configured``: the link has a key. Without a key, ``signed``/``unsigned`` count the
    vehicle's frames that carried / lacked a signature (nothing is verified). With a key,
    ``verified`` counts frames that verified, the ``*_dropped`` the ones refused.
    """

    configured: bool
    signed: int = 0
    unsigned: int = 0
    verified: int = 0
    verified_heartbeats: int = 0
    unsigned_dropped: int = 0
    bad_signature_dropped: int = 0
    replay_dropped: int = 0
    unsigned_sources: tuple[str, ...] = ()

    def problem(self, name: str) -> str | None:
        """One line when a link meant to be signed hears the vehicle only unsigned (or
        wrongly signed), or when a link without a key hears a vehicle that signs everything
        (it will drop every command of that link, as PX4 and ArduPilot do once keyed); None
        when signing works, is off on both sides, or nothing arrived yet."""
        if not self.configured:
            if self.signed and not self.unsigned:
                return (f"{name}: the vehicle signs its messages but this link has no signing "
                        f"key, so the vehicle drops its commands; give it the vehicle's key "
                        f"(--signing-key or the mission's signing_key)")
            return None
        if self.verified:
            return None
        if self.unsigned_dropped:
            where = f" from {', '.join(self.unsigned_sources)}" if self.unsigned_sources else ""
            return (f"{name}: answers unsigned ({self.unsigned_dropped} unsigned messages"
                    f"{where} dropped); give it the key with `executor keys provision`")
        if self.bad_signature_dropped or self.replay_dropped:
            return (f"{name}: answers with signatures that do not verify with this key "
                    f"({self.bad_signature_dropped + self.replay_dropped} messages dropped); "
                    f"wrong key file?")
        return None


@dataclass(frozen=True)
class LinkHealth:
    """A snapshot of a link's quality (times in the link clock's seconds, latency in wall ms).

    ``message_age``: since the last message of any kind from the vehicle (inf: never);
    ``heartbeat_interval``: the measured (median) interval of its heartbeats, None until two
    arrived; ``loss_timeout``: the age past which the vehicle counts as lost (see the module
    docstring); ``lost``: connected once and silent for longer than that.
    """

    connected: bool
    heartbeat_age: float  # s since the vehicle's last heartbeat (inf: never)
    received: int  # packets received from the vehicle
    lost: int  # packets missing in its sequence numbers
    loss: float  # lost / (received + lost)
    latency_ms: float | None  # TIMESYNC round trip
    bad_data: int  # undecodable frames / CRC errors
    sent: int
    message_age: float = math.inf
    heartbeat_interval: float | None = None
    loss_timeout: float = 2.5
    pinned: str | None = None  # the vehicle's address (UDP)
    signing: bool = False
    signed_received: int = 0
    unsigned_dropped: int = 0
    bad_signature_dropped: int = 0
    replay_dropped: int = 0
    spoofed_dropped: int = 0  # datagrams from another address than the pinned one
    signing_problem: str | None = None

    @property
    def vehicle_lost(self) -> bool:
        """Nothing from the vehicle for longer than ``loss_timeout`` (after it was heard)."""
        return self.connected and self.message_age > self.loss_timeout

    def healthy(self, max_heartbeat_age: float | None = None, max_loss: float = 0.2) -> bool:
        """Heard within the loss timeout (or ``max_heartbeat_age`` of message age when given)
        and losing at most ``max_loss`` of the packets."""
        limit = self.loss_timeout if max_heartbeat_age is None else max_heartbeat_age
        return self.connected and self.message_age <= limit and self.loss <= max_loss

    def describe(self) -> str:
        lat = f"{self.latency_ms:.0f} ms" if self.latency_ms is not None else "? ms"
        text = (f"last message {self.message_age:.1f} s ago (timeout {self.loss_timeout:.1f} s)"
                f", hb {self.heartbeat_age:.1f} s, loss {100 * self.loss:.1f} %, rtt {lat}")
        drops = [f"{n} {what}" for n, what in (
            (self.spoofed_dropped, "from other addresses"),
            (self.unsigned_dropped, "unsigned"),
            (self.bad_signature_dropped + self.replay_dropped, "badly signed"))
            if n]
        if drops:
            text += ", dropped " + ", ".join(drops)
        return text

    def as_dict(self) -> dict[str, Any]:
        return {"connected": self.connected, "heartbeat_age": _finite(self.heartbeat_age),
                "received": self.received, "lost": self.lost, "loss": self.loss,
                "latency_ms": self.latency_ms, "bad_data": self.bad_data, "sent": self.sent,
                "message_age": _finite(self.message_age),
                "heartbeat_interval": self.heartbeat_interval,
                "loss_timeout": self.loss_timeout, "pinned": self.pinned,
                "signing": self.signing, "signed_received": self.signed_received,
                "unsigned_dropped": self.unsigned_dropped,
                "bad_signature_dropped": self.bad_signature_dropped,
                "replay_dropped": self.replay_dropped, "spoofed_dropped": self.spoofed_dropped}


def _finite(x: float) -> float | None:
    return None if x == float("inf") else x


class SystemClock:
    """The default clock: monotonic seconds, at speedup 1 (see ``executor.flight.flight.Clock``)."""

    speedup = 1.0

    def now(self) -> float:
        return time.monotonic()


# --------------------------------------------------------------------------------------------
# Transports
# --------------------------------------------------------------------------------------------

class _Transport:
    """A socket or serial port: ``fds()`` to select on, ``read(fd, link)`` drains it into
    ``link._on_bytes(data, addr)``, ``write(buf)`` never blocks."""

    datagram = False
    peer: Any = None  # the address frames are sent to / must come from (UDP)
    pinned = False

    def fds(self) -> tuple[int, ...]:
        raise NotImplementedError

    def read(self, fd: int, link: MavLink) -> None:
        raise NotImplementedError

    def write(self, buf: bytes) -> bool:
        raise NotImplementedError

    def flush(self) -> None:
        """Push out bytes a stream could not take at once."""

    def close(self) -> None:
        raise NotImplementedError


def _resolve(a: LinkAddress, url: str, kind: int, passive: bool) -> tuple[int, Any]:
    flags = socket.AI_PASSIVE if passive else 0
    try:
        infos = socket.getaddrinfo(a.host, a.port, socket.AF_UNSPEC, kind, 0, flags)
    except (socket.gaierror, UnicodeError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, socket.gaierror) and exc.strerror else exc
        raise LinkError(f"{url}: cannot resolve host {a.host!r} ({_one_line(reason)})"
                        ) from None
    if not infos:
        raise LinkError(f"{url}: cannot resolve host {a.host!r}")
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


def _os_error(url: str, what: str, exc: OSError) -> LinkError:
    reason = exc.strerror or str(exc)
    hint = ""
    if exc.errno == errno.EADDRINUSE:
        hint = " — another program (or another vehicle's link) uses this port"
    elif exc.errno == errno.EADDRNOTAVAIL:
        hint = " — that address is not one of this machine's"
    elif exc.errno == errno.EACCES:
        hint = " — ports below 1024 need privileges"
    return LinkError(f"{url}: cannot {what} ({reason}){hint}")


class _UdpTransport(_Transport):
    datagram = True

    def __init__(self, a: LinkAddress, url: str) -> None:
        family, sockaddr = _resolve(a, url, socket.SOCK_DGRAM, passive=a.scheme == "udpin")
        try:
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as exc:
            raise _os_error(url, "create a socket", exc) from None
        try:
            try:
                limit = int(open("/proc/sys/net/core/rmem_max").read())  # noqa: SIM115
            except (OSError, ValueError):
                limit = RECV_BUFFER_BYTES
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, min(RECV_BUFFER_BYTES, limit))
            if a.scheme == "udpin":
                # no SO_REUSEADDR: a second program on the port must fail, not share it
                sock.bind(sockaddr)
                self.peer = None
            else:
                # an ephemeral local port now (not at the first send): replies have a fixed
                # place to come to, and logs can name it
                sock.bind(("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0))
                self.peer = sockaddr
                self.pinned = True
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            what = f"bind {format_address(sockaddr)}" if a.scheme == "udpin" else "open"
            raise _os_error(url, what, exc) from None
        self.sock = sock
        self._fd = sock.fileno()
        self._buf = bytearray(65536)
        self._view = memoryview(self._buf)

    def fds(self) -> tuple[int, ...]:
        return (self._fd,)

    def read(self, fd: int, link: MavLink) -> None:
        recv = self.sock.recvfrom_into
        buf, view = self._buf, self._view
        for _ in range(READ_BUDGET):
            try:
                n, addr = recv(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ECONNREFUSED after an ICMP error, ...
                log.debug("%s: recv failed: %s", link.name, exc)
                return
            if self.pinned and addr != self.peer and not link._from_elsewhere(addr):
                continue  # dropped before any parsing
            link._on_bytes(bytes(view[:n]), addr)

    def pin(self, addr: Any) -> None:
        self.peer = addr
        self.pinned = True

    def write(self, buf: bytes) -> bool:
        peer = self.peer
        if peer is None:
            return False
        return self.write_to(buf, peer)

    def write_to(self, buf: bytes, addr: Any) -> bool:
        try:
            self.sock.sendto(buf, addr)
        except OSError:  # EAGAIN on a full buffer, unreachable, ...
            return False
        return True

    def close(self) -> None:
        self.sock.close()


class _StreamOut:
    """A bounded output queue for stream transports (a partial ``send`` keeps the rest)."""

    def __init__(self) -> None:
        self._pending = bytearray()
        self._lock = threading.Lock()
        self.dropped = 0

    def write(self, buf: bytes, send: Callable[[bytes], int]) -> bool:
        with self._lock:
            if self._pending:
                if len(self._pending) + len(buf) > STREAM_OUT_MAX:
                    self.dropped += 1
                    return False
                self._pending += buf
                self._flush(send)
                return True
            try:
                n = send(buf)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                return False
            if n < len(buf):
                self._pending += buf[n:]
            return True

    def flush(self, send: Callable[[bytes], int]) -> None:
        with self._lock:
            self._flush(send)

    def _flush(self, send: Callable[[bytes], int]) -> None:
        while self._pending:
            try:
                n = send(bytes(self._pending))
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._pending.clear()
                return
            if n <= 0:
                return
            del self._pending[:n]


class _TcpTransport(_Transport):
    """``tcp`` (connect to the vehicle) or ``tcpin`` (accept one vehicle connection)."""

    def __init__(self, a: LinkAddress, url: str, connect_timeout: float = 3.0) -> None:
        family, sockaddr = _resolve(a, url, socket.SOCK_STREAM, passive=a.scheme == "tcpin")
        self.url = url
        self._out = _StreamOut()
        self.sock: socket.socket | None = None
        self.listener: socket.socket | None = None
        try:
            s = socket.socket(family, socket.SOCK_STREAM)
        except OSError as exc:
            raise _os_error(url, "create a socket", exc) from None
        try:
            if a.scheme == "tcp":
                s.settimeout(connect_timeout)
                s.connect(sockaddr)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.setblocking(False)
                self.sock = s
            else:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TCP TIME_WAIT only
                s.bind(sockaddr)
                s.listen(1)
                s.setblocking(False)
                self.listener = s
        except TimeoutError:
            s.close()
            raise LinkError(f"{url}: cannot connect (no answer within {connect_timeout:g} s)"
                            ) from None
        except OSError as exc:
            s.close()
            raise _os_error(url, "connect" if a.scheme == "tcp" else
                            f"listen on {format_address(sockaddr)}", exc) from None

    def fds(self) -> tuple[int, ...]:
        out = []
        if self.listener is not None:
            out.append(self.listener.fileno())
        if self.sock is not None:
            out.append(self.sock.fileno())
        return tuple(out)

    def read(self, fd: int, link: MavLink) -> None:
        if self.listener is not None and fd == self.listener.fileno():
            try:
                conn, addr = self.listener.accept()
            except OSError:
                return
            if self.sock is not None:
                link._report("extra_client", addr, None, None,
                             f"{link.name}: second TCP client from {format_address(addr)} "
                             f"refused (one vehicle per link)")
                conn.close()
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            self.sock = conn
            self.peer = addr
            return
        sock = self.sock
        if sock is None:
            return
        for _ in range(64):
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                data = b""
                log.debug("%s: recv failed: %s", link.name, exc)
            if not data:
                link._report("closed", self.peer, None, None,
                             f"{link.name}: the TCP peer closed the connection")
                sock.close()
                self.sock = None
                return
            link._on_bytes(data, self.peer)

    def write(self, buf: bytes) -> bool:
        sock = self.sock
        if sock is None:
            return False
        return self._out.write(buf, sock.send)

    def flush(self) -> None:
        if self.sock is not None:
            self._out.flush(self.sock.send)

    def close(self) -> None:
        for s in (self.sock, self.listener):
            if s is not None:
                s.close()


class _SerialTransport(_Transport):
    def __init__(self, a: LinkAddress, url: str) -> None:
        try:
            import serial  # noqa: PLC0415 - optional dependency
        except ImportError:
            raise LinkError(f"{url}: serial links need the pyserial package "
                            f"(pip install pyserial)") from None
        try:
            self.port = serial.Serial(a.device, a.baud, timeout=0, write_timeout=0)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise LinkError(f"{url}: cannot open {a.device} ({_one_line(exc)})") from None
        self._out = _StreamOut()
        self._serial_timeout = serial.SerialTimeoutException

    def fds(self) -> tuple[int, ...]:
        return (self.port.fileno(),)

    def read(self, fd: int, link: MavLink) -> None:
        try:
            data = self.port.read(65536)
        except Exception as exc:  # noqa: BLE001 - a pulled USB cable
            log.debug("%s: serial read failed: %s", link.name, exc)
            return
        if data:
            link._on_bytes(bytes(data), None)

    def _send(self, buf: bytes) -> int:
        try:
            return int(self.port.write(buf) or 0)
        except self._serial_timeout:
            return 0

    def write(self, buf: bytes) -> bool:
        return self._out.write(buf, self._send)

    def flush(self) -> None:
        self._out.flush(self._send)

    def close(self) -> None:
        self.port.close()


def open_transport(a: LinkAddress, url: str) -> _Transport:
    """The transport of a parsed URL (raises :class:`LinkError`)."""
    if a.scheme in ("udpin", "udpout"):
        return _UdpTransport(a, url)
    if a.scheme in ("tcp", "tcpin"):
        return _TcpTransport(a, url)
    return _SerialTransport(a, url)


# --------------------------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------------------------

class Endpoint(Protocol):
    """What a :class:`LinkHub` serves: sockets to read and timers to run."""

    name: str

    def fds(self) -> tuple[int, ...]: ...

    def on_readable(self, fd: int) -> None: ...

    def timers(self, now: float) -> float: ...


class MavLink:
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
                unsigned_sources=tuple(list(self._unsigned_sources)[:3]))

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

    def remove_event_listener(self, listener: Callable[[LinkEvent], None]) -> None:
        self._event_listeners = [x for x in self._event_listeners if x is not listener]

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

    def clock_sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of the link clock."""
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

    # ---- receiving ---------------------------------------------------------------------------
    def _report(self, kind: str, addr: Any, sysid: int | None, compid: int | None,
                message: str, once_key: Any = None) -> None:
        key = (kind, once_key if once_key is not None else (addr, sysid, compid))
        if key in self._reported:
            return
        self._reported.add(key)
        event = LinkEvent(kind, self.name, format_address(addr), message, self.clock.now(),
                          sysid, compid)
        self._events.append(event)
        level = logging.WARNING if event.is_attack else logging.INFO
        log.log(level, "%s", message)
        for listener in self._event_listeners:
            try:
                listener(event)
            except Exception:  # noqa: BLE001 - a listener must not kill the receiver
                log.exception("%s: event listener failed", self.name)

    def _from_elsewhere(self, addr: Any) -> bool:
        """A datagram from another address than the pinned one: True to process it anyway
        (signing is on and the pinned vehicle has been silent for ``repin_after`` s: a
        verified heartbeat may move the pin), False to drop it (counted, reported once)."""
        if self._signing is not None and self._last_message is not None and \
                self.clock.now() - self._last_message > self.repin_after:
            return True
        self._spoofed += 1
        if ("spoof_suspected", addr) not in self._reported:
            self._report("spoof_suspected", addr, None, None,
                         f"{self.name}: spoof suspected: datagrams from "
                         f"{format_address(addr)}, the vehicle is pinned to "
                         f"{self.pinned_address}; dropped", once_key=addr)
        return False

    def _on_bytes(self, data: bytes, addr: Any) -> None:
        """One datagram (or stream read) from ``addr``."""
        if self._framer is not None:
            frames = self._framer.feed(data)
        else:
            if not data or (data[0] != wire.MAGIC_V2 and data[0] != wire.MAGIC_V1):
                with self._stats_lock:
                    self._bad += 1
                return
            frames = wire.split_datagram(data)
            if not frames:
                with self._stats_lock:
                    self._bad += 1
                return
        accepted: list[bytes] = []
        now = self.clock.now()
        for frame in frames:
            if self._on_frame(frame, addr, now):
                accepted.append(frame)
        if accepted and self._raw_listeners:
            out = data if (self._framer is None and len(accepted) == len(frames)
                           and sum(map(len, frames)) == len(data)) else b"".join(accepted)
            for raw in self._raw_listeners:
                try:
                    raw(out)
                except Exception:  # noqa: BLE001
                    log.exception("%s: raw listener failed", self.name)

    def _on_frame(self, frame: bytes, addr: Any, now: float) -> bool:
        h = wire.header(frame)
        sysid = h.sysid
        if sysid == self._source[0]:
            return False  # another GCS with our id, or our own echo
        target = self.target_system
        if target is not None and sysid != target:
            return False
        signing = self._signing
        signed_ok = False
        if signing is not None:
            config, verifier = signing
            if not h.signed:
                if h.msgid not in config.allow_unsigned:
                    self._drop_unsigned(addr, h)
                    return False
            else:
                if self._framer is None and wire.crc_ok(frame, self._extras) is False:
                    with self._stats_lock:
                        self._bad += 1
                    return False
                verdict = verifier.check(frame, sysid, h.compid)
                if verdict != SIGNATURE_OK:
                    self._drop_signed(verdict, addr, h)
                    return False
                signed_ok = True
        try:
            msg = self._rx.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - pymavlink raises MAVError on bad CRC / layout
            with self._stats_lock:
                self._bad += 1
            return False
        kind = msg.get_type()
        transport = self._transport
        is_hb = kind == "HEARTBEAT" and h.compid == self.target_component and _is_vehicle(msg)
        if target is None:
            if kind != "HEARTBEAT" or not _is_vehicle(msg):
                return False
            self.target_system = target = sysid
            self.target_component = h.compid if h.compid else AUTOPILOT_COMPID
            is_hb = True
        if transport is not None and transport.datagram:
            if not transport.pinned:
                if not is_hb:
                    return False  # nothing from an unpinned address before its heartbeat
                transport.pin(addr)  # type: ignore[attr-defined]
            elif addr != transport.peer:
                # only reached with signing, after the pinned address fell silent
                if not (signed_ok and is_hb):
                    return False
                old = format_address(transport.peer)
                transport.pin(addr)  # type: ignore[attr-defined]
                self._report("repinned", addr, sysid, h.compid,
                             f"{self.name}: verified heartbeat from {format_address(addr)} "
                             f"after {old} fell silent; the link follows it",
                             once_key=("repin", addr))
        if is_hb and not self.connected:
            self._report("pinned", addr, sysid, h.compid,
                         f"{self.name}: vehicle system id {sysid} at "
                         f"{format_address(addr) or self.url}", once_key="pinned")
        with self._stats_lock:
            if signing is not None:
                self._verified += signed_ok
                if signed_ok and is_hb:
                    self._verified_hb += 1
            elif h.signed:
                self._seen_signed += 1
            else:
                self._seen_unsigned += 1
            last = self._last_seq.get((sysid, h.compid))
            if last is not None:
                gap = (h.seq - last - 1) % 256
                if gap < 128:  # larger: a reordered or duplicated packet, not loss
                    self._lost += gap
            self._last_seq[(sysid, h.compid)] = h.seq
            self._received += 1
            self._last_message = now
            if is_hb:
                if self._last_heartbeat is not None:
                    self._hb_intervals.append(now - self._last_heartbeat)
                self._last_heartbeat = now
        if is_hb:
            self.last_heartbeat = msg
            self._heartbeat_event.set()
        elif kind == "TIMESYNC":
            if msg.tc1 != 0:
                rtt = (time.monotonic_ns() - msg.ts1) / 1e6
                if 0 <= rtt < 10_000:
                    with self._stats_lock:
                        self._rtt_ms = rtt
            else:  # the vehicle probes us: answer (PX4 does this)
                self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        for listener in self._listeners:
            try:
                listener(msg, now)
            except Exception:  # noqa: BLE001 - a listener must not kill the receiver
                log.exception("%s: listener failed on %s", self.name, kind)
        return True

    def _drop_unsigned(self, addr: Any, h: wire.FrameHeader) -> None:
        where = format_address(addr)
        with self._stats_lock:
            self._unsigned_dropped += 1
            if where and len(self._unsigned_sources) < 8:
                self._unsigned_sources[where] = None
        self._report("unsigned", addr, h.sysid, h.compid,
                     f"{self.name}: unsigned message(s) from system {h.sysid} component "
                     f"{h.compid}" + (f" at {where}" if where else "") + " dropped")

    def _drop_signed(self, verdict: str, addr: Any, h: wire.FrameHeader) -> None:
        with self._stats_lock:
            if verdict == "bad_signature":
                self._bad_sig_dropped += 1
            else:
                self._replay_dropped += 1
        what = {"bad_signature": "wrongly signed message(s)",
                "replay": "replayed message(s) (old signing timestamp)",
                "stale": "message(s) with a signing timestamp over a minute old"}[verdict]
        t = self._transport
        if verdict == "stale" and t is not None and t.datagram and not t.pinned and \
                len(self._probe) < 4:
            self._probe[addr] = None
        where = format_address(addr)
        self._report(verdict, addr, h.sysid, h.compid,
                     f"{self.name}: {what} from system {h.sysid} component {h.compid}"
                     + (f" at {where}" if where else "") + " dropped")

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


def _is_vehicle(msg: Any) -> bool:
    return (msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def dialect_module(name: str) -> Any:
    """The pymavlink module of dialect ``name`` (``common`` or ``ardupilotmega``)."""
    if name == "common":
        return mavlink
    if name == "ardupilotmega":
        from pymavlink.dialects.v20 import ardupilotmega
        return ardupilotmega
    raise LinkError(f"unknown MAVLink dialect {name!r}")
