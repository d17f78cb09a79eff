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

import functools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Self

from pydantic import BeforeValidator, PlainValidator

if TYPE_CHECKING:
    from planning.trajectory import VehicleTrajectory

SCHEMA_PREFIX = "stlfleet"
STATUS_SCHEMA = "stlfleet.status/1"
EVENT_SCHEMA = "stlfleet.event/1"
PLAN_SCHEMA = "stlfleet.plan/1"

Vec3 = tuple[float, float, float]


from executor.bus.payload import (  # noqa: E402,F401 - the checks, re-exported
    _NUMPY_DEPTH_BYTES,
    MAX_ANY_PAYLOAD_BYTES,
    MAX_JSON_DEPTH,
    MAX_PAYLOAD_BYTES,
    BusMessageError,
    PayloadRejected,
    _depth_numpy,
    _parse_payload,
    check_payload,
    json_depth_exceeds,
)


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


# --------------------------------------------------------------------------- field types
# The fields are validated by pydantic (a TypeAdapter over each dataclass, built on first use):
# strict JSON types (no "1" for 1, no "yes" for true), ``null`` or absent optional fields as
# unknown, non-finite or out-of-float-range numbers as unknown (``None``; ``NaN`` inside a
# vector), integers within ±2^63. Measured by ``bench/bus_decode_bench.py``: cheaper than
# the hand-written reader it replaced (see docs/bus.md).


def _in_number(v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"expected a number, got {_short(v)}")
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range
        return None
    return x if math.isfinite(x) else None


def _in_coord(v: Any) -> float:
    x = _in_number(v)
    return math.nan if x is None else x


def _in_finite(v: Any) -> float:
    x = _in_number(v) if v is not None else None
    if x is None:
        raise ValueError(f"expected a finite number, got {_short(v)}")
    return x


def _in_int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int | float) or (
            isinstance(v, float) and not v.is_integer()):
        raise ValueError(f"expected an integer, got {_short(v)}")
    v = int(v)
    if not -_INT_LIMIT <= v <= _INT_LIMIT:
        raise ValueError("integer out of range (|x| > 2^63)")
    return v


def _in_bool(v: Any) -> bool:
    if v is None:
        return False
    if not isinstance(v, bool):
        raise ValueError(f"expected true/false, got {_short(v)}")
    return v


def _in_opt_bool(v: Any) -> bool | None:
    if v is not None and not isinstance(v, bool):
        raise ValueError(f"expected true/false/null, got {_short(v)}")
    return v


def _in_text(v: Any) -> str:
    if v is None:
        return ""
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {_short(v)}")
    return v


def _in_opt_text(v: Any) -> str | None:
    return None if v is None else _in_text(v)


def _in_required_text(v: Any) -> str:
    if v is None:
        raise ValueError("missing")
    return _in_text(v)


def _in_vec3(v: Any) -> Vec3:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise ValueError(f"expected [x, y, z], got {_short(v)}")
    return (_in_coord(v[0]), _in_coord(v[1]), _in_coord(v[2]))


def _in_required_vec3(v: Any) -> Vec3:
    if v is None:
        raise ValueError("missing")
    return _in_vec3(v)


def _in_floats(v: Any) -> list[float]:
    if not isinstance(v, list | tuple):
        raise ValueError("expected an array of numbers")
    try:
        return [_in_finite(c) for c in v]
    except ValueError:
        raise ValueError("expected an array of finite numbers") from None


def _in_vec3s(v: Any) -> list[Vec3]:
    if not isinstance(v, list | tuple):
        raise ValueError("expected an array of [x, y, z]")
    out: list[Vec3] = []
    for row in v:
        if not isinstance(row, list | tuple) or len(row) != 3:
            raise ValueError(f"expected an array of [x, y, z], got element {_short(row)}")
        try:
            out.append((_in_finite(row[0]), _in_finite(row[1]), _in_finite(row[2])))
        except ValueError:
            raise ValueError(f"expected finite numbers, got element {_short(row)}") from None
    return out


def _in_object(v: Any) -> Any:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise ValueError(f"expected an object, got {_short(v)}")
    return v


def _in_mapping(v: Any) -> dict[str, Any]:
    return dict(_in_object(v))


def _typed(fn: Any, t: Any) -> Any:
    """``t`` whose value is checked and converted by ``fn`` alone (pydantic adds nothing)."""
    return Annotated[t, PlainValidator(fn)]


