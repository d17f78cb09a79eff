"""What a link reports: its events (:class:`LinkEvent`), the vehicle's signing as seen
(:class:`SigningObservation`) and its quality (:class:`LinkHealth`).

Health: the age of the last message of any kind from the vehicle (:attr:`LinkHealth.message_age`)
against a loss timeout that adapts to the heartbeat interval the vehicle really grants (PX4
keeps HEARTBEAT at 1 Hz whatever is asked: ``loss_timeout = max(min_loss_timeout,
heartbeat_misses × measured interval)``); packet loss from the MAVLink sequence numbers per
(system, component) (loss = missing / (received + missing)); the round-trip latency from
``TIMESYNC`` (the vehicle echoes our ``ts1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from vehicles.signing import MAV_AUTOPILOT_PX4, px4_unsigned_hint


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
    #: unsigned HEARTBEATs of the vehicle itself (an autopilot, not a GCS), dropped by a
    #: keyed link: the vehicle does not sign; ``unsigned_autopilot`` its MAV_AUTOPILOT
    unsigned_heartbeats: int = 0
    unsigned_autopilot: int | None = None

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
            text = (f"{name}: answers unsigned ({self.unsigned_dropped} unsigned messages"
                    f"{where} dropped)")
            if self.unsigned_autopilot == MAV_AUTOPILOT_PX4:
                return f"{text}; it is a PX4: {px4_unsigned_hint()}"
            return f"{text}; give it the key with `executor keys provision`"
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
