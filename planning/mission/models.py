"""The mission's pydantic models (paper §3, §5.1) and the limits they enforce.

Every rule is listed in :mod:`planning.mission` and, generated from these models, in
docs/mission.md. Positions are ENU metres in the mission frame; angles radians, ENU yaw (0 = +x,
counter-clockwise); times seconds.
"""


from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Iterable
from typing import Annotated, Any, Literal
from urllib.parse import parse_qs, urlsplit

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

# ---- limits (see the module docstring) ---------------------------------------------------------
MAX_MISSION_BYTES = 1 << 20
MAX_YAML_DEPTH = 32
MAX_YAML_NODES = 200_000
MAX_VEHICLES = 100
MAX_ITEMS = 1000  # obstacles, targets, blades (each)
MAX_SIDES = 16  # per blade
MAX_DESCRIPTION = 10_000  # characters
MAX_COORDINATE = 100_000.0  # m from world.origin (ENU is a local frame)
MAX_LIMIT = 100.0  # m/s, m/s² per axis
MAX_DRAG_FEEDFORWARD = 5.0  # 1/s (PX4 SIH's default airframe: 1.0)
MAX_HOME_TOLERANCE = 10.0  # m
TS_MIN, TS_MAX = 0.01, 0.5  # s; TS_MAX excluded: PX4 needs setpoints at > 2 Hz
MAX_VEHICLE_SAMPLES = 2_000_000  # vehicles × (N + 1): ~180 MB of trajectory arrays
VEHICLE_ID_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"
ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
VEHICLE_URL_SCHEMES = ("udpin", "udp", "udpout", "tcp", "tcpin", "serial")
HEADING_MIN, HEADING_MAX = -math.pi, 2.0 * math.pi  # [−π, 2π): [−π, π] ∪ [0, 2π)
DEFAULT_YAW_RATE = math.radians(60.0)  # rad/s (measured on PX4 SIH: see Limits)
DEFAULT_YAW_ACCELERATION = math.radians(60.0)  # rad/s² (measured on PX4 SIH: see Limits)
MAX_YAW_RATE = 2.0 * math.pi  # rad/s: 360°/s (PX4's MPC_YAWRAUTO_MAX range ends there)
MAX_YAW_ACCELERATION = 4.0 * math.pi  # rad/s²: 720°/s² (ATC_ACCEL_Y_MAX's range)

# ---- the planner's memory, measured (tests/inputs/planner_memory.py, peak RSS of `plan`) ------
# Least-squares fit over 9 sizes of the wind-turbine scenario (131–1041 samples, 3–6 drones,
# 0–8 obstacles, 3–9 targets, with and without the blade), residuals ≤ 4 MiB:
#   peak ≈ 146 MiB + S·(21.4 KiB·V + 17.1 KiB·B + 3.2 KiB·P)
# S samples per drone (N + 1), V drones, B box predicates per sample (drones × obstacles plus, per
# target and blade side, its capable drones), P drone pairs. Constants rounded up.
PLANNER_BASE_BYTES = 150 << 20
PLANNER_BYTES_PER_VEHICLE_SAMPLE = 22 << 10
PLANNER_BYTES_PER_BOX_SAMPLE = 18 << 10
PLANNER_BYTES_PER_PAIR_SAMPLE = 4 << 10


