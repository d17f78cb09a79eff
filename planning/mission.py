"""Mission files: the inspection problem of paper §3 and §5.1, validated with pydantic.

A mission is written once in YAML (see ``scenarios/wind_turbine.yaml``) and holds every quantity
of the paper's problem: the ENU world with its geodetic origin, the workspace box, obstacles,
target areas with dwell time T_ins, blade sides with stand-off Γ_bla ± ε and sweep time T_bla,
the heterogeneous fleet, the timing (Ts, T_N), the safety parameters (Γ_dis, η), the smooth
robustness parameters (λ, ζ) and optional wSTL weights.

All positions are in the mission's ENU frame (metres); angles in radians, ENU yaw (0 = +x,
counter-clockwise). :func:`load_mission` raises :class:`MissionError` whose message is one line
``FILE: field.path: problem`` (``FILE: line N: …`` for errors found while reading the YAML).

Rules for a mission file (checked before any long work starts)
=============================================================
File
  A regular file (a FIFO, device or directory is refused without being read) of at most
  :data:`MAX_MISSION_BYTES` (1 MiB; the paper scenario is 7 KB), UTF-8 text (a UTF-8 BOM is
  allowed; UTF-16/32 is refused with a hint to save as UTF-8). One YAML document, a mapping;
  nesting at most :data:`MAX_YAML_DEPTH` levels and at most :data:`MAX_YAML_NODES` nodes once
  aliases are expanded (no "billion laughs"), no recursive aliases, mapping keys are text and
  appear once per mapping (a duplicate key is an error naming it: YAML would silently keep the
  last one). Unknown keys are errors.
Numbers
  Every number is finite (``.inf``/``.nan`` are refused anywhere); coordinates are ENU metres
  within ±:data:`MAX_COORDINATE` of ``world.origin``; velocity/acceleration limits at most
  :data:`MAX_LIMIT` per axis.
Ids
  Vehicle ids match :data:`VEHICLE_ID_PATTERN` (``^[A-Za-z0-9_-]{1,32}$``: a Zenoh key chunk on
  the status bus); obstacle, target, blade and blade-side ids match :data:`ID_PATTERN`
  (``^[A-Za-z0-9_-]{1,64}$``, they name sub-specifications such as ``tr.T1``). All ids are
  unique across the mission. The mission ``name`` is 1–64 of the same characters.
Vehicles (at most :data:`MAX_VEHICLES`)
  ``url``: ``SCHEME://HOST:PORT`` with SCHEME one of :data:`VEHICLE_URL_SCHEMES` (``udp`` is
  ``udpin``), PORT 1–65535, HOST an IPv4 address or a host name (pymavlink cannot use IPv6), no
  path, query or user; or ``serial:///dev/ttyUSB0:57600`` (``?baud=N`` also accepted). Two
  vehicles on the same URL need distinct explicit ``sysid``.
  ``signing_key`` (optional): path of the vehicle's MAVLink 2 signing key file (contract K1: 64
  hex characters); ``~`` is expanded and a relative path is taken from the mission file's folder
  (:func:`load_mission` stores it absolute). The file is read only when a link is opened; a value
  that *is* 64 hex characters is refused (the secret itself does not belong in a mission).
  ``drag_feedforward`` (optional): the initial linear drag coefficient k (1/s, 0 ≤ k ≤
  :data:`MAX_DRAG_FEEDFORWARD`): the acceleration setpoint becomes a + k·v; the online
  estimator starts from it. ``home_tolerance`` (default 0.5 m, 0–:data:`MAX_HOME_TOLERANCE`):
  how far outside its home box the preflight still accepts a vehicle on the ground.
  ``start``: the point the drone takes off to and where its plan begins (t = 0). It must be
  inside its home box and *strictly* inside the workspace: on a workspace face (e.g. z = 0 on
  the floor) the workspace specification ws.<id> would be exactly 0 at t = 0 and no plan could
  pass, so the validator says which coordinate to raise above (or lower below) which bound. The
  ground is not part of the workspace: a drone on the ground is checked against its home box
  (with ``home_tolerance``) by the preflight, not by the STL specification.
Targets
  ``heading`` (optional) is ENU yaw in radians within [−π, 2π) (both the [−π, π] and the
  [0, 2π) conventions); a heading in degrees (e.g. 90) is refused with its radian value.
  ``dwell`` and blade ``sweep_time`` must fit in the horizon.
Timing
  ``ts`` (setpoint period) in [:data:`TS_MIN`, :data:`TS_MAX`) s: PX4 leaves offboard control
  when setpoints arrive at 2 Hz or less (docs.px4.io, flight_modes/offboard), and 100 Hz is the
  most the executor streams; ``horizon`` a whole number of ``ts``; ``home_hold`` shorter than
  the horizon. Vehicles × samples (N + 1 per vehicle) at most :data:`MAX_VEHICLE_SAMPLES`.
Memory
  :func:`load_mission` (``plannable=True``, the default) also refuses a mission the planner
  could not hold in this machine's memory (:func:`planner_memory_estimate`, measured with
  ``tests/inputs/planner_memory.py``; the limit is physical memory, a cgroup limit or
  ``ulimit -v``, whichever is lowest), with both figures.
"""

