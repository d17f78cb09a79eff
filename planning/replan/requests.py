"""Vehicle states, autopilot limits, replanner settings, requests and results."""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planning.assignment import MilpLimits
from planning.mission import Limits
from planning.optimizer import (
    OptimizerOptions,
)
from planning.trajectory import TaskVisit, VehicleTrajectory

log = logging.getLogger(__name__)


# ---- states and requests ------------------------------------------------------------------------


@dataclass
class DroneState:
    """Position (m), velocity (m/s), acceleration (m/s²) in mission ENU at mission time ``t``."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    t: float = math.nan

    def __post_init__(self) -> None:
        self.p = np.asarray(self.p, dtype=float).reshape(3)
        self.v = np.asarray(self.v, dtype=float).reshape(3)
        self.a = np.asarray(self.a, dtype=float).reshape(3)

    def predict(self, t: float) -> DroneState:
        """Constant-acceleration extrapolation to ``t``: p + v·Δ + a·Δ²/2, v + a·Δ."""
        dt = max(0.0, t - self.t) if math.isfinite(self.t) else 0.0
        return DroneState(self.p + self.v * dt + 0.5 * self.a * dt * dt, self.v + self.a * dt,
                          self.a, t)

    def clipped(self, limits: Limits, ts: float) -> DroneState:
        """v within the limits; a within the limits and so that v + Ts·a stays within them."""
        v = np.clip(self.v, limits.velocity.lo, limits.velocity.hi)
        a = np.clip(self.a, limits.acceleration.lo, limits.acceleration.hi)
        a = np.clip(a, (limits.velocity.lo - v) / ts, (limits.velocity.hi - v) / ts)
        return DroneState(self.p, v, a, self.t)


def reference_state(traj: VehicleTrajectory, k: int) -> DroneState:
    """The reference's sample k (held at its end)."""
    i = min(max(k, 0), len(traj.t) - 1)
    return DroneState(traj.p[i], traj.v[i], traj.a[i], float(traj.t[0] + k * traj.ts))


