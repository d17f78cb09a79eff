"""Giving a vehicle a signing key, and taking it away: ``SETUP_SIGNING`` as each autopilot takes it.

``SETUP_SIGNING`` (message 256: target, secret key, initial timestamp) has no acknowledgement,
so the only proof that it worked is the vehicle's own traffic: signed with the key after
:func:`provision`, unsigned after :func:`clear_signing`.

What the autopilots do (their sources):

* **ArduPilot** (GCS_Signing.cpp, every release since 3.x): stores the key in FRAM/flash,
  refuses it while armed ("ERROR: Won't setup signing when armed"), then signs every channel's
  output and accepts unsigned only RADIO_STATUS/RADIO (and anything on SERIAL0/USB). An
  all-zero key with a zero timestamp disables signing; once keyed, that message (like every
  other) must be signed with the current key.
* **PX4** from v1.18 (main since PR #25284, 2026; docs/en/mavlink/message_signing.md): accepts a
  key on any link while none is provisioned, keeps it on the SD card, signs everything; the
  all-zero key, signed with the current key, disables it. **PX4 up to v1.17** — and main before
  that PR, e.g. 752ecd3 — has no ``SETUP_SIGNING`` handler at all (nothing in
  src/modules/mavlink): it keeps sending unsigned and accepts anything. :func:`provision` says
  so ("this autopilot has no MAVLink signing support") when a PX4 heartbeat is still unsigned
  after the key was sent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from vehicles.link import MavLink, mavlink
from vehicles.signing import (
    NO_SIGNING_ADVICE,
    NO_SIGNING_SUPPORT,
    SECRET_LEN,
    SigningConfig,
    signing_timestamp,
)

ZERO_KEY = bytes(SECRET_LEN)


@dataclass(frozen=True)
class ProvisionResult:
    """The outcome of :func:`provision` / :func:`clear_signing`: ``ok`` only when the vehicle
    now signs with the key (provision) or no longer signs (clear). ``unsupported``: the
    autopilot has no signing at all; ``already``: nothing had to change."""

    ok: bool
    message: str
    sysid: int | None = None
    already: bool = False
    unsupported: bool = False


def autopilot_cannot_sign(heartbeat: Any) -> bool:
    """True when the vehicle's HEARTBEAT names an autopilot that may lack signing (PX4 before
    v1.18); the proof is that it stays unsigned after ``SETUP_SIGNING``."""
    return heartbeat is not None and int(heartbeat.autopilot) == mavlink.MAV_AUTOPILOT_PX4


def no_signing_message(target: int | None, heartbeat: Any) -> str:
    """The refusal for a vehicle that cannot sign: what it is and what to do instead."""
    who = f"system {target}" if target is not None else "the vehicle"
    return (f"{who} (PX4): {NO_SIGNING_SUPPORT} (it still sends unsigned messages after "
            f"SETUP_SIGNING; PX4 signs from v1.18 on); {NO_SIGNING_ADVICE}")


def provision(url: str, secret: bytes, *, dialect: str = "common", timeout: float = 10.0,
              sysid: int | None = None, attempts: int = 3,
              progress: Callable[[str], None] | None = None) -> ProvisionResult:
    """Send ``SETUP_SIGNING`` with ``secret`` to the vehicle at ``url`` and check that it signs.

    Steps: open the link unsigned (it then accepts signed and unsigned frames without checking
    them), wait for the vehicle's heartbeat; refuse when it is armed (both autopilots refuse
    key changes in the air) or when it already signs with another key (a change would have to
    be signed with that key); send ``SETUP_SIGNING`` (initial timestamp: now) up to
    ``attempts`` times, then sign our own link with the key and wait for a heartbeat that
    verifies with it. A PX4 that still sends unsigned is reported as having no signing
    (``unsupported``). Raises :class:`vehicles.link.LinkError` when the URL cannot be opened.
    """
    say = progress or (lambda text: None)
    config = SigningConfig(secret, source="provision")
    link = MavLink(url, sysid=sysid, dialect=dialect, name="provision").open()
    try:
        say(f"waiting for a heartbeat on {url}")
        if not link.wait_heartbeat(timeout):
            return ProvisionResult(False, f"{url}: no vehicle heartbeat within {timeout:g} s")
        target = link.target_system
        hb = link.last_heartbeat
        if hb is not None and hb.base_mode & 128:
            return ProvisionResult(False, f"system {target} is armed: disarm it before "
                                          f"changing its signing key", target)
        observed = link.observed_signing()
        if observed.signed:
            if _verifies(link, config, timeout=min(timeout, 3.0)):
                return ProvisionResult(True, f"system {target} already signs with key "
                                             f"{config.fingerprint}", target, already=True)
            return ProvisionResult(False, f"system {target} already signs with another key; "
                                          f"changing it needs a SETUP_SIGNING signed with "
                                          f"that key", target)
        refusal = _send_setup_signing(link, secret, signing_timestamp(), attempts, say,
                                      until=lambda: link.observed_signing().signed > 0)
        if refusal:
            return ProvisionResult(False, f"system {target} refused the key: {refusal}", target)
        say("checking that the vehicle now signs")
        link.set_signing(config)
        if _verifies(link, config, timeout=timeout):
            return ProvisionResult(True, f"system {target} now signs with key "
                                         f"{config.fingerprint}", target)
        seen = link.observed_signing()
        if seen.unsigned_dropped and autopilot_cannot_sign(link.last_heartbeat):
            return ProvisionResult(False, no_signing_message(target, link.last_heartbeat),
                                   target, unsupported=True)
        why = ("it still sends unsigned messages" if seen.unsigned_dropped
               else "its messages do not verify with this key" if seen.bad_signature_dropped
               else "nothing arrived from it")
        return ProvisionResult(False, f"system {target} did not start signing: {why}", target)
    finally:
        link.close()


def clear_signing(url: str, secret: bytes, *, dialect: str = "common", timeout: float = 10.0,
                  sysid: int | None = None, attempts: int = 3,
                  progress: Callable[[str], None] | None = None) -> ProvisionResult:
    """Remove signing from the vehicle at ``url``, which signs with ``secret``.

    Steps: open the link signed with ``secret`` and wait for the vehicle's heartbeat; a vehicle
    that answers unsigned has nothing to clear (``already``); refuse when it is armed or when
    its messages do not verify with the key (only the current key can clear it); send
    ``SETUP_SIGNING`` with an all-zero key and a zero timestamp — signed with the current key,
    as ArduPilot (GCS_Signing.cpp) and PX4 v1.18+ require — up to ``attempts`` times until the
    vehicle's frames come unsigned; then check with an unsigned link that a heartbeat arrives
    unsigned and nothing signed any more. Raises :class:`vehicles.link.LinkError` when the URL
    cannot be opened.
    """
    say = progress or (lambda text: None)
    config = SigningConfig(secret, source="clear")
    link = MavLink(url, sysid=sysid, dialect=dialect, name="clear-signing",
                   signing=config).open()
    try:
        say(f"waiting for a heartbeat on {url}")
        deadline = time.monotonic() + timeout / link.clock.speedup
        while time.monotonic() < deadline and not link.connected and \
                not link.observed_signing().unsigned_dropped:
            time.sleep(0.02)
        seen = link.observed_signing()
        if not link.connected:
            if seen.unsigned_dropped:
                return ProvisionResult(True, f"{url}: the vehicle does not sign; nothing to "
                                             f"clear", None, already=True)
            if seen.bad_signature_dropped or seen.replay_dropped:
                return ProvisionResult(False, f"{url}: the vehicle signs with another key; "
                                              f"only its current key can clear it")
            return ProvisionResult(False, f"{url}: no vehicle heartbeat within {timeout:g} s")
        target = link.target_system
        hb = link.last_heartbeat
        if hb is not None and hb.base_mode & 128:
            return ProvisionResult(False, f"system {target} is armed: disarm it before "
                                          f"removing its signing key", target)
        before = seen.unsigned_dropped
        refusal = _send_setup_signing(
            link, ZERO_KEY, 0, attempts, say,
            until=lambda: link.observed_signing().unsigned_dropped > before, what="zero key")
        if refusal:
            return ProvisionResult(False, f"system {target} refused to clear its key: "
                                          f"{refusal}", target)
        say("checking that the vehicle no longer signs")
        link.set_signing(None)
        signed_before = link.observed_signing().signed
        if not _unsigned_heartbeat(link, timeout):
            return ProvisionResult(False, f"system {target} still signs: the zero-key "
                                          f"SETUP_SIGNING had no effect", target)
        if link.observed_signing().signed > signed_before:
            return ProvisionResult(False, f"system {target} still sends signed messages "
                                          f"beside unsigned ones", target)
        return ProvisionResult(True, f"system {target} no longer signs (key "
                                     f"{config.fingerprint} cleared)", target)
    finally:
        link.close()


def _send_setup_signing(link: MavLink, key: bytes, timestamp: int, attempts: int,
                        say: Callable[[str], None], until: Callable[[], bool],
                        what: str = "") -> str | None:
    """Send ``SETUP_SIGNING`` up to ``attempts`` times, each followed by up to 1 s (link clock)
    for ``until()``; returns the vehicle's STATUSTEXT refusal, if any."""
    texts: list[str] = []

    def on_text(msg: Any, now: float) -> None:
        if msg.get_type() == "STATUSTEXT":
            texts.append(_text(msg))

    link.add_listener(on_text)
    try:
        target = link.target_system or 0
        label = what or f"key {SigningConfig(key).fingerprint}"
        for attempt in range(attempts):
            say(f"sending SETUP_SIGNING ({label}) to system {target}"
                + (f", attempt {attempt + 1}" if attempt else ""))
            link.send(link.mav.setup_signing_encode(target, link.target_component, key,
                                                    timestamp))
            # one SETUP_SIGNING that arrived is enough; a second one in the old signing state
            # would only be refused by a vehicle already in the new one
            deadline = time.monotonic() + 1.0 / link.clock.speedup
            while time.monotonic() < deadline and not until():
                time.sleep(0.02)
            refusal = next((t for t in texts if "signing" in t.lower()
                            and ("won't" in t.lower() or "fail" in t.lower())), None)
            if refusal:
                return refusal
            if until():
                return None
        return None
    finally:
        link.remove_listener(on_text)