from __future__ import annotations

import ipaddress
import itertools
import math
import os
import re
import stat
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import parse_qs, urlsplit

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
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


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Box(_Model):
    """Axis-aligned box {p : min <= p <= max} (ENU, metres)."""

    min: Vec3
    max: Vec3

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

    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)
    alt: float = Field(ge=-1000, le=20000)


class World(_Model):
    origin: GeodeticOrigin
    workspace: Box


class Obstacle(Box):
    id: ThingId
    kind: Literal["tower", "nacelle", "hub", "blade", "other"] = "other"


class Target(Box):
    """A pylon target area (eq. 3e): stay inside for ``dwell`` seconds (T_ins)."""

    id: ThingId
    dwell: PositiveFloat = 1.0
    heading: float | None = None
    requires: tuple[str, ...] = ()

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

    id: ThingId
    surface_point: Vec3
    normal: Vec3
    coverage: Box
    leading_edge: Vec3
    rotor_shaft: Vec3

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

    id: ThingId
    standoff: PositiveFloat = 2.5  # Γ_bla
    margin: PositiveFloat = 1.0  # ε
    sweep_time: PositiveFloat = 1.5  # T_bla
    requires: tuple[str, ...] = ()
    sides: tuple[BladeSide, ...] = Field(min_length=1, max_length=MAX_SIDES)

    @property
    def band(self) -> tuple[float, float]:
        """The stand-off band (Γ_bla − ε, Γ_bla + ε)."""
        return (self.standoff - self.margin, self.standoff + self.margin)


class AxisLimits(_Model):
    """Per-axis bounds: ``min`` < 0 < ``max`` on each ENU axis (asymmetric allowed)."""

    min: Vec3
    max: Vec3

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


class Limits(_Model):
    """Velocity (m/s) and acceleration (m/s²) bounds of a drone (eq. 5 constraints)."""

    velocity: AxisLimits
    acceleration: AxisLimits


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
    """A multirotor of the fleet and how to reach it over MAVLink (see the module docstring for
    ``url``, ``signing_key``, ``drag_feedforward`` and ``home_tolerance``)."""

    id: str
    url: Annotated[str, AfterValidator(_vehicle_url)] = "udpin://127.0.0.1:14540"
    sysid: int | None = Field(default=None, ge=1, le=255)
    autopilot: Literal["px4", "ardupilot"] = "px4"
    start: Vec3
    home: Box
    limits: Limits
    relaxed_limits: Limits | None = None
    capabilities: tuple[str, ...] = ()
    signing_key: str | None = None
    drag_feedforward: float | None = Field(default=None, ge=0, le=MAX_DRAG_FEEDFORWARD)
    home_tolerance: float = Field(default=0.5, ge=0, le=MAX_HOME_TOLERANCE)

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
    ts: PositiveFloat = 0.05  # Ts, s
    horizon: PositiveFloat = 13.0  # T_N, s
    home_hold: PositiveFloat = 1.0  # T_hm: time in the home box at the end (see planning/specs)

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
        return self

    @property
    def steps(self) -> int:
        """N: the grid is t_0..t_N with t_k = k·Ts."""
        return int(round(self.horizon / self.ts))


