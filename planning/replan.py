"""Event-triggered replanning (paper §4.3) and attrition-aware reassignment (beyond the paper).

Single drone (paper §4.3)
-------------------------
Drone d flies its current reference p*_d (the plan with every splice so far). At the event time
t̄_k the monitor measured ‖p̃_d(t̄_k) − p*_d(t̄_k)‖ > η. The new trajectory starts at the splice
time t_s (k_s = ⌈t_s/Ts⌉, chosen from the measured latency distribution:
:meth:`LatencyModel.splice`) from the predicted state (p₀, v₀, a₀) and rejoins the reference at
t̂_k (k̂ = round(t̂_k/Ts)):

    maximise_{p,v,a}  ρ̃_ψ(p) − μ Σ‖a_{k+1} − a_k‖²   (eq. 5; ^wρ̃ of eq. 6 with weights)
    ψ = □_[0,N] (φ_ws ∧ φ_obs ∧ ⋀_m φ_dis(d, m))  ∧  ⋀_{q ∈ W} φ_q
    s.t.  p_{k+1} = p_k + Ts v_k + Ts²/2 a_k,  v_{k+1} = v_k + Ts a_k                     (ᵈS)
          ᵈv̌ <= v_k <= ᵈv̂,  ᵈǎ <= a_k <= ᵈâ     (relaxed limits ``Vehicle.replan_limits``,
                                               within the autopilot's :class:`AutopilotLimits`)
          (p_0, v_0, a_0) = (p₀, v₀, a₀)                                   (no jump at t_s)
          (p_N, v_N) = (p*(t̂), v*(t̂)),  a from t̂ on = a*(t̂)               (rejoin at t̂)

with N = k̂ − k_s, m ranging over the other drones (their current references, numeric: moving
obstacles, eq. 3d) and the lost drones (their last known positions, held), and W the tasks the
window itself must serve. t̂ is the start of d's next task in the reference (paper §4.3); since
the reference serves task u in [s_u, e_u] for n_u = T_u/Ts samples at least, any rejoin
k̂ <= L = min_u (e_u − n_u) leaves every task to the reference (W = ∅): φ (eq. 2) holds again
and the lost time is made up by t̂. The candidates are t̂ clamped into [k_s + min_window, L],
then L itself, then a later task start with W = the tasks passed on the way (a dwell or sweep
under way or missed). If none rejoins, the rest of d's mission is replanned over [t_s, T_N]
with its remaining tasks and home (eq. 3c); if nothing passes the checks d holds (brakes to
rest within its limits and hovers).

Never late, never giving up (issue 13): every call returns before its deadline (the wall time
by which the splice needs the result). First the minimum-jerk correction of the offset
(:func:`correction`, exact for the dynamics) is tried at up to ``fallback_windows`` rejoin
times that leave the tasks to the reference — it costs ~1 ms and is kept if it stays within
the limits and passes the exact safety check; if its ψ already reaches ζ it is the answer (the
optimiser would start from it and stop there). Otherwise IPOPT improves on it, from it, until
the exact ρ of ψ reaches ζ (``stop_at_margin``) or the deadline (the best feasible iterate is
kept); a solver result that misses a check is discarded and the checked minimum-jerk rejoin is
returned; only when there is none either the rest of the mission, then hold.

Speed: window lengths are padded up to a few bucket lengths N_b >= N whose one-drone solvers
are built ahead (:meth:`Replanner.prepare`): the first P = N_b − N samples are pinned at rest
at p₀ − Ts·v₀/2 with a_{P−1} = v₀/Ts, which the dynamics take exactly to (p₀, v₀) at sample P
(:func:`_pad_prefix`). These virtual samples only repeat the (fixed) robustness of the initial
state, and task windows may not start in them (the optimiser's "may start" mask), so ψ over
the real samples is unchanged. Rest-of-mission and reassignment horizons use the same padding
with ``mission_buckets``; their solvers carry every unit of the drone(s) with an activation
parameter, so one solver per (drones, bucket) serves any subset of tasks left.

Safety check (before anything is flown): the EXACT robustness of every ws/obs/dis
sub-specification of the new samples against the others' references and the lost drones
(:class:`planning.specs.MissionSpec`, exact semantics) must be > 0, and every sample within the
limits the replan was allowed.

Attrition
---------
When drones are lost, the tasks (targets, blade sides) not yet done are reassigned: the MILP
(eq. 4, :func:`planning.assignment.assign_tasks`) for the survivors from their states at t_s with
the remaining tasks at the relaxed limits gives the warm start; then eq. 5 (eq. 6 with weights)
for the survivors over [t_s, T_N] with home, the lost drones as static obstacles, on the solver
pre-built for that loss at flight start. Dropped, each with its reason: tasks no survivor may
serve; tasks no survivor can reach, serve and leave for home in the time left even directly (a
lower bound); and, while the deadline allows another solve, the task the optimised
trajectories violate most (exact ρ <= 0; lowest category weight first) — switched off by its
activation parameter and solved again from the last solution. The solve stops at a satisfying
plan (exact ρ >= ``attrition_target``), not at ζ: after a loss a correct plan now beats a
better one later. What is still violated is reported as at risk.

Task units are targets and blade sides (a blade is done when all its sides are); the optimiser
and the specs take side ids as tasks directly.

Flight side (the monitor), in order:

1. at flight start: ``Replanner(mission, settings, latency=LatencyModel(prior=...))``;
   ``set_caps(vid, AutopilotLimits(...))`` per vehicle from its autopilot parameters;
   ``prepare(vehicle_ids, attrition=True)`` in a thread (every window and rest-of-mission
   solver built and warmed once, the reassignment solver of each single loss built; a call
   that needs a solver not built yet builds it on its worker, waited for by its deadline only;
   measured on the mocks: the setpoint stream's gaps stay at the tick period meanwhile);
2. on a deviation: ``timing = replanner.latency.splice("single", now, Ts, speedup)``;
   predict the state to ``timing.splice_step``; ``res = replanner.replan(ReplanRequest(...,
   splice_step=timing.splice_step, deadline=timing.deadline))``; splice ``res.trajectory`` at
   ``res.splice_time``; ``replanner.latency.observe("single", latency, res.hit_deadline)``;
3. on a loss: the same with ``"attrition"``, :class:`AttritionRequest` (``deadline=``) and
   :meth:`Replanner.reassign`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planning.assignment import AssignmentError, MilpLimits, assign_tasks
from planning.heading import plan_heading
from planning.mission import Blade, Limits, Mission, Target
from planning.optimizer import (
    NLPSolution,
    OptimizerOptions,
    StateGuess,
    TrajectoryOptimizer,
    get_optimizer,
    route_guess,
    visits_from_solution,
)
from planning.primitives import flight_time
from planning.specs import MissionSpec
from planning.stl.signals import steps as to_steps
from planning.trajectory import TaskVisit, VehicleTrajectory

log = logging.getLogger(__name__)

SAFETY_CATEGORIES = ("ws", "obs", "dis")
TASK_CATEGORIES = ("tr", "bla")


# ---- task units ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskUnit:
    """A target (eq. 3e) or one blade side (eq. 3f): a region to stay in for ``duration`` s.

    ``id`` is the target id or the side id; ``task`` the target or blade id (the optimiser's
    task id). Inside: lo < p < hi (strictly) and, for a side, Γ_bla − ε < n·(p − s) < Γ_bla + ε.
    """

    id: str
    task: str
    kind: str  # "target" | "side"
    duration: float
    lo: np.ndarray
    hi: np.ndarray
    requires: tuple[str, ...]
    surface_point: np.ndarray | None = None
    normal: np.ndarray | None = None
    band: tuple[float, float] | None = None

    def inside(self, p: np.ndarray) -> np.ndarray:
        """Boolean mask over (K, 3) positions (or a bool for one (3,) position)."""
        p = np.asarray(p, dtype=float)
        one = p.ndim == 1
        q = p.reshape(-1, 3)
        mask = np.all((q > self.lo) & (q < self.hi), axis=1)
        if self.normal is not None and self.band is not None and self.surface_point is not None:
            dist = (q - self.surface_point) @ self.normal
            mask &= (dist > self.band[0]) & (dist < self.band[1])
        return bool(mask[0]) if one else mask


def task_units(mission: Mission) -> dict[str, TaskUnit]:
    """Every target and blade side of the mission by unit id."""
    out: dict[str, TaskUnit] = {}
    for t in mission.targets:
        out[t.id] = TaskUnit(t.id, t.id, "target", t.dwell, t.lo, t.hi, t.requires)
    for b in mission.blades:
        for s in b.sides:
            out[s.id] = TaskUnit(s.id, b.id, "side", b.sweep_time, s.coverage.lo,
                                 s.coverage.hi, b.requires,
                                 np.asarray(s.surface_point, float),
                                 np.asarray(s.normal, float), b.band)
    return out


def route_units(visits: Sequence[TaskVisit]) -> list[str]:
    """Unit ids of a route in order (a target visit → its id, a blade visit → its side id)."""
    out: list[str] = []
    for v in visits:
        uid = v.side_id if v.kind == "blade" and v.side_id else v.task_id
        if uid not in out:
            out.append(uid)
    return out


def unit_tasks(units: Sequence[TaskUnit]) -> tuple[str, ...]:
    """Optimiser task ids (target / blade ids) of ``units``, in order, without repeats."""
    out: list[str] = []
    for u in units:
        if u.task not in out:
            out.append(u.task)
    return tuple(out)


def longest_run(mask: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of True in ``mask`` (first one on ties)."""
    best = (0, 0)
    start = -1
    for i, flag in enumerate(np.append(np.asarray(mask, bool), False)):
        if flag and start < 0:
            start = i
        elif not flag and start >= 0:
            if i - start > best[1]:
                best = (start, i - start)
            start = -1
    return best


def service_window(unit: TaskUnit, p: np.ndarray, ts: float) -> tuple[int, int] | None:
    """[k_start, k_end] of the longest run of samples of ``p`` inside ``unit`` if it lasts the
    unit's duration (at least round(T/Ts) + 1 samples, as □_[0, n] in :mod:`planning.specs`)."""
    start, length = longest_run(unit.inside(p))
    if length >= to_steps(unit.duration, ts) + 1:
        return start, start + length - 1
    return None


