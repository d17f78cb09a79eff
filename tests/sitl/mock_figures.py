"""Flight figures of the mock, measured the way they were measured on the real autopilots.

An in-process ground station (:class:`Driver`) flies one vehicle through MAVLink (real pymavlink
packing and parsing, no sockets, exact simulated time) and records what a ground station sees
(LOCAL_POSITION_NED and ATTITUDE at 50 Hz). The manoeuvres:

* :func:`step_response`: hovering at 5 m, a position-only setpoint 3 m away (north, or up):
  time until first within 0.3 m, time settled (staying within 0.15 m = 5 %), overshoot, peak
  speed (real PX4 SIH: 2.4–3.4 s, 0.28–0.48 m, 1.7–1.85 m/s; climb 4.2–5.4 s, 1.4–1.7 m/s;
  ArduCopter SITL: 2.5 s, 3.0 s, 0.17 m, 1.8 m/s);
* :func:`line_lag`: an 8 m line at 1 m/s with 20 Hz setpoints, for each kind of setpoint
  (issue 15 "Why PX4 lags"): along-track median error, best-fit time lag, heading median
  error; the line accelerates and decelerates at 1 m/s² and the heading turns at 2.5 °/s;
* :func:`circle_tracking`: a 2.5 m circle at 0.9 m/s with position, velocity and acceleration
  feed-forward: median / max tracking error and best-fit lag;
* :func:`hover_wander`: 60 s at a fixed setpoint: median distance of the reported position from
  the setpoint and median reported speed (real PX4: 0.3–0.4 m, 0.25–0.33 m/s);
* :func:`timings`: seconds from boot to armable, from the last setpoint to the offboard-loss
  failsafe, and the heartbeat period.
"""

from __future__ import annotations

import math
import os
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from sitl_mock.autopilot import create_autopilot  # noqa: E402
from sitl_mock.config import AutopilotConfig  # noqa: E402

NAN = float("nan")
# type_mask bits (1 = ignore): 1 2 4 position, 8 16 32 velocity, 64 128 256 acceleration,
# 1024 yaw, 2048 yaw rate
MASK_P_YAW = 8 | 16 | 32 | 64 | 128 | 256 | 2048
MASK_PV_YAW = 64 | 128 | 256 | 2048
MASK_PVA_YAW = 2048
MASK_PVA_YAW_RATE = 0
RECORD_HZ = 50.0


@dataclass
class Track:
    t: list[float] = field(default_factory=list)
    p: list[tuple[float, float, float]] = field(default_factory=list)
    v: list[tuple[float, float, float]] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)


