"""The MAVLink parameter protocol, client side: read by name, set with confirmation.

Protocol (mavlink.io/en/services/parameter.html): ``PARAM_REQUEST_READ`` (target, 16-char
name, index −1) is answered by ``PARAM_VALUE`` (name, value, type, count, index); ``PARAM_SET``
(target, name, value, type) is answered by a ``PARAM_VALUE`` with the value the vehicle now
holds (the new one, or the old one when it refused). Neither is acknowledged otherwise, so a
missing answer is re-requested (``retries``) after ``timeout`` s.

The value travels in a float field whatever its type, in one of two encodings that the
autopilot announces in ``AUTOPILOT_VERSION.capabilities``:

* ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` (PX4): an integer's bytes are copied into
  the float's bytes (the C union ``mavlink_param_union_t``), so INT32 1 arrives as 1.4e-45;
* ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST`` (ArduPilot): the integer is converted,
  ``(float)1 == 1.0``.

Caveat of the bytewise encoding in CPython ≤ 3.11: an integer whose bits form a signalling NaN
(0x7F800001–0x7FBFFFFF, i.e. ≥ 2 139 095 041) cannot survive the float round trip; no flight
parameter comes near.
"""

from __future__ import annotations

import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehicles.link import MavLink, mavlink

log = logging.getLogger(__name__)

BYTEWISE = "bytewise"
C_CAST = "c_cast"

CAP_BYTEWISE = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
CAP_C_CAST = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
# struct formats of the integer types inside the 4 bytes of the union
_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
_INT_RANGES = {t: (0, 255) if f == "<B" else (-128, 127) if f == "<b" else
               (0, 65535) if f == "<H" else (-32768, 32767) if f == "<h" else
               (0, 2**32 - 1) if f == "<I" else (-2**31, 2**31 - 1)
               for t, f in _INT_FORMATS.items()}


class ParamError(RuntimeError):
    """A parameter that could not be read or set; one line naming it."""


def encoding_from_capabilities(capabilities: int | None, default: str) -> str:
    """The value encoding an ``AUTOPILOT_VERSION.capabilities`` announces (``default`` when
    it announces neither, or is unknown)."""
    if capabilities is None:
        return default
    if capabilities & CAP_BYTEWISE:
        return BYTEWISE
    if capabilities & CAP_C_CAST:
        return C_CAST
    return default


def decode_value(wire_value: float, param_type: int, encoding: str) -> float | int:
    """The parameter's value from ``PARAM_VALUE.param_value`` and ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        # REAL32 (and the 64-bit types, which do not fit anyway): the shortest decimal that is
        # the same float32, as a GCS shows it (0.8, not 0.800000011920929)
        return real32(wire_value)
    if encoding == BYTEWISE:
        raw = struct.pack("<f", wire_value)
        return int(struct.unpack_from(fmt, raw)[0])
    if not math.isfinite(wire_value):
        raise ParamError(f"integer parameter arrived as {wire_value}")
    return int(round(wire_value))


def real32(value: float) -> float:
    """``value`` as the shortest decimal with the same float32 (what a REAL32 parameter set to
    0.8 reads back as: 0.8, not 0.800000011920929)."""
    return float(str(np.float32(value)))


def encode_value(value: float, param_type: int, encoding: str) -> float:
    """``PARAM_SET.param_value`` for ``value`` of ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    ivalue = int(round(value))
    lo, hi = _INT_RANGES[param_type]
    if not lo <= ivalue <= hi:
        raise ParamError(f"{value} does not fit its integer type")
    if encoding == BYTEWISE:
        raw = struct.pack(fmt, ivalue).ljust(4, b"\x00")
        return float(struct.unpack("<f", raw)[0])
    return float(ivalue)


@dataclass(frozen=True)
class ParamValue:
    name: str
    value: float | int
    param_type: int
    index: int
    count: int