def relaxed_mission(mission: Mission) -> Mission:
    """The mission with every vehicle's nominal limits replaced by its ``replan_limits``."""
    vehicles = tuple(v.model_copy(update={"limits": v.replan_limits}) for v in mission.vehicles)
    return mission.model_copy(update={"vehicles": vehicles})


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


@dataclass(frozen=True)
class SpliceTiming:
    """When a replan's result is spliced in (mission step / time) and by when (wall clock,
    ``time.perf_counter()``) the replanner must hand it over so that the splice is not late."""

    splice_step: int
    splice_time: float
    deadline: float
    lead: float  # mission seconds between now and the splice


class LatencyModel:
    """The measured distribution of replan latencies (wall s) per kind ("single", "attrition"),
    and the splice time it implies: the one latency model of the flight side (the monitor
    records into it and takes its splice times from it; ``bench/replan_bench.py`` too).

    The monitor records every replan's latency (the splice timing taken → the result spliced)
    with :meth:`observe`; :meth:`splice` puts the splice at

        t_s = now + K·(min(q_0.95, cap) + margin) + 2 Ts        (K the clock's speedup)

    with q_0.95 the ``q``-quantile of the last ``window`` latencies of that kind — not the
    median: a median splice is late half the time. Until ``min_samples`` are measured the
    largest of the prior and the measurements is used (a slow first replan counts at once). A
    latency that ended at its deadline is censored (the replanner had more to do): it is
    recorded 1.5x so the lead grows. The lead is capped (``cap``): the replanner returns by the
    deadline whatever it costs (it hands over the checked minimum-jerk correction, or a hold,
    when the solver is not done), so a longer lead would only start the correction later from
    a state predicted further ahead. The deadline is 1.5 Ts before the splice, so the result is
    in the flight loop before the tick that first uses it (``Flight.splice`` refuses a splice
    at or before the next tick: that is a late splice).
    """

    def __init__(self, prior: Mapping[str, float] | None = None, window: int = 50,
                 min_samples: int = 5, cap: Mapping[str, float] | None = None) -> None:
        self.prior = {"single": 0.15, "attrition": 1.0, **(prior or {})}
        self.cap = {"single": 0.5, "attrition": 2.0, **(cap or {})}
        self.window = int(window)
        self.min_samples = int(min_samples)
        self._samples: dict[str, list[float]] = {}
        self._lock = threading.Lock()

    def observe(self, kind: str, seconds: float, hit_deadline: bool = False) -> None:
        """Record one latency (wall s) of ``kind``; ``hit_deadline``: censored (x1.5)."""
        if not math.isfinite(seconds) or seconds < 0:
            return
        with self._lock:
            values = self._samples.setdefault(kind, [])
            values.append(seconds * (1.5 if hit_deadline else 1.0))
            del values[:-self.window]

    def samples(self, kind: str) -> list[float]:
        with self._lock:
            return list(self._samples.get(kind, []))

    def quantile(self, kind: str, q: float = 0.95) -> float:
        """The q-quantile of the recorded latencies of ``kind`` (the prior until enough)."""
        values = self.samples(kind)
        prior = self.prior.get(kind, self.prior["single"])
        if len(values) < self.min_samples:
            return max(prior, max(values, default=0.0))
        return float(np.quantile(values, q))

    def expected(self, kind: str, q: float = 0.95) -> float:
        """The latency the next splice of ``kind`` is timed for: min(quantile, cap)."""
        return min(self.quantile(kind, q), self.cap.get(kind, math.inf))

    def summary(self, kind: str) -> dict[str, float]:
        """{n, median, p95, max, expected} of the recorded latencies of ``kind`` (wall s)."""
        values = self.samples(kind)
        out: dict[str, float] = {"n": float(len(values)), "expected": self.expected(kind)}
        if values:
            arr = np.asarray(values)
            out.update(median=float(np.median(arr)), p95=float(np.quantile(arr, 0.95)),
                       max=float(arr.max()))
        return out

    def splice(self, kind: str, now: float, ts: float, speedup: float = 1.0,
               q: float = 0.95, margin: float = 0.05,
               wall_now: float | None = None) -> SpliceTiming:
        """Splice step / time for a replan triggered at mission time ``now`` (read at wall time
        ``wall_now``, default now) and the hand-over deadline: 1.5 Ts of mission time before
        the splice, so the result is in the flight loop before its tick."""
        wall_now = time.perf_counter() if wall_now is None else wall_now
        lead = speedup * (self.expected(kind, q) + margin) + 2 * ts
        k_s = int(math.ceil((now + lead) / ts - 1e-9))
        t_s = k_s * ts
        deadline = wall_now + max(0.0, (t_s - 1.5 * ts - now)) / max(speedup, 1e-9)
        return SpliceTiming(k_s, t_s, deadline, t_s - now)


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
    fallback_windows: int = 8  # rejoin times tried for the minimum-jerk fallback
    # a state that already violates a safety spec at the splice (pushed too close to another
    # drone, a face or an obstacle) cannot pass "ρ > 0 over the window": a correction is
    # accepted if it is never worse than at the splice and safe from this many seconds on
    recovery_time: float = 1.0
    recovery_slack: float = 0.1  # m the violation may deepen while the correction takes hold
    prebuild_attrition: bool = True  # prepare(): reassignment solvers for every single loss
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


# ---- the replanner ------------------------------------------------------------------------------


@dataclass
class _Window:
    k_end: int
    units: tuple[str, ...]  # units to serve inside the window
    note: str


