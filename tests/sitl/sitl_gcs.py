"""A small pymavlink ground station for the conformance tests (loopback UDP only).

It binds the ground-station port (``udpin``), decodes with pymavlink's dialect parser,
sends GCS heartbeats at 1 Hz (wall) and optionally streams a setpoint at a fixed wall rate,
all from one background thread; tests read what arrived and wait on conditions.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

M = mavlink
# type_mask bits (1 = ignore): 1 2 4 position, 8 16 32 velocity, 64 128 256 acceleration,
# 512 force, 1024 yaw, 2048 yaw rate
TYPE_MASK_POS = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # position + yaw
TYPE_MASK_VEL = 1 | 2 | 4 | 64 | 128 | 256 | 2048  # velocity + yaw


#: the mock's PX4 port layout: vehicle i sends to ``base + i`` and binds ``base + PX4_BANK + i``,
#: so ``free_block(2, PX4_BANK)`` is a free base for up to 40 vehicles
PX4_BANK = 40


class Gcs:
    def __init__(self, port: int, sysid: int = 255, compid: int = 190,
                 heartbeat: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.02)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.remote: tuple[str, int] | None = None
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.latest: dict[str, object] = {}
        self.history: dict[str, list[tuple[float, object]]] = defaultdict(list)
        self.statustexts: list[str] = []
        self.heartbeat_enabled = heartbeat
        self.stream: Callable[[], object] | None = None
        self.stream_hz = 20.0
        self._running = True
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    # --------------------------------------------------------------- thread
    def _loop(self) -> None:
        next_hb = 0.0
        next_sp = 0.0
        while self._running:
            now = time.monotonic()
            if self.remote is not None:
                if self.heartbeat_enabled and now >= next_hb:
                    next_hb = now + 1.0
                    self.send(self.mav.heartbeat_encode(M.MAV_TYPE_GCS,
                                                        M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                stream = self.stream
                if stream is not None and now >= next_sp:
                    next_sp = max(next_sp + 1.0 / self.stream_hz, now - 0.5 / self.stream_hz)
                    msg = stream()
                    if msg is not None:
                        self.send(msg)
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                if not self._running:
                    return
                continue
            self.remote = addr
            msgs = self.parser.parse_buffer(data) or []
            t = time.monotonic()
            with self.cond:
                for msg in msgs:
                    name = msg.get_type()
                    if name == "BAD_DATA":
                        continue
                    self.latest[name] = msg
                    self.history[name].append((t, msg))
                    if name == "STATUSTEXT":
                        self.statustexts.append(msg.text)
                self.cond.notify_all()

    def send(self, msg) -> None:
        if self.remote is None:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.remote)

    def send_raw(self, data: bytes) -> None:
        assert self.remote is not None
        self.sock.sendto(data, self.remote)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2)
        self.sock.close()

    # --------------------------------------------------------------- queries
    def wait(self, predicate: Callable[[], bool], timeout: float, what: str = "") -> None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout:.1f}s waiting for {what}")
                self.cond.wait(min(left, 0.05))

    def wait_msg(self, name: str, timeout: float = 10.0, cond=None):
        """Wait for a message of type ``name`` arriving after now (satisfying ``cond``)."""
        start = len(self.history[name])
        found = []

        def pred() -> bool:
            for _, m in self.history[name][start:]:
                if cond is None or cond(m):
                    found.append(m)
                    return True
            return False

        self.wait(pred, timeout, name)
        return found[0]

    def wait_connected(self, timeout: float = 10.0):
        self.wait(lambda: "HEARTBEAT" in self.latest, timeout, "first heartbeat")
        return self.latest["HEARTBEAT"]

    def count(self, name: str) -> int:
        with self.lock:
            return len(self.history[name])

    def heartbeat(self):
        with self.lock:
            return self.latest.get("HEARTBEAT")

    def command(self, target: int, command: int, *params: float, timeout: float = 15.0,
                use_int: bool = False, frame: int = 0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        start = len(self.history["COMMAND_ACK"])
        if use_int:
            self.send(self.mav.command_int_encode(
                target, 1, frame, command, 0, 0, p[0], p[1], p[2], p[3], int(p[4]), int(p[5]),
                p[6]))
        else:
            self.send(self.mav.command_long_encode(target, 1, command, 0, *p))
        ack = []

        def pred() -> bool:
            for _, m in self.history["COMMAND_ACK"][start:]:
                if m.command == command:
                    ack.append(m)
                    return True
            return False

        self.wait(pred, timeout, f"ack of command {command}")
        return ack[0].result

    def local_position(self):
        with self.lock:
            return self.latest.get("LOCAL_POSITION_NED")

    # --------------------------------------------------------------- PX4 helpers
    def set_mode_px4(self, target: int, main: int, sub: int = 0, timeout: float = 15.0) -> int:
        return self.command(target, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            main, sub, timeout=timeout)

    def position_setpoint(self, target: int, x: float, y: float, z: float, yaw: float = 0.0,
                          vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, ax: float = 0.0,
                          ay: float = 0.0, az: float = 0.0, mask: int = TYPE_MASK_POS,
                          frame: int = M.MAV_FRAME_LOCAL_NED):
        return self.mav.set_position_target_local_ned_encode(
            0, target, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, 0.0)


def px4_mode(heartbeat) -> tuple[int, int]:
    cm = heartbeat.custom_mode
    return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF


def dist(a, b) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b, strict=True)))


class InProcessSim:
    """An :class:`~sitl_mock.autopilot.Autopilot` driven in simulated time, no sockets.

    Messages go both ways through real pymavlink packing and parsing, so what is tested is
    what would be on the wire; time is exact and runs as fast as the CPU allows.
    """

    def __init__(self, autopilot: str = "px4", ready_delay: float = 1.0, heartbeat=True,
                 ideal: bool = True, **cfg) -> None:
        from sitl_mock.autopilot import AutopilotConfig, create_autopilot

        if ideal:
            cfg.setdefault("realism", frozenset())
        self.cfg = AutopilotConfig(autopilot=autopilot, ready_delay=ready_delay, **cfg)
        self.out: list = []
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        self.ap = create_autopilot(self.cfg, self._transmit)
        self.tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.ap_parser = self.ap.dialect.MAVLink(None)
        self.ap_parser.robust_parsing = True
        self.heartbeat = heartbeat
        self.stream: Callable[[], object] | None = None
        self.stream_hz = 20.0
        self._next_hb = 0.0
        self._next_sp = 0.0
        self.latest: dict[str, object] = {}
        self.history: dict[str, list[tuple[float, object]]] = defaultdict(list)
        self.statustexts: list[str] = []

    def _transmit(self, buf: bytes) -> None:
        for msg in self.rx.parse_buffer(buf) or []:
            name = msg.get_type()
            self.latest[name] = msg
            self.history[name].append((self.ap.sim_time, msg))
            if name == "STATUSTEXT":
                self.statustexts.append(msg.text)

    @property
    def t(self) -> float:
        return self.ap.sim_time

    def send(self, msg) -> None:
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self.send_raw(buf)

    def send_raw(self, buf: bytes) -> None:
        """One datagram, parsed exactly as the UDP runner does."""
        from sitl_mock.runner import parse_datagram

        for m in parse_datagram(self.ap_parser, buf):
            self.ap.handle(m)

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        end = self.t + seconds
        while self.t < end - 1e-9:
            if self.heartbeat and self.t >= self._next_hb:
                self._next_hb = self.t + 1.0
                self.send(self.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                   0, 0, 0))
            if self.stream is not None and self.t >= self._next_sp:
                self._next_sp = self.t + 1.0 / self.stream_hz
                msg = self.stream()
                if msg is not None:
                    self.send(msg)
            self.ap.step()
            if until is not None and until():
                return True
        return until is None

    def command(self, command: int, *params: float, use_int=False, frame=0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.history["COMMAND_ACK"])
        if use_int:
            self.send(self.tx.command_int_encode(
                self.cfg.sysid, 1, frame, command, 0, 0, p[0], p[1], p[2], p[3], int(p[4]),
                int(p[5]), p[6]))
        else:
            self.send(self.tx.command_long_encode(self.cfg.sysid, 1, command, 0, *p))
        acks = [m for _, m in self.history["COMMAND_ACK"][n:] if m.command == command]
        assert acks, f"no ack for command {command}"
        return acks[0].result

    def setpoint(self, x=0.0, y=0.0, z=0.0, yaw=0.0, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0,
                 az=0.0, mask=TYPE_MASK_POS, frame=M.MAV_FRAME_LOCAL_NED, target=None):
        return self.tx.set_position_target_local_ned_encode(
            0, self.cfg.sysid if target is None else target, 1, frame, mask, x, y, z, vx, vy,
            vz, ax, ay, az, yaw, 0.0)

    def set_mode_px4(self, main: int, sub: int = 0) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main,
                            sub)

    def mode(self) -> str:
        return self.ap.mode

    def pos(self) -> tuple[float, float, float]:
        return self.ap.position_ned()

    def takeoff_px4(self, alt: float = 2.5) -> None:
        """Wait for the estimate, arm, NAV_TAKEOFF and climb into Hold."""
        self.run(self.cfg.ready_delay + 0.1)
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        nan = float("nan")
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan,
                            self.cfg.home[2] + alt) == M.MAV_RESULT_ACCEPTED
        assert self.run(30, lambda: self.ap.mode == "HOLD" and not self.ap.landed)

    def offboard_px4(self, x: float, y: float, z: float) -> None:
        self.stream = lambda: self.setpoint(x, y, z)
        self.run(1.2)
        assert self.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
