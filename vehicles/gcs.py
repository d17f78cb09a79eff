"""Forward every vehicle's MAVLink stream to ground control stations (QGroundControl, MAVProxy).

``GcsForwarder(["udpout://127.0.0.1:14550"]).attach("uav1", link)`` sends each datagram the
link accepted from its vehicle — the frames exactly as they arrived: the vehicle's own system
id, sequence numbers and signatures intact — to every GCS URL, from the hub's receiver thread,
with one non-blocking ``sendto`` per datagram and GCS (a full socket buffer drops the datagram,
counted; it never delays the link). Frames the link refused (spoofed, unsigned) are not
forwarded. Each vehicle keeps its system id, so vehicles must have distinct ids for the GCS to
tell them apart (a clash is reported when they are attached).

What the GCS sends back:

* **read-only** (default): everything but its heartbeat is dropped and counted per message
  type. An operator command (arm, mode, takeoff/land/RTL, mission upload, parameter set,
  setpoints: :data:`OPERATOR_MESSAGES`, any ``COMMAND_LONG``/``COMMAND_INT`` but the routine
  reads of :data:`READ_COMMANDS`) is reported every time as ``refused``, rate-limited per
  (message, command, vehicle): the first at once, the repeats of the next ``refusal_interval``
  seconds in one event with their ``count`` (at the latest when the forward closes). Routine
  reads a GCS sends by itself (``GET_HOME_POSITION``, parameter and mission list requests,
  stream rates) are counted and reported as one ``dropped`` summary per ``summary_interval``.
* every ``COMMAND_LONG``/``COMMAND_INT`` that is not passed on is answered with a
  ``COMMAND_ACK`` (``MAV_RESULT_DENIED``) from the addressed vehicle's system and component id
  to the GCS's (signed with the vehicle's key when its link signs), so the GCS shows "denied"
  instead of timing out; a mission upload or clear (``MISSION_COUNT``, ``MISSION_CLEAR_ALL``,
  ``MISSION_WRITE_PARTIAL_LIST``) with ``MISSION_ACK`` (``MAV_MISSION_DENIED``).
* **control** (``control=True``): a message addressed to a vehicle's system id is passed to
  that vehicle's link unchanged (``routed``), and reported; commands that take the vehicle
  away from the executor — mode changes (``SET_MODE``, ``MAV_CMD_DO_SET_MODE``), land, RTL,
  takeoff, arm/disarm, reposition, mission start, manual control, setpoints — carry
  ``takeover=True`` so the flight treats them as a pilot takeover, as it does for the RC.
  Never routed: ``SETUP_SIGNING`` (the spec forbids forwarding it) and telemetry-rate requests
  (``MAV_CMD_SET_MESSAGE_INTERVAL``, ``REQUEST_DATA_STREAM``) that would starve the
  executor's own telemetry; both ``refused``. When a vehicle's link signs, the GCS's frames
  must carry a signature that verifies with that vehicle's key (QGroundControl and MAVProxy can
  sign): unsigned or wrongly signed ones are ``refused`` — forwarding never becomes a way
  around signing. Routed traffic is summarised: one ``routed`` event per (vehicle, message,
  command) at once, then at most one per ``routed_interval`` with the count since (a parameter
  fetch is a few events, not one per ``PARAM_REQUEST_READ``); a takeover is never delayed.

A GCS whose heartbeat carries the executor's own system id (255, also MAVProxy's and
QGroundControl's default) is warned about once (``ambiguous``): the vehicles' answers to the
executor would look like answers to the GCS.

URLs: ``udpout://HOST:PORT`` (send to a GCS listening there, as QGroundControl does on 14550;
its replies must come from that address) or ``udpin://HOST:PORT`` (the GCS connects to us; the
link is pinned to the first address that sends a GCS heartbeat).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from vehicles import wire
from vehicles.link import (
    GCS_SYSID,
    LinkError,
    LinkHub,
    MavLink,
    SystemClock,
    dialect_module,
    format_address,
    mavlink,
    parse_url,
)
from vehicles.link.transports import _UdpTransport
from vehicles.signing import (
    MSG_ID_SETUP_SIGNING,
    SIGNATURE_OK,
    SignatureVerifier,
    signing_timestamp,
)

log = logging.getLogger(__name__)

_C = mavlink
#: COMMAND_LONG / COMMAND_INT commands that take the vehicle out of the executor's hands
TAKEOVER_COMMANDS = frozenset({
    _C.MAV_CMD_DO_SET_MODE, _C.MAV_CMD_NAV_LAND, _C.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    _C.MAV_CMD_NAV_TAKEOFF, _C.MAV_CMD_COMPONENT_ARM_DISARM, _C.MAV_CMD_DO_REPOSITION,
    _C.MAV_CMD_MISSION_START, _C.MAV_CMD_DO_PAUSE_CONTINUE, _C.MAV_CMD_NAV_LOITER_UNLIM,
    _C.MAV_CMD_DO_FLIGHTTERMINATION, _C.MAV_CMD_NAV_GUIDED_ENABLE, _C.MAV_CMD_DO_CHANGE_SPEED,
    _C.MAV_CMD_DO_SET_HOME, _C.MAV_CMD_NAV_VTOL_LAND,
})
#: messages that steer the vehicle directly
TAKEOVER_MESSAGES = frozenset({
    "SET_MODE", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MISSION_SET_CURRENT",
})
#: commands never routed (they would change the executor's telemetry)
REFUSED_COMMANDS = frozenset({_C.MAV_CMD_SET_MESSAGE_INTERVAL})
REFUSED_MESSAGES = frozenset({"SETUP_SIGNING", "REQUEST_DATA_STREAM"})
#: COMMAND_LONG / COMMAND_INT a GCS sends by itself to read the vehicle (not operator commands)
READ_COMMANDS = frozenset(
    getattr(_C, name) for name in dir(_C)
    if name.startswith(("MAV_CMD_REQUEST_", "MAV_CMD_GET_")) and isinstance(getattr(_C, name), int)
) | {_C.MAV_CMD_SET_MESSAGE_INTERVAL}
#: messages an operator sends to change the vehicle (the rest are routine reads)
OPERATOR_MESSAGES = TAKEOVER_MESSAGES | {
    "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
    "MISSION_WRITE_PARTIAL_LIST", "PARAM_SET", "PARAM_EXT_SET", "SET_HOME_POSITION",
    "SET_GPS_GLOBAL_ORIGIN", "FENCE_POINT", "RALLY_POINT", "SETUP_SIGNING",
}
COMMANDS = ("COMMAND_LONG", "COMMAND_INT")
#: the first message of a mission upload or clear (answered with MISSION_ACK when refused)
MISSION_WRITES = frozenset({"MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST"})
#: signing link id of the COMMAND_ACKs sent to a GCS in a vehicle's name (a stream of its own)
ACK_LINK_ID = 251
#: streaming messages (their routed reports are rate-limited like every routed message)
STREAMING = frozenset({"MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "SET_POSITION_TARGET_LOCAL_NED",
                       "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET"})


@dataclass(frozen=True)
class GcsEvent:
    """Something a GCS did. ``kind``: ``connected`` (its first heartbeat), ``dropped``
    (read-only: a summary of the routine reads dropped), ``routed`` (control: passed to
    ``vehicle_id``), ``refused`` (an operator command not passed, ``text`` says why),
    ``ambiguous`` (two vehicles share a system id, or the GCS uses the executor's).
    ``takeover``: a routed mode change or flight command — the pilot took over. ``count``: how
    many messages the event stands for (a rate-limited repeat or a summary)."""

    kind: str
    gcs: str
    text: str
    time: float
    vehicle_id: str | None = None
    message: str = ""
    command: int | None = None
    takeover: bool = False
    mode: tuple[float, ...] | None = None  # (base_mode, custom_mode[, sub]) of a mode change
    count: int = 1


class _RateLimit:
    """At most one event per key and ``interval``: the first at once (:meth:`hit` True), the
    repeats counted and handed out by :meth:`due` when the interval is over (then the next
    interval starts, so a steady stream gives one summary per interval)."""

    def __init__(self, interval: float) -> None:
        self.interval = interval
        self._open: dict[Any, list[Any]] = {}  # key -> [until, repeats, payload]

    def hit(self, key: Any, now: float, payload: Any) -> bool:
        entry = self._open.get(key)
        if entry is None or now >= entry[0] and not entry[1]:
            self._open[key] = [now + self.interval, 0, payload]
            return True
        entry[1] += 1
        entry[2] = payload
        return False

    def due(self, now: float) -> list[tuple[Any, int, Any]]:
        out = []
        for key, entry in list(self._open.items()):
            if now < entry[0]:
                continue
            if entry[1]:
                out.append((key, entry[1], entry[2]))
                self._open[key] = [now + self.interval, 0, entry[2]]
            else:
                del self._open[key]
        return out


@dataclass
class GcsStats:
    """Counters of one GCS endpoint."""

    url: str
    peer: str | None = None
    forwarded: int = 0  # datagrams sent to the GCS
    forwarded_bytes: int = 0
    send_failed: int = 0
    heartbeats: int = 0
    last_heartbeat: float | None = None  # link clock
    routed: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)
    foreign: int = 0  # datagrams from another address than the GCS's
    denied: int = 0  # COMMAND_ACK(DENIED) sent to the GCS for commands not passed on


def _command_name(command: int) -> str:
    entry = _C.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


class _GcsEndpoint:
    """One GCS URL: a UDP socket, pinned to the GCS's address, served by the hub."""

    def __init__(self, forwarder: GcsForwarder, url: str) -> None:
        a = parse_url(url)
        if a.scheme not in ("udpout", "udpin"):
            raise LinkError(f"{url!r}: GCS forwarding takes udpout://HOST:PORT or "
                            f"udpin://HOST:PORT, not {a.scheme}://")
        self.forwarder = forwarder
        self.url = url
        self.name = f"gcs {url}"
        self.transport = _UdpTransport(a, url)
        self.stats = GcsStats(url, format_address(self.transport.peer) or None)
        self._reported: set[Any] = set()
        self._verifiers: dict[str, SignatureVerifier] = {}
        self._refusals = _RateLimit(forwarder.refusal_interval)
        self._routed = _RateLimit(forwarder.routed_interval)
        self._routine: dict[str, int] = {}  # routine reads dropped since the last summary
        self._routine_until: float | None = None
        self._ackers: dict[tuple[int, int], Any] = {}  # (sysid, compid) -> encoder

    # hub endpoint
    def fds(self) -> tuple[int, ...]:
        return self.transport.fds()

    def on_readable(self, fd: int) -> None:
        self.transport.read(fd, self)  # type: ignore[arg-type]

    def timers(self, now: float) -> float:
        self._flush(self.forwarder.clock.now())
        return now + 0.2

    def close(self) -> None:
        self.transport.close()

    # what _UdpTransport.read calls
    def _from_elsewhere(self, addr: Any) -> bool:
        self.stats.foreign += 1
        return False

    def _report(self, *args: Any, **kwargs: Any) -> None:  # pragma: no cover - TCP only
        pass

    def forward(self, data: bytes) -> None:
        if self.transport.peer is None:
            return
        if self.transport.write(data):
            self.stats.forwarded += 1
            self.stats.forwarded_bytes += len(data)
        else:
            self.stats.send_failed += 1

    def _on_bytes(self, data: bytes, addr: Any) -> None:
        fw = self.forwarder
        for frame in wire.split_datagram(data):
            h = wire.header(frame)
            try:
                msg = fw._decoder.decode(bytearray(frame))
            except Exception:  # noqa: BLE001 - junk from the GCS port
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if msg.type != mavlink.MAV_TYPE_GCS:
                    continue
                if not self.transport.pinned:
                    self.transport.pin(addr)
                    self.stats.peer = format_address(addr)
                self.stats.heartbeats += 1
                self.stats.last_heartbeat = fw.clock.now()
                if "connected" not in self._reported:
                    self._reported.add("connected")
                    fw._emit(GcsEvent("connected", self.url, f"GCS at {format_address(addr)} "
                                      f"(system {h.sysid}) connected to {self.url}",
                                      fw.clock.now()))
                    self._check_clash(h.sysid, addr)
                continue
            if not self.transport.pinned:
                self.stats.foreign += 1  # nothing before the GCS's heartbeat pinned it
                continue
            if not fw.control:
                self.stats.dropped[kind] = self.stats.dropped.get(kind, 0) + 1
                self._drop(h, msg, kind)
                continue
            self._route(frame, h, msg, kind)

    def _check_clash(self, sysid: int, addr: Any) -> None:
        own = self.forwarder.own_system()
        if sysid != own:
            return
        self.forwarder._emit(GcsEvent(
            "ambiguous", self.url, f"GCS at {format_address(addr)} uses system id {sysid}, the "
            f"executor's own: the vehicles' answers to the executor look like answers to the "
            f"GCS; give the GCS another id (MAVProxy --source-system 254; QGroundControl: "
            f"Application Settings > MAVLink > MAVLink System ID)", self.forwarder.clock.now()))

    def _target(self, msg: Any) -> tuple[str, MavLink | None]:
        """The vehicle a GCS message is addressed to: (its id or "system N", its link)."""
        fw = self.forwarder
        target = getattr(msg, "target_system", None)
        if target is None:
            return "no vehicle", None
        matches = fw._vehicles_with_sysid(int(target)) if target else list(fw._links.items())
        if len(matches) == 1:
            return matches[0][0], matches[0][1]
        return (f"system {target}" if target else "every vehicle"), None

    def _deny(self, h: wire.FrameHeader, msg: Any, link: MavLink | None) -> None:
        """Answer a command that is not passed on with COMMAND_ACK(DENIED) (a mission upload
        with MISSION_ACK(DENIED)), sent as the addressed vehicle to the GCS's system and
        component."""
        if link is None or link.target_system is None:
            return
        compid = int(getattr(msg, "target_component", 0) or link.target_component)
        key = (int(link.target_system), compid)
        mav = self._ackers.get(key)
        if mav is None:
            mav = self._ackers[key] = self.forwarder._encoder(*key)
            config = link.signing
            if config is not None:
                mav.signing.secret_key = config.secret_key
                mav.signing.link_id = ACK_LINK_ID
                mav.signing.sign_outgoing = True
        if mav.signing.sign_outgoing:
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp())
        if msg.get_type() in COMMANDS:
            ack = mav.command_ack_encode(int(msg.command), _C.MAV_RESULT_DENIED, 0, 0,
                                         h.sysid, h.compid)
        else:  # a mission upload or clear: the mission protocol's refusal
            ack = mav.mission_ack_encode(h.sysid, h.compid, _C.MAV_MISSION_DENIED,
                                         int(getattr(msg, "mission_type", 0)))
        if self.transport.write(ack.pack(mav)):
            self.stats.denied += 1

    def _drop(self, h: wire.FrameHeader, msg: Any, kind: str) -> None:
        """Read-only: deny a command, report an operator command (rate-limited), count a
        routine read for the summary."""
        fw = self.forwarder
        command = getattr(msg, "command", None) if kind in COMMANDS else None
        vname, link = self._target(msg)
        if command is not None or kind in MISSION_WRITES:
            self._deny(h, msg, link)
        operator = kind in OPERATOR_MESSAGES if command is None else command not in READ_COMMANDS
        now = fw.clock.now()
        what = kind if command is None else f"{kind} {_command_name(command)}"
        if not operator:
            self._routine[what] = self._routine.get(what, 0) + 1
            if self._routine_until is None:
                self._routine_until = now + fw.summary_interval
            return
        key = ("dropped", kind, command, vname)
        vid = vname if link is not None else None
        if self._refusals.hit(key, now, (what, vid)):
            fw._emit(GcsEvent("refused", self.url, f"GCS {self.url}: {what} dropped, not "
                              f"passed to {vname} (the forward is read-only; fly with "
                              f"--gcs-control to pass commands)", now, vehicle_id=vid,
                              message=kind, command=command))

    def _refuse(self, kind: str, why: str, vehicle_id: str | None, msg: Any,
                h: wire.FrameHeader | None = None) -> None:
        fw = self.forwarder
        self.stats.refused[kind] = self.stats.refused.get(kind, 0) + 1
        command = getattr(msg, "command", None) if kind in COMMANDS else None
        if (command is not None or kind in MISSION_WRITES) and h is not None:
            self._deny(h, msg, self._target(msg)[1])
        key = ("refused", kind, command, vehicle_id, why)
        if self._refusals.hit(key, fw.clock.now(), (kind, vehicle_id)):
            fw._emit(GcsEvent("refused", self.url, f"GCS {self.url}: {kind} not passed: {why}",
                              fw.clock.now(), vehicle_id=vehicle_id, message=kind,
                              command=command))

    def _flush(self, now: float, final: bool = False) -> None:
        """Hand out the counts of the rate-limited repeats and the routine summary whose
        interval is over (``final``: all of them, at close)."""
        fw = self.forwarder
        horizon = math.inf if final else now
        for key, n, (what, vid) in self._refusals.due(horizon):
            verb = "dropped (read-only)" if key[0] == "dropped" else f"not passed: {key[4]}"
            to = f" for {key[3]}" if key[0] == "dropped" else ""
            fw._emit(GcsEvent("refused", self.url, f"GCS {self.url}: {what}{to} {verb}, "
                              f"{n} more time{'s' if n > 1 else ''} in the last "
                              f"{self._refusals.interval:g} s", now, vehicle_id=vid,
                              message=key[1], command=key[2], count=n))
        for key, n, (what, vid) in self._routed.due(horizon):
            fw._emit(GcsEvent("routed", self.url, f"GCS {self.url}: {what} passed to {vid} "
                              f"{n} more time{'s' if n > 1 else ''} in the last "
                              f"{self._routed.interval:g} s", now, vehicle_id=vid,
                              message=key[1], command=key[2], count=n))
        if self._routine_until is not None and horizon >= self._routine_until:
            counts, self._routine, self._routine_until = self._routine, {}, None
            total = sum(counts.values())
            detail = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            fw._emit(GcsEvent("dropped", self.url, f"GCS {self.url}: {total} routine "
                              f"request{'s' if total > 1 else ''} dropped (read-only: "
                              f"{detail})", now, count=total))

    def _route(self, frame: bytes, h: wire.FrameHeader, msg: Any, kind: str) -> None:
        fw = self.forwarder
        command = getattr(msg, "command", None) if kind in ("COMMAND_LONG", "COMMAND_INT") \
            else None
        if kind in REFUSED_MESSAGES or h.msgid == MSG_ID_SETUP_SIGNING or \
                command in REFUSED_COMMANDS:
            what = kind if command is None else _command_name(command)
            self._refuse(kind, f"{what} is never forwarded", None, msg, h)
            return
        target = getattr(msg, "target_system", None)
        if not target:
            self._refuse(kind, "not addressed to one vehicle", None, msg, h)
            return
        matches = fw._vehicles_with_sysid(int(target))
        if not matches:
            self._refuse(kind, f"no vehicle has system id {target}", None, msg, h)
            return
        if len(matches) > 1:
            self._refuse(kind, f"system id {target} is shared by "
                         f"{', '.join(v for v, _ in matches)}", None, msg, h)
            return
        vehicle_id, link = matches[0]
        config = link.signing
        if config is not None:
            if not h.signed:
                self._refuse(kind, f"{vehicle_id} is signed and the GCS's message is not "
                             f"(give the GCS the vehicle's key)", vehicle_id, msg, h)
                return
            verifier = self._verifiers.get(vehicle_id)
            if verifier is None:
                verifier = self._verifiers[vehicle_id] = SignatureVerifier(config.secret_key)
            if verifier.check(frame, h.sysid, h.compid) != SIGNATURE_OK:
                self._refuse(kind, f"its signature does not verify with {vehicle_id}'s key",
                             vehicle_id, msg, h)
                return
        if not link.send_bytes(frame):
            self._refuse(kind, f"{vehicle_id}'s link could not send it", vehicle_id, msg, h)
            return
        self.stats.routed += 1
        takeover = kind in TAKEOVER_MESSAGES or command in TAKEOVER_COMMANDS
        now = fw.clock.now()
        what = kind if command is None else f"{kind} {_command_name(command)}"
        mode: tuple[float, ...] | None = None
        if kind == "SET_MODE":
            mode = (float(msg.base_mode), float(msg.custom_mode))
        elif command == _C.MAV_CMD_DO_SET_MODE:
            mode = (msg.param1, msg.param2, msg.param3)
        if not self._routed.hit((vehicle_id, kind, command, mode), now, (what, vehicle_id)):
            return  # counted: summarised when the interval is over
        fw._emit(GcsEvent("routed", self.url, f"GCS {self.url}: {what} passed to {vehicle_id}"
                          + (" (pilot takeover)" if takeover else ""), now,
                          vehicle_id=vehicle_id, message=kind, command=command,
                          takeover=takeover, mode=mode))