@dataclass(frozen=True)
class AutopilotLimits:
    """What the vehicle's own autopilot flies: caps on speed and acceleration (m/s, m/s²).

    Read by the flight side from the autopilot's parameters (PX4: MPC_XY_VEL_MAX,
    MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN, MPC_ACC_HOR_MAX, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX;
    ArduCopter: WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN, WPNAV_ACCEL, WPNAV_ACCEL_Z, in
    cm/s and cm/s² there). A setpoint beyond them is clipped by the autopilot's own trajectory
    generator, so the replanner never plans past them: every limit it plans with is
    min(relaxed limit, cap). The horizontal caps bound ‖(x, y)‖ while the optimiser's limits
    are per axis, so each horizontal axis gets cap/√2 (then ‖v_xy‖ <= cap whatever the
    direction); up / down are the ENU +z / −z bounds.
    """

    horizontal_speed: float
    up_speed: float
    down_speed: float
    horizontal_accel: float
    up_accel: float
    down_accel: float

    def __post_init__(self) -> None:
        for name in ("horizontal_speed", "up_speed", "down_speed", "horizontal_accel",
                     "up_accel", "down_accel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"autopilot limit {name} must be a positive number, got {value}")

    def cap(self, limits: Limits) -> Limits:
        """``limits`` with every bound brought within the autopilot's."""
        h_v = self.horizontal_speed / math.sqrt(2.0)
        h_a = self.horizontal_accel / math.sqrt(2.0)
        vel_hi = np.minimum(limits.velocity.hi, [h_v, h_v, self.up_speed])
        vel_lo = np.maximum(limits.velocity.lo, [-h_v, -h_v, -self.down_speed])
        acc_hi = np.minimum(limits.acceleration.hi, [h_a, h_a, self.up_accel])
        acc_lo = np.maximum(limits.acceleration.lo, [-h_a, -h_a, -self.down_accel])
        return Limits.model_validate({
            "velocity": {"min": vel_lo.tolist(), "max": vel_hi.tolist()},
            "acceleration": {"min": acc_lo.tolist(), "max": acc_hi.tolist()}})



@dataclass
class ReplanSettings:
    """Replanner knobs. ``buckets``: pre-built one-drone window lengths (steps);
    ``mission_buckets``: pre-built rest-of-mission / reassignment horizons (fractions of N)."""

    buckets: tuple[int, ...] = (10, 20, 30, 40, 60, 80, 120, 160)
    mission_buckets: tuple[float, ...] = (1 / 3, 2 / 3, 1.0)
    min_window: float = 1.0  # s: the shortest [t_s, t̂] tried
    max_anchors: int = 3  # rejoin candidates before the rest of the mission is replanned
    rest_of_mission: bool = True
    rejoin_tolerance: float = 1e-3  # m, m/s: |p_N − p*(t̂)|, |v_N − v*(t̂)|
    # a smoothness term (μ Σ‖a_{k+1} − a_k‖²) keeps the corrections trackable: without it the
    # optimum of a short window is bang-bang at the relaxed limits (0.5–0.8 m lag in the mock)
    # (IPOPT's "acceptable" stop needs 15 iterations in a row here: these solves end at the
    # exact target or the deadline, and a loose acceptable level would end them before either)
    options: OptimizerOptions = field(default_factory=lambda: OptimizerOptions(
        max_iter=150, max_cpu_time=1.0, accel_change_weight=1e-3, acceptable_iter=15))
    mission_options: OptimizerOptions = field(default_factory=lambda: OptimizerOptions(
        max_iter=300, max_cpu_time=3.0, tol=1e-3, acceptable_tol=1e-2, acceptable_iter=15,
        accel_change_weight=1e-3))
    milp_limits: MilpLimits = field(default_factory=MilpLimits)
    milp_time_limit: float = 2.0  # s: the MILP's last-resort wall limit in flight
    stop_at_margin: bool = True  # stop IPOPT once the exact ρ of ψ reaches ζ (see Replanner)
    single_budget: float = 0.5  # wall s of a single-drone replan given no deadline
    search_budget: float | None = 0.08  # wall s of the rejoin search given a deadline
    attrition_budget: float = 2.0  # wall s of a reassignment given no deadline
    guard: float = 0.015  # wall s kept before a deadline to check and hand the result over
    solve_grace: float = 0.005  # wall s a solve stopped at its deadline may take to return
    # wall s a reassignment in the worker may take past its deadline: a late one is still
    # spliced by the monitor if the new plans are next to the old references there
    attrition_grace: float = 1.0
    fallback_windows: int = 8  # rejoin times tried for the minimum-jerk fallback
    # a state that already violates a safety spec at the splice (pushed too close to another
    # drone, a face or an obstacle) cannot pass "ρ > 0 over the window": a correction is
    # accepted if it is never worse than at the splice and safe from this many seconds on
    recovery_time: float = 1.0
    recovery_slack: float = 0.1  # m the violation may deepen while the correction takes hold
    prebuild_attrition: bool = True  # prepare(): reassignment solvers for every single loss
    # one reassignment solver of every drone with presence parameters (any loss set) instead
    # of one per loss: one NLP to build per horizon, not one per drone
    presence_reassignment: bool = True
    # prepare(): per drone the window buckets with its tasks too (built after the rest)
    task_windows: bool = True
    # a reassignment stops at this exact ρ (not ζ): after a loss a satisfying plan now beats a
    # better one later; deviations from it are replanned drone by drone with the margin ζ
    attrition_target: float = 0.05
    drop_budget: float = 2.5  # (kept for compatibility; the deadline now bounds the drops)
    fit_slack: float = 0.15  # (kept for compatibility; tasks are dropped by the NLP's result)


@dataclass
class ReplanRequest:
    """Replan ``vehicle_id`` from ``state`` (predicted, at mission step ``splice_step``).

    ``references``: every drone's current trajectory on the mission grid from t = 0;
    ``others``: the drones to keep clear of (default: every other drone in ``references``);
    ``obstacles``: lost drones' last positions; ``route``: the drone's unit ids in order;
    ``done``: the units already done (flown); ``deadline``: ``time.perf_counter()`` by which
    the result must be returned (see :class:`SpliceTiming`; default now + single_budget);
    ``caps``: the vehicle's autopilot limits (default: those given to
    :meth:`Replanner.set_caps`, if any).
    """

    vehicle_id: str
    state: DroneState
    splice_step: int
    references: Mapping[str, VehicleTrajectory]
    route: Sequence[str]
    done: Collection[str] = ()
    others: Sequence[str] | None = None
    obstacles: Mapping[str, np.ndarray] = field(default_factory=dict)
    deadline: float | None = None
    caps: AutopilotLimits | None = None


@dataclass
class ReplanResult:
    """Outcome of :meth:`Replanner.replan`.

    ``result``: ``"rejoined"`` (flown window [t_s, t̂] then the reference), ``"rest_of_mission"``
    (rejoining impossible), ``"hold"`` (nothing passed the check: brake and hover). ``trajectory``
    is the new reference from t = 0 (equal to the old one before t_s). ``robustness`` is the
    exact ρ of the window's spec ψ on the new samples; ``safety`` its ws/obs/dis sub-specs.
    ``method``: ``"optimised"`` (eq. 5 over the window), ``"min_jerk"`` (the minimum-jerk
    correction, checked: the solver missed its deadline or found nothing better) or ``"hold"``.
    ``hit_deadline``: the solver was stopped by the deadline (for the latency model).
    """

    vehicle_id: str
    result: str
    trajectory: VehicleTrajectory
    splice_step: int
    splice_time: float
    rejoin_time: float | None
    tasks: tuple[str, ...]
    robustness: float
    safety: dict[str, float]
    specs: dict[str, float]
    solve_time: float
    total_time: float
    status: str
    message: str
    attempts: list[str] = field(default_factory=list)
    visits: list[TaskVisit] | None = None  # the new route's timing (rest of mission)
    method: str = "optimised"
    hit_deadline: bool = False
    limits: Limits | None = None  # the limits the new samples keep (relaxed ∩ autopilot)
    # safety specs the state at the splice already violated, that the new samples restore
    # (never worse than at the splice, safe after ReplanSettings.recovery_time): their ρ then
    recovering: dict[str, float] = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        """Flown as planned (rejoin or rest of mission), not a hold."""
        return self.result != "hold"

    @property
    def safe(self) -> bool:
        return bool(self.safety) and all(r > 0 or k in self.recovering
                                         for k, r in self.safety.items())


@dataclass
class AttritionRequest:
    """Reassign the tasks left after losing ``lost`` (id → last known position).

    ``survivors`` start at ``states`` (at ``splice_step``; normally their references there).
    ``deadline``: ``time.perf_counter()`` by which the result must be returned (default
    now + attrition_budget); ``caps``: autopilot limits per survivor (default: set_caps).
    """

    lost: Mapping[str, np.ndarray]
    survivors: Sequence[str]
    states: Mapping[str, DroneState]
    splice_step: int
    references: Mapping[str, VehicleTrajectory]
    done: Collection[str] = ()
    deadline: float | None = None
    caps: Mapping[str, AutopilotLimits] | None = None


@dataclass
class AttritionResult:
    """Outcome of :meth:`Replanner.reassign`.

    ``accepted``: the new trajectories passed the safety check and may be flown.
    ``dropped``: task unit id → reason; ``at_risk``: kept tasks the plan does not satisfy.
    """

    accepted: bool
    trajectories: dict[str, VehicleTrajectory]
    routes: dict[str, list[str]]  # survivor -> unit ids in the order the new plan serves them
    remaining: list[str]
    dropped: dict[str, str]
    at_risk: dict[str, float]
    robustness: float
    safety: dict[str, float]
    specs: dict[str, float]
    splice_step: int
    milp_time: float
    build_time: float
    solve_time: float
    total_time: float
    status: str
    message: str
    hit_deadline: bool = False
    # "optimised" (eq. 5/6 on the reassignment solver) or "route" (the MILP's routes flown
    # with the primitives, checked: the solver had nothing checked by the deadline)
    method: str = "optimised"


