"""MAVLink 2 message signing, ground-station side: key files, link configuration, verification.

Wire format (mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame has
``incompat_flags & 0x01`` set and ends with a 13-byte block

    link_id (1 B) | timestamp (6 B, little-endian) | signature (6 B)
    signature = SHA-256(secret_key ‖ header ‖ payload ‖ CRC ‖ link_id ‖ timestamp)[:6]

The timestamp counts 10 µs units since 2015-01-01 00:00 UTC (Unix 1420070400). A receiver keeps
the last timestamp of each *stream* (link_id, system id, component id) and accepts a frame only
when its signature verifies **and** its timestamp is greater than that stream's last one; a new
stream is accepted when its timestamp is at most one minute (6 000 000 units) behind the
receiver's own timestamp. A frame whose signature fails must not move the stream's
timestamp (the C library's ``mavlink_signature_check`` checks the signature first):
pymavlink's own ``check_signature`` records the timestamp before it compares, so one forged
frame with a huge timestamp would lock the real stream out; :class:`SignatureVerifier` undoes
that.

Key file (contract K1): the 32-byte secret as 64 hex characters and a newline, mode 0600;
readers strip surrounding whitespace and refuse anything else. Fingerprint: the first 16 hex
characters of SHA-256(secret).

Verification is pymavlink's (``MAVLink.check_signature``), wrapped by :class:`SignatureVerifier`
so that a frame whose signature fails leaves the stream's timestamp alone; signing what we send
is pymavlink's too (``mav.signing``: ``secret_key``, ``link_id``, ``timestamp``,
``sign_outgoing``; :func:`configure_signing`). Giving a vehicle a key and taking it away:
:mod:`vehicles.provision`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import secrets
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as _common

log = logging.getLogger(__name__)

MAVLINK_EPOCH_UNIX = 1420070400  # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000  # 10 µs
NEW_STREAM_MAX_AGE = 60 * TIMESTAMP_UNITS_PER_S  # a new stream may lag our clock by 1 min
SIGNATURE_BLOCK_LEN = 13
SECRET_LEN = 32
KEY_FILE_MAX_BYTES = 4096
#: link id the ground station signs with: QGroundControl and MAVProxy use their link index
#: (small numbers), so a GCS sharing the vehicle through :mod:`vehicles.gcs` does not collide
#: with our stream (link_id, 255, 190) on the vehicle
DEFAULT_LINK_ID = 201
MSG_ID_SETUP_SIGNING = 256
MSG_ID_RADIO_STATUS = 109
MAV_AUTOPILOT_PX4 = 12
#: what to say of a vehicle whose autopilot cannot sign (PX4 up to v1.17: no SETUP_SIGNING
#: handler in its mavlink module), and what to do instead
NO_SIGNING_SUPPORT = "this autopilot has no MAVLink signing support"
NO_SIGNING_ADVICE = ("fly it without a signing key, over a link only you can reach (a cable, or "
                     "a radio with its own encryption), or update it to PX4 v1.18 or later, "
                     "which signs")


def px4_unsigned_hint() -> str:
    """For a PX4 that answers unsigned: PX4 signs only from v1.18 (main since 2026)."""
    return ("a PX4 before v1.18 has no MAVLink signing support: fly it without a signing key "
            "over a link only you can reach; a PX4 v1.18 or later takes the key with "
            "`executor keys provision`")


class KeyFileError(ValueError):
    """A key file that cannot be read or written; one line naming the file."""


def signing_timestamp(unix_time: float | None = None) -> int:
    """MAVLink signing time: 10 µs units since 2015-01-01 UTC."""
    t = time.time() if unix_time is None else unix_time
    return max(0, int((t - MAVLINK_EPOCH_UNIX) * TIMESTAMP_UNITS_PER_S))


def fingerprint(secret: bytes) -> str:
    """The fingerprint shown to users: first 16 hex characters of SHA-256(secret)."""
    return hashlib.sha256(secret).hexdigest()[:16]


def new_secret() -> bytes:
    """A fresh 32-byte secret from the OS CSPRNG (never all zero: that disables signing)."""
    while True:
        secret = secrets.token_bytes(SECRET_LEN)
        if any(secret):
            return secret


def parse_key_text(text: str, where: str = "key") -> bytes:
    """The secret in ``text`` (64 hex characters, surrounding whitespace ignored)."""
    body = text.strip()
    if len(body) != 2 * SECRET_LEN or any(c not in "0123456789abcdefABCDEF" for c in body):
        raise KeyFileError(f"{where}: not a MAVLink signing key (expected 64 hex characters, "
                           f"got {_describe_len(body)})")
    secret = bytes.fromhex(body)
    if not any(secret):
        raise KeyFileError(f"{where}: the all-zero key disables signing; make a new key "
                           f"with `executor keys new FILE`")
    return secret


def _describe_len(body: str) -> str:
    if len(body) != 2 * SECRET_LEN:
        return f"{len(body)} characters"
    return "non-hex characters"


def read_key(path: str | os.PathLike[str]) -> bytes:
    """Read a K1 key file; :class:`KeyFileError` (one line naming the file) otherwise.

    Refuses non-regular files (a FIFO would block) and files over 4 KiB before reading; warns
    (logging) when the file is readable by group or others.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: signing key: no such file") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: signing key: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise KeyFileError(f"{p}: signing key: is a directory, not a key file")
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{p}: signing key: not a regular file")
    if st.st_size > KEY_FILE_MAX_BYTES:
        raise KeyFileError(f"{p}: signing key: {st.st_size} bytes, not a key file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{p}: signing key: {exc.strerror or exc}") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"{p}: signing key: not a MAVLink signing key (not text)") from None
    secret = parse_key_text(text, f"{p}: signing key")
    if st.st_mode & 0o077:
        log.warning("%s: signing key is readable by others (mode %o); chmod 600 it", p,
                    st.st_mode & 0o777)
    return secret