class Safety(_Model):
    separation: PositiveFloat = 1.0  # Γ_dis, m
    replan_threshold: PositiveFloat = 1.0  # η, m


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

    smoothing: PositiveFloat = 10.0  # λ of predicates and ⋀/⋁ inside a sub-spec (Table 2)
    temporal_smoothing: PositiveFloat | None = 40.0  # λ of □/◇ windows
    top_smoothing: PositiveFloat | None = 30.0  # λ of the ⋀ over the sub-specifications
    margin: float = Field(default=0.2, ge=0)  # ζ: eq. 5 asks ρ̃ >= ζ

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

    ws: PositiveFloat = 1.0
    obs: PositiveFloat = 1.0
    dis: PositiveFloat = 1.0
    tr: PositiveFloat = 1.0
    bla: PositiveFloat = 1.0
    hm: PositiveFloat = 1.0


class Mission(_Model):
    """The whole inspection mission (paper §3, §5.1)."""

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    description: str = Field(default="", max_length=MAX_DESCRIPTION)
    world: World
    obstacles: tuple[Obstacle, ...] = Field(default=(), max_length=MAX_ITEMS)
    targets: tuple[Target, ...] = Field(default=(), max_length=MAX_ITEMS)
    blades: tuple[Blade, ...] = Field(default=(), max_length=MAX_ITEMS)
    vehicles: tuple[Vehicle, ...] = Field(min_length=1, max_length=MAX_VEHICLES)
    timing: Timing = Timing()
    safety: Safety = Safety()
    planner: PlannerSettings = PlannerSettings()
    weights: Weights | None = None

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


_AXES = "xyz"
_FACES = {(0, "min"): "west face", (0, "max"): "east face", (1, "min"): "south face",
          (1, "max"): "north face", (2, "min"): "floor", (2, "max"): "ceiling"}


def _start_problem(v: Vehicle, ws: Box) -> str | None:
    """Why ``v.start`` is not strictly inside the workspace (None if it is)."""
    for axis in range(3):
        value, lo, hi = v.start[axis], ws.min[axis], ws.max[axis]
        name = _AXES[axis]
        for side, bound, inside in (("min", lo, value > lo), ("max", hi, value < hi)):
            if inside:
                continue
            where = "on" if value == bound else "outside"
            change = "above" if side == "min" else "below"
            why = ("the plan starts where the drone hovers after takeoff, and there the "
                   if (axis, side) == (2, "min") else "there the ")
            example = " (e.g. 1 m above it, inside the home box)" if (axis, side) == (2, "min") \
                else ""
            return (f"{name} = {value:g} is {where} the workspace {_FACES[(axis, side)]} "
                    f"(world.workspace.{side}[{axis}] = {bound:g}): {why}workspace "
                    f"specification ws.{v.id} cannot be positive, so no plan can pass; give a "
                    f"start {name} {change} {bound:g}{example}")
    return None


