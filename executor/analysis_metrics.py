"""Safety, limit and tracking metrics of a flown (or planned) mission, on the mission grid.

Everything here works on :class:`planning.trajectory.VehicleTrajectory` sampled at t_k = k·Ts
in the mission ENU frame, so a plan and a resampled flight are measured the same way:

- mutual distance  min_k ||p_d(t_k) − p_m(t_k)||  per pair, against Γ_dis (eq. 3d);
- obstacle clearance  min_k dist(p_d(t_k), box)  (negative inside: eq. 3b violated);
- blade stand-off during each sweep window  n·(p − s)  against Γ_bla ± ε (eq. 3f);
- max |v_j| and |a_j| per axis and drone against the drone's limits (eq. 5 constraints);
- tracking error ||p̃_d(t_k) − p*_d(t_k)|| (the replanning trigger of §4.3 uses the same norm).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from planning.mission import Box, Mission
from planning.trajectory import TaskVisit, VehicleTrajectory


def resample(track: VehicleTrajectory, grid: np.ndarray) -> VehicleTrajectory:
    """Linear interpolation of a track onto ``grid`` (held at the ends)."""
    p = np.column_stack([np.interp(grid, track.t, track.p[:, j]) for j in range(3)])
    v = np.column_stack([np.interp(grid, track.t, track.v[:, j]) for j in range(3)])
    a = np.column_stack([np.interp(grid, track.t, track.a[:, j]) for j in range(3)])
    yaw = np.interp(grid, track.t, np.unwrap(track.yaw))
    return VehicleTrajectory(track.vehicle_id, grid.copy(), p, v, a, yaw)


def acceleration_from_velocity(t: np.ndarray, v: np.ndarray, window_s: float = 0.15) -> np.ndarray:
    """a ≈ dv/dt by central differences over ±window_s/2 (telemetry has no acceleration)."""
    if len(t) < 3:
        return np.zeros_like(v)
    dt = float(np.median(np.diff(t)))
    half = max(1, int(round(window_s / (2 * dt))))
    a = np.zeros_like(v)
    idx = np.arange(len(t))
    lo = np.clip(idx - half, 0, len(t) - 1)
    hi = np.clip(idx + half, 0, len(t) - 1)
    span = t[hi] - t[lo]
    span[span <= 0] = np.inf
    a = (v[hi] - v[lo]) / span[:, None]
    return a


def box_signed_distance(points: np.ndarray, box: Box) -> np.ndarray:
    """Signed distance of each point (K, 3) to ``box``: > 0 outside (Euclidean gap to the box),
    < 0 inside (minus the distance to the nearest face)."""
    lo, hi = box.lo, box.hi
    outside_gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    gap = np.linalg.norm(outside_gap, axis=1)
    depth = np.min(np.minimum(points - lo, hi - points), axis=1)
    return np.where(np.any(outside_gap > 0, axis=1), gap, -np.maximum(depth, 0.0))


@dataclass
class PairDistance:
    vehicles: tuple[str, str]
    minimum: float
    time: float
    threshold: float

    @property
    def ok(self) -> bool:
        return self.minimum >= self.threshold


@dataclass
class Clearance:
    vehicle_id: str
    obstacle_id: str
    minimum: float
    time: float

    @property
    def ok(self) -> bool:
        return self.minimum > 0


@dataclass
class SweepStandoff:
    vehicle_id: str
    blade_id: str
    side_id: str
    start: float
    end: float
    minimum: float
    maximum: float
    band: tuple[float, float]

    @property
    def ok(self) -> bool:
        return self.band[0] < self.minimum and self.maximum < self.band[1]


@dataclass
class LimitUse:
    vehicle_id: str
    max_speed: tuple[float, float, float]
    max_accel: tuple[float, float, float]
    speed_limit: tuple[float, float, float]
    accel_limit: tuple[float, float, float]
    tolerance: float = 1e-6

    @property
    def ok(self) -> bool:
        return all(
            m <= lim * (1 + self.tolerance) + self.tolerance
            for m, lim in zip(
                (*self.max_speed, *self.max_accel), (*self.speed_limit, *self.accel_limit),
                strict=True,
            )
        )


@dataclass
class Tracking:
    vehicle_id: str
    rms: float
    maximum: float
    time_of_max: float


@dataclass
class SafetyMetrics:
    pairs: list[PairDistance] = field(default_factory=list)
    clearances: list[Clearance] = field(default_factory=list)
    sweeps: list[SweepStandoff] = field(default_factory=list)
    limits: list[LimitUse] = field(default_factory=list)
    tracking: list[Tracking] = field(default_factory=list)


def mutual_distances(
    mission: Mission, tracks: dict[str, VehicleTrajectory]
) -> list[PairDistance]:
    out = []
    for a, b in itertools.combinations(sorted(tracks), 2):
        ta, tb = tracks[a], tracks[b]
        n = min(len(ta.t), len(tb.t))
        if n == 0:
            continue
        d = np.linalg.norm(ta.p[:n] - tb.p[:n], axis=1)
        k = int(np.argmin(d))
        out.append(PairDistance((a, b), float(d[k]), float(ta.t[k]), mission.safety.separation))
    return out


def obstacle_clearances(
    mission: Mission, tracks: dict[str, VehicleTrajectory]
) -> list[Clearance]:
    out = []
    for vid, track in sorted(tracks.items()):
        if len(track.t) == 0:
            continue
        for obstacle in mission.obstacles:
            d = box_signed_distance(track.p, obstacle)
            k = int(np.argmin(d))
            out.append(Clearance(vid, obstacle.id, float(d[k]), float(track.t[k])))
    return out


def sweep_standoffs(
    mission: Mission,
    tracks: dict[str, VehicleTrajectory],
    assignment: dict[str, list[TaskVisit]],
) -> list[SweepStandoff]:
    """Stand-off n·(p − s) of each drone over each of its sweep windows (eq. 3f band)."""
    sides = {(b.id, s.id): (b, s) for b in mission.blades for s in b.sides}
    out = []
    for vid, visits in sorted(assignment.items()):
        track = tracks.get(vid)
        if track is None or len(track.t) == 0:
            continue
        for visit in visits:
            if visit.kind != "blade" or visit.side_id is None:
                continue
            blade, side = sides[(visit.task_id, visit.side_id)]
            sel = (track.t >= visit.start - 1e-9) & (track.t <= visit.end + 1e-9)
            if not np.any(sel):
                continue
            d = (track.p[sel] - np.asarray(side.surface_point)) @ np.asarray(side.normal)
            out.append(SweepStandoff(vid, blade.id, side.id, visit.start, visit.end,
                                     float(d.min()), float(d.max()), blade.band))
    return out


def limit_use(mission: Mission, tracks: dict[str, VehicleTrajectory]) -> list[LimitUse]:
    out = []
    for vid, track in sorted(tracks.items()):
        vehicle = mission.vehicle(vid)
        vel, acc = vehicle.limits.velocity, vehicle.limits.acceleration
        speed = np.max(np.abs(track.v), axis=0) if len(track.t) else np.zeros(3)
        accel = np.max(np.abs(track.a), axis=0) if len(track.t) else np.zeros(3)
        speed_limit = np.maximum(np.abs(vel.lo), vel.hi)
        accel_limit = np.maximum(np.abs(acc.lo), acc.hi)
        out.append(LimitUse(vid, tuple(map(float, speed)), tuple(map(float, accel)),
                            tuple(map(float, speed_limit)), tuple(map(float, accel_limit))))
    return out


def tracking_errors(
    flown: dict[str, VehicleTrajectory], planned: dict[str, VehicleTrajectory]
) -> list[Tracking]:
    """||p̃_d(t_k) − p*_d(t_k)|| on the flown samples (the plan interpolated at each t)."""
    out = []
    for vid, track in sorted(flown.items()):
        plan = planned.get(vid)
        if plan is None or len(track.t) == 0:
            continue
        ref = np.column_stack([np.interp(track.t, plan.t, plan.p[:, j]) for j in range(3)])
        err = np.linalg.norm(track.p - ref, axis=1)
        k = int(np.argmax(err))
        out.append(Tracking(vid, float(np.sqrt(np.mean(err**2))), float(err[k]),
                            float(track.t[k])))
    return out


def safety_metrics(
    mission: Mission,
    tracks: dict[str, VehicleTrajectory],
    assignment: dict[str, list[TaskVisit]],
    planned: dict[str, VehicleTrajectory] | None = None,
) -> SafetyMetrics:
    return SafetyMetrics(
        pairs=mutual_distances(mission, tracks),
        clearances=obstacle_clearances(mission, tracks),
        sweeps=sweep_standoffs(mission, tracks, assignment),
        limits=limit_use(mission, tracks),
        tracking=tracking_errors(tracks, planned) if planned else [],
    )
