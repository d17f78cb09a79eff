"""Checks that need the whole mission (ids unique, boxes inside the workspace, starts strictly
inside it, links distinct, separation) and the planner's memory estimate; the one-line
:class:`MissionError` of :func:`mission_from_dict`."""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from planning.files import format_bytes
from planning.mission.models import (
    MAX_VEHICLE_SAMPLES,
    PLANNER_BASE_BYTES,
    PLANNER_BYTES_PER_BOX_SAMPLE,
    PLANNER_BYTES_PER_PAIR_SAMPLE,
    PLANNER_BYTES_PER_VEHICLE_SAMPLE,
    AxisLimits,
    Box,
    Mission,
    MissionError,
    Vehicle,
)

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
    yield from _task_errors(m)
    yield from _vehicle_errors(m)


def _task_errors(m: Mission) -> Iterable[tuple[str, str]]:
    """Targets and blades: inside the workspace, servable, fitting the horizon."""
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


def _vehicle_errors(m: Mission) -> Iterable[tuple[str, str]]:
    """Vehicles: start in the home box and strictly in the workspace, limits, links, spacing."""
    ws = m.world.workspace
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
            for kind in ("yaw_rate", "yaw_acceleration"):
                base_yaw, relaxed_yaw = getattr(v.limits, kind), getattr(v.relaxed_limits, kind)
                if base_yaw is not None and (relaxed_yaw or math.inf) < base_yaw:
                    yield (f"vehicles[{i}].relaxed_limits.{kind}",
                           f"{relaxed_yaw:g} is tighter than the nominal {base_yaw:g}")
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


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """Plain-data form (lists, floats) that :func:`mission_from_dict` reads back."""
    return mission.model_dump(mode="json", exclude_none=True)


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
    return n, f"{what}, {format_bytes(n)}"


def check_plannable(mission: Mission, source: str = "<mission>",
                    limit: tuple[int, str] | None = None) -> None:
    """Raise :class:`MissionError` (field ``timing``) if :func:`planner_memory_estimate` exceeds
    ``limit`` (default :func:`memory_limit`), with both figures."""
    need = planner_memory_estimate(mission)
    available, what = limit or memory_limit()
    if need > available:
        raise MissionError(source, "timing", (
            f"planning {len(mission.vehicles)} vehicles × {mission.timing.steps + 1:,} samples "
            f"would need about {format_bytes(need)} of memory, more than {what} (measured "
            f"{format_bytes(PLANNER_BASE_BYTES)} + {PLANNER_BYTES_PER_VEHICLE_SAMPLE >> 10} KiB"
            f" per vehicle-sample + {PLANNER_BYTES_PER_BOX_SAMPLE >> 10} KiB per box predicate "
            f"per sample); use a larger ts, a shorter horizon or fewer vehicles and tasks"))