class MissionError(ValueError):
    """A mission file that cannot be used; ``str()`` is one line: file, field path, problem."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = " ".join(str(problem).split())  # one line, whatever the cause said
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {self.problem}")


def _coordinate(value: float) -> float:
    if abs(value) > MAX_COORDINATE:
        raise ValueError(f"{value:g} m is more than {MAX_COORDINATE:g} m from world.origin "
                         "(ENU metres in a local frame)")
    return value


Coordinate = Annotated[float, AfterValidator(_coordinate)]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]
PositiveFloat = Annotated[float, Field(gt=0)]


def _check_id(value: str, pattern: str, what: str) -> str:
    if not re.fullmatch(pattern, value):
        longest = 32 if pattern == VEHICLE_ID_PATTERN else 64
        raise ValueError(f"{value!r} is not a valid {what}: use 1-{longest} letters, digits, "
                         "'_' or '-'")
    return value


def _thing_id(value: str) -> str:
    return _check_id(value, ID_PATTERN, "id")


ThingId = Annotated[str, AfterValidator(_thing_id)]


def _doc(text: str, unit: str | None = None, schema: dict[str, Any] | None = None,
         **kwargs: Any) -> Any:
    """A pydantic Field with its description and unit (docs/mission.md and the JSON Schema are
    generated from them: :mod:`planning.mission.doc`); ``schema``: JSON Schema keywords of a
    rule a validator checks (so editors see it too)."""
    extra = ({"unit": unit} if unit else {}) | (schema or {})
    return Field(description=text, json_schema_extra=extra or None, **kwargs)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Box(_Model):
    """Axis-aligned box {p : min <= p <= max} (ENU, metres)."""

    min: Vec3 = _doc("lowest corner [x, y, z] (ENU)", "m")
    max: Vec3 = _doc("highest corner [x, y, z] (ENU); above min on every axis", "m")

    @model_validator(mode="after")
    def _ordered(self) -> Box:
        for axis, (lo, hi) in enumerate(zip(self.min, self.max, strict=True)):
            if not lo < hi:
                raise ValueError(f"min[{axis}]={lo} must be below max[{axis}]={hi}")
        return self

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.min, dtype=float)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.max, dtype=float)

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo

    def contains(self, point: Iterable[float], margin: float = 0.0) -> bool:
        p = np.asarray(tuple(point), dtype=float)
        return bool(np.all(p >= self.lo + margin) and np.all(p <= self.hi - margin))

    def contains_box(self, other: Box) -> bool:
        return bool(np.all(other.lo >= self.lo) and np.all(other.hi <= self.hi))

    def signed_distance(self, point: Iterable[float]) -> float:
        """Positive inside (distance to the nearest face), negative outside (Euclidean gap)."""
        p = np.asarray(tuple(point), dtype=float)
        inside = np.minimum(p - self.lo, self.hi - p)
        if np.all(inside >= 0):
            return float(inside.min())
        gap = np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0)
        return -float(np.linalg.norm(gap))


class GeodeticOrigin(_Model):
    """WGS-84 origin of the mission's ENU frame (degrees, metres above the ellipsoid)."""

    lat: float = _doc("latitude (WGS-84)", "deg", ge=-90, le=90)
    lon: float = _doc("longitude (WGS-84)", "deg", ge=-180, le=180)
    alt: float = _doc("altitude above the WGS-84 ellipsoid", "m", ge=-1000, le=20000)


class World(_Model):
    origin: GeodeticOrigin = _doc("geodetic origin of the ENU frame (where x = y = z = 0)")
    workspace: Box = _doc("the box every drone must stay in (specification ws.<vehicle>)")


class Obstacle(Box):
    id: ThingId = _doc("obstacle id (unique in the mission; names obs.<vehicle> terms)")
    kind: Literal["tower", "nacelle", "hub", "blade", "other"] = _doc(
        "what the box stands for (drawing only)", default="other")


class Target(Box):
    """A pylon target area (eq. 3e): stay inside for ``dwell`` seconds (T_ins)."""

    id: ThingId = _doc("target id (unique; names the specification tr.<id>)")
    dwell: PositiveFloat = _doc("time T_ins to stay inside the box (eq. 3e); shorter than the "
                                "horizon", "s", default=1.0)
    heading: float | None = _doc("ENU yaw to face during the dwell, in [-π, 2π); none: free",
                                 "rad", default=None)
    requires: tuple[str, ...] = _doc("capabilities a drone needs to serve it", default=())

    @field_validator("heading")
    @classmethod
    def _radians(cls, value: float | None) -> float | None:
        if value is not None and not HEADING_MIN <= value < HEADING_MAX:
            hint = (f"; {value:g}° would be {math.radians(value):.4f}"
                    if abs(value) <= 360 else "")
            raise ValueError(f"{value:g} is not an angle in radians: ENU yaw in radians must be "
                             f"within [-π, π] or [0, 2π){hint}")
        return value


