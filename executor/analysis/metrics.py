"""Safety, limit and tracking metrics of a flown (or planned) mission, on the mission grid.

Everything here works on :class:`planning.trajectory.VehicleTrajectory` sampled at t_k = k·Ts
in the mission ENU frame, so a plan and a resampled flight are measured the same way:

- mutual distance  min_k ||p_d(t_k) − p_m(t_k)||  per pair, against Γ_dis (eq. 3d);
- obstacle clearance  min_k dist(p_d(t_k), box)  (negative inside: eq. 3b violated);
- blade stand-off during each sweep window  n·(p − s)  against Γ_bla ± ε (eq. 3f);
- v_j and a_j per axis and drone against the drone's asymmetric bounds lo_j ≤ · ≤ hi_j (eq. 5
  constraints), within a tolerance derived from the tracking error (:func:`limit_use`);
- tracking error ||p̃_d(t_k) − p*_d(t_k)|| (the replanning trigger of §4.3 uses the same norm),
  the best-fit time lag of the flown path behind its reference and the heading error.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planning.mission import Box, Mission
from planning.task_service import TaskService, task_service
from planning.trajectory import TaskVisit, VehicleTrajectory


def resample(track: VehicleTrajectory, grid: np.ndarray) -> VehicleTrajectory:
    """Linear interpolation of a track onto ``grid`` (held at the ends)."""
    p = np.column_stack([np.interp(grid, track.t, track.p[:, j]) for j in range(3)])
    v = np.column_stack([np.interp(grid, track.t, track.v[:, j]) for j in range(3)])
    a = np.column_stack([np.interp(grid, track.t, track.a[:, j]) for j in range(3)])
    yaw = np.interp(grid, track.t, np.unwrap(track.yaw))
    return VehicleTrajectory(track.vehicle_id, grid.copy(), p, v, a, yaw)


# Flown acceleration: telemetry carries the estimator's velocity, not an acceleration the
# autopilot controls to (LOCAL_POSITION_NED has none), so a is the derivative of that velocity
# through a Savitzky-Golay filter (local quadratic fit) over ACCEL_WINDOW_S. The window is
# matched to the vehicles' bandwidth: their velocity loops (VELOCITY_GAIN, 2-5 /s) cannot
# change the velocity faster than over 0.2-0.5 s, so what varies faster in the estimate is
# estimation noise (the wander and resets of a PX4 estimate), which a two-sample difference
# amplifies into spikes of 5-16x the bound. The residual noise of that derivative is measured
# on the flight itself (acceleration_noise) and ACCEL_NOISE_SIGMAS of it are added to the
# acceleration tolerance.
ACCEL_WINDOW_S = 0.5
ACCEL_POLYORDER = 2
ACCEL_NOISE_SIGMAS = 4.0
ACCEL_METHOD = (f"derivative of the estimated velocity, Savitzky-Golay order {ACCEL_POLYORDER} "
                f"over {ACCEL_WINDOW_S:g} s; tolerance + {ACCEL_NOISE_SIGMAS:g} sigma of its "
                "measured noise")


def _uniform(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    return grid, np.column_stack([np.interp(grid, t, v[:, j]) for j in range(v.shape[1])]), dt


def _window(n: int, dt: float, window_s: float) -> int:
    w = max(ACCEL_POLYORDER + 1, int(round(window_s / dt)) | 1)  # odd, > polyorder
    return min(w, n if n % 2 else n - 1)


def acceleration_from_velocity(t: np.ndarray, v: np.ndarray,
                               window_s: float = ACCEL_WINDOW_S) -> np.ndarray:
    """a ≈ dv/dt of sampled velocities ``v`` (K, 3) at times ``t``: the derivative of a local
    quadratic fit over ``window_s`` (Savitzky-Golay, on a uniform grid at the median sample
    interval, interpolated back to ``t``). Exact for a velocity linear (or quadratic) in
    time; see :data:`ACCEL_WINDOW_S` for the choice of the window."""
    from scipy.signal import savgol_filter

    if len(t) < ACCEL_POLYORDER + 2:
        return np.zeros_like(v)
    grid, vu, dt = _uniform(t, v)
    w = _window(len(grid), dt, window_s)
    if w <= ACCEL_POLYORDER:
        return np.zeros_like(v)
    au = savgol_filter(vu, w, ACCEL_POLYORDER, deriv=1, delta=dt, axis=0, mode="interp")
    return np.column_stack([np.interp(t, grid, au[:, j]) for j in range(v.shape[1])])


def acceleration_noise(t: np.ndarray, v: np.ndarray,
                       window_s: float = ACCEL_WINDOW_S) -> np.ndarray:
    """Per axis, the standard deviation of the noise that :func:`acceleration_from_velocity`
    leaves in its result: σ_a = σ_v·||c||₂, with σ_v the robust spread (1.4826·MAD) of the
    velocity's residual from its own Savitzky-Golay smoothing and c the derivative filter's
    coefficients (white noise through a linear filter)."""
    from scipy.signal import savgol_coeffs, savgol_filter

    if len(t) < ACCEL_POLYORDER + 2:
        return np.zeros(v.shape[1])
    grid, vu, dt = _uniform(t, v)
    w = _window(len(grid), dt, window_s)
    if w <= ACCEL_POLYORDER:
        return np.zeros(v.shape[1])
    resid = vu - savgol_filter(vu, w, ACCEL_POLYORDER, axis=0, mode="interp")
    sigma_v = 1.4826 * np.median(np.abs(resid - np.median(resid, axis=0)), axis=0)
    gain = float(np.linalg.norm(savgol_coeffs(w, ACCEL_POLYORDER, deriv=1, delta=dt)))
    return sigma_v * gain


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
    #: "planned": over the plan's sweep window; "flown": over the sweep the drone actually
    #: flew (the task service's run: after a replan the sweep moves in time)
    window: str = "planned"

    @property
    def ok(self) -> bool:
        return self.band[0] < self.minimum and self.maximum < self.band[1]


# Tolerance of the limit check (see :func:`limit_use`).
NUMERIC_TOLERANCE = 1e-4  # IPOPT's default constr_viol_tol: a plan within it meets its bounds
# position-loop gain (1/s) of the autopilots' cascades: PX4 MPC_XY_P 0.95, MPC_Z_P 1.0;
# ArduCopter PSC_POSXY_P 1.0, PSC_POSZ_P 1.0 (parameter references, defaults)
POSITION_GAIN = 1.0
# velocity-loop gains (1/s), x y z: PX4 MPC_XY_VEL_P_ACC 1.8, MPC_Z_VEL_P_ACC 4.0; ArduCopter
# PSC_VELXY_P 2.0, PSC_VELZ_P 5.0 (the larger of the two)
VELOCITY_GAIN = (2.0, 2.0, 5.0)


Triple = tuple[float, float, float]


@dataclass
class LimitUse:
    """Flown (or planned) velocity and acceleration per axis against the drone's bounds.

    Each axis is compared with its own bounds, ``lo ≤ v_j ≤ hi`` (vertical: climb against
    hi_z, descent against lo_z; the bounds are asymmetric), within ``*_tolerance`` (see
    :func:`limit_use`).
    """

    vehicle_id: str
    speed_min: Triple
    speed_max: Triple
    accel_min: Triple
    accel_max: Triple
    speed_lo: Triple
    speed_hi: Triple
    accel_lo: Triple
    accel_hi: Triple
    speed_tolerance: Triple = (NUMERIC_TOLERANCE,) * 3
    accel_tolerance: Triple = (NUMERIC_TOLERANCE,) * 3
    accel_method: str = "planned"

    @property
    def max_speed(self) -> Triple:
        """max |v_j| per axis."""
        return tuple(max(abs(a), abs(b)) for a, b in zip(self.speed_min, self.speed_max,
                                                          strict=True))  # type: ignore[return-value]

    @property
    def max_accel(self) -> Triple:
        return tuple(max(abs(a), abs(b)) for a, b in zip(self.accel_min, self.accel_max,
                                                          strict=True))  # type: ignore[return-value]

    @staticmethod
    def _use(lo_v: Triple, hi_v: Triple, lo: Triple, hi: Triple) -> float:
        use = 0.0
        for vmin, vmax, b_lo, b_hi in zip(lo_v, hi_v, lo, hi, strict=True):
            if b_hi > 0:
                use = max(use, vmax / b_hi)
            if b_lo < 0:
                use = max(use, vmin / b_lo)
        return use

    @property
    def speed_use(self) -> float:
        """The largest fraction of a velocity bound reached (1.0: at the bound)."""
        return self._use(self.speed_min, self.speed_max, self.speed_lo, self.speed_hi)

    @property
    def accel_use(self) -> float:
        return self._use(self.accel_min, self.accel_max, self.accel_lo, self.accel_hi)

    @staticmethod
    def _within(lo_v: Triple, hi_v: Triple, lo: Triple, hi: Triple, tol: Triple) -> bool:
        return all(vmin >= b_lo - e and vmax <= b_hi + e
                   for vmin, vmax, b_lo, b_hi, e in zip(lo_v, hi_v, lo, hi, tol, strict=True))

    @property
    def within_bounds(self) -> bool:
        """Every axis within its bounds, with no tolerance at all."""
        zero = (0.0, 0.0, 0.0)
        return (self._within(self.speed_min, self.speed_max, self.speed_lo, self.speed_hi, zero)
                and self._within(self.accel_min, self.accel_max, self.accel_lo, self.accel_hi,
                                 zero))

    @property
    def ok(self) -> bool:
        return (self._within(self.speed_min, self.speed_max, self.speed_lo, self.speed_hi,
                             self.speed_tolerance)
                and self._within(self.accel_min, self.accel_max, self.accel_lo, self.accel_hi,
                                 self.accel_tolerance))


@dataclass
class Tracking:
    """How the flown track followed its reference (the setpoints streamed, or the plan).

    Errors are ||p̃_d(t_k) − p*_d(t_k)|| on the grid; ``lag`` is the least-squares time shift
    of the reference that best explains the flown path (> 0: the drone is behind); heading
    error |wrap(ψ̃ − ψ*)| in degrees.
    """

    vehicle_id: str
    rms: float
    maximum: float
    time_of_max: float
    median: float = float("nan")
    lag: float | None = None
    heading_median_deg: float | None = None
    heading_max_deg: float | None = None
    heading_time_of_max: float | None = None
    axis_max: Triple = (0.0, 0.0, 0.0)  # max |p̃_j − p*_j| per axis
    # whose clock timed the heading: "arrival" (the state samples, stamped as received) or
    # "vehicle" (ATTITUDE time_boot_ms, :mod:`executor.analysis.vehicle_clock`); with the
    # vehicle's clock the figures by arrival stay here, and the receive delays it removed
    heading_clock: str = "arrival"
    heading_arrival_median_deg: float | None = None
    heading_arrival_max_deg: float | None = None
    heading_arrival_time_of_max: float | None = None
    heading_delay_median: float | None = None
    heading_delay_max: float | None = None
    # the same for the position error (median, max, its time, RMS; the best-fit lag stays by
    # arrival): "vehicle" when each state sample is timed by its vehicle's clock
    tracking_clock: str = "arrival"
    arrival_median: float | None = None
    arrival_maximum: float | None = None


@dataclass
class SafetyMetrics:
    pairs: list[PairDistance] = field(default_factory=list)
    clearances: list[Clearance] = field(default_factory=list)
    sweeps: list[SweepStandoff] = field(default_factory=list)
    limits: list[LimitUse] = field(default_factory=list)
    tracking: list[Tracking] = field(default_factory=list)  # against the plan
    tracking_setpoints: list[Tracking] = field(default_factory=list)  # against what was sent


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
    service: Sequence[TaskService] = (),
) -> list[SweepStandoff]:
    """Stand-off n·(p − s) of each drone over each of its sweep windows (eq. 3f band).

    The window is the sweep that drone flew when ``service`` (:func:`task_service` of the same
    tracks) says it served that side (a replan moves the sweep in time: the plan's window
    would then measure the drone elsewhere), else the plan's window."""
    sides = {(b.id, s.id): (b, s) for b in mission.blades for s in b.sides}
    flown = {(u.task_id, u.side_id, u.vehicle): u for u in service
             if u.side_id is not None and u.done and u.start is not None}
    out = []
    for vid, visits in sorted(assignment.items()):
        track = tracks.get(vid)
        if track is None or len(track.t) == 0:
            continue
        for visit in visits:
            if visit.kind != "blade" or visit.side_id is None:
                continue
            blade, side = sides[(visit.task_id, visit.side_id)]
            run = flown.get((visit.task_id, visit.side_id, vid))
            start, end, window = visit.start, visit.end, "planned"
            if run is not None and run.start is not None:
                start, end, window = run.start, run.start + run.duration, "flown"
            sel = (track.t >= start - 1e-9) & (track.t <= end + 1e-9)
            if not np.any(sel):
                continue
            d = (track.p[sel] - np.asarray(side.surface_point)) @ np.asarray(side.normal)
            out.append(SweepStandoff(vid, blade.id, side.id, start, end,
                                     float(d.min()), float(d.max()), blade.band, window))
    return out


