"""The flight loop: connect, preflight, take every drone to its first sample, fly the plan on one
mission clock, hold at home, land, disarm.

Timing
------
One streamer thread sends every vehicle's ``SET_POSITION_TARGET_LOCAL_NED`` for tick j at the
absolute deadline ``w₀ + j·Ts/K`` (wall clock, K the speedup), never ``sleep(Ts)``, so the
stream does not drift; a late tick is sent at once and missed ones are skipped, not bunched.
The mission starts at tick j₀ for all drones at once: at tick j every drone d is sent
p_d(t_k), t_k = (j − j₀)·Ts (paper §3.1: all trajectories share the grid t_k = k·Ts), with
velocity and acceleration feed-forward and yaw, converted to each vehicle's local NED by its
:class:`~vehicles.frames.LocalFrame`. The NED rows are computed once per segment (and per
splice), so a tick costs one pack and one non-blocking ``sendto`` per vehicle.

Hooks for the monitor (replanning)
----------------------------------
* :meth:`Flight.add_tick_callback` — ``cb(tick: Tick)`` after every tick, on a hook thread (a
  slow callback never delays the stream; it sees the latest tick, ``Tick.dropped`` counts the
  ones it missed), with every vehicle's state and the setpoint just sent.
* :meth:`Flight.add_event_callback` — ``cb(event: FlightEvent)`` for mode/arming changes,
  ``offboard_lost`` (pilot takeover, failsafe), link loss, phases.
* :meth:`Flight.splice` — replace a vehicle's trajectory from a future mission time.
* :meth:`Flight.release` — give a vehicle up (the others fly on); :meth:`Flight.event` — record
  an event in the log and tell the operator; :meth:`Flight.mission_time`.

* :meth:`Flight.expectation` / :meth:`Flight.expected_mode` — what the executor expects of a
  vehicle now (:mod:`executor.flight.control`: offboard, hold, land, ...), the one source of truth
  the
  monitor and the flight's own mode watch both read; :attr:`Flight.aborting`.

Gates (:mod:`executor.flight.gates`): the transit ends when every drone's position *averaged over a
window* is at its first sample and its heading at the first sample's yaw; the final LAND waits
until every drone has settled in its home box; the preflight accepts a drone on the ground up to
its mission ``home_tolerance`` outside its home box (estimate drift).

Interrupts (SIGINT/SIGTERM, or :meth:`Flight.interrupt`), in every phase
-----------------------------------------------------------------------
1st: every vehicle the executor armed that is in the air holds (PX4 AUTO.LOITER, ArduPilot
BRAKE) for ``interrupt_hold``, then lands; one still on the ground is disarmed; then each is
confirmed disarmed on the ground from its own telemetry (HEARTBEAT armed flag, EXTENDED_SYS_STATE
landed state), with its height reported every ``progress_period`` (events ``landing_progress``,
``touchdown``, ``disarmed``). During the final landing it simply goes on landing. 2nd: land at
once, no hold. 3rd: stop waiting and return, naming the vehicles still airborne (event
``exit``): their own modes (LAND goes on) and failsafes act. A vehicle refusing LAND is retried
``land_attempts`` times, then reported by name. The executor's own hold or land is never "lost
offboard control" (:mod:`executor.flight.control`).
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import secrets
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from executor.flight.control import ControlTable, Expectation
from executor.flight.gates import ArrivalGate, SettleGate, home_gap
from executor.log.flightlog import FlightLogWriter
from planning.mission import Mission
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.autopilots import CommandError, CommandResult
from vehicles.drag import DragEstimator
from vehicles.driver import VehicleDriver
from vehicles.fence import FenceError
from vehicles.frames import wrap_pi
from vehicles.gcs import GcsEvent, GcsForwarder
from vehicles.link import LinkError, LinkEvent, LinkHub, realtime_thread
from vehicles.params import ParamError
from vehicles.signing import SigningConfig
from vehicles.state import LandedState, VehicleState

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# Clock
# --------------------------------------------------------------------------------------------


class Clock:
    """Executor time: monotonic seconds since creation, scaled by ``speedup`` K (vehicle time).

    At K = 5 one wall second is five clock seconds, as in the mocks at the same speedup, so
    every period and timeout written in vehicle seconds scales.
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError("speedup must be positive")
        self.speedup = float(speedup)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def wall(self, t: float) -> float:
        """The ``time.monotonic()`` at clock time ``t``."""
        return self._t0 + t / self.speedup

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt / self.speedup)


# --------------------------------------------------------------------------------------------
# Setpoint segments
# --------------------------------------------------------------------------------------------

ROW = 11  # setpoint row: p(3), v(3), a(3), ψ, ψ̇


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


def line_rows(p0: np.ndarray, p1: np.ndarray, yaw0: float, yaw1: float, vmax: float,
              amax: float, ts: float) -> np.ndarray:
    """A rest-to-rest straight line p0 → p1 with a trapezoidal speed profile (|v| ≤ vmax,
    |a| ≤ amax), sampled every ``ts``; yaw turns linearly (shortest way) over the same time,
    at the constant rate Δψ/T (sent as ψ̇).

    s(t) = ½ a t² (t < t₁), v (t − t₁/2) (cruise), d − ½ a (T − t)² (t > T − t₁);
    triangular when d < v²/a: t₁ = √(d/a), T = 2 t₁.
    """
    d_vec = np.asarray(p1, float) - np.asarray(p0, float)
    d = float(np.linalg.norm(d_vec))
    dyaw = float(wrap_pi(yaw1 - yaw0))
    u = d_vec / d if d > 1e-9 else np.zeros(3)
    if d * amax < vmax * vmax:
        t1 = math.sqrt(d / amax) if d > 0 else 0.0
        vpk = amax * t1
        total = 2 * t1
    else:
        t1 = vmax / amax
        vpk = vmax
        total = d / vmax + t1
    total = max(total, abs(dyaw) / 0.8, ts)  # ≤ 0.8 rad/s of yaw
    n = int(math.ceil(total / ts))
    t = np.arange(n + 1) * ts
    s = np.empty_like(t)
    v = np.empty_like(t)
    a = np.empty_like(t)
    if vpk <= 0:
        s[:], v[:], a[:] = 0.0, 0.0, 0.0
    else:
        t_move = 2 * t1 + (d - vpk * t1) / vpk if d * amax >= vmax * vmax else 2 * t1
        for i, ti in enumerate(t):
            if ti < t1:
                s[i], v[i], a[i] = 0.5 * amax * ti * ti, amax * ti, amax
            elif ti < t_move - t1:
                s[i], v[i], a[i] = 0.5 * amax * t1 * t1 + vpk * (ti - t1), vpk, 0.0
            elif ti < t_move:
                r = t_move - ti
                s[i], v[i], a[i] = d - 0.5 * amax * r * r, amax * r, -amax
            else:
                s[i], v[i], a[i] = d, 0.0, 0.0
    frac = np.clip(t / total, 0.0, 1.0) if total > 0 else np.ones_like(t)
    rows = np.zeros((len(t), ROW))
    rows[:, 0:3] = np.asarray(p0, float) + np.outer(s, u)
    rows[:, 3:6] = np.outer(v, u)
    rows[:, 6:9] = np.outer(a, u)
    rows[:, 9] = np.asarray(wrap_pi(yaw0 + dyaw * frac))
    rows[:, 10] = np.where(t < total, dyaw / total if total > 0 else 0.0, 0.0)
    rows[-1, 0:3] = p1
    rows[-1, 3:9] = 0.0
    rows[-1, 10] = 0.0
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


# --------------------------------------------------------------------------------------------
# Events and ticks
# --------------------------------------------------------------------------------------------

def _vehicle_problem(vid: str, exc: BaseException, consequence: str) -> str:
    """One preflight problem line: the vehicle, what went wrong, what it means."""
    text = str(exc) if str(exc).startswith(vid) else f"{vid}: {exc}"
    return f"{text} ({consequence})"


@dataclass(frozen=True)
class FlightEvent:
    """Something the operator (and the monitor) should know."""

    t: float  # executor clock
    kind: str
    text: str
    level: str = "info"
    vehicle: str | None = None
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Tick:
    """What the streamer just did: mission tick ``k`` (t = k·Ts; negative before the start)."""

    j: int  # streamer tick
    k: int | None  # mission tick, None before the mission clock started
    t: float  # mission time (nan before the start)
    clock: float  # executor clock at the deadline
    states: dict[str, VehicleState]
    setpoints: dict[str, np.ndarray]  # ENU rows sent this tick
    active: frozenset[str]  # vehicles under control
    dropped: int = 0
    mission_offset: float = math.nan  # executor clock at mission time 0 (nan before the start)


class FlightAborted(RuntimeError):
    """The flight cannot go on; the message says why in words."""


class Interrupted(RuntimeError):
    """The operator interrupted (level 1: hold then land; 2: land now; 3: exit)."""