class BladeSide(_Model):
    """One side of a blade, swept at stand-off from its surface (eq. 3f).

    The surface of the side is the plane through ``surface_point`` with outward unit normal
    ``normal``; the distance of a point p to it is the length of its orthogonal projection,
    dist(p) = n·(p − s), positive on this side. ``coverage`` is the box the drone stays in
    during the sweep; ``leading_edge`` and ``rotor_shaft`` are the extreme points of the sweep.
    """

    id: ThingId = _doc("side id (unique; names the specification bla.<id>)")
    surface_point: Vec3 = _doc("a point of the side's surface plane", "m")
    normal: Vec3 = _doc("outward normal of the surface (normalised on reading)")
    coverage: Box = _doc("box the drone stays in during the sweep")
    leading_edge: Vec3 = _doc("one extreme point of the sweep, inside the coverage box", "m")
    rotor_shaft: Vec3 = _doc("the other extreme point of the sweep, inside the coverage box",
                             "m")

    @field_validator("normal")
    @classmethod
    def _unit(cls, value: Vec3) -> Vec3:
        n = np.asarray(value, dtype=float)
        norm = float(np.linalg.norm(n))
        if not norm >= 1e-9:
            raise ValueError("normal must be a non-zero vector")
        return tuple(float(c) for c in n / norm)  # type: ignore[return-value]

    def distance(self, point: Iterable[float]) -> float:
        p = np.asarray(tuple(point), dtype=float)
        return float(np.dot(np.asarray(self.normal), p - np.asarray(self.surface_point)))

    @property
    def heading_to_surface(self) -> float:
        """ENU yaw that faces the surface (looking along −n)."""
        return float(np.arctan2(-self.normal[1], -self.normal[0]))


class Blade(_Model):
    """A blade whose sides are swept between leading edge and rotor shaft (eq. 3f)."""

    id: ThingId = _doc("blade id (unique; one task: every side by one drone)")
    standoff: PositiveFloat = _doc("stand-off Γ_bla from the surface during a sweep", "m",
                                   default=2.5)
    margin: PositiveFloat = _doc("half-width ε of the stand-off band (Γ_bla ± ε)", "m",
                                 default=1.0)
    sweep_time: PositiveFloat = _doc("least duration T_bla of one side's sweep; shorter than the "
                                     "horizon", "s", default=1.5)
    requires: tuple[str, ...] = _doc("capabilities a drone needs to serve it", default=())
    sides: tuple[BladeSide, ...] = _doc("the sides swept (1 to 16)", min_length=1,
                                        max_length=MAX_SIDES)

    @property
    def band(self) -> tuple[float, float]:
        """The stand-off band (Γ_bla − ε, Γ_bla + ε)."""
        return (self.standoff - self.margin, self.standoff + self.margin)


class AxisLimits(_Model):
    """Per-axis bounds: ``min`` < 0 < ``max`` on each ENU axis (asymmetric allowed)."""

    min: Vec3 = _doc("lower bound per ENU axis, negative")
    max: Vec3 = _doc("upper bound per ENU axis, positive")

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: Any, handler: Any) -> dict[str, Any]:
        """The object, or the shorthands the validator accepts: one magnitude or three."""
        magnitude = {"type": "number", "exclusiveMinimum": 0, "maximum": MAX_LIMIT}
        return {"anyOf": [
            handler(core_schema),
            dict(magnitude, description="one magnitude: ±value on every axis"),
            {"type": "array", "items": magnitude, "minItems": 3, "maxItems": 3,
             "description": "three magnitudes: ±value per axis"}]}

    @model_validator(mode="before")
    @classmethod
    def _symmetric_shorthand(cls, data: Any) -> Any:
        if isinstance(data, bool):
            raise ValueError("give one magnitude, three per-axis magnitudes or {min, max}")
        if isinstance(data, int | float):
            data = [data, data, data]
        if isinstance(data, list | tuple):
            if len(data) != 3:
                raise ValueError("give one magnitude or three per-axis magnitudes")
            values = []
            for v in data:
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(f"{v!r} is not a number")
                if not math.isfinite(v):
                    raise ValueError(f"{v!r} is not a finite number")
                values.append(float(v))
            return {"min": [-v for v in values], "max": values}
        return data

    @model_validator(mode="after")
    def _signs(self) -> AxisLimits:
        for axis in range(3):
            if not self.min[axis] < 0:
                raise ValueError(f"min[{axis}]={self.min[axis]} must be negative")
            if not self.max[axis] > 0:
                raise ValueError(f"max[{axis}]={self.max[axis]} must be positive")
            if max(-self.min[axis], self.max[axis]) > MAX_LIMIT:
                raise ValueError(f"axis {axis}: {max(-self.min[axis], self.max[axis]):g} is "
                                 f"above {MAX_LIMIT:g} (m/s or m/s²)")
        return self

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.min, dtype=float)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.max, dtype=float)


