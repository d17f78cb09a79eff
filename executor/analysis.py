"""How well a flown mission satisfied its specification (the paper's §5 figures, for a flight).

The flown tracks of a flight log (mission ENU, telemetry times) are resampled onto the mission
grid t_k = k·Ts, k = 0..N' (N' = N, or the last sample flown when the log is truncated), and the
mission's formula φ (eq. 2, :mod:`planning.specs`) is evaluated on them with the EXACT robustness
semantics, overall and per sub-specification, next to the plan's values. Acceleration, which
telemetry does not carry, is dv/dt by central differences.

Task service is read from the flown tracks: drone d served target q during the longest run of
samples with p_d ∈ box_q (eq. 3e), and blade side s during the longest run with p_d in the
coverage box and n_s·(p_d − s_s) ∈ (Γ_bla − ε, Γ_bla + ε) (eq. 3f); a task counts as done when
that run lasts at least its dwell / sweep time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from executor.analysis_metrics import (
    SafetyMetrics,
    acceleration_from_velocity,
    resample,
    safety_metrics,
)
from planning.mission import Mission
from planning.replan import longest_run, task_units
from planning.specs import MissionSpec, SubSpecRobustness
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory

LOST_AFTER_S = 1.0  # a track ending this much before the longest is a lost drone's


class AnalysisError(ValueError):
    """A file that cannot be analysed; ``str()`` is one line naming the file."""


@dataclass
class SpecResult:
    name: str
    category: str
    flown: float
    worst_time: float
    planned: float | None
    vehicle: str | None

    @property
    def satisfied(self) -> bool:
        return self.flown > 0


@dataclass
class TaskService:
    task_id: str
    side_id: str | None
    required: float
    vehicle: str | None
    start: float | None
    duration: float

    @property
    def done(self) -> bool:
        return self.vehicle is not None and self.duration + 1e-9 >= self.required


@dataclass
class Replan:
    t: float
    vehicle: str | None
    trigger_deviation: float | None
    latency: float | None
    result: str
    robustness: float | None


@dataclass
class LinkSummary:
    vehicle_id: str
    loss_pct: float | None
    latency_ms: float | None
    max_heartbeat_age: float | None


@dataclass
class Analysis:
    """The report of one flight (or one plan)."""

    source: str
    kind: str  # "flight" | "plan"
    mission: Mission
    truncated: bool
    horizon_flown: float
    robustness: float
    planned_robustness: float | None
    weighted_robustness: float | None
    specs: list[SpecResult]
    tasks: list[TaskService]
    safety: SafetyMetrics
    replans: list[Replan] = field(default_factory=list)
    losses: list[dict[str, Any]] = field(default_factory=list)
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    links: list[LinkSummary] = field(default_factory=list)
    flown: dict[str, VehicleTrajectory] = field(default_factory=dict)
    planned: dict[str, VehicleTrajectory] = field(default_factory=dict)
    assignment: dict[str, list[TaskVisit]] = field(default_factory=dict)

    @property
    def satisfied(self) -> bool:
        return (not self.truncated) and self.robustness > 0 and all(t.done for t in self.tasks)

    def to_json(self) -> dict[str, Any]:
        """Machine-readable report (``executor analyze --json``)."""
        return {
            "source": self.source,
            "kind": self.kind,
            "mission": self.mission.name,
            "truncated": self.truncated,
            "horizon_flown_s": self.horizon_flown,
            "satisfied": self.satisfied,
            "robustness": _finite(self.robustness),
            "planned_robustness": _finite(self.planned_robustness),
            "weighted_robustness": _finite(self.weighted_robustness),
            "specs": {s.name: {"flown": _finite(s.flown), "planned": _finite(s.planned),
                               "worst_time_s": s.worst_time, "vehicle": s.vehicle,
                               "category": s.category} for s in self.specs},
            "tasks": [{**asdict(t), "done": t.done} for t in self.tasks],
            "safety": {
                "mutual_distance": [{"pair": list(p.vehicles), "min": p.minimum, "time_s": p.time,
                                     "threshold": p.threshold, "ok": p.ok}
                                    for p in self.safety.pairs],
                "obstacle_clearance": [{"vehicle": c.vehicle_id, "obstacle": c.obstacle_id,
                                        "min": c.minimum, "time_s": c.time, "ok": c.ok}
                                       for c in self.safety.clearances],
                "blade_standoff": [{**asdict(s), "ok": s.ok} for s in self.safety.sweeps],
                "limits": [{**asdict(u), "ok": u.ok} for u in self.safety.limits],
                "tracking": [asdict(t) for t in self.safety.tracking],
            },
            "replans": [asdict(r) for r in self.replans],
            "losses": self.losses,
            "failsafes": self.failsafes,
            "links": [asdict(link) for link in self.links],
        }


def _finite(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def task_service(mission: Mission, tracks: dict[str, VehicleTrajectory]) -> list[TaskService]:
    """Which drone served each target and blade side, when and for how long (see module doc).

    "Inside" is :meth:`planning.replan.TaskUnit.inside`, the same test the monitor uses in
    flight. A run of n samples inside spans (n − 1)·Ts seconds, matching □_[0, n_ins] over
    n_ins + 1 samples in :mod:`planning.specs`.
    """
    out: list[TaskService] = []
    for unit in task_units(mission).values():
        chosen: tuple[str | None, float | None, float] = (None, None, 0.0)
        for vid in mission.capable_vehicles(unit.requires):
            track = tracks.get(vid)
            if track is None or len(track.t) == 0:
                continue
            start, length = longest_run(unit.inside(track.p))
            duration = (length - 1) * mission.ts if length > 0 else 0.0
            if length > 0 and duration > chosen[2] - 1e-12:
                chosen = (vid, float(track.t[start]), duration)
        side = unit.id if unit.kind == "side" else None
        out.append(TaskService(unit.task, side, unit.duration, *chosen))
    return out


def _spec_results(
    spec: MissionSpec,
    flown: dict[str, np.ndarray],
    planned: dict[str, np.ndarray] | None,
) -> list[SpecResult]:
    rows: list[SubSpecRobustness] = spec.breakdown(flown)
    plan_values = spec.robustness_by_spec(planned) if planned is not None else {}
    return [
        SpecResult(r.name, r.category, r.robustness, r.worst_time, plan_values.get(r.name),
                   r.vehicle)
        for r in rows
    ]


def analyze_tracks(
    mission: Mission,
    flown: dict[str, VehicleTrajectory],
    planned: dict[str, VehicleTrajectory],
    assignment: dict[str, list[TaskVisit]],
    *,
    source: str,
    kind: str,
    truncated: bool = False,
) -> Analysis:
    """Evaluate φ on tracks already on (a prefix of) the mission grid."""
    n_flown = max(len(tr.t) for tr in flown.values()) if flown else 0
    if n_flown < 2:
        raise AnalysisError(f"{source}: fewer than two mission samples were flown")
    n_full = mission.timing.steps + 1
    # A drone whose track ends more than LOST_AFTER before the others (lost, crashed) is judged
    # on what it flew, outside φ: the survivors must still satisfy every task of φ. The others
    # are evaluated on their common prefix.
    lost_after = int(round(LOST_AFTER_S / mission.ts))
    dropped = [vid for vid, tr in flown.items() if len(tr.t) < n_flown - lost_after]
    kept = {vid: tr for vid, tr in flown.items() if vid not in dropped}
    n = min(min(len(tr.t) for tr in kept.values()), n_full)
    if n < 2:
        raise AnalysisError(f"{source}: fewer than two mission samples were flown")
    horizon = (n - 1) * mission.ts
    truncated = truncated or n < n_full
    flown_all = dict(flown)
    flown = {vid: _head(tr, n) for vid, tr in kept.items()}
    vehicles = [v for v in mission.vehicle_ids if v in flown]
    # tasks no kept drone may serve cannot be part of φ: they show as not done in ``tasks``
    tasks = [t.id for t in (*mission.targets, *mission.blades)
             if any(v in vehicles for v in mission.capable_vehicles(t.requires))]
    spec = MissionSpec.build(mission, vehicles=vehicles, tasks=tasks, horizon=horizon,
                             fixed_positions=None)
    flown_p = {vid: flown[vid].p for vid in vehicles}
    planned_p = None
    if planned and all(vid in planned and len(planned[vid].t) >= n for vid in vehicles):
        planned_p = {vid: planned[vid].p[:n] for vid in vehicles}
    robustness = spec.robustness(flown_p)
    weighted = spec.robustness(flown_p, weighted=True) if mission.weights else None
    return Analysis(
        source=source,
        kind=kind,
        mission=mission,
        truncated=truncated,
        horizon_flown=horizon,
        robustness=robustness,
        planned_robustness=spec.robustness(planned_p) if planned_p is not None else None,
        weighted_robustness=weighted,
        specs=_spec_results(spec, flown_p, planned_p),
        tasks=task_service(mission, flown_all),
        safety=safety_metrics(mission, flown_all, assignment, planned or None),
        flown=flown_all,
        planned=planned,
        assignment=assignment,
    )


def _head(track: VehicleTrajectory, n: int) -> VehicleTrajectory:
    return VehicleTrajectory(track.vehicle_id, track.t[:n], track.p[:n], track.v[:n],
                             track.a[:n], track.yaw[:n])


def analyze_plan(plan: Plan, source: str) -> Analysis:
    """A plan analysed as if flown perfectly (flown = planned)."""
    return analyze_tracks(plan.mission, dict(plan.trajectories), dict(plan.trajectories),
                          plan.assignment, source=source, kind="plan")


def flown_tracks(mission: Mission, log: Any) -> dict[str, VehicleTrajectory]:
    """Each vehicle's state samples from mission time 0 on, resampled onto the grid."""
    tracks: dict[str, VehicleTrajectory] = {}
    ts = mission.ts
    for vid in mission.vehicle_ids:
        vlog = log.vehicles.get(vid)
        if vlog is None or len(vlog.t) < 2:
            continue
        t = np.asarray(vlog.t, dtype=float)
        order = np.argsort(t, kind="stable")
        t = t[order]
        p = np.asarray(vlog.position, dtype=float)[order]
        v = np.asarray(vlog.velocity, dtype=float)[order]
        yaw = np.asarray(vlog.yaw, dtype=float)[order]
        good = np.isfinite(t) & np.all(np.isfinite(p), axis=1)
        t, p, v, yaw = t[good], p[good], v[good], yaw[good]
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        t, p, v, yaw = t[keep], p[keep], v[keep], yaw[keep]
        if len(t) < 2 or t[-1] < 0:
            continue
        v = np.where(np.isfinite(v), v, 0.0)
        a = acceleration_from_velocity(t, v)
        raw = VehicleTrajectory(vid, t, p, v, a, np.where(np.isfinite(yaw), yaw, 0.0))
        last = min(t[-1], mission.horizon)
        steps = int(math.floor(last / ts + 1e-9))
        if steps < 1 or t[0] > ts:
            continue
        grid = np.arange(steps + 1) * ts
        tracks[vid] = resample(raw, grid)
    return tracks


