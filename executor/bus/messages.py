"""Versioned JSON messages of the stlfleet status bus (see ``docs/bus.md``).

Three message kinds travel on the bus, one per stream of key expressions:

- ``stlfleet.status/1`` on ``stlfleet/<mission>/<vehicle>/status`` — :class:`VehicleStatus`
- ``stlfleet.event/1`` on ``stlfleet/<mission>/<vehicle>/events`` — :class:`BusEvent`
- ``stlfleet.plan/1`` on ``stlfleet/<mission>/<vehicle>/plan`` — :class:`TrajectoryMessage`

Every payload is one UTF-8 JSON object whose ``schema`` field names the kind and the *major*
version. Within a major version fields are only ever added; readers ignore fields they do not
know and treat missing optional fields as unknown (``null``). A breaking change bumps the major
version (``.../2``) and readers refuse majors they do not know.

Frames and units follow the project conventions: the mission ENU frame (x east, y north, z up,
metres, origin the mission's geodetic origin), seconds, radians, ENU yaw (0 along +x,
counter-clockwise). Non-finite floats are written as ``null`` so that any JSON parser reads them.

Payloads are checked before they are decoded (:func:`check_payload`): at most
:data:`MAX_PAYLOAD_BYTES` per kind, valid UTF-8, nested at most :data:`MAX_JSON_DEPTH` deep;
``NaN``/``Infinity`` tokens and integers beyond 2^63 are refused. Every failure is a
:class:`BusMessageError` (one line), never another exception.

This module is pure Python (no zenoh, no numpy at import) so other programs can reuse it.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar, Self

if TYPE_CHECKING:
    from planning.trajectory import VehicleTrajectory

SCHEMA_PREFIX = "stlfleet"
STATUS_SCHEMA = "stlfleet.status/1"
EVENT_SCHEMA = "stlfleet.event/1"
PLAN_SCHEMA = "stlfleet.plan/1"

Vec3 = tuple[float, float, float]


class BusMessageError(ValueError):
    """Not a valid stlfleet bus message; ``str()`` is one line naming the field."""


class EventKind(StrEnum):
    """Core event kinds. The set is open: readers must accept kinds they do not know."""

    MODE_CHANGE = "mode_change"
    ARMED = "armed"
    DISARMED = "disarmed"
    TAKEOFF = "takeoff"
    LANDED = "landed"
    FAILSAFE = "failsafe"
    REPLAN = "replan"
    PLAN_ACCEPTED = "plan_accepted"
    TASK_DONE = "task_done"
    LINK_LOST = "link_lost"
    LINK_RESTORED = "link_restored"
    VEHICLE_LOST = "vehicle_lost"
    MISSION_STARTED = "mission_started"
    MISSION_DONE = "mission_done"
    INFO = "info"


class Severity(StrEnum):
    """How much an event matters to an operator."""

    INFO = "info"
    WARNING = "warning"
    ERROR = "error"
    CRITICAL = "critical"


# --------------------------------------------------------------------------- field helpers


def _out_float(x: float | None) -> float | None:
    """Float for JSON: ``None`` stays ``None``, non-finite becomes ``None``."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _out_vec3(v: Iterable[float]) -> list[float | None]:
    return [_out_float(c) for c in v]


