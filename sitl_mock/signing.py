"""MAVLink 2 signing on the vehicle side, as ArduPilot does it, and the key file (contract K1).

A signed MAVLink 2 frame (incompat flag 0x01) ends with 13 bytes: link id (1), timestamp
(6, little endian, units of 10 µs since 2015-01-01 00:00 UTC) and the first 6 bytes of
SHA-256(secret key ‖ frame without those 6 bytes) (https://mavlink.io/en/guide/message_signing.html).

The vehicle, once it has a key (ArduPilot ``GCS_Signing.cpp``):

* accepts a signed frame only if its signature is right and its timestamp is newer than the
  last one accepted on the same stream (link id, system id, component id); a new stream may
  be at most one minute older than the vehicle's own timestamp (replay protection); both are
  checked by pymavlink (``MAVLink.check_signature``) against the vehicle's ``mav.signing``;
* accepts unsigned frames only for RADIO_STATUS and RADIO (the ``accept_list``; ArduPilot also
  trusts USB channel 0, which the mock does not have);
* signs everything it sends, link id = its channel;
* keeps key and timestamp in storage (here: a JSON state file, mode 0600), saves the timestamp
  every 30 s, and after a restart starts one minute past the stored timestamp; with a real-time
  clock (GPS time) the timestamp also moves up to now;
* SETUP_SIGNING sets a new key and timestamp; an all-zero key with timestamp 0 disables
  signing. ArduPilot takes it from any link the frame passed the checks on, i.e. unsigned while
  no key is set, signed with the current key afterwards.

Key file (K1): 64 lowercase hex characters and a newline, mode 0600; readers strip whitespace
and refuse anything that is not exactly 64 hex characters. Fingerprint: the first 16 hex of
SHA-256(secret).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import struct
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("sitl_mock.signing")

EPOCH_2015 = 1420070400  # Unix time of 2015-01-01 00:00:00 UTC
ONE_MINUTE = 60 * 100_000  # timestamp units (10 µs)
SAVE_INTERVAL_S = 30.0
MSG_ID_RADIO_STATUS = 109
MSG_ID_RADIO = 166  # ardupilotmega
UNSIGNED_ACCEPTED = (MSG_ID_RADIO_STATUS, MSG_ID_RADIO)
_HEX64 = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningError(ValueError):
    """A bad key file or state file (one line naming the file)."""


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret of a K1 key file; raises :class:`SigningError` (one line)."""
    p = Path(path)
    try:
        if not p.is_file():
            raise SigningError(f"{p}: signing key: not a regular file")
        text = p.read_text(encoding="ascii", errors="strict")
    except SigningError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not ASCII text"
        raise SigningError(f"{p}: signing key: cannot read ({reason})") from None
    key = text.strip()
    if not _HEX64.match(key):
        raise SigningError(f"{p}: signing key: expected exactly 64 hex characters")
    return bytes.fromhex(key)


def fingerprint(secret: bytes) -> str:
    """First 16 hex characters of SHA-256(secret) (K1)."""
    return hashlib.sha256(secret).hexdigest()[:16]


def now_timestamp() -> int:
    """The signing timestamp of the wall clock (10 µs units since 2015)."""
    return int((time.time() - EPOCH_2015) * 100_000)


def default_state_file(sysid: int, local_port: int) -> Path:
    """Where a vehicle keeps its key when no ``--state-file`` is given (a per-user dir)."""
    return Path(tempfile.gettempdir()) / f"sitl_mock-{os.getuid()}" / \
        f"sys{sysid}-port{local_port}.json"


@dataclass
class SigningCounters:
    accepted_signed: int = 0
    accepted_unsigned_exception: int = 0
    refused_unsigned: int = 0
    refused_bad_signature: int = 0
    refused_replay: int = 0
    refused_old_stream: int = 0

    @property
    def refused(self) -> int:
        return (self.refused_unsigned + self.refused_bad_signature + self.refused_replay
                + self.refused_old_stream)


