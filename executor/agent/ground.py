"""The ground station in agent mode (``executor fly plan.mcap --agents``): it streams nothing
itself; its onboard agents (:mod:`executor.agent.agent`) fly, and it

1. sends each agent its trajectory (``stlfleet.plan/1`` with ``mission_digest``; resent every
   ``resend`` s until the agent acknowledges it);
2. sends ``ground_heartbeat`` every ``heartbeat`` s (wall), which carries, once every agent
   said ``agent_ready`` (at its first sample) and every start condition holds (the replanner's
   solvers), the mission start: ``mission_start_wall`` = now + ``start_lead``;
3. shows and logs the agents' statuses and events: its flight log has each vehicle's states
   (``/vehicles/<id>/state`` from the statuses, at the sample's mission time), the plan and the
   events, so ``executor analyze`` judges it like any flight log;
4. stands in for the flight of :mod:`executor.monitor` (the same replanning and attrition as
   today): ticks at 1/Ts with the vehicles' states from the bus; :meth:`splice` sends a splice
   and waits up to ``ack_timeout`` for its acknowledgement (a refusal is a ``ValueError``, as
   from :meth:`executor.flight.flight.Flight.splice`);
5. ends when every agent said ``agent_done``, or ``end_timeout`` s after the mission's end.

A ground station started again with the same session id takes the agents back: they fly on,
it adopts the mission start from their statuses (the first status with a mission time sets the
clock) and sends only splices from then on.
"""

from __future__ import annotations

import logging
import math
import secrets
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from executor.agent import protocol as proto
from executor.agent.auth import (
    AGENT_EVENT,
    HEARTBEAT,
    PLAN,
    REASONS,
    SIGNATURE_FIELD,
    STATUS,
    Refusals,
    SessionKey,
    Signer,
    event_fields,
    events_stream,
    status_fields,
    status_stream,
)
from executor.bus.bus import Bus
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
from executor.flight.clock import Clock
from executor.flight.control import Expectation
from executor.flight.events import FlightEvent, Tick
from executor.flight.options import FlightResult
from executor.log.flightlog import FlightLogWriter
from planning.trajectory import Plan, VehicleTrajectory
from vehicles.link import realtime_thread
from vehicles.state import Attitude, LandedState, VehicleState

log = logging.getLogger(__name__)


@dataclass
class GroundOptions:
    speedup: float = 1.0
    heartbeat: float = 0.1  # wall s between heartbeats
    resend: float = 0.5  # wall s between resends of an unacknowledged plan
    start_lead: float = 0.5  # wall s from the announcement to mission time 0
    ack_timeout: float = 0.3  # wall s a splice waits for its acknowledgement
    ready_timeout: float = 180.0  # wall s for every agent to be ready
    end_timeout: float = 60.0  # vehicle s after the mission's end for the agents' done
    resume: bool = False  # take over a mission under way (a restarted station)
    # send the plans only once every start condition holds (the replanner's solvers): the
    # vehicles take off when the ground can supervise them, and the time from arming to
    # mission time 0 is the vehicles' own (takeoff, transit, the slowest arrival, start_lead)
    plans_after_start_conditions: bool = True


