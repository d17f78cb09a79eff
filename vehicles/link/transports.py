"""Transports: a UDP socket, a TCP connection (or listener) or a serial port under one link.

Each has ``fds()`` to select on, ``read(fd, link)`` that drains it into ``link._on_bytes(data,
addr)``, and ``write(buf)`` that never blocks (sockets are non-blocking; a stream keeps what the
kernel did not take in a bounded queue, :data:`STREAM_OUT_MAX`). A ``udpin`` socket pins the
vehicle to the source address of its first heartbeat; a datagram from another address is
dropped right after ``recvfrom_into`` unless the link wants it (``link._from_elsewhere``).

The kernel receive buffer is raised (``SO_RCVBUF``, up to ``net.core.rmem_max``) so that a
burst of junk on the port, read at ~1 µs a datagram, does not push the vehicle's own datagrams
out of the queue.
"""

from __future__ import annotations

import errno
import logging
import socket
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from vehicles.link.addresses import LinkAddress, LinkError, _one_line, format_address

if TYPE_CHECKING:
    from vehicles.link.connection import MavLink

log = logging.getLogger(__name__)

RECV_BUFFER_BYTES = 4 * 1024 * 1024
READ_BUDGET = 512  # datagrams read per wake-up before the hub looks at the other links
STREAM_OUT_MAX = 256 * 1024  # bytes queued on a TCP/serial link before messages are dropped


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

