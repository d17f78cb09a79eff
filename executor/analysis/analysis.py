"""How well a flown mission satisfied its specification (the paper's §5 figures, for a flight).

The flown tracks of a flight log (mission ENU, telemetry times) are resampled onto the mission
grid t_k = k·Ts, k = 0..N' (N' = N, or the last sample flown when the log is truncated), and the
mission's formula φ (eq. 2, :mod:`planning.specs`) is evaluated on them with the EXACT robustness
semantics, overall and per sub-specification, next to the plan's values. Acceleration, which
telemetry does not carry, is the derivative of the estimated velocity through a Savitzky-Golay
filter matched to the vehicles' bandwidth (:data:`executor.analysis.metrics.ACCEL_METHOD`).

Task service is :mod:`planning.task_service` (the one definition the monitor uses too): a unit
is served by the first drone whose run of samples inside it reaches its dwell / sweep time on
the grid, as the STL formula judges it.

Next to the exact robustness ρ the smooth robustness ρ̃ (eq. 5, the optimiser's objective, with
the mission's smoothing) is reported, flown and planned.

Tracking is measured against the plan (what the formula was planned on): error ||p̃ − p*||
(median, max), the best-fit time lag of the flown path behind it and the heading error; and
against the reference actually streamed (the mission-phase setpoints of the log: the plan with
any splices or time lead), shown when it left the plan. Next to the best-fit lag stands the
flight's own drag feed-forward estimate (``/vehicles/<id>/drag``, :class:`DragSummary`): the
final k and the residual lag the flight measured while flying. Velocity and
acceleration are compared per axis with the drone's asymmetric bounds, within a tolerance
derived from the tracking error (:func:`executor.analysis.metrics.limit_use`).

An operator interrupt during the mission (Ctrl-C) ends the evaluation at its time:
INTERRUPTED (:attr:`Analysis.verdict`), neither SATISFIED nor VIOLATED.

A log whose executor clock runs backwards (a state or setpoint ``t`` more than
``BACKWARDS_TOLERANCE_S`` before the previous one of the same vehicle, in file order) is refused
(:class:`AnalysisError`): the executor's clock is monotonic, so such a file was not written by one
flight as recorded (edited, concatenated or corrupted) and no honest verdict can be given on it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from executor.analysis.estimator import Cause, EstimatorReport, causes, estimator_report
from executor.analysis.metrics import (
    SafetyMetrics,
    acceleration_from_velocity,
    resample,
    safety_metrics,
)
from executor.analysis.vehicle_clock import (
    HEADING_RESET_LEAD_S,
    retime_headings,
    retime_tracking,
    vehicle_heading,
)
from planning.mission import Mission
from planning.specs import MissionSpec, SubSpecRobustness
from planning.task_service import TaskService, task_service
from planning.trajectory import Plan, TaskVisit, VehicleTrajectory

_log = logging.getLogger(__name__)

LOST_AFTER_S = 1.0  # a track ending this much before the longest is a lost drone's
# executor-clock seconds a vehicle's state / setpoint time may step back in file order: records
# of one vehicle are queued by two threads (receiver, event dispatch), so their order may differ
# from their times by a few milliseconds of wall time, times the speedup (<= ~20)
BACKWARDS_TOLERANCE_S = 0.25

__all__ = ["Analysis", "AnalysisError", "DragSummary", "SpecResult", "TaskService",
           "VehicleSummary", "analyze_file", "drag_summaries",
           "analyze_plan", "analyze_tracks", "flown_tracks", "reference_tracks", "task_service",
           "smooth_robustness"]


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
class DragSummary:
    """The flight's own drag feed-forward estimate of one vehicle (``/vehicles/<id>/drag``,
    :mod:`vehicles.drag`), over the mission evaluated (0 ≤ t ≤ its end): ``k_initial`` (1/s)
    k as the mission started, ``k_final`` the last k, ``lag_final`` (s) the last finite
    residual lag the estimator measured (τ = S_ev / S_vv over its sliding window of motion),
    ``lag_median`` the median of its finite values (None: no motion measured), ``samples``
    the updates of k, ``records`` how many records were evaluated. The analysis's own
    best-fit lag (over the whole mission, :func:`executor.analysis.metrics.best_fit_lag`) is
    in the tracking rows."""

    vehicle_id: str
    k_initial: float
    k_final: float
    lag_final: float | None
    lag_median: float | None
    samples: int
    records: int


@dataclass
class VehicleSummary:
    """One vehicle's figures side by side (``executor analyze``, per vehicle): tracking against
    the plan (median, max [m]), the best-fit lag of the flown path behind the plan [s], the
    heading error (median, max [°]; ``heading_clock``: timed by the vehicle's clock or by
    arrival) and the flight's drag estimate (k, residual lag)."""

    vehicle_id: str
    tracking_median: float | None
    tracking_max: float | None
    lag_best_fit: float | None
    heading_median_deg: float | None
    heading_max_deg: float | None
    drag_k: float | None
    drag_lag: float | None
    drag_lag_median: float | None
    heading_clock: str = "arrival"
    heading_arrival_median_deg: float | None = None  # by arrival, when timed by the vehicle
    heading_arrival_max_deg: float | None = None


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
    smooth_robustness: float | None = None  # ρ̃ of the flown tracks (eq. 5, mission's λ)
    planned_smooth_robustness: float | None = None
    setpoints_differ: bool = False  # the setpoints streamed left the plan (splices, lead)
    # mission time of the operator's interrupt (Ctrl-C) when the flight was interrupted during
    # the mission: the mission is evaluated up to it (what came after is the landing the
    # interrupt asked for, not the plan): INTERRUPTED, neither SATISFIED nor VIOLATED
    interrupted_at: float | None = None
    drag: list[DragSummary] = field(default_factory=list)  # per vehicle with a drag topic
    # vehicles whose simulation could not keep its speed-up (a mock that slipped): what it
    # said. The flight then did not run as commanded in time: the verdict is no measurement
    slipped: dict[str, str] = field(default_factory=dict)
    # the flight's bring-down: the least distance between any two vehicles while they held
    # and landed (the flight's ``landing_separation`` event: separation Γ_dis m, min_m, ok,
    # pairs), None when the log has none
    landing_separation: dict[str, Any] | None = None
    # a plan: every reason ``fly`` would refuse to fly it (the plan gate), empty if none
    refusals: list[str] = field(default_factory=list)
    # the vehicles' estimators (resets, height against the rangefinder, ground contacts) and
    # the figures they explain (:mod:`executor.analysis.estimator`); None for a plan
    estimator: EstimatorReport | None = None
    causes: list[Cause] = field(default_factory=list)

    @property
    def measured(self) -> bool:
        """False when a simulated vehicle slipped: the figures are not a measurement."""
        return not self.slipped

    def slip_note(self) -> str | None:
        """``not a measurement: the simulation slipped (uav3: …)``, or None."""
        if not self.slipped:
            return None
        what = "; ".join(f"{vid}: {text}" for vid, text in sorted(self.slipped.items()))
        return (f"not a measurement: the simulation slipped ({what}); fly again at a lower "
                "--speedup")

    @property
    def satisfied(self) -> bool:
        return ((not self.truncated) and self.robustness > 0 and all(t.done for t in self.tasks)
                and not self.refusals)

    @property
    def verdict(self) -> str:
        """INTERRUPTED (an operator interrupt during the mission: evaluated up to it),
        TRUNCATED (the log ends before the horizon), SATISFIED or VIOLATED."""
        if self.interrupted_at is not None:
            return "INTERRUPTED"
        if self.truncated:
            return "TRUNCATED"
        return "SATISFIED" if self.satisfied else "VIOLATED"

    def vehicle_summaries(self) -> list[VehicleSummary]:
        """Per vehicle of the mission (flown or in a tracking / drag row): tracking, best-fit
        lag and heading against the plan next to the flight's drag estimate."""
        tracking = {t.vehicle_id: t for t in self.safety.tracking}
        drag = {d.vehicle_id: d for d in self.drag}
        out = []
        for vid in self.mission.vehicle_ids:
            tr, dr = tracking.get(vid), drag.get(vid)
            if tr is None and dr is None:
                continue
            out.append(VehicleSummary(
                vid,
                None if tr is None else _finite(tr.median),
                None if tr is None else _finite(tr.maximum),
                None if tr is None else _finite(tr.lag),
                None if tr is None else _finite(tr.heading_median_deg),
                None if tr is None else _finite(tr.heading_max_deg),
                None if dr is None else _finite(dr.k_final),
                None if dr is None else _finite(dr.lag_final),
                None if dr is None else _finite(dr.lag_median),
                "arrival" if tr is None else tr.heading_clock,
                None if tr is None else _finite(tr.heading_arrival_median_deg),
                None if tr is None else _finite(tr.heading_arrival_max_deg)))
        return out

    def to_json(self) -> dict[str, Any]:
        """Machine-readable report (``executor analyze --json``)."""
        return {
            "source": self.source,
            "kind": self.kind,
            "mission": self.mission.name,
            "verdict": self.verdict,
            "truncated": self.truncated,
            "interrupted_at_s": self.interrupted_at,
            "slipped": dict(self.slipped),
            "refusals": list(self.refusals),
            "landing_separation": self.landing_separation,
            "horizon_flown_s": self.horizon_flown,
            "satisfied": self.satisfied,
            "robustness": _finite(self.robustness),
            "planned_robustness": _finite(self.planned_robustness),
            "weighted_robustness": _finite(self.weighted_robustness),
            "smooth_robustness": _finite(self.smooth_robustness),
            "planned_smooth_robustness": _finite(self.planned_smooth_robustness),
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
                "limits": [{**asdict(u), "speed_use": u.speed_use, "accel_use": u.accel_use,
                            "within_bounds": u.within_bounds, "ok": u.ok}
                           for u in self.safety.limits],
                "tracking": [asdict(t) for t in self.safety.tracking],
                "tracking_setpoints": [asdict(t) for t in self.safety.tracking_setpoints],
                "setpoints_differ_from_plan": self.setpoints_differ,
            },
            "vehicles": {v.vehicle_id: {k: val for k, val in asdict(v).items()
                                        if k != "vehicle_id"}
                         for v in self.vehicle_summaries()},
            "drag": [asdict(d) for d in self.drag],
            "replans": [asdict(r) for r in self.replans],
            "losses": self.losses,
            "failsafes": self.failsafes,
            "links": [asdict(link) for link in self.links],
            "estimator": self.estimator.to_json() if self.estimator is not None else None,
            "causes": [asdict(c) for c in self.causes],
        }