def _yaw_bound(value: float | None, what: str, most: float, unit: str) -> float | None:
    if value is not None and value > most:
        hint = (f"; {value:g}°{unit[3:]} would be {math.radians(value):.4f} {unit}"
                if value <= math.degrees(most) else "")
        raise ValueError(f"{value:g} {unit} is above the {most:.4f} {unit} a {what} may have "
                         f"({math.degrees(most):.0f}°{unit[3:]}): give radians{hint}")
    return value


class Limits(_Model):
    """Velocity (m/s) and acceleration (m/s²) bounds of a drone (eq. 5 constraints), and the
    bounds of its heading profile: yaw rate |ψ̇| (rad/s) and yaw acceleration |ψ̈| (rad/s²).

    The yaw defaults, 60°/s and 60°/s², are what stock PX4 SIH follows within a few degrees:
    in offboard PX4 takes the yaw rate as feed-forward (``MPC_YAWRAUTO_*`` do not apply), but
    its yaw-rate loop is slow and its yaw torque small (SIH: τ ≈ 0.49 s, |ψ̈| <= 6.7 rad/s²,
    see ``sitl_mock.physics``), so the heading lags by about τ·ψ̈ / MC_YAW_P (PX4 divides the
    gain by MC_YAW_WEIGHT before weighting the yaw error by it):
    measured, 90°/s with 720°/s² lags 19° (median, 64° max), 45°/s with 180°/s² 9° (32°),
    30°/s with 80°/s² 3° (16°). The rate stays within ``MPC_YAWRAUTO_MAX`` and ArduCopter's
    ``ATC_SLEW_YAW`` (60°/s) and the acceleration well below ``ATC_ACCEL_Y_MAX`` (270°/s²)."""

    velocity: AxisLimits = _doc("velocity bounds per ENU axis (at most 100)", "m/s")
    acceleration: AxisLimits = _doc("acceleration bounds per ENU axis (at most 100)", "m/s²")
    yaw_rate: PositiveFloat = _doc("largest |ψ̇| of the planned heading (at most 2π); default "
                                   "60°/s", "rad/s", default=DEFAULT_YAW_RATE)
    yaw_acceleration: PositiveFloat | None = _doc(
        "largest |ψ̈| of the planned heading (at most 4π; none: not bounded); default 60°/s²",
        "rad/s²", default=DEFAULT_YAW_ACCELERATION)

    @field_validator("yaw_rate")
    @classmethod
    def _yaw_rate(cls, value: float) -> float:
        return _yaw_bound(value, "yaw rate", MAX_YAW_RATE, "rad/s")  # type: ignore[return-value]

    @field_validator("yaw_acceleration")
    @classmethod
    def _yaw_acceleration(cls, value: float | None) -> float | None:
        return _yaw_bound(value, "yaw acceleration", MAX_YAW_ACCELERATION, "rad/s²")


def _host_problem(host: str) -> str | None:
    if ":" in host:
        return f"{host} is an IPv6 address: the MAVLink links (pymavlink) need IPv4 or a host name"
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"{host} is not an IPv4 address"
        return None
    labels = host.rstrip(".").split(".")
    if len(host) > 253 or not all(re.fullmatch(r"[A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?",
                                               label) for label in labels):
        return f"{host!r} is not a valid host name"
    return None


