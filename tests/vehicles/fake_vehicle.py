"""A tiny pymavlink autopilot on a loopback socket, for unit tests of the link and protocols.

It binds 127.0.0.1:(gcs_port + 40) and talks to the ground station at 127.0.0.1:gcs_port, as
PX4's multi-vehicle SITL does. Besides heartbeats, TIMESYNC and the command protocol it can:
stream LOCAL_POSITION_NED (``position_hz``), sign with a key and accept only signed frames
(``key``; SETUP_SIGNING provisions one, refused while armed, and an all-zero one
signed with the current key clears it, as PX4 v1.18+ and ArduPilot do), answer
the parameter protocol in either value encoding (``params``, ``encoding``), answer
REQUEST_MESSAGE(AUTOPILOT_VERSION) with its ``capabilities``, and store a fence with the
mission protocol (``fence``), each with knobs that make it misbehave for the failure tests.
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

MAVLINK_EPOCH_UNIX = 1420070400


def signing_now() -> int:
    return int((time.time() - MAVLINK_EPOCH_UNIX) * 100_000)


@dataclass
class Reply:
    """How the fake answers a command: results in turn (None: no ack), optional STATUSTEXT."""

    results: list[int | None]
    text: str | None = None


@dataclass
class Param:
    """A parameter of the fake: its MAV_PARAM_TYPE, value, and accepted range."""

    ptype: int
    value: float
    lo: float = -1e9
    hi: float = 1e9


@dataclass
class FakeVehicle:
    gcs_port: int
    sysid: int = 1
    heartbeat_hz: float = 10.0
    position_hz: float = 0.0
    custom_mode: int = 0
    base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4
    skip_every: int = 0  # skip one sequence number every n messages (simulated loss)
    replies: dict[int, Reply] = field(default_factory=dict)
    commands: list[tuple[float, Any]] = field(default_factory=list)
    received: list[Any] = field(default_factory=list)
    on_message: Callable[[Any], None] | None = None
    key: bytes | None = None  # sign outgoing, accept only signed incoming
    accept_setup_signing: bool = True
    params: dict[str, Param] = field(default_factory=dict)
    encoding: str = "bytewise"  # or "c_cast"
    capabilities: int | None = None
    param_drop: int = 0  # ignore this many parameter requests first
    fence: list[Any] = field(default_factory=list)
    fence_ack: int = mavlink.MAV_MISSION_ACCEPTED
    fence_drop_requests: int = 0  # items whose request is not sent the first time
    fence_corrupt: bool = False  # store the fence with its first vertex moved
    #: late MISSION_ACKs (results) sent before the MISSION_COUNT of a download: PX4's answers
    #: to repeats of the upload's items arriving after its ack, on a slow link
    fence_late_acks: tuple[int, ...] = ()
    #: before the final ack, a late repeat of the request for the item before the last (it
    #: crossed our answer on a slow link: PX4 re-requests every 250 ms)
    fence_late_request: bool = False
    position: tuple[float, float, float] = (0.0, 0.0, -1.0)
    dialect: Any = None
    bind_port: int | None = None
    #: signing clock restarted this many seconds in the past (PX4 after a reboot keeps the
    #: timestamp of its last provisioning) and moved up only by signed frames it receives
    stale_clock_s: float = 0.0

    def __post_init__(self) -> None:
        d = self.dialect or mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.bind_port or self.gcs_port + 40))
        self.sock.settimeout(0.002)
        self.mav = d.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.parser = d.MAVLink(None)
        self.parser.robust_parsing = True
        self._stop = threading.Event()
        self._n = 0
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.rejected = 0  # frames refused by signing
        self.setup_signing_seen: list[Any] = []
        self._fence_upload: list[Any] | None = None
        self._fence_count = 0
        self._dropped_fence: set[int] = set()
        self.armed = bool(self.base_mode & 128)
        if self.key is not None:
            self._set_key(self.key, signing_now() - int(self.stale_clock_s * 100_000))

    def _set_key(self, key: bytes, ts: int) -> None:
        self.key = key
        for m in (self.mav, self.parser):
            m.signing.secret_key = key
            m.signing.timestamp = ts
            m.signing.link_id = 0
        self.mav.signing.sign_outgoing = True
        self.parser.signing.sign_outgoing = False

    def _clear_key(self) -> None:
        with self._lock:
            self.key = None
            for m in (self.mav, self.parser):
                m.signing.secret_key = None
                m.signing.sign_outgoing = False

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
            if self.key is not None:
                ts = self.parser.signing.timestamp if self.stale_clock_s else signing_now()
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, ts)
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, ("127.0.0.1", self.gcs_port))
        except OSError:
            pass

    def _run(self) -> None:
        next_hb = next_pos = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0 / self.heartbeat_hz
                base = self.base_mode | (128 if self.armed else 0)
                self.send(self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base,
                    self.custom_mode, mavlink.MAV_STATE_STANDBY))
            if self.position_hz and now >= next_pos:
                next_pos = now + 1.0 / self.position_hz
                x, y, z = self.position
                self.send(self.mav.local_position_ned_encode(
                    int(now * 1000) & 0xFFFFFFFF, x, y, z, 0.0, 0.0, 0.0))
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    self.rejected += 1
                    continue
                self._handle(msg)

    # ---- handlers ----------------------------------------------------------------------------
    def _handle(self, msg: Any) -> None:
        self.received.append(msg)
        if self.on_message is not None:
            self.on_message(msg)
        kind = msg.get_type()
        if kind == "TIMESYNC" and msg.tc1 == 0:
            self.send(self.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        elif kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            self._command(msg)
        elif kind == "SETUP_SIGNING" and msg.target_system in (0, self.sysid):
            self.setup_signing_seen.append(msg)
            if not self.accept_setup_signing:
                return
            if self.armed:
                self.send(self.mav.statustext_encode(
                    mavlink.MAV_SEVERITY_WARNING, b"ERROR: Won't setup signing when armed"))
                return
            key, ts = bytes(msg.secret_key), int(msg.initial_timestamp)
            if not any(key) and ts == 0:  # all zero: signing off (GCS_Signing.cpp)
                self._clear_key()
            else:
                self._set_key(key, ts)
        elif kind == "PARAM_REQUEST_READ" and msg.target_system == self.sysid:
            if self.param_drop > 0:
                self.param_drop -= 1
                return
            name = msg.param_id
            if name in self.params:
                self._send_param(name)
        elif kind == "PARAM_SET" and msg.target_system == self.sysid:
            if self.param_drop > 0:
                self.param_drop -= 1
                return
            name = msg.param_id
            p = self.params.get(name)
            if p is None:
                return
            value = self._decode(msg.param_value, p.ptype)
            if p.lo <= value <= p.hi:
                p.value = value
            self._send_param(name)
        elif kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST",
                      "MISSION_REQUEST_INT", "MISSION_ACK") \
                and getattr(msg, "mission_type", 0) == mavlink.MAV_MISSION_TYPE_FENCE:
            self._mission(msg)

    def _command(self, msg: Any) -> None:
        self.commands.append((time.monotonic(), msg))
        if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE and \
                int(msg.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION and \
                msg.command not in self.replies:
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            if self.capabilities is not None:
                self.send(self.mav.autopilot_version_encode(
                    self.capabilities, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0))
            return
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and \
                msg.command not in self.replies:
            self.armed = msg.param1 == 1
        reply = self.replies.get(msg.command, Reply([mavlink.MAV_RESULT_ACCEPTED]))
        result = reply.results.pop(0) if len(reply.results) > 1 else reply.results[0]
        if reply.text:
            self.send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_ERROR,
                                                 reply.text.encode()))
        if result is None:
            return
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            self._ack(msg, result)
            result = mavlink.MAV_RESULT_ACCEPTED
        self._ack(msg, result)

    def _ack(self, msg: Any, result: int) -> None:
        self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()))

    # parameters
    def _encode(self, value: float, ptype: int) -> float:
        if ptype == mavlink.MAV_PARAM_TYPE_REAL32:
            return float(value)
        if self.encoding == "bytewise":
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(int(value))

    def _decode(self, wire: float, ptype: int) -> float:
        if ptype == mavlink.MAV_PARAM_TYPE_REAL32:
            return float(wire)
        if self.encoding == "bytewise":
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(int(wire))

    def _send_param(self, name: str) -> None:
        p = self.params[name]
        names = sorted(self.params)
        self.send(self.mav.param_value_encode(name.encode(), self._encode(p.value, p.ptype),
                                              p.ptype, len(names), names.index(name)))

    # fence (mission protocol, MAV_MISSION_TYPE_FENCE)
    def _mission(self, msg: Any) -> None:
        fence_type = mavlink.MAV_MISSION_TYPE_FENCE
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            self._fence_upload = [None] * msg.count
            self._dropped_fence = set()
            self._request_item(0, src)
        elif kind == "MISSION_ITEM_INT" and self._fence_upload is not None:
            seq = msg.seq
            if not 0 <= seq < len(self._fence_upload):
                return
            self._fence_upload[seq] = msg
            if seq + 1 < len(self._fence_upload):
                self._request_item(seq + 1, src)
            elif self.fence_late_request and seq >= 1 and self._fence_upload[seq - 1] is not None:
                self.fence_late_request = False
                self._request_item(seq - 1, src)  # answered with item seq-1 again, then:
                if self.fence_ack == mavlink.MAV_MISSION_ACCEPTED:
                    self.fence = list(self._fence_upload)
                self._fence_upload = None
                self.send(self.mav.mission_ack_encode(src[0], src[1], self.fence_ack,
                                                      fence_type))
            else:
                if self.fence_ack == mavlink.MAV_MISSION_ACCEPTED:
                    self.fence = list(self._fence_upload)
                self._fence_upload = None
                self.send(self.mav.mission_ack_encode(src[0], src[1], self.fence_ack,
                                                      fence_type))
        elif kind == "MISSION_REQUEST_LIST":
            for result in self.fence_late_acks:
                self.send(self.mav.mission_ack_encode(src[0], src[1], result, fence_type))
            self.fence_late_acks = ()
            self.send(self.mav.mission_count_encode(src[0], src[1], len(self.fence),
                                                    fence_type))
        elif kind == "MISSION_REQUEST_INT":
            if 0 <= msg.seq < len(self.fence):
                it = self.fence[msg.seq]
                x = it.x + (1000 if self.fence_corrupt and msg.seq == 0 else 0)
                self.send(self.mav.mission_item_int_encode(
                    src[0], src[1], msg.seq, it.frame, it.command, 0, 0, it.param1, 0, 0, 0,
                    x, it.y, 0.0, fence_type))

    def _request_item(self, seq: int, src: tuple[int, int]) -> None:
        if self.fence_drop_requests > 0 and seq not in self._dropped_fence:
            self.fence_drop_requests -= 1
            self._dropped_fence.add(seq)
            return  # the ground station must re-send the item (or the count)
        self.send(self.mav.mission_request_int_encode(src[0], src[1], seq,
                                                      mavlink.MAV_MISSION_TYPE_FENCE))


def ardupilot_dialect() -> Any:
    return ardupilotmega
