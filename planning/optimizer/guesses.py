"""Initial guesses of the NLP: the MILP routes flown with the primitives, straight lines, hover."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.assignment import Assignment
from planning.mission import Limits, Mission, Target, Vehicle
from planning.primitives import plan_motion
from planning.trajectory import TaskVisit

log = logging.getLogger(__name__)


INIT_MODES = ("milp", "straight", "hover")


# ---- warm start ---------------------------------------------------------------------------------


@dataclass
class StateGuess:
    """Sampled p, v, a (K, 3) of one drone on the mission grid."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


def _rollout(p0: np.ndarray, v0: np.ndarray, a: np.ndarray, ts: float) -> tuple[np.ndarray, ...]:
    """p, v (K, 3) from p_0, v_0 and a_0..a_{N-1} with the discrete dynamics of eq. 5."""
    n = len(a)
    p = np.empty((n + 1, 3))
    v = np.empty((n + 1, 3))
    p[0], v[0] = p0, v0
    for k in range(n):
        p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
        v[k + 1] = v[k] + ts * a[k]
    return p, v


def _waypoint_segments(
    mission: Mission, vehicle: Vehicle, visits: Sequence[TaskVisit], origin: np.ndarray
) -> list[tuple[np.ndarray, float, float]]:
    """(goal point, minimum duration, hold after) legs of a route: fly, dwell/sweep, ..., home."""
    legs: list[tuple[np.ndarray, float, float]] = []
    blades = {b.id: b for b in mission.blades}
    targets = {t.id: t for t in mission.targets}
    side_count: dict[str, int] = {}
    for visit in visits:
        if visit.kind == "target":
            target: Target = targets[visit.task_id]
            legs.append((target.center, 0.0, target.dwell))
        else:
            blade = blades[visit.task_id]
            idx = [s.id for s in blade.sides].index(visit.side_id)
            k = side_count.get(blade.id, 0)
            side_count[blade.id] = k + 1
            # the k-th side of a visit is swept LE → RS when k is even (see blade_side_order)
            side = blade.sides[idx]
            forward = k % 2 == 0
            a, b = (side.leading_edge, side.rotor_shaft) if forward else (
                side.rotor_shaft, side.leading_edge)
            legs.append((np.asarray(a, float), 0.0, 0.0))
            legs.append((np.asarray(b, float), blade.sweep_time, 0.0))
    legs.append((np.asarray(vehicle.start, float), 0.0, 0.0))
    return legs


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Does the segment a → b pass through the box [lo, hi] (slab test)?"""
    d = b - a
    t0, t1 = 0.0, 1.0
    for j in range(3):
        if abs(d[j]) < 1e-12:
            if a[j] < lo[j] or a[j] > hi[j]:
                return False
            continue
        u, w = (lo[j] - a[j]) / d[j], (hi[j] - a[j]) / d[j]
        t0, t1 = max(t0, min(u, w)), min(t1, max(u, w))
        if t0 > t1:
            return False
    return True


def _detour(mission: Mission, a: np.ndarray, b: np.ndarray, clearance: float = 0.5
            ) -> list[np.ndarray]:
    """Via points that take a straight leg a → b around the obstacles it crosses (warm start
    only; the NLP enforces eq. 3b): one corner beside, below or above the first obstacle hit, or
    a U (out along an axis, across, back), the shortest whose legs are all free; none if the
    leg is free or nothing helps."""
    boxes = [(o.lo - clearance, o.hi + clearance) for o in mission.obstacles]
    ws = mission.world.workspace
    if not any(_segment_hits_box(a, b, lo, hi) for lo, hi in boxes):
        return []
    lo, hi = next((lo, hi) for lo, hi in boxes if _segment_hits_box(a, b, lo, hi))
    mid = 0.5 * (a + b)
    candidates: list[list[np.ndarray]] = []
    for j in range(3):
        for edge in (lo[j] - 0.01, hi[j] + 0.01):
            via = mid.copy()
            via[j] = edge
            candidates.append([via])  # one corner
            out, back = a.copy(), b.copy()
            out[j] = back[j] = edge
            candidates.append([out, back])  # out along axis j, across, back in
    best: tuple[float, list[np.ndarray]] | None = None
    for vias in candidates:
        points = [a, *vias, b]
        if not all(ws.contains(v, margin=0.1) for v in vias):
            continue
        if any(_segment_hits_box(p, q, l2, h2) for p, q in zip(points[:-1], points[1:],
                                                               strict=True)
               for l2, h2 in boxes):
            continue
        length = float(sum(np.linalg.norm(q - p) for p, q in zip(points[:-1], points[1:],
                                                                 strict=True)))
        if best is None or length < best[0]:
            best = (length, vias)
    return best[1] if best is not None else []


def route_guess(
    mission: Mission,
    vehicle: Vehicle,
    visits: Sequence[TaskVisit],
    steps: int,
    origin: Sequence[float] | None = None,
    v_origin: Sequence[float] = (0.0, 0.0, 0.0),
    t_offset: float = 0.0,
    limits: Limits | None = None,
    fit_within: float | None = None,
) -> StateGuess:
    """Fly a route with the primitives and resample it on t_k = k·Ts, k = 0..steps.

    Each target: fly to its box centre, hold T_ins. Each blade side: fly to its leading edge (or
    rotor shaft), sweep to the other extreme point in max(T_bla, fastest) at stand-off. Then home
    (the mission ``start``) and stay. ``t_offset`` delays the start. A route that ends after
    ``fit_within`` seconds is time-scaled to end then (its guess then exceeds the limits, which
    the NLP restores); otherwise a_k is the mean over [t_k, t_k+1].
    """
    ts = mission.ts
    lim = limits or vehicle.limits
    pos = np.asarray(origin if origin is not None else vehicle.start, dtype=float)
    vel = np.asarray(v_origin, dtype=float)
    # the route at nominal limits: breakpoints (time, primitive) of every leg and hold
    legs: list[tuple[float, Any]] = []
    t = t_offset
    for goal, min_duration, hold in _waypoint_segments(mission, vehicle, visits, pos):
        via = [] if min_duration else _detour(mission, pos, np.asarray(goal, float))
        for point in via:
            prim = plan_motion(pos, point, lim, v_start=vel)
            legs.append((t, prim))
            t += prim.duration
            pos, vel = point, np.zeros(3)
        prim = plan_motion(pos, goal, lim, duration=min_duration or None, v_start=vel)
        legs.append((t, prim))
        t += prim.duration + hold
        pos, vel = np.asarray(goal, float), np.zeros(3)
    t_end = t
    # a route longer than the window is flown faster (time scale s > 1, v·s, a·s²) so every
    # task keeps its place in the window; the NLP restores the limits
    scale = 1.0
    if fit_within is not None and t_end > fit_within > t_offset:
        scale = (t_end - t_offset) / (fit_within - t_offset)
    t_grid = t_offset + (np.arange(steps + 1) * ts - t_offset) * scale
    t_grid = np.maximum(t_grid, 0.0)
    first = np.asarray(origin if origin is not None else vehicle.start, dtype=float)
    p = np.repeat(first[None, :], steps + 1, axis=0)
    v = np.zeros((steps + 1, 3))
    a = np.zeros((steps + 1, 3))
    for start, prim in legs:
        end_p = np.array([ax.end[0] for ax in prim.axes])
        mask = (t_grid >= start) & (t_grid <= start + prim.duration)
        if np.any(mask):
            pp, vv, aa = prim.sample(t_grid[mask] - start)
            p[mask], v[mask], a[mask] = pp, vv * scale, aa * scale * scale
        after = t_grid > start + prim.duration
        p[after], v[after], a[after] = end_p, 0.0, 0.0
    if scale == 1.0:
        # a_k as the mean over [t_k, t_k+1] so the sampled v obeys the discrete dynamics
        a = np.zeros((steps + 1, 3))
        a[:-1] = np.diff(v, axis=0) / ts
    return StateGuess(p=p, v=v, a=a)


def hover_guess(position: Sequence[float], steps: int) -> StateGuess:
    p = np.repeat(np.asarray(position, float)[None, :], steps + 1, axis=0)
    return StateGuess(p=p, v=np.zeros_like(p), a=np.zeros_like(p))


def straight_guess(mission: Mission, vehicle: Vehicle, steps: int) -> StateGuess:
    """A generic seed (paper §5.2): straight out to the centroid of the drone's tasks and back."""
    points = [t.center for t in mission.targets if vehicle.can_serve(t.requires)]
    points += [np.asarray(s.leading_edge, float) for b in mission.blades
               if vehicle.can_serve(b.requires) for s in b.sides]
    if not points:
        return hover_guess(vehicle.start, steps)
    centroid = np.mean(points, axis=0)
    fake = [TaskVisit("centroid", "target", 0.0, 0.0, 0.0)]
    ts = mission.ts
    out = plan_motion(vehicle.start, centroid, vehicle.limits)
    back = plan_motion(centroid, vehicle.start, vehicle.limits)
    t_grid = np.arange(steps + 1) * ts
    p = np.repeat(np.asarray(vehicle.start, float)[None, :], steps + 1, axis=0)
    v = np.zeros_like(p)
    t_back = max(out.duration, mission.horizon - mission.timing.home_hold - back.duration)
    m1 = t_grid <= out.duration
    p[m1], v[m1], _ = out.sample(t_grid[m1])
    m2 = (t_grid > out.duration) & (t_grid < t_back)
    p[m2] = centroid
    m3 = t_grid >= t_back
    p[m3], v[m3], _ = back.sample(t_grid[m3] - t_back)
    del fake
    a = np.zeros_like(p)
    a[:-1] = np.diff(v, axis=0) / ts
    return StateGuess(p=p, v=v, a=a)


def warm_start(
    mission: Mission, assignment: Assignment, steps: int | None = None
) -> dict[str, StateGuess]:
    """The MILP routes flown with the primitives (paper §4.2, Fig. 6), on the mission grid."""
    n = mission.timing.steps if steps is None else steps
    fit = n * mission.ts - mission.timing.home_hold
    return {
        vid: route_guess(mission, mission.vehicle(vid), visits, n, fit_within=fit)
        for vid, visits in assignment.routes.items()
    }

