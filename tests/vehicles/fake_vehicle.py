"""A tiny pymavlink autopilot on a loopback socket, for unit tests of the link and commands."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


@dataclass
class Reply:
    """How the fake answers a command: results in turn (None: no ack), optional STATUSTEXT."""

    results: list[int | None]
    text: str | None = None


@dataclass
class FakeVehicle:
    gcs_port: int
    sysid: int = 1
    heartbeat_hz: float = 10.0
    custom_mode: int = 0
    base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    skip_every: int = 0  # skip one sequence number every n messages (simulated loss)
    replies: dict[int, Reply] = field(default_factory=dict)
    commands: list[tuple[float, Any]] = field(default_factory=list)
    received: list[Any] = field(default_factory=list)
    on_message: Callable[[Any], None] | None = None

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.gcs_port + 40))
        self.sock.settimeout(0.002)
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self._stop = threading.Event()
        self._n = 0
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()

    def send(self, msg: Any) -> None:
        with self._lock:
            self._n += 1
            if self.skip_every and self._n % self.skip_every == 0:
                self.mav.seq = (self.mav.seq + 1) % 256  # a "lost" packet
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, ("127.0.0.1", self.gcs_port))
        except OSError:
            pass

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0 / self.heartbeat_hz
                self.send(self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, self.base_mode,
                    self.custom_mode, mavlink.MAV_STATE_STANDBY))
            try:
                data, _ = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            for msg in self.parser.parse_buffer(data) or []:
                self._handle(msg)

    def _handle(self, msg: Any) -> None:
        self.received.append(msg)
        if self.on_message is not None:
            self.on_message(msg)
        kind = msg.get_type()
        if kind == "TIMESYNC" and msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        elif kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            self.commands.append((time.monotonic(), msg))
            reply = self.replies.get(msg.command, Reply([mavlink.MAV_RESULT_ACCEPTED]))
            result = reply.results.pop(0) if len(reply.results) > 1 else reply.results[0]
            if reply.text:
                self.send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_ERROR,
                                                     reply.text.encode()))
            if result is None:
                return
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                self.send(self.mav.command_ack_encode(msg.command, result, 50, 0,
                                                      msg.get_srcSystem(),
                                                      msg.get_srcComponent()))
                result = mavlink.MAV_RESULT_ACCEPTED
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0,
                                                  msg.get_srcSystem(), msg.get_srcComponent()))