def limit_use(
    mission: Mission,
    tracks: dict[str, VehicleTrajectory],
    tracking: dict[str, Tracking] | None = None,
    *,
    flown: bool = False,
) -> list[LimitUse]:
    """Velocity and acceleration per axis against each drone's asymmetric bounds.

    Tolerance, per axis j: ``NUMERIC_TOLERANCE`` (1e-4, IPOPT's constraint tolerance: a plan's
    own samples may overshoot its bounds by that much and are still feasible) plus, for a
    flight, what the autopilot's cascade adds to the feed-forward to correct the largest
    tracking error e_j seen on that axis: the position loop asks for K_P·e_j more speed
    (K_P = ``POSITION_GAIN``) and the velocity loop K_V,j·K_P·e_j more acceleration
    (K_V = ``VELOCITY_GAIN``). A flown speed beyond bound + K_P·e_max is not explained by
    catching up and is reported as a violation. For ``flown`` tracks (accelerations derived
    from the estimated velocity, :func:`acceleration_from_velocity`) the acceleration
    tolerance also holds :data:`ACCEL_NOISE_SIGMAS` × the derivative's noise measured on the
    track (:func:`acceleration_noise`); a real excess (a vehicle accelerating at 2 m/s² for a
    second against a 1 m/s² bound) stays far outside it.
    """
    out = []
    tracking = tracking or {}
    for vid, track in sorted(tracks.items()):
        vehicle = mission.vehicle(vid)
        vel, acc = vehicle.limits.velocity, vehicle.limits.acceleration
        if len(track.t):
            v_lo, v_hi = np.min(track.v, axis=0), np.max(track.v, axis=0)
            a_lo, a_hi = np.min(track.a, axis=0), np.max(track.a, axis=0)
        else:
            v_lo = v_hi = a_lo = a_hi = np.zeros(3)
        tr = tracking.get(vid)
        err = np.asarray(tr.axis_max if tr is not None else (0.0, 0.0, 0.0), dtype=float)
        speed_tol = NUMERIC_TOLERANCE + POSITION_GAIN * err
        accel_tol = NUMERIC_TOLERANCE + np.asarray(VELOCITY_GAIN) * POSITION_GAIN * err
        if flown and len(track.t) > ACCEL_POLYORDER + 1:
            accel_tol = accel_tol + ACCEL_NOISE_SIGMAS * acceleration_noise(track.t, track.v)

        def t3(x: np.ndarray) -> Triple:
            return tuple(float(c) for c in x)  # type: ignore[return-value]

        out.append(LimitUse(vid, t3(v_lo), t3(v_hi), t3(a_lo), t3(a_hi),
                            t3(np.asarray(vel.lo)), t3(np.asarray(vel.hi)),
                            t3(np.asarray(acc.lo)), t3(np.asarray(acc.hi)),
                            t3(speed_tol), t3(accel_tol),
                            ACCEL_METHOD if flown else "planned"))
    return out