def validate_vehicle_url(url: str) -> str:
    """Check a vehicle link URL (see the module docstring); returns it, raises ``ValueError``
    with one line saying what is wrong. The same syntax as ``vehicles.link.parse_url`` accepts
    (which opens it); ``planning`` never imports ``vehicles``."""
    if not isinstance(url, str) or not url:
        raise ValueError("empty vehicle URL")
    if len(url) > 512 or any(ord(c) < 33 or ord(c) == 127 for c in url):
        raise ValueError(f"{url[:80]!r}: a vehicle URL has no spaces or control characters "
                         "(and at most 512 characters)")
    schemes = ", ".join(VEHICLE_URL_SCHEMES)
    try:
        parts = urlsplit(url)
        scheme = parts.scheme.lower()
        if "://" not in url:
            raise ValueError(f"{url!r}: write SCHEME://HOST:PORT (SCHEME one of {schemes}), "
                             "e.g. udpin://127.0.0.1:14540")
        if scheme not in VEHICLE_URL_SCHEMES:
            raise ValueError(f"{url!r}: scheme {scheme!r} is not a vehicle link; use one of "
                             f"{schemes}")
        if scheme == "serial":
            path = parts.path or parts.netloc
            query = parse_qs(parts.query)
            if "baud" in query:
                baud_text = query["baud"][0]
            elif ":" in path:
                path, baud_text = path.rsplit(":", 1)
            else:
                baud_text = "57600"
            if not path:
                raise ValueError(f"{url!r}: no serial device (serial:///dev/ttyUSB0:57600)")
            if not re.fullmatch(r"[0-9]{1,8}", baud_text) or int(baud_text) == 0:
                raise ValueError(f"{url!r}: baud rate {baud_text!r} is not a positive number")
            return url
        if parts.username is not None or parts.password is not None:
            raise ValueError(f"{url!r}: a vehicle URL has no user or password")
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            raise ValueError(f"{url!r}: unexpected path or query after HOST:PORT")
        try:
            port = parts.port
        except ValueError:
            raise ValueError(f"{url!r}: port is not a number in 1..65535") from None
        if port is None or port == 0:
            raise ValueError(f"{url!r}: no port in 1..65535 (write {scheme}://HOST:PORT)")
        host = parts.hostname or ""
        problem = _host_problem(host) if host else None
        if problem:
            raise ValueError(f"{url!r}: {problem}")
    except ValueError as exc:
        text = str(exc)
        if not text.startswith(repr(url)) and not text.startswith("empty"):
            text = f"{url!r}: not a URL ({text})"  # urlsplit's own, e.g. Invalid IPv6 URL
        raise ValueError(text) from None
    return url


def _vehicle_url(value: str) -> str:
    return validate_vehicle_url(value)


class Vehicle(_Model):
    """A multirotor of the fleet and how to reach it over MAVLink (the rules for ``url``,
    ``signing_key``, ``drag_feedforward`` and ``home_tolerance``: :mod:`planning.mission`)."""

    id: str = _doc("vehicle id: 1-32 letters, digits, '_' or '-' (a key on the status bus)",
                   schema={"pattern": VEHICLE_ID_PATTERN})
    url: Annotated[str, AfterValidator(_vehicle_url)] = _doc(
        "MAVLink link: SCHEME://HOST:PORT (udpin, udp, udpout, tcp, tcpin) or "
        "serial:///dev/ttyUSB0:57600", default="udpin://127.0.0.1:14540")
    sysid: int | None = _doc("MAVLink system id; needed when two vehicles share a link",
                             default=None, ge=1, le=255)
    autopilot: Literal["px4", "ardupilot"] = _doc("the autopilot's flavour", default="px4")
    start: Vec3 = _doc("where the plan begins (t = 0): inside the home box, strictly inside "
                       "the workspace", "m")
    home: Box = _doc("home box: takeoff and landing area, held for T_hm at the end")
    limits: Limits = _doc("nominal limits (eq. 5)")
    relaxed_limits: Limits | None = _doc("limits for event-triggered replanning (paper §4.3), "
                                         "not tighter than ``limits``; none: ``limits``",
                                         default=None)
    capabilities: tuple[str, ...] = _doc("what it carries (matched against ``requires``)",
                                         default=())
    signing_key: str | None = _doc("path of its MAVLink 2 signing key file (64 hex "
                                   "characters); relative to the mission file", default=None)
    drag_feedforward: float | None = _doc("initial linear drag coefficient k: the acceleration "
                                          "setpoint becomes a + k·v", "1/s", default=None,
                                          ge=0, le=MAX_DRAG_FEEDFORWARD)
    home_tolerance: float = _doc("how far outside its home box the preflight still accepts "
                                 "it on the ground", "m", default=0.5, ge=0,
                                 le=MAX_HOME_TOLERANCE)

    @field_validator("id")
    @classmethod
    def _bus_key(cls, value: str) -> str:
        return _check_id(value, VEHICLE_ID_PATTERN,
                         "vehicle id (it is a key chunk on the status bus)")

    @field_validator("signing_key")
    @classmethod
    def _key_path(cls, value: str | None) -> str | None:
        if value is None:
            return None
        if not value.strip() or len(value) > 4096 or any(ord(c) < 32 for c in value):
            raise ValueError("give the path of a key file (one line, at most 4096 characters)")
        if re.fullmatch(r"\s*[0-9A-Fa-f]{64}\s*", value):
            raise ValueError("this is a secret key, not the path of a key file: keep the key in "
                             "a file of its own (executor keys new FILE) and give its path")
        return value

    def can_serve(self, requires: Iterable[str]) -> bool:
        return set(requires) <= set(self.capabilities)

    @property
    def replan_limits(self) -> Limits:
        """Limits for event-triggered replanning (paper §4.3: v^, a^)."""
        return self.relaxed_limits or self.limits