def write_key(path: str | os.PathLike[str], secret: bytes | None = None) -> bytes:
    """Write ``secret`` (a fresh one by default) as a K1 key file, mode 0600; never overwrites
    (:class:`KeyFileError` if the file exists). Returns the secret."""
    p = Path(path)
    secret = new_secret() if secret is None else secret
    if len(secret) != SECRET_LEN or not any(secret):
        raise KeyFileError(f"{p}: a signing key is 32 bytes, not all zero")
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0),
                     0o600)
    except FileExistsError:
        raise KeyFileError(f"{p}: already exists; not overwriting a key") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot create ({exc.strerror or exc})") from None
    try:
        os.fchmod(fd, 0o600)  # the umask cannot loosen it, and nothing else tightens it later
        data = (secret.hex() + "\n").encode("ascii")
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except OSError as exc:
        os.close(fd)
        try:
            p.unlink()
        except OSError:
            pass
        raise KeyFileError(f"{p}: cannot write ({exc.strerror or exc})") from None
    os.close(fd)
    return secret


# --------------------------------------------------------------------------------------------
# Configuration of a link
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SigningConfig:
    """Signing for one vehicle link (``MavLink(..., signing=SigningConfig(...))``).

    With it the link signs everything it sends (link id ``link_id``) and accepts from the
    vehicle only frames whose signature verifies and whose timestamp is new; the message ids in
    ``allow_unsigned`` are the exception (none by default: the vehicle signs everything it
    sends once keyed, on PX4 and ArduPilot alike, and a spoofed unsigned HEARTBEAT is exactly
    what must not reach the vehicle state). ``source`` names the key (its file) in messages.
    """

    secret_key: bytes = field(repr=False)
    link_id: int = DEFAULT_LINK_ID
    allow_unsigned: frozenset[int] = frozenset()
    source: str = ""

    def __post_init__(self) -> None:
        if len(self.secret_key) != SECRET_LEN or not any(self.secret_key):
            raise KeyFileError(f"{self.source or 'signing key'}: a signing key is 32 bytes, "
                               f"not all zero")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link id {self.link_id} is not in 0..255")

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], **kwargs: Any) -> SigningConfig:
        """Read the K1 key file at ``path`` (:class:`KeyFileError` on a bad file)."""
        return cls(read_key(path), source=str(path), **kwargs)

    @property
    def fingerprint(self) -> str:
        return fingerprint(self.secret_key)

    def describe(self) -> str:
        where = f" ({self.source})" if self.source else ""
        return f"key {self.fingerprint}{where}"