Number = _typed(_in_number, float | None)
Coordinate = _typed(_in_coord, float)
Integer = _typed(_in_int, int)
Flag = _typed(_in_bool, bool)
OptFlag = _typed(_in_opt_bool, bool | None)
Text = _typed(_in_text, str)
OptText = _typed(_in_opt_text, str | None)
RequiredText = _typed(_in_required_text, str)
Vec3In = _typed(_in_required_vec3, Vec3)
Floats = _typed(_in_floats, list[float])
Vec3s = _typed(_in_vec3s, list[Vec3])
Data = _typed(_in_mapping, dict[str, Any])


def _child(cls: type) -> Any:
    """A nested message part: ``null`` or absent is the part's defaults."""
    return Annotated[cls, BeforeValidator(_in_object)]


@functools.cache
def _adapter(cls: type) -> Any:
    from pydantic import TypeAdapter

    return TypeAdapter(cls)


def _where(loc: tuple[Any, ...]) -> str:
    names = [str(x) for x in loc if isinstance(x, str)]
    index = "".join(f"[{x}]" for x in loc if isinstance(x, int))
    return ".".join(names) + (f" element {index}" if index else "")


# fields a constructor needs but a message may leave out (read as unknown / default)
_STATUS_OPTIONAL = {"t_mission": None, "mode": None, "armed": None, "signature": None}
_PLAN_OPTIONAL = {"reason": None, "splice_from": None, "mission_digest": None,
                  "signature": None}


def _validate(cls: type, data: Mapping[str, Any], schema: str,
              optional: Mapping[str, Any] | None = None) -> Any:
    """``cls`` from the JSON object ``data``; :class:`BusMessageError` naming the first bad
    field: ``stlfleet.status/1: field 'battery.voltage_v': expected a number, got 'x'``.
    ``optional``: values for the fields a message may omit."""
    from pydantic import ValidationError

    if not isinstance(data, Mapping):
        raise BusMessageError(f"{schema}: expected a JSON object, got {type(data).__name__}")
    if optional and not optional.keys() <= data.keys():
        data = {**optional, **data}
    try:
        return _adapter(cls).validate_python(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        problem = "missing" if err["type"] == "missing" else str(err["msg"])
        problem = problem.removeprefix("Value error, ")
        if problem.startswith(schema):  # a BusMessageError from __post_init__
            raise BusMessageError(problem) from None
        raise BusMessageError(f"{schema}: field '{_where(err['loc'])}': {problem}") from None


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

    voltage_v: Number = None
    current_a: Number = None
    remaining_pct: Number = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "voltage_v": _out_float(self.voltage_v),
            "current_a": _out_float(self.current_a),
            "remaining_pct": _out_float(self.remaining_pct),
        }



@dataclass
class LinkHealth:
    """MAVLink link to the vehicle as seen by the ground station that publishes its status.

    ``connected``: the link is up; ``heartbeat_age_s`` [s] since the vehicle's last
    HEARTBEAT; ``loss_pct`` [%] of MAVLink packets lost (sequence gaps); ``latency_s`` [s]
    round-trip time measured with TIMESYNC.
    """

    heartbeat_age_s: Number = None
    loss_pct: Number = None
    latency_s: Number = None
    connected: OptFlag = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "connected": self.connected,
            "heartbeat_age_s": _out_float(self.heartbeat_age_s),
            "loss_pct": _out_float(self.loss_pct),
            "latency_s": _out_float(self.latency_s),
        }



