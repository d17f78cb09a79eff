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

Interrupts: the first SIGINT/SIGTERM makes every controlled vehicle hold (PX4 AUTO.LOITER,
ArduPilot BRAKE), then land and disarm; a second one lands them at once.
"""

from __future__ import annotations

import gc
import logging
import math
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from executor.flightlog import FlightLogWriter
from planning.mission import Mission
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.autopilots import CommandError, CommandResult
from vehicles.driver import VehicleDriver
from vehicles.frames import wrap_pi
from vehicles.link import LinkError, LinkHub, realtime_thread
from vehicles.state import VehicleState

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

def sample_rows(traj: VehicleTrajectory, times: np.ndarray) -> np.ndarray:
    """ENU rows [p(3), v(3), a(3), ψ] of ``traj`` at ``times`` (linear, held at the ends)."""
    tt = np.clip(times, traj.t[0], traj.t[-1])
    cols = [np.interp(tt, traj.t, traj.p[:, j]) for j in range(3)]
    cols += [np.interp(tt, traj.t, traj.v[:, j]) for j in range(3)]
    cols += [np.interp(tt, traj.t, traj.a[:, j]) for j in range(3)]
    yaw = np.interp(tt, traj.t, np.unwrap(traj.yaw))
    cols.append(np.asarray(wrap_pi(yaw)).reshape(-1))
    return np.column_stack(cols)


def line_rows(p0: np.ndarray, p1: np.ndarray, yaw0: float, yaw1: float, vmax: float,
              amax: float, ts: float) -> np.ndarray:
    """A rest-to-rest straight line p0 → p1 with a trapezoidal speed profile (|v| ≤ vmax,
    |a| ≤ amax), sampled every ``ts``; yaw turns linearly (shortest way) over the same time.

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
    rows = np.zeros((len(t), 10))
    rows[:, 0:3] = np.asarray(p0, float) + np.outer(s, u)
    rows[:, 3:6] = np.outer(v, u)
    rows[:, 6:9] = np.outer(a, u)
    rows[:, 9] = np.asarray(wrap_pi(yaw0 + dyaw * frac))
    rows[-1, 0:3] = p1
    rows[-1, 3:9] = 0.0
    return rows


@dataclass
class Segment:
    """Setpoints from tick ``start`` on: ENU rows and the NED rows sent (held after the end)."""

    start: int
    enu: np.ndarray  # (K, 10)
    ned: np.ndarray  # (K, 10)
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


class FlightAborted(RuntimeError):
    """The flight cannot go on; the message says why in words."""


class Interrupted(RuntimeError):
    """The operator interrupted (level 1: hold then land; 2: land now)."""


@dataclass
class FlightOptions:
    """Knobs of a flight (times in vehicle seconds: they scale with the speedup)."""

    speedup: float = 1.0
    connect_timeout: float = 15.0
    min_battery: float = 0.3  # remaining fraction needed to start
    max_heartbeat_age: float = 2.0
    max_loss: float = 0.1
    arrive_tolerance: float = 0.3  # m, to call a drone "at its first sample"
    arrive_timeout: float = 30.0  # beyond the transit's own duration
    home_hold: float = 1.0  # hold at the last sample before landing
    interrupt_hold: float = 2.0  # hold before landing after Ctrl-C
    land_timeout: float = 60.0
    transit_speed: float = 0.6  # fraction of each vehicle's limits used off-plan
    preflight_only: bool = False
    install_signal_handlers: bool = True
    switch_interval: float = 0.005  # GIL switch interval while streaming (s)
    # SCHED_FIFO (if permitted) for the streamer (10), the receiver (9) and the log writer (1):
    # the threads that hold the GIL the streamer needs must not wait behind other processes
    realtime: bool = True
    record_timing: bool = False  # keep each tick's send times (Streamer.timing), for bench/