def _finite(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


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
    reference: dict[str, VehicleTrajectory] | None = None,
) -> Analysis:
    """Evaluate φ on tracks already on (a prefix of) the mission grid; tracking is measured
    against ``reference`` (default: the plan)."""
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
        safety=safety_metrics(mission, flown_all, assignment, planned or None, reference or None,
                              flown=kind == "flight"),
        flown=flown_all,
        planned=planned,
        assignment=assignment,
        smooth_robustness=smooth_robustness(spec, flown_p),
        planned_smooth_robustness=(smooth_robustness(spec, planned_p)
                                   if planned_p is not None else None),
        setpoints_differ=_differs(planned, reference),
    )


def _differs(planned: dict[str, VehicleTrajectory] | None,
             reference: dict[str, VehicleTrajectory] | None, tolerance: float = 0.01) -> bool:
    """Whether the setpoints streamed left the plan anywhere by more than ``tolerance`` m (a
    splice, a time lead): then tracking against them is reported as well."""
    if not planned or not reference:
        return False
    for vid, ref in reference.items():
        plan = planned.get(vid)
        if plan is None or len(ref.t) == 0:
            continue
        p = np.column_stack([np.interp(ref.t, plan.t, plan.p[:, j]) for j in range(3)])
        if float(np.max(np.linalg.norm(ref.p - p, axis=1))) > tolerance:
            return True
    return False