_INT_LIMIT = 2**63


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (error messages stay one short line)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Reader:
    """Typed, field-naming access to a decoded JSON object."""

    def __init__(self, data: Mapping[str, Any], where: str) -> None:
        if not isinstance(data, Mapping):
            raise BusMessageError(f"{where}: expected a JSON object, got {type(data).__name__}")
        self.data = data
        self.where = where

    def _fail(self, key: str, problem: str) -> BusMessageError:
        return BusMessageError(f"{self.where}: field '{key}': {problem}")

    def _get(self, key: str, required: bool) -> Any:
        if key not in self.data or self.data[key] is None:
            if required:
                raise self._fail(key, "missing")
            return None
        return self.data[key]

    def text(self, key: str, *, required: bool = True, default: str | None = None) -> Any:
        value = self._get(key, required)
        if value is None:
            return default
        if not isinstance(value, str):
            raise self._fail(key, f"expected a string, got {_short(value)}")
        return value

    def integer(self, key: str, *, required: bool = True, default: int | None = None) -> Any:
        value = self._get(key, required)
        if value is None:
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise self._fail(key, f"expected an integer, got {_short(value)}")
        if not -_INT_LIMIT <= value <= _INT_LIMIT:
            raise self._fail(key, "integer out of range (|x| > 2^63)")
        return value

    def boolean(self, key: str, *, required: bool = True, default: bool = False) -> bool:
        value = self._get(key, required)
        if value is None:
            return default
        if not isinstance(value, bool):
            raise self._fail(key, f"expected true/false, got {_short(value)}")
        return value

    def number(self, key: str, *, required: bool = False) -> float | None:
        """A float; ``null`` (or absent, if optional) is ``None``."""
        if key not in self.data and required:
            raise self._fail(key, "missing")
        value = self.data.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self._fail(key, f"expected a number, got {_short(value)}")
        try:
            x = float(value)
        except OverflowError:  # an integer beyond float range
            return None
        return x if math.isfinite(x) else None

    def vec3(self, key: str) -> Vec3:
        value = self._get(key, True)
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise self._fail(key, f"expected [x, y, z], got {_short(value)}")
        out = []
        for c in value:
            if c is None:
                out.append(math.nan)
            elif isinstance(c, bool) or not isinstance(c, int | float):
                raise self._fail(key, f"expected numbers, got {_short(value)}")
            else:
                f = _finite(c)
                out.append(math.nan if f is None else f)
        return (out[0], out[1], out[2])

    def child(self, key: str) -> _Reader:
        value = self.data.get(key)
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise self._fail(key, f"expected an object, got {_short(value)}")
        return _Reader(value, f"{self.where}: {key}")

    def mapping(self, key: str) -> dict[str, Any]:
        value = self.data.get(key)
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise self._fail(key, f"expected an object, got {_short(value)}")
        return dict(value)

    def floats(self, key: str) -> list[float]:
        value = self._get(key, True)
        if not isinstance(value, list):
            raise self._fail(key, "expected an array of numbers")
        out = [_finite(c) for c in value]
        if any(c is None for c in out):
            raise self._fail(key, "expected an array of finite numbers")
        return out  # type: ignore[return-value]

    def vec3s(self, key: str) -> list[Vec3]:
        value = self._get(key, True)
        if not isinstance(value, list):
            raise self._fail(key, "expected an array of [x, y, z]")
        out: list[Vec3] = []
        for row in value:
            if not isinstance(row, list) or len(row) != 3:
                raise self._fail(key, f"expected an array of [x, y, z], got element {_short(row)}")
            x, y, z = (_finite(c) for c in row)
            if x is None or y is None or z is None:
                raise self._fail(key, f"expected finite numbers, got element {_short(row)}")
            out.append((x, y, z))
        return out


def _finite(c: Any) -> float | None:
    """``float(c)`` if ``c`` is a finite JSON number, else ``None``."""
    if isinstance(c, bool) or not isinstance(c, int | float):
        return None
    try:
        c = float(c)
    except OverflowError:
        return None
    return c if math.isfinite(c) else None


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


def schema_major(schema: str) -> tuple[str, int]:
    """Split ``"stlfleet.status/1"`` into ``("stlfleet.status", 1)``; minor suffixes are ignored."""
    name, sep, version = schema.partition("/")
    if not sep or not name:
        raise BusMessageError(f"bus message: field 'schema': malformed {_short(schema)}")
    try:
        major = int(version.split(".")[0])
    except ValueError as exc:
        raise BusMessageError(f"bus message: field 'schema': malformed {_short(schema)}") from exc
    return name, major


def _check_schema(data: Mapping[str, Any], expected: str) -> None:
    schema = data.get("schema")
    if not isinstance(schema, str):
        raise BusMessageError(f"bus message: field 'schema': missing (expected {expected!r})")
    name, major = schema_major(schema)
    want_name, want_major = schema_major(expected)
    if name != want_name:
        raise BusMessageError(f"bus message: field 'schema': {_short(schema)} is not {want_name!r}")
    if major != want_major:
        raise BusMessageError(
            f"bus message: field 'schema': unsupported version {_short(schema)} (this reader knows "
            f"{expected!r})"
        )


def _dumps(data: dict[str, Any]) -> str:
    return json.dumps(data, separators=(",", ":"), allow_nan=False)