class GroundStation:
    """The agent-mode ground station; also the flight the monitor attaches to."""

    def __init__(self, plan: Plan, bus: Bus, *, log_path: str | Path | None = None,
                 options: GroundOptions | None = None,
                 notify: Callable[[FlightEvent], None] | None = None,
                 session_key: SessionKey | None = None) -> None:
        self.plan = plan
        self.mission = plan.mission
        self.bus = bus
        self.options = o = options or GroundOptions()
        self.clock = Clock(o.speedup)
        self.ts = self.mission.ts
        self.flight_id = bus.session_id
        self.boot = secrets.token_hex(4)
        self.digest = proto.mission_digest(self.mission)
        self.vids = list(self.mission.vehicle_ids)
        self.drivers: dict[str, Any] = {}  # no MAVLink links here
        self.lost: dict[str, str] = {}
        self.events: list[FlightEvent] = []
        self.notify = notify
        self.log = FlightLogWriter(log_path) if log_path else None
        if self.log is not None:
            self.log.mission_time = self.clock.now
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._tick_cbs: list[Callable[[Tick], None]] = []
        self._event_cbs: list[Callable[[FlightEvent], None]] = []
        self._start_conditions: dict[str, Callable[[], tuple[bool, str]]] = {}
        self.version = 1
        self.versions = dict.fromkeys(self.vids, 1)
        self.acked: dict[str, int] = {}
        self.acks: dict[tuple[str, int], PlanAck] = {}
        self._ack_cv = threading.Condition(self._lock)
        self.ready: set[str] = set()
        self.done: dict[str, bool] = {}
        self.statuses: dict[str, VehicleStatus] = {}
        self._state_t: dict[str, float] = {}  # vehicle -> t of the last state logged
        self.status_count = 0
        self.mission_start_wall: float | None = None
        self.mission_offset = math.nan  # this clock at mission time 0
        self._aborting = False
        self.land_requested = False  # every agent is asked to land (heartbeat ``land``)
        self._threads: list[threading.Thread] = []
        # with a session key every plan, splice and heartbeat is signed (executor.agent.auth);
        # signed and published under one lock per stream: the counters go out in order
        self.signer = Signer(session_key) if session_key is not None else None
        self._plan_lock = threading.Lock()
        # and the agents' statuses and events (plan acks) are taken only as they signed them
        self.refusals = Refusals(session_key, lambda kind, why, detail, counts: self.event(
            "auth_refused", f"refused a {kind} on the bus: {detail}", level="warning",
            what=kind, reason=why, detail=detail, counts=counts))

    # ---- the flight interface the monitor uses ----------------------------------------------
    def add_tick_callback(self, cb: Callable[[Tick], None]) -> None:
        self._tick_cbs.append(cb)

    def add_event_callback(self, cb: Callable[[FlightEvent], None]) -> None:
        self._event_cbs.append(cb)

    def add_start_condition(self, name: str, check: Callable[[], tuple[bool, str]]) -> None:
        self._start_conditions[name] = check

    def mission_time(self) -> float:
        off = self.mission_offset
        return self.clock.now() - off if math.isfinite(off) else math.nan

    @property
    def aborting(self) -> bool:
        return self._aborting

    def expectation(self, vid: str) -> Expectation:
        """Offboard (the agent flies the plan) during the mission for a vehicle not lost and
        not done; none otherwise."""
        t = self.mission_time()
        flying = math.isfinite(t) and 0.0 <= t <= self.mission.horizon and \
            vid not in self.lost and vid not in self.done
        return Expectation("offboard" if flying else "none", None, 0.0, "agent")

    def expected_mode(self, vid: str) -> str | None:
        return None  # the agent knows its autopilot's mode; it reports leaving it

    def event(self, kind: str, text: str, *, level: str = "info", vehicle: str | None = None,
              **fields: Any) -> FlightEvent:
        ev = FlightEvent(self.clock.now(), kind, text, level, vehicle, fields)
        with self._lock:
            self.events.append(ev)
        if self.log is not None:
            self.log.event(kind, text, level=level, vehicle=vehicle, t_mission=ev.t, **fields)
        log.log(logging.WARNING if level in ("warning", "error") else logging.INFO, "%s", text,
                extra={"stlfleet_event": self.notify is not None})
        if self.notify is not None:
            self.notify(ev)
        for cb in list(self._event_cbs):
            try:
                cb(ev)
            except Exception:  # noqa: BLE001
                log.exception("event callback failed")
        return ev

    _event = event

    def _log_only(self, kind: str, text: str, *, vehicle: str | None = None,
                  **fields: Any) -> None:
        """An event in the flight log only (no operator line, no callbacks)."""
        if self.log is not None:
            self.log.event(kind, text, level="info", vehicle=vehicle,
                           t_mission=self.clock.now(), **fields)

    def release(self, vid: str, why: str, kind: str = "vehicle_lost") -> None:
        if vid not in self.lost:
            self.lost[vid] = why
            self.event(kind, f"{vid}: {why}", level="error", vehicle=vid)

    def _release(self, vid: str, why: str, kind: str = "vehicle_lost") -> None:
        self.release(vid, why, kind)

    def splice(self, vid: str, trajectory: VehicleTrajectory, from_time: float) -> int:
        """Send a splice from mission time ``from_time``; wait ``ack_timeout`` for the
        agent's answer: its first mission tick, ValueError with its reason if refused (no
        answer in time: the tick asked for, the ack is logged when it comes)."""
        if self._aborting:
            raise ValueError("the ground station is ending")
        with self._lock:
            self.version += 1
            version = self.versions[vid] = self.version
        self._send(vid, trajectory, version, "replan", splice_from=from_time)
        deadline = time.monotonic() + self.options.ack_timeout
        with self._ack_cv:
            while (vid, version) not in self.acks:
                left = deadline - time.monotonic()
                if left <= 0:
                    return int(math.ceil(from_time / self.ts - 1e-9))
                self._ack_cv.wait(left)
            ack = self.acks[(vid, version)]
        if not ack.accepted:
            raise ValueError(f"{vid}: agent refused the splice: {ack.reason}")
        return int(ack.from_k) if ack.from_k is not None else \
            int(math.ceil(from_time / self.ts - 1e-9))

    # ---- bus ------------------------------------------------------------------------------
    def _send(self, vid: str, traj: VehicleTrajectory, version: int, reason: str,
              splice_from: float | None = None) -> None:
        msg = TrajectoryMessage.from_trajectory(traj, plan_version=version, reason=reason,
                                                t_mission=_finite(self.mission_time()))
        msg.splice_from = splice_from
        msg.mission_digest = self.digest
        b = self.bus
        msg.mission, msg.station, msg.session = b.mission, b.station, b.session_id
        with self._plan_lock:
            if self.signer is not None:
                msg.signature = self.signer.sign(PLAN, msg.to_dict())
            b.publish_plan(msg)

    def _on_status(self, st: VehicleStatus) -> None:
        if st.vehicle not in self.versions or st.station != proto.agent_station(st.vehicle) \
                or not self.refusals.passes(status_stream(st.vehicle), STATUS,
                                            status_fields(st), st.signature):
            return
        with self._lock:
            self.statuses[st.vehicle] = st
            self.status_count += 1
            if st.plan_version > self.version:  # a restarted station: go on counting
                self.version = st.plan_version
                self.versions[st.vehicle] = st.plan_version
        if st.t_mission is not None and not math.isfinite(self.mission_offset) and \
                st.wall_time is not None:
            # a restarted station: mission time 0 from the agent's sample
            t0_wall = st.wall_time - st.t_mission / self.options.speedup
            self._set_start(t0_wall, adopted=True)
        if self.log is not None and all(math.isfinite(c) for c in st.position):
            off = self.mission_offset
            t = off + st.t_mission if st.t_mission is not None and math.isfinite(off) \
                else self.clock.now()
            with self._lock:
                # a status stamped before the last one logged (it came late, or was stamped on
                # the station's clock just before the mission clock took over) is stale: a
                # flight log's channel never runs backwards
                if t < self._state_t.get(st.vehicle, -math.inf):
                    return
                self._state_t[st.vehicle] = t
                self.log.write_json(f"/vehicles/{st.vehicle}/state", "stlfleet.VehicleState",
                                    _state_payload(st, t))

    def _on_event(self, ev: BusEvent) -> None:
        vid = ev.vehicle
        if vid not in self.versions or ev.station != proto.agent_station(vid) or \
                not self.refusals.passes(events_stream(vid), AGENT_EVENT, event_fields(ev),
                                         ev.data.get(SIGNATURE_FIELD)):
            return
        if ev.kind == PLAN_ACK:
            try:
                ack = PlanAck.from_dict(ev.data)
            except BusMessageError as exc:
                log.warning("ground: bad ack from %s: %s", vid, exc)
                return
            with self._ack_cv:
                self.acks[(vid, ack.plan_version)] = ack
                if ack.accepted:
                    self.acked[vid] = max(self.acked.get(vid, 0), ack.plan_version)
                self._ack_cv.notify_all()
            if not ack.accepted:
                self.event("plan_refused", ev.message, level="warning", vehicle=vid,
                           plan_version=ack.plan_version, reason=ack.reason)
            else:  # (logged, not shown: the replan event says it to the operator)
                self._log_only("plan_acked", ev.message, vehicle=vid,
                               plan_version=ack.plan_version, from_k=ack.from_k,
                               reason=ack.reason, agent_t=ev.t_mission)
            return
        if ev.kind == proto.READY:
            with self._lock:
                new = vid not in self.ready
                self.ready.add(vid)
            if new:
                self.event("agent_ready", ev.message, vehicle=vid)
            return
        if ev.kind == proto.DONE:
            self.done[vid] = bool(ev.data.get("on_ground"))
        level = ev.severity if ev.severity in ("info", "warning", "error") else "error"
        # the agent's own events, in this log under the agent's name
        self.event(f"agent.{ev.kind}", f"[{vid}] {ev.message}", level=level, vehicle=vid,
                   agent_t=ev.t_mission, **{k: v for k, v in ev.data.items()
                                             if k not in ("kind", "text", "level", "vehicle")})

    def _heartbeats(self) -> None:
        """The agents' link: a short burst every ``heartbeat`` s, on a real-time thread where
        the system allows it (the monitor's solver preparation shares this process)."""
        realtime_thread(8)
        period = self.options.heartbeat
        while not self._stop.wait(period):
            try:
                self.bus.publish_event(self.heartbeat_event())
            except Exception as exc:  # noqa: BLE001
                log.debug("ground: heartbeat: %s", exc)

    def heartbeat_event(self) -> BusEvent:
        """The ``ground_heartbeat`` to send now (signed with a session key)."""
        return heartbeat_event(self.bus, GroundHeartbeat(
            sent_wall=time.time(), speedup=self.options.speedup,
            mission_start_wall=self.mission_start_wall, plan_versions=dict(self.versions),
            boot=self.boot, land=self.land_requested), self.signer)

    def _ticks(self) -> None:
        """1/Ts (vehicle time): the vehicles' states from the bus to the tick callbacks."""
        period = self.ts / self.options.speedup
        j = 0
        w0 = time.monotonic()
        while not self._stop.is_set():
            delay = w0 + j * period - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -period:
                j += int(-delay // period)
                continue
            j += 1
            t = self.mission_time()
            k = int(round(t / self.ts)) if math.isfinite(t) else None
            with self._lock:
                states = {vid: _state(st, self.mission_offset)
                          for vid, st in self.statuses.items()}
            tick = Tick(j, k, t, self.clock.now(), states, {},
                        frozenset(v for v in self.vids if v not in self.lost),
                        mission_offset=self.mission_offset)
            for cb in list(self._tick_cbs):
                try:
                    cb(tick)
                except Exception:  # noqa: BLE001
                    log.exception("tick callback failed")

    # ---- the mission ----------------------------------------------------------------------
    def _set_start(self, start_wall: float, adopted: bool = False) -> None:
        with self._lock:
            if self.mission_start_wall is not None:
                return
            self.mission_start_wall = start_wall
            self.mission_offset = self.clock.now() + (start_wall - time.time()) * \
                self.options.speedup
        self.event("mission_start", ("mission clock taken over from the agents" if adopted
                                     else "mission clock announced to the agents")
                   + f": T = {self.mission.horizon:.2f} s", clock_offset=self.mission_offset,
                   ts=self.ts, start_tick=0, start_wall=start_wall, adopted=adopted)

    def _wait(self, cond: Callable[[], bool], timeout: float, what: str) -> bool:
        deadline = time.monotonic() + timeout
        while not cond():
            if self._stop.is_set() or time.monotonic() > deadline:
                self.event("timeout", f"gave up waiting for {what}", level="error")
                return False
            time.sleep(0.02)
        return True

    def _conditions_hold(self) -> bool:
        return conditions_hold(self._start_conditions)

    def _start_ready(self) -> bool:
        return self._conditions_hold() and self.ready >= set(self.vids) - set(self.lost)

    def run(self) -> FlightResult:
        """Fly the plan through the agents (module docstring); the result as a flight's."""
        o = self.options
        result = FlightResult(ok=False, stage="agents",
                              log_path=self.log.path if self.log else None)
        if self.log is not None:
            self.log.meta(mission=self.mission.name, vehicles=self.vids,
                          flight_id=self.flight_id, ts=self.ts, speedup=o.speedup,
                          start_time_ns=time.time_ns(), agents=True, station=self.bus.station,
                          autopilots={v.id: v.autopilot for v in self.mission.vehicles})
            self.log.plan(self.plan)
        b = self.bus
        b.subscribe_status(self._on_status, session=self.bus.session_id)
        b.subscribe_events(self._on_event, session=self.bus.session_id)
        for name, target in (("ground-heartbeat", self._heartbeats),
                             ("ground-ticks", self._ticks)):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        key = self.signer.key.key_id if self.signer is not None else None
        self.event("bus", f"agent mode: station {b.station}, session {b.session_id}, "
                   + (f"plans signed with session key {key}" if key else "plans unsigned"),
                   station=b.station, session_id=b.session_id, session_key=key)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(0.005)  # as the flight does: no thread waits long for the GIL
        try:
            self._fly(result)
        except KeyboardInterrupt:  # Ctrl-C: every agent lands (a second one: exit now)
            result.interrupted = 1
            self.land_all("operator interrupt")
        finally:
            sys.setswitchinterval(old_switch)
            self._aborting = True
            auth_summary(self)
            result.lost = sorted(self.lost)
            result.mission_started = math.isfinite(self.mission_offset)
            result.airborne = [v for v in self.vids if not self.done.get(v, False)]
        return result

    def _fly(self, result: FlightResult) -> None:
        o = self.options
        t_start = time.monotonic()

        def adopted() -> bool:  # the agents fly a mission already: take it over
            return self.mission_start_wall is not None

        if not o.resume:
            result.stage = "start conditions"
            if o.plans_after_start_conditions and self._start_conditions and not self._wait(
                    lambda: adopted() or self._conditions_hold(), o.ready_timeout,
                    "the start conditions (" + ", ".join(self._start_conditions) + ")"):
                result.problems.append("the ground station is not ready to supervise: "
                                       + ", ".join(self._start_conditions))
                return
            result.stage = "plans"
            t_start = time.monotonic()
            last_sent = -math.inf
            while not all(self.acked.get(v, 0) >= 1 for v in self.vids) and not adopted():
                if self._stop.is_set():
                    return
                if time.monotonic() - last_sent > o.resend:
                    last_sent = time.monotonic()
                    for vid in self.vids:
                        if self.acked.get(vid, 0) < 1:
                            self._send(vid, self.plan.trajectories[vid], 1, "initial")
                if time.monotonic() > t_start + o.ready_timeout:
                    result.problems.append("no acknowledgement from " + ", ".join(
                        v for v in self.vids if self.acked.get(v, 0) < 1))
                    return
                time.sleep(0.02)
            if not adopted():
                self.event("plans_acked", "every agent has its plan")
            result.stage = "ready"
            if not self._wait(lambda: adopted() or self._start_ready() or bool(self.done),
                              o.ready_timeout, "every agent at its first sample") \
                    or (self.done and not adopted()):
                ended = sorted(self.done)
                result.problems.append("the mission cannot start: " + (
                    f"{', '.join(ended)} ended before it" if ended else "not ready: " + ", ".join(
                        sorted(set(self.vids) - self.ready))))
                self.land_all("the mission cannot start")
                return
            self._set_start(time.time() + o.start_lead)  # (no-op once adopted)
        elif not self._wait(adopted, o.ready_timeout, "a status of the mission under way"):
            result.problems.append("no agent flies a mission of this session")
            return
        result.stage = "mission"
        end = self.mission.horizon
        self._wait(lambda: math.isfinite(self.mission_time()) and self.mission_time() > end,
                   (end + 30.0) / o.speedup + o.ready_timeout, "the mission's end")
        self.event("mission_end", "trajectories done")
        result.stage = "landing"
        self._wait(lambda: set(self.done) >= set(self.vids), o.end_timeout / o.speedup,
                   "every agent's end")
        result.stage = "done"
        result.ok = not self.lost and all(self.done.get(v, False) for v in self.vids)

    def land_all(self, why: str) -> None:
        """Ask every agent to land now (heartbeat ``land``) and wait up to ``end_timeout``
        for their ends."""
        self.land_requested = True
        self.event("land_all", f"asking every agent to land: {why}", level="warning")
        self._wait(lambda: set(self.done) >= set(self.vids) - set(self.lost),
                   self.options.end_timeout / self.options.speedup, "every agent's end")

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        if self.log is not None:
            self.log.close()


def auth_summary(gs: GroundStation) -> None:
    """``auth_summary``: the agents' signed statuses and events accepted and refused."""
    v = gs.refusals.verifier
    if v.key is None:
        return
    counts = v.summary()
    gs.event("auth_summary", f"session key {v.key.key_id}: {counts['accepted']} signed agent "
             f"messages accepted, {sum(counts[r] for r in REASONS)} refused", **counts)


def conditions_hold(conditions: dict[str, Callable[[], tuple[bool, str]]]) -> bool:
    """Every start condition (the monitor's solvers) holds."""
    for name, check in conditions.items():
        try:
            ok, _detail = check()
        except Exception:  # noqa: BLE001
            log.exception("start condition %s", name)
            ok = False
        if not ok:
            return False
    return True


def heartbeat_event(bus: Bus, hb: GroundHeartbeat, signer: Signer | None) -> BusEvent:
    """``hb`` as the event sent on the fleet's events key, signed with ``signer``'s key."""
    ev = BusEvent(vehicle=proto.FLEET_KEY, kind=GROUND_HEARTBEAT, data=hb.to_dict(),
                  mission=bus.mission, station=bus.station, session=bus.session_id)
    if signer is not None:
        ev.data[SIGNATURE_FIELD] = signer.sign(HEARTBEAT, event_fields(ev))
    return ev


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


_LANDED = {s.name: s for s in LandedState}


def _state(st: VehicleStatus, offset: float) -> VehicleState:
    """A vehicle state (this clock) from an agent's status, for the monitor."""
    pt = offset + st.t_mission if st.t_mission is not None and math.isfinite(offset) \
        else math.nan
    return VehicleState(st.vehicle, position=np.asarray(st.position, float),
                        velocity=np.asarray(st.velocity, float), position_time=pt,
                        attitude=Attitude(yaw=float(st.yaw or 0.0)), mode=st.mode or "UNKNOWN",
                        armed=bool(st.armed), offboard=True,
                        landed=_LANDED.get(st.landed or "", LandedState.UNDEFINED))


def _state_payload(st: VehicleStatus, t: float) -> dict[str, Any]:
    """``/vehicles/<id>/state`` from a status (the fields the bus carries; the others null)."""
    return {"vehicle_id": st.vehicle, "position": list(st.position),
            "velocity": list(st.velocity), "position_ned": None, "velocity_ned": None,
            "roll": None, "pitch": None, "yaw": st.yaw, "mode": st.mode, "armed": st.armed,
            "offboard": None, "landed": st.landed or "UNDEFINED",
            "battery_voltage": st.battery.voltage_v, "battery_remaining_pct":
            st.battery.remaining_pct, "estimator_ok": None, "estimator": None, "t": t,
            "session": st.session, "plan_version": st.plan_version}