def smooth_robustness(spec: MissionSpec, positions: dict[str, np.ndarray]) -> float | None:
    """ρ̃_φ at t_0 (eq. 5) with the smoothing the planner uses for this mission (the spec's own
    default: ``mission.planner``), or None if it cannot be evaluated. The one place analysis
    calls the smooth semantics: adapt here when the planner's smoothing parameters change."""
    try:
        value = float(spec.smooth_robustness(positions))
    except Exception:  # noqa: BLE001 - a report line, never a reason to fail the analysis
        _log.debug("smooth robustness not evaluated", exc_info=True)
        return None
    return value if math.isfinite(value) else None


def _head(track: VehicleTrajectory, n: int) -> VehicleTrajectory:
    return VehicleTrajectory(track.vehicle_id, track.t[:n], track.p[:n], track.v[:n],
                             track.a[:n], track.yaw[:n])


# plan gate checks whose failure means the file is not a usable plan at all (bad input, as
# ``fly`` refuses it): a trajectory missing, empty, non-finite or whose time does not increase
MALFORMED_PLAN_CHECKS = ("vehicles", "finite", "time", "mission")


def analyze_plan(plan: Plan, source: str) -> Analysis:
    """A plan analysed as if flown perfectly (flown = planned), after the checks ``fly``
    applies before flying it (:func:`executor.flight.plan_gate.check_plan`): a malformed plan
    (:data:`MALFORMED_PLAN_CHECKS`) raises :class:`AnalysisError` (bad input), any other
    reason ``fly`` would refuse it for (marked infeasible, outside the workspace or its home
    box, faster than the mission's limits) is in :attr:`Analysis.refusals` and the plan is
    not satisfied."""
    from executor.flight.plan_gate import check_plan

    gate = check_plan(plan)
    malformed = [p.text for p in gate.problems if p.check in MALFORMED_PLAN_CHECKS]
    if malformed:
        more = f" (and {len(malformed) - 1} more)" if len(malformed) > 1 else ""
        raise AnalysisError(f"{source}: trajectories: {malformed[0]}{more}; not a plan "
                            "that can be analysed or flown")
    analysis = analyze_tracks(plan.mission, dict(plan.trajectories), dict(plan.trajectories),
                              plan.assignment, source=source, kind="plan")
    analysis.refusals = [p.text for p in gate.problems]
    return analysis


