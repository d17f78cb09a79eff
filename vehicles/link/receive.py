"""The frame filter of a link: what happens to each datagram (or stream read) before decoding.

Each frame is looked at *before* pymavlink decodes it (:mod:`vehicles.wire`), cheapest test
first:

1. **Pinned address** (UDP). A ``udpin`` link pins the vehicle to the source address of its
   first heartbeat (``udpout``: to the address it sends to). A datagram from any other address
   is dropped right after ``recvfrom_into`` — no copy, no parse — counted and reported once per
   address (``spoof_suspected``). With signing, a vehicle that fell silent for
   ``repin_after`` s may come back from a new address, but only with a verified heartbeat.
2. **System id**: frames of other systems (and our own id, i.e. another GCS) are ignored.
3. **Signing** (:class:`~vehicles.signing.SigningConfig`): unsigned frames are dropped
   (``unsigned``), and signed ones must verify and carry a new timestamp (``bad_signature``,
   ``replay``, ``stale``: pymavlink's own check, :class:`~vehicles.signing.SignatureVerifier`),
   each counted and reported once per (address, system, component).
4. Only then ``decode``; listeners get the message, raw listeners (GCS forwarding) the accepted
   frames, bytes unchanged.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from vehicles import wire
from vehicles.link.addresses import format_address
from vehicles.link.dialects import AUTOPILOT_COMPID, mavlink
from vehicles.link.health import LinkEvent
from vehicles.signing import SIGNATURE_OK

log = logging.getLogger(__name__)


class FrameReceiver:
    """The receiving half of :class:`vehicles.link.connection.MavLink` (its state lives
    there; this class only groups the methods the receiver thread runs)."""

    # the state these methods use, set by MavLink.__init__
    name: str
    clock: Any
    target_system: int | None
    target_component: int
    last_heartbeat: Any
    repin_after: float
    connected: bool
    pinned_address: str | None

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
        """One frame through the filter (module docstring, steps 2-4); True when accepted.

        One function, not one per step, because every frame of every vehicle passes here in
        the hub thread (~16-19 µs a message with decoding, ``bench/signing_bench.py``): the
        cheap tests come first and nothing is looked up twice."""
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
                    self._drop_unsigned(addr, h, frame)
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

    def _drop_unsigned(self, addr: Any, h: wire.FrameHeader, frame: bytes) -> None:
        where = format_address(addr)
        autopilot = self._unsigned_vehicle_heartbeat(h, frame)
        with self._stats_lock:
            self._unsigned_dropped += 1
            if where and len(self._unsigned_sources) < 8:
                self._unsigned_sources[where] = None
            if autopilot is not None:
                self._unsigned_hb += 1
                self._unsigned_autopilot = autopilot
        self._report("unsigned", addr, h.sysid, h.compid,
                     f"{self.name}: unsigned message(s) from system {h.sysid} component "
                     f"{h.compid}" + (f" at {where}" if where else "") + " dropped")

    def _unsigned_vehicle_heartbeat(self, h: wire.FrameHeader, frame: bytes) -> int | None:
        """The MAV_AUTOPILOT of an unsigned frame that is the vehicle's own HEARTBEAT (an
        autopilot's, of the wanted system), else None: a keyed link then knows at once that
        the vehicle does not sign, instead of waiting out the connect time-out."""
        if h.msgid != 0 or (self.target_system is not None and h.sysid != self.target_system):
            return None
        try:
            msg = self._rx.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - a bad frame is no heartbeat
            return None
        return int(msg.autopilot) if _is_vehicle(msg) else None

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



def _is_vehicle(msg: Any) -> bool:
    return (msg.type != mavlink.MAV_TYPE_GCS
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)
