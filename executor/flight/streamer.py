"""The setpoint streamer and its segments.

One streamer thread sends every vehicle's ``SET_POSITION_TARGET_LOCAL_NED`` for tick j when the
executor clock reads ``c₀ + j·Ts`` (an absolute deadline, the wall time ``w₀ + j·Ts/K`` with K the
speedup unless the clock is held in lockstep with simulated vehicles), never ``sleep(Ts)``, so
the stream does not drift; a late tick is sent at once and missed ones are skipped, not bunched.
The mission starts at tick j₀ for all drones at once: at tick j every drone d is sent
p_d(t_k), t_k = (j − j₀)·Ts (paper §3.1: all trajectories share the grid t_k = k·Ts), with
velocity and acceleration feed-forward and yaw, converted to each vehicle's local NED by its
:class:`~vehicles.frames.LocalFrame`. The NED rows are computed once per segment (and per
splice), so a tick costs one pack and one non-blocking ``sendto`` per vehicle.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from planning.trajectory import VehicleTrajectory
from vehicles.frames import wrap_pi
from vehicles.link import realtime_thread
from vehicles.state import VehicleState

if TYPE_CHECKING:
    from executor.flight.flight import Flight


ROW = 11  # setpoint row: p(3), v(3), a(3), ψ, ψ̇
#: segment phases an operator interrupt stops at the next tick (holds and landings go on)
MOVING_PHASES = ("mission", "transit")


def yaw_rates(t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """ψ̇ (rad/s) of the samples ``yaw`` at times ``t``: central differences of the unwrapped
    heading (one-sided at the ends), the feed-forward the autopilots take next to ψ."""
    if len(t) < 2:
        return np.zeros(len(t))
    return np.gradient(np.unwrap(np.asarray(yaw, float)), np.asarray(t, float))


def sample_rows(traj: VehicleTrajectory, times: np.ndarray) -> np.ndarray:
    """ENU rows [p(3), v(3), a(3), ψ, ψ̇] of ``traj`` at ``times`` (linear, held at the ends:
    v, a and ψ̇ are the plan's own there, the plan ends at rest)."""
    tt = np.clip(times, traj.t[0], traj.t[-1])
    cols = [np.interp(tt, traj.t, traj.p[:, j]) for j in range(3)]
    cols += [np.interp(tt, traj.t, traj.v[:, j]) for j in range(3)]
    cols += [np.interp(tt, traj.t, traj.a[:, j]) for j in range(3)]
    yaw = np.interp(tt, traj.t, np.unwrap(traj.yaw))
    cols.append(np.asarray(wrap_pi(yaw)).reshape(-1))
    rate = np.interp(tt, traj.t, yaw_rates(traj.t, traj.yaw))
    outside = (np.asarray(times) < traj.t[0]) | (np.asarray(times) > traj.t[-1])
    cols.append(np.where(outside, 0.0, rate))
    return np.column_stack(cols)


#: the transit's and the separated moves' heading profile: at most this yaw rate (rad/s) and
#: yaw acceleration (rad/s²). PX4's yaw-rate loop lags by τ_r ≈ 0.4–0.5 s on SIH (sitl_mock.physics
#: states the figure; its heading loop ψ̇_sp = MC_YAW_P·Δψ + ψ̇_ff): a heading profile with
#: ψ̈ = 1.6 rad/s² is flown ~10° past its end, with 0.3 rad/s² < 4°, well inside the arrival
#: gate's 10° (ArduCopter follows it more closely still)
LINE_YAW_RATE = 0.5
LINE_YAW_ACCEL = 0.3


def trapezoid(d: float, vmax: float, amax: float,
              t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Rest-to-rest 0 → d ≥ 0 with |v| ≤ vmax, |a| ≤ amax, sampled at ``t`` ≥ 0:
    (s, v, a, duration T).

    s(t) = ½ a t² (t < t₁), v (t − t₁/2) (cruise), d − ½ a (T − t)² (t > T − t₁), d after T;
    triangular when d < v²/a: t₁ = √(d/a), T = 2 t₁.
    """
    s = np.full(len(t), d, float)
    v = np.zeros(len(t))
    a = np.zeros(len(t))
    if d <= 0 or vmax <= 0 or amax <= 0:
        return np.zeros(len(t)), v, a, 0.0
    if d * amax < vmax * vmax:
        t1 = math.sqrt(d / amax)
        vpk = amax * t1
        total = 2 * t1
    else:
        t1 = vmax / amax
        vpk = vmax
        total = d / vmax + t1
    up = t < t1
    cruise = (t >= t1) & (t < total - t1)
    down = (t >= total - t1) & (t < total)
    s[up], v[up], a[up] = 0.5 * amax * t[up] ** 2, amax * t[up], amax
    s[cruise], v[cruise] = 0.5 * amax * t1 * t1 + vpk * (t[cruise] - t1), vpk
    r = total - t[down]
    s[down], v[down], a[down] = d - 0.5 * amax * r * r, amax * r, -amax
    return s, v, a, total


def line_rows(p0: np.ndarray, p1: np.ndarray, yaw0: float, yaw1: float, vmax: float,
              amax: float, ts: float, yaw_rate: float = LINE_YAW_RATE,
              yaw_accel: float = LINE_YAW_ACCEL) -> np.ndarray:
    """A rest-to-rest straight line p0 → p1 with a trapezoidal speed profile (|v| ≤ vmax,
    |a| ≤ amax), sampled every ``ts``; the heading turns the shortest way ψ0 → ψ1 with its own
    trapezoidal profile (|ψ̇| ≤ ``yaw_rate``, |ψ̈| ≤ ``yaw_accel``, ψ̇ sent as the
    feed-forward), both starting at once; the rows end when the later of the two is at rest.

    A heading that turns at a constant rate from a standstill (a step of ψ̇ at both ends) is
    flown with an overshoot once the feed-forward drops to zero; the bounded ψ̈ does not.
    """
    d_vec = np.asarray(p1, float) - np.asarray(p0, float)
    d = float(np.linalg.norm(d_vec))
    dyaw = float(wrap_pi(yaw1 - yaw0))
    u = d_vec / d if d > 1e-9 else np.zeros(3)
    _, _, _, t_move = trapezoid(d, vmax, amax, np.zeros(0))
    _, _, _, t_turn = trapezoid(abs(dyaw), yaw_rate, yaw_accel, np.zeros(0))
    total = max(t_move, t_turn, ts)
    n = int(math.ceil(total / ts - 1e-9))
    t = np.arange(n + 1) * ts
    s, v, a, _ = trapezoid(d, vmax, amax, t)
    psi, rate, _, _ = trapezoid(abs(dyaw), yaw_rate, yaw_accel, t)
    sign = 1.0 if dyaw >= 0 else -1.0
    rows = np.zeros((len(t), ROW))
    rows[:, 0:3] = np.asarray(p0, float) + np.outer(s, u)
    rows[:, 3:6] = np.outer(v, u)
    rows[:, 6:9] = np.outer(a, u)
    rows[:, 9] = np.asarray(wrap_pi(yaw0 + sign * psi))
    rows[:, 10] = sign * rate
    rows[-1, 0:3] = p1
    rows[-1, 3:9] = 0.0
    rows[-1, 9] = wrap_pi(yaw0 + dyaw)
    rows[-1, 10] = 0.0
    return rows


def brake_rows(p0: np.ndarray, v0: np.ndarray, yaw: float, decel: float,
               ts: float) -> np.ndarray:
    """From ``p0`` at velocity ``v0`` to rest at a constant deceleration ``decel`` along the
    velocity, heading held: s(t) = v t − ½ a t², t ≤ v/a (stops at v²/(2a)); sampled every
    ``ts``, the last row at rest."""
    p0 = np.asarray(p0, float)
    v0 = np.asarray(v0, float) if v0 is not None else np.zeros(3)
    speed = float(np.linalg.norm(v0))
    t_stop = speed / decel if decel > 0 else 0.0
    n = max(1, int(math.ceil(t_stop / ts)) + 1)
    t = np.minimum(np.arange(n) * ts, t_stop)
    rows = np.zeros((n, ROW))
    u = v0 / speed if speed > 1e-9 else np.zeros(3)
    s = speed * t - 0.5 * decel * t * t
    rows[:, 0:3] = p0 + np.outer(s, u)
    rows[:, 3:6] = np.outer(speed - decel * t, u)
    rows[:, 6:9] = np.where((t < t_stop)[:, None], -decel * u, 0.0)
    rows[:, 9] = yaw
    rows[-1, 3:9] = 0.0
    return rows


@dataclass
class Segment:
    """Setpoints from tick ``start`` on: ENU rows and the NED rows sent (held after the end)."""

    start: int
    enu: np.ndarray  # (K, 11): p, v, a, ψ, ψ̇ in the mission ENU frame
    ned: np.ndarray  # (K, 11): the same in the vehicle's local NED (before drag feed-forward)
    phase: str

    def row(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        i = min(max(j - self.start, 0), len(self.enu) - 1)
        return self.enu[i], self.ned[i]

    @property
    def end(self) -> int:
        return self.start + len(self.enu) - 1



class Streamer:
    """One thread sending every vehicle's setpoint at absolute deadlines ``w₀ + j·Ts/K``."""

    def __init__(self, flight: Flight, ts: float) -> None:
        self.flight = flight
        self.ts = ts
        self.segments: dict[str, Segment | None] = {vid: None for vid in flight.drivers}
        self.first_sent: dict[str, float] = {}  # clock time of the first setpoint per vehicle
        self.j = -1
        self.mission_start: int | None = None  # streamer tick of mission tick 0
        self.late = 0
        self.skipped = 0
        self.realtime = False
        self.record_timing = flight.options.record_timing
        self.cpu = 0.0  # s of CPU this thread used (set when it ends)
        self.timing: list[tuple[float, float]] = []  # per tick: (start, end) − deadline, s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoint-streamer",
                                        daemon=True)
        self._boot = flight.clock.now()
        self.tick_listeners: list[Callable[[int, float, dict[str, np.ndarray]], None]] = []

    def start(self) -> None:
        clock = self.flight.clock
        if self.flight.log is not None:
            # the log writer works in the 60 % of each period after a tick's sends
            self.flight.log.pace(0.6 * self.ts / clock.speedup)
        self._c0 = clock.now() + 0.01 * clock.speedup
        # in lockstep the clock (and so the vehicles) waits for the next tick to be sent
        thread = self._thread
        clock.progress_cap = lambda: (self._c0 + (self.j + 1) * self.ts if thread.is_alive()
                                      else math.inf)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.flight.clock.progress_cap = None
        if self.flight.log is not None:
            self.flight.log.pace(None)

    def clock_of(self, j: int) -> float:
        """Executor clock time of streamer tick j."""
        return self._c0 + j * self.ts

    def next_tick(self) -> int:
        return self.j + 1

    def set_segment(self, vid: str, seg: Segment | None) -> None:
        self.segments[vid] = seg
        if seg is None:
            self.first_sent.pop(vid, None)

    def _stop_moving(self, j: int) -> None:
        """After an operator interrupt no vehicle flies on along the mission or the transit:
        from tick ``j`` (the first sent after the interrupt was taken, whatever the main
        thread is doing) each one streaming either brakes to rest where it is; the bring-down
        then holds and lands it (:mod:`executor.flight.bringdown`)."""
        moving = [vid for vid, seg in self.segments.items()
                  if seg is not None and seg.phase in MOVING_PHASES]
        if moving:
            self.flight.lander.brake(moving, j)

    def stream_age(self, vid: str) -> float:
        first = self.first_sent.get(vid)
        return 0.0 if first is None else self.flight.clock.now() - first

    def _run(self) -> None:
        flight = self.flight
        if flight.options.realtime:
            self.realtime = realtime_thread(10)
        clock = flight.clock
        k = clock.speedup
        ts = self.ts
        drivers = flight.drivers
        logw = flight.log
        gate = flight.hub.gate
        drag = flight.drag
        vbias = flight.velocity_bias
        j = 0
        while not self._stop.is_set():
            c = self.clock_of(j)
            if not clock.wait_until(c, self._stop):
                break
            started = clock.now()
            if started - c > ts:
                missed = int((started - c) // ts)
                self.skipped += missed
                j += missed
                continue
            self.j = j
            if flight.interrupts.level >= 1:
                self._stop_moving(j)
            boot_ms = int((c - self._boot) * 1000.0)
            ms = self.mission_start
            k = None if ms is None else j - ms
            t_mission = math.nan if k is None else k * self.ts
            sent: dict[str, np.ndarray] = {}
            # the receiver waits until this tick is out (but never holds a tick up > 2 ms)
            gated = gate.acquire(timeout=0.002)
            for vid, seg in self.segments.items():
                if seg is None:
                    continue
                enu, ned = seg.row(j)
                est = drag.get(vid)
                if est is not None and est.k != 0.0:
                    ned = est.apply_row(ned)  # a + k·v: pays for the airframe's drag
                vb = vbias.get(vid)
                if vb is not None:
                    ned = vb.apply_row(ned)  # v + w·b̂: the estimator's own inconsistency
                drv = drivers[vid]
                drv.send_bytes(drv.encode_setpoint(boot_ms, ned))
                if vid not in self.first_sent:
                    self.first_sent[vid] = c
                sent[vid] = enu
                if logw is not None:
                    # ENU: the reference (plan); NED: the row as sent (drag and velocity-bias
                    # terms, ψ̇)
                    logw.setpoint(vid, j, c, seg.phase, enu, ned)
            if gated:
                gate.release()
            done = clock.now()
            if done - c > 0.5 * ts:
                self.late += 1
            if self.record_timing:
                self.timing.append(((started - c) / k, (done - c) / k))
            if logw is not None:
                logw.open_window()
            for listener in self.tick_listeners:
                listener(j, t_mission, sent)
            j += 1
        self.cpu = time.thread_time()



def to_ned(frame: Any, enu: np.ndarray) -> np.ndarray:
    """ENU rows [p, v, a, ψ, ψ̇] -> the vehicle's local NED rows (vehicles.frames does the
    maths: :meth:`~vehicles.frames.LocalFrame.rows_to_vehicle`)."""
    return frame.rows_to_vehicle(enu)


def hold_rows(state: VehicleState) -> np.ndarray:
    """One row holding ``state``'s position and heading (at rest)."""
    row = np.zeros((1, ROW))
    row[0, 0:3] = state.position
    row[0, 9] = state.attitude.yaw
    return row