@dataclass
class FlightOptions:
    """Knobs of a flight (times in vehicle seconds: they scale with the speedup)."""

    speedup: float = 1.0
    connect_timeout: float = 15.0
    min_battery: float = 0.3  # remaining fraction needed to start
    max_heartbeat_age: float = 2.0
    max_loss: float = 0.1
    # the transit gate averages position and heading over ``arrive_window`` (real PX4 wanders
    # 0.3–0.4 m at 0.25–0.33 m/s in hover: an instantaneous 0.3 m / 0.3 m/s gate waits for luck)
    arrive_tolerance: float = 0.4  # m: mean position within this of the first sample
    arrive_yaw_tolerance: float = math.radians(10.0)  # rad: mean heading within this of ψ(0)
    arrive_window: float = 1.0  # s
    arrive_max_speed: float = 0.4  # m/s: mean speed over the window
    arrive_timeout: float = 30.0  # beyond the transit's own duration
    # the gate also takes the means over this long window once the transit has lasted its
    # own duration plus this long (wind, turbulence: a windy hover averages out over seconds)
    arrive_long_window: float = 3.0  # s
    home_hold: float = 1.0  # least hold at the last sample before landing
    settle_window: float = 1.0  # s: the final landing waits for a settled mean position
    settle_max_speed: float = 0.4  # m/s (PX4 wanders at 0.25–0.33 m/s in hover)
    settle_timeout: float = 10.0  # s: then LAND anyway (with a warning naming the drone)
    interrupt_hold: float = 2.0  # hold before landing after Ctrl-C
    land_timeout: float = 60.0
    land_attempts: int = 3  # LAND commands before a vehicle is reported as refusing
    land_retry: float = 1.0  # s between LAND attempts
    land_confirm: float = 2.5  # s for the heartbeat to show the land mode after an ack
    disarm_wait: float = 4.0  # s on the ground before a disarm is commanded (auto-disarm)
    progress_period: float = 1.0  # s between landing progress events
    transit_speed: float = 0.6  # fraction of each vehicle's limits used off-plan
    preflight_only: bool = False
    install_signal_handlers: bool = True
    switch_interval: float = 0.005  # GIL switch interval while streaming (s)
    # SCHED_FIFO (if permitted) for the streamer (10), the receiver (9) and the log writer (1):
    # the threads that hold the GIL the streamer needs must not wait behind other processes
    realtime: bool = True
    record_timing: bool = False  # keep each tick's send times (Streamer.timing), for bench/
    # drag feed-forward (issue 15 §2): a + k·v with k per vehicle from the mission's
    # ``drag_feedforward`` (0 when unset), estimated online from the mission's motion
    drag_feedforward: bool = True
    drag_adapt: bool = True
    drag_gain: float = 0.25  # 1/s² per s of residual lag (vehicles.drag.DragEstimator)
    drag_max_rate: float = 0.25  # 1/s per s (slow: hover wander is not drag)
    drag_window: float = 2.0  # s
    # the geofence (issue 10 §4): uploaded before arming, read back; breach action
    fence: bool = True
    fence_action: str = "hold"
    # GCS-loss failsafe for the flight when the vehicle has none (docs/safety.md): land, rtl,
    # hold, or None to leave the vehicle's own setting alone
    gcs_loss_action: str | None = "land"
    param_timeout: float = 1.0  # s per parameter / fence step (x retries)
    # requests per parameter / fence step: on a link losing 20 % each way a request and its
    # answer both arrive with p = 0.64; 8 tries fail with p = 0.36⁸ ≈ 3e-4
    param_retries: int = 8


@dataclass
class FlightResult:
    """``ok``: flown to the end, nobody lost, not interrupted. ``bad_input``: the problems are
    bad input (a link that cannot be opened, a plan the gate refuses): exit 2. ``airborne``:
    vehicles not confirmed disarmed on the ground at the end (ours and released ones)."""

    ok: bool
    stage: str
    problems: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    interrupted: int = 0
    log_path: Path | None = None
    bad_input: bool = False
    airborne: list[str] = field(default_factory=list)
    mission_started: bool = False


