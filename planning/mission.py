"""Mission files: the inspection problem of paper §3 and §5.1, validated with pydantic.

A mission is written once in YAML (see ``scenarios/wind_turbine.yaml``) and holds every quantity
of the paper's problem: the ENU world with its geodetic origin, the workspace box, obstacles,
target areas with dwell time T_ins, blade sides with stand-off Γ_bla ± ε and sweep time T_bla,
the heterogeneous fleet, the timing (Ts, T_N), the safety parameters (Γ_dis, η), the smooth
robustness parameters (λ, ζ) and optional wSTL weights.

All positions are in the mission's ENU frame (metres); angles in radians, ENU yaw (0 = +x,
counter-clockwise). :func:`load_mission` raises :class:`MissionError` whose message is one line
naming the file, the field path and what is wrong.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]


class MissionError(ValueError):
    """A mission file that cannot be used; ``str()`` is one line: file, field path, problem."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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
    alt: float


class World(_Model):
    origin: GeodeticOrigin
    workspace: Box


class Obstacle(Box):
    id: str
    kind: Literal["tower", "nacelle", "hub", "blade", "other"] = "other"


class Target(Box):
    """A pylon target area (eq. 3e): stay inside for ``dwell`` seconds (T_ins)."""

    id: str
    dwell: PositiveFloat = 1.0
    heading: float | None = None
    requires: tuple[str, ...] = ()


class BladeSide(_Model):
    """One side of a blade, swept at stand-off from its surface (eq. 3f).

    The surface of the side is the plane through ``surface_point`` with outward unit normal
    ``normal``; the distance of a point p to it is the length of its orthogonal projection,
    dist(p) = n·(p − s), positive on this side. ``coverage`` is the box the drone stays in
    during the sweep; ``leading_edge`` and ``rotor_shaft`` are the extreme points of the sweep.
    """

    id: str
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
        if norm < 1e-9:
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

    id: str
    standoff: PositiveFloat = 2.5  # Γ_bla
    margin: PositiveFloat = 1.0  # ε
    sweep_time: PositiveFloat = 1.5  # T_bla
    requires: tuple[str, ...] = ()
    sides: tuple[BladeSide, ...] = Field(min_length=1)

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
        if isinstance(data, int | float):
            data = [data, data, data]
        if isinstance(data, list | tuple):
            values = [float(v) for v in data]
            if len(values) != 3:
                raise ValueError("give one magnitude or three per-axis magnitudes")
            return {"min": [-v for v in values], "max": values}
        return data

    @model_validator(mode="after")
    def _signs(self) -> AxisLimits:
        for axis in range(3):
            if not self.min[axis] < 0:
                raise ValueError(f"min[{axis}]={self.min[axis]} must be negative")
            if not self.max[axis] > 0:
                raise ValueError(f"max[{axis}]={self.max[axis]} must be positive")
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


class Vehicle(_Model):
    """A multirotor of the fleet and how to reach it over MAVLink."""

    id: str
    url: str = "udpin://127.0.0.1:14540"
    sysid: int | None = Field(default=None, ge=1, le=255)
    autopilot: Literal["px4", "ardupilot"] = "px4"
    start: Vec3
    home: Box
    limits: Limits
    relaxed_limits: Limits | None = None
    capabilities: tuple[str, ...] = ()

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

    @model_validator(mode="after")
    def _whole_samples(self) -> Timing:
        steps = self.horizon / self.ts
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

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    world: World
    obstacles: tuple[Obstacle, ...] = ()
    targets: tuple[Target, ...] = ()
    blades: tuple[Blade, ...] = ()
    vehicles: tuple[Vehicle, ...] = Field(min_length=1)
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


def _geometry_errors(m: Mission) -> Iterable[tuple[str, str]]:
    """Checks that need the whole mission: (field path, problem)."""
    ids: dict[str, str] = {}
    groups = (
        ("obstacles", m.obstacles),
        ("targets", m.targets),
        ("blades", m.blades),
        ("vehicles", m.vehicles),
    )
    for group, items in groups:
        for i, item in enumerate(items):
            if item.id in ids:
                yield f"{group}[{i}].id", f"duplicate id {item.id!r} (also in {ids[item.id]})"
            ids[item.id] = group
    ws = m.world.workspace
    for i, t in enumerate(m.targets):
        if not ws.contains_box(t):
            yield f"targets[{i}] ({t.id})", "target box is not inside the workspace"
        if not m.capable_vehicles(t.requires):
            yield (
                f"targets[{i}].requires",
                f"no vehicle has capabilities {list(t.requires)}: target {t.id!r} unreachable",
            )
    for i, b in enumerate(m.blades):
        if not m.capable_vehicles(b.requires):
            yield (
                f"blades[{i}].requires",
                f"no vehicle has capabilities {list(b.requires)}: blade {b.id!r} unreachable",
            )
        for j, side in enumerate(b.sides):
            where = f"blades[{i}].sides[{j}]"
            if not ws.contains_box(side.coverage):
                yield f"{where}.coverage", "coverage box is not inside the workspace"
            for name in ("leading_edge", "rotor_shaft"):
                point = getattr(side, name)
                if not side.coverage.contains(point):
                    yield f"{where}.{name}", f"{list(point)} is not inside the coverage box"
    for i, v in enumerate(m.vehicles):
        if not v.home.contains(v.start):
            yield f"vehicles[{i}].start", f"{list(v.start)} is not inside the home box"
        if not ws.contains(v.start):
            yield f"vehicles[{i}].start", f"{list(v.start)} is outside the workspace"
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
    if not isinstance(data, dict):
        raise MissionError(source, "", "a mission file must be a YAML mapping")
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(p for p in err["loc"] if not str(p).startswith("function-"))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        raise MissionError(source, _format_loc(loc), msg) from None
    for field, problem in _geometry_errors(mission):
        raise MissionError(source, field, problem)
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read and validate a YAML mission file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionError(str(path), "", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(str(path), where, f"invalid YAML: {problem}") from None
    return mission_from_dict(data, str(path))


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