def check_time_order(source: str, topic: str, t: np.ndarray) -> None:
    """:class:`AnalysisError` if ``t`` (in file order) steps back more than
    ``BACKWARDS_TOLERANCE_S`` (see the module docstring)."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return
    finite = np.isfinite(t)
    tt = t[finite]
    if len(tt) < 2:
        return
    running = np.maximum.accumulate(tt)
    back = running[:-1] - tt[1:]
    i = int(np.argmax(back))
    if back[i] > BACKWARDS_TOLERANCE_S:
        raise AnalysisError(
            f"{source}: time runs backwards in {topic}: t = {tt[i + 1]:.3f} s after "
            f"{running[i]:.3f} s (record {i + 2} of {len(tt)}); not a flight log as written")


def flown_tracks(mission: Mission, log: Any) -> dict[str, VehicleTrajectory]:
    """Each vehicle's state samples from mission time 0 on, resampled onto the grid."""
    tracks: dict[str, VehicleTrajectory] = {}
    ts = mission.ts
    source = str(getattr(log, "path", "flight log"))
    for vid in mission.vehicle_ids:
        vlog = log.vehicles.get(vid)
        if vlog is None or len(vlog.t) < 2:
            continue
        t = np.asarray(vlog.t, dtype=float)
        check_time_order(source, f"/vehicles/{vid}/state", t)
        order = np.argsort(t, kind="stable")
        t = t[order]
        p = np.asarray(vlog.position, dtype=float)[order]
        v = np.asarray(vlog.velocity, dtype=float)[order]
        yaw = np.asarray(vlog.yaw, dtype=float)[order]
        bad = np.isfinite(t) & ~np.all(np.isfinite(p), axis=1)
        if bad.any():
            # the flight writes a state only with a whole position: a non-finite one is not a
            # flight log as recorded (edited, corrupted); no honest verdict can be given
            i = int(np.argmax(bad))
            raise AnalysisError(
                f"{source}: /vehicles/{vid}/state: position {_vec_text(p[i])} is not finite "
                f"at t = {t[i]:.3f} s; not a flight log as written")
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


