"""The live view's computations on synthetic ticks (no sockets): robustness so far, tasks,
tracking, trails and replanned segments, and the records' topics and schemas."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from executor.flight.flight import FlightEvent, Tick
from executor.live import LogSink, advertised_records, live_topics
from executor.live.layout import LAYOUT_PATH, layout_json, layout_topics
from executor.live.robustness import PrefixRobustness
from executor.live.view import FlightView, Record
from planning.specs import MissionSpec
from planning.task_service import task_service
from vehicles.state import Attitude, VehicleState


def _ticks(plan, lag: float = 0.0, offset: float = 100.0):
    """Ticks of a flight that flies the plan exactly (positions sampled on the grid, ``lag`` s
    behind the setpoints), the mission clock starting at executor time ``offset``."""
    ts = plan.mission.ts
    n = plan.mission.timing.steps
    active = frozenset(plan.trajectories)
    for k in range(-5, n + 40):  # the mission, then the home hold and landing
        t = k * ts
        clock = offset + t
        states, setpoints = {}, {}
        for vid, tr in plan.trajectories.items():
            kk = min(max(k, 0), n)
            ks = min(max(int(round((t - lag) / ts)), 0), n)
            states[vid] = VehicleState(vid, position=tr.p[ks].copy(), velocity=tr.v[ks],
                                       position_time=clock,
                                       attitude=Attitude(yaw=float(tr.yaw[ks])),
                                       mode="OFFBOARD", armed=True)
            setpoints[vid] = np.concatenate([tr.p[kk], tr.v[kk], tr.a[kk], [tr.yaw[kk]]])
        yield Tick(j=k + 50, k=k if k >= 0 else None, t=t if k >= 0 else float("nan"),
                   clock=clock, states=states, setpoints=setpoints, active=active)


class _Collect:
    def __init__(self) -> None:
        self.records: list[Record] = []

    def __call__(self, rec: Record) -> None:
        self.records.append(rec)

    def of(self, topic: str) -> list[Record]:
        return [r for r in self.records if r.topic == topic]


def test_prefix_robustness_equals_the_spec_of_the_prefix(turbine_plan) -> None:
    """At every k, the value is the robustness of the spec built for horizon t_k on the samples
    so far (a perturbed plan, so tasks are met late or not at all)."""
    mission = turbine_plan.mission
    spec = MissionSpec.build(mission)
    rng = np.random.default_rng(3)
    positions = {vid: tr.p + rng.normal(0, 0.08, tr.p.shape)
                 for vid, tr in turbine_plan.trajectories.items()}
    prefix = PrefixRobustness(spec)
    for k in range(spec.steps + 1):
        prefix.add(k, {vid: p[k] for vid, p in positions.items()})
        if k % 7 == 0 or k in (1, 2, 19, 20, 21, spec.steps):  # blocks of several sizes
            prefix.update()
            ref = MissionSpec.build(mission, horizon=k * mission.ts).robustness_by_spec(
                {vid: p[:k + 1] for vid, p in positions.items()}) if k >= 1 else None
            if ref is None:
                continue
            got = prefix.values()
            assert got == pytest.approx(ref, abs=1e-12), k
    final = prefix.summary()
    assert final["overall"] == pytest.approx(spec.robustness(positions), abs=1e-12)
    for cat in ("ws", "obs", "dis", "tr", "bla", "hm"):
        members = [v for name, v in spec.robustness_by_spec(positions).items()
                   if name.startswith(cat + ".")]
        assert final[cat] == pytest.approx(min(members), abs=1e-12)


def test_view_on_a_perfect_flight(turbine_plan) -> None:
    sink = _Collect()
    view = FlightView(turbine_plan, [sink])
    for tick in _ticks(turbine_plan, lag=0.1):
        view.on_tick(tick)
    mission = turbine_plan.mission
    # robustness so far, at the end, is the flight's robustness on the same grid samples
    rob = sink.of("/flight/robustness")
    assert rob and rob[-1].payload["k"] == mission.timing.steps
    ts = mission.ts
    flown = {vid: np.array([tr.p[min(max(int(round((k * ts - 0.1) / ts)), 0),
                                         mission.timing.steps)]
                            for k in range(mission.timing.steps + 1)])
             for vid, tr in turbine_plan.trajectories.items()}
    spec = MissionSpec.build(mission)
    assert rob[-1].payload["overall"] == pytest.approx(spec.robustness(flown), abs=1e-9)
    # tasks: the same rows as planning.task_service on those samples
    tasks = sink.of("/flight/tasks")[-1].payload
    expected = task_service(mission, flown)
    assert [(t["unit"], t["vehicle"], t["done"]) for t in tasks["tasks"]] == [
        (r.unit, r.vehicle if r.done else None, r.done) for r in expected]
    assert tasks["served"] == len(expected)
    # tracking: the position 0.1 s behind the setpoint streamed for its time
    tr = sink.of("/vehicles/uav1/tracking")
    assert tr and all(r.schema == "stlfleet.Tracking" for r in tr)
    errors = [r.payload["error"] for r in tr if r.payload["t"] is not None]
    assert 0 < max(errors) < 0.2
    # trails: pieces of TRAIL_PIECE points, every drone
    scenes = sink.of("/flight/scene")
    ids = {e.id for s in scenes for e in s.payload.entities}
    assert {f"trail/{vid}/0" for vid in mission.vehicle_ids} <= ids
    full = view.latched()
    latched_scene = next(r for r in full if r.topic == "/flight/scene").payload
    assert all(e.frame_id == "world" for e in latched_scene.entities)
    assert sum(len(e.lines[0].points) for e in latched_scene.entities
               if e.id.startswith("trail/uav1/")) >= mission.horizon / 0.25
    # no mirror records without a live server
    assert not any(r.mirror for r in sink.records)


def test_replanned_segment_is_drawn(turbine_plan) -> None:
    sink = _Collect()
    seg = SimpleNamespace(enu=np.column_stack([np.linspace(0, 5, 100), np.zeros((100, 2)),
                                               np.zeros((100, 7))]))
    view = FlightView(turbine_plan, [sink], segment_of=lambda vid: seg)
    view.on_event(FlightEvent(1.0, "splice", "uav2: trajectory replaced", "info", "uav2",
                              {"from_k": 40}))
    (scene,) = sink.of("/flight/scene")
    (replan,) = [e for e in scene.payload.entities if e.id == "replan/uav2"]
    pts = replan.lines[0].points
    assert pts[0].x == pytest.approx(seg.enu[40, 0]) and len(pts) >= 50


def test_mirrors_only_for_a_live_server(turbine_plan) -> None:
    """The flight log records state, pose, setpoint, events itself: the view's copies of them
    go to the live server only, never into the log a second time."""
    writes: list[tuple] = []
    writer = SimpleNamespace(write_json=lambda *a: writes.append(("json", a[0])),
                             write_proto=lambda *a: writes.append(("proto", a[0])))
    live = _Collect()
    view = FlightView(turbine_plan, [LogSink(writer), live], wants=lambda topic: True)
    for i, tick in enumerate(_ticks(turbine_plan)):
        view.on_tick(tick)
        if i > 40:
            break
    view.on_event(FlightEvent(1.0, "mode", "uav1: OFFBOARD armed", "info", "uav1", {}))
    logged = {topic for _kind, topic in writes}
    assert "/vehicles/uav1/tracking" in logged and "/flight/scene" in logged
    assert not logged & {"/vehicles/uav1/state", "/vehicles/uav1/pose", "/events",
                         "/vehicles/uav1/setpoint", "/flight/events"}
    assert {"/vehicles/uav1/pose", "/vehicles/uav1/setpoint", "/vehicles/uav1/state",
            "/events", "/flight/events"} <= {r.topic for r in live.records}


def test_shipped_layout_is_current_and_published(turbine_plan) -> None:
    """docs/foxglove-layout.json is what executor.live.layout builds, and every topic its
    panels use is one the live server publishes."""
    assert LAYOUT_PATH.read_text() == layout_json()
    topics = layout_topics(LAYOUT_PATH.read_text())
    assert {"/stlfleet/scene", "/flight/scene", "/events", "/flight/robustness",
            "/vehicles/uav1/tracking", "/vehicles/uav3/pose"} <= topics
    assert topics <= live_topics(turbine_plan.mission)
    assert len(advertised_records(turbine_plan.mission)) == len(
        live_topics(turbine_plan.mission))


def test_drag_estimate_is_mirrored_live_at_one_hertz(turbine_plan) -> None:
    """/vehicles/<id>/drag: the flight log records it itself (executor.flight.flight, 1 Hz); the
    view
    mirrors the same body (flightlog.drag_payload of Flight.drag_estimates()) to the live
    server only, once per second of the executor clock, and only with a drag estimator."""
    from executor.log.flightlog import drag_payload
    from vehicles.drag import DragEstimate

    estimates = {vid: DragEstimate(1.0 + 0.1 * i, 0.05 if i else float("nan"), 7)
                 for i, vid in enumerate(turbine_plan.mission.vehicle_ids)}
    writes: list[str] = []
    writer = SimpleNamespace(write_json=lambda *a: writes.append(a[0]),
                             write_proto=lambda *a: writes.append(a[0]))
    live = _Collect()
    view = FlightView(turbine_plan, [LogSink(writer), live], wants=lambda topic: True,
                      drag_of=lambda: estimates)
    ticks = list(_ticks(turbine_plan))[:81]  # 4 s of executor clock at Ts = 0.05 s
    for tick in ticks:
        view.on_tick(tick)
    got = live.of("/vehicles/uav2/drag")
    assert len(got) == 5  # t = 0, 1, 2, 3, 4 s after the first tick
    assert all(r.mirror and r.schema == "stlfleet.DragEstimate" for r in got)
    assert got[0].payload == drag_payload(ticks[0].clock, estimates["uav2"])
    assert got[0].payload["k"] == pytest.approx(1.1) and got[0].payload["lag"] == 0.05
    assert live.of("/vehicles/uav1/drag")[0].payload["lag"] is None  # nan: null, as logged
    assert not any(topic.endswith("/drag") for topic in writes)  # the flight logs its own
    topics = {r.topic for r in advertised_records(turbine_plan.mission)}
    assert {f"/vehicles/{vid}/drag" for vid in turbine_plan.mission.vehicle_ids} <= topics
    assert not any(r.topic.endswith("/drag")
                   for r in advertised_records(turbine_plan.mission, drag=False))
    quiet = _Collect()  # no drag estimator (drag feed-forward off): no drag records
    view = FlightView(turbine_plan, [quiet], wants=lambda topic: True)
    for tick in ticks:
        view.on_tick(tick)
    assert not any(r.topic.endswith("/drag") for r in quiet.records)