class Timing(_Model):
    ts: PositiveFloat = _doc("sample and setpoint period Ts, in [0.01, 0.5)", "s", default=0.05)
    horizon: PositiveFloat = _doc("mission horizon T_N, a whole number of ts", "s", default=13.0)
    home_hold: PositiveFloat = _doc("time T_hm in the home box at the end, shorter than the "
                                    "horizon", "s", default=1.0)
    home_settle: Annotated[float, Field(ge=0)] = _doc(
        "time T_st the planner brings a drone home before the hold: the plan is in the home "
        "box for the last T_hm + T_st (a real autopilot trails the plan by 0.3-0.5 m and needs "
        "that time to catch up); the mission's hm specs still ask for T_hm", "s", default=0.5)

    @field_validator("ts")
    @classmethod
    def _stream_rate(cls, value: float) -> float:
        if not TS_MIN <= value < TS_MAX:
            raise ValueError(f"{value:g} s: setpoints are streamed every ts, use {TS_MIN:g} s <= "
                             f"ts < {TS_MAX:g} s (PX4 leaves offboard at 2 Hz or less; 100 Hz is "
                             "the most the executor streams)")
        return value

    @model_validator(mode="after")
    def _whole_samples(self) -> Timing:
        steps = self.horizon / self.ts
        if not steps + 1 <= MAX_VEHICLE_SAMPLES:  # also catches inf (horizon 1e308)
            count = f"{steps + 1:,.0f}" if math.isfinite(steps) else "infinitely many"
            raise ValueError(
                f"horizon {self.horizon:g} s / ts {self.ts:g} s gives {count} samples per "
                "vehicle, "
                f"more than the {MAX_VEHICLE_SAMPLES:,} vehicle-samples a mission may have "
                "(use a larger ts or a shorter horizon)")
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"horizon {self.horizon} s is not a whole number of ts {self.ts} s")
        if self.home_hold >= self.horizon:
            raise ValueError(f"home_hold {self.home_hold} s must be shorter than the horizon")
        if self.home_hold + self.home_settle >= self.horizon:
            raise ValueError(f"home_hold + home_settle {self.home_hold + self.home_settle:g} s "
                             "must be shorter than the horizon")
        return self

    @property
    def steps(self) -> int:
        """N: the grid is t_0..t_N with t_k = k·Ts."""
        return int(round(self.horizon / self.ts))


class Safety(_Model):
    separation: PositiveFloat = _doc("least distance Γ_dis between two drones", "m",
                                     default=1.0)
    replan_threshold: PositiveFloat = _doc("tracking error η that triggers a replan", "m",
                                           default=1.0)
    on_ground_link_loss: Literal["finish", "hold", "land"] = _doc(
        "what an onboard agent (``executor agent``) does when no plan heartbeat has come from "
        "its ground station for ``ground_link_timeout``: ``finish`` flies its trajectory to "
        "the end and lands in its home box, ``hold`` holds where it is (landing there when the "
        "trajectory's time is over), ``land`` lands at once; a returning ground station takes "
        "it back (``finish``, ``hold``)", default="finish")
    ground_link_timeout: PositiveFloat = _doc(
        "vehicle seconds without a plan heartbeat after which an onboard agent applies "
        "``on_ground_link_loss``", "s", default=2.0)


