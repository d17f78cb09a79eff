"""Authenticity of the ground station's plans, splices and heartbeats, and of the agents'
statuses and events, on the plain bus.

Without the authenticated bus (mutual TLS) the session and station ids are self-declared: any
process on the bus can send an agent a plan under them, or publish a vehicle's status under its
agent's station id. With a **session key** the ground station signs what it sends its agents
and an agent flies only what verifies; each agent signs its own statuses and events (its plan
acknowledgements among them), and the ground station — and every neighbouring agent, for the
statuses its separation uses — takes only what verifies:

* the key file is a 32-byte secret, 64 hex characters, mode 0600 (``executor keys new FILE``,
  the format of the MAVLink signing keys); the station and its agents read the same file
  (``--session-key FILE``). The key used is derived per session and for this use alone,
  k = HMAC-SHA256(secret, ``"stlfleet agent session key/1" 0x00`` ‖ session id), so the same
  file never gives the same key to two sessions nor to MAVLink signing;
* the signature of a message m of kind κ (``plan`` for plans and splices, ``heartbeat``;
  from an agent ``status`` and ``agent_event``) is
  ``stlfleet.agent-hmac/1;<key id>;<counter>;<tag>``, with
  tag = HMAC-SHA256(k, ``"stlfleet.agent-hmac/1" 0x00`` ‖ counter ‖ 0x00 ‖ C(κ, m)) (hex),
  C the canonical JSON (sorted keys, no blanks, ASCII) of κ and of the message's fields as
  :meth:`to_dict` writes them, without the bus's own stamps ``seq`` and ``wall_time`` and
  without the signature; so mission, vehicle, station and session ids, the plan version and
  ``splice_from`` and every sample are covered (a status also covers its sample's wall time,
  as ``sampled_wall``: the station adopts a mission clock from it). The key id is the first
  8 hex characters of SHA-256(k): it tells a wrong key from a tampered message, and reveals
  nothing of k;
* the counter is the sender's Unix time in microseconds, strictly increasing per sender
  (max(last + 1, now)): a receiver takes on each stream (the heartbeats; the plans of its
  vehicle; each agent's statuses, each agent's events) only counters above the last one it
  accepted — a replay is refused — and only
  within ``max_age`` wall seconds of its own clock (30 s by default), which bounds what an
  agent started again would take from a recording. A ground station started again counts on
  from its clock, above its predecessor.

:class:`Verifier` counts what it refuses by reason: ``unsigned``, ``malformed``,
``wrong_key``, ``bad_tag``, ``replay``, ``stale``; :class:`Refusals` also says them
(``auth_refused``, at most every few seconds per reason).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

SIGNATURE_VERSION = "stlfleet.agent-hmac/1"
SIGNATURE_FIELD = "signature"
_DERIVE = b"stlfleet agent session key/1\x00"
_TAG_PREFIX = SIGNATURE_VERSION.encode() + b"\x00"
_UNSIGNED_FIELDS = ("seq", "wall_time", SIGNATURE_FIELD)  # stamped by the bus / the signature
REASONS = ("unsigned", "malformed", "wrong_key", "bad_tag", "replay", "stale")
PLAN, HEARTBEAT = "plan", "heartbeat"
STATUS, AGENT_EVENT = "status", "agent_event"  # what the agents sign
_SIGNATURE_RE = re.compile(r"\Astlfleet\.agent-hmac/1;([0-9a-f]{8});([0-9]{1,20});([0-9a-f]{64})\Z")


class SessionKeyError(ValueError):
    """An unusable session key file; one line naming the file."""


@dataclass(frozen=True)
class SessionKey:
    """The key of one session, derived from a key file's secret (module docstring)."""

    key: bytes
    key_id: str
    session: str

    @classmethod
    def derive(cls, secret: bytes, session: str) -> SessionKey:
        if len(secret) != 32:
            raise SessionKeyError(f"a session key is 32 bytes, got {len(secret)}")
        key = hmac.new(secret, _DERIVE + session.encode(), hashlib.sha256).digest()
        return cls(key, hashlib.sha256(key).hexdigest()[:8], session)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], session: str) -> SessionKey:
        """The session's key from a K1 key file (``executor keys new FILE``)."""
        from vehicles.signing import KeyFileError, read_key

        try:
            secret = read_key(path)
        except KeyFileError as exc:
            raise SessionKeyError(f"--session-key: {exc}") from None
        return cls.derive(secret, session)


def canonical(kind: str, fields: Mapping[str, Any]) -> bytes:
    """C(κ, m): the message's fields without the bus's stamps and the signature, as JSON
    with sorted keys, no blanks, ASCII only (the same bytes on both sides of the bus)."""
    body = {k: v for k, v in fields.items() if k not in _UNSIGNED_FIELDS}
    return json.dumps({"kind": kind, "message": body}, sort_keys=True, separators=(",", ":"),
                      ensure_ascii=True, allow_nan=False).encode("ascii")


def _tag(key: bytes, counter: int, text: bytes) -> str:
    return hmac.new(key, _TAG_PREFIX + str(counter).encode() + b"\x00" + text,
                    hashlib.sha256).hexdigest()