# --------------------------------------------------------------------------------------------
# Verification of incoming frames
# --------------------------------------------------------------------------------------------

SIGNATURE_OK = "ok"
BAD_SIGNATURE = "bad_signature"
REPLAYED = "replay"  # timestamp not newer than the stream's last one
STALE = "stale"  # a new stream more than one minute behind our clock


class SignatureVerifier:
    """Verifies signed MAVLink 2 frames with one secret: pymavlink's own check
    (``MAVLink.check_signature``: SHA-256 signature, per-stream timestamps in
    ``signing.stream_timestamps``, a new stream at most one minute behind
    ``signing.timestamp``), in the safe order.

    :meth:`check` returns :data:`SIGNATURE_OK`, :data:`BAD_SIGNATURE`, :data:`REPLAYED` or
    :data:`STALE`. pymavlink records a stream's timestamp *before* it compares the signature,
    so one forged frame with a huge timestamp would lock the real stream out; here a frame
    whose signature fails leaves the stream's timestamp (and our own) as they were. Our
    timestamp is the wall clock's, or the newest verified one if that is later. Not
    thread-safe: one receiver thread per verifier.
    """

    _TS = struct.Struct("<IH")

    def __init__(self, secret_key: bytes, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._mav = _common.MAVLink(None)
        self._mav.signing.secret_key = bytes(secret_key)
        self._missing = object()

    @property
    def streams(self) -> dict[tuple[int, int, int], int]:
        """(link id, system, component) -> the last verified timestamp (pymavlink's table)."""
        return self._mav.signing.stream_timestamps

    @property
    def last_timestamp(self) -> int:
        return self._mav.signing.timestamp

    def local_timestamp(self) -> int:
        """Our timestamp: the wall clock's, or the newest verified one if that is later."""
        return max(signing_timestamp(self._clock()), self._mav.signing.timestamp)

    def check(self, frame: bytes | bytearray | memoryview, sysid: int, compid: int) -> str:
        if len(frame) < 12 + SIGNATURE_BLOCK_LEN:
            return BAD_SIGNATURE
        buf = frame if isinstance(frame, bytes | bytearray) else bytes(frame)
        signing = self._mav.signing
        key = (buf[-13], sysid, compid)
        streams = signing.stream_timestamps
        before = streams.get(key, self._missing)
        if before is self._missing:
            # only a new stream is compared with our own clock (pymavlink's rule)
            signing.timestamp = self.local_timestamp()
        mark = signing.timestamp
        if self._mav.check_signature(buf, sysid, compid):  # type: ignore[arg-type]
            return SIGNATURE_OK
        lo, hi = self._TS.unpack_from(buf, len(buf) - 12)
        timestamp = lo | (hi << 32)
        if before is not self._missing and timestamp <= before:  # type: ignore[operator]
            return REPLAYED
        if before is self._missing and timestamp + NEW_STREAM_MAX_AGE < mark:
            return STALE
        # the signature failed after pymavlink took the timestamp: undo it
        if before is self._missing:
            streams.pop(key, None)
        else:
            streams[key] = before
        signing.timestamp = mark
        return BAD_SIGNATURE


def configure_signing(mav: Any, config: SigningConfig | None) -> None:
    """Make a pymavlink ``MAVLink`` encoder sign (or stop signing) what it packs. Incoming
    verification is :class:`SignatureVerifier`'s job (the link decodes with a key-less
    parser)."""
    s = mav.signing
    if config is None:
        s.secret_key = None
        s.sign_outgoing = False
        return
    s.secret_key = bytes(config.secret_key)
    s.link_id = config.link_id
    s.timestamp = max(s.timestamp, signing_timestamp())
    s.sign_outgoing = True
    s.allow_unsigned_callback = None