class _Solver:
    """A cached optimiser and the lock that serialises its use."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.opt: TrajectoryOptimizer | None = None
        self.build_time = 0.0
        self.warm = False


class Replanner:
    """Single-drone event-triggered replanning and attrition reassignment for one mission.

    Thread-safe: different drones may be replanned from different threads; one solver is used
    by one call at a time (a call that cannot get it before its deadline does without it).

    Flight side, in order (see the report in the README): at flight start ``set_caps`` per
    vehicle (its autopilot's limits) and ``prepare`` (pre-builds and warms every solver a
    replan or a reassignment needs); on a deviation ``latency.splice("single", ...)`` → a
    :class:`ReplanRequest` with that splice step and deadline → :meth:`replan` →
    ``latency.observe("single", seconds, result.hit_deadline)``; on a loss the same with
    ``"attrition"``, :class:`AttritionRequest` and :meth:`reassign`.
    """

    def __init__(self, mission: Mission, settings: ReplanSettings | None = None,
                 latency: LatencyModel | None = None) -> None:
        self.mission = mission
        self.settings = settings or ReplanSettings()
        if self.settings.stop_at_margin:
            # eq. 5 asks ρ̃ >= ζ; maximising ρ past the margin ζ only makes the trajectory
            # bang-bang (harder to track). The solver starts from the smooth correction of the
            # plan (or the primitives' route) and stops as soon as the exact ρ reaches ζ.
            zeta = mission.planner.margin
            self.settings = replace(self.settings, options=_with_stop(self.settings.options, zeta),
                                    mission_options=_with_stop(self.settings.mission_options,
                                                               zeta))
        self.latency = latency or LatencyModel()
        self.relaxed = relaxed_mission(mission)
        self.units = task_units(mission)
        self.weighted = mission.weights is not None
        self._lock = threading.Lock()
        self._solvers: dict[tuple[Any, ...], _Solver] = {}
        self._scopes: dict[tuple[str, ...], tuple[Mission, Mission]] = {(): (mission,
                                                                             self.relaxed)}
        self._caps: dict[str, AutopilotLimits] = {}
        self.n_home = min(to_steps(mission.timing.home_hold, mission.ts), mission.timing.steps)

    # ---- limits ------------------------------------------------------------------------------
    def set_caps(self, vehicle_id: str, caps: AutopilotLimits | None) -> None:
        """The autopilot limits of ``vehicle_id`` (None: forget them)."""
        self.mission.vehicle(vehicle_id)  # KeyError for an unknown vehicle
        with self._lock:
            if caps is None:
                self._caps.pop(vehicle_id, None)
            else:
                self._caps[vehicle_id] = caps

    def limits(self, vehicle_id: str, caps: AutopilotLimits | None = None) -> Limits:
        """The limits a replan of ``vehicle_id`` keeps: its relaxed limits (paper §4.3: v^, a^)
        within its autopilot's (``caps``, else those of :meth:`set_caps`)."""
        lim = self.mission.vehicle(vehicle_id).replan_limits
        caps = caps or self._caps.get(vehicle_id)
        return caps.cap(lim) if caps is not None else lim

    # ---- solvers -----------------------------------------------------------------------------
    def scoped(self, sides: Sequence[str] = ()) -> tuple[Mission, Mission]:
        """(mission, relaxed mission) whose blades that have a side in ``sides`` keep only
        those sides (for the MILP, whose blade node is one task, and the route guesses)."""
        key = tuple(sorted(sides))
        with self._lock:
            out = self._scopes.get(key)
        if out is not None:
            return out
        wanted = set(key)
        blades = []
        for b in self.mission.blades:
            keep = tuple(s for s in b.sides if s.id in wanted)
            blades.append(b.model_copy(update={"sides": keep}) if keep else b)
        m = self.mission.model_copy(update={"blades": tuple(blades)})
        out = (m, relaxed_mission(m))
        with self._lock:
            self._scopes[key] = out
        return out

    def solver(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
               tasks: Sequence[str] = (), home: bool = False,
               options: OptimizerOptions | None = None, sides: Sequence[str] = ()) -> _Solver:
        """The optimiser for this shape (built on first use, via ``get_optimizer``'s cache).
        ``tasks``: unit ids (targets, blade sides); every one has an activation parameter, so
        a solver built with all of a drone's units serves any subset of them. ``sides`` is
        accepted for compatibility (side ids may be given in ``tasks``)."""
        opts = options or self.settings.options
        task_ids = tuple(tasks) + tuple(s for s in sides if s not in tasks)
        key = (tuple(vehicle_ids), int(steps), tuple(sorted(fixed_ids)), task_ids, home, id(opts))
        with self._lock:
            entry = self._solvers.get(key)
            if entry is None:
                entry = self._solvers[key] = _Solver()
        if entry.opt is None:
            with entry.lock:
                if entry.opt is None:
                    t0 = time.perf_counter()
                    entry.opt = get_optimizer(
                        self.mission, vehicle_ids=tuple(vehicle_ids), task_ids=task_ids,
                        steps=int(steps), fixed_ids=tuple(sorted(fixed_ids)),
                        weighted=self.weighted, safety=True, home=home, options=opts)
                    entry.build_time = time.perf_counter() - t0
        return entry

    def _lazy(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> Callable[[], _Solver]:
        """:meth:`solver` for this shape, called when the solve runs (on its worker)."""
        def get() -> _Solver:
            return self.solver(vehicle_ids, steps, fixed_ids, tasks, home=home, options=options)
        return get

    def ready(self, vehicle_ids: Sequence[str], steps: int, fixed_ids: Sequence[str],
              tasks: Sequence[str] = (), home: bool = False,
              options: OptimizerOptions | None = None) -> bool:
        """Whether the solver of this shape is built (by :meth:`prepare` or an earlier use)."""
        opts = options or self.settings.options
        key = (tuple(vehicle_ids), int(steps), tuple(sorted(fixed_ids)), tuple(tasks), home,
               id(opts))
        with self._lock:
            entry = self._solvers.get(key)
        return entry is not None and entry.opt is not None

    def bucket(self, steps: int) -> int | None:
        """The smallest bucket length >= ``steps`` (None beyond the largest)."""
        for b in sorted(self.settings.buckets):
            if b >= steps:
                return b
        return None

    def mission_bucket(self, steps: int) -> int:
        """The smallest rest-of-mission horizon bucket >= ``steps`` (at most N)."""
        n = self.mission.timing.steps
        for f in sorted(self.settings.mission_buckets):
            b = max(int(math.ceil(f * n)), self.n_home + 2)
            if b >= steps:
                return min(b, n)
        return n

    def servable(self, vehicle_ids: Sequence[str]) -> tuple[str, ...]:
        """Unit ids (mission order) that at least one of ``vehicle_ids`` may serve."""
        m = self.mission
        return tuple(u for u, unit in self.units.items()
                     if any(m.vehicle(v).can_serve(unit.requires) for v in vehicle_ids))

    def prepare(self, vehicle_ids: Sequence[str], fixed: Mapping[str, Sequence[str]] | None = None,
                warm: bool = True, attrition: bool | None = None) -> float:
        """Build (and, with ``warm``, solve once: IPOPT's first call allocates) every solver a
        replan needs, at flight start, most needed first: each drone's window buckets (others:
        ``fixed[vid]``, default the other vehicles); a one-task MILP; unless ``attrition`` is
        False, the reassignment solvers for the loss of any one drone (survivors, all their
        units with activation parameters), the longest horizon of every loss first (a loss
        early in the flight needs it; measured with 6 drones: 14.6 s of the 20.7 s); then the
        rest-of-mission buckets. A call that needs a solver not built yet builds it itself
        (waited for by its deadline only). Returns the seconds spent."""
        t0 = time.perf_counter()
        m = self.mission
        attrition = self.settings.prebuild_attrition if attrition is None else attrition
        horizons = sorted({self.mission_bucket(int(math.ceil(f * m.timing.steps)))
                           for f in self.settings.mission_buckets}, reverse=True)

        def around(vid: str) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
            others = list(fixed[vid]) if fixed and vid in fixed else [
                v for v in vehicle_ids if v != vid]
            start = np.asarray(m.vehicle(vid).start, float)
            held = {o: np.asarray(m.vehicle(o).start, float)[None] for o in others}
            return others, start, held

        for vid in vehicle_ids:
            others, start, held = around(vid)
            for n in sorted(self.settings.buckets):
                self._warm(self.solver([vid], n, others), {vid: start}, held, warm)
        if warm and self.units and vehicle_ids:
            unit = next(iter(self.units.values()))
            capable = [v for v in vehicle_ids if m.vehicle(v).can_serve(unit.requires)]
            if capable:
                try:
                    assign_tasks(self.relaxed, vehicle_ids=capable[:1], task_ids=[unit.task],
                                 limits=self.settings.milp_limits)
                except AssignmentError as exc:
                    log.debug("MILP warm-up: %s", exc)
        if attrition and len(vehicle_ids) > 1:
            for n in horizons:
                for lost in vehicle_ids:
                    survivors = [v for v in vehicle_ids if v != lost]
                    # built, not warmed: a first solve costs ~0.07 s more, the warm-up
                    # of every loss x bucket more than that at flight start
                    self.solver(survivors, n, [lost], self.servable(survivors), home=True,
                                options=self.settings.mission_options)
        if self.settings.rest_of_mission:
            for vid in vehicle_ids:
                others, start, held = around(vid)
                mine = self.servable([vid])
                for n in sorted(horizons):
                    entry = self.solver([vid], n, others, mine, home=True,
                                        options=self.settings.mission_options)
                    self._warm(entry, {vid: start}, held, warm)
        return time.perf_counter() - t0

    def _warm(self, entry: _Solver, starts: Mapping[str, np.ndarray],
              fixed: Mapping[str, np.ndarray], warm: bool) -> None:
        """Solve ``entry`` once from hovering at ``starts`` (a few iterations)."""
        if not warm or entry.warm:
            return
        with entry.lock:
            opt = entry.opt
            assert opt is not None
            k_len = opt.steps + 1
            guess = {v: StateGuess(np.repeat(np.asarray(p, float)[None], k_len, 0),
                                   np.zeros((k_len, 3)), np.zeros((k_len, 3)))
                     for v, p in starts.items() if v in opt.vehicle_ids}
            try:
                opt.solve(guess, fixed_positions={o: fixed[o] for o in opt.fixed_ids},
                          deadline=time.perf_counter() + 0.2)
            except Exception as exc:  # noqa: BLE001 - a warm-up failure only costs latency
                log.debug("warm-up solve failed: %s", exc)
            entry.warm = True

    def _solve(self, entry: _Solver | Callable[[], _Solver], guess: Mapping[str, StateGuess],
               initial: Mapping[str, tuple[np.ndarray, np.ndarray]],
               limits: Mapping[str, Limits], fixed: Mapping[str, np.ndarray],
               final: Mapping[str, tuple[Any, Any]] | None,
               pins: Mapping[str, list[tuple[int, Any, Any, Any]]],
               deadline: float | None = None, active: Collection[str] | None = None,
               first_start: int = 0, stop_at_exact: float | None = None,
               recover: Mapping[str, float] | None = None, grace_steps: int = 0
               ) -> NLPSolution | None:
        """``TrajectoryOptimizer.solve`` with pinned samples (k, p, v, a; None = free), the
        ``active`` units and the ``deadline``; None if there is no result by the deadline.

        ``entry`` is the solver or a function that gets (builds) it. With a deadline the whole
        call — building the solver if it is not ready (e.g. still being built by
        :meth:`prepare`), waiting for it if another call uses it, solving — runs on a worker
        thread and this call waits for it until the deadline (+ ``solve_grace``) only: IPOPT
        stops itself at the deadline (its iteration callback), but a first iteration, a
        factorisation, a solver being built or a solver that does not keep its deadline cannot
        make the replan late. Whatever comes back later is dropped (the solver stays locked
        until it is done, so later calls skip it)."""

        def run(until: float | None) -> NLPSolution | None:
            ent = entry() if callable(entry) else entry
            opt = ent.opt
            assert opt is not None
            timeout = -1.0 if until is None else max(0.0, until - time.perf_counter())
            if not ent.lock.acquire(timeout=timeout):
                return None
            try:
                return opt.solve(guess, initial=initial, limits=limits, fixed_positions=fixed,
                                 fixed_start_step=0, final=final, pins=pins, deadline=until,
                                 active=active, first_start=first_start,
                                 stop_at_exact=stop_at_exact, recover=recover,
                                 grace_steps=grace_steps)
            finally:
                ent.lock.release()

        if deadline is None:
            return run(None)
        if time.perf_counter() >= deadline:
            return None
        return _call_by(deadline + self.settings.solve_grace, run, deadline)

    # ---- checks ------------------------------------------------------------------------------
    def window_spec(self, vehicle_ids: Sequence[str], start_step: int, steps: int,
                    fixed: Mapping[str, np.ndarray], tasks: Sequence[str] = (),
                    home: bool = False, sides: Sequence[str] = ()) -> MissionSpec:
        """ψ over [start_step, start_step + steps] with the real fixed drones (exact checks);
        ``tasks``: unit ids (targets, blade sides) or blade ids."""
        task_ids = tuple(tasks) + tuple(s for s in sides if s not in tasks)
        return MissionSpec.build(self.mission, vehicles=tuple(vehicle_ids), tasks=task_ids,
                                 horizon=steps * self.mission.ts, fixed_positions=dict(fixed),
                                 start_step=start_step, safety=True, home=home)

    @staticmethod
    def split(by_spec: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float]]:
        """(safety sub-specs ws/obs/dis, task sub-specs tr/bla) of a robustness breakdown."""
        safety = {k: v for k, v in by_spec.items() if k.split(".")[0] in SAFETY_CATEGORIES}
        tasks = {k: v for k, v in by_spec.items() if k.split(".")[0] in TASK_CATEGORIES}
        return safety, tasks

    def check_safety(self, vehicle_id: str, p: np.ndarray, start_step: int,
                     fixed: Mapping[str, np.ndarray]) -> tuple[bool, dict[str, float]]:
        """EXACT ρ of ws/obs/dis of positions ``p`` (samples start_step..) against ``fixed``
        (full (K, 3) arrays from t = 0, or (1, 3) held positions); ok iff all > 0, or the
        violated ones are recovered from (see :meth:`recovery`)."""
        p = np.asarray(p, float)
        spec = self.window_spec([vehicle_id], start_step, len(p) - 1, fixed)
        safety, _ = self.split(spec.robustness_by_spec({vehicle_id: p}))
        ok, _recovering = self.recovery(vehicle_id, p, spec, safety)
        return ok, safety

    def recovery(self, vehicle_id: str, p: np.ndarray, spec: MissionSpec,
                 safety: Mapping[str, float]) -> tuple[bool, dict[str, float]]:
        """(ok, {spec: ρ after the recovery}) for the safety sub-specs of ``spec`` on ``p``.

        ok iff every ws/obs/dis sub-spec is > 0 over the samples, or, for each that is not, the
        state at the splice (sample 0) already violated it, no sample of the first
        ``recovery_time`` seconds is worse than sample 0 by more than ``recovery_slack`` (the
        other drone keeps moving while the correction takes hold), and every sample after is
        > 0: the correction moves away from a violation it could not avoid (exact
        semantics). Holding there instead would stay in the violation."""
        bad = [name for name, r in safety.items() if r <= 0]
        if not safety:
            return False, {}
        if not bad:
            return True, {}
        n = len(p) - 1
        r = to_steps(self.settings.recovery_time, self.mission.ts)
        if n <= r:
            return False, {}
        from planning.stl.exact import ExactEvaluator

        ev = ExactEvaluator(spec.signals({vehicle_id: p}))
        out: dict[str, float] = {}
        for name in bad:
            phi = spec.subspec(name).formula
            child = getattr(phi, "child", None)
            if child is None:
                return False, {}
            vals = ev.values(child, 0, n)
            slack = self.settings.recovery_slack
            if vals[0] > 0 or vals[:r + 1].min() < vals[0] - slack or vals[r:].min() <= 0:
                return False, {}
            out[name] = float(vals[r:].min())
        return True, out

    def violated_at_start(self, vehicle_id: str, p0: np.ndarray, start_step: int,
                          fixed: Mapping[str, np.ndarray]) -> dict[str, float]:
        """{safety sub-spec: ρ <= 0 of its predicate at ``p0``} the state at the splice
        already violates (the optimiser lifts those by slack − ρ during the recovery)."""
        spec = self.window_spec([vehicle_id], start_step, 1, fixed)
        from planning.stl.exact import ExactEvaluator

        p = np.repeat(np.asarray(p0, float).reshape(1, 3), 2, 0)
        ev = ExactEvaluator(spec.signals({vehicle_id: p}))
        out = {}
        for sub in spec.subspecs:
            child = getattr(sub.formula, "child", None)
            if sub.category in SAFETY_CATEGORIES and child is not None:
                value = float(ev.values(child, 0, 0)[0])
                if value <= 0:
                    out[sub.name] = value
        return out

    @staticmethod
    def within(v: np.ndarray, a: np.ndarray, limits: Limits, tol: float = 1e-6) -> bool:
        """Every velocity sample and every acceleration but the last (it does not act) within
        ``limits``."""
        a = np.asarray(a)[:-1] if len(a) > 1 else np.asarray(a)
        return bool(np.all(v >= limits.velocity.lo - tol) and np.all(v <= limits.velocity.hi + tol)
                    and np.all(a >= limits.acceleration.lo - tol)
                    and np.all(a <= limits.acceleration.hi + tol))

    # ---- single drone ------------------------------------------------------------------------
    def _others(self, req: ReplanRequest) -> dict[str, np.ndarray]:
        names = req.others if req.others is not None else [
            v for v in req.references if v != req.vehicle_id]
        out = {v: np.asarray(req.references[v].p, float) for v in names if v != req.vehicle_id}
        for vid, pos in req.obstacles.items():
            if vid != req.vehicle_id and vid not in out:
                out[vid] = np.asarray(pos, float).reshape(1, 3)
        return out

    def _served(self, req: ReplanRequest) -> tuple[list[tuple[int, int, int, str]], int]:
        """The reference's service windows (s_u, e_u, n_u, u) of the drone's units not done,
        sorted, and the home-hold start."""
        m = self.mission
        ts = m.ts
        ref = req.references[req.vehicle_id]
        served: list[tuple[int, int, int, str]] = []
        for uid in req.route:
            if uid in req.done or uid not in self.units:
                continue
            w = service_window(self.units[uid], ref.p, ts)
            if w is None:
                continue  # the reference does not serve it: not this replan's business
            served.append((w[0], w[1], to_steps(self.units[uid].duration, ts), uid))
        served.sort()
        home_k = min(m.timing.steps - self.n_home, len(ref.t) - 1)
        return served, home_k

    def windows(self, req: ReplanRequest, state: DroneState | None = None,
                limits: Limits | None = None) -> list[_Window]:
        """Rejoin candidates k_e and W, the units the window itself must serve.

        The reference serves unit u in [s_u, e_u] (its longest run inside, >= n_u + 1 samples,
        n_u = round(T_u/Ts)). Rejoining at k_e leaves u to the reference iff
        e_u − max(k_e, s_u) >= n_u, i.e. k_e <= L_u = e_u − n_u. Every k_e in [k_min, L],
        L = min(min_u L_u, home-hold start), therefore rejoins with W = ∅: the first candidate is
        t̂ = the next task's start clamped into [k_min, L] (paper §4.3), the second L (more time
        to catch up). Past L the window must serve the units with L_u < k_e itself: the next
        candidates are the next task starts (or the home-hold start) after L.

        Given the (clipped) ``state`` and the ``limits``, a rejoin the dynamics cannot reach
        within the limits (:func:`rejoin_reachable`, exact per axis) is not tried: the first
        candidate moves to the earliest reachable rejoin up to L, and the later ones are
        skipped until one is reachable — IPOPT takes its whole budget to find an infeasible
        window infeasible (measured: 24–130 ms for a 1.2 m push 1.3 s before a task).
        """
        ts = self.mission.ts
        k_s = int(req.splice_step)
        k_min = k_s + max(1, to_steps(self.settings.min_window, ts))
        n_max = max(self.settings.buckets)
        served, home_k = self._served(req)
        limit = min([e - n for _s, e, n, _u in served] + [home_k])
        ref = req.references[req.vehicle_id]

        def inside(k_e: int) -> tuple[str, ...]:
            return tuple(u for s, e, n, u in served if e - max(k_e, s) < n)

        def reachable(k_e: int) -> bool:
            if state is None or limits is None:
                return True
            target = reference_state(ref, k_e)
            return rejoin_reachable(state, target.p, target.v, k_e - k_s, ts, limits)

        out: list[_Window] = []
        if limit >= k_min:
            starts = [s for s, _e, _n, _u in served if s >= k_min]
            first = min(max(min(starts + [limit]), k_min), limit, k_s + n_max)
            latest = min(limit, k_s + n_max)
            note = ("next task" if starts and first == starts[0]
                    else f"rejoin at t={first * ts:.2f} s")
            if not reachable(first):
                ahead = [k for k in sorted({int(round(x)) for x in np.linspace(
                    first, latest, max(2, self.settings.fallback_windows))}) if k > first]
                first = next((k for k in ahead if reachable(k)), -1)
                note = f"earliest reachable rejoin t={first * ts:.2f} s"
            if first >= 0:
                out.append(_Window(first, (), note))
                if latest != first:
                    out.append(_Window(latest, (), "latest rejoin without a task in the window"))
        later = sorted({s for s, _e, _n, _u in served if s > limit and s >= k_min}
                       | ({home_k} if home_k >= k_min else set()))
        for k_e in later:
            units = inside(k_e)
            if units and k_e - k_s <= n_max * 2 and reachable(k_e):
                out.append(_Window(k_e, units, f"serving {', '.join(units)} on the way"))
                if len([w for w in out if w.units]) >= 2:
                    break
        return out[: self.settings.max_anchors]

    def replan(self, req: ReplanRequest) -> ReplanResult:
        """Replan one drone (see the module docstring); never raises for an infeasible case,
        returns before ``req.deadline`` and, when the optimiser misses it or finds nothing,
        falls back to the checked minimum-jerk rejoin before holding."""
        t0 = time.perf_counter()
        m = self.mission
        vid = req.vehicle_id
        k_s = int(req.splice_step)
        lim = self.limits(vid, req.caps)
        deadline = (req.deadline if req.deadline is not None
                    else t0 + self.settings.single_budget) - self.settings.guard
        state = req.state.clipped(lim, m.ts)
        others = self._others(req)
        attempts: list[str] = []
        solve_time = 0.0
        hit = False

        def done(out: ReplanResult) -> ReplanResult:
            out.solve_time, out.total_time = solve_time, time.perf_counter() - t0
            out.attempts, out.hit_deadline, out.limits = attempts, hit or out.hit_deadline, lim
            return out

        if k_s >= m.timing.steps - 1:
            return done(self._hold(req, state, others, t0, 0.0, ["too late in the mission"],
                                   "the mission is over", lim))
        windows = self.windows(req, state, lim)
        violated = self.violated_at_start(vid, state.p, k_s, others)
        if violated:
            attempts.append("the state at the splice violates " + ", ".join(
                f"{k} (ρ {r:+.2f})" for k, r in violated.items()) + ": recovering")
        fallback = (self._min_jerk(req, state, others, lim, attempts, windows)
                    if self.settings.max_anchors > 0 else None)
        if fallback is not None and fallback.robustness >= m.planner.margin:
            # the optimiser starts from this very correction and stops at exact ρ >= ζ
            return done(fallback)
        # in flight (a deadline given) the search for a better correction than the checked
        # minimum-jerk one in hand is capped: past ~0.1 s that one beats a later optimum.
        # Without one in hand the search goes on to the deadline: the alternative is a hold
        search = deadline
        if (fallback is not None and req.deadline is not None
                and self.settings.search_budget is not None):
            search = min(deadline, t0 + self.settings.search_budget)
        for w in windows:
            if time.perf_counter() >= search:
                hit = True
                attempts.append(f"{w.note}: skipped, deadline")
                break
            res, t_solve, note, stopped = self._rejoin(req, w, state, others, lim, search,
                                                       violated)
            solve_time += t_solve
            hit = hit or stopped
            attempts.append(note)
            if res is not None:
                return done(res)
        if fallback is not None:
            return done(fallback)
        if self.settings.rest_of_mission and k_s < m.timing.steps - self.n_home:
            # mid-task (no rejoin can leave the tasks to the plan) the rest of the mission is
            # the correction, and gets the whole time to the deadline
            mid_task = not any(not w.units for w in windows)
            until = deadline if mid_task else search
            if time.perf_counter() < until:
                res, t_solve, note, stopped = self._rest(req, state, others, lim, until,
                                                         violated)
                solve_time += t_solve
                hit = hit or stopped
                attempts.append(note)
                if res is not None:
                    return done(res)
            else:
                hit = True
                attempts.append("rest of mission: skipped, deadline")
        return done(self._hold(req, state, others, t0, solve_time, attempts,
                               "no replanned trajectory passed the checks", lim))

    def _guess_window(self, ref: VehicleTrajectory, k_s: int, n: int,
                      state: DroneState) -> StateGuess:
        """The reference's samples k_s..k_s+n plus the smoothest correction that takes the
        offset (p₀ − p*, v₀ − v*, a₀ − a*) at k_s to zero at k_s + n (:func:`correction`):
        exactly the dynamics of eq. 5, so the solver starts feasible and trackable."""
        idx = np.minimum(np.arange(k_s, k_s + n + 1), len(ref.t) - 1)
        i0 = idx[0]
        dp, dv, da = correction(self.mission.ts, n, state.p - ref.p[i0], state.v - ref.v[i0],
                                state.a - ref.a[i0])
        return StateGuess(ref.p[idx] + dp, ref.v[idx] + dv, ref.a[idx] + da)

    def _min_jerk(self, req: ReplanRequest, state: DroneState,
                  others: Mapping[str, np.ndarray], lim: Limits,
                  attempts: list[str], windows: Sequence[_Window] = ()) -> ReplanResult | None:
        """The minimum-jerk rejoin (:func:`correction`) at the earliest rejoin time that keeps
        ``lim`` and the exact ws/obs/dis specs, trying up to ``fallback_windows`` rejoin times
        from the first candidate to the latest that leaves every task to the reference, then
        the ``windows`` that serve tasks on the way (accepted only if the exact ρ of each of
        those tasks is > 0 on the corrected samples); None if there is none."""
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s = int(req.splice_step)
        k_min = k_s + max(1, to_steps(self.settings.min_window, ts))
        served, home_k = self._served(req)
        limit = min([e - n for _s, e, n, _u in served] + [home_k, len(ref.t) - 1])
        candidates: list[tuple[int, tuple[str, ...]]] = []
        if limit >= k_min:
            starts = [s for s, _e, _n, _u in served if s >= k_min]
            first = min(max(min(starts + [limit]), k_min), limit)
            count = max(1, self.settings.fallback_windows)
            candidates += [(k, ()) for k in sorted({int(round(x))
                                                    for x in np.linspace(first, limit, count)})]
        else:
            attempts.append("minimum-jerk rejoin: none leaves the tasks to the plan")
        candidates += [(w.k_end, tuple(w.units)) for w in windows
                       if w.units and w.k_end < len(ref.t)]
        if not candidates:
            return None
        tried = 0
        for k_e, units in candidates:
            n = k_e - k_s
            g = self._guess_window(ref, k_s, n, state)
            p, v, a = g.p, g.v, g.a
            if not self.within(v, a, lim):
                continue
            tried += 1
            spec = self.window_spec([vid], k_s, n, others, units)
            by_spec = spec.robustness_by_spec({vid: p})
            safety, task_rho = self.split(by_spec)
            where = f"minimum-jerk rejoin at t={k_e * ts:.2f} s" + (
                f" serving {', '.join(units)}" if units else "")
            if units and (not task_rho or min(task_rho.values()) <= 0):
                attempts.append(f"{where}: tasks not met {_worst(task_rho)}")
                continue
            ok, recovering = self.recovery(vid, p, spec, safety)
            if not ok:
                attempts.append(f"{where}: unsafe {_worst(safety)}")
                continue
            traj = _splice_samples(ref, k_s, p[:-1], v[:-1], a[:-1])
            rho = min([recovering.get(k, r) for k, r in safety.items()]
                      + list(task_rho.values()))
            attempts.append(f"{where}: ok (ρ {rho:+.3f}"
                            + (f", recovering {', '.join(recovering)}" if recovering else "")
                            + ")")
            return ReplanResult(
                vid, "rejoined", traj, k_s, k_s * ts, k_e * ts, units, rho, safety, by_spec,
                0.0, 0.0, "min_jerk",
                f"{vid}: rejoins its plan at t={k_e * ts:.2f} s (minimum-jerk correction"
                + (f" serving {', '.join(units)}" if units else "")
                + (f", restoring {', '.join(recovering)}" if recovering else "") + ")",
                method="min_jerk", recovering=recovering)
        attempts.append(f"minimum-jerk rejoin: none of {len(candidates)} rejoin times safe "
                        f"({len(candidates) - tried} outside the limits)")
        return None

    def _rejoin(self, req: ReplanRequest, w: _Window, state: DroneState,
                others: Mapping[str, np.ndarray], lim: Limits, deadline: float,
                violated: Mapping[str, float] | None = None
                ) -> tuple[ReplanResult | None, float, str, bool]:
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s, k_e = int(req.splice_step), int(w.k_end)
        n = k_e - k_s
        tasks = tuple(w.units)
        if tasks:
            n_b, pad = n, 0
        else:
            b = self.bucket(n)
            if b is None:
                return None, 0.0, f"{w.note}: window of {n} steps beyond the buckets", False
            n_b, pad = b, b - n
        entry = self._lazy([vid], n_b, list(others), tasks)
        initial, pins, g = _pad_prefix(state, self._guess_window(ref, k_s, n, state), pad, ts)
        fixed = {o: _window_positions(arr, k_s, n, pad) for o, arr in others.items()}
        target = reference_state(ref, k_e)
        try:
            recover, grace = self._recover_params(violated, pad)
            sol = self._solve(entry, {vid: g}, {vid: initial}, {vid: lim}, fixed,
                              {vid: (target.p, target.v)}, {vid: pins}, deadline,
                              recover=recover, grace_steps=grace)
        except Exception as exc:  # noqa: BLE001 - a solver failure is an infeasible window
            log.warning("replan %s: solver failed: %s", vid, exc)
            return None, 0.0, f"{w.note}: solver error {exc}", False
        if sol is None:
            return None, 0.0, f"{w.note}: solver busy until the deadline", True
        stopped = sol.status == "Stopped_At_Deadline"
        p, v, a = sol.p[vid][pad:], sol.v[vid][pad:], sol.a[vid][pad:]
        gap_p = float(np.abs(p[-1] - target.p).max())
        gap_v = float(np.abs(v[-1] - target.v).max())
        tol = self.settings.rejoin_tolerance
        note = (f"{w.note}: rejoin at t={k_e * ts:.2f} s, {n} steps, {sol.status}, "
                f"{sol.solve_time * 1000:.0f} ms")
        if not (np.all(np.isfinite(p)) and gap_p <= tol and gap_v <= tol):
            return None, sol.solve_time, note + f", no rejoin (gap {gap_p:.3f} m)", stopped
        if not self.within(v, a, lim):
            return None, sol.solve_time, note + ", outside the limits", stopped
        spec = self.window_spec([vid], k_s, n, others, tasks)
        by_spec = spec.robustness_by_spec({vid: p})
        safety, task_rho = self.split(by_spec)
        if task_rho and min(task_rho.values()) <= 0:
            return None, sol.solve_time, note + f", tasks not met {_worst(task_rho)}", stopped
        ok, recovering = self.recovery(vid, p, spec, safety)
        if not ok:
            return None, sol.solve_time, note + f", unsafe {_worst(safety)}", stopped
        traj = _splice_samples(ref, k_s, p[:-1], v[:-1], a[:-1])
        rho = spec.robustness({vid: p})
        return ReplanResult(
            vid, "rejoined", traj, k_s, k_s * ts, k_e * ts, tuple(w.units), rho, safety,
            by_spec, sol.solve_time, 0.0, sol.status,
            f"{vid}: rejoins its plan at t={k_e * ts:.2f} s ({w.note})",
            hit_deadline=stopped, recovering=recovering), sol.solve_time, note, stopped

    def _recover_params(self, violated: Mapping[str, float] | None, pad: int
                        ) -> tuple[dict[str, float], int]:
        """Optimiser lifts (slack − ρ(0)) of the violated safety specs and the grace samples
        (the pinned prefix and the recovery time)."""
        if not violated:
            return {}, 0
        slack = self.settings.recovery_slack
        r = to_steps(self.settings.recovery_time, self.mission.ts)
        return {k: slack - v for k, v in violated.items()}, pad + r + 1

    def _rest(self, req: ReplanRequest, state: DroneState, others: Mapping[str, np.ndarray],
              lim: Limits, deadline: float, violated: Mapping[str, float] | None = None
              ) -> tuple[ReplanResult | None, float, str, bool]:
        """Replan the rest of the drone's mission over [t_s, T_N] with its remaining tasks."""
        m = self.mission
        ts = m.ts
        vid = req.vehicle_id
        ref = req.references[vid]
        k_s = int(req.splice_step)
        n = m.timing.steps - k_s
        left = [self.units[u] for u in req.route if u in self.units and u not in req.done]
        units = tuple(u.id for u in left)
        n_b = self.mission_bucket(n)
        pad = n_b - n
        entry = self._lazy([vid], n_b, list(others), self.servable([vid]), home=True,
                           options=self.settings.mission_options)
        scoped, relaxed = self.scoped(_sides(left))
        visits = _unit_visits(scoped, unit_tasks(left))
        g = route_guess(relaxed, relaxed.vehicle(vid), visits, n, origin=state.p,
                        v_origin=state.v, limits=lim)
        initial, pins, g = _pad_prefix(state, g, pad, ts)
        fixed = {o: _window_positions(arr, k_s, n, pad) for o, arr in others.items()}
        try:
            recover, grace = self._recover_params(violated, pad)
            sol = self._solve(entry, {vid: g}, {vid: initial}, {vid: lim}, fixed, None,
                              {vid: pins}, deadline, active=units, first_start=pad,
                              recover=recover, grace_steps=grace)
        except Exception as exc:  # noqa: BLE001
            log.warning("replan %s (rest of mission): solver failed: %s", vid, exc)
            return None, 0.0, f"rest of mission: solver error {exc}", False
        if sol is None:
            return None, 0.0, "rest of mission: solver busy until the deadline", True
        stopped = sol.status == "Stopped_At_Deadline"
        p, v, a = sol.p[vid][pad:], sol.v[vid][pad:], sol.a[vid][pad:]
        note = (f"rest of mission: {n} steps, tasks {list(units)}, {sol.status}, "
                f"{sol.solve_time * 1000:.0f} ms")
        if not np.all(np.isfinite(p)):
            return None, sol.solve_time, note + ", no solution", stopped
        if not self.within(v, a, lim):
            return None, sol.solve_time, note + ", outside the limits", stopped
        spec = self.window_spec([vid], k_s, n, others, units, home=True)
        by_spec = spec.robustness_by_spec({vid: p})
        safety, task_rho = self.split(by_spec)
        ok, recovering = self.recovery(vid, p, spec, safety)
        if not ok:
            return None, sol.solve_time, note + f", unsafe {_worst(safety)}", stopped
        visits = visits_from_solution(m, spec, {vid: p}, k_s * ts)[vid]
        yaw = self._heading(ref, k_s, v, visits)
        traj = _splice_samples(ref, k_s, p, v, a, hold_after=True, yaw=yaw)
        rho = spec.robustness({vid: p})
        missing = sorted(k for k, r in task_rho.items() if r <= 0)
        msg = (f"{vid}: cannot rejoin its plan; replanned the rest of its mission "
               f"({', '.join(units) or 'home only'})")
        if missing:
            msg += f"; not satisfied: {', '.join(missing)}"
        return ReplanResult(vid, "rest_of_mission", traj, k_s, k_s * ts, None, units, rho,
                            safety, by_spec, sol.solve_time, 0.0, sol.status, msg,
                            visits=visits, hit_deadline=stopped, recovering=recovering
                            ), sol.solve_time, note, stopped

    def _heading(self, ref: VehicleTrajectory, k_s: int, v: np.ndarray,
                 visits: Sequence[TaskVisit], blend: float = 1.0) -> np.ndarray:
        """ψ of a new segment from k_s (:func:`planning.heading.plan_heading`), blended over
        ``blend`` s from the reference's ψ at k_s so the heading does not jump."""
        ts = self.mission.ts
        t = (k_s + np.arange(len(v))) * ts
        psi0 = float(ref.yaw[min(k_s, len(ref.yaw) - 1)])
        psi = plan_heading(self.mission, t, v, visits, initial=psi0)
        gap = float(np.arctan2(np.sin(psi0 - psi[0]), np.cos(psi0 - psi[0])))
        w = np.clip(1.0 - np.arange(len(v)) * ts / blend, 0.0, 1.0)
        return np.arctan2(np.sin(psi + gap * w), np.cos(psi + gap * w))

    def hold_trajectory(self, ref: VehicleTrajectory, k_s: int, state: DroneState,
                        limits: Limits) -> VehicleTrajectory:
        """Brake each axis within ``limits`` to rest from ``state`` at k_s, then hover."""
        ts = self.mission.ts
        k_end = max(len(ref.t) - 1, k_s + 1)
        n = k_end - k_s
        p = np.empty((n + 1, 3))
        v = np.empty((n + 1, 3))
        a = np.zeros((n + 1, 3))
        p[0], v[0] = state.p, state.v
        for k in range(n):
            # decelerate towards rest: −v/Ts, within the axis's bounds (asymmetric allowed)
            a[k] = np.clip(-v[k] / ts, limits.acceleration.lo, limits.acceleration.hi)
            p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
            v[k + 1] = v[k] + ts * a[k]
        return _splice_samples(_extend(ref, k_end), k_s, p, v, a, hold_after=True)

    def _hold(self, req: ReplanRequest, state: DroneState, others: Mapping[str, np.ndarray],
              t0: float, solve_time: float, attempts: list[str], why: str,
              lim: Limits | None = None) -> ReplanResult:
        m = self.mission
        vid = req.vehicle_id
        lim = lim or self.limits(vid, req.caps)
        k_s = int(req.splice_step)
        traj = self.hold_trajectory(req.references[vid], k_s, state, lim)
        n = len(traj.t) - 1 - k_s
        _ok, safety = self.check_safety(vid, traj.p[k_s:], k_s, others) if n >= 1 else (False,
                                                                                          {})
        return ReplanResult(vid, "hold", traj, k_s, k_s * m.ts, None, (), math.nan, safety,
                            dict(safety), solve_time, time.perf_counter() - t0, "hold",
                            f"{vid}: holds position ({why})", attempts, method="hold")

    # ---- attrition ---------------------------------------------------------------------------
    def remaining_units(self, done: Collection[str]) -> list[str]:
        """Units not done, in mission order."""
        return [u for u in self.units if u not in done]

    def reassign(self, req: AttritionRequest) -> AttritionResult:
        """Reassign the tasks left to the survivors (see the module docstring).

        MILP (eq. 4) for the warm start → eq. 5/6 for the survivors over [t_s, T_N] on the
        pre-built solver (every unit has an activation parameter) → exact check; while a kept
        unit is still violated (exact ρ <= 0) and the deadline allows another solve, the worst
        one (lowest category weight, then lowest ρ) is switched off and the solve repeated from
        the last solution. Returns before ``req.deadline``.
        """
        t0 = time.perf_counter()
        m = self.mission
        ts = m.ts
        k_s = int(req.splice_step)
        n = m.timing.steps - k_s
        deadline = (req.deadline if req.deadline is not None
                    else t0 + self.settings.attrition_budget) - self.settings.guard
        survivors = [v for v in req.survivors if v not in req.lost]
        remaining = self.remaining_units(req.done)
        dropped: dict[str, str] = {}
        lost_fixed = {vid: np.asarray(p, float).reshape(1, 3) for vid, p in req.lost.items()}
        times = {"milp": 0.0, "build": 0.0, "solve": 0.0}
        caps = dict(req.caps or {})

        def fail(status: str, message: str, hit: bool = False) -> AttritionResult:
            for u in remaining:
                dropped.setdefault(u, message)
            return AttritionResult(False, {}, {}, remaining, dropped, {}, math.nan, {}, {},
                                   k_s, times["milp"], times["build"], times["solve"],
                                   time.perf_counter() - t0, status, message, hit)

        if not survivors:
            return fail("no_survivors", "no drone left")
        if n <= self.n_home + 1:
            return fail("too_late", "too little mission time left")
        lims = {s: self.limits(s, caps.get(s)) for s in survivors}
        kept: list[str] = []
        for u in remaining:
            unit = self.units[u]
            if not any(m.vehicle(s).can_serve(unit.requires) for s in survivors):
                dropped[u] = (f"no surviving drone has the capabilities {list(unit.requires)} "
                              f"({', '.join(survivors)})")
            elif (why := self._unreachable(unit, survivors, req.states, k_s, lims)):
                dropped[u] = why
            else:
                kept.append(u)
        states = {s: req.states[s].clipped(lims[s], ts) for s in survivors}
        try:
            visits = self._routes(kept, survivors, states, k_s, times)
        except AssignmentError as exc:
            return fail("milp_failed", f"reassignment MILP failed: {exc}")
        n_b = self.mission_bucket(n)
        pad = n_b - n
        shape = (survivors, n_b, list(lost_fixed), self.servable(survivors))
        was_ready = self.ready(*shape, home=True, options=self.settings.mission_options)
        entry = self._lazy(*shape, home=True, options=self.settings.mission_options)
        scoped, relaxed = self.scoped(_sides([self.units[u] for u in kept]))
        guess: dict[str, StateGuess] = {}
        initial: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        pins: dict[str, list[tuple[int, Any, Any, Any]]] = {}
        for s in survivors:
            g = route_guess(relaxed, relaxed.vehicle(s), visits.get(s, []), n,
                            origin=states[s].p, v_origin=states[s].v, limits=lims[s],
                            fit_within=n * ts - m.timing.home_hold)
            initial[s], pins[s], guess[s] = _pad_prefix(states[s], g, pad, ts)
        fixed = {o: _window_positions(arr, k_s, n, pad) for o, arr in lost_fixed.items()}
        best: tuple[Any, ...] | None = None
        hit = False
        target = min(m.planner.margin, self.settings.attrition_target) \
            if self.settings.stop_at_margin else None
        while True:
            try:
                sol = self._solve(entry, guess, initial, lims, fixed, None, pins, deadline,
                                  active=kept, first_start=pad, stop_at_exact=target)
            except Exception as exc:  # noqa: BLE001 - a solver failure
                return fail("solver_failed", f"reassignment NLP failed: {exc}")
            if sol is None:
                hit = True
                break
            times["solve"] += sol.solve_time
            hit = hit or sol.status == "Stopped_At_Deadline"
            positions = {s: sol.p[s][pad:] for s in survivors}
            spec = self.window_spec(survivors, k_s, n, lost_fixed, kept, home=True)
            by_spec = spec.robustness_by_spec(positions)
            safety, task_rho = self.split(by_spec)
            ok = (bool(safety) and min(safety.values()) > 0
                  and all(np.all(np.isfinite(sol.p[s])) for s in survivors)
                  and all(self.within(sol.v[s][pad:], sol.a[s][pad:], lims[s])
                          for s in survivors))
            violated = {u: r for u, r in _unit_rho(task_rho).items() if r <= 0 and u in kept}
            if ok or best is None:
                best = (sol, list(kept), spec, by_spec, safety, task_rho, ok)
            if not ok or not violated or time.perf_counter() >= deadline:
                break
            worst = min(violated, key=lambda u, v=violated: (self._weight(u), v[u]))
            kept.remove(worst)
            dropped[worst] = (f"the replanned trajectories could not satisfy it in the time "
                              f"left (ρ = {violated[worst]:.2f})")
            log.info("reassign: dropping %s (ρ %.3f) and solving again", worst, violated[worst])
            guess = {s: StateGuess(sol.p[s], sol.v[s], sol.a[s]) for s in survivors}
        method = "optimised"
        if best is None or not best[-1]:
            # the NLP gave nothing checked by the deadline: the MILP's routes flown with the
            # primitives (the NLP's own starting point), through the exact checks
            fallback = self._route_fallback(survivors, states, guess, pad, lims, k_s, n,
                                            lost_fixed, kept, visits, relaxed)
            if fallback is not None:
                best, method = fallback, "route"
            elif best is None:
                return fail("deadline", "the reassignment solver was busy until the deadline "
                                        "and the MILP's routes failed the checks", hit)
        sol, kept, spec, by_spec, safety, task_rho, ok = best
        positions = {s: sol.p[s][pad:] for s in survivors}
        visits_new = visits_from_solution(m, spec, positions, k_s * ts)
        trajectories: dict[str, VehicleTrajectory] = {}
        routes: dict[str, list[str]] = {}
        for s in survivors:
            ref_s = _extend(req.references[s], m.timing.steps)
            v_s, a_s = sol.v[s][pad:], sol.a[s][pad:]
            yaw = self._heading(ref_s, k_s, v_s, visits_new.get(s, []))
            trajectories[s] = _splice_samples(ref_s, k_s, positions[s], v_s, a_s,
                                              hold_after=True, yaw=yaw)
            routes[s] = [u for u in route_units(visits_new.get(s, [])) if u in kept]
        at_risk = {u: r for u, r in _unit_rho(task_rho).items() if r <= 0}
        message = (f"reassigned {', '.join(kept) or 'nothing'} to {', '.join(survivors)}"
                   if ok else f"reassignment is unsafe ({_worst(safety)})")
        if not ok:
            for u in kept:
                dropped.setdefault(u, "the reassigned trajectories failed the safety check")
        if not was_ready and self.ready(*shape, home=True,
                                        options=self.settings.mission_options):
            times["build"] = entry().build_time
        total = time.perf_counter() - t0
        log.info("reassign: %s (%s); MILP %.2f s, build %.2f s, NLP %.2f s, total %.2f s",
                 message, method, times["milp"], times["build"], times["solve"], total)
        return AttritionResult(ok, trajectories if ok else {}, routes, kept, dropped, at_risk,
                               spec.robustness(positions), safety, by_spec, k_s, times["milp"],
                               times["build"], times["solve"], total,
                               sol.status if ok else "unsafe", message, hit, method)

    def _route_fallback(self, survivors: Sequence[str], states: Mapping[str, DroneState],
                        guess: Mapping[str, StateGuess], pad: int,
                        lims: Mapping[str, Limits], k_s: int, n: int,
                        lost_fixed: Mapping[str, np.ndarray], kept: Sequence[str],
                        visits: Mapping[str, Sequence[TaskVisit]] | None = None,
                        relaxed: Mission | None = None) -> tuple[Any, ...] | None:
        """The reassignment's starting point as a plan of its own: each survivor flies its
        MILP route with the primitives at its limits (``visits`` on the ``relaxed`` mission; or
        ``guess`` past the ``pad`` virtual samples, which is time-scaled to end by the home
        hold and so may exceed them), its accelerations integrated with the dynamics of eq. 5
        from its state at the splice (a₀ kept: no jump). Accepted (the same tuple the NLP loop
        keeps) when every sample is within the limits and every ws/obs/dis/hm sub-spec is > 0
        (exact); its task robustness is reported as it is (at risk where <= 0). None
        otherwise."""
        ts = self.mission.ts
        p_out: dict[str, np.ndarray] = {}
        v_out: dict[str, np.ndarray] = {}
        a_out: dict[str, np.ndarray] = {}
        for s in survivors:
            options = []
            if visits is not None and relaxed is not None:
                # the primitives at 80 % of the limits: their samples on the grid (mean
                # accelerations, sweeps) overshoot the limits they were planned at slightly
                for scale in (0.8, 0.6):
                    options.append(route_guess(relaxed, relaxed.vehicle(s), visits.get(s, []),
                                               n, origin=states[s].p, v_origin=states[s].v,
                                               limits=_scaled(lims[s], scale)))
            options.append(StateGuess(guess[s].p[pad:], guess[s].v[pad:], guess[s].a[pad:]))
            for g in options:
                if len(g.a) != n + 1:
                    continue
                p, v, a = _track(states[s], g, ts)
                if self.within(v, a, lims[s]):
                    p_out[s], v_out[s], a_out[s] = p, v, a
                    break
            if s not in p_out:
                log.info("reassign: route fallback of %s outside its limits", s)
                return None
        spec = self.window_spec(survivors, k_s, n, lost_fixed, kept, home=True)
        by_spec = spec.robustness_by_spec(p_out)
        safety, task_rho = self.split(by_spec)
        homes = [r for k, r in by_spec.items() if k.startswith("hm.")]
        if not safety or min(safety.values()) <= 0 or (homes and min(homes) <= 0):
            log.info("reassign: route fallback unsafe (%s)", _worst({**safety, **{
                k: r for k, r in by_spec.items() if k.startswith("hm.")}}))
            return None
        sol = NLPSolution(p=p_out, v=v_out, a=a_out, smooth_robustness=math.nan, iterations=0,
                          solve_time=0.0, status="route", success=True)
        # pad = 0 for the caller's slicing: these samples start at the splice
        sol.p = {s: np.vstack([np.repeat(p_out[s][:1], pad, 0), p_out[s]]) for s in survivors}
        sol.v = {s: np.vstack([np.zeros((pad, 3)), v_out[s]]) for s in survivors}
        sol.a = {s: np.vstack([np.zeros((pad, 3)), a_out[s]]) for s in survivors}
        return (sol, list(kept), spec, by_spec, safety, task_rho, True)

    def _weight(self, unit: str) -> float:
        """The wSTL category weight of a unit (tr or bla; 1 without weights)."""
        w = self.mission.weights
        kind = "bla" if self.units[unit].kind == "side" else "tr"
        return float(getattr(w, kind)) if w is not None else 1.0

    def _unreachable(self, unit: TaskUnit, survivors: Sequence[str],
                     states: Mapping[str, DroneState], k_s: int,
                     lims: Mapping[str, Limits]) -> str | None:
        """Why no survivor can serve ``unit`` in the time left even flying there and home
        directly at its limits (a lower bound on any route through it), or None."""
        m = self.mission
        t_left = m.horizon - m.timing.home_hold - k_s * m.ts
        if unit.kind == "side":
            blade = next(b for b in m.blades if any(s.id == unit.id for s in b.sides))
            side = next(s for s in blade.sides if s.id == unit.id)
            entry = np.asarray(side.leading_edge, float)
        else:
            entry = 0.5 * (unit.lo + unit.hi)
        best = math.inf
        for s in survivors:
            veh = m.vehicle(s)
            if not veh.can_serve(unit.requires):
                continue
            state = states[s]
            t = (flight_time(state.p, entry, lims[s]) + unit.duration
                 + flight_time(entry, np.asarray(veh.start, float), lims[s]))
            best = min(best, t)
        if best > t_left:
            return (f"cannot be reached, served and left for home in the {t_left:.1f} s left "
                    f"(at least {best:.1f} s at the relaxed limits)")
        return None

    def _routes(self, kept: Sequence[str], survivors: Sequence[str],
                states: Mapping[str, DroneState], k_s: int, times: dict[str, float]
                ) -> dict[str, list[TaskVisit]]:
        """MILP (eq. 4) routes of the kept units from the survivors' states (the warm start)."""
        if not kept:
            return {s: [] for s in survivors}
        units = [self.units[u] for u in kept]
        tasks = unit_tasks(units)
        relaxed = self.scoped(_sides(units))[1]
        t1 = time.perf_counter()
        try:
            limits = replace(self.settings.milp_limits, time_limit=self.settings.milp_time_limit)
            assignment = assign_tasks(
                relaxed, vehicle_ids=list(survivors), task_ids=list(tasks),
                origins={s: states[s].p for s in survivors}, t_start=k_s * self.mission.ts,
                limits=limits)
        finally:
            times["milp"] += time.perf_counter() - t1
        return {s: list(vs) for s, vs in assignment.routes.items()}


