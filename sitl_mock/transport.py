"""The vehicle's MAVLink endpoints on loopback (UDP as PX4 SITL, TCP server as ArduPilot SITL's
5760), link impairments, and the pinning of the ground station's address.

Pinning, when the link is not signed: the vehicle answers whoever talks to it
until the first HEARTBEAT from another system arrives; from then on it is pinned to that
source address: datagrams (or TCP connections) from any other address are dropped before they
are parsed, counted and logged once per address, and nothing is sent to them (telemetry goes
to the pinned address only). A new address takes over only after the pinned one has been
silent for ``takeover_s`` (simulated seconds) and only with a HEARTBEAT of its own, as a
ground station that restarted on another port would. With signing, the signature is the
authentication: packets are taken from any address, and replies go to the address of the last
packet that passed the signature check.
"""

from __future__ import annotations

import collections
import logging
import random
import socket
from collections.abc import Callable
from typing import Any

from sitl_mock.faults import LinkConditions

log = logging.getLogger("sitl_mock.transport")

LOOPBACK = "127.0.0.1"
Address = Any  # (host, port) for UDP, (host, port) of the TCP peer


class PeerGate:
    """Which source address the vehicle listens to (see the module docstring)."""

    def __init__(self, clock: Callable[[], float], takeover_s: float = 3.0) -> None:
        self.clock = clock
        self.takeover_s = takeover_s
        self.pinned: Address | None = None
        self.last_heard = 0.0
        self.dropped: dict[Address, int] = {}
        self.takeovers = 0

    def admit(self, addr: Address) -> str:
        """'open' (not pinned yet), 'pinned' (from the pinned address), 'probe' (another
        address while the pinned one is silent: only its HEARTBEAT counts) or 'drop'."""
        if self.pinned is None:
            return "open"
        if addr == self.pinned:
            return "pinned"
        if self.clock() - self.last_heard > self.takeover_s:
            return "probe"
        return "drop"

    def drop(self, addr: Address) -> None:
        n = self.dropped.get(addr, 0) + 1
        self.dropped[addr] = n
        if n == 1:
            log.warning("ignoring %s: the ground station is pinned to %s (spoof suspected; "
                        "further packets from it are counted)", _fmt(addr), _fmt(self.pinned))

    def heard(self, addr: Address) -> None:
        if addr == self.pinned:
            self.last_heard = self.clock()

    def pin(self, addr: Address) -> None:
        if self.pinned is not None and addr != self.pinned:
            self.takeovers += 1
            log.warning("ground station moved from %s to %s (the old one was silent for "
                        "%.1f s)", _fmt(self.pinned), _fmt(addr),
                        self.clock() - self.last_heard)
        elif self.pinned is None:
            log.info("ground station pinned to %s", _fmt(addr))
        self.pinned = addr
        self.last_heard = self.clock()

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


def _fmt(addr: Address) -> str:
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return str(addr)


class _Impaired:
    """Packet loss and latency (simulated time) shared by both transports."""

    def __init__(self, conditions: LinkConditions, clock: Callable[[], float], seed: int) -> None:
        self.conditions = conditions
        self.clock = clock
        self.rng = random.Random(f"link-{seed}")
        self.out_q: collections.deque[tuple[float, bytes]] = collections.deque()
        self.in_q: collections.deque[tuple[float, bytes, Address]] = collections.deque()
        self.sent = self.dropped_out = self.received = self.dropped_in = 0
        self.remote: Address | None = None

    def transmit(self, buf: bytes) -> None:
        c = self.conditions
        if c.crashed or c.cut or (c.loss_down > 0.0 and self.rng.random() < c.loss_down):
            self.dropped_out += 1
            return
        if c.latency_s > 0.0:
            self.out_q.append((self.clock() + c.latency_s, buf))
            return
        self._send_now(buf)

    def _send_now(self, buf: bytes) -> None:
        raise NotImplementedError

    def _incoming(self, data: bytes, addr: Address, out: list) -> None:
        c = self.conditions
        if c.crashed or c.cut or (c.loss_up > 0.0 and self.rng.random() < c.loss_up):
            self.dropped_in += 1
            return
        self.received += 1
        if c.latency_s > 0.0:
            self.in_q.append((self.clock() + c.latency_s, data, addr))
        else:
            out.append((data, addr))

    def _delayed(self, out: list) -> None:
        if self.in_q:
            now = self.clock()
            while self.in_q and self.in_q[0][0] <= now:
                _, data, addr = self.in_q.popleft()
                out.append((data, addr))

    def flush(self) -> None:
        if self.out_q:
            now = self.clock()
            while self.out_q and self.out_q[0][0] <= now:
                buf = self.out_q.popleft()[1]
                if not (self.conditions.crashed or self.conditions.cut):
                    self._send_now(buf)