@dataclass
class FlightResult:
    ok: bool
    stage: str
    problems: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    interrupted: int = 0
    log_path: Path | None = None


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
                drv = drivers[vid]
                drv.send_bytes(drv.encode_setpoint(boot_ms, ned))
                if vid not in self.first_sent:
                    self.first_sent[vid] = c
                sent[vid] = enu
                if logw is not None:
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
                 notify: Callable[[FlightEvent], None] | None = None) -> None:
        self.plan = plan
        self.mission: Mission = plan.mission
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
        self._notify = notify
        self._event_callbacks: list[Callable[[FlightEvent], None]] = []
        self._event_queue: queue.SimpleQueue[FlightEvent | None] = queue.SimpleQueue()
        self._event_thread = threading.Thread(target=self._run_events, name="flight-events",
                                              daemon=True)
        self._event_thread.start()
        self._tick_callbacks: list[Callable[[Tick], None]] = []
        self.events: list[FlightEvent] = []
        self.drivers: dict[str, VehicleDriver] = {}
        # one receiver thread for every link
        self.hub = LinkHub(self.clock, realtime_priority=9 if self.options.realtime else None)
        for v in self.mission.vehicles:
            self.drivers[v.id] = VehicleDriver(
                v.id, urls.get(v.id, v.url), v.autopilot, self.mission.world.origin,
                sysid=v.sysid, clock=self.clock, on_message=self._on_message,
                on_command=self._on_command, on_change=self._on_change, hub=self.hub)
        self.mission_segments: dict[str, Segment] = {}
        self.controlled: set[str] = set()  # we armed it / it is in our offboard mode
        self.expect_offboard: set[str] = set()
        self.lost: dict[str, str] = {}
        self.phase = "init"
        self.interrupt_level = 0
        self.streamer: Streamer | None = None
        self.mission_end_k = 0
        self._splice_lock = threading.Lock()
        self._hook_cond = threading.Condition()
        self._hook_latest: tuple[int, float, dict[str, np.ndarray]] | None = None
        self._hook_dropped = 0
        self._hook_thread: threading.Thread | None = None
        self._pool = ThreadPoolExecutor(max_workers=max(1, len(self.drivers)),
                                        thread_name_prefix="vehicle-cmd")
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

    def splice(self, vehicle_id: str, trajectory: VehicleTrajectory, from_time: float) -> int:
        """Fly ``trajectory`` instead of the plan's from mission time ``from_time`` on.

        Samples t_k = k·Ts with t_k ≥ from_time come from ``trajectory`` (sampled at t_k; held
        at its end), earlier ones stay. ``from_time`` must not be before the next tick not yet
        sent (ValueError). Returns the first mission tick k that uses the new trajectory.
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
        self._event("splice", f"{vehicle_id}: trajectory replaced from t={k_s * self.ts:.2f} s",
                    vehicle=vehicle_id, from_k=k_s)
        return k_s

    def interrupt(self, level: int | None = None) -> None:
        """As SIGINT: the first makes everything hold then land, the second land at once."""
        self.interrupt_level = min(2, level if level is not None else self.interrupt_level + 1)
        if self.log is not None:
            self.log.operator("interrupt", level=self.interrupt_level)
        self._event("interrupt", "operator interrupt: " + (
            "holding, then landing" if self.interrupt_level == 1 else "landing now"),
            level="warning")

    def event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
              **fields: Any) -> FlightEvent:
        """Record an event (flight log, operator, event callbacks), e.g. from the monitor."""
        return self._event(kind, text, level=level, vehicle=vehicle, **fields)

    def release(self, vehicle_id: str, why: str, kind: str = "vehicle_lost") -> None:
        """Stop streaming to ``vehicle_id`` and leave it alone (it is not landed at the end);
        the others continue. The flight does this itself on a takeover or failsafe."""
        self._release(vehicle_id, why, kind)

    # ---- events ------------------------------------------------------------------------------
    def _event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
               **fields: Any) -> FlightEvent:
        ev = FlightEvent(self.clock.now(), kind, text, level, vehicle, fields)
        self.events.append(ev)
        getattr(log, "warning" if level in ("warning", "error") else "info")("%s", text)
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
        if self.log is not None:
            self.log.telemetry(vid, msg, t)
            if kind == "LOCAL_POSITION_NED":
                self.log.state(vid, self.drivers[vid].tracker.snapshot(), t)
        if kind == "STATUSTEXT":
            self._on_statustext(vid, msg)

    def _on_statustext(self, vid: str, msg: Any) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        text = text.rstrip("\x00")
        if msg.severity <= 4:
            self._event("statustext", f"{vid}: {text}", level="warning", vehicle=vid)
        if vid in self.expect_offboard:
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
        if old.offboard and not new.offboard and vid in self.expect_offboard:
            self._release(vid, f"left offboard control: now {new.mode}"
                               f"{'' if new.armed else ' (disarmed)'}", kind="offboard_lost")

    def _release(self, vid: str, why: str, kind: str) -> None:
        """Stop controlling ``vid`` (pilot takeover, failsafe); the others continue."""
        self.expect_offboard.discard(vid)
        self.controlled.discard(vid)
        if vid in self.lost:
            return
        self.lost[vid] = why
        if self.streamer is not None:
            self.streamer.set_segment(vid, None)
        self._event(kind, f"{vid}: {why}", level="error", vehicle=vid, reason=why)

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

    def _parallel(self, fn: Callable[[str], Any], vids: Iterable[str]) -> dict[str, Any]:
        """Run ``fn(vid)`` for every vehicle at once; results or exceptions per vehicle."""
        futures = {vid: self._pool.submit(fn, vid) for vid in vids}
        out: dict[str, Any] = {}
        for vid, fut in futures.items():
            while not fut.done():
                time.sleep(0.005)
            exc = fut.exception()
            out[vid] = exc if exc is not None else fut.result()
        return out

    def _segment(self, vid: str, start: int, enu: np.ndarray, phase: str) -> Segment:
        frame = self.drivers[vid].frame
        assert frame is not None
        return Segment(start, enu, _to_ned(frame, enu), phase)

    def _hold_rows(self, state: VehicleState) -> np.ndarray:
        row = np.zeros((1, 10))
        row[0, 0:3] = state.position
        row[0, 9] = state.attitude.yaw
        return row

    # ---- phases ----------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open every link; heartbeat, telemetry rates and local origin from each vehicle."""
        self.phase = "connect"
        for drv in self.drivers.values():
            drv.open()
        self._event("connect", "connecting to " + ", ".join(
            f"{vid} ({d.link.url})" for vid, d in self.drivers.items()))
        timeout = self.options.connect_timeout

        def one(vid: str) -> None:
            drv = self.drivers[vid]
            drv.connect(timeout, self.ts)
            if not drv.wait_origin(timeout):
                raise LinkError(f"{vid}: no GPS_GLOBAL_ORIGIN or HOME_POSITION within "
                                f"{timeout:.0f} s (no position estimate?)")

        results = self._parallel(one, self.drivers)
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
        self.clock.sleep(0.3)

    def preflight(self) -> list[str]:
        """Everything that stops a takeoff, in words (empty: go)."""
        self.phase = "preflight"
        problems: list[str] = []
        now = self.clock.now()
        o = self.options
        for v in self.mission.vehicles:
            drv = self.drivers[v.id]
            s = drv.state()
            link = s.link
            if link is None or not link.connected:
                problems.append(f"{v.id}: no heartbeat")
                continue
            if link.heartbeat_age > o.max_heartbeat_age:
                problems.append(f"{v.id}: last heartbeat {link.heartbeat_age:.1f} s ago")
            if link.loss > o.max_loss:
                problems.append(f"{v.id}: link loses {100 * link.loss:.0f} % of packets "
                                f"(limit {100 * o.max_loss:.0f} %)")
            if not s.position_valid(now, stale_after=1.0):
                why = "no local origin" if s.origin is None else (
                    "estimator reports no absolute position" if s.estimator_ok is False
                    else "no recent LOCAL_POSITION_NED")
                problems.append(f"{v.id}: position estimate not valid ({why})")
            else:
                gap = _home_gap(v.home, s.position, footprint=s.on_ground)
                if gap > 0:
                    where = "horizontal footprint" if s.on_ground else "position"
                    problems.append(
                        f"{v.id}: {gap:.2f} m outside its home box ({where} "
                        f"[{s.position[0]:.2f}, {s.position[1]:.2f}, {s.position[2]:.2f}], "
                        f"box {list(v.home.min)}..{list(v.home.max)})")
            if s.battery_remaining is None:
                problems.append(f"{v.id}: battery level unknown")
            elif s.battery_remaining < o.min_battery:
                problems.append(f"{v.id}: battery {100 * s.battery_remaining:.0f} % below "
                                f"{100 * o.min_battery:.0f} %")
            if s.armed and s.on_ground:
                problems.append(f"{v.id}: already armed on the ground")
        for p in problems:
            self._event("preflight", p, level="error")
        if not problems:
            self._event("preflight", "preflight passed: " + ", ".join(
                f"{vid} {d.state().mode}" for vid, d in self.drivers.items()))
        return problems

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

        def enter(vid: str) -> CommandResult:
            drv = self.drivers[vid]
            res = drv.enter_offboard(lambda: self.streamer.stream_age(vid))
            self.expect_offboard.add(vid)
            return res

        problems = [f"{r}" for r in self._parallel(enter, self.drivers).values()
                    if isinstance(r, Exception)]
        if problems:
            raise FlightAborted("; ".join(problems))
        self._check_interrupt()

        def arm(vid: str) -> CommandResult | None:
            drv = self.drivers[vid]
            if drv.state().armed:
                return None
            res = drv.arm()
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
            self._disarm_all(reason="a vehicle refused to arm")
            raise FlightAborted("nothing took off: " + "; ".join(str(e)
                                                               for e in refused.values()))
        self._event("armed", "all vehicles armed")

    def _disarm_all(self, reason: str) -> None:
        """Disarm every vehicle on the ground that we armed (or that reports armed)."""
        assert self.streamer is not None
        for vid in list(self.drivers):
            self.streamer.set_segment(vid, None)
            self.expect_offboard.discard(vid)
        targets = sorted(set(self.controlled) | {vid for vid, d in self.drivers.items()
                                                 if d.state().armed})

        def disarm(vid: str) -> None:
            drv = self.drivers[vid]
            drv.disarm()
            self._wait(lambda: not drv.state().armed, 3.0, f"{vid} to report disarmed",
                       interruptible=3)

        for vid, r in self._parallel(disarm, targets).items():
            if isinstance(r, Exception):
                self._event("disarm_failed", str(r), level="error", vehicle=vid)
        self.controlled.clear()
        self._event("disarmed", f"disarmed everything: {reason}", level="warning")

    def takeoff_and_transit(self) -> None:
        """Take every drone (taking off if landed) to its plan's first sample; wait for all."""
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
        start = self.streamer.next_tick() + 2
        longest = 0.0
        for vid, drv in self.drivers.items():
            if vid in self.lost:
                continue
            s = drv.state()
            rows = self._transit_rows(vid, s, targets[vid])
            longest = max(longest, len(rows) * self.ts)
            self.streamer.set_segment(vid, self._segment(vid, start, rows, "transit"))
        self.expect_offboard.update(v for v in self.drivers if v not in self.lost)
        self._event("transit", f"going to the first samples ({longest:.1f} s)")
        tol = self.options.arrive_tolerance

        def arrived() -> bool:
            for vid, drv in self.drivers.items():
                if vid in self.lost:
                    continue
                s = drv.state()
                if s.position is None or np.linalg.norm(s.position - targets[vid][0:3]) > tol:
                    return False
                if s.velocity is not None and np.linalg.norm(s.velocity) > 0.3:
                    return False
            return True

        self._wait(arrived, longest + self.options.arrive_timeout,
                   "every vehicle at its first sample")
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
        """Hold at the last sample (home) for ``home_hold``, then land and disarm."""
        self.phase = "landing"
        self.clock.sleep(self.options.home_hold)
        self._land_all("mission complete")

    def _land_all(self, reason: str) -> None:
        vids = sorted(self.controlled)
        if not vids:
            return
        self.phase = "landing"
        self._event("land", f"landing {', '.join(vids)}: {reason}")

        def land(vid: str) -> None:
            drv = self.drivers[vid]
            self.expect_offboard.discard(vid)
            drv.land()
            if self.streamer is not None:
                self.streamer.set_segment(vid, None)

        for vid, r in self._parallel(land, vids).items():
            if isinstance(r, Exception):
                self._event("land_failed", str(r), level="error", vehicle=vid)
        self._wait_landed(vids)

    def _wait_landed(self, vids: list[str]) -> None:
        def landed(vid: str) -> bool:
            s = self.drivers[vid].state()
            return (not s.armed) or (s.landed.name == "ON_GROUND")

        try:
            self._wait(lambda: all(landed(v) for v in vids), self.options.land_timeout,
                       "every vehicle to land", interruptible=3)
        except FlightAborted as exc:
            self._event("land_timeout", str(exc), level="error")

        def disarm(vid: str) -> None:
            drv = self.drivers[vid]
            self._wait(lambda: not drv.state().armed, 3.0, "auto-disarm", interruptible=3)

        for vid, r in self._parallel(disarm, vids).items():
            if isinstance(r, Exception):
                try:
                    self.drivers[vid].disarm()
                except CommandError as exc:
                    self._event("disarm_failed", str(exc), level="error", vehicle=vid)
        for vid in vids:
            self.controlled.discard(vid)
        self._event("landed", f"landed and disarmed: {', '.join(vids)}")

    def abort(self, level: int, reason: str) -> None:
        """Level 1: hold every controlled vehicle, then land; level 2: land now."""
        vids = sorted(self.controlled)
        if not vids:
            return
        if level < 2:
            self.phase = "hold"
            self._event("hold", f"holding {', '.join(vids)}: {reason}", level="warning")

            def hold(vid: str) -> None:
                self.expect_offboard.discard(vid)
                self.drivers[vid].hold()
                if self.streamer is not None:
                    self.streamer.set_segment(vid, None)

            for vid, r in self._parallel(hold, vids).items():
                if isinstance(r, Exception):
                    self._event("hold_failed", str(r), level="error", vehicle=vid)
            deadline = self.clock.now() + self.options.interrupt_hold
            while self.clock.now() < deadline and self.interrupt_level < 2:
                time.sleep(0.01)
        self._land_all(reason if level < 2 else "landing now")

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
            tick = Tick(j, k, t, s.clock_of(j) if s else math.nan,
                        {vid: d.state() for vid, d in self.drivers.items()}, sent,
                        frozenset(self.controlled), dropped)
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
        result = FlightResult(ok=False, stage="connect",
                              log_path=self.log.path if self.log else None)
        link_timer = threading.Thread(target=self._link_stats, name="link-stats", daemon=True)
        try:
            if self.log is not None:
                self.log.meta(mission=self.mission.name, vehicles=self.mission.vehicle_ids,
                              ts=self.ts, speedup=self.clock.speedup,
                              start_time_ns=time.time_ns(),
                              autopilots={v.id: v.autopilot for v in self.mission.vehicles},
                              urls={vid: d.link.url for vid, d in self.drivers.items()})
                self.log.plan(self.plan)
            link_timer.start()
            self.connect()
            result.stage = "preflight"
            problems = self.preflight()
            if problems:
                result.problems = problems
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
            result.stage = "arming"
            self.take_control()
            result.stage = "takeoff"
            self.takeoff_and_transit()
            result.stage = "mission"
            self.fly_mission()
            result.stage = "landing"
            self.finish()
            result.ok = not self.lost and self.interrupt_level == 0
            result.stage = "done"
        except Interrupted:
            result.interrupted = self.interrupt_level
            self._safe_abort("operator interrupt")
        except FlightAborted as exc:
            result.problems.append(str(exc))
            self._event("abort", f"flight aborted: {exc}", level="error")
            self._safe_abort(str(exc))
        except (LinkError, CommandError) as exc:
            result.problems.append(str(exc))
            self._event("abort", f"flight aborted: {exc}", level="error")
            self._safe_abort(str(exc))
        finally:
            result.lost = sorted(self.lost)
            result.interrupted = self.interrupt_level
            self.close()
            sys.setswitchinterval(old_switch)
            gc.set_threshold(*old_gc)
            gc.unfreeze()
            self._restore_signals(old_handlers)
        return result

    def _safe_abort(self, reason: str) -> None:
        while True:
            try:
                self.abort(max(1, self.interrupt_level), reason)
                return
            except Interrupted:
                continue  # a second Ctrl-C during the hold: land now
            except Exception:  # noqa: BLE001 - landing must still be tried
                log.exception("abort failed")
                return

    def _link_stats(self) -> None:
        last_warned: dict[str, bool] = {}
        while not self._closed:
            for vid, drv in self.drivers.items():
                h = drv.link.health()
                if self.log is not None:
                    self.log.link(vid, h, self.clock.now())
                bad = h.connected and h.heartbeat_age > self.options.max_heartbeat_age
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
        self._pool.shutdown(wait=False, cancel_futures=True)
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


def _to_ned(frame: Any, enu: np.ndarray) -> np.ndarray:
    """ENU rows [p, v, a, ψ] -> the vehicle's local NED rows (frames.py does the maths)."""
    ned = np.empty_like(enu)
    ned[:, 0:3] = frame.position_to_vehicle(enu[:, 0:3])
    ned[:, 3:6] = frame.vector_to_vehicle(enu[:, 3:6])
    ned[:, 6:9] = frame.vector_to_vehicle(enu[:, 6:9])
    ned[:, 9] = frame.yaw_to_vehicle(enu[:, 9])
    return ned


def _home_gap(home: Any, position: np.ndarray, footprint: bool) -> float:
    """Distance (m) of ``position`` outside the home box (0 inside); on the ground only the
    horizontal footprint counts (the box may start in the air)."""
    lo, hi = home.lo, home.hi
    p = np.asarray(position, float)
    gap = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    if footprint:
        gap = gap[:2]
    return float(np.linalg.norm(gap))