# ---- helpers ------------------------------------------------------------------------------------


def rejoin_reachable(state: DroneState, p1: np.ndarray, v1: np.ndarray, n: int, ts: float,
                     limits: Limits, tol: float = 1e-9) -> bool:
    """Whether the dynamics of eq. 5 can take ``state`` (a₀ pinned: acceleration continuity)
    to (p1, v1) in ``n`` steps within ``limits`` — exact, per axis (box limits decouple).

    v_1 = v₀ + Ts a₀ is fixed; forward, v_k ∈ F_k = [v_1 + (k−1)Ts ǎ, v_1 + (k−1)Ts â] and
    backward from v_n = v1, v_k ∈ B_k = [v1 − (n−k)Ts â, v1 − (n−k)Ts ǎ], both within [v̌, v̂].
    A feasible velocity profile exists iff L_k = max(F_k.lo, B_k.lo, v̌) <= U_k = min(F_k.hi,
    B_k.hi, v̂) for every k; U (and L) is itself feasible (its steps lie in [Ts ǎ, Ts â]) and
    is the pointwise largest (smallest) feasible profile. Since p_n = p₀ + Ts Σ (v_k + v_{k+1})/2
    grows with every v_k and the feasible set is convex, p1 is reachable iff it lies between
    the positions of L and U."""
    if n < 1:
        return False
    p0, v0, a0 = state.p, state.v, state.a
    vlo, vhi = np.asarray(limits.velocity.lo, float), np.asarray(limits.velocity.hi, float)
    alo = np.asarray(limits.acceleration.lo, float)
    ahi = np.asarray(limits.acceleration.hi, float)
    p1, v1 = np.asarray(p1, float), np.asarray(v1, float)
    if np.any(v1 < vlo - tol) or np.any(v1 > vhi + tol):
        return False
    k = np.arange(n + 1, dtype=float)[:, None]
    v_first = v0 + ts * np.asarray(a0, float)
    back = (n - k) * ts
    upper = np.minimum(np.minimum(vhi, v_first + (k - 1) * ts * ahi), v1 - back * alo)
    lower = np.maximum(np.maximum(vlo, v_first + (k - 1) * ts * alo), v1 - back * ahi)
    upper[0], lower[0] = v0, v0
    if n >= 1:
        upper[1] = np.minimum(upper[1], v_first)
        lower[1] = np.maximum(lower[1], v_first)
    if np.any(lower > upper + 1e-7):
        return False
    reach_hi = p0 + ts * 0.5 * (upper[:-1] + upper[1:]).sum(axis=0)
    reach_lo = p0 + ts * 0.5 * (lower[:-1] + lower[1:]).sum(axis=0)
    return bool(np.all(p1 <= reach_hi + 1e-6) and np.all(p1 >= reach_lo - 1e-6))


