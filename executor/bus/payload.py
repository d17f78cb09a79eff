"""Checks every bus payload passes before it is decoded: size per kind, UTF-8, nesting depth
(counted without parsing, linear time), then strict JSON (``NaN``/``Infinity`` tokens and
integers of more than 4300 digits refused). Failures are :class:`PayloadRejected` with a
``reason`` the bus counts drops under; never another exception."""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Mapping
from typing import Any


class BusMessageError(ValueError):
    """Not a valid stlfleet bus message; ``str()`` is one line naming the field."""


class PayloadRejected(BusMessageError):
    """A payload refused before it was decoded; ``reason`` is ``size``, ``depth``, ``utf8``
    or ``json`` (the names :attr:`executor.bus.bus.Bus.dropped` counts under)."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


# Limits applied to every payload BEFORE it is decoded (issue #11 §2). A status is ~0.5 kB and
# a 261-sample plan ~45 kB; the plan limit allows ~45 000 samples (37 min at Ts = 0.05 s).
MAX_PAYLOAD_BYTES: dict[str, int] = {
    "status": 64 * 1024,
    "events": 64 * 1024,
    "plan": 8 * 1024 * 1024,
}
MAX_ANY_PAYLOAD_BYTES = max(MAX_PAYLOAD_BYTES.values())
# Deepest nesting of arrays/objects accepted; our schemas need 3 (plan rows), events' free-form
# ``data`` gets the rest. json.loads recurses once per level: 200 000 levels raise RecursionError.
MAX_JSON_DEPTH = 32

_JSON_STRING_RE = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKET_RE = re.compile(r"[^\[\]{}]+")
_BRACKET_STEP = {"[": 1, "{": 1, "]": -1, "}": -1}


def json_depth_exceeds(text: str | bytes, limit: int = MAX_JSON_DEPTH) -> bool:
    """Whether JSON ``text`` nests arrays/objects deeper than ``limit`` (without parsing it).

    Brackets inside strings do not count. Linear time, no recursion: a cheap count first (no
    more opening brackets than ``limit``: cannot be deeper), else strings are cut out and the
    running sum of +1 per ``[``/``{`` and -1 per ``]``/``}`` is compared with ``limit``. For
    any text ``json.loads`` accepts this is its exact nesting depth; for text it refuses, it is
    at least the depth ``json.loads`` reaches before it fails.
    """
    if isinstance(text, str):
        if text.count("[") + text.count("{") <= limit:
            return False
        if len(text) > _NUMPY_DEPTH_BYTES:
            depth = _depth_numpy(text.encode("utf-8", "surrogatepass"))
            if depth is not None:
                return depth > limit
    else:
        if text.count(b"[") + text.count(b"{") <= limit:
            return False
        if len(text) > _NUMPY_DEPTH_BYTES:
            depth = _depth_numpy(bytes(text))
            if depth is not None:
                return depth > limit
        text = bytes(text).decode("utf-8", "replace")
    if '"' in text:
        text = _JSON_STRING_RE.sub("", text)
    brackets = _NOT_BRACKET_RE.sub("", text)
    if len(brackets) <= limit:
        return False
    return max(itertools.accumulate(map(_BRACKET_STEP.__getitem__, brackets))) > limit


_NUMPY_DEPTH_BYTES = 256 * 1024  # above this, the vectorised scan (numpy, imported lazily)
_STEP_TABLE = bytes(1 if c in b"[{" else 255 if c in b"]}" else 0 for c in range(256))


def _depth_numpy(raw: bytes) -> int | None:
    """Maximum bracket nesting of UTF-8 JSON ``raw`` outside strings, vectorised (None if
    numpy is missing). Escaped backslashes and quotes are removed first, so the quote parity
    says exactly which bytes lie inside strings (UTF-8 never encodes ``"[]{}\\`` inside a
    multi-byte character)."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a project dependency
        return None
    raw = raw.replace(b"\\\\", b"").replace(b'\\"', b"")
    if not raw:
        return 0
    steps = np.frombuffer(raw.translate(_STEP_TABLE), dtype=np.int8)
    if b'"' in raw:  # zero the steps inside strings (odd running count of quotes)
        quotes = (np.frombuffer(raw, dtype=np.uint8) == ord('"')).view(np.uint8)
        inside = np.bitwise_xor.accumulate(quotes)
        steps = steps * (1 - inside).view(np.int8)
    return int(np.cumsum(steps, dtype=np.int32).max())


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def check_payload(payload: str | bytes | bytearray | memoryview, *,
                  max_bytes: int = MAX_ANY_PAYLOAD_BYTES,
                  max_depth: int = MAX_JSON_DEPTH) -> str:
    """The payload as text if it may be decoded: at most ``max_bytes`` (UTF-8), valid UTF-8,
    nested at most ``max_depth`` deep; else :class:`PayloadRejected` naming the reason."""
    size = len(payload.encode("utf-8", "surrogatepass")) if isinstance(payload, str) \
        else len(payload)
    if size > max_bytes:
        raise PayloadRejected("size", f"bus message: {size} bytes, more than the {max_bytes} "
                                      "allowed")
    if isinstance(payload, str):
        text = payload
    else:
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PayloadRejected("utf8", f"bus message: not UTF-8 ({exc.reason} at byte "
                                          f"{exc.start})") from None
    big = not isinstance(payload, str) and size > _NUMPY_DEPTH_BYTES
    if json_depth_exceeds(bytes(payload) if big else text, max_depth):
        raise PayloadRejected("depth", f"bus message: JSON nested deeper than {max_depth} "
                                       "levels")
    return text


def _parse_payload(payload: str | bytes | bytearray | Mapping[str, Any], *,
                   max_bytes: int = MAX_ANY_PAYLOAD_BYTES) -> Mapping[str, Any]:
    if isinstance(payload, Mapping):
        return payload
    text = check_payload(payload, max_bytes=max_bytes)
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
    except RecursionError:  # pragma: no cover - check_payload bounds the depth
        raise PayloadRejected("depth", "bus message: JSON nested too deep") from None
    except ValueError as exc:  # JSONDecodeError, NaN/Infinity, integers of > 4300 digits
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PayloadRejected("json", f"bus message: not JSON ({text})") from None
    if not isinstance(data, dict):
        raise BusMessageError(f"bus message: expected a JSON object, got {type(data).__name__}")
    return data