@dataclass
class SigningState:
    """Key, timestamp and replay state of one vehicle; persisted in ``state_file``."""

    state_file: Path | None = None
    secret: bytes | None = None
    timestamp: int = 0
    link_id: int = 0
    counters: SigningCounters = field(default_factory=SigningCounters)
    _last_save: float = field(default=0.0, repr=False)
    _warned: set = field(default_factory=set, repr=False)

    @property
    def active(self) -> bool:
        return self.secret is not None

    # ------------------------------------------------------------------ storage
    @classmethod
    def load(cls, state_file: Path | None, key: bytes | None = None,
             rtc: bool = True) -> SigningState:
        """Restore key and timestamp from ``state_file`` (if any); ``key`` replaces a stored
        key (and is saved). The timestamp starts a minute past the stored one, or at the
        real-time clock if that is later."""
        st = cls(state_file=state_file)
        stored_key, stored_ts = None, 0
        if state_file is not None and state_file.exists():
            try:
                doc = json.loads(state_file.read_text())
                stored_ts = int(doc.get("timestamp", 0))
                hexkey = doc.get("secret_key")
                if hexkey:
                    if not _HEX64.match(hexkey):
                        raise ValueError("secret_key is not 64 hex characters")
                    stored_key = bytes.fromhex(hexkey)
            except (OSError, ValueError, TypeError, AttributeError) as exc:
                raise SigningError(f"{state_file}: vehicle state: unreadable ({exc})") from None
        secret = key if key is not None else stored_key
        if secret is not None and not any(secret) and stored_ts == 0:
            secret = None  # an all-zero key with timestamp 0 means "signing disabled"
        st.secret = secret
        st.timestamp = stored_ts + ONE_MINUTE if stored_ts else 0
        if rtc:
            st.timestamp = max(st.timestamp, now_timestamp())
        if key is not None or (secret is None and stored_key is not None):
            st.save()
        return st

    def save(self) -> None:
        if self.state_file is None:
            return
        doc = {"magic": "sitl_mock signing 1",
               "secret_key": self.secret.hex() if self.secret else None,
               "timestamp": self.timestamp}
        path = self.state_file
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            tmp = path.with_suffix(path.suffix + ".tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                json.dump(doc, f)
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("cannot save signing state to %s: %s", path, exc.strerror)

    def maybe_save(self, wall_now: float) -> None:
        """Save the timestamp every 30 s (ArduPilot ``save_signing_timestamp``)."""
        if self.active and wall_now - self._last_save >= SAVE_INTERVAL_S:
            self._last_save = wall_now
            self.save()

    def setup(self, secret: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING: new key and timestamp (all zero: signing off); saved at once."""
        if not any(secret) and initial_timestamp == 0:
            self.secret = None
            self.timestamp = 0
        else:
            self.secret = bytes(secret)
            self.timestamp = max(int(initial_timestamp), now_timestamp())
        self.save()

    # ------------------------------------------------------------------ incoming
    def check(self, mav, frame: bytes, msg_id: int, src: tuple[int, int]) -> str | None:
        """None if the frame is acceptable, else the reason it is refused.

        The signature and the timestamps are checked by pymavlink (``mav.check_signature``
        with the vehicle's own ``mav.signing``: secret key, link id, timestamp and the
        per-stream timestamps). pymavlink checks the timestamp before the signature and records
        the stream's timestamp first; the MAVLink C library that ArduPilot runs checks the
        signature first, so a frame refused for its signature does not move its stream on here
        either (a forged frame must not make the real ground station's frames "replayed")."""
        if self.secret is None:
            return None
        signed = len(frame) > 13 and frame[0] == 0xFD and frame[2] & 0x01
        if not signed:
            if msg_id in UNSIGNED_ACCEPTED:
                self.counters.accepted_unsigned_exception += 1
                return None
            self.counters.refused_unsigned += 1
            return "unsigned"
        sg = mav.signing
        lo, hi = struct.unpack("<IH", bytes(frame[-12:-6]))
        ts = lo | (hi << 32)
        key = (frame[-13], src[0], src[1])
        last = sg.stream_timestamps.get(key)
        before = sg.timestamp
        if mav.check_signature(bytearray(frame), src[0], src[1]):
            self.counters.accepted_signed += 1
            self.timestamp = max(self.timestamp, sg.timestamp)
            return None
        if last is not None and ts <= last:
            self.counters.refused_replay += 1
            return "replayed (old timestamp)"
        if last is None and ts + ONE_MINUTE < before:
            self.counters.refused_old_stream += 1
            return "new stream more than a minute old"
        if last is None:
            sg.stream_timestamps.pop(key, None)
        else:
            sg.stream_timestamps[key] = last
        self.counters.refused_bad_signature += 1
        return "bad signature"

    def warn_once(self, source: object, reason: str) -> bool:
        """True the first time ``(source, reason)`` is seen (to log refusals once)."""
        k = (source, reason)
        if k in self._warned:
            return False
        self._warned.add(k)
        return True