def _interp_rows(t: np.ndarray, tp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, tp, fp[:, j]) for j in range(fp.shape[1])])


def best_fit_lag(
    flown: VehicleTrajectory, reference: VehicleTrajectory,
    lo: float = -1.0, hi: float = 3.0,
) -> float | None:
    """τ* = argmin_τ mean_k ||p̃(t_k) − p*(t_k − τ)||² (least-squares shift of the reference,
    > 0: the flown path is behind it), over the samples where t_k − τ lies in the reference.

    A coarse scan (0.05 s steps, on every 4th sample) over [lo, hi], a fine one (10 ms steps,
    every sample) around its minimum, then the vertex of the parabola through the three best
    points. None when the reference does not move (a shift is then not observable) or too few
    samples overlap.
    """
    t, p = np.asarray(flown.t, float), np.asarray(flown.p, float)
    rt, rp = np.asarray(reference.t, float), np.asarray(reference.p, float)
    if len(t) < 3 or len(rt) < 3:
        return None
    if float(np.max(np.ptp(rp, axis=0))) < 1e-3:
        return None

    def cost(tau: float, step: int = 1) -> float:
        s = t[::step] - tau
        mask = (s >= rt[0]) & (s <= rt[-1])
        if mask.sum() < max(3, len(s) // 2):
            return math.inf
        d = p[::step][mask] - _interp_rows(s[mask], rt, rp)
        return float(np.mean(np.sum(d * d, axis=1)))

    coarse = np.arange(lo, hi + 1e-9, 0.05)
    costs = np.array([cost(x, 4 if len(t) > 400 else 1) for x in coarse])
    if not np.any(np.isfinite(costs)):
        return None
    c0 = float(coarse[int(np.argmin(costs))])
    h = 0.01
    fine = np.arange(c0 - 0.06, c0 + 0.06 + 1e-9, h)
    fcost = np.array([cost(x) for x in fine])
    i = int(np.argmin(fcost))
    best = float(fine[i])
    if 0 < i < len(fine) - 1 and np.all(np.isfinite(fcost[i - 1:i + 2])):
        y0, y1, y2 = fcost[i - 1:i + 2]
        denom = y0 - 2 * y1 + y2
        if denom > 0:
            best += h * 0.5 * (y0 - y2) / denom
    return best


def tracking_errors(
    flown: dict[str, VehicleTrajectory], planned: dict[str, VehicleTrajectory]
) -> list[Tracking]:
    """Tracking of each flown track against its reference (``planned``: the setpoints streamed,
    or the plan), interpolated at the flown sample times: ||p̃ − p*|| (median, RMS, max), the
    per-axis maxima, the best-fit lag and the heading error |wrap(ψ̃ − ψ*)|."""
    out = []
    for vid, track in sorted(flown.items()):
        plan = planned.get(vid)
        if plan is None or len(track.t) == 0 or len(plan.t) == 0:
            continue
        sel = (track.t >= plan.t[0] - 1e-9) & (track.t <= plan.t[-1] + 1e-9)
        if not np.any(sel):
            continue
        tt, pp = track.t[sel], track.p[sel]
        ref = _interp_rows(tt, plan.t, plan.p)
        diff = pp - ref
        err = np.linalg.norm(diff, axis=1)
        k = int(np.argmax(err))
        heading = np.abs(_wrap(np.asarray(track.yaw, float)[sel]
                               - np.interp(tt, plan.t, np.unwrap(plan.yaw))))
        h = int(np.argmax(heading))
        head_track = VehicleTrajectory(vid, tt, pp, track.v[sel], track.a[sel], track.yaw[sel])
        out.append(Tracking(
            vid, float(np.sqrt(np.mean(err**2))), float(err[k]), float(tt[k]),
            median=float(np.median(err)), lag=best_fit_lag(head_track, plan),
            heading_median_deg=float(np.degrees(np.median(heading))),
            heading_max_deg=float(np.degrees(heading[h])),
            heading_time_of_max=float(tt[h]),
            axis_max=tuple(float(c) for c in np.max(np.abs(diff), axis=0))))  # type: ignore[arg-type]
    return out


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def safety_metrics(
    mission: Mission,
    tracks: dict[str, VehicleTrajectory],
    assignment: dict[str, list[TaskVisit]],
    planned: dict[str, VehicleTrajectory] | None = None,
    setpoints: dict[str, VehicleTrajectory] | None = None,
    *,
    flown: bool = False,
) -> SafetyMetrics:
    """Every metric of this module. Tracking is measured against ``planned`` (the plan: what
    the formula was planned on) and, when given, against ``setpoints`` (the reference streamed:
    the plan with any splices, time lead or feed-forward the flight applied); the limit
    tolerance comes from the tracking of what the autopilot was chasing (the setpoints if
    given, else the plan)."""
    tracking = tracking_errors(tracks, planned) if planned else []
    streamed = tracking_errors(tracks, setpoints) if setpoints else []
    chased = streamed or tracking
    return SafetyMetrics(
        pairs=mutual_distances(mission, tracks),
        clearances=obstacle_clearances(mission, tracks),
        sweeps=sweep_standoffs(mission, tracks, assignment, task_service(mission, tracks)),
        limits=limit_use(mission, tracks, {t.vehicle_id: t for t in chased}, flown=flown),
        tracking=tracking,
        tracking_setpoints=streamed,
    )