def _verifies(link: MavLink, config: SigningConfig, timeout: float) -> bool:
    """True when a heartbeat that verifies with ``config`` arrives within ``timeout``."""
    if link.signing is None:
        link.set_signing(config)
    before = link.observed_signing().verified_heartbeats
    deadline = time.monotonic() + timeout / link.clock.speedup
    while time.monotonic() < deadline:
        if link.observed_signing().verified_heartbeats > before:
            return True
        time.sleep(0.02)
    return False


def _unsigned_heartbeat(link: MavLink, timeout: float) -> bool:
    """True when, on an unkeyed link, a vehicle heartbeat arrives within ``timeout`` and the
    vehicle's frames meanwhile came unsigned (the link counts signed / unsigned frames)."""
    got: list[bool] = []

    def on_hb(msg: Any, now: float) -> None:
        if msg.get_type() == "HEARTBEAT":
            got.append(True)

    before = link.observed_signing().unsigned
    link.add_listener(on_hb)
    try:
        deadline = time.monotonic() + timeout / link.clock.speedup
        while time.monotonic() < deadline and not got:
            time.sleep(0.02)
        return bool(got) and link.observed_signing().unsigned > before
    finally:
        link.remove_listener(on_hb)


def _text(msg: Any) -> str:
    text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
    return text.rstrip("\x00")