class Driver:
    """An in-process ground station flying one mock vehicle in simulated time."""

    def __init__(self, autopilot: str = "px4", ideal: bool = False, seed: int = 0,
                 **cfg) -> None:
        if ideal:
            cfg.setdefault("realism", frozenset())
        cfg.setdefault("ready_delay", 1.0)
        self.cfg = AutopilotConfig(autopilot=autopilot, seed=seed, state_file=None, **cfg)
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        self.latest: dict[str, object] = {}
        self.acks: list = []
        self.ap = create_autopilot(self.cfg, self._transmit)
        self.tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = self.ap.dialect.MAVLink(None)
        self.parser.robust_parsing = True
        self.stream: Callable[[float], object] | None = None
        self.stream_hz = 20.0
        self._next_sp = 0.0
        self._next_hb = 0.0
        self._next_rec = 0.0
        self.track: Track | None = None
        self.heartbeats: list[float] = []
        for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"),
                         20_000)

    def _transmit(self, buf: bytes) -> None:
        for msg in self.rx.parse_buffer(buf) or []:
            name = msg.get_type()
            self.latest[name] = msg
            if name == "COMMAND_ACK":
                self.acks.append(msg)
            elif name == "HEARTBEAT":
                self.heartbeats.append(self.ap.sim_time)

    @property
    def t(self) -> float:
        return self.ap.sim_time

    def send(self, msg) -> None:
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        for m in self.parser.parse_buffer(buf) or []:
            self.ap.handle(m)

    def command(self, command: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self.send(self.tx.command_long_encode(self.cfg.sysid, 1, command, 0, *p))
        acks = [a for a in self.acks[n:] if a.command == command]
        return acks[0].result if acks else None

    def setpoint(self, t_plan: float, p, v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw=0.0,
                 yaw_rate=0.0, mask=MASK_P_YAW):
        return self.tx.set_position_target_local_ned_encode(
            int(t_plan * 1000), self.cfg.sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, p[0], p[1],
            p[2], v[0], v[1], v[2], a[0], a[1], a[2], yaw, yaw_rate)

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        end = self.t + seconds
        while self.t < end - 1e-9:
            if self.t >= self._next_hb:
                self._next_hb = self.t + 1.0
                self.send(self.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                   0, 0, 0))
            if self.stream is not None and self.t >= self._next_sp - 1e-9:
                self._next_sp += 1.0 / self.stream_hz
                if self._next_sp < self.t:
                    self._next_sp = self.t + 1.0 / self.stream_hz
                msg = self.stream(self.t)
                if msg is not None:
                    self.send(msg)
            self.ap.step()
            if self.track is not None and self.t >= self._next_rec - 1e-9:
                self._next_rec = self.t + 1.0 / RECORD_HZ
                lp = self.latest.get("LOCAL_POSITION_NED")
                at = self.latest.get("ATTITUDE")
                if lp is not None and at is not None:
                    tr = self.track
                    tr.t.append(self.t)
                    tr.p.append((lp.x, lp.y, lp.z))
                    tr.v.append((lp.vx, lp.vy, lp.vz))
                    tr.yaw.append(at.yaw)
            if until is not None and until():
                return True
        return until is None

    def start_recording(self) -> Track:
        self.track = Track()
        self._next_rec = self.t
        return self.track

    def position(self) -> tuple[float, float, float]:
        lp = self.latest["LOCAL_POSITION_NED"]
        return lp.x, lp.y, lp.z

    def hover(self, z: float = -5.0, x: float = 0.0, y: float = 0.0, settle: float = 8.0
              ) -> None:
        """Boot, arm, take off and hold at (x, y, z) under offboard (PX4) / GUIDED control."""
        self.run(self.cfg.ready_delay + 0.2)
        ap = self.ap
        hold = (x, y, z)
        if self.cfg.autopilot == "px4":
            self.stream = lambda t: self.setpoint(t, hold)
            self.run(1.2)
            assert self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                6, 0) == M.MAV_RESULT_ACCEPTED
            assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        else:
            assert self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                4) == M.MAV_RESULT_ACCEPTED
            assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -z) == \
                M.MAV_RESULT_ACCEPTED
            assert self.run(30, lambda: not ap.guided_takeoff)
            self.stream = lambda t: self.setpoint(t, hold)
        self.run(settle)