class ParamClient:
    """Reads and sets one vehicle's parameters by name over ``link`` (thread-safe).

    ``encoding`` is :data:`BYTEWISE` or :data:`C_CAST` (see the module docstring); the types
    of the parameters read are remembered for :meth:`set`.
    """

    def __init__(self, link: MavLink, name: str = "", encoding: str = BYTEWISE) -> None:
        self.link = link
        self.name = name or link.name
        self.encoding = encoding
        self.types: dict[str, int] = {}
        self.values: dict[str, float | int] = {}
        self._lock = threading.Lock()  # one exchange at a time
        self._queue: queue.SimpleQueue[Any] | None = None
        link.add_listener(self._on_message)

    def _on_message(self, msg: Any, now: float) -> None:
        if msg.get_type() != "PARAM_VALUE":
            return
        q = self._queue
        if q is not None:
            q.put(msg)

    def close(self) -> None:
        self.link.remove_listener(self._on_message)

    # ---- reading -----------------------------------------------------------------------------
    def read(self, names: Sequence[str] | Iterable[str], *, timeout: float = 1.0,
             retries: int = 3) -> dict[str, float | int]:
        """Read ``names``; raises :class:`ParamError` naming those that never arrived."""
        wanted = list(dict.fromkeys(names))
        got = self.read_available(wanted, timeout=timeout, retries=retries)
        missing = [n for n in wanted if n not in got]
        if missing:
            raise ParamError(f"{self.name}: no PARAM_VALUE for {', '.join(missing)} after "
                             f"{max(1, retries)} requests (unknown parameter, or no answer)")
        return got

    def read_available(self, names: Sequence[str] | Iterable[str], *, timeout: float = 1.0,
                       retries: int = 3) -> dict[str, float | int]:
        """Read ``names``; those that never arrived (an unknown parameter) are left out."""
        wanted = list(dict.fromkeys(names))
        for n in wanted:
            _check_name(n)
        got: dict[str, ParamValue] = {}
        with self._lock:
            self._queue = queue.SimpleQueue()
            try:
                for attempt in range(max(1, retries)):
                    missing = [n for n in wanted if n not in got]
                    if not missing:
                        break
                    if attempt:
                        log.info("%s: re-requesting %s (attempt %d)", self.name,
                                 ", ".join(missing), attempt + 1)
                    for n in missing:
                        self._request(n)
                    self._collect(got, set(missing), timeout)
            finally:
                self._queue = None
        return {n: got[n].value for n in wanted if n in got}

    def _request(self, name: str) -> None:
        link = self.link
        link.send(link.mav.param_request_read_encode(
            link.target_system or 1, link.target_component, name.encode("ascii"), -1))

    def _collect(self, got: dict[str, ParamValue], wanted: set[str], timeout: float) -> None:
        q = self._queue
        assert q is not None
        deadline = time.monotonic() + timeout / self.link.clock.speedup
        while wanted - set(got):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                msg = q.get(timeout=remaining)
            except queue.Empty:
                return
            value = self._decode(msg)
            if value is not None and value.name in wanted:
                got[value.name] = value

    def _decode(self, msg: Any) -> ParamValue | None:
        pid = msg.param_id
        name = (pid.decode("ascii", "replace") if isinstance(pid, bytes | bytearray)
                else str(pid)).rstrip("\x00")
        try:
            value = decode_value(msg.param_value, msg.param_type, self.encoding)
        except ParamError as exc:
            log.warning("%s: %s: %s", self.name, name, exc)
            return None
        self.types[name] = msg.param_type
        self.values[name] = value
        return ParamValue(name, value, msg.param_type, msg.param_index, msg.param_count)

    # ---- setting -----------------------------------------------------------------------------
    def set(self, name: str, value: float, *, param_type: int | None = None,
            timeout: float = 1.0, retries: int = 3, tolerance: float = 1e-6) -> float | int:
        """Set ``name`` to ``value`` and wait for the ``PARAM_VALUE`` that confirms it.

        The type is the one read before (read first when unknown, or give ``param_type``).
        Raises :class:`ParamError` when no answer comes, or the vehicle keeps another value
        (it refused or clamped the new one). Returns the confirmed value.
        """
        _check_name(name)
        if not math.isfinite(value):
            raise ParamError(f"{self.name}: {name}: {value} is not a finite value")
        ptype = param_type if param_type is not None else self.types.get(name)
        if ptype is None:
            self.read([name], timeout=timeout, retries=retries)
            ptype = self.types[name]
        try:
            wire_value = encode_value(value, ptype, self.encoding)
        except ParamError as exc:
            raise ParamError(f"{self.name}: {name}: {exc}") from None
        link = self.link
        last: ParamValue | None = None
        with self._lock:
            self._queue = queue.SimpleQueue()
            try:
                for _ in range(max(1, retries)):
                    link.send(link.mav.param_set_encode(
                        link.target_system or 1, link.target_component, name.encode("ascii"),
                        wire_value, ptype))
                    got: dict[str, ParamValue] = {}
                    self._collect(got, {name}, timeout)
                    last = got.get(name)
                    if last is not None and _same(last.value, value, ptype, tolerance):
                        return last.value
            finally:
                self._queue = None
        if last is None:
            raise ParamError(f"{self.name}: no PARAM_VALUE confirming {name} = {value:g} after "
                             f"{max(1, retries)} attempts")
        raise ParamError(f"{self.name}: {name}: set {value:g}, the vehicle keeps "
                         f"{last.value:g} (refused or out of its range)")


def _same(got: float | int, want: float, ptype: int, tolerance: float) -> bool:
    if ptype in _INT_FORMATS:
        return int(got) == int(round(want))
    # REAL32: compare at float32 precision
    want32 = struct.unpack("<f", struct.pack("<f", want))[0]
    return abs(float(got) - want32) <= tolerance * max(1.0, abs(want32))


def _check_name(name: str) -> None:
    if not name or len(name) > 16 or not name.isascii():
        raise ParamError(f"{name!r} is not a parameter name (1-16 ASCII characters)")