@dataclass
class Progress:
    """Mission progress: tasks completed out of assigned, the one under way and the next."""

    tasks_done: Integer = 0
    tasks_total: Integer = 0
    current_task: OptText = None
    next_task: OptText = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "tasks_done": int(self.tasks_done),
            "tasks_total": int(self.tasks_total),
            "current_task": self.current_task,
            "next_task": self.next_task,
        }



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

    vehicle: RequiredText
    t_mission: Number
    position: Vec3In
    velocity: Vec3In
    mode: Text
    armed: Flag
    yaw: Number = None
    battery: _child(Battery) = field(default_factory=Battery)
    link: _child(LinkHealth) = field(default_factory=LinkHealth)
    progress: _child(Progress) = field(default_factory=Progress)
    plan_version: Integer = 0
    landed: OptText = None
    wall_time: Number = None
    mission: Text = ""
    seq: Integer = 0
    station: Text = ""
    session: Text = ""
    #: from an onboard agent: its session-key signature (written only when set)
    signature: OptText = None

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
            **({"signature": self.signature} if self.signature is not None else {}),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> VehicleStatus:
        return _validate(cls, data, STATUS_SCHEMA, _STATUS_OPTIONAL)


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

    vehicle: RequiredText
    kind: RequiredText
    message: Text = ""
    severity: Text = Severity.INFO
    t_mission: Number = None
    data: Data = field(default_factory=dict)
    wall_time: Number = None
    mission: Text = ""
    seq: Integer = 0
    station: Text = ""
    session: Text = ""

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
        return _validate(cls, data, EVENT_SCHEMA)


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

    vehicle: RequiredText
    plan_version: Integer
    reason: Text
    t: Floats
    p: Vec3s
    v: Vec3s
    a: Vec3s
    yaw: Floats
    t_mission: Number = None
    wall_time: Number = None
    mission: Text = ""
    seq: Integer = 0
    station: Text = ""
    session: Text = ""
    #: to an onboard agent: fly these samples from this mission time on (a splice); ``None``:
    #: the whole trajectory (the initial plan)
    splice_from: Number = None
    #: to an onboard agent: :func:`executor.agent.protocol.mission_digest` of the mission the
    #: trajectory was planned for (an agent refuses a plan for another mission file)
    mission_digest: OptText = None
    #: to an onboard agent: the ground station's session-key signature
    #: (:mod:`executor.agent.auth`); ``None``: unsigned
    signature: OptText = None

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
            "splice_from": _out_float(self.splice_from),
            "mission_digest": self.mission_digest,
            "signature": self.signature,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrajectoryMessage:
        return _validate(cls, data, PLAN_SCHEMA, _PLAN_OPTIONAL)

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


# --------------------------------------------------------------------------- onboard agents
# carried as the ``data`` of events (kinds below) between a ground station and its onboard
# agents (``executor agent``, docs/agents.md), validated like the messages themselves

GROUND_HEARTBEAT = "ground_heartbeat"
PLAN_ACK = "plan_ack"


@dataclass
class GroundHeartbeat:
    """``data`` of a ``ground_heartbeat`` event on ``stlfleet/<mission>/fleet.all/events``,
    sent by the ground station a few times a second: ``sent_wall`` [s, Unix] when it was
    sent (the agent's clock skew is its receive time minus this), ``mission_start_wall`` [s,
    Unix] the wall time of mission time 0 (``None`` until the fleet is ready), ``speedup`` K
    (mission seconds per wall second), ``plan_versions`` the plan version each vehicle is
    meant to fly, ``boot`` a random id per ground-station process (a new one: the station
    was restarted), ``land`` the station asks every agent to land now (a fleet that cannot
    start, the operator's interrupt)."""

    sent_wall: _typed(_in_finite, float)
    speedup: _typed(_in_finite, float) = 1.0
    mission_start_wall: Number = None
    plan_versions: Data = field(default_factory=dict)
    boot: Text = ""
    land: Flag = False

    def to_dict(self) -> dict[str, Any]:
        return {"sent_wall": float(self.sent_wall), "speedup": float(self.speedup),
                "mission_start_wall": _out_float(self.mission_start_wall),
                "plan_versions": {str(k): int(v) for k, v in self.plan_versions.items()},
                "boot": self.boot, "land": bool(self.land)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GroundHeartbeat:
        hb = _validate(cls, data, f"{EVENT_SCHEMA} {GROUND_HEARTBEAT}")
        if not hb.speedup > 0:
            raise BusMessageError(f"{EVENT_SCHEMA} {GROUND_HEARTBEAT}: field 'speedup': "
                                  "must be positive")
        return hb


@dataclass
class PlanAck:
    """``data`` of a ``plan_ack`` event on ``stlfleet/<mission>/<vehicle>/events``: the agent
    of ``vehicle`` took (``accepted``) or refused plan ``plan_version`` (``reason``), to fly
    from mission time ``from_k``·Ts on (``None``: not flown)."""

    plan_version: Integer
    accepted: Flag
    reason: Text = ""
    from_k: _typed(lambda v: None if v is None else _in_int(v), int | None) = None

    def to_dict(self) -> dict[str, Any]:
        return {"plan_version": int(self.plan_version), "accepted": bool(self.accepted),
                "reason": self.reason, "from_k": self.from_k}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PlanAck:
        return _validate(cls, data, f"{EVENT_SCHEMA} {PLAN_ACK}")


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