def _events_summary(log: Any) -> tuple[list[Replan], list[dict[str, Any]], list[dict[str, Any]]]:
    replans: list[Replan] = []
    losses: list[dict[str, Any]] = []
    failsafes: list[dict[str, Any]] = []
    for e in log.events:
        if e.kind == "replan":
            f = e.fields
            replans.append(Replan(e.t, e.vehicle, f.get("deviation"), f.get("latency"),
                                  str(f.get("result", "")), f.get("robustness")))
        elif e.kind in ("vehicle_lost", "lost"):
            losses.append({"t": e.t, "vehicle": e.vehicle, "text": e.text, **e.fields})
        elif e.kind in ("failsafe", "offboard_lost", "tasks_dropped") or e.level in (
                "error", "critical"):
            failsafes.append({"t": e.t, "vehicle": e.vehicle, "kind": e.kind, "text": e.text})
    return replans, losses, failsafes


def _link_summary(log: Any) -> list[LinkSummary]:
    out = []
    for vid, vlog in sorted(log.vehicles.items()):
        if not vlog.link:
            out.append(LinkSummary(vid, None, None, None))
            continue
        last = vlog.link[-1]
        latencies = [r.get("latency_ms") or r.get("rtt_ms") for r in vlog.link]
        latencies = [x for x in latencies if isinstance(x, int | float) and math.isfinite(x)]
        ages = [r.get("heartbeat_age") for r in vlog.link]
        ages = [x for x in ages if isinstance(x, int | float) and math.isfinite(x)]
        loss = last.get("loss_pct")
        if loss is None and isinstance(last.get("loss"), int | float):
            loss = 100.0 * float(last["loss"])
        out.append(LinkSummary(vid, loss, float(np.median(latencies)) if latencies else None,
                               max(ages) if ages else None))
    return out


