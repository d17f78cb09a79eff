"""The plan gate: what a plan must be before any vehicle is armed.

:func:`check_plan` refuses, with one line per reason naming the vehicle, the sample time and the
figure, a plan that

* is not marked feasible (unless ``allow_infeasible``: then a warning),
* embeds a mission that does not validate (:func:`planning.mission.mission_from_dict`), or has
  no trajectory (or an unknown one) for a vehicle of the mission,
* holds non-finite values, time that does not increase, or does not start at t = 0,
* leaves the mission workspace (the closed box world.workspace, eq. 3a), or starts outside the
  vehicle's home box by more than its ``home_tolerance``,
* is faster than the mission's own limits (eq. 5 constraints, per ENU axis, asymmetric bounds):
  the feed-forward v and a the executor sends, and the motion its positions imply,
  Δp/Δt ∈ [v̌ − Ts/2·â, v̂ + Ts/2·â] (the planner's dynamics p_{k+1} = p_k + Ts v_k + Ts²/2 a_k
  give Δp/Ts = v_k + Ts/2·a_k) and Δv/Δt ∈ [ǎ, â],

each with a relative tolerance :data:`REL_TOL` and an absolute one :data:`ABS_TOL` (the solver
meets its bounds to ~1e-8, not exactly).

:func:`check_vehicle_limits` compares the plan with each vehicle's own limits
(:class:`vehicles.limits.VehicleLimits`, read from the vehicle at preflight; the parameter
behind each bound comes with it): horizontal speed ‖(v_x, v_y)‖ and acceleration ‖(a_x, a_y)‖
(the autopilots bound the horizontal norm), climb and descent separately, and the yaw rate the
setpoints carry, ψ̇_k = central difference of the unwrapped ψ (what the streamer sends),
against the heading rate the vehicle follows in offboard/guided (ArduCopter: the smaller of
ATC_SLEW_YAW and ATC_RATE_Y_MAX), and ψ̈_k, the central difference of ψ̇_k, against its yaw
acceleration (ArduCopter ATC_ACCEL_Y_MAX). :func:`replan_caps` gives the
replanner's caps (``planning.replan.AutopilotLimits``) as plain numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from planning.mission import (
    AxisLimits,
    Limits,
    Mission,
    MissionError,
    mission_from_dict,
    mission_to_dict,
)
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.limits import FIELDS, VehicleLimits

REL_TOL = 1e-3  # relative tolerance on the limits
ABS_TOL = 1e-4  # m, m/s, m/s²
TIME_TOL = 1e-9  # s
AXES = "xyz"


@dataclass(frozen=True)
class GateProblem:
    """One reason to refuse: ``text`` is the line shown (vehicle, time, figure)."""

    vehicle: str | None
    check: str
    text: str
    t: float | None = None

    def __str__(self) -> str:
        return self.text


@dataclass
class GateResult:
    problems: list[GateProblem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def lines(self) -> list[str]:
        return [p.text for p in self.problems]


def autopilot_limits(limits: VehicleLimits) -> VehicleLimits:
    """The limits the gate and the monitor take: the driver's :class:`VehicleLimits` (read by
    :meth:`vehicles.driver.VehicleDriver.read_limits`); TypeError for anything else."""
    if not isinstance(limits, VehicleLimits):
        raise TypeError(f"vehicle limits must be vehicles.limits.VehicleLimits, not "
                        f"{type(limits).__name__}")
    return limits


def replan_caps(limits: VehicleLimits) -> dict[str, float]:
    """The replanner's caps from a vehicle's limits: ``horizontal_speed``, ``up_speed``,
    ``down_speed``, ``horizontal_accel``, ``up_accel``, ``down_accel`` (m/s, m/s²), the
    keywords of ``planning.replan.AutopilotLimits`` (``Replanner.set_caps``)."""
    return limits.caps()


def _tol(bound: float) -> float:
    return ABS_TOL + REL_TOL * abs(bound)


def _fmt_t(traj: VehicleTrajectory, k: int) -> str:
    return f"t={float(traj.t[k]):.2f} s"


def _finite_problems(vid: str, traj: VehicleTrajectory) -> list[GateProblem]:
    out = []
    for name in ("t", "p", "v", "a", "yaw"):
        arr = np.asarray(getattr(traj, name), float)
        bad = ~np.isfinite(arr)
        if bad.ndim > 1:
            bad = bad.any(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            value = arr[k]
            out.append(GateProblem(vid, "finite",
                                   f"{vid}: {name}[{k}] is not finite ({value})",
                                   None))
    return out


def _time_problems(vid: str, traj: VehicleTrajectory) -> list[GateProblem]:
    t = traj.t
    out = []
    if len(t) == 0:
        return [GateProblem(vid, "time", f"{vid}: the trajectory has no samples")]
    if abs(float(t[0])) > 1e-6:
        out.append(GateProblem(vid, "time", f"{vid}: starts at t={float(t[0]):.3f} s, not at "
                                            "mission time 0", float(t[0])))
    dt = np.diff(t)
    bad = dt <= TIME_TOL
    if bad.any():
        k = int(np.argmax(bad))
        out.append(GateProblem(vid, "time",
                               f"{vid}: time does not increase at sample {k + 1} "
                               f"(t={float(t[k + 1]):.3f} s after {float(t[k]):.3f} s)",
                               float(t[k + 1])))
    return out


def _num(x: float) -> str:
    """A figure for a message: fixed point, or 3 significant digits when it is huge."""
    return f"{x:.2f}" if abs(x) < 1e6 else f"{x:.3g}"


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{float(x):g}" for x in v) + "]"


def _signed(x: float) -> str:
    return f"{x:+.3f}" if abs(x) < 1e6 else f"{x:+.3g}"


def _box_problems(vid: str, traj: VehicleTrajectory, lo: np.ndarray, hi: np.ndarray,
                  what: str) -> list[GateProblem]:
    gap = np.maximum(np.maximum(lo - traj.p, traj.p - hi), 0.0)
    with np.errstate(over="ignore"):
        dist = np.linalg.norm(gap, axis=1)
    dist = np.where(np.isfinite(dist), dist, gap.max(axis=1))
    if not (dist > ABS_TOL).any():
        return []
    k = int(np.argmax(dist))
    p = traj.p[k]
    n_out = int((dist > ABS_TOL).sum())
    return [GateProblem(vid, "workspace",
                        f"{vid}: {n_out} sample(s) outside the {what}, the worst "
                        f"{_num(dist[k])} m outside at {_fmt_t(traj, k)} (p = [{_num(p[0])}, "
                        f"{_num(p[1])}, {_num(p[2])}], {what} {_vec(lo)}..{_vec(hi)})",
                        float(traj.t[k]))]


def _axis_problems(vid: str, traj: VehicleTrajectory, values: np.ndarray, times: np.ndarray,
                   bounds: AxisLimits, what: str, unit: str, field_path: str,
                   slack: np.ndarray | None = None) -> list[GateProblem]:
    out = []
    lo, hi = bounds.lo, bounds.hi
    extra = np.zeros(3) if slack is None else slack
    for axis in range(3):
        col = values[:, axis]
        if len(col) == 0:
            continue
        over = col - (hi[axis] + extra[axis] + _tol(hi[axis]))
        under = (lo[axis] - extra[axis] - _tol(lo[axis])) - col
        for excess, bound, side in ((over, hi[axis], "max"), (under, lo[axis], "min")):
            if (excess > 0).any():
                k = int(np.argmax(excess))
                out.append(GateProblem(
                    vid, what,
                    f"{vid}: {what} {AXES[axis]} {_signed(col[k])} {unit} at t={times[k]:.2f} s "
                    f"beyond the mission's limit {bound:+.3f} {unit} "
                    f"({field_path}.{side}[{axis}])", float(times[k])))
    return out


def _limit_problems(vid: str, index: int, traj: VehicleTrajectory,
                    limits: Limits) -> list[GateProblem]:
    where = f"vehicles[{index}].limits"
    out = _axis_problems(vid, traj, traj.v, traj.t, limits.velocity, "velocity", "m/s",
                         f"{where}.velocity")
    out += _axis_problems(vid, traj, traj.a, traj.t, limits.acceleration, "acceleration",
                          "m/s²", f"{where}.acceleration")
    if len(traj.t) >= 2:
        dt = np.diff(traj.t)[:, None]
        mid = 0.5 * (traj.t[1:] + traj.t[:-1])
        a_max = np.maximum(np.abs(limits.acceleration.lo), np.abs(limits.acceleration.hi))
        slack = 0.5 * float(np.max(dt)) * a_max
        implied_v = np.diff(traj.p, axis=0) / dt
        out += _axis_problems(vid, traj, implied_v, mid, limits.velocity,
                              "velocity implied by the positions", "m/s", f"{where}.velocity",
                              slack)
        implied_a = np.diff(traj.v, axis=0) / dt
        out += _axis_problems(vid, traj, implied_a, mid, limits.acceleration,
                              "acceleration implied by the velocities", "m/s²",
                              f"{where}.acceleration")
    return out


def check_plan(plan: Plan, *, allow_infeasible: bool = False,
               vehicle_limits: Mapping[str, VehicleLimits] | None = None) -> GateResult:
    """Everything that stops this plan from being flown, one :class:`GateProblem` per reason
    (see the module docstring); ``vehicle_limits`` optionally adds
    :func:`check_vehicle_limits`."""
    result = GateResult()
    mission: Mission = plan.mission
    try:
        mission = mission_from_dict(mission_to_dict(plan.mission), "mission")
    except MissionError as exc:
        result.problems.append(GateProblem(None, "mission", f"embedded {exc}"))
    except Exception as exc:  # noqa: BLE001 - anything that does not round-trip is invalid
        result.problems.append(GateProblem(None, "mission",
                                           f"embedded mission does not validate: {exc}"))
    if not plan.feasible:
        failing = plan.stats.get("failing_specs") if isinstance(plan.stats, dict) else None
        why = f" (failing: {', '.join(map(str, failing))})" if failing else ""
        rho = f"robustness {plan.robustness:+.3f} m" if math.isfinite(plan.robustness) \
            else "no robustness"
        if allow_infeasible:
            result.warnings.append(f"flying a plan that is not marked feasible ({rho}{why}): "
                                   "--allow-infeasible")
        else:
            result.problems.append(GateProblem(
                None, "feasible", f"the plan is not marked feasible ({rho}{why}); "
                                  "--allow-infeasible flies it anyway"))
    unknown = sorted(set(plan.trajectories) - set(mission.vehicle_ids))
    for vid in unknown:
        result.problems.append(GateProblem(vid, "vehicles", f"{vid}: a trajectory for a "
                                                            "vehicle the mission does not have"))
    ws = mission.world.workspace
    for i, v in enumerate(mission.vehicles):
        traj = plan.trajectories.get(v.id)
        if traj is None:
            result.problems.append(GateProblem(v.id, "vehicles",
                                               f"{v.id}: no trajectory for this vehicle"))
            continue
        bad = _finite_problems(v.id, traj) + _time_problems(v.id, traj)
        result.problems += bad
        if bad:
            continue  # the figures below would be meaningless
        result.problems += _box_problems(v.id, traj, ws.lo, ws.hi, "workspace")
        tol = float(getattr(v, "home_tolerance", 0.5))
        gap = np.maximum(np.maximum(v.home.lo - traj.p[0], traj.p[0] - v.home.hi), 0.0)
        with np.errstate(over="ignore"):
            dist = float(np.linalg.norm(gap))
        if not math.isfinite(dist):
            dist = float(gap.max())
        if dist > tol + ABS_TOL:
            p = traj.p[0]
            result.problems.append(GateProblem(
                v.id, "home", f"{v.id}: the first sample [{_num(p[0])}, {_num(p[1])}, "
                              f"{_num(p[2])}] is {_num(dist)} m outside its home box "
                              f"(home_tolerance {tol:g} m)", 0.0))
        with np.errstate(over="ignore", invalid="ignore"):
            result.problems += _limit_problems(v.id, i, traj, v.limits)
    if vehicle_limits:
        result.problems += check_vehicle_limits(plan, vehicle_limits)
    return result


def _norm_problem(vid: str, traj: VehicleTrajectory, values: np.ndarray,
                  lim: VehicleLimits, field_name: str, times: np.ndarray | None = None
                  ) -> list[GateProblem]:
    """The worst sample of ``values`` (in the unit of ``field_name``'s messages) above the
    vehicle's bound: vehicle, parameter, its value (autopilot units, then SI) and the plan's
    figure, with its time."""
    bound = getattr(lim, field_name)
    if bound is None or len(values) == 0:
        return []
    shown = lim.display(field_name)
    excess = values - (shown + _tol(shown))
    if not (excess > 0).any():
        return []
    k = int(np.argmax(excess))
    unit, what = FIELDS[field_name]
    name = lim.source_of(field_name)
    raw = lim.parameters.get(name)
    limit = f"{name} = {raw:g} ({shown:.2f} {unit})" if raw is not None and \
        not math.isclose(raw, shown) else f"{name} = {shown:g} {unit}"
    t = traj.t if times is None else times
    return [GateProblem(vid, "autopilot",
                        f"{vid}: {limit}: the plan's {what} is "
                        f"{values[k]:.2f} {unit} at t={float(t[k]):.2f} s", float(t[k]))]


def plan_yaw_rates(traj: VehicleTrajectory) -> np.ndarray:
    """ψ̇ (rad/s) at each sample: central differences of the unwrapped yaw (the rate the
    setpoint streamer sends beside ψ)."""
    if len(traj.t) < 2:
        return np.zeros(len(traj.t))
    return np.gradient(np.unwrap(np.asarray(traj.yaw, float)), np.asarray(traj.t, float))


def check_vehicle_limits(plan: Plan,
                         vehicle_limits: Mapping[str, VehicleLimits]) -> list[GateProblem]:
    """The plan against each vehicle's own limits: vehicle, parameter, its value, the plan's
    figure and when."""
    out: list[GateProblem] = []
    for vid, lim in vehicle_limits.items():
        traj = plan.trajectories.get(vid)
        if traj is None or len(traj.t) == 0:
            continue
        h_speed = np.linalg.norm(traj.v[:, :2], axis=1)
        h_acc = np.linalg.norm(traj.a[:, :2], axis=1)
        out += _norm_problem(vid, traj, h_speed, lim, "horizontal_speed")
        out += _norm_problem(vid, traj, traj.v[:, 2], lim, "up_speed")
        out += _norm_problem(vid, traj, -traj.v[:, 2], lim, "down_speed")
        out += _norm_problem(vid, traj, h_acc, lim, "horizontal_accel")
        out += _norm_problem(vid, traj, traj.a[:, 2], lim, "up_accel")
        out += _norm_problem(vid, traj, -traj.a[:, 2], lim, "down_accel")
        rates = plan_yaw_rates(traj)
        out += _norm_problem(vid, traj, np.degrees(np.abs(rates)), lim, "yaw_rate")
        out += _norm_problem(vid, traj, np.degrees(np.abs(plan_yaw_accelerations(traj))),
                             lim, "yaw_accel")
    return out


def plan_yaw_accelerations(traj: VehicleTrajectory) -> np.ndarray:
    """ψ̈ (rad/s²) at each sample: central differences of :func:`plan_yaw_rates` (the change
    of the rate feed-forward the vehicle is asked to follow)."""
    if len(traj.t) < 3:
        return np.zeros(len(traj.t))
    return np.gradient(plan_yaw_rates(traj), np.asarray(traj.t, float))