class GcsForwarder:
    """Forwards every attached vehicle's stream to each GCS URL (see the module docstring).

    ``on_event(event)`` receives :class:`GcsEvent` (in the hub's receiver thread: quick, must
    not raise). ``hub``: the flight's :class:`LinkHub` (a private one when None). Opening
    raises :class:`LinkError` (bad URL, port in use) before anything is forwarded. Intervals
    are in ``clock`` seconds: ``refusal_interval`` per refused (message, command, vehicle),
    ``routed_interval`` per routed one, ``summary_interval`` for the routine reads dropped.
    ``own_sysid``: the executor's system id (default: its links', 255 without any).
    """

    def __init__(self, urls: Sequence[str], *, control: bool = False,
                 hub: LinkHub | None = None, clock: Any = None,
                 on_event: Callable[[GcsEvent], None] | None = None,
                 dialect: str = "ardupilotmega", refusal_interval: float = 5.0,
                 routed_interval: float = 1.0, summary_interval: float = 30.0,
                 own_sysid: int | None = None) -> None:
        if not urls:
            raise LinkError("GCS forwarding needs at least one URL")
        self.urls = list(urls)
        self.control = control
        self.clock = clock or (hub.clock if hub is not None else SystemClock())
        self.hub = hub
        self._own_hub = False
        self.on_event = on_event
        self._module = dialect_module(dialect)
        self._decoder = self._module.MAVLink(None)
        self.refusal_interval = refusal_interval
        self.routed_interval = routed_interval
        self.summary_interval = summary_interval
        self._own_sysid = own_sysid
        self._endpoints: list[_GcsEndpoint] = []
        self._links: dict[str, MavLink] = {}
        self._raw: dict[str, Callable[[bytes], None]] = {}
        self._lock = threading.Lock()
        self.events: list[GcsEvent] = []

    def open(self) -> GcsForwarder:
        endpoints: list[_GcsEndpoint] = []
        try:
            for url in self.urls:
                endpoints.append(_GcsEndpoint(self, url))
        except LinkError:
            for e in endpoints:
                e.close()
            raise
        self._endpoints = endpoints
        if self.hub is None:
            self.hub = LinkHub(self.clock, name="gcs-forwarder")
            self._own_hub = True
        for e in endpoints:
            self.hub.add(e)
        return self

    def close(self) -> None:
        for vid in list(self._links):
            self.detach(vid)
        if self.hub is not None:
            for e in self._endpoints:
                self.hub.remove(e)
            if self._own_hub:
                self.hub.close()
        for e in self._endpoints:  # no longer served: the counts still pending are reported
            e._flush(self.clock.now(), final=True)
            e.close()
        self._endpoints = []

    def __enter__(self) -> GcsForwarder:
        return self.open() if not self._endpoints else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def attach(self, vehicle_id: str, link: MavLink) -> None:
        """Forward ``link``'s vehicle stream from now on."""
        def forward(data: bytes) -> None:
            for e in self._endpoints:
                e.forward(data)

        with self._lock:
            if vehicle_id in self._links:
                return
            self._links[vehicle_id] = link
            self._raw[vehicle_id] = forward
        link.add_raw_listener(forward)
        self._check_ids()

    def detach(self, vehicle_id: str) -> None:
        with self._lock:
            link = self._links.pop(vehicle_id, None)
            forward = self._raw.pop(vehicle_id, None)
        if link is not None and forward is not None:
            link.remove_raw_listener(forward)

    def _check_ids(self) -> None:
        by_id: dict[int, list[str]] = {}
        for vid, link in self._links.items():
            if link.target_system is not None:
                by_id.setdefault(link.target_system, []).append(vid)
        for sysid, vids in by_id.items():
            if len(vids) > 1:
                self._emit(GcsEvent("ambiguous", ", ".join(self.urls),
                                    f"{', '.join(vids)} share system id {sysid}: a GCS cannot "
                                    f"tell them apart", self.clock.now()))

    def own_system(self) -> int:
        """The executor's system id: given, or its links' (255, ``GCS_SYSID``, without any)."""
        if self._own_sysid is not None:
            return self._own_sysid
        for link in list(self._links.values()):
            if link.mav is not None:
                return int(link.mav.srcSystem)
        return GCS_SYSID

    def _encoder(self, sysid: int, compid: int) -> Any:
        return self._module.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def _vehicles_with_sysid(self, sysid: int) -> list[tuple[str, MavLink]]:
        return [(vid, link) for vid, link in list(self._links.items())
                if link.target_system == sysid]

    def _emit(self, event: GcsEvent) -> None:
        self.events.append(event)
        if len(self.events) > 1000:
            del self.events[:500]
        log.info("%s", event.text)
        if self.on_event is not None:
            try:
                self.on_event(event)
            except Exception:  # noqa: BLE001 - never kill the receiver thread
                log.exception("GCS event listener failed")

    def stats(self) -> list[GcsStats]:
        """Counters per GCS URL (a snapshot)."""
        out = []
        for e in self._endpoints:
            s = e.stats
            out.append(GcsStats(s.url, s.peer, s.forwarded, s.forwarded_bytes, s.send_failed,
                                s.heartbeats, s.last_heartbeat, s.routed, dict(s.dropped),
                                dict(s.refused), s.foreign, s.denied))
        return out

    def wait_connected(self, timeout: float) -> bool:
        """Wait until every GCS sent a heartbeat (wall seconds)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(e.stats.heartbeats for e in self._endpoints):
                return True
            time.sleep(0.02)
        return False
