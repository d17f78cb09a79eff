"""What the live view shows, computed from the flight's ticks and events (no I/O here).

:class:`FlightView` turns each :class:`executor.flight.flight.Tick` (hook thread) and each
:class:`executor.flight.flight.FlightEvent` (event thread) into :class:`Record` s, handed to its
sinks
(the Foxglove WebSocket server, the flight log). Two kinds of records:

*Mirrors* (``mirror=True``) of what the flight log already records itself, with the same topics,
schemas and bodies (:mod:`executor.log.flightlog` builds them): ``/vehicles/<id>/state``
(10 Hz), ``/vehicles/<id>/pose`` and ``/vehicles/<id>/setpoint`` (every tick),
``/vehicles/<id>/fix`` (2 Hz), ``/vehicles/<id>/link`` and ``/vehicles/<id>/drag`` (the
drag feed-forward estimate: k, residual lag; 1 Hz), ``/flight/events`` and
``/events`` (foxglove.Log), the plan channels (``/stlfleet/mission``, ``/stlfleet/plan``,
``/stlfleet/trajectory/<id>``, ``/stlfleet/scene``) and ``/flight/meta``. Only the live server
publishes these.

*Derived* topics, published live and written into the flight log (so a recorded flight plays
back with the same layout):

==============================  ==========  =====================================================
``/vehicles/<id>/tracking``     json        10 Hz: t (mission), error ||p̃ − p*|| [m], its
                                            horizontal and vertical parts, heading error [°]
                                            (p* = the setpoint streamed for the position's
                                            sample time: plan, transit, splices), phase
``/flight/robustness``          json        2 Hz: ρ of the mission flown so far ("if it ended
                                            now", :mod:`executor.live.robustness`): overall, one
                                            value per category (ws obs dis tr bla hm), specs
``/flight/tasks``               json        on change: who served which target / blade side,
                                            when (:mod:`planning.task_service`)
``/flight/scene``               protobuf    foxglove.SceneUpdate, frame ``world``: each drone's
                                            flown trail (``trail/<id>/<n>``, 10 s pieces of 4 Hz
                                            points; the piece in progress re-sent every second,
                                            every piece every 30 s so a seek shows the whole
                                            trail) and its current replanned segment
                                            (``replan/<id>``, from the splice to its end)
==============================  ==========  =====================================================

Latched records (:meth:`FlightView.latched`): the plan channels, the meta, the whole trail scene
and the last tasks and robustness bodies — what a client joining mid-flight is sent at once.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from executor.log.flightlog import (
    MISSION_FRAME,
    drag_payload,
    event_log_message,
    event_payload,
    fix_message,
    pose_message,
    setpoint_payload,
    state_payload,
)
from planning.plan_io import PATH_PALETTE
from planning.specs import MissionSpec
from planning.task_service import GridResampler, ServiceTracker
from planning.trajectory import Plan

log = logging.getLogger(__name__)

TRACKING_SCHEMA = "stlfleet.Tracking"
ROBUSTNESS_SCHEMA = "stlfleet.Robustness"
TASKS_SCHEMA = "stlfleet.Tasks"
SCENE_TOPIC = "/flight/scene"
ROBUSTNESS_TOPIC = "/flight/robustness"
TASKS_TOPIC = "/flight/tasks"

TRAIL_PERIOD = 0.25  # s (vehicle time) between trail points
TRAIL_PIECE = 40  # points per trail piece (10 s)
TRAIL_REFRESH = 1.0  # s between re-sends of the piece in progress
TRAIL_KEYFRAME = 30.0  # s between re-sends of the whole trail
STATE_PERIOD = 0.1  # s between live state records
FIX_PERIOD = 0.5
LINK_PERIOD = 1.0
DRAG_PERIOD = 1.0  # s between live drag records (the flight log's rate)
DRAG_SCHEMA = "stlfleet.DragEstimate"
ROBUSTNESS_PERIOD = 0.5  # s between /flight/robustness records
ROBUSTNESS_SPECS_PER_TICK = 3  # sub-specifications advanced per tick at most (bounded work)
ROBUSTNESS_BLOCK = 1.0  # s of new samples a sub-specification is advanced by (at least)
TASKS_PERIOD = 0.5  # s between task-region tests of the new grid samples
TRACKING_PERIOD = 0.1


def tracking_topic(vid: str) -> str:
    return f"/vehicles/{vid}/tracking"


@dataclass
class Record:
    """One message for the sinks: JSON (``payload`` a dict, ``schema`` its name) or protobuf
    (``payload`` a message object, ``schema`` None)."""

    topic: str
    payload: Any
    ns: int
    schema: str | None = None
    mirror: bool = False  # already in the flight log: live only

    @property
    def is_json(self) -> bool:
        return self.schema is not None


Sink = Callable[[Record], None]


@dataclass
class _Trail:
    color: tuple[float, float, float]
    points: list[tuple[float, float, float]] = field(default_factory=list)
    last_clock: float = -math.inf
    pieces: list[Any] = field(default_factory=list)  # SceneEntity of each complete piece
    sent: int = 0  # complete pieces already sent in an update

class FlightView:
    """Derived live-view records of one flight (module doc). ``sinks`` get every record;
    ``wants(topic)`` says whether any sink will use a mirror record (none without it: mirrors
    are skipped, with their encoding, when nobody listens); ``segment_of(vid)`` gives the
    vehicle's current mission segment (ENU rows per mission tick) for the replanned path after
    a splice; ``drag_of()`` the flight's drag feed-forward estimates now (vehicle id ->
    :class:`vehicles.drag.DragEstimate`, :meth:`executor.flight.flight.Flight.drag_estimates`) for
    the ``/vehicles/<id>/drag`` mirror. The work per tick is bounded: task regions are tested
    on blocks of grid samples every ``TASKS_PERIOD``, and the robustness so far advances a few
    sub-specifications per tick."""

    def __init__(self, plan: Plan, sinks: list[Sink] | None = None,
                 wants: Callable[[str], bool] | None = None,
                 segment_of: Callable[[str], Any] | None = None,
                 drag_of: Callable[[], dict[str, Any]] | None = None) -> None:
        self.plan = plan
        self.mission = plan.mission
        self.ts = self.mission.ts
        self.vehicle_ids = list(self.mission.vehicle_ids)
        self.sinks: list[Sink] = list(sinks or [])
        self._wants = wants
        self._segment_of = segment_of
        self._drag_of = drag_of
        self._lock = threading.Lock()
        self._trails = {vid: _Trail(PATH_PALETTE[i % len(PATH_PALETTE)])
                        for i, vid in enumerate(self.vehicle_ids)}
        self._replans: dict[str, list[tuple[float, float, float]]] = {}
        self._refs: dict[str, deque[tuple[float, np.ndarray]]] = {
            vid: deque(maxlen=64) for vid in self.vehicle_ids}
        self._last: dict[tuple[str, str], float] = {}
        self._last_trail_send = -math.inf
        self._last_keyframe = -math.inf
        try:
            self._robustness: PrefixRobustnessFeed | None = PrefixRobustnessFeed(self.mission)
        except ValueError as exc:  # a mission whose formula cannot be built: no live ρ
            log.warning("live view: no robustness so far (%s)", exc)
            self._robustness = None
        self._failed: set[str] = set()  # callbacks that raised once (logged once)
        self._tasks = ServiceTracker(self.mission)
        self._pending: dict[str, list[tuple[int, np.ndarray]]] = {
            vid: [] for vid in self.vehicle_ids}  # grid samples not yet given to _tasks
        self._tasks_body: dict[str, Any] | None = None
        self._robustness_body: dict[str, Any] | None = None
        self._robustness_final = False  # the whole horizon's values published
        self._latched_plan: list[Record] = []
        self.tick_seconds: list[float] = []  # CPU time of each on_tick (bench)
        self.record_timing = False
        # import what the ticks use now, not on the hook thread during the flight
        pose_message((0.0, 0.0, 0.0), 0.0, 0)
        event_log_message("", "info", None, 0)
        fix_message(0.0, 0.0, 0.0, "", 0)
        _line("warm-up", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], (1.0, 1.0, 1.0), 0.1, 0)

    # ---- plumbing ----------------------------------------------------------------------------
    def _send(self, records: list[Record]) -> None:
        for rec in records:
            self._send_one(rec)

    def _send_one(self, rec: Record) -> None:
        for sink in self.sinks:
            try:
                sink(rec)
            except Exception:  # noqa: BLE001 - a viewer problem never stops the flight
                log.exception("live view sink failed on %s", rec.topic)

    def _want(self, topic: str) -> bool:
        return self._wants is not None and self._wants(topic)

    def _due(self, key: tuple[str, str], now: float, period: float) -> bool:
        last = self._last.get(key, -math.inf)
        if now - last >= period - 1e-9:
            self._last[key] = now
            return True
        return False

    # ---- the plan, at attach -----------------------------------------------------------------
    def plan_records(self, meta: dict[str, Any] | None = None) -> list[Record]:
        """The plan channels (as the flight log embeds them) and the meta, stamped now."""
        from planning.mission import mission_to_dict
        from planning.plan_io import (
            MISSION_TOPIC,
            PLAN_TOPIC,
            TRAJECTORY_PREFIX,
            plan_report,
            scene_update,
        )
        from planning.plan_io import SCENE_TOPIC as PLAN_SCENE_TOPIC

        ns = time.time_ns()
        recs = [Record(MISSION_TOPIC, mission_to_dict(self.mission), ns, "stlfleet.Mission",
                       True),
                Record(PLAN_TOPIC, plan_report(self.plan), ns, "stlfleet.Plan", True)]
        for vid, tr in self.plan.trajectories.items():
            recs.append(Record(TRAJECTORY_PREFIX + vid, {
                "vehicle_id": vid, "t": tr.t.tolist(), "p": tr.p.tolist(), "v": tr.v.tolist(),
                "a": tr.a.tolist(), "yaw": tr.yaw.tolist()}, ns, "stlfleet.Trajectory", True))
        recs.append(Record(PLAN_SCENE_TOPIC, scene_update(self.plan, stamp_ns=ns), ns,
                           None, True))
        if meta is not None:
            recs.append(Record("/flight/meta", meta, ns, "stlfleet.FlightMeta", True))
        with self._lock:
            self._latched_plan = recs
        return recs

    def latched(self) -> list[Record]:
        """What a client joining now is sent at once (see the module docstring)."""
        ns = time.time_ns()
        with self._lock:
            out = list(self._latched_plan)
            out.append(Record(SCENE_TOPIC, self._scene(ns, pieces=None), ns))
            if self._tasks_body is not None:
                out.append(Record(TASKS_TOPIC, self._tasks_body, ns, TASKS_SCHEMA))
            if self._robustness_body is not None:
                out.append(Record(ROBUSTNESS_TOPIC, self._robustness_body, ns,
                                  ROBUSTNESS_SCHEMA))
        return out

    # ---- ticks (hook thread) -----------------------------------------------------------------
    def on_tick(self, tick: Any) -> None:
        """The flight's tick callback (hook thread); never raises (a failure is logged once)."""
        try:
            self._on_tick(tick)
        except Exception:  # noqa: BLE001 - a viewer problem never stops the flight's hooks
            self._log_once("tick")

    def on_event(self, ev: Any) -> None:
        """The flight's event callback (event thread); never raises."""
        try:
            self._on_event(ev)
        except Exception:  # noqa: BLE001
            self._log_once("event")

    def _log_once(self, what: str) -> None:
        if what not in self._failed:
            self._failed.add(what)
            log.exception("live view: %s callback failed (further failures not logged)", what)

    def _on_tick(self, tick: Any) -> None:
        started = time.thread_time() if self.record_timing else 0.0
        ns = time.time_ns()
        clock = float(tick.clock)
        offset = clock - tick.t if math.isfinite(tick.t) else math.nan  # mission -> clock
        out: list[Record] = []
        with self._lock:
            for vid, enu in tick.setpoints.items():
                refs = self._refs.get(vid)
                if refs is not None:
                    refs.append((clock, np.asarray(enu, dtype=float)))
            for vid in self.vehicle_ids:
                state = tick.states.get(vid)
                if state is None or state.position is None:
                    continue
                self._vehicle(out, vid, state, tick, ns, clock, offset)
            self._grid_and_robustness(out, tick, clock, offset, ns)
            self._trail_scene(out, clock, ns)
            self._drag(out, clock, ns)
        self._send(out)
        if self.record_timing:
            self.tick_seconds.append(time.thread_time() - started)

    def _vehicle(self, out: list[Record], vid: str, state: Any, tick: Any, ns: int,
                 clock: float, offset: float) -> None:
        p = np.asarray(state.position, dtype=float)
        t_pos = float(state.position_time)
        if not math.isfinite(t_pos):
            t_pos = clock
        topic = f"/vehicles/{vid}/pose"
        if self._want(topic):
            out.append(Record(topic, pose_message(p, state.attitude.yaw, ns), ns, mirror=True))
        if vid in tick.setpoints and self._want(f"/vehicles/{vid}/setpoint"):
            out.append(Record(f"/vehicles/{vid}/setpoint",
                              setpoint_payload(tick.j, clock, _phase(tick, vid),
                                               tick.setpoints[vid], None),
                              ns, "stlfleet.Setpoint", True))
        if self._due((vid, "state"), clock, STATE_PERIOD) and self._want(
                f"/vehicles/{vid}/state"):
            out.append(Record(f"/vehicles/{vid}/state", state_payload(state, t_pos), ns,
                              "stlfleet.VehicleState", True))
        g = getattr(state, "global_position", None)
        if g is not None and self._due((vid, "fix"), clock, FIX_PERIOD) and self._want(
                f"/vehicles/{vid}/fix"):
            lat, lon, alt = _geodetic(g)
            out.append(Record(f"/vehicles/{vid}/fix", fix_message(lat, lon, alt, vid, ns), ns,
                              mirror=True))
        link = getattr(state, "link", None)
        if link is not None and self._due((vid, "link"), clock, LINK_PERIOD) and self._want(
                f"/vehicles/{vid}/link"):
            out.append(Record(f"/vehicles/{vid}/link", {"t": clock, **link.as_dict()}, ns,
                              "stlfleet.LinkHealth", True))
        # tracking: the position against the setpoint streamed for its sample time
        ref = self._reference(vid, t_pos)
        if ref is not None and self._due((vid, "tracking"), clock, TRACKING_PERIOD):
            err = p - ref[0:3]
            yaw = float(state.attitude.yaw)
            heading = (math.degrees(abs((yaw - ref[9] + math.pi) % (2 * math.pi) - math.pi))
                       if math.isfinite(yaw) else None)
            out.append(Record(tracking_topic(vid), {
                "t": t_pos - offset if math.isfinite(offset) else None,
                "clock": t_pos, "phase": _phase(tick, vid),
                "error": float(np.linalg.norm(err)),
                "error_horizontal": float(np.hypot(err[0], err[1])),
                "error_vertical": float(err[2]),
                "heading_error_deg": heading}, ns, TRACKING_SCHEMA))
        # trail
        trail = self._trails[vid]
        if clock - trail.last_clock >= TRAIL_PERIOD - 1e-9:
            trail.last_clock = clock
            trail.points.append((float(p[0]), float(p[1]), float(p[2])))

    def _drag(self, out: list[Record], clock: float, ns: int) -> None:
        """``/vehicles/<id>/drag`` mirrors (the body the flight log gets), every
        ``DRAG_PERIOD`` s, only when a client listens."""
        if self._drag_of is None or not self._due(("*", "drag"), clock, DRAG_PERIOD):
            return
        topics = {vid: f"/vehicles/{vid}/drag" for vid in self.vehicle_ids}
        if not any(self._want(t) for t in topics.values()):
            return
        for vid, est in sorted(self._drag_of().items()):
            topic = topics.get(vid)
            if topic is not None and self._want(topic):
                out.append(Record(topic, drag_payload(clock, est), ns, DRAG_SCHEMA, True))

    def _reference(self, vid: str, t: float) -> np.ndarray | None:
        """The setpoint row streamed for executor time ``t`` (interpolated between ticks)."""
        refs = self._refs.get(vid)
        if not refs:
            return None
        if t >= refs[-1][0]:
            return refs[-1][1]
        for i in range(len(refs) - 1, 0, -1):
            c0, r0 = refs[i - 1]
            if c0 <= t:
                c1, r1 = refs[i]
                w = (t - c0) / (c1 - c0) if c1 > c0 else 1.0
                return r0 + w * (r1 - r0)
        return refs[0][1]

    def _grid_and_robustness(self, out: list[Record], tick: Any, clock: float, offset: float,
                             ns: int) -> None:
        feed = self._robustness
        if not math.isfinite(offset) or feed is None:
            return
        for vid in self.vehicle_ids:
            state = tick.states.get(vid)
            if state is None or state.position is None:
                continue
            t_pos = float(state.position_time) - offset
            self._pending[vid].extend(feed.resample(vid, t_pos, state.position))
        feed.align(tick.active)
        if self._due(("*", "tasks"), clock, TASKS_PERIOD):
            newly: list[str] = []
            for vid, items in self._pending.items():
                if items:
                    newly += self._tasks.add_block(vid, items[0][0],
                                                   np.array([pk for _k, pk in items]))
                    items.clear()
            if newly or (self._tasks_body is None and feed.count > 0):
                self._tasks_body = self._tasks_summary(tick.t)
                out.append(Record(TASKS_TOPIC, self._tasks_body, ns, TASKS_SCHEMA))
        feed.update(max_specs=ROBUSTNESS_SPECS_PER_TICK,
                    min_block=max(1, int(round(ROBUSTNESS_BLOCK / self.ts))))
        final = feed.prefix.evaluated == self.mission.timing.steps + 1
        # nothing evaluated yet (k = -1): no robustness message
        if feed.count > 0 and feed.prefix.evaluated > 0 and (
                (final and not self._robustness_final)
                or self._due(("*", "robustness"), clock, ROBUSTNESS_PERIOD)):
            self._robustness_final = final
            body = feed.summary()
            if body != self._robustness_body:
                self._robustness_body = body
                out.append(Record(ROBUSTNESS_TOPIC, body, ns, ROBUSTNESS_SCHEMA))

    def _tasks_summary(self, t: float) -> dict[str, Any]:
        rows = self._tasks.results()
        return {"t": t if math.isfinite(t) else None,
                "served": sum(1 for r in rows if r.done), "units": len(rows),
                "tasks": [{"unit": r.unit, "task": r.task_id, "side": r.side_id,
                           "vehicle": r.vehicle if r.done else None, "done": r.done,
                           "start": r.start, "done_at": r.done_at} for r in rows]}

    # ---- scene -------------------------------------------------------------------------------
    def _trail_scene(self, out: list[Record], clock: float, ns: int) -> None:
        if clock - self._last_trail_send < TRAIL_REFRESH:
            return
        self._last_trail_send = clock
        full = clock - self._last_keyframe >= TRAIL_KEYFRAME
        if full:
            self._last_keyframe = clock
        out.append(Record(SCENE_TOPIC, self._scene(ns, pieces=None if full else "current"), ns))

    def _scene(self, ns: int, pieces: str | None) -> Any:
        """SceneUpdate with every trail piece (``pieces`` None) or only the pieces completed
        since the last update and those in progress, and the replanned segments. A complete
        piece's entity is built once."""
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        entities = []
        for vid, trail in self._trails.items():
            pts = trail.points
            complete = max(0, (len(pts) - 1) // TRAIL_PIECE)  # pieces with all their points
            while len(trail.pieces) < complete:
                i = len(trail.pieces)
                trail.pieces.append(_line(f"trail/{vid}/{i}",
                                          pts[i * TRAIL_PIECE: (i + 1) * TRAIL_PIECE + 1],
                                          trail.color, 0.05, ns))
            entities += trail.pieces if pieces is None else trail.pieces[trail.sent:]
            if pieces is not None:
                trail.sent = complete
            tail = pts[complete * TRAIL_PIECE:]
            if len(tail) >= 2:
                entities.append(_line(f"trail/{vid}/{complete}", tail, trail.color, 0.05, ns))
        for vid, pts in self._replans.items():
            if len(pts) >= 2:
                entities.append(_line(f"replan/{vid}", pts, (1.0, 1.0, 1.0), 0.06, ns))
        return SceneUpdate(entities=entities)

    # ---- events (event thread) ---------------------------------------------------------------
    def _on_event(self, ev: Any) -> None:
        ns = time.time_ns()
        out: list[Record] = []
        if self._want("/flight/events"):
            out.append(Record("/flight/events",
                              event_payload(ev.kind, ev.text, ev.level, ev.vehicle, ev.t,
                                            dict(ev.fields)), ns, "stlfleet.Event", True))
        if self._want("/events"):
            out.append(Record("/events", event_log_message(ev.text, ev.level, ev.vehicle, ns),
                              ns, mirror=True))
        if ev.kind == "splice" and ev.vehicle and self._segment_of is not None:
            seg = self._segment_of(ev.vehicle)
            from_k = int(ev.fields.get("from_k", 0))
            if seg is not None:
                rows = np.asarray(seg.enu)[from_k:]
                with self._lock:
                    self._replans[ev.vehicle] = [(float(r[0]), float(r[1]), float(r[2]))
                                                 for r in rows[:: max(1, len(rows) // 400)]]
                    out.append(Record(SCENE_TOPIC, self._scene(ns, pieces="current"), ns))
        self._send(out)


class PrefixRobustnessFeed:
    """Grid samples of every vehicle (from positions at any times) into
    :class:`executor.live.robustness.PrefixRobustness`; a vehicle no longer under control (lost,
    released) is held at its last sample so the others go on being evaluated."""

    def __init__(self, mission: Any) -> None:
        from executor.live.robustness import PrefixRobustness

        self.mission = mission
        self.spec = MissionSpec.build(mission)
        self.prefix = PrefixRobustness(self.spec)
        n = self.spec.steps
        self._resamplers = {vid: GridResampler(mission.ts, n) for vid in mission.vehicle_ids}
        self._grid: dict[str, list[np.ndarray]] = {vid: [] for vid in mission.vehicle_ids}

    @property
    def count(self) -> int:
        return self.prefix.count

    def resample(self, vid: str, t: float, p: Any) -> list[tuple[int, np.ndarray]]:
        out = self._resamplers[vid].add(t, p)
        self._grid[vid].extend(pk for _k, pk in out)
        return out

    def align(self, active: Any) -> None:
        """Add every grid sample all vehicles have (inactive ones held at their last)."""
        active = set(active) if active is not None else set(self._grid)
        lengths = [len(g) for vid, g in self._grid.items() if vid in active and g]
        if not lengths:
            return
        upto = min(lengths)
        for k in range(self.prefix.count, min(upto, self.spec.steps + 1)):
            sample = {}
            for vid, g in self._grid.items():
                if not g:
                    return  # a vehicle with no sample at all yet
                sample[vid] = g[min(k, len(g) - 1)]
            self.prefix.add(k, sample)

    def update(self, max_specs: int | None = None, min_block: int = 1) -> bool:
        return self.prefix.update(max_specs, min_block)

    def summary(self) -> dict[str, Any]:
        return self.prefix.summary()


def _phase(tick: Any, vid: str) -> str:
    return "mission" if tick.k is not None and tick.k >= 0 and vid in tick.active else "live"


def _geodetic(g: Any) -> tuple[float, float, float]:
    for names in (("lat", "lon", "alt"), ("latitude", "longitude", "altitude")):
        if all(hasattr(g, n) for n in names):
            return tuple(float(getattr(g, n)) for n in names)  # type: ignore[return-value]
    return float(g[0]), float(g[1]), float(g[2])


def _line(eid: str, pts: list[tuple[float, float, float]], color: tuple[float, float, float],
          thickness: float, ns: int) -> Any:
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

    line = LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=thickness,
                         scale_invariant=False,
                         points=[Point3(x=x, y=y, z=z) for x, y, z in pts],
                         color=Color(r=color[0], g=color[1], b=color[2], a=1.0))
    line.pose.orientation.w = 1.0
    ent = SceneEntity(frame_id=MISSION_FRAME, id=eid, lines=[line])
    ent.timestamp.FromNanoseconds(ns)
    return ent


__all__ = ["FlightView", "Record", "SCENE_TOPIC", "ROBUSTNESS_TOPIC", "TASKS_TOPIC",
           "DRAG_SCHEMA", "tracking_topic"]


def json_schema_data(topic: str, name: str) -> bytes:
    """The JSON schema bytes the flight log registers for ``topic`` (plan channels: plan_io's
    own schemas; every other JSON topic: :func:`executor.log.flightlog.json_schema`)."""
    import json

    from executor.log.flightlog import json_schema
    from planning.plan_io import JSON_SCHEMAS, TRAJECTORY_PREFIX

    key = TRAJECTORY_PREFIX if topic.startswith(TRAJECTORY_PREFIX) else topic
    if key in JSON_SCHEMAS and JSON_SCHEMAS[key][0] == name:
        return json.dumps(JSON_SCHEMAS[key][1]).encode()
    return json_schema(name)