def _track(state: DroneState, guess: StateGuess, ts: float, omega: float = 2.0
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of eq. 5 from ``state`` (a₀ kept) that follow ``guess``: a_k = a*_k +
    ω²(p*_k − p_k) + 2ω(v*_k − v_k) (critically damped), so that the primitives'
    sub-sample switches do not drift the rollout away from the route."""
    n = len(guess.a) - 1
    p = np.zeros((n + 1, 3))
    v = np.zeros((n + 1, 3))
    a = np.zeros((n + 1, 3))
    p[0], v[0], a[0] = state.p, state.v, state.a
    gp, gv, ga = (np.asarray(x, float) for x in (guess.p, guess.v, guess.a))
    for k in range(n):
        if k > 0:
            a[k] = ga[k] + omega * omega * (gp[k] - p[k]) + 2 * omega * (gv[k] - v[k])
        p[k + 1] = p[k] + ts * v[k] + 0.5 * ts * ts * a[k]
        v[k + 1] = v[k] + ts * a[k]
    a[n] = ga[n] + omega * omega * (gp[n] - p[n]) + 2 * omega * (gv[n] - v[n])
    return p, v, a


def _scaled(limits: Limits, factor: float) -> Limits:
    """``limits`` with every bound times ``factor`` (0 < factor <= 1)."""
    def axis(ax: Any) -> dict[str, list[float]]:
        return {"min": [factor * x for x in ax.min], "max": [factor * x for x in ax.max]}
    return Limits.model_validate({"velocity": axis(limits.velocity),
                                  "acceleration": axis(limits.acceleration)})


def _call_by(wait_until: float, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on a daemon worker thread, waited for until ``wait_until``
    (``time.perf_counter()``): its value, or None if it is not back by then (it goes on and its
    value is dropped); its exception is raised here."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=work, name="replan-solve", daemon=True).start()
    if not done.wait(max(0.0, wait_until - time.perf_counter())):
        log.info("replan: a solve was not back by its deadline: dropped")
        return None
    if "error" in box:
        raise box["error"]
    return box.get("value")


def _with_stop(options: OptimizerOptions, target: float) -> OptimizerOptions:
    """``options`` stopping at exact ρ >= ``target`` (unless they already stop somewhere)."""
    if not hasattr(options, "stop_at_exact") or options.stop_at_exact is not None:
        return options
    return replace(options, stop_at_exact=target)


def correction(ts: float, n: int, dp0: np.ndarray, dv0: np.ndarray,
               da0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimum-jerk discrete correction δ of an offset, per axis (eq. 5 dynamics).

    δp_{k+1} = δp_k + Ts δv_k + Ts²/2 u_k,  δv_{k+1} = δv_k + Ts u_k,  from (δp₀, δv₀), u₀ = δa₀,
    to δp_n = δv_n = 0, minimising Σ_{k=0}^{n-1} (u_{k+1} − u_k)² with u_n = 0 (the reference's
    acceleration from the rejoin on). With A^j B = (Ts²(j + ½), Ts) the end condition is
    Σ_k A^{n−1−k} B u_k = −A^n (δp₀, δv₀): a small equality-constrained least-squares problem
    in u_1..u_{n−1}, solved through its KKT system. Returns (δp, δv, δa), each (n + 1, 3).
    """
    dp0, dv0, da0 = (np.asarray(x, float).reshape(3) for x in (dp0, dv0, da0))
    m = n - 1  # free u_1..u_{n-1}
    dp = np.zeros((n + 1, 3))
    dv = np.zeros((n + 1, 3))
    du = np.zeros((n + 1, 3))
    if n < 2:
        u = np.vstack([da0[None], np.zeros((max(n - 1, 0), 3))])[:max(n, 1)]
    elif m == 1:  # n = 2: the best the one free acceleration can do (least squares)
        c = np.array([ts * ts * 0.5, ts])  # A^0 B for u_1
        rhs_end = -np.column_stack([dp0 + n * ts * dv0, dv0]).T \
            - np.array([ts * ts * 1.5, ts])[:, None] * da0[None, :]
        u1 = (c @ rhs_end) / (c @ c)
        u = np.vstack([da0[None, :], u1[None, :]])
    else:
        # objective Σ_k (u_{k+1} − u_k)² over the free x = u_1..u_m = ‖D x + e‖², e_0 = −u_0:
        # DᵀD = tridiag(−1, 2, −1) =: H (SPD); constraints C x = r (the end conditions).
        # KKT: x = −H⁻¹(Dᵀe + Cᵀμ), μ = −(C H⁻¹ Cᵀ)⁻¹ (r + C H⁻¹ Dᵀe): banded solves, O(n)
        from scipy.linalg import solve_banded

        j = n - 1 - np.arange(n)  # A^{n-1-k} B for k = 0..n-1
        c_all = np.vstack([ts * ts * (j + 0.5), np.full(n, ts)])  # (2, n)
        c = c_all[:, 1:]  # (2, m)
        r = -np.column_stack([dp0 + n * ts * dv0, dv0]).T - c_all[:, :1] * da0[None, :]
        band = np.zeros((3, m))
        band[0, 1:] = -1.0
        band[1, :] = 2.0
        band[2, :-1] = -1.0
        dte = np.zeros((m, 3))
        dte[0] = -da0  # Dᵀe: only the first difference u_1 − u_0 holds u_0 (e_0 = −u_0)
        sol = solve_banded((1, 1), band, np.hstack([dte, c.T]), check_finite=False)
        h_dte, h_ct = sol[:, :3], sol[:, 3:]
        s_mat = c @ h_ct  # (2, 2)
        mu = -np.linalg.solve(s_mat, r + c @ h_dte)  # (2, 3)
        x = -(h_dte + h_ct @ mu)
        u = np.vstack([da0[None, :], x])
    dp[0], dv[0] = dp0, dv0
    for k in range(n):
        dp[k + 1] = dp[k] + ts * dv[k] + 0.5 * ts * ts * u[k]
        dv[k + 1] = dv[k] + ts * u[k]
        du[k] = u[k]
    return dp, dv, du


def _pad_prefix(state: DroneState, guess: StateGuess, pad: int, ts: float
                ) -> tuple[tuple[np.ndarray, np.ndarray], list[tuple[int, Any, Any, Any]],
                           StateGuess]:
    """Pins, initial state and guess for a window padded with ``pad`` virtual samples at rest
    at p₀ − Ts·v₀/2 (a_{P−1} = v₀/Ts takes the dynamics exactly to (p₀, v₀) at sample P);
    without padding a₀ is pinned (acceleration continuity at the splice)."""
    if not pad:
        return (state.p, state.v), [(0, None, None, state.a)], guess
    p_pad = state.p - 0.5 * ts * state.v
    rest = np.zeros(3)
    # only the accelerations are pinned: from (p_pad, 0) the dynamics give every virtual
    # sample and (p₀, v₀) at sample P exactly (pinning p and v as well would count each
    # virtual sample's equalities twice: CasADi then warns "NLP is overconstrained")
    pins: list[tuple[int, Any, Any, Any]] = [
        (k, None, None, state.v / ts if k == pad - 1 else rest) for k in range(pad)]
    pins.append((pad, None, None, state.a))
    g = StateGuess(np.vstack([np.repeat(p_pad[None], pad, 0), guess.p]),
                   np.vstack([np.zeros((pad, 3)), guess.v]),
                   np.vstack([np.zeros((pad - 1, 3)), (state.v / ts)[None], guess.a]))
    return (p_pad, np.zeros(3)), pins, g


def _worst(values: Mapping[str, float]) -> str:
    if not values:
        return "no specs"
    name = min(values, key=lambda k: values[k])
    return f"{name} ρ={values[name]:.3f}"


def _window_positions(arr: np.ndarray, k_s: int, n: int, pad: int) -> np.ndarray:
    """A fixed drone's positions for a window of n steps from k_s, preceded by ``pad`` copies
    of its k_s position (the padded samples), held at its last sample."""
    arr = np.asarray(arr, float).reshape(-1, 3)
    idx = np.minimum(np.arange(k_s, k_s + n + 1), len(arr) - 1)
    out = arr[idx]
    if pad:
        out = np.vstack([np.repeat(out[:1], pad, 0), out])
    return out


def _extend(ref: VehicleTrajectory, k_end: int) -> VehicleTrajectory:
    """The reference on 0..k_end (held at rest at its last sample if shorter)."""
    k_len = len(ref.t)
    if k_end + 1 <= k_len:
        return ref
    extra = k_end + 1 - k_len
    ts = ref.ts
    t = np.concatenate([ref.t, ref.t[-1] + ts * np.arange(1, extra + 1)])
    return VehicleTrajectory(ref.vehicle_id, t,
                             np.vstack([ref.p, np.repeat(ref.p[-1:], extra, 0)]),
                             np.vstack([ref.v, np.zeros((extra, 3))]),
                             np.vstack([ref.a, np.zeros((extra, 3))]),
                             np.concatenate([ref.yaw, np.repeat(ref.yaw[-1:], extra)]))


def _splice_samples(ref: VehicleTrajectory, k_s: int, p: np.ndarray, v: np.ndarray,
                    a: np.ndarray, hold_after: bool = False,
                    yaw: np.ndarray | None = None) -> VehicleTrajectory:
    """``ref`` with samples k_s.. replaced by (p, v, a) (and ``yaw``, else the reference's);
    after them the reference again, or (``hold_after``) the last new sample at rest."""
    n = len(p)
    k_len = max(len(ref.t), k_s + n)
    ref = _extend(ref, k_len - 1)
    out_p, out_v, out_a = ref.p.copy(), ref.v.copy(), ref.a.copy()
    out_yaw = ref.yaw.copy()
    out_p[k_s:k_s + n], out_v[k_s:k_s + n], out_a[k_s:k_s + n] = p, v, a
    if yaw is not None:
        out_yaw[k_s:k_s + n] = yaw
    if hold_after and k_s + n < k_len:
        out_p[k_s + n:] = p[-1]
        out_v[k_s + n:] = 0.0
        out_a[k_s + n:] = 0.0
        out_yaw[k_s + n:] = out_yaw[k_s + n - 1]
    return VehicleTrajectory(ref.vehicle_id, ref.t.copy(), out_p, out_v, out_a, out_yaw)


def _unit_rho(task_rho: Mapping[str, float]) -> dict[str, float]:
    """{unit id: ρ} from task sub-spec names ``tr.<target>`` / ``bla.<side>``."""
    return {name.split(".", 1)[1]: r for name, r in task_rho.items()}


def _sides(units: Sequence[TaskUnit]) -> tuple[str, ...]:
    """Side ids among ``units`` (sorted)."""
    return tuple(sorted(u.id for u in units if u.kind == "side"))


def _unit_visits(mission: Mission, tasks: Sequence[str]) -> list[TaskVisit]:
    """Visits for ``route_guess``: targets in order, a blade as all its sides."""
    out: list[TaskVisit] = []
    for tid in tasks:
        task: Target | Blade | None = next((t for t in mission.targets if t.id == tid), None)
        if task is not None:
            out.append(TaskVisit(tid, "target", 0.0, 0.0, 0.0))
            continue
        blade = next(b for b in mission.blades if b.id == tid)
        for side in blade.sides:
            out.append(TaskVisit(tid, "blade", 0.0, 0.0, 0.0, side_id=side.id))
    return out