# ------------------------------------------------------------------------------ helpers
def best_fit_lag(tr: Track, plan: Callable[[float], tuple], t0: float, t1: float,
                 lags: tuple[float, float] = (-1.0, 2.5), step: float = 0.01) -> float:
    """The time shift tau minimising the mean squared distance |p(t) - p_plan(t - tau)|."""
    idx = [i for i, t in enumerate(tr.t) if t0 <= t <= t1]
    best, best_tau = math.inf, 0.0
    n = int(round((lags[1] - lags[0]) / step))
    for k in range(n + 1):
        tau = lags[0] + k * step
        err = 0.0
        for i in idx:
            q = plan(tr.t[i] - tau)[0]
            p = tr.p[i]
            err += (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2
        if err < best:
            best, best_tau = err, tau
    return best_tau


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ------------------------------------------------------------------------------ step
@dataclass
class StepFigures:
    first_within: float  # s until first within 0.3 m
    settled: float  # s until it stays within 0.15 m
    overshoot: float  # m beyond the target
    peak_speed: float  # m/s


def step_response(autopilot: str = "px4", axis: str = "x", distance: float = 3.0,
                  ideal: bool = False, seed: int = 0, **cfg) -> StepFigures:
    d = Driver(autopilot, ideal=ideal, seed=seed, **cfg)
    d.hover(-5.0)
    start = d.position()
    target = (start[0] + distance, start[1], -5.0) if axis == "x" else \
        (start[0], start[1], -5.0 - distance)
    d.stream = lambda t: d.setpoint(t, target)
    t0 = d.t
    tr = d.start_recording()
    d.run(12.0)
    k = 0 if axis == "x" else 2
    sign = 1.0 if axis == "x" else -1.0
    err = [(target[k] - p[k]) * sign for p in tr.p]  # remaining distance along the step
    speeds = [abs(v[k]) for v in tr.v]
    first = next((tr.t[i] - t0 for i, e in enumerate(err) if abs(e) <= 0.3), math.inf)
    last_out = max((i for i, e in enumerate(err) if abs(e) > 0.15), default=-1)
    settled = tr.t[last_out + 1] - t0 if last_out + 1 < len(tr.t) else math.inf
    return StepFigures(first, settled, max(0.0, -min(err)), max(speeds))


def climb_from_ground(autopilot: str = "px4", height: float = 3.0, ideal: bool = False,
                      seed: int = 0, **cfg) -> StepFigures:
    """A climb of ``height`` from the ground under offboard control, timed from the request
    (PX4: armed in Hold, motors spooled up, then the setpoint streamed and OFFBOARD; ArduPilot:
    GUIDED, armed, NAV_TAKEOFF)."""
    d = Driver(autopilot, ideal=ideal, seed=seed, **cfg)
    d.run(d.cfg.ready_delay + 0.2)
    target = (0.0, 0.0, -height)
    if autopilot == "px4":
        d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        d.stream = lambda t: d.setpoint(t, target)
        d.run(1.2)
        t0 = d.t
        tr = d.start_recording()
        d.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    else:
        d.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        t0 = d.t
        tr = d.start_recording()
        d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        d.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
    d.run(12.0)
    err = [p[2] - target[2] for p in tr.p]  # > 0: below the target
    first = next((tr.t[i] - t0 for i, e in enumerate(err) if abs(e) <= 0.3), math.inf)
    last_out = max((i for i, e in enumerate(err) if abs(e) > 0.15), default=-1)
    settled = tr.t[last_out + 1] - t0 if last_out + 1 < len(tr.t) else math.inf
    return StepFigures(first, settled, max(0.0, -min(err)), max(-v[2] for v in tr.v))


# ------------------------------------------------------------------------------ line lag
def line_plan(t: float) -> tuple[tuple, tuple, tuple, float, float]:
    """8 m along north at 1 m/s (±1 m/s² ramps), heading turning 2.5 °/s while moving;
    returns (p, v, a, yaw, yaw_rate) in NED, plan time t (0 = start)."""
    acc, vmax, length = 1.0, 1.0, 8.0
    tr = vmax / acc
    tc = (length - vmax * tr) / vmax
    total = 2 * tr + tc
    tt = min(max(t, 0.0), total)
    if tt < tr:
        s, v, a = 0.5 * acc * tt * tt, acc * tt, acc
    elif tt < tr + tc:
        s, v, a = 0.5 * acc * tr * tr + vmax * (tt - tr), vmax, 0.0
    else:
        u = tt - tr - tc
        s = 0.5 * acc * tr * tr + vmax * tc + vmax * u - 0.5 * acc * u * u
        v, a = vmax - acc * u, -acc
    if t <= 0.0 or t >= total:
        v, a = 0.0, 0.0
    rate = math.radians(2.5) if 0.0 < t < total else 0.0
    yaw = math.radians(2.5) * tt
    return (s, 0.0, -5.0), (v, 0.0, 0.0), (a, 0.0, 0.0), yaw, rate


LINE_DURATION = 9.0
LINE_VARIANTS = ("position+yaw", "+velocity", "+acceleration", "+yaw rate", "+drag 1.0",
                 "all 0.4 s ahead")


@dataclass
class LagFigures:
    along_track_median: float  # m
    lag: float  # s, best fit
    heading_median_deg: float


def line_lag(autopilot: str = "px4", variant: str = "position+yaw", ideal: bool = False,
             seed: int = 0, drag_k: float = 1.0, **cfg) -> LagFigures:
    d = Driver(autopilot, ideal=ideal, seed=seed, **cfg)
    d.hover(-5.0)
    t_start = d.t + 0.5
    lead = 0.4 if variant == "all 0.4 s ahead" else 0.0

    def plan(t: float):
        return line_plan(t - t_start)

    def sp(t: float):
        p, v, a, yaw, yr = plan(t + lead)
        if variant == "position+yaw":
            return d.setpoint(t, p, yaw=yaw, mask=MASK_P_YAW)
        if variant == "+velocity":
            return d.setpoint(t, p, v, yaw=yaw, mask=MASK_PV_YAW)
        if variant == "+acceleration":
            return d.setpoint(t, p, v, a, yaw=yaw, mask=MASK_PVA_YAW)
        if variant == "+yaw rate":
            return d.setpoint(t, p, v, a, yaw, yr, mask=MASK_PVA_YAW_RATE)
        if variant == "+drag 1.0":
            a2 = tuple(a[i] + drag_k * v[i] for i in range(3))
            return d.setpoint(t, p, v, a2, yaw, yr, mask=MASK_PVA_YAW_RATE)
        return d.setpoint(t, p, v, a, yaw, yr, mask=MASK_PVA_YAW_RATE)

    d.stream = sp
    tr = d.start_recording()
    d.run(0.5 + LINE_DURATION + 3.0)
    t0, t1 = t_start, t_start + LINE_DURATION
    idx = [i for i, t in enumerate(tr.t) if t0 <= t <= t1]
    along = [abs(tr.p[i][0] - plan(tr.t[i])[0][0]) for i in idx]
    heading = [abs(math.degrees(_wrap(tr.yaw[i] - plan(tr.t[i])[3]))) for i in idx]
    lag = best_fit_lag(tr, lambda t: plan(t), t0, t1)
    return LagFigures(statistics.median(along), lag, statistics.median(heading))


# ------------------------------------------------------------------------------ circle
def circle_plan(t: float) -> tuple[tuple, tuple, tuple]:
    """A 2.5 m-radius circle at 0.9 m/s (0.32 m/s²) after a smooth 5 s spin-up (NED, z -5)."""
    r, w, T = 2.5, 0.36, 5.0
    if t <= 0.0:
        phi, dphi, ddphi = 0.0, 0.0, 0.0
    elif t < T:
        u = t / T
        phi = w * T * (u ** 3 - u ** 4 / 2)
        dphi = w * u * u * (3 - 2 * u)
        ddphi = w * 6 * u * (1 - u) / T
    else:
        phi, dphi, ddphi = w * T / 2 + w * (t - T), w, 0.0
    c, s = math.cos(phi), math.sin(phi)
    return ((r * c - r, r * s, -5.0), (-r * s * dphi, r * c * dphi, 0.0),
            (-r * c * dphi ** 2 - r * s * ddphi, -r * s * dphi ** 2 + r * c * ddphi, 0.0))


@dataclass
class CircleFigures:
    median: float
    max: float
    lag: float


def circle_tracking(autopilot: str = "px4", ideal: bool = False, seed: int = 0,
                    duration: float = 30.0, yaw: float = 0.0, **cfg) -> CircleFigures:
    d = Driver(autopilot, ideal=ideal, seed=seed, **cfg)
    d.hover(-5.0)
    t_start = d.t + 0.5

    def sp(t: float):
        p, v, a = circle_plan(t - t_start)
        return d.setpoint(t, p, v, a, yaw=yaw, mask=MASK_PVA_YAW)

    d.stream = sp
    tr = d.start_recording()
    d.run(0.5 + duration)
    t0, t1 = t_start + 6.0, t_start + duration
    idx = [i for i, t in enumerate(tr.t) if t0 <= t <= t1]
    err = [math.dist(tr.p[i], circle_plan(tr.t[i] - t_start)[0]) for i in idx]
    lag = best_fit_lag(tr, lambda t: circle_plan(t - t_start), t0, t1)
    return CircleFigures(statistics.median(err), max(err), lag)


# ------------------------------------------------------------------------------ wander
@dataclass
class WanderFigures:
    median_distance: float
    median_speed: float
    max_distance: float


def hover_wander(autopilot: str = "px4", seed: int = 0, seconds: float = 60.0,
                 **cfg) -> WanderFigures:
    d = Driver(autopilot, ideal=False, seed=seed, **cfg)
    d.hover(-5.0, settle=5.0)
    tr = d.start_recording()
    d.run(seconds)
    dist = [math.hypot(p[0], p[1]) for p in tr.p]
    speed = [math.hypot(v[0], v[1]) for v in tr.v]
    return WanderFigures(statistics.median(dist), statistics.median(speed), max(dist))


# ------------------------------------------------------------------------------ timings
@dataclass
class TimingFigures:
    ready_to_arm: float  # s after boot until the first accepted arm
    offboard_loss: float  # s from the last setpoint to the failsafe mode change
    failsafe_mode: str
    heartbeat_period: float  # s


def timings(autopilot: str = "px4", **cfg) -> TimingFigures:
    cfg.setdefault("ready_delay", None)
    d = Driver(autopilot, ideal=False, **cfg)
    ap = d.ap
    ready = math.inf
    while d.t < 30.0:
        d.run(0.1)
        if ap.arm_refusal() is None:
            ready = d.t
            break
    loss, mode = math.nan, ""
    if autopilot == "px4":
        d.stream = lambda t: d.setpoint(t, (0.0, 0.0, -3.0))
        d.run(1.5)
        d.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        d.run(6.0)
        d.stream = None
        last = ap.sp_last
        d.run(5.0, lambda: ap.mode != "OFFBOARD")
        loss, mode = d.t - last, ap.mode
    hb = d.heartbeats[-10:]
    period = (hb[-1] - hb[0]) / (len(hb) - 1) if len(hb) > 1 else math.nan
    return TimingFigures(ready, loss, mode, period)