class UdpLink(_Impaired):
    """The vehicle's UDP endpoint: binds ``local_port``, talks to ``gcs_port`` until a ground
    station is heard (``gcs_port`` None: silent until then)."""

    stream = False
    url_scheme = "udpin"

    def __init__(self, local_port: int, gcs_port: int | None, conditions: LinkConditions,
                 clock: Callable[[], float], seed: int) -> None:
        super().__init__(conditions, clock, seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((LOOPBACK, local_port))
        self.sock.setblocking(False)
        self.remote = (LOOPBACK, gcs_port) if gcs_port else None

    def fileno_list(self) -> list[socket.socket]:
        return [self.sock]

    def _send_now(self, buf: bytes) -> None:
        if self.remote is None:
            self.dropped_out += 1
            return
        try:
            self.sock.sendto(buf, self.remote)
            self.sent += 1
        except OSError as exc:  # nobody listening yet, buffer full: a radio would lose it too
            self.dropped_out += 1
            log.debug("send failed: %s", exc)

    def receive(self) -> list[tuple[bytes, Address]]:
        """Datagrams now deliverable (after loss and latency), with their source address."""
        out: list[tuple[bytes, Address]] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                log.debug("recv failed: %s", exc)
                break
            self._incoming(data, addr, out)
        self._delayed(out)
        return out

    def close(self) -> None:
        self.sock.close()


class TcpLink(_Impaired):
    """A TCP server on 127.0.0.1:``port`` (as ArduPilot SITL serves SERIAL0 on 5760): one
    ground station at a time; MAVLink is a byte stream here (frames may span reads)."""

    stream = True
    url_scheme = "tcp"

    def __init__(self, port: int, conditions: LinkConditions, clock: Callable[[], float],
                 seed: int, gate: PeerGate | None = None) -> None:
        super().__init__(conditions, clock, seed)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((LOOPBACK, port))
        self.server.listen(4)
        self.server.setblocking(False)
        self.client: socket.socket | None = None
        self.client_addr: Address | None = None
        self.gate = gate
        self.refused_connections = 0
        self.generation = 0  # increments with every new connection (a fresh parser)

    def fileno_list(self) -> list[socket.socket]:
        return [self.server] + ([self.client] if self.client is not None else [])

    def _accept(self) -> None:
        while True:
            try:
                conn, addr = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.client is not None:
                silent = self.gate is None or \
                    self.gate.clock() - self.gate.last_heard > self.gate.takeover_s
                if not silent:
                    self.refused_connections += 1
                    log.warning("refusing a second TCP connection from %s (serving %s)",
                                _fmt(addr), _fmt(self.client_addr))
                    conn.close()
                    continue
                log.warning("TCP ground station %s silent; %s takes over",
                            _fmt(self.client_addr), _fmt(addr))
                self._drop_client()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client, self.client_addr = conn, addr
            self.remote = addr
            self.generation += 1
            if self.gate is not None:
                self.gate.pinned = None  # the connection is the pin (its first HEARTBEAT)

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client = self.client_addr = None
        self.remote = None

    def _send_now(self, buf: bytes) -> None:
        if self.client is None:
            self.dropped_out += 1
            return
        try:
            self.client.send(buf)
            self.sent += 1
        except (BlockingIOError, InterruptedError):
            self.dropped_out += 1
        except OSError:
            self.dropped_out += 1
            self._drop_client()

    def receive(self) -> list[tuple[bytes, Address]]:
        self._accept()
        out: list[tuple[bytes, Address]] = []
        while self.client is not None:
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop_client()
                break
            if not data:
                log.info("TCP ground station %s disconnected", _fmt(self.client_addr))
                self._drop_client()
                break
            self._incoming(data, self.client_addr, out)
        self._delayed(out)
        return out

    def close(self) -> None:
        self._drop_client()
        self.server.close()