def _vec_text(p: np.ndarray) -> str:
    return "[" + ", ".join(f"{float(x):g}" for x in p) + "]"


def interrupt_time(log: Any, horizon: float) -> float | None:
    """Mission time of the first operator interrupt during the mission (0 <= t < T_N), None
    when the mission was not interrupted (or only before it started)."""
    times = [e.t for e in getattr(log, "events", []) if e.kind == "interrupt"
             and isinstance(e.t, int | float) and math.isfinite(e.t)]
    t = min(times) if times else None
    return t if t is not None and 0.0 <= t < horizon else None


def _cut(tracks: dict[str, VehicleTrajectory], t_end: float,
         ts: float) -> dict[str, VehicleTrajectory]:
    """The grid tracks up to mission time ``t_end`` (its grid sample included)."""
    n = int(math.floor(t_end / ts + 1e-9)) + 1
    return {vid: _head(tr, min(n, len(tr.t))) for vid, tr in tracks.items()}


def reference_tracks(mission: Mission, log: Any) -> dict[str, VehicleTrajectory]:
    """The reference each vehicle was streamed during the mission (its mission-phase setpoints:
    the plan and the splices of any replan), on the mission grid k = round(t/Ts)."""
    out: dict[str, VehicleTrajectory] = {}
    source = str(getattr(log, "path", "flight log"))
    for vid in mission.vehicle_ids:
        vlog = log.vehicles.get(vid)
        if vlog is None or len(vlog.setpoint_t) == 0:
            continue
        check_time_order(source, f"/vehicles/{vid}/setpoint", vlog.setpoint_t)
        mask = np.array([ph == "mission" for ph in vlog.setpoint_phase], dtype=bool)
        mask &= np.isfinite(vlog.setpoint_t) & np.all(np.isfinite(vlog.setpoint_p), axis=1)
        if mask.sum() < 2:
            continue
        ticks = np.round(np.asarray(vlog.setpoint_t)[mask] / mission.ts).astype(int)
        p, v, a = vlog.setpoint_p[mask], vlog.setpoint_v[mask], vlog.setpoint_a[mask]
        yaw = np.where(np.isfinite(vlog.setpoint_yaw[mask]), vlog.setpoint_yaw[mask], 0.0)
        last: dict[int, int] = {}  # mission tick -> the last row sent for it
        for i, tick in enumerate(ticks.tolist()):
            if 0 <= tick <= mission.timing.steps:
                last[tick] = i
        if len(last) < 2:
            continue
        k = np.array(sorted(last))
        idx = np.array([last[x] for x in k])
        out[vid] = VehicleTrajectory(vid, k * mission.ts, p[idx], np.nan_to_num(v[idx]),
                                     np.nan_to_num(a[idx]), yaw[idx])
    return out


# what a simulated vehicle says when it cannot keep its speed-up: sitl_mock's STATUSTEXT
# "SIM_SLIP speedup K behind S s" (and its older console line "cannot keep up with speedup")
SLIP_MARKERS = ("SIM_SLIP", "cannot keep up with speedup")


def simulation_slips(log: Any, horizon: float | None = None) -> dict[str, str]:
    """{vehicle: the last slip report} from the log's STATUSTEXT events (:data:`SLIP_MARKERS`)
    sent during the mission (mission time 0 … ``horizon`` + 1 s; a slip while booting, arming
    or landing does not touch the verdict, which judges the mission); every one without
    ``horizon``."""
    out: dict[str, str] = {}
    for e in log.events:
        if horizon is not None and not (0.0 <= e.t <= horizon + 1.0):
            continue
        if e.kind == "statustext" and e.vehicle and any(m in e.text for m in SLIP_MARKERS):
            text = e.text.split(": ", 1)[1] if e.text.startswith(f"{e.vehicle}: ") else e.text
            out[e.vehicle] = text
    return out


def landing_separation(log: Any) -> dict[str, Any] | None:
    """The fields of the log's last ``landing_separation`` event (the bring-down's least
    pairwise distance against Γ_dis), or None."""
    events = [e for e in log.events if e.kind == "landing_separation"]
    if not events:
        return None
    e = events[-1]
    out = {k: e.fields.get(k) for k in ("separation", "min_m", "ok", "pairs")}
    out["text"] = e.text
    return out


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