def _geometry_errors(m: Mission) -> Iterable[tuple[str, str]]:
    """Checks that need the whole mission: (field path, problem)."""
    samples = m.timing.steps + 1
    if len(m.vehicles) * samples > MAX_VEHICLE_SAMPLES:
        yield ("timing", f"{len(m.vehicles)} vehicles × {samples:,} samples = "
               f"{len(m.vehicles) * samples:,} vehicle-samples, more than the "
               f"{MAX_VEHICLE_SAMPLES:,} a mission may have (use a larger ts or a shorter "
               "horizon)")
    ids: dict[str, str] = {}
    groups: list[tuple[str, Any]] = [
        ("obstacles", m.obstacles),
        ("targets", m.targets),
        ("blades", m.blades),
        ("vehicles", m.vehicles),
    ]
    for group, items in groups:
        for i, item in enumerate(items):
            if item.id in ids:
                yield f"{group}[{i}].id", f"duplicate id {item.id!r} (also in {ids[item.id]})"
            ids[item.id] = group
    for i, b in enumerate(m.blades):
        for j, side in enumerate(b.sides):
            if side.id in ids:
                yield (f"blades[{i}].sides[{j}].id",
                       f"duplicate id {side.id!r} (also in {ids[side.id]})")
            ids[side.id] = f"blades[{i}].sides"
    ws = m.world.workspace
    for i, t in enumerate(m.targets):
        if not ws.contains_box(t):
            yield f"targets[{i}] ({t.id})", "target box is not inside the workspace"
        if not m.capable_vehicles(t.requires):
            yield (
                f"targets[{i}].requires",
                f"no vehicle has capabilities {list(t.requires)}: target {t.id!r} unreachable",
            )
        if t.dwell >= m.horizon:
            yield (f"targets[{i}].dwell",
                   f"{t.dwell:g} s does not fit in the horizon {m.horizon:g} s")
    for i, b in enumerate(m.blades):
        if not m.capable_vehicles(b.requires):
            yield (
                f"blades[{i}].requires",
                f"no vehicle has capabilities {list(b.requires)}: blade {b.id!r} unreachable",
            )
        if b.sweep_time >= m.horizon:
            yield (f"blades[{i}].sweep_time",
                   f"{b.sweep_time:g} s does not fit in the horizon {m.horizon:g} s")
        for j, side in enumerate(b.sides):
            where = f"blades[{i}].sides[{j}]"
            if not ws.contains_box(side.coverage):
                yield f"{where}.coverage", "coverage box is not inside the workspace"
            for name in ("leading_edge", "rotor_shaft"):
                point = getattr(side, name)
                if not side.coverage.contains(point):
                    yield f"{where}.{name}", f"{list(point)} is not inside the coverage box"
    links: dict[str, int] = {}
    for i, v in enumerate(m.vehicles):
        if not v.home.contains(v.start):
            yield f"vehicles[{i}].start", f"{list(v.start)} is not inside the home box"
        problem = _start_problem(v, ws)
        if problem:
            yield f"vehicles[{i}].start", problem
        for obstacle in m.obstacles:
            if obstacle.contains(v.start):
                yield f"vehicles[{i}].start", f"home position is inside obstacle {obstacle.id!r}"
        if v.relaxed_limits is not None:
            for kind in ("velocity", "acceleration"):
                base: AxisLimits = getattr(v.limits, kind)
                relaxed: AxisLimits = getattr(v.relaxed_limits, kind)
                if np.any(relaxed.hi < base.hi) or np.any(relaxed.lo > base.lo):
                    yield (
                        f"vehicles[{i}].relaxed_limits.{kind}",
                        "relaxed limits must not be tighter than the nominal limits",
                    )
        url = v.url.lower().replace("udp://", "udpin://")
        if url in links:
            other = m.vehicles[links[url]]
            if v.sysid is None or other.sysid is None or v.sysid == other.sysid:
                yield (f"vehicles[{i}].url", f"same link as {other.id!r} ({v.url}): give both "
                       "vehicles distinct sysid values")
        links.setdefault(url, i)
    for i, j in itertools.combinations(range(len(m.vehicles)), 2):
        gap = np.linalg.norm(np.subtract(m.vehicles[i].start, m.vehicles[j].start))
        if gap < m.safety.separation:
            yield (
                f"vehicles[{j}].start",
                f"{gap:.2f} m from {m.vehicles[i].id!r}, closer than separation "
                f"{m.safety.separation} m",
            )


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def mission_from_dict(data: Any, source: str = "<mission>") -> Mission:
    """Validate a parsed mission; raises :class:`MissionError` with one line on bad input."""
    if data is None:
        raise MissionError(source, "", "empty: a mission file must be a YAML mapping")
    if not isinstance(data, dict):
        raise MissionError(source, "", "a mission file must be a YAML mapping, not a "
                           f"{type(data).__name__}")
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = tuple(p for p in err["loc"]
                    if not (isinstance(p, str) and ("[" in p or p.startswith("function-"))))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "finite_number":
            msg = f"{err.get('input')!r} is not a finite number"
        raise MissionError(source, _format_loc(loc), msg) from None
    except (TypeError, RecursionError) as exc:  # a validator met a type it did not expect
        raise MissionError(source, "", f"invalid mission ({type(exc).__name__}: {exc})") from None
    for field, problem in _geometry_errors(mission):
        raise MissionError(source, field, problem)
    return mission


