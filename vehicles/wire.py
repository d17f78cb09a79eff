"""MAVLink framing: split bytes into frames and read their headers without decoding them.

The link looks at every frame before pymavlink decodes it (the decode is the expensive part):
who sent it (system, component), which message, signed or not, and whether its CRC is right.
That is what lets it drop a spoofed or unsigned frame, or a flood of junk, for the price of a
few byte reads.

Frame layout (mavlink.io/en/guide/serialization.html)::

    v2: 0xFD len incompat compat seq sysid compid msgid(3, LE) payload(len) crc(2) [sig(13)]
    v1: 0xFE len seq sysid compid msgid payload(len) crc(2)

CRC-16/MCRF4XX over everything after the magic byte up to the payload's end, plus the message's
CRC_EXTRA byte. Datagrams (UDP) carry whole frames, possibly several (PX4 bundles them), so
:func:`split_datagram` stops at the first byte that is not a frame start; byte streams (TCP,
serial) need :class:`StreamFramer`, which resynchronises on a bad CRC.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

from pymavlink.dialects.v20.common import mavlink_map as _common_map

try:  # pymavlink uses fastcrc when available; so do we
    import fastcrc

    _mcrf4xx = fastcrc.crc16.mcrf4xx
except Exception:  # noqa: BLE001 - optional accelerator
    _mcrf4xx = None

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
MAX_FRAME = 10 + 255 + 2 + SIGNATURE_LEN  # 280 bytes


class FrameHeader(NamedTuple):
    sysid: int
    compid: int
    msgid: int
    seq: int
    signed: bool
    version: int  # 1 or 2


def frame_length(buf: bytes | bytearray | memoryview, i: int = 0) -> int:
    """Length of the frame starting at ``buf[i]`` (0: not a frame start, or too short to say)."""
    n = len(buf) - i
    if n < 3:
        return 0
    magic = buf[i]
    if magic == MAGIC_V2:
        return 12 + buf[i + 1] + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
    if magic == MAGIC_V1:
        return 8 + buf[i + 1]
    return 0


def header(frame: bytes | bytearray | memoryview) -> FrameHeader:
    """The header fields of one complete frame."""
    if frame[0] == MAGIC_V2:
        return FrameHeader(frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16,
                           frame[4], bool(frame[2] & IFLAG_SIGNED), 2)
    return FrameHeader(frame[3], frame[4], frame[5], frame[2], False, 1)


def split_datagram(data: bytes) -> list[bytes]:
    """The complete frames of one datagram, in order; stops at the first byte that does not
    start a frame, or at a truncated frame (the rest of a datagram is then junk)."""
    frames: list[bytes] = []
    i = 0
    end = len(data)
    while i < end:
        n = frame_length(data, i)
        if n == 0 or i + n > end:
            break
        frames.append(data[i:i + n])
        i += n
    return frames


def crc_ok(frame: bytes | bytearray, crc_extras: Mapping[int, int]) -> bool | None:
    """True/False: the frame's CRC is right/wrong; None: unknown message (no CRC_EXTRA)."""
    h = header(frame)
    extra = crc_extras.get(h.msgid)
    if extra is None:
        return None
    end = len(frame) - 2 - (SIGNATURE_LEN if h.signed else 0)
    if end < 1:
        return False
    got = frame[end] | frame[end + 1] << 8
    return x25(bytes(frame[1:end]) + bytes((extra,))) == got


def x25(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
    return crc


def crc_extras(mavlink_map: Mapping[int, object] | None = None) -> dict[int, int]:
    """Message id -> CRC_EXTRA for a pymavlink dialect's ``mavlink_map`` (``common`` default)."""
    source = _common_map if mavlink_map is None else mavlink_map
    return {mid: int(cls.crc_extra) for mid, cls in source.items()}  # type: ignore[attr-defined]


class StreamFramer:
    """Frames from a byte stream (TCP, serial): feed bytes, get complete frames.

    A candidate frame whose CRC fails is not a frame: skip its first byte and look for the next
    magic byte (the standard resynchronisation). Frames of unknown message ids pass (their CRC
    cannot be checked). At most ``max_buffer`` bytes are kept while waiting for a frame's end.
    """

    def __init__(self, crc_extras_map: Mapping[int, int], max_buffer: int = 65536) -> None:
        self._extras = crc_extras_map
        self._buf = bytearray()
        self._max = max_buffer
        self.junk_bytes = 0

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        frames: list[bytes] = []
        i = 0
        n_buf = len(buf)
        while i < n_buf:
            magic = buf[i]
            if magic != MAGIC_V2 and magic != MAGIC_V1:
                j_v2 = buf.find(MAGIC_V2, i)
                j_v1 = buf.find(MAGIC_V1, i)
                candidates = [j for j in (j_v2, j_v1) if j >= 0]
                j = min(candidates) if candidates else n_buf
                self.junk_bytes += j - i
                i = j
                continue
            n = frame_length(buf, i)
            if n == 0 or i + n > n_buf:
                break  # wait for more bytes
            frame = bytes(buf[i:i + n])
            if crc_ok(frame, self._extras) is False:
                self.junk_bytes += 1
                i += 1
                continue
            frames.append(frame)
            i += n
        del buf[:i]
        if len(buf) > self._max:
            self.junk_bytes += len(buf)
            buf.clear()
        return frames
