"""The onboard agent: one vehicle's companion-computer process (``executor agent``).

It flies its own trajectory with the flight loop (:class:`executor.flight.flight.Flight` for a
mission of this one vehicle: connect, preflight, failsafes, arming, takeoff, transit, the
setpoint streamer on the mission clock, splices, the home hold, landing, its own flight log),
over a local MAVLink link to its autopilot. Around it, on the bus (:mod:`executor.agent.protocol`):

1. it waits for its trajectory (``stlfleet.plan/1`` from the ground station of its session,
   for the same mission: ``mission_digest``), acknowledges it (``plan_ack``), then flies to
   its first sample and says ``agent_ready``;
2. the mission clock starts at the ground station's ``mission_start_wall`` (heartbeats): the
   flight's start condition ``ground station`` lets the mission clock start on the streamer
   tick nearest to it (so within Ts/2 plus one poll of it; the error is logged as
   ``mission_start_error``). Its clock skew against the station (receive minus send wall time
   of the heartbeats) is logged every ``skew_period`` s (``clock_skew``);
3. splices (``splice_from`` set) are flown from their time on (:meth:`Flight.splice`) and
   acknowledged, refusals with their reason;
4. it publishes its status from its own telemetry at 1/Ts and its flight's events;
5. :class:`executor.agent.guard.Guard` keeps the separation from the neighbours' statuses and
   applies the mission's ``on_ground_link_loss`` policy.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from executor.agent import protocol as proto
from executor.agent.auth import (
    AGENT_EVENT,
    HEARTBEAT,
    PLAN,
    REASONS,
    SIGNATURE_FIELD,
    STATUS,
    SessionKey,
    Signer,
    Verifier,
    event_fields,
    status_fields,
    status_stream,
)
from executor.agent.guard import Guard, GuardOptions
from executor.bus.bus import Bus, status_from_state
from executor.bus.messages import (
    GROUND_HEARTBEAT,
    PLAN_ACK,
    BusEvent,
    BusMessageError,
    GroundHeartbeat,
    PlanAck,
    TrajectoryMessage,
    VehicleStatus,
)
from executor.flight.flight import Flight, FlightEvent, FlightOptions, FlightResult
from planning.mission import Mission
from planning.trajectory import Plan, VehicleTrajectory

log = logging.getLogger(__name__)


@dataclass
class AgentOptions:
    """Knobs of an agent (times in vehicle seconds unless said)."""

    speedup: float = 1.0
    plan_timeout: float = 120.0  # wall s to wait for the first plan
    skew_period: float = 5.0  # s between clock_skew events
    auth_max_age: float = 30.0  # wall s: a signed message older (or newer) is refused
    auth_report_every: float = 5.0  # wall s between auth_refused events of one reason
    guard: GuardOptions | None = None
    flight: FlightOptions | None = None
    # the vehicle's MAVLink stream forwarded to ground control stations (vehicles.gcs), as a
    # companion computer's router does; a GCS may command it only with gcs_control
    gcs_urls: tuple[str, ...] = ()
    gcs_control: bool = False


class Agent:
    """One vehicle's agent: ``Agent(mission, vid, url, bus, session).run()``."""

    def __init__(self, mission: Mission, vehicle_id: str, autopilot_url: str, bus: Bus, *,
                 ground_station: str | None = None, log_path: str | Path | None = None,
                 options: AgentOptions | None = None, signing: Any = None,
                 session_key: SessionKey | None = None) -> None:
        self.mission = mission
        self.vid = vehicle_id
        self.vehicle = mission.vehicle(vehicle_id)
        self.url = autopilot_url
        self.bus = bus
        self.session = bus.session_id
        self.ground_station = ground_station
        self.log_path = log_path
        self.options = o = options or AgentOptions()
        self.digest = proto.mission_digest(mission)
        self.ts = mission.ts
        self.flight: Flight | None = None
        self.plan_version = 0
        self.reference: VehicleTrajectory | None = None  # the plan flown (without holds)
        self.heartbeat: GroundHeartbeat | None = None
        self.heartbeat_wall = math.nan  # time.monotonic() of the last heartbeat
        self.skew = proto.SkewMeter()
        self._lock = threading.Lock()
        self._initial = threading.Event()
        self._pending: list[TrajectoryMessage] = []  # splices before the flight exists
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._ready_at = -math.inf
        self._start_target: float | None = None
        self.signing = signing
        # with a session key: only what the ground station signed (executor.agent.auth), and
        # neighbours' statuses only as their agents signed them; its own statuses and events
        # (the plan acks among them) signed, each stream signed and published under one lock
        self.verifier = Verifier(session_key, max_age=o.auth_max_age)
        self.signer = Signer(session_key) if session_key is not None else None
        self._event_lock = threading.Lock()
        self._auth_reported: dict[str, float] = {}
        self.guard = Guard(self, o.guard or GuardOptions())

    # ---- bus input -------------------------------------------------------------------------
    def subscribe(self) -> None:
        b = self.bus
        b.subscribe_plans(self._on_plan, vehicle=self.vid, session=self.session,
                          station=self.ground_station)
        b.subscribe_events(self._on_fleet_event, vehicle=proto.FLEET_KEY, session=self.session,
                           station=self.ground_station)
        b.subscribe_status(self._on_status, session=self.session)

    def _on_status(self, st: VehicleStatus) -> None:
        if st.vehicle != self.vid and st.station == proto.agent_station(st.vehicle) and \
                self._authentic(status_stream(st.vehicle), STATUS, status_fields(st),
                                st.signature, st):
            self.guard.on_neighbour(st)

    def _on_fleet_event(self, ev: BusEvent) -> None:
        if ev.kind != GROUND_HEARTBEAT:
            return
        if not self._authentic(HEARTBEAT, HEARTBEAT, event_fields(ev),
                               ev.data.get("signature"), ev):
            return
        try:
            hb = GroundHeartbeat.from_dict(ev.data)
        except BusMessageError as exc:
            log.warning("agent %s: bad heartbeat: %s", self.vid, exc)
            return
        self.skew.add(time.time(), hb.sent_wall)
        with self._lock:
            self.heartbeat = hb
            self.heartbeat_wall = time.monotonic()
        self.guard.on_heartbeat(hb)

    def _ack(self, version: int, accepted: bool, reason: str = "",
             from_k: int | None = None) -> None:
        ack = PlanAck(plan_version=version, accepted=accepted, reason=reason, from_k=from_k)
        self.publish_event(PLAN_ACK, f"{self.vid}: plan {version} "
                           + ("accepted" if accepted else f"refused: {reason}"),
                           ack.to_dict(), severity="info" if accepted else "warning")

    def _on_plan(self, msg: TrajectoryMessage) -> None:
        if msg.mission_digest is None:
            return  # a plan published for dashboards (the monitor's), not one to fly
        if not self._authentic(f"plan/{self.vid}", PLAN, msg.to_dict(), msg.signature, msg):
            return
        if msg.mission_digest != self.digest:
            self._ack(msg.plan_version, False, f"planned for another mission (digest "
                      f"{msg.mission_digest}, this vehicle's {self.digest})")
            return
        with self._lock:
            if msg.splice_from is None:
                if self._initial.is_set():
                    # the ground station resends until acknowledged (or after a restart)
                    same = msg.plan_version <= self.plan_version
                    self._ack(msg.plan_version, same, "" if same else
                              "an initial plan while flying another: send a splice")
                    return
                self.reference = msg.to_trajectory()
                self.plan_version = msg.plan_version
                self._initial.set()
                self._ack(msg.plan_version, True)
                return
            if self.flight is None or not self._mission_started():
                self._ack(msg.plan_version, False, "the mission clock has not started")
                return
            if msg.plan_version <= self.plan_version:
                self._ack(msg.plan_version, True, "already flying it")
                return
        self.splice(msg)

    def _authentic(self, stream: str, kind: str, fields: dict[str, Any],
                   signature: Any, msg: Any) -> bool:
        """Whether a plan or heartbeat passes the session key (always without one); a refusal
        is logged and counted, and reported (``auth_refused``) at most every
        ``auth_report_every`` s per reason, with the counts so far."""
        reason = self.verifier.check(stream, kind, fields,
                                     signature if isinstance(signature, str) else None)
        if reason is None:
            return True
        why = reason.split(":")[0]
        log.warning("agent %s: refused a %s from %s (seq %s): %s", self.vid, kind,
                    getattr(msg, "station", "?"), getattr(msg, "seq", "?"), reason)
        now = time.monotonic()
        if now - self._auth_reported.get(why, -math.inf) >= self.options.auth_report_every:
            self._auth_reported[why] = now
            self.event("auth_refused", f"{self.vid}: refused a {kind} "
                       f"(station {getattr(msg, 'station', '?')!r}): {reason}",
                       level="warning", what=kind, reason=why, detail=reason,
                       counts=self.verifier.summary())
        return False

    def _mission_started(self) -> bool:
        f = self.flight
        return f is not None and f.streamer is not None and f.streamer.mission_start is not None

    def splice(self, msg: TrajectoryMessage) -> None:
        """Fly the ground station's splice from ``msg.splice_from`` on; acknowledge it."""
        f = self.flight
        assert f is not None and msg.splice_from is not None
        traj = msg.to_trajectory()
        try:
            k = f.splice(self.vid, traj, float(msg.splice_from))
        except (ValueError, KeyError) as exc:
            self._ack(msg.plan_version, False, str(exc))
            return
        with self._lock:
            self.reference = merge(self.reference, traj, k * self.ts)
            self.plan_version = msg.plan_version
        self.guard.on_splice()
        f.event("agent_splice", f"{self.vid}: flying plan {msg.plan_version} from "
                f"t={k * self.ts:.2f} s ({msg.reason})", vehicle=self.vid,
                plan_version=msg.plan_version, from_k=k, splice_from=float(msg.splice_from),
                reason=msg.reason)
        self._ack(msg.plan_version, True, from_k=k)

    # ---- bus output ------------------------------------------------------------------------
    def publish_event(self, kind: str, message: str, data: dict[str, Any] | None = None, *,
                      severity: str = "info") -> None:
        t = self.mission_time()
        b = self.bus
        ev = BusEvent(vehicle=self.vid, kind=kind, message=message, severity=severity,
                      data=dict(data or {}), t_mission=t if math.isfinite(t) else None,
                      mission=b.mission, station=b.station, session=b.session_id)
        try:
            with self._event_lock:
                if self.signer is not None:
                    ev.data[SIGNATURE_FIELD] = self.signer.sign(AGENT_EVENT, event_fields(ev))
                b.publish_event(ev)
        except Exception as exc:  # noqa: BLE001 - the bus never stops the flight
            log.debug("agent %s: cannot publish %s: %s", self.vid, kind, exc)

    def event(self, kind: str, text: str, *, level: str = "info", **fields: Any) -> None:
        """An agent event: in the flight log and on the bus (the flight's event callback
        publishes it; before the flight exists it is published directly)."""
        f = self.flight
        if f is not None:
            f.event(kind, text, level=level, vehicle=self.vid, **fields)
        else:
            log.info("%s", text)
            self.publish_event(kind, text, fields, severity=_severity(level))

    def _on_flight_event(self, ev: FlightEvent) -> None:
        self.publish_event(ev.kind, ev.text, dict(ev.fields), severity=_severity(ev.level))

    def mission_time(self) -> float:
        f = self.flight
        return math.nan if f is None else f.mission_time()

    def _status_loop(self) -> None:
        """Publish the vehicle's status at 1/Ts (vehicle time) from its own telemetry; t_mission
        is the time of the position sample (as the ground station's monitor does)."""
        period = self.ts / self.options.speedup
        next_at = time.monotonic()
        while not self._stop.is_set():
            f = self.flight
            if f is not None and self.vid in f.drivers:
                st = f.drivers[self.vid].state()
                t_sample: float | None = None
                s = f.streamer
                if s is not None and s.mission_start is not None and \
                        math.isfinite(st.position_time):
                    t_sample = st.position_time - s.clock_of(s.mission_start)
                try:
                    self.bus.publish_status(self._signed(status_from_state(
                        st, t_mission=t_sample, plan_version=self.plan_version)))
                except Exception as exc:  # noqa: BLE001
                    log.debug("agent %s: status: %s", self.vid, exc)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -period:
                next_at = time.monotonic()
            self._stop.wait(max(0.0, delay))

    def _signed(self, status: VehicleStatus) -> VehicleStatus:
        """``status`` stamped as the bus will (mission, station, session, wall time) and
        signed with the session key (as it is without one)."""
        if self.signer is None:
            return status
        b = self.bus
        status.mission, status.station, status.session = b.mission, b.station, b.session_id
        if status.wall_time is None:
            status.wall_time = time.time()
        status.signature = self.signer.sign(STATUS, status_fields(status))
        return status

    def _auth_summary(self, bus_only: bool = False) -> None:
        """``auth_summary``: the session key's counts (accepted, refused by reason), in the
        flight log and on the bus (``bus_only``: on the bus, the flight's log being closed)."""
        key = self.verifier.key
        if key is None:
            return
        counts = self.verifier.summary()
        text = (f"{self.vid}: session key {key.key_id}: {counts['accepted']} signed messages "
                f"accepted, {sum(counts[r] for r in REASONS)} refused")
        if bus_only:
            self.publish_event("auth_summary", text, dict(counts))
        else:
            self.event("auth_summary", text, **counts)

    def _skew_loop(self) -> None:
        logged = math.nan
        while not self._stop.wait(self.options.skew_period / self.options.speedup):
            self._auth_summary()
            summary = self.skew.summary()
            lat = sorted(self.guard.take_latencies())
            if lat:
                p50, p99 = lat[len(lat) // 2], lat[min(len(lat) - 1, int(0.99 * len(lat)))]
                self.event("status_latency", f"{self.vid}: neighbours' statuses "
                           f"p50 {p50 * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms ({len(lat)})",
                           p50_s=p50, p99_s=p99, samples=len(lat), max_s=lat[-1])
            if summary is not None and self.heartbeat_wall != logged:  # new heartbeats only
                logged = self.heartbeat_wall
                self.event("clock_skew", f"{self.vid}: clock skew against the ground station "
                           f"{1e3 * summary['min_s']:+.1f} ms (min), "
                           f"{1e3 * summary['median_s']:+.1f} ms (median)", **summary)

    # ---- the mission clock ------------------------------------------------------------------
    def _start_check(self) -> tuple[bool, str]:
        """Start condition ``ground station``: the mission clock starts at the streamer tick
        nearest to the ground station's mission start (module docstring)."""
        f = self.flight
        assert f is not None and f.streamer is not None
        now = time.monotonic()
        if now - self._ready_at > 1.0:  # said again every second until the start
            self._ready_at = now
            self.publish_event(proto.READY, f"{self.vid}: at its first sample",
                               {"plan_version": self.plan_version})
        with self._lock:
            hb = self.heartbeat
        if hb is None or hb.mission_start_wall is None:
            return False, "the mission start from the ground station"
        clock = f.clock
        target = clock.now() + (hb.mission_start_wall - time.time()) * clock.speedup
        s = f.streamer
        j0 = s.next_tick() + 2
        if s.clock_of(j0) >= target - 0.5 * self.ts:
            self._start_target = target
            return True, f"mission start {hb.mission_start_wall:.3f} (Unix)"
        return False, f"the mission start in {max(0.0, target - clock.now()):.1f} s"

    def _on_mission_start(self, ev: FlightEvent) -> None:
        if ev.kind == "mission_start" and self._start_target is not None and \
                self.flight is not None:
            err = float(ev.fields.get("clock_offset", math.nan)) - self._start_target
            self.flight.event("mission_start_error", f"{self.vid}: mission clock started "
                              f"{err * 1e3:+.0f} ms (vehicle time) from the ground "
                              "station's start", vehicle=self.vid, error=err)

    # ---- the whole agent --------------------------------------------------------------------
    def wait_for_plan(self) -> bool:
        """Block until the initial plan came (False: stopped, or ``plan_timeout`` wall s
        without a plan since the start or the ground station's last heartbeat: a station
        that heartbeats is alive, preparing its solvers before it sends the plans)."""
        t0 = time.monotonic()
        while not self._initial.wait(0.1):
            last = self.heartbeat_wall if math.isfinite(self.heartbeat_wall) else t0
            if self._stop.is_set() or time.monotonic() - max(t0, last) > \
                    self.options.plan_timeout:
                return False
        return True

    def make_flight(self) -> Flight:
        """The flight of this one vehicle over its local link, with the agent's hooks."""
        assert self.reference is not None
        # its own part of the mission: its vehicle, the workspace, the obstacles; the tasks are
        # the fleet's (judged in the ground station's log), so its log is judged on its
        # workspace, obstacle and home-hold specifications and its tracking
        one = self.mission.model_copy(update={"vehicles": (self.vehicle,), "targets": (),
                                              "blades": ()})
        plan = Plan(mission=one, trajectories={self.vid: self.reference}, feasible=True)
        fo = self.options.flight or FlightOptions()
        fo.speedup = self.options.speedup
        # the mission clock is the fleet's, started at the ground station's mission start:
        # paced by this one vehicle's clock (executor.flight.pace) it would drift from the
        # station's and the other agents', and the station's splices land off their tick
        fo.follow_vehicle_clock = False
        f = Flight(plan, urls={self.vid: self.url}, options=fo, log_path=self.log_path,
                   signing={self.vid: self.signing}, gcs_urls=self.options.gcs_urls,
                   gcs_control=self.options.gcs_control)
        f.add_start_condition("ground station", self._start_check)
        f.add_event_callback(self._on_flight_event)
        f.add_event_callback(self._on_mission_start)
        f.add_tick_callback(self.guard.on_tick)
        if f.log is not None:
            f.log.meta(agent=True, vehicle=self.vid, session=self.session,
                       station=self.bus.station, ground_station=self.ground_station,
                       mission_digest=self.digest)
        return f

    def start_threads(self) -> None:
        for name, target in (("agent-status", self._status_loop),
                             ("agent-skew", self._skew_loop),
                             ("agent-guard", self.guard.run)):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def run(self) -> FlightResult | None:
        """Subscribe, wait for the plan, fly it; None when no plan came."""
        self.subscribe()
        if not self.wait_for_plan():
            return None
        f = self.flight = self.make_flight()
        self.start_threads()
        try:
            result = f.run()
        finally:
            self._auth_summary(bus_only=True)
            on_ground = self._on_ground()
            self.publish_event(proto.DONE, f"{self.vid}: flight over"
                               + (", on the ground" if on_ground else ", NOT on the ground"),
                               {"on_ground": on_ground})
            self.stop()
            f.close()
        return result

    def _on_ground(self) -> bool:
        f = self.flight
        if f is None or self.vid not in f.drivers:
            return False
        st = f.drivers[self.vid].state()
        return bool(st.on_ground and not st.armed)

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()


def merge(old: VehicleTrajectory | None, new: VehicleTrajectory, t_s: float
          ) -> VehicleTrajectory:
    """``old`` before ``t_s``, ``new`` from ``t_s`` on (what :meth:`Flight.splice` flies)."""
    if old is None:
        return new
    import numpy as np

    keep = old.t < t_s - 1e-9
    take = new.t >= t_s - 1e-9
    return VehicleTrajectory(new.vehicle_id, np.concatenate([old.t[keep], new.t[take]]),
                             np.vstack([old.p[keep], new.p[take]]),
                             np.vstack([old.v[keep], new.v[take]]),
                             np.vstack([old.a[keep], new.a[take]]),
                             np.concatenate([old.yaw[keep], new.yaw[take]]))


def _severity(level: str) -> str:
    return level if level in ("info", "warning", "error", "critical") else "info"