def analyze_file(path: str | Path) -> Analysis:
    """Analyse a flight log or a plan file (``executor analyze``)."""
    from executor.flightlog import read_flight_log
    from planning.plan_io import PlanFileError, read_plan

    path = Path(path)
    if not path.exists():
        raise AnalysisError(f"{path}: no such file")
    with path.open("rb") as stream:
        if stream.read(8) != b"\x89MCAP0\r\n":
            raise AnalysisError(f"{path}: not a flight log or plan file (not MCAP)")
    try:
        log = read_flight_log(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure means "not a flight log"
        raise AnalysisError(f"{path}: not a flight log or plan file ({exc})") from None
    if not log.meta:
        try:
            return analyze_plan(read_plan(path), str(path))
        except PlanFileError as exc:
            raise AnalysisError(f"{path}: not a flight log, and not a plan: {exc}") from None
    plan = log.plan
    if not isinstance(plan, Plan):
        raise AnalysisError(f"{path}: not a flight log (no readable plan recorded)")
    flown = flown_tracks(plan.mission, log)
    if not flown:
        raise AnalysisError(f"{path}: the mission was never flown (no samples after t = 0)")
    analysis = analyze_tracks(plan.mission, flown, dict(plan.trajectories), plan.assignment,
                              source=str(path), kind="flight", truncated=log.truncated)
    analysis.replans, analysis.losses, analysis.failsafes = _events_summary(log)
    analysis.links = _link_summary(log)
    return analysis