def drag_summaries(log: Any, t_end: float) -> list[DragSummary]:
    """Each vehicle's ``/vehicles/<id>/drag`` records with mission time 0 ≤ t ≤ ``t_end`` (the
    end of the mission evaluated: the horizon, or the interrupt) summarised (see
    :class:`DragSummary`); vehicles without records in it are left out. A log without a
    mission start has no mission times: nothing."""
    if getattr(log, "mission_start", None) is None:
        return []
    out = []
    for vid, vlog in sorted(log.vehicles.items()):
        t = np.asarray(getattr(vlog, "drag_t", ()), dtype=float)
        if len(t) == 0:
            continue
        k = np.asarray(vlog.drag_k, dtype=float)
        lag = np.asarray(vlog.drag_lag, dtype=float)
        samples = np.asarray(vlog.drag_samples)
        ok = np.isfinite(t) & np.isfinite(k)
        sel = ok & (t >= -1e-9) & (t <= t_end + 1e-9)
        if not sel.any():
            continue
        before = np.flatnonzero(ok & (t < -1e-9))  # k at the start: the last record before it
        k_initial = float(k[before[-1]]) if len(before) else float(k[sel][0])
        k, lag, samples = k[sel], lag[sel], samples[sel]
        finite = lag[np.isfinite(lag)]
        out.append(DragSummary(
            vid, k_initial, float(k[-1]),
            float(finite[-1]) if len(finite) else None,
            float(np.median(finite)) if len(finite) else None,
            int(samples[-1]), int(sel.sum())))
    return out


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
    from executor.errors import InputError
    from executor.files import mcap_input
    from executor.log.flightlog import read_flight_log
    from planning.plan_io import PlanFileError, read_plan

    try:
        path = mcap_input(path, "flight log or plan")
    except InputError as exc:
        raise AnalysisError(str(exc)) from None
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
    reference = reference_tracks(plan.mission, log)
    t_int = interrupt_time(log, plan.mission.horizon)
    if t_int is not None:  # evaluated up to the interrupt: the rest is the landing
        flown = _cut(flown, t_int, plan.mission.ts)
        reference = _cut(reference, t_int, plan.mission.ts)
    analysis = analyze_tracks(plan.mission, flown, dict(plan.trajectories), plan.assignment,
                              source=str(path), kind="flight",
                              truncated=log.truncated or t_int is not None,
                              reference=reference or None)
    analysis.interrupted_at = t_int
    analysis.drag = drag_summaries(log, plan.mission.horizon if t_int is None else t_int)
    analysis.replans, analysis.losses, analysis.failsafes = _events_summary(log)
    analysis.links = _link_summary(log)
    analysis.slipped = simulation_slips(log, plan.mission.horizon)
    analysis.landing_separation = landing_separation(log)
    judge_on_vehicle_clock(analysis, log, reference)
    return analysis


def judge_on_vehicle_clock(analysis: Analysis, log: Any,
                           reference: dict[str, VehicleTrajectory]) -> None:
    """Heading and position error on each vehicle's own clock where its ATTITUDE is logged
    (:func:`executor.analysis.vehicle_clock.retime_headings`, ``retime_tracking``), then the
    estimator's resets, height checks and ground contacts over the mission evaluated and the
    causes they name."""
    headings = {vid: vh for vid, vlog in log.vehicles.items()
                if (vh := vehicle_heading(vlog)) is not None}
    t_end = analysis.horizon_flown
    retime_headings(analysis.safety.tracking, analysis.planned, headings, t_end)
    retime_headings(analysis.safety.tracking_setpoints, reference, headings, t_end)
    retime_tracking(analysis.safety.tracking, analysis.planned, log.vehicles, headings, t_end)
    retime_tracking(analysis.safety.tracking_setpoints, reference, log.vehicles, headings, t_end)
    analysis.estimator = estimator_report(log, headings, -HEADING_RESET_LEAD_S, t_end)
    analysis.causes = causes(analysis, analysis.estimator)
