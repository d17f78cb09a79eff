"""MAVLink 2 message signing, ground-station side: key files, verification, provisioning.

Wire format (mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame has
``incompat_flags & 0x01`` set and ends with a 13-byte block

    link_id (1 B) | timestamp (6 B, little-endian) | signature (6 B)
    signature = SHA-256(secret_key ‖ header ‖ payload ‖ CRC ‖ link_id ‖ timestamp)[:6]

The timestamp counts 10 µs units since 2015-01-01 00:00 UTC (Unix 1420070400). A receiver keeps
the last timestamp of each *stream* (link_id, system id, component id) and accepts a frame only
when its signature verifies **and** its timestamp is greater than that stream's last one; a new
stream is accepted when its timestamp is at most one minute (6 000 000 units) behind the
receiver's own timestamp. The signature is checked *before* the stream's timestamp is updated
(as the C library's ``mavlink_signature_check`` does): pymavlink's own ``check_signature``
records the timestamp of a frame whose signature then fails, so one forged frame with a huge
timestamp would lock the real stream out. :class:`SignatureVerifier` does it in the safe order.

Key file (contract K1): the 32-byte secret as 64 hex characters and a newline, mode 0600;
readers strip surrounding whitespace and refuse anything else. Fingerprint: the first 16 hex
characters of SHA-256(secret).

Provisioning (:func:`provision`): ``SETUP_SIGNING`` (message 256: target, secret key, initial
timestamp; no acknowledgement exists) is how PX4 and ArduPilot receive a key. PX4 (main, 2026:
docs/en/mavlink/message_signing.md) accepts it on any link while no key is provisioned, needs it
signed with the current key to change or clear a key, refuses it while armed, stores the key on
the SD card and then signs everything it sends. ArduPilot (GCS_Signing.cpp) stores it in
FRAM/flash, refuses it while armed ("ERROR: Won't setup signing when armed"), signs every
channel's output and accepts unsigned only RADIO_STATUS/RADIO (and anything on SERIAL0/USB).
So the check that provisioning worked is that the vehicle's own messages now verify with the key.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
import stat
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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
    """Verifies signed MAVLink 2 frames with one secret and keeps the per-stream timestamps.

    :meth:`check` returns :data:`SIGNATURE_OK`, :data:`BAD_SIGNATURE`, :data:`REPLAYED` or
    :data:`STALE`. The stream's timestamp is updated only after the signature verified.
    Not thread-safe: one receiver thread per verifier.
    """

    _TS = struct.Struct("<IH")

    def __init__(self, secret_key: bytes, clock: Callable[[], float] = time.time) -> None:
        self._secret = bytes(secret_key)
        self._clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.last_timestamp = 0

    def local_timestamp(self) -> int:
        """Our timestamp: the wall clock's, or the newest verified one if that is later."""
        return max(signing_timestamp(self._clock()), self.last_timestamp)

    def check(self, frame: bytes | bytearray | memoryview, sysid: int, compid: int) -> str:
        if len(frame) < 12 + SIGNATURE_BLOCK_LEN:
            return BAD_SIGNATURE
        h = hashlib.sha256(self._secret)
        h.update(frame[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(frame[-6:])):
            return BAD_SIGNATURE
        link_id = frame[-13]
        lo, hi = self._TS.unpack_from(frame, len(frame) - 12)
        timestamp = lo | (hi << 32)
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None:
            if timestamp <= last:
                return REPLAYED
        elif timestamp + NEW_STREAM_MAX_AGE < self.local_timestamp():
            return STALE
        self.streams[key] = timestamp
        if timestamp > self.last_timestamp:
            self.last_timestamp = timestamp
        return SIGNATURE_OK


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


# --------------------------------------------------------------------------------------------
# Provisioning
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ProvisionResult:
    """The outcome of :func:`provision`: ``ok`` only when the vehicle now signs with the key."""

    ok: bool
    message: str
    sysid: int | None = None
    already: bool = False


def provision(url: str, secret: bytes, *, dialect: str = "common", timeout: float = 10.0,
              sysid: int | None = None, attempts: int = 3,
              progress: Callable[[str], None] | None = None) -> ProvisionResult:
    """Send ``SETUP_SIGNING`` with ``secret`` to the vehicle at ``url`` and check that it signs.

    Steps: open the link unsigned (it then accepts signed and unsigned frames without checking
    them), wait for the vehicle's heartbeat; refuse when it is armed (both autopilots refuse
    key changes in the air) or when it already signs with another key (a change would have to
    be signed with that key); send ``SETUP_SIGNING`` (initial timestamp: now) up to
    ``attempts`` times, then sign our own link with the key and wait for a heartbeat that
    verifies with it. Raises :class:`vehicles.link.LinkError` when the URL cannot be opened.
    """
    from vehicles.link import MavLink  # noqa: PLC0415 - link imports this module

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
        texts: list[str] = []
        link.add_listener(lambda m, t: texts.append(_text(m)) if m.get_type() == "STATUSTEXT"
                          else None)
        for attempt in range(attempts):
            say(f"sending SETUP_SIGNING (key {config.fingerprint}) to system {target}"
                + (f", attempt {attempt + 1}" if attempt else ""))
            msg = link.mav.setup_signing_encode(target, link.target_component, secret,
                                                signing_timestamp())
            before = link.observed_signing().signed
            link.send(msg)
            # wait until the vehicle's frames come signed (our link checks nothing yet): one
            # SETUP_SIGNING that arrived is enough, and a second one sent unsigned to a
            # vehicle that now signs would only be refused by it
            deadline = time.monotonic() + 1.0 / link.clock.speedup
            while time.monotonic() < deadline and link.observed_signing().signed <= before:
                time.sleep(0.02)
            refusal = next((t for t in texts if "signing" in t.lower()
                            and ("won't" in t.lower() or "fail" in t.lower())), None)
            if refusal:
                return ProvisionResult(False, f"system {target} refused the key: {refusal}",
                                       target)
            if link.observed_signing().signed > before:
                break
        say("checking that the vehicle now signs")
        link.set_signing(config)
        if _verifies(link, config, timeout=timeout):
            return ProvisionResult(True, f"system {target} now signs with key "
                                         f"{config.fingerprint}", target)
        seen = link.observed_signing()
        why = ("it still sends unsigned messages" if seen.unsigned_dropped
               else "its messages do not verify with this key" if seen.bad_signature_dropped
               else "nothing arrived from it")
        return ProvisionResult(False, f"system {target} did not start signing: {why}", target)
    finally:
        link.close()


def _verifies(link: Any, config: SigningConfig, timeout: float) -> bool:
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


def _text(msg: Any) -> str:
    text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
    return text.rstrip("\x00")


def unsigned_allowed(ids: Iterable[int]) -> frozenset[int]:
    """Helper for :attr:`SigningConfig.allow_unsigned`, e.g. ``unsigned_allowed([109])`` to
    accept a SiK radio's RADIO_STATUS (it comes from the radio's own system id, which the
    link ignores anyway)."""
    return frozenset(int(i) for i in ids)