def event_fields(ev: Any) -> dict[str, Any]:
    """The signed fields of a :class:`executor.bus.messages.BusEvent` (its ``data`` without
    the signature)."""
    d = ev.to_dict()
    d["data"] = {k: v for k, v in d["data"].items() if k != SIGNATURE_FIELD}
    return d


def status_fields(st: Any) -> dict[str, Any]:
    """The signed fields of an agent's :class:`executor.bus.messages.VehicleStatus`: its
    fields, the sample's wall time included (``sampled_wall``: the ground station adopts a
    mission clock from it, the neighbours measure their latency with it)."""
    d = st.to_dict()
    d["sampled_wall"] = d.get("wall_time")
    return d


def status_stream(vehicle: str) -> str:
    """The replay window of one agent's statuses."""
    return f"status/{vehicle}"


def events_stream(vehicle: str) -> str:
    """The replay window of one agent's events (its plan acks among them)."""
    return f"events/{vehicle}"


class Signer:
    """The ground station's side: :meth:`sign` a message's fields (thread-safe; sign and
    publish under one lock per stream so that the counters go out in order)."""

    def __init__(self, key: SessionKey, clock: Callable[[], float] = time.time) -> None:
        self.key = key
        self._clock = clock
        self._last = 0
        self._lock = threading.Lock()

    def counter(self) -> int:
        with self._lock:
            self._last = max(self._last + 1, int(self._clock() * 1e6))
            return self._last

    def sign(self, kind: str, fields: Mapping[str, Any]) -> str:
        c = self.counter()
        return (f"{SIGNATURE_VERSION};{self.key.key_id};{c};"
                f"{_tag(self.key.key, c, canonical(kind, fields))}")


class Verifier:
    """An agent's side: :meth:`check` a message; None when it is authentic and fresh, else
    the reason it is refused (counted in :attr:`refused`). Without a key (``key=None``)
    everything passes, as on a bus without session keys, counted as ``unchecked``."""

    def __init__(self, key: SessionKey | None, *, max_age: float = 30.0,
                 clock: Callable[[], float] = time.time) -> None:
        self.key = key
        self.max_age = max_age
        self._clock = clock
        self._last: dict[str, int] = {}
        self._lock = threading.Lock()
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self.unchecked = 0

    def check(self, stream: str, kind: str, fields: Mapping[str, Any],
              signature: str | None) -> str | None:
        """``stream`` names the replay window (``heartbeat``, ``plan/<vehicle>``)."""
        if self.key is None:
            with self._lock:
                self.unchecked += 1
            return None
        reason = self._check(stream, kind, fields, signature)
        with self._lock:
            if reason is None:
                self.accepted += 1
            else:
                self.refused[reason.split(":")[0]] += 1
        return reason

    def _check(self, stream: str, kind: str, fields: Mapping[str, Any],
               signature: str | None) -> str | None:
        assert self.key is not None
        if not signature:
            return "unsigned: no signature (the sender has no --session-key?)"
        m = _SIGNATURE_RE.match(signature) if isinstance(signature, str) else None
        if m is None:
            return f"malformed: signature not {SIGNATURE_VERSION};<key id>;<counter>;<tag>"
        key_id, counter_text, tag = m.groups()
        if key_id != self.key.key_id:
            return (f"wrong_key: signed with key {key_id[:8]!r}, this receiver's is "
                    f"{self.key.key_id} (another --session-key file or --session)")
        counter = int(counter_text)
        try:
            text = canonical(kind, fields)
        except (TypeError, ValueError):
            return "malformed: fields not canonical JSON"
        if not hmac.compare_digest(_tag(self.key.key, counter, text), tag):
            return "bad_tag: the tag does not match the message (altered on the way?)"
        age = self._clock() - counter / 1e6
        if abs(age) > self.max_age:
            return (f"stale: signed {age:+.1f} s from this clock (more than "
                    f"{self.max_age:g} s; clocks not synchronised, or a recording)")
        with self._lock:
            last = self._last.get(stream, 0)
            if counter <= last:
                return f"replay: counter {counter} not above the last accepted, {last}"
            self._last[stream] = counter
        return None

    def summary(self) -> dict[str, int]:
        with self._lock:
            return {"accepted": self.accepted, "unchecked": self.unchecked,
                    **{r: self.refused.get(r, 0) for r in REASONS}}


class Refusals:
    """A receiver's :class:`Verifier` whose refusals are reported through ``report(kind,
    reason, detail, counts)`` at most every ``every`` wall seconds per reason (each is counted
    all the same); the ground station's check of its agents' statuses and events."""

    def __init__(self, key: SessionKey | None, report: Callable[[str, str, str, dict[str, int]],
                                                                  None], *,
                 max_age: float = 30.0, every: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.verifier = Verifier(key, max_age=max_age)
        self._report = report
        self._every = every
        self._clock = clock
        self._last: dict[str, float] = {}

    def passes(self, stream: str, kind: str, fields: Mapping[str, Any],
               signature: Any) -> bool:
        reason = self.verifier.check(stream, kind, fields,
                                     signature if isinstance(signature, str) else None)
        if reason is None:
            return True
        why = reason.split(":")[0]
        now = self._clock()
        if now - self._last.get(why, -float("inf")) >= self._every:
            self._last[why] = now
            self._report(kind, why, reason, self.verifier.summary())
        return False