class PlannerSettings(_Model):
    """Smooth robustness λ per level and the margin ζ of eq. 5 (see planning/stl/smooth.py).

    The paper (Table 2) uses one λ = 10 everywhere. At λ = 10 the log-sum-exp of a □ over a
    window in which the drone hovers (n samples equally close to a face) lies log(n)/λ below
    the exact minimum (0.30 m for a 1 s dwell, 0.55 m for 13 s of hovering), and the ⋀ over the
    ~23 sub-specifications another ~0.17 m: the optimum of ρ̃ is then below ζ = 0.2 although the
    exact ρ is 0.42, and eq. 5 (ρ̃ >= ζ) has no solution. So the windows and the top
    conjunction get their own, larger λ (defaults below, measured in bench/plan_bench.py); the
    predicates (box faces, bands, ⋀ of obstacles) and the other ⋀/⋁ keep the paper's λ.
    Every choice is sound (ρ̃ <= ρ). ``None`` for a level means "the same as ``smoothing``".
    """

    smoothing: PositiveFloat = _doc("λ of predicates and ⋀/⋁ inside a sub-specification "
                                    "(paper Table 2)", "1/m", default=10.0)
    temporal_smoothing: PositiveFloat | None = _doc("λ of □/◇ windows; none: ``smoothing``",
                                                    "1/m", default=40.0)
    top_smoothing: PositiveFloat | None = _doc("λ of the ⋀ over the sub-specifications; none: "
                                               "``smoothing``", "1/m", default=30.0)
    margin: float = _doc("ζ: eq. 5 asks ρ̃ >= ζ", "m", default=0.2, ge=0)

    @field_validator("smoothing", "temporal_smoothing", "top_smoothing")
    @classmethod
    def _finite(cls, value: float | None) -> float | None:
        if value is not None and not np.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @property
    def lambdas(self) -> Any:
        """The λ of every level as a :class:`planning.stl.smooth.Smoothing`."""
        from planning.stl.smooth import Smoothing

        base = float(self.smoothing)
        return Smoothing(
            predicate=base,
            boolean=base,
            temporal=float(self.temporal_smoothing or base),
            top=float(self.top_smoothing or base),
        )


class Weights(_Model):
    """wSTL weights per specification (paper Table 2, eq. 6)."""

    ws: PositiveFloat = _doc("weight of the workspace specifications", default=1.0)
    obs: PositiveFloat = _doc("weight of the obstacle avoidance specifications", default=1.0)
    dis: PositiveFloat = _doc("weight of the separation specifications", default=1.0)
    tr: PositiveFloat = _doc("weight of the target specifications", default=1.0)
    bla: PositiveFloat = _doc("weight of the blade specifications", default=1.0)
    hm: PositiveFloat = _doc("weight of the home-hold specifications", default=1.0)


class Mission(_Model):
    """The whole inspection mission (paper §3, §5.1)."""

    name: str = _doc("mission name: 1-64 letters, digits, '_' or '-'",
                     pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    description: str = _doc("free text", default="", max_length=MAX_DESCRIPTION)
    world: World = _doc("the ENU frame and the workspace")
    obstacles: tuple[Obstacle, ...] = _doc("boxes to avoid", default=(), max_length=MAX_ITEMS)
    targets: tuple[Target, ...] = _doc("areas to inspect (eq. 3e)", default=(),
                                       max_length=MAX_ITEMS)
    blades: tuple[Blade, ...] = _doc("blades to sweep (eq. 3f)", default=(),
                                     max_length=MAX_ITEMS)
    vehicles: tuple[Vehicle, ...] = _doc("the fleet (1 to 100)", min_length=1,
                                         max_length=MAX_VEHICLES)
    timing: Timing = _doc("Ts, T_N, T_hm", default=Timing())
    safety: Safety = _doc("Γ_dis, η", default=Safety())
    planner: PlannerSettings = _doc("λ per level, ζ", default=PlannerSettings())
    weights: Weights | None = _doc("wSTL weights (eq. 6); none: plain STL", default=None)

    @property
    def ts(self) -> float:
        return self.timing.ts

    @property
    def horizon(self) -> float:
        return self.timing.horizon

    @property
    def vehicle_ids(self) -> list[str]:
        return [v.id for v in self.vehicles]

    def vehicle(self, vehicle_id: str) -> Vehicle:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(vehicle_id)

    def capable_vehicles(self, requires: Iterable[str]) -> list[str]:
        req = tuple(requires)
        return [v.id for v in self.vehicles if v.can_serve(req)]

    def task_ids(self) -> list[str]:
        """Targets, then blades (a blade is one task: both sides by one drone, §4.2)."""
        return [t.id for t in self.targets] + [b.id for b in self.blades]