def _clean(obj: Any) -> Any:
    """Free-form ``data`` made JSON-safe: numpy values to Python, non-finite floats to ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, str | bytes):
        return _clean(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str | int | bool):
        return obj
    return str(obj)


class _Message:
    """Shared JSON plumbing: subclasses define ``SCHEMA``, ``to_dict`` and ``from_dict``."""

    SCHEMA: ClassVar[str]
    STREAM: ClassVar[str]  # key-expression stream: "status", "events" or "plan"

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Self:  # pragma: no cover - overridden
        raise NotImplementedError

    def to_json(self) -> str:
        """Compact JSON text of :meth:`to_dict` (non-finite floats as ``null``)."""
        return _dumps(self.to_dict())

    @classmethod
    def from_json(cls, payload: str | bytes | bytearray | Mapping[str, Any]) -> Self:
        """Parse and validate; raises :class:`BusMessageError` naming the bad field.

        Text or bytes are checked first (:func:`check_payload`, the limit of this kind)."""
        data = _parse_payload(payload, max_bytes=MAX_PAYLOAD_BYTES[cls.STREAM])
        _check_schema(data, cls.SCHEMA)
        return cls.from_dict(data)


# --------------------------------------------------------------------------- status


@dataclass
class Battery:
    """Battery: ``voltage_v`` [V], ``current_a`` [A, > 0 discharging], ``remaining_pct`` [%]."""

    voltage_v: float | None = None
    current_a: float | None = None
    remaining_pct: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "voltage_v": _out_float(self.voltage_v),
            "current_a": _out_float(self.current_a),
            "remaining_pct": _out_float(self.remaining_pct),
        }

    @classmethod
    def _read(cls, r: _Reader) -> Battery:
        return cls(r.number("voltage_v"), r.number("current_a"), r.number("remaining_pct"))


@dataclass
class LinkHealth:
    """MAVLink link to the vehicle as seen by the ground station that publishes its status.

    ``connected``: the link is up; ``heartbeat_age_s`` [s] since the vehicle's last
    HEARTBEAT; ``loss_pct`` [%] of MAVLink packets lost (sequence gaps); ``latency_s`` [s]
    round-trip time measured with TIMESYNC.
    """

    heartbeat_age_s: float | None = None
    loss_pct: float | None = None
    latency_s: float | None = None
    connected: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "connected": self.connected,
            "heartbeat_age_s": _out_float(self.heartbeat_age_s),
            "loss_pct": _out_float(self.loss_pct),
            "latency_s": _out_float(self.latency_s),
        }

    @classmethod
    def _read(cls, r: _Reader) -> LinkHealth:
        connected = r.data.get("connected")
        if connected is not None and not isinstance(connected, bool):
            raise r._fail("connected", f"expected true/false/null, got {_short(connected)}")
        return cls(r.number("heartbeat_age_s"), r.number("loss_pct"), r.number("latency_s"),
                   connected)


@dataclass
class Progress:
    """Mission progress: tasks completed out of assigned, the one under way and the next."""

    tasks_done: int = 0
    tasks_total: int = 0
    current_task: str | None = None
    next_task: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "tasks_done": int(self.tasks_done),
            "tasks_total": int(self.tasks_total),
            "current_task": self.current_task,
            "next_task": self.next_task,
        }

    @classmethod
    def _read(cls, r: _Reader) -> Progress:
        return cls(
            r.integer("tasks_done", required=False, default=0),
            r.integer("tasks_total", required=False, default=0),
            r.text("current_task", required=False),
            r.text("next_task", required=False),
        )


@dataclass
class VehicleStatus(_Message):
    """One vehicle's state, published at >= 5 Hz on ``stlfleet/<mission>/<vehicle>/status``.

    ``t_mission`` [s] is mission time (0 at mission start, ``None`` before it); ``wall_time``
    [s] is Unix time (UTC) at which the state was sampled. ``position`` [m] and ``velocity``
    [m/s] are in the mission ENU frame, ``yaw`` [rad] ENU. ``mode`` is the autopilot's flight
    mode name. ``plan_version`` is the version of the trajectory being flown (0: none).
    ``landed`` is the MAVLink landed state name (``ON_GROUND``, ``IN_AIR``, ``TAKEOFF``,
    ``LANDING``, ``UNDEFINED``) or ``None``. ``mission``, ``seq`` (per-stream counter from
    0), ``station`` (the publishing ground station's id) and ``session`` (its per-flight
    session id) are stamped by :class:`executor.bus.bus.Bus`.
    """

    SCHEMA: ClassVar[str] = STATUS_SCHEMA
    STREAM: ClassVar[str] = "status"

    vehicle: str
    t_mission: float | None
    position: Vec3
    velocity: Vec3
    mode: str
    armed: bool
    yaw: float | None = None
    battery: Battery = field(default_factory=Battery)
    link: LinkHealth = field(default_factory=LinkHealth)
    progress: Progress = field(default_factory=Progress)
    plan_version: int = 0
    landed: str | None = None
    wall_time: float | None = None
    mission: str = ""
    seq: int = 0
    station: str = ""
    session: str = ""

    @property
    def speed(self) -> float:
        """|v| [m/s]."""
        return math.sqrt(sum(c * c for c in self.velocity))

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": self.SCHEMA,
            "mission": self.mission,
            "vehicle": self.vehicle,
            "seq": int(self.seq),
            "station": self.station,
            "session": self.session,
            "t_mission": _out_float(self.t_mission),
            "wall_time": _out_float(self.wall_time),
            "position": _out_vec3(self.position),
            "velocity": _out_vec3(self.velocity),
            "yaw": _out_float(self.yaw),
            "mode": self.mode,
            "armed": bool(self.armed),
            "landed": self.landed,
            "battery": self.battery.to_dict(),
            "link": self.link.to_dict(),
            "progress": self.progress.to_dict(),
            "plan_version": int(self.plan_version),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> VehicleStatus:
        r = _Reader(data, STATUS_SCHEMA)
        return cls(
            vehicle=r.text("vehicle"),
            t_mission=r.number("t_mission"),
            position=r.vec3("position"),
            velocity=r.vec3("velocity"),
            mode=r.text("mode", required=False, default=""),
            armed=r.boolean("armed", required=False),
            yaw=r.number("yaw"),
            battery=Battery._read(r.child("battery")),
            link=LinkHealth._read(r.child("link")),
            progress=Progress._read(r.child("progress")),
            plan_version=r.integer("plan_version", required=False, default=0),
            landed=r.text("landed", required=False),
            wall_time=r.number("wall_time"),
            mission=r.text("mission", required=False, default=""),
            seq=r.integer("seq", required=False, default=0),
            station=r.text("station", required=False, default=""),
            session=r.text("session", required=False, default=""),
        )


# --------------------------------------------------------------------------- events


@dataclass
class BusEvent(_Message):
    """Something that happened to a vehicle, on ``stlfleet/<mission>/<vehicle>/events``.

    ``kind`` is one of :class:`EventKind` (open set), ``severity`` one of :class:`Severity`,
    ``message`` a human-readable line, ``data`` kind-specific details (JSON object), e.g.
    ``{"from": "HOLD", "to": "OFFBOARD"}`` for ``mode_change`` or ``{"plan_version": 3}``
    for ``replan``. ``mission``, ``seq``, ``station`` and ``session`` are stamped by the bus.
    """

    SCHEMA: ClassVar[str] = EVENT_SCHEMA
    STREAM: ClassVar[str] = "events"

    vehicle: str
    kind: str
    message: str = ""
    severity: str = Severity.INFO
    t_mission: float | None = None
    data: dict[str, Any] = field(default_factory=dict)
    wall_time: float | None = None
    mission: str = ""
    seq: int = 0
    station: str = ""
    session: str = ""

    def __post_init__(self) -> None:
        self.kind = str(self.kind)
        self.severity = str(self.severity)
        if self.severity not in {s.value for s in Severity}:
            raise BusMessageError(
                f"{EVENT_SCHEMA}: field 'severity': {_short(self.severity)} is not one of "
                f"{[s.value for s in Severity]}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": self.SCHEMA,
            "mission": self.mission,
            "vehicle": self.vehicle,
            "seq": int(self.seq),
            "station": self.station,
            "session": self.session,
            "t_mission": _out_float(self.t_mission),
            "wall_time": _out_float(self.wall_time),
            "kind": self.kind,
            "severity": self.severity,
            "message": self.message,
            "data": _clean(self.data),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BusEvent:
        r = _Reader(data, EVENT_SCHEMA)
        return cls(
            vehicle=r.text("vehicle"),
            kind=r.text("kind"),
            message=r.text("message", required=False, default=""),
            severity=r.text("severity", required=False, default=Severity.INFO.value),
            t_mission=r.number("t_mission"),
            data=r.mapping("data"),
            wall_time=r.number("wall_time"),
            mission=r.text("mission", required=False, default=""),
            seq=r.integer("seq", required=False, default=0),
            station=r.text("station", required=False, default=""),
            session=r.text("session", required=False, default=""),
        )


# --------------------------------------------------------------------------- plans


@dataclass
class TrajectoryMessage(_Message):
    """A new trajectory for one vehicle, on ``stlfleet/<mission>/<vehicle>/plan``.

    Samples k = 0..K-1: ``t`` [s, mission time], ``p`` [m], ``v`` [m/s], ``a`` [m/s²] as
    [x, y, z] rows in mission ENU, ``yaw`` [rad] ENU (paper §3.1). ``plan_version`` increases
    by one per accepted plan; ``reason`` says why it was made (``"initial"``, ``"replan: ..."``).
    ``mission``, ``seq``, ``station`` and ``session`` are stamped by the bus.
    """

    SCHEMA: ClassVar[str] = PLAN_SCHEMA
    STREAM: ClassVar[str] = "plan"

    vehicle: str
    plan_version: int
    reason: str
    t: list[float]
    p: list[Vec3]
    v: list[Vec3]
    a: list[Vec3]
    yaw: list[float]
    t_mission: float | None = None
    wall_time: float | None = None
    mission: str = ""
    seq: int = 0
    station: str = ""
    session: str = ""

    def __post_init__(self) -> None:
        k = len(self.t)
        for name in ("p", "v", "a", "yaw"):
            n = len(getattr(self, name))
            if n != k:
                raise BusMessageError(
                    f"{PLAN_SCHEMA}: field '{name}': {n} samples, 't' has {k}"
                )

    def __len__(self) -> int:
        return len(self.t)

    def to_dict(self) -> dict[str, Any]:
        def rows(name: str, values: Sequence[Sequence[float]]) -> list[list[float]]:
            out = [[float(c) for c in row] for row in values]
            if not all(math.isfinite(c) for row in out for c in row):
                raise BusMessageError(f"{PLAN_SCHEMA}: field '{name}': non-finite sample")
            return out

        def flat(name: str, values: Sequence[float]) -> list[float]:
            out = [float(c) for c in values]
            if not all(math.isfinite(c) for c in out):
                raise BusMessageError(f"{PLAN_SCHEMA}: field '{name}': non-finite sample")
            return out

        return {
            "schema": self.SCHEMA,
            "mission": self.mission,
            "vehicle": self.vehicle,
            "seq": int(self.seq),
            "station": self.station,
            "session": self.session,
            "t_mission": _out_float(self.t_mission),
            "wall_time": _out_float(self.wall_time),
            "plan_version": int(self.plan_version),
            "reason": self.reason,
            "t": flat("t", self.t),
            "p": rows("p", self.p),
            "v": rows("v", self.v),
            "a": rows("a", self.a),
            "yaw": flat("yaw", self.yaw),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrajectoryMessage:
        r = _Reader(data, PLAN_SCHEMA)
        return cls(
            vehicle=r.text("vehicle"),
            plan_version=r.integer("plan_version"),
            reason=r.text("reason", required=False, default=""),
            t=r.floats("t"),
            p=r.vec3s("p"),
            v=r.vec3s("v"),
            a=r.vec3s("a"),
            yaw=r.floats("yaw"),
            t_mission=r.number("t_mission"),
            wall_time=r.number("wall_time"),
            mission=r.text("mission", required=False, default=""),
            seq=r.integer("seq", required=False, default=0),
            station=r.text("station", required=False, default=""),
            session=r.text("session", required=False, default=""),
        )

    @classmethod
    def from_trajectory(
        cls, trajectory: VehicleTrajectory, plan_version: int, reason: str,
        t_mission: float | None = None,
    ) -> TrajectoryMessage:
        """Message for a :class:`planning.trajectory.VehicleTrajectory` (ENU samples)."""
        return cls(
            vehicle=trajectory.vehicle_id,
            plan_version=int(plan_version),
            reason=reason,
            t=[float(x) for x in trajectory.t],
            p=[(float(x), float(y), float(z)) for x, y, z in trajectory.p],
            v=[(float(x), float(y), float(z)) for x, y, z in trajectory.v],
            a=[(float(x), float(y), float(z)) for x, y, z in trajectory.a],
            yaw=[float(x) for x in trajectory.yaw],
            t_mission=t_mission,
        )

    def to_trajectory(self) -> VehicleTrajectory:
        """The samples as a :class:`planning.trajectory.VehicleTrajectory` (numpy arrays)."""
        from planning.trajectory import VehicleTrajectory

        return VehicleTrajectory(self.vehicle, self.t, self.p, self.v, self.a, self.yaw)


BusMessage = VehicleStatus | BusEvent | TrajectoryMessage

_BY_SCHEMA_NAME: dict[str, type[VehicleStatus] | type[BusEvent] | type[TrajectoryMessage]] = {
    schema_major(cls.SCHEMA)[0]: cls for cls in (VehicleStatus, BusEvent, TrajectoryMessage)
}


def decode(payload: str | bytes | bytearray | Mapping[str, Any]) -> BusMessage:
    """Decode any bus message, dispatching on its ``schema`` field."""
    data = _parse_payload(payload)
    schema = data.get("schema")
    if not isinstance(schema, str):
        raise BusMessageError("bus message: field 'schema': missing")
    cls = _BY_SCHEMA_NAME.get(schema_major(schema)[0])
    if cls is None:
        raise BusMessageError(f"bus message: field 'schema': unknown schema {_short(schema)}")
    return cls.from_json(data)