# ---- reading a mission file --------------------------------------------------------------------


def _read_file(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most MAX_MISSION_BYTES, never blocking on a FIFO or
    opening a device (stat first, then open non-blocking and fstat the descriptor)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MissionError(source, "", "cannot read: no such file") from None
    except OSError as exc:
        raise MissionError(source, "", f"cannot read: {exc.strerror or exc}") from None
    for _attempt in range(2):  # the stat before opening, the fstat of what was opened
        if stat.S_ISDIR(st.st_mode):
            raise MissionError(source, "", "is a directory, not a mission file")
        if not stat.S_ISREG(st.st_mode):
            raise MissionError(source, "", "not a regular file (a FIFO, device or socket); "
                               "give a mission file")
        if st.st_size > MAX_MISSION_BYTES:
            raise MissionError(source, "", f"{st.st_size:,} bytes: a mission file may have at "
                               f"most {MAX_MISSION_BYTES:,} bytes (1 MiB)")
        if _attempt:
            break
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
                         | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
        except OSError as exc:
            raise MissionError(source, "", f"cannot read: {exc.strerror or exc}") from None
        try:
            st = os.fstat(fd)
        except OSError as exc:
            os.close(fd)
            raise MissionError(source, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        chunks, size = [], 0
        while size <= MAX_MISSION_BYTES:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise MissionError(source, "", f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if size > MAX_MISSION_BYTES:
        raise MissionError(source, "", f"more than {MAX_MISSION_BYTES:,} bytes: a mission file "
                           "may have at most 1 MiB")
    return b"".join(chunks)


def _decode(data: bytes, source: str) -> str:
    for bom, name in ((b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe\x00\x00", "UTF-32"),
                      (b"\xfe\xff", "UTF-16"), (b"\xff\xfe", "UTF-16")):
        if data.startswith(bom):
            raise MissionError(source, "", f"is {name} text: save the mission file as UTF-8")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        hint = " (it looks like UTF-16: save it as UTF-8)" if b"\x00" in data[:64] else ""
        raise MissionError(source, f"line {line}", f"not UTF-8 text: byte "
                           f"0x{data[exc.start]:02x} at offset {exc.start}{hint}") from None


def _yaml_problem(exc: Exception) -> tuple[str, str]:
    """(``line N``, problem) of a PyYAML error."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f"line {mark.line + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None)
    if problem is None and hasattr(exc, "reason"):  # ReaderError: a character YAML forbids
        problem = f"{exc.reason} (character #x{getattr(exc, 'character', 0):04x} at " \
                  f"position {getattr(exc, 'position', '?')})"
    if problem is None:
        problem = (str(exc).splitlines() or [type(exc).__name__])[0]
    return where, f"invalid YAML: {problem}"


def _loader_class() -> type:
    return getattr(yaml, "CSafeLoader", None) or yaml.SafeLoader  # libyaml when installed


def _check_nodes(root: yaml.Node, source: str) -> None:
    """Bound the document once aliases are expanded (depth, node count, no cycles), then check
    that every mapping key is text and appears once (with the field path of the mapping)."""
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]

    def children(node: yaml.Node) -> list[yaml.Node]:
        if isinstance(node, yaml.MappingNode):
            return [n for pair in node.value for n in pair]
        if isinstance(node, yaml.SequenceNode):
            return list(node.value)
        return []

    while stack:
        node, done = stack.pop()
        key = id(node)
        line = f"line {node.start_mark.line + 1}"
        if done:
            kids = children(node)
            size[key] = 1 + sum(size[id(c)] for c in kids)
            depth[key] = 1 + max((depth[id(c)] for c in kids), default=0)
            open_nodes.discard(key)
            if size[key] > MAX_YAML_NODES:
                raise MissionError(source, line, f"more than {MAX_YAML_NODES:,} YAML nodes "
                                   "once aliases are expanded")
            if depth[key] > MAX_YAML_DEPTH + 1:
                raise MissionError(source, line, f"nested more than {MAX_YAML_DEPTH} levels "
                                   "once aliases are expanded")
            continue
        if key in size:
            continue
        if key in open_nodes:
            raise MissionError(source, line, "invalid YAML: an alias refers to a node that "
                               "contains it (a recursive structure)")
        open_nodes.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children(node) if id(c) not in size)

    seen: set[int] = set()
    queue: deque[tuple[yaml.Node, str]] = deque([(root, "")])
    while queue:
        node, path = queue.popleft()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            queue.extend((c, f"{path}[{i}]") for i, c in enumerate(node.value))
        elif isinstance(node, yaml.MappingNode):
            first: dict[str, str] = {}
            for k, v in node.value:
                if k.tag == "tag:yaml.org,2002:merge":
                    queue.append((v, path))
                    continue
                if not isinstance(k, yaml.ScalarNode):
                    raise MissionError(source, path or f"line {k.start_mark.line + 1}",
                                       f"line {k.start_mark.line + 1}: a key must be text, "
                                       "not a list or mapping")
                child = f"{path}.{k.value}" if path else str(k.value)
                at = f"{k.start_mark.line + 1}:{k.start_mark.column + 1}"
                if k.value in first:
                    raise MissionError(source, child, f"duplicate key {k.value!r} at line:column "
                                       f"{at}, first at {first[k.value]} (YAML would keep only "
                                       "the last)")
                first[k.value] = at
                queue.append((v, child))


def parse_mission_yaml(text: str, source: str = "<mission>") -> Any:
    """Parse mission YAML text safely: one document, bounded depth (checked on the event stream
    before anything is built, so no recursion), bounded expanded size, no duplicate keys.
    Raises :class:`MissionError` (one line)."""
    loader_class = _loader_class()
    level = 0
    try:
        for event in yaml.parse(text, Loader=loader_class):
            if isinstance(event, yaml.CollectionStartEvent):
                level += 1
                if level > MAX_YAML_DEPTH:
                    raise MissionError(source, f"line {event.start_mark.line + 1}",
                                       f"nested more than {MAX_YAML_DEPTH} levels")
            elif isinstance(event, yaml.CollectionEndEvent):
                level -= 1
    except yaml.YAMLError as exc:
        raise MissionError(source, *_yaml_problem(exc)) from None
    loader = loader_class(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise MissionError(source, *_yaml_problem(exc)) from None
    except (ValueError, TypeError, OverflowError) as exc:  # e.g. !!timestamp 2025-13-45
        if isinstance(exc, MissionError):
            raise
        text = str(exc).split(";")[0]  # int("9" * 5000): drop the hint about sys.set_int_...
        raise MissionError(source, "", f"invalid YAML value: {text}") from None
    finally:
        loader.dispose()


def _absolute_key_paths(mission: Mission, folder: Path) -> Mission:
    vehicles = []
    changed = False
    for v in mission.vehicles:
        if v.signing_key is not None:
            key = Path(v.signing_key).expanduser()
            if not key.is_absolute():
                key = folder / key
            if str(key) != v.signing_key:
                v = v.model_copy(update={"signing_key": str(key)})
                changed = True
        vehicles.append(v)
    return mission.model_copy(update={"vehicles": tuple(vehicles)}) if changed else mission


def _format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def planner_memory_estimate(mission: Mission) -> int:
    """Bytes the planner (``executor plan``) is expected to need at its peak for ``mission``:
    the measured model in this module's ``PLANNER_*`` constants."""
    samples = mission.timing.steps + 1
    drones = len(mission.vehicles)
    boxes = drones * len(mission.obstacles)
    boxes += sum(len(mission.capable_vehicles(t.requires)) for t in mission.targets)
    boxes += sum(len(mission.capable_vehicles(b.requires)) * len(b.sides) for b in mission.blades)
    pairs = drones * (drones - 1) // 2
    return PLANNER_BASE_BYTES + samples * (drones * PLANNER_BYTES_PER_VEHICLE_SAMPLE
                                           + boxes * PLANNER_BYTES_PER_BOX_SAMPLE
                                           + pairs * PLANNER_BYTES_PER_PAIR_SAMPLE)


def memory_limit() -> tuple[int, str]:
    """(bytes, description) of the memory a process may use here: the lowest of physical
    memory, the cgroup's ``memory.max`` and ``ulimit -v`` (RLIMIT_AS)."""
    limits: list[tuple[int, str]] = []
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        if phys > 0:
            limits.append((phys, "this machine's memory"))
    except (ValueError, OSError, AttributeError):
        pass
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            limits.append((int(text), "the cgroup memory limit"))
    except OSError:
        pass
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY and soft > 0:
            limits.append((soft, "the address-space limit (ulimit -v)"))
    except (ImportError, ValueError, OSError):
        pass
    if not limits:
        return (1 << 62, "no known limit")
    n, what = min(limits)
    return n, f"{what}, {_format_bytes(n)}"


def check_plannable(mission: Mission, source: str = "<mission>",
                    limit: tuple[int, str] | None = None) -> None:
    """Raise :class:`MissionError` (field ``timing``) if :func:`planner_memory_estimate` exceeds
    ``limit`` (default :func:`memory_limit`), with both figures."""
    need = planner_memory_estimate(mission)
    available, what = limit or memory_limit()
    if need > available:
        raise MissionError(source, "timing", (
            f"planning {len(mission.vehicles)} vehicles × {mission.timing.steps + 1:,} samples "
            f"would need about {_format_bytes(need)} of memory, more than {what} (measured "
            f"{_format_bytes(PLANNER_BASE_BYTES)} + {PLANNER_BYTES_PER_VEHICLE_SAMPLE >> 10} KiB"
            f" per vehicle-sample + {PLANNER_BYTES_PER_BOX_SAMPLE >> 10} KiB per box predicate "
            f"per sample); use a larger ts, a shorter horizon or fewer vehicles and tasks"))


def load_mission(path: str | Path, *, plannable: bool = True) -> Mission:
    """Read and validate a YAML mission file (see the module docstring for every rule).

    ``plannable``: also refuse a mission the planner could not hold in memory here
    (:func:`check_plannable`). Relative ``signing_key`` paths become absolute, from the file's
    folder. Raises :class:`MissionError` with one line ``FILE: field: problem``."""
    path = Path(path)
    source = str(path)
    text = _decode(_read_file(path, source), source)
    data = parse_mission_yaml(text, source)
    mission = _absolute_key_paths(mission_from_dict(data, source), path.absolute().parent)
    if plannable:
        check_plannable(mission, source)
    return mission


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """Plain-data form (lists, floats) that :func:`mission_from_dict` reads back."""
    return mission.model_dump(mode="json", exclude_none=True)


SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


def builtin_scenario(name: str = "wind_turbine") -> Path:
    """Path of a scenario shipped with stlfleet (``scenarios/<name>.yaml``)."""
    path = SCENARIO_DIR / f"{name}.yaml"
    if not path.exists():
        available = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
        raise MissionError(str(path), "", f"no built-in scenario {name!r}; have {available}")
    return path