# --------------------------------------------------------------------------------------------
# The streamer
# --------------------------------------------------------------------------------------------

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
        self.w0 = 0.0
        self.tick_listeners: list[Callable[[int, float, dict[str, np.ndarray]], None]] = []

    def start(self) -> None:
        clock = self.flight.clock
        if self.flight.log is not None:
            # the log writer works in the 60 % of each period after a tick's sends
            self.flight.log.pace(0.6 * self.ts / clock.speedup)
        self.w0 = time.monotonic() + 0.01
        self._c0 = clock.now() + 0.01 * clock.speedup
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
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

    def stream_age(self, vid: str) -> float:
        first = self.first_sent.get(vid)
        return 0.0 if first is None else self.flight.clock.now() - first

    def _run(self) -> None:
        flight = self.flight
        if flight.options.realtime:
            self.realtime = realtime_thread(10)
        period = self.ts / flight.clock.speedup
        drivers = flight.drivers
        logw = flight.log
        gate = flight.hub.gate
        drag = flight.drag
        j = 0
        while not self._stop.is_set():
            deadline = self.w0 + j * period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:
                missed = int(-delay // period)
                self.skipped += missed
                j += missed
                continue
            if self._stop.is_set():
                break
            started = time.monotonic()
            self.j = j
            c = self.clock_of(j)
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
                drv = drivers[vid]
                drv.send_bytes(drv.encode_setpoint(boot_ms, ned))
                if vid not in self.first_sent:
                    self.first_sent[vid] = c
                sent[vid] = enu
                if logw is not None:
                    # ENU: the reference (plan); NED: the row as sent (drag term, ψ̇)
                    logw.setpoint(vid, j, c, seg.phase, enu, ned)
            if gated:
                gate.release()
            done = time.monotonic()
            if done - deadline > 0.5 * period:
                self.late += 1
            if self.record_timing:
                self.timing.append((started - deadline, done - deadline))
            if logw is not None:
                logw.open_window()
            for listener in self.tick_listeners:
                listener(j, t_mission, sent)
            j += 1
        self.cpu = time.thread_time()


# --------------------------------------------------------------------------------------------
# The flight
# --------------------------------------------------------------------------------------------

class Flight:
    """Flies ``plan``: ``Flight(plan, urls).run()``; ``urls`` override the mission's URLs."""

    def __init__(self, plan: Plan, *, urls: dict[str, str] | None = None,
                 options: FlightOptions | None = None, log_path: str | Path | None = None,
                 notify: Callable[[FlightEvent], None] | None = None,
                 signing: Mapping[str, SigningConfig | None] | None = None,
                 gcs_urls: Sequence[str] = (), gcs_control: bool = False) -> None:
        """``signing``: each vehicle's link key (None: its mission ``signing_key`` if any, see
        :func:`signing_configs`); ``gcs_urls``: forward every vehicle's MAVLink stream to these
        ground control stations (:class:`vehicles.gcs.GcsForwarder`), read-only unless
        ``gcs_control`` (then a GCS's mode change or flight command is a pilot takeover)."""
        self.plan = plan
        self.mission: Mission = plan.mission
        #: this flight's id (16 hex characters): the bus session id, in the log's meta
        self.flight_id = secrets.token_hex(8)
        self.options = options or FlightOptions()
        self.clock = Clock(self.options.speedup)
        self.ts = self.mission.ts
        urls = urls or {}
        unknown = sorted(set(urls) - set(self.mission.vehicle_ids))
        if unknown:
            raise KeyError(unknown[0])
        missing = [vid for vid in self.mission.vehicle_ids if vid not in plan.trajectories]
        if missing:
            raise FlightAborted(f"plan has no trajectory for vehicle {missing[0]!r}")
        self.log: FlightLogWriter | None = (
            FlightLogWriter(log_path, realtime_priority=1 if self.options.realtime else None)
            if log_path else None)
        if self.log is not None:
            self.log.mission_time = self.clock.now
            # a write error (ENOSPC...) becomes one error event; the flight goes on
            self.log.on_error = lambda text: self._event("log_error", text, level="error")
        self._notify = notify
        self._event_callbacks: list[Callable[[FlightEvent], None]] = []
        self._event_queue: queue.SimpleQueue[FlightEvent | None] = queue.SimpleQueue()
        self._event_thread = threading.Thread(target=self._run_events, name="flight-events",
                                              daemon=True)
        self._event_thread.start()
        self._tick_callbacks: list[Callable[[Tick], None]] = []
        self.events: list[FlightEvent] = []
        self.drivers: dict[str, VehicleDriver] = {}
        if signing is None:
            signing = signing_configs(self.mission)
        self.signing: dict[str, SigningConfig | None] = {
            vid: signing.get(vid) for vid in self.mission.vehicle_ids}
        # one receiver thread for every link
        self.hub = LinkHub(self.clock, realtime_priority=9 if self.options.realtime else None)
        for v in self.mission.vehicles:
            self.drivers[v.id] = VehicleDriver(
                v.id, urls.get(v.id, v.url), v.autopilot, self.mission.world.origin,
                sysid=v.sysid, clock=self.clock, on_message=self._on_message,
                on_command=self._on_command, on_change=self._on_change, hub=self.hub,
                signing=self.signing[v.id], on_link_event=self._on_link_event)
        o = self.options
        self.drag: dict[str, DragEstimator] = {}
        if o.drag_feedforward:
            for v in self.mission.vehicles:
                self.drag[v.id] = DragEstimator(
                    getattr(v, "drag_feedforward", None), gain=o.drag_gain,
                    max_rate=o.drag_max_rate, window=o.drag_window, adapt=o.drag_adapt)
        self.gcs: GcsForwarder | None = None
        if gcs_urls:
            self.gcs = GcsForwarder(list(gcs_urls), control=gcs_control, hub=self.hub,
                                    clock=self.clock, on_event=self._on_gcs_event,
                                    dialect="ardupilotmega")
        self._gcs_open = False
        self.fence_reports: dict[str, Any] = {}
        self.gcs_failsafe: dict[str, dict[str, float]] = {}  # vid -> parameters to put back
        self.mission_segments: dict[str, Segment] = {}
        self.controlled: set[str] = set()  # we armed it / it is in our offboard mode
        self.control = ControlTable(self.mission.vehicle_ids)
        self.lost: dict[str, str] = {}
        # released vehicles the executor lands after all (left hovering in the autopilot's
        # hold mode by a failsafe, nobody flying them), and the ones a pilot took (never)
        self._recovered: set[str] = set()
        self._pilot: set[str] = set()
        self._failsafe_text: dict[str, float] = {}  # vehicle -> clock of its last failsafe
        self._failsafed: set[str] = set()  # released by an autopilot failsafe
        self._held: set[str] = set()  # the executor commanded their hold mode
        self._land_seen: set[str] = set()  # reported their land mode since it was commanded
        self.phase = "init"
        self.interrupt_level = 0
        self._interrupt_asked = 0  # the highest level asked for (see interrupt)
        self.streamer: Streamer | None = None
        self.mission_end_k = 0
        self.vehicle_limits: dict[str, Any] = {}  # autopilot limits read at preflight
        self._ground_z: dict[str, float] = {}
        self._arm_sent: set[str] = set()
        self._aborting = False
        self._brought_down = False
        self._airborne_at_end: list[str] = []
        self._splice_lock = threading.Lock()
        self._hook_cond = threading.Condition()
        self._hook_latest: tuple[int, float, dict[str, np.ndarray]] | None = None
        self._hook_dropped = 0
        self._hook_thread: threading.Thread | None = None
        self._closed = False

    # ---- public hooks --------------------------------------------------------------------
    def add_tick_callback(self, cb: Callable[[Tick], None]) -> None:
        """``cb(tick)`` after each streamer tick, on the hook thread (see :class:`Tick`)."""
        self._tick_callbacks.append(cb)

    def add_event_callback(self, cb: Callable[[FlightEvent], None]) -> None:
        self._event_callbacks.append(cb)

    def mission_time(self) -> float:
        """Mission time now (nan before the mission clock starts)."""
        s = self.streamer
        if s is None or s.mission_start is None:
            return math.nan
        return self.clock.now() - s.clock_of(s.mission_start)

    def expectation(self, vehicle_id: str) -> Expectation:
        """What the executor expects of ``vehicle_id`` now (:mod:`executor.flight.control`)."""
        return self.control.get(vehicle_id)

    def expected_mode(self, vehicle_id: str) -> str | None:
        """The flight mode the executor expects ``vehicle_id`` in now: its offboard mode
        during the flight, its hold or land mode once the executor commanded them, None when
        the executor does not command it (not yet, released, disarmed)."""
        return self.control.get(vehicle_id).mode

    @property
    def expect_offboard(self) -> set[str]:
        """The vehicles expected in their offboard mode (read-only view of :attr:`control`)."""
        return set(self.control.with_intent("offboard"))

    @property
    def aborting(self) -> bool:
        """True once the executor brings the vehicles down (interrupt, abort or the final
        landing): no replanning, no attrition, no splices."""
        return self._aborting

    def open_links(self) -> None:
        """Open every vehicle's port now; raises :class:`LinkError` (one line naming the
        vehicle and URL) for a port in use, an unresolvable host, a missing serial driver."""
        for vid, drv in self.drivers.items():
            if drv.link.mav is not None:
                continue
            _resolve(vid, drv.link.url, drv.link.address)
            try:
                drv.open()
            except LinkError as exc:
                raise LinkError(f"{vid}: {exc}") from None
        if self.gcs is not None and not self._gcs_open:
            try:
                self.gcs.open()
            except LinkError as exc:
                raise LinkError(f"--gcs: {exc}") from None
            self._gcs_open = True

    def splice(self, vehicle_id: str, trajectory: VehicleTrajectory, from_time: float) -> int:
        """Fly ``trajectory`` instead of the plan's from mission time ``from_time`` on.

        Samples t_k = k·Ts with t_k ≥ from_time come from ``trajectory`` (sampled at t_k; held
        at its end), earlier ones stay. ``from_time`` must not be before the next tick not yet
        sent, and the vehicle must be under offboard control (ValueError otherwise: a replan
        never resumes the stream to a vehicle the executor holds or lands). Returns the first
        mission tick k that uses the new trajectory.
        """
        s = self.streamer
        if s is None or s.mission_start is None:
            raise ValueError("the mission clock has not started")
        if vehicle_id not in self.mission_segments:
            raise KeyError(vehicle_id)
        drv = self.drivers[vehicle_id]
        frame = drv.frame
        assert frame is not None
        with self._splice_lock:
            exp = self.control.get(vehicle_id)
            if self._aborting or not exp.offboard:
                raise ValueError(f"{vehicle_id} is not under offboard control "
                                 f"({exp.intent}{': ' + exp.reason if exp.reason else ''})")
            k_s = int(math.ceil(from_time / self.ts - 1e-9))
            next_k = s.next_tick() + 1 - s.mission_start
            if k_s < next_k:
                raise ValueError(f"splice at t={from_time:.3f} s is in the past "
                                 f"(next tick t={next_k * self.ts:.3f} s)")
            old = self.mission_segments[vehicle_id]
            k_end = max(int(math.ceil(trajectory.t[-1] / self.ts - 1e-9)), k_s)
            times = np.arange(k_s, k_end + 1) * self.ts
            new_rows = sample_rows(trajectory, times)
            keep = old.enu[:k_s] if k_s <= len(old.enu) else np.vstack(
                [old.enu, np.repeat(old.enu[-1:], k_s - len(old.enu), axis=0)])
            enu = np.vstack([keep, new_rows])
            seg = Segment(old.start, enu, _to_ned(frame, enu), "mission")
            self.mission_segments[vehicle_id] = seg
            self.mission_end_k = max(self.mission_end_k, len(enu) - 1)
            if vehicle_id in self.controlled and vehicle_id not in self.lost:
                s.set_segment(vehicle_id, seg)
        est = self.drag.get(vehicle_id)
        if est is not None:
            est.reset()  # what pushed it off its plan (a gust) is not drag: a fresh window
        self._event("splice", f"{vehicle_id}: trajectory replaced from t={k_s * self.ts:.2f} s",
                    vehicle=vehicle_id, from_k=k_s)
        return k_s

    def interrupt(self, level: int | None = None) -> None:
        """As SIGINT: the 1st holds then lands everything, the 2nd lands at once, the 3rd
        stops waiting for the landing (see the module docstring). Safe in a signal handler."""
        # a second signal can run this handler again before the first returns: the level
        # asked for is taken at once (one event per level), the level acted on only rises
        new = min(3, level if level is not None else self._interrupt_asked + 1)
        if new <= self._interrupt_asked:
            return
        self._interrupt_asked = new
        what = {1: "holding, then landing" if not self._aborting else "landing",
                2: "landing now", 3: "exiting: the vehicles' own modes and failsafes take over"}
        if self.log is not None:
            self.log.operator("interrupt", level=new)
        self._event("interrupt", f"operator interrupt {new}: {what[new]}", level="warning",
                    interrupt=new)
        # after the event: the main thread reacts to the level
        self.interrupt_level = max(self.interrupt_level, new)

    def event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
              **fields: Any) -> FlightEvent:
        """Record an event (flight log, operator, event callbacks), e.g. from the monitor."""
        return self._event(kind, text, level=level, vehicle=vehicle, **fields)

    def release(self, vehicle_id: str, why: str, kind: str = "vehicle_lost") -> None:
        """Stop streaming to ``vehicle_id`` and leave it alone (it is not landed at the end);
        the others continue. The flight does this itself on a takeover or failsafe. Refused
        while the executor holds or lands that vehicle (it goes on bringing it down)."""
        exp = self.control.get(vehicle_id)
        if self._aborting and exp.intent in ("hold", "land", "disarm"):
            self._event("release_refused", f"{vehicle_id}: not released ({why}): the executor "
                                           f"is bringing it down ({exp.intent})",
                        level="warning", vehicle=vehicle_id, reason=why)
            return
        self._release(vehicle_id, why, kind)

    # ---- events ------------------------------------------------------------------------------
    def _event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
               **fields: Any) -> FlightEvent:
        ev = FlightEvent(self.clock.now(), kind, text, level, vehicle, fields)
        self.events.append(ev)
        # the operator sees events through ``notify``; the log record mirrors it, marked so
        # that the CLI's handler does not print it a second time (executor.cli.main)
        py_level = logging.WARNING if level == "warning" else (
            logging.ERROR if level in ("error", "critical") else logging.INFO)
        if self._notify is not None:
            py_level = min(py_level, logging.INFO)
        log.log(py_level, "%s", text, extra={"stlfleet_event": self._notify is not None})
        if self.log is not None:
            self.log.event(kind, text, level=level, vehicle=vehicle, t_mission=ev.t, **fields)
        self._event_queue.put(ev)  # the operator and the callbacks hear it on their thread
        return ev

    def _run_events(self) -> None:
        """Event dispatch thread: a slow callback delays neither the receiver nor a tick."""
        while True:
            ev = self._event_queue.get()
            if ev is None:
                return
            if self._notify is not None:
                try:
                    self._notify(ev)
                except Exception:  # noqa: BLE001
                    log.exception("notify failed")
            for cb in self._event_callbacks:
                try:
                    cb(ev)
                except Exception:  # noqa: BLE001
                    log.exception("event callback failed")

    def _on_message(self, vid: str, msg: Any, t: float) -> None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            state = self.drivers[vid].tracker.snapshot()
            if self.log is not None:
                self.log.state(vid, state, t)
            est = self.drag.get(vid)
            if est is not None and state.position is not None:
                self._drag_sample(vid, est, state.position, t)
        if self.log is not None:
            self.log.telemetry(vid, msg, t)
        if kind == "STATUSTEXT":
            self._on_statustext(vid, msg)

    def _drag_sample(self, vid: str, est: DragEstimator, p: np.ndarray, t: float) -> None:
        """Feed the drag estimator one position sample (receiver thread, ~10 µs): the
        mission reference p*, v* streamed for the sample's time t (streamer tick
        (t − c₀)/Ts, interpolated) against the flown p; only while the mission is flown
        under offboard control."""
        s = self.streamer
        if s is None or s.mission_start is None:
            return
        seg = s.segments.get(vid)
        if seg is None or seg.phase != "mission" or not self.control.get(vid).offboard:
            return
        x = (t - s.clock_of(seg.start)) / self.ts
        n = len(seg.enu)
        if not (0.0 <= x <= n - 1):
            return
        i = min(int(x), n - 2) if n > 1 else 0
        f = x - i
        row = seg.enu[i] if n == 1 else (1.0 - f) * seg.enu[i] + f * seg.enu[i + 1]
        est.update(t, row[0:3], row[3:6], p)

    def drag_estimates(self) -> dict[str, Any]:
        """Each vehicle's drag feed-forward now (:class:`vehicles.drag.DragEstimate`: k 1/s,
        residual lag s, samples)."""
        return {vid: est.estimate() for vid, est in self.drag.items()}

    def _on_link_event(self, vid: str, ev: LinkEvent) -> None:
        """A link's spoofing / signing / pinning report (once per source, receiver thread):
        attacks are warning events, the rest info."""
        level = "warning" if ev.is_attack else "info"
        self._event(f"link_{ev.kind}", f"{vid}: {ev.message}", level=level, vehicle=vid,
                    source=ev.source, link_event=ev.kind, sysid=ev.sysid)

    def _on_gcs_event(self, ev: GcsEvent) -> None:
        """A ground control station's action (receiver thread). A command routed to a vehicle
        that takes it away from the executor (mode change, land, RTL, arm...) is a pilot
        takeover, as a mode change the executor did not command is from the RC."""
        level = "warning" if ev.kind in ("refused", "ambiguous") or ev.takeover else "info"
        self._event(f"gcs_{ev.kind}", ev.text, level=level, vehicle=ev.vehicle_id,
                    gcs=ev.gcs, message=ev.message, command=ev.command)
        vid = ev.vehicle_id
        if ev.takeover and vid in self.drivers and vid not in self.lost:
            self._pilot.add(vid)
            if self.control.get(vid).commanded:
                self._release(vid, f"pilot takeover from the GCS ({ev.message}"
                                   f"{'' if ev.command is None else f' {ev.command}'})",
                              kind="offboard_lost")

    def _on_statustext(self, vid: str, msg: Any) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        text = text.rstrip("\x00")
        if msg.severity <= 4:
            self._event("statustext", f"{vid}: {text}", level="warning", vehicle=vid)
        low = text.lower()
        if "failsafe" in low or "fence" in low:  # PX4 "Failsafe activated", ArduPilot
            self._failsafe_text[vid] = self.clock.now()  # "Polygon fence breached"
        if self.control.get(vid).offboard:
            drv = self.drivers[vid]
            hint = drv.autopilot.mode_hint(text)
            if hint is not None and hint != drv.autopilot.offboard_mode:
                self._release(vid, f"left offboard control ({text!r})", kind="offboard_lost")

    def _on_command(self, vid: str, result: CommandResult) -> None:
        if self.log is not None:
            self.log.command(vid, result, self.clock.now())

    def _on_change(self, vid: str, old: VehicleState, new: VehicleState) -> None:
        if old.mode != new.mode or old.armed != new.armed:
            self._event("mode", f"{vid}: {new.mode}{' armed' if new.armed else ' disarmed'}",
                        vehicle=vid, mode=new.mode, armed=new.armed, previous=old.mode)
            if self.log is not None:  # the state topic shows every change, not only at 30 Hz
                self.log.state(vid, new, self.clock.now())
        if old.landed != new.landed:
            self._event("landed_state", f"{vid}: {new.landed.name}", vehicle=vid,
                        landed=new.landed.name)
        exp = self.control.get(vid)
        ap = self.drivers[vid].autopilot
        if exp.offboard:
            if old.offboard and not new.offboard:
                self._release(vid, f"left offboard control: now {new.mode}"
                                   f"{'' if new.armed else ' (disarmed)'}", kind="offboard_lost")
        elif exp.intent in ("hold", "land") and old.mode != new.mode and new.armed \
                and new.mode != "UNKNOWN":
            allowed = {ap.hold_mode, ap.land_mode, ap.rtl_mode} if exp.intent == "hold" \
                else {ap.land_mode, ap.rtl_mode}
            if exp.intent == "land" and vid in self._held and not self._landing_seen(vid):
                # its own hold, commanded just before the LAND (a 2nd Ctrl-C), may show
                # first: the executor's command, not a takeover
                allowed.add(ap.hold_mode)
            if new.mode == ap.land_mode:
                self._land_seen.add(vid)
            if new.mode not in allowed:
                # somebody else (a pilot, a ground station) took the vehicle over
                self._release(vid, f"taken over while the executor commanded {exp.mode}: "
                                   f"now {new.mode}", kind="offboard_lost")

    def _release(self, vid: str, why: str, kind: str) -> None:
        """Stop controlling ``vid`` (pilot takeover, failsafe); the others continue."""
        self.control.set(vid, "none", None, self.clock.now(), why)
        self.controlled.discard(vid)
        t_fs = self._failsafe_text.get(vid)
        if kind == "offboard_lost" and t_fs is not None and self.clock.now() - t_fs < 3.0:
            self._failsafed.add(vid)  # its autopilot, not a pilot, took it
        if vid in self.lost:
            if vid in self._recovered:  # taken over again while the executor landed it
                self._recovered.discard(vid)
                self._pilot.add(vid)
                self._event(kind, f"{vid}: {why}", level="error", vehicle=vid, reason=why)
            return
        self.lost[vid] = why
        if self.streamer is not None:
            self.streamer.set_segment(vid, None)
        self._event(kind, f"{vid}: {why}", level="error", vehicle=vid, reason=why)

    def _expect(self, vid: str, intent: str, reason: str = "") -> None:
        ap = self.drivers[vid].autopilot
        mode = {"offboard": ap.offboard_mode, "hold": ap.hold_mode,
                "land": ap.land_mode}.get(intent)
        self.control.set(vid, intent, mode, self.clock.now(), reason)

    # ---- helpers -------------------------------------------------------------------------------
    def _check_interrupt(self, at_least: int = 1) -> None:
        if self.interrupt_level >= at_least:
            raise Interrupted(str(self.interrupt_level))

    def _wait(self, cond: Callable[[], bool], timeout: float, what: str,
              interruptible: int = 1) -> None:
        """Poll ``cond`` until true; FlightAborted after ``timeout`` clock seconds."""
        deadline = self.clock.now() + timeout
        while not cond():
            self._check_interrupt(interruptible)
            if self.clock.now() > deadline:
                raise FlightAborted(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(0.01)

    def _parallel(self, fn: Callable[[str], Any], vids: Iterable[str],
                  abandon_on_interrupt: bool = False) -> dict[str, Any]:
        """Run ``fn(vid)`` for every vehicle at once (daemon threads); results or exceptions
        per vehicle. An :class:`Interrupted` raised by any is raised again here. With
        ``abandon_on_interrupt`` (waits that change nothing on the vehicle: connecting) an
        interrupt stops waiting for them at once."""
        vids = list(vids)
        out: dict[str, Any] = {}
        done = threading.Event()
        lock = threading.Lock()

        def worker(vid: str) -> None:
            try:
                value: Any = fn(vid)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                value = exc
            with lock:
                out[vid] = value
                if len(out) == len(vids):
                    done.set()

        if not vids:
            return out
        for vid in vids:
            threading.Thread(target=worker, args=(vid,), name=f"vehicle-cmd-{vid}",
                             daemon=True).start()
        while not done.wait(0.005):
            if abandon_on_interrupt:
                self._check_interrupt()
        for r in out.values():
            if isinstance(r, Interrupted):
                raise Interrupted(str(r))
        return dict(out)

    def _segment(self, vid: str, start: int, enu: np.ndarray, phase: str) -> Segment:
        frame = self.drivers[vid].frame
        assert frame is not None
        return Segment(start, enu, _to_ned(frame, enu), phase)

    def _hold_rows(self, state: VehicleState) -> np.ndarray:
        row = np.zeros((1, ROW))
        row[0, 0:3] = state.position
        row[0, 9] = state.attitude.yaw
        return row

    def height(self, vid: str, state: VehicleState | None = None) -> float:
        """Height (m) of ``vid`` above the ground it stood on at preflight (or its local
        origin); nan without a position. For the live views (landing progress)."""
        return self._height(vid, state)

    def _wait_state(self, vid: str, cond: Callable[[VehicleState], bool],
                    timeout: float) -> bool:
        """Wait up to ``timeout`` clock seconds for ``cond(state)`` of ``vid``."""
        deadline = self.clock.now() + timeout
        while True:
            if cond(self.drivers[vid].state()):
                return True
            if self.clock.now() >= deadline:
                return False
            time.sleep(0.01)

    def _height(self, vid: str, s: VehicleState | None = None) -> float:
        """Height (m) above the ground the vehicle stood on (or its local origin)."""
        s = s or self.drivers[vid].state()
        if s.position is None:
            return math.nan
        ground = self._ground_z.get(vid)
        if ground is None:
            frame = self.drivers[vid].frame
            ground = float(frame.offset[2]) if frame is not None else 0.0
        return float(s.position[2] - ground)

    def _down(self, vid: str, s: VehicleState) -> bool:
        """On the ground by its landed state (or, without one, by its height)."""
        if s.landed == LandedState.ON_GROUND:
            return True
        if s.landed == LandedState.UNDEFINED:
            h = self._height(vid, s)
            return math.isfinite(h) and h < 0.3
        return False

    # ---- phases ----------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open every link; heartbeat, telemetry rates and local origin from each vehicle."""
        self.phase = "connect"
        self.open_links()
        self._event("connect", "connecting to " + ", ".join(
            f"{vid} ({d.link.url})" for vid, d in self.drivers.items()))
        timeout = self.options.connect_timeout

        def one(vid: str) -> None:
            drv = self.drivers[vid]
            try:
                drv.connect(timeout, self.ts)
                if self.gcs is not None:
                    self.gcs.attach(vid, drv.link)  # the GCS sees it from now on
                if not drv.wait_origin(timeout):
                    raise LinkError(f"{vid}: no GPS_GLOBAL_ORIGIN or HOME_POSITION within "
                                    f"{timeout:.0f} s (no position estimate?)")
            except Exception:
                if self._closed:  # abandoned after an interrupt: the link is gone
                    return
                raise

        results = self._parallel(one, self.drivers, abandon_on_interrupt=True)
        problems = [str(r) for r in results.values() if isinstance(r, Exception)]
        if problems:
            raise FlightAborted("; ".join(problems))
        # wait for a valid position of everybody (telemetry is streaming now)
        try:
            self._wait(lambda: all(d.state().position_valid(self.clock.now())
                                   for d in self.drivers.values()),
                       timeout, "a valid position from every vehicle")
        except FlightAborted:
            pass  # preflight names the vehicles
        # wait for the heartbeat that says landed / in air
        deadline = self.clock.now() + 0.3
        while self.clock.now() < deadline:
            self._check_interrupt()
            time.sleep(0.01)

    # preflight checks: (vehicle, driver, state, now) -> problems; the list is open
    def preflight_checks(self) -> list[Callable[[Any, VehicleDriver, VehicleState, float],
                                                list[str]]]:
        return [self._check_link, self._check_signing, self._check_estimator,
                self._check_position, self._check_battery, self._check_armed]

    def _check_link(self, v: Any, drv: VehicleDriver, s: VehicleState, now: float) -> list[str]:
        """Heard from recently (any message, within the loss timeout the vehicle's own
        heartbeat rate sets: PX4 grants no faster than 1 Hz) and not losing too much."""
        link = s.link
        o = self.options
        out = []
        if link.vehicle_lost or link.message_age > link.loss_timeout:
            out.append(f"{v.id}: nothing received for {link.message_age:.1f} s (loss timeout "
                       f"{link.loss_timeout:.1f} s)")
        if link.loss > o.max_loss:
            out.append(f"{v.id}: link loses {100 * link.loss:.0f} % of packets "
                       f"(limit {100 * o.max_loss:.0f} %)")
        return out

    def _check_signing(self, v: Any, drv: VehicleDriver, s: VehicleState,
                       now: float) -> list[str]:
        """A vehicle meant to be signed must answer signed, with its key (issue 11)."""
        problem = drv.signing_problem()
        if problem:
            return [problem]
        if drv.link.signing is not None and not drv.signed:
            return [f"{v.id}: meant to be signed ({drv.link.signing.describe()}) but no "
                    "message from it verified"]
        return []

    def _check_estimator(self, v: Any, drv: VehicleDriver, s: VehicleState,
                         now: float) -> list[str]:
        """Refuse a bad estimate, naming the flags (PX4 ESTIMATOR_STATUS, ArduPilot
        EKF_STATUS_REPORT), and a vehicle whose autopilot says it cannot arm (SYS_STATUS
        pre-arm check): :meth:`vehicles.autopilots.base.Autopilot.preflight_problems`."""
        return drv.autopilot.preflight_problems(v.id, s)

    def _check_position(self, v: Any, drv: VehicleDriver, s: VehicleState,
                        now: float) -> list[str]:
        if not s.position_valid(now, stale_after=1.0):
            why = "no local origin" if s.origin is None else (
                "estimator reports no absolute position" if s.estimator_ok is False
                else "no recent LOCAL_POSITION_NED")
            return [f"{v.id}: position estimate not valid ({why})"]
        gap = home_gap(v.home.lo, v.home.hi, s.position, footprint=s.on_ground)
        tol = float(getattr(v, "home_tolerance", 0.5))
        where = "horizontal footprint" if s.on_ground else "position"
        text = (f"{v.id}: {gap:.2f} m outside its home box ({where} "
                f"[{s.position[0]:.2f}, {s.position[1]:.2f}, {s.position[2]:.2f}], "
                f"box {list(v.home.min)}..{list(v.home.max)}")
        if gap > tol:
            return [text + f"; home_tolerance {tol:g} m)"]
        if gap > 0:
            self._event("preflight", text + f", within home_tolerance {tol:g} m)",
                        vehicle=v.id, home_gap=gap)
        return []

    def _check_battery(self, v: Any, drv: VehicleDriver, s: VehicleState,
                       now: float) -> list[str]:
        if s.battery_remaining is None:
            return [f"{v.id}: battery level unknown"]
        if s.battery_remaining < self.options.min_battery:
            return [f"{v.id}: battery {100 * s.battery_remaining:.0f} % below "
                    f"{100 * self.options.min_battery:.0f} %"]
        return []

    def _check_armed(self, v: Any, drv: VehicleDriver, s: VehicleState,
                     now: float) -> list[str]:
        return [f"{v.id}: already armed on the ground"] if s.armed and s.on_ground else []

    def read_autopilot_limits(self) -> tuple[dict[str, Any], list[str]]:
        """Each vehicle's own limits (:class:`executor.flight.plan_gate.AutopilotLimits`), read with
        ``PARAM_REQUEST_READ`` (:meth:`vehicles.driver.VehicleDriver.read_limits`), and the
        vehicles whose limits could not be read (one line each: refused)."""
        from executor.flight.plan_gate import autopilot_limits

        timeout = self.options.param_timeout
        retries = self.options.param_retries

        def one(vid: str) -> Any:
            return autopilot_limits(self.drivers[vid].read_limits(timeout=timeout,
                                                                  retries=retries))

        out: dict[str, Any] = {}
        problems: list[str] = []
        for vid, r in self._parallel(one, self.drivers).items():
            if isinstance(r, Exception):
                problems.append(_vehicle_problem(vid, r, "cannot read its limits"))
            else:
                out[vid] = r
                self._event("limits", f"{vid}: autopilot limits {r.describe()}", vehicle=vid,
                            limits=r.as_dict())
        return out, problems

    def upload_fences(self) -> list[str]:
        """K3: the workspace as each vehicle's geofence, uploaded, read back and compared,
        the breach action and ceiling set (issue 10 §4); the problems (one line each)."""
        ws = self.mission.world.workspace
        origin = self.mission.world.origin
        o = self.options
        if not o.fence:
            self._event("fence", "--no-fence: no geofence uploaded: nothing on the vehicles "
                        "stops them at the workspace if the ground station fails or sends a "
                        "wrong setpoint", level="warning")
            return []

        def one(vid: str) -> Any:
            drv = self.drivers[vid]
            fence = drv.workspace_fence(origin, ws.lo, ws.hi)
            for attempt in (1, 2, 3):  # a transfer or parameter set that failed is done again
                try:
                    return drv.upload_fence(fence, action=o.fence_action,
                                            timeout=max(1.5, o.param_timeout),
                                            retries=o.param_retries)
                except (FenceError, ParamError) as exc:
                    if attempt == 3:
                        raise
                    log.info("%s: fence upload failed (%s): again", vid, exc)
                    self.clock.sleep(1.0)  # the last transfer's late answers die out
            raise AssertionError("unreachable")

        problems = []
        for vid, r in self._parallel(one, self.drivers).items():
            if isinstance(r, Exception):
                problems.append(_vehicle_problem(vid, r,
                                                 "geofence not set; --no-fence flies without"))
            else:
                self.fence_reports[vid] = r
                self._event("fence", f"{vid}: {r.describe()}", vehicle=vid,
                            vertices=r.vertices, max_altitude=r.max_altitude,
                            parameters=r.parameters, action=r.action)
        return problems

    def set_gcs_failsafes(self) -> list[str]:
        """The GCS-loss failsafe for the flight (docs/safety.md), with the vehicles' own API
        (:meth:`vehicles.driver.VehicleDriver.read_link_failsafe` / ``set_link_failsafe``):
        a vehicle that has one configured (PX4 ``NAV_DLL_ACT``, ArduPilot ``FS_GCS_ENABLE``
        non-zero) keeps it, and the flight says which; one that has none (their defaults) gets
        ``options.gcs_loss_action`` until it is disarmed again (the previous values are put
        back by :meth:`restore_gcs_failsafes`). Problems (one line each) refuse the flight."""
        action = self.options.gcs_loss_action
        if action is None:
            self._event("gcs_failsafe", "GCS-loss failsafe left as configured on the "
                        "vehicles (--gcs-loss-action none)", level="warning")
            return []
        timeout = self.options.param_timeout
        retries = self.options.param_retries

        def one(vid: str) -> str:
            drv = self.drivers[vid]
            current = drv.read_link_failsafe(timeout=timeout, retries=retries)
            if current.gcs_loss_enabled:
                return (f"{vid}: GCS-loss failsafe as configured on the vehicle: "
                        f"{current.describe()}")
            change = drv.set_link_failsafe(action, timeout=timeout, retries=retries)
            self.gcs_failsafe[vid] = dict(change.previous)
            return (f"{vid}: no GCS-loss failsafe was configured: set for this flight, "
                    f"restored once disarmed — {change.now.describe()}")

        problems = []
        for vid, r in self._parallel(one, self.drivers).items():
            if isinstance(r, Exception):
                problems.append(_vehicle_problem(vid, r, "GCS-loss failsafe not set; "
                                                 "--gcs-loss-action none flies without"))
            else:
                self._event("gcs_failsafe", r, vehicle=vid)
        return problems

    def restore_gcs_failsafes(self) -> None:
        """Put back the failsafe parameters changed for the flight (vehicles that are
        disarmed; an armed one keeps the flight's failsafe)."""
        for vid, previous in list(self.gcs_failsafe.items()):
            drv = self.drivers[vid]
            if drv.state().armed or drv.link.mav is None:
                continue
            try:
                drv.restore_parameters(previous, timeout=self.options.param_timeout,
                                       retries=self.options.param_retries)
            except (ParamError, LinkError) as exc:
                self._event("gcs_failsafe", f"{vid}: could not restore "
                            f"{_params_text(previous)}: {exc}", level="warning", vehicle=vid)
                continue
            del self.gcs_failsafe[vid]
            self._event("gcs_failsafe", f"{vid}: restored {_params_text(previous)}",
                        vehicle=vid)

    def preflight(self) -> list[str]:
        """Everything that stops a takeoff, in words (empty: go)."""
        self.phase = "preflight"
        problems: list[str] = []
        now = self.clock.now()
        for v in self.mission.vehicles:
            drv = self.drivers[v.id]
            s = drv.state()
            if s.link is None or not s.link.connected:
                problems.append(f"{v.id}: no heartbeat")
                continue
            if s.position is not None and s.on_ground:
                self._ground_z[v.id] = float(s.position[2])
            for check in self.preflight_checks():
                problems += check(v, drv, s, now)
        if self.log is not None and not problems:
            problems += self.log.preflight_problems(self.plan)
        if not problems:
            self._check_interrupt()
            self.vehicle_limits, problems = self.read_autopilot_limits()
        if not problems and self.vehicle_limits:
            from executor.flight.plan_gate import check_vehicle_limits

            refused = [str(p) for p in check_vehicle_limits(self.plan, self.vehicle_limits)]
            for p in refused:
                self._event("plan_gate", p, level="error")
            if refused:
                self._gate_refused = True
                return refused
        if not problems:
            self._check_interrupt()
            problems = self.upload_fences()
        if not problems:
            self._check_interrupt()
            problems = self.set_gcs_failsafes()
        for p in problems:
            self._event("preflight", p, level="error")
        if problems:
            return problems
        self._event("preflight", "preflight passed: " + ", ".join(
            f"{vid} {d.state().mode}" for vid, d in self.drivers.items()))
        return []

    def start_streamer(self) -> None:
        self.streamer = Streamer(self, self.ts)
        self.streamer.tick_listeners.append(self._on_stream_tick)
        self._hook_thread = threading.Thread(target=self._run_hooks, name="flight-hooks",
                                             daemon=True)
        self._hook_thread.start()
        self.streamer.start()

    def take_control(self) -> None:
        """Offboard entry and arming for every vehicle; nothing takes off unless all armed."""
        self.phase = "arming"
        assert self.streamer is not None
        start = self.streamer.next_tick() + 1
        for vid, drv in self.drivers.items():
            s = drv.state()
            if drv.autopilot.takeoff_by_setpoints or not s.on_ground:
                self.streamer.set_segment(vid, self._segment(vid, start, self._hold_rows(s),
                                                             "hold"))

        def enter(vid: str) -> CommandResult | None:
            drv = self.drivers[vid]
            self._hold_first(vid)
            self._expect(vid, "offboard", "offboard entry")
            try:
                return drv.enter_offboard(lambda: self.streamer.stream_age(vid))
            except CommandError as exc:
                if exc.result.result is not None:
                    raise  # refused, with the autopilot's reason
                # no ack at all (a lossy link): the heartbeat says whether it switched; if
                # not, one more try
                if self._wait_state(vid, lambda s: s.offboard, 1.0):
                    return None
                return drv.enter_offboard(lambda: self.streamer.stream_age(vid))

        problems = [f"{r}" for r in self._parallel(enter, self.drivers).values()
                    if isinstance(r, Exception)]
        if problems:
            raise FlightAborted("; ".join(problems))
        self._check_interrupt()

        def arm(vid: str) -> CommandResult | None:
            drv = self.drivers[vid]
            if drv.state().armed:
                return None
            self._arm_sent.add(vid)
            try:
                res: CommandResult | None = drv.arm()
            except CommandError as exc:
                if exc.result.result is not None:
                    raise  # refused, with the autopilot's reason
                # no ack at all (a lossy link): its heartbeat says whether it armed; if not,
                # one more try
                res = None if self._wait_state(vid, lambda s: s.armed, 1.0) else drv.arm()
            self.controlled.add(vid)
            return res

        results = self._parallel(arm, self.drivers)
        refused = {vid: r for vid, r in results.items() if isinstance(r, Exception)}
        for vid, r in results.items():
            if not isinstance(r, Exception):
                self.controlled.add(vid)
        if refused:
            for vid, exc in refused.items():
                self._event("arm_refused", str(exc), level="error", vehicle=vid)
            raise FlightAborted("nothing took off: " + "; ".join(str(e)
                                                               for e in refused.values()))
        self._event("armed", "all vehicles armed")

    def _hold_first(self, vid: str) -> None:
        """A PX4 that auto-disarmed after an offboard flight reports OFFBOARD again while it
        stands disarmed (its user-intended mode): switch it to its hold mode first, so that
        OFFBOARD is entered — and confirmed by its heartbeat — as a commanded transition with
        our setpoint stream running, never found already set from the last flight."""
        drv = self.drivers[vid]
        ap = drv.autopilot
        s = drv.state()
        if ap.stream_before_offboard <= 0 or not s.offboard or s.armed:
            return
        self._event("hold_first", f"{vid}: reports {s.mode} while disarmed (left from its last "
                    f"flight): {ap.hold_mode} first", vehicle=vid)
        try:
            drv.hold()
        except CommandError as exc:
            if exc.result.result is not None:
                raise
        interval = s.link.heartbeat_interval if s.link is not None else None
        wait = 2.5 * (interval or 1.0) + 0.5
        if not self._wait_state(vid, lambda st: not st.offboard, wait):
            raise FlightAborted(f"{vid}: still {drv.state().mode} {wait:.1f} s after "
                                f"commanding {ap.hold_mode}")

    def takeoff_and_transit(self) -> None:
        """Take every drone (taking off if landed) to its plan's first sample; wait until each
        one's mean position and heading over ``arrive_window`` are there."""
        self.phase = "takeoff"
        assert self.streamer is not None
        targets = {vid: sample_rows(self.plan.trajectories[vid], np.array([0.0]))[0]
                   for vid in self.drivers}
        # ArduPilot: NAV_TAKEOFF first (a landed Copter ignores position targets)
        climbers = [vid for vid, d in self.drivers.items()
                    if not d.autopilot.takeoff_by_setpoints and d.state().on_ground]

        def takeoff(vid: str) -> None:
            drv = self.drivers[vid]
            s = drv.state()
            ground = s.position[2]
            alt = max(0.5, float(targets[vid][2] - ground))
            drv.takeoff(alt)
            self._wait(lambda: drv.state().position[2] >= ground + 0.9 * alt
                       or vid in self.lost, 30.0 + 3 * alt, f"{vid} to climb to {alt:.1f} m")

        if climbers:
            self._event("takeoff", "takeoff: " + ", ".join(climbers))
            for r in self._parallel(takeoff, climbers).values():
                if isinstance(r, Exception):
                    raise FlightAborted(str(r))
        self._check_interrupt()
        self.phase = "transit"
        start = self.streamer.next_tick() + 2
        longest = 0.0
        for vid, drv in self.drivers.items():
            if vid in self.lost:
                continue
            s = drv.state()
            rows = self._transit_rows(vid, s, targets[vid])
            longest = max(longest, len(rows) * self.ts)
            self.streamer.set_segment(vid, self._segment(vid, start, rows, "transit"))
        self._event("transit", f"going to the first samples ({longest:.1f} s)")
        o = self.options
        gate = ArrivalGate({vid: (targets[vid][0:3], float(targets[vid][9]))
                            for vid in self.drivers},
                           window=o.arrive_window, tolerance=o.arrive_tolerance,
                           yaw_tolerance=o.arrive_yaw_tolerance, max_speed=o.arrive_max_speed,
                           long_window=o.arrive_long_window)
        started = self.clock.now()
        deadline = started + longest + o.arrive_timeout
        while True:
            if self.clock.now() > started + longest + o.arrive_long_window:
                gate.lengthen()  # a windy hover: its mean over a few seconds
            self._check_interrupt()
            active = [v for v in self.drivers if v not in self.lost]
            if not active:
                raise FlightAborted("no vehicle left under control")
            for vid in active:
                s = self.drivers[vid].state()
                gate.add(vid, s.position_time, s.position, s.attitude.yaw)
            if gate.all_arrived(active):
                break
            if self.clock.now() > deadline:
                late = [gate.describe(v) for v in active if not gate.arrived(v)]
                raise FlightAborted(f"transit: not at the first sample after "
                                    f"{longest + o.arrive_timeout:.0f} s: " + "; ".join(late))
            time.sleep(0.01)
        self._event("arrived", "at the first samples: " + ", ".join(
            f"{v} {gate.miss(v)[0]:.2f} m {math.degrees(gate.miss(v)[1]):.0f}°"
            for v in self.drivers if v not in self.lost))
        if not self.controlled:
            raise FlightAborted("no vehicle left under control")

    def _transit_rows(self, vid: str, s: VehicleState, target: np.ndarray) -> np.ndarray:
        lim = self.mission.vehicle(vid).limits
        f = self.options.transit_speed
        v_h = f * float(min(lim.velocity.hi[:2].min(), -lim.velocity.lo[:2].max()))
        a_h = f * float(min(lim.acceleration.hi[:2].min(), -lim.acceleration.lo[:2].max()))
        v_z = f * float(min(lim.velocity.hi[2], -lim.velocity.lo[2]))
        a_z = f * float(min(lim.acceleration.hi[2], -lim.acceleration.lo[2]))
        p = np.asarray(s.position, float)
        yaw = s.attitude.yaw
        goal, goal_yaw = target[0:3], float(target[9])
        if s.on_ground or abs(goal[2] - p[2]) > 0.3:
            up = np.array([p[0], p[1], goal[2]])
            climb = line_rows(p, up, yaw, goal_yaw, v_z, a_z, self.ts)
            move = line_rows(up, goal, goal_yaw, goal_yaw, v_h, a_h, self.ts)
            return np.vstack([climb, move[1:]])
        return line_rows(p, goal, yaw, goal_yaw, min(v_h, v_z), min(a_h, a_z), self.ts)

    def fly_mission(self) -> None:
        """Start all trajectories on one mission clock; wait until the last sample is sent."""
        self.phase = "mission"
        s = self.streamer
        assert s is not None
        horizon_k = 0
        for vid, traj in self.plan.trajectories.items():
            if vid not in self.drivers:
                continue
            horizon_k = max(horizon_k, int(math.ceil(traj.t[-1] / self.ts - 1e-9)))
        j0 = s.next_tick() + 2
        with self._splice_lock:
            for vid in self.drivers:
                times = np.arange(horizon_k + 1) * self.ts
                rows = sample_rows(self.plan.trajectories[vid], times)
                self.mission_segments[vid] = self._segment(vid, j0, rows, "mission")
            self.mission_end_k = horizon_k
            for vid, seg in self.mission_segments.items():
                if vid in self.controlled and vid not in self.lost:
                    s.set_segment(vid, seg)
            s.mission_start = j0
        self._event("mission_start", f"mission clock started: T = {horizon_k * self.ts:.2f} s",
                    clock_offset=s.clock_of(j0), ts=self.ts, start_tick=j0,
                    realtime=s.realtime)
        self._wait(lambda: s.j >= j0 + self.mission_end_k or not self.controlled,
                   (self.mission_end_k + 2) * self.ts * 3 + 10.0, "the end of the mission")
        self._event("mission_end", "trajectories done" + (
            f" ({len(self.lost)} vehicle(s) lost: {', '.join(self.lost)})" if self.lost else ""))

    def finish(self) -> None:
        """Hold at the last sample (home) until every drone has settled in its home box (at
        least ``home_hold``, at most ``settle_timeout``), then land and disarm."""
        self.phase = "settle"
        o = self.options
        vids = [v for v in sorted(self.controlled) if v not in self.lost]
        boxes = {v: (self.mission.vehicle(v).home.lo, self.mission.vehicle(v).home.hi)
                 for v in vids}
        gate = SettleGate(boxes, window=o.settle_window, max_speed=o.settle_max_speed)
        t0 = self.clock.now()
        while True:
            self._check_interrupt()
            vids = [v for v in vids if v not in self.lost]
            for vid in vids:
                s = self.drivers[vid].state()
                gate.add(vid, s.position_time, s.position)
            elapsed = self.clock.now() - t0
            if elapsed >= o.home_hold and all(gate.settled(v) for v in vids):
                break
            if elapsed > max(o.settle_timeout, o.home_hold):
                late = [gate.describe(v) for v in vids if not gate.settled(v)]
                self._event("settle_timeout", "landing without a settled home hold after "
                            f"{elapsed:.1f} s: " + "; ".join(late), level="warning")
                break
            time.sleep(0.01)
        self._bring_down("mission complete", hold_first=False)

    # ---- bringing the vehicles down --------------------------------------------------------
    def _targets(self) -> list[str]:
        """The vehicles the executor must bring down: armed (or being armed) by it, not
        released to a pilot or failsafe."""
        return sorted(v for v in (self.controlled | self._arm_sent) if v not in self.lost)

    def _bring_down(self, reason: str, *, hold_first: bool) -> None:
        """Disarm the vehicles still on the ground; hold (``hold_first`` and interrupt level
        < 2) then land the others; confirm every one disarmed on the ground. Never raises:
        a 3rd interrupt stops the wait (event ``exit``)."""
        if self._brought_down:
            return
        self._brought_down = True
        self._aborting = True
        with self._splice_lock:  # no splice is half-done from here on
            pass
        vids = self._targets()
        orphans = self._orphans()
        if not vids and not orphans:
            self._report_end([], reason)
            return
        for vid in orphans:
            self._recovered.add(vid)
            self._event("recover", f"{vid}: left in {self.drivers[vid].state().mode} by its "
                        f"autopilot ({self.lost[vid]}), nobody flying it: landing it too",
                        level="warning", vehicle=vid)
        vids = sorted(set(vids) | set(orphans))
        try:
            ground, air = self._split_ground([v for v in vids if v not in orphans])
            for vid, r in self._parallel(self._disarm_on_ground, ground).items():
                if r is False:
                    air.append(vid)  # refused: it is not down after all, land it
            if air and hold_first and self.interrupt_level < 2 and self.phase != "landing":
                air = self._hold(air, reason)
            air = sorted(set(air) | set(orphans))
            if air:
                self._land(air, reason if self.interrupt_level < 2 else "landing now")
            self._wait_down(vids)
            for _round in range(2):  # one a failsafe took while it came down: land it again
                more = self._orphans()
                if not more:
                    break
                for vid in more:
                    self._recovered.add(vid)
                    self._event("recover", f"{vid}: left in {self.drivers[vid].state().mode} "
                                f"by its autopilot while landing ({self.lost[vid]}): landing "
                                "it again", level="warning", vehicle=vid)
                self._land(more, "again, after its autopilot's failsafe")
                self._wait_down(more)
                vids = sorted(set(vids) | set(more))
        except Interrupted:
            pass  # level 3: stop waiting
        self._report_end(vids, reason)
        try:
            self.restore_gcs_failsafes()
        except Exception:  # noqa: BLE001 - a parameter must never hide the end of a flight
            log.exception("restoring the GCS-loss failsafes failed")

    def _landing_seen(self, vid: str) -> bool:
        return vid in self._land_seen

    def _ours(self, vid: str) -> bool:
        """The executor brings ``vid`` down: not released, or released and recovered."""
        return vid not in self.lost or vid in self._recovered

    def _orphans(self) -> list[str]:
        """Released vehicles a failsafe of their own autopilot left hovering in its hold mode
        (a geofence breach, an offboard-loss failsafe to Hold: the release came with a
        "failsafe"/"fence" STATUSTEXT), armed, still heard, not taken by a pilot since (a GCS
        command, a mode of the pilot's): at the end of the flight the executor lands them, as
        their operator would, rather than leave them hovering. A mode change without a
        failsafe report is a pilot's: left alone."""
        out = []
        for vid in sorted(self.lost):
            if vid in self._pilot or vid in self._recovered or vid not in self._failsafed:
                continue
            drv = self.drivers[vid]
            s = drv.state()
            if s.link is None or not s.link.connected or s.link.vehicle_lost:
                continue
            if s.armed and s.mode == drv.autopilot.hold_mode and not self._down(vid, s):
                out.append(vid)
        return out

    def _split_ground(self, vids: list[str]) -> tuple[list[str], list[str]]:
        """On the ground by the autopilot's landed state (EXTENDED_SYS_STATE ON_GROUND: the
        estimate drifts after touchdown), by height only when it reports none."""
        ground, air = [], []
        for vid in vids:
            s = self.drivers[vid].state()
            if s.landed == LandedState.ON_GROUND:
                ground.append(vid)
                continue
            h = self._height(vid, s)
            if s.landed == LandedState.UNDEFINED and not s.armed and \
                    (not math.isfinite(h) or h < 0.3):
                ground.append(vid)
            else:
                air.append(vid)
        return ground, air

    def _disarm_on_ground(self, vid: str) -> bool:
        """Disarm a vehicle that never left the ground; False if refused (then it is landed)."""
        drv = self.drivers[vid]
        self.control.set(vid, "disarm", None, self.clock.now(), "on the ground")
        if self.streamer is not None:
            self.streamer.set_segment(vid, None)
        if not drv.state().armed and vid not in self.controlled:
            return True
        try:
            drv.disarm()
        except CommandError as exc:
            self._event("disarm_refused", f"{vid}: {exc}: landing it instead", level="warning",
                        vehicle=vid)
            return False
        return True

    def _hold(self, vids: list[str], reason: str) -> list[str]:
        """Hold mode for each (offboard brakes first); waits ``interrupt_hold`` unless a 2nd
        interrupt comes. Returns the vehicles to land."""
        self.phase = "hold"
        self._event("hold", f"holding {', '.join(vids)}: {reason}", level="warning")

        def hold(vid: str) -> None:
            drv = self.drivers[vid]
            s = drv.state()
            if self.streamer is not None and s.position is not None:
                # brake under offboard control until the hold mode takes over
                self.streamer.set_segment(vid, self._segment(
                    vid, self.streamer.next_tick(), self._hold_rows(s), "hold"))
            self._expect(vid, "hold", reason)
            self._held.add(vid)
            try:
                drv.hold()
            finally:
                if self.streamer is not None:
                    self.streamer.set_segment(vid, None)

        for vid, r in self._parallel(hold, vids).items():
            if isinstance(r, Exception):
                self._event("hold_failed", f"{vid}: {r}: landing it at once", level="error",
                            vehicle=vid)
        deadline = self.clock.now() + self.options.interrupt_hold
        while self.clock.now() < deadline and self.interrupt_level < 2:
            time.sleep(0.01)
        self._check_interrupt(3)
        return [v for v in vids if v not in self.lost]

    def _land(self, vids: list[str], reason: str) -> None:
        self.phase = "landing"
        self._event("land", f"landing {', '.join(vids)}: {reason}")
        refused: dict[str, str] = {}

        def land(vid: str) -> None:
            drv = self.drivers[vid]
            ap = drv.autopilot
            last = ""
            for attempt in range(1, max(1, self.options.land_attempts) + 1):
                self._check_interrupt(3)
                self._expect(vid, "land", reason)
                try:
                    drv.land()
                except CommandError as exc:
                    last = str(exc)
                    self._event("land_retry", f"{vid}: LAND refused (attempt {attempt}): "
                                f"{exc}", level="warning", vehicle=vid)
                else:
                    deadline = self.clock.now() + self.options.land_confirm
                    while self.clock.now() < deadline:
                        s = drv.state()
                        if s.mode in (ap.land_mode, ap.rtl_mode) or not s.armed \
                                or not self._ours(vid):
                            if self.streamer is not None:
                                self.streamer.set_segment(vid, None)
                            return
                        time.sleep(0.01)
                    last = f"accepted, but the vehicle still reports {drv.state().mode}"
                    self._event("land_retry", f"{vid}: LAND {last} (attempt {attempt})",
                                level="warning", vehicle=vid)
                t_next = self.clock.now() + self.options.land_retry
                while self.clock.now() < t_next:
                    self._check_interrupt(3)
                    time.sleep(0.01)
            refused[vid] = last
            if self.streamer is not None:
                self.streamer.set_segment(vid, None)
            s = drv.state()
            self._event("land_refused", f"{vid}: refused LAND {self.options.land_attempts} "
                        f"times ({last}); still {s.mode}{' armed' if s.armed else ''} at "
                        f"{self._height(vid, s):.1f} m: its own failsafe or its pilot must "
                        "bring it down", level="error", vehicle=vid)

        self._parallel(land, vids)

    def _wait_down(self, vids: list[str]) -> None:
        """Wait until every one of ``vids`` is disarmed on the ground (its own telemetry),
        disarming one that stays armed on the ground; progress every ``progress_period``."""
        o = self.options
        pending = [v for v in vids if self._ours(v)]
        touched: dict[str, float] = {}
        disarm_sent: set[str] = set()
        deadline = self.clock.now() + o.land_timeout
        next_progress = self.clock.now()
        while pending:
            self._check_interrupt(3)
            now = self.clock.now()
            for vid in list(pending):
                if not self._ours(vid):  # taken over meanwhile: not ours any more
                    pending.remove(vid)
                    continue
                drv = self.drivers[vid]
                s = drv.state()
                down = self._down(vid, s)
                if down and vid not in touched:
                    touched[vid] = now
                    self._event("touchdown", f"{vid}: on the ground", vehicle=vid,
                                landed=s.landed.name, height=self._height(vid, s))
                if not s.armed and (down or s.on_ground):
                    pending.remove(vid)
                    self.controlled.discard(vid)
                    self.control.set(vid, "none", None, now, "disarmed on the ground")
                    self._event("disarmed", f"{vid}: disarmed on the ground", vehicle=vid,
                                landed=s.landed.name, height=self._height(vid, s))
                elif down and s.armed and vid not in disarm_sent \
                        and now - touched[vid] > o.disarm_wait:
                    disarm_sent.add(vid)
                    self.control.set(vid, "disarm", None, now, "on the ground")
                    try:
                        drv.disarm()
                    except CommandError as exc:
                        self._event("disarm_failed", str(exc), level="error", vehicle=vid)
            if not pending:
                break
            if now >= next_progress:
                next_progress = now + o.progress_period
                heights = {v: self._height(v) for v in pending}
                self._event("landing_progress", "landing: " + ", ".join(
                    f"{v} {h:.1f} m" if math.isfinite(h) else f"{v} ?" for v, h in
                    heights.items()), heights={v: (h if math.isfinite(h) else None)
                                               for v, h in heights.items()})
            if now > deadline:
                self._event("land_timeout", "not confirmed disarmed on the ground after "
                            f"{o.land_timeout:.0f} s: " + ", ".join(pending), level="error")
                break
            time.sleep(0.02)

    def _airborne(self) -> list[str]:
        """Every vehicle not known to be disarmed on the ground, with what it reports."""
        out = []
        for vid, drv in self.drivers.items():
            s = drv.state()
            if s.link is None or not s.link.connected:
                continue  # never heard of: never armed by us
            if s.armed or not self._down(vid, s) and not s.on_ground:
                out.append(vid)
        return out

    def _report_end(self, vids: list[str], reason: str) -> None:
        airborne = self._airborne()
        self._airborne_at_end = airborne
        self.phase = "done"
        down = [v for v in vids if v not in airborne]
        if down:
            self._event("landed", f"landed and disarmed: {', '.join(down)}")
        if not airborne:
            if not vids:
                self._event("safe", "no vehicle was armed: nothing to land")
            return
        parts = []
        for vid in airborne:
            s = self.drivers[vid].state()
            h = self._height(vid, s)
            whose = f" (released: {self.lost[vid]})" if vid in self.lost else ""
            parts.append(f"{vid} ({s.mode}{' armed' if s.armed else ''}, "
                         f"{h:.1f} m{whose})" if math.isfinite(h) else f"{vid} ({s.mode})")
        if self.interrupt_level >= 3:
            self._event("exit", "exiting with " + ", ".join(parts) + " still airborne: "
                        "their own modes (LAND goes on landing) and failsafes (offboard and "
                        "data-link loss) take over", level="error", vehicles=airborne)
        else:
            self._event("not_landed", "still airborne: " + ", ".join(parts), level="error",
                        vehicles=airborne)

    # ---- hooks thread ----------------------------------------------------------------------
    def _on_stream_tick(self, j: int, t: float, sent: dict[str, np.ndarray]) -> None:
        if not self._tick_callbacks:
            return
        with self._hook_cond:
            if self._hook_latest is not None:
                self._hook_dropped += 1
            self._hook_latest = (j, t, sent)
            self._hook_cond.notify()

    def _run_hooks(self) -> None:
        while not self._closed:
            with self._hook_cond:
                while self._hook_latest is None and not self._closed:
                    self._hook_cond.wait(0.2)
                if self._closed:
                    return
                j, t, sent = self._hook_latest  # type: ignore[misc]
                dropped, self._hook_latest, self._hook_dropped = self._hook_dropped, None, 0
            s = self.streamer
            k = None if s is None or s.mission_start is None else j - s.mission_start
            offset = s.clock_of(s.mission_start) if s is not None and \
                s.mission_start is not None else math.nan
            tick = Tick(j, k, t, s.clock_of(j) if s else math.nan,
                        {vid: d.state() for vid, d in self.drivers.items()}, sent,
                        frozenset(self.controlled), dropped, offset)
            for cb in self._tick_callbacks:
                try:
                    cb(tick)
                except Exception:  # noqa: BLE001
                    log.exception("tick callback failed")

    # ---- the whole flight -------------------------------------------------------------------
    def run(self) -> FlightResult:
        """Connect, preflight, fly, land; never raises for a flight problem (see result)."""
        old_handlers = self._install_signals()
        old_switch = sys.getswitchinterval()
        old_gc = gc.get_threshold()
        self._gate_refused = False
        result = FlightResult(ok=False, stage="connect",
                              log_path=self.log.path if self.log else None)
        link_timer = threading.Thread(target=self._link_stats, name="link-stats", daemon=True)
        try:
            if self.log is not None:
                self.log.meta(mission=self.mission.name, vehicles=self.mission.vehicle_ids,
                              flight_id=self.flight_id,
                              ts=self.ts, speedup=self.clock.speedup,
                              start_time_ns=time.time_ns(),
                              autopilots={v.id: v.autopilot for v in self.mission.vehicles},
                              urls={vid: d.link.url for vid, d in self.drivers.items()})
                self.log.plan(self.plan)
            link_timer.start()
            try:
                self.open_links()
            except LinkError:
                result.bad_input = True
                raise
            self.connect()
            result.stage = "preflight"
            problems = self.preflight()
            if problems:
                result.problems = problems
                if self._gate_refused:
                    result.stage = "plan gate"
                    result.bad_input = True
                return result
            if self.options.preflight_only:
                result.ok = True
                self._event("dry_run", "preflight only: stopping before arming")
                return result
            sys.setswitchinterval(self.options.switch_interval)
            # the cyclic GC stops every thread: move what exists now out of its way and make
            # the young-generation collections rarer (telemetry makes few cycles)
            gc.freeze()
            gc.set_threshold(20000, 50, 50)
            self.start_streamer()
            self._check_interrupt()
            result.stage = "arming"
            self.take_control()
            result.stage = "takeoff"
            self.takeoff_and_transit()
            result.stage = "mission"
            result.mission_started = True
            self.fly_mission()
            result.stage = "landing"
            self.finish()
            result.ok = not self.lost and self.interrupt_level == 0 \
                and not self._airborne_at_end
            result.stage = "done"
        except Interrupted:
            self._safe_bring_down("operator interrupt")
        except (FlightAborted, LinkError, CommandError) as exc:
            result.problems.append(str(exc))
            self._event("abort", f"flight aborted: {exc}", level="error")
            self._safe_bring_down(str(exc))
        except Exception as exc:  # noqa: BLE001 - a bug must still land everything
            log.exception("flight failed")
            result.problems.append(f"internal error: {type(exc).__name__}: {exc}")
            self._event("abort", f"flight aborted by an internal error: {exc}", level="error")
            self._safe_bring_down("internal error")
        finally:
            if self.gcs_failsafe:  # a preflight-only run, an abort before arming
                try:
                    self.restore_gcs_failsafes()
                except Exception:  # noqa: BLE001 - closing must go on
                    log.exception("restoring the GCS-loss failsafes failed")
            result.lost = sorted(self.lost)
            result.interrupted = self.interrupt_level
            result.airborne = list(self._airborne_at_end)
            result.mission_started = self.streamer is not None and \
                self.streamer.mission_start is not None
            self.close()
            sys.setswitchinterval(old_switch)
            gc.set_threshold(*old_gc)
            gc.unfreeze()
            self._restore_signals(old_handlers)
        return result

    def _safe_bring_down(self, reason: str) -> None:
        try:
            self._bring_down(reason, hold_first=True)
        except Exception:  # noqa: BLE001 - landing must still be tried
            log.exception("bringing the vehicles down failed")
            self._brought_down = True

    def _link_stats(self) -> None:
        last_warned: dict[str, bool] = {}
        while not self._closed:
            now = self.clock.now()
            for vid, drv in self.drivers.items():
                h = drv.link.health()
                if self.log is not None:
                    self.log.link(vid, h, now)
                    est = self.drag.get(vid)
                    if est is not None:
                        e = est.estimate()
                        self.log.write_json(
                            f"/vehicles/{vid}/drag", "stlfleet.DragEstimate",
                            {"t": now, "k": e.k, "lag": e.lag if math.isfinite(e.lag) else None,
                             "samples": e.samples})
                # lost: nothing at all (any message) for longer than the loss timeout the
                # vehicle's own heartbeat rate sets (vehicles.link: 2.5 intervals, >= 1.5 s)
                bad = h.vehicle_lost
                if bad != last_warned.get(vid, False):
                    last_warned[vid] = bad
                    self._event("link_lost" if bad else "link_ok",
                                f"{vid}: link {'lost' if bad else 'back'} ({h.describe()})",
                                level="error" if bad else "info", vehicle=vid)
            self.clock.sleep(1.0)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.streamer is not None:
            self.streamer.stop()
        with self._hook_cond:
            self._hook_cond.notify_all()
        self._event_queue.put(None)
        self._event_thread.join(timeout=5.0)
        if self.gcs is not None and self._gcs_open:
            try:
                self.gcs.close()
            except OSError:
                log.debug("closing the GCS forwarder", exc_info=True)
        for drv in self.drivers.values():
            drv.close()
        self.hub.close()
        if self.log is not None:
            if self.streamer is not None:
                self.log.write_json("/flight/stats", "stlfleet.StreamStats",
                                    {"ticks": self.streamer.j + 1, "late": self.streamer.late,
                                     "skipped": self.streamer.skipped})
            self.log.close()

    def _install_signals(self) -> list[tuple[int, Any]]:
        if not self.options.install_signal_handlers or \
                threading.current_thread() is not threading.main_thread():
            return []
        old = []

        def handler(signum: int, frame: Any) -> None:
            self.interrupt()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    @staticmethod
    def _restore_signals(old: list[tuple[int, Any]]) -> None:
        for sig, h in old:
            signal.signal(sig, h)


def _params_text(values: Mapping[str, float]) -> str:
    """``NAV_DLL_ACT 0, COM_OBL_RC_ACT 0``."""
    return ", ".join(f"{k} {float(v):g}" for k, v in values.items())


def signing_configs(mission: Mission, fleet_key: str | Path | None = None,
                    per_vehicle: Mapping[str, str | Path] | None = None
                    ) -> dict[str, SigningConfig | None]:
    """Each vehicle's MAVLink 2 signing key (contract K1 files): ``per_vehicle[id]``
    (``--signing-key ID=FILE``), else the mission vehicle's ``signing_key``, else
    ``fleet_key`` (``--signing-key FILE``), else none (unsigned, pinned by address). Raises
    :class:`vehicles.signing.KeyFileError` (one line naming the file) for a bad key file; each
    file is read once."""
    per_vehicle = per_vehicle or {}
    read: dict[str, SigningConfig] = {}
    out: dict[str, SigningConfig | None] = {}
    for v in mission.vehicles:
        path = per_vehicle.get(v.id) or getattr(v, "signing_key", None) or fleet_key
        if path is None:
            out[v.id] = None
            continue
        key = str(path)
        if key not in read:
            read[key] = SigningConfig.from_file(key)
        out[v.id] = read[key]
    return out


def _resolve(vid: str, url: str, address: Any) -> None:
    """A ``udpout``/``tcp`` host must resolve now: mavutil defers that to the first send, where
    an unresolvable host only looks like a silent vehicle."""
    if address.scheme not in ("udpout", "tcp"):
        return
    kind = socket.SOCK_DGRAM if address.scheme == "udpout" else socket.SOCK_STREAM
    try:
        socket.getaddrinfo(address.host, address.port, socket.AF_INET, kind)
    except (OSError, UnicodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise LinkError(f"{vid}: {url!r}: cannot open (host {address.host!r}: {why})") from None


def _to_ned(frame: Any, enu: np.ndarray) -> np.ndarray:
    """ENU rows [p, v, a, ψ, ψ̇] -> the vehicle's local NED rows (vehicles.frames does the
    maths: :meth:`~vehicles.frames.LocalFrame.rows_to_vehicle`)."""
    return frame.rows_to_vehicle(enu)
